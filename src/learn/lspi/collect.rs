//! LSPI on samples collected from a simulator, stored the way the chosen solver wants them.

use crate::basis::{QState, StateParts};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::{LspiConfig, LspiCorpus, LspiMethod, LspiReport, lspi, lspi_corpus};
use crate::error::{Result, check_domain};
use crate::mdp::{Policy, Sample, SampleCorpus, Simulator, stream_samples};
use crate::memory::MemoryEstimate;
use crate::qfunction::LinearQFunction;

/// What [`lspi_collected`] ran: LSPI's report and the number of samples it learned from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct CollectedLspi {
    /// The run's report ([`LspiReport::solver`] names the solver).
    pub report: LspiReport,
    /// Samples collected (fewer than episodes × length when episodes terminate early).
    pub samples: usize,
}

/// Collects `episodes` episodes of at most `episode_length` steps of `policy` in `env` (each
/// from [`Simulator::reset`]) and runs LSPI on them from `q`'s weights, leaving the final
/// weights in `q`, as [`lspi`] does.
///
/// The samples are stored for the solver [`LspiConfig::method_for`] picks for the planned
/// `episodes · episode_length` samples (when episodes end early, [`lspi`] on the collected
/// vectors could pick the dense solver where the planned count's dense systems did not fit
/// the cap; the choice here stays the planned count's): for the
/// matrix-free one they stream straight into an [`LspiCorpus`] and [`lspi_corpus`] runs on
/// it (a corpus of state vectors, n² memory in the number of agents, is never held; on a
/// SysAdmin ring of 1 000 machines it would take about 29 GB); for the dense one they are
/// collected as a [`SampleCorpus`](crate::mdp::SampleCorpus) within
/// [`LspiConfig::memory_cap`] and [`lspi`] runs on it. Both hold the same samples from the
/// same random draws of `rng`, so the storage changes memory and time only (the `sysadmin`
/// example and the Python bindings call this; `lspi_scaling`, which times the collection
/// apart, asks [`LspiConfig::method_for`]).
///
/// `env` may have any state type the Q-function reads ([`crate::basis::QState`]: discrete
/// values, a real observation for real feature blocks, or tiles of one, see
/// [`crate::basis::tiles`]); the samples keep those parts only ([`StateParts`]).
///
/// # Errors
/// As [`lspi`] and [`lspi_corpus`], plus the policy's and the simulator's errors. Before
/// anything is collected: [`Error::DiscountMismatch`](crate::Error::DiscountMismatch) when
/// the config's discount is not the simulator's, and
/// [`Error::ResourceLimit`](crate::Error::ResourceLimit) when the chosen storage of
/// `episodes · episode_length` samples, or the dense solver's systems, exceed the memory cap
/// (or the dense solver's feature limit).
///
/// # Examples
/// ```
/// use coordinated_rl::basis::{BasisKind, local_basis};
/// use coordinated_rl::elimination::PlanOptions;
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::eval::stream_rng;
/// use coordinated_rl::learn::lspi::{LspiConfig, LspiMethod, lspi_collected};
/// use coordinated_rl::mdp::UniformRandomPolicy;
/// use coordinated_rl::qfunction::LinearQFunction;
/// let mdp = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default())?.to_factored_mdp()?;
/// let mut q = LinearQFunction::new(local_basis(&mdp, BasisKind::Single)?, &PlanOptions::default())?;
/// let random = UniformRandomPolicy::new(vec![2; 4])?;
/// // The discount is the simulator's unless set (a set one must agree).
/// let config = LspiConfig::default();
/// let run = lspi_collected(&mdp, &random, 40, 15, &mut q, &config, &mut stream_rng(1, 0))?;
/// assert_eq!(run.samples, 600);
/// assert_eq!(run.report.solver, LspiMethod::Dense); // few features: the dense solver
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn lspi_collected<E, P, R>(
    env: &E,
    policy: &P,
    episodes: usize,
    episode_length: usize,
    q: &mut LinearQFunction,
    config: &LspiConfig,
    rng: &mut R,
) -> Result<CollectedLspi>
where
    E: Simulator,
    E::State: crate::basis::QState,
    P: Policy<E::State>,
    R: Rng + ?Sized,
{
    config.validate()?;
    let config = &config.resolved(Some(env.discount()))?;
    let planned = episodes.saturating_mul(episode_length);
    let method = config.method_for(q, planned);
    if method == LspiMethod::Dense {
        // What `lspi` would refuse after the collection, refused before it.
        super::system::check_dense_features(q.num_features())?;
        config
            .memory_cap
            .check(&super::dense::dense_estimate(q, planned, config))?;
    }
    match method {
        LspiMethod::Krylov => {
            let mut corpus =
                LspiCorpus::collect(env, policy, episodes, episode_length, q, config, rng)?;
            let report = lspi_corpus(q, &mut corpus, config)?;
            Ok(CollectedLspi {
                report,
                samples: corpus.len(),
            })
        }
        _ => {
            let data = collect_views(env, policy, episodes, episode_length, q, config, rng)?;
            let report = lspi(q, &data, config)?;
            Ok(CollectedLspi {
                report,
                samples: data.len(),
            })
        }
    }
}

