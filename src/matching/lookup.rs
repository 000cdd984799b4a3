//! The lookup grids a matcher scores against, kept current with the map tile by tile.
//!
//! Level 0 is a smeared likelihood: every occupied cell's value (its log-odds scaled to
//! `u16`) spread to its neighbours with a Gaussian falloff, the neighbourhood's maximum
//! kept (Olson 2009), so a point a little off a wall still scores. Level `k` holds, for
//! each cell `(x, y)`, the maximum of level 0 over `[x, x + 2^k) × [y, y + 2^k)`: the
//! score of a candidate on level `k` bounds the scores of all `4^k` whole-cell shifts it
//! stands for (Cartographer's precomputation grids), which is what lets branch and bound
//! skip most of the search window.
//!
//! Rebuilding every level after every scan would cost far more than the matching itself,
//! so the pyramid follows the map's changed tiles (taken as the matcher's reader of
//! [`crate::Mapper::take_changed_tiles`], so a caller taking them too, e.g. a live
//! publisher, does not take them from the pyramid): it recomputes the cell values of
//! those tiles, and only where a value moved does it redo the smear and the levels
//! above, over the smallest rectangle that can depend on it. All of it is integer
//! arithmetic on values the host computed once, so the grids are a pure function of the
//! map.

use crate::fixed::UNKNOWN;
use crate::map::{CellRect, TileCoord, TILE_SIDE};
use crate::mapper::ChangeReader;
use crate::matching::LookupGrid;
use crate::Mapper;

/// Tiles of room left around the map when the grids are (re)allocated, so that a robot
/// exploring a building does not reallocate after every scan.
const GROW_MARGIN_TILES: i32 = 4;

/// The likelihood grid and its max-pooled levels.
#[derive(Clone, Debug)]
pub(crate) struct LookupPyramid {
    /// Per cell: the unsmeared value of the map cell (what changes are detected on).
    occupancy: LookupGrid,
    /// `levels[0]` is the smeared grid, `levels[k]` its `2^k` max-pool.
    levels: Vec<LookupGrid>,
    /// Smear kernel: `kernel[dy * (2r + 1) + dx]` over `-r..=r`, in 1/65535.
    kernel: Vec<u32>,
    radius: i32,
    /// Log-odds (Q12) at which a cell scores the most.
    saturation: i32,
    /// Tiles of room around the map when the grids are allocated.
    margin_tiles: i32,
    /// Which of the mapper's change readers this is; made at the first update.
    reader: Option<ChangeReader>,
}

impl LookupPyramid {
    /// An empty pyramid of `levels` grids (at least 1), smearing `radius` cells with a
    /// Gaussian of standard deviation `sigma` cells; cells at log-odds `saturation` (Q12,
    /// > 0) or above score `u16::MAX`.
    pub(crate) fn new(levels: u32, radius: u32, sigma: f64, saturation: i32) -> LookupPyramid {
        let r = radius as i32;
        let mut kernel = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
        for dy in -r..=r {
            for dx in -r..=r {
                let d2 = f64::from(dx * dx + dy * dy);
                let w = if sigma > 0.0 {
                    (-d2 / (2.0 * sigma * sigma)).exp()
                } else if d2 == 0.0 {
                    1.0
                } else {
                    0.0
                };
                kernel.push((w * 65535.0).round() as u32);
            }
        }
        let empty = LookupGrid {
            origin_x: 0,
            origin_y: 0,
            width: 0,
            height: 0,
            values: Vec::new(),
        };
        LookupPyramid {
            occupancy: empty.clone(),
            levels: vec![empty; levels.max(1) as usize],
            kernel,
            radius: r,
            saturation: saturation.max(1),
            margin_tiles: GROW_MARGIN_TILES,
            reader: None,
        }
    }

    /// Leaves `tiles` of room around the map when allocating (a map that will not grow
    /// needs none beyond what a search reaches).
    pub(crate) fn set_margin_tiles(&mut self, tiles: i32) {
        self.margin_tiles = tiles.max(0);
    }

    /// Forgets the unsmeared values, which only updates need.
    pub(crate) fn freeze(&mut self) {
        self.occupancy.values = Vec::new();
        self.occupancy.width = 0;
        self.occupancy.height = 0;
    }

    /// Level `k`'s grid.
    pub(crate) fn level(&self, k: usize) -> &LookupGrid {
        &self.levels[k]
    }

