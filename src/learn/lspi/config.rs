//! LSPI's settings.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::memory::MemoryCap;
// For the doc links.
#[allow(unused_imports)]
use super::{LspiSafeguard, LspiStop, Ridge, lspi};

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
/// Defaults: γ the corpus's (or the simulator's), at most 20 iterations, tolerance 1e-6 under
/// [`LspiStopRule::StableOrRelative`] (stop when ‖Δw‖ ≤ 1e-6 · max(1, ‖w‖) or when no greedy
/// action on the corpus changed), a fixed relative ridge 0.01 centred at the mean value
/// ([`RidgeCentre::MeanValue`]), the uniform random policy as the first policy evaluated when
/// the weights start at zero ([`LspiInitialPolicy::Auto`]), the range check, the best iterate
/// on an unsettled end and a patience of 4 iterations on, 8 shards.
///
/// # Why these defaults (the issue "learners that work on every model")
/// - **First policy.** The greedy policy of zero weights is a tie-break ("action 0
///   everywhere"); on a model where that policy's LSTDQ fit is poor the next greedy policy can
///   be the same, and LSPI stopped after one iteration far from the optimum (a ring of relays
///   with chords, `tests/common/models.rs`: q = −4.1 with the single basis, where ridge 0.1
///   worked and every ridge ≤ 0.01 failed). LSPI may start from any policy; the uniform random
///   one is the sampling policy of the spec's protocol, so its evaluation is on-policy, and
///   every ridge then reaches q = 1.0 there.
/// - **Ridge.** The fixed ridge 0.01 comes from a sweep on SysAdmin star n = 3 (single / pair
///   basis, fraction of V*: 1e-6 → 0.965 / 0.803, 1e-4 → 0.934 / 0.917, 1e-3 → 0.990 / 0.981,
///   1e-2 → 0.991 / 0.991, 1e-1 → 0.982 / 0.982). Centred at zero it failed on a chain of pumps
///   (q = 0.29–0.48 at n = 5); centred at the mean value it reaches 1.0 there and keeps
///   SysAdmin where it was (see [`RidgeCentre`]). A ridge chosen by held-out TD error
///   ([`RidgeSelection::CrossValidated`]) was worse on SysAdmin (see there).
///
/// The [`Classic`](LspiStopRule::Classic) stop rule ends with the same weights whenever the
/// default one stops with [`LspiStop::PolicyStable`], one iteration later. A config serialised
/// before a field existed loads with that field's default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
#[non_exhaustive]
pub struct LspiConfig {
    /// Discount γ in [0, 1); `None` (the default) takes the discount the corpus records (the
    /// simulator's, for [`lspi_collected`](super::lspi_collected)). A set value must equal a
    /// recorded one ([`Error::DiscountMismatch`](crate::Error::DiscountMismatch)); a corpus that
    /// records none needs it set.
    pub discount: Option<f64>,
    /// Most policy-iteration steps (LSTDQ solves), at least 1.
    pub max_iterations: usize,
    /// Weight-change tolerance, ≥ 0: relative under [`LspiStopRule::StableOrRelative`],
    /// absolute under [`LspiStopRule::Classic`].
    pub weight_tolerance: f64,
    /// Relative ridge r ≥ 0 (unless cross-validated, [`RidgeSelection`]): λ = r · (1/k) Σ_i
    /// |A_ii| is added to A's diagonal ([`Ridge::Relative`]; 0 disables it), around the centre
    /// of [`ridge_centre`](Self::ridge_centre).
    pub ridge: f64,
    /// How the ridge of each solve is chosen (default [`RidgeSelection::Fixed`]).
    pub ridge_selection: RidgeSelection,
    /// What the ridge shrinks the weights towards (default [`RidgeCentre::MeanValue`]).
    pub ridge_centre: RidgeCentre,
    /// Relative ridges r the cross-validation chooses from (each finite and ≥ 0, at least one;
    /// default [`DEFAULT_RIDGE_GRID`]).
    pub ridge_grid: Vec<f64>,
    /// Folds of the cross-validation, at least 2 (default 4): consecutive runs of shards, so
    /// that the samples of one episode mostly stay in one fold.
    pub ridge_folds: usize,
    /// The first policy evaluated (default [`LspiInitialPolicy::Auto`]).
    pub initial_policy: LspiInitialPolicy,
    /// Seed of the uniform random first policy's next actions (sample i draws its joint action
    /// from the stream `derive_seed(seed, i)`; see [`crate::rng`]).
    pub seed: u64,
    /// After each solve, check the fitted Q-function against the corpus's reward range (see
    /// [`LspiSafeguard::RidgeRaised`]) and raise the ridge while it fails (default true).
    pub range_check: bool,
    /// When the run ends unsettled — the greedy policies cycle, the iteration budget runs
    /// out, a patience stop, a rejected fit — keep the iterate whose greedy policy has the
    /// highest estimated value instead of the last one (see
    /// [`LspiSafeguard::BestIterateKept`]; default true).
    pub keep_best: bool,
    /// Stop ([`LspiStop::NoImprovement`]) after this many iterations in a row whose
    /// evaluated policy is estimated no better than the best so far (0: never; default 4).
    /// Only with the default stop rule ([`LspiStopRule::StableOrRelative`]): the classic rule
    /// runs to convergence or the budget.
    pub patience: usize,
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
    /// stops here above its tolerance is reported in [`LspiIteration::solve_converged`](super::LspiIteration::solve_converged).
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

crate::builder::builder_steps!(LspiConfig {
    with_max_iterations => max_iterations: usize,
    with_weight_tolerance => weight_tolerance: f64,
    with_ridge => ridge: f64,
    with_ridge_selection => ridge_selection: RidgeSelection,
    with_ridge_centre => ridge_centre: RidgeCentre,
    with_ridge_grid => ridge_grid: Vec<f64>,
    with_ridge_folds => ridge_folds: usize,
    with_initial_policy => initial_policy: LspiInitialPolicy,
    with_seed => seed: u64,
    with_range_check => range_check: bool,
    with_keep_best => keep_best: bool,
    with_patience => patience: usize,
    with_shards => shards: usize,
    with_stop_rule => stop_rule: LspiStopRule,
    with_solver => solver: LspiSolver,
    with_krylov_tolerance => krylov_tolerance: f64,
    with_krylov_restart => krylov_restart: usize,
    with_krylov_max_iterations => krylov_max_iterations: usize,
    with_memory_cap => memory_cap: MemoryCap,
    with_krylov_forcing => krylov_forcing: f64,
} optional {
    with_discount => discount: f64,
});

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

/// How [`lspi`] chooses the ridge of each LSTDQ solve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum RidgeSelection {
    /// [`LspiConfig::ridge`] for every solve (the default).
    #[default]
    Fixed,
    /// Per iteration, the ridge of [`LspiConfig::ridge_grid`] with the smallest held-out TD
    /// error over [`LspiConfig::ridge_folds`] folds: for fold f and ridge r, w is the LSTDQ
    /// solution of the other folds, and the error is Σ_{i∈f} (r_i + γ φ(x'_i, π(x'_i))·w −
    /// φ(x_i, a_i)·w)², computed from per-fold sums (no pass over the samples). Dense solver
    /// only.
    ///
    /// Not the default: measured over 10 sample sets of SysAdmin (n = 3, 5; chain, ring, star,
    /// star-and-ring), the held-out TD error prefers ridges of 1e-4 to 1e-6 whose greedy
    /// policies are worse (q as low as 0.83 with the pair basis, against 0.93 at the fixed
    /// 0.01): on noisy rewards the one-step error mostly measures the noise. It fixed a chain
    /// of pumps where a fixed ridge centred at zero failed; the ridge centred at the mean value
    /// ([`RidgeCentre::MeanValue`]) fixes that model with the fixed ridge.
    CrossValidated,
}

