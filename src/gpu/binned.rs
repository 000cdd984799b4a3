//! Host-side planning of the GPU backend's one pipeline, the binned pipeline: every beam
//! of a batch is cut into short work items that each stay inside one *block* of
//! [`BLOCK_SIDE`] × [`BLOCK_SIDE`] cells, the items are binned by block (in scan order
//! within a block), and `shaders/fuse.wgsl` (CPU twin [`crate::cpu::fuse`]) runs one
//! **invocation per touched block**, which walks its block's items in scan order, fuses
//! each scan's evidence in private memory and applies the clamped update to the cells the
//! scan touched before the next scan's items. So one batch is one dispatch whatever the
//! number of scans, and no invocation shares a cell with another: no barrier, no atomic
//! per cell, no shared counter. (An earlier version ran one 64-invocation workgroup per
//! half-tile region with two workgroup barriers per scan; on lavapipe, which runs a
//! workgroup with barriers as coroutines, it measured 1.4–2× slower than the per-scan
//! pipeline of two dispatches per scan that this one replaced, see the README.)
//!
//! Work items ([`FuseItem`]):
//!
//! - a **run** of a ray: the cells of the ray's supercover walk that lie in one block
//!   (at most `2 · BLOCK_SIDE − 1`), given by the first cell, the walk's step between
//!   each two of its cells (one bit each: x or y) and the ray's free-cell evidence. The
//!   walk's state at any step has a closed form ([`RayWalk`]: the step at which the walk
//!   first reaches a column or a row is a floor division), so the host finds where the
//!   walk enters and leaves each block without walking the cells in between, and steps
//!   only the run's cells from the decision variable the full walk has at its first
//!   ([`FuseRay`]: wrapping `i32`). The shader then loads two words per item and nothing
//!   of the beam: on llvmpipe each lane's load runs on its own and the fetch of a beam's
//!   record cost a third of the kernel;
//! - a ray's **hit**: the end cell and the hit's evidence, binned into every block its
//!   neighbour spread square overlaps (cells outside the invocation's block are
//!   skipped);
//! - a **cone row**: the cells of one row of a cone's box within one block column,
//!   binned into the blocks its cells (and their spread) can reach.
//!
//! An item's cell is stored relative to the block it is binned to (biased by
//! [`OFFSET_BIAS`]: a spread reaches at most [`crate::sensor::MAX_SPREAD_RADIUS`] cells
//! outside); the first item of each scan in a block is flagged ([`NEW_SCAN`]), which tells
//! the invocation a new scan begins.
//!
//! Binning is a stable counting sort by block over items generated scan by scan. Since
//! blocks are independent, a batch whose tiles exceed the work buffer (a dense scan can
//! touch tens of thousands) is split into chunks of tiles, each its own submission: no
//! scan is too large for the GPU.
//!
//! On llvmpipe only ([`Limits::loop_budget`]: the engine sets [`LOOP_BUDGET`] for that
//! adapter alone), a batch is also cut where a workgroup would loop too long: llvmpipe
//! stops a workgroup after 65,535 loop iterations in all, counted per workgroup of
//! `FUSE_WORKGROUP` invocations, per dispatch. A scan whose blocks alone loop longer
//! (cones with a wide spread, hits crowded into one block) has those blocks' items cut
//! into **parts** ([`BinnedPlan::parts`]), consecutive dispatches of the one submission:
//! a part that does not end its block leaves the block's fused marks, touched and
//! current-scan bits unapplied in a carry slot ([`CARRY_OUT`]) and writes its cells back
//! as they are so far, and the next part of the block starts from them ([`CARRY_IN`]).
//! Fusion is an integer max, OR or sum, so evidence fused over several parts is the
//! evidence fused at once, and each cell still gets one update per scan, from all of that
//! scan's evidence: the same bits as in one dispatch. Such a batch grows past the loop
//! budget (up to [`MAX_PARTS`] dispatches), so a log of such scans is not one submission
//! per scan.
//!
//! The shader runs one cell step per iteration of one flat loop, so a workgroup runs as
//! long as its busiest lane: the blocks of a plan are ordered by their steps, busiest
//! first, so that the lanes of a workgroup have about as many (on Intel this puts 95 % of
//! the SIMD lanes' iterations to use, against 53 % in tile order) and the longest
//! workgroups start first.

use crate::cpu::mark::WalkStart;
use crate::fixed::SUBCELL_BITS;
use crate::map::{TileCoord, TILE_BITS, TILE_SIDE};
use crate::quantize::{QuantBeam, RasterTables};
use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;
use rustc_hash::FxHashMap as HashMap;
use std::ops::Range;

/// `log2(BLOCK_SIDE)`.
pub const BLOCK_BITS: u32 = 3;
/// Side of a block in cells: one invocation owns a block's cells for a whole batch.
/// Small blocks spread the region around the robot, which every scan reaches, over many
/// invocations; 8 keeps a run of a ray in one block under 16 steps.
pub const BLOCK_SIDE: i32 = 1 << BLOCK_BITS;
/// Cells of a block (the shader's private marks).
pub const BLOCK_CELLS: usize = (BLOCK_SIDE * BLOCK_SIDE) as usize;
/// Blocks of a tile.
const TILE_BLOCKS: usize = ((TILE_SIDE / BLOCK_SIDE) * (TILE_SIDE / BLOCK_SIDE)) as usize;

/// An item's cell is stored as `cell − block origin + OFFSET_BIAS` in 5 bits: a cone
/// row's cells lie at most `MAX_SPREAD_RADIUS` (8) cells outside the block it is binned
/// to, and at most `BLOCK_SIDE − 1` inside.
pub const OFFSET_BIAS: i32 = 16;

/// [`FuseItem`] kinds (the low two bits of its second word).
pub const ITEM_RUN: u32 = 0;
pub const ITEM_HIT: u32 = 1;
pub const ITEM_CONE: u32 = 2;
/// The flag of a block's first item of a scan.
pub const NEW_SCAN: u32 = 1 << 2;
/// Where the fields of an item's second word start.
pub const X_SHIFT: u32 = 3;
pub const Y_SHIFT: u32 = 8;
/// A run's walk steps towards +x / +y.
pub const RUN_PLUS_X: u32 = 1 << 13;
pub const RUN_PLUS_Y: u32 = 1 << 14;
pub const WALK_SHIFT: u32 = 15;
/// Most scans in one submission (a batch ends at `Limits::batch_items` long before).
pub const MAX_SCANS: usize = 1 << 16;
/// [`Block::carry`]: the block's part starts from the marks in its carry slot.
pub const CARRY_IN: u32 = 1;
/// [`Block::carry`]: the block's part leaves its marks, unapplied, in its carry slot.
pub const CARRY_OUT: u32 = 2;
/// [`Block::carry`]: where the slot index starts.
pub const CARRY_SLOT_SHIFT: u32 = 2;
/// Words of a carry slot: a block's marks, its touched and its current-scan bits.
pub const CARRY_WORDS: usize = BLOCK_CELLS + 4;
/// Dispatches (parts) a batch whose blocks are cut into parts grows to at most.
pub const MAX_PARTS: u64 = 16;

