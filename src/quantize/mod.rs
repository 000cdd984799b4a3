//! The one host-side quantization of poses and beams, shared by every backend.
//!
//! A scan's pose, the sensor mounts and each range reading are combined in `f64` once,
//! here, and rounded to integers: sub-cell positions, binary angles and CORDIC range
//! limits. What comes out, a list of [`QuantBeam`]s, is exactly what the CPU path and the
//! GPU shaders consume, so both see the same integers and nothing downstream rounds.

pub mod footprint;

use crate::cloud::{Cloud, CloudModel, PointStats, Segment};
use crate::error::{Error, Result};
use crate::fixed::{
    self, ANGLE_FULL, CORDIC_PRESHIFT, MAX_BEAM_CELLS, MAX_CELL_COORD, SUBCELL_BITS, SUBCELL_ONE,
};
use crate::map::CellRect;
use crate::model::QuantModel;
use crate::scan::{Pose2, Scan};
use crate::sensor::{BeamLayout, BeamShape, NoReturn, Robot, Sensor, Spread, WEIGHT_BINS};
use bytemuck::{Pod, Zeroable};
use footprint::Footprint;
use std::sync::Arc;

/// The beam ended on an obstacle (it is not a no-return).
pub const BEAM_HIT: u32 = 1;
/// The beam is a cone (sonar, IR); otherwise a ray.
pub const BEAM_CONE: u32 = 2;

/// One beam in integers, laid out as the WGSL struct `Beam` in `shaders/common.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct QuantBeam {
    /// Sensor origin in sub-cell units.
    pub origin_x: i32,
    /// Sensor origin, y, in sub-cell units.
    pub origin_y: i32,
    /// Rays: the end point (the hit, or max range for a no-return) in sub-cell units.
    pub end_x: i32,
    /// Rays: the end point's y, in sub-cell units.
    pub end_y: i32,
    /// [`BEAM_HIT`] | [`BEAM_CONE`].
    pub flags: u32,
    /// Cones: the axis as a binary angle.
    pub axis: u32,
    /// Cones: half the opening angle, binary.
    pub half_width: u32,
    /// Cones: binary-angle width of one weighting bin (`half_width / WEIGHT_BINS + 1`).
    pub bin_width: u32,
    /// Cones: offset of this beam's `WEIGHT_BINS` weights in [`RasterTables::weights`].
    pub weights: u32,
    /// Cones: cells whose CORDIC range is at most this are free.
    pub free_limit: i32,
    /// Cones: cells with `free_limit < range < occ_limit` are occupied (hits only).
    pub occ_limit: i32,
    /// Full-weight occupied evidence (`ISM(hit) - l0`).
    pub hit: i32,
    /// Full-weight free evidence (`ISM(miss) - l0`).
    pub miss: i32,
    /// Inclusive cell bounding box of every cell the beam may mark, neighbour spread
    /// included.
    pub min_x: i32,
    /// Lowest cell row of the bounding box.
    pub min_y: i32,
    /// Highest cell column of the bounding box.
    pub max_x: i32,
    /// Highest cell row of the bounding box.
    pub max_y: i32,
    /// Padding to the WGSL struct's 16-byte alignment; always zero.
    pub _pad: [u32; 3],
}

impl QuantBeam {
    /// Whether the beam ended in a return (its end cell, or band, is occupied).
    pub fn is_hit(&self) -> bool {
        self.flags & BEAM_HIT != 0
    }
    /// Whether the beam is a cone rather than a ray.
    pub fn is_cone(&self) -> bool {
        self.flags & BEAM_CONE != 0
    }

