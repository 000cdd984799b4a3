//! ROS 2 messages without a bag or a DDS stack: the CDR reader, the standard message
//! layouts, PointCloud2, tf, scan timing, and the [`ScanAssembler`] that places scans and
//! clouds from a stream of them.
//!
//! Both ways conegrid meets ROS 2 data feed this module: the bag reader
//! (`crate::io::bag`, feature `bag`: sqlite3 and MCAP storage) and the live node
//! (`crate::ros`, feature `ros`: DDS). Neither depends on the other, and this module needs
//! no optional dependency, so an embedder can place messages from its own transport.
//!
//! - `cdr` (internal): a bounds-checked CDR reader;
//! - [`msgs`]: the standard message layouts decoded with it (bags rarely carry their
//!   message definitions);
//! - [`cloud_msg`]: PointCloud2, whose point layout each message describes: decoded, and
//!   its x, y, z read out of any layout;
//! - [`tf`]: 3-D transforms, interpolation and the tf tree;
//! - [`timing`]: when a LaserScan's beams were measured, and the sweep deskewed;
//! - [`assembler`]: sensor placement, one message at a time: the sensors, the poses, the
//!   order;
//! - this file: the options the assembler places with and what it skipped.

pub mod assembler;
pub(crate) mod cdr;
pub mod cloud_msg;
pub mod msgs;
pub mod tf;
pub mod timing;

use crate::scan::Pose2;
use crate::sensor::NoReturn;
use std::fmt;
use std::time::Duration;

pub use assembler::{Message, Placed, PlacedCloud, PlacedScan, ScanAssembler};
pub use cdr::CdrError;
pub use cloud_msg::{CloudError, PointCloud2};
pub use timing::ScanStamp;

/// How long a scan waits for the tf it needs by default: a second of stamp time.
pub const DEFAULT_TF_TIMEOUT: Duration = Duration::from_secs(1);

/// How far stamps may go back on one topic or tf link before that counts as time starting
/// over (a bag replayed in a loop) rather than as a late message.
pub const DEFAULT_TIME_JUMP: Duration = Duration::from_secs(1);

/// What to read from a bag or a live stream, and how. The defaults read the bag's only
/// LaserScan topic (or, when it has none, all its Range topics) with poses from tf.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct BagOptions {
    /// The LaserScan topic. Default: the only one, when no range topics are chosen.
    pub scan_topic: Option<String>,
    /// Range topics to read. Default: all of them if the bag has no LaserScan topic and
    /// no scan topic is chosen; none otherwise.
    pub range_topics: Vec<String>,
    /// Take the robot's pose from this Odometry topic instead of `/tf`.
    pub odom_topic: Option<String>,
    /// The frame the map is built in. Default: `map` if the tf tree connects it to the
    /// sensors, else `odom`, else the root of the sensors' tree (see [`assembler`]); with
    /// an odometry topic, the odometry's frame.
    pub fixed_frame: Option<String>,
    /// With `odom_topic`: the pose of the LaserScan frame on the odometry's child frame,
    /// replacing what `/tf_static` says.
    pub mount: Option<Pose2>,
    /// What readings that are not returns do. `None`, the default, follows each message's
    /// convention: a LaserScan reading that is `+inf`, NaN or outside the message's
    /// `[range_min, range_max)` is left out (nav2's obstacle layer unless `inf_is_valid`,
    /// slam_toolbox, Cartographer), while measurements beyond a shorter max range given
    /// to the mapper still clear up to it; a Range of `+inf` clears (REP 117: nothing
    /// within range). `Clear` clears along every LaserScan no-return too (REP 117's
    /// `+inf`); `Skip` clears along no no-return at all.
    pub no_return: Option<NoReturn>,
    /// How long, in stamp time, a scan waits for the tf after its stamp before it is
    /// dropped (counted in [`BagSkips::tf_timeout`]); `None` waits for the end of the input.
    pub tf_timeout: Option<Duration>,
    /// How far stamps may go back on a topic or tf link before time counts as starting
    /// over ([`BagSkips::time_jumps`]).
    pub time_jump: Duration,
    /// Which end of a LaserScan's sweep its header stamp marks: `Start`, the ROS
    /// convention, or `End` (the RPLIDAR driver's), which takes the sweep as starting
    /// `scan_time` earlier. The scan's pose is the sensor's at the sweep's start.
    pub scan_stamp: ScanStamp,
    /// Re-projects every LaserScan beam from the sensor's pose at its own time into the
    /// frame of the sweep's start (laser_geometry's `transformLaserScanToPointCloud`),
    /// so a turning robot's sweep is not smeared. See [`timing`].
    pub deskew: bool,
    /// Seconds between a LaserScan's beams, replacing the messages' `time_increment`
    /// (for deskewing): negative when the beam index runs against the time the beams
    /// were measured in, as the RPLIDAR driver's scans do (it turns clockwise, and
    /// publishes its beams counter-clockwise with a positive `time_increment`).
    pub time_increment: Option<f64>,
    /// PointCloud2 topics, read by `read_bag_clouds` (which reads every PointCloud2
    /// topic when this is empty); `read_bag` ignores them. A live stream orders its
    /// clouds across these topics, as it does scans across the scan and range topics.
    pub cloud_topics: Vec<String>,
    /// The frame whose pose comes with each cloud ([`PlacedCloud::band_frame`]): the
    /// robot's base, which a mapper measures heights from. Default: `base_link` when the
    /// tf tree connects it to the fixed frame, else `base_footprint`, else none (heights
    /// are the fixed frame's).
    pub band_frame: Option<String>,
}

