//! Evidence decay: cells forget what they saw, fading toward the prior as scan time
//! passes, so that moving people and opened doors leave the map (the local map of
//! "Concurrent mapping and localization based on potential fields").
//!
//! Time is cut into steps of `half_life / STEPS_PER_HALF_LIFE` seconds, counted from
//! zero: a scan stamped `t` lies in step `floor(t · STEPS_PER_HALF_LIFE / half_life)`,
//! the one host-side rounding of time. Before the first scan of a new step, every
//! observed cell of the map takes one fade per step passed:
//!
//! `d = l − l0;  l ← l0 + sign(d) · ((|d| · STEP_FACTOR_Q16) >> 16)`
//!
//! with `STEP_FACTOR_Q16 = round(2^16 · 2^(−1/STEPS_PER_HALF_LIFE))`, so evidence halves
//! (up to the truncation toward the prior) every half-life and reaches the prior exactly
//! in finitely many steps; cells stay observed. Integer multiply and shift only, the same
//! on every backend, and since fading happens between the same two scans whatever the
//! batching (a batch ends where the step changes), the map does not depend on batch size.
//! Stamps that go backwards do not undo fading: such a scan is inserted without fading.

use crate::error::{Error, Result};
use crate::fixed::UNKNOWN;
use crate::map::TileMap;
use crate::model::QuantModel;

/// Fading steps per half-life.
pub const STEPS_PER_HALF_LIFE: u32 = 8;

/// One step's factor in Q16: `round(65536 · 2^(−1/8))`.
pub const STEP_FACTOR_Q16: i64 = 60097;

/// How fast evidence fades.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct Decay {
    /// Seconds of scan time after which a cell's evidence (its distance from the prior
    /// in log-odds) has halved.
    pub half_life_s: f64,
}

impl Decay {
    /// Evidence that halves every `half_life_s` seconds.
    pub fn new(half_life_s: f64) -> Decay {
        Decay { half_life_s }
    }

    /// Checks the half-life is a positive, finite number of seconds.
    pub fn validate(&self) -> Result<()> {
        if !(self.half_life_s.is_finite() && self.half_life_s >= 1e-3) {
            return Err(Error::Config(format!(
                "the decay half-life must be at least 0.001 s, got {}",
                self.half_life_s
            )));
        }
        Ok(())
    }
}

/// One fading step of a cell's value.
#[inline]
pub fn fade_cell(value: i32, prior: i32) -> i32 {
    if value == UNKNOWN {
        return value;
    }
    let d = value as i64 - prior as i64;
    let faded = (d.abs() * STEP_FACTOR_Q16) >> 16;
    (prior as i64 + d.signum() * faded) as i32
}

/// The decay clock of one map: the last step the map was faded to.
#[derive(Clone, Copy, Debug)]
pub(crate) struct DecayClock {
    steps_per_second: f64,
    step: Option<i64>,
}

impl DecayClock {
    pub(crate) fn new(decay: Decay) -> DecayClock {
        DecayClock {
            steps_per_second: STEPS_PER_HALF_LIFE as f64 / decay.half_life_s,
            step: None,
        }
    }

    /// The step a scan stamped `time` lies in.
    pub(crate) fn step_of(&self, time: Option<f64>) -> Result<i64> {
        let time = time.ok_or_else(|| {
            Error::BadScan("evidence decay needs scan timestamps, and this scan has none".into())
        })?;
        let step = (time * self.steps_per_second).floor();
        if !(step.is_finite() && step.abs() < 4e18) {
            return Err(Error::OutOfRange(format!(
                "scan timestamp {time} s is out of the range decay can count"
            )));
        }
        Ok(step as i64)
    }

    /// Moves the clock to `step` and returns how many steps the map must fade: none for
    /// the first scan and for stamps that went backwards.
    pub(crate) fn advance_to(&mut self, step: i64) -> u64 {
        match self.step {
            Some(now) if step > now => {
                self.step = Some(step);
                (step - now) as u64
            }
            Some(_) => 0,
            None => {
                self.step = Some(step);
                0
            }
        }
    }

    /// Fades every observed cell of `map` by `steps` steps, marking the tiles that change.
    pub(crate) fn fade(&self, map: &mut TileMap, model: &QuantModel, steps: u64) {
        let prior = model.prior;
        for slot in 0..map.tile_count() {
            let mut changed = false;
            for cell in map.tiles_mut()[slot].cells.iter_mut() {
                let mut v = *cell;
                // Once at the prior a cell stays there: no need to count out every step.
                for _ in 0..steps {
                    if v == prior || v == UNKNOWN {
                        break;
                    }
                    v = fade_cell(v, prior);
                }
                changed |= v != *cell;
                *cell = v;
            }
            if changed {
                map.mark_changed(slot);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_factor_is_an_eighth_of_a_halving() {
        let f = (65536.0 * 2f64.powf(-1.0 / STEPS_PER_HALF_LIFE as f64)).round() as i64;
        assert_eq!(f, STEP_FACTOR_Q16);
    }

    #[test]
    fn a_half_life_halves_evidence_and_fading_ends_at_the_prior() {
        let mut v = 8192 + 100;
        for _ in 0..STEPS_PER_HALF_LIFE {
            v = fade_cell(v, 100);
        }
        assert!((4090..=4096 + 100).contains(&v), "{v}");
        let mut w = -8000;
        for _ in 0..200 {
            w = fade_cell(w, 0);
        }
        assert_eq!(w, 0);
        assert_eq!(fade_cell(UNKNOWN, 0), UNKNOWN);
        assert_eq!(fade_cell(5, 5), 5);
    }

    #[test]
    fn the_clock_counts_steps_and_ignores_stamps_going_back() {
        let mut c = DecayClock::new(Decay::new(8.0));
        assert_eq!(c.step_of(Some(2.5)).unwrap(), 2);
        assert_eq!(c.step_of(Some(-0.5)).unwrap(), -1);
        assert!(c.step_of(None).is_err());
        assert!(c.step_of(Some(f64::NAN)).is_err());
        assert_eq!(c.advance_to(2), 0);
        assert_eq!(c.advance_to(5), 3);
        assert_eq!(c.advance_to(1), 0);
        assert_eq!(c.advance_to(6), 1);
    }
}
