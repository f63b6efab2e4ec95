//! Generic indicator bases of any factored MDP, from its agents' local state scopes.
//!
//! # Scopes
//! - **single**: for every agent i, its local state variables X_i
//!   ([`FactoredMdp::local_state_vars`]: declared owners, else the variables whose transition
//!   depends on the agent's action) jointly;
//! - **pair** (single, plus): for every ordered pair of agents (p, i), p ≠ i, coupled through
//!   the DBN — a variable of X_i has a parent in X_p \ X_i — the scope made of those parents
//!   followed by the variables of X_i they influence ([`pair_scopes`]).
//!
//! # Linear dependence
//! Indicators over a scope sum to 1, and indicators over overlapping scopes share their
//! marginals, so taking every indicator of every scope makes the basis linearly dependent and
//! the LSTDQ matrix (or the LP's weights) singular. The builder keeps one constant and, in
//! scope order, only the functions that the earlier blocks do not span. Functions of a scope S
//! decompose uniquely as a sum over subsets T ⊆ S of "corner" terms
//! Π_{j ∈ T} 1{x_j = v_j} with every v_j below its variable's last value; a block over S adds
//! - when no nonempty subset of S is spanned yet: the indicators of every joint value of S but
//!   the last (row-major in scope order) — the same span as all its corner terms;
//! - otherwise: the corner terms of the subsets T ⊆ S not spanned yet (by increasing size, then
//!   in scope order), as tables over S.
//!
//! The result spans every function of every scope (and their sums) with no redundancy among
//! the state functions. Their backprojections through the model (and the local rewards next to
//! them) can still be dependent when the dynamics make them so — a variable whose next value
//! ignores every parent backprojects every indicator to a constant — which is what LSPI's ridge
//! is for. On
//! SysAdmin this is 8 indicators per machine (all of (S_i, L_i) but (Dead, Success)) and 4 per
//! edge (S_p, S_i ∈ {Good, Faulty}), the bases of the papers with the redundancy removed.

use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};

use super::{Basis, MAX_BLOCK_ENTRIES};
use crate::error::{Error, Result};
use crate::factor::{for_each_assignment, row_major_strides};
use crate::mdp::{AgentId, FactoredMdp, StateVar};

/// Most variables in one scope of a generic local basis.
pub const MAX_SCOPE_VARS: usize = 16;

/// Which scopes a generic local basis covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum BasisKind {
    /// Each agent's local state jointly.
    Single,
    /// Single, plus each DBN-coupled pair of agents.
    Pair,
}

impl std::str::FromStr for BasisKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "single" => Ok(BasisKind::Single),
            "pair" => Ok(BasisKind::Pair),
            _ => Err(Error::InvalidConfig {
                field: "basis".into(),
                value: s.into(),
                reason: "expected single or pair".into(),
            }),
        }
    }
}

/// How a generic local basis parametrises the functions of each scope.
///
/// Both codings span the same functions. They differ in what gradient learners see:
/// least-squares and LP solutions depend only on the span (LSPI, the factored LP), but an
/// online gradient step w ← w + α δ φ moves every (x, a) by α δ φ(x, a)·φ(x', a'), and that
/// inner product depends on the coding. With [`Independent`](Self::Independent) coding the
/// last joint value of each scope has no feature of its own (the constant stands for it), so
/// a step that lowers Q everywhere lowers it *less* where the last value is likely: while the
/// values are still moving from their zero start toward a negative level, the greedy action
/// drifts toward the last value, whatever it means in the model (in a fire-fighting line whose
/// reward is the current fire level, the highest level: with the former step-size schedule,
/// which had decayed to its floor long before the values settled, coordinated Q-learning
/// learned a policy worse than random).
/// [`OneHot`](Self::OneHot) gives every joint value its own indicator, which makes the
/// inner product symmetric in the values; the features are then linearly dependent, which
/// gradient steps do not mind and least squares does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum IndicatorCoding {
    /// Linearly independent: the linear-dependence rule of [`local_indicator_blocks`]. For
    /// LSPI, the LP and every least-squares use.
    #[default]
    Independent,
    /// Every joint value of every scope its own indicator (linearly dependent). For online
    /// gradient learners: coordinated Q-learning, policy gradient from scratch.
    OneHot,
}

