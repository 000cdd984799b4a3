//! Raw command-line flags (clap) and their conversion into validated library
//! configuration. The library never sees a string from the command line.

use anyhow::{bail, Context, Result};
use clap::builder::TypedValueParser;
use clap::{Args, Parser, Subcommand};
use conegrid::backend::{AdapterChoice, BackendChoice};
use conegrid::fuzzy::{Filter, FuzzyModel};
use conegrid::model::{Fusion, OccupancyModel};
use conegrid::sensor::{BeamSelect, Robot, Spread};
use conegrid::{Decay, MapperConfig, RollingWindow};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "conegrid",
    version,
    about = "Exact integer occupancy-grid mapping of lidar, sonar and IR logs on GPU and CPU, bit-identical across backends."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Map logs (CARMEN or conegrid's line format, optionally gzipped) or one ROS 2 bag
    /// into a ROS map_server map (PREFIX.pgm + PREFIX.yaml), a PNG preview and raw
    /// PREFIX.npy.
    Map(MapArgs),
    /// Map the embedded Intel Research Lab log with the defaults and write it into DIR.
    Demo(DemoArgs),
    /// List every GPU adapter wgpu can see, with the limits that matter.
    Devices,
    /// Measure mapping throughput: map a log (default: the demo log) or a synthetic dense
    /// stream N times after a warm-up and print the median; or sweep beams per scan and
    /// range on every available backend into a CSV and an SVG chart.
    Bench(BenchArgs),
    /// Simulate a robot driving through a world (vector .toml or map_server .yaml),
    /// ray-casting every beam exactly, with optional noise; write a log and the truth.
    Simulate(crate::sim_cmd::SimulateArgs),
    /// Score a map against ground truth: occupied precision/recall/F1 within a tolerance,
    /// free accuracy and coverage over the area the sensors could see.
    Score(crate::sim_cmd::ScoreArgs),
    /// Make a raw-odometry variant of a log with corrected poses: corrupt the motion
    /// between scans with seeded noise and drift; write the log, the true poses (TUM) and
    /// ground-truth relations (Freiburg format) to score a trajectory with.
    Perturb(crate::perturb_cmd::PerturbArgs),
    /// List a ROS 2 bag's topics, types, counts, rates and tf tree.
    Info(InfoArgs),
    /// Score a trajectory (TUM text, e.g. from `map --poses-out`) against ground-truth
    /// relations (Kümmerle et al. 2009): mean ± std and max of translation and rotation
    /// errors.
    ScorePoses(crate::match_cmd::ScorePosesArgs),
    /// A nav2 inflation costmap and the exact distance field of a map_server map
    /// (conegrid's or another mapper's): PREFIX.costmap.{pgm,yaml,npy}, PREFIX.distance.npy.
    Costmap(crate::costmap_cmd::CostmapArgs),
    /// Map live as a ROS 2 node (no ROS installation needed): subscribe to a LaserScan
    /// topic, Range topics (--range-topic) or PointCloud2 topics (--cloud-topic) and tf,
    /// publish /map (OccupancyGrid), /map_updates and /map_metadata.
    #[cfg(feature = "ros")]
    Ros(crate::ros_cmd::RosArgs),
}

