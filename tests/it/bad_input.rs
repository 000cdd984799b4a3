//! Regression tests for what an outside fuzzing campaign found (issue 14): inputs that
//! made `conegrid` allocate without a bound, hang, leave files behind or give an unclear
//! error. Each runs the binary as a user would and checks the error names the culprit.

#![cfg(feature = "cli")]

use std::fs;
use std::path::Path;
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

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The names in `dir`, sorted.
fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A CARMEN FLASER line: 180 readings of `range` m from pose (x, y, 0) at time t.
fn flaser(x: f64, y: f64, t: f64, range: f64) -> String {
    let ranges = vec![format!("{range}"); 180].join(" ");
    format!("FLASER 180 {ranges} {x} {y} 0 {x} {y} 0 {t} test {t}\n")
}

/// One pose 100 km from the others used to make `map` ask for a 10 GB raster and abort.
/// Now it is an error naming the extent and the outlying scan, and `--crop` maps the rest.
#[test]
fn a_far_away_pose_is_an_error_naming_it_and_crop_maps_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("far.log");
    let mut text = String::new();
    for k in 0..5 {
        text += &flaser(0.1 * k as f64, 0.0, k as f64, 2.0);
    }
    text += &flaser(100_000.0, 100_000.0, 5.0, 2.0);
    fs::write(&log, text).unwrap();
    let out = dir.path().join("m");
    let o = conegrid(&["map", s(&log), "--out", s(&out), "-q"]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("conegrid: error: the map spans x "), "{err}");
    assert!(
        err.contains("more than --max-raster-cells 268435456"),
        "{err}"
    );
    assert!(err.contains("far.log:6 (scan 6 of 6, time 5 s)"), "{err}");
    assert!(err.contains("x 100000.000 m"), "{err}");
    assert!(err.contains("--crop"), "{err}");
    assert_eq!(entries(dir.path()), ["far.log"], "nothing written");

    let o = conegrid(&[
        "map",
        s(&log),
        "--out",
        s(&out),
        "-q",
        "--crop",
        "-5,-5,5,5",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let yaml = fs::read_to_string(dir.path().join("m.yaml")).unwrap();
    // Whole tiles around the crop (64 cells at 5 cm is 3.2 m), within the observed
    // area: the lidar looks along +x from x = 0.
    assert!(yaml.contains("origin: [0.0, -3.2, 0.0]"), "{yaml}");

    let o = conegrid(&["map", s(&log), "--out", s(&out), "--crop", "50,50,60,60"]);
    assert!(
        stderr(&o).contains("nothing was observed inside --crop"),
        "{}",
        stderr(&o)
    );
    for bad in ["1,2,3", "1,1,0,2", "a,b,c,d", "0,0,1e12,1"] {
        let o = conegrid(&["map", s(&log), "--out", s(&out), "--crop", bad]);
        assert!(stderr(&o).contains("--crop"), "{bad}: {}", stderr(&o));
    }
    let o = conegrid(&[
        "map",
        s(&log),
        "--out",
        s(&out),
        "--max-raster-cells",
        "100",
    ]);
    assert!(
        stderr(&o).contains("more than --max-raster-cells 100"),
        "{}",
        stderr(&o)
    );
}

/// An invalid `--spread-strength` was ignored when the radius was 0.
#[test]
fn an_invalid_spread_strength_is_an_error_even_without_spreading() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("a.log");
    fs::write(&log, flaser(0.0, 0.0, 0.0, 2.0)).unwrap();
    let out = dir.path().join("m");
    for bad in ["-1", "7", "NaN"] {
        let flag = format!("--spread-strength={bad}");
        let o = conegrid(&["map", s(&log), "--out", s(&out), &flag]);
        let err = stderr(&o);
        assert!(
            !o.status.success() && err.contains("--spread-strength"),
            "{bad}: {err}"
        );
    }
    let o = conegrid(&[
        "map",
        s(&log),
        "--out",
        s(&out),
        "-q",
        "--spread-strength",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

fn square_world(dir: &Path) -> std::path::PathBuf {
    let world = dir.join("w.toml");
    fs::write(&world, "[bounds]\nmin = [0.0, 0.0]\nmax = [6.0, 6.0]\n").unwrap();
    world
}

/// `laps 1000000000` used to be expanded into memory before `--scans` limited anything
/// (a 4 GB allocation and an abort). Now laps are expanded only as far as the scans
/// reach, and without `--scans` so many laps are an error.
#[test]
fn a_huge_lap_count_is_bounded_by_scans_or_refused() {
    let dir = tempfile::tempdir().unwrap();
    let world = square_world(dir.path());
    let path = dir.path().join("p.txt");
    fs::write(&path, "1 1\n5 1\n5 5\nlaps 1000000000\n").unwrap();
    let log = dir.path().join("sim.log");
    let args = [
        "simulate",
        "--world",
        s(&world),
        "--path",
        s(&path),
        "--out",
        s(&log),
    ];
    let o = conegrid(&[&args[..], &["--scans", "5", "--sensor", "sonar16"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = conegrid(&[&args[..], &["--sensor", "sonar16"]].concat());
    let err = stderr(&o);
    assert!(
        !o.status.success() && err.contains("1000000000 laps"),
        "{err}"
    );
    let o = conegrid(&[&args[..], &["--scans", "99999999999"]].concat());
    assert!(
        stderr(&o).contains("more than the 1000000"),
        "{}",
        stderr(&o)
    );
}

/// `simulate` left `sim.log` (and some truth files) behind when a later output failed.
/// Now every output is checked first and all are renamed as one set.
#[test]
fn simulate_writes_all_of_its_outputs_or_none() {
    let dir = tempfile::tempdir().unwrap();
    let world = square_world(dir.path());
    let log = dir.path().join("sim.log");
    let base = [
        "simulate",
        "--world",
        s(&world),
        "--out",
        s(&log),
        "--scans",
        "3",
    ];
    let missing = dir.path().join("no/such/truth");
    let o = conegrid(&[&base[..], &["--truth-out", s(&missing)]].concat());
    assert!(
        !o.status.success() && stderr(&o).contains("no/such"),
        "{}",
        stderr(&o)
    );
    assert_eq!(entries(dir.path()), ["w.toml"]);
    let truth = dir.path().join("t");
    fs::create_dir(dir.path().join("t.seen.pgm")).unwrap();
    let o = conegrid(&[&base[..], &["--truth-out", s(&truth)]].concat());
    assert!(
        !o.status.success() && stderr(&o).contains("t.seen.pgm"),
        "{}",
        stderr(&o)
    );
    assert_eq!(entries(dir.path()), ["t.seen.pgm", "w.toml"]);
    fs::remove_dir(dir.path().join("t.seen.pgm")).unwrap();
    let o = conegrid(&[&base[..], &["--truth-out", s(&truth)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        entries(dir.path()),
        [
            "sim.log",
            "t.pgm",
            "t.seen.pgm",
            "t.seen.yaml",
            "t.yaml",
            "w.toml"
        ]
    );
    #[cfg(unix)]
    for name in ["sim.log", "t.pgm", "t.seen.yaml"] {
        use std::os::unix::fs::PermissionsExt;
        let mode = fs::metadata(dir.path().join(name))
            .unwrap()
            .permissions()
            .mode();
        assert_ne!(
            mode & 0o044,
            0,
            "{name} readable beyond the owner (mode {mode:o})"
        );
    }
}

/// A log name that is an empty string got clap's "a value is required ... but none was
/// supplied"; now it is named by its position.
#[test]
fn an_empty_log_name_is_named_by_its_position() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("a.log");
    fs::write(&log, flaser(0.0, 0.0, 0.0, 2.0)).unwrap();
    let out = dir.path().join("m");
    let o = conegrid(&["map", s(&log), "", "--out", s(&out)]);
    let err = stderr(&o);
    assert!(err.contains("log 2 of 2 is an empty string"), "{err}");
}

/// `--skip-bad-lines` skipped malformed lines but not a line-format line whose beam count
/// its sensor does not have: that failed the whole run at mapping time.
#[test]
fn skip_bad_lines_skips_a_wrong_beam_count() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("s.log");
    let ring = |n: usize| vec!["1.0"; n].join(" ");
    fs::write(
        &log,
        format!(
            "S 0 0 0 0 0 {}\nS 1 0 0 0 0 {}\nS 2 0 0 0 0 {}\n",
            ring(16),
            ring(3),
            ring(16)
        ),
    )
    .unwrap();
    let out = dir.path().join("m");
    let args = [
        "map",
        s(&log),
        "--out",
        s(&out),
        "--sensor",
        "sonar16",
        "-q",
    ];
    let o = conegrid(&args);
    assert!(
        !o.status.success() && stderr(&o).contains("s.log:2"),
        "{}",
        stderr(&o)
    );
    let o = conegrid(&[&args[..], &["--skip-bad-lines"]].concat());
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        summary.contains("Mapped 2 scans") && summary.contains("1 malformed lines skipped"),
        "{summary}"
    );
}

/// A `metadata.yaml` that is a directory was silently ignored (the bag read as a bare
/// directory of storage files).
#[test]
fn a_metadata_yaml_that_is_a_directory_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bag");
    fs::create_dir_all(bag.join("metadata.yaml")).unwrap();
    let o = conegrid(&["info", s(&bag)]);
    let err = stderr(&o);
    assert!(
        !o.status.success() && err.contains("metadata.yaml: is not a file"),
        "{err}"
    );
}

/// The five files of a map under `prefix`, or `None` for each that is absent.
fn map_files(prefix: &Path) -> Vec<Option<Vec<u8>>> {
    ["pgm", "yaml", "png", "npy", "state.json"]
        .iter()
        .map(|e| fs::read(format!("{}.{e}", prefix.display())).ok())
        .collect()
}

/// A log whose map is large enough (a 100 m square) that writing it takes a while.
fn wide_log(shift: f64) -> String {
    let mut text = String::new();
    for k in 0..25 {
        let (x, y) = (f64::from(k % 5) * 20.0 + shift, f64::from(k / 5) * 20.0);
        text += &flaser(x, y, f64::from(k), 15.0);
    }
    text
}

/// SIGKILL at seeded random moments while `map` runs (reading, mapping, writing): the
/// prefix then holds the previous complete set of five files, or none where there was
/// none, or, once an interrupted rename is finished from its journal (what the next
/// `map` or `--resume` does first), the complete new set; never a mixture.
#[cfg(unix)]
#[test]
fn a_killed_map_leaves_a_complete_set_never_a_torn_one() {
    let dir = tempfile::tempdir().unwrap();
    let (old_log, new_log) = (dir.path().join("old.log"), dir.path().join("new.log"));
    fs::write(&old_log, wide_log(0.0)).unwrap();
    fs::write(&new_log, wide_log(3.0)).unwrap();
    // Each reference under its own directory with the same name as the runs' prefix:
    // the YAML names its image.
    let reference = |log: &Path, name: &str| {
        fs::create_dir(dir.path().join(name)).unwrap();
        let prefix = dir.path().join(name).join("m");
        let o = conegrid(&["map", s(log), "--out", s(&prefix), "-q"]);
        assert!(o.status.success(), "{}", stderr(&o));
        map_files(&prefix)
    };
    let old = reference(&old_log, "old");
    let started = std::time::Instant::now();
    let new = reference(&new_log, "new");
    let run_time = started.elapsed();
    assert_ne!(old, new);
    let mut seed: u64 = 0x5eed_0014;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed % 1000) as f64 / 1000.0
    };
    let (mut finished, mut kills) = (0, 0);
    for round in 0..8 {
        let work = dir.path().join(format!("r{round}"));
        fs::create_dir(&work).unwrap();
        let prefix = work.join("m");
        let had_old = round % 2 == 0;
        if had_old {
            for (ext, bytes) in ["pgm", "yaml", "png", "npy", "state.json"].iter().zip(&old) {
                fs::write(
                    format!("{}.{ext}", prefix.display()),
                    bytes.as_ref().unwrap(),
                )
                .unwrap();
            }
        }
        let mut child = Command::new(env!("CARGO_BIN_EXE_conegrid"))
            .args(["map", s(&new_log), "--out", s(&prefix), "-q"])
            .env("CONEGRID_BACKEND", "cpu")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(run_time.mul_f64(1.2 * next()));
        if child.try_wait().unwrap().is_none() {
            kills += 1;
        }
        let _ = child.kill(); // SIGKILL
        child.wait().unwrap();
        if conegrid::mapfile::finish_interrupted_write(&prefix).unwrap() {
            finished += 1;
        }
        let now = map_files(&prefix);
        let none = vec![None; 5];
        assert!(
            now == new || (had_old && now == old) || (!had_old && now == none),
            "round {round}: a torn set: {:?}",
            now.iter()
                .zip(old.iter().zip(&new))
                .map(|(f, (o, n))| if f == n {
                    "new"
                } else if f == o {
                    "old"
                } else if f.is_none() {
                    "absent"
                } else {
                    "other"
                })
                .collect::<Vec<_>>()
        );
    }
    println!("{kills} of 8 runs killed, {finished} finished from a journal");
}

/// Output errors named tempfile's hidden temporary (`.m.pgm.XXXXXX.tmp`), a name the
/// user never gave; they name the target's directory or the target now.
#[cfg(unix)]
#[test]
fn output_errors_name_the_target_not_the_temporary() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("a.log");
    fs::write(&log, flaser(0.0, 0.0, 0.0, 2.0)).unwrap();
    let out_dir = dir.path().join("ro");
    fs::create_dir(&out_dir).unwrap();
    fs::set_permissions(&out_dir, fs::Permissions::from_mode(0o555)).unwrap();
    let probe = out_dir.join("probe");
    if fs::write(&probe, b"x").is_ok() {
        println!("skipped: running as a user who can write into a read-only directory");
        return;
    }
    let o = conegrid(&["map", s(&log), "--out", s(&out_dir.join("m")), "-q"]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("ro: "), "{err}");
    assert!(!err.contains(".tmp"), "{err}");
}

/// SQLite refuses paths of 512 bytes or more with "unable to open database file"; now
/// the error says so and what to do.
#[test]
fn a_sqlite_bag_path_too_long_for_sqlite_says_so() {
    let db3 = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/rosbag2/turtlebot60_sqlite3/turtlebot60_sqlite3.db3");
    let dir = tempfile::tempdir().unwrap();
    let mut deep = dir.path().to_path_buf();
    while deep.as_os_str().len() < 600 {
        deep.push("a".repeat(100));
    }
    fs::create_dir_all(&deep).unwrap();
    let long = deep.join("bag.db3");
    fs::copy(&db3, &long).unwrap();
    let o = conegrid(&["info", s(&long)]);
    let err = stderr(&o);
    assert!(
        !o.status.success()
            && err.contains("SQLite opens no file whose absolute path has 512 bytes"),
        "{err}"
    );
    // The bag's path is said once, not twice.
    assert_eq!(err.matches("bag.db3").count(), 1, "{err}");
}

/// The bag summary read "skipped: 60 scans from …; nothing skipped" for scans that were
/// mapped; now "skipped" lists only what was skipped, and nothing when nothing was.
#[test]
fn the_bag_summary_lists_only_what_was_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let bag =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbag2/turtlebot60_sqlite3");
    let out = dir.path().join("m");
    for (extra, skips) in [("clear", false), ("skip", true)] {
        let o = conegrid(&["map", "-q", s(&bag), "--out", s(&out), "--no-return", extra]);
        let summary = String::from_utf8_lossy(&o.stdout).into_owned();
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            !summary.contains("nothing skipped") && !summary.contains("scans from /"),
            "{summary}"
        );
        assert_eq!(summary.contains("; skipped: "), skips, "{summary}");
    }
}

