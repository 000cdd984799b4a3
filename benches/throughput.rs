//! Criterion benches: cell updates per second for lidar rays and sonar/IR cones, per
//! backend, over beam counts, ranges and resolutions, and points per second for 3-D
//! lidar clouds. `cargo bench -- --test` runs each
//! once as a smoke test (CI does).

use conegrid::backend::BackendChoice;
use conegrid::bench::{dense_cloud_stream, dense_stream, DenseCloud};
use conegrid::scan::{Pose2, Scan};
use conegrid::sensor::Robot;
use conegrid::{CloudModel, Mapper, MapperConfig};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

/// The backends to measure: the CPU path, and the GPU when an adapter is usable.
fn backends() -> Vec<(&'static str, BackendChoice)> {
    let mut out = vec![("cpu", BackendChoice::Cpu)];
    let (robot, _) = dense_stream(8, 1.0, 1);
    let mut probe = MapperConfig::new(robot);
    probe.backend = BackendChoice::Gpu;
    match Mapper::new(probe) {
        Ok(_) => out.push(("gpu", BackendChoice::Gpu)),
        Err(e) => eprintln!("benches: GPU skipped: {e}"),
    }
    out
}

/// Cell updates one pass makes, for `Throughput::Elements`.
fn updates(config: &MapperConfig, scans: &[Scan]) -> u64 {
    let mut m = Mapper::new(config.clone()).expect("mapper");
    m.insert(scans).expect("insert");
    m.stats().cell_updates
}

fn bench_case(c: &mut Criterion, group: &str, id: String, config: MapperConfig, scans: Vec<Scan>) {
    let mut g = c.benchmark_group(group);
    g.sample_size(10);
    g.throughput(Throughput::Elements(updates(&config, &scans)));
    let mut mapper = Mapper::new(config).expect("mapper");
    g.bench_function(BenchmarkId::from_parameter(id), |b| {
        b.iter(|| {
            mapper.clear().unwrap();
            mapper.insert(&scans).unwrap();
            mapper.map().unwrap().tile_count()
        })
    });
    g.finish();
}

fn lidar_rays(c: &mut Criterion) {
    for (name, backend) in backends() {
        for &(beams, range) in &[(180usize, 10.0f64), (720, 10.0), (2048, 30.0)] {
            for &resolution in &[0.05f64, 0.02] {
                let (robot, scans) = dense_stream(beams, range, 8);
                let mut config = MapperConfig::new(robot);
                config.resolution = resolution;
                config.backend = backend.clone();
                bench_case(
                    c,
                    "lidar_rays",
                    format!("{name}/{beams}beams/{range}m/{resolution}m"),
                    config,
                    scans,
                );
            }
        }
    }
}

fn sonar_cones(c: &mut Criterion) {
    for (name, backend) in backends() {
        for (preset, range) in [("sonar16", 2.5f32), ("ir6", 0.6)] {
            for &resolution in &[0.05f64, 0.01] {
                let robot = Robot::preset(preset).unwrap();
                let beams = robot.sensors[0]
                    .beam_count()
                    .expect("a ring has a fixed beam count");
                let scans: Vec<Scan> = (0..32)
                    .map(|i| Scan {
                        pose: Pose2::new(0.02 * i as f64, 0.0, 0.1 * i as f64),
                        sensor: 0,
                        layout: None,
                        line_max_range: None,
                        time: None,
                        ranges: (0..beams)
                            .map(|k| Some(range * (0.5 + 0.5 * ((k * 7 + i) % 5) as f32 / 4.0)))
                            .collect(),
                    })
                    .collect();
                let mut config = MapperConfig::new(robot);
                config.resolution = resolution;
                config.backend = backend.clone();
                bench_case(
                    c,
                    "sonar_ir_cones",
                    format!("{name}/{preset}/{resolution}m"),
                    config,
                    scans,
                );
            }
        }
    }
}

/// 3-D lidar clouds through the height band: points per second (the synthetic hall of
/// `conegrid bench --dense-cloud`, an OS0-64 and an OS1-128 frame, 5 cm, 40 m).
fn lidar_clouds(c: &mut Criterion) {
    for (name, backend) in backends() {
        for (sensor, rings, columns) in [("os0-64", 64usize, 1024usize), ("os1-128", 128, 2048)] {
            let clouds = dense_cloud_stream(&DenseCloud {
                rings,
                columns,
                clouds: 4,
                ..DenseCloud::os0_64()
            });
            let points: usize = clouds.iter().map(|c| c.points.len()).sum();
            let mut config = MapperConfig::for_clouds(CloudModel::default());
            config.backend = backend.clone();
            let mut g = c.benchmark_group("lidar_clouds");
            g.sample_size(10);
            g.throughput(Throughput::Elements(points as u64));
            let mut mapper = Mapper::new(config).expect("mapper");
            g.bench_function(
                BenchmarkId::from_parameter(format!("{name}/{sensor}")),
                |b| {
                    b.iter(|| {
                        mapper.clear().unwrap();
                        mapper.insert_clouds(&clouds).unwrap();
                        mapper.map().unwrap().tile_count()
                    })
                },
            );
            g.finish();
        }
    }
}

criterion_group!(benches, lidar_rays, sonar_cones, lidar_clouds);
criterion_main!(benches);
