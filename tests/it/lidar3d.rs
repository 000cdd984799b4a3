//! The 3-D lidar simulator (`conegrid::sim::{world3d, lidar3d, truth3d}`): rays against
//! hand-computed hits (a ramp, a table's legs, a shelf's underside, a step's face, the
//! ceiling), determinism for a seed, the PCD and TUM files, the band's truth cell by cell
//! on a small world, what the lidar can see, and the F1 the ground estimate earns over a
//! plain band on the example worlds (mapped in-process on the CPU path).
//!
//! Kept small for CI: a 32-ring lidar of 512 columns, one cloud a second, 10 cm cells.

#![cfg(feature = "sim")]

use conegrid::cell::CellClass;
use conegrid::cloud::{CloudModel, HeightBand};
use conegrid::io::map_server::ClassGrid;
use conegrid::sim::geom::Vec2;
use conegrid::sim::lidar3d::files::{pcd_header, write_clouds};
use conegrid::sim::lidar3d::{map_clouds, simulate_clouds, Lidar3d, Mount3d};
use conegrid::sim::score::{score_grids, Score};
use conegrid::sim::truth::cell_of;
use conegrid::sim::truth3d::{observe_band, rasterize_band};
use conegrid::sim::world3d::{Surface, World3d};
use conegrid::sim::{NoiseSpec, PathSpec};
use std::path::{Path, PathBuf};

const BAND: HeightBand = HeightBand { min: 0.2, max: 2.0 };

/// A 6 m x 4 m room under a 3 m ceiling: a ramp rising 1 in 4 from x = 2 to 4 onto a
/// platform 0.5 m up (y below 1), a table, a shelf from 1.25 m, a low box.
const ROOM: &str = r#"
ceiling = 3.0
[bounds]
min = [0.0, 0.0]
max = [6.0, 4.0]
[[ramp]]
min = [2.0, -1.0]
max = [4.0, 1.0]
rise = "+x"
from = 0.0
to = 0.5
[[platform]]
min = [4.0, -1.0]
max = [7.0, 1.0]
z = 0.5
[[table]]
center = [1.0, 3.0]
size = [1.0, 0.6]
height = 0.75
top = 0.05
leg = 0.1
[[box]]
min = [4.5, 2.5]
max = [5.5, 3.5]
z = [1.25, 2.0]
[[box]]
min = [2.5, 2.5]
max = [3.0, 3.0]
z = [0.0, 0.125]
"#;

fn room() -> World3d {
    World3d::from_toml_str(ROOM, "room").unwrap()
}

