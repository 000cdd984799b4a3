//! (stub, replaced by the real writer)
use serde::{Deserialize, Serialize};
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapState {
    pub format: String,
    pub version: u32,
    pub resolution: f64,
    pub logodds_frac_bits: u32,
    pub tile_bits: u32,
    pub origin_cell: (i32, i32),
    pub width: usize,
    pub height: usize,
    pub model: crate::model::QuantModel,
    pub fusion: crate::model::Fusion,
    pub config_fingerprint: String,
    pub scans_inserted: u64,
    pub cell_updates: u64,
    pub beams: crate::quantize::BeamStats,
}
pub struct Classify {
    pub occupied_at_or_above: i32,
}
pub struct WrittenFiles {
    pub pgm: std::path::PathBuf,
    pub yaml: std::path::PathBuf,
}
pub fn write_map(
    _p: &std::path::Path,
    _r: &crate::map::Raster,
    _s: &MapState,
    _c: &Classify,
) -> crate::Result<WrittenFiles> {
    Err(crate::Error::Config("not yet".into()))
}
pub fn read_map(_p: &std::path::Path) -> crate::Result<(crate::map::Raster, MapState)> {
    Err(crate::Error::Config("not yet".into()))
}
