//! LSPI's dense solver: the LSTDQ sums accumulated per fold of the corpus, the ridge chosen by
//! cross-validation, LU solves.

use rayon::prelude::*;

use super::safeguards::{
    History, RangeCheck, fingerprint, finish, raise_ridge, ridge_centre, starts_uniform,
    stop_after, uniform_joint_action,
};
use super::system::{FoldStats, accumulate_dense, delta_dense, greedy_actions};
use super::{
    LspiConfig, LspiIteration, LspiMethod, LspiReport, LspiSafeguard, LspiStop, LspiStopRule,
    LstdqSystem, Ridge, RidgeSelection,
};
use crate::error::Result;
use crate::linalg;
use crate::mdp::{Sample, SampleCorpus};
use crate::memory::MemoryEstimate;
use crate::qfunction::LinearQFunction;

/// Whether the dense solver cross-validates the ridge under `config`.
pub(super) fn cross_validates(config: &LspiConfig) -> bool {
    config.ridge_selection == RidgeSelection::CrossValidated
}

/// The folds of a corpus of `samples` samples under `config` (1 without cross-validation, or
/// when there are too few samples for two folds).
fn num_folds(samples: usize, config: &LspiConfig) -> usize {
    let shards = config.shards.min(samples).max(1);
    if cross_validates(config) && shards >= 2 {
        config.ridge_folds.min(shards)
    } else {
        1
    }
}

/// Predicted bytes of the dense solver: per shard and for the total a k × k matrix, the LU
/// copies, per fold the sums A and (cross-validated) D, and two joint actions per sample.
pub(super) fn dense_estimate(
    q: &LinearQFunction,
    samples: usize,
    config: &LspiConfig,
) -> MemoryEstimate {
    let k = q.num_features() as u128;
    let n = q.basis().action_counts().len() as u128;
    let folds = num_folds(samples, config) as u128;
    let cv = u128::from(folds > 1);
    // Per shard: the partial A (and D); per fold: A (and D); the total; the LU copies of the
    // folds' solves running at once (at most one per fold and ridge).
    let per_shard = 1 + cv;
    let matrices = config.shards.min(samples) as u128 * per_shard
        + folds * (1 + cv)
        + 3
        + cv * folds * config.ridge_grid.len() as u128;
    let mut e = MemoryEstimate::new("LSPI dense LSTDQ systems");
    e.add_u128::<f64>(matrices * k * k);
    e.add_u128::<usize>(2 * samples as u128 * n);
    e
}

/// The held-out TD error Σ_{i∈f} (r_i + γ φ'_i·w − φ_i·w)² of weights `w` on fold `f`, from its
/// sums: c − 2 wᵀe + wᵀ D w.
fn held_out_error(f: &FoldStats, w: &[f64]) -> f64 {
    let k = f.k;
    let mut quad = 0.0;
    for (i, &wi) in w.iter().enumerate() {
        let row = &f.d[i * k..(i + 1) * k];
        quad += wi * row.iter().zip(w).map(|(d, x)| d * x).sum::<f64>();
    }
    let lin: f64 = w.iter().zip(&f.e).map(|(a, b)| a * b).sum();
    f.c - 2.0 * lin + quad
}

/// The held-out TD error of every ridge of the grid, summed over the folds in fold order: for
/// fold f the weights solve the other folds' system. A ridge whose system is singular on some
/// fold scores +∞.
fn ridge_errors(
    folds: &[FoldStats],
    total: &FoldStats,
    grid: &[f64],
    centre: Option<(usize, f64)>,
) -> Vec<f64> {
    let k = total.k;
    let tasks: Vec<(usize, usize)> = (0..folds.len())
        .flat_map(|f| (0..grid.len()).map(move |g| (f, g)))
        .collect();
    let errors: Vec<f64> = tasks
        .par_iter()
        .map(|&(f, g)| {
            let fold = &folds[f];
            let a: Vec<f64> = total.a.iter().zip(&fold.a).map(|(t, x)| t - x).collect();
            let mut b: Vec<f64> = total.b.iter().zip(&fold.b).map(|(t, x)| t - x).collect();
            if let Some((j, c)) = centre {
                for i in 0..k {
                    b[i] -= c * a[i * k + j];
                }
            }
            let mean_diag = (0..k).map(|i| a[i * k + i].abs()).sum::<f64>() / k.max(1) as f64;
            match linalg::solve(&a, &b, grid[g] * mean_diag) {
                Ok(mut sol) => {
                    if let Some((j, c)) = centre {
                        sol.x[j] += c;
                    }
                    let e = held_out_error(fold, &sol.x);
                    if e.is_finite() { e } else { f64::INFINITY }
                }
                Err(_) => f64::INFINITY,
            }
        })
        .collect();
    let mut sums = vec![0.0; grid.len()];
    for (&(_, g), e) in tasks.iter().zip(&errors) {
        sums[g] += e;
    }
    sums
}

