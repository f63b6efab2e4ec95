//! State value-function bases: V(x) = Σ_i w_i h_i(x), each h_i a table over a few state
//! variables.
//!
//! This is the basis of the approximate linear program (the *state* functions h themselves),
//! as opposed to [`Basis`](crate::basis::Basis), which holds state-action features such as the
//! backprojections g_h(x, a) that LSPI regresses on.

use std::collections::BTreeSet;

use crate::basis::{BasisKind, MAX_BLOCK_ENTRIES, local_indicator_blocks};
use crate::error::{Error, Result};
use crate::mdp::{AgentId, FactoredMdp, StateVar};

/// A group of state functions over one scope, owned by one agent.
///
/// Tables are laid out row-major over the scope in the order given (last fastest), one table
/// per feature — the layout [`backproject`](crate::basis::backproject) reads.
#[derive(Clone, Debug, PartialEq)]
pub struct StateBlock {
    name: String,
    owner: AgentId,
    scope: Vec<StateVar>,
    cards: Vec<usize>,
    strides: Vec<usize>,
    tables: Vec<Vec<f64>>,
}

impl StateBlock {
    /// Its name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The agent whose local Q-function receives the block's backprojection.
    pub fn owner(&self) -> AgentId {
        self.owner
    }

    /// The state variables read, in layout order.
    pub fn scope(&self) -> &[StateVar] {
        &self.scope
    }

    /// Cardinalities of the scope.
    pub fn cards(&self) -> &[usize] {
        &self.cards
    }

    /// One table per feature, each over the scope.
    pub fn tables(&self) -> &[Vec<f64>] {
        &self.tables
    }

    /// Number of features.
    pub fn num_features(&self) -> usize {
        self.tables.len()
    }

    /// Flat index of the scope's values in a full (validated) state.
    pub(crate) fn entry(&self, state: &[usize]) -> usize {
        self.scope
            .iter()
            .zip(&self.strides)
            .map(|(v, s)| state[v.index()] * s)
            .sum()
    }
}

/// A validated list of [`StateBlock`]s over the state variables of one model; features are
/// numbered block by block in the order added.
#[derive(Clone, Debug, PartialEq)]
pub struct StateBasis {
    state_cards: Vec<usize>,
    num_agents: usize,
    blocks: Vec<StateBlock>,
}

impl StateBasis {
    /// An empty basis over the state variables (and agents, the possible owners) of `mdp`.
    pub fn for_mdp(mdp: &FactoredMdp) -> Self {
        StateBasis {
            state_cards: mdp.state_cards().to_vec(),
            num_agents: mdp.num_agents(),
            blocks: Vec::new(),
        }
    }

    /// State cardinalities.
    pub fn state_cards(&self) -> &[usize] {
        &self.state_cards
    }

    /// The blocks in order.
    pub fn blocks(&self) -> &[StateBlock] {
        &self.blocks
    }

    /// Total number of features (= weights).
    pub fn num_features(&self) -> usize {
        self.blocks.iter().map(StateBlock::num_features).sum()
    }

    /// Adds tables over `scope` (row-major in the order given), one per feature.
    ///
    /// # Errors
    /// [`Error::InvalidBlock`] for an unknown owner, an unknown or repeated variable, no
    /// tables, or a scope whose tables would exceed [`MAX_BLOCK_ENTRIES`];
    /// [`Error::TableLength`] and [`Error::InvalidEntry`] (entries must be finite).
    pub fn add_tables(
        &mut self,
        name: impl Into<String>,
        owner: AgentId,
        scope: Vec<StateVar>,
        tables: Vec<Vec<f64>>,
    ) -> Result<&mut Self> {
        let name = name.into();
        let bad = |reason: String| Error::InvalidBlock {
            block: format!("{name} over {scope:?}"),
            reason,
        };
        if owner.index() >= self.num_agents {
            return Err(bad(format!("owner {owner} does not exist")));
        }
        if tables.is_empty() {
            return Err(bad("a block needs at least one table".into()));
        }
        if scope.iter().collect::<BTreeSet<_>>().len() != scope.len() {
            return Err(bad("a state variable is listed twice".into()));
        }
        let mut cards = Vec::with_capacity(scope.len());
        for v in &scope {
            cards.push(
                *self
                    .state_cards
                    .get(v.index())
                    .ok_or_else(|| bad(format!("{v} does not exist")))?,
            );
        }
        let size = cards
            .iter()
            .try_fold(1usize, |acc, &c| acc.checked_mul(c))
            .filter(|s| s.saturating_mul(tables.len()) <= MAX_BLOCK_ENTRIES)
            .ok_or_else(|| bad(format!("tables above {MAX_BLOCK_ENTRIES} entries")))?;
        for t in &tables {
            if t.len() != size {
                return Err(Error::TableLength {
                    scope: scope.iter().map(|v| v.index()).collect(),
                    expected: size,
                    got: t.len(),
                });
            }
            if let Some(entry) = t.iter().position(|v| !v.is_finite()) {
                return Err(Error::InvalidEntry {
                    entry,
                    value: t[entry],
                });
            }
        }
        let mut strides = vec![0; cards.len()];
        let mut s = 1;
        for (st, &c) in strides.iter_mut().zip(&cards).rev() {
            *st = s;
            s *= c;
        }
        self.blocks.push(StateBlock {
            name,
            owner,
            scope,
            cards,
            strides,
            tables,
        });
        Ok(self)
    }

