//! CARMEN log records: `FLASER` and `ROBOTLASER1` lines become scans.
//!
//! ```text
//! FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp
//! ROBOTLASER1 laser_type start_angle fov angular_resolution maximum_range accuracy remission_mode
//!     n r_1 .. r_n n_rem rem_1 .. rem_n_rem laser_x laser_y laser_theta robot_x robot_y robot_theta
//!     tv rv forward_safety_dist side_safety_dist turn_axis timestamp hostname logger_timestamp
//! ```
//!
//! (ROBOTLASER1 is one line; it is wrapped here.) Both records give the pose of the laser
//! itself, so scans read here carry the laser pose with sensor index 0, and the robot's
//! sensor 0 should have a zero mount. FLASER lines carry no beam angles; they are set the
//! way CARMEN's own reader guesses them from the beam count (see
//! [`guess_angle_increment`]). ROBOTLASER1 lines give start angle, resolution and maximum
//! range, which the scan carries as [`FanLayout`] and `line_max_range`.
//!
//! This module also writes FLASER lines (for [`super::write_log`]), which this reader and
//! CARMEN's read back with the beam angles the simulated laser had.
//!
//! The reader is strict about what mapping uses (the count, every range, the laser pose,
//! ROBOTLASER1's angles and maximum range) and lenient about the end of the line: odometry,
//! timestamps and host name may be missing, as they are in some older logs. Fields that
//! are present are still checked up to the last timestamp before the host name, because a
//! line whose count does not match its ranges shows up exactly there: its host name
//! slides into a numeric field. More fields than the record defines are an error for the
//! same reason.
//!
//! Ranges are kept as written, NaN, infinite, zero and negative values included: they are
//! no-returns, which the quantizer handles. Every other record type (`ODOM`, `NEFF`,
//! `PARAM`, `SYNC`, `TRUEPOS`, `RAWLASER1`, the rear laser's `RLASER`, ...) is ignored, but
//! a line whose first field cannot be a record name is an error: the file is probably
//! not a CARMEN log.

use std::f64::consts::{FRAC_PI_2, PI};
use std::fmt::Write as _;

use super::{Fields, LogRecord};
use crate::error::Error;
use crate::scan::{wrap_angle, FanLayout, Pose2, Scan};
use crate::sensor::{BeamLayout, BeamShape, Robot, Sensor};

/// Why a pose field must be finite, for error messages.
const POSE_MUST_BE_FINITE: &str = "the laser pose must be finite";

/// Fields after a FLASER's ranges. The first three (the laser pose) are required.
const FLASER_TAIL: [&str; 9] = [
    "x",
    "y",
    "theta",
    "odom_x",
    "odom_y",
    "odom_theta",
    "ipc_timestamp",
    "hostname",
    "logger_timestamp",
];

/// Fields after a ROBOTLASER1's remissions. The first three (the laser pose) are required.
const ROBOTLASER_TAIL: [&str; 14] = [
    "laser_x",
    "laser_y",
    "laser_theta",
    "robot_x",
    "robot_y",
    "robot_theta",
    "tv",
    "rv",
    "forward_safety_dist",
    "side_safety_dist",
    "turn_axis",
    "timestamp",
    "hostname",
    "logger_timestamp",
];

/// Parses one CARMEN line (already split into fields, not blank, not a comment):
/// `Ok(Some(scan))` for a laser scan, `Ok(None)` for a record without one.
pub(super) fn parse_line(tokens: &[&str]) -> Result<Option<Scan>, String> {
    match tokens.first().copied() {
        Some("FLASER") => parse_flaser(tokens).map(Some),
        Some("ROBOTLASER1") => parse_robotlaser1(tokens).map(Some),
        Some(record) if is_record_name(record) => Ok(None),
        Some(record) => Err(format!(
            "{} is not a CARMEN record name (such as FLASER or ODOM); is this a CARMEN log?",
            super::quote(record)
        )),
        None => Ok(None),
    }
}

/// CARMEN record names are upper-case identifiers (`FLASER`, `ROBOTLASER1`, `GPSNMEA`).
fn is_record_name(token: &str) -> bool {
    let mut chars = token.chars();
    chars.next().is_some_and(|c| c.is_ascii_uppercase())
        && chars.all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_')
}

