//! Scan-to-map localization end to end: the matcher undoes a known odometry error in a
//! synthetic room, falls back to odometry (and counts it) below its minimum score, and
//! gives the same poses and map bits on the CPU and GPU backends over a log whose
//! odometry was corrupted on purpose.

use crate::support::gpu as gpu_support;

use conegrid::matching::{between, Localizer, MatcherConfig};
use conegrid::scan::{wrap_angle, FanLayout, Pose2, Reading, Scan};
use conegrid::sensor::Robot;
use conegrid::{BackendChoice, Mapper, MapperConfig};
use std::path::Path;

/// A 7 m × 4.5 m room with a box in it: the range along each beam of a 360-beam lidar.
fn room_scan(pose: Pose2, time: f64) -> Scan {
    let layout = FanLayout {
        start: -std::f64::consts::PI,
        increment: std::f64::consts::TAU / 360.0,
    };
    let (room_lo, room_hi) = ((-3.013, -2.031), (4.017, 2.522));
    let (box_lo, box_hi) = ((1.0, -1.0), (1.6, -0.4));
    let ranges: Vec<Reading> = (0..360)
        .map(|i| {
            let a = pose.theta + layout.start + i as f64 * layout.increment;
            let (dx, dy) = (a.cos(), a.sin());
            // Leaving the room: the nearest wall ahead on each axis.
            let exit = |p: f64, d: f64, lo: f64, hi: f64| {
                if d > 1e-12 {
                    (hi - p) / d
                } else if d < -1e-12 {
                    (lo - p) / d
                } else {
                    f64::INFINITY
                }
            };
            let wall =
                exit(pose.x, dx, room_lo.0, room_hi.0).min(exit(pose.y, dy, room_lo.1, room_hi.1));
            // Entering the box: the slab method.
            let slab = |p: f64, d: f64, lo: f64, hi: f64| {
                if d.abs() < 1e-12 {
                    return if p > lo && p < hi {
                        (f64::NEG_INFINITY, f64::INFINITY)
                    } else {
                        (f64::INFINITY, f64::NEG_INFINITY)
                    };
                }
                let (a, b) = ((lo - p) / d, (hi - p) / d);
                (a.min(b), a.max(b))
            };
            let (x0, x1) = slab(pose.x, dx, box_lo.0, box_hi.0);
            let (y0, y1) = slab(pose.y, dy, box_lo.1, box_hi.1);
            let (enter, leave) = (x0.max(y0), x1.min(y1));
            let obstacle = if enter <= leave && enter > 0.0 {
                enter
            } else {
                f64::INFINITY
            };
            Some(wall.min(obstacle) as f32)
        })
        .collect();
    Scan {
        pose,
        sensor: 0,
        layout: Some(layout),
        line_max_range: None,
        ranges,
        time: Some(time),
    }
}

fn cpu_mapper() -> Mapper {
    let mut config = MapperConfig::new(Robot::preset("lidar").unwrap());
    config.backend = BackendChoice::Cpu;
    Mapper::new(config).unwrap()
}

/// The truth: a robot that drives 1.2 m and turns 0.5 rad in 25 steps. The odometry
/// overstates every step by 1.5 cm forward, 1 cm sideways and 0.6°.
fn drive() -> (Vec<Pose2>, Vec<Pose2>) {
    let truth: Vec<Pose2> = (0..25)
        .map(|i| {
            let s = i as f64 / 24.0;
            Pose2::new(-1.0 + 1.2 * s, 0.3 * s, 0.5 * s)
        })
        .collect();
    let mut odometry = vec![truth[0]];
    for w in truth.windows(2) {
        let step = between(&w[0], &w[1]);
        let wrong = Pose2::new(
            step.x + 0.015,
            step.y + 0.01,
            step.theta + 0.6f64.to_radians(),
        );
        let last = *odometry.last().unwrap();
        odometry.push(last.compose(&wrong));
    }
    (truth, odometry)
}

