//! The sparse log-odds grid: square tiles of `TILE_SIDE²` cells, allocated when first
//! touched and keyed by `i32` tile coordinates, so the map is unbounded in every direction
//! and its memory follows the observed area.
//!
//! Cells hold fixed-point log-odds ([`crate::fixed`]), or [`UNKNOWN`]. The same tile
//! layout is what the GPU pool holds, so moving tiles between host and GPU is a copy.

pub use crate::cell::{Cell, CellClass, Classify};
use crate::fixed::UNKNOWN;
use std::collections::HashMap;

/// log2 of the tile side.
pub const TILE_BITS: u32 = 6;
/// Cells per tile side (a power of two).
pub const TILE_SIDE: i32 = 1 << TILE_BITS;
/// Cells per tile.
pub const TILE_CELLS: usize = (TILE_SIDE * TILE_SIDE) as usize;

/// A tile coordinate: cell `(x, y)` lies in tile `(x >> TILE_BITS, y >> TILE_BITS)`.
pub type TileCoord = (i32, i32);

/// The tile holding cell `(cx, cy)` (floor division, also for negative cells).
#[inline]
pub fn tile_of(cx: i32, cy: i32) -> TileCoord {
    (cx >> TILE_BITS, cy >> TILE_BITS)
}

/// The index of cell `(cx, cy)` inside its tile: row-major, row 0 at the tile's lowest y.
#[inline]
pub fn cell_in_tile(cx: i32, cy: i32) -> usize {
    (((cy & (TILE_SIDE - 1)) << TILE_BITS) | (cx & (TILE_SIDE - 1))) as usize
}

/// One tile's cells.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tile {
    /// Tile coordinates: cell coordinates shifted right by [`TILE_BITS`].
    pub coord: TileCoord,
    /// `TILE_CELLS` values, see [`cell_in_tile`].
    pub cells: Vec<i32>,
}

/// The cells of a tile nothing has observed yet.
pub(crate) fn unknown_cells() -> Vec<i32> {
    vec![UNKNOWN; TILE_CELLS]
}

impl Tile {
    /// Whether any cell of the tile has been observed.
    pub fn is_observed(&self) -> bool {
        self.cells.iter().any(|&c| c != UNKNOWN)
    }
}

/// The sparse grid.
///
/// It also remembers which tiles changed since [`TileMap::take_changed_tiles`] was last
/// called: every backend reports a tile as changed when a cell value in it differs from
/// before (an update that leaves a clamped cell as it was is no change), so a publisher
/// sends the same tiles whichever backend made the map. Tracking starts with the first
/// take (which reports every observed tile), so a map nobody asks this of pays nothing.
#[derive(Clone, Debug, Default)]
pub struct TileMap {
    index: HashMap<TileCoord, usize>,
    tiles: Vec<Tile>,
    /// Per slot: changed since the last take.
    changed: Vec<bool>,
    /// Slots with `changed` set, each once.
    changed_slots: Vec<usize>,
    /// Tiles removed since the last take that held observed cells (they now read unknown).
    forgotten: Vec<TileCoord>,
    /// Whether writers record changes: off until the first take, so that mapping a log
    /// in one go pays nothing for it.
    tracking: bool,
}

impl TileMap {
    /// An empty map.
    pub fn new() -> Self {
        Self::default()
    }

    /// The value of a cell; [`UNKNOWN`] where no tile exists.
    pub fn get(&self, cx: i32, cy: i32) -> i32 {
        match self.index.get(&tile_of(cx, cy)) {
            Some(&slot) => self.tiles[slot].cells[cell_in_tile(cx, cy)],
            None => UNKNOWN,
        }
    }

    /// The cell at `(cx, cy)`.
    pub fn cell(&self, cx: i32, cy: i32) -> Cell {
        Cell::from_raw(self.get(cx, cy))
    }

    /// Whether writers must record changed tiles ([`TileMap::mark_changed`]).
    #[inline]
    pub(crate) fn tracks_changes(&self) -> bool {
        self.tracking
    }

