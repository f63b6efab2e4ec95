//! Seed streams: the one place the library derives random generators from a user's seed.
//!
//! Stochastic functions take an injected generator. Where the library must make streams of its
//! own — parallel tasks, batched instances, one stream per sample — it derives them from a
//! user's seed and a stream index with [`derive_seed`], so that results are functions of the
//! seed alone, whatever the number of threads.

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

/// SplitMix64's increment (2^64 / φ, odd).
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The SplitMix64 output function (Steele, Lea & Flood 2014): a bijection of `u64` with good
/// avalanche.
#[inline]
fn splitmix64_mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A sub-seed for task (or stream) `stream` of a computation seeded with `seed`.
///
/// It is output number `stream` (counting from 0) of the SplitMix64 generator started from state
/// `seed`: `mix(seed + (stream + 1) · 0x9E3779B97F4A7C15)` with wrapping arithmetic and SplitMix64's
/// output mix. Distinct streams of one seed give distinct sub-seeds (the map is a bijection in
/// `stream` for a fixed `seed`), so parallel tasks seeded by `(seed, task_index)` are
/// reproducible and do not depend on the scheduling.
///
/// # Examples
/// ```
/// use coordinated_rl::rng::derive_seed;
/// // SplitMix64 from state 0: its first output.
/// assert_eq!(derive_seed(0, 0), 0xE220_A839_7B1D_CDAF);
/// assert_ne!(derive_seed(7, 0), derive_seed(7, 1));
/// ```
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    splitmix64_mix(seed.wrapping_add(stream.wrapping_add(1).wrapping_mul(GOLDEN_GAMMA)))
}

/// The generator of stream `stream` of `seed`:
/// `Xoshiro256PlusPlus::seed_from_u64(derive_seed(seed, stream))`.
pub fn stream_rng(seed: u64, stream: u64) -> Xoshiro256PlusPlus {
    Xoshiro256PlusPlus::seed_from_u64(derive_seed(seed, stream))
}

/// A uniform draw from `0..count` (`count` ≥ 1) for draw `draw` of stream `stream` of `seed`,
/// without building a generator: `derive_seed(derive_seed(seed, stream), draw)` reduced by
/// Lemire's multiply-shift (bias below count / 2^64).
#[inline]
pub fn uniform_index(seed: u64, stream: u64, draw: u64, count: usize) -> usize {
    let x = derive_seed(derive_seed(seed, stream), draw);
    ((u128::from(x) * count as u128) >> 64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_index_is_uniform_and_in_range() {
        let mut counts = [0usize; 3];
        for i in 0..30_000 {
            let v = uniform_index(5, 7, i, 3);
            counts[v] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
        assert_eq!(uniform_index(1, 2, 3, 1), 0);
    }
}