/// How [`lspi_rounds`] collects its samples: in `rounds` rounds, the first (a share
/// `random_share` of the episodes) of the uniform random policy, each later one (the rest, in
/// equal parts) of the ε-greedy policy
/// ([`EpsilonGreedyPolicy`](crate::qfunction::EpsilonGreedyPolicy), ε = `exploration`) of the
/// weights LSPI fitted on everything collected before it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct LspiRounds {
    /// Collection rounds, at least 1 (1: [`lspi_collected`] with the uniform random policy).
    /// Default 6.
    pub rounds: usize,
    /// Probability ε with which each agent's greedy action is replaced by a uniform random
    /// one in rounds after the first, in [0, 1]. Default 0.2.
    pub exploration: f64,
    /// Share of the episodes collected by the uniform random policy in the first round, in
    /// (0, 1] (with one round, all of them). Default 0.5: the random samples cover every local
    /// state and action as the papers' protocol does, the rest follow the learned policy.
    pub random_share: f64,
}

impl Default for LspiRounds {
    fn default() -> Self {
        LspiRounds {
            rounds: 6,
            exploration: 0.2,
            random_share: 0.5,
        }
    }
}

impl LspiRounds {
    /// These rounds with `rounds` rounds.
    pub fn with_rounds(mut self, rounds: usize) -> Self {
        self.rounds = rounds;
        self
    }

    /// These rounds with exploration probability `exploration`.
    pub fn with_exploration(mut self, exploration: f64) -> Self {
        self.exploration = exploration;
        self
    }

    /// These rounds with random share `random_share`.
    pub fn with_random_share(mut self, random_share: f64) -> Self {
        self.random_share = random_share;
        self
    }

    /// Episodes of round `r` out of `episodes`: ⌊episodes · random_share⌋ in round 0, at least
    /// one (all of them with one round), the rest split as ⌊rest·r/(R−1)⌋ − ⌊rest·(r−1)/(R−1)⌋.
    pub fn episodes_of_round(&self, episodes: usize, r: usize) -> usize {
        if self.rounds <= 1 {
            return if r == 0 { episodes } else { 0 };
        }
        let first = ((episodes as f64 * self.random_share).floor() as usize)
            .max(1)
            .min(episodes);
        if r == 0 {
            return first;
        }
        if r >= self.rounds {
            return 0;
        }
        let rest = (episodes - first) as u128;
        let later = (self.rounds - 1) as u128;
        let upto = |k: usize| (rest * k as u128 / later) as usize;
        upto(r) - upto(r - 1)
    }

    /// Checks the fields.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`](crate::Error::InvalidConfig) naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.rounds == 0 {
            return Err(crate::Error::InvalidConfig {
                field: "LspiRounds.rounds".into(),
                value: "0".into(),
                reason: "at least one round".into(),
            });
        }
        if !(0.0..=1.0).contains(&self.exploration) {
            return Err(crate::Error::InvalidConfig {
                field: "LspiRounds.exploration".into(),
                value: self.exploration.to_string(),
                reason: "must lie in [0, 1]".into(),
            });
        }
        if !(self.random_share > 0.0 && self.random_share <= 1.0) {
            return Err(crate::Error::InvalidConfig {
                field: "LspiRounds.random_share".into(),
                value: self.random_share.to_string(),
                reason: "must lie in (0, 1]".into(),
            });
        }
        Ok(())
    }
}

/// What [`lspi_rounds`] ran: one LSPI report per round.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct LspiRoundsReport {
    /// The report of the LSPI run after each round, in order (the last one left the weights).
    pub reports: Vec<LspiReport>,
    /// Samples collected in each round.
    pub round_samples: Vec<usize>,
    /// Samples of the whole corpus (their sum).
    pub samples: usize,
}

