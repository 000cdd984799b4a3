//! The wgpu backend: the same marks, fusion and clamped updates as [`crate::cpu`], in
//! WGSL compute shaders, bit for bit.
//!
//! What lives here:
//!
//! - [`shaders`]: the embedded WGSL (`shaders/common.wgsl` prepended to each stage) and
//!   the workgroup sizes read from the parsed modules.
//! - [`layout`]: the `#[repr(C)]` structs shared with WGSL ([`layout::ScanParams`]; the
//!   beam itself is [`crate::quantize::QuantBeam`]).
//! - [`context`]: [`GpuContext`], the one owner of device, queue and pipelines, adapter
//!   choice (`--adapter`, `WGPU_BACKEND`, `WGPU_ADAPTER_NAME`, `WGPU_POWER_PREF`) and
//!   [`list_adapters`].
//! - [`plan`]: the host-side plan of a batch (its tiles, lookup table and bounds).
//! - [`pool`]: the tiles kept on the GPU between batches.
//!
//! # One batch
//!
//! The host plans the tiles the batch's beams may touch and numbers them: tiles resident
//! in the pool are copied into one contiguous `work` buffer (`copy_buffer_to_buffer`),
//! the others are uploaded from the host [`TileMap`] (or start all `UNKNOWN`). Then, in
//! one command encoder and one submission, every scan in order gets two dispatches:
//! `conegrid.mark` (one invocation per work item: a ray beam, or one row of at most
//! [`layout::CONE_SEGMENT`] columns of a cone's bounding box; evidence fused per cell with
//! an integer atomic max or add into `marks`, the first mark of a cell appends it to the
//! scan's touched list) and `conegrid.apply` (one invocation per touched cell, dispatched
//! for the host's upper bound: decode, apply `QuantModel::apply`, reset the mark).
//! Per-scan parameters come from one uniform buffer at a dynamic offset. The per-scan
//! counters are read back once per batch (their sum is the number of cell updates)
//! together with an error word the shaders set if a cell fell outside the planned tiles,
//! a touched list overflowed, or the driver cut an invocation off (llvmpipe stops any
//! invocation after 65535 loop iterations; cones are split so none comes close), and,
//! where the adapter has `TIMESTAMP_QUERY`, the start and end timestamps of the batch's
//! compute pass ([`GpuMapper::take_kernel_seconds`]).
//!
//! Then the work tiles are stored into pool slots, evicting least recently used tiles of
//! earlier batches when the pool budget is reached. With write-through
//! ([`GpuOptions::write_through`], the default) the batch's submission also copies the
//! whole work set into the readback buffer and into its pool slots, and the host map is
//! written from that same readback: pool tiles are never newer than the host map, so
//! eviction is free and a tile that does not fit is simply not kept. With lazy
//! write-back, a second submission stores the tiles, writing evicted ones (if changed)
//! and those that do not fit back to the host.
//!
//! # State after an error
//!
//! The host map plus the pool always hold the map as of the last completed batch (a
//! batch that had to be split because its tiles do not fit one buffer counts as several
//! batches; [`GpuMapper::insert_scans`] says how far it got):
//!
//! - With write-through, any failure leaves the host map holding exactly the batches
//!   before the failing one ([`GpuMapper::host_is_current`] stays true) and forgets the
//!   pool. A lost device stops the backend (every further call fails with
//!   [`crate::Error::Gpu`]) but loses nothing: [`GpuMapper::sync_to_host`] has nothing to
//!   do and succeeds.
//! - With write-back, an error while planning, allocating, encoding or running the scans
//!   of a batch (including a shader-reported planning error) changes neither the host
//!   map nor the pool, and the mapper can be used again. If the device is lost (or a copy
//!   or readback fails after the scans ran), the tiles held only by the GPU are gone: the
//!   host map then holds every tile as of the last time it was written back (eviction or
//!   [`GpuMapper::sync_to_host`]), and every further call fails saying so. Calling
//!   `sync_to_host` (which [`crate::Mapper::map`] does) bounds what such a loss can take.
//!
//! `--backend auto` builds on this: after a GPU failure with the host map current,
//! [`crate::Mapper`] finishes on the CPU path.

pub mod context;
pub mod layout;
pub mod plan;
pub mod pool;
pub mod shaders;

pub use context::{list_adapters, AdapterReport, GpuContext};

use crate::error::Result;
use crate::fixed::UNKNOWN;
use crate::map::{TileCoord, TileMap, TILE_CELLS};
use crate::mapper::MapperConfig;
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, Quantizer, RasterTables};
use layout::{
    MarkItem, ScanParams, CONE_SEGMENT, ERROR_LIST_FULL, ERROR_LOOP_LIMIT, ERROR_OUTSIDE_WORK,
    FUSION_MAX, FUSION_SUM, LOOP_PROBE, PARAMS_STRIDE,
};
use plan::BatchPlan;
use pool::{TilePool, TILE_BYTES};

