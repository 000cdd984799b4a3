//! Reading ROS 2 bags (rosbag2, sqlite3 and MCAP storage) into a [`Robot`] and [`Scan`]s,
//! with no ROS installation.
//!
//! What is read:
//!
//! - `sensor_msgs/msg/LaserScan` on one topic: a [`BeamShape::Ray`] sensor whose beam
//!   angles and maximum range come from each message.
//! - `sensor_msgs/msg/Range` on any number of topics: one [`BeamShape::Cone`] sensor per
//!   `frame_id` (sonar or IR), beam width = `field_of_view`.
//! - poses from the tf tree (`/tf`, `/tf_static`), or from a `nav_msgs/msg/Odometry` topic
//!   plus the sensor mount (given, or from `/tf_static`).
//!
//! Every [`Scan`] carries the pose of the *sensor* in the fixed frame at the message's
//! header stamp, so the robot's sensors all have zero mounts; this is what lets one bag mix
//! sensors whose mounts differ, or change, without a robot description. A LaserScan's
//! `range_max` becomes [`Scan::line_max_range`], so a `--max-range` given to the mapper
//! still caps it.
//!
//! The layers, each in its own file:
//!
//! - `storage` (internal): finding the files of a bag and streaming raw messages from them;
//! - `cdr` (internal): a bounds-checked CDR reader;
//! - [`msgs`]: the standard message layouts decoded with it (bags rarely carry their
//!   message definitions);
//! - [`tf`]: 3-D transforms, interpolation and the tf tree;
//! - `topics`: which topics to read; `placement`: the robot and the sensor poses;
//!   [`info`](mod@info): what is in a bag;
//! - this file: the options and results, and [`read_bag`].
//!
//! Nothing here panics on bad input: a corrupt or truncated file, a missing topic, a type
//! conegrid does not know, or a sensor frame the tf tree cannot reach is an [`Error`]
//! naming the file and the topic or message; scans that cannot be placed (before the
//! first pose, after the last, a sensor not level) are counted in [`BagSkips`].

pub(crate) mod cdr;
mod info;
pub mod msgs;
mod placement;
pub(crate) mod storage;
pub mod tf;
mod topics;

use crate::error::{Error, Result};
use crate::scan::{Pose2, Scan};
use crate::sensor::{NoReturn, Robot};
use std::fmt;
use std::path::{Path, PathBuf};

pub use cdr::CdrError;
pub use info::{info, BagInfo, TopicInfo};
pub use storage::{is_bag, Storage};

/// What to read from a bag. The defaults read the bag's only LaserScan topic (or, when it
/// has none, all its Range topics) with poses from tf.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BagOptions {
    /// The LaserScan topic. Default: the only one, when no range topics are chosen.
    pub scan_topic: Option<String>,
    /// Range topics to read. Default: all of them if the bag has no LaserScan topic and
    /// no scan topic is chosen; none otherwise.
    pub range_topics: Vec<String>,
    /// Take the robot's pose from this Odometry topic instead of `/tf`.
    pub odom_topic: Option<String>,
    /// The frame the map is built in. Default: `map` if the tf tree has it (connected to
    /// the sensors), else `odom`, else the root of the sensors' tree; with an odometry
    /// topic, the odometry's frame.
    pub fixed_frame: Option<String>,
    /// With `odom_topic`: the pose of the LaserScan frame on the odometry's child frame,
    /// replacing what `/tf_static` says.
    pub mount: Option<Pose2>,
    /// What the sensors do with readings that are not returns. The default, `Clear`, is
    /// conegrid's rule and REP 117's meaning of `+inf` ("nothing within range"). Drivers
    /// that publish `inf` for a *failed* measurement (the RPLIDAR driver does) need
    /// `Skip`, or their no-returns erase the walls they failed to see.
    pub no_return: NoReturn,
}

/// Where a scan came from: enough to find the message again.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BagOrigin {
    pub topic: String,
    /// 1-based position among the topic's messages, in storage order.
    pub index: u64,
    /// The stamp used for the pose, ns since the epoch.
    pub stamp: i64,
}

impl fmt::Display for BagOrigin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} message {} (stamp {})",
            self.topic,
            self.index,
            Seconds(self.stamp)
        )
    }
}

/// Seconds from `a` to `b` (ns), without overflow whatever the stamps.
pub(crate) fn seconds_between(a: i64, b: i64) -> f64 {
    (b as i128 - a as i128) as f64 * 1e-9
}