impl std::str::FromStr for IndicatorCoding {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "independent" => Ok(IndicatorCoding::Independent),
            "one-hot" => Ok(IndicatorCoding::OneHot),
            _ => Err(Error::InvalidConfig {
                field: "indicator coding".into(),
                value: s.into(),
                reason: "expected independent or one-hot".into(),
            }),
        }
    }
}

/// One block of a generic indicator basis: 0/1 state functions over `scope`.
#[derive(Clone, Debug, PartialEq)]
pub struct IndicatorBlock {
    /// `single[i]` or `pair[p->i]`.
    pub name: String,
    /// The agent whose local term holds the block.
    pub owner: AgentId,
    /// The state variables the tables range over (tables are row-major in this order).
    pub scope: Vec<StateVar>,
    /// The state functions, one table per feature.
    pub tables: Vec<Vec<f64>>,
}

/// The coupled pairs of the "pair" basis: `(p, i, scope)` for every ordered pair of distinct
/// agents such that a local variable of i has a parent among p's local variables that are not
/// i's; `scope` lists those parents, then the variables of i they influence (each part sorted).
/// Ordered by i, then p.
pub fn pair_scopes(mdp: &FactoredMdp) -> Vec<(AgentId, AgentId, Vec<StateVar>)> {
    let n = mdp.num_agents();
    let mut out = Vec::new();
    for i in (0..n).map(AgentId::new) {
        let xi = mdp.local_state_vars(i);
        for p in (0..n).map(AgentId::new).filter(|&p| p != i) {
            let xp = mdp.local_state_vars(p);
            let mut parents = BTreeSet::new();
            let mut children = BTreeSet::new();
            for &v in xi {
                let Some(cpt) = mdp.transition(v) else {
                    continue;
                };
                for u in cpt.state_parents() {
                    if xp.contains(u) && !xi.contains(u) {
                        parents.insert(*u);
                        children.insert(v);
                    }
                }
            }
            if !parents.is_empty() {
                let scope = parents.into_iter().chain(children).collect();
                out.push((p, i, scope));
            }
        }
    }
    out
}

/// The indicator blocks of the generic basis of `kind` for `mdp`, with the linear-dependence
/// rule applied (blocks that would add nothing are left out).
///
/// # Linear dependence
/// Indicators over one scope sum to 1, and overlapping scopes share marginals. Functions of a
/// scope S decompose uniquely into "corner" terms Π_{j ∈ T} 1{x_j = v_j} over subsets T ⊆ S,
/// each v_j below its variable's last value. In scope order, a block over S adds the
/// indicators of every joint value of S but the last when no nonempty subset of S is spanned
/// yet (the span of all its corner terms), and otherwise the corner terms of its subsets not
/// spanned yet (by increasing size, then in scope order). With one constant, the state
/// functions span every function of every scope with no redundancy.
///
/// # Errors
/// [`Error::ResourceLimit`], before anything is allocated, when a scope has more than
/// [`MAX_SCOPE_VARS`] variables or its block could exceed [`MAX_BLOCK_ENTRIES`] entries
/// (joint values squared: 4096 joint values at most).
pub fn local_indicator_blocks(mdp: &FactoredMdp, kind: BasisKind) -> Result<Vec<IndicatorBlock>> {
    local_indicator_blocks_coded(mdp, kind, IndicatorCoding::Independent)
}

