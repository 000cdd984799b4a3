//! Host-side preparation of one planned batch: plain functions over plain data, so that
//! what the engine ([`super::engine`]) records can be checked without a GPU.
//!
//! From a [`BatchPlan`] and the pool's [`Slots`] this decides
//!
//! - the work order: which planned tile sits at which index of the work buffer
//!   ([`WorkOrder`]: uploaded tiles first, in one contiguous write, then resident tiles in
//!   slot order so that their copies coalesce);
//! - what to upload: the tables (cone weights, spread, the batch's lookup table remapped
//!   to work indices), beams, mark work items, per-scan [`ScanParams`] and dispatch sizes
//!   ([`ScanInputs`]), and the host cells of the uploaded tiles ([`upload_cells`]);
//! - which tile goes to which pool slot and what must be read back first
//!   ([`assign_slots`]);
//! - every buffer-to-buffer copy, as [`TileCopy`]s between named buffers ([`Buf`]),
//!   merged where they continue each other ([`coalesce`]);
//! - how large every per-batch buffer must be ([`ScanInputs::buffer_sizes`]);
//! - where the readback buffer holds counters, timestamps and tiles ([`ReadbackLayout`]),
//!   and what the shaders' error bits mean ([`shader_errors`]).

use super::buffers::Role;
use super::layout::{
    fusion_code, MarkItem, ScanParams, CONE_SEGMENT, ERROR_LIST_FULL, ERROR_LOOP_LIMIT,
    ERROR_OUTSIDE_WORK, LOOP_PROBE, PARAMS_STRIDE,
};
use super::plan::BatchPlan;
use super::pool::{Slots, TILE_BYTES};
use crate::fixed::UNKNOWN;
use crate::map::{TileCoord, TileMap, TILE_CELLS};
use crate::model::{Fusion, QuantModel};
use crate::quantize::QuantBeam;

/// A buffer a copy reads or writes, named without wgpu.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Buf {
    /// The batch's work set.
    Work,
    /// The mappable readback buffer.
    Readback,
    /// Pool chunk buffer `n`.
    Chunk(u32),
}

/// One buffer-to-buffer copy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct TileCopy {
    pub src: Buf,
    pub src_off: u64,
    pub dst: Buf,
    pub dst_off: u64,
    pub size: u64,
}

impl TileCopy {
    /// One tile from `src` to `dst`.
    fn tile(src: (Buf, u64), dst: (Buf, u64)) -> TileCopy {
        TileCopy {
            src: src.0,
            src_off: src.1,
            dst: dst.0,
            dst_off: dst.1,
            size: TILE_BYTES,
        }
    }
}

/// Merges copies that continue each other in both source and destination.
pub(crate) fn coalesce(ops: impl IntoIterator<Item = TileCopy>) -> Vec<TileCopy> {
    let mut out: Vec<TileCopy> = Vec::new();
    for op in ops {
        if let Some(last) = out.last_mut() {
            if last.src == op.src
                && last.dst == op.dst
                && last.src_off + last.size == op.src_off
                && last.dst_off + last.size == op.dst_off
            {
                last.size += op.size;
                continue;
            }
        }
        out.push(op);
    }
    out
}

/// Byte offset of work index `j`.
fn work_at(j: usize) -> (Buf, u64) {
    (Buf::Work, j as u64 * TILE_BYTES)
}

/// Byte offset of readback tile `r`, after `base` bytes of other results.
fn readback_at(base: u64, r: usize) -> (Buf, u64) {
    (Buf::Readback, base + r as u64 * TILE_BYTES)
}

/// How a batch's tiles are laid out in the work buffer: `uploads[j]` (an index into the
/// plan's tiles) is at work index `j`, `residents[k] = (plan index, pool slot)` at
/// `uploads.len() + k`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct WorkOrder {
    pub uploads: Vec<usize>,
    pub residents: Vec<(usize, u32)>,
}

impl WorkOrder {
    /// Uploaded tiles (not resident) first, then resident tiles in slot order.
    pub fn new(tiles: &[TileCoord], slots: &Slots) -> WorkOrder {
        let mut uploads = Vec::new();
        let mut residents = Vec::new();
        for (i, &c) in tiles.iter().enumerate() {
            match slots.slot(c) {
                Some(s) => residents.push((i, s)),
                None => uploads.push(i),
            }
        }
        residents.sort_by_key(|&(_, s)| s);
        WorkOrder { uploads, residents }
    }

