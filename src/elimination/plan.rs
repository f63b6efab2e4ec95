//! The compiled elimination structure and its reusable workspace.
//!
//! Compilation runs bucket elimination symbolically: every factor goes to the bucket of its
//! earliest-eliminated variable; eliminating a variable combines its bucket over the union of
//! the scopes (the *clique*) and sends a message over the clique minus the variable to the bucket
//! of the message's earliest variable. The plan records, for each step, where each input table
//! lives in one flat arena and its strides over the clique, so a query is nothing but loops over
//! preallocated numbers.
//!
//! The arena layout is shared by every pass: first the input factor tables (in factor order),
//! then the messages (in step order). A message therefore always lives after every table it is
//! computed from, which lets a pass split the arena into a read part and a write part.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use super::layout::{FactorLayout, InputLayout};
use super::maxplus::MaxPlusOptions;
use super::order::{EliminationOrder, OrderHeuristic};
use crate::error::{Error, Result};
use crate::factor::VarId;
use crate::graph::{CoordinationGraph, FactorId};

/// Largest index map (outer entries × inputs) one step gets; larger steps use the odometer.
const MAP_STEP_LIMIT: usize = 1 << 16;
/// Largest total of index-map entries per plan (64 MiB of u32 offsets).
const MAP_TOTAL_LIMIT: usize = 1 << 24;

/// Default cap on the table entries one elimination pass may create (2²⁸ ≈ 268 million).
pub const DEFAULT_MAX_ENTRIES: u64 = 1 << 28;

/// How to compile an [`EliminationPlan`].
///
/// Defaults: min-fill ordering, no user order, a cap of [`DEFAULT_MAX_ENTRIES`] table entries,
/// no max-plus fallback.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlanOptions {
    /// Heuristic used when `order` is `None`.
    pub heuristic: OrderHeuristic,
    /// A user-given elimination order (a permutation of all variables); overrides `heuristic`.
    pub order: Option<Vec<VarId>>,
    /// Largest total number of combined-table entries the plan may create; compilation fails
    /// with [`Error::TableTooLarge`] before allocating anything bigger.
    pub max_entries: u64,
    /// Off (`None`) by default. When set, [`maximize`](super::maximize) answers a graph whose
    /// exact plan exceeds `max_entries` with [`MaxPlus`](super::MaxPlus) under these options
    /// instead of failing, and says so in its result. [`EliminationPlan::new`] ignores it.
    pub max_plus_fallback: Option<MaxPlusOptions>,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            heuristic: OrderHeuristic::MinFill,
            order: None,
            max_entries: DEFAULT_MAX_ENTRIES,
            max_plus_fallback: None,
        }
    }
}

/// One input table of an elimination step.
#[derive(Clone, Copy, Debug)]
pub(super) struct Input {
    /// Start of the table in the arena.
    pub offset: usize,
    /// Number of entries.
    pub len: usize,
    /// Stride of the step's eliminated variable in this table.
    pub stride_v: usize,
    /// True for a message from an earlier step, false for a user factor.
    pub is_message: bool,
}

/// One elimination step: combine the inputs over (outer scope, v), reduce over v.
#[derive(Clone, Debug)]
pub(super) struct Step {
    /// The eliminated variable.
    pub var: usize,
    /// Its cardinality.
    pub card: usize,
    /// Where this step's message (over the outer scope, sorted) starts in the arena.
    pub msg_offset: usize,
    /// Number of message entries (product of the outer cardinalities).
    pub msg_len: usize,
    /// Range of the outer scope in `outer_vars` / `outer_cards` / `outer_strides`.
    pub outer_start: usize,
    /// Number of outer variables.
    pub width: usize,
    /// Range of the inputs in `inputs`.
    pub inputs_start: usize,
    /// Number of inputs.
    pub num_inputs: usize,
    /// How many of them are user factors: the inputs list factors first, then messages (a
    /// bucket receives every factor before the first message exists).
    pub factor_inputs: usize,
    /// Start of this step's `width × num_inputs` block in `strides` and `rewinds`.
    pub strides_start: usize,
    /// Start of this step's index map in `maps` (`msg_len × num_inputs` offsets), or
    /// `usize::MAX` when the step is too large to map and runs the odometer instead.
    pub map_start: usize,
}

