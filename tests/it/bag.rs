//! ROS 2 bag input: fixtures written by an independent writer (the `rosbags` Python
//! package, see tests/fixtures/make_fixtures.py), in both storages, mapped end to end; bad
//! input; and the real TurtleBot 4 bag from ../shared, checked against its reference map.

#![cfg(feature = "bag")]

use conegrid::fixed::UNKNOWN;
use conegrid::io::bag::{self, BagData, BagOptions};
use conegrid::mapfile::{self, Classify};
use conegrid::scan::Scan;
use conegrid::sensor::{BeamShape, NoReturn, Robot};
use conegrid::{BackendChoice, Error, Mapper, MapperConfig};
use std::path::{Path, PathBuf};

use crate::support::bag as bag_support;
use bag_support::bag_options;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/rosbag2")
        .join(name)
}

fn read(name: &str, opts: &BagOptions) -> BagData {
    bag::read_bag(&fixture(name), opts).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn mapper(robot: &Robot, resolution: f64) -> Mapper {
    let mut config = MapperConfig::new(robot.clone());
    config.backend = BackendChoice::Cpu;
    config.resolution = resolution;
    Mapper::new(config).unwrap()
}

fn map(robot: &Robot, scans: &[Scan], resolution: f64) -> Mapper {
    let mut m = mapper(robot, resolution);
    m.insert(scans).unwrap();
    m
}

/// Writes the map under `dir/name` and returns the `.npy` bytes.
fn write(m: &mut Mapper, dir: &Path, name: &str) -> (Vec<u8>, mapfile::WrittenFiles) {
    let raster = m.map().unwrap().to_raster();
    let state = m.state(&raster);
    let files = mapfile::write_map(&dir.join(name), &raster, &state, &Classify::default()).unwrap();
    (std::fs::read(&files.npy).unwrap(), files)
}

fn input_message(result: conegrid::Result<BagData>) -> (PathBuf, String) {
    match result {
        Err(Error::Input { path, message }) => (path, message),
        Err(other) => panic!("expected an input error, got {other}"),
        Ok(d) => panic!("expected an error, read {} scans", d.scans.len()),
    }
}

#[test]
fn turtlebot_fixture_reads_the_same_from_sqlite3_and_mcap() {
    let opts = BagOptions::default();
    let db = read("turtlebot60_sqlite3", &opts);
    let mc = read("turtlebot60_mcap", &opts);
    assert_eq!(db.robot, mc.robot);
    assert_eq!(db.scans, mc.scans);
    assert_eq!(db.origins, mc.origins);
    assert_eq!(db.skipped, mc.skipped);
    assert_eq!(db.fixed_frame, "odom");

    // One lidar named after its topic, geometry from the messages, zero mount.
    let s = &db.robot.sensors[0];
    assert_eq!(db.robot.sensors.len(), 1);
    assert_eq!(s.name, "/scan");
    assert_eq!(s.shape, BeamShape::Ray);
    assert!((s.max_range - 12.0).abs() < 1e-6 && (s.min_range - 0.15).abs() < 1e-6);
    assert_eq!(s.mount, Default::default());
    // Every one of the 60 scans is placed or counted.
    assert_eq!(
        db.scans.len() as u64 + db.skipped.scans(),
        60,
        "{}",
        db.summary()
    );
    assert!(db.scans.len() >= 55, "{}", db.summary());
    let first = &db.scans[0];
    assert_eq!(first.ranges.len(), 720);
    let layout = first.layout.unwrap();
    assert!((layout.start + 3.12414).abs() < 1e-4, "{layout:?}");
    assert_eq!(first.line_max_range, Some(12.0f32 as f64));
    // The sensor pose: odometry starts at (6.54, -8.86) heading 1.7055 rad; the lidar sits
    // 4 mm ahead of base_link, turned +90°.
    let p = first.pose;
    assert!(
        (p.x - 6.54).abs() < 0.02 && (p.y + 8.86).abs() < 0.02,
        "{p:?}"
    );
    let expect = 1.7055 + std::f64::consts::FRAC_PI_2;
    let turn = (p.theta - expect + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    assert!(turn.abs() < 0.01, "{p:?}");
    assert_eq!(db.origins.len(), db.scans.len());
    assert!(db.origins.windows(2).all(|w| w[0].stamp <= w[1].stamp));
    assert!(db.origins[0].to_string().starts_with("/scan message "));

    // Identical maps, down to the bytes of the .npy.
    let dir = tempfile::tempdir().unwrap();
    let mut a = map(&db.robot, &db.scans, 0.03);
    let mut b = map(&mc.robot, &mc.scans, 0.03);
    assert_eq!(
        a.map().unwrap().observed_cells(),
        b.map().unwrap().observed_cells()
    );
    let (npy_a, _) = write(&mut a, dir.path(), "sqlite3");
    let (npy_b, _) = write(&mut b, dir.path(), "mcap");
    assert_eq!(npy_a, npy_b);
    assert!(a.stats().beams.hits > 20_000, "{:?}", a.stats());
}

#[test]
fn odometry_with_a_mount_matches_tf() {
    let tf = read("turtlebot60_sqlite3", &BagOptions::default());
    let from_static = read(
        "turtlebot60_mcap",
        &bag_options(|o| o.odom_topic = Some("/odom".into())),
    );
    let mounted = read(
        "turtlebot60_sqlite3",
        &bag_options(|o| {
            o.odom_topic = Some("/odom".into());
            o.mount = Some(conegrid::scan::Pose2::new(
                0.00393584,
                0.0,
                std::f64::consts::FRAC_PI_2,
            ));
        }),
    );
    assert!(from_static.poses_from.contains("/odom"));
    assert!(mounted.poses_from.contains("the given mount"));
    // /tf_static and the mount say nearly the same: the planar mount leaves out the lidar's
    // height (0.14 m), which the base's slight roll and pitch in /odom shift by a few mm.
    assert_eq!(from_static.scans.len(), mounted.scans.len());
    for (a, b) in from_static.scans.iter().zip(&mounted.scans) {
        assert!((a.pose.x - b.pose.x).abs() < 5e-3 && (a.pose.y - b.pose.y).abs() < 5e-3);
        let d = (a.pose.theta - b.pose.theta).rem_euclid(std::f64::consts::TAU);
        assert!(d.min(std::f64::consts::TAU - d) < 0.01);
        assert_eq!(a.ranges, b.ranges);
    }
    // The Create 3 publishes /odom and odom->base_link from the same estimate.
    let by_stamp: std::collections::HashMap<i64, &Scan> =
        tf.origins.iter().map(|o| o.stamp).zip(&tf.scans).collect();
    let mut compared = 0;
    for (o, s) in from_static.origins.iter().zip(&from_static.scans) {
        if let Some(t) = by_stamp.get(&o.stamp) {
            assert!((t.pose.x - s.pose.x).abs() < 0.01, "{o}");
            assert!((t.pose.y - s.pose.y).abs() < 0.01, "{o}");
            compared += 1;
        }
    }
    assert!(compared > 40, "{compared}");
}

#[test]
fn max_range_override_still_applies() {
    // Every reading reaches the mapper with clearing no-returns, so that the beam counts
    // compare.
    let d = read(
        "turtlebot60_mcap",
        &bag_options(|o| o.no_return = Some(NoReturn::Clear)),
    );
    let full = map(&d.robot, &d.scans, 0.05);
    let mut short_robot = d.robot.clone();
    short_robot.set_max_range(2.0);
    let short = map(&short_robot, &d.scans, 0.05);
    // A return is a finite reading with min_range <= r < max range, where the max range is
    // the smaller of the override and the message's range_max (12 m).
    let returns_below = |max: f32| -> u64 {
        d.scans
            .iter()
            .flat_map(|s| s.ranges.iter().flatten())
            .filter(|&&r| {
                r.is_finite() && r > 0.0 && r as f64 >= d.robot.sensors[0].min_range && r < max
            })
            .count() as u64
    };
    let (f, s) = (full.stats().beams, short.stats().beams);
    assert_eq!(f.beams, s.beams);
    assert_eq!(f.hits, returns_below(12.0));
    assert_eq!(s.hits, returns_below(2.0));
    assert!(s.hits < f.hits, "{f:?} vs {s:?}");
    // The line's own max range still caps a larger override.
    let mut long_robot = d.robot.clone();
    long_robot.set_max_range(30.0);
    let long = map(&long_robot, &d.scans, 0.05);
    assert_eq!(long.stats().beams, f);
}

#[test]
fn by_default_laser_readings_outside_the_limits_are_dropped_and_a_shorter_max_range_still_clears() {
    let d = read("turtlebot60_mcap", &BagOptions::default());
    let clear = read(
        "turtlebot60_mcap",
        &bag_options(|o| o.no_return = Some(NoReturn::Clear)),
    );
    let readings = |d: &BagData| -> usize { d.scans.iter().map(|s| s.ranges.len()).sum() };
    let reported = |d: &BagData| -> usize {
        d.scans
            .iter()
            .flat_map(|s| s.ranges.iter().flatten())
            .count()
    };
    // The same scans; the default leaves out exactly what it counts.
    assert_eq!(readings(&d), readings(&clear));
    assert_eq!(reported(&clear), readings(&clear));
    assert_eq!(
        (reported(&d) as u64 + d.skipped.dropped_readings) as usize,
        readings(&d)
    );
    assert!(d.skipped.dropped_readings > 1000, "{}", d.summary());
    let full = map(&d.robot, &d.scans, 0.05).stats().beams;
    assert_eq!(full.no_returns, 0, "{full:?}");
    // Cut at 2 m, the measurements beyond it clear up to 2 m, unless `skip` says not to.
    let mut short = d.robot.clone();
    short.set_max_range(2.0);
    let cut = map(&short, &d.scans, 0.05).stats().beams;
    assert!(cut.no_returns > 1000 && cut.hits < full.hits, "{cut:?}");
    let skip = read(
        "turtlebot60_mcap",
        &bag_options(|o| o.no_return = Some(NoReturn::Skip)),
    );
    assert_eq!(skip.scans, d.scans);
    let mut short = skip.robot.clone();
    short.set_max_range(2.0);
    assert_eq!(map(&short, &skip.scans, 0.05).stats().beams.no_returns, 0);
}

/// Distance from a point to the nearest wall of the synthetic box room.
fn wall_distance(x: f64, y: f64) -> f64 {
    (3.0 - x.abs()).abs().min((2.0 - y.abs()).abs())
}

#[test]
fn sonar_and_ir_ranges_map_through_the_cone_model() {
    // Not the default, which would also read /sonar_orphan (no tf path, an error).
    let opts = bag_options(|o| {
        o.range_topics = vec!["/sonar".into(), "/ir_left".into(), "/ir_right".into()]
    });
    let db = read("ranges_sqlite3", &opts);
    let mc = read("ranges_mcap", &opts);
    assert_eq!(db.robot, mc.robot);
    assert_eq!(db.scans, mc.scans);
    assert_eq!(db.skipped, mc.skipped);

    // One cone per frame, numbered in the order their first scans are mapped (so a live
    // stream can decide them as they come): stamp order, ties by frame name. The four
    // sonars share their stamps; the IRs come 1 ms later.
    let names: Vec<&str> = db.robot.sensors.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "sonar_back",
            "sonar_front",
            "sonar_left",
            "sonar_right",
            "ir_left",
            "ir_right"
        ]
    );
    for s in &db.robot.sensors {
        let BeamShape::Cone { width, .. } = s.shape else {
            panic!("{s:?}")
        };
        let (deg, max) = if s.name.starts_with("ir") {
            (5.0, 1.5)
        } else {
            (25.0, 4.0)
        };
        assert!((width.to_degrees() - deg).abs() < 1e-4, "{}", s.name);
        assert!((s.max_range - max).abs() < 1e-6);
        assert_eq!(s.mount, Default::default());
    }
    // 0.25 s of range messages come before the first odom -> base_link sample: three
    // rounds of six sensors. One IR reading is -inf.
    assert_eq!(db.skipped.before_first_pose, 18, "{}", db.summary());
    assert_eq!(db.skipped.too_close_readings, 1);
    assert_eq!(db.scans.len(), 160 * 6 - 18);

    let dir = tempfile::tempdir().unwrap();
    let mut a = map(&db.robot, &db.scans, 0.05);
    let mut b = map(&mc.robot, &mc.scans, 0.05);
    assert_eq!(
        write(&mut a, dir.path(), "a").0,
        write(&mut b, dir.path(), "b").0
    );

    // Occupied cells lie on the walls of the box (x = ±3, y = ±2), each wall has some,
    // and the middle of the room is free.
    let cells = a.map().unwrap().observed_cells();
    let res = 0.05;
    let centre = |c: (i32, i32)| ((c.0 as f64 + 0.5) * res, (c.1 as f64 + 0.5) * res);
    let occupied: Vec<(f64, f64)> = cells
        .iter()
        .filter(|(_, v)| *v >= 0)
        .map(|(c, _)| centre(*c))
        .collect();
    assert!(occupied.len() > 100, "{}", occupied.len());
    let near = occupied
        .iter()
        .filter(|(x, y)| wall_distance(*x, *y) <= 0.15)
        .count();
    let fraction = near as f64 / occupied.len() as f64;
    let within = |d: f64| {
        occupied
            .iter()
            .filter(|(x, y)| wall_distance(*x, *y) <= d)
            .count() as f64
            / occupied.len() as f64
    };
    println!(
        "ranges: {} occupied cells, {:.1}% within 0.15 m of a wall, {:.1}% within 0.3 m, {:.1}% within 0.5 m",
        occupied.len(),
        100.0 * fraction,
        100.0 * within(0.3),
        100.0 * within(0.5)
    );
    // A sonar cone marks an arc at the measured range; where it meets a wall obliquely
    // or in a corner the arc's ends stand off the wall: that is the model, not an error.
    assert!(fraction >= 0.8, "{fraction}");
    assert!(within(0.5) >= 0.97, "{}", within(0.5));
    for (name, on_wall) in [
        (
            "x = +3",
            Box::new(|x: f64, _y: f64| (x - 3.0).abs() < 0.15) as Box<dyn Fn(f64, f64) -> bool>,
        ),
        ("x = -3", Box::new(|x: f64, _y: f64| (x + 3.0).abs() < 0.15)),
        ("y = +2", Box::new(|_x: f64, y: f64| (y - 2.0).abs() < 0.15)),
        ("y = -2", Box::new(|_x: f64, y: f64| (y + 2.0).abs() < 0.15)),
    ] {
        let n = occupied.iter().filter(|(x, y)| on_wall(*x, *y)).count();
        assert!(n >= 20, "wall {name}: {n} occupied cells");
    }
    let free_middle = cells
        .iter()
        .filter(|(c, v)| {
            let (x, y) = centre(*c);
            *v < 0 && x.abs() < 1.0 && y.abs() < 0.5
        })
        .count();
    assert!(free_middle > 50, "{free_middle}");
    assert!(cells.iter().all(|(_, v)| *v != UNKNOWN));
}

