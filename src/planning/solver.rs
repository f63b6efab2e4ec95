//! The LP solver behind the planners: the only file that imports `clarabel`.
//!
//! Clarabel is an interior-point solver for conic programs; an LP min c·x s.t. A x ≤ b is the
//! conic program A x + s = b, s ≥ 0 with a zero quadratic term. It is pure Rust (sparse LDLᵀ by
//! its own QDLDL port with AMD ordering, or faer's supernodal LDLᵀ under the `lp-faer`
//! feature, run sequentially), single-threaded and deterministic.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

use super::lp::{LinearProgram, LpConfig, LpStatus};
use crate::error::{Error, LpFailure, Result};

/// What the solver returns.
pub(crate) struct RawSolution {
    pub x: Vec<f64>,
    pub objective: f64,
    pub status: LpStatus,
    pub iterations: u32,
}

/// The sparse LDLᵀ factorisation the interior-point steps use (recorded by the examples that
/// write LP results).
#[cfg(feature = "lp-faer")]
pub const KKT_SOLVER: &str = "faer";
/// The sparse LDLᵀ factorisation the interior-point steps use (recorded by the examples that
/// write LP results).
#[cfg(not(feature = "lp-faer"))]
pub const KKT_SOLVER: &str = "qdldl";

/// Solves min c·x s.t. A x ≤ b (x free).
pub(crate) fn solve(lp: &LinearProgram, config: &LpConfig) -> Result<RawSolution> {
    let n = lp.num_variables();
    let m = lp.num_constraints();
    let mut rows = Vec::with_capacity(lp.num_nonzeros());
    for r in 0..m {
        let (cols, _) = lp.row(r);
        rows.extend(std::iter::repeat_n(r, cols.len()));
    }
    let (_, cols, vals) = lp.csr();
    let a = CscMatrix::new_from_triplets(m, n, rows, cols.to_vec(), vals.to_vec());
    let p = CscMatrix::<f64>::zeros((n, n));
    let cones = [SupportedConeT::NonnegativeConeT(m)];
    let numerical = |_| Error::LpFailed {
        failure: LpFailure::Numerical,
        iterations: 0,
    };
    let settings = DefaultSettingsBuilder::<f64>::default()
        .verbose(false)
        .direct_solve_method(KKT_SOLVER.to_owned())
        // faer's factorisation in parallel was 1.9x slower than sequential on ring n = 9 (pair
        // basis) on 2 cores, and sequential is deterministic whatever the thread count.
        .max_threads(1)
        .max_iter(config.max_iterations)
        .tol_gap_abs(config.tolerance)
        .tol_gap_rel(config.tolerance)
        .tol_feas(config.tolerance)
        .build()
        .map_err(|_| Error::InvalidConfig {
            field: "LP solver settings".into(),
            value: format!("{config:?}"),
            reason: "rejected by the solver".into(),
        })?;
    let mut solver = DefaultSolver::new(&p, lp.objective(), &a, lp.rhs(), &cones, settings)
        .map_err(numerical)?;
    solver.solve();
    let sol = &solver.solution;
    let fail = |failure| Error::LpFailed {
        failure,
        iterations: sol.iterations,
    };
    let status = match sol.status {
        SolverStatus::Solved => LpStatus::Optimal,
        SolverStatus::AlmostSolved => LpStatus::AlmostOptimal,
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            return Err(fail(LpFailure::Infeasible));
        }
        SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => {
            return Err(fail(LpFailure::Unbounded));
        }
        SolverStatus::MaxIterations => return Err(fail(LpFailure::IterationLimit)),
        SolverStatus::MaxTime => return Err(fail(LpFailure::TimeLimit)),
        _ => return Err(fail(LpFailure::Numerical)),
    };
    if sol.x.iter().any(|x| !x.is_finite()) || !sol.obj_val.is_finite() {
        return Err(fail(LpFailure::Numerical));
    }
    Ok(RawSolution {
        x: sol.x.clone(),
        objective: sol.obj_val,
        status,
        iterations: sol.iterations,
    })
}