/// The indicator blocks of the generic basis of `kind` for `mdp` in `coding`:
/// [`IndicatorCoding::Independent`] is [`local_indicator_blocks`];
/// [`IndicatorCoding::OneHot`] gives every scope (in the same order) the indicators of all
/// its joint values.
///
/// # Errors
/// As [`local_indicator_blocks`].
pub fn local_indicator_blocks_coded(
    mdp: &FactoredMdp,
    kind: BasisKind,
    coding: IndicatorCoding,
) -> Result<Vec<IndicatorBlock>> {
    let mut scopes: Vec<(String, AgentId, Vec<StateVar>)> = (0..mdp.num_agents())
        .map(AgentId::new)
        .map(|a| {
            (
                format!("single[{}]", a.index()),
                a,
                mdp.local_state_vars(a).to_vec(),
            )
        })
        .collect();
    if kind == BasisKind::Pair {
        for (p, i, scope) in pair_scopes(mdp) {
            scopes.push((format!("pair[{}->{}]", p.index(), i.index()), i, scope));
        }
    }
    let mut covered: BTreeSet<Vec<StateVar>> = BTreeSet::new();
    let mut blocks = Vec::new();
    for (name, owner, scope) in scopes {
        if scope.is_empty() {
            continue;
        }
        let cards: Vec<usize> = scope.iter().map(|v| mdp.state_cards()[v.index()]).collect();
        let joint: u128 = cards
            .iter()
            .fold(1u128, |a, &c| a.saturating_mul(c as u128));
        // Tables of `joint` entries, at most `joint` of them: refuse before allocating when
        // that could exceed the block cap (the same cap `Basis` applies to each block).
        if scope.len() > MAX_SCOPE_VARS || joint.saturating_mul(joint) > MAX_BLOCK_ENTRIES as u128 {
            return Err(Error::ResourceLimit {
                what: format!(
                    "indicator block {name} over {} variables (table entries x features)",
                    scope.len()
                ),
                needed: joint.saturating_mul(joint),
                cap: MAX_BLOCK_ENTRIES as u128,
            });
        }
        let size = joint as usize;
        let r = scope.len();
        // Subsets of the scope as bit masks, by increasing size, then in scope order.
        let mut masks: Vec<u32> = (1u32..(1 << r)).collect();
        masks.sort_by_key(|&m| {
            let positions: Vec<usize> = (0..r).filter(|j| m >> j & 1 == 1).collect();
            (m.count_ones(), positions)
        });
        let sub = |m: u32| -> Vec<StateVar> {
            let mut t: Vec<StateVar> = (0..r)
                .filter(|j| m >> j & 1 == 1)
                .map(|j| scope[j])
                .collect();
            t.sort_unstable();
            t
        };
        let new: Vec<u32> = masks
            .iter()
            .copied()
            .filter(|&m| !covered.contains(&sub(m)))
            .collect();
        let strides = row_major_strides(&cards);
        let mut tables = Vec::new();
        if coding == IndicatorCoding::OneHot {
            for e in 0..size {
                let mut t = vec![0.0; size];
                t[e] = 1.0;
                tables.push(t);
            }
        } else if new.len() == masks.len() {
            for e in 0..size - 1 {
                let mut t = vec![0.0; size];
                t[e] = 1.0;
                tables.push(t);
            }
        } else {
            for &m in &new {
                let vars: Vec<usize> = (0..r).filter(|j| m >> j & 1 == 1).collect();
                // Every corner value: v_j < card_j − 1 for j in the subset.
                let corner_cards: Vec<usize> = vars.iter().map(|&j| cards[j] - 1).collect();
                for_each_assignment(&corner_cards, |_, v| {
                    let mut t = vec![0.0; size];
                    for_each_assignment(&cards, |_, x| {
                        if vars.iter().zip(v).all(|(&j, &vj)| x[j] == vj) {
                            let idx: usize = x.iter().zip(&strides).map(|(a, s)| a * s).sum();
                            t[idx] = 1.0;
                        }
                    });
                    tables.push(t);
                });
            }
        }
        for m in masks {
            covered.insert(sub(m));
        }
        if !tables.is_empty() {
            blocks.push(IndicatorBlock {
                name,
                owner,
                scope,
                tables,
            });
        }
    }
    Ok(blocks)
}

