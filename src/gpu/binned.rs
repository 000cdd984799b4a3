//! Host-side planning of the binned pipeline (`--gpu-pipeline binned`): every beam of a
//! batch is cut into short work items that each stay inside one *region* (half a tile,
//! [`REGION_COLS`] × [`REGION_ROWS`] cells), the items are binned by (region, scan), and
//! `shaders/fuse.wgsl` (CPU twin [`crate::cpu::fuse`]) runs one workgroup per touched
//! region that walks its scans in order. So one batch is one dispatch whatever the
//! number of scans, and each region's cells are fused in workgroup memory.
//!
//! Work items ([`FuseItem`]):
//!
//! - a **run** of a ray: the cells of the ray's supercover walk that lie in one region,
//!   given by the first cell and the number of steps. The walk's state at any step has a
//!   closed form ([`RayWalk`]: the step at which the walk first reaches a column or a row
//!   is a floor division), so the host finds where the walk enters and leaves each
//!   region without walking its cells, and the shader recomputes the walk's decision
//!   variable at the run's first cell exactly (wrapping `i32`, the value the full walk
//!   has there);
//! - a ray's **hit**: the end cell and its neighbour spread, binned into every region the
//!   spread square overlaps (cells outside the workgroup's region are skipped);
//! - a **cone row**: the cells of one row of a cone's box within one tile column, binned
//!   into the regions its cells (and their spread) can reach.
//!
//! Binning is a stable counting sort by region over items generated scan by scan, so
//! each region's items are in scan order; consecutive items of one scan form a *group*.
//! Since regions are independent, a batch whose tiles exceed the work buffer (a dense
//! scan can touch tens of thousands) is split into chunks of tiles, each its own
//! submission: no scan is too large for the GPU any more.

use crate::fixed::{SUBCELL_BITS, SUBCELL_ONE};
use crate::map::{TileCoord, TILE_BITS, TILE_SIDE};
use crate::quantize::{QuantBeam, RasterTables};
use bytemuck::{Pod, Zeroable};
use rustc_hash::FxHashMap as HashMap;
use std::ops::Range;

/// Columns of a region: a tile's width.
pub const REGION_COLS: i32 = TILE_SIDE;
/// Rows of a region: half a tile, so that a region's fused marks (`i32`) and touched
/// bits fit the 16 KiB of workgroup memory every WebGPU adapter has.
pub const REGION_ROWS: i32 = 32;
/// `log2(REGION_ROWS)`.
pub const REGION_ROW_BITS: u32 = 5;
/// Cells of a region (the CPU twin's scratch; the shader has its own `REGION_CELLS`).
#[cfg(test)]
pub const REGION_CELLS: usize = (REGION_COLS * REGION_ROWS) as usize;

/// Most steps of one ray run: longer runs are cut, so that the invocations of a workgroup
/// share a region's cells more evenly (SIMD lanes wait for the longest run of their
/// group).
pub const RUN_STEPS: i64 = 16;

/// [`FuseItem`] kinds (the low byte of its second word).
pub const ITEM_RUN: u32 = 0;
pub const ITEM_HIT: u32 = 1;
pub const ITEM_CONE: u32 = 2;

/// One work item: `[beam, kind | count << 8, x, y]`. A run: `count` steps of the walk from
/// cell `(x, y)`; a cone row: `count` cells from `(x, y)` along x; a hit: the beam's end
/// cell (`count`, `x`, `y` unused).
pub type FuseItem = [u32; 4];

/// A touched region, the WGSL `Region` of `shaders/fuse.wgsl`: which work tile and half it
/// is, its first cell, and its groups `groups[group_start .. group_start + group_count]`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Region {
    /// Index of the region's tile: in the plan's `tiles` until [`BinnedPlan`] is
    /// submitted, then in the work buffer.
    pub work_tile: u32,
    /// First tile row of the region (0 or [`REGION_ROWS`]).
    pub row0: u32,
    pub origin_x: i32,
    pub origin_y: i32,
    pub group_start: u32,
    pub group_count: u32,
    pub _pad: [u32; 2],
}

