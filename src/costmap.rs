//! nav2 costmaps from the distance field: the inflation layer's costs, their 0–100
//! translation for `nav_msgs/OccupancyGrid`, and the files `--costmap-out` writes.
//!
//! Costs follow nav2's inflation layer (`nav2_costmap_2d/inflation_layer.hpp`,
//! `computeCost`, and the parameters of its documentation page):
//!
//! * [`LETHAL`] (254) on obstacle cells;
//! * [`INSCRIBED`] (253) where `d · resolution ≤ inscribed_radius`;
//! * `⌊252 · exp(−cost_scaling_factor · (d · resolution − inscribed_radius))⌋` beyond,
//!   out to `d ≤ ⌈inflation_radius / resolution⌉` cells (nav2's `cellDistance`);
//! * 0 further out; and on unknown cells, with `track_unknown_space`, [`NO_INFORMATION`]
//!   (255) unless the inflated cost is inscribed or lethal (nav2 keeps an unknown cell
//!   unknown unless `inflate_unknown`).
//!
//! `d` is the exact distance in cells from [`crate::distance`], so the only float step
//! is the table from squared distance to cost ([`CostTable`]), computed once on the host:
//! every cell with the same squared distance gets the same cost on every backend. Unlike
//! nav2's wavefront, whose nearest obstacle can be a neighbour's, the distance is the true
//! one.
//!
//! The files (`PREFIX.costmap.{pgm,yaml,npy}`, `PREFIX.distance.npy`) are written as one
//! set through [`crate::io::output`]: the PGM holds the 0–100 translation (255 unknown)
//! with a `mode: raw` YAML, so map_server loads it as the grid nav2 publishes on
//! `/costmap`; the `.npy` holds the raw costs (`uint8`), and the distance `.npy` the
//! distances in metres (`float32`, negative inside obstacles when signed, infinite past
//! the maximum distance).

use crate::cell::CellClass;
use crate::distance::{self, DistanceField, DistanceOptions, UnknownAs};
use crate::error::{Error, Result};
use crate::io::map_server;
use crate::io::output::{self, with_suffix};
use crate::sensor::Footprint;
use npyz::WriterBuilder;
use rayon::prelude::*;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// nav2's `FREE_SPACE`.
pub const FREE: u8 = 0;
/// nav2's `INSCRIBED_INFLATED_OBSTACLE`: the robot's centre here means a collision.
pub const INSCRIBED: u8 = 253;
/// nav2's `LETHAL_OBSTACLE`: an obstacle cell.
pub const LETHAL: u8 = 254;
/// nav2's `NO_INFORMATION`: unknown space, kept as such with `track_unknown_space`.
pub const NO_INFORMATION: u8 = 255;

/// The inflation layer's parameters (names as in nav2's YAML).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InflationParams {
    /// The robot's inscribed radius, metres (nav2 takes it from `robot_radius` or
    /// `footprint`: [`inscribed_radius`]).
    pub inscribed_radius: f64,
    /// How far from obstacles costs are inflated, metres (nav2's default 0.55).
    pub inflation_radius: f64,
    /// The exponential fall-off of cost beyond the inscribed radius (nav2's default 10).
    pub cost_scaling_factor: f64,
    /// Unknown cells stay [`NO_INFORMATION`] (nav2's `track_unknown_space`), instead of
    /// counting as free.
    pub track_unknown_space: bool,
    /// Unknown cells are obstacles that costs are inflated around
    /// (`inflate_around_unknown`).
    pub inflate_around_unknown: bool,
}

impl Default for InflationParams {
    /// nav2's defaults: inflation radius 0.55 m, scaling factor 10, robot radius 0.1 m,
    /// unknown space tracked.
    fn default() -> Self {
        InflationParams {
            inscribed_radius: 0.1,
            inflation_radius: 0.55,
            cost_scaling_factor: 10.0,
            track_unknown_space: true,
            inflate_around_unknown: false,
        }
    }
}

