//! The CPU backend's per-thread scratch for marking one scan: marks kept per touched
//! tile, so its memory follows the cells a scan touches, not the scan's bounding box.
//!
//! A beam's marks are appended to the *bucket* of the map tile they fall in: a list of
//! fixed-size chunks from a pool, taken on the tile's first mark and reused scan after
//! scan. Once all beams are marked, each tile's marks are fused in one tile-sized array
//! (16 KiB, in cache) — one fused update per cell, in first-mark order, as with the
//! update marker of Cartographer's `ProbabilityGrid` — and written back over the tile's
//! own chunks, ready to apply. A bucket is looked up (by a hash of its tile) only when
//! the walk enters another tile, which a ray does once in up to 64 cells, so the walk's
//! work per cell is two sequential stores and a well-predicted branch.
//!
//! Memory: 6 bytes per mark plus at most one part-filled chunk and one bucket record
//! per touched tile. A dense window over the scan's bounding box takes 4 bytes per cell
//! of the box, held by every worker thread at once (a 60 m scan at 1 cm: 268 MB per
//! thread, more than the map it was building) — but where the box is small it is the
//! faster way: a mark is one read-modify-write in cache instead of a stored mark fused
//! later (on the Intel log, 0.07 s against 0.10 s a pass). So a scan whose box holds at
//! most [`WINDOW_MAX_CELLS`] cells (16 MiB of marks) is marked into a dense window, whose
//! fused cells are then read out into the same buckets; a larger one is marked into the
//! buckets directly. Either way the buckets end up holding one fused update per touched
//! cell, tile by tile in first-mark order, so what follows does not know which way a
//! scan went, and the scratch is bounded by the larger of 16 MiB and the cells touched.
//! The one exception is a scan inserted alone ([`Scratch::mark_scan_to_apply`]): applied
//! at once by the thread that marked it, it is read straight out of its window
//! ([`Scratch::apply_window`]), with no readout into buckets.

use super::mark::{self, Marker};
use crate::fusion::{carve_key, carve_key_evidence, max_key, max_key_evidence};
use crate::fuzzy::fuzzy_key;
use crate::map::{TileCoord, TileMap, TILE_BITS, TILE_CELLS, TILE_SIDE};
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};

/// Marks per chunk: small enough that a tile a thin ray crosses (up to ~90 cells) wastes
/// little, large enough that the chunk-full test is rare.
const CHUNK: usize = 64;
/// No chunk / no bucket.
const NONE: u32 = u32::MAX;

/// The largest scan bounding box, in cells, marked through a dense window (4 bytes a
/// cell: 16 MiB); larger boxes are marked per touched tile.
pub(crate) const WINDOW_MAX_CELLS: usize = 1 << 22;

/// Window index bits below the tile number: the cell's offset in its tile.
const IN_TILE_BITS: u32 = 2 * TILE_BITS;
const IN_TILE_MASK: usize = (1 << IN_TILE_BITS) - 1;

/// One touched tile's marks: the chunks `first → … → last` (linked by
/// [`Scratch::next`]).
#[derive(Clone, Copy, Debug)]
struct Bucket {
    /// The tile's number in the scan's window ([`TileMarker`]).
    tile: usize,
    coord: TileCoord,
    first: u32,
    last: u32,
    /// Chunks in the bucket's list.
    chunks: u32,
    /// While marking: the pool index of the tile's next mark (the end of `last` when
    /// it is full). After fusing: the number of fused cells.
    at: usize,
    /// The bucket's entry in [`Scratch::table`], so the table is cleared entry by entry.
    slot: u32,
}

