//! Host-side planning of a batch: which scans go together, which tiles their beams may
//! touch (numbered in order of first touch), and an upper bound on the cells each scan
//! marks. Pure code over beams; [`super::batch`] turns a plan into what is uploaded.
//!
//! The tile set is conservative: rays are walked tile by tile with the same exact
//! crossing rule as the cell walk of [`crate::cpu::mark::mark_ray`] (in `i64`, so tile
//! units cannot overflow) and at a corner tie both neighbours are added; hits add the
//! tiles their neighbour spread can reach; cones add every tile of their bounding box
//! (grown by the spread radius). The shader still checks every cell against the table
//! and reports a miss as an error, so a planning mistake cannot silently drop evidence.

use super::layout::CONE_SEGMENT;
use crate::fixed::SUBCELL_BITS;
use crate::map::{TileCoord, TILE_BITS, TILE_CELLS};
use crate::quantize::{QuantBeam, RasterTables};
use std::ops::Range;

/// Most entries of one batch's dense tile lookup table (4 MiB of `i32`).
pub const MAX_LUT_ENTRIES: i64 = 1 << 20;

/// The work of one submission: consecutive scans and the tiles they may touch.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BatchPlan {
    /// The scans, as indices into the slice given to the planner.
    pub scans: Range<usize>,
    /// Every tile the scans may touch, in order of first touch; a tile's position here
    /// is its index in [`BatchPlan::lut`].
    pub tiles: Vec<TileCoord>,
    /// Lowest tile coordinates covered by the lookup table.
    pub lut_x0: i32,
    pub lut_y0: i32,
    /// Width and height of the lookup table, in tiles.
    pub lut_w: i32,
    pub lut_h: i32,
    /// Row-major: the index in `tiles` of each tile of the box, or -1.
    pub lut: Vec<i32>,
    /// Per scan, an upper bound on the number of distinct cells it marks (at most the
    /// work set's cell count).
    pub bounds: Vec<u32>,
}

