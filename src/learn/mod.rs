//! Learners.
//!
//! - [`lspi`]: multiagent LSPI over a stored corpus, greedy next actions by the max pass.
//! - [`qlearning`]: coordinated Q-learning, online, maximisations by the max pass.
//! - [`policy_gradient`]: softmax policy search; sampling and ∇ ln π through the engine.
//! - [`baselines`]: the distributed baselines of Schneider, Wong, Moore & Riedmiller (1999),
//!   DR (distributed reward) and DVF (distributed value function): local tabular Q-learning per
//!   agent, coupled to its neighbours through rewards or values.

pub mod baselines;
pub mod lspi;
pub mod policy_gradient;
pub mod qlearning;
