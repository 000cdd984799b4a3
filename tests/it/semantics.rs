//! Core semantics on the CPU path: the fixed-point filter, hand-worked cells of the seed
//! models, the rayon path against the serial reference, order independence, resume.

use conegrid::backend::BackendChoice;
use conegrid::fixed::{LOGODDS_ONE, UNKNOWN};
use conegrid::map::TileMap;
use conegrid::model::{from_fixed, logit, Fusion, OccupancyModel};
use conegrid::reference::ReferenceMap;
use conegrid::scan::{FanLayout, Pose2, Scan};
use conegrid::sensor::{Robot, Spread};
use conegrid::{Mapper, MapperConfig};
use proptest::prelude::*;

fn cpu_config(robot: Robot, resolution: f64, fusion: Fusion) -> MapperConfig {
    let mut c = MapperConfig::new(robot);
    c.resolution = resolution;
    c.fusion = fusion;
    c.backend = BackendChoice::Cpu;
    c
}

/// Observed cells in canonical order, and the cell updates made.
type MapResult = (Vec<((i32, i32), i32)>, u64);

fn map_cpu(config: &MapperConfig, scans: &[Scan]) -> MapResult {
    let mut m = Mapper::new(config.clone()).unwrap();
    m.insert(scans).unwrap();
    let n = m.stats().cell_updates;
    (m.map().unwrap().observed_cells(), n)
}

fn map_reference(config: &MapperConfig, scans: &[Scan]) -> MapResult {
    let r = ReferenceMap::build(config, scans).unwrap();
    (r.observed_cells(), r.cell_updates)
}

fn lidar_scan(x: f64, y: f64, theta: f64, ranges: Vec<f32>) -> Scan {
    let n = ranges.len();
    let inc = if n > 1 {
        std::f64::consts::PI / (n - 1) as f64
    } else {
        0.0
    };
    Scan {
        pose: Pose2::new(x, y, theta),
        sensor: 0,
        layout: Some(FanLayout {
            start: -std::f64::consts::FRAC_PI_2,
            increment: inc,
        }),
        line_max_range: None,
        ranges: ranges.into_iter().map(Some).collect(),
        time: None,
    }
}

/// One beam along +x from the centre of cell (0, 0) at 0.1 m cells.
fn one_beam_along_x(range: f32) -> Scan {
    let mut scan = lidar_scan(0.05, 0.05, 0.0, vec![range]);
    scan.layout = Some(FanLayout {
        start: 0.0,
        increment: 0.0,
    });
    scan
}

fn cell(cells: &[((i32, i32), i32)], x: i32, y: i32) -> i32 {
    cells
        .iter()
        .find(|c| c.0 == (x, y))
        .map_or(UNKNOWN, |c| c.1)
}

#[test]
fn fixed_point_update_is_within_one_quantum_of_the_float_filter() {
    let models = [
        OccupancyModel::default(),
        OccupancyModel {
            p_hit: 0.9,
            p_miss: 0.2,
            clamp_min: 0.01,
            clamp_max: 0.99,
            prior: 0.5,
        },
        OccupancyModel {
            p_hit: 0.75,
            p_miss: 0.25,
            clamp_min: 0.05,
            clamp_max: 0.95,
            prior: 0.3,
        },
    ];
    for m in models {
        let q = m.quantize().unwrap();
        let quantum = 1.0 / LOGODDS_ONE as f64;
        // One step from a fresh cell and from arbitrary in-range values, hit and miss.
        for &old in &[
            None,
            Some(-1.5),
            Some(-0.2),
            Some(0.0),
            Some(0.33),
            Some(2.9),
        ] {
            for &(p, evidence) in &[(m.p_hit, q.hit), (m.p_miss, q.miss)] {
                let float_old = old.unwrap_or(logit(m.prior));
                let float_new = (float_old + logit(p) - logit(m.prior))
                    .clamp(logit(m.clamp_min), logit(m.clamp_max));
                let fixed_old = old.map_or(UNKNOWN, conegrid::model::to_fixed);
                let fixed_new = from_fixed(q.apply(fixed_old, evidence));
                assert!(
                    (fixed_new - float_new).abs() <= quantum,
                    "{m:?} old {old:?} p {p}: {fixed_new} vs {float_new}"
                );
            }
        }
    }
}

#[test]
fn ray_rules_hit_and_no_return() {
    let config = cpu_config(Robot::preset("lidar").unwrap(), 0.1, Fusion::Max);
    let q = config.model.quantize().unwrap();
    // One beam along +x from the centre of cell (0,0): a hit at 1.0 m ends in cell 10.
    let mut scan = one_beam_along_x(1.0);
    let (cells, n) = map_cpu(&config, &[scan.clone()]);
    for x in 0..10 {
        assert_eq!(cell(&cells, x, 0), q.miss, "free cell {x}");
    }
    assert_eq!(cell(&cells, 10, 0), q.hit);
    assert_eq!(cell(&cells, 11, 0), UNKNOWN);
    assert_eq!(n, 11);
    // A no-return (81.83 m, beyond the 30 m max range) clears 30 m and marks nothing.
    scan.ranges = vec![Some(81.83)];
    let (cells, n) = map_cpu(&config, &[scan.clone()]);
    assert_eq!(n, 300);
    assert_eq!(cell(&cells, 299, 0), q.miss);
    assert_eq!(cell(&cells, 300, 0), UNKNOWN);
    assert!(cells.iter().all(|c| c.1 == q.miss));
    // Zero, negative, NaN and inf behave the same way.
    for r in [0.0, -3.0, f32::NAN, f32::INFINITY] {
        scan.ranges = vec![Some(r)];
        assert_eq!(map_cpu(&config, &[scan.clone()]).1, 300, "range {r}");
    }
}