/// Inclusive tile box.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct TileBox {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl TileBox {
    fn union(self, o: TileBox) -> TileBox {
        TileBox {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
    fn area(&self) -> i64 {
        (self.x1 as i64 - self.x0 as i64 + 1) * (self.y1 as i64 - self.y0 as i64 + 1)
    }
}

/// The cell box a beam's marks stay in: its own box, grown by the spread radius for a
/// hitting cone (a ray's box already includes its spread).
fn beam_cells(b: &QuantBeam, spread_radius: i32) -> (i32, i32, i32, i32) {
    let r = if b.is_cone() && b.is_hit() {
        spread_radius
    } else {
        0
    };
    (b.min_x - r, b.min_y - r, b.max_x + r, b.max_y + r)
}

fn scan_box(beams: &[QuantBeam], spread_radius: i32) -> Option<TileBox> {
    beams
        .iter()
        .map(|b| {
            let (x0, y0, x1, y1) = beam_cells(b, spread_radius);
            TileBox {
                x0: x0 >> TILE_BITS,
                y0: y0 >> TILE_BITS,
                x1: x1 >> TILE_BITS,
                y1: y1 >> TILE_BITS,
            }
        })
        .reduce(TileBox::union)
}

/// Calls `add` with every tile the supercover walk of the ray's segment passes, and at an
/// exact corner tie with both tiles beside the corner. The end tile is always added.
pub fn walk_ray_tiles(beam: &QuantBeam, add: &mut impl FnMut(i32, i32)) {
    const BITS: u32 = SUBCELL_BITS + TILE_BITS;
    const ONE: i64 = 1 << BITS;
    let (ox, oy) = (beam.origin_x as i64, beam.origin_y as i64);
    let (ex_s, ey_s) = (beam.end_x as i64, beam.end_y as i64);
    let mut cx = ox >> BITS;
    let mut cy = oy >> BITS;
    let ex = ex_s >> BITS;
    let ey = ey_s >> BITS;
    let dx = ex_s - ox;
    let dy = ey_s - oy;
    let adx = dx.abs();
    let ady = dy.abs();
    let step_x = if dx > 0 { 1 } else { -1 };
    let step_y = if dy > 0 { 1 } else { -1 };
    let frac_x = ox & (ONE - 1);
    let frac_y = oy & (ONE - 1);
    let to_x = if dx > 0 { ONE - frac_x } else { frac_x };
    let to_y = if dy > 0 { ONE - frac_y } else { frac_y };
    let mut d = to_x * ady - to_y * adx;
    let mut left_x = (ex - cx).abs();
    let mut left_y = (ey - cy).abs();
    while left_x + left_y > 0 {
        add(cx as i32, cy as i32);
        if left_x > 0 && left_y > 0 && d == 0 {
            add((cx + step_x) as i32, cy as i32);
            add(cx as i32, (cy + step_y) as i32);
        }
        if left_x > 0 && (left_y == 0 || d < 0) {
            cx += step_x;
            d += ONE * ady;
            left_x -= 1;
        } else {
            cy += step_y;
            d -= ONE * adx;
            left_y -= 1;
        }
    }
    add(cx as i32, cy as i32);
}

/// Mark work items of one beam: 1 for a ray; for a cone, one per row of its box and
/// [`CONE_SEGMENT`] columns.
pub fn mark_items(b: &QuantBeam) -> u32 {
    if b.is_cone() {
        let rows = (b.max_y - b.min_y + 1) as u32;
        rows * ((b.max_x - b.min_x + 1) as u32).div_ceil(CONE_SEGMENT as u32)
    } else {
        1
    }
}

/// Whether a cone's box can be addressed by its work items (`row << 16 | segment`, each
/// below 2^16).
fn cone_addressable(b: &QuantBeam) -> bool {
    let rows = b.max_y as i64 - b.min_y as i64 + 1;
    let seg = CONE_SEGMENT as i64;
    let segments = (b.max_x as i64 - b.min_x as i64 + seg) / seg;
    !b.is_cone() || (rows <= 1 << 16 && segments <= 1 << 16)
}

/// Plans `scans` as one batch, or `None` if its tiles exceed `max_tiles`.
fn plan_one(
    scans: &[Vec<QuantBeam>],
    range: Range<usize>,
    bbox: TileBox,
    tables: &RasterTables,
    max_tiles: usize,
) -> Option<BatchPlan> {
    let r = tables.spread_radius;
    let lut_w = bbox.x1 - bbox.x0 + 1;
    let lut_h = bbox.y1 - bbox.y0 + 1;
    let mut lut = vec![-1i32; (lut_w as usize) * (lut_h as usize)];
    let mut tiles = Vec::new();
    let mut add = |tx: i32, ty: i32| {
        let e = &mut lut[((ty - bbox.y0) * lut_w + (tx - bbox.x0)) as usize];
        if *e < 0 {
            *e = tiles.len() as i32;
            tiles.push((tx, ty));
        }
    };
    let mut raw_bounds = Vec::with_capacity(range.len());
    for beams in &scans[range.clone()] {
        let mut bound = 0u64;
        for b in beams {
            bound += b.max_cells(r);
            if b.is_cone() {
                let (x0, y0, x1, y1) = beam_cells(b, r);
                for ty in y0 >> TILE_BITS..=y1 >> TILE_BITS {
                    for tx in x0 >> TILE_BITS..=x1 >> TILE_BITS {
                        add(tx, ty);
                    }
                }
            } else {
                walk_ray_tiles(b, &mut add);
                if b.is_hit() && r > 0 {
                    let ex = b.end_x >> SUBCELL_BITS;
                    let ey = b.end_y >> SUBCELL_BITS;
                    for ty in (ey - r) >> TILE_BITS..=(ey + r) >> TILE_BITS {
                        for tx in (ex - r) >> TILE_BITS..=(ex + r) >> TILE_BITS {
                            add(tx, ty);
                        }
                    }
                }
            }
        }
        raw_bounds.push(bound);
    }
    if tiles.len() > max_tiles {
        return None;
    }
    let cells = (tiles.len() * TILE_CELLS) as u64;
    Some(BatchPlan {
        scans: range,
        tiles,
        lut_x0: bbox.x0,
        lut_y0: bbox.y0,
        lut_w,
        lut_h,
        lut,
        bounds: raw_bounds
            .into_iter()
            .map(|b| b.min(cells) as u32)
            .collect(),
    })
}

/// Splits `scans` into consecutive batches whose lookup table has at most
/// [`MAX_LUT_ENTRIES`] entries and whose work set has at most `max_tiles` tiles, and
/// plans each. Fails, before anything runs, if a single scan does not fit.
pub fn plan_batches(
    scans: &[Vec<QuantBeam>],
    tables: &RasterTables,
    max_tiles: usize,
    max_beams: usize,
    max_items: usize,
) -> Result<Vec<BatchPlan>, String> {
    let boxes: Vec<Option<TileBox>> = scans
        .iter()
        .map(|s| scan_box(s, tables.spread_radius))
        .collect();
    let mut out = Vec::new();
    let mut pending: Vec<(Range<usize>, TileBox)> = Vec::new();
    // Greedy split on the lookup table's size.
    let mut start = 0;
    let mut acc: Option<TileBox> = None;
    let (mut acc_beams, mut acc_items) = (0usize, 0usize);
    for (i, b) in boxes.iter().enumerate() {
        let Some(b) = *b else { continue };
        let n = scans[i].len();
        if let Some(b) = scans[i].iter().find(|b| !cone_addressable(b)) {
            return Err(format!(
                "scan {i}: a cone's box ({}..={} x {}..={} cells) has more than 65536 rows or column segments of {CONE_SEGMENT}, more than a GPU work item addresses",
                b.min_x, b.max_x, b.min_y, b.max_y
            ));
        }
        let items: usize = scans[i].iter().map(|b| mark_items(b) as usize).sum();
        if b.area() > MAX_LUT_ENTRIES || n > max_beams || items > max_items {
            return Err(format!(
                "scan {i} ({n} beams, {items} mark items, {} tiles) is more than one GPU batch holds ({max_beams} beams, {max_items} items, {MAX_LUT_ENTRIES} tiles)",
                b.area()
            ));
        }
        let merged = acc.map_or(b, |a| a.union(b));
        match acc {
            Some(a)
                if merged.area() > MAX_LUT_ENTRIES
                    || acc_beams + n > max_beams
                    || acc_items + items > max_items =>
            {
                pending.push((start..i, a));
                start = i;
                acc = Some(b);
                (acc_beams, acc_items) = (n, items);
            }
            _ => {
                acc = Some(merged);
                acc_beams += n;
                acc_items += items;
            }
        }
    }
    match acc {
        Some(a) => pending.push((start..scans.len(), a)),
        None => return Ok(out), // no beams at all
    }
    // Plan each, halving a range whose work set is too large.
    while let Some((range, bbox)) = pending.pop() {
        match plan_one(scans, range.clone(), bbox, tables, max_tiles) {
            Some(p) => out.push(p),
            None if range.len() > 1 => {
                let mid = range.start + range.len() / 2;
                for r in [range.start..mid, mid..range.end] {
                    let b = r
                        .clone()
                        .filter_map(|i| boxes[i])
                        .reduce(TileBox::union)
                        .unwrap_or(bbox);
                    pending.push((r, b));
                }
            }
            None => {
                return Err(format!(
                    "scan {} may touch more tiles than the GPU work buffer holds ({max_tiles})",
                    range.start
                ))
            }
        }
    }
    // `pending` was a stack; restore scan order.
    out.sort_by_key(|p| p.scans.start);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::mark::mark_beam;
    use crate::map::tile_of;
    use crate::quantize::{BEAM_CONE, BEAM_HIT};
    use bytemuck::Zeroable;
    use std::collections::HashSet;

    fn rnd(seed: &mut u64, m: i32) -> i32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 33) as i32).rem_euclid(2 * m) - m
    }

    fn tables(r: i32) -> RasterTables {
        let spread = crate::sensor::Spread {
            radius: r as u32,
            strength: 1.0,
        };
        RasterTables {
            weights: vec![256; crate::sensor::WEIGHT_BINS],
            spread_radius: r,
            spread: if r > 0 { spread.table() } else { vec![0] },
        }
    }

    fn ray(ox: i32, oy: i32, ex: i32, ey: i32, hit: bool, r: i32) -> QuantBeam {
        let (ax, ay, bx, by) = (ox >> 8, oy >> 8, ex >> 8, ey >> 8);
        let s = if hit { r } else { 0 };
        QuantBeam {
            origin_x: ox,
            origin_y: oy,
            end_x: ex,
            end_y: ey,
            flags: if hit { BEAM_HIT } else { 0 },
            hit: 10,
            miss: -5,
            min_x: ax.min(bx) - s,
            min_y: ay.min(by) - s,
            max_x: ax.max(bx) + s,
            max_y: ay.max(by) + s,
            ..QuantBeam::zeroed()
        }
    }

    /// Every cell the CPU rasterizer marks lies in a planned tile, and no scan marks more
    /// cells than its bound.
    fn check(scans: &[Vec<QuantBeam>], t: &RasterTables) {
        for p in plan_batches(scans, t, usize::MAX, usize::MAX, usize::MAX).unwrap() {
            let set: HashSet<TileCoord> = p.tiles.iter().copied().collect();
            for (k, s) in scans[p.scans.clone()].iter().enumerate() {
                let mut cells = HashSet::new();
                for b in s {
                    mark_beam(b, t, &mut |x, y, _, _| {
                        assert!(set.contains(&tile_of(x, y)), "cell ({x},{y}) of {b:?}");
                        cells.insert((x, y));
                    });
                }
                assert!(cells.len() as u32 <= p.bounds[k]);
            }
            for (i, &(tx, ty)) in p.tiles.iter().enumerate() {
                let e = p.lut[((ty - p.lut_y0) * p.lut_w + (tx - p.lut_x0)) as usize];
                assert_eq!(e, i as i32);
            }
        }
    }

    #[test]
    fn ray_tiles_cover_every_marked_cell() {
        let mut seed = 7u64;
        for r in [0, 2] {
            let t = tables(r);
            let mut scans = Vec::new();
            for _ in 0..300 {
                let mut s = Vec::new();
                for _ in 0..8 {
                    let m = 64 * 256 * 6;
                    let (ox, oy) = (rnd(&mut seed, m), rnd(&mut seed, m));
                    let hit = rnd(&mut seed, 2) >= 0;
                    s.push(ray(
                        ox,
                        oy,
                        ox + rnd(&mut seed, 40 * 256 * 8),
                        oy + rnd(&mut seed, 40 * 256 * 8),
                        hit,
                        r,
                    ));
                }
                scans.push(s);
            }
            check(&scans, &t);
        }
    }

    #[test]
    fn rays_through_tile_corners_are_covered() {
        let t = tables(1);
        let c = 64 * 256; // a tile in sub-cells
        let scans = vec![vec![
            ray(-c / 2, -c / 2, c + c / 2, c + c / 2, true, 1),
            ray(c + c / 2, -c / 2, -c / 2, c + c / 2, true, 1),
            ray(0, 0, 2 * c, 2 * c, false, 0),
            ray(0, 0, -2 * c, -2 * c, true, 1),
            ray(5, c, 5, -c, true, 1),
            ray(c, 5, -c, 5, true, 1),
        ]];
        check(&scans, &t);
    }

    #[test]
    fn cone_tiles_are_its_box() {
        let t = tables(1);
        let b = QuantBeam {
            origin_x: 100,
            origin_y: -100,
            flags: BEAM_CONE | BEAM_HIT,
            half_width: 1 << 28,
            bin_width: (1 << 28) / 32 + 1,
            free_limit: 10 * 256 * 32,
            occ_limit: 90 * 256 * 32 * 2,
            hit: 10,
            miss: -5,
            min_x: -70,
            min_y: -70,
            max_x: 70,
            max_y: 70,
            ..QuantBeam::zeroed()
        };
        let plans = plan_batches(&[vec![b]], &t, usize::MAX, usize::MAX, usize::MAX).unwrap();
        assert_eq!(plans[0].tiles.len(), 16); // cells -71..=71: tiles -2..=1
        check(&[vec![b]], &t);
    }

    #[test]
    fn a_cone_too_large_to_address_is_refused() {
        let t = tables(0);
        let cone = |rows: i32| QuantBeam {
            flags: BEAM_CONE | BEAM_HIT,
            bin_width: 1,
            min_x: 0,
            max_x: 10,
            min_y: 0,
            max_y: rows - 1,
            ..QuantBeam::zeroed()
        };
        let fits = plan_batches(
            &[vec![cone(1 << 16)]],
            &t,
            usize::MAX,
            usize::MAX,
            usize::MAX,
        );
        assert!(fits.is_ok());
        let e = plan_batches(
            &[vec![cone((1 << 16) + 1)]],
            &t,
            usize::MAX,
            usize::MAX,
            usize::MAX,
        )
        .unwrap_err();
        assert!(e.to_string().contains("65536 rows"), "{e}");
    }

    #[test]
    fn batches_split_when_work_set_is_too_large() {
        let t = tables(0);
        let scans: Vec<Vec<QuantBeam>> = (0..10)
            .map(|i| vec![ray(i * 64 * 256 * 4, 0, i * 64 * 256 * 4 + 256, 0, true, 0)])
            .collect();
        let plans = plan_batches(&scans, &t, 3, usize::MAX, usize::MAX).unwrap();
        assert!(plans.len() >= 4);
        let mut next = 0;
        for p in &plans {
            assert_eq!(p.scans.start, next);
            assert!(p.tiles.len() <= 3);
            next = p.scans.end;
        }
        assert_eq!(next, 10);
        assert!(plan_batches(&scans, &t, 0, usize::MAX, usize::MAX).is_err());
    }
}
