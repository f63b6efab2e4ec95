//! LSPI's safeguards, shared by the dense and the Krylov solvers: the uniform first policy,
//! the range check of a fit, and the record of evaluated policies that finds cycles and the
//! best iterate.

use super::{
    LspiConfig, LspiInitialPolicy, LspiReport, LspiSafeguard, LspiStop, LspiStopRule, RidgeCentre,
};
use crate::error::Result;
use crate::qfunction::LinearQFunction;
use crate::rng;

/// Whether the first policy evaluated is the uniform random one.
pub(super) fn starts_uniform(q: &LinearQFunction, config: &LspiConfig) -> bool {
    match config.initial_policy {
        LspiInitialPolicy::UniformRandom => true,
        LspiInitialPolicy::Greedy => false,
        _ => q.weights().iter().all(|&w| w == 0.0),
    }
}

/// The uniform random policy's next joint action of sample `sample` (the same draws on both
/// solvers): agent j's action is draw j of the sample's stream of `seed`.
pub(super) fn uniform_joint_action(seed: u64, sample: usize, counts: &[usize], out: &mut [usize]) {
    for (j, (o, &c)) in out.iter_mut().zip(counts).enumerate() {
        *o = rng::uniform_index(seed, sample as u64, j as u64, c.max(1));
    }
}

/// The centre of the ridge under `config` ([`RidgeCentre`]): the constant feature `j` of `q`
/// and its weight c = r̄ / (1 − γ), r̄ the mean team reward of the corpus; `None` for a ridge
/// centred at zero or a basis without a constant feature.
pub(super) fn ridge_centre(
    q: &LinearQFunction,
    config: &LspiConfig,
    mean_reward: &f64,
    gamma: f64,
) -> Option<(usize, f64)> {
    match config.ridge_centre {
        RidgeCentre::Zero => None,
        _ => q
            .constant_feature()
            .map(|j| (j, mean_reward / (1.0 - gamma)))
            .filter(|(_, c)| c.is_finite()),
    }
}

/// The accepted range of the mean Q-values of a fit (see [`LspiSafeguard::RidgeRaised`]).
#[derive(Clone, Copy, Debug)]
pub(super) struct RangeCheck {
    lo: f64,
    hi: f64,
}

impl RangeCheck {
    /// The range for team rewards between `r_min` and `r_max` and discount `gamma`:
    /// [r_min, r_max] / (1 − γ) without terminal states; with them (`episodic`) a return may
    /// stop after one reward, so the range is [min(r_min, r_min/(1 − γ)),
    /// max(r_max, r_max/(1 − γ))]. Plus a slack of 10% of (r_max − r_min)/(1 − γ).
    pub(super) fn new(r_min: f64, r_max: f64, gamma: f64, episodic: bool) -> Self {
        let h = 1.0 / (1.0 - gamma);
        let slack = 0.1 * (r_max - r_min) * h;
        let (lo, hi) = if episodic {
            (r_min.min(r_min * h), r_max.max(r_max * h))
        } else {
            (r_min * h, r_max * h)
        };
        let (lo, hi) = (lo - slack, hi + slack);
        // Rounding of sums over many samples.
        let eps = 1e-9 * lo.abs().max(hi.abs()).max(1.0);
        RangeCheck {
            lo: lo - eps,
            hi: hi + eps,
        }
    }

    /// From the rewards of a corpus.
    /// From the rewards of a corpus; `episodic` when any of its samples ends in a terminal
    /// state.
    pub(super) fn of_rewards(
        rewards: impl Iterator<Item = f64>,
        gamma: f64,
        episodic: bool,
    ) -> Self {
        let (lo, hi) = rewards.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| {
            (a.min(r), b.max(r))
        });
        if lo.is_finite() && hi.is_finite() {
            RangeCheck::new(lo, hi, gamma, episodic)
        } else {
            RangeCheck {
                lo: f64::NEG_INFINITY,
                hi: f64::INFINITY,
            }
        }
    }

    /// The bounds.
    pub(super) fn bounds(&self) -> (f64, f64) {
        (self.lo, self.hi)
    }

    /// Whether both means lie in the range.
    pub(super) fn accepts(&self, mean_q: f64, mean_next_q: f64) -> bool {
        [mean_q, mean_next_q]
            .iter()
            .all(|m| m.is_finite() && *m >= self.lo && *m <= self.hi)
    }
}

