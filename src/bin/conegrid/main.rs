//! The `conegrid` command: a thin layer over the library. Flags become a validated
//! configuration in [`flags`]; this file runs the commands and reports.

mod bag_cmd;
mod bench_cmd;
mod cloud_cmd;
mod flags;
mod match_cmd;
mod perturb_cmd;
#[cfg(feature = "ros")]
mod ros_cmd;
mod sim_cmd;
mod view_cmd;

use anyhow::{anyhow, Context, Result};
use clap::Parser;
use conegrid::io::{self, LogData, ReadOptions};
use conegrid::map::RasterTooLarge;
use conegrid::mapfile::{self, Classify};
use conegrid::scan::Scan;
use conegrid::{Mapper, MapperConfig};
use flags::{Cli, Command, MapArgs};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// The log `conegrid demo` maps: the Intel Research Lab (see data/README.md).
const DEMO_LOG: &[u8] = include_bytes!("../../../data/intel-corrected.log.gz");

/// Mesa's Vulkan device-selection layer (an implicit layer, loaded with every Vulkan
/// driver) asks a Wayland compositor for the default GPU on every adapter enumeration;
/// without a Wayland session (a headless machine) libwayland then prints `error:
/// XDG_RUNTIME_DIR is invalid or not set in the environment.`, which reads as if
/// conegrid had failed. conegrid orders adapters itself, so there the layer is switched
/// off through its own variable, unless the user set that or asked the layer for a
/// device. Runs first in `main`, before any thread exists.
fn quiet_headless_vulkan() {
    let unset = |name: &str| std::env::var_os(name).is_none();
    let headless = unset("XDG_RUNTIME_DIR") && unset("WAYLAND_DISPLAY");
    if headless && unset("NODEVICE_SELECT") && unset("MESA_VK_DEVICE_SELECT") {
        std::env::set_var("NODEVICE_SELECT", "1");
    }
}

