//! FireFightingGraph's bases: the generic single basis, and a pair basis over adjacent agents.
//!
//! Agent i's local state is (house i, house i + 1), so adjacent agents' local scopes overlap
//! and the generic [`BasisKind::Pair`] scopes (a neighbour's parents next to the variables
//! they influence, e.g. (house i − 1, house i)) all lie inside some agent's single scope: on
//! this model the generic pair basis spans nothing more than the single one. The pair basis
//! here adds, for every two adjacent agents i and i + 1, the functions of their joint local
//! state (houses i, i + 1, i + 2) that the single blocks do not span.

use crate::basis::{Basis, BasisKind, IndicatorBlock, local_indicator_blocks};
use crate::error::{Error, Result};
use crate::mdp::{AgentId, FactoredMdp};
use crate::planning::StateBasis;

use super::FireFightingGraph;

/// The bases of [`firefighting_basis`] and [`firefighting_state_basis`]:
/// - [`BasisKind::Single`]: per agent i, the indicators of (house i, house i + 1) — the generic
///   single basis;
/// - [`BasisKind::Pair`]: also, per adjacent pair (i, i + 1), the corner terms over
///   (house i, house i + 1, house i + 2) of the subsets {i, i + 2} and {i, i + 1, i + 2}.
pub type FireFightingBasis = BasisKind;

/// `mdp` must be the model of `ffg` (one state variable per house, one agent per firefighter).
fn check_model(ffg: &FireFightingGraph, mdp: &FactoredMdp) -> Result<()> {
    let n = ffg.num_houses() - 1;
    if mdp.num_agents() != n || mdp.num_state_vars() != n + 1 {
        return Err(Error::ShapeMismatch {
            what: "FireFightingGraph model (agents, state variables)".into(),
            expected: format!("{n}, {}", n + 1),
            got: format!("{}, {}", mdp.num_agents(), mdp.num_state_vars()),
        });
    }
    Ok(())
}

/// The state-function blocks of `kind`.
///
/// # Linear dependence
/// A function of (x_i, x_{i+1}, x_{i+2}) decomposes uniquely into corner terms
/// Π_{j ∈ T} 1{x_j = v_j} over subsets T, each v_j below N_f − 1. The single blocks span every
/// subset of {i, i + 1} and of {i + 1, i + 2}; the pair block adds the corner terms of the two
/// other subsets, {i, i + 2} and {i, i + 1, i + 2} ((N_f − 1)² + (N_f − 1)³ functions, 12 for
/// N_f = 3). Different pairs add different subsets, so the whole basis (with one constant) has
/// no redundancy among its state functions.
fn blocks(
    ffg: &FireFightingGraph,
    mdp: &FactoredMdp,
    kind: BasisKind,
) -> Result<Vec<IndicatorBlock>> {
    check_model(ffg, mdp)?;
    let mut out = local_indicator_blocks(mdp, BasisKind::Single)?;
    if kind != BasisKind::Pair {
        return Ok(out);
    }
    let nf = ffg.params().fire_levels;
    let n = ffg.num_houses() - 1;
    // Corner values: every v_j < N_f − 1. Tables are row-major over (x_i, x_{i+1}, x_{i+2}).
    let corners = nf - 1;
    let size = nf * nf * nf;
    for i in 0..n.saturating_sub(1) {
        let mut tables = Vec::with_capacity(corners * corners * (1 + corners));
        for a in 0..corners {
            for c in 0..corners {
                let mut t = vec![0.0; size];
                for b in 0..nf {
                    t[(a * nf + b) * nf + c] = 1.0;
                }
                tables.push(t);
            }
        }
        for a in 0..corners {
            for b in 0..corners {
                for c in 0..corners {
                    let mut t = vec![0.0; size];
                    t[(a * nf + b) * nf + c] = 1.0;
                    tables.push(t);
                }
            }
        }
        out.push(IndicatorBlock {
            name: format!("pair[{i},{}]", i + 1),
            owner: AgentId::new(i + 1),
            scope: (i..i + 3).map(FireFightingGraph::house_var).collect(),
            tables,
        });
    }
    Ok(out)
}

