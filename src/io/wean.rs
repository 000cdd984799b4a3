//! CMU Wean Hall logs (the CMU 16-833 localization data, "courtesy of Mike Montemerlo"):
//! laser lines and odometry lines, lengths in centimetres.
//!
//! ```text
//! O x y theta ts
//! L x y theta xl yl thetal r_1 .. r_180 ts
//! ```
//!
//! - `x y theta`: the robot pose in the odometry frame (cm, cm, radians); on `L` lines it is
//!   interpolated to the scan's time. `xl yl thetal`: the laser's pose in the same frame,
//!   25 cm ahead of the robot.
//! - `r_1 .. r_180`: ranges in cm (whole or decimal), 1° apart, counter-clockwise from the
//!   right: beam `i` at −90° + i°. Readings of 8183 cm and more are the SICK laser's "no
//!   return" and become infinite (they clear free space to the sensor's max range).
//! - `ts`: seconds since the start of the run; it becomes [`Scan::time`].
//!
//! Each `L` line is one scan at the laser's pose with sensor index 0, as in CARMEN logs,
//! so the `lidar` preset maps it. `O` lines are checked (five numbers) and counted as lines
//! without a scan: the `L` lines carry the odometry already.

use std::f64::consts::FRAC_PI_2;

use super::Fields;
use crate::scan::{FanLayout, Pose2, Scan};

/// Beams per `L` line.
pub const BEAMS: usize = 180;
/// Ranges at or beyond this many cm are no-returns.
pub const NO_RETURN_CM: f64 = 8183.0;
/// Fields of an `L` line: the name, two poses, the ranges, the time.
const L_FIELDS: usize = 1 + 6 + BEAMS + 1;
/// Fields of an `O` line.
const O_FIELDS: usize = 5;
/// Metres per centimetre.
const CM: f64 = 0.01;

const POSE_MUST_BE_FINITE: &str = "the pose must be finite";

/// Parses one Wean Hall line (split into fields, not blank, not a comment).
pub(super) fn parse_line(tokens: &[&str]) -> Result<Option<Scan>, String> {
    match tokens.first().copied() {
        Some("L") => parse_laser(tokens).map(Some),
        Some("O") => {
            let f = Fields::new("O", tokens);
            check_field_count(&f, O_FIELDS, "x y theta ts")?;
            for (i, name) in ["x", "y", "theta", "ts"].iter().enumerate() {
                f.finite(i + 1, name, "odometry must be finite")?;
            }
            Ok(None)
        }
        Some(record) => Err(format!(
            "{} is not a Wean Hall record, which are L (laser) and O (odometry) lines \
             (the log's first line made it a Wean Hall log)",
            super::quote(record)
        )),
        None => Ok(None),
    }
}

fn check_field_count(f: &Fields, expected: usize, layout: &str) -> Result<(), String> {
    if f.len() == expected {
        return Ok(());
    }
    Err(format!(
        "{}: the line has {} fields; a {} line has {expected} ({} {layout})",
        f.record,
        f.len(),
        f.record,
        f.record
    ))
}