fn main() -> ExitCode {
    quiet_headless_vulkan();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Map(args) => run_map(&args),
        Command::Demo(args) => run_demo(&args),
        Command::Devices => run_devices(),
        Command::Bench(args) => bench_cmd::run(&args),
        Command::Simulate(args) => sim_cmd::run_simulate(&args),
        Command::Info(args) => bag_cmd::run_info(&args.bag),
        Command::Score(args) => sim_cmd::run_score(&args),
        Command::Perturb(args) => perturb_cmd::run(&args),
        Command::ScorePoses(args) => match_cmd::run_score_poses(&args),
        #[cfg(feature = "ros")]
        Command::Ros(args) => ros_cmd::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("conegrid: error: {}", error_text(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes, each cause only where the text before does not already say
/// it (library errors carry their I/O cause in their own message).
fn error_text(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
    }
    text
}

#[cfg(not(feature = "gpu"))]
fn run_devices() -> Result<()> {
    println!("no GPU adapters: conegrid was built without the gpu feature");
    Ok(())
}

#[cfg(feature = "gpu")]
fn run_devices() -> Result<()> {
    let adapters = conegrid::gpu::list_adapters();
    if adapters.is_empty() {
        println!(
            "no GPU adapter found (WGPU_BACKEND={})",
            std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "unset".into())
        );
    }
    for a in adapters {
        println!("{a}");
    }
    Ok(())
}

fn run_demo(args: &flags::DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // The demo takes every default `map` has, with a 30 m max range.
    let mut mapping = flags::MappingArgs::defaults();
    mapping.max_range = Some(30.0);
    mapping.backend = args.backend.clone();
    let map_args = MapArgs {
        logs: vec![PathBuf::from("<embedded intel-corrected.log.gz>")],
        out: args.out.join("intel"),
        resume: None,
        skip_bad_lines: false,
        format: None,
        mapping,
        matching: flags::flag_defaults(),
        poses_out: None,
        poses: None,
        calib: None,
        bag: Default::default(),
        raster: flags::flag_defaults(),
        view: Default::default(),
        quiet: false,
        json: false,
    };
    let run = map_args.mapping.to_run(DEFAULT_RESOLUTION)?;
    let input = demo_input(&run.config)?;
    map_logs(&map_args, run, vec![input])
}

/// Cell size when `--resolution` is not given.
pub(crate) const DEFAULT_RESOLUTION: f64 = 0.05;

/// The embedded demo log, read for the robot of `config`.
pub(crate) fn demo_input(config: &MapperConfig) -> Result<Input> {
    let log = io::parse_log(
        Path::new("data/intel-corrected.log.gz"),
        DEMO_LOG,
        &sensor_names(config),
        &ReadOptions::default(),
    )?;
    Ok(Input::from_log(log))
}

fn sensor_names(config: &MapperConfig) -> Vec<String> {
    config
        .robot
        .sensors
        .iter()
        .map(|s| s.name.clone())
        .collect()
}

fn run_map(args: &MapArgs) -> Result<()> {
    check_output_dir(&args.out)?;
    if cloud_cmd::wants_clouds(&args.logs, args.poses.as_deref(), &args.bag)? {
        flags::check_log_paths(&args.logs)?;
        let run = args.mapping.to_run(DEFAULT_RESOLUTION)?;
        let input = cloud_cmd::load_clouds(
            &args.logs,
            args.poses.as_deref(),
            args.calib.as_deref(),
            &args.bag,
        )?;
        return cloud_cmd::map_clouds(args, run, input);
    }
    let mut opts = ReadOptions::default();
    opts.skip_bad_lines = args.skip_bad_lines;
    opts.format = args
        .format
        .as_deref()
        .map(str::parse)
        .transpose()
        .context("--format")?;
    let (run, inputs) = load_inputs(
        &args.logs,
        &args.mapping,
        &args.bag,
        &opts,
        DEFAULT_RESOLUTION,
    )?;
    map_logs(args, run, inputs)
}

/// Reads and checks every input of a mapping command before anything is mapped or
/// written (so a bad line late in the last log costs nothing but the error): text logs
/// for the robot `--sensor` describes (by default the one the first log's format
/// implies), or one ROS 2 bag, which brings its own robot.
pub(crate) fn load_inputs(
    paths: &[PathBuf],
    mapping: &flags::MappingArgs,
    bag: &bag_cmd::BagArgs,
    opts: &ReadOptions,
    default_resolution: f64,
) -> Result<(flags::MapRun, Vec<Input>)> {
    flags::check_log_paths(paths)?;
    if paths.iter().any(|p| bag_cmd::is_bag(p)) {
        let mut run = mapping.to_run(default_resolution)?;
        // A bag brings its own robot (sensors and mounts from the bag and its tf tree),
        // so it cannot share a run with text logs described by --sensor.
        if paths.len() > 1 {
            return Err(anyhow!(
                "a ROS 2 bag is mapped on its own: give one bag, or text logs only"
            ));
        }
        let path = &paths[0];
        let (mut robot, scans, origins, skip_note) = bag_cmd::load_bag(path, bag)?;
        mapping.adjust_robot(&mut robot)?;
        robot.validate()?;
        run.config.robot = robot;
        let input = Input {
            path: path.clone(),
            scans,
            origins,
            skipped_bad_lines: 0,
            skip_note,
        };
        return Ok((run, vec![input]));
    }
    let files = paths
        .iter()
        .map(|p| io::read_log_bytes(p).map(|bytes| (p, bytes)))
        .collect::<Result<Vec<_>, _>>()?;
    let first_format = match (opts.format, files.first()) {
        (Some(format), _) => Some(format),
        (None, Some((path, bytes))) => io::sniff_format(path, bytes)?,
        (None, None) => None,
    };
    let default_sensor = first_format
        .and_then(|f| f.robot_preset())
        .unwrap_or(flags::DEFAULT_SENSOR);
    let run = mapping.to_run_for(default_resolution, default_sensor)?;
    let names = sensor_names(&run.config);
    let logs = files
        .iter()
        .map(|(path, bytes)| {
            let mut log = io::parse_log(path, bytes, &names, opts)?;
            if opts.skip_bad_lines {
                skip_wrong_beam_counts(&mut log, &run.config.robot);
            }
            Ok(Input::from_log(log))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((run, logs))
}

/// With `--skip-bad-lines`, a scan whose beam count its sensor does not have is a bad
/// line like any other: the reader knows sensor names only, the count is the robot's.
fn skip_wrong_beam_counts(log: &mut LogData, robot: &conegrid::sensor::Robot) {
    let fits = |scan: &Scan| {
        let expected = robot.sensors.get(scan.sensor).and_then(|s| s.beam_count());
        expected.is_none_or(|n| n == scan.ranges.len())
    };
    let keep: Vec<bool> = log.scans.iter().map(fits).collect();
    let dropped = keep.iter().filter(|k| !**k).count();
    if dropped == 0 {
        return;
    }
    let mut it = keep.iter();
    log.scans.retain(|_| *it.next().unwrap());
    let mut it = keep.iter();
    log.origins.retain(|_| *it.next().unwrap());
    log.skipped_bad_lines += dropped;
}

/// Fails before any mapping work when the output prefix's directory is not there.
fn check_output_dir(prefix: &Path) -> Result<()> {
    let dir = prefix
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(anyhow!(
            "--out {}: directory {} does not exist",
            prefix.display(),
            dir.display()
        ));
    }
    Ok(())
}

/// One input of a `map` run, already read and checked: a text log or a ROS 2 bag.
pub(crate) struct Input {
    pub(crate) path: PathBuf,
    pub(crate) scans: Vec<Scan>,
    /// Where each scan came from, for error messages ("file:line", "/scan message 12").
    pub(crate) origins: Vec<String>,
    pub(crate) skipped_bad_lines: usize,
    /// What a bag reader skipped, in words; empty for text logs.
    pub(crate) skip_note: String,
}

impl Input {
    fn from_log(log: LogData) -> Input {
        let origins = log
            .origins
            .iter()
            .map(|line| format!("{}:{line}", log.path.display()))
            .collect();
        Input {
            path: log.path,
            scans: log.scans,
            origins,
            skipped_bad_lines: log.skipped_bad_lines,
            skip_note: String::new(),
        }
    }
}

fn map_logs(args: &MapArgs, run: flags::MapRun, logs: Vec<Input>) -> Result<()> {
    let started = Instant::now();
    let mut mapper = start_mapper(args.resume.as_deref(), run.config)?;
    let total: usize = logs.iter().map(|l| l.scans.len()).sum();
    let bar = progress_bar(args.quiet, total, "scans")?;
    let mapping_started = Instant::now();
    let batch = mapper.config().batch_scans;
    let mut localizer = if args.matching.enabled {
        Some(conegrid::matching::Localizer::new(
            args.matching.to_config()?,
        )?)
    } else {
        None
    };
    let mut poses = Vec::new();
    let mut view = args.view.start(mapper.config().resolution)?;
    let batch = if view.is_some() {
        batch.min(view_cmd::LIVE_CHUNK)
    } else {
        batch
    };
    let mut done = 0;
    for log in &logs {
        bar.set_message(log.path.display().to_string());
        let origin_of = |i: usize| {
            log.origins
                .get(i)
                .cloned()
                .unwrap_or_else(|| log.path.display().to_string())
        };
        if let Some(localizer) = &mut localizer {
            match_cmd::insert_matched(&mut mapper, localizer, &log.scans, &mut poses, || {
                bar.inc(1)
            })
            .map_err(|(i, e)| anyhow!("{}: {e}", origin_of(i)))?;
            done += log.scans.len();
            if let Some(view) = &mut view {
                view.after_scans(&mut mapper, &log.scans, done, total)?;
            }
            continue;
        }
        for (k, chunk) in log.scans.chunks(batch).enumerate() {
            mapper
                .insert(chunk)
                .map_err(|e| anyhow!("{}: {}", origin_of(k * batch + e.index), e.error))?;
            for note in mapper.take_notes() {
                bar.suspend(|| eprintln!("warning: {note}"));
            }
            bar.inc(chunk.len() as u64);
            done += chunk.len();
            if let Some(view) = &mut view {
                view.after_scans(&mut mapper, chunk, done, total)?;
            }
        }
        poses.extend(log.scans.iter().map(|s| s.pose));
    }
    for note in mapper.take_notes() {
        bar.suspend(|| eprintln!("warning: {note}"));
    }
    let loop_stats = if localizer.is_some() {
        let all: Vec<Scan> = logs.iter().flat_map(|l| l.scans.iter().cloned()).collect();
        bar.set_message("loop closure");
        match_cmd::close_loops(&mut mapper, &args.matching, &all, &mut poses)?
    } else {
        None
    };
    if let Some(path) = &args.poses_out {
        let scans = logs.iter().flat_map(|l| {
            l.scans
                .iter()
                .zip(&l.origins)
                .map(|(s, o)| (s.clone(), o.clone()))
        });
        let rows = match_cmd::timed_poses(scans, &poses)?;
        conegrid::io::trajectory::write_tum_file(path, &[], &rows)?;
    }
    let map = mapper.map()?;
    let mapping_seconds = mapping_started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let tiles = map.tile_count();
    let known = map.known_cells();
    let memory = map.memory_bytes();
    let bounds = args.raster.to_bounds(mapper.config().resolution)?;
    let (raster, written) =
        write_map_files(&mut mapper, &args.out, run.occupied_threshold, &bounds).map_err(|e| {
            match e.downcast_ref::<RasterTooLarge>() {
                Some(_) => anyhow!("{e}; {}", outlier_text(&logs)),
                None => e,
            }
        })?;
    args.view.finish(view, &mut mapper, total)?;
    let stats = *mapper.stats();
    let res = mapper.config().resolution;
    let skipped_lines: usize = logs.iter().map(|l| l.skipped_bad_lines).sum();
    let seconds = started.elapsed().as_secs_f64();
    if args.json {
        let line = serde_json::json!({
            "backend": mapper.backend_note(),
            "logs": logs.iter().map(|l| l.path.display().to_string()).collect::<Vec<_>>(),
            "scans": total,
            "beams": stats.beams,
            "cell_updates": stats.cell_updates,
            "mapping_seconds": mapping_seconds,
            "seconds": seconds,
            "width": raster.width,
            "height": raster.height,
            "resolution": res,
            "tiles": tiles,
            "known_cells": known,
            "memory_bytes": memory,
            "skipped_bad_lines": skipped_lines,
            "out": written.yaml.display().to_string(),
            "matching": localizer.as_ref().map(|l| *l.stats()),
            "loop_closure": loop_stats,
        });
        println!("{line}");
    } else {
        let b = &stats.beams;
        let mut skipped = Vec::new();
        if b.unreported > 0 {
            skipped.push(format!("{} unreported", b.unreported));
        }
        if b.deselected > 0 {
            skipped.push(format!("{} outside the cone of vision", b.deselected));
        }
        if b.skipped_no_returns > 0 {
            skipped.push(format!("{} no-returns skipped", b.skipped_no_returns));
        }
        if skipped_lines > 0 {
            skipped.push(format!("{skipped_lines} malformed lines skipped"));
        }
        for log in &logs {
            if !log.skip_note.is_empty() {
                skipped.push(log.skip_note.clone());
            }
        }
        let skipped = if skipped.is_empty() {
            String::new()
        } else {
            format!("; skipped: {}", skipped.join(", "))
        };
        println!(
            "Mapped {total} scans from {} log(s) on {}: {} beams ({} hits, {} no-returns){skipped}. \
             {} cell updates in {:.3} s of mapping ({:.1} M updates/s; {:.3} s in all). \
             Map: {} x {} cells at {res} m ({:.1} x {:.1} m), {tiles} tiles, {known} known cells, {:.1} MiB of tiles. \
             Wrote {}, .yaml, .png, .npy and .state.json.",
            logs.len(),
            mapper.backend_note(),
            b.beams,
            b.hits,
            b.no_returns,
            stats.cell_updates,
            mapping_seconds,
            stats.cell_updates as f64 / mapping_seconds.max(1e-9) / 1e6,
            seconds,
            raster.width,
            raster.height,
            raster.width as f64 * res,
            raster.height as f64 * res,
            memory as f64 / (1 << 20) as f64,
            written.pgm.display(),
        );
        if let Some(l) = &localizer {
            println!("{}", match_cmd::summary(l.stats()));
        }
        if let Some(l) = &loop_stats {
            println!("{}", match_cmd::loop_summary(l));
        }
    }
    Ok(())
}

/// A new mapper, or with `--resume PREFIX` one that continues the map written there.
pub(crate) fn start_mapper(resume: Option<&Path>, config: MapperConfig) -> Result<Mapper> {
    Ok(match resume {
        Some(prefix) => {
            let (raster, state) = mapfile::read_map(prefix)?;
            Mapper::resume(config, &raster, &state, prefix)?
        }
        None => Mapper::new(config)?,
    })
}

/// The progress bar of a mapping run over `total` inputs called `unit` (on stderr;
/// hidden with `--quiet`).
pub(crate) fn progress_bar(quiet: bool, total: usize, unit: &str) -> Result<ProgressBar> {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::with_draw_target(Some(total as u64), ProgressDrawTarget::stderr())
    };
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} {{msg}} [{{bar:40}}] {{pos}}/{{len}} {unit} ({{per_sec}}, {{eta}})"
        ))
        .map_err(|e| anyhow!("{e}"))?
        .progress_chars("=> "),
    );
    Ok(bar)
}

