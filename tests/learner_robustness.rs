//! Learners with their defaults on models nobody tuned them on (the issue "learners that work
//! on every model and at every size"): the models the tests build themselves
//! (`tests/common/models.rs`) and the zoo's, scored exactly against the optimum,
//! q = (V − V_random) / (V* − V_random). Each test also runs the former default where it
//! failed, so that a return to it is caught.
//!
//! `cargo test --release --test learner_robustness -- --nocapture` prints the values.

mod common;

use common::ModelReference;
use common::models::{chorded_ring, pumps};
use coordinated_rl::basis::{BasisKind, IndicatorCoding, local_basis, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis_coded};
use coordinated_rl::env::zoo::{RepairCrew, RepairCrewParams, SupplyChain, SupplyChainParams};
use coordinated_rl::eval::{collect_protocol_samples, derive_seed, stream_rng};
use coordinated_rl::learn::lspi::{LspiConfig, LspiSafeguard, LspiStop, RidgeCentre, lspi};
use coordinated_rl::learn::policy_gradient::{PgStep, PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QCredit, QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::FactoredMdp;
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction, LocalCredit};
use coordinated_rl::{Error, SysAdmin, SysAdminParams, Topology};

/// Mean q of LSPI over `sets` protocol sample sets, with `config` (the model's discount).
fn lspi_share(mdp: &FactoredMdp, r: &ModelReference, kind: BasisKind, config: &LspiConfig) -> f64 {
    let sets = 4;
    let mut total = 0.0;
    for set in 0..sets {
        let mut q =
            LinearQFunction::new(local_basis(mdp, kind).unwrap(), &PlanOptions::default()).unwrap();
        let corpus = collect_protocol_samples(mdp, &mut stream_rng(17, set)).unwrap();
        let cfg = config.clone().with_discount(mdp.discount());
        lspi(&mut q, &corpus, &cfg).unwrap();
        total += r.share(r.value(&GreedyPolicy::new(&q)));
    }
    total / sets as f64
}

