//! Loop closure for a whole log: a deterministic pose graph over scan-to-submap
//! constraints, after the incremental matcher ([`super::Localizer`]) has run.
//!
//! Scan-to-map matching is accurate between nearby scans but drifts around a long loop,
//! and when the robot comes back with more drift than the search window it maps the same
//! wall twice. So, as graph mappers do (Kümmerle et al. 2009's "graph mapping"; Hess et
//! al. 2016, Cartographer's global optimization):
//!
//! 1. keyframes are picked along the matched trajectory (every so many metres or
//!    degrees), and consecutive runs of them become submaps, each a small map of its
//!    keyframes' scans with its own lookup pyramid;
//! 2. every keyframe is matched, with a wide window, against each older submap (not its
//!    own neighbours) whose area holds it: a match above a high score is a loop
//!    constraint between the keyframe and the submap's first keyframe;
//! 3. the graph — consecutive keyframes tied by the matched motions, plus the loop
//!    constraints — is optimized by Gauss-Newton (conjugate gradients on the normal
//!    equations; a Huber kernel on loop constraints so a wrong match cannot pull the
//!    trajectory apart), all in host `f64` in a fixed order;
//! 4. every scan takes its keyframe's optimized pose composed with its matched offset
//!    from that keyframe, and the map is made again from those poses.
//!
//! The matching goes through [`Mapper::score_candidates`] like the incremental matcher's,
//! so the graph, and the map, are the same on both backends.

use super::localizer::{branch_and_bound, discretize, scan_points, Acceptance};
use super::lookup::LookupPyramid;
use super::surface::{self, Surface};
use super::{between, MatcherConfig};
use crate::error::{Error, Result};
use crate::scan::{wrap_angle, Pose2, Scan};
use crate::{Mapper, MapperConfig};

/// The range of the scans a submap is made of, metres: loop matches need the walls near
/// the robot, and a shorter range keeps every submap's grids small.
const SUBMAP_RANGE_M: f64 = 15.0;

/// Settings of loop closure; [`LoopClosureConfig::default`] documents the defaults.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct LoopClosureConfig {
    /// A new keyframe after this much travel, metres (default 0.5).
    pub keyframe_distance_m: f64,
    /// ... or this much turning, radians (default 10°).
    pub keyframe_angle_rad: f64,
    /// Keyframes per submap (default 30).
    pub submap_keyframes: usize,
    /// Half-width of the loop search window, metres (default 1.5).
    pub window_m: f64,
    /// Half-width of the loop search's rotation window, radians (default 10°).
    pub angular_window_rad: f64,
    /// The least score (a fraction, as [`MatcherConfig::min_score`]) of a loop
    /// constraint (default 0.6).
    pub min_score: f64,
    /// Standard deviation of a constraint's translation, metres (default 0.05).
    pub sigma_m: f64,
    /// Standard deviation of a constraint's rotation, radians (default 1°).
    pub sigma_rad: f64,
    /// Gauss-Newton iterations (default 10).
    pub iterations: usize,
}

impl Default for LoopClosureConfig {
    fn default() -> Self {
        LoopClosureConfig {
            keyframe_distance_m: 0.5,
            keyframe_angle_rad: 10f64.to_radians(),
            submap_keyframes: 30,
            window_m: 1.5,
            angular_window_rad: 10f64.to_radians(),
            min_score: 0.6,
            sigma_m: 0.05,
            sigma_rad: 1f64.to_radians(),
            iterations: 10,
        }
    }
}

/// What loop closure did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LoopStats {
    /// Keyframes of the graph.
    pub keyframes: u64,
    /// Submaps keyframes were matched against.
    pub submaps: u64,
    /// Loop constraints found (matches above the minimum score).
    pub loops: u64,
    /// Candidates scored while searching for them.
    pub candidates: u64,
    /// Matches above the minimum score left out because the score surface around them
    /// is flat in every direction (nothing there fixes the pose).
    pub ambiguous: u64,
}

/// A constraint: the pose of node `b` in the frame of node `a`, with the square root
/// of its information (rows whiten the error `[x, y, θ]` expressed in `b`'s frame).
struct Edge {
    a: usize,
    b: usize,
    z: Pose2,
    robust: bool,
    sqrt_info: [[f64; 3]; 3],
}

struct Submap {
    pyramid: LookupPyramid,
    /// Keyframe indices `first..last` (exclusive).
    first: usize,
    last: usize,
    /// Extent of the keyframe positions, metres, grown by the search window.
    lo: (f64, f64),
    hi: (f64, f64),
}

