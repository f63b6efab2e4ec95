//! Every learner, the exact solver, the LP and DR/DVF on a factored MDP this test builds
//! itself (not SysAdmin), using only the public API and no glue beyond the model: generic
//! bases, generic local view, initial distribution, exact evaluation of the learned policies.
//!
//! The model ("pumps"): a chain of 3 tanks, tank i with level w_i ∈ {dry, low, full}, its agent
//! idles or pumps. Pumping raises the level w.p. 0.8 and costs 0.3; idling lets it drop w.p.
//! 0.3, or 0.6 when the upstream tank is dry. Agent i earns 1 while its tank is not dry. Every
//! level starts uniform and independent.
//!
//! `cargo test --release --test custom_model -- --nocapture` prints the measured values.

mod common;

use common::ModelReference;
use common::models::pumps;
use coordinated_rl::basis::{BasisKind, IndicatorCoding, local_basis, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::eval::{collect_protocol_samples, stream_rng};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::lspi::{LspiConfig, LspiMethod, LspiSolver, lspi};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{FactoredLocalView, FactoredMdp, UniformRandomPolicy};
use coordinated_rl::planning::{FactoredLp, LpConfig, local_state_basis, lp_q_function};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};

const GAMMA: f64 = common::models::PUMPS_GAMMA;

/// The model's exact reference, with two sanity checks: the optimal table policy runs as a
/// `Policy` and has the optimal value, and good control matters.
fn reference(mdp: &FactoredMdp) -> ModelReference {
    let r = ModelReference::new(mdp);
    let sol = r.solver.solve().unwrap();
    let table = r.solver.table_policy(&sol.policy).unwrap();
    assert!((r.value(&table) - r.optimal).abs() < 1e-6);
    println!("optimal {:.4}, uniform random {:.4}", r.optimal, r.random);
    assert!(
        r.optimal > r.random + 0.5,
        "the model must make good control matter"
    );
    r
}

#[test]
fn model_based_and_batch_learners_reach_near_optimal_values() {
    let mdp = pumps(3);
    let r = reference(&mdp);

    // LSPI from the protocol's samples of the model's own simulator, on the generic basis.
    for kind in [BasisKind::Single, BasisKind::Pair] {
        let mut q = LinearQFunction::new(local_basis(&mdp, kind).unwrap(), &PlanOptions::default())
            .unwrap();
        let mut closed = Vec::new();
        for set in 0..3 {
            let corpus = collect_protocol_samples(&mdp, &mut stream_rng(7, set)).unwrap();
            q.set_weights(&vec![0.0; q.num_features()]).unwrap();
            let cfg = LspiConfig::default().with_discount(GAMMA);
            lspi(&mut q, &corpus, &cfg).unwrap();
            let v = r.value(&GreedyPolicy::new(&q));
            closed.push(r.share(v));
        }
        println!("LSPI {kind:?}: gap closed {closed:.3?}");
        // The single basis cannot represent the upstream coupling; the pair basis can.
        let mean = closed.iter().sum::<f64>() / closed.len() as f64;
        let floor = if kind == BasisKind::Pair { 0.9 } else { 0.7 };
        assert!(mean > floor, "LSPI {kind:?}: {closed:?}");
    }

    // The factored LP on the generic state basis.
    let basis = local_state_basis(&mdp, BasisKind::Pair).unwrap();
    let lp = FactoredLp::new(&mdp, &basis, &LpConfig::default()).unwrap();
    let sol = lp.solve().unwrap();
    let q = lp_q_function(&mdp, &basis, &sol.weights, &PlanOptions::default()).unwrap();
    let v = r.value(&GreedyPolicy::new(q));
    println!("LP pair: {v:.4} (gap closed {:.3})", r.share(v));
    assert!(r.share(v) > 0.9);
}