/// The angle between neighbouring beams of an `n`-beam FLASER scan, as CARMEN's
/// `carmen_laser_guess_angle_increment` guesses it: the beam counts of the SICK LMS modes
/// (1°, 0.5°, 0.25°, with or without the last beam) and otherwise a 180° fan. The first
/// beam points at −π/2 relative to the laser heading.
pub fn guess_angle_increment(n: usize) -> f64 {
    match n {
        180 | 181 => PI / 180.0,
        360 | 361 => PI / 360.0,
        400 | 401 => PI / 720.0,
        // One beam spans no angle (CARMEN would divide by zero).
        0 | 1 => 0.0,
        _ => PI / (n - 1) as f64,
    }
}

/// The one laser of a robot whose scans FLASER lines can hold, or why there is none.
pub(super) fn flaser_laser(robot: &Robot) -> Result<&Sensor, Error> {
    match robot.sensors.as_slice() {
        [laser] => Ok(laser),
        sensors => Err(Error::Config(format!(
            "a CARMEN log holds one laser; the robot has {} sensors (the lines format holds any sensor)",
            sensors.len()
        ))),
    }
}

/// Appends `record`, measured by `laser`, as one FLASER line: the laser's own pose (the
/// robot pose composed with the mount), no-returns as the laser's maximum range (CARMEN
/// lasers log that for "no echo"), and the record's time for both timestamps.
///
/// FLASER lines carry no beam angles, so the laser must be a ray fan whose beams start at
/// −90° with the increment [`guess_angle_increment`] gives for its beam count; otherwise
/// the reader would put the ranges at other angles, and this is [`Error::Config`].
pub(super) fn write_flaser(
    out: &mut String,
    record: &LogRecord,
    laser: &Sensor,
) -> Result<(), Error> {
    let n = record.ranges.len();
    let as_guessed = match (&laser.shape, &laser.layout) {
        (
            BeamShape::Ray,
            BeamLayout::Fan {
                start, increment, ..
            },
        ) => {
            (start + FRAC_PI_2).abs() < 1e-9 && (increment - guess_angle_increment(n)).abs() < 1e-9
        }
        _ => false,
    };
    if !as_guessed {
        return Err(Error::Config(format!(
            "a CARMEN log cannot hold sensor {:?}: it is not a planar lidar whose {n} beams start at -90° with the increment CARMEN assumes for {n} beams (the lines format holds any sensor)",
            laser.name
        )));
    }
    let p = record.pose.compose(&laser.mount);
    let theta = wrap_angle(p.theta);
    let _ = write!(out, "FLASER {n}");
    for &r in record.ranges {
        super::write_range(out, if r.is_finite() { r } else { laser.max_range });
    }
    let _ = writeln!(
        out,
        " {x:.6} {y:.6} {theta:.6} {x:.6} {y:.6} {theta:.6} {t:.3} sim {t:.3}",
        x = p.x,
        y = p.y,
        t = record.t
    );
    Ok(())
}

/// Appends `scan`, read from a CARMEN log, as one FLASER line at `pose` (the laser's pose)
/// and time `t`: the scan's own ranges, written so that they read back as the same `f32`s,
/// `t` with six decimals in both timestamp fields. Only what a FLASER line read in gives
/// can be written back: a scan whose beam angles are CARMEN's guess for its beam count and
/// which has no maximum range of its own; anything else is [`Error::Config`].
pub fn write_scan_flaser(out: &mut String, scan: &Scan, pose: Pose2, t: f64) -> Result<(), Error> {
    let n = scan.ranges.len();
    let guessed = FanLayout {
        start: -PI / 2.0,
        increment: guess_angle_increment(n),
    };
    if scan.layout != Some(guessed) || scan.line_max_range.is_some() || n == 0 {
        return Err(Error::Config(format!(
            "a FLASER line cannot hold this {n}-beam scan: only scans read from FLASER lines \
             (beams from -90° at CARMEN's increment for their count, no maximum range of \
             their own) can be written back"
        )));
    }
    let _ = write!(out, "FLASER {n}");
    for r in &scan.ranges {
        match r {
            Some(r) => {
                let _ = write!(out, " {r}");
            }
            // A beam a log did not report is no reading at all; CARMEN has no such value,
            // and a no-return is the nearest.
            None => out.push_str(" inf"),
        }
    }
    let theta = wrap_angle(pose.theta);
    let _ = writeln!(
        out,
        " {x:.9} {y:.9} {theta:.9} {x:.9} {y:.9} {theta:.9} {t:.6} conegrid {t:.6}",
        x = pose.x,
        y = pose.y,
    );
    Ok(())
}