fn unit(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

fn label(w: &World3d, s: Surface) -> String {
    match s {
        Surface::Solid(k) => w.solids[k].label.clone(),
        other => format!("{other:?}"),
    }
}

#[test]
fn rays_meet_what_the_algebra_says() {
    let w = room();
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    // Down a line z = 0.875 - (x - 0.5)/4 onto the ramp z = (x - 2)/4: at x = 3, z = 0.25.
    let h = w
        .cast_ray([0.5, 0.5, 0.875], unit([1.0, 0.0, -0.25]), 20.0)
        .unwrap();
    assert_eq!(h.surface, Surface::Floor);
    assert!(close(h.dist, 2.5 * 1.0625f64.sqrt()), "{h:?}");
    assert!(close(h.point[0], 3.0) && close(h.point[2], 0.25), "{h:?}");
    // Level at 0.25 m towards the platform's north face (y = 1, 0.5 m high).
    let h = w
        .cast_ray([5.0, 2.0, 0.25], [0.0, -1.0, 0.0], 20.0)
        .unwrap();
    assert_eq!((h.surface, h.dist), (Surface::Floor, 1.0));
    // Under the table top (0.7 m), along a leg's line: its south face at y = 2.7.
    let h = w.cast_ray([0.55, 1.0, 0.3], [0.0, 1.0, 0.0], 20.0).unwrap();
    assert_eq!(label(&w, h.surface), "table 1 leg 1");
    assert!(close(h.dist, 1.7), "{h:?}");
    // Between the legs: under the table to the north wall.
    let h = w.cast_ray([1.0, 1.0, 0.3], [0.0, 1.0, 0.0], 20.0).unwrap();
    assert_eq!(
        (label(&w, h.surface), h.dist),
        ("bounds wall 3".into(), 3.0)
    );
    // Into the top slab's edge at 0.72 m.
    let h = w.cast_ray([1.0, 1.0, 0.72], [0.0, 1.0, 0.0], 20.0).unwrap();
    assert_eq!(label(&w, h.surface), "table 1 top");
    assert!(close(h.dist, 1.7), "{h:?}");
    // Straight up under the shelf: its underside at 1.25 m.
    let h = w.cast_ray([5.0, 3.0, 0.5], [0.0, 0.0, 1.0], 20.0).unwrap();
    assert_eq!((label(&w, h.surface), h.dist), ("box 1".into(), 0.75));
    // Rising at 45° from under its west edge: the underside at x = 4.75.
    let h = w
        .cast_ray([4.5, 3.0, 1.0], unit([1.0, 0.0, 1.0]), 20.0)
        .unwrap();
    assert_eq!(label(&w, h.surface), "box 1");
    assert!(close(h.point[0], 4.75) && close(h.point[2], 1.25), "{h:?}");
    // Level at 1 m: under the shelf to the east wall.
    let h = w.cast_ray([3.0, 3.0, 1.0], [1.0, 0.0, 0.0], 20.0).unwrap();
    assert_eq!(
        (label(&w, h.surface), h.dist),
        ("bounds wall 2".into(), 3.0)
    );
    // Down onto the low box's top, and up to the ceiling.
    let h = w
        .cast_ray([2.75, 2.75, 1.0], [0.0, 0.0, -1.0], 20.0)
        .unwrap();
    assert_eq!((label(&w, h.surface), h.dist), ("box 2".into(), 0.875));
    let h = w.cast_ray([2.0, 2.0, 1.0], [0.0, 0.0, 1.0], 20.0).unwrap();
    assert_eq!((h.surface, h.dist), (Surface::Ceiling, 2.0));
    // Nothing within the range.
    assert_eq!(w.cast_ray([2.0, 2.0, 1.0], [0.0, 0.0, 1.0], 1.5), None);
    // The caster gives the same answers.
    let c = w.caster([0.55, 1.0, 0.3]);
    assert_eq!(
        c.cast([0.0, 1.0, 0.0], 20.0),
        w.cast_ray([0.55, 1.0, 0.3], [0.0, 1.0, 0.0], 20.0)
    );
}

fn small_lidar() -> Lidar3d {
    Lidar3d::even("test-32", 32, -45.0, 45.0, 512, 50.0)
}

fn waypoints(points: &[[f64; 2]]) -> PathSpec {
    PathSpec::waypoints(points.iter().map(|p| Vec2::new(p[0], p[1])).collect())
}

#[test]
fn a_seed_gives_the_same_clouds_and_another_seed_other_noise() {
    let w = room();
    let lidar = Lidar3d::even("tiny", 8, -30.0, 30.0, 64, 20.0)
        .with_noise(&NoiseSpec::parse("gauss=0.02,dropout=0.05,outlier=0.01").unwrap())
        .unwrap();
    let mut path = PathSpec::wander();
    path.max_scans = Some(6);
    let mount = Mount3d::default();
    let a = simulate_clouds(&w, &lidar, &mount, &path, 7).unwrap();
    let b = simulate_clouds(&w, &lidar, &mount, &path, 7).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.clouds.len(), 6);
    assert!(
        a.stats.dropouts > 0 && a.stats.outliers > 0,
        "{:?}",
        a.stats
    );
    let c = simulate_clouds(&w, &lidar, &mount, &path, 8).unwrap();
    assert_ne!(a.clouds[0].points, c.clouds[0].points);
    // The same poses without noise: every point is the exact hit.
    let exact = simulate_clouds(
        &w,
        &Lidar3d::even("tiny", 8, -30.0, 30.0, 64, 20.0),
        &mount,
        &waypoints(&[[1.0, 1.5]]),
        1,
    )
    .unwrap();
    // In a closed room every beam returns, so the points are the beams in order: column
    // by column, ring by ring.
    let cloud = &exact.clouds[0];
    let l = Lidar3d::even("tiny", 8, -30.0, 30.0, 64, 20.0);
    assert_eq!(cloud.points.len(), l.beams());
    for (k, p) in cloud.points.iter().enumerate() {
        let d = unit(cloud.pose.rotate(l.direction(k % 8, k / 8)));
        let hit = w.cast_ray(cloud.pose.translation, d, 20.0).unwrap();
        let r = (p.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>()).sqrt();
        assert!((hit.dist - r).abs() < 1e-6 * r.max(1.0), "{p:?}: {hit:?}");
    }
}

