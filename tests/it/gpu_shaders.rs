//! The WGSL stages without a GPU: every `shaders/*.wgsl` stage (with `common.wgsl`
//! prepended) parses and validates with naga using no optional capability, and no float
//! appears anywhere. That the crate embeds exactly these files, and that the structs and
//! constants shared with Rust agree with them, are unit tests in `src/gpu/shaders.rs` and
//! `src/gpu/layout.rs`.

#![cfg(feature = "gpu")]

use naga::valid::{Capabilities, ValidationFlags, Validator};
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
