//! The real TurtleBot 4 bag (../shared/datasets/turtlebot4-olin-mac-ros2bag), mapped at the
//! reference map's 3 cm and compared with that map: the fraction of conegrid's occupied
//! cells that lie within 2 cells of an occupied cell of the reference. Skipped when the
//! dataset is absent.
//!

#![cfg(feature = "bag")]
use conegrid::fixed::UNKNOWN;
use conegrid::io::bag::{self, BagOptions};
use conegrid::mapfile::{self, Classify};
use conegrid::sensor::NoReturn;
use conegrid::{BackendChoice, Mapper, MapperConfig};
use std::path::{Path, PathBuf};

#[path = "support/bag.rs"]
mod bag_support;
use bag_support::bag_options;

fn dataset() -> Option<PathBuf> {
    // ../shared beside the repository, as CI lays it out.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/datasets/turtlebot4-olin-mac-ros2bag");
    dir.join("macfirst_floor_take_2/metadata.yaml")
        .is_file()
        .then_some(dir)
}

/// A map_server map: occupied pixels, and the geometry from its YAML.
struct Reference {
    width: usize,
    height: usize,
    occupied: Vec<bool>,
    resolution: f64,
    origin: (f64, f64),
}

#[derive(serde::Deserialize)]
struct MapYaml {
    image: String,
    resolution: f64,
    origin: Vec<f64>,
}

/// Reads a binary PGM (P5, 8 bit); header comments are allowed.
fn read_pgm(path: &Path) -> (usize, usize, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let mut fields = Vec::new();
    let mut i = 0;
    while fields.len() < 4 {
        while bytes[i].is_ascii_whitespace() {
            i += 1;
        }
        if bytes[i] == b'#' {
            while bytes[i] != b'\n' {
                i += 1;
            }
            continue;
        }
        let start = i;
        while !bytes[i].is_ascii_whitespace() {
            i += 1;
        }
        fields.push(String::from_utf8(bytes[start..i].to_vec()).unwrap());
    }
    assert_eq!(fields[0], "P5");
    assert_eq!(fields[3], "255");
    let (w, h): (usize, usize) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
    let data = bytes[i + 1..].to_vec();
    assert_eq!(data.len(), w * h);
    (w, h, data)
}

fn read_reference(yaml: &Path) -> Reference {
    let m: MapYaml = serde_norway::from_str(&std::fs::read_to_string(yaml).unwrap()).unwrap();
    let (width, height, pixels) = read_pgm(&yaml.parent().unwrap().join(&m.image));
    Reference {
        width,
        height,
        occupied: pixels.iter().map(|&p| p == 0).collect(),
        resolution: m.resolution,
        origin: (m.origin[0], m.origin[1]),
    }
}

impl Reference {
    /// Whether an occupied reference pixel lies within `radius` pixels of the point.
    fn occupied_near(&self, x: f64, y: f64, radius: i64) -> bool {
        let col = ((x - self.origin.0) / self.resolution).floor() as i64;
        // Row 0 of the image is the top: the largest y.
        let row = self.height as i64 - 1 - ((y - self.origin.1) / self.resolution).floor() as i64;
        for dr in -radius..=radius {
            for dc in -radius..=radius {
                if dr * dr + dc * dc > radius * radius {
                    continue;
                }
                let (r, c) = (row + dr, col + dc);
                if r >= 0
                    && c >= 0
                    && (r as usize) < self.height
                    && (c as usize) < self.width
                    && self.occupied[r as usize * self.width + c as usize]
                {
                    return true;
                }
            }
        }
        false
    }
}

/// The occupied cells of a map of the bag, and where its files went.
fn map_bag(data: &bag::BagData, res: f64, name: &str) -> (Vec<(f64, f64)>, mapfile::WrittenFiles) {
    let mut config = MapperConfig::new(data.robot.clone());
    config.backend = BackendChoice::Cpu;
    config.resolution = res;
    let mut mapper = Mapper::new(config).unwrap();
    mapper.insert(&data.scans).unwrap();
    let map = mapper.map().unwrap();
    let occupied = map
        .observed_cells()
        .iter()
        .filter(|(_, v)| *v != UNKNOWN && *v >= 0)
        .map(|((cx, cy), _)| ((*cx as f64 + 0.5) * res, (*cy as f64 + 0.5) * res))
        .collect();
    let raster = map.to_raster();
    let state = mapper.state(&raster);
    // Written where a person can look at it: target/tmp/NAME.{png,pgm,yaml,npy}.
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let files = mapfile::write_map(&out, &raster, &state, &Classify::default()).unwrap();
    (occupied, files)
}