/// Seed 000, Tab. 3 with a 50° sonar and a 1 m reading at 0.1 m cells: inside ±25° cells
/// nearer than r − 1 cell are free, cells within ±1 cell of r occupied, farther ones
/// untouched; outside the window nothing changes.
#[test]
fn seed_000_cone_cells_by_hand() {
    let robot = Robot::from_toml_str(
        r#"
        [[sensor]]
        name = "sonar"
        kind = "cone"
        beams = [{ x = 0.0, y = 0.0, yaw_deg = 0.0 }]
        beam_width_deg = 50
        max_range = 3.0
        "#,
    )
    .unwrap();
    let config = cpu_config(robot, 0.1, Fusion::Max);
    let q = config.model.quantize().unwrap();
    // The sensor sits on the corner of cells, so cell (i, j) has its centre at
    // ((i + 0.5) · 0.1, (j + 0.5) · 0.1).
    let scan = Scan {
        pose: Pose2::new(0.0, 0.0, 0.0),
        sensor: 0,
        layout: None,
        line_max_range: None,
        ranges: vec![Some(1.0)],
        time: None,
    };
    let (cells, _) = map_cpu(&config, &[scan]);
    // On the axis: centre 0.55 m free; 0.85 m is exactly r - band... centre 0.95 m and
    // 1.05 m are within ±0.1 m of 1.0: occupied; 1.15 m untouched.
    assert_eq!(cell(&cells, 5, 0), q.miss);
    assert_eq!(cell(&cells, 7, 0), q.miss); // 0.75 m <= 0.9 m
    assert_eq!(cell(&cells, 9, 0), q.hit); // 0.95 m, |0.95 - 1.0| < 0.1
    assert_eq!(cell(&cells, 10, 0), q.hit); // 1.05 m
    assert_eq!(cell(&cells, 11, 0), UNKNOWN); // 1.15 m: beyond the band
                                              // Bearing atan(2.5/5.5) = 24.4° < 25°: inside; atan(3.5/5.5) = 32.5°: outside.
    assert_eq!(cell(&cells, 5, 2), q.miss);
    assert_eq!(cell(&cells, 5, 3), UNKNOWN);
    assert_eq!(cell(&cells, 5, -3), q.miss); // (5.5, -2.5): -24.4°
    assert_eq!(cell(&cells, 5, -4), UNKNOWN);
    // Behind the sensor: nothing.
    assert_eq!(cell(&cells, -3, 0), UNKNOWN);
}

#[test]
fn negative_coordinates_and_tile_edges() {
    let config = cpu_config(Robot::preset("lidar").unwrap(), 0.05, Fusion::Max);
    // Around the origin, so beams cross tile edges at 0 and ±3.2 m in both directions,
    // and far in the negative quadrant.
    let scans: Vec<Scan> = [
        (0.0, 0.0),
        (-0.001, -0.001),
        (3.2, -3.2),
        (-1000.0, -2000.0),
    ]
    .iter()
    .enumerate()
    .map(|(i, &(x, y))| {
        lidar_scan(
            x,
            y,
            0.3 * i as f64,
            (0..181).map(|k| 1.0 + (k % 37) as f32 * 0.2).collect(),
        )
    })
    .collect();
    let (cpu, n_cpu) = map_cpu(&config, &scans);
    let (reference, n_ref) = map_reference(&config, &scans);
    assert_eq!(cpu, reference);
    assert_eq!(n_cpu, n_ref);
    assert!(cpu.iter().any(|c| c.0 .0 < -19000 && c.0 .1 < -39000));
    assert!(cpu.iter().any(|c| c.0 == (-1, -1)));
    assert!(cpu.iter().any(|c| c.0 == (0, 0)));
}

#[test]
fn clamping_saturates_at_the_configured_bounds() {
    let config = cpu_config(Robot::preset("lidar").unwrap(), 0.1, Fusion::Max);
    let q = config.model.quantize().unwrap();
    let scan = one_beam_along_x(1.0);
    let scans = vec![scan; 40];
    let (cells, _) = map_cpu(&config, &scans);
    assert_eq!(cell(&cells, 10, 0), q.clamp_max);
    assert_eq!(cell(&cells, 3, 0), q.clamp_min);
}

