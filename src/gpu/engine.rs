//! [`GpuMapper`], the engine: it owns the [`GpuContext`], the tile pool and the
//! per-batch buffers, records what [`super::batch`] prepared into command encoders,
//! submits, and reads the results back. Deciding *what* to do lives in [`super::binned`]
//! and [`super::batch`]; this module only does it. [`write_host`] is the one place GPU
//! tile contents enter the host [`TileMap`].

use super::batch::{
    self, assign_slots, grid, shader_errors, upload_cells, Assignment, Buf, ReadbackLayout,
    ScanRules, TileCopy, WorkOrder,
};
use super::binned::{self, BinnedPlan, FuseParams, CARRY_WORDS};
use super::buffers::{Buffers, Role};
use super::context::{AdapterPolicy, GpuContext, GpuResult, Kind, Probe, StagePipeline};
use super::layout::{fusion_code, LOOP_PROBE, PARAMS_STRIDE};
use super::pool::{TilePool, TILE_BYTES};
use super::score::GpuScorer;
use super::GpuOptions;
use crate::backend::{AdapterChoice, GpuCounts, GpuStages};
use crate::error::GpuError;
use crate::map::{TileCoord, TileMap, TILE_CELLS};
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};
use std::time::Instant;

/// Most tiles one copy of pool slots to the host reads back at once (64 MiB of cells).
const MAX_READ_TILES: u64 = 4096;

/// Most tiles in one submission of the binned pipeline: 128 MiB of cells.
const MAX_BINNED_TILES: u64 = 8192;

/// Most work items in one submission of the binned pipeline (32 MiB): one scan's items
/// must fit, a dense 60 m scan at 1 cm has 1.4 M.
const MAX_BINNED_ITEMS: u64 = 1 << 22;

/// Work items a submission of several scans of the binned pipeline stops growing at
/// (4 MiB; the Intel log's 910 scans have about 4.2 M). Submissions this small measured
/// faster on lavapipe than one per batch of 1,024 scans (Intel 0.49-0.54 s against
/// 0.57-0.59 s): the planner's and the driver's buffers stay small.
const BINNED_BATCH_ITEMS: usize = 1 << 19;

/// What the binned pipeline's one dispatch reads.
struct BinnedInputs {
    /// One [`FuseParams`] per part (dispatch), [`PARAMS_STRIDE`] bytes apart.
    params: Vec<u8>,
    /// The blocks of each part (dispatch), in order.
    parts: Vec<std::ops::Range<usize>>,
    /// The variant of the fuse stage the plan needs.
    pipeline: wgpu::ComputePipeline,
    /// The blocks with their tiles remapped to work indices.
    blocks: Vec<binned::Block>,
}

/// Which adapters an engine may run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Adapters {
    /// Any adapter, software ones included, on every backend (`BackendChoice::Gpu`).
    Any,
    /// Hardware adapters of the backends that have them (`BackendChoice::Auto`).
    HardwareOnly,
}

/// Writes a tile that came back from the GPU into the host map: the one place GPU tile
/// contents enter the host map. A tile the host does not have yet is only allocated if
/// some cell was observed, as the CPU path allocates only tiles it updates.
fn write_host(map: &mut TileMap, coord: TileCoord, cells: &[i32]) {
    map.write_tile(coord, cells);
}

/// Writes the `r`-th tile of `data` (whole tiles of cells) for every coordinate.
fn write_host_tiles(map: &mut TileMap, coords: impl Iterator<Item = TileCoord>, data: &[u8]) {
    let cells: &[i32] = bytemuck::cast_slice(data);
    for (r, coord) in coords.enumerate() {
        write_host(map, coord, &cells[r * TILE_CELLS..(r + 1) * TILE_CELLS]);
    }
}

/// Where a failed [`GpuMapper::insert_scans`] stopped.
#[derive(Debug)]
pub(crate) struct BatchFailure {
    /// The first `scans_done` scans were applied (to the host map with write-through, to
    /// host map and pool otherwise), with `updates_done` cell updates; the rest were not.
    pub scans_done: usize,
    pub updates_done: u64,
    pub error: GpuError,
}

/// Two query slots (start and end of a batch's compute pass) and the buffer they are
/// resolved into, before being copied into the batch's readback.
struct Timing {
    query_set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
}

