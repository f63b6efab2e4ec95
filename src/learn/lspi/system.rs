//! The LSTDQ system and its dense accumulation, shared by [`lspi`]'s dense solver and the
//! public building blocks.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::MAX_LSTDQ_FEATURES;
#[allow(unused_imports)]
use super::{LspiConfig, LspiStopRule, lspi};
use crate::error::{Error, Result};
use crate::linalg;
use crate::mdp::Sample;
use crate::qfunction::{LinearQFunction, SparseFeatures};

/// The ridge λ added to A's diagonal before an LSTDQ solve: (A + λI) w = b.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Ridge {
    /// λ = r · (1/k) Σ_i |A_ii|, scale-free: the convention of [`lspi`], whose
    /// [`LspiConfig::ridge`] is this r. `Relative(0.0)` disables the ridge.
    Relative(f64),
    /// λ as given.
    Absolute(f64),
}

impl Default for Ridge {
    /// `Relative(0.01)`, the default of [`LspiConfig::ridge`].
    fn default() -> Self {
        Ridge::Relative(1e-2)
    }
}

/// A solved LSTDQ system, from [`LstdqSystem::solve`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LstdqSolution {
    /// w with (A + λI) w ≈ b.
    pub weights: Vec<f64>,
    /// The absolute ridge λ that was added to the diagonal.
    pub ridge: f64,
    /// ‖(A + λI) w − b‖₂ / ‖b‖₂.
    pub residual: f64,
    /// max/min |pivot| of the LU factor of A + λI: a cheap indicator of the condition number
    /// (above 1e12 the system is ill-conditioned; ∞ for a zero pivot).
    pub condition_estimate: f64,
}

/// The LSTDQ system A w = b accumulated over a set of samples for one policy.
#[derive(Clone, Debug, PartialEq)]
pub struct LstdqSystem {
    pub(super) k: usize,
    pub(super) a: Vec<f64>,
    pub(super) b: Vec<f64>,
    pub(super) samples: usize,
}

/// Refuses a dense LSTDQ system over more than [`MAX_LSTDQ_FEATURES`] features.
pub(super) fn check_dense_features(k: usize) -> Result<()> {
    if k > MAX_LSTDQ_FEATURES {
        return Err(Error::ResourceLimit {
            what: "LSTDQ system (features)".into(),
            needed: k as u128,
            cap: MAX_LSTDQ_FEATURES as u128,
        });
    }
    Ok(())
}

impl LstdqSystem {
    /// An empty system over `k` features.
    ///
    /// # Errors
    /// [`Error::ResourceLimit`] when `k` is above [`MAX_LSTDQ_FEATURES`] (A is dense k × k).
    pub fn zeros(k: usize) -> Result<Self> {
        check_dense_features(k)?;
        Ok(LstdqSystem {
            k,
            a: vec![0.0; k * k],
            b: vec![0.0; k],
            samples: 0,
        })
    }

    /// Accumulates A and b over `samples` for the greedy policy of `q`'s weights: for each
    /// sample (x, a, r, x'), A += φ(x,a) (φ(x,a) − γ φ(x', π(x')))ᵀ and b += φ(x,a) r, with
    /// π(x') the greedy joint action of `q` by the max pass and φ(x', ·) dropped for a terminal
    /// x'.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for a sample whose state or action does not fit `q`; [`Error::ResourceLimit`] for
    /// more than [`MAX_LSTDQ_FEATURES`] features.
    ///
    /// # Complexity
    /// One max pass per sample plus O(n · k²) for the dense block products.
    pub fn accumulate<S: crate::basis::QState + Sync>(
        q: &LinearQFunction,
        samples: &[Sample<S>],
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
        Ok(accumulate_dense(q, samples, &actions, discount, false)?.system())
    }

    /// Adds another system over the same features (LSTDQ is additive over samples).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when the feature counts differ.
    pub fn add(&mut self, other: &LstdqSystem) -> Result<()> {
        if other.k != self.k {
            return Err(Error::ShapeMismatch {
                what: "LSTDQ system features".into(),
                expected: self.k.to_string(),
                got: other.k.to_string(),
            });
        }
        self.a.iter_mut().zip(&other.a).for_each(|(x, y)| *x += y);
        self.b.iter_mut().zip(&other.b).for_each(|(x, y)| *x += y);
        self.samples += other.samples;
        Ok(())
    }

    /// b += `scale` · `v` (same length as b).
    pub(super) fn shift_rhs(&mut self, v: &[f64], scale: f64) {
        self.b.iter_mut().zip(v).for_each(|(b, x)| *b += scale * x);
    }

