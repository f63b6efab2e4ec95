//! The sum pass: ln Z = ln Σ_x exp(β Σ_k f_k(x)) and the marginals over every factor's scope and
//! every variable.
//!
//! # Numerics
//! The fast path works in *linear* space: each input table is exponentiated once, relative to
//! its maximum (`exp(β (f − max f))`, one `exp` per input entry, by a branch-free polynomial
//! that runs in SIMD lanes, within 1e-15 relative of `f64::exp`), and each message is rescaled by
//! its maximum, the logs of the scales adding up to ln Z. Products of numbers ≤ 1 cannot
//! overflow; they can underflow, so every raw message entry is checked against
//! [`UNDERFLOW_GUARD`]. If one falls below it (extreme dynamic range, or exact zeros from −∞
//! entries) or is NaN, the pass is redone exactly in *log* space. A step with more than [`HUB_INPUTS`]
//! inputs (the hub of a star: thousands of messages whose plain product would underflow although
//! each is well inside the range) multiplies with *exponent tracking*, moving exact powers of two
//! out of its running products, in the forward, backward and sample passes; its down message is
//! kept as δ·2^e, so no out-of-range power of two is ever formed. Either way the answer is accurate to
//! rounding; the log path costs an `exp` per combined-table entry.
//!
//! # Marginals
//! A second, backward pass over the same plan (no re-elimination per factor): the steps form a
//! tree (each message goes to one later step). Walking it from the roots, each step's belief
//! over its clique is its inputs times the message coming down from its consumer; projecting the
//! belief onto each input's scope gives that factor's marginal, and for a message input, divided
//! by that message, the message to send down to the step that produced it (formed
//! division-free, from prefix and suffix products of the other inputs).
//!
//! # Speed
//! Both linear-space passes run steps with a card of 2 or 3, 1–4 inputs and an index map (almost
//! every step of a sparse graph) through kernels with the card and the input count fixed at
//! compile time, in AVX2 lanes where the CPU has them; the input exponentiation is one long loop
//! over all tables (AVX-512 lanes where the CPU has them); every variant does the same IEEE
//! operations (no fused multiply-add), so the same bits on any CPU; the backward pass clears its
//! targets once and needs no finishing loops (each step applies its down message's power-of-two
//! scale as it reads it, and factor marginals are sums of beliefs).

use super::exp::exp_nonpos;
use super::kernel::{StepView, at, at_mut, sweep};
use super::plan::{EliminationPlan, Input, Step, SumState, Workspace};
use crate::error::{Error, Result};
use crate::simd::avx2_method;

/// A raw linear-space message entry below this switches the pass to log space: far enough above
/// the smallest normal `f64` (≈ 2.2e-308) that every term lost to underflow is negligible.
pub const UNDERFLOW_GUARD: f64 = 1e-290;

fn check_beta(beta: f64) -> Result<()> {
    if beta > 0.0 && beta.is_finite() {
        Ok(())
    } else {
        Err(Error::InvalidBeta { beta })
    }
}

/// The e with x = m·2^e, m in [0.5, 1), for a positive normal `x`.
pub(super) fn exponent(x: f64) -> i32 {
    ((x.to_bits() >> 52) & 0x7ff) as i32 - 1022
}

/// 2^e exactly, for e in the normal range.
pub(super) fn pow2(e: i32) -> f64 {
    f64::from_bits(((1023 + e) as u64) << 52)
}

/// Steps with more inputs than this (the hub of a star) multiply their inputs with exponent
/// tracking: a product of thousands of numbers ≤ 1 would underflow even when every one of them is
/// well inside the range, and send the whole pass to log space.
pub(super) const HUB_INPUTS: usize = 16;

/// 2^-256: a tracked product is renormalised when it falls below this.
const RENORM: f64 = f64::from_bits((1023 - 256) << 52);

/// `p ← p·x`, keeping a non-zero `p` at least [`RENORM`] by moving powers of two into `e` (exact).
/// False when the product underflowed (a non-zero `x` below about 2^-766).
#[inline(always)]
pub(super) fn mul_tracked(p: &mut f64, e: &mut i64, x: f64) -> bool {
    *p *= x;
    if *p < RENORM {
        if *p == 0.0 {
            return x == 0.0;
        }
        if *p < f64::MIN_POSITIVE {
            return false;
        }
        let k = exponent(*p);
        *p *= pow2(-k);
        *e += k as i64;
    }
    true
}