/// A compiled elimination structure: order, intermediate scopes and index maps.
///
/// The plan is immutable and `Sync`: share it across threads and give each thread its own
/// [`Workspace`]. It answers three queries over the factors' current values:
/// [`max`](EliminationPlan::max), [`ln_partition`](EliminationPlan::ln_partition) /
/// [`marginals`](EliminationPlan::marginals), and [`sample`](EliminationPlan::sample).
///
/// # Complexity
/// Compilation: the ordering heuristic plus O(Σ clique sizes). Each query:
/// O(Σ entries of the combined tables) — exponential in the induced width, linear in the number
/// of variables — and no heap allocation.
#[derive(Clone, Debug)]
pub struct EliminationPlan {
    pub(super) id: u64,
    pub(super) cards: Vec<usize>,
    pub(super) order: EliminationOrder,
    pub(super) factor_offsets: Vec<usize>,
    pub(super) factor_lens: Vec<usize>,
    /// Declared and stored layouts of the input factors (shared with every workspace).
    pub(super) layout: Arc<InputLayout>,
    /// Arena offsets of factors over the empty scope (constants).
    pub(super) constants: Vec<usize>,
    /// Length of the input prefix of the arena.
    pub(super) input_len: usize,
    pub(super) arena_len: usize,
    pub(super) steps: Vec<Step>,
    pub(super) inputs: Vec<Input>,
    pub(super) outer_vars: Vec<usize>,
    pub(super) outer_cards: Vec<usize>,
    /// Row-major strides of each step's message over its outer scope.
    pub(super) outer_strides: Vec<usize>,
    /// `strides[start + j * m + k]`: stride of outer variable j in input k.
    pub(super) strides: Vec<usize>,
    /// `rewinds[..] = strides[..] * (card_j − 1)`: what to subtract when counter j wraps.
    pub(super) rewinds: Vec<usize>,
    /// Index maps of the small steps (see [`Step::map_start`]).
    pub(super) maps: Vec<u32>,
    /// Steps whose message has an empty scope (one per connected component).
    pub(super) roots: Vec<usize>,
    /// Offsets of each variable's marginal in the workspace's marginal buffer.
    pub(super) var_offsets: Vec<usize>,
    pub(super) initial: Vec<f64>,
    pub(super) max_card: usize,
    pub(super) max_width: usize,
    pub(super) max_inputs: usize,
    pub(super) max_clique: usize,
    pub(super) combined_entries: u128,
}

static NEXT_PLAN_ID: AtomicU64 = AtomicU64::new(1);

