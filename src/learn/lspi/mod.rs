//! Multiagent LSPI (Guestrin, Lagoudakis & Parr 2002, Section 5): least-squares policy iteration
//! over a stored sample corpus, with the greedy joint action π(x') chosen by the coordination
//! graph's max pass.
//!
//! Each iteration is LSTDQ for the greedy policy π of the current weights:
//! A = Σ φ(x,a) (φ(x,a) − γ φ(x', π(x')))ᵀ, b = Σ φ(x,a) r, and w ← (A + λI)⁻¹ b.
//!
//! # Safeguards (defaults; every one that fires is in [`LspiReport::safeguards`])
//! - **First policy** ([`LspiInitialPolicy`]): from zero weights the first policy evaluated is
//!   the uniform random one, not the tie-break "action 0 everywhere" that zero weights are
//!   greedy for.
//! - **Ridge toward the mean value** ([`RidgeCentre`]): the ridge shrinks the constant
//!   feature's weight toward r̄/(1 − γ) (r̄ the corpus's mean reward) instead of 0, so a small
//!   ridge no longer drags every Q-value toward zero where the values are far from it (on the
//!   pumps model of the tests: q 0.55 → 1.00 with the single basis).
//! - **Range check** ([`LspiConfig::range_check`]): a fit whose mean Q-values leave the range
//!   the corpus's rewards allow is solved again with a larger ridge.
//! - **Best iterate** ([`LspiConfig::keep_best`]): when the greedy policies cycle, or the
//!   iteration budget runs out, the weights whose greedy policy has the highest estimated
//!   value are kept ([`LspiReport::kept`]).
//! - **Patience** ([`LspiConfig::patience`]): after that many iterations in a row whose
//!   policies are estimated no better than the best, the run stops
//!   ([`LspiStop::NoImprovement`]) with the best kept.
//!
//! Opt-in: **ridge by cross-validation** ([`RidgeSelection::CrossValidated`]; dense solver):
//! each iteration takes the ridge of [`LspiConfig::ridge_grid`] with the smallest held-out TD
//! error over [`LspiConfig::ridge_folds`] folds of the corpus. Measured on SysAdmin it chose
//! ridges that fit the held-out TD error better and gave worse policies, so it is not the
//! default. [`LspiConfig::without_safeguards`] turns everything above off.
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
//! LSPI on it; [`lspi_collected`] collects from a simulator and makes that choice itself.

mod collect;
mod config;
mod corpus;
mod dense;
mod iterative;
mod krylov;
mod report;
mod safeguards;
mod system;
mod tape;

use crate::error::{Error, Result};
use crate::mdp::SampleCorpus;
use crate::qfunction::LinearQFunction;

pub use collect::{CollectedLspi, LspiRounds, LspiRoundsReport, lspi_collected, lspi_rounds};
pub(crate) use config::bad_field;
pub use config::{
    DEFAULT_RIDGE_GRID, KRYLOV_MIN_FEATURES, LspiConfig, LspiInitialPolicy, LspiMethod, LspiSolver,
    LspiStopRule, MAX_LSTDQ_FEATURES, RidgeCentre, RidgeSelection,
};
pub use corpus::LspiCorpus;
pub use iterative::lspi_corpus;
pub use report::{LspiIteration, LspiReport, LspiSafeguard, LspiStop};
pub use system::{LstdqSolution, LstdqSystem, Ridge};

use dense::{dense_estimate, lspi_dense};

/// Runs multiagent LSPI on `corpus`, starting from `q`'s weights, and leaves the final weights
/// in `q`: the last iterate's, or the best one's when [`LspiConfig::keep_best`] applies
/// ([`LspiReport::kept`] says which).
///
/// Each iteration evaluates the greedy policy π of the current weights by LSTDQ, solving
/// (A + λI) w = b with λ as [`Ridge::Relative`]`(config.ridge)`, and stops by
/// [`LspiConfig::stop_rule`] or after [`LspiConfig::max_iterations`] iterations.
/// [`LspiConfig::solver`] picks how ([`LspiConfig::method_for`]; the choice is in
/// [`LspiReport::solver`]):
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
/// - [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
///   length) for samples that do not fit `q`.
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
pub fn lspi<S: crate::basis::QState + Sync>(
    q: &mut LinearQFunction,
    corpus: &SampleCorpus<S>,
    config: &LspiConfig,
) -> Result<LspiReport> {
    config.validate()?;
    if corpus.is_empty() {
        return Err(Error::EmptyCorpus { what: "lspi" });
    }
    let config = &config.resolved(corpus.discount())?;
    let method = config.method_for(q, corpus.len());
    match method {
        LspiMethod::Dense => {
            config
                .memory_cap
                .check(&dense_estimate(q, corpus.len(), config))?;
            lspi_dense(q, corpus, config)
        }
        LspiMethod::Krylov => {
            let mut stored = LspiCorpus::from_corpus(q, corpus, config)?;
            lspi_corpus(q, &mut stored, config)
        }
    }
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
                discount: Some(1.0),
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
        // A discount saved as a number loads as a set discount; a config without one takes
        // the data's.
        assert_eq!(c.discount, Some(0.9));
        let none: LspiConfig = serde_json::from_str(r#"{"max_iterations":7}"#).unwrap();
        assert_eq!(none.discount, None);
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