/// One work item: `[evidence or beam, kind | NEW_SCAN | (x + bias) << 3 | (y + bias) << 8 |
/// RUN_PLUS_X | RUN_PLUS_Y | walk << 15]`, `x, y` relative to the block's origin. A run:
/// the ray's free-cell evidence (`i32` bits), and `walk = 1 << (steps − 1) | moves` for
/// its `steps` cells from `(x, y)`, bit `i` of `moves` set where the walk's step after
/// its cell `i` goes in x (else in y); a hit: the hit's evidence, the beam's end cell
/// `(x, y)`, `walk` 0; a cone row: the beam's index in the plan, `walk` cells from `(x, y)`
/// along x.
pub type FuseItem = [u32; 2];

/// Loop iterations one workgroup may run on llvmpipe by [`workgroup_iterations`]' count:
/// half of llvmpipe's limit (65,535 in all, every loop of the shader counted), for
/// margin: a SIMD loop also runs once where no lane enters it and both sides of a
/// divergent branch run, which the count includes, but the driver's own accounting is
/// not documented. Other adapters have no such limit ([`Limits::loop_budget`]).
pub const LOOP_BUDGET: u64 = 65_535 / 2;
/// Invocations of one workgroup of `shaders/fuse.wgsl` (its `FUSE_WORKGROUP`), which
/// share one loop limiter on llvmpipe (measured: with 64-invocation workgroups a batch
/// within this bound per 16 lanes was cut off), each loop running as long as its longest
/// lane. 8 is one SIMD chunk of llvmpipe at 256 bits.
#[cfg(test)]
pub const CHUNK_LANES: usize = 8;
/// Loop iterations of the shader outside its flat loop (a loop counts one more iteration
/// than its body runs: the one that leaves it): the block's cells read, a carried part's
/// marks read and written (`BLOCK_CELLS + 1` each), the final apply (two words, each
/// looped over its set bits) and the loop-budget probe.
const FIXED_ITERATIONS: u64 =
    3 * (BLOCK_CELLS as u64 + 1) + 3 + 2 * (1 + BLOCK_CELLS as u64 / 2) + 2;
/// Scans cut into items at once, in parallel, before they are binned one by one.
const CUT_GROUP: usize = 64;
/// Items a beam is cut into, for reserving (Intel's 5 cm rays: 12.7 on average).
const ITEMS_PER_BEAM: usize = 16;
/// Loop iterations of `cordic` (`CORDIC_ITERATIONS`).
const CORDIC_LOOP: u64 = crate::fixed::CORDIC_ITERATIONS as u64;

/// A touched block, the WGSL `Block` of `shaders/fuse.wgsl`: which work tile it is in,
/// its first cell there, its origin, and its items `items[item_start ..][.. item_count]`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Block {
    /// Index of the block's tile: in the plan's `tiles` until [`BinnedPlan`] is
    /// submitted, then in the work buffer.
    pub work_tile: u32,
    /// Index of the block's first cell in its tile.
    pub in_tile: u32,
    pub origin_x: i32,
    pub origin_y: i32,
    pub item_start: u32,
    pub item_count: u32,
    /// 0, or for one part of a block cut into parts `slot << CARRY_SLOT_SHIFT` with
    /// [`CARRY_IN`] (not its first part) and [`CARRY_OUT`] (not its last).
    pub carry: u32,
}

/// The parameters of one dispatch (part) of `shaders/fuse.wgsl` (its `FuseParams`), at
/// [`super::layout::PARAMS_STRIDE`] bytes apart.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct FuseParams {
    /// The dispatch's blocks are `blocks[block_base..][..block_count]`.
    pub block_count: u32,
    pub spread_radius: i32,
    /// Where the spread table starts in the tables buffer (the cone weights start at 0).
    pub spread_offset: u32,
    pub prior: i32,
    pub clamp_min: i32,
    pub clamp_max: i32,
    /// Always [`super::layout::LOOP_PROBE`].
    pub loop_probe: u32,
    /// [`crate::fuzzy::FuzzyQuant`] `empty` and `occupied` (0 under the Bayes filter).
    pub fuzzy_empty: i32,
    pub fuzzy_occupied: i32,
    pub block_base: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// A ray's walk as the planner steps a run of it: its start ([`WalkStart`], the walk
/// [`crate::cpu::mark::mark_ray`] takes), and its decision variable as a linear function
/// of the cell, `d(cx, cy) = d_origin + cx · per_x + cy · per_y` in wrapping `i32` (the
/// value the walk carries into every cell it visits).
#[derive(Clone, Copy, Debug)]
pub struct FuseRay {
    d_origin: i32,
    per_x: i32,
    per_y: i32,
    walk: WalkStart,
}

impl FuseRay {
    /// The walk of `b` (of any beam: a cone's is not used).
    pub fn of(b: &QuantBeam) -> FuseRay {
        let walk = WalkStart::of(b);
        // d = d0 + nx·d_step_x − ny·d_step_y with nx = (cx − ocx)·step_x and
        // ny = (cy − ocy)·step_y, regrouped (a ring: wrapping gives the same value).
        let per_x = walk.step_x.wrapping_mul(walk.d_step_x);
        let per_y = walk.step_y.wrapping_neg().wrapping_mul(walk.d_step_y);
        let (ocx, ocy) = (b.origin_x >> SUBCELL_BITS, b.origin_y >> SUBCELL_BITS);
        let d_origin = walk
            .d
            .wrapping_sub(ocx.wrapping_mul(per_x))
            .wrapping_sub(ocy.wrapping_mul(per_y));
        FuseRay {
            d_origin,
            per_x,
            per_y,
            walk,
        }
    }

    /// The direction flags and `walk` field of the run of `steps` cells from cell
    /// `(cx, cy)` ([`FuseItem`]), stepped as [`crate::cpu::mark::mark_ray`] steps.
    pub fn run_walk(&self, cx: i32, cy: i32, steps: u32) -> u32 {
        debug_assert!((1..=16).contains(&steps));
        let w = &self.walk;
        let mut d = self
            .d_origin
            .wrapping_add(cx.wrapping_mul(self.per_x))
            .wrapping_add(cy.wrapping_mul(self.per_y));
        let d_step_y = w.d_step_y.wrapping_neg();
        let mut moves = 0u32;
        for i in 0..steps - 1 {
            // Without a branch: which way a ray goes next is as good as random.
            let go_x = d >> 31;
            moves |= (go_x as u32 & 1) << i;
            d = d.wrapping_add((w.d_step_x & go_x) | (d_step_y & !go_x));
        }
        let walk = 1 << (steps - 1) | moves;
        let plus = |step: i32, flag: u32| if step > 0 { flag } else { 0 };
        plus(w.step_x, RUN_PLUS_X) | plus(w.step_y, RUN_PLUS_Y) | walk << WALK_SHIFT
    }
}

