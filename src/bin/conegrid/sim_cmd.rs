//! `conegrid simulate` and `conegrid score`: clap arguments and the two run functions.
//! Everything they do is a call into [`conegrid::sim`]; this only turns strings into
//! values, writes files atomically and reports.

use anyhow::{bail, Context, Result};
use clap::Args;
use conegrid::io::map_server;
use conegrid::io::output::FileSet;
use conegrid::sensor::Robot;
use conegrid::sim;
use std::path::{Path, PathBuf};

/// `conegrid simulate`.
#[derive(Args, Debug, Clone)]
pub struct SimulateArgs {
    /// World: a vector description (.toml) or a map_server map (.yaml with a PGM/PNG).
    #[arg(long, value_name = "WORLD(.toml|.yaml)")]
    pub world: PathBuf,
    /// Sensor preset (lidar, sonar16, ir6, turtlebot360) or a robot description .toml.
    #[arg(long, value_name = "PRESET|FILE.toml", default_value = "lidar")]
    pub sensor: String,
    /// Path: a waypoint file (.toml, or a text list of `x y` lines) or `wander`.
    #[arg(long, value_name = "PATH|wander", default_value = "wander")]
    pub path: String,
    /// Log file to write.
    #[arg(long, value_name = "LOG")]
    pub out: PathBuf,
    /// Log format: lines (conegrid's line format, any sensor) or carmen (FLASER, lidar).
    #[arg(long, value_name = "lines|carmen", default_value = "lines")]
    pub format: String,
    /// Noise: presets none, lidar, sonar, ir and key=value settings, comma-separated and
    /// applied in order, e.g. `sonar,outlier=0` or
    /// `gauss=0.01,gauss_rel=0.01,dropout=0.02,outlier=0.01,specular=40deg,bounces=2`.
    #[arg(long, value_name = "SPEC", default_value = "none")]
    pub noise: String,
    /// Seed of the noise and of the wander.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Stop after N scan times (for a wander: wander for N scan times).
    #[arg(long, value_name = "N")]
    pub scans: Option<usize>,
    /// Also write the world's truth: PREFIX.pgm/.yaml (the whole world) and
    /// PREFIX.seen.pgm/.yaml (only what the sensors could see: the evaluation area).
    #[arg(long, value_name = "PREFIX")]
    pub truth_out: Option<PathBuf>,
    /// Cell size of the truth maps in metres; use the mapping resolution.
    #[arg(long, value_name = "M", default_value_t = 0.05)]
    pub resolution: f64,
    /// Print the summary as one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// `conegrid score`.
#[derive(Args, Debug, Clone)]
pub struct ScoreArgs {
    /// The map to score (a map_server YAML, e.g. conegrid map's PREFIX.yaml).
    #[arg(value_name = "MAP.yaml")]
    pub map: PathBuf,
    /// The truth (simulate --truth-out's PREFIX.yaml, or any map_server map).
    #[arg(long, value_name = "WORLD.yaml")]
    pub truth: PathBuf,
    /// Chebyshev tolerance in cells for matching occupied cells.
    #[arg(long, value_name = "CELLS", default_value_t = 1)]
    pub tolerance: u32,
    /// Evaluation area (a seen map). Default: TRUTH.seen.yaml next to the truth if it
    /// exists, else the truth's known cells.
    #[arg(long, value_name = "SEEN.yaml", conflicts_with = "no_seen")]
    pub seen: Option<PathBuf>,
    /// Ignore TRUTH.seen.yaml and evaluate over all of the truth's known cells.
    #[arg(long)]
    pub no_seen: bool,
    /// Print one JSON line instead of a paragraph.
    #[arg(long)]
    pub json: bool,
}

/// Everything a simulate run needs, parsed and checked.
pub struct SimulateRun {
    pub world: sim::World,
    pub robot: Robot,
    pub path: sim::PathSpec,
    pub noise: sim::NoiseSpec,
    pub format: sim::LogFormat,
}

impl SimulateArgs {
    /// Reads and checks every input; errors name the file or flag.
    pub fn to_run(&self) -> Result<SimulateRun> {
        // Errors from the loaders already name the file (and the field).
        let world = sim::World::load(&self.world)?;
        let robot =
            Robot::from_spec(&self.sensor).with_context(|| format!("--sensor {}", self.sensor))?;
        let mut path = sim::PathSpec::from_spec(&self.path)?;
        if let Some(n) = self.scans {
            if n == 0 {
                bail!("--scans must be at least 1");
            }
            path.max_scans = Some(n);
        }
        let noise = sim::NoiseSpec::parse(&self.noise).context("--noise")?;
        let format: sim::LogFormat = self.format.parse().context("--format")?;
        let r = self.resolution;
        if !(r.is_finite() && (0.001..=10.0).contains(&r)) {
            bail!("--resolution must be between 0.001 and 10 m, got {r}");
        }
        Ok(SimulateRun {
            world,
            robot,
            path,
            noise,
            format,
        })
    }
}

/// Runs `conegrid simulate`.
pub fn run_simulate(args: &SimulateArgs) -> Result<()> {
    let run = args.to_run()?;
    // Every output is checked before the simulation and written as one set after it, as
    // `map` writes its files: a failure anywhere leaves none of them changed.
    let truth_prefixes = args.truth_out.as_ref().map(|prefix| {
        let mut seen = prefix.clone().into_os_string();
        seen.push(".seen");
        (prefix.clone(), PathBuf::from(seen))
    });
    let mut targets = vec![args.out.clone()];
    if let Some((full, seen)) = &truth_prefixes {
        for prefix in [full, seen] {
            for ext in [".pgm", ".yaml"] {
                let mut p = prefix.clone().into_os_string();
                p.push(ext);
                targets.push(PathBuf::from(p));
            }
        }
    }
    let target_refs: Vec<&Path> = targets.iter().map(PathBuf::as_path).collect();
    FileSet::prepare(&target_refs)?;
    let started = std::time::Instant::now();
    let log = sim::simulate(&run.world, &run.robot, &run.path, &run.noise, args.seed)?;
    let text = sim::render(&log, &run.robot, run.format)
        .with_context(|| format!("--format {}", args.format))?;
    let mut set = FileSet::new();
    set.stage(&args.out, |w| w.write_all(text.as_bytes()))?;
    let mut truth_files = Vec::new();
    if let Some((prefix, seen_prefix)) = &truth_prefixes {
        let truth = sim::rasterize(&run.world, args.resolution)?;
        let seen = sim::observe(&run.world, &run.robot, &log, &truth);
        let (_, full) = map_server::stage_trinary(&mut set, prefix, &truth)?;
        let (_, seen_yaml) = map_server::stage_trinary(&mut set, seen_prefix, &seen)?;
        truth_files = vec![full, seen_yaml];
    }
    set.commit()?;
    let seconds = started.elapsed().as_secs_f64();
    let st = &log.stats;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "world": run.world.name(),
                "out": args.out.display().to_string(),
                "stats": st,
                "truth": truth_files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
                "seconds": seconds,
            })
        );
    } else {
        let truth = if truth_files.is_empty() {
            String::new()
        } else {
            format!(
                " Truth: {} and {}.",
                truth_files[0].display(),
                truth_files[1].display()
            )
        };
        println!(
            "Simulated {} scans ({} beams: {} returns, {} no-returns; {} dropouts, {} outliers, {} specular of which {} multipath) in world {:?} in {seconds:.2} s. Wrote {}.{truth}",
            st.scans,
            st.beams,
            st.returns,
            st.no_returns,
            st.dropouts,
            st.outliers,
            st.specular,
            st.multipath,
            run.world.name(),
            args.out.display(),
        );
    }
    Ok(())
}

