//! Where the robot drives: waypoints read from a file, or a wander through free space
//! generated from a seed, turned into timestamped poses at the scan rate.
//!
//! Motion model: the robot turns in place at each waypoint until it faces the next one
//! (at `turn_rate`), then drives straight to it at `speed`, heading along the leg. A scan
//! is taken every `1 / rate` seconds of that motion, turning included, so a sonar ring
//! also sees the world while the robot rotates.
//!
//! Path files:
//!
//! ```toml
//! # office.path.toml
//! speed = 0.3          # m/s (default 0.3)
//! rate = 5.0           # scans per second (default 5)
//! turn_rate_deg = 90   # in-place turning, degrees per second (default 90)
//! closed = true        # drive back to the first point at the end (default false)
//! laps = 1             # how many times to drive the whole path (default 1)
//! points = [[1.0, 1.0], [8.0, 1.0], [8.0, 5.0]]
//! ```
//!
//! or, for a wander, a `[wander]` table instead of `points`:
//!
//! ```toml
//! [wander]
//! clearance = 0.4      # metres kept from every obstacle (default 0.4)
//! start = [1.0, 1.0]   # default: the world's `start`, else a random free point
//! scans = 600          # how long to wander (default 600 scans)
//! ```
//!
//! A plain-text path (any other extension) is one `x y` pair per line, `#` comments, and
//! optional `speed V`, `rate HZ`, `turn_rate_deg D`, `closed` and `laps N` lines.
//!
//! **Wander** (deterministic for a seed): from the start, each leg goes to a random free
//! point that is reachable in a straight line while keeping the clearance: 24 candidate
//! points are drawn uniformly over the world's extent, those farther than the clearance
//! from every obstacle and reachable are kept, and one of those at least half as far as
//! the farthest is picked at random, which sends the robot across rooms rather than
//! round in circles. A leg is reachable when the clearance holds at every sample along it,
//! samples a quarter of the clearance apart; since clearance changes by at most the
//! distance moved, the whole leg then keeps at least 7/8 of it.

use super::geom::Vec2;
use super::world::World;
use crate::scan::wrap_angle;
use crate::scan::Pose2;
use crate::{Error, Result};
use rand_core::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::Deserialize;
use std::path::Path;

/// Speeds and the scan rate.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct Motion {
    /// Metres per second.
    pub speed: f64,
    /// Scans per second.
    pub rate: f64,
    /// In-place turning speed, radians per second.
    pub turn_rate: f64,
}

impl Default for Motion {
    fn default() -> Self {
        Motion {
            speed: 0.3,
            rate: 5.0,
            turn_rate: 90f64.to_radians(),
        }
    }
}

/// A wander through free space.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct Wander {
    /// Metres kept from every obstacle.
    pub clearance: f64,
    /// Where to start; `None`: the world's start, else a random free point.
    pub start: Option<Vec2>,
    /// Scans to take.
    pub scans: usize,
}

impl Default for Wander {
    fn default() -> Self {
        Wander {
            clearance: 0.4,
            start: None,
            scans: 600,
        }
    }
}

/// How the robot moves.
#[derive(Clone, Debug, PartialEq)]
pub enum PathKind {
    /// Drive through these points in order.
    Waypoints {
        /// The points, metres.
        points: Vec<Vec2>,
        /// Drive back to the first point at the end.
        closed: bool,
        /// How many times to drive the whole path.
        laps: usize,
    },
    /// Drive to random reachable free points, deterministically for a seed.
    Wander(Wander),
}

/// A path: how it moves, and at what speed and scan rate.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct PathSpec {
    /// Waypoints or a wander.
    pub kind: PathKind,
    /// Speed, turn rate and scan rate.
    pub motion: Motion,
    /// Stop after this many scans; `None`: when the path ends (a wander after its `scans`).
    pub max_scans: Option<usize>,
}

impl PathSpec {
    /// A wander with default settings.
    pub fn wander() -> PathSpec {
        PathSpec {
            kind: PathKind::Wander(Wander::default()),
            motion: Motion::default(),
            max_scans: None,
        }
    }

    /// Waypoints with default motion.
    pub fn waypoints(points: Vec<Vec2>) -> PathSpec {
        PathSpec {
            kind: PathKind::Waypoints {
                points,
                closed: false,
                laps: 1,
            },
            motion: Motion::default(),
            max_scans: None,
        }
    }

