//! A diagnostic, not a test: on the TurtleBot 4 bag of the shared datasets, prints the
//! matched, loop-closed and odometry maps' scores, as is and after the rigid fit.
//! Settings from the environment: `TB_STAMP=end`, `TB_DESKEW=1` and `TB_DT` (seconds,
//! the time increment) set the reader's timing; `TB_MIN`, `TB_SMEAR`, `TB_STEP` (°),
//! `TB_WIN`, `TB_SPACING`, `TB_TCOST`, `TB_RCOST`, `TB_NO_INTERP` set the matcher; `TB_FIRST` keeps the
//! first scans only; `TB_VERBOSE` prints every scan's odometry and matched increments.
//!
//! ```text
//! cargo run --release --features bag --example turtlebot_diagnose
//! ```

#[path = "../tests/it/support/turtlebot.rs"]
mod turtlebot;

use conegrid::io::bag::{self, BagOptions, ScanStamp};
use conegrid::matching::{Localizer, MatcherConfig};
use conegrid::Mapper;
use turtlebot::*;

fn bag_options(set: impl FnOnce(&mut BagOptions)) -> BagOptions {
    let mut options = BagOptions::default();
    set(&mut options);
    options
}

fn main() {
    let root = dataset();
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
