//! The loop shared by every pass: visit each assignment of a step's outer scope with the offset
//! of every input table at that assignment (an odometer over precomputed strides).
//!
//! Steps with up to four inputs (almost all of them on sparse coordination graphs) run a copy
//! of the loop specialised for that count, with offsets in registers; larger steps use the same
//! loop over slices.

use super::plan::{EliminationPlan, Input, Step};

/// A step's layout, borrowed from the plan.
pub(super) struct StepView<'p> {
    pub card: usize,
    pub msg_len: usize,
    pub inputs: &'p [Input],
    pub outer_cards: &'p [usize],
    pub strides: &'p [usize],
    pub rewinds: &'p [usize],
    /// Input offsets at every outer index (`msg_len × inputs`), when the step has a map.
    pub map: Option<&'p [u32]>,
}

impl EliminationPlan {
    #[inline(always)]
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
            map: (s.map_start != usize::MAX)
                .then(|| &self.maps[s.map_start..s.map_start + s.msg_len * m]),
        }
    }
}

/// Reads `table[i]` where the plan guarantees `i` is in bounds.
///
/// Every index the passes form is `offset + Σ stride·value` for an input table that the plan
/// placed inside the arena, with values below their cardinalities, so it lies inside that
/// table; the check stays on in debug builds.
#[inline(always)]
pub(super) fn at<T: Copy>(table: &[T], i: usize) -> T {
    debug_assert!(i < table.len());
    // SAFETY: see above: plan-built offsets and strides keep `i` inside `table`.
    unsafe { *table.get_unchecked(i) }
}

/// Mutable counterpart of [`at`], with the same guarantee.
#[inline(always)]
pub(super) fn at_mut<T>(table: &mut [T], i: usize) -> &mut T {
    debug_assert!(i < table.len());
    // SAFETY: as for `at`.
    unsafe { table.get_unchecked_mut(i) }
}

/// Calls `row(o, bases, strides_v)` for every outer index `o` in row-major order, where
/// `bases[k]` is the arena offset of input k at that outer assignment (with the eliminated
/// variable at 0) and `strides_v[k]` the eliminated variable's stride in input k.
#[inline(always)]
pub(super) fn sweep(
    view: &StepView<'_>,
    counters: &mut [usize],
    bases: &mut [usize],
    mut row: impl FnMut(usize, &[usize], &[usize]),
) {
    match view.inputs.len() {
        0 => sweep_fixed::<0>(view, counters, &mut row),
        1 => sweep_fixed::<1>(view, counters, &mut row),
        2 => sweep_fixed::<2>(view, counters, &mut row),
        3 => sweep_fixed::<3>(view, counters, &mut row),
        4 => sweep_fixed::<4>(view, counters, &mut row),
        m => {
            let (bases, sv) = bases.split_at_mut(m);
            let sv = &mut sv[..m];
            for ((b, s), inp) in bases.iter_mut().zip(sv.iter_mut()).zip(view.inputs) {
                *b = inp.offset;
                *s = inp.stride_v;
            }
            odometer(view, counters, bases, sv, &mut row);
        }
    }
}

#[inline(always)]
fn sweep_fixed<const M: usize>(
    view: &StepView<'_>,
    counters: &mut [usize],
    row: &mut impl FnMut(usize, &[usize], &[usize]),
) {
    let mut bases = [0usize; M];
    let mut sv = [0usize; M];
    for k in 0..M {
        bases[k] = view.inputs[k].offset;
        sv[k] = view.inputs[k].stride_v;
    }
    match view.map {
        Some(map) => {
            for (o, offs) in map.chunks_exact(M.max(1)).take(view.msg_len).enumerate() {
                for k in 0..M {
                    bases[k] = offs[k] as usize;
                }
                row(o, &bases, &sv);
            }
            if M == 0 {
                // chunks_exact(1) over an empty map yields nothing: a step without inputs.
                for o in 0..view.msg_len {
                    row(o, &bases, &sv);
                }
            }
        }
        None => odometer(view, counters, &mut bases, &sv, row),
    }
}

#[inline(always)]
fn odometer(
    view: &StepView<'_>,
    counters: &mut [usize],
    bases: &mut [usize],
    sv: &[usize],
    row: &mut impl FnMut(usize, &[usize], &[usize]),
) {
    let m = bases.len();
    let w = view.outer_cards.len();
    let counters = &mut counters[..w];
    counters.fill(0);
    for o in 0..view.msg_len {
        row(o, bases, sv);
        // Advance: the last outer variable fastest.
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

/// Index of the outer assignment read from `assignment` (by variable index) in step `s`'s
/// message, and the offset of every input there (written to `bases`).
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

/// Index of the outer assignment read from `assignment` in step `s`'s message.
#[inline]
pub(super) fn outer_index(plan: &EliminationPlan, s: &Step, assignment: &[usize]) -> usize {
    let vars = &plan.outer_vars[s.outer_start..s.outer_start + s.width];
    let ostr = &plan.outer_strides[s.outer_start..s.outer_start + s.width];
    vars.iter()
        .zip(ostr)
        .map(|(&u, &os)| assignment[u] * os)
        .sum()
}
