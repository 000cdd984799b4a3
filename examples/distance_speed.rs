//! Times conegrid's distance transform for `scripts/bench-distance`, which times OpenCV's
//! and SciPy's exact transforms on the same grids in the same run and prints the ratios.
//!
//! `cargo run --release --example distance_speed --features bag -- OUT_DIR [--gpu | --gpu-only | --incremental-only]`
//!
//! Grids: the Freiburg campus map (mapped here from `../shared`, dense raster and sparse
//! tiles) and a synthetic 16384 × 16384 grid of wall segments. Each grid's obstacle mask
//! is saved as `OUT_DIR/NAME.mask.npy` for the Python side. Then the TurtleBot bag's
//! scans are mapped one by one and the incremental update after each is timed against a
//! full transform of the same map. One JSON line per measurement on stdout.

use conegrid::cell::Classify;
use conegrid::distance::incremental::TileDistance;
use conegrid::distance::{self, DistanceOptions, UnknownAs};
use conegrid::io::{read_log, ReadOptions};
use conegrid::sensor::Robot;
use conegrid::{BackendChoice, Mapper, MapperConfig};
use npyz::WriterBuilder;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The median of `runs` timings of `f`, seconds.
fn time(runs: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm-up: page faults, thread pool
    median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn save_mask(path: &Path, w: usize, h: usize, mask: &[u8]) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut npy = npyz::WriteOptions::<u8>::new()
        .default_dtype()
        .shape(&[h as u64, w as u64])
        .writer(f)
        .begin_nd()
        .unwrap();
    npy.extend(mask.iter().copied()).unwrap();
    npy.finish().unwrap();
}

fn shared(relative: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared")
        .join(relative);
    p.exists().then_some(p)
}

/// Walls: axis-parallel segments and scattered boxes, about 2 % of the cells.
fn synthetic(side: usize) -> Vec<u8> {
    let mut mask = vec![0u8; side * side];
    let mut s = 0x2026_u64;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    for _ in 0..side * 2 {
        let (x, y) = (
            (next() % side as u64) as usize,
            (next() % side as u64) as usize,
        );
        let len = 20 + (next() % 300) as usize;
        if next() % 2 == 0 {
            for i in x..(x + len).min(side) {
                mask[y * side + i] = 1;
            }
        } else {
            for j in y..(y + len).min(side) {
                mask[j * side + x] = 1;
            }
        }
    }
    mask
}

