//! The streaming API: scans one at a time, changed tiles, region reads, the rolling
//! window and evidence decay, each on the CPU path and the GPU path (lavapipe in CI),
//! compared bit for bit with a batch run or with an oracle built from plain map edits.

use crate::support::gpu as gpu_support;

use conegrid::backend::BackendChoice;
use conegrid::decay::{fade_cell, STEPS_PER_HALF_LIFE};
use conegrid::io::{read_log, ReadOptions};
use conegrid::map::{CellRect, TileCoord, TileMap, TILE_SIDE};
use conegrid::scan::{Pose2, Scan};
use conegrid::sensor::Robot;
use conegrid::{Cell, Decay, Mapper, MapperConfig, RollingWindow};
use gpu_support::gpu_or_skip;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

type Cells = Vec<((i32, i32), i32)>;

/// The first `n` scans of the embedded Intel log (timestamps included).
fn intel(n: usize) -> Vec<Scan> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/intel-corrected.log.gz");
    let mut log = read_log(&path, &[], &ReadOptions::default()).unwrap();
    log.scans.truncate(n);
    assert!(log.scans.iter().all(|s| s.time.is_some()));
    log.scans
}

fn config(backend: BackendChoice) -> MapperConfig {
    let mut c = MapperConfig::new(Robot::preset("lidar").unwrap());
    c.backend = backend;
    c
}

/// The backends to run: the CPU always, the GPU where an adapter is (CI: lavapipe).
fn backends(test: &str) -> Vec<BackendChoice> {
    let mut b = vec![BackendChoice::Cpu];
    if gpu_or_skip(test) {
        b.push(BackendChoice::Gpu);
    }
    b
}

fn cells(m: &mut Mapper) -> Cells {
    m.map().unwrap().observed_cells()
}

fn batch_run(config: &MapperConfig, scans: &[Scan]) -> Cells {
    let mut m = Mapper::new(config.clone()).unwrap();
    m.insert(scans).unwrap();
    cells(&mut m)
}

fn tile_contents(map: &TileMap) -> BTreeMap<TileCoord, Vec<i32>> {
    map.tiles()
        .iter()
        .filter(|t| t.is_observed())
        .map(|t| (t.coord, t.cells.clone()))
        .collect()
}

#[test]
fn one_scan_at_a_time_equals_one_batch() {
    let scans = intel(300);
    for backend in backends("one_scan_at_a_time_equals_one_batch") {
        let c = config(backend.clone());
        let batch = batch_run(&c, &scans);
        let mut m = Mapper::new(c).unwrap();
        for s in &scans {
            m.insert_scan(s).unwrap();
        }
        assert_eq!(m.stats().scans, 300);
        assert_eq!(cells(&mut m), batch, "{backend:?}");
    }
}

#[test]
fn changed_tiles_are_exactly_the_tiles_whose_cells_changed() {
    let scans = intel(120);
    let mut per_backend = Vec::new();
    for backend in backends("changed_tiles_are_exactly_the_tiles_whose_cells_changed") {
        let mut m = Mapper::new(config(backend.clone())).unwrap();
        let mut before = BTreeMap::new();
        let mut reports = Vec::new();
        let mut unchanged_updates = 0;
        for s in &scans {
            m.insert_scan(s).unwrap();
            let changed = m.take_changed_tiles().unwrap();
            let now = tile_contents(m.map().unwrap());
            let keys: BTreeSet<_> = before.keys().chain(now.keys()).copied().collect();
            let want: Vec<TileCoord> = keys
                .into_iter()
                .filter(|k| before.get(k) != now.get(k))
                .collect();
            assert_eq!(changed, want, "{backend:?}");
            unchanged_updates += usize::from(changed.is_empty());
            reports.push(changed);
            before = now;
        }
        // Taking again reports nothing new.
        assert!(m.take_changed_tiles().unwrap().is_empty());
        assert!(
            reports.iter().any(|r| r.len() > 1),
            "{backend:?}: {unchanged_updates}"
        );
        per_backend.push(reports);
    }
    for r in &per_backend[1..] {
        assert_eq!(
            r, &per_backend[0],
            "the GPU reports other tiles than the CPU"
        );
    }
}

