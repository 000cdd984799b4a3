//! CPU twin of `shaders/fuse.wgsl`, the binned pipeline's one stage, in the shader's
//! shape: per block (an invocation there), its items in scan order are marked into the
//! block's fused marks and touched bits (private memory there); where the scan changes,
//! and after the last item, every touched cell gets its one clamped update. It runs a
//! [`crate::gpu::binned::BinnedPlan`] on a host copy of the work set, so the planner's
//! items can be held to the CPU path bit for bit without a GPU (the tests of
//! `src/gpu/binned.rs`).

use crate::cpu::mark::{mark_cone_cell, mark_spread};
use crate::fixed::{SUBCELL_BITS, SUBCELL_ONE};
use crate::fusion::{carve_key, carve_key_evidence, max_key, max_key_evidence};
use crate::fuzzy::fuzzy_key;
use crate::gpu::binned::{
    item_fields, BinnedPlan, Block, FuseItem, BLOCK_BITS, BLOCK_CELLS, BLOCK_SIDE, ITEM_CONE,
    ITEM_HIT,
};
use crate::map::{TILE_CELLS, TILE_SIDE};
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};

/// The private memory of one block's invocation: fused marks (valid where touched) and
/// touched bits.
struct Scratch<'a> {
    marks: [i32; BLOCK_CELLS],
    touched: [u32; BLOCK_CELLS / 32],
    block: Block,
    fusion: Fusion,
    tables: &'a RasterTables,
}