/// Corrects `poses` (the matched pose of every scan of `scans`, in order) by loop
/// closure and returns the corrected poses. `config` is the map's configuration, used
/// for the submaps.
pub fn close_loops(
    config: &MapperConfig,
    matcher: &MatcherConfig,
    loops: &LoopClosureConfig,
    scans: &[Scan],
    poses: &[Pose2],
) -> Result<(Vec<Pose2>, LoopStats)> {
    if scans.len() != poses.len() {
        return Err(Error::Config("one pose per scan".into()));
    }
    let mut stats = LoopStats::default();
    if scans.is_empty() {
        return Ok((Vec::new(), stats));
    }
    // Keyframes.
    let mut keys = vec![0usize];
    for (i, p) in poses.iter().enumerate().skip(1) {
        let last = &poses[*keys.last().expect("one")];
        let d = between(last, p);
        if d.x.hypot(d.y) >= loops.keyframe_distance_m || d.theta.abs() >= loops.keyframe_angle_rad
        {
            keys.push(i);
        }
    }
    stats.keyframes = keys.len() as u64;
    let res = config.resolution;
    let saturation_of = |m: &Mapper| m.quantizer().model().hit;
    let sigma = matcher.smear_m / res;
    let radius = (2.0 * sigma).ceil().min(16.0) as u32;
    let levels = levels_for(loops.window_m / res);
    // Submaps.
    let per = loops.submap_keyframes.max(2);
    // Submaps need only what is near their keyframes: a shorter range keeps them small.
    let mut sub_config = config.clone();
    let near = sub_config
        .robot
        .sensors
        .iter()
        .map(|s| s.max_range)
        .fold(0.0, f64::max);
    sub_config.robot.set_max_range(near.min(SUBMAP_RANGE_M));
    // One mapper scores every loop candidate (any backend's scores are the same).
    let mut scorer = Mapper::new(config.clone())?;
    let mut submaps = Vec::new();
    let mut first = 0;
    while first < keys.len() {
        let last = (first + per).min(keys.len());
        let mut m = Mapper::new(sub_config.clone())?;
        let mut lo = (f64::INFINITY, f64::INFINITY);
        let mut hi = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for &k in &keys[first..last] {
            let mut s = scans[k].clone();
            s.pose = poses[k];
            m.insert_scan(&s)?;
            lo = (lo.0.min(s.pose.x), lo.1.min(s.pose.y));
            hi = (hi.0.max(s.pose.x), hi.1.max(s.pose.y));
        }
        let mut pyramid = LookupPyramid::new(levels, radius, sigma, saturation_of(&m));
        pyramid.set_margin_tiles(1);
        pyramid.update(&mut m)?;
        pyramid.freeze();
        let grow = loops.window_m;
        submaps.push(Submap {
            pyramid,
            first,
            last,
            lo: (lo.0 - grow, lo.1 - grow),
            hi: (hi.0 + grow, hi.1 + grow),
        });
        first = last;
    }
    stats.submaps = submaps.len() as u64;
    // Constraints: consecutive keyframes, then loops.
    let mut edges: Vec<Edge> = keys
        .windows(2)
        .enumerate()
        .map(|(n, w)| Edge {
            a: n,
            b: n + 1,
            z: between(&poses[w[0]], &poses[w[1]]),
            robust: false,
            sqrt_info: diagonal_sqrt_info(loops),
        })
        .collect();
    let steps = (loops.angular_window_rad / matcher.angular_step_rad).round() as i32;
    let angles: Vec<f64> = (-steps..=steps)
        .map(|j| f64::from(j) * matcher.angular_step_rad)
        .collect();
    let window = (loops.window_m / res).round() as i32;
    for (n, &k) in keys.iter().enumerate() {
        let p = poses[k];
        let mut points = None;
        for sm in &mut submaps {
            // Only older submaps that are not the keyframe's own neighbours.
            if sm.last + per > n {
                continue;
            }
            if !(p.x >= sm.lo.0 && p.x <= sm.hi.0 && p.y >= sm.lo.1 && p.y <= sm.hi.1) {
                continue;
            }
            let pts = points.get_or_insert_with(|| scan_points(&scorer, &scans[k], matcher));
            if pts.len() < 10 {
                break;
            }
            let discretized = discretize(pts, &p, &angles, (0.0, 0.0), &scorer.grid())?;
            let floor = (loops.min_score * pts.len() as f64 * 65535.0).ceil() as u32;
            let found = branch_and_bound(
                &mut scorer,
                &sm.pyramid,
                &discretized,
                window,
                steps as u32,
                Acceptance {
                    floor,
                    cost: &|_, _, _| 0,
                },
                &mut stats.candidates,
            )?;
            if let Some((c, score)) = found {
                let matched = Pose2::new(
                    p.x + f64::from(c.dx) * res,
                    p.y + f64::from(c.dy) * res,
                    p.theta + angles[c.rotation as usize],
                );
                let surface =
                    surface::probe(&mut scorer, sm.pyramid.level(0), &discretized, &c, score)?;
                stats.candidates += surface::PROBE_DIRECTIONS as u64;
                let Some(sqrt_info) = loop_sqrt_info(loops, surface, matched.theta) else {
                    stats.ambiguous += 1;
                    continue;
                };
                let anchor = keys[sm.first];
                edges.push(Edge {
                    a: sm.first,
                    b: n,
                    z: between(&poses[anchor], &matched),
                    robust: true,
                    sqrt_info,
                });
                stats.loops += 1;
            }
        }
    }
    // Optimize.
    let mut x: Vec<Pose2> = keys.iter().map(|&k| poses[k]).collect();
    if stats.loops > 0 {
        optimize(&mut x, &edges, loops);
    }
    // Every scan follows its keyframe.
    let mut out = Vec::with_capacity(poses.len());
    let mut n = 0;
    for (i, p) in poses.iter().enumerate() {
        while n + 1 < keys.len() && keys[n + 1] <= i {
            n += 1;
        }
        let k = keys[n];
        out.push(x[n].compose(&between(&poses[k], p)));
    }
    Ok((out, stats))
}

