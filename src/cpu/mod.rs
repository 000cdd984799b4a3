//! The CPU backend: rayon over scans for marking, rayon over tiles for applying.
//!
//! Each scan is marked into a dense, tile-aligned scratch window around its beams (no
//! hashing, no allocation per cell): a non-zero mark makes a cell's first mark in a scan
//! recognisable, so each cell gets exactly one fused update per scan, as with the update
//! marker of Cartographer's `ProbabilityGrid`. The marked cells are then grouped by tile.
//! Applying a batch goes tile by tile, each tile taking its scans in order, so the result
//! is exactly that of applying the scans one after another, whatever the thread count.

pub mod apply;
pub mod mark;

use crate::fusion::{max_key, max_key_evidence};
use crate::map::{TileCoord, TileMap, TILE_BITS, TILE_SIDE};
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
///
/// The window holds one `i32` mark per cell and is all zero between scans: a scan's
/// cells are reset as they are read out, so no clearing pass and no stamp is needed, and
/// a cell costs 4 bytes of cache. Marks are non-zero exactly for cells touched in the
/// current scan: `max` keys are positive, `sum` marks are stored as `2·sum + 1`.
#[derive(Default)]
pub struct Scratch {
    window: Vec<i32>,
    /// Window index of each cell marked in this scan, in first-mark order.
    touched: Vec<u32>,
    /// The fused evidence of each touched cell, read out of the window.
    evidence: Vec<i32>,
    tile_counts: Vec<u32>,
}

/// Fuses marks into the scratch window; `SUM` picks the fusion rule at compile time. The
/// window's width is a power of two, so an index splits into row and column by shifts.
struct WindowMarker<'a, const SUM: bool> {
    window: &'a mut [i32],
    /// Room for every cell the scan can mark; the first `count` entries are used.
    touched: &'a mut [u32],
    count: usize,
    x0: i32,
    y0: i32,
    width_bits: u32,
}

impl<const SUM: bool> mark::Marker for WindowMarker<'_, SUM> {
    type Cursor = usize;

    #[inline(always)]
    fn cursor(&self, cx: i32, cy: i32) -> usize {
        (((cy - self.y0) as usize) << self.width_bits) + (cx - self.x0) as usize
    }

    #[inline(always)]
    fn step(&self, at: usize, go_x: bool, step_x: i32, step_y: i32) -> usize {
        let delta = if go_x {
            step_x as isize
        } else {
            (step_y as isize) << self.width_bits
        };
        at.wrapping_add_signed(delta)
    }

    #[inline(always)]
    fn mark_at(&mut self, idx: usize, occupied: bool, evidence: i32) {
        let cell = &mut self.window[idx];
        let old = *cell;
        *cell = if SUM {
            // 2·sum + 1: the low bit says "touched" even when the sum is 0.
            old + (evidence << 1) + (old == 0) as i32
        } else {
            old.max(max_key(occupied, evidence))
        };
        // Written unconditionally, kept only for a first mark: no branch on data.
        self.touched[self.count] = idx as u32;
        self.count += (old == 0) as usize;
    }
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
    // A tile-aligned window, so cells group into whole tiles, with a power-of-two width.
    let x0 = lo_x & !(TILE_SIDE - 1);
    let y0 = lo_y & !(TILE_SIDE - 1);
    let width = (((hi_x | (TILE_SIDE - 1)) - x0 + 1) as usize).next_power_of_two();
    let width_bits = width.trailing_zeros();
    let height = ((hi_y | (TILE_SIDE - 1)) - y0 + 1) as usize;
    let area = width * height;
    if scratch.window.len() < area {
        // Grow geometrically: windows grow a little at a time as a robot enters larger
        // spaces.
        scratch.window.resize(area.next_power_of_two(), 0);
    }
    // Room for every cell the scan can mark, plus the one slot the unconditional write
    // after the last first-mark needs.
    let bound: u64 = beams
        .iter()
        .map(|b| b.max_cells(tables.spread_radius))
        .sum();
    let room = (bound.min(area as u64) + 1) as usize;
    if scratch.touched.len() < room {
        scratch.touched.resize(room, 0);
    }
    let Scratch {
        window, touched, ..
    } = scratch;
    let (window, touched) = (&mut window[..], &mut touched[..]);
    let count;
    macro_rules! mark_all {
        ($sum:literal) => {{
            let mut m = WindowMarker::<$sum> {
                window,
                touched,
                count: 0,
                x0,
                y0,
                width_bits,
            };
            for b in beams {
                mark::mark_beam(b, tables, &mut m);
            }
            count = m.count;
        }};
    }
    match fusion {
        Fusion::Max => mark_all!(false),
        Fusion::Sum => mark_all!(true),
    }
    // Counting sort of the touched cells by tile. The first pass reads each cell's mark
    // out of the window (resetting it), and rewrites its entry as `tile rank << 12 |
    // index in tile`; the second only scatters. Row, column and tile come from shifts:
    // the width, and so the number of tile columns, is a power of two.
    let tiles_x = width >> TILE_BITS;
    let tiles_y = height >> TILE_BITS;
    let col_mask = (width - 1) as u32;
    let row_to_rank = width_bits - TILE_BITS;
    let side_mask = (TILE_SIDE - 1) as u32;
    let in_tile_bits = 2 * TILE_BITS;
    scratch.tile_counts.clear();
    scratch.tile_counts.resize(tiles_x * tiles_y + 1, 0);
    if scratch.evidence.len() < count {
        scratch.evidence.resize(room, 0);
    }
    for (entry, ev) in scratch.touched[..count]
        .iter_mut()
        .zip(&mut scratch.evidence[..count])
    {
        let idx = *entry;
        let (row, col) = (idx >> width_bits, idx & col_mask);
        let rank = ((row >> TILE_BITS) << row_to_rank) | (col >> TILE_BITS);
        scratch.tile_counts[rank as usize + 1] += 1;
        // x0 and y0 are tile-aligned, so window offsets inside a tile are cell offsets.
        *entry = (rank << in_tile_bits) | ((row & side_mask) << TILE_BITS) | (col & side_mask);
        let m = std::mem::take(&mut scratch.window[idx as usize]);
        *ev = match fusion {
            Fusion::Max => max_key_evidence(m),
            Fusion::Sum => m >> 1,
        };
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
    let mut cells = vec![0u16; count];
    let mut evidence = vec![0i32; count];
    let in_tile_mask = (1u32 << in_tile_bits) - 1;
    for (&p, &ev) in scratch.touched[..count]
        .iter()
        .zip(&scratch.evidence[..count])
    {
        let slot = &mut scratch.tile_counts[(p >> in_tile_bits) as usize + 1];
        let at = *slot as usize;
        *slot += 1;
        cells[at] = (p & in_tile_mask) as u16;
        evidence[at] = ev;
    }
    ScanUpdates {
        tiles,
        cells,
        evidence,
    }
}

/// One tile's share of a batch: its slot, its cells (taken out of the map while the
/// batch is applied) and `(scan, start, end)` ranges of that scan's updates.
type TileJob = (usize, Vec<i32>, Vec<(u32, u32, u32)>);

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
    let mut jobs: Vec<TileJob> = order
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
    thread_local! {
        // One scratch window per worker thread, reused across scans and batches: a fresh
        // window per rayon job would zero megabytes each time.
        static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
    }
    let updates: Vec<ScanUpdates> = scans
        .par_iter()
        .map(|beams| SCRATCH.with(|s| mark_scan(beams, tables, fusion, &mut s.borrow_mut())))
        .collect();
    apply_scans(map, &updates, model)
}