/// Options of the GPU backend.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GpuOptions {
    /// Bytes of GPU memory the tile pool may use; tiles beyond it are written back to
    /// host memory (least recently used first) and brought back when needed.
    pub pool_budget_bytes: u64,
    /// Copy every batch's work set (each tile the batch may touch) back into the host
    /// [`TileMap`] as part of that batch, so the host map always holds every scan applied
    /// so far and a lost device loses nothing (default). The copy is in the batch's own
    /// submission and is read with the batch's one mapping, so it costs no extra
    /// round trip, but it moves the whole work set (16 KiB per tile) from device to host
    /// every batch and writes it into the host map: with small batches over a large
    /// area that transfer can cost more than the kernels. Off (`false`), tiles stay
    /// only on the GPU until they are evicted or [`GpuMapper::sync_to_host`] runs (which
    /// [`crate::Mapper::map`] does), and a device loss loses what changed since.
    pub write_through: bool,
    /// Time each batch's compute pass with timestamp queries where the adapter supports
    /// them ([`GpuMapper::take_kernel_seconds`]). Off: no optional device feature is
    /// requested at all.
    pub timestamps: bool,
    /// Test hooks; not part of the API.
    #[doc(hidden)]
    pub testing: GpuTesting,
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions {
            pool_budget_bytes: 1 << 30,
            write_through: true,
            timestamps: true,
            testing: GpuTesting::default(),
        }
    }
}

/// Fault injection and other hooks for tests.
#[doc(hidden)]
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct GpuTesting {
    /// The planned batch after this many fails as a lost device would: its scans run on
    /// the GPU, then the backend reports the device lost and stops.
    pub fault_after_batches: Option<u64>,
    /// Let `--backend auto` use software adapters (so that its fallback can be tested
    /// on lavapipe).
    pub auto_accepts_software: bool,
}

/// Most tiles in one batch's work set (64 MiB of cells; `marks` and `touched` are as
/// large again).
const MAX_WORK_TILES: u64 = 4096;

/// A buffer that grows (to the next power of two) when a batch needs more.
struct Grown {
    buf: wgpu::Buffer,
    size: u64,
}

/// The per-batch buffers, reused across batches.
#[derive(Default)]
struct Buffers {
    work: Option<Grown>,
    marks: Option<Grown>,
    touched: Option<Grown>,
    list: Option<Grown>,
    counters: Option<Grown>,
    params: Option<Grown>,
    beams: Option<Grown>,
    tables: Option<Grown>,
    items: Option<Grown>,
    readback: Option<Grown>,
}

fn ensure<'a>(
    ctx: &GpuContext,
    slot: &'a mut Option<Grown>,
    label: &str,
    needed: u64,
    usage: wgpu::BufferUsages,
    cap: u64,
) -> Result<&'a wgpu::Buffer> {
    let needed = needed.max(256);
    if slot.as_ref().is_none_or(|g| g.size < needed) {
        if needed > cap {
            return Err(ctx.error(format_args!(
                "{label} needs {needed} bytes, more than the adapter allows ({cap})"
            )));
        }
        // Drop the old buffer first, so both never exist at once.
        *slot = None;
        let size = needed.next_power_of_two().min(cap);
        let buf = ctx.buffer(label, size, usage)?;
        *slot = Some(Grown { buf, size });
    }
    Ok(&slot.as_ref().expect("allocated above").buf)
}

/// One tile-sized (or longer, after coalescing) buffer-to-buffer copy.
struct CopyOp<'a> {
    src: &'a wgpu::Buffer,
    src_off: u64,
    dst: &'a wgpu::Buffer,
    dst_off: u64,
    size: u64,
}