#[test]
fn regions_and_points_read_the_map_without_copying_it() {
    let scans = intel(200);
    let mut m = Mapper::new(config(BackendChoice::Cpu)).unwrap();
    m.insert(&scans).unwrap();
    // A rectangle around the robot, straddling tiles.
    let (rx, ry) = m
        .grid()
        .cell_of(scans[150].pose.x, scans[150].pose.y)
        .unwrap();
    let rect = CellRect {
        x: rx - 77,
        y: ry - 45,
        width: 150,
        height: 90,
    };
    let region = m.read_region(rect).unwrap();
    assert_eq!((region.width, region.height), (150, 90));
    assert_eq!(region.origin_cell, (rect.x, rect.y));
    let map = m.map().unwrap().clone();
    let mut known = 0;
    for row in 0..region.height {
        for col in 0..region.width {
            let cx = rect.x + col as i32;
            let cy = rect.y + (region.height - 1 - row) as i32;
            let v = region.cells[row * region.width + col];
            assert_eq!(v, map.get(cx, cy), "cell ({cx}, {cy})");
            known += usize::from(Cell::from_raw(v) != Cell::Unknown);
        }
    }
    assert!(known > 100);
    // A point: its cell through the public world -> cell conversion.
    let grid = m.grid();
    let pose = scans[100].pose;
    let (cx, cy) = grid.cell_of(pose.x, pose.y).unwrap();
    let (x, y) = grid.cell_center(cx, cy);
    assert_eq!(grid.cell_of(x, y), Some((cx, cy)));
    assert_eq!(
        m.cell_at(pose.x, pose.y).unwrap(),
        Cell::from_raw(map.get(cx, cy))
    );
    // The robot's own cell was seen free.
    assert!(m.cell_at(pose.x, pose.y).unwrap().probability().unwrap() < 0.5);
    assert!(m.cell_at(f64::NAN, 0.0).is_err());
}

#[test]
fn a_window_larger_than_the_run_changes_nothing() {
    let scans = intel(250);
    for backend in backends("a_window_larger_than_the_run_changes_nothing") {
        let c = config(backend.clone());
        let full = batch_run(&c, &scans);
        let mut w = c.clone();
        w.window = Some(RollingWindow::new(500.0, 500.0));
        w.batch_scans = 7;
        assert_eq!(batch_run(&w, &scans), full, "{backend:?}");
    }
}

/// What a rolling window must give, from plain map edits: after each scan, keep only the
/// tiles of the window around that scan's pose.
fn window_oracle(config: &MapperConfig, window: RollingWindow, scans: &[Scan]) -> Cells {
    let mut plain = config.clone();
    plain.backend = BackendChoice::Cpu;
    plain.window = None;
    let mut m = Mapper::new(plain).unwrap();
    let tile_m = m.grid().resolution() * TILE_SIDE as f64;
    let half = |w: f64| ((w / 2.0 / tile_m).ceil() as i32).max(1);
    for s in scans {
        let (cx, cy) = m.grid().cell_of(s.pose.x, s.pose.y).unwrap();
        let (tx, ty) = (cx.div_euclid(TILE_SIDE), cy.div_euclid(TILE_SIDE));
        let (hx, hy) = (half(window.width_m), half(window.height_m));
        m.insert_scan(s).unwrap();
        let mut map = m.map().unwrap().clone();
        map.retain_tiles(|(x, y)| (x - tx).abs() <= hx && (y - ty).abs() <= hy);
        m.replace_map(map).unwrap();
    }
    cells(&mut m)
}

#[test]
fn the_rolling_window_forgets_what_leaves_it_on_every_backend_and_batching() {
    let scans = intel(400);
    let window = RollingWindow::new(8.0, 6.0);
    let oracle = window_oracle(&config(BackendChoice::Cpu), window, &scans);
    let full = batch_run(&config(BackendChoice::Cpu), &scans);
    assert!(
        oracle.len() < full.len() / 2,
        "the window forgets nothing here"
    );
    for backend in backends("the_rolling_window_forgets_what_leaves_it") {
        for batch in [1, 13, 1024] {
            let mut c = config(backend.clone());
            c.window = Some(window);
            c.batch_scans = batch;
            let mut m = Mapper::new(c).unwrap();
            m.insert(&scans).unwrap();
            let rect = m.window().unwrap();
            let got = cells(&mut m);
            assert!(got.iter().all(|((x, y), _)| rect.contains(*x, *y)));
            assert_eq!(got, oracle, "{backend:?}, batch {batch}");
        }
    }
}

