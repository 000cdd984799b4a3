//! One conformance suite for every backend: each case builds the same scans and runs them
//! through the serial reference, the rayon CPU path and the wgpu GPU path, and the raw
//! cells (`TileMap::observed_cells`) and cell-update counts must be equal, with
//! `assert_eq!` and no tolerance.
//!
//! The GPU runs wherever wgpu finds an adapter (CI: lavapipe, `WGPU_BACKEND=vulkan
//! WGPU_ADAPTER_NAME=llvmpipe`); without one the GPU leg reports `skipped: no GPU adapter`
//! unless `CONEGRID_REQUIRE_GPU=1`, which turns that into a failure. The GPU leg runs
//! the GPU backend's one pipeline (the binned pipeline, `shaders/fuse.wgsl`) for every
//! fusion rule and the fuzzy filter, with write-through (the default) and with lazy
//! write-back. On lavapipe, cone scans with spread take more loop iterations per block
//! than llvmpipe allows, so those cases also run blocks cut into parts.

use crate::support::gpu as gpu_support;

use conegrid::backend::BackendChoice;
use conegrid::model::Fusion;
use conegrid::reference::ReferenceMap;
use conegrid::scan::{FanLayout, Pose2, Scan};
use conegrid::sensor::{Robot, Spread};
use conegrid::{Mapper, MapperConfig};
use gpu_support::gpu_or_skip;
use proptest::prelude::*;

type Cells = Vec<((i32, i32), i32)>;

/// The backends every case runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Backend {
    Reference,
    /// The CPU path as the test harness's pool runs it (the pipeline on small pools).
    Cpu,
    /// The CPU path on a pool too large for the pipeline: update lists, tile-parallel.
    CpuUpdateLists,
    Gpu,
}

fn run(backend: Backend, config: &MapperConfig, scans: &[Scan]) -> (Cells, u64) {
    match backend {
        Backend::CpuUpdateLists => rayon::ThreadPoolBuilder::new()
            .num_threads(conegrid::backend::CPU_PIPELINE_MAX_THREADS + 2)
            .build()
            .unwrap()
            .install(|| run(Backend::Cpu, config, scans)),
        Backend::Reference => {
            let r = ReferenceMap::build(config, scans).unwrap();
            (r.observed_cells(), r.cell_updates)
        }
        Backend::Cpu | Backend::Gpu => {
            let mut c = config.clone();
            c.backend = if backend == Backend::Cpu {
                BackendChoice::Cpu
            } else {
                BackendChoice::Gpu
            };
            let mut m = Mapper::new(c).unwrap_or_else(|e| panic!("{backend:?} mapper: {e}"));
            m.insert(scans)
                .unwrap_or_else(|e| panic!("{backend:?} insert: {e}"));
            let n = m.stats().cell_updates;
            (m.map().unwrap().observed_cells(), n)
        }
    }
}

/// Runs `scans` on every backend and asserts identical cells and counts. Returns the
/// reference result (for extra checks).
fn conform(name: &str, config: &MapperConfig, scans: &[Scan]) -> (Cells, u64) {
    let reference = run(Backend::Reference, config, scans);
    assert!(!reference.0.is_empty(), "{name}: the case maps nothing");
    for backend in [Backend::Cpu, Backend::CpuUpdateLists] {
        let cpu = run(backend, config, scans);
        assert_eq!(cpu.1, reference.1, "{name}: {backend:?} cell updates");
        assert_eq!(cpu.0, reference.0, "{name}: {backend:?} cells");
    }
    if gpu_or_skip(name) {
        for write_through in [true, false] {
            let mut c = config.clone();
            c.gpu.write_through = write_through;
            let gpu = run(Backend::Gpu, &c, scans);
            let what = format!("write_through {write_through}");
            assert_eq!(gpu.1, reference.1, "{name}: gpu cell updates, {what}");
            assert_eq!(gpu.0, reference.0, "{name}: gpu cells, {what}");
        }
    }
    reference
}

fn config(robot: Robot, fusion: Fusion, spread: Option<Spread>) -> MapperConfig {
    let mut c = MapperConfig::new(robot);
    c.fusion = fusion;
    c.spread = spread;
    c
}

