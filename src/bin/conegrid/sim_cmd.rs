//! `conegrid simulate` and `conegrid score`: clap arguments and the two run functions.
//! Everything they do is a call into [`conegrid::sim`]; this only turns strings into
//! values, writes files atomically and reports.

use anyhow::{bail, Context, Result};
use clap::Args;
use conegrid::cloud::HeightBand;
use conegrid::io::map_server;
use conegrid::io::output::FileSet;
use conegrid::sensor::Robot;
use conegrid::sim;
use std::path::{Path, PathBuf};

/// `conegrid simulate`.
#[derive(Args, Debug, Clone)]
pub struct SimulateArgs {
    /// World: a vector description (.toml) or a map_server map (.yaml with a PGM/PNG);
    /// with --lidar3d a 3-D world (.toml, see worlds/README.md).
    #[arg(long, value_name = "WORLD(.toml|.yaml)")]
    pub world: PathBuf,
    /// Sensor preset (lidar, sonar16, ir6, turtlebot360) or a robot description .toml.
    #[arg(long, value_name = "PRESET|FILE.toml", default_value = "lidar")]
    pub sensor: String,
    /// Simulate a 3-D lidar instead: a preset (os0-64, os1-128, vlp16) or a lidar
    /// description .toml. --world is then a 3-D world and --out a folder that gets
    /// clouds/*.pcd and poses.tum, which `conegrid map DIR/clouds --poses DIR/poses.tum`
    /// maps.
    #[arg(long, value_name = "PRESET|FILE.toml", conflicts_with_all = ["sensor", "format"])]
    pub lidar3d: Option<String>,
    /// 3-D lidar: the sensor's height above the floor, metres.
    #[arg(long, value_name = "M", default_value_t = 0.5, requires = "lidar3d")]
    pub lidar_height: f64,
    /// 3-D lidar: a fixed pitch of the sensor on the robot, degrees (positive: nose down).
    #[arg(
        long,
        value_name = "DEG",
        default_value_t = 0.0,
        allow_hyphen_values = true,
        requires = "lidar3d"
    )]
    pub lidar_pitch_deg: f64,
    /// 3-D lidar: a fixed roll of the sensor on the robot, degrees.
    #[arg(
        long,
        value_name = "DEG",
        default_value_t = 0.0,
        allow_hyphen_values = true,
        requires = "lidar3d"
    )]
    pub lidar_roll_deg: f64,
    /// 3-D lidar: the height band of the truth maps, metres above the local floor
    /// [default: 0.2,2.0, as `map`'s].
    #[arg(
        long,
        value_name = "MIN,MAX",
        allow_hyphen_values = true,
        requires = "lidar3d"
    )]
    pub height_band: Option<String>,
    /// Path: a waypoint file (.toml, or a text list of `x y` lines) or `wander`.
    #[arg(long, value_name = "PATH|wander", default_value = "wander")]
    pub path: String,
    /// Log file to write (with --lidar3d: the folder to write).
    #[arg(long, value_name = "LOG|DIR")]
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

/// Everything a 3-D lidar simulate run needs, parsed and checked.
pub struct SimulateCloudRun {
    pub world: sim::World3d,
    pub lidar: sim::Lidar3d,
    pub mount: sim::Mount3d,
    pub path: sim::PathSpec,
    pub band: HeightBand,
}

impl SimulateArgs {
    /// The path with `--scans` applied.
    fn path_spec(&self) -> Result<sim::PathSpec> {
        let mut path = sim::PathSpec::from_spec(&self.path)?;
        if let Some(n) = self.scans {
            if n == 0 {
                bail!("--scans must be at least 1");
            }
            path.max_scans = Some(n);
        }
        Ok(path)
    }

    fn check_resolution(&self) -> Result<()> {
        let r = self.resolution;
        if !(r.is_finite() && (0.001..=10.0).contains(&r)) {
            bail!("--resolution must be between 0.001 and 10 m, got {r}");
        }
        Ok(())
    }

    /// Reads and checks every input of a `--lidar3d` run; errors name the file or flag.
    pub fn to_cloud_run(&self, spec: &str) -> Result<SimulateCloudRun> {
        let world = sim::World3d::load(&self.world)?;
        let noise = sim::NoiseSpec::parse(&self.noise).context("--noise")?;
        let lidar = sim::Lidar3d::from_spec(spec)
            .and_then(|l| l.with_noise(&noise))
            .with_context(|| format!("--lidar3d {spec}"))?;
        let mut mount = sim::Mount3d::at_height(self.lidar_height);
        mount.pitch = self.lidar_pitch_deg.to_radians();
        mount.roll = self.lidar_roll_deg.to_radians();
        mount
            .validate()
            .context("--lidar-height / --lidar-pitch-deg / --lidar-roll-deg")?;
        let band = match &self.height_band {
            Some(spec) => crate::flags::parse_height_band(spec)?,
            None => conegrid::CloudModel::default().band,
        };
        conegrid::CloudModel::plain(band)
            .validate()
            .context("--height-band")?;
        let path = self.path_spec()?;
        self.check_resolution()?;
        Ok(SimulateCloudRun {
            world,
            lidar,
            mount,
            path,
            band,
        })
    }

