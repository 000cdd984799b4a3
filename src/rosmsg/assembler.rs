//! Sensor placement, one message at a time: the [`ScanAssembler`] turns a stream of decoded
//! ROS 2 messages (tf, tf_static, Odometry, LaserScan, Range, PointCloud2) into placed
//! [`Scan`]s and [`PlacedCloud`]s.
//!
//! Both the bag reader and a live node feed it, so a lossless replay of a bag gives the
//! scans `conegrid map` gives: the same sensors with the same indices, the same poses, in
//! the same order. What it does, in the order a message meets it:
//!
//! - **Sensors** are decided from the options and the first scan of each sensor that is
//!   handed out, so a live stream can decide them as they come: one lidar per LaserScan
//!   topic (named after the topic, beam fan and range limits from that message) and one
//!   cone per Range `frame_id` (named after the frame, width and limits from that
//!   message). They are numbered in the order the scans leave, which is stamp order, not
//!   arrival order, so a replay numbers them as the bag does; a frame whose scans are
//!   never placed makes no sensor. [`ScanAssembler::sensors`] grows as they appear;
//!   [`Scan::sensor`] indexes it.
//! - **Poses** come from a [`TfTree`] fed by `/tf` and `/tf_static` (or, with an odometry
//!   topic, by Odometry messages and `/tf_static`, plus a mount that overrides the lidar's
//!   link). A scan waits, as behind tf2's message filter, until every dynamic link between
//!   the fixed frame and its sensor frame has a sample *after* its stamp, so that no sample
//!   still to come can move it; then its pose is interpolated there.
//! - **Order**: scans are handed out in stamp order; ties by sensor (the lidar first, then
//!   the Range frames by name) and by message order. A scan is held until no message still
//!   to come can sort before it: every sensor topic has delivered a later stamp (stamps
//!   are taken to rise on each topic), or has been silent for longer than the tf timeout.
//! - **Time** is the stamps' time, never the wall clock: the newest sensor stamp seen.
//!   A scan still waiting for tf when that clock is more than [`BagOptions::tf_timeout`]
//!   past its stamp is dropped; with no timeout it waits for [`ScanAssembler::finish`].
//!   So the outcome depends on the messages and their order, not on how fast they come.
//! - **The fixed frame** is the one given, or the odometry's frame, or else decided when a
//!   buffered scan's frame first reaches a moving link (one with samples): `map` when the
//!   tree connects it, else `odom`, else the root of the frame's tree. At the end of the
//!   input (or a scan's timeout) a tree with static links only decides it too.
//! - **Point clouds** go through the same queue, clock and tf rules as scans, so clouds and
//!   scans of one input leave in one stamp order (ties: lidars, then cones, then clouds by
//!   topic). A cloud is placed with its full 3-D pose (no planar projection, no tilt
//!   limit: a 3-D lidar may be mounted at any angle) and, at the same stamp and under the
//!   same waiting rules, the pose of the band frame ([`BagOptions::band_frame`], by
//!   default `base_link`, else `base_footprint`, when the tree connects it to the fixed
//!   frame), the frame a mapper measures heights from. Its points are read out of the
//!   message when it arrives (only x, y, z are kept); a layout that cannot be read is
//!   counted in [`BagSkips::bad_cloud_layout`] and the first such error kept for the user
//!   ([`ScanAssembler::first_cloud_error`]). Clouds make no [`Sensor`]: the planar sensor
//!   model does not describe them. [`ScanAssembler::pop_placed`] hands out both kinds;
//!   [`ScanAssembler::pop`], scans only.
//!
//! Bad data never stops it; every kind is counted in [`BagSkips`]: undecodable messages,
//! unusable geometry or mismatched arrays, NaN or infinite transforms, frames no tf path
//! reaches, scans before the first pose, tf that does not come in time, scans that come
//! after later ones were handed out. Stamps that go back by more than
//! [`BagOptions::time_jump`] on a sensor topic or a tf link (a bag replayed in a loop) are
//! a new start, as in tf2: the dynamic tf samples and the buffered scans are dropped
//! (counted), the sensors, the static links and the fixed frame are kept.

use super::cdr::CdrError;
use super::cloud_msg::{self, PointCloud2};
use super::msgs::{self, LaserScan, MsgKind, Odometry, Range, TransformStamped};
use super::tf::{frame_name, Added, LookupError, Readiness, TfTree, Transform3};
use super::timing::{self, ScanStamp, Sweep};
use super::{stamp_or, BagOptions, BagOrigin, BagSkips};
use crate::scan::{FanLayout, Pose2, Reading, Scan};
use crate::sensor::{AngularWeighting, BeamLayout, BeamShape, NoReturn, Sensor};
use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// A decoded message for [`ScanAssembler::push`].
#[derive(Clone, Debug, PartialEq)]
pub enum Message {
    /// A `tf2_msgs/msg/TFMessage`; static when its topic is `/tf_static`.
    Tf(Vec<TransformStamped>),
    /// A `nav_msgs/msg/Odometry`, read on [`BagOptions::odom_topic`] only. Boxed: its
    /// covariances make it five times the size of the others.
    Odometry(Box<Odometry>),
    /// A `sensor_msgs/msg/LaserScan`: a lidar per topic.
    LaserScan(LaserScan),
    /// A `sensor_msgs/msg/Range`: a cone per `frame_id`.
    Range(Range),
    /// A `sensor_msgs/msg/PointCloud2`: a [`PlacedCloud`] per message.
    PointCloud2(PointCloud2),
}

impl Message {
    /// Decodes CDR bytes of a message of `kind` with the readers of [`msgs`].
    pub fn decode(kind: MsgKind, bytes: &[u8]) -> Result<Message, CdrError> {
        Ok(match kind {
            MsgKind::LaserScan => Message::LaserScan(msgs::laser_scan(bytes)?),
            MsgKind::Range => Message::Range(msgs::range(bytes)?),
            MsgKind::Odometry => Message::Odometry(Box::new(msgs::odometry(bytes)?)),
            MsgKind::TfMessage => Message::Tf(msgs::tf_message(bytes)?),
            MsgKind::PointCloud2 => Message::PointCloud2(cloud_msg::point_cloud2(bytes)?),
        })
    }
}

/// A scan with its pose in the fixed frame, and where it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacedScan {
    /// The scan, posed at its sensor in the fixed frame; `scan.sensor` indexes
    /// [`ScanAssembler::sensors`].
    pub scan: Scan,
    /// The message it came from.
    pub origin: BagOrigin,
}

/// A point cloud with its sensor's pose in the fixed frame at its stamp.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacedCloud {
    /// The topic it was published on.
    pub topic: String,
    /// 1-based position among the topic's messages, in the order they were pushed.
    pub index: u64,
    /// The header stamp (or the bag time where that is zero), ns since the epoch: the
    /// time of both poses.
    pub stamp: i64,
    /// The header's `frame_id`, as tf names it (no leading slash): the points' frame.
    pub frame: String,
    /// The pose of `frame` in the fixed frame (fixed ← sensor): `pose.apply(p)` puts a
    /// point in the fixed frame.
    pub pose: Transform3,
    /// The pose of the band frame in the fixed frame (fixed ← base), at the same stamp;
    /// `None` when there is no band frame, and heights are the fixed frame's.
    pub band_frame: Option<Transform3>,
    /// x, y, z of every point in `frame`, in the message's order (organized clouds row
    /// by row), no-returns (NaN) included: drop non-finite points before mapping.
    pub points: Vec<[f32; 3]>,
    /// `stamp` in seconds.
    pub time: f64,
}

impl From<PlacedCloud> for crate::cloud::Cloud {
    /// The cloud as the mapper takes it: both poses, the points, the stamp.
    fn from(c: PlacedCloud) -> Self {
        crate::cloud::Cloud {
            pose: c.pose,
            band_frame: c.band_frame,
            points: c.points,
            time: Some(c.time),
        }
    }
}

/// What [`ScanAssembler::pop_placed`] hands out: a scan or a cloud.
#[derive(Clone, Debug, PartialEq)]
pub enum Placed {
    /// A LaserScan or Range message, placed.
    Scan(PlacedScan),
    /// A PointCloud2 message, placed.
    Cloud(PlacedCloud),
}

/// Where a scan sorts among the others: stamp, then sensor (the lidar before the cones,
/// cones by frame name, then the clouds by topic), then message order.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Key {
    stamp: i64,
    /// 0 for a lidar, 1 for a cone, 2 for a cloud.
    kind: u8,
    /// The lidar's or the cloud's topic, or the cone's frame.
    name: String,
    /// 0-based position among the topic's messages.
    index: u64,
    /// Arrival order, which breaks any tie left.
    seq: u64,
}

