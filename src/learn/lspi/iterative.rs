//! The LSPI loop of the matrix-free solver: greedy pass over the tape, GMRES solve.

use rayon::prelude::*;

use super::corpus::{AnyTape, LspiCorpus, PackedStates, check_corpus};
use super::krylov::gmres;
use super::tape::{Idx, Tape};
use super::{LspiConfig, LspiIteration, LspiMethod, LspiReport, LspiStop, LspiStopRule};
use crate::error::{Error, Result};
use crate::qfunction::LinearQFunction;

/// Runs multiagent LSPI with the matrix-free Krylov solver on a stored [`LspiCorpus`],
/// starting from `q`'s weights, and leaves the last weights in `q`.
///
/// Each iteration runs the greedy pass (the max pass at every non-terminal x', rewriting the
/// tape's φ(x', π(x')) entries), then solves (A + λI) w = b by GMRES
/// ([`LspiConfig::krylov_restart`], [`LspiConfig::krylov_tolerance`],
/// [`LspiConfig::krylov_max_iterations`]) warm-started from the current weights, with the
/// Jacobi preconditioner diag(A) + λ. λ = r · (1/k) Σ|A_ii| as for the dense solver. A solve
/// that stops above its tolerance is counted in [`LspiReport::unconverged_solves`] and flagged
/// in its [`LspiIteration`]. [`LspiConfig::solver`] is ignored (this is the Krylov solver).
///
/// Products and the diagonal are summed over the corpus's fixed shards in shard order: the
/// result does not depend on the number of threads.
///
/// # Errors
/// As [`super::lspi`]; [`Error::ShapeMismatch`] for a corpus stored for another basis;
/// [`Error::Singular`] when the solve's weights come out non-finite.
///
/// # Complexity
/// Per iteration: one max pass per sample, O(samples · nnz(φ)) for the diagonal, and per
/// GMRES step O(samples · scopes + Σ table entries · features) plus O(restart · k).
pub fn lspi_corpus(
    q: &mut LinearQFunction,
    corpus: &mut LspiCorpus,
    config: &LspiConfig,
) -> Result<LspiReport> {
    config.validate()?;
    if let Some(model) = corpus.discount {
        crate::mdp::check_discount_matches("LspiConfig.discount", config.discount, model)?;
    }
    if corpus.is_empty() {
        return Err(Error::EmptyCorpus { what: "lspi" });
    }
    check_corpus(q, corpus)?;
    // GMRES keeps the Krylov basis and its preconditioned directions, plus a few k-vectors.
    let mut need = crate::memory::MemoryEstimate::new("LSPI Krylov vectors");
    need.add_u128::<f64>(
        (2 * config.krylov_restart.min(config.krylov_max_iterations) as u128 + 8)
            * q.num_features() as u128,
    );
    config.memory_cap.check(&need)?;
    let LspiCorpus {
        tape, next_states, ..
    } = corpus;
    match tape {
        AnyTape::U8(t) => run(q, t, next_states, config),
        AnyTape::U16(t) => run(q, t, next_states, config),
        AnyTape::U32(t) => run(q, t, next_states, config),
    }
}

/// The greedy pass: rewrites φ' entries, returns how many changed.
fn greedy_pass<I: Idx>(
    q: &LinearQFunction,
    tape: &mut Tape<I>,
    next_states: &PackedStates,
) -> Result<usize> {
    let terminal: Vec<bool> = (0..tape.len()).map(|i| tape.is_terminal(i)).collect();
    let (layout, parts) = tape.next_by_shard();
    let g = layout.num_groups();
    let counts: Vec<Result<usize>> = parts
        .into_par_iter()
        .map(|(range, out)| {
            let mut ws = q.workspace();
            let mut state = vec![0usize; q.basis().state_cards().len()];
            let mut changed = 0;
            for (i, dst) in range.zip(out.chunks_exact_mut(g.max(1))) {
                if terminal[i] {
                    continue;
                }
                next_states.get(i, &mut state);
                q.greedy(&mut ws, &state)?;
                if Tape::next_entries(layout, &state, ws.action(), dst) {
                    changed += 1;
                }
            }
            Ok(changed)
        })
        .collect();
    counts.into_iter().sum()
}

