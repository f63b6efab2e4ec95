//! Sparse softmax scores ∇_w ln π(a|x) = β (φ(x, a) − E_π[φ(x, ·)]) for policy gradient:
//! one conditioning, one sum pass with marginals and one draw per step.
//!
//! Only the blocks that read an action have a non-zero score (a state-only feature is the same
//! for every action, so its two terms cancel), and an indicator block's score is non-zero only
//! in the row of the current local state: its `action entries` features. The score of a step
//! is therefore stored as one segment per scored block — a start (which varies with the state)
//! and a fixed length — so its size is Σ over blocks of their action entries (indicator
//! blocks) or features (tables, custom), not the number of features k.

use rand::Rng;

use super::program::StepKind;
use super::{LinearQFunction, QWorkspace, real_values};
use crate::basis::BlockKind;
use crate::basis::Obs;
use crate::error::Result;
use crate::graph::FactorId;

/// Where each scored block's segment lies in a step's stored score (see the module docs).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ScoreLayout {
    /// (block, group) of every block that reads an action and has features, group by group
    /// (so there are never more segments than values).
    blocks: Vec<(usize, usize)>,
    /// Start of each scored block's segment in a step's values, and the total at the end.
    offsets: Vec<usize>,
    /// Maximal runs of consecutive segments of one length: (first segment, segments, length).
    /// The products loop over a run with its length known (see [`SparseScore::dot`]).
    runs: Vec<(usize, usize, usize)>,
}

impl ScoreLayout {
    /// Segments per step (one start each).
    pub(crate) fn segments(&self) -> usize {
        self.blocks.len()
    }

    /// Values per step.
    pub(crate) fn len(&self) -> usize {
        self.offsets.last().copied().unwrap_or(0)
    }

    /// One segment of `k` values (dense scores; for tests).
    #[cfg(test)]
    pub(crate) fn dense(k: usize) -> Self {
        Self::new(vec![(0, 0)], vec![0, k])
    }

    /// The layout of these blocks' segments (`offsets`: each start, then the total), its runs
    /// of equal lengths found.
    fn new(blocks: Vec<(usize, usize)>, offsets: Vec<usize>) -> Self {
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        for (i, w) in offsets.windows(2).enumerate() {
            let len = w[1] - w[0];
            match runs.last_mut() {
                Some((_, count, l)) if *l == len => *count += 1,
                _ => runs.push((i, 1, len)),
            }
        }
        ScoreLayout {
            blocks,
            offsets,
            runs,
        }
    }
}

/// Σ over a run's segments (`values`: `starts.len()` segments of `L` values) of each
/// segment's ψ · v, the segment of index `first + j` added into `acc[(first + j) mod 4]`; each
/// segment sums its terms in order, from 0.
#[inline(always)]
fn run_dot<const L: usize>(
    values: &[f64],
    starts: &[usize],
    v: &[f64],
    first: usize,
    acc: &mut [f64; 4],
) {
    let seg_dot = |j: usize| {
        let (seg, x) = (&values[j * L..j * L + L], &v[starts[j]..starts[j] + L]);
        let mut s = 0.0;
        for t in 0..L {
            s += seg[t] * x[t];
        }
        s
    };
    let n = starts.len();
    let mut j = 0;
    while j < n && (first + j) & 3 != 0 {
        acc[(first + j) & 3] += seg_dot(j);
        j += 1;
    }
    // Four segments at a time into four named sums (an indexed sum kept `acc` in memory:
    // each segment then waited on the previous one's store).
    let [mut a0, mut a1, mut a2, mut a3] = *acc;
    while j + 4 <= n {
        a0 += seg_dot(j);
        a1 += seg_dot(j + 1);
        a2 += seg_dot(j + 2);
        a3 += seg_dot(j + 3);
        j += 4;
    }
    *acc = [a0, a1, a2, a3];
    while j < n {
        acc[(first + j) & 3] += seg_dot(j);
        j += 1;
    }
}

/// y += c ψ over a run's segments (as [`run_dot`]).
#[inline(always)]
fn run_add<const L: usize>(values: &[f64], starts: &[usize], c: f64, y: &mut [f64]) {
    for (seg, &start) in values.chunks_exact(L).zip(starts) {
        let y = &mut y[start..start + L];
        for t in 0..L {
            y[t] += c * seg[t];
        }
    }
}

/// One step's score: `values` laid out by a [`ScoreLayout`], segment i covering the features
/// `starts[i] ..` (as many as the segment's values).
#[derive(Clone, Copy, Debug)]
pub(crate) struct SparseScore<'a> {
    /// First feature of each segment.
    pub(crate) starts: &'a [usize],
    /// The segments' values, concatenated.
    pub(crate) values: &'a [f64],
}