/// The batch-wide parameters of `shaders/fuse.wgsl` (its `FuseParams`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct FuseParams {
    pub region_count: u32,
    /// [`super::layout::FUSION_MAX`], [`super::layout::FUSION_SUM`] or [`super::layout::FUSION_CARVE`].
    pub fusion: u32,
    pub spread_radius: i32,
    /// Where the spread table starts in the tables buffer (the cone weights start at 0).
    pub spread_offset: u32,
    pub prior: i32,
    pub clamp_min: i32,
    pub clamp_max: i32,
    /// Always [`super::layout::LOOP_PROBE`].
    pub loop_probe: u32,
}

/// One submission of the binned pipeline: consecutive scans, and the regions of some or
/// all of the tiles they touch.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BinnedPlan {
    pub scans: Range<usize>,
    /// The tiles of this submission, in order of first touch.
    pub tiles: Vec<TileCoord>,
    pub regions: Vec<Region>,
    /// `[first item, item count]` of every group.
    pub groups: Vec<[u32; 2]>,
    pub items: Vec<FuseItem>,
    /// Every beam of the scans (items index into these).
    pub beams: Vec<QuantBeam>,
    /// Whether this is a later chunk of a batch split by tiles (the earlier chunks
    /// already applied the same scans to other tiles).
    pub continues: bool,
}

/// Limits of one submission.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Most scans: a region's workgroup loops over one group per scan, and llvmpipe cuts
    /// an invocation off after 65,535 loop iterations in all (Freiburg-079 in batches of
    /// 1,024 scans hits it; the shader reports it, nothing is lost).
    pub max_scans: usize,
    pub max_tiles: usize,
    pub max_items: usize,
    pub max_beams: usize,
}

/// The supercover walk of a ray (the one of [`crate::cpu::mark::mark_ray`]) in closed
/// form, in `i64`. After `nx` steps in x and `ny` in y the decision variable is
/// `d0 + nx·sx − ny·sy` and the walk steps in x iff it is negative; so it leaves row `m`
/// after `max(0, ⌈(m·sy − d0)/sx⌉)` steps in x, which gives the step at which it first
/// reaches any column or row.
#[derive(Clone, Copy, Debug)]
pub struct RayWalk {
    pub cx0: i64,
    pub cy0: i64,
    pub step_x: i64,
    pub step_y: i64,
    d0: i64,
    sx: i64,
    sy: i64,
    /// Steps of the walk (free cells).
    pub steps: i64,
}

fn floor_div(a: i64, b: i64) -> i64 {
    a.div_euclid(b)
}

fn ceil_div(a: i64, b: i64) -> i64 {
    -(-a).div_euclid(b)
}

impl RayWalk {
    pub fn new(b: &QuantBeam) -> RayWalk {
        let one = SUBCELL_ONE as i64;
        let (ox, oy) = (b.origin_x as i64, b.origin_y as i64);
        let (dx, dy) = (b.end_x as i64 - ox, b.end_y as i64 - oy);
        let (adx, ady) = (dx.abs(), dy.abs());
        let frac_x = ox & (one - 1);
        let frac_y = oy & (one - 1);
        let to_x = if dx > 0 { one - frac_x } else { frac_x };
        let to_y = if dy > 0 {
            one - frac_y
        } else if dy == 0 {
            one
        } else {
            frac_y
        };
        let cx0 = ox >> SUBCELL_BITS;
        let cy0 = oy >> SUBCELL_BITS;
        let ex = (b.end_x >> SUBCELL_BITS) as i64;
        let ey = (b.end_y >> SUBCELL_BITS) as i64;
        RayWalk {
            cx0,
            cy0,
            step_x: if dx > 0 { 1 } else { -1 },
            step_y: if dy > 0 { 1 } else { -1 },
            d0: to_x * ady - to_y * adx,
            sx: one * ady,
            sy: one * adx,
            steps: (ex - cx0).abs() + (ey - cy0).abs(),
        }
    }

    /// The first step after which `n ≥ 1` steps in x were taken (`i64::MAX`: never).
    fn first_with_x(&self, n: i64) -> i64 {
        if self.sy == 0 {
            // No x extent: the decision variable stays non-negative, every step is in y.
            return i64::MAX;
        }
        let m = (floor_div((n - 1) * self.sx + self.d0, self.sy) + 1).max(0);
        n + m
    }

    /// The first step after which `m ≥ 1` steps in y were taken (`i64::MAX`: never).
    fn first_with_y(&self, m: i64) -> i64 {
        if self.sx == 0 {
            // No y extent: the decision variable stays negative, every step is in x.
            return i64::MAX;
        }
        let n = ceil_div((m - 1) * self.sy - self.d0, self.sx).max(0);
        m + n
    }

