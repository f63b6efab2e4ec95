//! Coordinated Q-learning (Guestrin, Lagoudakis & Parr 2002, Section 4): online linear
//! Q-learning whose every maximisation — the greedy action and max_a' Q(x', a') in the TD
//! target — is a max pass over the coordination graph, never a loop over joint actions.
//!
//! With the global reward, Δ = r + γ max_a' Q(x', a') − Q(x, a) and w ← w + α Δ φ(x, a) / ‖φ‖²
//! (normalised LMS: the step does not grow with the number of agents). With local rewards,
//! each agent j's terms use their own error Δ_j = r_j + γ Q_j(x', a'*) − Q_j(x, a), where a'* is
//! the joint greedy action, and Q_j sums the blocks j owns.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::baselines::{Exploration, LearningRate};
use crate::error::{Error, Result};
use crate::mdp::{Simulator, StepStatus};
use crate::qfunction::{LinearQFunction, SparseFeatures, TdSession};

/// Coordinated Q-learning settings.
///
/// Defaults: 40 episodes per agent of 100 steps (4 000·n steps), γ = 0.95, step size
/// α_k = max(0.01, 0.5·(1+k)^−0.5) over steps k, ε from 1 to 0.05 over the first half of
/// training, global reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct QLearningConfig {
    /// Training episodes per agent (episodes = this × number of agents).
    pub episodes_per_agent: usize,
    /// Steps per episode (each starts from `reset`).
    pub episode_length: usize,
    /// Discount γ in [0, 1).
    pub discount: f64,
    /// Step-size schedule over the number of updates so far.
    pub learning_rate: LearningRate,
    /// ε-greedy exploration schedule over episodes.
    pub exploration: Exploration,
    /// Use each agent's own reward for its own terms (the paper's local variant).
    pub local_rewards: bool,
    /// Cap on the run's predicted memory (the learning curve, 2 × episodes `f64`, and the
    /// per-agent step buffers), checked before allocating ([`crate::memory::MemoryCap::DEFAULT`]).
    pub memory_cap: crate::memory::MemoryCap,
}

impl Default for QLearningConfig {
    fn default() -> Self {
        QLearningConfig {
            episodes_per_agent: 40,
            episode_length: 100,
            discount: 0.95,
            learning_rate: LearningRate {
                initial: 0.5,
                exponent: 0.5,
                min: 0.01,
            },
            exploration: Exploration::default(),
            local_rewards: false,
            memory_cap: crate::memory::MemoryCap::DEFAULT,
        }
    }
}

