//! Per-scan fusion of the evidence several beams leave in one cell, as integer keys that
//! an atomic max or add can combine in any order.
//!
//! `max` fusion packs evidence into one positive `i32` so that plain integer `max` picks
//! the winner: every occupied key is above every free key; among occupied keys the larger
//! evidence is larger, among free keys the more negative evidence is larger. Key 0 means
//! "no evidence yet", so a cell's first mark is recognisable (`old == 0`).
//!
//! `carve` fusion uses the mirrored order: every free key is above every occupied key, so
//! a cell that any beam of the scan saw as free is free in that scan, and only cells no
//! beam saw through keep the occupied arc. A sonar's cone marks its whole arc at the
//! reading's range while the echo came from one part of it; the overlapping cones of a
//! ring see through the rest, so within one scan their free regions carve the arc down to
//! where the surface can be (the "free beats occupied" rule of within-scan sonar fusion).
//! Again the strongest evidence of the winning kind wins, with an integer `max`.

/// Occupied keys start here; free keys lie below.
pub const OCCUPIED_BASE: i32 = 1 << 30;

/// The `max`-fusion key of one piece of evidence. Occupied evidence is `>= 0`, free `<= 0`.
#[inline]
pub fn max_key(occupied: bool, value: i32) -> i32 {
    if occupied {
        OCCUPIED_BASE + value
    } else {
        1 - value
    }
}

/// The evidence a `max`-fusion key stands for.
#[inline]
pub fn max_key_evidence(key: i32) -> i32 {
    if key >= OCCUPIED_BASE {
        key - OCCUPIED_BASE
    } else {
        1 - key
    }
}

/// The `carve`-fusion key of one piece of evidence: free keys (`>= OCCUPIED_BASE`) lie
/// above occupied keys (`>= 1`); among each kind the stronger evidence is larger.
#[inline]
pub fn carve_key(occupied: bool, value: i32) -> i32 {
    if occupied {
        1 + value
    } else {
        OCCUPIED_BASE - value
    }
}

/// The evidence a `carve`-fusion key stands for.
#[inline]
pub fn carve_key_evidence(key: i32) -> i32 {
    if key >= OCCUPIED_BASE {
        OCCUPIED_BASE - key
    } else {
        key - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occupied_beats_free_and_strongest_wins() {
        let free_weak = max_key(false, -10);
        let free_strong = max_key(false, -400);
        let occ_weak = max_key(true, 0);
        let occ_strong = max_key(true, 3000);
        assert!(free_weak > 0);
        assert!(free_strong > free_weak);
        assert!(occ_weak > free_strong);
        assert!(occ_strong > occ_weak);
        for (occ, v) in [(false, -10), (false, 0), (true, 0), (true, 3470)] {
            assert_eq!(max_key_evidence(max_key(occ, v)), v);
        }
    }

    #[test]
    fn carve_keys_let_free_beat_occupied() {
        let occ_weak = carve_key(true, 0);
        let occ_strong = carve_key(true, 3000);
        let free_weak = carve_key(false, 0);
        let free_strong = carve_key(false, -400);
        assert!(occ_weak > 0);
        assert!(occ_strong > occ_weak);
        assert!(free_weak > occ_strong);
        assert!(free_strong > free_weak);
        for (occ, v) in [(false, -10), (false, 0), (true, 0), (true, 3470)] {
            assert_eq!(carve_key_evidence(carve_key(occ, v)), v);
        }
    }
}
