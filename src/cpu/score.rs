//! CPU twin of `shaders/score.wgsl`: every candidate's score, a gather-sum of lookup
//! values over the candidate rotation's points, shifted by the candidate's cells.
//!
//! Both twins read the grid through [`GridView`]: its rectangle clipped to `i32` cell
//! coordinates, so that "inside" is one wrapping subtraction compared as `u32`, as in
//! the shader. The CPU twin adds one shortcut the shader does not need: a matcher lists
//! candidates with consecutive `dx` for one rotation and `dy` ([`candidate_runs`]), and
//! for such a run a point's lookups are one slice of one grid row, added to the run's
//! scores in a loop the compiler vectorizes. Which cells are summed does not change, so
//! neither do the scores (`tests/it/score_conformance.rs` checks them against
//! [`LookupGrid::value`] summed one by one).

use crate::scoring::{Candidate, DiscretizedScans, LookupGrid};
use rayon::prelude::*;

/// The most candidates one run holds: its scores stay in the L1 cache.
const MAX_RUN: usize = 512;

/// A lookup grid as both twins read it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GridView<'a> {
    pub origin_x: i32,
    pub origin_y: i32,
    /// Columns and rows within `i32` cell coordinates ([`clipped_extent`]).
    pub width: u32,
    pub height: u32,
    /// Values per row of `values` (the grid's own width).
    pub stride: usize,
    pub values: &'a [u16],
}

/// The columns and rows of `grid` that `i32` cell coordinates can reach: cells past
/// `i32::MAX` can never be gathered (a shift wraps instead), and without them a cell left
/// of or above the grid is at least `2^31` away once the subtraction wraps, which no
/// remaining width or height reaches.
pub(crate) fn clipped_extent(grid: &LookupGrid) -> (u32, u32) {
    let reach = |origin: i32, extent: u32| {
        (i64::from(extent).min(i64::from(i32::MAX) + 1 - i64::from(origin))) as u32
    };
    (
        reach(grid.origin_x, grid.width),
        reach(grid.origin_y, grid.height),
    )
}

impl<'a> GridView<'a> {
    /// The view of a grid whose `values` hold `width * height` cells (see
    /// [`crate::scoring::check_scoring_inputs`]).
    pub fn new(grid: &'a LookupGrid) -> Self {
        let (width, height) = clipped_extent(grid);
        GridView {
            origin_x: grid.origin_x,
            origin_y: grid.origin_y,
            width,
            height,
            stride: grid.width as usize,
            values: &grid.values,
        }
    }

    /// The value of the cell `col` columns and `row` rows from the grid's first cell
    /// (wrapped to `u32`); 0 outside the grid. Twin of the shader's `lookup`.
    #[inline(always)]
    pub fn lookup(&self, col: u32, row: u32) -> u32 {
        if col >= self.width || row >= self.height {
            return 0;
        }
        u32::from(self.values[row as usize * self.stride + col as usize])
    }

    /// A candidate's shift relative to the grid's first cell: `(x + dx) - origin` wraps
    /// to `x + (dx - origin)`, so a point costs one add per coordinate, as in the shader.
    #[inline(always)]
    fn shift(&self, c: &Candidate) -> (i32, i32) {
        (
            c.dx.wrapping_sub(self.origin_x),
            c.dy.wrapping_sub(self.origin_y),
        )
    }
}

/// The score of each candidate, in order: the sum of `grid`'s values at the candidate's
/// points. Each sum is exact (`u32`, see [`DiscretizedScans::MAX_POINTS_PER_ROTATION`]).
/// The inputs must pass [`crate::scoring::check_scoring_inputs`] (else this may panic);
/// [`crate::Mapper::score_candidates`] checks them.
pub fn score_candidates(
    grid: &LookupGrid,
    scans: &DiscretizedScans,
    candidates: &[Candidate],
) -> Vec<u32> {
    let view = GridView::new(grid);
    let mut scores = vec![0u32; candidates.len()];
    let mut work: Vec<(&[Candidate], &mut [u32])> = Vec::new();
    let mut rest = &mut scores[..];
    for (start, end) in candidate_runs(candidates) {
        let (run, tail) = std::mem::take(&mut rest).split_at_mut(end - start);
        work.push((&candidates[start..end], run));
        rest = tail;
    }
    work.into_par_iter()
        .with_min_len(8)
        .for_each(|(run, out)| score_run(&view, scans, run, out));
    scores
}

/// `(start, end)` of each run of consecutive candidates with one rotation and `dy` and
/// `dx` going up by one (at most [`MAX_RUN`] long); every candidate is in one run.
pub(crate) fn candidate_runs(candidates: &[Candidate]) -> Vec<(usize, usize)> {
    let mut runs = Vec::new();
    let mut start = 0;
    for i in 1..=candidates.len() {
        let continues = i < candidates.len() && i - start < MAX_RUN && {
            let (a, b) = (candidates[i - 1], candidates[i]);
            a.rotation == b.rotation && a.dy == b.dy && a.dx.checked_add(1) == Some(b.dx)
        };
        if !continues {
            runs.push((start, i));
            start = i;
        }
    }
    runs
}

