//! The Python classes: `Mapper` (the library's `Mapper`, with the localizer when matching
//! is on) and `Bag` (a ROS 2 bag's robot and scans), and the module's readers.
//!
//! The map goes back to numpy in the layout of the command line's `PREFIX.npy`: the
//! raster `TileMap::to_raster_within` makes (row 0 at the largest y, map_server's image
//! order), so `Mapper.log_odds()` equals `numpy.load(PREFIX.npy)` bit for bit.

use crate::args::{self, finite};
use crate::errors::{to_py, value_error};
use conegrid::backend::BackendChoice;
use conegrid::fuzzy::Filter;
use conegrid::io::bag::{self, BagOptions};
use conegrid::io::{self as cio, ReadOptions};
use conegrid::map::{Raster, DEFAULT_MAX_RASTER_CELLS};
use conegrid::mapfile::{self, Classify};
use conegrid::matching::{Localizer, MatcherConfig};
use conegrid::model::Fusion;
use conegrid::scan::{FanLayout, Pose2, Scan};
use conegrid::sensor::Robot;
use conegrid::{CellRect, Cloud, Decay, MapperConfig, RollingWindow};
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::{Path, PathBuf};

/// A ROS 2 bag's robot (one sensor per LaserScan topic or Range frame, zero mounts) and
/// its scans placed in the fixed frame, as `conegrid map BAG` reads them.
///
/// `Mapper(sensor=bag)` maps with the bag's robot; `mapper.insert_log(bag)` inserts its
/// scans; `bag.scans()` gives each one as the keyword arguments of `insert_scan`.
#[pyclass(module = "conegrid", frozen)]
pub struct Bag {
    path: PathBuf,
    robot: Robot,
    scans: Vec<Scan>,
    fixed_frame: String,
}

#[pymethods]
impl Bag {
    /// The bag as it was named.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// The frame the scans' poses are in.
    #[getter]
    fn fixed_frame(&self) -> &str {
        &self.fixed_frame
    }

    /// The sensors' names, in the order a scan's `sensor` index refers to.
    #[getter]
    fn sensors(&self) -> Vec<String> {
        sensor_names(&self.robot)
    }

    fn __len__(&self) -> usize {
        self.scans.len()
    }

    /// Every scan as a dict of `insert_scan`'s keyword arguments.
    fn scans<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.scans.iter().map(|s| scan_dict(py, s)).collect()
    }

    fn __repr__(&self) -> String {
        format!(
            "Bag({:?}: {} scans from {:?} in frame {:?})",
            self.path.display().to_string(),
            self.scans.len(),
            sensor_names(&self.robot),
            self.fixed_frame
        )
    }
}

fn sensor_names(robot: &Robot) -> Vec<String> {
    robot.sensors.iter().map(|s| s.name.clone()).collect()
}

/// A scan as `insert_scan`'s keyword arguments.
fn scan_dict<'py>(py: Python<'py>, scan: &Scan) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    // An unreported beam has no number: NaN, which `insert_scan` leaves out again.
    let ranges: Vec<f32> = scan.ranges.iter().map(|r| r.unwrap_or(f32::NAN)).collect();
    d.set_item("ranges", ranges.into_pyarray(py))?;
    d.set_item("pose", (scan.pose.x, scan.pose.y, scan.pose.theta))?;
    d.set_item("angle_min", scan.layout.map(|l| l.start))?;
    d.set_item("angle_increment", scan.layout.map(|l| l.increment))?;
    d.set_item("time", scan.time)?;
    d.set_item("sensor", scan.sensor)?;
    d.set_item("max_range", scan.line_max_range)?;
    Ok(d)
}

/// Reads a ROS 2 bag (a directory with metadata.yaml, or a .db3 or .mcap file) with the
/// default options of `conegrid map BAG`: its only LaserScan topic (or all Range topics),
/// poses from tf.
#[pyfunction]
pub fn read_bag(py: Python<'_>, path: PathBuf) -> PyResult<Bag> {
    let data = py
        .detach(|| bag::read_bag(&path, &BagOptions::default()))
        .map_err(to_py)?;
    Ok(Bag {
        path,
        robot: data.robot,
        scans: data.scans,
        fixed_frame: data.fixed_frame,
    })
}