fn parse_laser(tokens: &[&str]) -> Result<Scan, String> {
    let f = Fields::new("L", tokens);
    check_field_count(&f, L_FIELDS, "x y theta xl yl thetal r_1 .. r_180 ts")?;
    for (i, name) in ["x", "y", "theta"].iter().enumerate() {
        f.finite(i + 1, name, POSE_MUST_BE_FINITE)?;
    }
    let xl = f.finite(4, "xl", POSE_MUST_BE_FINITE)?;
    let yl = f.finite(5, "yl", POSE_MUST_BE_FINITE)?;
    let thetal = f.finite(6, "thetal", POSE_MUST_BE_FINITE)?;
    let first_range = 7;
    let ranges = (0..BEAMS)
        .map(|beam| {
            let cm = f.range(first_range + beam, beam)? as f64;
            // NaN and negative readings stay what they are: no-returns for the quantizer.
            Ok(Some(if cm >= NO_RETURN_CM {
                f32::INFINITY
            } else {
                (cm * CM) as f32
            }))
        })
        .collect::<Result<Vec<_>, String>>()?;
    let time = f.finite(L_FIELDS - 1, "ts", "the timestamp must be finite")?;
    Ok(Scan {
        pose: Pose2::new(xl * CM, yl * CM, thetal),
        sensor: 0,
        layout: Some(FanLayout {
            start: -FRAC_PI_2,
            increment: 1f64.to_radians(),
        }),
        line_max_range: None,
        ranges,
        time: Some(time),
    })
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{assert_second_line_errors, shared_dataset};
    use super::super::{parse_log, read_log, LogData, LogFormat, ReadOptions};
    use super::*;
    use crate::error::Result;
    use std::path::Path;

    fn parse(text: &str) -> Result<LogData> {
        parse_log(
            Path::new("w.log"),
            text.as_bytes(),
            &[],
            &ReadOptions::default(),
        )
    }

    fn laser_line(ranges: &str) -> String {
        format!("L 100 200 0.5 110 205 0.5 {ranges} 1.25")
    }

    fn ranges(cm: &str) -> String {
        vec![cm; BEAMS].join(" ")
    }

    #[test]
    fn fixture_slice() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/wean-robotdata1-head.log");
        let data = read_log(&path, &[], &ReadOptions::default()).unwrap();
        assert_eq!(data.format, LogFormat::Wean);
        assert_eq!(data.scans.len(), 39);
        assert_eq!(data.ignored_lines, 120 - 39);
        assert_eq!(data.origins[..2], [1, 6]);
        let first = &data.scans[0];
        // L -94.234001 -139.953995 -1.342158 -88.567719 -164.303391 -1.342158 66 66 ... 70 0.025466
        assert!((first.pose.x - -0.88567719).abs() < 1e-12);
        assert!((first.pose.y - -1.64303391).abs() < 1e-12);
        assert_eq!(first.pose.theta, -1.342158);
        assert_eq!(first.time, Some(0.025466));
        assert_eq!(first.ranges.len(), BEAMS);
        assert_eq!(first.ranges[0], Some(0.66));
        assert_eq!(first.ranges[179], Some(0.70));
        let layout = first.layout.unwrap();
        assert!((layout.start.to_degrees() + 90.0).abs() < 1e-12);
    }

    #[test]
    fn units_and_no_returns() {
        let text = laser_line(&ranges("8183")).replacen("8183", "250.5", 1);
        let data = parse(&format!("O 1 2 3 0.1\n{text}\n")).unwrap();
        let scan = &data.scans[0];
        assert_eq!(scan.pose, Pose2::new(1.1, 2.05, 0.5));
        assert_eq!(scan.ranges[0], Some(2.505));
        assert_eq!(scan.ranges[1], Some(f32::INFINITY));
        assert_eq!(data.ignored_lines, 1);
    }

    #[test]
    fn malformed_lines_name_line_and_field() {
        let good = laser_line(&ranges("100"));
        let cases = [
            (
                "O 1 2 3".to_string(),
                "O: the line has 4 fields; a O line has 5",
            ),
            (
                "O 1 2 x 4".to_string(),
                "O: field 4 (theta): \"x\" is not a number",
            ),
            ("O 1 2 3 nan".to_string(), "O: field 5 (ts): ts is NaN"),
            (
                good.replacen(" 100 ", " ", 1),
                "L: the line has 187 fields; a L line has 188",
            ),
            (
                good.replacen("L 100", "L inf", 1),
                "L: field 2 (x): x is infinite",
            ),
            (
                good.replacen(" 205 ", " y ", 1),
                "L: field 6 (yl): \"y\" is not a number",
            ),
            (
                good.replacen("0.5 100 ", "0.5 1oo ", 1),
                "L: field 8 (range 1): \"1oo\" is not a number",
            ),
            (
                good.replacen("1.25", "t", 1),
                "L: field 188 (ts): \"t\" is not a number",
            ),
            (
                "FLASER 1 2".to_string(),
                "\"FLASER\" is not a Wean Hall record",
            ),
        ];
        assert_second_line_errors(&good, &cases);
    }

    /// The five whole logs in shared/datasets, where present.
    #[test]
    fn full_logs() {
        for (k, (scans, odometry)) in [
            (713, 1505),
            (2251, 3126),
            (1241, 1735),
            (600, 823),
            (954, 1262),
        ]
        .into_iter()
        .enumerate()
        {
            let Some(path) =
                shared_dataset(&format!("cmu-wean-hall-odometry/robotdata{}.log", k + 1))
            else {
                continue;
            };
            let data = read_log(&path, &[], &ReadOptions::default()).unwrap();
            assert_eq!(data.format, LogFormat::Wean);
            assert_eq!(data.scans.len(), scans, "{}", path.display());
            assert_eq!(data.ignored_lines, odometry);
        }
    }
}
