//! Linear factored Q-functions: Q(x, a) = Σ_j Q_j(x, a), Q_j = Σ_i w_ij φ_ij(x, a).
//!
//! Blocks of the [`Basis`] that read the same agents are grouped into one factor over those
//! agents' actions; the coordination graph is the graph of these factors, compiled once into an
//! [`EliminationPlan`]. Conditioning on a state x writes, for each factor, the table
//! a ↦ Σ_{blocks} w · φ(x, a) straight into the plan's workspace, and a pass of the engine does
//! the rest: greedy joint action (max), softmax log-partition and exact samples (sum, sample),
//! and E_π[φ(x, ·)] from the factor marginals. Nothing loops over the joint action space, and
//! per-state cost is linear in the number of agents for bounded induced width.
//!
//! Inside: `program` compiles the blocks once into flat steps over one arena of tables (what
//! conditioning, features and updates iterate); `td` fuses a whole coordinated Q-learning
//! step into one sweep over those steps.

use std::collections::BTreeMap;

use rand::Rng;

use crate::basis::{Basis, BlockKind, FeatureBlock, Obs, QState};
use crate::elimination::{EliminationPlan, PlanOptions, Workspace};
use crate::error::{Error, Result, check_domain};
use crate::factor::{Factor, VarId};
use crate::graph::{CoordinationGraph, FactorId};
use crate::mdp::AgentId;

mod io;
mod local_td;
mod policy;
mod program;
mod score;
mod td;

pub use policy::{EpsilonGreedyPolicy, GreedyPolicy};

pub use local_td::LocalCredit;
use program::{Program, StepKind};
pub(crate) use score::{ScoreLayout, SparseScore};
pub use td::{LocalTdUpdate, TdEpisode, TdSession, TdStep};

/// The table offset that marks a state-only block in `LinearQFunction::sweep_order`.
const STATE_ONLY: usize = usize::MAX;

/// Version of the JSON layout written by [`LinearQFunction::to_json`].
pub const QFUNCTION_FORMAT_VERSION: u32 = 1;

/// A sparse feature vector: parallel lists of indices and values, indices strictly increasing;
/// features that are exactly 0 are omitted.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SparseFeatures {
    /// Feature indices.
    pub indices: Vec<usize>,
    /// Their values.
    pub values: Vec<f64>,
}

impl SparseFeatures {
    /// Empties the vector, keeping its capacity.
    pub fn clear(&mut self) {
        self.indices.clear();
        self.values.clear();
    }

    /// Appends one entry.
    pub fn push(&mut self, index: usize, value: f64) {
        self.indices.push(index);
        self.values.push(value);
    }

    /// Σ_k w\[index_k\] · value_k.
    pub fn dot(&self, w: &[f64]) -> f64 {
        self.indices
            .iter()
            .zip(&self.values)
            .map(|(&i, &v)| w[i] * v)
            .sum()
    }

    /// Number of stored entries.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// Whether it stores nothing.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }
}

/// Q(x, a) with the squared norm of its feature vector, from
/// [`LinearQFunction::value_and_norm`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValueAndNorm {
    /// Q(x, a) = w · φ(x, a).
    pub value: f64,
    /// ‖φ(x, a)‖².
    pub squared_norm: f64,
}

/// The features of custom block `b` at (x, a), computed into the workspace's buffer.
fn custom_features<'w>(
    b: &FeatureBlock,
    state: &[usize],
    action: &[usize],
    ws: &'w mut QWorkspace,
) -> &'w [f64] {
    let BlockKind::Custom { num_features, f } = b.kind() else {
        return &[];
    };
    let sb = &mut ws.state_buf[..b.state_scope().len()];
    b.gather_state(state, sb);
    let av = &mut ws.action_buf[..b.agent_scope().len()];
    b.gather_action(action, av);
    let buf = &mut ws.feat_buf[..*num_features];
    (f.0)(sb, av, buf);
    buf
}

/// g(x) of real block `b` into the first m entries of `out` (its inputs gathered from the
/// observation `r` into `inp`); empty for another kind.
#[inline]
fn real_values<'o>(b: &FeatureBlock, r: &[f64], inp: &mut [f64], out: &'o mut [f64]) -> &'o [f64] {
    let BlockKind::Real { inputs, features } = b.kind() else {
        return &[];
    };
    let inp = &mut inp[..inputs.len()];
    for (v, &i) in inp.iter_mut().zip(inputs) {
        *v = r[i];
    }
    let out = &mut out[..features.len()];
    features.eval_unchecked(inp, out);
    out
}

/// Refuses a non-finite gradient-step scale.
fn check_scale(scale: f64) -> Result<()> {
    if scale.is_finite() {
        Ok(())
    } else {
        Err(Error::Diverged {
            learner: "linear Q-function update",
            at: "this update".into(),
            quantity: "step scale".into(),
            value: scale,
        })
    }
}

/// δ and the scale of a normalised LMS step from Q(x, a) and ‖φ(x, a)‖².
pub(crate) fn lms_scale(
    current: ValueAndNorm,
    target: f64,
    step_size: f64,
) -> Result<(LmsStep, f64)> {
    let delta = target - current.value;
    let scale = step_size * delta / current.squared_norm.max(1.0);
    if !scale.is_finite() {
        return Err(Error::Diverged {
            learner: "normalised LMS step",
            at: format!(
                "target {target}, Q(x, a) = {}, step size {step_size}",
                current.value
            ),
            quantity: "step scale".into(),
            value: scale,
        });
    }
    Ok((
        LmsStep {
            delta,
            squared_norm: current.squared_norm,
        },
        scale,
    ))
}