/// LSPI with policy-driven sample collection: `episodes` episodes of at most
/// `episode_length` steps in all, collected in [`LspiRounds::rounds`] rounds. Round 0 runs
/// the uniform random policy; after each round LSPI runs on every sample collected so far,
/// from the current weights (round 0 from `q`'s, with [`LspiConfig::initial_policy`]), and
/// the next round runs the ε-greedy policy of the weights it fitted (and its LSPI starts from
/// their greedy policy, [`LspiInitialPolicy::Greedy`](super::LspiInitialPolicy::Greedy)). The
/// final weights are left in `q`. The rounds share the episodes as
/// [`LspiRounds::episodes_of_round`] says, so the budget is the same as [`lspi_collected`]'s;
/// every round uses the solver [`LspiConfig::method_for`] picks for the whole budget.
///
/// The samples are held as vectors (n² memory in the number of agents, unlike
/// [`lspi_collected`]'s streamed tape on the Krylov path): for the largest models use
/// [`lspi_collected`].
///
/// # Why
/// LSTDQ evaluates each greedy policy from the samples it is given; from uniformly random
/// samples alone the states a good policy visits can be rare, the evaluation of a policy far
/// from the sampling one is poor, and policy iteration can walk away from a good policy.
/// Measured by the learner matrix (`examples/learner_matrix.rs`, `--learners
/// lspi-pair,lspi-rounds`; the same 600·n samples, pair basis, LSPI defaults, 10 seeds,
/// Monte-Carlo value per agent at n = 50): on the supply line of [`crate::env::zoo`] −0.86 from
/// random samples against 1.54 in the default rounds (coordinated Q-learning 1.57, the factored
/// LP 1.54); on the repair crew 13.9 (one seed below the random
/// policy) against 15.1 (15.7 with
/// `random_share` 1/6; Q-learning and the LP 15.7). On SysAdmin, where random samples already
/// cover what matters, it is no better and at some small sizes worse (exact q on the star of 3:
/// 0.964, worst seed 0.838, against 0.986 / 0.975 from random samples; with `random_share` 1/6,
/// 0.932 / 0.784), so the papers' protocol stays [`lspi_collected`] with random samples.
///
/// # Errors
/// As [`lspi_collected`] and [`LspiRounds::validate`];
/// [`Error::InvalidConfig`](crate::Error::InvalidConfig) naming `LspiRounds.rounds` when the
/// episodes leave a round empty. Before the first round, the predicted memory of the whole
/// corpus and of the solver's systems (or tape) is checked against
/// [`LspiConfig::memory_cap`]. An error in a later round (a simulator's, say) leaves `q` with
/// the weights of the last round that finished.
///
/// # Examples
/// ```
/// use coordinated_rl::basis::{BasisKind, local_basis};
/// use coordinated_rl::elimination::PlanOptions;
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::eval::stream_rng;
/// use coordinated_rl::learn::lspi::{LspiConfig, LspiRounds, lspi_rounds};
/// use coordinated_rl::qfunction::LinearQFunction;
/// let mdp = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default())?.to_factored_mdp()?;
/// let mut q = LinearQFunction::new(local_basis(&mdp, BasisKind::Single)?, &PlanOptions::default())?;
/// let rounds = LspiRounds::default().with_rounds(3);
/// let run = lspi_rounds(&mdp, 40, 15, &rounds, &mut q, &LspiConfig::default(), &mut stream_rng(1, 0))?;
/// assert_eq!(run.round_samples, vec![300, 150, 150]); // half random, then two ε-greedy rounds
/// assert_eq!(run.reports.len(), 3);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn lspi_rounds<E, R>(
    env: &E,
    episodes: usize,
    episode_length: usize,
    rounds: &LspiRounds,
    q: &mut LinearQFunction,
    config: &LspiConfig,
    rng: &mut R,
) -> Result<LspiRoundsReport>
where
    E: Simulator,
    E::State: crate::basis::QState,
    R: Rng + ?Sized,
{
    rounds.validate()?;
    config.validate()?;
    // Every round collects at least one episode: a budget too small for the rounds is
    // refused, not run as empty rounds.
    let first = rounds.episodes_of_round(episodes, 0);
    // The later rounds split the rest as evenly as floors allow: the smallest gets
    // ⌊rest / (R − 1)⌋.
    if episodes > 0 && rounds.rounds > 1 && episodes - first < rounds.rounds - 1 {
        return Err(crate::Error::InvalidConfig {
            field: "LspiRounds.rounds".into(),
            value: rounds.rounds.to_string(),
            reason: format!(
                "{episodes} episodes leave a round empty (the first round takes a share {} of \
                 them, at least one; every later round needs one too)",
                rounds.random_share
            ),
        });
    }
    let mut config = config.resolved(Some(env.discount()))?;
    let planned = episodes.saturating_mul(episode_length);
    // The solver of the planned count, for every round (as `lspi_collected` keeps it).
    let method = config.method_for(q, planned);
    config.solver = match method {
        LspiMethod::Krylov => super::LspiSolver::Krylov,
        _ => super::LspiSolver::Dense,
    };
    // The samples are held as vectors; the Krylov solver also builds its tape from them.
    let mut need = views_estimate(env, q, planned as u128);
    if method == LspiMethod::Dense {
        super::system::check_dense_features(q.num_features())?;
        need.add_bytes(super::dense::dense_estimate(q, planned, &config).bytes());
    } else {
        need.add_bytes(LspiCorpus::estimate(q, planned, &config)?.bytes());
    }
    config.memory_cap.check(&need)?;
    // Later rounds start from the weights of the round before.
    let mut later = config.clone();
    later.initial_policy = super::LspiInitialPolicy::Greedy;
    let random = crate::mdp::UniformRandomPolicy::new(env.action_counts().to_vec())?;
    let mut corpus = SampleCorpus::<StateParts>::new();
    corpus.set_discount(Some(env.discount()));
    let mut out = LspiRoundsReport {
        reports: Vec::new(),
        round_samples: Vec::new(),
        samples: 0,
    };
    for r in 0..rounds.rounds {
        let eps = rounds.episodes_of_round(episodes, r);
        let more = if r == 0 {
            collect_views(env, &random, eps, episode_length, q, &config, rng)?
        } else {
            let policy = crate::qfunction::EpsilonGreedyPolicy::new(&*q, rounds.exploration)?;
            collect_views(env, &policy, eps, episode_length, q, &config, rng)?
        };
        out.round_samples.push(more.len());
        corpus.extend(more);
        let cfg = if r == 0 { &config } else { &later };
        out.reports.push(lspi(q, &corpus, cfg)?);
    }
    out.samples = corpus.len();
    Ok(out)
}

