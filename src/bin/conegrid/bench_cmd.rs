//! `conegrid bench`: mapping throughput of each backend, measured in one run, and the
//! sweep over beams per scan and range with its CSV and SVG chart.

use crate::flags::BenchArgs;
use anyhow::{bail, Context, Result};
use conegrid::backend::BackendChoice;
use conegrid::bench::{
    dense_cloud_stream, dense_stream, time_mapping, BenchRun, DenseCloud, Frames,
};
use conegrid::MapperConfig;
use std::path::{Path, PathBuf};

pub fn run(args: &BenchArgs) -> Result<()> {
    if args.sweep {
        return run_sweep(args);
    }
    if let Some(spec) = &args.dense_cloud {
        let clouds = dense_clouds(args, spec)?;
        let run = args.mapping.to_run(crate::DEFAULT_RESOLUTION)?;
        return run_frames(args, &run.config, Frames::Clouds(&clouds));
    }
    let paths: Vec<PathBuf> = args.log.iter().cloned().collect();
    if crate::cloud_cmd::wants_clouds(&paths, args.poses.as_deref(), &args.bag)? {
        let input = crate::cloud_cmd::load_clouds(
            &paths,
            args.poses.as_deref(),
            args.calib.as_deref(),
            &args.bag,
        )?;
        let run = args.mapping.to_run(crate::DEFAULT_RESOLUTION)?;
        return run_frames(args, &run.config, Frames::Clouds(&input.clouds));
    }
    let (config, scans) = if args.dense {
        let (robot, s) = dense_stream(args.dense_beams, args.dense_range, args.dense_scans);
        let mut run = args.mapping.to_run(0.01)?;
        run.config.robot = robot;
        (run.config, s)
    } else {
        let paths: Vec<PathBuf> = args.log.iter().cloned().collect();
        let (run, inputs) = if paths.is_empty() {
            let run = args.mapping.to_run(crate::DEFAULT_RESOLUTION)?;
            let input = crate::demo_input(&run.config)?;
            (run, vec![input])
        } else {
            let res = crate::DEFAULT_RESOLUTION;
            crate::load_inputs(&paths, &args.mapping, &args.bag, &Default::default(), res)?
        };
        (
            run.config,
            inputs.into_iter().flat_map(|i| i.scans).collect(),
        )
    };
    if args.matching.enabled {
        return crate::match_cmd::run_bench(&config, &args.matching, &scans, args.json);
    }
    run_frames(args, &config, Frames::Scans(&scans))
}

/// The synthetic cloud stream `--dense-cloud RINGSxCOLUMNS` asks for.
fn dense_clouds(args: &BenchArgs, spec: &str) -> Result<Vec<conegrid::cloud::Cloud>> {
    let parsed = spec.split_once(['x', 'X']).and_then(|(r, c)| {
        Some((
            r.trim().parse::<usize>().ok()?,
            c.trim().parse::<usize>().ok()?,
        ))
    });
    let Some((rings, columns)) =
        parsed.filter(|&(r, c)| (1..=1024).contains(&r) && (1..=1 << 16).contains(&c))
    else {
        bail!("--dense-cloud must be RINGSxCOLUMNS with 1-1024 rings and 1-65536 columns (e.g. 64x1024), got {spec:?}");
    };
    if !(args.dense_cloud_hz.is_finite() && args.dense_cloud_hz > 0.0) {
        bail!(
            "--dense-cloud-hz must be a positive number, got {}",
            args.dense_cloud_hz
        );
    }
    if args.dense_clouds == 0 {
        bail!("--dense-clouds must be at least 1");
    }
    Ok(dense_cloud_stream(&DenseCloud {
        rings,
        columns,
        hz: args.dense_cloud_hz,
        clouds: args.dense_clouds,
        ..DenseCloud::os0_64()
    }))
}

