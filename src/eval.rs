//! The Monte-Carlo evaluation protocol of the papers' figures, and the spec's sample protocol.
//!
//! **Estimated value per agent** of a policy π in an environment with n agents:
//!
//! V̂ = (1/n) · (1/R) Σ_{k=0}^{R−1} Σ_{t=0}^{H−1} γ^t r_t^{(k)},
//!
//! where run k starts from [`Simulator::reset`], follows π for H steps and r_t^{(k)} = Σ_i r_{i,t}
//! is the team reward of its step t (SysAdmin pays at step t the reward of the state x_t). The
//! defaults R = 20 runs and H = 100 steps are the spec's, γ the environment's ([`EvalConfig`]).
//!
//! # Determinism
//! The runs are independent and evaluated in parallel (rayon). Run k draws its randomness from
//! its own generator, `Xoshiro256PlusPlus::seed_from_u64(derive_seed(seed, k))`
//! ([`derive_seed`], [`stream_rng`]), and the per-run values are reduced in run order, so the
//! result is bit-identical whatever the number of threads. Learners that parallelise over tasks
//! (sample sets, sizes) derive their task seeds the same way.
//!
//! # Sample protocol
//! [`collect_protocol_samples`]: the spec's LSPI training set, 40·n episodes of 15 steps, each from
//! the initial state under the uniformly random joint policy (600·n samples).

use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::{
    Policy, SampleCorpus, Simulator, UniformRandomPolicy, collect_samples_capped, resolve_discount,
};
use crate::memory::{MemoryCap, MemoryEstimate};

/// Episodes per agent of the spec's sample protocol (40·n episodes).
pub const PROTOCOL_EPISODES_PER_AGENT: usize = 40;

/// Steps per episode of the spec's sample protocol.
pub const PROTOCOL_EPISODE_LENGTH: usize = 15;

pub use crate::rng::{derive_seed, stream_rng};

/// Settings of the Monte-Carlo evaluation protocol.
///
/// Defaults (the spec's): `runs = 20`, `horizon = 100`, `discount = None` (the environment's); `memory_cap =`
/// [`MemoryCap::DEFAULT`] (4 GiB).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
#[non_exhaustive]
pub struct EvalConfig {
    /// Number of independent runs R (20).
    pub runs: usize,
    /// Steps per run H; rewards of steps 0..H−1 count (100).
    pub horizon: usize,
    /// Discount factor γ of the return; `None` (the default) takes the environment's
    /// [`Simulator::discount`]. A set value must equal it (checked: [`Error::DiscountMismatch`]);
    /// result files record the value they ran with.
    pub discount: Option<f64>,
    /// Cap on the evaluation's predicted memory ([`EvalConfig::memory_estimate`]): the per-run
    /// values and each worker thread's state, action and reward buffers.
    pub memory_cap: MemoryCap,
}

crate::builder::builder_steps!(EvalConfig {
    with_runs => runs: usize,
    with_horizon => horizon: usize,
    with_memory_cap => memory_cap: MemoryCap,
} optional {
    with_discount => discount: f64,
});

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            runs: 20,
            horizon: 100,
            discount: None,
            memory_cap: MemoryCap::DEFAULT,
        }
    }
}

impl EvalConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for zero runs, a zero horizon, or a discount outside [0, 1].
    pub fn validate(&self) -> Result<()> {
        if self.runs == 0 || self.horizon == 0 {
            return Err(Error::InvalidConfig {
                field: "EvalConfig.runs / EvalConfig.horizon".into(),
                value: format!("{} / {}", self.runs, self.horizon),
                reason: "must be at least 1".into(),
            });
        }
        if let Some(g) = self.discount
            && !(0.0..=1.0).contains(&g)
        {
            return Err(Error::InvalidConfig {
                field: "EvalConfig.discount".into(),
                value: g.to_string(),
                reason: "must lie in [0, 1]".into(),
            });
        }
        Ok(())
    }

    /// The predicted dominant allocations of an evaluation of an environment with `agents`
    /// agents on `threads` worker threads: one `Result<f64>` per run and, per thread, a
    /// joint action, a reward vector and two states of `state_bytes` heap bytes each.
    pub fn memory_estimate(
        &self,
        agents: usize,
        state_bytes: usize,
        threads: usize,
    ) -> MemoryEstimate {
        let mut need = MemoryEstimate::new("Monte-Carlo evaluation");
        need.add::<Result<f64>>(self.runs);
        let per_thread = (agents as u128)
            .saturating_mul(16)
            .saturating_add((state_bytes as u128).saturating_mul(2));
        need.add_bytes(per_thread.saturating_mul(threads as u128));
        need
    }
}

/// The outcome of [`evaluate`]: per-agent discounted returns of every run and their statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// The estimated value per agent: the mean of `run_values`.
    pub mean: f64,
    /// Sample standard deviation of `run_values` (denominator R − 1; 0 for a single run).
    pub std: f64,
    /// Standard error of the mean, `std / √R`.
    pub std_error: f64,
    /// (1/n) Σ_t γ^t r_t of each run, in run order.
    pub run_values: Vec<f64>,
}

