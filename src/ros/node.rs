//! The DDS side of `conegrid ros`: one participant and node, the subscriptions (LaserScan,
//! Range or PointCloud2, `/tf`, `/tf_static`, odometry) and the map publishers, and the
//! loop that takes messages, places them with [`ScanAssembler`] (the bag reader's own),
//! inserts them and publishes what changed.
//!
//! QoS follows what ROS 2 drivers, tf2 and map servers use, so stock nodes match:
//!
//! | topic | reliability | durability | history |
//! |---|---|---|---|
//! | scan, range, cloud topics (sensor data) | best effort (`RosOptions::reliable_sensors` for lossless replay) | volatile | keep last 1000 |
//! | `/tf` | reliable | volatile | keep last 100 |
//! | `/tf_static` | reliable | transient local | keep last 100 |
//! | odometry | best effort / reliable as the scans | volatile | keep last 1000 |
//! | map, `/map_metadata` | reliable | transient local | keep last 1 |
//! | `/map_updates` | reliable | volatile | keep last 100 |
//! | `/costmap`, `/costmap_raw`, `/costmap_updates`, `/distance_field` (`--costmap`) | reliable | transient local | keep last 1 (nav2's costmap QoS) |
//!
//! A best-effort reader matches both best-effort and reliable writers; a reliable one only
//! reliable writers, which is why sensor data defaults to best effort.
//!
//! Every message is taken as its CDR bytes (`super::raw`) and given to
//! [`ScanAssembler::push_cdr`] as the bag reader gives a bag's: one decoder, and a
//! lossless replay places the same scans and clouds in the same order as `conegrid map`
//! of the bag. Nothing that arrives stops the node: a message that does not decode, or
//! decodes but cannot be used, is counted in the assembler's [`BagSkips`].
//!
//! Point clouds ([`BagOptions::cloud_topics`], `sensor_msgs/msg/PointCloud2`): a cloud
//! that does not decode, or whose layout
//! cannot be read (no x, y or z, sizes that do not add up), is skipped and counted in
//! [`BagSkips`] (`undecodable`, `bad_cloud_layout`), the first told by
//! [`RosNode::first_cloud_error`] with its topic, message and field; one the mapper
//! refuses (a pose outside the map's extent) is counted in [`WireStats::clouds_refused`].
//! Each placed cloud goes into the map through [`MapperConfig::cloud`] with the band
//! frame's pose ([`BagOptions::band_frame`]), as in `conegrid map`. A node maps either
//! scans or clouds: the mapper's sensors are the streams' for scans and the configured
//! robot's for clouds, as the two offline paths have them.
//!
//! With a matcher ([`RosOptions::matcher`]) the node localizes as it maps, as
//! slam_toolbox does: each scan's pose from the streams is taken as odometry and refined
//! against the map so far by the same [`Localizer`] `conegrid map --match` uses (no loop
//! closure live), the map is in [`RosOptions::map_frame`], and the correction goes out on
//! `/tf` as the transform from the map frame to the fixed (odometry) frame (REP 105),
//! once per scan and then every [`CORRECTION_PERIOD`], stamped [`CORRECTION_AHEAD`]
//! past the last scan so that tf2 lookups up to then need no extrapolation. Transforms
//! into the map frame that arrive on `/tf` (the node's own, echoed back, or another
//! localizer's) are ignored and counted, so they can never become the pose source.
//!
//! **Overload.** Placed scans and clouds wait in a bounded queue
//! ([`RosOptions::queue_capacity`]) between the readers and the mapper; each spin maps
//! from its front for at most [`RosOptions::map_budget`] and then publishes, so `/map`
//! keeps its period however fast frames come. When the queue is full the oldest frame is
//! dropped, the newest kept, and every drop counted ([`WireStats::queue_dropped`]); the
//! DDS threads never wait for the mapper (the readers' histories are keep-last).
//!
//! **Checkpoints and resume** ([`RosOptions::checkpoint`], [`RosOptions::resume`]): see
//! [`super::checkpoint`]. A resumed node starts from the map on disk and skips every scan
//! or cloud stamped at or before its `last_scan_stamp`, counted in
//! [`WireStats::before_resume`], so a lossless replay resumed after a kill gives the
//! bits of one uninterrupted run. (With matching the localizer starts afresh on the
//! resumed map; its poses then need not be those of one run.)
//!
//! **Message time** ([`RosOptions::use_sim_time`]): see [`super::clock`].
//!
//! With `localhost_only`, RustDDS uses the loopback interface only (multicast joins and
//! sends, advertised locators) and finds peers on this host by unicast to the well-known
//! ports on 127.0.0.1.

use super::checkpoint::{CheckpointOptions, CheckpointOutcome, Checkpointer};
use super::clock::{decode_clock, SimClock, Tick, CLOCK_TYPE};
use super::grid::{self, GridFrame};
use super::msgs::{
    dds_type_name, Header, MapMetaData, OccupancyGrid, OccupancyGridUpdate, RosType, TfMessage,
    TransformStamped,
};
use super::raw::{subscribe_raw, subscribe_raw_named, take_raw, RawCdr, RawReader};
use super::RosError;
use crate::cloud::Cloud;
use crate::io::trajectory::TimedPose;
use crate::map::CellRect;
use crate::matching::{Fallback, Localizer, MatchStats, MatcherConfig};
use crate::rosmsg::msgs::{tf_message, MsgKind};
use crate::rosmsg::tf::Transform3;
use crate::rosmsg::{BagOptions, BagSkips, Message, Placed, PlacedCloud, ScanAssembler};
use crate::scan::{between, Pose2, Scan};
use crate::sensor::{BeamSelect, Robot, Sensor};
use crate::{Mapper, MapperConfig};
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::dds::{Context, Node, Publisher, Subscription};
use ros2_client::qos::{Durability, History, QosProfile, Reliability, WhenFull};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions};
use serde::Serialize;
use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// What [`RosNode::take_mapped`] hands over.
#[derive(Clone, Debug, Default)]
pub struct MappedFrames {
    /// Scans, at the poses they went into the map at.
    pub scans: Vec<Scan>,
    /// Clouds.
    pub clouds: Vec<Cloud>,
    /// With [`RosOptions::costmap`]: the costs last published on `/costmap_raw`, over
    /// the published grid, in [`crate::map::Raster`] order (row 0 at the largest y).
    pub costmap: Option<MappedCosts>,
}

/// A published costmap as [`RosNode::take_mapped`] hands it over.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MappedCosts {
    /// Cell coordinates of the lower-left cell.
    pub origin_cell: (i32, i32),
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// nav2 costs (0 free .. 254 lethal, 255 unknown), `width * height`.
    pub cells: Vec<u8>,
}

/// The most scans, and the most clouds, [`RosOptions::keep_mapped`] holds between two
/// takes: a caller that stops taking costs a bounded amount of memory.
pub const MAX_KEPT_FRAMES: usize = 1000;