/// The square root of the information of a constraint with the configured standard
/// deviations in every direction.
fn diagonal_sqrt_info(c: &LoopClosureConfig) -> [[f64; 3]; 3] {
    [
        [1.0 / c.sigma_m, 0.0, 0.0],
        [0.0, 1.0 / c.sigma_m, 0.0],
        [0.0, 0.0, 1.0 / c.sigma_rad],
    ]
}

/// The information of a loop match from the score surface around it: full where the
/// score falls off in every direction, none along a ridge's axis (a corridor's), so a
/// loop closed in a corridor fixes the pose across it and not along it; `None` on a
/// plateau. `heading` is the matched pose's: the error is expressed in that frame.
fn loop_sqrt_info(c: &LoopClosureConfig, surface: Surface, heading: f64) -> Option<[[f64; 3]; 3]> {
    match surface {
        Surface::Peak => Some(diagonal_sqrt_info(c)),
        Surface::Plateau => None,
        Surface::Ridge { axis } => {
            let across = axis + std::f64::consts::FRAC_PI_2 - heading;
            let w = 1.0 / c.sigma_m;
            Some([
                [w * across.cos(), w * across.sin(), 0.0],
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 1.0 / c.sigma_rad],
            ])
        }
    }
}

/// Levels such that the coarsest stands for about the whole window.
fn levels_for(window_cells: f64) -> u32 {
    let mut levels = 1;
    while f64::from(1u32 << (levels - 1)) < window_cells && levels < 8 {
        levels += 1;
    }
    levels
}

/// The whitened error of `z` at poses `xa`, `xb`.
fn residual(xa: &Pose2, xb: &Pose2, z: &Pose2, w: &[[f64; 3]; 3]) -> [f64; 3] {
    let e = between(z, &between(xa, xb));
    mat_vec(w, &[e.x, e.y, wrap_angle(e.theta)])
}

fn nudge(p: &Pose2, k: usize, h: f64) -> Pose2 {
    let mut q = *p;
    match k {
        0 => q.x += h,
        1 => q.y += h,
        _ => q.theta += h,
    }
    q
}

