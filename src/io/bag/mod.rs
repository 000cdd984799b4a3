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
//! - [`storage`]: finding the files of a bag and streaming raw messages from them;
//! - [`cdr`]: a bounds-checked CDR reader;
//! - [`msgs`]: the standard message layouts decoded with it (bags rarely carry their
//!   message definitions);
//! - [`tf`]: 3-D transforms, interpolation and the tf tree;
//! - this file: choosing topics, turning messages into scans, and `info`.
//!
//! Nothing here panics on bad input: a corrupt or truncated file, a missing topic, a type
//! conegrid does not know, or a sensor frame the tf tree cannot reach is an [`Error`]
//! naming the file and the topic or message; scans that cannot be placed (before the
//! first pose, after the last, a sensor not level) are counted in [`BagSkips`].

pub mod cdr;
pub mod msgs;
pub mod storage;
pub mod tf;

use crate::error::{Error, Result};
use crate::scan::{FanLayout, Pose2, Reading, Scan};
use crate::sensor::{AngularWeighting, BeamLayout, BeamShape, NoReturn, Robot, Sensor};
use msgs::{LaserScan, MsgKind, Odometry, Range, TransformStamped};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};
use storage::{BagFiles, RawMessage, Storage, Topic, TopicCount};
use tf::{frame_name, Added, LookupError, TfTree, Transform3};

pub use storage::is_bag;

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
fn seconds_between(a: i64, b: i64) -> f64 {
    (b as i128 - a as i128) as f64 * 1e-9
}

/// ns since the epoch, printed as seconds with nanoseconds.
struct Seconds(i64);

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

/// The topics to read.
#[derive(Clone, Debug, Default, PartialEq)]
struct Plan {
    laser: Option<String>,
    ranges: Vec<String>,
    odom: Option<String>,
    tf_dynamic: Vec<String>,
    tf_static: Vec<String>,
}

impl Plan {
    fn kind_of(&self, topic: &str) -> Option<MsgKind> {
        if self.laser.as_deref() == Some(topic) {
            Some(MsgKind::LaserScan)
        } else if self.ranges.iter().any(|t| t == topic) {
            Some(MsgKind::Range)
        } else if self.odom.as_deref() == Some(topic) {
            Some(MsgKind::Odometry)
        } else if self
            .tf_dynamic
            .iter()
            .chain(&self.tf_static)
            .any(|t| t == topic)
        {
            Some(MsgKind::TfMessage)
        } else {
            None
        }
    }
}

fn is_cdr(topic: &Topic) -> bool {
    topic.serialization_format.eq_ignore_ascii_case("cdr")
        || topic.serialization_format.eq_ignore_ascii_case("ros2msg")
}

