//! Batched passes: B instances of the same graph structure (B states of a minibatch, whose
//! factor values differ) on one compiled plan.
//!
//! A [`BatchWorkspace`] stores the instances in chunks of [`LANES`]; within a chunk every table
//! entry of its instances sits side by side (`chunk[entry · LANES + lane]`), so each kernel step
//! loads, adds and compares whole rows of `LANES` numbers held in fixed-size arrays (SIMD lanes),
//! and the plan's index arithmetic (offsets, odometer) is paid once per entry per chunk instead
//! of once per entry per instance. A chunk runs a whole pass before the next starts, so its
//! working set stays that of a few single queries. (The chunks are independent; they run one
//! after the other on the calling thread, which keeps the pass allocation-free and leaves the
//! threads to the caller.)
//!
//! Every instance gets exactly the arithmetic of a single query, in the same order, so the
//! results are bit-identical to B separate calls of [`EliminationPlan::max`] and
//! [`EliminationPlan::ln_partition`] (tests/batch.rs checks it). An instance whose linear-space
//! sum pass would underflow is redone alone by the exact log-space pass, in a single-instance
//! workspace kept inside the batch workspace. After the workspace is built no pass allocates.

use super::exp::exp_nonpos;
use super::kernel::sweep;
use super::plan::{EliminationPlan, Workspace};
use super::sum_product::UNDERFLOW_GUARD;
use crate::error::{Error, Result};
use crate::graph::FactorId;
use crate::memory::{MemoryCap, MemoryEstimate};

/// Instances per SIMD row: the batch is processed in chunks of this many instances, each chunk a
/// whole pass whose working set is that of [`LANES`] single queries (so it stays in cache).
pub const LANES: usize = 4;

/// Preallocated buffers for batched queries of B instances on one [`EliminationPlan`].
///
/// Build it with [`EliminationPlan::batch_workspace`]; every instance starts with the graph's
/// factor values. Refill instance b with [`set_factor_values`](BatchWorkspace::set_factor_values)
/// (declared layout, as [`Workspace::set_factor_values`]) or all its factors at once with
/// [`set_sorted_tables`](BatchWorkspace::set_sorted_tables) (stored layout, as
/// [`Workspace::sorted_factor_tables_mut`]).
#[derive(Clone, Debug)]
pub struct BatchWorkspace {
    plan_id: u64,
    batch: usize,
    num_vars: usize,
    /// Entries of one instance's arena (inputs, then messages).
    arena_len: usize,
    /// Max-pass arena: chunk c, entry i, lane l at `(c · arena_len + i) · LANES + l`.
    arena: Vec<f64>,
    /// Best responses, the same layout over the message entries.
    argmax: Vec<u32>,
    /// Sum-pass arena (linear space), the layout of `arena`.
    sum_arena: Vec<f64>,
    /// Maximising assignments, instance-major (`num_vars` per instance).
    assignments: Vec<usize>,
    /// Per instance: the last max or ln Z.
    values: Vec<f64>,
    /// One chunk's assignments during the backward pass, interleaved (`var · LANES + lane`).
    chunk_assign: Vec<usize>,
    counters: Vec<usize>,
    bases: Vec<usize>,
    /// A single-instance workspace for validation and the exact log-space fallback.
    single: Workspace,
}

