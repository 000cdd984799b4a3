//! Library errors as Python exceptions: the kind picks the exception class Python code
//! expects to catch, the message is the library's own, unchanged.

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::PyErr;

/// The exception for a library error: `OSError` for a file that cannot be read or
/// written, `RuntimeError` for the GPU (no adapter, a lost device), `ValueError` for
/// everything the caller gave (configuration, scans, logs, maps to resume).
pub fn to_py(e: conegrid::Error) -> PyErr {
    let text = e.to_string();
    match e {
        conegrid::Error::Io { .. } => PyOSError::new_err(text),
        conegrid::Error::Gpu(_) => PyRuntimeError::new_err(text),
        _ => PyValueError::new_err(text),
    }
}

/// `ValueError` with `text`: for an argument the binding checks itself.
pub fn value_error(text: impl Into<String>) -> PyErr {
    PyValueError::new_err(text.into())
}
