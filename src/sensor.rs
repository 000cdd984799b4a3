//! Sensor geometry: where each beam starts on the robot, which way it points, how wide it
//! is and how far it reaches. A [`Robot`] has one or more [`Sensor`]s; presets cover the
//! seeds' robots and a TOML file describes any other.

use crate::error::{Error, Result};
use crate::model::{Fusion, OccupancyModel};
use crate::scan::Pose2;
use serde::Deserialize;
use std::path::Path;

/// The shape of a beam.
#[derive(Clone, Debug, PartialEq)]
pub enum BeamShape {
    /// A thin lidar ray: the cells it crosses are free, the end cell occupied.
    Ray,
    /// A sonar or IR cone (Tab. 3 of
    /// "Concurrent mapping and localization based on potential fields").
    Cone {
        /// Full opening angle β in radians; cells within ±β/2 of the axis are in the cone.
        width: f64,
        /// Half-width of the occupied range band in metres: cells whose range is within
        /// `reading ± band` are occupied, cells closer are free. `None` means one cell.
        band: Option<f64>,
        /// How evidence falls off with the angle from the axis.
        weighting: AngularWeighting,
        /// Range in metres beyond which a return's arc holds less occupied evidence: a
        /// reading of length `r > arc_range` gives its arc `arc_range / r` of the full
        /// evidence. The echo came from one place on the arc, and a long arc spreads it
        /// over proportionally more cells (\[P0\]'s model, after Elfes). `None`: full
        /// evidence at every range.
        arc_range: Option<f64>,
        /// The same for the free sector: a reading of length `r > free_range` gives the
        /// cells it saw through `free_range / r` of the full free evidence (long echoes
        /// are the ones most often multipath). `None`: full evidence at every range.
        free_range: Option<f64>,
    },
}

/// Angular weighting of a cone's evidence, quantized to [`WEIGHT_BINS`] integer weights.
#[derive(Clone, Debug, PartialEq)]
pub enum AngularWeighting {
    /// Every cell of the cone gets full evidence.
    None,
    /// Linear fall-off from 1 on the axis to 0 at the edge (Fig. 7 of the TurtleBot 3
    /// mapping report).
    Falloff,
    /// A directional diagram P(θ) ("Occupancy grids building by sonar and mobile robot"):
    /// samples evenly spaced from the axis (θ = 0)
    /// to the edge (θ = β/2), each in [0, 1], interpolated linearly.
    Table(Vec<f64>),
}

/// Number of angular bins of a cone's weighting table.
pub const WEIGHT_BINS: usize = 32;

impl AngularWeighting {
    /// The weight of each angular bin in Q8 (256 = 1), from the axis outwards.
    pub fn bins(&self) -> [i32; WEIGHT_BINS] {
        let mut out = [crate::fixed::WEIGHT_ONE; WEIGHT_BINS];
        for (i, w) in out.iter_mut().enumerate() {
            // Bin centre as a fraction of the half-width.
            let f = (i as f64 + 0.5) / WEIGHT_BINS as f64;
            let v = match self {
                AngularWeighting::None => 1.0,
                AngularWeighting::Falloff => 1.0 - f,
                AngularWeighting::Table(t) => {
                    let pos = f * (t.len() - 1) as f64;
                    let k = (pos.floor() as usize).min(t.len() - 2);
                    let frac = pos - k as f64;
                    t[k] * (1.0 - frac) + t[k + 1] * frac
                }
            };
            *w = (v * crate::fixed::WEIGHT_ONE as f64).round() as i32;
        }
        out
    }

    fn validate(&self, who: &str) -> Result<()> {
        if let AngularWeighting::Table(t) = self {
            if t.len() < 2 {
                return Err(Error::Config(format!(
                    "{who}: a weighting table needs at least 2 samples"
                )));
            }
            if let Some(bad) = t
                .iter()
                .find(|v| !(v.is_finite() && (0.0..=1.0).contains(*v)))
            {
                return Err(Error::Config(format!(
                    "{who}: weighting sample {bad} is not in [0, 1]"
                )));
            }
        }
        Ok(())
    }
}

/// Which way the beams of a sensor point.
#[derive(Clone, Debug, PartialEq)]
pub enum BeamLayout {
    /// `count` beams from the sensor's mount, beam `i` at `start + i * increment` radians.
    /// `count: None` takes the count (and, where the log gives them, the angles) from each
    /// log line: a planar lidar whose geometry comes from the log.
    Fan {
        /// Angle of the first beam, radians from the mount's heading.
        start: f64,
        /// Angle between neighbouring beams, radians.
        increment: f64,
        /// Number of beams; `None`: whatever each log line has.
        count: Option<usize>,
    },
    /// One beam per mount, pointing along the mount's heading (a sonar or IR ring). Mounts
    /// are relative to the sensor's own mount.
    Mounts(Vec<Pose2>),
}

