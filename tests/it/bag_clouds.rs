//! PointCloud2 input: single messages and a synthetic 3-D lidar bag written by an
//! independent writer (the `rosbags` Python package, see tests/fixtures/make_fixtures.py),
//! decoded, read out of their layouts and placed in the map frame with their full 3-D
//! poses, in both storages; and the errors of layouts and topics that cannot be read.

#![cfg(feature = "bag")]

use conegrid::io::bag::cloud_msg::{self, PointCloud2, FLOAT32, UINT16};
use conegrid::io::bag::{self, BagClouds, BagOptions, PlacedCloud};
use conegrid::transform::Transform3;
use conegrid::Error;
use serde_json::Value;
use std::path::{Path, PathBuf};

use crate::support::bag as bag_support;
use bag_support::bag_options;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn bag_dir(name: &str) -> PathBuf {
    fixtures().join("rosbag2").join(name)
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn clouds(name: &str, opts: &BagOptions) -> BagClouds {
    bag::read_bag_clouds(&bag_dir(name), opts).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn input_message(result: conegrid::Result<BagClouds>) -> String {
    match result {
        Err(Error::Input { message, .. }) => message,
        Err(other) => panic!("expected an input error, got {other}"),
        Ok(c) => panic!("expected an error, read {}", c.summary()),
    }
}

/// A cloud's points as bits, so that NaN points compare equal.
fn bits(c: &PlacedCloud) -> Vec<[u32; 3]> {
    c.points.iter().map(|p| p.map(f32::to_bits)).collect()
}

#[test]
fn point_clouds_from_rosbags_decode_to_the_points_written() {
    let expected = json(&fixtures().join("cdr/point_cloud2.json"));
    for name in ["point_cloud2.cdr", "point_cloud2_be.cdr"] {
        let bytes = std::fs::read(fixtures().join("cdr").join(name)).unwrap();
        let want = &expected[name];
        let c = cloud_msg::point_cloud2(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(
            c.header.frame_id,
            want["frame_id"].as_str().unwrap(),
            "{name}"
        );
        assert_eq!(
            (u64::from(c.height), u64::from(c.width)),
            (
                want["height"].as_u64().unwrap(),
                want["width"].as_u64().unwrap()
            )
        );
        assert_eq!(c.is_bigendian, name.ends_with("_be.cdr"));
        let points = c.points().unwrap_or_else(|e| panic!("{name}: {e}"));
        let want = want["points"].as_array().unwrap();
        assert_eq!(points.len(), want.len(), "{name}");
        for (got, want) in points.iter().zip(want) {
            match want.as_array() {
                None => assert!(got.iter().all(|v| v.is_nan()), "{name}: {got:?}"),
                Some(w) => {
                    let w: Vec<f32> = w.iter().map(|v| v.as_f64().unwrap() as f32).collect();
                    assert_eq!(got.as_slice(), w.as_slice(), "{name}");
                }
            }
        }
        // Every cut of the message is refused: the counts are checked before use.
        for cut in 0..bytes.len() {
            assert!(
                cloud_msg::point_cloud2(&bytes[..cut]).is_err(),
                "{name} cut at {cut}"
            );
        }
    }
    let organized =
        cloud_msg::point_cloud2(&std::fs::read(fixtures().join("cdr/point_cloud2.cdr")).unwrap())
            .unwrap();
    let names: Vec<&str> = organized.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["x", "y", "z", "intensity", "ring"]);
    assert_eq!(
        organized.field("ring").map(|f| (f.offset, f.datatype)),
        Some((20, UINT16))
    );
    assert_eq!((organized.point_step, organized.row_step), (24, 80));
    assert!(!organized.is_dense);
}

#[test]
fn unreadable_layouts_are_errors_naming_the_field() {
    let bytes = std::fs::read(fixtures().join("cdr/point_cloud2.cdr")).unwrap();
    let good = cloud_msg::point_cloud2(&bytes).unwrap();
    type Edit = dyn Fn(&mut PointCloud2);
    let error = |edit: &Edit| {
        let mut c = good.clone();
        edit(&mut c);
        c.points().expect_err("a layout that cannot be read")
    };
    // (edit, the field named, the message)
    let cases: [(&Edit, Option<&str>, &str); 7] = [
        (
            &|c| c.fields.retain(|f| f.name != "y"),
            Some("y"),
            "field y missing; the cloud's fields are x, z, intensity, ring",
        ),
        (
            &|c| c.fields[2].datatype = UINT16,
            Some("z"),
            "field z: datatype 4 (UINT16) is not a float (FLOAT32 = 7 or FLOAT64 = 8)",
        ),
        (
            &|c| c.fields[2].offset = 21,
            Some("z"),
            "field z: offset 21 + 4 bytes exceeds point_step 24",
        ),
        (
            &|c| c.point_step = 8,
            Some("z"),
            "field z: offset 8 + 4 bytes exceeds point_step 8",
        ),
        (
            &|c| {
                c.fields[0].datatype = cloud_msg::FLOAT64;
                c.fields[0].offset = 20;
            },
            Some("x"),
            "field x: offset 20 + 8 bytes exceeds point_step 24",
        ),
        (
            &|c| c.row_step = 71,
            None,
            "width 3 × point_step 24 = 72 bytes exceeds row_step 71",
        ),
        (
            &|c| c.data.truncate(159),
            None,
            "data has 159 bytes, fewer than height 2 × row_step 80 = 160",
        ),
    ];
    for (edit, field, message) in cases {
        let e = error(edit);
        assert_eq!(e.to_string(), message);
        assert_eq!(e.field.as_deref(), field, "{message}");
    }
    // Fields other than x, y, z are not looked at, whatever they say.
    let mut odd = good.clone();
    odd.fields[3].datatype = 99;
    odd.fields[4].offset = 1000;
    assert_eq!(odd.points().unwrap().len(), 6);
    assert_eq!(good.fields[0].datatype, FLOAT32);
}

/// The fixture's expected poses: [R | t] rows as a transform's action on points.
fn matrix(v: &Value) -> [[f64; 4]; 3] {
    let rows = v.as_array().unwrap();
    std::array::from_fn(|i| {
        let r = rows[i].as_array().unwrap();
        std::array::from_fn(|j| r[j].as_f64().unwrap())
    })
}

fn assert_pose(t: &Transform3, m: &[[f64; 4]; 3], what: &str) {
    // The images of the origin and the unit axes give [R | t].
    for (j, p) in [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
    .into_iter()
    .enumerate()
    {
        let got = t.apply(p);
        for i in 0..3 {
            let want = m[i][3] + if j > 0 { m[i][j - 1] } else { 0.0 };
            assert!((got[i] - want).abs() < 1e-9, "{what}: {got:?} vs {m:?}");
        }
    }
}

#[test]
fn the_bag_places_every_point_on_the_rooms_walls() {
    let expected = json(&fixtures().join("clouds_expected.json"));
    let room: Vec<(f64, f64)> = ["x", "y", "z"]
        .iter()
        .map(|a| {
            let b = expected["room"][a].as_array().unwrap();
            (b[0].as_f64().unwrap(), b[1].as_f64().unwrap())
        })
        .collect();
    let want = expected["clouds"].as_array().unwrap();
    let got = clouds("clouds_sqlite3", &BagOptions::default());
    println!("{}", got.summary());
    assert_eq!(got.fixed_frame, "map");
    assert_eq!(got.band_frame.as_deref(), Some("base_link"));
    assert!(got.scans.is_empty(), "no scan topic was chosen");
    // 13 clouds on /points, the first before the first pose; /points_broken has no z.
    let s = &got.skipped;
    assert_eq!((s.before_first_pose, s.bad_cloud_layout), (1, 2), "{s}");
    assert_eq!(s.scans(), 3, "{s}");
    assert_eq!(
        got.first_cloud_error.as_deref(),
        Some("topic /points_broken message 1: field z missing; the cloud's fields are x, y")
    );
    assert_eq!(got.clouds.len(), want.len());
    let mut on_walls = 0;
    for (c, w) in got.clouds.iter().zip(want) {
        assert_eq!((c.topic.as_str(), c.frame.as_str()), ("/points", "lidar"));
        assert_eq!(c.stamp, w["stamp"].as_i64().unwrap());
        assert_eq!(c.time, c.stamp as f64 * 1e-9);
        assert_pose(&c.pose, &matrix(&w["map_lidar"]), "map <- lidar");
        assert_pose(
            &c.band_frame.expect("a band frame"),
            &matrix(&w["map_base"]),
            "map <- base_link",
        );
        assert_eq!(c.points.len(), 16 * 24, "organized: 16 rings of 24");
        let finite: Vec<[f64; 3]> = c
            .points
            .iter()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .map(|p| c.pose.apply(p.map(f64::from)))
            .collect();
        assert_eq!(finite.len() as u64, w["finite_points"].as_u64().unwrap());
        // A non-finite point is NaN in all three coordinates.
        assert!(c
            .points
            .iter()
            .all(|p| p.iter().all(|v| v.is_finite()) || p.iter().all(|v| v.is_nan())));
        for p in &finite {
            let inside = p
                .iter()
                .zip(&room)
                .all(|(v, (lo, hi))| *v > lo - 1e-6 && *v < hi + 1e-6);
            let on_a_wall = p
                .iter()
                .zip(&room)
                .any(|(v, (lo, hi))| (v - lo).abs() < 1e-6 || (v - hi).abs() < 1e-6);
            assert!(
                inside && on_a_wall,
                "cloud {} point {p:?} is not on a wall",
                c.index
            );
            on_walls += 1;
        }
    }
    assert!(on_walls > 4000, "{on_walls}");
    // Message indices count the cloud that could not be placed.
    assert_eq!(got.clouds[0].index, 2);
}

#[test]
fn sqlite3_and_mcap_give_the_same_clouds() {
    let db = clouds("clouds_sqlite3", &BagOptions::default());
    let mc = clouds("clouds_mcap", &BagOptions::default());
    assert_eq!(db.clouds.len(), mc.clouds.len());
    for (a, b) in db.clouds.iter().zip(&mc.clouds) {
        assert_eq!(
            (
                &a.topic,
                a.index,
                a.stamp,
                &a.frame,
                a.pose,
                a.band_frame,
                a.time.to_bits()
            ),
            (
                &b.topic,
                b.index,
                b.stamp,
                &b.frame,
                b.pose,
                b.band_frame,
                b.time.to_bits()
            )
        );
        assert_eq!(bits(a), bits(b));
    }
    assert_eq!(db.skipped, mc.skipped);
    assert_eq!(db.first_cloud_error, mc.first_cloud_error);
    assert_eq!(
        (db.fixed_frame, db.band_frame),
        (mc.fixed_frame, mc.band_frame)
    );
}

#[test]
fn scans_of_the_same_bag_come_with_the_clouds_in_one_order() {
    let both = clouds(
        "clouds_mcap",
        &bag_options(|o| {
            o.scan_topic = Some("/scan".into());
            o.cloud_topics = vec!["/points".into()];
            o.band_frame = Some("/odom".into());
        }),
    );
    let scans = bag::read_bag(&bag_dir("clouds_mcap"), &BagOptions::default()).unwrap();
    // read_bag reads the only LaserScan topic and leaves the clouds alone.
    assert_eq!(scans.scans.len(), 12, "{}", scans.summary());
    let placed: Vec<_> = both.scans.iter().map(|p| p.scan.clone()).collect();
    assert_eq!(placed, scans.scans);
    assert_eq!(both.robot, scans.robot);
    assert_eq!(both.clouds.len(), 12);
    assert!(
        both.first_cloud_error.is_none(),
        "/points_broken is not read"
    );
    // The band frame given: odom, whose pose in map is constant.
    assert_eq!(both.band_frame.as_deref(), Some("odom"));
    let odom = both.clouds[0].band_frame.unwrap();
    assert!(both.clouds.iter().all(|c| c.band_frame == Some(odom)));
    // Scans (stamped 75 ms past each tenth of a second) and clouds (25 ms past) interleave.
    let mut stamps: Vec<i64> = both.clouds.iter().map(|c| c.stamp).collect();
    stamps.extend(both.scans.iter().map(|s| s.origin.stamp));
    stamps.sort_unstable();
    assert!(stamps.windows(2).all(|w| w[0] < w[1]));
}

#[test]
fn cloud_topics_that_cannot_be_read_are_errors_naming_them() {
    let read = |name: &str, set: &dyn Fn(&mut BagOptions)| {
        input_message(bag::read_bag_clouds(&bag_dir(name), &bag_options(set)))
    };
    let m = read("clouds_sqlite3", &|o| o.cloud_topics = vec!["/scan".into()]);
    assert!(
        m.contains("topic /scan has type sensor_msgs/msg/LaserScan, but the cloud topic option needs sensor_msgs/msg/PointCloud2"),
        "{m}"
    );
    let m = read("clouds_sqlite3", &|o| {
        o.cloud_topics = vec!["/lidar".into()]
    });
    assert!(
        m.contains("no topic \"/lidar\"") && m.contains("/points, /points_broken"),
        "{m}"
    );
    let m = read("clouds_sqlite3", &|o| {
        o.cloud_topics = vec!["/points_broken".into()]
    });
    assert_eq!(
        m,
        "none of the 2 PointCloud2 messages on /points_broken can be read (the first: topic \
         /points_broken message 1: field z missing; the cloud's fields are x, y)"
    );
    let m = read("clouds_mcap", &|o| o.band_frame = Some("chassis".into()));
    assert!(
        m.contains("the band frame \"chassis\" is not connected"),
        "{m}"
    );
    let m = read("ranges_mcap", &|_| {});
    assert!(
        m.starts_with("the bag has no sensor_msgs/msg/PointCloud2 topic"),
        "{m}"
    );
}

#[test]
fn info_lists_cloud_topics_with_their_points() {
    for name in ["clouds_sqlite3", "clouds_mcap"] {
        let info = bag::info(&bag_dir(name)).unwrap();
        let text = info.to_string();
        println!("{text}");
        let points = info.topics.iter().find(|t| t.name == "/points").unwrap();
        assert_eq!((points.count, points.readings), (13, 13 * 384));
        assert_eq!(points.points_per_cloud(), Some(384.0));
        assert_eq!(points.frames, ["lidar"]);
        assert!((points.rate_hz().unwrap() - 10.0).abs() < 1e-6);
        assert!(
            text.contains("3-D points (cloud topic); frame lidar; 384 points per cloud"),
            "{text}"
        );
        // The default reading (scans) takes the LaserScan topic.
        assert!(
            info.defaults.as_ref().is_ok_and(|d| d.contains("/scan")),
            "{:?}",
            info.defaults
        );
    }
}
