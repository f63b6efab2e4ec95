//! The loop shared by every pass: visit each assignment of a step's outer scope with the offset
//! of every input table at that assignment (an odometer over precomputed strides).

use super::plan::{EliminationPlan, Input, Step};

/// A step's layout, borrowed from the plan.
pub(super) struct StepView<'p> {
    pub card: usize,
    pub msg_len: usize,
    pub inputs: &'p [Input],
    pub outer_cards: &'p [usize],
    pub strides: &'p [usize],
    pub rewinds: &'p [usize],
}

impl EliminationPlan {
    pub(super) fn view(&self, s: &Step) -> StepView<'_> {
        let m = s.num_inputs;
        let block = s.strides_start..s.strides_start + s.width * m;
        StepView {
            card: s.card,
            msg_len: s.msg_len,
            inputs: self.step_inputs(s),
            outer_cards: &self.outer_cards[s.outer_start..s.outer_start + s.width],
            strides: &self.strides[block.clone()],
            rewinds: &self.rewinds[block],
        }
    }
}

/// Calls `row(o, bases)` for every outer index `o` in row-major order, where `bases[k]` is the
/// arena offset of input k at that outer assignment (with the eliminated variable at 0).
#[inline(always)]
pub(super) fn sweep(
    view: &StepView<'_>,
    counters: &mut [usize],
    bases: &mut [usize],
    mut row: impl FnMut(usize, &[usize]),
) {
    let m = view.inputs.len();
    let w = view.outer_cards.len();
    let bases = &mut bases[..m];
    for (b, inp) in bases.iter_mut().zip(view.inputs) {
        *b = inp.offset;
    }
    let counters = &mut counters[..w];
    counters.fill(0);
    for o in 0..view.msg_len {
        row(o, bases);
        // Advance the odometer: the last outer variable fastest.
        let mut j = w;
        while j > 0 {
            j -= 1;
            counters[j] += 1;
            if counters[j] < view.outer_cards[j] {
                for (b, st) in bases.iter_mut().zip(&view.strides[j * m..(j + 1) * m]) {
                    *b += st;
                }
                break;
            }
            counters[j] = 0;
            for (b, rw) in bases.iter_mut().zip(&view.rewinds[j * m..(j + 1) * m]) {
                *b -= rw;
            }
        }
    }
}

/// Offsets of every input at the outer assignment read from `assignment` (by variable index).
#[inline]
pub(super) fn bases_at(
    plan: &EliminationPlan,
    s: &Step,
    assignment: &[usize],
    bases: &mut [usize],
) -> usize {
    let view = plan.view(s);
    let m = s.num_inputs;
    for (b, inp) in bases[..m].iter_mut().zip(view.inputs) {
        *b = inp.offset;
    }
    let vars = &plan.outer_vars[s.outer_start..s.outer_start + s.width];
    let ostr = &plan.outer_strides[s.outer_start..s.outer_start + s.width];
    let mut o = 0;
    for (j, (&u, &os)) in vars.iter().zip(ostr).enumerate() {
        let x = assignment[u];
        o += x * os;
        for (b, st) in bases[..m].iter_mut().zip(&view.strides[j * m..(j + 1) * m]) {
            *b += x * st;
        }
    }
    o
}