/// Chooses the topics, checking every one that was asked for.
fn plan(path: &Path, topics: &[(Topic, TopicCount)], opts: &BagOptions) -> Result<Plan> {
    let of_kind = |k: MsgKind| -> Vec<&str> {
        topics
            .iter()
            .filter(|(t, _)| MsgKind::from_type_name(&t.msg_type) == Some(k))
            .map(|(t, _)| t.name.as_str())
            .collect()
    };
    let check = |name: &str, want: MsgKind, option: &str| -> Result<String> {
        let Some((topic, _)) = topics.iter().find(|(t, _)| t.name == name) else {
            let same = of_kind(want);
            let all: Vec<&str> = topics.iter().map(|(t, _)| t.name.as_str()).collect();
            return Err(input(
                path,
                format!(
                    "there is no topic {name:?} in the bag ({option}); its {} topics are: {}; all topics: {}",
                    want.type_name(),
                    list(&same),
                    list(&all)
                ),
            ));
        };
        match MsgKind::from_type_name(&topic.msg_type) {
            Some(k) if k == want => {}
            Some(_) => {
                return Err(input(
                    path,
                    format!(
                        "topic {name} has type {}, but {option} needs {}",
                        topic.msg_type,
                        want.type_name()
                    ),
                ))
            }
            None => {
                return Err(input(
                    path,
                    format!(
                        "topic {name} has message type {:?}, which conegrid cannot decode ({option} needs {}); \
                         conegrid reads {}",
                        topic.msg_type,
                        want.type_name(),
                        MsgKind::ALL.map(MsgKind::type_name).join(", ")
                    ),
                ))
            }
        }
        if !is_cdr(topic) {
            return Err(input(
                path,
                format!(
                    "topic {name} is serialized as {:?}; conegrid reads CDR",
                    topic.serialization_format
                ),
            ));
        }
        Ok(name.to_string())
    };

    let lasers = of_kind(MsgKind::LaserScan);
    let laser = match (&opts.scan_topic, opts.range_topics.is_empty()) {
        (Some(t), _) => Some(check(t, MsgKind::LaserScan, "--scan-topic")?),
        (None, false) => None,
        (None, true) => match lasers.as_slice() {
            [] => None,
            [one] => Some(check(one, MsgKind::LaserScan, "the only LaserScan topic")?),
            several => {
                return Err(input(
                    path,
                    format!(
                        "the bag has several LaserScan topics ({}); choose one with --scan-topic",
                        several.join(", ")
                    ),
                ))
            }
        },
    };
    let ranges = if !opts.range_topics.is_empty() {
        opts.range_topics
            .iter()
            .map(|t| check(t, MsgKind::Range, "--range-topic"))
            .collect::<Result<Vec<_>>>()?
    } else if opts.scan_topic.is_none() && laser.is_none() {
        of_kind(MsgKind::Range)
            .into_iter()
            .map(|t| check(t, MsgKind::Range, "a Range topic"))
            .collect::<Result<Vec<_>>>()?
    } else {
        Vec::new()
    };
    if laser.is_none() && ranges.is_empty() {
        let all: Vec<&str> = topics.iter().map(|(t, _)| t.name.as_str()).collect();
        return Err(input(
            path,
            format!(
                "the bag has no sensor_msgs/msg/LaserScan or sensor_msgs/msg/Range topic to map; its topics are: {}",
                list(&all)
            ),
        ));
    }
    let odom = match &opts.odom_topic {
        Some(t) => Some(check(t, MsgKind::Odometry, "--odom-topic")?),
        None => None,
    };
    if opts.mount.is_some() && odom.is_none() {
        return Err(input(
            path,
            "--mount gives the lidar's pose on the odometry frame: it needs --odom-topic",
        ));
    }
    if opts.mount.is_some() && laser.is_none() {
        return Err(input(
            path,
            "--mount gives the LaserScan frame's pose; no LaserScan topic is read",
        ));
    }
    let mut plan = Plan {
        laser,
        ranges,
        odom,
        ..Plan::default()
    };
    for (t, _) in topics {
        if MsgKind::from_type_name(&t.msg_type) != Some(MsgKind::TfMessage) || !is_cdr(t) {
            continue;
        }
        match frame_name(&t.name) {
            "tf" if plan.odom.is_none() => plan.tf_dynamic.push(t.name.clone()),
            "tf_static" => plan.tf_static.push(t.name.clone()),
            _ => {}
        }
    }
    Ok(plan)
}

/// A decoded message with where it came from.
struct Stamped<T> {
    topic: String,
    /// 0-based.
    index: u64,
    /// Header stamp (or bag time when unstamped), ns.
    stamp: i64,
    msg: T,
}

#[derive(Default)]
struct Collected {
    lasers: Vec<Stamped<LaserScan>>,
    ranges: Vec<Stamped<Range>>,
    odom: Vec<Stamped<Odometry>>,
    /// `(is_static, bag time, transforms)` in reading order.
    tf: Vec<(bool, i64, Vec<TransformStamped>)>,
}

/// A decoding error naming the file, the topic and the message.
fn decode_error(m: &RawMessage<'_>, e: cdr::CdrError) -> Error {
    Error::Parse {
        path: m.file.to_path_buf(),
        line: (m.index + 1) as usize,
        message: format!(
            "{} message {} ({}): {e}",
            m.topic.name,
            m.index + 1,
            m.topic.msg_type
        ),
    }
}

fn collect(files: &BagFiles, plan: &Plan) -> Result<Collected> {
    let mut c = Collected::default();
    files.read(&|t| plan.kind_of(&t.name).is_some(), &mut |m| {
        let static_tf = plan.tf_static.contains(&m.topic.name);
        let topic = || m.topic.name.clone();
        match plan.kind_of(&m.topic.name) {
            Some(MsgKind::LaserScan) => {
                let msg = msgs::laser_scan(m.data).map_err(|e| decode_error(&m, e))?;
                c.lasers.push(Stamped {
                    topic: topic(),
                    index: m.index,
                    stamp: stamp_or(msg.header.stamp, m.log_time),
                    msg,
                });
            }
            Some(MsgKind::Range) => {
                let msg = msgs::range(m.data).map_err(|e| decode_error(&m, e))?;
                c.ranges.push(Stamped {
                    topic: topic(),
                    index: m.index,
                    stamp: stamp_or(msg.header.stamp, m.log_time),
                    msg,
                });
            }
            Some(MsgKind::Odometry) => {
                let msg = msgs::odometry(m.data).map_err(|e| decode_error(&m, e))?;
                c.odom.push(Stamped {
                    topic: topic(),
                    index: m.index,
                    stamp: stamp_or(msg.header.stamp, m.log_time),
                    msg,
                });
            }
            Some(MsgKind::TfMessage) => {
                let msg = msgs::tf_message(m.data).map_err(|e| decode_error(&m, e))?;
                c.tf.push((static_tf, m.log_time, msg));
            }
            None => {}
        }
        Ok(())
    })?;
    Ok(c)
}

