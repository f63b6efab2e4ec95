//! Coordinated Q-learning (Guestrin, Lagoudakis & Parr 2002, Section 4): online linear
//! Q-learning whose every maximisation — the greedy action and the joint greedy action a'* of
//! the TD target — is a max pass over the coordination graph, never a loop over joint actions.
//!
//! # Credit ([`QCredit`])
//! The default learns from **local** errors: agent j's share of the blocks, Q_j, moves with
//! δ_j = r_j − r̄_j + γ Q_j(x', a'*) − Q_j(x, a), a'* the *joint* greedy action, each agent's
//! step normalised by its own feature norm (an NLMS step per agent), and each block shared by
//! its owner and the agents whose actions it reads (after Kok & Vlassis, *Collaborative
//! multiagent reinforcement learning by payoff propagation*, JMLR 2006; see
//! [`TdStep::update_local`](crate::qfunction::TdStep::update_local)). The paper's global
//! variant, δ = r − r̄ + γ max_a' Q(x', a') − Q(x, a) with w ← w + α δ φ / max(1, ‖φ‖²), is
//! [`QCredit::Team`]: every block learns from every agent's reward, and off-policy (ε near 1
//! early in training) those coupled updates diverge on SysAdmin from n = 5 machines on (star,
//! SysAdmin one-hot bases, 10 seeds: `Error::Diverged` on 10 of 10 with the single basis at
//! n = 5, with both bases at n = 10); with local errors the same runs reach q ≥ 0.99 at
//! n = 5 and match or beat LSPI at n = 10 and 50 (`examples/learner_matrix.rs`).
//!
//! # What makes it work beyond SysAdmin
//! Three parts of the learner, each measured on SysAdmin and the fire-fighting graph (the
//! closing note of the issue "learners beyond SysAdmin" has the numbers):
//! - **Reward centering** (Naik, Wan, Tomar & Sutton, *Reward Centering*, RLC 2024): r̄ is a
//!   running average of the reward (step [`QLearningConfig::reward_centering`]), so the weights
//!   learn Q − r̄/(1 − γ) and never have to travel to the large common offset r̄/(1 − γ) —
//!   negative in the fire-fighting graph, positive in SysAdmin. At the end r̄/(1 − γ) is added
//!   to the basis' constant feature, if it has one, so `q` again estimates discounted values.
//! - **Iterate averaging** (Polyak–Ruppert): the returned weights are the mean of the
//!   weights at the end of each episode once ε has finished decaying, which removes most of
//!   the noise a constant step size leaves in the last iterate.
//! - **A constant step size** α = 0.1: the former schedule 0.5·(1+k)^−½ reached its floor
//!   0.01 within 2 500 steps, too small to learn values over a 1/(1 − γ) = 20-step horizon.
//!
//! The basis matters too: use [`crate::basis::IndicatorCoding::OneHot`] indicators
//! ([`crate::basis::local_basis_coded`]); with the independent coding of LSPI a gradient
//! step favours the last value of each scope (see [`crate::basis::IndicatorCoding`]).
//!
//! # Divergence
//! Q-learning with function approximation can diverge. The learner stops with
//! [`Error::Diverged`] when a TD error is not finite, or when |Q(x, a)| exceeds
//! [`QLearningConfig::divergence_factor`] × max |r − r̄| / (1 − γ) (a true value is at most
//! max |r − r̄| / (1 − γ) in the centred scale, so an estimate a thousand times larger has
//! exploded).

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::baselines::{Exploration, LearningRate};
use crate::error::{Error, Result};
use crate::mdp::{Simulator, StepStatus};
use crate::qfunction::{LinearQFunction, LocalCredit, TdSession};

/// Which TD error coordinated Q-learning's blocks learn from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum QCredit {
    /// Every block from the team error δ = r − r̄ + γ max_a' Q(x', a') − Q(x, a), with r the sum
    /// of the agents' rewards (the paper's global variant), w ← w + α δ φ / max(1, ‖φ‖²).
    /// Measured on SysAdmin with the one-hot pair basis it diverged from n = 5 on (star,
    /// ring; `Error::Diverged` within the first 20 episodes, while ε was near 1): every block
    /// learns from every agent's reward, and off-policy the coupled updates can grow without
    /// bound.
    Team,
    /// Local errors (see [`TdStep::update_local`](crate::qfunction::TdStep::update_local)):
    /// each agent's share of the blocks learns the agent's own reward, every agent's step
    /// normalised by its own feature norm. Stable on every model and size of the learner
    /// matrix. The rewards must be local: a simulator that pays the whole team reward to one
    /// agent should use [`Team`](Self::Team).
    Local(LocalCredit),
}