const SPREAD: Spread = Spread {
    radius: 2,
    strength: 0.7,
};

/// Every fusion rule with and without neighbour spread.
fn variants() -> Vec<(Fusion, Option<Spread>)> {
    vec![
        (Fusion::Max, None),
        (Fusion::Sum, None),
        (Fusion::Carve, None),
        (Fusion::Max, Some(SPREAD)),
        (Fusion::Sum, Some(SPREAD)),
        (Fusion::Carve, Some(SPREAD)),
    ]
}

fn scan(x: f64, y: f64, theta: f64, ranges: Vec<Option<f32>>) -> Scan {
    Scan {
        pose: Pose2::new(x, y, theta),
        sensor: 0,
        layout: None,
        line_max_range: None,
        ranges,
        time: None,
    }
}

/// A 180-beam lidar scan with ranges from a small generator: walls, no-returns, gaps.
fn lidar_scan(x: f64, y: f64, theta: f64, seed: u64) -> Scan {
    let mut s = seed.wrapping_mul(0x9E3779B97F4A7C15) | 1;
    let ranges = (0..180)
        .map(|i| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            match s % 23 {
                0 => None,
                1 => Some(f32::NAN),
                2 => Some(40.0), // beyond max range: clears to 30 m
                _ => Some(0.3 + ((i * 7 + (s % 50) as usize) % 90) as f32 * 0.1),
            }
        })
        .collect();
    let mut sc = scan(x, y, theta, ranges);
    sc.layout = Some(FanLayout {
        start: -std::f64::consts::FRAC_PI_2,
        increment: std::f64::consts::PI / 180.0,
    });
    sc
}

/// A scan for a robot with `n` beams (cone rings, fixed fans).
fn ring_scan(x: f64, y: f64, theta: f64, n: usize, max: f32, seed: u64) -> Scan {
    let mut s = seed.wrapping_mul(0x2545F4914F6CDD1D) | 1;
    let ranges = (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            match s % 11 {
                0 => Some(0.0), // no return
                1 => Some(max * 2.0),
                _ => Some(max * ((s >> 8) % 1000) as f32 / 1000.0),
            }
        })
        .collect();
    scan(x, y, theta, ranges)
}

fn cone_robot(weighting: &str) -> Robot {
    Robot::from_toml_str(&format!(
        r#"
        [[sensor]]
        name = "sonar"
        kind = "cone"
        ring = {{ count = 8, radius = 0.2 }}
        beam_width_deg = 40
        min_range = 0.05
        max_range = 2.5
        band = 0.08
        weighting = {weighting}
        "#
    ))
    .unwrap()
}

/// A short trajectory through negative and positive coordinates.
fn poses(n: usize) -> Vec<(f64, f64, f64)> {
    (0..n)
        .map(|i| {
            let t = i as f64;
            (-4.1 + 0.37 * t, -2.3 + 0.21 * t, 0.4 * t)
        })
        .collect()
}

#[test]
fn lidar_rays() {
    let scans: Vec<Scan> = poses(6)
        .into_iter()
        .enumerate()
        .map(|(i, (x, y, t))| lidar_scan(x, y, t, i as u64))
        .collect();
    for (fusion, spread) in variants() {
        let c = config(Robot::preset("lidar").unwrap(), fusion, spread);
        conform(&format!("lidar {fusion:?} {spread:?}"), &c, &scans);
    }
}

#[test]
fn turtlebot_rays() {
    let scans: Vec<Scan> = poses(5)
        .into_iter()
        .enumerate()
        .map(|(i, (x, y, t))| ring_scan(x, y, t, 360, 3.5, i as u64))
        .collect();
    for (fusion, spread) in [(Fusion::Max, None), (Fusion::Sum, Some(SPREAD))] {
        let c = config(Robot::preset("turtlebot360").unwrap(), fusion, spread);
        conform(&format!("turtlebot360 {fusion:?} {spread:?}"), &c, &scans);
    }
}

