//! The distance field and nav2 costmaps (issue 26), checked against what users already
//! trust: SciPy's exact Euclidean transform (squared distances compared exactly, on
//! random grids and real maps), nav2's inflation formula written here from nav2's
//! documentation (costs compared cell for cell), and the full transform after every
//! incremental step of real logs; and the GPU's field against the CPU's.

use conegrid::cell::{CellClass, Classify};
use conegrid::distance::incremental::TileDistance;
use conegrid::distance::{self, DistanceOptions, UnknownAs};
use conegrid::io::map_server::{self, ClassGrid};
use conegrid::io::{read_log, ReadOptions};
use conegrid::map::TILE_SIDE;
use conegrid::sensor::Robot;
use conegrid::{BackendChoice, Mapper, MapperConfig};
use std::path::{Path, PathBuf};
use std::process::Command;

const SCIPY_CHECK: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/it/support/scipy_edt.py");

fn conegrid(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_conegrid"))
        .args(args)
        .output()
        .expect("run conegrid")
}

fn xorshift(seed: u64) -> impl FnMut() -> u64 {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    }
}

/// A `h × w` `.npy` of `v`, for the SciPy side of the tests.
fn write_npy<T: npyz::AutoSerialize + Copy>(path: &Path, h: usize, w: usize, v: &[T]) {
    use npyz::WriterBuilder;
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut npy = npyz::WriteOptions::<T>::new()
        .default_dtype()
        .shape(&[h as u64, w as u64])
        .writer(f)
        .begin_nd()
        .unwrap();
    npy.extend(v.iter().copied()).unwrap();
    npy.finish().unwrap();
}

fn read_npy<T: npyz::Deserialize>(path: &Path) -> (Vec<u64>, Vec<T>) {
    let bytes = std::fs::read(path).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let shape = npy.shape().to_vec();
    (shape, npy.into_vec::<T>().unwrap())
}

/// SciPy's verdict on one field: fails (never skips) without python3 and SciPy, which
/// `.ci/run` installs.
fn assert_equals_scipy(
    name: &str,
    w: usize,
    h: usize,
    obstacles: &[u8],
    options: &DistanceOptions,
) {
    let field = distance::transform(w, h, obstacles, options).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (mask, ours) = (dir.path().join("mask.npy"), dir.path().join("ours.npy"));
    write_npy(&mask, h, w, obstacles);
    write_npy(&ours, h, w, &field.squared);
    let mut cmd = Command::new("python3");
    cmd.arg(SCIPY_CHECK)
        .arg(&mask)
        .arg(&ours)
        .arg(options.max_distance.to_string());
    if options.signed {
        cmd.arg("--signed");
    }
    let out = cmd
        .output()
        .expect("python3 (with numpy and scipy: `python3 -m pip install scipy`)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("ModuleNotFoundError"),
        "this test needs SciPy: `python3 -m pip install scipy` ({stderr})"
    );
    println!("{name} {w}x{h} {options:?}: {stdout}");
    assert!(
        out.status.success(),
        "{name}: conegrid differs from scipy: {stdout}{stderr}"
    );
}

/// Unsigned, signed, and signed with a cap of `cap` cells.
fn option_sets(cap: u32) -> [DistanceOptions; 3] {
    let signed = DistanceOptions {
        signed: true,
        ..Default::default()
    };
    [
        DistanceOptions::default(),
        signed,
        DistanceOptions {
            max_distance: cap,
            ..signed
        },
    ]
}

#[test]
fn distances_equal_scipy_on_random_grids() {
    let mut next = xorshift(26);
    for (w, h, per_mille) in [
        (1, 1, 1000),
        (1, 57, 20),
        (93, 1, 20),
        (300, 211, 2),
        (257, 513, 30),
        (640, 480, 200),
    ] {
        let obstacles: Vec<u8> = (0..w * h)
            .map(|_| (next() % 1000 < per_mille) as u8)
            .collect();
        if !obstacles.iter().any(|&o| o != 0) || obstacles.iter().all(|&o| o != 0) {
            continue;
        }
        for options in option_sets(7) {
            assert_equals_scipy("random", w, h, &obstacles, &options);
        }
    }
}

/// The Intel Research Lab map (the log is in the repository) at 5 cm.
fn intel_mapper() -> (Mapper, Vec<conegrid::scan::Scan>) {
    let mut config = MapperConfig::new(Robot::preset("lidar").unwrap());
    config.backend = BackendChoice::Cpu;
    let mapper = Mapper::new(config).unwrap();
    let log = read_log(
        Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/data/intel-corrected.log.gz"
        )),
        &[],
        &ReadOptions::default(),
    )
    .unwrap();
    (mapper, log.scans)
}