/// The sums of every fold for the next actions `actions`: the shards accumulated in parallel
/// and added into their fold in shard order.
#[allow(clippy::too_many_arguments)]
fn accumulate_folds<S: crate::basis::QState + Sync>(
    q: &LinearQFunction,
    samples: &[Sample<S>],
    ranges: &[std::ops::Range<usize>],
    fold_of: &[usize],
    folds: usize,
    actions: &[usize],
    gamma: f64,
    with_d: bool,
) -> Result<Vec<FoldStats>> {
    let n = q.basis().action_counts().len();
    let parts: Vec<Result<FoldStats>> = ranges
        .par_iter()
        .map(|r| {
            let acts = &actions[r.start * n..r.end * n];
            accumulate_dense(q, &samples[r.clone()], acts, gamma, with_d)
        })
        .collect();
    let mut out: Vec<Option<FoldStats>> = (0..folds).map(|_| None).collect();
    for (s, p) in parts.into_iter().enumerate() {
        let p = p?;
        match &mut out[fold_of[s]] {
            Some(f) => f.add(&p),
            slot => *slot = Some(p),
        }
    }
    Ok(out.into_iter().flatten().collect())
}

/// The sum of the folds, in fold order.
fn total_of(folds: &[FoldStats]) -> FoldStats {
    let mut total = folds[0].clone();
    for f in &folds[1..] {
        total.add(f);
    }
    total
}