    /// Records that a cell of the tile in `slot` changed value.
    #[inline]
    pub(crate) fn mark_changed(&mut self, slot: usize) {
        if self.tracking && !self.changed[slot] {
            self.changed[slot] = true;
            self.changed_slots.push(slot);
        }
    }

    /// The tiles whose cells changed since the last call (removed tiles included: their
    /// cells are unknown now), sorted, and forgets them. The first call reports every
    /// observed tile and starts the tracking.
    pub fn take_changed_tiles(&mut self) -> Vec<TileCoord> {
        if !self.tracking {
            self.tracking = true;
            for slot in 0..self.tiles.len() {
                if self.tiles[slot].is_observed() {
                    self.mark_changed(slot);
                }
            }
        }
        let mut out = std::mem::take(&mut self.forgotten);
        for slot in self.changed_slots.drain(..) {
            self.changed[slot] = false;
            out.push(self.tiles[slot].coord);
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Removes every tile for which `keep` is false; their cells read unknown afterwards.
    /// Returns the coordinates of the removed tiles, sorted.
    pub fn retain_tiles(&mut self, mut keep: impl FnMut(TileCoord) -> bool) -> Vec<TileCoord> {
        let mut removed = Vec::new();
        let mut slot = 0;
        while slot < self.tiles.len() {
            let coord = self.tiles[slot].coord;
            if keep(coord) {
                slot += 1;
                continue;
            }
            if self.tracking && self.tiles[slot].is_observed() {
                self.forgotten.push(coord);
            }
            removed.push(coord);
            self.index.remove(&coord);
            self.tiles.swap_remove(slot);
            self.changed.swap_remove(slot);
            if slot < self.tiles.len() {
                self.index.insert(self.tiles[slot].coord, slot);
            }
        }
        // Slot numbers moved: rebuild the list of changed slots from the flags.
        self.changed_slots.clear();
        self.changed_slots
            .extend((0..self.tiles.len()).filter(|&s| self.changed[s]));
        removed.sort_unstable();
        removed
    }

    /// Writes a whole tile that was computed elsewhere (the GPU pool): an existing tile
    /// is overwritten, a tile the map does not have yet is only allocated if some cell
    /// was observed, as the CPU path allocates only tiles it updates. Marks the tile
    /// changed if any cell differs.
    #[cfg_attr(not(feature = "gpu"), allow(dead_code))]
    pub(crate) fn write_tile(&mut self, coord: TileCoord, cells: &[i32]) {
        match self.slot(coord) {
            Some(s) => {
                if !self.tracking {
                    self.tiles[s].cells.copy_from_slice(cells);
                } else if self.tiles[s].cells[..] != *cells {
                    self.tiles[s].cells.copy_from_slice(cells);
                    self.mark_changed(s);
                }
            }
            None => {
                if cells.iter().any(|&c| c != UNKNOWN) {
                    let s = self.slot_or_insert(coord);
                    self.tiles[s].cells.copy_from_slice(cells);
                    self.mark_changed(s);
                }
            }
        }
    }

    /// The slot of a tile, allocating it (all unknown) if needed.
    pub(crate) fn slot_or_insert(&mut self, coord: TileCoord) -> usize {
        self.slot_or_insert_with(coord, unknown_cells)
    }

    /// Like [`TileMap::slot_or_insert`], but a new tile gets no cells yet: the caller
    /// must give it [`TILE_CELLS`] values ([`TileMap::set_tile_cells`]) before the map is
    /// used again. Lets the CPU path fill new tiles on its worker threads.
    pub(crate) fn slot_or_insert_unfilled(&mut self, coord: TileCoord) -> usize {
        self.slot_or_insert_with(coord, Vec::new)
    }

    fn slot_or_insert_with(&mut self, coord: TileCoord, cells: impl FnOnce() -> Vec<i32>) -> usize {
        if let Some(&slot) = self.index.get(&coord) {
            return slot;
        }
        let slot = self.tiles.len();
        self.tiles.push(Tile {
            coord,
            cells: cells(),
        });
        self.changed.push(false);
        self.index.insert(coord, slot);
        slot
    }

    /// The slot of a tile, if allocated.
    pub(crate) fn slot(&self, coord: TileCoord) -> Option<usize> {
        self.index.get(&coord).copied()
    }

    /// All allocated tiles, in slot order.
    pub fn tiles(&self) -> &[Tile] {
        &self.tiles
    }

    /// All allocated tiles, mutably. Slots and coordinates must not be changed, and
    /// the caller marks what changed ([`TileMap::mark_changed`]).
    pub(crate) fn tiles_mut(&mut self) -> &mut [Tile] {
        &mut self.tiles
    }

    /// Replaces the cells of an allocated tile, without change tracking: for moving a
    /// tile's own cells out and back in (the CPU path's workers), where the caller
    /// marks what changed.
    pub(crate) fn set_tile_cells(&mut self, slot: usize, cells: Vec<i32>) {
        assert_eq!(cells.len(), TILE_CELLS);
        self.tiles[slot].cells = cells;
    }

    /// Number of allocated tiles.
    pub fn tile_count(&self) -> usize {
        self.tiles.len()
    }

    /// Number of observed cells.
    pub fn known_cells(&self) -> usize {
        self.tiles
            .iter()
            .map(|t| t.cells.iter().filter(|&&c| c != UNKNOWN).count())
            .sum()
    }

    /// Bytes held by the tiles' cells.
    pub fn memory_bytes(&self) -> usize {
        self.tiles.len() * (TILE_CELLS * 4 + std::mem::size_of::<Tile>())
            + self.index.capacity() * (std::mem::size_of::<(TileCoord, usize)>() + 8)
    }

    /// The tile-aligned bounding box of the observed tiles, as inclusive tile coordinates
    /// `(min, max)`; `None` for an empty map. Tiles allocated but never observed are left
    /// out, so the extent depends only on what was observed.
    pub fn observed_tile_bounds(&self) -> Option<(TileCoord, TileCoord)> {
        let mut it = self
            .tiles
            .iter()
            .filter(|t| t.is_observed())
            .map(|t| t.coord);
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), c| {
            (
                (lo.0.min(c.0), lo.1.min(c.1)),
                (hi.0.max(c.0), hi.1.max(c.1)),
            )
        }))
    }

    /// The tile-aligned rectangle of the observed tiles; `None` for an empty map.
    pub fn observed_rect(&self) -> Option<CellRect> {
        self.observed_tile_bounds()
            .map(|(lo, hi)| CellRect::of_tiles(lo, hi))
    }

    /// The observed area as a dense raster (row 0 at the largest y, as map_server wants),
    /// cut to the tiles that overlap `crop` when one is given, refused before anything is
    /// allocated when it would hold more than `max_cells` cells.
    ///
    /// A sparse map's memory follows what was observed, a raster's the bounding box: one
    /// pose far from the others (a bad odometry line) makes the box, not the map, huge. So
    /// every raster made from input data goes through here with a limit
    /// ([`DEFAULT_MAX_RASTER_CELLS`] unless the caller has another). An empty map, or a
    /// crop that misses every observed tile, gives an empty raster.
    pub fn to_raster_within(
        &self,
        crop: Option<CellRect>,
        max_cells: u64,
    ) -> Result<Raster, RasterTooLarge> {
        let Some(observed) = self.observed_rect() else {
            return Ok(Raster::empty());
        };
        let rect = match crop {
            None => observed,
            Some(c) => match c.tile_aligned().and_then(|c| c.intersect(&observed)) {
                Some(r) => r,
                None => return Ok(Raster::empty()),
            },
        };
        let cells = rect.cell_count();
        if cells > max_cells {
            return Err(RasterTooLarge {
                rect,
                limit: max_cells,
            });
        }
        Ok(self.region(rect))
    }

    /// The observed area as a dense raster (row 0 at the largest y, as map_server wants).
    ///
    /// Unbounded: the raster covers the bounding box of every observed tile, however far
    /// apart they are. For maps built from input data use [`TileMap::to_raster_within`],
    /// which checks the size first.
    pub fn to_raster(&self) -> Raster {
        let Some((lo, hi)) = self.observed_tile_bounds() else {
            return Raster::empty();
        };
        let width = ((hi.0 - lo.0 + 1) * TILE_SIDE) as usize;
        let height = ((hi.1 - lo.1 + 1) * TILE_SIDE) as usize;
        let origin_cell = (lo.0 * TILE_SIDE, lo.1 * TILE_SIDE);
        let mut cells = vec![UNKNOWN; width * height];
        for t in self.tiles.iter().filter(|t| t.is_observed()) {
            let x0 = ((t.coord.0 - lo.0) * TILE_SIDE) as usize;
            let y0 = ((t.coord.1 - lo.1) * TILE_SIDE) as usize;
            for ty in 0..TILE_SIDE as usize {
                let row = height - 1 - (y0 + ty);
                let src = &t.cells[ty * TILE_SIDE as usize..(ty + 1) * TILE_SIDE as usize];
                cells[row * width + x0..row * width + x0 + TILE_SIDE as usize].copy_from_slice(src);
            }
        }
        Raster {
            origin_cell,
            width,
            height,
            cells,
        }
    }

    /// The cells of `rect` as a raster (row 0 at the largest y, like
    /// [`TileMap::to_raster`]), unknown where nothing was observed. Reads only the tiles
    /// the rectangle overlaps.
    pub fn region(&self, rect: CellRect) -> Raster {
        let (w, h) = (rect.width as usize, rect.height as usize);
        let mut cells = vec![UNKNOWN; w * h];
        if w > 0 && h > 0 {
            let (x1, y1) = (
                rect.x + rect.width as i32 - 1,
                rect.y + rect.height as i32 - 1,
            );
            let (lo, hi) = (tile_of(rect.x, rect.y), tile_of(x1, y1));
            for ty in lo.1..=hi.1 {
                for tx in lo.0..=hi.0 {
                    let Some(slot) = self.slot((tx, ty)) else {
                        continue;
                    };
                    let tile = &self.tiles[slot].cells;
                    // The part of the tile inside the rectangle, in cell coordinates.
                    let cx0 = (tx * TILE_SIDE).max(rect.x);
                    let cx1 = (tx * TILE_SIDE + TILE_SIDE - 1).min(x1);
                    for cy in
                        (ty * TILE_SIDE).max(rect.y)..=(ty * TILE_SIDE + TILE_SIDE - 1).min(y1)
                    {
                        let row = h - 1 - (cy - rect.y) as usize;
                        let src = cell_in_tile(cx0, cy);
                        let dst = row * w + (cx0 - rect.x) as usize;
                        let n = (cx1 - cx0 + 1) as usize;
                        cells[dst..dst + n].copy_from_slice(&tile[src..src + n]);
                    }
                }
            }
        }
        Raster {
            origin_cell: (rect.x, rect.y),
            width: w,
            height: h,
            cells,
        }
    }

    /// Rebuilds a map from a raster written by [`TileMap::to_raster`]. Tiles with no
    /// observed cell are not allocated.
    pub fn from_raster(r: &Raster) -> Result<TileMap, String> {
        let side = TILE_SIDE as usize;
        if r.origin_cell.0 % TILE_SIDE != 0
            || r.origin_cell.1 % TILE_SIDE != 0
            || !r.width.is_multiple_of(side)
            || !r.height.is_multiple_of(side)
        {
            return Err(format!("the raster is not aligned to {side}-cell tiles"));
        }
        if r.cells.len() != r.width * r.height {
            return Err(format!(
                "the raster has {} cells, expected {} x {}",
                r.cells.len(),
                r.width,
                r.height
            ));
        }
        let mut map = TileMap::new();
        for ty in 0..r.height / side {
            for tx in 0..r.width / side {
                let coord = (
                    r.origin_cell.0 / TILE_SIDE + tx as i32,
                    r.origin_cell.1 / TILE_SIDE + ty as i32,
                );
                let mut cells = vec![UNKNOWN; TILE_CELLS];
                for y in 0..side {
                    let row = r.height - 1 - (ty * side + y);
                    cells[y * side..(y + 1) * side].copy_from_slice(
                        &r.cells[row * r.width + tx * side..row * r.width + (tx + 1) * side],
                    );
                }
                if cells.iter().any(|&c| c != UNKNOWN) {
                    let slot = map.slot_or_insert(coord);
                    map.tiles[slot].cells = cells;
                }
            }
        }
        Ok(map)
    }

    /// Every observed cell as `((x, y), value)`, sorted: a canonical form for comparing maps
    /// built by different paths.
    pub fn observed_cells(&self) -> Vec<((i32, i32), i32)> {
        let mut out = Vec::new();
        for t in &self.tiles {
            for (i, &v) in t.cells.iter().enumerate() {
                if v != UNKNOWN {
                    let x = t.coord.0 * TILE_SIDE + (i as i32 & (TILE_SIDE - 1));
                    let y = t.coord.1 * TILE_SIDE + (i as i32 >> TILE_BITS);
                    out.push(((x, y), v));
                }
            }
        }
        out.sort_unstable();
        out
    }
}

