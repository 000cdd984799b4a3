//! The one check every GPU test makes before it uses the GPU (included by the GPU test
//! files with `#[path = "support/gpu.rs"] mod gpu_support;`, and by the crate's own GPU
//! unit tests in `src/gpu/tests.rs`, where `conegrid` names the crate itself).
//!
//! GPU tests never pass silently: without an adapter they print `skipped: no GPU adapter
//! (reason)` and return; with `CONEGRID_REQUIRE_GPU=1` a missing adapter fails them.

#![allow(dead_code)]

#[cfg(feature = "gpu")]
use std::sync::OnceLock;

/// Built without the wgpu backend: no GPU test can run.
#[cfg(not(feature = "gpu"))]
fn probe() -> &'static Result<String, String> {
    static NONE: Result<String, String> = Err(String::new());
    &NONE
}

/// Whether a GPU adapter is there (matching `WGPU_ADAPTER_NAME` if set), or why not.
#[cfg(feature = "gpu")]
fn probe() -> &'static Result<String, String> {
    static PROBE: OnceLock<Result<String, String>> = OnceLock::new();
    PROBE.get_or_init(|| {
        let adapters = conegrid::gpu::list_adapters();
        if adapters.is_empty() {
            return Err(match std::env::var("WGPU_BACKEND") {
                Ok(b) => format!("wgpu finds no adapter for WGPU_BACKEND={b}"),
                Err(_) => "wgpu finds no adapter".into(),
            });
        }
        match std::env::var("WGPU_ADAPTER_NAME") {
            Ok(want) if !want.is_empty() => {
                let w = want.to_lowercase();
                adapters
                    .iter()
                    .find(|a| a.name.to_lowercase().contains(&w))
                    .map(|a| a.name.clone())
                    .ok_or_else(|| {
                        format!(
                            "no adapter matches WGPU_ADAPTER_NAME={want}; found {}",
                            adapters
                                .iter()
                                .map(|a| a.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        )
                    })
            }
            _ => Ok(adapters[0].name.clone()),
        }
    })
}

/// `true` if the test may use the GPU. Otherwise prints why it is skipped and returns
/// `false`, or panics when `CONEGRID_REQUIRE_GPU=1`.
pub fn gpu_or_skip(test: &str) -> bool {
    match probe() {
        Ok(_) => true,
        Err(reason) => {
            let reason: &str = if reason.is_empty() {
                "conegrid was built without the gpu feature"
            } else {
                reason
            };
            if std::env::var("CONEGRID_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("{test}: no GPU adapter ({reason}) and CONEGRID_REQUIRE_GPU=1");
            }
            println!("{test}: skipped: no GPU adapter ({reason})");
            false
        }
    }
}
