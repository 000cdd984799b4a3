//! Ground truth at the mapping resolution: the world rasterized onto conegrid's cell
//! lattice ([`rasterize`]), and the part of it the sensors could have seen from the
//! path ([`observe`]).
//!
//! **Cells.** conegrid rounds every coordinate to 1/256 of a cell and takes the cell of the
//! rounded value ([`cell_of`] does the same), so a beam that ends exactly on a grid line
//! lands in the same cell in the map and in the truth.
//!
//! **Truth.** In a vector world a cell is occupied when some point of a surface (a wall,
//! a box side, a circle) lies in it, or when its centre lies inside a solid box or circle;
//! every other cell of the world's extent is free. In an image world a cell is occupied
//! when it overlaps an occupied pixel (with positive area), otherwise free when it
//! overlaps a free pixel, otherwise unknown.
//!
//! **What the sensors could see** (the evaluation area of [`crate::sim::score`](mod@crate::sim::score)): the cells
//! an ideal, noise-free sensor of the same geometry could report from the poses of the
//! path. A truth-free cell is seen when some ideal beam passes through it; a
//! truth-occupied cell is seen when some ideal beam ends in it.
//!
//! - A ray sensor (lidar) is taken as a continuum of rays over its fan's span (half an
//!   increment beyond the first and last beam): rays are cast at an angular step whose
//!   arc at max range is at most half a cell, so every cell in line of sight inside the
//!   span, within range, is reached. The discrete beam spacing is the lidar's artefact,
//!   not a limit of what it can see once it moves.
//! - A cone sensor (sonar, IR) reports only the nearest surface in its window, so an ideal
//!   cone sees its footprint: the cells whose centre lies in the window with a range up to
//!   the true nearest return plus the band (up to max range when nothing is in range).
//!   A wall that is never the nearest surface of any cone cannot be seen by that sensor
//!   and is not held against it.

use super::geom::{Cone, Vec2};
use super::simulate::{beam_geometry, SimLog};
use super::world::{Aabb, World};
use crate::cell::CellClass;
use crate::io::map_server::ClassGrid;
use crate::sensor::{BeamShape, Robot};
use crate::{Error, Result};

/// conegrid's sub-cell units per cell.
const SUB: f64 = 256.0;

/// The cell index of coordinate `v` (metres) as conegrid's quantizer computes it.
pub fn cell_of(v: f64, resolution: f64) -> i64 {
    let per_metre = SUB / resolution;
    ((v * per_metre).round() as i64) >> 8
}

/// `v` in continuous cell units whose integer parts are [`cell_of`]'s cells.
pub(super) fn cell_units(v: f64, resolution: f64) -> f64 {
    (v * (SUB / resolution) + 0.5) / SUB
}

/// The most cells a truth grid may have: 2^28 (16384 x 16384, 819 m square at 5 cm).
/// A world's extent comes from its file, so it is checked before anything is allocated.
pub const MAX_TRUTH_CELLS: u64 = 1 << 28;

/// A grid on conegrid's lattice covering `world`'s extent, every cell `fill`; an
/// [`Error::Config`] naming the extent when that is more than [`MAX_TRUTH_CELLS`] cells.
pub fn lattice_for(world: &World, resolution: f64, fill: CellClass) -> Result<ClassGrid> {
    lattice_over(world.name(), world.extent(), resolution, fill)
}

