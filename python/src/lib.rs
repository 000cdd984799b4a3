//! `conegrid` for Python: the mapper built from keyword arguments, scans and clouds given
//! as numpy arrays, the map handed back as numpy arrays, and maps saved by the same
//! library code the command line uses (`conegrid::mapfile::write_map`).
//!
//! This crate is a thin shell: every check that decides a cell is the library's, and
//! library errors become Python exceptions carrying the library's message
//! ([`errors`]). Arguments are checked here only where Python's types leave room the
//! Rust types do not (dtype, shape, NaN), so that the exception names the argument. The
//! GIL is released while the mapper works, so other Python threads run meanwhile.

mod args;
mod errors;
mod mapper;

use pyo3::prelude::*;

/// The extension module `conegrid` (pyproject.toml's `module-name`).
#[pymodule]
#[pyo3(name = "conegrid")]
fn conegrid_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("TILE_SIZE", 1usize << conegrid::map::TILE_BITS)?;
    m.add("UNKNOWN", conegrid::fixed::UNKNOWN)?;
    m.add("LOGODDS_FRAC_BITS", conegrid::fixed::LOGODDS_FRAC_BITS)?;
    m.add_class::<mapper::Mapper>()?;
    m.add_class::<mapper::Bag>()?;
    m.add_function(wrap_pyfunction!(mapper::read_log, m)?)?;
    m.add_function(wrap_pyfunction!(mapper::read_bag, m)?)?;
    m.add_function(wrap_pyfunction!(mapper::time_stream, m)?)?;
    Ok(())
}
