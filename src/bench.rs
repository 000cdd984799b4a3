//! Throughput measurement shared by `conegrid bench` and the criterion benches: timing a
//! mapping run end to end, and a synthetic dense stream that gives a GPU enough work per
//! submission; timing candidate scoring for scan matching ([`time_scoring`]) and a
//! synthetic matching workload ([`scoring_workload`]).

use crate::cloud::Cloud;
use crate::error::Result;
use crate::map::{TileMap, TILE_CELLS};
use crate::mapper::{Mapper, MapperConfig};
use crate::scan::{FanLayout, Pose2, Scan};
use crate::scoring::{Candidate, DiscretizedScans, LookupGrid};
use crate::sensor::{BeamLayout, BeamShape, NoReturn, Robot, Sensor};
use crate::transform::Transform3;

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
    /// Clouds only: points read in one pass.
    pub points: Option<u64>,
    /// Clouds only: `points / seconds`.
    pub points_per_s: Option<f64>,
    /// Host seconds of the last pass spent projecting and quantizing (clouds: transform,
    /// band, ground and quantization; with a GPU, overlapped with the batch before).
    pub quantize_seconds: f64,
    /// Median GPU kernel time of one pass, where the adapter supports timestamp queries.
    pub kernel_seconds: Option<f64>,
    /// Peak resident set of the process so far.
    pub peak_rss_bytes: Option<u64>,
    /// GPU only: batches (planned submissions) of the last pass.
    pub gpu_batches: Option<u64>,
    /// GPU only: compute dispatches per batch in the last pass.
    pub dispatches_per_batch: Option<f64>,
    /// GPU only: queue submissions per batch in the last pass.
    pub submissions_per_batch: Option<f64>,
    /// GPU only: seconds per stage of the last pass (host-timed planning, recording,
    /// waiting for the GPU, readback; the GPU's kernel time where it has timestamps),
    /// whose sum is at most that pass's time, the last of `pass_seconds`.
    pub gpu_stages: Option<crate::backend::GpuStages>,
}

/// What a benchmark maps: planar scans or 3-D clouds, each inserted as one scan.
#[derive(Clone, Copy, Debug)]
pub enum Frames<'a> {
    /// Planar scans ([`Mapper::insert`]).
    Scans(&'a [Scan]),
    /// Point clouds ([`Mapper::insert_clouds`]).
    Clouds(&'a [Cloud]),
}

impl Frames<'_> {
    fn len(&self) -> usize {
        match self {
            Frames::Scans(s) => s.len(),
            Frames::Clouds(c) => c.len(),
        }
    }

    /// Inserts frames `range` into `mapper`.
    fn insert(&self, mapper: &mut Mapper, range: std::ops::Range<usize>) -> Result<()> {
        match self {
            Frames::Scans(s) => mapper.insert(&s[range]),
            Frames::Clouds(c) => mapper.insert_clouds(&c[range]),
        }
        .map_err(|e| e.error)
    }

    fn time(&self, i: usize) -> Option<f64> {
        match self {
            Frames::Scans(s) => s[i].time,
            Frames::Clouds(c) => c[i].time,
        }
    }

    /// Points of every cloud (`None` for scans).
    fn points(&self) -> Option<u64> {
        match self {
            Frames::Scans(_) => None,
            Frames::Clouds(c) => Some(c.iter().map(|c| c.points.len() as u64).sum()),
        }
    }
}

/// Maps `scans` `repeat` times into a fresh map after one untimed warm-up pass and
/// reports the median. The mapper (and so the GPU device) is created once.
pub fn time_mapping(config: &MapperConfig, scans: &[Scan], repeat: usize) -> Result<BenchRun> {
    time_frames(config, Frames::Scans(scans), repeat, None)
}

/// [`time_mapping`] into a copy of `existing` each pass instead of an empty map: shows
/// that a pass costs the cells it touches, not the size of the map it lands in.
pub fn time_mapping_into(
    config: &MapperConfig,
    scans: &[Scan],
    repeat: usize,
    existing: Option<&TileMap>,
) -> Result<BenchRun> {
    time_frames(config, Frames::Scans(scans), repeat, existing)
}