/// Adds transforms to the tree, counting the ignored ones.
fn add_tf(tree: &mut TfTree, skips: &mut BagSkips, tf: &[(bool, i64, Vec<TransformStamped>)]) {
    for (is_static, log_time, transforms) in tf {
        for t in transforms {
            let stamp = stamp_or(t.header.stamp, *log_time);
            match tree.add(
                &t.header.frame_id,
                &t.child_frame_id,
                stamp,
                &t.transform,
                *is_static,
            ) {
                Added::Yes => {}
                Added::Invalid => skips.invalid_transforms += 1,
                Added::Conflict => skips.conflicting_transforms += 1,
            }
        }
    }
}

/// The default fixed frame: `map`, else `odom`, when connected to every sensor frame; else
/// the root of the first sensor frame's tree.
fn default_fixed_frame(tree: &TfTree, sensor_frames: &[String]) -> Option<String> {
    for candidate in ["map", "odom"] {
        if tree.has_frame(candidate) && sensor_frames.iter().all(|f| tree.connected(candidate, f)) {
            return Some(candidate.to_string());
        }
    }
    let first = sensor_frames.first()?;
    tree.has_frame(first)
        .then(|| tree.root_of(first).to_string())
}

/// Explains why `frame` cannot be reached from `fixed`.
fn no_path_message(tree: &TfTree, fixed: &str, frame: &str, topic: &str) -> String {
    let links: Vec<String> = tree
        .links()
        .iter()
        .take(24)
        .map(|l| format!("{} -> {}", l.parent, l.child))
        .collect();
    let more = tree.links().len().saturating_sub(links.len());
    let links = if links.is_empty() {
        "the bag has no tf links".to_string()
    } else if more > 0 {
        format!("tf links: {} (and {more} more)", links.join(", "))
    } else {
        format!("tf links: {}", links.join(", "))
    };
    let why = if frame.is_empty() {
        format!("the messages on {topic} have an empty frame_id")
    } else if !tree.has_frame(frame) {
        format!("frame {frame:?} (of {topic}) never appears in the tf tree")
    } else {
        format!(
            "frame {frame:?} (of {topic}) is in the tree rooted at {:?}, the fixed frame {fixed:?} in the tree rooted at {:?}",
            tree.root_of(frame),
            tree.root_of(fixed)
        )
    };
    format!(
        "no tf path from the fixed frame {fixed:?} to the sensor frame {frame:?}: {why}; {links}. \
         Choose another --fixed-frame, or give poses with --odom-topic and --mount"
    )
}

