//! What the integration tests share: the GPU check every GPU test makes first, running the
//! built `conegrid` binary, bag options, and a bag's raw rows for the DDS replays.

pub mod gpu;

#[cfg(feature = "bag")]
pub mod bag;
#[cfg(feature = "cli")]
pub mod cli;
#[cfg(feature = "ros")]
pub mod ros_wire;
#[cfg(feature = "bag")]
pub mod rosbag_rows;
#[cfg(feature = "bag")]
pub mod turtlebot;
