//! The wgpu backend (in progress).

use crate::error::{Error, Result};
use crate::map::TileMap;
use crate::mapper::MapperConfig;
use crate::quantize::{QuantBeam, Quantizer};

/// Options of the GPU backend.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GpuOptions {
    /// Bytes of GPU memory the tile pool may use; tiles beyond it are written back to
    /// host memory (least recently used first) and brought back when needed.
    pub pool_budget_bytes: u64,
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions {
            pool_budget_bytes: 1 << 30,
        }
    }
}

pub struct GpuMapper {}

impl GpuMapper {
    pub fn new(_config: &MapperConfig, _q: &Quantizer) -> Result<GpuMapper> {
        Err(Error::Gpu(
            "the GPU backend is not available in this build yet; use --backend cpu".into(),
        ))
    }
    pub fn new_hardware_only(config: &MapperConfig, q: &Quantizer) -> Result<GpuMapper> {
        Self::new(config, q)
    }
    pub fn adapter_summary(&self) -> String {
        String::new()
    }
    pub fn insert_batch(&mut self, _map: &mut TileMap, _scans: &[Vec<QuantBeam>]) -> Result<u64> {
        unreachable!()
    }
    pub fn sync_to_host(&mut self, _map: &mut TileMap) -> Result<()> {
        Ok(())
    }
}