/// Merges copies that continue each other in both source and destination.
fn coalesce(ops: Vec<CopyOp<'_>>) -> Vec<CopyOp<'_>> {
    let mut out: Vec<CopyOp> = Vec::with_capacity(ops.len());
    for op in ops {
        if let Some(last) = out.last_mut() {
            if std::ptr::eq(last.src, op.src)
                && std::ptr::eq(last.dst, op.dst)
                && last.src_off + last.size == op.src_off
                && last.dst_off + last.size == op.dst_off
            {
                last.size += op.size;
                continue;
            }
        }
        out.push(op);
    }
    out
}

fn record(enc: &mut wgpu::CommandEncoder, ops: &[CopyOp<'_>]) {
    for op in ops {
        enc.copy_buffer_to_buffer(op.src, op.src_off, op.dst, op.dst_off, op.size);
    }
}

/// Writes a tile that came back from the GPU into the host map: the one place GPU tile
/// contents enter it ([`TileMap::write_tile`] keeps the change tracking).
fn write_host(map: &mut TileMap, coord: TileCoord, cells: &[i32]) {
    map.write_tile(coord, cells);
}

/// The GPU engine behind [`crate::Mapper`]: a [`GpuContext`], the tile pool and the
/// per-batch buffers.
pub struct GpuMapper {
    ctx: GpuContext,
    fusion: Fusion,
    model: QuantModel,
    tables: RasterTables,
    /// Cone weights then the spread table: the fixed start of the tables buffer.
    table_data: Vec<i32>,
    spread_offset: u32,
    pool: TilePool,
    bufs: Buffers,
    /// `marks`/`touched` may hold non-zero cells (after a failed batch); cleared before
    /// the next one.
    marks_dirty: bool,
    /// Batch counter, the pool's LRU clock.
    stamp: u64,
    /// Set when the backend stopped after a failure; every later call fails with it.
    lost: Option<String>,
    /// Set with `lost`: whether the host map still held every completed batch then.
    lost_host_current: bool,
    /// [`GpuOptions::write_through`].
    write_through: bool,
    /// Timestamp queries around each batch's compute pass, where the device has them.
    timing: Option<Timing>,
    /// GPU seconds of the compute passes since the last [`GpuMapper::take_kernel_seconds`].
    kernel_seconds: f64,
    /// Planned batches started so far, and the test hook that fails one of them.
    batches_run: u64,
    fault_after: Option<u64>,
    max_work_tiles: usize,
    max_beams: usize,
    max_items: usize,
    /// Largest storage binding (bytes).
    max_binding: u64,
}

impl GpuMapper {
    /// A GPU engine for `config` on the adapter `config.adapter` (or the environment)
    /// names, software adapters included.
    pub fn new(config: &MapperConfig, q: &Quantizer) -> Result<GpuMapper> {
        Self::build(config, q, false)
    }

    /// Like [`GpuMapper::new`], but refuses software adapters (llvmpipe, WARP, ...), for
    /// `--backend auto`, which then falls back to the CPU path.
    pub fn new_hardware_only(config: &MapperConfig, q: &Quantizer) -> Result<GpuMapper> {
        Self::build(config, q, true)
    }

    fn build(config: &MapperConfig, q: &Quantizer, hardware_only: bool) -> Result<GpuMapper> {
        let hardware_only = hardware_only && !config.gpu.testing.auto_accepts_software;
        let ctx = GpuContext::with_options(
            config.adapter.name.as_deref(),
            hardware_only,
            config.gpu.timestamps,
        )?;
        // Timing is optional: if the queries cannot be made, batches run untimed.
        let timing = if ctx.timestamps {
            Timing::new(&ctx).ok()
        } else {
            None
        };
        let tables = q.tables().clone();
        let mut data: Vec<i32> = tables.weights.clone();
        let spread_offset = data.len() as u32;
        data.extend_from_slice(&tables.spread);
        data.push(0); // never empty
        let max_binding = ctx
            .limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size);
        let max_work_tiles = (max_binding / TILE_BYTES).min(MAX_WORK_TILES) as usize;
        let max_beams = (max_binding / std::mem::size_of::<QuantBeam>() as u64) as usize;
        let pool = TilePool::new(&ctx, config.gpu.pool_budget_bytes);
        Ok(GpuMapper {
            ctx,
            fusion: config.fusion,
            model: *q.model(),
            tables,
            table_data: data,
            spread_offset,
            pool,
            bufs: Buffers::default(),
            marks_dirty: false,
            stamp: 0,
            lost: None,
            lost_host_current: true,
            write_through: config.gpu.write_through,
            timing,
            kernel_seconds: 0.0,
            batches_run: 0,
            fault_after: config.gpu.testing.fault_after_batches,
            max_work_tiles,
            max_beams,
            max_items: (max_binding / 8) as usize,
            max_binding,
        })
    }

    /// `name (backend, type)` of the adapter in use.
    pub fn adapter_summary(&self) -> String {
        self.ctx.adapter_summary()
    }

    /// The device, queue and pipelines.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Tiles currently held in the GPU pool.
    pub fn resident_tiles(&self) -> usize {
        self.pool.len()
    }

    /// Most tiles the pool may hold (from [`GpuOptions::pool_budget_bytes`]).
    pub fn pool_capacity_tiles(&self) -> u32 {
        self.pool.capacity()
    }

    fn check_usable(&self) -> Result<()> {
        match &self.lost {
            Some(m) => Err(self.ctx.error(format_args!(
                "the GPU backend stopped after an earlier failure ({m}); {}",
                if self.lost_host_current {
                    "the host map holds every batch completed before it"
                } else {
                    "the host map holds every tile as of its last write-back"
                }
            ))),
            None => Ok(()),
        }
    }

    /// Whether the host [`TileMap`] holds every scan this engine has applied: always with
    /// [`GpuOptions::write_through`], else only while no resident tile has changed since
    /// its last write-back (e.g. right after [`GpuMapper::sync_to_host`]). After a failure
    /// that stopped the backend, whether the host map held every completed batch then.
    pub fn host_is_current(&self) -> bool {
        match self.lost {
            Some(_) => self.lost_host_current,
            None => !self.pool.has_dirty(),
        }
    }

    /// Forgets every resident tile (nothing is written back): the engine starts over with
    /// an empty map, keeping device, pipelines and buffers. Also clears a stop after an
    /// earlier failure, unless the device itself is lost.
    pub fn clear(&mut self) -> Result<()> {
        self.ctx.check()?;
        self.pool.forget_all();
        self.lost = None;
        self.lost_host_current = true;
        Ok(())
    }

    /// GPU seconds spent in the compute passes since the last call (and resets the sum),
    /// or `None` where the device has no timestamp queries (or
    /// [`GpuOptions::timestamps`] is off).
    pub fn take_kernel_seconds(&mut self) -> Option<f64> {
        self.timing
            .as_ref()
            .map(|_| std::mem::take(&mut self.kernel_seconds))
    }

    /// Whether the write-through option is on.
    pub fn write_through(&self) -> bool {
        self.write_through
    }

    /// Inserts consecutive scans (quantized by the same [`Quantizer`]) and returns the
    /// number of cell updates. See the module docs for the state after an error.
    pub fn insert_batch(&mut self, map: &mut TileMap, scans: &[Vec<QuantBeam>]) -> Result<u64> {
        self.insert_scans(map, scans).map_err(|f| f.error)
    }

    /// Like [`GpuMapper::insert_batch`], but a failure says how far the batch got: a batch
    /// that had to be split (its tiles do not fit one submission) may fail after its first
    /// parts were applied.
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
        let plans = plan::plan_batches(
            scans,
            &self.tables,
            self.max_work_tiles,
            self.max_beams,
            self.max_items,
        )
        .map_err(|e| fail(self.ctx.error(e)))?;
        let mut updates = 0;
        for p in &plans {
            match self.run(map, scans, p) {
                Ok(u) => updates += u,
                Err(error) => {
                    return Err(BatchFailure {
                        scans_done: p.scans.start,
                        updates_done: updates,
                        error,
                    })
                }
            }
        }
        Ok(updates)
    }

    /// Writes every tile the GPU changed since its last write-back into the host map. The
    /// tiles stay resident.
    pub fn sync_to_host(&mut self, map: &mut TileMap) -> Result<()> {
        if self.host_is_current() {
            return Ok(());
        }
        self.check_usable()?;
        let dirty = self.pool.dirty();
        let result = self.read_slots(map, &dirty);
        if let Err(e) = &result {
            self.lost = Some(e.to_string());
        }
        result
    }

    fn read_slots(&mut self, map: &mut TileMap, tiles: &[(TileCoord, u32)]) -> Result<()> {
        let per_read = (self.max_binding / TILE_BYTES).clamp(1, MAX_WORK_TILES) as usize;
        for part in tiles.chunks(per_read) {
            let bytes = part.len() as u64 * TILE_BYTES;
            let cap = self.ctx.limits.max_buffer_size;
            ensure(
                &self.ctx,
                &mut self.bufs.readback,
                "conegrid.readback",
                bytes,
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                cap,
            )?;
            let readback = &self.bufs.readback.as_ref().expect("ensured").buf;
            let ops: Vec<CopyOp> = part
                .iter()
                .enumerate()
                .map(|(r, &(_, slot))| {
                    let (src, src_off) = self.pool.location(slot);
                    CopyOp {
                        src,
                        src_off,
                        dst: readback,
                        dst_off: r as u64 * TILE_BYTES,
                        size: TILE_BYTES,
                    }
                })
                .collect();
            let ops = coalesce(ops);
            self.ctx.scoped("copying pool tiles to the host", || {
                let mut enc =
                    self.ctx
                        .device
                        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                            label: Some("conegrid.sync"),
                        });
                record(&mut enc, &ops);
                self.ctx.queue.submit([enc.finish()]);
            })?;
            read_mapped(&self.ctx, readback, bytes, |data| {
                let cells: &[i32] = bytemuck::cast_slice(data);
                for (r, &(coord, _)) in part.iter().enumerate() {
                    write_host(map, coord, &cells[r * TILE_CELLS..(r + 1) * TILE_CELLS]);
                }
            })?;
            for &(coord, _) in part {
                self.pool.mark_clean(coord);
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
        scans: &[Vec<QuantBeam>],
        plan: &BatchPlan,
    ) -> Result<u64> {
        self.stamp += 1;
        self.batches_run += 1;
        let fault = self.fault_after.is_some_and(|n| self.batches_run > n);
        // (With write-through nothing is ever dirty.)
        let clean_before = self.write_through || !self.pool.has_dirty();
        let stop = |me: &mut Self, e: &crate::error::Error| {
            me.lost = Some(e.to_string());
            // Nothing of this batch reached the host; what was there before is current
            // if nothing was left on the GPU alone.
            me.lost_host_current = clean_before;
        };
        let (updates, order) = match self.run_scans(map, scans, plan, fault) {
            Ok(r) => r,
            Err(e) => {
                if self.write_through {
                    self.pool.forget_all();
                }
                if fault || self.ctx.check().is_err() {
                    stop(self, &e);
                }
                return Err(e);
            }
        };
        if self.write_through {
            return Ok(updates);
        }
        let stored = self.store_tiles(map, plan, &order);
        if let Err(e) = &stored {
            stop(self, e);
        }
        stored?;
        Ok(updates)
    }

    /// Phase 1: fills the work buffer, marks and applies every scan, reads the counters
    /// (and the pass's timestamps). With write-through, the same submission also copies
    /// the work set to the readback buffer and into its pool slots, and the host map is
    /// written from the readback if the shaders reported no error. Returns the cell
    /// updates and the work order (see [`WorkOrder`]). `fault`: the test hook, fail as a
    /// lost device after the scans ran.
    fn run_scans(
        &mut self,
        map: &mut TileMap,
        scans: &[Vec<QuantBeam>],
        plan: &BatchPlan,
        fault: bool,
    ) -> Result<(u64, WorkOrder)> {
        let ctx = &self.ctx;
        // Work order: uploaded tiles first (one contiguous write), then resident tiles in
        // slot order (coalesced copies).
        let mut uploads = Vec::new();
        let mut residents = Vec::new();
        for (i, &c) in plan.tiles.iter().enumerate() {
            match self.pool.slot(c) {
                Some(s) => residents.push((i, s)),
                None => uploads.push(i),
            }
        }
        residents.sort_by_key(|&(_, s)| s);
        let mut work_of = vec![0i32; plan.tiles.len()];
        for (j, &i) in uploads.iter().enumerate() {
            work_of[i] = j as i32;
        }
        for (k, &(i, _)) in residents.iter().enumerate() {
            work_of[i] = (uploads.len() + k) as i32;
        }
        // The tables buffer: cone weights, spread table, then this batch's lookup table.
        let lut_offset = self.table_data.len() as u32;
        let mut tables = self.table_data.clone();
        tables.extend(
            plan.lut
                .iter()
                .map(|&e| if e < 0 { -1 } else { work_of[e as usize] }),
        );
        let mut upload: Vec<i32> = Vec::with_capacity(uploads.len() * TILE_CELLS);
        for &i in &uploads {
            match map.slot(plan.tiles[i]) {
                Some(s) => upload.extend_from_slice(&map.tiles()[s].cells),
                None => upload.resize(upload.len() + TILE_CELLS, UNKNOWN),
            }
        }
        // Beams and per-scan parameters.
        let nscans = plan.scans.len();
        let mut beams: Vec<QuantBeam> = Vec::new();
        let mut items: Vec<MarkItem> = Vec::new();
        let mut params = vec![0u8; nscans * PARAMS_STRIDE as usize];
        let list_capacity = plan.bounds.iter().copied().max().unwrap_or(0).max(1);
        let mut dispatch = Vec::with_capacity(nscans);
        for (k, s) in plan.scans.clone().enumerate() {
            let item_offset = items.len() as u32;
            for b in &scans[s] {
                let index = (beams.len()) as u32;
                beams.push(*b);
                if b.is_cone() {
                    // Row-major over the box, CONE_SEGMENT columns per item (plan::mark_items).
                    let rows = (b.max_y - b.min_y + 1) as u32;
                    let segments = ((b.max_x - b.min_x + 1) as u32).div_ceil(CONE_SEGMENT as u32);
                    for row in 0..rows {
                        items.extend((0..segments).map(|seg| [index, (row << 16) | seg]));
                    }
                } else {
                    items.push([index, 0]);
                }
            }
            let item_count = items.len() as u32 - item_offset;
            let p = ScanParams {
                item_offset,
                item_count,
                scan: k as u32,
                fusion: match self.fusion {
                    Fusion::Max => FUSION_MAX,
                    Fusion::Sum => FUSION_SUM,
                },
                lut_x0: plan.lut_x0,
                lut_y0: plan.lut_y0,
                lut_w: plan.lut_w,
                lut_h: plan.lut_h,
                spread_radius: self.tables.spread_radius,
                lut_offset,
                spread_offset: self.spread_offset,
                list_capacity,
                prior: self.model.prior,
                clamp_min: self.model.clamp_min,
                clamp_max: self.model.clamp_max,
                loop_probe: LOOP_PROBE,
            };
            let at = k * PARAMS_STRIDE as usize;
            params[at..at + std::mem::size_of::<ScanParams>()]
                .copy_from_slice(bytemuck::bytes_of(&p));
            dispatch.push((
                item_count.div_ceil(self.ctx.mark.workgroup),
                plan.bounds[k].div_ceil(self.ctx.apply.workgroup),
            ));
        }
        let work_cells = (plan.tiles.len() * TILE_CELLS) as u64;
        let counters_bytes = (1 + nscans as u64) * 4;
        // The readback buffer: counters, then the two timestamps, then (write-through)
        // the work set; each part at a 256-byte boundary.
        let align = |n: u64| n.next_multiple_of(256);
        let ts_off = align(counters_bytes);
        let tiles_off = ts_off + if self.timing.is_some() { 256 } else { 0 };
        let work_bytes = plan.tiles.len() as u64 * TILE_BYTES;
        let readback_bytes = if self.write_through {
            tiles_off + work_bytes
        } else {
            tiles_off
        };
        let bind = self.max_binding;
        let big = ctx.limits.max_buffer_size;
        use wgpu::BufferUsages as U;
        let b = &mut self.bufs;
        ensure(
            ctx,
            &mut b.work,
            "conegrid.work",
            work_cells * 4,
            U::STORAGE | U::COPY_SRC | U::COPY_DST,
            bind,
        )?;
        ensure(
            ctx,
            &mut b.marks,
            "conegrid.marks",
            work_cells * 4,
            U::STORAGE | U::COPY_DST,
            bind,
        )?;
        ensure(
            ctx,
            &mut b.touched,
            "conegrid.touched",
            work_cells * 4,
            U::STORAGE | U::COPY_DST,
            bind,
        )?;
        ensure(
            ctx,
            &mut b.list,
            "conegrid.list",
            list_capacity as u64 * 4,
            U::STORAGE,
            bind,
        )?;
        ensure(
            ctx,
            &mut b.counters,
            "conegrid.counters",
            counters_bytes,
            U::STORAGE | U::COPY_SRC | U::COPY_DST,
            bind,
        )?;
        ensure(
            ctx,
            &mut b.params,
            "conegrid.params",
            params.len() as u64,
            U::UNIFORM | U::COPY_DST,
            big,
        )?;
        ensure(
            ctx,
            &mut b.beams,
            "conegrid.beams",
            std::mem::size_of_val(beams.as_slice()) as u64,
            U::STORAGE | U::COPY_DST,
            bind,
        )?;
        ensure(
            ctx,
            &mut b.tables,
            "conegrid.tables",
            (tables.len() * 4) as u64,
            U::STORAGE | U::COPY_DST,
            bind,
        )?;
        ensure(
            ctx,
            &mut b.items,
            "conegrid.items",
            (items.len() * 8) as u64,
            U::STORAGE | U::COPY_DST,
            bind,
        )?;
        ensure(
            ctx,
            &mut b.readback,
            "conegrid.readback",
            readback_bytes,
            U::MAP_READ | U::COPY_DST,
            big,
        )?;
        let order = WorkOrder { uploads, residents };
        // Write-through: the pool slots are assigned now, as the stores go into this
        // submission (evicted tiles are never dirty, so nothing needs reading first).
        let stores = if self.write_through {
            assign_slots(&mut self.pool, ctx, self.stamp, false, plan, &order)?.stores
        } else {
            Vec::new()
        };
        let (uploads, residents) = (&order.uploads, &order.residents);
        let (work, marks, touched, list) = (
            grown(&b.work),
            grown(&b.marks),
            grown(&b.touched),
            grown(&b.list),
        );
        let (counters, params_buf, beams_buf, tables_buf) = (
            grown(&b.counters),
            grown(&b.params),
            grown(&b.beams),
            grown(&b.tables),
        );
        let items_buf = grown(&b.items);
        let readback = grown(&b.readback);
        let params_binding = wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: params_buf,
            offset: 0,
            size: wgpu::BufferSize::new(std::mem::size_of::<ScanParams>() as u64),
        });
        let copies: Vec<CopyOp> = residents
            .iter()
            .enumerate()
            .map(|(k, &(_, slot))| {
                let (src, src_off) = self.pool.location(slot);
                CopyOp {
                    src,
                    src_off,
                    dst: work,
                    dst_off: (uploads.len() + k) as u64 * TILE_BYTES,
                    size: TILE_BYTES,
                }
            })
            .collect();
        let copies = coalesce(copies);
        let mut store_ops: Vec<(u32, CopyOp)> = stores
            .iter()
            .map(|&(j, slot)| {
                let (dst, dst_off) = self.pool.location(slot);
                let op = CopyOp {
                    src: work,
                    src_off: j as u64 * TILE_BYTES,
                    dst,
                    dst_off,
                    size: TILE_BYTES,
                };
                (slot, op)
            })
            .collect();
        store_ops.sort_by_key(|(slot, _)| *slot);
        let store_ops = coalesce(store_ops.into_iter().map(|(_, op)| op).collect());
        let timing = self.timing.as_ref();
        let write_through = self.write_through;
        let marks_dirty = self.marks_dirty;
        let max_groups = ctx.limits.max_compute_workgroups_per_dimension;
        let grid = |groups: u32| {
            if groups <= max_groups {
                (groups, 1)
            } else {
                (max_groups, groups.div_ceil(max_groups))
            }
        };
        // From here on the marks may be left non-zero if anything fails.
        self.marks_dirty = true;
        ctx.scoped("running the scans", || {
            let q = &ctx.queue;
            q.write_buffer(params_buf, 0, &params);
            if !beams.is_empty() {
                q.write_buffer(beams_buf, 0, bytemuck::cast_slice(&beams));
            }
            q.write_buffer(tables_buf, 0, bytemuck::cast_slice(&tables));
            q.write_buffer(items_buf, 0, bytemuck::cast_slice(&items));
            if !upload.is_empty() {
                q.write_buffer(work, 0, bytemuck::cast_slice(&upload));
            }
            let mark_bg = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("conegrid.mark"),
                layout: &ctx.mark.bind_group_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: params_binding.clone(),
                    },
                    entry(1, beams_buf),
                    entry(2, tables_buf),
                    entry(3, items_buf),
                    entry(4, marks),
                    entry(5, touched),
                    entry(6, list),
                    entry(7, counters),
                ],
            });
            let apply_bg = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("conegrid.apply"),
                layout: &ctx.apply.bind_group_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: params_binding.clone(),
                    },
                    entry(1, work),
                    entry(2, marks),
                    entry(3, touched),
                    entry(4, list),
                    entry(5, counters),
                ],
            });
            let mut enc = ctx
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("conegrid.batch"),
                });
            enc.clear_buffer(counters, 0, Some(counters_bytes));
            if marks_dirty {
                enc.clear_buffer(marks, 0, None);
                enc.clear_buffer(touched, 0, None);
            }
            record(&mut enc, &copies);
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("conegrid.scans"),
                    timestamp_writes: timing.map(|t| wgpu::ComputePassTimestampWrites {
                        query_set: &t.query_set,
                        beginning_of_pass_write_index: Some(0),
                        end_of_pass_write_index: Some(1),
                    }),
                });
                for (k, &(mark_groups, apply_groups)) in dispatch.iter().enumerate() {
                    let offset = [(k as u64 * PARAMS_STRIDE) as u32];
                    if mark_groups > 0 {
                        let (x, y) = grid(mark_groups);
                        pass.set_pipeline(&ctx.mark.pipeline);
                        pass.set_bind_group(0, &mark_bg, &offset);
                        pass.dispatch_workgroups(x, y, 1);
                    }
                    if apply_groups > 0 {
                        let (x, y) = grid(apply_groups);
                        pass.set_pipeline(&ctx.apply.pipeline);
                        pass.set_bind_group(0, &apply_bg, &offset);
                        pass.dispatch_workgroups(x, y, 1);
                    }
                }
            }
            enc.copy_buffer_to_buffer(counters, 0, readback, 0, counters_bytes);
            if let Some(t) = timing {
                enc.resolve_query_set(&t.query_set, 0..2, &t.resolve, 0);
                enc.copy_buffer_to_buffer(&t.resolve, 0, readback, ts_off, 16);
            }
            if write_through {
                enc.copy_buffer_to_buffer(work, 0, readback, tiles_off, work_bytes);
                record(&mut enc, &store_ops);
            }
            q.submit([enc.finish()]);
        })?;
        if fault {
            ctx.wait("waiting for the GPU")?;
            return Err(ctx.error(format_args!(
                "device lost after batch {} ran (injected fault)",
                self.batches_run
            )));
        }
        // One mapping: check the counters, take the time, and (write-through, no error)
        // write the work set into the host map.
        let period_ns = ctx.queue.get_timestamp_period() as f64;
        let work_coords = || {
            let up = uploads.iter().map(|&i| plan.tiles[i]);
            up.chain(residents.iter().map(|&(i, _)| plan.tiles[i]))
        };
        let (errors, updates, ticks) = read_mapped(ctx, readback, readback_bytes, |data| {
            let counts: &[u32] = bytemuck::cast_slice(&data[..counters_bytes as usize]);
            let ticks = timing.map(|_| {
                let at = ts_off as usize;
                let t = |k: usize| {
                    let b: [u8; 8] = data[at + 8 * k..at + 8 * k + 8].try_into().expect("8");
                    u64::from_le_bytes(b)
                };
                t(1).saturating_sub(t(0))
            });
            let updates: u64 = counts[1..].iter().map(|&c| c as u64).sum();
            if counts[0] == 0 && write_through {
                let cells: &[i32] = bytemuck::cast_slice(&data[tiles_off as usize..]);
                for (j, coord) in work_coords().enumerate() {
                    write_host(map, coord, &cells[j * TILE_CELLS..(j + 1) * TILE_CELLS]);
                }
            }
            (counts[0], updates, ticks)
        })?;
        if let Some(t) = ticks {
            self.kernel_seconds += t as f64 * period_ns * 1e-9;
        }
        if errors != 0 {
            let mut what = Vec::new();
            if errors & ERROR_OUTSIDE_WORK != 0 {
                what.push("a beam reached a tile outside the planned work set");
            }
            if errors & ERROR_LIST_FULL != 0 {
                what.push("a scan marked more cells than its planned bound");
            }
            if errors & ERROR_LOOP_LIMIT != 0 {
                what.push("a mark invocation was cut off by the driver's loop limit");
            }
            return Err(ctx.error(format_args!(
                "internal planning error, batch not applied: {}",
                what.join("; ")
            )));
        }
        self.marks_dirty = false;
        Ok((updates, order))
    }

    /// Phase 2: stores the work tiles into pool slots, evicting least recently used tiles
    /// to the host, and sends back to the host what the pool cannot hold.
    fn store_tiles(
        &mut self,
        map: &mut TileMap,
        plan: &BatchPlan,
        order: &WorkOrder,
    ) -> Result<()> {
        let Assignment { reads, stores } =
            assign_slots(&mut self.pool, &self.ctx, self.stamp, true, plan, order)?;
        let read_bytes_len = reads.len() as u64 * TILE_BYTES;
        if !reads.is_empty() {
            let cap = self.ctx.limits.max_buffer_size;
            ensure(
                &self.ctx,
                &mut self.bufs.readback,
                "conegrid.readback",
                read_bytes_len,
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                cap,
            )?;
        }
        let ctx = &self.ctx;
        let work = &self.bufs.work.as_ref().expect("allocated in phase 1").buf;
        let readback = &self
            .bufs
            .readback
            .as_ref()
            .expect("allocated in phase 1")
            .buf;
        let read_ops: Vec<CopyOp> = reads
            .iter()
            .enumerate()
            .map(|(r, (_, src))| {
                let (src, src_off) = match *src {
                    Src::Slot(s) => self.pool.location(s),
                    Src::Work(j) => (work, j as u64 * TILE_BYTES),
                };
                CopyOp {
                    src,
                    src_off,
                    dst: readback,
                    dst_off: r as u64 * TILE_BYTES,
                    size: TILE_BYTES,
                }
            })
            .collect();
        let mut store_ops: Vec<(u32, CopyOp)> = stores
            .iter()
            .map(|&(j, slot)| {
                let (dst, dst_off) = self.pool.location(slot);
                (
                    slot,
                    CopyOp {
                        src: work,
                        src_off: j as u64 * TILE_BYTES,
                        dst,
                        dst_off,
                        size: TILE_BYTES,
                    },
                )
            })
            .collect();
        store_ops.sort_by_key(|(slot, _)| *slot);
        let read_ops = coalesce(read_ops);
        let store_ops = coalesce(store_ops.into_iter().map(|(_, op)| op).collect());
        if read_ops.is_empty() && store_ops.is_empty() {
            return Ok(());
        }
        ctx.scoped("storing the batch's tiles", || {
            let mut enc = ctx
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("conegrid.store"),
                });
            // Evicted tiles leave their slots before the new tiles arrive.
            record(&mut enc, &read_ops);
            record(&mut enc, &store_ops);
            ctx.queue.submit([enc.finish()]);
        })?;
        if reads.is_empty() {
            return Ok(());
        }
        read_mapped(ctx, readback, read_bytes_len, |data| {
            let cells: &[i32] = bytemuck::cast_slice(data);
            for (r, (coord, _)) in reads.iter().enumerate() {
                write_host(map, *coord, &cells[r * TILE_CELLS..(r + 1) * TILE_CELLS]);
            }
        })
    }
}