/// Reads the scans of a bag (see the module documentation and [`BagOptions`]).
pub fn read_bag(path: &Path, opts: &BagOptions) -> Result<BagData> {
    let files = BagFiles::open(path)?;
    let topics = files.topics()?;
    let plan = plan(path, &topics, opts)?;
    let c = collect(&files, &plan)?;
    let mut skips = BagSkips::default();

    // The tree the poses come from. With odometry, its links go in first, so that a
    // /tf_static link claiming the odometry's child frame is the one ignored.
    let mut tree = TfTree::new();
    let mut odom_frames = None;
    for o in &c.odom {
        let parent = Some(frame_name(&o.msg.header.frame_id))
            .filter(|f| !f.is_empty())
            .unwrap_or("odom");
        let child = Some(frame_name(&o.msg.child_frame_id))
            .filter(|f| !f.is_empty())
            .unwrap_or("base_link");
        odom_frames.get_or_insert_with(|| (parent.to_string(), child.to_string()));
        match tree.add(parent, child, o.stamp, &o.msg.pose, false) {
            Added::Yes => {}
            Added::Invalid => skips.invalid_transforms += 1,
            Added::Conflict => skips.conflicting_transforms += 1,
        }
    }
    add_tf(&mut tree, &mut skips, &c.tf);
    tree.finish();

    let laser_frames: BTreeSet<String> = c
        .lasers
        .iter()
        .map(|s| frame_name(&s.msg.header.frame_id).to_string())
        .collect();
    if let Some(odom) = &plan.odom {
        let Some((_, child)) = &odom_frames else {
            return Err(input(
                path,
                format!("the odometry topic {odom} has no messages"),
            ));
        };
        if let Some(mount) = &opts.mount {
            let t = Transform3::from_pose2(mount);
            for f in laser_frames.iter().filter(|f| *f != child) {
                tree.set_static(child, f, &t);
            }
        }
    }
    let poses_from = match (&plan.odom, &opts.mount) {
        (Some(o), Some(_)) => format!("odometry {o} and --mount"),
        (Some(o), None) => format!("odometry {o} and /tf_static"),
        (None, _) => {
            let mut used = plan.tf_dynamic.clone();
            used.extend(plan.tf_static.iter().cloned());
            if used.is_empty() {
                return Err(input(
                    path,
                    "the bag has no /tf or /tf_static topic, so the sensor poses are unknown; \
                     take them from an Odometry topic with --odom-topic (and --mount X,Y,YAW_DEG)",
                ));
            }
            format!("tf ({})", used.join(", "))
        }
    };

    // The sensors: the lidar first, then one cone per Range frame, sorted by name so that
    // both storages (and any message order) give the same robot.
    let mut sensors: Vec<Sensor> = Vec::new();
    let mut sensor_frames: Vec<String> = Vec::new();
    let laser_ok = |s: &LaserScan| {
        s.angle_min.is_finite()
            && s.angle_increment.is_finite()
            && s.range_max.is_finite()
            && s.range_max > 0.0
            && !s.ranges.is_empty()
    };
    let laser_index = match &plan.laser {
        Some(topic) => {
            let valid: Vec<&LaserScan> = c
                .lasers
                .iter()
                .map(|s| &s.msg)
                .filter(|s| laser_ok(s))
                .collect();
            let Some(first) = valid.first() else {
                return Err(input(
                    path,
                    format!(
                        "{topic} has {} messages and none with usable geometry (ranges, finite angles, range_max > 0)",
                        c.lasers.len()
                    ),
                ));
            };
            let max_range = valid.iter().map(|s| s.range_max as f64).fold(0.0, f64::max);
            let min_range = valid
                .iter()
                .map(|s| s.range_min as f64)
                .filter(|m| m.is_finite())
                .fold(f64::INFINITY, f64::min)
                .max(0.0);
            sensors.push(Sensor {
                name: topic.clone(),
                shape: BeamShape::Ray,
                mount: Pose2::default(),
                layout: BeamLayout::Fan {
                    start: first.angle_min as f64,
                    increment: first.angle_increment as f64,
                    count: None,
                },
                min_range: if min_range < max_range {
                    min_range
                } else {
                    0.0
                },
                max_range,
                no_return: opts.no_return,
                select: None,
            });
            sensor_frames.extend(laser_frames.iter().cloned());
            Some(0)
        }
        None => None,
    };
    let range_ok = |r: &Range| {
        r.field_of_view.is_finite()
            && r.field_of_view > 0.0
            && (r.field_of_view as f64) < std::f64::consts::PI
            && r.max_range.is_finite()
            && r.max_range > 0.0
    };
    // Frame -> (first valid message, min of min_range, max of max_range).
    let mut range_frames: BTreeMap<String, (&Range, f64, f64)> = BTreeMap::new();
    for r in c.ranges.iter().filter(|r| range_ok(&r.msg)) {
        let frame = frame_name(&r.msg.header.frame_id).to_string();
        let min = if r.msg.min_range.is_finite() {
            (r.msg.min_range as f64).max(0.0)
        } else {
            0.0
        };
        let e = range_frames
            .entry(frame)
            .or_insert((&r.msg, f64::INFINITY, 0.0));
        e.1 = e.1.min(min);
        e.2 = e.2.max(r.msg.max_range as f64);
    }
    let mut range_index: BTreeMap<String, usize> = BTreeMap::new();
    for (frame, (first, min, max)) in &range_frames {
        let mut name = if frame.is_empty() {
            "range".to_string()
        } else {
            frame.clone()
        };
        while sensors.iter().any(|s| s.name == name) {
            name.push('\'');
        }
        range_index.insert(frame.clone(), sensors.len());
        sensors.push(Sensor {
            name,
            shape: BeamShape::Cone {
                width: first.field_of_view as f64,
                band: None,
                weighting: AngularWeighting::None,
            },
            mount: Pose2::default(),
            layout: BeamLayout::Mounts(vec![Pose2::default()]),
            min_range: if min < max { *min } else { 0.0 },
            max_range: *max,
            no_return: opts.no_return,
            select: None,
        });
        sensor_frames.push(frame.clone());
    }
    if sensors.is_empty() {
        return Err(input(
            path,
            format!(
                "none of the {} Range messages on {} has usable geometry (0 < field_of_view < 180°, max_range > 0)",
                c.ranges.len(),
                plan.ranges.join(", ")
            ),
        ));
    }
    let robot = Robot { sensors };
    robot.validate()?;

    // The topic a sensor frame was seen on, for messages.
    let topic_of_frame = |frame: &str| -> String {
        c.lasers
            .iter()
            .map(|s| (&s.topic, &s.msg.header.frame_id))
            .chain(c.ranges.iter().map(|r| (&r.topic, &r.msg.header.frame_id)))
            .find(|(_, f)| frame_name(f) == frame)
            .map(|(t, _)| t.clone())
            .unwrap_or_default()
    };
    let fixed = match (&opts.fixed_frame, &odom_frames) {
        (Some(f), _) => {
            let f = frame_name(f).to_string();
            if !tree.has_frame(&f) {
                let frames: Vec<&str> = tree.frames().into_iter().collect();
                return Err(input(
                    path,
                    format!(
                        "the fixed frame {f:?} is not in the tf tree; its frames are: {}",
                        list(&frames)
                    ),
                ));
            }
            f
        }
        (None, Some((parent, _))) if plan.odom.is_some() => parent.clone(),
        _ => default_fixed_frame(&tree, &sensor_frames).ok_or_else(|| {
            input(path, {
                let frame = sensor_frames.first().map(String::as_str).unwrap_or("");
                no_path_message(&tree, "map", frame, &topic_of_frame(frame))
            })
        })?,
    };
    // A frame the tree never connects is an error, not a skip: every scan would go.
    for frame in &sensor_frames {
        if !tree.connected(&fixed, frame) {
            return Err(input(
                path,
                no_path_message(&tree, &fixed, frame, &topic_of_frame(frame)),
            ));
        }
    }

    let mut placed: Vec<(i64, usize, u64, Scan, BagOrigin)> = Vec::new();
    let pose_at =
        |frame: &str, stamp: i64, skips: &mut BagSkips| match tree.lookup(&fixed, frame, stamp) {
            Ok(t) => Some(t.planar()),
            Err(LookupError::BeforeFirst { .. }) => {
                skips.before_first_pose += 1;
                None
            }
            Err(LookupError::AfterLast { .. }) => {
                skips.after_last_pose += 1;
                None
            }
            Err(LookupError::NoPath) => {
                skips.no_tf_path += 1;
                None
            }
        };
    // cos 45°: the limit of tilt for a sensor's plane or axis.
    let level = std::f64::consts::FRAC_1_SQRT_2;
    if let Some(sensor) = laser_index {
        for s in &c.lasers {
            if !laser_ok(&s.msg) {
                skips.bad_geometry += 1;
                continue;
            }
            let Some(p) = pose_at(frame_name(&s.msg.header.frame_id), s.stamp, &mut skips) else {
                continue;
            };
            if p.up.abs() < level {
                skips.tilted += 1;
                continue;
            }
            // Upside down, the scan turns the other way round in the fixed frame.
            let flip = if p.up < 0.0 { -1.0 } else { 1.0 };
            let scan = Scan {
                pose: p.pose,
                sensor,
                layout: Some(FanLayout {
                    start: flip * s.msg.angle_min as f64,
                    increment: flip * s.msg.angle_increment as f64,
                }),
                line_max_range: Some(s.msg.range_max as f64),
                ranges: s.msg.ranges.iter().map(|&r| Some(r)).collect(),
                time: Some(s.stamp as f64 * 1e-9),
            };
            placed.push((s.stamp, sensor, s.index, scan, origin(s)));
        }
    }
    for r in &c.ranges {
        let frame = frame_name(&r.msg.header.frame_id);
        let (true, Some(&sensor)) = (range_ok(&r.msg), range_index.get(frame)) else {
            skips.bad_geometry += 1;
            continue;
        };
        let Some(p) = pose_at(frame, r.stamp, &mut skips) else {
            continue;
        };
        if p.x_elevation.abs() > level {
            skips.tilted += 1;
            continue;
        }
        let reading: Reading = if r.msg.range == f32::NEG_INFINITY {
            skips.too_close_readings += 1;
            None
        } else {
            Some(r.msg.range)
        };
        let scan = Scan {
            pose: p.pose,
            sensor,
            layout: None,
            line_max_range: Some(r.msg.max_range as f64),
            ranges: vec![reading],
            time: Some(r.stamp as f64 * 1e-9),
        };
        placed.push((r.stamp, sensor, r.index, scan, origin(r)));
    }
    // Stamp order; ties by sensor and message order, so the result does not depend on
    // the storage's order.
    placed.sort_by_key(|p| (p.0, p.1, p.2));
    if placed.is_empty() {
        let read = c.lasers.len() + c.ranges.len();
        return Err(input(
            path,
            format!(
                "none of the {read} scans could be placed in frame {fixed:?}: {skips}; poses come from {poses_from}"
            ),
        ));
    }
    let (scans, origins) = placed.into_iter().map(|p| (p.3, p.4)).unzip();
    Ok(BagData {
        path: path.to_path_buf(),
        storage: files.storage,
        robot,
        scans,
        origins,
        skipped: skips,
        fixed_frame: fixed,
        poses_from,
    })
}

