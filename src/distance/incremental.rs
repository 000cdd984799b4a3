//! The distance field of a growing sparse map, kept up to date tile by tile.
//!
//! [`TileDistance`] holds, for every observed tile of a [`TileMap`], the tile's obstacle
//! mask and its squared distances (capped at the maximum distance `D`). After an insert,
//! [`TileDistance::update`] is given the tiles the map reports as changed
//! ([`TileMap::take_changed_tiles`]). Of those it compares the obstacle masks cell by
//! cell: only cells whose obstacle flag moved can move any distance, and a cell's capped
//! distance depends only on sites nearer than `D`. So what is recomputed is the box of
//! each tile's moved cells grown by `D` (and every cell of a tile observed for the first
//! time); nearby boxes are merged while one window over both is no more work than two,
//! and each box is computed from one window padded by `D` cells on every side (every
//! site nearer than `D` to its cells lies in it), so the result is the full transform's,
//! bit for bit. A scan moves the sites of a few cells, so an update is a few small
//! transforms, not a transform of every tile it touched.
//!
//! The field is that of the whole plane: a cell of a tile nobody observed is unknown
//! (an obstacle exactly when unknown counts as occupied), and nothing is special about
//! the edge of the observed area. [`TileDistance::full`] computes it from scratch, which
//! is what the tests compare every incremental step with.

use super::{transform, DistanceField, DistanceOptions, UnknownAs};
use crate::cell::Classify;
use crate::error::Result;
use crate::fixed::UNKNOWN;
use crate::map::{CellRect, TileCoord, TileMap, TILE_CELLS, TILE_SIDE};
use rayon::prelude::*;
use std::collections::{BTreeSet, HashMap};

/// Tiles per side of a recompute block: the changes in one block are recomputed from one
/// window, so the padding is paid once for nearby changes.
pub const BLOCK_TILES: i32 = 4;

/// Cell bounds `(x0, y0, x1, y1)`, half-open, in `i64` so that padding cannot overflow.
type Bounds = (i64, i64, i64, i64);

/// New distances for the cells `x0..x1 × y0..y1` of a tile (in-tile coordinates),
/// row-major.
#[derive(Debug)]
struct Patch {
    tile: TileCoord,
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
    values: Vec<i32>,
}

/// One observed tile's obstacles and distances, both in tile order (row 0 at the lowest y).
#[derive(Clone, Debug)]
struct TileField {
    obstacles: Vec<u8>,
    squared: Vec<i32>,
}

/// The distance field of a sparse map, tile by tile.
#[derive(Clone, Debug)]
pub struct TileDistance {
    options: DistanceOptions,
    classify: Classify,
    tiles: HashMap<TileCoord, TileField>,
}

/// What an update recomputed.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct UpdateReport {
    /// Tiles whose distances changed (or that are new, or were dropped), sorted.
    pub changed: Vec<TileCoord>,
    /// Tiles whose distances were recomputed.
    pub recomputed: usize,
    /// Cells the windows held (the work done).
    pub window_cells: u64,
}

impl TileDistance {
    /// An empty field with these options ([`Error::Config`](crate::Error::Config) for a
    /// cap out of range).
    pub fn new(options: DistanceOptions, classify: Classify) -> Result<TileDistance> {
        options.validate()?;
        Ok(TileDistance {
            options,
            classify,
            tiles: HashMap::new(),
        })
    }

    /// The field of `map` from scratch.
    pub fn full(
        map: &TileMap,
        options: DistanceOptions,
        classify: Classify,
    ) -> Result<TileDistance> {
        let mut field = TileDistance::new(options, classify)?;
        let all: Vec<TileCoord> = map.tiles().iter().map(|t| t.coord).collect();
        field.update(map, &all)?;
        Ok(field)
    }

    /// The options the field is computed with.
    pub fn options(&self) -> &DistanceOptions {
        &self.options
    }