/// What the ridge shrinks the weights towards: (A + λI) w = b is solved as
/// (A + λI)(w − w₀) = b − A w₀.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum RidgeCentre {
    /// w₀ = (r̄ / (1 − γ)) e_c: the constant feature c carries the value of a policy earning
    /// the corpus's mean team reward r̄ every step, and the ridge shrinks the rest towards 0.
    /// A basis without a constant feature is centred at zero. Without a ridge the solution is
    /// the same as centred at zero.
    ///
    /// Why: centred at zero, the ridge pulls the large common offset of the values (r̄/(1−γ))
    /// out of the constant, whose diagonal entry A_cc = Σ (1 − γ) is small, and the fit moves
    /// it into correlated features — on a chain of pumps (`tests/common/models.rs`) the
    /// weight of the pumping cost fell from 1 to about 0, and the greedy policy reached
    /// q = 0.29–0.48 at n = 5 (1.0 centred at the mean value).
    #[default]
    MeanValue,
    /// w₀ = 0 (every release before this one).
    Zero,
}

/// The first policy [`lspi`] evaluates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum LspiInitialPolicy {
    /// [`UniformRandom`](Self::UniformRandom) when every weight of the Q-function is zero (its
    /// greedy policy would be a tie-break), [`Greedy`](Self::Greedy) otherwise (a warm start).
    #[default]
    Auto,
    /// Each agent uniformly at random: every sample's next joint action is drawn from its own
    /// stream of [`LspiConfig::seed`].
    UniformRandom,
    /// The greedy policy of the Q-function's initial weights (every earlier release).
    Greedy,
}

