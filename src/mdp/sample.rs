//! Transition samples (x, a, r, x') and corpora of them.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::policy::Policy;
use crate::mdp::simulator::Simulator;
use crate::memory::{MemoryCap, MemoryEstimate};

/// One transition: state, joint action, per-agent rewards, next state and episode signals.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample<S> {
    /// x.
    pub state: S,
    /// a, one action per agent.
    pub joint_action: Vec<usize>,
    /// r, one reward per agent (the global reward is their sum, [`Sample::reward`]).
    pub rewards: Vec<f64>,
    /// x'.
    pub next_state: S,
    /// x' is terminal.
    #[serde(default)]
    pub terminated: bool,
    /// The episode stopped after this step without x' being terminal (a time limit).
    #[serde(default)]
    pub truncated: bool,
}

impl<S> Sample<S> {
    /// The global reward Σ_i r_i.
    pub fn reward(&self) -> f64 {
        self.rewards.iter().sum()
    }
}

/// A collection of samples, collected once and reused (LSPI passes over the same corpus at
/// every iteration; logged data can be loaded into one).
///
/// Serialises with serde; [`SampleCorpus::to_json`] and [`SampleCorpus::from_json`] are the
/// JSON shorthands.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(serialize = "S: Serialize", deserialize = "S: Deserialize<'de>"))]
pub struct SampleCorpus<S> {
    samples: Vec<Sample<S>>,
    /// The discount of the environment the samples came from, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    discount: Option<f64>,
}

impl<S> Default for SampleCorpus<S> {
    fn default() -> Self {
        SampleCorpus {
            samples: Vec::new(),
            discount: None,
        }
    }
}

impl<S> SampleCorpus<S> {
    /// An empty corpus.
    pub fn new() -> Self {
        Self::default()
    }

    /// A corpus holding `samples` (of unknown discount).
    pub fn from_samples(samples: Vec<Sample<S>>) -> Self {
        SampleCorpus {
            samples,
            discount: None,
        }
    }

    /// The discount of the environment the samples were collected in
    /// ([`collect_samples`] records it; `None` when unknown). Learners on the corpus refuse a
    /// config discount other than this one.
    pub fn discount(&self) -> Option<f64> {
        self.discount
    }

    /// Records the discount of the environment the samples came from.
    pub fn set_discount(&mut self, discount: Option<f64>) {
        self.discount = discount;
    }

    /// Appends a sample.
    pub fn push(&mut self, sample: Sample<S>) {
        self.samples.push(sample);
    }

    /// Appends the samples of another corpus (the recorded discount stays this corpus's, or
    /// becomes the other's when this one has none).
    pub fn extend(&mut self, other: SampleCorpus<S>) {
        self.samples.extend(other.samples);
        self.discount = self.discount.or(other.discount);
    }

    /// The samples.
    pub fn samples(&self) -> &[Sample<S>] {
        &self.samples
    }

    /// Iterates over the samples.
    pub fn iter(&self) -> std::slice::Iter<'_, Sample<S>> {
        self.samples.iter()
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether the corpus is empty.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The samples, by value.
    pub fn into_samples(self) -> Vec<Sample<S>> {
        self.samples
    }
}

impl<S: Serialize> SampleCorpus<S> {
    /// The corpus as a JSON string.
    ///
    /// # Errors
    /// [`Error::Serialization`] if a state fails to serialise.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string(self).map_err(|e| Error::Serialization {
            reason: e.to_string(),
        })
    }

    /// Writes the corpus as JSON.
    ///
    /// # Errors
    /// [`Error::Serialization`] on a write or serialisation failure.
    pub fn write_json<W: std::io::Write>(&self, writer: W) -> Result<()> {
        serde_json::to_writer(writer, self).map_err(|e| Error::Serialization {
            reason: e.to_string(),
        })
    }
}

impl<S: for<'de> Deserialize<'de>> SampleCorpus<S> {
    /// Reads a corpus from a JSON string.
    ///
    /// # Errors
    /// [`Error::Serialization`] on malformed input.
    pub fn from_json(json: &str) -> Result<Self> {
        serde_json::from_str(json).map_err(|e| Error::Serialization {
            reason: e.to_string(),
        })
    }

    /// Reads a corpus as JSON.
    ///
    /// # Errors
    /// [`Error::Serialization`] on a read failure or malformed input.
    pub fn read_json<Rd: std::io::Read>(reader: Rd) -> Result<Self> {
        serde_json::from_reader(reader).map_err(|e| Error::Serialization {
            reason: e.to_string(),
        })
    }
}

impl<'a, S> IntoIterator for &'a SampleCorpus<S> {
    type Item = &'a Sample<S>;
    type IntoIter = std::slice::Iter<'a, Sample<S>>;
    fn into_iter(self) -> Self::IntoIter {
        self.samples.iter()
    }
}