    /// The work index of every planned tile.
    pub fn work_index(&self) -> Vec<i32> {
        let mut work_of = vec![0i32; self.uploads.len() + self.residents.len()];
        let planned = self
            .uploads
            .iter()
            .chain(self.residents.iter().map(|(i, _)| i));
        for (j, &i) in planned.enumerate() {
            work_of[i] = j as i32;
        }
        work_of
    }

    /// The planned tiles in work order.
    pub fn coords<'a>(&'a self, tiles: &'a [TileCoord]) -> impl Iterator<Item = TileCoord> + 'a {
        let planned = self
            .uploads
            .iter()
            .chain(self.residents.iter().map(|(i, _)| i));
        planned.map(|&i| tiles[i])
    }

    /// Copies of the resident tiles from their slots into the work buffer.
    pub fn resident_copies(&self, slots: &Slots) -> Vec<TileCopy> {
        let base = self.uploads.len();
        coalesce(
            self.residents
                .iter()
                .enumerate()
                .map(|(k, &(_, slot))| TileCopy::tile(slots.location(slot), work_at(base + k))),
        )
    }
}

/// The host cells of the tiles to upload, in work order: a tile the host does not have
/// starts all [`UNKNOWN`].
pub(crate) fn upload_cells(map: &TileMap, tiles: &[TileCoord], order: &WorkOrder) -> Vec<i32> {
    let mut upload: Vec<i32> = Vec::with_capacity(order.uploads.len() * TILE_CELLS);
    for &i in &order.uploads {
        match map.slot(tiles[i]) {
            Some(s) => upload.extend_from_slice(&map.tiles()[s].cells),
            None => upload.resize(upload.len() + TILE_CELLS, UNKNOWN),
        }
    }
    upload
}

/// Where a tile read back to the host comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Src {
    Slot(u32),
    Work(usize),
}

/// The pool's part of storing a batch: what must go back to the host first, and which
/// work tile goes to which slot.
#[derive(Debug, PartialEq, Eq)]
pub(crate) struct Assignment {
    /// (tile, source) of every tile to read back: evicted dirty tiles, and (write-back
    /// only) work tiles the pool has no room for.
    pub reads: Vec<(TileCoord, Src)>,
    /// (work index, slot) of every tile to store.
    pub stores: Vec<(usize, u32)>,
}

/// Gives every work tile of batch `stamp` a pool slot where the budget allows, evicting
/// least recently used tiles of earlier batches (the chunks for `order.uploads` must be
/// reserved first). `dirty`: the stored tiles are not on the host yet (write-back); with
/// write-through they are, and nothing is ever dirty.
pub(crate) fn assign_slots(
    slots: &mut Slots,
    stamp: u64,
    dirty: bool,
    tiles: &[TileCoord],
    order: &WorkOrder,
) -> Assignment {
    for &(i, _) in &order.residents {
        slots.touch(tiles[i], stamp, dirty);
    }
    let mut reads: Vec<(TileCoord, Src)> = Vec::new();
    let mut stores: Vec<(usize, u32)> = Vec::new();
    for (j, &i) in order.uploads.iter().enumerate() {
        let coord = tiles[i];
        match slots.take(stamp) {
            Some(t) => {
                if let Some((evicted, true)) = t.evicted {
                    reads.push((evicted, Src::Slot(t.slot)));
                }
                stores.push((j, t.slot));
                slots.insert(coord, t.slot, stamp, dirty);
            }
            None if dirty => reads.push((coord, Src::Work(j))),
            None => {}
        }
    }
    for (k, &(_, slot)) in order.residents.iter().enumerate() {
        stores.push((order.uploads.len() + k, slot));
    }
    Assignment { reads, stores }
}

impl Assignment {
    /// Copies of the work tiles into their slots, in slot order.
    pub fn store_copies(&self, slots: &Slots) -> Vec<TileCopy> {
        let mut stores = self.stores.clone();
        stores.sort_by_key(|&(_, slot)| slot);
        coalesce(
            stores
                .iter()
                .map(|&(j, slot)| TileCopy::tile(work_at(j), slots.location(slot))),
        )
    }

    /// Copies of the tiles to read back into the readback buffer, `r`-th tile at
    /// `r * TILE_BYTES`.
    pub fn read_copies(&self, slots: &Slots) -> Vec<TileCopy> {
        coalesce(self.reads.iter().enumerate().map(|(r, &(_, src))| {
            let from = match src {
                Src::Slot(s) => slots.location(s),
                Src::Work(j) => work_at(j),
            };
            TileCopy::tile(from, readback_at(0, r))
        }))
    }
}