    /// Reads and checks every input; errors name the file or flag.
    pub fn to_run(&self) -> Result<SimulateRun> {
        // Errors from the loaders already name the file (and the field).
        let world = match sim::World::load(&self.world) {
            Ok(w) => w,
            // A 3-D world fails the 2-D reader on its heights; say what to do instead.
            Err(e) if sim::World3d::load(&self.world).is_ok() => {
                return Err(anyhow::Error::new(e).context(format!(
                    "{} is a 3-D world: simulate a 3-D lidar in it with --lidar3d PRESET (os0-64, os1-128, vlp16)",
                    self.world.display()
                )))
            }
            Err(e) => return Err(e.into()),
        };
        let robot =
            Robot::from_spec(&self.sensor).with_context(|| format!("--sensor {}", self.sensor))?;
        let path = self.path_spec()?;
        let noise = sim::NoiseSpec::parse(&self.noise).context("--noise")?;
        let format: sim::LogFormat = self.format.parse().context("--format")?;
        self.check_resolution()?;
        Ok(SimulateRun {
            world,
            robot,
            path,
            noise,
            format,
        })
    }
}

/// The truth files of `--truth-out PREFIX`: PREFIX and PREFIX.seen, and their .pgm and
/// .yaml paths.
fn truth_targets(prefix: Option<&PathBuf>) -> (Option<(PathBuf, PathBuf)>, Vec<PathBuf>) {
    let Some(prefix) = prefix else {
        return (None, Vec::new());
    };
    let mut seen = prefix.clone().into_os_string();
    seen.push(".seen");
    let seen = PathBuf::from(seen);
    let mut targets = Vec::new();
    for p in [prefix, &seen] {
        for ext in [".pgm", ".yaml"] {
            let mut t = p.clone().into_os_string();
            t.push(ext);
            targets.push(PathBuf::from(t));
        }
    }
    (Some((prefix.clone(), seen)), targets)
}

/// Runs `conegrid simulate --lidar3d`: clouds and poses into `--out`, the band's truth.
fn run_simulate_clouds(args: &SimulateArgs, spec: &str) -> Result<()> {
    let run = args.to_cloud_run(spec)?;
    let started = std::time::Instant::now();
    let (truth_prefixes, truth_paths) = truth_targets(args.truth_out.as_ref());
    let truth_refs: Vec<&Path> = truth_paths.iter().map(PathBuf::as_path).collect();
    FileSet::prepare(&truth_refs)?;
    let log = sim::simulate_clouds(&run.world, &run.lidar, &run.mount, &run.path, args.seed)?;
    let files = sim::lidar3d::files::CloudFiles::under(&args.out, log.clouds.len());
    files
        .prepare()
        .with_context(|| format!("--out {}", args.out.display()))?;
    let mut set = FileSet::new();
    files.stage(&mut set, &log)?;
    let mut truth_files = Vec::new();
    if let Some((prefix, seen_prefix)) = &truth_prefixes {
        let truth = sim::rasterize_band(&run.world, run.band, args.resolution)?;
        let poses: Vec<_> = log.clouds.iter().map(|c| c.pose).collect();
        let seen = sim::observe_band(&run.world, &run.lidar, &poses, run.band, &truth);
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
                "world": run.world.name,
                "lidar": run.lidar.name,
                "clouds_dir": files.clouds_dir.display().to_string(),
                "poses": files.poses.display().to_string(),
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
                " Truth of the band {},{} m: {} and {}.",
                run.band.min,
                run.band.max,
                truth_files[0].display(),
                truth_files[1].display()
            )
        };
        println!(
            "Simulated {} clouds of {} ({} beams: {} points, {} no-returns, {} too near; {} dropouts, {} outliers) in world {:?} in {seconds:.2} s. Wrote {} ({} .pcd) and {}.{truth}",
            st.clouds,
            run.lidar.name,
            st.beams,
            st.points,
            st.no_returns,
            st.too_near,
            st.dropouts,
            st.outliers,
            run.world.name,
            files.clouds_dir.display(),
            files.pcd.len(),
            files.poses.display(),
        );
    }
    Ok(())
}

/// Runs `conegrid simulate`.
pub fn run_simulate(args: &SimulateArgs) -> Result<()> {
    if let Some(spec) = &args.lidar3d {
        return run_simulate_clouds(args, spec);
    }
    let run = args.to_run()?;
    // Every output is checked before the simulation and written as one set after it, as
    // `map` writes its files: a failure anywhere leaves none of them changed.
    let (truth_prefixes, truth_paths) = truth_targets(args.truth_out.as_ref());
    let mut targets = vec![args.out.clone()];
    targets.extend(truth_paths);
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