/// What to do with a reading that is not a return (at or beyond max range, zero,
/// negative, NaN, inf, or below min range).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoReturn {
    /// Clear free space out to max range and mark nothing (OctoMap's maxrange rule).
    #[default]
    Clear,
    /// Ignore the beam.
    Skip,
}

/// A subset of beams, by direction relative to the robot's heading: the "cone of vision"
/// of the TurtleBot 3 mapping report.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamSelect {
    /// Centre of the window, radians from the robot's heading.
    pub center: f64,
    /// Full width of the window in radians; beams within ±width/2 are kept.
    pub width: f64,
}

/// One sensor on the robot.
#[derive(Clone, Debug, PartialEq)]
pub struct Sensor {
    /// Name in logs, errors and summaries (a topic, a frame, a preset's sensor).
    pub name: String,
    /// Ray or cone, with the cone's geometry.
    pub shape: BeamShape,
    /// Pose of the sensor in the robot frame.
    pub mount: Pose2,
    /// Which way each beam points.
    pub layout: BeamLayout,
    /// Readings below this are not returns (metres).
    pub min_range: f64,
    /// Readings at or beyond this are not returns; clearing stops here (metres).
    pub max_range: f64,
    /// What a reading that is not a return does (clear along the beam, or nothing).
    pub no_return: NoReturn,
    /// Keep only the beams in this window; `None`: all beams.
    pub select: Option<BeamSelect>,
}

/// Neighbour spread of hit evidence (eq. 1 of "An occupancy grid based SLAM method"): cells
/// within `radius` cells of an occupied cell also get occupied evidence, weighted
/// `strength / d` at distance `d` cells.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    /// Reach in cells, 1 to [`MAX_SPREAD_RADIUS`].
    pub radius: u32,
    /// Weight at distance one cell, in (0, 1]; falls as `strength / d`.
    pub strength: f64,
}

/// The most beams one sensor may have. Far above any planar range sensor (a 0.1° lidar has
/// 3600), and low enough that a count read from a robot file cannot make the beam tables
/// ask for gigabytes before anything is checked.
pub const MAX_BEAMS: usize = 1 << 16;

/// The largest spread radius, in cells.
pub const MAX_SPREAD_RADIUS: u32 = 8;

impl Spread {
    /// The Q8 weight of each offset `(dx, dy)` in `[-r, r]²`, row-major from `(-r, -r)`;
    /// the centre is 0 (the cell itself gets its own evidence).
    pub fn table(&self) -> Vec<i32> {
        let r = self.radius as i32;
        let mut out = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
        for dy in -r..=r {
            for dx in -r..=r {
                let d = ((dx * dx + dy * dy) as f64).sqrt();
                let w = if d == 0.0 || d > r as f64 + 1e-9 {
                    0.0
                } else {
                    (self.strength / d).min(1.0)
                };
                out.push((w * crate::fixed::WEIGHT_ONE as f64).round() as i32);
            }
        }
        out
    }

    /// Checks the radius and strength are in range ([`Error::Config`] otherwise).
    pub fn validate(&self) -> Result<()> {
        if self.radius == 0 || self.radius > MAX_SPREAD_RADIUS {
            return Err(Error::Config(format!(
                "spread radius must be 1..={MAX_SPREAD_RADIUS} cells, got {}",
                self.radius
            )));
        }
        self.validate_strength()
    }

    /// Checks the strength alone: a command line gives one even when its radius of 0
    /// turns spreading off, and a bad value there is still a mistake to report.
    pub fn validate_strength(&self) -> Result<()> {
        if !(self.strength.is_finite() && self.strength > 0.0 && self.strength <= 1.0) {
            return Err(Error::Config(format!(
                "spread strength must be in (0, 1], got {}",
                self.strength
            )));
        }
        Ok(())
    }
}

/// A robot: its sensors, in the order log lines refer to them.
#[derive(Clone, Debug, PartialEq)]
pub struct Robot {
    /// Sensor `i` is the one a scan with `sensor: i` was taken by.
    pub sensors: Vec<Sensor>,
    /// The mapping settings this robot's maps want (a preset's chosen values).
    pub tuning: Tuning,
    /// The robot's body, mapped free at every scan pose; `None`: not mapped.
    pub footprint: Option<Footprint>,
}

