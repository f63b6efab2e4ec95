//! Multiagent LSPI (Guestrin, Lagoudakis & Parr 2002, Section 5): least-squares policy iteration
//! over a stored sample corpus, with the greedy joint action π(x') chosen by the coordination
//! graph's max pass.
//!
//! Each iteration is LSTDQ for the greedy policy π of the current weights:
//! A = Σ φ(x,a) (φ(x,a) − γ φ(x', π(x')))ᵀ, b = Σ φ(x,a) r, and w ← A⁻¹ b.
//!
//! # Speed
//! A = M − γ C with M = Σ φ φᵀ fixed for the corpus and C = Σ φ φ'ᵀ depending on π. Both are
//! accumulated once; afterwards only the samples whose greedy next action changed update C
//! (C += φ (φ'_new − φ'_old)ᵀ), so late iterations cost little more than the greedy actions.
//! Accumulation writes the sparse features of blocks of 256 samples into dense rows and adds
//! Φᵀ(Φ − γΦ') with faer's GEMM, which measured faster than a sparse outer-product scatter on
//! SysAdmin (whose features are dense within blocks). It runs in parallel over a fixed number
//! of shards of the corpus whose partial sums are added in shard order: the result does not
//! depend on the number of threads.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::linalg;
use crate::mdp::{Sample, SampleCorpus};
use crate::qfunction::{LinearQFunction, SparseFeatures};

/// LSPI settings.
///
/// Defaults: γ = 0.95, at most 20 iterations, stop when ‖Δw‖ ≤ 1e-6 · max(1, ‖w‖) or when no
/// greedy action on the corpus changed, ridge 0.01 (relative to the mean diagonal of A),
/// 8 shards.
///
/// The ridge default comes from a sweep on SysAdmin star n = 3 with the spec's sample protocol
/// (10 sample sets, exact evaluation of the greedy policy, fraction of V* per agent; single /
/// pair basis): 1e-6 → 0.965 / 0.803, 1e-4 → 0.934 / 0.917, 1e-3 → 0.990 / 0.981,
/// 1e-2 → 0.991 / 0.991, 1e-1 → 0.982 / 0.982. With 1 800 samples many (x, a) features are
/// rarely or never active, and the ridge keeps their weights from absorbing noise; with 30
/// times more data every setting reaches V*.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LspiConfig {
    /// Discount γ in [0, 1).
    pub discount: f64,
    /// Most policy-iteration steps.
    pub max_iterations: usize,
    /// Relative weight-change tolerance.
    pub weight_tolerance: f64,
    /// Ridge λ added to A's diagonal, as a multiple of the mean |A_ii| (0 disables it).
    pub ridge: f64,
    /// Number of corpus shards accumulated in parallel (fixes the summation order).
    pub shards: usize,
}

impl Default for LspiConfig {
    fn default() -> Self {
        LspiConfig {
            discount: 0.95,
            max_iterations: 20,
            weight_tolerance: 1e-6,
            ridge: 1e-2,
            shards: 8,
        }
    }
}

impl LspiConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &str, value: String, reason: &str| {
            Err(Error::InvalidParameter {
                name: name.into(),
                value,
                reason: reason.into(),
            })
        };
        super::check_discount(self.discount)?;
        super::check_counts(
            "max_iterations, shards",
            &[self.max_iterations, self.shards],
        )?;
        if self.weight_tolerance.is_nan() || self.weight_tolerance < 0.0 {
            return bad(
                "weight_tolerance",
                self.weight_tolerance.to_string(),
                "must be >= 0",
            );
        }
        if !self.ridge.is_finite() || self.ridge < 0.0 {
            return bad("ridge", self.ridge.to_string(), "must be finite and >= 0");
        }
        Ok(())
    }
}

/// Diagnostics of one LSPI iteration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LspiIteration {
    /// The weights it produced.
    pub weights: Vec<f64>,
    /// ‖w_new − w_old‖₂.
    pub weight_change: f64,
    /// Samples whose greedy next joint action differs from the previous iteration's (all of
    /// them in the first iteration).
    pub greedy_changes: usize,
    /// ‖(A + λI) w − b‖ / ‖b‖ of the solve.
    pub residual: f64,
    /// max/min |pivot| of the LU factor; above 1e12 the system is ill-conditioned.
    pub condition_estimate: f64,
}