/// Per-thread scratch for marking one scan at a time (see the module docs).
///
/// Every buffer keeps its capacity between scans, so a long stream allocates (and the
/// kernel zeroes) nothing per scan once the largest scan has been seen.
#[derive(Default)]
pub(crate) struct Scratch {
    /// The chunk pool, `CHUNK` entries a chunk: cell in tile and, while marking, the
    /// mark's fusion key; after fusing, the fused evidence.
    cells: Vec<u16>,
    keys: Vec<i32>,
    /// Per chunk: the next chunk of its bucket, or [`NONE`].
    next: Vec<u32>,
    /// Chunks in use this scan.
    chunks: usize,
    /// The touched tiles, in first-mark order.
    buckets: Vec<Bucket>,
    /// Open addressing from window tile number to bucket index ([`NONE`]: empty); its
    /// length is a power of two, at least twice the number of buckets.
    table: Vec<u32>,
    /// One tile's fused marks, all zero between tiles: non-zero exactly for cells marked
    /// (`max` and `carve` keys are positive, `sum` marks are stored as `2·sum + 1`).
    marks: Vec<i32>,
    /// The cells of the tile being fused, in first-mark order; one slot more than a tile
    /// has cells, for the unconditional write after the last first mark.
    order: Vec<u16>,
    /// The dense window of a small scan's marks, all zero between scans (a scan's cells
    /// are reset as they are read out), and the window indices of its marked cells in
    /// first-mark order, with room for the unconditional write after the last one.
    window: Vec<i32>,
    touched: Vec<u32>,
    /// A scan marked into the window and not read out ([`Scratch::mark_scan_to_apply`]),
    /// until [`Scratch::apply_window`] applies it.
    windowed: Option<Windowed>,
    /// Tests: the window's limit instead of [`WINDOW_MAX_CELLS`], to take either path.
    #[cfg(test)]
    window_max_cells: Option<usize>,
}

/// A scan left in the window: how many cells it marked, its index layout, its fusion.
#[derive(Clone, Copy)]
struct Windowed {
    count: usize,
    d: Dilated,
    fusion: Fusion,
}

/// [`TileMarker`]'s fusion rules, chosen at compile time.
const MARK_MAX: u8 = 0;
const MARK_SUM: u8 = 1;
const MARK_CARVE: u8 = 2;
const MARK_FUZZY: u8 = 3;

/// The key one mark stores under rule `RULE`.
#[inline(always)]
fn mark_key<const RULE: u8>(occupied: bool, evidence: i32) -> i32 {
    match RULE {
        MARK_SUM => evidence,
        MARK_CARVE => carve_key(occupied, evidence),
        MARK_FUZZY => fuzzy_key(occupied, evidence),
        _ => max_key(occupied, evidence),
    }
}

/// A cell's mark after one more key under rule `RULE`; `old` is 0 for a cell not yet
/// marked in this scan.
#[inline(always)]
fn fuse_key<const RULE: u8>(old: i32, key: i32) -> i32 {
    match RULE {
        // 2·sum + 1: the low bit says "touched" even when the sum is 0.
        MARK_SUM => old + (key << 1) + (old == 0) as i32,
        MARK_FUZZY => old | key,
        _ => old.max(key),
    }
}

/// The evidence a fused mark stands for.
#[inline(always)]
fn fused_evidence(fusion: Fusion, mark: i32) -> i32 {
    match fusion {
        Fusion::Max => max_key_evidence(mark),
        Fusion::Sum => mark >> 1,
        Fusion::Carve => carve_key_evidence(mark),
        Fusion::Fuzzy(_) => mark,
    }
}

/// A window index over the scan's bounding box, used for its arithmetic only by the
/// tile path (nothing is allocated over the box there): it holds a cell's column bits and
/// row bits interleaved in fixed fields, `[tile row | tile column | row in tile | column
/// in tile]`, the number of tile columns being a power of two. So the index's high bits
/// are the tile and its low 12 bits the cell in the tile, and a ray steps by integer
/// operations alone: ±1 on one coordinate is an add and a mask on its own field
/// ("dilated" arithmetic).
#[derive(Clone, Copy)]
struct Dilated {
    x0: i32,
    y0: i32,
    tile_x0: i32,
    tile_y0: i32,
    tile_x_bits: u32,
    /// The bits of an index that hold the column; the rest hold the row.
    column_mask: usize,
}

impl Dilated {
    /// The index layout of a box of whole tiles from tile `(tile_x0, tile_y0)`,
    /// `tiles_x` (a power of two) tiles across.
    fn new(tile_x0: i32, tile_y0: i32, tiles_x: usize) -> Dilated {
        Dilated {
            x0: tile_x0 << TILE_BITS,
            y0: tile_y0 << TILE_BITS,
            tile_x0,
            tile_y0,
            tile_x_bits: tiles_x.trailing_zeros(),
            column_mask: (TILE_SIDE - 1) as usize | ((tiles_x - 1) << (2 * TILE_BITS)),
        }
    }