/// [`time_mapping_into`] for scans or clouds.
pub fn time_frames(
    config: &MapperConfig,
    frames: Frames<'_>,
    repeat: usize,
    existing: Option<&TileMap>,
) -> Result<BenchRun> {
    let repeat = repeat.max(1);
    let mut mapper = Mapper::new(config.clone())?;
    let mut pass_seconds = Vec::with_capacity(repeat);
    let mut kernel = Vec::new();
    let mut last = None;
    let mut counts = None;
    let mut stages = None;
    let mut quantize_seconds = 0.0;
    for pass in 0..=repeat {
        mapper.clear()?;
        if let Some(m) = existing {
            mapper.replace_map(m.clone())?;
        }
        let started = std::time::Instant::now();
        frames.insert(&mut mapper, 0..frames.len())?;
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
        stages = mapper.take_gpu_stages();
        quantize_seconds = mapper.take_quantize_seconds();
        last = Some(*mapper.stats());
    }
    let stats = last.expect("at least one pass");
    let seconds = median(&pass_seconds);
    let points = frames.points();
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
        points,
        points_per_s: points.map(|p| p as f64 / seconds),
        quantize_seconds,
        kernel_seconds: (!kernel.is_empty()).then(|| median(&kernel)),
        peak_rss_bytes: peak_rss_bytes(),
        pass_seconds,
        gpu_batches: counts.map(|c| c.batches),
        dispatches_per_batch: counts.map(|c| c.dispatches as f64 / c.batches.max(1) as f64),
        submissions_per_batch: counts.map(|c| c.submissions as f64 / c.batches.max(1) as f64),
        gpu_stages: stages,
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
    /// Clouds only: mean points per cloud.
    pub points_per_cloud: Option<f64>,
    /// Clouds only: points per second one pass sustained.
    pub points_per_s: Option<f64>,
    /// The sensor's scan rate from the scans' timestamps (median interval), if they have
    /// timestamps.
    pub sensor_hz: Option<f64>,
    /// `scans_per_s / sensor_hz`: how many such sensors one mapper keeps up with.
    pub realtime_factor: Option<f64>,
}

/// Inserts `scans` one at a time, `repeat` passes into a fresh map after one untimed
/// warm-up pass, and reports the latency distribution over every timed scan.
pub fn time_stream(config: &MapperConfig, scans: &[Scan], repeat: usize) -> Result<StreamRun> {
    time_frame_stream(config, Frames::Scans(scans), repeat)
}

