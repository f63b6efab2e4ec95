//! FireFightingGraph's reference policies.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::params::{FIGHT_LEFT, FIGHT_RIGHT};
use crate::error::{Error, Result};
use crate::mdp::Policy;

/// The reference policies of the FireFightingGraph figure.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum FireFightingPolicy {
    /// Each agent fights at either of its houses with probability 1/2.
    UniformRandom,
    /// Agent i fights at the hotter of its two houses, house i on ties:
    /// house i when level(i) ≥ level(i + 1), else house i + 1.
    HotterNeighbour,
}

impl FireFightingPolicy {
    /// The action of agent i of a deterministic policy given the levels of houses i and i + 1
    /// (`None` for [`FireFightingPolicy::UniformRandom`]).
    pub fn agent_action(self, left_level: usize, right_level: usize) -> Option<usize> {
        match self {
            FireFightingPolicy::UniformRandom => None,
            FireFightingPolicy::HotterNeighbour => Some(if left_level >= right_level {
                FIGHT_LEFT
            } else {
                FIGHT_RIGHT
            }),
        }
    }
}

/// A state that does not hold one more house than there are agents is an
/// [`Error::ShapeMismatch`].
impl Policy<[usize]> for FireFightingPolicy {
    fn act(&self, state: &[usize], joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        if state.len() != joint_action.len() + 1 {
            return Err(Error::ShapeMismatch {
                what: format!(
                    "houses of a FireFightingGraph state for {} agents",
                    joint_action.len()
                ),
                expected: (joint_action.len() + 1).to_string(),
                got: state.len().to_string(),
            });
        }
        for (i, a) in joint_action.iter_mut().enumerate() {
            *a = match self.agent_action(state[i], state[i + 1]) {
                Some(a) => a,
                None => rng.random_range(0..2),
            };
        }
        Ok(())
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        crate::env::require_action_counts(action_counts, 2, "FireFightingGraph")
    }
}

impl Policy<Vec<usize>> for FireFightingPolicy {
    fn act(&self, state: &Vec<usize>, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        Policy::<[usize]>::act(self, state.as_slice(), joint_action, rng)
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        Policy::<[usize]>::check_action_counts(self, action_counts)
    }
}
