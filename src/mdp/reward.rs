//! Local reward functions.

use crate::error::Result;
use crate::mdp::ids::{AgentId, StateVar};

/// A local reward function R_k(x, a) over a small scope, owned by one agent.
///
/// The table is laid out row-major over the state scope followed by the agent scope (last
/// fastest). The global reward is the sum of all local rewards; an agent's reward is the sum of
/// the local rewards it owns.
#[derive(Clone, Debug, PartialEq)]
pub struct LocalReward {
    pub(in crate::mdp) agent: AgentId,
    pub(in crate::mdp) state_scope: Vec<StateVar>,
    pub(in crate::mdp) agent_scope: Vec<AgentId>,
    pub(in crate::mdp) cards: Vec<usize>,
    pub(in crate::mdp) strides: Vec<usize>,
    pub(in crate::mdp) values: Vec<f64>,
}

impl LocalReward {
    /// The agent credited with this reward.
    pub fn agent(&self) -> AgentId {
        self.agent
    }

    /// State variables in the scope, in layout order.
    pub fn state_scope(&self) -> &[StateVar] {
        &self.state_scope
    }

    /// Agents whose actions are in the scope, in layout order (after the state variables).
    pub fn agent_scope(&self) -> &[AgentId] {
        &self.agent_scope
    }

    /// Cardinalities of the scope (state variables first).
    pub fn cards(&self) -> &[usize] {
        &self.cards
    }

    /// The table.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// R_k for a full state and joint action.
    ///
    /// # Errors
    /// [`crate::Error::ShapeMismatch`] when a scope variable is missing,
    /// [`crate::Error::InvalidAssignment`] when its value is out of range.
    pub fn eval(&self, state: &[usize], joint_action: &[usize]) -> Result<f64> {
        let idx = super::cpt::scope_entry(
            state,
            joint_action,
            (&self.state_scope, &self.agent_scope),
            (&self.cards, &self.strides),
            || format!("a value in the scope of a reward of {}", self.agent),
        )?;
        Ok(self.values[idx])
    }

    #[inline]
    pub(crate) fn eval_unchecked(&self, state: &[usize], joint_action: &[usize]) -> f64 {
        let ns = self.state_scope.len();
        let mut idx = 0;
        for (p, s) in self.state_scope.iter().zip(&self.strides) {
            idx += state[p.0] * s;
        }
        for (a, s) in self.agent_scope.iter().zip(&self.strides[ns..]) {
            idx += joint_action[a.0] * s;
        }
        self.values[idx]
    }
}
