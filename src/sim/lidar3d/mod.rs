//! A multi-ring (3-D) lidar in the simulator: the sensor ([`Lidar3d`], with the presets
//! `os0-64`, `os1-128` and `vlp16`), how a robot carries it ([`Mount3d`]), the simulation of
//! a drive through a [`World3d`] into [`Cloud`]s ([`simulate_clouds`]), and the files that
//! carry them to the command line ([`files`]: one PCD per cloud and a TUM pose file).
//!
//! **The sensor.** A spinning lidar fires `rings` beams stacked at fixed elevations, in
//! `columns` evenly spaced azimuths per revolution, starting along the sensor's +x and
//! turning counter-clockwise. A beam's true reading is the exact distance to the first
//! surface ([`World3d::cast_ray`]); returns beyond the max range or nearer than the min
//! range are left out of the cloud, as drivers leave them out, so clouds are unorganized.
//! A cloud is taken at one instant (no motion distortion during the revolution).
//!
//! **Noise**, per beam and deterministic for a seed, with the 2-D simulator's rules
//! ([`crate::sim::noise`]): five uniforms are drawn for every beam whether or not they are
//! used, then dropout (the return is missing), outlier (a uniform range within the
//! sensor's range), and Gaussian range noise of σ = `range_noise + range_noise_rel · r`
//! along the beam. Each cloud draws from its own stream, seeded from the seed and the
//! cloud's index, so clouds can be simulated in parallel and still give the same bits.
//! Specular reflection is not simulated for 3-D lidars.
//!
//! **The robot** drives the planar path of [`crate::sim::path`] (waypoints or a seeded
//! wander, at the path's rate: one cloud per scan time). Its base stands on the floor under
//! it, tilted so that its z axis is the floor's normal there (on a ramp the robot pitches
//! or rolls with the slope), and carries the sensor `height` metres up its own z axis with
//! an optional fixed roll and pitch. The wander keeps its clearance from everything that
//! stands 5 cm to 2 m above the local floor ([`super::truth3d::drive_world`]), so it
//! drives up ramps, round low boxes and never under a table.

pub mod files;

use super::noise::{gaussian, NoiseSpec};
use super::path::{poses, unit, PathKind, PathSpec};
use super::score::classes_of_raster;
use super::truth3d::drive_world;
use super::world::{VectorWorld, World};
use super::world3d::World3d;
use crate::cell::Classify;
use crate::cloud::{Cloud, CloudModel};
use crate::io::map_server::ClassGrid;
use crate::scan::Pose2;
use crate::transform::Transform3;
use crate::{BackendChoice, Mapper, MapperConfig};
use crate::{Error, Result};
use rand_core::SeedableRng;
use rand_pcg::Pcg64;
use rayon::prelude::*;
use serde::Deserialize;
use std::path::Path;

/// A multi-ring spinning lidar.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct Lidar3d {
    /// The preset's or description's name.
    pub name: String,
    /// Each ring's elevation above the sensor's x-y plane, radians, lowest first.
    pub elevations: Vec<f64>,
    /// Azimuth steps per revolution.
    pub columns: usize,
    /// Returns beyond this range (metres) are left out.
    pub max_range: f64,
    /// Returns nearer than this (metres) are left out.
    pub min_range: f64,
    /// Standard deviation of additive Gaussian range noise, metres.
    pub range_noise: f64,
    /// Extra standard deviation proportional to the range (a fraction of it).
    pub range_noise_rel: f64,
    /// Probability that a return is missing.
    pub dropout: f64,
    /// Probability that a beam returns a uniform random range within the sensor's range.
    pub outlier: f64,
}

/// The presets [`Lidar3d::preset`] knows.
pub const PRESETS: [&str; 3] = ["os0-64", "os1-128", "vlp16"];

/// The most rings a lidar may have.
pub const MAX_RINGS: usize = 4096;

/// The most beams a revolution may have: 2^22, 16 times an OS1-128's.
pub const MAX_BEAMS: usize = 1 << 22;

/// The most points one simulation may hold in memory (12 bytes each): 2^28, 3 GiB.
pub const MAX_POINTS: u64 = 1 << 28;

