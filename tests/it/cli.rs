//! The `conegrid` binary end to end: the demo, bad input (clear errors, no output left
//! behind), resume through files, and agreement with OctoMap's map of the Intel log.

#![cfg(feature = "cli")]

use crate::support::gpu as gpu_support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn conegrid(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_conegrid"))
        .args(args)
        .env("CONEGRID_BACKEND", "cpu")
        .output()
        .expect("run conegrid")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn intel_log_text() -> String {
    use std::io::Read;
    let gz =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("data/intel-corrected.log.gz"))
            .unwrap();
    let mut s = String::new();
    flate2::read::GzDecoder::new(&gz[..])
        .read_to_string(&mut s)
        .unwrap();
    s
}

fn outputs(prefix: &Path) -> Vec<PathBuf> {
    ["pgm", "yaml", "png", "npy", "state.json"]
        .iter()
        .map(|e| PathBuf::from(format!("{}.{e}", prefix.display())))
        .collect()
}

#[test]
fn demo_writes_the_intel_map() {
    let dir = tempfile::tempdir().unwrap();
    let o = conegrid(&["demo", "--out", dir.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(summary.contains("Mapped 910 scans"), "{summary}");
    for p in outputs(&dir.path().join("intel")) {
        assert!(p.is_file(), "{} missing", p.display());
    }
    let yaml = std::fs::read_to_string(dir.path().join("intel.yaml")).unwrap();
    assert!(
        yaml.contains("image: intel.pgm") && yaml.contains("resolution: 0.05"),
        "{yaml}"
    );
}

/// With the default backend on a machine without a desktop session, the demo prints its
/// summary and nothing that reads as an error (Mesa's Vulkan layer and GL probe both
/// complain about `XDG_RUNTIME_DIR` unless conegrid keeps them quiet).
#[test]
fn the_default_backend_prints_no_error_on_a_headless_machine() {
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_conegrid"))
        .args(["demo", "--out", dir.path().to_str().unwrap()])
        .env_remove("CONEGRID_BACKEND")
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .expect("run conegrid");
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(!err.lines().any(|l| l.contains("error")), "stderr:\n{err}");
}

/// Each bad input fails with a message naming the file (and line where there is one),
/// and leaves no output file.
#[test]
fn bad_input_is_reported_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let good = "FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 1.0 host 1.0\n";
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "malformed.log",
            format!("{good}FLASER 3 1.0 abc 3.0 0 0 0 0 0 0 1.0 host 1.0\n"),
            "malformed.log:2",
        ),
        (
            "count.log",
            format!("{good}{good}FLASER 4 1.0 2.0 3.0 0 0 0 0 0 0 1.0 host 1.0\n"),
            "count.log:3",
        ),
        (
            "nan.log",
            format!("FLASER 3 1.0 2.0 3.0 nan 0 0 0 0 0 1.0 host 1.0\n{good}"),
            "nan.log:1",
        ),
        (
            "inf.log",
            format!("{good}FLASER 3 1.0 2.0 3.0 0 inf 0 0 0 0 1.0 host 1.0\n"),
            "inf.log:2",
        ),
        ("empty.log", String::new(), "empty.log"),
    ];
    for (name, text, needle) in &cases {
        let log = dir.path().join(name);
        std::fs::write(&log, text).unwrap();
        let prefix = dir.path().join(format!("out-{name}"));
        let o = conegrid(&[
            "map",
            log.to_str().unwrap(),
            "--out",
            prefix.to_str().unwrap(),
        ]);
        assert!(!o.status.success(), "{name} was accepted");
        let err = stderr(&o);
        assert!(
            err.contains(needle),
            "{name}: error does not name {needle}: {err}"
        );
        assert!(!err.contains("panicked"), "{name}: {err}");
        for p in outputs(&prefix) {
            assert!(!p.exists(), "{name}: {} was written", p.display());
        }
    }
    // A missing file and a directory.
    let prefix = dir.path().join("out-missing");
    let o = conegrid(&[
        "map",
        dir.path().join("nope.log").to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("nope.log"),
        "{}",
        stderr(&o)
    );
    let o = conegrid(&[
        "map",
        dir.path().to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("directory"),
        "{}",
        stderr(&o)
    );
    // A bad line after good logs: nothing is written for the good ones either.
    let good_log = dir.path().join("good.log");
    std::fs::write(&good_log, good).unwrap();
    let o = conegrid(&[
        "map",
        good_log.to_str().unwrap(),
        dir.path().join("malformed.log").to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(outputs(&prefix).iter().all(|p| !p.exists()));
    // With --skip-bad-lines the malformed line is skipped and counted.
    let o = conegrid(&[
        "map",
        dir.path().join("malformed.log").to_str().unwrap(),
        "--skip-bad-lines",
        "--out",
        prefix.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 malformed lines skipped"));
}

#[test]
fn bad_flags_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("a.log");
    std::fs::write(&log, "FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 1.0 host 1.0\n").unwrap();
    let out = dir.path().join("o");
    for (flags, needle) in [
        (vec!["--resolution", "0"], "resolution"),
        (vec!["--fusion", "avg"], "fusion"),
        (vec!["--sensor", "radar"], "preset"),
        (vec!["--p-hit", "0.3"], "p_hit"),
        (vec!["--max-range=-1"], "max-range"),
        (vec!["--backend", "tpu"], "backend"),
        (vec!["--window", "10"], "--window"),
        (vec!["--window", "10,-1"], "window"),
        (vec!["--decay", "0"], "decay"),
    ] {
        let mut args = vec!["map", log.to_str().unwrap(), "--out", out.to_str().unwrap()];
        args.extend(flags.iter());
        let o = conegrid(&args);
        assert!(!o.status.success(), "{flags:?} accepted");
        assert!(stderr(&o).contains(needle), "{flags:?}: {}", stderr(&o));
    }
}

/// Mapping the first half of the Intel log, then resuming with the second half, writes
/// the same bytes as one uninterrupted run.
#[test]
fn resume_through_files_equals_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let text = intel_log_text();
    let lines: Vec<&str> = text.lines().collect();
    let cut = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l.starts_with("FLASER"))
        .nth(455)
        .unwrap()
        .0;
    let (a, b) = (dir.path().join("a.log"), dir.path().join("b.log"));
    std::fs::write(&a, lines[..cut].join("\n")).unwrap();
    std::fs::write(&b, lines[cut..].join("\n")).unwrap();
    let full = dir.path().join("full");
    let half = dir.path().join("half");
    let rest = dir.path().join("rest");
    let p = |x: &Path| x.to_str().unwrap().to_string();
    for args in [
        vec!["map".to_string(), p(&a), p(&b), "--out".into(), p(&full)],
        vec!["map".to_string(), p(&a), "--out".into(), p(&half)],
        vec![
            "map".to_string(),
            p(&b),
            "--resume".into(),
            p(&half),
            "--out".into(),
            p(&rest),
        ],
    ] {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = conegrid(&args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    }
    for ext in ["npy", "pgm", "png"] {
        let x = std::fs::read(format!("{}.{ext}", full.display())).unwrap();
        let y = std::fs::read(format!("{}.{ext}", rest.display())).unwrap();
        assert!(x == y, "{ext} differs after resume");
    }
    // The YAML differs only in the image's file name.
    let yaml = |p: &Path| {
        std::fs::read_to_string(format!("{}.yaml", p.display()))
            .unwrap()
            .replace("image: full.pgm", "image: rest.pgm")
    };
    assert_eq!(yaml(&full), yaml(&rest));
    // Resuming with another model is refused.
    let o = conegrid(&[
        "map",
        &p(&b),
        "--resume",
        &p(&half),
        "--p-hit",
        "0.8",
        "--out",
        &p(&dir.path().join("x")),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("resume"),
        "{}",
        stderr(&o)
    );
}

/// The Intel log at 5 cm, 30 m max range, default model and max fusion agrees with
/// OctoMap's map (../shared/reference-maps) on >= 97 % of the cells both know, with
/// occupied F1 >= 0.9 at one cell's tolerance, by ../shared/tools/mapcmp.py.
#[test]
#[ignore = "reads ../shared (outside the repository); scripts/test runs it where that folder exists"]
fn intel_map_agrees_with_octomap() {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    let reference = shared.join("reference-maps/intel.octomap.yaml");
    let tool = shared.join("tools/mapcmp.py");
    assert!(
        reference.is_file() && tool.is_file(),
        "{} or {} absent (they live outside the repository)",
        reference.display(),
        tool.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let o = conegrid(&["demo", "--out", dir.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let ours = dir.path().join("intel.yaml");
    let cmp = Command::new("python3")
        .arg(&tool)
        .arg(&ours)
        .arg(&reference)
        .args(["--tol", "1"])
        .output()
        .expect("python3");
    assert!(
        cmp.status.success(),
        "mapcmp failed (needs numpy and PyYAML): {}",
        stderr(&cmp)
    );
    let line = String::from_utf8_lossy(&cmp.stdout);
    println!("mapcmp: {line}");
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    let agreement = v["agreement_known"].as_f64().unwrap();
    let f1 = v["occ_f1"].as_f64().unwrap();
    assert!(agreement >= 0.97, "agreement {agreement} < 0.97: {line}");
    assert!(f1 >= 0.9, "occupied F1 {f1} < 0.9: {line}");
}

/// Sonar and IR logs in the line format map through the cone model, with a TOML robot
/// naming two sensors.
#[test]
fn line_format_sonar_and_ir_logs_map() {
    let dir = tempfile::tempdir().unwrap();
    let robot = dir.path().join("robot.toml");
    std::fs::write(
        &robot,
        r#"
        [[sensor]]
        name = "sonar"
        kind = "cone"
        ring = { count = 4, radius = 0.2 }
        beam_width_deg = 30
        max_range = 3.0

        [[sensor]]
        name = "ir"
        kind = "cone"
        beams = [{ x = 0.1, y = 0.0, yaw_deg = 0 }]
        beam_width_deg = 6
        min_range = 0.1
        max_range = 0.8
        weighting = "falloff"
        "#,
    )
    .unwrap();
    let log = dir.path().join("sonar.log");
    let mut text = String::from("# t x y theta sensor ranges\n");
    for i in 0..20 {
        let x = 0.05 * i as f64;
        text.push_str(&format!(
            "S {} {x} 0 0 sonar 2.0 1.5 nan -\n",
            i as f64 * 0.1
        ));
        text.push_str(&format!("S {} {x} 0 0 1 0.5\n", i as f64 * 0.1 + 0.05));
    }
    std::fs::write(&log, text).unwrap();
    let prefix = dir.path().join("m");
    let o = conegrid(&[
        "map",
        log.to_str().unwrap(),
        "--sensor",
        robot.to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(
        summary.contains("Mapped 40 scans") && summary.contains("20 unreported"),
        "{summary}"
    );
    let pgm = std::fs::read(format!("{}.pgm", prefix.display())).unwrap();
    assert!(pgm.contains(&0), "no occupied cell");
    assert!(pgm.contains(&254), "no free cell");
    // A wrong beam count for the ring names the line.
    std::fs::write(&log, "S 0 0 0 0 sonar 1.0 1.0\n").unwrap();
    let o = conegrid(&[
        "map",
        log.to_str().unwrap(),
        "--sensor",
        robot.to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("sonar.log:1"),
        "{}",
        stderr(&o)
    );
}

/// `--backend gpu` on the real Intel log writes a `.npy` (and PGM) byte-identical to
/// `--backend cpu`.
#[test]
fn gpu_and_cpu_write_identical_maps() {
    if !gpu_support::gpu_or_skip("gpu_and_cpu_write_identical_maps") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/intel-corrected.log.gz");
    let mut outs = Vec::new();
    for backend in ["cpu", "gpu"] {
        let prefix = dir.path().join(backend);
        let o = conegrid(&[
            "map",
            log.to_str().unwrap(),
            "--backend",
            backend,
            "--out",
            prefix.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{backend}: {}", stderr(&o));
        let summary = String::from_utf8_lossy(&o.stdout).into_owned();
        assert!(summary.contains(&format!("on {backend}")), "{summary}");
        outs.push(prefix);
    }
    for ext in ["npy", "pgm"] {
        let a = std::fs::read(format!("{}.{ext}", outs[0].display())).unwrap();
        let b = std::fs::read(format!("{}.{ext}", outs[1].display())).unwrap();
        assert!(a == b, "{ext}: GPU and CPU maps differ");
    }
}

/// `bench --json` prints one line with the fields the benchmark table is built from.
#[test]
fn bench_json_reports_the_counts_and_rates() {
    let o = conegrid(&["bench", "--backend", "cpu", "--repeat", "1", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let line = String::from_utf8(o.stdout).unwrap();
    assert_eq!(line.lines().count(), 1, "{line}");
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    for field in [
        "backend",
        "adapter",
        "scans",
        "beams",
        "cell_updates",
        "seconds",
        "cell_updates_per_s",
        "beams_per_s",
        "scans_per_s",
        "peak_rss_bytes",
    ] {
        assert!(!v[field].is_null(), "{field} missing: {line}");
    }
    // The embedded Intel log at the defaults: the counts OctoMap agrees with.
    assert_eq!(v["scans"], 910);
    assert_eq!(v["cell_updates"], 8_759_190);
    let (updates, seconds) = (
        v["cell_updates"].as_f64().unwrap(),
        v["seconds"].as_f64().unwrap(),
    );
    let rate = v["cell_updates_per_s"].as_f64().unwrap();
    assert!((rate - updates / seconds).abs() <= 1e-6 * rate, "{line}");
}

/// `bench --stream` inserts scans one at a time and reports the latency distribution.
#[test]
fn bench_stream_reports_latency_percentiles() {
    let o = conegrid(&[
        "bench",
        "--stream",
        "--backend",
        "cpu",
        "--repeat",
        "1",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["scans"], 910);
    assert_eq!(v["samples"], 910);
    let (p50, p99, max) = (
        v["p50_ms"].as_f64().unwrap(),
        v["p99_ms"].as_f64().unwrap(),
        v["max_ms"].as_f64().unwrap(),
    );
    assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{v}");
    // The log's timestamps give the sensor's rate.
    assert!(v["sensor_hz"].as_f64().unwrap() > 0.0, "{v}");
}

/// A rolling window keeps only the tiles around the robot's last pose, and decay
/// changes the map; both keep the map's bytes independent of the batch size.
#[test]
fn window_and_decay_maps_do_not_depend_on_the_batch() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("intel.log");
    std::fs::write(&log, intel_log_text()).unwrap();
    let map = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec![
            "map",
            log.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ];
        args.extend(extra);
        let o = conegrid(&args);
        assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
        std::fs::read(out.with_extension("npy")).unwrap()
    };
    let full = map("full", &[]);
    let windowed = map("w1", &["--window", "10,10", "--batch", "1"]);
    assert_eq!(
        windowed,
        map("w2", &["--window", "10,10", "--batch", "100"])
    );
    assert!(
        windowed.len() < full.len() / 4,
        "the window kept the whole map"
    );
    let decayed = map("d1", &["--decay", "30", "--batch", "3"]);
    assert_eq!(decayed, map("d2", &["--decay", "30"]));
    assert_ne!(decayed, full);
    assert_eq!(
        decayed.len(),
        full.len(),
        "decay changes values, not the extent"
    );
}

/// The dense stream at its defaults (2,048 beams, 60 m, 1 cm): every beam a hit.
#[test]
fn bench_dense_stream_runs_at_its_defaults() {
    let o = conegrid(&[
        "bench",
        "--dense",
        "--dense-scans",
        "1",
        "--repeat",
        "1",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["beams"], 2048);
    // Each beam walks more than 0.6 × 6,000 cells; nearby cells are shared.
    assert!(v["cell_updates"].as_u64().unwrap() > 2048 * 1000, "{v}");
}

/// `bench --sweep` writes the plot and the same numbers as CSV.
#[test]
fn bench_sweep_writes_plot_and_csv() {
    let dir = tempfile::tempdir().unwrap();
    let (svg, csv) = (dir.path().join("s.svg"), dir.path().join("s.csv"));
    let o = conegrid(&[
        "bench",
        "--sweep",
        "--backend",
        "cpu",
        "--repeat",
        "1",
        "--dense-scans",
        "1",
        "--plot",
        svg.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert!(lines
        .next()
        .unwrap()
        .starts_with("backend,adapter,beams_per_scan,range_m"));
    let rows: Vec<&str> = lines.collect();
    assert!(
        !rows.is_empty() && rows.iter().all(|r| r.starts_with("cpu,")),
        "{text}"
    );
}

#[test]
fn a_bag_maps_with_the_nav2_laser_convention_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbag2/turtlebot60_mcap");
    let npy = |name: &str, extra: &[&str]| -> (Vec<u8>, String) {
        let out = dir.path().join(name);
        let mut args = vec![
            "map",
            "-q",
            bag.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = conegrid(&args);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let npy = std::fs::read(format!("{}.npy", out.display())).unwrap();
        (npy, String::from_utf8_lossy(&o.stdout).into_owned())
    };
    let (default, summary) = npy("default", &[]);
    let (skip, _) = npy("skip", &["--no-return", "skip"]);
    let (clear, clear_summary) = npy("clear", &["--no-return", "clear"]);
    assert_eq!(default, skip);
    assert_ne!(default, clear);
    assert!(
        summary.contains("LaserScan readings +inf or outside"),
        "{summary}"
    );
    assert!(
        !clear_summary.contains("LaserScan readings"),
        "{clear_summary}"
    );
    // Waiting for the end of the bag instead of a second changes nothing here.
    assert_eq!(npy("wait", &["--tf-timeout", "0"]).0, default);
    let o = conegrid(&[
        "map",
        bag.to_str().unwrap(),
        "--out",
        "x",
        "--tf-timeout=-1",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--tf-timeout"), "{}", stderr(&o));
}

/// The raw-odometry log slices in data/ map with the robot their format implies, and a
/// forced format that does not fit is an error naming the line.
#[test]
fn raw_odometry_logs_map_with_their_robots() {
    let dir = tempfile::tempdir().unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("data");
    // (file, scans, beams): Mines scans have 682 beams; Wean 180; Big Wheel Bot records
    // give a sonar and an IR scan of 2 beams each.
    for (file, scans, beams) in [
        ("mines-exp2-lines41-80.dat", 40, 40 * 682),
        ("wean-robotdata1-head.log", 39, 39 * 180),
        ("bigwheel-garden-10-04-20-head.txt", 800, 800 * 2),
    ] {
        let prefix = dir.path().join(file);
        let log = data.join(file);
        let o = conegrid(&[
            "map",
            log.to_str().unwrap(),
            "--out",
            prefix.to_str().unwrap(),
            "--json",
            "-q",
        ]);
        assert!(o.status.success(), "{file}: {}", stderr(&o));
        let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(json["scans"], scans, "{file}");
        let b = &json["beams"];
        // Every beam of every scan is mapped or counted as skipped.
        let counted: u64 = ["beams", "unreported", "deselected", "skipped_no_returns"]
            .iter()
            .map(|k| b[k].as_u64().unwrap())
            .sum();
        assert_eq!(counted, beams, "{file}: {b}");
        assert!(json["known_cells"].as_u64().unwrap() > 100, "{file}");
        for p in outputs(&prefix) {
            assert!(p.is_file(), "{} missing", p.display());
        }
    }
    // The Mines robot leaves out 70 beams at each end of the fan.
    let o = conegrid(&[
        "map",
        data.join("mines-exp2-lines41-80.dat").to_str().unwrap(),
        "--out",
        dir.path().join("m").to_str().unwrap(),
        "-q",
    ]);
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(summary.contains("outside the cone of vision"), "{summary}");

    let o = conegrid(&[
        "map",
        data.join("mines-exp2-lines41-80.dat").to_str().unwrap(),
        "--format",
        "carmen",
        "--out",
        dir.path().join("x").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("mines-exp2-lines41-80.dat:1") || e.contains("line 1"),
        "{e}"
    );
    assert!(e.contains("not a CARMEN record name"), "{e}");
    let o = conegrid(&["map", "x.log", "--format", "csv", "--out", "y"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--format"), "{}", stderr(&o));
}

/// `perturb` writes the same three files for the same seed, a different log for another,
/// and a log that maps back with the times of its truth and relations.
#[test]
fn perturb_is_deterministic_and_its_files_agree() {
    let dir = tempfile::tempdir().unwrap();
    let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/intel-corrected.log.gz");
    let run = |seed: &str, name: &str| -> [String; 3] {
        let files = ["log", "tum", "rel"].map(|e| dir.path().join(format!("{name}.{e}")));
        let o = conegrid(&[
            "perturb",
            log.to_str().unwrap(),
            "--seed",
            seed,
            "-o",
            files[0].to_str().unwrap(),
            "--truth-out",
            files[1].to_str().unwrap(),
            "--relations-out",
            files[2].to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let summary = String::from_utf8_lossy(&o.stdout);
        // The corrected Intel log's times repeat, so synthetic ones are used, and said so.
        assert!(summary.contains("Times: synthetic"), "{summary}");
        files.map(|f| std::fs::read_to_string(f).unwrap())
    };
    let data_lines = |text: &str| -> Vec<Vec<String>> {
        text.lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split_whitespace().map(String::from).collect())
            .collect()
    };
    let a = run("3", "a");
    assert!(a == run("3", "b"), "the same seed wrote other files");
    let c = run("4", "c");
    assert!(a[0] != c[0], "another seed wrote the same log");
    // The truth and the relations do not depend on the seed (only the header says it).
    assert!(data_lines(&a[1]) == data_lines(&c[1]));
    assert!(data_lines(&a[2]) == data_lines(&c[2]));

    let (scans, truth, relations) = (data_lines(&a[0]), data_lines(&a[1]), data_lines(&a[2]));
    assert_eq!(scans.len(), 910);
    assert_eq!(truth.len(), 910);
    assert!(truth.iter().all(|l| l.len() == 8));
    assert!(relations.len() > 100 && relations.iter().all(|l| l.len() == 8));
    // Each scan's timestamp is its truth's.
    for (scan, pose) in scans.iter().zip(&truth) {
        assert_eq!(scan[scan.len() - 3], pose[0]);
    }
    let times: std::collections::HashSet<&String> = truth.iter().map(|l| &l[0]).collect();
    assert!(relations
        .iter()
        .all(|r| times.contains(&r[0]) && times.contains(&r[1])));

    let prefix = dir.path().join("raw");
    let o = conegrid(&[
        "map",
        dir.path().join("a.log").to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
        "-q",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("Mapped 910 scans"));

    let o = conegrid(&[
        "perturb",
        log.to_str().unwrap(),
        "--noise",
        "trans=-1",
        "-o",
        "z",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--noise"), "{}", stderr(&o));
}

/// The fuzzy filter through the command line: a sonar log mapped in two halves with
/// `--resume` writes the same bytes as one run (the fingerprint covers the filter and the
/// footprint), the derived maps are written beside the crisp map, and resuming it as a
/// Bayes map is refused.
#[test]
fn fuzzy_maps_resume_and_write_their_derived_maps() {
    let dir = tempfile::tempdir().unwrap();
    let log = |name: &str, range: std::ops::Range<i32>| {
        let path = dir.path().join(name);
        let mut text = String::new();
        for i in range {
            let x = 0.05 * i as f64;
            let r: Vec<String> = (0..16)
                .map(|k| format!("{}", 0.5 + 0.1 * ((i + k) % 9) as f64))
                .collect();
            text.push_str(&format!(
                "S {} {x} 0 {} sonar {}\n",
                i as f64 * 0.1,
                0.1 * i as f64,
                r.join(" ")
            ));
        }
        std::fs::write(&path, text).unwrap();
        path.to_str().unwrap().to_string()
    };
    let (a, b) = (log("a.log", 0..12), log("b.log", 12..25));
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let flags = [
        "--sensor",
        "sonar16",
        "--filter",
        "fuzzy",
        "--fuzzy-occupied",
        "0.5",
        "--footprint-radius",
        "0.2",
    ];
    let run = |args: &[&str]| {
        let mut all: Vec<&str> = vec!["map"];
        all.extend_from_slice(args);
        all.extend_from_slice(&flags);
        conegrid(&all)
    };
    for args in [
        vec![a.as_str(), b.as_str(), "--out", &p("full")],
        vec![a.as_str(), "--out", &p("half")],
        vec![b.as_str(), "--resume", &p("half"), "--out", &p("rest")],
    ] {
        let o = run(&args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    }
    for ext in [
        "npy",
        "pgm",
        "png",
        "occupied.pgm",
        "empty.pgm",
        "ambiguous.pgm",
        "indeterminate.pgm",
    ] {
        let x = std::fs::read(format!("{}.{ext}", p("full"))).unwrap();
        let y = std::fs::read(format!("{}.{ext}", p("rest"))).unwrap();
        assert!(x == y, "{ext} differs after resume");
    }
    let state = std::fs::read_to_string(format!("{}.state.json", p("full"))).unwrap();
    assert!(
        state.contains("fuzzy") && state.contains("footprint"),
        "{state}"
    );
    let o = conegrid(&[
        "map",
        &b,
        "--sensor",
        "sonar16",
        "--footprint-radius",
        "0.2",
        "--resume",
        &p("half"),
        "--out",
        &p("x"),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("resume"),
        "{}",
        stderr(&o)
    );
}
