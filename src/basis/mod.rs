//! Basis functions with declared scopes: the features of linear local Q-functions.
//!
//! A [`Basis`] is a list of [`FeatureBlock`]s. Each block reads a few state variables and a few
//! agents' actions (its *scope*), provides one or more features, and is owned by one agent (the
//! local term Q_j it belongs to). Blocks come in four kinds:
//! - **indicator**: one feature per joint value of the scope, exactly one of them 1 (stored
//!   sparsely: one active index per (x, a));
//! - **tables**: real-valued tables over the scope — backprojections, local rewards, a constant;
//! - **custom**: a user closure with a declared scope and feature count;
//! - **real**: functions of a few entries of a real-valued observation (radial basis functions,
//!   polynomials, a closure: [`real`]), one copy per joint action of the agent scope.
//!
//! Tables over a scope are laid out row-major over the state scope (in the order given) and then
//! the agent scope (sorted), and for several features, feature-minor:
//! `values[(state_index · |A| + action_index) · k + feature]`.
//!
//! The **backprojection** of a state function h over next-state variables X'_h is
//! g_h(x, a) = Σ_{x'_h} P(x'_h | x, a) h(x'_h) = Σ_{x'_h} Π_{i ∈ h} P(x'_i | pa_i) h(x'_h),
//! computed exactly from the CPTs over the union of the parents of X'_h (never the full state).
//!
//! For a simulator whose states are not discrete, real blocks read its observation directly
//! (through [`QState`]), and [`tiles`] turns continuous observations into discrete variables
//! (tile coding) that indicator blocks read.

use std::collections::BTreeSet;
use std::fmt;

mod backproject;
mod local;
pub mod real;
pub mod tiles;

pub use backproject::{Backprojection, backproject};
pub use local::{
    BasisKind, IndicatorBlock, IndicatorCoding, MAX_SCOPE_VARS, local_basis, local_basis_coded,
    local_indicator_blocks, local_indicator_blocks_coded, pair_scopes,
};
pub(crate) use real::Obs;
pub use real::{
    MAX_REAL_FEATURES, MAX_REAL_INPUTS, QState, RbfGrid, RealFeatures, RealSpec, StateParts,
};
use std::sync::Arc;
pub use tiles::{TileCoding, TileGroup, Tiled, TiledState};

use crate::error::{Error, Result};
use crate::factor::table_size;
use crate::mdp::{AgentId, FactoredMdp, StateVar};

/// Largest table a basis block may hold (entries × features).
pub const MAX_BLOCK_ENTRIES: usize = 1 << 24;

/// The closure type behind [`CustomFeatures`].
pub type FeatureFn = dyn Fn(&[usize], &[usize], &mut [f64]) + Send + Sync;

/// A user-supplied feature function: `f(state_values, action_values, out)` writes the block's
/// features for the values of its state scope and agent scope (in scope order).
#[derive(Clone)]
pub struct CustomFeatures(pub(crate) Arc<FeatureFn>);

impl CustomFeatures {
    /// Wraps a closure.
    pub fn new(f: impl Fn(&[usize], &[usize], &mut [f64]) + Send + Sync + 'static) -> Self {
        CustomFeatures(Arc::new(f))
    }
}

impl fmt::Debug for CustomFeatures {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("CustomFeatures(..)")
    }
}

/// How a block computes its features.
#[derive(Clone, Debug)]
#[non_exhaustive]
pub enum BlockKind {
    /// One feature per joint value of the scope; the active one is 1, the others 0.
    Indicator,
    /// `num_features` tables over the scope, feature-minor.
    Tables {
        /// Features per scope entry.
        num_features: usize,
        /// `values[(state_index · |A| + action_index) · num_features + f]`.
        values: Vec<f64>,
    },
    /// A closure.
    Custom {
        /// Features it writes.
        num_features: usize,
        /// The function.
        f: CustomFeatures,
    },
    /// Real functions g of observation entries, one copy per joint action of the agent
    /// scope: feature a' · m + k is g_k(x) · 1[a = a'] ([`real`]).
    Real {
        /// The observation entries read, in the family's input order.
        inputs: Vec<usize>,
        /// The family g (m = `features.len()` functions).
        features: RealFeatures,
    },
}

/// A group of features over one scope, owned by one agent.
#[derive(Clone, Debug)]
pub struct FeatureBlock {
    name: String,
    owner: AgentId,
    state_scope: Vec<StateVar>,
    agent_scope: Vec<AgentId>,
    state_cards: Vec<usize>,
    action_cards: Vec<usize>,
    state_strides: Vec<usize>,
    action_strides: Vec<usize>,
    state_entries: usize,
    action_entries: usize,
    kind: BlockKind,
}