/// Mapping settings that belong to a robot rather than to a run: the values a preset was
/// chosen with, so that the preset alone makes good maps. Each field left `None` falls
/// back to the mapper's default; [`crate::mapper::MapperConfig::new`] takes the rest, and
/// a command-line flag given explicitly wins over both.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tuning {
    /// Per-scan fusion of the evidence reaching one cell.
    pub fusion: Option<Fusion>,
    /// p(occupied) for a cell on a return's arc (or a ray's end cell).
    pub p_hit: Option<f64>,
    /// p(occupied) for a cell a beam saw through.
    pub p_miss: Option<f64>,
    /// A cell is drawn occupied in exported maps when its p is at least this (the
    /// default, OctoMap's, is 0.5): a wall must be confirmed by more than one echo.
    pub occupied_threshold: Option<f64>,
    /// The lowest p a cell can fall to: a cell a wall's phantom arcs and other beams'
    /// misses drove down recovers from here when echoes confirm it.
    pub clamp_min: Option<f64>,
    /// The highest p a cell can rise to: how much confirmation a wall can bank against
    /// the misses of multipath echoes that pass through it later.
    pub clamp_max: Option<f64>,
}

impl Tuning {
    /// The occupancy model with this tuning's probabilities in place of `base`'s.
    pub fn model(&self, base: OccupancyModel) -> OccupancyModel {
        OccupancyModel {
            p_hit: self.p_hit.unwrap_or(base.p_hit),
            p_miss: self.p_miss.unwrap_or(base.p_miss),
            clamp_min: self.clamp_min.unwrap_or(base.clamp_min),
            clamp_max: self.clamp_max.unwrap_or(base.clamp_max),
            ..base
        }
    }

    /// Checks the probabilities ([`Error::Config`] naming the field otherwise).
    pub fn validate(&self) -> Result<()> {
        self.model(OccupancyModel::default()).quantize()?;
        if let Some(t) = self.occupied_threshold {
            if !(t.is_finite() && t > 0.0 && t < 1.0) {
                return Err(Error::Config(format!(
                    "tuning: occupied_threshold must be a probability in (0, 1), got {t}"
                )));
            }
        }
        Ok(())
    }
}

/// The mapping settings of the `sonar16` preset, chosen on the `office` and
/// `corridor_loop` worlds and validated on `home`, `warehouse`, `office_b` and `lab` (see
/// `scripts/sonar-table` and the README's table). The clamps are wider than OctoMap's
/// (0.12–0.97): with weak hits (0.55) a wall needs many echoes to climb, and the higher
/// ceiling lets it bank them against the multipath misses that cross it later.
pub const SONAR16_TUNING: Tuning = Tuning {
    fusion: Some(Fusion::Carve),
    p_hit: Some(0.55),
    p_miss: Some(0.45),
    occupied_threshold: Some(0.7),
    clamp_min: Some(0.05),
    clamp_max: Some(0.99),
};

/// The mapping settings of the `ir6` preset, chosen and validated as `sonar16`'s. The six
/// 6° cones never overlap, so the fusion rule changes nothing. A threshold of 0.6 drops
/// cells whose hits and misses nearly cancel; one above a single hit's p (0.7) would
/// also drop the outliers' lone hits, but with them the walls seen only once.
pub const IR6_TUNING: Tuning = Tuning {
    fusion: None,
    p_hit: None,
    p_miss: None,
    occupied_threshold: Some(0.6),
    clamp_min: None,
    clamp_max: None,
};

/// The names of the built-in presets, with one line on each, for help texts and errors.
pub const PRESETS: &[(&str, &str)] = &[
    (
        "lidar",
        "planar lidar, geometry from each log line, 30 m max range",
    ),
    (
        "sonar16",
        "16-sonar ring, 50° cones, 3 m range (the Advee of the potential-fields paper)",
    ),
    (
        "ir6",
        "6-sensor IR ring, 0.1–0.8 m range, 6° cones (the occupancy-grid SLAM paper's robot)",
    ),
    (
        "turtlebot360",
        "360-beam TurtleBot lidar, 1° steps, 0.12–3.5 m (the TurtleBot 3 mapping report)",
    ),
    (
        "urg04lx",
        "Hokuyo URG-04LX of the Mines rover (BreezySLAM .dat logs): 682 beams over 240°, 4 m, 145 mm ahead of the axle",
    ),
    (
        "bigwheelbot",
        "Big Wheel Bot: front and rear sonar (30° cones, 5 m) and two IR rangers at ±45° (0.6 m)",
    ),
];

impl Sensor {
    /// Number of beams, where the sensor fixes it (`None` for a fan whose count comes
    /// from the log).
    pub fn beam_count(&self) -> Option<usize> {
        match &self.layout {
            BeamLayout::Fan { count, .. } => *count,
            BeamLayout::Mounts(m) => Some(m.len()),
        }
    }
}

