//! Which engine applies the updates: the rayon CPU path or the wgpu GPU path, chosen at
//! run time. Both produce the same bits; the choice is about speed only.

use crate::error::{Error, Result};

/// The backend a caller asks for.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum BackendChoice {
    /// The rayon CPU path.
    Cpu,
    /// A GPU adapter through wgpu; fails if none can be used.
    Gpu,
    /// A hardware GPU if there is one, else the CPU path.
    #[default]
    Auto,
}

impl std::str::FromStr for BackendChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            "auto" => Ok(BackendChoice::Auto),
            other => Err(Error::Config(format!(
                "unknown backend {other:?} (expected cpu, gpu or auto)"
            ))),
        }
    }
}

impl BackendChoice {
    /// The backend named by `CONEGRID_BACKEND`, if set.
    pub fn from_env() -> Result<Option<BackendChoice>> {
        match std::env::var("CONEGRID_BACKEND") {
            Ok(v) if !v.is_empty() => v
                .parse()
                .map(Some)
                .map_err(|e| Error::Config(format!("CONEGRID_BACKEND: {e}"))),
            _ => Ok(None),
        }
    }
}

/// Options for picking a GPU adapter.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct AdapterChoice {
    /// Use the first adapter whose name contains this (case-insensitive); else
    /// `WGPU_ADAPTER_NAME`.
    pub name: Option<String>,
}

/// What the GPU engine did since it was last asked ([`crate::Mapper::take_gpu_counts`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct GpuCounts {
    /// Planned submissions run (a batch split by tiles counts once per submission).
    pub batches: u64,
    /// Compute dispatches recorded.
    pub dispatches: u64,
    /// Queue submissions.
    pub submissions: u64,
}

/// Where the GPU engine's time went since it was last asked
/// ([`crate::Mapper::take_gpu_stages`]), in seconds. The host stages are timed on the
/// host and do not overlap, so their sum is at most the wall time of the calls;
/// `kernel` is the GPU's own timing of the compute passes (timestamp queries), part of
/// `gpu_wait`, and `None` where the adapter has no timestamps.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct GpuStages {
    /// Host: planning batches (cutting beams into work items and binning them by block).
    pub plan: f64,
    /// Host: building a submission's inputs, uploading them and the tiles
    /// (`write_buffer`), recording and submitting its commands.
    pub record: f64,
    /// Waiting for the GPU to finish a submission (its copies, compute pass and
    /// readback copy) and map the readback.
    pub gpu_wait: f64,
    /// Host: reading the counters and writing the returned tiles into the host map
    /// (and, with lazy write-back, storing tiles into the pool).
    pub readback: f64,
    /// GPU: the compute passes alone, where the adapter has timestamp queries.
    pub kernel: Option<f64>,
}

/// Options of the GPU backend.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct GpuOptions {
    /// Bytes of GPU memory the tile pool may use; tiles beyond it are written back to
    /// host memory (least recently used first) and brought back when needed.
    pub pool_budget_bytes: u64,
    /// Copy every batch's work set (each tile the batch may touch) back into the host
    /// [`crate::map::TileMap`] as part of that batch, so the host map always holds every scan applied
    /// so far and a lost device loses nothing (default). The copy is in the batch's own
    /// submission and is read with the batch's one mapping, so it costs no extra
    /// round trip, but it moves the whole work set (16 KiB per tile) from device to host
    /// every batch and writes it into the host map: with small batches over a large
    /// area that transfer can cost more than the kernels. Off (`false`), tiles stay
    /// only on the GPU until they are evicted or the GPU engine's write-back runs (which
    /// [`crate::Mapper::map`] does), and a device loss loses what changed since.
    pub write_through: bool,
    /// Time each batch's compute pass with timestamp queries where the adapter supports
    /// them ([`crate::Mapper::take_kernel_seconds`]). Off: no optional device feature is
    /// requested at all.
    pub timestamps: bool,
    /// Test hooks.
    pub(crate) testing: GpuTesting,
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
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub(crate) struct GpuTesting {
    /// The planned batch after this many fails as a lost device would: its scans run on
    /// the GPU, then the backend reports the device lost and stops.
    pub fault_after_batches: Option<u64>,
    /// Let `BackendChoice::Auto` use software adapters (so that its fallback can be tested
    /// on lavapipe).
    pub auto_accepts_software: bool,
    /// Cap the tiles of one binned submission (so that splitting a batch by tiles can be
    /// tested with small scans).
    pub max_binned_tiles: Option<usize>,
    /// Cap the items a binned batch of several scans grows to (so that a call of small
    /// scans runs as several batches).
    pub binned_batch_items: Option<usize>,
    /// The loop iterations one workgroup may run, on any adapter (so that cutting blocks
    /// into parts can be tested with small scans; llvmpipe's own budget applies anyway).
    pub loop_budget: Option<u64>,
}

/// The most rayon worker threads for which the CPU path applies each scan straight from
/// the scratch it was marked in, in a pipeline; with more it applies batches of update
/// lists tile-parallel. Both give the same bits: a caller that sizes its thread pool on
/// either side of this gets the same map.
pub const CPU_PIPELINE_MAX_THREADS: usize = crate::cpu::PIPELINE_MAX_THREADS;
