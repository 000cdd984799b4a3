//! What a map cell means: unknown, free or occupied, decided from its fixed-point log-odds
//! by one threshold.
//!
//! The map itself ([`crate::map`]) stores exact log-odds; every view that needs a class —
//! the map_server PGM, the preview, scoring against a truth — asks [`Classify`], so the
//! classes of one map never disagree between its files.

use crate::fixed::UNKNOWN;

/// What a cell is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CellClass {
    /// Never observed (the cell holds [`UNKNOWN`]), or, read from a map_server map, a
    /// pixel between the free and occupied thresholds.
    Unknown,
    /// Observed, with evidence below the occupied threshold.
    Free,
    /// Observed, with evidence at or above the occupied threshold.
    Occupied,
}

/// How cells are classified. The raw cells (`.npy`) keep the exact values whatever the
/// threshold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Classify {
    /// A cell is occupied when its log-odds (fixed point) is at or above this, free below
    /// it; [`UNKNOWN`] cells are unknown.
    pub occupied_at_or_above: i32,
}

impl Default for Classify {
    /// Log-odds 0 (p >= 0.5 is occupied): OctoMap's `isNodeOccupied` rule.
    fn default() -> Self {
        Classify {
            occupied_at_or_above: 0,
        }
    }
}

impl Classify {
    /// The class of a cell value.
    #[inline]
    pub fn class(&self, value: i32) -> CellClass {
        if value == UNKNOWN {
            CellClass::Unknown
        } else if value >= self.occupied_at_or_above {
            CellClass::Occupied
        } else {
            CellClass::Free
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_threshold_is_inclusive_and_unknown_wins() {
        let c = Classify {
            occupied_at_or_above: 10,
        };
        assert_eq!(c.class(10), CellClass::Occupied);
        assert_eq!(c.class(9), CellClass::Free);
        assert_eq!(c.class(UNKNOWN), CellClass::Unknown);
        assert_eq!(Classify::default().class(0), CellClass::Occupied);
        assert_eq!(Classify::default().class(-1), CellClass::Free);
    }
}
