//! Max-plus: approximate maximisation by message passing, for graphs whose exact plan is too big.
//!
//! Max-plus (Kok & Vlassis 2006, "Collaborative multiagent reinforcement learning by payoff
//! propagation", JMLR 7) is max-sum belief propagation on the factor graph of a
//! [`CoordinationGraph`]: every factor k sends each variable i of its scope the message
//!
//! r_{k→i}(x_i) = max_{x_{scope∖i}} f_k(x) + Σ_{j ∈ scope∖i} q_{j→k}(x_j),
//!
//! where q_{j→k} = Σ_{k' ∋ j, k' ≠ k} r_{k'→j} is what variable j has heard from its other
//! factors. Each message is *normalised* (shifted so its largest entry is 0; the shift does not
//! change any argmax and keeps messages bounded on loopy graphs) and *damped* (the new message is
//! `(1 − d)·new + d·old`). Factors are updated one at a time in the order of the
//! [`MaxPlusSchedule`]; one *iteration* updates every factor once.
//!
//! After every iteration each variable takes the value that maximises its belief
//! Σ_{k ∋ i} r_{k→i}; the joint action is evaluated exactly (Σ_k f_k(x)) and the best one seen is
//! kept (the solver is *anytime*). The run stops when no message entry changed by more than the
//! tolerance in an iteration (`converged`) or after `max_iterations`.
//!
//! # Guarantees
//! On a graph whose factor graph is a forest (a tree of agents with pairwise and unary factors,
//! for instance) the messages converge to the exact max-marginals and, when the maximiser is
//! unique, the returned joint action is optimal. On a loopy graph nothing is promised: the
//! returned value is exact *for the returned action*, but it is a lower bound on the optimum, and
//! `converged` only says the messages stopped changing — the solver never claims optimality.

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::plan::{EliminationPlan, PlanOptions};
use crate::error::{Error, Result};
use crate::graph::{CoordinationGraph, FactorId};
use crate::memory::{MemoryCap, MemoryEstimate};

/// The order in which max-plus updates the factors within one iteration.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MaxPlusSchedule {
    /// Factor order (0, 1, …) in every iteration.
    InOrder,
    /// A new uniformly random permutation of the factors in every iteration, drawn from a
    /// Xoshiro256++ stream seeded with `seed` (so a run is a function of the seed).
    Random {
        /// Seed of the permutation stream.
        seed: u64,
    },
    /// This order in every iteration: a permutation of all the graph's factors.
    Given(Vec<FactorId>),
}

/// Configuration of [`MaxPlus`].
///
/// Defaults: 200 iterations, damping 0.5, tolerance 1e-9, [`MaxPlusSchedule::InOrder`],
/// [`MemoryCap::DEFAULT`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MaxPlusOptions {
    /// Most iterations (each updates every factor once); at least 1.
    pub max_iterations: usize,
    /// Damping d in [0, 1): a message becomes `(1 − d)·new + d·old`.
    pub damping: f64,
    /// The run has converged when no (normalised) message entry moved by more than this in an
    /// iteration; finite and ≥ 0.
    pub tolerance: f64,
    /// Order of the factor updates.
    pub schedule: MaxPlusSchedule,
    /// Cap on the solver's buffers (messages, beliefs).
    pub memory_cap: MemoryCap,
}

impl Default for MaxPlusOptions {
    fn default() -> Self {
        MaxPlusOptions {
            max_iterations: 200,
            damping: 0.5,
            tolerance: 1e-9,
            schedule: MaxPlusSchedule::InOrder,
            memory_cap: MemoryCap::DEFAULT,
        }
    }
}

fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> Error {
    Error::InvalidConfig {
        field: format!("MaxPlusOptions.{field}"),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

impl MaxPlusOptions {
    /// Checks every field against a graph with `num_factors` factors.
    fn validate(&self, num_factors: usize) -> Result<()> {
        if self.max_iterations == 0 {
            return Err(invalid("max_iterations", 0, "must be at least 1"));
        }
        if !(0.0..1.0).contains(&self.damping) {
            return Err(invalid("damping", self.damping, "must lie in [0, 1)"));
        }
        if !(self.tolerance >= 0.0 && self.tolerance.is_finite()) {
            return Err(invalid(
                "tolerance",
                self.tolerance,
                "must be finite and non-negative",
            ));
        }
        if let MaxPlusSchedule::Given(order) = &self.schedule {
            let mut seen = vec![false; num_factors];
            for id in order {
                match seen.get_mut(id.index()) {
                    Some(s) if !*s => *s = true,
                    _ => {
                        return Err(invalid(
                            "schedule",
                            format!("{:?}", id.index()),
                            &format!(
                                "the given order must be a permutation of the {num_factors} factors (repeated or out of range)"
                            ),
                        ));
                    }
                }
            }
            if order.len() != num_factors {
                return Err(invalid(
                    "schedule",
                    format!("{} factors", order.len()),
                    &format!("the given order must list all {num_factors} factors"),
                ));
            }
        }
        Ok(())
    }
}

/// What a max-plus run returned.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaxPlusResult {
    /// The best joint action seen (by variable index).
    pub assignment: Vec<usize>,
    /// Its exact value Σ_k f_k(assignment): a lower bound on the optimum, never claimed optimal.
    pub value: f64,
    /// Iterations run.
    pub iterations: usize,
    /// The iteration (1-based) whose decoded action is `assignment`.
    pub best_iteration: usize,
    /// The largest change of a message entry in the last iteration.
    pub residual: f64,
    /// Whether the messages stopped changing (`residual ≤ tolerance`) before `max_iterations`.
    pub converged: bool,
}

/// A compiled max-plus solver for one graph: the factor graph, its messages and beliefs.
///
/// # Complexity
/// One iteration costs O(Σ_k entries(f_k) × |scope_k|² + Σ_i card_i × degree_i); memory is
/// O(Σ_k Σ_{i ∈ scope_k} card_i) beyond the graph's own tables.
#[derive(Clone, Debug)]
pub struct MaxPlus {
    options: MaxPlusOptions,
    cards: Vec<usize>,
    /// Per variable, where its belief starts in `belief` / `neg_inf`.
    var_off: Vec<usize>,
    /// Every factor, in graph order (constants included, with no edges): ranges into the arrays
    /// below.
    factors: Vec<MpFactor>,
    /// Per edge (factor, scope position): variable, cardinality, stride, message offset.
    edges: Vec<Edge>,
    /// Every factor's table (stored layout), concatenated.
    tables: Vec<f64>,
    /// Factor-to-variable messages r, concatenated by edge.
    msgs: Vec<f64>,
    /// Beliefs: Σ of the finite incoming messages, per variable value …
    belief: Vec<f64>,
    /// … and how many incoming messages are −∞ there.
    neg_inf: Vec<u32>,
    /// Scratch: q messages of the factor being updated, then its new r messages.
    q: Vec<f64>,
    fresh: Vec<f64>,
    /// Scratch: an assignment of the factor being updated, and the decoded joint action.
    local: Vec<usize>,
    decoded: Vec<usize>,
    /// The schedule's first order (factor order for a random schedule) …
    base_order: Vec<usize>,
    /// … and the order of the current iteration.
    order: Vec<usize>,
}

#[derive(Clone, Copy, Debug)]
struct MpFactor {
    table: usize,
    len: usize,
    edges: usize,
    arity: usize,
}

#[derive(Clone, Copy, Debug)]
struct Edge {
    var: usize,
    card: usize,
    stride: usize,
    msg: usize,
    /// Offset of this edge's slice of the factor's q / fresh scratch.
    local: usize,
}

/// `a − b` for beliefs where −∞ entries are counted apart: the belief without one message.
#[inline]
fn without(sum: f64, count: u32, r: f64) -> f64 {
    if r == f64::NEG_INFINITY {
        if count > 1 { f64::NEG_INFINITY } else { sum }
    } else if count > 0 {
        f64::NEG_INFINITY
    } else {
        sum - r
    }
}

impl MaxPlus {
    /// Builds the factor graph of `graph` and zero messages.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an option out of its domain (named in the error), and
    /// [`Error::ResourceLimit`] when the buffers would exceed `options.memory_cap` (checked before
    /// allocating them).
    pub fn new(graph: &CoordinationGraph, options: &MaxPlusOptions) -> Result<Self> {
        options.validate(graph.num_factors())?;
        let cards = graph.cards().to_vec();
        let edge_entries: u128 = graph
            .factors()
            .iter()
            .flat_map(|f| f.cards().iter())
            .map(|&c| c as u128)
            .sum();
        let max_local: usize = graph
            .factors()
            .iter()
            .map(|f| f.cards().iter().sum::<usize>())
            .max()
            .unwrap_or(0);
        let table_entries: usize = graph.factors().iter().map(|f| f.num_entries()).sum();
        let card_sum: usize = cards.iter().sum();
        let mut need = MemoryEstimate::new("max-plus messages and beliefs");
        need.add_u128::<f64>(edge_entries)
            .add::<f64>(table_entries)
            .add::<f64>(card_sum)
            .add::<u32>(card_sum)
            .add::<f64>(2 * max_local)
            .add::<usize>(2 * cards.len() + graph.num_factors());
        options.memory_cap.check(&need)?;

        let mut var_off = Vec::with_capacity(cards.len() + 1);
        let mut acc = 0;
        for &c in &cards {
            var_off.push(acc);
            acc += c;
        }
        var_off.push(acc);
        let mut factors = Vec::with_capacity(graph.num_factors());
        let mut edges = Vec::new();
        let mut tables = Vec::with_capacity(table_entries);
        let mut msg_len = 0;
        let mut index_of = vec![usize::MAX; graph.num_factors()]; // for the update order
        for (k, f) in graph.factors().iter().enumerate() {
            if !f.scope().is_empty() {
                index_of[k] = factors.len();
            }
            factors.push(MpFactor {
                table: tables.len(),
                len: f.num_entries(),
                edges: edges.len(),
                arity: f.scope().len(),
            });
            tables.extend_from_slice(f.values());
            let mut stride = f.num_entries();
            let mut local = 0;
            for (&v, &c) in f.scope().iter().zip(f.cards()) {
                stride /= c;
                edges.push(Edge {
                    var: v.index(),
                    card: c,
                    stride,
                    msg: msg_len,
                    local,
                });
                msg_len += c;
                local += c;
            }
        }
        let order: Vec<usize> = match &options.schedule {
            MaxPlusSchedule::Given(ids) => ids
                .iter()
                .map(|id| index_of[id.index()])
                .filter(|&i| i != usize::MAX)
                .collect(),

            _ => (0..factors.len())
                .filter(|&k| factors[k].arity > 0)
                .collect(),
        };
        Ok(MaxPlus {
            options: options.clone(),
            var_off,
            factors,
            edges,
            tables,
            msgs: vec![0.0; msg_len],
            belief: vec![0.0; card_sum],
            neg_inf: vec![0; card_sum],
            q: vec![0.0; max_local],
            fresh: vec![0.0; max_local],
            local: vec![
                0;
                graph
                    .factors()
                    .iter()
                    .map(|f| f.scope().len())
                    .max()
                    .unwrap_or(0)
            ],
            decoded: vec![0; cards.len()],
            cards,
            base_order: order.clone(),
            order,
        })
    }

    /// Runs max-plus from zero messages (so every call with the same options gives the same
    /// result).
    ///
    /// # Complexity
    /// At most `max_iterations` iterations (see [`MaxPlus`]); allocation-free.
    pub fn solve(&mut self) -> MaxPlusResult {
        self.msgs.fill(0.0);
        self.order.copy_from_slice(&self.base_order);
        let mut rng = match self.options.schedule {
            MaxPlusSchedule::Random { seed } => Some(Xoshiro256PlusPlus::seed_from_u64(seed)),
            _ => None,
        };
        let mut best = MaxPlusResult {
            assignment: vec![0; self.cards.len()],
            value: f64::NEG_INFINITY,
            iterations: 0,
            best_iteration: 0,
            residual: f64::INFINITY,
            converged: false,
        };
        self.rebuild_beliefs();
        for it in 1..=self.options.max_iterations {
            if let Some(rng) = rng.as_mut() {
                shuffle(&mut self.order, rng);
            }
            let mut residual: f64 = 0.0;
            for i in 0..self.order.len() {
                let k = self.order[i];
                residual = residual.max(self.update(k));
            }
            // Fresh sums each iteration: incremental updates would accumulate rounding.
            self.rebuild_beliefs();
            let value = self.decode();
            best.iterations = it;
            best.residual = residual;
            if value > best.value || best.best_iteration == 0 {
                best.value = value;
                best.best_iteration = it;
                best.assignment.copy_from_slice(&self.decoded);
            }
            if residual <= self.options.tolerance {
                best.converged = true;
                break;
            }
        }
        best
    }

    /// Recomputes every belief from the messages.
    fn rebuild_beliefs(&mut self) {
        self.belief.fill(0.0);
        self.neg_inf.fill(0);
        for e in &self.edges {
            let b = self.var_off[e.var];
            for x in 0..e.card {
                let r = self.msgs[e.msg + x];
                if r == f64::NEG_INFINITY {
                    self.neg_inf[b + x] += 1;
                } else {
                    self.belief[b + x] += r;
                }
            }
        }
    }

    /// Each variable's best value by its belief (ties to the lowest) and the exact value of the
    /// joint action.
    fn decode(&mut self) -> f64 {
        for (i, x) in self.decoded.iter_mut().enumerate() {
            let r = self.var_off[i]..self.var_off[i + 1];
            let (mut best, mut arg) = (f64::NEG_INFINITY, 0);
            for (j, (&s, &n)) in self.belief[r.clone()]
                .iter()
                .zip(&self.neg_inf[r])
                .enumerate()
            {
                let b = if n > 0 { f64::NEG_INFINITY } else { s };
                if b > best {
                    best = b;
                    arg = j;
                }
            }
            *x = arg;
        }
        // Summed in factor order from 0, as `CoordinationGraph::eval` does: the same number.
        let mut value = 0.0;
        for f in &self.factors {
            let idx: usize = self.edges[f.edges..f.edges + f.arity]
                .iter()
                .map(|e| self.decoded[e.var] * e.stride)
                .sum();
            value += self.tables[f.table + idx];
        }
        value
    }

    /// Updates factor `k`'s messages (and the beliefs of its variables); returns the largest
    /// change of an entry.
    fn update(&mut self, k: usize) -> f64 {
        let f = self.factors[k];
        let edges = &self.edges[f.edges..f.edges + f.arity];
        // q_{i→k} = belief_i − r_{k→i}, −∞ handled by count.
        for e in edges {
            let b = self.var_off[e.var];
            for x in 0..e.card {
                self.q[e.local + x] = without(
                    self.belief[b + x],
                    self.neg_inf[b + x],
                    self.msgs[e.msg + x],
                );
            }
        }
        let local_len = edges.last().map_or(0, |e| e.local + e.card);
        self.fresh[..local_len].fill(f64::NEG_INFINITY);
        let table = &self.tables[f.table..f.table + f.len];
        let (q, fresh) = (&self.q, &mut self.fresh);
        match edges {
            [a] => {
                for (x, &t) in table.iter().enumerate() {
                    fresh[a.local + x] = t;
                }
            }
            [a, b] => {
                // Pairwise factors (the common case): the table is a × b, row-major.
                for x in 0..a.card {
                    let qa = q[a.local + x];
                    let row = &table[x * b.card..(x + 1) * b.card];
                    let mut best_a = f64::NEG_INFINITY;
                    for (y, &t) in row.iter().enumerate() {
                        let qb = q[b.local + y];
                        best_a = best_a.max(t + qb);
                        let to_b = &mut fresh[b.local + y];
                        *to_b = to_b.max(t + qa);
                    }
                    fresh[a.local + x] = best_a;
                }
            }
            _ => {
                let local = &mut self.local[..f.arity];
                local.fill(0);
                for &t in table {
                    for (j, e) in edges.iter().enumerate() {
                        let mut s = t;
                        for (i, o) in edges.iter().enumerate() {
                            if i != j {
                                s += q[o.local + local[i]];
                            }
                        }
                        let d = &mut fresh[e.local + local[j]];
                        *d = d.max(s);
                    }
                    for j in (0..f.arity).rev() {
                        local[j] += 1;
                        if local[j] < edges[j].card {
                            break;
                        }
                        local[j] = 0;
                    }
                }
            }
        }
        // Normalise, damp, record the change and update the beliefs incrementally.
        let d = self.options.damping;
        let mut change: f64 = 0.0;
        for e in edges {
            let new = &mut self.fresh[e.local..e.local + e.card];
            let top = new.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if top > f64::NEG_INFINITY {
                new.iter_mut().for_each(|v| *v -= top);
            }
            let b = self.var_off[e.var];
            for (x, &n) in new.iter().enumerate() {
                let old = self.msgs[e.msg + x];
                let v = if n == f64::NEG_INFINITY || old == f64::NEG_INFINITY {
                    n
                } else {
                    (1.0 - d) * n + d * old
                };
                change = change.max(if v == old { 0.0 } else { (v - old).abs() });
                if old == f64::NEG_INFINITY {
                    self.neg_inf[b + x] -= 1;
                } else {
                    self.belief[b + x] -= old;
                }
                if v == f64::NEG_INFINITY {
                    self.neg_inf[b + x] += 1;
                } else {
                    self.belief[b + x] += v;
                }
                self.msgs[e.msg + x] = v;
            }
        }
        change
    }
}

/// Fisher–Yates with one `u64` per swap (value-stable across platforms).
fn shuffle(order: &mut [usize], rng: &mut Xoshiro256PlusPlus) {
    use rand::Rng;
    for i in (1..order.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
}

/// Which solver answered a [`maximize`] query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum MaxSolver {
    /// Exact variable elimination: the value is the optimum.
    Exact,
    /// Max-plus, because the exact plan exceeded the cap: the value is that of the returned
    /// action only (a lower bound on the optimum).
    MaxPlus {
        /// Iterations run.
        iterations: usize,
        /// The last iteration's largest message change.
        residual: f64,
        /// Whether the messages stopped changing.
        converged: bool,
        /// The exact plan's refusal (as text), kept so the caller can see why.
        refused: String,
    },
}

/// A joint action, its exact value and the solver that found it (see [`maximize`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaxSolution {
    /// The joint action, by variable index.
    pub assignment: Vec<usize>,
    /// Σ_k f_k(assignment), computed exactly.
    pub value: f64,
    /// Who answered; only [`MaxSolver::Exact`] proves optimality.
    pub solver: MaxSolver,
}