impl FeatureBlock {
    /// Its name (for inspection and for matching saved files).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The agent whose local Q-function owns these features.
    pub fn owner(&self) -> AgentId {
        self.owner
    }

    /// State variables read, in layout order.
    pub fn state_scope(&self) -> &[StateVar] {
        &self.state_scope
    }

    /// Cardinalities of the state scope.
    pub fn state_cards(&self) -> &[usize] {
        &self.state_cards
    }

    /// Agents whose actions are read, sorted.
    pub fn agent_scope(&self) -> &[AgentId] {
        &self.agent_scope
    }

    /// The kind and its data.
    pub fn kind(&self) -> &BlockKind {
        &self.kind
    }

    /// Number of joint values of the state scope.
    pub fn state_entries(&self) -> usize {
        self.state_entries
    }

    /// Number of joint actions of the agent scope.
    pub fn action_entries(&self) -> usize {
        self.action_entries
    }

    /// Number of features.
    pub fn num_features(&self) -> usize {
        match &self.kind {
            BlockKind::Indicator => self.state_entries * self.action_entries,
            BlockKind::Tables { num_features, .. } | BlockKind::Custom { num_features, .. } => {
                *num_features
            }
            BlockKind::Real { features, .. } => features.len() * self.action_entries,
        }
    }

    /// Strides of the state scope in units of state entries (row-major, last fastest).
    pub(crate) fn state_strides(&self) -> &[usize] {
        &self.state_strides
    }

    /// Strides of the agent scope in units of action entries (row-major, last fastest).
    pub(crate) fn action_strides(&self) -> &[usize] {
        &self.action_strides
    }

    /// Index of the state scope's values in a full (validated) state.
    #[inline]
    pub(crate) fn state_index(&self, state: &[usize]) -> usize {
        self.state_scope
            .iter()
            .zip(&self.state_strides)
            .map(|(v, s)| state[v.index()] * s)
            .sum()
    }

    /// Index of the agent scope's actions in a full (validated) joint action.
    #[inline]
    pub(crate) fn action_index(&self, action: &[usize]) -> usize {
        self.agent_scope
            .iter()
            .zip(&self.action_strides)
            .map(|(a, s)| action[a.index()] * s)
            .sum()
    }

    /// Calls `f(action_index, action_values)` for every joint action of the agent scope.
    pub(crate) fn for_each_action(&self, buf: &mut [usize], mut f: impl FnMut(usize, &[usize])) {
        let buf = &mut buf[..self.agent_scope.len()];
        buf.fill(0);
        for idx in 0..self.action_entries {
            f(idx, buf);
            for j in (0..buf.len()).rev() {
                buf[j] += 1;
                if buf[j] < self.action_cards[j] {
                    break;
                }
                buf[j] = 0;
            }
        }
    }

    /// Gathers the values of the state scope from a full state.
    pub(crate) fn gather_state(&self, state: &[usize], out: &mut [usize]) {
        for (o, v) in out.iter_mut().zip(&self.state_scope) {
            *o = state[v.index()];
        }
    }

    /// Gathers the agent scope's actions from a full joint action.
    pub(crate) fn gather_action(&self, action: &[usize], out: &mut [usize]) {
        for (o, a) in out.iter_mut().zip(&self.agent_scope) {
            *o = action[a.index()];
        }
    }
}

/// A set of feature blocks over the variables of one model.
#[derive(Clone, Debug)]
pub struct Basis {
    state_cards: Vec<usize>,
    /// Length of the real observation that real blocks read (0: none).
    real_inputs: usize,
    action_counts: Vec<usize>,
    blocks: Vec<FeatureBlock>,
}

impl Basis {
    /// An empty basis over states with `state_cards` and agents with `action_counts`.
    ///
    /// # Errors
    /// [`Error::ZeroCardinality`] for a zero entry.
    pub fn new(state_cards: Vec<usize>, action_counts: Vec<usize>) -> Result<Self> {
        Basis::with_real_inputs(state_cards, 0, action_counts)
    }

    /// An empty basis over states with `state_cards` discrete values and a real observation
    /// of `real_inputs` entries ([`QState::real`]), for agents with `action_counts`: the basis
    /// of a simulator with continuous states, whose real blocks ([`Basis::add_real`]) read
    /// observation entries. A Q-function over a basis with real inputs refuses a state whose
    /// observation has another length or an entry that is not finite.
    ///
    /// # Errors
    /// [`Error::ZeroCardinality`] for a zero cardinality.
    pub fn with_real_inputs(
        state_cards: Vec<usize>,
        real_inputs: usize,
        action_counts: Vec<usize>,
    ) -> Result<Self> {
        for (var, &c) in state_cards.iter().chain(&action_counts).enumerate() {
            if c == 0 {
                return Err(Error::ZeroCardinality { var });
            }
        }
        Ok(Basis {
            state_cards,
            real_inputs,
            action_counts,
            blocks: Vec::new(),
        })
    }

