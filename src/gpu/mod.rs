//! The wgpu backend: the same marks, fusion and clamped updates as `crate::cpu`, in
//! WGSL compute shaders, bit for bit.
//!
//! What an embedder sees: [`GpuOptions`] (in [`crate::MapperConfig`]), [`list_adapters`]
//! and its [`AdapterReport`], and [`crate::GpuError`] in [`crate::Error::Gpu`]. The rest
//! is internal; one owner per concern:
//!
//! - `shaders`: the embedded WGSL (`shaders/common.wgsl` prepended to each stage) and
//!   the workgroup sizes read from the parsed modules.
//! - `layout`: the constants shared with WGSL (fusion codes, error bits; the beam itself
//!   is `crate::quantize::QuantBeam`).
//! - `context`: `GpuContext`, the one owner of device, queue and pipelines, adapter
//!   choice (`AdapterChoice`, `WGPU_BACKEND`, `WGPU_ADAPTER_NAME`, `WGPU_POWER_PREF`), the
//!   backends probed, whether the adapter has llvmpipe's loop limit, and the mapping of
//!   wgpu errors to [`crate::GpuError`].
//! - `binned`: the planner: beams cut into work items per 8×8-cell block, binned, blocks
//!   ordered by their steps, submissions bounded (pure).
//! - `batch`: the host-side preparation of a planned submission: work order, slot
//!   assignment, copies, readback layout (pure, unit-tested without a GPU).
//! - `buffers`: the per-batch buffers and the one mechanism that grows them.
//! - `pool`: the tiles kept on the GPU between batches (bookkeeping apart from buffers).
//! - `engine`: `GpuMapper`, which records and submits what `binned` and `batch` prepared
//!   and writes results into the host map.
//! - `score`: scan matching's stage, `conegrid.score` (candidate poses scored against a
//!   lookup grid kept resident between calls), apart from the mapping batches.
//!
//! # One batch
//!
//! One pipeline maps every fusion rule (max, sum, carve) and the fuzzy filter: a batch
//! of scans is cut into work items binned by 8×8-cell block (`binned`) and marked by
//! **one dispatch per submission** of `conegrid.fuse` (`shaders/fuse.wgsl`, CPU twin
//! `crate::cpu::fuse`): one invocation per touched block walks the block's items in
//! scan order, fuses each scan's evidence per cell in private memory and applies the
//! cell's one update for that scan (the clamped log-odds step or the fuzzy union) before
//! it marks the cell's evidence of the next scan. The planner numbers the tiles the
//! submission touches: tiles resident in the pool are copied into one contiguous `work`
//! buffer (`copy_buffer_to_buffer`), the others are uploaded from the host
//! [`crate::map::TileMap`] (or start all `UNKNOWN`). The submission's counters (an error
//! word and the cell updates) are read back with it, together with, where the adapter
//! has `TIMESTAMP_QUERY`, the start and end timestamps of its compute pass
//! ([`crate::Mapper::take_kernel_seconds`]). The error word says a run of a ray left its
//! block (a planning error) or the driver cut an invocation off: llvmpipe stops a
//! workgroup after 65,535 loop iterations, which the planner avoids on llvmpipe only, by
//! ending batches and, for a scan whose blocks alone loop too long, cutting those blocks
//! into parts, consecutive dispatches of the submission with their marks carried between
//! them.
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
//!   before the failing one (a failure in a later submission of a batch split by tiles
//!   stops the backend, the host map not current) (`GpuMapper::host_is_current` stays true) and forgets the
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
//! `BackendChoice::Auto` builds on this: after a GPU failure with the host map current,
//! [`crate::Mapper`] finishes on the CPU path.

pub(crate) mod batch;
pub(crate) mod binned;
pub(crate) mod buffers;
pub(crate) mod context;
pub(crate) mod engine;
pub(crate) mod layout;
pub(crate) mod pool;
pub(crate) mod score;
pub(crate) mod shaders;
#[cfg(test)]
mod tests;

pub use crate::backend::{GpuCounts, GpuStages};
pub use context::{list_adapters, AdapterReport};
pub(crate) use engine::{Adapters, GpuMapper};

pub use crate::backend::GpuOptions;
