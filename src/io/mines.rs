//! BreezySLAM / Mines ParisTech `.dat` logs: a Hokuyo URG-04LX scan and the rover's
//! cumulative wheel-encoder ticks on each line, and no poses.
//!
//! ```text
//! timestamp_us unknown left_ticks right_ticks f_5 .. f_24 r_1 .. r_682 trailing
//! ```
//!
//! 707 whitespace-separated fields per line (the layout of BreezySLAM's `examples/mines.py`
//! loader):
//!
//! - field 1: the time in microseconds, an integer; it becomes [`Scan::time`] in seconds.
//! - fields 3 and 4: the left and right wheel encoders, cumulative ticks (integers).
//! - fields 2 and 5 to 24 are not documented and not used; field 707 is a trailing value
//!   BreezySLAM drops. They are not checked.
//! - fields 25 to 706: the 682 ranges, whole millimetres, beam `i` at −120° + i · 240°/681
//!   counter-clockwise from the laser's heading. `0` means no echo and becomes a no-return
//!   (infinite: it clears free space to the sensor's max range, 4 m in the `urg04lx`
//!   preset, as CoreSLAM does); 1 to 19 are Hokuyo error codes, not distances, and become
//!   unreported beams (skipped).
//!
//! The pose of each scan is dead reckoning from the ticks ([`WheelOdometry`], with the
//! rover's constants from the same loader, [`WheelOdometry::MINES_ROVER`]): the first scan
//! is at the origin facing +x, and each later one adds the motion the tick increments since
//! the previous good line give. The pose is the robot's (the odometry's reference point);
//! the laser's 145 mm mount is the `urg04lx` preset's, so map these logs with
//! `--sensor urg04lx` (`conegrid map` picks it for this format by itself).

use super::Fields;
use crate::scan::{wrap_angle, FanLayout, Pose2, Scan};

/// Fields on a line: timestamp, 23 others, 682 ranges, a trailing value.
pub const FIELDS: usize = 707;
/// Beams per scan.
pub const BEAMS: usize = 682;
/// 0-based position of the first range.
const FIRST_RANGE: usize = 24;
/// Range values below this (in mm) are Hokuyo error codes, except 0, which is "no echo".
const FIRST_DISTANCE_MM: u32 = 20;

/// The beam angles of the URG-04LX as CoreSLAM uses them.
pub fn layout() -> FanLayout {
    FanLayout {
        start: (-120f64).to_radians(),
        increment: 240f64.to_radians() / (BEAMS - 1) as f64,
    }
}

/// A differential-drive robot's wheel geometry, for turning encoder ticks into motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelOdometry {
    /// Wheel radius, metres.
    pub wheel_radius: f64,
    /// Half the distance between the wheels, metres.
    pub half_axle: f64,
    /// Encoder ticks per turn of a wheel.
    pub ticks_per_turn: f64,
}

impl WheelOdometry {
    /// The Mines rover (`Rover` in BreezySLAM's `examples/mines.py`): wheel radius 77 mm,
    /// half axle 165 mm, 2000 ticks per turn. BreezySLAM's own conversion (`ticks · 180 /
    /// 2000` degrees, summed over both wheels) is the same motion written differently.
    pub const MINES_ROVER: WheelOdometry = WheelOdometry {
        wheel_radius: 0.077,
        half_axle: 0.165,
        ticks_per_turn: 2000.0,
    };

    /// The robot's motion, in its own frame at the start, for wheel increments of
    /// `d_left` and `d_right` ticks: forward distance `r (φl + φr) / 2` and turn
    /// `r (φr − φl) / (2 b)`, applied along the mid-turn heading (the arc's chord
    /// direction to second order).
    pub fn motion(&self, d_left: i64, d_right: i64) -> Pose2 {
        let angle = |ticks: i64| ticks as f64 * std::f64::consts::TAU / self.ticks_per_turn;
        let (left, right) = (angle(d_left), angle(d_right));
        let forward = self.wheel_radius * (left + right) / 2.0;
        let turn = self.wheel_radius * (right - left) / (2.0 * self.half_axle);
        let (s, c) = (turn / 2.0).sin_cos();
        Pose2::new(forward * c, forward * s, turn)
    }
}

/// Reads a Mines log line by line, carrying the odometry.
#[derive(Clone, Debug)]
pub struct Reader {
    odometry: WheelOdometry,
    /// The pose and the ticks of the last line read; `None` before the first.
    last: Option<(Pose2, i64, i64)>,
}

impl Default for Reader {
    fn default() -> Self {
        Reader::new(WheelOdometry::MINES_ROVER)
    }
}