    /// The map coordinate of window tile `tile`.
    #[inline]
    fn coord(&self, tile: usize) -> TileCoord {
        (
            self.tile_x0 + (tile & ((1 << self.tile_x_bits) - 1)) as i32,
            self.tile_y0 + (tile >> self.tile_x_bits) as i32,
        )
    }

    /// The column field and the row field of a window index, kept apart so that a step
    /// changes one of them by an add and a mask: the cursor is a loop-carried dependency
    /// of the ray walk, which must stay short.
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
}

/// A [`Marker`]'s cursor and step: those of the window-index layout it holds as `d`.
macro_rules! dilated_cursor {
    () => {
        type Cursor = (usize, usize);

        #[inline(always)]
        fn cursor(&self, cx: i32, cy: i32) -> (usize, usize) {
            self.d.cursor(cx, cy)
        }

        #[inline(always)]
        fn step(&self, at: (usize, usize), go_x: bool, step_x: i32, step_y: i32) -> (usize, usize) {
            self.d.step(at, go_x, step_x, step_y)
        }
    };
}

/// Appends values to the bucket of their tile: marks while marking a large scan (`RULE`
/// picks the key at compile time), or a small scan's fused cells read out of its window.
struct TileMarker<'a, const RULE: u8> {
    s: &'a mut Scratch,
    /// The window tile being written (`usize::MAX` before the first), its bucket, the
    /// pool index of its next value and the end of its current chunk.
    tile: usize,
    bucket: usize,
    at: usize,
    end: usize,
    d: Dilated,
}

impl<'a, const RULE: u8> TileMarker<'a, RULE> {
    fn new(s: &'a mut Scratch, d: Dilated) -> Self {
        TileMarker {
            s,
            tile: usize::MAX,
            bucket: usize::MAX,
            at: 0,
            end: 0,
            d,
        }
    }

    /// Moves the write position to `tile`'s bucket (made on its first value), or to a
    /// fresh chunk of the current bucket when its chunk is full.
    #[inline(never)]
    fn switch(&mut self, tile: usize) {
        if tile != self.tile {
            if self.bucket != usize::MAX {
                self.s.buckets[self.bucket].at = self.at;
            }
            let b = self.s.bucket_of(tile, self.d.coord(tile));
            self.tile = tile;
            self.bucket = b;
            self.at = self.s.buckets[b].at;
            self.end = (self.s.buckets[b].last as usize + 1) * CHUNK;
        }
        if self.at == self.end {
            let c = self.s.new_chunk();
            let bucket = &mut self.s.buckets[self.bucket];
            self.s.next[bucket.last as usize] = c;
            bucket.last = c;
            bucket.chunks += 1;
            self.at = c as usize * CHUNK;
            self.end = self.at + CHUNK;
        }
    }

    /// Appends `value` for the cell at window index `idx`.
    #[inline(always)]
    fn append(&mut self, idx: usize, value: i32) {
        let tile = idx >> IN_TILE_BITS;
        // One test for both rare cases: another tile, or a full chunk.
        if tile != self.tile || self.at == self.end {
            self.switch(tile);
        }
        self.s.cells[self.at] = (idx & IN_TILE_MASK) as u16;
        self.s.keys[self.at] = value;
        self.at += 1;
    }

    /// Records the current bucket's write position: writing is done.
    fn finish(self) {
        if self.bucket != usize::MAX {
            self.s.buckets[self.bucket].at = self.at;
        }
    }
}

impl<const RULE: u8> Marker for TileMarker<'_, RULE> {
    dilated_cursor!();

    #[inline(always)]
    fn mark_at(&mut self, at: (usize, usize), occupied: bool, evidence: i32) {
        self.append(at.0 | at.1, mark_key::<RULE>(occupied, evidence));
    }
}

/// Fuses a small scan's marks straight into its dense window (one read-modify-write per
/// mark), recording each cell's window index on its first mark.
struct WindowMarker<'a, const RULE: u8> {
    window: &'a mut [i32],
    /// Room for every cell the scan can mark; the first `count` entries are used.
    touched: &'a mut [u32],
    count: usize,
    d: Dilated,
}