    /// Steps in x after `t` steps, given `nx` after `s ≤ t` steps.
    fn x_steps_at(&self, t: i64, s: i64, nx: i64) -> i64 {
        // The largest n in [nx, nx + t - s] whose first step is at most t.
        let (mut lo, mut hi) = (nx, nx + (t - s));
        while lo < hi {
            let mid = (lo + hi + 1) / 2;
            if self.first_with_x(mid) <= t {
                lo = mid;
            } else {
                hi = mid - 1;
            }
        }
        lo
    }

    /// Calls `run(cx, cy, steps)` for every run of at most [`RUN_STEPS`] of the walk's
    /// free cells inside one region, in walk order.
    pub fn runs(&self, mut run: impl FnMut(i32, i32, u32)) {
        let (cols, rows) = (REGION_COLS as i64, REGION_ROWS as i64);
        let (mut s, mut nx, mut ny) = (0i64, 0i64, 0i64);
        while s < self.steps {
            let cx = self.cx0 + self.step_x * nx;
            let cy = self.cy0 + self.step_y * ny;
            let (x0, y0) = (cx.div_euclid(cols) * cols, cy.div_euclid(rows) * rows);
            // The x and y step counts at which the walk leaves the region.
            let exit_nx = if self.step_x > 0 {
                x0 + cols - self.cx0
            } else {
                self.cx0 - x0 + 1
            };
            let exit_ny = if self.step_y > 0 {
                y0 + rows - self.cy0
            } else {
                self.cy0 - y0 + 1
            };
            let at_x = self.first_with_x(exit_nx);
            let at_y = self.first_with_y(exit_ny);
            let end = at_x.min(at_y).min(self.steps);
            run(cx as i32, cy as i32, (end - s).min(RUN_STEPS) as u32);
            let mut t = s + RUN_STEPS;
            while t < end {
                let tx = self.x_steps_at(t, s, nx);
                let x = self.cx0 + self.step_x * tx;
                let y = self.cy0 + self.step_y * (t - tx);
                run(x as i32, y as i32, (end - t).min(RUN_STEPS) as u32);
                t += RUN_STEPS;
            }
            if end == at_x {
                nx = exit_nx;
                ny = end - exit_nx;
            } else {
                ny = exit_ny;
                nx = end - exit_ny;
            }
            s = end;
        }
    }
}

/// The region holding cell `(cx, cy)`.
fn region_of(cx: i32, cy: i32) -> (i32, i32) {
    (cx >> TILE_BITS, cy >> REGION_ROW_BITS)
}

/// Every region overlapping the inclusive cell box.
fn regions_of_box(x0: i32, y0: i32, x1: i32, y1: i32, mut add: impl FnMut((i32, i32))) {
    let (a, b) = region_of(x0, y0);
    let (c, d) = region_of(x1, y1);
    for ry in b..=d {
        for rx in a..=c {
            add((rx, ry));
        }
    }
}

/// Calls `add(region, item)` for every work item of `beam` (index `index` in the batch).
pub fn beam_items(
    beam: &QuantBeam,
    index: u32,
    spread_radius: i32,
    add: &mut impl FnMut((i32, i32), FuseItem),
) {
    let r = spread_radius;
    if beam.is_cone() {
        let grow = if beam.is_hit() { r } else { 0 };
        for cy in beam.min_y..=beam.max_y {
            let mut x = beam.min_x;
            while x <= beam.max_x {
                let last = (((x >> TILE_BITS) + 1) * TILE_SIDE - 1).min(beam.max_x);
                let item = [
                    index,
                    ITEM_CONE | ((last - x + 1) as u32) << 8,
                    x as u32,
                    cy as u32,
                ];
                regions_of_box(x - grow, cy - grow, last + grow, cy + grow, |g| {
                    add(g, item)
                });
                x = last + 1;
            }
        }
        return;
    }
    RayWalk::new(beam).runs(|cx, cy, steps| {
        add(
            region_of(cx, cy),
            [index, ITEM_RUN | steps << 8, cx as u32, cy as u32],
        )
    });
    if beam.is_hit() {
        let ex = beam.end_x >> SUBCELL_BITS;
        let ey = beam.end_y >> SUBCELL_BITS;
        let item = [index, ITEM_HIT, 0, 0];
        regions_of_box(ex - r, ey - r, ex + r, ey + r, |g| add(g, item));
    }
}