/// The pipeline constants of one compiled variant of `shaders/fuse.wgsl`: its fusion rule
/// and whether the code for cones, for the neighbour spread and for carried parts is in.
/// On llvmpipe both sides of every branch run, so a batch of rays without spread is
/// marked by a variant that has neither (measured on Intel: 1.25 s with all of it in,
/// 0.8 s without).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct FuseVariant {
    /// [`super::layout::FUSION_MAX`], [`super::layout::FUSION_SUM`],
    /// [`super::layout::FUSION_CARVE`] or [`super::layout::FUSION_FUZZY`].
    pub fusion: u32,
    pub cones: bool,
    pub spread: bool,
    pub carry: bool,
}

impl FuseVariant {
    /// The `(name, value)` pairs of the shader's override constants.
    pub fn constants(&self) -> [(&'static str, f64); 4] {
        let flag = |on: bool| if on { 1.0 } else { 0.0 };
        [
            ("FUSE_FUSION", self.fusion as f64),
            ("FUSE_CONES", flag(self.cones)),
            ("FUSE_SPREAD", flag(self.spread)),
            ("FUSE_CARRY", flag(self.carry)),
        ]
    }
}

/// Loop iterations of one step of the shader's flat loop at most: the loop's own, and
/// where cones are in, a cone cell's CORDIC and spread (two loops, each counting the
/// iteration that leaves it). The shader runs every branch of the step, whatever the
/// lane's item.
fn step_iterations(cones: bool, spread_radius: i32) -> u64 {
    let side = 2 * spread_radius.max(0) as u64 + 1;
    let spread = if spread_radius > 0 {
        (side + 1) + side * (side + 1)
    } else {
        0
    };
    let cone = if cones { CORDIC_LOOP + 1 + spread } else { 0 };
    1 + cone
}

/// One submission of the binned pipeline: consecutive scans, and the blocks of some or
/// all of the tiles they touch.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BinnedPlan {
    pub scans: Range<usize>,
    /// The tiles of this submission, in order of first touch.
    pub tiles: Vec<TileCoord>,
    pub blocks: Vec<Block>,
    pub items: Vec<FuseItem>,
    /// Every beam of the scans (cone items index into these).
    pub beams: Vec<QuantBeam>,
    /// Whether this is a later chunk of a batch split by tiles (the earlier chunks
    /// already applied the same scans to other tiles).
    pub continues: bool,
    /// Whether any item is a cone row (the shader variant needs its code).
    pub has_cones: bool,
    /// The flat-loop steps of the busiest block (of a part: the first of each part).
    pub busiest_steps: u64,
    /// Where each part (one dispatch) ends in `blocks`: part `k` is
    /// `blocks[parts[k - 1]..parts[k]]`, run after part `k - 1`; one part unless blocks
    /// are cut into parts. Each part's blocks come busiest first.
    pub parts: Vec<u32>,
    /// Carry slots of the blocks cut into parts (0: none).
    pub carry_slots: u32,
}

impl BinnedPlan {
    /// The blocks of each part, in dispatch order.
    pub fn part_blocks(&self) -> impl Iterator<Item = Range<usize>> + '_ {
        let mut start = 0;
        self.parts.iter().map(move |&end| {
            let r = start..end as usize;
            start = end as usize;
            r
        })
    }
}

/// Limits of one submission.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Most scans (at most [`MAX_SCANS`]).
    pub max_scans: usize,
    pub max_tiles: usize,
    pub max_items: usize,
    /// Items a batch of several scans stops growing at (a scan alone may have up to
    /// `max_items`).
    pub batch_items: usize,
    pub max_beams: usize,
    /// Loop iterations one workgroup may run ([`workgroup_iterations`]); `None` where the
    /// adapter has no loop limit (only llvmpipe has one: [`LOOP_BUDGET`]).
    pub loop_budget: Option<u64>,
}

/// An item's second word of `kind` at biased cell `(x, y)`, with `rest` (a run's
/// [`FuseRay::run_walk`], a cone row's `count << WALK_SHIFT`).
pub fn item_word(kind: u32, x: i32, y: i32, rest: u32) -> u32 {
    debug_assert!((0..32).contains(&x) && (0..32).contains(&y));
    kind | (x as u32) << X_SHIFT | (y as u32) << Y_SHIFT | rest
}

/// An item's `(kind, walk, x, y, new scan)`, `x, y` relative to its block (bias removed).
pub fn item_fields(item: FuseItem) -> (u32, u32, i32, i32, bool) {
    let w = item[1];
    (
        w & 3,
        w >> WALK_SHIFT,
        ((w >> X_SHIFT) & 31) as i32 - OFFSET_BIAS,
        ((w >> Y_SHIFT) & 31) as i32 - OFFSET_BIAS,
        w & NEW_SCAN != 0,
    )
}

/// Steps of the shader's flat loop that one item takes: a run's cells, a cone row's
/// cells (a cone cell's spread is a loop inside its step), a hit's end cell and each
/// cell of its spread square.
pub fn item_steps(item: FuseItem, spread_radius: i32) -> u64 {
    let (kind, walk, ..) = item_fields(item);
    match kind {
        ITEM_HIT if spread_radius > 0 => {
            let side = 2 * spread_radius as u64 + 1;
            1 + side * side
        }
        ITEM_HIT => 1,
        ITEM_RUN => (u32::BITS - walk.leading_zeros()).max(1) as u64,
        _ => walk.max(1) as u64,
    }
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
        let one = crate::fixed::SUBCELL_ONE as i64;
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

    /// Calls `run(cx, cy, steps)` for the walk's free cells inside each block it
    /// crosses, in walk order. Leaving a block through a column keeps the row band, so
    /// only the crossing that changed is recomputed (one division per block).
    pub fn runs(&self, mut run: impl FnMut(i32, i32, u32)) {
        let side = BLOCK_SIDE as i64;
        // The x (y) step count at which the walk leaves the current column (row) band.
        let exit_x = |cx: i64| {
            let x0 = cx.div_euclid(side) * side;
            if self.step_x > 0 {
                x0 + side - self.cx0
            } else {
                self.cx0 - x0 + 1
            }
        };
        let exit_y = |cy: i64| {
            let y0 = cy.div_euclid(side) * side;
            if self.step_y > 0 {
                y0 + side - self.cy0
            } else {
                self.cy0 - y0 + 1
            }
        };
        let (mut s, mut nx, mut ny) = (0i64, 0i64, 0i64);
        let mut exit_nx = exit_x(self.cx0);
        let mut exit_ny = exit_y(self.cy0);
        let mut at_x = self.first_with_x(exit_nx);
        let mut at_y = self.first_with_y(exit_ny);
        while s < self.steps {
            let cx = self.cx0 + self.step_x * nx;
            let cy = self.cy0 + self.step_y * ny;
            let end = at_x.min(at_y).min(self.steps);
            run(cx as i32, cy as i32, (end - s) as u32);
            if end == at_x {
                nx = exit_nx;
                ny = end - exit_nx;
                exit_nx += side;
                at_x = self.first_with_x(exit_nx);
            } else {
                ny = exit_ny;
                nx = end - exit_ny;
                exit_ny += side;
                at_y = self.first_with_y(exit_ny);
            }
            s = end;
        }
    }
}