/// Times scans or clouds: throughput, or with `--stream` per-frame latency.
fn run_frames(args: &BenchArgs, config: &MapperConfig, frames: Frames<'_>) -> Result<()> {
    if args.stream {
        return run_stream(args, config, frames);
    }
    let existing = match args.prefill_cells {
        Some(n) if n.is_finite() && n >= 0.0 => Some(conegrid::bench::distant_map(n as u64)),
        Some(n) => bail!("--prefill-cells must be a non-negative number, got {n}"),
        None => None,
    };
    let run = conegrid::bench::time_frames(config, frames, args.repeat, existing.as_ref())?;
    report(&run, args.json);
    Ok(())
}

fn report(run: &BenchRun, json: bool) {
    if json {
        println!(
            "{}",
            serde_json::to_string(run).expect("a bench run serializes")
        );
    } else {
        println!(
            "{}: {} scans, {} beams, {} cell updates in {:.4} s (median of {}): {:.1} M cell updates/s, {:.0} beams/s, {:.1} scans/s{}{}{}",
            run.backend,
            run.scans,
            run.beams,
            run.cell_updates,
            run.seconds,
            run.pass_seconds.len(),
            run.cell_updates_per_s / 1e6,
            run.beams_per_s,
            run.scans_per_s,
            run.kernel_seconds.map_or(String::new(), |k| format!(", kernels {k:.4} s"))
                + &run.points_per_s.map_or(String::new(), |p| format!(", {:.2} M points/s", p / 1e6)),
            run.peak_rss_bytes.map_or(String::new(), |b| format!(", peak RSS {:.0} MiB", b as f64 / 1048576.0)),
            match (run.gpu_batches, run.dispatches_per_batch, run.submissions_per_batch) {
                (Some(n), Some(d), Some(s)) => format!(
                    "; {n} batches, {d:.1} dispatches and {s:.1} submissions per batch"
                ),
                _ => String::new(),
            },
        );
        if let Some(st) = &run.gpu_stages {
            println!(
                "  last pass ({:.4} s): host quantize {:.4} s (overlapped with the GPU from the second batch on), plan {:.4} s, record and upload {:.4} s, GPU wait {:.4} s{}, readback {:.4} s",
                run.pass_seconds.last().copied().unwrap_or(0.0),
                run.quantize_seconds,
                st.plan,
                st.record,
                st.gpu_wait,
                st.kernel.map_or(String::new(), |k| format!(" (kernels {k:.4} s)")),
                st.readback,
            );
        }
    }
}

/// The backends this machine can run, each with the adapter it would use.
fn available_backends(args: &BenchArgs) -> Result<Vec<(BackendChoice, Option<String>)>> {
    let (choice, adapter) = args.mapping.backend.resolve()?;
    let mut out = vec![(BackendChoice::Cpu, None)];
    if choice != BackendChoice::Cpu {
        // Probe with a tiny stream; a missing GPU is reported, not fatal, unless asked for.
        let (robot, _) = dense_stream(8, 1.0, 1);
        let mut probe = MapperConfig::new(robot);
        probe.backend = BackendChoice::Gpu;
        probe.adapter = adapter.clone();
        match conegrid::Mapper::new(probe) {
            Ok(_) => out.push((BackendChoice::Gpu, adapter.name)),
            Err(e) if choice == BackendChoice::Gpu => bail!("--backend gpu: {e}"),
            Err(e) => eprintln!("sweep: no GPU backend ({e}); CPU only"),
        }
    }
    Ok(out)
}

