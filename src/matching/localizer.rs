//! Concurrent mapping and localization: each scan's pose is predicted from the last
//! corrected pose and the odometry increment, refined by correlative scan-to-map matching
//! against the map built so far, and the scan is inserted at the refined pose.
//!
//! The search (after Olson 2009 and Cartographer's branch-and-bound matcher): the scan's
//! hit points are rotated on the host once per candidate angle of the window and rounded
//! to cells ([`DiscretizedScans`]); branch and bound then walks the whole-cell shifts of
//! the window from the coarsest lookup level down ([`super::lookup`]), scoring each batch
//! of children through [`Mapper::score_candidates`] — so both backends take part, and
//! since every decision is on integer scores with [`best_candidate`](super::best_candidate)'s tie-break, both
//! find the same pose. A last step tries sub-cell offsets and half angular steps around
//! the winner (each its own host-rounded point set), since whole-cell shifts alone would
//! leave up to half a cell of error.
//!
//! ```
//! use conegrid::matching::{Localizer, MatcherConfig};
//! use conegrid::scan::{FanLayout, Pose2, Scan};
//! use conegrid::sensor::Robot;
//! use conegrid::{BackendChoice, Mapper, MapperConfig};
//!
//! let mut config = MapperConfig::new(Robot::preset("lidar")?);
//! config.backend = BackendChoice::Cpu;
//! let mut mapper = Mapper::new(config)?;
//! let mut localizer = Localizer::new(MatcherConfig::default())?;
//! // A robot standing in a square room whose odometry claims it creeps along x.
//! let room = |a: f64| (3.0 / a.cos().abs()).min(3.0 / a.sin().abs());
//! let layout = FanLayout { start: -3.14, increment: 6.28 / 360.0 };
//! for i in 0..5 {
//!     let ranges = (0..360).map(|b| Some(room(layout.start + b as f64 * layout.increment) as f32));
//!     let scan = Scan {
//!         pose: Pose2::new(0.02 * i as f64, 0.0, 0.0),
//!         sensor: 0,
//!         layout: Some(layout),
//!         line_max_range: None,
//!         ranges: ranges.collect(),
//!         time: Some(i as f64),
//!     };
//!     let pose = localizer.insert(&mut mapper, &scan)?;
//!     assert!(pose.x.abs() < 0.03, "the room holds the robot still: {pose:?}");
//! }
//! assert_eq!(localizer.stats().matched, 4);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use super::lookup::LookupPyramid;
use super::surface::{self, Surface};
use super::{Candidate, DiscretizedScans};
use crate::error::{Error, Result};
use crate::scan::{between, wrap_angle, Pose2, Scan};
use crate::sensor::BeamLayout;
use crate::Mapper;
use std::f64::consts::PI;