impl InflationParams {
    /// Checks the radii and factor are finite and not negative ([`Error::Config`] naming
    /// the parameter otherwise).
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("inscribed radius", self.inscribed_radius),
            ("inflation radius", self.inflation_radius),
            ("cost scaling factor", self.cost_scaling_factor),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Config(format!(
                    "the {name} must be a finite number >= 0, got {v}"
                )));
            }
        }
        Ok(())
    }

    /// nav2's `cell_inflation_radius_`: the inflation radius in whole cells, rounded up.
    pub fn inflation_cells(&self, resolution: f64) -> u32 {
        (self.inflation_radius / resolution).ceil().max(0.0) as u32
    }

    /// The distance field the costs need: unsigned, unknown as an obstacle only with
    /// `inflate_around_unknown`, capped past the inflation radius, or at `max_distance`
    /// metres when that is farther (so the distance file reaches it).
    pub fn distance_options(
        &self,
        resolution: f64,
        max_distance: Option<f64>,
    ) -> Result<DistanceOptions> {
        self.validate()?;
        let needed = self
            .inflation_cells(resolution)
            .saturating_add(1)
            .min(distance::MAX_DISTANCE_CELLS);
        let asked = DistanceOptions::cells_for(max_distance, resolution)?;
        Ok(DistanceOptions {
            signed: false,
            unknown: if self.inflate_around_unknown {
                UnknownAs::Occupied
            } else {
                UnknownAs::Free
            },
            max_distance: needed.max(asked),
        })
    }
}

/// The robot's inscribed radius as nav2 computes it (`calculateMinAndMaxDistances`): a
/// disc's radius, or a polygon's least distance from the origin to a vertex or an edge.
pub fn inscribed_radius(footprint: &Footprint) -> f64 {
    match footprint {
        Footprint::Radius(r) => *r,
        Footprint::Polygon(v) => {
            let mut least = f64::INFINITY;
            for (k, &(ax, ay)) in v.iter().enumerate() {
                let (bx, by) = v[(k + 1) % v.len()];
                least = least.min(ax.hypot(ay));
                let (dx, dy) = (bx - ax, by - ay);
                let len2 = dx * dx + dy * dy;
                if len2 > 0.0 {
                    let t = (-(ax * dx + ay * dy) / len2).clamp(0.0, 1.0);
                    least = least.min((ax + t * dx).hypot(ay + t * dy));
                }
            }
            least
        }
    }
}

/// Costs by squared distance in cells: the one float step, done once per costmap.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CostTable {
    /// `by_squared[d²]` for `d² ≤ ⌈inflation_radius / resolution⌉²`; 0 beyond.
    by_squared: Vec<u8>,
}

impl CostTable {
    /// The table for these parameters at `resolution` metres per cell.
    pub fn new(params: &InflationParams, resolution: f64) -> CostTable {
        let r = u64::from(params.inflation_cells(resolution));
        let by_squared = (0..=r * r)
            .map(|d2| {
                let d = (d2 as f64).sqrt();
                if d2 == 0 {
                    LETHAL
                } else if d * resolution <= params.inscribed_radius {
                    INSCRIBED
                } else {
                    let factor = (-params.cost_scaling_factor
                        * (d * resolution - params.inscribed_radius))
                        .exp();
                    (f64::from(INSCRIBED - 1) * factor) as u8
                }
            })
            .collect();
        CostTable { by_squared }
    }

    /// The cost of a cell `d2` squared cells from the nearest obstacle.
    #[inline]
    pub fn cost(&self, d2: i32) -> u8 {
        usize::try_from(d2)
            .ok()
            .and_then(|i| self.by_squared.get(i))
            .copied()
            .unwrap_or(FREE)
    }
}

/// A cell's cost given its squared distance and whether it is unknown.
#[inline]
pub fn cell_cost(table: &CostTable, params: &InflationParams, d2: i32, unknown: bool) -> u8 {
    let cost = table.cost(d2);
    if unknown && params.track_unknown_space && cost < INSCRIBED {
        NO_INFORMATION
    } else {
        cost
    }
}

