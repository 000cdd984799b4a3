//! The high-level mapper: a configuration, a map and a backend. Scans go in, in log
//! order; the map comes out. This is what the command line drives and what a program
//! embedding conegrid uses.
//!
//! A live loop inserts each scan as it arrives and publishes only the tiles that changed:
//!
//! ```
//! use conegrid::scan::{FanLayout, Pose2, Scan};
//! use conegrid::sensor::Robot;
//! use conegrid::{BackendChoice, CellRect, Mapper, MapperConfig, RollingWindow};
//!
//! let mut config = MapperConfig::new(Robot::preset("lidar")?);
//! config.backend = BackendChoice::Cpu;
//! config.window = Some(RollingWindow::new(20.0, 20.0)); // a local map around the robot
//! let mut mapper = Mapper::new(config)?;
//! // Stand-in for a sensor driver: a robot driving along x with a 181-beam lidar.
//! let scans = (0..20).map(|i| Scan {
//!     pose: Pose2::new(0.1 * i as f64, 0.0, 0.0),
//!     sensor: 0,
//!     layout: Some(FanLayout { start: -1.57, increment: 3.14 / 180.0 }),
//!     line_max_range: None,
//!     ranges: vec![Some(4.0); 181],
//!     time: Some(0.1 * i as f64),
//! });
//! let mut published = 0;
//! for scan in scans {
//!     mapper.insert_scan(&scan)?;
//!     for tile in mapper.take_changed_tiles()? {
//!         let cells = mapper.read_region(CellRect::of_tiles(tile, tile))?;
//!         let _ros: Vec<i8> = cells.cells.iter().map(|&c| conegrid::cell::ros_occupancy(c)).collect();
//!         published += 1; // send `_ros` as a map_msgs/OccupancyGridUpdate
//!     }
//! }
//! assert!(published > 0);
//! assert_eq!(mapper.stats().scans, 20);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::backend::{AdapterChoice, BackendChoice};
use crate::cell::Cell;
use crate::cloud::{Cloud, CloudModel, PointStats, Segment};
use crate::cpu;
use crate::decay::{Decay, DecayClock};
use crate::error::{Error, GpuError, Result};
use crate::fuzzy::Filter;
use crate::map::{CellRect, Raster, TileCoord, TileMap};
use crate::model::{Fusion, OccupancyModel, QuantModel};
/// What quantizing the beams counted (hits, no-returns, what was skipped), in [`MapStats`]
/// and the saved map state.
pub use crate::quantize::BeamStats;
use crate::quantize::{GridGeometry, QuantBeam, Quantizer};
use crate::scan::{Pose2, Scan};
use crate::sensor::{Robot, Sensor, Spread};
use crate::window::{RollingWindow, WindowTiles};
use rayon::prelude::*;

/// The most cells [`Mapper::read_region`] reads at once: 2^30 (4 GiB of cells), 16 times
/// a 16,384 × 16,384 map.
pub const MAX_REGION_CELLS: u64 = 1 << 30;

/// Everything that decides what a map looks like.
#[derive(Clone, Debug)]
#[non_exhaustive]
pub struct MapperConfig {
    /// The sensors, in the order scans refer to them.
    pub robot: Robot,
    /// Metres per cell.
    pub resolution: f64,
    /// The binary Bayes filter's probabilities (hit, miss, clamps, prior).
    pub model: OccupancyModel,
    /// How several beams' evidence for one cell in one scan becomes one update.
    pub fusion: Fusion,
    /// Occupied evidence spread to the neighbours of a hit; `None`: hit cells only.
    pub spread: Option<Spread>,
    /// CPU, GPU, or GPU with a CPU fallback.
    pub backend: BackendChoice,
    /// Which GPU adapter the GPU backend opens.
    pub adapter: AdapterChoice,
    /// Scans marked together before being applied in order (memory vs. parallelism).
    pub batch_scans: usize,
    /// Options of the GPU backend (ignored by the CPU path).
    pub gpu: crate::backend::GpuOptions,
    /// Keep only a window around the robot (a rolling local map); `None`: the whole map.
    pub window: Option<RollingWindow>,
    /// Let evidence fade toward the prior with the scans' timestamps; `None`: no decay.
    pub decay: Option<Decay>,
    /// The Bayes filter (log-odds, with `model` and `fusion`) or fuzzy-set fusion of
    /// empty and occupied memberships ([`crate::fuzzy`]; `model` and `fusion` unused).
    pub filter: Filter,
    /// How the points of 3-D clouds become marks and clears ([`Mapper::insert_clouds`]).
    pub cloud: CloudModel,
}

impl MapperConfig {
    /// Defaults: 5 cm cells, OctoMap's model, `max` fusion, no spread, automatic backend;
    /// the robot's [`crate::sensor::Tuning`] replaces the model's probabilities and the
    /// fusion where it sets them (the `sonar16` and `ir6` presets do).
    pub fn new(robot: Robot) -> Self {
        MapperConfig {
            model: robot.tuning.model(OccupancyModel::default()),
            fusion: robot.tuning.fusion.unwrap_or(Fusion::Max),
            robot,
            resolution: 0.05,
            spread: None,
            backend: BackendChoice::Auto,
            adapter: AdapterChoice::default(),
            batch_scans: 1024,
            gpu: crate::backend::GpuOptions::default(),
            window: None,
            decay: None,
            filter: Filter::Bayes,
            cloud: CloudModel::default(),
        }
    }

    /// A configuration for mapping 3-D clouds with `cloud`, the other defaults of
    /// [`MapperConfig::new`]. (Its robot, which only planar scans refer to, is the
    /// `lidar` preset.)
    pub fn for_clouds(cloud: CloudModel) -> Self {
        let robot = Robot::preset("lidar").expect("the lidar preset is valid");
        MapperConfig {
            cloud,
            ..MapperConfig::new(robot)
        }
    }