impl Default for QCredit {
    fn default() -> Self {
        QCredit::Local(LocalCredit::Scope)
    }
}

/// The default [`QLearningConfig::max_episodes`]: 200 episodes per agent up to 5 agents.
pub const DEFAULT_MAX_EPISODES: usize = 1000;

/// Coordinated Q-learning settings.
///
/// Defaults: 200 episodes per agent, at most 1 000 ([`DEFAULT_MAX_EPISODES`]), of 100 steps
/// (20 000·n steps up to n = 5, 100 000 from there on), γ the simulator's, a constant step
/// size α = 0.1 (per agent, normalised by the agent's feature norm), ε from 1 to 0.05 over the
/// first half of training, local credit shared by scope ([`QCredit::default`]), reward
/// centering with step 0.01, averaging of the weights over the second half, divergence factor
/// 1000. They are the same on every model of the learner matrix (measured with the one-hot
/// pair basis: see the module docs and the README).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
#[non_exhaustive]
pub struct QLearningConfig {
    /// Training episodes per agent: episodes = min(this × number of agents,
    /// [`max_episodes`](Self::max_episodes)).
    pub episodes_per_agent: usize,
    /// Most training episodes whatever the number of agents, at least 1
    /// (default [`DEFAULT_MAX_EPISODES`]). Under local credit every step is one sample of
    /// each agent's own error for each agent's own share of the weights, so the samples per
    /// weight of a step do not fall as agents are added, and the budget need not keep
    /// growing with n; `usize::MAX` restores episodes = `episodes_per_agent` × n (for
    /// [`QCredit::Team`], whose one team error per step is shared by all the weights).
    pub max_episodes: usize,
    /// Steps per episode (each starts from `reset`).
    pub episode_length: usize,
    /// Discount γ in [0, 1); `None` (the default) takes the simulator's. A set value must
    /// equal the simulator's ([`Error::DiscountMismatch`]).
    pub discount: Option<f64>,
    /// Step-size schedule over the number of updates so far.
    pub learning_rate: LearningRate,
    /// ε-greedy exploration schedule over episodes.
    pub exploration: Exploration,
    /// Which TD error each block learns from (default [`QCredit::Local`] with
    /// [`LocalCredit::Scope`]).
    pub credit: QCredit,
    /// Cap on the run's predicted memory (the four per-episode traces, the averaged weights and the
    /// per-agent step buffers), checked before allocating ([`crate::memory::MemoryCap::DEFAULT`]).
    pub memory_cap: crate::memory::MemoryCap,
    /// Step size η of the running average reward r̄ ← r̄ + η (r − r̄) that centres the TD
    /// target, in [0, 1]; 0 turns centering off.
    pub reward_centering: f64,
    /// Return the mean of the end-of-episode weights over the episodes after ε's decay
    /// (Polyak–Ruppert averaging) instead of the last weights.
    pub average_weights: bool,
    /// |Q(x, a)| above this multiple of max |r − r̄| / (1 − γ) is divergence (> 1).
    pub divergence_factor: f64,
}

crate::builder::builder_steps!(QLearningConfig {
    with_episodes_per_agent => episodes_per_agent: usize,
    with_max_episodes => max_episodes: usize,
    with_episode_length => episode_length: usize,
    with_learning_rate => learning_rate: LearningRate,
    with_exploration => exploration: Exploration,
    with_credit => credit: QCredit,
    with_memory_cap => memory_cap: crate::memory::MemoryCap,
    with_reward_centering => reward_centering: f64,
    with_average_weights => average_weights: bool,
    with_divergence_factor => divergence_factor: f64,
} optional {
    with_discount => discount: f64,
});

impl Default for QLearningConfig {
    fn default() -> Self {
        QLearningConfig {
            episodes_per_agent: 200,
            max_episodes: DEFAULT_MAX_EPISODES,
            episode_length: 100,
            discount: None,
            learning_rate: LearningRate {
                initial: 0.1,
                exponent: 0.0,
                min: 0.1,
            },
            exploration: Exploration::default(),
            credit: QCredit::default(),
            memory_cap: crate::memory::MemoryCap::DEFAULT,
            reward_centering: 0.01,
            average_weights: true,
            divergence_factor: 1000.0,
        }
    }
}