/// A rectangle of cells: `width × height` cells whose lower-left cell is `(x, y)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
pub struct CellRect {
    /// Cell x of the lower-left cell.
    pub x: i32,
    /// Cell y of the lower-left cell.
    pub y: i32,
    /// Cells across.
    pub width: u32,
    /// Cells up.
    pub height: u32,
}

impl CellRect {
    /// The cells of tiles `lo..=hi` (inclusive tile coordinates).
    pub fn of_tiles(lo: TileCoord, hi: TileCoord) -> CellRect {
        CellRect {
            x: lo.0 * TILE_SIDE,
            y: lo.1 * TILE_SIDE,
            width: ((hi.0 - lo.0 + 1) * TILE_SIDE) as u32,
            height: ((hi.1 - lo.1 + 1) * TILE_SIDE) as u32,
        }
    }

    /// Cells inside, without overflow.
    pub fn cell_count(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }

    /// The smallest rectangle of whole tiles holding `self`; `None` when `self` is empty
    /// or the tiles would leave the `i32` cell range.
    pub fn tile_aligned(&self) -> Option<CellRect> {
        if self.width == 0 || self.height == 0 {
            return None;
        }
        let x1 = i32::try_from(i64::from(self.x) + i64::from(self.width) - 1).ok()?;
        let y1 = i32::try_from(i64::from(self.y) + i64::from(self.height) - 1).ok()?;
        let (lo, hi) = (tile_of(self.x, self.y), tile_of(x1, y1));
        let fits = |lo: i32, hi: i32| {
            (i64::from(hi) + 1) * i64::from(TILE_SIDE) - 1 <= i64::from(i32::MAX)
                && (i64::from(hi) - i64::from(lo) + 1) * i64::from(TILE_SIDE) <= i64::from(u32::MAX)
        };
        (fits(lo.0, hi.0) && fits(lo.1, hi.1)).then(|| CellRect::of_tiles(lo, hi))
    }