/// The relative ridges [`RidgeSelection::CrossValidated`] chooses from by default.
pub const DEFAULT_RIDGE_GRID: [f64; 7] = [1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0];

/// The solver a run used (in [`LspiReport::solver`](super::LspiReport::solver)).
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
            discount: None,
            max_iterations: 20,
            weight_tolerance: 1e-6,
            ridge: 1e-2,
            ridge_selection: RidgeSelection::default(),
            ridge_centre: RidgeCentre::default(),
            ridge_grid: DEFAULT_RIDGE_GRID.to_vec(),
            ridge_folds: 4,
            initial_policy: LspiInitialPolicy::default(),
            seed: 0,
            range_check: true,
            keep_best: true,
            patience: 4,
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
pub(crate) fn bad_field(field: &str, value: impl ToString, reason: &str) -> Error {
    Error::InvalidConfig {
        field: format!("LspiConfig.{field}"),
        value: value.to_string(),
        reason: reason.into(),
    }
}

impl LspiConfig {
    /// This config with its discount resolved against the one the data records (`recorded`:
    /// the corpus's, or the simulator's): the set one when it agrees, else the recorded one.
    ///
    /// # Errors
    /// [`crate::Error::DiscountMismatch`] for a set discount other than the recorded one;
    /// [`crate::Error::InvalidConfig`] when neither is known.
    pub(crate) fn resolved(&self, recorded: Option<f64>) -> crate::Result<LspiConfig> {
        let gamma = match (self.discount, recorded) {
            (Some(g), Some(m)) => crate::mdp::resolve_discount("LspiConfig.discount", Some(g), m)?,
            (Some(g), None) => g,
            (None, Some(m)) => m,
            (None, None) => {
                return Err(crate::Error::InvalidConfig {
                    field: "LspiConfig.discount".into(),
                    value: "None".into(),
                    reason: "the corpus records no discount: set this field".into(),
                });
            }
        };
        Ok(LspiConfig {
            discount: Some(gamma),
            ..self.clone()
        })
    }

    /// The discount of a resolved config ([`resolved`](Self::resolved)); NaN if unresolved.
    pub(crate) fn gamma(&self) -> f64 {
        self.discount.unwrap_or(f64::NAN)
    }

