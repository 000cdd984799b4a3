//! Reading ROS 2 bags (rosbag2, sqlite3 and MCAP storage) into a [`Robot`] and [`Scan`]s,
//! with no ROS installation.
//!
//! What is read:
//!
//! - `sensor_msgs/msg/LaserScan` on one topic: a [`BeamShape::Ray`](crate::sensor::BeamShape::Ray) sensor whose beam
//!   angles and maximum range come from each message.
//! - `sensor_msgs/msg/Range` on any number of topics: one [`BeamShape::Cone`](crate::sensor::BeamShape::Cone) sensor per
//!   `frame_id` (sonar or IR), beam width = `field_of_view`.
//! - poses from the tf tree (`/tf`, `/tf_static`), or from a `nav_msgs/msg/Odometry` topic
//!   plus the sensor mount (given, or from `/tf_static`).
//! - `sensor_msgs/msg/PointCloud2` on any number of topics, by [`read_bag_clouds`]: each
//!   cloud's points in its own frame, with the full 3-D pose of that frame in the fixed
//!   frame at its stamp and the pose of the band frame (the robot's base, which heights
//!   are measured from) at the same stamp. [`read_bag`] leaves clouds alone.
//!
//! Every [`Scan`] carries the pose of the *sensor* in the fixed frame at the message's
//! header stamp (or, with [`BagOptions::scan_stamp`] `End`, at the start of the sweep the
//! stamp ends; with [`BagOptions::deskew`], every beam re-projected from its own time:
//! see [`timing`]), so the robot's sensors all have zero mounts; this is what lets one bag mix
//! sensors whose mounts differ, or change, without a robot description. A LaserScan's
//! `range_max` becomes [`Scan::line_max_range`], so a `Robot::set_max_range` given to the mapper
//! still caps it. LaserScan readings follow nav2's and slam_toolbox's convention unless
//! [`BagOptions::no_return`] says otherwise: `+inf` and readings outside the message's
//! `[range_min, range_max)` are left out, not cleared along.
//!
//! [`read_bag`] and [`read_bag_clouds`] stream the bag's messages, in storage order,
//! through the same [`ScanAssembler`] a live node feeds, so both give the same scans and
//! clouds.
//!
//! The layers, each in its own file:
//!
//! - `storage` (internal): finding the files of a bag and streaming raw messages from them;
//! - `cdr` (internal): a bounds-checked CDR reader;
//! - [`msgs`]: the standard message layouts decoded with it (bags rarely carry their
//!   message definitions);
//! - [`cloud_msg`]: PointCloud2, whose point layout each message describes: decoded, and
//!   its x, y, z read out of any layout;
//! - [`tf`]: 3-D transforms, interpolation and the tf tree;
//! - [`timing`]: when a LaserScan's beams were measured, and the sweep deskewed;
//! - `topics` (internal): which topics of a bag to read;
//! - [`assembler`]: sensor placement, one message at a time: the sensors, the poses, the
//!   order;
//! - `info` (internal): what is in a bag, for [`info()`];
//! - this file: the options and results, [`read_bag`] and [`read_bag_clouds`].
//!
//! Nothing here panics on bad input: a corrupt or truncated file, a missing topic, a type
//! conegrid does not know, or a sensor frame the tf tree cannot reach is an [`Error`]
//! naming the file and the topic or message; scans that cannot be placed (before the
//! first pose, after the last, a sensor not level, ...) are counted in [`BagSkips`].

mod info;
pub(crate) mod storage;
pub(crate) mod topics;

// The messages, tf and the assembler are shared with the live node and need no storage:
// they live in `crate::rosmsg`; the bag's API names them here as well.
pub use crate::rosmsg::{assembler, cloud_msg, msgs, tf, timing};
pub(crate) use crate::rosmsg::{stamp_or, Seconds};
pub use crate::rosmsg::{
    BagOptions, BagOrigin, BagSkips, CdrError, CloudError, Message, Placed, PlacedCloud,
    PlacedScan, PointCloud2, ScanAssembler, ScanStamp, DEFAULT_TF_TIMEOUT, DEFAULT_TIME_JUMP,
};

use crate::error::{Error, Result};
use crate::scan::Scan;
use crate::sensor::Robot;
use msgs::MsgKind;
use std::path::{Path, PathBuf};
use storage::{BagFiles, RawMessage};
use tf::TfTree;

pub use info::{info, BagInfo, TopicInfo};
pub use storage::{is_bag, Storage};

/// Seconds from `a` to `b` (ns), without overflow whatever the stamps.
pub(crate) fn seconds_between(a: i64, b: i64) -> f64 {
    (b as i128 - a as i128) as f64 * 1e-9
}