impl Timing {
    fn new(ctx: &GpuContext) -> GpuResult<Timing> {
        let query_set = ctx.scoped("creating the timestamp queries", || {
            ctx.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("conegrid.timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            })
        })?;
        let resolve = ctx.buffer(
            "conegrid.timestamps",
            2 * wgpu::QUERY_SIZE as u64,
            wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
        )?;
        Ok(Timing { query_set, resolve })
    }
}

/// Everything one batch's submission records, prepared on the host.
struct Submission<'a> {
    plan: &'a BinnedPlan,
    inputs: BinnedInputs,
    /// Host cells of the tiles not resident, for the start of the work buffer.
    upload: Vec<i32>,
    layout: ReadbackLayout,
    /// Resident tiles from their slots into the work buffer.
    before_scans: Vec<TileCopy>,
    /// Write-through: the work set into the readback and into its pool slots.
    after_scans: Vec<TileCopy>,
}

/// Why the backend stopped, kept for every later call.
struct Stop {
    earlier: String,
    /// Whether the host map still held every completed batch then.
    host_is_current: bool,
}

/// The GPU engine behind [`crate::Mapper`]: a [`GpuContext`], the tile pool and the
/// per-batch buffers.
pub(crate) struct GpuMapper {
    ctx: GpuContext,
    rules: ScanRules,
    tables: RasterTables,
    pool: TilePool,
    bufs: Buffers,
    /// Batch counter, the pool's LRU clock.
    stamp: u64,
    /// Set when the backend stopped after a failure; every later call fails with it.
    stopped: Option<Stop>,
    /// [`GpuOptions::write_through`].
    write_through: bool,
    /// Timestamp queries around each batch's compute pass, where the device has them.
    timing: Option<Timing>,
    /// GPU seconds of the compute passes since the last [`GpuMapper::take_kernel_seconds`].
    kernel_seconds: f64,
    /// Seconds per stage since the last [`GpuMapper::take_stages`] (the kernel's apart,
    /// in `stage_kernel`).
    stages: GpuStages,
    stage_kernel: f64,
    /// Planned batches started so far, and the test hook that fails one of them.
    batches_run: u64,
    fault_after: Option<u64>,
    max_beams: usize,
    /// Largest storage binding (bytes).
    max_binding: u64,
    /// Loop iterations a workgroup may run: llvmpipe's budget on llvmpipe (or the test
    /// hook's), else none.
    loop_budget: Option<u64>,
    /// The test hook that caps a binned submission's tiles (else unlimited).
    max_binned_tiles: usize,
    /// Items a binned batch of several scans grows to (a test hook may lower it).
    binned_batch_items: usize,
    /// Batches, dispatches and submissions since the last [`GpuMapper::take_counts`]
    /// (behind a lock so that recording through `&self` can count).
    counts: std::sync::Mutex<GpuCounts>,
    /// Scan matching's buffers and resident lookup grids.
    scorer: GpuScorer,
}

