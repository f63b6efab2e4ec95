//! DR and DVF: the distributed baselines of Schneider, Wong, Moore & Riedmiller, *Distributed
//! Value Functions* (ICML 1999), as the coordinated-RL papers compare against them.
//!
//! Every agent i learns its own tabular Q-function Q_i(s_i, a_i) over its **local state** s_i
//! (SysAdmin: (S_i, L_i), 9 values) and its own actions, online in the environment, with
//! ε-greedy exploration; no agent ever sees the joint state or joint action. The agents are
//! coupled only through their neighbourhood N(i) in the undirected network
//! ([`LocalView::neighbours`]; SysAdmin: its network, undirected). Write N⁺(i) = N(i) ∪ {i} and
//!
//! f(i, j) = 1 / |N⁺(j)|  for j ∈ N⁺(i) (0 otherwise),
//!
//! the share of agent j's quantity that goes to agent i: **each agent j splits its reward (DR) or
//! its value (DVF) equally among itself and its neighbours**. Since the neighbourhood is
//! symmetric, Σ_{i ∈ N⁺(j)} f(i, j) = 1: nothing is created or lost, and under DR the shaped rewards
//! of all agents still sum to the team reward.
//!
//! - **DR** (distributed reward): agent i learns from r̃_i = Σ_{j ∈ N⁺(i)} f(i, j) R_j,
//!   Q_i(s_i, a_i) += α (r̃_i + γ max_a Q_i(s'_i, a) − Q_i(s_i, a_i)).
//! - **DVF** (distributed value function): agent i learns from its own reward R_i and the
//!   neighbour-weighted next values,
//!   Q_i(s_i, a_i) += α (R_i + γ Σ_{j ∈ N⁺(i)} f(i, j) max_a Q_j(s'_j, a) − Q_i(s_i, a_i)).
//!
//! This is the reading of issue 5 and the spec (f(i, j) = 1/|N(j) ∪ {j}|, j ranging over i and
//! its neighbours); it is Schneider et al.'s weighting with every node dividing equally. All
//! agents update synchronously: the DVF targets of a step use the tables as they were before
//! any agent's update of that step. R_j is agent j's local reward of the step as reported by
//! [`Simulator::step_into`]. A terminal next state is not bootstrapped (its values count as 0);
//! a truncated one is.
//!
//! The learned policy [`LocalGreedyPolicy`] has each agent act greedily on its own table
//! (ties go to the lowest action index; in SysAdmin, Noop).
//!
//! The local state of an agent comes from a [`LocalView`]: [`FactoredLocalView`] gives one for
//! any factored MDP (an agent's local state is the joint value of its local state variables,
//! its neighbours those it is coupled with in the DBN or the rewards); SysAdmin implements it
//! directly (s_i = 3·S_i + L_i, the same numbering); any other environment whose agents have
//! small discrete local states can implement it.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::{AgentId, Policy, Simulator};
pub use crate::mdp::{FactoredLocalView, LocalView};
use crate::memory::{MemoryCap, MemoryEstimate};

/// Which distributed scheme couples the agents.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum DistributedScheme {
    /// DR: neighbour-weighted rewards, own next value.
    Reward,
    /// DVF: own reward, neighbour-weighted next values.
    ValueFunction,
}

impl DistributedScheme {
    /// "dr" or "dvf".
    pub fn name(self) -> &'static str {
        match self {
            DistributedScheme::Reward => "dr",
            DistributedScheme::ValueFunction => "dvf",
        }
    }
}

/// The step size of a table entry after k earlier updates of that entry:
/// α_k = max(`min`, `initial` · (1 + k)^(−`exponent`)).
///
/// Defaults: `initial = 1.0`, `exponent = 0.6`, `min = 0.05` (see [`DistributedConfig`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LearningRate {
    /// α_0, in (0, 1].
    pub initial: f64,
    /// Polynomial decay exponent, ≥ 0 (0: constant step size).
    pub exponent: f64,
    /// Floor, in [0, `initial`]: keeps tracking the neighbours' changing policies.
    pub min: f64,
}

impl Default for LearningRate {
    fn default() -> Self {
        LearningRate {
            initial: 1.0,
            exponent: 0.6,
            min: 0.05,
        }
    }
}