    /// The per-scan rule the engines run: `fusion` under the Bayes filter, the fuzzy
    /// rule with its quantized degrees under the fuzzy filter.
    pub fn engine_fusion(&self) -> Result<Fusion> {
        Ok(match &self.filter {
            Filter::Bayes => self.fusion,
            Filter::Fuzzy(m) => Fusion::Fuzzy(m.quantize()?),
        })
    }
}

/// What the mapper has done so far. A cloud counts as a scan.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct MapStats {
    /// Scans inserted.
    pub scans: u64,
    /// What happened to their beams (hits, no-returns, beams left out and why).
    pub beams: BeamStats,
    /// Fused cell updates: each cell counts once per scan that marked it.
    pub cell_updates: u64,
    /// What happened to the points of the clouds inserted (their rays are counted in
    /// `beams`).
    pub points: PointStats,
}

/// A scan could not be inserted; scans before it are in the map.
#[derive(Debug, thiserror::Error)]
#[error("scan {index}: {error}")]
#[non_exhaustive]
pub struct InsertError {
    /// Index of the failing scan in the slice given to [`Mapper::insert`].
    pub index: usize,
    #[source]
    /// Why it failed.
    pub error: Error,
}

/// The backend actually in use.
enum Engine {
    Cpu(cpu::CpuMapper),
    Gpu(Box<crate::gpu::GpuMapper>),
}

/// Builds a map from scans.
pub struct Mapper {
    config: MapperConfig,
    quantizer: Quantizer,
    map: TileMap,
    engine: Engine,
    stats: MapStats,
    /// Human-readable note on the backend choice (e.g. why `auto` picked the CPU).
    backend_note: String,
    /// Warnings for the user (e.g. that `auto` moved to the CPU), until taken.
    notes: Vec<String>,
    /// The tiles the rolling window keeps now; `None` before the first scan or without
    /// a window.
    window_tiles: Option<WindowTiles>,
    /// The decay clock: how far evidence has faded.
    decay: Option<DecayClock>,
    /// The changed tiles taken from the map for one reader and not yet by the other.
    changes: ChangeReaders,
    /// Host seconds spent quantizing, until taken.
    quantize_seconds: f64,
}

/// One reader of the map's changed tiles through the mapper. Reader 0 is the caller
/// ([`Mapper::take_changed_tiles`], e.g. a publisher); others (a localizer's lookup
/// grids) get theirs from [`Mapper::add_change_reader`]. Each reader gets every change
/// once, whichever takes first, so a node that publishes changed tiles and localizes does
/// not take the changes from its own matcher.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ChangeReader(usize);

impl ChangeReader {
    const CALLER: ChangeReader = ChangeReader(0);
}

/// Per [`ChangeReader`]: `None` before its first take (which reports every observed
/// tile), else the changes taken from the map since its last take by another reader.
struct ChangeReaders {
    pending: Vec<Option<Vec<TileCoord>>>,
}

impl Default for ChangeReaders {
    fn default() -> Self {
        ChangeReaders {
            pending: vec![None],
        }
    }
}

impl ChangeReaders {
    /// Every reader's next take reports the whole map again; the readers stay.
    fn restart(&mut self) {
        self.pending.iter_mut().for_each(|p| *p = None);
    }
}

/// What the mapper takes in order: a planar scan or a 3-D cloud. Each is quantized on
/// its own (in parallel) and then mapped as one scan.
trait Frame: Sync {
    /// The pose the rolling window follows.
    fn planar_pose(&self) -> Pose2;
    /// The timestamp decay reads.
    fn time(&self) -> Option<f64>;
    /// Beams or points: what a batch's memory grows with.
    fn weight(&self) -> usize;
    /// Appends the frame's integer beams.
    fn quantize(
        &self,
        q: &Quantizer,
        cloud: &CloudModel,
        out: &mut Vec<QuantBeam>,
        st: &mut Quantized,
    ) -> Result<()>;
}

/// The counts of quantizing frames.
#[derive(Default)]
struct Quantized {
    beams: BeamStats,
    points: PointStats,
}

impl Frame for Scan {
    fn planar_pose(&self) -> Pose2 {
        self.pose
    }
    fn time(&self) -> Option<f64> {
        self.time
    }
    fn weight(&self) -> usize {
        self.ranges.len()
    }
    fn quantize(
        &self,
        q: &Quantizer,
        _: &CloudModel,
        out: &mut Vec<QuantBeam>,
        st: &mut Quantized,
    ) -> Result<()> {
        out.reserve(self.ranges.len());
        q.quantize_scan(self, out, &mut st.beams)
    }
}

impl Frame for Cloud {
    fn planar_pose(&self) -> Pose2 {
        Cloud::planar_pose(self)
    }
    fn time(&self) -> Option<f64> {
        self.time
    }
    fn weight(&self) -> usize {
        self.points.len()
    }
    fn quantize(
        &self,
        q: &Quantizer,
        model: &CloudModel,
        out: &mut Vec<QuantBeam>,
        st: &mut Quantized,
    ) -> Result<()> {
        let mut segments: Vec<Segment> = Vec::new();
        q.quantize_cloud(
            self,
            model,
            &mut segments,
            out,
            &mut st.beams,
            &mut st.points,
        )
    }
}

/// At most this many beams (scans) or points (clouds) are quantized into one batch, so
/// that a batch of dense clouds stays in memory: 2^22, 16 clouds of an OS1-128.
const MAX_BATCH_WEIGHT: usize = 1 << 22;

/// A batch's beams, its counts, and the first bad frame's error (the beams of the frames
/// before it are there).
type QuantizedBatch = (Vec<Vec<QuantBeam>>, Quantized, Option<InsertError>);