impl EliminationPlan {
    /// Compiles the elimination structure of `graph`.
    ///
    /// # Errors
    /// [`Error::InvalidOrder`] for a user order that is not a permutation of the variables, and
    /// [`Error::TableTooLarge`] when the order would create more than `options.max_entries`
    /// table entries (checked before anything is allocated).
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::{CoordinationGraph, Factor, VarId};
    /// use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
    /// let v = VarId::new;
    /// // Two agents that want to match: 1 if equal, 0 otherwise; agent 1 prefers action 1.
    /// let f = Factor::new(vec![v(0), v(1)], vec![2, 2], vec![1., 0., 0., 1.])?;
    /// let g = Factor::new(vec![v(1)], vec![2], vec![0., 0.5])?;
    /// let graph = CoordinationGraph::new(vec![2, 2], vec![f, g])?;
    /// let plan = EliminationPlan::new(&graph, &PlanOptions::default())?;
    /// let mut ws = plan.workspace();
    /// assert_eq!(plan.max(&mut ws)?, 1.5);
    /// assert_eq!(ws.assignment(), &[1, 1]);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn new(graph: &CoordinationGraph, options: &PlanOptions) -> Result<Self> {
        let order = match &options.order {
            Some(o) => EliminationOrder::given(graph, o.clone(), options.max_entries)?,
            None => {
                EliminationOrder::with_heuristic(graph, options.heuristic, options.max_entries)?
            }
        };
        Ok(Self::compile(graph, order))
    }

    /// Lays out the plan for a validated order (whose total size already passed the cap).
    fn compile(graph: &CoordinationGraph, order: EliminationOrder) -> Self {
        const NONE: u32 = u32::MAX;
        let n = graph.num_vars();
        let cards = graph.cards().to_vec();
        let mut pos = vec![0usize; n];
        for (p, v) in order.vars().iter().enumerate() {
            pos[v.index()] = p;
        }
        // Every table (factor or message): its scope in `scope_vars[scope_at[t]..scope_at[t+1]]`,
        // its arena offset and length. Buckets are linked lists through `next`, kept in
        // insertion order so inputs appear factors-first, by index.
        let num_tables = graph.num_factors() + n;
        let mut scope_vars: Vec<usize> = Vec::new();
        let mut scope_at: Vec<usize> = Vec::with_capacity(num_tables + 1);
        let mut table_offset: Vec<usize> = Vec::with_capacity(num_tables);
        let mut table_len: Vec<usize> = Vec::with_capacity(num_tables);
        let mut next: Vec<u32> = Vec::with_capacity(num_tables);
        let mut head = vec![NONE; n];
        let mut tail = vec![NONE; n];
        let push = |bucket: usize, t: u32, head: &mut [u32], tail: &mut [u32], next: &mut [u32]| {
            if tail[bucket] == NONE {
                head[bucket] = t;
            } else {
                next[tail[bucket] as usize] = t;
            }
            tail[bucket] = t;
        };
        scope_at.push(0);
        let mut factor_offsets = Vec::with_capacity(graph.num_factors());
        let mut factor_lens = Vec::with_capacity(graph.num_factors());
        let mut constants = Vec::new();
        let mut initial = Vec::new();
        for (k, f) in graph.factors().iter().enumerate() {
            let offset = initial.len();
            factor_offsets.push(offset);
            factor_lens.push(f.num_entries());
            initial.extend_from_slice(f.values());
            scope_vars.extend(f.scope().iter().map(|v| v.index()));
            scope_at.push(scope_vars.len());
            table_offset.push(offset);
            table_len.push(f.num_entries());
            next.push(NONE);
            match f.scope().iter().map(|v| v.index()).min_by_key(|&v| pos[v]) {
                Some(first) => push(first, k as u32, &mut head, &mut tail, &mut next),
                None => constants.push(offset),
            }
        }
        let input_len = initial.len();

        let mut steps: Vec<Step> = Vec::with_capacity(n);
        let mut maps: Vec<u32> = Vec::new();
        let mut inputs = Vec::new();
        let mut outer_vars = Vec::new();
        let mut outer_cards = Vec::new();
        let mut outer_strides = Vec::new();
        let mut strides = Vec::new();
        let mut rewinds = Vec::new();
        let mut roots = Vec::new();
        let mut next_offset = input_len;
        let mut combined: u128 = 0;
        let (mut max_card, mut max_width, mut max_inputs, mut max_clique) = (1, 0, 0, 1);
        let mut outer: Vec<usize> = Vec::new();
        let mut bucket: Vec<usize> = Vec::new();
        let mut own: Vec<usize> = Vec::new();
        for (s, v) in order.vars().iter().enumerate() {
            let v = v.index();
            bucket.clear();
            let mut t = head[v];
            while t != NONE {
                bucket.push(t as usize);
                t = next[t as usize];
            }
            outer.clear();
            for &t in &bucket {
                outer.extend(
                    scope_vars[scope_at[t]..scope_at[t + 1]]
                        .iter()
                        .filter(|&&u| u != v),
                );
            }
            outer.sort_unstable();
            outer.dedup();
            let outer_start = outer_vars.len();
            outer_vars.extend_from_slice(&outer);
            outer_cards.extend(outer.iter().map(|&u| cards[u]));
            let ocards = &outer_cards[outer_start..];
            let msg_len: usize = ocards.iter().product();
            let mut acc = 1;
            let ostr_start = outer_strides.len();
            outer_strides.resize(ostr_start + outer.len(), 0);
            for (st, &c) in outer_strides[ostr_start..].iter_mut().zip(ocards).rev() {
                *st = acc;
                acc *= c;
            }
            // Strides of each input over (outer…, v): a merge of two sorted scopes.
            let strides_start = strides.len();
            strides.resize(strides_start + outer.len() * bucket.len(), 0);
            rewinds.resize(strides.len(), 0);
            let m = bucket.len();
            let inputs_start = inputs.len();
            for (k, &t) in bucket.iter().enumerate() {
                let sc = &scope_vars[scope_at[t]..scope_at[t + 1]];
                own.clear();
                own.resize(sc.len(), 0);
                let mut a = 1;
                for (st, &u) in own.iter_mut().zip(sc).rev() {
                    *st = a;
                    a *= cards[u];
                }
                let mut stride_v = 0;
                let mut j = 0;
                for (&u, &st) in sc.iter().zip(&own) {
                    if u == v {
                        stride_v = st;
                        continue;
                    }
                    while outer[j] != u {
                        j += 1;
                    }
                    strides[strides_start + j * m + k] = st;
                    rewinds[strides_start + j * m + k] = st * (ocards[j] - 1);
                }
                inputs.push(Input {
                    offset: table_offset[t],
                    len: table_len[t],
                    stride_v,
                    is_message: t >= graph.num_factors(),
                });
            }
            combined += (msg_len * cards[v]) as u128;
            max_card = max_card.max(cards[v]);
            max_width = max_width.max(outer.len());
            max_inputs = max_inputs.max(m);
            max_clique = max_clique.max(msg_len * cards[v]);
            steps.push(Step {
                var: v,
                card: cards[v],
                msg_offset: next_offset,
                msg_len,
                outer_start,
                width: outer.len(),
                inputs_start,
                num_inputs: m,
                factor_inputs: inputs[inputs_start..]
                    .iter()
                    .filter(|i| !i.is_message)
                    .count(),
                strides_start,
                map_start: usize::MAX,
            });
            // Small steps get an index map: the input offsets at every outer assignment,
            // computed once here so queries need no odometer.
            let map_len = msg_len * m;
            // Map offsets are u32: only when every table of this step lies below 2^32 (the
            // message of this step comes last, so its end bounds them all).
            let offsets_fit = next_offset + msg_len <= u32::MAX as usize;
            if offsets_fit && map_len <= MAP_STEP_LIMIT && maps.len() + map_len <= MAP_TOTAL_LIMIT {
                let step = steps.last_mut().expect("just pushed");
                step.map_start = maps.len();
                let bs = &strides[strides_start..];
                let mut counter = vec![0usize; outer.len()];
                for _ in 0..msg_len {
                    for (k, inp) in inputs[inputs_start..].iter().enumerate() {
                        let off: usize = counter
                            .iter()
                            .enumerate()
                            .map(|(j, &x)| x * bs[j * m + k])
                            .sum();
                        maps.push((inp.offset + off) as u32);
                    }
                    for j in (0..outer.len()).rev() {
                        counter[j] += 1;
                        if counter[j] < ocards[j] {
                            break;
                        }
                        counter[j] = 0;
                    }
                }
            }
            // This step's message becomes table `graph.num_factors() + s`.
            let t = (graph.num_factors() + s) as u32;
            scope_vars.extend_from_slice(&outer);
            scope_at.push(scope_vars.len());
            table_offset.push(next_offset);
            table_len.push(msg_len);
            next.push(NONE);
            match outer.iter().copied().min_by_key(|&u| pos[u]) {
                Some(first) => push(first, t, &mut head, &mut tail, &mut next),
                None => roots.push(s),
            }
            next_offset += msg_len;
        }
        debug_assert_eq!(combined, order.total_entries());
        let mut var_offsets = Vec::with_capacity(n + 1);
        let mut acc = 0;
        for &c in &cards {
            var_offsets.push(acc);
            acc += c;
        }
        var_offsets.push(acc);
        EliminationPlan {
            id: NEXT_PLAN_ID.fetch_add(1, Ordering::Relaxed),
            cards,
            order,
            factor_offsets,
            factor_lens,
            layout: Arc::new(InputLayout::new(graph)),
            constants,
            input_len,
            arena_len: next_offset,
            steps,
            inputs,
            outer_vars,
            outer_cards,
            outer_strides,
            strides,
            rewinds,
            maps,
            roots,
            var_offsets,
            initial,
            max_card,
            max_width,
            max_inputs,
            max_clique,
            combined_entries: combined,
        }
    }

    /// The predicted dominant allocations of one [`workspace`](Self::workspace), including the
    /// buffers its passes allocate later: three arenas of every factor and message entry
    /// (values, sum pass, dual), the argmax of every message entry, the variables' marginals,
    /// the exponents of the largest hub message, and the clique table the log-space marginal
    /// pass fills (the largest message times its variable's cardinality). For checking a
    /// [`MemoryCap`](crate::MemoryCap) before making one (the plan itself was bounded by
    /// [`PlanOptions::max_entries`]).
    ///
    /// ```
    /// use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
    /// use coordinated_rl::{CoordinationGraph, Factor, MemoryCap, VarId};
    /// let f = Factor::new(vec![VarId::new(0), VarId::new(1)], vec![2, 3], vec![0.0; 6])?;
    /// let g = CoordinationGraph::new(vec![2, 3], vec![f])?;
    /// let plan = EliminationPlan::new(&g, &PlanOptions::default())?;
    /// assert!(plan.workspace_estimate().bytes() >= 3 * 6 * 8);
    /// assert!(MemoryCap::from_bytes(16)?.check(&plan.workspace_estimate()).is_err());
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn workspace_estimate(&self) -> crate::memory::MemoryEstimate {
        let arena = self.arena_len as u128;
        let msgs = (self.arena_len - self.input_len) as u128;
        let marginals = *self.var_offsets.last().unwrap_or(&0) as u128;
        let hub = self
            .steps
            .iter()
            .filter(|s| s.num_inputs > super::sum_product::HUB_INPUTS)
            .map(|s| s.msg_len)
            .max()
            .unwrap_or(0);
        let mut need = crate::memory::MemoryEstimate::new("elimination workspace");
        need.add_u128::<f64>(arena.saturating_mul(3))
            .add_u128::<u32>(msgs)
            .add_u128::<f64>(marginals)
            .add::<i64>(hub)
            .add::<f64>(self.max_clique);
        need
    }

    /// A workspace for this plan, holding a copy of the graph's factor values.
    pub fn workspace(&self) -> Workspace {
        let msgs = self.arena_len - self.input_len;
        let mut arena = vec![0.0; self.arena_len];
        arena[..self.input_len].copy_from_slice(&self.initial);
        Workspace {
            plan_id: self.id,
            layout: Arc::clone(&self.layout),
            var_offsets: self.var_offsets.clone(),
            arena,
            argmax: vec![0; msgs],
            sum_arena: vec![0.0; self.arena_len],
            scale_exp: vec![0; self.steps.len()],
            dual: vec![0.0; self.arena_len],
            var_marginals: vec![0.0; *self.var_offsets.last().unwrap_or(&0)],
            assignment: vec![0; self.cards.len()],
            sample: vec![0; self.cards.len()],
            counters: vec![0; self.max_width + 1],
            bases: vec![0; 2 * self.max_inputs + 1], // offsets, then strides of v
            row: vec![0.0; self.max_card],
            prefix: vec![0.0; self.max_inputs],
            pre_exp: vec![0; self.max_inputs],
            row_exp: vec![0; self.max_card],
            msg_exp: vec![
                0;
                self.steps
                    .iter()
                    .filter(|s| s.num_inputs > super::sum_product::HUB_INPUTS)
                    .map(|s| s.msg_len)
                    .max()
                    .unwrap_or(0)
            ],
            clique: Vec::new(),
            sum_state: SumState::Stale,
            marginals_ready: false,
        }
    }

    /// The elimination order in use, with its induced width and cost.
    pub fn order(&self) -> &EliminationOrder {
        &self.order
    }

    /// Induced width of the order: the most variables in any message.
    pub fn induced_width(&self) -> usize {
        self.order.induced_width()
    }

    /// Σ of the combined-table sizes: the number of table entries one pass computes.
    pub fn total_entries(&self) -> u128 {
        self.combined_entries
    }

    /// Number of entries in all intermediate messages (what the plan keeps in memory per pass).
    pub fn message_entries(&self) -> usize {
        self.arena_len - self.input_len
    }

    /// Number of variables.
    pub fn num_vars(&self) -> usize {
        self.cards.len()
    }

    /// Number of input factors.
    pub fn num_factors(&self) -> usize {
        self.factor_offsets.len()
    }

    /// How factor `id`'s table is laid out in a workspace: its declared scope and cardinalities,
    /// its stored (sorted) scope, its place in [`Workspace::sorted_factor_tables`] and the map
    /// from declared to stored entries (precomputed when the plan was compiled).
    ///
    /// # Errors
    /// [`Error::UnknownFactor`] when `id` is out of range.
    pub fn factor_layout(&self, id: FactorId) -> Result<FactorLayout<'_>> {
        let k = self.layout.check_id(id)?;
        Ok(self.layout.view(k))
    }

    pub(crate) fn check(&self, ws: &Workspace) -> Result<()> {
        if ws.plan_id == self.id {
            Ok(())
        } else {
            Err(Error::WorkspaceMismatch)
        }
    }

    pub(super) fn step_inputs(&self, s: &Step) -> &[Input] {
        &self.inputs[s.inputs_start..s.inputs_start + s.num_inputs]
    }
}

