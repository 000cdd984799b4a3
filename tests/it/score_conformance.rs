//! Candidate scoring on every backend: the scores `Mapper::score_candidates` gives on the
//! CPU path and on the GPU path (`shaders/score.wgsl`) must both equal the contract of
//! `conegrid::matching` — `LookupGrid::value` summed point by point with wrapping shifts —
//! with `assert_eq!` on the raw scores: random grids (negative and extreme origins),
//! points outside the grid, shifts that wrap, empty rotations, runs of consecutive shifts
//! (the CPU twin's row-slice path), scores reaching `u32::MAX`, candidate counts past one
//! dispatch and one round, and grids that change between calls (the GPU's resident copy).
//!
//! The GPU runs wherever wgpu finds an adapter (CI: lavapipe, `WGPU_BACKEND=vulkan
//! WGPU_ADAPTER_NAME=llvmpipe`); without one the GPU legs report `skipped: no GPU
//! adapter` unless `CONEGRID_REQUIRE_GPU=1`, which turns that into a failure.

use crate::support::gpu as gpu_support;

use conegrid::backend::BackendChoice;
use conegrid::matching::{Candidate, DiscretizedScans, LookupGrid};
use conegrid::sensor::Robot;
use conegrid::{Error, Mapper, MapperConfig};
use gpu_support::gpu_or_skip;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::cell::RefCell;

fn mapper(backend: BackendChoice) -> Mapper {
    let mut config = MapperConfig::new(Robot::preset("lidar").unwrap());
    config.backend = backend;
    Mapper::new(config).unwrap_or_else(|e| panic!("mapper: {e}"))
}

/// The CPU mapper, and the GPU one where an adapter is usable.
fn mappers(test: &str) -> Vec<(&'static str, Mapper)> {
    let mut out = vec![("cpu", mapper(BackendChoice::Cpu))];
    if gpu_or_skip(test) {
        out.push(("gpu", mapper(BackendChoice::Gpu)));
    }
    out
}

/// The contract, cell by cell.
fn contract(grid: &LookupGrid, scans: &DiscretizedScans, candidates: &[Candidate]) -> Vec<u32> {
    candidates
        .iter()
        .map(|c| {
            let sum: u64 = scans
                .rotation(c.rotation as usize)
                .iter()
                .map(|&[x, y]| u64::from(grid.value(x.wrapping_add(c.dx), y.wrapping_add(c.dy))))
                .sum();
            u32::try_from(sum).expect("a score fits in u32")
        })
        .collect()
}

