//! A deterministic policy in which each agent reacts to the state through one rule.

use std::sync::Arc;

use rand::Rng;

use crate::error::{Error, Result};
use crate::mdp::Policy;

/// The rule of a [`LocalRule`]: `(state, agent) -> action`.
type Rule = dyn Fn(&[usize], usize) -> usize + Send + Sync;

/// A deterministic joint policy in which agent i takes `rule(state, i)`: the hand-written
/// reference policies of the [zoo](super).
#[derive(Clone)]
pub struct LocalRule {
    name: String,
    state_len: usize,
    action_counts: Vec<usize>,
    rule: Arc<Rule>,
}

impl std::fmt::Debug for LocalRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LocalRule")
            .field("name", &self.name)
            .field("state_len", &self.state_len)
            .field("action_counts", &self.action_counts)
            .finish_non_exhaustive()
    }
}

impl LocalRule {
    /// A policy for states of `state_len` values and agents with `action_counts` actions.
    /// `rule` must return an action below the agent's count for every valid state; a rule
    /// that does not is reported by [`Policy::act`] as [`Error::InvalidAssignment`].
    pub fn new(
        name: impl Into<String>,
        state_len: usize,
        action_counts: Vec<usize>,
        rule: impl Fn(&[usize], usize) -> usize + Send + Sync + 'static,
    ) -> Self {
        LocalRule {
            name: name.into(),
            state_len,
            action_counts,
            rule: Arc::new(rule),
        }
    }

    /// What the rule does, in a few words.
    pub fn name(&self) -> &str {
        &self.name
    }
}

impl Policy<[usize]> for LocalRule {
    fn act(&self, state: &[usize], joint_action: &mut [usize], _rng: &mut dyn Rng) -> Result<()> {
        if state.len() != self.state_len || joint_action.len() != self.action_counts.len() {
            return Err(Error::ShapeMismatch {
                what: format!("state and joint action of the policy '{}'", self.name),
                expected: format!("{} and {}", self.state_len, self.action_counts.len()),
                got: format!("{} and {}", state.len(), joint_action.len()),
            });
        }
        for (i, a) in joint_action.iter_mut().enumerate() {
            *a = (self.rule)(state, i);
            if *a >= self.action_counts[i] {
                return Err(crate::error::out_of_domain(
                    &format!("joint action chosen by the policy '{}'", self.name),
                    i,
                    *a,
                    self.action_counts[i],
                ));
            }
        }
        Ok(())
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        if action_counts == self.action_counts.as_slice() {
            Ok(())
        } else {
            Err(Error::ShapeMismatch {
                what: format!("action counts of the policy '{}'", self.name),
                expected: format!("{:?}", self.action_counts),
                got: format!("{action_counts:?}"),
            })
        }
    }
}

impl Policy<Vec<usize>> for LocalRule {
    fn act(&self, state: &Vec<usize>, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        Policy::<[usize]>::act(self, state.as_slice(), joint_action, rng)
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        Policy::<[usize]>::check_action_counts(self, action_counts)
    }
}