/// The node's settings: topics, QoS, timing; the mapping itself is a [`MapperConfig`].
#[derive(Clone, Debug)]
pub struct RosOptions {
    /// The DDS domain (`ROS_DOMAIN_ID`).
    pub domain_id: u16,
    /// Use the loopback interface only (`ROS_LOCALHOST_ONLY=1`).
    pub localhost_only: bool,
    /// The node's name in the ROS graph.
    pub node_name: String,
    /// The sensor topics, the pose source and how scans and clouds are assembled: the
    /// options `conegrid map` reads bags with, so live and offline place them alike. A
    /// `scan_topic` of `None` means `/scan` unless range or cloud topics are given; cloud
    /// topics go with no scan or range topic.
    pub topics: BagOptions,
    /// Sensor data (scans, ranges, clouds, odometry) reliable instead of best effort.
    pub reliable_sensors: bool,
    /// Where the grid goes (`_updates` and `_metadata` beside it).
    pub map_topic: String,
    /// A whole grid at least this often while the map changes (and whenever its extent
    /// does).
    pub publish_period: Duration,
    /// Caps every sensor's range, as `Robot::set_max_range` does for bags.
    pub max_range: Option<f64>,
    /// Only beams in this cone, as `Robot::set_select`.
    pub select: Option<BeamSelect>,
    /// The most cells a published grid holds. When every observed tile would need more
    /// (one far-away pose stretches the box), the node publishes the tiles around the
    /// robot that fit, and counts it in [`WireStats::bounded_grids`], instead of
    /// expanding the map without a bound.
    pub max_grid_cells: u64,
    /// Localize while mapping: each scan's pose is refined by scan-to-map matching with
    /// these settings and the correction published on `/tf` (see the module
    /// documentation). `None`: the poses the streams give are used as they are.
    pub matcher: Option<MatcherConfig>,
    /// The frame of the map and of the published correction's parent when matching
    /// (REP 105's `map`; slam_toolbox's `map_frame`).
    pub map_frame: String,
    /// Keep the pose every scan went into the map at, with its stamp
    /// ([`Finished::poses`]; `conegrid ros --poses-out`).
    pub record_poses: bool,
    /// Keep a copy of every scan (at the pose it went in at) and cloud mapped since the
    /// last [`RosNode::take_mapped`], for a caller that shows them (the live view); at
    /// most [`MAX_KEPT_FRAMES`] are kept between takes.
    pub keep_mapped: bool,
    /// Publish nav2's costmap of the map with these inflation parameters, and the
    /// distance field ([`super::costmap`]).
    pub costmap: Option<crate::costmap::InflationParams>,
    /// Write the map every period to this prefix, off the scan path ([`super::checkpoint`]).
    pub checkpoint: Option<CheckpointOptions>,
    /// Start from the map (a checkpoint, or any map `map --resume` reads) under this
    /// prefix, skipping scans and clouds stamped at or before its `last_scan_stamp`. Read
    /// when the node is made: a file that is not a map is an error then.
    pub resume: Option<PathBuf>,
    /// The most placed scans and clouds waiting for the mapper; beyond it the oldest is
    /// dropped and counted ([`WireStats::queue_dropped`]).
    pub queue_capacity: usize,
    /// The longest a spin maps before it publishes (at least one frame is mapped).
    pub map_budget: Duration,
    /// Run the timers on `/clock` (message time) instead of the host's clock, and stamp
    /// the assembler's receipt times with it ([`super::clock`]).
    pub use_sim_time: bool,
}

/// The default [`RosOptions::queue_capacity`]: what a sensor reader's history holds.
pub const DEFAULT_QUEUE_CAPACITY: usize = 1000;
/// The default [`RosOptions::map_budget`].
pub const DEFAULT_MAP_BUDGET: Duration = Duration::from_millis(100);

/// How often the last map → odometry correction is sent again while no scan comes
/// (slam_toolbox's `transform_publish_period`).
pub const CORRECTION_PERIOD: Duration = Duration::from_millis(20);
/// How far past its scan a correction is stamped (slam_toolbox's `transform_timeout`).
pub const CORRECTION_AHEAD: Duration = Duration::from_millis(200);

impl Default for RosOptions {
    fn default() -> Self {
        RosOptions {
            domain_id: 0,
            localhost_only: false,
            node_name: "conegrid".into(),
            topics: BagOptions::default(),
            reliable_sensors: false,
            map_topic: "/map".into(),
            publish_period: Duration::from_secs(1),
            max_range: None,
            select: None,
            max_grid_cells: crate::map::DEFAULT_MAX_RASTER_CELLS,
            matcher: None,
            map_frame: "map".into(),
            record_poses: false,
            keep_mapped: false,
            costmap: None,
            checkpoint: None,
            resume: None,
            queue_capacity: DEFAULT_QUEUE_CAPACITY,
            map_budget: DEFAULT_MAP_BUDGET,
            use_sim_time: false,
        }
    }
}

impl RosOptions {
    /// The LaserScan topic subscribed to.
    pub fn scan_topic(&self) -> Option<String> {
        let others = !self.topics.range_topics.is_empty() || !self.topics.cloud_topics.is_empty();
        match (&self.topics.scan_topic, others) {
            (Some(t), _) => Some(t.clone()),
            (None, false) => Some("/scan".into()),
            (None, true) => None,
        }
    }

    /// Why these options cannot make a node, if they cannot: clouds mixed with scans, or
    /// with what only scans have (matching, recorded poses).
    fn check_clouds(&self) -> Result<(), RosError> {
        if self.topics.cloud_topics.is_empty() {
            return Ok(());
        }
        let refuse = |m: &str| Err(RosError::Mapping(crate::Error::Config(m.to_string())));
        if self.topics.scan_topic.is_some() || !self.topics.range_topics.is_empty() {
            return refuse("a node maps either scans (a scan or range topic) or point clouds (cloud topics), not both");
        }
        if self.matcher.is_some() {
            return refuse(
                "matching corrects planar scans; point clouds are mapped at their tf poses",
            );
        }
        if self.record_poses {
            return refuse("recorded poses are those of planar scans; point clouds are mapped at their tf poses");
        }
        Ok(())
    }
}

/// The largest domain id whose RTPS ports fit in 16 bits (7400 + 250·d + offsets).
pub const MAX_DOMAIN_ID: u16 = 232;

/// `ROS_DOMAIN_ID` as ROS reads it: unset or empty is domain 0.
pub fn domain_id_from_env(value: Option<&str>) -> Result<u16, RosError> {
    let Some(text) = value.map(str::trim).filter(|t| !t.is_empty()) else {
        return Ok(0);
    };
    text.parse::<u16>()
        .ok()
        .filter(|d| *d <= MAX_DOMAIN_ID)
        .ok_or_else(|| RosError::DomainId(text.to_string()))
}

/// What came and went over the wire.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WireStats {
    /// LaserScan and Range messages (those that do not decode too: the assembler decodes
    /// every message, and counts those in [`BagSkips::undecodable`]).
    pub scans_received: u64,
    /// PointCloud2 messages, as [`WireStats::scans_received`].
    pub clouds_received: u64,
    /// TFMessages on `/tf` and `/tf_static`.
    pub tf_received: u64,
    /// Odometry messages.
    pub odometry_received: u64,
    /// Samples the DDS layer could not hand over (none is expected: the readers take the
    /// bytes of every encoding); what does not decode is in [`BagSkips::undecodable`].
    pub undecodable: u64,
    /// Scans that went into the map.
    pub scans_inserted: u64,
    /// Clouds that went into the map.
    pub clouds_inserted: u64,
    /// Clouds placed but refused by the mapper (a pose or point outside the map's extent)
    /// and skipped; the first is told by [`Finished::first_refused_cloud`].
    pub clouds_refused: u64,
    /// Whole OccupancyGrids sent.
    pub grids_published: u64,
    /// OccupancyGridUpdates sent.
    pub updates_published: u64,
    /// Whole grids that covered only the part of the map around the robot, because every
    /// observed tile would have made a grid larger than [`RosOptions::max_grid_cells`].
    pub bounded_grids: u64,
    /// Map → odometry corrections sent on `/tf` (matching only).
    pub corrections_published: u64,
    /// Transforms into the map frame received on `/tf` or `/tf_static` while matching,
    /// and ignored (the node's own, or another localizer's).
    pub map_transforms_ignored: u64,
    /// Samples of every input topic that their writers numbered but that never reached
    /// the node: lost on the wire, replaced in a reliable writer's keep-last history, or
    /// dropped by the node's own reader history (gaps in each writer's sequence numbers).
    pub samples_lost: u64,
    /// Placed scans and clouds dropped, oldest first, because
    /// [`RosOptions::queue_capacity`] were already waiting for the mapper.
    pub queue_dropped: u64,
    /// Scans and clouds skipped because the resumed map already held them (stamped at or
    /// before its `last_scan_stamp`).
    pub before_resume: u64,
    /// Checkpoints written.
    pub checkpoints_written: u64,
    /// Checkpoints that could not be written (the last good one was kept).
    pub checkpoint_failures: u64,
    /// `/clock` samples (with [`RosOptions::use_sim_time`]); those that do not decode are
    /// in [`WireStats::undecodable`].
    pub clock_received: u64,
    /// Times `/clock` went back by more than the time-jump threshold (a restarted replay).
    pub clock_jumps_back: u64,
}