    /// How many levels there are.
    pub(crate) fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// Brings the grids up to date with the tiles of `mapper`'s map that changed since
    /// the last call.
    pub(crate) fn update(&mut self, mapper: &mut Mapper) -> crate::Result<()> {
        let reader = *self
            .reader
            .get_or_insert_with(|| mapper.add_change_reader());
        let changed = mapper.take_changes_for(reader)?;
        if changed.is_empty() {
            return Ok(());
        }
        if !changed.iter().all(|&t| self.holds_tile(t)) {
            return self.rebuild(mapper, &changed);
        }
        let mut dirty = Vec::new();
        for &tile in &changed {
            let rect = CellRect::of_tiles(tile, tile);
            let raster = mapper.read_region(rect)?;
            if let Some(d) = self.store_occupancy(rect, &raster.cells) {
                dirty.push(d);
            }
        }
        self.refresh(&dirty);
        Ok(())
    }

    fn holds_tile(&self, (tx, ty): TileCoord) -> bool {
        let g = &self.occupancy;
        let (x, y) = (tx * TILE_SIDE, ty * TILE_SIDE);
        x >= g.origin_x
            && y >= g.origin_y
            && i64::from(x) + i64::from(TILE_SIDE) <= i64::from(g.origin_x) + i64::from(g.width)
            && i64::from(y) + i64::from(TILE_SIDE) <= i64::from(g.origin_y) + i64::from(g.height)
    }

    /// Reallocates every grid to cover the map and the `new` tiles with a margin, and
    /// recomputes them from the whole map.
    fn rebuild(&mut self, mapper: &mut Mapper, new: &[TileCoord]) -> crate::Result<()> {
        let g = &self.occupancy;
        let mut lo = (i32::MAX, i32::MAX);
        let mut hi = (i32::MIN, i32::MIN);
        if g.width > 0 {
            lo = (g.origin_x / TILE_SIDE, g.origin_y / TILE_SIDE);
            hi = (
                (g.origin_x + g.width as i32) / TILE_SIDE - 1,
                (g.origin_y + g.height as i32) / TILE_SIDE - 1,
            );
            lo = (lo.0 + self.margin_tiles, lo.1 + self.margin_tiles);
            hi = (hi.0 - self.margin_tiles, hi.1 - self.margin_tiles);
        }
        for &(tx, ty) in new {
            lo = (lo.0.min(tx), lo.1.min(ty));
            hi = (hi.0.max(tx), hi.1.max(ty));
        }
        let lo = (lo.0 - self.margin_tiles, lo.1 - self.margin_tiles);
        let hi = (hi.0 + self.margin_tiles, hi.1 + self.margin_tiles);
        let rect = CellRect::of_tiles(lo, hi);
        let blank = LookupGrid {
            origin_x: rect.x,
            origin_y: rect.y,
            width: rect.width,
            height: rect.height,
            values: vec![0; rect.width as usize * rect.height as usize],
        };
        self.occupancy = blank.clone();
        for level in &mut self.levels {
            *level = blank.clone();
        }
        let raster = mapper.read_region(rect)?;
        if let Some(d) = self.store_occupancy(rect, &raster.cells) {
            self.refresh(&[d]);
        }
        Ok(())
    }

    /// The score of a raw map value before smearing.
    fn cell_value(&self, raw: i32) -> u16 {
        if raw == UNKNOWN || raw <= 0 {
            return 0;
        }
        let v = i64::from(raw.min(self.saturation)) * 65535 / i64::from(self.saturation);
        v as u16
    }

    /// Writes the values of `rect`'s cells (a raster, row 0 at the largest y) and returns
    /// the rectangle of those that changed.
    fn store_occupancy(&mut self, rect: CellRect, raster: &[i32]) -> Option<CellRect> {
        let (w, h) = (rect.width as i32, rect.height as i32);
        let (mut lo, mut hi) = ((i32::MAX, i32::MAX), (i32::MIN, i32::MIN));
        for row in 0..h {
            let cy = rect.y + h - 1 - row;
            for col in 0..w {
                let cx = rect.x + col;
                let v = self.cell_value(raster[(row * w + col) as usize]);
                let i = index(&self.occupancy, cx, cy);
                if self.occupancy.values[i] != v {
                    self.occupancy.values[i] = v;
                    lo = (lo.0.min(cx), lo.1.min(cy));
                    hi = (hi.0.max(cx), hi.1.max(cy));
                }
            }
        }
        (lo.0 <= hi.0).then(|| CellRect {
            x: lo.0,
            y: lo.1,
            width: (hi.0 - lo.0 + 1) as u32,
            height: (hi.1 - lo.1 + 1) as u32,
        })
    }