fn parse_flaser(tokens: &[&str]) -> Result<Scan, String> {
    let f = Fields::new("FLASER", tokens);
    let n = beam_count(&f, 1, "count")?;
    let first_range = 2;
    check_values_after_count(&f, "ranges", n, first_range, 3, "the laser pose x y theta")?;
    let ranges = parse_ranges(&f, first_range, n)?;
    let (pose, time) = parse_tail(&f, first_range + n, &FLASER_TAIL)?;
    Ok(Scan {
        pose,
        sensor: 0,
        layout: Some(FanLayout {
            start: -PI / 2.0,
            increment: guess_angle_increment(n),
        }),
        line_max_range: None,
        ranges,
        time,
    })
}

fn parse_robotlaser1(tokens: &[&str]) -> Result<Scan, String> {
    let f = Fields::new("ROBOTLASER1", tokens);
    f.number(1, "laser_type")?;
    let start = f.finite(2, "start_angle", "beam angles must be finite")?;
    f.number(3, "fov")?;
    let increment = f.finite(4, "angular_resolution", "beam angles must be finite")?;
    let max_range = f.finite(5, "maximum_range", "it must be finite and > 0")?;
    if max_range <= 0.0 {
        return Err(f.error(5, &"maximum_range", &format_args!("{max_range} is not > 0")));
    }
    f.number(6, "accuracy")?;
    f.number(7, "remission_mode")?;

    let n = beam_count(&f, 8, "num_readings")?;
    let first_range = 9;
    // The ranges are followed at least by the remission count and the laser pose.
    check_values_after_count(
        &f,
        "ranges",
        n,
        first_range,
        4,
        "num_remissions and the laser pose laser_x laser_y laser_theta",
    )?;
    let ranges = parse_ranges(&f, first_range, n)?;

    let remission_count_at = first_range + n;
    let n_rem = f.count(remission_count_at, "num_remissions")?;
    let first_remission = remission_count_at + 1;
    check_values_after_count(
        &f,
        "remissions",
        n_rem,
        first_remission,
        3,
        "the laser pose laser_x laser_y laser_theta",
    )?;
    // Remissions (reflectance) play no part in mapping, but must be numbers: a
    // non-number there means the counts and the fields do not line up.
    for k in 0..n_rem {
        let name = format!("remission {}", k + 1);
        f.number(first_remission + k, &name)?;
    }
    let (pose, time) = parse_tail(&f, first_remission + n_rem, &ROBOTLASER_TAIL)?;
    Ok(Scan {
        pose,
        sensor: 0,
        layout: Some(FanLayout { start, increment }),
        line_max_range: Some(max_range),
        ranges,
        time,
    })
}

/// The number of beams at field `i`: a positive integer.
fn beam_count(f: &Fields, i: usize, name: &str) -> Result<usize, String> {
    let n = f.count(i, name)?;
    if n == 0 {
        return Err(f.error(i, &name, &"scan with no beams"));
    }
    Ok(n)
}

/// Checks, before anything is allocated from the untrusted count `n` at field `first - 1`,
/// that the line has the `n` values it announces plus the `required` fields that must
/// follow them (described by `then`).
fn check_values_after_count(
    f: &Fields,
    what: &str,
    n: usize,
    first: usize,
    required: usize,
    then: &str,
) -> Result<(), String> {
    let present = f.len().saturating_sub(first);
    if present >= n && present - n >= required {
        return Ok(());
    }
    Err(format!(
        "{} declares {n} {what} but the line has {present} values after the count; \
         it needs at least {}: the {what}, then {then}",
        f.record,
        n.saturating_add(required)
    ))
}

