//! The factored approximate LP against the same LP written out flat, and against the exact
//! solver.

use coordinated_rl::Error;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::SysAdminBasis;
use coordinated_rl::env::sysadmin::sysadmin_state_basis;
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
use coordinated_rl::error::LpFailure;
use coordinated_rl::mdp::{AgentId, ExactConfig, ExactSolver, FactoredMdp, StateVar};
use coordinated_rl::planning::{
    FactoredLp, LpConfig, StateBasis, StateRelevance, flat_lp, lp_q_function, solve_flat_lp,
};

/// Agreement expected between two interior-point solves of equivalent LPs (relative).
const LP_TOL: f64 = 1e-6;

fn sysadmin(t: Topology) -> (SysAdmin, FactoredMdp) {
    let env = SysAdmin::new(t, SysAdminParams::default()).unwrap();
    let mdp = env.to_factored_mdp().unwrap();
    (env, mdp)
}

fn rel_close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn factored_lp_optimum_equals_the_flat_lp_optimum() {
    let topologies = [
        Topology::Ring { n: 2 },
        Topology::Star { n: 2 },
        Topology::Ring { n: 3 },
        Topology::Star { n: 3 },
    ];
    for t in topologies {
        let (sys, mdp) = sysadmin(t.clone());
        for kind in [SysAdminBasis::Single, SysAdminBasis::Pair] {
            let basis = sysadmin_state_basis(&sys, &mdp, kind).unwrap();
            for relevance in [StateRelevance::Uniform, StateRelevance::InitialState] {
                let config = LpConfig::default().with_relevance(relevance);
                let factored = FactoredLp::new(&mdp, &basis, &config).unwrap();
                let f = factored.solve().unwrap();
                let flat = solve_flat_lp(&mdp, &basis, &config).unwrap();
                assert!(
                    rel_close(f.objective, flat.objective, LP_TOL),
                    "{t:?} {kind:?} {relevance:?}: factored {} vs flat {}",
                    f.objective,
                    flat.objective
                );
                // The factored weights are feasible for the flat LP (up to solver tolerance)...
                let program = flat_lp(&mdp, &basis, &config).unwrap();
                assert!(program.max_violation(&f.weights).unwrap() < 1e-6);
                // ...and the factored LP is smaller than the flat one from n = 3 on.
                if t.num_machines() == 3 {
                    assert!(f.num_constraints < flat.num_constraints);
                }
            }
        }
    }
}

#[test]
fn complete_basis_recovers_v_star() {
    for t in [Topology::Star { n: 2 }, Topology::Ring { n: 2 }] {
        let (_, mdp) = sysadmin(t.clone());
        let basis = StateBasis::full_indicator(&mdp).unwrap();
        assert_eq!(basis.num_features(), 81);
        let sol = FactoredLp::new(&mdp, &basis, &LpConfig::default())
            .unwrap()
            .solve()
            .unwrap();
        let exact = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
        let v_star = exact.solve().unwrap().values;
        // Flat state indices are row-major with variable 0 slowest, as the full indicator.
        let worst = sol
            .weights
            .iter()
            .zip(&v_star)
            .map(|(w, v)| (w - v).abs() / v.abs().max(1.0))
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "{t:?}: worst relative gap {worst}");
        let x0 = mdp.initial_state().unwrap();
        let v0 = basis.value(&sol.weights, x0).unwrap();
        let i0 = exact.space().state_index(x0).unwrap();
        assert!(rel_close(v0, v_star[i0], 1e-7));
    }
}

#[test]
fn lp_value_bounds_v_star_from_above_and_its_policy_is_near_optimal() {
    let (sys, mdp) = sysadmin(Topology::Star { n: 3 });
    let basis = sysadmin_state_basis(&sys, &mdp, SysAdminBasis::Single).unwrap();
    let sol = FactoredLp::new(&mdp, &basis, &LpConfig::default())
        .unwrap()
        .solve()
        .unwrap();
    let exact = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
    let v_star = exact.solve().unwrap().values;
    let space = exact.space();
    // Any feasible V of the LP satisfies V ≥ T V, hence V ≥ V*.
    for (i, vs) in v_star.iter().enumerate() {
        let x = space.state(i).unwrap();
        assert!(basis.value(&sol.weights, &x).unwrap() >= vs - 1e-6);
    }
    let q = lp_q_function(&mdp, &basis, &sol.weights, &PlanOptions::default()).unwrap();
    let mut ws = q.workspace();
    let eval = exact
        .evaluate_policy(|x, a| {
            q.greedy(&mut ws, x).unwrap();
            a.copy_from_slice(ws.action());
        })
        .unwrap();
    let i0 = space.state_index(mdp.initial_state().unwrap()).unwrap();
    let ratio = eval.values[i0] / v_star[i0];
    eprintln!(
        "star n=3 single basis: V^LP(x0) = {:.4}, V*(x0) = {:.4}, ratio {ratio:.4}",
        eval.values[i0], v_star[i0]
    );
    assert!(ratio > 0.97, "LP policy reaches only {ratio} of V*");
}