    /// `wander` or a path file (`.toml` or a text list).
    pub fn from_spec(spec: &str) -> Result<PathSpec> {
        if spec == "wander" {
            return Ok(PathSpec::wander());
        }
        let path = Path::new(spec);
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let parsed = if path.extension().is_some_and(|e| e == "toml") {
            PathSpec::from_toml_str(&text)
        } else {
            PathSpec::from_text(&text)
        };
        parsed.map_err(|message| Error::Input {
            path: path.to_path_buf(),
            message,
        })
    }

    /// Parses a TOML path file.
    pub fn from_toml_str(text: &str) -> std::result::Result<PathSpec, String> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct WanderFile {
            clearance: Option<f64>,
            start: Option<[f64; 2]>,
            scans: Option<usize>,
        }
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct PathFile {
            speed: Option<f64>,
            rate: Option<f64>,
            turn_rate_deg: Option<f64>,
            #[serde(default)]
            closed: bool,
            laps: Option<usize>,
            points: Option<Vec<[f64; 2]>>,
            wander: Option<WanderFile>,
        }
        let f: PathFile = toml::from_str(text).map_err(|e| e.to_string())?;
        let mut motion = Motion::default();
        if let Some(v) = f.speed {
            motion.speed = v;
        }
        if let Some(v) = f.rate {
            motion.rate = v;
        }
        if let Some(v) = f.turn_rate_deg {
            motion.turn_rate = v.to_radians();
        }
        let kind = match (f.points, f.wander) {
            (Some(p), None) => PathKind::Waypoints {
                points: p.iter().map(|q| Vec2::new(q[0], q[1])).collect(),
                closed: f.closed,
                laps: f.laps.unwrap_or(1),
            },
            (None, Some(w)) => {
                let d = Wander::default();
                PathKind::Wander(Wander {
                    clearance: w.clearance.unwrap_or(d.clearance),
                    start: w.start.map(|s| Vec2::new(s[0], s[1])),
                    scans: w.scans.unwrap_or(d.scans),
                })
            }
            _ => return Err("give either `points = [[x, y], ...]` or a `[wander]` table".into()),
        };
        let spec = PathSpec {
            kind,
            motion,
            max_scans: None,
        };
        spec.validate()?;
        Ok(spec)
    }

    /// Parses a text path: `x y` lines and `speed`, `rate`, `turn_rate_deg`, `closed`,
    /// `laps` lines.
    pub fn from_text(text: &str) -> std::result::Result<PathSpec, String> {
        let mut motion = Motion::default();
        let mut points = Vec::new();
        let mut closed = false;
        let mut laps = 1;
        for (n, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split_whitespace().collect();
            let num = |s: &str| -> std::result::Result<f64, String> {
                s.parse::<f64>()
                    .map_err(|_| format!("line {}: {s:?} is not a number", n + 1))
            };
            match fields.as_slice() {
                ["speed", v] => motion.speed = num(v)?,
                ["rate", v] => motion.rate = num(v)?,
                ["turn_rate_deg", v] => motion.turn_rate = num(v)?.to_radians(),
                ["closed"] => closed = true,
                ["laps", v] => {
                    laps = v.parse().map_err(|_| format!("line {}: laps {v:?} is not a count", n + 1))?
                }
                [x, y] => points.push(Vec2::new(num(x)?, num(y)?)),
                _ => {
                    return Err(format!(
                        "line {}: expected `x y`, `speed V`, `rate HZ`, `turn_rate_deg D`, `closed` or `laps N`, got {line:?}",
                        n + 1
                    ))
                }
            }
        }
        let spec = PathSpec {
            kind: PathKind::Waypoints {
                points,
                closed,
                laps,
            },
            motion,
            max_scans: None,
        };
        spec.validate()?;
        Ok(spec)
    }

    /// Checks speeds, rate and points.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let m = &self.motion;
        for (name, v) in [
            ("speed", m.speed),
            ("rate", m.rate),
            ("turn_rate_deg", m.turn_rate),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number, got {v}"));
            }
        }
        match &self.kind {
            PathKind::Waypoints { points, laps, .. } => {
                if points.is_empty() {
                    return Err("the path has no points".into());
                }
                if let Some(p) = points
                    .iter()
                    .find(|p| !(p.x.is_finite() && p.y.is_finite()))
                {
                    return Err(format!("point {p:?} is not finite"));
                }
                if *laps == 0 {
                    return Err("laps must be at least 1".into());
                }
            }
            PathKind::Wander(w) => {
                if !(w.clearance.is_finite() && w.clearance > 0.0) {
                    return Err(format!(
                        "wander clearance must be positive, got {}",
                        w.clearance
                    ));
                }
                if w.scans == 0 {
                    return Err("wander scans must be at least 1".into());
                }
                if w.scans > MAX_SCAN_TIMES && self.max_scans.is_none() {
                    return Err(format!(
                        "wander scans {} is more than {MAX_SCAN_TIMES}",
                        w.scans
                    ));
                }
            }
        }
        Ok(())
    }
}