/// The items of a batch being planned, before binning.
#[derive(Default)]
struct Pending {
    scans_start: usize,
    scans_end: usize,
    beams: Vec<QuantBeam>,
    /// (region id, scan in batch, item).
    entries: Vec<(u32, u32, FuseItem)>,
    region_ids: HashMap<(i32, i32), u32>,
    regions: Vec<(i32, i32)>,
    tile_ids: HashMap<TileCoord, u32>,
}

impl Pending {
    fn is_empty(&self) -> bool {
        self.scans_end == self.scans_start
    }

    /// Bins the pending items into plans of at most `max_tiles` tiles each.
    fn finish(self, max_tiles: usize) -> Vec<BinnedPlan> {
        let Pending {
            scans_start,
            scans_end,
            beams,
            entries,
            regions,
            ..
        } = self;
        // Tiles in order of first touch, regions grouped by chunk of tiles.
        let mut tiles: Vec<TileCoord> = Vec::new();
        let mut tile_of_region = Vec::with_capacity(regions.len());
        let mut tile_index: HashMap<TileCoord, u32> = HashMap::default();
        for &(rx, ry) in &regions {
            let t = (rx, ry >> 1);
            let i = *tile_index.entry(t).or_insert_with(|| {
                tiles.push(t);
                tiles.len() as u32 - 1
            });
            tile_of_region.push(i);
        }
        // Counting sort of the entries by region (stable: scan order is kept).
        let mut start = vec![0u32; regions.len() + 1];
        for e in &entries {
            start[e.0 as usize + 1] += 1;
        }
        for i in 0..regions.len() {
            start[i + 1] += start[i];
        }
        let mut next = start.clone();
        let mut sorted: Vec<(u32, FuseItem)> = vec![(0, [0; 4]); entries.len()];
        for &(region, scan, item) in &entries {
            let at = &mut next[region as usize];
            sorted[*at as usize] = (scan, item);
            *at += 1;
        }
        drop(entries);
        let chunks = tiles.len().div_ceil(max_tiles.max(1)).max(1);
        let mut plans: Vec<BinnedPlan> = (0..chunks)
            .map(|c| {
                let lo = c * max_tiles;
                BinnedPlan {
                    scans: scans_start..scans_end,
                    tiles: tiles[lo..(lo + max_tiles).min(tiles.len())].to_vec(),
                    beams: beams.clone(),
                    continues: c > 0,
                    ..BinnedPlan::default()
                }
            })
            .collect();
        for (id, &(rx, ry)) in regions.iter().enumerate() {
            let tile = tile_of_region[id] as usize;
            let plan = &mut plans[tile / max_tiles.max(1)];
            let group_start = plan.groups.len() as u32;
            let mut last_scan = u32::MAX;
            for &(scan, item) in &sorted[start[id] as usize..start[id + 1] as usize] {
                if scan != last_scan {
                    plan.groups.push([plan.items.len() as u32, 0]);
                    last_scan = scan;
                }
                plan.items.push(item);
                plan.groups.last_mut().expect("a group was pushed")[1] += 1;
            }
            plan.regions.push(Region {
                work_tile: (tile % max_tiles.max(1)) as u32,
                row0: ((ry & 1) * REGION_ROWS) as u32,
                origin_x: rx * REGION_COLS,
                origin_y: ry * REGION_ROWS,
                group_start,
                group_count: plan.groups.len() as u32 - group_start,
                _pad: [0; 2],
            });
        }
        plans
    }
}