/// [`time_stream`] for scans or clouds.
pub fn time_frame_stream(
    config: &MapperConfig,
    frames: Frames<'_>,
    repeat: usize,
) -> Result<StreamRun> {
    let repeat = repeat.max(1);
    let n = frames.len();
    let mut mapper = Mapper::new(config.clone())?;
    let mut latencies = Vec::with_capacity(n * repeat);
    let mut pass_seconds = Vec::with_capacity(repeat);
    for pass in 0..=repeat {
        mapper.clear()?;
        mapper.take_changed_tiles()?;
        let pass_started = std::time::Instant::now();
        for i in 0..n {
            let started = std::time::Instant::now();
            frames.insert(&mut mapper, i..i + 1)?;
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
    let pass = median(&pass_seconds);
    let points = frames.points();
    let scans_per_s = stats.scans as f64 / pass;
    let mut intervals: Vec<f64> = (1..n)
        .filter_map(|i| Some(frames.time(i)? - frames.time(i - 1)?))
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
        points_per_cloud: points.map(|p| p as f64 / n.max(1) as f64),
        points_per_s: points.map(|p| p as f64 / pass),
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
    (Robot::new(vec![sensor]), out)
}

/// The synthetic spinning 3-D lidar of [`dense_cloud_stream`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DenseCloud {
    /// Rings (beams stacked vertically), spread evenly over the vertical field of view.
    pub rings: usize,
    /// Columns (azimuth steps) of one revolution.
    pub columns: usize,
    /// Vertical field of view, degrees, centred on the horizon (an Ouster OS0: 90).
    pub vertical_fov_deg: f64,
    /// Revolutions per second: the clouds' timestamps are `1 / hz` apart.
    pub hz: f64,
    /// Returns beyond this range (metres) are dropped, as a driver drops them.
    pub max_range: f64,
    /// Clouds in the stream.
    pub clouds: usize,
}

impl DenseCloud {
    /// An Ouster OS0-64 at 1024 × 10 Hz, 40 m: 655 k points/s.
    pub fn os0_64() -> DenseCloud {
        DenseCloud {
            rings: 64,
            columns: 1024,
            vertical_fov_deg: 90.0,
            hz: 10.0,
            max_range: 40.0,
            clouds: 20,
        }
    }
}

/// A synthetic stream of 3-D lidar clouds: the sensor `spec` 1.7 m above the floor of a
/// 50 m × 30 m hall with a 6 m ceiling and a row of 1 m square pillars, carried along
/// the hall's axis at walking speed with a slight, changing tilt. Ranges are exact
/// ray–geometry distances (floor, ceiling, walls, pillars); returns beyond the max range
/// are left out, so clouds are unorganized and a little smaller than `rings × columns`.
pub fn dense_cloud_stream(spec: &DenseCloud) -> Vec<Cloud> {
    let (hx, hy, floor, ceiling) = (25.0, 15.0, -1.7, 4.3);
    let pillars: Vec<(f64, f64)> = (-4..=4).map(|i| (i as f64 * 5.0, 6.0)).collect();
    let fov = spec.vertical_fov_deg.to_radians();
    (0..spec.clouds)
        .map(|i| {
            let t = i as f64 / spec.hz;
            let (x0, y0) = (-10.0 + 1.2 * t, -2.0);
            let tilt = 0.03 * (t * 1.3).sin();
            let yaw = 0.2 * t;
            let pose = Transform3 {
                translation: [x0, y0, 0.0],
                rotation: Transform3::quaternion_rpy(tilt, 0.5 * tilt, yaw),
            };
            let mut points = Vec::with_capacity(spec.rings * spec.columns);
            for c in 0..spec.columns {
                let az = c as f64 / spec.columns as f64 * std::f64::consts::TAU;
                for r in 0..spec.rings {
                    let el = -fov / 2.0 + fov * (r as f64 + 0.5) / spec.rings as f64;
                    let local = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
                    let d = pose.rotate(local);
                    let o = pose.translation;
                    let mut best = f64::INFINITY;
                    let mut hit = |t: f64| {
                        if t > 1e-9 && t < best {
                            best = t;
                        }
                    };
                    if d[2] < 0.0 {
                        hit((floor - o[2]) / d[2]);
                    } else if d[2] > 0.0 {
                        hit((ceiling - o[2]) / d[2]);
                    }
                    for (axis, half) in [(0, hx), (1, hy)] {
                        if d[axis] != 0.0 {
                            hit((half * d[axis].signum() - o[axis]) / d[axis]);
                        }
                    }
                    for &(px, py) in &pillars {
                        hit(box_entry(o, d, [px - 0.5, py - 0.5], [px + 0.5, py + 0.5]));
                    }
                    if best <= spec.max_range {
                        points.push([
                            (best * local[0]) as f32,
                            (best * local[1]) as f32,
                            (best * local[2]) as f32,
                        ]);
                    }
                }
            }
            Cloud {
                pose,
                band_frame: None,
                points,
                time: Some(t),
            }
        })
        .collect()
}

/// Where the ray `o + t·d` enters the vertical box over `[lo, hi]` in x and y (slab
/// test), or infinity if it misses it.
fn box_entry(o: [f64; 3], d: [f64; 3], lo: [f64; 2], hi: [f64; 2]) -> f64 {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..2 {
        if d[a] == 0.0 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return f64::INFINITY;
            }
            continue;
        }
        let (ta, tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
    }
    if t0 <= t1 && t0 > 0.0 {
        t0
    } else {
        f64::INFINITY
    }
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

/// The result of timing candidate scoring ([`Mapper::score_candidates`]) on one mapper.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ScoreRun {
    /// The backend as the mapper reports it.
    pub backend: String,
    /// The GPU adapter's name, or the CPU path's description.
    pub adapter: String,
    /// Candidates scored per call.
    pub candidates: u64,
    /// Lookups per call: the points of every candidate's rotation.
    pub lookups: u64,
    /// Median wall-clock seconds of one call (for a GPU: uploading the candidates,
    /// scoring, reading the scores back).
    pub seconds: f64,
    /// Every timed call, in order.
    pub call_seconds: Vec<f64>,
    /// `candidates / seconds`.
    pub candidates_per_s: f64,
    /// `lookups / seconds`.
    pub lookups_per_s: f64,
}