fn origin<T>(s: &Stamped<T>) -> BagOrigin {
    BagOrigin {
        topic: s.topic.clone(),
        index: s.index + 1,
        stamp: s.stamp,
    }
}

/// One topic in [`BagInfo`].
#[derive(Clone, Debug, PartialEq)]
pub struct TopicInfo {
    pub name: String,
    pub msg_type: String,
    pub serialization_format: String,
    pub count: u64,
    /// Bag times of the first and last message, ns.
    pub span: Option<(i64, i64)>,
    /// The distinct `frame_id`s (LaserScan, Range; `frame -> child` for Odometry).
    pub frames: Vec<String>,
    /// Messages of a known type that did not decode.
    pub undecodable: u64,
    /// LaserScan and Range readings, and how many of them are `+inf`.
    pub readings: u64,
    pub inf_readings: u64,
}

impl TopicInfo {
    /// Messages per second over the topic's span.
    pub fn rate_hz(&self) -> Option<f64> {
        let (a, b) = self.span?;
        (self.count >= 2 && b > a).then(|| (self.count - 1) as f64 / seconds_between(a, b))
    }
}

/// What is in a bag, for `conegrid info`.
#[derive(Clone, Debug)]
pub struct BagInfo {
    pub path: PathBuf,
    pub storage: Storage,
    pub files: Vec<PathBuf>,
    pub metadata_version: Option<u32>,
    pub topics: Vec<TopicInfo>,
    /// Every tf link (from `/tf` and `/tf_static`).
    pub tf_links: Vec<tf::LinkInfo>,
    tree: TfTree,
    /// What `read_bag` with default options would read, or why it would fail.
    pub defaults: std::result::Result<String, String>,
}

