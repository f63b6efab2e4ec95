//! The sampler against exact distributions: chi-square goodness of fit at a fixed seed, for the
//! linear-space path and the log-space path, plus reproducibility.

mod common;

use common::brute;
use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
use coordinated_rl::{CoordinationGraph, Factor, VarId};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

/// A ring of 5 ternary variables with pairwise factors and one unary factor (243 states).
fn ring(with_zeros: bool) -> CoordinationGraph {
    let n = 5;
    let mut s = 12345u64;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut factors: Vec<Factor> = (0..n)
        .map(|i| {
            let scope = vec![VarId::new(i), VarId::new((i + 1) % n)];
            Factor::from_fn(scope, vec![3, 3], |a| {
                // Variable 1 can never take value 2: whole message rows become exact zeros.
                if with_zeros && i == 0 && a[1] == 2 {
                    f64::NEG_INFINITY
                } else {
                    1.5 * next()
                }
            })
            .unwrap()
        })
        .collect();
    factors.push(Factor::new(vec![VarId::new(2)], vec![3], vec![0.0, 0.7, -0.4]).unwrap());
    CoordinationGraph::new(vec![3; n], factors).unwrap()
}

/// Chi-square statistic of `draws` samples against the exact distribution, and its degrees of
/// freedom (cells with probability 0 must never be drawn).
fn chi_square(
    graph: &CoordinationGraph,
    beta: f64,
    draws: usize,
    seed: u64,
    log: bool,
) -> (f64, usize) {
    let plan = EliminationPlan::new(graph, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    let b = brute(graph, beta);
    let probs = b.probs(beta);
    let mut counts = vec![0usize; probs.len()];
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    for _ in 0..draws {
        let x = plan.sample(&mut ws, beta, &mut rng).unwrap();
        let idx = x.iter().fold(0, |acc, &xi| acc * 3 + xi);
        counts[idx] += 1;
    }
    assert_eq!(ws.sum_in_log_space(), log, "numerics path");
    let mut chi2 = 0.0;
    let mut cells = 0;
    for (&c, &p) in counts.iter().zip(&probs) {
        if p == 0.0 {
            assert_eq!(c, 0, "drew an impossible assignment");
            continue;
        }
        let e = p * draws as f64;
        chi2 += (c as f64 - e).powi(2) / e;
        cells += 1;
    }
    (chi2, cells - 1)
}

#[test]
fn linear_path_matches_exact_distribution() {
    let (chi2, dof) = chi_square(&ring(false), 1.0, 200_000, 1, false);
    // Mean dof, sd sqrt(2 dof): 5 sd is a p-value far below 1e-6.
    let bound = dof as f64 + 5.0 * (2.0 * dof as f64).sqrt();
    assert!(chi2 < bound, "chi2 = {chi2} with {dof} dof (bound {bound})");
}

#[test]
fn log_path_matches_exact_distribution() {
    // −∞ entries produce exact zeros in the messages, which sends the pass to log space.
    let (chi2, dof) = chi_square(&ring(true), 2.0, 200_000, 2, true);
    let bound = dof as f64 + 5.0 * (2.0 * dof as f64).sqrt();
    assert!(chi2 < bound, "chi2 = {chi2} with {dof} dof (bound {bound})");
}

#[test]
fn samples_are_reproducible_and_value_stable() {
    let graph = ring(false);
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let draw = |seed| {
        let mut ws = plan.workspace();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        (0..5)
            .map(|_| plan.sample(&mut ws, 1.0, &mut rng).unwrap().to_vec())
            .collect::<Vec<_>>()
    };
    assert_eq!(draw(42), draw(42));
    assert_ne!(draw(42), draw(43));
    // Pinned: a change here means seeded experiments are no longer reproducible.
    assert_eq!(
        draw(42),
        PINNED.iter().map(|s| s.to_vec()).collect::<Vec<_>>()
    );
}

const PINNED: [[usize; 5]; 5] = [
    [2, 1, 2, 0, 2],
    [2, 0, 1, 0, 1],
    [1, 0, 1, 2, 1],
    [1, 2, 0, 1, 1],
    [2, 1, 1, 2, 0],
];