/// Reads a text log (CARMEN, conegrid's line format, MINES, Wean, BigWheel; gzipped or
/// not) for the robot `sensor` names, and returns every scan as a dict of `insert_scan`'s
/// keyword arguments.
#[pyfunction]
#[pyo3(signature = (path, sensor = "lidar", skip_bad_lines = false))]
pub fn read_log<'py>(
    py: Python<'py>,
    path: PathBuf,
    sensor: &str,
    skip_bad_lines: bool,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let robot = Robot::from_spec(sensor).map_err(to_py)?;
    let scans = py.detach(|| read_text_log(&path, &robot, skip_bad_lines))?;
    scans.iter().map(|s| scan_dict(py, s)).collect()
}

fn read_text_log(path: &Path, robot: &Robot, skip_bad_lines: bool) -> PyResult<Vec<Scan>> {
    let mut opts = ReadOptions::default();
    opts.skip_bad_lines = skip_bad_lines;
    Ok(cio::read_log(path, &sensor_names(robot), &opts)
        .map_err(to_py)?
        .scans)
}

/// The Rust streaming latency of a bag's scans on a fresh mapper built from the same
/// keyword arguments as `Mapper` — the measurement of `conegrid bench --stream`: scans
/// inserted one at a time, `repeat` timed passes after a warm-up. Returns `p50_ms`,
/// `p99_ms`, `max_ms`, `scans_per_s`, `samples` and `backend`. For comparing what a
/// Python loop over `insert_scan` adds (python/bench_overhead.py).
#[pyfunction]
#[pyo3(signature = (bag, repeat = 5, **options))]
pub fn time_stream<'py>(
    py: Python<'py>,
    bag: &Bag,
    repeat: usize,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let settings = Settings::from_kwargs(options, Some(bag))?;
    let run = py
        .detach(|| conegrid::bench::time_stream(&settings.config, &bag.scans, repeat))
        .map_err(to_py)?;
    let d = PyDict::new(py);
    d.set_item("p50_ms", run.p50_ms)?;
    d.set_item("p99_ms", run.p99_ms)?;
    d.set_item("max_ms", run.max_ms)?;
    d.set_item("scans_per_s", run.scans_per_s)?;
    d.set_item("samples", run.samples)?;
    d.set_item("backend", run.backend)?;
    Ok(d)
}

/// The mapper's configuration from `Mapper`'s keyword arguments.
struct Settings {
    config: MapperConfig,
    occupied_threshold: i32,
    matching: bool,
}

/// The keyword arguments `Mapper` takes; anything else is a `TypeError` naming it.
const MAPPER_KWARGS: [&str; 16] = [
    "sensor",
    "resolution",
    "backend",
    "fusion",
    "filter",
    "p_hit",
    "p_miss",
    "clamp_min",
    "clamp_max",
    "prior",
    "max_range",
    "window",
    "decay",
    "occupied_threshold",
    "batch",
    "matching",
];