    /// An upper bound on the distinct cells this beam marks with neighbour spread of
    /// `spread_radius` cells: the ray walk plus the spread around a hit, or a cone's box
    /// (which already includes its spread margin).
    pub fn max_cells(&self, spread_radius: i32) -> u64 {
        let span = |lo: i32, hi: i32| (hi as i64 - lo as i64 + 1).max(0) as u64;
        if self.is_cone() {
            span(self.min_x, self.max_x) * span(self.min_y, self.max_y)
        } else {
            let cells = |a: i32, b: i32| {
                ((b >> SUBCELL_BITS) as i64 - (a >> SUBCELL_BITS) as i64).unsigned_abs()
            };
            let walk = cells(self.origin_x, self.end_x) + cells(self.origin_y, self.end_y) + 1;
            let side = 2 * spread_radius as u64 + 1;
            walk + if self.is_hit() { side * side } else { 0 }
        }
    }
}

/// Integer lookup tables every beam may refer to, uploaded once.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RasterTables {
    /// Q8 angular weights, `WEIGHT_BINS` per cone sensor.
    pub weights: Vec<i32>,
    /// Neighbour-spread radius in cells (0: no spread).
    pub spread_radius: i32,
    /// Q8 spread weight per offset, `(2r+1)²`, row-major from `(-r, -r)`.
    pub spread: Vec<i32>,
}

/// Counts of what happened to the beams of the scans quantized.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BeamStats {
    /// Beams turned into integer beams.
    pub beams: u64,
    /// Of those, beams that hit something.
    pub hits: u64,
    /// Of those, no-returns that clear free space.
    pub no_returns: u64,
    /// Beams the log did not report (`-` in the line format).
    pub unreported: u64,
    /// Beams outside the selected cone of vision.
    pub deselected: u64,
    /// No-returns dropped because the sensor's policy is `skip`.
    pub skipped_no_returns: u64,
    /// Rows of robot-footprint cells marked free (one free-only ray each; not beams).
    #[serde(default)]
    pub footprint_rows: u64,
}

impl BeamStats {
    /// Adds another set of counts to these.
    pub fn add(&mut self, o: &BeamStats) {
        self.beams += o.beams;
        self.hits += o.hits;
        self.no_returns += o.no_returns;
        self.unreported += o.unreported;
        self.deselected += o.deselected;
        self.skipped_no_returns += o.skipped_no_returns;
        self.footprint_rows += o.footprint_rows;
    }
}

/// A sensor with everything precomputed that does not depend on the scan.
#[derive(Clone, Debug)]
struct SensorPlan {
    sensor: Sensor,
    /// Offset of the sensor's weights in the tables (cones).
    weights: u32,
    band: f64,
    /// Cones: the ranges beyond which a reading's occupied and free evidence fall off.
    arc_range: Option<f64>,
    free_range: Option<f64>,
}

/// `evidence` scaled by `limit / length` for a reading longer than `limit` (rounded to
/// nearest, never to zero), else unchanged.
fn range_scaled(evidence: i32, limit: Option<f64>, length: f64) -> i32 {
    match limit {
        Some(l) if length > l => {
            let v = (evidence as f64 * l / length).round() as i32;
            if v == 0 {
                evidence.signum()
            } else {
                v
            }
        }
        _ => evidence,
    }
}

/// `(sin, cos)` of each beam's direction relative to the sensor for the fan layouts seen
/// so far, keyed by `(start, increment, beams)` bits: a scan of rays then costs one
/// `sin_cos` and a rotation per beam, not a `sin_cos` per beam. Logs give the layout per
/// scan (CARMEN's FLASER by beam count), so the table is filled as layouts appear; a
/// log whose layout keeps changing stops adding after [`FAN_TABLES`] and takes the
/// direct path.
#[derive(Debug, Default)]
struct FanDirections(std::sync::RwLock<Vec<(FanKey, FanTable)>>);

/// `(start bits, increment bits, beams)` of a fan layout.
type FanKey = (u64, u64, usize);
/// `(sin, cos)` per beam.
type FanTable = Arc<[(f64, f64)]>;

/// The most fan layouts kept in [`FanDirections`].
const FAN_TABLES: usize = 16;

