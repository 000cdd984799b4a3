//! conegrid's integration tests, one binary: each module tests one part of the library or
//! the command line through its public interface, and `support` holds what they share.
//!
//! One binary links wgpu, naga, sqlite and DDS once instead of once per file, which is
//! most of the test suite's build time. Modules that need an optional feature are compiled
//! only with it; tests that read the shared datasets outside the repository
//! (`../shared/datasets`) are `#[ignore]`d with the reason, and `scripts/test` runs them
//! where that folder exists.

mod support;

#[cfg(feature = "cli")]
mod bad_input;
#[cfg(feature = "bag")]
mod bag;
#[cfg(feature = "bag")]
mod bag_clouds;
#[cfg(feature = "cli")]
mod cli;
mod clouds;
mod conformance;
#[cfg(feature = "cli")]
mod costmap;
#[cfg(all(feature = "foxglove", feature = "cli"))]
mod foxglove;
mod fuzz;
#[cfg(feature = "gpu")]
mod gpu_backend;
#[cfg(feature = "gpu")]
mod gpu_shaders;
#[cfg(feature = "sim")]
mod lidar3d;
mod matching;
#[cfg(feature = "cli")]
mod matching_cli;
#[cfg(feature = "sim")]
mod raycast;
#[cfg(all(feature = "ros", feature = "cli", feature = "bag"))]
mod ros;
mod score_conformance;
mod semantics;
#[cfg(all(feature = "sim", feature = "cli"))]
mod simulate;
mod streaming;
#[cfg(feature = "bag")]
mod turtlebot_bag;
