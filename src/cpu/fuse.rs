//! CPU twin of `shaders/fuse.wgsl`, the binned pipeline's one stage, in the shader's
//! shape: per block (an invocation there), its items in scan order are marked one cell
//! step at a time (the shader's flat loop) into the block's fused marks (private memory
//! there); a cell's mark is applied, with its one clamped update for that scan, to the
//! block's copy of its cells when a later scan first reaches the cell, and after the
//! last item; the changed cells go back to the work set at the end. A part of a block
//! cut into parts starts from the marks its carry slot holds and, if another part
//! follows, leaves its marks there unapplied. It runs a
//! [`crate::gpu::binned::BinnedPlan`] on a host copy of the work set, so the planner's
//! items can be held to the CPU path bit for bit without a GPU (the tests of
//! `src/gpu/binned.rs`).

use crate::cpu::mark::mark_cone_cell;
use crate::fixed::weigh;
use crate::fusion::{carve_key, carve_key_evidence, max_key, max_key_evidence};
use crate::fuzzy::fuzzy_key;
use crate::gpu::binned::{
    item_fields, item_steps, BinnedPlan, Block, FuseItem, BLOCK_BITS, BLOCK_CELLS, BLOCK_SIDE,
    CARRY_IN, CARRY_OUT, CARRY_SLOT_SHIFT, CARRY_WORDS, ITEM_CONE, ITEM_HIT, ITEM_RUN, RUN_PLUS_X,
    RUN_PLUS_Y, WALK_SHIFT,
};
use crate::map::{TILE_CELLS, TILE_SIDE};
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};

/// The private memory of one block's invocation: per cell the fused mark of the last scan
/// that reached it, not yet applied (valid where touched), and its value so far (read
/// from the work set at the start, written back at the end); the touched bits, the cells
/// the current scan has reached and the cells updated so far.
struct Scratch<'a> {
    marks: [i32; BLOCK_CELLS],
    values: [i32; BLOCK_CELLS],
    touched: u64,
    current: u64,
    updated: u64,
    block: Block,
    fusion: Fusion,
    model: &'a QuantModel,
    tables: &'a RasterTables,
}

/// A ray's walk from one cell of its run (the shader's `Walk`): the moves left (bit 0:
/// the next step goes in x, else in y); a hit is a walk that stands still at the end
/// cell, with the hit's evidence.
#[derive(Clone, Copy, Default)]
struct Walk {
    cx: i32,
    cy: i32,
    moves: u32,
    step_x: i32,
    step_y: i32,
    occupied: bool,
    evidence: i32,
}

impl Walk {
    /// The walk of run or hit `item` (of `kind`) from its cell `(cx, cy)`.
    fn of(item: FuseItem, kind: u32, cx: i32, cy: i32) -> Walk {
        let run = kind == ITEM_RUN;
        let step = |plus: u32| match (run, item[1] & plus != 0) {
            (false, _) => 0,
            (true, true) => 1,
            (true, false) => -1,
        };
        Walk {
            cx,
            cy,
            moves: item[1] >> WALK_SHIFT,
            step_x: step(RUN_PLUS_X),
            step_y: step(RUN_PLUS_Y),
            occupied: kind == ITEM_HIT,
            evidence: item[0] as i32,
        }
    }

    /// The walk one step on.
    fn step(self) -> Walk {
        let go_x = self.moves & 1 != 0;
        Walk {
            cx: self.cx + if go_x { self.step_x } else { 0 },
            cy: self.cy + if go_x { 0 } else { self.step_y },
            moves: self.moves >> 1,
            ..self
        }
    }
}

