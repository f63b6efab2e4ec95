//! The flattened evaluation program of a [`LinearQFunction`](super::LinearQFunction).
//!
//! Conditioning a state visits every block, and each visit is only a few loads and
//! multiply-adds; walking the basis's nested vectors (block → scope → strides → kind → table)
//! made the pointer chasing, not the arithmetic, the cost. Compiled once, each indicator or table
//! block becomes one fixed-size [`Step`] over flat arrays: its row in the weights or in one
//! shared values arena is a sum of `state[var] · stride` terms, and its entry for a joint action
//! adds `action[agent] · stride` terms. Custom blocks keep their closure and are evaluated
//! through the basis.

use crate::basis::{Basis, BlockKind};

/// How a compiled block reads its features.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum StepKind {
    /// One weight per scope entry: the entry's weight is the block's value.
    Indicator,
    /// `k` values per scope entry in the values arena, dotted with the block's weights. The
    /// arena stores each state's row feature-major (`[f · |A| + a]`), so that conditioning is
    /// k short axpys over the action entries rather than |A| dot products, followed by the
    /// |A| squared norms ‖φ‖² that a TD step needs.
    Tables,
    /// A closure: evaluated through the basis.
    Custom,
    /// Real functions g of the observation (`k` = m of them), one copy per joint action:
    /// the features of action entry a are `weights + a · k ..`.
    Real,
}

/// One block, compiled.
#[derive(Clone, Copy, Debug)]
pub(super) struct Step {
    pub(super) kind: StepKind,
    /// First feature (weight) of the block.
    pub(super) weights: usize,
    /// Number of features.
    pub(super) k: usize,
    /// Number of joint actions of the block's agent scope.
    pub(super) action_entries: usize,
    /// Start of the block's table in the values arena (tables blocks).
    pub(super) values: usize,
    /// The fixed-size kernel of a TD sweep for (k, |A|) (see `td::sweep_shape`).
    pub(super) shape: u8,
    /// `terms[state_terms.0..state_terms.1]`: the state part of the row offset.
    state_terms: (usize, usize),
    /// `terms[state_terms.1..action_end]`: the action part of the entry offset.
    action_end: usize,
}

/// All blocks of a basis, compiled (one step per block, in block order).
#[derive(Clone, Debug)]
pub(super) struct Program {
    pub(super) steps: Vec<Step>,
    /// (variable or agent index, stride in units of the block's storage).
    terms: Vec<(usize, usize)>,
    /// The tables blocks' values, concatenated.
    pub(super) values: Vec<f64>,
}

impl Program {
    /// Compiles `basis`, whose block `k` has its first feature at `offsets[k]`.
    pub(super) fn new(basis: &Basis, offsets: &[usize]) -> Self {
        let mut steps = Vec::with_capacity(basis.blocks().len());
        let mut terms = Vec::new();
        let mut values = Vec::new();
        for (b, &weights) in basis.blocks().iter().zip(offsets) {
            let ae = b.action_entries();
            // Units of a state row: |A| weights (indicator), or |A| · k values and |A| squared
            // norms ‖φ‖² (tables).
            let (kind, k, row_len) = match b.kind() {
                BlockKind::Indicator => (StepKind::Indicator, b.num_features(), ae),
                BlockKind::Tables { num_features, .. } => {
                    (StepKind::Tables, *num_features, ae * (num_features + 1))
                }
                BlockKind::Real { features, .. } => (StepKind::Real, features.len(), 0),
                _ => (StepKind::Custom, b.num_features(), 0),
            };
            let start = terms.len();
            if kind != StepKind::Custom {
                // Row offset of state index s: s · row_len; the entry offset adds a.
                for (v, s) in b.state_scope().iter().zip(b.state_strides()) {
                    terms.push((v.index(), s * row_len));
                }
            }
            let mid = terms.len();
            if kind != StepKind::Custom {
                for (a, s) in b.agent_scope().iter().zip(b.action_strides()) {
                    terms.push((a.index(), *s));
                }
            }
            let values_start = values.len();
            if let BlockKind::Tables { values: v, .. } = b.kind() {
                // Transpose each state's (action, feature) rows to (feature, action), then
                // append each action's ‖φ‖².
                for s in 0..b.state_entries() {
                    let row = &v[s * ae * k..(s + 1) * ae * k];
                    for f in 0..k {
                        values.extend((0..ae).map(|a| row[a * k + f]));
                    }
                    values.extend(
                        (0..ae).map(|a| row[a * k..(a + 1) * k].iter().map(|v| v * v).sum::<f64>()),
                    );
                }
            }
            steps.push(Step {
                kind,
                weights,
                k,
                action_entries: ae,
                values: values_start,
                shape: super::td::sweep_shape(k, ae),
                state_terms: (start, mid),
                action_end: terms.len(),
            });
        }
        Program {
            steps,
            terms,
            values,
        }
    }

    /// Offset of the state's row: for an indicator block, of its weights for every action
    /// entry; for a tables block, of its `|A| · k` values in the arena (from `step.values`).
    #[inline]
    pub(super) fn row(&self, step: &Step, state: &[usize]) -> usize {
        self.terms[step.state_terms.0..step.state_terms.1]
            .iter()
            .map(|&(v, s)| state[v] * s)
            .sum()
    }

    /// Offset of the joint action's entry within the row.
    #[inline]
    pub(super) fn entry(&self, step: &Step, action: &[usize]) -> usize {
        self.terms[step.state_terms.1..step.action_end]
            .iter()
            .map(|&(a, s)| action[a] * s)
            .sum()
    }
}

/// `table[a] += Σ_f w[f] · rows[f · |A| + a]` for a feature-major row block (`|A|` =
/// `table.len()`), summing each entry in feature order. The common widths are unrolled into
/// register accumulators.
#[inline]
pub(super) fn add_weighted_rows(table: &mut [f64], w: &[f64], rows: &[f64]) {
    #[inline(always)]
    fn fixed<const A: usize>(table: &mut [f64], w: &[f64], rows: &[f64]) {
        let mut acc = [0.0; A];
        for (wf, row) in w.iter().zip(rows.chunks_exact(A)) {
            for (acc, v) in acc.iter_mut().zip(row) {
                *acc += wf * v;
            }
        }
        for (t, acc) in table.iter_mut().zip(acc) {
            *t += acc;
        }
    }
    match table.len() {
        1 => fixed::<1>(table, w, rows),
        2 => fixed::<2>(table, w, rows),
        4 => fixed::<4>(table, w, rows),
        8 => fixed::<8>(table, w, rows),
        ae => {
            for (a, t) in table.iter_mut().enumerate() {
                *t += w
                    .iter()
                    .zip(rows[a..].iter().step_by(ae))
                    .map(|(w, v)| w * v)
                    .sum::<f64>();
            }
        }
    }
}
