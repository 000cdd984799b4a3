//! Throughput measurement shared by `conegrid bench` and the criterion benches: timing a
//! mapping run end to end, and a synthetic dense stream that gives a GPU enough work per
//! submission.

use crate::error::Result;
use crate::map::{TileMap, TILE_CELLS};
use crate::mapper::{Mapper, MapperConfig};
use crate::scan::{FanLayout, Pose2, Scan};
use crate::sensor::{BeamLayout, BeamShape, NoReturn, Robot, Sensor};

/// The result of timing one configuration on one set of scans.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BenchRun {
    /// The backend as the mapper reports it.
    pub backend: String,
    /// The GPU adapter's name, or the CPU path's description.
    pub adapter: String,
    /// Scans mapped in one pass.
    pub scans: u64,
    /// Beams in those scans.
    pub beams: u64,
    /// Fused cell updates of one pass (each cell once per scan).
    pub cell_updates: u64,
    /// Median wall-clock seconds of one pass, end to end (for a GPU: upload, compute,
    /// readback of the whole map).
    pub seconds: f64,
    /// Every timed pass, in order.
    pub pass_seconds: Vec<f64>,
    /// `cell_updates / seconds`.
    pub cell_updates_per_s: f64,
    /// `beams / seconds`.
    pub beams_per_s: f64,
    /// `scans / seconds`.
    pub scans_per_s: f64,
    /// Median GPU kernel time of one pass, where the adapter supports timestamp queries.
    pub kernel_seconds: Option<f64>,
    /// Peak resident set of the process so far.
    pub peak_rss_bytes: Option<u64>,
    /// GPU only: the pipeline, `binned` or `old`.
    pub gpu_pipeline: Option<String>,
    /// GPU only: batches (planned submissions) of the last pass.
    pub gpu_batches: Option<u64>,
    /// GPU only: compute dispatches per batch in the last pass.
    pub dispatches_per_batch: Option<f64>,
    /// GPU only: queue submissions per batch in the last pass.
    pub submissions_per_batch: Option<f64>,
}

/// Maps `scans` `repeat` times into a fresh map after one untimed warm-up pass and
/// reports the median. The mapper (and so the GPU device) is created once.
pub fn time_mapping(config: &MapperConfig, scans: &[Scan], repeat: usize) -> Result<BenchRun> {
    time_mapping_into(config, scans, repeat, None)
}

/// [`time_mapping`] into a copy of `existing` each pass instead of an empty map: shows
/// that a pass costs the cells it touches, not the size of the map it lands in.
pub fn time_mapping_into(
    config: &MapperConfig,
    scans: &[Scan],
    repeat: usize,
    existing: Option<&TileMap>,
) -> Result<BenchRun> {
    let repeat = repeat.max(1);
    let mut mapper = Mapper::new(config.clone())?;
    let mut pass_seconds = Vec::with_capacity(repeat);
    let mut kernel = Vec::new();
    let mut last = None;
    let mut counts = None;
    for pass in 0..=repeat {
        mapper.clear()?;
        if let Some(m) = existing {
            mapper.replace_map(m.clone())?;
        }
        let started = std::time::Instant::now();
        mapper.insert(scans).map_err(|e| e.error)?;
        mapper.map()?;
        let dt = started.elapsed().as_secs_f64();
        if pass > 0 {
            pass_seconds.push(dt);
            if let Some(k) = mapper.take_kernel_seconds() {
                kernel.push(k);
            }
        } else {
            mapper.take_kernel_seconds();
        }
        counts = mapper.take_gpu_counts();
        last = Some(*mapper.stats());
    }
    let stats = last.expect("at least one pass");
    let seconds = median(&pass_seconds);
    Ok(BenchRun {
        backend: mapper.backend_note().to_string(),
        adapter: mapper.adapter_name(),
        scans: stats.scans,
        beams: stats.beams.beams,
        cell_updates: stats.cell_updates,
        seconds,
        cell_updates_per_s: stats.cell_updates as f64 / seconds,
        beams_per_s: stats.beams.beams as f64 / seconds,
        scans_per_s: stats.scans as f64 / seconds,
        kernel_seconds: (!kernel.is_empty()).then(|| median(&kernel)),
        peak_rss_bytes: peak_rss_bytes(),
        pass_seconds,
        gpu_pipeline: counts.map(|_| match config.gpu.pipeline {
            crate::backend::GpuPipeline::Binned => "binned".to_string(),
            crate::backend::GpuPipeline::PerScan => "old".to_string(),
        }),
        gpu_batches: counts.map(|c| c.batches),
        dispatches_per_batch: counts.map(|c| c.dispatches as f64 / c.batches.max(1) as f64),
        submissions_per_batch: counts.map(|c| c.submissions as f64 / c.batches.max(1) as f64),
    })
}

