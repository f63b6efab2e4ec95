//! SysAdmin's bases: the generic local bases of [`crate::basis`] applied to SysAdmin.

use crate::basis::{Basis, BasisKind, IndicatorCoding, local_basis, local_basis_coded};
use crate::error::Result;
use crate::mdp::FactoredMdp;
use crate::planning::{StateBasis, local_state_basis};

use super::SysAdmin;

/// `mdp` must be a SysAdmin model of `sys`'s size (2 state variables per machine).
fn check_model(sys: &SysAdmin, mdp: &FactoredMdp) -> Result<()> {
    let n = sys.num_machines();
    if mdp.num_agents() != n || mdp.num_state_vars() != 2 * n {
        return Err(crate::Error::ShapeMismatch {
            what: "SysAdmin model (agents, state variables)".into(),
            expected: format!("{n}, {}", 2 * n),
            got: format!("{}, {}", mdp.num_agents(), mdp.num_state_vars()),
        });
    }
    Ok(())
}

/// The two SysAdmin bases of the factored-LP approach: the generic [`BasisKind`] (single:
/// per machine, indicators of (S_i, L_i); pair: also per network edge p → i, indicators of
/// (S_p, S_i)).
pub type SysAdminBasis = BasisKind;

/// The SysAdmin basis for LSPI: backprojections of the spec's indicators plus the local rewards
/// and one constant — [`local_basis`] applied to SysAdmin.
///
/// # Linear dependence
/// The 9 indicators of (S_i, L_i) sum to 1, so their backprojections do too: with all of them,
/// every machine would carry a copy of the constant and the LSTDQ matrix would be singular. The
/// generic rule ([`crate::basis::local_indicator_blocks`]) drops (Dead, Success) from each
/// machine and keeps **one** constant feature (owned by agent 0). Likewise the pair indicators
/// 1{S_p = s, S_i = s'} are, summed over s' (or s), indicators of a single status, already
/// spanned by the single block; only s, s' ∈ {Good, Faulty} are kept (4 per edge), which
/// together with the single indicators span every function of (S_p, S_i).
///
/// Each machine's block is owned by that machine; an edge p → i's block by i. `sys` must be
/// the instance `mdp` was made from ([`SysAdmin::to_factored_mdp`]); the edges come from the
/// model's DBN, which are the network's.
///
/// # Errors
/// Errors of [`local_basis`] (none for a valid SysAdmin model).
pub fn sysadmin_basis(sys: &SysAdmin, mdp: &FactoredMdp, kind: SysAdminBasis) -> Result<Basis> {
    check_model(sys, mdp)?;
    local_basis(mdp, kind)
}

/// [`sysadmin_basis`] with the indicators in `coding` ([`IndicatorCoding::OneHot`]: all 9
/// indicators per machine and all 9 of (S_p, S_i) per edge — the basis for coordinated
/// Q-learning; see [`IndicatorCoding`]).
///
/// # Errors
/// As [`sysadmin_basis`].
pub fn sysadmin_basis_coded(
    sys: &SysAdmin,
    mdp: &FactoredMdp,
    kind: SysAdminBasis,
    coding: IndicatorCoding,
) -> Result<Basis> {
    check_model(sys, mdp)?;
    local_basis_coded(mdp, kind, coding)
}

/// The SysAdmin value basis of the factored-LP approach, with one constant: the generic
/// [`local_state_basis`] applied to SysAdmin.
///
/// - [`BasisKind::Single`]: per machine i, the indicators 1{S_i = s, L_i = l};
/// - [`BasisKind::Pair`]: also, per network edge p → i, the indicators 1{S_p = s, S_i = s'}.
///
/// # Linear dependence
/// As in [`sysadmin_basis`]: (Dead, Success) dropped per machine, s, s' ∈ {Good, Faulty} per
/// edge, one constant. With all 9 indicators per machine the LP's weights would not be unique
/// (the LP stays bounded, but an interior-point solver then converges towards an unbounded
/// optimal face). The span — hence the LP's optimal value function — is that of the full spec
/// basis.
///
/// # Errors
/// None for a valid SysAdmin model; the errors of [`local_state_basis`] otherwise.
pub fn sysadmin_state_basis(
    sys: &SysAdmin,
    mdp: &FactoredMdp,
    kind: SysAdminBasis,
) -> Result<StateBasis> {
    check_model(sys, mdp)?;
    local_state_basis(mdp, kind)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::sysadmin::{SysAdminParams, Topology};
    use crate::mdp::{AgentId, StateVar};
    use crate::planning::StateBasis;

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
