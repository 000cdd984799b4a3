//! The WGSL stages without a GPU: every `shaders/*.wgsl` stage (with `common.wgsl`
//! prepended) parses and validates with naga using no optional capability, the structs
//! shared with Rust have the same size and field offsets on both sides, the constants
//! agree with the Rust ones, and no float appears anywhere.

use conegrid::gpu::layout::ScanParams;
use conegrid::gpu::shaders::{self, STAGES};
use conegrid::quantize::QuantBeam;
use naga::valid::{Capabilities, ValidationFlags, Validator};
use std::collections::BTreeSet;
use std::mem::{offset_of, size_of};
use std::path::Path;

fn shader_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders")
}

/// Every stage file on disk, composed the way the crate composes it.
fn stage_sources() -> Vec<(String, String)> {
    let common = std::fs::read_to_string(shader_dir().join("common.wgsl")).unwrap();
    let mut out = Vec::new();
    for e in std::fs::read_dir(shader_dir()).unwrap() {
        let path = e.unwrap().path();
        let name = path.file_stem().unwrap().to_str().unwrap().to_string();
        if path.extension().and_then(|x| x.to_str()) != Some("wgsl") || name == "common" {
            continue;
        }
        let own = std::fs::read_to_string(&path).unwrap();
        let full = format!("{common}\n{own}");
        out.push((name, full));
    }
    out.sort();
    out
}

fn parse(name: &str, src: &str) -> naga::Module {
    naga::front::wgsl::parse_str(src).unwrap_or_else(|e| {
        panic!(
            "shaders/{name}.wgsl does not parse:\n{}",
            e.emit_to_string(src)
        )
    })
}

#[test]
fn every_stage_validates_without_optional_capabilities() {
    let stages = stage_sources();
    assert!(!stages.is_empty());
    for (name, src) in &stages {
        let module = parse(name, src);
        for caps in [Capabilities::default(), Capabilities::empty()] {
            Validator::new(ValidationFlags::all(), caps)
                .validate(&module)
                .unwrap_or_else(|e| {
                    panic!(
                        "shaders/{name}.wgsl does not validate:\n{}",
                        e.emit_to_string(src)
                    )
                });
        }
        let ep: Vec<_> = module.entry_points.iter().map(|e| &e.name).collect();
        assert_eq!(ep, ["main"], "shaders/{name}.wgsl entry points");
        assert_eq!(module.entry_points[0].stage, naga::ShaderStage::Compute);
    }
}

#[test]
fn embedded_stages_are_the_files_on_disk() {
    let disk = stage_sources();
    let names: BTreeSet<_> = disk.iter().map(|(n, _)| n.as_str()).collect();
    let embedded: BTreeSet<_> = STAGES.iter().map(|s| s.name).collect();
    assert_eq!(names, embedded, "every shaders/*.wgsl stage is embedded");
    for s in STAGES {
        let (_, src) = disk.iter().find(|(n, _)| n == s.name).unwrap();
        assert_eq!(&s.full_source(), src, "shaders/{}.wgsl", s.name);
        assert_eq!(s.label, format!("conegrid.{}", s.name));
        // The CPU twin exists under the same name.
        let twin = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("src/cpu/{}.rs", s.name));
        assert!(twin.is_file(), "{} has no CPU twin", s.name);
    }
}

#[test]
fn workgroup_sizes_come_from_the_modules_and_fit_default_limits() {
    let defaults = wgpu::Limits::downlevel_defaults();
    for s in STAGES {
        let module = s.parse().unwrap();
        let size = shaders::workgroup_size(&module, shaders::ENTRY_POINT).unwrap();
        let n = shaders::workgroup_invocations(&module, shaders::ENTRY_POINT).unwrap();
        assert_eq!(n, size[0] * size[1] * size[2]);
        assert!(n >= 1 && n <= defaults.max_compute_invocations_per_workgroup);
        assert!(size[0] <= defaults.max_compute_workgroup_size_x);
    }
}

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
    let module = shaders::MARK.parse().unwrap();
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
    assert!(size_of::<ScanParams>() as u64 <= conegrid::gpu::layout::PARAMS_STRIDE);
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
            loop_probe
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
    use conegrid::fixed::*;
    use conegrid::gpu::layout as l;
    let module = shaders::MARK.parse().unwrap();
    let atan: Vec<i64> = CORDIC_ATAN.iter().map(|&v| v as i64).collect();
    assert_eq!(constant(&module, "CORDIC_ATAN"), atan);
    let expect: &[(&str, i64)] = &[
        ("SUBCELL_BITS", SUBCELL_BITS as i64),
        ("SUBCELL_ONE", SUBCELL_ONE as i64),
        ("WEIGHT_ONE", WEIGHT_ONE as i64),
        ("CORDIC_ITERATIONS", CORDIC_ITERATIONS as i64),
        ("CORDIC_PRESHIFT", CORDIC_PRESHIFT as i64),
        ("TILE_BITS", conegrid::map::TILE_BITS as i64),
        ("TILE_SIDE", conegrid::map::TILE_SIDE as i64),
        ("TILE_CELLS", conegrid::map::TILE_CELLS as i64),
        ("BEAM_HIT", conegrid::quantize::BEAM_HIT as i64),
        ("BEAM_CONE", conegrid::quantize::BEAM_CONE as i64),
        ("WEIGHT_BINS", conegrid::sensor::WEIGHT_BINS as i64),
        ("OCCUPIED_BASE", conegrid::fusion::OCCUPIED_BASE as i64),
        ("UNKNOWN", UNKNOWN as i64),
        ("FUSION_MAX", l::FUSION_MAX as i64),
        ("FUSION_SUM", l::FUSION_SUM as i64),
        ("ERROR_OUTSIDE_WORK", l::ERROR_OUTSIDE_WORK as i64),
        ("ERROR_LIST_FULL", l::ERROR_LIST_FULL as i64),
        ("ERROR_LOOP_LIMIT", l::ERROR_LOOP_LIMIT as i64),
        ("CONE_SEGMENT", l::CONE_SEGMENT as i64),
    ];
    for &(name, v) in expect {
        assert_eq!(constant(&module, name), vec![v], "{name}");
    }
}

fn is_float(s: naga::Scalar) -> bool {
    matches!(
        s.kind,
        naga::ScalarKind::Float | naga::ScalarKind::AbstractFloat
    )
}

#[test]
fn no_float_anywhere() {
    for (name, src) in stage_sources() {
        let module = parse(&name, &src);
        for (_, ty) in module.types.iter() {
            let float = match ty.inner {
                naga::TypeInner::Scalar(s)
                | naga::TypeInner::Vector { scalar: s, .. }
                | naga::TypeInner::Atomic(s) => is_float(s),
                naga::TypeInner::Matrix { .. } => true,
                _ => false,
            };
            assert!(!float, "shaders/{name}.wgsl uses a float type {:?}", ty);
        }
        let functions = module
            .functions
            .iter()
            .map(|(_, f)| f)
            .chain(module.entry_points.iter().map(|e| &e.function));
        let float_lit = |e: &naga::Expression| {
            matches!(
                e,
                naga::Expression::Literal(
                    naga::Literal::F16(_)
                        | naga::Literal::F32(_)
                        | naga::Literal::F64(_)
                        | naga::Literal::AbstractFloat(_)
                )
            )
        };
        for f in functions {
            for (_, e) in f.expressions.iter() {
                assert!(!float_lit(e), "shaders/{name}.wgsl has a float literal");
            }
        }
        for (_, e) in module.global_expressions.iter() {
            assert!(!float_lit(e), "shaders/{name}.wgsl has a float constant");
        }
    }
}
