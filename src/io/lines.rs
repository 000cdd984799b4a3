//! conegrid's line format: one scan of any range sensor per line.
//!
//! ```text
//! # comment lines start with '#'; blank lines are ignored
//! S <t> <x> <y> <theta> <sensor> <r_1> ... <r_n>
//! ```
//!
//! Fields are separated by spaces or tabs; CRLF line endings are accepted.
//!
//! - `t`: timestamp in seconds. It must be finite but is otherwise not interpreted: scans
//!   are used in line order.
//! - `x`, `y` (metres) and `theta` (radians, counter-clockwise from +x): the pose of the
//!   **robot base** in the map frame, all finite. Unlike CARMEN logs, which give the
//!   laser's own pose, the sensor's mount on the robot is applied to this pose.
//! - `sensor`: the name of one of the robot's sensors, or its 0-based index.
//! - `r_1 ... r_n`: the ranges in metres, one per beam of that sensor, in the sensor's beam
//!   order; at least one. Each is a number, where `nan` and `inf` (or any value the
//!   sensor cannot measure) are no-returns that clear free space, or `-` for a beam that
//!   reported nothing at all, which is skipped. Whether `n` matches the sensor's beam
//!   count is checked when the scan is quantized, not here.
//!
//! This module also writes the format (for [`super::write_log`]): the pose to six
//! decimals with the heading wrapped into (−π, π], the ranges to five, `inf` for a
//! no-return.
//!
//! Example, a robot with a five-beam sonar ring called `sonar` and an IR sensor:
//!
//! ```text
//! # t      x     y     theta  sensor  ranges
//! S 0.00   1.20  0.50  0.000  sonar   2.31 1.08 nan 0.95 -
//! S 0.10   1.25  0.50  0.010  1       0.42
//! ```

use super::{Fields, LogRecord};
use crate::scan::{wrap_angle, Pose2, Scan};
use std::fmt::Write as _;

/// Parses one line (already split into fields, not blank, not a comment) of a
/// line-format log.
pub(super) fn parse_line(tokens: &[&str], sensor_names: &[String]) -> Result<Option<Scan>, String> {
    if tokens.first().copied() != Some("S") {
        let record = tokens.first().copied().unwrap_or_default();
        return Err(format!(
            "{} is not a record of the line format, whose scan lines start with S \
             (the log's first line made it a line-format log)",
            super::quote(record)
        ));
    }
    let f = Fields::new("S", tokens);
    let time = f.finite(1, "t", "the timestamp must be finite")?;
    let x = f.finite(2, "x", "the pose must be finite")?;
    let y = f.finite(3, "y", "the pose must be finite")?;
    let theta = f.finite(4, "theta", "the pose must be finite")?;
    let sensor = resolve_sensor(&f, 5, sensor_names)?;
    let first_range = 6;
    if f.len() <= first_range {
        return Err(format!(
            "S: no ranges after the sensor (field {}); a scan needs at least one",
            first_range
        ));
    }
    let ranges = (first_range..f.len())
        .map(|i| match tokens.get(i).copied() {
            Some("-") => Ok(None),
            _ => f.range(i, i - first_range).map(Some),
        })
        .collect::<Result<_, _>>()?;
    Ok(Some(Scan {
        pose: Pose2::new(x, y, theta),
        sensor,
        layout: None,
        line_max_range: None,
        ranges,
        time: Some(time),
    }))
}

/// The comment that heads a written line-format log: what the fields are.
pub(super) fn write_header(out: &mut String) {
    out.push_str("# S t x y theta sensor r_1 .. r_n   (robot base pose; inf = no return)\n");
}

/// Appends `record` as one `S` line.
pub(super) fn write_scan(out: &mut String, record: &LogRecord) {
    let p = record.pose;
    let _ = write!(
        out,
        "S {:.3} {:.6} {:.6} {:.6} {}",
        record.t,
        p.x,
        p.y,
        wrap_angle(p.theta),
        record.sensor
    );
    for &r in record.ranges {
        super::write_range(out, r);
    }
    out.push('\n');
}

/// The sensor named by field `i`: a name from `names` or an index into it. Names come
/// first, so a sensor may be called "2".
fn resolve_sensor(f: &Fields, i: usize, names: &[String]) -> Result<usize, String> {
    let token = f.token(i, &"sensor")?;
    if let Some(index) = names.iter().position(|name| name == token) {
        return Ok(index);
    }
    let known = if names.is_empty() {
        "the robot has no sensors".to_string()
    } else {
        let list: Vec<String> = names.iter().map(|n| format!("{n:?}")).collect();
        format!(
            "known sensors: {} (or an index 0 to {})",
            list.join(", "),
            names.len() - 1
        )
    };
    let detail = match token.parse::<usize>() {
        Ok(index) if index < names.len() => return Ok(index),
        Ok(index) => format!("sensor index {index} is out of range; {known}"),
        Err(_) => format!("unknown sensor {}; {known}", super::quote(token)),
    };
    Err(f.error(i, &"sensor", &detail))
}

