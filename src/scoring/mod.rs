//! The scoring contract of scan-to-map matching: the integer data a correlative matcher
//! scores, shared by both backends.
//!
//! A matcher (Olson 2009; Cartographer's real-time and branch-and-bound matchers) tries
//! many candidate poses of one scan against a lookup grid derived from the map and keeps
//! the best. All trigonometry and rounding happen once on the host: for every candidate
//! rotation the scan's points are turned into integer cell coordinates
//! ([`DiscretizedScans`]); a candidate is then a rotation index plus an integer cell
//! shift ([`Candidate`]), and its score is a gather-sum of lookup values — integer
//! arithmetic only, so the CPU twin (`cpu::score`) and the WGSL stage give the same
//! scores, and the best candidate ([`best_candidate`]) is the same on both.
//! [`check_scoring_inputs`] is the check both backends make first.
//!
//! It lives below both the mapper (which scores candidates on its backend) and
//! [`crate::matching`] (which builds the inputs and keeps a mapper), so neither of those
//! two names the other's internals.

mod check;

pub use check::{check_scoring_inputs, LOOKUP_GRID_SLOTS};

/// A score per cell, over a rectangle of map cells: what a candidate's points gather.
///
/// Cell `(x, y)` of the map is `values[(y - origin_y) * width + (x - origin_x)]`; cells
/// outside the rectangle score 0.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LookupGrid {
    /// Map cell coordinates of `values[0]`.
    pub origin_x: i32,
    /// Map cell coordinates of `values[0]`.
    pub origin_y: i32,
    /// Cells per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Row-major scores, `width * height` of them.
    pub values: Vec<u16>,
}

impl LookupGrid {
    /// The score of map cell `(x, y)`; 0 outside the grid.
    #[inline]
    pub fn value(&self, x: i32, y: i32) -> u16 {
        let (dx, dy) = (
            i64::from(x) - i64::from(self.origin_x),
            i64::from(y) - i64::from(self.origin_y),
        );
        if dx < 0 || dy < 0 || dx >= i64::from(self.width) || dy >= i64::from(self.height) {
            return 0;
        }
        self.values[dy as usize * self.width as usize + dx as usize]
    }
}

/// A scan's points in map cells, once per candidate rotation.
///
/// Rotation `r`'s points are `points[offsets[r] as usize..offsets[r + 1] as usize]`: the
/// cells the scan's end points fall in when the scan is rotated by that candidate angle
/// and placed at the predicted translation.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DiscretizedScans {
    /// Start of each rotation's points, plus one end: `rotations() + 1` entries.
    pub offsets: Vec<u32>,
    /// Map cell coordinates `[x, y]`.
    pub points: Vec<[i32; 2]>,
}

impl DiscretizedScans {
    /// The most points one rotation may hold, so that a score (a sum of `u16` values)
    /// fits in a `u32` on both backends.
    pub const MAX_POINTS_PER_ROTATION: usize = 65_537;

    /// How many rotations there are.
    pub fn rotations(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Rotation `r`'s points.
    pub fn rotation(&self, r: usize) -> &[[i32; 2]] {
        &self.points[self.offsets[r] as usize..self.offsets[r + 1] as usize]
    }
}

/// One candidate pose: a rotation of [`DiscretizedScans`] and a shift in whole cells.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Candidate {
    /// Index into the rotations of [`DiscretizedScans`].
    pub rotation: u32,
    /// Cells added to every point's x.
    pub dx: i32,
    /// Cells added to every point's y.
    pub dy: i32,
}

/// The index of the best-scoring candidate, or `None` when there are none.
///
/// Ties go to the candidate closest to the prediction — smallest `|rotation - center_rotation|`,
/// then smallest `dx² + dy²`, then the smallest `(rotation, dy, dx)` — a total order on
/// integers, so both backends choose the same candidate from the same scores.
pub fn best_candidate(
    candidates: &[Candidate],
    scores: &[u32],
    center_rotation: u32,
) -> Option<usize> {
    assert_eq!(candidates.len(), scores.len(), "one score per candidate");
    let key = |i: usize| {
        let c = candidates[i];
        let turn = (i64::from(c.rotation) - i64::from(center_rotation)).unsigned_abs();
        let shift = i64::from(c.dx).pow(2) + i64::from(c.dy).pow(2);
        (
            std::cmp::Reverse(scores[i]),
            turn,
            shift,
            c.rotation,
            c.dy,
            c.dx,
        )
    };
    (0..candidates.len()).min_by_key(|&i| key(i))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_go_to_the_candidate_nearest_the_prediction() {
        let c = |rotation, dx, dy| Candidate { rotation, dx, dy };
        let candidates = [c(0, 0, 0), c(2, 1, 0), c(1, 2, 0), c(1, 0, 1), c(1, -1, 0)];
        assert_eq!(best_candidate(&candidates, &[5, 5, 5, 5, 5], 1), Some(4));
        assert_eq!(best_candidate(&candidates, &[5, 9, 5, 5, 5], 1), Some(1));
        assert_eq!(best_candidate(&[], &[], 0), None);
    }

    #[test]
    fn cells_outside_the_lookup_grid_score_nothing() {
        let grid = LookupGrid {
            origin_x: -1,
            origin_y: 2,
            width: 2,
            height: 1,
            values: vec![3, 4],
        };
        assert_eq!(grid.value(-1, 2), 3);
        assert_eq!(grid.value(0, 2), 4);
        assert_eq!(grid.value(1, 2), 0);
        assert_eq!(grid.value(0, 3), 0);
        assert_eq!(grid.value(i32::MIN, i32::MAX), 0);
    }
}