/// Something the caller may want to tell ([`RosNode::take_notes`]); the library does not
/// print.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum NodeNote {
    /// A checkpoint was written, or failed (at most one a period).
    Checkpoint(CheckpointOutcome),
    /// `/clock` went back (ns since the epoch): a replay restarted; the map is kept.
    ClockJumpedBack {
        /// The time before.
        from: i64,
        /// The time after.
        to: i64,
    },
}

/// What a node's session made ([`RosNode::finish`]).
pub struct Finished {
    /// The mapper (`None` when no scan came).
    pub mapper: Option<Mapper>,
    /// What came and went over the wire.
    pub wire: WireStats,
    /// Scans and samples the assembler skipped.
    pub skips: BagSkips,
    /// With [`RosOptions::record_poses`]: the pose every scan went in at (the matched one
    /// when matching) in the map's frame, stamped with its message's header stamp.
    pub poses: Vec<TimedPose>,
    /// What the localizer did, the last scans included (`None` without matching, or when
    /// no scan came).
    pub match_stats: Option<MatchStats>,
    /// Every scan that fell back to odometry while matching, with why.
    pub fallbacks: Vec<Fallback>,
    /// The first cloud that did not decode or whose points could not be read, naming its
    /// topic, message and field ([`ScanAssembler::first_cloud_error`]).
    pub first_cloud_error: Option<String>,
    /// The first cloud the mapper refused, with its topic and message.
    pub first_refused_cloud: Option<String>,
    /// The frame cloud heights were measured from, once the first cloud decided it.
    pub band_frame: Option<String>,
    /// What [`RosNode::take_notes`] had not handed over yet, the last checkpoint's
    /// outcome included.
    pub notes: Vec<NodeNote>,
}

/// The topics that carry the map.
struct MapPublishers {
    grid: Publisher<OccupancyGrid>,
    updates: Publisher<OccupancyGridUpdate>,
    metadata: Publisher<MapMetaData>,
    costmap: Option<CostmapPublishers>,
}

/// `--costmap`: the costmap kept live and the topics it goes out on.
struct CostmapPublishers {
    live: super::costmap::LiveCostmap,
    grid: Publisher<OccupancyGrid>,
    raw: Publisher<super::costmap::Costmap>,
    updates: Publisher<OccupancyGridUpdate>,
    distance: Publisher<OccupancyGrid>,
}

const SCAN: Token = Token(0);
const TF: Token = Token(1);
const TF_STATIC: Token = Token(2);
const ODOM: Token = Token(3);
/// Range topic `i` is `Token(RANGES + i)`.
const RANGES: usize = 16;
/// Cloud topic `i` is `Token(CLOUDS + i)`.
const CLOUDS: usize = 1 << 16;
const CLOCK: Token = Token(4);

/// A topic name as ROS resolves an absolute one: `scan` is `/scan` for a node in `/`.
pub(crate) fn absolute(name: &str) -> Result<Name, RosError> {
    let full = if name.starts_with('/') {
        name.to_string()
    } else {
        format!("/{name}")
    };
    Name::parse(&full).map_err(|e| RosError::TopicName(name.to_string(), format!("{e:?}")))
}

fn qos(reliable: bool, transient_local: bool, depth: usize) -> QosProfile {
    let q = QosProfile::subscription_default()
        .durability(if transient_local {
            Durability::TransientLocal
        } else {
            Durability::Volatile
        })
        .history(History::KeepLast { depth });
    if reliable {
        q.reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(100)),
        })
    } else {
        q.reliability(Reliability::BestEffort)
    }
}

/// A participant on `domain_id`, on the loopback interface only when asked.
pub fn context(domain_id: u16, localhost_only: bool) -> Result<Context, RosError> {
    let mut builder = DomainParticipantBuilder::new(domain_id);
    if localhost_only {
        builder = builder.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
    }
    let participant = builder
        .build()
        .map_err(|e| RosError::Dds(format!("{e:?}")))?;
    Context::from_domain_participant(participant).map_err(|e| RosError::Dds(format!("{e:?}")))
}

/// A node with no rosout and no parameter services: only the topics it is given.
pub fn plain_node(context: &Context, name: &str) -> Result<Node, RosError> {
    let node_name =
        NodeName::new("/", name).map_err(|e| RosError::TopicName(name.into(), format!("{e:?}")))?;
    context
        .new_node(
            node_name,
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .map_err(|e| RosError::Dds(format!("{e:?}")))
}

/// The DDS topic of ROS topic `topic` with `T`'s type name.
fn topic_of<T: RosType>(
    node: &mut Node,
    topic: &str,
    qos: &QosProfile,
) -> Result<ros2_client::dds::rustdds::Topic, RosError> {
    node.create_topic(
        &absolute(topic)?,
        MessageTypeName::new(T::PACKAGE, T::NAME),
        qos,
    )
    .map_err(|e| RosError::Dds(format!("topic {topic} ({}): {e:?}", dds_type_name::<T>())))
}

/// A subscription to `topic` of type `T`.
pub fn subscribe<T: RosType + 'static>(
    node: &mut Node,
    topic: &str,
    qos: QosProfile,
) -> Result<Subscription<T>, RosError> {
    let t = topic_of::<T>(node, topic, &qos)?;
    node.create_subscription::<T>(&t, Some(qos))
        .map_err(|e| RosError::Dds(format!("subscribing to {topic}: {e:?}")))
}

/// A publisher on `topic` of type `T`.
pub fn advertise<T: RosType + Serialize>(
    node: &mut Node,
    topic: &str,
    qos: QosProfile,
) -> Result<Publisher<T>, RosError> {
    let t = topic_of::<T>(node, topic, &qos)?;
    node.create_publisher::<T>(&t, Some(qos))
        .map_err(|e| RosError::Dds(format!("advertising {topic}: {e:?}")))
}

/// The QoS of a map topic (`/map`, `/map_metadata`): what map_server and slam_toolbox
/// offer, so late joiners get the last grid.
pub fn map_qos() -> QosProfile {
    qos(true, true, 1)
}

/// The QoS of `/map_updates`.
pub fn map_updates_qos() -> QosProfile {
    qos(true, false, 100)
}

/// The QoS of a sensor topic.
pub fn sensor_qos(reliable: bool) -> QosProfile {
    qos(reliable, false, 1000)
}

/// The QoS of `/tf` (`static_tf` false) or `/tf_static`: reliable, as tf2's listener
/// asks, ten times its depth of 100, which a replay sent as fast as it could overflowed
/// (`WireStats::samples_lost` counts what still does not arrive).
pub fn tf_qos(static_tf: bool) -> QosProfile {
    qos(true, static_tf, 1000)
}

fn wall_clock_nanos() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// Takes every sample waiting on `reader`, passing each to `each`; bounded, so a flood of
/// samples cannot keep the loop here.
fn drain_raw(reader: &RawReader, undecodable: &mut u64, mut each: impl FnMut(RawCdr)) {
    for _ in 0..10_000 {
        match take_raw(reader) {
            Ok(Some(msg)) => each(msg),
            Ok(None) => break,
            Err(_) => *undecodable += 1,
        }
    }
}