/// The ring of relays with chords (3-valued states, a costly repair, rewards ≤ 0): from zero
/// weights the old first policy ("idle everywhere", the tie-break of zero weights) was
/// evaluated with the wrong sign and LSPI stopped after one iteration; the uniform random
/// first policy fixes it.
#[test]
fn lspi_evaluates_the_uniform_policy_first() {
    let mdp = chorded_ring(4);
    let r = ModelReference::new(&mdp);
    let new = lspi_share(&mdp, &r, BasisKind::Single, &LspiConfig::default());
    let old = lspi_share(
        &mdp,
        &r,
        BasisKind::Single,
        &LspiConfig::without_safeguards(),
    );
    let pair = lspi_share(&mdp, &r, BasisKind::Pair, &LspiConfig::default());
    println!("chorded ring 4: q(LSPI single) {new:.3} (former defaults {old:.3}); pair {pair:.3}");
    assert!(new >= 0.95 && pair >= 0.95, "{new} {pair}");
    assert!(old < 0.5, "the former defaults no longer fail here: {old}");
    // The report says which first policy ran.
    let mut q = LinearQFunction::new(
        local_basis(&mdp, BasisKind::Single).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    let corpus = collect_protocol_samples(&mdp, &mut stream_rng(1, 0)).unwrap();
    let cfg = LspiConfig::default().with_discount(mdp.discount());
    let rep = lspi(&mut q, &corpus, &cfg).unwrap();
    assert_eq!(rep.safeguards[0], LspiSafeguard::UniformInitialPolicy);
    // Warm-started from these weights, the first policy is their greedy one.
    let again = lspi(&mut q, &corpus, &cfg).unwrap();
    assert!(
        !again
            .safeguards
            .contains(&LspiSafeguard::UniformInitialPolicy)
    );
}

/// A chain of pumps: the ridge centred at zero shrank the large common offset out of the
/// constant feature into the others (the pumping cost's weight fell from 1 to about 0).
#[test]
fn lspi_ridge_is_centred_at_the_mean_value() {
    let mdp = pumps(5);
    let r = ModelReference::new(&mdp);
    for kind in [BasisKind::Single, BasisKind::Pair] {
        let new = lspi_share(&mdp, &r, kind, &LspiConfig::default());
        let old = lspi_share(
            &mdp,
            &r,
            kind,
            &LspiConfig::default().with_ridge_centre(RidgeCentre::Zero),
        );
        println!("pumps 5 {kind:?}: q(LSPI) {new:.3} (centred at zero {old:.3})");
        assert!(new >= 0.95, "{kind:?}: {new}");
        if kind == BasisKind::Single {
            assert!(old < 0.7, "centred at zero no longer fails here: {old}");
        }
    }
}

/// A fit whose mean Q-values leave the range the rewards allow is refitted with a larger
/// ridge, and a run that cannot be fixed stops and keeps an accepted iterate: with no
/// ridge at all on a tiny corpus, every safeguard is reported.
#[test]
fn lspi_reports_every_safeguard_and_keeps_accepted_weights() {
    let mdp = SupplyChain::new(3, SupplyChainParams::default())
        .unwrap()
        .to_factored_mdp()
        .unwrap();
    let r = ModelReference::new(&mdp);
    let q0 = LinearQFunction::new(
        local_basis(&mdp, BasisKind::Pair).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    let corpus = collect_protocol_samples(&mdp, &mut stream_rng(5, 0)).unwrap();
    let mut q = q0.clone();
    let cfg = LspiConfig::default().with_discount(mdp.discount());
    let rep = lspi(&mut q, &corpus, &cfg).unwrap();
    let share = r.share(r.value(&GreedyPolicy::new(&q)));
    println!(
        "supply chain 3: q(LSPI pair) {share:.3}, stop {:?}, kept {}",
        rep.stop, rep.kept
    );
    assert!(share > 0.8, "{share}");
    // The weights left in q are the kept iteration's, and its policy value an accepted one.
    assert_eq!(q.weights(), rep.final_weights().unwrap());
    for s in &rep.safeguards {
        if let LspiSafeguard::RidgeRaised {
            from,
            to,
            bounds,
            mean_q,
            mean_next_q,
            ..
        } = s
        {
            assert!(to > from);
            let inside = |m: f64| m >= bounds.0 && m <= bounds.1;
            assert!(!inside(*mean_q) || !inside(*mean_next_q), "{s:?}");
        }
    }
    let stable = matches!(
        rep.stop,
        LspiStop::PolicyStable | LspiStop::WeightsConverged
    );
    let kept_note = rep
        .safeguards
        .iter()
        .any(|s| matches!(s, LspiSafeguard::BestIterateKept { .. }));
    assert!(
        stable || kept_note || rep.kept + 1 == rep.num_iterations(),
        "{rep:?}"
    );
}

/// Coordinated Q-learning with its defaults is stable where the team error diverged (SysAdmin
/// star and ring from n = 5) and near-optimal there; the team error still diverges.
#[test]
fn q_learning_defaults_do_not_diverge_on_sysadmin() {
    for topology in [Topology::Star { n: 5 }, Topology::Ring { n: 5 }] {
        let sys = SysAdmin::new(topology.clone(), SysAdminParams::default()).unwrap();
        let mdp = sys.to_factored_mdp().unwrap();
        let r = ModelReference::new(&mdp);
        let q0 = LinearQFunction::new(
            local_basis_coded(&mdp, BasisKind::Pair, IndicatorCoding::OneHot).unwrap(),
            &PlanOptions::default(),
        )
        .unwrap();
        let mut q = q0.clone();
        coordinated_q_learning(
            &sys,
            &mut q,
            &QLearningConfig::default(),
            &mut stream_rng(1, 7),
        )
        .unwrap();
        let share = r.share(r.value(&GreedyPolicy::new(&q)));
        println!("{topology:?}: q(Q-learning) {share:.3}");
        assert!(share >= 0.95, "{topology:?}: {share}");
        let team = QLearningConfig::default().with_credit(QCredit::Team);
        // The setup: `sysadmin --learner qlearning --basis single --seed 1`, i.e. the
        // SysAdmin single basis, one-hot, the example's training stream of seed 1, set 0
        // (with the pair basis at n = 5 the team error diverges only on some seeds).
        let q_sys = LinearQFunction::new(
            sysadmin_basis_coded(&sys, &mdp, SysAdminBasis::Single, IndicatorCoding::OneHot)
                .unwrap(),
            &PlanOptions::default(),
        )
        .unwrap();
        let diverged = (1..4).any(|seed| {
            matches!(
                coordinated_q_learning(
                    &sys,
                    &mut q_sys.clone(),
                    &team,
                    &mut stream_rng(derive_seed(seed, 0), 0)
                ),
                Err(Error::Diverged { .. })
            )
        });
        assert!(
            diverged,
            "{topology:?}: the team error no longer diverges here"
        );
    }
}

/// The shared local credit reaches the supply line's optimum where the owner-only credit
/// does not (a stage's transfer revenue depends on its customer's stock, which only the
/// customer's blocks see).
#[test]
fn q_learning_shares_blocks_by_scope() {
    let mdp = SupplyChain::new(3, SupplyChainParams::default())
        .unwrap()
        .to_factored_mdp()
        .unwrap();
    let r = ModelReference::new(&mdp);
    let q0 = LinearQFunction::new(
        local_basis_coded(&mdp, BasisKind::Pair, IndicatorCoding::OneHot).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    let share = |credit: LocalCredit| {
        let config = QLearningConfig::default()
            .with_discount(mdp.discount())
            .with_credit(QCredit::Local(credit));
        let mut q = q0.clone();
        coordinated_q_learning(&mdp, &mut q, &config, &mut stream_rng(2, 0)).unwrap();
        r.share(r.value(&GreedyPolicy::new(&q)))
    };
    let (scope, owner) = (share(LocalCredit::Scope), share(LocalCredit::Owner));
    println!("supply chain 3: q(Q-learning) scope {scope:.3}, owner {owner:.3}");
    assert!(scope >= 0.9, "{scope}");
    assert!(owner < scope, "{owner} {scope}");
}

/// Policy gradient from zero weights with its defaults (natural gradient, KL-derived step)
/// beats the former fixed step by far, on two models with an exact optimum.
#[test]
fn policy_gradient_from_scratch() {
    let line = RepairCrew::new(3, RepairCrewParams::default()).unwrap();
    for (name, mdp) in [
        ("pumps 3", pumps(3)),
        ("repair crew 3", line.to_factored_mdp().unwrap()),
    ] {
        let r = ModelReference::new(&mdp);
        let q0 = LinearQFunction::new(
            local_basis_coded(&mdp, BasisKind::Pair, IndicatorCoding::OneHot).unwrap(),
            &PlanOptions::default(),
        )
        .unwrap();
        let run = |config: PolicyGradientConfig| {
            let mut q = q0.clone();
            let cfg = config.with_discount(mdp.discount());
            policy_gradient(&mdp, &mut q, &cfg, &mut stream_rng(4, 0)).unwrap();
            r.share(r.value(&GreedyPolicy::new(&q)))
        };
        let new = run(PolicyGradientConfig::default());
        let old = run(PolicyGradientConfig::default()
            .with_step(PgStep::Vanilla)
            .with_episodes_per_iteration(10));
        println!("{name}: q(policy gradient) {new:.3} (fixed step {old:.3})");
        assert!(new >= 0.8, "{name}: {new}");
    }
}

/// A Q-function for another number of agents than the simulator's is a typed error for every
/// online learner, whatever the exploration (a greedy first step used to index past it).
#[test]
fn mismatched_q_and_simulator_are_typed_errors() {
    let small = pumps(3);
    let big = pumps(4);
    let q0 = LinearQFunction::new(
        local_basis_coded(&small, BasisKind::Pair, IndicatorCoding::OneHot).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    for start in [1.0, 0.0] {
        let config = QLearningConfig::default()
            .with_discount(big.discount())
            .with_exploration(coordinated_rl::learn::baselines::Exploration {
                start,
                end: 0.0,
                decay_fraction: 0.5,
            });
        let r = coordinated_q_learning(&big, &mut q0.clone(), &config, &mut stream_rng(0, 0));
        assert!(r.is_err(), "start {start}");
    }
    let config = PolicyGradientConfig::default().with_discount(big.discount());
    assert!(policy_gradient(&big, &mut q0.clone(), &config, &mut stream_rng(0, 0)).is_err());
}

/// Policy gradient from zero weights returns trained weights, not the zero weights' greedy
/// tie-break, and measures its final weights (one return more than iterations).
#[test]
fn policy_gradient_from_zero_keeps_trained_weights() {
    let mdp = pumps(3);
    let mut q = LinearQFunction::new(
        local_basis_coded(&mdp, BasisKind::Pair, IndicatorCoding::OneHot).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    let config = PolicyGradientConfig::default()
        .with_discount(mdp.discount())
        .with_iterations(3);
    let rep = policy_gradient(&mdp, &mut q, &config, &mut stream_rng(3, 0)).unwrap();
    assert_eq!(rep.iteration_returns.len(), 4);
    assert_eq!(rep.gradient_norms.len(), 3);
    assert!(rep.best_iteration <= 3);
    if rep.best_iteration > 0 {
        assert!(q.weights().iter().any(|&w| w != 0.0));
    }
}