impl Lidar3d {
    /// A lidar whose `rings` are spread evenly from `lowest_deg` to `highest_deg`, both
    /// included; noise-free, returns from 0.3 m.
    pub fn even(
        name: &str,
        rings: usize,
        lowest_deg: f64,
        highest_deg: f64,
        columns: usize,
        max_range: f64,
    ) -> Lidar3d {
        let elevations = (0..rings)
            .map(|r| {
                let f = if rings > 1 {
                    r as f64 / (rings - 1) as f64
                } else {
                    0.5
                };
                (lowest_deg + (highest_deg - lowest_deg) * f).to_radians()
            })
            .collect();
        Lidar3d::with_elevations(name, elevations, columns, max_range)
    }

    /// A lidar with rings at the given elevations (radians); noise-free, returns from
    /// 0.3 m.
    pub fn with_elevations(
        name: &str,
        elevations: Vec<f64>,
        columns: usize,
        max_range: f64,
    ) -> Lidar3d {
        Lidar3d {
            name: name.to_string(),
            elevations,
            columns,
            max_range,
            min_range: 0.3,
            range_noise: 0.0,
            range_noise_rel: 0.0,
            dropout: 0.0,
            outlier: 0.0,
        }
    }

    /// A named preset, noise-free: `os0-64` (Ouster OS0-64: 64 rings over ±45°, 1024
    /// columns, 50 m), `os1-128` (Ouster OS1-128: 128 rings over ±22.5°, 2048 columns,
    /// 100 m), `vlp16` (Velodyne VLP-16: 16 rings over ±15°, 1800 columns, 100 m).
    pub fn preset(name: &str) -> Option<Lidar3d> {
        Some(match name {
            "os0-64" => Lidar3d::even(name, 64, -45.0, 45.0, 1024, 50.0),
            "os1-128" => Lidar3d::even(name, 128, -22.5, 22.5, 2048, 100.0),
            "vlp16" => Lidar3d::even(name, 16, -15.0, 15.0, 1800, 100.0),
            _ => return None,
        })
    }

    /// A preset name, or a description `.toml` file (see `worlds/README.md`, "3-D
    /// lidars"); errors name the file and field.
    pub fn from_spec(spec: &str) -> Result<Lidar3d> {
        if let Some(l) = Lidar3d::preset(spec) {
            return Ok(l);
        }
        let path = Path::new(spec);
        if path.extension().is_none_or(|e| e != "toml") {
            return Err(Error::Config(format!(
                "3-D lidar {spec:?}: give a preset ({}) or a description .toml",
                PRESETS.join(", ")
            )));
        }
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Lidar3d::from_toml_str(&text, &stem).map_err(|message| Error::Input {
            path: path.to_path_buf(),
            message,
        })
    }