#[test]
fn range_topics_can_be_chosen() {
    let d = read(
        "ranges_mcap",
        &bag_options(|o| o.range_topics = vec!["/ir_left".into(), "/ir_right".into()]),
    );
    let names: Vec<&str> = d.robot.sensors.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["ir_left", "ir_right"]);
    assert_eq!(d.skipped.before_first_pose, 6);
}

#[test]
fn missing_topic_is_an_error_naming_the_choices() {
    let (path, message) = input_message(bag::read_bag(
        &fixture("turtlebot60_sqlite3"),
        &bag_options(|o| o.scan_topic = Some("/nope".into())),
    ));
    assert_eq!(path, fixture("turtlebot60_sqlite3"));
    assert!(
        message.contains("\"/nope\"") && message.contains("/scan"),
        "{message}"
    );
    let (_, message) = input_message(bag::read_bag(
        &fixture("turtlebot60_sqlite3"),
        &bag_options(|o| o.odom_topic = Some("/tf".into())),
    ));
    assert!(message.contains("nav_msgs/msg/Odometry"), "{message}");
}

#[test]
fn unknown_message_type_on_a_chosen_topic_is_an_error() {
    let (_, message) = input_message(bag::read_bag(
        &fixture("ranges_mcap"),
        &bag_options(|o| o.range_topics = vec!["/sonar".into(), "/status".into()]),
    ));
    assert!(
        message.contains("/status") && message.contains("std_msgs/msg/String"),
        "{message}"
    );
}

