//! Multiagent LSPI (Guestrin, Lagoudakis & Parr 2002, Section 5): least-squares policy iteration
//! over a stored sample corpus, with the greedy joint action π(x') chosen by the coordination
//! graph's max pass.
//!
//! Each iteration is LSTDQ for the greedy policy π of the current weights:
//! A = Σ φ(x,a) (φ(x,a) − γ φ(x', π(x')))ᵀ, b = Σ φ(x,a) r, and w ← (A + λI)⁻¹ b.
//!
//! # Building blocks
//! [`lspi`] is the convenient call. The same loop can be written from public pieces:
//! [`LstdqSystem::accumulate`] builds A and b for the greedy policy of a Q-function's weights,
//! [`LstdqSystem::solve`] solves it with a [`Ridge`] (the convention [`lspi`] uses is
//! [`Ridge::Relative`]: λ = r · mean |A_ii|), and [`LinearQFunction::set_weights`] installs the
//! result (see the example of [`LstdqSystem::solve`]).
//!
//! # Stop rules
//! [`LspiConfig::stop_rule`] picks one of two rules ([`LspiStopRule`]): the default stops as
//! soon as no greedy action on the corpus changed (the next iteration would repeat this one) or
//! the weights moved by a relative ‖Δw‖ ≤ tol · max(1, ‖w‖); the classic rule of Lagoudakis &
//! Parr (2003) runs every iteration, including the one whose policy is unchanged, and stops at
//! an absolute ‖w_k − w_{k−1}‖₂ ≤ tol. When the policy is unchanged A and b are too, so that
//! last classic iteration reproduces the same weights (Δw = 0): the two rules then end with the
//! same weights and the classic one reports one more iteration.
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
//!
//! That dense path costs O(samples · k²) time and O(shards · k²) memory. From
//! [`KRYLOV_MIN_FEATURES`] features [`lspi`] switches to the matrix-free solver
//! ([`LspiSolver`]): the corpus becomes a feature tape ([`LspiCorpus`]: one entry index per
//! *slot* — the blocks of one or two neighbouring owners merged over their scopes — and sample,
//! for φ and for φ'), each product A·v costs O(samples · slots), and GMRES warm-started from
//! the previous weights solves each system without forming A. The greedy pass conditions no
//! block: it projects the weights onto each owner's table once per iteration and, per next
//! state, copies one slice of it into each factor, then runs the batched max pass. Early
//! systems, while the policy still moves, are solved loosely ([`LspiConfig::krylov_forcing`]),
//! the last ones to [`LspiConfig::krylov_tolerance`]. For corpora too large to hold as vectors,
//! [`LspiCorpus::collect`] streams samples straight into the tape and [`lspi_corpus`] runs
//! LSPI on it.

mod corpus;
mod iterative;
mod krylov;
mod tape;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::linalg;
use crate::mdp::{Sample, SampleCorpus};
use crate::memory::{MemoryCap, MemoryEstimate};
use crate::qfunction::{LinearQFunction, SparseFeatures};

pub use corpus::LspiCorpus;
pub use iterative::lspi_corpus;

/// Most features an LSTDQ system may have: A is a dense k × k matrix of `f64`, and at this cap
/// one copy takes 2 GiB (LSPI holds a few: the system, and per shard a partial sum).
pub const MAX_LSTDQ_FEATURES: usize = 1 << 14;

/// When [`lspi`] stops (besides [`LspiConfig::max_iterations`]).
///
/// Both rules use [`LspiConfig::weight_tolerance`] as their tolerance `tol`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum LspiStopRule {
    /// The default, and the only rule before it became an option: before running an
    /// iteration, stop with [`LspiStop::PolicyStable`] when no greedy next action on the
    /// corpus changed (that iteration would solve the same system again); after an
    /// iteration, stop with [`LspiStop::WeightsConverged`] when the relative change
    /// ‖w_k − w_{k−1}‖₂ ≤ tol · max(1, ‖w_k‖₂).
    #[default]
    StableOrRelative,
    /// The loop of Lagoudakis & Parr (2003): run every iteration, including the one
    /// whose greedy policy is unchanged, and stop with [`LspiStop::WeightsConverged`] when the
    /// absolute change ‖w_k − w_{k−1}‖₂ ≤ tol. An iteration with an unchanged policy solves
    /// the same system, so its Δw is 0 and this rule stops there.
    Classic,
}

