//! Live mapping on a ROS 2 robot with no ROS installation: a node on DDS (the
//! `ros2-client` crate over RustDDS, vendored with the patches `vendor/README.md` lists) that subscribes to a LaserScan topic (or Range or
//! PointCloud2 topics) and to tf (or odometry), maps each scan or cloud once its pose is
//! known, and publishes the map as ROS map servers do.
//!
//! - [`msgs`]: the message types, as serde structs in their CDR field order;
//! - `raw`: readers that keep a sample's CDR bytes, for PointCloud2, which the bag
//!   reader's own decoder reads;
//! - scans and clouds are assembled by [`crate::rosmsg::ScanAssembler`], the same code
//!   that reads bags, so a lossless replay maps to the same bits as `conegrid map` of the
//!   bag;
//! - [`grid`]: the map as `nav_msgs/OccupancyGrid` and `map_msgs/OccupancyGridUpdate`;
//! - [`costmap`]: with `--costmap`, nav2's costmap and the distance field, kept up to
//!   date tile by tile;
//! - [`node`]: the participant, topics, QoS and the loop, with its bounded queue of
//!   placed scans and clouds;
//! - [`checkpoint`]: with `--checkpoint`, the map written every period off the scan path,
//!   for `--resume`;
//! - [`clock`]: with `--use-sim-time`, `/clock` and the message time the timers run on.
//!
//! Behind the `ros` cargo feature.

pub mod checkpoint;
pub mod clock;
pub mod costmap;
pub mod grid;
pub mod msgs;
pub mod node;
pub(crate) mod raw;

pub use checkpoint::{CheckpointOptions, CheckpointOutcome};
pub use node::{domain_id_from_env, Finished, NodeNote, RosNode, RosOptions, WireStats};

/// Why the node could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum RosError {
    /// `ROS_DOMAIN_ID` is not a number from 0 to 232.
    #[error("ROS_DOMAIN_ID={0:?} is not a domain id (0 to 232)")]
    DomainId(String),
    /// A topic name ROS 2 would refuse (the name, why).
    #[error("{0:?} is not a valid ROS topic name: {1}")]
    TopicName(String, String),
    /// The DDS participant, a topic, a reader or a writer could not be made or used.
    #[error("DDS: {0}")]
    Dds(String),
    /// The mapper refused its configuration or failed.
    #[error("mapping: {0}")]
    Mapping(#[source] crate::error::Error),
}