    /// Adds indicators 1{x_scope = e} of the joint values `entries` of `scope` (flat row-major
    /// indices; every joint value when `None`).
    ///
    /// # Errors
    /// As [`StateBasis::add_tables`], plus [`Error::InvalidBlock`] for an entry out of
    /// range.
    pub fn add_indicators(
        &mut self,
        name: impl Into<String>,
        owner: AgentId,
        scope: Vec<StateVar>,
        entries: Option<&[usize]>,
    ) -> Result<&mut Self> {
        let name = name.into();
        let size = scope
            .iter()
            .map(|v| self.state_cards.get(v.index()).copied().unwrap_or(1))
            .try_fold(1usize, |acc, c| acc.checked_mul(c))
            .filter(|&s| s <= MAX_BLOCK_ENTRIES)
            .ok_or_else(|| Error::InvalidBlock {
                block: format!("{name} over {scope:?}"),
                reason: format!("more than {MAX_BLOCK_ENTRIES} joint values"),
            })?;
        let all: Vec<usize>;
        let entries = match entries {
            Some(e) => e,
            None => {
                all = (0..size).collect();
                &all
            }
        };
        if let Some(&e) = entries.iter().find(|&&e| e >= size) {
            return Err(Error::InvalidBlock {
                block: format!("{name} over {scope:?}"),
                reason: format!("indicator entry {e} out of range (the scope has {size} values)"),
            });
        }
        let tables = entries
            .iter()
            .map(|&e| {
                let mut t = vec![0.0; size];
                t[e] = 1.0;
                t
            })
            .collect();
        self.add_tables(name, owner, scope, tables)
    }

    /// Adds the constant function 1.
    ///
    /// # Errors
    /// As [`StateBasis::add_tables`] (an unknown owner).
    pub fn add_constant(&mut self, name: impl Into<String>, owner: AgentId) -> Result<&mut Self> {
        self.add_tables(name, owner, Vec::new(), vec![vec![1.0]])
    }

    /// The complete basis of a small model: one indicator per joint state (a tabular V).
    ///
    /// # Errors
    /// [`Error::ResourceLimit`] when the state space exceeds [`MAX_BLOCK_ENTRIES`] squared
    /// entries (roughly 4096 states).
    pub fn full_indicator(mdp: &FactoredMdp) -> Result<Self> {
        let mut basis = StateBasis::for_mdp(mdp);
        let states = mdp
            .state_cards()
            .iter()
            .try_fold(1usize, |acc, &c| acc.checked_mul(c))
            .filter(|s| s.saturating_mul(*s) <= MAX_BLOCK_ENTRIES)
            .ok_or_else(|| Error::ResourceLimit {
                what: "tabular state basis (states squared)".into(),
                needed: mdp
                    .state_cards()
                    .iter()
                    .fold(1u128, |a, &c| a.saturating_mul(c as u128))
                    .saturating_pow(2),
                cap: MAX_BLOCK_ENTRIES as u128,
            })?;
        let scope = (0..mdp.num_state_vars()).map(StateVar::new).collect();
        basis.add_indicators(
            "full",
            AgentId::new(0),
            scope,
            Some(&(0..states).collect::<Vec<_>>()),
        )?;
        Ok(basis)
    }

    /// V(x) = Σ_i w_i h_i(x).
    ///
    /// # Errors
    /// [`Error::TableLength`] for a wrong number of weights, [`Error::ShapeMismatch`] for a
    /// state of the wrong length, [`Error::InvalidAssignment`] for one with an out-of-range
    /// value.
    pub fn value(&self, weights: &[f64], state: &[usize]) -> Result<f64> {
        self.check_weights(weights)?;
        crate::error::check_domain("state", state, &self.state_cards)?;
        let mut v = 0.0;
        let mut off = 0;
        for b in &self.blocks {
            let e = b.entry(state);
            for (t, w) in b.tables.iter().zip(&weights[off..]) {
                v += w * t[e];
            }
            off += b.num_features();
        }
        Ok(v)
    }

    pub(crate) fn check_weights(&self, weights: &[f64]) -> Result<()> {
        if weights.len() != self.num_features() {
            return Err(Error::TableLength {
                scope: Vec::new(),
                expected: self.num_features(),
                got: weights.len(),
            });
        }
        Ok(())
    }
}

/// The generic local value basis of any factored MDP for the factored LP: one constant (owned
/// by agent 0) and the indicator blocks of [`local_indicator_blocks`](crate::basis::local_indicator_blocks)
/// as state functions (not backprojected), with the linear-dependence rule documented there.
///
/// # Errors
/// [`Error::ResourceLimit`] or [`Error::InvalidBlock`] for a scope too large to tabulate.
///
/// # Examples
/// ```
/// use coordinated_rl::basis::BasisKind;
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::planning::local_state_basis;
/// let sys = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default())?;
/// let mdp = sys.to_factored_mdp()?;
/// // Per machine 8 indicators of (S_i, L_i), per edge 4 of (S_p, S_i), one constant.
/// assert_eq!(local_state_basis(&mdp, BasisKind::Pair)?.num_features(), 1 + 8 * 4 + 4 * 4);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn local_state_basis(mdp: &FactoredMdp, kind: BasisKind) -> Result<StateBasis> {
    let mut basis = StateBasis::for_mdp(mdp);
    basis.add_constant("constant", AgentId::new(0))?;
    for block in local_indicator_blocks(mdp, kind)? {
        basis.add_tables(block.name, block.owner, block.scope, block.tables)?;
    }
    Ok(basis)
}
