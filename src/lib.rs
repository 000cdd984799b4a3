//! conegrid: exact integer occupancy-grid mapping of range-sensor streams.
//!
//! Lidar rays and sonar/IR cones are rasterized into a sparse log-odds grid by a rayon
//! CPU path or by WGSL compute shaders through wgpu; both give the same bits. The flow:
//!
//! 1. [`io`] reads logs into [`Scan`]s (poses and ranges, floats); [`rosmsg`] places
//!    ROS 2 messages (from a bag with feature `bag`, or live with feature `ros`).
//! 2. The mapper quantizes each scan into integer beams, once, on the host: the only
//!    place floats are rounded.
//! 3. A backend (the rayon CPU path, or the wgpu GPU path with feature `gpu`) marks every
//!    cell each beam reaches, fuses the evidence per cell and scan and applies the
//!    clamped binary Bayes update ([`model`]) to the tiles of the [`map`].
//! 4. [`mapfile`] writes the map as ROS map_server files, a PNG preview and raw `.npy`.
//!
//! [`Mapper`] ties these together; [`ReferenceMap`] is the plain serial oracle every
//! backend equals bit for bit. 3-D point clouds ([`Cloud`]) take the same path after
//! [`cloud`] projects each point into a 2-D ray through a height band ([`CloudModel`]).
//! [`Localizer`] corrects poses by scan-to-map matching ([`matching`]).
//!
//! Features: `gpu` (default) the wgpu backend; `bag` ROS 2 bags (`io::bag`); `sim` the
//! simulator and scoring; `ros` the live node (`RosNode`); `bench` timing helpers;
//! `cli` the `conegrid` command. The items the command line alone needs are not part of
//! the library.
//!
//! The CPU mapper on a log:
//!
//! ```
//! use conegrid::io::{read_log, ReadOptions};
//! use conegrid::sensor::Robot;
//! use conegrid::{BackendChoice, Cell, Mapper, MapperConfig};
//!
//! let mut config = MapperConfig::new(Robot::preset("lidar")?);
//! config.backend = BackendChoice::Cpu; // or Gpu / Auto, per mapper
//! let mut mapper = Mapper::new(config)?;
//! let log = read_log("data/intel-corrected.log.gz".as_ref(), &[], &ReadOptions::default())?;
//! mapper.insert(&log.scans)?; // or one at a time: mapper.insert_scan(&scan)?
//! let cell = mapper.cell_at(0.0, 0.0)?; // Cell::Unknown or Cell::Known(log-odds)
//! assert!(matches!(cell, Cell::Known(_)));
//! let raster = mapper.map()?.to_raster(); // the observed area, map_server row order
//! assert_eq!(mapper.stats().scans, 910);
//! assert!(raster.width > 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]
#![cfg_attr(docsrs, feature(doc_cfg))]

pub mod backend;
#[cfg(feature = "bench")]
#[cfg_attr(docsrs, doc(cfg(feature = "bench")))]
pub mod bench;
pub mod cell;
pub mod cloud;
pub mod costmap;
pub(crate) mod cpu;
pub mod decay;
pub mod distance;
pub mod error;
pub mod fixed;

pub(crate) mod fusion;
pub mod fuzzy;
#[cfg(feature = "gpu")]
#[cfg_attr(docsrs, doc(cfg(feature = "gpu")))]
pub mod gpu;
#[cfg(not(feature = "gpu"))]
#[path = "gpu_disabled.rs"]
pub(crate) mod gpu;
pub mod io;
pub mod job;
pub mod map;
pub mod mapfile;
pub mod mapper;
pub mod matching;
pub mod model;
pub(crate) mod quantize;
pub mod reference;
#[cfg(feature = "ros")]
#[cfg_attr(docsrs, doc(cfg(feature = "ros")))]
pub mod ros;
pub mod rosmsg;
pub mod scan;
pub mod scoring;
pub mod sensor;
#[cfg(feature = "sim")]
#[cfg_attr(docsrs, doc(cfg(feature = "sim")))]
pub mod sim;
pub mod transform;
#[cfg(feature = "foxglove")]
pub mod view;
pub mod window;

pub use backend::BackendChoice;
pub use cell::Cell;
pub use cloud::{Cloud, CloudModel, GroundModel, HeightBand, OutsideBand};
pub use decay::Decay;
pub use error::{Error, GpuError, Result};
pub use fuzzy::Filter;
pub use io::{read_log, ReadOptions};
pub use map::CellRect;
pub use map::{Raster, TileMap};
pub use mapper::{MapStats, Mapper, MapperConfig};
pub use matching::{Localizer, MatcherConfig};
pub use quantize::GridGeometry;
pub use reference::ReferenceMap;
#[cfg(feature = "ros")]
#[cfg_attr(docsrs, doc(cfg(feature = "ros")))]
pub use ros::{RosNode, RosOptions};
pub use scan::{Pose2, Scan};
pub use sensor::Footprint;
pub use sensor::{Robot, Sensor};
pub use transform::Transform3;
pub use window::RollingWindow;

// Lets the in-crate GPU tests share `tests/it/support/gpu.rs`, which names the crate.
#[cfg(test)]
extern crate self as conegrid;