    /// Length of the real observation the real blocks read (0: the basis reads none).
    pub fn real_inputs(&self) -> usize {
        self.real_inputs
    }

    /// An empty basis over the variables of `mdp`.
    pub fn for_mdp(mdp: &FactoredMdp) -> Self {
        Basis {
            state_cards: mdp.state_cards().to_vec(),
            real_inputs: 0,
            action_counts: mdp.action_counts().to_vec(),
            blocks: Vec::new(),
        }
    }

    /// State cardinalities.
    pub fn state_cards(&self) -> &[usize] {
        &self.state_cards
    }

    /// Actions per agent.
    pub fn action_counts(&self) -> &[usize] {
        &self.action_counts
    }

    /// The blocks, in the order added (their features are numbered in that order).
    pub fn blocks(&self) -> &[FeatureBlock] {
        &self.blocks
    }

    /// Total number of features.
    pub fn num_features(&self) -> usize {
        self.blocks.iter().map(FeatureBlock::num_features).sum()
    }

    /// The same features with every agent reading only its own action: the basis of an
    /// independent learner ([`crate::learn::independent`]) with the information of this one.
    ///
    /// Each block keeps its name, owner and state scope. A block that reads no action, or only
    /// its owner's, is kept as it is; an indicator or real block that reads other agents'
    /// actions becomes the block of the same kind over the same state scope (or observation
    /// entries and family) and its owner's action alone (its owner sees the same state, no
    /// longer the others' choices). The result
    /// has no factor over two agents, so its greedy joint action is every agent's own
    /// argmax.
    ///
    /// # Errors
    /// [`Error::InvalidBlock`] for a tables or custom block that reads another agent's action
    /// (its values for the owner's action alone are not defined), naming the block.
    pub fn own_actions(&self) -> Result<Basis> {
        let mut out = Basis {
            state_cards: self.state_cards.clone(),
            real_inputs: self.real_inputs,
            action_counts: self.action_counts.clone(),
            blocks: Vec::with_capacity(self.blocks.len()),
        };
        for b in &self.blocks {
            if b.agent_scope.iter().all(|&a| a == b.owner) {
                out.blocks.push(b.clone());
                continue;
            }
            if let BlockKind::Real { inputs, features } = &b.kind {
                out.add_real(
                    b.name.clone(),
                    b.owner,
                    inputs.clone(),
                    vec![b.owner],
                    features.clone(),
                )?;
                continue;
            }
            if !matches!(b.kind, BlockKind::Indicator) {
                let other = b.agent_scope.iter().find(|&&a| a != b.owner);
                return Err(Error::InvalidBlock {
                    block: b.name.clone(),
                    reason: format!(
                        "it reads the action of {} besides its owner {}; only indicator blocks \
                         can be restricted to their owner's action",
                        other.map_or_else(String::new, |a| a.to_string()),
                        b.owner
                    ),
                });
            }
            out.add_indicator(
                b.name.clone(),
                b.owner,
                b.state_scope.clone(),
                vec![b.owner],
            )?;
        }
        Ok(out)
    }

