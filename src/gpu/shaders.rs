//! The WGSL sources of the compute stages, embedded at build time, and what Rust needs to
//! know about them.
//!
//! WGSL has no `#include`, so every stage is compiled as `shaders/common.wgsl` followed
//! by the stage's own file ([`compose`]); `tests/gpu_shaders.rs` validates exactly these
//! strings with naga. Workgroup sizes are read from the parsed module ([`workgroup_size`]),
//! never repeated here.

use crate::error::{Error, Result};

/// `shaders/common.wgsl`: the `Beam` and `ScanParams` structs, constants, `cordic`, `weigh`.
pub const COMMON: &str = include_str!("../../shaders/common.wgsl");

/// One compute stage: a WGSL file with an entry point `main`, and its pipeline label.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stage {
    /// File name under `shaders/` (without `.wgsl`), also the CPU twin's module name.
    pub name: &'static str,
    /// Pipeline label, `conegrid.<name>`.
    pub label: &'static str,
    /// The stage's own source (without [`COMMON`]).
    pub source: &'static str,
}

/// Marks every cell each beam of a scan reaches; twin of [`crate::cpu::mark`].
pub const MARK: Stage = Stage {
    name: "mark",
    label: "conegrid.mark",
    source: include_str!("../../shaders/mark.wgsl"),
};

/// Applies one fused update to every cell a scan marked; twin of [`crate::cpu::apply`].
pub const APPLY: Stage = Stage {
    name: "apply",
    label: "conegrid.apply",
    source: include_str!("../../shaders/apply.wgsl"),
};

/// Every stage, in dispatch order.
pub const STAGES: [Stage; 2] = [MARK, APPLY];

/// The entry point of every stage.
pub const ENTRY_POINT: &str = "main";

/// The full source of a stage: [`COMMON`] followed by the stage's own code.
pub fn compose(stage_source: &str) -> String {
    let mut s = String::with_capacity(COMMON.len() + stage_source.len() + 1);
    s.push_str(COMMON);
    s.push('\n');
    s.push_str(stage_source);
    s
}

impl Stage {
    /// [`compose`]d source of this stage.
    pub fn full_source(&self) -> String {
        compose(self.source)
    }

    /// The stage parsed by naga (no validation).
    pub fn parse(&self) -> Result<naga::Module> {
        let src = self.full_source();
        naga::front::wgsl::parse_str(&src).map_err(|e| {
            Error::Gpu(format!(
                "shaders/{}.wgsl (with common.wgsl prepended) does not parse: {}",
                self.name,
                e.emit_to_string(&src)
            ))
        })
    }
}

/// The workgroup size of entry point `entry` of a parsed module.
pub fn workgroup_size(module: &naga::Module, entry: &str) -> Option<[u32; 3]> {
    module
        .entry_points
        .iter()
        .find(|e| e.name == entry)
        .map(|e| e.workgroup_size)
}

/// Invocations per workgroup of `entry` (product of the three sizes).
pub fn workgroup_invocations(module: &naga::Module, entry: &str) -> Option<u32> {
    workgroup_size(module, entry).map(|s| s[0] * s[1] * s[2])
}