impl Robot {
    /// A robot with these sensors and no tuning of its own.
    pub fn new(sensors: Vec<Sensor>) -> Robot {
        Robot {
            sensors,
            tuning: Tuning::default(),
            footprint: None,
        }
    }

    /// A built-in robot by name.
    pub fn preset(name: &str) -> Result<Robot> {
        let deg = f64::to_radians;
        let sensor = match name {
            "urg04lx" => return Ok(urg04lx()),
            "bigwheelbot" => return Ok(bigwheelbot()),
            "lidar" => Sensor {
                name: "laser".into(),
                shape: BeamShape::Ray,
                mount: Pose2::default(),
                layout: BeamLayout::Fan {
                    start: deg(-90.0),
                    increment: deg(1.0),
                    count: None,
                },
                min_range: 0.0,
                max_range: 30.0,
                no_return: NoReturn::Clear,
                select: None,
            },
            "sonar16" => Sensor {
                name: "sonar".into(),
                shape: BeamShape::Cone {
                    width: deg(50.0),
                    band: None,
                    // Echoes come mostly from near the axis.
                    weighting: AngularWeighting::Falloff,
                    // Long arcs spread one echo over many cells, and long readings are
                    // the ones most often multipath: both give less evidence (chosen on
                    // office and corridor_loop, see the README's sonar table).
                    arc_range: Some(1.0),
                    free_range: Some(1.0),
                },
                mount: Pose2::default(),
                layout: BeamLayout::Mounts(ring(16, 0.25)),
                min_range: 0.03,
                max_range: 3.0,
                // A sonar no-return is mostly an echo lost to a specular wall, not open
                // space: clearing 50° x 3 m through that wall would erase it.
                no_return: NoReturn::Skip,
                select: None,
            },
            "ir6" => Sensor {
                name: "ir".into(),
                shape: BeamShape::Cone {
                    width: deg(6.0),
                    band: None,
                    weighting: AngularWeighting::None,
                    arc_range: None,
                    free_range: None,
                },
                mount: Pose2::default(),
                layout: BeamLayout::Mounts(ring(6, 0.1)),
                min_range: 0.1,
                max_range: 0.8,
                no_return: NoReturn::Clear,
                select: None,
            },
            "turtlebot360" => Sensor {
                name: "lds".into(),
                shape: BeamShape::Ray,
                mount: Pose2::new(-0.032, 0.0, 0.0),
                layout: BeamLayout::Fan {
                    start: 0.0,
                    increment: deg(1.0),
                    count: Some(360),
                },
                min_range: 0.12,
                max_range: 3.5,
                no_return: NoReturn::Clear,
                select: None,
            },
            other => {
                let names: Vec<_> = PRESETS.iter().map(|p| p.0).collect();
                return Err(Error::Config(format!(
                    "unknown sensor preset {other:?}; presets are {} (or give a .toml file)",
                    names.join(", ")
                )));
            }
        };
        let tuning = match name {
            "sonar16" => SONAR16_TUNING,
            "ir6" => IR6_TUNING,
            _ => Tuning::default(),
        };
        Ok(Robot {
            sensors: vec![sensor],
            tuning,
            footprint: None,
        })
    }

    /// A preset name or a path to a TOML robot description.
    pub fn from_spec(spec: &str) -> Result<Robot> {
        if spec.ends_with(".toml") || Path::new(spec).is_file() {
            Robot::from_toml_file(Path::new(spec))
        } else {
            Robot::preset(spec)
        }
    }