    /// The squared distance of cell `(cx, cy)`, if its tile is observed.
    pub fn squared_at(&self, cx: i32, cy: i32) -> Option<i32> {
        self.tiles
            .get(&crate::map::tile_of(cx, cy))
            .map(|t| t.squared[crate::map::cell_in_tile(cx, cy)])
    }

    /// The squared distances of one observed tile, in tile order.
    pub fn tile(&self, coord: TileCoord) -> Option<&[i32]> {
        self.tiles.get(&coord).map(|t| t.squared.as_slice())
    }

    /// The observed tiles, sorted.
    pub fn tile_coords(&self) -> Vec<TileCoord> {
        let mut v: Vec<TileCoord> = self.tiles.keys().copied().collect();
        v.sort_unstable();
        v
    }

    /// The field over `rect` in raster order (row 0 at the largest y), as the map's
    /// raster of the same rectangle has it; cells of unobserved tiles hold the cap.
    pub fn to_field(&self, rect: CellRect) -> DistanceField {
        let (w, h) = (rect.width as usize, rect.height as usize);
        let cap2 = (self.options.max_distance as i32).pow(2);
        let mut squared = vec![cap2; w * h];
        squared
            .par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(row, out)| {
                let cy = rect.y + (h - 1 - row) as i32;
                for (i, v) in out.iter_mut().enumerate() {
                    if let Some(d) = self.squared_at(rect.x + i as i32, cy) {
                        *v = d;
                    }
                }
            });
        DistanceField {
            width: w,
            height: h,
            max_distance: self.options.max_distance,
            squared,
        }
    }

    /// Lowers the distances around a new site at cell `(px, py)` to their distance
    /// from it: exact for an unsigned field where no site was removed nearby (and
    /// harmless where one was, the removal's window being exact already), since a new
    /// site changes a capped distance only to its own, within the cap. Marks the tiles it
    /// lowered.
    fn add_site(&mut self, px: i64, py: i64, changed: &mut BTreeSet<TileCoord>) {
        let d = i64::from(self.options.max_distance);
        let side = i64::from(TILE_SIDE);
        let (x0, y0, x1, y1) = (px - d + 1, py - d + 1, px + d, py + d);
        for ty in y0.div_euclid(side)..=(y1 - 1).div_euclid(side) {
            for tx in x0.div_euclid(side)..=(x1 - 1).div_euclid(side) {
                let coord = (tx as i32, ty as i32);
                let Some(tile) = self.tiles.get_mut(&coord) else {
                    continue;
                };
                let (ox, oy) = (tx * side, ty * side);
                let mut lowered = false;
                for cy in y0.max(oy)..y1.min(oy + side) {
                    let dy2 = (cy - py) * (cy - py);
                    let row = ((cy - oy) * side) as usize;
                    for cx in x0.max(ox)..x1.min(ox + side) {
                        let d2 = ((cx - px) * (cx - px) + dy2) as i32;
                        let cell = &mut tile.squared[row + (cx - ox) as usize];
                        if d2 < *cell {
                            *cell = d2;
                            lowered = true;
                        }
                    }
                }
                if lowered {
                    changed.insert(coord);
                }
            }
        }
    }

    /// The obstacle mask of a tile nobody observed.
    fn unobserved_mask(&self) -> u8 {
        (self.options.unknown == UnknownAs::Occupied) as u8
    }

    /// Brings the field up to date with `map` after the tiles in `changed` changed.
    pub fn update(&mut self, map: &TileMap, changed: &[TileCoord]) -> Result<UpdateReport> {
        let unknown = self.options.unknown;
        let classify = self.classify;
        let unobserved = self.unobserved_mask();
        // New obstacle masks, and the cells whose sites moved.
        let mut fresh: Vec<TileCoord> = Vec::new();
        let mut dropped: Vec<TileCoord> = Vec::new();
        let masks: Vec<(TileCoord, Option<Vec<u8>>)> = changed
            .par_iter()
            .with_min_len(16)
            .map(|&c| {
                let tile = map
                    .slot(c)
                    .map(|slot| &map.tiles()[slot])
                    .filter(|t| t.is_observed());
                (c, tile.map(|t| obstacle_mask(&t.cells, &classify, unknown)))
            })
            .collect();
        // Unsigned, a new site only lowers distances, to at most its own: it is applied
        // by a min over the cells around it ([`TileDistance::add_site`]), and only
        // removed sites call for a transform. Signed, a new obstacle also moves the
        // inside distances up, so every moved site does.
        let add_by_min = !self.options.signed;
        let recomputes: fn(u8, u8) -> bool = if add_by_min {
            |old, new| old > new
        } else {
            |old, new| old != new
        };
        let mut moved: Vec<(TileCoord, Bounds)> = Vec::new();
        let mut added: Vec<(TileCoord, (i64, i64))> = Vec::new();
        for (c, mask) in masks {
            let old = self.tiles.get(&c).map(|t| t.obstacles.as_slice());
            if let Some(b) = moved_sites(c, old, mask.as_deref(), unobserved, recomputes) {
                moved.push((c, b));
            }
            if add_by_min {
                new_sites(c, old, mask.as_deref(), unobserved, &mut added);
            }
            match (self.tiles.get_mut(&c), mask) {
                (Some(t), Some(m)) => t.obstacles = m,
                (Some(_), None) => {
                    self.tiles.remove(&c);
                    dropped.push(c);
                }
                (None, Some(m)) => {
                    self.tiles.insert(
                        c,
                        TileField {
                            obstacles: m,
                            squared: vec![0; TILE_CELLS],
                        },
                    );
                    fresh.push(c);
                }
                (None, None) => {}
            }
        }
        // A min over each new site's (2D − 1)² cells is cheap for a scan's few sites
        // under a small cap; past the cells of the whole field (a first update, a large
        // cap) the new sites are recomputed like removed ones instead.
        let reach = 2 * u64::from(self.options.max_distance) - 1;
        let min_cells = (added.len() as u64).saturating_mul(reach * reach);
        if min_cells > (self.tiles.len() * TILE_CELLS) as u64 {
            let mut per_tile: HashMap<TileCoord, Bounds> = HashMap::new();
            for (tile, (x, y)) in added.drain(..) {
                let cell = (x, y, x + 1, y + 1);
                let e = per_tile.entry(tile).or_insert(cell);
                *e = union(*e, cell);
            }
            moved.extend(per_tile);
        }
        // What to recompute: the cells within D of a cell whose site moved, and every
        // cell of a new tile; farther cells keep their values, since a capped distance
        // depends only on sites nearer than the cap.
        let d = i64::from(self.options.max_distance);
        let side = i64::from(TILE_SIDE);
        let mut outputs: Vec<(TileCoord, Bounds)> = moved
            .into_iter()
            .map(|(c, b)| (c, (b.0 - d, b.1 - d, b.2 + d, b.3 + d)))
            .collect();
        outputs.extend(fresh.iter().map(|&t| {
            let (x, y) = (i64::from(t.0) * side, i64::from(t.1) * side);
            (t, (x, y, x + side, y + side))
        }));
        let outputs = if outputs.len() <= MERGE_EXACTLY {
            merge_while_cheaper(outputs.into_iter().map(|(_, b)| b).collect(), d)
        } else {
            // Many changes (a first update, a large insert): one box per block of tiles,
            // so the cost of planning stays linear.
            let mut blocks: HashMap<TileCoord, Bounds> = HashMap::new();
            for (tile, b) in outputs {
                let key = (
                    tile.0.div_euclid(BLOCK_TILES),
                    tile.1.div_euclid(BLOCK_TILES),
                );
                let e = blocks.entry(key).or_insert(b);
                *e = union(*e, b);
            }
            blocks.into_values().collect()
        };
        let windows = self.windows(outputs);
        let results: Vec<Vec<Patch>> = windows
            .par_iter()
            .map(|&(output, input)| self.recompute(output, input))
            .collect::<Result<_>>()?;
        let mut report = UpdateReport::default();
        let mut changed_out: BTreeSet<TileCoord> = dropped.into_iter().collect();
        changed_out.extend(fresh.iter().copied());
        report.window_cells = windows
            .iter()
            .map(|(_, input)| (input.2 - input.0) as u64 * (input.3 - input.1) as u64)
            .sum();
        let mut touched: BTreeSet<TileCoord> = BTreeSet::new();
        for patch in results.into_iter().flatten() {
            touched.insert(patch.tile);
            let t = self
                .tiles
                .get_mut(&patch.tile)
                .expect("patched tiles are observed");
            let w = (patch.x1 - patch.x0) as usize;
            let mut moved = false;
            for (row, values) in (patch.y0..patch.y1).zip(patch.values.chunks_exact(w)) {
                let at = (row * TILE_SIDE + patch.x0) as usize;
                let cells = &mut t.squared[at..at + w];
                if cells != values {
                    cells.copy_from_slice(values);
                    moved = true;
                }
            }
            if moved {
                changed_out.insert(patch.tile);
            }
        }
        for &(_, (px, py)) in &added {
            self.add_site(px, py, &mut changed_out);
        }
        report.recomputed = touched.len();
        report.changed = changed_out.into_iter().collect();
        Ok(report)
    }

    /// The windows to recompute, each as (output, input) cell bounds: one per block's
    /// output bounds, clipped to the domain, its input padded by the cap; or the whole
    /// domain as one when that is less work. The domain is the observed tiles' bounding
    /// box, with a ring of one cell when unknown counts as occupied: beyond it every cell
    /// is unknown, so there are no sites (unknown as free), or the ring's sites are at
    /// least as near as any beyond it (a segment from inside to a site beyond crosses the
    /// ring no farther away).
    fn windows(&self, outputs: Vec<Bounds>) -> Vec<(Bounds, Bounds)> {
        if outputs.is_empty() || self.tiles.is_empty() {
            return Vec::new();
        }
        let lo = self
            .tiles
            .keys()
            .fold((i32::MAX, i32::MAX), |a, t| (a.0.min(t.0), a.1.min(t.1)));
        let hi = self
            .tiles
            .keys()
            .fold((i32::MIN, i32::MIN), |a, t| (a.0.max(t.0), a.1.max(t.1)));
        let ring = i64::from(self.options.unknown == UnknownAs::Occupied);
        let d = i64::from(self.options.max_distance);
        let side = i64::from(TILE_SIDE);
        let domain = (
            i64::from(lo.0) * side - ring,
            i64::from(lo.1) * side - ring,
            (i64::from(hi.0) + 1) * side + ring,
            (i64::from(hi.1) + 1) * side + ring,
        );
        let clip = |b: Bounds| {
            (
                b.0.max(domain.0),
                b.1.max(domain.1),
                b.2.min(domain.2),
                b.3.min(domain.3),
            )
        };
        let area = |b: &Bounds| ((b.2 - b.0).max(0) as u64) * ((b.3 - b.1).max(0) as u64);
        let mut windows: Vec<(Bounds, Bounds)> = outputs
            .into_iter()
            .map(clip)
            .filter(|b| b.0 < b.2 && b.1 < b.3)
            .map(|b| (b, clip((b.0 - d, b.1 - d, b.2 + d, b.3 + d))))
            .collect();
        let work: u64 = windows.iter().map(|(_, input)| area(input)).sum();
        if windows.len() > 1 && work >= area(&domain) {
            windows = vec![(domain, domain)];
        }
        windows.sort_unstable();
        windows
    }

    /// The new distances of the cells in `output` (inside observed tiles), from one
    /// transform of `input`, as patches of the tiles they fall in.
    fn recompute(&self, output: Bounds, input: Bounds) -> Result<Vec<Patch>> {
        let window = CellRect {
            x: input.0 as i32,
            y: input.1 as i32,
            width: (input.2 - input.0) as u32,
            height: (input.3 - input.1) as u32,
        };
        let field = self.window_field(window)?;
        let (w, side) = (window.width as i64, i64::from(TILE_SIDE));
        let mut patches = Vec::new();
        let (tx0, ty0) = (output.0.div_euclid(side), output.1.div_euclid(side));
        let (tx1, ty1) = (
            (output.2 - 1).div_euclid(side),
            (output.3 - 1).div_euclid(side),
        );
        let tiles: Vec<TileCoord> = if (tx1 - tx0 + 1) * (ty1 - ty0 + 1) <= self.tiles.len() as i64
        {
            (ty0..=ty1)
                .flat_map(|y| (tx0..=tx1).map(move |x| (x as i32, y as i32)))
                .filter(|c| self.tiles.contains_key(c))
                .collect()
        } else {
            let inside = |c: &&TileCoord| {
                (tx0..=tx1).contains(&i64::from(c.0)) && (ty0..=ty1).contains(&i64::from(c.1))
            };
            self.tiles.keys().filter(inside).copied().collect()
        };
        for tile in tiles {
            let (ox, oy) = (i64::from(tile.0) * side, i64::from(tile.1) * side);
            let (x0, y0) = (output.0.max(ox) - ox, output.1.max(oy) - oy);
            let (x1, y1) = (output.2.min(ox + side) - ox, output.3.min(oy + side) - oy);
            let mut values = Vec::with_capacity(((x1 - x0) * (y1 - y0)) as usize);
            for y in y0..y1 {
                let at = ((oy + y - input.1) * w + (ox + x0 - input.0)) as usize;
                values.extend_from_slice(&field.squared[at..at + (x1 - x0) as usize]);
            }
            patches.push(Patch {
                tile,
                x0: x0 as i32,
                y0: y0 as i32,
                x1: x1 as i32,
                y1: y1 as i32,
                values,
            });
        }
        Ok(patches)
    }

    /// The field of `window`: its obstacles copied from the tiles (unknown where none is
    /// observed), transformed.
    fn window_field(&self, window: CellRect) -> Result<DistanceField> {
        let (x0, y0) = (window.x, window.y);
        let (w, h) = (window.width as usize, window.height as usize);
        let unobserved = self.unobserved_mask();
        let mut obstacles = vec![unobserved; w * h];
        // Copy every observed tile's mask that overlaps the window.
        let (tx0, ty0) = (x0.div_euclid(TILE_SIDE), y0.div_euclid(TILE_SIDE));
        let (tx1, ty1) = (
            (x0 + w as i32 - 1).div_euclid(TILE_SIDE),
            (y0 + h as i32 - 1).div_euclid(TILE_SIDE),
        );
        for ty in ty0..=ty1 {
            for tx in tx0..=tx1 {
                let Some(t) = self.tiles.get(&(tx, ty)) else {
                    continue;
                };
                for row in 0..TILE_SIDE {
                    let cy = ty * TILE_SIDE + row - y0;
                    if cy < 0 || cy >= h as i32 {
                        continue;
                    }
                    let cx_lo = (tx * TILE_SIDE - x0).max(0);
                    let cx_hi = ((tx + 1) * TILE_SIDE - x0).min(w as i32);
                    if cx_lo >= cx_hi {
                        continue;
                    }
                    let src0 = (row * TILE_SIDE + cx_lo + x0 - tx * TILE_SIDE) as usize;
                    let n = (cx_hi - cx_lo) as usize;
                    let dst0 = cy as usize * w + cx_lo as usize;
                    obstacles[dst0..dst0 + n].copy_from_slice(&t.obstacles[src0..src0 + n]);
                }
            }
        }
        transform(w, h, &obstacles, &self.options)
    }
}

