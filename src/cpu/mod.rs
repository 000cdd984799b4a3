//! The CPU backend: rayon workers mark scans in parallel and apply them in scan order.
//!
//! Each scan is marked into a dense, tile-aligned scratch window around its beams (no
//! hashing, no allocation per cell): a non-zero mark makes a cell's first mark in a scan
//! recognisable, so each cell gets exactly one fused update per scan, as with the update
//! marker of Cartographer's `ProbabilityGrid`. The marked cells are then read out in
//! first-mark order, in runs of one tile, and applied one of two ways:
//!
//! - on small pools, the thread that marked a scan applies it straight from its window
//!   as soon as the scan before it is in the map (`insert_pipelined`);
//! - on larger pools, where that serial step would hold the threads back, scans are read
//!   out into update lists and a batch is applied with its tiles dealt out to the
//!   threads, each applying its tiles' runs scan after scan (`apply_scans`).
//!
//! Either way every cell sees the scans in order, so the result is exactly that of
//! applying them one after another, whatever the thread count.

pub(crate) mod apply;
pub(crate) mod apply_fuzzy;
#[cfg(all(test, feature = "gpu"))]
pub(crate) mod fuse;
pub(crate) mod mark;
pub(crate) mod score;

use crate::fusion::{carve_key, carve_key_evidence, max_key, max_key_evidence};
use crate::fuzzy::fuzzy_key;
use crate::map::{TileCoord, TileMap, TILE_BITS, TILE_CELLS, TILE_SIDE};
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};
use rayon::prelude::*;
use std::collections::HashMap;

/// One scan's fused updates, in the order its beams first marked them, in runs of cells
/// that share a tile.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub(crate) struct ScanUpdates {
    /// The tiles the scan touches, each once, in first-mark order.
    pub tiles: Vec<TileCoord>,
    /// `(tile, end)`: `cells[previous end..end]` lie in `tiles[tile]`.
    pub runs: Vec<(u32, u32)>,
    /// Cell index inside the tile ([`crate::map::cell_in_tile`]).
    pub cells: Vec<u16>,
    /// Fused evidence to add to the cell.
    pub evidence: Vec<i32>,
}

/// Per-thread scratch for marking one scan at a time.
///
/// The window holds one `i32` mark per cell, tile by tile (each tile row-major, as in the
/// map), and is all zero between scans: a scan's cells are reset as they are read out, so
/// no clearing pass and no stamp is needed, and a cell costs 4 bytes of cache. Marks are
/// non-zero exactly for cells touched in the current scan: `max` and `carve` keys are positive, `sum`
/// marks are stored as `2·sum + 1`.
#[derive(Default)]
pub(crate) struct Scratch {
    window: Vec<i32>,
    /// Window index of each cell marked in this scan, in first-mark order.
    touched: Vec<u32>,
    /// Per window tile: its index in the scan's tile list, or `u32::MAX`.
    tile_index: Vec<u32>,
}

/// [`WindowMarker`]'s fusion rules, chosen at compile time.
const MARK_MAX: u8 = 0;
const MARK_SUM: u8 = 1;
const MARK_CARVE: u8 = 2;
const MARK_FUZZY: u8 = 3;

/// Fuses marks into the scratch window; `RULE` picks the fusion rule at compile time.
///
/// A window index holds a cell's column bits and row bits interleaved in fixed fields:
/// `[tile row | tile column | row in tile | column in tile]`, the number of tile columns
/// being a power of two. So the index of a tile's cell is `tile << 12 | cell_in_tile` and
/// needs no conversion when read out, and a steep ray stays inside one 16 KiB tile for up
/// to 64 cells instead of striding a whole window row per cell (on the Intel and
/// Freiburg-079 logs 20–28 % faster than a row-major window of power-of-two width, and
/// within ±10 % of one with a padded width, which needs a division to read out). A ray
/// still steps by integer operations alone: ±1 on one coordinate is an add and a mask on
/// its own field ("dilated" arithmetic).
struct WindowMarker<'a, const RULE: u8> {
    window: &'a mut [i32],
    /// Room for every cell the scan can mark; the first `count` entries are used.
    touched: &'a mut [u32],
    count: usize,
    x0: i32,
    y0: i32,
    tile_x_bits: u32,
    /// The bits of an index that hold the column; the rest hold the row.
    column_mask: usize,
}