impl QLearningConfig {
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
        if !(0.0..1.0).contains(&self.discount) {
            return Err(Error::InvalidConfig {
                field: "QLearningConfig.discount".into(),
                value: self.discount.to_string(),
                reason: "must lie in [0, 1)".into(),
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

/// The learning curve of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QLearningReport {
    /// Per training episode, (1/n) Σ_t γ^t r_t of the exploratory behaviour.
    pub episode_returns: Vec<f64>,
    /// ε used in each episode.
    pub epsilons: Vec<f64>,
    /// Environment steps taken.
    pub steps: u64,
}

/// Trains `q` online in `env` by coordinated Q-learning, starting from its current weights.
///
/// With the global reward the steps run through a [`TdSession`] (one sweep over the blocks
/// per step); with local rewards, through the per-feature primitives of [`LinearQFunction`].
///
/// # Errors
/// [`Error::InvalidConfig`] for a bad config; [`Error::Diverged`] when a TD error becomes
/// non-finite (the step size or the rewards made the weights diverge); errors of the
/// environment or of `q` (a state or action that does not fit). On an error `q` holds the
/// weights after every completed step.
///
/// # Complexity
/// Per step: a max pass for the behaviour's greedy action, the forward half of one for
/// max_a' Q(x', a'), and O(nnz φ).
pub fn coordinated_q_learning<E, R>(
    env: &E,
    q: &mut LinearQFunction,
    config: &QLearningConfig,
    rng: &mut R,
) -> Result<QLearningReport>
where
    E: Simulator<State = Vec<usize>>,
    R: Rng + ?Sized,
{
    config.validate()?;
    crate::mdp::check_discount_matches(
        "QLearningConfig.discount",
        config.discount,
        env.discount(),
    )?;
    let n = env.num_agents();
    let episodes = config.episodes_per_agent.saturating_mul(n.max(1));
    let mut need = crate::memory::MemoryEstimate::new("coordinated Q-learning");
    need.add_u128::<f64>((config.episodes_per_agent as u128 * n.max(1) as u128) * 2)
        .add_u128::<f64>(n as u128 * 4);
    config.memory_cap.check(&need)?;
    let mut run = Run {
        counts: env.action_counts().to_vec(),
        n,
        action: vec![0; n],
        next_state: Vec::new(),
        rewards: vec![0.0; n],
        report: QLearningReport {
            episode_returns: Vec::with_capacity(episodes),
            epsilons: Vec::with_capacity(episodes),
            steps: 0,
        },
    };
    if config.local_rewards {
        run.local_rewards(env, q, config, episodes, rng)?;
    } else {
        run.global_reward(env, q, config, episodes, rng)?;
    }
    Ok(run.report)
}

/// The buffers and report of a run.
struct Run {
    counts: Vec<usize>,
    n: usize,
    action: Vec<usize>,
    next_state: Vec<usize>,
    rewards: Vec<f64>,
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

    /// Takes the step from `state` with `action` into `next_state`, adds its reward to the
    /// episode's discounted return, and returns the global reward, the step size and whether
    /// the target bootstraps.
    fn act<E, R>(
        &mut self,
        env: &E,
        state: &Vec<usize>,
        config: &QLearningConfig,
        ret: &mut (f64, f64),
        rng: &mut R,
    ) -> Result<(f64, f64, StepStatus)>
    where
        E: Simulator<State = Vec<usize>>,
        R: Rng + ?Sized,
    {
        if self.next_state.len() != state.len() {
            self.next_state = state.clone();
        }
        let status = env.step_into(
            state,
            &self.action,
            &mut self.next_state,
            &mut self.rewards,
            &mut &mut *rng,
        )?;
        let r: f64 = self.rewards.iter().sum();
        ret.0 += ret.1 * r / self.n.max(1) as f64;
        ret.1 *= config.discount;
        let alpha = config.learning_rate.at(self.report.steps);
        self.report.steps += 1;
        Ok((r, alpha, status))
    }

    /// Ends an episode.
    fn record(&mut self, ret: (f64, f64), eps: f64) {
        self.report.episode_returns.push(ret.0);
        self.report.epsilons.push(eps);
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
        E: Simulator<State = Vec<usize>>,
        R: Rng + ?Sized,
    {
        let mut session = TdSession::new(q);
        for episode in 0..episodes {
            let eps = config.exploration.at(episode, episodes);
            let mut state = env.reset(&mut &mut *rng);
            let mut ep = session.start(&state)?;
            let mut ret = (0.0, 1.0);
            for _ in 0..config.episode_length {
                if !self.explore(eps, rng) {
                    ep.greedy()?;
                    self.action.copy_from_slice(ep.action());
                }
                let (r, alpha, status) = self.act(env, &state, config, &mut ret, rng)?;
                let mut step = ep.step(&self.action, &self.next_state)?;
                let target = if status.terminated {
                    r
                } else {
                    r + config.discount * step.max_value()?
                };
                let steps = self.report.steps;
                step.update(target, alpha)
                    .map_err(|e| relabel(e, steps, episode))?;
                std::mem::swap(&mut state, &mut self.next_state);
                if status.terminated || status.truncated {
                    break;
                }
            }
            self.record(ret, eps);
        }
        session.finish();
        Ok(())
    }

    /// Local-reward Q-learning: each agent's terms move with their own error
    /// Δ_j = r_j + γ Q_j(x', a'*) − Q_j(x, a).
    fn local_rewards<E, R>(
        &mut self,
        env: &E,
        q: &mut LinearQFunction,
        config: &QLearningConfig,
        episodes: usize,
        rng: &mut R,
    ) -> Result<()>
    where
        E: Simulator<State = Vec<usize>>,
        R: Rng + ?Sized,
    {
        let owner = feature_owners(q);
        let mut ws = q.workspace();
        let (mut phi, mut next_phi) = (SparseFeatures::default(), SparseFeatures::default());
        let mut delta_j = vec![0.0; self.n];
        let mut a_star = vec![0usize; self.n];
        for episode in 0..episodes {
            let eps = config.exploration.at(episode, episodes);
            let mut state = env.reset(&mut &mut *rng);
            let mut ret = (0.0, 1.0);
            for _ in 0..config.episode_length {
                if !self.explore(eps, rng) {
                    q.greedy(&mut ws, &state)?;
                    self.action.copy_from_slice(ws.action());
                }
                let (_, alpha, status) = self.act(env, &state, config, &mut ret, rng)?;
                q.features_into(&mut ws, &state, &self.action, &mut phi)?;
                let norm2 = phi.values.iter().map(|v| v * v).sum::<f64>().max(1.0);
                delta_j.copy_from_slice(&self.rewards);
                for (&i, &v) in phi.indices.iter().zip(&phi.values) {
                    delta_j[owner[i]] -= q.weights()[i] * v;
                }
                if !status.terminated {
                    q.greedy(&mut ws, &self.next_state)?;
                    a_star.copy_from_slice(ws.action());
                    q.features_into(&mut ws, &self.next_state, &a_star, &mut next_phi)?;
                    for (&i, &v) in next_phi.indices.iter().zip(&next_phi.values) {
                        delta_j[owner[i]] += config.discount * q.weights()[i] * v;
                    }
                }
                if let Some(j) = delta_j.iter().position(|d| !d.is_finite()) {
                    return Err(Error::Diverged {
                        learner: LEARNER,
                        at: format!("step {} (episode {episode})", self.report.steps),
                        quantity: format!("TD error of agent {j}"),
                        value: delta_j[j],
                    });
                }
                let w = q.weights_mut();
                for (&i, &v) in phi.indices.iter().zip(&phi.values) {
                    w[i] += alpha * delta_j[owner[i]] * v / norm2;
                }
                std::mem::swap(&mut state, &mut self.next_state);
                if status.terminated || status.truncated {
                    break;
                }
            }
            self.record(ret, eps);
        }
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

/// The agent owning each feature.
pub(crate) fn feature_owners(q: &LinearQFunction) -> Vec<usize> {
    let mut owner = vec![0; q.num_features()];
    for (k, b) in q.basis().blocks().iter().enumerate() {
        let (lo, hi) = (
            q.feature_offset(k).unwrap_or(0),
            q.feature_offset(k + 1).unwrap_or(0),
        );
        owner[lo..hi].fill(b.owner().index());
    }
    owner
}
