//! Point clouds on every backend: random clouds and a synthetic 3-D lidar stream go
//! through the serial reference (every point projected into its own 2-D ray, inserted one
//! cloud at a time with the reference's own fusion), the rayon CPU path and the wgpu GPU
//! path, and the raw cells and update counts must be equal (`assert_eq!`, no tolerance).
//! The rules that hold for scans hold for clouds: window, decay, footprint and resume are
//! checked across backends and against an uninterrupted run.
//!
//! The GPU leg runs wherever wgpu finds an adapter (CI: lavapipe); without one it reports
//! `skipped` unless `CONEGRID_REQUIRE_GPU=1`.

use crate::support::gpu as gpu_support;

use conegrid::cloud::{Cloud, CloudModel, GroundModel, HeightBand, OutsideBand};
use conegrid::model::Fusion;
use conegrid::reference::ReferenceMap;
use conegrid::sensor::{Robot, Spread};
use conegrid::transform::Transform3;
use conegrid::{BackendChoice, Decay, Mapper, MapperConfig, RollingWindow};
use gpu_support::gpu_or_skip;
use proptest::prelude::*;

type Cells = Vec<((i32, i32), i32)>;

fn reference(config: &MapperConfig, clouds: &[Cloud]) -> (Cells, u64) {
    let r = ReferenceMap::build_clouds(config, clouds).unwrap();
    (r.observed_cells(), r.cell_updates)
}

fn mapped(config: &MapperConfig, backend: BackendChoice, clouds: &[Cloud]) -> (Cells, u64) {
    let name = format!("{backend:?}");
    let mut c = config.clone();
    c.backend = backend;
    let mut m = Mapper::new(c).unwrap_or_else(|e| panic!("{name} mapper: {e}"));
    m.insert_clouds(clouds)
        .unwrap_or_else(|e| panic!("{name} insert: {e}"));
    let n = m.stats().cell_updates;
    (m.map().unwrap().observed_cells(), n)
}

/// The reference, the CPU path and (where there is one) the GPU give the same cells.
fn conform(name: &str, config: &MapperConfig, clouds: &[Cloud]) -> (Cells, u64) {
    let want = reference(config, clouds);
    assert!(!want.0.is_empty(), "{name}: the case maps nothing");
    let cpu = mapped(config, BackendChoice::Cpu, clouds);
    assert_eq!(cpu.1, want.1, "{name}: cpu cell updates");
    assert_eq!(cpu.0, want.0, "{name}: cpu cells");
    if gpu_or_skip(name) {
        let gpu = mapped(config, BackendChoice::Gpu, clouds);
        assert_eq!(gpu.1, want.1, "{name}: gpu cell updates");
        assert_eq!(gpu.0, want.0, "{name}: gpu cells");
    }
    want
}

fn config(model: CloudModel, fusion: Fusion, spread: Option<Spread>) -> MapperConfig {
    let mut c = MapperConfig::new(Robot::preset("lidar").unwrap());
    c.cloud = model;
    c.fusion = fusion;
    c.spread = spread;
    c
}

/// A small deterministic generator, so a failing case is reproduced from its seed.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

/// `n` clouds of `points` random points each: a tilted sensor 1.7 m above a floor that
/// slopes, walls and clutter, a few non-finite points, some with a band frame.
fn random_clouds(seed: u64, n: usize, points: usize) -> Vec<Cloud> {
    let mut g = Lcg(seed);
    (0..n)
        .map(|i| {
            let pose = Transform3 {
                translation: [g.range(-3.0, 3.0), g.range(-3.0, 3.0), 0.0],
                rotation: Transform3::quaternion_rpy(
                    g.range(-0.1, 0.1),
                    g.range(-0.1, 0.1),
                    g.range(-3.1, 3.1),
                ),
            };
            let band_frame = (g.next() < 0.5).then(|| Transform3 {
                translation: [pose.translation[0], pose.translation[1], -1.7],
                rotation: Transform3::quaternion_rpy(0.0, 0.0, g.range(-3.1, 3.1)),
            });
            let pts = (0..points)
                .map(|_| {
                    let u = g.next();
                    if u < 0.02 {
                        [f32::NAN, 0.0, 1.0]
                    } else {
                        let (x, y) = (g.range(-9.0, 9.0), g.range(-9.0, 9.0));
                        // Floor (sloping), clutter, or ceiling.
                        let z = if u < 0.5 {
                            -1.7 + 0.05 * x
                        } else if u < 0.95 {
                            g.range(-1.7, 1.5)
                        } else {
                            3.0
                        };
                        [x as f32, y as f32, z as f32]
                    }
                })
                .collect();
            Cloud {
                pose,
                band_frame,
                points: pts,
                time: Some(i as f64 * 0.1),
            }
        })
        .collect()
}