fn parse_ranges(f: &Fields, first: usize, n: usize) -> Result<Vec<Option<f32>>, String> {
    (0..n)
        .map(|beam| f.range(first + beam, beam).map(Some))
        .collect()
}

/// Parses the fields after the scan data, named by `tail`: the laser pose (required,
/// finite), then optional fields that must be numbers if present, except the host name
/// and the logger timestamp after it, which are not interpreted. Returns the pose and,
/// where the line has it, the IPC timestamp.
fn parse_tail(f: &Fields, first: usize, tail: &[&str]) -> Result<(Pose2, Option<f64>), String> {
    let present = f.len().saturating_sub(first);
    if present > tail.len() {
        return Err(format!(
            "{} has {present} values after its scan data, more than the {} it defines ({}); \
             does the count match the ranges?",
            f.record,
            tail.len(),
            tail.join(" ")
        ));
    }
    let x = f.finite(first, tail[0], POSE_MUST_BE_FINITE)?;
    let y = f.finite(first + 1, tail[1], POSE_MUST_BE_FINITE)?;
    let theta = f.finite(first + 2, tail[2], POSE_MUST_BE_FINITE)?;
    let numeric = tail.iter().take_while(|name| **name != "hostname");
    let mut time = None;
    for (k, name) in numeric.enumerate().skip(3).take(present.saturating_sub(3)) {
        // A bad value here almost always means a miscounted line.
        let value = f.number(first + k, name).map_err(|e| {
            format!("{e}; does the count match the number of values that follow it?")
        })?;
        if name.ends_with("timestamp") && value.is_finite() {
            time = Some(value);
        }
    }
    Ok((Pose2::new(x, y, theta), time))
}

#[cfg(test)]
mod tests {
    use super::super::{parse_log, LogData, LogFormat, ReadOptions};
    use super::*;
    use crate::error::{Error, Result};
    use std::path::Path;

    fn parse(text: &str) -> Result<LogData> {
        parse_log(
            Path::new("t.log"),
            text.as_bytes(),
            &[],
            &ReadOptions::default(),
        )
    }

    fn parse_error(text: &str) -> (usize, String) {
        match parse(text) {
            Err(Error::Parse { line, message, .. }) => (line, message),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    /// An `n`-beam FLASER line as CARMEN writes it, ranges 1.00, 1.01, ...
    fn flaser(n: usize, pose: &str) -> String {
        let ranges: Vec<String> = (0..n)
            .map(|i| format!("{:.2}", 1.0 + i as f64 * 0.01))
            .collect();
        format!(
            "FLASER {n} {} {pose} 0.6 -0.03 -0.35 32.9068 pippo 32.9068",
            ranges.join(" ")
        )
    }

    fn assert_close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} != {b}");
    }

    #[test]
    fn flaser_scans_with_guessed_angles() {
        let text = format!(
            "# message formats defined: PARAM SYNC ODOM FLASER\n\
             PARAM robot_frontlaser_offset 0.0 nohost 0\n\
             ODOM 0 0 0 0 0 0 0.000246 pippo 0.000246\n\
             {}\n\
             NEFF 29.9\n\
             {}\n",
            flaser(180, "0.600266 -0.0320327 -0.354665"),
            flaser(361, "1.5 2.5 3.0")
        );
        let data = parse(&text).unwrap();
        assert_eq!(data.format, LogFormat::Carmen);
        assert_eq!(data.origins, vec![4, 6]);
        assert_eq!(data.ignored_lines, 4);
        assert_eq!(data.skipped_bad_lines, 0);

        let [a, b] = &data.scans[..] else {
            panic!("expected two scans, got {}", data.scans.len())
        };
        assert_eq!(a.pose, Pose2::new(0.600266, -0.0320327, -0.354665));
        assert_eq!(a.sensor, 0);
        assert_eq!(a.line_max_range, None);
        assert_eq!(a.ranges.len(), 180);
        assert_eq!(a.ranges[0], Some(1.0));
        assert_eq!(a.ranges[179], Some(2.79));
        let layout = a.layout.unwrap();
        assert_close(layout.start.to_degrees(), -90.0);
        assert_close(layout.increment.to_degrees(), 1.0);

        assert_eq!(b.ranges.len(), 361);
        let layout = b.layout.unwrap();
        assert_close(layout.start.to_degrees(), -90.0);
        assert_close(layout.increment.to_degrees(), 0.5);
        // The last of 361 beams points straight left.
        assert_close((layout.start + 360.0 * layout.increment).to_degrees(), 90.0);
    }

