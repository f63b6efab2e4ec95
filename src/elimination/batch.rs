//! Batched passes: B instances of the same graph structure (B states of a minibatch, whose
//! factor values differ) on one compiled plan: max and argmax, ln Z, ln Z and the marginals, and
//! samples.
//!
//! A [`BatchWorkspace`] stores the instances in chunks of [`LANES`]; within a chunk every table
//! entry of its instances sits side by side (`chunk[entry · LANES + lane]`), so each kernel step
//! loads, multiplies, adds and compares whole rows of `LANES` numbers held in fixed-size arrays
//! (SIMD lanes), and the plan's index arithmetic (offsets, odometer) is paid once per entry per
//! chunk instead of once per entry per instance. A chunk runs a whole pass before the next
//! starts, so its working set stays that of a few single queries. The chunks are independent:
//! the plain calls run them one after the other on the calling thread (allocation-free); the
//! `_par` calls spread them over the current rayon pool, with the same results for any thread
//! count.
//!
//! Every instance gets exactly the arithmetic of a single query, in the same order, so the
//! results are bit-identical to B separate calls of [`EliminationPlan::max`],
//! [`EliminationPlan::ln_partition`], [`EliminationPlan::marginals`] and
//! [`EliminationPlan::sample`] (tests/batch.rs checks it). An instance whose linear-space sum
//! pass would underflow (or is infeasible) is redone alone by the single-instance pass, in a
//! single-instance workspace kept inside the batch workspace; so is every instance of a plan
//! with a hub step (more than 16 inputs, whose exponent-tracked products have no batched form).
//! Samples draw instance b from its own generator [`instance_rng`]`(seed, b)`, so they do not
//! depend on B, on the chunk or on the threads. After the workspace is built no sequential pass
//! allocates.

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

use super::exp::exp_nonpos;
use super::kernel::{bases_at, sweep};
use super::plan::{EliminationPlan, Workspace};
use super::sample::{pick, uniform01};
use super::sum_product::{HUB_INPUTS, UNDERFLOW_GUARD};
use crate::error::{Error, Result};
use crate::factor::VarId;
use crate::graph::FactorId;
use crate::memory::{MemoryCap, MemoryEstimate};
use crate::simd::avx2_method;

/// Instances per SIMD row: the batch is processed in chunks of this many instances, each chunk a
/// whole pass whose working set is that of [`LANES`] single queries (so it stays in cache).
pub const LANES: usize = 4;

/// Where the batched passes of a [`BatchWorkspace`] run ([`BatchWorkspace::set_parallelism`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Parallelism {
    /// On the calling thread, chunk after chunk, with no allocation (the default).
    #[default]
    Sequential,
    /// The chunks of [`LANES`] instances spread over the threads of the current rayon pool;
    /// the same bits as [`Sequential`](Self::Sequential) for any number of threads.
    Threads,
}

/// Preallocated buffers for batched queries of B instances on one [`EliminationPlan`].
///
/// Build it with [`EliminationPlan::batch_workspace`]; every instance starts with the graph's
/// factor values. Refill instance b with [`set_factor_values`](BatchWorkspace::set_factor_values)
/// (declared layout, as [`Workspace::set_factor_values`]) or all its factors at once with
/// [`set_sorted_tables`](BatchWorkspace::set_sorted_tables) (stored layout, as
/// [`Workspace::sorted_factor_tables_mut`]). Read the results of instance b with
/// [`assignment`](BatchWorkspace::assignment) (max), [`var_marginal`](BatchWorkspace::var_marginal),
/// [`factor_marginal`](BatchWorkspace::factor_marginal) and
/// [`copy_factor_marginal`](BatchWorkspace::copy_factor_marginal) (marginals) and
/// [`sample`](BatchWorkspace::sample) (samples).
#[derive(Clone, Debug)]
pub struct BatchWorkspace {
    plan_id: u64,
    batch: usize,
    /// Whether the batched passes spread their chunks over rayon's threads.
    parallelism: Parallelism,
    num_vars: usize,
    /// Entries of one instance's arena (inputs, then messages).
    arena_len: usize,
    /// Entries of one instance's input tables (the prefix of the arena).
    input_len: usize,
    /// Σ of the cardinalities: one instance's variable marginals.
    var_len: usize,
    /// The plan has a hub step (exponent tracking): sum-type passes then run instance by instance
    /// through the single-instance pass, which is the exact same arithmetic.
    by_instance: bool,
    /// Max-pass arena: chunk c, entry i, lane l at `(c · arena_len + i) · LANES + l`.
    arena: Vec<f64>,
    /// Best responses, the same layout over the message entries.
    argmax: Vec<u32>,
    /// Sum-pass arena (linear space), the layout of `arena`.
    sum_arena: Vec<f64>,
    /// Backward sum pass (factor marginals, then down messages), the layout of `arena`.
    dual: Vec<f64>,
    /// Per chunk, step and lane: the power of two the step's message was divided by.
    scale_exp: Vec<i32>,
    /// Maximising assignments, instance-major (`num_vars` per instance).
    assignments: Vec<usize>,
    /// Per instance: the last max or ln Z.
    values: Vec<f64>,
    /// Factor marginals in the stored layout, instance-major (`input_len` per instance).
    factor_marginals: Vec<f64>,
    /// Variable marginals, instance-major (`var_len` per instance).
    var_marginals: Vec<f64>,
    /// Samples, instance-major (`num_vars` per instance).
    samples: Vec<usize>,
    var_offsets: Vec<usize>,
    scratch: Scratch,
}