    /// Validates a scope and builds the block skeleton; agent scope sorted, with the permutation
    /// that maps the given agent order to the sorted one.
    fn skeleton(
        &self,
        name: String,
        owner: AgentId,
        state_scope: Vec<StateVar>,
        agent_scope: Vec<AgentId>,
        kind: BlockKind,
    ) -> Result<(FeatureBlock, Vec<usize>)> {
        let bad = |reason: String| Error::InvalidBlock {
            block: name.clone(),
            reason,
        };
        if owner.index() >= self.action_counts.len() {
            return Err(bad(format!("owner {owner} does not exist")));
        }
        let mut state_cards = Vec::with_capacity(state_scope.len());
        for v in &state_scope {
            state_cards.push(
                *self
                    .state_cards
                    .get(v.index())
                    .ok_or_else(|| bad(format!("state variable {v} does not exist")))?,
            );
        }
        if state_scope.iter().collect::<BTreeSet<_>>().len() != state_scope.len() {
            return Err(bad("a state variable is listed twice".into()));
        }
        let mut perm: Vec<usize> = (0..agent_scope.len()).collect();
        perm.sort_by_key(|&i| agent_scope[i]);
        let sorted: Vec<AgentId> = perm.iter().map(|&i| agent_scope[i]).collect();
        if sorted.windows(2).any(|w| w[0] == w[1]) {
            return Err(bad("an agent is listed twice".into()));
        }
        let mut action_cards = Vec::with_capacity(sorted.len());
        for a in &sorted {
            action_cards.push(
                *self
                    .action_counts
                    .get(a.index())
                    .ok_or_else(|| bad(format!("{a} does not exist")))?,
            );
        }
        let raw: Vec<usize> = (0..state_cards.len() + action_cards.len()).collect();
        let all: Vec<usize> = state_cards.iter().chain(&action_cards).copied().collect();
        let size = table_size(&raw, &all)?;
        if size > MAX_BLOCK_ENTRIES {
            return Err(bad(format!(
                "its scope has {size} joint values, above {MAX_BLOCK_ENTRIES}"
            )));
        }
        let strides = crate::factor::row_major_strides(&all);
        let ns = state_cards.len();
        let action_entries: usize = action_cards.iter().product();
        let block = FeatureBlock {
            name,
            owner,
            state_scope,
            agent_scope: sorted,
            state_entries: size / action_entries,
            action_entries,
            state_strides: strides[..ns].iter().map(|s| s / action_entries).collect(),
            action_strides: strides[ns..].to_vec(),
            state_cards,
            action_cards,
            kind,
        };
        Ok((block, perm))
    }

    /// Adds an indicator block: one feature per joint value of (state scope, agent scope).
    ///
    /// # Errors
    /// [`Error::InvalidBlock`] for unknown or repeated variables, an unknown owner, or a
    /// scope above [`MAX_BLOCK_ENTRIES`] values.
    pub fn add_indicator(
        &mut self,
        name: impl Into<String>,
        owner: AgentId,
        state_scope: Vec<StateVar>,
        agent_scope: Vec<AgentId>,
    ) -> Result<&mut Self> {
        let mut agent_scope = agent_scope;
        agent_scope.sort_unstable();
        let (block, _) = self.skeleton(
            name.into(),
            owner,
            state_scope,
            agent_scope,
            BlockKind::Indicator,
        )?;
        self.blocks.push(block);
        Ok(self)
    }