    #[test]
    fn angle_increments_follow_carmen() {
        for (n, degrees) in [
            (180, 1.0),
            (181, 1.0),
            (360, 0.5),
            (361, 0.5),
            (400, 0.25),
            (401, 0.25),
        ] {
            assert_close(guess_angle_increment(n).to_degrees(), degrees);
        }
        assert_close(guess_angle_increment(91).to_degrees(), 2.0);
        assert_close(guess_angle_increment(2).to_degrees(), 180.0);
        assert_eq!(guess_angle_increment(1), 0.0);
    }

    #[test]
    fn flaser_with_only_the_pose_after_the_ranges() {
        let data = parse("FLASER 3 1 2 3 4.5 5.5 0.25\nFLASER 1 7 0 0 0 0 0 0\n").unwrap();
        assert_eq!(data.scans[0].pose, Pose2::new(4.5, 5.5, 0.25));
        assert_eq!(data.scans[0].ranges, vec![Some(1.0), Some(2.0), Some(3.0)]);
        assert_eq!(data.scans[1].layout.unwrap().increment, 0.0);
    }

    #[test]
    fn no_return_ranges_are_kept_as_written() {
        let data = parse("FLASER 6 nan inf -inf 0 -1.5 1e40 1 2 3\n").unwrap();
        let r = &data.scans[0].ranges;
        assert!(r[0].unwrap().is_nan());
        assert_eq!(
            r[1..],
            [
                Some(f32::INFINITY),
                Some(f32::NEG_INFINITY),
                Some(0.0),
                Some(-1.5),
                Some(f32::INFINITY)
            ]
        );
    }

    #[test]
    fn robotlaser1() {
        let line = "ROBOTLASER1 0 -1.5 3.0 0.75 81.9 0.01 0 \
                    4 1.5 nan 2.5 3.5 \
                    2 0.1 0.2 \
                    10.5 20.5 0.75 10.0 20.0 0.7 \
                    0.3 0.01 0.5 0.2 0.0 1234.5 lion 1234.6";
        let data = parse(&format!("{line}\n")).unwrap();
        let scan = &data.scans[0];
        assert_eq!(scan.pose, Pose2::new(10.5, 20.5, 0.75));
        assert_eq!(scan.sensor, 0);
        assert_eq!(
            scan.layout,
            Some(FanLayout {
                start: -1.5,
                increment: 0.75
            })
        );
        assert_eq!(scan.line_max_range, Some(81.9));
        assert_eq!(scan.ranges.len(), 4);
        assert!(scan.ranges[1].unwrap().is_nan());
        assert_eq!(scan.ranges[3], Some(3.5));

        // Without remissions and with the tail cut after the laser pose.
        let data = parse("ROBOTLASER1 0 -1 2 0.5 50 0 0 2 1 2 0 1 2 3\n").unwrap();
        assert_eq!(data.scans[0].pose, Pose2::new(1.0, 2.0, 3.0));
        assert_eq!(data.scans[0].line_max_range, Some(50.0));
    }