impl<const RULE: u8> mark::Marker for WindowMarker<'_, RULE> {
    /// The column field and the row field of a window index, kept apart so that a step
    /// changes one of them by an add and a mask: the cursor is a loop-carried dependency
    /// of the ray walk, which must stay short.
    type Cursor = (usize, usize);

    #[inline(always)]
    fn cursor(&self, cx: i32, cy: i32) -> (usize, usize) {
        let (col, row) = ((cx - self.x0) as usize, (cy - self.y0) as usize);
        let side = (TILE_SIDE - 1) as usize;
        (
            ((col >> TILE_BITS) << (2 * TILE_BITS)) | (col & side),
            ((row >> TILE_BITS) << (2 * TILE_BITS + self.tile_x_bits))
                | ((row & side) << TILE_BITS),
        )
    }

    #[inline(always)]
    fn step(&self, at: (usize, usize), go_x: bool, step_x: i32, step_y: i32) -> (usize, usize) {
        let (col_mask, row_mask) = (self.column_mask, !self.column_mask);
        // ±1 in a field: +1 is `(f | !mask) + 1`, which for a value inside the mask is
        // `f - mask`; −1 borrows through the gaps by itself.
        let dx = if step_x > 0 {
            col_mask.wrapping_neg()
        } else {
            usize::MAX
        };
        let dy = if step_y > 0 {
            row_mask.wrapping_neg()
        } else {
            usize::MAX
        };
        let (dx, dy) = if go_x { (dx, 0) } else { (0, dy) };
        (
            at.0.wrapping_add(dx) & col_mask,
            at.1.wrapping_add(dy) & row_mask,
        )
    }

    #[inline(always)]
    fn mark_at(&mut self, at: (usize, usize), occupied: bool, evidence: i32) {
        let idx = at.0 | at.1;
        let cell = &mut self.window[idx];
        let old = *cell;
        *cell = match RULE {
            // 2·sum + 1: the low bit says "touched" even when the sum is 0.
            MARK_SUM => old + (evidence << 1) + (old == 0) as i32,
            MARK_CARVE => old.max(carve_key(occupied, evidence)),
            MARK_FUZZY => old | fuzzy_key(occupied, evidence),
            _ => old.max(max_key(occupied, evidence)),
        };
        // Written unconditionally, kept only for a first mark: no branch on data.
        self.touched[self.count] = idx as u32;
        self.count += (old == 0) as usize;
    }
}

/// Marks all beams of one scan and writes its fused updates into `out`, replacing what
/// it held: its buffers are reused, so a long stream allocates (and the kernel zeroes)
/// nothing per scan.
pub(crate) fn mark_scan(
    beams: &[QuantBeam],
    tables: &RasterTables,
    fusion: Fusion,
    scratch: &mut Scratch,
    out: &mut ScanUpdates,
) {
    out.tiles.clear();
    out.runs.clear();
    let marked = mark_window(beams, tables, fusion, scratch);
    let count = marked.count;
    // Every slot below `count` is written once; resizing only zeroes what the buffers
    // never held.
    out.cells.resize(count, 0);
    out.evidence.resize(count, 0);
    let Scratch {
        window,
        touched,
        tile_index,
    } = scratch;
    // Read the marks out in first-mark order, resetting the window, and cut the list
    // into runs of one tile: a ray crosses a tile boundary once in up to 64 cells, so
    // the run test is a well-predicted branch.
    let mut run_tile = u32::MAX;
    let mut run_index = 0u32;
    for (i, ((&idx, cell), ev)) in touched[..count]
        .iter()
        .zip(&mut out.cells)
        .zip(&mut out.evidence)
        .enumerate()
    {
        let tile = idx >> IN_TILE_BITS;
        if tile != run_tile {
            if i > 0 {
                out.runs.push((run_index, i as u32));
            }
            run_tile = tile;
            let slot = &mut tile_index[tile as usize];
            if *slot == u32::MAX {
                *slot = out.tiles.len() as u32;
                out.tiles.push(marked.tile_coord(tile));
            }
            run_index = *slot;
        }
        *cell = (idx & IN_TILE_MASK) as u16;
        *ev = fused_evidence(fusion, std::mem::take(&mut window[idx as usize]));
    }
    if count > 0 {
        out.runs.push((run_index, count as u32));
    }
}

/// Window index bits below the tile number: the cell's offset in its tile.
const IN_TILE_BITS: u32 = 2 * TILE_BITS;
const IN_TILE_MASK: u32 = (1 << IN_TILE_BITS) - 1;

