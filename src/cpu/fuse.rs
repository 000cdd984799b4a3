//! CPU twin of `shaders/fuse.wgsl`, the binned pipeline's one stage, in the shader's
//! shape: per region (a workgroup there), per group (one scan's items in that region), every item is
//! marked into the region's fused marks and touched bits (workgroup memory there), then
//! every touched cell gets its one clamped update and its mark is reset. It runs a
//! [`crate::gpu::binned::BinnedPlan`] on a host copy of the work set, so the planner's
//! items can be held to the CPU path bit for bit without a GPU (the tests of
//! `src/gpu/binned_tests.rs`).

use crate::cpu::mark::{mark_cone_cell, mark_spread};
use crate::fixed::{SUBCELL_BITS, SUBCELL_ONE};
use crate::fusion::{carve_key, carve_key_evidence, max_key, max_key_evidence};
use crate::fuzzy::fuzzy_key;
use crate::gpu::binned::{
    BinnedPlan, FuseItem, Region, ITEM_CONE, ITEM_HIT, REGION_CELLS, REGION_COLS, REGION_ROWS,
};
use crate::map::TILE_CELLS;
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};

/// The workgroup memory of one region: fused marks, touched bits, and the list of cells
/// in first-mark order (a ring of [`REGION_CELLS`] entries there; here each group's list
/// starts empty, which is the same entries).
struct Scratch<'a> {
    marks: Vec<i32>,
    touched: Vec<u32>,
    list: Vec<u16>,
    region: Region,
    fusion: Fusion,
    tables: &'a RasterTables,
}

impl Scratch<'_> {
    /// Fuses one piece of evidence into cell `(cx, cy)` if it lies in the region; returns
    /// whether it did.
    fn emit(&mut self, cx: i32, cy: i32, occupied: bool, evidence: i32) -> bool {
        let lx = cx - self.region.origin_x;
        let ly = cy - self.region.origin_y;
        if lx < 0 || ly < 0 || lx >= REGION_COLS || ly >= REGION_ROWS {
            return false;
        }
        let c = (ly * REGION_COLS + lx) as usize;
        match self.fusion {
            Fusion::Max => self.marks[c] = self.marks[c].max(max_key(occupied, evidence)),
            Fusion::Carve => self.marks[c] = self.marks[c].max(carve_key(occupied, evidence)),
            Fusion::Fuzzy(_) => self.marks[c] |= fuzzy_key(occupied, evidence),
            Fusion::Sum => self.marks[c] = self.marks[c].wrapping_add(evidence),
        }
        let bit = 1 << (c & 31);
        if self.touched[c >> 5] & bit == 0 {
            self.touched[c >> 5] |= bit;
            self.list.push(c as u16);
        }
        true
    }

    /// A ray's run: `steps` cells of the walk from `(cx, cy)`, with the walk's decision
    /// variable recomputed there (wrapping, as the shader's `i32`). Returns false if a
    /// cell fell outside the region (a planning error).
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

    /// A ray's hit: the end cell and its spread, where they lie in the region.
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
        let kind = item[1] & 0xff;
        let count = item[1] >> 8;
        let (x, y) = (item[2] as i32, item[3] as i32);
        if kind == ITEM_HIT {
            self.mark_hit(beam);
        } else if kind == ITEM_CONE {
            self.mark_cone_row(beam, x, y, count);
        } else {
            return self.mark_run(beam, x, y, count);
        }
        true
    }
}

/// Runs `plan` on `work` (its tiles' cells, tile `i` of the plan at `i * TILE_CELLS`);
/// returns the cell updates, or `Err` if a run left its region.
pub fn fuse_plan(
    plan: &BinnedPlan,
    tables: &RasterTables,
    model: &QuantModel,
    fusion: Fusion,
    work: &mut [i32],
) -> Result<u64, String> {
    let mut updates = 0u64;
    for region in &plan.regions {
        let mut s = Scratch {
            marks: vec![0; REGION_CELLS],
            touched: vec![0; REGION_CELLS / 32],
            list: Vec::with_capacity(REGION_CELLS),
            region: *region,
            fusion,
            tables,
        };
        let groups =
            region.group_start as usize..(region.group_start + region.group_count) as usize;
        for g in &plan.groups[groups] {
            for item in &plan.items[g[0] as usize..(g[0] + g[1]) as usize] {
                if !s.mark_item(&plan.beams, *item) {
                    return Err(format!("a run of {item:?} left its region {region:?}"));
                }
            }
            // The shader's barrier; then the invocations share the listed cells.
            for c in std::mem::take(&mut s.list) {
                let c = c as usize;
                s.touched[c >> 5] &= !(1 << (c & 31));
                let mut delta = std::mem::take(&mut s.marks[c]);
                match fusion {
                    Fusion::Max => delta = max_key_evidence(delta),
                    Fusion::Carve => delta = carve_key_evidence(delta),
                    Fusion::Sum | Fusion::Fuzzy(_) => {}
                }
                let idx = region.work_tile as usize * TILE_CELLS
                    + region.row0 as usize * REGION_COLS as usize
                    + c;
                work[idx] = fusion.update(model, work[idx], delta);
                updates += 1;
            }
            debug_assert!(s.touched.iter().all(|&w| w == 0));
        }
    }
    Ok(updates)
}