impl SparseScore<'_> {
    /// ψ · v.
    pub(crate) fn dot(&self, layout: &ScoreLayout, v: &[f64]) -> f64 {
        // Four partial sums, segment i into sum i mod 4: independent addition chains (one
        // chain's latency bounded the loop), in a fixed order. Each run of equal-length
        // segments loops with its length known at compile time where it is a common one
        // (the same sums in the same order as the general loop).
        let mut acc = [0.0; 4];
        for &(first, count, len) in &layout.runs {
            let at = layout.offsets[first];
            let values = &self.values[at..at + count * len];
            let starts = &self.starts[first..first + count];
            match len {
                1 => run_dot::<1>(values, starts, v, first, &mut acc),
                2 => run_dot::<2>(values, starts, v, first, &mut acc),
                3 => run_dot::<3>(values, starts, v, first, &mut acc),
                4 => run_dot::<4>(values, starts, v, first, &mut acc),
                6 => run_dot::<6>(values, starts, v, first, &mut acc),
                8 => run_dot::<8>(values, starts, v, first, &mut acc),
                9 => run_dot::<9>(values, starts, v, first, &mut acc),
                _ => {
                    for (j, (seg, &start)) in values.chunks_exact(len).zip(starts).enumerate() {
                        let mut s = 0.0;
                        for (p, x) in seg.iter().zip(&v[start..start + len]) {
                            s += p * x;
                        }
                        acc[(first + j) & 3] += s;
                    }
                }
            }
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3])
    }

    /// y += c ψ.
    pub(crate) fn add_to(&self, layout: &ScoreLayout, c: f64, y: &mut [f64]) {
        for &(first, count, len) in &layout.runs {
            let at = layout.offsets[first];
            let values = &self.values[at..at + count * len];
            let starts = &self.starts[first..first + count];
            match len {
                1 => run_add::<1>(values, starts, c, y),
                2 => run_add::<2>(values, starts, c, y),
                3 => run_add::<3>(values, starts, c, y),
                4 => run_add::<4>(values, starts, c, y),
                6 => run_add::<6>(values, starts, c, y),
                8 => run_add::<8>(values, starts, c, y),
                9 => run_add::<9>(values, starts, c, y),
                _ => {
                    for (seg, &start) in values.chunks_exact(len).zip(starts) {
                        for (y, p) in y[start..start + len].iter_mut().zip(seg) {
                            *y += c * p;
                        }
                    }
                }
            }
        }
    }

    /// ‖ψ‖².
    pub(crate) fn squared_norm(&self) -> f64 {
        self.values.iter().map(|p| p * p).sum()
    }
}

impl LinearQFunction {
    /// The layout of this Q-function's sparse scores.
    pub(crate) fn score_layout(&self) -> ScoreLayout {
        let mut blocks = Vec::new();
        let mut offsets = vec![0];
        for (g, group) in self.groups.iter().enumerate() {
            for &k in &group.blocks {
                let st = &self.program.steps[k];
                let len = match st.kind {
                    StepKind::Indicator => st.action_entries,
                    StepKind::Tables | StepKind::Custom => st.k,
                    // Every joint action's copy of g: E_π moves them all.
                    StepKind::Real => st.k * st.action_entries,
                };
                // A block of no features has no score (and no segment).
                if len > 0 {
                    blocks.push((k, g));
                    offsets.push(offsets.last().copied().unwrap_or(0) + len);
                }
            }
        }
        ScoreLayout::new(blocks, offsets)
    }

