//! The WGSL sources of the compute stages, embedded at build time, and what Rust needs to
//! know about them.
//!
//! WGSL has no `#include`, so every stage is compiled as `shaders/common.wgsl` followed
//! by the stage's own file ([`compose`]); the tests below check that these are the
//! files on disk, and `tests/it/gpu_shaders.rs` validates those files with naga. Workgroup
//! sizes are read from the parsed module ([`workgroup_size`]), never repeated here.

/// `shaders/common.wgsl`: the `Beam` struct, constants, `cordic`, `weigh`, the fusion
/// keys and the fuzzy update.
pub(crate) const COMMON: &str = include_str!("../../shaders/common.wgsl");

/// One compute stage: a WGSL file with an entry point `main`, and its pipeline label.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Stage {
    /// File name under `shaders/` (without `.wgsl`), also the CPU twin's module name.
    pub name: &'static str,
    /// Pipeline label, `conegrid.<name>`.
    pub label: &'static str,
    /// The stage's own source (without [`COMMON`]).
    pub source: &'static str,
}

/// Scores candidate poses of a scan against a lookup grid; twin of [`crate::cpu::score`].
pub(crate) const SCORE: Stage = Stage {
    name: "score",
    label: "conegrid.score",
    source: include_str!("../../shaders/score.wgsl"),
};

/// The mapping stage, the binned pipeline's one: every scan of a submission, block by
/// block, under every fusion rule and the fuzzy filter; twin of [`crate::cpu::fuse`]
/// (`src/gpu/binned.rs` plans its work items).
pub(crate) const FUSE: Stage = Stage {
    name: "fuse",
    label: "conegrid.fuse",
    source: include_str!("../../shaders/fuse.wgsl"),
};

/// Every stage: mapping's, then scan matching's.
#[cfg(test)]
pub(crate) const STAGES: [Stage; 2] = [FUSE, SCORE];

/// The entry point of every stage.
pub(crate) const ENTRY_POINT: &str = "main";

/// The full source of a stage: [`COMMON`] followed by the stage's own code.
pub(crate) fn compose(stage_source: &str) -> String {
    let mut s = String::with_capacity(COMMON.len() + stage_source.len() + 1);
    s.push_str(COMMON);
    s.push('\n');
    s.push_str(stage_source);
    s
}

impl Stage {
    /// [`compose`]d source of this stage.
    pub(crate) fn full_source(&self) -> String {
        compose(self.source)
    }

    /// The stage parsed by naga (no validation); an error says where the source is wrong.
    pub(crate) fn parse(&self) -> Result<naga::Module, String> {
        let src = self.full_source();
        naga::front::wgsl::parse_str(&src).map_err(|e| {
            format!(
                "shaders/{}.wgsl (with common.wgsl prepended) does not parse: {}",
                self.name,
                e.emit_to_string(&src)
            )
        })
    }
}

/// The workgroup size of entry point `entry` of a parsed module.
pub(crate) fn workgroup_size(module: &naga::Module, entry: &str) -> Option<[u32; 3]> {
    module
        .entry_points
        .iter()
        .find(|e| e.name == entry)
        .map(|e| e.workgroup_size)
}

/// Invocations per workgroup of `entry` (product of the three sizes).
pub(crate) fn workgroup_invocations(module: &naga::Module, entry: &str) -> Option<u32> {
    workgroup_size(module, entry).map(|s| s[0] * s[1] * s[2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;
    use std::path::{Path, PathBuf};

    fn shader_file(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("shaders")
            .join(format!("{name}.wgsl"))
    }

    #[test]
    fn embedded_stages_are_the_files_on_disk() {
        let dir = shader_file("common").parent().unwrap().to_path_buf();
        let on_disk: BTreeSet<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().and_then(|x| x.to_str()) == Some("wgsl"))
            .map(|p| p.file_stem().unwrap().to_str().unwrap().to_string())
            .filter(|n| n != "common")
            .collect();
        let embedded: BTreeSet<String> = STAGES.iter().map(|s| s.name.to_string()).collect();
        assert_eq!(on_disk, embedded, "every shaders/*.wgsl stage is embedded");
        let read = |name: &str| std::fs::read_to_string(shader_file(name)).unwrap();
        assert_eq!(COMMON, read("common"));
        for s in STAGES {
            assert_eq!(s.source, read(s.name), "shaders/{}.wgsl", s.name);
            assert_eq!(s.full_source(), format!("{COMMON}\n{}", s.source));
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
            let size = workgroup_size(&module, ENTRY_POINT).unwrap();
            let n = workgroup_invocations(&module, ENTRY_POINT).unwrap();
            assert_eq!(n, size[0] * size[1] * size[2]);
            assert!(n >= 1 && n <= defaults.max_compute_invocations_per_workgroup);
            assert!(size[0] <= defaults.max_compute_workgroup_size_x);
        }
    }
}
