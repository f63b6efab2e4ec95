//! The LSPI loop of the matrix-free solver: greedy pass over the tape, GMRES solve.

use rayon::prelude::*;

use super::corpus::{AnyTape, LspiCorpus, PackedStates, check_corpus};
use super::krylov::gmres;
use super::safeguards::{
    History, RangeCheck, finish, raise_ridge, ridge_centre, starts_uniform, stop_after,
    uniform_joint_action,
};
use super::tape::{Idx, Layout, Scratch, Tape};
use super::{
    LspiConfig, LspiIteration, LspiMethod, LspiReport, LspiSafeguard, LspiStop, LspiStopRule,
    RidgeSelection, bad_field,
};
use crate::elimination::{EliminationPlan, PlanOptions};
use crate::error::{Error, Result};
use crate::qfunction::LinearQFunction;
use crate::{CoordinationGraph, Factor, FactorId, VarId};

/// Runs multiagent LSPI with the matrix-free Krylov solver on a stored [`LspiCorpus`],
/// starting from `q`'s weights, and leaves the final weights in `q` (the last iterate's, or
/// the best one's when [`LspiConfig::keep_best`] applies; [`LspiReport::kept`] says which).
///
/// Each iteration runs the greedy pass (the max pass at every non-terminal x', rewriting the
/// tape's φ(x', π(x')) entries), then solves (A + λI) w = b by GMRES
/// ([`LspiConfig::krylov_restart`], [`LspiConfig::krylov_max_iterations`]) warm-started from
/// the current weights, with the Jacobi preconditioner diag(A) + λ, to
/// [`LspiConfig::krylov_tolerance`] or, while the policy still moves, to the looser tolerance
/// of [`LspiConfig::krylov_forcing`] (recorded in [`LspiIteration::solve_tolerance`]; the run
/// never stops on a loose solve). λ = r · (1/k) Σ|A_ii| as for the dense solver. A solve that
/// stops above its tolerance is counted in [`LspiReport::unconverged_solves`] and flagged in
/// its [`LspiIteration`]. [`LspiConfig::solver`] is ignored (this is the Krylov solver).
///
/// The greedy pass evaluates no block: the weights are projected once per iteration onto
/// every owner group's table of entries (P_g = φ_g · w), and at a next state x' each group's
/// factor is the slice of P_g at x''s local state (one copy), maximised by
/// [`EliminationPlan::max_batch`] over batches of next states; a plan that would be much
/// larger than the Q-function's own falls back to [`LinearQFunction::greedy`]. The diagonal's
/// policy-dependent part is updated by the samples whose greedy action changed.
///
/// Products and the diagonal are summed over the corpus's fixed shards in shard order: the
/// result does not depend on the number of threads.
///
/// The safeguards of [`super::lspi`] apply (the uniform first policy, the ridge centred at the
/// mean value, the range check, the best iterate on a cycle), except the cross-validated
/// ridge: every candidate ridge would cost a GMRES solve per fold, so the ridge is
/// [`LspiConfig::ridge`].
///
/// # Errors
/// As [`super::lspi`]; [`Error::InvalidConfig`] for [`RidgeSelection::CrossValidated`]; [`Error::ShapeMismatch`] for a corpus stored for another basis;
/// [`Error::Singular`] when the solve's weights come out non-finite.
///
/// # Complexity
/// Per iteration: one batched max pass per sample plus O(slots) to write its entries,
/// O(changed samples · nnz(φ)) for the diagonal (O(samples · nnz(φ)) the first time), and per
/// GMRES step O(samples · slots + Σ table entries · features) plus O(restart · k).
pub fn lspi_corpus(
    q: &mut LinearQFunction,
    corpus: &mut LspiCorpus,
    config: &LspiConfig,
) -> Result<LspiReport> {
    config.validate()?;
    if corpus.is_empty() {
        return Err(Error::EmptyCorpus { what: "lspi" });
    }
    let config = &config.resolved(corpus.discount)?;
    check_corpus(q, corpus)?;
    if config.ridge_selection == RidgeSelection::CrossValidated {
        return Err(bad_field(
            "ridge_selection",
            "CrossValidated",
            "the Krylov solver takes a fixed ridge (Auto or Fixed)",
        ));
    }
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

/// The greedy pass's coordination graph: one factor per feature group over the group's
/// agents. At a state x the group's factor table is a contiguous slice of the group
/// projection P_g = φ_g · w of the weights (the entries of x's local state, every local joint
/// action), so conditioning is one copy per group instead of evaluating every block.
struct GreedyPlan {
    plan: EliminationPlan,
    /// (group, offset of its table in the plan's stored tables, table length).
    factors: Vec<(usize, usize, usize)>,
    /// Entries of all the plan's tables.
    tables_len: usize,
}

/// Next states per batched max pass of the greedy pass.
const GREEDY_BATCH: usize = 32;

impl GreedyPlan {
    /// `None` when the plan cannot be built or would be much larger than the Q-function's own
    /// (the pass then conditions the Q-function itself).
    fn new(q: &LinearQFunction, layout: &Layout) -> Option<Self> {
        let cards = q.basis().action_counts().to_vec();
        let mut factors = Vec::new();
        let mut groups = Vec::new();
        for g in 0..layout.num_groups() {
            let agents: Vec<usize> = layout.group_agents(g).collect();
            if agents.is_empty() {
                continue; // state-only: a constant of the maximisation
            }
            let fc: Vec<usize> = agents.iter().map(|&a| cards[a]).collect();
            let len: usize = fc.iter().product();
            let scope = agents.iter().map(|&a| VarId::new(a)).collect();
            factors.push(Factor::new(scope, fc, vec![0.0; len]).ok()?);
            groups.push((g, len));
        }
        let graph = CoordinationGraph::new(cards, factors).ok()?;
        // At most about 4 times the Q-function's own plan, refused before allocating.
        let own = q.plan().total_entries();
        let cap = own.saturating_mul(4).saturating_add(1 << 16);
        let options = PlanOptions {
            max_entries: u64::try_from(cap).unwrap_or(u64::MAX),
            ..PlanOptions::default()
        };
        let plan = EliminationPlan::new(&graph, &options).ok()?;
        let mut out = Vec::with_capacity(groups.len());
        for (k, &(g, len)) in groups.iter().enumerate() {
            out.push((g, plan.factor_layout(FactorId::new(k)).ok()?.offset(), len));
        }
        let tables_len = out
            .iter()
            .map(|&(_, off, len)| off + len)
            .max()
            .unwrap_or(0);
        Some(GreedyPlan {
            plan,
            factors: out,
            tables_len,
        })
    }
}

/// The greedy pass: rewrites φ' entries for the greedy actions of `q`'s weights (whose group
/// projection is `pw`), returns how many samples' entries changed.
#[allow(clippy::too_many_arguments)]
fn greedy_pass<I: Idx>(
    q: &LinearQFunction,
    gp: Option<&GreedyPlan>,
    pw: &[f64],
    tape: &mut Tape<I>,
    next_states: &PackedStates,
    cap: crate::memory::MemoryCap,
    track: bool,
    uniform: Option<u64>,
) -> Result<(usize, Vec<f64>)> {
    let counts = q.basis().action_counts().to_vec();
    let (layout, block, terminal, parts) = tape.next_by_shard();
    let num_vars = q.basis().state_cards().len();
    let cross_len = if track { layout.cross_len() } else { 0 };
    let counts: Vec<Result<(usize, Vec<f64>)>> = parts
        .into_par_iter()
        .map(|(range, out, cur)| {
            let mut state = vec![0usize; num_vars];
            let mut changed = 0;
            let mut cross = vec![0.0; cross_len];
            if let Some(seed) = uniform {
                // The uniform random first policy: the same draws as the dense solver's.
                let mut a = vec![0usize; counts.len()];
                for (local, i) in range.enumerate() {
                    if terminal[i] {
                        continue;
                    }
                    next_states.get(i, &mut state);
                    uniform_joint_action(seed, i, &counts, &mut a);
                    let acc = track.then_some(&mut cross[..]);
                    if Tape::write_next(layout, block, local, &state, &a, out, cur, acc) {
                        changed += 1;
                    }
                }
                return Ok((changed, cross));
            }
            match gp {
                Some(gp) => {
                    // Batches of GREEDY_BATCH next states through the batched max pass
                    // (bit-identical to single max passes).
                    let mut bw = gp.plan.batch_workspace(GREEDY_BATCH, cap)?;
                    let mut tables = vec![0.0; gp.tables_len];
                    let mut states = vec![0usize; GREEDY_BATCH * num_vars];
                    let mut locals = [0usize; GREEDY_BATCH];
                    let mut pending = 0;
                    let flush = |pending: usize,
                                 bw: &mut crate::elimination::BatchWorkspace,
                                 states: &[usize],
                                 locals: &[usize],
                                 out: &mut [I],
                                 cross: &mut Vec<f64>|
                     -> Result<usize> {
                        if pending == 0 {
                            return Ok(0);
                        }
                        gp.plan.max_batch(bw)?;
                        let mut changed = 0;
                        for b in 0..pending {
                            let st = &states[b * num_vars..(b + 1) * num_vars];
                            let a = bw.assignment(b);
                            let acc = track.then_some(&mut cross[..]);
                            if Tape::write_next(layout, block, locals[b], st, a, out, cur, acc) {
                                changed += 1;
                            }
                        }
                        Ok(changed)
                    };
                    for (local, i) in range.enumerate() {
                        if terminal[i] {
                            continue;
                        }
                        let st = &mut states[pending * num_vars..(pending + 1) * num_vars];
                        next_states.get(i, st);
                        for &(g, off, len) in &gp.factors {
                            let s0 = layout.group_table_start(g, st);
                            tables[off..off + len].copy_from_slice(&pw[s0..s0 + len]);
                        }
                        bw.set_sorted_tables(pending, &tables)?;
                        locals[pending] = local;
                        pending += 1;
                        if pending == GREEDY_BATCH {
                            changed += flush(pending, &mut bw, &states, &locals, out, &mut cross)?;
                            pending = 0;
                        }
                    }
                    changed += flush(pending, &mut bw, &states, &locals, out, &mut cross)?;
                }
                None => {
                    let mut ws = q.workspace();
                    for (local, i) in range.enumerate() {
                        if terminal[i] {
                            continue;
                        }
                        next_states.get(i, &mut state);
                        q.greedy(&mut ws, &state)?;
                        let a = ws.action();
                        let acc = track.then_some(&mut cross[..]);
                        if Tape::write_next(layout, block, local, &state, a, out, cur, acc) {
                            changed += 1;
                        }
                    }
                }
            }
            Ok((changed, cross))
        })
        .collect();
    // Shard order: the sum does not depend on the thread count.
    let mut total = 0;
    let mut cross = vec![0.0; cross_len];
    for c in counts {
        let (n, x) = c?;
        total += n;
        cross.iter_mut().zip(&x).for_each(|(a, b)| *a += b);
    }
    Ok((total, cross))
}

fn run<I: Idx>(
    q: &mut LinearQFunction,
    tape: &mut Tape<I>,
    next_states: &PackedStates,
    config: &LspiConfig,
) -> Result<LspiReport> {
    let gamma = config.gamma();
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
        ridge_selection: RidgeSelection::Fixed,
        safeguards: Vec::new(),
        kept: 0,
    };
    let episodic = (0..tape.len()).any(|i| tape.is_terminal(i));
    let range = RangeCheck::of_rewards(tape.rewards().iter().copied(), gamma, episodic);
    let mean_reward = tape.rewards().iter().sum::<f64>() / tape.len().max(1) as f64;
    let centre = ridge_centre(q, config, &mean_reward, gamma);
    let uniform = starts_uniform(q, config);
    if uniform {
        report.safeguards.push(LspiSafeguard::UniformInitialPolicy);
    }
    let mut history = History::default();
    let non_terminal = (0..tape.len()).filter(|&i| !tape.is_terminal(i)).count();
    let mut scratch = Scratch::new(tape);
    let mut last_loose = false;
    let mut last_tol = 4.0 * config.krylov_forcing;
    let mut diag_parts: Option<(Vec<f64>, Vec<f64>)> = None;
    let gp = GreedyPlan::new(q, tape.layout());
    let mut pw = vec![0.0; tape.layout().group_entries()];
    for it in 0..config.max_iterations {
        tape.layout().project_groups(q.weights(), &mut pw);
        // After the first pass the diagonal's cross part is updated by the changed samples.
        let track = diag_parts.is_some();
        let (changed, delta) = greedy_pass(
            q,
            gp.as_ref(),
            &pw,
            tape,
            next_states,
            config.memory_cap,
            track,
            (it == 0 && uniform).then_some(config.seed),
        )?;
        // The first pass finds every non-terminal sample's action (as the dense solver
        // counts it); later ones count the samples whose φ(x', π(x')) moved.
        let changes = if it == 0 { non_terminal } else { changed };
        if it > 0
            && changes == 0
            && config.stop_rule == LspiStopRule::StableOrRelative
            && !last_loose
        {
            report.stop = LspiStop::PolicyStable;
            break;
        }
        let cycle = history.push(tape.next_fingerprint(), !(it == 0 && uniform));
        if cycle.is_some() && config.stop_rule == LspiStopRule::StableOrRelative && !last_loose {
            report.stop = LspiStop::PolicyCycle;
            break;
        }
        // Inexact early solves (`krylov_forcing`): loose while the policy moves.
        let frac = changes as f64 / non_terminal.max(1) as f64;
        // Each loose tolerance is at most a quarter of the previous one, so after a few
        // iterations every solve is exact (a policy cycling on near-ties of loose solves
        // cannot persist).
        // The last iteration allowed solves exactly: a run never ends on a loose solve.
        let last_allowed = it + 1 == config.max_iterations;
        let loose_tol = (config.krylov_forcing * frac).min(last_tol / 4.0);
        let tol = if last_allowed {
            config.krylov_tolerance
        } else {
            config.krylov_tolerance.max(loose_tol)
        };
        last_tol = tol;
        let loose = tol > config.krylov_tolerance;
        let at = || format!("iteration {}", it + 1);
        let (own, cross) = match diag_parts.take() {
            Some((own, mut cross)) => {
                cross.iter_mut().zip(&delta).for_each(|(a, b)| *a += b);
                (own, cross)
            }
            None => tape.diagonal_parts(),
        };
        let diag = tape.layout().diagonal(&own, &cross, gamma);
        diag_parts = Some((own, cross));
        if let Some(i) = diag.iter().position(|v| !v.is_finite()) {
            return Err(Error::Diverged {
                learner: "LSPI",
                at: at(),
                quantity: format!("A[{i}, {i}]"),
                value: diag[i],
            });
        }
        let mean_diag = diag.iter().map(|d| d.abs()).sum::<f64>() / k.max(1) as f64;
        let mut r = config.ridge;
        let w0 = q.weights().to_vec();
        // The ridge's centre c·e_j: solve for w − c·e_j with b − c·A e_j (one product).
        let rhs = match centre {
            Some((j, c)) => {
                let mut unit = vec![0.0; k];
                unit[j] = 1.0;
                let mut col = vec![0.0; k];
                tape.apply(gamma, &unit, &mut col, &mut scratch);
                b.iter().zip(&col).map(|(b, a)| b - c * a).collect()
            }
            None => b.clone(),
        };
        // Solved again with a larger ridge while the fit fails the range check.
        let (w, stats, condition_estimate, policy_value, accepted) = loop {
            let lambda = r * mean_diag;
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
                t.apply(gamma, v, y, &mut scratch);
                for (y, v) in y.iter_mut().zip(v) {
                    *y += lambda * v;
                }
            };
            let mut w = w0.clone();
            if let Some((j, c)) = centre {
                w[j] -= c;
            }
            let stats = gmres(
                &mut apply,
                &precond,
                &rhs,
                &mut w,
                tol,
                config.krylov_restart,
                config.krylov_max_iterations,
            );
            if let Some((j, c)) = centre {
                w[j] += c;
            }
            if let Some(i) = w.iter().position(|v| !v.is_finite()) {
                return Err(Error::Singular {
                    k: i,
                    condition_estimate,
                });
            }
            let (sum, next_sum, live) = tape.value_sums(&w, &mut scratch);
            let mean_q = sum / tape.len().max(1) as f64;
            let mean_next = if live > 0 {
                next_sum / live as f64
            } else {
                mean_q
            };
            if !config.range_check || range.accepts(mean_q, mean_next) {
                break (w, stats, condition_estimate, mean_next, true);
            }
            let grid = &config.ridge_grid;
            match raise_ridge(&mut report, it, r, mean_q, mean_next, &range, grid, false) {
                Some(next) => r = next,
                None => break (w, stats, condition_estimate, mean_next, false),
            }
        };
        if !accepted {
            report.stop = LspiStop::FitRejected;
            break;
        }
        let stale = history.set_value(policy_value);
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
            solve_tolerance: tol,
            ridge: r,
            ridge_errors: Vec::new(),
            policy_value,
        });
        last_loose = loose;
        if let Some(stop) = stop_after(config, change, norm, stale, loose) {
            report.stop = stop;
            break;
        }
    }
    finish(q, &mut report, &history, config)?;
    Ok(report)
}