/// x · 2^e for any e (saturating to 0 or ∞ far outside the range), exact while the result is
/// normal.
#[inline(always)]
pub(super) fn scale2(x: f64, e: i64) -> f64 {
    let e = e.clamp(-2044, 2044) as i32;
    let h = e / 2;
    x * pow2(h) * pow2(e - h)
}

/// Combines tracked terms (p_x, e_x) into Σ p_x 2^(e_x − emax) and emax (0 when all are zero).
#[inline(always)]
pub(super) fn combine_tracked(p: &mut [f64], e: &[i64]) -> (f64, i64) {
    let emax = p
        .iter()
        .zip(e)
        .filter(|&(&p, _)| p != 0.0)
        .map(|(_, &e)| e)
        .max()
        .unwrap_or(0);
    let mut acc = 0.0;
    for (p, &e) in p.iter_mut().zip(e) {
        *p = scale2(*p, e - emax);
        acc += *p;
    }
    (acc, emax)
}

fn normalize_sum(xs: &mut [f64]) {
    let s: f64 = xs.iter().sum();
    let inv = 1.0 / s;
    xs.iter_mut().for_each(|x| *x *= inv);
}

impl EliminationPlan {
    /// ln Z for inverse temperature `beta`: ln Σ_x exp(β Σ_k f_k(x)), −∞ if every assignment is
    /// −∞.
    ///
    /// The forward messages are kept in the workspace, so a following
    /// [`sample`](EliminationPlan::sample) or [`marginals`](EliminationPlan::marginals) with the
    /// same `beta` reuses them.
    ///
    /// # Errors
    /// [`Error::InvalidBeta`] unless `beta` is positive and finite;
    /// [`Error::WorkspaceMismatch`].
    ///
    /// # Complexity
    /// O(Σ combined-table entries); no allocation.
    pub fn ln_partition(&self, ws: &mut Workspace, beta: f64) -> Result<f64> {
        self.check(ws)?;
        check_beta(beta)?;
        Ok(self.upward(ws, beta))
    }