impl<const RULE: u8> Marker for WindowMarker<'_, RULE> {
    dilated_cursor!();

    #[inline(always)]
    fn mark_at(&mut self, at: (usize, usize), occupied: bool, evidence: i32) {
        let idx = at.0 | at.1;
        let cell = &mut self.window[idx];
        let old = *cell;
        *cell = fuse_key::<RULE>(old, mark_key::<RULE>(occupied, evidence));
        // Written unconditionally, kept only for a first mark: no branch on data.
        self.touched[self.count] = idx as u32;
        self.count += (old == 0) as usize;
    }
}

/// The fused updates of one touched tile, in chunks: `(cells in the tile, evidence)`.
pub(crate) struct FusedRuns<'a> {
    s: &'a Scratch,
    chunk: u32,
    left: usize,
}

impl<'a> Iterator for FusedRuns<'a> {
    type Item = (&'a [u16], &'a [i32]);

    #[inline]
    fn next(&mut self) -> Option<Self::Item> {
        if self.left == 0 {
            return None;
        }
        let start = self.chunk as usize * CHUNK;
        let n = self.left.min(CHUNK);
        self.left -= n;
        self.chunk = self.s.next[self.chunk as usize];
        Some((
            &self.s.cells[start..start + n],
            &self.s.keys[start..start + n],
        ))
    }
}

impl Scratch {
    /// Marks all beams of one scan and fuses each touched tile's marks, replacing what
    /// the scratch held. Returns the number of fused cell updates; [`Scratch::tiles`]
    /// gives them.
    pub(crate) fn mark_scan(
        &mut self,
        beams: &[QuantBeam],
        tables: &RasterTables,
        fusion: Fusion,
    ) -> usize {
        self.mark(beams, tables, fusion, true)
    }

    /// [`Scratch::mark_scan`] for a caller that applies the scan next: a scan marked into
    /// the window stays there for [`Scratch::apply_window`], which applies it reading
    /// the window in place (a scan inserted alone is spared the readout into buckets); a
    /// larger one is in the buckets, as after `mark_scan`.
    pub(crate) fn mark_scan_to_apply(
        &mut self,
        beams: &[QuantBeam],
        tables: &RasterTables,
        fusion: Fusion,
    ) -> usize {
        self.mark(beams, tables, fusion, false)
    }

