//! Shared generators and brute-force references for the integration tests.
#![allow(dead_code)]

use coordinated_rl::{CoordinationGraph, Factor, VarId};
use proptest::prelude::*;

/// Relative tolerance for exact-inference comparisons (sums of logs, probabilities).
pub const EXACT_TOL: f64 = 1e-9;

/// |a − b| ≤ tol · max(1, |a|, |b|), with equal infinities accepted.
pub fn close(a: f64, b: f64, tol: f64) -> bool {
    if a == b {
        return true;
    }
    (a - b).abs() <= tol * 1f64.max(a.abs()).max(b.abs())
}

/// Every full assignment of `cards`, in row-major order.
pub fn assignments(cards: &[usize]) -> Vec<Vec<usize>> {
    let mut out = vec![vec![]];
    for &c in cards {
        out = out
            .into_iter()
            .flat_map(|a| {
                (0..c).map(move |x| {
                    let mut b = a.clone();
                    b.push(x);
                    b
                })
            })
            .collect();
    }
    out
}

/// Brute-force answers by enumerating all joint assignments.
pub struct Brute {
    /// max value and the lexicographically... (any) maximiser set
    pub max: f64,
    /// ln Σ exp(β Σ f)
    pub ln_z: f64,
    /// per-assignment total β Σ f
    pub totals: Vec<(Vec<usize>, f64)>,
}

pub fn brute(graph: &CoordinationGraph, beta: f64) -> Brute {
    let totals: Vec<(Vec<usize>, f64)> = assignments(graph.cards())
        .into_iter()
        .map(|a| {
            let t = graph.eval(&a).unwrap();
            (a, t)
        })
        .collect();
    let max = totals.iter().map(|t| t.1).fold(f64::NEG_INFINITY, f64::max);
    let m = totals
        .iter()
        .map(|t| beta * t.1)
        .fold(f64::NEG_INFINITY, f64::max);
    let ln_z = if m == f64::NEG_INFINITY {
        m
    } else {
        m + totals
            .iter()
            .map(|t| (beta * t.1 - m).exp())
            .sum::<f64>()
            .ln()
    };
    Brute { max, ln_z, totals }
}

impl Brute {
    /// Probability of each assignment under exp(β Σ f) / Z.
    pub fn probs(&self, beta: f64) -> Vec<f64> {
        self.totals
            .iter()
            .map(|t| (beta * t.1 - self.ln_z).exp())
            .collect()
    }

    /// Marginal of a scope (sorted variables with cards), laid out row-major.
    pub fn marginal(&self, beta: f64, scope: &[VarId], cards: &[usize]) -> Vec<f64> {
        let size: usize = cards.iter().product();
        let mut m = vec![0.0; size];
        for ((a, _), p) in self.totals.iter().zip(self.probs(beta)) {
            let mut idx = 0;
            for (v, &c) in scope.iter().zip(cards) {
                idx = idx * c + a[v.index()];
            }
            m[idx] += p;
        }
        m
    }
}

/// A random small graph: up to `max_vars` variables of cardinality 1–4, factors of arity 0–3
/// (duplicate scopes possible), entries in [-3, 3] with some −∞.
pub fn arb_graph(max_vars: usize, max_factors: usize) -> impl Strategy<Value = CoordinationGraph> {
    (1..=max_vars)
        .prop_flat_map(move |n| (prop::collection::vec(1usize..=4, n), 0..=max_factors))
        .prop_flat_map(|(cards, nf)| {
            let n = cards.len();
            let factor = (prop::collection::vec(0..n, 0..=3.min(n)), any::<u64>());
            (Just(cards), prop::collection::vec(factor, nf))
        })
        .prop_map(|(cards, specs)| {
            let factors = specs
                .into_iter()
                .map(|(mut vars, seed)| {
                    vars.sort_unstable();
                    vars.dedup();
                    let scope: Vec<VarId> = vars.iter().map(|&v| VarId::new(v)).collect();
                    let fc: Vec<usize> = vars.iter().map(|&v| cards[v]).collect();
                    let mut s = seed;
                    Factor::from_fn(scope, fc, |_| {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        let u = (s >> 11) as f64 / (1u64 << 53) as f64;
                        if u < 0.07 {
                            f64::NEG_INFINITY
                        } else {
                            6.0 * u - 3.0
                        }
                    })
                    .unwrap()
                })
                .collect();
            CoordinationGraph::new(cards, factors).unwrap()
        })
}