impl GpuMapper {
    /// A GPU engine on the adapter `adapter` (or the environment) names among those
    /// `adapters` allows, applying `fusion` and `model` with the quantizer's `tables`.
    pub fn new(
        options: &GpuOptions,
        adapter: &AdapterChoice,
        adapters: Adapters,
        fusion: Fusion,
        tables: &RasterTables,
        model: &QuantModel,
    ) -> GpuResult<GpuMapper> {
        let policy = match adapters {
            Adapters::Any => AdapterPolicy {
                probe: Probe::All,
                hardware_only: false,
            },
            Adapters::HardwareOnly => AdapterPolicy {
                probe: Probe::Primary,
                hardware_only: !options.testing.auto_accepts_software,
            },
        };
        let ctx = GpuContext::new(adapter.name.as_deref(), policy, options.timestamps)?;
        // Timing is optional: if the queries cannot be made, batches run untimed.
        let timing = if ctx.timestamps {
            Timing::new(&ctx).ok()
        } else {
            None
        };
        let mut table_data: Vec<i32> = tables.weights.clone();
        let spread_offset = table_data.len() as u32;
        table_data.extend_from_slice(&tables.spread);
        table_data.push(0); // never empty
        let max_binding = ctx
            .limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size);
        let max_beams = (max_binding / std::mem::size_of::<QuantBeam>() as u64) as usize;
        let pool = TilePool::new(&ctx, options.pool_budget_bytes);
        let scorer = GpuScorer::new(&ctx);
        let rules = ScanRules {
            fusion,
            model: *model,
            spread_radius: tables.spread_radius,
            table_data,
            spread_offset,
        };
        let loop_budget = options
            .testing
            .loop_budget
            .or(ctx.loop_limited().then_some(binned::LOOP_BUDGET));
        Ok(GpuMapper {
            ctx,
            rules,
            tables: tables.clone(),
            pool,
            bufs: Buffers::default(),
            stamp: 0,
            stopped: None,
            write_through: options.write_through,
            timing,
            kernel_seconds: 0.0,
            stages: GpuStages::default(),
            stage_kernel: 0.0,
            batches_run: 0,
            fault_after: options.testing.fault_after_batches,
            max_beams,
            max_binding,
            loop_budget,
            max_binned_tiles: options.testing.max_binned_tiles.unwrap_or(usize::MAX),
            binned_batch_items: options
                .testing
                .binned_batch_items
                .unwrap_or(BINNED_BATCH_ITEMS),
            counts: Default::default(),
            scorer,
        })
    }

    /// `name (backend, type)` of the adapter in use.
    pub fn adapter_summary(&self) -> String {
        self.ctx.adapter_summary()
    }

    /// The device, queue and pipelines.
    #[cfg(test)]
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Tiles currently held in the GPU pool.
    #[cfg(test)]
    pub fn resident_tiles(&self) -> usize {
        self.pool.slots.len()
    }

    /// Most tiles the pool may hold (from [`GpuOptions::pool_budget_bytes`]).
    #[cfg(test)]
    pub fn pool_capacity_tiles(&self) -> u32 {
        self.pool.slots.capacity()
    }

    fn check_usable(&self) -> GpuResult<()> {
        match &self.stopped {
            Some(stop) => Err(GpuError::Stopped {
                adapter: self.adapter_summary(),
                earlier: stop.earlier.clone(),
                host_is_current: stop.host_is_current,
            }),
            None => Ok(()),
        }
    }

    /// Stops the backend after `error`; `host_is_current`: whether the host map holds
    /// every completed batch.
    fn stop(&mut self, error: &GpuError, host_is_current: bool) {
        self.stopped = Some(Stop {
            earlier: error.to_string(),
            host_is_current,
        });
    }

    /// Whether the host [`TileMap`] holds every scan this engine has applied: always with
    /// [`GpuOptions::write_through`], else only while no resident tile has changed since
    /// its last write-back (e.g. right after [`GpuMapper::sync_to_host`]). After a failure
    /// that stopped the backend, whether the host map held every completed batch then.
    pub fn host_is_current(&self) -> bool {
        match &self.stopped {
            Some(stop) => stop.host_is_current,
            None => !self.pool.slots.has_dirty(),
        }
    }

    /// Forgets every resident tile (nothing is written back): the engine starts over with
    /// an empty map, keeping device, pipelines and buffers. Also clears a stop after an
    /// earlier failure, unless the device itself is lost.
    pub fn clear(&mut self) -> GpuResult<()> {
        self.ctx.check()?;
        self.pool.slots.forget_all();
        self.stopped = None;
        Ok(())
    }

    /// Drops `coords` from the GPU pool without writing them back (the host drops them
    /// too, e.g. tiles leaving a rolling local map window): a later batch that touches
    /// one of them starts from what the host map then holds. Tiles not resident are
    /// ignored.
    pub fn forget_tiles(&mut self, coords: &[TileCoord]) {
        for &c in coords {
            self.pool.slots.forget(c);
        }
    }

    /// GPU seconds spent in the compute passes since the last call (and resets the sum),
    /// or `None` where the device has no timestamp queries (or
    /// [`GpuOptions::timestamps`] is off).
    pub fn take_kernel_seconds(&mut self) -> Option<f64> {
        self.timing
            .as_ref()
            .map(|_| std::mem::take(&mut self.kernel_seconds))
    }

    /// Seconds per stage since the last call (and resets them).
    pub fn take_stages(&mut self) -> GpuStages {
        let kernel = std::mem::take(&mut self.stage_kernel);
        GpuStages {
            kernel: self.timing.is_some().then_some(kernel),
            ..std::mem::take(&mut self.stages)
        }
    }

    /// Batches, dispatches and submissions since the last call (and resets them).
    pub fn take_counts(&mut self) -> GpuCounts {
        self.counts
            .get_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }

    fn count(&self, f: impl FnOnce(&mut GpuCounts)) {
        if let Ok(mut c) = self.counts.lock() {
            f(&mut c);
        }
    }

    /// The score of every candidate pose, as [`crate::cpu::score::score_candidates`]
    /// gives it, on the GPU (`shaders/score.wgsl`), with `grid` kept resident in lookup
    /// grid slot `slot` (see [`super::score`]). The inputs must pass
    /// [`crate::scoring::check_scoring_inputs`].
    pub fn score_candidates(
        &mut self,
        slot: usize,
        grid: &crate::scoring::LookupGrid,
        scans: &crate::scoring::DiscretizedScans,
        candidates: &[crate::scoring::Candidate],
    ) -> GpuResult<Vec<u32>> {
        self.check_usable()?;
        self.scorer.score(&self.ctx, slot, grid, scans, candidates)
    }

    /// Whether the write-through option is on.
    #[cfg(test)]
    pub fn write_through(&self) -> bool {
        self.write_through
    }

    /// Inserts consecutive scans (quantized by the same [`crate::quantize::Quantizer`])
    /// and returns the number of cell updates. See the module docs of [`super`] for the
    /// state after an error.
    #[cfg(test)]
    pub fn insert_batch(&mut self, map: &mut TileMap, scans: &[Vec<QuantBeam>]) -> GpuResult<u64> {
        self.insert_scans(map, scans).map_err(|f| f.error)
    }

    /// Inserts consecutive scans and returns the number of cell updates; a failure says
    /// how far it got. Each batch is planned while the GPU runs the one before, so a
    /// planning error may come after earlier batches were applied. A batch split into
    /// several submissions by tiles (they do not fit one) that fails in a later one
    /// leaves its scans applied to some tiles only: the backend then stops and says the
    /// host map is not current.
    pub fn insert_scans(
        &mut self,
        map: &mut TileMap,
        scans: &[Vec<QuantBeam>],
    ) -> std::result::Result<u64, BatchFailure> {
        let fail = |error| BatchFailure {
            scans_done: 0,
            updates_done: 0,
            error,
        };
        self.check_usable().map_err(fail)?;
        let limits = binned::Limits {
            max_scans: binned::MAX_SCANS,
            max_tiles: ((self.max_binding / TILE_BYTES).min(MAX_BINNED_TILES) as usize)
                .min(self.max_binned_tiles),
            max_items: (self.max_binding / 8).min(MAX_BINNED_ITEMS) as usize,
            batch_items: self.binned_batch_items,
            max_beams: self.max_beams,
            loop_budget: self.loop_budget,
        };
        // The next batch is planned while the GPU runs the first submission of this one
        // (with its own copy of the tables, a few kilobytes, as `self` is busy running).
        let tables = self.tables.clone();
        let mut planner = binned::BinnedPlanner::new(scans, &tables, limits);
        let mut plan_time = 0.0;
        let plan_next = |planner: &mut binned::BinnedPlanner, plan_time: &mut f64| {
            let started = Instant::now();
            let next = planner.next_batch();
            *plan_time += started.elapsed().as_secs_f64();
            next
        };
        let mut next = plan_next(&mut planner, &mut plan_time);
        // The scans before `done` are applied.
        let (mut updates, mut done) = (0, 0);
        let result = loop {
            let plans = match next.take() {
                None => break Ok(updates),
                Some(Ok(plans)) => plans,
                Some(Err(e)) => {
                    break Err(BatchFailure {
                        scans_done: done,
                        updates_done: updates,
                        error: self.ctx.fail(Kind::Planning, e),
                    })
                }
            };
            let mut failed = None;
            for (k, p) in plans.iter().enumerate() {
                let mut ahead = || {
                    if k == 0 {
                        next = plan_next(&mut planner, &mut plan_time);
                    }
                };
                match self.run(map, p, &mut ahead) {
                    Ok(u) => updates += u,
                    Err(error) => {
                        if p.continues {
                            self.stop(&error, false);
                        }
                        failed = Some(error);
                        break;
                    }
                }
            }
            if let Some(error) = failed {
                break Err(BatchFailure {
                    scans_done: done,
                    updates_done: updates,
                    error,
                });
            }
            done = plans[0].scans.end;
        };
        self.stages.plan += plan_time;
        result
    }

    /// Writes every tile the GPU changed since its last write-back into the host map. The
    /// tiles stay resident.
    pub fn sync_to_host(&mut self, map: &mut TileMap) -> GpuResult<()> {
        if self.host_is_current() {
            return Ok(());
        }
        self.check_usable()?;
        let dirty = self.pool.slots.dirty();
        let result = self.read_slots(map, &dirty);
        if let Err(e) = &result {
            self.stop(e, false);
        }
        result
    }

    /// The wgpu buffer a [`Buf`] names.
    fn buffer(&self, b: Buf) -> &wgpu::Buffer {
        match b {
            Buf::Work => self.bufs.get(Role::Work),
            Buf::Readback => self.bufs.get(Role::Readback),
            Buf::Chunk(c) => self.pool.chunk(c),
        }
    }

    fn record(&self, enc: &mut wgpu::CommandEncoder, ops: &[TileCopy]) {
        for op in ops {
            let (src, dst) = (self.buffer(op.src), self.buffer(op.dst));
            enc.copy_buffer_to_buffer(src, op.src_off, dst, op.dst_off, op.size);
        }
    }

    /// Records `ops` into one encoder labelled `label` and submits it.
    fn submit_copies(&self, what: &str, label: &str, ops: &[TileCopy]) -> GpuResult<()> {
        self.ctx.scoped(what, || {
            let mut enc = self
                .ctx
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
            self.record(&mut enc, ops);
            self.ctx.queue.submit([enc.finish()]);
            self.count(|c| c.submissions += 1);
        })
    }

    fn read_slots(&mut self, map: &mut TileMap, tiles: &[(TileCoord, u32)]) -> GpuResult<()> {
        let per_read = (self.max_binding / TILE_BYTES).clamp(1, MAX_READ_TILES) as usize;
        for part in tiles.chunks(per_read) {
            let bytes = part.len() as u64 * TILE_BYTES;
            self.bufs.ensure(&self.ctx, Role::Readback, bytes)?;
            let ops = batch::slot_reads(part, &self.pool.slots);
            self.submit_copies("copying pool tiles to the host", "conegrid.sync", &ops)?;
            let readback = self.bufs.get(Role::Readback);
            read_mapped(&self.ctx, readback, bytes, |data| {
                write_host_tiles(map, part.iter().map(|&(c, _)| c), data)
            })?;
            for &(coord, _) in part {
                self.pool.slots.mark_clean(coord);
            }
        }
        Ok(())
    }

    /// Runs one planned batch.
    ///
    /// Write-back: phase 1 (scans) may fail without changing anything; a failure in
    /// phase 2 (storing the tiles, writing evicted ones back) stops the backend.
    /// Write-through: one submission runs the scans, copies the work set to the readback
    /// buffer and stores it into the pool; the host map is written once the readback
    /// checks out. Any failure leaves the host map as it was and forgets the pool (a
    /// cache of the host map in this mode).
    fn run(
        &mut self,
        map: &mut TileMap,
        plan: &BinnedPlan,
        while_running: &mut dyn FnMut(),
    ) -> GpuResult<u64> {
        self.count(|c| c.batches += 1);
        self.stamp += 1;
        self.batches_run += 1;
        let fault = self.fault_after.is_some_and(|n| self.batches_run > n);
        // Nothing of this batch reached the host; what was there before is current if
        // nothing was left on the GPU alone (with write-through nothing ever is).
        let clean_before = self.write_through || !self.pool.slots.has_dirty();
        let (updates, order) = match self.run_scans(map, plan, fault, while_running) {
            Ok(r) => r,
            Err(e) => {
                if self.write_through {
                    self.pool.slots.forget_all();
                }
                if fault || self.ctx.check().is_err() {
                    self.stop(&e, clean_before);
                }
                return Err(e);
            }
        };
        if self.write_through {
            return Ok(updates);
        }
        let stored = self.store_tiles(map, &plan.tiles, &order);
        if let Err(e) = &stored {
            self.stop(e, clean_before);
        }
        stored?;
        Ok(updates)
    }

    /// Phase 1: fills the work buffer, fuses and applies every scan, reads the counters
    /// (and the pass's timestamps). With write-through, the same submission also copies
    /// the work set to the readback buffer and into its pool slots, and the host map is
    /// written from the readback if the shaders reported no error. Returns the cell
    /// updates and the work order. `while_running` is called once the submission is
    /// made, before waiting for it (the host's work on the next batch). `fault`: the
    /// test hook, fail as a lost device after the scans ran.
    fn run_scans(
        &mut self,
        map: &mut TileMap,
        plan: &BinnedPlan,
        fault: bool,
        while_running: &mut dyn FnMut(),
    ) -> GpuResult<(u64, WorkOrder)> {
        let started = Instant::now();
        let tiles = &plan.tiles;
        let order = WorkOrder::new(tiles, &self.pool.slots);
        let layout = ReadbackLayout::new(
            self.timing.is_some(),
            self.write_through.then_some(tiles.len()),
        );
        let inputs = self.binned_inputs(plan, &order)?;
        let sizes = binned_buffer_sizes(plan, &self.rules, tiles.len(), &layout);
        self.bufs.ensure_all(&self.ctx, &sizes)?;
        // Write-through: the pool slots are assigned now, as the stores go into this
        // submission (evicted tiles are never dirty, so nothing needs reading first).
        let after_scans = if self.write_through {
            self.pool.reserve(&self.ctx, order.uploads.len())?;
            let stores = assign_slots(&mut self.pool.slots, self.stamp, false, tiles, &order);
            let mut ops = vec![layout.work_copy(tiles.len())];
            ops.extend(stores.store_copies(&self.pool.slots));
            ops
        } else {
            Vec::new()
        };
        let submission = Submission {
            upload: upload_cells(map, tiles, &order),
            before_scans: order.resident_copies(&self.pool.slots),
            plan,
            inputs,
            layout,
            after_scans,
        };
        let submitted = self
            .ctx
            .scoped("running the scans", || self.submit_batch(&submission));
        self.stages.record += started.elapsed().as_secs_f64();
        submitted?;
        while_running();
        if fault {
            self.ctx.wait("waiting for the GPU")?;
            return Err(self.ctx.fail(
                Kind::DeviceLost,
                format_args!(
                    "device lost after batch {} ran (injected fault)",
                    self.batches_run
                ),
            ));
        }
        let written = self.write_through.then(|| order.coords(tiles));
        let (errors, updates) = self.read_counters(map, &layout, written)?;
        if let Some(what) = shader_errors(errors) {
            return Err(self.ctx.fail(
                Kind::Planning,
                format_args!("internal planning error, batch not applied: {what}"),
            ));
        }
        Ok((updates, order))
    }

    /// Uploads a batch's inputs and records and submits its one command buffer: resident
    /// tiles into the work buffer, the one fuse dispatch in a timed compute pass, then
    /// the counters (and
    /// timestamps, and with write-through the work set and its pool stores) out.
    fn submit_batch(&self, sub: &Submission) {
        let ctx = &self.ctx;
        let b = |role| self.bufs.get(role);
        let layout = &sub.layout;
        let q = &ctx.queue;
        if !sub.upload.is_empty() {
            q.write_buffer(b(Role::Work), 0, bytemuck::cast_slice(&sub.upload));
        }
        use Role::*;
        let mut enc = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("conegrid.batch"),
            });
        enc.clear_buffer(b(Counters), 0, Some(layout.counters_bytes));
        self.record(&mut enc, &sub.before_scans);
        let timing = self.timing.as_ref();
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("conegrid.scans"),
                timestamp_writes: timing.map(|t| wgpu::ComputePassTimestampWrites {
                    query_set: &t.query_set,
                    beginning_of_pass_write_index: Some(0),
                    end_of_pass_write_index: Some(1),
                }),
            });
            let dispatches = self.record_binned(&mut pass, sub.plan, &sub.inputs);
            self.count(|c| c.dispatches += dispatches);
        }
        let readback = b(Readback);
        enc.copy_buffer_to_buffer(b(Counters), 0, readback, 0, layout.counters_bytes);
        if let Some(t) = timing {
            enc.resolve_query_set(&t.query_set, 0..2, &t.resolve, 0);
            enc.copy_buffer_to_buffer(&t.resolve, 0, readback, layout.timestamps_at, 16);
        }
        self.record(&mut enc, &sub.after_scans);
        q.submit([enc.finish()]);
        self.count(|c| c.submissions += 1);
    }

    /// A bind group of `stage` with `first` at binding 0 and the `roles`' buffers after it.
    fn bind_group(
        &self,
        stage: &StagePipeline,
        first: wgpu::BindingResource,
        roles: &[Role],
    ) -> wgpu::BindGroup {
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: first,
        }];
        entries.extend(
            roles
                .iter()
                .zip(1..)
                .map(|(&r, binding)| wgpu::BindGroupEntry {
                    binding,
                    resource: self.bufs.get(r).as_entire_binding(),
                }),
        );
        self.ctx
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(stage.stage.label),
                layout: &stage.bind_group_layout,
                entries: &entries,
            })
    }

    /// The binned pipeline: uploads its inputs and records its one dispatch, an
    /// invocation per block. Returns the dispatches recorded.
    fn record_binned(
        &self,
        pass: &mut wgpu::ComputePass,
        plan: &BinnedPlan,
        inputs: &BinnedInputs,
    ) -> u64 {
        let ctx = &self.ctx;
        let b = |role| self.bufs.get(role);
        let q = &ctx.queue;
        if inputs.blocks.is_empty() {
            return 0;
        }
        q.write_buffer(b(Role::Params), 0, &inputs.params);
        if !plan.beams.is_empty() {
            q.write_buffer(b(Role::Beams), 0, bytemuck::cast_slice(&plan.beams));
        }
        q.write_buffer(
            b(Role::Tables),
            0,
            bytemuck::cast_slice(&self.rules.table_data),
        );
        q.write_buffer(b(Role::Blocks), 0, bytemuck::cast_slice(&inputs.blocks));
        if !plan.items.is_empty() {
            q.write_buffer(b(Role::Items), 0, bytemuck::cast_slice(&plan.items));
        }
        let params = wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: b(Role::Params),
            offset: 0,
            size: wgpu::BufferSize::new(std::mem::size_of::<FuseParams>() as u64),
        });
        use Role::*;
        let bg = self.bind_group(
            &ctx.fuse,
            params,
            &[Beams, Tables, Blocks, Items, Work, Counters, Carry],
        );
        pass.set_pipeline(&inputs.pipeline);
        let mut dispatches = 0;
        // One dispatch per part, in order: a part's carried marks and cells are the next
        // part's input (storage writes of one dispatch are visible to the next).
        for (k, part) in inputs.parts.iter().enumerate() {
            if part.is_empty() {
                continue;
            }
            let (x, y) = grid(
                (part.len() as u32).div_ceil(ctx.fuse.workgroup),
                ctx.limits.max_compute_workgroups_per_dimension,
            );
            pass.set_bind_group(0, &bg, &[(k as u64 * PARAMS_STRIDE) as u32]);
            pass.dispatch_workgroups(x, y, 1);
            dispatches += 1;
        }
        dispatches
    }

    /// The binned pipeline's parameters and its blocks in work indices.
    fn binned_inputs(&self, plan: &BinnedPlan, order: &WorkOrder) -> GpuResult<BinnedInputs> {
        let work_of = order.work_index();
        let blocks = plan
            .blocks
            .iter()
            .map(|b| binned::Block {
                work_tile: work_of[b.work_tile as usize] as u32,
                ..*b
            })
            .collect();
        let rules = &self.rules;
        let variant = binned::fuse_variant(plan, fusion_code(rules.fusion), rules.spread_radius);
        let fuzzy = match rules.fusion {
            Fusion::Fuzzy(q) => q,
            Fusion::Max | Fusion::Sum | Fusion::Carve => crate::fuzzy::FuzzyQuant {
                empty: 0,
                occupied: 0,
            },
        };
        let parts: Vec<_> = plan.part_blocks().collect();
        let mut params = vec![0u8; parts.len() * PARAMS_STRIDE as usize];
        for (k, part) in parts.iter().enumerate() {
            let p = FuseParams {
                block_count: part.len() as u32,
                spread_radius: rules.spread_radius,
                spread_offset: rules.spread_offset,
                prior: rules.model.prior,
                clamp_min: rules.model.clamp_min,
                clamp_max: rules.model.clamp_max,
                loop_probe: LOOP_PROBE,
                fuzzy_empty: fuzzy.empty,
                fuzzy_occupied: fuzzy.occupied,
                block_base: part.start as u32,
                _pad1: 0,
                _pad2: 0,
            };
            let at = k * PARAMS_STRIDE as usize;
            params[at..][..std::mem::size_of::<FuseParams>()]
                .copy_from_slice(bytemuck::bytes_of(&p));
        }
        Ok(BinnedInputs {
            params,
            parts,
            pipeline: self.ctx.fuse_pipeline(variant)?,
            blocks,
        })
    }

    /// One mapping of the batch's readback: the error word and the batch's cell updates,
    /// the pass's time (added to the kernel seconds), and, if the error word
    /// is clear and `written` gives the work set's tiles in work order, the work set
    /// written into the host map.
    fn read_counters(
        &mut self,
        map: &mut TileMap,
        layout: &ReadbackLayout,
        written: Option<impl Iterator<Item = TileCoord>>,
    ) -> GpuResult<(u32, u64)> {
        let timed = self.timing.is_some();
        let readback = self.bufs.get(Role::Readback);
        let waiting = Instant::now();
        let mut mapped = waiting;
        let (errors, updates, ticks) = read_mapped(&self.ctx, readback, layout.bytes, |data| {
            mapped = Instant::now();
            let counts: &[u32] = bytemuck::cast_slice(&data[..layout.counters_bytes as usize]);
            let ticks = timed.then(|| {
                let at = layout.timestamps_at as usize;
                let t = |k: usize| {
                    let b: [u8; 8] = data[at + 8 * k..at + 8 * k + 8].try_into().expect("8");
                    u64::from_le_bytes(b)
                };
                t(1).saturating_sub(t(0))
            });
            let updates = counts[1] as u64;
            if let (0, Some(coords)) = (counts[0], written) {
                write_host_tiles(map, coords, &data[layout.tiles_at as usize..]);
            }
            (counts[0], updates, ticks)
        })?;
        self.stages.gpu_wait += (mapped - waiting).as_secs_f64();
        self.stages.readback += mapped.elapsed().as_secs_f64();
        if let Some(t) = ticks {
            let period_ns = self.ctx.queue.get_timestamp_period() as f64;
            self.kernel_seconds += t as f64 * period_ns * 1e-9;
            self.stage_kernel += t as f64 * period_ns * 1e-9;
        }
        Ok((errors, updates))
    }

    /// Phase 2 (write-back): stores the work tiles into pool slots, evicting least
    /// recently used tiles to the host, and sends back to the host what the pool cannot
    /// hold.
    fn store_tiles(
        &mut self,
        map: &mut TileMap,
        tiles: &[TileCoord],
        order: &WorkOrder,
    ) -> GpuResult<()> {
        let started = Instant::now();
        let stored = self.store_and_evict(map, tiles, order);
        self.stages.readback += started.elapsed().as_secs_f64();
        stored
    }

    /// The work of [`GpuMapper::store_tiles`], which times it.
    fn store_and_evict(
        &mut self,
        map: &mut TileMap,
        tiles: &[TileCoord],
        order: &WorkOrder,
    ) -> GpuResult<()> {
        self.pool.reserve(&self.ctx, order.uploads.len())?;
        let assignment: Assignment =
            assign_slots(&mut self.pool.slots, self.stamp, true, tiles, order);
        let read_bytes = assignment.reads.len() as u64 * TILE_BYTES;
        if read_bytes > 0 {
            self.bufs.ensure(&self.ctx, Role::Readback, read_bytes)?;
        }
        let slots = &self.pool.slots;
        // Evicted tiles leave their slots before the new tiles arrive.
        let mut ops = assignment.read_copies(slots);
        ops.extend(assignment.store_copies(slots));
        if ops.is_empty() {
            return Ok(());
        }
        self.submit_copies("storing the batch's tiles", "conegrid.store", &ops)?;
        if read_bytes == 0 {
            return Ok(());
        }
        let coords = assignment.reads.iter().map(|&(c, _)| c);
        read_mapped(
            &self.ctx,
            self.bufs.get(Role::Readback),
            read_bytes,
            |data| write_host_tiles(map, coords, data),
        )
    }
}

