//! `conegrid ros` end to end, on the loopback interface only: a Rust peer and an Eclipse
//! Cyclone DDS peer (its Python binding, `pip install cyclonedds`) replay the TurtleBot
//! fixture's /tf_static, /tf and /scan to the node and read /map and /map_updates back;
//! what the node maps must be what `conegrid map` makes of the same bag, bit for bit, and
//! its `--out` files byte for byte. The same for the point-cloud fixture's PointCloud2
//! topics, and a Cyclone peer publishing clouds as a lidar driver does (best effort).
//! A stock eProsima Fast DDS 2.9 peer (C++, tests/fastdds) replays the fixture and a late
//! joiner, reliable and then best effort, receives exactly one large `/map`. Also: the CDR
//! layouts of every message type against Cyclone's serializer, and bad data on the wire.
//!
//! Each test uses its own ROS_DOMAIN_ID, so tests running in parallel do not hear each
//! other, and every wait is bounded. Nothing here skips: without Python's cyclonedds the
//! interoperability tests fail, saying how to install it.

use crate::support::rosbag_rows;

use crate::support::ros_wire::{self, Header, LaserScan, TfMessage, Time};
use conegrid::io::bag::cloud_msg;
use conegrid::map::Raster;
use conegrid::mapfile;
use conegrid::ros::grid::{self, GridFrame};
use conegrid::ros::msgs::{self, OccupancyGrid, OccupancyGridUpdate, RosType};
use conegrid::ros::node::{
    advertise, context, map_qos, map_updates_qos, plain_node, sensor_qos, subscribe, tf_qos,
};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn fixture_db3() -> PathBuf {
    root().join("tests/fixtures/rosbag2/turtlebot60_sqlite3/turtlebot60_sqlite3.db3")
}

fn fixture_bag() -> PathBuf {
    root().join("tests/fixtures/rosbag2/turtlebot60_sqlite3")
}

/// `dir/sub/map`: the live and offline files share a name (the .yaml names its image), in
/// two folders.
fn named_prefix(dir: &Path, sub: &str) -> PathBuf {
    std::fs::create_dir_all(dir.join(sub)).unwrap();
    dir.join(sub).join("map")
}

const OUTPUTS: [&str; 5] = ["pgm", "yaml", "png", "npy", "state.json"];

fn path_with(prefix: &Path, ext: &str) -> PathBuf {
    PathBuf::from(format!("{}.{ext}", prefix.display()))
}

/// `conegrid map` of the fixture with `flags`, written under `prefix`.
fn map_offline(prefix: &Path, flags: &[&str]) {
    map_bag_offline(&fixture_bag(), prefix, flags)
}