/// Runs `conegrid score`.
pub fn run_score(args: &ScoreArgs) -> Result<()> {
    let seen: Option<PathBuf> = match (&args.seen, args.no_seen) {
        (Some(p), _) => Some(p.clone()),
        (None, true) => None,
        (None, false) => sim::score::seen_sidecar(&args.truth),
    };
    let s = sim::score::score_with(
        &args.map,
        &args.truth,
        seen.as_deref().map(Path::new),
        args.tolerance,
    )
    .with_context(|| {
        format!(
            "scoring {} against {}",
            args.map.display(),
            args.truth.display()
        )
    })?;
    if args.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        println!(
            "Occupied F1 {:.4} (precision {:.4}, recall {:.4}) within {} cell(s); free accuracy {:.4}, coverage {:.4} over the {}. \
             {} map-occupied cells judged ({} correct, {} outside the truth), {} truth-occupied ({} found), {} truth-free away from walls ({} known).",
            s.f1,
            s.precision,
            s.recall,
            s.tolerance,
            s.free_accuracy,
            s.coverage,
            s.area,
            s.map_occupied,
            s.map_occupied_correct,
            s.map_occupied_unjudged,
            s.truth_occupied,
            s.truth_occupied_found,
            s.truth_free,
            s.truth_free_known,
        );
    }
    Ok(())
}
