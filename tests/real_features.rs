//! Real-valued features of continuous observations (`basis::real`): radial basis functions,
//! polynomials and closures read a state's observation through `QState`. Checked against a
//! direct evaluation of φ(x, a) and brute force over the joint actions; every model-free
//! learner trains on a simulator whose state is a `Vec<f64>` and on one whose state is a
//! struct of the user's own, through the public API with no glue beyond the features.

mod common;

use coordinated_rl::Learner;
use coordinated_rl::basis::{Basis, QState, RbfGrid, RealFeatures, StateParts};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::zoo::{Reservoirs, ReservoirsParams};
use coordinated_rl::eval::{EvalConfig, evaluate_with_seed, stream_rng};
use coordinated_rl::learn::fit::{Independent, RoundsLspi, SampledLspi};
use coordinated_rl::learn::independent::independent_q_learning;
use coordinated_rl::learn::lspi::{LspiConfig, LspiSolver, lspi_collected};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{AgentId, Policy, Simulator, StateVar, StepStatus, UniformRandomPolicy};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction, SparseFeatures};
use coordinated_rl::rand::{Rng, RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
use coordinated_rl::{Error, Result};

fn a(i: usize) -> AgentId {
    AgentId::new(i)
}

/// Three agents (2, 3 and 2 actions), two discrete variables and a 3-entry observation: an
/// indicator, an RBF grid over two agents, a polynomial over one, a custom real family over
/// none (state-only) and a constant.
fn mixed() -> (LinearQFunction, RealFeatures, RealFeatures, RealFeatures) {
    let rbf = RealFeatures::rbf(RbfGrid {
        low: vec![0.0, -1.0],
        high: vec![1.0, 1.0],
        centres: vec![3, 2],
        width: 1.0,
        normalized: false,
    })
    .unwrap();
    let poly = RealFeatures::polynomial(2, vec![-2.0], vec![2.0]).unwrap();
    let custom = RealFeatures::custom(2, 2, |x, out| {
        out[0] = x[0] * x[1];
        out[1] = (x[0] - x[1]).sin();
    })
    .unwrap();
    let mut basis = Basis::with_real_inputs(vec![2, 3], 3, vec![2, 3, 2]).unwrap();
    basis
        .add_indicator("ind", a(0), vec![StateVar::new(0)], vec![a(0), a(1)])
        .unwrap()
        .add_real("rbf", a(1), vec![2, 0], vec![a(2), a(1)], rbf.clone())
        .unwrap()
        .add_real("poly", a(2), vec![1], vec![a(2)], poly.clone())
        .unwrap()
        .add_real("custom", a(0), vec![0, 1], vec![], custom.clone())
        .unwrap()
        .add_constant("c", a(0))
        .unwrap();
    let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let w: Vec<f64> = (0..q.num_features())
        .map(|_| rng.random::<f64>() * 2.0 - 1.0)
        .collect();
    q.set_weights(&w).unwrap();
    (q, rbf, poly, custom)
}

/// φ(x, a) written out by hand from the module docs' layout.
fn direct_features(
    q: &LinearQFunction,
    fam: (&RealFeatures, &RealFeatures, &RealFeatures),
    x: &StateParts,
    act: &[usize],
) -> Vec<f64> {
    let mut phi = vec![0.0; q.num_features()];
    // ind: (x0, a0, a1) row-major, 2 · 2 · 3.
    phi[(x.discrete[0] * 2 + act[0]) * 3 + act[1]] = 1.0;
    let mut off = 12;
    // rbf over inputs (2, 0), agents sorted (1, 2): action index a1 · 2 + a2, 6 functions.
    let mut g = vec![0.0; 6];
    fam.0.eval(&[x.real[2], x.real[0]], &mut g).unwrap();
    let e = act[1] * 2 + act[2];
    phi[off + e * 6..off + e * 6 + 6].copy_from_slice(&g);
    off += 6 * 6;
    let mut g = vec![0.0; 3];
    fam.1.eval(&[x.real[1]], &mut g).unwrap();
    phi[off + act[2] * 3..off + act[2] * 3 + 3].copy_from_slice(&g);
    off += 3 * 2;
    let mut g = vec![0.0; 2];
    fam.2.eval(&[x.real[0], x.real[1]], &mut g).unwrap();
    phi[off..off + 2].copy_from_slice(&g);
    off += 2;
    phi[off] = 1.0;
    assert_eq!(off + 1, q.num_features());
    phi
}

fn joint_actions() -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    for a0 in 0..2 {
        for a1 in 0..3 {
            for a2 in 0..2 {
                out.push(vec![a0, a1, a2]);
            }
        }
    }
    out
}