#[derive(Args, Debug)]
pub struct InfoArgs {
    /// A bag directory (with metadata.yaml), or a .db3 or .mcap file.
    #[arg(value_name = "BAG")]
    pub bag: PathBuf,
}

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Log to map (CARMEN or line format) or a ROS 2 bag. Default: the embedded Intel log.
    #[arg(value_name = "LOG|BAG")]
    pub log: Option<PathBuf>,
    /// Timed passes after one warm-up pass; the median is reported.
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub repeat: usize,
    /// One JSON line instead of a sentence.
    #[arg(long)]
    pub json: bool,
    /// Measure per-scan insert latency instead of throughput: scans go in one at a time,
    /// as a live node inserts them, and p50/p99 are reported with the scans per second
    /// sustained against the sensor's rate.
    #[arg(long)]
    pub stream: bool,
    /// Map the synthetic dense stream instead of a log (see --dense-beams, --dense-range).
    #[arg(long, conflicts_with = "log")]
    pub dense: bool,
    /// Beams per scan of the dense stream.
    #[arg(long, value_name = "N", default_value_t = 2048)]
    pub dense_beams: usize,
    /// Max range of the dense stream's scanner in metres (the room's corners are just
    /// inside it).
    #[arg(long, value_name = "M", default_value_t = 60.0)]
    pub dense_range: f64,
    /// Scans of the dense stream (and of each sweep point).
    #[arg(long, value_name = "N", default_value_t = 16)]
    pub dense_scans: usize,
    /// Map a synthetic stream of 3-D lidar clouds instead of a log: RINGSxCOLUMNS (e.g.
    /// 64x1024 for an Ouster OS0-64, 128x2048 for an OS1-128) in a 50 m x 30 m hall with
    /// pillars; the cloud flags (--height-band, --mark-range, ...) apply.
    #[arg(long, value_name = "RINGSxCOLUMNS", conflicts_with_all = ["log", "dense"])]
    pub dense_cloud: Option<String>,
    /// Clouds: LOG is a folder of .pcd/.bin files and this file gives their poses (as
    /// for `map --poses`).
    #[arg(long, value_name = "FILE")]
    pub poses: Option<PathBuf>,
    /// KITTI calibration file for --poses.
    #[arg(long, value_name = "FILE", requires = "poses")]
    pub calib: Option<PathBuf>,
    /// Revolutions per second of the synthetic cloud stream (its clouds' timestamps).
    #[arg(long, value_name = "HZ", default_value_t = 10.0)]
    pub dense_cloud_hz: f64,
    /// Clouds in the synthetic cloud stream.
    #[arg(long, value_name = "N", default_value_t = 20)]
    pub dense_clouds: usize,
    /// Map into a map that already holds this many observed cells elsewhere (e.g. 1e8),
    /// to show that cost follows the cells touched, not the map's size.
    #[arg(long, value_name = "CELLS")]
    pub prefill_cells: Option<f64>,
    /// Sweep beams per scan and range on every available backend.
    #[arg(long)]
    pub sweep: bool,
    /// Beams per scan of the sweep.
    #[arg(long, value_delimiter = ',', default_value = "64,256,1024,2048")]
    pub sweep_beams: Vec<usize>,
    /// Ranges of the sweep, metres.
    #[arg(long, value_delimiter = ',', default_value = "5,15,30")]
    pub sweep_ranges: Vec<f64>,
    /// SVG chart of the sweep.
    #[arg(long, value_name = "FILE.svg", default_value = "sweep.svg")]
    pub plot: PathBuf,
    /// CSV of the sweep (default: the plot's name with .csv).
    #[arg(long, value_name = "FILE.csv")]
    pub csv: Option<PathBuf>,
    #[command(flatten)]
    pub mapping: MappingArgs,
    #[command(flatten)]
    pub matching: crate::match_cmd::MatchArgs,
    #[command(flatten)]
    pub bag: crate::bag_cmd::BagArgs,
}

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Directory to write intel.{pgm,yaml,png,npy,state.json} into (created if missing).
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Args, Debug, Clone)]
pub struct BackendArgs {
    /// Backend: cpu (rayon), gpu (wgpu) or auto (a hardware GPU if present, else cpu).
    /// Default: $CONEGRID_BACKEND, else auto.
    #[arg(long, value_name = "cpu|gpu|auto")]
    pub backend: Option<String>,
    /// Use the first GPU adapter whose name contains this (case-insensitive). Default:
    /// $WGPU_ADAPTER_NAME. $WGPU_BACKEND and $WGPU_POWER_PREF are honoured too.
    #[arg(long, value_name = "SUBSTRING")]
    pub adapter: Option<String>,
    /// GPU tile-pool budget in MiB; tiles beyond it are kept in host memory.
    #[arg(long, value_name = "MIB", default_value_t = 1024)]
    pub gpu_pool_mib: u64,
    /// When the GPU writes tiles back to the host map: `through` (every batch, so a lost
    /// device loses nothing) or `lazy` (on eviction and when the map is read; faster).
    #[arg(long, value_name = "through|lazy", default_value = "through")]
    pub gpu_write_back: String,
}

