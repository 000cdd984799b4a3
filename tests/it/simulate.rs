//! Determinism, log formats, noise, paths, errors, and the mapping round trip:
//! simulate → conegrid::Mapper → raster → write_map → score, for every sensor kind, on
//! every backend in BACKENDS.

#![cfg(feature = "sim")]

use crate::support::cli as common;

use conegrid::io::{parse_log, read_log, ReadOptions};
use conegrid::sensor::Robot;
use conegrid::sim::{self, geom::Vec2, path::PathKind, NoiseSpec, PathSpec, World};
use conegrid::BackendChoice;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn worlds_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("worlds")
}

/// A 6 m x 4 m room with a box and a pillar, and a loop round them.
const ROOM: &str = r#"
name = "room"
start = [1.0, 1.0]
[bounds]
min = [0.0, 0.0]
max = [6.0, 4.0]
[[box]]
min = [2.5, 1.6]
max = [3.5, 2.4]
[[circle]]
center = [4.7, 2.0]
radius = 0.3
[[segment]]
from = [0.0, 2.0]
to = [1.2, 2.0]
"#;

fn room() -> World {
    World::Vector(sim::world::VectorWorld::from_toml_str(ROOM, "room").unwrap())
}

fn room_path() -> PathSpec {
    let mut p = PathSpec::waypoints(
        [
            (1.0, 1.0),
            (5.2, 0.8),
            (5.3, 3.2),
            (0.8, 3.2),
            (1.6, 1.0),
            (1.0, 1.0),
        ]
        .iter()
        .map(|&(x, y)| Vec2::new(x, y))
        .collect(),
    );
    p.motion.rate = 10.0;
    p
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let w = room();
    let robot = Robot::preset("sonar16").unwrap();
    let noise = NoiseSpec::parse("sonar").unwrap();
    let run = |seed: u64, path: &PathSpec| {
        let log = sim::simulate(&w, &robot, path, &noise, seed).unwrap();
        sim::render(&log, &robot, sim::LogFormat::Lines).unwrap()
    };
    let a = run(7, &room_path());
    assert_eq!(a, run(7, &room_path()));
    assert_ne!(a, run(8, &room_path()));
    // The wander too, and its poses change with the seed.
    let mut wander = PathSpec::wander();
    wander.max_scans = Some(50);
    let a = run(7, &wander);
    assert_eq!(a, run(7, &wander));
    let pose_lines = |t: &str| {
        t.lines()
            .filter(|l| l.starts_with('S'))
            .map(|l| l.split(' ').take(5).collect::<Vec<_>>().join(" "))
            .collect::<Vec<_>>()
    };
    assert_ne!(pose_lines(&a), pose_lines(&run(8, &wander)));
    assert_eq!(pose_lines(&a).len(), 50);
}

#[test]
fn noise_free_ranges_are_the_truth_and_noise_is_bounded() {
    let w = room();
    let robot = Robot::preset("lidar").unwrap();
    let clean = sim::simulate(&w, &robot, &room_path(), &NoiseSpec::none(), 1).unwrap();
    for s in &clean.scans {
        assert_eq!(s.ranges, s.truth);
        assert_eq!(s.ranges.len(), 181);
    }
    let noisy = sim::simulate(
        &w,
        &robot,
        &room_path(),
        &NoiseSpec::parse("gauss=0.01").unwrap(),
        1,
    )
    .unwrap();
    let mut n = 0;
    let mut sq = 0.0;
    for s in &noisy.scans {
        for (r, t) in s.ranges.iter().zip(&s.truth) {
            if t.is_finite() {
                sq += (r - t).powi(2);
                n += 1;
            }
        }
    }
    let sigma = (sq / n as f64).sqrt();
    assert!((sigma - 0.01).abs() < 0.001, "empirical sigma {sigma}");
    let drop = sim::simulate(
        &w,
        &robot,
        &room_path(),
        &NoiseSpec::parse("dropout=0.1").unwrap(),
        1,
    )
    .unwrap();
    let rate = drop.stats.dropouts as f64 / drop.stats.beams as f64;
    assert!((rate - 0.1).abs() < 0.01, "{rate}");
}