/// Up to this many boxes to recompute are merged pairwise while merging saves work; more
/// are grouped by blocks of tiles.
const MERGE_EXACTLY: usize = 64;

/// The smallest box holding both.
fn union(a: Bounds, b: Bounds) -> Bounds {
    (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3))
}

/// Cells of the window that computes `b`: the box padded by the cap `d`.
fn window_area(b: Bounds, d: i64) -> u64 {
    ((b.2 - b.0 + 2 * d).max(0) as u64) * ((b.3 - b.1 + 2 * d).max(0) as u64)
}

/// Merges two boxes while one window over both holds no more cells than their two
/// windows: nearby changes share one transform, distant ones keep their own.
fn merge_while_cheaper(mut boxes: Vec<Bounds>, d: i64) -> Vec<Bounds> {
    'again: loop {
        for i in 0..boxes.len() {
            for j in i + 1..boxes.len() {
                let both = union(boxes[i], boxes[j]);
                if window_area(both, d) <= window_area(boxes[i], d) + window_area(boxes[j], d) {
                    boxes[i] = both;
                    boxes.swap_remove(j);
                    continue 'again;
                }
            }
        }
        return boxes;
    }
}

/// Which cells of a tile are obstacles, one byte per cell (the tile's own order).
fn obstacle_mask(cells: &[i32], classify: &Classify, unknown: UnknownAs) -> Vec<u8> {
    if classify.fuzzy {
        return cells
            .iter()
            .map(|&v| super::is_obstacle(classify.class(v), unknown) as u8)
            .collect();
    }
    // The log-odds rule without branches, so that it vectorises: unknown cells are
    // obstacles exactly when unknown counts as occupied.
    let at = classify.occupied_at_or_above;
    match unknown {
        UnknownAs::Free => cells
            .iter()
            .map(|&v| (v != UNKNOWN && v >= at) as u8)
            .collect(),
        UnknownAs::Occupied => cells
            .iter()
            .map(|&v| (v == UNKNOWN || v >= at) as u8)
            .collect(),
    }
}