/// The block holding cell `(cx, cy)`, in block coordinates.
fn block_of(cx: i32, cy: i32) -> (i32, i32) {
    (cx >> BLOCK_BITS, cy >> BLOCK_BITS)
}

/// Every block overlapping the inclusive cell box.
fn blocks_of_box(x0: i32, y0: i32, x1: i32, y1: i32, mut add: impl FnMut((i32, i32))) {
    let (a, b) = block_of(x0, y0);
    let (c, d) = block_of(x1, y1);
    for by in b..=d {
        for bx in a..=c {
            add((bx, by));
        }
    }
}

/// Calls `add(block, item)` for every work item of `beam` (index `index` in its scan, which
/// a cone row's item holds; the new-scan flags are left clear).
pub fn beam_items(
    beam: &QuantBeam,
    index: u32,
    spread_radius: i32,
    add: &mut impl FnMut((i32, i32), FuseItem),
) {
    let r = spread_radius;
    let local = |(bx, by): (i32, i32), x: i32, y: i32| {
        (
            x - bx * BLOCK_SIDE + OFFSET_BIAS,
            y - by * BLOCK_SIDE + OFFSET_BIAS,
        )
    };
    if beam.is_cone() {
        let grow = if beam.is_hit() { r } else { 0 };
        for cy in beam.min_y..=beam.max_y {
            let mut x = beam.min_x;
            while x <= beam.max_x {
                let last = (((x >> BLOCK_BITS) + 1) * BLOCK_SIDE - 1).min(beam.max_x);
                let count = (last - x + 1) as u32;
                blocks_of_box(x - grow, cy - grow, last + grow, cy + grow, |g| {
                    let (lx, ly) = local(g, x, cy);
                    add(
                        g,
                        [index, item_word(ITEM_CONE, lx, ly, count << WALK_SHIFT)],
                    )
                });
                x = last + 1;
            }
        }
        return;
    }
    let ray = FuseRay::of(beam);
    RayWalk::new(beam).runs(|cx, cy, steps| {
        let g = block_of(cx, cy);
        let (lx, ly) = local(g, cx, cy);
        let walk = ray.run_walk(cx, cy, steps);
        add(g, [beam.miss as u32, item_word(ITEM_RUN, lx, ly, walk)])
    });
    if beam.is_hit() {
        let ex = beam.end_x >> SUBCELL_BITS;
        let ey = beam.end_y >> SUBCELL_BITS;
        blocks_of_box(ex - r, ey - r, ex + r, ey + r, |g| {
            let (lx, ly) = local(g, ex, ey);
            add(g, [beam.hit as u32, item_word(ITEM_HIT, lx, ly, 0)])
        });
    }
}

/// The items of a batch being planned, before binning. A block's id is its tile's id
/// times [`TILE_BLOCKS`] plus its index in the tile.
#[derive(Default)]
struct Pending {
    scans_start: usize,
    scans_end: usize,
    beams: Vec<QuantBeam>,
    /// (block id, item).
    entries: Vec<(u32, FuseItem)>,
    /// Where each scan's entries end.
    scan_ends: Vec<usize>,
    tiles: Vec<TileCoord>,
    tile_ids: HashMap<TileCoord, u32>,
    /// Flat-loop steps of each block id's items so far.
    steps: Vec<u64>,
    /// Cone items among the entries.
    cone_items: usize,
    /// The most flat-loop steps of any block so far.
    most: u64,
}

impl Pending {
    fn is_empty(&self) -> bool {
        self.scans_end == self.scans_start
    }

    /// The id of block `(bx, by)`, adding its tile if new; `last` caches the last tile.
    fn block_id(&mut self, (bx, by): (i32, i32), last: &mut (TileCoord, u32)) -> u32 {
        let shift = TILE_BITS - BLOCK_BITS;
        let tile = (bx >> shift, by >> shift);
        if tile != last.0 {
            let next = self.tiles.len() as u32;
            let id = *self.tile_ids.entry(tile).or_insert(next);
            if id == next {
                self.tiles.push(tile);
                self.steps.resize(self.tiles.len() * TILE_BLOCKS, 0);
            }
            *last = (tile, id);
        }
        let mask = (1 << shift) - 1;
        last.1 * TILE_BLOCKS as u32 + ((by & mask) << shift | (bx & mask)) as u32
    }

    /// Adds scan `i`'s items (beam indices within the scan) and beams; returns the most
    /// flat-loop steps any block now has.
    fn add_scan(
        &mut self,
        i: usize,
        items: &[((i32, i32), FuseItem)],
        beams: &[QuantBeam],
        spread_radius: i32,
    ) -> u64 {
        if self.is_empty() {
            self.scans_start = i;
        }
        let base = self.beams.len() as u32;
        let mut last = ((i32::MIN, i32::MIN), 0);
        let mut most = 0;
        for &(g, mut item) in items {
            let id = self.block_id(g, &mut last) as usize;
            let cone = item_fields(item).0 == ITEM_CONE;
            if cone {
                item[0] += base;
            }
            self.steps[id] += item_steps(item, spread_radius);
            most = most.max(self.steps[id]);
            self.cone_items += cone as usize;
            self.entries.push((id as u32, item));
        }
        self.scan_ends.push(self.entries.len());
        self.beams.extend_from_slice(beams);
        self.scans_end = i + 1;
        self.most = self.most.max(most);
        most
    }

    /// Takes back the scan just added (`items` entries, `beams` beams, the tiles after
    /// the first `tiles`), before [`Pending::finish`], which does not read the tile ids.
    fn remove_scan(&mut self, items: usize, beams: usize, tiles: usize, spread_radius: i32) {
        for &(id, item) in &self.entries[self.entries.len() - items..] {
            self.steps[id as usize] -= item_steps(item, spread_radius);
            self.cone_items -= (item_fields(item).0 == ITEM_CONE) as usize;
        }
        self.entries.truncate(self.entries.len() - items);
        self.scan_ends.pop();
        self.tiles.truncate(tiles);
        self.beams.truncate(self.beams.len() - beams);
        self.scans_end -= 1;
    }

