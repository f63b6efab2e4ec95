//! The max pass: max_x Σ_k f_k(x) and a maximising assignment.
//!
//! Forward, each step computes g(outer) = max_v Σ inputs(outer, v) and remembers the maximising
//! v; backward, variables are fixed in reverse elimination order, each to its remembered best
//! response to the variables fixed before it (Guestrin, Lagoudakis & Parr 2002, Section 2).

use super::kernel::{at, at_mut, outer_index, sweep};
use super::plan::{EliminationPlan, Workspace};
use crate::error::Result;

impl EliminationPlan {
    /// Maximises Σ_k f_k(x) over all joint assignments.
    ///
    /// Returns the maximum; one maximising assignment is left in [`Workspace::assignment`].
    /// Ties break deterministically towards the lowest value of each variable, in elimination
    /// order. If every assignment is −∞ the value is −∞ (and the assignment is arbitrary but
    /// deterministic).
    ///
    /// # Errors
    /// [`crate::Error::WorkspaceMismatch`] if `ws` was made by another plan.
    ///
    /// # Complexity
    /// O(Σ combined-table entries × inputs per step); no allocation.
    pub fn max(&self, ws: &mut Workspace) -> Result<f64> {
        self.check(ws)?;
        let Workspace {
            arena,
            argmax,
            counters,
            bases,
            assignment,
            ..
        } = ws;
        let arena = &mut arena[..];
        for s in &self.steps {
            let view = self.view(s);
            let (read, write) = arena.split_at_mut(s.msg_offset);
            let msg = &mut write[..s.msg_len];
            let arg_off = s.msg_offset - self.input_len;
            let args = &mut argmax[arg_off..arg_off + s.msg_len];
            let card = view.card;
            sweep(&view, counters, bases, |o, bases, sv| {
                let mut best = f64::NEG_INFINITY;
                let mut best_x = 0u32;
                for x in 0..card {
                    let mut acc = 0.0;
                    for (&b, &s) in bases.iter().zip(sv) {
                        acc += at(read, b + x * s);
                    }
                    // Branch-free select: random Q-values make this branch unpredictable.
                    let better = acc > best;
                    best_x = if better { x as u32 } else { best_x };
                    best = if better { acc } else { best };
                }
                *at_mut(msg, o) = best;
                *at_mut(args, o) = best_x;
            });
        }
        let mut value: f64 = self.constants.iter().map(|&c| arena[c]).sum();
        value += self
            .roots
            .iter()
            .map(|&r| arena[self.steps[r].msg_offset])
            .sum::<f64>();
        for s in self.steps.iter().rev() {
            let o = outer_index(self, s, assignment);
            assignment[s.var] = argmax[s.msg_offset - self.input_len + o] as usize;
        }
        Ok(value)
    }
}