/// After iteration `it` (counting from 0) failed the range check with ridge `r` and mean
/// Q-values `mean_q`, `mean_next_q`: records [`LspiSafeguard::RidgeRaised`] and returns the
/// next ridge of [`raised_ridge`], or records [`LspiSafeguard::RangeCheckFailed`] and returns
/// `None` at the top.
#[allow(clippy::too_many_arguments)]
pub(super) fn raise_ridge(
    report: &mut LspiReport,
    it: usize,
    r: f64,
    mean_q: f64,
    mean_next_q: f64,
    range: &RangeCheck,
    grid: &[f64],
    cross_validated: bool,
) -> Option<f64> {
    let next = raised_ridge(r, grid, cross_validated);
    report.safeguards.push(match next {
        Some(to) => LspiSafeguard::RidgeRaised {
            iteration: it + 1,
            from: r,
            to,
            mean_q,
            mean_next_q,
            bounds: range.bounds(),
        },
        None => LspiSafeguard::RangeCheckFailed { iteration: it + 1 },
    });
    next
}

/// The next relative ridge after `r` failed the range check: the next larger ridge of the grid
/// (cross-validated runs) or ten times `r` (at least 1e-6), up to the largest of the grid and
/// `1.0`; `None` at the top.
pub(super) fn raised_ridge(r: f64, grid: &[f64], cross_validated: bool) -> Option<f64> {
    let top = grid.iter().copied().fold(1.0f64, f64::max);
    let next = if cross_validated {
        grid.iter()
            .copied()
            .filter(|&g| g > r)
            .fold(f64::INFINITY, f64::min)
    } else {
        (10.0 * r).max(1e-6)
    };
    (r < top && next.is_finite()).then_some(next.min(top))
}

/// The policies a run evaluated: per iteration, a fingerprint of its next actions, whether it
/// is the greedy policy of the weights of the iteration before (the uniform first policy is
/// not), and its estimated value once solved by an accepted fit.
#[derive(Debug, Default)]
pub(super) struct History {
    policies: Vec<(u64, bool, Option<f64>)>,
    /// The best estimated value of a greedy policy so far, and the iterations since it.
    best: Option<f64>,
    stale: usize,
}

impl History {
    /// Records the policy of the next iteration; returns the earlier iteration (not the
    /// previous one) that evaluated the same policy, if any: a cycle.
    pub(super) fn push(&mut self, fingerprint: u64, greedy: bool) -> Option<usize> {
        let n = self.policies.len();
        let cycle = self.policies[..n.saturating_sub(1)]
            .iter()
            .position(|p| p.0 == fingerprint && p.1 && greedy);
        self.policies.push((fingerprint, greedy, None));
        cycle
    }

    /// Sets the estimated value of the last policy pushed (its fit passed the range check);
    /// returns how many iterations in a row have not improved on the best greedy policy.
    pub(super) fn set_value(&mut self, value: f64) -> usize {
        if let Some(p) = self.policies.last_mut() {
            p.2 = Some(value);
            if p.1 {
                if self.best.is_none_or(|b| value > b) {
                    self.best = Some(value);
                    self.stale = 0;
                } else {
                    self.stale += 1;
                }
            }
        }
        self.stale
    }

    /// The iteration whose weights to keep: policy j (evaluated by iteration j) is the greedy
    /// policy of iteration j − 1's weights, so the best evaluated greedy policy j ≥ 1 names
    /// iteration j − 1. `None` when no greedy policy was evaluated; else the iteration and the
    /// value of its policy, and the value of the last evaluated policy.
    pub(super) fn best(&self) -> Option<(usize, f64, f64)> {
        let last = self.policies.iter().rev().find_map(|p| p.2)?;
        self.policies
            .iter()
            .enumerate()
            .skip(1)
            .filter(|(_, p)| p.1)
            .filter_map(|(j, p)| p.2.map(|v| (j - 1, v)))
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
            .map(|(j, v)| (j, v, last))
    }
}