/// The matrix-free Krylov solver (feature tape, slots of merged scopes, greedy pass on the
/// projected tables) against the dense one on this model: with exact solves the same greedy
/// changes and weights within 1e-6 relative, iteration by iteration; with the default inexact
/// early solves, the same final greedy policy on every state of the corpus, and a last solve
/// at the full tolerance.
#[test]
fn the_krylov_solver_matches_the_dense_one() {
    let mdp = pumps(6);
    let q0 = LinearQFunction::new(
        local_basis(&mdp, BasisKind::Pair).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    let corpus = collect_protocol_samples(&mdp, &mut stream_rng(11, 0)).unwrap();
    let base = LspiConfig::default().with_discount(GAMMA);
    let run = |cfg: &LspiConfig| {
        let mut q = q0.clone();
        let rep = lspi(&mut q, &corpus, cfg).unwrap();
        (q, rep)
    };
    let (qd, rd) = run(&base.clone().with_solver(LspiSolver::Dense));
    let (qk, rk) = run(&base
        .clone()
        .with_solver(LspiSolver::Krylov)
        .with_krylov_tolerance(1e-10)
        .with_krylov_forcing(0.0));
    assert_eq!(
        (rd.solver, rk.solver),
        (LspiMethod::Dense, LspiMethod::Krylov)
    );
    assert_eq!(rd.num_iterations(), rk.num_iterations());
    assert_eq!(rd.stop, rk.stop);
    for (a, b) in rk.iterations.iter().zip(&rd.iterations) {
        assert_eq!(a.greedy_changes, b.greedy_changes);
        let d: f64 = a
            .weights
            .iter()
            .zip(&b.weights)
            .map(|(x, y)| (x - y).powi(2))
            .sum();
        let n: f64 = b.weights.iter().map(|y| y * y).sum();
        assert!(
            (d / n).sqrt() <= 1e-6,
            "weights differ by {:e}",
            (d / n).sqrt()
        );
    }
    let greedy = |q: &LinearQFunction| {
        let mut ws = q.workspace();
        corpus
            .samples()
            .iter()
            .map(|s| {
                q.greedy(&mut ws, &s.next_state).unwrap();
                ws.action().to_vec()
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(greedy(&qd), greedy(&qk));
    // Default: inexact early solves.
    let (qf, rf) = run(&base.clone().with_solver(LspiSolver::Krylov));
    let last = rf.iterations.last().unwrap();
    assert!(last.solve_tolerance == base.krylov_tolerance && last.residual <= last.solve_tolerance);
    assert_eq!(greedy(&qd), greedy(&qf));
    println!(
        "pumps 6: dense {} iterations; Krylov exact {} products, default {} products in {} iterations",
        rd.num_iterations(),
        rk.iterations
            .iter()
            .map(|i| i.solver_iterations)
            .sum::<usize>(),
        rf.iterations
            .iter()
            .map(|i| i.solver_iterations)
            .sum::<usize>(),
        rf.num_iterations()
    );
}

#[test]
fn online_learners_improve_on_random() {
    let mdp = pumps(3);
    let n = mdp.num_agents();
    let r = reference(&mdp);

    let basis = local_basis(&mdp, BasisKind::Single).unwrap();
    let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let cfg = PolicyGradientConfig::default().with_discount(GAMMA);
    policy_gradient(&mdp, &mut q, &cfg, &mut stream_rng(3, 1)).unwrap();
    let vp = r.value(&GreedyPolicy::new(&q));
    println!(
        "policy gradient (greedy): {vp:.4} (gap closed {:.3})",
        r.share(vp)
    );
    assert!(r.share(vp) > 0.5, "policy gradient {vp}");

    let view = FactoredLocalView::new(&mdp).unwrap();
    for scheme in [DistributedScheme::Reward, DistributedScheme::ValueFunction] {
        let cfg = DistributedConfig::default().with_discount(GAMMA);
        let rep = train_distributed(&mdp, &view, scheme, &cfg, &mut stream_rng(3, 2)).unwrap();
        let v = r.value(&rep.policy);
        println!("{}: {v:.4} (gap closed {:.3})", scheme.name(), r.share(v));
        assert!(r.share(v) > 0.5, "{} {v}", scheme.name());
    }

    // The uniform policy's exact value is the reference's `random`.
    let uniform = UniformRandomPolicy::new(vec![2; n]).unwrap();
    let k = 1 << n;
    let pol = r
        .solver
        .evaluate_stochastic_policy(|_, p| p.fill(1.0 / k as f64))
        .unwrap();
    assert!((r.solver.initial_value(&pol.values).unwrap() / n as f64 - r.random).abs() < 1e-12);
    let _ = uniform;
}

/// Coordinated Q-learning with the library's defaults and the one-hot local basis. (With the
/// former SysAdmin-tuned defaults and the independent basis it did worse than random here:
/// 6.48 against 6.84 random and 8.58 optimal.)
#[test]
fn coordinated_q_learning_improves_on_random() {
    let mdp = pumps(3);
    let r = reference(&mdp);
    let basis = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
    let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let cfg = QLearningConfig::default().with_discount(GAMMA);
    coordinated_q_learning(&mdp, &mut q, &cfg, &mut stream_rng(3, 0)).unwrap();
    let vq = r.value(&GreedyPolicy::new(&q));
    println!(
        "coordinated Q-learning: {vq:.4} (gap closed {:.3})",
        r.share(vq)
    );
    assert!(r.share(vq) > 0.9, "Q-learning {vq}");
}

#[test]
fn the_discount_is_checked_against_the_model() {
    let mdp = pumps(2);
    let fresh = || {
        LinearQFunction::new(
            local_basis(&mdp, BasisKind::Single).unwrap(),
            &PlanOptions::default(),
        )
        .unwrap()
    };
    // A set discount other than the model's (0.9) is refused, by every learner.
    let wrong = QLearningConfig::default()
        .with_discount(0.95)
        .with_episodes_per_agent(2);
    assert!(matches!(
        coordinated_q_learning(&mdp, &mut fresh(), &wrong, &mut stream_rng(0, 0)),
        Err(coordinated_rl::Error::DiscountMismatch { .. })
    ));
    let wrong_pg = PolicyGradientConfig::default().with_discount(0.95);
    assert!(matches!(
        policy_gradient(&mdp, &mut fresh(), &wrong_pg, &mut stream_rng(0, 0)),
        Err(coordinated_rl::Error::DiscountMismatch { .. })
    ));
    // The defaults take the model's discount: the same run as with it set, bit for bit.
    let short = QLearningConfig::default().with_episodes_per_agent(2);
    let set = short.clone().with_discount(GAMMA);
    let (mut a, mut b) = (fresh(), fresh());
    coordinated_q_learning(&mdp, &mut a, &short, &mut stream_rng(4, 0)).unwrap();
    coordinated_q_learning(&mdp, &mut b, &set, &mut stream_rng(4, 0)).unwrap();
    assert_eq!(a.weights(), b.weights());
    // LSPI takes the corpus's recorded discount, and needs one set when it records none.
    let corpus = collect_protocol_samples(&mdp, &mut stream_rng(5, 0)).unwrap();
    assert_eq!(corpus.discount(), Some(GAMMA));
    let (mut a, mut b) = (fresh(), fresh());
    lspi(&mut a, &corpus, &LspiConfig::default()).unwrap();
    let set = LspiConfig::default().with_discount(GAMMA);
    lspi(&mut b, &corpus, &set).unwrap();
    assert_eq!(a.weights(), b.weights());
    let mut bare = corpus.clone();
    bare.set_discount(None);
    let e = lspi(&mut fresh(), &bare, &LspiConfig::default()).unwrap_err();
    assert!(e.to_string().contains("LspiConfig.discount"), "{e}");
    lspi(&mut fresh(), &bare, &set).unwrap();
}