/// Scores `candidates` against `grid` `repeat` times on `mapper` after one untimed
/// call and reports the median call. The grid and scans are the same in every call, so
/// on the GPU they stay resident after the first (as when a matcher scores one scan a few
/// times against a map that has not changed); what is timed is the candidates' upload,
/// the scoring and the readback.
pub fn time_scoring(
    mapper: &mut Mapper,
    grid: &LookupGrid,
    scans: &DiscretizedScans,
    candidates: &[Candidate],
    repeat: usize,
) -> Result<ScoreRun> {
    mapper.score_candidates(grid, scans, candidates)?;
    let mut call_seconds = Vec::with_capacity(repeat.max(1));
    for _ in 0..repeat.max(1) {
        let started = std::time::Instant::now();
        mapper.score_candidates(grid, scans, candidates)?;
        call_seconds.push(started.elapsed().as_secs_f64());
    }
    let lookups: u64 = candidates
        .iter()
        .map(|c| scans.rotation(c.rotation as usize).len() as u64)
        .sum();
    let seconds = median(&call_seconds);
    Ok(ScoreRun {
        backend: mapper.backend_note().to_string(),
        adapter: mapper.adapter_name(),
        candidates: candidates.len() as u64,
        lookups,
        seconds,
        candidates_per_s: candidates.len() as f64 / seconds,
        lookups_per_s: lookups as f64 / seconds,
        call_seconds,
    })
}

/// A synthetic scan-matching workload, shaped like a correlative matcher's: a lookup
/// grid of a square room (half side 150 cells; values 65535 on the walls, falling to 0
/// 8 cells away), one scan of `points` wall points seen from the middle, discretized at
/// `rotations` angles 0.5° apart, and the candidates of a ±`window`-cell search window at
/// every rotation, listed rotation by rotation, row (`dy`) by row, `dx` ascending.
pub fn scoring_workload(
    points: usize,
    rotations: usize,
    window: i32,
) -> (LookupGrid, DiscretizedScans, Vec<Candidate>) {
    const HALF: i32 = 150;
    const SMEAR: i32 = 8;
    let side = 2 * (HALF + 50);
    let values = (0..side * side)
        .map(|i| {
            let (x, y) = (i % side - side / 2, i / side - side / 2);
            let d = (x.abs().max(y.abs()) - HALF).abs();
            (SMEAR - d).max(0) as u32 * 65535 / SMEAR as u32
        })
        .map(|v| v as u16)
        .collect();
    let grid = LookupGrid {
        origin_x: -side / 2,
        origin_y: -side / 2,
        width: side as u32,
        height: side as u32,
        values,
    };
    let mut scans = DiscretizedScans {
        offsets: vec![0],
        points: Vec::with_capacity(points * rotations),
    };
    for r in 0..rotations {
        let turn = (r as f64 - (rotations / 2) as f64) * 0.5f64.to_radians();
        for k in 0..points {
            let a = k as f64 / points as f64 * std::f64::consts::TAU;
            let reach = f64::from(HALF) / a.cos().abs().max(a.sin().abs());
            let (s, c) = (a + turn).sin_cos();
            scans
                .points
                .push([(reach * c).round() as i32, (reach * s).round() as i32]);
        }
        scans.offsets.push(scans.points.len() as u32);
    }
    let candidates = (0..rotations as u32)
        .flat_map(|rotation| {
            (-window..=window).flat_map(move |dy| {
                (-window..=window).map(move |dx| Candidate { rotation, dx, dy })
            })
        })
        .collect();
    (grid, scans, candidates)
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

    #[test]
    fn the_scoring_workload_scores_best_at_the_true_pose() {
        let (grid, scans, candidates) = scoring_workload(90, 5, 3);
        assert_eq!(candidates.len(), 5 * 7 * 7);
        crate::scoring::check_scoring_inputs(&grid, &scans, &candidates).unwrap();
        let scores = crate::cpu::score::score_candidates(&grid, &scans, &candidates);
        let best = crate::scoring::best_candidate(&candidates, &scores, 2).unwrap();
        assert_eq!(
            candidates[best],
            Candidate {
                rotation: 2,
                dx: 0,
                dy: 0
            }
        );
    }

    #[test]
    fn timing_scoring_counts_candidates_and_lookups() {
        let (grid, scans, candidates) = scoring_workload(20, 3, 1);
        let mut config = MapperConfig::new(Robot::preset("lidar").unwrap());
        config.backend = crate::BackendChoice::Cpu;
        let mut mapper = Mapper::new(config).unwrap();
        let run = time_scoring(&mut mapper, &grid, &scans, &candidates, 2).unwrap();
        assert_eq!(run.candidates, 27);
        assert_eq!(run.lookups, 27 * 20);
        assert_eq!(run.call_seconds.len(), 2);
    }
}
