//! Which cells one beam marks, with what evidence: the rule of both backends. The GPU's
//! `shaders/fuse.wgsl` (CPU twin [`crate::cpu::fuse`]) walks the same cells in the
//! planner's work items (a ray's runs from the walk's state, [`WalkStart`]; a cone's cells
//! by [`mark_cone_cell`] and `cone_cell` of `shaders/common.wgsl`). Every decision is
//! integer: the ray walk compares products of sub-cell distances,
//! the cone test uses the integer CORDIC of [`crate::fixed::cordic`]. A [`Marker`]
//! receives `(cell, occupied, evidence)`; fusion is its business.

use crate::fixed::{cordic, weigh, SUBCELL_BITS, SUBCELL_ONE};
use crate::quantize::{QuantBeam, RasterTables};
use crate::sensor::WEIGHT_BINS;

/// Receives the cells a beam marks. A cell is addressed through the marker's own
/// [`Marker::Cursor`], so the hot CPU path can walk a ray by adding a precomputed index
/// step instead of recomputing an address per cell; plain closures address cells by
/// `(x, y)`.
pub trait Marker {
    /// A cell position in the marker's addressing.
    type Cursor: Copy;
    /// The cursor of cell `(cx, cy)`.
    fn cursor(&self, cx: i32, cy: i32) -> Self::Cursor;
    /// The cursor one cell over: `step_x` along x if `go_x`, else `step_y` along y.
    fn step(&self, at: Self::Cursor, go_x: bool, step_x: i32, step_y: i32) -> Self::Cursor;
    /// Marks the cell at a cursor.
    fn mark_at(&mut self, at: Self::Cursor, occupied: bool, evidence: i32);

    /// Marks cell `(cx, cy)`.
    #[inline(always)]
    fn mark(&mut self, cx: i32, cy: i32, occupied: bool, evidence: i32) {
        let at = self.cursor(cx, cy);
        self.mark_at(at, occupied, evidence);
    }
}

impl<F: FnMut(i32, i32, bool, i32)> Marker for F {
    type Cursor = (i32, i32);
    #[inline(always)]
    fn cursor(&self, cx: i32, cy: i32) -> (i32, i32) {
        (cx, cy)
    }
    #[inline(always)]
    fn step(&self, at: (i32, i32), go_x: bool, step_x: i32, step_y: i32) -> (i32, i32) {
        if go_x {
            (at.0 + step_x, at.1)
        } else {
            (at.0, at.1 + step_y)
        }
    }
    #[inline(always)]
    fn mark_at(&mut self, at: (i32, i32), occupied: bool, evidence: i32) {
        self(at.0, at.1, occupied, evidence)
    }
}

/// Marks every cell of one beam.
#[inline]
pub fn mark_beam(beam: &QuantBeam, tables: &RasterTables, emit: &mut impl Marker) {
    if beam.is_cone() {
        mark_cone(beam, tables, emit);
    } else {
        mark_ray(beam, tables, emit);
    }
}

/// Supercover walk (Amanatides–Woo) from the origin's cell to the end cell in exact
/// integer arithmetic. `d` is `t_x − t_y` scaled by `|dx|·|dy|` (sub-cells): its sign
/// says which cell boundary the segment crosses next; on a tie the walk steps in y, as
/// OctoMap's does. Cells before the end cell are free; the end cell is occupied for a hit
/// and untouched for a no-return.
///
/// The walk takes exactly `|Δcx| + |Δcy|` steps. Every crossing before the end point is
/// decided by `d` alone; only the last step can meet a crossing the segment does not make
/// (a boundary exactly at its end point), and the last step lands on the end cell, which
/// is known. So no step needs a per-axis count.
#[inline]
pub fn mark_ray(beam: &QuantBeam, tables: &RasterTables, emit: &mut impl Marker) {
    let cx = beam.origin_x >> SUBCELL_BITS;
    let cy = beam.origin_y >> SUBCELL_BITS;
    let ex = beam.end_x >> SUBCELL_BITS;
    let ey = beam.end_y >> SUBCELL_BITS;
    let WalkStart {
        step_x,
        step_y,
        mut d,
        d_step_x,
        d_step_y,
    } = WalkStart::of(beam);
    let steps = (ex - cx).abs() + (ey - cy).abs();
    let mut at = emit.cursor(cx, cy);
    for _ in 0..steps {
        emit.mark_at(at, false, beam.miss);
        // Branch-free step (a `select` in the shader): which way the walk goes is data,
        // and a mispredicted branch per cell would cost more than the arithmetic.
        let go_x = d < 0;
        at = emit.step(at, go_x, step_x, step_y);
        d += if go_x { d_step_x } else { -d_step_y };
    }
    if beam.is_hit() {
        emit.mark(ex, ey, true, beam.hit);
        mark_spread(ex, ey, beam.hit, tables, emit);
    }
}