/// Lists a bag's topics, their types, counts and rates, and its tf tree. Corrupt messages
/// are counted, not fatal; a corrupt or truncated file is an error.
pub fn info(path: &Path) -> Result<BagInfo> {
    let files = BagFiles::open(path)?;
    // MCAP summaries give counts but not per-topic spans: count while streaming instead.
    let stream_counts = files.storage == Storage::Mcap;
    let declared = if stream_counts {
        Vec::new()
    } else {
        files.topics()?
    };
    let mut order: Vec<String> = declared.iter().map(|(t, _)| t.name.clone()).collect();
    let mut table: BTreeMap<String, TopicInfo> = declared
        .into_iter()
        .map(|(t, n)| {
            (
                t.name.clone(),
                TopicInfo {
                    name: t.name,
                    msg_type: t.msg_type,
                    serialization_format: t.serialization_format,
                    count: n.count,
                    span: n.span,
                    frames: Vec::new(),
                    undecodable: 0,
                    readings: 0,
                    inf_readings: 0,
                },
            )
        })
        .collect();
    let mut frames: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut tf_messages = Vec::new();
    let known = |t: &Topic| MsgKind::from_type_name(&t.msg_type).is_some() && is_cdr(t);
    files.read(&|t| stream_counts || known(t), &mut |m| {
        let entry = table.entry(m.topic.name.clone()).or_insert_with(|| {
            order.push(m.topic.name.clone());
            TopicInfo {
                name: m.topic.name.clone(),
                msg_type: m.topic.msg_type.clone(),
                serialization_format: m.topic.serialization_format.clone(),
                count: 0,
                span: None,
                frames: Vec::new(),
                undecodable: 0,
                readings: 0,
                inf_readings: 0,
            }
        });
        if stream_counts {
            entry.count += 1;
            entry.span = Some(match entry.span {
                None => (m.log_time, m.log_time),
                Some((a, b)) => (a.min(m.log_time), b.max(m.log_time)),
            });
        }
        if !known(m.topic) {
            return Ok(());
        }
        let f = frames.entry(m.topic.name.clone()).or_default();
        let ok = match MsgKind::from_type_name(&m.topic.msg_type) {
            Some(MsgKind::LaserScan) => msgs::laser_scan(m.data)
                .map(|s| {
                    entry.readings += s.ranges.len() as u64;
                    entry.inf_readings +=
                        s.ranges.iter().filter(|r| **r == f32::INFINITY).count() as u64;
                    f.insert(frame_name(&s.header.frame_id).to_string())
                })
                .is_ok(),
            Some(MsgKind::Range) => msgs::range(m.data)
                .map(|s| {
                    entry.readings += 1;
                    entry.inf_readings += (s.range == f32::INFINITY) as u64;
                    f.insert(frame_name(&s.header.frame_id).to_string())
                })
                .is_ok(),
            Some(MsgKind::Odometry) => msgs::odometry(m.data)
                .map(|o| {
                    f.insert(format!(
                        "{} -> {}",
                        frame_name(&o.header.frame_id),
                        frame_name(&o.child_frame_id)
                    ))
                })
                .is_ok(),
            Some(MsgKind::TfMessage) => match msgs::tf_message(m.data) {
                Ok(t) => {
                    let is_static = frame_name(&m.topic.name) == "tf_static";
                    if is_static || frame_name(&m.topic.name) == "tf" {
                        tf_messages.push((is_static, m.log_time, t));
                    }
                    true
                }
                Err(_) => false,
            },
            None => true,
        };
        if !ok {
            entry.undecodable += 1;
        }
        Ok(())
    })?;
    let mut tree = TfTree::new();
    add_tf(&mut tree, &mut BagSkips::default(), &tf_messages);
    tree.finish();
    let topics: Vec<TopicInfo> = order
        .iter()
        .filter_map(|n| table.remove(n))
        .map(|mut t| {
            t.frames = frames
                .remove(&t.name)
                .map(|s| s.into_iter().collect())
                .unwrap_or_default();
            t
        })
        .collect();
    let defaults = describe_defaults(path, &topics, &tree);
    Ok(BagInfo {
        path: path.to_path_buf(),
        storage: files.storage,
        files: files.files,
        metadata_version: files.metadata_version,
        tf_links: tree.links(),
        tree,
        topics,
        defaults,
    })
}