impl LearningRate {
    /// α after `updates` earlier updates of the entry.
    pub fn at(&self, updates: u64) -> f64 {
        (self.initial * (1.0 + updates as f64).powf(-self.exponent)).max(self.min)
    }

    /// The fewest earlier updates from which [`at`](Self::at) is `min` (`u64::MAX` if never):
    /// the schedule is non-increasing, so from there on a learner can skip the power.
    pub(crate) fn floor_from(&self) -> u64 {
        if self.at(u64::MAX) != self.min {
            return u64::MAX;
        }
        let (mut lo, mut hi) = (0u64, u64::MAX);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if self.at(mid) == self.min {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        lo
    }

    pub(crate) fn validate(&self) -> Result<()> {
        let ok = self.initial > 0.0
            && self.initial <= 1.0
            && self.exponent >= 0.0
            && self.exponent.is_finite()
            && self.min >= 0.0
            && self.min <= self.initial;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidConfig {
                field: "learning_rate".into(),
                value: format!("{self:?}"),
                reason: "needs 0 < initial <= 1, a finite exponent >= 0 and 0 <= min <= initial"
                    .into(),
            })
        }
    }
}

/// The exploration rate of training episode e out of E: linear from `start` to `end` over the
/// first `decay_fraction`·E episodes, then `end`. Each agent independently takes a uniformly
/// random action with probability ε, its greedy action otherwise.
///
/// Defaults: `start = 1.0`, `end = 0.05`, `decay_fraction = 0.5` (see [`DistributedConfig`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Exploration {
    /// ε of the first episode, in [0, 1].
    pub start: f64,
    /// ε after the decay, in [0, 1].
    pub end: f64,
    /// Fraction of the training episodes over which ε decays, in [0, 1] (0: `end` throughout).
    pub decay_fraction: f64,
}

impl Default for Exploration {
    fn default() -> Self {
        Exploration {
            start: 1.0,
            end: 0.05,
            decay_fraction: 0.5,
        }
    }
}

impl Exploration {
    /// ε of episode `episode` (counting from 0) out of `episodes`.
    pub fn at(&self, episode: usize, episodes: usize) -> f64 {
        let span = self.decay_fraction * episodes as f64;
        let e = episode as f64;
        if e >= span {
            return self.end;
        }
        self.start + (self.end - self.start) * (e / span)
    }

    pub(crate) fn validate(&self) -> Result<()> {
        let unit = |x: f64| (0.0..=1.0).contains(&x);
        if unit(self.start) && unit(self.end) && unit(self.decay_fraction) {
            Ok(())
        } else {
            Err(Error::InvalidConfig {
                field: "exploration".into(),
                value: format!("{self:?}"),
                reason: "start, end and decay_fraction must lie in [0, 1]".into(),
            })
        }
    }
}

/// Settings of [`train_distributed`], the same for DR and DVF and at every size.
///
/// Defaults: `episodes_per_agent = 50`, `episode_length = 100`, `discount = None` (the simulator's),
/// `learning_rate` = [`LearningRate::default`] (α_k = max(0.05, (1 + k)^−0.6)),
/// `exploration` = [`Exploration::default`] (ε from 1 to 0.05 over the first half, then 0.05).
///
/// **Budget.** Training runs `episodes_per_agent`·n episodes of `episode_length` steps, each from
/// [`Simulator::reset`]: 5,000·n environment steps by default, and every agent updates its
/// table at every step. That is 8⅓ times the spec's LSPI data budget of 600·n samples (40·n
/// episodes of 15 steps); it scales with n like the spec's budget does. Episodes are as long as
/// the evaluation horizon (100 steps) so that the learners see the states the evaluation
/// reaches — under a mostly greedy policy machines fail only after tens of steps.
///
/// **How the defaults were chosen.** A short sweep on SysAdmin star and ring with n = 3, 8
/// training seeds each, every policy evaluated by 2,000 runs of the protocol: the value per
/// agent of DR and DVF levels off from about 25·n episodes of 100 steps (5·n and 10·n episodes
/// are clearly worse for DVF, and so is the spec's LSPI budget of 40·n episodes of 15 steps);
/// a constant step size (exponent 0) is much worse, floors of 0.02 and 0.05 are alike and 0.1
/// is worse for DVF; ε_end ∈ {0.01, 0.05, 0.1} and decay fractions {0.2, 0.5, 0.8} are alike.
/// The defaults are the best of that handful, not tuned per topology or size. Whatever the
/// budget, an occasional training run (about one in ten for DVF) ends in a policy that never
/// reboots in some local state and is worth about 3.1 per agent instead of 4.2.
///
/// **A property of the weighting.** Row sums Σ_j f(i, j) may exceed 1 (the centre of a star
/// of n machines gets 1/n + (n − 1)/2 of its neighbours' values), but the column sums are 1, so
/// the coupling x ↦ γ F x of the agents' values is a γ-contraction in the ℓ1 norm over agents
/// and the DVF values stay bounded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
#[non_exhaustive]
pub struct DistributedConfig {
    /// Training episodes per agent (total episodes = this · n; 50).
    pub episodes_per_agent: usize,
    /// Steps per training episode (100).
    pub episode_length: usize,
    /// Discount factor γ of the local Q-learning targets; `None` (the default) takes the
    /// simulator's. A set value must equal the simulator's ([`Error::DiscountMismatch`]).
    pub discount: Option<f64>,
    /// Step-size schedule per table entry.
    pub learning_rate: LearningRate,
    /// Exploration schedule over the episodes.
    pub exploration: Exploration,
    /// Cap on the predicted memory of a run ([`DistributedConfig::memory_estimate`]), checked
    /// before the tables are allocated ([`MemoryCap::DEFAULT`], 4 GiB).
    pub memory_cap: MemoryCap,
}