impl EvalResult {
    /// Statistics of per-run values (given in run order; summed in that order).
    fn from_runs(run_values: Vec<f64>) -> Self {
        let r = run_values.len() as f64;
        let mean = run_values.iter().sum::<f64>() / r;
        let std = if run_values.len() > 1 {
            (run_values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (r - 1.0)).sqrt()
        } else {
            0.0
        };
        EvalResult {
            mean,
            std,
            std_error: std / r.sqrt(),
            run_values,
        }
    }
}

/// The per-agent discounted return of one run of `horizon` steps from [`Simulator::reset`].
///
/// A run ends early when a step reports `terminated` or `truncated` (later rewards count as 0).
///
/// # Errors
/// Whatever the simulator's `step_into` reports (e.g. a policy writing an out-of-range action).
pub fn run_return<E, P, R>(env: &E, policy: &P, config: &EvalConfig, rng: &mut R) -> Result<f64>
where
    E: Simulator,
    P: Policy<E::State>,
    R: Rng + ?Sized,
{
    config.validate()?;
    let gamma = resolve_discount("EvalConfig.discount", config.discount, env.discount())?;
    policy.check_action_counts(env.action_counts())?;
    let mut rng = rng;
    let n = env.num_agents();
    let mut state = env.reset(&mut rng);
    let mut next = state.clone();
    let mut rewards = vec![0.0; n];
    let mut joint_action = vec![0; n];
    let (mut total, mut discount) = (0.0, 1.0);
    for _ in 0..config.horizon {
        policy.act(&state, &mut joint_action, &mut rng)?;
        let status = env.step_into(&state, &joint_action, &mut next, &mut rewards, &mut rng)?;
        total += discount * rewards.iter().sum::<f64>();
        discount *= gamma;
        if status.terminated || status.truncated {
            break;
        }
        std::mem::swap(&mut state, &mut next);
    }
    Ok(total / n as f64)
}

/// The checks of an evaluation before it runs: the config, the discount, the policy's action
/// counts, at least one agent, and the memory of `threads` runs at once.
fn check_evaluation<E, P>(env: &E, policy: &P, config: &EvalConfig, threads: usize) -> Result<()>
where
    E: Simulator,
    P: Policy<E::State>,
{
    config.validate()?;
    resolve_discount("EvalConfig.discount", config.discount, env.discount())?;
    policy.check_action_counts(env.action_counts())?;
    if env.num_agents() == 0 {
        return Err(Error::InvalidConfig {
            field: "env".into(),
            value: "0 agents".into(),
            reason: "the value per agent needs at least one agent".into(),
        });
    }
    config.memory_cap.check(&config.memory_estimate(
        env.num_agents(),
        env.state_heap_bytes(),
        threads,
    ))?;
    Ok(())
}

/// The estimated value per agent of `policy`, run k seeded with [`stream_rng`]`(seed, k)`.
///
/// The runs are evaluated in parallel on rayon's current thread pool; the result is
/// bit-identical for any number of threads (see the module docs).
///
/// # Errors
/// [`Error::InvalidConfig`] for an invalid `config` or an environment without agents;
/// [`Error::ResourceLimit`] when [`EvalConfig::memory_estimate`] exceeds `config.memory_cap`
/// (checked before anything is allocated); otherwise the error of the lowest-numbered run that
/// failed in the simulator.
///
/// # Complexity
/// O(runs · horizon · cost of one step and one action), spread over the pool's threads.
///
/// # Examples
/// ```
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
/// use coordinated_rl::eval::{EvalConfig, evaluate_with_seed};
/// let env = SysAdmin::new(Topology::Star { n: 3 }, SysAdminParams::default())?;
/// let res = evaluate_with_seed(&env, &SysAdminPolicy::RebootWhenDead, &EvalConfig::default(), 7)?;
/// assert_eq!(res.run_values.len(), 20);
/// assert!(res.mean > 0.0 && res.mean < env.utopic_value_per_agent());
/// // The same seed, the same estimate, to the last bit.
/// let again = evaluate_with_seed(&env, &SysAdminPolicy::RebootWhenDead, &EvalConfig::default(), 7)?;
/// assert_eq!(res, again);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn evaluate_with_seed<E, P>(
    env: &E,
    policy: &P,
    config: &EvalConfig,
    seed: u64,
) -> Result<EvalResult>
where
    E: Simulator + Sync,
    P: Policy<E::State> + Sync,
{
    check_evaluation(env, policy, config, rayon::current_num_threads())?;
    let runs: Vec<Result<f64>> = (0..config.runs)
        .into_par_iter()
        .map(|k| run_return(env, policy, config, &mut stream_rng(seed, k as u64)))
        .collect();
    let values = runs.into_iter().collect::<Result<Vec<f64>>>()?;
    Ok(EvalResult::from_runs(values))
}

