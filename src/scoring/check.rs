//! The one check of scoring inputs both backends rely on: every index a gather-sum
//! follows is in range and every sum fits its `u32`, so scoring cannot panic or
//! overflow, and both backends refuse the same inputs with the same error.

use super::{Candidate, DiscretizedScans, LookupGrid};
use crate::error::{Error, Result};

/// How many lookup grids a backend keeps resident between calls, one per slot of
/// [`crate::Mapper::score_candidates_in`] (e.g. one per resolution level of a
/// multi-resolution matcher).
pub const LOOKUP_GRID_SLOTS: usize = 16;

/// Checks that `grid` holds `width * height` values, that `scans`' offsets go up and stay
/// inside its points, that no rotation has more than
/// [`DiscretizedScans::MAX_POINTS_PER_ROTATION`] points, and that every candidate names a
/// rotation `scans` has. The error ([`Error::Config`]) says which part is wrong.
pub fn check_scoring_inputs(
    grid: &LookupGrid,
    scans: &DiscretizedScans,
    candidates: &[Candidate],
) -> Result<()> {
    let cells = u64::from(grid.width) * u64::from(grid.height);
    if grid.values.len() as u64 != cells {
        return Err(Error::Config(format!(
            "lookup grid: {} values for {} x {} cells",
            grid.values.len(),
            grid.width,
            grid.height
        )));
    }
    for (r, pair) in scans.offsets.windows(2).enumerate() {
        let (start, end) = (pair[0], pair[1]);
        if start > end || end as usize > scans.points.len() {
            return Err(Error::Config(format!(
                "discretized scans: rotation {r} spans points {start}..{end} of {}",
                scans.points.len()
            )));
        }
        let n = (end - start) as usize;
        if n > DiscretizedScans::MAX_POINTS_PER_ROTATION {
            return Err(Error::Config(format!(
                "discretized scans: rotation {r} has {n} points, more than {} (a score must fit in u32)",
                DiscretizedScans::MAX_POINTS_PER_ROTATION
            )));
        }
    }
    let rotations = scans.rotations();
    if let Some((i, c)) = candidates
        .iter()
        .enumerate()
        .find(|(_, c)| c.rotation as usize >= rotations)
    {
        return Err(Error::Config(format!(
            "candidate {i}: rotation {} of {rotations}",
            c.rotation
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(width: u32, height: u32, values: usize) -> LookupGrid {
        LookupGrid {
            origin_x: 0,
            origin_y: 0,
            width,
            height,
            values: vec![0; values],
        }
    }

    fn scans(offsets: Vec<u32>, points: usize) -> DiscretizedScans {
        DiscretizedScans {
            offsets,
            points: vec![[0, 0]; points],
        }
    }

    fn message(r: Result<()>) -> String {
        match r {
            Err(Error::Config(m)) => m,
            other => panic!("expected a configuration error, got {other:?}"),
        }
    }

    #[test]
    fn consistent_inputs_pass() {
        let c = Candidate {
            rotation: 1,
            dx: 0,
            dy: 0,
        };
        check_scoring_inputs(&grid(3, 2, 6), &scans(vec![0, 2, 2], 2), &[c]).unwrap();
        check_scoring_inputs(&grid(0, 5, 0), &DiscretizedScans::default(), &[]).unwrap();
    }

    #[test]
    fn each_inconsistency_is_named() {
        let c = |rotation| Candidate {
            rotation,
            dx: 0,
            dy: 0,
        };
        let ok = scans(vec![0, 1], 1);
        let m = message(check_scoring_inputs(&grid(3, 2, 5), &ok, &[]));
        assert!(m.contains("5 values for 3 x 2"), "{m}");
        let m = message(check_scoring_inputs(
            &grid(1, 1, 1),
            &scans(vec![2, 1], 3),
            &[],
        ));
        assert!(m.contains("rotation 0 spans points 2..1 of 3"), "{m}");
        let m = message(check_scoring_inputs(
            &grid(1, 1, 1),
            &scans(vec![0, 4], 3),
            &[],
        ));
        assert!(m.contains("0..4 of 3"), "{m}");
        let too_many = DiscretizedScans::MAX_POINTS_PER_ROTATION + 1;
        let big = scans(vec![0, 0, too_many as u32], too_many);
        let m = message(check_scoring_inputs(&grid(1, 1, 1), &big, &[]));
        assert!(
            m.contains(&format!("rotation 1 has {too_many} points")),
            "{m}"
        );
        let m = message(check_scoring_inputs(&grid(1, 1, 1), &ok, &[c(0), c(1)]));
        assert!(m.contains("candidate 1: rotation 1 of 1"), "{m}");
        let m = message(check_scoring_inputs(
            &grid(1, 1, 1),
            &DiscretizedScans::default(),
            &[c(0)],
        ));
        assert!(m.contains("rotation 0 of 0"), "{m}");
    }
}
