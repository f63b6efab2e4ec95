//! Variable elimination on coordination graphs: the engine behind every query of the crate.
//!
//! Compile an [`EliminationPlan`] once per graph *structure*; then, for every new set of factor
//! values (every state, in reinforcement learning), refill the [`Workspace`] and run a pass:
//!
//! | pass | computes | method |
//! |---|---|---|
//! | max | max_x Σ_k f_k(x) and an argmax | [`EliminationPlan::max`] |
//! | sum | ln Σ_x exp(β Σ_k f_k(x)) | [`EliminationPlan::ln_partition`] |
//! | sum + backward | ln Z and marginals over every factor scope and variable | [`EliminationPlan::marginals`] |
//! | sample | exact draws from p(x) ∝ exp(β Σ_k f_k(x)) | [`EliminationPlan::sample`] |
//! | batched max / ln Z / marginals / samples | the same for B instances at once, bit-identical to B single queries; `_par` variants over rayon | [`EliminationPlan::max_batch`], [`EliminationPlan::ln_partition_batch`], [`EliminationPlan::marginals_batch`], [`EliminationPlan::sample_batch`] |
//! | max-plus | an approximate argmax with its exact value, past the cap | [`MaxPlus::solve`], [`maximize`] |
//!
//! Every pass costs O(Σ entries of the intermediate tables): exponential in the induced width of
//! the elimination order, linear in the number of variables, and allocation-free.
//!
//! A factor is refilled in the order its scope was declared in
//! ([`Workspace::set_factor_values`]); see [the workspace's layout notes](Workspace#factor-layouts)
//! and [`FactorLayout`].
//!
//! Files: [`order`](self::EliminationOrder) heuristics, `plan` (compiled structure and
//! workspace), `layout` (declared versus stored factor layouts), `kernel` (the shared loop),
//! `max_sum`, `sum_product`, `sample`, `batch` (B instances in SIMD lanes), `exp`; `maxplus` (message passing, when the exact plan is too big).

mod batch;
mod exp;
mod kernel;
mod layout;
mod max_sum;
mod maxplus;
mod order;
mod plan;
mod sample;
mod sum_product;

pub use batch::{BatchWorkspace, LANES, Parallelism, instance_rng};
pub use layout::FactorLayout;
pub use maxplus::{
    MaxPlus, MaxPlusOptions, MaxPlusResult, MaxPlusSchedule, MaxSolution, MaxSolver, maximize,
};
pub use order::{EliminationOrder, OrderHeuristic};
pub use plan::{DEFAULT_MAX_ENTRIES, EliminationPlan, PlanOptions, Workspace};
pub use sum_product::UNDERFLOW_GUARD;