/// What `read_bag` would do with default options, judged from the info alone.
fn describe_defaults(
    path: &Path,
    topics: &[TopicInfo],
    tree: &TfTree,
) -> std::result::Result<String, String> {
    let declared: Vec<(Topic, TopicCount)> = topics
        .iter()
        .map(|t| {
            (
                Topic {
                    name: t.name.clone(),
                    msg_type: t.msg_type.clone(),
                    serialization_format: t.serialization_format.clone(),
                },
                TopicCount::default(),
            )
        })
        .collect();
    let plan = plan(path, &declared, &BagOptions::default()).map_err(|e| match e {
        Error::Input { message, .. } => message,
        other => other.to_string(),
    })?;
    let read: Vec<&String> = plan.laser.iter().chain(&plan.ranges).collect();
    let sensor_frames: Vec<String> = topics
        .iter()
        .filter(|t| read.contains(&&t.name))
        .flat_map(|t| t.frames.iter().cloned())
        .collect();
    if tree.frames().is_empty() {
        return Err(
            "the bag has no tf links: give poses with --odom-topic TOPIC --mount X,Y,YAW_DEG"
                .into(),
        );
    }
    let Some(fixed) = default_fixed_frame(tree, &sensor_frames) else {
        return Err("the sensor frames are not in the tf tree".into());
    };
    if let Some(f) = sensor_frames.iter().find(|f| !tree.connected(&fixed, f)) {
        return Err(no_path_message(tree, &fixed, f, "a sensor topic"));
    }
    Ok(format!(
        "reads {} (frames {}), poses from tf in the fixed frame {fixed}",
        read.iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        sensor_frames.join(", ")
    ))
}