    /// A rectangle of `width × height` cells (rounded up to whole tiles) centred on cell
    /// `(cx, cy)`'s tile: the part of a map a live node publishes around the robot when
    /// the whole map would be too large.
    pub fn tiles_around(cx: i32, cy: i32, width: u32, height: u32) -> CellRect {
        let (tx, ty) = tile_of(cx, cy);
        let half = |cells: u32| ((cells.div_ceil(TILE_SIDE as u32)).max(1) as i32 - 1) / 2;
        let (hx, hy) = (half(width), half(height));
        let span = |cells: u32| (cells.div_ceil(TILE_SIDE as u32)).max(1) as i32;
        let lo = (tx.saturating_sub(hx), ty.saturating_sub(hy));
        let hi = (lo.0 + span(width) - 1, lo.1 + span(height) - 1);
        CellRect::of_tiles(lo, hi)
    }

    /// Whether cell `(cx, cy)` lies inside.
    pub fn contains(&self, cx: i32, cy: i32) -> bool {
        cx >= self.x
            && cy >= self.y
            && ((cx - self.x) as i64) < self.width as i64
            && ((cy - self.y) as i64) < self.height as i64
    }

    /// The part of `self` that also lies in `other`; `None` if they do not overlap.
    pub fn intersect(&self, other: &CellRect) -> Option<CellRect> {
        let x0 = self.x.max(other.x) as i64;
        let y0 = self.y.max(other.y) as i64;
        let x1 = (self.x as i64 + self.width as i64).min(other.x as i64 + other.width as i64);
        let y1 = (self.y as i64 + self.height as i64).min(other.y as i64 + other.height as i64);
        (x1 > x0 && y1 > y0).then(|| CellRect {
            x: x0 as i32,
            y: y0 as i32,
            width: (x1 - x0) as u32,
            height: (y1 - y0) as u32,
        })
    }
}

