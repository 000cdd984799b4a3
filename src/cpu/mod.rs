//! The CPU backend: rayon workers mark scans in parallel and apply them in scan order.
//!
//! Each scan is marked into per-thread scratch that keeps marks per touched tile, or in
//! a dense window of at most 16 MiB where the scan's box is small (`scratch`), so its
//! memory follows the cells the scan touches, not its bounding box beyond that bound;
//! each cell gets exactly one fused update per scan, as with the update marker of
//! Cartographer's `ProbabilityGrid`. The fused updates come out tile by tile, in
//! first-mark order, and are applied one of two ways:
//!
//! - on small pools, the thread that marked a scan applies it straight from its scratch
//!   as soon as the scan before it is in the map (`insert_pipelined`);
//! - on larger pools, where that serial step would hold the threads back, scans are read
//!   out into update lists and a batch is applied with its tiles dealt out to the
//!   threads, each applying its tiles' runs scan after scan (`apply_scans`).
//!
//! Either way every cell sees the scans in order, so the result is exactly that of
//! applying them one after another, whatever the thread count.

pub(crate) mod apply;
pub(crate) mod apply_fuzzy;
// The twin of the binned pipeline's stage runs the GPU planner's plans: test code only.
#[cfg(all(test, feature = "gpu"))]
pub(crate) mod fuse;
pub(crate) mod mark;
pub(crate) mod score;
pub(crate) mod scratch;

use crate::map::{TileCoord, TileMap};
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};
use rayon::prelude::*;
use scratch::Scratch;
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
    out.cells.clear();
    out.evidence.clear();
    scratch.mark_scan(beams, tables, fusion);
    for (coord, runs) in scratch.tiles() {
        for (cells, evidence) in runs {
            out.cells.extend_from_slice(cells);
            out.evidence.extend_from_slice(evidence);
        }
        out.runs
            .push((out.tiles.len() as u32, out.cells.len() as u32));
        out.tiles.push(coord);
    }
}

/// Applies a scan marked by [`Scratch::mark_scan_to_apply`] straight into the map: from
/// its window, run by run, or from its buckets, tile by tile. Returns the number of cell
/// updates.
fn apply_marked(
    map: &mut TileMap,
    scratch: &mut Scratch,
    fusion: Fusion,
    model: &QuantModel,
) -> u64 {
    if let Some(updates) = scratch.apply_window(map, model) {
        return updates;
    }
    let mut updates = 0u64;
    for (coord, runs) in scratch.tiles() {
        let slot = map.slot_or_insert(coord);
        let cells = &mut map.tiles_mut()[slot].cells[..];
        let mut changed = false;
        for (ids, evidence) in runs {
            changed |= apply_run(cells, ids, evidence, fusion, model);
            updates += ids.len() as u64;
        }
        if changed {
            map.mark_changed(slot);
        }
    }
    updates
}

/// Applies one run of a scan's fused updates to its tile's `cells` by the fusion's
/// update rule; returns whether a cell's value changed.
#[inline]
fn apply_run(
    cells: &mut [i32],
    ids: &[u16],
    evidence: &[i32],
    fusion: Fusion,
    model: &QuantModel,
) -> bool {
    match fusion {
        Fusion::Fuzzy(q) => apply_fuzzy::apply_fuzzy_tile(cells, ids, evidence, &q),
        Fusion::Max | Fusion::Sum | Fusion::Carve => apply::apply_tile(cells, ids, evidence, model),
    }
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
                        *changed |= apply_run(cells, ids, ev, fusion, model);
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
    /// of its scratch by the thread that marked it, in scan order (`insert_pipelined`):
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
/// scratch it was marked in, in a pipeline; with more threads it applies batches of update
/// lists tile-parallel. Its apply step is serial, about a third of a scan's
/// work on the Intel and Freiburg-079 logs, so the pipeline stops scaling at about three
/// threads.
pub const PIPELINE_MAX_THREADS: usize = 4;

thread_local! {
    // One scratch per worker thread, reused across scans and batches: a fresh one per
    // rayon job would allocate and zero its pool each time.
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

/// Marks scans on every worker thread and applies each straight from its scratch, in scan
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
                        // One scan alone (a live insert) is applied from its window
                        // in place; in a batch the readout into buckets stays on the
                        // parallel side of the turn, which measured faster.
                        if scans.len() == 1 {
                            scratch.mark_scan_to_apply(&scans[i], tables, fusion);
                        } else {
                            scratch.mark_scan(&scans[i], tables, fusion);
                        }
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
                        let n = apply_marked(&mut map, scratch, fusion, model);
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