impl Reader {
    /// A reader that dead-reckons with `odometry`.
    pub fn new(odometry: WheelOdometry) -> Self {
        Reader {
            odometry,
            last: None,
        }
    }

    /// Parses one line (split into fields); the odometry only moves on when the whole
    /// line is good.
    pub(super) fn parse_line(&mut self, tokens: &[&str]) -> Result<Scan, String> {
        let f = Fields::new("Mines .dat", tokens);
        if f.len() != FIELDS {
            // Checked before anything is allocated or indexed.
            return Err(format!(
                "Mines .dat: the line has {} fields; the format has {FIELDS} (timestamp_us, \
                 23 more, {BEAMS} ranges in mm, a trailing value)",
                f.len()
            ));
        }
        let time_us = f.integer(0, "timestamp_us")?;
        let left = f.integer(2, "left_ticks")?;
        let right = f.integer(3, "right_ticks")?;
        let ranges = (0..BEAMS)
            .map(|beam| {
                let mm = f.integer_range(FIRST_RANGE + beam, beam, "mm")?;
                Ok(match mm {
                    0 => Some(f32::INFINITY),
                    1..FIRST_DISTANCE_MM => None,
                    mm => Some(mm as f32 / 1000.0),
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        let pose = match self.last {
            None => Pose2::default(),
            Some((pose, last_left, last_right)) => {
                // Differences in i128: a corrupt count cannot overflow.
                let delta = |now: i64, before: i64| {
                    (now as i128 - before as i128).clamp(i64::MIN as i128, i64::MAX as i128) as i64
                };
                let moved = pose.compose(
                    &self
                        .odometry
                        .motion(delta(left, last_left), delta(right, last_right)),
                );
                Pose2::new(moved.x, moved.y, wrap_angle(moved.theta))
            }
        };
        self.last = Some((pose, left, right));
        Ok(Scan {
            pose,
            sensor: 0,
            layout: Some(layout()),
            line_max_range: None,
            ranges,
            time: Some(time_us as f64 * 1e-6),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{assert_second_line_errors, shared_dataset};
    use super::super::{parse_log, read_log, LogData, LogFormat, ReadOptions};
    use super::*;
    use crate::error::Result;
    use std::path::Path;

    /// A Mines line at `time_us` with cumulative ticks, every range `mm`.
    fn line(time_us: i64, left: i64, right: i64, mm: u32) -> String {
        let mut fields = vec![time_us.to_string(), "14285".into()];
        fields.push(left.to_string());
        fields.push(right.to_string());
        fields.extend((4..FIRST_RANGE).map(|k| format!("{k}.5")));
        fields.extend((0..BEAMS).map(|_| mm.to_string()));
        fields.push("0".into());
        fields.join(" ")
    }

    fn parse(text: &str) -> Result<LogData> {
        parse_log(
            Path::new("m.dat"),
            text.as_bytes(),
            &[],
            &ReadOptions::default(),
        )
    }

    fn assert_close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} != {b}");
    }

    #[test]
    fn fixture_slice() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/mines-exp2-lines41-80.dat");
        let data = read_log(&path, &[], &ReadOptions::default()).unwrap();
        assert_eq!(data.format, LogFormat::Mines);
        assert_eq!(data.scans.len(), 40);
        assert_eq!(data.origins, (1..=40).collect::<Vec<_>>());
        let first = &data.scans[0];
        assert_eq!(first.time, Some(365.349942));
        assert_eq!(first.pose, Pose2::default());
        assert_eq!(first.ranges.len(), BEAMS);
        // Beam 1 reads 0 (no echo); beam 96 is the first distance, 4946 mm.
        assert_eq!(first.ranges[0], Some(f32::INFINITY));
        assert_eq!(first.ranges[95], Some(4.946));
        assert_eq!(first.ranges[96], Some(2.225));
        // The line has 21 error codes (1..19 mm), which are unreported.
        assert_eq!(first.ranges.iter().filter(|r| r.is_none()).count(), 21);
        // Line 2's ticks are 235060 / 231691 after 235059 / 231688.
        let expected = WheelOdometry::MINES_ROVER.motion(1, 3);
        let second = data.scans[1].pose;
        assert_close(second.x, expected.x);
        assert_close(second.theta, expected.theta);
        assert!(data.scans.windows(2).all(|w| w[0].time < w[1].time));
    }

    #[test]
    fn odometry_integrates_hand_made_ticks() {
        let odo = WheelOdometry::MINES_ROVER;
        // One wheel turn each: 2π · 77 mm straight ahead.
        let straight = odo.motion(2000, 2000);
        assert_close(straight.x, std::f64::consts::TAU * 0.077);
        assert_close(straight.y, 0.0);
        assert_close(straight.theta, 0.0);
        // Opposite turns spin in place: r φ / b radians.
        let spin = odo.motion(-1000, 1000);
        assert_close(spin.x, 0.0);
        assert_close(spin.theta, 0.077 * std::f64::consts::PI / 0.165);

        // Through the reader: straight, then a quarter turn in place, then straight.
        let quarter_ticks =
            (std::f64::consts::FRAC_PI_2 / (0.077 * std::f64::consts::TAU / 2000.0 / 0.165)) as i64;
        let text = [
            line(1_000_000, 100, 200, 1000),
            line(1_100_000, 2100, 2200, 1000),
            line(1_200_000, 2100 - quarter_ticks, 2200 + quarter_ticks, 1000),
            line(1_300_000, 4100 - quarter_ticks, 4200 + quarter_ticks, 1000),
        ]
        .join("\n");
        let data = parse(&text).unwrap();
        let poses: Vec<Pose2> = data.scans.iter().map(|s| s.pose).collect();
        let turn = std::f64::consts::TAU * 0.077;
        assert_eq!(poses[0], Pose2::default());
        assert_close(poses[1].x, turn);
        assert!((poses[2].theta - std::f64::consts::FRAC_PI_2).abs() < 1e-3);
        assert!((poses[3].x - turn).abs() < 1e-3, "{:?}", poses[3]);
        assert!((poses[3].y - turn).abs() < 1e-6 + 1e-3, "{:?}", poses[3]);
        assert_eq!(data.scans[3].time, Some(1.3));
        assert_eq!(data.scans[0].ranges[0], Some(1.0));
    }

    #[test]
    fn malformed_lines_name_line_and_field() {
        let good = line(1, 2, 3, 500);
        let cases = [
            (
                good.replacen(" 0", "", 1).to_string() + "",
                "the line has 706 fields; the format has 707",
            ),
            (
                good.replacen("1 ", "1.5 ", 1),
                "Mines .dat: field 1 (timestamp_us): \"1.5\" is not an integer",
            ),
            (
                good.replacen(" 2 3 ", " x 3 ", 1),
                "Mines .dat: field 3 (left_ticks): \"x\" is not an integer",
            ),
            (
                good.replacen(" 2 3 ", " 2 3e3 ", 1),
                "field 4 (right_ticks): \"3e3\" is not an integer",
            ),
            (
                good.replacen(" 500 ", " -5 ", 1),
                "Mines .dat: field 25 (range 1): \"-5\" is not a non-negative whole number of mm",
            ),
            (format!("{} 7", good), "the line has 708 fields"),
        ];
        assert_second_line_errors(&good, &cases);
        // A skipped bad line does not move the odometry.
        let text = format!(
            "{}\n{}\n{}\n",
            line(1, 0, 0, 0),
            "1 2 3",
            line(2, 2000, 2000, 0)
        );
        let opts = ReadOptions {
            skip_bad_lines: true,
            ..ReadOptions::default()
        };
        let data = parse_log(Path::new("m"), text.as_bytes(), &[], &opts).unwrap();
        assert_eq!(data.skipped_bad_lines, 1);
        assert_close(data.scans[1].pose.x, std::f64::consts::TAU * 0.077);
    }

    #[test]
    fn the_urg04lx_preset_leaves_out_70_beams_at_each_end() {
        let robot = crate::sensor::Robot::preset("urg04lx").unwrap();
        let mut config = crate::MapperConfig::new(robot);
        config.backend = crate::BackendChoice::Cpu;
        let mut mapper = crate::Mapper::new(config).unwrap();
        mapper
            .insert(&parse(&line(1, 0, 0, 1000)).unwrap().scans)
            .unwrap();
        let beams = mapper.stats().beams;
        assert_eq!(beams.deselected, 140);
        assert_eq!(beams.hits, (BEAMS - 140) as u64);
    }

    /// The whole BreezySLAM logs in shared/datasets, where present.
    #[test]
    fn full_logs() {
        for (file, scans) in [("exp1.dat", 756), ("exp2.dat", 641)] {
            let Some(path) = shared_dataset(&format!("breezyslam-mines-urg04lx/{file}")) else {
                continue;
            };
            let data = read_log(&path, &[], &ReadOptions::default()).unwrap();
            assert_eq!(data.format, LogFormat::Mines);
            assert_eq!(data.scans.len(), scans, "{file}");
            assert_eq!(data.ignored_lines, 0);
            let last = data.scans.last().unwrap();
            println!("{file}: {scans} scans, last pose {:?}", last.pose);
            assert!(last.pose.x.is_finite() && last.pose.y.is_finite());
        }
    }
}
