//! `lspi_rounds`: LSPI that collects its samples in rounds, the first from the uniform random
//! policy and each later one from the ε-greedy policy of the weights fitted so far. Checked
//! against `lspi_collected` (one round is the same run, bit for bit), for reproducibility,
//! exactly against the optimum on models the test builds itself, and on the repair-crew line
//! where LSPI from random samples alone falls short.
//!
//! `cargo test --release --test lspi_rounds -- --nocapture` prints the values.

mod common;

use common::ModelReference;
use common::models::{chorded_ring, pumps};
use coordinated_rl::Error;
use coordinated_rl::basis::{BasisKind, local_basis};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::zoo::{RepairCrew, RepairCrewParams};
use coordinated_rl::eval::{EvalConfig, evaluate_with_seed, stream_rng};
use coordinated_rl::learn::lspi::{LspiConfig, LspiRounds, lspi_collected, lspi_rounds};
use coordinated_rl::mdp::{FactoredMdp, Policy, UniformRandomPolicy};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::qfunction::{EpsilonGreedyPolicy, GreedyPolicy, LinearQFunction};
use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};

fn fresh(mdp: &FactoredMdp, kind: BasisKind) -> LinearQFunction {
    LinearQFunction::new(local_basis(mdp, kind).unwrap(), &PlanOptions::default()).unwrap()
}

fn rounds_q(mdp: &FactoredMdp, kind: BasisKind, rounds: usize, seed: u64) -> LinearQFunction {
    let mut q = fresh(mdp, kind);
    let r = LspiRounds::default().with_rounds(rounds);
    let n = mdp.num_agents();
    let run = lspi_rounds(
        mdp,
        40 * n,
        15,
        &r,
        &mut q,
        &LspiConfig::default(),
        &mut stream_rng(seed, 0),
    )
    .unwrap();
    assert_eq!(run.reports.len(), rounds);
    assert_eq!(run.round_samples.iter().sum::<usize>(), run.samples);
    q
}

#[test]
fn one_round_is_lspi_collected_and_runs_are_reproducible() {
    let mdp = chorded_ring(4);
    for kind in [BasisKind::Single, BasisKind::Pair] {
        let mut a = fresh(&mdp, kind);
        let random = UniformRandomPolicy::new(mdp.action_counts().to_vec()).unwrap();
        let cfg = LspiConfig::default();
        lspi_collected(&mdp, &random, 160, 15, &mut a, &cfg, &mut stream_rng(3, 0)).unwrap();
        let b = rounds_q(&mdp, kind, 1, 3);
        assert_eq!(
            a.weights(),
            b.weights(),
            "{kind:?}: one round differs from lspi_collected"
        );
        let (c, d) = (rounds_q(&mdp, kind, 4, 3), rounds_q(&mdp, kind, 4, 3));
        assert_eq!(
            c.weights(),
            d.weights(),
            "{kind:?}: not a function of the seed"
        );
        assert_ne!(
            c.weights(),
            b.weights(),
            "{kind:?}: later rounds changed nothing"
        );
    }
    // Half the budget in the random round, the rest split evenly: every episode once.
    for (episodes, rounds, share) in [(10, 3, 0.5), (7, 4, 0.3), (1, 5, 1.0), (2000, 6, 0.5)] {
        let r = LspiRounds::default()
            .with_rounds(rounds)
            .with_random_share(share);
        let per: Vec<usize> = (0..rounds)
            .map(|k| r.episodes_of_round(episodes, k))
            .collect();
        assert_eq!(per.iter().sum::<usize>(), episodes, "{per:?}");
        assert_eq!(per[0], (episodes as f64 * share).floor() as usize);
        assert!(per[1..].iter().max().unwrap() - per[1..].iter().min().unwrap() <= 1);
    }
    let mut q = fresh(&mdp, BasisKind::Single);
    let r = LspiRounds::default().with_rounds(3);
    let run = lspi_rounds(
        &mdp,
        10,
        15,
        &r,
        &mut q,
        &LspiConfig::default(),
        &mut stream_rng(1, 0),
    )
    .unwrap();
    assert_eq!(run.round_samples, vec![75, 30, 45]);
}

#[test]
fn rounds_reach_the_optimum_on_models_the_test_builds() {
    for (name, mdp) in [("chorded ring", chorded_ring(5)), ("pumps", pumps(5))] {
        let r = ModelReference::new(&mdp);
        for seed in 0..3 {
            let q = rounds_q(&mdp, BasisKind::Pair, LspiRounds::default().rounds, seed);
            let share = r.share(r.value(&GreedyPolicy::new(&q)));
            println!("{name} n = 5, seed {seed}: q = {share:.4}");
            assert!(share >= 0.95, "{name}, seed {seed}: q = {share}");
        }
    }
}