fn run_sweep(args: &BenchArgs) -> Result<()> {
    let resolution = args.mapping.resolution.unwrap_or(0.05);
    let backends = available_backends(args)?;
    let mut rows: Vec<(String, usize, f64, BenchRun)> = Vec::new();
    for (backend, adapter) in &backends {
        for &range in &args.sweep_ranges {
            for &beams in &args.sweep_beams {
                let (robot, scans) = dense_stream(beams, range, args.dense_scans);
                let mut config = MapperConfig::new(robot);
                config.resolution = resolution;
                args.mapping.backend.apply(&mut config)?;
                config.backend = backend.clone();
                config.adapter.name = adapter.clone();
                let run = time_mapping(&config, &scans, args.repeat)
                    .with_context(|| format!("{beams} beams, {range} m at {resolution} m"))?;
                let label = match backend {
                    BackendChoice::Cpu => "cpu".to_string(),
                    _ => format!("gpu ({})", run.adapter),
                };
                eprintln!(
                    "{label}: {beams} beams x {range} m: {:.1} M cell updates/s",
                    run.cell_updates_per_s / 1e6
                );
                rows.push((label, beams, range, run));
            }
        }
    }
    let csv_path = args
        .csv
        .clone()
        .unwrap_or_else(|| args.plot.with_extension("csv"));
    conegrid::io::output::write_file(&csv_path, |f| {
        writeln!(f, "backend,adapter,beams_per_scan,range_m,resolution_m,scans,cell_updates,seconds,cell_updates_per_s,beams_per_s")?;
        for (label, beams, range, r) in &rows {
            let backend = label.split(' ').next().unwrap_or(label);
            writeln!(
                f,
                "{backend},\"{}\",{beams},{range},{resolution},{},{},{:.6},{:.0},{:.0}",
                r.adapter.replace('"', "'"),
                r.scans,
                r.cell_updates,
                r.seconds,
                r.cell_updates_per_s,
                r.beams_per_s
            )?;
        }
        Ok(())
    })?;
    plot(&args.plot, &rows, resolution)?;
    println!("wrote {} and {}", args.plot.display(), csv_path.display());
    Ok(())
}

fn plot(path: &Path, rows: &[(String, usize, f64, BenchRun)], resolution: f64) -> Result<()> {
    use plotters::prelude::*;
    // Drawn in memory, then written like every other output: staged and renamed.
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (960, 600)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let max_beams = rows.iter().map(|r| r.1).max().unwrap_or(1) as f64;
        let min_beams = rows.iter().map(|r| r.1).min().unwrap_or(1) as f64;
        let max_rate = rows
            .iter()
            .map(|r| r.3.cell_updates_per_s / 1e6)
            .fold(1.0, f64::max);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("conegrid update throughput ({} m cells)", resolution),
                ("sans-serif", 22),
            )
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(
                (min_beams * 0.8..max_beams * 1.25).log_scale(),
                (0.1f64..max_rate * 2.0).log_scale(),
            )
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("beams per scan")
            .y_desc("M cell updates / s")
            .draw()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut series: Vec<(String, f64)> = rows.iter().map(|r| (r.0.clone(), r.2)).collect();
        series.dedup();
        for (i, (label, range)) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| &r.0 == label && r.2 == *range)
                .map(|r| (r.1 as f64, r.3.cell_updates_per_s / 1e6))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(|e| anyhow::anyhow!("{e}"))?
                .label(format!("{label}, {range} m"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            chart
                .draw_series(pts.iter().map(|p| Circle::new(*p, 3, color.filled())))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    conegrid::io::output::write_file(path, |w| w.write_all(svg.as_bytes()))?;
    Ok(())
}

/// `bench --stream`: per-frame insert latency, scans or clouds inserted one at a time.
fn run_stream(args: &BenchArgs, config: &MapperConfig, frames: Frames<'_>) -> Result<()> {
    let run = conegrid::bench::time_frame_stream(config, frames, args.repeat)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&run).expect("a stream run serializes")
        );
    } else {
        let rate = match (run.sensor_hz, run.realtime_factor) {
            (Some(hz), Some(f)) => format!("; the sensor runs at {hz:.1} Hz: {f:.1}x real time"),
            _ => String::new(),
        };
        let (what, per) = match (run.points_per_cloud, run.points_per_s) {
            (Some(p), Some(ps)) => (
                format!("clouds of {p:.0} points ({:.0} rays)", run.beams_per_scan),
                format!(", {:.2} M points/s", ps / 1e6),
            ),
            _ => (
                format!("scans of {:.0} beams", run.beams_per_scan),
                String::new(),
            ),
        };
        println!(
            "{}: {} {what} one at a time, {} timed: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms each; {:.1} per second sustained{per}{rate}",
            run.backend, run.scans, run.samples, run.p50_ms, run.p99_ms, run.max_ms, run.scans_per_s,
        );
    }
    Ok(())
}