/// The mapping node (see the module documentation).
pub struct RosNode {
    opts: RosOptions,
    /// The mapper's settings; its robot is the sensors the streams bring.
    config: MapperConfig,
    mapper: Option<Mapper>,
    assembler: ScanAssembler,
    // The DDS entities; the node and context outlive the readers and writers.
    scan_topic: Option<String>,
    // Every reader keeps the CDR bytes, which `rosmsg` decodes as the bag reader does.
    scans: Option<RawReader>,
    ranges: Vec<(String, RawReader)>,
    clouds: Vec<(String, RawReader)>,
    tf: RawReader,
    tf_static: RawReader,
    odom: Option<RawReader>,
    publishers: MapPublishers,
    _node: Node,
    _context: Context,
    poll: Poll,
    events: Events,
    /// The extent and time ([`RosNode::now_ns`]) of the last whole grid.
    published: Option<(CellRect, i64)>,
    /// ns since the epoch.
    last_stamp: i64,
    /// The cell of the last mapped scan's robot pose: where a bounded grid is centred.
    last_cell: (i32, i32),
    /// Whether scans were mapped since the last whole grid.
    mapped_since_grid: bool,
    /// Matching: the localizer (made with the mapper), the `/tf` writer, and the last
    /// correction with the stamp it goes out at and when it last went.
    localizer: Option<Localizer>,
    corrections: Option<Publisher<TfMessage>>,
    correction: Option<(Pose2, i64, i64)>,
    /// With [`RosOptions::record_poses`]: every mapped scan's pose and stamp.
    poses: Vec<TimedPose>,
    /// With [`RosOptions::keep_mapped`]: the frames mapped since the last take.
    mapped: MappedFrames,
    /// The first cloud the mapper refused, in words.
    refused_cloud: Option<String>,
    /// Placed scans and clouds waiting for the mapper, oldest first.
    pending: VecDeque<Placed>,
    /// With [`RosOptions::checkpoint`]: the writer.
    checkpointer: Option<Checkpointer>,
    /// With [`RosOptions::resume`]: the map read, until the first frame makes the mapper.
    resumed: Option<(crate::map::Raster, crate::mapfile::MapState, PathBuf)>,
    /// Scans and clouds stamped at or before this are in the resumed map already.
    resume_stamp: Option<i64>,
    /// With [`RosOptions::use_sim_time`]: `/clock` and its last time.
    clock_reader: Option<RawReader>,
    sim_clock: SimClock,
    /// The origin of [`RosNode::now_ns`] without sim time.
    started: Instant,
    notes: Vec<NodeNote>,
    /// What came and went over the wire so far.
    pub wire: WireStats,
}

impl RosNode {
    /// Joins the domain and creates the node's topics.
    pub fn new(mut opts: RosOptions, config: MapperConfig) -> Result<RosNode, RosError> {
        // tf2 frame names carry no leading slash; the map frame is compared and sent so.
        opts.map_frame = opts.map_frame.trim_start_matches('/').to_string();
        opts.check_clouds()?;
        let context = context(opts.domain_id, opts.localhost_only)?;
        let mut node = plain_node(&context, &opts.node_name)?;
        let sensor = sensor_qos(opts.reliable_sensors);
        let poll = Poll::new().map_err(|e| RosError::Dds(e.to_string()))?;
        let reg = |e: std::io::Error| RosError::Dds(format!("registering a reader: {e}"));
        let scan_topic = opts.scan_topic();
        let mut scans = match &scan_topic {
            Some(t) => Some(subscribe_raw(
                &context,
                &mut node,
                t,
                MsgKind::LaserScan,
                sensor.clone(),
            )?),
            None => None,
        };
        if let Some(s) = scans.as_mut() {
            poll.registry()
                .register(s, SCAN, Interest::READABLE)
                .map_err(reg)?;
        }
        let mut ranges = Vec::new();
        for (i, t) in opts.topics.range_topics.iter().enumerate() {
            let mut sub = subscribe_raw(&context, &mut node, t, MsgKind::Range, sensor.clone())?;
            poll.registry()
                .register(&mut sub, Token(RANGES + i), Interest::READABLE)
                .map_err(reg)?;
            ranges.push((t.clone(), sub));
        }
        let mut clouds = Vec::new();
        for (i, t) in opts.topics.cloud_topics.iter().enumerate() {
            let mut reader =
                subscribe_raw(&context, &mut node, t, MsgKind::PointCloud2, sensor.clone())?;
            poll.registry()
                .register(&mut reader, Token(CLOUDS + i), Interest::READABLE)
                .map_err(reg)?;
            clouds.push((t.clone(), reader));
        }
        let tf_kind = MsgKind::TfMessage;
        let mut tf = subscribe_raw(&context, &mut node, "/tf", tf_kind, tf_qos(false))?;
        let mut tf_static =
            subscribe_raw(&context, &mut node, "/tf_static", tf_kind, tf_qos(true))?;
        poll.registry()
            .register(&mut tf, TF, Interest::READABLE)
            .map_err(reg)?;
        poll.registry()
            .register(&mut tf_static, TF_STATIC, Interest::READABLE)
            .map_err(reg)?;
        let mut odom = match &opts.topics.odom_topic {
            Some(t) => Some(subscribe_raw(
                &context,
                &mut node,
                t,
                MsgKind::Odometry,
                sensor,
            )?),
            None => None,
        };
        if let Some(o) = odom.as_mut() {
            poll.registry()
                .register(o, ODOM, Interest::READABLE)
                .map_err(reg)?;
        }
        let corrections = match &opts.matcher {
            Some(m) => {
                m.validate().map_err(RosError::Mapping)?;
                let map = opts.map_frame.as_str();
                let fixed = opts
                    .topics
                    .fixed_frame
                    .as_deref()
                    .map(|f| f.trim_start_matches('/'));
                if map.is_empty() || fixed == Some(map) {
                    return Err(RosError::Mapping(crate::Error::Config(format!(
                        "the map frame ({:?}) must be named, and not be the fixed (odometry) frame the poses come in",
                        opts.map_frame
                    ))));
                }
                Some(advertise::<TfMessage>(&mut node, "/tf", tf_qos(false))?)
            }
            None => None,
        };
        let base = opts.map_topic.trim_end_matches('/');
        let publishers = MapPublishers {
            grid: advertise(&mut node, &opts.map_topic, map_qos())?,
            updates: advertise(&mut node, &format!("{base}_updates"), map_updates_qos())?,
            metadata: advertise(&mut node, &format!("{base}_metadata"), map_qos())?,
            costmap: match &opts.costmap {
                None => None,
                Some(params) => Some(CostmapPublishers {
                    live: super::costmap::LiveCostmap::new(
                        *params,
                        config.resolution,
                        crate::cell::Classify::default(),
                    )
                    .map_err(RosError::Mapping)?,
                    grid: advertise(&mut node, "/costmap", map_qos())?,
                    raw: advertise(&mut node, "/costmap_raw", map_qos())?,
                    updates: advertise(&mut node, "/costmap_updates", map_qos())?,
                    distance: advertise(&mut node, "/distance_field", map_qos())?,
                }),
            },
        };
        let clock_reader = match opts.use_sim_time {
            true => {
                let mut r = subscribe_raw_named(
                    &context,
                    &mut node,
                    "/clock",
                    CLOCK_TYPE,
                    qos(false, false, 100),
                )?;
                poll.registry()
                    .register(&mut r, CLOCK, Interest::READABLE)
                    .map_err(reg)?;
                Some(r)
            }
            false => None,
        };
        let resumed = match &opts.resume {
            Some(prefix) => {
                let (raster, state) =
                    crate::mapfile::read_map(prefix).map_err(RosError::Mapping)?;
                Some((raster, state, prefix.clone()))
            }
            None => None,
        };
        let resume_stamp = resumed.as_ref().and_then(|(_, s, _)| s.last_scan_stamp);
        let checkpointer = opts
            .checkpoint
            .as_ref()
            .map(Checkpointer::start)
            .transpose()?;
        let mut topics = opts.topics.clone();
        topics.scan_topic = scan_topic.clone();
        Ok(RosNode {
            pending: VecDeque::new(),
            checkpointer,
            resumed,
            resume_stamp,
            clock_reader,
            sim_clock: SimClock::default(),
            started: Instant::now(),
            notes: Vec::new(),
            assembler: ScanAssembler::new(&topics),
            opts,
            config,
            mapper: None,
            scan_topic,
            scans,
            ranges,
            clouds,
            tf,
            tf_static,
            odom,
            publishers,
            _node: node,
            _context: context,
            poll,
            events: Events::with_capacity(64),
            published: None,
            last_stamp: resume_stamp.unwrap_or(0),
            last_cell: (0, 0),
            mapped_since_grid: false,
            localizer: None,
            corrections,
            correction: None,
            poses: Vec::new(),
            mapped: MappedFrames::default(),
            refused_cloud: None,
            wire: WireStats::default(),
        })
    }

