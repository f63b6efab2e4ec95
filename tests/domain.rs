//! One domain check (issue 23, item 3): every layer reports a value outside its domain as the
//! same typed `Error::InvalidAssignment` (what, index, value, cardinality), and a vector of
//! the wrong length as `Error::ShapeMismatch`.

use coordinated_rl::basis::{BasisKind, local_basis};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::mdp::{ExactConfig, ExactSolver, Simulator};
use coordinated_rl::qfunction::LinearQFunction;
use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
use coordinated_rl::{Error, SysAdmin, SysAdminParams, Topology};

fn bad(what: &str, index: usize, value: usize, cardinality: usize) -> Error {
    Error::InvalidAssignment {
        what: what.into(),
        index,
        value,
        cardinality,
    }
}

#[test]
fn every_layer_reports_the_same_typed_domain_error() {
    let sys = SysAdmin::new(Topology::Ring { n: 3 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let q = LinearQFunction::new(
        local_basis(&mdp, BasisKind::Pair).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let (mut next, mut r) = (Vec::new(), vec![0.0; 3]);
    // Machine 2's load (state variable 5) is 7; loads take 3 values.
    let state = vec![0, 0, 0, 0, 0, 7];
    let action = vec![0, 0, 0];
    let expected = bad("state", 5, 7, 3);
    assert_eq!(mdp.check_state(&state), Err(expected.clone()));
    assert_eq!(q.value(&state, &action), Err(expected.clone()));
    assert_eq!(solver.space().state_index(&state), Err(expected.clone()));
    assert_eq!(
        mdp.step_into(&state, &action, &mut next, &mut r, &mut rng),
        Err(expected.clone())
    );
    assert_eq!(
        sys.step_into(&state, &action, &mut next, &mut r, &mut rng),
        Err(expected.clone())
    );
    // Agent 1 reboots with action 2; agents have 2 actions.
    let (state, action) = (vec![0; 6], vec![0, 2, 0]);
    let expected = bad("joint action", 1, 2, 2);
    assert_eq!(mdp.check_joint_action(&action), Err(expected.clone()));
    assert_eq!(q.value(&state, &action), Err(expected.clone()));
    assert_eq!(
        solver.space().joint_action_index(&action),
        Err(expected.clone())
    );
    assert_eq!(
        sys.step_into(&state, &action, &mut next, &mut r, &mut rng),
        Err(expected.clone())
    );
    // The message names all four.
    assert_eq!(
        expected.to_string(),
        "joint action: entry 1 is 2, outside its domain 0..2"
    );
    // Wrong lengths are shape errors everywhere.
    let short = vec![0; 5];
    for e in [
        mdp.check_state(&short).unwrap_err(),
        q.value(&short, &[0, 0, 0]).unwrap_err(),
        solver.space().state_index(&short).unwrap_err(),
        mdp.step_into(&short, &[0, 0, 0], &mut next, &mut r, &mut rng)
            .unwrap_err(),
        sys.step_into(&short, &[0, 0, 0], &mut next, &mut r, &mut rng)
            .unwrap_err(),
    ] {
        assert!(matches!(e, Error::ShapeMismatch { .. }), "{e}");
    }
}