impl Scratch<'_> {
    /// Cell `c`'s value after the clamped update by its fused mark `mark`.
    fn marked_value(&self, c: usize, mark: i32) -> i32 {
        let delta = match self.fusion {
            Fusion::Max => max_key_evidence(mark),
            Fusion::Carve => carve_key_evidence(mark),
            Fusion::Sum | Fusion::Fuzzy(_) => mark,
        };
        self.fusion.update(self.model, self.values[c], delta)
    }

    /// Fuses one piece of evidence of the current scan into cell `(cx, cy)` if it lies
    /// in the block; returns whether it did. The cell's first evidence of a scan applies
    /// the mark of the scan before, if any, and replaces it. In the shader's branch-free
    /// shape: outside the block, `c` is some cell of it that is left as it was.
    fn emit(&mut self, cx: i32, cy: i32, occupied: bool, evidence: i32) -> bool {
        let lx = cx.wrapping_sub(self.block.origin_x);
        let ly = cy.wrapping_sub(self.block.origin_y);
        let inside = (lx as u32) < BLOCK_SIDE as u32 && (ly as u32) < BLOCK_SIDE as u32;
        let c = (ly.wrapping_mul(BLOCK_SIDE).wrapping_add(lx) as u32 & (BLOCK_CELLS as u32 - 1))
            as usize;
        let bit = if inside { 1u64 << c } else { 0 };
        let fresh = self.current & bit == 0;
        let seen = self.touched & bit != 0;
        let old = self.marks[c];
        let apply = seen && fresh;
        if apply {
            self.values[c] = self.marked_value(c, old);
        }
        self.updated += apply as u64;
        self.touched |= bit;
        self.current |= bit;
        let old = if fresh { None } else { Some(old) };
        let mark = match self.fusion {
            Fusion::Max => max_key(occupied, evidence).max(old.unwrap_or(i32::MIN)),
            Fusion::Carve => carve_key(occupied, evidence).max(old.unwrap_or(i32::MIN)),
            Fusion::Fuzzy(_) => fuzzy_key(occupied, evidence) | old.unwrap_or(0),
            Fusion::Sum => evidence.wrapping_add(old.unwrap_or(0)),
        };
        if inside {
            self.marks[c] = mark;
        }
        inside
    }

    /// Cell `(cx, cy)` of a cone's row.
    fn mark_cone_cell(&mut self, beam: &QuantBeam, cx: i32, cy: i32) {
        let tables = self.tables;
        mark_cone_cell(beam, cx, cy, tables, &mut |x, y, o, e| {
            self.emit(x, y, o, e);
        });
    }

    /// The update of every cell still holding a mark, written with the block's other
    /// changed cells to the work set; with `keep` (a part that carries its marks to the
    /// next) the marks are not applied, and the cells go back as they are so far.
    fn apply_marks(&mut self, work: &mut [i32], keep: bool) {
        let mut bits = self.touched;
        while bits != 0 {
            let c = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            work[work_index(&self.block, c)] = if keep {
                self.values[c]
            } else {
                self.marked_value(c, self.marks[c])
            };
            self.updated += !keep as u64;
        }
    }

    /// The block's carry slot in `carry`: its marks, touched and current bits.
    fn carry_slot<'c>(&self, carry: &'c mut [i32]) -> &'c mut [i32] {
        let slot = (self.block.carry >> CARRY_SLOT_SHIFT) as usize;
        &mut carry[slot * CARRY_WORDS..][..CARRY_WORDS]
    }

    /// A later part of a block: the marks the part before left.
    fn carry_in(&mut self, carry: &mut [i32]) {
        let slot = self.carry_slot(carry);
        self.marks.copy_from_slice(&slot[..BLOCK_CELLS]);
        let word = |k: usize| slot[BLOCK_CELLS + k] as u32 as u64;
        self.touched = word(0) | word(1) << 32;
        self.current = word(2) | word(3) << 32;
    }

    /// A part that another follows: its marks, unapplied, for that part.
    fn carry_out(&self, carry: &mut [i32]) {
        let (marks, touched, current) = (self.marks, self.touched, self.current);
        let slot = self.carry_slot(carry);
        slot[..BLOCK_CELLS].copy_from_slice(&marks);
        for (k, bits) in [touched, touched >> 32, current, current >> 32]
            .into_iter()
            .enumerate()
        {
            slot[BLOCK_CELLS + k] = bits as u32 as i32;
        }
    }
}

