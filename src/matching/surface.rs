//! The shape of the score surface around a match: whether the scores fall off in every
//! direction (a corner, a cluttered room: the match fixes the pose), stay up along one
//! axis (a corridor: the walls score alike wherever along it the scan is put, so the
//! match says nothing about that direction), or stay up everywhere (nothing is fixed).
//!
//! The incremental matcher keeps the odometry's guess along a ridge's axis instead of
//! wherever the scores' noise puts the winner; loop closure gives such a constraint no
//! weight along it. Probes are whole-cell candidates at the match's rotation, scored by
//! [`Mapper::score_candidates_in`] like every other candidate, and the decision is on
//! integer scores, so both backends see the same surface.

use crate::error::Result;
use crate::scoring::{Candidate, DiscretizedScans, LookupGrid};
use crate::Mapper;
use std::f64::consts::{PI, TAU};

/// How far from a match the surface is probed, cells: a corridor's walls score alike
/// along it much further than this, a corner's fall off within it.
pub(super) const PROBE_CELLS: i32 = 6;
/// Probe directions around a match.
pub(super) const PROBE_DIRECTIONS: usize = 16;
/// A direction in which the probe keeps at least this fraction of the match's score is
/// one the match does not fix.
const FLAT_FRACTION: f64 = 0.97;

/// What the scores around a match look like.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Surface {
    /// They fall off in every direction.
    Peak,
    /// They stay up along `axis` (radians, map frame, modulo π) and fall off across it.
    Ridge { axis: f64 },
    /// They stay up in directions that do not line up.
    Plateau,
}

/// The unit direction of probe `k` (map axes).
fn direction(k: usize) -> (f64, f64) {
    let a = TAU * k as f64 / PROBE_DIRECTIONS as f64;
    (a.cos(), a.sin())
}

/// Scores the probes around `best` (whose score is `score`) on lookup `grid` and
/// classifies the surface.
pub(super) fn probe(
    mapper: &mut Mapper,
    grid: &LookupGrid,
    scans: &DiscretizedScans,
    best: &Candidate,
    score: u32,
) -> Result<Surface> {
    let probes: Vec<Candidate> = (0..PROBE_DIRECTIONS)
        .map(|k| {
            let (ux, uy) = direction(k);
            Candidate {
                rotation: best.rotation,
                dx: best.dx + (ux * f64::from(PROBE_CELLS)).round() as i32,
                dy: best.dy + (uy * f64::from(PROBE_CELLS)).round() as i32,
            }
        })
        .collect();
    let scores = mapper.score_candidates_in(0, grid, scans, &probes)?;
    Ok(classify(score, &scores))
}

/// The surface from the match's score and its probes' (in [`direction`] order).
pub(super) fn classify(score: u32, probed: &[u32]) -> Surface {
    let flat: Vec<usize> = (0..probed.len())
        .filter(|&k| f64::from(probed[k]) >= FLAT_FRACTION * f64::from(score))
        .collect();
    if flat.is_empty() {
        return Surface::Peak;
    }
    // The mean axis of the flat directions, from doubled angles so that opposite
    // directions add up instead of cancelling.
    let (mut sx, mut sy) = (0.0, 0.0);
    for &k in &flat {
        let (ux, uy) = direction(k);
        sx += ux * ux - uy * uy;
        sy += 2.0 * ux * uy;
    }
    let axis = 0.5 * sy.atan2(sx);
    let (ay, ax) = axis.sin_cos();
    let lined_up = flat.iter().all(|&k| {
        let (ux, uy) = direction(k);
        (ux * ax + uy * ay).abs() >= (PI / 8.0).cos() - 1e-9
    });
    if lined_up {
        Surface::Ridge { axis }
    } else {
        Surface::Plateau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_peak_a_ridge_and_a_plateau() {
        assert_eq!(classify(100, &[50; PROBE_DIRECTIONS]), Surface::Peak);
        // Flat east and west (directions 0 and 8), falling off elsewhere: a ridge along x.
        let mut east_west = [50; PROBE_DIRECTIONS];
        east_west[0] = 99;
        east_west[8] = 98;
        match classify(100, &east_west) {
            Surface::Ridge { axis } => assert!(axis.abs() < 1e-9, "{axis}"),
            other => panic!("{other:?}"),
        }
        // Flat along the diagonal y = x, both ways.
        let mut diagonal = [50; PROBE_DIRECTIONS];
        diagonal[2] = 100;
        diagonal[10] = 100;
        match classify(100, &diagonal) {
            Surface::Ridge { axis } => assert!((axis - PI / 4.0).abs() < 1e-9, "{axis}"),
            other => panic!("{other:?}"),
        }
        // Flat east and north: no one axis.
        let mut corner = [50; PROBE_DIRECTIONS];
        corner[0] = 100;
        corner[4] = 100;
        assert_eq!(classify(100, &corner), Surface::Plateau);
        assert_eq!(classify(100, &[100; PROBE_DIRECTIONS]), Surface::Plateau);
    }
}
