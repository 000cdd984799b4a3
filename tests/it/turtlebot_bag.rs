//! The real TurtleBot 4 bag (../shared/datasets/turtlebot4-olin-mac-ros2bag), mapped at the
//! reference map's 3 cm and compared with that map: the fraction of conegrid's occupied
//! cells that lie within 2 cells of an occupied cell of the reference. The dataset lives
//! outside the repository, so these tests are ignored unless asked for (`scripts/test`
//! runs them where it exists).

#![cfg(feature = "bag")]
use conegrid::io::bag::{self, BagOptions};
use conegrid::matching::{Localizer, MatcherConfig};
use conegrid::sensor::NoReturn;
use std::path::Path;

use crate::support::bag::bag_options;
use crate::support::turtlebot::*;

#[test]
#[ignore = "reads ../shared (outside the repository); scripts/test runs it where that folder exists"]
fn turtlebot_bag_lines_up_with_the_reference_map() {
    let root = dataset();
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

/// The bag's scans at their odometry poses, and with scan-to-map matching (the
/// incremental matcher of `map --match`; loop closure finds no loop on this one-way
/// path), read as recorded and with the lidar's timing ([`rplidar_timing`]): how many of
/// each map's occupied cells line up with the reference, as is and after a rigid fit,
/// and the same for the first 20 scans (the robot standing still), which bound what any
/// poses can reach on this metric.
#[test]
#[ignore = "reads ../shared (outside the repository); scripts/test runs it where that folder exists"]
fn turtlebot_bag_with_matching_lines_up_with_the_reference_map() {
    let root = dataset();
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
#[ignore = "reads ../shared and CONEGRID_TURTLEBOT_MCAP (the bag converted to MCAP); .ci/run makes both and scripts/test runs it"]
fn whole_turtlebot_bag_as_mcap_gives_the_same_map() {
    let root = dataset();
    let mcap = std::env::var_os("CONEGRID_TURTLEBOT_MCAP")
        .expect("CONEGRID_TURTLEBOT_MCAP=<the bag converted to MCAP>");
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