#[cfg(test)]
mod tests {
    use super::super::{parse_log, LogData, LogFormat, ReadOptions};
    use crate::error::{Error, Result};
    use crate::scan::Pose2;
    use std::path::Path;

    fn sensors() -> Vec<String> {
        vec!["sonar".to_string(), "ir".to_string(), "7".to_string()]
    }

    fn parse(text: &str) -> Result<LogData> {
        parse_log(
            Path::new("robot.txt"),
            text.as_bytes(),
            &sensors(),
            &ReadOptions::default(),
        )
    }

    fn parse_error(text: &str) -> (usize, String) {
        match parse(text) {
            Err(Error::Parse { line, message, .. }) => (line, message),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn scans_by_name_and_index() {
        let text = "# t x y theta sensor ranges\n\
                    S 0.00 1.20 0.50 0.000 sonar 2.31 1.08 nan 0.95 -\n\
                    \n\
                    S\t0.10\t1.25\t0.50\t0.010\t1\t0.42\r\n\
                    S 0.20 -1 -2 -3.5 7 inf -inf -\n\
                    S 0.30 0 0 0 2 0\n";
        let data = parse(text).unwrap();
        assert_eq!(data.format, LogFormat::Lines);
        assert_eq!(data.origins, vec![2, 4, 5, 6]);
        assert_eq!(data.ignored_lines, 2);

        let sonar = &data.scans[0];
        assert_eq!(sonar.pose, Pose2::new(1.2, 0.5, 0.0));
        assert_eq!(sonar.sensor, 0);
        assert_eq!(sonar.layout, None);
        assert_eq!(sonar.line_max_range, None);
        assert_eq!(sonar.ranges.len(), 5);
        assert_eq!(sonar.ranges[..2], [Some(2.31), Some(1.08)]);
        assert!(sonar.ranges[2].unwrap().is_nan());
        assert_eq!(sonar.ranges[3..], [Some(0.95), None]);

        assert_eq!(data.scans[1].sensor, 1);
        assert_eq!(data.scans[1].ranges, vec![Some(0.42)]);
        // "7" is a sensor's name, which wins over index 7 (there is none).
        assert_eq!(data.scans[2].sensor, 2);
        assert_eq!(data.scans[2].pose, Pose2::new(-1.0, -2.0, -3.5));
        assert_eq!(
            data.scans[2].ranges,
            vec![Some(f32::INFINITY), Some(f32::NEG_INFINITY), None]
        );
        assert_eq!(data.scans[3].sensor, 2);
    }

    #[test]
    fn errors_name_the_field() {
        let cases = [
            (
                "S 0 1 2 3 lidar 1",
                "S: field 6 (sensor): unknown sensor \"lidar\"; known sensors: \"sonar\", \"ir\", \"7\" (or an index 0 to 2)",
            ),
            ("S 0 1 2 3 3 1", "S: field 6 (sensor): sensor index 3 is out of range"),
            ("S 0 1 2 3 sonar", "S: no ranges after the sensor (field 6)"),
            ("S 0 1 2 3", "S: field 6 (sensor) is missing"),
            ("S 0 1 2", "S: field 5 (theta) is missing"),
            ("S nan 1 2 3 sonar 1", "S: field 2 (t): t is NaN; the timestamp must be finite"),
            ("S 0 inf 2 3 sonar 1", "S: field 3 (x): x is infinite; the pose must be finite"),
            ("S 0 1 2 3x sonar 1", "S: field 5 (theta): \"3x\" is not a number"),
            ("S 0 1 2 3 sonar 1 -- 3", "S: field 8 (range 2): \"--\" is not a number"),
            (
                "FLASER 1 1 0 0 0",
                "\"FLASER\" is not a record of the line format",
            ),
        ];
        for (line, expected) in cases {
            let (number, message) = parse_error(&format!("S 0 0 0 0 ir 1\n{line}\n"));
            assert_eq!(number, 2);
            assert!(
                message.contains(expected),
                "{line}\n  gave: {message}\n  want: {expected}"
            );
        }
    }

    #[test]
    fn no_sensors_configured() {
        let result = parse_log(
            Path::new("robot.txt"),
            b"S 0 0 0 0 0 1\n",
            &[],
            &ReadOptions::default(),
        );
        match result {
            Err(Error::Parse { message, .. }) => {
                assert!(message.contains("the robot has no sensors"), "{message}")
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
    }
}