/// Which sum-pass messages the workspace currently holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum SumState {
    /// None valid (values changed, or never run).
    Stale,
    /// Linear-space messages (max-normalised), for this β.
    Linear { beta: f64, ln_z: f64 },
    /// Log-space messages, for this β (the fallback when linear space would underflow).
    Log { beta: f64, ln_z: f64 },
}

/// Preallocated buffers for queries on one [`EliminationPlan`]; holds the factor values.
///
/// Refill the factors and re-run a pass: that is the cheap path, with no heap allocation.
/// Results (the maximising assignment, marginals, the last sample) are read from the workspace
/// after a pass.
///
/// # Factor layouts
/// Tables are given and read back in each factor's *declared* scope order (the order given to
/// [`Factor::new`](crate::Factor::new), last variable fastest) by
/// [`set_factor_values`](Workspace::set_factor_values),
/// [`copy_factor_values`](Workspace::copy_factor_values) and
/// [`copy_factor_marginal`](Workspace::copy_factor_marginal), whatever that order is. The
/// zero-copy slices [`factor_values`](Workspace::factor_values),
/// [`factor_values_mut`](Workspace::factor_values_mut) and
/// [`factor_marginal`](Workspace::factor_marginal) exist only for factors declared over a
/// sorted scope (where the declared and stored layouts are the same) and return
/// [`Error::UnsortedScope`] for the others, so a table is never silently transposed. The bulk
/// slices [`sorted_factor_tables`](Workspace::sorted_factor_tables) and
/// [`sorted_factor_tables_mut`](Workspace::sorted_factor_tables_mut) expose the stored layout
/// of every factor; [`EliminationPlan::factor_layout`] maps declared entries into it.
///
/// # Examples
/// ```
/// use coordinated_rl::{CoordinationGraph, Factor, FactorId, VarId};
/// use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
/// let v = VarId::new;
/// // Scope declared (x1, x0): x1 is the outer index of the table.
/// let f = Factor::new(vec![v(1), v(0)], vec![2, 2], vec![0.0; 4])?;
/// let graph = CoordinationGraph::new(vec![2, 2], vec![f])?;
/// let plan = EliminationPlan::new(&graph, &PlanOptions::default())?;
/// let mut ws = plan.workspace();
/// // Refill in declared order: f(x1 = 1, x0 = 0) = 5 is declared entry 1 * 2 + 0.
/// ws.set_factor_values(FactorId::new(0), &[0., 0., 5., 0.])?;
/// plan.max(&mut ws)?;
/// assert_eq!(ws.assignment(), &[0, 1]); // x0 = 0, x1 = 1
/// // The stored layout is not handed out for this factor.
/// assert!(ws.factor_values_mut(FactorId::new(0)).is_err());
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct Workspace {
    pub(super) plan_id: u64,
    layout: Arc<InputLayout>,
    var_offsets: Vec<usize>,
    /// Max-pass arena: the user's factor values, then max messages.
    pub(super) arena: Vec<f64>,
    pub(super) argmax: Vec<u32>,
    /// Sum-pass arena (linear or log space, see `sum_state`).
    pub(super) sum_arena: Vec<f64>,
    /// Per step, the power of two its linear-space message was divided by.
    pub(super) scale_exp: Vec<i32>,
    /// Same layout: factor marginals in the prefix, downward messages after.
    pub(super) dual: Vec<f64>,
    pub(super) var_marginals: Vec<f64>,
    pub(super) assignment: Vec<usize>,
    pub(super) sample: Vec<usize>,
    pub(super) counters: Vec<usize>,
    pub(super) bases: Vec<usize>,
    pub(super) row: Vec<f64>,
    /// Prefix products over one step's inputs (backward pass).
    pub(super) prefix: Vec<f64>,
    /// Powers of two moved out of `prefix`, of `row` and of a hub step's message entries
    /// (exponent tracking in steps with many inputs, see `sum_product`).
    pub(super) pre_exp: Vec<i64>,
    pub(super) row_exp: Vec<i64>,
    pub(super) msg_exp: Vec<i64>,
    /// Scratch for one combined table, allocated on the first log-space downward pass.
    pub(super) clique: Vec<f64>,
    pub(super) sum_state: SumState,
    pub(super) marginals_ready: bool,
}