    /// Parses a lidar description:
    ///
    /// ```toml
    /// name = "my-lidar"              # default: the file name
    /// rings = 32                     # with fov_deg: evenly spread, both ends included
    /// fov_deg = [-16.0, 15.0]
    /// # elevations_deg = [-15, -13, ...]   # or every ring's elevation
    /// columns = 1024
    /// max_range = 120.0
    /// min_range = 0.3                # default 0.3
    /// ```
    pub fn from_toml_str(text: &str, default_name: &str) -> std::result::Result<Lidar3d, String> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct LidarFile {
            name: Option<String>,
            rings: Option<usize>,
            fov_deg: Option<[f64; 2]>,
            elevations_deg: Option<Vec<f64>>,
            columns: usize,
            max_range: f64,
            min_range: Option<f64>,
        }
        let f: LidarFile = toml::from_str(text).map_err(|e| e.to_string())?;
        let name = f.name.unwrap_or_else(|| default_name.to_string());
        if let Some(n) = f.rings.filter(|&n| n == 0 || n > MAX_RINGS) {
            return Err(format!("rings = {n}: needs 1 to {MAX_RINGS} rings"));
        }
        let mut l = match (f.rings, f.fov_deg, f.elevations_deg) {
            (Some(rings), Some([lo, hi]), None) => {
                Lidar3d::even(&name, rings, lo, hi, f.columns, f.max_range)
            }
            (None, None, Some(e)) => Lidar3d::with_elevations(
                &name,
                e.iter().map(|d| d.to_radians()).collect(),
                f.columns,
                f.max_range,
            ),
            _ => {
                return Err(
                    "give either rings and fov_deg = [lowest, highest], or elevations_deg".into(),
                )
            }
        };
        if let Some(m) = f.min_range {
            l.min_range = m;
        }
        l.validate().map_err(|e| match e {
            Error::Config(m) => m,
            other => other.to_string(),
        })?;
        Ok(l)
    }

    /// This lidar with the range effects of `noise` (`gauss`, `gauss_rel`, `dropout`,
    /// `outlier`); a spec with specular reflection is refused.
    pub fn with_noise(mut self, noise: &NoiseSpec) -> Result<Lidar3d> {
        if noise.specular.is_some() {
            return Err(Error::Config(
                "noise: specular reflection is not simulated for 3-D lidars; use gauss, gauss_rel, dropout and outlier".into(),
            ));
        }
        self.range_noise = noise.gauss;
        self.range_noise_rel = noise.gauss_rel;
        self.dropout = noise.dropout;
        self.outlier = noise.outlier;
        Ok(self)
    }

    /// Checks rings, columns, ranges and noise.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(format!("3-D lidar {:?}: {m}", self.name)));
        if self.elevations.is_empty() || self.elevations.len() > MAX_RINGS {
            return bad(format!(
                "needs 1 to {MAX_RINGS} rings, got {}",
                self.elevations.len()
            ));
        }
        if let Some(e) = self
            .elevations
            .iter()
            .find(|e| !(e.is_finite() && e.abs() <= std::f64::consts::FRAC_PI_2))
        {
            return bad(format!(
                "ring elevation {}° is not within ±90°",
                e.to_degrees()
            ));
        }
        if !(1..=1 << 16).contains(&self.columns) {
            return bad(format!("needs 1 to 65536 columns, got {}", self.columns));
        }
        if self.beams() > MAX_BEAMS {
            return bad(format!(
                "{} rings x {} columns are {} beams a revolution, more than {MAX_BEAMS}",
                self.elevations.len(),
                self.columns,
                self.beams()
            ));
        }
        if !(self.max_range.is_finite()
            && self.max_range > 0.0
            && self.min_range.is_finite()
            && self.min_range >= 0.0
            && self.min_range < self.max_range)
        {
            return bad(format!(
                "needs 0 <= min range < max range (metres), got {} and {}",
                self.min_range, self.max_range
            ));
        }
        let p = |v: f64| (0.0..=1.0).contains(&v);
        let s = |v: f64| v.is_finite() && v >= 0.0;
        if !(s(self.range_noise) && s(self.range_noise_rel) && p(self.dropout) && p(self.outlier)) {
            return bad(
                "range noise must be >= 0 and dropout and outlier probabilities in [0, 1]".into(),
            );
        }
        Ok(())
    }

    /// Beams per revolution.
    pub fn beams(&self) -> usize {
        self.elevations.len() * self.columns
    }

    /// The unit direction of beam (`ring`, `column`) in the sensor frame.
    pub fn direction(&self, ring: usize, column: usize) -> [f64; 3] {
        let az = column as f64 / self.columns as f64 * std::f64::consts::TAU;
        direction(self.elevations[ring], az)
    }
}

/// The unit vector at elevation `el` and azimuth `az` (radians) in the sensor frame.
fn direction(el: f64, az: f64) -> [f64; 3] {
    let (se, ce) = el.sin_cos();
    let (sa, ca) = az.sin_cos();
    [ce * ca, ce * sa, se]
}

/// How the robot carries the lidar.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct Mount3d {
    /// The sensor's height above the floor, along the base's z axis, metres.
    pub height: f64,
    /// A fixed roll of the sensor on the base, radians.
    pub roll: f64,
    /// A fixed pitch of the sensor on the base, radians (positive: nose down, as a
    /// rotation about the base's y axis).
    pub pitch: f64,
}

impl Default for Mount3d {
    /// 0.5 m up, level.
    fn default() -> Self {
        Mount3d {
            height: 0.5,
            roll: 0.0,
            pitch: 0.0,
        }
    }
}

impl Mount3d {
    /// Level, `height` metres up.
    pub fn at_height(height: f64) -> Mount3d {
        Mount3d {
            height,
            ..Mount3d::default()
        }
    }

    /// The sensor's pose on the base (base ← sensor).
    pub fn transform(&self) -> Transform3 {
        Transform3 {
            translation: [0.0, 0.0, self.height],
            rotation: Transform3::quaternion_rpy(self.roll, self.pitch, 0.0),
        }
    }