/// The default of the most cells a raster made from a sparse map may hold: 2^28 (1 GiB
/// of `i32` cells, 16384 x 16384 cells, 819 m square at 5 cm). `conegrid map
/// --max-raster-cells` and the live node's option change it.
pub const DEFAULT_MAX_RASTER_CELLS: u64 = 1 << 28;

/// A raster that would hold more cells than allowed ([`TileMap::to_raster_within`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "the map would be a {} x {} cell raster (cells {}..{} x {}..{}), {} cells, more than the limit of {}",
    rect.width, rect.height, rect.x, i64::from(rect.x) + i64::from(rect.width),
    rect.y, i64::from(rect.y) + i64::from(rect.height), rect.cell_count(), limit
)]
pub struct RasterTooLarge {
    /// The cells the raster would cover.
    pub rect: CellRect,
    /// The limit it exceeds.
    pub limit: u64,
}

/// A dense rectangle of cells: the export form of a map.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Raster {
    /// Cell coordinates of the lower-left cell.
    pub origin_cell: (i32, i32),
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major, row 0 at the largest y (top of the image).
    pub cells: Vec<i32>,
}

impl Raster {
    /// No cells (what an empty map exports).
    pub fn empty() -> Raster {
        Raster {
            origin_cell: (0, 0),
            width: 0,
            height: 0,
            cells: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negative_cells_land_in_negative_tiles() {
        assert_eq!(tile_of(-1, -1), (-1, -1));
        assert_eq!(tile_of(-64, 63), (-1, 0));
        assert_eq!(tile_of(-65, 64), (-2, 1));
        assert_eq!(cell_in_tile(-1, -1), TILE_CELLS - 1);
        assert_eq!(cell_in_tile(-64, 0), 0);
    }

    #[test]
    fn the_first_take_reports_every_observed_tile_then_only_changes() {
        let mut m = TileMap::new();
        let s = m.slot_or_insert((2, -1));
        m.tiles[s].cells[5] = 7;
        m.slot_or_insert((9, 9)); // allocated, never observed
        m.write_tile((0, 0), &vec![3; TILE_CELLS]);
        assert_eq!(m.take_changed_tiles(), vec![(0, 0), (2, -1)]);
        assert!(m.take_changed_tiles().is_empty());
        m.write_tile((0, 0), &vec![3; TILE_CELLS]); // the same values: no change
        m.write_tile((1, 0), &vec![UNKNOWN; TILE_CELLS]); // nothing observed: not kept
        assert!(m.take_changed_tiles().is_empty());
        m.write_tile((0, 0), &vec![4; TILE_CELLS]);
        m.retain_tiles(|c| c != (2, -1));
        assert_eq!(m.take_changed_tiles(), vec![(0, 0), (2, -1)]);
        assert_eq!(m.get(2 * 64 + 5, -64), UNKNOWN);
    }

    #[test]
    fn rasters_are_bounded_before_they_are_allocated() {
        let mut m = TileMap::new();
        // Two observed cells 2 million cells (100 km at 5 cm) apart on each axis: a
        // raster of 4e12 cells.
        for x in [0, 2_000_000] {
            let s = m.slot_or_insert(tile_of(x, x));
            m.tiles[s].cells[cell_in_tile(x, x)] = 1;
        }
        let err = m
            .to_raster_within(None, DEFAULT_MAX_RASTER_CELLS)
            .unwrap_err();
        assert_eq!(err.rect, m.observed_rect().unwrap());
        assert!(
            err.to_string().contains("more than the limit of 268435456"),
            "{err}"
        );
        // A crop around one of them gives just its tile.
        let crop = CellRect {
            x: 2_000_001,
            y: 2_000_001,
            width: 20,
            height: 10,
        };
        let r = m.to_raster_within(Some(crop), 4096).unwrap();
        assert_eq!(
            (r.origin_cell, r.width, r.height),
            ((2_000_000, 2_000_000), 64, 64)
        );
        assert_eq!(r.cells.iter().filter(|&&c| c != UNKNOWN).count(), 1);
        // A crop that misses everything observed is an empty raster; so is an empty map.
        let away = CellRect {
            x: -500,
            y: -500,
            width: 1,
            height: 1,
        };
        assert_eq!(
            m.to_raster_within(Some(away), 4096).unwrap(),
            Raster::empty()
        );
        assert_eq!(
            TileMap::new().to_raster_within(None, 0).unwrap(),
            Raster::empty()
        );
        // Within the limit it is the unbounded raster, cell for cell.
        let mut near = TileMap::new();
        near.write_tile((-1, 2), &vec![3; TILE_CELLS]);
        near.write_tile((1, 0), &vec![4; TILE_CELLS]);
        assert_eq!(
            near.to_raster_within(None, u64::MAX).unwrap(),
            near.to_raster()
        );
    }

    #[test]
    fn rectangles_round_out_to_tiles_and_centre_on_a_cell() {
        let r = CellRect {
            x: -1,
            y: 63,
            width: 2,
            height: 2,
        };
        assert_eq!(r.tile_aligned(), Some(CellRect::of_tiles((-1, 0), (0, 1))));
        assert_eq!(CellRect::default().tile_aligned(), None);
        let edge = CellRect {
            x: i32::MAX,
            y: 0,
            width: 2,
            height: 1,
        };
        assert_eq!(edge.tile_aligned(), None);
        let around = CellRect::tiles_around(10, -10, 192, 64);
        assert_eq!(around, CellRect::of_tiles((-1, -1), (1, -1)));
        assert!(around.contains(10, -10));
    }

    #[test]
    fn raster_round_trip_keeps_every_cell() {
        let mut m = TileMap::new();
        for &(x, y, v) in &[(-1, -1, 5), (0, 0, -7), (63, 64, 9), (-200, 130, 1)] {
            let s = m.slot_or_insert(tile_of(x, y));
            m.tiles[s].cells[cell_in_tile(x, y)] = v;
        }
        m.slot_or_insert((50, 50)); // allocated, never observed: not exported
        let r = m.to_raster();
        assert_eq!(r.origin_cell, (-256, -64));
        let back = TileMap::from_raster(&r).unwrap();
        assert_eq!(back.observed_cells(), m.observed_cells());
        assert_eq!(back.get(-1, -1), 5);
        assert_eq!(back.get(63, 64), 9);
        assert_eq!(back.tile_count(), 4);
    }
}