impl FanDirections {
    fn get(&self, start: f64, increment: f64, beams: usize) -> Option<FanTable> {
        let key = (start.to_bits(), increment.to_bits(), beams);
        let read = self.0.read().unwrap_or_else(|e| e.into_inner());
        if let Some((_, t)) = read.iter().find(|(k, _)| *k == key) {
            return Some(t.clone());
        }
        if read.len() >= FAN_TABLES {
            return None;
        }
        drop(read);
        let table: FanTable = (0..beams)
            .map(|i| (start + i as f64 * increment).sin_cos())
            .collect();
        let mut write = self.0.write().unwrap_or_else(|e| e.into_inner());
        if write.len() < FAN_TABLES && !write.iter().any(|(k, _)| *k == key) {
            write.push((key, table.clone()));
        }
        Some(table)
    }
}

/// `f64::round` (half away from zero, up to the sign of a zero) without a libm call: baseline x86-64 has no
/// rounding instruction, and this runs four times per beam. Exact: below 2^52 the
/// truncated value and the remainder are exact, above it every value is an integer.
#[inline]
fn round_half_away(v: f64) -> f64 {
    if v.is_nan() || v.abs() >= 4_503_599_627_370_496.0 {
        return v; // NaN, infinities and values that are integers already.
    }
    let t = v as i64 as f64;
    let f = v - t;
    t + (f >= 0.5) as i64 as f64 - (f <= -0.5) as i64 as f64
}

/// World ↔ cell conversion for one resolution, rounding exactly as the quantizer rounds
/// a pose: a coordinate goes to the nearest 1/256 of a cell (half away from zero), and
/// its cell is that sub-cell position's floor. Cell `(cx, cy)` covers
/// `[cx·res, (cx+1)·res) × [cy·res, (cy+1)·res)` up to that rounding.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridGeometry {
    resolution: f64,
    /// Sub-cell units per metre.
    subcells_per_metre: f64,
}

impl GridGeometry {
    /// The grid of `resolution` metres per cell, 0.001 to 10 m.
    pub fn new(resolution: f64) -> Result<GridGeometry> {
        if !(0.001..=10.0).contains(&resolution) {
            return Err(Error::Config(format!(
                "resolution must be between 0.001 and 10 m, got {resolution}"
            )));
        }
        Ok(GridGeometry {
            resolution,
            subcells_per_metre: SUBCELL_ONE as f64 / resolution,
        })
    }

    /// Metres per cell.
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// A coordinate in sub-cell units; `None` for NaN and outside the supported extent
    /// ([`GridGeometry::extent_m`]).
    #[inline]
    pub fn subcell(&self, v: f64) -> Option<i32> {
        let s = round_half_away(v * self.subcells_per_metre);
        let limit = (MAX_CELL_COORD as f64) * SUBCELL_ONE as f64;
        (!s.is_nan() && s.abs() < limit).then_some(s as i32)
    }

    /// How far from the origin, in metres, the integer path reaches in each direction.
    pub fn extent_m(&self) -> f64 {
        MAX_CELL_COORD as f64 * self.resolution
    }

    /// The cell holding the point `(x, y)` (metres); `None` outside the extent.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(i32, i32)> {
        Some((
            self.subcell(x)? >> SUBCELL_BITS,
            self.subcell(y)? >> SUBCELL_BITS,
        ))
    }

    /// The centre of cell `(cx, cy)` in metres.
    pub fn cell_center(&self, cx: i32, cy: i32) -> (f64, f64) {
        (
            (cx as f64 + 0.5) * self.resolution,
            (cy as f64 + 0.5) * self.resolution,
        )
    }

    /// The lower-left corner of cell `(cx, cy)` in metres (a map's `origin`).
    pub fn cell_corner(&self, cx: i32, cy: i32) -> (f64, f64) {
        (cx as f64 * self.resolution, cy as f64 * self.resolution)
    }

    /// The cells covering the world rectangle from `min` to `max` (metres, inclusive);
    /// `None` if a corner lies outside the extent or `max < min`.
    pub fn rect_covering(&self, min: (f64, f64), max: (f64, f64)) -> Option<CellRect> {
        let lo = self.cell_of(min.0, min.1)?;
        let hi = self.cell_of(max.0, max.1)?;
        (hi.0 >= lo.0 && hi.1 >= lo.1).then(|| CellRect {
            x: lo.0,
            y: lo.1,
            width: (hi.0 - lo.0 + 1) as u32,
            height: (hi.1 - lo.1 + 1) as u32,
        })
    }
}