/// The generic Q-function basis of any factored MDP, for LSPI, Q-learning and policy gradient:
/// one constant (owned by agent 0), every local reward of the model
/// ([`Basis::add_rewards`]), and the backprojection through the model of every block of
/// [`local_indicator_blocks`] (owned by the block's agent).
///
/// # Errors
/// The errors of [`local_indicator_blocks`] and of [`Basis::add_backprojection`] (a parent
/// scope too large to tabulate).
///
/// # Examples
/// A user-built model: two agents, each switching its own lamp, lamp 1 also flickering when
/// lamp 0 is off; the basis is built from the model alone.
/// ```
/// use coordinated_rl::basis::{BasisKind, local_basis};
/// use coordinated_rl::mdp::FactoredMdpBuilder;
/// let mut b = FactoredMdpBuilder::new(0.9);
/// let (l0, l1) = (b.add_state_var("lamp0", 2), b.add_state_var("lamp1", 2));
/// let (a0, a1) = (b.add_agent("a0", 2), b.add_agent("a1", 2));
/// b.set_transition_fn(l0, vec![l0], vec![a0], |_, a, row| row[a[0]] = 1.0)?;
/// b.set_transition_fn(l1, vec![l0, l1], vec![a1], |x, a, row| {
///     let on = if x[0] == 0 { 0.8 } else { 1.0 };
///     row[a[0]] = if a[0] == 1 { on } else { 1.0 };
///     row[1 - a[0]] = 1.0 - row[a[0]];
/// })?;
/// b.add_reward(a0, vec![l0], vec![], vec![0., 1.]);
/// b.add_reward(a1, vec![l1], vec![], vec![0., 1.]);
/// let mdp = b.build()?;
/// let basis = local_basis(&mdp, BasisKind::Pair)?;
/// // constant + 2 rewards + single[0] (1) + single[1] (1) + pair[0->1] (1)
/// assert_eq!(basis.num_features(), 6);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn local_basis(mdp: &FactoredMdp, kind: BasisKind) -> Result<Basis> {
    local_basis_coded(mdp, kind, IndicatorCoding::Independent)
}