/// What one chunk needs besides its own slices; the parallel passes clone one per task.
#[derive(Clone, Debug)]
struct Scratch {
    counters: Vec<usize>,
    bases: Vec<usize>,
    /// One chunk's assignments during the backward max pass, interleaved (`var · LANES + lane`).
    chunk_assign: Vec<usize>,
    /// One chunk's variable marginals, interleaved.
    var_lanes: Vec<f64>,
    /// Prefix products of the backward sum pass, one row per input.
    pre: Vec<[f64; LANES]>,
    /// Weights of one variable's values while sampling.
    row: Vec<f64>,
    /// A single-instance workspace for validation and the exact log-space fallback.
    single: Workspace,
}

/// The slices of one chunk of [`LANES`] instances (the last chunk may hold fewer).
struct Chunk<'a> {
    /// Index of the chunk's first instance.
    first: usize,
    /// Instances in the chunk.
    len: usize,
    arena: &'a mut [f64],
    argmax: &'a mut [u32],
    sum_arena: &'a mut [f64],
    dual: &'a mut [f64],
    scale_exp: &'a mut [i32],
    values: &'a mut [f64],
    assignments: &'a mut [usize],
    factor_marginals: &'a mut [f64],
    var_marginals: &'a mut [f64],
    samples: &'a mut [usize],
}

/// A batched query.
#[derive(Clone, Copy, Debug)]
enum Pass {
    Max,
    LnZ { beta: f64 },
    Marginals { beta: f64 },
    Sample { beta: f64, seed: u64 },
}

/// The generator of instance `b` in [`EliminationPlan::sample_batch`] with seed `seed`:
/// `Xoshiro256PlusPlus::seed_from_u64(derive_seed(seed, b))` with
/// [`derive_seed`](crate::rng::derive_seed) (SplitMix64 over `seed + (b + 1) · γ`), the same as
/// [`stream_rng(seed, b)`](crate::eval::stream_rng). Drawing from the single-instance
/// [`EliminationPlan::sample`] with this generator gives instance b's sample.
pub fn instance_rng(seed: u64, b: usize) -> Xoshiro256PlusPlus {
    Xoshiro256PlusPlus::seed_from_u64(crate::rng::derive_seed(seed, b as u64))
}

