//! One call shape for the model-free learners: a config trains a linear Q-function on a
//! simulator, `config.fit(&env, &mut q, &mut rng) -> Result<Report>`.
//!
//! [`Learner`] is implemented by the configs of coordinated Q-learning
//! ([`QLearningConfig`]), policy gradient ([`PolicyGradientConfig`]), independent
//! Q-learning ([`Independent`]) and LSPI on samples it collects ([`SampledLspi`] from the
//! random policy, [`RoundsLspi`] in rounds from its own ε-greedy policies), for every
//! simulator whose state the Q-function reads ([`QState`]). Each call equals the learner's
//! own function on the same arguments, bit for bit (`tests/real_features.rs`), so code that
//! compares learners can hold them as `&dyn Learner<E, Report = …>` or iterate over them
//! without knowing which one runs. The learners of other shapes keep theirs: the factored LP
//! ([`crate::planning::FactoredLp`]) needs a model and builds its own basis, and DR / DVF
//! ([`super::baselines::train_distributed`]) learn tables, not a linear Q-function.

use rand::Rng;

use super::independent::independent_q_learning;
use super::lspi::{
    CollectedLspi, LspiConfig, LspiRounds, LspiRoundsReport, lspi_collected, lspi_rounds,
};
use super::policy_gradient::{PolicyGradientConfig, PolicyGradientReport, policy_gradient};
use super::qlearning::{QLearningConfig, QLearningReport, coordinated_q_learning};
use crate::basis::QState;
use crate::error::Result;
use crate::eval::{PROTOCOL_EPISODE_LENGTH, PROTOCOL_EPISODES_PER_AGENT};
use crate::mdp::{Simulator, UniformRandomPolicy};
use crate::qfunction::LinearQFunction;

/// A learner's config: trains a linear Q-function on a simulator (see the module docs).
pub trait Learner<E: Simulator> {
    /// What a run reports.
    type Report;

    /// Trains `q` on `env` from its current weights, every draw from `rng`, and returns the
    /// run's report.
    ///
    /// # Errors
    /// Those of the learner's function (a bad config, a state or action that does not fit
    /// `q`, divergence, a memory cap).
    fn fit(&self, env: &E, q: &mut LinearQFunction, rng: &mut dyn Rng) -> Result<Self::Report>;
}

impl<E> Learner<E> for QLearningConfig
where
    E: Simulator,
    E::State: QState,
{
    type Report = QLearningReport;

    /// [`coordinated_q_learning`].
    fn fit(&self, env: &E, q: &mut LinearQFunction, rng: &mut dyn Rng) -> Result<Self::Report> {
        coordinated_q_learning(env, q, self, rng)
    }
}

impl<E> Learner<E> for PolicyGradientConfig
where
    E: Simulator,
    E::State: QState,
{
    type Report = PolicyGradientReport;

    /// [`policy_gradient`].
    fn fit(&self, env: &E, q: &mut LinearQFunction, rng: &mut dyn Rng) -> Result<Self::Report> {
        policy_gradient(env, q, self, rng)
    }
}

/// Independent Q-learning with a [`QLearningConfig`] ([`independent_q_learning`]): the
/// uncoordinated baseline as a [`Learner`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Independent(pub QLearningConfig);

impl<E> Learner<E> for Independent
where
    E: Simulator,
    E::State: QState,
{
    type Report = QLearningReport;

    /// [`independent_q_learning`].
    fn fit(&self, env: &E, q: &mut LinearQFunction, rng: &mut dyn Rng) -> Result<Self::Report> {
        independent_q_learning(env, q, &self.0, rng)
    }
}

/// LSPI on samples it collects from the simulator with the uniform random policy
/// ([`lspi_collected`]): `episodes_per_agent` · n episodes of `episode_length` steps.
///
/// Defaults: the spec's protocol ([`PROTOCOL_EPISODES_PER_AGENT`] = 40 episodes per agent of
/// [`PROTOCOL_EPISODE_LENGTH`] = 15 steps) and [`LspiConfig::default`], whose
/// [`LspiSolver::Auto`](super::lspi::LspiSolver::Auto) decides how the samples are stored.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct SampledLspi {
    /// LSPI's settings.
    pub config: LspiConfig,
    /// Episodes per agent (episodes = this × the number of agents).
    pub episodes_per_agent: usize,
    /// Steps per episode.
    pub episode_length: usize,
}

impl Default for SampledLspi {
    fn default() -> Self {
        SampledLspi::with_config(LspiConfig::default())
    }
}

impl SampledLspi {
    /// The spec's protocol with LSPI settings `config`.
    pub fn with_config(config: LspiConfig) -> Self {
        SampledLspi {
            config,
            episodes_per_agent: PROTOCOL_EPISODES_PER_AGENT,
            episode_length: PROTOCOL_EPISODE_LENGTH,
        }
    }
}

impl<E> Learner<E> for SampledLspi
where
    E: Simulator,
    E::State: QState,
{
    type Report = CollectedLspi;

    /// [`lspi_collected`] with the uniform random policy over `env`'s actions.
    fn fit(&self, env: &E, q: &mut LinearQFunction, rng: &mut dyn Rng) -> Result<Self::Report> {
        let random = UniformRandomPolicy::new(env.action_counts().to_vec())?;
        let episodes = self.episodes_per_agent.saturating_mul(env.num_agents());
        lspi_collected(
            env,
            &random,
            episodes,
            self.episode_length,
            q,
            &self.config,
            rng,
        )
    }
}

/// LSPI on samples it collects in rounds, the first from the uniform random policy and each
/// later one from the ε-greedy policy of the weights fitted so far ([`lspi_rounds`]), with
/// the same budget as [`SampledLspi`]: `episodes_per_agent` · n episodes of `episode_length`
/// steps in all.
///
/// Defaults: the spec's budget, [`LspiRounds::default`] (6 rounds, ε = 0.2) and
/// [`LspiConfig::default`].
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct RoundsLspi {
    /// LSPI's settings.
    pub config: LspiConfig,
    /// How the samples are collected.
    pub rounds: LspiRounds,
    /// Episodes per agent, over all rounds (episodes = this × the number of agents).
    pub episodes_per_agent: usize,
    /// Steps per episode.
    pub episode_length: usize,
}

impl Default for RoundsLspi {
    fn default() -> Self {
        RoundsLspi::with_config(LspiConfig::default())
    }
}

impl RoundsLspi {
    /// The spec's budget in the default rounds, with LSPI settings `config`.
    pub fn with_config(config: LspiConfig) -> Self {
        RoundsLspi {
            config,
            rounds: LspiRounds::default(),
            episodes_per_agent: PROTOCOL_EPISODES_PER_AGENT,
            episode_length: PROTOCOL_EPISODE_LENGTH,
        }
    }

    /// These settings with rounds `rounds`.
    pub fn with_rounds(mut self, rounds: LspiRounds) -> Self {
        self.rounds = rounds;
        self
    }
}

impl<E> Learner<E> for RoundsLspi
where
    E: Simulator,
    E::State: QState,
{
    type Report = LspiRoundsReport;

    /// [`lspi_rounds`].
    fn fit(&self, env: &E, q: &mut LinearQFunction, rng: &mut dyn Rng) -> Result<Self::Report> {
        let episodes = self.episodes_per_agent.saturating_mul(env.num_agents());
        lspi_rounds(
            env,
            episodes,
            self.episode_length,
            &self.rounds,
            q,
            &self.config,
            rng,
        )
    }
}