fn arb_scan(beams: usize) -> impl Strategy<Value = Scan> {
    (
        -20.0f64..20.0,
        -20.0f64..20.0,
        -4.0f64..4.0,
        proptest::collection::vec(prop_oneof![8 => 0.05f32..12.0, 1 => Just(f32::INFINITY), 1 => Just(0.0f32), 1 => Just(50.0f32)], beams),
    )
        .prop_map(|(x, y, t, r)| lidar_scan(x, y, t, r))
}

fn arb_ring_scan(beams: usize, max: f32) -> impl Strategy<Value = Scan> {
    (
        -5.0f64..5.0,
        -5.0f64..5.0,
        -4.0f64..4.0,
        proptest::collection::vec(prop_oneof![6 => 0.02f32..max, 1 => Just(f32::NAN)], beams),
    )
        .prop_map(|(x, y, t, r)| Scan {
            pose: Pose2::new(x, y, t),
            sensor: 0,
            layout: None,
            line_max_range: None,
            ranges: r.into_iter().map(Some).collect(),
            time: None,
        })
}

fn fusion_strategy() -> impl Strategy<Value = Fusion> {
    prop_oneof![Just(Fusion::Max), Just(Fusion::Sum), Just(Fusion::Carve)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn rayon_equals_reference_on_random_lidar(scans in proptest::collection::vec(arb_scan(37), 1..12), fusion in fusion_strategy(), spread in 0u32..3, batch in 1usize..5) {
        let mut config = cpu_config(Robot::preset("lidar").unwrap(), 0.05, fusion);
        config.robot.set_max_range(15.0);
        config.spread = (spread > 0).then_some(Spread { radius: spread, strength: 0.6 });
        config.batch_scans = batch;
        prop_assert_eq!(map_cpu(&config, &scans), map_reference(&config, &scans));
    }

    #[test]
    fn rayon_equals_reference_on_random_sonar(scans in proptest::collection::vec(arb_ring_scan(16, 3.5), 1..6), fusion in fusion_strategy(), weighting in 0usize..3) {
        let mut robot = Robot::preset("sonar16").unwrap();
        if let conegrid::sensor::BeamShape::Cone { weighting: w, .. } = &mut robot.sensors[0].shape {
            *w = match weighting {
                0 => conegrid::sensor::AngularWeighting::None,
                1 => conegrid::sensor::AngularWeighting::Falloff,
                _ => conegrid::sensor::AngularWeighting::Table(vec![1.0, 0.9, 0.6, 0.2]),
            };
        }
        let config = cpu_config(robot, 0.05, fusion);
        prop_assert_eq!(map_cpu(&config, &scans), map_reference(&config, &scans));
    }

    #[test]
    fn rayon_equals_reference_on_random_ir(scans in proptest::collection::vec(arb_ring_scan(6, 1.0), 1..10), fusion in fusion_strategy()) {
        let config = cpu_config(Robot::preset("ir6").unwrap(), 0.01, fusion);
        prop_assert_eq!(map_cpu(&config, &scans), map_reference(&config, &scans));
    }
}

#[test]
fn empty_map_has_no_tiles() {
    let m = TileMap::new();
    assert!(m.observed_tile_bounds().is_none());
}

fn intel_scans(n: usize) -> Vec<Scan> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/intel-corrected.log.gz");
    let log = conegrid::io::read_log(&path, &["laser".to_string()], &Default::default()).unwrap();
    assert_eq!(log.scans.len(), 910);
    log.scans.into_iter().take(n).collect()
}

/// Runs `f` on a rayon pool of `threads` workers.
fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

/// Both ways the CPU path applies a batch: the pipeline (up to
/// `PIPELINE_MAX_THREADS` workers) and tile-parallel update lists (more workers).
#[test]
fn rayon_equals_reference_on_the_intel_log() {
    let scans = intel_scans(250);
    for threads in [2, conegrid::backend::CPU_PIPELINE_MAX_THREADS + 2] {
        for fusion in [Fusion::Max, Fusion::Sum] {
            let mut config = cpu_config(Robot::preset("lidar").unwrap(), 0.05, fusion);
            config.batch_scans = 64;
            let (cpu, n) = in_pool(threads, || map_cpu(&config, &scans));
            let (reference, n_ref) = map_reference(&config, &scans);
            assert_eq!(n, n_ref, "{fusion:?}, {threads} threads");
            assert!(
                cpu == reference,
                "{fusion:?}, {threads} threads: rayon and reference maps differ"
            );
        }
    }
}

/// The map does not depend on how scans are batched or how many threads mark them.
#[test]
fn batching_and_thread_count_do_not_change_the_bits() {
    let scans = intel_scans(120);
    let mut config = cpu_config(Robot::preset("lidar").unwrap(), 0.05, Fusion::Max);
    let mut results = Vec::new();
    // Up to `PIPELINE_MAX_THREADS` workers the scans go through the pipeline, above
    // through update lists.
    for (batch, threads) in [(1, 1), (7, 2), (120, 3), (33, 1), (120, 6), (7, 9), (1, 8)] {
        config.batch_scans = batch;
        results.push(in_pool(threads, || map_cpu(&config, &scans)));
    }
    for r in &results[1..] {
        assert!(*r == results[0]);
    }
}