impl Scratch<'_> {
    /// Fuses one piece of evidence into cell `(cx, cy)` if it lies in the block; returns
    /// whether it did.
    fn emit(&mut self, cx: i32, cy: i32, occupied: bool, evidence: i32) -> bool {
        let lx = cx - self.block.origin_x;
        let ly = cy - self.block.origin_y;
        if lx < 0 || ly < 0 || lx >= BLOCK_SIDE || ly >= BLOCK_SIDE {
            return false;
        }
        let c = (ly * BLOCK_SIDE + lx) as usize;
        let bit = 1 << (c & 31);
        let first = self.touched[c >> 5] & bit == 0;
        self.touched[c >> 5] |= bit;
        let old = if first { None } else { Some(self.marks[c]) };
        self.marks[c] = match self.fusion {
            Fusion::Max => max_key(occupied, evidence).max(old.unwrap_or(i32::MIN)),
            Fusion::Carve => carve_key(occupied, evidence).max(old.unwrap_or(i32::MIN)),
            Fusion::Fuzzy(_) => fuzzy_key(occupied, evidence) | old.unwrap_or(0),
            Fusion::Sum => evidence.wrapping_add(old.unwrap_or(0)),
        };
        true
    }

    /// A ray's run: `steps` cells of the walk from `(cx, cy)`, with the walk's decision
    /// variable recomputed there (wrapping, as the shader's `i32`). Returns false if a
    /// cell fell outside the block (a planning error).
    fn mark_run(&mut self, beam: &QuantBeam, cx: i32, cy: i32, steps: u32) -> bool {
        let dx = beam.end_x - beam.origin_x;
        let dy = beam.end_y - beam.origin_y;
        let adx = dx.abs();
        let ady = dy.abs();
        let step_x = if dx > 0 { 1 } else { -1 };
        let step_y = if dy > 0 { 1 } else { -1 };
        let frac_x = beam.origin_x & (SUBCELL_ONE - 1);
        let frac_y = beam.origin_y & (SUBCELL_ONE - 1);
        let to_x = if dx > 0 { SUBCELL_ONE - frac_x } else { frac_x };
        let to_y = if dy > 0 {
            SUBCELL_ONE - frac_y
        } else if dy == 0 {
            SUBCELL_ONE
        } else {
            frac_y
        };
        let d_step_x = SUBCELL_ONE * ady;
        let d_step_y = SUBCELL_ONE * adx;
        let nx = (cx - (beam.origin_x >> SUBCELL_BITS)) * step_x;
        let ny = (cy - (beam.origin_y >> SUBCELL_BITS)) * step_y;
        let mut d = (to_x * ady - to_y * adx)
            .wrapping_add(nx.wrapping_mul(d_step_x))
            .wrapping_sub(ny.wrapping_mul(d_step_y));
        let (mut x, mut y) = (cx, cy);
        let mut inside = true;
        for _ in 0..steps {
            inside &= self.emit(x, y, false, beam.miss);
            let go_x = d < 0;
            if go_x {
                x += step_x;
            } else {
                y += step_y;
            }
            d += if go_x { d_step_x } else { -d_step_y };
        }
        inside
    }

    /// A ray's hit: the end cell and its spread, where they lie in the block.
    fn mark_hit(&mut self, beam: &QuantBeam) {
        let ex = beam.end_x >> SUBCELL_BITS;
        let ey = beam.end_y >> SUBCELL_BITS;
        self.emit(ex, ey, true, beam.hit);
        let tables = self.tables;
        mark_spread(ex, ey, beam.hit, tables, &mut |x, y, o, e| {
            self.emit(x, y, o, e);
        });
    }

    /// `count` cells of one cone row from `(first_x, cy)`.
    fn mark_cone_row(&mut self, beam: &QuantBeam, first_x: i32, cy: i32, count: u32) {
        let tables = self.tables;
        for cx in first_x..first_x + count as i32 {
            mark_cone_cell(beam, cx, cy, tables, &mut |x, y, o, e| {
                self.emit(x, y, o, e);
            });
        }
    }

    fn mark_item(&mut self, beams: &[QuantBeam], item: FuseItem) -> bool {
        let beam = &beams[item[0] as usize];
        let (kind, count, x, y, _) = item_fields(item);
        let (x, y) = (self.block.origin_x + x, self.block.origin_y + y);
        if kind == ITEM_HIT {
            self.mark_hit(beam);
        } else if kind == ITEM_CONE {
            self.mark_cone_row(beam, x, y, count);
        } else {
            return self.mark_run(beam, x, y, count);
        }
        true
    }

    /// The scan's clamped update of every touched cell, touched bits cleared; returns
    /// the cells updated.
    fn apply_scan(&mut self, model: &QuantModel, work: &mut [i32]) -> u64 {
        let mut updated = 0;
        let base = self.block.work_tile as usize * TILE_CELLS + self.block.in_tile as usize;
        for w in 0..self.touched.len() {
            let mut bits = std::mem::take(&mut self.touched[w]);
            while bits != 0 {
                let c = w * 32 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let delta = match self.fusion {
                    Fusion::Max => max_key_evidence(self.marks[c]),
                    Fusion::Carve => carve_key_evidence(self.marks[c]),
                    Fusion::Sum | Fusion::Fuzzy(_) => self.marks[c],
                };
                let idx =
                    base + (c >> BLOCK_BITS) * TILE_SIDE as usize + (c & (BLOCK_SIDE as usize - 1));
                work[idx] = self.fusion.update(model, work[idx], delta);
                updated += 1;
            }
        }
        updated
    }
}

/// Runs `plan` on `work` (its tiles' cells, tile `i` of the plan at `i * TILE_CELLS`);
/// returns the cell updates, or `Err` if a run left its block.
pub fn fuse_plan(
    plan: &BinnedPlan,
    tables: &RasterTables,
    model: &QuantModel,
    fusion: Fusion,
    work: &mut [i32],
) -> Result<u64, String> {
    let mut updates = 0u64;
    for block in &plan.blocks {
        let mut s = Scratch {
            marks: [0; BLOCK_CELLS],
            touched: [0; BLOCK_CELLS / 32],
            block: *block,
            fusion,
            tables,
        };
        let items = &plan.items[block.item_start as usize..][..block.item_count as usize];
        let mut scan = items.first().map(|&i| item_fields(i).4);
        for &item in items {
            let s_item = item_fields(item).4;
            if Some(s_item) != scan {
                updates += s.apply_scan(model, work);
                scan = Some(s_item);
            }
            if !s.mark_item(&plan.beams, item) {
                return Err(format!("a run of {item:?} left its block {block:?}"));
            }
        }
        updates += s.apply_scan(model, work);
    }
    Ok(updates)
}