/// A sensor message waiting for its pose.
#[derive(Clone, Debug)]
struct Pending {
    topic: String,
    frame: String,
    reading: PendingReading,
    /// When its beams were measured; a Range's is its stamp.
    sweep: Sweep,
}

#[derive(Clone, Debug)]
enum PendingReading {
    Scan(ScanReading),
    /// A cloud's points, read out of the message when it came (a third of the bytes of a
    /// typical layout, and the layout is checked once).
    Cloud(Vec<[f32; 3]>),
}

#[derive(Clone, Debug)]
enum ScanReading {
    Laser(LaserScan),
    Range(Range),
}

/// A scan taken off the queue to be placed.
struct PendingScan {
    topic: String,
    frame: String,
    reading: ScanReading,
    sweep: Sweep,
}

/// A sensor topic, for ordering and message indices.
#[derive(Clone, Debug, Default)]
struct TopicState {
    /// Messages pushed on it, valid or not.
    messages: u64,
    /// The newest stamp of its sensor messages since the last time jump.
    latest: Option<i64>,
    /// Whether its messages sort by topic (LaserScan, PointCloud2), so that one still to
    /// come at the stamp of a buffered one sorts after it; a Range topic's sort by frame.
    by_topic: bool,
}

/// cos 45°: the limit of tilt for a sensor's plane or axis.
const LEVEL: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// Turns a stream of decoded messages into placed scans; see the module documentation.
///
/// Feed it with [`push`](Self::push) (or [`push_cdr`](Self::push_cdr)), take the scans
/// that are ready with [`pop`](Self::pop) after each push, and call
/// [`finish`](Self::finish) at the end of the input to release what is still buffered.
#[derive(Clone, Debug)]
pub struct ScanAssembler {
    opts: BagOptions,
    tree: TfTree,
    skips: BagSkips,
    sensors: Vec<Sensor>,
    /// LaserScan topic -> sensor index.
    lidars: BTreeMap<String, usize>,
    /// Range frame -> sensor index.
    cones: BTreeMap<String, usize>,
    /// The frames of Range messages with usable geometry.
    range_frames: BTreeSet<String>,
    /// Sensor messages with usable geometry.
    usable: u64,
    /// Every LaserScan frame seen, and the topic each sensor frame was first seen on.
    laser_frames: BTreeSet<String>,
    /// Every PointCloud2 frame seen.
    cloud_frames: BTreeSet<String>,
    /// The band frame, once decided (`Some(None)`: none, heights are the fixed frame's).
    band: Option<Option<String>>,
    /// The first cloud that did not decode or whose layout could not be read, in words.
    cloud_error: Option<String>,
    /// Clouds handed out by [`ScanAssembler::pop`], which returns scans only, kept for
    /// [`ScanAssembler::pop_placed`].
    ready_clouds: VecDeque<PlacedCloud>,
    frame_topics: BTreeMap<String, String>,
    topics: BTreeMap<String, TopicState>,
    pending: BTreeMap<Key, Pending>,
    fixed: Option<String>,
    /// The odometry's (parent, child) frames, from its first message.
    odom_frames: Option<(String, String)>,
    /// The newest sensor stamp since the last time jump: the assembler's clock.
    clock: Option<i64>,
    /// The clock when it started (or restarted after a time jump), for topics never heard.
    clock_start: Option<i64>,
    /// The key of the last scan handed out: nothing sorting before it is handed out after.
    released: Option<Key>,
    seq: u64,
    finished: bool,
}

impl ScanAssembler {
    /// An assembler for the sensors and poses `opts` describes. Its topics
    /// ([`BagOptions::scan_topic`], [`BagOptions::range_topics`],
    /// [`BagOptions::cloud_topics`]) are the sensor topics scans and clouds are ordered
    /// across; messages of other topics are taken too.
    pub fn new(opts: &BagOptions) -> ScanAssembler {
        let mut topics = BTreeMap::new();
        let by_topic = TopicState {
            by_topic: true,
            ..TopicState::default()
        };
        for t in opts.scan_topic.iter().chain(&opts.cloud_topics) {
            topics.insert(t.clone(), by_topic.clone());
        }
        for t in &opts.range_topics {
            topics.entry(t.clone()).or_insert_with(TopicState::default);
        }
        ScanAssembler {
            opts: opts.clone(),
            tree: TfTree::new(),
            skips: BagSkips::default(),
            sensors: Vec::new(),
            lidars: BTreeMap::new(),
            cones: BTreeMap::new(),
            range_frames: BTreeSet::new(),
            usable: 0,
            laser_frames: BTreeSet::new(),
            cloud_frames: BTreeSet::new(),
            band: None,
            cloud_error: None,
            ready_clouds: VecDeque::new(),
            frame_topics: BTreeMap::new(),
            topics,
            pending: BTreeMap::new(),
            fixed: opts
                .fixed_frame
                .as_deref()
                .map(|f| frame_name(f).to_string()),
            odom_frames: None,
            clock: None,
            clock_start: None,
            released: None,
            seq: 0,
            finished: false,
        }
    }

    /// The sensors decided so far, in index order ([`Scan::sensor`]): each appears with
    /// the first scan of it [`pop`](Self::pop) hands out. Only grows; every sensor has a
    /// zero mount (scans carry the sensor's own pose).
    pub fn sensors(&self) -> &[Sensor] {
        &self.sensors
    }

    /// What was skipped so far, by kind.
    pub fn skips(&self) -> &BagSkips {
        &self.skips
    }

    /// The frame the poses are in, once decided.
    pub fn fixed_frame(&self) -> Option<&str> {
        self.fixed.as_deref()
    }

    /// The tf tree as fed so far (samples no buffered scan needs are dropped).
    pub fn tf(&self) -> &TfTree {
        &self.tree
    }

    /// Scans and clouds buffered, waiting for tf or for earlier ones.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// The band frame of the clouds, once the first cloud to be placed decided it: the one
    /// given, else `base_link`, else `base_footprint` when the tree connects it to the
    /// fixed frame; `None` also when there is none (heights are the fixed frame's).
    pub fn band_frame(&self) -> Option<&str> {
        self.band.as_ref()?.as_deref()
    }

    /// The first PointCloud2 message that did not decode or whose points could not be
    /// read, naming the topic, the message and the field, e.g. "topic /points message 3:
    /// field z missing; the cloud's fields are x, y".
    pub fn first_cloud_error(&self) -> Option<&str> {
        self.cloud_error.as_deref()
    }

    /// Messages pushed on `topic`.
    pub fn messages(&self, topic: &str) -> u64 {
        self.topics.get(topic).map_or(0, |t| t.messages)
    }

    /// The odometry's parent and child frames, once an Odometry message came.
    pub fn odometry_frames(&self) -> Option<(&str, &str)> {
        self.odom_frames
            .as_ref()
            .map(|(p, c)| (p.as_str(), c.as_str()))
    }

    /// The sensor frames seen, as the bag reader checks them: every LaserScan frame, then
    /// the Range frames that made sensors, then every PointCloud2 frame, each set sorted.
    pub fn sensor_frames(&self) -> Vec<String> {
        self.laser_frames
            .iter()
            .chain(&self.range_frames)
            .chain(&self.cloud_frames)
            .cloned()
            .collect()
    }

    /// The topic a sensor frame was first seen on.
    pub fn topic_of_frame(&self, frame: &str) -> Option<&str> {
        self.frame_topics.get(frame).map(String::as_str)
    }

    /// Decodes a CDR message of `kind` on `topic` and pushes it. A message that does not
    /// decode is counted in [`BagSkips::undecodable`] and returned as the error.
    pub fn push_cdr(
        &mut self,
        topic: &str,
        kind: MsgKind,
        received: i64,
        bytes: &[u8],
    ) -> Result<(), CdrError> {
        match Message::decode(kind, bytes) {
            Ok(m) => {
                self.push(topic, received, m);
                Ok(())
            }
            Err(e) => {
                self.skips.undecodable += 1;
                if matches!(
                    kind,
                    MsgKind::LaserScan | MsgKind::Range | MsgKind::PointCloud2
                ) {
                    let state = self.topics.entry(topic.to_string()).or_default();
                    state.messages += 1;
                    if kind == MsgKind::PointCloud2 {
                        let index = state.messages;
                        self.cloud_error
                            .get_or_insert_with(|| format!("topic {topic} message {index}: {e}"));
                    }
                }
                Err(e)
            }
        }
    }