/// [`super::lspi`] with the dense solver.
pub(super) fn lspi_dense<S: crate::basis::QState + Sync>(
    q: &mut LinearQFunction,
    corpus: &SampleCorpus<S>,
    config: &LspiConfig,
) -> Result<LspiReport> {
    let samples = corpus.samples();
    let n = q.basis().action_counts().len();
    let counts = q.basis().action_counts().to_vec();
    let shards = config.shards.min(samples.len());
    let ranges: Vec<std::ops::Range<usize>> = (0..shards)
        .map(|s| s * samples.len() / shards..(s + 1) * samples.len() / shards)
        .collect();
    let nfolds = num_folds(samples.len(), config);
    let cv = nfolds > 1;
    let fold_of: Vec<usize> = (0..shards).map(|s| s * nfolds / shards).collect();
    let sample_fold = |i: usize| -> usize {
        let s = ranges.iter().position(|r| r.contains(&i)).unwrap_or(0);
        fold_of[s]
    };
    let gamma = config.gamma();
    let episodic = samples.iter().any(|s| s.terminated);
    let range = RangeCheck::of_rewards(samples.iter().map(|s| s.reward()), gamma, episodic);
    let rewards_mean =
        samples.iter().map(|s| s.reward()).sum::<f64>() / samples.len().max(1) as f64;
    let mut report = LspiReport {
        iterations: Vec::new(),
        stop: LspiStop::MaxIterations,
        stop_rule: config.stop_rule,
        solver: LspiMethod::Dense,
        unconverged_solves: 0,
        ridge_selection: if cv {
            RidgeSelection::CrossValidated
        } else {
            RidgeSelection::Fixed
        },
        safeguards: Vec::new(),
        kept: 0,
    };

    // The first policy's next actions: uniform random, or greedy in the initial weights.
    let uniform = starts_uniform(q, config);
    let mut actions = vec![0usize; samples.len() * n];
    if uniform {
        report.safeguards.push(LspiSafeguard::UniformInitialPolicy);
        for (i, (s, dst)) in samples
            .iter()
            .zip(actions.chunks_exact_mut(n.max(1)))
            .enumerate()
        {
            if !s.terminated {
                uniform_joint_action(config.seed, i, &counts, dst);
            }
        }
    } else {
        greedy_actions(q, samples, &ranges, &mut actions)?;
    }
    let mut folds = accumulate_folds(q, samples, &ranges, &fold_of, nfolds, &actions, gamma, cv)?;
    let mut history = History::default();
    let policy_print = |acts: &[usize]| fingerprint(acts.iter().map(|&a| a as u64));
    history.push(policy_print(&actions), !uniform);
    let mut changes = samples.iter().filter(|s| !s.terminated).count();
    let mut new_actions = vec![0usize; samples.len() * n];
    for it in 0..config.max_iterations {
        if it > 0 {
            // Update the folds only where the greedy next action changed.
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
            let cycle = history.push(policy_print(&new_actions), true);
            if cycle.is_some() && config.stop_rule == LspiStopRule::StableOrRelative {
                report.stop = LspiStop::PolicyCycle;
                break;
            }
            // Under the classic rule an unchanged policy leaves A as it is and the solve
            // below is repeated on the same system.
            if changes > 0 {
                let mut by_fold: Vec<Vec<usize>> = vec![Vec::new(); nfolds];
                for &i in &changed {
                    by_fold[sample_fold(i)].push(i);
                }
                // Pieces of each fold's changed samples in parallel; added in piece order.
                let pieces = (shards / nfolds).max(1);
                let jobs: Vec<(usize, &[usize])> = by_fold
                    .iter()
                    .enumerate()
                    .flat_map(|(f, idxs)| {
                        let chunk = idxs.len().div_ceil(pieces).max(1);
                        idxs.chunks(chunk).map(move |c| (f, c))
                    })
                    .collect();
                let qref: &LinearQFunction = q;
                let (acts, new) = (&actions, &new_actions);
                let deltas: Vec<Result<(usize, FoldStats)>> = jobs
                    .par_iter()
                    .map(|&(f, idxs)| {
                        let mut d = folds[f].clone();
                        d.a.fill(0.0);
                        d.d.fill(0.0);
                        d.e.fill(0.0);
                        d.s_next.fill(0.0);
                        delta_dense(qref, samples, idxs, acts, new, gamma, &mut d)?;
                        Ok((f, d))
                    })
                    .collect();
                for d in deltas {
                    let (f, d) = d?;
                    let fold = &mut folds[f];
                    let add = |x: &mut [f64], y: &[f64]| {
                        x.iter_mut().zip(y).for_each(|(a, b)| *a += b);
                    };
                    add(&mut fold.a, &d.a);
                    add(&mut fold.d, &d.d);
                    add(&mut fold.e, &d.e);
                    add(&mut fold.s_next, &d.s_next);
                }
                std::mem::swap(&mut actions, &mut new_actions);
            }
        }
        let total = total_of(&folds);
        let centre = ridge_centre(q, config, &rewards_mean, gamma);
        let (mut r, ridge_errors) = if cv {
            let errs = ridge_errors(&folds, &total, &config.ridge_grid, centre);
            let best = (0..errs.len())
                .min_by(|&a, &b| errs[a].total_cmp(&errs[b]))
                .unwrap_or(0);
            (config.ridge_grid[best], errs)
        } else {
            (config.ridge, Vec::new())
        };
        let mut system: LstdqSystem = total.clone().system();
        if let Some((j, c)) = centre {
            let k = system.num_features();
            let col: Vec<f64> = (0..k).map(|i| total.a[i * k + j]).collect();
            system.shift_rhs(&col, -c);
        }
        let mean = |s: &[f64], w: &[f64], count: usize| {
            s.iter().zip(w).map(|(a, b)| a * b).sum::<f64>() / count.max(1) as f64
        };
        let (sol, accepted) = loop {
            let mut sol = system.solve_in(
                "LSPI",
                || format!("iteration {}", it + 1),
                Ridge::Relative(r),
            )?;
            if let Some((j, c)) = centre {
                sol.weights[j] += c;
            }
            if !config.range_check {
                break (sol, true);
            }
            let (mq, mn) = (
                mean(&total.s, &sol.weights, total.samples),
                mean(&total.s_next, &sol.weights, total.live),
            );
            if range.accepts(mq, if total.live > 0 { mn } else { mq }) {
                break (sol, true);
            }
            match raise_ridge(&mut report, it, r, mq, mn, &range, &config.ridge_grid, cv) {
                Some(next) => r = next,
                None => break (sol, false),
            }
        };
        if !accepted {
            report.stop = LspiStop::FitRejected;
            break;
        }
        let policy_value = mean(&total.s_next, &sol.weights, total.live);
        let stale = history.set_value(policy_value);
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
            ridge: r,
            ridge_errors,
            policy_value,
        });
        if let Some(stop) = stop_after(config, change, norm, stale, false) {
            report.stop = stop;
            break;
        }
    }
    finish(q, &mut report, &history, config)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::basis::{BasisKind, local_basis};
    use crate::elimination::PlanOptions;
    use crate::mdp::{FactoredMdpBuilder, UniformRandomPolicy, collect_samples};
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;

    /// The held-out TD error from a fold's sums equals the sum over its samples computed from
    /// their features, for arbitrary weights.
    #[test]
    fn held_out_error_from_sums_matches_the_samples() {
        let mut b = FactoredMdpBuilder::new(0.9);
        let x: Vec<_> = (0..2)
            .map(|i| b.add_state_var(format!("x{i}"), 3))
            .collect();
        let a: Vec<_> = (0..2).map(|i| b.add_agent(format!("a{i}"), 2)).collect();
        for i in 0..2 {
            let parents = if i == 0 { vec![x[0]] } else { vec![x[0], x[1]] };
            b.set_transition_fn(x[i], parents, vec![a[i]], |s, act, row| {
                let own = *s.last().unwrap();
                row[(own + act[0]) % 3] += 0.7;
                row[(own + 1) % 3] += 0.3;
            })
            .unwrap();
            b.add_reward(
                a[i],
                vec![x[i]],
                vec![a[i]],
                vec![0.0, -0.2, 1.0, 0.8, -1.0, 0.5],
            );
        }
        let mdp = b.build().unwrap();
        let q = LinearQFunction::new(
            local_basis(&mdp, BasisKind::Pair).unwrap(),
            &PlanOptions::default(),
        )
        .unwrap();
        let pi = UniformRandomPolicy::new(vec![2, 2]).unwrap();
        let corpus =
            collect_samples(&mdp, &pi, 20, 10, &mut Xoshiro256PlusPlus::seed_from_u64(2)).unwrap();
        let samples = corpus.samples();
        let n = 2;
        let actions: Vec<usize> = (0..samples.len() * n).map(|i| (i * 7 / 3) % 2).collect();
        let gamma = 0.9;
        let f = accumulate_dense(&q, samples, &actions, gamma, true).unwrap();
        let w: Vec<f64> = (0..q.num_features())
            .map(|i| ((i * 5) % 9) as f64 * 0.1 - 0.3)
            .collect();
        let feat = |x: &[usize], a: &[usize]| {
            let mut f = crate::qfunction::SparseFeatures::default();
            q.features(x, a, &mut f).unwrap();
            f
        };
        let mut direct = 0.0;
        for (i, s) in samples.iter().enumerate() {
            let cur = feat(&s.state, &s.joint_action).dot(&w);
            let next = if s.terminated {
                0.0
            } else {
                feat(&s.next_state, &actions[i * n..(i + 1) * n]).dot(&w)
            };
            direct += (s.reward() + gamma * next - cur).powi(2);
        }
        let from_sums = held_out_error(&f, &w);
        assert!(
            (from_sums - direct).abs() <= 1e-9 * direct.max(1.0),
            "{from_sums} vs {direct}"
        );
        // The feature sums of the range check.
        let s_direct: f64 = samples
            .iter()
            .map(|s| feat(&s.state, &s.joint_action).dot(&w))
            .sum();
        let s_sums: f64 = f.s.iter().zip(&w).map(|(a, b)| a * b).sum();
        assert!((s_direct - s_sums).abs() < 1e-9 * s_direct.abs().max(1.0));
    }
}
