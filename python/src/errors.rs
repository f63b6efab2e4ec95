//! The crate's errors as Python exceptions.

use pyo3::PyErr;
use pyo3::exceptions::{PyMemoryError, PyValueError};

/// Maps a crate error to a Python exception carrying the Rust message: `MemoryError` for a
/// refused resource (the predicted memory is above the cap), `ValueError` for everything else
/// (bad input, bad configuration, malformed files).
pub fn to_py(e: coordinated_rl::Error) -> PyErr {
    match e {
        coordinated_rl::Error::ResourceLimit { .. } => PyMemoryError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// A `ValueError` with `msg`.
pub fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// Extension trait: `.py()?` on a crate `Result`.
pub trait IntoPyResult<T> {
    /// Converts the error with [`to_py`].
    fn py(self) -> pyo3::PyResult<T>;
}

impl<T> IntoPyResult<T> for coordinated_rl::Result<T> {
    fn py(self) -> pyo3::PyResult<T> {
        self.map_err(to_py)
    }
}