/// What [`read_bag`] found.
#[derive(Clone, Debug)]
pub struct BagData {
    /// The bag as named by the caller.
    pub path: PathBuf,
    /// sqlite3 or MCAP.
    pub storage: Storage,
    /// One sensor per LaserScan topic (named after the topic) and per Range frame (named
    /// after the frame), all with zero mounts.
    pub robot: Robot,
    /// In stamp order; `pose` is the sensor's pose in [`BagData::fixed_frame`].
    pub scans: Vec<Scan>,
    /// Same length as `scans`.
    pub origins: Vec<BagOrigin>,
    /// What did not become scans, by kind.
    pub skipped: BagSkips,
    /// The frame the poses are in.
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
         Choose another fixed frame, or take poses from an odometry topic with a mount"
    )
}

/// A decoding error naming the file, the topic and the message.
fn decode_error(m: &RawMessage<'_>, e: CdrError) -> Error {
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

/// Reads the scans of a bag (see the module documentation and [`BagOptions`]): its
/// messages, in storage order, through a [`ScanAssembler`].
pub fn read_bag(path: &Path, opts: &BagOptions) -> Result<BagData> {
    let files = BagFiles::open(path)?;
    let plan = topics::plan(path, &files.topics()?, opts)?;
    let poses_from = poses_from(path, &plan, opts)?;
    let mut assembler = ScanAssembler::new(&BagOptions {
        scan_topic: plan.laser.clone(),
        range_topics: plan.ranges.clone(),
        odom_topic: plan.odom.clone(),
        ..opts.clone()
    });
    let mut placed = Vec::new();
    files.read(&|t| plan.kind_of(&t.name).is_some(), &mut |m| {
        if let Some(kind) = plan.kind_of(&m.topic.name) {
            assembler
                .push_cdr(&m.topic.name, kind, m.log_time, m.data)
                .map_err(|e| decode_error(&m, e))?;
            placed.extend(std::iter::from_fn(|| assembler.pop()));
        }
        Ok(())
    })?;
    assembler.finish();
    placed.extend(std::iter::from_fn(|| assembler.pop()));
    check_placement(path, &plan, &assembler, placed.is_empty(), &poses_from)?;
    let (scans, origins) = placed.into_iter().map(|p| (p.scan, p.origin)).unzip();
    Ok(BagData {
        path: path.to_path_buf(),
        storage: files.storage,
        robot: Robot::new(assembler.sensors().to_vec()),
        scans,
        origins,
        skipped: assembler.skips().clone(),
        fixed_frame: assembler.fixed_frame().unwrap_or_default().to_string(),
        poses_from,
    })
}

/// What [`read_bag_clouds`] found.
#[derive(Clone, Debug)]
pub struct BagClouds {
    /// The bag as named by the caller.
    pub path: PathBuf,
    /// sqlite3 or MCAP.
    pub storage: Storage,
    /// The clouds placed, in stamp order (ties by topic, then message order), each with
    /// its sensor's pose and the band frame's in [`BagClouds::fixed_frame`].
    pub clouds: Vec<PlacedCloud>,
    /// The LaserScan and Range scans placed alongside, in stamp order, when a scan or
    /// range topic was chosen ([`BagOptions::scan_topic`], [`BagOptions::range_topics`]);
    /// empty otherwise. With `clouds`, the one stamp order the assembler hands out.
    pub scans: Vec<PlacedScan>,
    /// The sensors of `scans` ([`Scan::sensor`] indexes it), all with zero mounts.
    pub robot: Robot,
    /// What was not placed, by kind; clouds whose points cannot be read are in
    /// [`BagSkips::bad_cloud_layout`], those that do not decode in
    /// [`BagSkips::undecodable`].
    pub skipped: BagSkips,
    /// The first cloud that did not decode or could not be read, naming the topic, the
    /// message and the field, e.g. "topic /points message 1: field z missing; ...".
    pub first_cloud_error: Option<String>,
    /// The frame the poses are in.
    pub fixed_frame: String,
    /// The frame of [`PlacedCloud::band_frame`], `None` when there is none.
    pub band_frame: Option<String>,
    /// Where the poses came from, in words.
    pub poses_from: String,
}

impl BagClouds {
    /// One sentence for a command-line summary.
    pub fn summary(&self) -> String {
        let mut topics: Vec<&str> = self.clouds.iter().map(|c| c.topic.as_str()).collect();
        topics.sort_unstable();
        topics.dedup();
        let points: usize = self.clouds.iter().map(|c| c.points.len()).sum();
        let mut out = format!(
            "{} clouds ({points} points) from {} ({} bag; topics {}; poses from {} in frame {}, heights from {})",
            self.clouds.len(),
            self.path.display(),
            self.storage,
            list(&topics),
            self.poses_from,
            self.fixed_frame,
            self.band_frame.as_deref().unwrap_or(&self.fixed_frame),
        );
        if !self.scans.is_empty() {
            out.push_str(&format!("; {} scans", self.scans.len()));
        }
        out.push_str(&format!("; {}", self.skipped));
        if let Some(e) = &self.first_cloud_error {
            out.push_str(&format!(" (first unreadable cloud: {e})"));
        }
        out
    }
}

/// Where the poses come from, in words, or the error of a bag with no pose source.
fn poses_from(path: &Path, plan: &topics::Plan, opts: &BagOptions) -> Result<String> {
    Ok(match (&plan.odom, &opts.mount) {
        (Some(o), Some(_)) => format!("odometry {o} and the given mount"),
        (Some(o), None) => format!("odometry {o} and /tf_static"),
        (None, _) => {
            let mut used = plan.tf_dynamic.clone();
            used.extend(plan.tf_static.iter().cloned());
            if used.is_empty() {
                return Err(input(
                    path,
                    "the bag has no /tf or /tf_static topic, so the sensor poses are unknown; \
                     take them from an Odometry topic (the odometry topic option, with a mount)",
                ));
            }
            format!("tf ({})", used.join(", "))
        }
    })
}

/// The message kinds of the bag's topics that conegrid reads, from the storage's topic
/// list alone (no message is read): what a caller asks before choosing between
/// [`read_bag`] and [`read_bag_clouds`].
pub fn topic_kinds(path: &Path) -> Result<Vec<(String, MsgKind)>> {
    let files = BagFiles::open(path)?;
    Ok(files
        .topics()?
        .into_iter()
        .filter_map(|(t, _)| Some((t.name.clone(), MsgKind::from_type_name(&t.msg_type)?)))
        .collect())
}

/// Reads the point clouds of a bag: those of [`BagOptions::cloud_topics`], or of every
/// PointCloud2 topic, placed with poses from tf (or odometry, as for [`read_bag`]) by the
/// [`ScanAssembler`] a live node feeds. Scans of a scan or range topic chosen in `opts`
/// are placed alongside, in the same order.
///
/// A cloud that does not decode or whose points cannot be read is skipped and counted
/// (the first is told in [`BagClouds::first_cloud_error`]); any other message that does
/// not decode stops the reading with an error, as in [`read_bag`]. So do a fixed frame,
/// a sensor frame or a given band frame the tf tree never connects, and a bag where no
/// cloud could be placed.
pub fn read_bag_clouds(path: &Path, opts: &BagOptions) -> Result<BagClouds> {
    let files = BagFiles::open(path)?;
    let plan = topics::plan_clouds(path, &files.topics()?, opts)?;
    let poses_from = poses_from(path, &plan, opts)?;
    let mut assembler = ScanAssembler::new(&BagOptions {
        scan_topic: plan.laser.clone(),
        range_topics: plan.ranges.clone(),
        cloud_topics: plan.clouds.clone(),
        odom_topic: plan.odom.clone(),
        ..opts.clone()
    });
    let (mut clouds, mut scans) = (Vec::new(), Vec::new());
    let mut take = |assembler: &mut ScanAssembler| {
        while let Some(p) = assembler.pop_placed() {
            match p {
                Placed::Cloud(c) => clouds.push(c),
                Placed::Scan(s) => scans.push(s),
            }
        }
    };
    files.read(&|t| plan.kind_of(&t.name).is_some(), &mut |m| {
        if let Some(kind) = plan.kind_of(&m.topic.name) {
            match assembler.push_cdr(&m.topic.name, kind, m.log_time, m.data) {
                // The assembler counted it and keeps the first error for the summary.
                Err(_) if kind == MsgKind::PointCloud2 => {}
                r => r.map_err(|e| decode_error(&m, e))?,
            }
            take(&mut assembler);
        }
        Ok(())
    })?;
    assembler.finish();
    take(&mut assembler);
    check_clouds(
        path,
        &plan,
        opts,
        &assembler,
        clouds.is_empty(),
        &poses_from,
    )?;
    Ok(BagClouds {
        path: path.to_path_buf(),
        storage: files.storage,
        clouds,
        scans,
        robot: Robot::new(assembler.sensors().to_vec()),
        skipped: assembler.skips().clone(),
        first_cloud_error: assembler.first_cloud_error().map(str::to_string),
        fixed_frame: assembler.fixed_frame().unwrap_or_default().to_string(),
        band_frame: assembler.band_frame().map(str::to_string),
        poses_from,
    })
}

/// [`read_bag_clouds`]' errors of a whole bag: as [`check_placement`]'s, for clouds.
fn check_clouds(
    path: &Path,
    plan: &topics::Plan,
    opts: &BagOptions,
    assembler: &ScanAssembler,
    nothing_placed: bool,
    poses_from: &str,
) -> Result<()> {
    if let (Some(odom), None) = (&plan.odom, assembler.odometry_frames()) {
        return Err(input(
            path,
            format!("the odometry topic {odom} has no messages"),
        ));
    }
    let read: u64 = plan.clouds.iter().map(|t| assembler.messages(t)).sum();
    let first_error = || {
        assembler
            .first_cloud_error()
            .map(|e| format!(" (the first: {e})"))
            .unwrap_or_default()
    };
    if assembler.usable_messages() == 0 {
        return Err(input(
            path,
            format!(
                "none of the {read} PointCloud2 messages on {} can be read{}",
                plan.clouds.join(", "),
                first_error()
            ),
        ));
    }
    let fixed = checked_frames(path, plan.odom.is_some(), assembler)?;
    let tree = assembler.tf();
    if let Some(band) = opts.band_frame.as_deref().map(tf::frame_name) {
        if !tree.connected(fixed, band) {
            let frames: Vec<&str> = tree.frames().into_iter().collect();
            return Err(input(
                path,
                format!(
                    "the band frame {band:?} is not connected to the fixed frame {fixed:?} in the tf tree; its frames are: {}",
                    list(&frames)
                ),
            ));
        }
    }
    if nothing_placed {
        return Err(input(
            path,
            format!(
                "none of the {read} clouds on {} could be placed in frame {fixed:?}: {}{}; poses come from {poses_from}",
                plan.clouds.join(", "),
                assembler.skips(),
                first_error()
            ),
        ));
    }
    Ok(())
}

/// The errors a whole bag can tell that a stream cannot: a pose source with no messages,
/// no usable sensor, a fixed frame or a sensor frame the tree never has, nothing placed.
fn check_placement(
    path: &Path,
    plan: &topics::Plan,
    assembler: &ScanAssembler,
    nothing_placed: bool,
    poses_from: &str,
) -> Result<()> {
    if let (Some(odom), None) = (&plan.odom, assembler.odometry_frames()) {
        return Err(input(
            path,
            format!("the odometry topic {odom} has no messages"),
        ));
    }
    if assembler.usable_messages() == 0 {
        return Err(input(
            path,
            match &plan.laser {
                Some(topic) => format!(
                    "{topic} has {} messages and none with usable geometry (ranges, finite angles, range_max > 0)",
                    assembler.messages(topic)
                ),
                None => format!(
                    "none of the {} Range messages on {} has usable geometry (0 < field_of_view < 180°, max_range > 0)",
                    plan.ranges.iter().map(|t| assembler.messages(t)).sum::<u64>(),
                    plan.ranges.join(", ")
                ),
            },
        ));
    }
    // Sensors come with their first placed scans: with none placed, the errors below say
    // why.
    let fixed = checked_frames(path, plan.odom.is_some(), assembler)?;
    if nothing_placed {
        let read: u64 = plan
            .laser
            .iter()
            .chain(&plan.ranges)
            .map(|t| assembler.messages(t))
            .sum();
        return Err(input(
            path,
            format!(
                "none of the {read} scans could be placed in frame {fixed:?}: {}; poses come from {poses_from}",
                assembler.skips()
            ),
        ));
    }
    Ok(())
}

/// The fixed frame, checked for scans and clouds alike: the sensors placed so far make a
/// valid robot, without odometry a fixed frame must have been decided, it must be in the
/// tf tree, and every sensor frame must be connected to it (a frame the tree never
/// connects is an error, not a skip: every scan would go).
fn checked_frames<'a>(path: &Path, odom: bool, assembler: &'a ScanAssembler) -> Result<&'a str> {
    let robot = Robot::new(assembler.sensors().to_vec());
    if !robot.sensors.is_empty() {
        robot.validate()?;
    }
    let tree = assembler.tf();
    let sensor_frames = assembler.sensor_frames();
    let topic_of = |frame: &str| assembler.topic_of_frame(frame).unwrap_or_default();
    let fixed = match (odom, assembler.fixed_frame()) {
        (false, None) => {
            let frame = sensor_frames.first().map(String::as_str).unwrap_or("");
            return Err(input(
                path,
                no_path_message(tree, "map", frame, topic_of(frame)),
            ));
        }
        (_, fixed) => fixed.unwrap_or_default(),
    };
    if !tree.has_frame(fixed) {
        let frames: Vec<&str> = tree.frames().into_iter().collect();
        return Err(input(
            path,
            format!(
                "the fixed frame {fixed:?} is not in the tf tree; its frames are: {}",
                list(&frames)
            ),
        ));
    }
    if let Some(frame) = sensor_frames.iter().find(|f| !tree.connected(fixed, f)) {
        return Err(input(
            path,
            no_path_message(tree, fixed, frame, topic_of(frame)),
        ));
    }
    Ok(fixed)
}