impl QLearningConfig {
    /// The discount of a run whose config was resolved (`coordinated_q_learning` sets it from
    /// the simulator when `None`); NaN, which a run would report as divergence, if it was not.
    fn gamma(&self) -> f64 {
        self.discount.unwrap_or(f64::NAN)
    }

    /// The number of training episodes with `agents` agents:
    /// min(`episodes_per_agent` × max(1, agents), `max_episodes`).
    pub fn episodes(&self, agents: usize) -> usize {
        self.episodes_per_agent
            .saturating_mul(agents.max(1))
            .min(self.max_episodes)
    }

    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        for (field, count) in [
            (
                "QLearningConfig.episodes_per_agent",
                self.episodes_per_agent,
            ),
            ("QLearningConfig.max_episodes", self.max_episodes),
            ("QLearningConfig.episode_length", self.episode_length),
        ] {
            if count == 0 {
                return Err(Error::InvalidConfig {
                    field: field.into(),
                    value: count.to_string(),
                    reason: "must be at least 1".into(),
                });
            }
        }
        crate::learn::check_discount_opt("QLearningConfig.discount", self.discount)?;
        if !(0.0..=1.0).contains(&self.reward_centering) {
            return Err(Error::InvalidConfig {
                field: "QLearningConfig.reward_centering".into(),
                value: self.reward_centering.to_string(),
                reason: "must lie in [0, 1]".into(),
            });
        }
        if self.divergence_factor.is_nan() || self.divergence_factor <= 1.0 {
            return Err(Error::InvalidConfig {
                field: "QLearningConfig.divergence_factor".into(),
                value: self.divergence_factor.to_string(),
                reason: "must be above 1 (infinity turns the check off)".into(),
            });
        }
        self.learning_rate
            .validate()
            .map_err(|e| in_field("QLearningConfig.learning_rate", e))?;
        self.exploration
            .validate()
            .map_err(|e| in_field("QLearningConfig.exploration", e))
    }
}

/// A schedule's validation error as an [`Error::InvalidConfig`] of `field`.
fn in_field(field: &str, e: Error) -> Error {
    match e {
        Error::InvalidConfig { value, reason, .. } => Error::InvalidConfig {
            field: field.into(),
            value,
            reason,
        },
        e => e,
    }
}

/// The learning curve of a run, with the traces that show whether it is converging.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QLearningReport {
    /// Per training episode, (1/n) Σ_t γ^t r_t of the exploratory behaviour.
    pub episode_returns: Vec<f64>,
    /// ε used in each episode.
    pub epsilons: Vec<f64>,
    /// Environment steps taken.
    pub steps: u64,
    /// Per episode, the root mean square of its TD errors (with local rewards: of the agents'
    /// errors). A run that diverges shows it here first.
    pub td_error_rms: Vec<f64>,
    /// Per episode, the Euclidean norm of the weights at its end.
    pub weight_norms: Vec<f64>,
    /// The final average reward r̄ per step (the sum over agents' r̄_j with local rewards; 0
    /// without centering). r̄/(1 − γ) was added to the constant feature when `q` has one.
    pub reward_offset: f64,
    /// Whether r̄/(1 − γ) went into a constant feature (false: `q` estimates Q − r̄/(1 − γ)).
    pub offset_in_constant: bool,
    /// Episodes whose end weights were averaged into the result (0: the last weights).
    pub averaged_episodes: usize,
}