crate::builder::builder_steps!(DistributedConfig {
    with_episodes_per_agent => episodes_per_agent: usize,
    with_episode_length => episode_length: usize,
    with_learning_rate => learning_rate: LearningRate,
    with_exploration => exploration: Exploration,
    with_memory_cap => memory_cap: MemoryCap,
} optional {
    with_discount => discount: f64,
});

impl Default for DistributedConfig {
    fn default() -> Self {
        DistributedConfig {
            episodes_per_agent: 50,
            episode_length: 100,
            discount: None,
            learning_rate: LearningRate::default(),
            exploration: Exploration::default(),
            memory_cap: MemoryCap::DEFAULT,
        }
    }
}

impl DistributedConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for zero episodes or episode length, a discount outside
    /// [0, 1), or an invalid schedule.
    pub fn validate(&self) -> Result<()> {
        super::check_counts(
            "episodes_per_agent, episode_length",
            &[self.episodes_per_agent, self.episode_length],
        )?;
        super::check_discount_opt("DistributedConfig.discount", self.discount)?;
        self.learning_rate.validate()?;
        self.exploration.validate()
    }

    /// The predicted dominant allocations of a run: per agent, a Q-table of local states ×
    /// actions `f64` and a visit count per entry (`table_entries` = Σ_i local states · actions),
    /// the learning curve (2 × episodes `f64`) and the coupling and step buffers (O(n + Σ_i
    /// |N⁺(i)|), `coupling_entries`).
    pub fn memory_estimate(
        &self,
        table_entries: u128,
        episodes: u128,
        coupling_entries: u128,
    ) -> MemoryEstimate {
        let mut need = MemoryEstimate::new("DR/DVF tables");
        need.add_u128::<f64>(table_entries)
            .add_u128::<u64>(table_entries)
            .add_u128::<f64>(episodes.saturating_mul(2))
            .add_u128::<f64>(coupling_entries.saturating_mul(2));
        need
    }
}

/// The coupling of the agents: closed neighbourhoods N⁺(i) and the weights f(i, j) = 1/|N⁺(j)|.
#[derive(Clone, Debug, PartialEq)]
struct Coupling {
    /// N⁺(i) = N(i) ∪ {i}, sorted.
    closed: Vec<Vec<usize>>,
    /// f(i, j) for j in `closed[i]`, in the same order.
    weights: Vec<Vec<f64>>,
}