/// ns since the epoch, printed as seconds with nanoseconds.
pub(crate) struct Seconds(pub i64);

impl fmt::Display for Seconds {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let sign = if self.0 < 0 { "-" } else { "" };
        let a = self.0.unsigned_abs();
        write!(f, "{sign}{}.{:09}", a / 1_000_000_000, a % 1_000_000_000)
    }
}

/// Messages and samples that did not become scans, by reason.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BagSkips {
    /// Stamped before the first sample of a dynamic link on the sensor's tf path.
    pub before_first_pose: u64,
    /// Stamped after the last sample of such a link.
    pub after_last_pose: u64,
    /// No tf path from the fixed frame at all (only for frames that appear mid-bag).
    pub no_tf_path: u64,
    /// The sensor plane (lidar) or axis (range sensor) tilted more than 45° from level.
    pub tilted: u64,
    /// Unusable geometry: no ranges, non-finite angles, a non-positive maximum range, a
    /// field of view outside (0°, 180°).
    pub bad_geometry: u64,
    /// Range readings of `-inf` ("too close to measure", REP 117): left out rather than
    /// treated as no-returns, which would clear the very obstacle that was too close.
    pub too_close_readings: u64,
    /// tf or odometry samples with NaN, infinite or zero-quaternion transforms, ignored.
    pub invalid_transforms: u64,
    /// tf samples that would give a frame a second parent, ignored (the first wins).
    pub conflicting_transforms: u64,
}

impl BagSkips {
    /// Scans (messages) dropped, as opposed to samples or readings.
    pub fn scans(&self) -> u64 {
        self.before_first_pose
            + self.after_last_pose
            + self.no_tf_path
            + self.tilted
            + self.bad_geometry
    }
}

impl fmt::Display for BagSkips {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let parts: Vec<String> = [
            (self.before_first_pose, "scans before the first pose"),
            (self.after_last_pose, "scans after the last pose"),
            (self.no_tf_path, "scans without a tf path"),
            (self.tilted, "scans from a sensor tilted more than 45°"),
            (self.bad_geometry, "scans with unusable geometry"),
            (
                self.too_close_readings,
                "range readings of -inf (too close)",
            ),
            (self.invalid_transforms, "invalid tf/odometry samples"),
            (
                self.conflicting_transforms,
                "tf samples re-parenting a frame",
            ),
        ]
        .into_iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, what)| format!("{n} {what}"))
        .collect();
        if parts.is_empty() {
            f.write_str("nothing skipped")
        } else {
            write!(f, "skipped {}", parts.join(", "))
        }
    }
}

/// What [`read_bag`] found.
#[derive(Clone, Debug)]
pub struct BagData {
    /// The bag as named by the caller.
    pub path: PathBuf,
    pub storage: Storage,
    /// One sensor per LaserScan topic (named after the topic) and per Range frame (named
    /// after the frame), all with zero mounts.
    pub robot: Robot,
    /// In stamp order; `pose` is the sensor's pose in [`BagData::fixed_frame`].
    pub scans: Vec<Scan>,
    /// Same length as `scans`.
    pub origins: Vec<BagOrigin>,
    pub skipped: BagSkips,
    pub fixed_frame: String,
    /// Where the poses came from, in words.
    pub poses_from: String,
}

impl BagData {
    /// One sentence for a command-line summary.
    pub fn summary(&self) -> String {
        let sensors: Vec<&str> = self.robot.sensors.iter().map(|s| s.name.as_str()).collect();
        format!(
            "{} scans from {} ({} bag; sensors {}; poses from {} in frame {}); {}",
            self.scans.len(),
            self.path.display(),
            self.storage,
            sensors.join(", "),
            self.poses_from,
            self.fixed_frame,
            self.skipped
        )
    }
}

fn input(path: &Path, message: impl Into<String>) -> Error {
    Error::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn list(names: &[&str]) -> String {
    if names.is_empty() {
        "none".to_string()
    } else {
        names.join(", ")
    }
}

/// A header stamp, or the bag time when the publisher left the stamp at zero.
fn stamp_or(header_stamp: i64, log_time: i64) -> i64 {
    if header_stamp == 0 {
        log_time
    } else {
        header_stamp
    }
}

/// Reads the scans of a bag (see the module documentation and [`BagOptions`]).
pub fn read_bag(path: &Path, opts: &BagOptions) -> Result<BagData> {
    placement::read_bag(path, opts)
}