/// Where cell `c` of `block` lies in the work set.
fn work_index(block: &Block, c: usize) -> usize {
    let base = block.work_tile as usize * TILE_CELLS + block.in_tile as usize;
    base + (c >> BLOCK_BITS) * TILE_SIDE as usize + (c & (BLOCK_SIDE as usize - 1))
}

/// Runs `plan` on `work` (its tiles' cells, tile `i` of the plan at `i * TILE_CELLS`), its
/// parts (the shader's dispatches) in order; returns the cell updates, or `Err` if a run
/// left its block.
pub fn fuse_plan(
    plan: &BinnedPlan,
    tables: &RasterTables,
    model: &QuantModel,
    fusion: Fusion,
    work: &mut [i32],
) -> Result<u64, String> {
    // The carry slots of the blocks cut into parts (a buffer of the submission's there).
    let mut carry = vec![0; plan.carry_slots as usize * CARRY_WORDS];
    let carry = carry.as_mut_slice();
    let mut updates = 0u64;
    // The parts' blocks lie one part after the other.
    for block in &plan.blocks {
        let mut s = Scratch {
            marks: [0; BLOCK_CELLS],
            values: std::array::from_fn(|c| work[work_index(block, c)]),
            touched: 0,
            current: 0,
            updated: 0,
            block: *block,
            fusion,
            model,
            tables,
        };
        if block.carry & CARRY_IN != 0 {
            s.carry_in(carry);
        }
        let items: &[FuseItem] =
            &plan.items[block.item_start as usize..][..block.item_count as usize];
        // The shader's flat loop: one cell step per iteration.
        let mut next = items.iter();
        // A cone row's beam, if the item is one.
        let (mut kind, mut cone, mut item, mut left) = (ITEM_RUN, None::<&QuantBeam>, [0; 2], 0u32);
        // A cone row's walk only holds its next cell.
        let mut walk = Walk::default();
        // A hit's spread, after its end cell: the offset of the next neighbour.
        let r = tables.spread_radius;
        let (mut spread_x, mut spread_y) = (0, 0);
        loop {
            if left == 0 {
                let Some(&next_item) = next.next() else { break };
                item = next_item;
                let (k, _, x, y, new_scan) = item_fields(item);
                if new_scan {
                    s.current = 0;
                }
                kind = k;
                cone = (kind == ITEM_CONE).then(|| &plan.beams[item[0] as usize]);
                left = item_steps(item, r) as u32;
                let (x, y) = (block.origin_x + x, block.origin_y + y);
                walk = Walk::of(item, kind, x, y);
                if r > 0 && kind == ITEM_HIT {
                    (spread_x, spread_y) = (-r - 1, -r);
                }
            }
            if let Some(b) = cone {
                s.mark_cone_cell(b, walk.cx, walk.cy);
                walk.cx += 1;
            } else {
                // A run's cell lies in the block (else the plan is wrong); a hit's end
                // cell and spread may not (its item is here for the part that does).
                let (mut cx, mut cy, mut evidence, mut live) =
                    (walk.cx, walk.cy, walk.evidence, true);
                if r > 0 && kind == ITEM_HIT && spread_x >= -r {
                    let side = 2 * r + 1;
                    let weight = tables.spread[((spread_y + r) * side + (spread_x + r)) as usize];
                    cx += spread_x;
                    cy += spread_y;
                    evidence = weigh(walk.evidence, weight);
                    live = weight > 0;
                }
                if live {
                    let marked = s.emit(cx, cy, walk.occupied, evidence);
                    if !marked && kind == ITEM_RUN {
                        return Err(format!("run {item:?} left its block {block:?}"));
                    }
                }
                if r > 0 && kind == ITEM_HIT {
                    spread_x += 1;
                    if spread_x > r {
                        (spread_x, spread_y) = (-r, spread_y + 1);
                    }
                }
                walk = walk.step();
            }
            left -= 1;
        }
        let keep = block.carry & CARRY_OUT != 0;
        s.apply_marks(work, keep);
        if keep {
            s.carry_out(carry);
        }
        updates += s.updated;
    }
    Ok(updates)
}