impl Settings {
    /// From `**kwargs` (as `time_stream` passes them on); `bag` is the robot when
    /// `sensor` is not given.
    fn from_kwargs(kwargs: Option<&Bound<'_, PyDict>>, bag: Option<&Bag>) -> PyResult<Settings> {
        let get = |name: &str| -> PyResult<Option<Bound<'_, PyAny>>> {
            match kwargs {
                Some(k) => Ok(k.get_item(name)?.filter(|v| !v.is_none())),
                None => Ok(None),
            }
        };
        if let Some(k) = kwargs {
            for key in k.keys() {
                let key: String = key.extract()?;
                if !MAPPER_KWARGS.contains(&key.as_str()) {
                    return Err(pyo3::exceptions::PyTypeError::new_err(format!(
                        "unexpected keyword argument {key:?}; Mapper takes {}",
                        MAPPER_KWARGS.join(", ")
                    )));
                }
            }
        }
        let number = |name: &str| -> PyResult<Option<f64>> {
            let v = get(name)?.map(|v| v.extract::<f64>()).transpose()?;
            finite(v, name)
        };
        let robot = match (get("sensor")?, bag) {
            (Some(s), _) => RobotSpec::extract(&s)?,
            (None, Some(b)) => RobotSpec::Bag(b.robot.clone()),
            (None, None) => RobotSpec::Preset("lidar".into()),
        };
        let window = get("window")?
            .map(|w| w.extract::<(f64, f64)>())
            .transpose()?;
        Settings::new(Options {
            robot,
            resolution: number("resolution")?.unwrap_or(0.05),
            backend: get("backend")?
                .map(|v| v.extract())
                .transpose()?
                .unwrap_or_else(|| "auto".to_string()),
            fusion: get("fusion")?.map(|v| v.extract()).transpose()?,
            filter: get("filter")?.map(|v| v.extract()).transpose()?,
            p_hit: number("p_hit")?,
            p_miss: number("p_miss")?,
            clamp_min: number("clamp_min")?,
            clamp_max: number("clamp_max")?,
            prior: number("prior")?,
            max_range: number("max_range")?,
            window,
            decay: number("decay")?,
            occupied_threshold: number("occupied_threshold")?,
            batch: get("batch")?
                .map(|v| v.extract())
                .transpose()?
                .unwrap_or(1024),
            matching: get("matching")?
                .map(|v| v.extract())
                .transpose()?
                .unwrap_or(false),
        })
    }

    fn new(o: Options) -> PyResult<Settings> {
        let mut robot = match o.robot {
            RobotSpec::Preset(spec) => Robot::from_spec(&spec).map_err(to_py)?,
            RobotSpec::Bag(robot) => robot,
        };
        if let Some(m) = o.max_range {
            if m <= 0.0 {
                return Err(value_error(format!(
                    "max_range must be a positive number of metres, got {m}"
                )));
            }
            robot.set_max_range(m);
        }
        robot.validate().map_err(to_py)?;
        let mut config = MapperConfig::new(robot);
        if o.resolution <= 0.0 {
            return Err(value_error(format!(
                "resolution must be a positive number of metres, got {}",
                o.resolution
            )));
        }
        config.resolution = o.resolution;
        config.backend = o
            .backend
            .parse::<BackendChoice>()
            .map_err(|e| value_error(format!("backend: {e}")))?;
        if let Some((w, h)) = o.window {
            let window = RollingWindow::new(w, h);
            window
                .validate()
                .map_err(|e| value_error(format!("window: {e}")))?;
            config.window = Some(window);
        }
        if let Some(h) = o.decay {
            let decay = Decay::new(h);
            decay
                .validate()
                .map_err(|e| value_error(format!("decay: {e}")))?;
            config.decay = Some(decay);
        }
        let m = &mut config.model;
        m.p_hit = o.p_hit.unwrap_or(m.p_hit);
        m.p_miss = o.p_miss.unwrap_or(m.p_miss);
        m.clamp_min = o.clamp_min.unwrap_or(m.clamp_min);
        m.clamp_max = o.clamp_max.unwrap_or(m.clamp_max);
        m.prior = o.prior.unwrap_or(m.prior);
        config.model.quantize().map_err(to_py)?;
        if let Some(f) = &o.fusion {
            config.fusion = f
                .parse::<Fusion>()
                .map_err(|e| value_error(format!("fusion: {e}")))?;
        }
        if let Some(f) = &o.filter {
            config.filter = f
                .parse::<Filter>()
                .map_err(|e| value_error(format!("filter: {e}")))?;
        }
        if o.batch == 0 {
            return Err(value_error("batch must be at least 1"));
        }
        config.batch_scans = o.batch;
        let t = o
            .occupied_threshold
            .or(config.robot.tuning.occupied_threshold)
            .unwrap_or(0.5);
        if !(t > 0.0 && t < 1.0) {
            return Err(value_error(format!(
                "occupied_threshold must be a probability in (0, 1), got {t}"
            )));
        }
        Ok(Settings {
            config,
            occupied_threshold: conegrid::model::to_fixed(conegrid::model::logit(t)),
            matching: o.matching,
        })
    }
}

/// Where the robot comes from: a preset name or TOML file, or a bag.
enum RobotSpec {
    Preset(String),
    Bag(Robot),
}

