//! The wgpu backend: the same marks, fusion and clamped updates as [`crate::cpu`], in
//! WGSL compute shaders, bit for bit.
//!
//! What an embedder sees: [`GpuOptions`] (in [`crate::MapperConfig`]), [`list_adapters`]
//! and its [`AdapterReport`], and [`crate::GpuError`] in [`crate::Error::Gpu`]. The rest
//! is internal; one owner per concern:
//!
//! - `shaders`: the embedded WGSL (`shaders/common.wgsl` prepended to each stage) and
//!   the workgroup sizes read from the parsed modules.
//! - `layout`: the `#[repr(C)]` structs shared with WGSL (`ScanParams`; the beam itself
//!   is [`crate::quantize::QuantBeam`]).
//! - `context`: `GpuContext`, the one owner of device, queue and pipelines, adapter
//!   choice (`--adapter`, `WGPU_BACKEND`, `WGPU_ADAPTER_NAME`, `WGPU_POWER_PREF`), the
//!   backends probed, and the mapping of wgpu errors to [`crate::GpuError`].
//! - `plan`: which scans go into one batch and which tiles it may touch (pure).
//! - `binned`: the binned pipeline's planner: beams cut into work items per 8×8-cell
//!   block, binned, blocks ordered by their steps, submissions bounded (pure).
//! - `batch`: the host-side preparation of a planned batch: work order, uploads, slot
//!   assignment, copies, readback layout (pure, unit-tested without a GPU).
//! - `buffers`: the per-batch buffers and the one mechanism that grows them.
//! - `pool`: the tiles kept on the GPU between batches (bookkeeping apart from buffers).
//! - `engine`: `GpuMapper`, which records and submits what `batch` prepared and writes
//!   results into the host map.
//! - `score`: scan matching's stage, `conegrid.score` (candidate poses scored against a
//!   lookup grid kept resident between calls), apart from the mapping batches.
//!
//! # One batch
//!
//! On the binned pipeline (the default, `binned` and `shaders/fuse.wgsl`) a batch is cut
//! into work items binned by 8×8-cell block and marked by one dispatch per submission;
//! its tiles, pool and readback are as below. On the per-scan pipeline (`--gpu-pipeline
//! old`, and the fuzzy filter), the host plans the tiles the batch's beams may touch and
//! numbers them: tiles resident in the pool are copied into one contiguous `work` buffer
//! (`copy_buffer_to_buffer`),
//! the others are uploaded from the host [`crate::map::TileMap`] (or start all `UNKNOWN`). Then, in
//! one command encoder and one submission, every scan in order gets two dispatches:
//! `conegrid.mark` (one invocation per work item: a ray beam, or one row of at most
//! `CONE_SEGMENT` columns of a cone's bounding box; evidence fused per cell with
//! an integer atomic max or add into `marks`, the first mark of a cell appends it to the
//! scan's touched list) and `conegrid.apply` (one invocation per touched cell, dispatched
//! for the host's upper bound: decode, apply `QuantModel::apply`, reset the mark).
//! Per-scan parameters come from one uniform buffer at a dynamic offset. The per-scan
//! counters are read back once per batch (their sum is the number of cell updates)
//! together with an error word the shaders set if a cell fell outside the planned tiles,
//! a touched list overflowed, or the driver cut an invocation off (llvmpipe stops any
//! invocation after 65535 loop iterations; cones are split so none comes close), and,
//! where the adapter has `TIMESTAMP_QUERY`, the start and end timestamps of the batch's
//! compute pass ([`crate::Mapper::take_kernel_seconds`]).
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
//! batches; `GpuMapper::insert_scans` says how far it got):
//!
//! - With write-through, any failure leaves the host map holding exactly the batches
//!   before the failing one (`GpuMapper::host_is_current` stays true) and forgets the
//!   pool. A lost device stops the backend (every further call fails with
//!   [`crate::GpuError::Stopped`]) but loses nothing: `GpuMapper::sync_to_host` has
//!   nothing to do and succeeds.
//! - With write-back, an error while planning, allocating, encoding or running the scans
//!   of a batch (including a shader-reported planning error) changes neither the host
//!   map nor the pool, and the mapper can be used again. If the device is lost (or a copy
//!   or readback fails after the scans ran), the tiles held only by the GPU are gone: the
//!   host map then holds every tile as of the last time it was written back (eviction or
//!   `GpuMapper::sync_to_host`), and every further call fails saying so. Calling
//!   `sync_to_host` (which [`crate::Mapper::map`] does) bounds what such a loss can take.
//!
//! `--backend auto` builds on this: after a GPU failure with the host map current,
//! [`crate::Mapper`] finishes on the CPU path.

pub(crate) mod batch;
pub(crate) mod binned;
pub(crate) mod buffers;
pub(crate) mod context;
pub(crate) mod engine;
pub(crate) mod layout;
pub(crate) mod plan;
pub(crate) mod pool;
pub(crate) mod score;
pub(crate) mod shaders;
#[cfg(test)]
mod tests;

pub use crate::backend::{GpuCounts, GpuStages};
pub use context::{list_adapters, AdapterReport};
pub(crate) use engine::{Adapters, GpuMapper};

pub use crate::backend::GpuOptions;
