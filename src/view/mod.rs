//! Watching a map being made in Foxglove: a [`LiveView`] publishes the map, the robot's
//! pose and trajectory, the current scan or cloud, a costmap where there is one, and
//! progress, through Foxglove's own SDK (the `foxglove` crate) to a WebSocket server the
//! Foxglove app connects to, and records the same channels to an MCAP file for replay.
//!
//! It lives in the library, apart from the command line, so that `conegrid map` (logs,
//! bags, clouds) and `conegrid ros` share one set of channels and one throttle, and an
//! embedder gets the same view of its own mapper. The channels and their schemas are
//! listed in docs/foxglove.md; [`channels`] names them.
//!
//! Publishing never decides a cell: it reads the map the mapper made. It is throttled on
//! the wall clock so that watching costs a bounded share of the run: the map (a raster of
//! the whole observed area) at most every [`ViewOptions::map_interval`], and only while
//! the time spent publishing it (with the next publication's cost, estimated from the
//! last) stays within [`ViewOptions::map_share`] of the run so far; scans and poses at
//! most [`ViewOptions::frame_hz`] times a second. The map is published once more at the
//! end ([`LiveView::finish`]). Nothing is
//! encoded for a channel no client subscribes to and no recording takes.

mod ros_grid;

use crate::error::{Error, Result};
use crate::io::output::Streaming;
use crate::map::{Raster, DEFAULT_MAX_RASTER_CELLS};
use crate::scan::{Pose2, Scan};
use crate::sensor::{BeamLayout, Robot};
use crate::{Cloud, Mapper};
use foxglove::bytes::Bytes;
use foxglove::messages::packed_element_field::NumericType;
use foxglove::messages::{
    Grid, LaserScan, PackedElementField, PointCloud, Pose, PoseInFrame, PosesInFrame, Quaternion,
    Timestamp, Vector2, Vector3,
};
use foxglove::{Channel, Context, McapWriterHandle, RawChannel, Schema, WebSocketServerHandle};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The topics a [`LiveView`] publishes.
pub mod channels {
    /// `foxglove.Grid`: the map's cells, fields `log_odds` (int32, the `.npy` value) and
    /// `probability` (float32, NaN where unknown).
    pub const MAP_GRID: &str = "/map/grid";
    /// `nav_msgs/msg/OccupancyGrid` (ros2msg schema, CDR): the map as ROS consumers read it.
    pub const MAP: &str = "/map";
    /// `foxglove.PoseInFrame`: the robot base's pose at the latest scan.
    pub const POSE: &str = "/pose";
    /// `foxglove.PosesInFrame`: every pose so far.
    pub const TRAJECTORY: &str = "/trajectory";
    /// `foxglove.LaserScan`: the latest scan of a fan sensor, in the map frame.
    pub const SCAN: &str = "/scan";
    /// `foxglove.PointCloud`: the latest cloud, points in the sensor frame.
    pub const CLOUD: &str = "/cloud";
    /// `foxglove.Grid`: a costmap, field `cost` (uint8), when the caller has one.
    pub const COSTMAP: &str = "/costmap";
    /// JSON (`conegrid.Progress`): frames inserted, of how many, seconds, cell updates.
    pub const PROGRESS: &str = "/progress";
}

/// Where a [`LiveView`] publishes, and how often.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct ViewOptions {
    /// Host and port of the WebSocket server (port 0: any free port); `None`: no server.
    pub server: Option<(String, u16)>,
    /// Record the channels to this MCAP file (written to a temporary next to it and
    /// renamed into place by [`LiveView::finish`]); `None`: no recording.
    pub mcap: Option<PathBuf>,
    /// The frame the map and the poses are in.
    pub frame_id: String,
    /// The least time between two publications of the map.
    pub map_interval: Duration,
    /// The largest share of the wall-clock time that publishing the map may take.
    pub map_share: f64,
    /// The most scans (or clouds) and poses published per second.
    pub frame_hz: f64,
}

