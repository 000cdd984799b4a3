//! The exact Euclidean distance field of an occupancy grid: for every cell, the squared
//! distance in cells to the nearest obstacle cell, an integer.
//!
//! Squared distances between cell centres are integers, so every exact algorithm gives
//! the same bits; the CPU path and the GPU path (`gpu`, feature `gpu`) are held to each
//! other and to a brute-force oracle with `assert_eq!`. Both run Meijster's separable
//! algorithm (Meijster, Roerdink and Hesselink, "A general algorithm for computing
//! distance transforms in linear time", 2000) in two stages, each with a CPU twin of the
//! same name as its shader:
//!
//! 1. `cpu::distance_columns` (`shaders/distance_columns.wgsl`): per column, the distance to the
//!    nearest obstacle in that column, two sweeps;
//! 2. `cpu::distance_rows` (`shaders/distance_rows.wgsl`): per row, the lower envelope of the
//!    parabolas `(x − i)² + g(i)²`, with Meijster's integer separator, so no float
//!    decides anything.
//!
//! Options ([`DistanceOptions`]): a signed field (inside obstacles, minus the squared
//! distance to the nearest non-obstacle cell), unknown cells taken as free or as
//! obstacles, and a maximum distance of interest: distances are capped at it (a capped
//! cell reads "at least this far"), which is what makes an incremental update local
//! ([`incremental`]). The cap is exact: with column distances clamped at `D`, every cell
//! whose true distance is below `D` has its minimiser among unclamped columns, and every
//! other cell comes out at exactly `D²`.
//!
//! Outside the grid there is nothing: no obstacle lies beyond its edges (as in SciPy's
//! `distance_transform_edt` of the obstacle-free mask).

#[cfg(feature = "gpu")]
pub mod gpu;
pub mod incremental;

use crate::cell::{CellClass, Classify};
use crate::cpu::{distance_columns as columns, distance_rows as rows};
use crate::error::{Error, Result};
use crate::map::Raster;
use rayon::prelude::*;

/// The largest distance the field holds, in cells (1.6 km at 5 cm): squared and signed, it
/// still fits an `i32`, and a grid up to 16384 cells a side keeps every intermediate of the
/// row stage in `i32` on the GPU. Larger distances read as this one.
pub const MAX_DISTANCE_CELLS: u32 = 1 << 15;

/// The fewest columns per strip of the CPU column stage (each strip is one rayon task):
/// strips are as wide as a few per thread allows, so that each row's segment of a strip
/// is a long contiguous run (fewer pages and cache lines touched per row).
const STRIP: usize = 256;

/// Columns per strip for a grid this wide: at least [`STRIP`], about two strips per
/// thread, a whole number of cache lines.
fn strip_width(width: usize) -> usize {
    let per_task = width.div_ceil(2 * rayon::current_num_threads().max(1));
    per_task.next_multiple_of(16).max(STRIP)
}

/// What unknown cells count as.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UnknownAs {
    /// Unknown cells are free space: distances are to observed obstacles only.
    #[default]
    Free,
    /// Unknown cells are obstacles (a cautious planner's view).
    Occupied,
}

/// How the field is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DistanceOptions {
    /// Obstacle cells hold minus the squared distance to the nearest non-obstacle cell
    /// instead of 0.
    pub signed: bool,
    /// What unknown cells count as.
    pub unknown: UnknownAs,
    /// Distances are capped at this many cells (1..=[`MAX_DISTANCE_CELLS`]).
    pub max_distance: u32,
}

impl Default for DistanceOptions {
    /// Unsigned, unknown as free, no cap short of [`MAX_DISTANCE_CELLS`].
    fn default() -> Self {
        DistanceOptions {
            signed: false,
            unknown: UnknownAs::Free,
            max_distance: MAX_DISTANCE_CELLS,
        }
    }
}

impl DistanceOptions {
    /// Checks the cap ([`Error::Config`] naming it otherwise).
    pub fn validate(&self) -> Result<()> {
        if self.max_distance == 0 || self.max_distance > MAX_DISTANCE_CELLS {
            return Err(Error::Config(format!(
                "the maximum distance must be 1..={MAX_DISTANCE_CELLS} cells, got {}",
                self.max_distance
            )));
        }
        Ok(())
    }

    /// The maximum distance in cells for `metres` at `resolution`: whole cells, rounded
    /// up, at least one, at most [`MAX_DISTANCE_CELLS`]; `None` (no cap) is the largest.
    pub fn cells_for(metres: Option<f64>, resolution: f64) -> Result<u32> {
        match metres {
            None => Ok(MAX_DISTANCE_CELLS),
            Some(m) if m.is_finite() && m > 0.0 && resolution > 0.0 => {
                Ok(((m / resolution).ceil() as u64).clamp(1, u64::from(MAX_DISTANCE_CELLS)) as u32)
            }
            Some(m) => Err(Error::Config(format!(
                "the maximum distance must be a positive number of metres, got {m}"
            ))),
        }
    }
}

