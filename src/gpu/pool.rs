//! The resident tile pool: tiles that stay on the GPU between batches, in fixed-size
//! slots of `TILE_CELLS` `i32`, spread over chunk buffers so that no buffer exceeds the
//! adapter's binding and buffer limits. Chunks are allocated as the pool fills, up to the
//! budget ([`crate::gpu::GpuOptions::pool_budget_bytes`]).
//!
//! The bookkeeping ([`Slots`]: which tile is in which slot, least recently used order,
//! dirty flags) is plain data, unit-tested without a GPU; [`TilePool`] adds the chunk
//! buffers it describes.
//!
//! A resident tile's host copy in the [`crate::map::TileMap`] is stale while the tile is
//! `dirty` (changed on the GPU since it was last written back). When a batch needs a slot
//! and none is free, the least recently used tile that the batch does not use is evicted:
//! written back to the host if dirty, and its slot reused. With write-through
//! ([`crate::gpu::GpuOptions::write_through`]) no tile is ever dirty: the pool is only a
//! cache of the host map and can be forgotten at any time ([`Slots::forget_all`]).

use super::batch::Buf;
use super::context::{GpuContext, GpuResult};
use crate::map::{TileCoord, TILE_CELLS};
use std::collections::{BTreeSet, HashMap};

/// Bytes of one tile slot.
pub(crate) const TILE_BYTES: u64 = (TILE_CELLS * 4) as u64;

/// Most slots in one chunk buffer (64 MiB).
const MAX_CHUNK_SLOTS: u64 = 4096;

#[derive(Clone, Copy, Debug)]
struct Resident {
    slot: u32,
    /// Batch stamp of the last use.
    stamp: u64,
    /// Changed on the GPU since the host copy was written.
    dirty: bool,
}

/// A slot taken for a tile, and the tile that had it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Taken {
    pub slot: u32,
    /// The evicted tile and whether its contents must be written back first.
    pub evicted: Option<(TileCoord, bool)>,
}

/// Which tile lives in which slot, and which slots are free: the pool without its
/// buffers.
#[derive(Debug)]
pub(crate) struct Slots {
    chunk_slots: u32,
    budget_slots: u32,
    /// Chunks allocated so far, and the slots in them.
    chunks: u32,
    allocated: u32,
    free: Vec<u32>,
    resident: HashMap<TileCoord, Resident>,
    lru: BTreeSet<(u64, TileCoord)>,
}

impl Slots {
    /// No chunk yet; at most `budget_bytes` (whole tiles; 0 keeps no tile resident), in
    /// chunks of at most `per_buffer_slots` slots.
    pub fn new(budget_bytes: u64, per_buffer_slots: u64) -> Slots {
        let budget_slots = (budget_bytes / TILE_BYTES).min(u32::MAX as u64 / 2) as u32;
        let chunk_slots = per_buffer_slots
            .clamp(1, MAX_CHUNK_SLOTS)
            .min(budget_slots.max(1) as u64) as u32;
        Slots {
            chunk_slots,
            budget_slots,
            chunks: 0,
            allocated: 0,
            free: Vec::new(),
            resident: HashMap::new(),
            lru: BTreeSet::new(),
        }
    }

    /// Slots of the next chunk to allocate so that `wanted` slots are free, if one is
    /// needed and the budget allows it.
    pub fn next_chunk(&self, wanted: usize) -> Option<u32> {
        (self.free.len() < wanted && self.allocated < self.budget_slots)
            .then(|| self.chunk_slots.min(self.budget_slots - self.allocated))
    }

    /// Records that the chunk [`Slots::next_chunk`] asked for exists now.
    pub fn add_chunk(&mut self, slots: u32) {
        let base = self.chunks * self.chunk_slots;
        self.chunks += 1;
        // Hand out low slots first, so consecutive tiles tend to get adjacent slots.
        self.free.extend((base..base + slots).rev());
        self.allocated += slots;
    }

    /// The slot of a resident tile.
    pub fn slot(&self, coord: TileCoord) -> Option<u32> {
        self.resident.get(&coord).map(|r| r.slot)
    }

