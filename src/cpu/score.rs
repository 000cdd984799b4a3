//! CPU twin of `shaders/score.wgsl`: every candidate's score, a gather-sum of lookup
//! values over the candidate rotation's points, shifted by the candidate's cells.

use crate::matching::{Candidate, DiscretizedScans, LookupGrid};
use rayon::prelude::*;

/// The score of each candidate, in order: the sum of `grid`'s values at the candidate's
/// points. Candidates are scored in parallel; each sum is exact (`u32`, see
/// [`DiscretizedScans::MAX_POINTS_PER_ROTATION`]).
pub fn score_candidates(
    grid: &LookupGrid,
    scans: &DiscretizedScans,
    candidates: &[Candidate],
) -> Vec<u32> {
    candidates
        .par_iter()
        .with_min_len(64)
        .map(|c| score_one(grid, scans, c))
        .collect()
}

fn score_one(grid: &LookupGrid, scans: &DiscretizedScans, c: &Candidate) -> u32 {
    scans
        .rotation(c.rotation as usize)
        .iter()
        .map(|&[x, y]| u32::from(grid.value(x.wrapping_add(c.dx), y.wrapping_add(c.dy))))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let c = |rotation, dx, dy| Candidate { rotation, dx, dy };
        let scores = score_candidates(
            &grid,
            &scans,
            &[c(0, 0, 0), c(0, 1, 0), c(1, 0, 0), c(1, 1, 0), c(1, -2, -1)],
        );
        assert_eq!(scores, vec![1 + 20, 2 + 30, 30, 0, 1]);
    }
}
