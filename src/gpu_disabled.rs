//! Stands in for the wgpu backend when conegrid is built without the `gpu` feature: the
//! same names the mapper uses, with an engine that cannot be built, so the mapper needs
//! no conditional code. `BackendChoice::Auto` falls back to the CPU path, saying why;
//! `BackendChoice::Gpu` is an error.

use crate::backend::{AdapterChoice, GpuCounts, GpuOptions, GpuStages};
use crate::error::GpuError;
use crate::map::{TileCoord, TileMap};
use crate::model::{Fusion, QuantModel};
use crate::quantize::{QuantBeam, RasterTables};

/// Which adapters the engine may use.
pub(crate) enum Adapters {
    Any,
    HardwareOnly,
}

/// Where a failed batch stopped (never built: there is no engine).
pub(crate) struct BatchFailure {
    pub scans_done: usize,
    pub updates_done: u64,
    pub error: GpuError,
}

/// The GPU engine of a build without one: it has no values.
pub(crate) enum GpuMapper {}

impl GpuMapper {
    pub fn new(
        _: &GpuOptions,
        _: &AdapterChoice,
        _: Adapters,
        _: Fusion,
        _: &RasterTables,
        _: &QuantModel,
    ) -> Result<GpuMapper, GpuError> {
        Err(GpuError::NoAdapter {
            message: "conegrid was built without the gpu feature".into(),
        })
    }

    pub fn adapter_summary(&self) -> String {
        match *self {}
    }

    pub fn host_is_current(&self) -> bool {
        match *self {}
    }

    pub fn clear(&mut self) -> Result<(), GpuError> {
        match *self {}
    }

    pub fn forget_tiles(&mut self, _: &[TileCoord]) {
        match *self {}
    }

    pub fn take_kernel_seconds(&mut self) -> Option<f64> {
        match *self {}
    }

    pub fn take_counts(&mut self) -> GpuCounts {
        match *self {}
    }

    pub fn take_stages(&mut self) -> GpuStages {
        match *self {}
    }

    pub fn insert_scans(
        &mut self,
        _: &mut TileMap,
        _: &[Vec<QuantBeam>],
    ) -> Result<u64, BatchFailure> {
        match *self {}
    }

    pub fn sync_to_host(&mut self, _: &mut TileMap) -> Result<(), GpuError> {
        match *self {}
    }

    pub fn score_candidates(
        &mut self,
        _: usize,
        _: &crate::scoring::LookupGrid,
        _: &crate::scoring::DiscretizedScans,
        _: &[crate::scoring::Candidate],
    ) -> Result<Vec<u32>, GpuError> {
        match *self {}
    }
}