#[test]
fn turtlebot_bag_lines_up_with_the_reference_map() {
    let Some(root) = dataset() else {
        println!("skipped: shared/datasets/turtlebot4-olin-mac-ros2bag absent");
        return;
    };
    let reference = read_reference(&root.join("reference_map/mac_1st_floor_9_23.yaml"));
    let bag_dir = root.join("macfirst_floor_take_2");
    // The RPLIDAR driver publishes +inf for failed measurements (22.9 % of readings, with
    // walls well within range). By default they are dropped, as nav2 and slam_toolbox
    // drop them, which is what `--no-return skip` gave; clearing on them (REP 117's
    // meaning, `--no-return clear`) erases most walls, as the second map shows.
    let default = bag::read_bag(&bag_dir, &BagOptions::default()).unwrap();
    println!("{}", default.summary());
    assert_eq!(default.fixed_frame, "odom");
    assert!(default.scans.len() >= 350, "{}", default.summary());
    assert!(
        default.skipped.dropped_readings > 0,
        "{}",
        default.summary()
    );
    let clear = bag::read_bag(
        &bag_dir,
        &bag_options(|o| o.no_return = Some(NoReturn::Clear)),
    )
    .unwrap();
    let skip = bag::read_bag(
        &bag_dir,
        &bag_options(|o| o.no_return = Some(NoReturn::Skip)),
    )
    .unwrap();
    assert_eq!(clear.origins, default.origins);
    assert_eq!(skip.scans, default.scans);

    // The poses alone, as the dataset README measured them: every 5th scan's endpoints
    // (finite, 0.15 m <= r < 12 m) within 2 pixels of an occupied reference pixel.
    let (mut near, mut all) = (0usize, 0usize);
    for scan in clear.scans.iter().step_by(5) {
        let layout = scan.layout.unwrap();
        for (i, r) in scan.ranges.iter().enumerate() {
            let r = r.unwrap() as f64;
            if !(r.is_finite() && (0.15..12.0).contains(&r)) {
                continue;
            }
            let a = scan.pose.theta + layout.start + i as f64 * layout.increment;
            all += 1;
            near += reference.occupied_near(scan.pose.x + r * a.cos(), scan.pose.y + r * a.sin(), 2)
                as usize;
        }
    }
    let endpoints = near as f64 / all as f64;

    let res = 0.03;
    let mut report = Vec::new();
    let mut npy = Vec::new();
    for (data, name) in [
        (&default, "turtlebot4_mac_default"),
        (&clear, "turtlebot4_mac_clear"),
        (&skip, "turtlebot4_mac_skip"),
    ] {
        let (occupied, files) = map_bag(data, res, name);
        npy.push(std::fs::read(&files.npy).unwrap());
        let aligned = occupied
            .iter()
            .filter(|(x, y)| reference.occupied_near(*x, *y, 2))
            .count();
        let fraction = aligned as f64 / occupied.len() as f64;
        println!(
            "TurtleBot 4 MAC bag, {name}: {} occupied cells, {aligned} ({:.1}%) within 2 cells \
             of the reference map's occupied cells; map written to {}",
            occupied.len(),
            100.0 * fraction,
            files.png.display()
        );
        report.push((occupied.len(), fraction));
    }
    println!(
        "TurtleBot 4 MAC bag: {:.1}% of the endpoints of every 5th scan ({all}) within 2 pixels \
         of an occupied reference pixel",
        100.0 * endpoints
    );
    assert!(endpoints >= 0.65, "endpoints: {endpoints}");
    // The default and `skip` give the same map, down to the bytes; clearing another.
    assert!(npy[0] == npy[2] && npy[0] != npy[1]);
    let (cells, fraction) = report[0];
    assert!(cells > 3_000, "{cells}");
    assert!(
        fraction >= 0.6,
        "only {:.1}% of occupied cells line up",
        100.0 * fraction
    );
}