#[test]
fn on_the_ramp_the_sensor_rides_at_its_height_and_tilts() {
    let w = room();
    let lidar = Lidar3d::even("tiny", 4, -10.0, 10.0, 16, 20.0);
    let log = simulate_clouds(
        &w,
        &lidar,
        &Mount3d::at_height(0.5),
        &waypoints(&[[3.0, 0.5], [3.5, 0.5]]),
        1,
    )
    .unwrap();
    let pose = log.clouds[0].pose;
    // On the ramp at x = 3 the floor is 0.25 m up and rises 1 in 4 along +x: the sensor
    // is 0.5 m up the tilted base's z axis.
    let n = 1.0625f64.sqrt();
    let want = [3.0 - 0.5 * 0.25 / n, 0.5, 0.25 + 0.5 / n];
    for (got, want) in pose.translation.iter().zip(want) {
        assert!((got - want).abs() < 1e-12, "{pose:?}");
    }
    let x = pose.rotate([1.0, 0.0, 0.0]);
    assert!((x[2] / x[0] - 0.25).abs() < 1e-12, "{x:?}");
    assert_eq!(log.bases[0].translation, [3.0, 0.5, 0.25]);
}

#[test]
fn the_pcd_and_tum_files_hold_the_clouds() {
    let w = room();
    let lidar = Lidar3d::even("tiny", 8, -30.0, 30.0, 64, 20.0);
    let mut path = waypoints(&[[1.0, 1.5], [5.0, 1.5]]);
    path.max_scans = Some(3);
    let log = simulate_clouds(&w, &lidar, &Mount3d::default(), &path, 1).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let files = write_clouds(&out, &log).unwrap();
    assert_eq!(files.poses, out.join("poses.tum"));
    for (k, cloud) in log.clouds.iter().enumerate() {
        let path = out.join("clouds").join(format!("{k:06}.pcd"));
        assert_eq!(files.pcd[k], path);
        let bytes = std::fs::read(&path).unwrap();
        let header = pcd_header(cloud.points.len());
        assert!(bytes.starts_with(header.as_bytes()));
        let text = String::from_utf8_lossy(&bytes[..header.len()]).into_owned();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[1], "VERSION 0.7");
        assert_eq!(lines[2], "FIELDS x y z");
        assert_eq!(lines[6], format!("WIDTH {}", cloud.points.len()));
        assert_eq!(lines[9], format!("POINTS {}", cloud.points.len()));
        assert_eq!(lines[10], "DATA binary");
        assert_eq!(bytes.len(), header.len() + 12 * cloud.points.len());
        let body = &bytes[header.len()..];
        for (i, p) in cloud.points.iter().enumerate() {
            for (a, v) in p.iter().enumerate() {
                let at = 12 * i + 4 * a;
                let read = f32::from_le_bytes(body[at..at + 4].try_into().unwrap());
                assert_eq!(read.to_bits(), v.to_bits());
            }
        }
    }
    let tum = std::fs::read_to_string(&files.poses).unwrap();
    let rows: Vec<Vec<f64>> = tum
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), log.clouds.len());
    for (row, cloud) in rows.iter().zip(&log.clouds) {
        assert_eq!(row.len(), 8);
        assert!((row[0] - cloud.time.unwrap()).abs() < 1e-6);
        let want = cloud.pose.translation.iter().chain(&cloud.pose.rotation);
        for (got, want) in row[1..].iter().zip(want) {
            assert!((got - want).abs() < 1e-9, "{row:?} {:?}", cloud.pose);
        }
    }
    assert!(tum.contains("# conegrid simulate: world \"room\""), "{tum}");
    // A clouds folder with files this run would not overwrite is refused.
    std::fs::write(out.join("clouds").join("999999.pcd"), b"x").unwrap();
    let e = write_clouds(&out, &log).unwrap_err().to_string();
    assert!(e.contains("999999.pcd") && e.contains("clouds"), "{e}");
}

/// The classes of `g` as rows of `#` (occupied) and `.` (free), top row first.
fn picture(g: &ClassGrid) -> Vec<String> {
    (0..g.height)
        .rev()
        .map(|j| {
            (0..g.width)
                .map(|i| match g.get(i, j) {
                    CellClass::Occupied => '#',
                    CellClass::Free => '.',
                    CellClass::Unknown => '?',
                })
                .collect()
        })
        .collect()
}