/// Plans `scans` for the binned pipeline: consecutive scans go into one batch while its
/// tiles, items and beams stay within `limits`; a single scan that touches more tiles
/// than one submission holds is split into chunks of tiles. Fails only if one scan's
/// items or beams exceed what one submission holds.
pub fn plan_binned(
    scans: &[Vec<QuantBeam>],
    tables: &RasterTables,
    limits: Limits,
) -> Result<Vec<BinnedPlan>, String> {
    let mut out = Vec::new();
    let mut pending = Pending::default();
    let mut scan_items: Vec<((i32, i32), FuseItem)> = Vec::new();
    for (i, beams) in scans.iter().enumerate() {
        scan_items.clear();
        let base = pending.beams.len() as u32;
        for (k, b) in beams.iter().enumerate() {
            beam_items(b, base + k as u32, tables.spread_radius, &mut |g, item| {
                scan_items.push((g, item))
            });
        }
        if scan_items.len() > limits.max_items || beams.len() > limits.max_beams {
            return Err(format!(
                "scan {i}: {} work items and {} beams, more than one GPU submission holds ({} items, {} beams)",
                scan_items.len(),
                beams.len(),
                limits.max_items,
                limits.max_beams
            ));
        }
        let new_tiles = {
            let mut seen: Vec<TileCoord> = Vec::new();
            for &((rx, ry), _) in &scan_items {
                let t = (rx, ry >> 1);
                if !pending.tile_ids.contains_key(&t) && seen.last() != Some(&t) {
                    seen.push(t);
                }
            }
            seen.sort_unstable();
            seen.dedup();
            seen.len()
        };
        let full = i - pending.scans_start >= limits.max_scans
            || pending.tile_ids.len() + new_tiles > limits.max_tiles
            || pending.entries.len() + scan_items.len() > limits.max_items
            || pending.beams.len() + beams.len() > limits.max_beams;
        if full && !pending.is_empty() {
            let done = std::mem::take(&mut pending);
            out.extend(done.finish(limits.max_tiles));
        }
        if pending.is_empty() {
            pending.scans_start = i;
            pending.scans_end = i;
        }
        // Beam indices were assigned for the old pending batch; rebase them.
        let rebase = pending.beams.len() as u32;
        let scan_in_batch = (i - pending.scans_start) as u32;
        for &(g, mut item) in &scan_items {
            item[0] = item[0] - base + rebase;
            let next_id = pending.regions.len() as u32;
            let id = *pending.region_ids.entry(g).or_insert(next_id);
            if id == next_id {
                pending.regions.push(g);
                let tiles = pending.tile_ids.len() as u32;
                pending.tile_ids.entry((g.0, g.1 >> 1)).or_insert(tiles);
            }
            pending.entries.push((id, scan_in_batch, item));
        }
        pending.beams.extend_from_slice(beams);
        pending.scans_end = i + 1;
    }
    if !pending.is_empty() {
        out.extend(pending.finish(limits.max_tiles));
    }
    Ok(out)
}