impl LspiStopRule {
    /// Whether a weight change `change` (‖w_k − w_{k−1}‖₂), with ‖w_k‖₂ = `norm`, stops the
    /// run under this rule with tolerance `tol`.
    pub fn converged(self, change: f64, norm: f64, tol: f64) -> bool {
        match self {
            LspiStopRule::StableOrRelative => change <= tol * norm.max(1.0),
            LspiStopRule::Classic => change <= tol,
        }
    }
}

/// LSPI settings.
///
/// Defaults: γ = 0.95, at most 20 iterations, tolerance 1e-6 under
/// [`LspiStopRule::StableOrRelative`] (stop when ‖Δw‖ ≤ 1e-6 · max(1, ‖w‖) or when no greedy
/// action on the corpus changed), ridge 0.01 ([`Ridge::Relative`]: relative to the mean
/// |A_ii|), 8 shards.
///
/// The ridge default comes from a sweep on SysAdmin star n = 3 with the spec's sample protocol
/// (10 sample sets, exact evaluation of the greedy policy, fraction of V* per agent; single /
/// pair basis): 1e-6 → 0.965 / 0.803, 1e-4 → 0.934 / 0.917, 1e-3 → 0.990 / 0.981,
/// 1e-2 → 0.991 / 0.991, 1e-1 → 0.982 / 0.982. With 1 800 samples many (x, a) features are
/// rarely or never active, and the ridge keeps their weights from absorbing noise; with 30
/// times more data every setting reaches V*.
///
/// The default stop rule is the one every earlier result was computed with; the
/// [`Classic`](LspiStopRule::Classic) rule ends with the same weights whenever the default
/// one stops with [`LspiStop::PolicyStable`], one iteration later. A config serialised before
/// `stop_rule` existed loads with the default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LspiConfig {
    /// Discount γ in [0, 1).
    pub discount: f64,
    /// Most policy-iteration steps (LSTDQ solves), at least 1.
    pub max_iterations: usize,
    /// Weight-change tolerance, ≥ 0: relative under [`LspiStopRule::StableOrRelative`],
    /// absolute under [`LspiStopRule::Classic`].
    pub weight_tolerance: f64,
    /// Ridge r ≥ 0: λ = r · (1/k) Σ_i |A_ii| is added to A's diagonal ([`Ridge::Relative`];
    /// 0 disables it).
    pub ridge: f64,
    /// Number of corpus shards accumulated in parallel (fixes the summation order), at least 1.
    pub shards: usize,
    /// When to stop.
    pub stop_rule: LspiStopRule,
    /// How each LSTDQ system is solved (default [`LspiSolver::Auto`]).
    pub solver: LspiSolver,
    /// Relative residual ‖(A + λI) w − b‖ / ‖b‖ at which a Krylov solve stops, in (0, 1)
    /// (default 1e-8).
    pub krylov_tolerance: f64,
    /// Krylov vectors kept before GMRES restarts, at least 1 (default 200; restarting
    /// earlier doubled the products on SysAdmin rings).
    pub krylov_restart: usize,
    /// Most matrix–vector products per Krylov solve, at least 1 (default 2 000). A solve that
    /// stops here above its tolerance is reported in [`LspiIteration::solve_converged`].
    pub krylov_max_iterations: usize,
    /// Cap on the predicted bytes of the dense systems or of the feature tape.
    pub memory_cap: MemoryCap,
    /// Inexact early solves of the Krylov solver, in [0, 1) (default 1e-5; 0 solves every
    /// system to [`krylov_tolerance`](Self::krylov_tolerance)). With f > 0, an iteration whose greedy
    /// pass changed a fraction c of the corpus's next actions is solved only to a relative
    /// residual max(`krylov_tolerance`, f · c): while the policy still moves, its evaluation
    /// need not be exact (inexact policy iteration); each loose tolerance is also at most a
    /// quarter of the previous iteration's, so after a few iterations every solve is exact
    /// (on SysAdmin rings after at most 6), and the last iteration
    /// [`max_iterations`](Self::max_iterations) allows is always solved exactly. The run never
    /// stops on a loose solve:
    /// when the policy is stable, or the weights converged, after a loose solve, the same
    /// system is solved again to `krylov_tolerance` and iteration goes on, so the final
    /// weights are, as with f = 0, the exact LSTDQ solution for a policy greedy in them on the
    /// corpus. The path of intermediate policies, and so possibly the final policy, can
    /// differ from f = 0. Ignored by the dense solver.
    pub krylov_forcing: f64,
}

