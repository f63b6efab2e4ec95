//! Shared generators and brute-force references for the integration tests: exact inference on
//! small graphs by enumeration, and dense models of small factored MDPs.
#![allow(dead_code)]

pub mod models;

use coordinated_rl::mdp::{FactoredMdp, FlatSpace};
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

// ----- dense references for factored MDPs -----

/// Tolerances used across the tests.
pub mod tol {
    /// Agreement between two exact computations of the same value function.
    pub const VALUE: f64 = 1e-8;
    /// Bellman residual of an exact solution.
    pub const RESIDUAL: f64 = 1e-9;
}

/// The dense model of a small factored MDP: P[x][a][x'] and R[x][a], computed entry by entry
/// from `FactoredMdp::transition_prob` and `FactoredMdp::reward` (no factored shortcut).
pub struct Dense {
    pub ns: usize,
    pub na: usize,
    pub p: Vec<f64>,
    pub r: Vec<f64>,
    pub gamma: f64,
}

impl Dense {
    pub fn new(mdp: &FactoredMdp) -> Dense {
        let space = FlatSpace::new(mdp, u64::MAX).unwrap();
        let (ns, na) = (space.num_states(), space.num_joint_actions());
        let mut p = vec![0.0; ns * na * ns];
        let mut r = vec![0.0; ns * na];
        for x in 0..ns {
            let xs = space.state(x).unwrap();
            for a in 0..na {
                let av = space.joint_action(a).unwrap();
                r[x * na + a] = mdp.reward(&xs, &av).unwrap();
                for y in 0..ns {
                    let ys = space.state(y).unwrap();
                    p[(x * na + a) * ns + y] = mdp.transition_prob(&xs, &av, &ys).unwrap();
                }
            }
        }
        Dense {
            ns,
            na,
            p,
            r,
            gamma: mdp.discount(),
        }
    }

    pub fn q(&self, v: &[f64]) -> Vec<f64> {
        (0..self.ns * self.na)
            .map(|xa| {
                let row = &self.p[xa * self.ns..(xa + 1) * self.ns];
                self.r[xa] + self.gamma * row.iter().zip(v).map(|(p, v)| p * v).sum::<f64>()
            })
            .collect()
    }

    pub fn bellman_residual(&self, v: &[f64]) -> f64 {
        let q = self.q(v);
        q.chunks(self.na)
            .zip(v)
            .map(|(row, &vx)| (row.iter().copied().fold(f64::MIN, f64::max) - vx).abs())
            .fold(0.0, f64::max)
    }

    /// V^π = (I − γ P^π)^{-1} R^π by Gaussian elimination, π a flat action per state.
    pub fn evaluate(&self, pi: &[usize]) -> Vec<f64> {
        let n = self.ns;
        let mut m = vec![0.0; n * (n + 1)];
        for x in 0..n {
            let xa = x * self.na + pi[x];
            for y in 0..n {
                m[x * (n + 1) + y] =
                    if x == y { 1.0 } else { 0.0 } - self.gamma * self.p[xa * n + y];
            }
            m[x * (n + 1) + n] = self.r[xa];
        }
        solve(&mut m, n)
    }

    /// Σ_{t<h} γ^t E[R_t] under π, by dense backward recursion.
    pub fn horizon(&self, pi: &[usize], h: usize) -> Vec<f64> {
        let mut v = vec![0.0; self.ns];
        for _ in 0..h {
            let q = self.q(&v);
            v = (0..self.ns).map(|x| q[x * self.na + pi[x]]).collect();
        }
        v
    }
}

/// Solves the augmented n × (n+1) system in place (partial pivoting).
fn solve(m: &mut [f64], n: usize) -> Vec<f64> {
    let w = n + 1;
    for c in 0..n {
        let piv = (c..n)
            .max_by(|&a, &b| m[a * w + c].abs().total_cmp(&m[b * w + c].abs()))
            .unwrap();
        for j in 0..w {
            m.swap(c * w + j, piv * w + j);
        }
        for r in 0..n {
            if r != c {
                let f = m[r * w + c] / m[c * w + c];
                if f != 0.0 {
                    for j in c..w {
                        m[r * w + j] -= f * m[c * w + j];
                    }
                }
            }
        }
    }
    (0..n).map(|r| m[r * w + n] / m[r * w + r]).collect()
}

/// Upper 0.1% point of the chi-square distribution with `df` degrees of freedom
/// (Wilson–Hilferty approximation).
pub fn chi_square_critical_999(df: usize) -> f64 {
    let d = df as f64;
    let z = 3.090_232;
    d * (1.0 - 2.0 / (9.0 * d) + z * (2.0 / (9.0 * d)).sqrt()).powi(3)
}

/// Pearson's statistic of `counts` against `probs` (bins with expected count below 5 are
/// pooled); returns (statistic, degrees of freedom). Panics if a zero-probability bin is hit.
pub fn chi_square(counts: &[u64], probs: &[f64]) -> (f64, usize) {
    let total: u64 = counts.iter().sum();
    let n = total as f64;
    let (mut stat, mut bins) = (0.0, 0usize);
    let (mut pooled_obs, mut pooled_exp) = (0.0, 0.0);
    for (&c, &p) in counts.iter().zip(probs) {
        assert!(p > 0.0 || c == 0, "a zero-probability outcome was drawn");
        let e = p * n;
        if e >= 5.0 {
            stat += (c as f64 - e).powi(2) / e;
            bins += 1;
        } else {
            pooled_obs += c as f64;
            pooled_exp += e;
        }
    }
    if pooled_exp >= 5.0 {
        stat += (pooled_obs - pooled_exp).powi(2) / pooled_exp;
        bins += 1;
    }
    (stat, bins.saturating_sub(1))
}

/// The exact optimum and uniform-random values per agent (expected discounted value from the
/// initial distribution) of a small factored MDP, with the solver that scores other policies.
pub struct ModelReference {
    pub solver: coordinated_rl::mdp::ExactSolver,
    pub optimal: f64,
    pub random: f64,
    pub n: usize,
}

impl ModelReference {
    pub fn new(mdp: &FactoredMdp) -> Self {
        use coordinated_rl::mdp::{ExactConfig, ExactSolver};
        let n = mdp.num_agents();
        let solver = ExactSolver::new(mdp, ExactConfig::default()).unwrap();
        let sol = solver.solve().unwrap();
        let optimal = solver.initial_value(&sol.values).unwrap() / n as f64;
        let k = solver.space().num_joint_actions();
        let random = solver
            .evaluate_stochastic_policy(|_, p| p.fill(1.0 / k as f64))
            .unwrap();
        let random = solver.initial_value(&random.values).unwrap() / n as f64;
        ModelReference {
            solver,
            optimal,
            random,
            n,
        }
    }

    /// E[V^π(x₀)] per agent of a deterministic policy, exactly.
    pub fn value<P: coordinated_rl::mdp::Policy<Vec<usize>>>(&self, pi: &P) -> f64 {
        use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let eval = self
            .solver
            .evaluate_policy(|x, a| pi.act(&x.to_vec(), a, &mut rng))
            .unwrap();
        self.solver.initial_value(&eval.values).unwrap() / self.n as f64
    }

    /// q = (v − V_random) / (V* − V_random): the share of the way from random to optimal.
    pub fn share(&self, v: f64) -> f64 {
        (v - self.random) / (self.optimal - self.random)
    }
}