/// Copies of pool slots into the readback buffer, `r`-th tile at `r * TILE_BYTES`.
pub(crate) fn slot_reads(tiles: &[(TileCoord, u32)], slots: &Slots) -> Vec<TileCopy> {
    coalesce(
        tiles
            .iter()
            .enumerate()
            .map(|(r, &(_, slot))| TileCopy::tile(slots.location(slot), readback_at(0, r))),
    )
}

/// What every batch's scans share: set once per engine.
#[derive(Clone, Debug)]
pub(crate) struct ScanRules {
    pub fusion: Fusion,
    pub model: QuantModel,
    pub spread_radius: i32,
    /// Cone weights then the spread table: the fixed start of the tables buffer.
    pub table_data: Vec<i32>,
    /// Where the spread table starts in `table_data`.
    pub spread_offset: u32,
    /// Invocations per workgroup of `conegrid.mark` and `conegrid.apply`.
    pub mark_workgroup: u32,
    pub apply_workgroup: u32,
}

/// What a batch uploads besides tiles, and how large each dispatch is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ScanInputs {
    /// Cone weights, spread table, then the batch's lookup table in work indices.
    pub tables: Vec<i32>,
    pub beams: Vec<QuantBeam>,
    pub items: Vec<MarkItem>,
    /// One [`ScanParams`] per scan at [`PARAMS_STRIDE`] bytes apart.
    pub params: Vec<u8>,
    /// Workgroups of the mark and the apply dispatch of every scan.
    pub dispatch: Vec<(u32, u32)>,
    /// Capacity of the touched-cell list: the largest per-scan bound.
    pub list_capacity: u32,
}

impl ScanRules {
    /// The inputs of `plan`'s scans (of `scans`), its tiles laid out as `order` says.
    pub fn inputs(
        &self,
        scans: &[Vec<QuantBeam>],
        plan: &BatchPlan,
        order: &WorkOrder,
    ) -> ScanInputs {
        let work_of = order.work_index();
        let lut_offset = self.table_data.len() as u32;
        let mut tables = self.table_data.clone();
        tables.extend(
            plan.lut
                .iter()
                .map(|&e| if e < 0 { -1 } else { work_of[e as usize] }),
        );
        let nscans = plan.scans.len();
        let mut beams: Vec<QuantBeam> = Vec::new();
        let mut items: Vec<MarkItem> = Vec::new();
        let mut params = vec![0u8; nscans * PARAMS_STRIDE as usize];
        let list_capacity = plan.bounds.iter().copied().max().unwrap_or(0).max(1);
        let mut dispatch = Vec::with_capacity(nscans);
        for (k, s) in plan.scans.clone().enumerate() {
            let item_offset = items.len() as u32;
            for b in &scans[s] {
                let index = beams.len() as u32;
                beams.push(*b);
                if b.is_cone() {
                    // Row-major over the box, CONE_SEGMENT columns per item (plan::mark_items).
                    let rows = (b.max_y - b.min_y + 1) as u32;
                    let segments = ((b.max_x - b.min_x + 1) as u32).div_ceil(CONE_SEGMENT as u32);
                    for row in 0..rows {
                        items.extend((0..segments).map(|seg| [index, (row << 16) | seg]));
                    }
                } else {
                    items.push([index, 0]);
                }
            }
            let item_count = items.len() as u32 - item_offset;
            let fuzzy = match self.fusion {
                Fusion::Fuzzy(q) => q,
                Fusion::Max | Fusion::Sum | Fusion::Carve => crate::fuzzy::FuzzyQuant {
                    empty: 0,
                    occupied: 0,
                },
            };
            let p = ScanParams {
                item_offset,
                item_count,
                scan: k as u32,
                fusion: fusion_code(self.fusion),
                lut_x0: plan.lut_x0,
                lut_y0: plan.lut_y0,
                lut_w: plan.lut_w,
                lut_h: plan.lut_h,
                spread_radius: self.spread_radius,
                lut_offset,
                spread_offset: self.spread_offset,
                list_capacity,
                prior: self.model.prior,
                clamp_min: self.model.clamp_min,
                clamp_max: self.model.clamp_max,
                loop_probe: LOOP_PROBE,
                fuzzy_empty: fuzzy.empty,
                fuzzy_occupied: fuzzy.occupied,
                pad0: 0,
                pad1: 0,
            };
            let at = k * PARAMS_STRIDE as usize;
            params[at..at + std::mem::size_of::<ScanParams>()]
                .copy_from_slice(bytemuck::bytes_of(&p));
            dispatch.push((
                item_count.div_ceil(self.mark_workgroup),
                plan.bounds[k].div_ceil(self.apply_workgroup),
            ));
        }
        ScanInputs {
            tables,
            beams,
            items,
            params,
            dispatch,
            list_capacity,
        }
    }
}