impl Workspace {
    fn invalidate(&mut self) {
        self.sum_state = SumState::Stale;
        self.marginals_ready = false;
    }

    /// The current values of factor `id`, row-major over its scope, which must have been
    /// declared sorted (see [Factor layouts](Workspace#factor-layouts)).
    ///
    /// # Errors
    /// [`Error::UnknownFactor`], or [`Error::UnsortedScope`] for a factor declared unsorted
    /// (read it with [`copy_factor_values`](Workspace::copy_factor_values)).
    pub fn factor_values(&self, id: FactorId) -> Result<&[f64]> {
        let r = self.layout.direct_range(id)?;
        Ok(&self.arena[r])
    }

    /// Mutable access to the values of factor `id`, to refill them in place, row-major over its
    /// scope, which must have been declared sorted (see [Factor layouts](Workspace#factor-layouts)).
    /// Entries should be finite or −∞; a NaN propagates into the results.
    ///
    /// # Errors
    /// [`Error::UnknownFactor`], or [`Error::UnsortedScope`] for a factor declared unsorted
    /// (refill it with [`set_factor_values`](Workspace::set_factor_values)).
    pub fn factor_values_mut(&mut self, id: FactorId) -> Result<&mut [f64]> {
        let r = self.layout.direct_range(id)?;
        self.invalidate();
        Ok(&mut self.arena[r])
    }

