//! Big Wheel Bot (Big Face Robotics) CSV logs: per record, the wheel-encoder increments,
//! an absolute yaw, two sonar and two IR ranges, and no poses or times.
//!
//! ```text
//! left_ticks,right_ticks,yaw_deg,front_sonar_cm,rear_sonar_cm,left_ir_cm,right_ir_cm,servo_1,servo_2
//! ```
//!
//! Nine comma-separated numbers per line (spaces around them are allowed); field numbers
//! in errors are column numbers:
//!
//! - `left_ticks`, `right_ticks`: encoder ticks since the previous record, integers (may
//!   be negative); 5 mm of travel per tick (the source's `mm_per_tick`).
//! - `yaw_deg`: the absolute heading in degrees. The source draws in image coordinates
//!   (y down) with `x += cos(yaw) d, y += sin(yaw) d`, so yaw turns clockwise in a y-up
//!   frame: the heading here is `theta = −yaw`, and the map looks like the source's
//!   drawing. The left IR ranger points at yaw − 45° in the source's terms, which is to
//!   the robot's left, +45° here.
//! - `front_sonar_cm` (along the heading), `rear_sonar_cm` (behind): readings of 500 cm
//!   and more are no echo (the source ignores them) and become infinite.
//! - `left_ir_cm`, `right_ir_cm`: saturate at 60 cm, which means nothing in range and
//!   becomes infinite (a no-return that clears free space to the IR's max range).
//! - `servo_1`, `servo_2`: camera mount positions, checked to be numbers and not used.
//!
//! Each record gives two scans at the same pose, the sonar pair as sensor 0 and the IR
//! pair as sensor 1, in the order of the `bigwheelbot` preset (`conegrid map` picks it for
//! this format by itself). The pose is dead reckoning ([`dead_reckon`]): the first record
//! starts at the origin, each record moves the robot by the mean of its two increments
//! along its own heading. The log has no times; [`Scan::time`] is `None`.

use super::Fields;
use crate::scan::{Pose2, Scan};

/// Metres of travel per encoder tick (`mm_per_tick = 5` in the source's `Occ_Grid.py`).
pub const METRES_PER_TICK: f64 = 0.005;
/// Sonar readings at or beyond this many cm are no echo.
pub const SONAR_NO_ECHO_CM: f64 = 500.0;
/// IR readings at or beyond this many cm are nothing in range.
pub const IR_SATURATED_CM: f64 = 60.0;

/// The columns of a record.
const COLUMNS: [&str; 9] = [
    "left_ticks",
    "right_ticks",
    "yaw_deg",
    "front_sonar_cm",
    "rear_sonar_cm",
    "left_ir_cm",
    "right_ir_cm",
    "servo_1",
    "servo_2",
];

/// The pose after a record: `previous` moved by the mean of the wheel increments (ticks)
/// along the record's heading `theta = −yaw_deg`.
pub fn dead_reckon(previous: Pose2, d_left: i64, d_right: i64, yaw_deg: f64) -> Pose2 {
    let theta = crate::scan::wrap_angle(-yaw_deg.to_radians());
    let distance = (d_left as f64 + d_right as f64) / 2.0 * METRES_PER_TICK;
    Pose2::new(
        previous.x + distance * theta.cos(),
        previous.y + distance * theta.sin(),
        theta,
    )
}

/// Reads a Big Wheel Bot log line by line, carrying the dead-reckoned pose.
#[derive(Clone, Debug, Default)]
pub struct Reader {
    pose: Pose2,
}