/// Turns scans into integer beams for one grid resolution, robot and model.
#[derive(Clone, Debug)]
pub struct Quantizer {
    grid: GridGeometry,
    model: QuantModel,
    sensors: Vec<SensorPlan>,
    tables: RasterTables,
    /// CORDIC range scale: sub-cells × 2^PRESHIFT × gain per metre.
    cordic_per_metre: f64,
    /// Shared by clones: its tables depend on nothing but their key.
    fan_directions: Arc<FanDirections>,
    /// The robot's body, marked free at each scan's pose.
    footprint: Option<Footprint>,
}

fn binary_angle(radians: f64) -> u32 {
    (radians.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * ANGLE_FULL).round() as u64
        as u32
}

impl Quantizer {
    /// Checks that the robot's beams fit the integer path at this resolution and builds
    /// the tables.
    pub fn new(
        robot: &Robot,
        resolution: f64,
        model: QuantModel,
        spread: Option<Spread>,
    ) -> Result<Quantizer> {
        let grid = GridGeometry::new(resolution)?;
        robot.validate()?;
        if let Some(f) = &robot.footprint {
            f.check_size(resolution)?;
        }
        if let Some(s) = &spread {
            s.validate()?;
        }
        let spread_radius = spread.map_or(0, |s| s.radius as i32);
        let mut weights = Vec::new();
        let mut sensors = Vec::new();
        for s in &robot.sensors {
            let mut plan = SensorPlan {
                sensor: s.clone(),
                weights: 0,
                band: resolution,
                arc_range: None,
                free_range: None,
            };
            if let BeamShape::Cone {
                band,
                weighting,
                arc_range,
                free_range,
                ..
            } = &s.shape
            {
                plan.band = band.unwrap_or(resolution);
                plan.arc_range = *arc_range;
                plan.free_range = *free_range;
                plan.weights = weights.len() as u32;
                weights.extend_from_slice(&weighting.bins());
            }
            let reach = (s.max_range + plan.band) / resolution + spread_radius as f64 + 2.0;
            if reach > MAX_BEAM_CELLS as f64 {
                return Err(Error::Config(format!(
                    "sensor {:?}: max range {} m at resolution {} m is {:.0} cells; at most {} cells are supported (use coarser cells or a shorter max range)",
                    s.name, s.max_range, resolution, reach, MAX_BEAM_CELLS
                )));
            }
            sensors.push(plan);
        }
        Ok(Quantizer {
            grid,
            model,
            sensors,
            tables: RasterTables {
                weights,
                spread_radius,
                spread: spread.map_or_else(|| vec![0], |s| s.table()),
            },
            cordic_per_metre: grid.subcells_per_metre
                * (1u32 << CORDIC_PRESHIFT) as f64
                * fixed::cordic_gain(),
            fan_directions: Arc::default(),
            footprint: robot.footprint.clone(),
        })
    }

    /// World ↔ cell conversion with this quantizer's rounding.
    pub fn grid(&self) -> GridGeometry {
        self.grid
    }

    /// The fixed-point filter the beams' evidence is for.
    pub fn model(&self) -> &QuantModel {
        &self.model
    }

    /// The angular weights and spread weights the beams index.
    pub fn tables(&self) -> &RasterTables {
        &self.tables
    }

    fn to_subcell(&self, v: f64, what: &str) -> Result<i32> {
        self.grid.subcell(v).ok_or_else(|| {
            Error::OutOfRange(format!(
                "{what} {v} m is outside the supported map extent of ±{:.0} m at {} m resolution",
                self.grid.extent_m(),
                self.grid.resolution
            ))
        })
    }