    /// Takes one message. `received` is its bag time (or arrival time), ns since the
    /// epoch, used where the publisher left the header stamp at zero. Tf messages are
    /// static on `/tf_static`, dynamic on `/tf`, ignored on other topics; with an
    /// odometry topic, `/tf` and other topics' Odometry are ignored.
    pub fn push(&mut self, topic: &str, received: i64, message: Message) {
        match message {
            Message::Tf(transforms) => match frame_name(topic) {
                "tf_static" => self.add_tf(&transforms, received, true),
                "tf" if self.opts.odom_topic.is_none() => self.add_tf(&transforms, received, false),
                _ => {}
            },
            Message::Odometry(o) => {
                if self.opts.odom_topic.as_deref() == Some(topic) {
                    self.add_odometry(&o, received);
                }
            }
            Message::LaserScan(s) => self.add_laser(topic, received, s),
            Message::Range(r) => self.add_range(topic, received, r),
            Message::PointCloud2(c) => self.add_cloud(topic, received, c),
        }
    }

    /// Lets the clock run to `stamp` (ns) without a message, e.g. from a live node's
    /// wall clock while the sensors are silent, so that buffered scans time out.
    pub fn advance_clock(&mut self, stamp: i64) {
        self.tick(stamp);
    }

    /// Ends the input: what is buffered is placed with the tf that came (exactly at a
    /// sample or between two) or counted, and [`pop`](Self::pop) hands it all out.
    pub fn finish(&mut self) {
        self.finished = true;
        if self.fixed.is_none() {
            self.fixed = self.default_fixed_frame();
        }
    }

    /// The next scan in order, once it is placed and nothing still to come can sort
    /// before it. Clouds that leave before it are kept for [`pop_placed`](Self::pop_placed):
    /// with cloud topics, take everything with `pop_placed` instead (a cloud kept here
    /// comes out of it after the scans `pop` returned since).
    pub fn pop(&mut self) -> Option<PlacedScan> {
        loop {
            match self.next_placed()? {
                Placed::Scan(s) => return Some(s),
                Placed::Cloud(c) => self.ready_clouds.push_back(c),
            }
        }
    }

    /// The next scan or cloud in order, once it is placed and nothing still to come can
    /// sort before it.
    pub fn pop_placed(&mut self) -> Option<Placed> {
        match self.ready_clouds.pop_front() {
            Some(c) => Some(Placed::Cloud(c)),
            None => self.next_placed(),
        }
    }

    fn next_placed(&mut self) -> Option<Placed> {
        loop {
            self.decide_fixed_frame();
            let (key, p) = self.pending.first_key_value()?;
            let (key, frame, topic) = (key.clone(), p.frame.clone(), p.topic.clone());
            let is_cloud = matches!(p.reading, PendingReading::Cloud(_));
            // The pose is the sensor's at the sweep's start; deskewing needs the tf up to
            // the beam measured last.
            let (at, last) = (p.sweep.start, p.sweep.end());
            let timed_out = self.timed_out(key.stamp);
            let last_call = self.finished || timed_out;
            if !last_call && !self.nothing_can_come_before(&key, &topic) {
                return None;
            }
            if self.fixed.is_none() && timed_out && self.tree.has_frame(&frame) {
                // A tree of static links only: decide from this frame.
                self.fixed = Some(self.frame_for(&frame));
            }
            let pose = match self.fixed.as_deref() {
                None if !last_call => return None,
                None => Err(LookupError::NoPath),
                Some(fixed) => self.settled(fixed, &frame, at, last, timed_out)?,
            };
            // A cloud needs its band frame's pose too, at its stamp, by the same rules.
            let band = match (&pose, is_cloud) {
                (Ok(_), true) => self.band_pose(at, timed_out)?,
                _ => Ok(None),
            };
            let (key, p) = self.pending.pop_first().expect("a first entry");
            let beams = match (pose, self.fixed.as_deref()) {
                (Ok(t), Some(fixed)) if p.sweep.step != 0.0 => {
                    let times = (0..p.sweep.beams).map(|i| at + p.sweep.beam_offset(i));
                    times
                        .map(|t| self.tree.lookup(fixed, &frame, t))
                        .collect::<Result<Vec<_>, _>>()
                        .map(|beams| (t, Some(beams)))
                }
                (pose, _) => pose.map(|t| (t, None)),
            };
            let placed = match beams.and_then(|(t, beams)| band.map(|band| (t, beams, band))) {
                Ok((t, beams, band)) => {
                    let Pending {
                        topic,
                        frame,
                        reading,
                        sweep,
                    } = p;
                    match reading {
                        PendingReading::Cloud(points) => {
                            self.place_cloud(&key, topic, frame, points, &t, band)
                        }
                        PendingReading::Scan(reading) => {
                            let p = PendingScan {
                                topic,
                                frame,
                                reading,
                                sweep,
                            };
                            self.place(&key, p, &t, beams.as_deref()).map(Placed::Scan)
                        }
                    }
                }
                Err(e) => {
                    *match e {
                        LookupError::BeforeFirst { .. } => &mut self.skips.before_first_pose,
                        LookupError::AfterLast { .. } => &mut self.skips.after_last_pose,
                        LookupError::NoPath => &mut self.skips.no_tf_path,
                        LookupError::TimedOut => &mut self.skips.tf_timeout,
                    } += 1;
                    None
                }
            };
            // Later scans are not earlier than this one: older samples are not needed, but
            // for the sweep before a stamp that ends one.
            let lookback = match self.opts.scan_stamp {
                ScanStamp::Start => 0,
                ScanStamp::End => (timing::MAX_SWEEP * 1e9) as i64,
            };
            self.tree.forget_before(key.stamp.saturating_sub(lookback));
            self.released = Some(key);
            if placed.is_some() {
                return placed;
            }
        }
    }

    /// The transform fixed ← `frame` at `at` if it can be given for good now (`last`: the
    /// latest time the message needs tf for), the reason it never can, or `None` while
    /// it may still come: tf2's message-filter rules, and at the end of the input or past
    /// the timeout, whatever the tf that came gives.
    fn settled(
        &self,
        fixed: &str,
        frame: &str,
        at: i64,
        last: i64,
        timed_out: bool,
    ) -> Option<Result<Transform3, LookupError>> {
        Some(match self.tree.readiness(fixed, frame, last) {
            Readiness::Ready => self.tree.lookup(fixed, frame, at),
            Readiness::Never(e) => Err(e),
            // At the end of the input, a lookup exactly at a sample still works.
            _ if self.finished => self.tree.lookup(fixed, frame, at),
            Readiness::Wait if timed_out => self
                .tree
                .lookup(fixed, frame, at)
                .map_err(|_| LookupError::TimedOut),
            Readiness::NoPath if timed_out => Err(LookupError::NoPath),
            Readiness::NoPath | Readiness::Wait => return None,
        })
    }

    /// The band frame's pose at `at` for a cloud whose own pose is known (so the fixed
    /// frame is decided), as [`settled`](Self::settled) gives it; `Ok(None)` without a
    /// band frame. The first call decides the band frame.
    fn band_pose(
        &mut self,
        at: i64,
        timed_out: bool,
    ) -> Option<Result<Option<Transform3>, LookupError>> {
        // A cloud's pose was looked up, so the fixed frame is decided.
        let Some(fixed) = self.fixed.clone() else {
            return Some(Ok(None));
        };
        if self.band.is_none() {
            let band = match &self.opts.band_frame {
                Some(b) => Some(frame_name(b).to_string()),
                None => ["base_link", "base_footprint"]
                    .into_iter()
                    .find(|f| self.tree.has_frame(f) && self.tree.connected(&fixed, f))
                    .map(str::to_string),
            };
            self.band = Some(band);
        }
        let Some(Some(band)) = &self.band else {
            return Some(Ok(None));
        };
        self.settled(&fixed, band, at, at, timed_out)
            .map(|r| r.map(Some))
    }

    /// The cloud of a pending message at its sensor pose `t`, or `None` (counted).
    fn place_cloud(
        &mut self,
        key: &Key,
        topic: String,
        frame: String,
        points: Vec<[f32; 3]>,
        t: &Transform3,
        band: Option<Transform3>,
    ) -> Option<Placed> {
        if t.normalized().is_none() || band.is_some_and(|b| b.normalized().is_none()) {
            self.skips.invalid_transforms += 1;
            return None;
        }
        Some(Placed::Cloud(PlacedCloud {
            topic,
            index: key.index + 1,
            stamp: key.stamp,
            frame,
            pose: *t,
            band_frame: band,
            points,
            time: key.stamp as f64 * 1e-9,
        }))
    }

    fn add_tf(&mut self, transforms: &[TransformStamped], received: i64, is_static: bool) {
        for t in transforms {
            let stamp = stamp_or(t.header.stamp, received);
            // An invalid sample is counted and dropped; its stamp says nothing of time.
            if !is_static && t.transform.normalized().is_some() {
                self.check_time_jump(self.tree.newest(&t.child_frame_id), stamp);
            }
            self.add_transform(
                &t.header.frame_id,
                &t.child_frame_id,
                stamp,
                &t.transform,
                is_static,
            );
        }
    }