#[derive(Args, Debug)]
pub struct MapArgs {
    /// Log files (CARMEN or line format, optionally gzipped), mapped in the order given;
    /// or one ROS 2 bag (a directory with metadata.yaml, or a .db3 or .mcap file), which
    /// brings its own sensors and poses (--sensor is not used).
    /// (Read as plain strings: clap's path parser would report an empty one as a
    /// missing value; [`check_log_paths`] says what is wrong instead.)
    #[arg(required = true, value_name = "LOG|BAG", value_parser = clap::builder::OsStringValueParser::new().map(PathBuf::from))]
    pub logs: Vec<PathBuf>,
    /// Output prefix: writes PREFIX.pgm, .yaml, .png, .npy and .state.json.
    #[arg(long, value_name = "PREFIX")]
    pub out: PathBuf,
    /// Continue the map written earlier under this prefix.
    #[arg(long, value_name = "PREFIX")]
    pub resume: Option<PathBuf>,
    /// Skip malformed log lines (counted in the summary) instead of failing.
    #[arg(long)]
    pub skip_bad_lines: bool,
    /// Read every log as this format instead of telling it from its first line.
    #[arg(long, value_name = "carmen|lines|mines|wean|bigwheel")]
    pub format: Option<String>,
    #[command(flatten)]
    pub mapping: MappingArgs,
    #[command(flatten)]
    pub matching: crate::match_cmd::MatchArgs,
    /// Map 3-D point clouds: LOG is a folder of .pcd or .bin (KITTI Velodyne) files taken
    /// in name order (or one such file), and this file gives each one's world <- sensor
    /// pose in order: TUM lines `t x y z qx qy qz qw`, KITTI 3x4 pose lines (with
    /// --calib), or the CSV `file,stamp,r00..tz` of 3x4 matrices.
    #[arg(long, value_name = "FILE")]
    pub poses: Option<PathBuf>,
    /// KITTI calibration file (calib.txt): its `Tr` (velodyne -> camera 0) is applied
    /// after each KITTI pose.
    #[arg(long, value_name = "FILE", requires = "poses")]
    pub calib: Option<PathBuf>,
    /// Write the pose every scan was inserted at (the matched one with --match, the
    /// log's otherwise) as TUM text `t x y z qx qy qz qw`, t = the scan's timestamp.
    #[arg(long, value_name = "FILE")]
    pub poses_out: Option<PathBuf>,
    #[command(flatten)]
    pub bag: crate::bag_cmd::BagArgs,
    #[command(flatten)]
    pub raster: RasterArgs,
    /// Also write the map's nav2 costmap and distance field: PREFIX.costmap.{pgm,yaml,npy}
    /// and PREFIX.distance.npy.
    #[arg(long, value_name = "PREFIX")]
    pub costmap_out: Option<PathBuf>,
    #[command(flatten)]
    pub inflation: crate::costmap_cmd::InflationArgs,
    #[command(flatten)]
    pub view: crate::view_cmd::ViewArgs,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    /// Print the summary as one JSON line instead of a paragraph.
    #[arg(long)]
    pub json: bool,
}

