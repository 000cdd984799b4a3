//! Raw-odometry variants of logs whose poses are corrected: the corrected poses are the
//! truth, and the relative motion between consecutive scans is corrupted the way wheel
//! odometry corrupts it, so a scan matcher can be scored on any building, not only on the
//! one raw log with a benchmark (the Intel Research Lab's).
//!
//! **Motion model.** For each pair of consecutive scans the true motion `(dx, dy, dθ)`, in
//! the first scan's frame, with `d = hypot(dx, dy)`, becomes
//!
//! ```text
//! dx' = scale · dx + N(0, (translation · d)²)
//! dy' = scale · dy + N(0, (translation · d)²)
//! dθ' = rotation_scale · dθ + heading_bias · d + N(0, (rotation · |dθ| + rotation_per_metre · d)²)
//! ```
//!
//! and the odometry is the composition of these motions from the first true pose. The
//! noise ([`OdometryNoise`]) is zero-mean, with standard deviations proportional to the
//! motion (as in the odometry model of Thrun, Burgard and Fox, *Probabilistic Robotics*
//! §5.4); the drift ([`OdometryDrift`]) is systematic: a wheel-radius error (`scale`), an
//! axle-length error (`rotation_scale`) and a heading bias per metre driven (unequal
//! wheels), which bend the trajectory the way real odometry does.
//!
//! **Randomness.** Three Gaussians are drawn per step from one PCG-64 stream of the seed
//! (Box–Muller over 53-bit uniforms, as in [`super::noise`]), whether or not their
//! deviation is zero, so the output depends only on the inputs and the seed.
//!
//! **Relations** ([`relations`]) are the ground truth a trajectory is scored with, in the
//! Freiburg format ([`crate::io::trajectory`]): the true motion between pairs of scans,
//! *local* ones between consecutive key scans (a key scan every `step_distance` metres or
//! `step_rotation` radians of true motion) and *revisits* between key scans far apart
//! along the path (`revisit_gap` metres driven between them) but near in space (within
//! `revisit_radius` and `revisit_heading`), as in the Intel benchmark's file, which holds
//! both kinds.

use rand_core::SeedableRng;
use rand_pcg::Pcg64;

use super::noise::gaussian;
use super::path::unit;
use crate::io::trajectory::Relation;
use crate::scan::between;
use crate::scan::{wrap_angle, Pose2};
use crate::{Error, Result};

/// Zero-mean odometry noise: standard deviations proportional to the motion of each step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryNoise {
    /// Per-axis translation error per metre travelled (0.05: 5 cm per metre), `trans=`.
    pub translation: f64,
    /// Heading error per radian turned, `rot=`.
    pub rotation: f64,
    /// Heading error per metre travelled, radians, `rot_per_m=` (degrees with `deg`).
    pub rotation_per_metre: f64,
}

/// Systematic odometry drift.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryDrift {
    /// Factor on the distance travelled (1.02: the odometry reads 2 % long), `scale=`.
    pub scale: f64,
    /// Factor on the angle turned, `rot_scale=`.
    pub rotation_scale: f64,
    /// Heading added per metre travelled, radians (counter-clockwise positive),
    /// `bias=` (degrees with `deg`).
    pub heading_bias: f64,
}

impl Default for OdometryNoise {
    /// `trans=0.05,rot=0.05,rot_per_m=0.5deg`.
    fn default() -> Self {
        OdometryNoise {
            translation: 0.05,
            rotation: 0.05,
            rotation_per_metre: 0.5f64.to_radians(),
        }
    }
}

impl Default for OdometryDrift {
    /// `scale=1.02,rot_scale=1.01,bias=0.3deg`.
    fn default() -> Self {
        OdometryDrift {
            scale: 1.02,
            rotation_scale: 1.01,
            heading_bias: 0.3f64.to_radians(),
        }
    }
}

/// `key=value` items of a spec, for [`OdometryNoise::parse`] and [`OdometryDrift::parse`].
fn parse_items(
    what: &str,
    spec: &str,
    mut set: impl FnMut(&str, f64, bool) -> std::result::Result<(), String>,
) -> Result<()> {
    for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let failure = |m: String| Error::Config(format!("{what} {spec:?}: {m}"));
        let (key, value) = item
            .split_once('=')
            .ok_or_else(|| failure(format!("{item:?} is not key=value")))?;
        let (value, degrees) = match value.trim().strip_suffix("deg") {
            Some(v) => (v, true),
            None => (value.trim(), false),
        };
        let number = value
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| failure(format!("{key}: {value:?} is not a finite number")))?;
        set(key.trim(), number, degrees).map_err(failure)?;
    }
    Ok(())
}

