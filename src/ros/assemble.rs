//! Live scan assembly: messages in, placed [`Scan`]s out, in stamp order, each once the tf
//! it needs has arrived (tf2's message filter).
//!
//! This is the live counterpart of [`crate::io::bag::read_bag`], built on the same
//! [`TfTree`] lookups and the same scan construction rules, so that a bag replayed without
//! loss maps to the same bits as the bag read offline:
//!
//! - a scan is placed when every dynamic link on its frame's path has a sample at or after
//!   its stamp (interpolation needs the sample after), or dropped when the link's first
//!   sample is later than the stamp, or when `tf_timeout` passes first;
//! - scans leave in stamp order: one waiting for tf holds back the later ones, so the
//!   mapper sees the order the offline reader sorts into;
//! - a scan stamped before one already placed (a bag replayed in a loop) is skipped.
//!
//! Scans still waiting at shutdown are the ones the offline reader counts as "after the
//! last pose" and are dropped the same way.

use crate::io::bag::msgs::{LaserScan, Odometry, TransformStamped};
use crate::io::bag::tf::{frame_name, Added, LookupError, TfTree, Transform3};
use crate::scan::{FanLayout, Pose2, Scan};
use crate::sensor::{BeamLayout, BeamShape, NoReturn, Sensor};
use std::collections::BTreeMap;
use std::fmt;
use std::time::{Duration, Instant};

/// What the assembler needs to know before the first message.
#[derive(Clone, Debug)]
pub struct AssemblerOptions {
    /// The LaserScan topic (the sensor's name, as in the offline reader).
    pub scan_topic: String,
    /// Poses from odometry instead of `/tf`: the mount of the lidar on the odometry's child
    /// frame, or `None` to take it from `/tf_static`.
    pub odometry: bool,
    pub mount: Option<Pose2>,
    /// The frame to map in; `None`: `map`, else `odom`, else the root of the lidar's tree
    /// (with odometry: the odometry's frame), decided when the first scan can be placed.
    pub fixed_frame: Option<String>,
    pub no_return: NoReturn,
    /// How long a scan may wait for its tf.
    pub tf_timeout: Duration,
}

/// Messages and samples that did not become scans, by reason (the live counterpart of the
/// bag reader's `BagSkips`, plus what only a live stream can do wrong).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AssemblySkips {
    /// Stamped before the first sample of a link on the sensor's tf path.
    pub before_first_pose: u64,
    /// Still waiting for tf after the timeout.
    pub tf_timeout: u64,
    /// Still waiting for tf at shutdown: stamped after the last sample of a link, as the
    /// offline reader counts them.
    pub after_last_pose: u64,
    /// The sensor tilted more than 45° from level.
    pub tilted: u64,
    /// No ranges, non-finite angles, a non-positive maximum range.
    pub bad_geometry: u64,
    /// Stamped before a scan already placed.
    pub stamp_backwards: u64,
    /// NaN, infinite or zero-quaternion transforms, ignored.
    pub invalid_transforms: u64,
    /// Samples giving a frame a second parent, ignored.
    pub conflicting_transforms: u64,
}

impl AssemblySkips {
    pub fn total(&self) -> u64 {
        self.before_first_pose
            + self.tf_timeout
            + self.tilted
            + self.bad_geometry
            + self.stamp_backwards
            + self.invalid_transforms
            + self.conflicting_transforms
            + self.after_last_pose
    }
}