/// How [`lspi`] solves each LSTDQ system.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum LspiSolver {
    /// Dense below [`KRYLOV_MIN_FEATURES`] features (and whenever the basis has a custom
    /// block), Krylov above it or when the dense systems would exceed the memory cap.
    #[default]
    Auto,
    /// Dense A accumulated with GEMM and an LU solve: O(samples · k²) then O(k³), k² memory.
    Dense,
    /// Matrix-free GMRES over a feature tape: O(samples · scopes) per product, no k × k matrix.
    Krylov,
}

/// The solver a run used (in [`LspiReport::solver`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum LspiMethod {
    /// [`LspiSolver::Dense`] (every report before the Krylov solver existed).
    #[default]
    Dense,
    /// [`LspiSolver::Krylov`].
    Krylov,
}

/// Features from which [`LspiSolver::Auto`] picks the Krylov solver (measured on SysAdmin
/// rings with the pair basis, see the README's scaling table).
pub const KRYLOV_MIN_FEATURES: usize = 600;

impl Default for LspiConfig {
    fn default() -> Self {
        LspiConfig {
            discount: 0.95,
            max_iterations: 20,
            weight_tolerance: 1e-6,
            ridge: 1e-2,
            shards: 8,
            stop_rule: LspiStopRule::default(),
            solver: LspiSolver::default(),
            krylov_tolerance: 1e-8,
            krylov_restart: 200,
            krylov_max_iterations: 2000,
            memory_cap: MemoryCap::DEFAULT,
            krylov_forcing: 1e-5,
        }
    }
}

/// An [`Error::InvalidConfig`] for field `field` of [`LspiConfig`].
fn bad_field(field: &str, value: impl ToString, reason: &str) -> Error {
    Error::InvalidConfig {
        field: format!("LspiConfig.{field}"),
        value: value.to_string(),
        reason: reason.into(),
    }
}