    /// Reads a TOML robot description (see the README for the format).
    pub fn from_toml_file(path: &Path) -> Result<Robot> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Robot::from_toml_str(&text).map_err(|e| match e {
            Error::Config(message) => Error::SensorFile {
                path: path.into(),
                message,
            },
            other => other,
        })
    }

    /// Parses a TOML robot description.
    pub fn from_toml_str(text: &str) -> Result<Robot> {
        let file: RobotFile = toml::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        let sensors = file
            .sensor
            .into_iter()
            .map(SensorFile::into_sensor)
            .collect::<Result<Vec<_>>>()?;
        let footprint = file.footprint.map(|f| match f {
            FootprintFile::Radius(r) => Footprint::Radius(r),
            FootprintFile::Polygon(v) => {
                Footprint::Polygon(v.into_iter().map(|[x, y]| (x, y)).collect())
            }
        });
        let robot = Robot {
            sensors,
            tuning: file.tuning.unwrap_or_default(),
            footprint,
        };
        robot.validate()?;
        Ok(robot)
    }

    /// Index of the sensor called `name`.
    pub fn sensor_index(&self, name: &str) -> Option<usize> {
        self.sensors.iter().position(|s| s.name == name)
    }

    /// Checks every sensor's geometry.
    pub fn validate(&self) -> Result<()> {
        if self.sensors.is_empty() {
            return Err(Error::Config("a robot needs at least one sensor".into()));
        }
        self.tuning.validate()?;
        if let Some(f) = &self.footprint {
            f.validate()?;
        }
        for (i, s) in self.sensors.iter().enumerate() {
            if self.sensors[..i].iter().any(|o| o.name == s.name) {
                return Err(Error::Config(format!(
                    "two sensors are called {:?}",
                    s.name
                )));
            }
            let who = format!("sensor {:?}", s.name);
            if !(s.max_range.is_finite() && s.max_range > 0.0) {
                return Err(Error::Config(format!(
                    "{who}: max_range must be positive, got {}",
                    s.max_range
                )));
            }
            if !(s.min_range.is_finite() && s.min_range >= 0.0 && s.min_range < s.max_range) {
                return Err(Error::Config(format!(
                    "{who}: need 0 <= min_range < max_range, got {}",
                    s.min_range
                )));
            }
            let mounts_ok = |p: &Pose2| p.x.is_finite() && p.y.is_finite() && p.theta.is_finite();
            if !mounts_ok(&s.mount) {
                return Err(Error::Config(format!("{who}: mount is not finite")));
            }
            match &s.layout {
                BeamLayout::Fan {
                    start,
                    increment,
                    count,
                } => {
                    if !(start.is_finite() && increment.is_finite()) || *count == Some(0) {
                        return Err(Error::Config(format!(
                            "{who}: fan needs a finite start, increment and count > 0"
                        )));
                    }
                    if count.is_some_and(|n| n > MAX_BEAMS) {
                        return Err(too_many_beams(&who, count.unwrap_or(0)));
                    }
                }
                BeamLayout::Mounts(m) => {
                    if m.len() > MAX_BEAMS {
                        return Err(too_many_beams(&who, m.len()));
                    }
                    if m.is_empty() || !m.iter().all(mounts_ok) {
                        return Err(Error::Config(format!(
                            "{who}: needs at least one finite beam mount"
                        )));
                    }
                }
            }
            if let BeamShape::Cone {
                width,
                band,
                weighting,
                arc_range,
                free_range,
            } = &s.shape
            {
                if !(width.is_finite() && *width > 0.0 && *width < std::f64::consts::PI) {
                    return Err(Error::Config(format!(
                        "{who}: beam width must be in (0°, 180°), got {}°",
                        width.to_degrees()
                    )));
                }
                for (field, value) in [
                    ("band", band),
                    ("arc_range", arc_range),
                    ("free_range", free_range),
                ] {
                    if let Some(b) = value {
                        if !(b.is_finite() && *b > 0.0) {
                            return Err(Error::Config(format!(
                                "{who}: {field} must be positive, got {b}"
                            )));
                        }
                    }
                }
                weighting.validate(&who)?;
            }
            if let Some(sel) = &s.select {
                if !(sel.center.is_finite() && sel.width.is_finite() && sel.width > 0.0) {
                    return Err(Error::Config(format!(
                        "{who}: select needs a finite centre and positive width"
                    )));
                }
            }
        }
        Ok(())
    }

    /// Overrides every sensor's max range, e.g. with a user's own range limit.
    pub fn set_max_range(&mut self, max_range: f64) {
        for s in &mut self.sensors {
            s.max_range = max_range;
        }
    }

    /// Keeps only beams within `width` of the robot's heading on every sensor.
    pub fn set_select(&mut self, select: BeamSelect) {
        for s in &mut self.sensors {
            s.select = Some(select);
        }
    }
}

/// The Mines ParisTech rover's Hokuyo URG-04LX, as BreezySLAM's `examples/mines.py`
/// declares it (see `io::mines`): beam `i` of 682 at −120° + i · 240°/681, counter-clockwise;
/// readings of 0 ("no echo") clear free space out to 4 m, BreezySLAM's
/// `distance_no_detection_mm`; the 70 beams at each end of the fan, which BreezySLAM leaves
/// out as the "detection margin" (they are nearly always 0), are outside the selected
/// window; the laser sits 145 mm ahead of the point the odometry tracks.
fn urg04lx() -> Robot {
    let increment = 240f64.to_radians() / 681.0;
    let kept_beams = 682.0 - 2.0 * 70.0;
    Robot {
        sensors: vec![Sensor {
            name: "laser".into(),
            shape: BeamShape::Ray,
            mount: Pose2::new(0.145, 0.0, 0.0),
            layout: BeamLayout::Fan {
                start: (-120f64).to_radians(),
                increment,
                count: Some(682),
            },
            min_range: 0.02,
            max_range: 4.0,
            no_return: NoReturn::Clear,
            // The kept beams 70..=611 span 541 increments; the window is one increment
            // wider (half a beam of slack at each edge), so rounding cannot drop or add one.
            select: Some(BeamSelect {
                center: 0.0,
                width: kept_beams * increment,
            }),
        }],
        tuning: Tuning::default(),
        footprint: None,
    }
}