    /// Adds `num_features` real-valued tables over the scope, laid out over the state scope
    /// then the agent scope *in the orders given* (last fastest), feature-minor.
    ///
    /// # Errors
    /// As [`Basis::add_indicator`], plus [`Error::TableLength`] and [`Error::InvalidEntry`]
    /// (entries must be finite).
    pub fn add_tables(
        &mut self,
        name: impl Into<String>,
        owner: AgentId,
        state_scope: Vec<StateVar>,
        agent_scope: Vec<AgentId>,
        num_features: usize,
        values: Vec<f64>,
    ) -> Result<&mut Self> {
        let given_agents = agent_scope.clone();
        let (mut block, perm) = self.skeleton(
            name.into(),
            owner,
            state_scope,
            agent_scope,
            BlockKind::Indicator,
        )?;
        let entries = block.state_entries * block.action_entries;
        if values.len() != entries * num_features {
            return Err(Error::TableLength {
                scope: block.state_scope.iter().map(|v| v.index()).collect(),
                expected: entries * num_features,
                got: values.len(),
            });
        }
        if let Some(entry) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidEntry {
                entry,
                value: values[entry],
            });
        }
        // Reorder the action part from the given agent order to the sorted one.
        let values = if perm.iter().enumerate().all(|(i, &p)| i == p) {
            values
        } else {
            let given_cards: Vec<usize> = given_agents
                .iter()
                .map(|a| self.action_counts[a.index()])
                .collect();
            let mut sorted_stride_of_given = vec![0; perm.len()];
            for (pos, &i) in perm.iter().enumerate() {
                sorted_stride_of_given[i] = block.action_strides[pos];
            }
            let mut out = vec![0.0; values.len()];
            let k = num_features;
            for s in 0..block.state_entries {
                crate::factor::for_each_assignment(&given_cards, |given_idx, a| {
                    let sorted_idx: usize = a
                        .iter()
                        .zip(&sorted_stride_of_given)
                        .map(|(x, st)| x * st)
                        .sum();
                    let src = (s * block.action_entries + given_idx) * k;
                    let dst = (s * block.action_entries + sorted_idx) * k;
                    out[dst..dst + k].copy_from_slice(&values[src..src + k]);
                });
            }
            out
        };
        block.kind = BlockKind::Tables {
            num_features,
            values,
        };
        self.blocks.push(block);
        Ok(self)
    }

    /// Adds a block computed by a closure `f(state_values, action_values, out)` (values in
    /// scope order, agents sorted), writing `num_features` features.
    ///
    /// # Errors
    /// As [`Basis::add_indicator`].
    pub fn add_custom(
        &mut self,
        name: impl Into<String>,
        owner: AgentId,
        state_scope: Vec<StateVar>,
        agent_scope: Vec<AgentId>,
        num_features: usize,
        f: CustomFeatures,
    ) -> Result<&mut Self> {
        let mut agent_scope = agent_scope;
        agent_scope.sort_unstable();
        let (block, _) = self.skeleton(
            name.into(),
            owner,
            state_scope,
            agent_scope,
            BlockKind::Custom { num_features, f },
        )?;
        self.blocks.push(block);
        Ok(self)
    }

    /// Adds a real block: the family `features` of the observation entries `inputs` (in the
    /// family's input order), one copy per joint action of `agent_scope` (see [`real`]).
    ///
    /// # Errors
    /// [`Error::InvalidBlock`] for an unknown owner or agent, a repeated agent or input, an
    /// input outside the basis's [`real_inputs`](Basis::real_inputs), a family that reads
    /// another number of inputs, or more than [`MAX_BLOCK_ENTRIES`] features.
    pub fn add_real(
        &mut self,
        name: impl Into<String>,
        owner: AgentId,
        inputs: Vec<usize>,
        agent_scope: Vec<AgentId>,
        features: RealFeatures,
    ) -> Result<&mut Self> {
        let name = name.into();
        let bad = |reason: String| Error::InvalidBlock {
            block: name.clone(),
            reason,
        };
        if inputs.len() != features.inputs() {
            return Err(bad(format!(
                "its family reads {} inputs, {} are given",
                features.inputs(),
                inputs.len()
            )));
        }
        if let Some(&i) = inputs.iter().find(|&&i| i >= self.real_inputs) {
            return Err(bad(format!(
                "observation entry {i} does not exist (the basis reads {} real inputs: \
                 Basis::with_real_inputs)",
                self.real_inputs
            )));
        }
        if inputs.iter().collect::<BTreeSet<_>>().len() != inputs.len() {
            return Err(bad("an observation entry is listed twice".into()));
        }
        let mut agent_scope = agent_scope;
        agent_scope.sort_unstable();
        let m = features.len();
        let (block, _) = self.skeleton(
            name.clone(),
            owner,
            Vec::new(),
            agent_scope,
            BlockKind::Real { inputs, features },
        )?;
        if m.saturating_mul(block.action_entries) > MAX_BLOCK_ENTRIES {
            return Err(bad(format!(
                "{m} functions × {} joint actions is above {MAX_BLOCK_ENTRIES} features",
                block.action_entries
            )));
        }
        self.blocks.push(block);
        Ok(self)
    }

    /// Adds the constant feature 1 (owned by `owner`).
    ///
    /// # Errors
    /// As [`Basis::add_tables`].
    pub fn add_constant(&mut self, name: impl Into<String>, owner: AgentId) -> Result<&mut Self> {
        self.add_tables(name, owner, Vec::new(), Vec::new(), 1, vec![1.0])
    }

    /// Adds every local reward of `mdp` as a feature (owned by the reward's agent).
    ///
    /// # Errors
    /// As [`Basis::add_tables`].
    pub fn add_rewards(&mut self, mdp: &FactoredMdp) -> Result<&mut Self> {
        for (k, r) in mdp.rewards().iter().enumerate() {
            self.add_tables(
                format!("reward[{k}]"),
                r.agent(),
                r.state_scope().to_vec(),
                r.agent_scope().to_vec(),
                1,
                r.values().to_vec(),
            )?;
        }
        Ok(self)
    }

    /// Adds the backprojections of the state functions `hs` (each a table over `h_scope` at
    /// t + 1, row-major in the order given) through `mdp`, as one block of `hs.len()` features.
    ///
    /// # Errors
    /// [`Error::InvalidBlock`] for unknown variables, [`Error::TableLength`] for a table of
    /// the wrong size, and the errors of [`Basis::add_tables`].
    pub fn add_backprojection(
        &mut self,
        name: impl Into<String>,
        owner: AgentId,
        mdp: &FactoredMdp,
        h_scope: &[StateVar],
        hs: &[Vec<f64>],
    ) -> Result<&mut Self> {
        let g = backproject(mdp, h_scope, hs)?;
        self.add_tables(
            name,
            owner,
            g.state_scope,
            g.agent_scope,
            hs.len(),
            g.values,
        )
    }
}