impl ScanInputs {
    /// Bytes every per-batch buffer needs for these inputs, a work set of `work_tiles`
    /// tiles and the readback `layout`.
    pub fn buffer_sizes(&self, work_tiles: usize, layout: &ReadbackLayout) -> [(Role, u64); 10] {
        let work_bytes = work_tiles as u64 * TILE_BYTES;
        let bytes = |n: usize| n as u64;
        [
            (Role::Work, work_bytes),
            (Role::Marks, work_bytes),
            (Role::Touched, work_bytes),
            (Role::List, self.list_capacity as u64 * 4),
            (Role::Counters, layout.counters_bytes),
            (Role::Params, bytes(self.params.len())),
            (
                Role::Beams,
                bytes(std::mem::size_of_val(self.beams.as_slice())),
            ),
            (
                Role::Tables,
                bytes(std::mem::size_of_val(self.tables.as_slice())),
            ),
            (
                Role::Items,
                bytes(std::mem::size_of_val(self.items.as_slice())),
            ),
            (Role::Readback, layout.bytes),
        ]
    }
}

/// Where a batch's results lie in the readback buffer: the per-scan counters (error
/// word first), then the two timestamps, then (write-through) the work set; each part at
/// a 256-byte boundary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ReadbackLayout {
    pub counters_bytes: u64,
    pub timestamps_at: u64,
    pub tiles_at: u64,
    /// Bytes of the whole readback.
    pub bytes: u64,
}

impl ReadbackLayout {
    pub fn new(scans: usize, timed: bool, work_tiles: Option<usize>) -> ReadbackLayout {
        let align = |n: u64| n.next_multiple_of(256);
        let counters_bytes = (1 + scans as u64) * 4;
        let timestamps_at = align(counters_bytes);
        let tiles_at = timestamps_at + if timed { 256 } else { 0 };
        let bytes = tiles_at + work_tiles.map_or(0, |n| n as u64 * TILE_BYTES);
        ReadbackLayout {
            counters_bytes,
            timestamps_at,
            tiles_at,
            bytes,
        }
    }

    /// The work set's copy into the readback.
    pub fn work_copy(&self, work_tiles: usize) -> TileCopy {
        TileCopy {
            size: work_tiles as u64 * TILE_BYTES,
            ..TileCopy::tile(work_at(0), readback_at(self.tiles_at, 0))
        }
    }
}

/// What the shaders' error word means, or `None` if it is clear.
pub(crate) fn shader_errors(word: u32) -> Option<String> {
    let what: Vec<&str> = [
        (
            ERROR_OUTSIDE_WORK,
            "a beam reached a tile outside the planned work set",
        ),
        (
            ERROR_LIST_FULL,
            "a scan marked more cells than its planned bound",
        ),
        (
            ERROR_LOOP_LIMIT,
            "a mark invocation was cut off by the driver's loop limit",
        ),
    ]
    .into_iter()
    .filter(|&(bit, _)| word & bit != 0)
    .map(|(_, text)| text)
    .collect();
    (word != 0).then(|| what.join("; "))
}