/// A dense distance field in the layout of the grid it came from (row-major; the same
/// row order as the input, so a field of a [`Raster`] has row 0 at the largest y).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DistanceField {
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// The cap the field was computed with, in cells.
    pub max_distance: u32,
    /// Squared distances in cells, `width × height`: 0 on obstacles (or, signed, minus the
    /// squared distance to free space), capped at `max_distance²` (in magnitude).
    pub squared: Vec<i32>,
}

impl DistanceField {
    /// The distance of cell `i` in metres: `+∞` (or `−∞` inside a signed field's
    /// obstacles) where it reached the cap, since a capped cell is only known to be at
    /// least that far.
    pub fn metres(&self, i: usize, resolution: f64) -> f32 {
        let d2 = self.squared[i];
        let cap = i64::from(self.max_distance).pow(2);
        if i64::from(d2).abs() >= cap {
            return if d2 < 0 {
                f32::NEG_INFINITY
            } else {
                f32::INFINITY
            };
        }
        let d = (f64::from(d2.unsigned_abs())).sqrt() * resolution;
        (if d2 < 0 { -d } else { d }) as f32
    }
}

/// Which cells of a raster are obstacles: occupied cells, and unknown ones when they
/// count as occupied. One byte per cell, 1 for an obstacle.
pub fn obstacles_of_raster(raster: &Raster, classify: &Classify, unknown: UnknownAs) -> Vec<u8> {
    raster
        .cells
        .par_iter()
        .map(|&v| is_obstacle(classify.class(v), unknown) as u8)
        .collect()
}

/// Whether a cell of this class is an obstacle.
#[inline]
pub fn is_obstacle(class: CellClass, unknown: UnknownAs) -> bool {
    match class {
        CellClass::Occupied => true,
        CellClass::Free => false,
        CellClass::Unknown => unknown == UnknownAs::Occupied,
    }
}

/// The distance field of a `width × height` grid whose obstacle cells are the non-zero
/// bytes of `obstacles` (row-major), on the CPU.
///
/// Errors: [`Error::Config`] for a cap out of range or a mask of the wrong length.
pub fn transform(
    width: usize,
    height: usize,
    obstacles: &[u8],
    options: &DistanceOptions,
) -> Result<DistanceField> {
    check_grid(width, height, obstacles, options)?;
    let cap = options.max_distance as i32;
    let mut squared = unsigned_field(width, height, obstacles, cap, false);
    if options.signed {
        let inside = unsigned_field(width, height, obstacles, cap, true);
        squared
            .par_iter_mut()
            .zip(inside.par_iter())
            .zip(obstacles.par_iter())
            .for_each(|((out, &inside), &o)| {
                if o != 0 {
                    *out = -inside;
                }
            });
    }
    Ok(DistanceField {
        width,
        height,
        max_distance: options.max_distance,
        squared,
    })
}

/// Checks a grid and its options before any work.
pub(crate) fn check_grid(
    width: usize,
    height: usize,
    obstacles: &[u8],
    options: &DistanceOptions,
) -> Result<()> {
    options.validate()?;
    if width.checked_mul(height) != Some(obstacles.len()) {
        return Err(Error::Config(format!(
            "a {width} x {height} grid needs {} obstacle flags, got {}",
            width.saturating_mul(height),
            obstacles.len()
        )));
    }
    Ok(())
}

/// Squared distances to the nearest site, capped at `cap²`; the sites are the obstacle
/// cells, or with `invert` the non-obstacle ones.
///
/// Both stages work in the output itself: stage 1 writes each strip's column distances
/// straight into the strip's segments of the rows, and stage 2 replaces each row's column
/// distances by its squared distances, so the field's memory is touched by one pass of
/// page faults and no second grid is allocated.
fn unsigned_field(
    width: usize,
    height: usize,
    obstacles: &[u8],
    cap: i32,
    invert: bool,
) -> Vec<i32> {
    let mut squared = vec![0i32; width * height];
    if width == 0 || height == 0 {
        return squared;
    }
    // Stage 1, strip by strip: strip `k` is the `k`-th segment of every row.
    let strip_width = strip_width(width);
    let mut strips: Vec<Vec<&mut [i32]>> = (0..width.div_ceil(strip_width))
        .map(|_| Vec::with_capacity(height))
        .collect();
    for row in squared.chunks_mut(width) {
        for (strip, segment) in strips.iter_mut().zip(row.chunks_mut(strip_width)) {
            strip.push(segment);
        }
    }
    strips
        .into_par_iter()
        .enumerate()
        .for_each(|(k, mut strip)| {
            columns::columns(obstacles, width, k * strip_width, cap, invert, &mut strip);
        });
    // Stage 2, row by row, from a copy of the row's column distances (the envelope reads
    // columns on both sides of the cell it writes).
    fn stage_two<T: rows::Term + Send>(squared: &mut [i32], width: usize) {
        squared.par_chunks_mut(width).for_each_init(
            || rows::RowScratch::<T>::new(width),
            |scratch, out| {
                scratch.fill(out);
                rows::row(scratch, out);
            },
        );
    }
    if width <= rows::I32_ROW_WIDTH {
        stage_two::<i32>(&mut squared, width);
    } else {
        stage_two::<i64>(&mut squared, width);
    }
    squared
}

