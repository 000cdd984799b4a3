//! The sparse log-odds grid: square tiles of `TILE_SIDE²` cells, allocated when first
//! touched and keyed by `i32` tile coordinates, so the map is unbounded in every direction
//! and its memory follows the observed area.
//!
//! Cells hold fixed-point log-odds ([`crate::fixed`]), or [`UNKNOWN`]. The same tile
//! layout is what the GPU pool holds, so moving tiles between host and GPU is a copy.

pub use crate::cell::{CellClass, Classify};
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
#[derive(Clone, Debug, Default)]
pub struct TileMap {
    index: HashMap<TileCoord, usize>,
    tiles: Vec<Tile>,
}

impl TileMap {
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

    /// The slot of a tile, allocating it (all unknown) if needed.
    pub fn slot_or_insert(&mut self, coord: TileCoord) -> usize {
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
        self.index.insert(coord, slot);
        slot
    }

    /// The slot of a tile, if allocated.
    pub fn slot(&self, coord: TileCoord) -> Option<usize> {
        self.index.get(&coord).copied()
    }

    /// All allocated tiles, in slot order.
    pub fn tiles(&self) -> &[Tile] {
        &self.tiles
    }

    /// All allocated tiles, mutably. Slots and coordinates must not be changed.
    pub fn tiles_mut(&mut self) -> &mut [Tile] {
        &mut self.tiles
    }

    /// Replaces the cells of an allocated tile (a tile coming back from the GPU pool).
    pub fn set_tile_cells(&mut self, slot: usize, cells: Vec<i32>) {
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

    /// The observed area as a dense raster (row 0 at the largest y, as map_server wants).
    pub fn to_raster(&self) -> Raster {
        let Some((lo, hi)) = self.observed_tile_bounds() else {
            return Raster {
                origin_cell: (0, 0),
                width: 0,
                height: 0,
                cells: Vec::new(),
            };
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

/// A dense rectangle of cells: the export form of a map.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Raster {
    /// Cell coordinates of the lower-left cell.
    pub origin_cell: (i32, i32),
    pub width: usize,
    pub height: usize,
    /// Row-major, row 0 at the largest y (top of the image).
    pub cells: Vec<i32>,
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