    /// Checks the height and the angles.
    pub fn validate(&self) -> Result<()> {
        let ok = self.height.is_finite()
            && self.height > 0.0
            && self.roll.is_finite()
            && self.pitch.is_finite();
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!(
                "lidar mount: needs a positive height and finite roll and pitch, got {} m, {}°, {}°",
                self.height,
                self.roll.to_degrees(),
                self.pitch.to_degrees()
            )))
        }
    }
}

/// The robot base's 6-DoF pose at planar pose `p`: on the floor under it, heading `p.theta`,
/// tilted so that its z axis is the floor's normal there. Flat floor gives a pure yaw.
pub fn base_pose(world: &World3d, p: &Pose2) -> Transform3 {
    let at = super::geom::Vec2::new(p.x, p.y);
    let z = world.floor.height_at(at);
    let g = world.floor.slope_at(at);
    let yaw = Transform3::from_pose2(p);
    let rotation = if g.x == 0.0 && g.y == 0.0 {
        yaw.rotation
    } else {
        // The rotation taking +z to the normal n = (-gx, -gy, 1) / |.|: about z × n by
        // the angle between them.
        let len = (g.x * g.x + g.y * g.y + 1.0).sqrt();
        let n = [-g.x / len, -g.y / len, 1.0 / len];
        let axis_len = (n[0] * n[0] + n[1] * n[1]).sqrt();
        let angle = n[2].clamp(-1.0, 1.0).acos();
        let (s, c) = (angle / 2.0).sin_cos();
        let tilt = Transform3 {
            translation: [0.0; 3],
            rotation: [-n[1] / axis_len * s, n[0] / axis_len * s, 0.0, c],
        };
        tilt.compose(&yaw).rotation
    };
    Transform3 {
        translation: [p.x, p.y, z],
        rotation,
    }
}

/// What happened to the beams of a simulation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct CloudSimStats {
    /// Clouds simulated.
    pub clouds: u64,
    /// Beams fired.
    pub beams: u64,
    /// Points in the clouds (returns kept).
    pub points: u64,
    /// Beams with no point in the cloud: nothing within the max range, a dropout, or a
    /// noisy range beyond the max range.
    pub no_returns: u64,
    /// Returns nearer than the min range, left out.
    pub too_near: u64,
    /// Returns the noise dropped.
    pub dropouts: u64,
    /// Beams the noise replaced with a random range.
    pub outliers: u64,
}

impl CloudSimStats {
    fn add(&mut self, o: &CloudSimStats) {
        self.clouds += o.clouds;
        self.beams += o.beams;
        self.points += o.points;
        self.no_returns += o.no_returns;
        self.too_near += o.too_near;
        self.dropouts += o.dropouts;
        self.outliers += o.outliers;
    }
}

/// A simulated drive: the clouds and what the robot's base did.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudLog {
    /// One cloud per scan time: the sensor's pose in the world (world ← sensor), points in
    /// the sensor frame, the time from the start of the path. `band_frame` is `None`, as
    /// for clouds read back from a pose file: heights are measured in the world frame
    /// (set it to the matching [`CloudLog::bases`] entry for a band that rides on the
    /// robot's base, as nav2's does).
    pub clouds: Vec<Cloud>,
    /// The robot base's pose at each cloud (on the floor, tilted with it).
    pub bases: Vec<Transform3>,
    /// What happened to the beams.
    pub stats: CloudSimStats,
    /// Comment lines describing the run, for the pose file's header (without `#`).
    pub header: Vec<String>,
}