impl EliminationPlan {
    /// A workspace for batched queries over `batch` instances, each holding a copy of the graph's
    /// factor values.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for `batch` = 0, and [`Error::ResourceLimit`] when its buffers
    /// (about 2 × B × (inputs + messages) numbers, B rounded up to a multiple of [`LANES`]) would
    /// exceed `cap` (checked before allocating).
    pub fn batch_workspace(&self, batch: usize, cap: MemoryCap) -> Result<BatchWorkspace> {
        if batch == 0 {
            return Err(Error::InvalidConfig {
                field: "batch".into(),
                value: "0".into(),
                reason: "a batch holds at least one instance".into(),
            });
        }
        let msgs = (self.arena_len - self.input_len) as u128;
        let padded = (batch as u128).div_ceil(LANES as u128) * LANES as u128;
        let mut need = MemoryEstimate::new("batched elimination workspace (bytes)");
        need.add_u128::<f64>(2 * padded * self.arena_len as u128)
            .add_u128::<u32>(padded * msgs)
            .add_u128::<usize>((batch + LANES) as u128 * self.cards.len() as u128)
            .add_u128::<f64>(batch as u128)
            .add_u128::<f64>(3 * self.arena_len as u128);
        cap.check(&need)?;
        let chunks = batch.div_ceil(LANES);
        let mut arena = vec![0.0; chunks * self.arena_len * LANES];
        for chunk in arena.chunks_exact_mut(self.arena_len * LANES) {
            for (i, &x) in self.initial.iter().enumerate() {
                chunk[i * LANES..(i + 1) * LANES].fill(x);
            }
        }
        Ok(BatchWorkspace {
            plan_id: self.id,
            batch,
            num_vars: self.cards.len(),
            arena_len: self.arena_len,
            sum_arena: vec![0.0; arena.len()],
            arena,
            argmax: vec![0; chunks * self.message_entries() * LANES],
            assignments: vec![0; self.cards.len() * batch],
            values: vec![0.0; batch],
            chunk_assign: vec![0; self.cards.len() * LANES],
            counters: vec![0; self.max_width + 1],
            bases: vec![0; 2 * self.max_inputs + 1],
            single: self.workspace(),
        })
    }

    fn check_batch(&self, ws: &BatchWorkspace) -> Result<()> {
        if ws.plan_id == self.id {
            Ok(())
        } else {
            Err(Error::WorkspaceMismatch)
        }
    }