impl EliminationPlan {
    /// A workspace for batched queries over `batch` instances, each holding a copy of the graph's
    /// factor values.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for `batch` = 0, and [`Error::ResourceLimit`] when its buffers
    /// (about 3 × B × (inputs + messages) numbers and B × (inputs + Σ cardinalities) marginals,
    /// B rounded up to a multiple of [`LANES`]) would exceed `cap` (checked before allocating).
    pub fn batch_workspace(&self, batch: usize, cap: MemoryCap) -> Result<BatchWorkspace> {
        if batch == 0 {
            return Err(Error::InvalidConfig {
                field: "batch".into(),
                value: "0".into(),
                reason: "a batch holds at least one instance".into(),
            });
        }
        let msgs = (self.arena_len - self.input_len) as u128;
        let var_len = *self.var_offsets.last().unwrap_or(&0);
        let padded = (batch as u128).div_ceil(LANES as u128) * LANES as u128;
        let chunks = batch.div_ceil(LANES);
        let mut need = MemoryEstimate::new("batched elimination workspace");
        need.add_u128::<f64>(3 * padded * self.arena_len as u128)
            .add_u128::<u32>(padded * msgs)
            .add_u128::<i32>(padded * self.steps.len() as u128)
            .add_u128::<usize>((2 * batch + LANES) as u128 * self.cards.len() as u128)
            .add_u128::<f64>(batch as u128 * (1 + self.input_len + var_len) as u128)
            .add_u128::<f64>(LANES as u128 * (var_len + self.max_inputs) as u128)
            .add_u128::<f64>(4 * self.arena_len as u128);
        cap.check(&need)?;
        let mut arena = vec![0.0; chunks * self.arena_len * LANES];
        // (A plan without inputs or messages has an empty arena: nothing to initialise.)
        for chunk in arena.chunks_exact_mut((self.arena_len * LANES).max(1)) {
            for (i, &x) in self.initial.iter().enumerate() {
                chunk[i * LANES..(i + 1) * LANES].fill(x);
            }
        }
        Ok(BatchWorkspace {
            parallelism: Parallelism::Sequential,
            plan_id: self.id,
            batch,
            num_vars: self.cards.len(),
            arena_len: self.arena_len,
            input_len: self.input_len,
            var_len,
            by_instance: self.steps.iter().any(|s| s.num_inputs > HUB_INPUTS),
            sum_arena: vec![0.0; arena.len()],
            dual: vec![0.0; arena.len()],
            arena,
            argmax: vec![0; chunks * self.message_entries() * LANES],
            scale_exp: vec![0; chunks * self.steps.len() * LANES],
            assignments: vec![0; self.cards.len() * batch],
            values: vec![0.0; batch],
            factor_marginals: vec![0.0; self.input_len * batch],
            var_marginals: vec![0.0; var_len * batch],
            samples: vec![0; self.cards.len() * batch],
            var_offsets: self.var_offsets.clone(),
            scratch: Scratch {
                counters: vec![0; self.max_width + 1],
                bases: vec![0; 2 * self.max_inputs + 1],
                chunk_assign: vec![0; self.cards.len() * LANES],
                var_lanes: vec![0.0; var_len * LANES],
                pre: vec![[0.0; LANES]; self.max_inputs],
                row: vec![0.0; self.max_card],
                single: self.workspace(),
            },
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
    /// allocation on the calling thread ([`Parallelism::Sequential`], the default). Under
    /// [`Parallelism::Threads`] ([`BatchWorkspace::set_parallelism`]) the chunks are spread over
    /// the threads of the current rayon pool (run it inside `ThreadPool::install` to choose the
    /// pool), with the same bits for any number of threads — every chunk is computed alone, as
    /// on one thread — and a little allocation per call (rayon's tasks and one scratch copy
    /// per task). The same holds for every batched pass.
    pub fn max_batch<'w>(&self, ws: &'w mut BatchWorkspace) -> Result<&'w [f64]> {
        self.run_batch(ws, Pass::Max)?;
        Ok(&ws.values)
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
        self.run_batch(ws, Pass::LnZ { beta })?;
        Ok(&ws.values)
    }

    /// [`marginals`](EliminationPlan::marginals) for every instance of the batch: returns the B
    /// values of ln Z and leaves, per instance b, the marginals over every factor's scope
    /// ([`BatchWorkspace::copy_factor_marginal`] in the declared layout, or the zero-copy
    /// [`BatchWorkspace::factor_marginal`] for a factor declared sorted) and every variable
    /// ([`BatchWorkspace::var_marginal`]). NaN marginals for an infeasible instance (ln Z = −∞).
    ///
    /// Bit-identical to B single queries: the forward and backward passes run in rows of
    /// [`LANES`] instances with the single pass's operations in its order, and an instance whose
    /// linear-space pass would underflow is redone alone, exactly, in log space (as is every
    /// instance of a plan with a step of more than 16 inputs, whose exponent-tracked products
    /// have no batched form).
    ///
    /// # Errors
    /// [`Error::InvalidBeta`] unless `beta` is positive and finite; [`Error::WorkspaceMismatch`].
    ///
    /// # Complexity
    /// About three batched forward passes: O(B × Σ combined-table entries × inputs per step); no
    /// allocation except, once per workspace, the log-space fallback's scratch table.
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::{CoordinationGraph, Factor, FactorId, VarId};
    /// use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
    /// use coordinated_rl::memory::MemoryCap;
    /// let f = Factor::new(vec![VarId::new(0)], vec![2], vec![0.0, 0.0])?;
    /// let graph = CoordinationGraph::new(vec![2], vec![f])?;
    /// let plan = EliminationPlan::new(&graph, &PlanOptions::default())?;
    /// let mut ws = plan.batch_workspace(2, MemoryCap::DEFAULT)?;
    /// // Instance 1 makes value 1 twice as likely.
    /// ws.set_factor_values(1, FactorId::new(0), &[0.0, 2f64.ln()])?;
    /// let ln_z = plan.marginals_batch(&mut ws, 1.0)?.to_vec();
    /// assert!((ln_z[0] - 2f64.ln()).abs() < 1e-12 && (ln_z[1] - 3f64.ln()).abs() < 1e-12);
    /// assert!((ws.var_marginal(1, VarId::new(0))[1] - 2.0 / 3.0).abs() < 1e-12);
    /// assert_eq!(ws.factor_marginal(0, FactorId::new(0))?, &[0.5, 0.5]);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn marginals_batch<'w>(&self, ws: &'w mut BatchWorkspace, beta: f64) -> Result<&'w [f64]> {
        self.run_batch(ws, Pass::Marginals { beta })?;
        Ok(&ws.values)
    }

