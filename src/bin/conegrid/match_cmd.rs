//! Localization on the command line: the `--match` flags, mapping a log scan by scan
//! through the library's `Localizer`, `--poses-out`, `score-poses` and `bench --match`.

use anyhow::{bail, Context, Result};
use clap::Args;
use conegrid::backend::BackendChoice;
use conegrid::io::trajectory;
use conegrid::job::{self, Input, Localization};
use conegrid::matching::{
    Fallback, FallbackReason, LoopClosureConfig, LoopStats, MatchStats, MatcherConfig,
};
use conegrid::scan::Scan;
use conegrid::{Mapper, MapperConfig};
use std::path::PathBuf;
use std::time::Instant;

/// The matcher's flags; their defaults are `MatcherConfig::default()`'s.
#[derive(Args, Debug, Clone)]
pub struct MatchArgs {
    /// Correct each scan's pose by scan-to-map matching against the map built so far
    /// (the log's poses are taken as odometry).
    #[arg(long = "match")]
    pub enabled: bool,
    /// Half-width of the translation search window, metres.
    #[arg(long, value_name = "M", default_value_t = MatcherConfig::default().linear_window_m)]
    pub match_window: f64,
    /// Half-width of the rotation search window, degrees.
    #[arg(long, value_name = "DEG", default_value_t = MatcherConfig::default().angular_window_rad.to_degrees())]
    pub match_angular_window: f64,
    /// Step between candidate angles, degrees.
    #[arg(long, value_name = "DEG", default_value_t = MatcherConfig::default().angular_step_rad.to_degrees())]
    pub match_angular_step: f64,
    /// Lookup levels of the branch-and-bound search (1: exhaustive).
    #[arg(long, value_name = "N", default_value_t = MatcherConfig::default().levels)]
    pub match_levels: u32,
    /// Standard deviation of the likelihood smear, metres.
    #[arg(long, value_name = "M", default_value_t = MatcherConfig::default().smear_m)]
    pub match_smear: f64,
    /// Minimum score (fraction of a perfect match) to use a match; below it the scan
    /// goes in at the odometry prediction.
    #[arg(long, value_name = "F", default_value_t = MatcherConfig::default().min_score)]
    pub match_min_score: f64,
    /// What leaving the odometry prediction costs, as a fraction of a perfect score per
    /// metre of shift (Cartographer's `translation_delta_cost_weight`).
    #[arg(long, value_name = "F", default_value_t = MatcherConfig::default().translation_cost_per_m)]
    pub match_translation_cost: f64,
    /// ... and per radian of turn.
    #[arg(long, value_name = "F", default_value_t = MatcherConfig::default().rotation_cost_per_rad)]
    pub match_rotation_cost: f64,
    /// How many times the search windows double when no candidate reaches the minimum
    /// score, before the scan falls back to odometry.
    #[arg(long, value_name = "N", default_value_t = MatcherConfig::default().widen_steps)]
    pub match_widen: u32,
    /// Let a match whose scores stay up along one axis (a corridor) move the pose along
    /// it too, instead of keeping the odometry's guess there.
    #[arg(long)]
    pub no_match_ridges: bool,
    /// End the search at the winner itself, not at the top of the parabola through its
    /// and its neighbours' scores (the interpolated peak, Olson 2009).
    #[arg(long)]
    pub no_match_interpolation: bool,
    /// With --match: no loop closure (by default, after matching, a pose graph over
    /// scan-to-submap loop constraints corrects the drift and the map is made again).
    #[arg(long)]
    pub no_loop_closure: bool,
}

impl MatchArgs {
    /// The validated matcher settings.
    pub fn to_config(&self) -> Result<MatcherConfig> {
        let mut c = MatcherConfig::default();
        c.linear_window_m = self.match_window;
        c.angular_window_rad = self.match_angular_window.to_radians();
        c.angular_step_rad = self.match_angular_step.to_radians();
        c.levels = self.match_levels;
        c.smear_m = self.match_smear;
        c.min_score = self.match_min_score;
        c.interpolate_peak = !self.no_match_interpolation;
        c.translation_cost_per_m = self.match_translation_cost;
        c.rotation_cost_per_rad = self.match_rotation_cost;
        c.widen_steps = self.match_widen;
        c.keep_odometry_along_ridges = !self.no_match_ridges;
        c.validate().context("--match-*")?;
        Ok(c)
    }

    /// The job's localization: `None` without `--match`.
    pub fn to_localization(&self) -> Result<Option<Localization>> {
        if !self.enabled {
            return Ok(None);
        }
        Ok(Some(Localization {
            matcher: self.to_config()?,
            loop_closure: (!self.no_loop_closure).then(LoopClosureConfig::default),
        }))
    }
}

/// A sentence on what loop closure did.
pub fn loop_summary(stats: &LoopStats) -> String {
    format!(
        "Loop closure: {} keyframes, {} submaps, {} loop constraints ({} candidates).",
        stats.keyframes, stats.submaps, stats.loops, stats.candidates
    )
}

