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
    /// The GPU backend could not be used.
    #[error("GPU backend: {0}")]
    Gpu(String),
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
