//! The factored MDP model: state variables, agents, one CPT per next-state variable, local
//! rewards, an initial-state distribution.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, check_domain};
pub use crate::mdp::builder::{FactoredMdpBuilder, MAX_CPT_ENTRIES};
pub use crate::mdp::cpt::Cpt;
pub use crate::mdp::ids::{AgentId, StateVar};
use crate::mdp::initial::InitialDistribution;
pub use crate::mdp::reward::LocalReward;

/// Tolerance on the sum of a CPT row: |Σ_v P(v | parents) − 1| must not exceed it.
pub const CPT_ROW_SUM_TOLERANCE: f64 = 1e-9;

/// A validated factored MDP: state variables with finite domains, agents with finite action
/// sets, one CPT per next-state variable (a two-slice dynamic Bayesian network without arcs
/// inside a slice), local rewards, an initial-state distribution and a discount factor.
///
/// P(x' | x, a) = Π_i P_i(x'_i | parents_i(x, a)), and R(x, a) = Σ_k R_k(x, a).
///
/// A state is a `[usize]` with one value per state variable, a joint action a `[usize]` with
/// one action per agent. The model is also an environment: it implements
/// [`Simulator`](crate::mdp::Simulator) by sampling its CPTs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "FactoredMdpBuilder", into = "FactoredMdpBuilder")]
pub struct FactoredMdp {
    pub(in crate::mdp) spec: FactoredMdpBuilder,
    pub(in crate::mdp) state_cards: Vec<usize>,
    pub(in crate::mdp) action_counts: Vec<usize>,
    pub(in crate::mdp) transitions: Vec<Cpt>,
    pub(in crate::mdp) rewards: Vec<LocalReward>,
    pub(in crate::mdp) initial: InitialDistribution,
    pub(in crate::mdp) local_scopes: Vec<Vec<StateVar>>,
}

impl TryFrom<FactoredMdpBuilder> for FactoredMdp {
    type Error = Error;
    fn try_from(b: FactoredMdpBuilder) -> Result<Self> {
        b.build()
    }
}

impl From<FactoredMdp> for FactoredMdpBuilder {
    fn from(m: FactoredMdp) -> Self {
        m.spec
    }
}

impl FactoredMdp {
    /// Number of state variables.
    pub fn num_state_vars(&self) -> usize {
        self.state_cards.len()
    }

    /// Number of agents.
    pub fn num_agents(&self) -> usize {
        self.action_counts.len()
    }

    /// Cardinality of every state variable.
    pub fn state_cards(&self) -> &[usize] {
        &self.state_cards
    }

    /// Number of actions of every agent.
    pub fn action_counts(&self) -> &[usize] {
        &self.action_counts
    }

    /// Name of a state variable.
    pub fn state_var_name(&self, var: StateVar) -> Option<&str> {
        self.spec.state_vars.get(var.0).map(|d| d.name.as_str())
    }

    /// Name of an agent.
    pub fn agent_name(&self, agent: AgentId) -> Option<&str> {
        self.spec.agents.get(agent.0).map(|d| d.name.as_str())
    }

    /// The discount factor γ.
    pub fn discount(&self) -> f64 {
        self.spec.discount
    }

    /// The CPT of next-state variable `var`.
    pub fn transition(&self, var: StateVar) -> Option<&Cpt> {
        self.transitions.get(var.0)
    }

    /// All CPTs, indexed by state variable.
    pub fn transitions(&self) -> &[Cpt] {
        &self.transitions
    }

    /// The local rewards.
    pub fn rewards(&self) -> &[LocalReward] {
        &self.rewards
    }

    /// The initial state, when episodes start in one fixed state (`None` for a distribution).
    pub fn initial_state(&self) -> Option<&[usize]> {
        self.initial.fixed_state()
    }

    /// The initial-state distribution.
    pub fn initial_distribution(&self) -> &InitialDistribution {
        &self.initial
    }

    /// The local state variables of `agent`, sorted: those declared with
    /// [`FactoredMdpBuilder::set_owner`], plus every variable without a declared owner whose
    /// transition depends on the agent's action. Empty for an unknown agent.
    ///
    /// These are the scopes of the generic "single" bases and of the local views of the
    /// distributed baselines.
    pub fn local_state_vars(&self, agent: AgentId) -> &[StateVar] {
        self.local_scopes.get(agent.0).map_or(&[], Vec::as_slice)
    }

    /// Checks a state vector.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] on a wrong length, [`Error::InvalidAssignment`] on an
    /// out-of-range value.
    pub fn check_state(&self, state: &[usize]) -> Result<()> {
        check_domain("state", state, &self.state_cards)
    }

    /// Checks a joint action.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] on a wrong length, [`Error::InvalidAssignment`] on an
    /// out-of-range action.
    pub fn check_joint_action(&self, joint_action: &[usize]) -> Result<()> {
        check_domain("joint action", joint_action, &self.action_counts)
    }