/// Scores one run (see [`candidate_runs`]) into `out` (zeroed): point by point, the run's
/// cells of one row are a slice of the grid, unless the shift wraps inside the run.
fn score_run(view: &GridView<'_>, scans: &DiscretizedScans, run: &[Candidate], out: &mut [u32]) {
    let Some(&first) = run.first() else {
        return;
    };
    let points = scans.rotation(first.rotation as usize);
    let (shift_x, shift_y) = view.shift(&first);
    if run.len() == 1 {
        out[0] = points
            .iter()
            .map(|&[x, y]| {
                view.lookup(
                    x.wrapping_add(shift_x) as u32,
                    y.wrapping_add(shift_y) as u32,
                )
            })
            .sum();
        return;
    }
    let n = run.len() as i64;
    let grid_x0 = i64::from(view.origin_x);
    let grid_x1 = grid_x0 + i64::from(view.width);
    for &[x, y] in points {
        let row = y.wrapping_add(shift_y) as u32;
        if row >= view.height {
            continue;
        }
        let lo = i64::from(x) + i64::from(first.dx);
        let hi = lo + n - 1;
        if lo < i64::from(i32::MIN) || hi > i64::from(i32::MAX) {
            // The shift wraps inside the run: cell by cell.
            for (o, c) in out.iter_mut().zip(run) {
                *o += view.lookup(x.wrapping_add(view.shift(c).0) as u32, row);
            }
            continue;
        }
        let (a, b) = (lo.max(grid_x0), (hi + 1).min(grid_x1));
        if a >= b {
            continue;
        }
        let at = row as usize * view.stride + (a - grid_x0) as usize;
        let cells = &view.values[at..at + (b - a) as usize];
        for (o, &v) in out[(a - lo) as usize..].iter_mut().zip(cells) {
            *o += u32::from(v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(rotation: u32, dx: i32, dy: i32) -> Candidate {
        Candidate { rotation, dx, dy }
    }

    #[test]
    fn a_candidate_scores_the_cells_its_shifted_points_fall_in() {
        let grid = LookupGrid {
            origin_x: 0,
            origin_y: 0,
            width: 3,
            height: 2,
            values: vec![1, 2, 3, 10, 20, 30],
        };
        let scans = DiscretizedScans {
            offsets: vec![0, 2, 3],
            points: vec![[0, 0], [1, 1], [2, 1]],
        };
        let scores = score_candidates(
            &grid,
            &scans,
            &[c(0, 0, 0), c(0, 1, 0), c(1, 0, 0), c(1, 1, 0), c(1, -2, -1)],
        );
        assert_eq!(scores, vec![1 + 20, 2 + 30, 30, 0, 1]);
    }

    #[test]
    fn runs_follow_consecutive_shifts_of_one_rotation_and_row() {
        let cands = [
            c(0, 0, 0),
            c(0, 1, 0),
            c(0, 2, 0),
            c(0, 3, 1),
            c(1, 4, 1),
            c(1, i32::MAX, 1),
            c(1, i32::MIN, 1),
        ];
        assert_eq!(
            candidate_runs(&cands),
            vec![(0, 3), (3, 4), (4, 5), (5, 6), (6, 7)]
        );
        assert_eq!(candidate_runs(&[]), Vec::<(usize, usize)>::new());
        let long: Vec<Candidate> = (0..MAX_RUN as i32 + 3).map(|dx| c(0, dx, 0)).collect();
        assert_eq!(
            candidate_runs(&long),
            vec![(0, MAX_RUN), (MAX_RUN, MAX_RUN + 3)]
        );
    }

    #[test]
    fn a_grid_reaching_past_i32_max_is_clipped_there() {
        let grid = LookupGrid {
            origin_x: i32::MAX - 1,
            origin_y: -3,
            width: 5,
            height: 2,
            values: vec![1; 10],
        };
        assert_eq!(clipped_extent(&grid), (2, 2));
        let view = GridView::new(&grid);
        let at = |x: i32, y: i32| {
            view.lookup(
                x.wrapping_sub(view.origin_x) as u32,
                y.wrapping_sub(view.origin_y) as u32,
            )
        };
        assert_eq!(at(i32::MAX, -2), 1);
        // i32::MIN is not "one past i32::MAX".
        assert_eq!(at(i32::MIN, -2), 0);
        assert_eq!(at(i32::MAX, -1), 0);
        assert_eq!(at(i32::MAX - 2, -2), 0);
    }

    #[test]
    fn a_run_whose_shift_wraps_scores_cell_by_cell() {
        let grid = LookupGrid {
            origin_x: i32::MIN,
            origin_y: 0,
            width: 4,
            height: 1,
            values: vec![5, 6, 7, 8],
        };
        let scans = DiscretizedScans {
            offsets: vec![0, 1],
            points: vec![[i32::MAX, 0]],
        };
        // x + dx: MAX - 1, MAX, MIN, MIN + 1 (wrapped).
        let cands: Vec<Candidate> = (-1..3).map(|dx| c(0, dx, 0)).collect();
        assert_eq!(score_candidates(&grid, &scans, &cands), vec![0, 0, 5, 6]);
    }
}
