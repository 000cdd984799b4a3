//! Constants shared with the WGSL shaders. The tests below check every size and field
//! offset of the structs shared with `shaders/fuse.wgsl` ([`crate::quantize::QuantBeam`]
//! and `Beam`, [`super::binned::Block`], [`super::binned::FuseParams`]) against naga's
//! layout of the WGSL structs, and every constant against its WGSL twin.

/// Trip count of the shader's loop-budget probe (a runtime value so that it cannot be
/// folded away).
pub const LOOP_PROBE: u32 = 2;

/// Byte distance between the parameters of consecutive dispatches bound at a dynamic
/// offset (the fuse stage's parts, scan matching's rounds): WebGPU's default (and largest
/// allowed) `min_uniform_buffer_offset_alignment`.
pub const PARAMS_STRIDE: u64 = 256;

/// `FUSE_FUSION` for [`crate::model::Fusion::Max`].
pub const FUSION_MAX: u32 = 0;
/// `FUSE_FUSION` for [`crate::model::Fusion::Sum`].
pub const FUSION_SUM: u32 = 1;
/// `FUSE_FUSION` for [`crate::model::Fusion::Carve`].
pub const FUSION_CARVE: u32 = 2;
/// `FUSE_FUSION` for [`crate::model::Fusion::Fuzzy`].
pub const FUSION_FUZZY: u32 = 3;

/// The shader's code for `fusion` (the fuse stage's `FUSE_FUSION`).
pub fn fusion_code(fusion: crate::model::Fusion) -> u32 {
    use crate::model::Fusion;
    match fusion {
        Fusion::Max => FUSION_MAX,
        Fusion::Sum => FUSION_SUM,
        Fusion::Carve => FUSION_CARVE,
        Fusion::Fuzzy(_) => FUSION_FUZZY,
    }
}

/// Error bit in `counters[0]`: a run of a ray left the block it was binned to.
pub const ERROR_OUTSIDE_WORK: u32 = 1;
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
    fn the_distance_parameters_have_the_rust_layout() {
        use crate::distance::gpu::DistanceParams;
        let module = crate::gpu::shaders::DISTANCE_ROWS.parse().unwrap();
        let (size, fields) = wgsl_struct(&module, "DistanceParams");
        assert_eq!(size as usize, size_of::<DistanceParams>());
        assert_eq!(
            fields,
            rust_fields!(
                DistanceParams,
                width,
                height,
                cap,
                invert,
                signed_pass,
                probe,
                pad1,
                pad2
            )
        );
    }

    #[test]
    fn shared_structs_have_the_rust_layout() {
        use crate::gpu::binned::{Block, FuseParams};
        let module = crate::gpu::shaders::FUSE.parse().unwrap();
        let (size, fields) = wgsl_struct(&module, "Beam");
        assert_eq!(size as usize, size_of::<QuantBeam>());
        assert_eq!(
            fields,
            rust_fields!(
                QuantBeam, origin_x, origin_y, end_x, end_y, flags, axis, half_width, bin_width,
                weights, free_limit, occ_limit, hit, miss, min_x, min_y, max_x, max_y, _pad
            )
        );
        let (size, fields) = wgsl_struct(&module, "Block");
        assert_eq!(size as usize, size_of::<Block>());
        assert_eq!(
            fields,
            rust_fields!(
                Block, work_tile, in_tile, origin_x, origin_y, item_start, item_count, carry
            )
        );
        let (size, fields) = wgsl_struct(&module, "FuseParams");
        assert_eq!(size as usize, size_of::<FuseParams>());
        assert!(size as u64 <= PARAMS_STRIDE);
        assert_eq!(
            fields,
            rust_fields!(
                FuseParams,
                block_count,
                spread_radius,
                spread_offset,
                prior,
                clamp_min,
                clamp_max,
                loop_probe,
                fuzzy_empty,
                fuzzy_occupied,
                block_base,
                _pad1,
                _pad2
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
        let module = crate::gpu::shaders::FUSE.parse().unwrap();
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
            ("ERROR_LOOP_LIMIT", ERROR_LOOP_LIMIT as i64),
        ];
        for &(name, v) in expect {
            assert_eq!(constant(&module, name), vec![v], "{name}");
        }
    }
}