#[test]
fn sonar_and_ir_cones() {
    for (preset, n, max) in [("sonar16", 16, 3.0f32), ("ir6", 6, 0.8)] {
        let scans: Vec<Scan> = poses(5)
            .into_iter()
            .enumerate()
            .map(|(i, (x, y, t))| ring_scan(x, y, t, n, max, 100 + i as u64))
            .collect();
        for (fusion, spread) in variants() {
            let c = config(Robot::preset(preset).unwrap(), fusion, spread);
            conform(&format!("{preset} {fusion:?} {spread:?}"), &c, &scans);
        }
    }
}

#[test]
fn cone_weightings() {
    let scans: Vec<Scan> = poses(4)
        .into_iter()
        .enumerate()
        .map(|(i, (x, y, t))| ring_scan(x, y, t, 8, 2.5, 200 + i as u64))
        .collect();
    for weighting in ["\"none\"", "\"falloff\"", "[1.0, 0.9, 0.5, 0.1]"] {
        for (fusion, spread) in [
            (Fusion::Max, None),
            (Fusion::Sum, Some(SPREAD)),
            (Fusion::Carve, None),
        ] {
            let c = config(cone_robot(weighting), fusion, spread);
            conform(
                &format!("cone {weighting} {fusion:?} {spread:?}"),
                &c,
                &scans,
            );
        }
    }
}

#[test]
fn clamp_saturates_the_same_way() {
    let one = lidar_scan(0.3, 0.2, 0.1, 7);
    let scans = vec![one; 50];
    for fusion in [Fusion::Max, Fusion::Sum] {
        let c = config(Robot::preset("lidar").unwrap(), fusion, Some(SPREAD));
        let (cells, _) = conform(&format!("clamp {fusion:?}"), &c, &scans);
        let q = c.model.quantize().unwrap();
        assert!(cells.iter().any(|&(_, v)| v == q.clamp_max));
        assert!(cells.iter().any(|&(_, v)| v == q.clamp_min));
    }
}

#[test]
fn beams_across_tile_edges_and_corners() {
    // At 5 cm a tile is 3.2 m: poses on tile corners, beams along edges and diagonals
    // through corners, in all four quadrants.
    let tile = 3.2f64;
    let mut scans = Vec::new();
    for (i, &(x, y)) in [
        (0.0, 0.0),
        (tile, tile),
        (-tile, 0.0),
        (0.0, -tile),
        (-tile, -tile),
        (tile + 0.025, -tile + 0.025),
    ]
    .iter()
    .enumerate()
    {
        let ranges = (0..180)
            .map(|b| {
                Some(if b % 45 == 0 {
                    2.0 * tile as f32
                } else {
                    1.0 + (b % 7) as f32
                })
            })
            .collect();
        let mut s = scan(x, y, (i as f64) * std::f64::consts::FRAC_PI_4, ranges);
        s.layout = Some(FanLayout {
            start: -std::f64::consts::PI,
            increment: std::f64::consts::TAU / 180.0,
        });
        scans.push(s);
    }
    for (fusion, spread) in variants() {
        let c = config(Robot::preset("lidar").unwrap(), fusion, spread);
        conform(&format!("tile edges {fusion:?} {spread:?}"), &c, &scans);
    }
}

#[test]
fn far_negative_coordinates() {
    let scans: Vec<Scan> = (0..4)
        .map(|i| {
            lidar_scan(
                -1000.3 - i as f64,
                -777.7 + 0.5 * i as f64,
                2.0 + i as f64,
                i,
            )
        })
        .collect();
    let c = config(Robot::preset("lidar").unwrap(), Fusion::Max, Some(SPREAD));
    let (cells, _) = conform("far negative", &c, &scans);
    assert!(cells.iter().all(|&((x, y), _)| x < 0 && y < 0));
}

