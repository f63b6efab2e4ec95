//! What an LSPI run reports.

use serde::{Deserialize, Serialize};

use super::{LspiMethod, LspiStopRule, RidgeSelection};
// For the doc links.
#[allow(unused_imports)]
use super::{LspiConfig, LspiInitialPolicy, LspiSolver, lspi};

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
    /// The relative ridge r of the solve (λ = r · mean |A_ii|): the cross-validated choice, the
    /// fixed [`LspiConfig::ridge`], or a larger one after a failed range check.
    #[serde(default)]
    pub ridge: f64,
    /// The held-out TD error of every ridge of [`LspiConfig::ridge_grid`], summed over the
    /// folds, when the ridge was cross-validated (empty otherwise).
    #[serde(default)]
    pub ridge_errors: Vec<f64>,
    /// The solve's estimate of the value of the policy it evaluated: the mean over the
    /// non-terminal samples of Q_w(x', π(x')), with w these weights and π the policy of the
    /// iteration's next actions.
    #[serde(default)]
    pub policy_value: f64,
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
    /// The greedy policy of the last weights was already evaluated in an earlier iteration,
    /// not the previous one: the sequence of policies cycles and would repeat (only under
    /// [`LspiStopRule::StableOrRelative`]).
    PolicyCycle,
    /// [`LspiConfig::patience`] iterations in a row evaluated policies estimated no better
    /// than the best one so far: approximate policy iteration wanders instead of converging.
    NoImprovement,
    /// A fit failed the range check even at the largest ridge ([`LspiSafeguard::RangeCheckFailed`]):
    /// its greedy policy would rest on a wrong evaluation.
    FitRejected,
}

/// A safeguard of [`lspi`] that changed what a plain LSPI loop would have done, in
/// [`LspiReport::safeguards`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum LspiSafeguard {
    /// The first policy evaluated was the uniform random one, not the greedy policy of the
    /// initial weights ([`LspiInitialPolicy`]).
    UniformInitialPolicy,
    /// The fitted Q-function failed the range check and the solve was repeated with a larger
    /// ridge. With R_min, R_max the least and largest team reward in the corpus and
    /// s = 0.1 · (R_max − R_min) / (1 − γ), every Q-value lies in
    /// [R_min / (1 − γ), R_max / (1 − γ)] if the corpus's rewards span the model's, so a mean of
    /// Q(x, a) over the samples, or of Q(x', π(x')) over their next states, outside
    /// [R_min / (1 − γ) − s, R_max / (1 − γ) + s] is a fit that went wrong (for example the
    /// wrong sign). When some sample ends in a terminal state a return may stop after one
    /// reward, and the range is [min(R_min, R_min / (1 − γ)), max(R_max, R_max / (1 − γ))]
    /// widened by s.
    RidgeRaised {
        /// The iteration (counting from 1).
        iteration: usize,
        /// The relative ridge of the failed fit.
        from: f64,
        /// The relative ridge of the next attempt.
        to: f64,
        /// The failed fit's mean Q(x, a) over the samples.
        mean_q: f64,
        /// The failed fit's mean Q(x', π(x')) over the non-terminal samples.
        mean_next_q: f64,
        /// The accepted range of both means.
        bounds: (f64, f64),
    },
    /// The range check still failed at the largest ridge; the run stopped
    /// ([`LspiStop::FitRejected`]) and the fit was not used.
    RangeCheckFailed {
        /// The iteration (counting from 1).
        iteration: usize,
    },
    /// The run ended unsettled (a cycle of policies, no improvement, a rejected fit, or the
    /// iteration budget), and the weights of `iteration` were kept: among the iterations whose
    /// greedy policy was evaluated by an accepted fit, the one whose policy had the highest
    /// estimated value ([`LspiIteration::policy_value`] of the iteration after it).
    BestIterateKept {
        /// The iteration whose weights were kept (counting from 1).
        iteration: usize,
        /// The estimated value of its greedy policy.
        policy_value: f64,
        /// The estimated value of the last iteration's evaluated policy, for comparison.
        last_policy_value: f64,
    },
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
    /// How the ridge was chosen.
    #[serde(default)]
    pub ridge_selection: RidgeSelection,
    /// Every safeguard that fired, in order.
    #[serde(default)]
    pub safeguards: Vec<LspiSafeguard>,
    /// The iteration (counting from 0) whose weights were left in the Q-function: the last
    /// one, or the one [`LspiSafeguard::BestIterateKept`] names. A report saved before this
    /// field existed loads with `usize::MAX`, which [`LspiReport::final_weights`] reads as
    /// the last iteration (what those runs left).
    #[serde(default = "unknown_kept")]
    pub kept: usize,
}

/// `kept` of a report saved before the field existed: read as the last iteration.
fn unknown_kept() -> usize {
    usize::MAX
}

impl LspiReport {
    /// Number of iterations run (LSTDQ solves): `iterations.len()`.
    pub fn num_iterations(&self) -> usize {
        self.iterations.len()
    }

    /// The final weights (those left in the Q-function), if any iteration ran.
    pub fn final_weights(&self) -> Option<&[f64]> {
        self.iterations
            .get(self.kept)
            .or(self.iterations.last())
            .map(|it| it.weights.as_slice())
    }
}
