//! Shared brute-force references for the integration tests.
#![allow(dead_code)]

use coordinated_rl::mdp::{FactoredMdp, FlatSpace};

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