#[test]
fn batch_sizes_and_forced_eviction() {
    let scans: Vec<Scan> = (0..21)
        .map(|i| {
            // A robot driving 40 m, so early tiles fall out of a small pool.
            let t = i as f64;
            lidar_scan(-20.0 + 2.0 * t, 3.0 * (t * 0.3).sin(), 0.2 * t, 300 + i)
        })
        .collect();
    for (fusion, spread) in [(Fusion::Max, None), (Fusion::Sum, Some(SPREAD))] {
        let base = config(Robot::preset("lidar").unwrap(), fusion, spread);
        for batch in [1, 7, scans.len()] {
            // Full budget, a pool far smaller than one scan's tiles, and no pool at all.
            for budget in [1u64 << 30, 6 * 16384, 0] {
                let mut c = base.clone();
                c.batch_scans = batch;
                c.gpu.pool_budget_bytes = budget;
                conform(
                    &format!("batch {batch} pool {budget} {fusion:?} {spread:?}"),
                    &c,
                    &scans,
                );
            }
        }
    }
}

/// The first scans of the Intel Research Lab log shipped in `data/` (see data/README.md).
#[test]
fn intel_log_first_scans() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/intel-corrected.log.gz");
    let log = conegrid::io::read_log(&path, &["laser".to_string()], &Default::default())
        .expect("the shipped Intel log parses");
    let scans = &log.scans[..150.min(log.scans.len())];
    for (fusion, spread) in [(Fusion::Max, None), (Fusion::Sum, Some(SPREAD))] {
        let mut c = config(Robot::preset("lidar").unwrap(), fusion, spread);
        c.batch_scans = 64;
        conform(&format!("intel {fusion:?} {spread:?}"), &c, scans);
    }
}