impl LspiConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad field (`LspiConfig.max_iterations`,
    /// `LspiConfig.shards`, `LspiConfig.weight_tolerance`, `LspiConfig.ridge`,
    /// `LspiConfig.krylov_tolerance`, `LspiConfig.krylov_restart`,
    /// `LspiConfig.krylov_max_iterations`); the discount is
    /// checked by the learners' shared discount check.
    pub fn validate(&self) -> Result<()> {
        super::check_discount("LspiConfig.discount", self.discount)?;
        if self.max_iterations == 0 {
            return Err(bad_field("max_iterations", 0, "must be at least 1"));
        }
        if self.shards == 0 {
            return Err(bad_field("shards", 0, "must be at least 1"));
        }
        if self.weight_tolerance.is_nan() || self.weight_tolerance < 0.0 {
            return Err(bad_field(
                "weight_tolerance",
                self.weight_tolerance,
                "must be >= 0",
            ));
        }
        if !self.ridge.is_finite() || self.ridge < 0.0 {
            return Err(bad_field("ridge", self.ridge, "must be finite and >= 0"));
        }
        if !(self.krylov_tolerance > 0.0 && self.krylov_tolerance < 1.0) {
            return Err(bad_field(
                "krylov_tolerance",
                self.krylov_tolerance,
                "must lie in (0, 1)",
            ));
        }
        if !(self.krylov_forcing >= 0.0 && self.krylov_forcing < 1.0) {
            return Err(bad_field(
                "krylov_forcing",
                self.krylov_forcing,
                "must be in [0, 1)",
            ));
        }
        if self.krylov_restart == 0 {
            return Err(bad_field("krylov_restart", 0, "must be at least 1"));
        }
        if self.krylov_max_iterations == 0 {
            return Err(bad_field("krylov_max_iterations", 0, "must be at least 1"));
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
    /// Samples whose greedy next joint action differs from the previous iteration's (all
    /// non-terminal ones in the first iteration).
    pub greedy_changes: usize,
    /// ‖(A + λI) w − b‖ / ‖b‖ of the solve.
    pub residual: f64,
    /// Dense solver: max/min |pivot| of the LU factor; above 1e12 the system is
    /// ill-conditioned. Krylov solver (no factor is formed): max/min |A_ii + λ|.
    pub condition_estimate: f64,
    /// Matrix–vector products of the Krylov solve (0 for a dense solve).
    #[serde(default)]
    pub solver_iterations: usize,
    /// Whether the solve reached its tolerance (a dense solve always does; a Krylov solve
    /// that ran out of [`LspiConfig::krylov_max_iterations`] did not, and its `residual`
    /// says by how much).
    #[serde(default = "yes")]
    pub solve_converged: bool,
    /// The relative residual the Krylov solve aimed at: [`LspiConfig::krylov_tolerance`], or
    /// looser in an early iteration under [`LspiConfig::krylov_forcing`] (0 for a dense
    /// solve).
    #[serde(default)]
    pub solve_tolerance: f64,
}

fn yes() -> bool {
    true
}

/// Why LSPI stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum LspiStop {
    /// The weights changed by less than the tolerance (relative or absolute, as the
    /// [`LspiStopRule`] says).
    WeightsConverged,
    /// No greedy action on the corpus changed: the next iteration would repeat this one (only
    /// under [`LspiStopRule::StableOrRelative`]).
    PolicyStable,
    /// The iteration budget ran out.
    MaxIterations,
}

/// The outcome of [`lspi`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LspiReport {
    /// Every iteration's weights and diagnostics, one entry per iteration run.
    pub iterations: Vec<LspiIteration>,
    /// Which test stopped it.
    pub stop: LspiStop,
    /// The stop rule in force (reports serialised before it existed load with the default).
    #[serde(default)]
    pub stop_rule: LspiStopRule,
    /// The solver that ran ([`LspiSolver::Auto`] resolved).
    #[serde(default)]
    pub solver: LspiMethod,
    /// Krylov solves that stopped above their tolerance (0 for the dense solver).
    #[serde(default)]
    pub unconverged_solves: usize,
}

impl LspiReport {
    /// Number of iterations run (LSTDQ solves): `iterations.len()`.
    pub fn num_iterations(&self) -> usize {
        self.iterations.len()
    }

    /// The final weights (those left in the Q-function), if any iteration ran.
    pub fn final_weights(&self) -> Option<&[f64]> {
        self.iterations.last().map(|it| it.weights.as_slice())
    }
}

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
    k: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    samples: usize,
}