/// The evidence a window mark stands for.
#[inline(always)]
fn fused_evidence(fusion: Fusion, mark: i32) -> i32 {
    match fusion {
        Fusion::Max => max_key_evidence(mark),
        Fusion::Sum => mark >> 1,
        Fusion::Carve => carve_key_evidence(mark),
        Fusion::Fuzzy(_) => mark,
    }
}

/// Where a scan's marks lie in the scratch window.
struct Marked {
    tile_x0: i32,
    tile_y0: i32,
    tiles_x: usize,
    /// Cells marked: the first `count` entries of the scratch's `touched`.
    count: usize,
}

impl Marked {
    /// The map coordinate of window tile `tile`.
    fn tile_coord(&self, tile: u32) -> TileCoord {
        let tile_x_bits = self.tiles_x.trailing_zeros();
        (
            self.tile_x0 + (tile & (self.tiles_x as u32 - 1)) as i32,
            self.tile_y0 + (tile >> tile_x_bits) as i32,
        )
    }
}

/// Marks all beams of one scan into the scratch window, leaving the touched cells'
/// window indices in first-mark order in `scratch.touched` and `scratch.tile_index`
/// cleared for the read-out.
fn mark_window(
    beams: &[QuantBeam],
    tables: &RasterTables,
    fusion: Fusion,
    scratch: &mut Scratch,
) -> Marked {
    let Some(first) = beams.first() else {
        return Marked {
            tile_x0: 0,
            tile_y0: 0,
            tiles_x: 1,
            count: 0,
        };
    };
    let (mut lo_x, mut lo_y, mut hi_x, mut hi_y) =
        (first.min_x, first.min_y, first.max_x, first.max_y);
    for b in beams {
        lo_x = lo_x.min(b.min_x);
        lo_y = lo_y.min(b.min_y);
        hi_x = hi_x.max(b.max_x);
        hi_y = hi_y.max(b.max_y);
    }
    // Whole tiles, a power-of-two number of them across.
    let (tile_x0, tile_y0) = (lo_x >> TILE_BITS, lo_y >> TILE_BITS);
    let tiles_x = (((hi_x >> TILE_BITS) - tile_x0 + 1) as usize).next_power_of_two();
    let tiles_y = ((hi_y >> TILE_BITS) - tile_y0 + 1) as usize;
    let tile_x_bits = tiles_x.trailing_zeros();
    let area = tiles_x * tiles_y * TILE_CELLS;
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
    scratch.tile_index.clear();
    scratch.tile_index.resize(tiles_x * tiles_y, u32::MAX);
    let (window, touched) = (&mut scratch.window[..], &mut scratch.touched[..]);
    let count;
    macro_rules! mark_all {
        ($rule:ident) => {{
            let column_mask = (TILE_SIDE - 1) as usize | ((tiles_x - 1) << (2 * TILE_BITS));
            let mut m = WindowMarker::<$rule> {
                window,
                touched,
                count: 0,
                x0: tile_x0 << TILE_BITS,
                y0: tile_y0 << TILE_BITS,
                tile_x_bits,
                column_mask,
            };
            for b in beams {
                mark::mark_beam(b, tables, &mut m);
            }
            count = m.count;
        }};
    }
    match fusion {
        Fusion::Max => mark_all!(MARK_MAX),
        Fusion::Sum => mark_all!(MARK_SUM),
        Fusion::Carve => mark_all!(MARK_CARVE),
        Fusion::Fuzzy(_) => mark_all!(MARK_FUZZY),
    }
    Marked {
        tile_x0,
        tile_y0,
        tiles_x,
        count,
    }
}

/// Reads a marked scan out of the window straight into the map (resetting the window),
/// run of one tile by run. Returns the number of cell updates.
fn apply_marked(
    map: &mut TileMap,
    scratch: &mut Scratch,
    marked: &Marked,
    fusion: Fusion,
    model: &QuantModel,
) -> u64 {
    let Scratch {
        window,
        touched,
        tile_index,
    } = scratch;
    let touched = &touched[..marked.count];
    let mut i = 0;
    while i < touched.len() {
        let tile = touched[i] >> IN_TILE_BITS;
        let slot = &mut tile_index[tile as usize];
        if *slot == u32::MAX {
            *slot = map.slot_or_insert(marked.tile_coord(tile)) as u32;
        }
        let slot = *slot as usize;
        let track = map.tracks_changes();
        let cells = &mut map.tiles_mut()[slot].cells[..];
        let run: Run<'_> = (&mut window[..], touched, i, tile, fusion, model);
        let (end, changed) = if track {
            apply_run::<true>(cells, run)
        } else {
            apply_run::<false>(cells, run)
        };
        i = end;
        if changed {
            map.mark_changed(slot);
        }
    }
    marked.count as u64
}