/// Big Wheel Bot (Big Face Robotics), as its garden logs describe it (see
/// `io::bigwheel`): sensor 0 is the front and rear sonar, sensor 1 the left and right IR
/// ranger. The sonars are ±15° cones (the source's model) reaching 5 m; a reading beyond
/// is no echo, which the source ignores, so it is skipped here too (a sonar misses
/// slanted walls). The IR rangers saturate at 60 cm, which means "nothing in range": that
/// clears free space, along a narrow 6° cone. Where on the robot the sensors sit is not
/// documented; they are placed at its centre.
fn bigwheelbot() -> Robot {
    let deg = f64::to_radians;
    let cone = |width_deg: f64| BeamShape::Cone {
        width: deg(width_deg),
        band: None,
        weighting: AngularWeighting::None,
        arc_range: None,
        free_range: None,
    };
    Robot {
        sensors: vec![
            Sensor {
                name: "sonar".into(),
                shape: cone(30.0),
                mount: Pose2::default(),
                layout: BeamLayout::Mounts(vec![
                    Pose2::new(0.0, 0.0, 0.0),
                    Pose2::new(0.0, 0.0, deg(180.0)),
                ]),
                min_range: 0.02,
                max_range: 5.0,
                no_return: NoReturn::Skip,
                select: None,
            },
            Sensor {
                name: "ir".into(),
                shape: cone(6.0),
                mount: Pose2::default(),
                layout: BeamLayout::Mounts(vec![
                    Pose2::new(0.0, 0.0, deg(45.0)),
                    Pose2::new(0.0, 0.0, deg(-45.0)),
                ]),
                min_range: 0.05,
                max_range: 0.6,
                no_return: NoReturn::Clear,
                select: None,
            },
        ],
        tuning: Tuning::default(),
        footprint: None,
    }
}

fn too_many_beams(who: &str, n: usize) -> Error {
    Error::Config(format!(
        "{who}: {n} beams, more than the {MAX_BEAMS} a sensor may have"
    ))
}

