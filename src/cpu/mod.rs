//! The CPU backend: rayon over scans for marking, rayon over tiles for applying.
//!
//! Each scan is marked into a dense, tile-aligned scratch window around its beams (no
//! hashing, no allocation per cell): an update marker (a per-window stamp) makes a cell's
//! first mark in a scan recognisable, so each cell gets exactly one fused update per scan,
//! as in Cartographer's `ProbabilityGrid`. The marked cells are then grouped by tile.
//! Applying a batch goes tile by tile, each tile taking its scans in order, so the result
//! is exactly that of applying the scans one after another, whatever the thread count.

pub mod apply;
pub mod mark;

use crate::fusion::{max_key, max_key_evidence};
use crate::map::{cell_in_tile, TileCoord, TileMap, TILE_BITS, TILE_SIDE};
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};
use rayon::prelude::*;
use std::collections::HashMap;

/// One scan's fused updates, grouped by tile.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ScanUpdates {
    /// Tile and the range of `cells`/`evidence` that belongs to it.
    pub tiles: Vec<(TileCoord, u32, u32)>,
    /// Cell index inside the tile ([`cell_in_tile`]).
    pub cells: Vec<u16>,
    /// Fused evidence to add to the cell.
    pub evidence: Vec<i32>,
}

impl ScanUpdates {
    /// Number of cell updates (one per cell marked in the scan).
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
}

/// Per-thread scratch for marking one scan at a time.
#[derive(Default)]
pub struct Scratch {
    marks: Vec<i32>,
    stamps: Vec<u32>,
    touched: Vec<u32>,
    stamp: u32,
    tile_counts: Vec<u32>,
}

/// Marks all beams of one scan and returns its fused updates.
pub fn mark_scan(
    beams: &[QuantBeam],
    tables: &RasterTables,
    fusion: Fusion,
    scratch: &mut Scratch,
) -> ScanUpdates {
    let Some(first) = beams.first() else {
        return ScanUpdates::default();
    };
    let (mut lo_x, mut lo_y, mut hi_x, mut hi_y) =
        (first.min_x, first.min_y, first.max_x, first.max_y);
    for b in beams {
        lo_x = lo_x.min(b.min_x);
        lo_y = lo_y.min(b.min_y);
        hi_x = hi_x.max(b.max_x);
        hi_y = hi_y.max(b.max_y);
    }
    // Tile-aligned window, so cells group into whole tiles.
    let x0 = lo_x & !(TILE_SIDE - 1);
    let y0 = lo_y & !(TILE_SIDE - 1);
    let width = ((hi_x | (TILE_SIDE - 1)) - x0 + 1) as usize;
    let height = ((hi_y | (TILE_SIDE - 1)) - y0 + 1) as usize;
    let area = width * height;
    if scratch.stamps.len() < area {
        scratch.stamps.resize(area, 0);
        scratch.marks.resize(area, 0);
    }
    scratch.stamp = scratch.stamp.wrapping_add(1);
    if scratch.stamp == 0 {
        // A stamp never repeats within 2^32 scans; on wrap-around, forget old stamps.
        scratch.stamps.fill(0);
        scratch.stamp = 1;
    }
    let stamp = scratch.stamp;
    scratch.touched.clear();
    {
        let Scratch {
            marks,
            stamps,
            touched,
            ..
        } = scratch;
        let mut emit = |cx: i32, cy: i32, occupied: bool, evidence: i32| {
            let idx = (cy - y0) as usize * width + (cx - x0) as usize;
            let value = match fusion {
                Fusion::Max => max_key(occupied, evidence),
                Fusion::Sum => evidence,
            };
            if stamps[idx] != stamp {
                stamps[idx] = stamp;
                marks[idx] = value;
                touched.push(idx as u32);
            } else {
                match fusion {
                    Fusion::Max => marks[idx] = marks[idx].max(value),
                    Fusion::Sum => marks[idx] += value,
                }
            }
        };
        for b in beams {
            mark::mark_beam(b, tables, &mut emit);
        }
    }
    // Counting sort of the touched cells by tile.
    let tiles_x = width >> TILE_BITS;
    let tiles_y = height >> TILE_BITS;
    let tile_of_idx = |idx: u32| {
        let (x, y) = (idx as usize % width, idx as usize / width);
        (y >> TILE_BITS) * tiles_x + (x >> TILE_BITS)
    };
    scratch.tile_counts.clear();
    scratch.tile_counts.resize(tiles_x * tiles_y + 1, 0);
    for &idx in &scratch.touched {
        scratch.tile_counts[tile_of_idx(idx) + 1] += 1;
    }
    let mut tiles = Vec::new();
    let mut start = 0u32;
    for t in 0..tiles_x * tiles_y {
        let n = scratch.tile_counts[t + 1];
        scratch.tile_counts[t + 1] = start;
        if n > 0 {
            let coord = (
                (x0 >> TILE_BITS) + (t % tiles_x) as i32,
                (y0 >> TILE_BITS) + (t / tiles_x) as i32,
            );
            tiles.push((coord, start, start + n));
        }
        start += n;
    }
    let total = scratch.touched.len();
    let mut cells = vec![0u16; total];
    let mut evidence = vec![0i32; total];
    for &idx in &scratch.touched {
        let slot = &mut scratch.tile_counts[tile_of_idx(idx) + 1];
        let at = *slot as usize;
        *slot += 1;
        let (x, y) = (idx as usize % width, idx as usize / width);
        cells[at] = cell_in_tile(x0 + x as i32, y0 + y as i32) as u16;
        let m = scratch.marks[idx as usize];
        evidence[at] = match fusion {
            Fusion::Max => max_key_evidence(m),
            Fusion::Sum => m,
        };
    }
    ScanUpdates {
        tiles,
        cells,
        evidence,
    }
}

