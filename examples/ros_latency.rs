//! End-to-end latency of `conegrid ros` on loopback: from publishing a LaserScan to
//! receiving the first `/map` or `/map_updates` message stamped with it — or, with
//! `--costmap`, the first `/costmap` or `/costmap_updates` (nav2's inflation costs with
//! its defaults, the node's `--costmap`).
//!
//! The node runs in this process on its own DDS participant (as `conegrid ros` would) and
//! a peer participant replays the TurtleBot fixture: for each scan it first sends the tf
//! samples up to the first one stamped after the scan (so the scan never waits for tf;
//! that wait is the robot's tf rate, not conegrid's), then the scan, and times the answer.
//! The fixture is replayed `--loops` times with its stamps shifted, at `--rate` scans/s.
//!
//! ```text
//! cargo run --release --example ros_latency -- [--loops N] [--rate HZ] [--resolution M] [--backend cpu|gpu] [--domain D] [--costmap]
//! ```
//!
//! Prints one JSON line: scans timed, p50, p99 and max in milliseconds.

#[path = "../tests/it/support/ros_wire.rs"]
mod ros_wire;
#[path = "../tests/it/support/rosbag_rows.rs"]
mod rosbag_rows;

use conegrid::backend::BackendChoice;
use conegrid::ros::msgs::{self, OccupancyGrid, OccupancyGridUpdate};
use conegrid::ros::node::{
    advertise, context, map_qos, map_updates_qos, plain_node, sensor_qos, subscribe, tf_qos,
};
use conegrid::ros::{RosNode, RosOptions};
use conegrid::sensor::Robot;
use conegrid::MapperConfig;
use ros_wire::{LaserScan, TfMessage, Time};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn flag<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{name}: cannot parse {v:?}"))
        })
        .unwrap_or(default)
}