    fn add_transform(
        &mut self,
        parent: &str,
        child: &str,
        stamp: i64,
        t: &Transform3,
        is_static: bool,
    ) {
        match self.tree.add(parent, child, stamp, t, is_static) {
            Added::Yes => {}
            Added::Invalid => self.skips.invalid_transforms += 1,
            Added::Conflict => self.skips.conflicting_transforms += 1,
        }
    }

    fn add_odometry(&mut self, o: &Odometry, received: i64) {
        let stamp = stamp_or(o.header.stamp, received);
        let named = |f: &str, default: &str| {
            Some(frame_name(f))
                .filter(|f| !f.is_empty())
                .unwrap_or(default)
                .to_string()
        };
        let parent = named(&o.header.frame_id, "odom");
        let child = named(&o.child_frame_id, "base_link");
        if self.odom_frames.is_none() {
            // The odometry owns its child frame: a /tf_static link that claimed it first
            // is the one dropped.
            if self.tree.parent(&child).is_some_and(|p| p != parent) {
                self.tree.remove_link(&child);
                self.skips.conflicting_transforms += 1;
            }
            if self.fixed.is_none() {
                self.fixed = Some(parent.clone());
            }
            self.odom_frames = Some((parent.clone(), child.clone()));
            let frames: Vec<String> = self.laser_frames.iter().cloned().collect();
            for f in frames {
                self.mount(&f);
            }
        }
        if o.pose.normalized().is_some() {
            self.check_time_jump(self.tree.newest(&child), stamp);
        }
        self.add_transform(&parent, &child, stamp, &o.pose, false);
    }

    /// With odometry and a mount: pins the LaserScan frame `frame` to the odometry's child.
    fn mount(&mut self, frame: &str) {
        let (Some(mount), Some((_, child))) = (&self.opts.mount, &self.odom_frames) else {
            return;
        };
        if frame != child && self.opts.odom_topic.is_some() {
            let t = Transform3::from_pose2(mount);
            self.tree.pin_static(child, frame, &t);
        }
    }

    /// Counts a sensor message stamped `stamp` on `topic` (after checking for a jump back
    /// in time) and returns its 0-based position among the topic's messages.
    fn arrive(&mut self, topic: &str, stamp: i64, by_topic: bool) -> u64 {
        let latest = self.topics.get(topic).and_then(|t| t.latest);
        self.check_time_jump(latest, stamp);
        let state = self.topics.entry(topic.to_string()).or_default();
        state.by_topic |= by_topic;
        let index = state.messages;
        state.messages += 1;
        state.latest = Some(state.latest.map_or(stamp, |l| l.max(stamp)));
        self.tick(stamp);
        index
    }

    fn tick(&mut self, stamp: i64) {
        self.clock = Some(self.clock.map_or(stamp, |c| c.max(stamp)));
        self.clock_start.get_or_insert(stamp);
    }

    /// Queues a sensor message (the `index`th of its topic), unless it sorts before a scan
    /// already handed out.
    fn queue(&mut self, stamp: i64, index: u64, pending: Pending) {
        self.seq += 1;
        let (kind, name) = match pending.reading {
            PendingReading::Scan(ScanReading::Laser(_)) => (0, pending.topic.clone()),
            PendingReading::Scan(ScanReading::Range(_)) => (1, pending.frame.clone()),
            PendingReading::Cloud(_) => (2, pending.topic.clone()),
        };
        let key = Key {
            stamp,
            kind,
            name,
            index,
            seq: self.seq,
        };
        if self.released.as_ref().is_some_and(|r| key < *r) {
            self.skips.late += 1;
            return;
        }
        self.pending.insert(key, pending);
    }

    fn add_laser(&mut self, topic: &str, received: i64, s: LaserScan) {
        let stamp = stamp_or(s.header.stamp, received);
        let index = self.arrive(topic, stamp, true);
        let frame = frame_name(&s.header.frame_id).to_string();
        self.frame_topics
            .entry(frame.clone())
            .or_insert_with(|| topic.to_string());
        if self.laser_frames.insert(frame.clone()) {
            self.mount(&frame);
        }
        if !laser_ok(&s) {
            self.skips.bad_geometry += 1;
            return;
        }
        if s.intensity_count != 0 && s.intensity_count != s.ranges.len() {
            self.skips.mismatched_arrays += 1;
            return;
        }
        let sweep = Sweep::of(
            stamp,
            s.scan_time as f64,
            self.opts.time_increment.unwrap_or(s.time_increment as f64),
            s.ranges.len(),
            self.opts.scan_stamp,
            self.opts.deskew,
        );
        let Some(sweep) = sweep else {
            self.skips.bad_timing += 1;
            return;
        };
        self.usable += 1;
        let pending = Pending {
            topic: topic.to_string(),
            frame,
            reading: PendingReading::Scan(ScanReading::Laser(s)),
            sweep,
        };
        self.queue(stamp, index, pending);
    }

    fn add_range(&mut self, topic: &str, received: i64, r: Range) {
        let stamp = stamp_or(r.header.stamp, received);
        let index = self.arrive(topic, stamp, false);
        let frame = frame_name(&r.header.frame_id).to_string();
        if !range_ok(&r) {
            self.skips.bad_geometry += 1;
            return;
        }
        self.frame_topics
            .entry(frame.clone())
            .or_insert_with(|| topic.to_string());
        self.usable += 1;
        self.range_frames.insert(frame.clone());
        let pending = Pending {
            topic: topic.to_string(),
            frame,
            reading: PendingReading::Scan(ScanReading::Range(r)),
            sweep: Sweep {
                start: stamp,
                step: 0.0,
                beams: 1,
            },
        };
        self.queue(stamp, index, pending);
    }

    fn add_cloud(&mut self, topic: &str, received: i64, c: PointCloud2) {
        let stamp = stamp_or(c.header.stamp, received);
        let index = self.arrive(topic, stamp, true);
        let points = match c.points() {
            Ok(points) => points,
            Err(e) => {
                self.skips.bad_cloud_layout += 1;
                self.cloud_error
                    .get_or_insert_with(|| format!("topic {topic} message {}: {e}", index + 1));
                return;
            }
        };
        // Only a readable cloud's frame counts: a broken message's frame (often empty)
        // must not make the bag reader look for a tf path to it.
        let frame = frame_name(&c.header.frame_id).to_string();
        self.frame_topics
            .entry(frame.clone())
            .or_insert_with(|| topic.to_string());
        self.cloud_frames.insert(frame.clone());
        self.usable += 1;
        let pending = Pending {
            topic: topic.to_string(),
            frame,
            reading: PendingReading::Cloud(points),
            sweep: Sweep {
                start: stamp,
                step: 0.0,
                beams: 1,
            },
        };
        self.queue(stamp, index, pending);
    }

    /// The index of the sensor of a scan being handed out, deciding the sensor from it
    /// when it is the first.
    fn sensor_of(&mut self, p: &PendingScan) -> usize {
        let (known, name) = match &p.reading {
            ScanReading::Laser(_) => (self.lidars.get(&p.topic), &p.topic),
            ScanReading::Range(_) => (self.cones.get(&p.frame), &p.frame),
        };
        if let Some(&i) = known {
            return i;
        }
        let name = name.clone();
        let sensor = match &p.reading {
            ScanReading::Laser(s) => lidar(&name, s, self.opts.no_return),
            ScanReading::Range(r) => {
                let mut unique = if name.is_empty() {
                    "range".to_string()
                } else {
                    name.clone()
                };
                while self.sensors.iter().any(|s| s.name == unique) {
                    unique.push('\'');
                }
                cone(unique, r, self.opts.no_return)
            }
        };
        let i = self.sensors.len();
        self.sensors.push(sensor);
        match p.reading {
            ScanReading::Laser(_) => self.lidars.insert(name, i),
            ScanReading::Range(_) => self.cones.insert(name, i),
        };
        i
    }

    /// Sensor messages with usable geometry so far.
    pub fn usable_messages(&self) -> u64 {
        self.usable
    }

    /// A stamp more than the jump threshold before `newest` of the same stream: time went
    /// back (a bag replayed in a loop). Starts over, as tf2 does.
    fn check_time_jump(&mut self, newest: Option<i64>, stamp: i64) {
        let jump = i64::try_from(self.opts.time_jump.as_nanos()).unwrap_or(i64::MAX);
        let Some(newest) = newest else { return };
        if (newest as i128 - stamp as i128) <= jump as i128 {
            return;
        }
        self.skips.time_jumps += 1;
        self.skips.dropped_at_time_jump += self.pending.len() as u64;
        self.pending.clear();
        self.tree.clear_dynamic();
        for t in self.topics.values_mut() {
            t.latest = None;
        }
        self.clock = None;
        self.clock_start = None;
        self.released = None;
    }