/// Scores on every mapper equal the contract; returns them.
fn conform(
    name: &str,
    mappers: &mut [(&'static str, Mapper)],
    slot: usize,
    grid: &LookupGrid,
    scans: &DiscretizedScans,
    candidates: &[Candidate],
) -> Vec<u32> {
    let expect = contract(grid, scans, candidates);
    for (backend, m) in mappers.iter_mut() {
        let got = m
            .score_candidates_in(slot, grid, scans, candidates)
            .unwrap_or_else(|e| panic!("{name}: {backend}: {e}"));
        assert_eq!(
            got.len(),
            expect.len(),
            "{name}: {backend}: one score per candidate"
        );
        // The first difference, not two vectors of millions.
        if let Some(i) = got.iter().zip(&expect).position(|(a, b)| a != b) {
            assert_eq!(
                (i, candidates[i], got[i]),
                (i, candidates[i], expect[i]),
                "{name}: {backend} score"
            );
        }
    }
    expect
}

/// A coordinate near `origin` (inside or just outside a grid there), or anywhere.
fn near(origin: i32) -> impl Strategy<Value = i32> {
    prop_oneof![
        4 => (-8i32..40).prop_map(move |d| origin.wrapping_add(d)),
        1 => any::<i32>(),
    ]
}

fn origin() -> impl Strategy<Value = i32> {
    prop_oneof![
        3 => -60i32..60,
        1 => (i32::MAX - 40)..=i32::MAX,
        1 => i32::MIN..(i32::MIN + 40),
    ]
}

fn shift() -> impl Strategy<Value = i32> {
    prop_oneof![
        4 => -12i32..12,
        1 => any::<i32>(),
        1 => prop_oneof![Just(i32::MAX), Just(i32::MIN), Just(i32::MAX - 3)],
    ]
}

/// A grid, scans around it and candidates (some in runs of consecutive `dx`).
fn workload() -> impl Strategy<Value = (LookupGrid, DiscretizedScans, Vec<Candidate>)> {
    (origin(), origin(), 0u32..24, 0u32..24)
        .prop_flat_map(|(ox, oy, w, h)| {
            let value = prop_oneof![3 => any::<u16>(), 1 => Just(u16::MAX), 1 => Just(0u16)];
            let values = prop::collection::vec(value, (w * h) as usize);
            let rotation = prop::collection::vec((near(ox), near(oy)), 0..40);
            let rotations = prop::collection::vec(rotation, 1..5);
            let candidate = (any::<u32>(), shift(), shift(), 1usize..20);
            let candidates = prop::collection::vec(candidate, 0..24);
            (Just((ox, oy, w, h)), values, rotations, candidates)
        })
        .prop_map(|((ox, oy, w, h), values, rotations, runs)| {
            let grid = LookupGrid {
                origin_x: ox,
                origin_y: oy,
                width: w,
                height: h,
                values,
            };
            let mut scans = DiscretizedScans {
                offsets: vec![0],
                points: Vec::new(),
            };
            for r in &rotations {
                scans.points.extend(r.iter().map(|&(x, y)| [x, y]));
                scans.offsets.push(scans.points.len() as u32);
            }
            let n = rotations.len() as u32;
            let candidates = runs
                .into_iter()
                .flat_map(|(r, dx, dy, len)| {
                    (0..len as i32).map(move |k| Candidate {
                        rotation: r % n,
                        dx: dx.wrapping_add(k),
                        dy,
                    })
                })
                .collect();
            (grid, scans, candidates)
        })
}

#[test]
fn random_workloads_score_the_contract_on_every_backend() {
    let name = "random_workloads_score_the_contract_on_every_backend";
    // One mapper per backend for every case: the GPU's resident grid and scans are
    // replaced from case to case, which is tested too.
    let mappers = RefCell::new(mappers(name));
    let mut runner = TestRunner::new(Config {
        cases: 96,
        ..Config::default()
    });
    runner
        .run(&workload(), |(grid, scans, candidates)| {
            let mut m = mappers.borrow_mut();
            // Alternate slots, so each keeps a grid of earlier cases.
            let slot = candidates.len() % 3;
            conform(name, &mut m, slot, &grid, &scans, &candidates);
            Ok(())
        })
        .unwrap();
}

/// One rotation of `points` points, all at `(x, y)`, and an empty one.
fn stacked(points: usize, x: i32, y: i32) -> DiscretizedScans {
    DiscretizedScans {
        offsets: vec![0, points as u32, points as u32],
        points: vec![[x, y]; points],
    }
}

#[test]
fn the_most_points_on_the_highest_value_score_u32_max() {
    let name = "the_most_points_on_the_highest_value_score_u32_max";
    let mut mappers = mappers(name);
    let grid = LookupGrid {
        origin_x: -3,
        origin_y: -5,
        width: 2,
        height: 1,
        values: vec![u16::MAX, 7],
    };
    let n = DiscretizedScans::MAX_POINTS_PER_ROTATION;
    let scans = stacked(n, -3, -5);
    let c = |rotation, dx| Candidate {
        rotation,
        dx,
        dy: 0,
    };
    let scores = conform(
        name,
        &mut mappers,
        0,
        &grid,
        &scans,
        &[c(0, 0), c(0, 1), c(0, 2), c(1, 0), c(0, -1)],
    );
    assert_eq!(scores, vec![u32::MAX, 7 * n as u32, 0, 0, 0]);
    // One point more is refused, with the same error on every backend.
    let too_many = stacked(n + 1, -3, -5);
    for (backend, m) in &mut mappers {
        match m.score_candidates(&grid, &too_many, &[c(0, 0)]) {
            Err(Error::Config(msg)) => assert!(msg.contains("more than 65537"), "{msg}"),
            other => panic!("{backend}: {other:?}"),
        }
    }
}

#[test]
fn inconsistent_inputs_are_errors_on_every_backend() {
    let mut mappers = mappers("inconsistent_inputs_are_errors_on_every_backend");
    let grid = LookupGrid {
        origin_x: 0,
        origin_y: 0,
        width: 2,
        height: 2,
        values: vec![1; 4],
    };
    let scans = stacked(3, 0, 0);
    let bad_grid = LookupGrid {
        values: vec![1; 3],
        ..grid.clone()
    };
    let bad_offsets = DiscretizedScans {
        offsets: vec![0, 4],
        points: vec![[0, 0]; 3],
    };
    let c = |rotation| Candidate {
        rotation,
        dx: 0,
        dy: 0,
    };
    for (backend, m) in &mut mappers {
        let cases: [(&str, Result<Vec<u32>, Error>); 4] = [
            (
                "3 values for 2 x 2",
                m.score_candidates(&bad_grid, &scans, &[c(0)]),
            ),
            (
                "0..4 of 3",
                m.score_candidates(&grid, &bad_offsets, &[c(0)]),
            ),
            (
                "candidate 1: rotation 2 of 2",
                m.score_candidates(&grid, &scans, &[c(0), c(2)]),
            ),
            ("slot 16", m.score_candidates_in(16, &grid, &scans, &[c(0)])),
        ];
        for (want, got) in cases {
            match got {
                Err(Error::Config(msg)) => assert!(msg.contains(want), "{backend}: {msg}"),
                other => panic!("{backend}: expected {want:?}, got {other:?}"),
            }
        }
        assert_eq!(
            m.score_candidates(&grid, &scans, &[]).unwrap(),
            Vec::<u32>::new()
        );
    }
}

#[test]
fn grids_and_scans_that_change_between_calls_are_scored_as_given() {
    let name = "grids_and_scans_that_change_between_calls_are_scored_as_given";
    let mut mappers = mappers(name);
    let (w, h) = (61u32, 47u32);
    let mut grid = LookupGrid {
        origin_x: -30,
        origin_y: -20,
        width: w,
        height: h,
        values: (0..w * h).map(|i| (i * 37 % 1000) as u16).collect(),
    };
    let mut scans = DiscretizedScans {
        offsets: vec![0, 40, 90],
        points: (0..90).map(|i| [i % 50 - 25, i / 3 - 15]).collect(),
    };
    let candidates: Vec<Candidate> = (0..2 * 11 * 11)
        .map(|i| Candidate {
            rotation: i / 121,
            dx: (i % 11) as i32 - 5,
            dy: ((i / 11) % 11) as i32 - 5,
        })
        .collect();
    conform(name, &mut mappers, 0, &grid, &scans, &candidates);
    // The map changes where a scan landed: a few rows, then one cell of the last row.
    for row in 10..14 {
        for col in 20..30 {
            grid.values[(row * w + col) as usize] = u16::MAX;
        }
    }
    conform(name, &mut mappers, 0, &grid, &scans, &candidates);
    *grid.values.last_mut().unwrap() = 9;
    conform(name, &mut mappers, 0, &grid, &scans, &candidates);
    // A coarser level in another slot, then back to the first slot unchanged.
    let coarse = LookupGrid {
        values: grid.values.iter().map(|v| v / 2).collect(),
        ..grid.clone()
    };
    conform(name, &mut mappers, 1, &coarse, &scans, &candidates);
    conform(name, &mut mappers, 0, &grid, &scans, &candidates);
    // The next scan: new points, same candidates; then a moved, resized grid.
    scans.points.iter_mut().for_each(|p| p[0] += 1);
    conform(name, &mut mappers, 0, &grid, &scans, &candidates);
    let moved = LookupGrid {
        origin_x: -31,
        width: w - 1,
        values: grid.values[..((w - 1) * h) as usize].to_vec(),
        ..grid.clone()
    };
    conform(name, &mut mappers, 0, &moved, &scans, &candidates);
}

#[test]
fn candidates_past_one_dispatch_and_one_round_are_all_scored() {
    let name = "candidates_past_one_dispatch_and_one_round_are_all_scored";
    let mut mappers = mappers(name);
    let grid = LookupGrid {
        origin_x: -1000,
        origin_y: -3,
        width: 2000,
        height: 7,
        values: (0..14_000).map(|i| (i % 65_536) as u16).collect(),
    };
    let scans = DiscretizedScans {
        offsets: vec![0, 2, 2],
        points: vec![[0, 0], [5, 1]],
    };
    // More than 64 × 65535 candidates (one dispatch at the default limits) and more
    // than 2^22 (one round): rows of 2,000 shifts, every tenth candidate on the empty
    // rotation.
    let n = (1usize << 22) + 1000;
    let candidates: Vec<Candidate> = (0..n)
        .map(|i| Candidate {
            rotation: u32::from(i % 10 == 9),
            dx: (i % 2000) as i32 - 1000,
            dy: ((i / 2000) % 9) as i32 - 4,
        })
        .collect();
    let scores = conform(name, &mut mappers, 0, &grid, &scans, &candidates);
    assert!(scores[n - 1000..].iter().any(|&s| s > 0));
}