/// nav2's translation of a cost to `nav_msgs/OccupancyGrid` (`costmap_2d_publisher`):
/// 0 free, 100 lethal, 99 inscribed, −1 unknown, `1 + 97 (c − 1) / 251` between.
pub fn occupancy_value(cost: u8) -> i8 {
    match cost {
        FREE => 0,
        LETHAL => 100,
        INSCRIBED => 99,
        NO_INFORMATION => -1,
        c => (1 + (97 * (i32::from(c) - 1)) / 251) as i8,
    }
}

/// A costmap and the distance field it came from, in image order (row 0 at the top).
#[derive(Clone, Debug)]
pub struct Costmap {
    /// Metres per cell.
    pub resolution: f64,
    /// World position of the lower-left corner of the lower-left cell, metres.
    pub origin: (f64, f64),
    /// The distance field (its width and height are the costmap's).
    pub distance: DistanceField,
    /// nav2 costs, `width × height`.
    pub costs: Vec<u8>,
}

/// The costmap of a grid of classes (`width × height`, image order), on the CPU.
pub fn costmap_of_classes(
    classes: &[CellClass],
    width: usize,
    height: usize,
    resolution: f64,
    origin: (f64, f64),
    params: &InflationParams,
    max_distance: Option<f64>,
) -> Result<Costmap> {
    if !(resolution.is_finite() && resolution > 0.0) {
        return Err(Error::Config(format!(
            "a costmap needs a positive resolution, got {resolution}"
        )));
    }
    let options = params.distance_options(resolution, max_distance)?;
    let obstacles: Vec<u8> = classes
        .par_iter()
        .map(|&c| distance::is_obstacle(c, options.unknown) as u8)
        .collect();
    let field = distance::transform(width, height, &obstacles, &options)?;
    let costs = costs_of_field(&field, classes, params, resolution);
    Ok(Costmap {
        resolution,
        origin,
        distance: field,
        costs,
    })
}

/// The costs of a distance field whose cells have these classes.
pub fn costs_of_field(
    field: &DistanceField,
    classes: &[CellClass],
    params: &InflationParams,
    resolution: f64,
) -> Vec<u8> {
    let table = CostTable::new(params, resolution);
    field
        .squared
        .par_iter()
        .zip(classes.par_iter())
        .map(|(&d2, &c)| cell_cost(&table, params, d2, c == CellClass::Unknown))
        .collect()
}

/// The files of a costmap under `PREFIX`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CostmapFiles {
    /// `PREFIX.costmap.pgm`: the 0–100 translation, 255 unknown.
    pub pgm: PathBuf,
    /// `PREFIX.costmap.yaml`: its map_server description (`mode: raw`).
    pub yaml: PathBuf,
    /// `PREFIX.costmap.npy`: the raw costs, `uint8`.
    pub npy: PathBuf,
    /// `PREFIX.distance.npy`: distances in metres, `float32`.
    pub distance: PathBuf,
}

impl CostmapFiles {
    /// The four paths under `prefix`.
    pub fn of(prefix: &Path) -> CostmapFiles {
        CostmapFiles {
            pgm: with_suffix(prefix, ".costmap.pgm"),
            yaml: with_suffix(prefix, ".costmap.yaml"),
            npy: with_suffix(prefix, ".costmap.npy"),
            distance: with_suffix(prefix, ".distance.npy"),
        }
    }
}