impl LstdqSystem {
    /// An empty system over `k` features.
    ///
    /// # Errors
    /// [`Error::ResourceLimit`] when `k` is above [`MAX_LSTDQ_FEATURES`] (A is dense k × k).
    pub fn zeros(k: usize) -> Result<Self> {
        if k > MAX_LSTDQ_FEATURES {
            return Err(Error::ResourceLimit {
                what: "LSTDQ system (features)".into(),
                needed: k as u128,
                cap: MAX_LSTDQ_FEATURES as u128,
            });
        }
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
    /// [`Error::InvalidAssignment`] for a sample whose state or action does not fit `q`;
    /// [`Error::ResourceLimit`] for more than [`MAX_LSTDQ_FEATURES`] features.
    ///
    /// # Complexity
    /// One max pass per sample plus O(n · k²) for the dense block products.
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
    /// use rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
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
    /// let config = LspiConfig { discount: gamma, stop_rule: LspiStopRule::Classic, ..Default::default() };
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
    fn solve_in(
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
    let mut sys = LstdqSystem::zeros(k)?;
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
/// Each iteration evaluates the greedy policy π of the current weights by LSTDQ, solving
/// (A + λI) w = b with λ as [`Ridge::Relative`]`(config.ridge)`, and stops by
/// [`LspiConfig::stop_rule`] or after [`LspiConfig::max_iterations`] iterations.
/// [`LspiConfig::solver`] picks how (the choice is in [`LspiReport::solver`]):
///
/// - **dense**: A is accumulated once and then updated only for the samples whose greedy next
///   action changed, and solved by LU as [`LstdqSystem::solve`] does;
/// - **Krylov**: the corpus is stored as a feature tape ([`LspiCorpus`]) and each system is
///   solved by GMRES, warm-started from the current weights, with products A·v computed from
///   the tape (never forming A) and a Jacobi preconditioner, as [`lspi_corpus`] does.
///   [`LspiSolver::Auto`] takes it from [`KRYLOV_MIN_FEATURES`] features or when the dense
///   systems would exceed [`LspiConfig::memory_cap`].
///
/// # Arguments
/// * `q` — the Q-function structure (basis and coordination graph) and the initial weights.
/// * `corpus` — samples (x, a, r, x'); r is the sum of the per-agent rewards.
/// * `config` — discount, iteration budget, stop rule and tolerance, ridge, shards.
///
/// # Returns
/// The weights and diagnostics of every iteration run, which test stopped it and under which
/// rule.
///
/// # Errors
/// - [`Error::InvalidConfig`] for a bad config field (the discount: as
///   [`LspiConfig::validate`]).
/// - [`Error::EmptyCorpus`] for an empty corpus.
/// - [`Error::ResourceLimit`] for more than [`MAX_LSTDQ_FEATURES`] features (dense), or when
///   the predicted memory of the chosen solver exceeds [`LspiConfig::memory_cap`].
/// - [`Error::InvalidAssignment`] for samples that do not fit `q`.
/// - [`Error::Diverged`] when the accumulated system holds a non-finite entry (non-finite
///   rewards in the corpus), naming the iteration.
/// - [`Error::Singular`] when A + λI cannot be solved (add a ridge).
///
/// On an error `q` keeps the weights of the last completed iteration.
///
/// # Complexity
/// Per iteration: one max pass per sample. Dense: for the samples whose greedy action changed,
/// O(nnz(φ) · (nnz(φ') + nnz(φ'_old))) (the first iteration accumulates every sample), and an
/// O(k³) solve. Krylov: O(samples · scopes + Σ table entries · features) per product.
pub fn lspi(
    q: &mut LinearQFunction,
    corpus: &SampleCorpus<Vec<usize>>,
    config: &LspiConfig,
) -> Result<LspiReport> {
    config.validate()?;
    if let Some(model) = corpus.discount() {
        crate::mdp::check_discount_matches("LspiConfig.discount", config.discount, model)?;
    }
    if corpus.is_empty() {
        return Err(Error::EmptyCorpus { what: "lspi" });
    }
    let dense_need = dense_estimate(q, corpus.len(), config);
    let tabulated = q.basis().blocks().iter().all(|b| {
        matches!(
            b.kind(),
            crate::basis::BlockKind::Indicator | crate::basis::BlockKind::Tables { .. }
        )
    });
    let method = match config.solver {
        LspiSolver::Dense => LspiMethod::Dense,
        LspiSolver::Krylov => LspiMethod::Krylov,
        _ if !tabulated => LspiMethod::Dense,
        _ if q.num_features() >= KRYLOV_MIN_FEATURES
            || config.memory_cap.check(&dense_need).is_err() =>
        {
            LspiMethod::Krylov
        }
        _ => LspiMethod::Dense,
    };
    match method {
        LspiMethod::Dense => {
            config.memory_cap.check(&dense_need)?;
            lspi_dense(q, corpus, config)
        }
        LspiMethod::Krylov => {
            let mut stored = LspiCorpus::from_corpus(q, corpus, config)?;
            lspi_corpus(q, &mut stored, config)
        }
    }
}

/// Predicted bytes of the dense solver: per shard and for the system a k × k matrix, the LU
/// copy, and two joint actions per sample.
fn dense_estimate(q: &LinearQFunction, samples: usize, config: &LspiConfig) -> MemoryEstimate {
    let k = q.num_features() as u128;
    let n = q.basis().action_counts().len() as u128;
    let mut e = MemoryEstimate::new("LSPI dense LSTDQ systems");
    e.add_u128::<f64>((config.shards.min(samples) as u128 + 3) * k * k);
    e.add_u128::<usize>(2 * samples as u128 * n);
    e
}

/// [`lspi`] with the dense solver.
fn lspi_dense(
    q: &mut LinearQFunction,
    corpus: &SampleCorpus<Vec<usize>>,
    config: &LspiConfig,
) -> Result<LspiReport> {
    let samples = corpus.samples();
    let k = q.num_features();
    let mut system = LstdqSystem::zeros(k)?;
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
    for p in parts {
        system.add(&p?)?;
    }

    let mut report = LspiReport {
        iterations: Vec::new(),
        stop: LspiStop::MaxIterations,
        stop_rule: config.stop_rule,
        solver: LspiMethod::Dense,
        unconverged_solves: 0,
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
            if changes == 0 && config.stop_rule == LspiStopRule::StableOrRelative {
                report.stop = LspiStop::PolicyStable;
                break;
            }
            // Under the classic rule an unchanged policy leaves A as it is and the solve
            // below is repeated on the same system.
            if changes > 0 {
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
        }
        let sol = system.solve_in(
            "LSPI",
            || format!("iteration {}", it + 1),
            Ridge::Relative(config.ridge),
        )?;
        let change = sol
            .weights
            .iter()
            .zip(q.weights())
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        let norm = sol.weights.iter().map(|v| v * v).sum::<f64>().sqrt();
        q.set_weights(&sol.weights)?;
        report.iterations.push(LspiIteration {
            weights: sol.weights,
            weight_change: change,
            greedy_changes: changes,
            residual: sol.residual,
            condition_estimate: sol.condition_estimate,
            solver_iterations: 0,
            solve_converged: true,
            solve_tolerance: 0.0,
        });
        if config
            .stop_rule
            .converged(change, norm, config.weight_tolerance)
        {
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
        for (field, bad) in [
            (
                "LspiConfig.max_iterations",
                LspiConfig {
                    max_iterations: 0,
                    ..Default::default()
                },
            ),
            (
                "LspiConfig.ridge",
                LspiConfig {
                    ridge: -1.0,
                    ..Default::default()
                },
            ),
            (
                "LspiConfig.ridge",
                LspiConfig {
                    ridge: f64::INFINITY,
                    ..Default::default()
                },
            ),
            (
                "LspiConfig.weight_tolerance",
                LspiConfig {
                    weight_tolerance: f64::NAN,
                    ..Default::default()
                },
            ),
            (
                "LspiConfig.shards",
                LspiConfig {
                    shards: 0,
                    ..Default::default()
                },
            ),
        ] {
            match bad.validate() {
                Err(Error::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
        assert!(
            LspiConfig {
                discount: 1.0,
                ..Default::default()
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn a_config_without_stop_rule_loads_with_the_default() {
        let old =
            r#"{"discount":0.9,"max_iterations":7,"weight_tolerance":1e-5,"ridge":0.1,"shards":2}"#;
        let c: LspiConfig = serde_json::from_str(old).unwrap();
        assert_eq!(c.stop_rule, LspiStopRule::StableOrRelative);
        assert_eq!(c.max_iterations, 7);
        let classic = LspiConfig {
            stop_rule: LspiStopRule::Classic,
            ..Default::default()
        };
        let back: LspiConfig =
            serde_json::from_str(&serde_json::to_string(&classic).unwrap()).unwrap();
        assert_eq!(back, classic);
    }

    fn system(a: Vec<f64>, b: Vec<f64>, samples: usize) -> LstdqSystem {
        LstdqSystem {
            k: b.len(),
            a,
            b,
            samples,
        }
    }

    #[test]
    fn solve_applies_the_relative_ridge_and_reports() {
        // mean |A_ii| = (4 + 2) / 2 = 3, so Relative(0.5) is λ = 1.5.
        let s = system(vec![4.0, 1.0, -1.0, -2.0], vec![1.0, 2.0], 3);
        let rel = s.solve(Ridge::Relative(0.5)).unwrap();
        let abs = s.solve(Ridge::Absolute(1.5)).unwrap();
        assert_eq!(rel.ridge, 1.5);
        assert_eq!(rel, abs);
        // Independent 2 × 2 solve of M w = b, M = [[5.5, 1], [-1, -0.5]], by Cramer's rule.
        let (m, b) = ([[5.5, 1.0], [-1.0, -0.5]], [1.0, 2.0]);
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        let w0 = (b[0] * m[1][1] - m[0][1] * b[1]) / det;
        let w1 = (m[0][0] * b[1] - m[1][0] * b[0]) / det;
        assert!((rel.weights[0] - w0).abs() < 1e-12 && (rel.weights[1] - w1).abs() < 1e-12);
        assert!(rel.residual < 1e-14);
    }

    #[test]
    fn solve_errors_are_typed() {
        let s = system(vec![1.0, 1.0, 1.0, 1.0], vec![1.0, 2.0], 2);
        assert!(matches!(
            s.solve(Ridge::Relative(0.0)),
            Err(Error::Singular { .. })
        ));
        assert!(s.solve(Ridge::Relative(1e-6)).is_ok());
        assert!(matches!(
            s.solve(Ridge::Absolute(-1.0)),
            Err(Error::InvalidConfig { ref field, .. }) if field == "Ridge::Absolute"
        ));
        assert!(matches!(
            s.solve(Ridge::Relative(f64::NAN)),
            Err(Error::InvalidConfig { ref field, .. }) if field == "Ridge::Relative"
        ));
        assert!(matches!(
            LstdqSystem::zeros(2).unwrap().solve(Ridge::default()),
            Err(Error::EmptyCorpus { .. })
        ));
        let nan_b = system(vec![1.0, 0.0, 0.0, 1.0], vec![1.0, f64::NAN], 1);
        match nan_b.solve(Ridge::default()) {
            Err(Error::Diverged { quantity, .. }) => assert_eq!(quantity, "b[1]"),
            other => panic!("{other:?}"),
        }
        let inf_a = system(vec![1.0, f64::INFINITY, 0.0, 1.0], vec![1.0, 1.0], 1);
        match inf_a.solve(Ridge::default()) {
            Err(Error::Diverged { quantity, .. }) => assert_eq!(quantity, "A[0, 1]"),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            LstdqSystem::zeros(MAX_LSTDQ_FEATURES + 1),
            Err(Error::ResourceLimit { .. })
        ));
        let mut two = LstdqSystem::zeros(2).unwrap();
        assert!(matches!(
            two.add(&LstdqSystem::zeros(3).unwrap()),
            Err(Error::ShapeMismatch { .. })
        ));
    }
}
