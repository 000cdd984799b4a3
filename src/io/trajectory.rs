//! Trajectories and the relations that score them, as text.
//!
//! - **TUM** trajectories (the format of the TUM RGB-D benchmark, read by `evo`): one pose
//!   per line, `t x y z qx qy qz qw` (seconds, metres, a unit quaternion); planar poses
//!   have `z = qx = qy = 0`, `qz = sin(θ/2)`, `qw = cos(θ/2)`.
//! - **Relations** in the Freiburg SLAM-evaluation format (Kümmerle et al. 2009, the
//!   `intel.relations` file): one line `t1 t2 x y z roll pitch yaw` per relation, the motion
//!   from the pose at time `t1` to the pose at time `t2` expressed in the frame of the
//!   first (metres, radians; `z`, `roll`, `pitch` are 0 in 2-D).
//!
//! Times are written with six decimals, poses with nine significant decimals, so that a
//! reader gets the times back exactly as [`f64`]s parsed from the same text.

use std::fmt::Write as _;
use std::path::Path;

use crate::error::{Error, Result};
use crate::scan::{wrap_angle, Pose2};

/// One relation: the motion from the pose at `t1` to the pose at `t2`, in the first
/// pose's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relation {
    /// Time of the first pose, seconds.
    pub t1: f64,
    /// Time of the second pose, seconds.
    pub t2: f64,
    /// The second pose in the first's frame (`theta` wrapped into (−π, π]).
    pub motion: Pose2,
}

/// `b` in the frame of `a`: the motion `a⁻¹ ⊕ b`, heading wrapped into (−π, π].
pub fn between(a: &Pose2, b: &Pose2) -> Pose2 {
    let (s, c) = a.theta.sin_cos();
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    Pose2::new(
        c * dx + s * dy,
        -s * dx + c * dy,
        wrap_angle(b.theta - a.theta),
    )
}

/// The TUM text of `poses`, `(time, pose)` in order, after `header` as `#` comment lines.
pub fn write_tum(header: &[String], poses: &[(f64, Pose2)]) -> String {
    let mut out = comments(header);
    for (t, p) in poses {
        let half = wrap_angle(p.theta) / 2.0;
        let _ = writeln!(
            out,
            "{t:.6} {:.9} {:.9} 0 0 0 {:.9} {:.9}",
            p.x,
            p.y,
            half.sin(),
            half.cos()
        );
    }
    out
}

/// The Freiburg relations text of `relations`, after `header` as `#` comment lines.
pub fn write_relations(header: &[String], relations: &[Relation]) -> String {
    let mut out = comments(header);
    for r in relations {
        let _ = writeln!(
            out,
            "{:.6} {:.6} {:.9} {:.9} 0.000000 0.000000 0.000000 {:.9}",
            r.t1, r.t2, r.motion.x, r.motion.y, r.motion.theta
        );
    }
    out
}

/// Parses a relations file (`t1 t2 x y z roll pitch yaw` lines; blank lines and `#`
/// comments are skipped). `path` names the file in errors; z, roll and pitch must be
/// numbers and are not used.
pub fn parse_relations(path: &Path, text: &str) -> Result<Vec<Relation>> {
    const NAMES: [&str; 8] = ["t1", "t2", "x", "y", "z", "roll", "pitch", "yaw"];
    let mut out = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let tokens: Vec<&str> = line.split_ascii_whitespace().collect();
        if tokens.first().is_none_or(|t| t.starts_with('#')) {
            continue;
        }
        let error = |message: String| Error::Parse {
            path: path.to_path_buf(),
            line: index + 1,
            message,
        };
        if tokens.len() != NAMES.len() {
            return Err(error(format!(
                "a relation has {} fields ({}); the line has {}",
                NAMES.len(),
                NAMES.join(" "),
                tokens.len()
            )));
        }
        let mut values = [0.0; 8];
        for (k, (token, name)) in tokens.iter().zip(NAMES).enumerate() {
            values[k] = token
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    error(format!(
                        "field {} ({name}): {} is not a finite number",
                        k + 1,
                        super::quote(token)
                    ))
                })?;
        }
        out.push(Relation {
            t1: values[0],
            t2: values[1],
            motion: Pose2::new(values[2], values[3], values[7]),
        });
    }
    Ok(out)
}

fn comments(header: &[String]) -> String {
    let mut out = String::new();
    for line in header {
        let _ = writeln!(out, "# {line}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn between_inverts_compose() {
        let a = Pose2::new(1.0, 2.0, 2.5);
        let local = Pose2::new(0.3, -0.4, 1.0);
        let b = a.compose(&local);
        let m = between(&a, &b);
        assert!(
            (m.x - 0.3).abs() < 1e-12 && (m.y + 0.4).abs() < 1e-12,
            "{m:?}"
        );
        assert!((m.theta - 1.0).abs() < 1e-12);
    }

    #[test]
    fn relations_round_trip_and_errors_name_the_field() {
        let relations = [Relation {
            t1: 976052905.167303,
            t2: 976052911.885496,
            motion: Pose2::new(-0.05699, -0.12843, -1.68221),
        }];
        let text = write_relations(&["test".into()], &relations);
        assert!(text.starts_with("# test\n976052905.167303 976052911.885496 -0.056990000"));
        let back = parse_relations(Path::new("r"), &text).unwrap();
        assert_eq!(back, relations);
        for (line, want) in [
            ("1 2 3 4 0 0 0", "a relation has 8 fields"),
            (
                "1 2 3 x 0 0 0 1",
                "field 4 (y): \"x\" is not a finite number",
            ),
            ("1 2 3 4 0 0 0 nan", "field 8 (yaw)"),
        ] {
            match parse_relations(Path::new("r"), &format!("\n{line}\n")) {
                Err(Error::Parse {
                    line: 2, message, ..
                }) => {
                    assert!(message.contains(want), "{message}")
                }
                other => panic!("{line}: {other:?}"),
            }
        }
    }

    #[test]
    fn tum_quaternions() {
        let text = write_tum(
            &[],
            &[(1.5, Pose2::new(1.0, 2.0, std::f64::consts::PI / 2.0))],
        );
        let fields: Vec<f64> = text
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        assert_eq!(fields[..6], [1.5, 1.0, 2.0, 0.0, 0.0, 0.0]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((fields[6] - h).abs() < 1e-9 && (fields[7] - h).abs() < 1e-9);
    }
}