/// Trains `q` online in `env` by coordinated Q-learning, starting from its current weights.
///
/// The steps run through a [`TdSession`] (one sweep over the blocks per step): team updates
/// for [`QCredit::Team`], local updates for [`QCredit::Local`]. On success `q` holds the
/// averaged weights (or the last ones, without averaging), with the reward offset r̄/(1 − γ)
/// (summed over the agents' r̄_j with local credit) added to its constant feature when it has
/// one.
///
/// `env` may have any state type the Q-function reads ([`crate::basis::QState`]):
/// `Vec<usize>` for factored models, `Vec<f64>` for real feature blocks
/// ([`crate::basis::real`]), a [`TiledState`](crate::basis::TiledState) of a simulator with
/// tile-coded observations ([`crate::basis::tiles`]), or a state type of the user's own.
///
/// # Errors
/// [`Error::InvalidConfig`] for a bad config; [`Error::Diverged`] when a TD error becomes
/// non-finite or |Q(x, a)| explodes (see the module docs); errors of the environment or of
/// `q` (a state or action that does not fit). On an error `q` holds the weights after every
/// completed step (not averaged), with the reward offset added as on success.
///
/// # Complexity
/// Per step, [`QCredit::Team`]: a max pass for the behaviour's greedy action, the forward
/// half of one for max_a' Q(x', a'), and O(nnz φ). [`QCredit::Local`]: a full max pass for
/// the joint greedy a'* (its per-block values are needed), plus O(blocks + Σ_b |K_b| + nnz φ)
/// for the local errors. Per episode: O(number of features) for the traces and the average.
pub fn coordinated_q_learning<E, R>(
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
    config.validate()?;
    let gamma =
        crate::mdp::resolve_discount("QLearningConfig.discount", config.discount, env.discount())?;
    // The run's config, its discount resolved (read through `QLearningConfig::gamma`).
    let resolved = QLearningConfig {
        discount: Some(gamma),
        ..config.clone()
    };
    let config = &resolved;
    crate::mdp::check_same_action_counts(q.basis().action_counts(), env.action_counts())?;
    let n = env.num_agents();
    let episodes = config.episodes(n);
    let mut need = crate::memory::MemoryEstimate::new("coordinated Q-learning");
    // Four per-episode traces, the sum of averaged weights, the per-agent step buffers, and
    // the local credit's per-feature block index, per-block values and sharing lists.
    let blocks = q.basis().blocks().len() as u128;
    let sharing: u128 = q
        .basis()
        .blocks()
        .iter()
        .map(|b| 1 + b.agent_scope().len() as u128)
        .sum();
    need.add_u128::<f64>(episodes as u128 * 4)
        .add::<f64>(if config.average_weights {
            q.num_features()
        } else {
            0
        })
        .add_u128::<f64>(n as u128 * 5);
    if matches!(config.credit, QCredit::Local(_)) {
        need.add::<usize>(q.num_features())
            .add_u128::<f64>(blocks * 8 + n as u128 * 6)
            .add_u128::<usize>(sharing + blocks + 1);
    }
    config.memory_cap.check(&need)?;
    let mut run = Run {
        counts: env.action_counts().to_vec(),
        n,
        action: vec![0; n],
        rewards: vec![0.0; n],
        offsets: vec![0.0; n],
        reward_scale: 0.0,
        squared_errors: (0.0, 0),
        average: Average::new(config, episodes, q.num_features()),
        report: QLearningReport {
            episode_returns: Vec::with_capacity(episodes),
            epsilons: Vec::with_capacity(episodes),
            steps: 0,
            td_error_rms: Vec::with_capacity(episodes),
            weight_norms: Vec::with_capacity(episodes),
            reward_offset: 0.0,
            offset_in_constant: false,
            averaged_episodes: 0,
        },
    };
    let result = match config.credit {
        QCredit::Local(credit) => run.local_rewards(env, q, config, episodes, credit, rng),
        _ => run.global_reward(env, q, config, episodes, rng),
    };
    if result.is_ok() {
        run.report.averaged_episodes = run.average.count;
        if let Some(mean) = run.average.mean() {
            q.set_weights(&mean)?;
        }
    }
    let offset: f64 = run.offsets.iter().sum();
    run.report.reward_offset = offset;
    if offset != 0.0
        && let Some(c) = q.constant_feature()
    {
        q.weights_mut()[c] += offset / (1.0 - config.gamma());
        run.report.offset_in_constant = true;
    }
    result.map(|()| run.report)
}

/// The running mean of the end-of-episode weights after ε's decay.
struct Average {
    /// The first episode averaged (`usize::MAX`: averaging off).
    from: usize,
    sum: Vec<f64>,
    count: usize,
}

impl Average {
    fn new(config: &QLearningConfig, episodes: usize, k: usize) -> Self {
        if !config.average_weights {
            return Average {
                from: usize::MAX,
                sum: Vec::new(),
                count: 0,
            };
        }
        // The first episode whose ε is the final one ([`Exploration::at`]).
        let span = config.exploration.decay_fraction * episodes as f64;
        let from = (span.ceil() as usize).min(episodes.saturating_sub(1));
        Average {
            from,
            sum: vec![0.0; k],
            count: 0,
        }
    }

    /// Adds the weights at the end of `episode` if it is averaged.
    fn add(&mut self, episode: usize, weights: &[f64]) {
        if episode >= self.from {
            for (s, w) in self.sum.iter_mut().zip(weights) {
                *s += w;
            }
            self.count += 1;
        }
    }