/// The predicted bytes of `samples` samples stored as [`StateParts`] for `q`.
fn views_estimate<E: Simulator>(env: &E, q: &LinearQFunction, samples: u128) -> MemoryEstimate {
    // Per sample: the sample, its joint action and rewards, and its two state views.
    let per_sample = (std::mem::size_of::<Sample<StateParts>>() as u128)
        .saturating_add((env.num_agents() as u128).saturating_mul(16))
        .saturating_add((q.basis().state_cards().len() as u128).saturating_mul(16))
        .saturating_add((q.basis().real_inputs() as u128).saturating_mul(16));
    let mut need = MemoryEstimate::new("sample corpus");
    need.add_bytes(per_sample.saturating_mul(samples));
    need
}

/// The samples of `policy` in `env` as LSPI reads them: each state stored as the parts the
/// Q-function reads ([`StateParts`]: its discrete values and its real observation), within
/// `config.memory_cap`.
fn collect_views<E, P, R>(
    env: &E,
    policy: &P,
    episodes: usize,
    episode_length: usize,
    q: &LinearQFunction,
    config: &LspiConfig,
    rng: &mut R,
) -> Result<SampleCorpus<StateParts>>
where
    E: Simulator,
    E::State: crate::basis::QState,
    P: Policy<E::State>,
    R: Rng + ?Sized,
{
    let samples = (episodes as u128).saturating_mul(episode_length as u128);
    config.memory_cap.check(&views_estimate(env, q, samples))?;
    let mut out = Vec::with_capacity(samples.min(1 << 24) as usize);
    let basis = q.basis();
    let reads_real = basis.real_inputs() > 0;
    stream_samples(env, policy, episodes, episode_length, rng, |s| {
        // Refused at the first sample that does not fit `q`, not after the collection.
        // The observation only when the basis reads one (a tiled state carries its own).
        let parts = |x: &E::State| StateParts {
            discrete: x.discrete().to_vec(),
            real: if reads_real {
                x.real().to_vec()
            } else {
                Vec::new()
            },
        };
        let (state, next_state) = (parts(&s.state), parts(&s.next_state));
        q.check_state_parts("state", &state)?;
        q.check_state_parts("next state", &next_state)?;
        check_domain("joint action", &s.joint_action, basis.action_counts())?;
        out.push(Sample {
            state,
            joint_action: s.joint_action,
            rewards: s.rewards,
            next_state,
            terminated: s.terminated,
            truncated: s.truncated,
        });
        Ok(())
    })?;
    let mut corpus = SampleCorpus::from_samples(out);
    corpus.set_discount(Some(env.discount()));
    Ok(corpus)
}