/// Why LSPI stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum LspiStop {
    /// The weights changed by less than the tolerance.
    WeightsConverged,
    /// No greedy action on the corpus changed: the next iteration would repeat this one.
    PolicyStable,
    /// The iteration budget ran out.
    MaxIterations,
}

/// The outcome of [`lspi`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LspiReport {
    /// Every iteration's weights and diagnostics.
    pub iterations: Vec<LspiIteration>,
    /// Why it stopped.
    pub stop: LspiStop,
}

/// The LSTDQ system A w = b accumulated over a set of samples for one policy.
#[derive(Clone, Debug, PartialEq)]
pub struct LstdqSystem {
    k: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    samples: usize,
}

impl LstdqSystem {
    /// An empty system over `k` features.
    pub fn zeros(k: usize) -> Self {
        LstdqSystem {
            k,
            a: vec![0.0; k * k],
            b: vec![0.0; k],
            samples: 0,
        }
    }

    /// Accumulates A and b over `samples` for the greedy policy of `q`'s weights.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] for a sample whose state or action does not fit `q`.
    pub fn accumulate(
        q: &LinearQFunction,
        samples: &[Sample<Vec<usize>>],
        discount: f64,
    ) -> Result<Self> {
        let n = q.basis().action_counts().len();
        let mut actions = vec![0usize; samples.len() * n];
        greedy_actions(
            q,
            samples,
            std::slice::from_ref(&(0..samples.len())),
            &mut actions,
        )?;
        accumulate_dense(q, samples, &actions, discount)
    }

    /// Adds another system over the same features (LSTDQ is additive over samples).
    ///
    /// # Errors
    /// [`Error::TableLength`] when the feature counts differ.
    pub fn add(&mut self, other: &LstdqSystem) -> Result<()> {
        if other.k != self.k {
            return Err(Error::TableLength {
                scope: Vec::new(),
                expected: self.k,
                got: other.k,
            });
        }
        self.a.iter_mut().zip(&other.a).for_each(|(x, y)| *x += y);
        self.b.iter_mut().zip(&other.b).for_each(|(x, y)| *x += y);
        self.samples += other.samples;
        Ok(())
    }

    /// A, row-major k × k.
    pub fn matrix(&self) -> &[f64] {
        &self.a
    }

    /// b.
    pub fn vector(&self) -> &[f64] {
        &self.b
    }

    /// Number of samples accumulated.
    pub fn num_samples(&self) -> usize {
        self.samples
    }
}

/// Per-task buffers.
struct Scratch {
    phi: SparseFeatures,
    next: SparseFeatures,
    old: SparseFeatures,
}

impl Scratch {
    fn new(k: usize) -> Self {
        let cap = k.min(4096);
        let sf = || SparseFeatures {
            indices: Vec::with_capacity(cap),
            values: Vec::with_capacity(cap),
        };
        Scratch {
            phi: sf(),
            next: sf(),
            old: sf(),
        }
    }
}

/// Rows per dense block of the accumulation.
const BLOCK_ROWS: usize = 256;

/// Adds sparse `f` times `c` into the dense row `row`.
fn scatter(row: &mut [f64], f: &SparseFeatures, c: f64) {
    for (&i, &v) in f.indices.iter().zip(&f.values) {
        row[i] += c * v;
    }
}

/// A = Σ φ (φ − γ φ')ᵀ and b = Σ φ r over `samples`, with φ' at the next actions `actions`
/// (flattened, one joint action per sample): dense blocks of rows multiplied by faer's GEMM.
fn accumulate_dense(
    q: &LinearQFunction,
    samples: &[Sample<Vec<usize>>],
    actions: &[usize],
    gamma: f64,
) -> Result<LstdqSystem> {
    let k = q.num_features();
    let n = q.basis().action_counts().len();
    let mut sys = LstdqSystem::zeros(k);
    let mut ws = q.workspace();
    let mut sc = Scratch::new(k);
    let rows = BLOCK_ROWS.min(samples.len().max(1));
    let mut u = vec![0.0; rows * k];
    let mut v = vec![0.0; rows * k];
    for (b, block) in samples.chunks(rows).enumerate() {
        let m = block.len();
        u[..m * k].fill(0.0);
        v[..m * k].fill(0.0);
        for (r, s) in block.iter().enumerate() {
            let idx = b * rows + r;
            q.features_into(&mut ws, &s.state, &s.joint_action, &mut sc.phi)?;
            scatter(&mut u[r * k..(r + 1) * k], &sc.phi, 1.0);
            scatter(&mut v[r * k..(r + 1) * k], &sc.phi, 1.0);
            if !s.terminated {
                let a = &actions[idx * n..(idx + 1) * n];
                q.features_into(&mut ws, &s.next_state, a, &mut sc.next)?;
                scatter(&mut v[r * k..(r + 1) * k], &sc.next, -gamma);
            }
            let rw = s.reward();
            for (&i, &x) in sc.phi.indices.iter().zip(&sc.phi.values) {
                sys.b[i] += x * rw;
            }
        }
        linalg::add_transpose_product(&mut sys.a, k, &u[..m * k], &v[..m * k], m, 1.0);
    }
    sys.samples = samples.len();
    Ok(sys)
}