/// What [`apply_run`] reads: the window, the touched list, the cursor into it, the
/// run's window tile, and the rules.
type Run<'a> = (&'a mut [i32], &'a [u32], usize, u32, Fusion, &'a QuantModel);

/// Applies the run of touched cells from `i` on that lie in window tile `tile` to that
/// tile's `cells`, resetting their marks. Returns where the run ends and, with `TRACK`,
/// whether a value changed (a compare per cell, paid only when someone asks for changed
/// tiles).
#[inline(always)]
fn apply_run<const TRACK: bool>(cells: &mut [i32], run: Run<'_>) -> (usize, bool) {
    let (window, touched, mut i, tile, fusion, model) = run;
    let mut changed = false;
    while let Some(&idx) = touched.get(i).filter(|&&idx| idx >> IN_TILE_BITS == tile) {
        let evidence = fused_evidence(fusion, std::mem::take(&mut window[idx as usize]));
        let cell = &mut cells[(idx & IN_TILE_MASK) as usize];
        let new = fusion.update(model, *cell, evidence);
        if TRACK {
            changed |= new != *cell;
        }
        *cell = new;
        i += 1;
    }
    (i, changed)
}

/// Applies the updates of consecutive scans, in scan order per cell, tiles in parallel.
/// Returns the number of cell updates.
///
/// The batch's tiles are dealt out to as many parts as there are worker threads (more
/// parts, for balance, measured slower: each part reads every run); each part walks
/// every scan's runs in order and applies the runs of its own tiles. So every cell sees
/// its scans in order whatever the thread count, and no update list is sorted. Tiles new
/// to the map are filled on the workers too, where their pages are first touched.
pub(crate) fn apply_scans(
    map: &mut TileMap,
    scans: &[ScanUpdates],
    model: &QuantModel,
    fusion: Fusion,
) -> u64 {
    let parts = rayon::current_num_threads().max(1);
    // Batch-local tile numbers in first-touch order, so map slots and the deal do not
    // depend on hashing; each scan tile refers to its `(part, index in part)`.
    let mut local: HashMap<TileCoord, (u32, u32)> = HashMap::new();
    let mut slots: Vec<usize> = Vec::new();
    let mut refs: Vec<(u32, u32)> = Vec::new();
    let mut scan_refs = Vec::with_capacity(scans.len());
    for upd in scans {
        scan_refs.push(refs.len());
        for &coord in &upd.tiles {
            let r = *local.entry(coord).or_insert_with(|| {
                let l = slots.len();
                slots.push(map.slot_or_insert_unfilled(coord));
                ((l % parts) as u32, (l / parts) as u32)
            });
            refs.push(r);
        }
    }
    // Each part's tiles, with whether a cell of the tile changed.
    let mut owned: Vec<Vec<(Vec<i32>, bool)>> = vec![Vec::new(); parts];
    for (l, &slot) in slots.iter().enumerate() {
        owned[l % parts].push((std::mem::take(&mut map.tiles_mut()[slot].cells), false));
    }
    let updates: u64 = owned
        .par_iter_mut()
        .enumerate()
        .map(|(part, tiles)| {
            for (cells, _) in tiles.iter_mut().filter(|c| c.0.is_empty()) {
                *cells = crate::map::unknown_cells();
            }
            let mut n = 0u64;
            for (upd, &first_ref) in scans.iter().zip(&scan_refs) {
                let refs = &refs[first_ref..first_ref + upd.tiles.len()];
                let mut start = 0usize;
                for &(tile, end) in &upd.runs {
                    let end = end as usize;
                    let (owner, index) = refs[tile as usize];
                    if owner as usize == part {
                        let (cells, changed) = &mut tiles[index as usize];
                        let (ids, ev) = (&upd.cells[start..end], &upd.evidence[start..end]);
                        *changed |= match fusion {
                            Fusion::Fuzzy(q) => apply_fuzzy::apply_fuzzy_tile(cells, ids, ev, &q),
                            Fusion::Max | Fusion::Sum | Fusion::Carve => {
                                apply::apply_tile(cells, ids, ev, model)
                            }
                        };
                        n += (end - start) as u64;
                    }
                    start = end;
                }
            }
            n
        })
        .sum();
    for (part, tiles) in owned.into_iter().enumerate() {
        for (k, (cells, changed)) in tiles.into_iter().enumerate() {
            let slot = slots[k * parts + part];
            map.set_tile_cells(slot, cells);
            if changed {
                map.mark_changed(slot);
            }
        }
    }
    updates
}