fn grid_obstacles(grid: &ClassGrid, unknown: UnknownAs) -> Vec<u8> {
    grid.cells
        .iter()
        .map(|&c| distance::is_obstacle(c, unknown) as u8)
        .collect()
}

/// The map `yaml` names, with its image inflated into `dir` when it is stored gzipped
/// (`NAME.pgm.gz` beside a YAML naming `NAME.pgm`, as the shared reference maps are).
fn ungzipped_image(yaml: &Path, dir: &Path) -> Option<PathBuf> {
    let text = std::fs::read_to_string(yaml).ok()?;
    let image = text
        .lines()
        .find_map(|l| l.strip_prefix("image:"))?
        .trim()
        .to_string();
    let beside = yaml.parent()?.join(&image);
    if beside.is_file() {
        return Some(yaml.to_path_buf());
    }
    let mut gz =
        flate2::read::GzDecoder::new(std::fs::File::open(beside.with_extension("pgm.gz")).ok()?);
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut gz, &mut bytes).ok()?;
    std::fs::write(dir.join(&image), bytes).ok()?;
    let copy = dir.join(yaml.file_name()?);
    std::fs::write(&copy, text).ok()?;
    Some(copy)
}

#[test]
fn distances_equal_scipy_on_real_maps() {
    let (mut mapper, scans) = intel_mapper();
    mapper.insert(&scans).unwrap();
    let raster = mapper.map().unwrap().to_raster();
    let classify = Classify::default();
    for unknown in [UnknownAs::Free, UnknownAs::Occupied] {
        let o = distance::obstacles_of_raster(&raster, &classify, unknown);
        for signed in [false, true] {
            let options = DistanceOptions {
                signed,
                unknown,
                ..Default::default()
            };
            assert_equals_scipy(
                "intel (mapped here)",
                raster.width,
                raster.height,
                &o,
                &options,
            );
        }
    }
}

/// The reference maps beside the repository: OctoMap's Intel and FR079 maps and the
/// TurtleBot's floor plan.
#[test]
#[ignore = "reads ../shared (outside the repository); scripts/test runs it where that folder exists"]
fn distances_equal_scipy_on_the_shared_reference_maps() {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    let tmp = tempfile::tempdir().unwrap();
    for yaml in [
        "reference-maps/intel.octomap.yaml",
        "reference-maps/fr079.octomap.yaml",
        "datasets/turtlebot4-olin-mac-ros2bag/reference_map/mac_1st_floor_9_23.yaml",
    ] {
        let path = shared.join(yaml);
        let path = ungzipped_image(&path, tmp.path())
            .unwrap_or_else(|| panic!("{} absent", path.display()));
        let grid = map_server::read_map(&path).unwrap();
        let o = grid_obstacles(&grid, UnknownAs::Free);
        assert_equals_scipy(
            yaml,
            grid.width,
            grid.height,
            &o,
            &DistanceOptions::default(),
        );
    }
}

/// nav2's inflation cost, written from its documentation ("Inflation Layer Parameters"
/// and the costmap_2d cost values): lethal 254 on obstacles, 253 within the inscribed
/// radius, `(253 − 1) · exp(−cost_scaling_factor · (distance − inscribed_radius))`
/// truncated out to the inflation radius (rounded up to whole cells), 0 beyond; unknown
/// cells 255 with `track_unknown_space` unless that cost is 253 or 254.
fn nav2_cost(
    d_cells: f64,
    res: f64,
    inscribed: f64,
    inflation: f64,
    scaling: f64,
    unknown: bool,
) -> u8 {
    let cost = if d_cells == 0.0 {
        254
    } else if d_cells > (inflation / res).ceil() {
        0
    } else if d_cells * res <= inscribed {
        253
    } else {
        (252.0 * (-scaling * (d_cells * res - inscribed)).exp()) as u8
    };
    if unknown && cost < 253 {
        255
    } else {
        cost
    }
}

