//! Trajectories: the pose used for every scan as TUM text (what evo and other trajectory
//! tools read), ground-truth relations in the Freiburg SLAM-evaluation format, and the
//! score of a trajectory against them (Kümmerle et al., "On measuring the accuracy of SLAM
//! algorithms", 2009). `map --poses-out`, `perturb` and `score-poses` all go through here.
//!
//! TUM text: one pose per line, `t x y z qx qy qz qw` (seconds, metres, a unit
//! quaternion); `#` starts a comment line. Planar poses are written with `z = 0` and a
//! rotation about z only.
//!
//! Relations: one per line, `t1 t2 x y z roll pitch yaw` — the true motion from the pose
//! at `t1` to the pose at `t2`, in the frame of the first (metres, radians). The error of
//! a relation is the difference between that motion and the estimated one: translation
//! error `|Δxy|`, rotation error `|wrap(Δyaw)|`.
//!
//! Times are written with six decimals (CARMEN's and the relations files' precision, so a
//! time read back equals the one parsed from the log's text), positions and quaternions
//! with nine.

use crate::error::{Error, Result};
use crate::scan::{between, wrap_angle, Pose2};
use std::io::Write;
use std::path::Path;

/// How far (seconds) a relation's timestamp may lie from the nearest pose's and still
/// take that pose: timestamps are matched to the nearest pose, and one further away than
/// this is an error. Both files print timestamps to the microsecond, so a millisecond
/// only absorbs rounding.
pub const TIME_TOLERANCE_S: f64 = 1e-3;

/// A pose at a time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedPose {
    /// Seconds (the scan's timestamp).
    pub time: f64,
    /// The planar pose.
    pub pose: Pose2,
}

/// One ground-truth relation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relation {
    /// Time of the first pose.
    pub t1: f64,
    /// Time of the second pose.
    pub t2: f64,
    /// The true motion from the first pose to the second, in the first pose's frame.
    pub motion: Pose2,
    /// The 1-based line of the relations file it was read from; 0 for one made in memory.
    pub line: usize,
}

/// Writes `poses` as TUM text, after `header` as `#` comment lines.
pub fn write_tum(
    out: &mut dyn Write,
    header: &[String],
    poses: &[TimedPose],
) -> std::io::Result<()> {
    write_comments(out, header)?;
    writeln!(out, "# t x y z qx qy qz qw")?;
    for p in poses {
        let half = wrap_angle(p.pose.theta) / 2.0;
        writeln!(
            out,
            "{:.6} {:.9} {:.9} 0 0 0 {:.9} {:.9}",
            p.time,
            p.pose.x,
            p.pose.y,
            half.sin(),
            half.cos()
        )?;
    }
    Ok(())
}

/// Writes `poses` as TUM text to `path`, atomically (a temporary renamed into place).
pub fn write_tum_file(path: &Path, header: &[String], poses: &[TimedPose]) -> Result<()> {
    crate::io::output::write_file(path, |w| {
        let mut buffered = std::io::BufWriter::new(w);
        write_tum(&mut buffered, header, poses)?;
        buffered.flush()
    })
}

/// Writes `relations` in the Freiburg format, after `header` as `#` comment lines.
pub fn write_relations(
    out: &mut dyn Write,
    header: &[String],
    relations: &[Relation],
) -> std::io::Result<()> {
    write_comments(out, header)?;
    for r in relations {
        writeln!(
            out,
            "{:.6} {:.6} {:.9} {:.9} 0 0 0 {:.9}",
            r.t1, r.t2, r.motion.x, r.motion.y, r.motion.theta
        )?;
    }
    Ok(())
}

/// Writes `relations` to `path`, atomically.
pub fn write_relations_file(path: &Path, header: &[String], relations: &[Relation]) -> Result<()> {
    crate::io::output::write_file(path, |w| {
        let mut buffered = std::io::BufWriter::new(w);
        write_relations(&mut buffered, header, relations)?;
        buffered.flush()
    })
}

