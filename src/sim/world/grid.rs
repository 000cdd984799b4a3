//! Image worlds: a map_server map's occupied pixels as obstacles. Rays walk the pixel
//! grid; cones search the occupied region's boundary, turned once into axis-aligned
//! segments and bucketed; the clearance comes from an exact Euclidean distance transform.

use super::Aabb;
use crate::cell::CellClass;
use crate::io::map_server::{self, ClassGrid};
use crate::sim::geom::{Cone, Hit, Segment, Vec2};
use crate::Result;
use std::path::Path;

/// An occupancy image as a world.
#[derive(Clone, Debug)]
pub struct GridWorld {
    /// The map's YAML file stem.
    pub name: String,
    /// The image's classes (row 0 at the lowest y).
    pub grid: ClassGrid,
    /// The occupied region's boundary as maximal axis-aligned segments.
    boundary: Vec<Segment>,
    /// A bucket grid over `boundary` for cone queries.
    buckets: Buckets,
    /// Distance (metres) from each pixel centre to the nearest pixel centre that is not
    /// free (occupied or unknown), or outside the image.
    clearance: Vec<f32>,
}

/// A uniform bucket grid over segments, for queries over a bounding box.
#[derive(Clone, Debug, Default)]
struct Buckets {
    origin: Vec2,
    size: f64,
    nx: usize,
    ny: usize,
    cells: Vec<Vec<u32>>,
}

impl Buckets {
    fn new(segments: &[Segment], lo: Vec2, hi: Vec2, size: f64) -> Buckets {
        let nx = (((hi.x - lo.x) / size).ceil() as usize).max(1);
        let ny = (((hi.y - lo.y) / size).ceil() as usize).max(1);
        let mut b = Buckets {
            origin: lo,
            size,
            nx,
            ny,
            cells: vec![Vec::new(); nx * ny],
        };
        for (k, s) in segments.iter().enumerate() {
            let (i0, j0) = b.index(Vec2::new(s.a.x.min(s.b.x), s.a.y.min(s.b.y)));
            let (i1, j1) = b.index(Vec2::new(s.a.x.max(s.b.x), s.a.y.max(s.b.y)));
            for j in j0..=j1 {
                for i in i0..=i1 {
                    b.cells[j * nx + i].push(k as u32);
                }
            }
        }
        b
    }

    fn index(&self, p: Vec2) -> (usize, usize) {
        let i = ((p.x - self.origin.x) / self.size)
            .floor()
            .clamp(0.0, (self.nx - 1) as f64) as usize;
        let j = ((p.y - self.origin.y) / self.size)
            .floor()
            .clamp(0.0, (self.ny - 1) as f64) as usize;
        (i, j)
    }

