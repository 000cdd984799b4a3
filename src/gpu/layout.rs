//! Structs and constants shared with the WGSL shaders, in their exact memory layout.
//!
//! The tests below check every size and field offset here against naga's layout of the
//! WGSL structs, as they do for [`crate::quantize::QuantBeam`] and `Beam`, and every
//! constant against its WGSL twin.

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
    /// [`FUSION_MAX`], [`FUSION_SUM`] or [`FUSION_CARVE`].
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
    /// [`crate::fuzzy::FuzzyQuant`] `empty` and `occupied` (0 under the Bayes filter).
    pub fuzzy_empty: i32,
    pub fuzzy_occupied: i32,
    /// Padding to 16 bytes; always zero.
    pub pad0: u32,
    pub pad1: u32,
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
/// `ScanParams::fusion` for [`crate::model::Fusion::Carve`].
pub const FUSION_CARVE: u32 = 2;
/// `ScanParams::fusion` for [`crate::model::Fusion::Fuzzy`].
pub const FUSION_FUZZY: u32 = 3;

/// The shaders' code for `fusion` (`ScanParams::fusion`, the fuse stage's `FUSE_FUSION`).
pub fn fusion_code(fusion: crate::model::Fusion) -> u32 {
    use crate::model::Fusion;
    match fusion {
        Fusion::Max => FUSION_MAX,
        Fusion::Sum => FUSION_SUM,
        Fusion::Carve => FUSION_CARVE,
        Fusion::Fuzzy(_) => FUSION_FUZZY,
    }
}

/// Error bit in `counters[0]`: a beam reached a cell outside the batch's work tiles.
pub const ERROR_OUTSIDE_WORK: u32 = 1;
/// Error bit in `counters[0]`: a scan marked more cells than its touched list holds.
pub const ERROR_LIST_FULL: u32 = 2;
/// Error bit in `counters[0]`: an invocation ran out of the driver's loop budget.
pub const ERROR_LOOP_LIMIT: u32 = 4;

#[cfg(test)]
mod tests {
    //! Every size and field offset here, and every shared constant, against naga's
    //! reading of the WGSL.

    use super::*;
    use crate::quantize::QuantBeam;
    use std::mem::{offset_of, size_of};

    /// `(offset, size)` of every member of the WGSL struct `name`, and its size.
    fn wgsl_struct(module: &naga::Module, name: &str) -> (u32, Vec<(String, u32)>) {
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let (handle, ty) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no struct {name}"));
        let naga::TypeInner::Struct { members, span } = &ty.inner else {
            panic!("{name} is not a struct")
        };
        assert_eq!(layouter[handle].size, *span);
        (
            *span,
            members
                .iter()
                .map(|m| (m.name.clone().unwrap(), m.offset))
                .collect(),
        )
    }

    macro_rules! rust_fields {
        ($t:ty, $($f:ident),* $(,)?) => {
            vec![$((stringify!($f).to_string(), offset_of!($t, $f) as u32)),*]
        };
    }

    #[test]
    fn shared_structs_have_the_rust_layout() {
        let module = crate::gpu::shaders::MARK.parse().unwrap();
        let (size, fields) = wgsl_struct(&module, "Beam");
        assert_eq!(size as usize, size_of::<QuantBeam>());
        assert_eq!(
            fields,
            rust_fields!(
                QuantBeam, origin_x, origin_y, end_x, end_y, flags, axis, half_width, bin_width,
                weights, free_limit, occ_limit, hit, miss, min_x, min_y, max_x, max_y, _pad
            )
        );
        let (size, fields) = wgsl_struct(&module, "ScanParams");
        assert_eq!(size as usize, size_of::<ScanParams>());
        assert!(size_of::<ScanParams>() as u64 <= PARAMS_STRIDE);
        assert_eq!(
            fields,
            rust_fields!(
                ScanParams,
                item_offset,
                item_count,
                scan,
                fusion,
                lut_x0,
                lut_y0,
                lut_w,
                lut_h,
                lut_offset,
                spread_radius,
                spread_offset,
                list_capacity,
                prior,
                clamp_min,
                clamp_max,
                loop_probe,
                fuzzy_empty,
                fuzzy_occupied,
                pad0,
                pad1
            )
        );
    }

    /// The value of a module-scope constant: a scalar, or the elements of an array.
    fn constant(module: &naga::Module, name: &str) -> Vec<i64> {
        let c = module
            .constants
            .iter()
            .find(|(_, c)| c.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no constant {name}"))
            .1;
        let scalar = |h: naga::Handle<naga::Expression>| match module.global_expressions[h] {
            naga::Expression::Literal(naga::Literal::U32(v)) => v as i64,
            naga::Expression::Literal(naga::Literal::I32(v)) => v as i64,
            ref other => panic!("{name}: not an integer literal: {other:?}"),
        };
        match &module.global_expressions[c.init] {
            naga::Expression::Compose { components, .. } => {
                components.iter().map(|&h| scalar(h)).collect()
            }
            _ => vec![scalar(c.init)],
        }
    }

    #[test]
    fn constants_agree_with_the_rust_side() {
        use crate::fixed::*;
        let module = crate::gpu::shaders::MARK.parse().unwrap();
        let atan: Vec<i64> = CORDIC_ATAN.iter().map(|&v| v as i64).collect();
        assert_eq!(constant(&module, "CORDIC_ATAN"), atan);
        let expect: &[(&str, i64)] = &[
            ("SUBCELL_BITS", SUBCELL_BITS as i64),
            ("SUBCELL_ONE", SUBCELL_ONE as i64),
            ("WEIGHT_ONE", WEIGHT_ONE as i64),
            ("CORDIC_ITERATIONS", CORDIC_ITERATIONS as i64),
            ("CORDIC_PRESHIFT", CORDIC_PRESHIFT as i64),
            ("TILE_BITS", crate::map::TILE_BITS as i64),
            ("TILE_SIDE", crate::map::TILE_SIDE as i64),
            ("TILE_CELLS", crate::map::TILE_CELLS as i64),
            ("BEAM_HIT", crate::quantize::BEAM_HIT as i64),
            ("BEAM_CONE", crate::quantize::BEAM_CONE as i64),
            ("WEIGHT_BINS", crate::sensor::WEIGHT_BINS as i64),
            ("OCCUPIED_BASE", crate::fusion::OCCUPIED_BASE as i64),
            ("UNKNOWN", UNKNOWN as i64),
            ("FUSION_MAX", FUSION_MAX as i64),
            ("FUSION_SUM", FUSION_SUM as i64),
            ("FUSION_CARVE", FUSION_CARVE as i64),
            ("FUSION_FUZZY", FUSION_FUZZY as i64),
            ("FUZZY_LEVELS", crate::fuzzy::LEVELS as i64),
            ("FUZZY_OCCUPIED_SHIFT", crate::fuzzy::OCCUPIED_SHIFT as i64),
            ("FUZZY_SET_MASK", crate::fuzzy::SET_MASK as i64),
            ("FUZZY_MARKED", crate::fuzzy::MARKED as i64),
            ("MEMBERSHIP_BITS", crate::fuzzy::MEMBERSHIP_BITS as i64),
            ("ERROR_OUTSIDE_WORK", ERROR_OUTSIDE_WORK as i64),
            ("ERROR_LIST_FULL", ERROR_LIST_FULL as i64),
            ("ERROR_LOOP_LIMIT", ERROR_LOOP_LIMIT as i64),
            ("CONE_SEGMENT", CONE_SEGMENT as i64),
        ];
        for &(name, v) in expect {
            assert_eq!(constant(&module, name), vec![v], "{name}");
        }
    }
}