    /// Whether the clock has run past `stamp` by more than the tf timeout.
    fn timed_out(&self, stamp: i64) -> bool {
        match (self.opts.tf_timeout, self.clock) {
            (Some(timeout), Some(clock)) => {
                let t = i128::try_from(timeout.as_nanos()).unwrap_or(i128::MAX);
                clock as i128 - stamp as i128 > t
            }
            _ => false,
        }
    }

    /// Whether no sensor message still to come can sort before `key`: each sensor topic
    /// has a later stamp (its own lidar or cloud topic: the same stamp will do, its
    /// messages come in order), or has been silent for longer than the tf timeout.
    fn nothing_can_come_before(&self, key: &Key, topic: &str) -> bool {
        self.topics.iter().all(|(name, t)| match t.latest {
            Some(l) if l > key.stamp => true,
            Some(l) if l == key.stamp && t.by_topic && name == topic => true,
            latest => latest
                .or(self.clock_start)
                .is_some_and(|since| self.timed_out(since)),
        })
    }

    /// Decides the default fixed frame once a sensor frame reaches a moving link, while
    /// scans wait for it.
    fn decide_fixed_frame(&mut self) {
        if self.fixed.is_some() || self.pending.is_empty() {
            return;
        }
        if let Some(f) = self.sensor_frames().iter().find(|f| self.tree.moves(f)) {
            self.fixed = Some(self.frame_for(f));
        }
    }

    /// `map`, else `odom` when the tree connects it to `frame`; else `frame`'s root.
    fn frame_for(&self, frame: &str) -> String {
        ["map", "odom"]
            .into_iter()
            .find(|c| self.tree.has_frame(c) && self.tree.connected(c, frame))
            .unwrap_or_else(|| self.tree.root_of(frame))
            .to_string()
    }

    /// The fixed frame the whole input gives: `map`, else `odom`, when connected to every
    /// sensor frame; else the root of the first sensor frame's tree.
    pub(crate) fn default_fixed_frame(&self) -> Option<String> {
        default_fixed_frame(&self.tree, &self.sensor_frames())
    }

    /// The scan of a pending message at its sensor pose `t`, or `None` (counted); with
    /// `beams`, the sensor's pose at each beam's time, deskewed.
    fn place(
        &mut self,
        key: &Key,
        p: PendingScan,
        t: &Transform3,
        beams: Option<&[Transform3]>,
    ) -> Option<PlacedScan> {
        let planar = t.planar();
        let pose = planar.pose;
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.theta.is_finite()) {
            self.skips.invalid_transforms += 1;
            return None;
        }
        let tilt = match &p.reading {
            ScanReading::Laser(_) => planar.up.abs() < LEVEL,
            ScanReading::Range(_) => planar.x_elevation.abs() > LEVEL,
        };
        if tilt {
            self.skips.tilted += 1;
            return None;
        }
        let sensor = self.sensor_of(&p);
        let (layout, line_max_range, ranges) = match p.reading {
            ScanReading::Laser(s) => {
                // Upside down, the scan turns the other way round in the fixed frame.
                let flip = if planar.up < 0.0 { -1.0 } else { 1.0 };
                let layout = FanLayout {
                    start: flip * s.angle_min as f64,
                    increment: flip * s.angle_increment as f64,
                };
                let mut ranges = self.laser_readings(&s);
                if let Some(beams) = beams {
                    let poses: Vec<Pose2> = beams.iter().map(|b| b.planar().pose).collect();
                    let (deskewed, dropped) =
                        timing::deskew(&ranges, &layout, s.range_max as f64, &pose, &poses);
                    ranges = deskewed;
                    self.skips.deskew_dropped_readings += dropped;
                }
                (Some(layout), s.range_max as f64, ranges)
            }
            ScanReading::Range(r) => {
                let reading: Reading = if r.range == f32::NEG_INFINITY {
                    self.skips.too_close_readings += 1;
                    None
                } else {
                    Some(r.range)
                };
                (None, r.max_range as f64, vec![reading])
            }
        };
        Some(PlacedScan {
            scan: Scan {
                pose,
                sensor,
                layout,
                line_max_range: Some(line_max_range),
                ranges,
                // The time of the pose: the sweep's start.
                time: Some(p.sweep.start as f64 * 1e-9),
            },
            origin: BagOrigin {
                topic: p.topic,
                index: key.index + 1,
                stamp: key.stamp,
            },
        })
    }

    /// A LaserScan's readings. By default (nav2's obstacle layer without `inf_is_valid`,
    /// slam_toolbox, Cartographer) a reading that is not a measurement inside the
    /// message's limits is left out: not finite, not positive, below `range_min`, or at or
    /// beyond `range_max` (conegrid's rule counts a reading of exactly the maximum as a
    /// no-return). The measurements that remain still clear up to a shorter `Robot::set_max_range`
    /// beyond it. With [`NoReturn::Clear`] every reading goes to the mapper, and the
    /// no-returns among them clear (REP 117).
    fn laser_readings(&mut self, s: &LaserScan) -> Vec<Reading> {
        if self.opts.no_return == Some(NoReturn::Clear) {
            return s.ranges.iter().map(|&r| Some(r)).collect();
        }
        let min = if s.range_min.is_finite() {
            s.range_min
        } else {
            0.0
        };
        s.ranges
            .iter()
            .map(|&r| {
                let kept = r.is_finite() && r > 0.0 && r >= min && r < s.range_max;
                self.skips.dropped_readings += u64::from(!kept);
                kept.then_some(r)
            })
            .collect()
    }
}

fn laser_ok(s: &LaserScan) -> bool {
    s.angle_min.is_finite()
        && s.angle_increment.is_finite()
        && s.range_max.is_finite()
        && s.range_max > 0.0
        && !s.ranges.is_empty()
}

fn range_ok(r: &Range) -> bool {
    r.field_of_view.is_finite()
        && r.field_of_view > 0.0
        && (r.field_of_view as f64) < std::f64::consts::PI
        && r.max_range.is_finite()
        && r.max_range > 0.0
}

/// A reading limit as a sensor's minimum range: finite and non-negative, and below the
/// maximum (else 0).
fn min_range(min: f32, max: f64) -> f64 {
    let min = if min.is_finite() {
        (min as f64).max(0.0)
    } else {
        0.0
    };
    if min < max {
        min
    } else {
        0.0
    }
}

/// The lidar a LaserScan topic's first usable message describes.
fn lidar(topic: &str, first: &LaserScan, no_return: Option<NoReturn>) -> Sensor {
    let max_range = first.range_max as f64;
    Sensor {
        name: topic.to_string(),
        shape: BeamShape::Ray,
        mount: Pose2::default(),
        layout: BeamLayout::Fan {
            start: first.angle_min as f64,
            increment: first.angle_increment as f64,
            count: None,
        },
        min_range: min_range(first.range_min, max_range),
        max_range,
        // What is left after the readings outside the message's limits were dropped
        // clears only where a shorter max range cuts a measurement; `Skip` stops that too.
        no_return: no_return.unwrap_or(NoReturn::Clear),
        select: None,
    }
}

/// The cone a Range frame's first usable message describes.
fn cone(name: String, first: &Range, no_return: Option<NoReturn>) -> Sensor {
    let max_range = first.max_range as f64;
    Sensor {
        name,
        shape: BeamShape::Cone {
            width: first.field_of_view as f64,
            band: None,
            weighting: AngularWeighting::None,
            arc_range: None,
            free_range: None,
        },
        mount: Pose2::default(),
        layout: BeamLayout::Mounts(vec![Pose2::default()]),
        min_range: min_range(first.min_range, max_range),
        max_range,
        // REP 117: a Range of +inf means nothing within range, which clears.
        no_return: no_return.unwrap_or(NoReturn::Clear),
        select: None,
    }
}

/// The default fixed frame: `map`, else `odom`, when connected to every sensor frame; else
/// the root of the first sensor frame's tree.
pub(crate) fn default_fixed_frame(tree: &TfTree, sensor_frames: &[String]) -> Option<String> {
    for candidate in ["map", "odom"] {
        if tree.has_frame(candidate) && sensor_frames.iter().all(|f| tree.connected(candidate, f)) {
            return Some(candidate.to_string());
        }
    }
    let first = sensor_frames.first()?;
    tree.has_frame(first)
        .then(|| tree.root_of(first).to_string())
}

#[cfg(all(test, feature = "bag"))]
mod tests {
    use super::*;
    use crate::io::bag::storage::BagFiles;
    use crate::io::bag::topics::plan;
    use crate::rosmsg::msgs::Header;
    use std::path::Path;

    const S: i64 = 1_000_000_000;

    fn header(stamp: i64, frame: &str) -> Header {
        Header {
            stamp,
            frame_id: frame.into(),
        }
    }

