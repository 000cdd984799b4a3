//! Fuzzy-set fusion, the alternative to the Bayes filter that "Occupancy grids building by
//! sonar and mobile robot" takes from Oriolo, Ulivi and Vendittelli: each cell holds two
//! memberships, μ_E (the cell is empty) and μ_O (it is occupied), in fixed point.
//!
//! **Per reading.** A beam gives the cells before its arc (a ray's cells before the hit, a
//! cone's cells up to `reading − band`) a degree of emptiness and the cells on its arc
//! (the hit cell, the cone's range band) a degree of occupancy, both scaled by the sensor
//! model's angular weight — the directional diagram P(θ) across the cone — and, for
//! occupancy, by neighbour spread. On the integer path a degree is a *level* `0..=LEVELS`
//! of the model's largest degree: beams carry `hit = miss = LEVELS` and the mark stage
//! weighs them as it weighs log-odds evidence.
//!
//! **Within one scan** the beams reaching a cell fuse by `max`, per set, whatever their
//! order: a level `L` is written as `L` one-bits (a thermometer code), E in bits 0..15, O
//! in bits 15..30, and marks are OR-ed, so the OR of codes is the code of the larger
//! level for each set at once: one integer atomic on the GPU, as max and sum fusion are.
//! Bit 30 says "marked" so a mark is never 0.
//!
//! **Across scans**, in scan order, the fused degrees `d = level · k / LEVELS` (`k` the
//! model's largest degree per set, Q14) join the cell's memberships by the algebraic sum,
//! the fuzzy union `a ⊕ d = a + d − a·d`, computed exactly as `a + d − ((a·d) >> 14)`
//! (never above 1: for `a, d ≤ 1` the exact value is at most 1 and the floor only raises
//! it by less than one quantum).
//!
//! **Cells** pack both memberships into the map's `i32`: `μ_E` in bits 0..15 and `μ_O` in
//! bits 15..30, each Q14 (`16384` is 1); a never-observed cell is `UNKNOWN` (`i32::MIN`),
//! as in the Bayes map. So the tiles, the GPU pool, the `.npy` and `Mapper::resume` carry fuzzy
//! maps unchanged.
//!
//! **Derived maps** (the method's): occupied `O`, empty `E`, ambiguous `A = E ∩ O`,
//! indeterminate `I = ¬E ∩ ¬O` (intersection `min`, complement `1 − μ`), and a crisp map for
//! navigation ([`crisp_class`](crate::cell::crisp_class)).
//!
//! The log-odds views of a cell ([`crate::Cell`], `ros_occupancy`, probabilities) do not
//! apply to fuzzy maps; read them with [`memberships`], [`derived`] and [`crisp_class`](crate::cell::crisp_class)
//! (the map files do, through `Classify::fuzzy`). The live ROS node refuses the fuzzy
//! filter for that reason.

use crate::error::{Error, Result};
use crate::fixed::UNKNOWN;
use serde::{Deserialize, Serialize};

/// Levels of a per-reading degree on the integer path (a thermometer code of 15 bits).
pub const LEVELS: i32 = 15;
/// Fraction bits of a membership.
pub const MEMBERSHIP_BITS: u32 = 14;
/// Membership 1.0.
pub const MEMBERSHIP_ONE: i32 = 1 << MEMBERSHIP_BITS;
/// Where μ_O starts in a cell and in a mark.
pub const OCCUPIED_SHIFT: u32 = 15;
/// The bits of one set in a cell or a mark.
pub const SET_MASK: i32 = (1 << OCCUPIED_SHIFT) - 1;
/// Set in every fuzzy mark, so that a mark is never 0 (0 means "not marked yet").
pub const MARKED: i32 = 1 << 30;

/// The fuzzy model: the largest degree one reading can give a cell, per set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FuzzyModel {
    /// Degree of emptiness of a full-weight cell before the arc, in (0, 1].
    pub k_empty: f64,
    /// Degree of occupancy of a full-weight cell on the arc, in (0, 1].
    pub k_occupied: f64,
}

impl Default for FuzzyModel {
    /// Moderate degrees, so that a cell needs several readings to become certain.
    fn default() -> Self {
        FuzzyModel {
            k_empty: 0.3,
            k_occupied: 0.3,
        }
    }
}

impl FuzzyModel {
    /// Checks the degrees and rounds them to Q14.
    pub fn quantize(&self) -> Result<FuzzyQuant> {
        let degree = |name: &str, k: f64| {
            if k.is_finite() && k > 0.0 && k <= 1.0 {
                Ok((k * MEMBERSHIP_ONE as f64).round() as i32)
            } else {
                Err(Error::Config(format!(
                    "{name} must be a degree in (0, 1], got {k}"
                )))
            }
        };
        Ok(FuzzyQuant {
            empty: degree("k_empty", self.k_empty)?,
            occupied: degree("k_occupied", self.k_occupied)?,
        })
    }
}

/// The fuzzy model in fixed point: the largest degree per set, Q14.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FuzzyQuant {
    /// Largest degree of emptiness of one reading.
    pub empty: i32,
    /// Largest degree of occupancy of one reading.
    pub occupied: i32,
}

/// Which filter turns evidence into cell values.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Filter {
    /// The binary Bayes filter in log-odds ([`crate::model`]).
    #[default]
    Bayes,
    /// Fuzzy-set fusion of empty and occupied memberships (this module).
    Fuzzy(FuzzyModel),
}