/// Times the CPU transform, and with `gpu` the GPU's; whether the GPU was timed.
fn report_full(name: &str, w: usize, h: usize, mask: &[u8], runs: usize, gpu: bool) -> bool {
    let options = DistanceOptions::default();
    let cpu = time(runs, || {
        distance::transform(w, h, mask, &options).unwrap();
    });
    println!(
        "{}",
        serde_json::json!({"grid": name, "width": w, "height": h, "what": "full", "backend": "cpu", "seconds": cpu})
    );
    #[cfg(feature = "gpu")]
    if gpu {
        match distance::gpu::GpuDistance::new() {
            Ok(mut g) => {
                let truth = distance::transform(w, h, mask, &options).unwrap();
                // llvmpipe's loop limit refuses the largest grids: said, not fatal.
                let out = match g.transform(w, h, mask, &options) {
                    Ok(out) => out,
                    Err(e) => {
                        eprintln!("{name} on the GPU: {e}");
                        return false;
                    }
                };
                assert!(out.squared == truth.squared, "GPU and CPU differ on {name}");
                let seconds = time(runs, || {
                    g.transform(w, h, mask, &options).unwrap();
                });
                let kernel = g.last_kernel_seconds();
                println!(
                    "{}",
                    serde_json::json!({"grid": name, "width": w, "height": h, "what": "full", "backend": g.adapter(), "seconds": seconds, "kernel_seconds": kernel, "equal_to_cpu": true})
                );
                return true;
            }
            Err(e) => eprintln!("no GPU: {e}"),
        }
    }
    let _ = gpu;
    false
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(args.get(1).expect("usage: distance_speed OUT_DIR [--gpu]"));
    let only_gpu = args.iter().any(|a| a == "--gpu-only");
    // `--gpu-only` (what scripts/device-check passes) times the GPU too, not only skips
    // the rest.
    let gpu = only_gpu || args.iter().any(|a| a == "--gpu");
    let only_incremental = args.iter().any(|a| a == "--incremental-only");
    let classify = Classify::default();
    let lidar = || {
        let mut config = MapperConfig::new(Robot::preset("lidar").unwrap());
        config.backend = BackendChoice::Cpu;
        Mapper::new(config).unwrap()
    };

    if !only_gpu && !only_incremental {
        if let Some(log) = shared("datasets/freiburg-campus-gfs/freiburg-campus-corrected.log") {
            let scans = read_log(&log, &[], &ReadOptions::default()).unwrap().scans;
            let mut mapper = lidar();
            mapper.insert(&scans).unwrap();
            let map = mapper.map().unwrap();
            let raster = map.to_raster();
            let mask = distance::obstacles_of_raster(&raster, &classify, UnknownAs::Free);
            save_mask(
                &out.join("campus.mask.npy"),
                raster.width,
                raster.height,
                &mask,
            );
            report_full("campus", raster.width, raster.height, &mask, 5, gpu);
            let options = DistanceOptions::default();
            let sparse = time(3, || {
                TileDistance::full(map, options, classify).unwrap();
            });
            println!(
                "{}",
                serde_json::json!({"grid": "campus", "what": "full, sparse tiles", "tiles": map.tile_count(), "backend": "cpu", "seconds": sparse})
            );
        } else {
            eprintln!("skipped: the campus log (../shared) is absent");
        }
    }

    if !only_incremental {
        let side = 16384;
        let mask = synthetic(side);
        if !only_gpu {
            save_mask(&out.join("grid16k.mask.npy"), side, side, &mask);
        }
        let timed = report_full("grid16k", side, side, &mask, 3, gpu);
        if only_gpu && !timed {
            // scripts/device-check reads a failure from the exit status.
            eprintln!("the GPU transform of the 16384 x 16384 grid was not timed");
            std::process::exit(1);
        }
    }
    if only_gpu {
        return;
    }

    // Incremental: the TurtleBot bag, scan by scan, with a costmap's cap (0.55 m + 1 cell).
    let Some(bag_dir) = shared("datasets/turtlebot4-olin-mac-ros2bag/macfirst_floor_take_2") else {
        eprintln!("skipped: the TurtleBot bag (../shared) is absent");
        return;
    };
    let bag = conegrid::io::bag::read_bag(&bag_dir, &Default::default()).unwrap();
    let mut config = MapperConfig::new(bag.robot.clone());
    config.backend = BackendChoice::Cpu;
    let mut mapper = Mapper::new(config).unwrap();
    let options = DistanceOptions {
        signed: false,
        unknown: UnknownAs::Free,
        max_distance: 12,
    };
    let mut field = TileDistance::new(options, classify).unwrap();
    let mut per_scan = Vec::new();
    for scan in &bag.scans {
        mapper.insert_scan(scan).unwrap();
        let changed = mapper.take_changed_tiles().unwrap();
        let map = mapper.map().unwrap();
        let t = Instant::now();
        field.update(map, &changed).unwrap();
        per_scan.push(t.elapsed().as_secs_f64());
    }
    let map = mapper.map().unwrap();
    let raster = map.to_raster();
    let mask = distance::obstacles_of_raster(&raster, &classify, options.unknown);
    let full = time(5, || {
        distance::transform(raster.width, raster.height, &mask, &options).unwrap();
    });
    let full_tiles = time(5, || {
        TileDistance::full(map, options, classify).unwrap();
    });
    let mut sorted = per_scan.clone();
    sorted.sort_by(f64::total_cmp);
    let p50 = sorted[sorted.len() / 2];
    let p99 = sorted[(sorted.len() * 99) / 100];
    println!(
        "{}",
        serde_json::json!({
            "grid": "turtlebot", "what": "incremental per scan", "scans": per_scan.len(),
            "width": raster.width, "height": raster.height,
            "p50_seconds": p50, "p99_seconds": p99,
            "full_dense_seconds": full, "full_tiles_seconds": full_tiles,
            "speedup_p50_vs_full_dense": full / p50,
        })
    );
}