/// Collects `episodes` episodes of at most `episode_length` steps, each from
/// [`Simulator::reset`], acting with `policy` — the protocol of the papers' training sets (e.g.
/// SysAdmin: 40·n episodes of 15 steps under the uniformly random policy).
///
/// An episode stops early when a step reports `terminated` or `truncated`; the last sample of
/// an episode that reaches `episode_length` is marked `truncated`.
///
/// # Errors
/// [`Error::ResourceLimit`] when the corpus would exceed [`MemoryCap::DEFAULT`] (see
/// [`collect_samples_capped`]); whatever the policy's `act` and the simulator's `step` report
/// (e.g. a policy built for another number of agents, or writing an out-of-range action).
///
/// # Examples
/// ```
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::mdp::{UniformRandomPolicy, Simulator, collect_samples};
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let env = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default())?;
/// let pi = UniformRandomPolicy::new(env.action_counts().to_vec())?;
/// let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
/// let corpus = collect_samples(&env, &pi, 40 * 4, 15, &mut rng)?;
/// assert_eq!(corpus.len(), 600 * 4);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn collect_samples<E, P, R>(
    env: &E,
    policy: &P,
    episodes: usize,
    episode_length: usize,
    rng: &mut R,
) -> Result<SampleCorpus<E::State>>
where
    E: Simulator,
    P: Policy<E::State>,
    R: Rng + ?Sized,
{
    collect_samples_capped(
        env,
        policy,
        episodes,
        episode_length,
        MemoryCap::DEFAULT,
        rng,
    )
}

/// The predicted size of a corpus of `samples` samples of `env`: per sample the [`Sample`]
/// itself, its joint action and rewards (one `usize` and one `f64` per agent) and the heap of
/// its two states ([`Simulator::state_heap_bytes`]).
pub fn sample_corpus_estimate<E: Simulator + ?Sized>(env: &E, samples: u128) -> MemoryEstimate {
    let per_sample = (std::mem::size_of::<Sample<E::State>>() as u128)
        .saturating_add((env.num_agents() as u128).saturating_mul(16))
        .saturating_add((env.state_heap_bytes() as u128).saturating_mul(2));
    let mut need = MemoryEstimate::new("sample corpus");
    need.add_bytes(per_sample.saturating_mul(samples));
    need
}

/// As [`collect_samples`], refusing before collecting anything when the corpus of
/// `episodes · episode_length` samples ([`sample_corpus_estimate`]) would exceed `cap`.
///
/// # Errors
/// [`Error::ResourceLimit`] naming the predicted bytes and the cap; otherwise as
/// [`collect_samples`].
pub fn collect_samples_capped<E, P, R>(
    env: &E,
    policy: &P,
    episodes: usize,
    episode_length: usize,
    cap: MemoryCap,
    rng: &mut R,
) -> Result<SampleCorpus<E::State>>
where
    E: Simulator,
    P: Policy<E::State>,
    R: Rng + ?Sized,
{
    let samples = (episodes as u128).saturating_mul(episode_length as u128);
    cap.check(&sample_corpus_estimate(env, samples))?;
    let mut corpus = SampleCorpus {
        samples: Vec::with_capacity(episodes.saturating_mul(episode_length).min(1 << 24)),
        discount: Some(env.discount()),
    };
    stream_samples(env, policy, episodes, episode_length, rng, |sample| {
        corpus.samples.push(sample);
        Ok(())
    })?;
    Ok(corpus)
}

/// The samples of [`collect_samples`] (the same ones, from the same random stream), handed to
/// `sink` one by one instead of being stored: for a consumer that keeps them in its own form
/// (e.g. LSPI's compact corpus). The last step of every episode is marked truncated unless it
/// terminated.
///
/// # Errors
/// Errors of the policy (including [`Policy::check_action_counts`] before the first step), of
/// the environment, and of `sink`, which end the stream.
pub fn stream_samples<E, P, R>(
    env: &E,
    policy: &P,
    episodes: usize,
    episode_length: usize,
    rng: &mut R,
    mut sink: impl FnMut(Sample<E::State>) -> Result<()>,
) -> Result<()>
where
    E: Simulator,
    P: Policy<E::State>,
    R: Rng + ?Sized,
{
    policy.check_action_counts(env.action_counts())?;
    let mut rng = rng;
    let mut joint_action = vec![0; env.num_agents()];
    for _ in 0..episodes {
        let mut state = env.reset(&mut rng);
        for t in 0..episode_length {
            policy.act(&state, &mut joint_action, &mut rng)?;
            let step = env.step(&state, &joint_action, &mut rng)?;
            let end = step.terminated || step.truncated;
            sink(Sample {
                state,
                joint_action: joint_action.clone(),
                rewards: step.rewards,
                next_state: step.next_state.clone(),
                terminated: step.terminated,
                truncated: step.truncated || (t + 1 == episode_length && !step.terminated),
            })?;
            if end {
                break;
            }
            state = step.next_state;
        }
    }
    Ok(())
}