    /// Appends the integer beams of `scan` to `out`. Errors name the problem; the caller
    /// adds the file and line.
    pub fn quantize_scan(
        &self,
        scan: &Scan,
        out: &mut Vec<QuantBeam>,
        stats: &mut BeamStats,
    ) -> Result<()> {
        let plan = self.sensors.get(scan.sensor).ok_or_else(|| {
            Error::BadScan(format!(
                "scan refers to sensor {} but the robot has {}",
                scan.sensor,
                self.sensors.len()
            ))
        })?;
        let s = &plan.sensor;
        if !(scan.pose.x.is_finite() && scan.pose.y.is_finite() && scan.pose.theta.is_finite()) {
            return Err(Error::BadScan(format!(
                "pose {:?} is not finite",
                scan.pose
            )));
        }
        let n = scan.ranges.len();
        if let Some(e) = s.beam_count() {
            if e != n {
                return Err(Error::BadScan(format!(
                    "scan has {n} ranges but sensor {:?} has {e} beams",
                    s.name
                )));
            }
        }
        let max_range = match scan.line_max_range {
            Some(m) if m.is_finite() && m > 0.0 => m.min(s.max_range),
            _ => s.max_range,
        };
        let sensor_pose = scan.pose.compose(&s.mount);
        let fan_directions = match (&s.shape, &s.layout) {
            (
                BeamShape::Ray,
                BeamLayout::Fan {
                    start, increment, ..
                },
            ) => {
                let (st, inc) = scan
                    .layout
                    .map_or((*start, *increment), |l| (l.start, l.increment));
                self.fan_directions.get(st, inc, n)
            }
            _ => None,
        };
        let fan_directions = fan_directions.as_deref().unwrap_or(&[]);
        let (pose_sin, pose_cos) = sensor_pose.theta.sin_cos();
        for (i, reading) in scan.ranges.iter().enumerate() {
            let Some(r) = reading else {
                stats.unreported += 1;
                continue;
            };
            // Beam origin and direction relative to the sensor.
            let (local, dir) = match &s.layout {
                BeamLayout::Fan {
                    start, increment, ..
                } => {
                    let (st, inc) = scan
                        .layout
                        .map_or((*start, *increment), |l| (l.start, l.increment));
                    (Pose2::default(), st + i as f64 * inc)
                }
                BeamLayout::Mounts(m) => (m[i], 0.0),
            };
            if let Some(sel) = &s.select {
                let rel = s.mount.theta + local.theta + dir - sel.center;
                let off = (rel + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                if off.abs() > sel.width / 2.0 {
                    stats.deselected += 1;
                    continue;
                }
            }
            let r = *r as f64;
            let is_hit = r.is_finite() && r > 0.0 && r >= s.min_range && r < max_range;
            if !is_hit && s.no_return == NoReturn::Skip {
                stats.skipped_no_returns += 1;
                continue;
            }
            let length = if is_hit { r } else { max_range };
            // A fan's beams all start at the sensor itself: no per-beam transform.
            let origin = match &s.layout {
                BeamLayout::Fan { .. } => sensor_pose,
                BeamLayout::Mounts(_) => sensor_pose.compose(&local),
            };
            let angle = origin.theta + dir;
            let ox = self.to_subcell(origin.x, "sensor x")?;
            let oy = self.to_subcell(origin.y, "sensor y")?;
            let mut beam = QuantBeam {
                origin_x: ox,
                origin_y: oy,
                flags: if is_hit { BEAM_HIT } else { 0 },
                hit: self.model.hit,
                miss: self.model.miss,
                ..QuantBeam::zeroed()
            };
            let spread = if is_hit { self.tables.spread_radius } else { 0 };
            match &s.shape {
                BeamShape::Ray => {
                    let (sin, cos) = match fan_directions.get(i) {
                        // sin and cos of the pose's heading plus the beam's direction.
                        Some(&(s, c)) => (pose_sin * c + pose_cos * s, pose_cos * c - pose_sin * s),
                        None => angle.sin_cos(),
                    };
                    beam.end_x = self.to_subcell(origin.x + length * cos, "beam end x")?;
                    beam.end_y = self.to_subcell(origin.y + length * sin, "beam end y")?;
                    ray_bounds(&mut beam, spread);
                }
                BeamShape::Cone { width, .. } => {
                    beam.flags |= BEAM_CONE;
                    let half = width / 2.0;
                    beam.axis = binary_angle(angle);
                    beam.half_width = binary_angle(half);
                    beam.bin_width = beam.half_width / WEIGHT_BINS as u32 + 1;
                    beam.weights = plan.weights;
                    // The reading's evidence, scaled once here for its length: the
                    // per-cell rule on both backends only weighs these integers.
                    beam.hit = range_scaled(self.model.hit, plan.arc_range, length);
                    beam.miss = range_scaled(self.model.miss, plan.free_range, length);
                    let free_to = if is_hit {
                        length - plan.band
                    } else {
                        max_range
                    };
                    beam.free_limit = if free_to > 0.0 {
                        (free_to * self.cordic_per_metre).round() as i32
                    } else {
                        -1
                    };
                    beam.occ_limit = if is_hit {
                        ((length + plan.band) * self.cordic_per_metre).round() as i32
                    } else {
                        beam.free_limit
                    };
                    // Conservative box around the sector: its corners, and the circle's
                    // extreme points where they fall inside the window, plus a cell.
                    let reach = if is_hit {
                        length + plan.band
                    } else {
                        max_range
                    };
                    let mut xs = vec![origin.x];
                    let mut ys = vec![origin.y];
                    let mut add = |a: f64| {
                        xs.push(origin.x + reach * a.cos());
                        ys.push(origin.y + reach * a.sin());
                    };
                    add(angle - half);
                    add(angle + half);
                    for k in 0..4 {
                        let a = k as f64 * std::f64::consts::FRAC_PI_2;
                        let off = (a - angle + std::f64::consts::PI)
                            .rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI;
                        if off.abs() <= half {
                            add(a);
                        }
                    }
                    let cell = |v: f64, what: &str| -> Result<i32> {
                        Ok(self.to_subcell(v, what)? >> SUBCELL_BITS)
                    };
                    let fold = |v: &[f64], f: fn(f64, f64) -> f64| v.iter().copied().fold(v[0], f);
                    beam.min_x = cell(fold(&xs, f64::min), "cone x")? - 1 - spread;
                    beam.max_x = cell(fold(&xs, f64::max), "cone x")? + 1 + spread;
                    beam.min_y = cell(fold(&ys, f64::min), "cone y")? - 1 - spread;
                    beam.max_y = cell(fold(&ys, f64::max), "cone y")? + 1 + spread;
                }
            }
            stats.beams += 1;
            if is_hit {
                stats.hits += 1;
            } else {
                stats.no_returns += 1;
            }
            out.push(beam);
        }
        if let Some(f) = &self.footprint {
            let (hit, miss) = (self.model.hit, self.model.miss);
            stats.footprint_rows += f.quantize(&scan.pose, &self.grid, hit, miss, out)? as u64;
        }
        Ok(())
    }
}

impl Quantizer {
    /// A ray from `from` to `to` (map-frame metres): free cells up to the end cell, which
    /// is occupied when `hit` (with the neighbour spread) and untouched otherwise.
    fn ray_beam(&self, from: [f64; 2], to: [f64; 2], hit: bool) -> Result<QuantBeam> {
        let mut beam = QuantBeam {
            origin_x: self.to_subcell(from[0], "ray start x")?,
            origin_y: self.to_subcell(from[1], "ray start y")?,
            end_x: self.to_subcell(to[0], "point x")?,
            end_y: self.to_subcell(to[1], "point y")?,
            flags: if hit { BEAM_HIT } else { 0 },
            hit: self.model.hit,
            miss: self.model.miss,
            ..QuantBeam::zeroed()
        };
        ray_bounds(&mut beam, if hit { self.tables.spread_radius } else { 0 });
        Ok(beam)
    }