/// FNV-1a over a slice of indices: the fingerprint of a policy's next actions on the corpus.
pub(super) fn fingerprint<T: Copy + Into<u64>>(values: impl Iterator<Item = T>) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for v in values {
        h ^= v.into();
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The stop after an iteration, if any: the weights converged under the stop rule
/// (`change` = ‖Δw‖₂, `norm` = ‖w‖₂), or `stale` iterations in a row did no better than the
/// best ([`LspiConfig::patience`], with the default stop rule). `loose` marks an iteration
/// whose solve stopped above its tolerance: neither stop is trusted on it.
pub(super) fn stop_after(
    config: &LspiConfig,
    change: f64,
    norm: f64,
    stale: usize,
    loose: bool,
) -> Option<LspiStop> {
    if loose {
        None
    } else if config
        .stop_rule
        .converged(change, norm, config.weight_tolerance)
    {
        Some(LspiStop::WeightsConverged)
    } else if config.patience > 0
        && stale >= config.patience
        && config.stop_rule == LspiStopRule::StableOrRelative
    {
        Some(LspiStop::NoImprovement)
    } else {
        None
    }
}

/// The record of [`LspiSafeguard::BestIterateKept`] for keeping iteration `kept` (counting from
/// 0) out of `total`, or `None` when it is the last one.
pub(super) fn best_kept(kept: usize, total: usize, value: f64, last: f64) -> Option<LspiSafeguard> {
    (kept + 1 != total).then_some(LspiSafeguard::BestIterateKept {
        iteration: kept + 1,
        policy_value: value,
        last_policy_value: last,
    })
}

/// Ends a run: on a cycle, at the iteration budget, on a patience stop or a rejected fit, with
/// [`LspiConfig::keep_best`], leaves the best iterate's weights in `q` (see
/// [`LspiSafeguard::BestIterateKept`]); records which iteration was kept. The last iterate's
/// own greedy policy is never evaluated; at the iteration budget, when the best evaluated
/// policy is the last one, the last weights (its improvement step) are kept.
pub(super) fn finish(
    q: &mut LinearQFunction,
    report: &mut LspiReport,
    history: &History,
    config: &LspiConfig,
) -> Result<()> {
    let total = report.iterations.len();
    report.kept = total.saturating_sub(1);
    let unsettled = matches!(
        report.stop,
        LspiStop::PolicyCycle
            | LspiStop::MaxIterations
            | LspiStop::NoImprovement
            | LspiStop::FitRejected
    );
    if config.keep_best
        && unsettled
        && let Some((j, value, last)) = history.best()
        && j < total
        && !(report.stop == LspiStop::MaxIterations && j + 2 == total)
    {
        q.set_weights(&report.iterations[j].weights)?;
        report.kept = j;
        if let Some(s) = best_kept(j, total, value, last) {
            report.safeguards.push(s);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_check_accepts_the_reward_range() {
        let r = RangeCheck::new(-2.0, 0.0, 0.9, false);
        let (lo, hi) = r.bounds();
        assert!((lo + 20.0 + 2.0).abs() < 1e-6 && (hi - 2.0).abs() < 1e-6);
        assert!(r.accepts(-19.0, -1.0));
        assert!(!r.accepts(5.0, -1.0));
        assert!(!r.accepts(-1.0, f64::NAN));
        // A cost-only episodic task: r ≡ −1, a return may stop after one step, so Q ∈ [−10, −1].
        let e = RangeCheck::new(-1.0, -1.0, 0.9, true);
        assert!(e.accepts(-10.0, -1.0) && e.accepts(-1.0, -1.0));
        assert!(!RangeCheck::new(-1.0, -1.0, 0.9, false).accepts(-1.0, -1.0));
        assert!(!e.accepts(0.5, -1.0));
    }

    #[test]
    fn ridges_rise_along_the_grid_or_tenfold() {
        let grid = [1e-4, 1e-2, 1.0];
        assert_eq!(raised_ridge(1e-4, &grid, true), Some(1e-2));
        assert_eq!(raised_ridge(1.0, &grid, true), None);
        assert_eq!(raised_ridge(0.01, &grid, false), Some(0.1));
        assert_eq!(raised_ridge(0.0, &grid, false), Some(1e-6));
    }

    #[test]
    fn history_finds_cycles_and_the_best_iterate() {
        let mut h = History::default();
        assert_eq!(h.push(1, false), None); // uniform first policy
        h.set_value(-5.0);
        assert_eq!(h.push(2, true), None);
        h.set_value(-1.0);
        assert_eq!(h.push(3, true), None);
        h.set_value(-3.0);
        // Policy 2 again: a cycle back to iteration 1.
        assert_eq!(h.push(2, true), Some(1));
        // Best: policy 1 (value −1), the greedy policy of iteration 0's weights.
        assert_eq!(h.best(), Some((0, -1.0, -3.0)));
    }
}
