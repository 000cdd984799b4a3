//! Per-scan fusion of the evidence several beams leave in one cell, as integer keys that
//! an atomic max or add can combine in any order.
//!
//! `max` fusion packs evidence into one positive `i32` so that plain integer `max` picks
//! the winner: every occupied key is above every free key; among occupied keys the larger
//! evidence is larger, among free keys the more negative evidence is larger. Key 0 means
//! "no evidence yet", so a cell's first mark is recognisable (`old == 0`).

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
}