#[test]
fn rounds_fix_random_sample_lspi_on_the_repair_line() {
    let mdp = RepairCrew::new(10, RepairCrewParams::default())
        .unwrap()
        .to_factored_mdp()
        .unwrap();
    let value = |q: &LinearQFunction| {
        evaluate_with_seed(&mdp, &GreedyPolicy::new(q), &EvalConfig::default(), 7)
            .unwrap()
            .mean
    };
    let (mut one, mut six) = (Vec::new(), Vec::new());
    for seed in 0..3 {
        one.push(value(&rounds_q(&mdp, BasisKind::Pair, 1, seed)));
        six.push(value(&rounds_q(&mdp, BasisKind::Pair, 6, seed)));
    }
    println!("repair crew n = 10: random samples {one:.3?}, six rounds {six:.3?}");
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(mean(&six) > mean(&one) + 0.2, "{one:?} vs {six:?}");
    assert!(six.iter().all(|&v| v >= 15.3), "{six:?}");
}

#[test]
fn bad_rounds_and_caps_are_refused_before_collecting() {
    let mdp = chorded_ring(4);
    let mut q = fresh(&mdp, BasisKind::Single);
    let cfg = LspiConfig::default();
    for (r, field) in [
        (LspiRounds::default().with_rounds(0), "LspiRounds.rounds"),
        (
            LspiRounds::default().with_exploration(1.5),
            "LspiRounds.exploration",
        ),
        (
            LspiRounds::default().with_exploration(f64::NAN),
            "LspiRounds.exploration",
        ),
        (
            LspiRounds::default().with_random_share(0.0),
            "LspiRounds.random_share",
        ),
    ] {
        match lspi_rounds(&mdp, 10, 15, &r, &mut q, &cfg, &mut stream_rng(1, 0)) {
            Err(Error::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    // A budget too small for the rounds: refused, not run as empty rounds; the first round
    // takes at least one episode.
    for (episodes, rounds) in [(1, 2), (5, 6), (3, 1_000_000_000)] {
        let r = LspiRounds::default().with_rounds(rounds);
        match lspi_rounds(&mdp, episodes, 15, &r, &mut q, &cfg, &mut stream_rng(1, 0)) {
            Err(Error::InvalidConfig { field, .. }) => assert_eq!(field, "LspiRounds.rounds"),
            other => panic!("{episodes} episodes in {rounds} rounds: {other:?}"),
        }
    }
    let r = LspiRounds::default().with_rounds(2).with_random_share(0.01);
    assert_eq!(r.episodes_of_round(10, 0), 1);
    let run = lspi_rounds(&mdp, 2, 15, &r, &mut q, &cfg, &mut stream_rng(1, 0)).unwrap();
    assert_eq!(run.round_samples, vec![15, 15]);
    let mut q = fresh(&mdp, BasisKind::Single);
    let tight = cfg
        .clone()
        .with_memory_cap(MemoryCap::from_bytes(1000).unwrap());
    let r = LspiRounds::default();
    assert!(matches!(
        lspi_rounds(&mdp, 1000, 15, &r, &mut q, &tight, &mut stream_rng(1, 0)),
        Err(Error::ResourceLimit { .. })
    ));
    assert!(
        q.weights().iter().all(|&w| w == 0.0),
        "weights moved on a refused run"
    );
}

#[test]
fn epsilon_greedy_is_greedy_at_zero_and_uniform_at_one() {
    let mdp = chorded_ring(4);
    let mut q = fresh(&mdp, BasisKind::Single);
    let random = UniformRandomPolicy::new(mdp.action_counts().to_vec()).unwrap();
    lspi_collected(
        &mdp,
        &random,
        160,
        15,
        &mut q,
        &LspiConfig::default(),
        &mut stream_rng(2, 0),
    )
    .unwrap();
    let greedy = GreedyPolicy::new(&q);
    let (zero, one) = (
        EpsilonGreedyPolicy::new(&q, 0.0).unwrap(),
        EpsilonGreedyPolicy::new(&q, 1.0).unwrap(),
    );
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let x = vec![0usize; mdp.state_cards().len()];
    let (mut a, mut b) = (vec![0; 4], vec![0; 4]);
    greedy.act(&x, &mut a, &mut rng).unwrap();
    zero.act(&x, &mut b, &mut rng).unwrap();
    assert_eq!(a, b);
    let k = mdp.action_counts()[0];
    let mut counts = vec![0usize; k];
    let draws = 6000;
    for _ in 0..draws {
        one.act(&x, &mut b, &mut rng).unwrap();
        counts[b[0]] += 1;
    }
    let expect = draws as f64 / k as f64;
    // 5 standard deviations of a binomial count.
    let sd = (draws as f64 * (1.0 / k as f64) * (1.0 - 1.0 / k as f64)).sqrt();
    assert!(
        counts.iter().all(|&c| (c as f64 - expect).abs() < 5.0 * sd),
        "{counts:?}"
    );
    assert!(EpsilonGreedyPolicy::new(&q, -0.1).is_err());
}