    /// [`max`](EliminationPlan::max) for every instance of the batch: returns the B maxima; the
    /// maximising assignments are read with [`BatchWorkspace::assignment`]. Bit-identical to B
    /// single queries (ties, −∞ and all).
    ///
    /// # Errors
    /// [`Error::WorkspaceMismatch`] if `ws` was made by another plan.
    ///
    /// # Complexity
    /// O(B × Σ combined-table entries × inputs per step), in rows of [`LANES`] instances; no
    /// allocation.
    pub fn max_batch<'w>(&self, ws: &'w mut BatchWorkspace) -> Result<&'w [f64]> {
        self.check_batch(ws)?;
        let a_len = self.arena_len;
        let m_len = self.arena_len - self.input_len;
        let BatchWorkspace {
            arena,
            argmax,
            assignments,
            values,
            counters,
            bases,
            num_vars,
            batch,
            chunk_assign,
            ..
        } = ws;
        for (c, (arena, argmax)) in arena
            .chunks_exact_mut(a_len * LANES)
            .zip(argmax.chunks_exact_mut(m_len * LANES))
            .enumerate()
        {
            self.max_chunk(arena, argmax, counters, bases);
            // Backward, all lanes of the chunk together: the plan's arrays are read once per
            // step, and the lanes' outer indices and best responses form rows of LANES.
            for s in self.steps.iter().rev() {
                let vars = &self.outer_vars[s.outer_start..s.outer_start + s.width];
                let ostr = &self.outer_strides[s.outer_start..s.outer_start + s.width];
                let mut o = [0usize; LANES];
                for (&u, &os) in vars.iter().zip(ostr) {
                    let row = &chunk_assign[u * LANES..(u + 1) * LANES];
                    for l in 0..LANES {
                        o[l] += row[l] * os;
                    }
                }
                let base = (s.msg_offset - self.input_len) * LANES;
                for l in 0..LANES {
                    chunk_assign[s.var * LANES + l] = argmax[base + o[l] * LANES + l] as usize;
                }
            }
            for lane in 0..LANES.min(*batch - c * LANES) {
                let b = c * LANES + lane;
                let mut value: f64 = self
                    .constants
                    .iter()
                    .map(|&i| arena[i * LANES + lane])
                    .sum();
                value += self
                    .roots
                    .iter()
                    .map(|&r| arena[self.steps[r].msg_offset * LANES + lane])
                    .sum::<f64>();
                values[b] = value;
                let a = &mut assignments[b * *num_vars..(b + 1) * *num_vars];
                for (v, x) in a.iter_mut().enumerate() {
                    *x = chunk_assign[v * LANES + lane];
                }
            }
        }
        Ok(values)
    }

    /// The forward max pass over one chunk of [`LANES`] interleaved instances, in 256-bit lanes
    /// where the CPU has them (the same IEEE operations, so the same bits).
    fn max_chunk(
        &self,
        arena: &mut [f64],
        argmax: &mut [u32],
        counters: &mut [usize],
        bases: &mut [usize],
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { self.max_chunk_avx2(arena, argmax, counters, bases) };
        }
        self.max_chunk_any(arena, argmax, counters, bases)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn max_chunk_avx2(
        &self,
        arena: &mut [f64],
        argmax: &mut [u32],
        counters: &mut [usize],
        bases: &mut [usize],
    ) {
        self.max_chunk_any(arena, argmax, counters, bases)
    }

    #[inline(always)]
    fn max_chunk_any(
        &self,
        arena: &mut [f64],
        argmax: &mut [u32],
        counters: &mut [usize],
        bases: &mut [usize],
    ) {
        for s in &self.steps {
            let view = self.view(s);
            let (read, write) = arena.split_at_mut(s.msg_offset * LANES);
            let msg = &mut write[..s.msg_len * LANES];
            let arg_off = (s.msg_offset - self.input_len) * LANES;
            let args = &mut argmax[arg_off..arg_off + s.msg_len * LANES];
            let card = view.card;
            sweep(&view, counters, bases, |o, bases, sv| {
                let mut best = [f64::NEG_INFINITY; LANES];
                let mut arg = [0u32; LANES];
                for x in 0..card {
                    let mut acc = [0.0; LANES];
                    for (&b, &st) in bases.iter().zip(sv) {
                        let row = lanes(read, b + x * st);
                        for l in 0..LANES {
                            acc[l] += row[l];
                        }
                    }
                    // The running comparison of the single pass, lane by lane.
                    for l in 0..LANES {
                        let better = acc[l] > best[l];
                        arg[l] = if better { x as u32 } else { arg[l] };
                        best[l] = if better { acc[l] } else { best[l] };
                    }
                }
                msg[o * LANES..(o + 1) * LANES].copy_from_slice(&best);
                args[o * LANES..(o + 1) * LANES].copy_from_slice(&arg);
            });
        }
    }

    /// [`ln_partition`](EliminationPlan::ln_partition) for every instance of the batch: returns
    /// the B values of ln Z. Bit-identical to B single queries: an instance whose linear-space
    /// pass would underflow is redone alone, exactly, in log space.
    ///
    /// # Errors
    /// [`Error::InvalidBeta`] unless `beta` is positive and finite; [`Error::WorkspaceMismatch`].
    ///
    /// # Complexity
    /// O(B × Σ combined-table entries × inputs per step), in rows of [`LANES`] instances, plus a
    /// single log-space pass per instance that needs one; no allocation.
    pub fn ln_partition_batch<'w>(
        &self,
        ws: &'w mut BatchWorkspace,
        beta: f64,
    ) -> Result<&'w [f64]> {
        self.check_batch(ws)?;
        if !(beta > 0.0 && beta.is_finite()) {
            return Err(Error::InvalidBeta { beta });
        }
        let a_len = self.arena_len;
        let batch = ws.batch;
        for c in 0..batch.div_ceil(LANES) {
            let r = c * a_len * LANES..(c + 1) * a_len * LANES;
            let (ln_z, failed) = self.sum_chunk(
                beta,
                &ws.arena[r.clone()],
                &mut ws.sum_arena[r.clone()],
                &mut ws.counters,
                &mut ws.bases,
            );
            for lane in 0..LANES.min(batch - c * LANES) {
                let b = c * LANES + lane;
                ws.values[b] = if !failed[lane] {
                    ln_z[lane]
                } else {
                    // The exact single-instance pass (log space), as a single query would.
                    let tables = ws.single.sorted_factor_tables_mut();
                    for (i, t) in tables.iter_mut().enumerate() {
                        *t = ws.arena[r.start + i * LANES + lane];
                    }
                    self.ln_partition(&mut ws.single, beta)?
                };
            }
        }
        Ok(&ws.values)
    }

    /// The linear-space forward sum pass over one chunk: per lane ln Z (−∞ when a factor forbids
    /// everything) and whether the lane underflowed (then its ln Z is meaningless and the lane
    /// needs the log-space pass).
    fn sum_chunk(
        &self,
        beta: f64,
        arena: &[f64],
        sum_arena: &mut [f64],
        counters: &mut [usize],
        bases: &mut [usize],
    ) -> ([f64; LANES], [bool; LANES]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { self.sum_chunk_avx2(beta, arena, sum_arena, counters, bases) };
        }
        self.sum_chunk_any(beta, arena, sum_arena, counters, bases)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn sum_chunk_avx2(
        &self,
        beta: f64,
        arena: &[f64],
        sum_arena: &mut [f64],
        counters: &mut [usize],
        bases: &mut [usize],
    ) -> ([f64; LANES], [bool; LANES]) {
        self.sum_chunk_any(beta, arena, sum_arena, counters, bases)
    }

    #[inline(always)]
    fn sum_chunk_any(
        &self,
        beta: f64,
        arena: &[f64],
        sum_arena: &mut [f64],
        counters: &mut [usize],
        bases: &mut [usize],
    ) -> ([f64; LANES], [bool; LANES]) {
        let mut ln_z = [0.0; LANES];
        let mut dead = [false; LANES];
        let mut failed = [false; LANES];
        let mut total_exp = [0i64; LANES];
        for (&off, &len) in self.factor_offsets.iter().zip(&self.factor_lens) {
            let src = &arena[off * LANES..(off + len) * LANES];
            let mut m = [f64::NEG_INFINITY; LANES];
            for row in src.chunks_exact(LANES) {
                for l in 0..LANES {
                    m[l] = if row[l] > m[l] { row[l] } else { m[l] };
                }
            }
            let dst = &mut sum_arena[off * LANES..(off + len) * LANES];
            for (drow, row) in dst.chunks_exact_mut(LANES).zip(src.chunks_exact(LANES)) {
                for l in 0..LANES {
                    drow[l] = exp_nonpos(beta * (row[l] - m[l]));
                }
            }
            for l in 0..LANES {
                dead[l] |= m[l] == f64::NEG_INFINITY;
                ln_z[l] += beta * m[l];
            }
        }
        for s in &self.steps {
            let view = self.view(s);
            let (read, write) = sum_arena.split_at_mut(s.msg_offset * LANES);
            let msg = &mut write[..s.msg_len * LANES];
            let card = view.card;
            // The single pass's tests: below the guard or NaN marks the lane, `hi` by selects.
            let mut bad = [false; LANES];
            let mut hi = [0.0f64; LANES];
            sweep(&view, counters, bases, |o, bases, sv| {
                let mut acc = [0.0; LANES];
                for x in 0..card {
                    let mut p = [1.0; LANES];
                    for (&b, &st) in bases.iter().zip(sv) {
                        let row = lanes(read, b + x * st);
                        for l in 0..LANES {
                            p[l] *= row[l];
                        }
                    }
                    for l in 0..LANES {
                        acc[l] += p[l];
                    }
                }
                for l in 0..LANES {
                    bad[l] |= acc[l] < UNDERFLOW_GUARD || acc[l].is_nan();
                    hi[l] = if acc[l] > hi[l] { acc[l] } else { hi[l] };
                }
                msg[o * LANES..(o + 1) * LANES].copy_from_slice(&acc);
            });
            for l in 0..LANES {
                if bad[l] {
                    failed[l] = true;
                    continue;
                }
                let e = exponent(hi[l]);
                let scale = pow2(-e);
                for row in msg.chunks_exact_mut(LANES) {
                    row[l] *= scale;
                }
                total_exp[l] += e as i64;
            }
        }
        for l in 0..LANES {
            if dead[l] {
                // A factor forbids everything: Z = 0, settled without the fallback.
                ln_z[l] = f64::NEG_INFINITY;
                failed[l] = false;
                continue;
            }
            let roots: f64 = self
                .roots
                .iter()
                .map(|&r| sum_arena[self.steps[r].msg_offset * LANES + l].ln())
                .sum();
            // Summed as the single pass does: (Σ β max) + (Σ e) ln 2 + Σ ln roots.
            ln_z[l] = ln_z[l] + total_exp[l] as f64 * std::f64::consts::LN_2 + roots;
        }
        (ln_z, failed)
    }
}