    /// Scans and samples the assembler skipped.
    pub fn skips(&self) -> &BagSkips {
        self.assembler.skips()
    }

    /// The frame the map is published in, once known.
    pub fn fixed_frame(&self) -> Option<&str> {
        self.assembler.fixed_frame()
    }

    /// The first cloud that did not decode or whose points could not be read, naming its
    /// topic, message and field, e.g. "topic /points message 3: field z missing; the
    /// cloud's fields are x, y".
    pub fn first_cloud_error(&self) -> Option<&str> {
        self.assembler.first_cloud_error()
    }

    /// The cell of the robot at the last scan mapped ((0, 0) before the first): where a
    /// grid bounded by [`RosOptions::max_grid_cells`] is centred.
    pub fn robot_cell(&self) -> (i32, i32) {
        self.last_cell
    }

    /// The mapper, once the first scan created it.
    pub fn mapper(&mut self) -> Option<&mut Mapper> {
        self.mapper.as_mut()
    }

    /// With [`RosOptions::keep_mapped`]: the scans (each at the pose it went into the map
    /// at) and clouds mapped since the last call, in order; empty otherwise.
    pub fn take_mapped(&mut self) -> MappedFrames {
        std::mem::take(&mut self.mapped)
    }

    /// Waits up to `timeout` for messages, handles all that came, maps the scans and clouds
    /// that can be placed and publishes. Returns how many scans and clouds were inserted.
    pub fn spin_once(&mut self, timeout: Duration) -> Result<usize, RosError> {
        // Frames still queued are mapped at once; an interrupted wait (a signal) is just an
        // early return.
        let wait = if self.pending.is_empty() {
            timeout
        } else {
            Duration::ZERO
        };
        let _ = self.poll.poll(&mut self.events, Some(wait));
        self.take_messages();
        let mapped = self.map_ready(Some(self.opts.map_budget))?;
        if mapped > 0 {
            self.publish_changes()?;
        } else {
            self.publish_if_due()?;
        }
        self.publish_correction_if_due()?;
        self.checkpoint_if_due()?;
        Ok(mapped)
    }

    /// Checkpoints written or failed and clock jumps since the last call, in order.
    pub fn take_notes(&mut self) -> Vec<NodeNote> {
        std::mem::take(&mut self.notes)
    }

    /// Scans and clouds placed and waiting for the mapper.
    pub fn queued(&self) -> usize {
        self.pending.len()
    }

    /// The node's clock, ns: the last `/clock` with sim time (the last scan's stamp before
    /// the first), else the time since the node was made.
    fn now_ns(&self) -> i64 {
        if self.opts.use_sim_time {
            self.sim_clock.now.unwrap_or(self.last_stamp)
        } else {
            i64::try_from(self.started.elapsed().as_nanos()).unwrap_or(i64::MAX)
        }
    }

    /// Whether `period` has passed since `at` on the node's clock; a clock that went back
    /// (a restarted replay) makes it due, so no timer waits for time to catch up.
    fn elapsed_at_least(&self, at: i64, period: Duration) -> bool {
        let now = self.now_ns();
        let period = i64::try_from(period.as_nanos()).unwrap_or(i64::MAX);
        now < at || now.saturating_sub(at) >= period
    }

    /// Collects finished checkpoints, and hands a copy of the map to the writer when one
    /// is due.
    fn checkpoint_if_due(&mut self) -> Result<(), RosError> {
        let Some(c) = self.checkpointer.as_mut() else {
            return Ok(());
        };
        for outcome in c.outcomes() {
            Self::count_checkpoint(&mut self.wire, &mut self.notes, outcome);
        }
        let inserted = self.wire.scans_inserted + self.wire.clouds_inserted;
        let now = self.now_ns();
        if !self
            .checkpointer
            .as_ref()
            .is_some_and(|c| c.due(now, inserted))
        {
            return Ok(());
        }
        let Some((map, state)) = self.snapshot()? else {
            return Ok(());
        };
        if let Some(c) = self.checkpointer.as_mut() {
            c.take(map, state, now, inserted);
        }
        Ok(())
    }

    fn count_checkpoint(wire: &mut WireStats, notes: &mut Vec<NodeNote>, o: CheckpointOutcome) {
        match o {
            CheckpointOutcome::Written { .. } => wire.checkpoints_written += 1,
            CheckpointOutcome::Failed(_) => wire.checkpoint_failures += 1,
        }
        notes.push(NodeNote::Checkpoint(o));
    }

    /// A copy of the map's tiles and its state, stamped with the last scan's stamp; `None`
    /// before the first frame.
    fn snapshot(
        &mut self,
    ) -> Result<Option<(crate::map::TileMap, crate::mapfile::MapState)>, RosError> {
        let stamp = self.last_stamp;
        let Some(mapper) = self.mapper.as_mut() else {
            return Ok(None);
        };
        let map = mapper.map().map_err(RosError::Mapping)?.clone();
        // The writer fills in the raster's extent.
        let mut state = mapper.state(&crate::map::Raster {
            origin_cell: (0, 0),
            width: 0,
            height: 0,
            cells: Vec::new(),
        });
        state.last_scan_stamp = Some(stamp);
        Ok(Some((map, state)))
    }

    /// Maps what can still be placed (as the offline reader does at the end of a bag),
    /// publishes the final grid and hands back what the session made.
    pub fn finish(mut self) -> Result<Finished, RosError> {
        self.take_messages();
        self.assembler.finish();
        self.map_ready(None)?;
        if self.mapped_since_grid {
            self.publish_grid()?;
        }
        if let Some(mut c) = self.checkpointer.take() {
            for outcome in c.outcomes() {
                Self::count_checkpoint(&mut self.wire, &mut self.notes, outcome);
            }
            let inserted = self.wire.scans_inserted + self.wire.clouds_inserted;
            let last = self.snapshot()?.map(|(m, s)| (m, s, inserted));
            for outcome in c.finish(last) {
                Self::count_checkpoint(&mut self.wire, &mut self.notes, outcome);
            }
        }
        Ok(Finished {
            notes: self.notes,
            skips: self.assembler.skips().clone(),
            first_cloud_error: self.assembler.first_cloud_error().map(str::to_string),
            band_frame: self.assembler.band_frame().map(str::to_string),
            mapper: self.mapper,
            wire: self.wire,
            poses: self.poses,
            match_stats: self.localizer.as_ref().map(|l| *l.stats()),
            fallbacks: self
                .localizer
                .as_ref()
                .map(|l| l.fallbacks().to_vec())
                .unwrap_or_default(),
            first_refused_cloud: self.refused_cloud,
        })
    }