/// The most scan times one simulation may have: the whole log is held in memory before
/// it is written, about 3 KB per lidar scan. A scan count, a wander's `scans` and laps ×
/// the path's length are checked against it before anything is allocated.
pub const MAX_SCAN_TIMES: usize = 1_000_000;

/// The most waypoints the laps of a path may expand to (laps × points).
const MAX_EXPANDED_POINTS: u64 = 10_000_000;

/// One scan's time and robot pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedPose {
    /// Seconds from the start of the path.
    pub t: f64,
    /// The robot base's pose in the world.
    pub pose: Pose2,
}

/// Samples the motion through `points` every `1 / rate` seconds, at most `limit` scans.
fn sample(points: &[Vec2], motion: &Motion, limit: usize) -> Vec<TimedPose> {
    // Pieces of constant motion: (duration, start pose, linear or angular velocity).
    enum Piece {
        Turn { from: f64, delta: f64 },
        Drive { from: Vec2, to: Vec2, heading: f64 },
    }
    let mut pieces = Vec::new();
    let mut heading = match points.windows(2).find(|w| (w[1] - w[0]).norm() > 0.0) {
        Some(w) => (w[1] - w[0]).angle(),
        None => 0.0,
    };
    for w in points.windows(2) {
        let d = w[1] - w[0];
        if d.norm() == 0.0 {
            continue;
        }
        let want = d.angle();
        let delta = wrap_angle(want - heading);
        if delta != 0.0 {
            pieces.push(Piece::Turn {
                from: heading,
                delta,
            });
        }
        pieces.push(Piece::Drive {
            from: w[0],
            to: w[1],
            heading: want,
        });
        heading = want;
    }
    let duration = |p: &Piece| match p {
        Piece::Turn { delta, .. } => delta.abs() / motion.turn_rate,
        Piece::Drive { from, to, .. } => (*to - *from).norm() / motion.speed,
    };
    let total: f64 = pieces.iter().map(duration).sum();
    let n = ((total * motion.rate).floor() as usize + 1).min(limit);
    let mut out = Vec::with_capacity(n);
    let mut k = 0;
    let mut start = 0.0;
    let mut piece = 0;
    let first = points.first().copied().unwrap_or_default();
    while out.len() < n {
        let t = k as f64 / motion.rate;
        while piece < pieces.len() && start + duration(&pieces[piece]) < t {
            start += duration(&pieces[piece]);
            piece += 1;
        }
        let pose = match pieces.get(piece) {
            None => {
                let last = points.last().copied().unwrap_or(first);
                Pose2::new(last.x, last.y, heading)
            }
            Some(p) => {
                let f = ((t - start) / duration(p)).clamp(0.0, 1.0);
                match p {
                    Piece::Turn { from, delta } => {
                        // The position of a turn is where the previous leg ended.
                        let at = pieces[..piece]
                            .iter()
                            .rev()
                            .find_map(|q| match q {
                                Piece::Drive { to, .. } => Some(*to),
                                _ => None,
                            })
                            .unwrap_or(first);
                        Pose2::new(at.x, at.y, wrap_angle(from + delta * f))
                    }
                    Piece::Drive { from, to, heading } => {
                        let p = *from + (*to - *from) * f;
                        Pose2::new(p.x, p.y, *heading)
                    }
                }
            }
        };
        out.push(TimedPose { t, pose });
        k += 1;
    }
    out
}