#[test]
fn a_frame_without_a_tf_path_is_an_error() {
    let (_, message) = input_message(bag::read_bag(
        &fixture("ranges_sqlite3"),
        &bag_options(|o| o.range_topics = vec!["/sonar".into(), "/sonar_orphan".into()]),
    ));
    assert!(
        message.contains("no tf path") && message.contains("sonar_orphan"),
        "{message}"
    );
    let (_, message) = input_message(bag::read_bag(
        &fixture("ranges_sqlite3"),
        &bag_options(|o| o.fixed_frame = Some("map".into())),
    ));
    assert!(
        message.contains("\"map\" is not in the tf tree"),
        "{message}"
    );
}

/// Copies a fixture's storage file, cut to `keep` bytes, into `dir`.
fn truncated_copy(
    dir: &Path,
    fixture_dir: &str,
    file: &str,
    keep: impl Fn(usize) -> usize,
) -> PathBuf {
    let bytes = std::fs::read(fixture(fixture_dir).join(file)).unwrap();
    let out = dir.join(file);
    std::fs::write(&out, &bytes[..keep(bytes.len())]).unwrap();
    out
}

#[test]
fn truncated_and_garbage_files_are_input_errors() {
    let dir = tempfile::tempdir().unwrap();
    let opts = BagOptions::default();

    let db = truncated_copy(
        dir.path(),
        "turtlebot60_sqlite3",
        "turtlebot60_sqlite3.db3",
        |n| n / 2,
    );
    let (path, message) = input_message(bag::read_bag(&db, &opts));
    assert_eq!(path, db);
    assert!(message.contains("truncated sqlite3 file"), "{message}");

    let mc = truncated_copy(dir.path(), "ranges_mcap", "ranges_mcap.mcap", |n| n / 2);
    let (path, message) = input_message(bag::read_bag(&mc, &opts));
    assert_eq!(path, mc);
    assert!(message.contains("truncated MCAP file"), "{message}");

    // A compressed MCAP cut inside a chunk.
    let mc = truncated_copy(
        dir.path(),
        "turtlebot60_mcap",
        "turtlebot60_mcap.mcap",
        |n| n - 1000,
    );
    let (_, message) = input_message(bag::read_bag(&mc, &opts));
    assert!(message.contains("MCAP"), "{message}");

    for (name, bytes) in [
        (
            "garbage.db3",
            b"this is not a database, just text\n".repeat(50),
        ),
        ("garbage.mcap", vec![0x42; 3000]),
        ("empty.db3", Vec::new()),
        (
            "noise.bin",
            (0..4000u32).map(|i| (i * 7919 % 251) as u8).collect(),
        ),
    ] {
        let file = dir.path().join(name);
        std::fs::write(&file, bytes).unwrap();
        let (_, message) = input_message(bag::read_bag(&file, &opts));
        assert!(
            message.contains("not a") || message.contains("truncated"),
            "{name}: {message}"
        );
    }
    let (_, message) = input_message(bag::read_bag(&dir.path().join("garbage.db3"), &opts));
    assert!(message.contains("file is not a database"), "{message}");

    // A bag directory whose metadata names a file that is not there.
    let bag_dir = dir.path().join("bag");
    std::fs::create_dir(&bag_dir).unwrap();
    std::fs::copy(
        fixture("ranges_sqlite3").join("metadata.yaml"),
        bag_dir.join("metadata.yaml"),
    )
    .unwrap();
    let (_, message) = input_message(bag::read_bag(&bag_dir, &opts));
    assert!(message.contains("ranges_sqlite3.db3"), "{message}");
    // Not a bag at all.
    std::fs::write(
        bag_dir.join("metadata.yaml"),
        "rosbag2_bagfile_information: 3\n",
    )
    .unwrap();
    let (_, message) = input_message(bag::read_bag(&bag_dir, &opts));
    assert!(message.contains("not a rosbag2 metadata file"), "{message}");
}