fn run<I: Idx>(
    q: &mut LinearQFunction,
    tape: &mut Tape<I>,
    next_states: &PackedStates,
    config: &LspiConfig,
) -> Result<LspiReport> {
    let gamma = config.discount;
    let k = tape.num_features();
    let b = tape.rhs();
    if let Some(i) = b.iter().position(|v| !v.is_finite()) {
        return Err(Error::Diverged {
            learner: "LSPI",
            at: "the right-hand side".into(),
            quantity: format!("b[{i}]"),
            value: b[i],
        });
    }
    let mut report = LspiReport {
        iterations: Vec::new(),
        stop: LspiStop::MaxIterations,
        stop_rule: config.stop_rule,
        solver: LspiMethod::Krylov,
        unconverged_solves: 0,
    };
    let non_terminal = (0..tape.len()).filter(|&i| !tape.is_terminal(i)).count();
    let mut p = vec![0.0; tape_entries(tape)];
    let mut hs = vec![vec![0.0; p.len()]; tape.ranges().len()];
    for it in 0..config.max_iterations {
        let changed = greedy_pass(q, tape, next_states)?;
        // The first pass finds every non-terminal sample's action (as the dense solver
        // counts it); later ones count the samples whose φ(x', π(x')) moved.
        let changes = if it == 0 { non_terminal } else { changed };
        if it > 0 && changes == 0 && config.stop_rule == LspiStopRule::StableOrRelative {
            report.stop = LspiStop::PolicyStable;
            break;
        }
        let at = || format!("iteration {}", it + 1);
        let diag = tape.diagonal(gamma);
        if let Some(i) = diag.iter().position(|v| !v.is_finite()) {
            return Err(Error::Diverged {
                learner: "LSPI",
                at: at(),
                quantity: format!("A[{i}, {i}]"),
                value: diag[i],
            });
        }
        let lambda = config.ridge * diag.iter().map(|d| d.abs()).sum::<f64>() / k.max(1) as f64;
        if !lambda.is_finite() {
            return Err(Error::Diverged {
                learner: "LSPI",
                at: at(),
                quantity: "ridge λ (relative ridge times the mean |A_ii|)".into(),
                value: lambda,
            });
        }
        // Jacobi: measured on SysAdmin rings, it took fewer products than block-Jacobi on the
        // groups' blocks of M = Σ φ φᵀ (which ignores the −γ C part).
        let inv: Vec<f64> = diag
            .iter()
            .map(|d| {
                let d = d + lambda;
                if d != 0.0 { 1.0 / d } else { 1.0 }
            })
            .collect();
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for d in &diag {
            let a = (d + lambda).abs();
            lo = lo.min(a);
            hi = hi.max(a);
        }
        let condition_estimate = if lo > 0.0 { hi / lo } else { f64::INFINITY };
        let precond = |r: &[f64], z: &mut [f64]| {
            for ((z, r), d) in z.iter_mut().zip(r).zip(&inv) {
                *z = r * d;
            }
        };
        let t: &Tape<I> = tape;
        let mut apply = |v: &[f64], y: &mut [f64]| {
            t.apply(gamma, v, y, &mut p, &mut hs);
            for (y, v) in y.iter_mut().zip(v) {
                *y += lambda * v;
            }
        };
        let mut w = q.weights().to_vec();
        let stats = gmres(
            &mut apply,
            &precond,
            &b,
            &mut w,
            config.krylov_tolerance,
            config.krylov_restart,
            config.krylov_max_iterations,
        );
        if let Some(i) = w.iter().position(|v| !v.is_finite()) {
            return Err(Error::Singular {
                k: i,
                condition_estimate,
            });
        }
        if !stats.converged {
            report.unconverged_solves += 1;
        }
        let change = w
            .iter()
            .zip(q.weights())
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        let norm = w.iter().map(|v| v * v).sum::<f64>().sqrt();
        q.set_weights(&w)?;
        report.iterations.push(LspiIteration {
            weights: w,
            weight_change: change,
            greedy_changes: changes,
            residual: stats.residual,
            condition_estimate,
            solver_iterations: stats.iterations,
            solve_converged: stats.converged,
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

fn tape_entries<I: Idx>(t: &Tape<I>) -> usize {
    t.projection_len()
}