#[test]
fn lines_and_carmen_logs_read_back() {
    let w = room();
    let robot = Robot::preset("lidar").unwrap();
    let log = sim::simulate(
        &w,
        &robot,
        &room_path(),
        &NoiseSpec::parse("lidar").unwrap(),
        3,
    )
    .unwrap();
    for fmt in [sim::LogFormat::Lines, sim::LogFormat::Carmen] {
        let text = sim::render(&log, &robot, fmt).unwrap();
        let data = parse_log(
            Path::new("sim.log"),
            text.as_bytes(),
            &["laser".to_string()],
            &ReadOptions::default(),
        )
        .unwrap();
        assert_eq!(data.scans.len(), log.scans.len());
        for (a, b) in data.scans.iter().zip(&log.scans) {
            assert!((a.pose.x - b.pose.x).abs() < 1e-6);
            for (ra, rb) in a.ranges.iter().zip(&b.ranges) {
                let ra = ra.unwrap() as f64;
                if rb.is_finite() {
                    assert!((ra - rb).abs() < 1e-5, "{ra} vs {rb}");
                } else {
                    // Lines write inf, CARMEN the max range: both no-returns.
                    assert!(ra >= 30.0);
                }
            }
        }
    }
    // CARMEN cannot describe a sonar ring.
    let sonar = Robot::preset("sonar16").unwrap();
    let log = sim::simulate(&w, &sonar, &room_path(), &NoiseSpec::none(), 3).unwrap();
    let err = sim::render(&log, &sonar, sim::LogFormat::Carmen)
        .unwrap_err()
        .to_string();
    assert!(err.contains("the lines format holds any sensor"), "{err}");
}

/// A beam at 45° onto a floor wall reflects onto a wall it meets head-on: the echo is
/// the whole path, √2 + 2√2 m, three times the true range.
#[test]
fn specular_multipath_comes_back_from_behind() {
    let w = World::Vector(
        sim::world::VectorWorld::from_toml_str(
            "[[segment]]\nfrom = [-5.0, -1.0]\nto = [5.0, -1.0]\n[[segment]]\nfrom = [2.0, 2.0]\nto = [4.0, 0.0]\n",
            "mirror",
        )
        .unwrap(),
    );
    let ray = Robot::from_toml_str(
        "[[sensor]]\nname='r'\nkind='ray'\nfan={start_deg=-45, increment_deg=1, count=1}\nmax_range=10\n",
    )
    .unwrap();
    let cone = Robot::from_toml_str(
        "[[sensor]]\nname='c'\nkind='cone'\nbeams=[{yaw_deg=-45}]\nbeam_width_deg=2\nmax_range=10\n",
    )
    .unwrap();
    let path = PathSpec::waypoints(vec![Vec2::new(0.0, 0.0)]);
    for robot in [ray, cone] {
        let clean = sim::simulate(&w, &robot, &path, &NoiseSpec::none(), 1).unwrap();
        let spec = sim::simulate(
            &w,
            &robot,
            &path,
            &NoiseSpec::parse("specular=30deg").unwrap(),
            1,
        )
        .unwrap();
        let (t, r) = (clean.scans[0].ranges[0], spec.scans[0].ranges[0]);
        assert!((t - 2f64.sqrt()).abs() < 0.03, "{t}");
        assert!((r - 3.0 * 2f64.sqrt()).abs() < 0.05, "{r}");
        assert_eq!(spec.stats.multipath, 1);
        // With a critical angle above 45° the floor echoes directly.
        let direct = sim::simulate(
            &w,
            &robot,
            &path,
            &NoiseSpec::parse("specular=50deg").unwrap(),
            1,
        )
        .unwrap();
        assert_eq!(direct.scans[0].ranges[0], t);
        // With no second wall the echo is lost.
        let lost = sim::simulate(
            &w,
            &robot,
            &path,
            &NoiseSpec::parse("specular=30deg,bounces=0").unwrap(),
            1,
        )
        .unwrap();
        assert!(lost.scans[0].ranges[0].is_infinite());
    }
}

#[test]
fn shipped_paths_keep_their_clearance() {
    for name in [
        "office",
        "corridor_loop",
        "outdoor",
        "home",
        "warehouse",
        "office_b",
        "lab",
    ] {
        let world = World::load(&worlds_dir().join(format!("{name}.toml"))).unwrap();
        let path = PathSpec::from_spec(
            worlds_dir()
                .join(format!("{name}.path.toml"))
                .to_str()
                .unwrap(),
        )
        .unwrap();
        let PathKind::Waypoints { points, closed, .. } = &path.kind else {
            panic!("{name}: expected waypoints")
        };
        let mut pts = points.clone();
        if *closed {
            pts.push(pts[0]);
        }
        for w in pts.windows(2) {
            let n = 200;
            for k in 0..=n {
                let p = w[0] + (w[1] - w[0]) * (k as f64 / n as f64);
                let c = world.clearance(p);
                assert!(
                    c >= 0.35,
                    "{name}: {p:?} on leg {:?} -> {:?} is {c:.3} m from an obstacle",
                    w[0],
                    w[1]
                );
            }
        }
        // And the wander finds its way in each.
        let mut wander = PathSpec::wander();
        wander.max_scans = Some(100);
        let poses = sim::path::poses(&world, &wander, 5).unwrap();
        assert_eq!(poses.len(), 100);
        assert!(poses
            .iter()
            .all(|p| world.clearance(Vec2::new(p.pose.x, p.pose.y)) >= 0.35));
    }
}