/// Writes `mapper`'s map under `prefix` (PREFIX.pgm, .yaml, .png, .npy, .state.json): the
/// files of `map`, and of `ros --out` at shutdown, so both give the same bytes for the
/// same scans.
///
/// The raster is bounded by `bounds` before it is made: a map too large for it is an
/// error (a [`RasterTooLarge`] with the extent in cells and metres in its context), and
/// a crop that misses every observed cell says so.
pub(crate) fn write_map_files(
    mapper: &mut Mapper,
    prefix: &Path,
    occupied_threshold: i32,
    bounds: &flags::RasterBounds,
) -> Result<(conegrid::map::Raster, mapfile::WrittenFiles)> {
    let resolution = mapper.config().resolution;
    let raster = match mapper
        .map()?
        .to_raster_within(bounds.crop, bounds.max_cells)
    {
        Ok(r) => r,
        Err(e) => {
            let text = too_large_text(&e, resolution);
            return Err(anyhow::Error::new(e).context(text));
        }
    };
    let nothing = raster.cells.iter().all(|&c| c == conegrid::fixed::UNKNOWN);
    if nothing && bounds.crop.is_some() {
        return Err(anyhow!(
            "{}: nothing was observed inside --crop",
            prefix.display()
        ));
    }
    let state = mapper.state(&raster);
    let written = mapfile::write_map(
        prefix,
        &raster,
        &state,
        &Classify {
            occupied_at_or_above: occupied_threshold,
            fuzzy: mapper.fusion().is_fuzzy(),
        },
    )?;
    Ok((raster, written))
}