/// Cloud sequences are read whole before anything is mapped: a bad file late in the
/// folder is an error naming it (and the header line), and no map file is written.
#[test]
fn a_bad_cloud_file_late_in_a_sequence_names_it_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let clouds = dir.path().join("clouds");
    fs::create_dir(&clouds).unwrap();
    let data = Path::new("data/balm-hilti-os0-3scans");
    for f in ["full000.pcd", "full001.pcd"] {
        fs::copy(data.join(f), clouds.join(f)).unwrap();
    }
    fs::write(
        clouds.join("full002.pcd"),
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n",
    )
    .unwrap();
    let out_dir = dir.path().join("out");
    fs::create_dir(&out_dir).unwrap();
    let o = conegrid(&[
        "map",
        s(&clouds),
        "--poses",
        s(&data.join("poses.csv")),
        "--out",
        s(&out_dir.join("m")),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("full002.pcd:3"), "{e}");
    assert!(e.contains("SIZE"), "{e}");
    assert!(entries(&out_dir).is_empty(), "{:?}", entries(&out_dir));
    // Fewer poses than files is an error naming the first file without one.
    let poses = dir.path().join("poses.tum");
    fs::write(&poses, "0 0 0 0 0 0 0 1\n").unwrap();
    fs::write(
        clouds.join("full002.pcd"),
        fs::read(data.join("full002.pcd")).unwrap(),
    )
    .unwrap();
    let o = conegrid(&[
        "map",
        s(&clouds),
        "--poses",
        s(&poses),
        "--out",
        s(&out_dir.join("m")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("full001.pcd"), "{}", stderr(&o));
    assert!(entries(&out_dir).is_empty());
    // A folder of clouds without poses says what it needs.
    let o = conegrid(&["map", s(&clouds), "--out", s(&out_dir.join("m"))]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("--poses"), "{e}");
}

/// A band the wrong way round and an unknown ground mode are refused by flag name.
#[test]
fn bad_cloud_flags_are_named() {
    let data = Path::new("data/balm-hilti-os0-3scans");
    let dir = tempfile::tempdir().unwrap();
    for (flag, value, says) in [
        ("--height-band", "2,0.2", "MIN <= MAX"),
        ("--height-band", "0.2", "MIN,MAX"),
        ("--ground", "maybe", "--ground must be auto or off"),
        (
            "--outside-band",
            "sometimes",
            "--outside-band must be ignore or clear",
        ),
        ("--mark-range", "nan", "mark range"),
    ] {
        let o = conegrid(&[
            "map",
            s(data),
            "--poses",
            s(&data.join("poses.csv")),
            "--out",
            s(&dir.path().join("m")),
            flag,
            value,
        ]);
        assert!(!o.status.success(), "{flag} {value}");
        assert!(stderr(&o).contains(says), "{flag} {value}: {}", stderr(&o));
    }
    assert!(entries(dir.path()).is_empty());
}