/// Where a failed [`GpuMapper::insert_scans`] stopped.
#[derive(Debug)]
pub struct BatchFailure {
    /// The first `scans_done` scans were applied (to the host map with write-through, to
    /// host map and pool otherwise), with `updates_done` cell updates; the rest were not.
    pub scans_done: usize,
    pub updates_done: u64,
    pub error: crate::error::Error,
}

/// Two query slots (start and end of a batch's compute pass) and the buffer they are
/// resolved into, before being copied into the batch's readback.
struct Timing {
    query_set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
}

impl Timing {
    fn new(ctx: &GpuContext) -> Result<Timing> {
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

/// Where a tile read back to the host comes from.
enum Src {
    Slot(u32),
    Work(usize),
}

/// The pool's part of storing a batch: what must go back to the host first, and which
/// work tile goes to which slot.
struct Assignment {
    /// (tile, source) of every tile to read back: evicted dirty tiles, and (write-back
    /// only) work tiles the pool has no room for.
    reads: Vec<(TileCoord, Src)>,
    /// (work index, slot) of every tile to store.
    stores: Vec<(usize, u32)>,
}

/// Gives every work tile of batch `stamp` a pool slot where the budget allows, evicting
/// least recently used tiles of earlier batches. `dirty`: the stored tiles are not on the
/// host yet (write-back); with write-through they are, and nothing is ever dirty.
fn assign_slots(
    pool: &mut TilePool,
    ctx: &GpuContext,
    stamp: u64,
    dirty: bool,
    plan: &BatchPlan,
    order: &WorkOrder,
) -> Result<Assignment> {
    pool.reserve(ctx, order.uploads.len())?;
    for &(i, _) in &order.residents {
        pool.touch(plan.tiles[i], stamp, dirty);
    }
    let mut reads: Vec<(TileCoord, Src)> = Vec::new();
    let mut stores: Vec<(usize, u32)> = Vec::new();
    for (j, &i) in order.uploads.iter().enumerate() {
        let coord = plan.tiles[i];
        match pool.take(stamp) {
            Some(t) => {
                if let Some((evicted, true)) = t.evicted {
                    reads.push((evicted, Src::Slot(t.slot)));
                }
                stores.push((j, t.slot));
                pool.insert(coord, t.slot, stamp, dirty);
            }
            None if dirty => reads.push((coord, Src::Work(j))),
            None => {}
        }
    }
    for (k, &(_, slot)) in order.residents.iter().enumerate() {
        stores.push((order.uploads.len() + k, slot));
    }
    Ok(Assignment { reads, stores })
}

/// How a batch's tiles are laid out in the work buffer: `uploads[j]` (an index into the
/// plan's tiles) is at work index `j`, `residents[k] = (plan index, pool slot)` at
/// `uploads.len() + k`.
struct WorkOrder {
    uploads: Vec<usize>,
    residents: Vec<(usize, u32)>,
}

fn grown(o: &Option<Grown>) -> &wgpu::Buffer {
    &o.as_ref().expect("ensured before use").buf
}

fn entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry {
        binding,
        resource: buffer.as_entire_binding(),
    }
}

/// Maps the first `bytes` of a `MAP_READ` buffer, waits, and hands them to `f`.
fn read_mapped<T>(
    ctx: &GpuContext,
    buf: &wgpu::Buffer,
    bytes: u64,
    f: impl FnOnce(&[u8]) -> T,
) -> Result<T> {
    let slice = buf.slice(..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait("waiting for the GPU")?;
    match rx.try_recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(ctx.error(format_args!("reading back results: {e}"))),
        Err(_) => return Err(ctx.error("reading back results: the mapping never completed")),
    }
    let out = {
        let view = slice
            .get_mapped_range()
            .map_err(|e| ctx.error(format_args!("reading back results: {e}")))?;
        f(&view)
    };
    buf.unmap();
    Ok(out)
}