    /// ln Z (as [`ln_partition`](EliminationPlan::ln_partition)) and the exact marginal
    /// distributions of p(x) ∝ exp(β Σ_k f_k(x)) over every factor's scope
    /// ([`Workspace::copy_factor_marginal`], in the factor's declared layout, or the zero-copy
    /// [`Workspace::factor_marginal`] for a factor declared sorted) and every variable
    /// ([`Workspace::var_marginal`]).
    ///
    /// If the model is infeasible (ln Z = −∞) the marginals are NaN.
    ///
    /// # Errors
    /// As [`ln_partition`](EliminationPlan::ln_partition).
    ///
    /// # Complexity
    /// About three times a forward pass: O(Σ combined-table entries × inputs); no allocation
    /// except, once per workspace, a scratch table for the log-space fallback.
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::{CoordinationGraph, Factor, FactorId, VarId};
    /// use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
    /// let f = Factor::new(vec![VarId::new(0)], vec![2], vec![0.0, 2f64.ln()])?;
    /// let graph = CoordinationGraph::new(vec![2, 3], vec![f])?;
    /// let plan = EliminationPlan::new(&graph, &PlanOptions::default())?;
    /// let mut ws = plan.workspace();
    /// let ln_z = plan.marginals(&mut ws, 1.0)?;
    /// assert!((ln_z - 9f64.ln()).abs() < 1e-12); // (1 + 2) · 3
    /// assert!((ws.var_marginal(VarId::new(0))[1] - 2.0 / 3.0).abs() < 1e-12);
    /// assert!((ws.factor_marginal(FactorId::new(0))?[0] - 1.0 / 3.0).abs() < 1e-12);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn marginals(&self, ws: &mut Workspace, beta: f64) -> Result<f64> {
        self.check(ws)?;
        check_beta(beta)?;
        let ln_z = self.upward(ws, beta);
        if ln_z == f64::NEG_INFINITY {
            ws.dual[..self.input_len].fill(f64::NAN);
            ws.var_marginals.fill(f64::NAN);
        } else {
            match ws.sum_state {
                SumState::Linear { .. } => self.downward_linear(ws),
                _ => self.downward_log(ws),
            }
        }
        ws.marginals_ready = true;
        Ok(ln_z)
    }

    /// Runs (or reuses) the forward sum pass for `beta`; returns ln Z.
    pub(super) fn upward(&self, ws: &mut Workspace, beta: f64) -> f64 {
        match ws.sum_state {
            SumState::Linear { beta: b, ln_z } | SumState::Log { beta: b, ln_z } if b == beta => {
                return ln_z;
            }
            _ => {}
        }
        ws.marginals_ready = false;
        let state = match self.upward_linear(ws, beta) {
            Some(ln_z) => SumState::Linear { beta, ln_z },
            None => SumState::Log {
                beta,
                ln_z: self.upward_log(ws, beta),
            },
        };
        ws.sum_state = state;
        match state {
            SumState::Linear { ln_z, .. } | SumState::Log { ln_z, .. } => ln_z,
            SumState::Stale => unreachable!("just computed"),
        }
    }

    avx2_method! {
        /// Linear-space forward pass; `None` when some message entry falls below the guard. Runs
        /// in 256-bit lanes where the CPU has them (the same IEEE operations, no fused multiply-add,
        /// so the same bits either way).
        fn upward_linear / upward_linear_avx2 => upward_linear_any(
            &self,
            ws: &mut Workspace,
            beta: f64,
        ) -> Option<f64>
    }

    #[inline(always)]
    fn upward_linear_any(&self, ws: &mut Workspace, beta: f64) -> Option<f64> {
        let Workspace {
            arena,
            sum_arena,
            scale_exp,
            counters,
            bases,
            row,
            row_exp,
            msg_exp,
            ..
        } = ws;
        let mut ln_z = 0.0;
        for (&off, &len) in self.factor_offsets.iter().zip(&self.factor_lens) {
            let (src, dst) = (&arena[off..off + len], &mut sum_arena[off..off + len]);
            // Pairwise tables of binary and ternary variables with the length fixed.
            let m = match len {
                4 => shift_fixed::<4>(beta, src, dst),
                9 => shift_fixed::<9>(beta, src, dst),
                _ => shift(beta, src, dst),
            };
            if m == f64::NEG_INFINITY {
                return Some(f64::NEG_INFINITY); // a factor that forbids everything: Z = 0
            }
            ln_z += beta * m;
        }
        // One long branch-free loop over every input entry (SIMD lanes, whatever the table
        // sizes); the maximum of each table maps to exactly 1.
        exp_all(&mut sum_arena[..self.input_len]);
        let mut total_exp: i64 = 0;
        for (s, e) in self.steps.iter().zip(scale_exp.iter_mut()) {
            let (read, write) = sum_arena.split_at_mut(s.msg_offset);
            let msg = &mut write[..s.msg_len];
            let card = s.card;
            if s.num_inputs > HUB_INPUTS {
                let view = self.view(s);
                *e = hub_forward(&view, read, msg, counters, bases, row, row_exp, msg_exp)?;
                total_exp += *e as i64;
                continue;
            }
            // Small mapped steps (almost every step of a sparse graph) run a kernel with the card
            // and the input count fixed; every variant multiplies and adds in the same order, so
            // the same bits. Plain comparisons (no NaN handling, which costs more than the
            // products here): an entry below the guard, or NaN, marks the step `bad`.
            let (bad, hi) = match self.small_map(s) {
                Some(map) => forward_small(card, self.step_inputs(s), map, read, msg),
                None => {
                    let view = self.view(s);
                    let (mut bad, mut hi) = (false, 0.0f64);
                    sweep(&view, counters, bases, |o, bases, sv| {
                        let acc = weight_any(card, read, bases, sv);
                        bad |= acc < UNDERFLOW_GUARD || acc.is_nan();
                        hi = if acc > hi { acc } else { hi };
                        *at_mut(msg, o) = acc;
                    });
                    (bad, hi)
                }
            };
            if bad {
                return None;
            }
            // Rescale by an exact power of two so the largest entry lies in [0.5, 1): products
            // of messages can then never overflow, and the rescaling adds no rounding.
            *e = exponent(hi);
            let scale = pow2(-*e);
            msg.iter_mut().for_each(|x| *x *= scale);
            total_exp += *e as i64;
        }
        // Each root message is a single number: what is left of Z after the rescalings.
        let roots: f64 = self
            .roots
            .iter()
            .map(|&r| sum_arena[self.steps[r].msg_offset].ln())
            .sum();
        Some(ln_z + total_exp as f64 * std::f64::consts::LN_2 + roots)
    }

    /// Log-space forward pass (exact for any dynamic range and for −∞ entries).
    fn upward_log(&self, ws: &mut Workspace, beta: f64) -> f64 {
        let Workspace {
            arena,
            sum_arena,
            counters,
            bases,
            row,
            ..
        } = ws;
        for (d, &x) in sum_arena[..self.input_len]
            .iter_mut()
            .zip(&arena[..self.input_len])
        {
            *d = beta * x;
        }
        for s in &self.steps {
            let view = self.view(s);
            let (read, write) = sum_arena.split_at_mut(s.msg_offset);
            let msg = &mut write[..s.msg_len];
            let card = view.card;
            let row = &mut row[..card];
            sweep(&view, counters, bases, |o, bases, sv| {
                let mut m = f64::NEG_INFINITY;
                for (x, r) in row.iter_mut().enumerate() {
                    let mut acc = 0.0;
                    for (&b, &s) in bases.iter().zip(sv) {
                        acc += at(read, b + x * s);
                    }
                    *r = acc;
                    m = m.max(acc);
                }
                msg[o] = if m == f64::NEG_INFINITY {
                    m
                } else {
                    m + row.iter().map(|&l| exp_nonpos(l - m)).sum::<f64>().ln()
                };
            });
        }
        let consts: f64 = self.constants.iter().map(|&c| sum_arena[c]).sum();
        consts
            + self
                .roots
                .iter()
                .map(|&r| sum_arena[self.steps[r].msg_offset])
                .sum::<f64>()
    }

    /// Zeroes the marginal targets of step `s`: its inputs' regions of `dual` and its
    /// variable's marginal.
    #[inline(always)]
    fn clear_targets(&self, s: &super::plan::Step, dual: &mut [f64], var_marginals: &mut [f64]) {
        // Plain loops: these regions hold a handful of entries, too few for a memset call.
        for inp in self.step_inputs(s) {
            for d in &mut dual[inp.offset..inp.offset + inp.len] {
                *d = 0.0;
            }
        }
        let vo = self.var_offsets[s.var];
        for d in &mut var_marginals[vo..vo + s.card] {
            *d = 0.0;
        }
    }

    /// Turns accumulated projections into results: a factor input's projection is normalised
    /// into its marginal; a message input's, divided by the message (`divide`), becomes the
    /// message sent down.
    fn finish_targets(
        &self,
        s: &super::plan::Step,
        dual: &mut [f64],
        sum_arena: &[f64],
        var_marginals: &mut [f64],
        divide: impl Fn(f64, f64) -> f64,
    ) {
        for inp in self.step_inputs(s) {
            let r = inp.offset..inp.offset + inp.len;
            if inp.is_message {
                for (d, &m) in dual[r.clone()].iter_mut().zip(&sum_arena[r]) {
                    *d = divide(*d, m);
                }
            } else {
                normalize_sum(&mut dual[r]);
            }
        }
        let vo = self.var_offsets[s.var];
        normalize_sum(&mut var_marginals[vo..vo + s.card]);
    }

    avx2_method! {
        /// Linear-space backward pass, division-free. Beliefs are kept in probability units: the
        /// message sent down to step i is δ_i(s) = P(S_i = s) / raw_i(s), where raw_i = 2^e_i · m̃_i
        /// is step i's unscaled upward message. For every clique entry the pass forms the belief
        /// δ · Π inputs and adds it to each *factor* input's marginal and to the variable's; to each
        /// *message* input it adds δ times all the other inputs (prefix × suffix products over the
        /// messages), which summed is δ_i · 2^e_i. Step i multiplies its δ by 2^-e_i as it reads it,
        /// so no step needs a finishing loop. Runs in 256-bit lanes where the CPU has them (the same
        /// IEEE operations).
        fn downward_linear / downward_linear_avx2 => downward_linear_any(&self, ws: &mut Workspace)
    }

    #[inline(always)]
    fn downward_linear_any(&self, ws: &mut Workspace) {
        let Workspace {
            sum_arena,
            scale_exp,
            dual,
            var_marginals,
            counters,
            bases,
            prefix,
            pre_exp,
            ..
        } = ws;
        // Every table is the target of exactly one step: one fill clears them all (cheaper
        // than a small clear per step).
        dual.fill(0.0);
        var_marginals.fill(0.0);
        // What a root's consumer would have sent: 1 / its (scaled) message. A hub step's down
        // message is kept as δ̃ = δ · 2^e (δ itself may be out of range).
        for &r in &self.roots {
            let off = self.steps[r].msg_offset;
            dual[off] = 1.0 / sum_arena[off];
        }
        for (si, s) in self.steps.iter().enumerate().rev() {
            let card = s.card;
            let (targets, own) = dual.split_at_mut(s.msg_offset);
            let down = &own[..s.msg_len];
            let vo = self.var_offsets[s.var];
            let vm = &mut var_marginals[vo..vo + card];
            let sa = &sum_arena[..];
            let pre = &mut prefix[..];
            if s.num_inputs > HUB_INPUTS {
                let view = self.view(s);
                let pe = &mut pre_exp[..];
                let e0 = -(scale_exp[si] as i64);
                let nf = s.factor_inputs;
                sweep(&view, counters, bases, |o, bases, sv| {
                    let d = at(down, o);
                    if d == 0.0 {
                        return;
                    }
                    let m = bases.len();
                    for (x, vmx) in vm.iter_mut().enumerate() {
                        let (mut acc, mut ae) = (d, e0);
                        for k in 0..m {
                            *at_mut(pre, k) = acc;
                            *at_mut(pe, k) = ae;
                            mul_tracked(&mut acc, &mut ae, at(sa, at(bases, k) + x * at(sv, k)));
                        }
                        let belief = scale2(acc, ae);
                        *vmx += belief;
                        let (mut suffix, mut se) = (1.0, 0i64);
                        for k in (0..m).rev() {
                            let i = at(bases, k) + x * at(sv, k);
                            *at_mut(targets, i) += if k < nf {
                                belief
                            } else {
                                scale2(at(pre, k) * suffix, at(pe, k) + se)
                            };
                            mul_tracked(&mut suffix, &mut se, at(sa, i));
                        }
                    }
                });
            } else {
                let scale = pow2(-scale_exp[si]);
                let nf = s.factor_inputs;
                if let Some(map) = self.small_map(s) {
                    let inputs = self.step_inputs(s);
                    backward_small(card, inputs, map, down, scale, sa, targets, vm, nf);
                } else {
                    let view = self.view(s);
                    sweep(&view, counters, bases, |o, bases, sv| {
                        scatter_any(at(down, o) * scale, sa, targets, vm, pre, nf, bases, sv)
                    });
                }
            }
        }
        for &c in &self.constants {
            dual[c] = 1.0;
        }
    }

    fn downward_log(&self, ws: &mut Workspace) {
        if ws.clique.len() < self.max_clique {
            ws.clique = vec![0.0; self.max_clique];
        }
        let Workspace {
            sum_arena,
            dual,
            var_marginals,
            counters,
            bases,
            clique,
            ..
        } = ws;
        for &r in &self.roots {
            dual[self.steps[r].msg_offset] = 0.0;
        }
        for s in self.steps.iter().rev() {
            self.clear_targets(s, dual, var_marginals);
            let view = self.view(s);
            let card = view.card;
            let (targets, own) = dual.split_at_mut(s.msg_offset);
            let down = &own[..s.msg_len];
            let sa = &sum_arena[..];
            // Belief over the clique, in log space, and its maximum.
            let mut top = f64::NEG_INFINITY;
            sweep(&view, counters, bases, |o, bases, sv| {
                for x in 0..card {
                    let mut l = down[o];
                    for (&b, &s) in bases.iter().zip(sv) {
                        l += at(sa, b + x * s);
                    }
                    clique[o * card + x] = l;
                    top = top.max(l);
                }
            });
            let vo = self.var_offsets[s.var];
            let vm = &mut var_marginals[vo..vo + card];
            // Project exp(belief − top) onto every input and onto the variable.
            sweep(&view, counters, bases, |o, bases, sv| {
                for (x, vmx) in vm.iter_mut().enumerate() {
                    let p = (clique[o * card + x] - top).exp();
                    if p == 0.0 {
                        continue;
                    }
                    for (&b, &s) in bases.iter().zip(sv) {
                        *at_mut(targets, b + x * s) += p;
                    }
                    *vmx += p;
                }
            });
            self.finish_targets(s, dual, sum_arena, var_marginals, |num, m| {
                if m == f64::NEG_INFINITY {
                    f64::NEG_INFINITY
                } else {
                    num.ln() + top - m
                }
            });
        }
        for &c in &self.constants {
            dual[c] = 1.0;
        }
    }
}