/// The FireFightingGraph Q-function basis for LSPI, Q-learning and policy gradient: one
/// constant, the local rewards, and the backprojections through `mdp` of the blocks of
/// [`FireFightingBasis`] `kind` (a pair block owned by the right agent of its pair).
///
/// # Errors
/// [`Error::ShapeMismatch`] when `mdp` is not a model of `ffg`'s size; the errors of
/// [`Basis::add_backprojection`] (none for a model of [`FireFightingGraph::to_factored_mdp`]
/// with N_f ≤ 16).
///
/// # Examples
/// ```
/// use coordinated_rl::basis::{BasisKind, local_basis};
/// use coordinated_rl::env::firefighting::{FireFightingGraph, FireFightingParams, firefighting_basis};
/// let ffg = FireFightingGraph::new(3, FireFightingParams::default())?;
/// let mdp = ffg.to_factored_mdp()?;
/// let single = firefighting_basis(&ffg, &mdp, BasisKind::Single)?;
/// // The generic pair basis adds nothing here; this one adds 12 functions per adjacent pair.
/// assert_eq!(local_basis(&mdp, BasisKind::Pair)?.num_features(), single.num_features());
/// let pair = firefighting_basis(&ffg, &mdp, BasisKind::Pair)?;
/// assert_eq!(pair.num_features(), single.num_features() + 2 * 12);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn firefighting_basis(
    ffg: &FireFightingGraph,
    mdp: &FactoredMdp,
    kind: FireFightingBasis,
) -> Result<Basis> {
    let blocks = blocks(ffg, mdp, kind)?;
    let mut basis = Basis::for_mdp(mdp);
    basis.add_constant("constant", AgentId::new(0))?;
    basis.add_rewards(mdp)?;
    for block in blocks {
        basis.add_backprojection(block.name, block.owner, mdp, &block.scope, &block.tables)?;
    }
    Ok(basis)
}

/// The FireFightingGraph value basis of the factored LP: one constant and the blocks of
/// [`FireFightingBasis`] `kind` as state functions.
///
/// # Errors
/// As [`firefighting_basis`], with [`StateBasis::add_tables`].
pub fn firefighting_state_basis(
    ffg: &FireFightingGraph,
    mdp: &FactoredMdp,
    kind: FireFightingBasis,
) -> Result<StateBasis> {
    let blocks = blocks(ffg, mdp, kind)?;
    let mut basis = StateBasis::for_mdp(mdp);
    basis.add_constant("constant", AgentId::new(0))?;
    for block in blocks {
        basis.add_tables(block.name, block.owner, block.scope, block.tables)?;
    }
    Ok(basis)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::firefighting::FireFightingParams;

    #[test]
    fn sizes_and_shape_checks() {
        for n in 1..5 {
            let ffg = FireFightingGraph::new(n, FireFightingParams::default()).unwrap();
            let mdp = ffg.to_factored_mdp().unwrap();
            let single = firefighting_state_basis(&ffg, &mdp, BasisKind::Single).unwrap();
            let pair = firefighting_state_basis(&ffg, &mdp, BasisKind::Pair).unwrap();
            // Per agent 8 single indicators for the first, then the new corners of house i+1:
            // the generic rule gives 1 + 8 + 6·(n − 1) (each later agent shares one house).
            assert_eq!(single.num_features(), 1 + 8 + 6 * (n - 1));
            assert_eq!(pair.num_features(), single.num_features() + 12 * (n - 1));
            let other = FireFightingGraph::new(n + 1, FireFightingParams::default()).unwrap();
            assert!(matches!(
                firefighting_basis(&other, &mdp, BasisKind::Pair),
                Err(Error::ShapeMismatch { .. })
            ));
        }
    }
}