/// Applies the updates of consecutive scans, in scan order per cell, tiles in parallel.
/// Returns the number of cell updates.
pub fn apply_scans(map: &mut TileMap, scans: &[ScanUpdates], model: &QuantModel) -> u64 {
    let mut work: HashMap<TileCoord, Vec<(u32, u32, u32)>> = HashMap::new();
    let mut order = Vec::new();
    for (s, upd) in scans.iter().enumerate() {
        for &(coord, a, b) in &upd.tiles {
            work.entry(coord)
                .or_insert_with(|| {
                    order.push(coord);
                    Vec::new()
                })
                .push((s as u32, a, b));
        }
    }
    // Allocation order follows first touch, so slots do not depend on hashing.
    let mut jobs: Vec<(usize, Vec<i32>, Vec<(u32, u32, u32)>)> = order
        .iter()
        .map(|coord| {
            let slot = map.slot_or_insert(*coord);
            let cells = std::mem::take(&mut map.tiles_mut()[slot].cells);
            (slot, cells, work.remove(coord).unwrap_or_default())
        })
        .collect();
    let updates: u64 = jobs
        .par_iter_mut()
        .map(|(_, cells, refs)| {
            let mut n = 0u64;
            for &(s, a, b) in refs.iter() {
                let upd = &scans[s as usize];
                let (a, b) = (a as usize, b as usize);
                apply::apply_tile(cells, &upd.cells[a..b], &upd.evidence[a..b], model);
                n += (b - a) as u64;
            }
            n
        })
        .sum();
    for (slot, cells, _) in jobs {
        map.set_tile_cells(slot, cells);
    }
    updates
}

/// Marks a batch of already quantized scans in parallel and applies them in order.
pub fn insert_batch(
    map: &mut TileMap,
    scans: &[Vec<QuantBeam>],
    tables: &RasterTables,
    model: &QuantModel,
    fusion: Fusion,
) -> u64 {
    let updates: Vec<ScanUpdates> = scans
        .par_iter()
        .map_init(Scratch::default, |scratch, beams| {
            mark_scan(beams, tables, fusion, scratch)
        })
        .collect();
    apply_scans(map, &updates, model)
}