    /// Bins the pending items into plans of at most `max_tiles` tiles each, each plan's
    /// blocks busiest first; hands back the entries' storage, empty.
    fn finish(self, max_tiles: usize) -> (Vec<BinnedPlan>, Vec<(u32, FuseItem)>) {
        let Pending {
            scans_start,
            scans_end,
            mut beams,
            mut entries,
            scan_ends,
            tiles,
            steps,
            cone_items,
            ..
        } = self;
        let has_cones = cone_items > 0;
        let max_tiles = max_tiles.max(1);
        let blocks = tiles.len() * TILE_BLOCKS;
        // Counting sort of the entries by block (stable: scan order is kept), flagging
        // each block's first item of a scan.
        let mut start = vec![0u32; blocks + 1];
        for e in &entries {
            start[e.0 as usize + 1] += 1;
        }
        for i in 0..blocks {
            start[i + 1] += start[i];
        }
        let mut next = start.clone();
        let mut last_scan = vec![u32::MAX; blocks];
        let mut sorted: Vec<FuseItem> = vec![[0; 2]; entries.len()];
        let mut scan_from = 0;
        for (scan, &scan_end) in scan_ends.iter().enumerate() {
            for &(id, mut item) in &entries[scan_from..scan_end] {
                let id = id as usize;
                if last_scan[id] != scan as u32 {
                    last_scan[id] = scan as u32;
                    item[1] |= NEW_SCAN;
                }
                sorted[next[id] as usize] = item;
                next[id] += 1;
            }
            scan_from = scan_end;
        }
        entries.clear();
        let chunks = tiles.len().div_ceil(max_tiles).max(1);
        let mut plans = Vec::with_capacity(chunks);
        for c in 0..chunks {
            let t0 = c * max_tiles;
            let t1 = (t0 + max_tiles).min(tiles.len());
            let (b0, b1) = (t0 * TILE_BLOCKS, t1 * TILE_BLOCKS);
            let first = start[b0];
            let items = if chunks == 1 {
                std::mem::take(&mut sorted)
            } else {
                sorted[first as usize..start[b1] as usize].to_vec()
            };
            let side = TILE_SIDE / BLOCK_SIDE;
            let mut blocks: Vec<(u64, Block)> = (b0..b1)
                .filter(|&id| start[id + 1] > start[id])
                .map(|id| {
                    let (tile, b) = (id / TILE_BLOCKS, (id % TILE_BLOCKS) as i32);
                    let (bx, by) = (b % side, b / side);
                    let (tx, ty) = tiles[tile];
                    let block = Block {
                        work_tile: (tile - t0) as u32,
                        in_tile: (by * BLOCK_SIDE * TILE_SIDE + bx * BLOCK_SIDE) as u32,
                        origin_x: tx * TILE_SIDE + bx * BLOCK_SIDE,
                        origin_y: ty * TILE_SIDE + by * BLOCK_SIDE,
                        item_start: start[id] - first,
                        item_count: start[id + 1] - start[id],
                        carry: 0,
                    };
                    (steps[id], block)
                })
                .collect();
            // Busiest first (stable: ties stay in tile order).
            blocks.sort_by_key(|&(steps, _)| std::cmp::Reverse(steps));
            let busiest_steps = blocks.first().map_or(0, |b| b.0);
            let blocks: Vec<Block> = blocks.into_iter().map(|(_, b)| b).collect();
            plans.push(BinnedPlan {
                scans: scans_start..scans_end,
                tiles: tiles[t0..t1].to_vec(),
                items,
                beams: if c + 1 == chunks {
                    std::mem::take(&mut beams)
                } else {
                    beams.clone()
                },
                continues: c > 0,
                has_cones,
                busiest_steps,
                parts: vec![blocks.len() as u32],
                blocks,
                carry_slots: 0,
            });
        }
        (plans, entries)
    }
}

/// Loop iterations of a workgroup whose busiest lane takes `steps` steps of the flat loop
/// in the variant for `cones` and `spread_radius`, bounded from above: every lane runs
/// the loop as long as the busiest (and once more to leave it), every step costing the
/// most any branch can, and then the final apply.
fn workgroup_iterations(steps: u64, cones: bool, spread_radius: i32) -> u64 {
    (steps + 1) * step_iterations(cones, spread_radius) + FIXED_ITERATIONS
}

/// The variant of `shaders/fuse.wgsl` that can run `plan` with fusion `fusion`.
pub fn fuse_variant(plan: &BinnedPlan, fusion: u32, spread_radius: i32) -> FuseVariant {
    FuseVariant {
        fusion,
        cones: plan.has_cones,
        spread: spread_radius > 0,
        carry: plan.carry_slots > 0,
    }
}

/// The most loop iterations any workgroup of `CHUNK_LANES` consecutive blocks of a part
/// of `plan` runs in the shader, bounded from above ([`workgroup_iterations`] of its
/// busiest lane), counted from the items (the planner bounds the plan's busiest block
/// instead, which gives the same; the tests hold the two together).
#[cfg(test)]
pub fn chunk_iterations(plan: &BinnedPlan, spread_radius: i32) -> u64 {
    plan.part_blocks()
        .flat_map(|part| plan.blocks[part].chunks(CHUNK_LANES))
        .map(|chunk| {
            let steps = chunk.iter().map(|b| block_steps(plan, b, spread_radius));
            steps.max().unwrap_or(0)
        })
        .map(|steps| workgroup_iterations(steps, plan.has_cones, spread_radius))
        .max()
        .unwrap_or(0)
}

/// The flat-loop steps of `block`'s items, counted from the items.
#[cfg(test)]
fn block_steps(plan: &BinnedPlan, block: &Block, spread_radius: i32) -> u64 {
    let items = &plan.items[block.item_start as usize..][..block.item_count as usize];
    items.iter().map(|&i| item_steps(i, spread_radius)).sum()
}

/// Every batch of [`BinnedPlanner`] at once.
#[cfg(test)]
pub fn plan_binned(
    scans: &[Vec<QuantBeam>],
    tables: &RasterTables,
    limits: Limits,
) -> Result<Vec<BinnedPlan>, String> {
    let mut planner = BinnedPlanner::new(scans, tables, limits);
    let mut out = Vec::new();
    while let Some(plans) = planner.next_batch() {
        out.extend(plans?);
    }
    Ok(out)
}