    /// Recomputes the smear and every level over what depends on the `dirty` cells.
    fn refresh(&mut self, dirty: &[CellRect]) {
        let r = self.radius;
        let bounds = whole(&self.occupancy);
        let smeared: Vec<CellRect> = dirty
            .iter()
            .filter_map(|d| grow(d, r, r, r, r).intersect(&bounds))
            .collect();
        for rect in &smeared {
            self.smear(rect);
        }
        for k in 1..self.levels.len() {
            let reach = (1 << k) - 1;
            let half = 1 << (k - 1);
            for d in &smeared {
                if let Some(rect) = grow(d, reach, reach, 0, 0).intersect(&bounds) {
                    self.pool(k, half, &rect);
                }
            }
        }
    }

    fn smear(&mut self, rect: &CellRect) {
        let r = self.radius;
        let side = 2 * r + 1;
        for cy in rect.y..rect.y + rect.height as i32 {
            for cx in rect.x..rect.x + rect.width as i32 {
                let mut best = 0u32;
                for dy in -r..=r {
                    for dx in -r..=r {
                        let v = u32::from(self.occupancy.value(cx + dx, cy + dy));
                        if v != 0 {
                            let k = self.kernel[((dy + r) * side + dx + r) as usize];
                            best = best.max(v * k / 65535);
                        }
                    }
                }
                let i = index(&self.levels[0], cx, cy);
                self.levels[0].values[i] = best as u16;
            }
        }
    }

    fn pool(&mut self, k: usize, half: i32, rect: &CellRect) {
        let (below, above) = self.levels.split_at_mut(k);
        let (src, dst) = (&below[k - 1], &mut above[0]);
        for cy in rect.y..rect.y + rect.height as i32 {
            for cx in rect.x..rect.x + rect.width as i32 {
                let v = src
                    .value(cx, cy)
                    .max(src.value(cx + half, cy))
                    .max(src.value(cx, cy + half))
                    .max(src.value(cx + half, cy + half));
                let i = index(dst, cx, cy);
                dst.values[i] = v;
            }
        }
    }
}

fn index(g: &LookupGrid, cx: i32, cy: i32) -> usize {
    (cy - g.origin_y) as usize * g.width as usize + (cx - g.origin_x) as usize
}

fn whole(g: &LookupGrid) -> CellRect {
    CellRect {
        x: g.origin_x,
        y: g.origin_y,
        width: g.width,
        height: g.height,
    }
}

/// `rect` grown by the given cells on each side (left, down, right, up).
fn grow(rect: &CellRect, left: i32, down: i32, right: i32, up: i32) -> CellRect {
    CellRect {
        x: rect.x - left,
        y: rect.y - down,
        width: (rect.width as i32 + left + right) as u32,
        height: (rect.height as i32 + down + up) as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pyramid over a hand-made occupancy, refreshed as a whole.
    fn pyramid_of(cells: &[(i32, i32, u16)], levels: u32) -> LookupPyramid {
        let mut p = LookupPyramid::new(levels, 1, 1.0, 4096);
        let blank = LookupGrid {
            origin_x: -8,
            origin_y: -8,
            width: 16,
            height: 16,
            values: vec![0; 256],
        };
        p.occupancy = blank.clone();
        p.levels = vec![blank; levels as usize];
        for &(x, y, v) in cells {
            let i = index(&p.occupancy, x, y);
            p.occupancy.values[i] = v;
        }
        let all = whole(&p.occupancy);
        p.refresh(&[all]);
        p
    }

    #[test]
    fn levels_bound_every_shift_they_stand_for() {
        let p = pyramid_of(&[(0, 0, 60000), (3, -2, 30000), (-5, 4, 65535)], 4);
        for k in 0..4 {
            let side = 1 << k;
            for y in -8..8 {
                for x in -8..8 {
                    let mut want = 0;
                    for dy in 0..side {
                        for dx in 0..side {
                            want = want.max(p.level(0).value(x + dx, y + dy));
                        }
                    }
                    assert_eq!(p.level(k).value(x, y), want, "level {k} at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn the_smear_falls_off_with_distance() {
        let p = pyramid_of(&[(0, 0, 65535)], 1);
        let g = p.level(0);
        assert_eq!(g.value(0, 0), 65535);
        assert!(g.value(1, 0) < 65535 && g.value(1, 0) > g.value(1, 1));
        assert!(g.value(1, 1) > 0);
        assert_eq!(g.value(2, 0), 0);
    }
}