/// What decay must give, from plain map edits: before each scan, fade every cell once per
/// decay step passed since the scan before.
fn decay_oracle(config: &MapperConfig, half_life: f64, scans: &[Scan]) -> Cells {
    let mut plain = config.clone();
    plain.backend = BackendChoice::Cpu;
    plain.decay = None;
    let mut m = Mapper::new(plain).unwrap();
    let prior = m.model().prior;
    let step_of = |t: f64| (t * STEPS_PER_HALF_LIFE as f64 / half_life).floor() as i64;
    let mut last = None;
    for s in scans {
        let step = step_of(s.time.unwrap());
        if let Some(l) = last.filter(|&l| step > l) {
            let mut raster = m.map().unwrap().to_raster();
            for c in raster.cells.iter_mut() {
                for _ in l..step {
                    *c = fade_cell(*c, prior);
                }
            }
            m.replace_map(TileMap::from_raster(&raster).unwrap())
                .unwrap();
        }
        last = Some(last.map_or(step, |l: i64| l.max(step)));
        m.insert_scan(s).unwrap();
    }
    cells(&mut m)
}

#[test]
fn decay_is_the_same_whatever_the_batching_and_backend() {
    let scans = intel(300);
    let half_life = 4.0;
    let oracle = decay_oracle(&config(BackendChoice::Cpu), half_life, &scans);
    assert_ne!(oracle, batch_run(&config(BackendChoice::Cpu), &scans));
    for backend in backends("decay_is_the_same_whatever_the_batching_and_backend") {
        for batch in [1, 29, 1024] {
            let mut c = config(backend.clone());
            c.decay = Some(Decay::new(half_life));
            c.batch_scans = batch;
            assert_eq!(batch_run(&c, &scans), oracle, "{backend:?}, batch {batch}");
        }
    }
}

#[test]
fn decay_halves_evidence_each_half_life() {
    let beam = |t: f64, range: Option<f32>| Scan {
        pose: Pose2::new(0.0, 0.0, 0.0),
        sensor: 0,
        layout: Some(conegrid::scan::FanLayout {
            start: 0.0,
            increment: 0.0,
        }),
        line_max_range: None,
        ranges: vec![range],
        time: Some(t),
    };
    let mut c = config(BackendChoice::Cpu);
    c.decay = Some(Decay::new(2.0));
    let mut m = Mapper::new(c).unwrap();
    m.insert_scan(&beam(10.0, Some(1.0))).unwrap();
    let hit = m.cell_at(1.0, 0.0).unwrap();
    let Cell::Known(l) = hit else {
        panic!("the hit cell is unknown")
    };
    // Two half-lives later a scan that reports nothing: only the fading acts.
    m.insert_scan(&beam(14.0, None)).unwrap();
    let Cell::Known(faded) = m.cell_at(1.0, 0.0).unwrap() else {
        panic!("fading made the cell unknown")
    };
    let want = (l.q12() as f64 / 4.0).round() as i32;
    assert!(
        (faded.q12() - want).abs() <= 16,
        "{} -> {}",
        l.q12(),
        faded.q12()
    );
    // A scan without a timestamp cannot be faded.
    let mut untimed = beam(15.0, Some(1.0));
    untimed.time = None;
    assert!(m.insert_scan(&untimed).is_err());
}

#[test]
fn the_mapper_can_move_to_another_thread() {
    fn send<T: Send>(_: &T) {}
    let m = Mapper::new(config(BackendChoice::Cpu)).unwrap();
    send(&m);
    let handle = std::thread::spawn(move || {
        let mut m = m;
        m.insert(&intel(10)).unwrap();
        m.stats().scans
    });
    assert_eq!(handle.join().unwrap(), 10);
}