/// The change of A when the next actions of samples `idxs` move from `old` to `new`:
/// −γ Σ φ (φ'_new − φ'_old)ᵀ, dense.
fn delta_dense(
    q: &LinearQFunction,
    samples: &[Sample<Vec<usize>>],
    idxs: &[usize],
    old: &[usize],
    new: &[usize],
    gamma: f64,
) -> Result<Vec<f64>> {
    let k = q.num_features();
    let n = q.basis().action_counts().len();
    let mut delta = vec![0.0; k * k];
    let mut ws = q.workspace();
    let mut sc = Scratch::new(k);
    let rows = BLOCK_ROWS.min(idxs.len().max(1));
    let mut u = vec![0.0; rows * k];
    let mut v = vec![0.0; rows * k];
    for block in idxs.chunks(rows) {
        let m = block.len();
        u[..m * k].fill(0.0);
        v[..m * k].fill(0.0);
        for (r, &i) in block.iter().enumerate() {
            let s = &samples[i];
            q.features_into(&mut ws, &s.state, &s.joint_action, &mut sc.phi)?;
            q.features_into(
                &mut ws,
                &s.next_state,
                &new[i * n..(i + 1) * n],
                &mut sc.next,
            )?;
            q.features_into(
                &mut ws,
                &s.next_state,
                &old[i * n..(i + 1) * n],
                &mut sc.old,
            )?;
            scatter(&mut u[r * k..(r + 1) * k], &sc.phi, 1.0);
            scatter(&mut v[r * k..(r + 1) * k], &sc.next, 1.0);
            scatter(&mut v[r * k..(r + 1) * k], &sc.old, -1.0);
        }
        linalg::add_transpose_product(&mut delta, k, &u[..m * k], &v[..m * k], m, -gamma);
    }
    Ok(delta)
}

/// Greedy next joint actions for every sample (flattened, `num_agents` per sample), computed
/// in parallel over shards; `None` entries (terminal samples) are left as zeros.
fn greedy_actions(
    q: &LinearQFunction,
    samples: &[Sample<Vec<usize>>],
    ranges: &[std::ops::Range<usize>],
    out: &mut [usize],
) -> Result<()> {
    let n = q.basis().action_counts().len();
    let mut parts: Vec<&mut [usize]> = Vec::with_capacity(ranges.len());
    let mut rest = out;
    for r in ranges {
        let (head, tail) = rest.split_at_mut(r.len() * n);
        parts.push(head);
        rest = tail;
    }
    parts
        .into_par_iter()
        .zip(ranges.par_iter())
        .map(|(part, r)| -> Result<()> {
            let mut ws = q.workspace();
            for (s, dst) in samples[r.clone()]
                .iter()
                .zip(part.chunks_exact_mut(n.max(1)))
            {
                if !s.terminated {
                    q.greedy(&mut ws, &s.next_state)?;
                    dst.copy_from_slice(ws.action());
                }
            }
            Ok(())
        })
        .collect::<Vec<_>>()
        .into_iter()
        .collect()
}