/// A sentence on what the localizer did.
pub fn summary(stats: &MatchStats) -> String {
    format!(
        "Matched {} of {} scans ({} fell back to odometry, {} searched again in a wider window), {} candidates scored.",
        stats.matched, stats.scans, stats.fell_back, stats.widened, stats.candidates
    )
}

/// How many scans fell back for each reason, and the first few of them: a fallback is a
/// failure, so it is told, never left silent.
pub fn fallback_summary(fallbacks: &[Fallback]) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    if fallbacks.is_empty() {
        return out;
    }
    let count = |r: FallbackReason| fallbacks.iter().filter(|f| f.reason == r).count();
    let _ = writeln!(
        out,
        "Fell back to odometry: {} below the minimum score, {} with no points to match, {} on an empty map (the JSON summary lists each).",
        count(FallbackReason::BelowMinScore),
        count(FallbackReason::NoPoints),
        count(FallbackReason::EmptyMap)
    );
    const SHOWN: usize = 5;
    for f in fallbacks
        .iter()
        .filter(|f| f.reason != FallbackReason::EmptyMap)
        .take(SHOWN)
    {
        let _ = writeln!(out, "  {f}");
    }
    out
}

#[derive(Args, Debug)]
pub struct ScorePosesArgs {
    /// Ground-truth relations: `t1 t2 x y z roll pitch yaw` per line.
    #[arg(value_name = "RELATIONS")]
    pub relations: PathBuf,
    /// The trajectory, TUM text (`t x y z qx qy qz qw`).
    #[arg(value_name = "POSES.tum")]
    pub poses: PathBuf,
    /// One JSON line instead of a sentence.
    #[arg(long)]
    pub json: bool,
}

pub fn run_score_poses(args: &ScorePosesArgs) -> Result<()> {
    let relations = trajectory::read_relations(&args.relations)?;
    let poses = trajectory::read_tum(&args.poses)?;
    let s = trajectory::score_relations(&args.relations, &relations, &poses)?;
    if args.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        let (t, r) = (&s.translation_m, &s.rotation_deg);
        println!(
            "{} relations: translation {:.4} ± {:.4} m (max {:.3} m), rotation {:.3} ± {:.3}° (max {:.2}°)",
            s.relations, t.mean, t.std, t.max, r.mean, r.std, r.max
        );
    }
    Ok(())
}

/// One timed `--match` pass over `scans` on `backend`.
#[derive(serde::Serialize)]
struct MatchBench {
    backend: String,
    scans: u64,
    seconds: f64,
    scans_per_s: f64,
    candidates: u64,
    candidates_per_s: f64,
    fell_back: u64,
}

/// `bench --match`: scans/s and candidates/s of matched mapping, on the CPU and (when
/// one opens) the GPU backend, in one run.
pub fn run_bench(
    config: &MapperConfig,
    matching: &MatchArgs,
    scans: &[Scan],
    json: bool,
) -> Result<()> {
    let mut localization = matching.to_localization()?.unwrap_or_default();
    localization.matcher = matching.to_config()?;
    let input = Input {
        path: "scans".into(),
        scans: scans.to_vec(),
        origins: Vec::new(),
        skipped_bad_lines: 0,
        skip_note: String::new(),
    };
    let mut backends = vec![BackendChoice::Cpu];
    if config.backend != BackendChoice::Cpu {
        backends.push(BackendChoice::Gpu);
    }
    for backend in backends {
        let mut config = config.clone();
        let asked = config.backend.clone();
        config.backend = backend.clone();
        let mut mapper = match Mapper::new(config) {
            Ok(m) => m,
            Err(e) if asked == BackendChoice::Gpu => bail!("--backend gpu: {e}"),
            Err(e) => {
                eprintln!("bench --match: no GPU backend ({e}); CPU only");
                continue;
            }
        };
        let started = Instant::now();
        let report = job::run(
            &mut mapper,
            std::slice::from_ref(&input),
            Some(&localization),
            |_| {},
        )?;
        mapper.map()?;
        let seconds = started.elapsed().as_secs_f64().max(1e-9);
        let st = report.matching.unwrap_or_default();
        let run = MatchBench {
            backend: mapper.backend_note().to_string(),
            scans: st.scans,
            seconds,
            scans_per_s: st.scans as f64 / seconds,
            candidates: st.candidates,
            candidates_per_s: st.candidates as f64 / seconds,
            fell_back: st.fell_back,
        };
        if json {
            println!("{}", serde_json::to_string(&run)?);
        } else {
            println!(
                "{} with --match: {} scans in {:.3} s: {:.1} scans/s, {:.3} M candidates/s ({} candidates, {} fell back)",
                run.backend,
                run.scans,
                run.seconds,
                run.scans_per_s,
                run.candidates_per_s / 1e6,
                run.candidates,
                run.fell_back
            );
        }
    }
    Ok(())
}
