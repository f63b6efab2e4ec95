//! State value-function bases: V(x) = Σ_i w_i h_i(x), each h_i a table over a few state
//! variables.
//!
//! This is the basis of the approximate linear program (the *state* functions h themselves),
//! as opposed to [`Basis`](crate::basis::Basis), which holds state-action features such as the
//! backprojections g_h(x, a) that LSPI regresses on.

use std::collections::BTreeSet;

use crate::basis::{MAX_BLOCK_ENTRIES, SysAdminBasis};
use crate::env::sysadmin::SysAdmin;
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
    /// [`Error::InvalidParameter`] for an unknown owner, an unknown or repeated variable, no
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
        let bad = |reason: String| Error::InvalidParameter {
            name: format!("state basis block {name:?}"),
            value: format!("{scope:?}"),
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
    /// As [`StateBasis::add_tables`], plus [`Error::InvalidParameter`] for an entry out of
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
            .ok_or_else(|| Error::InvalidParameter {
                name: format!("state basis block {name:?}"),
                value: format!("{scope:?}"),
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
            return Err(Error::InvalidParameter {
                name: format!("state basis block {name:?}"),
                value: e.to_string(),
                reason: format!("indicator entry out of range (the scope has {size} values)"),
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
    /// [`Error::InvalidParameter`] when the state space exceeds [`MAX_BLOCK_ENTRIES`] squared
    /// entries (roughly 4096 states).
    pub fn full_indicator(mdp: &FactoredMdp) -> Result<Self> {
        let mut basis = StateBasis::for_mdp(mdp);
        let states = mdp
            .state_cards()
            .iter()
            .try_fold(1usize, |acc, &c| acc.checked_mul(c))
            .filter(|s| s.saturating_mul(*s) <= MAX_BLOCK_ENTRIES)
            .ok_or_else(|| Error::InvalidParameter {
                name: "full_indicator".into(),
                value: format!("{:?}", mdp.state_cards()),
                reason: "the state space is too large for a tabular basis".into(),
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
    /// [`Error::TableLength`] for a wrong number of weights, [`Error::InvalidAssignment`] for a
    /// state of the wrong length or with an out-of-range value.
    pub fn value(&self, weights: &[f64], state: &[usize]) -> Result<f64> {
        self.check_weights(weights)?;
        if state.len() != self.state_cards.len()
            || state.iter().zip(&self.state_cards).any(|(x, c)| x >= c)
        {
            return Err(Error::InvalidAssignment {
                reason: format!(
                    "state {state:?} does not fit the cardinalities {:?}",
                    self.state_cards
                ),
            });
        }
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

/// The SysAdmin value basis of the factored-LP approach, with one constant.
///
/// - [`SysAdminBasis::Single`]: per machine i, the indicators 1{S_i = s, L_i = l};
/// - [`SysAdminBasis::Pair`]: also, per network edge p → i, the indicators 1{S_p = s, S_i = s'}.
///
/// # Linear dependence
/// A machine's 9 single indicators sum to 1, so with all of them the basis would hold n copies
/// of the constant and the LP's weights would not be unique (the LP stays bounded, but an
/// interior-point solver then converges towards an unbounded optimal face). As in
/// [`sysadmin_basis`](crate::basis::sysadmin_basis) we drop (Dead, Success) from every machine
/// and add **one** constant (owned by agent 0); for the pairs we keep s, s' ∈ {Good, Faulty}
/// (4 per edge), which with the single indicators span every function of (S_p, S_i). The span
/// — hence the LP's optimal value function — is that of the full spec basis.
///
/// # Errors
/// None for a valid SysAdmin model; the errors of [`StateBasis::add_tables`] otherwise.
pub fn sysadmin_state_basis(
    sys: &SysAdmin,
    mdp: &FactoredMdp,
    kind: SysAdminBasis,
) -> Result<StateBasis> {
    let mut basis = StateBasis::for_mdp(mdp);
    basis.add_constant("constant", AgentId::new(0))?;
    let singles: Vec<usize> = (0..8).collect();
    for i in 0..sys.num_machines() {
        let m = AgentId::new(i);
        let scope = vec![SysAdmin::status_var(m), SysAdmin::load_var(m)];
        basis.add_indicators(format!("single[{i}]"), m, scope, Some(&singles))?;
    }
    if kind == SysAdminBasis::Pair {
        for (p, i) in sys.edges() {
            let scope = vec![SysAdmin::status_var(p), SysAdmin::status_var(i)];
            basis.add_indicators(
                format!("pair[{}->{}]", p.index(), i.index()),
                i,
                scope,
                Some(&[0, 1, 3, 4]),
            )?;
        }
    }
    Ok(basis)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::sysadmin::{SysAdminParams, Topology};

    #[test]
    fn sysadmin_bases_have_the_documented_sizes() {
        let sys = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default()).unwrap();
        let mdp = sys.to_factored_mdp().unwrap();
        let single = sysadmin_state_basis(&sys, &mdp, SysAdminBasis::Single).unwrap();
        assert_eq!(single.num_features(), 1 + 8 * 4);
        let pair = sysadmin_state_basis(&sys, &mdp, SysAdminBasis::Pair).unwrap();
        assert_eq!(pair.num_features(), 1 + 8 * 4 + 4 * 4);
    }

    #[test]
    fn value_reads_the_right_entries() {
        let sys = SysAdmin::new(Topology::Star { n: 2 }, SysAdminParams::default()).unwrap();
        let mdp = sys.to_factored_mdp().unwrap();
        let basis = sysadmin_state_basis(&sys, &mdp, SysAdminBasis::Single).unwrap();
        let mut w = vec![0.0; basis.num_features()];
        w[0] = 1.0; // constant
        w[1 + 2] = 10.0; // machine 0: (Good, Success) is flat index 2
        w[9 + 3] = 100.0; // machine 1: (Faulty, Idle) is flat index 3
        assert_eq!(basis.value(&w, &[0, 2, 1, 0]).unwrap(), 111.0);
        assert_eq!(basis.value(&w, &[2, 2, 2, 2]).unwrap(), 1.0);
        assert!(basis.value(&w, &[0, 2, 1]).is_err());
        assert!(basis.value(&w[1..], &[0, 2, 1, 0]).is_err());
    }

    #[test]
    fn bad_blocks_are_rejected() {
        let sys = SysAdmin::new(Topology::Star { n: 2 }, SysAdminParams::default()).unwrap();
        let mdp = sys.to_factored_mdp().unwrap();
        let mut b = StateBasis::for_mdp(&mdp);
        let s0 = StateVar::new(0);
        assert!(
            b.add_tables("x", AgentId::new(5), vec![s0], vec![vec![0.0; 3]])
                .is_err()
        );
        assert!(
            b.add_tables("x", AgentId::new(0), vec![s0, s0], vec![vec![0.0; 9]])
                .is_err()
        );
        assert!(
            b.add_tables("x", AgentId::new(0), vec![s0], vec![vec![0.0; 2]])
                .is_err()
        );
        assert!(
            b.add_tables("x", AgentId::new(0), vec![s0], vec![])
                .is_err()
        );
        assert!(
            b.add_indicators("x", AgentId::new(0), vec![s0], Some(&[3]))
                .is_err()
        );
        assert_eq!(b.num_features(), 0);
    }
}
