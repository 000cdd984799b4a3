//! 3-D point clouds into the 2-D grid: what a cloud is, the height-band model that turns
//! its points into 2-D rays, and the ground estimate that makes the band follow the floor.
//!
//! A [`Cloud`] is one sweep of a 3-D lidar: points in the sensor frame with the sensor's
//! pose in the map frame (6-DoF: roll and pitch matter) and, optionally, the pose of the
//! frame the height band is measured in (the robot's base). [`CloudModel`] says which
//! points mark and which clear. The projection ([`project`]) is the one float step of the
//! cloud path: every point is transformed into the map frame in `f64`, judged against the
//! band, and becomes a 2-D ray that is then quantized by the same
//! `crate::quantize::Quantizer` as a planar scan's beams. From there on a cloud is a
//! scan: one update per cell per cloud, the same fusion, clamping, decay, window,
//! footprint and resume, on every backend, bit for bit.
//!
//! The model, as nav2's obstacle layer draws it, with a ground estimate beside:
//!
//! - A point's **height** is its z in the band frame, less the local ground height under
//!   it when [`CloudModel::ground`] is set ([`ground`]).
//! - A point whose height lies in the band `[min, max]` is **in band**. Within
//!   [`CloudModel::mark_range`] (3-D distance from the sensor) it marks its cell occupied;
//!   the 2-D projection of the ray from the sensor to it clears free space, cut at
//!   [`CloudModel::clear_range`] (2-D distance), as nav2's `raytrace_max_range` cuts it.
//!   Beyond the mark range it only clears.
//! - Points nearer than [`CloudModel::min_range`] (3-D; the robot's own body) and points
//!   that are not finite are dropped.
//! - Points **outside the band** neither mark nor clear by default, as in nav2. With
//!   [`OutsideBand::ClearInBand`] the part of their 3-D ray that runs inside the band
//!   (heights interpolated linearly along the ray, ground included) clears the cells under
//!   it: a floor return then clears the floor in front of it, a ceiling return the cells
//!   the ray crossed at band height, and nothing the ray passed over or under.

//!
//! A wall seen by a few rings of a sensor 1 m above the floor:
//!
//! ```
//! use conegrid::{BackendChoice, Cell, Cloud, CloudModel, HeightBand, Mapper, MapperConfig, Transform3};
//!
//! // Obstacles between 0.2 m and 2 m in the world frame (no ground estimate).
//! let mut config = MapperConfig::for_clouds(CloudModel::plain(HeightBand { min: 0.2, max: 2.0 }));
//! config.backend = BackendChoice::Cpu;
//! let mut mapper = Mapper::new(config)?;
//! let cloud = Cloud {
//!     pose: Transform3 { translation: [0.0, 0.0, 1.0], rotation: [0.0, 0.0, 0.0, 1.0] },
//!     band_frame: None,
//!     points: (0..5).map(|ring| [3.0, 0.0, -0.5 + 0.25 * ring as f32]).collect(),
//!     time: None,
//! };
//! mapper.insert_cloud(&cloud)?;
//! assert!(matches!(mapper.cell_at(3.0, 0.0)?, Cell::Known(l) if l.q12() > 0)); // the wall
//! assert!(matches!(mapper.cell_at(1.5, 0.0)?, Cell::Known(l) if l.q12() < 0)); // free before it
//! assert_eq!(mapper.stats().points.marked, 5);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod ground;
mod project;

pub use ground::{GroundGrid, GroundModel};
pub use project::{project, PointStats, Segment};

use crate::error::{Error, Result};
use crate::scan::Pose2;
use crate::transform::Transform3;

/// One sweep of a 3-D lidar, placed in the map frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Cloud {
    /// The sensor's pose in the map frame (map ← sensor).
    pub pose: Transform3,
    /// The pose of the frame the height band is measured in (map ← band frame), usually
    /// the robot's base; `None`: the map frame itself (a pose file's world frame).
    pub band_frame: Option<Transform3>,
    /// Points in the sensor frame, metres. Non-finite points (a driver's "no return" in an
    /// organized cloud) are allowed and dropped.
    pub points: Vec<[f32; 3]>,
    /// When the cloud was taken, seconds (header stamp, pose file); used by decay only.
    pub time: Option<f64>,
}

impl Cloud {
    /// The planar pose the rolling window and the robot's footprint follow: the band
    /// frame's (the robot base's) when it is given, else the sensor's, projected onto the
    /// map's x-y plane.
    pub fn planar_pose(&self) -> Pose2 {
        self.band_frame.unwrap_or(self.pose).planar().pose
    }
}

/// The height band, metres: points whose height is in `[min, max]` are obstacles.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HeightBand {
    /// Lowest obstacle height (inclusive).
    pub min: f64,
    /// Highest obstacle height (inclusive).
    pub max: f64,
}

/// What points outside the height band contribute.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OutsideBand {
    /// Nothing (nav2's obstacle layer).
    #[default]
    Ignore,
    /// The part of their ray inside the band clears the cells under it.
    ClearInBand,
}

/// How a cloud's points become marks and clears in the 2-D grid.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[non_exhaustive]
pub struct CloudModel {
    /// The obstacle heights.
    pub band: HeightBand,
    /// Measure heights from a local ground estimate instead of the band frame's z = 0;
    /// `None`: a plain band.
    pub ground: Option<GroundModel>,
    /// Points nearer than this (3-D, metres) are dropped: the robot's own body.
    pub min_range: f64,
    /// In-band points within this 3-D distance of the sensor mark (nav2's
    /// `obstacle_max_range`).
    pub mark_range: f64,
    /// Clearing rays are cut at this 2-D distance from the sensor (nav2's
    /// `raytrace_max_range`).
    pub clear_range: f64,
    /// What points above or below the band contribute.
    pub outside_band: OutsideBand,
}

impl Default for CloudModel {
    /// Obstacles from 0.2 m to 2.0 m above the local ground, marking and clearing to
    /// 40 m, nothing nearer than 0.3 m, points outside the band ignored.
    fn default() -> Self {
        CloudModel {
            band: HeightBand { min: 0.2, max: 2.0 },
            ground: Some(GroundModel::default()),
            min_range: 0.3,
            mark_range: 40.0,
            clear_range: 40.0,
            outside_band: OutsideBand::Ignore,
        }
    }
}

impl CloudModel {
    /// A plain band in the band frame, no ground estimate, the other defaults.
    pub fn plain(band: HeightBand) -> Self {
        CloudModel {
            band,
            ground: None,
            ..CloudModel::default()
        }
    }

    /// The longest 2-D ray the model can produce, metres (what the quantizer must admit).
    pub fn reach(&self) -> f64 {
        self.mark_range.max(self.clear_range)
    }

    /// Checks that every value is finite and ordered.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        let HeightBand { min, max } = self.band;
        if !(min.is_finite() && max.is_finite() && min <= max) {
            return bad(format!(
                "height band {min},{max}: needs finite MIN <= MAX (metres)"
            ));
        }
        for (name, v) in [
            ("min range", self.min_range),
            ("mark range", self.mark_range),
            ("clear range", self.clear_range),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("cloud {name} {v}: needs a finite value >= 0 m"));
            }
        }
        if self.min_range >= self.reach() {
            return bad(format!(
                "cloud min range {} m is not below the mark and clear ranges ({} m, {} m)",
                self.min_range, self.mark_range, self.clear_range
            ));
        }
        if let Some(g) = &self.ground {
            g.validate()?;
        }
        Ok(())
    }
}
