//! What a map cell is: never observed, or observed with a fixed-point log-odds value
//! ([`Cell`], which keeps the raw `UNKNOWN` marker from being read as a probability), and
//! what it means: unknown, free or occupied by one threshold ([`Classify`]).
//!
//! The map itself ([`crate::map`]) stores exact log-odds; every view that needs a class —
//! the map_server PGM, the preview, scoring against a truth — asks [`Classify`], so the
//! classes of one map never disagree between its files.

use crate::fixed::{LOGODDS_FRAC_BITS, UNKNOWN};
use crate::fuzzy::{memberships, MEMBERSHIP_ONE};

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
    /// The cells are fuzzy memberships ([`crate::fuzzy`]): classes are the fuzzy
    /// filter's crisp map ([`crisp_class`]) and the threshold is unused.
    pub fuzzy: bool,
}

impl Default for Classify {
    /// Log-odds 0 (p >= 0.5 is occupied): OctoMap's `isNodeOccupied` rule.
    fn default() -> Self {
        Classify {
            occupied_at_or_above: 0,
            fuzzy: false,
        }
    }
}

impl Classify {
    /// The class of a cell value.
    #[inline]
    pub fn class(&self, value: i32) -> CellClass {
        if self.fuzzy {
            crisp_class(value)
        } else if value == UNKNOWN {
            CellClass::Unknown
        } else if value >= self.occupied_at_or_above {
            CellClass::Occupied
        } else {
            CellClass::Free
        }
    }
}

/// A map cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Cell {
    /// No beam has reached the cell (or it left a rolling window).
    Unknown,
    /// Observed: the cell's log-odds.
    Known(LogOdds),
}

/// An observed cell's log-odds in fixed point (Q12, see [`crate::fixed`]); never the
/// unknown marker.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct LogOdds(i32);

impl LogOdds {
    /// A log-odds value from its Q12 integer; `None` for the unknown marker.
    pub fn from_q12(value: i32) -> Option<LogOdds> {
        (value != UNKNOWN).then_some(LogOdds(value))
    }

    /// The Q12 integer (`log-odds · 4096`).
    pub fn q12(self) -> i32 {
        self.0
    }

    /// The log-odds as a float.
    pub fn value(self) -> f64 {
        self.0 as f64 / (1u32 << LOGODDS_FRAC_BITS) as f64
    }

    /// The occupancy probability `1 / (1 + e^-l)`.
    pub fn probability(self) -> f64 {
        1.0 / (1.0 + (-self.value()).exp())
    }
}

impl Cell {
    /// The cell a raw map value stands for.
    pub fn from_raw(value: i32) -> Cell {
        match LogOdds::from_q12(value) {
            Some(l) => Cell::Known(l),
            None => Cell::Unknown,
        }
    }

    /// The raw map value ([`crate::fixed::UNKNOWN`] for an unknown cell).
    pub fn to_raw(self) -> i32 {
        match self {
            Cell::Unknown => UNKNOWN,
            Cell::Known(l) => l.0,
        }
    }

    /// The occupancy probability; `None` for an unknown cell (never 0.5 or 0).
    pub fn probability(self) -> Option<f64> {
        match self {
            Cell::Unknown => None,
            Cell::Known(l) => Some(l.probability()),
        }
    }

    /// The value of a ROS `nav_msgs/OccupancyGrid` cell: `-1` unknown, else
    /// `round(100 · p)` in `0..=100`.
    pub fn ros_occupancy(self) -> i8 {
        match self {
            Cell::Unknown => -1,
            Cell::Known(l) => (100.0 * l.probability()).round().clamp(0.0, 100.0) as i8,
        }
    }
}

/// [`Cell::ros_occupancy`] of a raw map value.
pub fn ros_occupancy(raw: i32) -> i8 {
    Cell::from_raw(raw).ros_occupancy()
}

/// The crisp map of a fuzzy cell ([`crate::fuzzy`]) for navigation, in integers: occupied
/// when `μ_O ≥ ½` and `μ_O ≥ μ_E` (occupied, or ambiguous leaning occupied: a robot keeps
/// off it), free when `μ_E ≥ ½` and `μ_E > μ_O`, unknown otherwise (indeterminate, or
/// never observed).
#[inline]
pub fn crisp_class(value: i32) -> CellClass {
    if value == UNKNOWN {
        return CellClass::Unknown;
    }
    let (e, o) = memberships(value);
    let half = MEMBERSHIP_ONE / 2;
    if o >= half && o >= e {
        CellClass::Occupied
    } else if e >= half && e > o {
        CellClass::Free
    } else {
        CellClass::Unknown
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_threshold_is_inclusive_and_unknown_wins() {
        let c = Classify {
            occupied_at_or_above: 10,
            fuzzy: false,
        };
        assert_eq!(c.class(10), CellClass::Occupied);
        assert_eq!(c.class(9), CellClass::Free);
        assert_eq!(c.class(UNKNOWN), CellClass::Unknown);
        assert_eq!(Classify::default().class(0), CellClass::Occupied);
        assert_eq!(Classify::default().class(-1), CellClass::Free);
    }

    #[test]
    fn unknown_is_never_a_probability() {
        assert_eq!(Cell::from_raw(UNKNOWN), Cell::Unknown);
        assert_eq!(Cell::Unknown.probability(), None);
        assert_eq!(Cell::Unknown.ros_occupancy(), -1);
        assert_eq!(Cell::from_raw(UNKNOWN).to_raw(), UNKNOWN);
        assert_eq!(LogOdds::from_q12(UNKNOWN), None);
    }

    #[test]
    fn ros_occupancy_rounds_the_probability() {
        assert_eq!(ros_occupancy(0), 50);
        // logit(0.7) = 0.8473 -> 3471 in Q12.
        assert_eq!(ros_occupancy(3471), 70);
        assert_eq!(ros_occupancy(-1661), 40);
        assert_eq!(ros_occupancy(i32::MAX), 100);
        assert_eq!(ros_occupancy(i32::MIN + 1), 0);
        let p = Cell::from_raw(3471).probability().unwrap();
        assert!((p - 0.7).abs() < 1e-3);
    }
}