/// [`lattice_for`] over the extent `ext` of the world called `name` (a 3-D world's too).
pub fn lattice_over(name: &str, ext: Aabb, resolution: f64, fill: CellClass) -> Result<ClassGrid> {
    let (i0, j0) = (
        cell_of(ext.min.x, resolution),
        cell_of(ext.min.y, resolution),
    );
    let (i1, j1) = (
        cell_of(ext.max.x, resolution),
        cell_of(ext.max.y, resolution),
    );
    let w = (i1 - i0 + 1).max(1) as u64;
    let h = (j1 - j0 + 1).max(1) as u64;
    if w.saturating_mul(h) > MAX_TRUTH_CELLS {
        return Err(Error::Config(format!(
            "world {:?} spans x {} to {} m and y {} to {} m: a truth grid at {resolution} m per cell would be {w} x {h} cells, more than {MAX_TRUTH_CELLS}; give the world smaller [bounds] or a coarser --resolution",
            name,
            ext.min.x,
            ext.max.x,
            ext.min.y,
            ext.max.y
        )));
    }
    let (w, h) = (w as usize, h as usize);
    Ok(ClassGrid::new(
        resolution,
        (i0 as f64 * resolution, j0 as f64 * resolution),
        w,
        h,
        fill,
    ))
}

/// Helpers to address a lattice grid by absolute cell index.
pub(super) struct Lattice {
    pub(super) i0: i64,
    pub(super) j0: i64,
    pub(super) w: i64,
    pub(super) h: i64,
}

impl Lattice {
    pub(super) fn of(g: &ClassGrid) -> Lattice {
        let (i0, j0) = g.origin_cell().unwrap_or((0, 0));
        Lattice {
            i0,
            j0,
            w: g.width as i64,
            h: g.height as i64,
        }
    }
    /// The cells of `lo..=hi` (x, or with `axis` 1, y) that lie in the grid: shapes are
    /// visited only where they can mark a cell, however large they are.
    pub(super) fn clip(&self, axis: usize, lo: i64, hi: i64) -> std::ops::RangeInclusive<i64> {
        let (first, len) = if axis == 0 {
            (self.i0, self.w)
        } else {
            (self.j0, self.h)
        };
        lo.max(first)..=hi.min(first + len - 1)
    }

    /// Like [`Lattice::clip`] for cell boundaries in continuous cell units, with one
    /// boundary of slack each side: the pieces of a surface between kept boundaries are
    /// the same as with every boundary, inside the grid; outside it they merge, and a
    /// merged piece lies wholly outside, where nothing is marked.
    fn clip_boundaries(&self, axis: usize, lo: f64, hi: f64) -> (f64, f64) {
        let (first, len) = if axis == 0 {
            (self.i0, self.w)
        } else {
            (self.j0, self.h)
        };
        (lo.max((first - 1) as f64), hi.min((first + len + 1) as f64))
    }

    pub(super) fn index(&self, i: i64, j: i64) -> Option<usize> {
        let (x, y) = (i - self.i0, j - self.j0);
        (x >= 0 && y >= 0 && x < self.w && y < self.h).then(|| (y * self.w + x) as usize)
    }
}

