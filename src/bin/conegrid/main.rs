//! The `conegrid` command: a thin layer over the library. Flags become a validated
//! configuration in [`flags`]; this file runs the commands and reports.

mod bag_cmd;
mod bench_cmd;
mod cloud_cmd;
mod costmap_cmd;
mod flags;
mod match_cmd;
mod perturb_cmd;
#[cfg(feature = "ros")]
mod ros_cmd;
mod sim_cmd;
mod view_cmd;

use anyhow::{anyhow, Context, Result};
use clap::Parser;
use conegrid::io::{self, ReadOptions};
use conegrid::job::{self, Input};
use conegrid::map::RasterTooLarge;
use conegrid::mapfile::{self, Classify};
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
        Command::Costmap(args) => costmap_cmd::run(&args),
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
        costmap_out: None,
        inflation: flags::flag_defaults(),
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
    let names: Vec<String> = config
        .robot
        .sensors
        .iter()
        .map(|s| s.name.clone())
        .collect();
    let log = io::parse_log(
        Path::new("data/intel-corrected.log.gz"),
        DEMO_LOG,
        &names,
        &ReadOptions::default(),
    )?;
    Ok(Input::from_log(log))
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
/// written: text logs for the robot `--sensor` describes (by default the one the first
/// log's format implies), or one ROS 2 bag, which brings its own robot.
pub(crate) fn load_inputs(
    paths: &[PathBuf],
    mapping: &flags::MappingArgs,
    bag: &bag_cmd::BagArgs,
    opts: &ReadOptions,
    default_resolution: f64,
) -> Result<(flags::MapRun, Vec<Input>)> {
    flags::check_log_paths(paths)?;
    match job::Sources::of(paths)? {
        job::Sources::Bag(path) => {
            let mut run = mapping.to_run(default_resolution)?;
            let (mut robot, input) = bag_cmd::load_bag(&path, bag)?;
            mapping.adjust_robot(&mut robot)?;
            robot.validate()?;
            run.config.robot = robot;
            Ok((run, vec![input]))
        }
        job::Sources::Logs(paths) => {
            let mut chosen = None;
            let (_, inputs) = job::read_logs(&paths, opts, |format| -> Result<_> {
                let preset = format
                    .and_then(|f| f.robot_preset())
                    .unwrap_or(flags::DEFAULT_SENSOR);
                let run = mapping.to_run_for(default_resolution, preset)?;
                let robot = run.config.robot.clone();
                chosen = Some(run);
                Ok(robot)
            })?;
            let run = chosen.ok_or_else(|| anyhow!("no input"))?;
            Ok((run, inputs))
        }
    }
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

fn map_logs(args: &MapArgs, run: flags::MapRun, logs: Vec<Input>) -> Result<()> {
    let started = Instant::now();
    let mut mapper = start_mapper(args.resume.as_deref(), run.config)?;
    let total: usize = logs.iter().map(|l| l.scans.len()).sum();
    let bar = progress_bar(args.quiet, total, "scans")?;
    let mapping_started = Instant::now();
    let localization = args.matching.to_localization()?;
    let mut view = args.view.start(mapper.config().resolution)?;
    let watching = view.is_some();
    let mut done = 0;
    let mut after = |mapper: &mut Mapper, scans: &[conegrid::Scan]| {
        done += scans.len();
        match &mut view {
            Some(view) => view.after_scans(mapper, scans, done, total),
            None => Ok(()),
        }
    };
    let watch = watching.then_some(job::Watch {
        chunk: view_cmd::LIVE_CHUNK,
        after: &mut after,
    });
    let progress = |p: job::Progress<'_>| match p {
        job::Progress::Input(path) => bar.set_message(path.display().to_string()),
        job::Progress::Scans(n) => bar.inc(n as u64),
        job::Progress::LoopClosure => bar.set_message("loop closure"),
    };
    let report = job::run_watched(&mut mapper, &logs, localization.as_ref(), progress, watch)?;
    for note in &report.notes {
        bar.suspend(|| eprintln!("warning: {note}"));
    }
    if let Some(path) = &args.poses_out {
        let rows = job::timed_poses(&logs, &report.poses).context("--poses-out")?;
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
                Some(_) => anyhow!("{e}; {}", job::farthest_scan(&logs)),
                None => e,
            }
        })?;
    write_costmap_files(
        args,
        &mapper,
        &raster,
        run.occupied_threshold,
        view.as_mut(),
    )?;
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
            "matching": report.matching,
            "fallbacks": report.matching.map(|_| &report.fallbacks),
            "loop_closure": report.loop_closure,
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
        if let Some(m) = &report.matching {
            println!("{}", match_cmd::summary(m));
            print!("{}", match_cmd::fallback_summary(&report.fallbacks));
        }
        if let Some(l) = &report.loop_closure {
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

/// `map --costmap-out`: the costmap of the map's raster, with the map's classification.
/// With `--costmap-out`, writes the map's costmap and distance field, and shows the
/// costmap in the live view when there is one.
pub(crate) fn write_costmap_files(
    args: &MapArgs,
    mapper: &Mapper,
    raster: &conegrid::map::Raster,
    occupied_threshold: i32,
    view: Option<&mut conegrid::view::LiveView>,
) -> Result<()> {
    let Some(prefix) = &args.costmap_out else {
        return Ok(());
    };
    let classify = Classify {
        occupied_at_or_above: occupied_threshold,
        fuzzy: mapper.fusion().is_fuzzy(),
    };
    let config = mapper.config();
    let (files, costmap) = costmap_cmd::write_for_map(
        prefix,
        &args.inflation,
        &config.robot,
        raster,
        &classify,
        config.resolution,
    )?;
    if !args.quiet && !args.json {
        eprintln!("wrote {}", costmap_cmd::describe(&files));
    }
    if let Some(view) = view {
        view.costmap(&conegrid::view::CostGrid {
            origin_cell: raster.origin_cell,
            width: raster.width,
            height: raster.height,
            cells: costmap.costs,
        })?;
    }
    Ok(())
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