fn models() -> Vec<(&'static str, CloudModel)> {
    let plain = CloudModel::plain(HeightBand {
        min: -1.5,
        max: 0.3,
    });
    let mut clear = CloudModel::default();
    clear.outside_band = OutsideBand::ClearInBand;
    let mut short = plain.clone();
    short.clear_range = 4.0;
    short.mark_range = 7.0;
    short.outside_band = OutsideBand::ClearInBand;
    let mut coarse = CloudModel::default();
    coarse.ground = Some(GroundModel {
        cell: 0.5,
        max_slope: 0.3,
        radius: 12.0,
    });
    vec![
        ("plain band", plain),
        ("ground, clear in band", clear),
        ("short ranges", short),
        ("coarse ground", coarse),
    ]
}

const SPREAD: Spread = Spread {
    radius: 2,
    strength: 0.5,
};

#[test]
fn every_model_and_fusion_on_random_clouds() {
    let clouds = random_clouds(7, 6, 3000);
    for (name, model) in models() {
        for fusion in [Fusion::Max, Fusion::Sum, Fusion::Carve] {
            for spread in [None, Some(SPREAD)] {
                let case = format!("{name}, {fusion:?}, spread {}", spread.is_some());
                conform(&case, &config(model.clone(), fusion, spread), &clouds);
            }
        }
    }
}

#[test]
#[cfg(feature = "bench")]
fn a_synthetic_spinning_lidar() {
    use conegrid::bench::{dense_cloud_stream, DenseCloud};
    let clouds = dense_cloud_stream(&DenseCloud {
        rings: 16,
        columns: 512,
        clouds: 4,
        ..DenseCloud::os0_64()
    });
    let (cells, _) = conform(
        "synthetic 16-ring lidar",
        &config(CloudModel::default(), Fusion::Max, None),
        &clouds,
    );
    // The hall's walls and pillars are obstacles; the floor and ceiling are not.
    let occupied = cells.iter().filter(|(_, v)| *v > 0).count();
    assert!(occupied > 500, "{occupied} occupied cells");
}

#[test]
fn window_decay_and_footprint_hold_for_clouds_on_every_backend() {
    let clouds = random_clouds(11, 12, 2000);
    let mut c = config(CloudModel::default(), Fusion::Max, None);
    c.window = Some(RollingWindow::new(8.0, 8.0));
    c.decay = Some(Decay::new(0.3));
    c.robot.footprint = Some(conegrid::Footprint::Radius(0.4));
    c.batch_scans = 5;
    let cpu = mapped(&c, BackendChoice::Cpu, &clouds);
    assert!(!cpu.0.is_empty());
    // One cloud at a time gives what one call gives.
    let mut one = c.clone();
    one.backend = BackendChoice::Cpu;
    let mut m = Mapper::new(one).unwrap();
    for cloud in &clouds {
        m.insert_cloud(cloud).unwrap();
    }
    assert_eq!(m.map().unwrap().observed_cells(), cpu.0);
    if gpu_or_skip("window_decay_and_footprint_hold_for_clouds_on_every_backend") {
        assert_eq!(mapped(&c, BackendChoice::Gpu, &clouds), cpu);
    }
}

#[test]
fn a_resumed_cloud_map_equals_one_uninterrupted_run() {
    let clouds = random_clouds(5, 8, 2000);
    let mut c = config(CloudModel::default(), Fusion::Max, None);
    c.backend = BackendChoice::Cpu;
    let whole = mapped(&c, BackendChoice::Cpu, &clouds);
    let mut first = Mapper::new(c.clone()).unwrap();
    first.insert_clouds(&clouds[..3]).unwrap();
    let raster = first.map().unwrap().to_raster();
    let state = first.state(&raster);
    let prefix = std::path::Path::new("resumed");
    let mut second = Mapper::resume(c.clone(), &raster, &state, prefix).unwrap();
    second.insert_clouds(&clouds[3..]).unwrap();
    assert_eq!(second.map().unwrap().observed_cells(), whole.0);
    assert_eq!(second.stats().cell_updates, whole.1);
    assert_eq!(second.stats().points.points, 8 * 2000);
    // Another band is another map: resuming with it is refused.
    let mut other = c.clone();
    other.cloud.band.max = 1.0;
    let e = Mapper::resume(other, &raster, &state, prefix)
        .err()
        .unwrap();
    assert!(e.to_string().contains("cannot resume"), "{e}");
}

