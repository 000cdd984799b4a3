//! The real TurtleBot 4 bag (../shared/datasets/turtlebot4-olin-mac-ros2bag), mapped at the
//! reference map's 3 cm and compared with that map: the fraction of conegrid's occupied
//! cells that lie within 2 cells of an occupied cell of the reference. Skipped when the
//! dataset is absent.
//!

#![cfg(feature = "bag")]
use conegrid::fixed::UNKNOWN;
use conegrid::io::bag::{self, BagOptions, ScanStamp};
use conegrid::mapfile::{self, Classify};
use conegrid::matching::{Localizer, MatcherConfig};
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

/// The occupied cells of a map of the bag at its odometry poses, and where its files
/// went.
fn map_bag(data: &bag::BagData, name: &str) -> (Vec<(f64, f64)>, mapfile::WrittenFiles) {
    let mut mapper = mapper_for(data);
    mapper.insert(&data.scans).unwrap();
    occupied_cells(&mut mapper, name)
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

    let mut report = Vec::new();
    let mut npy = Vec::new();
    for (data, name) in [
        (&default, "turtlebot4_mac_default"),
        (&clear, "turtlebot4_mac_clear"),
        (&skip, "turtlebot4_mac_skip"),
    ] {
        let (occupied, files) = map_bag(data, name);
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

/// The options that say how this bag's lidar is timed: the RPLIDAR driver stamps the
/// *end* of a sweep (the scans arrive 2.5 ms after their stamps, a sweep takes
/// `scan_time` 0.1345 s), and the lidar turns clockwise while the driver publishes the
/// beams counter-clockwise with a positive `time_increment` (1.87e-4 s): the beam index
/// runs against time. `map --scan-stamp end --deskew --time-increment -1.87e-4`.
fn rplidar_timing(o: &mut BagOptions) {
    o.scan_stamp = ScanStamp::End;
    o.deskew = true;
    o.time_increment = Some(-1.87e-4);
}

/// The reference's occupied pixels grown by 2 pixels, for the metric and the fit.
struct Dilated<'a> {
    reference: &'a Reference,
    near: Vec<bool>,
}

impl<'a> Dilated<'a> {
    fn new(reference: &'a Reference) -> Dilated<'a> {
        let near = (0..reference.width * reference.height)
            .map(|k| {
                let (c, r) = ((k % reference.width) as f64, (k / reference.width) as f64);
                let x = reference.origin.0 + (c + 0.5) * reference.resolution;
                let y = reference.origin.1
                    + (reference.height as f64 - 1.0 - r + 0.5) * reference.resolution;
                reference.occupied_near(x, y, 2)
            })
            .collect();
        Dilated { reference, near }
    }

    /// The reference pixel of a point, as (column, row); row 0 is the top.
    fn pixel(&self, x: f64, y: f64) -> (i64, i64) {
        let r = self.reference;
        let col = ((x - r.origin.0) / r.resolution).floor() as i64;
        let row = r.height as i64 - 1 - ((y - r.origin.1) / r.resolution).floor() as i64;
        (col, row)
    }

    fn at(&self, (col, row): (i64, i64)) -> bool {
        let r = self.reference;
        col >= 0
            && row >= 0
            && (col as usize) < r.width
            && (row as usize) < r.height
            && self.near[row as usize * r.width + col as usize]
    }
}

/// How a map's occupied cells line up with the reference.
#[derive(Debug)]
struct Alignment {
    /// Occupied cells.
    cells: usize,
    /// The fraction within 2 cells of an occupied reference cell, as the map is.
    as_is: f64,
    /// The same after the best rigid fit of the map to the reference: the fraction, and
    /// the fit's turn (degrees) about `pivot` and shift (m).
    fit: f64,
    turn_deg: f64,
    shift: (f64, f64),
}

/// The metric, as is and after a rigid fit: the map turned about `pivot` by -3°..3° in
/// 0.25° steps and shifted by -0.3..0.3 m in x and y in steps of one reference pixel
/// (3 cm), every combination tried; the best is the one with the most cells within 2
/// cells, ties to the smallest turn, then the smallest shift, then the first in turn,
/// y, x order. (The reference is not in the bag's `odom` frame: the first scan, the
/// robot standing, lies 12 cm off it.)
fn alignment(occupied: &[(f64, f64)], dilated: &Dilated, pivot: (f64, f64)) -> Alignment {
    let as_is = occupied
        .iter()
        .filter(|&&(x, y)| dilated.at(dilated.pixel(x, y)))
        .count();
    let mut best = (0usize, 0i64, 0i64, 0i64);
    let key = |&(n, t, ix, iy): &(usize, i64, i64, i64)| {
        (std::cmp::Reverse(n), t.abs(), ix * ix + iy * iy)
    };
    for t in -12..=12i64 {
        let (s, c) = (t as f64 * 0.25).to_radians().sin_cos();
        let pixels: Vec<(i64, i64)> = occupied
            .iter()
            .map(|&(x, y)| {
                let (dx, dy) = (x - pivot.0, y - pivot.1);
                dilated.pixel(pivot.0 + c * dx - s * dy, pivot.1 + s * dx + c * dy)
            })
            .collect();
        for iy in -10..=10i64 {
            for ix in -10..=10i64 {
                // Rows grow downwards: a shift of +iy pixels in y is -iy rows.
                let n = pixels
                    .iter()
                    .filter(|&&(col, row)| dilated.at((col + ix, row - iy)))
                    .count();
                let candidate = (n, t, ix, iy);
                if key(&candidate) < key(&best) {
                    best = candidate;
                }
            }
        }
    }
    let res = dilated.reference.resolution;
    let all = occupied.len().max(1) as f64;
    Alignment {
        cells: occupied.len(),
        as_is: as_is as f64 / all,
        fit: best.0 as f64 / all,
        turn_deg: best.1 as f64 * 0.25,
        shift: (best.2 as f64 * res, best.3 as f64 * res),
    }
}

/// The occupied cells' centres of a mapper's map, and its files, written where a person
/// can look at them: target/tmp/NAME.{png,pgm,yaml,npy}.
fn occupied_cells(mapper: &mut Mapper, name: &str) -> (Vec<(f64, f64)>, mapfile::WrittenFiles) {
    let res = mapper.config().resolution;
    let map = mapper.map().unwrap();
    let occupied = map
        .observed_cells()
        .iter()
        .filter(|(_, v)| *v != UNKNOWN && *v >= 0)
        .map(|((cx, cy), _)| ((*cx as f64 + 0.5) * res, (*cy as f64 + 0.5) * res))
        .collect();
    let raster = map.to_raster();
    let state = mapper.state(&raster);
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let files = mapfile::write_map(&out, &raster, &state, &Classify::default()).unwrap();
    (occupied, files)
}

/// A mapper at the reference's 3 cm for the bag's robot.
fn mapper_for(data: &bag::BagData) -> Mapper {
    let mut config = MapperConfig::new(data.robot.clone());
    config.backend = BackendChoice::Cpu;
    config.resolution = 0.03;
    Mapper::new(config).unwrap()
}

/// The bag's scans at their odometry poses, and with scan-to-map matching (the
/// incremental matcher of `map --match`; loop closure finds no loop on this one-way
/// path), read as recorded and with the lidar's timing ([`rplidar_timing`]): how many of
/// each map's occupied cells line up with the reference, as is and after a rigid fit,
/// and the same for the first 20 scans (the robot standing still), which bound what any
/// poses can reach on this metric.
#[test]
fn turtlebot_bag_with_matching_lines_up_with_the_reference_map() {
    let Some(root) = dataset() else {
        println!("skipped: shared/datasets/turtlebot4-olin-mac-ros2bag absent");
        return;
    };
    let reference = read_reference(&root.join("reference_map/mac_1st_floor_9_23.yaml"));
    let dilated = Dilated::new(&reference);
    let bag_dir = root.join("macfirst_floor_take_2");
    let recorded = bag::read_bag(&bag_dir, &BagOptions::default()).unwrap();
    let timed = bag::read_bag(&bag_dir, &bag_options(rplidar_timing)).unwrap();
    println!("timed: {}", timed.summary());
    assert!(
        timed.scans.len() + 2 >= recorded.scans.len(),
        "{}",
        timed.summary()
    );
    assert!(timed.skipped.deskew_dropped_readings > 0);
    let pivot = (recorded.scans[0].pose.x, recorded.scans[0].pose.y);
    let mut rows = Vec::new();
    for (data, reading) in [(&recorded, "as recorded"), (&timed, "end stamp, deskewed")] {
        let name =
            |what: &str| format!("turtlebot4_mac_{what}_{}", reading.replace([' ', ','], "_"));
        let mut odometry = mapper_for(data);
        odometry.insert(&data.scans).unwrap();
        let a = alignment(
            &occupied_cells(&mut odometry, &name("odometry")).0,
            &dilated,
            pivot,
        );
        rows.push((format!("odometry, {reading}"), a));
        let mut matched = mapper_for(data);
        let mut localizer = Localizer::new(MatcherConfig::default()).unwrap();
        for scan in &data.scans {
            localizer.insert(&mut matched, scan).unwrap();
        }
        assert_eq!(localizer.stats().scans, data.scans.len() as u64);
        let a = alignment(
            &occupied_cells(&mut matched, &name("matched")).0,
            &dilated,
            pivot,
        );
        rows.push((format!("--match, {reading}: {:?}", localizer.stats()), a));
        let mut standing = mapper_for(data);
        standing.insert(&data.scans[..20]).unwrap();
        let a = alignment(
            &occupied_cells(&mut standing, &name("standing")).0,
            &dilated,
            pivot,
        );
        rows.push((format!("first 20 scans (standing), {reading}"), a));
    }
    for (what, a) in &rows {
        println!(
            "TurtleBot 4 MAC bag, {what}: {} occupied cells, {:.1}% within 2 cells of the \
             reference's occupied cells as is, {:.1}% after the best rigid fit ({:+.2}°, \
             {:+.2} m, {:+.2} m)",
            a.cells,
            100.0 * a.as_is,
            100.0 * a.fit,
            a.turn_deg,
            a.shift.0,
            a.shift.1
        );
    }
    for (_, a) in &rows {
        assert!(a.cells > 500, "{a:?}");
    }
    let fig = |i: usize| (rows[i].1.as_is, rows[i].1.fit);
    // What was measured (README, "Mapping from raw odometry": 63.8 % / 67.7 % for the
    // odometry as recorded, 76.1 % / 78.9 % with the lidar's timing, 43.3 % / 83.5 %
    // matched with it, 47.6 % / 87.7 % standing), asserted a little below so that a
    // change that loses it fails. Issue 11's target, 90 %, is not reached: 20 scans
    // taken standing still reach only 87.7 % after the fit (range noise and things the
    // reference lacks), so no poses would reach 90 % on this metric.
    let (odometry, timed_odometry, timed_matched, standing) = (fig(0), fig(3), fig(4), fig(5));
    assert!(odometry.0 > 0.62, "{odometry:?}");
    assert!(timed_odometry.0 > 0.74, "{timed_odometry:?}");
    assert!(timed_odometry.1 >= timed_odometry.0);
    assert!(timed_matched.1 > 0.81, "{timed_matched:?}");
    assert!(standing.1 > 0.85 && standing.1 < 0.9, "{standing:?}");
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
    let (_, a) = map_bag(&db, "turtlebot4_full_sqlite3");
    let (_, b) = map_bag(&mc, "turtlebot4_full_mcap");
    let (a, b) = (std::fs::read(a.npy).unwrap(), std::fs::read(b.npy).unwrap());
    assert_eq!(a, b);
    println!(
        "whole bag: sqlite3 and MCAP give identical {}-byte .npy maps ({} scans)",
        a.len(),
        db.scans.len()
    );
}

/// Diagnostic (opt-in, `-- --ignored --nocapture`; the README's TurtleBot table): the
/// matched, loop-closed and odometry maps' scores, as is and after the rigid fit.
/// Settings from the environment: `TB_STAMP=end`, `TB_DESKEW=1` and `TB_DT` (seconds,
/// the time increment) set the reader's timing; `TB_MIN`, `TB_SMEAR`, `TB_STEP` (°),
/// `TB_WIN`, `TB_SPACING`, `TB_TCOST`, `TB_RCOST`, `TB_NO_INTERP` set the matcher; `TB_FIRST` keeps the
/// first scans only; `TB_VERBOSE` prints every scan's odometry and matched increments.
#[test]
#[ignore]
fn turtlebot_diagnose() {
    let Some(root) = dataset() else {
        println!("skipped: shared/datasets/turtlebot4-olin-mac-ros2bag absent");
        return;
    };
    use conegrid::matching::{between, close_loops, LoopClosureConfig};
    let var = |k: &str| std::env::var(k).ok();
    let env = |k: &str, d: f64| var(k).map_or(d, |s| s.parse().unwrap());
    let reference = read_reference(&root.join("reference_map/mac_1st_floor_9_23.yaml"));
    let dilated = Dilated::new(&reference);
    let opts = bag_options(|o| {
        if var("TB_STAMP").as_deref() == Some("end") {
            o.scan_stamp = ScanStamp::End;
        }
        o.deskew = var("TB_DESKEW").is_some();
        o.time_increment = var("TB_DT").map(|s| s.parse().unwrap());
    });
    let mut data = bag::read_bag(&root.join("macfirst_floor_take_2"), &opts).unwrap();
    println!("{}", data.summary());
    if let Some(n) = var("TB_FIRST") {
        data.scans.truncate(n.parse().unwrap());
    }
    let pivot = (data.scans[0].pose.x, data.scans[0].pose.y);
    let mut mc = MatcherConfig::default();
    mc.min_score = env("TB_MIN", mc.min_score);
    mc.smear_m = env("TB_SMEAR", mc.smear_m);
    mc.angular_step_rad = env("TB_STEP", mc.angular_step_rad.to_degrees()).to_radians();
    mc.linear_window_m = env("TB_WIN", mc.linear_window_m);
    mc.point_spacing_m = env("TB_SPACING", mc.point_spacing_m);
    mc.translation_cost_per_m = env("TB_TCOST", mc.translation_cost_per_m);
    mc.rotation_cost_per_rad = env("TB_RCOST", mc.rotation_cost_per_rad);
    mc.interpolate_peak &= var("TB_NO_INTERP").is_none();
    let mut mapper = mapper_for(&data);
    let mut localizer = Localizer::new(mc.clone()).unwrap();
    let mut poses = Vec::new();
    for (i, scan) in data.scans.iter().enumerate() {
        let before = localizer.stats().fell_back;
        let p = localizer.insert(&mut mapper, scan).unwrap();
        if i > 0 && var("TB_VERBOSE").is_some() {
            let o = between(&data.scans[i - 1].pose, &scan.pose);
            let m = between(&poses[i - 1], &p);
            let fell = localizer.stats().fell_back > before;
            println!(
                "{i:3} odom {:+.3} {:+.3} {:+6.2}°  matched {:+.3} {:+.3} {:+6.2}° {}",
                o.x,
                o.y,
                o.theta.to_degrees(),
                m.x,
                m.y,
                m.theta.to_degrees(),
                if fell { "FALLBACK" } else { "" }
            );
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
    let report = |what: &str, mapper: &mut Mapper| {
        let a = alignment(
            &occupied_cells(mapper, &format!("turtlebot4_diag_{what}")).0,
            &dilated,
            pivot,
        );
        println!(
            "{what}: {:.1}% as is, {:.1}% after the rigid fit ({:+.2}°, {:+.2}, {:+.2} m); {} cells",
            100.0 * a.as_is,
            100.0 * a.fit,
            a.turn_deg,
            a.shift.0,
            a.shift.1,
            a.cells
        );
    };
    report("incremental", &mut mapper);
    println!("{:?}", localizer.stats());
    let config = mapper.config().clone();
    let (corrected, stats) = close_loops(
        &config,
        &mc,
        &LoopClosureConfig::default(),
        &data.scans,
        &poses,
    )
    .unwrap();
    let mut closed = Mapper::new(config).unwrap();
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
    closed.insert(&placed).unwrap();
    report("loop_closed", &mut closed);
    println!("{stats:?}");
    let mut odometry = mapper_for(&data);
    odometry.insert(&data.scans).unwrap();
    report("odometry", &mut odometry);
}