impl Coupling {
    /// From the open neighbourhoods N(i), checked.
    fn new(neighbours: &[Vec<AgentId>]) -> Result<Self> {
        let n = neighbours.len();
        let bad = |reason: String| Error::InvalidConfig {
            field: "neighbours".into(),
            value: format!("{n} agents"),
            reason,
        };
        let mut closed = Vec::with_capacity(n);
        for (i, nb) in neighbours.iter().enumerate() {
            let mut c: Vec<usize> = nb.iter().map(|j| j.index()).collect();
            if let Some(&j) = c.iter().find(|&&j| j >= n || j == i) {
                return Err(bad(format!("agent {i} lists neighbour {j}")));
            }
            c.push(i);
            c.sort_unstable();
            if c.windows(2).any(|w| w[0] == w[1]) {
                return Err(bad(format!("agent {i} lists a neighbour twice")));
            }
            closed.push(c);
        }
        for (i, c) in closed.iter().enumerate() {
            if let Some(&j) = c.iter().find(|&&j| closed[j].binary_search(&i).is_err()) {
                return Err(bad(format!(
                    "agent {j} is a neighbour of {i} but not the other way round"
                )));
            }
        }
        let weights = closed
            .iter()
            .map(|c| c.iter().map(|&j| 1.0 / closed[j].len() as f64).collect())
            .collect();
        Ok(Coupling { closed, weights })
    }

    /// Σ_{j ∈ N⁺(i)} f(i, j) x_j.
    fn spread(&self, i: usize, x: &[f64]) -> f64 {
        self.closed[i]
            .iter()
            .zip(&self.weights[i])
            .map(|(&j, &f)| f * x[j])
            .sum()
    }

    /// The TD targets of every agent, given the step's local rewards and each agent's
    /// max_a Q_j(s'_j, a) (already 0 for a terminal next state).
    fn targets(
        &self,
        scheme: DistributedScheme,
        discount: f64,
        rewards: &[f64],
        next_max: &[f64],
        out: &mut [f64],
    ) {
        for (i, t) in out.iter_mut().enumerate() {
            *t = match scheme {
                DistributedScheme::Reward => self.spread(i, rewards) + discount * next_max[i],
                DistributedScheme::ValueFunction => {
                    rewards[i] + discount * self.spread(i, next_max)
                }
            };
        }
    }
}

/// The joint policy of independent greedy agents: agent i takes argmax_a Q_i(s_i, a) on its own
/// table (lowest action index on ties).
#[derive(Clone, Debug, PartialEq)]
pub struct LocalGreedyPolicy<V> {
    view: V,
    action_counts: Vec<usize>,
    /// Q_i as a row-major (local state, action) table per agent.
    tables: Vec<Vec<f64>>,
}

/// argmax over a row, lowest index on ties (NaN never wins).
fn argmax(row: &[f64]) -> usize {
    let mut best = 0;
    for (a, &q) in row.iter().enumerate().skip(1) {
        if q > row[best] {
            best = a;
        }
    }
    best
}