    /// Copies `values`, row-major over factor `id`'s *declared* scope (the layout
    /// [`Factor::new`](crate::Factor::new) takes), into the factor, checking length and entries.
    /// Works for any declared order; allocation-free (a scope declared unsorted goes through the
    /// declared-to-stored map precomputed by the plan).
    ///
    /// # Errors
    /// [`Error::UnknownFactor`], [`Error::TableLength`], or [`Error::InvalidEntry`] for NaN/+∞
    /// (the factor is left unchanged).
    pub fn set_factor_values(&mut self, id: FactorId, values: &[f64]) -> Result<()> {
        let k = self.layout.check_id(id)?;
        self.layout.check_len(k, values.len())?;
        if let Some(entry) = values
            .iter()
            .position(|v| v.is_nan() || *v == f64::INFINITY)
        {
            return Err(Error::InvalidEntry {
                entry,
                value: values[entry],
            });
        }
        self.invalidate();
        let r = self.layout.range(k);
        let dst = &mut self.arena[r];
        match self.layout.map(k) {
            None => dst.copy_from_slice(values),
            Some(map) => {
                for (&i, &x) in map.iter().zip(values) {
                    dst[i] = x;
                }
            }
        }
        Ok(())
    }

    /// Copies factor `id`'s current values into `out`, row-major over its *declared* scope.
    ///
    /// # Errors
    /// [`Error::UnknownFactor`], or [`Error::TableLength`] when `out` is not the factor's size.
    pub fn copy_factor_values(&self, id: FactorId, out: &mut [f64]) -> Result<()> {
        self.copy_declared(&self.arena, id, out)
    }