/// `x ← exp_nonpos(x)` for every entry, in 512-bit lanes where the CPU has them (the same IEEE
/// operations as the scalar code, so the same bits on any CPU).
#[inline(always)]
fn exp_all(xs: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx512f() {
        // SAFETY: `avx512f()` is true only where the CPU supports AVX-512F.
        return unsafe { exp_all_avx512(xs) };
    }
    for x in xs {
        *x = exp_nonpos(*x);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn exp_all_avx512(xs: &mut [f64]) {
    for x in xs {
        *x = exp_nonpos(*x);
    }
}

/// Writes β (x − max) for every entry x of `src` into `dst` and returns the maximum (−∞ when
/// every entry is −∞; then `dst` is meaningless). Entries are finite or −∞: plain comparisons,
/// a NaN propagates into the result either way.
#[inline(always)]
fn shift(beta: f64, src: &[f64], dst: &mut [f64]) -> f64 {
    let m = src
        .iter()
        .fold(f64::NEG_INFINITY, |m, &x| if x > m { x } else { m });
    for (d, &x) in dst.iter_mut().zip(src) {
        *d = beta * (x - m);
    }
    m
}

/// [`shift`] for tables of N entries (the same operations in the same order).
#[inline(always)]
fn shift_fixed<const N: usize>(beta: f64, src: &[f64], dst: &mut [f64]) -> f64 {
    if src.len() == N && dst.len() == N {
        // Slices of a constant length: the loops unroll.
        shift(beta, &src[..N], &mut dst[..N])
    } else {
        shift(beta, src, dst)
    }
}

/// Σ_x Π_k table[bases[k] + x·sv[k]]: one forward message entry (products in input order,
/// then the sum over x in order; the small kernels and the batched pass keep this order).
#[inline(always)]
fn weight_any(card: usize, read: &[f64], bases: &[usize], sv: &[usize]) -> f64 {
    let mut acc = 0.0;
    for x in 0..card {
        let mut p = 1.0;
        for (&b, &s) in bases.iter().zip(sv) {
            p *= at(read, b + x * s);
        }
        acc += p;
    }
    acc
}

/// One outer entry of a linear backward step: for every x, the belief δ · Π inputs goes to the
/// variable's marginal and to each of the first `nf` inputs (the factors); each later input (a
/// message) gets δ · Π of the other inputs, by a prefix product over the inputs before it and
/// a suffix product over the inputs after it. `pre` is scratch for the prefix products.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn scatter_any(
    d: f64,
    sa: &[f64],
    targets: &mut [f64],
    vm: &mut [f64],
    pre: &mut [f64],
    nf: usize,
    bases: &[usize],
    sv: &[usize],
) {
    if d == 0.0 {
        return;
    }
    let m = bases.len();
    for (x, vmx) in vm.iter_mut().enumerate() {
        let mut acc = d;
        for k in 0..m {
            *at_mut(pre, k) = acc;
            acc *= at(sa, at(bases, k) + x * at(sv, k));
        }
        *vmx += acc;
        let mut suffix = 1.0;
        for k in (0..m).rev() {
            let i = at(bases, k) + x * at(sv, k);
            *at_mut(targets, i) += if k < nf { acc } else { at(pre, k) * suffix };
            suffix *= at(sa, i);
        }
    }
}

/// The strides of the eliminated variable in a step's inputs, as an array.
#[inline(always)]
fn strides_v<const M: usize>(inputs: &[Input]) -> [usize; M] {
    std::array::from_fn(|k| inputs[k].stride_v)
}

impl EliminationPlan {
    /// The index map of a step that the small kernels handle (a card of 2 or 3, 1–4 inputs, a
    /// map), `None` for any other step.
    #[inline(always)]
    pub(super) fn small_map(&self, s: &Step) -> Option<&[u32]> {
        let small = matches!(s.card, 2 | 3) && (1..=4).contains(&s.num_inputs);
        (small && s.map_start != usize::MAX)
            .then(|| &self.maps[s.map_start..s.map_start + s.msg_len * s.num_inputs])
    }
}

/// Runs the forward kernel of a step accepted by [`EliminationPlan::small_map`]. Returns (some
/// entry below the guard or NaN, the largest entry).
#[inline(always)]
fn forward_small(
    card: usize,
    inputs: &[Input],
    map: &[u32],
    read: &[f64],
    msg: &mut [f64],
) -> (bool, f64) {
    macro_rules! go {
        ($c:literal, $m:literal) => {
            forward_mapped::<$c, $m>(read, msg, map, strides_v::<$m>(inputs))
        };
    }
    match (card, inputs.len()) {
        (2, 1) => go!(2, 1),
        (2, 2) => go!(2, 2),
        (2, 3) => go!(2, 3),
        (2, 4) => go!(2, 4),
        (3, 1) => go!(3, 1),
        (3, 2) => go!(3, 2),
        (3, 3) => go!(3, 3),
        _ => go!(3, 4),
    }
}

/// [`weight_any`] for every outer entry of a mapped step with C values and M inputs, the
/// offsets read from the step's index map.
#[inline(never)]
fn forward_mapped<const C: usize, const M: usize>(
    read: &[f64],
    msg: &mut [f64],
    map: &[u32],
    sv: [usize; M],
) -> (bool, f64) {
    let (mut bad, mut hi) = (false, 0.0f64);
    for (m, offs) in msg.iter_mut().zip(map.chunks_exact(M)) {
        let mut p = [1.0; C];
        for k in 0..M {
            let b = offs[k] as usize;
            for (x, p) in p.iter_mut().enumerate() {
                *p *= at(read, b + x * sv[k]);
            }
        }
        let mut acc = 0.0;
        for p in p {
            acc += p;
        }
        bad |= acc < UNDERFLOW_GUARD || acc.is_nan();
        hi = if acc > hi { acc } else { hi };
        *m = acc;
    }
    (bad, hi)
}

/// Runs the backward kernel of a step accepted by [`EliminationPlan::small_map`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn backward_small(
    card: usize,
    inputs: &[Input],
    map: &[u32],
    down: &[f64],
    scale: f64,
    sa: &[f64],
    targets: &mut [f64],
    vm: &mut [f64],
    nf: usize,
) {
    macro_rules! go {
        ($c:literal, $m:literal, $nf:literal) => {
            backward_mapped::<$c, $m, $nf>(
                down,
                scale,
                sa,
                targets,
                vm,
                map,
                strides_v::<$m>(inputs),
            )
        };
    }
    // The factor count fixed too: each input's target is then known to take the belief or the
    // product of the others, with no select in the innermost loop.
    match (card, inputs.len(), nf) {
        (2, 1, 0) => go!(2, 1, 0),
        (2, 1, 1) => go!(2, 1, 1),
        (2, 2, 0) => go!(2, 2, 0),
        (2, 2, 1) => go!(2, 2, 1),
        (2, 2, 2) => go!(2, 2, 2),
        (2, 3, 0) => go!(2, 3, 0),
        (2, 3, 1) => go!(2, 3, 1),
        (2, 3, 2) => go!(2, 3, 2),
        (2, 3, 3) => go!(2, 3, 3),
        (2, 4, 0) => go!(2, 4, 0),
        (2, 4, 1) => go!(2, 4, 1),
        (2, 4, 2) => go!(2, 4, 2),
        (2, 4, 3) => go!(2, 4, 3),
        (2, 4, 4) => go!(2, 4, 4),
        (3, 1, 0) => go!(3, 1, 0),
        (3, 1, 1) => go!(3, 1, 1),
        (3, 2, 0) => go!(3, 2, 0),
        (3, 2, 1) => go!(3, 2, 1),
        (3, 2, 2) => go!(3, 2, 2),
        (3, 3, 0) => go!(3, 3, 0),
        (3, 3, 1) => go!(3, 3, 1),
        (3, 3, 2) => go!(3, 3, 2),
        (3, 3, 3) => go!(3, 3, 3),
        (3, 4, 0) => go!(3, 4, 0),
        (3, 4, 1) => go!(3, 4, 1),
        (3, 4, 2) => go!(3, 4, 2),
        (3, 4, 3) => go!(3, 4, 3),
        _ => go!(3, 4, 4),
    }
}