    fn tf(stamp: i64, parent: &str, child: &str, x: f64) -> Message {
        Message::Tf(vec![TransformStamped {
            header: header(stamp, parent),
            child_frame_id: child.into(),
            transform: Transform3::from_pose2(&Pose2::new(x, 0.0, 0.0)),
        }])
    }

    fn laser(stamp: i64, frame: &str) -> Message {
        Message::LaserScan(LaserScan {
            header: header(stamp, frame),
            angle_min: -1.0,
            angle_max: 1.0,
            angle_increment: 1.0,
            time_increment: 0.0,
            scan_time: 0.0,
            range_min: 0.1,
            range_max: 10.0,
            ranges: vec![1.0, f32::INFINITY, 20.0],
            intensity_count: 0,
        })
    }

    fn range(stamp: i64, frame: &str) -> Message {
        Message::Range(Range {
            header: header(stamp, frame),
            radiation_type: msgs::ULTRASOUND,
            field_of_view: 0.4,
            min_range: 0.02,
            max_range: 4.0,
            range: 1.0,
            variance: None,
        })
    }

    fn options() -> BagOptions {
        BagOptions {
            scan_topic: Some("/scan".into()),
            ..BagOptions::default()
        }
    }

    /// A robot driving along x at 1 m/s, tf at 10 Hz from `from` s, a scan between every
    /// two tf samples, `seconds` long.
    fn drive(a: &mut ScanAssembler, from: i64, seconds: i64, out: &mut Vec<PlacedScan>) {
        a.push("/tf_static", 0, tf(0, "base_link", "laser", 0.5));
        for k in from * 10..=(from + seconds) * 10 {
            a.push(
                "/tf",
                0,
                tf(k * S / 10, "odom", "base_link", k as f64 / 10.0),
            );
            out.extend(std::iter::from_fn(|| a.pop()));
            a.push("/scan", 0, laser(k * S / 10 + S / 20, "laser"));
            out.extend(std::iter::from_fn(|| a.pop()));
        }
    }

    /// Turning on the spot at 1°/ms in front of a wall, with a scan stamped at the end
    /// of its sweep: its pose is the heading at the sweep's start, and deskewed, every
    /// end point lies on the wall, 2 m ahead of that pose.
    #[test]
    fn an_end_stamped_sweep_is_posed_at_its_start_and_deskewed() {
        let ms = S / 1000;
        let heading = |t: i64| (t as f64 / ms as f64).to_radians();
        let turned = |t: i64| {
            Message::Tf(vec![TransformStamped {
                header: header(t, "odom"),
                child_frame_id: "base_link".into(),
                transform: Transform3::from_pose2(&Pose2::new(0.0, 0.0, heading(t))),
            }])
        };
        let (start, n) = (50 * ms, 81);
        let (angle_min, inc, dt) = ((-40f32).to_radians(), 1f32.to_radians(), 1e-3f32);
        // Beam i, measured i ms into the sweep, facing i degrees further round.
        let ranges: Vec<f32> = (0..n)
            .map(|i| {
                let a = angle_min as f64 + i as f64 * inc as f64 + heading(i * ms);
                if a.cos() > 0.2 {
                    (2.0 / a.cos()) as f32
                } else {
                    f32::INFINITY
                }
            })
            .collect();
        let scan = Message::LaserScan(LaserScan {
            header: header(start + 80 * ms, "laser"),
            angle_min,
            angle_max: angle_min + 80.0 * inc,
            angle_increment: inc,
            time_increment: dt,
            scan_time: 0.08,
            range_min: 0.1,
            range_max: 10.0,
            ranges,
            intensity_count: 0,
        });
        for deskew in [false, true] {
            let mut a = ScanAssembler::new(&BagOptions {
                scan_stamp: ScanStamp::End,
                deskew,
                ..options()
            });
            a.push("/tf_static", 0, tf(0, "base_link", "laser", 0.0));
            for k in 0..10 {
                a.push("/tf", 0, turned(k * 10 * ms));
            }
            a.push("/scan", 0, scan.clone());
            // The tf runs to 90 ms: past the sweep's start (50 ms), short of its end.
            if deskew {
                assert!(a.pop().is_none(), "deskewing needs tf up to the last beam");
                for k in 10..20 {
                    a.push("/tf", 0, turned(k * 10 * ms));
                }
            }
            let p = a.pop().unwrap().scan;
            assert!((p.pose.theta - heading(start)).abs() < 1e-6, "{:?}", p.pose);
            assert!((p.time.unwrap() - 0.05).abs() < 1e-6);
            let on_wall = p.ranges.iter().enumerate().filter(|(j, r)| {
                let a = angle_min as f64 + *j as f64 * inc as f64;
                r.is_some_and(|r| (r as f64 * a.cos() - 2.0).abs() < 1e-4)
            });
            let measured = p.ranges.iter().flatten().count();
            if deskew {
                assert_eq!(on_wall.count(), measured);
                assert_eq!(measured, 41, "{:?}", a.skips());
            } else {
                // Only the first beam, measured at the sweep's start.
                assert_eq!(on_wall.count(), 1);
            }
        }
    }

    fn tf3(stamp: i64, parent: &str, child: &str, t: Transform3) -> Message {
        Message::Tf(vec![TransformStamped {
            header: header(stamp, parent),
            child_frame_id: child.into(),
            transform: t,
        }])
    }

    /// A cloud of `points` (x, y, z as FLOAT32 in 16-byte points, with padding).
    fn cloud(stamp: i64, frame: &str, points: &[[f64; 3]]) -> Message {
        let n = points.len() as u32;
        let mut c =
            cloud_msg::build::cloud(points, 1, cloud_msg::FLOAT32, [0, 4, 8], 16, 16 * n, false);
        c.header = header(stamp, frame);
        Message::PointCloud2(c)
    }

    /// A lidar 0.2 m ahead of the base and 0.5 m up, pitched 30° down.
    fn pitched_mount() -> Transform3 {
        let (s, c) = (15f64.to_radians()).sin_cos();
        Transform3 {
            translation: [0.2, 0.0, 0.5],
            rotation: [0.0, s, 0.0, c],
        }
    }

    fn clouds_options() -> BagOptions {
        BagOptions {
            cloud_topics: vec!["/points".into()],
            ..BagOptions::default()
        }
    }