fn write_comments(out: &mut dyn Write, header: &[String]) -> std::io::Result<()> {
    for line in header {
        writeln!(out, "# {line}")?;
    }
    Ok(())
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// The fields of the data lines of `text` (comments and blank lines left out), each
/// parsed as a finite number, with their 1-based line numbers.
fn numeric_lines<'a>(
    path: &'a Path,
    text: &'a str,
    fields: usize,
    layout: &'a str,
) -> impl Iterator<Item = Result<(usize, Vec<f64>)>> + 'a {
    text.lines().enumerate().filter_map(move |(i, line)| {
        let line_no = i + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            return None;
        }
        let err = |message: String| Error::Parse {
            path: path.into(),
            line: line_no,
            message,
        };
        let tokens: Vec<&str> = line.split_whitespace().collect();
        if tokens.len() != fields {
            return Some(Err(err(format!(
                "expected {fields} fields ({layout}), found {}",
                tokens.len()
            ))));
        }
        let mut values = Vec::with_capacity(fields);
        for (k, t) in tokens.iter().enumerate() {
            match t.parse::<f64>() {
                Ok(v) if v.is_finite() => values.push(v),
                _ => {
                    let name = layout.split(' ').nth(k).unwrap_or("?");
                    return Some(Err(err(format!(
                        "field {} ({name}) is not a finite number: {t:?}",
                        k + 1
                    ))));
                }
            }
        }
        Some(Ok((line_no, values)))
    })
}

/// Parses TUM text (planar: the heading is the rotation's yaw).
pub fn parse_tum(path: &Path, text: &str) -> Result<Vec<TimedPose>> {
    numeric_lines(path, text, 8, "t x y z qx qy qz qw")
        .map(|r| {
            let (line, v) = r?;
            let (qx, qy, qz, qw) = (v[4], v[5], v[6], v[7]);
            let norm = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
            if !(0.9..=1.1).contains(&norm) {
                return Err(Error::Parse {
                    path: path.into(),
                    line,
                    message: format!("the quaternion's norm is {norm}, not 1"),
                });
            }
            let yaw = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
            Ok(TimedPose {
                time: v[0],
                pose: Pose2::new(v[1], v[2], yaw),
            })
        })
        .collect()
}

/// Reads a TUM file.
pub fn read_tum(path: &Path) -> Result<Vec<TimedPose>> {
    parse_tum(path, &read_text(path)?)
}

/// Parses a relations file.
pub fn parse_relations(path: &Path, text: &str) -> Result<Vec<Relation>> {
    numeric_lines(path, text, 8, "t1 t2 x y z roll pitch yaw")
        .map(|r| {
            let (line, v) = r?;
            Ok(Relation {
                t1: v[0],
                t2: v[1],
                motion: Pose2::new(v[2], v[3], v[7]),
                line,
            })
        })
        .collect()
}

/// Reads a relations file.
pub fn read_relations(path: &Path) -> Result<Vec<Relation>> {
    parse_relations(path, &read_text(path)?)
}

/// Mean, standard deviation (over all relations, not a sample's) and maximum.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ErrorSummary {
    /// The mean.
    pub mean: f64,
    /// The standard deviation.
    pub std: f64,
    /// The largest.
    pub max: f64,
}