    /// Number of resident tiles.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.resident.len()
    }

    /// Most tiles the pool may hold.
    #[cfg(test)]
    pub fn capacity(&self) -> u32 {
        self.budget_slots
    }

    /// The chunk buffer and byte offset of a slot.
    pub fn location(&self, slot: u32) -> (Buf, u64) {
        let c = slot / self.chunk_slots;
        let i = slot % self.chunk_slots;
        (Buf::Chunk(c), i as u64 * TILE_BYTES)
    }

    /// Marks a resident tile as used by batch `stamp`; `dirty`: changed on the GPU and not
    /// (yet) written back.
    pub fn touch(&mut self, coord: TileCoord, stamp: u64, dirty: bool) {
        if let Some(r) = self.resident.get_mut(&coord) {
            self.lru.remove(&(r.stamp, coord));
            r.stamp = stamp;
            r.dirty |= dirty;
            self.lru.insert((stamp, coord));
        }
    }

    /// A slot for a tile of batch `stamp`: a free one, else the least recently used tile
    /// not used by this batch is evicted. `None` if every slot is in use by this batch (or
    /// the budget is zero): the tile must go back to the host instead.
    pub fn take(&mut self, stamp: u64) -> Option<Taken> {
        if let Some(slot) = self.free.pop() {
            return Some(Taken {
                slot,
                evicted: None,
            });
        }
        let &(s, coord) = self.lru.iter().next()?;
        if s >= stamp {
            return None;
        }
        self.lru.remove(&(s, coord));
        let r = self.resident.remove(&coord)?;
        Some(Taken {
            slot: r.slot,
            evicted: Some((coord, r.dirty)),
        })
    }

    /// Records that `coord` now lives in `slot` (from [`Slots::take`]); `dirty` as in
    /// [`Slots::touch`].
    pub fn insert(&mut self, coord: TileCoord, slot: u32, stamp: u64, dirty: bool) {
        self.resident.insert(coord, Resident { slot, stamp, dirty });
        self.lru.insert((stamp, coord));
    }

    /// Resident tiles whose host copy is stale, with their slots, in slot order.
    pub fn dirty(&self) -> Vec<(TileCoord, u32)> {
        let mut v: Vec<_> = self
            .resident
            .iter()
            .filter(|(_, r)| r.dirty)
            .map(|(&c, r)| (c, r.slot))
            .collect();
        v.sort_by_key(|&(_, s)| s);
        v
    }

    /// Whether some resident tile's host copy is stale.
    pub fn has_dirty(&self) -> bool {
        self.resident.values().any(|r| r.dirty)
    }

    /// Forgets every resident tile without writing anything back: all allocated slots
    /// become free, the chunks stay.
    pub fn forget_all(&mut self) {
        self.resident.clear();
        self.lru.clear();
        self.free.clear();
        // Low slots first, as in `add_chunk`.
        self.free.extend((0..self.chunks).rev().flat_map(|c| {
            let base = c * self.chunk_slots;
            let n = self.chunk_slots.min(self.allocated - base);
            (base..base + n).rev()
        }));
    }

    /// Forgets one resident tile without writing it back; its slot becomes free. Returns
    /// whether it was resident.
    pub fn forget(&mut self, coord: TileCoord) -> bool {
        match self.resident.remove(&coord) {
            Some(r) => {
                self.lru.remove(&(r.stamp, coord));
                self.free.push(r.slot);
                true
            }
            None => false,
        }
    }

    /// Records that the host copy of `coord` is current.
    pub fn mark_clean(&mut self, coord: TileCoord) {
        if let Some(r) = self.resident.get_mut(&coord) {
            r.dirty = false;
        }
    }
}

/// [`Slots`] and the chunk buffers they describe.
pub(crate) struct TilePool {
    pub slots: Slots,
    chunks: Vec<wgpu::Buffer>,
}

impl TilePool {
    /// An empty pool of at most `budget_bytes`, in chunks the adapter can bind.
    pub fn new(ctx: &GpuContext, budget_bytes: u64) -> TilePool {
        let per_buffer = ctx
            .limits
            .max_buffer_size
            .min(ctx.limits.max_storage_buffer_binding_size)
            / TILE_BYTES;
        TilePool {
            slots: Slots::new(budget_bytes, per_buffer),
            chunks: Vec::new(),
        }
    }