impl std::str::FromStr for Filter {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "bayes" => Ok(Filter::Bayes),
            "fuzzy" => Ok(Filter::Fuzzy(FuzzyModel::default())),
            other => Err(Error::Config(format!(
                "unknown filter {other:?} (expected bayes or fuzzy)"
            ))),
        }
    }
}

/// The mark of one reading's degree level for one set: a thermometer code in the set's
/// bits, with [`MARKED`].
#[inline]
pub fn fuzzy_key(occupied: bool, level: i32) -> i32 {
    let code = (1i32 << level.clamp(0, LEVELS)) - 1;
    MARKED
        | if occupied {
            code << OCCUPIED_SHIFT
        } else {
            code
        }
}

/// The level a set's thermometer code stands for (its number of one-bits).
#[inline]
fn level(code: i32) -> i32 {
    (code & SET_MASK).count_ones() as i32
}

/// The fuzzy union of a membership and a degree: the algebraic sum, exactly.
#[inline]
pub fn union(a: i32, d: i32) -> i32 {
    a + d - ((a * d) >> MEMBERSHIP_BITS)
}

/// `(μ_E, μ_O)` of a known cell value.
#[inline]
pub fn memberships(value: i32) -> (i32, i32) {
    (value & SET_MASK, (value >> OCCUPIED_SHIFT) & SET_MASK)
}

/// A cell value from its memberships.
#[inline]
pub fn pack(empty: i32, occupied: i32) -> i32 {
    empty | (occupied << OCCUPIED_SHIFT)
}

impl FuzzyQuant {
    /// One scan's update of a cell that held `old` (maybe [`UNKNOWN`]) with its fused mark.
    #[inline]
    pub fn apply(&self, old: i32, mark: i32) -> i32 {
        let (e, o) = if old == UNKNOWN {
            (0, 0)
        } else {
            memberships(old)
        };
        let de = level(mark) * self.empty / LEVELS;
        let d_o = level(mark >> OCCUPIED_SHIFT) * self.occupied / LEVELS;
        pack(union(e, de), union(o, d_o))
    }
}

/// The method's derived maps of one known cell, as degrees in `[0, 1]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Derived {
    /// μ_O.
    pub occupied: f64,
    /// μ_E.
    pub empty: f64,
    /// μ_A = min(μ_E, μ_O): evidence both ways.
    pub ambiguous: f64,
    /// μ_I = min(1 − μ_E, 1 − μ_O): little evidence either way.
    pub indeterminate: f64,
}

/// The derived maps of a known cell value.
pub fn derived(value: i32) -> Derived {
    let (e, o) = memberships(value);
    let (e, o) = (
        e as f64 / MEMBERSHIP_ONE as f64,
        o as f64 / MEMBERSHIP_ONE as f64,
    );
    Derived {
        occupied: o,
        empty: e,
        ambiguous: e.min(o),
        indeterminate: (1.0 - e).min(1.0 - o),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::{crisp_class, CellClass};

    #[test]
    fn marks_or_to_the_larger_level_per_set() {
        for a in 0..=LEVELS {
            for b in 0..=LEVELS {
                let m = fuzzy_key(false, a) | fuzzy_key(true, b) | fuzzy_key(false, b);
                assert_eq!(level(m), a.max(b));
                assert_eq!(level(m >> OCCUPIED_SHIFT), b);
                assert!(m > 0 && m & MARKED != 0);
            }
        }
        assert_eq!(fuzzy_key(false, 99), fuzzy_key(false, LEVELS));
        assert_eq!(fuzzy_key(true, -3), MARKED);
    }

    #[test]
    fn union_is_the_algebraic_sum_and_stays_in_range() {
        let one = MEMBERSHIP_ONE;
        for a in (0..=one).step_by(97).chain([one]) {
            for d in (0..=one).step_by(89).chain([one]) {
                let u = union(a, d);
                let exact = a as f64 + d as f64 - a as f64 * d as f64 / one as f64;
                assert!(u >= a.max(d) && u <= one, "{a} ⊕ {d} = {u}");
                assert!((u as f64 - exact).abs() < 1.0, "{a} ⊕ {d}");
            }
        }
    }

    #[test]
    fn apply_unions_both_sets_and_packs_positive_cells() {
        let q = FuzzyModel::default().quantize().unwrap();
        let mark = fuzzy_key(false, LEVELS) | fuzzy_key(true, 5);
        let once = q.apply(UNKNOWN, mark);
        assert_eq!(memberships(once), (q.empty, 5 * q.occupied / LEVELS));
        let mut v = once;
        for _ in 0..200 {
            v = q.apply(v, mark);
            assert!(v >= 0);
        }
        assert_eq!(memberships(v).0, MEMBERSHIP_ONE);
        assert_eq!(
            crisp_class(v),
            CellClass::Occupied,
            "ambiguous ties are kept off"
        );
        assert_eq!(
            crisp_class(q.apply(UNKNOWN, fuzzy_key(false, LEVELS))),
            CellClass::Unknown
        );
        let e = q.apply(
            q.apply(q.apply(UNKNOWN, MARKED | SET_MASK), MARKED | SET_MASK),
            MARKED | SET_MASK,
        );
        assert_eq!(crisp_class(e), CellClass::Free);
        let d = derived(pack(MEMBERSHIP_ONE, MEMBERSHIP_ONE / 4));
        assert_eq!((d.ambiguous, d.indeterminate), (0.25, 0.0));
        assert!(FuzzyModel {
            k_empty: 0.0,
            k_occupied: 0.5
        }
        .quantize()
        .is_err());
        assert!("fuzzy".parse::<Filter>().is_ok() && "x".parse::<Filter>().is_err());
    }
}