/// How the matcher searches. Every field has a documented default
/// ([`MatcherConfig::default`]) that is meant to serve every log, not one.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct MatcherConfig {
    /// Half-width of the translation window around the prediction, metres (default
    /// 0.3): the largest odometry error between two scans the matcher can undo.
    pub linear_window_m: f64,
    /// Half-width of the rotation window, radians (default 8°).
    pub angular_window_rad: f64,
    /// Step between candidate angles, radians (default 0.5°); a final step tries half a
    /// step either side of the winner.
    pub angular_step_rad: f64,
    /// Lookup levels for branch and bound (default 5: the coarsest level stands for 16
    /// × 16 whole-cell shifts). 1 searches every shift exhaustively.
    pub levels: u32,
    /// Standard deviation of the likelihood smear, metres (default 0.05); the smear
    /// reaches twice as far.
    pub smear_m: f64,
    /// Sub-cell steps per cell tried around the winner (default 4: quarter cells).
    pub subcell_steps: u32,
    /// The least score, as a fraction of what a scan whose every point lies on a
    /// certain wall would get, for a match to be used (default 0.1); below it the
    /// windows widen ([`MatcherConfig::widen_steps`]), and below it there too the scan
    /// goes in at the odometry prediction, [`MatchStats::fell_back`] counts it and
    /// [`Localizer::fallbacks`] says why. Low, because logs that keep a scan every 0.5–1 m
    /// (GMapping's output) see mostly new walls from each pose: 0.35 let two thirds of
    /// a convention centre's scans fall back.
    pub min_score: f64,
    /// Hit points nearer than this to the previous kept one are left out of matching
    /// (not of mapping), metres (default 0: every hit). Thins dense scans.
    pub point_spacing_m: f64,
    /// What leaving the prediction costs, as a fraction of a perfect score per metre of
    /// shift (default 0.3). Where scores barely differ over the window (a corridor's
    /// walls score alike along it; sparse evidence) the winner would be wherever the
    /// scores' noise puts it, up to the window's edge; the cost keeps the matcher at the
    /// odometry's guess unless the evidence clearly says otherwise (Cartographer's
    /// `translation_delta_cost_weight`). Chosen on the perturbed gfs buildings
    /// (`docs/localization.md`).
    pub translation_cost_per_m: f64,
    /// ... and per radian of turn (default 0).
    pub rotation_cost_per_rad: f64,
    /// Whether the last step ends at the peak of a parabola through the winner's
    /// (integer) score and its neighbours' in each of x, y and heading (Olson 2009's
    /// interpolated peak; default true) rather than at the winner, whose heading is a
    /// multiple of half an angular step and whose shift one of a sub-cell step: on a
    /// one-way path, where most of what a scan sees is new, those steps add up.
    pub interpolate_peak: bool,
    /// How many times the windows double when no candidate reaches the minimum score
    /// (default 1: one more search in a window twice as wide), before the scan falls back
    /// to the prediction.
    pub widen_steps: u32,
    /// Whether a match whose scores stay up along one axis (a corridor's walls score
    /// alike wherever along it the scan is put) keeps the odometry's guess along that axis
    /// and corrects only across it and the heading (default true); on a plateau it keeps
    /// the odometry's translation. Without it the winner along such a ridge is wherever
    /// the scores' noise puts it, up to the window's edge.
    pub keep_odometry_along_ridges: bool,
}

impl Default for MatcherConfig {
    fn default() -> Self {
        MatcherConfig {
            linear_window_m: 0.3,
            angular_window_rad: 8f64.to_radians(),
            angular_step_rad: 0.5f64.to_radians(),
            levels: 5,
            smear_m: 0.05,
            subcell_steps: 4,
            min_score: 0.1,
            point_spacing_m: 0.0,
            translation_cost_per_m: 0.3,
            rotation_cost_per_rad: 0.0,
            interpolate_peak: true,
            widen_steps: 1,
            keep_odometry_along_ridges: true,
        }
    }
}

impl MatcherConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::Config(format!("matcher: {what}")));
        if !(self.linear_window_m.is_finite() && (0.0..=10.0).contains(&self.linear_window_m)) {
            return bad("the linear window must be between 0 and 10 m");
        }
        if !(self.angular_window_rad.is_finite()
            && (0.0..=std::f64::consts::PI).contains(&self.angular_window_rad))
        {
            return bad("the angular window must be between 0 and 180 degrees");
        }
        if !(self.angular_step_rad.is_finite() && self.angular_step_rad > 1e-5) {
            return bad("the angular step must be positive");
        }
        let widest = f64::from(1u32 << self.widen_steps.min(4));
        if (self.angular_window_rad * widest).min(std::f64::consts::PI) / self.angular_step_rad
            > 4000.0
        {
            return bad("the (widest) angular window holds more than 8000 steps");
        }
        if self.linear_window_m * widest > 20.0 {
            return bad("the widest linear window (doubled widen_steps times) is over 20 m");
        }
        if self.widen_steps > 4 {
            return bad("the window doubles at most 4 times");
        }
        if !(1..=12).contains(&self.levels) {
            return bad("levels must be between 1 and 12");
        }
        if !(self.smear_m.is_finite() && (0.0..=1.0).contains(&self.smear_m)) {
            return bad("the smear must be between 0 and 1 m");
        }
        if !(1..=16).contains(&self.subcell_steps) {
            return bad("sub-cell steps must be between 1 and 16");
        }
        if !(self.min_score.is_finite() && (0.0..=1.0).contains(&self.min_score)) {
            return bad("the minimum score must be between 0 and 1");
        }
        if !(self.point_spacing_m.is_finite() && self.point_spacing_m >= 0.0) {
            return bad("the point spacing must be at least 0");
        }
        if !(self.translation_cost_per_m.is_finite()
            && self.rotation_cost_per_rad.is_finite()
            && self.translation_cost_per_m >= 0.0
            && self.rotation_cost_per_rad >= 0.0)
        {
            return bad("the prior costs must be at least 0");
        }
        Ok(())
    }
}