    /// Segment indices in the buckets overlapping the box, each once.
    fn query(&self, lo: Vec2, hi: Vec2) -> Vec<u32> {
        let (i0, j0) = self.index(lo);
        let (i1, j1) = self.index(hi);
        let mut out = Vec::new();
        for j in j0..=j1 {
            for i in i0..=i1 {
                out.extend_from_slice(&self.cells[j * self.nx + i]);
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

/// Exact 1D squared Euclidean distance transform (Felzenszwalb & Huttenlocher) of `f`,
/// in place; `f[i]` is 0 at sites and a large value elsewhere.
fn edt_1d(f: &mut [f64], v: &mut [usize], z: &mut [f64], d: &mut [f64]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s =
                ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the new parabola wins everywhere.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, out) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *out = (q as f64 - p as f64).powi(2) + f[p];
    }
    f.copy_from_slice(&d[..n]);
}

impl GridWorld {
    /// Reads a map_server map as a world.
    pub fn load(yaml: &Path) -> Result<GridWorld> {
        let grid = map_server::read_map(yaml)?;
        let name = yaml
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Ok(GridWorld::from_grid(grid, &name))
    }

    /// A world from a class grid.
    pub fn from_grid(grid: ClassGrid, name: &str) -> GridWorld {
        let boundary = boundary_segments(&grid);
        let lo = Vec2::new(grid.origin.0, grid.origin.1);
        let hi = lo + Vec2::new(grid.width as f64, grid.height as f64) * grid.resolution;
        let buckets = Buckets::new(&boundary, lo, hi, (32.0 * grid.resolution).max(0.5));
        let clearance = clearance_field(&grid);
        GridWorld {
            name: name.to_string(),
            grid,
            boundary,
            buckets,
            clearance,
        }
    }

    fn occupied(&self, i: i64, j: i64) -> bool {
        occupied(&self.grid, i, j)
    }

    /// The boundary segments of the occupied region.
    pub fn boundary(&self) -> &[Segment] {
        &self.boundary
    }

    /// Exact ray cast by grid traversal; see [`super`] for the closed-square rule.
    pub fn cast_ray(&self, origin: Vec2, dir: Vec2, max_range: f64) -> Option<Hit> {
        let res = self.grid.resolution;
        let (w, h) = (self.grid.width as f64, self.grid.height as f64);
        // Pixel coordinates; t below is in pixels along the unit direction.
        let p = Vec2::new(
            (origin.x - self.grid.origin.0) / res,
            (origin.y - self.grid.origin.1) / res,
        );
        let t_limit = max_range / res;
        // Clip the ray to the image rectangle (slabs).
        let (mut t0, mut t1) = (0.0f64, t_limit);
        for (o, d, hi) in [(p.x, dir.x, w), (p.y, dir.y, h)] {
            if d == 0.0 {
                if o < 0.0 || o > hi {
                    return None;
                }
            } else {
                let (a, b) = ((0.0 - o) / d, (hi - o) / d);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        if t0 > t1 {
            return None;
        }
        let q = p + dir * t0;
        let mut ix = (q.x.floor() as i64).clamp(0, self.grid.width as i64 - 1);
        let mut iy = (q.y.floor() as i64).clamp(0, self.grid.height as i64 - 1);
        let sx: i64 = if dir.x > 0.0 { 1 } else { -1 };
        let sy: i64 = if dir.y > 0.0 { 1 } else { -1 };
        // A ray exactly along a grid line touches the pixels on both sides of it.
        let twin_x = (dir.x == 0.0 && q.x == q.x.floor() && q.x > 0.0).then_some(());
        let twin_y = (dir.y == 0.0 && q.y == q.y.floor() && q.y > 0.0).then_some(());
        let occ = |i: i64, j: i64| {
            self.occupied(i, j)
                || (twin_x.is_some() && self.occupied(i - 1, j))
                || (twin_y.is_some() && self.occupied(i, j - 1))
        };
        let hit_at = |t: f64, normal: Vec2| {
            let point = origin + dir * (t * res);
            Some(Hit {
                dist: t * res,
                point,
                normal,
            })
        };
        // A start on a boundary of an occupied pixel touches it.
        // Only a positive direction leaves a touched pixel behind: `floor` already put the
        // start in the pixel ahead, and for a negative direction the pixel ahead is
        // entered at t = 0 by the first step below.
        let on_x_edge = q.x == q.x.floor() && dir.x > 0.0;
        let on_y_edge = q.y == q.y.floor() && dir.y > 0.0;
        let (back_x, back_y) = (ix - 1, iy - 1);
        let entry_normal = if t0 > 0.0 {
            // Entered through the image's edge: the face crossed is the one whose slab
            // set t0.
            let tx = if dir.x != 0.0 {
                ((if dir.x > 0.0 { 0.0 } else { w }) - p.x) / dir.x
            } else {
                f64::NEG_INFINITY
            };
            if tx >= t0 {
                Vec2::new(-sx as f64, 0.0)
            } else {
                Vec2::new(0.0, -sy as f64)
            }
        } else {
            -dir
        };
        if occ(ix, iy) {
            return hit_at(t0, entry_normal);
        }
        if (on_x_edge && occ(back_x, iy))
            || (on_y_edge && occ(ix, back_y))
            || (on_x_edge && on_y_edge && occ(back_x, back_y))
        {
            return hit_at(t0, -dir);
        }
        let next = |i: i64, s: i64, o: f64, d: f64| -> f64 {
            if d == 0.0 {
                f64::INFINITY
            } else {
                let boundary = if s > 0 { (i + 1) as f64 } else { i as f64 };
                (boundary - o) / d
            }
        };
        loop {
            let tx = next(ix, sx, p.x, dir.x);
            let ty = next(iy, sy, p.y, dir.y);
            let t = tx.min(ty);
            if t > t1 {
                return None;
            }
            if tx < ty {
                ix += sx;
                if occ(ix, iy) {
                    return hit_at(t, Vec2::new(-sx as f64, 0.0));
                }
            } else if ty < tx {
                iy += sy;
                if occ(ix, iy) {
                    return hit_at(t, Vec2::new(0.0, -sy as f64));
                }
            } else {
                // Through a corner: the point touches the three pixels ahead.
                if occ(ix + sx, iy) {
                    return hit_at(t, Vec2::new(-sx as f64, 0.0));
                }
                if occ(ix, iy + sy) {
                    return hit_at(t, Vec2::new(0.0, -sy as f64));
                }
                ix += sx;
                iy += sy;
                if occ(ix, iy) {
                    return hit_at(t, -dir);
                }
            }
        }
    }

    /// Exact nearest occupied point within a cone, over the boundary segments.
    pub fn nearest_in_cone(&self, cone: &Cone, max_range: f64) -> Option<Hit> {
        // The sector's bounding box: apex, the two edge ends, and the circle's extreme
        // points that lie inside the window.
        let mut lo = cone.apex;
        let mut hi = cone.apex;
        let mut add = |v: Vec2| {
            let p = cone.apex + v * max_range;
            lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
        };
        add(cone.left);
        add(cone.right);
        for v in [
            Vec2::new(1.0, 0.0),
            Vec2::new(0.0, 1.0),
            Vec2::new(-1.0, 0.0),
            Vec2::new(0.0, -1.0),
        ] {
            if cone.contains_dir(v) {
                add(v);
            }
        }
        // Inside an occupied pixel: touching.
        let res = self.grid.resolution;
        let i = ((cone.apex.x - self.grid.origin.0) / res).floor() as i64;
        let j = ((cone.apex.y - self.grid.origin.1) / res).floor() as i64;
        if self.occupied(i, j) {
            return Some(Hit {
                dist: 0.0,
                point: cone.apex,
                normal: -cone.axis,
            });
        }
        let mut best = None;
        for k in self.buckets.query(lo, hi) {
            best = Hit::closer(best, self.boundary[k as usize].nearest_in_cone(cone));
        }
        best
    }

    /// The rectangle the image covers.
    pub fn extent(&self) -> Aabb {
        let g = &self.grid;
        Aabb {
            min: Vec2::new(g.origin.0, g.origin.1),
            max: Vec2::new(
                g.origin.0 + g.width as f64 * g.resolution,
                g.origin.1 + g.height as f64 * g.resolution,
            ),
        }
    }

    /// See [`super::World::clearance`].
    pub(super) fn clearance_at(&self, p: Vec2) -> f64 {
        let res = self.grid.resolution;
        let i = ((p.x - self.grid.origin.0) / res).floor();
        let j = ((p.y - self.grid.origin.1) / res).floor();
        if i < 0.0 || j < 0.0 || i >= self.grid.width as f64 || j >= self.grid.height as f64 {
            return -1.0;
        }
        // Between pixel centres, minus half a pixel so a point anywhere in the pixel is
        // at least this far from the nearest non-free pixel's square.
        self.clearance[j as usize * self.grid.width + i as usize] as f64 - res
    }

    /// See [`super::World::smooth_normal`].
    pub(super) fn smooth_normal(&self, hit: &Hit) -> Vec2 {
        let res = self.grid.resolution;
        let px = (hit.point.x - self.grid.origin.0) / res;
        let py = (hit.point.y - self.grid.origin.1) / res;
        let mut sum = Vec2::default();
        let r = 2.5f64;
        for j in (py - r).floor() as i64..=(py + r).ceil() as i64 {
            for i in (px - r).floor() as i64..=(px + r).ceil() as i64 {
                if !self.occupied(i, j) {
                    continue;
                }
                let v = Vec2::new(px - (i as f64 + 0.5), py - (j as f64 + 0.5));
                let d = v.norm();
                if d > 0.0 && d <= r {
                    sum = sum + v * (1.0 / d);
                }
            }
        }
        match sum.unit() {
            Some(n) if n.dot(hit.normal) > 0.0 => n,
            _ => hit.normal,
        }
    }
}

/// Whether pixel `(i, j)` is occupied; outside the image nothing is.
fn occupied(g: &ClassGrid, i: i64, j: i64) -> bool {
    i >= 0
        && j >= 0
        && (i as usize) < g.width
        && (j as usize) < g.height
        && g.get(i as usize, j as usize) == CellClass::Occupied
}

/// The edges between occupied and non-occupied pixels (outside the image counts as
/// non-occupied), merged into maximal straight runs, in metres.
fn boundary_segments(g: &ClassGrid) -> Vec<Segment> {
    let occ = |i: i64, j: i64| occupied(g, i, j);
    let res = g.resolution;
    let at = |x: i64, y: i64| Vec2::new(g.origin.0 + x as f64 * res, g.origin.1 + y as f64 * res);
    let mut out = Vec::new();
    let (w, h) = (g.width as i64, g.height as i64);
    // Horizontal edges at y = j, between rows j-1 and j.
    for j in 0..=h {
        for_each_run(
            w,
            |i| occ(i, j - 1) != occ(i, j),
            |s, e| out.push(Segment::new(at(s, j), at(e, j))),
        );
    }
    // Vertical edges at x = i, between columns i-1 and i.
    for i in 0..=w {
        for_each_run(
            h,
            |j| occ(i - 1, j) != occ(i, j),
            |s, e| out.push(Segment::new(at(i, s), at(i, e))),
        );
    }
    out
}

/// Calls `emit(start, end)` for every maximal run `start..end` of consecutive `k` in
/// `0..n` for which `inside(k)` holds, in increasing order.
fn for_each_run(n: i64, inside: impl Fn(i64) -> bool, mut emit: impl FnMut(i64, i64)) {
    let mut run = None;
    for k in 0..=n {
        match (k < n && inside(k), run) {
            (true, None) => run = Some(k),
            (false, Some(s)) => {
                emit(s, k);
                run = None;
            }
            _ => {}
        }
    }
}

/// Distance in metres from each pixel centre to the nearest non-free pixel centre (the
/// image's outside counts as non-free), by an exact two-pass Euclidean distance transform.
fn clearance_field(g: &ClassGrid) -> Vec<f32> {
    // Pad by one pixel of non-free on every side, so the image edge is an obstacle.
    let (w, h) = (g.width + 2, g.height + 2);
    let big = ((w * w + h * h) as f64) * 4.0;
    let mut f = vec![big; w * h];
    for j in 0..h {
        for i in 0..w {
            let inside = i > 0 && j > 0 && i <= g.width && j <= g.height;
            if !inside || g.get(i - 1, j - 1) != CellClass::Free {
                f[j * w + i] = 0.0;
            }
        }
    }
    let n = w.max(h);
    let (mut v, mut z, mut d) = (vec![0usize; n], vec![0.0f64; n + 1], vec![0.0f64; n]);
    let mut col = vec![0.0f64; h];
    for i in 0..w {
        for j in 0..h {
            col[j] = f[j * w + i];
        }
        edt_1d(&mut col, &mut v, &mut z, &mut d);
        for j in 0..h {
            f[j * w + i] = col[j];
        }
    }
    for row in f.chunks_exact_mut(w) {
        edt_1d(row, &mut v, &mut z, &mut d);
    }
    let mut out = vec![0.0f32; g.width * g.height];
    for j in 0..g.height {
        for i in 0..g.width {
            out[j * g.width + i] = (f[(j + 1) * w + i + 1].sqrt() * g.resolution) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edt_matches_brute_force() {
        let mut g = ClassGrid::new(1.0, (0.0, 0.0), 9, 7, CellClass::Free);
        g.set(3, 2, CellClass::Occupied);
        g.set(6, 5, CellClass::Unknown);
        let c = clearance_field(&g);
        for j in 0..7i64 {
            for i in 0..9i64 {
                let mut best = f64::INFINITY;
                for jj in -1..=7i64 {
                    for ii in -1..=9i64 {
                        let inside = (0..9).contains(&ii) && (0..7).contains(&jj);
                        if !inside || g.get(ii as usize, jj as usize) != CellClass::Free {
                            best = best.min((((ii - i).pow(2) + (jj - j).pow(2)) as f64).sqrt());
                        }
                    }
                }
                assert!(
                    (c[(j * 9 + i) as usize] as f64 - best).abs() < 1e-5,
                    "{i},{j}"
                );
            }
        }
    }
}