impl OdometryNoise {
    /// No noise.
    pub fn none() -> Self {
        OdometryNoise {
            translation: 0.0,
            rotation: 0.0,
            rotation_per_metre: 0.0,
        }
    }

    /// Parses `none`, `default` or `key=value` items (`trans`, `rot`, `rot_per_m`) over
    /// the defaults, e.g. `trans=0.1,rot_per_m=2deg`.
    pub fn parse(spec: &str) -> Result<Self> {
        let mut noise = OdometryNoise::default();
        let spec = spec.trim();
        if spec == "none" {
            return Ok(OdometryNoise::none());
        }
        if spec == "default" {
            return Ok(noise);
        }
        parse_items("noise", spec, |key, v, degrees| {
            if v < 0.0 {
                return Err(format!("{key}: {v} must be >= 0"));
            }
            match key {
                "trans" => noise.translation = v,
                "rot" => noise.rotation = v,
                "rot_per_m" => noise.rotation_per_metre = if degrees { v.to_radians() } else { v },
                other => {
                    return Err(format!(
                        "unknown key {other:?}; keys are trans, rot, rot_per_m"
                    ))
                }
            }
            Ok(())
        })?;
        Ok(noise)
    }
}

impl OdometryDrift {
    /// No drift.
    pub fn none() -> Self {
        OdometryDrift {
            scale: 1.0,
            rotation_scale: 1.0,
            heading_bias: 0.0,
        }
    }

    /// Parses `none`, `default` or `key=value` items (`scale`, `rot_scale`, `bias`) over
    /// the defaults, e.g. `scale=0.98,bias=-1deg`.
    pub fn parse(spec: &str) -> Result<Self> {
        let mut drift = OdometryDrift::default();
        let spec = spec.trim();
        if spec == "none" {
            return Ok(OdometryDrift::none());
        }
        if spec == "default" {
            return Ok(drift);
        }
        parse_items("drift", spec, |key, v, degrees| {
            match key {
                "scale" | "rot_scale" if v <= 0.0 => return Err(format!("{key}: {v} must be > 0")),
                "scale" => drift.scale = v,
                "rot_scale" => drift.rotation_scale = v,
                "bias" => drift.heading_bias = if degrees { v.to_radians() } else { v },
                other => {
                    return Err(format!(
                        "unknown key {other:?}; keys are scale, rot_scale, bias"
                    ))
                }
            }
            Ok(())
        })?;
        Ok(drift)
    }
}

/// The odometry of a robot whose true poses are `truth`, corrupted by `noise` and
/// `drift` with the randomness of `seed` (see the module documentation). The first pose
/// is the true one; the same inputs give the same poses.
pub fn perturb(
    truth: &[Pose2],
    noise: &OdometryNoise,
    drift: &OdometryDrift,
    seed: u64,
) -> Vec<Pose2> {
    // A stream of its own: the same seed must not correlate it with the simulator's.
    let mut rng = Pcg64::seed_from_u64(seed ^ 0x4f44_4f4d_4554_5259);
    let mut normal = || gaussian(unit(&mut rng), unit(&mut rng));
    let mut out = Vec::with_capacity(truth.len());
    let Some(first) = truth.first() else {
        return out;
    };
    let mut odometry = *first;
    out.push(odometry);
    for pair in truth.windows(2) {
        let motion = between(&pair[0], &pair[1]);
        let distance = motion.x.hypot(motion.y);
        let (nx, ny, nt) = (normal(), normal(), normal());
        let sigma_t = noise.translation * distance;
        let sigma_r = noise.rotation * motion.theta.abs() + noise.rotation_per_metre * distance;
        let noisy = Pose2::new(
            drift.scale * motion.x + sigma_t * nx,
            drift.scale * motion.y + sigma_t * ny,
            drift.rotation_scale * motion.theta + drift.heading_bias * distance + sigma_r * nt,
        );
        let next = odometry.compose(&noisy);
        odometry = Pose2::new(next.x, next.y, wrap_angle(next.theta));
        out.push(odometry);
    }
    out
}

/// Which pairs of scans [`relations`] relates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelationSpec {
    /// A new key scan after this much true travel since the last one, metres.
    pub step_distance: f64,
    /// ... or this much turning, radians.
    pub step_rotation: f64,
    /// Revisits: key scans at most this far apart in space, metres ...
    pub revisit_radius: f64,
    /// ... and this far apart in heading, radians (so that their scans overlap) ...
    pub revisit_heading: f64,
    /// ... with at least this much travel between them along the path, metres.
    pub revisit_gap: f64,
}