/// The flags that decide what a map looks like, shared by every command that maps
/// (`map`, `bench`, `ros`).
#[derive(Args, Debug, Clone)]
pub struct MappingArgs {
    /// Sensor preset (lidar, sonar16, ir6, turtlebot360, urg04lx, bigwheelbot) or a robot
    /// description .toml. Not used for ROS 2 bags and topics, which bring their own
    /// sensors. [default: the robot of the first log's format where it has one (mines:
    /// urg04lx, bigwheel: bigwheelbot), else lidar]
    #[arg(long, value_name = "PRESET|FILE.toml")]
    pub sensor: Option<String>,
    /// Cell size in metres [default: 0.05; bench --dense: 0.01].
    #[arg(long, value_name = "M")]
    pub resolution: Option<f64>,
    /// Max range in metres for every sensor (readings at or beyond it are no-returns,
    /// which clear free space up to it). Default: the sensor's own (lidar preset: 30 m).
    #[arg(long, value_name = "M")]
    pub max_range: Option<f64>,
    /// Per-scan fusion of evidence reaching one cell: max (occupied beats free, the
    /// strongest wins), sum (independent beams) or carve (free beats occupied: other
    /// beams of the scan carve a cone's arc) [default: the sensor preset's, else max].
    #[arg(long, value_name = "max|sum|carve")]
    pub fusion: Option<String>,
    /// p(occupied) for a beam's end cell [default: the sensor preset's, else 0.7].
    #[arg(long, value_name = "P")]
    pub p_hit: Option<f64>,
    /// p(occupied) for a cell a beam passed through [default: the sensor preset's, else
    /// 0.4].
    #[arg(long, value_name = "P")]
    pub p_miss: Option<f64>,
    /// How evidence becomes cell values: bayes (log-odds, with the model below) or fuzzy
    /// (memberships of the empty and occupied fuzzy sets, "Occupancy grids building by
    /// sonar and mobile robot"; the maps are its crisp map, the .npy holds both).
    #[arg(long, value_name = "bayes|fuzzy", default_value = "bayes")]
    pub filter: String,
    /// Fuzzy filter: the degree of emptiness one reading gives a full-weight cell before
    /// its arc, in (0, 1].
    #[arg(long, value_name = "K", default_value_t = FuzzyModel::default().k_empty)]
    pub fuzzy_empty: f64,
    /// Fuzzy filter: the degree of occupancy one reading gives a full-weight cell on its
    /// arc, in (0, 1].
    #[arg(long, value_name = "K", default_value_t = FuzzyModel::default().k_occupied)]
    pub fuzzy_occupied: f64,
    /// Lower clamp, as a probability [default: the sensor preset's, else 0.1192].
    #[arg(long, value_name = "P")]
    pub clamp_min: Option<f64>,
    /// Upper clamp, as a probability [default: the sensor preset's, else 0.971].
    #[arg(long, value_name = "P")]
    pub clamp_max: Option<f64>,
    /// Prior p(occupied) of an unobserved cell.
    #[arg(long, default_value_t = OccupancyModel::default().prior)]
    pub prior: f64,
    /// Spread hit evidence to neighbours within this many cells ("An occupancy grid
    /// based SLAM method", eq. 1); 0 = off.
    #[arg(long, value_name = "CELLS", default_value_t = 0)]
    pub spread_radius: u32,
    /// Weight of spread evidence at one cell's distance (falls as 1/d).
    #[arg(long, value_name = "W", default_value_t = 0.5)]
    pub spread_strength: f64,
    /// Use only beams within ±DEG/2 of the robot's heading (the TurtleBot report's cone
    /// of vision).
    #[arg(long, value_name = "DEG")]
    pub cone_of_vision: Option<f64>,
    /// The robot's body is a disc of this radius (metres): the cells it covers at every
    /// scan pose are mapped free (the SLAM paper's rule 5), so a sonar or IR robot maps
    /// the floor it drove over. Replaces a `footprint` the robot .toml gives.
    #[arg(long, value_name = "M")]
    pub footprint_radius: Option<f64>,
    /// Keep only a rolling local map of at least W x H metres centred on the robot; it
    /// moves in whole 64-cell tiles and forgets what leaves it.
    #[arg(long, value_name = "W,H")]
    pub window: Option<String>,
    /// Let evidence fade toward the prior, halving every HALF_LIFE_S seconds of scan
    /// time (moving people, doors); needs timestamped scans.
    #[arg(long, value_name = "HALF_LIFE_S")]
    pub decay: Option<f64>,
    /// Scans marked together before being applied in order.
    #[arg(long, value_name = "N", default_value_t = 1024)]
    pub batch: usize,
    /// A cell is drawn occupied when p >= this, free below it [default: the sensor
    /// preset's, else 0.5, OctoMap's rule].
    #[arg(long, value_name = "P")]
    pub occupied_threshold: Option<f64>,
    #[command(flatten)]
    pub cloud: CloudArgs,
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// How the points of 3-D clouds become marks and clears (see docs/clouds.md).
#[derive(Args, Debug, Clone)]
pub struct CloudArgs {
    /// Clouds: points whose height is within MIN,MAX metres mark obstacles. Heights are
    /// above the local ground estimate by default; giving this flag measures them in the
    /// band frame instead (z of the robot base for bags and live, the world for pose
    /// files), unless --ground auto is also given [default: 0.2,2.0 above the ground].
    #[arg(long, value_name = "MIN,MAX", allow_hyphen_values = true)]
    pub height_band: Option<String>,
    /// Clouds: measure heights from a local ground estimate (auto) or from the band
    /// frame's z = 0 (off) [default: auto, or off when --height-band is given].
    #[arg(long, value_name = "auto|off")]
    pub ground: Option<String>,
    /// Clouds: side of a ground-estimate cell, metres.
    #[arg(long, value_name = "M", default_value_t = conegrid::cloud::GroundModel::default().cell)]
    pub ground_cell: f64,
    /// Clouds: the steepest floor the ground estimate follows (rise over run).
    #[arg(long, value_name = "SLOPE", default_value_t = conegrid::cloud::GroundModel::default().max_slope)]
    pub ground_slope: f64,
    /// Clouds: in-band points within this 3-D range mark (nav2's obstacle_max_range)
    /// [default: 40].
    #[arg(long, value_name = "M")]
    pub mark_range: Option<f64>,
    /// Clouds: clearing rays are cut at this 2-D range (nav2's raytrace_max_range)
    /// [default: 40].
    #[arg(long, value_name = "M")]
    pub clear_range: Option<f64>,
    /// Clouds: points nearer than this (3-D, metres) are dropped (the robot's body).
    #[arg(long, value_name = "M", default_value_t = conegrid::cloud::CloudModel::default().min_range)]
    pub min_range: f64,
    /// Clouds: what points above or below the band do: ignore (nav2), or clear the part
    /// of their ray that runs inside the band.
    #[arg(long, value_name = "ignore|clear", default_value = "ignore")]
    pub outside_band: String,
}

/// `--height-band MIN,MAX` (metres), for mapping clouds and for `simulate --lidar3d`'s
/// truth; the order of the two is checked where the band is used.
pub fn parse_height_band(spec: &str) -> Result<conegrid::cloud::HeightBand> {
    let parsed: Option<Vec<f64>> = spec
        .split(',')
        .map(|v| v.trim().parse::<f64>().ok())
        .collect();
    let Some([min, max]) = parsed.as_deref().and_then(|v| <[f64; 2]>::try_from(v).ok()) else {
        bail!("--height-band must be two numbers of metres MIN,MAX (e.g. 0.2,2.0), got {spec:?}");
    };
    Ok(conegrid::cloud::HeightBand { min, max })
}

impl CloudArgs {
    /// The validated cloud model.
    pub fn to_model(&self) -> Result<conegrid::cloud::CloudModel> {
        use conegrid::cloud::{CloudModel, GroundModel, OutsideBand};
        let mut model = CloudModel::default();
        if let Some(spec) = &self.height_band {
            model.band = parse_height_band(spec)?;
        }
        let ground = match self.ground.as_deref() {
            Some("auto") => true,
            Some("off") => false,
            Some(other) => bail!("--ground must be auto or off, got {other:?}"),
            None => self.height_band.is_none(),
        };
        model.ground = ground.then_some(GroundModel {
            cell: self.ground_cell,
            max_slope: self.ground_slope,
            ..GroundModel::default()
        });
        model.mark_range = self.mark_range.unwrap_or(model.mark_range);
        model.clear_range = self.clear_range.unwrap_or(model.clear_range);
        model.min_range = self.min_range;
        model.outside_band = match self.outside_band.as_str() {
            "ignore" => OutsideBand::Ignore,
            "clear" => OutsideBand::ClearInBand,
            other => bail!("--outside-band must be ignore or clear, got {other:?}"),
        };
        model
            .validate()
            .context("--height-band / --ground-* / --mark-range / --clear-range / --min-range")?;
        Ok(model)
    }
}

impl BackendArgs {
    /// The backend and adapter choice, flags first, then the environment.
    pub fn resolve(&self) -> Result<(BackendChoice, AdapterChoice)> {
        let backend = match &self.backend {
            Some(b) => b.parse::<BackendChoice>().context("--backend")?,
            None => BackendChoice::from_env()?.unwrap_or_default(),
        };
        if self.gpu_pool_mib == 0 {
            bail!("--gpu-pool-mib must be at least 1");
        }
        let mut adapter = AdapterChoice::default();
        adapter.name = self.adapter.clone();
        Ok((backend, adapter))
    }