    #[test]
    fn a_cloud_is_placed_in_3d_with_its_band_frame() {
        let mut a = ScanAssembler::new(&clouds_options());
        a.push(
            "/tf_static",
            0,
            tf3(0, "base_link", "lidar", pitched_mount()),
        );
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        let nan = [f64::NAN; 3];
        a.push(
            "/points",
            0,
            cloud(S / 2, "/lidar", &[[1.0, 0.0, 0.0], nan]),
        );
        assert!(a.pop_placed().is_none(), "no tf after the stamp yet");
        a.push("/tf", 0, tf(S, "odom", "base_link", 2.0));
        let Some(Placed::Cloud(c)) = a.pop_placed() else {
            panic!("a cloud: {}", a.skips())
        };
        assert_eq!(a.fixed_frame(), Some("odom"));
        assert_eq!(a.band_frame(), Some("base_link"));
        assert_eq!(
            (c.topic.as_str(), c.index, c.stamp, c.frame.as_str()),
            ("/points", 1, S / 2, "lidar")
        );
        assert_eq!(c.time, 0.5);
        // The base halfway between x = 0 and x = 2.
        assert_eq!(
            c.band_frame,
            Some(Transform3::from_pose2(&Pose2::new(1.0, 0.0, 0.0)))
        );
        // 1 m along the lidar's x axis, 30° below the horizon, from 0.5 m up.
        let p = c.pose.apply(c.points[0].map(f64::from));
        let (s, co) = 30f64.to_radians().sin_cos();
        let want = [1.2 + co, 0.0, 0.5 - s];
        assert!(
            p.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12),
            "{p:?}"
        );
        assert!(
            c.points[1].iter().all(|v| v.is_nan()),
            "no-returns are kept"
        );
        // Clouds make no planar sensor, and are never "tilted".
        assert!(a.sensors().is_empty());
        assert_eq!(a.skips(), &BagSkips::default());
    }

    #[test]
    fn clouds_and_scans_leave_in_one_stamp_order() {
        let mut a = ScanAssembler::new(&BagOptions {
            scan_topic: Some("/scan".into()),
            ..clouds_options()
        });
        a.push("/tf_static", 0, tf(0, "base_link", "laser", 0.0));
        a.push(
            "/tf_static",
            0,
            tf3(0, "base_link", "lidar", pitched_mount()),
        );
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        a.push("/tf", 0, tf(10 * S, "odom", "base_link", 1.0));
        let p = [[1.0, 2.0, 3.0]];
        let mut out = Vec::new();
        let mut take = |a: &mut ScanAssembler| {
            while let Some(p) = a.pop_placed() {
                out.push(match p {
                    Placed::Scan(s) => ("scan", s.origin.stamp),
                    Placed::Cloud(c) => ("cloud", c.stamp),
                });
            }
        };
        a.push("/points", 0, cloud(2 * S, "lidar", &p));
        take(&mut a);
        a.push("/scan", 0, laser(S, "laser"));
        take(&mut a);
        a.push("/points", 0, cloud(3 * S, "lidar", &p));
        a.push("/scan", 0, laser(3 * S, "laser"));
        take(&mut a);
        a.push("/points", 0, cloud(4 * S, "lidar", &p));
        take(&mut a);
        a.push("/scan", 0, laser(5 * S, "laser"));
        a.finish();
        take(&mut a);
        // At 3 s, the scan before the cloud: lidars, cones, then clouds.
        assert_eq!(
            out,
            [
                ("scan", S),
                ("cloud", 2 * S),
                ("scan", 3 * S),
                ("cloud", 3 * S),
                ("cloud", 4 * S),
                ("scan", 5 * S)
            ]
        );
    }

    #[test]
    fn pop_keeps_the_clouds_for_pop_placed() {
        let mut a = ScanAssembler::new(&BagOptions {
            scan_topic: Some("/scan".into()),
            ..clouds_options()
        });
        a.push("/tf_static", 0, tf(0, "base_link", "laser", 0.0));
        a.push("/tf_static", 0, tf(0, "base_link", "lidar", 0.0));
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        a.push("/tf", 0, tf(10 * S, "odom", "base_link", 1.0));
        a.push("/points", 0, cloud(S, "lidar", &[[1.0, 0.0, 0.0]]));
        a.push("/scan", 0, laser(2 * S, "laser"));
        a.push("/points", 0, cloud(3 * S, "lidar", &[[1.0, 0.0, 0.0]]));
        assert_eq!(a.pop().map(|s| s.origin.stamp), Some(2 * S));
        assert!(a.pop().is_none());
        assert!(matches!(a.pop_placed(), Some(Placed::Cloud(c)) if c.stamp == S));
        assert!(a.pop_placed().is_none(), "the 3 s cloud waits for /scan");
    }

    #[test]
    fn unreadable_clouds_are_counted_and_the_first_error_kept() {
        let mut a = ScanAssembler::new(&clouds_options());
        a.push("/tf_static", 0, tf(0, "base_link", "lidar", 0.0));
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        let Message::PointCloud2(mut flat) = cloud(S / 10, "lidar", &[[1.0, 0.0, 0.0]]) else {
            unreachable!()
        };
        flat.fields.retain(|f| f.name != "z");
        a.push("/points", 0, Message::PointCloud2(flat));
        assert!(a
            .push_cdr("/points", MsgKind::PointCloud2, 0, &[0, 1, 0, 0, 7])
            .is_err());
        a.push("/points", 0, cloud(S / 5, "lidar", &[[1.0, 0.0, 0.0]]));
        a.push("/tf", 0, tf(S, "odom", "base_link", 1.0));
        let Some(Placed::Cloud(c)) = a.pop_placed() else {
            panic!("{}", a.skips())
        };
        // Message indices count the bad messages too.
        assert_eq!(c.index, 3);
        let s = a.skips();
        assert_eq!(
            (s.bad_cloud_layout, s.undecodable, s.scans()),
            (1, 1, 1),
            "{s}"
        );
        assert_eq!(
            a.first_cloud_error(),
            Some("topic /points message 1: field z missing; the cloud's fields are intensity, x, y, ring")
        );
        assert_eq!(a.messages("/points"), 3);
        // The broken messages' frames are not sensor frames.
        assert_eq!(a.sensor_frames(), ["lidar"]);
        let mut a = ScanAssembler::new(&clouds_options());
        assert!(a
            .push_cdr("/points", MsgKind::PointCloud2, 0, &[0, 1, 0, 0, 7])
            .is_err());
        let e = a.first_cloud_error().unwrap();
        assert!(e.starts_with("topic /points message 1: at byte 4: "), "{e}");
    }

    #[test]
    fn the_band_frame_is_the_base_the_tree_has() {
        let place = |opts: &BagOptions, base: &str| {
            let mut a = ScanAssembler::new(opts);
            a.push("/tf_static", 0, tf3(0, base, "lidar", pitched_mount()));
            a.push("/tf", 0, tf(0, "odom", base, 0.0));
            a.push("/tf", 0, tf(S, "odom", base, 1.0));
            a.push("/points", 0, cloud(S / 2, "lidar", &[[1.0, 0.0, 0.0]]));
            a.finish();
            let Some(Placed::Cloud(c)) = a.pop_placed() else {
                panic!("{}", a.skips())
            };
            (a.band_frame().map(str::to_string), c.band_frame)
        };
        let half = Some(Transform3::from_pose2(&Pose2::new(0.5, 0.0, 0.0)));
        let opts = clouds_options();
        assert_eq!(
            place(&opts, "base_footprint"),
            (Some("base_footprint".into()), half)
        );
        assert_eq!(place(&opts, "chassis"), (None, None));
        let given = BagOptions {
            band_frame: Some("/chassis".into()),
            ..clouds_options()
        };
        assert_eq!(place(&given, "chassis"), (Some("chassis".into()), half));
        // A band frame the tree never has costs every cloud, as a sensor frame would.
        let nowhere = BagOptions {
            band_frame: Some("nowhere".into()),
            ..clouds_options()
        };
        let mut a = ScanAssembler::new(&nowhere);
        a.push("/tf_static", 0, tf(0, "base_link", "lidar", 0.0));
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        a.push("/tf", 0, tf(S, "odom", "base_link", 1.0));
        a.push("/points", 0, cloud(S / 2, "lidar", &[[1.0, 0.0, 0.0]]));
        a.finish();
        assert!(a.pop_placed().is_none());
        assert_eq!(a.skips().no_tf_path, 1);
    }

    #[test]
    fn a_cloud_before_the_first_pose_or_without_tf_in_time_is_counted() {
        let mut a = ScanAssembler::new(&clouds_options());
        a.push("/tf_static", 0, tf(0, "base_link", "lidar", 0.0));
        a.push("/tf", 0, tf(S, "odom", "base_link", 0.0));
        a.push("/points", 0, cloud(S / 2, "lidar", &[[1.0, 0.0, 0.0]]));
        for k in 1..=30 {
            a.push(
                "/points",
                0,
                cloud(S + k * S / 10, "lidar", &[[1.0, 0.0, 0.0]]),
            );
        }
        assert!(a.pop_placed().is_none());
        let s = a.skips();
        // The clock is at 4 s: the clouds before 3 s waited longer than a second.
        assert_eq!((s.before_first_pose, s.tf_timeout), (1, 19), "{s}");
    }

    #[test]
    fn an_assembler_can_move_to_another_thread() {
        fn send<T: Send>(_: &T) {}
        send(&ScanAssembler::new(&options()));
    }

    #[test]
    fn a_scan_waits_for_a_sample_after_its_stamp() {
        let mut a = ScanAssembler::new(&options());
        a.push("/tf_static", 0, tf(0, "base_link", "laser", 0.5));
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        a.push("/scan", 0, laser(S / 2, "/laser"));
        assert!(a.pop().is_none(), "no tf after the stamp yet");
        assert_eq!(a.fixed_frame(), Some("odom"));
        a.push("/tf", 0, tf(S, "odom", "base_link", 2.0));
        let p = a.pop().unwrap();
        // Halfway between x = 0 and x = 2, plus the mount.
        assert_eq!((p.scan.pose.x, p.scan.pose.y), (1.5, 0.0));
        assert_eq!(p.origin.index, 1);
        assert_eq!(p.scan.sensor, 0);
        assert_eq!(a.sensors()[0].name, "/scan");
        // nav2's convention: +inf and readings beyond range_max are left out.
        assert_eq!(p.scan.ranges, vec![Some(1.0), None, None]);
        assert_eq!(a.skips().dropped_readings, 2);
        // A scan exactly at the last sample waits, and at the end it is placed there.
        a.push("/scan", 0, laser(S, "laser"));
        assert!(a.pop().is_none());
        a.finish();
        assert_eq!(a.pop().unwrap().scan.pose.x, 2.5);
        assert_eq!(a.pending(), 0);
    }

    #[test]
    fn scans_leave_in_stamp_order_across_topics() {
        let opts = BagOptions {
            range_topics: vec!["/sonar".into()],
            ..options()
        };
        let mut a = ScanAssembler::new(&opts);
        a.push("/tf_static", 0, tf(0, "base_link", "laser", 0.0));
        a.push("/tf_static", 0, tf(0, "base_link", "sonar_b", 0.0));
        a.push("/tf_static", 0, tf(0, "base_link", "sonar_a", 0.0));
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        a.push("/tf", 0, tf(10 * S, "odom", "base_link", 1.0));
        // The sonar lags: its scans at 1 s come after the lidar's at 2 s, and the lidar
        // must wait for them.
        a.push("/scan", 0, laser(2 * S, "laser"));
        assert!(a.pop().is_none(), "/sonar has said nothing yet");
        a.push("/sonar", 0, range(S, "sonar_b"));
        a.push("/sonar", 0, range(S, "sonar_a"));
        assert!(a.pop().is_none(), "/sonar may bring more at 1 s");
        a.push("/sonar", 0, range(3 * S, "sonar_a"));
        let out: Vec<PlacedScan> = std::iter::from_fn(|| a.pop()).collect();
        let order: Vec<(i64, String)> = out
            .iter()
            .map(|p| (p.origin.stamp, a.sensors()[p.scan.sensor].name.clone()))
            .collect();
        // Ties by sensor name; sensors numbered in the order their scans leave.
        let names = |v: &[(i64, &str)]| -> Vec<(i64, String)> {
            v.iter().map(|(t, n)| (*t, n.to_string())).collect()
        };
        assert_eq!(
            order,
            names(&[(S, "sonar_a"), (S, "sonar_b"), (2 * S, "/scan")])
        );
        let sensors: Vec<&str> = a.sensors().iter().map(|s| s.name.as_str()).collect();
        assert_eq!(sensors, ["sonar_a", "sonar_b", "/scan"]);
        // A message of a topic heard of only now, older than what went out, is late.
        a.push("/ir", 0, range(3 * S / 2, "ir"));
        assert_eq!((a.skips().late, a.skips().time_jumps), (1, 0));
        // On /sonar, 2 s back from its newest stamp is time starting over.
        a.push("/sonar", 0, range(S, "sonar_a"));
        assert_eq!(a.skips().time_jumps, 1);
    }

    #[test]
    fn a_bag_in_a_loop_starts_over() {
        let mut a = ScanAssembler::new(&options());
        let (mut first, mut second) = (Vec::new(), Vec::new());
        drive(&mut a, 0, 5, &mut first);
        drive(&mut a, 0, 5, &mut second);
        a.finish();
        second.extend(std::iter::from_fn(|| a.pop()));
        assert_eq!(a.skips().time_jumps, 1, "{}", a.skips());
        assert!(!first.is_empty());
        // The same scans again; only the message numbers go on.
        let scans = |v: &[PlacedScan]| v.iter().map(|p| p.scan.clone()).collect::<Vec<_>>();
        assert_eq!(scans(&first), scans(&second));
        assert_eq!(second[0].origin.index, first.len() as u64 + 2);
        assert_eq!(a.sensors().len(), 1);
    }

    #[test]
    fn an_invalid_transform_with_an_old_stamp_is_no_time_jump() {
        let mut a = ScanAssembler::new(&options());
        let mut placed = Vec::new();
        drive(&mut a, 0, 5, &mut placed);
        let mut nan = tf(0, "odom", "base_link", 0.0);
        if let Message::Tf(t) = &mut nan {
            t[0].transform.translation[0] = f64::NAN;
        }
        a.push("/tf", 0, nan);
        let s = a.skips();
        assert_eq!((s.invalid_transforms, s.time_jumps), (1, 0), "{s}");
    }

    #[test]
    fn bad_data_is_counted_and_mapping_goes_on() {
        let mut a = ScanAssembler::new(&options());
        let mut placed = Vec::new();
        drive(&mut a, 0, 1, &mut placed);
        let good = placed.len();
        // NaN pose, a mismatched array, an undecodable message, an unknown frame.
        let mut nan = tf(2 * S, "odom", "base_link", 0.0);
        if let Message::Tf(t) = &mut nan {
            t[0].transform.translation[0] = f64::NAN;
        }
        a.push("/tf", 0, nan);
        let Message::LaserScan(mut odd) = laser(S + S / 5, "laser") else {
            unreachable!()
        };
        odd.intensity_count = 2;
        a.push("/scan", 0, Message::LaserScan(odd));
        assert!(a
            .push_cdr("/scan", MsgKind::LaserScan, 0, &[0, 1, 0, 0, 7])
            .is_err());
        a.push("/scan", 0, laser(S + S / 4, "nowhere"));
        drive(&mut a, 2, 3, &mut placed);
        let s = a.skips().clone();
        assert_eq!(
            (
                s.invalid_transforms,
                s.mismatched_arrays,
                s.undecodable,
                s.no_tf_path
            ),
            (1, 1, 1, 1),
            "{s}"
        );
        assert!(placed.len() > good + 20, "{s}");
        assert!(placed
            .windows(2)
            .all(|w| w[0].origin.stamp <= w[1].origin.stamp));
        // Message indices count every message of the topic, bad ones included.
        assert!(placed.iter().any(|p| p.origin.index == 2 * 11 + 5));
    }

    #[test]
    fn tf_that_does_not_come_times_out() {
        let mut a = ScanAssembler::new(&options());
        a.push("/tf_static", 0, tf(0, "base_link", "laser", 0.0));
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        for k in 1..=30 {
            a.push("/scan", 0, laser(k * S / 10, "laser"));
            assert!(a.pop().is_none());
        }
        // The clock is at 3 s: the scans up to 2 s waited longer than a second.
        assert_eq!(a.skips().tf_timeout, 19, "{}", a.skips());
        assert_eq!(a.pending(), 11);
        // Without a timeout they wait for the end, and are after the last pose then.
        let mut a = ScanAssembler::new(&BagOptions {
            tf_timeout: None,
            ..options()
        });
        a.push("/tf_static", 0, tf(0, "base_link", "laser", 0.0));
        a.push("/tf", 0, tf(0, "odom", "base_link", 0.0));
        for k in 1..=30 {
            a.push("/scan", 0, laser(k * S / 10, "laser"));
        }
        a.finish();
        assert!(a.pop().is_none());
        assert_eq!(a.skips().after_last_pose, 30);
    }

    /// The fixture's messages in storage order, with their kinds, and the options
    /// read_bag gives the assembler.
    fn messages(bag: &Path, opts: &BagOptions) -> (BagOptions, Vec<Raw>) {
        let files = BagFiles::open(bag).unwrap();
        let plan = plan(bag, &files.topics().unwrap(), opts).unwrap();
        let mut out = Vec::new();
        files
            .read(&|t| plan.kind_of(&t.name).is_some(), &mut |m| {
                let kind = plan.kind_of(&m.topic.name).unwrap();
                out.push((m.topic.name.clone(), kind, m.log_time, m.data.to_vec()));
                Ok(())
            })
            .unwrap();
        let opts = BagOptions {
            scan_topic: plan.laser,
            range_topics: plan.ranges,
            ..opts.clone()
        };
        (opts, out)
    }

    /// A message as the bag stores it: topic, kind, bag time, CDR bytes.
    type Raw = (String, MsgKind, i64, Vec<u8>);

    #[test]
    fn a_replay_with_scans_arriving_late_gives_the_bags_scans() {
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbag2");
        let ranges = BagOptions {
            range_topics: vec!["/sonar".into(), "/ir_left".into(), "/ir_right".into()],
            ..BagOptions::default()
        };
        for (name, opts) in [
            ("turtlebot60_mcap", BagOptions::default()),
            ("ranges_sqlite3", ranges),
        ] {
            let bag = fixtures.join(name);
            let offline = crate::io::bag::read_bag(&bag, &opts).unwrap();
            let (opts, mut msgs) = messages(&bag, &opts);
            // On the wire, each scan arrives three messages later than the bag recorded
            // it, and each third sensor message five later.
            for i in (0..msgs.len()).rev() {
                if msgs[i].1 != MsgKind::TfMessage {
                    let m = msgs.remove(i);
                    let delay = if i % 3 == 0 { 5 } else { 3 };
                    msgs.insert((i + delay).min(msgs.len()), m);
                }
            }
            let mut a = ScanAssembler::new(&opts);
            let mut live = Vec::new();
            for (topic, kind, received, data) in &msgs {
                a.push_cdr(topic, *kind, *received, data).unwrap();
                live.extend(std::iter::from_fn(|| a.pop()));
            }
            a.finish();
            live.extend(std::iter::from_fn(|| a.pop()));
            // Sensors are numbered in the order scans leave, whatever order they came in.
            let scans: Vec<Scan> = live.iter().map(|p| p.scan.clone()).collect();
            assert!(scans == offline.scans, "{name}");
            assert_eq!(a.sensors(), offline.robot.sensors.as_slice(), "{name}");
            assert_eq!(a.skips(), &offline.skipped, "{name}");
        }
    }
}
