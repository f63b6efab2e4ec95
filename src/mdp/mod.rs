//! Factored Markov decision processes: the model, the environment interface, samples, and an
//! exact solver for small instances.
//!
//! - [`FactoredMdp`] (built with [`FactoredMdpBuilder`]): state variables with finite domains,
//!   agents with finite action sets, one conditional probability table ([`Cpt`]) per next-state
//!   variable over its parent scope, and [`LocalReward`]s. This is what the backprojected bases
//!   and model-based baselines read.
//! - [`Simulator`]: the environment interface of the learners (PettingZoo-parallel style, with
//!   an explicit state and an injected RNG); every [`FactoredMdp`] implements it by sampling its
//!   CPTs, and dedicated simulators such as [`SysAdmin`](crate::env::sysadmin::SysAdmin)
//!   implement it directly.
//! - [`Policy`], [`UniformRandomPolicy`], [`Sample`], [`SampleCorpus`] and
//!   [`collect_samples`]: data collection.
//! - [`ExactSolver`]: value iteration and policy evaluation over the flattened state space,
//!   using the factored transition model for the expectations.

mod builder;
mod cpt;
mod exact;
mod ids;
mod initial;
mod local_view;
mod model;
mod policy;
mod reward;
mod sample;
mod simulator;

pub use exact::{
    ExactConfig, ExactSolution, ExactSolver, FlatSpace, POLICY_LANES, PolicyEvaluation,
    PolicyOutcome, TablePolicy,
};
pub use initial::InitialDistribution;
pub use local_view::{FactoredLocalView, LocalView, MAX_LOCAL_STATES};
pub use model::{
    AgentId, CPT_ROW_SUM_TOLERANCE, Cpt, FactoredMdp, FactoredMdpBuilder, LocalReward,
    MAX_CPT_ENTRIES, StateVar,
};
pub use policy::{Policy, UniformRandomPolicy, check_same_action_counts};
pub use sample::{
    Sample, SampleCorpus, collect_samples, collect_samples_capped, sample_corpus_estimate,
    stream_samples,
};
pub use simulator::{Simulator, Step, StepStatus, check_discount_matches, resolve_discount};