/// What [`LinearQFunction::lms_step`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LmsStep {
    /// The error δ = target − Q(x, a) before the step.
    pub delta: f64,
    /// ‖φ(x, a)‖².
    pub squared_norm: f64,
}

/// The workspace buffers that conditioning lends to each block.
struct Bufs<'a> {
    state: &'a mut [usize],
    action: &'a mut [usize],
    feat: &'a mut [f64],
    real: &'a mut [f64],
}

/// Blocks reading the same agents: one factor of the coordination graph.
#[derive(Clone, Debug)]
struct Group {
    agents: Vec<AgentId>,
    blocks: Vec<usize>,
}

/// A linear Q-function over a factored basis, with its compiled coordination graph.
#[derive(Clone, Debug)]
pub struct LinearQFunction {
    basis: Basis,
    offsets: Vec<usize>,
    weights: Vec<f64>,
    groups: Vec<Group>,
    /// Blocks that read no action: a per-state constant.
    state_only: Vec<usize>,
    plan: EliminationPlan,
    max_scope: usize,
    program: Program,
    /// (block, start of its group's table) for every block, group by group (blocks within a
    /// group in block order, as conditioning adds them), then the state-only blocks with
    /// [`STATE_ONLY`]: the order of a TD sweep.
    sweep_order: Vec<(usize, usize)>,
    /// Start of each group's table in [`QWorkspace::norms`], and the total at the end.
    norm_offsets: Vec<usize>,
    /// (agent, stride) of each group's agents in its table, groups concatenated.
    group_terms: Vec<(usize, usize)>,
    /// Start of each block's action entries in [`QWorkspace::block_phi`], and the total.
    block_phi_offsets: Vec<usize>,
}

/// Reusable buffers for queries on one [`LinearQFunction`].
#[derive(Clone, Debug)]
pub struct QWorkspace {
    elim: Workspace,
    state_buf: Vec<usize>,
    action_buf: Vec<usize>,
    feat_buf: Vec<f64>,
    /// The inputs of a real block, gathered from the observation.
    real_buf: Vec<f64>,
    /// ‖φ(x, a)‖² per factor, laid out like the factor tables (TD conditioning only).
    norms: Vec<f64>,
    /// The state-only blocks' share of ‖φ‖².
    norm_constant: f64,
    /// Where each block's features of the pending TD update are (see `td`).
    entries: Vec<usize>,
    /// Each block's row offset for the state the TD tables are of (see `td`).
    rows: Vec<usize>,
    /// Local tables of x' ↦ φ(x, a) · φ(x', a'), laid out like `norms` (see `td`).
    phi_tables: Vec<f64>,
    /// The state-only blocks' share of `phi_tables`.
    phi_constant: f64,
    /// φ(x, a) of the last sweep's tables blocks, by feature (0 for other blocks).
    saved_phi: Vec<f64>,
    /// Per block, x' ↦ φ_b(x, a) · φ_b(x', a') over its action entries (local TD sweeps).
    block_phi: Vec<f64>,
    /// Per block, Q_b(x', ·) over its action entries (local TD sweeps).
    block_q: Vec<f64>,
    /// Per block, Q_b(x, a) and ‖φ_b(x, a)‖² of the last local TD sweep.
    block_cur: Vec<[f64; 2]>,
    action: Vec<usize>,
    /// The per-state constant of the last conditioned state.
    constant: f64,
}

impl QWorkspace {
    /// The joint action found by the last greedy query or drawn by the last sample.
    pub fn action(&self) -> &[usize] {
        &self.action
    }

    /// The elimination workspace (factor tables of the last conditioned state, marginals).
    pub fn elimination(&self) -> &Workspace {
        &self.elim
    }
}

