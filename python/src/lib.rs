//! `coordinated_rl._core`: the Rust extension module behind the `coordinated_rl` Python
//! package (PyO3). The pure-Python layer (`coordinated_rl/…`) wraps it into PettingZoo
//! environments and documented helpers; the type stubs are in `coordinated_rl/_core.pyi`.

mod arrays;
mod engine;
mod envs;
mod errors;
mod foreign;
mod learners;

use pyo3::prelude::*;

/// Exact inference on coordination graphs, the SysAdmin and FireFightingGraph simulators and
/// the learners of the `coordinated-rl` Rust crate.
#[pymodule]
mod _core {
    #[pymodule_export]
    use super::engine::{_restore_plan, CoordinationGraph, EliminationPlan};
    #[pymodule_export]
    use super::envs::{_restore_simulator, Simulator};
    #[pymodule_export]
    use super::foreign::{PyBasis, evaluate_foreign, train_foreign};
    #[pymodule_export]
    use super::learners::{
        _restore_qfunction, LocalPolicy, QFunction, evaluate, exact, train, train_local,
    };

    use super::*;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        Ok(())
    }
}
