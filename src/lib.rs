//! conegrid: exact integer occupancy-grid mapping of range-sensor streams.
//!
//! Lidar rays and sonar/IR cones are rasterized into a sparse log-odds grid by a rayon
//! CPU path or by WGSL compute shaders through wgpu; both give the same bits. The flow:
//!
//! 1. [`io`] reads logs into [`scan::Scan`]s (poses and ranges, floats).
//! 2. [`quantize`] turns each scan into integer [`quantize::QuantBeam`]s, once, on the
//!    host: the only place floats are rounded.
//! 3. A backend ([`cpu`] or `gpu`) marks every cell each beam reaches
//!    (`cpu::mark`), fuses the evidence per cell and scan (`fusion`) and applies the
//!    clamped binary Bayes update ([`model`]) to the tiles of the [`map`].
//! 4. [`mapfile`] writes the map as ROS map_server files, a PNG preview and raw `.npy`.
//!
//! [`mapper::Mapper`] ties these together; [`reference`](mod@reference) is the plain serial
//! oracle. 3-D point clouds ([`Cloud`]) take the same path after [`cloud`] projects each
//! point into a 2-D ray through a height band ([`CloudModel`]).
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

pub mod backend;
pub mod bench;
pub mod cell;
pub mod cloud;
pub mod costmap;
pub mod cpu;
pub mod decay;
pub mod distance;
pub mod error;
pub mod fixed;
pub mod footprint;
pub(crate) mod fusion;
pub mod fuzzy;
#[cfg(feature = "gpu")]
pub mod gpu;
#[cfg(not(feature = "gpu"))]
#[path = "gpu_disabled.rs"]
pub(crate) mod gpu;
pub mod io;
pub mod map;
pub mod mapfile;
pub mod mapper;
pub mod matching;
pub mod model;
pub mod quantize;
pub mod reference;
#[cfg(feature = "ros")]
pub mod ros;
pub mod scan;
pub mod sensor;
#[cfg(feature = "sim")]
pub mod sim;
pub mod transform;
pub mod window;

pub use backend::BackendChoice;
pub use cell::Cell;
pub use cloud::{Cloud, CloudModel, GroundModel, HeightBand, OutsideBand};
pub use decay::Decay;
pub use error::{Error, GpuError, Result};
pub use fuzzy::Filter;
pub use map::CellRect;
pub use mapper::{Mapper, MapperConfig};
pub use quantize::GridGeometry;
pub use transform::Transform3;
pub use window::RollingWindow;

// Lets the in-crate GPU tests share `tests/support/gpu.rs`, which names the crate.
#[cfg(test)]
extern crate self as conegrid;