/// A uniform double in [0, 1) from the top 53 bits, so the stream does not depend on any
/// distribution code outside this crate.
pub(crate) fn unit(rng: &mut Pcg64) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The path's poses. A wander draws from its own stream of `seed`, independent of the
/// noise stream.
pub fn poses(world: &World, path: &PathSpec, seed: u64) -> Result<Vec<TimedPose>> {
    path.validate().map_err(Error::Config)?;
    if let Some(n) = path.max_scans.filter(|&n| n > MAX_SCAN_TIMES) {
        return Err(Error::Config(format!(
            "{n} scans is more than the {MAX_SCAN_TIMES} one simulation may have"
        )));
    }
    let limit = path.max_scans.unwrap_or(usize::MAX);
    match &path.kind {
        PathKind::Waypoints {
            points,
            closed,
            laps,
        } => {
            let laps = laps_needed(points, *closed, *laps, &path.motion, path.max_scans)?;
            let mut all = Vec::new();
            for _ in 0..laps {
                all.extend_from_slice(points);
                if *closed {
                    all.push(points[0]);
                }
            }
            // Drop consecutive duplicates (a closed path's lap joints).
            all.dedup();
            Ok(sample(&all, &path.motion, limit))
        }
        PathKind::Wander(w) => {
            let scans = path.max_scans.unwrap_or(w.scans);
            let points = wander_points(world, w, &path.motion, scans, seed)?;
            Ok(sample(&points, &path.motion, scans))
        }
    }
}

/// How many of `laps` laps the sampling can reach, bounded before any lap is expanded
/// into memory (a path file's `laps 1000000000` used to be expanded in full before
/// a scan count limited anything).
///
/// A lap lasts at least its driving time (its turns only add), so with `max_scans` the
/// laps after `max_scans / (lap driving time × rate) + 2` are never sampled, and leaving
/// them out changes no pose. Without `max_scans` every lap is sampled, and the scan times
/// that makes (at least laps × driving time × rate) must stay within [`MAX_SCAN_TIMES`].
fn laps_needed(
    points: &[Vec2],
    closed: bool,
    laps: usize,
    motion: &Motion,
    max_scans: Option<usize>,
) -> Result<usize> {
    let mut length: f64 = points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    if closed {
        length += (points[0] - points[points.len() - 1]).norm();
    }
    let scans_per_lap = length / motion.speed * motion.rate;
    let needed = match max_scans {
        Some(n) if scans_per_lap > 0.0 => {
            let reach = (n as f64 / scans_per_lap).floor() + 2.0;
            if reach < laps as f64 {
                reach as usize
            } else {
                laps
            }
        }
        Some(_) => laps.min(2),
        None => {
            let at_least = laps as f64 * scans_per_lap;
            if at_least > MAX_SCAN_TIMES as f64 {
                return Err(Error::Config(format!(
                    "the path's {laps} laps make at least {at_least:.0} scans, more than the {MAX_SCAN_TIMES} one simulation may have; give fewer laps or --scans"
                )));
            }
            laps
        }
    };
    let expanded = needed as u64 * (points.len() as u64 + u64::from(closed));
    if expanded > MAX_EXPANDED_POINTS {
        return Err(Error::Config(format!(
            "{needed} laps of {} points are more than {MAX_EXPANDED_POINTS} waypoints; give fewer laps or --scans",
            points.len()
        )));
    }
    Ok(needed)
}

/// Whether the robot can drive straight from `a` to `b` keeping `clearance`.
fn reachable(world: &World, a: Vec2, b: Vec2, clearance: f64) -> bool {
    let len = (b - a).norm();
    let steps = (len / (clearance / 4.0)).ceil().max(1.0) as usize;
    (0..=steps).all(|k| world.clearance(a + (b - a) * (k as f64 / steps as f64)) >= clearance)
}