/// The brute-force oracle: for every cell, the least squared distance to any site, capped.
/// Searches the square of the cap around each cell; for tests.
pub fn brute_force(
    width: usize,
    height: usize,
    obstacles: &[u8],
    options: &DistanceOptions,
) -> Vec<i32> {
    let cap2 = i64::from(options.max_distance).pow(2);
    let nearest = |x: usize, y: usize, want_obstacle: bool| -> i32 {
        let mut best = cap2;
        // Sites at or beyond the cap cannot lower it.
        let r = options.max_distance as usize;
        for v in y.saturating_sub(r)..(y + r).min(height) {
            for u in x.saturating_sub(r)..(x + r).min(width) {
                if (obstacles[v * width + u] != 0) == want_obstacle {
                    let dx = u as i64 - x as i64;
                    let dy = v as i64 - y as i64;
                    best = best.min(dx * dx + dy * dy);
                }
            }
        }
        best as i32
    };
    let mut out = vec![0; width * height];
    for y in 0..height {
        for x in 0..width {
            let o = obstacles[y * width + x] != 0;
            out[y * width + x] = match (o, options.signed) {
                (false, _) => nearest(x, y, true),
                (true, false) => 0,
                (true, true) => -nearest(x, y, false),
            };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn grid(width: usize, height: usize, seed: u64, density: u64) -> Vec<u8> {
        let mut s = seed | 1;
        (0..width * height)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s % 1000 < density) as u8
            })
            .collect()
    }

    #[test]
    fn one_obstacle_gives_squared_distances() {
        let mut o = vec![0u8; 5 * 4];
        o[2 * 5 + 1] = 1;
        let f = transform(5, 4, &o, &DistanceOptions::default()).unwrap();
        assert_eq!(f.squared[2 * 5 + 1], 0);
        assert_eq!(f.squared[0], 1 + 4);
        assert_eq!(f.squared[3 * 5 + 4], 9 + 1);
    }

    #[test]
    fn no_obstacle_is_the_cap_everywhere() {
        let o = vec![0u8; 7 * 3];
        let options = DistanceOptions {
            max_distance: 5,
            ..Default::default()
        };
        let f = transform(7, 3, &o, &options).unwrap();
        assert!(f.squared.iter().all(|&d| d == 25));
        assert_eq!(f.metres(0, 0.1), f32::INFINITY);
    }

    #[test]
    fn bad_options_and_masks_are_refused() {
        let o = vec![0u8; 4];
        let zero = DistanceOptions {
            max_distance: 0,
            ..Default::default()
        };
        assert!(transform(2, 2, &o, &zero)
            .unwrap_err()
            .to_string()
            .contains("maximum distance"));
        let err = transform(3, 2, &o, &DistanceOptions::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("needs 6 obstacle flags, got 4"), "{err}");
        assert!(DistanceOptions::cells_for(Some(-1.0), 0.05).is_err());
        assert_eq!(DistanceOptions::cells_for(Some(1.0), 0.05).unwrap(), 20);
        assert_eq!(DistanceOptions::cells_for(Some(1.01), 0.05).unwrap(), 21);
    }

    #[test]
    fn strips_meet_exactly() {
        // Wider than several strips, so a row's envelope spans strip boundaries.
        let (w, h) = (3 * STRIP + 17, 9);
        let o = grid(w, h, 7, 3);
        let options = DistanceOptions::default();
        assert_eq!(
            transform(w, h, &o, &options).unwrap().squared,
            brute_force(w, h, &o, &options)
        );
    }

    proptest! {
        #[test]
        fn equals_brute_force(
            w in 1usize..40, h in 1usize..40, seed in any::<u64>(), density in 0u64..300,
            signed in any::<bool>(), cap in prop_oneof![Just(MAX_DISTANCE_CELLS), 1u32..12],
        ) {
            let o = grid(w, h, seed, density);
            let options = DistanceOptions { signed, unknown: UnknownAs::Free, max_distance: cap };
            prop_assert_eq!(transform(w, h, &o, &options).unwrap().squared, brute_force(w, h, &o, &options));
        }
    }
}