/// The start of a ray's walk ([`mark_ray`]): its directions, the decision variable in
/// the origin cell and its changes per step in x and in y (wrapping, as the shaders'
/// `i32`). Also where the binned planner steps a run's moves from.
#[derive(Clone, Copy, Debug)]
pub(crate) struct WalkStart {
    pub step_x: i32,
    pub step_y: i32,
    pub d: i32,
    pub d_step_x: i32,
    pub d_step_y: i32,
}

impl WalkStart {
    #[inline]
    pub(crate) fn of(beam: &QuantBeam) -> WalkStart {
        let dx = beam.end_x.wrapping_sub(beam.origin_x);
        let dy = beam.end_y.wrapping_sub(beam.origin_y);
        let adx = dx.wrapping_abs();
        let ady = dy.wrapping_abs();
        let frac_x = beam.origin_x & (SUBCELL_ONE - 1);
        let frac_y = beam.origin_y & (SUBCELL_ONE - 1);
        let to_x = if dx > 0 { SUBCELL_ONE - frac_x } else { frac_x };
        // A ray with no y extent never crosses a row; `to_y = SUBCELL_ONE` keeps `d < 0`
        // for the whole walk even when the origin lies on a row boundary.
        let to_y = if dy > 0 {
            SUBCELL_ONE - frac_y
        } else if dy == 0 {
            SUBCELL_ONE
        } else {
            frac_y
        };
        WalkStart {
            step_x: if dx > 0 { 1 } else { -1 },
            step_y: if dy > 0 { 1 } else { -1 },
            d: to_x.wrapping_mul(ady).wrapping_sub(to_y.wrapping_mul(adx)),
            d_step_x: SUBCELL_ONE.wrapping_mul(ady),
            d_step_y: SUBCELL_ONE.wrapping_mul(adx),
        }
    }
}

/// The cone of Tab. 3 of "Concurrent mapping and localization based on potential fields":
/// every cell of the bounding box whose centre lies within ±half_width of the axis is free
/// when its range is at most `free_limit` and occupied when it lies in the band below
/// `occ_limit`; evidence is scaled by the angular weight.
#[inline]
pub fn mark_cone(beam: &QuantBeam, tables: &RasterTables, emit: &mut impl Marker) {
    for cy in beam.min_y..=beam.max_y {
        for cx in beam.min_x..=beam.max_x {
            mark_cone_cell(beam, cx, cy, tables, emit);
        }
    }
}

/// [`mark_cone`]'s rule for one cell `(cx, cy)` of the cone's box; the GPU's twin
/// (`cpu::fuse`) walks the box by rows of one block and applies the same rule.
#[inline(always)]
pub(crate) fn mark_cone_cell(
    beam: &QuantBeam,
    cx: i32,
    cy: i32,
    tables: &RasterTables,
    emit: &mut impl Marker,
) {
    let vx = (cx << SUBCELL_BITS) + SUBCELL_ONE / 2 - beam.origin_x;
    let vy = (cy << SUBCELL_BITS) + SUBCELL_ONE / 2 - beam.origin_y;
    let mut off: u32 = 0;
    let mut range: i32 = 0;
    if vx != 0 || vy != 0 {
        let (bearing, magnitude) = cordic(vx, vy);
        off = (bearing.wrapping_sub(beam.axis) as i32).unsigned_abs();
        range = magnitude;
    }
    if off > beam.half_width {
        return;
    }
    let bin = (off / beam.bin_width).min(WEIGHT_BINS as u32 - 1);
    let weight = tables.weights[(beam.weights + bin) as usize];
    if range <= beam.free_limit {
        emit.mark(cx, cy, false, weigh(beam.miss, weight));
    } else if range < beam.occ_limit {
        let evidence = weigh(beam.hit, weight);
        emit.mark(cx, cy, true, evidence);
        mark_spread(cx, cy, evidence, tables, emit);
    }
}