/// `conegrid map` of `bag` with `flags`, written under `prefix`.
fn map_bag_offline(bag: &Path, prefix: &Path, flags: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_conegrid"))
        .arg("map")
        .arg(bag)
        .arg("--out")
        .arg(prefix)
        .args(["--quiet", "--backend", "cpu"])
        .args(flags)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The offline map as the grid the node should publish (frame and stamp aside).
fn offline_grid(prefix: &Path) -> (Raster, OccupancyGrid) {
    let (raster, state) = mapfile::read_map(prefix).unwrap();
    let grid = grid::occupancy_grid(
        &raster,
        &GridFrame {
            frame_id: String::new(),
            stamp: 0,
            resolution: state.resolution,
        },
    );
    (raster, grid)
}

fn assert_same_files(live: &Path, offline: &Path) {
    for ext in OUTPUTS {
        let (a, b) = (path_with(live, ext), path_with(offline, ext));
        let (a_bytes, b_bytes) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert!(
            a_bytes == b_bytes,
            "{} differs from {} ({} vs {} bytes)",
            a.display(),
            b.display(),
            a_bytes.len(),
            b_bytes.len()
        );
    }
}

/// A running `conegrid ros`, killed if the test fails before stopping it.
struct RosProcess {
    child: Child,
    stderr: mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl RosProcess {
    fn start(domain: u16, flags: &[&str]) -> RosProcess {
        let mut child = Command::new(env!("CARGO_BIN_EXE_conegrid"))
            .arg("ros")
            .args(["--localhost-only", "--backend", "cpu"])
            .args(flags)
            .env("ROS_DOMAIN_ID", domain.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, rx) = mpsc::channel();
        let err = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut p = RosProcess {
            child,
            stderr: rx,
            seen: Vec::new(),
        };
        p.wait_for_line("Ctrl-C to stop", Duration::from_secs(30));
        p
    }

    fn wait_for_line(&mut self, needle: &str, limit: Duration) {
        let until = Instant::now() + limit;
        while Instant::now() < until {
            if let Ok(line) = self.stderr.recv_timeout(Duration::from_millis(100)) {
                let found = line.contains(needle);
                self.seen.push(line);
                if found {
                    return;
                }
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("conegrid ros exited ({status}): {:?}", self.seen);
            }
        }
        panic!("conegrid ros never said {needle:?}: {:?}", self.seen);
    }

    /// SIGTERM, then its stdout once it has exited by itself.
    fn stop(mut self) -> String {
        let pid = self.child.id().to_string();
        let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(killed.success());
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                let mut out = String::new();
                use std::io::Read;
                self.child
                    .stdout
                    .take()
                    .unwrap()
                    .read_to_string(&mut out)
                    .unwrap();
                self.seen.extend(self.stderr.try_iter());
                assert!(status.success(), "exit {status}: {:?}", self.seen);
                return out;
            }
            assert!(
                Instant::now() < until,
                "conegrid ros did not stop on SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for RosProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The sonar and IR fixture (three Range topics, poses from tf).
fn ranges_bag() -> PathBuf {
    root().join("tests/fixtures/rosbag2/ranges_sqlite3")
}

/// The fixture's messages on `topics`, in log-time order, as (topic, CDR bytes).
fn bag_messages(topics: &[&str]) -> Vec<(String, Vec<u8>)> {
    rosbag_rows::bag_messages(&fixture_db3(), topics)
}

/// Runs `f` until it says done or `limit` passes; false on timeout.
fn wait_until(limit: Duration, mut f: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + limit;
    while Instant::now() < until {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// `sensor_msgs/msg/PointField`, for the peers: the node has no serde struct for clouds
/// (it decodes their bytes with the bag reader), so this is a second, independent
/// encoding of the layout, through RustDDS's serializer.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
struct WirePointField {
    name: String,
    offset: u32,
    datatype: u8,
    count: u32,
}

/// `sensor_msgs/msg/PointCloud2`, as [`WirePointField`].
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
struct WirePointCloud2 {
    header: Header,
    height: u32,
    width: u32,
    fields: Vec<WirePointField>,
    is_bigendian: bool,
    point_step: u32,
    row_step: u32,
    data: Vec<u8>,
    is_dense: bool,
}

impl RosType for WirePointCloud2 {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "PointCloud2";
}

/// A Rust peer on the loopback interface: publishes the fixture's streams, reads the map.
struct RustPeer {
    node: ros2_client::dds::Node,
    _context: ros2_client::dds::Context,
    scan: ros2_client::dds::Publisher<LaserScan>,
    tf: ros2_client::dds::Publisher<TfMessage>,
    tf_static: ros2_client::dds::Publisher<TfMessage>,
    ranges: Vec<(String, ros2_client::dds::Publisher<ros_wire::Range>)>,
    clouds: Vec<(String, ros2_client::dds::Publisher<WirePointCloud2>)>,
    odom: ros2_client::dds::Publisher<ros_wire::Odometry>,
}

impl RustPeer {
    fn new(domain: u16) -> RustPeer {
        Self::with_ranges(domain, &[])
    }

    /// A peer that also publishes these Range topics (and then expects no scan reader).
    fn with_ranges(domain: u16, range_topics: &[&str]) -> RustPeer {
        Self::with_topics(domain, range_topics, &[])
    }

    /// A peer that also publishes these Range and PointCloud2 topics (and then expects no
    /// scan reader).
    fn with_topics(domain: u16, range_topics: &[&str], cloud_topics: &[&str]) -> RustPeer {
        let context = context(domain, true).unwrap();
        let mut node = plain_node(&context, "replayer").unwrap();
        let scan = advertise::<LaserScan>(&mut node, "/scan", sensor_qos(true)).unwrap();
        let tf = advertise::<TfMessage>(&mut node, "/tf", tf_qos(false)).unwrap();
        let tf_static = advertise::<TfMessage>(&mut node, "/tf_static", tf_qos(true)).unwrap();
        let ranges = range_topics
            .iter()
            .map(|t| {
                let p = advertise::<ros_wire::Range>(&mut node, t, sensor_qos(true)).unwrap();
                (t.to_string(), p)
            })
            .collect();
        let clouds = cloud_topics
            .iter()
            .map(|t| {
                let p = advertise::<WirePointCloud2>(&mut node, t, sensor_qos(true)).unwrap();
                (t.to_string(), p)
            })
            .collect();
        let odom = advertise::<ros_wire::Odometry>(&mut node, "/odom", sensor_qos(true)).unwrap();
        // The spinner keeps the node's view of matched readers, which the waits below use.
        let spinner = node.spinner().unwrap();
        std::thread::spawn(move || futures::executor::block_on(spinner.spin()));
        RustPeer {
            node,
            _context: context,
            scan,
            tf,
            tf_static,
            ranges,
            clouds,
            odom,
        }
    }

    fn wait_for_the_node(&self) {
        assert!(
            wait_until(Duration::from_secs(30), || {
                (!self.ranges.is_empty()
                    || !self.clouds.is_empty()
                    || self.scan.get_subscription_count(&self.node) > 0)
                    && self
                        .ranges
                        .iter()
                        .all(|(_, p)| p.get_subscription_count(&self.node) > 0)
                    && self
                        .clouds
                        .iter()
                        .all(|(_, p)| p.get_subscription_count(&self.node) > 0)
                    && self.tf.get_subscription_count(&self.node) > 0
                    && self.tf_static.get_subscription_count(&self.node) > 0
            }),
            "the node's subscriptions never matched"
        );
    }

    fn publish(&self, topic: &str, bytes: &[u8]) {
        match topic {
            "/scan" => self
                .scan
                .publish(msgs::from_cdr::<LaserScan>(bytes).unwrap())
                .unwrap(),
            "/tf" => self
                .tf
                .publish(msgs::from_cdr::<TfMessage>(bytes).unwrap())
                .unwrap(),
            "/tf_static" => self
                .tf_static
                .publish(msgs::from_cdr::<TfMessage>(bytes).unwrap())
                .unwrap(),
            "/odom" => self
                .odom
                .publish(msgs::from_cdr::<ros_wire::Odometry>(bytes).unwrap())
                .unwrap(),
            other => match (
                self.ranges.iter().find(|(t, _)| t == other),
                self.clouds.iter().find(|(t, _)| t == other),
            ) {
                (Some((_, p)), _) => p.publish(msgs::from_cdr(bytes).unwrap()).unwrap(),
                (None, Some((_, p))) => {
                    let cloud: WirePointCloud2 = msgs::from_cdr(bytes).unwrap();
                    // RustDDS's encoding says what the bag's does.
                    let ours = msgs::to_cdr(&cloud).unwrap();
                    assert_eq!(
                        cloud_msg::point_cloud2(&ours),
                        cloud_msg::point_cloud2(bytes)
                    );
                    p.publish(cloud).unwrap()
                }
                (None, None) => panic!("no publisher for {other}"),
            },
        }
        // A replay at a few hundred messages a second, not a flood.
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// What a map subscriber received, in arrival order.
#[derive(Default)]
struct Received {
    grids: Vec<OccupancyGrid>,
    updates: Vec<OccupancyGridUpdate>,
    /// Transforms from `map` received on `/tf` (a localizing node's corrections).
    corrections: Vec<ros_wire::TransformStamped>,
}

struct MapListener {
    grid: ros2_client::dds::Subscription<OccupancyGrid>,
    updates: Option<ros2_client::dds::Subscription<OccupancyGridUpdate>>,
    tf: ros2_client::dds::Subscription<TfMessage>,
    got: Received,
    last_message: Instant,
}

impl MapListener {
    fn new(peer: &mut RustPeer, with_updates: bool) -> MapListener {
        let grid = subscribe::<OccupancyGrid>(&mut peer.node, "/map", map_qos()).unwrap();
        let updates = with_updates.then(|| {
            subscribe::<OccupancyGridUpdate>(&mut peer.node, "/map_updates", map_updates_qos())
                .unwrap()
        });
        let tf = subscribe::<TfMessage>(&mut peer.node, "/tf", tf_qos(false)).unwrap();
        MapListener {
            grid,
            updates,
            tf,
            got: Received::default(),
            last_message: Instant::now(),
        }
    }

    fn poll(&mut self) {
        while let Ok(Some((g, _))) = self.grid.take() {
            self.got.grids.push(g);
            self.last_message = Instant::now();
        }
        if let Some(u) = &self.updates {
            while let Ok(Some((m, _))) = u.take() {
                self.got.updates.push(m);
                self.last_message = Instant::now();
            }
        }
        while let Ok(Some((m, _))) = self.tf.take() {
            let from_map = m
                .transforms
                .into_iter()
                .filter(|t| t.header.frame_id == "map");
            self.got.corrections.extend(from_map);
        }
    }

    /// Polls until nothing new has come for `quiet`, at most `limit`.
    fn settle(&mut self, quiet: Duration, limit: Duration) {
        let until = Instant::now() + limit;
        self.last_message = Instant::now();
        while Instant::now() < until && self.last_message.elapsed() < quiet {
            self.poll();
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

fn stamp_key(h: &msgs::Header) -> i64 {
    h.stamp
}

/// The grid a consumer holds after applying everything received in stamp order (a whole
/// grid after the updates of its own stamp, since it already holds them), checking that
/// each update lies inside the grid it applies to.
fn reconstruct(got: &Received) -> OccupancyGrid {
    enum Msg<'a> {
        Update(&'a OccupancyGridUpdate),
        Grid(&'a OccupancyGrid),
    }
    let mut all: Vec<(i64, u8, usize, Msg)> = Vec::new();
    for (i, u) in got.updates.iter().enumerate() {
        all.push((stamp_key(&u.header), 0, i, Msg::Update(u)));
    }
    for (i, g) in got.grids.iter().enumerate() {
        all.push((stamp_key(&g.header), 1, i, Msg::Grid(g)));
    }
    all.sort_by_key(|m| (m.0, m.1, m.2));
    let mut held: Option<OccupancyGrid> = None;
    for (_, _, _, m) in all {
        match m {
            Msg::Grid(g) => held = Some(g.clone()),
            Msg::Update(u) => {
                let g = held.as_mut().expect("an update before any grid");
                assert!(
                    grid::apply_update(g, u),
                    "update at ({}, {}) {}x{} outside the {}x{} grid",
                    u.x,
                    u.y,
                    u.width,
                    u.height,
                    g.info.width,
                    g.info.height
                );
            }
        }
    }
    held.expect("no grid received")
}

fn assert_same_map(received: &OccupancyGrid, expected: &OccupancyGrid) {
    assert_eq!(
        (received.info.width, received.info.height),
        (expected.info.width, expected.info.height)
    );
    assert_eq!(received.info.origin, expected.info.origin);
    assert_eq!(received.info.resolution, expected.info.resolution);
    let differ = received
        .data
        .iter()
        .zip(&expected.data)
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(differ, 0, "{differ} cells differ");
}

#[test]
fn rust_peer_replays_a_bag_and_reads_the_map_late_joiner_and_updates() {
    let dir = tempfile::tempdir().unwrap();
    let offline = named_prefix(dir.path(), "offline");
    map_offline(&offline, &[]);
    let (_, expected) = offline_grid(&offline);

    let live = named_prefix(dir.path(), "live");
    // A long period: whole grids go out only when the extent changes, so the late joiner
    // below can only have its grid from the transient-local history.
    let node = RosProcess::start(
        111,
        &[
            "--scan-qos",
            "reliable",
            "--publish-period",
            "1000",
            "--out",
            live.to_str().unwrap(),
        ],
    );
    let mut peer = RustPeer::new(111);
    let mut early = MapListener::new(&mut peer, true);
    peer.wait_for_the_node();
    let messages = bag_messages(&["/tf_static", "/tf", "/scan"]);
    let half = messages.len() / 2;
    for (topic, bytes) in &messages[..half] {
        peer.publish(topic, bytes);
        early.poll();
    }
    early.settle(Duration::from_secs(1), Duration::from_secs(20));
    let grids_so_far = early.got.grids.len();
    assert!(grids_so_far > 0, "no map after half the bag");

    let mut late = MapListener::new(&mut peer, false);
    assert!(
        wait_until(Duration::from_secs(20), || {
            late.poll();
            !late.got.grids.is_empty()
        }),
        "the late joiner got no transient-local map"
    );
    assert_eq!(
        late.got.grids.last(),
        early.got.grids.last(),
        "the late joiner's map is not the last one published"
    );

    for (topic, bytes) in &messages[half..] {
        peer.publish(topic, bytes);
        early.poll();
    }
    early.settle(Duration::from_millis(1500), Duration::from_secs(30));
    let out = node.stop();
    assert!(out.contains("mapped"), "{out}");

    let got = &early.got;
    let extents: std::collections::BTreeSet<_> = got
        .grids
        .iter()
        .map(|g| (g.info.width, g.info.height))
        .collect();
    assert!(extents.len() >= 2, "the extent never changed: {extents:?}");
    assert!(!got.updates.is_empty(), "no updates between whole maps");
    for g in &got.grids {
        assert_eq!(g.data.len(), (g.info.width * g.info.height) as usize);
        assert!(!g.header.frame_id.is_empty());
    }
    let reconstructed = reconstruct(got);
    assert_same_map(&reconstructed, &expected);
    assert_same_files(&live, &offline);
}

/// Replays `topics` of `bag` (besides tf) from a Rust peer into `conegrid ros` with
/// `flags` and checks that its files equal `conegrid map` of the bag with the same flags;
/// returns what the peer received and what the node printed at exit.
fn replay_matches_offline(
    domain: u16,
    bag: &Path,
    db3: &Path,
    range_topics: &[&str],
    flags: &[&str],
) -> (Received, String) {
    let dir = tempfile::tempdir().unwrap();
    let offline = named_prefix(dir.path(), "offline");
    let (offline_poses, live_poses) = (dir.path().join("offline.tum"), dir.path().join("live.tum"));
    let mut offline_flags = vec!["--poses-out", offline_poses.to_str().unwrap()];
    offline_flags.extend_from_slice(flags);
    map_bag_offline(bag, &offline, &offline_flags);
    let live = named_prefix(dir.path(), "live");
    let out = live.to_str().unwrap().to_string();
    let mut node_flags = vec!["--scan-qos", "reliable", "--out", &out];
    node_flags.extend(["--poses-out", live_poses.to_str().unwrap()]);
    node_flags.extend_from_slice(flags);
    let node = RosProcess::start(domain, &node_flags);
    let mut peer = RustPeer::with_ranges(domain, range_topics);
    let mut listener = MapListener::new(&mut peer, false);
    peer.wait_for_the_node();
    let mut wanted = vec!["/tf_static", "/tf"];
    if range_topics.is_empty() {
        wanted.push("/scan");
    }
    if flags.contains(&"--odom-topic") {
        wanted.push("/odom");
    }
    wanted.extend(range_topics);
    for (topic, bytes) in rosbag_rows::bag_messages(db3, &wanted) {
        peer.publish(&topic, &bytes);
        listener.poll();
    }
    listener.settle(Duration::from_millis(1500), Duration::from_secs(30));
    let printed = node.stop();
    listener.poll();
    // The poses first: where they part is where the maps do.
    let (live_rows, offline_rows) = (
        std::fs::read_to_string(&live_poses).unwrap(),
        std::fs::read_to_string(&offline_poses).unwrap(),
    );
    for (i, (l, o)) in live_rows.lines().zip(offline_rows.lines()).enumerate() {
        assert_eq!(l, o, "pose {i} differs, live then offline");
    }
    assert_eq!(live_rows.lines().count(), offline_rows.lines().count());
    assert_same_files(&live, &offline);
    (listener.got, printed)
}

/// `--mcap-out` on the live node: its recording, read back by the Python `mcap` package
/// (tests/foxglove/check_mcap.py, see tests/it/foxglove.rs), ends with the map the node
/// wrote, which is `map`'s of the bag.
#[test]
fn the_live_nodes_foxglove_recording_ends_with_its_map() {
    if !crate::foxglove::mcap_reader_or_skip("the_live_nodes_foxglove_recording_ends_with_its_map")
    {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let offline = named_prefix(dir.path(), "offline");
    map_offline(&offline, &[]);
    // Both `map` (first) and the node (last) are given the recording: the node's stays.
    let recording = dir.path().join("live.mcap");
    replay_matches_offline(
        141,
        &fixture_bag(),
        &fixture_db3(),
        &[],
        &["--mcap-out", recording.to_str().unwrap()],
    );
    crate::foxglove::assert_recording_ends_with(
        &recording,
        &offline.with_extension("npy"),
        Some("/map/grid,/map,/pose,/trajectory,/scan,/progress"),
        None,
    );
}

/// With `--costmap`, the live node's recording shows the costmap it publishes on
/// `/costmap` beside its map.
#[test]
fn the_live_nodes_recording_shows_its_costmap() {
    if !crate::foxglove::mcap_reader_or_skip("the_live_nodes_recording_shows_its_costmap") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let live = named_prefix(dir.path(), "live");
    let recording = dir.path().join("live.mcap");
    let out = live.to_str().unwrap().to_string();
    let node = RosProcess::start(
        143,
        &[
            "--scan-qos",
            "reliable",
            "--out",
            &out,
            "--costmap",
            "--mcap-out",
            recording.to_str().unwrap(),
        ],
    );
    let mut peer = RustPeer::with_ranges(143, &[]);
    let mut listener = MapListener::new(&mut peer, false);
    peer.wait_for_the_node();
    for (topic, bytes) in rosbag_rows::bag_messages(&fixture_db3(), &["/tf_static", "/tf", "/scan"])
    {
        peer.publish(&topic, &bytes);
        listener.poll();
    }
    listener.settle(Duration::from_millis(1500), Duration::from_secs(30));
    node.stop();
    crate::foxglove::assert_recording_ends_with(
        &recording,
        &live.with_extension("npy"),
        Some("/map/grid,/map,/costmap"),
        Some("live"),
    );
}

/// Sonar and IR cones: one sensor per Range frame, appearing as their messages come.
#[test]
fn range_topics_map_live_as_they_do_from_the_bag() {
    let topics = ["/sonar", "/ir_left", "/ir_right"];
    let mut flags = Vec::new();
    for t in topics {
        flags.extend(["--range-topic", t]);
    }
    let (Received { grids, .. }, _) = replay_matches_offline(
        115,
        &ranges_bag(),
        &ranges_bag().join("ranges_sqlite3.db3"),
        &topics,
        &flags,
    );
    assert!(!grids.is_empty());
}

/// `--match`: each scan localized against the map as it grows, as `map --match` does
/// from the bag (which closes no loop here, as the live node never does): the same
/// files, the grid in `map`, and the correction on `/tf` as `map` → `odom` after every
/// scan, stamped ahead of it.
#[test]
fn localization_maps_live_as_map_match_does_from_the_bag() {
    let (got, printed) = replay_matches_offline(
        118,
        &fixture_bag(),
        &fixture_db3(),
        &[],
        &["--match", "--no-loop-closure"],
    );
    assert!(!got.grids.is_empty());
    assert!(
        got.grids.iter().all(|g| g.header.frame_id == "map"),
        "{:?}",
        got.grids
            .iter()
            .map(|g| &g.header.frame_id)
            .collect::<Vec<_>>()
    );
    // "mapped N of M scans (matched a, b at odometry; c corrections on /tf as map → odom)"
    let number_after = |label: &str| -> u64 {
        let at = printed
            .find(label)
            .unwrap_or_else(|| panic!("{label:?} in {printed}"));
        let digits: String = printed[at + label.len()..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        digits.parse().unwrap()
    };
    let (mapped, matched) = (number_after("mapped "), number_after("(matched "));
    assert!(mapped > 10 && matched > mapped / 2, "{printed}");
    assert!(printed.contains("on /tf as map → odom"), "{printed}");
    assert!(
        got.corrections.len() as u64 >= mapped,
        "{} corrections",
        got.corrections.len()
    );
    let mut last = i64::MIN;
    for t in &got.corrections {
        assert_eq!(t.child_frame_id, "odom");
        let (v, q) = (t.transform.translation, t.transform.rotation);
        assert!(v.x.is_finite() && v.y.is_finite() && v.z == 0.0, "{t:?}");
        assert!((q.z * q.z + q.w * q.w - 1.0).abs() < 1e-9 && q.x == 0.0 && q.y == 0.0);
        // Stamps never go back (the last correction repeated keeps its stamp).
        assert!(t.header.stamp.nanos() >= last, "{t:?}");
        last = t.header.stamp.nanos();
    }
}

/// Poses from odometry and a given mount instead of tf, as `map --odom-topic --mount`.
#[test]
fn odometry_and_a_mount_give_the_poses_as_for_the_bag() {
    let (Received { grids, .. }, _) = replay_matches_offline(
        117,
        &fixture_bag(),
        &fixture_db3(),
        &[],
        &["--odom-topic", "/odom", "--mount", "-0.05,0,0"],
    );
    assert!(!grids.is_empty());
}

/// The synthetic 3-D lidar fixture: /points (13 clouds, the first before the first
/// pose), /points_broken (2 clouds without z), /scan, /tf, /tf_static.
fn clouds_bag() -> PathBuf {
    root().join("tests/fixtures/rosbag2/clouds_sqlite3")
}

/// What a replay calls after each message (topic, CDR bytes) and, with `None`, at the end.
type Inject<'a> = dyn FnMut(&RustPeer, Option<(&str, &[u8])>) + 'a;

/// Replays /tf_static, /tf and `cloud_topics` of the cloud fixture from a Rust peer into
/// `conegrid ros --cloud-topic ...` with reliable QoS and `flags`, and checks that its
/// files equal `conegrid map` of the bag with the same flags. `inject` is called after
/// each message with the peer, the topic and the bytes, and once more (with `None`) after
/// the last. Returns what the peer received and the node's exit summary (`--json`).
fn cloud_replay_matches_offline(
    domain: u16,
    cloud_topics: &[&str],
    flags: &[&str],
    inject: &mut Inject,
) -> (Received, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let mut both = Vec::new();
    for t in cloud_topics {
        both.extend(["--cloud-topic", t]);
    }
    both.extend_from_slice(flags);
    let offline = named_prefix(dir.path(), "offline");
    map_bag_offline(&clouds_bag(), &offline, &both);
    let live = named_prefix(dir.path(), "live");
    let out = live.to_str().unwrap().to_string();
    let mut node_flags = vec!["--scan-qos", "reliable", "--json", "--out", &out];
    node_flags.extend_from_slice(&both);
    let node = RosProcess::start(domain, &node_flags);
    let mut peer = RustPeer::with_topics(domain, &[], cloud_topics);
    let mut listener = MapListener::new(&mut peer, false);
    peer.wait_for_the_node();
    let mut wanted = vec!["/tf_static", "/tf"];
    wanted.extend(cloud_topics);
    let db3 = clouds_bag().join("clouds_sqlite3.db3");
    for (topic, bytes) in rosbag_rows::bag_messages(&db3, &wanted) {
        peer.publish(&topic, &bytes);
        inject(&peer, Some((&topic, &bytes)));
        listener.poll();
    }
    inject(&peer, None);
    listener.settle(Duration::from_millis(1500), Duration::from_secs(30));
    let printed = node.stop();
    listener.poll();
    let summary: serde_json::Value = serde_json::from_str(printed.trim())
        .unwrap_or_else(|e| panic!("{e}: the summary is not JSON: {printed}"));
    assert_same_files(&live, &offline);
    (listener.got, summary)
}

/// A lossless replay of a 3-D lidar's PointCloud2 topic maps, through the default cloud
/// model (heights above the local ground), to the files `map BAG --cloud-topic` writes.
#[test]
fn point_clouds_map_live_as_they_do_from_the_bag() {
    let (got, summary) =
        cloud_replay_matches_offline(130, &["/points"], &[], &mut |_: &RustPeer, _| {});
    // 13 clouds, the first before the first pose.
    assert_eq!(summary["clouds_received"], 13, "{summary}");
    assert_eq!(summary["clouds_mapped"], 12, "{summary}");
    assert_eq!(summary["skips"]["before_first_pose"], 1, "{summary}");
    assert_eq!(summary["scans_received"], 0, "{summary}");
    assert_eq!(summary["band_frame"], "base_link", "{summary}");
    assert_eq!(summary["fixed_frame"], "map", "{summary}");
    assert!(!got.grids.is_empty(), "no map published");
    assert!(got.grids.iter().all(|g| g.header.frame_id == "map"));
}

/// A cloud whose bytes do not decode under the PointCloud2 name: a header and a height,
/// then nothing.
#[derive(Serialize, Debug)]
struct TruncatedCloud {
    header: Header,
    height: u32,
}

impl RosType for TruncatedCloud {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "PointCloud2";
}

/// Clouds with no z (the fixture's /points_broken), one whose data is shorter than its
/// rows, and one that does not decode are skipped and counted, the first named with its
/// topic and field; the node goes on, and its map is `map`'s of the same bag with the
/// same cloud flags (a height band in the band frame, clearing outside it).
#[test]
fn bad_clouds_are_skipped_and_counted_and_the_map_is_unchanged() {
    let mut short_sent = false;
    // The foreign writer and its participant, kept to the end of the test (the delivery
    // must not race their teardown).
    let mut vandal = None;
    let (_, summary) = cloud_replay_matches_offline(
        131,
        &["/points", "/points_broken"],
        &["--height-band", "0.2,2.0", "--outside-band", "clear"],
        &mut |peer: &RustPeer, message: Option<(&str, &[u8])>| match message {
            // After the first broken cloud, from the same writer (so in order), one whose
            // sizes do not add up, stamped just after it.
            Some(("/points_broken", bytes)) if !short_sent => {
                let mut short: WirePointCloud2 = msgs::from_cdr(bytes).unwrap();
                short.fields.push(WirePointField {
                    name: "z".into(),
                    offset: 4,
                    datatype: cloud_msg::FLOAT32,
                    count: 1,
                });
                short.data.truncate(short.data.len() - 1);
                short.header.stamp = Time::from_nanos(short.header.stamp.nanos() + 1);
                let (_, p) = peer
                    .clouds
                    .iter()
                    .find(|(t, _)| t == "/points_broken")
                    .unwrap();
                p.publish(short).unwrap();
                short_sent = true;
            }
            // Last, bytes that do not decode, from a foreign writer on its own
            // participant (one type per topic name).
            None => {
                let context = context(131, true).unwrap();
                let mut node = plain_node(&context, "vandal").unwrap();
                let w = advertise::<TruncatedCloud>(&mut node, "/points_broken", sensor_qos(true))
                    .unwrap();
                let spinner = node.spinner().unwrap();
                std::thread::spawn(move || futures::executor::block_on(spinner.spin()));
                assert!(wait_until(Duration::from_secs(30), || {
                    w.get_subscription_count(&node) > 0
                }));
                w.publish(TruncatedCloud {
                    header: Header::default(),
                    height: 1,
                })
                .unwrap();
                vandal = Some((context, node, w));
            }
            _ => {}
        },
    );
    let skips = &summary["skips"];
    assert_eq!(skips["bad_cloud_layout"], 3, "{summary}");
    assert_eq!(skips["undecodable"], 1, "{summary}");
    assert_eq!(
        summary["first_cloud_error"],
        "topic /points_broken message 1: field z missing; the cloud's fields are x, y",
        "{summary}"
    );
    assert_eq!(summary["clouds_received"], 13 + 2 + 2, "{summary}");
    assert_eq!(summary["clouds_mapped"], 12, "{summary}");
    assert_eq!(summary["clouds_refused"], 0, "{summary}");
    drop(vandal);
}

/// With --window, the grid is the local map around the robot (nav2's rolling local
/// costmap) in the fixed frame: its extent is the window's, and the files at exit equal
/// `map --window` of the bag.
#[test]
fn the_rolling_window_is_published_as_the_local_map() {
    let res = 0.02;
    let (Received { grids, .. }, _) = replay_matches_offline(
        116,
        &fixture_bag(),
        &fixture_db3(),
        &[],
        &["--window", "3,3", "--resolution", "0.02"],
    );
    assert!(!grids.is_empty());
    // The robot's tile and, on each side, enough whole tiles to reach half the window.
    let tiles = 1 + 2 * (1.5f64 / (64.0 * res)).ceil() as u32;
    for g in &grids {
        assert_eq!((g.info.width, g.info.height), (64 * tiles, 64 * tiles));
        assert_eq!(g.header.frame_id, "odom");
    }
    // (The fixture's robot stands still, so the window does not move here; the library's
    // window tests cover that.)
}

/// Bad flags and a bad ROS_DOMAIN_ID fail before the node joins any domain, naming what
/// is wrong.
#[test]
fn bad_settings_are_refused_with_the_reason() {
    let run = |args: &[&str], domain: &str| {
        let o = Command::new(env!("CARGO_BIN_EXE_conegrid"))
            .arg("ros")
            .args(args)
            .env("ROS_DOMAIN_ID", domain)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?} was accepted");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    assert!(run(&[], "999").contains("ROS_DOMAIN_ID"));
    assert!(run(&[], "seven").contains("ROS_DOMAIN_ID"));
    assert!(run(&["--scan-qos", "lossy"], "0").contains("--scan-qos"));
    assert!(run(&["--publish-period", "0"], "0").contains("--publish-period"));
    assert!(run(&["--max-range=-1"], "0").contains("--max-range"));
    assert!(run(&["--out", "/nonexistent-dir/map"], "0").contains("does not exist"));
    let clouds_and = |more: &[&str]| {
        let mut a = vec!["--cloud-topic", "/points"];
        a.extend_from_slice(more);
        run(&a, "0")
    };
    assert!(clouds_and(&["--scan-topic", "/scan"]).contains("either scans"));
    assert!(clouds_and(&["--range-topic", "/sonar"]).contains("either scans"));
    assert!(clouds_and(&["--match"]).contains("--match"));
    assert!(clouds_and(&["--poses-out", "/tmp/p.tum"]).contains("--poses-out"));
    assert!(clouds_and(&["--height-band", "2,1"]).contains("--height-band"));
}

/// The python3 that runs the Cyclone peer; fails, not skips, without cyclonedds.
fn python_with_cyclonedds() -> &'static str {
    let ok = Command::new("python3")
        .args(["-c", "import cyclonedds.domain"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "these tests need Eclipse Cyclone DDS for Python: `python3 -m pip install cyclonedds`"
    );
    "python3"
}

fn peer_meta(prefix: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path_with(prefix, "json")).unwrap()).unwrap()
}

fn read_peer_grid(prefix: &Path) -> OccupancyGrid {
    let meta = peer_meta(prefix);
    let data: Vec<i8> = std::fs::read(path_with(prefix, "bin"))
        .unwrap()
        .into_iter()
        .map(|b| b as i8)
        .collect();
    OccupancyGrid {
        header: msgs::Header {
            stamp: 0,
            frame_id: meta["frame_id"].as_str().unwrap().to_string(),
        },
        info: msgs::MapMetaData {
            map_load_time: 0,
            resolution: meta["resolution"].as_f64().unwrap() as f32,
            width: meta["width"].as_u64().unwrap() as u32,
            height: meta["height"].as_u64().unwrap() as u32,
            origin: msgs::Transform3 {
                translation: [
                    meta["origin"][0].as_f64().unwrap(),
                    meta["origin"][1].as_f64().unwrap(),
                    0.0,
                ],
                ..msgs::Transform3::IDENTITY
            },
        },
        data,
    }
}

/// Cyclone publishes the fixture, conegrid maps it, Cyclone receives `rt/map`; returns
/// the received grid, the offline one and what else the peer wrote (`corrections`: the
/// `map` → X transforms it received on `rt/tf`).
/// `settle`: seconds without a new map after the replay before the peer takes the last.
fn cyclone_round_trip(
    domain: u16,
    flags: &[&str],
    settle: &str,
) -> (OccupancyGrid, OccupancyGrid, serde_json::Value) {
    let python = python_with_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let offline = named_prefix(dir.path(), "offline");
    map_offline(&offline, flags);
    let (_, expected) = offline_grid(&offline);
    let live = named_prefix(dir.path(), "live");
    let mut node_flags = vec!["--scan-qos", "reliable", "--out", live.to_str().unwrap()];
    node_flags.extend_from_slice(flags);
    let node = RosProcess::start(domain, &node_flags);
    let received = dir.path().join("received");
    let peer = Command::new(python)
        .arg(root().join("tests/ros/cyclone_peer.py"))
        .args(["--domain", &domain.to_string(), "--timeout", "120"])
        .args(["--settle", settle])
        .arg("--bag")
        .arg(fixture_db3())
        .arg("--out")
        .arg(&received)
        .current_dir(root().join("tests/ros"))
        .output()
        .unwrap();
    assert!(
        peer.status.success(),
        "cyclone peer: {}{}",
        String::from_utf8_lossy(&peer.stdout),
        String::from_utf8_lossy(&peer.stderr)
    );
    node.stop();
    assert_same_files(&live, &offline);
    (read_peer_grid(&received), expected, peer_meta(&received))
}

#[test]
fn cyclone_dds_peer_publishes_the_bag_and_receives_the_same_map() {
    let (received, expected, _) = cyclone_round_trip(112, &[], "2");
    assert_same_map(&received, &expected);
    assert!(!received.header.frame_id.is_empty());
}

/// With `--match`, Cyclone receives the map in `map` and the correction `map` → `odom` on
/// `rt/tf`; the last one is the matched pose of the last scan composed with the inverse of
/// its odometry pose, both as `map BAG --poses-out` gives them.
#[test]
fn cyclone_dds_peer_receives_the_map_to_odom_correction_on_tf() {
    let flags = ["--match", "--no-loop-closure"];
    let (received, expected, meta) = cyclone_round_trip(119, &flags, "2");
    assert_same_map(&received, &expected);
    assert_eq!(received.header.frame_id, "map");
    let corrections = meta["corrections"].as_array().unwrap();
    assert!(!corrections.is_empty(), "no map -> odom transform on rt/tf");
    let dir = tempfile::tempdir().unwrap();
    let poses = |name: &str, extra: &[&str]| {
        let tum = dir.path().join(format!("{name}.tum"));
        let mut f = vec!["--poses-out", tum.to_str().unwrap()];
        f.extend_from_slice(extra);
        map_offline(&named_prefix(dir.path(), name), &f);
        conegrid::io::trajectory::read_tum(&tum).unwrap()
    };
    let (odometry, matched) = (poses("odometry", &[]), poses("matched", &flags));
    let (o, m) = (odometry.last().unwrap(), matched.last().unwrap());
    assert_eq!(o.time, m.time);
    let want = m
        .pose
        .compose(&conegrid::scan::between(&o.pose, &Default::default()));
    let last = corrections.last().unwrap().as_array().unwrap();
    let num = |i: usize| last[i].as_f64().unwrap();
    assert_eq!(last[0], "odom");
    let yaw = 2.0 * num(8).atan2(num(9));
    assert!(
        (num(3) - want.x).abs() < 1e-6
            && (num(4) - want.y).abs() < 1e-6
            && conegrid::scan::wrap_angle(yaw - want.theta).abs() < 1e-6,
        "received {last:?}, want {want:?}"
    );
    // Stamped 0.2 s after the last scan.
    let stamp = num(1) + num(2) * 1e-9;
    assert!(
        (stamp - (m.time + 0.2)).abs() < 1e-5,
        "{stamp} vs {}",
        m.time
    );
}

/// Cyclone DDS publishes a 3-D lidar's clouds as a driver does (best effort, keep last 5)
/// with tf; the node, with its default sensor QoS, maps them and Cyclone receives the map
/// with the wall where the peer's points were, free space before it and nothing known
/// behind. Best effort may drop clouds: the node's count is checked against what was sent,
/// never assumed equal.
#[test]
fn cyclone_dds_lidar_driver_publishes_clouds_and_receives_the_wall() {
    let python = python_with_cyclonedds();
    let domain = 132;
    let node = RosProcess::start(
        domain,
        &[
            "--cloud-topic",
            "/points",
            "--height-band",
            "0.2,2.0",
            "--json",
        ],
    );
    let dir = tempfile::tempdir().unwrap();
    let received = dir.path().join("received");
    let peer = Command::new(python)
        .arg(root().join("tests/ros/cyclone_cloud_peer.py"))
        .args(["--domain", &domain.to_string(), "--timeout", "60"])
        .arg("--out")
        .arg(&received)
        .current_dir(root().join("tests/ros"))
        .output()
        .unwrap();
    assert!(
        peer.status.success(),
        "cyclone peer: {}{}",
        String::from_utf8_lossy(&peer.stdout),
        String::from_utf8_lossy(&peer.stderr)
    );
    let summary: serde_json::Value = serde_json::from_str(node.stop().trim()).unwrap();
    let meta = peer_meta(&received);
    let sent = meta["sent"].as_u64().unwrap();
    let got = summary["clouds_received"].as_u64().unwrap();
    eprintln!(
        "best effort delivered {got} of {sent} clouds ({} dropped)",
        sent - got.min(sent)
    );
    assert!(got >= 1 && got <= sent, "{got} of {sent}: {summary}");
    // tf is reliable and brackets every cloud: each one received is mapped.
    assert_eq!(summary["clouds_mapped"], got, "{summary}");
    assert_eq!(summary["undecodable_messages"], 0, "{summary}");
    assert_eq!(summary["skips"]["undecodable"], 0, "{summary}");
    assert_eq!(summary["band_frame"], "base_link", "{summary}");

    let grid = read_peer_grid(&received);
    assert_eq!(grid.header.frame_id, "odom");
    let res = f64::from(grid.info.resolution);
    let (ox, oy) = (
        grid.info.origin.translation[0],
        grid.info.origin.translation[1],
    );
    let cell = |x: f64, y: f64| -> Option<i8> {
        let (c, r) = (((x - ox) / res).floor(), ((y - oy) / res).floor());
        let inside = c >= 0.0
            && r >= 0.0
            && c < f64::from(grid.info.width)
            && r < f64::from(grid.info.height);
        inside.then(|| grid.data[r as usize * grid.info.width as usize + c as usize])
    };
    let points = meta["points"].as_array().unwrap();
    assert_eq!(points.len(), 41 * 4);
    for p in points {
        let (x, y) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        let v = cell(x, y).unwrap_or_else(|| panic!("({x}, {y}) is outside the map"));
        assert!(v > 50, "the wall at ({x}, {y}) is {v}, not occupied");
    }
    let (rx, ry) = (
        meta["robot"][0].as_f64().unwrap(),
        meta["robot"][1].as_f64().unwrap(),
    );
    for d in [0.5, 1.0, 1.5] {
        let v = cell(rx + d, ry).expect("inside");
        assert!(
            (0..50).contains(&v),
            "{d} m ahead of the lidar is {v}, not free"
        );
    }
    // Behind the wall nothing was seen.
    assert!(matches!(cell(rx + 2.5, ry), None | Some(-1)));
}

#[test]
fn a_map_of_more_than_2000_by_2000_cells_crosses_to_cyclone() {
    let (received, expected, _) =
        cyclone_round_trip(113, &["--resolution", "0.007", "--no-return", "clear"], "8");
    assert!(
        received.info.width >= 2000 && received.info.height >= 2000,
        "only {} x {} cells",
        received.info.width,
        received.info.height
    );
    assert_same_map(&received, &expected);
}

/// The CDR bytes of every message type, against Cyclone DDS's serializer (an
/// implementation independent of RustDDS and of conegrid's bag decoder).
#[test]
fn cdr_layouts_match_cyclone_dds() {
    use msgs::{MapMetaData, Transform3};
    use ros_wire::*;
    let python = python_with_cyclonedds();
    let o = Command::new(python)
        .arg(root().join("tests/ros/cdr_samples.py"))
        .current_dir(root().join("tests/ros"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cyclone: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let hex = |name: &str| -> Vec<u8> {
        let h = cyclone[name].as_str().unwrap();
        (0..h.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&h[i..i + 2], 16).unwrap())
            .collect()
    };
    fn check<T>(name: &str, ours: &T, theirs: &[u8])
    where
        T: Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug + RosType,
    {
        assert_eq!(
            msgs::to_cdr(ours).unwrap(),
            theirs,
            "{name}: our bytes differ from Cyclone's"
        );
        assert_eq!(
            &msgs::from_cdr::<T>(theirs).unwrap(),
            ours,
            "{name}: Cyclone's bytes decode differently"
        );
    }
    let h = |sec, nanosec, frame: &str| Header {
        stamp: Time { sec, nanosec },
        frame_id: frame.into(),
    };
    let v = |x, y, z| Vector3 { x, y, z };
    let ident = Quaternion::default();
    let scan = LaserScan {
        header: h(1663967375, 548411329, "base_scan"),
        angle_min: -3.125,
        angle_max: 3.125,
        angle_increment: 0.0175,
        time_increment: 0.0001,
        scan_time: 0.2,
        range_min: 0.12,
        range_max: 12.0,
        ranges: vec![1.5, f32::INFINITY, 0.25],
        intensities: vec![7.0],
    };
    check("LaserScan", &scan, &hex("LaserScan"));
    // The bag reader's own decoder reads the same bytes the same way.
    let decoded = conegrid::rosmsg::msgs::laser_scan(&hex("LaserScan")).unwrap();
    assert_eq!(decoded.header.frame_id, scan.header.frame_id);
    assert_eq!(decoded.header.stamp, scan.header.stamp.nanos());
    assert_eq!(
        [
            decoded.angle_min,
            decoded.angle_max,
            decoded.angle_increment
        ],
        [scan.angle_min, scan.angle_max, scan.angle_increment]
    );
    assert_eq!(
        [decoded.time_increment, decoded.scan_time],
        [scan.time_increment, scan.scan_time]
    );
    assert_eq!(
        [decoded.range_min, decoded.range_max],
        [scan.range_min, scan.range_max]
    );
    assert_eq!(decoded.ranges, scan.ranges);
    assert_eq!(decoded.intensity_count, scan.intensities.len());
    let range = Range {
        header: h(7, 9, "sonar_0"),
        radiation_type: 1,
        field_of_view: 0.5,
        min_range: 0.02,
        max_range: 4.0,
        range: 1.25,
    };
    check("Range", &range, &hex("Range"));
    let tf = TfMessage {
        transforms: vec![
            TransformStamped {
                header: h(5, 6, "odom"),
                child_frame_id: "base_footprint".into(),
                transform: Transform {
                    translation: v(1.0, 2.0, 0.0),
                    rotation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: 0.3826834,
                        w: 0.9238795,
                    },
                },
            },
            TransformStamped {
                header: h(5, 7, "base_link"),
                child_frame_id: "laser".into(),
                transform: Transform {
                    translation: v(-0.1, 0.0, 0.2),
                    rotation: ident,
                },
            },
        ],
    };
    check("TFMessage", &tf, &hex("TFMessage"));
    // The node publishes the library's own TFMessage: the same bytes.
    let lh = |sec: i64, nanosec: i64, frame: &str| msgs::Header {
        stamp: sec * 1_000_000_000 + nanosec,
        frame_id: frame.into(),
    };
    let place = |translation: [f64; 3], rotation: [f64; 4]| Transform3 {
        translation,
        rotation,
    };
    let ours = msgs::TfMessage {
        transforms: vec![
            msgs::TransformStamped {
                header: lh(5, 6, "odom"),
                child_frame_id: "base_footprint".into(),
                transform: place([1.0, 2.0, 0.0], [0.0, 0.0, 0.3826834, 0.9238795]),
            },
            msgs::TransformStamped {
                header: lh(5, 7, "base_link"),
                child_frame_id: "laser".into(),
                transform: place([-0.1, 0.0, 0.2], [0.0, 0.0, 0.0, 1.0]),
            },
        ],
    };
    check("TFMessage", &ours, &hex("TFMessage"));
    let mut pose_cov = Covariance::default();
    let mut twist_cov = Covariance::default();
    for i in 0..36 {
        pose_cov.0[i] = i as f64 * 0.5;
        twist_cov.0[i] = -0.25 * i as f64;
    }
    let odom = Odometry {
        header: h(3, 4, "odom"),
        child_frame_id: "base_link".into(),
        pose: PoseWithCovariance {
            pose: Pose {
                translation: v(1.25, -2.5, 0.0),
                rotation: ident,
            },
            covariance: pose_cov,
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: v(0.3, 0.0, 0.0),
                angular: v(0.0, 0.0, 0.1),
            },
            covariance: twist_cov,
        },
    };
    check("Odometry", &odom, &hex("Odometry"));
    let info = MapMetaData {
        map_load_time: 11_000_000_012,
        resolution: 0.05,
        width: 3,
        height: 2,
        origin: place([-1.5, 2.25, 0.0], [0.0, 0.0, 0.0, 1.0]),
    };
    check("MapMetaData", &info, &hex("MapMetaData"));
    let grid = OccupancyGrid {
        header: lh(11, 12, "map"),
        info,
        data: vec![-1, 0, 100, 50, -1, 7],
    };
    check("OccupancyGrid", &grid, &hex("OccupancyGrid"));
    let update = OccupancyGridUpdate {
        header: lh(11, 13, "map"),
        x: 64,
        y: 128,
        width: 2,
        height: 1,
        data: vec![100, -1],
    };
    check("OccupancyGridUpdate", &update, &hex("OccupancyGridUpdate"));
    // PointCloud2: the node decodes Cyclone's bytes with the bag reader's decoder.
    let field = |name: &str, offset, datatype| WirePointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    };
    let mut data = Vec::new();
    for (xyz, ring) in [([1.5f32, -2.25, 0.5], 3u16), ([4.0, 0.125, -1.0], 7)] {
        for v in xyz {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&ring.to_le_bytes());
        data.extend_from_slice(&[0, 0]);
    }
    let wire = WirePointCloud2 {
        header: h(21, 22, "os_lidar"),
        height: 1,
        width: 2,
        fields: vec![
            field("x", 0, cloud_msg::FLOAT32),
            field("y", 4, cloud_msg::FLOAT32),
            field("z", 8, cloud_msg::FLOAT32),
            field("ring", 12, cloud_msg::UINT16),
        ],
        is_bigendian: false,
        point_step: 16,
        row_step: 32,
        data,
        is_dense: true,
    };
    check("PointCloud2", &wire, &hex("PointCloud2"));
    let cloud = cloud_msg::point_cloud2(&hex("PointCloud2")).unwrap();
    assert_eq!(cloud.header.stamp, 21_000_000_022);
    assert_eq!(cloud.header.frame_id, "os_lidar");
    assert_eq!(
        cloud
            .fields
            .iter()
            .map(|f| (f.name.as_str(), f.offset, f.datatype))
            .collect::<Vec<_>>(),
        [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("ring", 12, 4)]
    );
    assert_eq!(
        (cloud.point_step, cloud.row_step, cloud.is_dense),
        (16, 32, true)
    );
    assert_eq!(
        cloud.points().unwrap(),
        [[1.5, -2.25, 0.5], [4.0, 0.125, -1.0]]
    );
    assert_eq!(
        msgs::dds_type_name::<cloud_msg::PointCloud2>(),
        "sensor_msgs::msg::dds_::PointCloud2_"
    );
}

/// A LaserScan cut short after its angles: what a corrupt or foreign publisher might send
/// under the LaserScan type name.
#[derive(Serialize, Debug)]
struct TruncatedScan {
    header: Header,
    angle_min: f32,
}

impl RosType for TruncatedScan {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "LaserScan";
}

/// A LaserScan whose `ranges` claims far more elements than the message holds.
#[derive(Serialize, Debug)]
struct OverlongScan {
    header: Header,
    angles_and_limits: [f32; 7],
    ranges_count: u32,
    only_one_range: f32,
}

impl RosType for OverlongScan {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "LaserScan";
}

#[test]
fn bad_data_on_the_wire_is_counted_and_skipped_and_the_map_is_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let offline = named_prefix(dir.path(), "offline");
    map_offline(&offline, &[]);
    let live = named_prefix(dir.path(), "live");
    let node = RosProcess::start(
        114,
        &[
            "--scan-qos",
            "reliable",
            "--json",
            "--out",
            live.to_str().unwrap(),
        ],
    );
    let mut peer = RustPeer::new(114);
    // Foreign writers for the malformed scans, on their own participant (a participant
    // holds one type per topic name).
    let bad_context = context(114, true).unwrap();
    let mut bad_node = plain_node(&bad_context, "vandal").unwrap();
    let truncated = advertise::<TruncatedScan>(&mut bad_node, "/scan", sensor_qos(true)).unwrap();
    let bad_context2 = context(114, true).unwrap();
    let mut bad_node2 = plain_node(&bad_context2, "vandal2").unwrap();
    let overlong = advertise::<OverlongScan>(&mut bad_node2, "/scan", sensor_qos(true)).unwrap();
    let spinners = [bad_node.spinner().unwrap(), bad_node2.spinner().unwrap()];
    for s in spinners {
        std::thread::spawn(move || futures::executor::block_on(s.spin()));
    }
    peer.wait_for_the_node();
    assert!(wait_until(Duration::from_secs(30), || {
        truncated.get_subscription_count(&bad_node) > 0
            && overlong.get_subscription_count(&bad_node2) > 0
    }));
    let mut listener = MapListener::new(&mut peer, false);

    let messages = bag_messages(&["/tf_static", "/tf", "/scan"]);
    let scans: Vec<LaserScan> = messages
        .iter()
        .filter(|(t, _)| t == "/scan")
        .map(|(_, b)| msgs::from_cdr(b).unwrap())
        .collect();
    let mut scans_sent = 0;
    for (i, (topic, bytes)) in messages.iter().enumerate() {
        peer.publish(topic, bytes);
        if topic == "/scan" {
            scans_sent += 1;
        }
        if i == messages.len() / 2 {
            // Malformed bytes.
            truncated
                .publish(TruncatedScan {
                    header: scans[0].header.clone(),
                    angle_min: 0.0,
                })
                .unwrap();
            overlong
                .publish(OverlongScan {
                    header: scans[0].header.clone(),
                    angles_and_limits: [0.0, 1.0, 0.1, 0.0, 0.0, 0.1, 10.0],
                    ranges_count: 1_000_000,
                    only_one_range: 1.0,
                })
                .unwrap();
            // A pose that is not a pose, stamped as the last tf sent (an old stamp would
            // also be a jump back in time).
            let mut nan: TfMessage = messages[..=i]
                .iter()
                .rev()
                .find(|(t, _)| t == "/tf")
                .map(|(_, b)| msgs::from_cdr(b).unwrap())
                .unwrap();
            for t in &mut nan.transforms {
                t.transform.translation.x = f64::NAN;
            }
            peer.tf.publish(nan).unwrap();
            // A frame no tf names, and an old scan again (stamps going back by less than
            // a jump in time: a late scan).
            let mut lost = scans[scans_sent - 1].clone();
            lost.header.frame_id = "nowhere".into();
            lost.header.stamp = Time::from_nanos(lost.header.stamp.nanos() + 1);
            peer.scan.publish(lost).unwrap();
            peer.scan.publish(scans[scans_sent - 4].clone()).unwrap();
        }
        listener.poll();
    }
    // Last, a scan whose tf never comes: stamped after every tf sample.
    let mut future = scans.last().unwrap().clone();
    future.header.stamp.sec += 1;
    peer.scan.publish(future).unwrap();
    listener.settle(Duration::from_millis(1500), Duration::from_secs(30));
    let out = node.stop();
    let summary: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    // The malformed scans reach the bag reader's decoder, which counts them as it counts
    // a bag's; RustDDS hands every sample over.
    assert_eq!(summary["undecodable_messages"], 0, "{summary}");
    let skips = &summary["skips"];
    let count = |k: &str| {
        skips[k]
            .as_u64()
            .unwrap_or_else(|| panic!("no {k} in {summary}"))
    };
    assert_eq!(count("undecodable"), 2, "{summary}");
    assert_eq!(count("late"), 1, "{summary}");
    assert_eq!(count("no_tf_path") + count("tf_timeout"), 1, "{summary}");
    assert!(count("invalid_transforms") >= 1, "{summary}");
    assert!(count("after_last_pose") >= 1, "{summary}");
    assert!(summary["scans_mapped"].as_u64().unwrap() > 0, "{summary}");
    // None of it reached the map.
    assert_same_files(&live, &offline);
}

/// The Fast DDS peer (tests/fastdds: fastddsgen's type support for the ROS 2 types, a
/// replayer and a late joiner), built once per target directory with cmake; fails, not
/// skips, without Fast DDS.
fn fastdds_peer() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let build = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fastdds_peer");
            let source = root().join("tests/fastdds");
            let run = |args: &[&std::ffi::OsStr]| {
                let o = Command::new("cmake").args(args).output();
                let o = o.expect("these tests need cmake, g++, libfastrtps-dev and fastddsgen");
                assert!(
                    o.status.success(),
                    "building the Fast DDS peer (apt-get install cmake g++ libfastrtps-dev \
                     fastddsgen): {}{}",
                    String::from_utf8_lossy(&o.stdout),
                    String::from_utf8_lossy(&o.stderr)
                );
            };
            run(&[
                "-S".as_ref(),
                source.as_os_str(),
                "-B".as_ref(),
                build.as_os_str(),
                "-DCMAKE_BUILD_TYPE=Release".as_ref(),
            ]);
            run(&["--build".as_ref(), build.as_os_str()]);
            build.join("fastdds_peer")
        })
        .clone()
}

/// The fixture's /tf_static, /tf and /scan as the Fast DDS replayer reads them: a byte
/// naming the topic, the length (u32, little-endian), the CDR bytes.
fn fastdds_records(path: &Path) -> u64 {
    let topics = ["/tf_static", "/tf", "/scan"];
    let mut bytes = Vec::new();
    let mut scans = 0;
    for (topic, data) in bag_messages(&topics) {
        let index = topics.iter().position(|t| *t == topic).unwrap();
        scans += u64::from(index == 2);
        bytes.push(index as u8);
        bytes.extend_from_slice(&(data.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&data);
    }
    std::fs::write(path, bytes).unwrap();
    scans
}

/// Fast DDS, as it ships (Debian's libfastrtps 2.9, default socket buffers and QoS, a
/// loopback-only profile), replays the fixture to the node at 0.007 m, a grid of several
/// MB that goes out in fragments; then a stock reliable late joiner receives `/map` from
/// the node's transient-local keep-last-1 history, and then a stock best-effort one: each
/// gets exactly one grid, the last, equal to the offline map. The seconds from a joiner's
/// match to its grid are printed, measured, not asserted.
#[test]
fn fastdds_peer_replays_the_bag_and_late_joiners_get_exactly_the_last_map() {
    let peer = fastdds_peer();
    let profile = root().join("tests/fastdds/loopback.xml");
    let domain = 141;
    let dir = tempfile::tempdir().unwrap();
    let flags = ["--resolution", "0.007", "--no-return", "clear"];
    let offline = named_prefix(dir.path(), "offline");
    map_offline(&offline, &flags);
    let (_, expected) = offline_grid(&offline);
    let live = named_prefix(dir.path(), "live");
    let mut node_flags = vec!["--scan-qos", "reliable", "--json", "--out"];
    node_flags.push(live.to_str().unwrap());
    node_flags.extend_from_slice(&flags);
    let node = RosProcess::start(domain, &node_flags);
    let records = dir.path().join("records.bin");
    let scans = fastdds_records(&records);
    let peer_run = |args: &[&std::ffi::OsStr]| {
        let o = Command::new(&peer)
            .args(args)
            .args(["--domain", &domain.to_string()])
            .arg("--profile")
            .arg(&profile)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "fastdds peer {args:?}: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    };
    peer_run(&[
        "replay".as_ref(),
        "--messages".as_ref(),
        records.as_os_str(),
        // The node maps 7 mm scans slowly on a loaded host: with 3 s, a joiner was once
        // sent a grid from before the last scans.
        "--settle".as_ref(),
        "8".as_ref(),
    ]);
    for reliability in ["reliable", "best_effort"] {
        let received = dir.path().join(reliability);
        peer_run(&[
            "join".as_ref(),
            "--reliability".as_ref(),
            reliability.as_ref(),
            "--out".as_ref(),
            received.as_os_str(),
        ]);
        let meta = peer_meta(&received);
        eprintln!(
            "Fast DDS {reliability} late joiner: {} x {} grid {:.3} s after the match, {} \
             grids, {} lost",
            meta["width"],
            meta["height"],
            meta["match_to_first_s"],
            meta["samples"],
            meta["sample_lost"]
        );
        assert_eq!(meta["samples"], 1, "{reliability}: {meta}");
        let got = read_peer_grid(&received);
        assert!(
            got.data.len() > 64_000,
            "{} cells do not fragment",
            got.data.len()
        );
        assert_same_map(&got, &expected);
    }
    let summary: serde_json::Value = serde_json::from_str(node.stop().trim()).unwrap();
    assert_same_files(&live, &offline);
    assert_eq!(summary["scans_received"], scans, "{summary}");
    assert_eq!(summary["samples_lost"], 0, "{summary}");
}

/// SIGKILL at a random moment of a replay; the pid is the test's own child.
fn kill_hard(node: RosProcess) {
    let pid = node.child.id().to_string();
    let killed = Command::new("kill").args(["-KILL", &pid]).status().unwrap();
    assert!(killed.success());
    drop(node);
}

/// The seeded moments of the kill test: xorshift, so a failing kill can be replayed.
struct KillMoments(u64);

impl KillMoments {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % n.max(1)
    }
}

/// `ros --checkpoint`, killed with SIGKILL at 20 seeded random moments of a lossless
/// replay (with a 20 ms period, many of them while a checkpoint is being written): each
/// time, the checkpoint on disk loads (`map --resume`'s reader), its `last_scan_stamp`
/// never goes back, and the next node resumes from it (`--resume`, skipping what it
/// holds) while the whole replay is published again. The last node, not killed, writes
/// `--out`: the bytes of `conegrid map` of the bag, which is one uninterrupted run.
#[test]
fn killed_nodes_resume_from_their_checkpoints_to_the_bits_of_one_run() {
    const KILLS: u16 = 20;
    let dir = tempfile::tempdir().unwrap();
    let offline = named_prefix(dir.path(), "offline");
    map_offline(&offline, &[]);
    let checkpoint = named_prefix(dir.path(), "checkpoint");
    let live = named_prefix(dir.path(), "live");
    let messages = bag_messages(&["/tf_static", "/tf", "/scan"]);
    let mut moments = KillMoments(0x2545_f491_4f6c_dd1d);
    let (mut last_stamp, mut loaded) = (None, 0);
    let state_file = path_with(&checkpoint, "state.json");
    let ckpt = checkpoint.to_str().unwrap().to_string();
    for run in 0..=KILLS {
        let mut flags = vec!["--scan-qos", "reliable", "--checkpoint", &ckpt];
        flags.extend(["--checkpoint-period", "0.02", "--quiet"]);
        if state_file.exists() {
            flags.extend(["--resume", &ckpt]);
        }
        let out = live.to_str().unwrap().to_string();
        if run == KILLS {
            flags.extend(["--out", &out, "--json"]);
        }
        let domain = 160 + run;
        let node = RosProcess::start(domain, &flags);
        let peer = RustPeer::new(domain);
        peer.wait_for_the_node();
        let until = match run {
            KILLS => messages.len(),
            _ => moments.below(messages.len() as u64) as usize,
        };
        for (topic, bytes) in &messages[..until] {
            peer.publish(topic, bytes);
        }
        if run == KILLS {
            // Everything delivered (reliable) and mapped before the stop.
            std::thread::sleep(Duration::from_millis(1500));
            let printed = node.stop();
            let summary: serde_json::Value = serde_json::from_str(printed.trim()).unwrap();
            assert_eq!(summary["queue_dropped"], 0, "{summary}");
            break;
        }
        std::thread::sleep(Duration::from_millis(moments.below(150)));
        kill_hard(node);
        if state_file.exists() || mapfile::finish_interrupted_write(&checkpoint).unwrap() {
            let (_, state) = mapfile::read_map(&checkpoint)
                .unwrap_or_else(|e| panic!("kill {run}: the checkpoint does not load: {e}"));
            let stamp = state.last_scan_stamp.expect("a checkpoint holds its stamp");
            assert!(
                last_stamp <= Some(stamp),
                "kill {run}: the checkpoint went back from {last_stamp:?} to {stamp}"
            );
            last_stamp = Some(stamp);
            loaded += 1;
        }
    }
    eprintln!("{loaded} of {KILLS} kills left a checkpoint, the last at stamp {last_stamp:?}");
    assert!(loaded > 0, "no kill found a checkpoint on disk");
    assert_same_files(&live, &offline);
}

/// A checkpoint folder that cannot be written (here a link to it turned to a file, which
/// stops root too, where a read-only mode would not): the node keeps mapping, says so once
/// per failed period, leaves the last good checkpoint as it was, and writes again once
/// the folder is back.
#[test]
fn an_unwritable_checkpoint_folder_keeps_the_last_good_one_and_mapping_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let real = dir.path().join("real");
    std::fs::create_dir(&real).unwrap();
    let blocker = dir.path().join("not-a-folder");
    std::fs::write(&blocker, b"").unwrap();
    let link = dir.path().join("link");
    let point_link_at = |target: &Path| {
        let fresh = dir.path().join("link.new");
        let _ = std::fs::remove_file(&fresh);
        std::os::unix::fs::symlink(target, &fresh).unwrap();
        std::fs::rename(&fresh, &link).unwrap();
    };
    point_link_at(&real);
    let prefix = link.join("map");
    let in_real = real.join("map");
    let flags = [
        "--scan-qos",
        "reliable",
        "--checkpoint",
        prefix.to_str().unwrap(),
        "--checkpoint-period",
        "0.05",
        "--json",
    ];
    let mut node = RosProcess::start(150, &flags);
    let peer = RustPeer::new(150);
    peer.wait_for_the_node();
    let messages = bag_messages(&["/tf_static", "/tf", "/scan"]);
    let (first, rest) = messages.split_at(messages.len() / 3);
    let (second, third) = rest.split_at(rest.len() / 2);
    for (topic, bytes) in first {
        peer.publish(topic, bytes);
    }
    let state = path_with(&in_real, "state.json");
    assert!(
        wait_until(Duration::from_secs(30), || state.exists()),
        "no checkpoint"
    );
    // The files settle once the first third is mapped (an unchanged map is not written).
    std::thread::sleep(Duration::from_millis(800));
    let good: Vec<Vec<u8>> = OUTPUTS
        .iter()
        .map(|e| std::fs::read(path_with(&in_real, e)).unwrap())
        .collect();
    point_link_at(&blocker);
    for (topic, bytes) in second {
        peer.publish(topic, bytes);
    }
    node.wait_for_line("checkpoint not written", Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(500));
    for (e, before) in OUTPUTS.iter().zip(&good) {
        let now = std::fs::read(path_with(&in_real, e)).unwrap();
        assert!(&now == before, "the last good checkpoint's .{e} changed");
    }
    point_link_at(&real);
    for (topic, bytes) in third {
        peer.publish(topic, bytes);
    }
    node.wait_for_line("checkpoint written again", Duration::from_secs(30));
    let printed = node.stop();
    let summary: serde_json::Value = serde_json::from_str(printed.trim()).unwrap();
    // Kept mapping: every scan of the replay went in.
    assert_eq!(summary["scans_mapped"], 60, "{summary}");
    let failures = summary["checkpoint_failures"].as_u64().unwrap();
    assert!(failures >= 1, "{summary}");
    let (_, state) = mapfile::read_map(&in_real).unwrap();
    assert_eq!(
        state.scans_inserted, 60,
        "the last checkpoint holds every scan"
    );
}

/// `rosgraph_msgs/msg/Clock`, as `ros2 bag play --clock` publishes it.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
struct WireClock {
    clock: Time,
}

impl RosType for WireClock {
    const PACKAGE: &'static str = "rosgraph_msgs";
    const NAME: &'static str = "Clock";
}

/// `--use-sim-time`: the node reads `/clock`; a clock that goes back (the replay started
/// again from its start) is counted and told, and the node keeps mapping: the replay
/// published twice maps every scan of both.
#[test]
fn a_replay_restarted_on_clock_is_told_and_mapping_goes_on() {
    let mut node = RosProcess::start(151, &["--scan-qos", "reliable", "--use-sim-time", "--json"]);
    let mut peer = RustPeer::new(151);
    let clock = advertise::<WireClock>(&mut peer.node, "/clock", sensor_qos(true)).unwrap();
    peer.wait_for_the_node();
    assert!(
        wait_until(Duration::from_secs(30), || clock
            .get_subscription_count(&peer.node)
            > 0),
        "the node never subscribed to /clock"
    );
    let messages = bag_messages(&["/tf_static", "/tf", "/scan"]);
    for pass in 0..2 {
        for (topic, bytes) in &messages {
            if topic == "/scan" {
                let scan = msgs::from_cdr::<LaserScan>(bytes).unwrap();
                clock
                    .publish(WireClock {
                        clock: scan.header.stamp,
                    })
                    .unwrap();
            }
            peer.publish(topic, bytes);
        }
        if pass == 0 {
            std::thread::sleep(Duration::from_millis(500));
        }
    }
    node.wait_for_line("/clock went back", Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(1500));
    let summary: serde_json::Value = serde_json::from_str(node.stop().trim()).unwrap();
    assert_eq!(summary["clock_jumps_back"], 1, "{summary}");
    assert!(
        summary["clock_messages"].as_u64().unwrap() >= 100,
        "{summary}"
    );
    // Both passes mapped (the second after the assembler's own restart on the scans' stamps).
    assert!(summary["scans_mapped"].as_u64().unwrap() > 60, "{summary}");
}
