//! The binary Bayes filter in log-odds form (Tab. 1–2 of "Concurrent mapping and
//! localization based on potential fields") and its fixed-point form.
//!
//! A cell's log-odds evolve as `l_t = clamp(l_{t-1} + ISM(z_t) - l0)`, where the inverse
//! sensor model gives `logit(p_hit)` for occupied evidence and `logit(p_miss)` for free
//! evidence. [`OccupancyModel`] holds the probabilities a user configures; [`QuantModel`]
//! is the integer form both backends apply. The conversion happens once, here.

use crate::error::{Error, Result};
use crate::fixed::{LOGODDS_ONE, UNKNOWN};
use crate::fuzzy::FuzzyQuant;
use serde::{Deserialize, Serialize};

/// How the evidence of several beams that reach the same cell in one scan is combined.
/// Every rule is an integer max or sum, so the result cannot depend on beam order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Fusion {
    /// Occupied evidence beats free evidence; among evidence of one kind the strongest
    /// wins. One update per cell per scan, like OctoMap's `insertPointCloud`.
    #[default]
    Max,
    /// Every beam's evidence is added: independent beams, the seed's naive model.
    Sum,
    /// Free evidence beats occupied evidence; among evidence of one kind the strongest
    /// wins. The overlapping cones of a sonar ring carve each other's arcs down to the
    /// cells no beam of the scan saw through (see the `fusion` module).
    Carve,
    /// The fuzzy filter's rule ([`crate::fuzzy`]): per set (empty, occupied) the largest
    /// degree wins, and the cell's memberships take the fuzzy union with it. Chosen by
    /// [`crate::fuzzy::Filter::Fuzzy`] in `MapperConfig::filter`, not by `MapperConfig::fusion`.
    Fuzzy(FuzzyQuant),
}

impl Fusion {
    /// One scan's update of a cell that held `old` with its fused evidence (a fuzzy mark
    /// under [`Fusion::Fuzzy`]).
    #[inline(always)]
    pub fn update(self, model: &QuantModel, old: i32, fused: i32) -> i32 {
        match self {
            Fusion::Fuzzy(q) => q.apply(old, fused),
            Fusion::Max | Fusion::Sum | Fusion::Carve => model.apply(old, fused),
        }
    }

    /// Whether this is the fuzzy filter's rule.
    pub fn is_fuzzy(self) -> bool {
        matches!(self, Fusion::Fuzzy(_))
    }
}

impl std::str::FromStr for Fusion {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "max" => Ok(Fusion::Max),
            "sum" => Ok(Fusion::Sum),
            "carve" => Ok(Fusion::Carve),
            other => Err(Error::Config(format!(
                "unknown fusion rule {other:?} (expected max, sum or carve)"
            ))),
        }
    }
}

/// The sensor-independent occupancy model, in probabilities. Defaults match OctoMap.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OccupancyModel {
    /// p(occupied | a beam ended in the cell).
    pub p_hit: f64,
    /// p(occupied | a beam passed through the cell).
    pub p_miss: f64,
    /// Lower clamp, as a probability.
    pub clamp_min: f64,
    /// Upper clamp, as a probability.
    pub clamp_max: f64,
    /// Prior p(occupied) of a cell never observed; `l0` of the filter.
    pub prior: f64,
}

impl Default for OccupancyModel {
    fn default() -> Self {
        OccupancyModel {
            p_hit: 0.7,
            p_miss: 0.4,
            clamp_min: 0.1192,
            clamp_max: 0.971,
            prior: 0.5,
        }
    }
}

/// `log(p / (1 - p))`.
pub fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

/// A float log-odds value in fixed point, rounded to nearest.
pub fn to_fixed(logodds: f64) -> i32 {
    (logodds * LOGODDS_ONE as f64).round() as i32
}

/// A fixed-point log-odds value as a float.
pub fn from_fixed(value: i32) -> f64 {
    value as f64 / LOGODDS_ONE as f64
}

/// A fixed-point log-odds value as a probability.
pub fn probability(value: i32) -> f64 {
    1.0 - 1.0 / (1.0 + from_fixed(value).exp())
}

impl OccupancyModel {
    /// Checks the probabilities and converts them to the integers both backends apply.
    pub fn quantize(&self) -> Result<QuantModel> {
        let open = |name: &str, p: f64| {
            if p.is_finite() && p > 0.0 && p < 1.0 {
                Ok(())
            } else {
                Err(Error::Config(format!(
                    "{name} must be a probability strictly between 0 and 1, got {p}"
                )))
            }
        };
        open("p_hit", self.p_hit)?;
        open("p_miss", self.p_miss)?;
        open("clamp_min", self.clamp_min)?;
        open("clamp_max", self.clamp_max)?;
        open("prior", self.prior)?;
        if !(self.p_hit > self.prior && self.p_miss < self.prior) {
            return Err(Error::Config(format!(
                "need p_miss < prior < p_hit so that hits raise and misses lower a cell; got p_miss {}, prior {}, p_hit {}",
                self.p_miss, self.prior, self.p_hit
            )));
        }
        if !(self.clamp_min < self.prior && self.prior < self.clamp_max) {
            return Err(Error::Config(format!(
                "need clamp_min < prior < clamp_max; got {} < {} < {}",
                self.clamp_min, self.prior, self.clamp_max
            )));
        }
        let l0 = to_fixed(logit(self.prior));
        Ok(QuantModel {
            hit: to_fixed(logit(self.p_hit)) - l0,
            miss: to_fixed(logit(self.p_miss)) - l0,
            clamp_min: to_fixed(logit(self.clamp_min)),
            clamp_max: to_fixed(logit(self.clamp_max)),
            prior: l0,
        })
    }
}

/// The occupancy model in fixed point: the exact integers both backends use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct QuantModel {
    /// `ISM(hit) - l0`: added to a cell for full-weight occupied evidence (> 0).
    pub hit: i32,
    /// `ISM(miss) - l0`: added for full-weight free evidence (< 0).
    pub miss: i32,
    /// Lower clamp in log-odds.
    pub clamp_min: i32,
    /// Upper clamp in log-odds.
    pub clamp_max: i32,
    /// `l0`: the value a cell takes when first observed, before its first update.
    pub prior: i32,
}

impl QuantModel {
    /// One step of the filter: the new value of a cell that held `old` (maybe
    /// [`UNKNOWN`]) after this scan's fused evidence `delta`.
    #[inline]
    pub fn apply(&self, old: i32, delta: i32) -> i32 {
        let base = if old == UNKNOWN { self.prior } else { old };
        (base + delta).clamp(self.clamp_min, self.clamp_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_octomap_log_odds() {
        let q = OccupancyModel::default().quantize().unwrap();
        assert!((from_fixed(q.hit) - 0.8473).abs() < 1e-3);
        assert!((from_fixed(q.miss) + 0.4055).abs() < 1e-3);
        assert!((from_fixed(q.clamp_min) + 2.0).abs() < 1e-3);
        assert!((from_fixed(q.clamp_max) - 3.5110).abs() < 1e-3);
        assert_eq!(q.prior, 0);
    }

    #[test]
    fn rejects_inverted_model() {
        let m = OccupancyModel {
            p_hit: 0.4,
            p_miss: 0.7,
            ..Default::default()
        };
        assert!(m.quantize().is_err());
        let m = OccupancyModel {
            p_hit: f64::NAN,
            ..Default::default()
        };
        assert!(m.quantize().is_err());
    }
}