/// Per-scan insert latency, as a live node sees it: each scan inserted on its own and
/// its changed tiles taken (what a publisher reads), timed scan by scan.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StreamRun {
    /// The backend as the mapper reports it.
    pub backend: String,
    /// The GPU adapter's name, or the CPU path's description.
    pub adapter: String,
    /// Scans of one pass.
    pub scans: u64,
    /// Mean beams per scan.
    pub beams_per_scan: f64,
    /// Latencies timed (scans × passes).
    pub samples: usize,
    /// Median per-scan latency, milliseconds.
    pub p50_ms: f64,
    /// 99th-percentile per-scan latency, milliseconds.
    pub p99_ms: f64,
    /// Slowest scan, milliseconds.
    pub max_ms: f64,
    /// Scans per second one pass sustained, inserting back to back.
    pub scans_per_s: f64,
    /// The sensor's scan rate from the scans' timestamps (median interval), if they have
    /// timestamps.
    pub sensor_hz: Option<f64>,
    /// `scans_per_s / sensor_hz`: how many such sensors one mapper keeps up with.
    pub realtime_factor: Option<f64>,
}

/// Inserts `scans` one at a time, `repeat` passes into a fresh map after one untimed
/// warm-up pass, and reports the latency distribution over every timed scan.
pub fn time_stream(config: &MapperConfig, scans: &[Scan], repeat: usize) -> Result<StreamRun> {
    let repeat = repeat.max(1);
    let mut mapper = Mapper::new(config.clone())?;
    let mut latencies = Vec::with_capacity(scans.len() * repeat);
    let mut pass_seconds = Vec::with_capacity(repeat);
    for pass in 0..=repeat {
        mapper.clear()?;
        mapper.take_changed_tiles()?;
        let pass_started = std::time::Instant::now();
        for scan in scans {
            let started = std::time::Instant::now();
            mapper.insert_scan(scan)?;
            mapper.take_changed_tiles()?;
            if pass > 0 {
                latencies.push(started.elapsed().as_secs_f64());
            }
        }
        if pass > 0 {
            pass_seconds.push(pass_started.elapsed().as_secs_f64());
        }
    }
    latencies.sort_by(f64::total_cmp);
    let stats = *mapper.stats();
    let scans_per_s = stats.scans as f64 / median(&pass_seconds);
    let mut intervals: Vec<f64> = scans
        .windows(2)
        .filter_map(|w| Some(w[1].time? - w[0].time?))
        .filter(|dt| *dt > 0.0)
        .collect();
    let sensor_hz = (!intervals.is_empty()).then(|| {
        intervals.sort_by(f64::total_cmp);
        1.0 / median(&intervals)
    });
    Ok(StreamRun {
        backend: mapper.backend_note().to_string(),
        adapter: mapper.adapter_name(),
        scans: stats.scans,
        beams_per_scan: stats.beams.beams as f64 / stats.scans.max(1) as f64,
        samples: latencies.len(),
        p50_ms: 1e3 * percentile(&latencies, 0.50),
        p99_ms: 1e3 * percentile(&latencies, 0.99),
        max_ms: 1e3 * latencies.last().copied().unwrap_or(0.0),
        scans_per_s,
        sensor_hz,
        realtime_factor: sensor_hz.map(|hz| scans_per_s / hz),
    })
}