impl RobotSpec {
    fn extract(value: &Bound<'_, PyAny>) -> PyResult<RobotSpec> {
        if let Ok(bag) = value.cast::<Bag>() {
            return Ok(RobotSpec::Bag(bag.get().robot.clone()));
        }
        if let Ok(path) = value.extract::<PathBuf>() {
            return Ok(RobotSpec::Preset(path.to_string_lossy().into_owned()));
        }
        Err(pyo3::exceptions::PyTypeError::new_err(
            "sensor must be a preset name, a robot .toml path or a conegrid.Bag",
        ))
    }
}

/// `Mapper`'s keyword arguments, typed.
struct Options {
    robot: RobotSpec,
    resolution: f64,
    backend: String,
    fusion: Option<String>,
    filter: Option<String>,
    p_hit: Option<f64>,
    p_miss: Option<f64>,
    clamp_min: Option<f64>,
    clamp_max: Option<f64>,
    prior: Option<f64>,
    max_range: Option<f64>,
    window: Option<(f64, f64)>,
    decay: Option<f64>,
    occupied_threshold: Option<f64>,
    batch: usize,
    matching: bool,
}

/// An occupancy-grid mapper: scans and clouds in, the map out as numpy arrays.
///
/// Keyword arguments (all optional): `sensor` (a preset — lidar, sonar16, ir6,
/// turtlebot360, urg04lx, bigwheelbot — a robot .toml path, or a `conegrid.Bag`),
/// `resolution` (m, 0.05), `backend` ("cpu", "gpu" or "auto"), `fusion` ("max", "sum",
/// "carve"), `filter` ("bayes", "fuzzy"), `p_hit`, `p_miss`, `clamp_min`, `clamp_max`,
/// `prior` (probabilities), `max_range` (m), `window` ((w, h) m of a rolling local map),
/// `decay` (half-life in s of scan time), `occupied_threshold` (probability), `batch`
/// (scans marked together) and `matching` (scan-to-map matching: scans go in at the
/// matched pose, `poses()` gives them). The defaults are `conegrid map`'s.
#[pyclass(module = "conegrid")]
pub struct Mapper {
    inner: conegrid::Mapper,
    localizer: Option<Localizer>,
    /// The pose each scan went in at (the matched one with matching).
    poses: Vec<Pose2>,
    occupied_threshold: i32,
}

impl Mapper {
    /// The observed area as the command line's `.npy` holds it.
    fn raster(&mut self, py: Python<'_>) -> PyResult<Raster> {
        let inner = &mut self.inner;
        py.detach(|| -> PyResult<Raster> {
            inner
                .map()
                .map_err(to_py)?
                .to_raster_within(None, DEFAULT_MAX_RASTER_CELLS)
                .map_err(|e| value_error(e.to_string()))
        })
    }

    /// Inserts `scans`, through the localizer when matching is on; `origin` names scan
    /// `i` in an error.
    fn insert_all(
        &mut self,
        py: Python<'_>,
        scans: &[Scan],
        origin: &(dyn Fn(usize) -> String + Sync),
    ) -> PyResult<()> {
        let (inner, localizer, poses) = (&mut self.inner, &mut self.localizer, &mut self.poses);
        py.detach(|| match localizer {
            Some(localizer) => {
                for (i, scan) in scans.iter().enumerate() {
                    let pose = localizer
                        .insert(inner, scan)
                        .map_err(|e| value_error(format!("{}: {e}", origin(i))))?;
                    poses.push(pose);
                }
                Ok(())
            }
            None => {
                for (k, chunk) in scans.chunks(inner.config().batch_scans).enumerate() {
                    inner.insert(chunk).map_err(|e| {
                        let i = k * inner.config().batch_scans + e.index;
                        match e.error {
                            conegrid::Error::Io { .. } | conegrid::Error::Gpu(_) => to_py(e.error),
                            other => value_error(format!("{}: {other}", origin(i))),
                        }
                    })?;
                }
                poses.extend(scans.iter().map(|s| s.pose));
                Ok(())
            }
        })
    }
}

#[pymethods]
impl Mapper {
    #[new]
    #[pyo3(signature = (**options))]
    fn py_new(py: Python<'_>, options: Option<&Bound<'_, PyDict>>) -> PyResult<Mapper> {
        let settings = Settings::from_kwargs(options, None)?;
        let localizer = if settings.matching {
            Some(Localizer::new(MatcherConfig::default()).map_err(to_py)?)
        } else {
            None
        };
        let config = settings.config;
        let inner = py.detach(|| conegrid::Mapper::new(config)).map_err(to_py)?;
        Ok(Mapper {
            inner,
            localizer,
            poses: Vec::new(),
            occupied_threshold: settings.occupied_threshold,
        })
    }