/// A dispatch of `groups` workgroups as `(x, y)` with `x <= max_per_dimension`.
pub(crate) fn grid(groups: u32, max_per_dimension: u32) -> (u32, u32) {
    if groups <= max_per_dimension {
        (groups, 1)
    } else {
        (max_per_dimension, groups.div_ceil(max_per_dimension))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::layout::FUSION_SUM;
    use bytemuck::Zeroable;

    fn slots_with(resident: &[(TileCoord, u64)], budget_tiles: u64) -> Slots {
        let mut s = Slots::new(budget_tiles * TILE_BYTES, 4);
        while let Some(n) = s.next_chunk(budget_tiles as usize) {
            s.add_chunk(n);
        }
        for &(c, stamp) in resident {
            let t = s.take(stamp).unwrap();
            s.insert(c, t.slot, stamp, true);
        }
        s
    }

    #[test]
    fn uploads_come_first_then_residents_in_slot_order() {
        let s = slots_with(&[((5, 5), 1), ((1, 1), 1), ((3, 3), 1)], 4);
        // Slots: (5,5) -> 0, (1,1) -> 1, (3,3) -> 2.
        let tiles = [(3, 3), (9, 9), (5, 5), (8, 8), (1, 1)];
        let order = WorkOrder::new(&tiles, &s);
        assert_eq!(order.uploads, [1, 3]);
        assert_eq!(order.residents, [(2, 0), (4, 1), (0, 2)]);
        assert_eq!(order.work_index(), [4, 0, 2, 1, 3]);
        let coords: Vec<_> = order.coords(&tiles).collect();
        assert_eq!(coords, [(9, 9), (8, 8), (5, 5), (1, 1), (3, 3)]);
        // Slots 0..=2 are adjacent in chunk 0, work indices 2..=4 too: one copy.
        assert_eq!(
            order.resident_copies(&s),
            [TileCopy {
                src: Buf::Chunk(0),
                src_off: 0,
                dst: Buf::Work,
                dst_off: 2 * TILE_BYTES,
                size: 3 * TILE_BYTES
            }]
        );
    }

    #[test]
    fn copies_merge_only_where_both_sides_continue() {
        let t = |src: (Buf, u64), dst: (Buf, u64)| TileCopy::tile(src, dst);
        let ops = [
            t((Buf::Chunk(0), 0), work_at(0)),
            t((Buf::Chunk(0), TILE_BYTES), work_at(1)),
            // Next chunk: no merge across buffers.
            t((Buf::Chunk(1), 2 * TILE_BYTES), work_at(2)),
            t((Buf::Chunk(1), 3 * TILE_BYTES), work_at(3)),
            // A gap in the destination.
            t((Buf::Chunk(1), 4 * TILE_BYTES), work_at(5)),
        ];
        let merged = coalesce(ops);
        let sizes: Vec<u64> = merged.iter().map(|c| c.size / TILE_BYTES).collect();
        assert_eq!(sizes, [2, 2, 1]);
        assert_eq!(merged[1].src, Buf::Chunk(1));
    }

    #[test]
    fn write_back_evicts_dirty_tiles_and_returns_what_does_not_fit() {
        // Two slots, both held by batch 1; batch 2 needs three new tiles.
        let mut s = slots_with(&[((0, 0), 1), ((1, 0), 1)], 2);
        let tiles = [(7, 0), (8, 0), (9, 0)];
        let order = WorkOrder::new(&tiles, &s);
        let a = assign_slots(&mut s, 2, true, &tiles, &order);
        assert_eq!(
            a.reads,
            [
                ((0, 0), Src::Slot(0)),
                ((1, 0), Src::Slot(1)),
                ((9, 0), Src::Work(2))
            ]
        );
        assert_eq!(a.stores, [(0, 0), (1, 1)]);
        assert_eq!(s.slot((7, 0)), Some(0));
        assert_eq!(s.slot((9, 0)), None);
        let reads = a.read_copies(&s);
        assert_eq!(
            reads.len(),
            2,
            "the two slots merge, the work tile does not"
        );
        assert_eq!(reads[0].size, 2 * TILE_BYTES);
        assert_eq!(
            (reads[1].src, reads[1].src_off, reads[1].dst_off),
            (Buf::Work, 2 * TILE_BYTES, 2 * TILE_BYTES)
        );
        assert_eq!(a.store_copies(&s).len(), 1);
    }

    #[test]
    fn write_through_stores_what_fits_and_reads_nothing() {
        let mut s = slots_with(&[((0, 0), 1)], 2);
        let tiles = [(0, 0), (5, 0), (6, 0)];
        let order = WorkOrder::new(&tiles, &s);
        let a = assign_slots(&mut s, 2, false, &tiles, &order);
        assert!(a.reads.is_empty());
        // (5,0) gets the free slot; (6,0) finds none (the resident one is in use).
        assert_eq!(a.stores, [(0, 1), (2, 0)]);
        assert_eq!(s.slot((5, 0)), Some(1));
        assert_eq!(s.slot((6, 0)), None);
    }

    #[test]
    fn inputs_remap_the_lookup_table_and_split_cones_into_items() {
        let rules = ScanRules {
            fusion: Fusion::Sum,
            model: QuantModel {
                hit: 10,
                miss: -5,
                clamp_min: -100,
                clamp_max: 100,
                prior: 0,
            },
            spread_radius: 0,
            table_data: vec![7, 7, 7],
            spread_offset: 2,
            mark_workgroup: 64,
            apply_workgroup: 64,
        };
        let ray = QuantBeam::zeroed();
        let cone = QuantBeam {
            flags: crate::quantize::BEAM_CONE,
            min_x: 0,
            max_x: CONE_SEGMENT, // two segments
            min_y: 0,
            max_y: 2, // three rows
            ..QuantBeam::zeroed()
        };
        let scans = vec![vec![ray], vec![cone, ray]];
        let plan = BatchPlan {
            scans: 0..2,
            tiles: vec![(0, 0), (1, 0)],
            lut_x0: 0,
            lut_y0: 0,
            lut_w: 3,
            lut_h: 1,
            lut: vec![0, 1, -1],
            bounds: vec![10, 200],
        };
        let order = WorkOrder {
            uploads: vec![1],
            residents: vec![(0, 4)],
        };
        let inputs = rules.inputs(&scans, &plan, &order);
        assert_eq!(inputs.tables, [7, 7, 7, 1, 0, -1]);
        assert_eq!(inputs.beams.len(), 3);
        assert_eq!(inputs.items.len(), 1 + 6 + 1);
        assert_eq!(inputs.items[1..4], [[1, 0], [1, 1], [1, 1 << 16]]);
        assert_eq!(inputs.dispatch, [(1, 1), (1, 4)]);
        assert_eq!(inputs.list_capacity, 200);
        let second: ScanParams = bytemuck::pod_read_unaligned(
            &inputs.params[PARAMS_STRIDE as usize..][..std::mem::size_of::<ScanParams>()],
        );
        assert_eq!((second.item_offset, second.item_count), (1, 7));
        assert_eq!(
            (second.scan, second.fusion, second.lut_offset),
            (1, FUSION_SUM, 3)
        );
        let layout = ReadbackLayout::new(2, false, None);
        let sizes = inputs.buffer_sizes(2, &layout);
        let size = |r: Role| sizes.iter().find(|(role, _)| *role == r).unwrap().1;
        assert_eq!(size(Role::Marks), 2 * TILE_BYTES);
        assert_eq!(size(Role::List), 800);
        assert_eq!(size(Role::Items), 8 * 8);
        assert_eq!(
            size(Role::Beams),
            3 * std::mem::size_of::<QuantBeam>() as u64
        );
        assert_eq!(size(Role::Params), 2 * PARAMS_STRIDE);
    }

    #[test]
    fn readback_parts_are_aligned_and_sized() {
        let l = ReadbackLayout::new(3, true, Some(2));
        assert_eq!(l.counters_bytes, 16);
        assert_eq!((l.timestamps_at, l.tiles_at), (256, 512));
        assert_eq!(l.bytes, 512 + 2 * TILE_BYTES);
        assert_eq!(l.work_copy(2).dst_off, 512);
        assert_eq!(l.work_copy(2).size, 2 * TILE_BYTES);
        let untimed = ReadbackLayout::new(300, false, None);
        assert_eq!((untimed.tiles_at, untimed.bytes), (1280, 1280));
    }

    #[test]
    fn error_bits_are_named_and_dispatches_fit_the_grid() {
        assert_eq!(shader_errors(0), None);
        let both = shader_errors(ERROR_OUTSIDE_WORK | ERROR_LOOP_LIMIT).unwrap();
        assert!(
            both.contains("outside") && both.contains("loop limit"),
            "{both}"
        );
        assert_eq!(grid(10, 65535), (10, 1));
        assert_eq!(grid(65536, 65535), (65535, 2));
    }

    #[test]
    fn missing_host_tiles_upload_as_unknown() {
        let mut map = TileMap::new();
        let s = map.slot_or_insert((2, 2));
        map.set_tile_cells(s, vec![5; TILE_CELLS]);
        let order = WorkOrder {
            uploads: vec![1, 0],
            residents: vec![],
        };
        let cells = upload_cells(&map, &[(2, 2), (3, 3)], &order);
        assert_eq!(cells.len(), 2 * TILE_CELLS);
        assert!(cells[..TILE_CELLS].iter().all(|&c| c == UNKNOWN));
        assert!(cells[TILE_CELLS..].iter().all(|&c| c == 5));
    }
}