/// The cell bounds of the cells of tile `coord` whose obstacle flag moved between `old`
/// and `new` in a way that `counts` (old flag, new flag) (`None`: the tile is
/// unobserved, every flag `unobserved`), or `None` if none did.
fn moved_sites(
    coord: TileCoord,
    old: Option<&[u8]>,
    new: Option<&[u8]>,
    unobserved: u8,
    counts: fn(u8, u8) -> bool,
) -> Option<Bounds> {
    let side = TILE_SIDE as usize;
    let flag = |mask: Option<&[u8]>, k: usize| mask.map_or(unobserved, |m| m[k]);
    let mut found: Option<(usize, usize, usize, usize)> = None;
    for row in 0..side {
        let span = row * side..(row + 1) * side;
        if let (Some(a), Some(b)) = (old, new) {
            if a[span.clone()] == b[span.clone()] {
                continue;
            }
        }
        let differs = |x: &usize| counts(flag(old, row * side + x), flag(new, row * side + x));
        let Some(x0) = (0..side).find(differs) else {
            continue;
        };
        let x1 = (0..side).rev().find(differs).expect("x0 differs") + 1;
        found = Some(match found {
            None => (x0, row, x1, row + 1),
            Some(f) => (f.0.min(x0), f.1, f.2.max(x1), row + 1),
        });
    }
    let (ox, oy) = (
        i64::from(coord.0) * i64::from(TILE_SIDE),
        i64::from(coord.1) * i64::from(TILE_SIDE),
    );
    found.map(|(x0, y0, x1, y1)| {
        (
            ox + x0 as i64,
            oy + y0 as i64,
            ox + x1 as i64,
            oy + y1 as i64,
        )
    })
}

