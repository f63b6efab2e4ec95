//! Independent linear Q-learning: every agent learns its own linear Q_j(x, a_j) from its own
//! reward and acts on its own argmax, treating the others as part of the environment (the
//! *independent learners* of Claus & Boutilier, AAAI 1998, and of Tan, ICML 1993, here with
//! linear function approximation). It is the baseline a coordinated learner is measured
//! against: the same features and the same samples, without coordination.
//!
//! # What it is, exactly
//! The basis must read, in every block, no action but its owner's ([`Basis::own_actions`]
//! turns a coordinated basis into one: the same state features, each over its owner's action
//! alone). Agent j's local Q-function is the sum of the blocks it owns,
//! Q_j(x, a_j) = Σ_{b owned by j} w_b · φ_b(x, a_j), and it moves with its own error
//! δ_j = r_j − r̄_j + γ max_{a'_j} Q_j(x', a'_j) − Q_j(x, a_j), by a normalised LMS step
//! α δ_j / max(1, ‖φ_j‖²). This is [`coordinated_q_learning`]'s local credit on such a
//! basis: a block serves its owner only, the coordination graph has no edge, and the joint
//! greedy action is every agent's own argmax, so nothing couples two agents but the
//! environment. Every other
//! part of the run is coordinated Q-learning's with the same [`QLearningConfig`] — the
//! episodes, the step size, ε-greedy exploration (one draw per step decides whether the whole
//! joint action is uniform), reward centering per agent and iterate averaging — so that a
//! comparison of the two on the same features and seeds measures what coordination adds.
//!
//! [`Basis::own_actions`]: crate::basis::Basis::own_actions

use rand::Rng;

use super::qlearning::{QCredit, QLearningConfig, QLearningReport, coordinated_q_learning};
use crate::error::{Error, Result};
use crate::mdp::Simulator;
use crate::qfunction::LinearQFunction;

/// The learner named in its errors.
const LEARNER: &str = "independent Q-learning";

/// Trains `q` online in `env` by independent linear Q-learning (see the module docs), starting
/// from its current weights, and returns the run's report.
///
/// `q`'s basis must read no action but each block's owner's ([`crate::basis::Basis::own_actions`]
/// makes one from any basis of indicator and real blocks). `config` is read as by [`coordinated_q_learning`]; its
/// credit must be local (the default): a team error would couple every agent's weights.
///
/// # Errors
/// [`Error::InvalidBlock`] naming the first block that reads another agent's action;
/// [`Error::InvalidConfig`] for [`QCredit::Team`] or another bad field; otherwise those of
/// [`coordinated_q_learning`] (its divergence errors name this learner).
///
/// # Complexity
/// Per step O(Σ_j |A_j| · blocks of j + nnz φ): the max pass over a graph without edges.
pub fn independent_q_learning<E, R>(
    env: &E,
    q: &mut LinearQFunction,
    config: &QLearningConfig,
    rng: &mut R,
) -> Result<QLearningReport>
where
    E: Simulator,
    E::State: crate::basis::QState,
    R: Rng + ?Sized,
{
    if let Some(b) = q
        .basis()
        .blocks()
        .iter()
        .find(|b| b.agent_scope().iter().any(|&a| a != b.owner()))
    {
        let other = b.agent_scope().iter().find(|&&a| a != b.owner());
        return Err(Error::InvalidBlock {
            block: b.name().to_string(),
            reason: format!(
                "it reads the action of {} besides its owner {}: an independent learner's blocks \
                 read their owner's action only (Basis::own_actions)",
                other.map_or_else(String::new, |a| a.to_string()),
                b.owner()
            ),
        });
    }
    if !matches!(config.credit, QCredit::Local(_)) {
        return Err(Error::InvalidConfig {
            field: "QLearningConfig.credit".into(),
            value: format!("{:?}", config.credit),
            reason: "an independent learner learns each agent's own reward (QCredit::Local); the \
                     team error couples every agent's weights"
                .into(),
        });
    }
    coordinated_q_learning(env, q, config, rng).map_err(|e| match e {
        Error::Diverged {
            at,
            quantity,
            value,
            ..
        } => Error::Diverged {
            learner: LEARNER,
            at,
            quantity,
            value,
        },
        e => e,
    })
}