/// What the localizer did so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct MatchStats {
    /// Scans inserted.
    pub scans: u64,
    /// Scans inserted at a matched pose.
    pub matched: u64,
    /// Scans inserted at the odometry prediction because no candidate reached the
    /// minimum score (the first scan, with an empty map, is one of them).
    pub fell_back: u64,
    /// Candidate poses scored, every level of the search counted.
    pub candidates: u64,
    /// Scans whose first search fell below the minimum score and that were searched
    /// again in a wider window ([`MatcherConfig::widen_steps`]), matched or not.
    pub widened: u64,
    /// Matches whose scores stayed up along one axis (a corridor): with
    /// [`MatcherConfig::keep_odometry_along_ridges`] they moved the pose only across it.
    pub ridges: u64,
    /// Matches whose scores stayed up in directions that do not line up: with
    /// [`MatcherConfig::keep_odometry_along_ridges`] they corrected only the heading.
    pub plateaus: u64,
}

/// Why a scan went into the map at the odometry's prediction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FallbackReason {
    /// Nothing was mapped yet (the first scan).
    EmptyMap,
    /// The scan has no hit points the matcher can use (every reading a no-return or out
    /// of range, or a ring of single beams).
    NoPoints,
    /// No candidate in the widest window reached [`MatcherConfig::min_score`].
    BelowMinScore,
}

/// A scan that fell back to the odometry's prediction, and why.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Fallback {
    /// The scan's index among those the localizer was given (0 = the first).
    pub scan: u64,
    /// The scan's time stamp, if it has one.
    pub time: Option<f64>,
    /// Why.
    pub reason: FallbackReason,
    /// The best score found, as a fraction of a perfect one (0 without a search).
    pub score: f64,
    /// The score it had to reach.
    pub min_score: f64,
    /// The widest translation window searched, metres (half-width).
    pub window_m: f64,
    /// The widest rotation window searched, degrees (half-width).
    pub window_deg: f64,
    /// The scan's hit points the search used.
    pub points: usize,
}

impl std::fmt::Display for Fallback {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let at = match self.time {
            Some(t) => format!("scan {} (t = {t:.3} s)", self.scan),
            None => format!("scan {}", self.scan),
        };
        match self.reason {
            FallbackReason::EmptyMap => write!(f, "{at}: the map was empty"),
            FallbackReason::NoPoints => write!(f, "{at}: no hit points to match"),
            FallbackReason::BelowMinScore => write!(
                f,
                "{at}: best score {:.3} < {:.3} within ±{:.2} m, ±{:.1}° ({} points)",
                self.score, self.min_score, self.window_m, self.window_deg, self.points
            ),
        }
    }
}

/// Localizes scans against a [`Mapper`]'s map and inserts them there.
pub struct Localizer {
    config: MatcherConfig,
    pyramid: Option<LookupPyramid>,
    /// The odometry pose and the corrected pose of the last scan.
    last: Option<(Pose2, Pose2)>,
    stats: MatchStats,
    fallbacks: Vec<Fallback>,
}

/// The result of a search: the pose and its score as a fraction of the best possible.
struct Found {
    pose: Pose2,
    fraction: f64,
    /// The score surface around the winner (a peak when not probed).
    surface: Surface,
}

/// The most [`Fallback`]s a localizer keeps (the counts go on past it), so a long
/// live run's memory stays bounded.
pub const MAX_KEPT_FALLBACKS: usize = 10_000;