#[test]
fn bad_inputs_are_errors_naming_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[[circle]]\ncenter = [1, 2]\nradius = -1\n").unwrap();
    let e = World::load(&bad).unwrap_err().to_string();
    assert!(
        e.contains("bad.toml") && e.contains("circle 1: radius"),
        "{e}"
    );
    std::fs::write(&bad, "[[segment]]\nfrom = [1, 2]\ntoo = [3, 4]\n").unwrap();
    let e = World::load(&bad).unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("too"), "{e}");
    let e = World::load(&dir.path().join("missing.yaml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.yaml"), "{e}");
    let y = dir.path().join("m.yaml");
    std::fs::write(
        &y,
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
    )
    .unwrap();
    let e = World::load(&y).unwrap_err().to_string();
    assert!(e.contains("m.yaml") && e.contains("origin"), "{e}");
    let p = dir.path().join("p.txt");
    std::fs::write(&p, "0 0\n1 2 3 4\n").unwrap();
    let e = PathSpec::from_spec(p.to_str().unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("p.txt") && e.contains("line 2"), "{e}");
    // A wander start inside an obstacle.
    let w = room();
    let mut wander = PathSpec::wander();
    if let PathKind::Wander(x) = &mut wander.kind {
        x.start = Some(Vec2::new(3.0, 2.0));
    }
    let e = sim::path::poses(&w, &wander, 1).unwrap_err().to_string();
    assert!(e.contains("clearance"), "{e}");
}

/// Backends the round trip runs on. GPU: skipped with a reason when no adapter works,
/// unless CONEGRID_REQUIRE_GPU=1.
const BACKENDS: &[BackendChoice] = &[BackendChoice::Cpu, BackendChoice::Gpu];

fn backend_available(b: &BackendChoice) -> Result<(), String> {
    let mut cfg = conegrid::MapperConfig::new(Robot::preset("lidar").unwrap());
    cfg.backend = b.clone();
    match conegrid::Mapper::new(cfg) {
        Ok(m) => {
            println!("backend {b:?}: {}", m.backend_note());
            Ok(())
        }
        Err(e) => {
            if std::env::var("CONEGRID_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("CONEGRID_REQUIRE_GPU=1 but the GPU mapper failed: {e}");
            }
            Err(format!("{e}"))
        }
    }
}

/// simulate → line log → read_log → Mapper → write_map → score, for one sensor.
fn round_trip(sensor: &str, noise: &str, map_flags: &str, backend: BackendChoice, min_f1: f64) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let world_file = d.join("room.toml");
    std::fs::write(&world_file, ROOM).unwrap();
    let path_file = d.join("room.path.txt");
    std::fs::write(
        &path_file,
        "rate 10\n1.0 1.0\n5.2 0.8\n5.3 3.2\n0.8 3.2\n1.6 1.0\n1.0 1.0\n",
    )
    .unwrap();
    let started = Instant::now();
    let s = |p: &Path| p.display().to_string();
    common::run_command(&format!(
        "conegrid simulate --world {} --sensor {sensor} --path {} --noise {noise} --seed 1 --out {} --truth-out {}",
        s(&world_file),
        s(&path_file),
        s(&d.join("room.log")),
        s(&d.join("truth"))
    ))
    .unwrap();
    let backend_name = format!("{backend:?}").to_lowercase();
    common::run_command(&format!(
        "conegrid map {} --sensor {sensor} {map_flags} --backend {backend_name} --out {}",
        s(&d.join("room.log")),
        s(&d.join("map"))
    ))
    .unwrap();
    // The `score` command itself, and the same figures from the library.
    let json = common::run_command(&format!(
        "conegrid score {} --truth {} --json",
        s(&d.join("map.yaml")),
        s(&d.join("truth.yaml"))
    ))
    .unwrap();
    let cli: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    let truth = d.join("truth.yaml");
    let score = sim::score::score_with(
        &d.join("map.yaml"),
        &truth,
        sim::score::seen_sidecar(&truth).as_deref(),
        1,
    )
    .unwrap();
    assert!(
        (cli["f1"].as_f64().unwrap() - score.f1).abs() < 1e-12,
        "{json}"
    );
    println!(
        "{sensor} noise={noise} map flags [{map_flags}] backend={backend_name}: F1 {:.3} (P {:.3} R {:.3}) free acc {:.3} coverage {:.3} in {:.2} s",
        score.f1,
        score.precision,
        score.recall,
        score.free_accuracy,
        score.coverage,
        started.elapsed().as_secs_f64()
    );
    assert!(score.area.contains("truth.seen.yaml"), "{}", score.area);
    assert!(
        score.f1 >= min_f1,
        "{sensor} [{map_flags}] {backend_name}: F1 {:.3} < {min_f1}",
        score.f1
    );
}