impl Reader {
    /// Parses one line into its sonar and IR scans; the pose only moves on when the
    /// whole line is good.
    pub(super) fn parse_line(&mut self, line: &str) -> Result<[Scan; 2], String> {
        let columns: Vec<&str> = line.trim().split(',').map(str::trim).collect();
        // The record name is shown before field numbers, as for the other formats.
        let f = Fields::new("Big Wheel Bot CSV", &columns);
        if f.len() != COLUMNS.len() {
            return Err(format!(
                "Big Wheel Bot CSV: the line has {} comma-separated fields; a record has {} ({})",
                f.len(),
                COLUMNS.len(),
                COLUMNS.join(",")
            ));
        }
        let left = f.integer(0, COLUMNS[0])?;
        let right = f.integer(1, COLUMNS[1])?;
        let yaw = f.finite(2, COLUMNS[2], "the heading must be finite")?;
        let reading = |i: usize, no_return_cm: f64| -> Result<Option<f32>, String> {
            let cm = f.number(i, COLUMNS[i])?;
            Ok(Some(if cm >= no_return_cm {
                f32::INFINITY
            } else {
                (cm / 100.0) as f32
            }))
        };
        let sonar = vec![reading(3, SONAR_NO_ECHO_CM)?, reading(4, SONAR_NO_ECHO_CM)?];
        let ir = vec![reading(5, IR_SATURATED_CM)?, reading(6, IR_SATURATED_CM)?];
        f.number(7, COLUMNS[7])?;
        f.number(8, COLUMNS[8])?;
        self.pose = dead_reckon(self.pose, left, right, yaw);
        let scan = |sensor, ranges| Scan {
            pose: self.pose,
            sensor,
            layout: None,
            line_max_range: None,
            ranges,
            time: None,
        };
        Ok([scan(0, sonar), scan(1, ir)])
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{assert_second_line_errors, shared_dataset};
    use super::super::{parse_log, read_log, LogData, LogFormat, ReadOptions};
    use crate::error::Result;
    use std::path::Path;

    fn parse(text: &str) -> Result<LogData> {
        parse_log(
            Path::new("Data.txt"),
            text.as_bytes(),
            &[],
            &ReadOptions::default(),
        )
    }

    #[test]
    fn fixture_slice() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("data/bigwheel-garden-10-04-20-head.txt");
        let data = read_log(&path, &[], &ReadOptions::default()).unwrap();
        assert_eq!(data.format, LogFormat::BigWheel);
        assert_eq!(data.scans.len(), 800);
        assert_eq!(data.origins[..4], [1, 1, 2, 2]);
        // 0,0,128,54,105,60,60,469,496
        let [sonar, ir] = &data.scans[..2] else {
            unreachable!()
        };
        assert_eq!((sonar.sensor, ir.sensor), (0, 1));
        assert_eq!(sonar.ranges, vec![Some(0.54), Some(1.05)]);
        assert_eq!(ir.ranges, vec![Some(f32::INFINITY); 2]);
        assert_eq!(sonar.pose, ir.pose);
        assert!((sonar.pose.theta - (-128f64).to_radians()).abs() < 1e-12);
        assert_eq!((sonar.pose.x, sonar.pose.y), (0.0, 0.0));
        assert_eq!(sonar.time, None);
    }

    #[test]
    fn dead_reckoning_of_hand_made_records() {
        // 200 ticks (1 m) heading yaw 0 (+x), then 100 + 300 ticks (1 m) at yaw 90°,
        // which is clockwise in the source's image frame: −y here.
        let text = "0,0,0,100,100,30,60,0,0\n200,200,0,100,100,30,60,0,0\n100, 300, 90, 600, 100, 30, 60, 0, 0\n";
        let data = parse(text).unwrap();
        let p = data.scans[2].pose;
        assert!((p.x - 1.0).abs() < 1e-12 && p.y.abs() < 1e-12, "{p:?}");
        let p = data.scans[4].pose;
        assert!(
            (p.x - 1.0).abs() < 1e-12 && (p.y + 1.0).abs() < 1e-12,
            "{p:?}"
        );
        assert!((p.theta + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // 600 cm is no echo; the left IR's 30 cm is a distance.
        assert_eq!(data.scans[4].ranges, vec![Some(f32::INFINITY), Some(1.0)]);
        assert_eq!(data.scans[5].ranges, vec![Some(0.3), Some(f32::INFINITY)]);
    }

    #[test]
    fn malformed_lines_name_line_and_field() {
        let cases = [
            (
                "0,0,128,54,105,60,60,469",
                "the line has 8 comma-separated fields; a record has 9",
            ),
            (
                "0,x,128,54,105,60,60,469,496",
                "Big Wheel Bot CSV: field 2 (right_ticks): \"x\" is not an integer",
            ),
            (
                "0,0,nan,54,105,60,60,469,496",
                "field 3 (yaw_deg): yaw_deg is NaN",
            ),
            (
                "0,0,1,5 4,105,60,60,469,496",
                "field 4 (front_sonar_cm): \"5 4\" is not a number",
            ),
            (
                "0,0,1,54,105,60,,469,496",
                "field 7 (right_ir_cm): \"\" is not a number",
            ),
            ("0,0,1,54,105,60,60,469,s", "field 9 (servo_2)"),
        ];
        assert_second_line_errors("0,0,0,1,1,1,1,1,1", &cases);
    }

    /// The two whole garden runs in shared/datasets, where present.
    #[test]
    fn full_logs() {
        for (run, records) in [("Garden_10_04_20", 1666), ("Garden_09_04_20", 1541)] {
            let Some(path) = shared_dataset(&format!("bigwheelbot-garden-sonar-ir/{run}/Data.txt"))
            else {
                continue;
            };
            let data = read_log(&path, &[], &ReadOptions::default()).unwrap();
            assert_eq!(data.format, LogFormat::BigWheel);
            assert_eq!(data.scans.len(), 2 * records, "{run}");
        }
    }
}