    /// P(x' | x, a) = Π_i P_i(x'_i | parents): the product of one entry per CPT.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) when a vector is invalid.
    pub fn transition_prob(
        &self,
        state: &[usize],
        joint_action: &[usize],
        next_state: &[usize],
    ) -> Result<f64> {
        self.check_state(state)?;
        self.check_joint_action(joint_action)?;
        check_domain("next state", next_state, &self.state_cards)?;
        Ok(self
            .transitions
            .iter()
            .zip(next_state)
            .map(|(cpt, &v)| cpt.probs[cpt.row_unchecked(state, joint_action) * cpt.card + v])
            .product())
    }

    /// The global reward R(x, a) = Σ_k R_k(x, a).
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) when a vector is invalid.
    pub fn reward(&self, state: &[usize], joint_action: &[usize]) -> Result<f64> {
        self.check_state(state)?;
        self.check_joint_action(joint_action)?;
        Ok(self
            .rewards
            .iter()
            .map(|r| r.eval_unchecked(state, joint_action))
            .sum())
    }

    /// Writes each agent's reward (the sum of the local rewards it owns) into `out`.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) when a vector is invalid or `out` is not one per agent.
    pub fn agent_rewards(
        &self,
        state: &[usize],
        joint_action: &[usize],
        out: &mut [f64],
    ) -> Result<()> {
        self.check_state(state)?;
        self.check_joint_action(joint_action)?;
        if out.len() != self.num_agents() {
            return Err(Error::ShapeMismatch {
                what: "reward slots (one per agent)".into(),
                expected: self.num_agents().to_string(),
                got: out.len().to_string(),
            });
        }
        self.agent_rewards_unchecked(state, joint_action, out);
        Ok(())
    }

    pub(crate) fn agent_rewards_unchecked(
        &self,
        state: &[usize],
        joint_action: &[usize],
        out: &mut [f64],
    ) {
        out.fill(0.0);
        for r in &self.rewards {
            out[r.agent.0] += r.eval_unchecked(state, joint_action);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lamp() -> FactoredMdpBuilder {
        let mut b = FactoredMdpBuilder::new(0.9);
        let lamp = b.add_state_var("lamp", 2);
        let me = b.add_agent("me", 2);
        b.set_transition(
            lamp,
            vec![lamp],
            vec![me],
            vec![1., 0., 0., 1., 0., 1., 0., 1.],
        );
        b.add_reward(me, vec![lamp], vec![], vec![0., 1.]);
        b
    }

    #[test]
    fn builds_and_round_trips_through_json() {
        let m = lamp().build().unwrap();
        let json = serde_json::to_string(&m).unwrap();
        let back: FactoredMdp = serde_json::from_str(&json).unwrap();
        assert_eq!(m, back);
        assert_eq!(m.transition_prob(&[0], &[1], &[1]).unwrap(), 1.0);
        assert_eq!(m.reward(&[1], &[0]).unwrap(), 1.0);
    }

    #[test]
    fn bad_rows_are_named() {
        let mut b = FactoredMdpBuilder::new(0.9);
        let x = b.add_state_var("x", 2);
        let a = b.add_agent("a", 1);
        b.set_transition(x, vec![x], vec![a], vec![0.5, 0.5, 0.7, 0.2]);
        assert!(matches!(
            b.build(),
            Err(Error::InvalidCptRow { var: 0, row: 1, .. })
        ));
        let mut b = FactoredMdpBuilder::new(0.9);
        let x = b.add_state_var("x", 2);
        b.add_agent("a", 1);
        b.set_transition(x, vec![x], vec![], vec![0.5, 0.5, f64::NAN, 1.0]);
        assert!(matches!(
            b.build(),
            Err(Error::InvalidCptRow { var: 0, row: 1, .. })
        ));
        let mut b = FactoredMdpBuilder::new(0.9);
        let x = b.add_state_var("x", 2);
        b.add_agent("a", 1);
        b.set_transition(x, vec![StateVar::new(5)], vec![], vec![1.0, 0.0]);
        assert!(matches!(
            b.build(),
            Err(Error::UnknownModelIndex { index: 5, .. })
        ));
        let mut b = FactoredMdpBuilder::new(0.9);
        let x = b.add_state_var("x", 2);
        b.add_agent("a", 1);
        b.set_transition(x, vec![x], vec![], vec![1.0, 0.0]);
        assert!(matches!(b.build(), Err(Error::InvalidCpt { var: 0, .. })));
        let mut b = FactoredMdpBuilder::new(0.9);
        b.add_state_var("x", 2);
        b.add_agent("a", 1);
        assert!(matches!(b.build(), Err(Error::InvalidModel { .. })));
    }

    #[test]
    fn row_index_and_decode_agree() {
        let m = lamp().build().unwrap();
        let cpt = m.transition(StateVar::new(0)).unwrap();
        let mut pa = [0; 2];
        for row in 0..cpt.num_rows() {
            cpt.row_parents(row, &mut pa).unwrap();
            assert_eq!(cpt.row_index(&pa[..1], &pa[1..]).unwrap(), row);
        }
        assert!(cpt.row_index(&[2], &[0]).is_err());
    }
}