#[test]
fn mapping_round_trip_every_sensor_and_backend() {
    for backend in BACKENDS {
        if let Err(why) = backend_available(backend) {
            println!("skipped: backend {backend:?}: {why}");
            continue;
        }
        round_trip("lidar", "lidar", "--fusion max", backend.clone(), 0.95);
        round_trip("lidar", "lidar", "--fusion sum", backend.clone(), 0.95);
        // The seed's cone model as it is: thick arcs and walls erased by lost echoes.
        let seed = worlds_dir().join("sensors/sonar16-seed.toml");
        round_trip(
            &seed.display().to_string(),
            "sonar",
            "--fusion max",
            backend.clone(),
            0.35,
        );
        // The preset alone carries the settings that make sonar maps hold walls; a floor
        // well below what it reaches on the shipped worlds, above the seed model's.
        round_trip("sonar16", "sonar", "", backend.clone(), 0.6);
        // The settings the README recommends for a sonar ring (skip no-returns, fall-off
        // weighting, weaker hits, summed evidence).
        let tuned = worlds_dir().join("sensors/sonar16-tuned.toml");
        round_trip(
            &tuned.display().to_string(),
            "sonar",
            "--fusion sum --p-hit 0.55 --p-miss 0.4",
            backend.clone(),
            0.6,
        );
        round_trip("ir6", "ir", "--fusion max", backend.clone(), 0.8);
    }
}

#[test]
fn cpu_and_gpu_maps_of_a_simulated_log_are_identical() {
    if let Err(why) = backend_available(&BackendChoice::Gpu) {
        println!("skipped: GPU: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let w = room();
    let robot = Robot::preset("sonar16").unwrap();
    let log = sim::simulate(
        &w,
        &robot,
        &room_path(),
        &NoiseSpec::parse("sonar").unwrap(),
        2,
    )
    .unwrap();
    let file = dir.path().join("s.log");
    std::fs::write(
        &file,
        sim::render(&log, &robot, sim::LogFormat::Lines).unwrap(),
    )
    .unwrap();
    let data = read_log(&file, &["sonar".to_string()], &ReadOptions::default()).unwrap();
    let mut rasters = Vec::new();
    for b in [BackendChoice::Cpu, BackendChoice::Gpu] {
        let mut cfg = conegrid::MapperConfig::new(robot.clone());
        cfg.backend = b;
        let mut m = conegrid::Mapper::new(cfg).unwrap();
        m.insert(&data.scans).unwrap();
        rasters.push(m.map().unwrap().to_raster());
    }
    assert_eq!(rasters[0], rasters[1]);
}

/// A real reference map as an image world: the TurtleBot 4 map of Olin's MAC floor.
#[test]
#[ignore = "reads ../shared (outside the repository); scripts/test runs it where that folder exists"]
fn real_reference_map_as_an_image_world() {
    let yaml = Path::new(env!("CARGO_MANIFEST_DIR")).join(
        "../shared/datasets/turtlebot4-olin-mac-ros2bag/reference_map/mac_1st_floor_9_23.yaml",
    );
    assert!(yaml.is_file(), "{} absent", yaml.display());
    let started = Instant::now();
    let world = World::load(&yaml).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| p.display().to_string();
    common::run_command(&format!(
        "conegrid simulate --world {} --sensor turtlebot360 --path wander --scans 300 --noise lidar --seed 4 --resolution 0.05 --out {} --truth-out {}",
        s(&yaml),
        s(&d.join("mac.log")),
        s(&d.join("truth"))
    ))
    .unwrap();
    common::run_command(&format!(
        "conegrid map {} --sensor turtlebot360 --out {}",
        s(&d.join("mac.log")),
        s(&d.join("map"))
    ))
    .unwrap();
    let score = sim::score(&d.join("map.yaml"), &d.join("truth.yaml"), 1).unwrap();
    println!(
        "MAC floor ({}): turtlebot360 wander, 300 scans: F1 {:.3} (P {:.3} R {:.3}), free acc {:.3}, coverage {:.3}, {} truth walls seen, in {:.1} s",
        world.name(),
        score.f1,
        score.precision,
        score.recall,
        score.free_accuracy,
        score.coverage,
        score.truth_occupied,
        started.elapsed().as_secs_f64()
    );
    assert!(score.truth_occupied > 500, "{score:?}");
    assert!(score.f1 > 0.9, "{score:?}");
}