impl Localizer {
    /// A localizer that has seen no scan yet.
    pub fn new(config: MatcherConfig) -> Result<Localizer> {
        config.validate()?;
        Ok(Localizer {
            config,
            pyramid: None,
            last: None,
            stats: MatchStats::default(),
            fallbacks: Vec::new(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &MatcherConfig {
        &self.config
    }

    /// Counts of what happened so far.
    pub fn stats(&self) -> &MatchStats {
        &self.stats
    }

    /// Every scan that fell back to the odometry's prediction so far, in order, with
    /// why (the first [`MAX_KEPT_FALLBACKS`]; [`MatchStats::fell_back`] counts all).
    pub fn fallbacks(&self) -> &[Fallback] {
        &self.fallbacks
    }

    /// The pose the next scan with odometry pose `odometry` would be predicted at: the
    /// last corrected pose moved by the odometry increment since the last scan.
    pub fn predict(&self, odometry: &Pose2) -> Pose2 {
        match &self.last {
            Some((odom, corrected)) => corrected.compose(&between(odom, odometry)),
            None => *odometry,
        }
    }

    /// Localizes `scan` (whose pose is the odometry's) against `mapper`'s map, inserts it
    /// at the corrected pose and returns that pose.
    pub fn insert(&mut self, mapper: &mut Mapper, scan: &Scan) -> Result<Pose2> {
        if !(scan.pose.x.is_finite() && scan.pose.y.is_finite() && scan.pose.theta.is_finite()) {
            return Err(Error::BadScan(format!(
                "pose {:?} is not finite",
                scan.pose
            )));
        }
        let predicted = self.predict(&scan.pose);
        let c = self.config.clone();
        let mut fallback = Fallback {
            scan: self.stats.scans,
            time: scan.time,
            reason: FallbackReason::EmptyMap,
            score: 0.0,
            min_score: c.min_score,
            window_m: c.linear_window_m,
            window_deg: c.angular_window_rad.to_degrees(),
            points: 0,
        };
        let mut matched = None;
        if mapper.stats().scans > 0 {
            let points = self.points(mapper, scan);
            fallback.points = points.len();
            fallback.reason = FallbackReason::NoPoints;
            if !points.is_empty() {
                fallback.reason = FallbackReason::BelowMinScore;
                // The window grows while the search comes up short: a scan the odometry
                // put further off than the window is found in a wider one.
                for widen in 0..=c.widen_steps {
                    let scale = f64::from(1u32 << widen);
                    let window = (
                        c.linear_window_m * scale,
                        (c.angular_window_rad * scale).min(PI),
                    );
                    if widen == 1 {
                        self.stats.widened += 1;
                    }
                    let found = self.search(mapper, &points, &predicted, window)?;
                    fallback.score = fallback.score.max(found.fraction);
                    fallback.window_m = window.0;
                    fallback.window_deg = window.1.to_degrees();
                    if found.fraction >= c.min_score {
                        // Only matches that were used count, not the searches that
                        // fell short of the minimum score.
                        match found.surface {
                            Surface::Peak => {}
                            Surface::Ridge { .. } => self.stats.ridges += 1,
                            Surface::Plateau => self.stats.plateaus += 1,
                        }
                        matched = Some(found.pose);
                        break;
                    }
                }
            }
        }
        let pose = match matched {
            Some(pose) => {
                self.stats.matched += 1;
                pose
            }
            None => {
                self.stats.fell_back += 1;
                if self.fallbacks.len() < MAX_KEPT_FALLBACKS {
                    self.fallbacks.push(fallback);
                }
                predicted
            }
        };
        let mut placed = scan.clone();
        placed.pose = pose;
        mapper.insert_scan(&placed)?;
        self.stats.scans += 1;
        self.last = Some((scan.pose, pose));
        Ok(pose)
    }

    fn points(&self, mapper: &Mapper, scan: &Scan) -> Vec<(f64, f64)> {
        scan_points(mapper, scan, &self.config)
    }

    fn pyramid(&mut self, mapper: &Mapper) -> &mut LookupPyramid {
        let res = mapper.config().resolution;
        let config = &self.config;
        // One hit's worth of evidence already makes a wall: a cell seen occupied once
        // scores as much as one seen a hundred times, so a scan matches a map made of few
        // scans as well as an old one.
        let saturation = mapper.quantizer().model().hit;
        self.pyramid.get_or_insert_with(|| {
            let sigma = config.smear_m / res;
            let radius = (2.0 * sigma).ceil().min(16.0) as u32;
            LookupPyramid::new(config.levels, radius, sigma, saturation)
        })
    }

    /// The best pose of a scan's robot-frame `points` within `window` (metres,
    /// radians) of `predicted`.
    fn search(
        &mut self,
        mapper: &mut Mapper,
        points: &[(f64, f64)],
        predicted: &Pose2,
        window: (f64, f64),
    ) -> Result<Found> {
        self.pyramid(mapper);
        let pyramid = self.pyramid.as_mut().expect("made above");
        pyramid.update(mapper)?;
        let pyramid = self.pyramid.as_ref().expect("made above");
        let grid = mapper.grid();
        let res = grid.resolution();
        let c = &self.config;
        let steps = (window.1 / c.angular_step_rad).round() as i32;
        let angles: Vec<f64> = (-steps..=steps)
            .map(|j| f64::from(j) * c.angular_step_rad)
            .collect();
        let scans = discretize(points, predicted, &angles, (0.0, 0.0), &grid)?;
        let window = (window.0 / res).round() as i32;
        let center = steps as u32;
        let prior = PriorCost::new(c, points.len(), res);
        let Some((best, best_score)) = branch_and_bound(
            mapper,
            pyramid,
            &scans,
            window,
            center,
            Acceptance {
                // No floor: the best is wanted even below the minimum score, to say
                // how far below it was.
                floor: 0,
                cost: &|rotation, x, y| prior.of(angles[rotation as usize].abs(), x, y),
            },
            &mut self.stats.candidates,
        )?
        else {
            return Ok(Found {
                pose: *predicted,
                fraction: 0.0,
                surface: Surface::Peak,
            });
        };
        // Sub-cell and half-step refinement around the winner, at level 0.
        let theta = angles[best.rotation as usize];
        let sub = c.subcell_steps as i32;
        let half_sub = sub / 2;
        // Each variant: angle offset in half steps, sub-cell shift in 1/sub cells.
        let mut variants = Vec::new();
        for half_steps in [0i32, -1, 1] {
            for v in -half_sub..=half_sub {
                for u in -half_sub..=half_sub {
                    variants.push((half_steps, u, v));
                }
            }
        }
        let mut refined = DiscretizedScans {
            offsets: vec![0],
            points: Vec::new(),
        };
        let shift_m = |cells: i32, sub_steps: i32| {
            (f64::from(cells) + f64::from(sub_steps) / f64::from(sub)) * res
        };
        let angle = |half_steps: i32| theta + 0.5 * f64::from(half_steps) * c.angular_step_rad;
        for &(h, u, v) in &variants {
            let shift = (shift_m(best.dx, u), shift_m(best.dy, v));
            let one = discretize(points, predicted, &[angle(h)], shift, &grid)?;
            refined.points.extend_from_slice(&one.points);
            refined.offsets.push(refined.points.len() as u32);
        }
        let candidates: Vec<Candidate> = (0..variants.len() as u32)
            .map(|rotation| Candidate {
                rotation,
                dx: 0,
                dy: 0,
            })
            .collect();
        let raw = mapper.score_candidates_in(0, pyramid.level(0), &refined, &candidates)?;
        self.stats.candidates += candidates.len() as u64;
        let scores: Vec<u32> = variants
            .iter()
            .zip(&raw)
            .map(|(&(h, u, v), &score)| {
                let cells = |whole: i32, sub_steps: i32| {
                    let at = f64::from(whole) + f64::from(sub_steps) / f64::from(sub);
                    (at, at)
                };
                score.saturating_sub(prior.of(angle(h).abs(), cells(best.dx, u), cells(best.dy, v)))
            })
            .collect();
        // The highest score; among equals the variant nearest the whole-cell winner
        // (variant 0 is the winner itself, so a tie never moves it).
        let pick = (0..variants.len())
            .min_by_key(|&i| {
                let (h, u, v) = variants[i];
                (std::cmp::Reverse(scores[i]), h.abs(), u * u + v * v, i)
            })
            .expect("candidates");
        let (h, u, v) = variants[pick];
        let refined_score = raw[pick];
        // Where the peak lies between the winner and its neighbours, in steps of each
        // axis (host arithmetic on integer scores, so the same on both backends).
        let (mut fh, mut fu, mut fv) = (0.0, 0.0, 0.0);
        if c.interpolate_peak {
            let score_of = |key: (i32, i32, i32)| {
                variants
                    .iter()
                    .position(|&k| k == key)
                    .map(|i| i64::from(scores[i]))
            };
            let peak = |below: Option<i64>, above: Option<i64>| {
                let (Some(below), Some(above)) = (below, above) else {
                    return 0.0;
                };
                parabola_peak(below, i64::from(scores[pick]), above)
            };
            fh = peak(score_of((h - 1, u, v)), score_of((h + 1, u, v)));
            fu = peak(score_of((h, u - 1, v)), score_of((h, u + 1, v)));
            fv = peak(score_of((h, u, v - 1)), score_of((h, u, v + 1)));
        }
        let sub_m = res / f64::from(sub);
        let mut shift = (
            shift_m(best.dx, u) + fu * sub_m,
            shift_m(best.dy, v) + fv * sub_m,
        );
        let mut surface = Surface::Peak;
        if c.keep_odometry_along_ridges {
            surface = surface::probe(mapper, pyramid.level(0), &scans, &best, best_score)?;
            self.stats.candidates += surface::PROBE_DIRECTIONS as u64;
            match surface {
                Surface::Peak => {}
                // Only the part of the shift across the ridge is the scan's evidence.
                Surface::Ridge { axis } => {
                    let (ny, nx) = (axis + std::f64::consts::FRAC_PI_2).sin_cos();
                    let across = shift.0 * nx + shift.1 * ny;
                    shift = (across * nx, across * ny);
                }
                Surface::Plateau => shift = (0.0, 0.0),
            }
        }
        Ok(Found {
            pose: Pose2::new(
                predicted.x + shift.0,
                predicted.y + shift.1,
                predicted.theta + angle(h) + fh * 0.5 * c.angular_step_rad,
            ),
            fraction: f64::from(refined_score) / (points.len() as f64 * 65535.0),
            surface,
        })
    }
}

/// The offset, in steps, of the top of the parabola through the scores one step below,
/// at and one step above a maximum: within ±0.5, and 0 where the three are not strictly
/// concave (a plateau leaves the winner where it is).
pub(super) fn parabola_peak(below: i64, at: i64, above: i64) -> f64 {
    let curvature = below - 2 * at + above;
    if curvature >= 0 || below > at || above > at {
        return 0.0;
    }
    (0.5 * (below - above) as f64 / curvature as f64).clamp(-0.5, 0.5)
}

/// What a candidate's distance from the prediction costs, in score units (host
/// arithmetic, rounded once: both backends subtract the same integers).
pub(super) struct PriorCost {
    per_cell: f64,
    per_rad: f64,
}

impl PriorCost {
    pub(super) fn new(config: &MatcherConfig, points: usize, resolution: f64) -> PriorCost {
        let perfect = points as f64 * 65535.0;
        PriorCost {
            per_cell: config.translation_cost_per_m * resolution * perfect,
            per_rad: config.rotation_cost_per_rad * perfect,
        }
    }

    /// The least cost over a turn of `turn` radians and the shifts `x.0..=x.1`,
    /// `y.0..=y.1` cells.
    pub(super) fn of(&self, turn: f64, x: (f64, f64), y: (f64, f64)) -> u32 {
        let nearest = |(lo, hi): (f64, f64)| {
            if lo <= 0.0 && hi >= 0.0 {
                0.0
            } else {
                lo.abs().min(hi.abs())
            }
        };
        let shift = nearest(x).hypot(nearest(y));
        (self.per_cell * shift + self.per_rad * turn)
            .floor()
            .min(f64::from(u32::MAX)) as u32
    }
}

/// The hit points of `scan` in the robot frame (host trigonometry).
pub(super) fn scan_points(mapper: &Mapper, scan: &Scan, config: &MatcherConfig) -> Vec<(f64, f64)> {
    let Some(sensor) = mapper.config().robot.sensors.get(scan.sensor) else {
        return Vec::new();
    };
    let BeamLayout::Fan {
        start, increment, ..
    } = &sensor.layout
    else {
        // A ring of single beams is too sparse to match.
        return Vec::new();
    };
    let (start, increment) = scan
        .layout
        .map_or((*start, *increment), |l| (l.start, l.increment));
    let max_range = match scan.line_max_range {
        Some(m) if m.is_finite() && m > 0.0 => m.min(sensor.max_range),
        _ => sensor.max_range,
    };
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(scan.ranges.len());
    let spacing2 = config.point_spacing_m.powi(2);
    for (i, r) in scan.ranges.iter().enumerate() {
        let Some(r) = r else { continue };
        let r = f64::from(*r);
        if !(r.is_finite() && r > 0.0 && r >= sensor.min_range && r < max_range) {
            continue;
        }
        let dir = start + i as f64 * increment;
        if let Some(sel) = &sensor.select {
            if wrap_angle(sensor.mount.theta + dir - sel.center).abs() > sel.width / 2.0 {
                continue;
            }
        }
        let p = sensor
            .mount
            .compose(&Pose2::new(r * dir.cos(), r * dir.sin(), 0.0));
        if let Some(&(lx, ly)) = out.last() {
            if spacing2 > 0.0 && (p.x - lx).powi(2) + (p.y - ly).powi(2) < spacing2 {
                continue;
            }
        }
        out.push((p.x, p.y));
    }
    out
}

/// The cells the robot-frame `points` fall in, once per angle offset, with the robot at
/// `pose` rotated by that offset and moved by `shift` metres.
pub(super) fn discretize(
    points: &[(f64, f64)],
    pose: &Pose2,
    angles: &[f64],
    shift: (f64, f64),
    grid: &crate::GridGeometry,
) -> Result<DiscretizedScans> {
    let mut out = DiscretizedScans {
        offsets: Vec::with_capacity(angles.len() + 1),
        points: Vec::with_capacity(points.len() * angles.len()),
    };
    out.offsets.push(0);
    for &a in angles {
        let (s, c) = (pose.theta + a).sin_cos();
        let (ox, oy) = (pose.x + shift.0, pose.y + shift.1);
        for &(px, py) in points {
            let (x, y) = (ox + c * px - s * py, oy + s * px + c * py);
            let cell = grid.cell_of(x, y).ok_or_else(|| {
                Error::OutOfRange(format!(
                    "scan point ({x}, {y}) m is outside the map's extent"
                ))
            })?;
            out.points.push([cell.0, cell.1]);
        }
        out.offsets.push(out.points.len() as u32);
    }
    Ok(out)
}

/// What a leaf must reach and what leaving the prediction costs it.
pub(super) struct Acceptance<'a> {
    /// The least (cost-reduced) score a leaf may win with.
    pub floor: u32,
    /// The least cost of a rotation index and a block of shifts (cells, inclusive).
    pub cost: &'a dyn Fn(u32, (f64, f64), (f64, f64)) -> u32,
}

/// Nodes expanded together: their children are scored in one call per level, so a
/// backend gets batches worth dispatching rather than four candidates at a time.
const WAVE_NODES: usize = 64;

/// Branch and bound over the whole-cell shifts `-window..=window` of every rotation:
/// the best leaf (exact level-0 score) at or above `floor`, and its score.
///
/// Best first, in waves: the [`WAVE_NODES`] open nodes with the highest bounds are
/// expanded together. A node is pruned only when its bound is strictly below the best
/// score found, so every leaf that ties for the best is scored whatever the visiting
/// order, and the winner is [`best_candidate`](super::best_candidate)'s among them: the result is that of an
/// exhaustive search.
pub(super) fn branch_and_bound(
    mapper: &mut Mapper,
    pyramid: &LookupPyramid,
    scans: &DiscretizedScans,
    window: i32,
    center_rotation: u32,
    accept: Acceptance<'_>,
    scored: &mut u64,
) -> Result<Option<(Candidate, u32)>> {
    let Acceptance { floor, cost } = accept;
    let top = pyramid.level_count() - 1;
    // A node at `level` stands for the shifts `d..d + 2^level` (within the window); its
    // bound loses the least cost among them, so it stays a bound.
    let penalized = |level: usize, c: &Candidate, bound: u32| {
        let span = |d: i32| (f64::from(d), f64::from((d + (1 << level) - 1).min(window)));
        bound.saturating_sub(cost(c.rotation, span(c.dx), span(c.dy)))
    };
    let step = 1i32 << top;
    let mut roots = Vec::new();
    for rotation in 0..scans.rotations() as u32 {
        let mut dy = -window;
        while dy <= window {
            let mut dx = -window;
            while dx <= window {
                roots.push(Candidate { rotation, dx, dy });
                dx += step;
            }
            dy += step;
        }
    }
    let bounds = mapper.score_candidates_in(top, pyramid.level(top), scans, &roots)?;
    *scored += roots.len() as u64;
    let mut open: Vec<(usize, Candidate, u32)> = roots
        .iter()
        .zip(&bounds)
        .map(|(c, b)| (top, *c, penalized(top, c, *b)))
        .collect();
    let mut best: Option<(Candidate, u32)> = None;
    let key = |c: &Candidate, bound: u32| {
        let turn = (i64::from(c.rotation) - i64::from(center_rotation)).unsigned_abs();
        let shift = i64::from(c.dx).pow(2) + i64::from(c.dy).pow(2);
        (
            std::cmp::Reverse(bound),
            turn,
            shift,
            c.rotation,
            c.dy,
            c.dx,
        )
    };
    loop {
        // Leaves settle the best so far; then everything below it goes.
        for &(level, node, bound) in &open {
            if level == 0 && bound >= best.map_or(floor, |(_, s)| s) {
                best = match best {
                    Some((b, s)) if s == bound && key(&b, s) < key(&node, bound) => Some((b, s)),
                    _ => Some((node, bound)),
                };
            }
        }
        let floor_now = best.map_or(floor, |(_, s)| s);
        open.retain(|&(level, _, bound)| level > 0 && bound >= floor_now);
        if open.is_empty() {
            return Ok(best);
        }
        open.sort_unstable_by_key(|(_, c, b)| key(c, *b));
        let wave: Vec<(usize, Candidate, u32)> = open.drain(..open.len().min(WAVE_NODES)).collect();
        for level in (1..=top).rev() {
            let half = 1i32 << (level - 1);
            let mut children = Vec::new();
            for (_, node, _) in wave.iter().filter(|(l, _, _)| *l == level) {
                for (ox, oy) in [(0, 0), (half, 0), (0, half), (half, half)] {
                    let (dx, dy) = (node.dx + ox, node.dy + oy);
                    if dx <= window && dy <= window {
                        children.push(Candidate {
                            rotation: node.rotation,
                            dx,
                            dy,
                        });
                    }
                }
            }
            if children.is_empty() {
                continue;
            }
            let scores = mapper.score_candidates_in(
                level - 1,
                pyramid.level(level - 1),
                scans,
                &children,
            )?;
            *scored += children.len() as u64;
            open.extend(
                children
                    .into_iter()
                    .zip(scores)
                    .map(|(c, b)| (level - 1, c, penalized(level - 1, &c, b))),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parabola_peak;

    #[test]
    fn the_interpolated_peak_lies_between_the_neighbours() {
        // y = 10 - (x - 0.25)^2, scaled to integers: the top at +0.25.
        let y = |x: f64| (1000.0 * (10.0 - (x - 0.25f64).powi(2))).round() as i64;
        assert!((parabola_peak(y(-1.0), y(0.0), y(1.0)) - 0.25).abs() < 1e-9);
        assert_eq!(parabola_peak(5, 5, 5), 0.0, "a plateau stays");
        assert_eq!(parabola_peak(7, 5, 1), 0.0, "not a maximum");
        assert_eq!(parabola_peak(5, 7, 7), 0.5);
        assert_eq!(parabola_peak(0, 7, 7), 0.5);
    }
}