/// [`local_basis`] with the indicators in `coding`: the constant, the local rewards, and the
/// backprojections of [`local_indicator_blocks_coded`]. [`IndicatorCoding::OneHot`] is the
/// basis for online gradient learners (see [`IndicatorCoding`] for why).
///
/// # Errors
/// As [`local_basis`].
pub fn local_basis_coded(
    mdp: &FactoredMdp,
    kind: BasisKind,
    coding: IndicatorCoding,
) -> Result<Basis> {
    let mut basis = Basis::for_mdp(mdp);
    basis.add_constant("constant", AgentId::new(0))?;
    basis.add_rewards(mdp)?;
    for block in local_indicator_blocks_coded(mdp, kind, coding)? {
        basis.add_backprojection(block.name, block.owner, mdp, &block.scope, &block.tables)?;
    }
    Ok(basis)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mdp::FactoredMdpBuilder;

    /// Rank of a set of vectors by Gaussian elimination.
    fn rank(mut rows: Vec<Vec<f64>>) -> usize {
        let mut r = 0;
        let cols = rows.first().map_or(0, Vec::len);
        for c in 0..cols {
            let Some(p) = (r..rows.len()).find(|&i| rows[i][c].abs() > 1e-9) else {
                continue;
            };
            rows.swap(r, p);
            for i in 0..rows.len() {
                if i != r {
                    let f = rows[i][c] / rows[r][c];
                    let pivot = rows[r].clone();
                    rows[i]
                        .iter_mut()
                        .zip(&pivot)
                        .for_each(|(x, y)| *x -= f * y);
                }
            }
            r += 1;
        }
        r
    }

    /// A line of 3 agents between 4 ternary "houses" (agent i acts on houses i and i + 1,
    /// house h depends on its neighbours): overlapping local scopes.
    fn line() -> FactoredMdp {
        let mut b = FactoredMdpBuilder::new(0.9);
        let h: Vec<StateVar> = (0..4)
            .map(|k| b.add_state_var(format!("h{k}"), 3))
            .collect();
        let a: Vec<AgentId> = (0..3).map(|k| b.add_agent(format!("a{k}"), 2)).collect();
        for k in 0..4 {
            let sp: Vec<StateVar> = (k.max(1) - 1..=(k + 1).min(3)).map(|j| h[j]).collect();
            let ap: Vec<AgentId> = [k.checked_sub(1), (k < 3).then_some(k)]
                .into_iter()
                .flatten()
                .map(|j| a[j])
                .collect();
            b.set_transition_fn(h[k], sp, ap, |_, _, row| row.fill(1.0 / 3.0))
                .unwrap();
        }
        b.build().unwrap()
    }

    /// Every state function of the blocks, evaluated on every joint state.
    fn functions(mdp: &FactoredMdp, blocks: &[IndicatorBlock]) -> Vec<Vec<f64>> {
        let cards = mdp.state_cards().to_vec();
        let mut constant = Vec::new();
        for_each_assignment(&cards, |_, _| constant.push(1.0));
        let mut out = vec![constant];
        for b in blocks {
            let bc: Vec<usize> = b.scope.iter().map(|v| cards[v.index()]).collect();
            let st = row_major_strides(&bc);
            for t in &b.tables {
                let mut f = Vec::new();
                for_each_assignment(&cards, |_, x| {
                    let idx: usize = b.scope.iter().zip(&st).map(|(v, s)| x[v.index()] * s).sum();
                    f.push(t[idx]);
                });
                out.push(f);
            }
        }
        out
    }

    #[test]
    fn overlapping_scopes_give_an_independent_spanning_basis() {
        let mdp = line();
        assert_eq!(
            mdp.local_state_vars(AgentId::new(1)),
            &[StateVar::new(1), StateVar::new(2)]
        );
        for kind in [BasisKind::Single, BasisKind::Pair] {
            let blocks = local_indicator_blocks(&mdp, kind).unwrap();
            let f = functions(&mdp, &blocks);
            assert_eq!(rank(f.clone()), f.len(), "{kind:?}: dependent features");
            // The span: every indicator of every scope is in it (adding one keeps the rank).
            let base = f.len();
            let cards = mdp.state_cards().to_vec();
            for a in 0..3 {
                let scope = mdp.local_state_vars(AgentId::new(a)).to_vec();
                for e in 0..9 {
                    let mut t = vec![0.0; 9];
                    t[e] = 1.0;
                    let extra = IndicatorBlock {
                        name: "x".into(),
                        owner: AgentId::new(0),
                        scope: scope.clone(),
                        tables: vec![t],
                    };
                    let mut g = f.clone();
                    g.push(functions(&mdp, &[extra]).pop().unwrap());
                    assert_eq!(rank(g), base, "indicator {e} of agent {a} not spanned");
                }
            }
            // Dimension of the functions of (h0,h1) + (h1,h2) + (h2,h3): a constant, 2 corner
            // terms per house, 4 per adjacent pair: 1 + 2·4 + 4·3 = 21.
            let _ = cards;
            assert_eq!(base, 21);
        }
    }

    /// One-hot blocks: every scope of the independent coding (and the pair scopes it drops as
    /// spanned) with the indicator of every joint value; the tables of a block sum to 1.
    #[test]
    fn one_hot_blocks_cover_every_joint_value() {
        let mdp = line();
        for kind in [BasisKind::Single, BasisKind::Pair] {
            let blocks = local_indicator_blocks_coded(&mdp, kind, IndicatorCoding::OneHot).unwrap();
            let singles = blocks
                .iter()
                .filter(|b| b.name.starts_with("single"))
                .count();
            assert_eq!(singles, 3);
            let pairs = blocks.iter().filter(|b| b.name.starts_with("pair")).count();
            assert_eq!(
                pairs,
                if kind == BasisKind::Pair {
                    pair_scopes(&mdp).len()
                } else {
                    0
                }
            );
            for b in &blocks {
                let size: usize = b
                    .scope
                    .iter()
                    .map(|v| mdp.state_cards()[v.index()])
                    .product();
                assert_eq!(b.tables.len(), size, "{}", b.name);
                for (e, t) in b.tables.iter().enumerate() {
                    assert_eq!(t.len(), size);
                    assert!(
                        t.iter()
                            .enumerate()
                            .all(|(j, &x)| x == f64::from(u8::from(j == e)))
                    );
                }
            }
            // The independent coding of the same model has fewer features.
            let indep: usize = local_indicator_blocks(&mdp, kind)
                .unwrap()
                .iter()
                .map(|b| b.tables.len())
                .sum();
            let hot: usize = blocks.iter().map(|b| b.tables.len()).sum();
            assert!(indep < hot);
        }
        assert_eq!(
            "one-hot".parse::<IndicatorCoding>().unwrap(),
            IndicatorCoding::OneHot
        );
        assert!("onehot".parse::<IndicatorCoding>().is_err());
    }
}
