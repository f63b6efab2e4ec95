//! Conversions of Python inputs to contiguous float64 arrays.

use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

/// `ob` as a C-contiguous float64 array: zero-copy for a C-contiguous float64 ndarray; any
/// other input goes through `numpy.asarray` and is converted to float64 only when its dtype is a
/// real number type (signed/unsigned integers and floats). Booleans, complex numbers, strings and
/// objects raise `TypeError` instead of being silently reinterpreted.
pub fn f64_array<'py>(
    py: Python<'py>,
    ob: &Bound<'py, PyAny>,
    what: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    if let Ok(a) = ob.cast::<PyArrayDyn<f64>>()
        && a.is_c_contiguous()
    {
        return Ok(a.readonly());
    }
    let np = py.import("numpy")?;
    let arr = np.call_method1("asarray", (ob,))?;
    let dtype = arr.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected real numbers (float64; integer and float dtypes are converted), got dtype {}",
            dtype.str()?
        )));
    }
    // `asarray(order="C")` rather than `ascontiguousarray`, which turns 0-d arrays into 1-d.
    let kwargs = pyo3::types::PyDict::new(py);
    kwargs.set_item("dtype", np.getattr("float64")?)?;
    kwargs.set_item("order", "C")?;
    let arr = np.call_method("asarray", (arr,), Some(&kwargs))?;
    Ok(arr.cast_into::<PyArrayDyn<f64>>()?.readonly())
}

/// `ob` as a list of non-negative integers (an assignment or a state), from any sequence or
/// integer array.
pub fn usize_vec(ob: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<usize>> {
    let py = ob.py();
    let np = py.import("numpy")?;
    let arr = np.call_method1("asarray", (ob,))?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "i" | "u") {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected integers, got dtype {}",
            arr.getattr("dtype")?.str()?
        )));
    }
    let flat = arr.call_method0("ravel")?.call_method0("tolist")?;
    let values: Vec<i64> = flat.extract()?;
    values
        .into_iter()
        .enumerate()
        .map(|(i, v)| {
            usize::try_from(v).map_err(|_| {
                pyo3::exceptions::PyValueError::new_err(format!(
                    "{what}: entry {i} is {v} (must be non-negative)"
                ))
            })
        })
        .collect()
}