/// As [`evaluate_with_seed`], the runs one after another on the calling thread: for a
/// simulator that cannot be shared between threads or steps only from its latest state (an
/// external, stateful environment behind a [`Simulator`]). The same runs, seeds and sums in run
/// order, so the result equals [`evaluate_with_seed`]'s bit for bit wherever both apply.
///
/// # Errors
/// As [`evaluate_with_seed`] (the memory estimate counts one thread).
pub fn evaluate_sequential<E, P>(
    env: &E,
    policy: &P,
    config: &EvalConfig,
    seed: u64,
) -> Result<EvalResult>
where
    E: Simulator,
    P: Policy<E::State>,
{
    check_evaluation(env, policy, config, 1)?;
    let values = (0..config.runs)
        .map(|k| run_return(env, policy, config, &mut stream_rng(seed, k as u64)))
        .collect::<Result<Vec<f64>>>()?;
    Ok(EvalResult::from_runs(values))
}

/// As [`evaluate_with_seed`], with the seed drawn from `rng` (one `next_u64`).
///
/// # Errors
/// As [`evaluate_with_seed`].
pub fn evaluate<E, P, R>(
    env: &E,
    policy: &P,
    config: &EvalConfig,
    rng: &mut R,
) -> Result<EvalResult>
where
    E: Simulator + Sync,
    P: Policy<E::State> + Sync,
    R: Rng + ?Sized,
{
    evaluate_with_seed(env, policy, config, rng.next_u64())
}

/// The spec's training set: [`PROTOCOL_EPISODES_PER_AGENT`]·n episodes of
/// [`PROTOCOL_EPISODE_LENGTH`] steps, each from [`Simulator::reset`] (SysAdmin: every machine
/// Good with a completed job), under the uniformly random joint policy — 600·n samples when no
/// episode ends early. A thin wrapper over [`collect_samples`](crate::mdp::collect_samples).
///
/// # Errors
/// [`Error::InvalidConfig`] when an agent has no action; [`Error::ResourceLimit`] when the
/// corpus would exceed [`MemoryCap::DEFAULT`] (see [`collect_protocol_samples_capped`]);
/// whatever the simulator reports.
///
/// # Examples
/// ```
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::eval::collect_protocol_samples;
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let env = SysAdmin::new(Topology::Star { n: 5 }, SysAdminParams::default())?;
/// let corpus = collect_protocol_samples(&env, &mut Xoshiro256PlusPlus::seed_from_u64(3))?;
/// assert_eq!(corpus.len(), 600 * 5);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn collect_protocol_samples<E, R>(env: &E, rng: &mut R) -> Result<SampleCorpus<E::State>>
where
    E: Simulator,
    R: Rng + ?Sized,
{
    collect_protocol_samples_capped(env, MemoryCap::DEFAULT, rng)
}

/// As [`collect_protocol_samples`], refusing before collecting when the corpus's predicted
/// size ([`crate::mdp::sample_corpus_estimate`]) exceeds `cap`.
///
/// # Errors
/// As [`collect_protocol_samples`], with [`Error::ResourceLimit`] against `cap`.
pub fn collect_protocol_samples_capped<E, R>(
    env: &E,
    cap: MemoryCap,
    rng: &mut R,
) -> Result<SampleCorpus<E::State>>
where
    E: Simulator,
    R: Rng + ?Sized,
{
    let policy = UniformRandomPolicy::new(env.action_counts().to_vec())?;
    let episodes = PROTOCOL_EPISODES_PER_AGENT.saturating_mul(env.num_agents());
    collect_samples_capped(env, &policy, episodes, PROTOCOL_EPISODE_LENGTH, cap, rng)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference outputs of SplitMix64 seeded with 1234567 (Vigna's `splitmix64.c`).
    #[test]
    fn derive_seed_is_splitmix64() {
        let expected = [
            6457827717110365317u64,
            3203168211198807973,
            9817491932198370423,
            4593380528125082431,
            16408922859458223821,
        ];
        for (k, &e) in expected.iter().enumerate() {
            assert_eq!(derive_seed(1234567, k as u64), e);
        }
    }

    #[test]
    fn config_validation() {
        EvalConfig::default().validate().unwrap();
        for bad in [
            EvalConfig {
                runs: 0,
                ..EvalConfig::default()
            },
            EvalConfig {
                horizon: 0,
                ..EvalConfig::default()
            },
            EvalConfig {
                discount: Some(f64::NAN),
                ..EvalConfig::default()
            },
            EvalConfig {
                discount: Some(1.5),
                ..EvalConfig::default()
            },
        ] {
            assert!(matches!(bad.validate(), Err(Error::InvalidConfig { .. })));
        }
    }

    #[test]
    fn statistics() {
        let r = EvalResult::from_runs(vec![1.0, 2.0, 3.0, 6.0]);
        assert_eq!(r.mean, 3.0);
        let std = (14.0f64 / 3.0).sqrt();
        assert!((r.std - std).abs() < 1e-15);
        assert!((r.std_error - std / 2.0).abs() < 1e-15);
        assert_eq!(EvalResult::from_runs(vec![5.0]).std, 0.0);
    }
}