/// The world's truth at `resolution` (see the module docs).
///
/// Every shape is visited only where it overlaps the grid (the world's extent), so a huge
/// circle or a box far outside the bounds costs no more than the grid; the grid's size is
/// bounded by [`MAX_TRUTH_CELLS`].
pub fn rasterize(world: &World, resolution: f64) -> Result<ClassGrid> {
    Ok(match world {
        World::Vector(v) => {
            let mut g = lattice_for(world, resolution, CellClass::Free)?;
            let lat = Lattice::of(&g);
            let mut mark = |i: i64, j: i64| {
                if let Some(k) = lat.index(i, j) {
                    g.cells[k] = CellClass::Occupied;
                }
            };
            // Solid interiors, by cell centre.
            let centre = |i: i64| (i as f64 + 0.5) * resolution;
            for b in &v.boxes {
                let c = b.corners();
                let lo = c
                    .iter()
                    .fold(Vec2::new(f64::INFINITY, f64::INFINITY), |a, p| {
                        Vec2::new(a.x.min(p.x), a.y.min(p.y))
                    });
                let hi = c
                    .iter()
                    .fold(Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| {
                        Vec2::new(a.x.max(p.x), a.y.max(p.y))
                    });
                for j in lat.clip(1, cell_of(lo.y, resolution), cell_of(hi.y, resolution)) {
                    for i in lat.clip(0, cell_of(lo.x, resolution), cell_of(hi.x, resolution)) {
                        if b.contains(Vec2::new(centre(i), centre(j))) {
                            mark(i, j);
                        }
                    }
                }
            }
            for c in &v.circles {
                let r = Vec2::new(c.radius, c.radius);
                let (lo, hi) = (c.center - r, c.center + r);
                for j in lat.clip(1, cell_of(lo.y, resolution), cell_of(hi.y, resolution)) {
                    for i in lat.clip(0, cell_of(lo.x, resolution), cell_of(hi.x, resolution)) {
                        if c.distance(Vec2::new(centre(i), centre(j))) <= 0.0 {
                            mark(i, j);
                        }
                    }
                }
            }
            // Surfaces: split each curve where it crosses a cell boundary and take the cell
            // of every piece's midpoint, so each cell a surface passes through is marked
            // exactly, including cells it only clips.
            let cell = |p: Vec2| (cell_of(p.x, resolution), cell_of(p.y, resolution));
            for s in &v.segments {
                let mut ts = vec![0.0, 1.0];
                for (axis, (a, b)) in [(s.a.x, s.b.x), (s.a.y, s.b.y)].into_iter().enumerate() {
                    let (ua, ub) = (cell_units(a, resolution), cell_units(b, resolution));
                    if ua == ub {
                        continue;
                    }
                    let (lo, hi) = (ua.min(ub), ua.max(ub));
                    let (first, hi) = lat.clip_boundaries(axis, lo.floor() + 1.0, hi);
                    let mut k = first;
                    while k <= hi {
                        ts.push((k - ua) / (ub - ua));
                        k += 1.0;
                    }
                }
                ts.sort_by(f64::total_cmp);
                let at = |t: f64| s.a + (s.b - s.a) * t;
                let (i, j) = cell(s.a);
                mark(i, j);
                let (i, j) = cell(s.b);
                mark(i, j);
                for w in ts.windows(2) {
                    let (i, j) = cell(at(0.5 * (w[0] + w[1])));
                    mark(i, j);
                }
            }
            for c in &v.circles {
                let mut angles = vec![0.0, std::f64::consts::TAU];
                for (centre_v, axis) in [(c.center.x, 0), (c.center.y, 1)] {
                    let (lo, hi) = lat.clip_boundaries(
                        axis,
                        cell_units(centre_v - c.radius, resolution).floor() + 1.0,
                        cell_units(centre_v + c.radius, resolution),
                    );
                    let mut k = lo;
                    while k <= hi {
                        // The metre coordinate of boundary k, back from cell units.
                        let v_k = (k * SUB - 0.5) * resolution / SUB;
                        let q = ((v_k - centre_v) / c.radius).clamp(-1.0, 1.0);
                        let base = if axis == 0 { q.acos() } else { q.asin() };
                        let pair = if axis == 0 {
                            [base, std::f64::consts::TAU - base]
                        } else {
                            [
                                base.rem_euclid(std::f64::consts::TAU),
                                std::f64::consts::PI - base,
                            ]
                        };
                        angles.extend(pair);
                        k += 1.0;
                    }
                }
                angles.sort_by(f64::total_cmp);
                for w in angles.windows(2) {
                    let a = 0.5 * (w[0] + w[1]);
                    let (i, j) = cell(c.center + Vec2::from_angle(a) * c.radius);
                    mark(i, j);
                }
            }
            g
        }
        World::Grid(gw) => {
            let src = &gw.grid;
            let mut g = lattice_for(world, resolution, CellClass::Unknown)?;
            let lat = Lattice::of(&g);
            let pr = src.resolution;
            for y in 0..lat.h {
                for x in 0..lat.w {
                    let (i, j) = (lat.i0 + x, lat.j0 + y);
                    // The cell square and the pixels it overlaps with positive area.
                    let (x0, x1) = (i as f64 * resolution, (i + 1) as f64 * resolution);
                    let (y0, y1) = (j as f64 * resolution, (j + 1) as f64 * resolution);
                    let px0 = ((x0 - src.origin.0) / pr).floor().max(0.0) as i64;
                    let px1 =
                        (((x1 - src.origin.0) / pr).ceil() as i64 - 1).min(src.width as i64 - 1);
                    let py0 = ((y0 - src.origin.1) / pr).floor().max(0.0) as i64;
                    let py1 =
                        (((y1 - src.origin.1) / pr).ceil() as i64 - 1).min(src.height as i64 - 1);
                    let mut class = CellClass::Unknown;
                    'scan: for py in py0..=py1 {
                        for px in px0..=px1 {
                            match src.get(px as usize, py as usize) {
                                CellClass::Occupied => {
                                    class = CellClass::Occupied;
                                    break 'scan;
                                }
                                CellClass::Free => class = CellClass::Free,
                                CellClass::Unknown => {}
                            }
                        }
                    }
                    g.cells[(y * lat.w + x) as usize] = class;
                }
            }
            g
        }
    })
}

