//! The library's error type. Every variant names what was wrong and where, so the binary
//! can print it as is.

use std::path::PathBuf;

/// Errors of the conegrid library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A sensor description file (TOML) could not be read or is invalid.
    #[error("{path}: {message}")]
    SensorFile { path: PathBuf, message: String },
    /// A log line could not be parsed; `line` is 1-based.
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// A log or map file is not usable as a whole (empty, a directory, no scans, ...).
    #[error("{path}: {message}")]
    Input { path: PathBuf, message: String },
    /// An operating-system error while reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A pose or beam lies outside the coordinate range the integer path supports (a
    /// data error: the scan is bad, not the configuration).
    #[error("{0}")]
    OutOfRange(String),
    /// A scan cannot be mapped: a non-finite pose, a beam count its sensor does not
    /// have, a sensor the robot lacks, no timestamp where decay needs one. A data error:
    /// the scans before it are in the map and the mapper can go on with the next.
    #[error("bad scan: {0}")]
    BadScan(String),
    /// A map state given to `--resume` does not match the current configuration.
    #[error("{path}: cannot resume: {message}")]
    Resume { path: PathBuf, message: String },
    /// The GPU backend could not be used; the variant says why.
    #[error("GPU backend: {0}")]
    Gpu(#[from] GpuError),
}

/// Why the GPU backend failed. Every variant but [`GpuError::NoAdapter`] names the
/// adapter (`name (backend, type)`) it happened on; `message` says what was being done.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GpuError {
    /// No adapter fits the request: none found, none matches the name asked for, or only
    /// software adapters where `auto` wants hardware. `message` lists what was found.
    #[error("{message}")]
    NoAdapter { message: String },
    /// The device was lost (driver reset, GPU removed, or the test hook's injected fault);
    /// nothing more can run on it.
    #[error("{adapter}: {message}")]
    DeviceLost { adapter: String, message: String },
    /// The device ran out of memory.
    #[error("{adapter}: {message}")]
    OutOfMemory { adapter: String, message: String },
    /// A batch the plan refuses (a scan larger than one batch or than the adapter's
    /// buffers), or one the shaders found outside its plan; nothing of it was applied.
    #[error("{adapter}: {message}")]
    Planning { adapter: String, message: String },
    /// A shader does not parse, lacks its entry point, or its pipeline is refused.
    #[error("{adapter}: {message}")]
    InvalidShader { adapter: String, message: String },
    /// The backend stopped after an earlier failure; every later call fails with this.
    #[error("{adapter}: the GPU backend stopped after an earlier failure ({earlier}); {}",
        if *host_is_current {
            "the host map holds every batch completed before it"
        } else {
            "the host map holds every tile as of its last write-back"
        })]
    Stopped {
        adapter: String,
        /// The failure that stopped it.
        earlier: String,
        /// Whether the host map held every completed batch when it stopped.
        host_is_current: bool,
    },
    /// Any other wgpu error (validation, a failed mapping or poll, the device refused).
    #[error("{adapter}: {message}")]
    Wgpu { adapter: String, message: String },
}

impl GpuError {
    /// The adapter the error happened on, where one was chosen.
    pub fn adapter(&self) -> Option<&str> {
        match self {
            GpuError::NoAdapter { .. } => None,
            GpuError::DeviceLost { adapter, .. }
            | GpuError::OutOfMemory { adapter, .. }
            | GpuError::Planning { adapter, .. }
            | GpuError::InvalidShader { adapter, .. }
            | GpuError::Stopped { adapter, .. }
            | GpuError::Wgpu { adapter, .. } => Some(adapter),
        }
    }

    fn message_mut(&mut self) -> &mut String {
        match self {
            GpuError::NoAdapter { message }
            | GpuError::DeviceLost { message, .. }
            | GpuError::OutOfMemory { message, .. }
            | GpuError::Planning { message, .. }
            | GpuError::InvalidShader { message, .. }
            | GpuError::Wgpu { message, .. } => message,
            GpuError::Stopped { earlier, .. } => earlier,
        }
    }

    /// The same error with `what` (what was being done) in front of its message.
    #[cfg_attr(not(feature = "gpu"), allow(dead_code))]
    pub(crate) fn doing(mut self, what: &str) -> GpuError {
        let m = self.message_mut();
        *m = format!("{what}: {m}");
        self
    }

    /// The same error with `consequence` after its message.
    pub(crate) fn followed_by(mut self, consequence: &str) -> GpuError {
        let m = self.message_mut();
        *m = format!("{m}; {consequence}");
        self
    }
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gpu_errors_name_the_adapter_and_keep_what_was_being_done() {
        let e = GpuError::OutOfMemory {
            adapter: "Card (Vulkan, DiscreteGpu)".into(),
            message: "out of GPU memory".into(),
        }
        .doing("allocating conegrid.work")
        .followed_by("nothing was applied");
        assert_eq!(e.adapter(), Some("Card (Vulkan, DiscreteGpu)"));
        assert_eq!(
            Error::Gpu(e).to_string(),
            "GPU backend: Card (Vulkan, DiscreteGpu): allocating conegrid.work: out of GPU memory; nothing was applied"
        );
        let none = GpuError::NoAdapter {
            message: "no GPU adapter found".into(),
        };
        assert_eq!(none.adapter(), None);
        let stopped = GpuError::Stopped {
            adapter: "Card".into(),
            earlier: "Card: device lost".into(),
            host_is_current: true,
        };
        assert!(
            stopped
                .to_string()
                .ends_with("the host map holds every batch completed before it"),
            "{stopped}"
        );
    }
}