/// Quantizes scans or clouds in parallel; on the first bad one returns the good ones
/// before it and the error.
fn quantize_frames<F: Frame>(q: &Quantizer, cloud: &CloudModel, frames: &[F]) -> QuantizedBatch {
    let results: Vec<Result<(Vec<QuantBeam>, Quantized)>> = frames
        .par_iter()
        .map(|f| {
            let mut beams = Vec::new();
            let mut st = Quantized::default();
            f.quantize(q, cloud, &mut beams, &mut st)?;
            Ok((beams, st))
        })
        .collect();
    let mut out = Vec::with_capacity(results.len());
    let mut stats = Quantized::default();
    for (i, r) in results.into_iter().enumerate() {
        match r {
            Ok((b, st)) => {
                stats.beams.add(&st.beams);
                stats.points.add(&st.points);
                out.push(b);
            }
            Err(error) => return (out, stats, Some(InsertError { index: i, error })),
        }
    }
    (out, stats, None)
}

/// What one run of scans with the same window and decay step needs before it goes in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct SegmentKey {
    window: Option<WindowTiles>,
    decay_step: Option<i64>,
}

impl Mapper {
    /// A mapper with an empty map.
    pub fn new(config: MapperConfig) -> Result<Mapper> {
        Self::with_map(config, TileMap::new(), MapStats::default())
    }

    /// A mapper that continues a map written earlier (`Mapper::resume`). The configuration
    /// must give the same integer model, fusion, spread and resolution: the fingerprint
    /// string and the state's own `model`, `fusion` and `resolution` fields are all
    /// compared. `path` is the prefix the map was read from ([`crate::mapfile::read_map`]);
    /// what differs is an [`Error::Resume`] naming `PREFIX.state.json` (and the field), a
    /// raster not aligned to tiles one naming `PREFIX.npy`.
    pub fn resume(
        config: MapperConfig,
        raster: &Raster,
        state: &crate::mapfile::MapState,
        path: &std::path::Path,
    ) -> Result<Mapper> {
        let probe = Self::new_quantizer(&config)?;
        let want = fingerprint(&config, &probe);
        let files = crate::mapfile::paths(path);
        if state.config_fingerprint != want {
            return Err(Error::Resume {
                path: files.state,
                message: format!(
                    "it was made with a different model or grid: {} (now {want})",
                    state.config_fingerprint
                ),
            });
        }
        check_resumed_state(state, &config, probe.model(), path)?;
        let map = TileMap::from_raster(raster).map_err(|message| Error::Resume {
            path: files.npy,
            message,
        })?;
        let stats = MapStats {
            scans: state.scans_inserted,
            cell_updates: state.cell_updates,
            beams: state.beams,
            points: state.points,
        };
        Self::with_map(config, map, stats)
    }

    pub(crate) fn new_quantizer(config: &MapperConfig) -> Result<Quantizer> {
        if config.batch_scans == 0 {
            return Err(Error::Config("batch size must be at least one scan".into()));
        }
        if let Some(w) = &config.window {
            w.validate()?;
        }
        if let Some(d) = &config.decay {
            d.validate()?;
        }
        let mut model = config.model.quantize()?;
        if let Fusion::Fuzzy(_) = config.engine_fusion()? {
            if config.decay.is_some() {
                return Err(Error::Config(
                    "decay fades log-odds toward the prior; it does not apply to the fuzzy filter"
                        .into(),
                ));
            }
            // Fuzzy evidence is a degree level: full weight is every level, for both sets.
            model.hit = crate::fuzzy::LEVELS;
            model.miss = crate::fuzzy::LEVELS;
        }
        let quantizer = Quantizer::new(&config.robot, config.resolution, model, config.spread)?;
        quantizer.check_cloud_model(&config.cloud)?;
        Ok(quantizer)
    }

    fn with_map(config: MapperConfig, map: TileMap, stats: MapStats) -> Result<Mapper> {
        let quantizer = Self::new_quantizer(&config)?;
        let (engine, backend_note) = Self::new_engine(&config, &quantizer)?;
        let decay = config.decay.map(DecayClock::new);
        Ok(Mapper {
            config,
            quantizer,
            map,
            engine,
            stats,
            backend_note,
            notes: Vec::new(),
            window_tiles: None,
            decay,
            changes: ChangeReaders::default(),
            quantize_seconds: 0.0,
        })
    }

    fn new_engine(config: &MapperConfig, quantizer: &Quantizer) -> Result<(Engine, String)> {
        let fusion = config.engine_fusion()?;
        let gpu = |adapters| {
            crate::gpu::GpuMapper::new(
                &config.gpu,
                &config.adapter,
                adapters,
                fusion,
                quantizer.tables(),
                quantizer.model(),
            )
        };
        Ok(match &config.backend {
            BackendChoice::Cpu => (
                Engine::Cpu(cpu::CpuMapper::new()),
                "cpu (rayon)".to_string(),
            ),
            BackendChoice::Gpu => {
                let gpu = gpu(crate::gpu::Adapters::Any)?;
                let note = format!("gpu ({})", gpu.adapter_summary());
                (Engine::Gpu(Box::new(gpu)), note)
            }
            BackendChoice::Auto => match gpu(crate::gpu::Adapters::HardwareOnly) {
                Ok(gpu) => {
                    let note = format!("gpu ({}), chosen by auto", gpu.adapter_summary());
                    (Engine::Gpu(Box::new(gpu)), note)
                }
                Err(e) => (
                    Engine::Cpu(cpu::CpuMapper::new()),
                    format!("cpu (rayon), chosen by auto: {e}"),
                ),
            },
        })
    }