/// Runs multiagent LSPI on `corpus`, starting from `q`'s weights, and leaves the last weights
/// in `q`.
///
/// # Arguments
/// * `q` — the Q-function structure (basis and coordination graph) and the initial weights.
/// * `corpus` — samples (x, a, r, x'); r is the sum of the per-agent rewards.
///
/// # Returns
/// The weights and diagnostics of every iteration, and why it stopped.
///
/// # Errors
/// [`Error::InvalidParameter`] for a bad config or an empty corpus, [`Error::InvalidAssignment`]
/// for samples that do not fit `q`, [`Error::Singular`] when A cannot be solved (add a ridge).
///
/// # Complexity
/// Per iteration: one max pass per sample plus, for the samples whose greedy action changed,
/// O(nnz(φ) · (nnz(φ') + nnz(φ'_old))); the first iteration accumulates every sample. The solve
/// is O(k³) for k features.
pub fn lspi(
    q: &mut LinearQFunction,
    corpus: &SampleCorpus<Vec<usize>>,
    config: &LspiConfig,
) -> Result<LspiReport> {
    config.validate()?;
    let samples = corpus.samples();
    if samples.is_empty() {
        return Err(Error::InvalidParameter {
            name: "corpus".into(),
            value: "0 samples".into(),
            reason: "LSPI needs at least one sample".into(),
        });
    }
    let k = q.num_features();
    let n = q.basis().action_counts().len();
    let shards = config.shards.min(samples.len());
    let ranges: Vec<std::ops::Range<usize>> = (0..shards)
        .map(|s| s * samples.len() / shards..(s + 1) * samples.len() / shards)
        .collect();
    let gamma = config.discount;

    // M = Σ φ φᵀ − γ Σ φ φ'ᵀ for the first policy, b = Σ φ r: a full pass.
    let mut actions = vec![0usize; samples.len() * n];
    greedy_actions(q, samples, &ranges, &mut actions)?;
    let qref: &LinearQFunction = q;
    let parts: Vec<Result<LstdqSystem>> = ranges
        .par_iter()
        .map(|r| {
            let acts = &actions[r.start * n..r.end * n];
            accumulate_dense(qref, &samples[r.clone()], acts, gamma)
        })
        .collect();
    let mut system = LstdqSystem::zeros(k);
    for p in parts {
        system.add(&p?)?;
    }

    let mut report = LspiReport {
        iterations: Vec::new(),
        stop: LspiStop::MaxIterations,
    };
    let mut changes = samples.iter().filter(|s| !s.terminated).count();
    let mut new_actions = vec![0usize; samples.len() * n];
    for it in 0..config.max_iterations {
        if it > 0 {
            // Update C only where the greedy next action changed.
            greedy_actions(q, samples, &ranges, &mut new_actions)?;
            let changed: Vec<usize> = (0..samples.len())
                .filter(|&i| {
                    !samples[i].terminated
                        && new_actions[i * n..(i + 1) * n] != actions[i * n..(i + 1) * n]
                })
                .collect();
            changes = changed.len();
            if changes == 0 {
                report.stop = LspiStop::PolicyStable;
                break;
            }
            let chunk = changed.len().div_ceil(shards);
            let qref: &LinearQFunction = q;
            let deltas: Vec<Result<Vec<f64>>> = changed
                .par_chunks(chunk.max(1))
                .map(|idxs| delta_dense(qref, samples, idxs, &actions, &new_actions, gamma))
                .collect();
            for d in deltas {
                let d = d?;
                system.a.iter_mut().zip(&d).for_each(|(x, y)| *x += y);
            }
            std::mem::swap(&mut actions, &mut new_actions);
        }
        let mean_diag = (0..k).map(|i| system.a[i * k + i].abs()).sum::<f64>() / k.max(1) as f64;
        let sol = linalg::solve(&system.a, &system.b, config.ridge * mean_diag)?;
        let change = sol
            .x
            .iter()
            .zip(q.weights())
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        let norm = sol.x.iter().map(|v| v * v).sum::<f64>().sqrt();
        q.set_weights(&sol.x)?;
        report.iterations.push(LspiIteration {
            weights: sol.x,
            weight_change: change,
            greedy_changes: changes,
            residual: sol.relative_residual,
            condition_estimate: sol.condition_estimate,
        });
        if change <= config.weight_tolerance * norm.max(1.0) {
            report.stop = LspiStop::WeightsConverged;
            break;
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_is_validated() {
        assert!(LspiConfig::default().validate().is_ok());
        for bad in [
            LspiConfig {
                discount: 1.0,
                ..Default::default()
            },
            LspiConfig {
                max_iterations: 0,
                ..Default::default()
            },
            LspiConfig {
                ridge: -1.0,
                ..Default::default()
            },
            LspiConfig {
                shards: 0,
                ..Default::default()
            },
        ] {
            assert!(bad.validate().is_err());
        }
    }
}
