//! One cell of the map as an embedder sees it: observed with a log-odds value, or never
//! observed. The raw `i32` the engines store uses [`crate::fixed::UNKNOWN`] as a marker;
//! this type keeps that marker from being read as a probability.

use crate::fixed::{LOGODDS_FRAC_BITS, UNKNOWN};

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

#[cfg(test)]
mod tests {
    use super::*;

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