    /// Warnings since the last call, for the caller to show (the library never prints):
    /// e.g. that `BackendChoice::Auto` moved to the CPU path after a GPU failure.
    pub fn take_notes(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notes)
    }

    /// Which backend is in use, and why.
    pub fn backend_note(&self) -> &str {
        &self.backend_note
    }

    /// The configuration the mapper was built with.
    pub fn config(&self) -> &MapperConfig {
        &self.config
    }

    /// The per-scan rule in use: the configured fusion, or the fuzzy filter's rule.
    pub fn fusion(&self) -> Fusion {
        self.config
            .engine_fusion()
            .expect("checked when the mapper was built")
    }

    /// The occupancy model in the fixed point the map holds (prior, hit and miss
    /// updates, clamps), as every backend applies it.
    pub fn model(&self) -> &crate::model::QuantModel {
        self.quantizer.model()
    }

    /// The quantizer that turns this mapper's scans into integer beams.
    pub(crate) fn quantizer(&self) -> &Quantizer {
        &self.quantizer
    }

    /// Counts of what was inserted so far.
    pub fn stats(&self) -> &MapStats {
        &self.stats
    }

    /// Inserts scans in order. On error, the scans before the failing one are in the map.
    ///
    /// The result does not depend on how a stream is cut into calls: inserting scans one
    /// at a time ([`Mapper::insert_scan`]) or all at once gives the same bits. Scans are
    /// marked in batches of [`MapperConfig::batch_scans`]; with a rolling window or decay,
    /// a batch also ends where the window moves or the decay clock ticks, so both happen
    /// between the same two scans whatever the batching.
    pub fn insert(&mut self, scans: &[Scan]) -> std::result::Result<(), InsertError> {
        self.insert_frames(scans)
    }

    /// Inserts 3-D point clouds in order, each projected into the grid by
    /// [`MapperConfig::cloud`] ([`crate::cloud`]) and then mapped as one scan: one update
    /// per cell per cloud, the same fusion, window, decay and batching as
    /// [`Mapper::insert`], and the same bits on every backend. Scans and clouds may be
    /// interleaved across calls. On error, the clouds before the failing one are in the
    /// map.
    pub fn insert_clouds(&mut self, clouds: &[Cloud]) -> std::result::Result<(), InsertError> {
        self.insert_frames(clouds)
    }

    /// Inserts one cloud: the streaming form of [`Mapper::insert_clouds`].
    pub fn insert_cloud(&mut self, cloud: &Cloud) -> Result<()> {
        self.insert_clouds(std::slice::from_ref(cloud))
            .map_err(|e| e.error)
    }

    fn insert_frames<F: Frame>(&mut self, frames: &[F]) -> std::result::Result<(), InsertError> {
        let mut start = 0;
        // The next batch, quantized while the GPU maps the one before.
        let mut ahead: Option<QuantizedBatch> = None;
        while start < frames.len() {
            let at = |e: Error, i: usize| InsertError {
                index: start + i,
                error: e,
            };
            let key = self.segment_key(&frames[start]).map_err(|e| at(e, 0))?;
            let end = self.batch_end(frames, start, key);
            self.enter_segment(key).map_err(|e| at(e, 0))?;
            let (beams, quantized, err) = match ahead.take() {
                Some(batch) => batch,
                None => self.timed_quantize(&frames[start..end]),
            };
            // A bad frame ends the batch, and so the call: nothing to quantize ahead then.
            let next = match (&err, &self.engine) {
                (None, Engine::Gpu(_)) if end < frames.len() => self
                    .segment_key(&frames[end])
                    .ok()
                    .map(|k| end..self.batch_end(frames, end, k)),
                _ => None,
            };
            let inserted = match next {
                Some(range) => {
                    let (quantizer, cloud) = (self.quantizer.clone(), self.config.cloud.clone());
                    let chunk = &frames[range];
                    std::thread::scope(|scope| {
                        let host = scope.spawn(move || {
                            let started = std::time::Instant::now();
                            let batch = quantize_frames(&quantizer, &cloud, chunk);
                            (batch, started.elapsed().as_secs_f64())
                        });
                        let inserted = self.insert_quantized(&beams);
                        let (batch, seconds) = host.join().expect("quantizing does not panic");
                        self.quantize_seconds += seconds;
                        ahead = Some(batch);
                        inserted
                    })
                }
                None => self.insert_quantized(&beams),
            };
            inserted.map_err(|mut e| {
                e.index += start;
                e
            })?;
            self.stats.beams.add(&quantized.beams);
            self.stats.points.add(&quantized.points);
            self.leave_segment().map_err(|e| at(e, beams.len()))?;
            if let Some(mut e) = err {
                e.index += start;
                return Err(e);
            }
            start = end;
        }
        Ok(())
    }

    /// Where the batch that starts at `start` (whose segment key is `key`) ends: at
    /// [`MapperConfig::batch_scans`] frames, at [`MAX_BATCH_WEIGHT`] beams or points, where
    /// the window moves or the decay clock ticks, or before a bad frame.
    fn batch_end<F: Frame>(&self, frames: &[F], start: usize, key: SegmentKey) -> usize {
        let mut end = start + 1;
        let mut weight = frames[start].weight();
        while end < frames.len() && end - start < self.config.batch_scans {
            weight += frames[end].weight();
            if weight > MAX_BATCH_WEIGHT {
                break;
            }
            match self.segment_key(&frames[end]) {
                Ok(k) if k == key => end += 1,
                // A bad frame ends the batch; it fails in its own turn.
                _ => break,
            }
        }
        end
    }

    /// Quantizes `frames` on the host, adding the time to [`Mapper::take_quantize_seconds`].
    fn timed_quantize<F: Frame>(&mut self, frames: &[F]) -> QuantizedBatch {
        let started = std::time::Instant::now();
        let batch = quantize_frames(&self.quantizer, &self.config.cloud, frames);
        self.quantize_seconds += started.elapsed().as_secs_f64();
        batch
    }

    /// Seconds spent on the host projecting and quantizing frames since the last call
    /// (with a GPU, mostly while the GPU maps the batch before).
    pub fn take_quantize_seconds(&mut self) -> f64 {
        std::mem::take(&mut self.quantize_seconds)
    }

    /// Inserts one scan: the streaming form of [`Mapper::insert`], with the same result
    /// as inserting the whole stream at once. Then [`Mapper::take_changed_tiles`] says
    /// what to publish.
    pub fn insert_scan(&mut self, scan: &Scan) -> Result<()> {
        self.insert(std::slice::from_ref(scan)).map_err(|e| e.error)
    }

    /// Where the frame's run of frames stands: the window tiles around its pose and the
    /// decay step of its timestamp.
    fn segment_key(&self, frame: &impl Frame) -> Result<SegmentKey> {
        let grid = self.quantizer.grid();
        let window = match &self.config.window {
            Some(w) => Some(w.tiles_around(&grid, &frame.planar_pose())?),
            None => None,
        };
        let decay_step = match &self.decay {
            Some(clock) => Some(clock.step_of(frame.time())?),
            None => None,
        };
        Ok(SegmentKey { window, decay_step })
    }

    /// Before a run of scans: fades the map to the run's decay step and moves the window.
    fn enter_segment(&mut self, key: SegmentKey) -> Result<()> {
        if let (Some(clock), Some(step)) = (&mut self.decay, key.decay_step) {
            let steps = clock.advance_to(step);
            if steps > 0 {
                let model = *self.quantizer.model();
                let clock = *clock;
                self.edit_host_map(|map| clock.fade(map, &model, steps))?;
            }
        }
        if key.window.is_some() && key.window != self.window_tiles {
            self.window_tiles = key.window;
            self.crop_to_window()?;
        }
        Ok(())
    }

    /// After a run of scans: forgets what its beams marked outside the window.
    fn leave_segment(&mut self) -> Result<()> {
        self.crop_to_window()
    }

    /// Forgets the tiles outside the window, on the host and on the GPU (which writes
    /// its changes back first).
    fn crop_to_window(&mut self) -> Result<()> {
        let Some(w) = self.window_tiles else {
            return Ok(());
        };
        self.sync()?;
        let removed = self.map.retain_tiles(|c| w.contains(c));
        if let Engine::Gpu(gpu) = &mut self.engine {
            gpu.forget_tiles(&removed);
        }
        Ok(())
    }

    /// Runs an edit of every tile of the host map (decay): brings the map back from the
    /// GPU first, and afterwards drops what the GPU holds, since the host map is then the
    /// only current copy.
    fn edit_host_map(&mut self, edit: impl FnOnce(&mut TileMap)) -> Result<()> {
        self.sync()?;
        edit(&mut self.map);
        if let Engine::Gpu(gpu) = &mut self.engine {
            gpu.clear()?;
        }
        Ok(())
    }

    /// The tiles whose cells changed since the last call, sorted (tiles that left the
    /// rolling window included: their cells read unknown now). The same on every
    /// backend; a live publisher sends just these.
    pub fn take_changed_tiles(&mut self) -> Result<Vec<TileCoord>> {
        self.take_changes_for(ChangeReader::CALLER)
    }

    /// A new reader of the changed tiles, besides the caller's: its first take reports
    /// every observed tile.
    pub(crate) fn add_change_reader(&mut self) -> ChangeReader {
        self.changes.pending.push(None);
        ChangeReader(self.changes.pending.len() - 1)
    }

    /// [`Mapper::take_changed_tiles`] for `reader`: the first take reports every
    /// observed tile, later ones what changed since that reader's last.
    pub(crate) fn take_changes_for(&mut self, reader: ChangeReader) -> Result<Vec<TileCoord>> {
        self.sync()?;
        let fresh = self.map.take_changed_tiles();
        let mine = reader.0;
        if mine >= self.changes.pending.len() {
            // A reader made by another mapper: new here, so its first take is all.
            self.changes.pending.resize(mine + 1, None);
        }
        for (i, pending) in self.changes.pending.iter_mut().enumerate() {
            if let (true, Some(p)) = (i != mine, pending) {
                p.extend_from_slice(&fresh);
                // A reader that stopped taking holds each tile at most about twice.
                if p.len() > 2 * self.map.tiles().len() + 64 {
                    p.sort_unstable();
                    p.dedup();
                }
            }
        }
        let mut out = match self.changes.pending[mine].replace(Vec::new()) {
            Some(mut p) => {
                p.extend(fresh);
                p
            }
            None => {
                let mut all: Vec<TileCoord> = self
                    .map
                    .tiles()
                    .iter()
                    .filter(|t| t.is_observed())
                    .map(|t| t.coord)
                    .collect();
                all.extend(fresh);
                all
            }
        };
        out.sort_unstable();
        out.dedup();
        Ok(out)
    }

    /// World ↔ cell conversion of this map (the quantizer's rounding).
    pub fn grid(&self) -> GridGeometry {
        self.quantizer.grid()
    }

    /// The cell holding world point `(x, y)` (metres); an error outside the map's extent.
    pub fn cell_at(&mut self, x: f64, y: f64) -> Result<Cell> {
        let (cx, cy) = self.grid().cell_of(x, y).ok_or_else(|| {
            Error::OutOfRange(format!("point ({x}, {y}) m is outside the map's extent"))
        })?;
        Ok(self.map()?.cell(cx, cy))
    }

    /// The cells of `rect`, without copying the rest of the map (row 0 at the largest y).
    /// An error ([`Error::OutOfRange`]) when the rectangle runs past the cell
    /// coordinates' range or holds more than [`MAX_REGION_CELLS`] cells, so that a wrong
    /// size is refused instead of exhausting memory.
    pub fn read_region(&mut self, rect: CellRect) -> Result<Raster> {
        let end = |start: i32, len: u32| i64::from(start) + i64::from(len);
        let cells = u64::from(rect.width) * u64::from(rect.height);
        if end(rect.x, rect.width) > i64::from(i32::MAX) + 1
            || end(rect.y, rect.height) > i64::from(i32::MAX) + 1
            || cells > MAX_REGION_CELLS
        {
            return Err(Error::OutOfRange(format!(
                "region {} x {} cells at ({}, {}): past the cell coordinates or over {MAX_REGION_CELLS} cells",
                rect.width, rect.height, rect.x, rect.y
            )));
        }
        Ok(self.map()?.region(rect))
    }

    /// The cells the rolling window keeps now (`None` without a window or before the
    /// first scan): the local map's extent, whole tiles around the robot's tile.
    pub fn window(&self) -> Option<CellRect> {
        self.window_tiles.map(|w| w.rect())
    }

    /// Adds a sensor to the robot (a live stream meeting a new sensor frame) and returns
    /// its index for [`Scan::sensor`]. The map and counters stay.
    pub fn add_sensor(&mut self, sensor: Sensor) -> Result<usize> {
        let mut config = self.config.clone();
        config.robot.sensors.push(sensor);
        let quantizer = Self::new_quantizer(&config)?;
        if let Engine::Gpu(_) = &self.engine {
            // The GPU holds the quantizer's tables: start it over on the current map.
            self.sync()?;
            let (engine, note) = Self::new_engine(&config, &quantizer)?;
            self.engine = engine;
            self.backend_note = note;
        }
        self.quantizer = quantizer;
        self.config = config;
        Ok(self.config.robot.sensors.len() - 1)
    }

    fn sync(&mut self) -> Result<()> {
        if let Engine::Gpu(gpu) = &mut self.engine {
            gpu.sync_to_host(&mut self.map)?;
        }
        Ok(())
    }

    /// Inserts scans that are already quantized (by this mapper's [`Quantizer`]).
    ///
    /// With `BackendChoice::Auto`, a GPU failure moves the mapper to the CPU path for good
    /// (with a note, [`Mapper::take_notes`]) and the scans the GPU did not apply are
    /// applied there, so the map is what an all-CPU run gives; if the host map cannot be
    /// made current first, the error is returned. With `BackendChoice::Gpu` the error is returned
    /// and the map holds the scans before the failing GPU batch; the error's index is
    /// the first scan not applied.
    pub(crate) fn insert_quantized(
        &mut self,
        scans: &[Vec<QuantBeam>],
    ) -> std::result::Result<(), InsertError> {
        let fusion = self.fusion();
        let cpu_batch = |cpu: &mut cpu::CpuMapper, map: &mut TileMap, scans, q: &Quantizer| {
            cpu.insert_batch(map, scans, q.tables(), q.model(), fusion)
        };
        let updates = match &mut self.engine {
            Engine::Cpu(cpu) => cpu_batch(cpu, &mut self.map, scans, &self.quantizer),
            Engine::Gpu(gpu) => match gpu.insert_scans(&mut self.map, scans) {
                Ok(updates) => updates,
                Err(failure) => {
                    // What the GPU applied before it failed is in the map either way.
                    self.stats.scans += failure.scans_done as u64;
                    self.stats.cell_updates += failure.updates_done;
                    let index = failure.scans_done;
                    if self.config.backend != BackendChoice::Auto {
                        return Err(InsertError {
                            index,
                            error: failure.error.into(),
                        });
                    }
                    if !(gpu.host_is_current() || gpu.sync_to_host(&mut self.map).is_ok()) {
                        let error = Error::Gpu(failure.error.followed_by(
                            "the CPU path cannot take over: tiles held only by the GPU are lost (write-back mode)",
                        ));
                        return Err(InsertError { index, error });
                    }
                    // GPU errors name the adapter where one was chosen; say it here for
                    // any that does not.
                    let error = match &failure.error {
                        e @ GpuError::NoAdapter { .. } => {
                            format!("GPU backend: {}: {e}", gpu.adapter_summary())
                        }
                        e => format!("GPU backend: {e}"),
                    };
                    self.notes.push(format!(
                        "{error}; continuing on the CPU path (auto backend)"
                    ));
                    self.backend_note =
                        format!("cpu (rayon), chosen by auto after the GPU failed: {error}");
                    let mut cpu = cpu::CpuMapper::new();
                    let rest = &scans[failure.scans_done..];
                    let updates = cpu_batch(&mut cpu, &mut self.map, rest, &self.quantizer);
                    self.engine = Engine::Cpu(cpu);
                    self.stats.scans += rest.len() as u64;
                    self.stats.cell_updates += updates;
                    return Ok(());
                }
            },
        };
        self.stats.scans += scans.len() as u64;
        self.stats.cell_updates += updates;
        Ok(())
    }

    /// Replaces the map (the counters stay), keeping the backend; nothing of the old map
    /// stays resident on a GPU.
    pub fn replace_map(&mut self, map: TileMap) -> Result<()> {
        if let Engine::Gpu(gpu) = &mut self.engine {
            gpu.clear()?;
        }
        self.map = map;
        // A new map: each reader's next take reports all of it.
        self.changes.restart();
        Ok(())
    }

    /// Empties the map and the counters, keeping the backend (and its GPU device).
    pub fn clear(&mut self) -> Result<()> {
        if let Engine::Gpu(gpu) = &mut self.engine {
            // Nothing of the old map may stay resident.
            gpu.clear()?;
        }
        self.map = TileMap::new();
        self.changes.restart();
        self.stats = MapStats::default();
        self.window_tiles = None;
        self.decay = self.config.decay.map(DecayClock::new);
        Ok(())
    }

    /// The score of each candidate pose of one scan against `grid` (see
    /// [`crate::matching`]), computed by this mapper's backend; both give the same scores.
    /// [`Mapper::score_candidates_in`] lookup grid slot 0.
    pub fn score_candidates(
        &mut self,
        grid: &crate::scoring::LookupGrid,
        scans: &crate::scoring::DiscretizedScans,
        candidates: &[crate::scoring::Candidate],
    ) -> Result<Vec<u32>> {
        self.score_candidates_in(0, grid, scans, candidates)
    }

    /// [`Mapper::score_candidates`] with `grid` in lookup grid slot `slot` (below
    /// [`crate::scoring::LOOKUP_GRID_SLOTS`]).
    ///
    /// On the GPU each slot keeps its grid resident between calls, and a call uploads
    /// only the rows that differ from the grid the slot last held (found by comparing
    /// with a host copy, so nothing the caller forgets to say can make scores stale).
    /// A matcher that alternates between grids (one per resolution level) should give
    /// each its own slot, so that each is uploaded in full only once. The discretized
    /// scans stay resident too while they are equal. On the CPU the slot changes nothing.
    ///
    /// Inputs that fail [`crate::scoring::check_scoring_inputs`], or a slot out of
    /// range, are an [`Error::Config`] on both backends. A GPU failure is an
    /// [`Error::Gpu`] with `BackendChoice::Gpu`; with `BackendChoice::Auto` the call is scored by
    /// the CPU twin instead (the same scores), with a note ([`Mapper::take_notes`]).
    pub fn score_candidates_in(
        &mut self,
        slot: usize,
        grid: &crate::scoring::LookupGrid,
        scans: &crate::scoring::DiscretizedScans,
        candidates: &[crate::scoring::Candidate],
    ) -> Result<Vec<u32>> {
        crate::scoring::check_scoring_inputs(grid, scans, candidates)?;
        let slots = crate::scoring::LOOKUP_GRID_SLOTS;
        if slot >= slots {
            return Err(Error::Config(format!(
                "lookup grid slot {slot}: there are {slots}"
            )));
        }
        if let Engine::Gpu(gpu) = &mut self.engine {
            match gpu.score_candidates(slot, grid, scans, candidates) {
                Ok(scores) => return Ok(scores),
                Err(e) if self.config.backend == BackendChoice::Auto => {
                    let note =
                        format!("GPU backend: {e}; scoring on the CPU path instead (auto backend)");
                    if !self.notes.contains(&note) {
                        self.notes.push(note);
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
        Ok(crate::cpu::score::score_candidates(grid, scans, candidates))
    }

    /// GPU kernel seconds accumulated since the last call, where the adapter supports
    /// timestamp queries; `None` on the CPU path.
    pub fn take_kernel_seconds(&mut self) -> Option<f64> {
        match &mut self.engine {
            Engine::Gpu(gpu) => gpu.take_kernel_seconds(),
            Engine::Cpu(_) => None,
        }
    }

    /// The GPU engine's batches, dispatches and submissions since the last call (and
    /// resets them); `None` on the CPU path.
    pub fn take_gpu_counts(&mut self) -> Option<crate::backend::GpuCounts> {
        match &mut self.engine {
            Engine::Gpu(gpu) => Some(gpu.take_counts()),
            Engine::Cpu(_) => None,
        }
    }

    /// Where the GPU engine's time went since the last call, per stage (and resets it);
    /// `None` on the CPU path.
    pub fn take_gpu_stages(&mut self) -> Option<crate::backend::GpuStages> {
        match &mut self.engine {
            Engine::Gpu(gpu) => Some(gpu.take_stages()),
            Engine::Cpu(_) => None,
        }
    }

    /// The GPU adapter's name, or a description of the CPU path.
    pub fn adapter_name(&self) -> String {
        match &self.engine {
            Engine::Gpu(gpu) => gpu.adapter_summary(),
            Engine::Cpu(_) => format!("rayon, {} threads", rayon::current_num_threads()),
        }
    }

    /// The map, with everything inserted so far (brought back from the GPU if needed).
    pub fn map(&mut self) -> Result<&TileMap> {
        self.sync()?;
        Ok(&self.map)
    }

    /// What a map file needs to be resumed with this configuration.
    pub fn state(&mut self, raster: &Raster) -> crate::mapfile::MapState {
        crate::mapfile::MapState {
            format: "conegrid-map".into(),
            version: 1,
            resolution: self.config.resolution,
            logodds_frac_bits: crate::fixed::LOGODDS_FRAC_BITS,
            tile_bits: crate::map::TILE_BITS,
            origin_cell: raster.origin_cell,
            width: raster.width,
            height: raster.height,
            model: *self.quantizer.model(),
            fusion: self.fusion(),
            config_fingerprint: fingerprint(&self.config, &self.quantizer),
            scans_inserted: self.stats.scans,
            cell_updates: self.stats.cell_updates,
            beams: self.stats.beams,
            points: self.stats.points,
            last_scan_stamp: None,
        }
    }
}

/// The fields of a resumed state that the fingerprint only summarizes must be the ones
/// this configuration applies: a state edited by hand (or by a tool) could keep the
/// fingerprint and change the model.
fn check_resumed_state(
    state: &crate::mapfile::MapState,
    config: &MapperConfig,
    model: &QuantModel,
    prefix: &std::path::Path,
) -> Result<()> {
    let differs = |field: &str, saved: String, now: String| {
        Error::Resume {
        path: crate::mapfile::paths(prefix).state,
        message: format!(
            "field `{field}` is {saved}, but this configuration gives {now}, although the fingerprint {:?} matches: the state was changed after it was written",
            state.config_fingerprint
        ),
    }
    };
    let saved = &state.model;
    for (field, a, b) in [
        ("model.hit", saved.hit, model.hit),
        ("model.miss", saved.miss, model.miss),
        ("model.clamp_min", saved.clamp_min, model.clamp_min),
        ("model.clamp_max", saved.clamp_max, model.clamp_max),
        ("model.prior", saved.prior, model.prior),
    ] {
        if a != b {
            return Err(differs(field, a.to_string(), b.to_string()));
        }
    }
    // What the cells were fused with: the fuzzy filter's rule replaces `config.fusion`.
    let fusion = config.engine_fusion()?;
    if state.fusion != fusion {
        return Err(differs(
            "fusion",
            format!("{:?}", state.fusion),
            format!("{fusion:?}"),
        ));
    }
    // Bit-exact: the resolution is written so that it reads back as the same f64.
    if state.resolution.to_bits() != config.resolution.to_bits() {
        return Err(differs(
            "resolution",
            state.resolution.to_string(),
            config.resolution.to_string(),
        ));
    }
    Ok(())
}

/// A short string that changes whenever the integers that decide the map change.
fn fingerprint(config: &MapperConfig, q: &Quantizer) -> String {
    let m: &QuantModel = q.model();
    let t = q.tables();
    let mut extra = String::new();
    if let Some(w) = &config.window {
        extra += &format!(" window={}x{}", w.width_m, w.height_m);
    }
    if let Some(d) = &config.decay {
        extra += &format!(" decay_half_life={}", d.half_life_s);
    }
    if let Some(f) = &config.robot.footprint {
        extra += &format!(" footprint={}", f.describe());
    }
    // Named only when it differs from the default, so states written before clouds were
    // read still resume.
    if config.cloud != CloudModel::default() {
        extra += &format!(
            " cloud={}",
            serde_json::to_string(&config.cloud).expect("a cloud model serializes")
        );
    }
    format!(
        "res={} hit={} miss={} clamp=[{},{}] prior={} fusion={:?} spread_r={} spread={:?}{extra}",
        config.resolution,
        m.hit,
        m.miss,
        m.clamp_min,
        m.clamp_max,
        m.prior,
        config.engine_fusion().unwrap_or(config.fusion),
        t.spread_radius,
        t.spread
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapfile::{self, Classify};
    use crate::model::Fusion;
    use crate::sensor::{Robot, Spread};

    /// The beams of a scan may come in any order: the map is the same bits.
    #[test]
    fn shuffled_beams_give_identical_bits() {
        for fusion in [Fusion::Max, Fusion::Sum, Fusion::Carve] {
            let mut config = MapperConfig::new(Robot::preset("sonar16").unwrap());
            config.resolution = 0.05;
            config.fusion = fusion;
            config.backend = BackendChoice::Cpu;
            config.spread = Some(Spread {
                radius: 2,
                strength: 0.5,
            });
            let mapper = Mapper::new(config.clone()).unwrap();
            let q = mapper.quantizer();
            let scans: Vec<Scan> = (0..6)
                .map(|i| Scan {
                    pose: Pose2::new(0.1 * i as f64, -0.05 * i as f64, 0.2 * i as f64),
                    sensor: 0,
                    layout: None,
                    line_max_range: None,
                    time: None,
                    ranges: (0..16)
                        .map(|k| Some(0.4 + ((k * 7 + i) % 11) as f32 * 0.25))
                        .collect(),
                })
                .collect();
            let quantized: Vec<Vec<QuantBeam>> = scans
                .iter()
                .map(|s| {
                    let mut b = Vec::new();
                    q.quantize_scan(s, &mut b, &mut BeamStats::default())
                        .unwrap();
                    b
                })
                .collect();
            let mut reversed = quantized.clone();
            let mut rotated = quantized.clone();
            for (r, o) in reversed.iter_mut().zip(rotated.iter_mut()) {
                r.reverse();
                o.rotate_left(5);
            }
            let run = |scans: &[Vec<QuantBeam>]| {
                let mut m = Mapper::new(config.clone()).unwrap();
                m.insert_quantized(scans).unwrap();
                m.map().unwrap().observed_cells()
            };
            let base = run(&quantized);
            assert!(!base.is_empty());
            assert_eq!(base, run(&reversed), "{fusion:?}");
            assert_eq!(base, run(&rotated), "{fusion:?}");
        }
    }

    #[test]
    fn resume_compares_the_state_fields_not_only_the_fingerprint() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let mut config = MapperConfig::new(Robot::preset("lidar").unwrap());
        config.backend = BackendChoice::Cpu;
        let mut mapper = Mapper::new(config.clone()).unwrap();
        let raster = Raster {
            origin_cell: (0, 0),
            width: crate::map::TILE_SIDE as usize,
            height: crate::map::TILE_SIDE as usize,
            cells: vec![0; (crate::map::TILE_SIDE * crate::map::TILE_SIDE) as usize],
        };
        let state = mapper.state(&raster);
        assert!(Mapper::resume(config.clone(), &raster, &state, &prefix).is_ok());
        let mut other = state.clone();
        other.config_fingerprint.push('x');
        match Mapper::resume(config.clone(), &raster, &other, &prefix) {
            Err(Error::Resume { path, .. }) => assert_eq!(path, mapfile::paths(&prefix).state),
            other => panic!("expected a resume error, got {:?}", other.err()),
        }
        type Edit = fn(&mut mapfile::MapState);
        let edits: [(&str, Edit); 4] = [
            ("model.hit", |s| s.model.hit += 1),
            ("model.clamp_max", |s| s.model.clamp_max -= 1),
            ("fusion", |s| s.fusion = Fusion::Sum),
            ("resolution", |s| s.resolution *= 2.0),
        ];
        for (field, edit) in edits {
            let mut edited = state.clone();
            edit(&mut edited);
            match Mapper::resume(config.clone(), &raster, &edited, &prefix) {
                Err(Error::Resume { path, message }) => {
                    assert_eq!(path, mapfile::paths(&prefix).state, "{field}");
                    assert!(message.contains(&format!("field `{field}`")), "{message}");
                }
                other => panic!("{field}: expected a resume error, got {:?}", other.err()),
            }
        }
        // Through the files as well: the fields are read back as written.
        mapfile::write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let (r, s) = mapfile::read_map(&prefix).unwrap();
        assert!(Mapper::resume(config, &r, &s, &prefix).is_ok());
    }
}