    /// Allocates chunks so that `wanted` more slots can be handed out without evicting,
    /// as far as the budget allows.
    pub fn reserve(&mut self, ctx: &GpuContext, wanted: usize) -> GpuResult<()> {
        while let Some(n) = self.slots.next_chunk(wanted) {
            let label = format!("conegrid.pool.{}", self.chunks.len());
            let buf = ctx.buffer(
                &label,
                n as u64 * TILE_BYTES,
                wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            )?;
            self.chunks.push(buf);
            self.slots.add_chunk(n);
        }
        Ok(())
    }

    /// Chunk buffer `c` (from [`Slots::location`]).
    pub fn chunk(&self, c: u32) -> &wgpu::Buffer {
        &self.chunks[c as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(tiles: u64, per_chunk: u64) -> Slots {
        Slots::new(tiles * TILE_BYTES, per_chunk)
    }

    /// Gives every tile a slot as a batch would, growing the chunks first.
    fn fill(s: &mut Slots, coords: &[TileCoord], stamp: u64) -> Vec<Taken> {
        while let Some(n) = s.next_chunk(coords.len()) {
            s.add_chunk(n);
        }
        coords
            .iter()
            .map(|&c| {
                let t = s.take(stamp).expect("a slot");
                s.insert(c, t.slot, stamp, true);
                t
            })
            .collect()
    }

    #[test]
    fn chunks_grow_up_to_the_budget_and_hand_out_adjacent_slots() {
        let mut s = pool(5, 2);
        assert_eq!(s.capacity(), 5);
        assert_eq!(s.next_chunk(0), None);
        let taken = fill(&mut s, &[(0, 0), (1, 0), (2, 0)], 1);
        let slots: Vec<u32> = taken.iter().map(|t| t.slot).collect();
        // Two chunks were needed; the newest is handed out first, low slots first.
        assert_eq!(slots, [2, 3, 0]);
        assert_eq!(s.location(3), (Buf::Chunk(1), TILE_BYTES));
        while let Some(n) = s.next_chunk(10) {
            s.add_chunk(n);
        }
        assert_eq!(s.allocated, 5, "the last chunk is cut to the budget");
    }

    #[test]
    fn eviction_takes_the_least_recently_used_tile_of_an_earlier_batch() {
        let mut s = pool(2, 4);
        fill(&mut s, &[(0, 0), (1, 0)], 1);
        s.touch((0, 0), 2, false);
        let t = s.take(3).unwrap();
        assert_eq!(t.evicted, Some(((1, 0), true)));
        s.insert((2, 0), t.slot, 3, false);
        // Both remaining tiles are in use by batch 3 or later: nothing to evict.
        s.touch((0, 0), 3, false);
        assert_eq!(s.take(3), None);
        assert_eq!(s.dirty(), [((0, 0), 0)]);
        s.mark_clean((0, 0));
        assert!(!s.has_dirty());
    }

    #[test]
    fn a_zero_budget_keeps_nothing() {
        let mut s = pool(0, 4);
        assert_eq!(s.next_chunk(3), None);
        assert_eq!(s.take(1), None);
    }

    #[test]
    fn forgetting_frees_slots_without_a_write_back() {
        let mut s = pool(3, 4);
        fill(&mut s, &[(0, 0), (1, 0), (2, 0)], 1);
        assert!(s.forget((1, 0)));
        assert!(!s.forget((1, 0)));
        assert_eq!(s.len(), 2);
        assert_eq!(s.slot((1, 0)), None);
        let dirty: Vec<TileCoord> = s.dirty().into_iter().map(|(c, _)| c).collect();
        assert_eq!(dirty, [(0, 0), (2, 0)]);
        // Its slot is handed out again, with nothing to evict.
        assert_eq!(
            s.take(2),
            Some(Taken {
                slot: 1,
                evicted: None
            })
        );
        s.forget_all();
        assert_eq!(s.len(), 0);
        assert_eq!(s.free, [2, 1, 0]);
    }
}