#[test]
fn real_blocks_match_a_direct_evaluation_and_brute_force() {
    let (q, rbf, poly, custom) = mixed();
    let mut ws = q.workspace();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
    let mut sparse = SparseFeatures::default();
    let w = q.weights().to_vec();
    for _ in 0..20 {
        let x = StateParts {
            discrete: vec![rng.random_range(0..2), rng.random_range(0..3)],
            real: (0..3).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect(),
        };
        let mut values = Vec::new();
        for act in joint_actions() {
            let phi = direct_features(&q, (&rbf, &poly, &custom), &x, &act);
            let want: f64 = phi.iter().zip(&w).map(|(p, w)| p * w).sum();
            let got = q.value(&x, &act).unwrap();
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
            q.features_into(&mut ws, &x, &act, &mut sparse).unwrap();
            let mut dense = vec![0.0; q.num_features()];
            for (&i, &v) in sparse.indices.iter().zip(&sparse.values) {
                dense[i] = v;
            }
            for (d, p) in dense.iter().zip(&phi) {
                assert!((d - p).abs() < 1e-15);
            }
            let vn = q.value_and_norm(&mut ws, &x, &act).unwrap();
            assert!((vn.value - want).abs() < 1e-12);
            let norm: f64 = phi.iter().map(|p| p * p).sum();
            assert!((vn.squared_norm - norm).abs() < 1e-12);
            values.push((want, phi));
        }
        // The max pass against the best joint action by enumeration.
        let best = values.iter().map(|v| v.0).fold(f64::NEG_INFINITY, f64::max);
        let g = q.greedy(&mut ws, &x).unwrap();
        assert!((g - best).abs() < 1e-12, "{g} vs {best}");
        let at = joint_actions()
            .iter()
            .position(|j| j.as_slice() == ws.action())
            .unwrap();
        assert!((values[at].0 - best).abs() < 1e-12);
        // ln Z and E_π[φ] against the softmax by enumeration.
        let beta = 1.3;
        let z: f64 = values.iter().map(|v| (beta * (v.0 - best)).exp()).sum();
        let ln_z = beta * best + z.ln();
        assert!((q.ln_partition(&mut ws, &x, beta).unwrap() - ln_z).abs() < 1e-10);
        let mut expected = vec![0.0; q.num_features()];
        let lz = q
            .expected_features(&mut ws, &x, beta, &mut expected)
            .unwrap();
        assert!((lz - ln_z).abs() < 1e-10);
        for (i, e) in expected.iter().enumerate() {
            let want: f64 = values
                .iter()
                .map(|v| (beta * (v.0 - best)).exp() / z * v.1[i])
                .sum();
            assert!((e - want).abs() < 1e-10, "feature {i}: {e} vs {want}");
        }
    }
}

#[test]
fn gradient_steps_move_the_real_features() {
    let (mut q, rbf, poly, custom) = mixed();
    let mut ws = q.workspace();
    let x = StateParts {
        discrete: vec![1, 2],
        real: vec![0.3, -0.4, 0.9],
    };
    let act = [1, 2, 0];
    let phi = direct_features(&q, (&rbf, &poly, &custom), &x, &act);
    let before = q.weights().to_vec();
    q.add_features(&mut ws, &x, &act, 0.5).unwrap();
    for ((b, a), p) in before.iter().zip(q.weights()).zip(&phi) {
        assert!((a - b - 0.5 * p).abs() < 1e-15);
    }
    // A normalised LMS step lands on the target when ‖φ‖² ≥ 1 and the step is 1.
    let target = 2.5;
    q.lms_step(&mut ws, &x, &act, target, 1.0).unwrap();
    let norm: f64 = phi.iter().map(|p| p * p).sum();
    assert!(norm >= 1.0);
    assert!((q.value(&x, &act).unwrap() - target).abs() < 1e-9);
}

