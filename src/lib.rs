//! # coordinated-rl
//!
//! Cooperative multiagent reinforcement learning on coordination graphs, after *Coordinated
//! Reinforcement Learning* (Guestrin, Lagoudakis & Parr, 2002) and the SysAdmin benchmark of
//! *Multiagent Planning with Factored MDPs* (Guestrin, Koller & Parr, 2001).
//!
//! The team's value is a sum of local functions, each over a few agents' actions:
//! Q(a) = Σ_k f_k(a). The joint action space is exponential in the number of agents, but
//! variable elimination on the coordination graph maximises, sums and samples over it at a cost
//! exponential only in the induced width of the graph and linear in the number of agents.
//!
//! ```
//! use coordinated_rl::{CoordinationGraph, EliminationPlan, Factor, PlanOptions, VarId};
//! use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
//!
//! // A ring of 100 agents with 2 actions each: neighbours score 1 when they agree.
//! let n = 100;
//! let agree = |i: usize| {
//!     Factor::new(vec![VarId::new(i), VarId::new((i + 1) % n)], vec![2, 2], vec![1., 0., 0., 1.])
//! };
//! let factors = (0..n).map(agree).collect::<Result<Vec<_>, _>>()?;
//! let graph = CoordinationGraph::new(vec![2; n], factors)?;
//!
//! // Compile once (order, intermediate scopes, index maps), then query without allocating.
//! let plan = EliminationPlan::new(&graph, &PlanOptions::default())?;
//! assert_eq!(plan.induced_width(), 2);
//! let mut ws = plan.workspace();
//!
//! // Max pass: the best joint action and its value.
//! assert_eq!(plan.max(&mut ws)?, 100.0);
//!
//! // Sum pass: ln Z of the softmax policy exp(β Q) and the marginal of every agent.
//! let ln_z = plan.marginals(&mut ws, 1.0)?;
//! assert!(ln_z > 100.0);
//! assert!((ws.var_marginal(VarId::new(7))[0] - 0.5).abs() < 1e-12);
//!
//! // Sample pass: an exact draw from the softmax policy, reproducible from a seed.
//! let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
//! let joint_action = plan.sample(&mut ws, 1.0, &mut rng)?.to_vec();
//! assert_eq!(joint_action.len(), n);
//!
//! // Same structure, new values (a new state): refill in place and query again. Agents 0 and 1
//! // now earn 5 for disagreeing (0, 1): worth breaking one other edge of the ring for.
//! // Values are given in the order the factor's scope was declared in (here x0 outer).
//! ws.set_factor_values(coordinated_rl::FactorId::new(0), &[0., 5., 0., 0.])?;
//! assert_eq!(plan.max(&mut ws)?, 5.0 + 98.0);
//! assert_eq!(&ws.assignment()[..2], &[0, 1]);
//! # Ok::<(), coordinated_rl::Error>(())
//! ```
//!
//! ## Modules
//! - [`factor`]: variables and dense log-space tables, with their reference arithmetic.
//! - [`graph`]: the coordination graph (variables and factors) and its interaction structure.
//! - [`elimination`]: ordering heuristics, the compiled plan and the max, sum and sample passes.
//! - [`uai`]: the UAI inference-competition file format (models and evidence).
//! - [`mdp`]: factored MDPs (CPTs, rewards, initial distributions), the object-safe
//!   [`Simulator`] and [`Policy`] traits, samples, generic local views, an exact solver.
//! - [`basis`]: basis functions with scopes (indicators, tables, closures, backprojections)
//!   and the generic local bases of any factored MDP ([`local_basis`]); for simulators
//!   without discrete states, real-valued features of their observation ([`basis::real`]:
//!   radial basis functions, polynomials, read through [`QState`]) and tile coding
//!   ([`basis::tiles`]).
//! - [`env`](mod@env): applications of the library — the SysAdmin and FireFightingGraph benchmarks. The generic
//!   layers above never import it.
//! - [`qfunction`]: linear factored Q-functions; greedy and softmax queries through the engine.
//! - [`learn`]: multiagent LSPI, coordinated Q-learning, softmax policy gradient, and the
//!   baselines: independent linear Q-learning and the distributed DR and DVF.
//! - [`eval`]: the Monte-Carlo evaluation protocol (deterministic in parallel) and the spec's
//!   sample protocol.
//! - [`rng`]: the seed streams the library derives from a caller's seed.
//! - [`memory`]: the memory cap every learner, evaluator and planner checks its predicted
//!   allocations against before allocating.
//! - [`planning`]: the factored approximate linear program (model-based planning) and its greedy policy.
//!
//! ## Conventions
//! Every fallible function returns [`Result`] with the crate's [`Error`]; every stochastic
//! function takes the random-number generator as an argument (`rng: &mut R` with
//! `R: rand::Rng + ?Sized`, or `&mut dyn Rng` on the object-safe traits). Where the library
//! makes streams of its own (parallel tasks, batched instances, LSPI's uniform first policy),
//! it derives them from a seed the caller gives, in one place: [`rng`].
#![warn(missing_docs)]
// Standard-library items newer than the `rust-version` of Cargo.toml are errors under CI's
// `-D warnings` (the lint is on by default; stated here because the MSRV depends on it).
#![warn(clippy::incompatible_msrv)]

pub mod basis;
mod builder;
pub mod elimination;
pub mod env;
pub mod error;
pub mod eval;
pub mod factor;
pub mod graph;
pub mod learn;
mod linalg;
pub mod mdp;
pub mod memory;
#[cfg(feature = "nalgebra")]
pub mod nalgebra;
pub mod planning;
pub mod qfunction;
pub mod rng;
pub mod simd;
pub mod uai;

/// The random-number crate whose traits every stochastic call takes (`rand::Rng`,
/// `rand::SeedableRng`), re-exported so that users depend on the same version.
pub use rand;

// The engine.
pub use elimination::{BatchWorkspace, EliminationPlan, Parallelism, PlanOptions, Workspace};
pub use error::{Error, Result};
pub use factor::{Factor, MaxOut, VarId};
pub use graph::{CoordinationGraph, FactorId};

// Models and environments.
pub use mdp::{
    AgentId, ExactConfig, ExactSolver, FactoredLocalView, FactoredMdp, FactoredMdpBuilder,
    InitialDistribution, LocalView, Policy, SampleCorpus, Simulator, StateVar, UniformRandomPolicy,
    collect_samples,
};

// The RL core: bases, Q-functions, learners, planner, evaluation.
pub use basis::{
    Basis, BasisKind, IndicatorCoding, QState, RbfGrid, RealFeatures, local_basis,
    local_basis_coded,
};
pub use eval::{EvalConfig, EvalResult, evaluate, evaluate_sequential, evaluate_with_seed};
pub use learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
pub use learn::fit::Learner;
pub use learn::independent::independent_q_learning;
pub use learn::lspi::{
    LspiConfig, LspiCorpus, LspiReport, LspiSolver, LspiStop, LspiStopRule, LstdqSystem, lspi,
    lspi_collected,
};
pub use learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
pub use learn::qlearning::{QLearningConfig, coordinated_q_learning};
pub use memory::MemoryCap;
pub use planning::{FactoredLp, LpConfig, StateBasis, local_state_basis, lp_q_function};
pub use qfunction::{GreedyPolicy, LinearQFunction, QWorkspace, TdSession};

// The SysAdmin benchmark (also under `env::sysadmin`).
pub use env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
// The FireFightingGraph benchmark (also under `env::firefighting`).
pub use env::firefighting::{FireFightingGraph, FireFightingParams, FireFightingPolicy};

/// The README's code example, compiled and run as a doctest.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
