//! The simulator proper: drive the path, cast every beam of every sensor against the
//! world, add noise, and hand the scans to the log writers of [`crate::io`].
//!
//! Beam geometry follows conegrid's quantizer exactly: a sensor's pose is the robot pose
//! composed with the sensor's mount; a fan beam `i` leaves the sensor's origin at
//! `start + i·increment` from its heading; a ring beam leaves its own mount (composed
//! with the sensor pose) along that mount's heading. A fan whose count comes from the log
//! (the `lidar` preset) is simulated as a 180° fan, `round(180° / increment) + 1` beams,
//! which is also what CARMEN's reader assumes for FLASER lines.
//!
//! True readings are exact ([`crate::sim::world`]): a ray's first hit, a cone's nearest
//! surface point in its window. Then [`crate::sim::noise`] applies.

use super::geom::{reflect, Cone, Hit, Vec2};
use super::noise::{gaussian, NoiseSpec};
use super::path::{poses, unit, PathSpec};
use super::world::World;
use crate::io::{write_log, LogFormat, LogRecord};
use crate::scan::Pose2;
use crate::sensor::{BeamLayout, BeamShape, Robot, Sensor};
use crate::{Error, Result};
use rand_core::SeedableRng;
use rand_pcg::Pcg64;

/// Where one beam starts and which way it points, in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamGeom {
    pub origin: Vec2,
    /// Radians from +x.
    pub angle: f64,
}

/// How many beams a sensor has: its mounts, its fan count, or a 180° fan when the count
/// comes from the log.
pub fn beam_count(sensor: &Sensor) -> usize {
    match &sensor.layout {
        BeamLayout::Mounts(m) => m.len(),
        BeamLayout::Fan { count: Some(n), .. } => *n,
        BeamLayout::Fan { increment, .. } => {
            (std::f64::consts::PI / increment.abs()).round() as usize + 1
        }
    }
}

/// Every beam of `sensor` when the robot base is at `pose`; `n` beams for a fan.
pub fn beam_geometry(sensor: &Sensor, pose: &Pose2, n: usize) -> Vec<BeamGeom> {
    let sensor_pose = pose.compose(&sensor.mount);
    match &sensor.layout {
        BeamLayout::Fan {
            start, increment, ..
        } => (0..n)
            .map(|i| BeamGeom {
                origin: Vec2::new(sensor_pose.x, sensor_pose.y),
                angle: sensor_pose.theta + start + i as f64 * increment,
            })
            .collect(),
        BeamLayout::Mounts(m) => m
            .iter()
            .map(|local| {
                let o = sensor_pose.compose(local);
                BeamGeom {
                    origin: Vec2::new(o.x, o.y),
                    angle: o.theta,
                }
            })
            .collect(),
    }
}

/// One simulated scan. Ranges are metres; `f64::INFINITY` is a no-return.
#[derive(Clone, Debug, PartialEq)]
pub struct SimScan {
    pub t: f64,
    /// The robot base pose.
    pub pose: Pose2,
    /// Index of the sensor in the robot.
    pub sensor: usize,
    /// What the sensor reported (noise included).
    pub ranges: Vec<f64>,
    /// The exact, noise-free reading of each beam.
    pub truth: Vec<f64>,
}

/// What happened to the beams.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct SimStats {
    pub scans: u64,
    pub beams: u64,
    /// Beams whose written reading is a return.
    pub returns: u64,
    /// Beams whose written reading is a no-return.
    pub no_returns: u64,
    pub dropouts: u64,
    pub outliers: u64,
    /// Echoes whose first surface was beyond the critical angle.
    pub specular: u64,
    /// Of those, echoes that came back after reflections (longer than the truth).
    pub multipath: u64,
}

/// A simulated log.
#[derive(Clone, Debug, PartialEq)]
pub struct SimLog {
    pub scans: Vec<SimScan>,
    /// The robot's sensor names, in index order.
    pub sensor_names: Vec<String>,
    pub stats: SimStats,
    /// Comment lines for the log's header (without `#`).
    pub header: Vec<String>,
}

/// Resolution of the cone sampling used only when a cone's nearest echo is specular.
const SUB_BEAM_STEP_DEG: f64 = 0.25;

/// The echo of a pulse leaving `origin` along `dir`: the path length to the first surface
/// met within the critical angle, after at most `bounces` mirror reflections.
fn trace_echo(
    world: &World,
    origin: Vec2,
    dir: Vec2,
    max: f64,
    critical: f64,
    bounces: u32,
) -> Option<f64> {
    let (mut p, mut d, mut travelled) = (origin, dir, 0.0);
    for k in 0..=bounces {
        let hit = world.cast_ray(p, d, max - travelled)?;
        travelled += hit.dist;
        let normal = world.smooth_normal(&hit);
        let incidence = normal.dot(-d).clamp(-1.0, 1.0).abs().acos();
        if incidence <= critical {
            return Some(travelled);
        }
        if k == bounces {
            return None;
        }
        d = reflect(d, normal);
        // Step off the surface so the next cast does not meet it again at t = 0.
        p = hit.point + hit.normal * 1e-7 + d * 1e-7;
    }
    None
}