fn wander_points(
    world: &World,
    w: &Wander,
    motion: &Motion,
    scans: usize,
    seed: u64,
) -> Result<Vec<Vec2>> {
    // A different stream from the noise's: the same seed must not correlate the two.
    let mut rng = Pcg64::seed_from_u64(seed ^ 0x5741_4e44_4552_0001);
    let ext = world.extent();
    let draw = |rng: &mut Pcg64| {
        Vec2::new(
            ext.min.x + unit(rng) * (ext.max.x - ext.min.x),
            ext.min.y + unit(rng) * (ext.max.y - ext.min.y),
        )
    };
    let start = match w.start.or(world.start()) {
        Some(s) => {
            if world.clearance(s) < w.clearance {
                return Err(Error::Config(format!(
                    "wander start ({}, {}) is closer than the clearance {} m to an obstacle",
                    s.x, s.y, w.clearance
                )));
            }
            s
        }
        None => (0..100_000)
            .map(|_| draw(&mut rng))
            .find(|&p| world.clearance(p) >= w.clearance)
            .ok_or_else(|| {
                Error::Config(format!(
                    "wander: found no free point with {} m clearance in world {:?}",
                    w.clearance,
                    world.name()
                ))
            })?,
    };
    let mut points = vec![start];
    // Enough driving for the scans wanted: distance ≈ scans / rate × speed, plus turns.
    let mut time = 0.0;
    let need = scans as f64 / motion.rate;
    let mut heading = 0.0;
    while time < need {
        let here = *points.last().unwrap_or(&start);
        let mut options = Vec::new();
        for _round in 0..20 {
            for _ in 0..24 {
                let q = draw(&mut rng);
                if (q - here).norm() > w.clearance
                    && world.clearance(q) >= w.clearance
                    && reachable(world, here, q, w.clearance)
                {
                    options.push(q);
                }
            }
            if !options.is_empty() {
                break;
            }
        }
        if options.is_empty() {
            return Err(Error::Config(format!(
                "wander: the robot at ({:.2}, {:.2}) found nowhere to go with {} m clearance",
                here.x, here.y, w.clearance
            )));
        }
        let far = options
            .iter()
            .map(|q| (*q - here).norm())
            .fold(0.0, f64::max);
        options.retain(|q| (*q - here).norm() >= far / 2.0);
        let pick =
            options[((unit(&mut rng) * options.len() as f64) as usize).min(options.len() - 1)];
        let d = pick - here;
        time += d.norm() / motion.speed + wrap_angle(d.angle() - heading).abs() / motion.turn_rate;
        heading = d.angle();
        points.push(pick);
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_is_sampled_at_the_rate() {
        let p = sample(
            &[Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0)],
            &Motion::default(),
            usize::MAX,
        );
        // 1 m at 0.3 m/s is 3.33 s: scans at 0, 0.2, ..., 3.2 s.
        assert_eq!(p.len(), 17);
        assert!((p[5].pose.x - 0.3).abs() < 1e-12);
        assert_eq!(p[5].pose.theta, 0.0);
    }

    #[test]
    fn turns_in_place_between_legs() {
        let m = Motion::default();
        let p = sample(
            &[
                Vec2::new(0.0, 0.0),
                Vec2::new(0.3, 0.0),
                Vec2::new(0.3, 1.0),
            ],
            &m,
            usize::MAX,
        );
        // After 1 s of driving, 1 s of turning 90° at 90°/s.
        let mid = p.iter().find(|q| (q.t - 1.4).abs() < 1e-9).unwrap();
        assert!((mid.pose.x - 0.3).abs() < 1e-12 && mid.pose.y == 0.0);
        assert!(
            (mid.pose.theta - 36f64.to_radians()).abs() < 1e-9,
            "{mid:?}"
        );
    }

    #[test]
    fn text_and_toml_paths() {
        let t =
            PathSpec::from_text("# a path\nspeed 0.5\nrate 10\n0 0\n1 0 # east\nclosed\n").unwrap();
        assert_eq!(t.motion.speed, 0.5);
        assert!(matches!(t.kind, PathKind::Waypoints { closed: true, .. }));
        assert!(PathSpec::from_text("0 0\n1 x\n")
            .unwrap_err()
            .contains("line 2"));
        let w = PathSpec::from_toml_str("[wander]\nclearance = 0.3\nscans = 10\n").unwrap();
        assert!(matches!(w.kind, PathKind::Wander(Wander { scans: 10, .. })));
        assert!(PathSpec::from_toml_str("speed = -1\npoints = [[0, 0]]\n")
            .unwrap_err()
            .contains("speed"));
    }
}