    fn take_messages(&mut self) {
        self.take_clock();
        let receipt = match (self.opts.use_sim_time, self.sim_clock.now) {
            (true, Some(now)) => now,
            _ => wall_clock_nanos(),
        };
        // Matching: the map frame is this node's to publish, never a pose source.
        let map_frame = self
            .localizer_wanted()
            .then_some(self.opts.map_frame.as_str());
        let (asm, wire) = (&mut self.assembler, &mut self.wire);
        let mut tf = |topic: &str, m: RawCdr, wire: &mut WireStats| {
            wire.tf_received += 1;
            let Some(map) = map_frame else {
                let _ = asm.push_cdr(topic, MsgKind::TfMessage, receipt, &m.0);
                return;
            };
            match tf_message(&m.0) {
                Ok(mut t) => {
                    let before = t.len();
                    t.retain(|t| t.header.frame_id.trim_start_matches('/') != map);
                    wire.map_transforms_ignored += (before - t.len()) as u64;
                    asm.push(topic, receipt, Message::Tf(t));
                }
                // Counted by the assembler, as every message that does not decode.
                Err(_) => {
                    let _ = asm.push_cdr(topic, MsgKind::TfMessage, receipt, &m.0);
                }
            }
        };
        let mut undecodable = wire.undecodable;
        drain_raw(&self.tf_static, &mut undecodable, |m| {
            tf("/tf_static", m, wire)
        });
        drain_raw(&self.tf, &mut undecodable, |m| tf("/tf", m, wire));
        wire.undecodable = undecodable;
        // What does not decode is counted by the assembler, as the bag reader's is, which
        // keeps the first cloud error for the summary.
        if let (Some(odom), Some(topic)) = (&self.odom, &self.opts.topics.odom_topic) {
            drain_raw(odom, &mut wire.undecodable, |m| {
                wire.odometry_received += 1;
                let _ = asm.push_cdr(topic, MsgKind::Odometry, receipt, &m.0);
            });
        }
        if let (Some(scans), Some(topic)) = (&self.scans, &self.scan_topic) {
            drain_raw(scans, &mut wire.undecodable, |m| {
                wire.scans_received += 1;
                let _ = asm.push_cdr(topic, MsgKind::LaserScan, receipt, &m.0);
            });
        }
        for (topic, reader) in &self.ranges {
            drain_raw(reader, &mut wire.undecodable, |m| {
                wire.scans_received += 1;
                let _ = asm.push_cdr(topic, MsgKind::Range, receipt, &m.0);
            });
        }
        for (topic, reader) in &self.clouds {
            drain_raw(reader, &mut wire.undecodable, |m| {
                wire.clouds_received += 1;
                let _ = asm.push_cdr(topic, MsgKind::PointCloud2, receipt, &m.0);
            });
        }
        self.wire.samples_lost = self.samples_lost();
    }

    /// What the input readers counted as never handed over, all topics together.
    fn samples_lost(&self) -> u64 {
        let named = self.ranges.iter().chain(&self.clouds).map(|(_, r)| r);
        [&self.tf, &self.tf_static]
            .into_iter()
            .chain(self.scans.as_ref())
            .chain(self.odom.as_ref())
            .chain(named)
            .map(RawReader::samples_lost)
            .sum()
    }

    /// Reads `/clock` (sim time only); a jump back is counted and told.
    fn take_clock(&mut self) {
        let Some(reader) = &self.clock_reader else {
            return;
        };
        let mut times = Vec::new();
        let (mut lost, mut undecodable) = (0, 0);
        drain_raw(reader, &mut lost, |m| match decode_clock(&m.0) {
            Some(t) => times.push(t),
            None => undecodable += 1,
        });
        self.wire.undecodable += lost + undecodable;
        let jump = i64::try_from(self.opts.topics.time_jump.as_nanos()).unwrap_or(i64::MAX);
        for t in times {
            self.wire.clock_received += 1;
            if let Tick::JumpedBack { from } = self.sim_clock.observe(t, jump) {
                self.wire.clock_jumps_back += 1;
                self.notes.push(NodeNote::ClockJumpedBack { from, to: t });
            }
        }
    }

    /// Moves what the assembler placed into the bounded queue, dropping the oldest
    /// beyond [`RosOptions::queue_capacity`].
    fn queue_placed(&mut self) {
        while let Some(p) = self.assembler.pop_placed() {
            self.wire.queue_dropped += keep_newest(&mut self.pending, p, self.opts.queue_capacity);
        }
    }

    /// The mapper at the first frame: the resumed map's, or an empty one.
    fn make_mapper(&mut self, config: MapperConfig) -> Result<Mapper, RosError> {
        match self.resumed.take() {
            Some((raster, state, prefix)) => Mapper::resume(config, &raster, &state, &prefix),
            None => Mapper::new(config),
        }
        .map_err(RosError::Mapping)
    }

    /// Whether a frame stamped `stamp` is in the resumed map already (counted).
    fn before_resume(&mut self, stamp: i64) -> bool {
        let before = self.resume_stamp.is_some_and(|s| stamp <= s);
        self.wire.before_resume += u64::from(before);
        before
    }

    /// A sensor the streams brought, with --max-range and --cone-of-vision applied.
    fn adjusted(&self, sensor: &Sensor) -> Result<Sensor, RosError> {
        let mut robot = Robot::new(vec![sensor.clone()]);
        if let Some(m) = self.opts.max_range {
            robot.set_max_range(m);
        }
        if let Some(s) = self.opts.select {
            robot.set_select(s);
        }
        robot.validate().map_err(RosError::Mapping)?;
        Ok(robot.sensors.remove(0))
    }

    /// Creates the mapper, or adds the sensors it lacks, so that sensor `index` exists.
    fn ensure_sensor(&mut self, index: usize) -> Result<(), RosError> {
        let have = self
            .mapper
            .as_ref()
            .map_or(0, |m| m.config().robot.sensors.len());
        if have > index {
            return Ok(());
        }
        let new: Vec<Sensor> = self.assembler.sensors()[have..=index]
            .iter()
            .map(|s| self.adjusted(s))
            .collect::<Result<_, _>>()?;
        match self.mapper.as_mut() {
            Some(mapper) => {
                for s in new {
                    mapper.add_sensor(s).map_err(RosError::Mapping)?;
                }
            }
            None => {
                let mut config = self.config.clone();
                config.robot = Robot {
                    sensors: new,
                    tuning: config.robot.tuning,
                    footprint: config.robot.footprint.clone(),
                };
                self.mapper = Some(self.make_mapper(config)?);
            }
        }
        Ok(())
    }

    /// Whether the node localizes (see [`RosOptions::matcher`]).
    fn localizer_wanted(&self) -> bool {
        self.opts.matcher.is_some()
    }