    /// One exact sample from p(x) ∝ exp(β Σ_k f_k(x)) for every instance of the batch: returns
    /// the B samples, instance-major (`num_vars` per instance; also [`BatchWorkspace::sample`]).
    ///
    /// Instance b draws from its own generator, [`instance_rng(seed, b)`](instance_rng), so its
    /// sample is what [`sample`](EliminationPlan::sample) returns for that instance with that
    /// generator (bit for bit: the same forward messages and the same draws), whatever B, the
    /// instance's chunk or the thread count.
    ///
    /// # Errors
    /// [`Error::InvalidBeta`], [`Error::WorkspaceMismatch`], and [`Error::Infeasible`] when some
    /// instance has −∞ log-potential everywhere (the other samples are then not all drawn).
    ///
    /// # Complexity
    /// A batched forward sum pass plus O(Σ_steps card × inputs) per instance; no allocation.
    pub fn sample_batch<'w>(
        &self,
        ws: &'w mut BatchWorkspace,
        beta: f64,
        seed: u64,
    ) -> Result<&'w [usize]> {
        self.run_batch(ws, Pass::Sample { beta, seed })?;
        Ok(&ws.samples)
    }

    /// Validates, then runs `pass` over every chunk, in order on this thread or over rayon
    /// ([`BatchWorkspace::set_parallelism`]).
    fn run_batch(&self, ws: &mut BatchWorkspace, pass: Pass) -> Result<()> {
        self.check_batch(ws)?;
        let parallel = ws.parallelism == Parallelism::Threads;
        match pass {
            Pass::Max => {}
            Pass::LnZ { beta } | Pass::Marginals { beta } | Pass::Sample { beta, .. } => {
                if !(beta > 0.0 && beta.is_finite()) {
                    return Err(Error::InvalidBeta { beta });
                }
            }
        }
        let by_instance = ws.by_instance;
        let (batch, n) = (ws.batch, ws.num_vars);
        let (a_len, m_len, s_len) = (
            self.arena_len * LANES,
            (self.arena_len - self.input_len) * LANES,
            self.steps.len() * LANES,
        );
        let (f_len, v_len) = (ws.input_len * LANES, ws.var_len * LANES);
        let BatchWorkspace {
            arena,
            argmax,
            sum_arena,
            dual,
            scale_exp,
            values,
            assignments,
            factor_marginals,
            var_marginals,
            samples,
            scratch,
            ..
        } = ws;
        // Per-instance outputs may be empty (no variables, no inputs): chunk them with a
        // non-zero size and pad the iterators so the zip never stops early.
        fn rows<T>(v: &mut [T], len: usize) -> impl Iterator<Item = &mut [T]> {
            let empty = v.is_empty();
            v.chunks_mut(len.max(1))
                .chain(std::iter::repeat_with(|| &mut [][..]))
                .map(move |c| if empty { &mut [][..] } else { c })
        }
        let chunks = rows(arena, a_len)
            .zip(rows(argmax, m_len))
            .zip(rows(sum_arena, a_len))
            .zip(rows(dual, a_len))
            .zip(rows(scale_exp, s_len))
            .zip(values.chunks_mut(LANES))
            .zip(rows(assignments, LANES * n))
            .zip(rows(factor_marginals, f_len))
            .zip(rows(var_marginals, v_len))
            .zip(rows(samples, LANES * n))
            .enumerate()
            .map(
                |(
                    c,
                    (((((((((arena, argmax), sum_arena), dual), scale_exp), values), a), f), v), x),
                )| {
                    Chunk {
                        first: c * LANES,
                        len: LANES.min(batch - c * LANES),
                        arena,
                        argmax,
                        sum_arena,
                        dual,
                        scale_exp,
                        values,
                        assignments: a,
                        factor_marginals: f,
                        var_marginals: v,
                        samples: x,
                    }
                },
            );
        if parallel {
            use rayon::prelude::*;
            let chunks: Vec<Chunk<'_>> = chunks.collect();
            let proto: &Scratch = scratch;
            chunks.into_par_iter().try_for_each_init(
                || proto.clone(),
                |sc, mut ch| self.run_chunk(pass, by_instance, sc, &mut ch),
            )
        } else {
            for mut ch in chunks {
                self.run_chunk(pass, by_instance, scratch, &mut ch)?;
            }
            Ok(())
        }
    }

    /// One pass over one chunk.
    fn run_chunk(
        &self,
        pass: Pass,
        by_instance: bool,
        sc: &mut Scratch,
        ch: &mut Chunk<'_>,
    ) -> Result<()> {
        let n = self.cards.len();
        let beta = match pass {
            Pass::Max => {
                self.max_lanes(sc, ch);
                return Ok(());
            }
            Pass::LnZ { beta } | Pass::Marginals { beta } | Pass::Sample { beta, .. } => beta,
        };
        let (ln_z, failed) = if by_instance {
            ([0.0; LANES], [true; LANES])
        } else {
            self.sum_chunk(
                beta,
                ch.arena,
                ch.sum_arena,
                ch.scale_exp,
                &mut sc.counters,
                &mut sc.bases,
            )
        };
        if let Pass::Marginals { .. } = pass
            && failed[..ch.len].iter().any(|&f| !f)
        {
            self.marginal_lanes(sc, ch);
        }
        for lane in 0..ch.len {
            let b = ch.first + lane;
            let single = failed[lane] || ln_z[lane] == f64::NEG_INFINITY;
            if single {
                // The exact single-instance pass, as a single query would run it.
                let tables = sc.single.sorted_factor_tables_mut();
                for (i, t) in tables.iter_mut().enumerate() {
                    *t = ch.arena[i * LANES + lane];
                }
            }
            match pass {
                Pass::Max => unreachable!("handled above"),
                Pass::LnZ { .. } => {
                    ch.values[lane] = if single {
                        self.ln_partition(&mut sc.single, beta)?
                    } else {
                        ln_z[lane]
                    };
                }
                Pass::Marginals { .. } => {
                    let f = &mut ch.factor_marginals[lane * self.input_len..][..self.input_len];
                    let vl = sc.var_lanes.len() / LANES;
                    let v = &mut ch.var_marginals[lane * vl..][..vl];
                    if single {
                        ch.values[lane] = self.marginals(&mut sc.single, beta)?;
                        f.copy_from_slice(&sc.single.dual[..self.input_len]);
                        v.copy_from_slice(&sc.single.var_marginals);
                    } else {
                        ch.values[lane] = ln_z[lane];
                        for (i, x) in f.iter_mut().enumerate() {
                            *x = ch.dual[i * LANES + lane];
                        }
                        for (j, x) in v.iter_mut().enumerate() {
                            *x = sc.var_lanes[j * LANES + lane];
                        }
                    }
                }
                Pass::Sample { seed, .. } => {
                    let mut rng = instance_rng(seed, b);
                    let out = &mut ch.samples[lane * n..(lane + 1) * n];
                    if single {
                        out.copy_from_slice(self.sample(&mut sc.single, beta, &mut rng)?);
                    } else {
                        self.draw_lane(ch.sum_arena, lane, out, sc, &mut rng);
                    }
                }
            }
        }
        Ok(())
    }

    /// The max pass (forward and backward) over one chunk.
    fn max_lanes(&self, sc: &mut Scratch, ch: &mut Chunk<'_>) {
        let n = self.cards.len();
        let Scratch {
            counters,
            bases,
            chunk_assign,
            ..
        } = sc;
        let (arena, argmax) = (&mut *ch.arena, &mut *ch.argmax);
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
        for lane in 0..ch.len {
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
            ch.values[lane] = value;
            let a = &mut ch.assignments[lane * n..(lane + 1) * n];
            for (v, x) in a.iter_mut().enumerate() {
                *x = chunk_assign[v * LANES + lane];
            }
        }
    }

    avx2_method! {
        /// The linear-space backward pass of `downward_linear` (sum_product.rs) over one chunk,
        /// in rows of [`LANES`]: the same operations in the same order per lane (a row whose δ
        /// is 0 adds exact zeros where the single pass skips). Lanes that failed or are
        /// infeasible are overwritten by their single-instance results afterwards.
        fn marginal_lanes / marginal_lanes_avx2 => marginal_lanes_any(
            &self,
            sc: &mut Scratch,
            ch: &mut Chunk<'_>,
        )
    }

    #[inline(always)]
    fn marginal_lanes_any(&self, sc: &mut Scratch, ch: &mut Chunk<'_>) {
        let Scratch {
            counters,
            bases,
            var_lanes,
            pre,
            ..
        } = sc;
        let (sa, dual, scale_exp) = (&*ch.sum_arena, &mut *ch.dual, &*ch.scale_exp);
        dual.fill(0.0);
        var_lanes.fill(0.0);
        for &r in &self.roots {
            let off = self.steps[r].msg_offset * LANES;
            for l in 0..LANES {
                dual[off + l] = 1.0 / sa[off + l];
            }
        }
        for (si, s) in self.steps.iter().enumerate().rev() {
            let view = self.view(s);
            let card = view.card;
            let nf = s.factor_inputs;
            let scale: [f64; LANES] = std::array::from_fn(|l| pow2(-scale_exp[si * LANES + l]));
            let (targets, own) = dual.split_at_mut(s.msg_offset * LANES);
            let down = &own[..s.msg_len * LANES];
            let vo = self.var_offsets[s.var];
            let vm = &mut var_lanes[vo * LANES..(vo + card) * LANES];
            if let Some(map) = self.small_map(s) {
                let inputs = self.step_inputs(s);
                macro_rules! go {
                    ($c:literal, $m:literal) => {
                        backward_lanes::<$c, $m>(
                            down,
                            scale,
                            sa,
                            targets,
                            vm,
                            map,
                            strides_v(inputs),
                            nf,
                        )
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
                continue;
            }
            sweep(&view, counters, bases, |o, bases, sv| {
                let dr = lanes(down, o);
                let d: [f64; LANES] = std::array::from_fn(|l| dr[l] * scale[l]);
                let m = bases.len();
                for x in 0..card {
                    let mut acc = d;
                    for k in 0..m {
                        pre[k] = acc;
                        let row = lanes(sa, bases[k] + x * sv[k]);
                        for l in 0..LANES {
                            acc[l] *= row[l];
                        }
                    }
                    let vrow = lanes_mut(vm, x);
                    for l in 0..LANES {
                        vrow[l] += acc[l];
                    }
                    let mut suffix = [1.0; LANES];
                    for k in (0..m).rev() {
                        let i = bases[k] + x * sv[k];
                        let row = lanes(sa, i);
                        let t = lanes_mut(targets, i);
                        for l in 0..LANES {
                            t[l] += if k < nf {
                                acc[l]
                            } else {
                                pre[k][l] * suffix[l]
                            };
                            suffix[l] *= row[l];
                        }
                    }
                }
            });
        }
        for &c in &self.constants {
            dual[c * LANES..(c + 1) * LANES].fill(1.0);
        }
    }

    /// The backward draw of `sample` (sample.rs) for one linear-space lane of a chunk.
    fn draw_lane<R: rand::Rng + ?Sized>(
        &self,
        sa: &[f64],
        lane: usize,
        out: &mut [usize],
        sc: &mut Scratch,
        rng: &mut R,
    ) {
        for s in self.steps.iter().rev() {
            bases_at(self, s, out, &mut sc.bases);
            let inputs = self.step_inputs(s);
            let w = &mut sc.row[..s.card];
            let mut total = 0.0;
            for (x, wx) in w.iter_mut().enumerate() {
                let mut p = 1.0;
                for (inp, &b) in inputs.iter().zip(sc.bases.iter()) {
                    p *= sa[(b + x * inp.stride_v) * LANES + lane];
                }
                *wx = p;
                total += p;
            }
            out[s.var] = pick(w, total, uniform01(rng));
        }
    }

    avx2_method! {
        /// The forward max pass over one chunk of [`LANES`] interleaved instances, in 256-bit
        /// lanes where the CPU has them (the same IEEE operations, so the same bits).
        fn max_chunk / max_chunk_avx2 => max_chunk_any(
            &self,
            arena: &mut [f64],
            argmax: &mut [u32],
            counters: &mut [usize],
            bases: &mut [usize],
        )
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

    avx2_method! {
        /// The linear-space forward sum pass over one chunk: per lane ln Z (−∞ when a factor forbids
        /// everything) and whether the lane underflowed (then its ln Z is meaningless and the lane
        /// needs the log-space pass).
        fn sum_chunk / sum_chunk_avx2 => sum_chunk_any(
            &self,
            beta: f64,
            arena: &[f64],
            sum_arena: &mut [f64],
            scale_exp: &mut [i32],
            counters: &mut [usize],
            bases: &mut [usize],
        ) -> ([f64; LANES], [bool; LANES])
    }

    #[inline(always)]
    fn sum_chunk_any(
        &self,
        beta: f64,
        arena: &[f64],
        sum_arena: &mut [f64],
        scale_exp: &mut [i32],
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
        for (si, s) in self.steps.iter().enumerate() {
            let view = self.view(s);
            let (read, write) = sum_arena.split_at_mut(s.msg_offset * LANES);
            let msg = &mut write[..s.msg_len * LANES];
            let card = view.card;
            // The single pass's tests: below the guard or NaN marks the lane, `hi` by selects.
            let mut bad = [false; LANES];
            let mut hi = [0.0f64; LANES];
            if let Some(map) = self.small_map(s) {
                let inputs = self.step_inputs(s);
                macro_rules! go {
                    ($c:literal, $m:literal) => {
                        forward_lanes::<$c, $m>(
                            read,
                            msg,
                            map,
                            strides_v(inputs),
                            &mut bad,
                            &mut hi,
                        )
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
            } else {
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
            }
            for l in 0..LANES {
                if bad[l] {
                    failed[l] = true;
                    continue;
                }
                let e = exponent(hi[l]);
                scale_exp[si * LANES + l] = e;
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

/// The strides of the eliminated variable in a step's inputs, as an array.
#[inline(always)]
fn strides_v<const M: usize>(inputs: &[super::plan::Input]) -> [usize; M] {
    std::array::from_fn(|k| inputs[k].stride_v)
}

/// The forward step of a small mapped step (see `EliminationPlan::small_map`) in rows of
/// [`LANES`], with the single pass's operations in its order; updates the lanes' `bad` flags and
/// largest entries.
#[inline(always)]
fn forward_lanes<const C: usize, const M: usize>(
    read: &[f64],
    msg: &mut [f64],
    map: &[u32],
    sv: [usize; M],
    bad: &mut [bool; LANES],
    hi: &mut [f64; LANES],
) {
    for (o, offs) in map.chunks_exact(M).enumerate() {
        let mut acc = [0.0; LANES];
        for x in 0..C {
            let mut p = [1.0; LANES];
            for k in 0..M {
                let row = lanes(read, offs[k] as usize + x * sv[k]);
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
        *lanes_mut(msg, o) = acc;
    }
}

/// The backward step of a small mapped step in rows of [`LANES`] (the single pass's
/// `backward_mapped`, lane by lane; a δ of 0 adds exact zeros where the single pass skips).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn backward_lanes<const C: usize, const M: usize>(
    down: &[f64],
    scale: [f64; LANES],
    sa: &[f64],
    targets: &mut [f64],
    vm: &mut [f64],
    map: &[u32],
    sv: [usize; M],
    nf: usize,
) {
    for (o, offs) in map.chunks_exact(M).enumerate() {
        let dr = lanes(down, o);
        let d: [f64; LANES] = std::array::from_fn(|l| dr[l] * scale[l]);
        let b: [usize; M] = std::array::from_fn(|k| offs[k] as usize);
        for x in 0..C {
            let a: [[f64; LANES]; M] = std::array::from_fn(|k| *lanes(sa, b[k] + x * sv[k]));
            let mut pre = [[0.0; LANES]; M];
            let mut acc = d;
            for k in 0..M {
                pre[k] = acc;
                for l in 0..LANES {
                    acc[l] *= a[k][l];
                }
            }
            let vrow = lanes_mut(vm, x);
            for l in 0..LANES {
                vrow[l] += acc[l];
            }
            let mut suffix = [1.0; LANES];
            for k in (0..M).rev() {
                let t = lanes_mut(targets, b[k] + x * sv[k]);
                for l in 0..LANES {
                    t[l] += if k < nf {
                        acc[l]
                    } else {
                        pre[k][l] * suffix[l]
                    };
                    suffix[l] *= a[k][l];
                }
            }
        }
    }
}

/// Mutable [`lanes`].
#[inline(always)]
fn lanes_mut(table: &mut [f64], i: usize) -> &mut [f64; LANES] {
    debug_assert!((i + 1) * LANES <= table.len());
    // SAFETY: as `lanes`.
    unsafe { &mut *(table.as_mut_ptr().add(i * LANES) as *mut [f64; LANES]) }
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
    /// Whether the batched passes on this workspace run on the calling thread (the default) or
    /// over rayon's threads; the results are the same bits either way.
    pub fn set_parallelism(&mut self, parallelism: Parallelism) {
        self.parallelism = parallelism;
    }

    /// [`set_parallelism`](Self::set_parallelism) as a builder step.
    pub fn with_parallelism(mut self, parallelism: Parallelism) -> Self {
        self.parallelism = parallelism;
        self
    }

    /// The workspace's [`Parallelism`].
    pub fn parallelism(&self) -> Parallelism {
        self.parallelism
    }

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

    /// The marginal distribution of variable `v` in instance `b` from the last
    /// [`EliminationPlan::marginals_batch`] (empty if `b` or `v` is out of range; NaN if the
    /// instance is infeasible), as [`Workspace::var_marginal`].
    pub fn var_marginal(&self, b: usize, v: VarId) -> &[f64] {
        match self.var_offsets.get(v.index() + 1) {
            Some(&end) if b < self.batch => {
                let base = b * self.var_len;
                &self.var_marginals[base + self.var_offsets[v.index()]..base + end]
            }
            _ => &[],
        }
    }

    /// The marginal over factor `id`'s scope in instance `b` from the last
    /// [`EliminationPlan::marginals_batch`], row-major over its scope, which must have been
    /// declared sorted, as [`Workspace::factor_marginal`].
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when `b` is out of range, [`Error::UnknownFactor`], or
    /// [`Error::UnsortedScope`] for a factor declared unsorted (read it with
    /// [`copy_factor_marginal`](BatchWorkspace::copy_factor_marginal)).
    pub fn factor_marginal(&self, b: usize, id: FactorId) -> Result<&[f64]> {
        self.check_instance(b)?;
        let r = self.scratch.single.direct_range(id)?;
        let base = b * self.input_len;
        Ok(&self.factor_marginals[base + r.start..base + r.end])
    }

    /// Copies the marginal over factor `id`'s scope in instance `b` from the last
    /// [`EliminationPlan::marginals_batch`] into `out`, row-major over its *declared* scope, as
    /// [`Workspace::copy_factor_marginal`].
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when `b` is out of range, [`Error::UnknownFactor`], or
    /// [`Error::TableLength`] when `out` is not the factor's size.
    pub fn copy_factor_marginal(&self, b: usize, id: FactorId, out: &mut [f64]) -> Result<()> {
        self.check_instance(b)?;
        let base = b * self.input_len;
        self.scratch.single.copy_declared(
            &self.factor_marginals[base..base + self.input_len],
            id,
            out,
        )
    }

    /// The sample of instance `b` from the last [`EliminationPlan::sample_batch`], by variable
    /// index (empty if `b` is out of range).
    pub fn sample(&self, b: usize) -> &[usize] {
        if b < self.batch {
            &self.samples[b * self.num_vars..(b + 1) * self.num_vars]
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
        let len = self.scratch.single.sorted_factor_tables().len();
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
        self.scratch.single.set_factor_values(id, values)?;
        let first = self.slot(b, 0);
        for i in self.scratch.single.factor_range(id)? {
            self.arena[first + i * LANES] = self.scratch.single.sorted_factor_tables()[i];
        }
        Ok(())
    }
}