#[test]
fn a_corrupt_message_is_a_parse_error_naming_topic_and_message() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("cut.db3");
    std::fs::copy(
        fixture("turtlebot60_sqlite3").join("turtlebot60_sqlite3.db3"),
        &db,
    )
    .unwrap();
    {
        let conn = rusqlite::Connection::open(&db).unwrap();
        // Cut the third /scan message short, inside its ranges.
        conn.execute(
            "UPDATE messages SET data = substr(data, 1, 500) WHERE id = (
                 SELECT m.id FROM messages m JOIN topics t ON t.id = m.topic_id
                 WHERE t.name = '/scan' ORDER BY m.timestamp, m.id LIMIT 1 OFFSET 2)",
            [],
        )
        .unwrap();
    }
    match bag::read_bag(&db, &BagOptions::default()) {
        Err(Error::Parse {
            path,
            line,
            message,
        }) => {
            assert_eq!(path, db);
            assert_eq!(line, 3);
            assert!(message.contains("/scan message 3"), "{message}");
            assert!(message.contains("ranges"), "{message}");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

/// The ranges fixture written again by the `mcap` crate's writer, which (unlike rosbags)
/// computes every CRC: chunks of about `chunk_size` bytes, compressed or not.
fn mcap_with_crcs(compression: Option<mcap::Compression>, chunk_size: u64) -> Vec<u8> {
    let src = std::fs::read(fixture("ranges_mcap").join("ranges_mcap.mcap")).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .compression(compression)
        .chunk_size(Some(chunk_size))
        .create(&mut out)
        .unwrap();
    for m in mcap::MessageStream::new(&src).unwrap() {
        w.write(&m.unwrap()).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    out.into_inner()
}

/// `(opcode, offset, body length)` of each top-level record after the magic, summary
/// records included.
fn mcap_records(bytes: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 9 <= bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        out.push((bytes[at], at, len));
        at += 9 + len;
    }
    out
}

#[test]
fn mcap_crcs_are_checked_and_a_bad_chunk_is_named_with_its_offset() {
    const CHUNK: u8 = 0x06;
    let dir = tempfile::tempdir().unwrap();
    // Not the default, which would also read /sonar_orphan (no tf path, an error).
    let opts = bag_options(|o| {
        o.range_topics = vec!["/sonar".into(), "/ir_left".into(), "/ir_right".into()]
    });
    let expected = read("ranges_mcap", &opts).scans.len();
    for compression in [None, Some(mcap::Compression::Zstd)] {
        let good = mcap_with_crcs(compression, 16 << 10);
        let chunks: Vec<(usize, usize)> = mcap_records(&good)
            .into_iter()
            .filter(|r| r.0 == CHUNK)
            .map(|r| (r.1, r.2))
            .collect();
        assert!(chunks.len() >= 3, "{} chunks", chunks.len());
        let file = dir.path().join("crc.mcap");
        std::fs::write(&file, &good).unwrap();
        assert_eq!(bag::read_bag(&file, &opts).unwrap().scans.len(), expected);

        // A wrong CRC over the right data: the CRC field of chunk 2 (after three u64 times
        // and sizes in the body).
        let (offset, len) = chunks[2];
        let mut bad = good.clone();
        bad[offset + 9 + 24] ^= 1;
        std::fs::write(&file, &bad).unwrap();
        let (path, message) = input_message(bag::read_bag(&file, &opts));
        assert_eq!(path, file);
        assert!(
            message.contains(&format!("chunk 2 (the record at byte offset {offset})"))
                && message.contains("fails its CRC check"),
            "{compression:?}: {message}"
        );
        if compression.is_none() {
            // The right CRC over data changed afterwards: one byte near the chunk's end,
            // inside a message's ranges.
            let mut bad = good.clone();
            bad[offset + 9 + len - 100] ^= 0x20;
            std::fs::write(&file, &bad).unwrap();
            let (_, message) = input_message(bag::read_bag(&file, &opts));
            assert!(
                message.contains(&format!("chunk 2 (the record at byte offset {offset})")),
                "{message}"
            );
        }
    }

    // Without chunk CRCs the data section's CRC still finds a changed byte.
    let mut good = mcap_with_crcs(None, 16 << 10);
    let records = mcap_records(&good);
    for &(op, offset, _) in &records {
        if op == CHUNK {
            good[offset + 9 + 24..offset + 9 + 28].fill(0);
        }
    }
    // The data end record's CRC covers everything before it, chunk CRC fields included.
    let data_end = records.iter().find(|r| r.0 == 0x0f).unwrap().1;
    let crc = crc32fast::hash(&good[..data_end]);
    good[data_end + 9..data_end + 13].copy_from_slice(&crc.to_le_bytes());
    let file = dir.path().join("data.mcap");
    std::fs::write(&file, &good).unwrap();
    assert_eq!(bag::read_bag(&file, &opts).unwrap().scans.len(), expected);
    let (offset, len) = records
        .iter()
        .find(|r| r.0 == CHUNK)
        .map(|r| (r.1, r.2))
        .unwrap();
    let mut bad = good.clone();
    bad[offset + 9 + len - 100] ^= 0x20;
    std::fs::write(&file, &bad).unwrap();
    let (_, message) = input_message(bag::read_bag(&file, &opts));
    assert!(
        message.contains("the data section fails its CRC check"),
        "{message}"
    );

    // A changed summary: `bag info` trusts its counts only after its CRC.
    let good = mcap_with_crcs(None, 16 << 10);
    let summary_start = u64::from_le_bytes(
        good[good.len() - 37 + 9..good.len() - 37 + 17]
            .try_into()
            .unwrap(),
    ) as usize;
    let stats = mcap_records(&good)
        .into_iter()
        .find(|r| r.0 == 0x0b && r.1 >= summary_start)
        .unwrap();
    let mut bad = good.clone();
    bad[stats.1 + 9] ^= 1; // the statistics' message count
    let file = dir.path().join("summary.mcap");
    std::fs::write(&file, &bad).unwrap();
    let (path, message) = input_message(bag::read_bag(&file, &opts));
    assert_eq!(path, file);
    assert!(
        message.contains(&format!(
            "the summary section (at byte offset {summary_start}) fails its CRC check"
        )),
        "{message}"
    );
    // `bag info` streams an MCAP file to its end, and meets the same CRC there.
    match bag::info(&file) {
        Err(Error::Input { path, message }) => {
            assert_eq!(path, file);
            assert!(
                message.contains("the summary section fails its CRC check"),
                "{message}"
            );
        }
        other => panic!("expected an input error, got {:?}", other.map(|_| ())),
    }
}

#[test]
fn a_damaged_chunk_before_a_bad_crc_does_not_hang_the_search_for_it() {
    // Found by tests/it/fuzz.rs: locating the chunk whose CRC failed looped forever on an
    // earlier chunk whose reader kept repeating another error.
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fuzz/mcap-chunk-error-repeats.mcap");
    let (path, message) = input_message(bag::read_bag(&file, &BagOptions::default()));
    assert_eq!(path, file);
    assert!(message.contains("corrupt MCAP file"), "{message}");
    assert!(bag::info(&file).is_err());
}

#[test]
fn a_string_length_past_its_record_is_an_error_before_anything_is_allocated() {
    // Found by tests/it/fuzz.rs: a channel record whose metadata string claims 1.9 GB made
    // the mcap crate's parser ask for all of it before noticing the record is 80 bytes.
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fuzz/mcap-channel-string-too-long.mcap");
    // The record is in the summary, whose CRC `map` checks first; `bag info` streams the
    // file and meets the record before the CRC.
    let (path, message) = input_message(bag::read_bag(&file, &BagOptions::default()));
    assert_eq!(path, file);
    assert!(message.contains("corrupt MCAP file"), "{message}");
    match bag::info(&file) {
        Err(Error::Input { path, message }) => {
            assert_eq!(path, file);
            assert!(
                message.contains("corrupt MCAP file: a channel record's")
                    && message.contains("bytes long, but the record has"),
                "{message}"
            );
        }
        other => panic!("expected an input error, got {:?}", other.map(|_| ())),
    }
}

#[test]
fn damaged_files_never_panic() {
    // Cut and flip bytes of both storages' files; every outcome is a value or an error.
    let dir = tempfile::tempdir().unwrap();
    let opts = BagOptions::default();
    for (fixture_dir, file) in [
        ("ranges_mcap", "ranges_mcap.mcap"),
        ("turtlebot60_mcap", "turtlebot60_mcap.mcap"),
        ("ranges_sqlite3", "ranges_sqlite3.db3"),
    ] {
        let bytes = std::fs::read(fixture(fixture_dir).join(file)).unwrap();
        let out = dir.path().join(file);
        for k in 1..24 {
            let cut = bytes.len() * k / 24;
            std::fs::write(&out, &bytes[..cut]).unwrap();
            let _ = bag::read_bag(&out, &opts);
            let _ = bag::info(&out);
            let mut flipped = bytes.clone();
            for i in (cut..bytes.len()).step_by(997).take(8) {
                flipped[i] ^= 0x5a;
            }
            std::fs::write(&out, &flipped).unwrap();
            let _ = bag::read_bag(&out, &opts);
            let _ = bag::info(&out);
        }
    }
}

#[test]
fn info_lists_topics_rates_and_the_tf_tree() {
    for name in ["ranges_sqlite3", "ranges_mcap"] {
        let info = bag::info(&fixture(name)).unwrap();
        let text = info.to_string();
        println!("{text}");
        let sonar = info.topics.iter().find(|t| t.name == "/sonar").unwrap();
        assert_eq!(sonar.count, 640);
        assert_eq!(sonar.msg_type, "sensor_msgs/msg/Range");
        assert!(
            (sonar.rate_hz().unwrap() - 40.0).abs() < 1.0,
            "{:?}",
            sonar.rate_hz()
        );
        assert_eq!(
            sonar.frames,
            ["sonar_back", "sonar_front", "sonar_left", "sonar_right"]
        );
        assert!(text.contains("/status"), "{text}");
        assert!(text.contains("std_msgs/msg/String"), "{text}");
        assert!(
            text.contains("\n  odom\n    base_link  (dynamic, 316 samples, 20.0 Hz)\n"),
            "{text}"
        );
        assert!(text.contains("      sonar_front  (static)"), "{text}");
        assert!(info
            .tf_links
            .iter()
            .any(|l| l.child == "ir_left" && l.is_static));
        // The default would read /sonar_orphan too, which has no tf path: info says so.
        assert!(
            info.defaults
                .as_ref()
                .is_err_and(|e| e.contains("sonar_orphan")),
            "{:?}",
            info.defaults
        );
    }
    let info = bag::info(&fixture("turtlebot60_mcap")).unwrap();
    let text = info.to_string();
    println!("{text}");
    assert!(text.contains("rplidar_link  (static)"), "{text}");
    assert!(
        info.defaults
            .as_ref()
            .is_ok_and(|d| d.contains("/scan") && d.contains("odom")),
        "{:?}",
        info.defaults
    );
}

#[test]
fn is_bag_recognises_bags() {
    assert!(bag::is_bag(&fixture("ranges_mcap")));
    assert!(bag::is_bag(
        &fixture("ranges_sqlite3").join("ranges_sqlite3.db3")
    ));
    assert!(!bag::is_bag(&fixture("")));
    assert!(!bag::is_bag(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("Cargo.toml")
            .as_path()
    ));
    // A single storage file reads like its directory.
    let file = bag::read_bag(
        &fixture("ranges_mcap").join("ranges_mcap.mcap"),
        &bag_options(|o| o.range_topics = vec!["/sonar".into()]),
    )
    .unwrap();
    let dir = read(
        "ranges_mcap",
        &bag_options(|o| o.range_topics = vec!["/sonar".into()]),
    );
    assert_eq!(file.scans, dir.scans);
}

/// A message serialized by rosbags (tests/fixtures/make_fixtures.py, `cdr_fixtures`).
fn cdr(name: &str) -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/cdr")
            .join(name),
    )
    .unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn laser_scans_from_rosbags_decode_field_by_field() {
    use conegrid::io::bag::msgs::laser_scan;
    for name in ["laser_scan.cdr", "laser_scan_be.cdr"] {
        let s = laser_scan(&cdr(name)).unwrap();
        assert_eq!(s.header.stamp, 1_700_000_123_456_789_000, "{name}");
        assert_eq!(s.header.frame_id, "laser_frame");
        assert_eq!(
            (s.angle_min, s.angle_max, s.angle_increment),
            (-1.5, 1.5, 0.75)
        );
        assert_eq!((s.range_min, s.range_max), (0.25, 12.0));
        assert_eq!(s.ranges.len(), 5);
        assert_eq!(
            [s.ranges[0], s.ranges[1], s.ranges[2]],
            [1.0, f32::INFINITY, 2.5]
        );
        assert!(s.ranges[3].is_nan());
        assert_eq!(s.ranges[4], 0.125);
        assert_eq!(s.intensity_count, 5);
    }
    let s = laser_scan(&cdr("laser_scan_no_intensities.cdr")).unwrap();
    assert_eq!((s.ranges.len(), s.intensity_count), (5, 0));
    // Every cut of the message is refused: the sequence counts are checked.
    let bytes = cdr("laser_scan.cdr");
    for cut in 0..bytes.len() {
        assert!(laser_scan(&bytes[..cut]).is_err(), "cut at {cut}");
    }
}

#[test]
fn range_decodes_with_and_without_variance() {
    use conegrid::io::bag::msgs::{range, INFRARED};
    let humble = range(&cdr("range_humble.cdr")).unwrap();
    let jazzy = range(&cdr("range_jazzy.cdr")).unwrap();
    assert_eq!((humble.variance, jazzy.variance), (None, Some(0.015625)));
    for r in [&humble, &jazzy] {
        assert_eq!(r.header.stamp, 7_000_000_001);
        assert_eq!(r.header.frame_id, "ir");
        assert_eq!(r.radiation_type, INFRARED);
        assert_eq!(
            (r.field_of_view, r.min_range, r.max_range, r.range),
            (0.5, 0.0625, 4.0, 1.75)
        );
    }
}

#[test]
fn odometry_covariances_are_fixed_arrays() {
    let bytes = cdr("odometry.cdr");
    let o = conegrid::io::bag::msgs::odometry(&bytes).unwrap();
    assert_eq!(o.header.frame_id, "odom");
    assert_eq!(o.child_frame_id, "base_footprint");
    assert_eq!(o.pose.translation, [1.5, -2.25, 0.125]);
    assert_eq!(o.pose.rotation, [0.0, 0.0, 0.6, 0.8]);
    let expect: Vec<f64> = (0..36).map(|i| i as f64 * 0.5).collect();
    assert_eq!(o.pose_covariance.to_vec(), expect);
    // Read after the covariance: had it been taken for a sequence, these would be off.
    assert_eq!(o.twist, [0.25, 0.0, 0.0, 0.0, 0.0, -0.5]);
    // The encapsulation, 40 bytes of stamp and frame ids up to the first double's
    // alignment, then 7 + 36 + 6 + 36 doubles: nothing else.
    assert_eq!(bytes.len(), 4 + 40 + 85 * 8);
    assert!(conegrid::io::bag::msgs::odometry(&bytes[..bytes.len() - 8]).is_err());
}

#[test]
fn tf_messages_carry_several_transforms() {
    let t = conegrid::io::bag::msgs::tf_message(&cdr("tf_message.cdr")).unwrap();
    let links: Vec<(&str, &str, i64, [f64; 3])> = t
        .iter()
        .map(|t| {
            (
                t.header.frame_id.as_str(),
                t.child_frame_id.as_str(),
                t.header.stamp,
                t.transform.translation,
            )
        })
        .collect();
    assert_eq!(
        links,
        [
            ("map", "odom", 5_000_000_000, [1.0, -1.0, 0.5]),
            ("odom", "base_footprint", 5_000_000_001, [2.0, -2.0, 0.5]),
            ("base_footprint", "laser", 5_000_000_002, [3.0, -3.0, 0.5]),
        ]
    );
    assert!(t
        .iter()
        .all(|t| t.transform.rotation == [0.0, 0.0, 0.0, 1.0]));
}