    /// Inserts one scan.
    ///
    /// `ranges`: a 1-D numpy float32 array, metres, one per beam; NaN is a beam not
    /// reported (left out), infinity and readings at or beyond the max range are
    /// no-returns (they clear free space as the sensor's no-return rule says). `pose`: (x, y, theta) of the robot base in the map
    /// frame (m, m, rad). `angle_min` / `angle_increment` (rad, relative to the sensor):
    /// the beam angles, as a LaserScan gives them; omitted, the sensor's own layout.
    /// `time` (s): the scan's stamp, for decay. `sensor`: index of the robot's sensor.
    /// `max_range` (m): the message's own limit, as a LaserScan's range_max.
    #[pyo3(signature = (ranges, pose, angle_min = None, angle_increment = None, time = None, sensor = 0, max_range = None))]
    #[allow(clippy::too_many_arguments)] // Python keyword arguments, one per field of a scan
    fn insert_scan(
        &mut self,
        py: Python<'_>,
        ranges: &Bound<'_, PyAny>,
        pose: &Bound<'_, PyAny>,
        angle_min: Option<f64>,
        angle_increment: Option<f64>,
        time: Option<f64>,
        sensor: usize,
        max_range: Option<f64>,
    ) -> PyResult<()> {
        let ranges = args::float32_vector(ranges, "ranges")?;
        let pose = args::pose2(pose)?;
        let layout = match (
            finite(angle_min, "angle_min")?,
            finite(angle_increment, "angle_increment")?,
        ) {
            (Some(start), Some(increment)) => Some(FanLayout { start, increment }),
            (None, None) => None,
            _ => {
                return Err(value_error(
                    "angle_min and angle_increment go together: give both or neither",
                ))
            }
        };
        let scan = Scan {
            pose,
            sensor,
            layout,
            line_max_range: max_range,
            // NaN is ROS's invalid reading: left out, as the bag reader leaves it out.
            ranges: args::vector_values(&ranges)
                .into_iter()
                .map(|r| (!r.is_nan()).then_some(r))
                .collect(),
            time: finite(time, "time")?,
        };
        let (inner, localizer) = (&mut self.inner, &mut self.localizer);
        let placed = py
            .detach(|| match localizer {
                Some(l) => l.insert(inner, &scan),
                None => inner.insert_scan(&scan).map(|()| scan.pose),
            })
            .map_err(to_py)?;
        self.poses.push(placed);
        Ok(())
    }