#[test]
fn states_that_do_not_fit_are_typed_errors() {
    let (q, ..) = mixed();
    let mut ws = q.workspace();
    let short = StateParts {
        discrete: vec![0, 0],
        real: vec![0.0; 2],
    };
    assert!(matches!(
        q.greedy(&mut ws, &short),
        Err(Error::ShapeMismatch { .. })
    ));
    let nan = StateParts {
        discrete: vec![0, 0],
        real: vec![0.0, f64::NAN, 0.0],
    };
    match q.greedy(&mut ws, &nan) {
        Err(Error::InvalidInput { reason, .. }) => assert!(reason.contains("entry 1"), "{reason}"),
        other => panic!("{other:?}"),
    }
    let bad_value = StateParts {
        discrete: vec![2, 0],
        real: vec![0.0; 3],
    };
    assert!(matches!(
        q.value(&bad_value, &[0, 0, 0]),
        Err(Error::InvalidAssignment { .. })
    ));
    // Blocks that do not fit the basis.
    let poly = RealFeatures::polynomial(1, vec![0.0], vec![1.0]).unwrap();
    let mut basis = Basis::with_real_inputs(vec![], 2, vec![2]).unwrap();
    for (inputs, why) in [(vec![2], "does not exist"), (vec![0, 1], "reads 1 inputs")] {
        match basis.add_real("p", a(0), inputs, vec![a(0)], poly.clone()) {
            Err(Error::InvalidBlock { block, reason }) => {
                assert_eq!(block, "p");
                assert!(reason.contains(why), "{reason}");
            }
            other => panic!("{other:?}"),
        }
    }
    let two = RealFeatures::polynomial(1, vec![0.0; 2], vec![1.0; 2]).unwrap();
    assert!(matches!(
        basis.add_real("dup", a(0), vec![1, 1], vec![a(0)], two),
        Err(Error::InvalidBlock { .. })
    ));
}

/// A user's simulator with continuous states: `Reservoirs` itself (state `Vec<f64>`), with
/// radial basis functions of each level over its own pump and of each pair of neighbours'
/// levels over both pumps, and a constant.
fn rbf_basis(n: usize) -> Basis {
    rbf_basis_w(n, 0.5, true)
}

fn rbf_basis_w(n: usize, width: f64, normalized: bool) -> Basis {
    let single = RealFeatures::rbf(RbfGrid {
        low: vec![0.0],
        high: vec![1.0],
        centres: vec![8],
        width,
        normalized,
    })
    .unwrap();
    let pair = RealFeatures::rbf(RbfGrid {
        low: vec![0.0; 2],
        high: vec![1.0; 2],
        centres: vec![4, 4],
        width,
        normalized,
    })
    .unwrap();
    let mut basis = Basis::with_real_inputs(vec![], n, vec![2; n]).unwrap();
    basis.add_constant("constant", a(0)).unwrap();
    for i in 0..n {
        basis
            .add_real(
                format!("level[{i}]"),
                a(i),
                vec![i],
                vec![a(i)],
                single.clone(),
            )
            .unwrap();
        if i + 1 < n {
            basis
                .add_real(
                    format!("pair[{i}]"),
                    a(i),
                    vec![i, i + 1],
                    vec![a(i), a(i + 1)],
                    pair.clone(),
                )
                .unwrap();
        }
    }
    basis
}

fn value<S, E, P>(env: &E, policy: &P) -> f64
where
    E: Simulator<State = S> + Sync,
    P: Policy<S> + Sync,
{
    evaluate_with_seed(env, policy, &EvalConfig::default(), 7)
        .unwrap()
        .mean
}