impl LinearQFunction {
    /// A Q-function with all weights 0, its coordination graph compiled with `options`.
    ///
    /// # Errors
    /// [`Error::TableTooLarge`] when the coordination graph's elimination exceeds the cap.
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::basis::Basis;
    /// use coordinated_rl::elimination::PlanOptions;
    /// use coordinated_rl::mdp::{AgentId, StateVar};
    /// use coordinated_rl::qfunction::LinearQFunction;
    /// // One binary state variable, two agents with two actions, a pairwise indicator block.
    /// let mut basis = Basis::new(vec![2], vec![2, 2])?;
    /// basis.add_indicator("pair", AgentId::new(1), vec![StateVar::new(0)],
    ///                     vec![AgentId::new(0), AgentId::new(1)])?;
    /// let mut q = LinearQFunction::new(basis, &PlanOptions::default())?;
    /// // Reward agreement in state 0: features (x = 0, a0 = a1) get weight 1.
    /// q.set_weights(&[1., 0., 0., 1., 0., 0., 0., 0.])?;
    /// let mut ws = q.workspace();
    /// assert_eq!(q.greedy(&mut ws, &[0])?, 1.0);
    /// assert_eq!(ws.action(), &[0, 0]);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn new(basis: Basis, options: &PlanOptions) -> Result<Self> {
        let mut offsets = Vec::with_capacity(basis.blocks().len() + 1);
        let mut acc = 0;
        for b in basis.blocks() {
            offsets.push(acc);
            acc += b.num_features();
        }
        offsets.push(acc);
        let mut by_scope: BTreeMap<Vec<AgentId>, usize> = BTreeMap::new();
        let mut groups: Vec<Group> = Vec::new();
        let mut state_only = Vec::new();
        let mut max_scope = 0;
        for (k, b) in basis.blocks().iter().enumerate() {
            max_scope = max_scope
                .max(b.state_scope().len())
                .max(b.agent_scope().len());
            if b.agent_scope().is_empty() {
                state_only.push(k);
                continue;
            }
            let g = *by_scope.entry(b.agent_scope().to_vec()).or_insert_with(|| {
                groups.push(Group {
                    agents: b.agent_scope().to_vec(),
                    blocks: Vec::new(),
                });
                groups.len() - 1
            });
            groups[g].blocks.push(k);
        }
        let counts = basis.action_counts();
        let factors = groups
            .iter()
            .map(|g| {
                let scope: Vec<VarId> = g.agents.iter().map(|a| VarId::new(a.index())).collect();
                let cards: Vec<usize> = g.agents.iter().map(|a| counts[a.index()]).collect();
                let len = cards.iter().product();
                Factor::new(scope, cards, vec![0.0; len])
            })
            .collect::<Result<Vec<_>>>()?;
        let graph = CoordinationGraph::new(counts.to_vec(), factors)?;
        let plan = EliminationPlan::new(&graph, options)?;
        let program = Program::new(&basis, &offsets);
        let mut sweep_order = Vec::with_capacity(basis.blocks().len());
        let mut norm_offsets = vec![0];
        let mut group_terms = Vec::new();
        for (g, group) in groups.iter().enumerate() {
            sweep_order.extend(group.blocks.iter().map(|&k| (k, norm_offsets[g])));
            let cards: Vec<usize> = group.agents.iter().map(|a| counts[a.index()]).collect();
            let strides = crate::factor::row_major_strides(&cards);
            group_terms.extend(group.agents.iter().map(|a| a.index()).zip(strides));
            norm_offsets.push(norm_offsets[g] + cards.iter().product::<usize>());
        }
        sweep_order.extend(state_only.iter().map(|&k| (k, STATE_ONLY)));
        let mut block_phi_offsets = Vec::with_capacity(program.steps.len() + 1);
        let mut acc_ae = 0;
        for st in &program.steps {
            block_phi_offsets.push(acc_ae);
            acc_ae += st.action_entries;
        }
        block_phi_offsets.push(acc_ae);
        Ok(LinearQFunction {
            weights: vec![0.0; acc],
            basis,
            offsets,
            groups,
            state_only,
            plan,
            max_scope,
            program,
            sweep_order,
            norm_offsets,
            group_terms,
            block_phi_offsets,
        })
    }

    /// The index of the basis' first constant feature — a block over no state variable and no
    /// agent whose one feature is 1 (an indicator block, or a table `[1.0]`) — if it has one.
    /// Learners use it to move a common offset of the values into one weight (reward
    /// centering in Q-learning, the ridge's centre in LSPI).
    pub fn constant_feature(&self) -> Option<usize> {
        self.basis.blocks().iter().enumerate().find_map(|(k, b)| {
            let constant = b.state_scope().is_empty()
                && b.agent_scope().is_empty()
                && match b.kind() {
                    BlockKind::Tables {
                        num_features: 1,
                        values,
                    } => values.as_slice() == [1.0],
                    BlockKind::Indicator => true,
                    _ => false,
                };
            if constant {
                self.feature_offset(k)
            } else {
                None
            }
        })
    }

    /// The basis.
    pub fn basis(&self) -> &Basis {
        &self.basis
    }

    /// Number of features (= number of weights).
    pub fn num_features(&self) -> usize {
        self.weights.len()
    }

    /// Index of the first feature of block `k` (and, at `k = blocks`, the total).
    pub fn feature_offset(&self, block: usize) -> Option<usize> {
        self.offsets.get(block).copied()
    }

    /// The weights.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Mutable weights, for learners that update in place (keep them finite: a NaN weight
    /// propagates into every query).
    pub fn weights_mut(&mut self) -> &mut [f64] {
        &mut self.weights
    }

    /// Replaces the weights.
    ///
    /// # Errors
    /// [`Error::TableLength`] for a wrong length, [`Error::InvalidEntry`] for a non-finite
    /// weight.
    pub fn set_weights(&mut self, weights: &[f64]) -> Result<()> {
        if weights.len() != self.weights.len() {
            return Err(Error::TableLength {
                scope: Vec::new(),
                expected: self.weights.len(),
                got: weights.len(),
            });
        }
        if let Some(entry) = weights.iter().position(|w| !w.is_finite()) {
            return Err(Error::InvalidEntry {
                entry,
                value: weights[entry],
            });
        }
        self.weights.copy_from_slice(weights);
        Ok(())
    }

    /// The compiled elimination plan of the coordination graph (its order, induced width…).
    pub fn plan(&self) -> &EliminationPlan {
        &self.plan
    }

    /// Induced width of the coordination graph under the plan's order.
    pub fn induced_width(&self) -> usize {
        self.plan.induced_width()
    }

    /// The coordination graph's edges: pairs of agents that share a feature block (i < j).
    pub fn coordination_edges(&self) -> Vec<(AgentId, AgentId)> {
        let mut edges = std::collections::BTreeSet::new();
        for g in &self.groups {
            for (i, &a) in g.agents.iter().enumerate() {
                for &b in &g.agents[i + 1..] {
                    edges.insert((a, b));
                }
            }
        }
        edges.into_iter().collect()
    }

    /// Factors of the coordination graph: each one's agents and the blocks it sums.
    pub fn local_terms(&self) -> Vec<(Vec<AgentId>, Vec<usize>)> {
        self.groups
            .iter()
            .map(|g| (g.agents.clone(), g.blocks.clone()))
            .collect()
    }

    /// Buffers for queries.
    pub fn workspace(&self) -> QWorkspace {
        let max_k = self
            .basis
            .blocks()
            .iter()
            .map(FeatureBlock::num_features)
            .max()
            .unwrap_or(0);
        QWorkspace {
            elim: self.plan.workspace(),
            state_buf: vec![0; self.max_scope],
            action_buf: vec![0; self.max_scope],
            feat_buf: vec![0.0; max_k],
            real_buf: vec![0.0; crate::basis::MAX_REAL_INPUTS],
            norms: vec![0.0; self.norm_offsets.last().copied().unwrap_or(0)],
            norm_constant: 0.0,
            entries: vec![0; self.program.steps.len()],
            rows: vec![0; self.program.steps.len()],
            phi_tables: vec![0.0; self.norm_offsets.last().copied().unwrap_or(0)],
            phi_constant: 0.0,
            saved_phi: vec![0.0; self.weights.len()],
            block_phi: vec![0.0; self.block_phi_offsets.last().copied().unwrap_or(0)],
            block_q: vec![0.0; self.block_phi_offsets.last().copied().unwrap_or(0)],
            block_cur: vec![[0.0; 2]; self.program.steps.len()],
            action: vec![0; self.basis.action_counts().len()],
            constant: 0.0,
        }
    }

    fn check_state(&self, x: Obs<'_>) -> Result<()> {
        check_domain("state", x.d, self.basis.state_cards())?;
        self.check_real(x)
    }

    /// Checks the real observation of a state: its length when the basis reads one, and that
    /// every entry is finite (a basis without real inputs ignores it).
    fn check_real(&self, x: Obs<'_>) -> Result<()> {
        let want = self.basis.real_inputs();
        if want > 0 {
            if x.r.len() != want {
                return Err(Error::ShapeMismatch {
                    what: "real observation of a state (QState::real)".into(),
                    expected: want.to_string(),
                    got: x.r.len().to_string(),
                });
            }
            if let Some(i) = x.r.iter().position(|v| !v.is_finite()) {
                return Err(Error::InvalidInput {
                    what: "real observation of a state (QState::real)".into(),
                    reason: format!("entry {i} is {}, not finite", x.r[i]),
                });
            }
        }
        Ok(())
    }

    /// Checks a stored state against the basis as every query does, its domain errors naming
    /// it `what` (a sample's "state" or "next state").
    pub(crate) fn check_state_parts<S: QState + ?Sized>(
        &self,
        what: &'static str,
        s: &S,
    ) -> Result<()> {
        let x = Obs::of(s);
        check_domain(what, x.d, self.basis.state_cards())?;
        self.check_real(x)
    }

    fn check_action(&self, action: &[usize]) -> Result<()> {
        check_domain("joint action", action, self.basis.action_counts())
    }

    /// w · φ for one block at scope entry `entry` (= state index · |A| + action index), using
    /// the workspace buffers for custom and real blocks.
    #[allow(clippy::too_many_arguments)]
    fn block_value(
        &self,
        k: usize,
        x: Obs<'_>,
        entry: usize,
        action_values: &[usize],
        state_buf: &mut [usize],
        feat_buf: &mut [f64],
        real_buf: &mut [f64],
    ) -> f64 {
        let b = &self.basis.blocks()[k];
        let w = &self.weights[self.offsets[k]..self.offsets[k + 1]];
        match b.kind() {
            BlockKind::Indicator => w[entry],
            BlockKind::Tables {
                num_features,
                values,
            } => {
                let start = entry * num_features;
                w.iter()
                    .zip(&values[start..start + num_features])
                    .map(|(w, v)| w * v)
                    .sum()
            }
            BlockKind::Custom { num_features, f } => {
                let sb = &mut state_buf[..b.state_scope().len()];
                b.gather_state(x.d, sb);
                let out = &mut feat_buf[..*num_features];
                (f.0)(sb, action_values, out);
                w.iter().zip(out.iter()).map(|(w, v)| w * v).sum()
            }
            // A real block has one state entry: `entry` is the action index.
            BlockKind::Real { .. } => {
                let g = real_values(b, x.r, real_buf, feat_buf);
                let m = g.len();
                w[entry * m..(entry + 1) * m]
                    .iter()
                    .zip(g)
                    .map(|(w, v)| w * v)
                    .sum()
            }
        }
    }

    /// Writes the local tables of `state` into the plan's workspace and returns the per-state
    /// constant (state-only blocks). The state must be valid.
    fn condition(&self, ws: &mut QWorkspace, x: Obs<'_>) -> f64 {
        self.condition_impl(ws, x, false)
    }

    /// [`condition`](Self::condition), with `norms` also the tables of ‖φ(x, a)‖².
    fn condition_impl(&self, ws: &mut QWorkspace, x: Obs<'_>, norms: bool) -> f64 {
        let QWorkspace {
            elim,
            state_buf,
            action_buf,
            feat_buf,
            real_buf,
            norms: norm_tables,
            ..
        } = ws;
        let mut bufs = Bufs {
            state: state_buf,
            action: action_buf,
            feat: feat_buf,
            real: real_buf,
        };
        for (g, group) in self.groups.iter().enumerate() {
            let table = elim.sorted_values_mut(FactorId::new(g));
            table.fill(0.0);
            let mut norm = norms.then(|| {
                let n = &mut norm_tables[self.norm_offsets[g]..self.norm_offsets[g + 1]];
                n.fill(0.0);
                n
            });
            for &k in &group.blocks {
                let n = norm.as_deref_mut();
                self.add_block(k, x, table, n, &mut bufs);
            }
        }
        let (mut constant, mut norm) = ([0.0], [0.0]);
        for &k in &self.state_only {
            let n = norms.then_some(&mut norm[..]);
            self.add_block(k, x, &mut constant, n, &mut bufs);
        }
        ws.constant = constant[0];
        ws.norm_constant = norm[0];
        constant[0]
    }

    /// Adds block `k`'s values w · φ(x, a) for every joint action of its agent scope to
    /// `table` (one entry for a state-only block), and ‖φ(x, a)‖² to `norms` if given.
    #[inline]
    fn add_block(
        &self,
        k: usize,
        x: Obs<'_>,
        table: &mut [f64],
        norms: Option<&mut [f64]>,
        bufs: &mut Bufs<'_>,
    ) {
        let state = x.d;
        let prog = &self.program;
        let st = &prog.steps[k];
        let ae = st.action_entries;
        match st.kind {
            // Contiguous weights: one slice per state value.
            StepKind::Indicator => {
                let r = st.weights + prog.row(st, state);
                for (t, w) in table.iter_mut().zip(&self.weights[r..r + ae]) {
                    *t += w;
                }
                if let Some(n) = norms {
                    n.iter_mut().for_each(|n| *n += 1.0);
                }
            }
            StepKind::Tables => {
                let r = st.values + prog.row(st, state);
                let w = &self.weights[st.weights..st.weights + st.k];
                program::add_weighted_rows(table, w, &prog.values[r..r + ae * st.k]);
                if let Some(n) = norms {
                    let stored = &prog.values[r + ae * st.k..r + ae * (st.k + 1)];
                    n.iter_mut().zip(stored).for_each(|(n, v)| *n += v);
                }
            }
            StepKind::Custom | StepKind::Real => self.add_closure_block(k, x, table, norms, bufs),
        }
    }

    /// [`add_block`](Self::add_block) for the blocks evaluated through closures (custom and
    /// real), kept out of line so that the tabulated blocks' loop stays small.
    #[inline(never)]
    fn add_closure_block(
        &self,
        k: usize,
        x: Obs<'_>,
        table: &mut [f64],
        norms: Option<&mut [f64]>,
        bufs: &mut Bufs<'_>,
    ) {
        let st = &self.program.steps[k];
        let ae = st.action_entries;
        let b = &self.basis.blocks()[k];
        match b.kind() {
            BlockKind::Custom { f, .. } => {
                let w = &self.weights[st.weights..st.weights + st.k];
                let sb = &mut bufs.state[..b.state_scope().len()];
                b.gather_state(x.d, sb);
                let out = &mut bufs.feat[..st.k];
                let mut norms = norms;
                b.for_each_action(bufs.action, |a, av| {
                    (f.0)(sb, av, out);
                    table[a] += w.iter().zip(out.iter()).map(|(w, v)| w * v).sum::<f64>();
                    if let Some(n) = norms.as_deref_mut() {
                        n[a] += out.iter().map(|v| v * v).sum::<f64>();
                    }
                });
            }
            // g(x) once, then one dot product of length m per joint action.
            BlockKind::Real { .. } => {
                let g = real_values(b, x.r, bufs.real, bufs.feat);
                let m = st.k;
                let w = &self.weights[st.weights..st.weights + m * ae];
                for (t, wa) in table.iter_mut().zip(w.chunks_exact(m)) {
                    *t += wa.iter().zip(g).map(|(w, v)| w * v).sum::<f64>();
                }
                if let Some(n) = norms {
                    let g2: f64 = g.iter().map(|v| v * v).sum();
                    n.iter_mut().for_each(|n| *n += g2);
                }
            }
            _ => {}
        }
    }

    /// Calls `visit(feature, value)` for every feature of φ(x, a) in increasing feature order
    /// (tables entries that are 0 included), using the workspace's buffers for custom and real
    /// blocks. State and action must be valid.
    #[inline]
    fn for_each_feature(
        &self,
        ws: &mut QWorkspace,
        x: Obs<'_>,
        action: &[usize],
        mut visit: impl FnMut(usize, f64),
    ) {
        let state = x.d;
        let prog = &self.program;
        for (k, st) in prog.steps.iter().enumerate() {
            match st.kind {
                StepKind::Indicator => {
                    visit(
                        st.weights + prog.row(st, state) + prog.entry(st, action),
                        1.0,
                    );
                }
                StepKind::Tables => {
                    // Feature-major rows: the entry's features are `action_entries` apart.
                    let e = st.values + prog.row(st, state) + prog.entry(st, action);
                    let ae = st.action_entries;
                    for f in 0..st.k {
                        visit(st.weights + f, prog.values[e + f * ae]);
                    }
                }
                StepKind::Custom => {
                    let buf = custom_features(&self.basis.blocks()[k], state, action, ws);
                    for (j, &v) in buf.iter().enumerate() {
                        visit(st.weights + j, v);
                    }
                }
                StepKind::Real => {
                    let first = st.weights + prog.entry(st, action) * st.k;
                    let b = &self.basis.blocks()[k];
                    let g = real_values(b, x.r, &mut ws.real_buf, &mut ws.feat_buf);
                    for (j, &v) in g.iter().enumerate() {
                        visit(first + j, v);
                    }
                }
            }
        }
    }

    /// Q(x, a) and ‖φ(x, a)‖² in one pass over the blocks, without building φ: what a
    /// normalised TD step needs.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for an invalid state or joint action.
    pub fn value_and_norm<S: QState + ?Sized>(
        &self,
        ws: &mut QWorkspace,
        state: &S,
        action: &[usize],
    ) -> Result<ValueAndNorm> {
        let x = Obs::of(state);
        self.plan.check(&ws.elim)?;
        self.check_state(x)?;
        self.check_action(action)?;
        let (mut value, mut squared_norm) = (0.0, 0.0);
        let w = &self.weights;
        self.for_each_feature(ws, x, action, |i, v| {
            value += w[i] * v;
            squared_norm += v * v;
        });
        Ok(ValueAndNorm {
            value,
            squared_norm,
        })
    }

    /// One normalised least-mean-squares step of Q(x, a) toward `target`:
    /// δ = target − Q(x, a), then w ← w + `step_size` · δ · φ(x, a) / max(1, ‖φ(x, a)‖²) — the
    /// update of linear TD learning — in two passes over the blocks and without building φ.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for an invalid state or joint action; [`Error::InvalidConfig`] when the step is not
    /// finite (a non-finite target or step size, or diverged weights), in which case the weights
    /// are left unchanged.
    pub fn lms_step<S: QState + ?Sized>(
        &mut self,
        ws: &mut QWorkspace,
        state: &S,
        action: &[usize],
        target: f64,
        step_size: f64,
    ) -> Result<LmsStep> {
        self.plan.check(&ws.elim)?;
        let current = self.value_and_norm(ws, state, action)?;
        let step = lms_scale(current, target, step_size)?;
        self.add_scaled(ws, Obs::of(state), action, step.1);
        Ok(step.0)
    }

    /// w ← w + `scale` · φ(x, a) for valid inputs, block by block.
    fn add_scaled(&mut self, ws: &mut QWorkspace, x: Obs<'_>, action: &[usize], scale: f64) {
        let state = x.d;
        for k in 0..self.program.steps.len() {
            let st = self.program.steps[k];
            let prog = &self.program;
            match st.kind {
                StepKind::Indicator => {
                    let e = st.weights + prog.row(&st, state) + prog.entry(&st, action);
                    self.weights[e] += scale;
                }
                StepKind::Tables => {
                    let e = st.values + prog.row(&st, state) + prog.entry(&st, action);
                    let w = &mut self.weights[st.weights..st.weights + st.k];
                    // Feature-major rows: the entry's features are `action_entries` apart.
                    let values = prog.values[e..].iter().step_by(st.action_entries);
                    for (w, v) in w.iter_mut().zip(values) {
                        *w += scale * v;
                    }
                }
                StepKind::Custom => {
                    let buf = custom_features(&self.basis.blocks()[k], state, action, ws);
                    for (w, v) in self.weights[st.weights..].iter_mut().zip(buf.iter()) {
                        *w += scale * v;
                    }
                }
                StepKind::Real => {
                    let first = st.weights + prog.entry(&st, action) * st.k;
                    let b = &self.basis.blocks()[k];
                    let g = real_values(b, x.r, &mut ws.real_buf, &mut ws.feat_buf);
                    for (w, v) in self.weights[first..first + st.k].iter_mut().zip(g) {
                        *w += scale * v;
                    }
                }
            }
        }
    }

    /// w ← w + `scale` · φ(x, a), without building φ (the linear gradient step).
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for an invalid state or joint action; [`Error::InvalidConfig`] for a non-finite
    /// `scale` (the weights are left unchanged).
    pub fn add_features<S: QState + ?Sized>(
        &mut self,
        ws: &mut QWorkspace,
        state: &S,
        action: &[usize],
        scale: f64,
    ) -> Result<()> {
        let x = Obs::of(state);
        self.plan.check(&ws.elim)?;
        self.check_state(x)?;
        self.check_action(action)?;
        check_scale(scale)?;
        self.add_scaled(ws, x, action, scale);
        Ok(())
    }

    /// Q(x, a).
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for an invalid state or joint action.
    pub fn value<S: QState + ?Sized>(&self, state: &S, action: &[usize]) -> Result<f64> {
        let x = Obs::of(state);
        let state = x.d;
        self.check_state(x)?;
        self.check_action(action)?;
        let mut state_buf = vec![0; self.max_scope];
        let mut action_buf = vec![0; self.max_scope];
        let mut feat_buf = vec![0.0; self.weights.len().min(1 << 16)];
        let mut real_buf = vec![0.0; crate::basis::MAX_REAL_INPUTS];
        let mut q = 0.0;
        for (k, b) in self.basis.blocks().iter().enumerate() {
            if feat_buf.len() < b.num_features() {
                feat_buf.resize(b.num_features(), 0.0);
            }
            let s = b.state_index(state);
            let a = b.action_index(action);
            let av = &mut action_buf[..b.agent_scope().len()];
            b.gather_action(action, av);
            let entry = s * b.action_entries() + a;
            q += self.block_value(
                k,
                x,
                entry,
                av,
                &mut state_buf,
                &mut feat_buf,
                &mut real_buf,
            );
        }
        Ok(q)
    }

    /// The feature vector φ(x, a), sparse (indicator blocks contribute one entry).
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for an invalid state or joint action.
    pub fn features<S: QState + ?Sized>(
        &self,
        state: &S,
        action: &[usize],
        out: &mut SparseFeatures,
    ) -> Result<()> {
        let mut ws = self.workspace();
        self.features_into(&mut ws, state, action, out)
    }

    /// [`features`](LinearQFunction::features) using the workspace's buffers: no allocation
    /// once `out` has grown to size.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for an invalid state or joint action.
    pub fn features_into<S: QState + ?Sized>(
        &self,
        ws: &mut QWorkspace,
        state: &S,
        action: &[usize],
        out: &mut SparseFeatures,
    ) -> Result<()> {
        let x = Obs::of(state);
        self.plan.check(&ws.elim)?;
        self.check_state(x)?;
        self.check_action(action)?;
        out.clear();
        self.for_each_feature(ws, x, action, |i, v| {
            if v != 0.0 {
                out.push(i, v);
            }
        });
        Ok(())
    }

    /// The greedy joint action argmax_a Q(x, a) (left in [`QWorkspace::action`]) and its value,
    /// by the max pass. Ties break towards lower actions.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) for an invalid state; [`Error::WorkspaceMismatch`] for a workspace of another
    /// Q-function structure.
    ///
    /// # Complexity
    /// Conditioning O(Σ blocks × actions of their scope) plus one max pass; no joint-action
    /// enumeration and no allocation.
    pub fn greedy<S: QState + ?Sized>(&self, ws: &mut QWorkspace, state: &S) -> Result<f64> {
        let x = Obs::of(state);
        self.plan.check(&ws.elim)?;
        self.check_state(x)?;
        let c = self.condition(ws, x);
        let v = self.plan.max(&mut ws.elim)?;
        ws.action.copy_from_slice(ws.elim.assignment());
        Ok(v + c)
    }

    /// max_a Q(x, a) without the maximiser (a TD target): the forward half of the max pass;
    /// equal to the value [`greedy`](Self::greedy) returns, and leaves
    /// [`QWorkspace::action`] as it was.
    ///
    /// # Errors
    /// As [`LinearQFunction::greedy`].
    pub fn max_value<S: QState + ?Sized>(&self, ws: &mut QWorkspace, state: &S) -> Result<f64> {
        let x = Obs::of(state);
        self.plan.check(&ws.elim)?;
        self.check_state(x)?;
        let c = self.condition(ws, x);
        Ok(self.plan.max_value(&mut ws.elim)? + c)
    }

    /// ln Σ_a exp(β Q(x, a)), by the sum pass.
    ///
    /// # Errors
    /// As [`LinearQFunction::greedy`], plus [`Error::InvalidBeta`].
    pub fn ln_partition<S: QState + ?Sized>(
        &self,
        ws: &mut QWorkspace,
        state: &S,
        beta: f64,
    ) -> Result<f64> {
        let x = Obs::of(state);
        self.plan.check(&ws.elim)?;
        self.check_state(x)?;
        let c = self.condition(ws, x);
        Ok(self.plan.ln_partition(&mut ws.elim, beta)? + beta * c)
    }

    /// Draws a ~ π(·|x) ∝ exp(β Q(x, a)) exactly (left in [`QWorkspace::action`] and returned).
    ///
    /// # Errors
    /// As [`LinearQFunction::ln_partition`].
    pub fn sample_action<'w, S: QState + ?Sized, R: Rng + ?Sized>(
        &self,
        ws: &'w mut QWorkspace,
        state: &S,
        beta: f64,
        rng: &mut R,
    ) -> Result<&'w [usize]> {
        let x = Obs::of(state);
        self.plan.check(&ws.elim)?;
        self.check_state(x)?;
        self.condition(ws, x);
        let a = self.plan.sample(&mut ws.elim, beta, rng)?;
        ws.action.copy_from_slice(a);
        Ok(&ws.action)
    }

    /// E_{a ~ π(·|x)}[φ(x, a)] for every feature (dense, into `out`), with π ∝ exp(β Q); returns
    /// ln Z. With φ(x, a) this gives ∇_w ln π(a|x) = β (φ(x, a) − E_π[φ(x, ·)]).
    ///
    /// # Errors
    /// As [`LinearQFunction::ln_partition`], plus [`Error::TableLength`] if `out` is not
    /// [`num_features`](LinearQFunction::num_features) long.
    pub fn expected_features<S: QState + ?Sized>(
        &self,
        ws: &mut QWorkspace,
        state: &S,
        beta: f64,
        out: &mut [f64],
    ) -> Result<f64> {
        let x = Obs::of(state);
        let state = x.d;
        self.plan.check(&ws.elim)?;
        if out.len() != self.weights.len() {
            return Err(Error::TableLength {
                scope: Vec::new(),
                expected: self.weights.len(),
                got: out.len(),
            });
        }
        self.check_state(x)?;
        let c = self.condition(ws, x);
        let ln_z = self.plan.marginals(&mut ws.elim, beta)? + beta * c;
        out.fill(0.0);
        let QWorkspace {
            elim,
            state_buf,
            action_buf,
            feat_buf,
            real_buf,
            ..
        } = ws;
        let prog = &self.program;
        for (g, group) in self.groups.iter().enumerate() {
            let p = elim.sorted_marginal(FactorId::new(g));
            for &k in &group.blocks {
                let b = &self.basis.blocks()[k];
                let off = self.offsets[k];
                let s = b.state_index(state);
                let ae = b.action_entries();
                match b.kind() {
                    BlockKind::Indicator => {
                        out[off + s * ae..off + (s + 1) * ae].copy_from_slice(p);
                    }
                    BlockKind::Tables { num_features, .. } => {
                        // From the program's feature-major copy, which conditioning has just
                        // read (the basis's own copy stays out of the cache).
                        let st = &prog.steps[k];
                        let r = st.values + prog.row(st, state);
                        let rows = &prog.values[r..r + ae * num_features];
                        let o = &mut out[off..off + num_features];
                        for (o, row) in o.iter_mut().zip(rows.chunks_exact(ae)) {
                            for (pa, v) in p.iter().zip(row) {
                                *o += pa * v;
                            }
                        }
                    }
                    BlockKind::Custom { num_features, f } => {
                        let sb = &mut state_buf[..b.state_scope().len()];
                        b.gather_state(state, sb);
                        let fb = &mut feat_buf[..*num_features];
                        b.for_each_action(action_buf, |a, av| {
                            (f.0)(sb, av, fb);
                            for (o, v) in out[off..off + num_features].iter_mut().zip(fb.iter()) {
                                *o += p[a] * v;
                            }
                        });
                    }
                    BlockKind::Real { .. } => {
                        let g = real_values(b, x.r, real_buf, feat_buf);
                        let m = g.len();
                        for (o, pa) in out[off..off + m * ae].chunks_exact_mut(m).zip(p) {
                            for (o, v) in o.iter_mut().zip(g) {
                                *o = pa * v;
                            }
                        }
                    }
                }
            }
        }
        for &k in &self.state_only {
            let b = &self.basis.blocks()[k];
            let off = self.offsets[k];
            let s = b.state_index(state);
            match b.kind() {
                BlockKind::Indicator => out[off + s] = 1.0,
                BlockKind::Tables { num_features, .. } => {
                    // One action entry: the program's row is the features, then ‖φ‖².
                    let st = &prog.steps[k];
                    let r = st.values + prog.row(st, state);
                    out[off..off + num_features].copy_from_slice(&prog.values[r..r + num_features]);
                }
                BlockKind::Custom { num_features, f } => {
                    let sb = &mut state_buf[..b.state_scope().len()];
                    b.gather_state(state, sb);
                    (f.0)(sb, &[], &mut out[off..off + num_features]);
                }
                BlockKind::Real { .. } => {
                    let g = real_values(b, x.r, real_buf, feat_buf);
                    out[off..off + g.len()].copy_from_slice(g);
                }
            }
        }
        Ok(ln_z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mdp::StateVar;

    #[test]
    fn groups_share_a_factor_per_agent_scope() {
        let mut basis = Basis::new(vec![2, 3], vec![2, 2, 2]).unwrap();
        let (a0, a1, a2) = (AgentId::new(0), AgentId::new(1), AgentId::new(2));
        basis
            .add_indicator("x", a0, vec![StateVar::new(0)], vec![a0, a1])
            .unwrap()
            .add_indicator("y", a1, vec![StateVar::new(1)], vec![a1, a0])
            .unwrap()
            .add_indicator("z", a2, vec![], vec![a2, a1])
            .unwrap()
            .add_constant("c", a0)
            .unwrap();
        let q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
        let terms = q.local_terms();
        assert_eq!(terms.len(), 2);
        assert_eq!(terms[0], (vec![a0, a1], vec![0, 1]));
        assert_eq!(q.coordination_edges(), vec![(a0, a1), (a1, a2)]);
        assert_eq!(q.num_features(), 8 + 12 + 4 + 1);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let mut basis = Basis::new(vec![2], vec![2]).unwrap();
        basis
            .add_indicator(
                "x",
                AgentId::new(0),
                vec![StateVar::new(0)],
                vec![AgentId::new(0)],
            )
            .unwrap();
        assert!(
            basis
                .add_indicator("bad", AgentId::new(3), vec![], vec![])
                .is_err()
        );
        assert!(
            basis
                .add_indicator("bad", AgentId::new(0), vec![StateVar::new(4)], vec![])
                .is_err()
        );
        let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
        let mut ws = q.workspace();
        assert!(q.greedy(&mut ws, &[2]).is_err());
        assert!(q.greedy(&mut ws, &[0, 0]).is_err());
        assert!(q.value(&[0], &[2]).is_err());
        assert!(q.set_weights(&[0.0; 3]).is_err());
        assert!(q.set_weights(&[0.0, f64::NAN, 0.0, 0.0]).is_err());
        assert!(LinearQFunction::from_json("{}", &PlanOptions::default()).is_err());
    }
}