/// Writes a costmap's four files as one set (staged, then renamed; on error none changes).
///
/// Errors: [`Error::Config`] for a prefix naming a directory or a non-UTF-8 file name,
/// [`Error::Input`] for an empty costmap, [`Error::Io`] naming the file.
pub fn write_costmap(prefix: &Path, costmap: &Costmap) -> Result<CostmapFiles> {
    output::check_prefix(prefix)?;
    let (w, h) = (costmap.distance.width, costmap.distance.height);
    if w == 0 || h == 0 {
        return Err(Error::Input {
            path: prefix.to_path_buf(),
            message: "the costmap is empty".into(),
        });
    }
    let files = CostmapFiles::of(prefix);
    output::FileSet::prepare(&[&files.pgm, &files.yaml, &files.npy, &files.distance])?;
    let image = map_server::image_name(&files.pgm)?;
    let mut set = output::FileSet::new();
    set.stage(&files.pgm, |out| {
        write!(out, "P5\n{w} {h}\n255\n")?;
        let pixels: Vec<u8> = costmap
            .costs
            .iter()
            .map(|&c| match occupancy_value(c) {
                -1 => 255,
                v => v as u8,
            })
            .collect();
        out.write_all(&pixels)
    })?;
    set.stage(&files.yaml, |out| {
        write!(
            out,
            "image: {}\nmode: raw\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
            map_server::yaml_string(&image),
            map_server::yaml_float(costmap.resolution),
            map_server::yaml_float(costmap.origin.0),
            map_server::yaml_float(costmap.origin.1)
        )
    })?;
    set.stage(&files.npy, |out| write_costs_npy(out, h, w, &costmap.costs))?;
    set.stage(&files.distance, |out| {
        let field = &costmap.distance;
        write_metres_npy(
            out,
            h,
            w,
            (0..w * h).map(|i| field.metres(i, costmap.resolution)),
        )
    })?;
    set.commit()?;
    Ok(files)
}

/// A `height × width` NumPy array of `uint8` costs.
fn write_costs_npy(
    out: &mut dyn Write,
    height: usize,
    width: usize,
    costs: &[u8],
) -> io::Result<()> {
    let mut npy = npyz::WriteOptions::<u8>::new()
        .dtype(npyz::DType::Plain(
            "|u1".parse().expect("a valid numpy type string"),
        ))
        .shape(&[height as u64, width as u64])
        .writer(out)
        .begin_nd()?;
    npy.extend(costs.iter().copied())?;
    npy.finish()
}

/// A `height × width` NumPy array of `float32` little-endian distances.
fn write_metres_npy(
    out: &mut dyn Write,
    height: usize,
    width: usize,
    metres: impl Iterator<Item = f32>,
) -> io::Result<()> {
    let mut npy = npyz::WriteOptions::<f32>::new()
        .dtype(npyz::DType::Plain(
            "<f4".parse().expect("a valid numpy type string"),
        ))
        .shape(&[height as u64, width as u64])
        .writer(out)
        .begin_nd()?;
    npy.extend(metres)?;
    npy.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn costs_fall_off_as_nav2_says() {
        let p = InflationParams {
            inscribed_radius: 0.2,
            inflation_radius: 0.5,
            cost_scaling_factor: 3.0,
            track_unknown_space: true,
            inflate_around_unknown: false,
        };
        let t = CostTable::new(&p, 0.1);
        assert_eq!(t.cost(0), LETHAL);
        assert_eq!(t.cost(4), INSCRIBED); // 0.2 m
        assert_eq!(t.cost(9), (252.0 * (-3.0f64 * 0.1).exp()) as u8);
        assert_eq!(t.cost(25), (252.0 * (-3.0f64 * 0.3).exp()) as u8);
        assert_eq!(t.cost(26), FREE);
        assert_eq!(cell_cost(&t, &p, 9, true), NO_INFORMATION);
        assert_eq!(cell_cost(&t, &p, 4, true), INSCRIBED);
    }

    #[test]
    fn the_occupancy_translation_is_nav2s() {
        assert_eq!(occupancy_value(0), 0);
        assert_eq!(occupancy_value(1), 1);
        assert_eq!(occupancy_value(252), 98);
        assert_eq!(occupancy_value(253), 99);
        assert_eq!(occupancy_value(254), 100);
        assert_eq!(occupancy_value(255), -1);
    }

    #[test]
    fn a_square_footprint_inscribes_its_half_side() {
        let square = Footprint::Polygon(vec![(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)]);
        assert!((inscribed_radius(&square) - 0.2).abs() < 1e-12);
        assert_eq!(inscribed_radius(&Footprint::Radius(0.17)), 0.17);
    }

    #[test]
    fn bad_parameters_are_named() {
        let p = InflationParams {
            inflation_radius: f64::NAN,
            ..Default::default()
        };
        assert!(p
            .validate()
            .unwrap_err()
            .to_string()
            .contains("inflation radius"));
    }
}