impl Default for BagOptions {
    fn default() -> Self {
        BagOptions {
            scan_topic: None,
            range_topics: Vec::new(),
            odom_topic: None,
            fixed_frame: None,
            mount: None,
            no_return: None,
            tf_timeout: Some(DEFAULT_TF_TIMEOUT),
            time_jump: DEFAULT_TIME_JUMP,
            scan_stamp: ScanStamp::Start,
            deskew: false,
            time_increment: None,
            cloud_topics: Vec::new(),
            band_frame: None,
        }
    }
}

/// Where a scan came from: enough to find the message again.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BagOrigin {
    /// The topic it was published on.
    pub topic: String,
    /// 1-based position among the topic's messages, in storage order.
    pub index: u64,
    /// The message's header stamp (or its bag time where that is zero), ns since the
    /// epoch; the pose is taken there unless [`BagOptions::scan_stamp`] says otherwise.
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

/// Messages, samples and readings that did not become (part of) scans, by reason. New
/// reasons may be added.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct BagSkips {
    /// Stamped before the first sample of a dynamic link on the sensor's tf path.
    pub before_first_pose: u64,
    /// Stamped after the last sample of such a link, at the end of the input.
    pub after_last_pose: u64,
    /// No tf path from the fixed frame at all (an unknown frame, or one that appears late).
    pub no_tf_path: u64,
    /// Waited longer than the tf timeout for a transform after their stamp.
    pub tf_timeout: u64,
    /// Came after a later-stamped scan had been handed out (out of order).
    pub late: u64,
    /// The sensor plane (lidar) or axis (range sensor) tilted more than 45° from level.
    pub tilted: u64,
    /// Unusable geometry: no ranges, non-finite angles, a non-positive maximum range, a
    /// field of view outside (0°, 180°).
    pub bad_geometry: u64,
    /// LaserScans whose `intensities` are neither empty nor as long as `ranges`.
    pub mismatched_arrays: u64,
    /// Messages that did not decode (a live stream goes on; a bag stops with an error).
    pub undecodable: u64,
    /// Times the stamps went back (a bag replayed in a loop): the dynamic tf and the
    /// buffered scans were dropped and mapping started over from there.
    pub time_jumps: u64,
    /// Scans buffered when time went back, dropped.
    pub dropped_at_time_jump: u64,
    /// LaserScan readings left out: `+inf`, NaN, or outside `[range_min, range_max)`.
    pub dropped_readings: u64,
    /// Range readings of `-inf` ("too close to measure", REP 117): left out rather than
    /// treated as no-returns, which would clear the very obstacle that was too close.
    pub too_close_readings: u64,
    /// tf or odometry samples with NaN, infinite or zero-quaternion transforms, ignored
    /// (and scans whose pose came out non-finite).
    pub invalid_transforms: u64,
    /// tf samples that would give a frame a second parent, ignored (the first wins).
    pub conflicting_transforms: u64,
    /// LaserScans whose timing the options need but the message does not give usably: a
    /// `scan_time` (for `ScanStamp::End`) or `time_increment` (for deskewing) that is not
    /// finite, negative, or makes the sweep longer than [`timing::MAX_SWEEP`].
    pub bad_timing: u64,
    /// LaserScan readings that deskewing moved onto a beam a nearer reading took, or out
    /// of the fan (a fan short of a full turn), and left out.
    pub deskew_dropped_readings: u64,
    /// PointCloud2 messages whose points cannot be read: x, y or z missing or not a
    /// float, a field past `point_step`, rows longer than `row_step`, data too short (the
    /// first is told by [`ScanAssembler::first_cloud_error`]).
    pub bad_cloud_layout: u64,
}