/// Cells an ideal beam swept (could be seen free) and ended in (could be seen occupied).
pub(super) struct Seen {
    pub(super) lat: Lattice,
    pub(super) swept: Vec<bool>,
    pub(super) ended: Vec<bool>,
}

impl Seen {
    /// Nothing seen yet, on the lattice of `truth`.
    pub(super) fn over(truth: &ClassGrid) -> Seen {
        let n = truth.cells.len();
        Seen {
            lat: Lattice::of(truth),
            swept: vec![false; n],
            ended: vec![false; n],
        }
    }

    /// The truth restricted to what was seen: occupied cells some beam ended in, free
    /// cells some beam swept or ended in; the rest unknown.
    pub(super) fn restrict(&self, truth: &ClassGrid) -> ClassGrid {
        let mut out = truth.clone();
        for (k, c) in out.cells.iter_mut().enumerate() {
            *c = match truth.cells[k] {
                CellClass::Occupied if self.ended[k] => CellClass::Occupied,
                CellClass::Free if self.swept[k] || self.ended[k] => CellClass::Free,
                _ => CellClass::Unknown,
            };
        }
        out
    }

    pub(super) fn sweep(&mut self, i: i64, j: i64) {
        if let Some(k) = self.lat.index(i, j) {
            self.swept[k] = true;
        }
    }
    pub(super) fn end(&mut self, i: i64, j: i64) {
        if let Some(k) = self.lat.index(i, j) {
            self.ended[k] = true;
        }
    }

    /// Marks every cell the segment `a → b` passes through as swept (supercover walk in
    /// conegrid's cell units).
    pub(super) fn walk(&mut self, a: Vec2, b: Vec2, resolution: f64) {
        let (ax, ay) = (cell_units(a.x, resolution), cell_units(a.y, resolution));
        let (bx, by) = (cell_units(b.x, resolution), cell_units(b.y, resolution));
        let (mut i, mut j) = (ax.floor() as i64, ay.floor() as i64);
        let (ei, ej) = (bx.floor() as i64, by.floor() as i64);
        let (dx, dy) = (bx - ax, by - ay);
        let (si, sj) = (if dx > 0.0 { 1 } else { -1 }, if dy > 0.0 { 1 } else { -1 });
        let step_t = |d: f64| {
            if d == 0.0 {
                f64::INFINITY
            } else {
                1.0 / d.abs()
            }
        };
        let first = |o: f64, d: f64| {
            if d == 0.0 {
                f64::INFINITY
            } else if d > 0.0 {
                (o.floor() + 1.0 - o) / d
            } else {
                (o - o.floor()) / -d
            }
        };
        let (mut tx, mut ty) = (first(ax, dx), first(ay, dy));
        let (ddx, ddy) = (step_t(dx), step_t(dy));
        let mut left = (ei - i).abs() + (ej - j).abs();
        self.sweep(i, j);
        while left > 0 {
            if tx < ty && i != ei {
                i += si;
                tx += ddx;
            } else if j != ej {
                j += sj;
                ty += ddy;
            } else {
                i += si;
                tx += ddx;
            }
            left -= 1;
            self.sweep(i, j);
        }
    }
}