#[test]
fn the_band_truth_cell_by_cell() {
    // 3 m x 2 m at 25 cm cells, no walls. A ramp (y below 1) rises 0.2 per metre to a
    // platform 0.3 m up at x = 1.5; their north edge at y = 1 is a drop-off.
    let w = World3d::from_toml_str(
        r#"
ceiling = 2.5
[bounds]
min = [0.0, 0.0]
max = [3.0, 2.0]
walls = false
[[ramp]]
min = [0.0, -1.0]
max = [1.5, 1.0]
rise = "+x"
from = 0.0
to = 0.3
[[platform]]
min = [1.5, -1.0]
max = [3.5, 1.0]
z = 0.3
[[segment]]   # a wall at y = 1.875, cells 0 to 2 of row 7
from = [0.1, 1.875]
to = [0.6, 1.875]
[[box]]       # low: under the band, free (1, 5)
min = [0.3, 1.3]
max = [0.45, 1.45]
z = [0.0, 0.15]
[[box]]       # a crate in the band (3, 5)
min = [0.8, 1.3]
max = [0.95, 1.45]
z = [0.0, 0.5]
[[box]]       # a shelf above the band, free (5, 5)
min = [1.3, 1.3]
max = [1.45, 1.45]
z = [2.1, 2.4]
[[box]]       # a shelf from 1.2 m (7, 5)
min = [1.8, 1.3]
max = [1.95, 1.45]
z = [1.2, 1.5]
[[table]]     # cells 9 and 10 of rows 5 and 6
min = [2.3, 1.3]
max = [2.7, 1.7]
height = 0.75
leg = 0.04
[[box]]       # on the platform, 0.15 m above it: free (9, 1)
min = [2.3, 0.3]
max = [2.45, 0.45]
z = [0.3, 0.45]
[[box]]       # on the platform, 0.3 m above it (11, 1)
min = [2.8, 0.3]
max = [2.95, 0.45]
z = [0.3, 0.6]
"#,
        "cells",
    )
    .unwrap();
    let g = rasterize_band(&w, BAND, 0.25).unwrap();
    assert_eq!((g.width, g.height), (13, 9));
    assert_eq!(g.origin, (0.0, 0.0));
    let want = [
        ".............",
        "###..........",
        ".........##..",
        "...#...#.##..",
        // The drop-off: where the ramp under the cell reaches 0.2 m (x from 1 m) and the
        // platform.
        "....#########",
        ".............",
        ".............",
        "...........#.",
        ".............",
    ];
    assert_eq!(picture(&g), want);
    // A ceiling lower than the band's top above the floor is an obstacle everywhere.
    let low = World3d::from_toml_str(
        "ceiling = 1.5\n[bounds]\nmin = [0, 0]\nmax = [1, 1]\nwalls = false\n[[box]]\nmin = [0.4, 0.4]\nmax = [0.5, 0.5]\nz = [0, 0.1]\n",
        "low",
    )
    .unwrap();
    let g = rasterize_band(&low, BAND, 0.25).unwrap();
    assert!(g.cells.iter().all(|&c| c == CellClass::Occupied));
}

#[test]
fn the_lidar_sees_the_band_in_front_of_a_box_and_not_behind_it() {
    let w = World3d::from_toml_str(
        "ceiling = 3.0\n[bounds]\nmin = [0, 0]\nmax = [8, 4]\n[[box]]\nmin = [4.0, 1.5]\nmax = [4.5, 2.5]\nz = [0.0, 2.5]\n\
         [[box]]\nmin = [2.0, 0.5]\nmax = [2.5, 1.0]\nz = [0.0, 0.1]\n",
        "shadow",
    )
    .unwrap();
    let truth = rasterize_band(&w, BAND, 0.1).unwrap();
    let lidar = small_lidar();
    let log = simulate_clouds(
        &w,
        &lidar,
        &Mount3d::default(),
        &waypoints(&[[1.0, 2.0]]),
        1,
    )
    .unwrap();
    let poses: Vec<_> = log.clouds.iter().map(|c| c.pose).collect();
    let seen = observe_band(&w, &lidar, &poses, BAND, &truth);
    let at = |x: f64, y: f64| seen.get(cell_of(x, 0.1) as usize, cell_of(y, 0.1) as usize);
    assert_eq!(at(0.0, 2.0), CellClass::Occupied); // the west wall
    assert_eq!(at(4.0, 2.0), CellClass::Occupied); // the box's west face
    assert_eq!(at(4.25, 2.0), CellClass::Unknown); // its inside
    assert_eq!(at(6.0, 2.0), CellClass::Unknown); // its shadow
    assert_eq!(at(8.0, 2.0), CellClass::Unknown); // the east wall behind it
    assert_eq!(at(8.0, 0.5), CellClass::Occupied); // the east wall beside it
    assert_eq!(at(3.0, 1.0), CellClass::Free);
    // The low box is no obstacle and does not stop the band's rays that pass over it.
    assert_eq!(at(2.25, 0.75), CellClass::Free);
    assert_eq!(at(6.0, 0.5), CellClass::Free);
}