impl Default for RelationSpec {
    /// Key scans every 0.5 m or 30°; revisits within 1 m and 45° after 10 m of travel.
    fn default() -> Self {
        RelationSpec {
            step_distance: 0.5,
            step_rotation: 30f64.to_radians(),
            revisit_radius: 1.0,
            revisit_heading: 45f64.to_radians(),
            revisit_gap: 10.0,
        }
    }
}

/// What [`relations`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct Relations {
    /// Local relations first (in path order), then revisits (by first scan).
    pub relations: Vec<Relation>,
    /// How many of `relations` are local.
    pub local: usize,
    /// How many are revisits.
    pub revisits: usize,
}

/// The ground-truth relations of a trajectory `truth` at `times` (same length): local
/// ones between consecutive key scans, and for each key scan the nearest later key scan
/// it revisits, if any (see [`RelationSpec`]).
pub fn relations(times: &[f64], truth: &[Pose2], spec: &RelationSpec) -> Relations {
    let n = times.len().min(truth.len());
    // Key scans and the path length at each.
    let mut keys: Vec<(usize, f64)> = Vec::new();
    let mut travelled = 0.0;
    for i in 0..n {
        if i > 0 {
            travelled += (truth[i].x - truth[i - 1].x).hypot(truth[i].y - truth[i - 1].y);
        }
        let is_key = match keys.last() {
            None => true,
            Some(&(k, at)) => {
                let turned = wrap_angle(truth[i].theta - truth[k].theta).abs();
                travelled - at >= spec.step_distance || turned >= spec.step_rotation
            }
        };
        if is_key {
            keys.push((i, travelled));
        }
    }
    let relation = |a: usize, b: usize| Relation {
        t1: times[a],
        t2: times[b],
        motion: between(&truth[a], &truth[b]),
        line: 0,
    };
    let mut out: Vec<Relation> = keys.windows(2).map(|w| relation(w[0].0, w[1].0)).collect();
    let local = out.len();
    for (k, &(a, at_a)) in keys.iter().enumerate() {
        let partner = keys[k + 1..]
            .iter()
            .filter(|&&(_, at_b)| at_b - at_a >= spec.revisit_gap)
            .map(|&(b, _)| (b, (truth[b].x - truth[a].x).hypot(truth[b].y - truth[a].y)))
            .filter(|&(b, d)| {
                d <= spec.revisit_radius
                    && wrap_angle(truth[b].theta - truth[a].theta).abs() <= spec.revisit_heading
            })
            // The nearest; the earliest among equals.
            .min_by(|x, y| x.1.total_cmp(&y.1).then(x.0.cmp(&y.0)));
        if let Some((b, _)) = partner {
            out.push(relation(a, b));
        }
    }
    let revisits = out.len() - local;
    Relations {
        relations: out,
        local,
        revisits,
    }
}

/// The scan times to use in a perturbed log and its truth: the log's own, rounded to
/// the microsecond the log is written with, when every scan has one and they strictly
/// increase; otherwise `None` (corrected CARMEN logs often repeat or reset their times).
pub fn usable_times(times: &[Option<f64>]) -> Option<Vec<f64>> {
    let rounded: Vec<f64> = times
        .iter()
        .map(|t| t.filter(|t| t.is_finite()).map(|t| (t * 1e6).round() / 1e6))
        .collect::<Option<_>>()?;
    rounded.windows(2).all(|w| w[0] < w[1]).then_some(rounded)
}