    fn mean(&self) -> Option<Vec<f64>> {
        (self.count > 0).then(|| self.sum.iter().map(|s| s / self.count as f64).collect())
    }
}

/// The buffers and report of a run.
struct Run {
    counts: Vec<usize>,
    n: usize,
    action: Vec<usize>,
    rewards: Vec<f64>,
    /// The running average reward r̄ (global reward: in `offsets[0]`; local: r̄_j per agent).
    offsets: Vec<f64>,
    /// max |r − r̄| seen so far (the scale of the divergence check).
    reward_scale: f64,
    /// Σ δ² and the number of errors in the current episode.
    squared_errors: (f64, u64),
    average: Average,
    report: QLearningReport,
}

impl Run {
    /// Draws whether the step explores with probability `eps`; if so, a uniform joint action
    /// into `action`.
    fn explore<R: Rng + ?Sized>(&mut self, eps: f64, rng: &mut R) -> bool {
        let explore = rng.random::<f64>() < eps;
        if explore {
            for (a, &c) in self.action.iter_mut().zip(&self.counts) {
                *a = rng.random_range(0..c);
            }
        }
        explore
    }

    /// Takes the step from `state` with `action` into `next`, adds its reward to the
    /// episode's discounted return, and returns the global reward, the step size and whether
    /// the target bootstraps.
    fn act<E, R>(
        &mut self,
        env: &E,
        state: &E::State,
        next: &mut E::State,
        config: &QLearningConfig,
        ret: &mut (f64, f64),
        rng: &mut R,
    ) -> Result<(f64, f64, StepStatus)>
    where
        E: Simulator,
        R: Rng + ?Sized,
    {
        let status = env.step_into(state, &self.action, next, &mut self.rewards, &mut &mut *rng)?;
        let r: f64 = self.rewards.iter().sum();
        ret.0 += ret.1 * r / self.n.max(1) as f64;
        ret.1 *= config.gamma();
        let alpha = config.learning_rate.at(self.report.steps);
        self.report.steps += 1;
        Ok((r, alpha, status))
    }

    /// The centred reward r − r̄ of `offset` r̄, which then moves toward r; widens the
    /// divergence scale.
    fn centre(&mut self, slot: usize, r: f64, config: &QLearningConfig) -> f64 {
        let offset = &mut self.offsets[slot];
        let centred = r - *offset;
        *offset += config.reward_centering * centred;
        if centred.abs() > self.reward_scale {
            self.reward_scale = centred.abs();
        }
        centred
    }

    /// Agent `slot`'s centred reward r_j − r̄_j, whose r̄_j then moves toward r_j (the scale of
    /// the divergence check is the team's, widened by the caller).
    fn centre_local(&mut self, slot: usize, r: f64, config: &QLearningConfig) -> f64 {
        let offset = &mut self.offsets[slot];
        let centred = r - *offset;
        *offset += config.reward_centering * centred;
        centred
    }

    /// Refuses an exploded estimate: |Q(x, a)| above the divergence factor times
    /// max |r − r̄| / (1 − γ).
    fn check_explosion(&self, value: f64, config: &QLearningConfig, episode: usize) -> Result<()> {
        let bound = config.divergence_factor * self.reward_scale / (1.0 - config.gamma());
        if self.reward_scale > 0.0 && value.abs() > bound {
            return Err(Error::Diverged {
                learner: LEARNER,
                at: format!("step {} (episode {episode})", self.report.steps),
                quantity: format!(
                    "Q(x, a) (above {} × max |r − mean r| / (1 − γ) = {bound:e})",
                    config.divergence_factor
                ),
                value,
            });
        }
        Ok(())
    }

    /// Ends an episode: its return, ε, TD-error RMS and weight norm, and the average.
    fn record(&mut self, ret: (f64, f64), eps: f64, episode: usize, weights: &[f64]) {
        self.report.episode_returns.push(ret.0);
        self.report.epsilons.push(eps);
        let (sq, count) = std::mem::take(&mut self.squared_errors);
        self.report.td_error_rms.push(if count > 0 {
            (sq / count as f64).sqrt()
        } else {
            0.0
        });
        self.report
            .weight_norms
            .push(weights.iter().map(|w| w * w).sum::<f64>().sqrt());
        self.average.add(episode, weights);
    }

