//! Learners.
//!
//! - [`lspi`]: multiagent LSPI over a stored corpus, greedy next actions by the max pass.
//! - [`baselines`]: the distributed baselines of Schneider, Wong, Moore & Riedmiller (1999),
//!   DR (distributed reward) and DVF (distributed value function): local tabular Q-learning per
//!   agent, coupled to its neighbours through rewards or values.

pub mod baselines;
pub mod lspi;