fn error(a: &Pose2, b: &Pose2) -> (f64, f64) {
    (
        (a.x - b.x).hypot(a.y - b.y),
        wrap_angle(a.theta - b.theta).abs().to_degrees(),
    )
}

#[test]
fn matching_undoes_a_known_odometry_error() {
    let (truth, odometry) = drive();
    let (drift, turn) = error(truth.last().unwrap(), odometry.last().unwrap());
    assert!(
        drift > 0.3 && turn > 10.0,
        "the odometry must be wrong: {drift} m, {turn}°"
    );
    let mut mapper = cpu_mapper();
    let mut localizer = Localizer::new(MatcherConfig::default()).unwrap();
    for (i, (t, o)) in truth.iter().zip(&odometry).enumerate() {
        let mut scan = room_scan(*t, i as f64);
        scan.pose = *o;
        let pose = localizer.insert(&mut mapper, &scan).unwrap();
        let (d, a) = error(&pose, t);
        assert!(
            d < 0.03 && a < 0.5,
            "scan {i}: {d:.3} m, {a:.2}° off the truth"
        );
    }
    let stats = *localizer.stats();
    assert_eq!(stats.scans, 25);
    assert_eq!((stats.matched, stats.fell_back), (24, 1), "{stats:?}");
    assert!(stats.candidates > 24);
}

#[test]
fn below_the_minimum_score_scans_fall_back_to_odometry_and_are_counted() {
    let (truth, odometry) = drive();
    let mut config = MatcherConfig::default();
    config.min_score = 1.0; // nothing real scores a perfect match
    let mut mapper = cpu_mapper();
    let mut localizer = Localizer::new(config).unwrap();
    for (i, (t, o)) in truth.iter().zip(&odometry).enumerate().take(6) {
        let mut scan = room_scan(*t, i as f64);
        scan.pose = *o;
        let pose = localizer.insert(&mut mapper, &scan).unwrap();
        assert!(
            error(&pose, o).0 < 1e-9 && error(&pose, o).1 < 1e-9,
            "{pose:?} {o:?}"
        );
    }
    let stats = *localizer.stats();
    assert_eq!((stats.scans, stats.matched, stats.fell_back), (6, 0, 6));
    let mut bad = MatcherConfig::default();
    bad.levels = 0;
    let err = Localizer::new(bad).err().unwrap().to_string();
    assert!(err.contains("levels"), "{err}");
}

#[test]
fn a_prior_cost_keeps_the_matcher_at_the_prediction_unless_the_map_pays_for_more() {
    let (truth, odometry) = drive();
    // A moderate cost still lets the room correct the odometry...
    let mut modest = MatcherConfig::default();
    modest.translation_cost_per_m = 0.05;
    modest.rotation_cost_per_rad = 0.05;
    // ... one that makes any move dearer than a perfect match is worth does not.
    let mut prohibitive = MatcherConfig::default();
    prohibitive.translation_cost_per_m = 1e4;
    prohibitive.rotation_cost_per_rad = 1e4;
    let mut bad = MatcherConfig::default();
    bad.rotation_cost_per_rad = -1.0;
    assert!(Localizer::new(bad).is_err());
    for (config, corrects) in [(modest, true), (prohibitive, false)] {
        let mut mapper = cpu_mapper();
        let mut localizer = Localizer::new(config).unwrap();
        let mut last = Pose2::new(0.0, 0.0, 0.0);
        for (i, (t, o)) in truth.iter().zip(&odometry).enumerate().take(8) {
            let mut scan = room_scan(*t, i as f64);
            scan.pose = *o;
            let predicted = localizer.predict(o);
            last = localizer.insert(&mut mapper, &scan).unwrap();
            if !corrects {
                assert!(
                    error(&last, &predicted).0 < 1e-9,
                    "scan {i} left the prediction"
                );
            }
        }
        let (d, _) = error(&last, &truth[7]);
        assert_eq!(d < 0.03, corrects, "{d:.3} m off the truth");
    }
}

