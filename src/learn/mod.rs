//! Learners.
//!
//! - [`lspi`]: multiagent LSPI over a stored corpus, greedy next actions by the max pass.
//! - [`qlearning`]: coordinated Q-learning, online, maximisations by the max pass.
//! - [`independent`]: independent linear Q-learning, every agent its own Q over its own action
//!   (the uncoordinated baseline with the same features).
//! - [`fit`]: one call shape for the model-free learners, [`fit::Learner::fit`].
//! - [`policy_gradient`]: softmax policy search; sampling and ∇ ln π through the engine.
//! - [`baselines`]: the distributed baselines of Schneider, Wong, Moore & Riedmiller (1999),
//!   DR (distributed reward) and DVF (distributed value function): local tabular Q-learning per
//!   agent, coupled to its neighbours through rewards or values.

pub mod baselines;
pub mod fit;
pub mod independent;
pub mod lspi;
pub mod policy_gradient;
pub mod qlearning;

use crate::error::{Error, Result};

/// Errors unless the discount γ lies in [0, 1).
pub(crate) fn check_discount(field: &str, discount: f64) -> Result<()> {
    if (0.0..1.0).contains(&discount) {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            field: field.into(),
            value: discount.to_string(),
            reason: "must lie in [0, 1)".into(),
        })
    }
}

/// Errors unless a set discount γ lies in [0, 1) (`None`, the model's, is always valid).
pub(crate) fn check_discount_opt(field: &str, discount: Option<f64>) -> Result<()> {
    discount.map_or(Ok(()), |g| check_discount(field, g))
}

/// Errors unless every count is at least 1; `name` lists them for the message.
pub(crate) fn check_counts(name: &str, counts: &[usize]) -> Result<()> {
    if counts.iter().all(|&c| c > 0) {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            field: name.into(),
            value: format!("{counts:?}"),
            reason: "must be at least 1".into(),
        })
    }
}