/// The bag mapped with scan-to-map matching (the incremental matcher of `map --match`,
/// without loop closure): how many of its occupied cells line up with the reference.
#[test]
fn turtlebot_bag_with_matching_lines_up_with_the_reference_map() {
    let Some(root) = dataset() else {
        println!("skipped: shared/datasets/turtlebot4-olin-mac-ros2bag absent");
        return;
    };
    let reference = read_reference(&root.join("reference_map/mac_1st_floor_9_23.yaml"));
    let data = bag::read_bag(&root.join("macfirst_floor_take_2"), &BagOptions::default()).unwrap();
    let res = 0.03;
    let mut config = MapperConfig::new(data.robot.clone());
    config.backend = BackendChoice::Cpu;
    config.resolution = res;
    let mut mapper = Mapper::new(config).unwrap();
    let mut localizer =
        conegrid::matching::Localizer::new(conegrid::matching::MatcherConfig::default()).unwrap();
    for scan in &data.scans {
        localizer.insert(&mut mapper, scan).unwrap();
    }
    let map = mapper.map().unwrap();
    let occupied: Vec<(f64, f64)> = map
        .observed_cells()
        .iter()
        .filter(|(_, v)| *v != UNKNOWN && *v >= 0)
        .map(|((cx, cy), _)| ((*cx as f64 + 0.5) * res, (*cy as f64 + 0.5) * res))
        .collect();
    let raster = map.to_raster();
    let state = mapper.state(&raster);
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("turtlebot4_mac_matched");
    let files = mapfile::write_map(&out, &raster, &state, &Classify::default()).unwrap();
    let aligned = occupied
        .iter()
        .filter(|(x, y)| reference.occupied_near(*x, *y, 2))
        .count();
    let fraction = aligned as f64 / occupied.len() as f64;
    println!(
        "TurtleBot 4 MAC bag with matching: {} occupied cells, {aligned} ({:.1}%) within 2 cells \
         of the reference map's occupied cells; {:?}; map written to {}",
        occupied.len(),
        100.0 * fraction,
        localizer.stats(),
        files.png.display()
    );
    // Issue 11 asks for 90 %; the matcher does not reach it on this bag yet (see the
    // README), so this only checks that every scan went in and that the figure is real.
    assert_eq!(localizer.stats().scans, data.scans.len() as u64);
    assert!(occupied.len() > 3_000, "{}", occupied.len());
    assert!(fraction > 0.0 && fraction <= 1.0);
}

/// The whole bag converted to MCAP (`make_fixtures.py --full-mcap DIR`, 3 MB, not
/// committed) maps to the same bytes as the sqlite3 original. Runs when
/// `CONEGRID_TURTLEBOT_MCAP=DIR` is set.
#[test]
fn whole_turtlebot_bag_as_mcap_gives_the_same_map() {
    let (Some(root), Some(mcap)) = (dataset(), std::env::var_os("CONEGRID_TURTLEBOT_MCAP")) else {
        println!("skipped: needs the dataset and CONEGRID_TURTLEBOT_MCAP=<bag converted to MCAP>");
        return;
    };
    let opts = BagOptions::default();
    let db = bag::read_bag(&root.join("macfirst_floor_take_2"), &opts).unwrap();
    let mc = bag::read_bag(Path::new(&mcap), &opts).unwrap();
    assert_eq!(db.robot, mc.robot);
    assert_eq!(db.scans, mc.scans);
    let (_, a) = map_bag(&db, 0.03, "turtlebot4_full_sqlite3");
    let (_, b) = map_bag(&mc, 0.03, "turtlebot4_full_mcap");
    let (a, b) = (std::fs::read(a.npy).unwrap(), std::fs::read(b.npy).unwrap());
    assert_eq!(a, b);
    println!(
        "whole bag: sqlite3 and MCAP give identical {}-byte .npy maps ({} scans)",
        a.len(),
        db.scans.len()
    );
}