/// The row of [`LANES`] numbers of entry `i` in a chunk.
#[inline(always)]
fn lanes(table: &[f64], i: usize) -> &[f64; LANES] {
    debug_assert!((i + 1) * LANES <= table.len());
    // SAFETY: as `kernel::at`: `i` is a plan-built entry index inside the chunk's arena, which
    // holds LANES numbers per entry.
    unsafe { &*(table.as_ptr().add(i * LANES) as *const [f64; LANES]) }
}

/// The e with x = m·2^e, m in [0.5, 1), for a positive normal `x` (as the single pass).
fn exponent(x: f64) -> i32 {
    ((x.to_bits() >> 52) & 0x7ff) as i32 - 1022
}

/// 2^e exactly, for e in the normal range.
fn pow2(e: i32) -> f64 {
    f64::from_bits(((1023 + e) as u64) << 52)
}

impl BatchWorkspace {
    /// Number of instances B.
    pub fn batch_size(&self) -> usize {
        self.batch
    }

    /// The maximising assignment of instance `b` from the last
    /// [`EliminationPlan::max_batch`] (empty if `b` is out of range).
    pub fn assignment(&self, b: usize) -> &[usize] {
        if b < self.batch {
            &self.assignments[b * self.num_vars..(b + 1) * self.num_vars]
        } else {
            &[]
        }
    }