    /// Draws a ~ π(·|x) ∝ exp(β Q(x, a)) (left in [`QWorkspace::action`]), writes its score
    /// β (φ(x, a) − E_π[φ(x, ·)]) into `starts` / `values` (laid out by `layout`, which must
    /// be this Q-function's [`score_layout`](Self::score_layout)) and returns the entropy
    /// H(π(·|x)) = ln Z − β E_π[Q(x, ·)].
    ///
    /// The draw consumes the same random numbers and gives the same action as
    /// [`sample_action`](Self::sample_action), and the values equal those of
    /// [`crate::learn::policy_gradient::score_function`] on the same segments.
    ///
    /// # Errors
    /// As [`LinearQFunction::sample_action`].
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn sample_with_score<R: Rng + ?Sized>(
        &self,
        ws: &mut QWorkspace,
        x: Obs<'_>,
        beta: f64,
        rng: &mut R,
        layout: &ScoreLayout,
        starts: &mut [usize],
        values: &mut [f64],
    ) -> Result<f64> {
        let state = x.d;
        self.plan.check(&ws.elim)?;
        self.check_state(x)?;
        let c = self.condition(ws, x);
        // Marginals first: the draw reuses their forward messages (same numbers, same action).
        let ln_z = self.plan.marginals(&mut ws.elim, beta)? + beta * c;
        let a = self.plan.sample(&mut ws.elim, beta, rng)?;
        ws.action.copy_from_slice(a);
        let prog = &self.program;
        let mut expected_q = 0.0;
        for (i, &(k, g)) in layout.blocks.iter().enumerate() {
            let st = &prog.steps[k];
            let ae = st.action_entries;
            let seg = &mut values[layout.offsets[i]..layout.offsets[i + 1]];
            let p = ws.elim.sorted_marginal(FactorId::new(g));
            match st.kind {
                StepKind::Indicator => {
                    let start = st.weights + prog.row(st, state);
                    starts[i] = start;
                    for ((o, pa), w) in seg.iter_mut().zip(p).zip(&self.weights[start..]) {
                        expected_q += pa * w;
                        *o = pa * -beta;
                    }
                    seg[prog.entry(st, &ws.action)] += beta;
                }
                StepKind::Tables => {
                    starts[i] = st.weights;
                    let r = st.values + prog.row(st, state);
                    let rows = &prog.values[r..r + ae * st.k];
                    let w = &self.weights[st.weights..st.weights + st.k];
                    for ((o, row), w) in seg.iter_mut().zip(rows.chunks_exact(ae)).zip(w) {
                        let e: f64 = p.iter().zip(row).map(|(pa, v)| pa * v).sum();
                        expected_q += e * w;
                        *o = e * -beta;
                    }
                    let e = r + prog.entry(st, &ws.action);
                    for (f, o) in seg.iter_mut().enumerate() {
                        *o += beta * prog.values[e + f * ae];
                    }
                }
                StepKind::Custom => {
                    starts[i] = st.weights;
                    let b = &self.basis.blocks()[k];
                    let BlockKind::Custom { f, .. } = b.kind() else {
                        continue;
                    };
                    seg.fill(0.0);
                    let sb = &mut ws.state_buf[..b.state_scope().len()];
                    b.gather_state(state, sb);
                    let fb = &mut ws.feat_buf[..st.k];
                    b.for_each_action(&mut ws.action_buf, |a, av| {
                        (f.0)(sb, av, fb);
                        for (o, v) in seg.iter_mut().zip(fb.iter()) {
                            *o += p[a] * v;
                        }
                    });
                    let w = &self.weights[st.weights..st.weights + st.k];
                    for (o, w) in seg.iter_mut().zip(w) {
                        expected_q += *o * w;
                        *o *= -beta;
                    }
                    let av = &mut ws.action_buf[..b.agent_scope().len()];
                    b.gather_action(&ws.action, av);
                    (f.0)(sb, av, fb);
                    for (o, v) in seg.iter_mut().zip(fb.iter()) {
                        *o += beta * v;
                    }
                }
                StepKind::Real => {
                    starts[i] = st.weights;
                    let b = &self.basis.blocks()[k];
                    let g = real_values(b, x.r, &mut ws.real_buf, &mut ws.feat_buf);
                    let m = st.k;
                    let w = &self.weights[st.weights..st.weights + m * ae];
                    for ((o, pa), wa) in seg.chunks_exact_mut(m).zip(p).zip(w.chunks_exact(m)) {
                        for ((o, v), w) in o.iter_mut().zip(g).zip(wa) {
                            expected_q += pa * v * w;
                            *o = pa * v * -beta;
                        }
                    }
                    let a = prog.entry(st, &ws.action);
                    for (o, v) in seg[a * m..(a + 1) * m].iter_mut().zip(g) {
                        *o += beta * v;
                    }
                }
            }
        }
        // The state-only blocks: E_π of a per-state constant is the constant.
        expected_q += c;
        Ok(ln_z - beta * expected_q)
    }
}

