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

/// Borrows a Python object's Rust data mutably for one call, or raises a `RuntimeError` that
/// says what happened: another thread is inside a call on the same object (queries release
/// the GIL while they compute, so a second thread can reach the object meanwhile). PyO3's own
/// message was a bare "Already borrowed".
pub fn exclusive<'py, T>(slf: &pyo3::Bound<'py, T>) -> pyo3::PyResult<pyo3::PyRefMut<'py, T>>
where
    T: pyo3::PyClass<Frozen = pyo3::pyclass::boolean_struct::False>,
{
    slf.try_borrow_mut().map_err(|_| busy::<T>())
}

/// [`exclusive`] for a call that only reads the object.
pub fn shared<'py, T: pyo3::PyClass>(
    slf: &pyo3::Bound<'py, T>,
) -> pyo3::PyResult<pyo3::PyRef<'py, T>> {
    slf.try_borrow().map_err(|_| busy::<T>())
}

fn busy<T: pyo3::PyClass>() -> PyErr {
    let name = T::NAME;
    let own = match name {
        "EliminationPlan" => "CoordinationGraph.compile() or copy.deepcopy(plan) per thread",
        "Simulator" => "copy.deepcopy(sim), or an environment per thread",
        "QFunction" => "copy.deepcopy(q) per thread",
        _ => "copy.deepcopy per thread",
    };
    pyo3::exceptions::PyRuntimeError::new_err(format!(
        "this {name} is in use: a call on it is still running (in another thread, or a callback \
         of that call back into it); one call at a time per object: give each thread its own \
         ({own}) or guard it with a threading.Lock"
    ))
}