    /// The defaults with every safeguard off: plain LSPI as Lagoudakis & Parr (2003) run it
    /// (and this crate did before the safeguards existed). The first policy is the greedy
    /// one of the current weights ([`LspiInitialPolicy::Greedy`]), the ridge shrinks toward
    /// zero ([`RidgeCentre::Zero`]), no range check, the last iterate is returned, and no
    /// patience stop. For reproducing older results and for tests against a hand-written
    /// loop; the defaults are safer.
    ///
    /// ```
    /// use coordinated_rl::learn::lspi::{LspiConfig, LspiInitialPolicy};
    /// let plain = LspiConfig::without_safeguards();
    /// assert_eq!(plain.initial_policy, LspiInitialPolicy::Greedy);
    /// assert!(!plain.range_check && !plain.keep_best && plain.patience == 0);
    /// ```
    pub fn without_safeguards() -> Self {
        LspiConfig {
            initial_policy: LspiInitialPolicy::Greedy,
            ridge_centre: RidgeCentre::Zero,
            range_check: false,
            keep_best: false,
            patience: 0,
            ..LspiConfig::default()
        }
    }

    /// The solver [`lspi`] uses for `q` on a corpus of `samples` samples under this config
    /// (and [`lspi_collected`](super::lspi_collected) stores samples for):
    /// [`LspiSolver::Dense`] and [`LspiSolver::Krylov`] as named; [`LspiSolver::Auto`] the
    /// dense solver for a basis with a custom or real block (the feature tape stores tabulated
    /// blocks only), else the matrix-free one from [`KRYLOV_MIN_FEATURES`] features or when
    /// the dense systems would exceed [`memory_cap`](Self::memory_cap), else the dense one.
    ///
    /// ```
    /// use coordinated_rl::basis::{BasisKind, local_basis};
    /// use coordinated_rl::elimination::PlanOptions;
    /// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
    /// use coordinated_rl::learn::lspi::{LspiConfig, LspiMethod, LspiSolver};
    /// use coordinated_rl::qfunction::LinearQFunction;
    /// let mdp = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default())?.to_factored_mdp()?;
    /// let q = LinearQFunction::new(local_basis(&mdp, BasisKind::Pair)?, &PlanOptions::default())?;
    /// assert_eq!(LspiConfig::default().method_for(&q, 2_400), LspiMethod::Dense);
    /// let krylov = LspiConfig::default().with_solver(LspiSolver::Krylov);
    /// assert_eq!(krylov.method_for(&q, 2_400), LspiMethod::Krylov);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn method_for(&self, q: &crate::qfunction::LinearQFunction, samples: usize) -> LspiMethod {
        let tabulated = q.basis().blocks().iter().all(|b| {
            matches!(
                b.kind(),
                crate::basis::BlockKind::Indicator | crate::basis::BlockKind::Tables { .. }
            )
        });
        match self.solver {
            LspiSolver::Dense => LspiMethod::Dense,
            LspiSolver::Krylov => LspiMethod::Krylov,
            _ if !tabulated => LspiMethod::Dense,
            _ if q.num_features() >= KRYLOV_MIN_FEATURES
                || self
                    .memory_cap
                    .check(&super::dense::dense_estimate(q, samples, self))
                    .is_err() =>
            {
                LspiMethod::Krylov
            }
            _ => LspiMethod::Dense,
        }
    }

    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad field (`LspiConfig.max_iterations`,
    /// `LspiConfig.shards`, `LspiConfig.weight_tolerance`, `LspiConfig.ridge`,
    /// `LspiConfig.ridge_grid`, `LspiConfig.ridge_folds`, `LspiConfig.krylov_tolerance`,
    /// `LspiConfig.krylov_restart`, `LspiConfig.krylov_max_iterations`,
    /// `LspiConfig.krylov_forcing`); the discount is
    /// checked by the learners' shared discount check.
    pub fn validate(&self) -> Result<()> {
        crate::learn::check_discount_opt("LspiConfig.discount", self.discount)?;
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
        if self.ridge_grid.is_empty()
            || self.ridge_grid.len() > 64
            || self.ridge_grid.iter().any(|r| !r.is_finite() || *r < 0.0)
        {
            return Err(bad_field(
                "ridge_grid",
                format!("{:?}", self.ridge_grid),
                "must hold 1 to 64 finite ridges >= 0",
            ));
        }
        if self.ridge_folds < 2 || self.ridge_folds > 64 {
            return Err(bad_field(
                "ridge_folds",
                self.ridge_folds,
                "must lie in 2..=64",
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