impl ErrorSummary {
    fn of(values: &[f64]) -> ErrorSummary {
        let n = values.len().max(1) as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        ErrorSummary {
            mean,
            std: var.sqrt(),
            max: values.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// A trajectory's score against relations.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct RelationScore {
    /// Relations scored.
    pub relations: usize,
    /// Translation errors, metres.
    pub translation_m: ErrorSummary,
    /// Rotation errors, degrees.
    pub rotation_deg: ErrorSummary,
}

/// Scores `poses` against `relations` (read from `relations_path`, named in errors): each
/// relation's times take the nearest pose within [`TIME_TOLERANCE_S`]; a relation with
/// no pose that near is an error naming its line.
pub fn score_relations(
    relations_path: &Path,
    relations: &[Relation],
    poses: &[TimedPose],
) -> Result<RelationScore> {
    if relations.is_empty() {
        return Err(Error::Input {
            path: relations_path.into(),
            message: "no relations".into(),
        });
    }
    let mut sorted: Vec<TimedPose> = poses.to_vec();
    sorted.sort_by(|a, b| a.time.total_cmp(&b.time));
    let at = |t: f64, r: &Relation| -> Result<Pose2> {
        let i = sorted.partition_point(|p| p.time < t);
        let near = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|k| sorted.get(k))
            .min_by(|a, b| (a.time - t).abs().total_cmp(&(b.time - t).abs()));
        match near {
            Some(p) if (p.time - t).abs() <= TIME_TOLERANCE_S => Ok(p.pose),
            _ => Err(Error::Parse {
                path: relations_path.into(),
                line: r.line,
                message: format!(
                    "no pose within {TIME_TOLERANCE_S} s of time {t:.6}{}",
                    near.map_or(String::new(), |p| format!(" (nearest: {:.6})", p.time))
                ),
            }),
        }
    };
    let mut translation = Vec::with_capacity(relations.len());
    let mut rotation = Vec::with_capacity(relations.len());
    for r in relations {
        let estimated = between(&at(r.t1, r)?, &at(r.t2, r)?);
        let error = between(&r.motion, &estimated);
        translation.push(error.x.hypot(error.y));
        rotation.push(
            wrap_angle(estimated.theta - r.motion.theta)
                .abs()
                .to_degrees(),
        );
    }
    Ok(RelationScore {
        relations: relations.len(),
        translation_m: ErrorSummary::of(&translation),
        rotation_deg: ErrorSummary::of(&rotation),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tum_text_round_trips() {
        let poses = vec![
            TimedPose {
                time: 976052857.337584,
                pose: Pose2::new(1.25, -3.5, 3.0),
            },
            TimedPose {
                time: 976052857.537584,
                pose: Pose2::new(0.0, 0.0, -2.5),
            },
        ];
        let mut text = Vec::new();
        write_tum(&mut text, &["a test".into()], &poses).unwrap();
        assert!(text.starts_with(b"# a test\n# t x y z"));
        let back = parse_tum(Path::new("p.tum"), std::str::from_utf8(&text).unwrap()).unwrap();
        assert_eq!(back.len(), 2);
        for (a, b) in poses.iter().zip(&back) {
            assert!((a.time - b.time).abs() < 1e-6);
            assert!((a.pose.x - b.pose.x).abs() < 1e-6 && (a.pose.y - b.pose.y).abs() < 1e-6);
            assert!(wrap_angle(a.pose.theta - b.pose.theta).abs() < 1e-8);
        }
    }

    #[test]
    fn bad_lines_are_named() {
        let err = parse_tum(
            Path::new("p.tum"),
            "# c\n1 2 3 0 0 0 0 1\n1 2 x 0 0 0 0 1\n",
        )
        .unwrap_err()
        .to_string();
        assert!(err.starts_with("p.tum:3:") && err.contains("(y)"), "{err}");
        let err = parse_relations(Path::new("r"), "1 2 3\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("r:1:") && err.contains("expected 8 fields"),
            "{err}"
        );
    }

    #[test]
    fn the_metric_compares_relative_motions() {
        // Truth: 1 m forward then a quarter turn left. The estimate drifts 0.1 m sideways
        // and 0.1 rad in the second relation; a constant offset of the whole trajectory
        // costs nothing.
        let offset = Pose2::new(5.0, -2.0, 1.0);
        let est = |x, y, t| offset.compose(&Pose2::new(x, y, t));
        let poses = [
            (10.0, est(0.0, 0.0, 0.0)),
            (11.0, est(1.0, 0.0, 0.0)),
            (12.0, est(1.0, 0.1, std::f64::consts::FRAC_PI_2 + 0.1)),
        ]
        .map(|(time, pose)| TimedPose { time, pose });
        let text = "10 11 1 0 0 0 0 0\n11.0004 12 0 0 0 0 0 1.5707963267948966\n";
        let rel = parse_relations(Path::new("r"), text).unwrap();
        let s = score_relations(Path::new("r"), &rel, &poses).unwrap();
        assert_eq!(s.relations, 2);
        assert!((s.translation_m.mean - 0.05).abs() < 1e-9, "{s:?}");
        assert!((s.translation_m.max - 0.1).abs() < 1e-9);
        assert!((s.translation_m.std - 0.05).abs() < 1e-9);
        assert!((s.rotation_deg.max - 0.1f64.to_degrees()).abs() < 1e-9);
        let far = parse_relations(Path::new("r"), "10 13 1 0 0 0 0 0\n").unwrap();
        let err = score_relations(Path::new("r"), &far, &poses)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("r:1:") && err.contains("13.000000"),
            "{err}"
        );
    }

    #[test]
    fn relations_round_trip() {
        let relations = [Relation {
            t1: 976052905.167303,
            t2: 976052911.885496,
            motion: Pose2::new(-0.05699, -0.12843, -1.68221),
            line: 2,
        }];
        let mut text = Vec::new();
        write_relations(&mut text, &["test".into()], &relations).unwrap();
        let text = String::from_utf8(text).unwrap();
        assert!(text.starts_with("# test\n976052905.167303 976052911.885496 -0.056990000"));
        assert_eq!(parse_relations(Path::new("r"), &text).unwrap(), relations);
        let err = parse_relations(Path::new("r"), "\n1 2 3 4 0 0 0 nan\n")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("r:2:") && err.contains("(yaw)"), "{err}");
    }
}