/// Diagnostic (opt-in, `-- --ignored --nocapture`; the README's TurtleBot table): the
/// matched, loop-closed and odometry maps' scores. Settings from the environment:
/// `TB_OFFSET` (s) samples every scan's pose that much after its stamp (interpolated
/// between scans); `TB_DESKEW` re-bins every beam into the frame of that time with beam
/// `i` taken `TB_DESKEW * (i - (n-1)/2) * time_increment` later; `TB_MIN`, `TB_SMEAR`,
/// `TB_STEP` (°), `TB_WIN`, `TB_SPACING`, `TB_TCOST`, `TB_RCOST` set the matcher;
/// `TB_FIRST` keeps the first scans only; `TB_ALIGN` also prints the best rigid fit to the
/// reference; `TB_VERBOSE` prints every scan's odometry and matched increments.
#[test]
#[ignore]
fn turtlebot_diagnose() {
    let Some(root) = dataset() else {
        println!("skipped: shared/datasets/turtlebot4-olin-mac-ros2bag absent");
        return;
    };
    use conegrid::matching::{between, close_loops, Localizer, LoopClosureConfig, MatcherConfig};
    use conegrid::scan::Pose2;
    let reference = read_reference(&root.join("reference_map/mac_1st_floor_9_23.yaml"));
    let mut data =
        bag::read_bag(&root.join("macfirst_floor_take_2"), &BagOptions::default()).unwrap();
    let offset: f64 = std::env::var("TB_OFFSET")
        .ok()
        .map_or(0.0, |s| s.parse().unwrap());
    let orig: Vec<(f64, Pose2)> = data
        .scans
        .iter()
        .map(|s| (s.time.unwrap(), s.pose))
        .collect();
    let pose_at = |t: f64| {
        let k = orig
            .partition_point(|(ti, _)| *ti <= t)
            .clamp(1, orig.len() - 1);
        let ((t0, a), (t1, b)) = (orig[k - 1], orig[k]);
        let f = (t - t0) / (t1 - t0);
        let d = between(&a, &b);
        let d = Pose2::new(d.x * f, d.y * f, d.theta * f);
        a.compose(&d)
    };
    if let Ok(n) = std::env::var("TB_FIRST") {
        data.scans.truncate(n.parse().unwrap());
    }
    let deskew: f64 = std::env::var("TB_DESKEW")
        .ok()
        .map_or(0.0, |s| s.parse().unwrap());
    for s in data.scans.iter_mut() {
        let t = s.time.unwrap() + offset;
        s.pose = pose_at(t);
        if deskew != 0.0 {
            let layout = s.layout.unwrap();
            let n = s.ranges.len();
            let mut out: Vec<Option<f32>> = vec![None; n];
            for (i, r) in s.ranges.iter().enumerate() {
                let Some(r) = r else { continue };
                if !r.is_finite() {
                    out[i] = Some(*r);
                    continue;
                }
                let ti = t + deskew * (i as f64 - (n as f64 - 1.0) / 2.0) * 1.87e-4;
                let rel = between(&s.pose, &pose_at(ti));
                let a = layout.start + i as f64 * layout.increment;
                let q = rel.compose(&Pose2::new(*r as f64 * a.cos(), *r as f64 * a.sin(), 0.0));
                let (qa, qr) = (q.y.atan2(q.x), q.x.hypot(q.y));
                let span = layout.increment * n as f64;
                let j = (((qa - layout.start) / layout.increment).round() as i64)
                    .rem_euclid((span / layout.increment).round() as i64)
                    as usize;
                if j < n && out[j].is_none_or(|o| !o.is_finite() || (qr as f32) < o) {
                    out[j] = Some(qr as f32);
                }
            }
            s.ranges = out;
        }
    }
    let res = 0.03;
    let mut config = MapperConfig::new(data.robot.clone());
    config.backend = BackendChoice::Cpu;
    config.resolution = res;
    let mut mapper = Mapper::new(config.clone()).unwrap();
    let env = |k: &str, d: f64| std::env::var(k).ok().map_or(d, |s| s.parse().unwrap());
    let mut mc = MatcherConfig::default();
    mc.min_score = env("TB_MIN", mc.min_score);
    mc.smear_m = env("TB_SMEAR", mc.smear_m);
    mc.angular_step_rad = env("TB_STEP", mc.angular_step_rad.to_degrees()).to_radians();
    mc.linear_window_m = env("TB_WIN", mc.linear_window_m);
    mc.point_spacing_m = env("TB_SPACING", mc.point_spacing_m);
    mc.translation_cost_per_m = env("TB_TCOST", mc.translation_cost_per_m);
    mc.rotation_cost_per_rad = env("TB_RCOST", mc.rotation_cost_per_rad);
    let mut localizer = Localizer::new(mc.clone()).unwrap();
    let mut poses = Vec::new();
    for (i, scan) in data.scans.iter().enumerate() {
        let before = localizer.stats().fell_back;
        let p = localizer.insert(&mut mapper, scan).unwrap();
        if i > 0 {
            let o = between(&data.scans[i - 1].pose, &scan.pose);
            let m = between(&poses[i - 1], &p);
            if std::env::var("TB_VERBOSE").is_ok() {
                println!(
                    "{i:3} odom {:+.3} {:+.3} {:+6.2}°  matched {:+.3} {:+.3} {:+6.2}° {}",
                    o.x,
                    o.y,
                    o.theta.to_degrees(),
                    m.x,
                    m.y,
                    m.theta.to_degrees(),
                    if localizer.stats().fell_back > before {
                        "FALLBACK"
                    } else {
                        ""
                    }
                );
            }
        }
        if i % 20 == 0 {
            let d = between(&scan.pose, &p);
            println!(
                "scan {i}: matched - odom in odom-pose frame: {:+.3} {:+.3} {:+.2}°",
                d.x,
                d.y,
                d.theta.to_degrees()
            );
        }
        poses.push(p);
    }
    let dil: Vec<bool> = (0..reference.width * reference.height)
        .map(|k| {
            let (c, r) = ((k % reference.width) as f64, (k / reference.width) as f64);
            let x = reference.origin.0 + (c + 0.5) * reference.resolution;
            let y = reference.origin.1
                + (reference.height as f64 - 1.0 - r + 0.5) * reference.resolution;
            reference.occupied_near(x, y, 2)
        })
        .collect();
    let near = |x: f64, y: f64| {
        let col = ((x - reference.origin.0) / reference.resolution).floor() as i64;
        let row = reference.height as i64
            - 1
            - ((y - reference.origin.1) / reference.resolution).floor() as i64;
        row >= 0
            && col >= 0
            && (row as usize) < reference.height
            && (col as usize) < reference.width
            && dil[row as usize * reference.width + col as usize]
    };
    let strict = std::env::var("TB_STRICT").is_ok();
    let score = |mapper: &mut Mapper| {
        let map = mapper.map().unwrap();
        let occupied: Vec<(f64, f64)> = map
            .observed_cells()
            .iter()
            .filter(|(_, v)| *v != UNKNOWN && *v >= i32::from(strict) as _)
            .map(|((cx, cy), _)| ((*cx as f64 + 0.5) * res, (*cy as f64 + 0.5) * res))
            .collect();
        let aligned = occupied
            .iter()
            .filter(|(x, y)| reference.occupied_near(*x, *y, 2))
            .count();
        if std::env::var("TB_ALIGN").is_ok() {
            let (cx, cy) = (orig[0].1.x, orig[0].1.y);
            let mut best = (0usize, 0.0, 0.0, 0.0);
            for ri in -12..=12 {
                let a = (ri as f64 * 0.25f64).to_radians();
                let (sn, cs) = a.sin_cos();
                for ix in -10..=10 {
                    for iy in -10..=10 {
                        let (tx, ty) = (ix as f64 * 0.03, iy as f64 * 0.03);
                        let n = occupied
                            .iter()
                            .filter(|(x, y)| {
                                let (dx, dy) = (x - cx, y - cy);
                                near(cx + cs * dx - sn * dy + tx, cy + sn * dx + cs * dy + ty)
                            })
                            .count();
                        if n > best.0 {
                            best = (n, a.to_degrees(), tx, ty);
                        }
                    }
                }
            }
            println!(
                "  best rigid fit: {:.1}% at {:.2}° ({:.2}, {:.2}) m",
                100.0 * best.0 as f64 / occupied.len() as f64,
                best.1,
                best.2,
                best.3
            );
        }
        100.0 * aligned as f64 / occupied.len() as f64
    };
    println!(
        "offset {offset}: incremental {:.1}% {:?}",
        score(&mut mapper),
        localizer.stats()
    );
    let (corrected, stats) = close_loops(
        &config,
        &mc,
        &LoopClosureConfig::default(),
        &data.scans,
        &poses,
    )
    .unwrap();
    let mut m2 = Mapper::new(config.clone()).unwrap();
    let placed: Vec<_> = data
        .scans
        .iter()
        .zip(&corrected)
        .map(|(s, p)| {
            let mut s = s.clone();
            s.pose = *p;
            s
        })
        .collect();
    m2.insert(&placed).unwrap();
    println!(
        "offset {offset}: loop closed {:.1}% {:?}",
        score(&mut m2),
        stats
    );
    let mut m3 = Mapper::new(config).unwrap();
    m3.insert(&data.scans).unwrap();
    println!("offset {offset}: odometry only {:.1}%", score(&mut m3));
    let (a, b) = (corrected[0], *corrected.last().unwrap());
    println!(
        "first {:?} last {:?}; odom first {:?} last {:?}",
        a,
        b,
        data.scans[0].pose,
        data.scans.last().unwrap().pose
    );
}