impl BagSkips {
    /// Scans and clouds (messages) dropped, as opposed to samples or readings; messages
    /// that did not decode are not among them.
    pub fn scans(&self) -> u64 {
        self.before_first_pose
            + self.after_last_pose
            + self.no_tf_path
            + self.tf_timeout
            + self.late
            + self.tilted
            + self.bad_geometry
            + self.mismatched_arrays
            + self.dropped_at_time_jump
            + self.bad_timing
            + self.bad_cloud_layout
    }
}

impl fmt::Display for BagSkips {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let parts: Vec<String> = [
            (self.before_first_pose, "scans before the first pose"),
            (self.after_last_pose, "scans after the last pose"),
            (self.no_tf_path, "scans without a tf path"),
            (self.tf_timeout, "scans whose tf did not come in time"),
            (self.late, "scans out of order"),
            (self.tilted, "scans from a sensor tilted more than 45°"),
            (self.bad_geometry, "scans with unusable geometry"),
            (self.mismatched_arrays, "scans with mismatched arrays"),
            (self.undecodable, "messages that do not decode"),
            (self.time_jumps, "jumps back in time"),
            (
                self.dropped_at_time_jump,
                "scans buffered at a jump back in time",
            ),
            (
                self.dropped_readings,
                "LaserScan readings +inf or outside [range_min, range_max)",
            ),
            (
                self.too_close_readings,
                "range readings of -inf (too close)",
            ),
            (self.invalid_transforms, "invalid tf/odometry samples"),
            (
                self.conflicting_transforms,
                "tf samples re-parenting a frame",
            ),
            (self.bad_timing, "LaserScans with unusable timing"),
            (
                self.deskew_dropped_readings,
                "LaserScan readings deskewed onto a taken beam or out of the fan",
            ),
            (
                self.bad_cloud_layout,
                "point clouds whose points cannot be read",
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

/// ns since the epoch, printed as seconds with nanoseconds.
pub(crate) struct Seconds(pub i64);

impl fmt::Display for Seconds {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let sign = if self.0 < 0 { "-" } else { "" };
        let a = self.0.unsigned_abs();
        write!(f, "{sign}{}.{:09}", a / 1_000_000_000, a % 1_000_000_000)
    }
}

/// A header stamp, or the bag time when the publisher left the stamp at zero.
pub(crate) fn stamp_or(header_stamp: i64, log_time: i64) -> i64 {
    if header_stamp == 0 {
        log_time
    } else {
        header_stamp
    }
}