fn worlds_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("worlds")
}

/// The scores of the plain band and of the ground estimate on a world of `worlds/`,
/// driven along its path at one cloud a second.
fn scores(name: &str) -> (Score, Score) {
    let dir = worlds_dir();
    let w = World3d::load(&dir.join(format!("{name}.toml"))).unwrap();
    let mut path =
        PathSpec::from_spec(&dir.join(format!("{name}.path.toml")).to_string_lossy()).unwrap();
    path.motion.rate = 1.0;
    let lidar = small_lidar()
        .with_noise(&NoiseSpec::parse("gauss=0.01,dropout=0.01").unwrap())
        .unwrap();
    let log = simulate_clouds(&w, &lidar, &Mount3d::default(), &path, 1).unwrap();
    let res = 0.1;
    let truth = rasterize_band(&w, BAND, res).unwrap();
    let poses: Vec<_> = log.clouds.iter().map(|c| c.pose).collect();
    let seen = observe_band(&w, &lidar, &poses, BAND, &truth);
    let score = |model: CloudModel| {
        let map = map_clouds(&log.clouds, model, res).unwrap();
        score_grids(&map, &truth, Some(&seen), 1).unwrap()
    };
    let (plain, ground) = (score(CloudModel::plain(BAND)), score(CloudModel::default()));
    eprintln!(
        "{name}: {} clouds; plain F1 {:.3} (P {:.3} R {:.3}), ground F1 {:.3} (P {:.3} R {:.3})",
        log.clouds.len(),
        plain.f1,
        plain.precision,
        plain.recall,
        ground.f1,
        ground.precision,
        ground.recall
    );
    (plain, ground)
}

/// On both worlds the plain band marks the raised floor (the dock, the meeting room) and
/// the upper part of the ramp; the ground estimate does not, and loses a little recall
/// (a box on the dock cleared by rays over it, walls whose floor it cannot see). Measured
/// with this configuration: hall3d plain F1 0.855 (precision 0.900), ground 0.883
/// (1.000); office3d plain 0.842 (0.827), ground 0.890 (0.972). The bounds leave room for
/// changes elsewhere in the mapper, not for the ground estimate to stop paying off.
#[test]
fn the_ground_estimate_earns_its_keep_on_ramps_and_raised_floors() {
    for name in ["hall3d", "office3d"] {
        let (plain, ground) = scores(name);
        assert!(
            ground.f1 >= plain.f1 + 0.02,
            "{name}: ground F1 {} is not above the plain band's {}",
            ground.f1,
            plain.f1
        );
        assert!(ground.f1 >= 0.85, "{name}: ground F1 {}", ground.f1);
        assert!(
            ground.precision >= plain.precision + 0.05 && ground.precision >= 0.95,
            "{name}: ground precision {}, plain {}",
            ground.precision,
            plain.precision
        );
        assert!(plain.f1 >= 0.75, "{name}: plain F1 {}", plain.f1);
    }
}