/// The `q`-quantile of a sorted, non-empty list (nearest rank).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// The median of a non-empty list.
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// Peak resident set size of this process (Linux `VmHWM`).
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// A synthetic dense lidar stream: a 360° scanner of max range `range` with `beams` beams
/// per scan inside a square room whose corners are just inside that range, the robot
/// driving a small loop in the middle. Ranges are exact ray–wall distances, so every beam
/// is a hit, 0.6 to 0.97 of the max range long: the heaviest regular load per beam.
pub fn dense_stream(beams: usize, range: f64, scans: usize) -> (Robot, Vec<Scan>) {
    // The farthest corner is `half·√2` plus the loop's radius from the scanner.
    let half = range * 0.65;
    let sensor = Sensor {
        name: "dense".into(),
        shape: BeamShape::Ray,
        mount: Pose2::default(),
        layout: BeamLayout::Fan {
            start: -std::f64::consts::PI,
            increment: std::f64::consts::TAU / beams as f64,
            count: Some(beams),
        },
        min_range: 0.0,
        max_range: range,
        no_return: NoReturn::Clear,
        select: None,
    };
    let out = (0..scans)
        .map(|i| {
            let t = i as f64 / scans.max(1) as f64 * std::f64::consts::TAU;
            let pose = Pose2::new(0.05 * range * t.cos(), 0.05 * range * t.sin(), t);
            let ranges = (0..beams)
                .map(|k| {
                    let a = pose.theta - std::f64::consts::PI
                        + k as f64 * std::f64::consts::TAU / beams as f64;
                    let (s, c) = a.sin_cos();
                    // Distance to the box |x|, |y| <= half from inside.
                    let tx = if c.abs() < 1e-12 {
                        f64::INFINITY
                    } else {
                        ((half * c.signum()) - pose.x) / c
                    };
                    let ty = if s.abs() < 1e-12 {
                        f64::INFINITY
                    } else {
                        ((half * s.signum()) - pose.y) / s
                    };
                    Some(tx.min(ty) as f32)
                })
                .collect();
            Scan {
                pose,
                sensor: 0,
                layout: None::<FanLayout>,
                line_max_range: None,
                ranges,
                // A nominal 10 Hz scanner.
                time: Some(i as f64 * 0.1),
            }
        })
        .collect();
    (
        Robot {
            sensors: vec![sensor],
        },
        out,
    )
}

/// A map holding at least `cells` observed cells (at the prior, log-odds 0) in whole
/// tiles, far from the origin (tile x from 10,000: 32 km at 5 cm), for
/// [`time_mapping_into`].
pub fn distant_map(cells: u64) -> TileMap {
    let tiles = cells.div_ceil(TILE_CELLS as u64) as i32;
    let side = (tiles as f64).sqrt().ceil() as i32;
    let mut map = TileMap::new();
    for t in 0..tiles {
        let slot = map.slot_or_insert((10_000 + t % side, t / side));
        map.set_tile_cells(slot, vec![0; TILE_CELLS]);
    }
    map
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_stream_hits_the_walls() {
        let (robot, scans) = dense_stream(64, 10.0, 4);
        robot.validate().unwrap();
        assert_eq!(scans.len(), 4);
        for s in &scans {
            for r in &s.ranges {
                let r = r.unwrap() as f64;
                // Hits: shorter than the max range, and none much shorter than 0.6 of it.
                assert!(r > 5.9 && r < 10.0, "{r}");
            }
        }
    }

    #[test]
    fn distant_map_holds_the_cells_asked_for() {
        let m = distant_map(10_000);
        assert_eq!(m.tile_count(), 3);
        assert_eq!(m.known_cells(), 3 * TILE_CELLS);
        assert_eq!(m.get(0, 0), crate::fixed::UNKNOWN);
    }

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
