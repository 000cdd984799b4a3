//! Host-side preparation of one planned submission: plain functions over plain data, so
//! that what the engine ([`super::engine`]) records can be checked without a GPU.
//!
//! From a plan's tiles ([`super::binned::BinnedPlan`]) and the pool's [`Slots`] this
//! decides
//!
//! - the work order: which planned tile sits at which index of the work buffer
//!   ([`WorkOrder`]: uploaded tiles first, in one contiguous write, then resident tiles in
//!   slot order so that their copies coalesce), and the host cells of the uploaded tiles
//!   ([`upload_cells`]);
//! - which tile goes to which pool slot and what must be read back first
//!   ([`assign_slots`]);
//! - every buffer-to-buffer copy, as [`TileCopy`]s between named buffers ([`Buf`]),
//!   merged where they continue each other ([`coalesce`]);
//! - where the readback buffer holds counters, timestamps and tiles ([`ReadbackLayout`]),
//!   and what the shader's error bits mean ([`shader_errors`]).

use super::layout::{ERROR_LOOP_LIMIT, ERROR_OUTSIDE_WORK};
use super::pool::{Slots, TILE_BYTES};
use crate::fixed::UNKNOWN;
use crate::map::{TileCoord, TileMap, TILE_CELLS};
use crate::model::{Fusion, QuantModel};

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
    /// Cone weights then the spread table: the tables buffer.
    pub table_data: Vec<i32>,
    /// Where the spread table starts in `table_data`.
    pub spread_offset: u32,
}

/// Where a batch's results lie in the readback buffer: the counters (the error word and
/// the batch's cell updates), then the two timestamps, then (write-through) the work set;
/// each part at a 256-byte boundary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ReadbackLayout {
    pub counters_bytes: u64,
    pub timestamps_at: u64,
    pub tiles_at: u64,
    /// Bytes of the whole readback.
    pub bytes: u64,
}

impl ReadbackLayout {
    pub fn new(timed: bool, work_tiles: Option<usize>) -> ReadbackLayout {
        let align = |n: u64| n.next_multiple_of(256);
        let counters_bytes = 2 * 4;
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

/// What the shader's error word means, or `None` if it is clear.
pub(crate) fn shader_errors(word: u32) -> Option<String> {
    let what: Vec<&str> = [
        (
            ERROR_OUTSIDE_WORK,
            "a beam reached a tile outside the planned work set",
        ),
        (
            ERROR_LOOP_LIMIT,
            "a fuse invocation was cut off by the driver's loop limit",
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
    fn readback_parts_are_aligned_and_sized() {
        let l = ReadbackLayout::new(true, Some(2));
        assert_eq!(l.counters_bytes, 8);
        assert_eq!((l.timestamps_at, l.tiles_at), (256, 512));
        assert_eq!(l.bytes, 512 + 2 * TILE_BYTES);
        assert_eq!(l.work_copy(2).dst_off, 512);
        assert_eq!(l.work_copy(2).size, 2 * TILE_BYTES);
        let untimed = ReadbackLayout::new(false, None);
        assert_eq!((untimed.tiles_at, untimed.bytes), (256, 256));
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