/// [`scatter_any`] for every outer entry of a mapped step with C values and M inputs, the
/// offsets read from the step's index map and the variable's marginal kept in registers.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn backward_mapped<const C: usize, const M: usize, const NF: usize>(
    down: &[f64],
    scale: f64,
    sa: &[f64],
    targets: &mut [f64],
    vm: &mut [f64],
    map: &[u32],
    sv: [usize; M],
) {
    let mut v = [0.0; C];
    for (&d, offs) in down.iter().zip(map.chunks_exact(M)) {
        let d = d * scale;
        if d == 0.0 {
            continue;
        }
        let b: [usize; M] = std::array::from_fn(|k| offs[k] as usize);
        for (x, vx) in v.iter_mut().enumerate() {
            let a: [f64; M] = std::array::from_fn(|k| at(sa, b[k] + x * sv[k]));
            let mut pre = [0.0; M];
            let mut acc = d;
            for k in 0..M {
                pre[k] = acc;
                acc *= a[k];
            }
            *vx += acc;
            let mut suffix = 1.0;
            for k in (0..M).rev() {
                *at_mut(targets, b[k] + x * sv[k]) += if k < NF { acc } else { pre[k] * suffix };
                suffix *= a[k];
            }
        }
    }
    for (m, x) in vm.iter_mut().zip(v) {
        *m += x;
    }
}