    pub(super) fn copy_declared(&self, src: &[f64], id: FactorId, out: &mut [f64]) -> Result<()> {
        let k = self.layout.check_id(id)?;
        self.layout.check_len(k, out.len())?;
        let src = &src[self.layout.range(k)];
        match self.layout.map(k) {
            None => out.copy_from_slice(src),
            Some(map) => {
                for (o, &i) in out.iter_mut().zip(map) {
                    *o = src[i];
                }
            }
        }
        Ok(())
    }

    /// Every factor's values in the *stored* layout, concatenated in factor order: factor k
    /// starts at [`FactorLayout::offset`] and is row-major over its sorted scope, whatever order
    /// its scope was declared in (see [Factor layouts](Workspace#factor-layouts)).
    pub fn sorted_factor_tables(&self) -> &[f64] {
        &self.arena[..self.layout.total_len()]
    }

    /// Mutable [`sorted_factor_tables`](Workspace::sorted_factor_tables): refills every factor
    /// in one slice, in the stored (sorted-scope) layout; map declared entries with
    /// [`EliminationPlan::factor_layout`]. Entries should be finite or −∞; a NaN propagates into
    /// the results.
    pub fn sorted_factor_tables_mut(&mut self) -> &mut [f64] {
        self.invalidate();
        let len = self.layout.total_len();
        &mut self.arena[..len]
    }