impl fmt::Display for AssemblySkips {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let parts: Vec<String> = [
            (self.before_first_pose, "scans before the first pose"),
            (self.tf_timeout, "scans whose tf never came"),
            (self.tilted, "scans from a tilted sensor"),
            (self.bad_geometry, "scans with unusable geometry"),
            (self.stamp_backwards, "scans stamped backwards"),
            (self.invalid_transforms, "invalid tf/odometry samples"),
            (
                self.conflicting_transforms,
                "tf samples re-parenting a frame",
            ),
            (self.after_last_pose, "scans after the last pose"),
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

/// A LaserScan waiting for its pose.
struct Pending {
    scan: LaserScan,
    stamp: i64,
    arrived: Instant,
}

/// See the module documentation.
pub struct Assembler {
    opts: AssemblerOptions,
    tree: TfTree,
    /// Whether samples were added since the tree was last sorted.
    unsorted: bool,
    /// Waiting scans by (stamp, arrival number).
    pending: BTreeMap<(i64, u64), Pending>,
    arrivals: u64,
    /// The odometry's (parent, child) frames, from its first message.
    odom_frames: Option<(String, String)>,
    fixed: Option<String>,
    /// The lidar, from the first usable scan.
    sensor: Option<Sensor>,
    last_placed: Option<i64>,
    pub skips: AssemblySkips,
}

impl Assembler {
    pub fn new(opts: AssemblerOptions) -> Assembler {
        Assembler {
            fixed: opts
                .fixed_frame
                .as_deref()
                .map(|f| frame_name(f).to_string()),
            opts,
            tree: TfTree::new(),
            unsorted: false,
            pending: BTreeMap::new(),
            arrivals: 0,
            odom_frames: None,
            sensor: None,
            last_placed: None,
            skips: AssemblySkips::default(),
        }
    }

    /// The frame scans are placed in, once decided.
    pub fn fixed_frame(&self) -> Option<&str> {
        self.fixed.as_deref()
    }

    /// The lidar as a sensor, known after the first usable scan: built like the bag
    /// reader's (zero mount, the fan of the first message, its range limits).
    pub fn sensor(&self) -> Option<&Sensor> {
        self.sensor.as_ref()
    }

    fn count(&mut self, added: Added) {
        match added {
            Added::Yes => self.unsorted = true,
            Added::Invalid => self.skips.invalid_transforms += 1,
            Added::Conflict => self.skips.conflicting_transforms += 1,
        }
    }

    /// A `/tf` (`is_static` false) or `/tf_static` message; `receipt` stands in for a zero
    /// header stamp, as the log time does in a bag.
    pub fn add_tf(&mut self, transforms: &[TransformStamped], is_static: bool, receipt: i64) {
        for t in transforms {
            let stamp = if t.header.stamp == 0 {
                receipt
            } else {
                t.header.stamp
            };
            let added = self.tree.add(
                &t.header.frame_id,
                &t.child_frame_id,
                stamp,
                &t.transform,
                is_static,
            );
            self.count(added);
        }
    }

    /// An odometry message: the pose of its child frame in its frame.
    pub fn add_odometry(&mut self, o: &Odometry, receipt: i64) {
        let parent = Some(frame_name(&o.header.frame_id))
            .filter(|f| !f.is_empty())
            .unwrap_or("odom")
            .to_string();
        let child = Some(frame_name(&o.child_frame_id))
            .filter(|f| !f.is_empty())
            .unwrap_or("base_link")
            .to_string();
        let stamp = if o.header.stamp == 0 {
            receipt
        } else {
            o.header.stamp
        };
        let added = self.tree.add(&parent, &child, stamp, &o.pose, false);
        self.count(added);
        if self.odom_frames.is_none() {
            self.odom_frames = Some((parent.clone(), child.clone()));
            if self.fixed.is_none() {
                self.fixed = Some(parent);
            }
        }
    }

    fn usable(s: &LaserScan) -> bool {
        s.angle_min.is_finite()
            && s.angle_increment.is_finite()
            && s.range_max.is_finite()
            && s.range_max > 0.0
            && !s.ranges.is_empty()
    }

    /// A LaserScan: queued until its pose is known.
    pub fn add_scan(&mut self, scan: LaserScan, receipt: i64, now: Instant) {
        if !Self::usable(&scan) {
            self.skips.bad_geometry += 1;
            return;
        }
        let stamp = if scan.header.stamp == 0 {
            receipt
        } else {
            scan.header.stamp
        };
        if self.last_placed.is_some_and(|last| stamp < last) {
            self.skips.stamp_backwards += 1;
            return;
        }
        if self.sensor.is_none() {
            self.sensor = Some(self.lidar(&scan));
        }
        self.arrivals += 1;
        self.pending.insert(
            (stamp, self.arrivals),
            Pending {
                scan,
                stamp,
                arrived: now,
            },
        );
    }

    fn lidar(&self, first: &LaserScan) -> Sensor {
        let max_range = first.range_max as f64;
        let min_range = if first.range_min.is_finite() {
            (first.range_min as f64).max(0.0)
        } else {
            0.0
        };
        Sensor {
            name: self.opts.scan_topic.clone(),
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
            no_return: self.opts.no_return,
            select: None,
        }
    }

    /// Decides the fixed frame once `map` or `odom` reaches the lidar's frame (or, with
    /// `give_up`, the root of the lidar's tree: waiting longer would not connect it), and
    /// installs a given mount under the odometry's child frame.
    fn settle_frames(&mut self, laser_frame: &str, give_up: bool) {
        if let (true, Some(mount), Some((_, child))) = (
            self.opts.odometry,
            self.opts.mount,
            self.odom_frames.clone(),
        ) {
            if laser_frame != child && !self.tree.has_frame(laser_frame) {
                self.tree
                    .set_static(&child, laser_frame, &Transform3::from_pose2(&mount));
            }
        }
        if self.fixed.is_some() || !self.tree.has_frame(laser_frame) {
            return;
        }
        for candidate in ["map", "odom"] {
            if self.tree.has_frame(candidate) && self.tree.connected(candidate, laser_frame) {
                self.fixed = Some(candidate.to_string());
                return;
            }
        }
        if give_up {
            self.fixed = Some(self.tree.root_of(laser_frame).to_string());
        }
    }

    /// The scans that can be placed now, in stamp order, with their stamps; scans waiting
    /// longer than the timeout are dropped. With `shutdown`, nothing more will come: what
    /// cannot be placed now is dropped.
    pub fn ready(&mut self, now: Instant, shutdown: bool) -> Vec<(i64, Scan)> {
        if self.unsorted {
            self.tree.finish();
            self.unsorted = false;
        }
        let mut out = Vec::new();
        let level = std::f64::consts::FRAC_1_SQRT_2;
        while let Some((&key, p)) = self.pending.first_key_value() {
            let frame = frame_name(&p.scan.header.frame_id).to_string();
            let timed_out = now.duration_since(p.arrived) > self.opts.tf_timeout;
            self.settle_frames(&frame, shutdown || timed_out);
            let lookup = match &self.fixed {
                Some(fixed) => self.tree.lookup(fixed, &frame, key.0),
                None => Err(LookupError::NoPath),
            };
            let placed = match lookup {
                Ok(t) => t.planar(),
                Err(LookupError::BeforeFirst { .. }) => {
                    self.pending.remove(&key);
                    self.skips.before_first_pose += 1;
                    continue;
                }
                Err(LookupError::AfterLast { .. }) if shutdown => {
                    self.pending.remove(&key);
                    self.skips.after_last_pose += 1;
                    continue;
                }
                Err(LookupError::AfterLast { .. } | LookupError::NoPath)
                    if shutdown || timed_out =>
                {
                    self.pending.remove(&key);
                    self.skips.tf_timeout += 1;
                    continue;
                }
                Err(_) => break,
            };
            let Some(Pending { scan, stamp, .. }) = self.pending.remove(&key) else {
                break;
            };
            if placed.up.abs() < level {
                self.skips.tilted += 1;
                continue;
            }
            // Upside down, the scan turns the other way round in the fixed frame.
            let flip = if placed.up < 0.0 { -1.0 } else { 1.0 };
            self.last_placed = Some(stamp);
            out.push((
                stamp,
                Scan {
                    pose: placed.pose,
                    sensor: 0,
                    layout: Some(FanLayout {
                        start: flip * scan.angle_min as f64,
                        increment: flip * scan.angle_increment as f64,
                    }),
                    line_max_range: Some(scan.range_max as f64),
                    ranges: scan.ranges.iter().map(|&r| Some(r)).collect(),
                },
            ));
        }
        out
    }

    /// Scans waiting for their tf.
    pub fn waiting(&self) -> usize {
        self.pending.len()
    }
}