/// Synthetic times for `n` scans that have no usable ones: scan `i` at `i / 10` seconds
/// (a 10 Hz laser), unique and strictly increasing.
pub fn synthetic_times(n: usize) -> Vec<f64> {
    (0..n).map(|i| i as f64 / 10.0).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square_path() -> Vec<Pose2> {
        // Twice round a 4 m square, a pose every 0.1 m, turning on the spot at corners.
        let mut poses = Vec::new();
        let mut pose = Pose2::default();
        for _ in 0..2 {
            for _ in 0..4 {
                for _ in 0..40 {
                    poses.push(pose);
                    pose = pose.compose(&Pose2::new(0.1, 0.0, 0.0));
                }
                for _ in 0..3 {
                    poses.push(pose);
                    pose = pose.compose(&Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_6));
                }
            }
        }
        poses
    }

    #[test]
    fn deterministic_for_a_seed() {
        let truth = square_path();
        let (noise, drift) = (OdometryNoise::default(), OdometryDrift::default());
        let a = perturb(&truth, &noise, &drift, 7);
        assert_eq!(a, perturb(&truth, &noise, &drift, 7));
        assert_ne!(a, perturb(&truth, &noise, &drift, 8));
        assert_eq!(a.len(), truth.len());
        assert_eq!(a[0], truth[0]);
        // Corrupted: the end is off by more than a few centimetres.
        let end = (a.last().unwrap().x - truth.last().unwrap().x)
            .hypot(a.last().unwrap().y - truth.last().unwrap().y);
        assert!(end > 0.05, "{end}");
    }

    #[test]
    fn without_noise_or_drift_the_odometry_is_the_truth() {
        let truth = square_path();
        let same = perturb(&truth, &OdometryNoise::none(), &OdometryDrift::none(), 1);
        for (a, b) in same.iter().zip(&truth) {
            assert!((a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9);
            assert!(wrap_angle(a.theta - b.theta).abs() < 1e-9);
        }
    }

    #[test]
    fn drift_alone_is_systematic() {
        // A straight 10 m drive with scale 1.1 ends at 11 m; a heading bias of 1°/m
        // turns the odometry by 10°.
        let truth: Vec<Pose2> = (0..=100)
            .map(|i| Pose2::new(i as f64 * 0.1, 0.0, 0.0))
            .collect();
        let mut drift = OdometryDrift::none();
        drift.scale = 1.1;
        let long = perturb(&truth, &OdometryNoise::none(), &drift, 3);
        assert!((long[100].x - 11.0).abs() < 1e-9);
        let mut drift = OdometryDrift::none();
        drift.heading_bias = 1f64.to_radians();
        let bent = perturb(&truth, &OdometryNoise::none(), &drift, 3);
        assert!((bent[100].theta.to_degrees() - 10.0).abs() < 1e-9);
        assert!(bent[100].y > 0.5);
    }

    #[test]
    fn relations_are_local_and_revisits() {
        let truth = square_path();
        let times = synthetic_times(truth.len());
        let found = relations(&times, &truth, &RelationSpec::default());
        assert_eq!(found.local + found.revisits, found.relations.len());
        // Locals chain key scans in time order.
        assert!(found.relations[..found.local]
            .windows(2)
            .all(|w| w[0].t2 == w[1].t1));
        // The second lap revisits the first: 16 m of travel later, the same place.
        assert!(found.revisits >= 20, "{}", found.revisits);
        for r in &found.relations[found.local..] {
            assert!(r.t2 - r.t1 > 10.0);
            assert!(r.motion.x.hypot(r.motion.y) <= 1.0);
        }
        // Each relation is the true motion between its scans.
        let r = found.relations[0];
        let (a, b) = (
            (r.t1 * 10.0).round() as usize,
            (r.t2 * 10.0).round() as usize,
        );
        assert_eq!(r.motion, between(&truth[a], &truth[b]));
    }

    #[test]
    fn times_must_strictly_increase() {
        assert_eq!(
            usable_times(&[Some(1.0), Some(2.0000004)]),
            Some(vec![1.0, 2.0])
        );
        assert_eq!(usable_times(&[Some(1.0), Some(1.0)]), None);
        assert_eq!(usable_times(&[Some(1.0), None]), None);
        assert_eq!(usable_times(&[Some(2.0), Some(1.0)]), None);
        assert_eq!(usable_times(&[Some(1.0), Some(1.0000001)]), None);
        assert_eq!(synthetic_times(3), vec![0.0, 0.1, 0.2]);
    }

    #[test]
    fn specs_parse() {
        let n = OdometryNoise::parse("trans=0.1,rot_per_m=2deg").unwrap();
        assert_eq!(n.translation, 0.1);
        assert_eq!(n.rotation, OdometryNoise::default().rotation);
        assert!((n.rotation_per_metre - 2f64.to_radians()).abs() < 1e-15);
        assert_eq!(OdometryNoise::parse("none").unwrap(), OdometryNoise::none());
        let d = OdometryDrift::parse("scale=0.98,bias=-1deg").unwrap();
        assert_eq!(d.scale, 0.98);
        assert!((d.heading_bias + 1f64.to_radians()).abs() < 1e-15);
        for bad in ["trans=-1", "trans=x", "speed=1", "trans"] {
            assert!(OdometryNoise::parse(bad).is_err(), "{bad}");
        }
        for bad in ["scale=0", "rot_scale=-1", "bias=nan"] {
            assert!(OdometryDrift::parse(bad).is_err(), "{bad}");
        }
    }
}
