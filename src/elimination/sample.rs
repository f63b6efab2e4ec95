//! The sample pass: exact independent draws from p(x) ∝ exp(β Σ_k f_k(x)).
//!
//! The forward sum messages summarise, for each step, the total weight of every completion of
//! the variables eliminated before it. Drawing variables in reverse elimination order, each from
//! its step's combined table conditioned on the variables already drawn, therefore yields an
//! exact sample (the chain rule along the elimination tree).

use rand::Rng;

use super::kernel::bases_at;
use super::plan::{EliminationPlan, SumState, Workspace};
use super::sum_product::{HUB_INPUTS, combine_tracked, mul_tracked};
use crate::error::{Error, Result};

/// A uniform draw in [0, 1) from the top 53 bits of one `u64`: portable and value-stable.
pub(crate) fn uniform01<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Index drawn with probability proportional to `weights` (non-negative, positive sum).
pub(super) fn pick(weights: &[f64], total: f64, u: f64) -> usize {
    let target = u * total;
    let mut acc = 0.0;
    let mut last_positive = 0;
    for (i, &w) in weights.iter().enumerate() {
        if w > 0.0 {
            acc += w;
            last_positive = i;
            if target < acc {
                return i;
            }
        }
    }
    last_positive // rounding left target at the very end
}

impl EliminationPlan {
    /// Draws one exact sample from p(x) ∝ exp(β Σ_k f_k(x)); returns it (by variable index).
    ///
    /// The forward pass is run only when the factor values or `beta` changed since the last sum
    /// pass, so repeated calls cost only the backward draw: O(Σ_steps card × inputs) and one
    /// uniform number per variable.
    ///
    /// # Errors
    /// [`Error::InvalidBeta`], [`Error::WorkspaceMismatch`], and [`Error::Infeasible`] when
    /// every assignment has −∞ log-potential.
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::{CoordinationGraph, Factor, VarId};
    /// use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
    /// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
    /// let f = Factor::new(vec![VarId::new(0)], vec![2], vec![0.0, f64::NEG_INFINITY])?;
    /// let graph = CoordinationGraph::new(vec![2], vec![f])?;
    /// let plan = EliminationPlan::new(&graph, &PlanOptions::default())?;
    /// let mut ws = plan.workspace();
    /// let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    /// assert_eq!(plan.sample(&mut ws, 1.0, &mut rng)?, &[0]);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn sample<'w, R: Rng + ?Sized>(
        &self,
        ws: &'w mut Workspace,
        beta: f64,
        rng: &mut R,
    ) -> Result<&'w [usize]> {
        let ln_z = self.ln_partition(ws, beta)?;
        if ln_z == f64::NEG_INFINITY {
            return Err(Error::Infeasible);
        }
        let linear = matches!(ws.sum_state, SumState::Linear { .. });
        let Workspace {
            sum_arena,
            sample,
            bases,
            row,
            row_exp,
            ..
        } = ws;
        for s in self.steps.iter().rev() {
            bases_at(self, s, sample, bases);
            let inputs = self.step_inputs(s);
            let w = &mut row[..s.card];
            let mut total = 0.0;
            if linear && s.num_inputs > HUB_INPUTS {
                // Exponent tracking, as in the forward pass of a hub step.
                let we = &mut row_exp[..s.card];
                for (x, (wx, e)) in w.iter_mut().zip(we.iter_mut()).enumerate() {
                    (*wx, *e) = (1.0, 0);
                    for (inp, &b) in inputs.iter().zip(bases.iter()) {
                        mul_tracked(wx, e, sum_arena[b + x * inp.stride_v]);
                    }
                }
                total = combine_tracked(w, we).0;
            } else if linear {
                for (x, wx) in w.iter_mut().enumerate() {
                    let mut p = 1.0;
                    for (inp, &b) in inputs.iter().zip(bases.iter()) {
                        p *= sum_arena[b + x * inp.stride_v];
                    }
                    *wx = p;
                    total += p;
                }
            } else {
                let mut m = f64::NEG_INFINITY;
                for (x, wx) in w.iter_mut().enumerate() {
                    let mut l = 0.0;
                    for (inp, &b) in inputs.iter().zip(bases.iter()) {
                        l += sum_arena[b + x * inp.stride_v];
                    }
                    *wx = l;
                    m = m.max(l);
                }
                for wx in w.iter_mut() {
                    *wx = (*wx - m).exp();
                    total += *wx;
                }
            }
            sample[s.var] = pick(w, total, uniform01(rng));
        }
        Ok(sample)
    }
}