/// Maps the first `bytes` of a `MAP_READ` buffer, waits, and hands them to `f`.
pub(crate) fn read_mapped<T>(
    ctx: &GpuContext,
    buf: &wgpu::Buffer,
    bytes: u64,
    f: impl FnOnce(&[u8]) -> T,
) -> GpuResult<T> {
    let slice = buf.slice(..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait("waiting for the GPU")?;
    let failed = |what: &dyn std::fmt::Display| {
        ctx.fail(Kind::Wgpu, format_args!("reading back results: {what}"))
    };
    match rx.try_recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(failed(&e)),
        Err(_) => return Err(failed(&"the mapping never completed")),
    }
    let out = {
        let view = slice.get_mapped_range().map_err(|e| failed(&e))?;
        f(&view)
    };
    buf.unmap();
    Ok(out)
}

/// Bytes every buffer of a binned submission needs (the tables are the rules' fixed part).
fn binned_buffer_sizes(
    plan: &BinnedPlan,
    rules: &ScanRules,
    work_tiles: usize,
    layout: &ReadbackLayout,
) -> [(Role, u64); 9] {
    let size = |n: usize| n as u64;
    [
        (Role::Work, work_tiles as u64 * TILE_BYTES),
        (Role::Counters, layout.counters_bytes),
        (Role::Params, plan.parts.len() as u64 * PARAMS_STRIDE),
        (
            Role::Beams,
            size(std::mem::size_of_val(plan.beams.as_slice())),
        ),
        (
            Role::Tables,
            size(std::mem::size_of_val(rules.table_data.as_slice())),
        ),
        (
            Role::Blocks,
            size(std::mem::size_of_val(plan.blocks.as_slice())),
        ),
        (
            Role::Items,
            size(std::mem::size_of_val(plan.items.as_slice())),
        ),
        (
            Role::Carry,
            size(plan.carry_slots as usize * CARRY_WORDS * 4),
        ),
        (Role::Readback, layout.bytes),
    ]
}