/// Gauss-Newton over the keyframe poses, node 0 held fixed.
// Small fixed-size blocks read clearest with index loops.
#[allow(clippy::needless_range_loop)]
fn optimize(x: &mut [Pose2], edges: &[Edge], c: &LoopClosureConfig) {
    let n = x.len();
    let huber = 3.0;
    for _ in 0..c.iterations {
        // Normal equations: block-sparse H (diagonal blocks and one block per edge).
        let mut diag = vec![[[0.0f64; 3]; 3]; n];
        let mut off: Vec<(usize, usize, [[f64; 3]; 3])> = Vec::with_capacity(edges.len());
        let mut g = vec![[0.0f64; 3]; n];
        for e in edges {
            let w = &e.sqrt_info;
            let r = residual(&x[e.a], &x[e.b], &e.z, w);
            let norm = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            let scale = if e.robust && norm > huber {
                huber / norm
            } else {
                1.0
            };
            let h = 1e-6;
            let mut ja = [[0.0; 3]; 3]; // ja[k] = d r / d xa_k
            let mut jb = [[0.0; 3]; 3];
            for k in 0..3 {
                let (p, m) = (nudge(&x[e.a], k, h), nudge(&x[e.a], k, -h));
                let (rp, rm) = (
                    residual(&p, &x[e.b], &e.z, w),
                    residual(&m, &x[e.b], &e.z, w),
                );
                for i in 0..3 {
                    ja[k][i] = (rp[i] - rm[i]) / (2.0 * h);
                }
                let (p, m) = (nudge(&x[e.b], k, h), nudge(&x[e.b], k, -h));
                let (rp, rm) = (
                    residual(&x[e.a], &p, &e.z, w),
                    residual(&x[e.a], &m, &e.z, w),
                );
                for i in 0..3 {
                    jb[k][i] = (rp[i] - rm[i]) / (2.0 * h);
                }
            }
            let dot = |u: &[f64; 3], v: &[f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
            let mut hab = [[0.0; 3]; 3];
            for k in 0..3 {
                g[e.a][k] += scale * dot(&ja[k], &r);
                g[e.b][k] += scale * dot(&jb[k], &r);
                for l in 0..3 {
                    diag[e.a][k][l] += scale * dot(&ja[k], &ja[l]);
                    diag[e.b][k][l] += scale * dot(&jb[k], &jb[l]);
                    hab[k][l] = scale * dot(&ja[k], &jb[l]);
                }
            }
            off.push((e.a, e.b, hab));
        }
        for k in 0..3 {
            diag[0][k][k] += 1e12;
        }
        let apply = |v: &[[f64; 3]], out: &mut Vec<[f64; 3]>| {
            for (i, o) in out.iter_mut().enumerate() {
                *o = mat_vec(&diag[i], &v[i]);
            }
            for &(a, b, ref m) in &off {
                let ab = mat_vec(m, &v[b]);
                let ba = mat_t_vec(m, &v[a]);
                for k in 0..3 {
                    out[a][k] += ab[k];
                    out[b][k] += ba[k];
                }
            }
        };
        // Solve H dx = -g by Jacobi-preconditioned conjugate gradients.
        let precond: Vec<[f64; 3]> = diag
            .iter()
            .map(|d| {
                [
                    1.0 / d[0][0].max(1e-12),
                    1.0 / d[1][1].max(1e-12),
                    1.0 / d[2][2].max(1e-12),
                ]
            })
            .collect();
        let mut dx = vec![[0.0f64; 3]; n];
        let mut r: Vec<[f64; 3]> = g.iter().map(|v| [-v[0], -v[1], -v[2]]).collect();
        let mut z: Vec<[f64; 3]> = r
            .iter()
            .zip(&precond)
            .map(|(a, p)| [a[0] * p[0], a[1] * p[1], a[2] * p[2]])
            .collect();
        let mut p = z.clone();
        let dotv = |a: &[[f64; 3]], b: &[[f64; 3]]| -> f64 {
            a.iter()
                .zip(b)
                .map(|(u, v)| u[0] * v[0] + u[1] * v[1] + u[2] * v[2])
                .sum()
        };
        let mut rz = dotv(&r, &z);
        let start = rz;
        let mut hp = vec![[0.0f64; 3]; n];
        for _ in 0..(3 * n).min(2000) {
            if rz <= start * 1e-16 {
                break;
            }
            apply(&p, &mut hp);
            let alpha = rz / dotv(&p, &hp).max(1e-300);
            for i in 0..n {
                for k in 0..3 {
                    dx[i][k] += alpha * p[i][k];
                    r[i][k] -= alpha * hp[i][k];
                }
            }
            for i in 0..n {
                for k in 0..3 {
                    z[i][k] = r[i][k] * precond[i][k];
                }
            }
            let rz_new = dotv(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                for k in 0..3 {
                    p[i][k] = z[i][k] + beta * p[i][k];
                }
            }
        }
        let mut step = 0.0f64;
        for (xi, d) in x.iter_mut().zip(&dx) {
            xi.x += d[0];
            xi.y += d[1];
            xi.theta += d[2];
            step = step.max(d[0].abs()).max(d[1].abs());
        }
        if step < 1e-5 {
            break;
        }
    }
}

fn mat_vec(m: &[[f64; 3]; 3], v: &[f64; 3]) -> [f64; 3] {
    // m[k][l] pairs variable k of the first node with variable l of the second.
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

fn mat_t_vec(m: &[[f64; 3]; 3], v: &[f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}