#[test]
fn lp_q_function_is_reward_plus_discounted_backprojection() {
    let (sys, mdp) = sysadmin(Topology::Ring { n: 3 });
    let basis = sysadmin_state_basis(&sys, &mdp, SysAdminBasis::Pair).unwrap();
    let w: Vec<f64> = (0..basis.num_features())
        .map(|i| (i as f64 * 0.37).sin())
        .collect();
    let q = lp_q_function(&mdp, &basis, &w, &PlanOptions::default()).unwrap();
    let gamma = mdp.discount();
    let exact = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
    let space = exact.space();
    // Brute force: R(x, a) + γ Σ_x' P(x'|x, a) V(x') for a few (x, a).
    for (xi, ai) in [(0, 0), (17, 3), (400, 7), (728, 5)] {
        let x = space.state(xi).unwrap();
        let a = space.joint_action(ai).unwrap();
        let mut expect = mdp.reward(&x, &a).unwrap();
        for yi in 0..space.num_states() {
            let y = space.state(yi).unwrap();
            let p = mdp.transition_prob(&x, &a, &y).unwrap();
            if p > 0.0 {
                expect += gamma * p * basis.value(&w, &y).unwrap();
            }
        }
        let got = q.value(&x, &a).unwrap();
        assert!(
            (got - expect).abs() < 1e-9,
            "({xi}, {ai}): {got} vs {expect}"
        );
    }
}

#[test]
fn size_cap_and_solver_failures_are_typed_errors() {
    let (sys, mdp) = sysadmin(Topology::Star { n: 4 });
    let basis = sysadmin_state_basis(&sys, &mdp, SysAdminBasis::Single).unwrap();
    let tiny = LpConfig::default().with_max_constraints(50);
    assert!(matches!(
        FactoredLp::new(&mdp, &basis, &tiny),
        Err(Error::LpTooLarge { cap: 50, .. } | Error::TableTooLarge { cap: 50, .. })
    ));
    assert!(matches!(
        solve_flat_lp(&mdp, &basis, &tiny),
        Err(Error::FlatSpaceTooLarge { .. })
    ));
    // No constant in the span: V = w 1{L_1 = Success} cannot dominate the reward of machine 0.
    let mut bad = StateBasis::for_mdp(&mdp);
    bad.add_indicators(
        "load[1]=success",
        AgentId::new(1),
        vec![StateVar::new(3)],
        Some(&[2]),
    )
    .unwrap();
    assert!(matches!(
        FactoredLp::new(&mdp, &bad, &LpConfig::default())
            .unwrap()
            .solve(),
        Err(Error::LpFailed {
            failure: LpFailure::Infeasible,
            ..
        })
    ));
    let few = LpConfig::default().with_max_iterations(1);
    assert!(matches!(
        FactoredLp::new(&mdp, &basis, &few).unwrap().solve(),
        Err(Error::LpFailed {
            failure: LpFailure::IterationLimit,
            ..
        })
    ));
    // A basis of another model.
    let (_, other) = sysadmin(Topology::Star { n: 2 });
    assert!(matches!(
        FactoredLp::new(&other, &basis, &LpConfig::default()),
        Err(Error::InvalidConfig { .. })
    ));
}

#[test]
fn lp_size_grows_linearly_on_stars() {
    let count = |n| {
        let (sys, mdp) = sysadmin(Topology::Star { n });
        let basis = sysadmin_state_basis(&sys, &mdp, SysAdminBasis::Single).unwrap();
        let lp = FactoredLp::new(&mdp, &basis, &LpConfig::default()).unwrap();
        lp.program().num_constraints()
    };
    let (c5, c10, c20) = (count(5), count(10), count(20));
    // Each extra leaf adds the same number of constraints.
    assert_eq!(c20 - c10, 2 * (c10 - c5));
}