    /// Global-reward Q-learning through a TD session. An early return drops the session,
    /// which applies the update of the last completed step.
    fn global_reward<E, R>(
        &mut self,
        env: &E,
        q: &mut LinearQFunction,
        config: &QLearningConfig,
        episodes: usize,
        rng: &mut R,
    ) -> Result<()>
    where
        E: Simulator,
        E::State: crate::basis::QState,
        R: Rng + ?Sized,
    {
        let mut session = TdSession::new(q);
        let mut spare = None;
        for episode in 0..episodes {
            let eps = config.exploration.at(episode, episodes);
            let mut state = env.reset(&mut &mut *rng);
            // The next state's buffer, reused across episodes.
            let mut next = spare.take().unwrap_or_else(|| state.clone());
            let mut ep = session.start(&state)?;
            let mut ret = (0.0, 1.0);
            for _ in 0..config.episode_length {
                if !self.explore(eps, rng) {
                    ep.greedy()?;
                    self.action.copy_from_slice(ep.action());
                }
                let (r, alpha, status) = self.act(env, &state, &mut next, config, &mut ret, rng)?;
                let r = self.centre(0, r, config);
                let mut step = ep.step(&self.action, &next)?;
                self.check_explosion(step.current().value, config, episode)?;
                let target = if status.terminated {
                    r
                } else {
                    r + config.gamma() * step.max_value()?
                };
                let steps = self.report.steps;
                let lms = step
                    .update(target, alpha)
                    .map_err(|e| relabel(e, steps, episode))?;
                self.squared_errors.0 += lms.delta * lms.delta;
                self.squared_errors.1 += 1;
                std::mem::swap(&mut state, &mut next);
                if status.terminated || status.truncated {
                    break;
                }
            }
            spare = Some(next);
            self.record(ret, eps, episode, session.weights());
        }
        session.finish();
        Ok(())
    }

    /// Local-reward Q-learning through a TD session with local credit: each agent's share of
    /// the blocks moves with its own error δ_j = r_j − r̄_j + γ Q_j(x', a'*) − Q_j(x, a).
    fn local_rewards<E, R>(
        &mut self,
        env: &E,
        q: &mut LinearQFunction,
        config: &QLearningConfig,
        episodes: usize,
        credit: LocalCredit,
        rng: &mut R,
    ) -> Result<()>
    where
        E: Simulator,
        E::State: crate::basis::QState,
        R: Rng + ?Sized,
    {
        let mut session = TdSession::with_local_credit(q, credit);
        let mut centred = vec![0.0; self.n];
        let mut spare = None;
        for episode in 0..episodes {
            let eps = config.exploration.at(episode, episodes);
            let mut state = env.reset(&mut &mut *rng);
            // The next state's buffer, reused across episodes.
            let mut next = spare.take().unwrap_or_else(|| state.clone());
            let mut ep = session.start(&state)?;
            let mut ret = (0.0, 1.0);
            for _ in 0..config.episode_length {
                if !self.explore(eps, rng) {
                    ep.greedy()?;
                    self.action.copy_from_slice(ep.action());
                }
                let (_, alpha, status) = self.act(env, &state, &mut next, config, &mut ret, rng)?;
                let mut team = 0.0;
                for (j, c) in centred.iter_mut().enumerate() {
                    *c = self.centre_local(j, self.rewards[j], config);
                    team += *c;
                }
                self.reward_scale = self.reward_scale.max(team.abs());
                let step = ep.step(&self.action, &next)?;
                self.check_explosion(step.current().value, config, episode)?;
                let steps = self.report.steps;
                let up = step
                    .update_local(&centred, config.gamma(), !status.terminated, alpha)
                    .map_err(|e| relabel(e, steps, episode))?;
                self.squared_errors.0 += up.squared_errors;
                self.squared_errors.1 += self.n as u64;
                std::mem::swap(&mut state, &mut next);
                if status.terminated || status.truncated {
                    break;
                }
            }
            spare = Some(next);
            self.record(ret, eps, episode, session.weights());
        }
        session.finish();
        Ok(())
    }
}

/// The learner named in its errors.
const LEARNER: &str = "coordinated Q-learning";

/// A session's divergence error, located in the run (step `steps`, counted from 1).
fn relabel(e: Error, steps: u64, episode: usize) -> Error {
    match e {
        Error::Diverged {
            quantity, value, ..
        } => Error::Diverged {
            learner: LEARNER,
            at: format!("step {steps} (episode {episode})"),
            quantity,
            value,
        },
        e => e,
    }
}