    /// Where factor `id`'s stored table lies, for a factor declared sorted.
    pub(super) fn direct_range(&self, id: FactorId) -> Result<std::ops::Range<usize>> {
        self.layout.direct_range(id)
    }

    /// Where factor `id`'s stored table lies in the input prefix of the arena.
    pub(super) fn factor_range(&self, id: FactorId) -> Result<std::ops::Range<usize>> {
        let k = self.layout.check_id(id)?;
        Ok(self.layout.range(k))
    }

    /// Stored-layout values of factor `k`, whatever its declared order, for crate code that
    /// builds its factors over sorted scopes. Empty if out of range.
    #[cfg(test)]
    pub(crate) fn sorted_values(&self, id: FactorId) -> &[f64] {
        match self.layout.check_id(id) {
            Ok(k) => &self.arena[self.layout.range(k)],
            Err(_) => &[],
        }
    }

    /// Mutable [`sorted_values`](Workspace::sorted_values). Empty if out of range.
    pub(crate) fn sorted_values_mut(&mut self, id: FactorId) -> &mut [f64] {
        self.invalidate();
        match self.layout.check_id(id) {
            Ok(k) => {
                let r = self.layout.range(k);
                &mut self.arena[r]
            }
            Err(_) => &mut [],
        }
    }

    /// Stored-layout marginal of factor `k` (see [`sorted_values`](Workspace::sorted_values)).
    pub(crate) fn sorted_marginal(&self, id: FactorId) -> &[f64] {
        match self.layout.check_id(id) {
            Ok(k) => &self.dual[self.layout.range(k)],
            Err(_) => &[],
        }
    }

    /// The maximising assignment found by the last [`EliminationPlan::max`], by variable index.
    pub fn assignment(&self) -> &[usize] {
        &self.assignment
    }

    /// The last sample drawn by [`EliminationPlan::sample`], by variable index.
    pub fn last_sample(&self) -> &[usize] {
        &self.sample
    }

    /// Marginal distribution of variable `v` from the last [`EliminationPlan::marginals`]
    /// (empty if `v` is out of range; NaN if the model is infeasible).
    pub fn var_marginal(&self, v: VarId) -> &[f64] {
        match self.var_offsets.get(v.index() + 1) {
            Some(&end) => &self.var_marginals[self.var_offsets[v.index()]..end],
            None => &[],
        }
    }

    /// Marginal distribution over the scope of factor `id` from the last
    /// [`EliminationPlan::marginals`], row-major over its scope, which must have been declared
    /// sorted (see [Factor layouts](Workspace#factor-layouts)); NaN if the model is infeasible.
    ///
    /// # Errors
    /// [`Error::UnknownFactor`], or [`Error::UnsortedScope`] for a factor declared unsorted
    /// (read it with [`copy_factor_marginal`](Workspace::copy_factor_marginal)).
    pub fn factor_marginal(&self, id: FactorId) -> Result<&[f64]> {
        let r = self.layout.direct_range(id)?;
        Ok(&self.dual[r])
    }

    /// Copies the marginal over factor `id`'s scope from the last
    /// [`EliminationPlan::marginals`] into `out`, row-major over its *declared* scope (NaN if
    /// the model is infeasible).
    ///
    /// # Errors
    /// [`Error::UnknownFactor`], or [`Error::TableLength`] when `out` is not the factor's size.
    pub fn copy_factor_marginal(&self, id: FactorId, out: &mut [f64]) -> Result<()> {
        self.copy_declared(&self.dual, id, out)
    }

    /// Whether the last sum pass fell back to log space (see the numerics note in
    /// [`EliminationPlan::ln_partition`]'s module); `false` when no sum pass is current.
    pub fn sum_in_log_space(&self) -> bool {
        matches!(self.sum_state, SumState::Log { .. })
    }

    /// Whether the marginals reflect the current factor values.
    pub fn marginals_ready(&self) -> bool {
        self.marginals_ready
    }
}
