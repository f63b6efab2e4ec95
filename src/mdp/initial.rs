//! The initial-state distribution of a factored MDP.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::model::CPT_ROW_SUM_TOLERANCE;

/// Where episodes start: one fixed state, or every state variable drawn independently.
///
/// A fixed state draws nothing from the RNG (so simulators with a fixed start keep their
/// random streams); an independent distribution draws one uniform number per state variable,
/// in variable order, by inversion of the variable's CDF.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum InitialDistribution {
    /// Every episode starts in this state (one value per state variable).
    Fixed(Vec<usize>),
    /// State variable i takes value v with probability `probs[i][v]`, independently.
    Independent(Vec<Vec<f64>>),
}

impl InitialDistribution {
    /// Every variable uniform over its values, independently.
    pub fn uniform(state_cards: &[usize]) -> Self {
        InitialDistribution::Independent(
            state_cards
                .iter()
                .map(|&c| vec![1.0 / c.max(1) as f64; c])
                .collect(),
        )
    }

    /// The fixed state, if the distribution is a point mass given as [`Self::Fixed`].
    pub fn fixed_state(&self) -> Option<&[usize]> {
        match self {
            InitialDistribution::Fixed(s) => Some(s),
            InitialDistribution::Independent(_) => None,
        }
    }

    /// Draws a state.
    pub fn sample(&self, rng: &mut dyn Rng) -> Vec<usize> {
        match self {
            InitialDistribution::Fixed(s) => s.clone(),
            InitialDistribution::Independent(probs) => probs
                .iter()
                .map(|row| crate::mdp::simulator::sample_row(row, rng))
                .collect(),
        }
    }

    /// P(x₀ = `state`); 0 for a state of the wrong length or with out-of-range values.
    pub fn prob(&self, state: &[usize]) -> f64 {
        match self {
            InitialDistribution::Fixed(s) => f64::from(u8::from(s.as_slice() == state)),
            InitialDistribution::Independent(probs) => {
                if probs.len() != state.len() {
                    return 0.0;
                }
                probs
                    .iter()
                    .zip(state)
                    .map(|(row, &v)| row.get(v).copied().unwrap_or(0.0))
                    .product()
            }
        }
    }

    /// Checks the distribution against the model's state cardinalities.
    ///
    /// # Errors
    /// [`Error::InvalidModel`] naming the variable whose value or row is invalid.
    pub(crate) fn validate(&self, state_cards: &[usize]) -> Result<()> {
        let bad = |reason: String| Err(Error::InvalidModel { reason });
        match self {
            InitialDistribution::Fixed(s) => {
                crate::error::check_domain("initial state", s, state_cards)
                    .or_else(|e| bad(e.to_string()))
            }
            InitialDistribution::Independent(probs) => {
                if probs.len() != state_cards.len() {
                    return bad(format!(
                        "initial distribution has {} rows for {} state variables",
                        probs.len(),
                        state_cards.len()
                    ));
                }
                for (i, (row, &c)) in probs.iter().zip(state_cards).enumerate() {
                    if row.len() != c {
                        return bad(format!(
                            "initial distribution of state variable {i}: {} probabilities for {c} values",
                            row.len()
                        ));
                    }
                    if let Some(v) = row.iter().position(|p| !(p.is_finite() && *p >= 0.0)) {
                        return bad(format!(
                            "initial distribution of state variable {i}: P(value {v}) = {} is not a probability",
                            row[v]
                        ));
                    }
                    let sum: f64 = row.iter().sum();
                    if (sum - 1.0).abs() > CPT_ROW_SUM_TOLERANCE {
                        return bad(format!(
                            "initial distribution of state variable {i} sums to {sum}, not 1"
                        ));
                    }
                }
                Ok(())
            }
        }
    }

    /// Calls `f(entry, probability)` for every joint value of `scope` (with cardinalities
    /// `cards`, `entry` its row-major index) of positive marginal probability under the
    /// distribution.
    pub(crate) fn for_each_scope_entry(
        &self,
        scope: &[crate::mdp::StateVar],
        cards: &[usize],
        mut f: impl FnMut(usize, f64),
    ) {
        let marg: Vec<Vec<f64>> = scope
            .iter()
            .zip(cards)
            .map(|(v, &c)| match self {
                InitialDistribution::Fixed(s) => {
                    let mut row = vec![0.0; c];
                    if let Some(r) = s.get(v.index()).and_then(|&x| row.get_mut(x)) {
                        *r = 1.0;
                    }
                    row
                }
                InitialDistribution::Independent(p) => {
                    p.get(v.index()).cloned().unwrap_or_else(|| vec![0.0; c])
                }
            })
            .collect();
        crate::factor::for_each_assignment(cards, |idx, x| {
            let p: f64 = marg
                .iter()
                .zip(x)
                .map(|(r, &v)| r.get(v).copied().unwrap_or(0.0))
                .product();
            if p > 0.0 {
                f(idx, p);
            }
        });
    }

    /// Calls `f(state, probability)` for every state of positive probability, in row-major
    /// order (the first variable slowest). Used by exact evaluation.
    pub(crate) fn for_each_state(&self, state_cards: &[usize], mut f: impl FnMut(&[usize], f64)) {
        match self {
            InitialDistribution::Fixed(s) => f(s, 1.0),
            InitialDistribution::Independent(probs) => {
                crate::factor::for_each_assignment(state_cards, |_, x| {
                    let p: f64 = probs
                        .iter()
                        .zip(x)
                        .map(|(r, &v)| r.get(v).copied().unwrap_or(0.0))
                        .product();
                    if p > 0.0 {
                        f(x, p);
                    }
                });
            }
        }
    }
}

#[cfg(test)]
fn draw(rng: &mut dyn Rng, n: usize) -> usize {
    use rand::RngExt;
    rng.random_range(0..n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::Xoshiro256PlusPlus};

    #[test]
    fn probabilities_and_samples_agree() {
        let d = InitialDistribution::Independent(vec![vec![0.25, 0.75], vec![0.5, 0.0, 0.5]]);
        d.validate(&[2, 3]).unwrap();
        let mut total = 0.0;
        let mut count = 0;
        d.for_each_state(&[2, 3], |_, p| {
            total += p;
            count += 1;
        });
        assert!((total - 1.0).abs() < 1e-12);
        assert_eq!(count, 4); // value 1 of the second variable has probability 0
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let n = 40_000;
        let hits = (0..n).filter(|_| d.sample(&mut rng) == vec![1, 2]).count();
        let p = d.prob(&[1, 2]);
        assert!((hits as f64 / n as f64 - p).abs() < 0.01, "{hits} vs {p}");
        assert_eq!(draw(&mut rng, 1), 0);
    }

    #[test]
    fn invalid_distributions_are_refused() {
        let bad = InitialDistribution::Independent(vec![vec![0.5, 0.6]]);
        assert!(matches!(
            bad.validate(&[2]),
            Err(Error::InvalidModel { .. })
        ));
        let short = InitialDistribution::Independent(vec![vec![1.0]]);
        assert!(short.validate(&[2]).is_err());
        let out = InitialDistribution::Fixed(vec![2]);
        assert!(out.validate(&[2]).is_err());
    }
}
