//! A range-sensor simulator with ground truth, and map-accuracy metrics, for comparing
//! sensor models on worlds whose every wall is known.
//!
//! ```text
//! world (TOML vector / map_server image) ──┐
//! robot (crate::sensor::Robot) ─────────┼─ simulate ─▶ log (line format / CARMEN)
//! path (waypoints / wander), noise, seed ──┘      │
//!                                                  └─ rasterize + observe ─▶ truth maps
//! conegrid map LOG ─▶ map.yaml ──┬─ score ─▶ precision / recall / F1 / free accuracy / coverage
//! truth.yaml (+ truth.seen.yaml) ┘
//! ```
//!
//! - [`world`]: worlds and exact ray / cone queries ([`geom`] holds the geometry).
//! - [`path`]: waypoints and seeded wander, sampled at the scan rate.
//! - [`noise`]: Gaussian, dropout, outlier and specular (multipath) errors.
//! - [`odometry`]: raw-odometry variants of logs with corrected poses (`conegrid perturb`),
//!   and the ground-truth relations that score a trajectory.
//! - [`simulate`](mod@simulate): the simulator; its logs are written by [`crate::io`].
//! - [`truth`]: the world on conegrid's cell lattice, and the area the sensors could see.
//! - [`world3d`], [`lidar3d`], [`truth3d`]: the same for 3-D point clouds: worlds whose
//!   solids have heights over a floor that need not be flat, a multi-ring lidar driven
//!   through them into [`crate::cloud::Cloud`]s (and PCD files with a TUM pose file), and
//!   the truth of a height band above the local floor with what the lidar could see of it.
//! - [`score`](mod@score): the metrics.
//! - map_server maps (image worlds, truth maps, the maps scored) are read and written by
//!   [`crate::io::map_server`].
//!
//! Everything is deterministic for a seed: the same inputs give the same bytes.

pub mod geom;
pub mod lidar3d;
pub mod noise;
pub mod odometry;
pub mod path;
pub mod score;
pub mod simulate;
pub mod truth;
pub mod truth3d;
pub mod world;
pub mod world3d;

/// [`crate::io::map_server`] under the name it had when it lived here, so that code
/// written against `sim::mapserver` still builds.
#[doc(hidden)]
pub use crate::io::map_server as mapserver;
pub use crate::io::LogFormat;
pub use lidar3d::{simulate_clouds, CloudLog, Lidar3d, Mount3d};
pub use noise::NoiseSpec;
pub use path::PathSpec;
pub use score::{score, Score};
pub use simulate::{render, simulate, SimLog};
pub use truth::{observe, rasterize};
pub use truth3d::{observe_band, rasterize_band};
pub use world::World;
pub use world3d::World3d;
