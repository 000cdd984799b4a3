//! Python arguments checked into the library's types. numpy arrays are borrowed, not
//! copied, where their dtype and layout already fit; a wrong dtype or shape is a
//! `TypeError` / `ValueError` that names the argument and says what it got, instead of
//! pyo3's generic conversion error.

use crate::errors::value_error;
use numpy::{PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

/// What an array argument is, in words: `float64 array of shape (3, 4)`, or the Python
/// type for a non-array.
fn describe(value: &Bound<'_, PyAny>) -> String {
    let dtype = value.getattr("dtype").and_then(|d| d.str());
    let shape = value.getattr("shape").and_then(|s| s.str());
    match (dtype, shape) {
        (Ok(d), Ok(s)) => format!("a {d} array of shape {s}"),
        _ => match value.get_type().name() {
            Ok(name) => format!("a {name}"),
            Err(_) => "another type".to_string(),
        },
    }
}

/// `value` as a 1-D `float32` numpy array.
pub fn float32_vector<'py>(
    value: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<PyReadonlyArray1<'py, f32>> {
    value.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "{name} must be a 1-D numpy float32 array, got {} (convert with numpy.asarray({name}, dtype=numpy.float32))",
            describe(value)
        ))
    })
}

/// `value` as an N×`columns` numpy array of `T` (`dtype` in words).
pub fn matrix<'py, T: numpy::Element>(
    value: &Bound<'py, PyAny>,
    name: &str,
    dtype: &str,
    columns: Option<usize>,
) -> PyResult<PyReadonlyArray2<'py, T>> {
    let shape = columns.map_or("2-D".to_string(), |c| format!("N×{c}"));
    let array: PyReadonlyArray2<'py, T> = value.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "{name} must be an {shape} numpy {dtype} array, got {}",
            describe(value)
        ))
    })?;
    if let Some(c) = columns {
        if array.shape()[1] != c {
            return Err(value_error(format!(
                "{name} must be an {shape} numpy {dtype} array, got shape {:?}",
                array.shape()
            )));
        }
    }
    Ok(array)
}

/// Every element of a 1-D array, borrowed when it is contiguous.
pub fn vector_values<T: numpy::Element + Copy>(array: &PyReadonlyArray1<'_, T>) -> Vec<T> {
    match array.as_slice() {
        Ok(slice) => slice.to_vec(),
        Err(_) => array.as_array().iter().copied().collect(),
    }
}

/// A planar pose `(x, y, theta)`: three finite numbers.
pub fn pose2(value: &Bound<'_, PyAny>) -> PyResult<conegrid::scan::Pose2> {
    let numbers: Vec<f64> = value.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "pose must be three numbers (x, y, theta), got {}",
            describe(value)
        ))
    })?;
    let [x, y, theta] = <[f64; 3]>::try_from(numbers.as_slice()).map_err(|_| {
        value_error(format!(
            "pose must be three numbers (x, y, theta), got {}",
            numbers.len()
        ))
    })?;
    if !(x.is_finite() && y.is_finite() && theta.is_finite()) {
        return Err(value_error(format!(
            "pose must be finite, got ({x}, {y}, {theta})"
        )));
    }
    Ok(conegrid::scan::Pose2::new(x, y, theta))
}

/// An optional finite number named `name`.
pub fn finite(value: Option<f64>, name: &str) -> PyResult<Option<f64>> {
    match value {
        Some(v) if !v.is_finite() => Err(value_error(format!("{name} must be finite, got {v}"))),
        other => Ok(other),
    }
}