/// The seed of cloud `index`'s noise stream.
fn cloud_seed(seed: u64, index: usize) -> u64 {
    // Distinct from the wander's stream (see `sim::path`) and from each other cloud's.
    (seed ^ 0x4c49_4441_5233_4400).wrapping_add((index as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// Simulates the robot carrying `lidar` on `mount` along `path` through `world`.
/// Deterministic for a `seed` (the wander's and the noise's).
pub fn simulate_clouds(
    world: &World3d,
    lidar: &Lidar3d,
    mount: &Mount3d,
    path: &PathSpec,
    seed: u64,
) -> Result<CloudLog> {
    lidar.validate()?;
    mount.validate()?;
    let mut path = path.clone();
    if let PathKind::Wander(w) = &mut path.kind {
        w.start = w.start.or(world.start);
    }
    // Only a wander looks at the world; waypoints are driven as given.
    let drive = match &path.kind {
        PathKind::Wander(_) => {
            // Coarser for a world too large for 2^24 cells at the drive resolution.
            let e = world.extent();
            let area = (e.max.x - e.min.x) * (e.max.y - e.min.y);
            let res = DRIVE_RESOLUTION.max((area / (1u64 << 24) as f64).sqrt());
            drive_world(world, res)?
        }
        PathKind::Waypoints { .. } => World::Vector(VectorWorld::default()),
    };
    let timed = poses(&drive, &path, seed)?;
    let points = timed.len() as u64 * lidar.beams() as u64;
    if points > MAX_POINTS {
        return Err(Error::Config(format!(
            "{} clouds of {} beams are {points} points, more than the {MAX_POINTS} one simulation may hold; give fewer scans (--scans) or a smaller lidar",
            timed.len(),
            lidar.beams()
        )));
    }
    let mount_tf = mount.transform();
    // The sensor frame's beam directions, computed once.
    let dirs: Vec<[f64; 3]> = (0..lidar.columns)
        .flat_map(|c| (0..lidar.elevations.len()).map(move |r| (r, c)))
        .map(|(r, c)| lidar.direction(r, c))
        .collect();
    let results: Vec<(Cloud, Transform3, CloudSimStats)> = timed
        .par_iter()
        .enumerate()
        .map(|(index, tp)| {
            let base = base_pose(world, &tp.pose);
            let pose = base.compose(&mount_tf);
            let mut rng = Pcg64::seed_from_u64(cloud_seed(seed, index));
            let mut st = CloudSimStats {
                clouds: 1,
                ..Default::default()
            };
            let mut points = Vec::with_capacity(dirs.len());
            let caster = world.caster(pose.translation);
            for local in &dirs {
                let d = unit3(pose.rotate(*local));
                let truth = caster.cast(d, lidar.max_range).map(|h| h.dist);
                // Always five draws per beam, as in the 2-D simulator.
                let u: [f64; 5] = std::array::from_fn(|_| unit(&mut rng));
                st.beams += 1;
                let r = if u[0] < lidar.dropout {
                    if truth.is_some() {
                        st.dropouts += 1;
                    }
                    None
                } else if u[1] < lidar.outlier {
                    st.outliers += 1;
                    Some(lidar.min_range + u[2] * (lidar.max_range - lidar.min_range))
                } else {
                    truth.map(|r| {
                        let sigma = lidar.range_noise + lidar.range_noise_rel * r;
                        (r + sigma * gaussian(u[3], u[4])).max(0.0)
                    })
                };
                match r {
                    Some(r) if r < lidar.min_range => st.too_near += 1,
                    Some(r) if r <= lidar.max_range => {
                        st.points += 1;
                        points.push([
                            (r * local[0]) as f32,
                            (r * local[1]) as f32,
                            (r * local[2]) as f32,
                        ]);
                    }
                    _ => st.no_returns += 1,
                }
            }
            let cloud = Cloud {
                pose,
                band_frame: None,
                points,
                time: Some(tp.t),
            };
            (cloud, base, st)
        })
        .collect();
    let mut stats = CloudSimStats::default();
    let mut clouds = Vec::with_capacity(results.len());
    let mut bases = Vec::with_capacity(results.len());
    for (c, b, s) in results {
        stats.add(&s);
        clouds.push(c);
        bases.push(b);
    }
    Ok(CloudLog {
        clouds,
        bases,
        stats,
        header: vec![
            format!(
                "conegrid simulate: world {:?}, 3-D lidar {}, seed {seed}",
                world.name, lidar.name
            ),
            format!(
                "lidar {} rings x {} columns, range {} to {} m, mount {} m up, roll {}°, pitch {}°",
                lidar.elevations.len(),
                lidar.columns,
                lidar.min_range,
                lidar.max_range,
                mount.height,
                mount.roll.to_degrees(),
                mount.pitch.to_degrees()
            ),
            format!(
                "noise gauss={},gauss_rel={},dropout={},outlier={}",
                lidar.range_noise, lidar.range_noise_rel, lidar.dropout, lidar.outlier
            ),
            "poses: world <- sensor".into(),
        ],
    })
}

/// Maps `clouds` in-process on the CPU path with `model` at `resolution` and classifies the
/// map as `conegrid map` writes its PGM (occupied at p >= 0.5): the grid
/// [`crate::sim::score::score_grids`] scores against a truth.
pub fn map_clouds(clouds: &[Cloud], model: CloudModel, resolution: f64) -> Result<ClassGrid> {
    let mut config = MapperConfig::for_clouds(model);
    config.resolution = resolution;
    config.backend = BackendChoice::Cpu;
    let mut mapper = Mapper::new(config)?;
    mapper.insert_clouds(clouds).map_err(|e| e.error)?;
    let raster = mapper.map()?.to_raster();
    Ok(classes_of_raster(&raster, resolution, &Classify::default()))
}

/// Cell size of the map the robot plans its wander in, metres (coarser for a world of more
/// than 2^24 such cells).
pub const DRIVE_RESOLUTION: f64 = 0.05;

/// `v` scaled to unit length (a rotated unit vector, renormalized so that ray distances
/// are metres to the last bit a rotation can disturb).
fn unit3(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_have_the_advertised_geometry() {
        let os0 = Lidar3d::preset("os0-64").unwrap();
        assert_eq!(
            (os0.elevations.len(), os0.columns, os0.max_range),
            (64, 1024, 50.0)
        );
        assert!((os0.elevations[0].to_degrees() + 45.0).abs() < 1e-12);
        assert!((os0.elevations[63].to_degrees() - 45.0).abs() < 1e-12);
        let vlp = Lidar3d::preset("vlp16").unwrap();
        // 2° apart.
        assert!(((vlp.elevations[1] - vlp.elevations[0]).to_degrees() - 2.0).abs() < 1e-12);
        let os1 = Lidar3d::preset("os1-128").unwrap();
        assert_eq!(os1.beams(), 128 * 2048);
        for p in PRESETS {
            Lidar3d::preset(p).unwrap().validate().unwrap();
        }
        let e = Lidar3d::from_spec("hdl64").unwrap_err().to_string();
        assert!(e.contains("os0-64, os1-128, vlp16"), "{e}");
    }

    #[test]
    fn a_description_lists_rings_or_spreads_them() {
        let l = Lidar3d::from_toml_str(
            "elevations_deg = [-10, 0, 10]\ncolumns = 4\nmax_range = 20\n",
            "x",
        )
        .unwrap();
        assert_eq!(l.name, "x");
        assert_eq!(
            l.direction(1, 1).map(|v| (v * 1e12).round() / 1e12),
            [0.0, 1.0, 0.0]
        );
        let e =
            Lidar3d::from_toml_str("rings = 4\ncolumns = 4\nmax_range = 20\n", "x").unwrap_err();
        assert!(e.contains("fov_deg"), "{e}");
        let e = Lidar3d::from_toml_str(
            "rings = 4\nfov_deg = [-10, 10]\ncolumns = 0\nmax_range = 20\n",
            "x",
        )
        .unwrap_err();
        assert!(e.contains("columns"), "{e}");
        // Counts from a file are checked before anything is allocated for them.
        let e = Lidar3d::from_toml_str(
            "rings = 1000000000\nfov_deg = [-10, 10]\ncolumns = 4\nmax_range = 20\n",
            "x",
        )
        .unwrap_err();
        assert!(e.contains("rings = 1000000000"), "{e}");
        let e = Lidar3d::even("big", 128, -10.0, 10.0, 65536, 20.0)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("beams a revolution"), "{e}");
    }

    #[test]
    fn the_base_tilts_with_the_ramp() {
        let w = World3d::from_toml_str(
            "[[ramp]]\nmin = [0, -2]\nmax = [10, 2]\nrise = \"+x\"\nfrom = 0\nto = 1\n[[box]]\nmin = [20, 20]\nmax = [21, 21]\n",
            "r",
        )
        .unwrap();
        let b = base_pose(&w, &Pose2::new(5.0, 0.0, 0.0));
        assert!((b.translation[2] - 0.5).abs() < 1e-12);
        // Heading +x up a 1-in-10 slope: the base's x axis rises 0.1 per metre.
        let x = b.rotate([1.0, 0.0, 0.0]);
        assert!((x[2] / x[0] - 0.1).abs() < 1e-12, "{x:?}");
        let z = b.rotate([0.0, 0.0, 1.0]);
        assert!(
            (z[0] + 0.1 / 1.01f64.sqrt()).abs() < 1e-12 && z[1].abs() < 1e-15,
            "{z:?}"
        );
        // Off the ramp: a pure yaw.
        let flat = base_pose(&w, &Pose2::new(15.0, 0.0, 1.0));
        assert_eq!(flat, Transform3::from_pose2(&Pose2::new(15.0, 0.0, 1.0)));
    }
}