/// The greedy values of coordinated Q-learning, policy gradient from scratch and LSPI (the
/// spec's 40·n random episodes of 15 steps) with their defaults on `basis`, each from zero
/// weights, training seeds `seed`, `seed + 1`, `seed + 2`; and LSPI's iterations.
fn three_learners<E>(env: &E, basis: &Basis, seed: u64) -> ([f64; 3], usize)
where
    E: Simulator + Sync,
    E::State: QState,
{
    let fresh = || LinearQFunction::new(basis.clone(), &PlanOptions::default()).unwrap();
    let mut q = fresh();
    coordinated_q_learning(
        env,
        &mut q,
        &QLearningConfig::default(),
        &mut stream_rng(seed, 0),
    )
    .unwrap();
    let mut qp = fresh();
    let pg = PolicyGradientConfig::default();
    policy_gradient(env, &mut qp, &pg, &mut stream_rng(seed + 1, 0)).unwrap();
    let mut ql = fresh();
    let random = UniformRandomPolicy::new(env.action_counts().to_vec()).unwrap();
    let n = env.num_agents();
    let lspi = LspiConfig::default();
    let run = lspi_collected(
        env,
        &random,
        40 * n,
        15,
        &mut ql,
        &lspi,
        &mut stream_rng(seed + 2, 0),
    )
    .unwrap();
    let values = [&q, &qp, &ql].map(|q| value(env, &GreedyPolicy::new(q)));
    (values, run.report.iterations.len())
}

#[test]
fn every_learner_trains_on_vector_states_with_rbf_features() {
    let n = 4;
    let env = Reservoirs::new(n, ReservoirsParams::default()).unwrap();
    let basis = rbf_basis(n);
    let random = UniformRandomPolicy::new(vec![2; n]).unwrap();
    let v_random = value(&env, &random);
    let v_rule = value(&env, &Reservoirs::pump_below(0.35));
    let share = |v: f64| (v - v_random) / (v_rule - v_random);
    let ([v_q, v_pg, v_lspi], iterations) = three_learners(&env, &basis, 1);
    let mut qi =
        LinearQFunction::new(basis.own_actions().unwrap(), &PlanOptions::default()).unwrap();
    let config = QLearningConfig::default();
    independent_q_learning(&env, &mut qi, &config, &mut stream_rng(1, 0)).unwrap();
    let v_i = value(&env, &GreedyPolicy::new(&qi));
    println!(
        "reservoirs n = {n}, RBF: random {v_random:.3}, rule {v_rule:.3}, Q-learning {v_q:.3} \
         ({:.2}), independent {v_i:.3} ({:.2}), PG {v_pg:.3} ({:.2}), LSPI {v_lspi:.3} ({:.2}, \
         {} iterations)",
        share(v_q),
        share(v_i),
        share(v_pg),
        share(v_lspi),
        iterations
    );
    assert!(share(v_q) > 0.9, "Q-learning {v_q}");
    assert!(v_q > v_i, "coordinated {v_q} vs independent {v_i}");
    assert!(share(v_pg) > 0.8, "policy gradient {v_pg}");
    assert!(share(v_lspi) > 0.5, "LSPI {v_lspi}");
}

/// A state of the user's own with both parts: which of two regimes the line is in (discrete,
/// read by an indicator) and the levels (read by RBF blocks).
#[derive(Clone, Debug)]
struct Regime {
    regime: Vec<usize>,
    levels: Vec<f64>,
}

impl QState for Regime {
    fn discrete(&self) -> &[usize] {
        &self.regime
    }
    fn real(&self) -> &[f64] {
        &self.levels
    }
}

/// Reservoirs whose demand doubles in a "dry" regime that switches with probability 0.1 per
/// step: the regime is a discrete state variable, the levels continuous.
struct Seasons(Reservoirs);