/// The truth restricted to what the sensors of `robot` could see along the poses of
/// `log` (see the module docs): seen cells keep their truth class, the rest are unknown.
pub fn observe(world: &World, robot: &Robot, log: &SimLog, truth: &ClassGrid) -> ClassGrid {
    let res = truth.resolution;
    let mut seen = Seen::over(truth);
    for scan in &log.scans {
        let sensor = &robot.sensors[scan.sensor];
        let beams = beam_geometry(sensor, &scan.pose, scan.ranges.len());
        match &sensor.shape {
            BeamShape::Ray => {
                if beams.is_empty() {
                    continue;
                }
                // The span of the fan, half an increment beyond each end.
                let inc = if beams.len() > 1 {
                    (beams[1].angle - beams[0].angle).abs()
                } else {
                    1f64.to_radians()
                };
                let first = beams[0].angle.min(beams[beams.len() - 1].angle) - inc / 2.0;
                let span = ((beams.len() - 1) as f64 * inc + inc).min(std::f64::consts::TAU);
                let step = (res / (2.0 * sensor.max_range)).min(inc);
                let count = ((span / step).ceil() as usize).clamp(1, 100_000);
                let origin = beams[0].origin;
                for k in 0..=count {
                    let dir = Vec2::from_angle(first + span * k as f64 / count as f64);
                    match world.cast_ray(origin, dir, sensor.max_range) {
                        Some(h) if h.dist < sensor.min_range => {}
                        Some(h) => {
                            seen.walk(origin, h.point, res);
                            seen.end(cell_of(h.point.x, res), cell_of(h.point.y, res));
                        }
                        None => seen.walk(origin, origin + dir * sensor.max_range, res),
                    }
                }
            }
            BeamShape::Cone { width, band, .. } => {
                let band = band.unwrap_or(res);
                for b in &beams {
                    let cone = Cone::new(b.origin, b.angle, width / 2.0);
                    let reach = match world.nearest_in_cone(&cone, sensor.max_range) {
                        Some(h) if h.dist < sensor.min_range => continue,
                        Some(h) => h.dist + band,
                        None => sensor.max_range,
                    };
                    let r = Vec2::new(reach, reach);
                    let (lo, hi) = (b.origin - r, b.origin + r);
                    for j in cell_of(lo.y, res)..=cell_of(hi.y, res) {
                        for i in cell_of(lo.x, res)..=cell_of(hi.x, res) {
                            let c = Vec2::new((i as f64 + 0.5) * res, (j as f64 + 0.5) * res);
                            let v = c - b.origin;
                            if v.norm2() <= reach * reach && cone.contains_dir(v) {
                                seen.sweep(i, j);
                                seen.end(i, j);
                            }
                        }
                    }
                }
            }
        }
    }
    seen.restrict(truth)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::noise::NoiseSpec;
    use crate::sim::path::PathSpec;
    use crate::sim::world::VectorWorld;

    fn world(toml: &str) -> World {
        World::Vector(VectorWorld::from_toml_str(toml, "t").unwrap())
    }

    fn occupied(g: &ClassGrid) -> Vec<(i64, i64)> {
        let (i0, j0) = g.origin_cell().unwrap();
        let mut v = Vec::new();
        for j in 0..g.height {
            for i in 0..g.width {
                if g.get(i, j) == CellClass::Occupied {
                    v.push((i0 + i as i64, j0 + j as i64));
                }
            }
        }
        v
    }

    /// A circle of radius 1e9 m or a box far outside the bounds used to be rasterized over
    /// its own bounding box (hours); now only where it meets the world's bounds.
    #[test]
    fn huge_or_far_shapes_cost_only_the_grid() {
        let w = world(
            "[bounds]\nmin = [0.0, 0.0]\nmax = [4.0, 4.0]\n\
             [[circle]]\ncenter = [2.0, 2.0]\nradius = 1e9\n\
             [[box]]\ncenter = [1e9, 1e9]\nsize = [1e8, 1e8]\n\
             [[segment]]\nfrom = [-1e9, 1.0]\nto = [1e9, 1.0]\n",
        );
        let g = rasterize(&w, 0.05).unwrap();
        // The circle's inside covers the whole grid.
        assert_eq!(occupied(&g).len(), g.width * g.height);
        // Without bounds the extent is the shapes' own: refused before it is allocated.
        let unbounded = world("[[circle]]\ncenter = [0.0, 0.0]\nradius = 1e9\n");
        let err = rasterize(&unbounded, 0.05).unwrap_err().to_string();
        assert!(
            err.contains("more than 268435456") && err.contains("[bounds]"),
            "{err}"
        );
    }

    #[test]
    fn walls_on_grid_lines_take_conegrids_cell() {
        // A wall along x = 2.0 at 5 cm: conegrid puts a beam ending at x = 2.0 into
        // column 40 from either side, and so does the truth. Only that column.
        let g = rasterize(
            &world("[[segment]]\nfrom = [2.0, 0.0]\nto = [2.0, 1.0]\n"),
            0.05,
        )
        .unwrap();
        let cells = occupied(&g);
        assert!(cells.iter().all(|&(i, _)| i == 40), "{cells:?}");
        assert_eq!(cells.len(), 21);
        assert_eq!(cell_of(2.0, 0.05), 40);
        assert_eq!(cell_of(0.15, 0.05), 3); // 0.15 / 0.05 is 2.9999999999999996 in f64
    }

    #[test]
    fn a_diagonal_wall_marks_every_cell_it_crosses() {
        let g = rasterize(
            &world("[[segment]]\nfrom = [0.01, 0.02]\nto = [0.93, 0.41]\n"),
            0.1,
        )
        .unwrap();
        let cells = occupied(&g);
        // Each cell it crosses, 4-connected: |Δi| + |Δj| + 1 cells.
        let (a, b) = ((0, 0), (cell_of(0.93, 0.1), cell_of(0.41, 0.1)));
        assert_eq!(
            cells.len() as i64,
            (b.0 - a.0) + (b.1 - a.1) + 1,
            "{cells:?}"
        );
    }

    #[test]
    fn lidar_cannot_see_behind_a_box() {
        let w = world(
            "[bounds]\nmin = [0, 0]\nmax = [6, 4]\n[[box]]\nmin = [3.0, 1.5]\nmax = [3.5, 2.5]\n",
        );
        let robot = Robot::from_toml_str(
            "[[sensor]]\nname='l'\nkind='ray'\nfan={start_deg=-180, increment_deg=1, count=360}\nmax_range=30\n",
        )
        .unwrap();
        let path = PathSpec::waypoints(vec![Vec2::new(1.0, 2.0)]);
        let log = crate::sim::simulate(&w, &robot, &path, &NoiseSpec::none(), 1).unwrap();
        let truth = rasterize(&w, 0.05).unwrap();
        let seen = observe(&w, &robot, &log, &truth);
        let at = |x: f64, y: f64| {
            let (i0, j0) = seen.origin_cell().unwrap();
            seen.get(
                (cell_of(x, 0.05) - i0) as usize,
                (cell_of(y, 0.05) - j0) as usize,
            )
        };
        // The west wall and the box's west face are seen; the east wall behind the box
        // is not, nor the box's inside, nor free space in its shadow.
        assert_eq!(at(0.0, 2.0), CellClass::Occupied);
        assert_eq!(at(3.0, 2.0), CellClass::Occupied);
        assert_eq!(at(6.0, 2.0), CellClass::Unknown);
        assert_eq!(at(3.25, 2.0), CellClass::Unknown);
        assert_eq!(at(4.5, 2.0), CellClass::Unknown);
        assert_eq!(at(4.5, 0.5), CellClass::Free);
        assert_eq!(at(6.0, 0.5), CellClass::Occupied);
    }
}