/// Random lidar, cone and ray-fan scans: poses anywhere in ±40 m, ranges anywhere in
/// [0, 1.3 × max range] including no-returns.
fn arb_scans(n_beams: usize, max: f32) -> impl Strategy<Value = Vec<Scan>> {
    let pose = (-40.0f64..40.0, -40.0f64..40.0, -7.0f64..7.0);
    let ranges = proptest::collection::vec(
        prop_oneof![
            8 => (0.0f32..1.3).prop_map(move |f| Some(f * max)),
            1 => Just(None),
            1 => Just(Some(f32::NAN)),
        ],
        n_beams,
    );
    proptest::collection::vec((pose, ranges), 1..5).prop_map(|v| {
        v.into_iter()
            .map(|((x, y, t), r)| scan(x, y, t, r))
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    #[test]
    fn random_scans(
        which in 0usize..4,
        seed_scans in arb_scans(16, 3.0),
        fusion in prop_oneof![Just(Fusion::Max), Just(Fusion::Sum), Just(Fusion::Carve)],
        spread_on in any::<bool>(),
        batch in 1usize..4,
        write_through in any::<bool>(),
    ) {
        let (robot, n, max) = match which {
            0 => (Robot::preset("sonar16").unwrap(), 16, 3.0f32),
            1 => (Robot::preset("ir6").unwrap(), 6, 0.8),
            2 => (cone_robot("\"falloff\""), 8, 2.5),
            _ => (Robot::preset("turtlebot360").unwrap(), 360, 3.5),
        };
        // Re-shape the generated ranges to the robot's beam count and range.
        let scans: Vec<Scan> = seed_scans
            .iter()
            .map(|s| {
                let mut s = s.clone();
                s.ranges = (0..n)
                    .map(|i| s.ranges[i % s.ranges.len()].map(|r| r / 3.0 * max))
                    .collect();
                s
            })
            .collect();
        let mut c = config(robot, fusion, spread_on.then_some(SPREAD));
        c.batch_scans = batch;
        c.gpu.write_through = write_through;
        let reference = run(Backend::Reference, &c, &scans);
        let cpu = run(Backend::Cpu, &c, &scans);
        prop_assert_eq!(&cpu, &reference);
        prop_assert_eq!(&run(Backend::CpuUpdateLists, &c, &scans), &reference);
        if gpu_or_skip("random_scans") {
            let gpu = run(Backend::Gpu, &c, &scans);
            prop_assert_eq!(&gpu, &reference);
        }
    }

    #[test]
    fn random_lidar_scans(
        scans in arb_scans(180, 30.0),
        fusion_sum in any::<bool>(),
        write_through in any::<bool>(),
    ) {
        let scans: Vec<Scan> = scans
            .into_iter()
            .map(|mut s| {
                s.layout = Some(FanLayout {
                    start: -std::f64::consts::FRAC_PI_2,
                    increment: std::f64::consts::PI / 180.0,
                });
                s
            })
            .collect();
        let mut c = config(
            Robot::preset("lidar").unwrap(),
            if fusion_sum { Fusion::Sum } else { Fusion::Max },
            Some(SPREAD),
        );
        c.gpu.write_through = write_through;
        let reference = run(Backend::Reference, &c, &scans);
        let cpu = run(Backend::Cpu, &c, &scans);
        prop_assert_eq!(&cpu, &reference);
        prop_assert_eq!(&run(Backend::CpuUpdateLists, &c, &scans), &reference);
        if gpu_or_skip("random_lidar_scans") {
            let gpu = run(Backend::Gpu, &c, &scans);
            prop_assert_eq!(&gpu, &reference);
        }
    }
}

#[test]
fn robot_footprints() {
    use conegrid::Footprint;
    let polygon = Footprint::Polygon(vec![
        (0.3, 0.0),
        (0.1, 0.22),
        (-0.25, 0.2),
        (-0.25, -0.2),
        (0.1, -0.22),
    ]);
    for footprint in [Footprint::Radius(0.27), polygon] {
        for (preset, n, max) in [("sonar16", 16, 3.0f32), ("ir6", 6, 0.8)] {
            let scans: Vec<Scan> = poses(5)
                .into_iter()
                .enumerate()
                .map(|(i, (x, y, t))| ring_scan(x, y, t, n, max, 300 + i as u64))
                .collect();
            for (fusion, spread) in variants() {
                let mut robot = Robot::preset(preset).unwrap();
                robot.footprint = Some(footprint.clone());
                let c = config(robot, fusion, spread);
                conform(
                    &format!("{preset} {footprint:?} {fusion:?} {spread:?}"),
                    &c,
                    &scans,
                );
            }
        }
        let scans: Vec<Scan> = poses(4)
            .into_iter()
            .enumerate()
            .map(|(i, (x, y, t))| lidar_scan(x, y, t, 40 + i as u64))
            .collect();
        let mut robot = Robot::preset("lidar").unwrap();
        robot.footprint = Some(footprint.clone());
        conform(
            &format!("lidar {footprint:?}"),
            &config(robot, Fusion::Max, None),
            &scans,
        );
    }
}

/// Rule 5 of "An occupancy grid based SLAM method": an IR robot whose sensors only see a
/// wall 12 cm beyond its ring never observes the floor under it, unless its footprint is
/// mapped free.
#[test]
fn an_ir_robot_maps_the_floor_it_drove_over_as_free() {
    use conegrid::Cell;
    use conegrid::Footprint;
    let scans: Vec<Scan> = (0..41)
        .map(|i| scan(0.05 * i as f64, 0.0, 0.0, vec![Some(0.12); 6]))
        .collect();
    for footprint in [None, Some(Footprint::Radius(0.15))] {
        let mut robot = Robot::preset("ir6").unwrap();
        robot.footprint = footprint.clone();
        let c = config(robot, Fusion::Max, None);
        conform(&format!("ir path {footprint:?}"), &c, &scans);
        let mut c = c;
        c.backend = BackendChoice::Cpu;
        let mut m = Mapper::new(c).unwrap();
        m.insert(&scans).unwrap();
        for i in 0..=20 {
            let cell = m.cell_at(0.1 * i as f64, 0.0).unwrap();
            match (&footprint, cell) {
                (None, Cell::Unknown) => {}
                (Some(_), Cell::Known(l)) if l.probability() < 0.5 => {}
                other => panic!("path cell {i}: {other:?}"),
            }
        }
    }
}

/// The fuzzy filter ("Occupancy grids building by sonar and mobile robot"): per-set max
/// within a scan, the algebraic-sum union across scans, on every backend.
#[test]
fn fuzzy_filter() {
    use conegrid::fuzzy::{Filter, FuzzyModel};
    use conegrid::Footprint;
    let fuzzy = |robot: Robot, spread: Option<Spread>| {
        let mut c = config(robot, Fusion::Max, spread);
        c.filter = Filter::Fuzzy(FuzzyModel {
            k_empty: 0.35,
            k_occupied: 0.6,
        });
        c
    };
    for (preset, n, max) in [("sonar16", 16, 3.0f32), ("ir6", 6, 0.8)] {
        let scans: Vec<Scan> = poses(6)
            .into_iter()
            .enumerate()
            .map(|(i, (x, y, t))| ring_scan(x, y, t, n, max, 500 + i as u64))
            .collect();
        for spread in [None, Some(SPREAD)] {
            let mut robot = Robot::preset(preset).unwrap();
            robot.footprint = Some(Footprint::Radius(0.2));
            let (cells, _) = conform(
                &format!("fuzzy {preset} {spread:?}"),
                &fuzzy(robot, spread),
                &scans,
            );
            assert!(
                cells.iter().all(|&(_, v)| v >= 0),
                "fuzzy cells are packed memberships"
            );
        }
    }
    let scans: Vec<Scan> = poses(4)
        .into_iter()
        .enumerate()
        .map(|(i, (x, y, t))| ring_scan(x, y, t, 8, 2.5, 600 + i as u64))
        .collect();
    for weighting in ["\"falloff\"", "[1.0, 0.9, 0.5, 0.1]"] {
        conform(
            &format!("fuzzy cone {weighting}"),
            &fuzzy(cone_robot(weighting), None),
            &scans,
        );
    }
    let scans: Vec<Scan> = poses(5)
        .into_iter()
        .enumerate()
        .map(|(i, (x, y, t))| lidar_scan(x, y, t, 70 + i as u64))
        .collect();
    let (cells, _) = conform(
        "fuzzy lidar",
        &fuzzy(Robot::preset("lidar").unwrap(), Some(SPREAD)),
        &scans,
    );
    // Both sets are present: some cells are mostly empty, some mostly occupied.
    let (e, o): (Vec<i32>, Vec<i32>) = cells
        .iter()
        .map(|&(_, v)| conegrid::fuzzy::memberships(v))
        .unzip();
    assert!(e.iter().any(|&v| v > 0) && o.iter().any(|&v| v > 0));
}

/// The fuzzy filter maps on the GPU's one pipeline: one submission per batch, one
/// dispatch each (more with spread on lavapipe, where blocks are cut into parts), to the
/// CPU's bits.
#[test]
fn the_fuzzy_filter_maps_with_one_dispatch_per_submission() {
    if !gpu_or_skip("fuzzy, one dispatch per submission") {
        return;
    }
    let scans: Vec<Scan> = poses(4)
        .into_iter()
        .enumerate()
        .map(|(i, (x, y, t))| ring_scan(x, y, t, 16, 3.0, 900 + i as u64))
        .collect();
    for spread in [None, Some(SPREAD)] {
        let mut c = MapperConfig::new(Robot::preset("sonar16").unwrap());
        c.filter = conegrid::fuzzy::Filter::Fuzzy(conegrid::fuzzy::FuzzyModel::default());
        c.spread = spread;
        let mut cpu = Mapper::new(c.clone()).unwrap();
        cpu.insert(&scans).unwrap();
        c.backend = BackendChoice::Gpu;
        let mut gpu = Mapper::new(c).unwrap();
        gpu.insert(&scans).unwrap();
        let counts = gpu.take_gpu_counts().unwrap();
        assert_eq!(counts.submissions, counts.batches, "{spread:?}: {counts:?}");
        if spread.is_none() {
            assert_eq!(counts.dispatches, counts.batches, "{counts:?}");
        }
        let cpu_cells = cpu.map().unwrap().observed_cells();
        assert!(!cpu_cells.is_empty());
        assert_eq!(gpu.stats().cell_updates, cpu.stats().cell_updates);
        assert_eq!(gpu.map().unwrap().observed_cells(), cpu_cells, "{spread:?}");
    }
}