/// `n` sensors evenly around a circle of `radius` metres, each facing outwards, the first
/// facing forwards.
fn ring(n: usize, radius: f64) -> Vec<Pose2> {
    (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64;
            Pose2::new(radius * a.cos(), radius * a.sin(), a)
        })
        .collect()
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotFile {
    sensor: Vec<SensorFile>,
    tuning: Option<Tuning>,
    /// A radius in metres, or polygon vertices `[x, y]` in the robot frame.
    footprint: Option<FootprintFile>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum FootprintFile {
    Radius(f64),
    Polygon(Vec<[f64; 2]>),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MountFile {
    #[serde(default)]
    x: f64,
    #[serde(default)]
    y: f64,
    #[serde(default)]
    yaw_deg: f64,
}

impl MountFile {
    fn pose(&self) -> Pose2 {
        Pose2::new(self.x, self.y, self.yaw_deg.to_radians())
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FanFile {
    start_deg: f64,
    increment_deg: f64,
    count: Option<usize>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RingFile {
    count: usize,
    radius: f64,
    #[serde(default)]
    first_yaw_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SelectFile {
    #[serde(default)]
    center_deg: f64,
    width_deg: f64,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum WeightingFile {
    Named(String),
    Table(Vec<f64>),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SensorFile {
    name: String,
    kind: String,
    mount: Option<MountFile>,
    fan: Option<FanFile>,
    ring: Option<RingFile>,
    beams: Option<Vec<MountFile>>,
    #[serde(default)]
    min_range: f64,
    max_range: f64,
    beam_width_deg: Option<f64>,
    band: Option<f64>,
    weighting: Option<WeightingFile>,
    arc_range: Option<f64>,
    free_range: Option<f64>,
    #[serde(default)]
    no_return: NoReturn,
    select: Option<SelectFile>,
}

impl SensorFile {
    fn into_sensor(self) -> Result<Sensor> {
        let who = format!("sensor {:?}", self.name);
        let shape = match self.kind.as_str() {
            "ray" => {
                if self.beam_width_deg.is_some()
                    || self.band.is_some()
                    || self.weighting.is_some()
                    || self.arc_range.is_some()
                    || self.free_range.is_some()
                {
                    return Err(Error::Config(format!(
                        "{who}: beam_width_deg, band, weighting, arc_range and free_range apply to kind = \"cone\" only"
                    )));
                }
                BeamShape::Ray
            }
            "cone" => {
                let width = self
                    .beam_width_deg
                    .ok_or_else(|| Error::Config(format!("{who}: a cone needs beam_width_deg")))?
                    .to_radians();
                let weighting = match self.weighting {
                    None => AngularWeighting::None,
                    Some(WeightingFile::Named(n)) => match n.as_str() {
                        "none" => AngularWeighting::None,
                        "falloff" => AngularWeighting::Falloff,
                        other => {
                            return Err(Error::Config(format!(
                            "{who}: weighting {other:?} is not none, falloff or a list of samples"
                        )))
                        }
                    },
                    Some(WeightingFile::Table(t)) => AngularWeighting::Table(t),
                };
                BeamShape::Cone {
                    width,
                    band: self.band,
                    weighting,
                    arc_range: self.arc_range,
                    free_range: self.free_range,
                }
            }
            other => {
                return Err(Error::Config(format!(
                    "{who}: kind {other:?} is not \"ray\" or \"cone\""
                )))
            }
        };
        let layout = match (self.fan, self.ring, self.beams) {
            (Some(f), None, None) => BeamLayout::Fan {
                start: f.start_deg.to_radians(),
                increment: f.increment_deg.to_radians(),
                count: f.count,
            },
            (None, Some(r), None) => {
                // Checked before the ring is built: the count alone sizes it.
                if r.count > MAX_BEAMS {
                    return Err(too_many_beams(&who, r.count));
                }
                let mut m = ring(r.count, r.radius);
                for p in &mut m {
                    let a = p.theta + r.first_yaw_deg.to_radians();
                    *p = Pose2::new(r.radius * a.cos(), r.radius * a.sin(), a);
                }
                BeamLayout::Mounts(m)
            }
            (None, None, Some(b)) => BeamLayout::Mounts(b.iter().map(MountFile::pose).collect()),
            _ => {
                return Err(Error::Config(format!(
                    "{who}: give exactly one of fan, ring or beams"
                )))
            }
        };
        Ok(Sensor {
            name: self.name,
            shape,
            mount: self.mount.map(|m| m.pose()).unwrap_or_default(),
            layout,
            min_range: self.min_range,
            max_range: self.max_range,
            no_return: self.no_return,
            select: self.select.map(|s| BeamSelect {
                center: s.center_deg.to_radians(),
                width: s.width_deg.to_radians(),
            }),
        })
    }
}

/// The robot's body in the robot (base) frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Footprint {
    /// A disc of this radius in metres around the robot's origin.
    Radius(f64),
    /// A simple polygon, vertices `(x, y)` in metres in the robot frame (at least three;
    /// either orientation; the even-odd rule decides what is inside).
    Polygon(Vec<(f64, f64)>),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid() {
        for (name, _) in PRESETS {
            Robot::preset(name).unwrap().validate().unwrap();
        }
        assert!(Robot::preset("nope").is_err());
    }

    #[test]
    fn range_scaling_parses_and_is_checked() {
        let cone = |extra: &str| {
            format!("[[sensor]]\nname = \"s\"\nkind = \"cone\"\nbeams = [{{}}]\nbeam_width_deg = 30\nmax_range = 3.0\n{extra}\n")
        };
        let r = Robot::from_toml_str(&cone("arc_range = 1.5\nfree_range = 1.0")).unwrap();
        let BeamShape::Cone {
            arc_range,
            free_range,
            ..
        } = &r.sensors[0].shape
        else {
            panic!("not a cone");
        };
        assert_eq!((*arc_range, *free_range), (Some(1.5), Some(1.0)));
        let e = Robot::from_toml_str(&cone("free_range = -1.0")).unwrap_err();
        assert!(e.to_string().contains("free_range must be positive"), "{e}");
        let ray = "[[sensor]]\nname = \"l\"\nkind = \"ray\"\nfan = { start_deg = 0, increment_deg = 1 }\nmax_range = 3.0\narc_range = 1.0\n";
        assert!(Robot::from_toml_str(ray).is_err());
    }

    #[test]
    fn toml_describes_a_mixed_robot() {
        let robot = Robot::from_toml_str(
            r#"
            [[sensor]]
            name = "front"
            kind = "ray"
            fan = { start_deg = -90, increment_deg = 0.5, count = 361 }
            max_range = 20.0

            [[sensor]]
            name = "sonar"
            kind = "cone"
            ring = { count = 8, radius = 0.2 }
            beam_width_deg = 30
            max_range = 4
            weighting = [1.0, 0.8, 0.2]
            select = { width_deg = 180 }
            "#,
        )
        .unwrap();
        assert_eq!(robot.sensors.len(), 2);
        assert_eq!(robot.sensor_index("sonar"), Some(1));
        match &robot.sensors[1].layout {
            BeamLayout::Mounts(m) => assert_eq!(m.len(), 8),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn toml_errors_are_reported() {
        assert!(Robot::from_toml_str(
            "[[sensor]]\nname='a'\nkind='cone'\nmax_range=1\nfan={start_deg=0,increment_deg=1}"
        )
        .is_err());
        assert!(Robot::from_toml_str(
            "[[sensor]]\nname='a'\nkind='laser'\nmax_range=1\nfan={start_deg=0,increment_deg=1}"
        )
        .is_err());
        assert!(Robot::from_toml_str(
            "[[sensor]]\nname='a'\nkind='ray'\nmax_range=-1\nfan={start_deg=0,increment_deg=1}"
        )
        .is_err());
    }

    #[test]
    fn tuning_parses_and_is_checked() {
        let body = "[[sensor]]\nname='s'\nkind='cone'\nring={count=4,radius=0.1}\nbeam_width_deg=30\nmax_range=2\n";
        let robot = Robot::from_toml_str(&format!(
            "{body}[tuning]\nfusion='carve'\np_hit=0.6\np_miss=0.3\noccupied_threshold=0.65\nclamp_min=0.05\nclamp_max=0.99\n"
        ))
        .unwrap();
        assert_eq!(
            robot.tuning,
            Tuning {
                fusion: Some(Fusion::Carve),
                p_hit: Some(0.6),
                p_miss: Some(0.3),
                occupied_threshold: Some(0.65),
                clamp_min: Some(0.05),
                clamp_max: Some(0.99),
            }
        );
        assert_eq!(
            Robot::from_toml_str(body).unwrap().tuning,
            Tuning::default()
        );
        for bad in [
            "p_hit=0.4",
            "p_miss=0.6",
            "occupied_threshold=1.0",
            "clamp_min=0.6",
            "clamp_max=0.4",
            "clamp_max=1.0",
            "fusion='mean'",
            "p_hit='high'",
            "unknown=1",
        ] {
            assert!(
                Robot::from_toml_str(&format!("{body}[tuning]\n{bad}\n")).is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn tuning_sets_the_mapper_defaults() {
        for name in ["sonar16", "ir6", "lidar"] {
            let robot = Robot::preset(name).unwrap();
            let t = robot.tuning;
            let config = crate::mapper::MapperConfig::new(robot);
            let base = OccupancyModel::default();
            assert_eq!(config.model.p_hit, t.p_hit.unwrap_or(base.p_hit), "{name}");
            assert_eq!(
                config.model.p_miss,
                t.p_miss.unwrap_or(base.p_miss),
                "{name}"
            );
            assert_eq!(
                config.model.clamp_min,
                t.clamp_min.unwrap_or(base.clamp_min),
                "{name}"
            );
            assert_eq!(
                config.model.clamp_max,
                t.clamp_max.unwrap_or(base.clamp_max),
                "{name}"
            );
            assert_eq!(config.fusion, t.fusion.unwrap_or_default(), "{name}");
        }
    }

    #[test]
    fn beam_counts_from_a_file_are_bounded_before_anything_is_built() {
        // Found by the fuzzer (tests/it/fuzz.rs): this ring asked for 100 GB of mounts.
        for layout in [
            "ring = { count = 4294967295, radius = 0.25 }",
            "fan = { start_deg = 0, increment_deg = 0.001, count = 65537 }",
        ] {
            let err = Robot::from_toml_str(&format!(
                "[[sensor]]\nname='s'\nkind='cone'\nbeam_width_deg=20\nmax_range=3\n{layout}"
            ))
            .unwrap_err()
            .to_string();
            assert!(
                err.contains("more than the 65536 a sensor may have"),
                "{err}"
            );
        }
        assert!(Robot::from_toml_str(
            "[[sensor]]\nname='s'\nkind='ray'\nmax_range=3\nfan={start_deg=0,increment_deg=0.01,count=65536}"
        )
        .is_ok());
    }

    #[test]
    fn weighting_bins_fall_off() {
        let b = AngularWeighting::Falloff.bins();
        assert!(b[0] > b[WEIGHT_BINS - 1]);
        assert_eq!(AngularWeighting::None.bins(), [256; WEIGHT_BINS]);
        let t = AngularWeighting::Table(vec![1.0, 0.0]).bins();
        assert_eq!(t, AngularWeighting::Falloff.bins());
    }
}