    pub fn apply(&self, config: &mut MapperConfig) -> Result<()> {
        let (backend, adapter) = self.resolve()?;
        config.backend = backend;
        config.adapter = adapter;
        config.gpu.pool_budget_bytes = self.gpu_pool_mib << 20;
        config.gpu.write_through = match self.gpu_write_back.as_str() {
            "through" => true,
            "lazy" => false,
            other => bail!("--gpu-write-back must be through or lazy, got {other:?}"),
        };
        Ok(())
    }
}

/// The robot when neither `--sensor` nor the log's format names one.
pub const DEFAULT_SENSOR: &str = "lidar";

/// What part of the sparse map goes into the output rasters (the map files, the live
/// node's grid), and how large they may be.
#[derive(Args, Debug, Clone)]
pub struct RasterArgs {
    /// Write only the map inside this rectangle, in metres of the map frame (rounded out
    /// to whole 64-cell tiles): X0,Y0,X1,Y1 with X0 < X1 and Y0 < Y1.
    #[arg(long, value_name = "X0,Y0,X1,Y1", allow_hyphen_values = true)]
    pub crop: Option<String>,
    /// Refuse to expand the map into a raster of more cells than this (the default is
    /// 2^28: 1 GiB of cells, 819 m square at 5 cm); one far-away pose makes the raster
    /// cover everything in between. The live node publishes this much around the robot.
    #[arg(long, value_name = "CELLS", default_value_t = conegrid::map::DEFAULT_MAX_RASTER_CELLS)]
    pub max_raster_cells: u64,
}

/// [`RasterArgs`] checked, in cells.
#[derive(Clone, Copy, Debug)]
pub struct RasterBounds {
    pub crop: Option<conegrid::CellRect>,
    pub max_cells: u64,
}

impl RasterArgs {
    /// The crop in cells of `resolution` and the limit.
    pub fn to_bounds(&self, resolution: f64) -> Result<RasterBounds> {
        if self.max_raster_cells == 0 {
            bail!("--max-raster-cells must be at least 1");
        }
        let crop = match &self.crop {
            None => None,
            Some(spec) => Some(crop_cells(spec, resolution)?),
        };
        Ok(RasterBounds {
            crop,
            max_cells: self.max_raster_cells,
        })
    }
}

/// `X0,Y0,X1,Y1` metres as the cells that cover it.
fn crop_cells(spec: &str, resolution: f64) -> Result<conegrid::CellRect> {
    let parsed: Option<Vec<f64>> = spec
        .split(',')
        .map(|v| v.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect();
    let Some([x0, y0, x1, y1]) = parsed.as_deref().and_then(|v| <[f64; 4]>::try_from(v).ok())
    else {
        bail!(
            "--crop must be four numbers of metres X0,Y0,X1,Y1 (e.g. -10,-10,10,10), got {spec:?}"
        );
    };
    if !(x0 < x1 && y0 < y1) {
        bail!("--crop {spec}: need X0 < X1 and Y0 < Y1");
    }
    // Cells as i64 first: a rectangle beyond the i32 cell range is an error, not a wrap.
    let cell = |v: f64| (v / resolution).floor();
    let (cx0, cy0) = (cell(x0), cell(y0));
    let (cx1, cy1) = ((x1 / resolution).ceil(), (y1 / resolution).ceil());
    let range = f64::from(i32::MIN)..=f64::from(i32::MAX);
    if ![cx0, cy0, cx1, cy1].iter().all(|c| range.contains(c)) {
        bail!(
            "--crop {spec}: the rectangle leaves the map's cell range at {resolution} m per cell"
        );
    }
    Ok(conegrid::CellRect {
        x: cx0 as i32,
        y: cy0 as i32,
        width: ((cx1 - cx0) as u32).max(1),
        height: ((cy1 - cy0) as u32).max(1),
    })
}

/// An empty log name (`conegrid map a.log "" b.log`, often an unset shell variable) is
/// named by its position, not reported as a missing value.
pub fn check_log_paths(paths: &[PathBuf]) -> Result<()> {
    if let Some(i) = paths.iter().position(|p| p.as_os_str().is_empty()) {
        bail!(
            "log {} of {} is an empty string: give a file name (an unset shell variable?)",
            i + 1,
            paths.len()
        );
    }
    Ok(())
}

/// Validated settings of a `map` run.
pub struct MapRun {
    pub config: MapperConfig,
    pub occupied_threshold: i32,
}

/// A group of flags parsed from an empty command line.
#[derive(Parser)]
struct NoFlags<A: Args> {
    #[command(flatten)]
    flags: A,
}

/// Every flag of group `A` at its default, as a command has them with no flag given: the
/// defaults stay written once, in the flags' own attributes.
pub fn flag_defaults<A: Args>() -> A {
    NoFlags::<A>::parse_from(["conegrid"]).flags
}

impl MappingArgs {
    /// Every mapping flag at its default, as `conegrid map` has them with no flag given.
    pub fn defaults() -> MappingArgs {
        flag_defaults()
    }

    /// The validated configuration, for the robot `--sensor` names (the `lidar` preset
    /// where it is not given); `default_resolution` where `--resolution` is not given.
    pub fn to_run(&self, default_resolution: f64) -> Result<MapRun> {
        self.to_run_for(default_resolution, DEFAULT_SENSOR)
    }

    /// Like [`MappingArgs::to_run`], with `default_sensor` where `--sensor` is not given
    /// (the preset a log format implies).
    pub fn to_run_for(&self, default_resolution: f64, default_sensor: &str) -> Result<MapRun> {
        let sensor = self.sensor.as_deref().unwrap_or(default_sensor);
        let mut robot = Robot::from_spec(sensor).with_context(|| format!("--sensor {sensor}"))?;
        self.adjust_robot(&mut robot)?;
        robot.validate().context("--sensor")?;
        let mut config = MapperConfig::new(robot);
        config.resolution = self.resolution.unwrap_or(default_resolution);
        if let Some(spec) = &self.window {
            let parsed: Option<Vec<f64>> = spec
                .split(',')
                .map(|v| v.trim().parse::<f64>().ok())
                .collect();
            let Some([w, h]) = parsed.as_deref().and_then(|v| <[f64; 2]>::try_from(v).ok()) else {
                bail!("--window must be two numbers of metres W,H (e.g. 10,10), got {spec:?}");
            };
            let window = RollingWindow::new(w, h);
            window.validate().context("--window")?;
            config.window = Some(window);
        }
        if let Some(h) = self.decay {
            let decay = Decay::new(h);
            decay.validate().context("--decay")?;
            config.decay = Some(decay);
        }
        // Flags given win over the robot's tuning, which MapperConfig::new applied.
        config.model = OccupancyModel {
            p_hit: self.p_hit.unwrap_or(config.model.p_hit),
            p_miss: self.p_miss.unwrap_or(config.model.p_miss),
            clamp_min: self.clamp_min.unwrap_or(config.model.clamp_min),
            clamp_max: self.clamp_max.unwrap_or(config.model.clamp_max),
            prior: self.prior,
        };
        config.model.quantize()?;
        if let Some(fusion) = &self.fusion {
            config.fusion = fusion.parse::<Fusion>().context("--fusion")?;
        }
        config.filter = match self.filter.parse::<Filter>().context("--filter")? {
            Filter::Bayes => Filter::Bayes,
            Filter::Fuzzy(_) => {
                let m = FuzzyModel {
                    k_empty: self.fuzzy_empty,
                    k_occupied: self.fuzzy_occupied,
                };
                m.quantize().context("--fuzzy-empty / --fuzzy-occupied")?;
                Filter::Fuzzy(m)
            }
        };
        // The strength is checked even when the radius turns spreading off, so a typo in
        // it is not silently ignored.
        let s = Spread {
            radius: self.spread_radius,
            strength: self.spread_strength,
        };
        if self.spread_radius > 0 {
            s.validate()
                .context("--spread-radius / --spread-strength")?;
            config.spread = Some(s);
        } else {
            s.validate_strength().context("--spread-strength")?;
        }
        if self.batch == 0 {
            bail!("--batch must be at least 1");
        }
        config.batch_scans = self.batch;
        config.cloud = self.cloud.to_model()?;
        self.backend.apply(&mut config)?;
        let t = self
            .occupied_threshold
            .or(config.robot.tuning.occupied_threshold)
            .unwrap_or(0.5);
        if !(t.is_finite() && t > 0.0 && t < 1.0) {
            bail!("--occupied-threshold must be a probability in (0, 1), got {t}");
        }
        let occupied_threshold = conegrid::model::to_fixed(conegrid::model::logit(t));
        Ok(MapRun {
            config,
            occupied_threshold,
        })
    }

    /// Applies `--max-range`, `--cone-of-vision` and `--footprint-radius` to a robot (one
    /// from `--sensor`, or one a bag or a live stream brought).
    pub fn adjust_robot(&self, robot: &mut Robot) -> Result<()> {
        if let Some(r) = self.footprint_radius {
            let footprint = conegrid::Footprint::Radius(r);
            footprint.validate().context("--footprint-radius")?;
            robot.footprint = Some(footprint);
        }
        if let Some(m) = self.max_range {
            if !(m.is_finite() && m > 0.0) {
                bail!("--max-range must be a positive number of metres, got {m}");
            }
            robot.set_max_range(m);
        }
        if let Some(deg) = self.cone_of_vision {
            if !(deg.is_finite() && deg > 0.0 && deg <= 360.0) {
                bail!("--cone-of-vision must be in (0, 360] degrees, got {deg}");
            }
            robot.set_select(BeamSelect {
                center: 0.0,
                width: deg.to_radians(),
            });
        }
        Ok(())
    }
}