    /// Inserts one 3-D point cloud: `points` an N×3 numpy float32 array in the sensor
    /// frame (m; non-finite points are dropped), `pose` the 4×4 homogeneous map ← sensor
    /// transform. Heights are measured as the mapper's cloud model says (docs/clouds.md).
    #[pyo3(signature = (points, pose, time = None))]
    fn insert_cloud(
        &mut self,
        py: Python<'_>,
        points: &Bound<'_, PyAny>,
        pose: &Bound<'_, PyAny>,
        time: Option<f64>,
    ) -> PyResult<()> {
        let points = args::matrix::<f32>(points, "points", "float32", Some(3))?;
        let pose_array = args::matrix::<f64>(pose, "pose", "float64", Some(4))?;
        let m = pose_array.as_array();
        if m.shape() != [4, 4] {
            return Err(value_error(format!(
                "pose must be a 4×4 matrix, got shape {:?}",
                m.shape()
            )));
        }
        if [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]] != [0.0, 0.0, 0.0, 1.0] {
            return Err(value_error(
                "pose must be homogeneous: its last row must be (0, 0, 0, 1)",
            ));
        }
        let rows: [f64; 12] = std::array::from_fn(|i| m[(i / 4, i % 4)]);
        let transform = conegrid::io::kitti::matrix_to_transform(&rows)
            .map_err(|e| value_error(format!("pose: {e}")))?;
        let cloud = Cloud {
            pose: transform,
            band_frame: None,
            points: points
                .as_array()
                .rows()
                .into_iter()
                .map(|r| [r[0], r[1], r[2]])
                .collect(),
            time: finite(time, "time")?,
        };
        let inner = &mut self.inner;
        py.detach(|| inner.insert_cloud(&cloud)).map_err(to_py)?;
        self.poses.push(cloud.planar_pose());
        Ok(())
    }

    /// Inserts every scan of a log: a text log path (read for this mapper's sensors), a
    /// ROS 2 bag path, or a `conegrid.Bag`. A bag's scans refer to the bag's sensors, so
    /// the mapper must have been made with `sensor=` that bag (`conegrid.read_bag`).
    #[pyo3(signature = (log, skip_bad_lines = false))]
    fn insert_log(
        &mut self,
        py: Python<'_>,
        log: &Bound<'_, PyAny>,
        skip_bad_lines: bool,
    ) -> PyResult<()> {
        let loaded;
        let bag: &Bag = if let Ok(b) = log.cast::<Bag>() {
            loaded = b.clone();
            loaded.get()
        } else {
            let path: PathBuf = log.extract().map_err(|_| {
                pyo3::exceptions::PyTypeError::new_err(
                    "log must be a path (text log or ROS 2 bag) or a conegrid.Bag",
                )
            })?;
            if !bag::is_bag(&path) {
                let robot = self.inner.config().robot.clone();
                let scans = py.detach(|| read_text_log(&path, &robot, skip_bad_lines))?;
                let origin = |i: usize| format!("{} scan {}", path.display(), i + 1);
                return self.insert_all(py, &scans, &origin);
            }
            let b = Bound::new(py, read_bag(py, path)?)?;
            loaded = b;
            loaded.get()
        };
        let ours = sensor_names(&self.inner.config().robot);
        if ours != sensor_names(&bag.robot) {
            return Err(value_error(format!(
                "{}: the bag's sensors are {:?}, this mapper's {:?}: make the mapper with \
                 conegrid.Mapper(sensor=conegrid.read_bag(path))",
                bag.path.display(),
                sensor_names(&bag.robot),
                ours
            )));
        }
        let origin = |i: usize| format!("{} scan {}", bag.path.display(), i + 1);
        self.insert_all(py, &bag.scans, &origin)
    }

    /// The map's fixed-point log-odds as an `int32` array of shape (height, width): row 0
    /// is the largest y (image order), `conegrid.UNKNOWN` marks unobserved cells; equal
    /// to the command line's `PREFIX.npy` for the same scans. Divide by
    /// 2**`conegrid.LOGODDS_FRAC_BITS` for log-odds.
    fn log_odds<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i32>>> {
        let raster = self.raster(py)?;
        to_array(py, raster.height, raster.width, raster.cells)
    }

    /// p(occupied) per cell as `float32`, NaN where unobserved; `log_odds()`'s layout.
    fn probability<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let raster = self.raster(py)?;
        let cells = raster
            .cells
            .iter()
            .map(|&v| {
                conegrid::Cell::from_raw(v)
                    .probability()
                    .map_or(f32::NAN, |p| p as f32)
            })
            .collect();
        to_array(py, raster.height, raster.width, cells)
    }

    /// ROS `nav_msgs/OccupancyGrid` values as `int8`: -1 unknown, 0..100 the occupancy
    /// percentage; `log_odds()`'s layout (flip rows with `[::-1]` for the message's
    /// lowest-y-first order).
    fn occupancy<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i8>>> {
        let raster = self.raster(py)?;
        let cells = raster
            .cells
            .iter()
            .map(|&v| conegrid::cell::ros_occupancy(v))
            .collect();
        to_array(py, raster.height, raster.width, cells)
    }

    /// Metres per cell.
    #[getter]
    fn resolution(&self) -> f64 {
        self.inner.config().resolution
    }

    /// (x, y) in metres of the lower-left corner of the arrays' lower-left cell (the
    /// last row's first), as map_server's `origin`.
    #[getter]
    fn origin(&mut self, py: Python<'_>) -> PyResult<(f64, f64)> {
        let (cx, cy) = self.origin_cell(py)?;
        let r = self.inner.config().resolution;
        Ok((f64::from(cx) * r, f64::from(cy) * r))
    }

    /// Cell coordinates of the arrays' lower-left cell.
    #[getter]
    fn origin_cell(&mut self, py: Python<'_>) -> PyResult<(i32, i32)> {
        Ok(self.raster(py)?.origin_cell)
    }

    /// The cell at (x, y) metres: its log-odds (fixed point), or None where unobserved.
    fn cell_at(&mut self, x: f64, y: f64) -> PyResult<Option<i32>> {
        let cell = self.inner.cell_at(x, y).map_err(to_py)?;
        Ok(match cell {
            conegrid::Cell::Unknown => None,
            known => Some(known.to_raw()),
        })
    }

    /// The log-odds of the `width` × `height` cells whose lower-left cell is (`x`, `y`)
    /// (cell coordinates), in `log_odds()`'s layout.
    fn read_region<'py>(
        &mut self,
        py: Python<'py>,
        x: i32,
        y: i32,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyArray2<i32>>> {
        let rect = CellRect {
            x,
            y,
            width,
            height,
        };
        let raster = self.inner.read_region(rect).map_err(to_py)?;
        to_array(py, raster.height, raster.width, raster.cells)
    }

    /// The tiles (tile x, tile y; `conegrid.TILE_SIZE` cells a side) changed since the
    /// last call, and forgets them.
    fn take_changed_tiles(&mut self) -> PyResult<Vec<(i32, i32)>> {
        self.inner.take_changed_tiles().map_err(to_py)
    }

    /// The pose every scan went in at as an N×3 float64 array (x, y, theta): the matched
    /// pose with `matching=True`, the given one otherwise.
    fn poses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let flat: Vec<f64> = self
            .poses
            .iter()
            .flat_map(|p| [p.x, p.y, p.theta])
            .collect();
        Array1::from(flat)
            .into_pyarray(py)
            .reshape([self.poses.len(), 3])
            .expect("three numbers per pose")
    }

    /// Writes PREFIX.pgm, .yaml, .png, .npy and .state.json as `conegrid map --out PREFIX`
    /// does (the same library function, byte-identical files), atomically. Returns the
    /// paths written.
    fn save<'py>(&mut self, py: Python<'py>, prefix: PathBuf) -> PyResult<Bound<'py, PyDict>> {
        let raster = self.raster(py)?;
        let state = self.inner.state(&raster);
        let classify = Classify {
            occupied_at_or_above: self.occupied_threshold,
            fuzzy: self.inner.fusion().is_fuzzy(),
        };
        let files = py
            .detach(|| mapfile::write_map(&prefix, &raster, &state, &classify))
            .map_err(to_py)?;
        let d = PyDict::new(py);
        d.set_item("pgm", files.pgm)?;
        d.set_item("yaml", files.yaml)?;
        d.set_item("png", files.png)?;
        d.set_item("npy", files.npy)?;
        d.set_item("state", files.state)?;
        Ok(d)
    }

    /// Scans inserted, cell updates applied, beams and hits.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("scans", s.scans)?;
        d.set_item("cell_updates", s.cell_updates)?;
        d.set_item("beams", s.beams.beams)?;
        d.set_item("hits", s.beams.hits)?;
        d.set_item("no_returns", s.beams.no_returns)?;
        Ok(d)
    }

    /// Which backend maps (and on which adapter).
    #[getter]
    fn backend(&self) -> String {
        self.inner.backend_note().to_string()
    }

    /// Warnings the mapper has collected since the last call (a GPU fallback, ...).
    fn take_notes(&mut self) -> Vec<String> {
        self.inner.take_notes()
    }

    fn __repr__(&self) -> String {
        format!(
            "Mapper({} scans at {} m on {})",
            self.inner.stats().scans,
            self.inner.config().resolution,
            self.inner.backend_note()
        )
    }
}

/// `cells` (row-major) as a (height, width) numpy array, without copying them.
fn to_array<T: numpy::Element>(
    py: Python<'_>,
    height: usize,
    width: usize,
    cells: Vec<T>,
) -> PyResult<Bound<'_, PyArray2<T>>> {
    let array = Array2::from_shape_vec((height, width), cells)
        .map_err(|e| value_error(format!("raster shape: {e}")))?;
    Ok(array.into_pyarray(py))
}