    /// Where entry `i` of instance `b` lives in the arenas.
    fn slot(&self, b: usize, i: usize) -> usize {
        ((b / LANES) * self.arena_len + i) * LANES + b % LANES
    }

    fn check_instance(&self, b: usize) -> Result<()> {
        if b < self.batch {
            Ok(())
        } else {
            Err(Error::InvalidConfig {
                field: "instance".into(),
                value: b.to_string(),
                reason: format!("the batch has {} instances", self.batch),
            })
        }
    }

    /// Copies every factor's values of instance `b` at once, in the stored layout of
    /// [`Workspace::sorted_factor_tables`] (factor k at [`FactorLayout::offset`](super::FactorLayout::offset)).
    /// Entries should be finite or −∞ (not checked, as in the single workspace).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when `b` is out of range or `values` is not the total length of
    /// the tables.
    pub fn set_sorted_tables(&mut self, b: usize, values: &[f64]) -> Result<()> {
        self.check_instance(b)?;
        let len = self.single.sorted_factor_tables().len();
        if values.len() != len {
            return Err(Error::InvalidConfig {
                field: "values".into(),
                value: format!("{} entries", values.len()),
                reason: format!("all factor tables together hold {len} entries"),
            });
        }
        let first = self.slot(b, 0);
        for (i, &x) in values.iter().enumerate() {
            self.arena[first + i * LANES] = x;
        }
        Ok(())
    }

    /// Copies `values` (row-major over factor `id`'s *declared* scope) into instance `b`, as
    /// [`Workspace::set_factor_values`] does for a single instance.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when `b` is out of range, and as
    /// [`Workspace::set_factor_values`] (the instance is left unchanged).
    pub fn set_factor_values(&mut self, b: usize, id: FactorId, values: &[f64]) -> Result<()> {
        self.check_instance(b)?;
        // Validation and the declared-to-stored map of the single workspace, then a scatter.
        self.single.set_factor_values(id, values)?;
        let first = self.slot(b, 0);
        for i in self.single.factor_range(id)? {
            self.arena[first + i * LANES] = self.single.sorted_factor_tables()[i];
        }
        Ok(())
    }
}