    /// Number of features k.
    pub fn num_features(&self) -> usize {
        self.k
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

    /// The absolute ridge λ that `ridge` means for this system: r · (1/k) Σ_i |A_ii| for
    /// [`Ridge::Relative`]`(r)`, λ itself for [`Ridge::Absolute`]`(λ)`.
    pub fn ridge_lambda(&self, ridge: Ridge) -> f64 {
        match ridge {
            Ridge::Relative(r) => {
                let k = self.k;
                let mean_diag =
                    (0..k).map(|i| self.a[i * k + i].abs()).sum::<f64>() / k.max(1) as f64;
                r * mean_diag
            }
            Ridge::Absolute(l) => l,
        }
    }

    /// Solves (A + λI) w = b, the LSTDQ weights of the policy the system was accumulated for.
    ///
    /// `ridge` fixes λ: [`Ridge::Relative`]`(r)` is [`lspi`]'s convention (λ = r times the mean
    /// |A_ii|, with r = [`LspiConfig::ridge`], 0.01 by default); [`Ridge::Absolute`] gives λ
    /// directly. A ridge is needed whenever some feature is never active in the samples, or the
    /// basis is linearly dependent on the visited (x, a): A is then singular.
    ///
    /// # Returns
    /// The weights, the λ used, the relative residual and a condition estimate.
    ///
    /// # Errors
    /// - [`Error::InvalidConfig`] (field `Ridge::Relative` or `Ridge::Absolute`) for a
    ///   negative or non-finite ridge.
    /// - [`Error::EmptyCorpus`] for a system that has accumulated no sample.
    /// - [`Error::Diverged`] when A or b holds a non-finite entry (a non-finite reward,
    ///   feature or discount in the data).
    /// - [`Error::Singular`] when A + λI cannot be solved (the weights come out non-finite):
    ///   add a ridge or remove linearly dependent features.
    ///
    /// # Complexity
    /// O(k³) (dense LU).
    ///
    /// # Examples
    /// An LSPI loop written by hand on a 4-state chain walk (one agent, L/R succeed w.p. 0.9,
    /// reward 1 in the end states), with the classic stop rule; [`lspi`] with
    /// [`LspiStopRule::Classic`] finds the same policy.
    /// ```
    /// use coordinated_rl::basis::Basis;
    /// use coordinated_rl::elimination::PlanOptions;
    /// use coordinated_rl::learn::lspi::{lspi, LspiConfig, LspiStopRule, LstdqSystem, Ridge};
    /// use coordinated_rl::mdp::{collect_samples, FactoredMdpBuilder, UniformRandomPolicy};
    /// use coordinated_rl::qfunction::LinearQFunction;
    /// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
    ///
    /// let (n, gamma) = (4, 0.9);
    /// let mut b = FactoredMdpBuilder::new(gamma);
    /// let x = b.add_state_var("position", n);
    /// let me = b.add_agent("walker", 2);
    /// b.set_transition_fn(x, vec![x], vec![me], |s, a, row| {
    ///     let (left, right) = (s[0].saturating_sub(1), (s[0] + 1).min(n - 1));
    ///     let (go, slip) = if a[0] == 0 { (left, right) } else { (right, left) };
    ///     row[go] += 0.9;
    ///     row[slip] += 0.1;
    /// })?;
    /// let reward: Vec<f64> = (0..n).map(|s| f64::from(s == 0 || s == n - 1)).collect();
    /// b.add_reward(me, vec![x], vec![], reward);
    /// let mdp = b.build()?;
    ///
    /// let pi = UniformRandomPolicy::new(vec![2])?;
    /// let corpus = collect_samples(&mdp, &pi, 10, 50, &mut Xoshiro256PlusPlus::seed_from_u64(1))?;
    /// let mut basis = Basis::for_mdp(&mdp);
    /// basis.add_indicator("table", me, vec![x], vec![me])?;
    /// let q0 = LinearQFunction::new(basis, &PlanOptions::default())?;
    ///
    /// // LSPI from public pieces: evaluate the greedy policy of q, install the new weights.
    /// let mut q = q0.clone();
    /// for _ in 0..20 {
    ///     let system = LstdqSystem::accumulate(&q, corpus.samples(), gamma)?;
    ///     let solution = system.solve(Ridge::Relative(1e-2))?;
    ///     let change = solution.weights.iter().zip(q.weights())
    ///         .map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
    ///     q.set_weights(&solution.weights)?;
    ///     if change <= 1e-6 {
    ///         break;
    ///     }
    /// }
    ///
    /// let mut q_lspi = q0.clone();
    /// let config = LspiConfig::default().with_discount(gamma).with_stop_rule(LspiStopRule::Classic);
    /// lspi(&mut q_lspi, &corpus, &config)?;
    /// let (mut ws, mut ws_lspi) = (q.workspace(), q_lspi.workspace());
    /// for s in 0..n {
    ///     q.greedy(&mut ws, &[s])?;
    ///     q_lspi.greedy(&mut ws_lspi, &[s])?;
    ///     assert_eq!(ws.action(), ws_lspi.action());
    ///     assert_eq!(ws.action()[0], usize::from(s >= n / 2)); // left half L, right half R
    /// }
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn solve(&self, ridge: Ridge) -> Result<LstdqSolution> {
        self.solve_in(
            "LSTDQ",
            || format!("a solve over {} samples", self.samples),
            ridge,
        )
    }

    /// [`solve`](Self::solve), naming `learner` and `at` in a [`Error::Diverged`].
    pub(super) fn solve_in(
        &self,
        learner: &'static str,
        at: impl Fn() -> String,
        ridge: Ridge,
    ) -> Result<LstdqSolution> {
        let (field, r) = match ridge {
            Ridge::Relative(r) => ("Ridge::Relative", r),
            Ridge::Absolute(l) => ("Ridge::Absolute", l),
        };
        if !r.is_finite() || r < 0.0 {
            return Err(Error::InvalidConfig {
                field: field.into(),
                value: r.to_string(),
                reason: "must be finite and >= 0".into(),
            });
        }
        if self.samples == 0 {
            return Err(Error::EmptyCorpus {
                what: "an LSTDQ solve",
            });
        }
        let k = self.k;
        if let Some(i) = self.b.iter().position(|v| !v.is_finite()) {
            return Err(Error::Diverged {
                learner,
                at: at(),
                quantity: format!("b[{i}]"),
                value: self.b[i],
            });
        }
        if let Some(e) = self.a.iter().position(|v| !v.is_finite()) {
            return Err(Error::Diverged {
                learner,
                at: at(),
                quantity: format!("A[{}, {}]", e / k, e % k),
                value: self.a[e],
            });
        }
        let lambda = self.ridge_lambda(ridge);
        if !lambda.is_finite() {
            return Err(Error::Diverged {
                learner,
                at: at(),
                quantity: "ridge λ (relative ridge times the mean |A_ii|)".into(),
                value: lambda,
            });
        }
        let sol = linalg::solve(&self.a, &self.b, lambda)?;
        Ok(LstdqSolution {
            weights: sol.x,
            ridge: lambda,
            residual: sol.relative_residual,
            condition_estimate: sol.condition_estimate,
        })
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

/// Per-fold sums of the dense solver over a set of samples, for the greedy (or given) next
/// actions: A = Σ φ (φ − γ φ')ᵀ and b = Σ φ r; the sums the cross-validation of the ridge
/// needs, D = Σ v vᵀ and e = Σ v r with v = φ − γ φ' (only when `with_d`), and c = Σ r²; and
/// the feature sums s = Σ φ and s' = Σ φ' (non-terminal samples) of the range check and the
/// value estimates.
#[derive(Clone, Debug)]
pub(super) struct FoldStats {
    pub(super) k: usize,
    pub(super) a: Vec<f64>,
    pub(super) b: Vec<f64>,
    /// Empty unless the fold was accumulated `with_d`.
    pub(super) d: Vec<f64>,
    pub(super) e: Vec<f64>,
    pub(super) c: f64,
    pub(super) s: Vec<f64>,
    pub(super) s_next: Vec<f64>,
    pub(super) samples: usize,
    pub(super) live: usize,
}

impl FoldStats {
    fn zeros(k: usize, with_d: bool) -> Result<Self> {
        check_dense_features(k)?;
        Ok(FoldStats {
            k,
            a: vec![0.0; k * k],
            b: vec![0.0; k],
            d: if with_d { vec![0.0; k * k] } else { Vec::new() },
            e: vec![0.0; k],
            c: 0.0,
            s: vec![0.0; k],
            s_next: vec![0.0; k],
            samples: 0,
            live: 0,
        })
    }

    /// Adds `other` (same features) in place.
    pub(super) fn add(&mut self, other: &FoldStats) {
        let add = |x: &mut Vec<f64>, y: &Vec<f64>| {
            if x.len() == y.len() {
                x.iter_mut().zip(y).for_each(|(a, b)| *a += b);
            }
        };
        add(&mut self.a, &other.a);
        add(&mut self.b, &other.b);
        add(&mut self.d, &other.d);
        add(&mut self.e, &other.e);
        add(&mut self.s, &other.s);
        add(&mut self.s_next, &other.s_next);
        self.c += other.c;
        self.samples += other.samples;
        self.live += other.live;
    }

    /// A and b as an [`LstdqSystem`].
    pub(super) fn system(self) -> LstdqSystem {
        LstdqSystem {
            k: self.k,
            a: self.a,
            b: self.b,
            samples: self.samples,
        }
    }
}

/// The sums of [`FoldStats`] over `samples`, with φ' at the next actions `actions`
/// (flattened, one joint action per sample): dense blocks of rows multiplied by faer's GEMM.
pub(super) fn accumulate_dense<S: crate::basis::QState + Sync>(
    q: &LinearQFunction,
    samples: &[Sample<S>],
    actions: &[usize],
    gamma: f64,
    with_d: bool,
) -> Result<FoldStats> {
    let k = q.num_features();
    let n = q.basis().action_counts().len();
    let mut st = FoldStats::zeros(k, with_d)?;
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
            scatter(&mut st.s, &sc.phi, 1.0);
            let rw = s.reward();
            if !s.terminated {
                let a = &actions[idx * n..(idx + 1) * n];
                q.features_into(&mut ws, &s.next_state, a, &mut sc.next)?;
                scatter(&mut v[r * k..(r + 1) * k], &sc.next, -gamma);
                scatter(&mut st.s_next, &sc.next, 1.0);
                scatter(&mut st.e, &sc.next, -gamma * rw);
                st.live += 1;
            }
            for (&i, &x) in sc.phi.indices.iter().zip(&sc.phi.values) {
                st.b[i] += x * rw;
                st.e[i] += x * rw;
            }
            st.c += rw * rw;
        }
        linalg::add_transpose_product(&mut st.a, k, &u[..m * k], &v[..m * k], m, 1.0);
        if with_d {
            linalg::add_transpose_product(&mut st.d, k, &v[..m * k], &v[..m * k], m, 1.0);
        }
    }
    st.samples = samples.len();
    Ok(st)
}

/// The change of a fold's sums when the next actions of samples `idxs` move from `old` to
/// `new`: A by −γ Σ φ (φ'_new − φ'_old)ᵀ, and (with `with_d`) D by Σ v_new v_newᵀ − v_old
/// v_oldᵀ, e by −γ Σ (φ'_new − φ'_old) r and s' by Σ (φ'_new − φ'_old); added into `st`.
pub(super) fn delta_dense<S: crate::basis::QState + Sync>(
    q: &LinearQFunction,
    samples: &[Sample<S>],
    idxs: &[usize],
    old: &[usize],
    new: &[usize],
    gamma: f64,
    st: &mut FoldStats,
) -> Result<()> {
    let k = q.num_features();
    let n = q.basis().action_counts().len();
    let with_d = !st.d.is_empty();
    let mut ws = q.workspace();
    let mut sc = Scratch::new(k);
    let rows = BLOCK_ROWS.min(idxs.len().max(1));
    let mut u = vec![0.0; rows * k];
    let mut v = vec![0.0; rows * k];
    let (mut vn, mut vo) = if with_d {
        (vec![0.0; rows * k], vec![0.0; rows * k])
    } else {
        (Vec::new(), Vec::new())
    };
    for block in idxs.chunks(rows) {
        let m = block.len();
        u[..m * k].fill(0.0);
        v[..m * k].fill(0.0);
        if with_d {
            vn[..m * k].fill(0.0);
            vo[..m * k].fill(0.0);
        }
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
            let row = r * k..(r + 1) * k;
            scatter(&mut u[row.clone()], &sc.phi, 1.0);
            scatter(&mut v[row.clone()], &sc.next, 1.0);
            scatter(&mut v[row.clone()], &sc.old, -1.0);
            scatter(&mut st.s_next, &sc.next, 1.0);
            scatter(&mut st.s_next, &sc.old, -1.0);
            let rw = s.reward();
            scatter(&mut st.e, &sc.next, -gamma * rw);
            scatter(&mut st.e, &sc.old, gamma * rw);
            if with_d {
                scatter(&mut vn[row.clone()], &sc.phi, 1.0);
                scatter(&mut vn[row.clone()], &sc.next, -gamma);
                scatter(&mut vo[row.clone()], &sc.phi, 1.0);
                scatter(&mut vo[row], &sc.old, -gamma);
            }
        }
        linalg::add_transpose_product(&mut st.a, k, &u[..m * k], &v[..m * k], m, -gamma);
        if with_d {
            linalg::add_transpose_product(&mut st.d, k, &vn[..m * k], &vn[..m * k], m, 1.0);
            linalg::add_transpose_product(&mut st.d, k, &vo[..m * k], &vo[..m * k], m, -1.0);
        }
    }
    Ok(())
}

/// Greedy next joint actions for every sample (flattened, `num_agents` per sample), computed
/// in parallel over shards; `None` entries (terminal samples) are left as zeros.
pub(super) fn greedy_actions<S: crate::basis::QState + Sync>(
    q: &LinearQFunction,
    samples: &[Sample<S>],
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