fn shifted_tf(mut m: TfMessage, by: i64) -> TfMessage {
    for t in &mut m.transforms {
        t.header.stamp = Time::from_nanos(t.header.stamp.nanos() + by);
    }
    m
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let loops: usize = flag(&args, "--loops", 5);
    let rate: f64 = flag(&args, "--rate", 20.0);
    let resolution: f64 = flag(&args, "--resolution", 0.05);
    let domain: u16 = flag(&args, "--domain", 121);
    let backend: String = flag(&args, "--backend", "cpu".to_string());
    let costmap = args.iter().any(|a| a == "--costmap");

    let rows = rosbag_rows::bag_messages(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/rosbag2/turtlebot60_sqlite3/turtlebot60_sqlite3.db3"),
        &["/tf_static", "/tf", "/scan"],
    );
    let statics: Vec<TfMessage> = rows
        .iter()
        .filter(|r| r.0 == "/tf_static")
        .map(|r| msgs::from_cdr(&r.1).unwrap())
        .collect();
    let mut tf: Vec<TfMessage> = rows
        .iter()
        .filter(|r| r.0 == "/tf")
        .map(|r| msgs::from_cdr(&r.1).unwrap())
        .collect();
    tf.sort_by_key(|m| m.transforms.first().map(|t| t.header.stamp.nanos()));
    let scans: Vec<LaserScan> = rows
        .iter()
        .filter(|r| r.0 == "/scan")
        .map(|r| msgs::from_cdr(&r.1).unwrap())
        .collect();
    let first = tf[0].transforms[0].header.stamp.nanos();
    let last = tf.last().unwrap().transforms[0].header.stamp.nanos();
    let span = last - first + 1_000_000_000;

    // The node, as `conegrid ros --scan-qos reliable` runs it.
    let mut config = MapperConfig::new(Robot::from_spec("lidar").unwrap());
    config.resolution = resolution;
    config.backend = backend.parse::<BackendChoice>().unwrap();
    let opts = RosOptions {
        domain_id: domain,
        localhost_only: true,
        reliable_sensors: true,
        publish_period: Duration::from_secs(1),
        costmap: costmap.then(conegrid::costmap::InflationParams::default),
        ..RosOptions::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let node_thread = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut node = RosNode::new(opts, config).unwrap();
            while !stop.load(Ordering::SeqCst) {
                node.spin_once(Duration::from_millis(5)).unwrap();
            }
            node.finish().unwrap().wire
        })
    };

    let ctx = context(domain, true).unwrap();
    let mut peer = plain_node(&ctx, "latency_probe").unwrap();
    let scan_pub = advertise::<LaserScan>(&mut peer, "/scan", sensor_qos(true)).unwrap();
    let tf_pub = advertise::<TfMessage>(&mut peer, "/tf", tf_qos(false)).unwrap();
    let static_pub = advertise::<TfMessage>(&mut peer, "/tf_static", tf_qos(true)).unwrap();
    // nav2's costmap topics are both transient local, keep last 1 (the node's map_qos).
    let (grid_topic, updates_topic, updates_qos) = if costmap {
        ("/costmap", "/costmap_updates", map_qos())
    } else {
        ("/map", "/map_updates", map_updates_qos())
    };
    let grids = subscribe::<OccupancyGrid>(&mut peer, grid_topic, map_qos()).unwrap();
    let updates = subscribe::<OccupancyGridUpdate>(&mut peer, updates_topic, updates_qos).unwrap();
    let spinner = peer.spinner().unwrap();
    std::thread::spawn(move || futures::executor::block_on(spinner.spin()));
    let until = Instant::now() + Duration::from_secs(30);
    while scan_pub.get_subscription_count(&peer) == 0 || tf_pub.get_subscription_count(&peer) == 0 {
        assert!(Instant::now() < until, "the node's readers never matched");
        std::thread::sleep(Duration::from_millis(20));
    }
    for s in &statics {
        static_pub.publish(s.clone()).unwrap();
    }

    let period = Duration::from_secs_f64(1.0 / rate);
    let mut latencies = Vec::new();
    let mut missed = 0;
    for lap in 0..loops {
        let shift = lap as i64 * span;
        let mut sent_tf = 0;
        for scan in &scans {
            let mut scan = scan.clone();
            let stamp = scan.header.stamp.nanos() + shift;
            scan.header.stamp = Time::from_nanos(stamp);
            // Every tf up to and including the first one after the scan.
            while sent_tf < tf.len() {
                let t = shifted_tf(tf[sent_tf].clone(), shift);
                let t_stamp = t.transforms[0].header.stamp.nanos();
                tf_pub.publish(t).unwrap();
                sent_tf += 1;
                if t_stamp > stamp {
                    break;
                }
            }
            let sent = Instant::now();
            scan_pub.publish(scan).unwrap();
            let deadline = sent + Duration::from_secs(2);
            let mut answered = None;
            while answered.is_none() && Instant::now() < deadline {
                while let Ok(Some((g, _))) = grids.take() {
                    if g.header.stamp >= stamp {
                        answered.get_or_insert(sent.elapsed());
                    }
                }
                while let Ok(Some((u, _))) = updates.take() {
                    if u.header.stamp >= stamp {
                        answered.get_or_insert(sent.elapsed());
                    }
                }
                std::thread::sleep(Duration::from_micros(100));
            }
            match answered {
                Some(l) => latencies.push(l.as_secs_f64() * 1e3),
                None => missed += 1,
            }
            std::thread::sleep(period.saturating_sub(sent.elapsed()));
        }
    }
    stop.store(true, Ordering::SeqCst);
    let wire = node_thread.join().unwrap();
    latencies.sort_by(|a, b| a.total_cmp(b));
    let pick = |q: f64| {
        latencies
            .get(((latencies.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    println!(
        "{}",
        serde_json::json!({
            "scans_timed": latencies.len(),
            "scans_without_answer": missed,
            "scans_mapped": wire.scans_inserted,
            "p50_ms": pick(0.5),
            "p99_ms": pick(0.99),
            "max_ms": latencies.last(),
            "rate_hz": rate,
            "resolution": resolution,
            "backend": backend,
            "answer": if costmap { "costmap" } else { "map" },
        })
    );
}