/// The CPU backend's state between batches: the per-scan update buffers, reused so that
/// a long stream does not allocate and fault in fresh pages for every batch.
#[derive(Default)]
pub(crate) struct CpuMapper {
    updates: Vec<ScanUpdates>,
}

impl CpuMapper {
    pub fn new() -> Self {
        Self::default()
    }

    /// Marks a batch of already quantized scans in parallel and applies them in order.
    /// Returns the number of cell updates.
    ///
    /// Up to [`PIPELINE_MAX_THREADS`] worker threads, each scan is applied straight out
    /// of its window by the thread that marked it, in scan order (`insert_pipelined`):
    /// no update lists pass through memory, and the marks are read while still in
    /// cache. With more threads the ordered apply would hold them back, so scans are
    /// read out into update lists and applied tile-parallel (`apply_scans`).
    pub fn insert_batch(
        &mut self,
        map: &mut TileMap,
        scans: &[Vec<QuantBeam>],
        tables: &RasterTables,
        model: &QuantModel,
        fusion: Fusion,
    ) -> u64 {
        if rayon::current_num_threads() <= PIPELINE_MAX_THREADS {
            return insert_pipelined(map, scans, tables, model, fusion);
        }
        if self.updates.len() < scans.len() {
            self.updates.resize_with(scans.len(), ScanUpdates::default);
        }
        let updates = &mut self.updates[..scans.len()];
        updates.par_iter_mut().zip(scans).for_each(|(out, beams)| {
            SCRATCH.with(|s| mark_scan(beams, tables, fusion, &mut s.borrow_mut(), out))
        });
        apply_scans(map, updates, model, fusion)
    }
}

/// The most worker threads for which the CPU backend applies each scan straight from the
/// window it was marked in, in a pipeline; with more threads it applies batches of update
/// lists tile-parallel. Its apply step is serial, about a third of a scan's
/// work on the Intel and Freiburg-079 logs, so the pipeline stops scaling at about three
/// threads.
pub const PIPELINE_MAX_THREADS: usize = 4;

thread_local! {
    // One scratch window per worker thread, reused across scans and batches: a fresh
    // window per rayon job would zero megabytes each time.
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

/// Marks scans on every worker thread and applies each straight from its window, in scan
/// order: a thread takes the next scan, marks it, waits until the scan before it is in
/// the map, then applies it. Returns the number of cell updates.
///
/// Threads take scans in order and only wait for earlier ones, which are held by
/// threads that are running, so the wait always ends, whatever the pool's size or load.
pub(crate) fn insert_pipelined(
    map: &mut TileMap,
    scans: &[Vec<QuantBeam>],
    tables: &RasterTables,
    model: &QuantModel,
    fusion: Fusion,
) -> u64 {
    use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    // Scans applied so far: the scan with this index is the one to apply now.
    let turn = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let updates = AtomicU64::new(0);
    // The turn order already makes access exclusive; the mutex lets the compiler see it.
    let map = std::sync::Mutex::new(map);
    /// Tells the other workers to stop waiting if this one unwinds.
    struct Unwind<'a>(&'a AtomicBool);
    impl Drop for Unwind<'_> {
        fn drop(&mut self) {
            if std::thread::panicking() {
                self.0.store(true, Ordering::Release);
            }
        }
    }
    rayon::scope(|scope| {
        for _ in 0..rayon::current_num_threads().min(scans.len()) {
            scope.spawn(|_| {
                let _unwind = Unwind(&failed);
                SCRATCH.with(|scratch| {
                    let scratch = &mut scratch.borrow_mut();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= scans.len() {
                            return;
                        }
                        let marked = mark_window(&scans[i], tables, fusion, scratch);
                        let mut spins = 0u32;
                        while turn.load(Ordering::Acquire) != i {
                            if failed.load(Ordering::Acquire) {
                                return;
                            }
                            spins += 1;
                            if spins < 64 {
                                std::hint::spin_loop();
                            } else {
                                std::thread::yield_now();
                            }
                        }
                        let mut map = map.lock().unwrap_or_else(|e| e.into_inner());
                        let n = apply_marked(&mut map, scratch, &marked, fusion, model);
                        drop(map);
                        updates.fetch_add(n, Ordering::Relaxed);
                        turn.store(i + 1, Ordering::Release);
                    }
                })
            });
        }
    });
    updates.into_inner()
}