    #[test]
    fn robotlaser1_errors() {
        let cases = [
            (
                "ROBOTLASER1 0 -1 2 0.5 0 0 0 1 1 0 1 2 3",
                "ROBOTLASER1: field 6 (maximum_range): 0 is not > 0",
            ),
            (
                "ROBOTLASER1 0 -1 2 0.5 inf 0 0 1 1 0 1 2 3",
                "ROBOTLASER1: field 6 (maximum_range): maximum_range is infinite",
            ),
            (
                "ROBOTLASER1 0 nan 2 0.5 50 0 0 1 1 0 1 2 3",
                "ROBOTLASER1: field 3 (start_angle): start_angle is NaN",
            ),
            (
                "ROBOTLASER1 0 -1 2 0.5 50 0 0 0 0 1 2 3",
                "ROBOTLASER1: field 9 (num_readings): scan with no beams",
            ),
            (
                "ROBOTLASER1 0 -1 2 0.5 50 0 0 3 1 2 3",
                "ROBOTLASER1 declares 3 ranges but the line has 3 values after the count; it needs at least 7",
            ),
            (
                "ROBOTLASER1 0 -1 2 0.5 50 0 0 1 1 5 0.1 0.2 1 2 3",
                "ROBOTLASER1 declares 5 remissions but the line has 5 values after the count",
            ),
            (
                "ROBOTLASER1 0 -1 2 0.5 50 0 0 1 1 1 bright 1 2 3",
                "ROBOTLASER1: field 12 (remission 1): \"bright\" is not a number",
            ),
            (
                "ROBOTLASER1 0 -1 2 0.5 50 0 0 1 1 0 1 2 inf",
                "ROBOTLASER1: field 14 (laser_theta): laser_theta is infinite",
            ),
            (
                "ROBOTLASER1 0 -1 2 0.5 50 0 0 1 1 0 1 2 3 4 5 6 0 0 0 0 0 host 7",
                "ROBOTLASER1: field 23 (timestamp): \"host\" is not a number",
            ),
            ("ROBOTLASER1 0 -1", "ROBOTLASER1: field 4 (fov) is missing"),
        ];
        for (line, expected) in cases {
            let (number, message) = parse_error(&format!("ODOM 1 2 3\n{line}\n"));
            assert_eq!(number, 2);
            assert!(
                message.contains(expected),
                "{line}\n  gave: {message}\n  want: {expected}"
            );
        }
    }

    #[test]
    fn flaser_errors_name_the_field() {
        let mut bad_theta = flaser(180, "1 2 abc");
        let cases: Vec<(String, &str)> = vec![
            (
                std::mem::take(&mut bad_theta),
                "FLASER: field 185 (theta): \"abc\" is not a number",
            ),
            (
                flaser(180, "1 2 3").replacen(" 1.05 ", " 1.05x ", 1),
                "FLASER: field 8 (range 6): \"1.05x\" is not a number",
            ),
            (flaser(180, "nan 2 3"), "FLASER: field 183 (x): x is NaN; the laser pose must be finite"),
            (flaser(180, "1 -inf 3"), "FLASER: field 184 (y): y is infinite"),
            (
                // A range missing: 179 ranges and the 9 tail fields. The host name then
                // lands in ipc_timestamp's place.
                flaser(180, "1 2 3").replacen(" 1.00 ", " ", 1),
                "FLASER: field 189 (ipc_timestamp): \"pippo\" is not a number",
            ),
            (
                // One range too many: 10 tail fields.
                flaser(180, "1 2 3").replacen(" 1.00 ", " 1.00 1.00 ", 1),
                "FLASER has 10 values after its scan data, more than the 9 it defines",
            ),
            (
                "FLASER 180 1 2 3".to_string(),
                "FLASER declares 180 ranges but the line has 3 values after the count; it needs at least 183",
            ),
            (
                "FLASER 3 1 2 3 4 5".to_string(),
                "FLASER declares 3 ranges but the line has 5 values after the count; it needs at least 6",
            ),
            (
                // A count from a corrupt file must not be allocated.
                "FLASER 18446744073709551615 1 2 3".to_string(),
                "FLASER declares 18446744073709551615 ranges but the line has 3 values",
            ),
            (
                "FLASER 99999999999999999999999 1 2 3".to_string(),
                "FLASER: field 2 (count): \"99999999999999999999999\" is not a non-negative integer",
            ),
            ("FLASER -3 1 2 3".to_string(), "field 2 (count): \"-3\" is not a non-negative integer"),
            ("FLASER 2.5 1 2 3".to_string(), "field 2 (count): \"2.5\" is not a non-negative integer"),
            ("FLASER 0 1 2 3".to_string(), "FLASER: field 2 (count): scan with no beams"),
            ("FLASER".to_string(), "FLASER: field 2 (count) is missing"),
            (
                "12.5 3 4".to_string(),
                "\"12.5\" is not a CARMEN record name",
            ),
        ];
        for (line, expected) in cases {
            let (number, message) = parse_error(&format!("PARAM a b c\n\n{line}\r\n"));
            assert_eq!(number, 3);
            assert!(
                message.contains(expected),
                "{line:.60}\n  gave: {message}\n  want: {expected}"
            );
        }
    }