/// Appends the cells of tile `coord` that are obstacles in `new` and were not in `old`
/// (`None`: unobserved, every flag `unobserved`).
fn new_sites(
    coord: TileCoord,
    old: Option<&[u8]>,
    new: Option<&[u8]>,
    unobserved: u8,
    out: &mut Vec<(TileCoord, (i64, i64))>,
) {
    let side = TILE_SIDE as usize;
    let flag = |mask: Option<&[u8]>, k: usize| mask.map_or(unobserved, |m| m[k]);
    let (ox, oy) = (
        i64::from(coord.0) * i64::from(TILE_SIDE),
        i64::from(coord.1) * i64::from(TILE_SIDE),
    );
    for row in 0..side {
        let span = row * side..(row + 1) * side;
        if let (Some(a), Some(b)) = (old, new) {
            if a[span.clone()] == b[span.clone()] {
                continue;
            }
        }
        for x in 0..side {
            if flag(old, row * side + x) < flag(new, row * side + x) {
                out.push((coord, (ox + x as i64, oy + row as i64)));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distance::brute_force;

    /// A xorshift stream, so the sequences are the same on every run.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
    }

    /// The field of the plane around the map by brute force, over the observed tiles'
    /// box padded by the cap (all unknown there), compared on every observed cell.
    fn assert_equals_brute_force(field: &TileDistance, map: &TileMap) {
        let o = field.options;
        let classify = field.classify;
        let Some((lo, hi)) = map.observed_tile_bounds() else {
            return;
        };
        let pad = o.max_distance as i32 + 1;
        let x0 = lo.0 * TILE_SIDE - pad;
        let y0 = lo.1 * TILE_SIDE - pad;
        let w = ((hi.0 - lo.0 + 1) * TILE_SIDE + 2 * pad) as usize;
        let h = ((hi.1 - lo.1 + 1) * TILE_SIDE + 2 * pad) as usize;
        let obstacles: Vec<u8> = (0..w * h)
            .map(|i| {
                let (cx, cy) = (x0 + (i % w) as i32, y0 + (i / w) as i32);
                crate::distance::is_obstacle(classify.class(map.get(cx, cy)), o.unknown) as u8
            })
            .collect();
        let truth = brute_force(w, h, &obstacles, &o);
        for c in field.tile_coords() {
            for (k, &d) in field.tile(c).unwrap().iter().enumerate() {
                let cx = c.0 * TILE_SIDE + (k % TILE_SIDE as usize) as i32;
                let cy = c.1 * TILE_SIDE + (k / TILE_SIDE as usize) as i32;
                let i = (cy - y0) as usize * w + (cx - x0) as usize;
                assert_eq!(d, truth[i], "cell ({cx}, {cy}) of {o:?}");
            }
        }
    }

    #[test]
    fn every_step_of_a_random_insert_sequence_equals_the_full_transform() {
        for (seed, unknown, signed, cap) in [
            (1u64, UnknownAs::Free, false, 9u32),
            (2, UnknownAs::Occupied, true, 13),
            (3, UnknownAs::Free, true, 70),
            (4, UnknownAs::Occupied, false, 3),
        ] {
            let options = DistanceOptions {
                signed,
                unknown,
                max_distance: cap,
            };
            let classify = Classify::default();
            let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
            let mut map = TileMap::new();
            map.take_changed_tiles();
            let mut field = TileDistance::new(options, classify).unwrap();
            for step in 0..40 {
                // A tile somewhere in a 5 x 4 area, a few of its cells set.
                let coord = ((rng.next() % 5) as i32 - 2, (rng.next() % 4) as i32 - 1);
                let mut cells: Vec<i32> = (0..TILE_CELLS)
                    .map(|k| {
                        map.get(
                            coord.0 * TILE_SIDE + (k % 64) as i32,
                            coord.1 * TILE_SIDE + (k / 64) as i32,
                        )
                    })
                    .collect();
                for _ in 0..(rng.next() % 40) {
                    let k = (rng.next() % TILE_CELLS as u64) as usize;
                    cells[k] = match rng.next() % 3 {
                        0 => 100,
                        1 => -100,
                        _ => UNKNOWN,
                    };
                }
                map.write_tile(coord, &cells);
                let changed = map.take_changed_tiles();
                let report = field.update(&map, &changed).unwrap();
                let full = TileDistance::full(&map, options, classify).unwrap();
                assert_eq!(field.tile_coords(), full.tile_coords(), "step {step}");
                for c in full.tile_coords() {
                    assert_eq!(
                        field.tile(c),
                        full.tile(c),
                        "tile {c:?} at step {step} of {options:?}"
                    );
                }
                for c in &report.changed {
                    assert!(full.tile(*c).is_some() || field.tile(*c).is_none());
                }
            }
            assert_equals_brute_force(&field, &map);
        }
    }
}