/// Plans scans for the binned pipeline, a batch at a time (so that the host can plan a
/// batch while the GPU runs the one before): consecutive scans go into one batch while
/// its tiles, items, beams and loop iterations stay within `limits`; a single scan that
/// touches more tiles than one submission holds is split into chunks of tiles, and
/// blocks over the loop budget are cut into parts. Fails only if one scan's items or
/// beams exceed what one submission holds, or one work item alone would loop longer
/// than the budget allows.
pub struct BinnedPlanner<'a> {
    scans: &'a [Vec<QuantBeam>],
    tables: &'a RasterTables,
    limits: Limits,
    /// The next scan to add.
    next: usize,
    pending: Pending,
    /// The items of the group of scans from `next - next % CUT_GROUP`.
    cut: Vec<Vec<((i32, i32), FuseItem)>>,
}

impl<'a> BinnedPlanner<'a> {
    pub fn new(scans: &'a [Vec<QuantBeam>], tables: &'a RasterTables, limits: Limits) -> Self {
        BinnedPlanner {
            scans,
            tables,
            limits,
            next: 0,
            pending: Pending::default(),
            cut: Vec::new(),
        }
    }

    /// The plans of the next batch (several where its tiles exceed one submission), in
    /// order; `None` after the last; an error ends the planning.
    pub fn next_batch(&mut self) -> Option<Result<Vec<BinnedPlan>, String>> {
        let r = self.tables.spread_radius;
        let limits = self.limits;
        let budget = limits.loop_budget.unwrap_or(u64::MAX);
        let max_scans = limits.max_scans.clamp(1, MAX_SCANS);
        while self.next < self.scans.len() {
            let i = self.next;
            let beams = &self.scans[i];
            // Scans are cut into items in parallel, a group at a time (binning them is
            // serial).
            if i.is_multiple_of(CUT_GROUP) {
                let group = &self.scans[i..(i + CUT_GROUP).min(self.scans.len())];
                self.cut.clear();
                group
                    .par_iter()
                    .map(|beams| {
                        // Room for a lidar scan's items, so that the vector is not regrown.
                        let mut items = Vec::with_capacity(beams.len() * ITEMS_PER_BEAM);
                        for (k, b) in beams.iter().enumerate() {
                            beam_items(b, k as u32, r, &mut |g, item| items.push((g, item)));
                        }
                        items
                    })
                    .collect_into_vec(&mut self.cut);
            }
            let scan_items = std::mem::take(&mut self.cut[i % CUT_GROUP]);
            if scan_items.len() > limits.max_items || beams.len() > limits.max_beams {
                self.next = self.scans.len();
                return Some(Err(format!(
                    "scan {}: {} work items and {} beams, more than one GPU submission holds ({} items, {} beams)",
                    i,
                    scan_items.len(),
                    beams.len(),
                    limits.max_items,
                    limits.max_beams
                )));
            }
            let mut ready = None;
            let pending = &self.pending;
            if !pending.is_empty()
                && (i - pending.scans_start >= max_scans
                    || pending.entries.len() + scan_items.len() > limits.batch_items
                    || pending.beams.len() + beams.len() > limits.max_beams)
            {
                ready = Some(self.finish());
            }
            let tiles_before = self.pending.tiles.len();
            let had_scans = !self.pending.is_empty();
            let iterations = |p: &Pending, steps| workgroup_iterations(steps, p.cone_items > 0, r);
            // A batch already over the budget (its first scan alone was) is cut into
            // parts anyway: it grows up to MAX_PARTS of them.
            let limit = if had_scans && iterations(&self.pending, self.pending.most) > budget {
                budget.saturating_mul(MAX_PARTS / 2)
            } else {
                budget
            };
            let most = self.pending.add_scan(i, &scan_items, beams, r);
            // A scan that would take a block past that, or the batch past the tiles of
            // one submission, starts the next batch (a single scan with more tiles is
            // split by tiles in `finish`, and its blocks over the budget cut into parts).
            if had_scans
                && (iterations(&self.pending, most) > limit
                    || self.pending.tiles.len() > limits.max_tiles)
            {
                self.pending
                    .remove_scan(scan_items.len(), beams.len(), tiles_before, r);
                ready = Some(self.finish());
                self.pending.add_scan(i, &scan_items, beams, r);
            }
            self.next += 1;
            if let Some(plans) = ready {
                if plans.is_err() {
                    self.next = self.scans.len();
                }
                return Some(plans);
            }
        }
        if self.pending.is_empty() {
            return None;
        }
        Some(self.finish())
    }

    /// Bins the pending batch; its entries' storage goes to the next. Blocks over the
    /// loop budget are cut into parts.
    fn finish(&mut self) -> Result<Vec<BinnedPlan>, String> {
        let r = self.tables.spread_radius;
        let (plans, entries) = std::mem::take(&mut self.pending).finish(self.limits.max_tiles);
        self.pending.entries = entries;
        let Some(budget) = self.limits.loop_budget else {
            return Ok(plans);
        };
        plans
            .into_iter()
            .map(|p| {
                if workgroup_iterations(p.busiest_steps, p.has_cones, r) <= budget {
                    return Ok(p);
                }
                let scans = p.scans.clone();
                cut_into_parts(p, budget, r)
                    .map_err(|e| format!("scans {}..{}: {e}", scans.start, scans.end))
            })
            .collect()
    }
}