#[test]
fn a_bad_pose_is_an_error_naming_the_cloud_and_the_clouds_before_it_stay() {
    let mut clouds = random_clouds(3, 3, 500);
    clouds[2].pose.translation[0] = f64::NAN;
    let mut c = config(CloudModel::default(), Fusion::Max, None);
    c.backend = BackendChoice::Cpu;
    let mut m = Mapper::new(c).unwrap();
    let e = m.insert_clouds(&clouds).unwrap_err();
    assert_eq!(e.index, 2);
    assert!(e.to_string().contains("not finite"), "{e}");
    assert_eq!(m.stats().scans, 2);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    #[test]
    fn random_clouds_conform(
        seed in any::<u64>(),
        which in 0usize..4,
        fusion in prop_oneof![Just(Fusion::Max), Just(Fusion::Sum), Just(Fusion::Carve)],
        spread_on in any::<bool>(),
        batch in 1usize..4,
    ) {
        let clouds = random_clouds(seed, 3, 800);
        let mut c = config(models()[which].1.clone(), fusion, spread_on.then_some(SPREAD));
        c.batch_scans = batch;
        let want = reference(&c, &clouds);
        prop_assert_eq!(&mapped(&c, BackendChoice::Cpu, &clouds), &want);
        if gpu_or_skip("random_clouds_conform") {
            prop_assert_eq!(&mapped(&c, BackendChoice::Gpu, &clouds), &want);
        }
    }
}

/// The share of occupied cells the sensor saw through: cells 4, 6 and 8 cells further
/// out along the ray from `sensor` are all free. A wall hides what is behind it; a floor
/// ring marked as an obstacle (the floor seen at band height) does not, so this share
/// measures false obstacles without a ground truth.
fn see_through_share(m: &mut Mapper, sensor: [f64; 2]) -> (usize, f64) {
    let grid = m.grid();
    let cells: std::collections::HashMap<(i32, i32), i32> =
        m.map().unwrap().observed_cells().into_iter().collect();
    let occupied: Vec<(i32, i32)> = cells
        .iter()
        .filter(|(_, v)| **v > 0)
        .map(|(c, _)| *c)
        .collect();
    let res = grid.resolution();
    let seen_through = occupied
        .iter()
        .filter(|&&(cx, cy)| {
            let (x, y) = grid.cell_center(cx, cy);
            let (dx, dy) = (x - sensor[0], y - sensor[1]);
            let d = (dx * dx + dy * dy).sqrt().max(1e-9);
            [4.0, 6.0, 8.0].iter().all(|k| {
                let behind = grid.cell_of(x + dx / d * k * res, y + dy / d * k * res);
                behind.and_then(|c| cells.get(&c)).is_some_and(|v| *v < 0)
            })
        })
        .count();
    (
        occupied.len(),
        seen_through as f64 / occupied.len().max(1) as f64,
    )
}

#[test]
fn the_shared_hall_maps_with_the_defaults_without_floor_rings() {
    // Three scans of the real 64-ring hall sequence (data/balm-hilti-os0-3scans), whose
    // floor falls from z = -1.7 m to -2.3 m: a world-frame band marks its rings.
    let dir = std::path::Path::new("data/balm-hilti-os0-3scans");
    let seq =
        conegrid::io::cloud_seq::read_cloud_sequence(dir, &dir.join("poses.csv"), None).unwrap();
    assert_eq!(seq.frames.len(), 3);
    let sensor = [
        seq.frames[0].pose.translation[0],
        seq.frames[0].pose.translation[1],
    ];
    let clouds: Vec<Cloud> = seq.frames.into_iter().map(Cloud::from).collect();
    let run = |model: CloudModel| {
        let mut c = MapperConfig::for_clouds(model);
        c.backend = BackendChoice::Cpu;
        let mut m = Mapper::new(c).unwrap();
        m.insert_clouds(&clouds).unwrap();
        see_through_share(&mut m, sensor)
    };
    let (walls, ground) = run(CloudModel::default());
    let (_, plain) = run(CloudModel::plain(HeightBand {
        min: -1.5,
        max: 0.3,
    }));
    // Measured: 0.19 with the ground estimate (clutter near the sensor), 0.38 for the
    // plain band (its rings).
    assert!(
        ground < 0.25,
        "defaults: {ground:.3} of the occupied cells seen through"
    );
    assert!(
        plain > 0.3,
        "plain band: {plain:.3}: the measure no longer sees the rings"
    );
    assert!(
        walls > 3000,
        "defaults: only {walls} occupied cells: the walls are lost"
    );
}

#[test]
fn the_shared_hall_scans_conform_on_every_backend() {
    let dir = std::path::Path::new("data/balm-hilti-os0-3scans");
    let seq =
        conegrid::io::cloud_seq::read_cloud_sequence(dir, &dir.join("poses.tum"), None).unwrap();
    let clouds: Vec<Cloud> = seq.frames.into_iter().take(2).map(Cloud::from).collect();
    let mut model = CloudModel::default();
    model.outside_band = OutsideBand::ClearInBand;
    conform(
        "BALM hall, 2 scans",
        &config(model, Fusion::Max, None),
        &clouds,
    );
}