impl Default for ViewOptions {
    /// No server, no recording; the map frame `map`, the map at most twice a second and
    /// 2 % of the time, frames at 20 Hz.
    fn default() -> Self {
        ViewOptions {
            server: None,
            mcap: None,
            frame_id: "map".to_string(),
            map_interval: Duration::from_millis(500),
            map_share: 0.02,
            frame_hz: 20.0,
        }
    }
}

/// The default address of `--foxglove`: the Foxglove app's default connection.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:8765";

/// A costmap to show beside the map: one cost per cell (0 free .. 254 lethal, 255
/// unknown, nav2's convention), in [`Raster`] order (row 0 at the largest y).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CostGrid {
    /// Cell coordinates of the lower-left cell.
    pub origin_cell: (i32, i32),
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` costs, row-major.
    pub cells: Vec<u8>,
}

/// The cost assumed for the first publication, per unit of size (a map tile: 4096 cells
/// rasterized, encoded twice and compressed), before one has been measured: on the
/// high side, so that an early sparse map with a wide extent does not take a short
/// run's whole share at once.
const FIRST_SECONDS_PER_UNIT: f64 = 200e-6;

/// When a channel may publish next: not before `interval` has passed since its last
/// publication, and only while the time spent publishing, with the next publication's
/// estimated cost, stays within `share` of the time since the view started. A
/// publication's cost is estimated from the last one's, per unit of `size` (the map's
/// tiles), so a map that has grown is expected to cost more.
#[derive(Debug)]
struct Throttle {
    interval: Duration,
    share: f64,
    started: Instant,
    last: Option<Instant>,
    spent: f64,
    seconds_per_unit: f64,
}

impl Throttle {
    fn new(interval: Duration, share: f64) -> Throttle {
        Throttle {
            interval,
            share,
            started: Instant::now(),
            last: None,
            spent: 0.0,
            seconds_per_unit: FIRST_SECONDS_PER_UNIT,
        }
    }

    fn due(&self, now: Instant, size: usize) -> bool {
        if self
            .last
            .is_some_and(|last| now.duration_since(last) < self.interval)
        {
            return false;
        }
        let estimate = self.seconds_per_unit * size as f64;
        self.spent + estimate <= self.share * now.duration_since(self.started).as_secs_f64()
    }

    fn published(&mut self, started: Instant, size: usize) {
        let now = Instant::now();
        let cost = now.duration_since(started).as_secs_f64();
        self.spent += cost;
        self.seconds_per_unit = cost / size.max(1) as f64;
        self.last = Some(now);
    }
}

/// A live view of one mapping run (see the module docs).
pub struct LiveView {
    /// Held for the channels' sake: dropping the context disconnects them from the server
    /// and the recording.
    _context: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    recording: Option<(McapWriterHandle<BufWriter<File>>, Streaming)>,
    frame_id: String,
    resolution: f64,
    map_grid: Channel<Grid>,
    map_ros: Arc<RawChannel>,
    pose: Channel<PoseInFrame>,
    trajectory: Channel<PosesInFrame>,
    scan: Channel<LaserScan>,
    cloud: Channel<PointCloud>,
    costmap: Channel<Grid>,
    progress: Arc<RawChannel>,
    map_throttle: Throttle,
    frame_throttle: Throttle,
    poses: Vec<Pose2>,
    started: Instant,
    notes: Vec<String>,
}

/// An error of the Foxglove SDK, saying what was being done.
fn sdk_error(what: &str, e: foxglove::FoxgloveError) -> Error {
    Error::Config(format!("{what}: {e}"))
}

impl LiveView {
    /// Opens the recording and starts the server `options` ask for (either may be
    /// absent), for maps of `resolution` metres per cell.
    ///
    /// Errors: an MCAP path that cannot be written ([`Error::Io`]), a server that cannot
    /// listen on its address ([`Error::Config`], naming it), invalid options.
    pub fn start(options: &ViewOptions, resolution: f64) -> Result<LiveView> {
        if !(options.map_share > 0.0 && options.map_share <= 1.0) {
            return Err(Error::Config(format!(
                "the live view's map share must be in (0, 1], got {}",
                options.map_share
            )));
        }
        if !(options.frame_hz.is_finite() && options.frame_hz > 0.0) {
            return Err(Error::Config(format!(
                "the live view's frame rate must be a positive number of hertz, got {}",
                options.frame_hz
            )));
        }
        let context = Context::new();
        let recording = match &options.mcap {
            Some(path) => Some(start_recording(&context, path)?),
            None => None,
        };
        let server = match &options.server {
            Some((host, port)) => Some(
                foxglove::WebSocketServer::new()
                    .name("conegrid")
                    .bind(host.clone(), *port)
                    .context(&context)
                    .start_blocking()
                    .map_err(|e| {
                        sdk_error(
                            &format!("cannot start the Foxglove server on {host}:{port}"),
                            e,
                        )
                    })?,
            ),
            None => None,
        };
        let map_ros = context
            .channel_builder(channels::MAP)
            .message_encoding("cdr")
            .schema(Schema::new(
                ros_grid::SCHEMA_NAME,
                "ros2msg",
                ros_grid::SCHEMA_TEXT.as_bytes(),
            ))
            .build_raw()
            .map_err(|e| sdk_error("the /map channel", e))?;
        let progress = context
            .channel_builder(channels::PROGRESS)
            .message_encoding("json")
            .schema(Schema::new(
                "conegrid.Progress",
                "jsonschema",
                PROGRESS_SCHEMA.as_bytes(),
            ))
            .build_raw()
            .map_err(|e| sdk_error("the /progress channel", e))?;
        Ok(LiveView {
            map_grid: context.channel_builder(channels::MAP_GRID).build(),
            pose: context.channel_builder(channels::POSE).build(),
            trajectory: context.channel_builder(channels::TRAJECTORY).build(),
            scan: context.channel_builder(channels::SCAN).build(),
            cloud: context.channel_builder(channels::CLOUD).build(),
            costmap: context.channel_builder(channels::COSTMAP).build(),
            map_ros,
            progress,
            _context: context,
            server,
            recording,
            frame_id: options.frame_id.clone(),
            resolution,
            map_throttle: Throttle::new(options.map_interval, options.map_share),
            // Frames are small: their rate alone bounds them.
            frame_throttle: Throttle::new(Duration::from_secs_f64(1.0 / options.frame_hz), 1.0),
            poses: Vec::new(),
            started: Instant::now(),
            notes: Vec::new(),
        })
    }

    /// The port the server listens on (the one chosen when port 0 was asked for).
    pub fn port(&self) -> Option<u16> {
        self.server.as_ref().map(|s| s.port())
    }

    /// Clients connected to the server now.
    pub fn client_count(&self) -> usize {
        self.server.as_ref().map_or(0, |s| s.client_count())
    }

    /// What went wrong without stopping the run (a map too large to publish), since the
    /// last call.
    pub fn take_notes(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notes)
    }

    /// After `scans` went into `mapper`: records their poses, publishes the last one's
    /// pose and scan (throttled), progress (`done` of `total` frames), and the map when
    /// it is due.
    pub fn after_scans(
        &mut self,
        mapper: &mut Mapper,
        scans: &[Scan],
        done: usize,
        total: usize,
    ) -> Result<()> {
        self.poses.extend(scans.iter().map(|s| s.pose));
        let now = Instant::now();
        if let (Some(last), true) = (scans.last(), self.frame_throttle.due(now, 1)) {
            let robot = mapper.config().robot.clone();
            self.publish_scan(last, &robot);
            self.publish_pose(last.pose, last.time);
            self.publish_progress(mapper, done, total);
            self.frame_throttle.published(now, 1);
        }
        self.map_if_due(mapper, false)
    }

    /// After `clouds` went into `mapper`: as [`LiveView::after_scans`], for clouds.
    pub fn after_clouds(
        &mut self,
        mapper: &mut Mapper,
        clouds: &[Cloud],
        done: usize,
        total: usize,
    ) -> Result<()> {
        self.poses.extend(clouds.iter().map(|c| c.planar_pose()));
        let now = Instant::now();
        if let (Some(last), true) = (clouds.last(), self.frame_throttle.due(now, 1)) {
            self.publish_cloud(last);
            self.publish_pose(last.planar_pose(), last.time);
            self.publish_progress(mapper, done, total);
            self.frame_throttle.published(now, 1);
        }
        self.map_if_due(mapper, false)
    }

    /// For a caller that inserts frames it does not hand over (the live ROS node): after
    /// `done` frames are in `mapper`, publishes progress (throttled) and the map when it
    /// is due.
    pub fn after_frames(&mut self, mapper: &mut Mapper, done: usize) -> Result<()> {
        let now = Instant::now();
        if self.frame_throttle.due(now, 1) {
            self.publish_progress(mapper, done, 0);
            self.frame_throttle.published(now, 1);
        }
        self.map_if_due(mapper, false)
    }

    /// Publishes the map (and the trajectory) now if it is due, or whatever the throttle
    /// says when `force`.
    pub fn map_if_due(&mut self, mapper: &mut Mapper, force: bool) -> Result<()> {
        let started = Instant::now();
        if !(self.map_grid.has_sinks() || self.map_ros.has_sinks() || self.trajectory.has_sinks()) {
            return Ok(());
        }
        let tiles = mapper.map()?.tile_count();
        if !(force || self.map_throttle.due(started, tiles)) {
            return Ok(());
        }
        match mapper
            .map()?
            .to_raster_within(None, DEFAULT_MAX_RASTER_CELLS)
        {
            Ok(raster) if raster.width > 0 => self.publish_map(&raster),
            Ok(_) => {}
            Err(e) => self.notes.push(format!("the live view shows no map: {e}")),
        }
        self.publish_trajectory();
        self.map_throttle.published(started, tiles);
        Ok(())
    }

    /// Publishes a costmap on [`channels::COSTMAP`] (a hook for callers that compute one;
    /// not throttled: call it as often as the costmap changes).
    pub fn costmap(&mut self, costs: &CostGrid) -> Result<()> {
        if costs.cells.len() != costs.width * costs.height {
            return Err(Error::Config(format!(
                "the costmap has {} cells, expected {} x {}",
                costs.cells.len(),
                costs.width,
                costs.height
            )));
        }
        if !self.costmap.has_sinks() {
            return Ok(());
        }
        let mut data = Vec::with_capacity(costs.cells.len());
        for row in costs.cells.chunks(costs.width.max(1)).rev() {
            data.extend_from_slice(row);
        }
        self.costmap.log(&self.grid(
            costs.origin_cell,
            costs.width,
            1,
            vec![field("cost", 0, NumericType::Uint8)],
            data,
        ));
        Ok(())
    }

    /// Publishes the final map, trajectory and progress, stops the server and renames
    /// the recording into place. Returns the MCAP file written, if any.
    pub fn finish(
        mut self,
        mapper: &mut Mapper,
        done: usize,
        total: usize,
    ) -> Result<Option<PathBuf>> {
        self.publish_progress(mapper, done, total);
        self.map_if_due(mapper, true)?;
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
        let Some((writer, file)) = self.recording.take() else {
            return Ok(None);
        };
        let target = file.target().to_path_buf();
        let mut out = writer
            .close()
            .map_err(|e| sdk_error(&format!("{}: finishing the MCAP file", target.display()), e))?;
        out.flush().map_err(|e| Error::io(&target, e))?;
        drop(out);
        file.commit()?;
        Ok(Some(target))
    }

    /// Keeps serving the last map to clients that connect late, republishing it every
    /// `interval`, until `keep_going` says stop.
    pub fn linger(
        &mut self,
        mapper: &mut Mapper,
        interval: Duration,
        mut keep_going: impl FnMut() -> bool,
    ) -> Result<()> {
        while keep_going() {
            self.map_if_due(mapper, true)?;
            if let Some(pose) = self.poses.last().copied() {
                self.publish_pose(pose, None);
            }
            std::thread::sleep(interval);
        }
        Ok(())
    }

    /// A `foxglove.Grid` of `width` columns whose lower-left cell is `origin_cell`, each
    /// cell `cell_bytes` of `data` (rows from the lowest y) holding `fields`.
    fn grid(
        &self,
        origin_cell: (i32, i32),
        width: usize,
        cell_bytes: usize,
        fields: Vec<PackedElementField>,
        data: Vec<u8>,
    ) -> Grid {
        Grid {
            timestamp: Some(Timestamp::now()),
            frame_id: self.frame_id.clone(),
            pose: Some(self.corner_pose(origin_cell)),
            column_count: width as u32,
            cell_size: Some(Vector2 {
                x: self.resolution,
                y: self.resolution,
            }),
            row_stride: (width * cell_bytes) as u32,
            cell_stride: cell_bytes as u32,
            fields,
            data: Bytes::from(data),
        }
    }

    fn corner_pose(&self, origin_cell: (i32, i32)) -> Pose {
        Pose {
            position: Some(Vector3 {
                x: f64::from(origin_cell.0) * self.resolution,
                y: f64::from(origin_cell.1) * self.resolution,
                z: 0.0,
            }),
            orientation: Some(yaw_quaternion(0.0)),
        }
    }

    fn publish_map(&mut self, raster: &Raster) {
        if self.map_grid.has_sinks() {
            self.map_grid.log(&map_grid(raster, self));
        }
        if self.map_ros.has_sinks() {
            let stamp = Timestamp::now();
            let message = ros_grid::encode(raster, &self.frame_id, self.resolution, stamp);
            self.map_ros.log(&message);
        }
    }

    fn publish_trajectory(&self) {
        if !self.trajectory.has_sinks() {
            return;
        }
        self.trajectory.log(&PosesInFrame {
            timestamp: Some(Timestamp::now()),
            frame_id: self.frame_id.clone(),
            poses: self.poses.iter().map(planar_pose).collect(),
        });
    }

    fn publish_pose(&self, pose: Pose2, time: Option<f64>) {
        if self.pose.has_sinks() {
            self.pose.log(&PoseInFrame {
                timestamp: Some(stamp(time)),
                frame_id: self.frame_id.clone(),
                pose: Some(planar_pose(&pose)),
            });
        }
    }

    fn publish_scan(&self, scan: &Scan, robot: &Robot) {
        if !self.scan.has_sinks() {
            return;
        }
        let Some(sensor) = robot.sensors.get(scan.sensor) else {
            return;
        };
        // Cones (a sonar or IR ring) are not a fan of rays: no LaserScan for them.
        let BeamLayout::Fan {
            start, increment, ..
        } = sensor.layout
        else {
            return;
        };
        let (start, increment) = scan
            .layout
            .map_or((start, increment), |l| (l.start, l.increment));
        let n = scan.ranges.len();
        self.scan.log(&LaserScan {
            timestamp: Some(stamp(scan.time)),
            frame_id: self.frame_id.clone(),
            pose: Some(planar_pose(&scan.pose.compose(&sensor.mount))),
            start_angle: start,
            end_angle: start + increment * n.saturating_sub(1) as f64,
            ranges: scan
                .ranges
                .iter()
                .map(|r| r.map_or(f64::NAN, f64::from))
                .collect(),
            intensities: Vec::new(),
        });
    }

    fn publish_cloud(&self, cloud: &Cloud) {
        if !self.cloud.has_sinks() {
            return;
        }
        let data: Vec<u8> = cloud
            .points
            .iter()
            .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
            .collect();
        let t = &cloud.pose;
        self.cloud.log(&PointCloud {
            timestamp: Some(stamp(cloud.time)),
            frame_id: self.frame_id.clone(),
            pose: Some(Pose {
                position: Some(Vector3 {
                    x: t.translation[0],
                    y: t.translation[1],
                    z: t.translation[2],
                }),
                orientation: Some(Quaternion {
                    x: t.rotation[0],
                    y: t.rotation[1],
                    z: t.rotation[2],
                    w: t.rotation[3],
                }),
            }),
            point_stride: 12,
            fields: ["x", "y", "z"]
                .iter()
                .zip([0, 4, 8])
                .map(|(name, offset)| field(name, offset, NumericType::Float32))
                .collect(),
            data: Bytes::from(data),
        });
    }

    fn publish_progress(&self, mapper: &Mapper, done: usize, total: usize) {
        if !self.progress.has_sinks() {
            return;
        }
        let message = serde_json::json!({
            "frames": done,
            "total": total,
            "seconds": self.started.elapsed().as_secs_f64(),
            "cell_updates": mapper.stats().cell_updates,
        });
        self.progress.log(message.to_string().as_bytes());
    }
}

impl Drop for LiveView {
    /// A view dropped without [`LiveView::finish`] (an error ended the run) stops its
    /// server; its recording's temporary is removed, leaving no partial MCAP file.
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
    }
}

/// The JSON schema of [`channels::PROGRESS`].
const PROGRESS_SCHEMA: &str = r#"{"type":"object","properties":{"frames":{"type":"integer"},"total":{"type":"integer"},"seconds":{"type":"number"},"cell_updates":{"type":"integer"}}}"#;

fn start_recording(
    context: &Arc<Context>,
    path: &Path,
) -> Result<(McapWriterHandle<BufWriter<File>>, Streaming)> {
    let file = Streaming::create(path)?;
    // LZ4 rather than the default zstd: several times faster to compress, which is what
    // a recording made while mapping pays for.
    let options =
        foxglove::McapWriteOptions::new().compression(Some(foxglove::McapCompression::Lz4));
    let writer = foxglove::McapWriter::with_options(options)
        .context(context)
        .create(BufWriter::new(file.file()?))
        .map_err(|e| sdk_error(&format!("{}: starting the MCAP file", path.display()), e))?;
    Ok((writer, file))
}

/// The map as a `foxglove.Grid`: rows from the lowest y (the Grid's order), each cell the
/// `.npy`'s int32 log-odds and its probability as float32.
fn map_grid(raster: &Raster, view: &LiveView) -> Grid {
    const CELL_BYTES: usize = 8;
    let mut data = Vec::with_capacity(raster.cells.len() * CELL_BYTES);
    for row in raster.cells.chunks(raster.width.max(1)).rev() {
        for &value in row {
            let p = crate::Cell::from_raw(value)
                .probability()
                .map_or(f32::NAN, |p| p as f32);
            data.extend_from_slice(&value.to_le_bytes());
            data.extend_from_slice(&p.to_le_bytes());
        }
    }
    view.grid(
        raster.origin_cell,
        raster.width,
        CELL_BYTES,
        vec![
            field("log_odds", 0, NumericType::Int32),
            field("probability", 4, NumericType::Float32),
        ],
        data,
    )
}

/// One field of a packed grid or cloud cell.
fn field(name: &str, offset: u32, kind: NumericType) -> PackedElementField {
    PackedElementField {
        name: name.to_string(),
        offset,
        r#type: kind as i32,
    }
}

fn yaw_quaternion(theta: f64) -> Quaternion {
    let (s, c) = (theta / 2.0).sin_cos();
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

fn planar_pose(p: &Pose2) -> Pose {
    Pose {
        position: Some(Vector3 {
            x: p.x,
            y: p.y,
            z: 0.0,
        }),
        orientation: Some(yaw_quaternion(p.theta)),
    }
}

/// A message stamp: the frame's own time where it has one, else now.
fn stamp(time: Option<f64>) -> Timestamp {
    match time {
        Some(t) if t.is_finite() && t >= 0.0 && t < f64::from(u32::MAX) => {
            let sec = t.floor();
            Timestamp::new(sec as u32, ((t - sec) * 1e9) as u32)
        }
        _ => Timestamp::now(),
    }
}