/// The first scans of the committed Intel log with its corrected poses made into drifting
/// odometry: every step 3 % longer and turned 0.1° more than it was.
fn corrupted_intel(scans: usize) -> (Robot, Vec<Scan>) {
    let robot = Robot::preset("lidar").unwrap();
    let names: Vec<String> = robot.sensors.iter().map(|s| s.name.clone()).collect();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/intel-corrected.log.gz");
    let log = conegrid::io::read_log(&path, &names, &Default::default()).unwrap();
    let mut out: Vec<Scan> = log.scans.into_iter().take(scans).collect();
    let truth: Vec<Pose2> = out.iter().map(|s| s.pose).collect();
    for i in 1..out.len() {
        let step = between(&truth[i - 1], &truth[i]);
        let wrong = Pose2::new(
            step.x * 1.03,
            step.y * 1.03,
            step.theta + 0.1f64.to_radians(),
        );
        out[i].pose = out[i - 1].pose.compose(&wrong);
    }
    (robot, out)
}

fn localize_all(backend: BackendChoice, scans: &[Scan], robot: &Robot) -> (Vec<Pose2>, Vec<i32>) {
    localize_taking_changes(backend, scans, robot, |_, _| {})
}

/// Localizes `scans`, calling `after` with the mapper after each one (a publisher).
fn localize_taking_changes(
    backend: BackendChoice,
    scans: &[Scan],
    robot: &Robot,
    mut after: impl FnMut(usize, &mut Mapper),
) -> (Vec<Pose2>, Vec<i32>) {
    let mut config = MapperConfig::new(robot.clone());
    config.backend = backend;
    let mut mapper = Mapper::new(config).unwrap();
    let mut localizer = Localizer::new(MatcherConfig::default()).unwrap();
    let poses = scans
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let pose = localizer.insert(&mut mapper, s).unwrap();
            after(i, &mut mapper);
            pose
        })
        .collect();
    (poses, mapper.map().unwrap().to_raster().cells)
}

/// A caller that takes the changed tiles between scans (a live publisher) takes nothing
/// from the matcher's lookup grids: the poses and the map are the ones it makes alone,
/// and the caller still gets every change (`conegrid ros --match` parted from `map
/// --match` from the third scan on when it did).
#[test]
fn taking_changed_tiles_while_localizing_changes_nothing() {
    let (robot, scans) = corrupted_intel(40);
    let (alone, alone_map) = localize_all(BackendChoice::Cpu, &scans, &robot);
    let mut taken = std::collections::BTreeSet::new();
    let (published, published_map) =
        localize_taking_changes(BackendChoice::Cpu, &scans, &robot, |i, mapper| {
            // Every scan but every fifth, so the matcher also takes some first.
            if i % 5 != 4 {
                taken.extend(mapper.take_changed_tiles().unwrap());
            }
        });
    assert_eq!(alone, published);
    assert!(alone_map == published_map, "the maps differ");
    // What the caller was given covers every tile of the map.
    let mut config = MapperConfig::new(robot.clone());
    config.backend = BackendChoice::Cpu;
    let mut check = Mapper::new(config).unwrap();
    let mut localizer = Localizer::new(MatcherConfig::default()).unwrap();
    for s in &scans {
        localizer.insert(&mut check, s).unwrap();
    }
    let all: std::collections::BTreeSet<_> =
        check.take_changed_tiles().unwrap().into_iter().collect();
    assert!(!all.is_empty());
    assert!(
        all.is_subset(&taken),
        "{} tiles never reported",
        all.difference(&taken).count()
    );
}