/// The forward step of a hub (more than [`HUB_INPUTS`] inputs) in linear space, with exponent
/// tracking: fills `msg` with the step's message divided by 2^e, its largest entry in [0.5, 1),
/// and returns e; `None` when an entry would still fall below [`UNDERFLOW_GUARD`] (or is NaN),
/// which sends the pass to log space.
#[allow(clippy::too_many_arguments)]
fn hub_forward(
    view: &StepView<'_>,
    read: &[f64],
    msg: &mut [f64],
    counters: &mut [usize],
    bases: &mut [usize],
    row: &mut [f64],
    row_exp: &mut [i64],
    msg_exp: &mut [i64],
) -> Option<i32> {
    let card = view.card;
    let (row, row_exp) = (&mut row[..card], &mut row_exp[..card]);
    let msg_exp = &mut msg_exp[..msg.len()];
    let mut ok = true;
    sweep(view, counters, bases, |o, bases, sv| {
        for (x, (p, e)) in row.iter_mut().zip(row_exp.iter_mut()).enumerate() {
            (*p, *e) = (1.0, 0);
            for (&b, &s) in bases.iter().zip(sv) {
                ok &= mul_tracked(p, e, at(read, b + x * s));
            }
        }
        let (acc, emax) = combine_tracked(row, row_exp);
        *at_mut(msg, o) = acc;
        *at_mut(msg_exp, o) = emax;
    });
    let top = msg
        .iter()
        .zip(msg_exp.iter())
        .filter(|&(&m, _)| m > 0.0 && m.is_finite())
        .map(|(&m, &e)| exponent(m) as i64 + e)
        .max();
    let top = match top {
        Some(t) if ok && t.abs() < i32::MAX as i64 / 2 => t,
        _ => return None,
    };
    let mut lo = f64::INFINITY;
    for (m, &e) in msg.iter_mut().zip(msg_exp.iter()) {
        *m = scale2(*m, e - top);
        lo = lo.min(*m);
        if m.is_nan() {
            return None;
        }
    }
    (lo >= UNDERFLOW_GUARD).then_some(top as i32)
}