    /// Appends the integer beams of a point cloud to `out`: the points projected by
    /// `model` ([`crate::cloud::project`]), each 2-D ray quantized as a lidar beam is,
    /// then the robot's footprint at the cloud's planar pose. `segments` is scratch space.
    pub fn quantize_cloud(
        &self,
        cloud: &Cloud,
        model: &CloudModel,
        segments: &mut Vec<Segment>,
        out: &mut Vec<QuantBeam>,
        stats: &mut BeamStats,
        points: &mut PointStats,
    ) -> Result<()> {
        segments.clear();
        crate::cloud::project(cloud, model, segments, points)?;
        out.reserve(segments.len());
        for s in segments.iter() {
            out.push(self.ray_beam(s.from, s.to, s.hit)?);
            stats.beams += 1;
            if s.hit {
                stats.hits += 1;
            } else {
                stats.no_returns += 1;
            }
        }
        if let Some(f) = &self.footprint {
            let (hit, miss) = (self.model.hit, self.model.miss);
            let pose = cloud.planar_pose();
            stats.footprint_rows += f.quantize(&pose, &self.grid, hit, miss, out)? as u64;
        }
        Ok(())
    }

    /// Checks that the longest ray of `model` fits the integer path at this resolution.
    pub fn check_cloud_model(&self, model: &CloudModel) -> Result<()> {
        model.validate()?;
        let reach = model.reach() / self.grid.resolution + self.tables.spread_radius as f64 + 2.0;
        if reach > MAX_BEAM_CELLS as f64 {
            return Err(Error::Config(format!(
                "cloud ranges up to {} m at resolution {} m are {:.0} cells; at most {} cells are supported (use coarser cells or shorter mark and clear ranges)",
                model.reach(),
                self.grid.resolution,
                reach,
                MAX_BEAM_CELLS
            )));
        }
        Ok(())
    }
}

/// A ray's inclusive cell box: its two end cells, widened by the spread around a hit.
fn ray_bounds(beam: &mut QuantBeam, spread: i32) {
    let (ax, ay) = (beam.origin_x >> SUBCELL_BITS, beam.origin_y >> SUBCELL_BITS);
    let (bx, by) = (beam.end_x >> SUBCELL_BITS, beam.end_y >> SUBCELL_BITS);
    beam.min_x = ax.min(bx) - spread;
    beam.min_y = ay.min(by) - spread;
    beam.max_x = ax.max(bx) + spread;
    beam.max_y = ay.max(by) + spread;
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::model::OccupancyModel;

    #[test]
    fn range_scaling_weakens_long_readings_only() {
        assert_eq!(range_scaled(822, Some(1.5), 1.0), 822);
        assert_eq!(range_scaled(822, Some(1.5), 3.0), 411);
        assert_eq!(range_scaled(-822, Some(1.0), 2.0), -411);
        assert_eq!(range_scaled(-822, None, 2.9), -822);
        // Never rounded to nothing: a far reading still says which way it points.
        assert_eq!(range_scaled(1, Some(0.1), 3.0), 1);
        assert_eq!(range_scaled(-1, Some(0.1), 3.0), -1);
    }

    fn lidar() -> Quantizer {
        let robot = Robot::preset("lidar").unwrap();
        Quantizer::new(
            &robot,
            0.05,
            OccupancyModel::default().quantize().unwrap(),
            None,
        )
        .unwrap()
    }

    #[test]
    fn round_half_away_is_f64_round() {
        let mut seed = 7u64;
        for i in 0..200_000 {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let v = match i % 4 {
                // Halves and their neighbours, where rounding is decided.
                0 => (seed >> 40) as i64 as f64 / 2.0 - 4e6,
                1 => f64::from_bits(seed),
                2 => ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1e7,
                _ => ((seed >> 40) as i64 as f64 / 2.0).next_up(),
            };
            let (a, b) = (round_half_away(v), v.round());
            assert!(a == b || (a.is_nan() && b.is_nan()), "{v:e}: {a} vs {b}");
        }
        for v in [
            0.5,
            -0.5,
            1.5,
            -1.5,
            0.49999999999999994,
            -0.0,
            f64::INFINITY,
        ] {
            assert_eq!(round_half_away(v), v.round(), "{v}");
        }
    }

    #[test]
    fn fan_table_matches_per_beam_trig() {
        // The fan's precomputed directions rotated by the pose agree with a sin_cos per
        // beam to within a rounding of the end point, for the sensor's own layout and for
        // layouts the scans bring (more than the cache keeps, so the direct path too).
        let q = lidar();
        let BeamLayout::Fan {
            start, increment, ..
        } = Robot::preset("lidar").unwrap().sensors[0].layout.clone()
        else {
            unreachable!()
        };
        for k in 0..(FAN_TABLES as i32 + 30) {
            let theta = k as f64 * 0.37 - 9.0;
            let n = 181 + 10 * (k as usize % 3);
            let layout = (k % 2 == 1).then(|| crate::scan::FanLayout {
                start: -1.5 + k as f64 * 0.01,
                increment: std::f64::consts::PI / (n - 1) as f64,
            });
            let (st, inc) = layout.map_or((start, increment), |l| (l.start, l.increment));
            let scan = Scan {
                pose: Pose2::new(k as f64 * 0.3 - 5.0, 2.0 - k as f64 * 0.1, theta),
                sensor: 0,
                layout,
                line_max_range: None,
                ranges: (0..n).map(|i| Some(1.0 + (i % 37) as f32 * 0.7)).collect(),
                time: None,
            };
            let mut beams = Vec::new();
            q.quantize_scan(&scan, &mut beams, &mut BeamStats::default())
                .unwrap();
            assert_eq!(beams.len(), n);
            for (i, b) in beams.iter().enumerate() {
                let r = scan.ranges[i].unwrap() as f64;
                let (sin, cos) = (theta + st + i as f64 * inc).sin_cos();
                let x = q.to_subcell(scan.pose.x + r * cos, "x").unwrap();
                let y = q.to_subcell(scan.pose.y + r * sin, "y").unwrap();
                assert!(
                    (b.end_x - x).abs() <= 1 && (b.end_y - y).abs() <= 1,
                    "scan {k} beam {i}"
                );
            }
        }
    }

    #[test]
    fn beam_struct_is_80_bytes() {
        assert_eq!(std::mem::size_of::<QuantBeam>(), 80);
    }

    #[test]
    fn no_return_rules() {
        let q = lidar();
        let scan = Scan {
            pose: Pose2::new(0.0, 0.0, 0.0),
            sensor: 0,
            layout: Some(crate::scan::FanLayout {
                start: 0.0,
                increment: 0.0,
            }),
            line_max_range: None,
            ranges: vec![
                Some(1.0),
                Some(30.0),
                Some(81.83),
                Some(0.0),
                Some(-1.0),
                Some(f32::NAN),
                Some(f32::INFINITY),
                None,
            ],
            time: None,
        };
        let mut out = Vec::new();
        let mut st = BeamStats::default();
        q.quantize_scan(&scan, &mut out, &mut st).unwrap();
        assert_eq!(out.len(), 7);
        assert!(out[0].is_hit());
        assert_eq!(out[0].end_x, 20 * 256);
        for b in &out[1..] {
            assert!(!b.is_hit());
            assert_eq!(b.end_x, 600 * 256, "no-returns clear to max range");
        }
        assert_eq!((st.hits, st.no_returns, st.unreported), (1, 6, 1));
    }

    #[test]
    fn too_long_beams_are_rejected() {
        let mut robot = Robot::preset("lidar").unwrap();
        robot.set_max_range(100.0);
        assert!(Quantizer::new(
            &robot,
            0.01,
            OccupancyModel::default().quantize().unwrap(),
            None
        )
        .is_err());
    }

    #[test]
    fn far_poses_are_rejected_not_wrapped() {
        let q = lidar();
        let scan = Scan {
            pose: Pose2::new(1e9, 0.0, 0.0),
            sensor: 0,
            layout: None,
            line_max_range: None,
            ranges: vec![Some(1.0)],
            time: None,
        };
        assert!(matches!(
            q.quantize_scan(&scan, &mut Vec::new(), &mut BeamStats::default()),
            Err(Error::OutOfRange(_))
        ));
    }
}