/// Neighbour spread of hit evidence (eq. 1 of "An occupancy grid based SLAM method"): the
/// cells around an occupied cell get occupied evidence scaled by the spread table.
#[inline]
pub fn mark_spread(cx: i32, cy: i32, evidence: i32, tables: &RasterTables, emit: &mut impl Marker) {
    let r = tables.spread_radius;
    if r == 0 {
        return;
    }
    let side = 2 * r + 1;
    for oy in -r..=r {
        for ox in -r..=r {
            let weight = tables.spread[((oy + r) * side + (ox + r)) as usize];
            if weight > 0 {
                emit.mark(cx + ox, cy + oy, true, weigh(evidence, weight));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quantize::BEAM_HIT;
    use bytemuck::Zeroable;

    fn tables() -> RasterTables {
        RasterTables {
            weights: vec![256; WEIGHT_BINS],
            spread_radius: 0,
            spread: vec![0],
        }
    }

    fn ray(ox: i32, oy: i32, ex: i32, ey: i32, hit: bool) -> QuantBeam {
        QuantBeam {
            origin_x: ox,
            origin_y: oy,
            end_x: ex,
            end_y: ey,
            flags: if hit { BEAM_HIT } else { 0 },
            hit: 10,
            miss: -5,
            ..QuantBeam::zeroed()
        }
    }

    fn cells(b: &QuantBeam) -> Vec<(i32, i32, bool)> {
        let mut v = Vec::new();
        mark_ray(b, &tables(), &mut |x, y, o, _| v.push((x, y, o)));
        v
    }

    #[test]
    fn axis_aligned_ray() {
        // From the centre of cell (0,0) to the centre of (3,0).
        let b = ray(128, 128, 3 * 256 + 128, 128, true);
        assert_eq!(
            cells(&b),
            vec![(0, 0, false), (1, 0, false), (2, 0, false), (3, 0, true)]
        );
    }

    #[test]
    fn no_return_leaves_end_cell_alone() {
        let b = ray(128, 128, 3 * 256 + 128, 128, false);
        assert_eq!(cells(&b), vec![(0, 0, false), (1, 0, false), (2, 0, false)]);
    }

    #[test]
    fn diagonal_through_corners_steps_y_first() {
        // Exactly through cell corners: (0.5,0.5) -> (2.5,2.5) passes the corners (1,1), (2,2).
        let b = ray(128, 128, 2 * 256 + 128, 2 * 256 + 128, true);
        assert_eq!(
            cells(&b),
            vec![
                (0, 0, false),
                (0, 1, false),
                (1, 1, false),
                (1, 2, false),
                (2, 2, true)
            ]
        );
    }

    #[test]
    fn negative_direction_and_negative_cells() {
        // From (0.5, 0.5) to (-2.25, -0.75): crosses into negative cells.
        let b = ray(128, 128, -2 * 256 - 64, -192, true);
        let c = cells(&b);
        assert_eq!(c.first(), Some(&(0, 0, false)));
        assert_eq!(c.last(), Some(&(-3, -1, true)));
        // 4-connected: each step changes exactly one coordinate by one.
        for w in c.windows(2) {
            assert_eq!((w[0].0 - w[1].0).abs() + (w[0].1 - w[1].1).abs(), 1);
        }
        assert_eq!(c.len(), 3 + 1 + 1);
    }

    #[test]
    fn same_cell_hit_marks_only_the_hit() {
        let b = ray(10, 10, 200, 250, true);
        assert_eq!(cells(&b), vec![(0, 0, true)]);
    }

    /// The walk as first written, with a remaining-step count per axis: an independent
    /// statement of the same rule, to hold the count-free walk to.
    fn guarded_walk(b: &QuantBeam) -> Vec<(i32, i32, bool)> {
        let (mut cx, mut cy) = (b.origin_x >> 8, b.origin_y >> 8);
        let (ex, ey) = (b.end_x >> 8, b.end_y >> 8);
        let (dx, dy) = (b.end_x - b.origin_x, b.end_y - b.origin_y);
        let (sx, sy) = (if dx > 0 { 1 } else { -1 }, if dy > 0 { 1 } else { -1 });
        let to_x = if dx > 0 {
            256 - (b.origin_x & 255)
        } else {
            b.origin_x & 255
        };
        let to_y = if dy > 0 {
            256 - (b.origin_y & 255)
        } else {
            b.origin_y & 255
        };
        let mut d = to_x as i64 * dy.abs() as i64 - to_y as i64 * dx.abs() as i64;
        let (mut lx, mut ly) = ((ex - cx).abs(), (ey - cy).abs());
        let mut out = Vec::new();
        while lx + ly > 0 {
            out.push((cx, cy, false));
            if lx > 0 && (ly == 0 || d < 0) {
                cx += sx;
                d += 256 * dy.abs() as i64;
                lx -= 1;
            } else {
                cy += sy;
                d -= 256 * dx.abs() as i64;
                ly -= 1;
            }
        }
        if b.is_hit() {
            out.push((cx, cy, true));
        }
        out
    }

    #[test]
    fn count_free_walk_equals_the_guarded_walk() {
        let mut seed = 99u64;
        let mut rnd = |m: i32| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as i32).rem_euclid(2 * m) - m
        };
        for i in 0..20000 {
            // Snap some coordinates to cell boundaries and corners, where the last step
            // and axis-parallel rays are decided.
            let mut c = [rnd(3000), rnd(3000), rnd(3000), rnd(3000)];
            for (k, v) in c.iter_mut().enumerate() {
                if (i >> k) & 3 == 0 {
                    *v &= !255;
                }
            }
            if i % 7 == 0 {
                c[3] = c[1];
            }
            if i % 11 == 0 {
                c[2] = c[0];
            }
            let b = ray(c[0], c[1], c[2], c[3], i % 2 == 0);
            assert_eq!(cells(&b), guarded_walk(&b), "{b:?}");
        }
    }

    #[test]
    fn ray_cells_match_exact_geometry() {
        // Every visited cell is crossed by the real segment (checked in f64 by clipping),
        // and the count is |Δcx| + |Δcy| + 1.
        let mut seed = 12345u64;
        let mut rnd = |m: i32| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as i32).rem_euclid(2 * m) - m
        };
        for _ in 0..2000 {
            let b = ray(rnd(5000), rnd(5000), rnd(5000), rnd(5000), true);
            let c = cells(&b);
            let n = ((b.end_x >> 8) - (b.origin_x >> 8)).abs()
                + ((b.end_y >> 8) - (b.origin_y >> 8)).abs()
                + 1;
            assert_eq!(c.len() as i32, n);
            for &(x, y, _) in &c {
                let (x0, y0) = (b.origin_x as f64 / 256.0, b.origin_y as f64 / 256.0);
                let (x1, y1) = (b.end_x as f64 / 256.0, b.end_y as f64 / 256.0);
                // Liang–Barsky clip against the closed cell square, with a tiny slack.
                let (mut t0, mut t1) = (0.0f64, 1.0f64);
                let eps = 1e-9;
                for (p, q) in [
                    (-(x1 - x0), x0 - (x as f64 - eps)),
                    (x1 - x0, (x as f64 + 1.0 + eps) - x0),
                    (-(y1 - y0), y0 - (y as f64 - eps)),
                    (y1 - y0, (y as f64 + 1.0 + eps) - y0),
                ] {
                    if p == 0.0 {
                        assert!(q >= 0.0, "cell ({x},{y}) not on segment {b:?}");
                    } else {
                        let r = q / p;
                        if p < 0.0 {
                            t0 = t0.max(r)
                        } else {
                            t1 = t1.min(r)
                        }
                    }
                }
                assert!(t0 <= t1 + 1e-9, "cell ({x},{y}) not on segment {b:?}");
            }
        }
    }
}