    /// Maps queued frames, oldest first, until the queue is empty or `budget` (when
    /// given) is spent; returns how many went in.
    fn map_ready(&mut self, budget: Option<Duration>) -> Result<usize, RosError> {
        let start = Instant::now();
        let mut mapped = 0;
        loop {
            if mapped > 0 && self.localizer_wanted() {
                // Matching a scan takes long enough for a fast publisher to overflow the
                // readers' histories (`/tf` keeps the last 100): take what came first.
                self.take_messages();
            }
            self.queue_placed();
            if mapped > 0 && budget.is_some_and(|b| start.elapsed() >= b) {
                break;
            }
            let placed = match self.pending.pop_front() {
                None => break,
                Some(Placed::Scan(s)) if self.before_resume(s.origin.stamp) => continue,
                Some(Placed::Cloud(c)) if self.before_resume(c.stamp) => continue,
                Some(Placed::Scan(s)) => s,
                Some(Placed::Cloud(c)) => {
                    if self.map_cloud(c)? {
                        mapped += 1;
                        self.wire.clouds_inserted += 1;
                    }
                    continue;
                }
            };
            self.ensure_sensor(placed.scan.sensor)?;
            if let (Some(m), None) = (&self.opts.matcher, &self.localizer) {
                self.localizer = Some(Localizer::new(m.clone()).map_err(RosError::Mapping)?);
            }
            let mapper = self.mapper.as_mut().expect("ensure_sensor made it");
            let pose = match self.localizer.as_mut() {
                Some(localizer) => {
                    let pose = localizer
                        .insert(mapper, &placed.scan)
                        .map_err(RosError::Mapping)?;
                    // map → odom = (sensor in map) ⊕ (sensor in odom)⁻¹.
                    let correction = pose.compose(&between(&placed.scan.pose, &Pose2::default()));
                    let ahead = CORRECTION_AHEAD.as_nanos() as i64;
                    let stamp = placed.origin.stamp.saturating_add(ahead);
                    self.publish_correction(correction, stamp)?;
                    pose
                }
                None => {
                    mapper
                        .insert_scan(&placed.scan)
                        .map_err(RosError::Mapping)?;
                    placed.scan.pose
                }
            };
            self.last_stamp = placed.origin.stamp;
            if self.opts.keep_mapped && self.mapped.scans.len() < MAX_KEPT_FRAMES {
                self.mapped.scans.push(Scan {
                    pose,
                    ..placed.scan.clone()
                });
            }
            if self.opts.record_poses {
                self.poses.push(TimedPose {
                    time: placed.origin.stamp as f64 * 1e-9,
                    pose,
                });
            }
            let cell = |v: f64| {
                (v / self.config.resolution)
                    .floor()
                    .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
            };
            self.last_cell = (cell(pose.x), cell(pose.y));
            mapped += 1;
            self.wire.scans_inserted += 1;
        }
        if mapped > 0 {
            self.mapped_since_grid = true;
        }
        Ok(mapped)
    }

    /// Inserts a placed cloud, making the mapper (with the configured robot, as `conegrid
    /// map` does for clouds) at the first. A cloud the mapper refuses for what it holds
    /// (a pose or point outside the map's extent) is counted and skipped: false.
    fn map_cloud(&mut self, placed: PlacedCloud) -> Result<bool, RosError> {
        if self.mapper.is_none() {
            let config = self.config.clone();
            self.mapper = Some(self.make_mapper(config)?);
        }
        let mapper = self.mapper.as_mut().expect("made above");
        let (topic, index, stamp) = (placed.topic.clone(), placed.index, placed.stamp);
        let cloud = Cloud::from(placed);
        match mapper.insert_cloud(&cloud) {
            Ok(()) => {}
            Err(e @ (crate::Error::OutOfRange(_) | crate::Error::BadScan(_))) => {
                self.wire.clouds_refused += 1;
                self.refused_cloud
                    .get_or_insert_with(|| format!("topic {topic} message {index}: {e}"));
                return Ok(false);
            }
            Err(e) => return Err(RosError::Mapping(e)),
        }
        self.last_stamp = stamp;
        let pose = cloud.planar_pose();
        if self.opts.keep_mapped && self.mapped.clouds.len() < MAX_KEPT_FRAMES {
            self.mapped.clouds.push(cloud.clone());
        }
        let cell = |v: f64| {
            (v / self.config.resolution)
                .floor()
                .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        };
        self.last_cell = (cell(pose.x), cell(pose.y));
        Ok(true)
    }

    /// Sends the map → fixed-frame correction on `/tf`, stamped `stamp`.
    fn publish_correction(&mut self, correction: Pose2, stamp: i64) -> Result<(), RosError> {
        let (Some(writer), Some(odom)) = (&self.corrections, self.assembler.fixed_frame()) else {
            return Ok(());
        };
        let message = TfMessage {
            transforms: vec![TransformStamped {
                header: Header {
                    stamp,
                    frame_id: self.opts.map_frame.clone(),
                },
                child_frame_id: odom.to_string(),
                transform: Transform3::from_pose2(&correction),
            }],
        };
        writer
            .publish(message)
            .map_err(|e| RosError::Dds(format!("publishing the map correction on /tf: {e:?}")))?;
        self.wire.corrections_published += 1;
        self.correction = Some((correction, stamp, self.now_ns()));
        Ok(())
    }

    /// The last correction again once [`CORRECTION_PERIOD`] has passed without a scan.
    fn publish_correction_if_due(&mut self) -> Result<(), RosError> {
        match self.correction {
            Some((correction, stamp, at)) if self.elapsed_at_least(at, CORRECTION_PERIOD) => {
                self.publish_correction(correction, stamp)
            }
            _ => Ok(()),
        }
    }

    fn frame(&self) -> GridFrame {
        let frame_id = if self.localizer_wanted() {
            self.opts.map_frame.as_str()
        } else {
            self.fixed_frame().unwrap_or("map")
        };
        GridFrame {
            frame_id: frame_id.to_string(),
            stamp: self.last_stamp,
            resolution: self.config.resolution,
        }
    }

    /// What the published grid covers: the rolling window (the local map) or every
    /// observed tile (the global map), and whether that was cut to `max_cells` around
    /// `robot` (see [`bounded_extent`]).
    fn extent(
        mapper: &mut Mapper,
        max_cells: u64,
        robot: (i32, i32),
    ) -> Result<Option<(CellRect, bool)>, RosError> {
        if mapper.config().window.is_some() {
            return Ok(mapper.window().map(|w| bounded_extent(w, max_cells, robot)));
        }
        let map = mapper.map().map_err(RosError::Mapping)?;
        Ok(map
            .observed_rect()
            .map(|all| bounded_extent(all, max_cells, robot)))
    }

    /// A whole grid if the period is up and scans were mapped since the last one. An
    /// unchanged map is not sent again: late joiners have it from the transient-local
    /// history, and re-sending a large grid would replace (keep last 1) one still in
    /// flight to a slow reader, which would then never receive a whole one.
    fn publish_if_due(&mut self) -> Result<(), RosError> {
        match self.published {
            Some((_, at))
                if self.mapped_since_grid
                    && self.elapsed_at_least(at, self.opts.publish_period) =>
            {
                self.publish_grid()
            }
            _ => Ok(()),
        }
    }

    /// After scans were mapped: a whole grid when the extent changed or the period is up,
    /// else the changed tiles inside the last grid.
    fn publish_changes(&mut self) -> Result<(), RosError> {
        let frame = self.frame();
        let period_up = self
            .published
            .is_none_or(|(_, at)| self.elapsed_at_least(at, self.opts.publish_period));
        let Some(mapper) = self.mapper.as_mut() else {
            return Ok(());
        };
        let extent =
            Self::extent(mapper, self.opts.max_grid_cells, self.last_cell)?.map(|(e, _)| e);
        let published = match (self.published, extent) {
            (Some((published, _)), Some(extent)) if published == extent && !period_up => published,
            _ => return self.publish_grid(),
        };
        let changed = mapper.take_changed_tiles().map_err(RosError::Mapping)?;
        if let Some(c) = self.publishers.costmap.as_mut() {
            let map = mapper.map().map_err(RosError::Mapping)?;
            let costs_changed = c.live.update(map, &changed).map_err(RosError::Mapping)?;
            for tile in costs_changed {
                let region = mapper
                    .read_region(CellRect::of_tiles(tile, tile))
                    .map_err(RosError::Mapping)?;
                if let Some(update) = c.live.region_update(&region, &published, &frame) {
                    c.updates.publish(update).map_err(|e| {
                        RosError::Dds(format!("publishing a costmap update: {e:?}"))
                    })?;
                }
            }
        }
        for tile in changed {
            let region = mapper
                .read_region(CellRect::of_tiles(tile, tile))
                .map_err(RosError::Mapping)?;
            if let Some(update) = grid::region_update(&region, &published, &frame) {
                self.publishers
                    .updates
                    .publish(update)
                    .map_err(|e| RosError::Dds(format!("publishing an update: {e:?}")))?;
                self.wire.updates_published += 1;
            }
        }
        Ok(())
    }

