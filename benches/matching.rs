//! Criterion benches of scan matching: candidate poses scored per second
//! (`Mapper::score_candidates`) per backend, over scan sizes from an Intel-log scan (180
//! points) to a dense lidar (2,000), on [`conegrid::bench::scoring_workload`]'s room with
//! 11 rotations and a ±10-cell window (4,851 candidates per call). `cargo bench --bench
//! matching -- --test` runs each once as a smoke test.

use conegrid::backend::BackendChoice;
use conegrid::bench::scoring_workload;
use conegrid::sensor::Robot;
use conegrid::{Mapper, MapperConfig};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn mapper(backend: BackendChoice) -> conegrid::Result<Mapper> {
    let mut config = MapperConfig::new(Robot::preset("lidar").expect("preset"));
    config.backend = backend;
    Mapper::new(config)
}

/// The backends to measure: the CPU path, and the GPU when an adapter is usable.
fn backends() -> Vec<(&'static str, Mapper)> {
    let mut out = vec![("cpu", mapper(BackendChoice::Cpu).expect("cpu mapper"))];
    match mapper(BackendChoice::Gpu) {
        Ok(m) => out.push(("gpu", m)),
        Err(e) => eprintln!("benches: GPU skipped: {e}"),
    }
    out
}

fn candidates_per_second(c: &mut Criterion) {
    let mut g = c.benchmark_group("score_candidates");
    g.sample_size(20);
    for (name, mut mapper) in backends() {
        for points in [180usize, 720, 2000] {
            let (grid, scans, candidates) = scoring_workload(points, 11, 10);
            g.throughput(Throughput::Elements(candidates.len() as u64));
            // The grid and scans become resident on the first call.
            mapper
                .score_candidates(&grid, &scans, &candidates)
                .expect("score");
            g.bench_function(BenchmarkId::new(name, format!("{points}points")), |b| {
                b.iter(|| {
                    mapper
                        .score_candidates(&grid, &scans, &candidates)
                        .expect("score")
                        .len()
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, candidates_per_second);
criterion_main!(benches);