fn row_max(row: &[f64]) -> f64 {
    row.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

impl<V> LocalGreedyPolicy<V> {
    /// Number of agents.
    pub fn num_agents(&self) -> usize {
        self.tables.len()
    }

    /// The local view the policy reads states through.
    pub fn view(&self) -> &V {
        &self.view
    }

    /// Agent `agent`'s table Q_i, row-major over (local state, action), or `None` for an unknown
    /// agent.
    pub fn q_table(&self, agent: AgentId) -> Option<&[f64]> {
        self.tables.get(agent.index()).map(Vec::as_slice)
    }

    /// Q_i(s_i, ·) of `agent` in local state `local_state`.
    pub fn q_values(&self, agent: AgentId, local_state: usize) -> Option<&[f64]> {
        let k = *self.action_counts.get(agent.index())?;
        self.tables
            .get(agent.index())?
            .get(local_state * k..(local_state + 1) * k)
    }

    /// The greedy action of `agent` in local state `local_state`.
    pub fn greedy_action(&self, agent: AgentId, local_state: usize) -> Option<usize> {
        self.q_values(agent, local_state).map(argmax)
    }
}

/// A state the view rejects, or a local state outside an agent's table, is an
/// [`Error::InvalidInput`]; a joint-action buffer of the wrong length an
/// [`Error::ShapeMismatch`].
impl<S: ?Sized, V: LocalView<S>> Policy<S> for LocalGreedyPolicy<V> {
    fn act(&self, state: &S, joint_action: &mut [usize], _rng: &mut dyn Rng) -> Result<()> {
        if joint_action.len() != self.tables.len() {
            return Err(Error::ShapeMismatch {
                what: "joint-action buffer length (number of agents)".into(),
                expected: self.tables.len().to_string(),
                got: joint_action.len().to_string(),
            });
        }
        for (i, a) in joint_action.iter_mut().enumerate() {
            let agent = AgentId::new(i);
            *a = self
                .view
                .local_state(state, agent)
                .and_then(|s| self.greedy_action(agent, s))
                .ok_or_else(|| Error::InvalidInput {
                    what: "state".into(),
                    reason: format!("the local view rejects agent {i}'s part of it"),
                })?;
        }
        Ok(())
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        crate::mdp::check_same_action_counts(&self.action_counts, action_counts)
    }
}

/// What [`train_distributed`] returns: the learned policy and its learning curve.
#[derive(Clone, Debug, PartialEq)]
pub struct DistributedReport<V> {
    /// The greedy joint policy on the learned local tables.
    pub policy: LocalGreedyPolicy<V>,
    /// The scheme trained.
    pub scheme: DistributedScheme,
    /// Per training episode: the per-agent discounted return (1/n) Σ_t γ^t r_t of the
    /// exploratory episode itself, from its start (the units of the evaluation protocol).
    pub episode_returns: Vec<f64>,
    /// Per training episode: its exploration rate ε.
    pub epsilons: Vec<f64>,
    /// Environment steps taken.
    pub steps: u64,
}

/// Trains DR or DVF online in `env` (see the module docs for the update rules).
///
/// # Arguments
/// - `env`: the environment.
/// - `view`: what the agents see of its states ([`LocalView`], cloned into the policy): the
///   environment itself when it implements the trait (SysAdmin), or a
///   [`FactoredLocalView`] of its factored model.
/// - `scheme`: [`DistributedScheme::Reward`] (DR) or [`DistributedScheme::ValueFunction`] (DVF).
/// - `config`: budget and schedules; [`DistributedConfig::default`] documents the defaults.
/// - `rng`: all exploration and environment randomness.
///
/// # Returns
/// The greedy local policy, the per-episode training returns and the step count.
///
/// # Errors
/// [`Error::InvalidConfig`] for an invalid `config`, an environment without agents, an
/// agent without actions or local states, an asymmetric or out-of-range neighbourhood, or a
/// total number of episodes that overflows; [`Error::ResourceLimit`] when
/// [`DistributedConfig::memory_estimate`] exceeds `config.memory_cap` (checked before the
/// tables are allocated); [`Error::InvalidInput`] when the view rejects a
/// state the environment produced; whatever the simulator's `step_into` reports.
///
/// # Complexity
/// O(episodes · length · (n + Σ_i |N⁺(i)|)) time; O(Σ_i local states · actions) memory.
///
/// # Examples
/// ```
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::eval::{EvalConfig, evaluate_with_seed};
/// use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
/// use coordinated_rl::mdp::UniformRandomPolicy;
/// use coordinated_rl::Simulator;
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let env = SysAdmin::new(Topology::Star { n: 3 }, SysAdminParams::default())?;
/// let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
/// let config = DistributedConfig::default();
/// let report = train_distributed(&env, &env, DistributedScheme::ValueFunction, &config, &mut rng)?;
/// assert_eq!(report.episode_returns.len(), 50 * 3);
/// let eval = EvalConfig::default().with_runs(200);
/// let learned = evaluate_with_seed(&env, &report.policy, &eval, 1)?;
/// let random = UniformRandomPolicy::new(env.action_counts().to_vec())?;
/// assert!(learned.mean > evaluate_with_seed(&env, &random, &eval, 1)?.mean);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn train_distributed<E, V, R>(
    env: &E,
    view: &V,
    scheme: DistributedScheme,
    config: &DistributedConfig,
    rng: &mut R,
) -> Result<DistributedReport<V>>
where
    E: Simulator + ?Sized,
    V: LocalView<E::State> + Clone,
    R: Rng + ?Sized,
{
    config.validate()?;
    let gamma = crate::mdp::resolve_discount(
        "DistributedConfig.discount",
        config.discount,
        env.discount(),
    )?;
    let mut rng = rng;
    let n = env.num_agents();
    let action_counts = env.action_counts().to_vec();
    if n == 0 || action_counts.len() != n {
        return Err(Error::InvalidConfig {
            field: "env".into(),
            value: format!("{n} agents, {} action counts", action_counts.len()),
            reason: "needs at least one agent and one action count per agent".into(),
        });
    }
    let local_counts: Vec<usize> = (0..n)
        .map(|i| view.local_state_count(AgentId::new(i)))
        .collect();
    for (i, (&k, &m)) in action_counts.iter().zip(&local_counts).enumerate() {
        if k == 0 || m == 0 || k.checked_mul(m).is_none() {
            return Err(Error::InvalidConfig {
                field: format!("agent {i}"),
                value: format!("{m} local states, {k} actions"),
                reason: "every agent needs at least one local state and one action".into(),
            });
        }
    }
    let neighbours = view.neighbours();
    if neighbours.len() != n {
        return Err(Error::InvalidConfig {
            field: "neighbours".into(),
            value: format!("{} lists", neighbours.len()),
            reason: format!("expected one per agent ({n})"),
        });
    }
    let coupling = Coupling::new(&neighbours)?;
    let episodes =
        config
            .episodes_per_agent
            .checked_mul(n)
            .ok_or_else(|| Error::InvalidConfig {
                field: "episodes_per_agent".into(),
                value: config.episodes_per_agent.to_string(),
                reason: format!("times {n} agents overflows"),
            })?;

    let table_entries = action_counts
        .iter()
        .zip(&local_counts)
        .fold(0u128, |acc, (&k, &m)| {
            acc.saturating_add((k as u128).saturating_mul(m as u128))
        });
    let coupling_entries = neighbours.iter().fold(8 * n as u128, |acc, nb| {
        acc.saturating_add(nb.len() as u128 + 1)
    });
    config.memory_cap.check(&config.memory_estimate(
        table_entries,
        episodes as u128,
        coupling_entries,
    ))?;
    let mut tables: Vec<Vec<f64>> = action_counts
        .iter()
        .zip(&local_counts)
        .map(|(&k, &m)| vec![0.0; k * m])
        .collect();
    let mut visits: Vec<Vec<u64>> = tables.iter().map(|t| vec![0; t.len()]).collect();
    let floor_from = config.learning_rate.floor_from();
    let locals = |state: &E::State, out: &mut [usize]| -> Result<()> {
        for (i, s) in out.iter_mut().enumerate() {
            *s = view
                .local_state(state, AgentId::new(i))
                .filter(|&s| s < local_counts[i])
                .ok_or_else(|| Error::InvalidInput {
                    what: "state".into(),
                    reason: format!("the local view rejects agent {i}'s part of it"),
                })?;
        }
        Ok(())
    };

    let mut joint_action = vec![0; n];
    let mut rewards = vec![0.0; n];
    let (mut ls, mut next_ls) = (vec![0; n], vec![0; n]);
    let (mut next_max, mut targets) = (vec![0.0; n], vec![0.0; n]);
    let mut episode_returns = Vec::with_capacity(episodes);
    let mut epsilons = Vec::with_capacity(episodes);
    let mut steps = 0u64;
    for e in 0..episodes {
        let eps = config.exploration.at(e, episodes);
        let mut state = env.reset(&mut rng);
        let mut next = state.clone();
        locals(&state, &mut ls)?;
        let (mut ret, mut disc) = (0.0, 1.0);
        for _ in 0..config.episode_length {
            for (i, a) in joint_action.iter_mut().enumerate() {
                let k = action_counts[i];
                *a = if rng.random_bool(eps) {
                    rng.random_range(0..k)
                } else {
                    argmax(&tables[i][ls[i] * k..(ls[i] + 1) * k])
                };
            }
            let status = env.step_into(&state, &joint_action, &mut next, &mut rewards, &mut rng)?;
            steps += 1;
            ret += disc * rewards.iter().sum::<f64>();
            disc *= gamma;
            locals(&next, &mut next_ls)?;
            for (i, m) in next_max.iter_mut().enumerate() {
                let k = action_counts[i];
                *m = if status.terminated {
                    0.0
                } else {
                    row_max(&tables[i][next_ls[i] * k..(next_ls[i] + 1) * k])
                };
            }
            coupling.targets(scheme, gamma, &rewards, &next_max, &mut targets);
            for i in 0..n {
                let idx = ls[i] * action_counts[i] + joint_action[i];
                let updates = visits[i][idx];
                let alpha = if updates >= floor_from {
                    config.learning_rate.min
                } else {
                    config.learning_rate.at(updates)
                };
                visits[i][idx] += 1;
                let q = &mut tables[i][idx];
                *q += alpha * (targets[i] - *q);
            }
            if status.terminated || status.truncated {
                break;
            }
            std::mem::swap(&mut state, &mut next);
            std::mem::swap(&mut ls, &mut next_ls);
        }
        episode_returns.push(ret / n as f64);
        epsilons.push(eps);
    }
    Ok(DistributedReport {
        policy: LocalGreedyPolicy {
            view: view.clone(),
            action_counts,
            tables,
        },
        scheme,
        episode_returns,
        epsilons,
        steps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The neighbourhood of a star of 3 (hub 0).
    fn star3() -> Coupling {
        let ids = |l: &[usize]| l.iter().map(|&i| AgentId::new(i)).collect::<Vec<_>>();
        Coupling::new(&[ids(&[1, 2]), ids(&[0]), ids(&[0])]).unwrap()
    }

    /// Star of 3: N[0] = {0, 1, 2}, N[1] = {0, 1}, N[2] = {0, 2}, so f(·, 0) = 1/3 and
    /// f(·, 1) = f(·, 2) = 1/2.
    #[test]
    fn dr_reward_weighting_by_hand() {
        let c = star3();
        let r = [3.0, 5.0, 7.0];
        let mut t = [0.0; 3];
        // No bootstrap: the targets are the shaped rewards.
        c.targets(DistributedScheme::Reward, 0.9, &r, &[0.0; 3], &mut t);
        let expect = [1.0 + 2.5 + 3.5, 1.0 + 2.5, 1.0 + 3.5];
        for (a, b) in t.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{t:?}");
        }
        assert!((t.iter().sum::<f64>() - r.iter().sum::<f64>()).abs() < 1e-12);
        // DR bootstraps on the agent's own next value only.
        c.targets(DistributedScheme::Reward, 0.5, &r, &[2.0, 4.0, 6.0], &mut t);
        assert!((t[1] - (3.5 + 0.5 * 4.0)).abs() < 1e-12);
    }

    #[test]
    fn dvf_target_by_hand() {
        let c = star3();
        let r = [1.0, 0.0, 1.0];
        let v = [6.0, 4.0, 2.0];
        let mut t = [0.0; 3];
        c.targets(DistributedScheme::ValueFunction, 0.5, &r, &v, &mut t);
        let expect = [
            1.0 + 0.5 * (6.0 / 3.0 + 4.0 / 2.0 + 2.0 / 2.0),
            0.5 * (6.0 / 3.0 + 4.0 / 2.0),
            1.0 + 0.5 * (6.0 / 3.0 + 2.0 / 2.0),
        ];
        for (a, b) in t.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{t:?}");
        }
    }

    #[test]
    fn coupling_rejects_bad_neighbourhoods() {
        let ids = |l: &[usize]| l.iter().map(|&i| AgentId::new(i)).collect::<Vec<_>>();
        assert!(Coupling::new(&[ids(&[1]), ids(&[])]).is_err());
        assert!(Coupling::new(&[ids(&[0])]).is_err());
        assert!(Coupling::new(&[ids(&[2]), ids(&[])]).is_err());
        assert!(Coupling::new(&[ids(&[1, 1]), ids(&[0])]).is_err());
        assert!(Coupling::new(&[ids(&[1]), ids(&[0])]).is_ok());
    }

    #[test]
    fn schedules() {
        let lr = LearningRate::default();
        assert_eq!(lr.at(0), 1.0);
        assert!(lr.at(10) < lr.at(1));
        assert_eq!(lr.at(u64::MAX), 0.05);
        let f = lr.floor_from();
        assert!(f > 0 && lr.at(f) == 0.05 && lr.at(f - 1) > 0.05, "{f}");
        for k in [f, f + 1, f + 1000, u64::MAX / 2] {
            assert_eq!(lr.at(k), 0.05);
        }
        let constant = LearningRate {
            initial: 0.5,
            exponent: 0.0,
            min: 0.1,
        };
        assert_eq!(constant.floor_from(), u64::MAX);
        let ex = Exploration::default();
        assert_eq!(ex.at(0, 100), 1.0);
        assert!((ex.at(25, 100) - 0.525).abs() < 1e-12);
        assert_eq!(ex.at(50, 100), 0.05);
        assert_eq!(ex.at(99, 100), 0.05);
        assert!(
            DistributedConfig {
                discount: Some(1.0),
                ..DistributedConfig::default()
            }
            .validate()
            .is_err()
        );
        DistributedConfig::default().validate().unwrap();
    }
}
