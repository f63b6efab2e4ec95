//! [`LspiCorpus`]: a sample corpus stored for the matrix-free solver (bit-packed next states
//! and a feature tape), collected without ever holding the samples as vectors.

use rand::Rng;

use super::tape::{Idx, Layout, Tape, fits, tape_estimate};
use super::{LspiConfig, bad_field};
use crate::error::{Error, Result, check_domain};
use crate::mdp::{Policy, Sample, SampleCorpus, Simulator};
use crate::memory::MemoryEstimate;
use crate::qfunction::LinearQFunction;

/// States bit-packed, ⌈log₂ cardinality⌉ bits per variable, no variable straddling a word.
#[derive(Clone, Debug)]
pub(super) struct PackedStates {
    /// (word, shift, mask) of each variable within a state's words.
    slots: Vec<(usize, u32, u64)>,
    words_per_state: usize,
    words: Vec<u64>,
}

impl PackedStates {
    fn new(cards: &[usize], capacity: usize) -> Self {
        let mut slots = Vec::with_capacity(cards.len());
        let (mut word, mut used) = (0usize, 0u32);
        for &c in cards {
            let bits = usize::BITS - (c.max(2) - 1).leading_zeros();
            if used + bits > 64 {
                word += 1;
                used = 0;
            }
            slots.push((word, used, (1u64 << bits) - 1));
            used += bits;
        }
        let words_per_state = if cards.is_empty() { 0 } else { word + 1 };
        PackedStates {
            slots,
            words_per_state,
            words: Vec::with_capacity(capacity * words_per_state),
        }
    }

    fn words_for(cards: &[usize]) -> usize {
        PackedStates::new(cards, 0).words_per_state
    }

    fn push(&mut self, state: &[usize]) {
        let start = self.words.len();
        self.words.resize(start + self.words_per_state, 0);
        let w = &mut self.words[start..];
        for (&(word, shift, _), &x) in self.slots.iter().zip(state) {
            w[word] |= (x as u64) << shift;
        }
    }

    pub(super) fn get(&self, i: usize, out: &mut [usize]) {
        let w = &self.words[i * self.words_per_state..(i + 1) * self.words_per_state];
        for (o, &(word, shift, mask)) in out.iter_mut().zip(&self.slots) {
            *o = ((w[word] >> shift) & mask) as usize;
        }
    }
}

/// The tape in the narrowest entry type.
#[derive(Clone, Debug)]
pub(super) enum AnyTape {
    U8(Tape<u8>),
    U16(Tape<u16>),
    U32(Tape<u32>),
}

/// A sample corpus stored for LSPI's matrix-free solver: per sample, one entry per feature
/// scope for φ(x, a) and one for φ(x', π(x')) (1, 2 or 4 bytes each), the reward, whether x'
/// is terminal, and x' bit-packed (for the greedy pass). At SysAdmin ring n = 1 000 with the
/// pair basis this is ~4.5 KB per sample where a [`SampleCorpus`] of `Vec<usize>` states takes
/// ~48 KB.
///
/// Built for one Q-function structure (its basis); [`lspi_corpus`](super::lspi_corpus) runs
/// LSPI on it.
#[derive(Clone, Debug)]
pub struct LspiCorpus {
    pub(super) tape: AnyTape,
    pub(super) next_states: PackedStates,
    pub(super) discount: Option<f64>,
    pub(super) num_features: usize,
    /// [`basis_signature`] of the basis it was stored for.
    pub(super) signature: u64,
}

impl LspiCorpus {
    /// The predicted bytes of a corpus of `samples` samples for `q`'s basis (what
    /// [`collect`](Self::collect) and [`from_corpus`](Self::from_corpus) check against
    /// [`LspiConfig::memory_cap`]).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when the basis has a custom or real block (closures are not
    /// tabulated).
    pub fn estimate(
        q: &LinearQFunction,
        samples: usize,
        config: &LspiConfig,
    ) -> Result<MemoryEstimate> {
        let layout = layout_of(q)?;
        let mut e = tape_estimate(&layout, samples, config.shards);
        e.add_u128::<u64>(
            samples as u128 * PackedStates::words_for(q.basis().state_cards()) as u128,
        );
        Ok(e)
    }

    /// Stores `corpus` for `q`'s basis.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for a sample that does not fit `q`; [`Error::ResourceLimit`] above
    /// [`LspiConfig::memory_cap`]; [`Error::InvalidConfig`] for a custom or real block or a bad config.
    pub fn from_corpus<S: crate::basis::QState + Sync>(
        q: &LinearQFunction,
        corpus: &SampleCorpus<S>,
        config: &LspiConfig,
    ) -> Result<Self> {
        let mut b = Builder::new(q, corpus.len(), config)?;
        for s in corpus.samples() {
            b.push(q, s)?;
        }
        Ok(b.finish(corpus.discount(), config.shards))
    }

    /// Collects `episodes` episodes of at most `episode_length` steps of `policy` in `env`,
    /// each from [`Simulator::reset`], straight into a corpus for `q`: the same samples, from
    /// the same random draws, as [`crate::mdp::collect_samples`] with the same `rng`, without
    /// holding them as vectors.
    ///
    /// # Errors
    /// As [`from_corpus`](Self::from_corpus), plus the policy's and the simulator's errors;
    /// the memory check runs before anything is collected, for `episodes · episode_length`
    /// samples.
    pub fn collect<E, P, R>(
        env: &E,
        policy: &P,
        episodes: usize,
        episode_length: usize,
        q: &LinearQFunction,
        config: &LspiConfig,
        rng: &mut R,
    ) -> Result<Self>
    where
        E: Simulator,
        E::State: crate::basis::QState,
        P: Policy<E::State>,
        R: Rng + ?Sized,
    {
        let total = episodes.saturating_mul(episode_length);
        let mut b = Builder::new(q, total, config)?;
        crate::mdp::stream_samples(env, policy, episodes, episode_length, rng, |sample| {
            b.push(q, &sample)
        })?;
        Ok(b.finish(Some(env.discount()), config.shards))
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        match &self.tape {
            AnyTape::U8(t) => t.len(),
            AnyTape::U16(t) => t.len(),
            AnyTape::U32(t) => t.len(),
        }
    }