impl fmt::Display for BagInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let total: u64 = self.topics.iter().map(|t| t.count).sum();
        let first = self.topics.iter().filter_map(|t| t.span).map(|s| s.0).min();
        let last = self.topics.iter().filter_map(|t| t.span).map(|s| s.1).max();
        write!(f, "{}: rosbag2 {} bag", self.path.display(), self.storage)?;
        if let Some(v) = self.metadata_version {
            write!(f, " (metadata version {v})")?;
        }
        write!(f, ", {} file(s), {total} messages", self.files.len())?;
        if let (Some(a), Some(b)) = (first, last) {
            write!(
                f,
                " over {:.1} s, from {} s",
                seconds_between(a, b),
                Seconds(a)
            )?;
        }
        writeln!(f)?;
        writeln!(f, "topics:")?;
        let name_w = self.topics.iter().map(|t| t.name.len()).max().unwrap_or(0);
        let type_w = self
            .topics
            .iter()
            .map(|t| t.msg_type.len())
            .max()
            .unwrap_or(0);
        for t in &self.topics {
            // A rate means nothing for latched static transforms.
            let rate = Some(t)
                .filter(|t| frame_name(&t.name) != "tf_static")
                .and_then(TopicInfo::rate_hz)
                .map(|r| format!("{r:6.1} Hz"))
                .unwrap_or_else(|| " ".repeat(9));
            let role = match MsgKind::from_type_name(&t.msg_type) {
                Some(MsgKind::LaserScan) => "lidar (--scan-topic)",
                Some(MsgKind::Range) => "sonar/IR (--range-topic)",
                Some(MsgKind::Odometry) => "poses (--odom-topic)",
                Some(MsgKind::TfMessage) => match frame_name(&t.name) {
                    "tf" => "tf, dynamic",
                    "tf_static" => "tf, static",
                    _ => "not read (only /tf and /tf_static are tf)",
                },
                None => "not read",
            };
            write!(
                f,
                "  {:name_w$}  {:type_w$}  {:7} msgs {rate}  {role}",
                t.name, t.msg_type, t.count
            )?;
            if !t.frames.is_empty() {
                const SHOWN: usize = 8;
                let mut fr = t
                    .frames
                    .iter()
                    .take(SHOWN)
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", ");
                if t.frames.len() > SHOWN {
                    fr.push_str(&format!(" and {} more", t.frames.len() - SHOWN));
                }
                write!(f, "; frame {fr}")?;
            }
            if t.undecodable > 0 {
                write!(f, "; {} messages do not decode", t.undecodable)?;
            }
            if t.inf_readings > 0 {
                write!(
                    f,
                    "; {:.1}% of readings are +inf",
                    100.0 * t.inf_readings as f64 / t.readings as f64
                )?;
            }
            writeln!(f)?;
        }
        if self.tf_links.is_empty() {
            writeln!(f, "tf tree: empty (no /tf or /tf_static links)")?;
        } else {
            writeln!(
                f,
                "tf tree ({} frames; parent -> children, static links from /tf_static):",
                self.tree.frames().len()
            )?;
            let children = self.tree.children();
            let by_child: BTreeMap<&str, &tf::LinkInfo> = self
                .tf_links
                .iter()
                .map(|l| (l.child.as_str(), l))
                .collect();
            let roots: Vec<&str> = children
                .keys()
                .copied()
                .filter(|p| !by_child.contains_key(p))
                .collect();
            // Depth-first, iteratively; `seen` guards against cycles in corrupt data.
            let mut seen = BTreeSet::new();
            let mut stack: Vec<(&str, usize)> = roots.iter().rev().map(|r| (*r, 0)).collect();
            while let Some((frame, depth)) = stack.pop() {
                if !seen.insert(frame) {
                    continue;
                }
                write!(f, "  {}{frame}", "  ".repeat(depth))?;
                if let Some(l) = by_child.get(frame) {
                    if l.is_static {
                        write!(f, "  (static)")?;
                    } else if let Some((a, b)) = l.span {
                        let secs = seconds_between(a, b);
                        write!(f, "  (dynamic, {} samples", l.samples)?;
                        if secs > 0.0 && l.samples > 1 {
                            write!(f, ", {:.1} Hz", (l.samples - 1) as f64 / secs)?;
                        }
                        write!(f, ")")?;
                    }
                }
                writeln!(f)?;
                if let Some(kids) = children.get(frame) {
                    stack.extend(kids.iter().rev().map(|k| (*k, depth + 1)));
                }
            }
            // Frames on a cycle have no root; name them so they are not silently lost.
            let lost: Vec<&str> = by_child
                .keys()
                .copied()
                .filter(|c| !seen.contains(c))
                .collect();
            if !lost.is_empty() {
                writeln!(f, "  (frames in a cycle, unreachable: {})", lost.join(", "))?;
            }
        }
        match &self.defaults {
            Ok(d) => writeln!(f, "conegrid map with no options {d}")?,
            Err(e) => writeln!(f, "conegrid map needs options: {e}")?,
        }
        write!(
            f,
            "options: --scan-topic TOPIC, --range-topic TOPIC (repeatable), --odom-topic TOPIC \
             [--mount X,Y,YAW_DEG], --fixed-frame FRAME, --no-return clear|skip"
        )?;
        // Many inf readings with walls in range mean a driver marking failed measurements
        // as inf (the RPLIDAR driver does); clearing on them erases walls.
        if let Some(t) = self.topics.iter().find(|t| {
            MsgKind::from_type_name(&t.msg_type) == Some(MsgKind::LaserScan)
                && t.inf_readings * 10 > t.readings
        }) {
            write!(
                f,
                "\nnote: {:.0}% of the readings on {} are +inf. If its driver reports failed \
                 measurements as inf (RPLIDAR drivers do), map with --no-return skip: clearing \
                 free space along them erases walls that are in range",
                100.0 * t.inf_readings as f64 / t.readings as f64,
                t.name
            )?;
        }
        Ok(())
    }
}