impl MaxSolution {
    /// Whether `value` is the proven optimum (the exact solver answered).
    pub fn is_optimal(&self) -> bool {
        self.solver == MaxSolver::Exact
    }
}

/// One-shot maximisation of Σ_k f_k(x): compiles the exact plan and runs the max pass; if the plan
/// exceeds `options.max_entries` and `options.max_plus_fallback` is set, answers with
/// [`MaxPlus`] instead and says so in [`MaxSolution::solver`].
///
/// # Errors
/// As [`EliminationPlan::new`] (in particular [`Error::TableTooLarge`] when there is no
/// fallback), and as [`MaxPlus::new`] for the fallback.
///
/// # Examples
/// ```
/// use coordinated_rl::{CoordinationGraph, Factor, VarId};
/// use coordinated_rl::elimination::{MaxPlusOptions, MaxSolver, PlanOptions, maximize};
/// // A clique of 12 binary agents that all want to agree.
/// let mut factors = Vec::new();
/// for i in 0..12 {
///     for j in i + 1..12 {
///         factors.push(Factor::new(vec![VarId::new(i), VarId::new(j)], vec![2, 2],
///                                  vec![1., 0., 0., 1.])?);
///     }
/// }
/// let graph = CoordinationGraph::new(vec![2; 12], factors)?;
/// let tight = PlanOptions { max_entries: 1000, ..Default::default() };
/// assert!(maximize(&graph, &tight).is_err());
/// let fallback = PlanOptions { max_plus_fallback: Some(MaxPlusOptions::default()), ..tight };
/// let sol = maximize(&graph, &fallback)?;
/// assert!(matches!(sol.solver, MaxSolver::MaxPlus { .. }) && !sol.is_optimal());
/// assert_eq!(sol.value, graph.eval(&sol.assignment)?);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn maximize(graph: &CoordinationGraph, options: &PlanOptions) -> Result<MaxSolution> {
    match EliminationPlan::new(graph, options) {
        Ok(plan) => {
            let mut ws = plan.workspace();
            let value = plan.max(&mut ws)?;
            Ok(MaxSolution {
                assignment: ws.assignment().to_vec(),
                value,
                solver: MaxSolver::Exact,
            })
        }
        Err(e @ Error::TableTooLarge { .. }) => match &options.max_plus_fallback {
            Some(mp) => {
                let r = MaxPlus::new(graph, mp)?.solve();
                Ok(MaxSolution {
                    assignment: r.assignment,
                    value: r.value,
                    solver: MaxSolver::MaxPlus {
                        iterations: r.iterations,
                        residual: r.residual,
                        converged: r.converged,
                        refused: e.to_string(),
                    },
                })
            }
            None => Err(e),
        },
        Err(e) => Err(e),
    }
}