#[cfg(test)]
mod tests {
    use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};

    use super::*;
    use crate::basis::{Basis, CustomFeatures, RbfGrid, RealFeatures, StateParts};
    use crate::elimination::PlanOptions;
    use crate::learn::policy_gradient::score_function;
    use crate::mdp::{AgentId, StateVar};
    use crate::qfunction::SparseFeatures;

    /// Every block kind (indicator, tables, custom, a table of no features, state-only) on
    /// three agents: the sparse score scattered into a dense vector equals `score_function`'s
    /// dense score, the draw equals `sample_action`'s on the same random numbers, and the entropy equals
    /// ln Z − β E_π[Q] computed by brute force over the joint actions.
    #[test]
    fn sparse_scores_equal_the_dense_score_and_the_same_draw() {
        let (a0, a1, a2) = (AgentId::new(0), AgentId::new(1), AgentId::new(2));
        let (x0, x1) = (StateVar::new(0), StateVar::new(1));
        let mut basis = Basis::with_real_inputs(vec![3, 2], 2, vec![2, 3, 2]).unwrap();
        let rbf = RealFeatures::rbf(RbfGrid {
            low: vec![0.0, 0.0],
            high: vec![1.0, 1.0],
            centres: vec![2, 3],
            width: 0.7,
            normalized: true,
        })
        .unwrap();
        let tables: Vec<f64> = (0..3 * 2 * 3 * 2)
            .map(|i| ((i * 7 % 11) as f64) / 5.0 - 1.0)
            .collect();
        basis
            .add_indicator("ind", a0, vec![x0], vec![a0, a1])
            .unwrap()
            .add_tables(
                "tab",
                a1,
                vec![x1],
                vec![a1, a2],
                2,
                tables[..2 * 6 * 2].to_vec(),
            )
            .unwrap()
            .add_custom(
                "cus",
                a2,
                vec![x0, x1],
                vec![a2],
                2,
                CustomFeatures::new(|x, a, out| {
                    out[0] = (x[0] + 2 * a[0]) as f64 * 0.3;
                    out[1] = (x[1] as f64 - a[0] as f64).sin();
                }),
            )
            .unwrap()
            .add_tables("empty", a2, vec![], vec![a2, a0], 0, Vec::new())
            .unwrap()
            .add_indicator("state", a1, vec![x0], vec![])
            .unwrap()
            .add_real("real", a1, vec![1, 0], vec![a0, a1], rbf.clone())
            .unwrap()
            .add_real("real state", a2, vec![0, 1], vec![], rbf)
            .unwrap()
            .add_constant("c", a0)
            .unwrap();
        let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
        let k = q.num_features();
        let mut wrng = Xoshiro256PlusPlus::seed_from_u64(3);
        let w: Vec<f64> = (0..k).map(|_| wrng.random::<f64>() * 2.0 - 1.0).collect();
        q.set_weights(&w).unwrap();
        let layout = q.score_layout();
        assert!(layout.len() < k, "{} of {k}", layout.len());
        let (mut ws, mut ws2) = (q.workspace(), q.workspace());
        let mut starts = vec![0; layout.segments()];
        let mut values = vec![0.0; layout.len()];
        let (mut dense, mut sparse) = (vec![0.0; k], vec![0.0; k]);
        let mut phi = SparseFeatures::default();
        let beta = 1.7;
        for (i, d) in [[0, 0], [1, 1], [2, 0], [2, 1]].iter().enumerate() {
            let state = &StateParts {
                discrete: d.to_vec(),
                real: vec![0.2 * i as f64, 0.9 - 0.3 * i as f64],
            };
            let (mut r1, mut r2) = (
                Xoshiro256PlusPlus::seed_from_u64(i as u64),
                Xoshiro256PlusPlus::seed_from_u64(i as u64),
            );
            let h = q
                .sample_with_score(
                    &mut ws,
                    Obs::of(state),
                    beta,
                    &mut r1,
                    &layout,
                    &mut starts,
                    &mut values,
                )
                .unwrap();
            let a = q
                .sample_action(&mut ws2, state, beta, &mut r2)
                .unwrap()
                .to_vec();
            assert_eq!(ws.action(), &a[..]);
            score_function(&q, &mut ws2, state, &a, beta, &mut phi, &mut dense).unwrap();
            sparse.fill(0.0);
            SparseScore {
                starts: &starts,
                values: &values,
            }
            .add_to(&layout, 1.0, &mut sparse);
            for (d, s) in dense.iter().zip(&sparse) {
                assert!((d - s).abs() < 1e-12, "{dense:?} {sparse:?}");
            }
            // Entropy by brute force over the 12 joint actions.
            let mut qs = Vec::new();
            for a0 in 0..2 {
                for a1 in 0..3 {
                    for a2 in 0..2 {
                        qs.push(q.value(state, &[a0, a1, a2]).unwrap());
                    }
                }
            }
            let m = qs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let z: f64 = qs.iter().map(|v| (beta * (v - m)).exp()).sum();
            let entropy: f64 = -qs
                .iter()
                .map(|v| {
                    let p = (beta * (v - m)).exp() / z;
                    p * p.ln()
                })
                .sum::<f64>();
            assert!((h - entropy).abs() < 1e-9, "{h} {entropy}");
        }
    }
}
