//! The resident tile pool: tiles that stay on the GPU between batches, in fixed-size
//! slots of `TILE_CELLS` `i32`, spread over chunk buffers so that no buffer exceeds the
//! adapter's binding and buffer limits. Chunks are allocated as the pool fills, up to the
//! budget ([`crate::gpu::GpuOptions::pool_budget_bytes`]).
//!
//! A resident tile's host copy in the [`crate::map::TileMap`] is stale while the tile is
//! `dirty` (changed on the GPU since it was last written back). When a batch needs a slot
//! and none is free, the least recently used tile that the batch does not use is evicted:
//! written back to the host if dirty, and its slot reused. With write-through
//! ([`crate::gpu::GpuOptions::write_through`]) no tile is ever dirty: the pool is only a
//! cache of the host map and can be forgotten at any time ([`TilePool::forget_all`]).

use super::context::GpuContext;
use crate::error::Result;
use crate::map::{TileCoord, TILE_CELLS};
use std::collections::{BTreeSet, HashMap};

/// Bytes of one tile slot.
pub const TILE_BYTES: u64 = (TILE_CELLS * 4) as u64;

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
pub struct Taken {
    pub slot: u32,
    /// The evicted tile and whether its contents must be written back first.
    pub evicted: Option<(TileCoord, bool)>,
}

pub struct TilePool {
    chunks: Vec<wgpu::Buffer>,
    chunk_slots: u32,
    budget_slots: u32,
    /// Slots in the chunks allocated so far.
    allocated: u32,
    free: Vec<u32>,
    resident: HashMap<TileCoord, Resident>,
    lru: BTreeSet<(u64, TileCoord)>,
}

impl TilePool {
    /// An empty pool of at most `budget_bytes` (whole tiles; 0 keeps no tile resident).
    pub fn new(ctx: &GpuContext, budget_bytes: u64) -> TilePool {
        let budget_slots = (budget_bytes / TILE_BYTES).min(u32::MAX as u64 / 2) as u32;
        let per_buffer = ctx
            .limits
            .max_buffer_size
            .min(ctx.limits.max_storage_buffer_binding_size)
            / TILE_BYTES;
        let chunk_slots = per_buffer
            .clamp(1, MAX_CHUNK_SLOTS)
            .min(budget_slots.max(1) as u64) as u32;
        TilePool {
            chunks: Vec::new(),
            chunk_slots,
            budget_slots,
            allocated: 0,
            free: Vec::new(),
            resident: HashMap::new(),
            lru: BTreeSet::new(),
        }
    }

    /// The slot of a resident tile.
    pub fn slot(&self, coord: TileCoord) -> Option<u32> {
        self.resident.get(&coord).map(|r| r.slot)
    }

    /// Number of resident tiles.
    pub fn len(&self) -> usize {
        self.resident.len()
    }

    pub fn is_empty(&self) -> bool {
        self.resident.is_empty()
    }

    /// Most tiles the pool may hold.
    pub fn capacity(&self) -> u32 {
        self.budget_slots
    }

    /// The buffer and byte offset of a slot.
    pub fn location(&self, slot: u32) -> (&wgpu::Buffer, u64) {
        let c = slot / self.chunk_slots;
        let i = slot % self.chunk_slots;
        (&self.chunks[c as usize], i as u64 * TILE_BYTES)
    }

    /// Whether two slots are adjacent in the same chunk (for coalesced copies).
    pub fn adjacent(&self, a: u32, b: u32) -> bool {
        b == a + 1 && a / self.chunk_slots == b / self.chunk_slots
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

    /// Allocates chunks so that `wanted` more slots can be handed out without evicting,
    /// as far as the budget allows.
    pub fn reserve(&mut self, ctx: &GpuContext, wanted: usize) -> Result<()> {
        while self.free.len() < wanted && self.allocated < self.budget_slots {
            let n = self.chunk_slots.min(self.budget_slots - self.allocated);
            let label = format!("conegrid.pool.{}", self.chunks.len());
            let buf = ctx.buffer(
                &label,
                n as u64 * TILE_BYTES,
                wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            )?;
            let base = self.chunks.len() as u32 * self.chunk_slots;
            self.chunks.push(buf);
            // Hand out low slots first, so consecutive tiles tend to get adjacent slots.
            self.free.extend((base..base + n).rev());
            self.allocated += n;
        }
        Ok(())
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

    /// Records that `coord` now lives in `slot` (from [`TilePool::take`]); `dirty` as in
    /// [`TilePool::touch`].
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
    /// become free, the chunk buffers stay.
    pub fn forget_all(&mut self) {
        self.resident.clear();
        self.lru.clear();
        self.free.clear();
        // Low slots first, as in `reserve`.
        self.free
            .extend((0..self.chunks.len() as u32).rev().flat_map(|c| {
                let base = c * self.chunk_slots;
                let n = self.chunk_slots.min(self.allocated - base);
                (base..base + n).rev()
            }));
    }

    /// Records that the host copy of `coord` is current.
    pub fn mark_clean(&mut self, coord: TileCoord) {
        if let Some(r) = self.resident.get_mut(&coord) {
            r.dirty = false;
        }
    }
}