    fn mark(
        &mut self,
        beams: &[QuantBeam],
        tables: &RasterTables,
        fusion: Fusion,
        read_out: bool,
    ) -> usize {
        self.clear();
        let Some(first) = beams.first() else {
            return 0;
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
        let d = Dilated::new(tile_x0, tile_y0, tiles_x);
        #[cfg(test)]
        let window_max = self.window_max_cells.unwrap_or(WINDOW_MAX_CELLS);
        #[cfg(not(test))]
        let window_max = WINDOW_MAX_CELLS;
        let area = tiles_x
            .checked_mul(tiles_y)
            .and_then(|t| t.checked_mul(TILE_CELLS))
            .filter(|&a| a <= window_max);
        macro_rules! mark_all {
            ($rule:ident) => {{
                match area {
                    Some(area) => {
                        self.mark_windowed::<$rule>(beams, tables, fusion, d, area, read_out)
                    }
                    None => {
                        let mut m = TileMarker::<$rule>::new(self, d);
                        for b in beams {
                            mark::mark_beam(b, tables, &mut m);
                        }
                        m.finish();
                        self.fuse::<$rule>(fusion)
                    }
                }
            }};
        }
        match fusion {
            Fusion::Max => mark_all!(MARK_MAX),
            Fusion::Sum => mark_all!(MARK_SUM),
            Fusion::Carve => mark_all!(MARK_CARVE),
            Fusion::Fuzzy(_) => mark_all!(MARK_FUZZY),
        }
    }

    /// Marks a scan whose box of whole tiles holds `area` cells into the dense window,
    /// then, with `read_out`, reads its fused cells out, in first-mark order and
    /// resetting them, into the buckets of their tiles (else they stay for
    /// [`Scratch::apply_window`]). Returns the number of fused updates.
    fn mark_windowed<const RULE: u8>(
        &mut self,
        beams: &[QuantBeam],
        tables: &RasterTables,
        fusion: Fusion,
        d: Dilated,
        area: usize,
        read_out: bool,
    ) -> usize {
        let mut window = std::mem::take(&mut self.window);
        let mut touched = std::mem::take(&mut self.touched);
        if window.len() < area {
            // Geometrically: windows grow a little at a time as a robot enters larger
            // spaces.
            window.resize(area.next_power_of_two().min(WINDOW_MAX_CELLS.max(area)), 0);
        }
        // Room for every cell the scan can mark, plus the one slot the unconditional
        // write after the last first mark needs.
        let bound: u64 = beams
            .iter()
            .map(|b| b.max_cells(tables.spread_radius))
            .sum();
        let room = (bound.min(area as u64) + 1) as usize;
        if touched.len() < room {
            touched.resize(room, 0);
        }
        let mut m = WindowMarker::<RULE> {
            window: &mut window,
            touched: &mut touched,
            count: 0,
            d,
        };
        for b in beams {
            mark::mark_beam(b, tables, &mut m);
        }
        let count = m.count;
        if !read_out {
            self.window = window;
            self.touched = touched;
            self.windowed = Some(Windowed { count, d, fusion });
            return count;
        }
        let mut out = TileMarker::<RULE>::new(self, d);
        for &idx in &touched[..count] {
            let idx = idx as usize;
            out.append(
                idx,
                fused_evidence(fusion, std::mem::take(&mut window[idx])),
            );
        }
        out.finish();
        // Each bucket's end position becomes its number of updates, as `fuse` leaves it.
        for b in &mut self.buckets {
            b.at = (b.chunks as usize - 1) * CHUNK + (b.at - b.last as usize * CHUNK);
        }
        self.window = window;
        self.touched = touched;
        count
    }

    /// The touched tiles in first-mark order, each with its fused updates (each cell
    /// once, in first-mark order).
    pub(crate) fn tiles(&self) -> impl Iterator<Item = (TileCoord, FusedRuns<'_>)> + '_ {
        self.buckets.iter().map(move |b| {
            (
                b.coord,
                FusedRuns {
                    s: self,
                    chunk: b.first,
                    left: b.at,
                },
            )
        })
    }

    /// Bytes this scratch holds on the heap (by capacity): what marking the scans so far
    /// needed at most, the largest scan setting it. Deterministic, for tests that hold
    /// the scratch to the cells touched.
    #[cfg(test)]
    pub(crate) fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.cells.capacity() * size_of::<u16>()
            + self.keys.capacity() * size_of::<i32>()
            + self.next.capacity() * size_of::<u32>()
            + self.buckets.capacity() * size_of::<Bucket>()
            + self.table.capacity() * size_of::<u32>()
            + self.marks.capacity() * size_of::<i32>()
            + self.order.capacity() * size_of::<u16>()
            + self.window.capacity() * size_of::<i32>()
            + self.touched.capacity() * size_of::<u32>()
    }

    /// Applies a scan [`Scratch::mark_scan_to_apply`] left in the window to `map`, run
    /// by run of cells that share a tile, in first-mark order, reading and resetting the
    /// window in place. Returns the number of cell updates, or `None` (nothing done)
    /// when the scan is in the buckets instead ([`Scratch::tiles`]).
    pub(crate) fn apply_window(&mut self, map: &mut TileMap, model: &QuantModel) -> Option<u64> {
        let w = self.windowed.take()?;
        let track = map.tracks_changes();
        let (window, touched) = (&mut self.window[..], &self.touched[..w.count]);
        let mut i = 0;
        while i < touched.len() {
            let tile = touched[i] >> IN_TILE_BITS;
            let slot = map.slot_or_insert(w.d.coord(tile as usize));
            let cells = &mut map.tiles_mut()[slot].cells[..];
            let run = (&mut *window, touched, i, tile, w.fusion, model);
            // The compare per cell is paid only when someone asks for changed tiles.
            let (end, changed) = if track {
                apply_window_run::<true>(cells, run)
            } else {
                apply_window_run::<false>(cells, run)
            };
            if changed {
                map.mark_changed(slot);
            }
            i = end;
        }
        Some(w.count as u64)
    }

    /// Forgets the last scan, keeping every buffer's capacity.
    fn clear(&mut self) {
        // A windowed scan never applied: its cells go back to zero.
        if let Some(w) = self.windowed.take() {
            for &idx in &self.touched[..w.count] {
                self.window[idx as usize] = 0;
            }
        }
        for b in &self.buckets {
            self.table[b.slot as usize] = NONE;
        }
        self.buckets.clear();
        self.chunks = 0;
    }

    /// Takes a chunk from the pool, growing it geometrically.
    fn new_chunk(&mut self) -> u32 {
        let c = self.chunks;
        self.chunks += 1;
        if self.next.len() < self.chunks {
            let chunks = (2 * self.next.len()).max(self.chunks).max(16);
            self.next.resize(chunks, NONE);
            self.cells.resize(chunks * CHUNK, 0);
            self.keys.resize(chunks * CHUNK, 0);
        }
        self.next[c] = NONE;
        c as u32
    }

    /// The bucket of window tile `tile` (at map coordinate `coord`), made with one
    /// chunk if the scan has not marked the tile yet.
    fn bucket_of(&mut self, tile: usize, coord: TileCoord) -> usize {
        if 2 * (self.buckets.len() + 1) > self.table.len() {
            self.grow_table();
        }
        let mask = self.table.len() - 1;
        let mut slot = table_hash(tile) & mask;
        loop {
            match self.table[slot] {
                NONE => break,
                b if self.buckets[b as usize].tile == tile => return b as usize,
                _ => slot = (slot + 1) & mask,
            }
        }
        let b = self.buckets.len();
        let c = self.new_chunk();
        self.table[slot] = b as u32;
        self.buckets.push(Bucket {
            tile,
            coord,
            first: c,
            last: c,
            chunks: 1,
            at: c as usize * CHUNK,
            slot: slot as u32,
        });
        b
    }

    /// Doubles the table and re-enters every bucket.
    fn grow_table(&mut self) {
        let len = (2 * self.table.len()).max(64);
        self.table.clear();
        self.table.resize(len, NONE);
        let mask = len - 1;
        for (i, b) in self.buckets.iter_mut().enumerate() {
            let mut slot = table_hash(b.tile) & mask;
            while self.table[slot] != NONE {
                slot = (slot + 1) & mask;
            }
            self.table[slot] = i as u32;
            b.slot = slot as u32;
        }
    }

    /// Fuses every bucket's marks under rule `RULE` and writes each tile's fused updates,
    /// in first-mark order, over its own chunks (never more than it marked). Returns the
    /// number of fused updates.
    fn fuse<const RULE: u8>(&mut self, fusion: Fusion) -> usize {
        self.marks.resize(TILE_CELLS, 0);
        self.order.resize(TILE_CELLS + 1, 0);
        let Scratch {
            cells,
            keys,
            next,
            buckets,
            marks,
            order,
            ..
        } = self;
        let mut total = 0;
        for b in buckets.iter_mut() {
            let mut n = 0usize;
            let mut c = b.first;
            loop {
                let start = c as usize * CHUNK;
                let end = if c == b.last { b.at } else { start + CHUNK };
                for (&cell, &key) in cells[start..end].iter().zip(&keys[start..end]) {
                    let mark = &mut marks[cell as usize];
                    let old = *mark;
                    *mark = fuse_key::<RULE>(old, key);
                    // Written unconditionally, kept only for a first mark: no branch on
                    // data.
                    order[n] = cell;
                    n += (old == 0) as usize;
                }
                if c == b.last {
                    break;
                }
                c = next[c as usize];
            }
            // Read the marks out in first-mark order, resetting them.
            let (mut c, mut done) = (b.first, 0);
            while done < n {
                let start = c as usize * CHUNK;
                let m = (n - done).min(CHUNK);
                for (j, &cell) in order[done..done + m].iter().enumerate() {
                    cells[start + j] = cell;
                    keys[start + j] =
                        fused_evidence(fusion, std::mem::take(&mut marks[cell as usize]));
                }
                done += m;
                c = next[c as usize];
            }
            b.at = n;
            total += n;
        }
        total
    }
}

/// What [`apply_window_run`] reads: the window, the touched list, the cursor into it, the
/// run's window tile, and the rules.
type WindowRun<'a> = (&'a mut [i32], &'a [u32], usize, u32, Fusion, &'a QuantModel);

