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
    // Per sample: the sample, its joint action and rewards, and its two state views.
    let per_sample = (std::mem::size_of::<Sample<StateParts>>() as u128)
        .saturating_add((env.num_agents() as u128).saturating_mul(16))
        .saturating_add((q.basis().state_cards().len() as u128).saturating_mul(16))
        .saturating_add((q.basis().real_inputs() as u128).saturating_mul(16));
    let mut need = MemoryEstimate::new("sample corpus");
    need.add_bytes(per_sample.saturating_mul(samples));
    config.memory_cap.check(&need)?;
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
