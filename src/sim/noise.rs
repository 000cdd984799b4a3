//! Measurement noise, all optional and deterministic for a seed.
//!
//! A spec is a comma-separated list of presets and `key=value` settings, applied left to
//! right, so `sonar,outlier=0` is the sonar preset without outliers:
//!
//! | key | meaning | unit |
//! | --- | --- | --- |
//! | `gauss` | standard deviation of additive Gaussian range noise | metres |
//! | `gauss_rel` | extra standard deviation proportional to the range | fraction of the range |
//! | `dropout` | probability that a beam returns nothing (written as a no-return) | probability |
//! | `outlier` | probability that a beam returns a uniform random range in [min, max) | probability |
//! | `specular` | critical incidence angle: echoes from surfaces met more obliquely are lost or bounce on (see below) | `40deg`, `0.7rad`, or degrees |
//! | `bounces` | how many mirror reflections an echo may take (default 2) | count |
//!
//! Presets: `none`; `lidar` = `gauss=0.01,dropout=0.005,outlier=0.002`; `sonar` =
//! `gauss=0.01,gauss_rel=0.01,dropout=0.02,outlier=0.02,specular=30deg`; `ir` =
//! `gauss=0.005,gauss_rel=0.02,dropout=0.01,outlier=0.01`.
//!
//! **Specular reflection** (the multiple-reflection error of seeds 000/004). The incidence
//! angle of an echo is the angle between the surface normal and the line from the echo
//! point back to the sensor. Beyond the critical angle a smooth surface mirrors the pulse
//! away instead of back: the pulse goes on in the mirrored direction, and if it then meets
//! a surface within the critical angle, that surface reflects it back along the same path
//! and the sensor measures the whole path length (longer than the true range: an echo
//! "from behind the wall", which clears free space through the wall). If no such surface
//! is met within `bounces` reflections and the max range, the echo is lost (no return).
//! For a cone, the exact nearest point is used when its incidence is within the critical
//! angle (always the case when the wall's perpendicular foot is inside the cone, where
//! the incidence is 0); otherwise the cone is sampled as sub-beams every 0.25° and the
//! shortest echo path over them is the reading.
//!
//! **Order and streams.** For every beam, five 64-bit numbers are drawn from one PCG-64
//! stream seeded with the seed, whether or not each effect applies, so changing one rate
//! never reshuffles the others' randomness. Then: the echo (specular), dropout, outlier,
//! Gaussian noise (returns only; clamped at 0). Uniforms use the top 53 bits and Gaussians
//! the Box–Muller transform, both written out here, so a log depends on the PCG algorithm
//! only, not on a distribution library's version.

use crate::{Error, Result};

/// The noise settings.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[non_exhaustive]
pub struct NoiseSpec {
    /// Standard deviation of additive Gaussian range noise, metres.
    pub gauss: f64,
    /// Extra standard deviation proportional to the range (a fraction of it).
    pub gauss_rel: f64,
    /// Probability that a beam returns nothing (written as a no-return).
    pub dropout: f64,
    /// Probability that a beam returns a uniform random range in the sensor's range.
    pub outlier: f64,
    /// Critical incidence angle in radians.
    pub specular: Option<f64>,
    /// How many mirror reflections a specular echo may take before it is lost.
    pub bounces: u32,
}

/// Default number of mirror reflections an echo may take.
pub const DEFAULT_BOUNCES: u32 = 2;

impl NoiseSpec {
    /// No noise at all.
    pub fn none() -> NoiseSpec {
        NoiseSpec {
            bounces: DEFAULT_BOUNCES,
            ..Default::default()
        }
    }

    /// A named preset (`none`, `lidar`, `sonar`, `ir`).
    pub fn preset(name: &str) -> Option<NoiseSpec> {
        let text = match name {
            "none" => "",
            "lidar" => "gauss=0.01,dropout=0.005,outlier=0.002",
            "sonar" => "gauss=0.01,gauss_rel=0.01,dropout=0.02,outlier=0.02,specular=30deg",
            "ir" => "gauss=0.005,gauss_rel=0.02,dropout=0.01,outlier=0.01",
            _ => return None,
        };
        let mut n = NoiseSpec::none();
        for item in text.split(',').filter(|s| !s.is_empty()) {
            n.set(item).ok()?;
        }
        Some(n)
    }

