//! Model-based planning: the approximate linear program of Guestrin, Koller & Parr (2001).
//!
//! - [`StateBasis`] (and the generic [`local_state_basis`]): the value-function basis h, state tables
//!   over small scopes.
//! - [`FactoredLp`]: the LP min Σ_x α(x) V(x) s.t. V ≥ T_a V for all (x, a), its exponentially
//!   many constraints represented by variable elimination over state and action variables;
//!   [`flat_lp`] writes the same LP out flat, for checking small models.
//! - [`lp_q_function`]: the greedy policy of the LP's value function as a
//!   [`LinearQFunction`](crate::qfunction::LinearQFunction), the type the learners produce.
//!
//! Files: `state_basis` (the basis), `lp` (construction), `solver` (the one file that talks to
//! the LP solver, Clarabel). [`KKT_SOLVER`] names the factorisation its interior-point steps
//! use: clarabel's QDLDL, or faer's supernodal LDLᵀ under the `lp-faer` feature (4–5× faster
//! on LPs of induced width 8 and more; see the `planning::lp` docs).

mod lp;
mod solver;
mod state_basis;

pub use lp::{
    FactoredLp, LinearProgram, LpConfig, LpSolution, LpStatus, StateRelevance, flat_lp,
    lp_q_function, solve_flat_lp,
};
pub use solver::KKT_SOLVER;
pub use state_basis::{StateBasis, StateBlock, local_state_basis};