    /// Whether it holds no sample.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The discount of the environment the samples came from, when known.
    pub fn discount(&self) -> Option<f64> {
        self.discount
    }

    /// Number of features of the basis it was stored for.
    pub fn num_features(&self) -> usize {
        self.num_features
    }
}

pub(super) fn layout_of(q: &LinearQFunction) -> Result<Layout> {
    Layout::new(q).ok_or_else(|| {
        bad_field(
            "solver",
            "Krylov",
            "the matrix-free solver tabulates every block; this basis has a custom or real block",
        )
    })
}

struct Builder {
    tape: AnyTape,
    next_states: PackedStates,
    k: usize,
    signature: u64,
}

impl Builder {
    fn new(q: &LinearQFunction, samples: usize, config: &LspiConfig) -> Result<Self> {
        config.validate()?;
        let need = LspiCorpus::estimate(q, samples, config)?;
        config.memory_cap.check(&need)?;
        let layout = layout_of(q)?;
        let shards = config.shards;
        let tape = match layout.entry_bytes() {
            1 => {
                fits::<u8>(&layout)?;
                AnyTape::U8(Tape::with_capacity(layout, samples, shards))
            }
            2 => AnyTape::U16(Tape::with_capacity(layout, samples, shards)),
            _ => {
                fits::<u32>(&layout)?;
                AnyTape::U32(Tape::with_capacity(layout, samples, shards))
            }
        };
        Ok(Builder {
            tape,
            next_states: PackedStates::new(q.basis().state_cards(), samples),
            k: q.num_features(),
            signature: basis_signature(q),
        })
    }

    fn push<S: crate::basis::QState>(&mut self, q: &LinearQFunction, s: &Sample<S>) -> Result<()> {
        // The checks of `features_into` (lengths and ranges), for both states, without
        // computing the features (which cost 2/3 of the collection at n = 1 000).
        let basis = q.basis();
        q.check_state_parts("state", &s.state)?;
        q.check_state_parts("next state", &s.next_state)?;
        check_domain("joint action", &s.joint_action, basis.action_counts())?;
        let r = s.reward();
        fn push_to<I: Idx, S: crate::basis::QState>(t: &mut Tape<I>, s: &Sample<S>, r: f64) {
            t.push(s.state.discrete(), &s.joint_action, r, s.terminated);
        }
        match &mut self.tape {
            AnyTape::U8(t) => push_to(t, s, r),
            AnyTape::U16(t) => push_to(t, s, r),
            AnyTape::U32(t) => push_to(t, s, r),
        }
        self.next_states.push(s.next_state.discrete());
        Ok(())
    }

    fn finish(mut self, discount: Option<f64>, shards: usize) -> LspiCorpus {
        match &mut self.tape {
            AnyTape::U8(t) => t.reshard(shards),
            AnyTape::U16(t) => t.reshard(shards),
            AnyTape::U32(t) => t.reshard(shards),
        }
        LspiCorpus {
            tape: self.tape,
            next_states: self.next_states,
            discount,
            num_features: self.k,
            signature: self.signature,
        }
    }
}

/// Refuses a corpus stored for another basis (its size, or its structure and tables).
pub(super) fn check_corpus(q: &LinearQFunction, c: &LspiCorpus) -> Result<()> {
    if c.num_features != q.num_features() {
        return Err(Error::ShapeMismatch {
            what: "LspiCorpus features (stored for another basis)".into(),
            expected: q.num_features().to_string(),
            got: c.num_features.to_string(),
        });
    }
    let sig = basis_signature(q);
    if c.signature != sig {
        return Err(Error::ShapeMismatch {
            what: "LspiCorpus basis (stored for another basis of the same size: cardinalities, \
                   block scopes or tables differ)"
                .into(),
            expected: format!("signature {sig:016x}"),
            got: format!("signature {:016x}", c.signature),
        });
    }
    Ok(())
}

/// FNV-1a over everything of `q`'s basis the tape depends on: the state cardinalities, the
/// action counts, and per block its owner, scopes, kind, feature count and tables.
fn basis_signature(q: &LinearQFunction) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        for b in x.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    let basis = q.basis();
    for &c in basis.state_cards() {
        eat(c as u64);
    }
    eat(u64::MAX);
    for &c in basis.action_counts() {
        eat(c as u64);
    }
    for blk in basis.blocks() {
        eat(u64::MAX - 1);
        eat(blk.owner().index() as u64);
        for v in blk.state_scope() {
            eat(v.index() as u64);
        }
        eat(u64::MAX - 2);
        for a in blk.agent_scope() {
            eat(a.index() as u64);
        }
        eat(blk.num_features() as u64);
        match blk.kind() {
            crate::basis::BlockKind::Indicator => eat(1),
            crate::basis::BlockKind::Tables { values, .. } => {
                eat(2);
                for v in values {
                    eat(v.to_bits());
                }
            }
            _ => eat(3),
        }
    }
    h
}