    #[test]
    fn other_records_are_ignored() {
        let text = format!(
            "SYNC 1\nTRUEPOS 1 2 3\nRLASER 2 1 1 0 0 0\nRAWLASER1 0 0 0 0 0 0 0 0\nGPSNMEA x\n{}\n",
            flaser(2, "0 0 0")
        );
        let data = parse(&text).unwrap();
        assert_eq!(data.scans.len(), 1);
        assert_eq!(data.ignored_lines, 5);
    }

    /// The real GMapping-corrected logs in shared/datasets, where present.
    #[test]
    fn real_gfs_logs() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets");
        // (folder, file, scans, beams per scan, ignored lines)
        let logs = [
            (
                "intel-research-lab-gfs",
                "intel-corrected.log",
                910,
                180,
                14541 + 910 + 2 + 2,
            ),
            (
                "mit-csail-gfs",
                "csail-corrected.log",
                406,
                361,
                2394 + 406 + 119 + 2,
            ),
        ];
        for (folder, file, scans, beams, ignored) in logs {
            let path = root.join(folder).join(file);
            if !path.exists() {
                println!("skipped: {} absent", path.display());
                continue;
            }
            let data = super::super::read_log(&path, &[], &ReadOptions::default()).unwrap();
            assert_eq!(data.format, LogFormat::Carmen);
            assert_eq!(data.scans.len(), scans, "{file}");
            assert_eq!(data.origins.len(), scans);
            assert_eq!(data.ignored_lines, ignored, "{file}");
            assert_eq!(data.skipped_bad_lines, 0);
            // These logs have FLASER lines only; no ROBOTLASER1 despite the header.
            let robotlaser = data
                .scans
                .iter()
                .filter(|s| s.line_max_range.is_some())
                .count();
            println!(
                "{file}: {} scans, {robotlaser} from ROBOTLASER1",
                data.scans.len()
            );
            assert_eq!(robotlaser, 0);
            let expected_layout = FanLayout {
                start: -PI / 2.0,
                increment: guess_angle_increment(beams),
            };
            for scan in &data.scans {
                assert_eq!(scan.ranges.len(), beams);
                assert_eq!(scan.layout, Some(expected_layout));
                assert!(scan
                    .ranges
                    .iter()
                    .all(|r| r.is_some_and(|r| r > 0.0 && r < 82.0)));
            }
        }
    }

    /// Every GMapping-corrected log in shared/datasets parses without a bad line, and
    /// holds one scan per FLASER line.
    #[test]
    fn every_gfs_log_parses() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets");
        let Ok(folders) = std::fs::read_dir(&root) else {
            println!("skipped: {} absent", root.display());
            return;
        };
        let mut logs: Vec<_> = folders
            .flatten()
            .filter(|folder| folder.file_name().to_string_lossy().ends_with("-gfs"))
            .filter_map(|folder| std::fs::read_dir(folder.path()).ok())
            .flatten()
            .flatten()
            .map(|file| file.path())
            .filter(|path| path.extension().is_some_and(|ext| ext == "log"))
            .collect();
        logs.sort();
        for path in &logs {
            let text = std::fs::read_to_string(path).unwrap();
            let flaser = text.lines().filter(|l| l.starts_with("FLASER ")).count();
            let data = super::super::read_log(path, &[], &ReadOptions::default()).unwrap();
            let beams = data.scans[0].ranges.len();
            println!(
                "{}: {} scans of {beams} beams",
                path.display(),
                data.scans.len()
            );
            assert_eq!(data.scans.len(), flaser, "{}", path.display());
            assert_eq!(data.skipped_bad_lines, 0);
            assert!(data.scans.iter().all(|s| s.ranges.len() == beams));
        }
    }
}