#[test]
fn cpu_and_gpu_localize_a_log_to_the_same_bits() {
    let (robot, scans) = corrupted_intel(120);
    let (cpu_poses, cpu_map) = localize_all(BackendChoice::Cpu, &scans, &robot);
    // The matcher did something: the poses are not the corrupted odometry.
    let moved = cpu_poses
        .iter()
        .zip(&scans)
        .filter(|(p, s)| error(p, &s.pose).0 > 0.01)
        .count();
    assert!(moved > 20, "only {moved} poses corrected");
    if !gpu_support::gpu_or_skip("cpu_and_gpu_localize_a_log_to_the_same_bits") {
        return;
    }
    let (gpu_poses, gpu_map) = localize_all(BackendChoice::Gpu, &scans, &robot);
    let bits = |p: &[Pose2]| -> Vec<[u64; 3]> {
        p.iter()
            .map(|q| [q.x.to_bits(), q.y.to_bits(), q.theta.to_bits()])
            .collect()
    };
    assert_eq!(bits(&cpu_poses), bits(&gpu_poses));
    assert!(cpu_map == gpu_map, "the maps differ");
}

/// The raw Intel log with `map --match`'s defaults (5 cm, the `lidar` robot, loop
/// closure), scored against the Freiburg relations: the target (GMapping's
/// 0.070 m, 1.5°) must hold with the defaults. About a minute with the test profile; it
/// needs the shared dataset and says it skipped without it. `INTEL_TCOST` / `INTEL_RCOST`
/// set the matcher's prior cost (then only the figure is printed).
#[test]
#[ignore = "reads ../shared (outside the repository); scripts/test runs it where that folder exists"]
fn raw_intel_with_matching_scores_against_the_relations() {
    use conegrid::io::trajectory::{self, TimedPose};
    let dir =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets/intel-research-lab-raw");
    assert!(
        dir.join("intel.log.gz").is_file(),
        "shared/datasets/intel-research-lab-raw absent"
    );
    let env = |k: &str| std::env::var(k).ok().map_or(0.0, |s| s.parse().unwrap());
    let mut matcher = MatcherConfig::default();
    matcher.translation_cost_per_m = env("INTEL_TCOST");
    matcher.rotation_cost_per_rad = env("INTEL_RCOST");
    // INTEL_NO_INTERP=1: the last step's winner as it is (no interpolated peak).
    matcher.interpolate_peak &= std::env::var_os("INTEL_NO_INTERP").is_none();
    let mut config = MapperConfig::new(Robot::from_spec("lidar").unwrap());
    config.backend = BackendChoice::Cpu;
    config.resolution = 0.05;
    let log = conegrid::io::read_log(
        &dir.join("intel.log.gz"),
        &["lidar".to_string()],
        &Default::default(),
    )
    .unwrap();
    let mut mapper = Mapper::new(config.clone()).unwrap();
    let mut localizer = Localizer::new(matcher.clone()).unwrap();
    let poses: Vec<Pose2> = log
        .scans
        .iter()
        .map(|s| localizer.insert(&mut mapper, s).unwrap())
        .collect();
    let (closed, stats) = conegrid::matching::close_loops(
        &config,
        &matcher,
        &conegrid::matching::LoopClosureConfig::default(),
        &log.scans,
        &poses,
    )
    .unwrap();
    let relations_path = dir.join("intel.relations");
    let relations = trajectory::read_relations(&relations_path).unwrap();
    let timed: Vec<TimedPose> = log
        .scans
        .iter()
        .zip(&closed)
        .map(|(s, p)| TimedPose {
            time: s.time.unwrap(),
            pose: *p,
        })
        .collect();
    let score = trajectory::score_relations(&relations_path, &relations, &timed).unwrap();
    println!(
        "raw Intel, cost {} /m {} /rad: {:.3} ± {:.3} m (max {:.2}), {:.2} ± {:.2}° (max {:.1}); {:?}; {:?}",
        matcher.translation_cost_per_m,
        matcher.rotation_cost_per_rad,
        score.translation_m.mean,
        score.translation_m.std,
        score.translation_m.max,
        score.rotation_deg.mean,
        score.rotation_deg.std,
        score.rotation_deg.max,
        localizer.stats(),
        stats
    );
    if matcher.translation_cost_per_m == 0.0 && matcher.rotation_cost_per_rad == 0.0 {
        assert!(
            score.translation_m.mean <= 0.070 && score.rotation_deg.mean <= 1.5,
            "the defaults miss the target: {score:?}"
        );
    }
}