/// A raster refused for its size, in cells and in metres of the map frame, with the ways
/// out.
pub(crate) fn too_large_text(e: &RasterTooLarge, resolution: f64) -> String {
    let r = &e.rect;
    let m = |cells: i64| cells as f64 * resolution;
    let (x0, y0) = (i64::from(r.x), i64::from(r.y));
    let (x1, y1) = (x0 + i64::from(r.width), y0 + i64::from(r.height));
    format!(
        "the map spans x {:.1} to {:.1} m and y {:.1} to {:.1} m ({:.1} x {:.1} m): \
         a {} x {} raster at {resolution} m per cell is {} cells, more than --max-raster-cells {}; \
         write part of it with --crop X0,Y0,X1,Y1 (metres) or raise --max-raster-cells",
        m(x0),
        m(x1),
        m(y0),
        m(y1),
        m(x1 - x0),
        m(y1 - y0),
        r.width,
        r.height,
        r.cell_count(),
        e.limit,
    )
}

/// Which scan lies farthest from the others (from the median position of all poses): the
/// one that stretched the map, usually a bad pose.
fn outlier_text(logs: &[Input]) -> String {
    let all: Vec<(&Input, usize)> = logs
        .iter()
        .flat_map(|l| (0..l.scans.len()).map(move |i| (l, i)))
        .collect();
    let median = |f: &dyn Fn(&Scan) -> f64| {
        let mut v: Vec<f64> = all.iter().map(|(l, i)| f(&l.scans[*i])).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    };
    let (mx, my) = (median(&|s| s.pose.x), median(&|s| s.pose.y));
    let far = all.iter().max_by(|a, b| {
        let d = |(l, i): &(&Input, usize)| {
            let p = &l.scans[*i].pose;
            (p.x - mx).hypot(p.y - my)
        };
        d(a).total_cmp(&d(b))
    });
    let Some((log, i)) = far else {
        return "no scan was mapped".into();
    };
    let scan = &log.scans[*i];
    let origin = log
        .origins
        .get(*i)
        .cloned()
        .unwrap_or_else(|| log.path.display().to_string());
    let time = scan
        .time
        .map(|t| format!(", time {t} s"))
        .unwrap_or_default();
    format!(
        "the scan farthest from the others is {origin} (scan {} of {}{time}) at pose x {:.3} m, y {:.3} m, heading {:.1}°, {:.1} m from the median position ({mx:.1}, {my:.1})",
        i + 1,
        log.scans.len(),
        scan.pose.x,
        scan.pose.y,
        scan.pose.theta.to_degrees(),
        (scan.pose.x - mx).hypot(scan.pose.y - my),
    )
}