    fn publish_grid(&mut self) -> Result<(), RosError> {
        let frame = self.frame();
        let Some(mapper) = self.mapper.as_mut() else {
            return Ok(());
        };
        let Some((extent, bounded)) =
            Self::extent(mapper, self.opts.max_grid_cells, self.last_cell)?
        else {
            return Ok(());
        };
        // The grid carries every change so far.
        let changed = mapper.take_changed_tiles().map_err(RosError::Mapping)?;
        let raster = mapper.read_region(extent).map_err(RosError::Mapping)?;
        if let Some(c) = self.publishers.costmap.as_mut() {
            let map = mapper.map().map_err(RosError::Mapping)?;
            c.live.update(map, &changed).map_err(RosError::Mapping)?;
            let sent = c.live.messages(&raster, &frame);
            if self.opts.keep_mapped {
                // `/costmap_raw` goes bottom-up; a raster's row 0 is the top.
                let width = raster.width.max(1);
                let cells = sent
                    .raw
                    .data
                    .chunks(width)
                    .rev()
                    .flatten()
                    .copied()
                    .collect();
                self.mapped.costmap = Some(MappedCosts {
                    origin_cell: raster.origin_cell,
                    width: raster.width,
                    height: raster.height,
                    cells,
                });
            }
            c.grid
                .publish(sent.grid)
                .map_err(|e| RosError::Dds(format!("publishing the costmap: {e:?}")))?;
            c.raw
                .publish(sent.raw)
                .map_err(|e| RosError::Dds(format!("publishing the raw costmap: {e:?}")))?;
            c.distance
                .publish(sent.distance)
                .map_err(|e| RosError::Dds(format!("publishing the distance field: {e:?}")))?;
        }
        let grid = grid::occupancy_grid(&raster, &frame);
        let metadata = grid.info.clone();
        self.publishers
            .grid
            .publish(grid)
            .map_err(|e| RosError::Dds(format!("publishing the map: {e:?}")))?;
        self.publishers
            .metadata
            .publish(metadata)
            .map_err(|e| RosError::Dds(format!("publishing the map metadata: {e:?}")))?;
        self.wire.grids_published += 1;
        self.wire.bounded_grids += u64::from(bounded);
        self.mapped_since_grid = false;
        self.published = Some((extent, self.now_ns()));
        Ok(())
    }
}

/// The queue's policy: `item` goes in at the back and, beyond `capacity` (at least one),
/// the oldest are dropped. Returns how many were.
fn keep_newest<T>(queue: &mut VecDeque<T>, item: T, capacity: usize) -> u64 {
    queue.push_back(item);
    let mut dropped = 0;
    while queue.len() > capacity.max(1) {
        queue.pop_front();
        dropped += 1;
    }
    dropped
}

/// `extent` when it holds at most `max_cells` cells; otherwise the largest square of
/// whole tiles within that many cells, centred on the robot's tile and kept inside
/// `extent`, and `true`. A live node must not die because one bad pose stretched the map:
/// it keeps publishing where the robot is.
pub fn bounded_extent(extent: CellRect, max_cells: u64, robot: (i32, i32)) -> (CellRect, bool) {
    if extent.cell_count() <= max_cells {
        return (extent, false);
    }
    let tile = crate::map::TILE_SIDE as u64;
    // Whole tiles per side of a square that fits; at least one tile.
    let tiles = ((max_cells as f64).sqrt() as u64 / tile).max(1);
    let side = u32::try_from(tiles * tile).unwrap_or(u32::MAX);
    let around = CellRect::tiles_around(robot.0, robot.1, side, side);
    // A robot outside the observed box (it has not seen its surroundings yet) still
    // gets a grid: the part of the box nearest to it.
    let inside = around.intersect(&extent).unwrap_or_else(|| {
        let clamp = |v: i32, lo: i32, len: u32| {
            let hi = (i64::from(lo) + i64::from(len) - 1) as i32;
            v.clamp(lo, hi)
        };
        let near = (
            clamp(robot.0, extent.x, extent.width),
            clamp(robot.1, extent.y, extent.height),
        );
        let a = CellRect::tiles_around(near.0, near.1, side, side);
        a.intersect(&extent).unwrap_or(a)
    });
    (inside, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Cloud topics replace the default `/scan`, and go with nothing only scans have.
    #[test]
    fn cloud_topics_stand_alone() {
        let mut o = RosOptions::default();
        assert_eq!(o.scan_topic().as_deref(), Some("/scan"));
        o.topics.cloud_topics = vec!["/points".into()];
        assert_eq!(o.scan_topic(), None);
        assert!(o.check_clouds().is_ok());
        let refused = |edit: &dyn Fn(&mut RosOptions)| {
            let mut bad = o.clone();
            edit(&mut bad);
            bad.check_clouds().unwrap_err().to_string()
        };
        assert!(refused(&|b| b.topics.scan_topic = Some("/scan".into())).contains("either"));
        assert!(refused(&|b| b.topics.range_topics = vec!["/ir".into()]).contains("either"));
        assert!(refused(&|b| b.matcher = Some(MatcherConfig::default())).contains("matching"));
        assert!(refused(&|b| b.record_poses = true).contains("poses"));
    }

    /// A burst of 1,000 frames into a queue of 64: the newest 64 are kept in order, the
    /// 936 oldest dropped and counted; a capacity of 0 still keeps the newest.
    #[test]
    fn a_full_queue_keeps_the_newest_and_counts_every_drop() {
        let mut queue = VecDeque::new();
        let dropped: u64 = (0..1000).map(|i| keep_newest(&mut queue, i, 64)).sum();
        assert_eq!(dropped, 936);
        assert_eq!(
            queue.iter().copied().collect::<Vec<_>>(),
            (936..1000).collect::<Vec<_>>()
        );
        let mut one = VecDeque::new();
        assert_eq!(keep_newest(&mut one, 1, 0) + keep_newest(&mut one, 2, 0), 1);
        assert_eq!(one, [2]);
    }

    /// A map stretched by one far pose (2 million cells, 100 km at 5 cm, each way) is
    /// published as the tiles around the robot that fit, never expanded whole.
    #[test]
    fn a_stretched_map_is_published_around_the_robot() {
        let all = CellRect::of_tiles((0, 0), (31_250, 31_250));
        let (near, bounded) = bounded_extent(all, 1 << 20, (100, 100));
        assert!(bounded);
        assert!(
            near.cell_count() <= 1 << 20 && near.contains(100, 100),
            "{near:?}"
        );
        assert_eq!(near.intersect(&all), Some(near));
        // A robot outside the observed box still gets the nearest part of it.
        let (edge, _) = bounded_extent(all, 1 << 20, (-5_000_000, 40));
        assert!(
            edge.contains(0, 40) && edge.cell_count() <= 1 << 20,
            "{edge:?}"
        );
        // Within the limit the extent is left alone.
        let small = CellRect::of_tiles((-1, -1), (1, 1));
        assert_eq!(bounded_extent(small, 1 << 20, (0, 0)), (small, false));
    }
}