impl Simulator for Seasons {
    type State = Regime;
    fn num_agents(&self) -> usize {
        self.0.num_agents()
    }
    fn action_counts(&self) -> &[usize] {
        self.0.action_counts()
    }
    fn discount(&self) -> f64 {
        self.0.discount()
    }
    fn reset(&self, rng: &mut dyn Rng) -> Regime {
        Regime {
            regime: vec![0],
            levels: self.0.reset(rng),
        }
    }
    fn step_into(
        &self,
        state: &Regime,
        joint_action: &[usize],
        next: &mut Regime,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> Result<StepStatus> {
        let status =
            self.0
                .step_into(&state.levels, joint_action, &mut next.levels, rewards, rng)?;
        if state.regime[0] == 1 {
            // A dry step: a second draw of the same demand range.
            for (x, r) in next.levels.iter_mut().zip(rewards.iter_mut()) {
                let extra = 0.02 + 0.12 * rng.random::<f64>();
                let was_short = *x < 0.2;
                *x = (*x - extra).max(0.0);
                if *x < 0.2 && !was_short {
                    *r -= 1.0;
                }
            }
        }
        let switch = rng.random::<f64>() < 0.1;
        next.regime.clear();
        next.regime.push(state.regime[0] ^ usize::from(switch));
        Ok(status)
    }
}

#[test]
fn a_user_state_with_both_parts_trains() {
    let n = 3;
    let env = Seasons(Reservoirs::new(n, ReservoirsParams::default()).unwrap());
    // The RBF basis over the levels, plus the regime over every pump.
    let rbf = rbf_basis(n);
    let mut basis = Basis::with_real_inputs(vec![2], n, vec![2; n]).unwrap();
    for b in rbf.blocks() {
        if let coordinated_rl::basis::BlockKind::Real { inputs, features } = b.kind() {
            basis
                .add_real(
                    b.name(),
                    b.owner(),
                    inputs.clone(),
                    b.agent_scope().to_vec(),
                    features.clone(),
                )
                .unwrap();
        }
    }
    basis.add_constant("constant", a(0)).unwrap();
    for i in 0..n {
        basis
            .add_indicator(
                format!("regime[{i}]"),
                a(i),
                vec![StateVar::new(0)],
                vec![a(i)],
            )
            .unwrap();
    }
    let random = UniformRandomPolicy::new(vec![2; n]).unwrap();
    let v_random = value(&env, &random);
    let ([v_q, v_pg, v_lspi], _) = three_learners(&env, &basis, 4);
    println!(
        "seasons n = {n}: random {v_random:.3}, Q-learning {v_q:.3}, PG {v_pg:.3}, LSPI {v_lspi:.3}"
    );
    // Measured: random −9.00, Q-learning −2.89, policy gradient −2.59, LSPI −7.39 (LSPI from
    // random samples is weak here, as on the plain reservoirs: see the README). The floor asks
    // each learner to gain at least half a unit per agent on random.
    for (name, v) in [("Q-learning", v_q), ("PG", v_pg), ("LSPI", v_lspi)] {
        assert!(
            v > v_random + 0.5 * (0.0 - v_random).abs().min(1.0),
            "{name} {v} vs {v_random}"
        );
    }
}

#[test]
fn lspi_storages_on_real_features() {
    // The matrix-free solver stores tabulated blocks only: a real block is refused when it is
    // asked for, and the automatic choice is the dense solver.
    let n = 3;
    let env = Reservoirs::new(n, ReservoirsParams::default()).unwrap();
    let random = UniformRandomPolicy::new(vec![2; n]).unwrap();
    let mut q = LinearQFunction::new(rbf_basis(n), &PlanOptions::default()).unwrap();
    let krylov = LspiConfig::default().with_solver(LspiSolver::Krylov);
    assert!(matches!(
        lspi_collected(
            &env,
            &random,
            10,
            15,
            &mut q,
            &krylov,
            &mut stream_rng(0, 0)
        ),
        Err(Error::InvalidConfig { .. })
    ));
    let run = lspi_collected(
        &env,
        &random,
        10,
        15,
        &mut q,
        &LspiConfig::default(),
        &mut stream_rng(0, 0),
    )
    .unwrap();
    assert_eq!(
        run.report.solver,
        coordinated_rl::learn::lspi::LspiMethod::Dense
    );
}

#[test]
fn normalised_narrow_rbfs_keep_q_learning_stable() {
    // Measured with the unnormalised Gaussians of width 0.3 (n = 4, seeds 0–4): coordinated
    // Q-learning diverged on seeds 1, 2 and 4 (|Q| above 1000 × the reward scale around
    // episode 160–180). Normalised (a partition of unity), the same runs reach −0.39…−0.41
    // per agent against −0.45 for independent learners.
    let n = 4;
    let env = Reservoirs::new(n, ReservoirsParams::default()).unwrap();
    let basis = rbf_basis_w(n, 0.3, true);
    let v_rule = value(&env, &Reservoirs::pump_below(0.35));
    for seed in [1, 2, 4] {
        let mut q = LinearQFunction::new(basis.clone(), &PlanOptions::default()).unwrap();
        coordinated_q_learning(
            &env,
            &mut q,
            &QLearningConfig::default(),
            &mut stream_rng(seed, 0),
        )
        .unwrap();
        let v = value(&env, &GreedyPolicy::new(&q));
        assert!(v > v_rule, "seed {seed}: {v} vs the rule's {v_rule}");
    }
}

#[test]
fn weight_files_name_the_real_features() {
    let (q, ..) = mixed();
    let json = q.to_json().unwrap();
    // Closures cannot be rebuilt from a file; the same structure loads its weights.
    assert!(matches!(
        LinearQFunction::from_json(&json, &PlanOptions::default()),
        Err(Error::Format { .. })
    ));
    let (mut same, ..) = mixed();
    same.set_weights(&vec![0.0; same.num_features()]).unwrap();
    same.load_weights_json(&json).unwrap();
    assert_eq!(same.weights(), q.weights());
    // The same sizes over other observation entries, another family of as many functions, or
    // another observation length: refused.
    let one = |inputs: Vec<usize>, family: RealFeatures, real_inputs: usize| {
        let mut b = Basis::with_real_inputs(vec![], real_inputs, vec![2]).unwrap();
        b.add_real("g", a(0), inputs, vec![a(0)], family).unwrap();
        LinearQFunction::new(b, &PlanOptions::default()).unwrap()
    };
    let rbf = RealFeatures::rbf(RbfGrid {
        centres: vec![3],
        ..RbfGrid::default()
    })
    .unwrap();
    let poly = RealFeatures::polynomial(2, vec![0.0], vec![1.0]).unwrap();
    let saved = one(vec![0], rbf.clone(), 2).to_json().unwrap();
    for mut other in [
        one(vec![1], rbf.clone(), 2),
        one(vec![0], poly, 2),
        one(vec![0], rbf.clone(), 3),
    ] {
        assert!(matches!(
            other.load_weights_json(&saved),
            Err(Error::Format { .. })
        ));
    }
    one(vec![0], rbf, 2).load_weights_json(&saved).unwrap();
    // A basis that declares an observation but has no real block round-trips whole.
    let mut b = Basis::with_real_inputs(vec![2], 3, vec![2]).unwrap();
    b.add_indicator("x", a(0), vec![StateVar::new(0)], vec![a(0)])
        .unwrap();
    let q = LinearQFunction::new(b, &PlanOptions::default()).unwrap();
    let json = q.to_json().unwrap();
    let mut back = LinearQFunction::from_json(&json, &PlanOptions::default()).unwrap();
    assert_eq!(back.basis().real_inputs(), 3);
    back.load_weights_json(&json).unwrap();
}

/// Real blocks of the crate's families (RBF grids, polynomials) are rebuilt from the
/// parameters the file records: the same values and greedy actions, bit for bit; a file whose
/// family disagrees with its recorded size is refused.
#[test]
fn weight_files_rebuild_rbf_and_polynomial_blocks() {
    // The mixed basis without its custom block.
    let (_, rbf, poly, _) = mixed();
    let mut basis = Basis::with_real_inputs(vec![2, 3], 3, vec![2, 3, 2]).unwrap();
    basis
        .add_indicator("ind", a(0), vec![StateVar::new(0)], vec![a(0), a(1)])
        .unwrap()
        .add_real("rbf", a(1), vec![2, 0], vec![a(2), a(1)], rbf)
        .unwrap()
        .add_real("poly", a(2), vec![1], vec![a(2)], poly)
        .unwrap()
        .add_constant("c", a(0))
        .unwrap();
    let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
    let w: Vec<f64> = (0..q.num_features())
        .map(|_| rng.random::<f64>() * 2.0 - 1.0)
        .collect();
    q.set_weights(&w).unwrap();
    let json = q.to_json().unwrap();
    let back = LinearQFunction::from_json(&json, &PlanOptions::default()).unwrap();
    assert_eq!(back.weights(), q.weights());
    assert_eq!(back.to_json().unwrap(), json);
    let (mut ws, mut ws2) = (q.workspace(), back.workspace());
    for _ in 0..20 {
        let x = StateParts {
            discrete: vec![rng.random_range(0..2), rng.random_range(0..3)],
            real: (0..3).map(|_| rng.random::<f64>() * 3.0 - 1.5).collect(),
        };
        let a = vec![
            rng.random_range(0..2),
            rng.random_range(0..3),
            rng.random_range(0..2),
        ];
        assert_eq!(
            q.value(&x, &a).unwrap().to_bits(),
            back.value(&x, &a).unwrap().to_bits()
        );
        let v = q.greedy(&mut ws, &x).unwrap();
        assert_eq!(v.to_bits(), back.greedy(&mut ws2, &x).unwrap().to_bits());
        assert_eq!(ws.action(), ws2.action());
    }
    // A file written before blocks recorded their parameters (no `spec`): its weights load
    // into the same structure, and from_json refuses it as before.
    let mut old: serde_json::Value = serde_json::from_str(&json).unwrap();
    for b in old["blocks"].as_array_mut().unwrap() {
        b.as_object_mut().unwrap().remove("spec");
    }
    let old = old.to_string();
    assert!(!old.contains("\"spec\""));
    let mut same = LinearQFunction::new(q.basis().clone(), &PlanOptions::default()).unwrap();
    same.load_weights_json(&old).unwrap();
    assert_eq!(same.weights(), q.weights());
    assert!(matches!(
        LinearQFunction::from_json(&old, &PlanOptions::default()),
        Err(Error::Format { .. })
    ));
    // Parameters that disagree with the recorded family name, weights that do not add up to
    // the recorded sizes: refused before anything is built.
    let renamed = json.replacen("\"width\":1.0", "\"width\":2.0", 1);
    assert_ne!(
        renamed, json,
        "the test's edit must hit the rbf grid's width"
    );
    assert!(matches!(
        LinearQFunction::from_json(&renamed, &PlanOptions::default()),
        Err(Error::Format { .. })
    ));
    let mut short: serde_json::Value = serde_json::from_str(&json).unwrap();
    short["weights"].as_array_mut().unwrap().pop();
    assert!(matches!(
        LinearQFunction::from_json(&short.to_string(), &PlanOptions::default()),
        Err(Error::Format { .. })
    ));
    // A recorded size that the family does not give.
    let tampered = json.replacen("\"degree\":2", "\"degree\":3", 1);
    assert_ne!(
        tampered, json,
        "the test's edit must hit the polynomial's degree"
    );
    assert!(matches!(
        LinearQFunction::from_json(&tampered, &PlanOptions::default()),
        Err(Error::Format { .. })
    ));
}

/// `learner.fit` and the learner's own function from the same seed: the same weights.
fn fit_matches<L, F>(learner: &L, basis: &Basis, direct: F)
where
    L: Learner<Reservoirs>,
    F: FnOnce(&Reservoirs, &mut LinearQFunction, &mut Xoshiro256PlusPlus),
{
    let env = Reservoirs::new(3, ReservoirsParams::default()).unwrap();
    let mut a = LinearQFunction::new(basis.clone(), &PlanOptions::default()).unwrap();
    let mut b = a.clone();
    learner.fit(&env, &mut a, &mut stream_rng(8, 0)).unwrap();
    direct(&env, &mut b, &mut stream_rng(8, 0));
    assert_eq!(a.weights(), b.weights());
    assert!(a.weights().iter().any(|&w| w != 0.0));
}

#[test]
fn one_call_shape_trains_every_model_free_learner() {
    let basis = rbf_basis(3);
    let own = basis.own_actions().unwrap();
    let ql = QLearningConfig::default();
    fit_matches(&ql, &basis, |e, q, r| {
        coordinated_q_learning(e, q, &ql, r).unwrap();
    });
    fit_matches(&Independent(ql.clone()), &own, |e, q, r| {
        independent_q_learning(e, q, &ql, r).unwrap();
    });
    let pg = PolicyGradientConfig::default();
    fit_matches(&pg, &basis, |e, q, r| {
        policy_gradient(e, q, &pg, r).unwrap();
    });
    fit_matches(&SampledLspi::default(), &basis, |e, q, r| {
        let random = UniformRandomPolicy::new(vec![2; 3]).unwrap();
        lspi_collected(e, &random, 120, 15, q, &LspiConfig::default(), r).unwrap();
    });
    // Rounds of ε-greedy collection on a continuous simulator.
    fit_matches(&RoundsLspi::default(), &basis, |e, q, r| {
        let rounds = coordinated_rl::learn::lspi::LspiRounds::default();
        coordinated_rl::learn::lspi::lspi_rounds(e, 120, 15, &rounds, q, &LspiConfig::default(), r)
            .unwrap();
    });
    // Held as trait objects of one report type.
    let learners: Vec<Box<dyn Learner<Reservoirs, Report = _>>> =
        vec![Box::new(ql.clone()), Box::new(Independent(ql))];
    let env = Reservoirs::new(3, ReservoirsParams::default()).unwrap();
    for (l, b) in learners.iter().zip([&basis, &own]) {
        let mut q = LinearQFunction::new(b.clone(), &PlanOptions::default()).unwrap();
        let report = l.fit(&env, &mut q, &mut stream_rng(9, 0)).unwrap();
        assert!(report.steps > 0);
    }
}

#[test]
fn tiles_and_radial_basis_functions_mix_on_a_tiled_simulator() {
    // The tiled reservoirs' states carry their levels too: one basis of the tile blocks and
    // an RBF block per level, each over its own pump.
    let n = 3;
    let line = Reservoirs::new(n, ReservoirsParams::default()).unwrap();
    let env = line.clone().tiled().unwrap();
    let tiles = line.basis(env.coding()).unwrap();
    let mut basis = Basis::with_real_inputs(env.coding().cards().to_vec(), n, vec![2; n]).unwrap();
    for b in tiles.blocks() {
        if matches!(b.kind(), coordinated_rl::basis::BlockKind::Indicator) {
            let (vars, agents) = (b.state_scope().to_vec(), b.agent_scope().to_vec());
            basis
                .add_indicator(b.name(), b.owner(), vars, agents)
                .unwrap();
        } else {
            // The constant, a tables block.
            basis.add_constant(b.name(), b.owner()).unwrap();
        }
    }
    let rbf = RealFeatures::rbf(RbfGrid::default()).unwrap();
    for i in 0..n {
        basis
            .add_real(format!("rbf[{i}]"), a(i), vec![i], vec![a(i)], rbf.clone())
            .unwrap();
    }
    let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    coordinated_q_learning(
        &env,
        &mut q,
        &QLearningConfig::default(),
        &mut stream_rng(1, 0),
    )
    .unwrap();
    let learned = value(&env, &GreedyPolicy::new(&q));
    let rule = value(&env, &Reservoirs::pump_below(0.35));
    println!("tiles + RBF, n = {n}: {learned:.3} vs the threshold rule's {rule:.3}");
    assert!(learned > rule, "{learned} vs {rule}");
}