/// `conegrid simulate --lidar3d`: the folder of clouds, the pose file and the truth, which
/// `conegrid score` reads as it reads a 2-D run's; and the hint when a 3-D world is given
/// to the planar simulator.
#[cfg(feature = "cli")]
#[test]
fn the_command_line_writes_clouds_poses_and_the_truth() {
    use std::process::Command;
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_conegrid"))
            .args(args)
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr),
        )
    };
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_string_lossy().into_owned();
    std::fs::write(dir.path().join("room.toml"), ROOM).unwrap();
    std::fs::write(
        dir.path().join("tiny.toml"),
        "rings = 8\nfov_deg = [-30, 30]\ncolumns = 64\nmax_range = 20\n",
    )
    .unwrap();
    let (room, tiny, out, truth) = (d("room.toml"), d("tiny.toml"), d("run"), d("truth"));
    let args = [
        "simulate",
        "--world",
        &room,
        "--lidar3d",
        &tiny,
        "--path",
        "wander",
        "--scans",
        "4",
        "--seed",
        "3",
        "--noise",
        "gauss=0.01",
        "--lidar-height",
        "0.6",
        "--height-band",
        "0.2,1.8",
        "--resolution",
        "0.1",
        "--truth-out",
        &truth,
        "--out",
        &out,
    ];
    let (ok, text) = run(&args);
    assert!(ok, "{text}");
    assert!(text.contains("Simulated 4 clouds of tiny"), "{text}");
    let clouds: Vec<String> = std::fs::read_dir(dir.path().join("run/clouds"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(clouds.len(), 4);
    let poses = std::fs::read_to_string(dir.path().join("run/poses.tum")).unwrap();
    assert_eq!(poses.lines().filter(|l| !l.starts_with('#')).count(), 4);
    assert!(poses.contains("mount 0.6 m up"), "{poses}");
    // The same run again overwrites the same files.
    let (ok, text) = run(&args);
    assert!(ok, "{text}");
    // `conegrid map` reads the folder and the pose file back, and its map scores against
    // the truth.
    let map = d("map");
    let clouds = d("run/clouds");
    let tum = d("run/poses.tum");
    let (ok, text) = run(&[
        "map",
        &clouds,
        "--poses",
        &tum,
        "--resolution",
        "0.1",
        "--backend",
        "cpu",
        "--quiet",
        "--out",
        &map,
    ]);
    assert!(ok && text.contains("Mapped 4 clouds"), "{text}");
    let (ok, text) = run(&[
        "score",
        &format!("{map}.yaml"),
        "--truth",
        &format!("{truth}.yaml"),
        "--json",
    ]);
    assert!(ok && text.contains("\"f1\":0."), "{text}");
    // The truth scored against itself over its seen area.
    let (ok, text) = run(&[
        "score",
        &format!("{truth}.yaml"),
        "--truth",
        &format!("{truth}.yaml"),
        "--json",
    ]);
    assert!(ok, "{text}");
    assert!(
        text.contains("\"f1\":1.0") && text.contains("truth.seen.yaml"),
        "{text}"
    );
    // A 3-D world given to the planar simulator says what to do.
    let (ok, text) = run(&["simulate", "--world", &room, "--out", &d("x.log")]);
    assert!(!ok && text.contains("--lidar3d"), "{text}");
    // Specular noise is refused, naming the flag.
    let (ok, text) = run(&[
        "simulate",
        "--world",
        &room,
        "--lidar3d",
        "vlp16",
        "--noise",
        "sonar",
        "--out",
        &d("y"),
    ]);
    assert!(
        !ok && text.contains("specular") && text.contains("--lidar3d vlp16"),
        "{text}"
    );
}

/// The shipped 3-D paths keep 0.35 m from everything the robot cannot drive through (the
/// drive world: 5 cm to 2 m above the local floor, so drop-offs too), and a wander finds
/// its way in each world.
#[test]
fn shipped_3d_paths_keep_their_clearance() {
    use conegrid::sim::path::PathKind;
    use conegrid::sim::truth3d::drive_world;
    for name in ["hall3d", "office3d"] {
        let dir = worlds_dir();
        let w = World3d::load(&dir.join(format!("{name}.toml"))).unwrap();
        let drive = drive_world(&w, 0.05).unwrap();
        let path =
            PathSpec::from_spec(&dir.join(format!("{name}.path.toml")).to_string_lossy()).unwrap();
        let PathKind::Waypoints { points, .. } = &path.kind else {
            panic!("{name}: expected waypoints")
        };
        let mut bad = Vec::new();
        for leg in points.windows(2) {
            let worst = (0..=100)
                .map(|k| leg[0] + (leg[1] - leg[0]) * (k as f64 / 100.0))
                .map(|p| (drive.clearance(p), p))
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .unwrap();
            if worst.0 < 0.35 {
                bad.push(format!(
                    "leg ({}, {}) -> ({}, {}) comes within {:.3} m at ({:.2}, {:.2})",
                    leg[0].x, leg[0].y, leg[1].x, leg[1].y, worst.0, worst.1.x, worst.1.y
                ));
            }
        }
        assert!(bad.is_empty(), "{name}:\n{}", bad.join("\n"));
        let mut wander = PathSpec::wander();
        wander.max_scans = Some(50);
        let lidar = Lidar3d::even("tiny", 2, -5.0, 5.0, 8, 10.0);
        let log = simulate_clouds(&w, &lidar, &Mount3d::default(), &wander, 5).unwrap();
        assert_eq!(log.clouds.len(), 50);
        for b in &log.bases {
            let c = drive.clearance(Vec2::new(b.translation[0], b.translation[1]));
            assert!(c >= 0.35, "{name}: the wander went to {b:?} ({c:.3} m)");
        }
    }
}