/// Whether a ray's tiles by [`walk_ray_tiles`] cover its runs (used by the tests; kept
/// here so the two planners' notions of a ray's tiles stay comparable).
#[cfg(test)]
fn runs_within_walked_tiles(b: &QuantBeam) -> bool {
    let mut walked = std::collections::HashSet::new();
    super::plan::walk_ray_tiles(b, &mut |x, y| {
        walked.insert((x, y));
    });
    let mut ok = true;
    RayWalk::new(b).runs(|cx, cy, _| ok &= walked.contains(&crate::map::tile_of(cx, cy)));
    ok
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::mark::mark_ray;
    use crate::quantize::BEAM_HIT;

    fn rnd(seed: &mut u64, m: i32) -> i32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 33) % (2 * m as u64 + 1)) as i32 - m
    }

    fn ray(ox: i32, oy: i32, ex: i32, ey: i32) -> QuantBeam {
        QuantBeam {
            origin_x: ox,
            origin_y: oy,
            end_x: ex,
            end_y: ey,
            flags: BEAM_HIT,
            ..QuantBeam::zeroed()
        }
    }

    /// The cells of the walk, by walking, and by stepping every run from its first cell.
    fn check_runs(b: &QuantBeam) {
        let tables = RasterTables {
            weights: vec![],
            spread_radius: 0,
            spread: vec![0],
        };
        let mut walked = Vec::new();
        let mut nohit = *b;
        nohit.flags = 0;
        mark_ray(&nohit, &tables, &mut |x, y, _, _| walked.push((x, y)));
        let mut from_runs = Vec::new();
        let w = RayWalk::new(b);
        w.runs(|cx, cy, steps| {
            let region = region_of(cx, cy);
            // Step the walk as the shader does, from the closed-form decision variable.
            let (adx, ady) = (
                (b.end_x - b.origin_x).unsigned_abs() as i64,
                (b.end_y - b.origin_y).unsigned_abs() as i64,
            );
            let nx = (cx as i64 - w.cx0) * w.step_x;
            let ny = (cy as i64 - w.cy0) * w.step_y;
            let mut d = w.d0 + nx * w.sx - ny * w.sy;
            let (mut x, mut y) = (cx, cy);
            for _ in 0..steps {
                assert_eq!(region_of(x, y), region, "{b:?}");
                from_runs.push((x, y));
                if d < 0 {
                    x += w.step_x as i32;
                    d += 256 * ady;
                } else {
                    y += w.step_y as i32;
                    d -= 256 * adx;
                }
            }
        });
        assert_eq!(from_runs, walked, "{b:?}");
        assert!(runs_within_walked_tiles(b), "{b:?}");
    }

    #[test]
    fn shared_structs_and_constants_agree_with_the_shader() {
        let module = crate::gpu::shaders::FUSE.parse().unwrap();
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let size_of = |name: &str| {
            let (h, _) = module
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .unwrap();
            layouter[h].size as usize
        };
        assert_eq!(size_of("Region"), std::mem::size_of::<Region>());
        assert_eq!(size_of("FuseParams"), std::mem::size_of::<FuseParams>());
        let constant = |name: &str| {
            let c = module
                .constants
                .iter()
                .find(|(_, c)| c.name.as_deref() == Some(name))
                .unwrap()
                .1;
            match module.global_expressions[c.init] {
                naga::Expression::Literal(naga::Literal::U32(v)) => v as i64,
                naga::Expression::Literal(naga::Literal::I32(v)) => v as i64,
                ref other => panic!("{name}: {other:?}"),
            }
        };
        assert_eq!(constant("REGION_COLS"), REGION_COLS as i64);
        assert_eq!(constant("REGION_ROWS"), REGION_ROWS as i64);
        assert_eq!(constant("REGION_CELLS"), REGION_CELLS as i64);
        assert_eq!(constant("REGION_WORDS"), REGION_CELLS as i64 / 32);
        assert_eq!(constant("ITEM_RUN"), ITEM_RUN as i64);
        assert_eq!(constant("ITEM_HIT"), ITEM_HIT as i64);
        assert_eq!(constant("ITEM_CONE"), ITEM_CONE as i64);
        assert_eq!(1 << REGION_ROW_BITS, REGION_ROWS);
        // The list holds every cell of a region, two per word.
        assert_eq!(2 * constant("LIST_WORDS"), REGION_CELLS as i64);
    }

    #[test]
    fn runs_reproduce_the_walk_exactly() {
        let mut seed = 7u64;
        for k in 0..3000 {
            let m = if k % 3 == 0 { 40 * 256 } else { 300 * 256 };
            let (ox, oy) = (rnd(&mut seed, m), rnd(&mut seed, m));
            let (mut ex, mut ey) = (ox + rnd(&mut seed, m), oy + rnd(&mut seed, m));
            match k % 7 {
                0 => ex = ox,
                1 => ey = oy,
                2 => ex = (ex >> 8) << 8,
                3 => {
                    ey = (ey >> 14) << 14;
                    ex = (ex >> 14) << 14
                }
                _ => {}
            }
            check_runs(&ray(ox, oy, ex, ey));
        }
        // Exact diagonals through region corners.
        for s in [1, -1] {
            check_runs(&ray(0, 0, s * 64 * 256 * 3, s * 64 * 256 * 3));
            check_runs(&ray(128, 128, s * 32 * 256 * 5, -s * 32 * 256 * 5));
        }
    }

    #[test]
    fn large_scans_split_by_tiles_and_keep_scan_order_within_regions() {
        let tables = RasterTables {
            weights: vec![],
            spread_radius: 1,
            spread: vec![256; 9],
        };
        let long = vec![
            ray(0, 0, 64 * 256 * 40, 1000),
            ray(5, 5, 9000, -64 * 256 * 20),
        ];
        let scans = vec![long.clone(), long];
        let limits = Limits {
            max_scans: 1024,
            max_tiles: 8,
            max_items: 1 << 20,
            max_beams: 1 << 20,
        };
        let plans = plan_binned(&scans, &tables, limits).unwrap();
        assert!(plans.len() > 2, "{} plans", plans.len());
        assert!(plans.iter().all(|p| p.tiles.len() <= 8));
        assert!(!plans[0].continues && plans[1].continues);
        for p in &plans {
            for r in &p.regions {
                assert!((r.work_tile as usize) < p.tiles.len());
                let t = p.tiles[r.work_tile as usize];
                assert_eq!((r.origin_x >> TILE_BITS, r.origin_y >> TILE_BITS), t);
                assert!(r.group_count >= 1);
            }
            let items: u32 = p.groups.iter().map(|g| g[1]).sum();
            assert_eq!(items as usize, p.items.len());
        }
    }

    /// Scans of `preset` around `poses`, quantized by a mapper of `fusion` and `spread`.
    fn quantized(
        preset: &str,
        fusion: crate::model::Fusion,
        spread: Option<crate::sensor::Spread>,
        n: usize,
    ) -> (crate::quantize::Quantizer, Vec<Vec<QuantBeam>>) {
        let robot = crate::sensor::Robot::preset(preset).unwrap();
        let beams_per_scan = robot.sensors[0].beam_count().unwrap_or(181);
        let mut c = crate::MapperConfig::new(robot);
        c.fusion = fusion;
        c.spread = spread;
        c.backend = crate::BackendChoice::Cpu;
        let q = crate::Mapper::new(c).unwrap().quantizer().clone();
        let mut seed = 11u64;
        let scans = (0..n)
            .map(|i| {
                let t = i as f64;
                let ranges = (0..beams_per_scan)
                    .map(|_| Some(0.3 + (rnd(&mut seed, 1000) + 1000) as f32 / 2000.0 * 6.0))
                    .collect();
                let scan = crate::scan::Scan {
                    pose: crate::scan::Pose2::new(-3.2 + 0.7 * t, 1.9 - 0.4 * t, 0.37 * t),
                    sensor: 0,
                    layout: None,
                    line_max_range: None,
                    time: None,
                    ranges,
                };
                let mut b = Vec::new();
                q.quantize_scan(&scan, &mut b, &mut Default::default())
                    .unwrap();
                b
            })
            .collect();
        (q, scans)
    }

    /// The CPU twin of the fuse stage, run on the planner's items (split into chunks of
    /// three tiles, so chunking is exercised), against the serial reference.
    #[test]
    fn the_fuse_twin_on_planned_items_equals_the_reference() {
        use crate::fixed::UNKNOWN;
        use crate::map::TILE_CELLS;
        use crate::model::Fusion;
        let spread = crate::sensor::Spread {
            radius: 2,
            strength: 0.7,
        };
        for preset in ["lidar", "sonar16", "ir6"] {
            for (fusion, spread) in [
                (Fusion::Max, None),
                (Fusion::Sum, None),
                (Fusion::Max, Some(spread)),
                (Fusion::Sum, Some(spread)),
                (Fusion::Carve, None),
                (Fusion::Carve, Some(spread)),
            ] {
                let (q, scans) = quantized(preset, fusion, spread, 6);
                let mut reference = crate::reference::ReferenceMap::default();
                for s in &scans {
                    reference.insert_scan(s, q.tables(), q.model(), fusion);
                }
                let limits = Limits {
                    max_scans: 4,
                    max_tiles: 3,
                    max_items: 1 << 20,
                    max_beams: 1 << 20,
                };
                let mut map: HashMap<TileCoord, Vec<i32>> = HashMap::default();
                let mut updates = 0;
                for p in plan_binned(&scans, q.tables(), limits).unwrap() {
                    let mut work: Vec<i32> = p
                        .tiles
                        .iter()
                        .flat_map(|t| map.get(t).cloned().unwrap_or(vec![UNKNOWN; TILE_CELLS]))
                        .collect();
                    updates +=
                        crate::cpu::fuse::fuse_plan(&p, q.tables(), q.model(), fusion, &mut work)
                            .unwrap();
                    for (i, t) in p.tiles.iter().enumerate() {
                        map.insert(*t, work[i * TILE_CELLS..(i + 1) * TILE_CELLS].to_vec());
                    }
                }
                let mut cells: Vec<((i32, i32), i32)> =
                    map.iter()
                        .flat_map(|(&(tx, ty), c)| {
                            c.iter().enumerate().filter(|(_, &v)| v != UNKNOWN).map(
                                move |(i, &v)| {
                                    let x = tx * TILE_SIDE + (i as i32 & (TILE_SIDE - 1));
                                    let y = ty * TILE_SIDE + (i as i32 >> TILE_BITS);
                                    ((x, y), v)
                                },
                            )
                        })
                        .collect();
                cells.sort();
                let mut want = reference.observed_cells();
                want.sort();
                let name = format!("{preset} {fusion:?} {spread:?}");
                assert!(!want.is_empty(), "{name}");
                assert_eq!(updates, reference.cell_updates, "{name}");
                assert_eq!(cells, want, "{name}");
            }
        }
    }
}
