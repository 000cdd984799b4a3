//! `conegrid info`: what is in a bag (topics, types, counts, rates, frames, the tf tree) and
//! what [`read_bag`](super::read_bag) would read from it with no options.

use super::assembler::default_fixed_frame;
use super::cloud_msg;
use super::msgs::{self, MsgKind};
use super::storage::{BagFiles, Storage, Topic, TopicCount};
use super::tf::{self, frame_name, TfTree};
use super::topics::{is_cdr, plan};
use super::{no_path_message, seconds_between, stamp_or, BagOptions, Seconds};
use crate::error::{Error, Result};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

/// One topic in [`BagInfo`].
#[derive(Clone, Debug, PartialEq)]
pub struct TopicInfo {
    /// The topic name.
    pub name: String,
    /// The message type, as the bag declares it.
    pub msg_type: String,
    /// How its messages are serialized (`cdr` for ROS 2).
    pub serialization_format: String,
    /// Messages on the topic.
    pub count: u64,
    /// Bag times of the first and last message, ns.
    pub span: Option<(i64, i64)>,
    /// The distinct `frame_id`s (LaserScan, Range, PointCloud2; `frame -> child` for
    /// Odometry).
    pub frames: Vec<String>,
    /// Messages of a known type that did not decode.
    pub undecodable: u64,
    /// LaserScan and Range readings, and how many of them are `+inf`; PointCloud2
    /// points (`width * height`).
    pub readings: u64,
    /// Of `readings`, those that are `+inf`.
    pub inf_readings: u64,
}

impl TopicInfo {
    /// Points per cloud of a PointCloud2 topic, on average over the messages that decode.
    pub fn points_per_cloud(&self) -> Option<f64> {
        let decoded = self.count.saturating_sub(self.undecodable);
        (MsgKind::from_type_name(&self.msg_type) == Some(MsgKind::PointCloud2) && decoded > 0)
            .then(|| self.readings as f64 / decoded as f64)
    }

    /// Messages per second over the topic's span.
    pub fn rate_hz(&self) -> Option<f64> {
        let (a, b) = self.span?;
        (self.count >= 2 && b > a).then(|| (self.count - 1) as f64 / seconds_between(a, b))
    }
}

/// What is in a bag, for `conegrid info`.
#[derive(Clone, Debug)]
pub struct BagInfo {
    /// The bag as named by the caller.
    pub path: PathBuf,
    /// sqlite3 or MCAP.
    pub storage: Storage,
    /// The storage files, in order.
    pub files: Vec<PathBuf>,
    /// `version` of `metadata.yaml`, when there is one.
    pub metadata_version: Option<u32>,
    /// The topics, in the order the bag declares them.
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
    let mut tree = TfTree::new();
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
                        for t in t {
                            let stamp = stamp_or(t.header.stamp, m.log_time);
                            let (parent, child) = (&t.header.frame_id, &t.child_frame_id);
                            tree.add(parent, child, stamp, &t.transform, is_static);
                        }
                    }
                    true
                }
                Err(_) => false,
            },
            Some(MsgKind::PointCloud2) => cloud_msg::point_cloud2(m.data)
                .map(|c| {
                    entry.readings += c.len();
                    f.insert(frame_name(&c.header.frame_id).to_string())
                })
                .is_ok(),
            None => true,
        };
        if !ok {
            entry.undecodable += 1;
        }
        Ok(())
    })?;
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
            "the bag has no tf links: take poses from an odometry topic, with a mount".into(),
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
                Some(MsgKind::LaserScan) => "lidar (scan topic)",
                Some(MsgKind::Range) => "sonar/IR (range topic)",
                Some(MsgKind::Odometry) => "poses (odometry topic)",
                Some(MsgKind::TfMessage) => match frame_name(&t.name) {
                    "tf" => "tf, dynamic",
                    "tf_static" => "tf, static",
                    _ => "not read (only /tf and /tf_static are tf)",
                },
                Some(MsgKind::PointCloud2) => "3-D points (cloud topic)",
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
            if let Some(n) = t.points_per_cloud() {
                write!(f, "; {n:.0} points per cloud")?;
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
            Ok(d) => write!(f, "with default options: {d}")?,
            Err(e) => write!(f, "the default options fail: {e}")?,
        }
        // Many inf readings with walls in range mean a driver marking failed measurements
        // as inf (the RPLIDAR driver does); clearing on them would erase walls.
        if let Some(t) = self.topics.iter().find(|t| {
            MsgKind::from_type_name(&t.msg_type) == Some(MsgKind::LaserScan)
                && t.inf_readings * 10 > t.readings
        }) {
            write!(
                f,
                "\nnote: {:.0}% of the readings on {} are +inf; they are left out, as nav2 and \
                 slam_toolbox do. The `clear` no-return policy would clear free space along \
                 them, which erases walls in range if the driver reports failed measurements as \
                 inf (RPLIDAR drivers do)",
                100.0 * t.inf_readings as f64 / t.readings as f64,
                t.name
            )?;
        }
        Ok(())
    }
}