/// Applies the run of touched cells from the cursor on that lie in the run's window tile
/// to that tile's `cells`, resetting their marks. Returns where the run ends and, with
/// `TRACK`, whether a value changed.
#[inline(always)]
fn apply_window_run<const TRACK: bool>(cells: &mut [i32], run: WindowRun<'_>) -> (usize, bool) {
    let (window, touched, mut i, tile, fusion, model) = run;
    let mut changed = false;
    while let Some(&idx) = touched.get(i).filter(|&&idx| idx >> IN_TILE_BITS == tile) {
        let evidence = fused_evidence(fusion, std::mem::take(&mut window[idx as usize]));
        let cell = &mut cells[idx as usize & IN_TILE_MASK];
        let new = fusion.update(model, *cell, evidence);
        if TRACK {
            changed |= new != *cell;
        }
        *cell = new;
        i += 1;
    }
    (i, changed)
}

/// Fibonacci hashing of a window tile number into a table index (the table's low bits).
#[inline]
fn table_hash(tile: usize) -> usize {
    ((tile as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32) as usize
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuzzy::FuzzyQuant;
    use crate::map::cell_in_tile;
    use crate::quantize::BEAM_HIT;
    use crate::sensor::WEIGHT_BINS;
    use bytemuck::Zeroable;
    use std::collections::HashMap;

    fn tables(spread_radius: i32) -> RasterTables {
        let side = (2 * spread_radius + 1) as usize;
        RasterTables {
            weights: vec![256; WEIGHT_BINS],
            spread_radius,
            spread: (0..side * side).map(|k| 64 + (k as i32 % 3) * 64).collect(),
        }
    }

    /// A ray between two points in sub-cells, with the bounding box the quantizer gives.
    fn ray(o: (i32, i32), e: (i32, i32), hit: bool, r: i32) -> QuantBeam {
        let (ox, oy, ex, ey) = (o.0 >> 8, o.1 >> 8, e.0 >> 8, e.1 >> 8);
        QuantBeam {
            origin_x: o.0,
            origin_y: o.1,
            end_x: e.0,
            end_y: e.1,
            flags: if hit { BEAM_HIT } else { 0 },
            hit: 900,
            miss: -400,
            min_x: ox.min(ex) - r,
            min_y: oy.min(ey) - r,
            max_x: ox.max(ex) + r,
            max_y: oy.max(ey) + r,
            ..QuantBeam::zeroed()
        }
    }

    /// Every fused update of the scratch: `(tile, cell in tile, evidence)` in order.
    fn fused(s: &Scratch) -> Vec<(TileCoord, u16, i32)> {
        let mut out = Vec::new();
        for (coord, runs) in s.tiles() {
            for (cells, evidence) in runs {
                out.extend(cells.iter().zip(evidence).map(|(&c, &e)| (coord, c, e)));
            }
        }
        out
    }

    #[test]
    fn scratch_follows_the_cells_touched_not_the_bounding_box() {
        // One ray 40 m × 30 m long at 1 cm (within MAX_BEAM_CELLS, which keeps the walk's
        // error term in an i32): 7,001 cells touched, in a bounding box of 1.2·10⁷ cells
        // (48 MB as the dense window that this scratch replaced).
        let (t, fusion) = (tables(0), Fusion::Max);
        let diagonal = [ray((128, 128), (4_000 << 8, 3_000 << 8), true, 0)];
        let tiles_only = || Scratch {
            window_max_cells: Some(0),
            ..Scratch::default()
        };
        let mut s = Scratch::default();
        let touched = s.mark_scan(&diagonal, &t, fusion);
        // The default limit sends this box to the tile path: no window was made.
        assert!(s.window.is_empty());
        assert_eq!(touched, 7_001);
        let bytes = s.heap_bytes();
        // 6 bytes a mark, at most a chunk and a bucket more per touched tile, the pool
        // grown by doubling, and the one tile's fusion arrays.
        assert!(
            bytes <= 32 * touched + 64 * 1024,
            "{bytes} bytes of scratch for {touched} cells touched"
        );
        // A ray touching as many cells in a box of its own size takes as much.
        let straight = [ray((128, 128), (7_000 << 8, 128), true, 0)];
        let mut s2 = tiles_only();
        assert_eq!(s2.mark_scan(&straight, &t, fusion), 7_001);
        assert!(
            bytes <= 2 * s2.heap_bytes(),
            "{bytes} vs {}",
            s2.heap_bytes()
        );
        // Reused, the scratch does not grow for a scan no larger than the largest so far.
        let mut s = tiles_only();
        s.mark_scan(&diagonal, &t, fusion);
        let bytes = s.heap_bytes();
        s.mark_scan(&straight, &t, fusion);
        s.mark_scan(&diagonal, &t, fusion);
        assert_eq!(s.heap_bytes(), bytes);
        // Through the window (its box, 128 tiles by 1, is under the limit) the straight
        // ray takes its window and touched list, never more than the limit's 16 MiB.
        let mut w = Scratch::default();
        assert_eq!(w.mark_scan(&straight, &t, fusion), 7_001);
        assert!(w.window.len() >= 128 * TILE_CELLS && w.window.len() <= WINDOW_MAX_CELLS);
        assert!(w.heap_bytes() <= 4 * WINDOW_MAX_CELLS + 32 * 7_001 + 64 * 1024);
    }

    #[test]
    fn fused_updates_are_one_per_cell_in_first_mark_order() {
        // Many rays with spread through a few tiles, so tiles take many chunks and
        // cells many marks (more than a tile has cells), reused across scans.
        let mut seed = 7u64;
        let mut rnd = |m: i32| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as i32).rem_euclid(2 * m) - m
        };
        let t = tables(1);
        let fuzzy = Fusion::Fuzzy(FuzzyQuant {
            empty: 1000,
            occupied: 2000,
        });
        // The default limit: the small rounds through the window, the large ones per
        // tile; no window: every round per tile.
        for window_max_cells in [None, Some(0)] {
            let mut s = Scratch {
                window_max_cells,
                ..Scratch::default()
            };
            for round in 0..6 {
                let spread = if round < 3 { 150 } else { 3000 };
                let beams: Vec<QuantBeam> = (0..400)
                    .map(|k| {
                        let o = (rnd(256 * 8), rnd(256 * 8));
                        let e = (rnd(256 * spread), rnd(256 * spread));
                        ray(o, e, k % 3 != 0, 1)
                    })
                    .collect();
                for fusion in [Fusion::Max, Fusion::Sum, Fusion::Carve, fuzzy] {
                    // The fusion stated directly: a map from cell to its fold, and the order
                    // of first marks.
                    let mut folds: HashMap<(i32, i32), i32> = HashMap::new();
                    let mut first: Vec<(i32, i32)> = Vec::new();
                    for b in &beams {
                        mark::mark_beam(b, &t, &mut |x: i32, y: i32, occupied: bool, ev: i32| {
                            let key = match fusion {
                                Fusion::Max => max_key(occupied, ev),
                                Fusion::Sum => ev,
                                Fusion::Carve => carve_key(occupied, ev),
                                Fusion::Fuzzy(_) => fuzzy_key(occupied, ev),
                            };
                            match folds.get_mut(&(x, y)) {
                                None => {
                                    folds.insert((x, y), key);
                                    first.push((x, y));
                                }
                                Some(f) => {
                                    *f = match fusion {
                                        Fusion::Sum => *f + key,
                                        Fusion::Fuzzy(_) => *f | key,
                                        _ => (*f).max(key),
                                    }
                                }
                            }
                        });
                    }
                    let evidence = |f: i32| match fusion {
                        Fusion::Max => max_key_evidence(f),
                        Fusion::Carve => carve_key_evidence(f),
                        Fusion::Sum | Fusion::Fuzzy(_) => f,
                    };
                    // Tiles in first-mark order; in each tile, its cells in first-mark order.
                    let mut tiles: Vec<TileCoord> = Vec::new();
                    let mut per_tile: HashMap<TileCoord, Vec<(TileCoord, u16, i32)>> =
                        HashMap::new();
                    for &(x, y) in &first {
                        let coord = (x >> TILE_BITS, y >> TILE_BITS);
                        let list = per_tile.entry(coord).or_insert_with(|| {
                            tiles.push(coord);
                            Vec::new()
                        });
                        list.push((coord, cell_in_tile(x, y) as u16, evidence(folds[&(x, y)])));
                    }
                    let expected: Vec<_> = tiles.iter().flat_map(|c| per_tile[c].clone()).collect();
                    assert_eq!(s.mark_scan(&beams, &t, fusion), expected.len());
                    assert_eq!(
                        fused(&s),
                        expected,
                        "round {round}, {fusion:?}, window limit {window_max_cells:?}"
                    );
                }
            }
            assert_eq!(s.mark_scan(&[], &t, Fusion::Max), 0);
            assert!(fused(&s).is_empty());
        }
    }
}