#[test]
fn costs_follow_nav2s_formula_cell_for_cell() {
    // A map_server map: a cut of the Intel map with random obstacles and unknown cells.
    let (mut mapper, scans) = intel_mapper();
    mapper.insert(&scans[..300]).unwrap();
    let raster = mapper.map().unwrap().to_raster();
    let classify = Classify::default();
    let (w, h) = (raster.width.min(260), raster.height.min(230));
    let mut grid = ClassGrid::new(0.05, (-3.0, 2.0), w, h, CellClass::Free);
    let mut next = xorshift(7);
    for j in 0..h {
        for i in 0..w {
            // From the middle of the map, where it is observed.
            let (ri, rj) = (i + (raster.width - w) / 2, j + (raster.height - h) / 2);
            let mut c = classify.class(raster.cells[(raster.height - 1 - rj) * raster.width + ri]);
            if next().is_multiple_of(500) {
                c = CellClass::Occupied;
            }
            grid.set(i, j, c);
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let (_, yaml) = map_server::write_trinary(&dir.path().join("cut"), &grid).unwrap();
    let prefix = dir.path().join("out");
    let (inscribed, inflation, scaling) = (0.17, 0.6, 3.5);
    let o = conegrid(&[
        "costmap",
        yaml.to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
        "--robot-radius",
        &inscribed.to_string(),
        "--inflation-radius",
        &inflation.to_string(),
        "--cost-scaling-factor",
        &scaling.to_string(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (shape, costs) = read_npy::<u8>(&dir.path().join("out.costmap.npy"));
    assert_eq!(shape, vec![h as u64, w as u64]);
    let (_, metres) = read_npy::<f32>(&dir.path().join("out.distance.npy"));
    // Distances by brute force over the occupied cells, image order.
    let occupied: Vec<(i64, i64)> = (0..h)
        .flat_map(|row| (0..w).map(move |i| (i, row)))
        .filter(|&(i, row)| grid.get(i, h - 1 - row) == CellClass::Occupied)
        .map(|(i, row)| (i as i64, row as i64))
        .collect();
    let mut lethal = 0;
    let mut inflated = 0;
    for row in 0..h {
        for i in 0..w {
            let d2 = occupied
                .iter()
                .map(|&(x, y)| (x - i as i64).pow(2) + (y - row as i64).pow(2))
                .min()
                .unwrap();
            let d = (d2 as f64).sqrt();
            let unknown = grid.get(i, h - 1 - row) == CellClass::Unknown;
            let want = nav2_cost(d, 0.05, inscribed, inflation, scaling, unknown);
            let k = row * w + i;
            assert_eq!(costs[k], want, "cell ({i}, row {row}) at {d} cells");
            assert_eq!(
                metres[k],
                (d * 0.05) as f32,
                "distance of cell ({i}, row {row})"
            );
            lethal += (want == 254) as usize;
            inflated += (0 < want && want < 253) as usize;
        }
    }
    assert!(
        lethal > 100 && inflated > 1000,
        "the cut exercises every band: {lethal} lethal, {inflated} inflated"
    );
    // map_server reads the PGM back as nav2's 0-100 grid.
    let back = map_server::read_map(&dir.path().join("out.costmap.yaml")).unwrap();
    assert_eq!((back.width, back.height), (w, h));
}

#[test]
fn every_incremental_step_on_the_intel_log_equals_the_full_transform() {
    let (mut mapper, scans) = intel_mapper();
    let classify = Classify::default();
    let option_sets = [
        DistanceOptions {
            signed: false,
            unknown: UnknownAs::Free,
            max_distance: 12,
        },
        DistanceOptions {
            signed: true,
            unknown: UnknownAs::Occupied,
            max_distance: 40,
        },
    ];
    let mut fields: Vec<TileDistance> = option_sets
        .iter()
        .map(|o| TileDistance::new(*o, classify).unwrap())
        .collect();
    let mut recomputed = 0;
    let mut total = 0;
    for (k, scan) in scans.iter().enumerate() {
        mapper.insert_scan(scan).unwrap();
        let changed = mapper.take_changed_tiles().unwrap();
        let map = mapper.map().unwrap();
        for field in &mut fields {
            let report = field.update(map, &changed).unwrap();
            recomputed += report.recomputed;
            total += map.tile_count();
        }
        if k % 150 == 149 || k + 1 == scans.len() {
            for (field, options) in fields.iter().zip(&option_sets) {
                let full = TileDistance::full(map, *options, classify).unwrap();
                assert_eq!(field.tile_coords(), full.tile_coords());
                for c in full.tile_coords() {
                    assert!(
                        field.tile(c) == full.tile(c),
                        "tile {c:?} after scan {k} with {options:?}"
                    );
                }
            }
        }
    }
    // The incremental path did less than recomputing everything every scan.
    println!("recomputed {recomputed} tiles of {total} tile-updates");
    assert!(recomputed * 4 < total, "{recomputed} of {total}");
    // And the field of the whole map is the dense transform of its raster padded by
    // the cap, where nothing is observed.
    let map = mapper.map().unwrap();
    let raster = map.to_raster();
    let options = option_sets[0];
    let full = fields[0].to_field(conegrid::CellRect {
        x: raster.origin_cell.0,
        y: raster.origin_cell.1,
        width: raster.width as u32,
        height: raster.height as u32,
    });
    let dense = distance::transform(
        raster.width,
        raster.height,
        &distance::obstacles_of_raster(&raster, &classify, options.unknown),
        &options,
    )
    .unwrap();
    assert_eq!(full.squared, dense.squared);
    assert_eq!(raster.width % TILE_SIDE as usize, 0);
}

#[test]
fn map_writes_the_costmap_beside_the_map() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    let cm = dir.path().join("m");
    let log = concat!(env!("CARGO_MANIFEST_DIR"), "/data/intel-corrected.log.gz");
    let o = conegrid(&[
        "map",
        log,
        "--out",
        out.to_str().unwrap(),
        "--costmap-out",
        cm.to_str().unwrap(),
        "--quiet",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let grid = map_server::read_map(&dir.path().join("m.yaml")).unwrap();
    let (shape, costs) = read_npy::<u8>(&dir.path().join("m.costmap.npy"));
    assert_eq!(shape, vec![grid.height as u64, grid.width as u64]);
    // Lethal exactly where the map is occupied; unknown stays unknown (tracked) unless
    // inscribed.
    for row in 0..grid.height {
        for i in 0..grid.width {
            let class = grid.get(i, grid.height - 1 - row);
            let c = costs[row * grid.width + i];
            assert_eq!(
                class == CellClass::Occupied,
                c == 254,
                "cell ({i}, row {row})"
            );
            if class == CellClass::Unknown {
                assert!(c >= 253, "cell ({i}, row {row})");
            }
        }
    }
    for f in ["m.costmap.pgm", "m.costmap.yaml", "m.distance.npy"] {
        assert!(dir.path().join(f).is_file(), "{f}");
    }
}

#[test]
fn bad_costmap_input_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing: PathBuf = dir.path().join("nothing.yaml");
    let prefix = dir.path().join("x");
    let o = conegrid(&[
        "costmap",
        missing.to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("nothing.yaml"), "{err}");
    let grid = ClassGrid::new(0.05, (0.0, 0.0), 4, 4, CellClass::Free);
    let (_, yaml) = map_server::write_trinary(&dir.path().join("g"), &grid).unwrap();
    let o = conegrid(&[
        "costmap",
        yaml.to_str().unwrap(),
        "--out",
        prefix.to_str().unwrap(),
        "--inflation-radius=-1",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("inflation radius"), "{err}");
    assert!(!dir.path().join("x.costmap.npy").exists());
}

#[cfg(feature = "gpu")]
use crate::support::gpu as gpu_support;

/// The GPU's field is the CPU's, bit for bit: random grids of every shape, signed and
/// unsigned, capped and not, and the Intel map.
#[cfg(feature = "gpu")]
#[test]
fn gpu_distances_equal_the_cpus() {
    if !gpu_support::gpu_or_skip("gpu_distances_equal_the_cpus") {
        return;
    }
    let mut gpu = distance::gpu::GpuDistance::new().unwrap();
    println!("on {}", gpu.adapter());
    let mut next = xorshift(11);
    let mut cases: Vec<(usize, usize, Vec<u8>)> = [
        (1, 1, 500),
        (1, 300, 20),
        (257, 1, 20),
        (64, 64, 0),
        (129, 77, 1),
        (500, 331, 30),
        (96, 700, 400),
    ]
    .into_iter()
    .map(|(w, h, per_mille)| {
        (
            w,
            h,
            (0..w * h)
                .map(|_| (next() % 1000 < per_mille) as u8)
                .collect(),
        )
    })
    .collect();
    let (mut mapper, scans) = intel_mapper();
    mapper.insert(&scans).unwrap();
    let raster = mapper.map().unwrap().to_raster();
    cases.push((
        raster.width,
        raster.height,
        distance::obstacles_of_raster(&raster, &Classify::default(), UnknownAs::Free),
    ));
    for (w, h, o) in &cases {
        for options in option_sets(9) {
            let cpu = distance::transform(*w, *h, o, &options).unwrap();
            match gpu.transform(*w, *h, o, &options) {
                Ok(g) => assert!(
                    g.squared == cpu.squared,
                    "{w} x {h} {options:?}: the GPU differs"
                ),
                // llvmpipe's loop limit may refuse the largest grids, saying so; nothing
                // else may fail.
                Err(e) => {
                    let text = e.to_string();
                    assert!(
                        text.contains("cut short") && text.contains("llvmpipe"),
                        "{w} x {h}: {text}"
                    );
                    println!("{w} x {h}: {text}");
                }
            }
        }
    }
    let too_wide = gpu
        .transform(16385, 1, &vec![0; 16385], &DistanceOptions::default())
        .unwrap_err();
    assert!(too_wide.to_string().contains("up to 16384"), "{too_wide}");
}