/// `plan` with its blocks over `budget` cut into parts: each such block's items cut into
/// runs (in order) that each stay within the budget, part `k` holding the `k`-th run of
/// every block cut into that many and, in part 0, the blocks that need no cut. Each cut
/// block gets a carry slot.
fn cut_into_parts(
    mut plan: BinnedPlan,
    budget: u64,
    spread_radius: i32,
) -> Result<BinnedPlan, String> {
    let r = spread_radius;
    let per_step = step_iterations(plan.has_cones, r);
    // Most steps of one part: `workgroup_iterations(cap) <= budget`.
    let cap = (budget.saturating_sub(FIXED_ITERATIONS) / per_step).saturating_sub(1);
    let mut slots = 0u32;
    // Per part: (steps, block).
    let mut parts: Vec<Vec<(u64, Block)>> = vec![Vec::new()];
    for block in &plan.blocks {
        let items = &plan.items[block.item_start as usize..][..block.item_count as usize];
        // The runs of the block's items, each within `cap` steps.
        let mut runs: Vec<(u64, Range<u32>)> = vec![(0, 0..0)];
        for (k, &item) in items.iter().enumerate() {
            let steps = item_steps(item, r);
            if steps > cap {
                return Err(format!(
                    "one work item takes {steps} steps, more than one GPU invocation may \
                     loop ({cap} steps within {budget} loop iterations)"
                ));
            }
            let k = k as u32;
            let last = runs.last_mut().expect("a run");
            if last.0 + steps > cap {
                runs.push((steps, k..k + 1));
            } else {
                last.0 += steps;
                last.1.end = k + 1;
            }
        }
        let n = runs.len();
        let slot = slots;
        slots += (n > 1) as u32;
        if parts.len() < n {
            parts.resize_with(n, Vec::new);
        }
        for (k, (steps, run)) in runs.into_iter().enumerate() {
            let carry = if n == 1 {
                0
            } else {
                let into = if k > 0 { CARRY_IN } else { 0 };
                let out = if k + 1 < n { CARRY_OUT } else { 0 };
                slot << CARRY_SLOT_SHIFT | into | out
            };
            let b = Block {
                item_start: block.item_start + run.start,
                item_count: run.len() as u32,
                carry,
                ..*block
            };
            parts[k].push((steps, b));
        }
    }
    plan.blocks.clear();
    plan.parts.clear();
    plan.busiest_steps = 0;
    for mut part in parts {
        // Busiest first (stable: the blocks keep their order otherwise).
        part.sort_by_key(|&(steps, _)| std::cmp::Reverse(steps));
        plan.busiest_steps = plan.busiest_steps.max(part.first().map_or(0, |p| p.0));
        plan.blocks.extend(part.into_iter().map(|(_, b)| b));
        plan.parts.push(plan.blocks.len() as u32);
    }
    plan.carry_slots = slots;
    Ok(plan)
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
        let mut from_moves = Vec::new();
        let w = RayWalk::new(b);
        let fuse_ray = FuseRay::of(b);
        w.runs(|cx, cy, steps| {
            let block = block_of(cx, cy);
            assert!(steps < 2 * BLOCK_SIDE as u32, "{b:?}");
            // Step the run by the moves the item holds, as the shader does.
            let word = fuse_ray.run_walk(cx, cy, steps);
            let (_, walk, ..) = item_fields([0, word]);
            assert_eq!(u32::BITS - walk.leading_zeros(), steps, "{b:?}");
            let sx = if word & RUN_PLUS_X != 0 { 1 } else { -1 };
            let sy = if word & RUN_PLUS_Y != 0 { 1 } else { -1 };
            let (mut x, mut y) = (cx, cy);
            for i in 0..steps {
                from_moves.push((x, y));
                if walk >> i & 1 != 0 {
                    x += sx;
                } else {
                    y += sy;
                }
            }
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
                assert_eq!(block_of(x, y), block, "{b:?}");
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
        assert_eq!(from_moves, walked, "{b:?}");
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
        assert_eq!(size_of("Block"), std::mem::size_of::<Block>());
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
        assert_eq!(constant("BLOCK_SIDE"), BLOCK_SIDE as i64);
        assert_eq!(constant("BLOCK_BITS"), BLOCK_BITS as i64);
        assert_eq!(constant("BLOCK_CELLS"), BLOCK_CELLS as i64);
        assert_eq!(constant("OFFSET_BIAS"), OFFSET_BIAS as i64);
        assert_eq!(constant("NEW_SCAN"), NEW_SCAN as i64);
        assert_eq!(constant("X_SHIFT"), X_SHIFT as i64);
        assert_eq!(constant("Y_SHIFT"), Y_SHIFT as i64);
        assert_eq!(constant("RUN_PLUS_X"), RUN_PLUS_X as i64);
        assert_eq!(constant("RUN_PLUS_Y"), RUN_PLUS_Y as i64);
        assert_eq!(constant("WALK_SHIFT"), WALK_SHIFT as i64);
        assert_eq!(constant("ITEM_RUN"), ITEM_RUN as i64);
        assert_eq!(constant("ITEM_HIT"), ITEM_HIT as i64);
        assert_eq!(constant("ITEM_CONE"), ITEM_CONE as i64);
        assert_eq!(constant("CARRY_IN"), CARRY_IN as i64);
        assert_eq!(constant("CARRY_OUT"), CARRY_OUT as i64);
        assert_eq!(constant("CARRY_SLOT_SHIFT"), CARRY_SLOT_SHIFT as i64);
        assert_eq!(constant("CARRY_WORDS"), CARRY_WORDS as i64);
        assert_eq!(constant("FUSE_WORKGROUP"), CHUNK_LANES as i64);
        // A spread reaches at most this far out of the block an item is binned to.
        const { assert!(crate::sensor::MAX_SPREAD_RADIUS as i32 <= OFFSET_BIAS) };
        const { assert!(BLOCK_SIDE - 1 + OFFSET_BIAS < 32) };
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
            batch_items: 1 << 20,
            max_beams: 1 << 20,
            loop_budget: Some(LOOP_BUDGET),
        };
        let plans = plan_binned(&scans, &tables, limits).unwrap();
        assert!(plans.len() > 2, "{} plans", plans.len());
        assert!(plans.iter().all(|p| p.tiles.len() <= 8));
        assert!(!plans[0].continues && plans[1].continues);
        for p in &plans {
            for b in &p.blocks {
                assert!((b.work_tile as usize) < p.tiles.len());
                let t = p.tiles[b.work_tile as usize];
                assert_eq!((b.origin_x >> TILE_BITS, b.origin_y >> TILE_BITS), t);
                let (lx, ly) = (b.origin_x & (TILE_SIDE - 1), b.origin_y & (TILE_SIDE - 1));
                assert_eq!(b.in_tile, (ly * TILE_SIDE + lx) as u32);
                assert!(b.item_count >= 1);
                // The two scans are the same: each block holds the same items for
                // each, in scan order, the first of each flagged.
                let items = &p.items[b.item_start as usize..][..b.item_count as usize];
                let starts: Vec<usize> = (0..items.len())
                    .filter(|&k| item_fields(items[k]).4)
                    .collect();
                let per_scan = items.len() / p.scans.len();
                let expected: Vec<usize> = (0..p.scans.len()).map(|k| k * per_scan).collect();
                assert_eq!(starts, expected);
                for k in 1..p.scans.len() {
                    assert_eq!(items[..per_scan], items[k * per_scan..][..per_scan]);
                }
            }
            let items: u32 = p.blocks.iter().map(|b| b.item_count).sum();
            assert_eq!(items as usize, p.items.len());
        }
    }

    /// Scans of `preset` around `poses`, quantized by a mapper of `fusion` (the fuzzy
    /// filter for [`crate::model::Fusion::Fuzzy`]) and `spread`; and the mapper's rule.
    fn quantized(
        preset: &str,
        fusion: crate::model::Fusion,
        spread: Option<crate::sensor::Spread>,
        n: usize,
    ) -> (
        crate::quantize::Quantizer,
        Vec<Vec<QuantBeam>>,
        crate::model::Fusion,
    ) {
        let robot = crate::sensor::Robot::preset(preset).unwrap();
        let beams_per_scan = robot.sensors[0].beam_count().unwrap_or(181);
        let mut c = crate::MapperConfig::new(robot);
        if fusion.is_fuzzy() {
            c.filter = crate::fuzzy::Filter::Fuzzy(crate::fuzzy::FuzzyModel {
                k_empty: 0.35,
                k_occupied: 0.6,
            });
        } else {
            c.fusion = fusion;
        }
        c.spread = spread;
        c.backend = crate::BackendChoice::Cpu;
        let mapper = crate::Mapper::new(c).unwrap();
        let fusion = mapper.fusion();
        let q = mapper.quantizer().clone();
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
        (q, scans, fusion)
    }

    /// A batch is cut where a block would loop too long, and no chunk of lanes exceeds
    /// llvmpipe's loop limit: a thousand scans from one pose.
    #[test]
    fn batches_stay_within_the_loop_budget() {
        let tables = RasterTables {
            weights: vec![],
            spread_radius: 2,
            spread: vec![256; 25],
        };
        let scan: Vec<QuantBeam> = (0..360)
            .map(|k| {
                let a = k as f64 * std::f64::consts::PI / 180.0;
                let len = 256.0 * 200.0;
                ray(100, 100, (len * a.cos()) as i32, (len * a.sin()) as i32)
            })
            .collect();
        let scans = vec![scan; 1000];
        let limits = Limits {
            max_scans: 1024,
            max_tiles: 1 << 20,
            max_items: 1 << 24,
            batch_items: 1 << 24,
            max_beams: 1 << 24,
            loop_budget: Some(LOOP_BUDGET),
        };
        let plans = plan_binned(&scans, &tables, limits).unwrap();
        assert!(plans.len() > 1);
        let mut next = 0;
        for p in &plans {
            assert_eq!(p.scans.start, next);
            next = p.scans.end;
            assert!(chunk_iterations(p, 2) <= LOOP_BUDGET);
            // The planner's bound is the busiest block's, and blocks come busiest first.
            assert_eq!(
                chunk_iterations(p, 2),
                workgroup_iterations(p.busiest_steps, p.has_cones, 2)
            );
            let mut busiest = 0;
            for part in p.part_blocks() {
                let steps: Vec<u64> = p.blocks[part]
                    .iter()
                    .map(|b| block_steps(p, b, 2))
                    .collect();
                busiest = busiest.max(steps[0]);
                assert!(
                    steps.windows(2).all(|w| w[0] >= w[1]),
                    "blocks busiest first"
                );
            }
            assert_eq!(busiest, p.busiest_steps);
        }
        assert_eq!(next, 1000);
    }

    /// The CPU twin of the fuse stage, run on the planner's items (split into chunks of
    /// three tiles, so chunking is exercised), against the serial reference: every fusion
    /// rule and the fuzzy filter, with llvmpipe's loop budget, a budget so small that
    /// blocks of single scans are cut into parts with carried marks, and none.
    #[test]
    fn the_fuse_twin_on_planned_items_equals_the_reference() {
        use crate::model::Fusion;
        let spread = crate::sensor::Spread {
            radius: 2,
            strength: 0.7,
        };
        let fuzzy = Fusion::Fuzzy(crate::fuzzy::FuzzyQuant {
            empty: 0,
            occupied: 0,
        });
        let mut cut = 0;
        for preset in ["lidar", "sonar16", "ir6"] {
            for (fusion, spread) in [
                (Fusion::Max, None),
                (Fusion::Sum, None),
                (Fusion::Max, Some(spread)),
                (Fusion::Sum, Some(spread)),
                (Fusion::Carve, None),
                (Fusion::Carve, Some(spread)),
                (fuzzy, None),
                (fuzzy, Some(spread)),
            ] {
                let (q, scans, fusion) = quantized(preset, fusion, spread, 6);
                let mut reference = crate::reference::ReferenceMap::default();
                for s in &scans {
                    reference.insert_scan(s, q.tables(), q.model(), fusion);
                }
                let mut want = reference.observed_cells();
                want.sort();
                assert!(!want.is_empty());
                for budget in [Some(LOOP_BUDGET), Some(2_000), None] {
                    let limits = Limits {
                        max_scans: 4,
                        max_tiles: 3,
                        max_items: 1 << 20,
                        batch_items: 1 << 20,
                        max_beams: 1 << 20,
                        loop_budget: budget,
                    };
                    let name = format!("{preset} {fusion:?} {spread:?}, budget {budget:?}");
                    let plans = plan_binned(&scans, q.tables(), limits)
                        .unwrap_or_else(|e| panic!("{name}: {e}"));
                    let r = q.tables().spread_radius;
                    for p in &plans {
                        if let Some(b) = budget {
                            assert!(chunk_iterations(p, r) <= b, "{name}");
                        }
                        cut += (p.carry_slots > 0) as usize;
                        assert_eq!(p.parts.len() > 1, p.carry_slots > 0, "{name}");
                        assert_eq!(p.parts.last(), Some(&(p.blocks.len() as u32)));
                    }
                    let (cells, updates) = fuse_all(&plans, &q, fusion);
                    assert_eq!(updates, reference.cell_updates, "{name}");
                    assert_eq!(cells, want, "{name}");
                }
            }
        }
        assert!(cut > 0, "some blocks were cut into parts");
    }

    /// Raw cells as `TileMap::observed_cells` lists them.
    type Cells = Vec<((i32, i32), i32)>;

    /// Runs `plans` in order through the CPU twin on a map of tiles; returns its cells,
    /// sorted, and the cell updates.
    fn fuse_all(
        plans: &[BinnedPlan],
        q: &crate::quantize::Quantizer,
        fusion: crate::model::Fusion,
    ) -> (Cells, u64) {
        use crate::fixed::UNKNOWN;
        use crate::map::TILE_CELLS;
        let mut map: HashMap<TileCoord, Vec<i32>> = HashMap::default();
        let mut updates = 0;
        for p in plans {
            let mut work: Vec<i32> = p
                .tiles
                .iter()
                .flat_map(|t| map.get(t).cloned().unwrap_or(vec![UNKNOWN; TILE_CELLS]))
                .collect();
            updates +=
                crate::cpu::fuse::fuse_plan(p, q.tables(), q.model(), fusion, &mut work).unwrap();
            for (i, t) in p.tiles.iter().enumerate() {
                map.insert(*t, work[i * TILE_CELLS..(i + 1) * TILE_CELLS].to_vec());
            }
        }
        let mut cells: Cells = map
            .iter()
            .flat_map(|(&(tx, ty), c)| {
                c.iter()
                    .enumerate()
                    .filter(|(_, &v)| v != UNKNOWN)
                    .map(move |(i, &v)| {
                        let x = tx * TILE_SIDE + (i as i32 & (TILE_SIDE - 1));
                        let y = ty * TILE_SIDE + (i as i32 >> TILE_BITS);
                        ((x, y), v)
                    })
            })
            .collect();
        cells.sort();
        (cells, updates)
    }
}