    /// Parses a spec such as `sonar,outlier=0` or `gauss=0.01,specular=40deg`.
    pub fn parse(spec: &str) -> Result<NoiseSpec> {
        let mut n = NoiseSpec::none();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            if let Some(p) = NoiseSpec::preset(item) {
                n = p;
                continue;
            }
            n.set(item)
                .map_err(|m| Error::Config(format!("noise spec {spec:?}: {m}")))?;
        }
        Ok(n)
    }

    fn set(&mut self, item: &str) -> std::result::Result<(), String> {
        let (key, value) = item.split_once('=').ok_or_else(|| {
            format!("{item:?} is neither a preset (none, lidar, sonar, ir) nor key=value")
        })?;
        let (key, value) = (key.trim(), value.trim());
        let number = |v: &str| -> std::result::Result<f64, String> {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{key}: {v:?} is not a finite number"))
        };
        let probability = |v: &str| -> std::result::Result<f64, String> {
            let p = number(v)?;
            if (0.0..=1.0).contains(&p) {
                Ok(p)
            } else {
                Err(format!("{key}: {p} is not a probability in [0, 1]"))
            }
        };
        let non_negative = |v: &str| -> std::result::Result<f64, String> {
            let x = number(v)?;
            if x >= 0.0 {
                Ok(x)
            } else {
                Err(format!("{key}: {x} must be >= 0"))
            }
        };
        match key {
            "gauss" => self.gauss = non_negative(value)?,
            "gauss_rel" => self.gauss_rel = non_negative(value)?,
            "dropout" => self.dropout = probability(value)?,
            "outlier" => self.outlier = probability(value)?,
            "bounces" => {
                self.bounces = value
                    .parse()
                    .map_err(|_| format!("bounces: {value:?} is not a count"))?
            }
            "specular" => {
                if value == "off" || value == "none" {
                    self.specular = None;
                    return Ok(());
                }
                let rad = if let Some(d) = value.strip_suffix("deg") {
                    number(d)?.to_radians()
                } else if let Some(r) = value.strip_suffix("rad") {
                    number(r)?
                } else {
                    number(value)?.to_radians()
                };
                if !(rad > 0.0 && rad < std::f64::consts::FRAC_PI_2) {
                    return Err(format!(
                        "specular: the critical angle must be between 0° and 90°, got {}°",
                        rad.to_degrees()
                    ));
                }
                self.specular = Some(rad);
            }
            other => {
                return Err(format!(
                    "unknown key {other:?}; keys are gauss, gauss_rel, dropout, outlier, specular, bounces"
                ))
            }
        }
        Ok(())
    }

    /// The spec as text that [`NoiseSpec::parse`] reads back to the same values.
    pub fn describe(&self) -> String {
        let mut parts = vec![
            format!("gauss={}", self.gauss),
            format!("gauss_rel={}", self.gauss_rel),
            format!("dropout={}", self.dropout),
            format!("outlier={}", self.outlier),
        ];
        match self.specular {
            Some(a) => parts.push(format!("specular={}rad,bounces={}", a, self.bounces)),
            None => parts.push("specular=off".into()),
        }
        parts.join(",")
    }
}

/// A standard normal from two uniforms by Box–Muller; `u1` in [0, 1) is flipped to (0, 1].
pub(crate) fn gaussian(u1: f64, u2: f64) -> f64 {
    (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_and_overrides() {
        let n = NoiseSpec::parse("sonar,outlier=0").unwrap();
        assert_eq!(n.outlier, 0.0);
        assert_eq!(n.dropout, 0.02);
        assert!((n.specular.unwrap() - 30f64.to_radians()).abs() < 1e-12);
        let n = NoiseSpec::parse("gauss=0.02,specular=0.5rad").unwrap();
        assert_eq!(n.specular, Some(0.5));
        assert_eq!(NoiseSpec::parse(&n.describe()).unwrap(), n);
        for bad in [
            "gauss=-1",
            "dropout=2",
            "specular=95deg",
            "wobble=1",
            "loud",
        ] {
            let e = NoiseSpec::parse(bad).unwrap_err().to_string();
            assert!(e.contains("noise spec"), "{bad}: {e}");
        }
    }
}
