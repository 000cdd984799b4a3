//! Structs and constants shared with the WGSL shaders, in their exact memory layout.
//!
//! `tests/gpu_shaders.rs` checks every size and field offset here against naga's layout of
//! the WGSL structs, as it does for [`crate::quantize::QuantBeam`] and `Beam`.

use bytemuck::{Pod, Zeroable};

/// Per-scan parameters, the WGSL `ScanParams` of `shaders/common.wgsl`. One copy per
/// scan of a batch lives in a uniform buffer at a [`PARAMS_STRIDE`]-aligned offset and is
/// bound with a dynamic offset, so one submission can dispatch every scan.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct ScanParams {
    /// The scan's mark work items are `items[item_offset .. item_offset + item_count]`.
    pub item_offset: u32,
    pub item_count: u32,
    /// Index of the scan in the batch; its cell counter is `counters[1 + scan]`.
    pub scan: u32,
    /// [`FUSION_MAX`] or [`FUSION_SUM`].
    pub fusion: u32,
    /// The tile lookup table covers tiles `[lut_x0, lut_x0 + lut_w) × [lut_y0, lut_y0 + lut_h)`.
    pub lut_x0: i32,
    pub lut_y0: i32,
    pub lut_w: i32,
    pub lut_h: i32,
    /// Where the lookup table starts in the tables buffer.
    pub lut_offset: u32,
    /// Neighbour-spread radius in cells (0: none).
    pub spread_radius: i32,
    /// Where the spread table starts in the tables buffer (the cone weights start at 0).
    pub spread_offset: u32,
    /// Capacity of the touched-cell list, in cells.
    pub list_capacity: u32,
    /// [`crate::model::QuantModel`] `prior`, `clamp_min`, `clamp_max`.
    pub prior: i32,
    pub clamp_min: i32,
    pub clamp_max: i32,
    /// Always [`LOOP_PROBE`].
    pub loop_probe: u32,
}

/// Trip count of the shader's loop-budget probe (a runtime value so that it cannot be
/// folded away).
pub const LOOP_PROBE: u32 = 2;

/// Columns of a cone's bounding-box row that one mark invocation takes. Keeps every
/// invocation short: llvmpipe stops an invocation after 65535 loop iterations (a cell
/// costs about 22 with the CORDIC, an occupied cell with spread radius 8 about 300 more).
pub const CONE_SEGMENT: i32 = 64;

/// A mark work item: `[beam index in the batch, part]` where `part` is 0 for a ray and
/// `row << 16 | segment` for a cone.
pub type MarkItem = [u32; 2];

/// Byte distance between the [`ScanParams`] of consecutive scans: WebGPU's default (and
/// largest allowed) `min_uniform_buffer_offset_alignment`.
pub const PARAMS_STRIDE: u64 = 256;

/// `ScanParams::fusion` for [`crate::model::Fusion::Max`].
pub const FUSION_MAX: u32 = 0;
/// `ScanParams::fusion` for [`crate::model::Fusion::Sum`].
pub const FUSION_SUM: u32 = 1;

/// Error bit in `counters[0]`: a beam reached a cell outside the batch's work tiles.
pub const ERROR_OUTSIDE_WORK: u32 = 1;
/// Error bit in `counters[0]`: a scan marked more cells than its touched list holds.
pub const ERROR_LIST_FULL: u32 = 2;
/// Error bit in `counters[0]`: an invocation ran out of the driver's loop budget.
pub const ERROR_LOOP_LIMIT: u32 = 4;
