//! Which engine applies the updates: the rayon CPU path or the wgpu GPU path, chosen at
//! run time. Both produce the same bits; the choice is about speed only.

use crate::error::{Error, Result};

/// The backend a caller asks for.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum BackendChoice {
    /// The rayon CPU path.
    Cpu,
    /// A GPU adapter through wgpu; fails if none can be used.
    Gpu,
    /// A hardware GPU if there is one, else the CPU path.
    #[default]
    Auto,
}

impl std::str::FromStr for BackendChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            "auto" => Ok(BackendChoice::Auto),
            other => Err(Error::Config(format!(
                "unknown backend {other:?} (expected cpu, gpu or auto)"
            ))),
        }
    }
}

impl BackendChoice {
    /// The backend named by `CONEGRID_BACKEND`, if set.
    pub fn from_env() -> Result<Option<BackendChoice>> {
        match std::env::var("CONEGRID_BACKEND") {
            Ok(v) if !v.is_empty() => v
                .parse()
                .map(Some)
                .map_err(|e| Error::Config(format!("CONEGRID_BACKEND: {e}"))),
            _ => Ok(None),
        }
    }
}

/// Options for picking a GPU adapter.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct AdapterChoice {
    /// Use the first adapter whose name contains this (case-insensitive); else
    /// `WGPU_ADAPTER_NAME`.
    pub name: Option<String>,
}
