//! The exact solver against dense brute force, and the orderings one expects.

mod common;

use common::{Dense, tol};
use coordinated_rl::Error;
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use coordinated_rl::mdp::{
    AgentId, ExactConfig, ExactSolver, FactoredMdp, FactoredMdpBuilder, StateVar,
};
use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};

fn sysadmin(t: Topology) -> (SysAdmin, FactoredMdp) {
    let env = SysAdmin::new(t, SysAdminParams::default()).unwrap();
    let mdp = env.to_factored_mdp().unwrap();
    (env, mdp)
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

const REFERENCE: [SysAdminPolicy; 3] = [
    SysAdminPolicy::NeverReboot,
    SysAdminPolicy::RebootWhenDead,
    SysAdminPolicy::RebootWhenFaultyOrDead,
];

#[test]
fn solver_matches_dense_brute_force_on_two_machines() {
    for t in [
        Topology::Ring { n: 2 },
        Topology::Star { n: 2 },
        Topology::Chain { n: 2 },
    ] {
        let (_, mdp) = sysadmin(t);
        let dense = Dense::new(&mdp);
        let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
        // Factored Q against dense Q on an arbitrary value function.
        let v: Vec<f64> = (0..dense.ns).map(|x| (x as f64 * 0.37).sin()).collect();
        assert!(max_diff(&solver.q_values(&v).unwrap(), &dense.q(&v)) < 1e-12);

        let sol = solver.solve().unwrap();
        assert!(dense.bellman_residual(&sol.values) < tol::RESIDUAL);
        assert!(sol.bellman_residual < tol::RESIDUAL);
        // The greedy policy's dense value is V*.
        assert!(max_diff(&dense.evaluate(&sol.policy), &sol.values) < tol::VALUE);
        for pi in REFERENCE {
            let ev = solver
                .evaluate_policy(|x, a| pi.deterministic_action(x, a))
                .unwrap();
            let table: Vec<usize> = (0..dense.ns)
                .map(|x| {
                    let xs = solver.space().state(x).unwrap();
                    let mut a = vec![0; 2];
                    pi.deterministic_action(&xs, &mut a).unwrap();
                    solver.space().joint_action_index(&a).unwrap()
                })
                .collect();
            assert!(max_diff(&ev.values, &dense.evaluate(&table)) < tol::VALUE);
            let h = solver.evaluate_table_policy_horizon(&table, 100).unwrap();
            assert!(max_diff(&h, &dense.horizon(&table, 100)) < 1e-12);
        }
    }
}

#[test]
fn optimal_value_dominates_reference_policies() {
    for t in [
        Topology::Ring { n: 3 },
        Topology::Star { n: 3 },
        Topology::RingOfRings { rings: 1 },
    ] {
        let (_, mdp) = sysadmin(t);
        let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
        let sol = solver.solve().unwrap();
        let na = solver.space().num_joint_actions();
        let mut evals: Vec<Vec<f64>> = REFERENCE
            .iter()
            .map(|pi| {
                solver
                    .evaluate_policy(|x, a| pi.deterministic_action(x, a))
                    .unwrap()
                    .values
            })
            .collect();
        evals.push(
            solver
                .evaluate_stochastic_policy(|_, p| p.fill(1.0 / na as f64))
                .unwrap()
                .values,
        );
        for v in &evals {
            assert!(sol.values.iter().zip(v).all(|(s, p)| *s >= p - tol::VALUE));
        }
        // Rebooting dead machines beats never rebooting, from the initial state.
        let x0 = solver
            .space()
            .state_index(mdp.initial_state().unwrap())
            .unwrap();
        assert!(evals[1][x0] > evals[0][x0]);
        // Finite horizon: V*_100 of the optimal policy is below V* and close to it (γ^100 ≈ 0.006).
        let h = solver
            .evaluate_table_policy_horizon(&sol.policy, 100)
            .unwrap();
        assert!(h[x0] <= sol.values[x0] && h[x0] > 0.99 * sol.values[x0]);
    }
}

/// A random factored MDP with arbitrary parent scopes (not SysAdmin) exercises the contraction
/// on mixed scopes and domain sizes.
fn random_mdp(seed: u64) -> FactoredMdp {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut b = FactoredMdpBuilder::new(0.8);
    let cards = [2, 3, 2, 4];
    let vars: Vec<StateVar> = cards
        .iter()
        .enumerate()
        .map(|(i, &c)| b.add_state_var(format!("x{i}"), c))
        .collect();
    let agents: Vec<AgentId> = (0..3)
        .map(|j| b.add_agent(format!("a{j}"), 2 + j % 2))
        .collect();
    for (i, &v) in vars.iter().enumerate() {
        let sp: Vec<StateVar> = vars
            .iter()
            .copied()
            .filter(|_| rng.random_bool(0.5))
            .collect();
        let ap: Vec<AgentId> = agents
            .iter()
            .copied()
            .filter(|a| a.index() == i % 3 || rng.random_bool(0.3))
            .collect();
        b.set_transition_fn(v, sp, ap, |_, _, row| {
            let w: Vec<f64> = row.iter().map(|_| rng.random::<f64>() + 0.01).collect();
            let s: f64 = w.iter().sum();
            row.iter_mut().zip(&w).for_each(|(r, x)| *r = x / s);
        })
        .unwrap();
    }
    for &a in &agents {
        let scope = vec![vars[a.index()], vars[a.index() + 1]];
        let size = cards[a.index()] * cards[a.index() + 1] * 2;
        let values: Vec<f64> = (0..size).map(|_| rng.random::<f64>() * 2.0 - 0.5).collect();
        b.add_reward(a, scope, vec![agents[0]], values);
    }
    b.build().unwrap()
}

#[test]
fn solver_matches_dense_on_random_factored_models() {
    for seed in 0..5 {
        let mdp = random_mdp(seed);
        let dense = Dense::new(&mdp);
        let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
        let v: Vec<f64> = (0..dense.ns).map(|x| (x as f64).cos()).collect();
        assert!(max_diff(&solver.q_values(&v).unwrap(), &dense.q(&v)) < 1e-12);
        let r: Vec<f64> = (0..dense.ns * dense.na).map(|xa| dense.r[xa]).collect();
        assert!(max_diff(solver.rewards(), &r) < 1e-12);
        let sol = solver.solve().unwrap();
        assert!(dense.bellman_residual(&sol.values) < tol::RESIDUAL);
    }
}

#[test]
fn caps_and_bad_inputs_are_refused() {
    let (_, mdp) = sysadmin(Topology::Ring { n: 6 });
    assert!(matches!(
        ExactSolver::new(&mdp, ExactConfig::default()),
        Err(Error::FlatSpaceTooLarge {
            states: 531_441,
            joint_actions: 64,
            ..
        })
    ));
    let (_, mdp) = sysadmin(Topology::Ring { n: 2 });
    let small = ExactConfig::default().with_max_entries(100);
    assert!(matches!(
        ExactSolver::new(&mdp, small),
        Err(Error::FlatSpaceTooLarge { .. })
    ));
    let bad = ExactConfig::default().with_tolerance(0.0);
    assert!(matches!(
        ExactSolver::new(&mdp, bad),
        Err(Error::InvalidConfig { .. })
    ));
    let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
    assert!(solver.evaluate_policy(|_, a| a.fill(5)).is_err());
    // A policy's own error stops the evaluation and comes back unchanged, for every form.
    let fail = |_: &[usize], _: &mut [usize]| -> coordinated_rl::Result<()> {
        Err(coordinated_rl::Error::InvalidInput {
            what: "policy".into(),
            reason: "policy refused".into(),
        })
    };
    let fail_p = |_: &[usize], _: &mut [f64]| -> coordinated_rl::Result<()> {
        Err(coordinated_rl::Error::InvalidInput {
            what: "policy".into(),
            reason: "policy refused".into(),
        })
    };
    for e in [
        solver.evaluate_policy(fail).map(|_| ()),
        solver.evaluate_policy_horizon(fail, 5).map(|_| ()),
        solver.evaluate_stochastic_policy(fail_p).map(|_| ()),
        solver
            .evaluate_stochastic_policy_horizon(fail_p, 5)
            .map(|_| ()),
    ] {
        assert!(e.unwrap_err().to_string().contains("policy refused"));
    }
    // The first state whose policy call fails stops the run: later states are not visited.
    let mut calls = 0;
    let r = solver.evaluate_policy(|_, _| {
        calls += 1;
        if calls == 3 {
            Err(coordinated_rl::Error::InvalidInput {
                what: "policy".into(),
                reason: "third".into(),
            })
        } else {
            Ok(())
        }
    });
    assert!(r.is_err() && calls == 3);
    assert!(solver.evaluate_table_policy(&[0; 3]).is_err());
    assert!(
        solver
            .evaluate_stochastic_policy(|_, p| p.fill(0.5))
            .is_err()
    );
    assert!(solver.q_values(&[0.0; 3]).is_err());
    let few = ExactConfig::default().with_max_iterations(3);
    let solver = ExactSolver::new(&mdp, few).unwrap();
    assert!(matches!(
        solver.solve(),
        Err(Error::NotConverged { iterations: 3, .. })
    ));
}

/// Several policies evaluated at once, in interleaved lanes, give every policy's values bit
/// for bit as a single evaluation does, and agree with a dense finite-horizon recursion; more
/// policies than lanes, and a bad table, are handled.
#[test]
fn batched_horizon_evaluation_equals_single_evaluations() {
    // SysAdmin and random models (other shapes of the last contraction, which the batched
    // evaluation gathers at each policy's actions only).
    let (_, mdp) = sysadmin(Topology::Ring { n: 3 });
    check_batched_horizon(&mdp);
    for seed in [1, 2, 5, 8] {
        check_batched_horizon(&random_mdp(seed));
    }
}

fn check_batched_horizon(mdp: &FactoredMdp) {
    use coordinated_rl::mdp::POLICY_LANES;
    let solver = ExactSolver::new(mdp, ExactConfig::default()).unwrap();
    let ns = solver.space().num_states();
    let na = solver.space().num_joint_actions();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    let tables: Vec<Vec<usize>> = (0..POLICY_LANES + 3)
        .map(|_| (0..ns).map(|_| rng.random_range(0..na)).collect())
        .collect();
    let refs: Vec<&[usize]> = tables.iter().map(|t| t.as_slice()).collect();
    let batched = solver.evaluate_table_policies_horizon(&refs, 25).unwrap();
    assert_eq!(batched.len(), tables.len());
    // Every size of a last group (1, 2, 3 and 4 lanes, a full group), with repeated tables
    // (evaluated once, answered for every input), and on one thread and several: the same
    // bits.
    for count in [1, 2, 3, 4, 5, POLICY_LANES, POLICY_LANES + 1] {
        let mut some: Vec<&[usize]> = refs[..count].to_vec();
        some.insert(0, refs[count - 1]);
        some.push(refs[0]);
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let got = pool
                .install(|| solver.evaluate_table_policies_horizon(&some, 25))
                .unwrap();
            assert_eq!(got.len(), count + 2);
            assert_eq!(got[0], batched[count - 1]);
            assert_eq!(got[count + 1], batched[0]);
            assert_eq!(&got[1..=count], &batched[..count]);
        }
    }
    let dense = Dense::new(mdp);
    for (t, b) in tables.iter().zip(&batched) {
        let single = solver.evaluate_table_policy_horizon(t, 25).unwrap();
        assert_eq!(&single, b);
        // Dense: v_{h+1} = R_π + γ P_π v_h.
        let mut v = vec![0.0; ns];
        for _ in 0..25 {
            let q = dense.q(&v);
            v = (0..ns).map(|x| q[x * na + t[x]]).collect();
        }
        assert!(max_diff(&v, b) < 1e-9);
    }
    let bad = vec![na; ns];
    assert!(matches!(
        solver.evaluate_table_policies_horizon(&[&bad], 5),
        Err(Error::InvalidAssignment { .. })
    ));
    assert!(
        solver
            .evaluate_table_policies_horizon(&[], 5)
            .unwrap()
            .is_empty()
    );
}