/// The exact reading of one beam and, with specular reflection, the echo.
fn read_beam(
    world: &World,
    sensor: &Sensor,
    b: &BeamGeom,
    noise: &NoiseSpec,
    stats: &mut SimStats,
) -> (f64, f64) {
    let dir = Vec2::from_angle(b.angle);
    let max = sensor.max_range;
    let hit: Option<Hit> = match &sensor.shape {
        BeamShape::Ray => world.cast_ray(b.origin, dir, max),
        BeamShape::Cone { width, .. } => {
            world.nearest_in_cone(&Cone::new(b.origin, b.angle, width / 2.0), max)
        }
    };
    let truth = hit.map_or(f64::INFINITY, |h| h.dist);
    let (Some(critical), Some(h)) = (noise.specular, hit) else {
        return (truth, truth);
    };
    let smooth = Hit {
        normal: world.smooth_normal(&h),
        ..h
    };
    if smooth.incidence(b.origin) <= critical {
        return (truth, truth);
    }
    stats.specular += 1;
    let echo = match &sensor.shape {
        BeamShape::Ray => trace_echo(world, b.origin, dir, max, critical, noise.bounces),
        BeamShape::Cone { width, .. } => {
            let k = (width.to_degrees() / SUB_BEAM_STEP_DEG).ceil().max(1.0) as usize;
            (0..k)
                .filter_map(|i| {
                    let a = b.angle - width / 2.0 + (i as f64 + 0.5) * width / k as f64;
                    trace_echo(
                        world,
                        b.origin,
                        Vec2::from_angle(a),
                        max,
                        critical,
                        noise.bounces,
                    )
                })
                .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.min(r))))
        }
    };
    if echo.is_some_and(|e| e > truth + 1e-9) {
        stats.multipath += 1;
    }
    (truth, echo.unwrap_or(f64::INFINITY))
}

/// Simulates `robot` driving `path` through `world`. Deterministic for a `seed`.
pub fn simulate(
    world: &World,
    robot: &Robot,
    path: &PathSpec,
    noise: &NoiseSpec,
    seed: u64,
) -> Result<SimLog> {
    robot.validate()?;
    for s in &robot.sensors {
        if let BeamLayout::Fan {
            increment,
            count: None,
            ..
        } = &s.layout
        {
            // The beam count comes from a 180° fan at this increment.
            if increment.abs() < 1e-4 {
                return Err(Error::Config(format!(
                    "sensor {:?}: a fan without a count needs an increment of at least 0.006°, got {}°",
                    s.name,
                    increment.to_degrees()
                )));
            }
        }
    }
    let timed = poses(world, path, seed)?;
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut stats = SimStats::default();
    let mut scans = Vec::with_capacity(timed.len() * robot.sensors.len());
    for tp in &timed {
        for (si, sensor) in robot.sensors.iter().enumerate() {
            let beams = beam_geometry(sensor, &tp.pose, beam_count(sensor));
            let mut ranges = Vec::with_capacity(beams.len());
            let mut truths = Vec::with_capacity(beams.len());
            for b in &beams {
                let (truth, echo) = read_beam(world, sensor, b, noise, &mut stats);
                // Always five draws per beam: see the noise module.
                let u: [f64; 5] = std::array::from_fn(|_| unit(&mut rng));
                let mut r = echo;
                if u[0] < noise.dropout {
                    stats.dropouts += 1;
                    r = f64::INFINITY;
                } else if u[1] < noise.outlier {
                    stats.outliers += 1;
                    r = sensor.min_range + u[2] * (sensor.max_range - sensor.min_range);
                } else if r.is_finite() {
                    let sigma = noise.gauss + noise.gauss_rel * r;
                    r = (r + sigma * gaussian(u[3], u[4])).max(0.0);
                }
                if r.is_finite() && r < sensor.max_range {
                    stats.returns += 1;
                } else {
                    stats.no_returns += 1;
                }
                stats.beams += 1;
                ranges.push(r);
                truths.push(truth);
            }
            stats.scans += 1;
            scans.push(SimScan {
                t: tp.t,
                pose: tp.pose,
                sensor: si,
                ranges,
                truth: truths,
            });
        }
    }
    Ok(SimLog {
        scans,
        sensor_names: robot.sensors.iter().map(|s| s.name.clone()).collect(),
        stats,
        header: vec![
            format!("conegrid simulate: world {:?}, seed {seed}", world.name()),
            format!("noise {}", noise.describe()),
        ],
    })
}

/// The log as text in `format` ([`crate::io::write_log`]). CARMEN needs one ray sensor
/// whose beams start at −90° and step by the increment CARMEN guesses from the beam count.
pub fn render(log: &SimLog, robot: &Robot, format: LogFormat) -> Result<String> {
    let records = log.scans.iter().map(|s| LogRecord {
        t: s.t,
        pose: s.pose,
        sensor: &log.sensor_names[s.sensor],
        ranges: &s.ranges,
    });
    write_log(format, robot, &log.header, records)
}
