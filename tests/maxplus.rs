//! Max-plus against the exact max pass: exact on trees, honest on loopy graphs, and the plan
//! builder's opt-in fallback past the cap.

use coordinated_rl::elimination::{
    EliminationPlan, MaxPlus, MaxPlusOptions, MaxPlusSchedule, MaxSolver, PlanOptions, maximize,
};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::{CoordinationGraph, Error, Factor, FactorId, VarId};
use proptest::prelude::*;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, SeedableRng};

fn exact_max(graph: &CoordinationGraph) -> f64 {
    let plan = EliminationPlan::new(graph, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    plan.max(&mut ws).unwrap()
}

fn uniform(rng: &mut Xoshiro256PlusPlus) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// A random tree-structured factor graph: each factor joins one existing variable with one or
/// two new ones (so the factor graph stays acyclic), plus unary factors and a constant. Scopes
/// are declared in random order; entries are uniform in [-1, 1), −∞ with probability `p_inf`.
fn random_tree(seed: u64, max_vars: usize, p_inf: f64) -> CoordinationGraph {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let n = 1 + (rng.next_u64() % max_vars as u64) as usize;
    let cards: Vec<usize> = (0..n).map(|_| 2 + (rng.next_u64() % 3) as usize).collect();
    let value = |rng: &mut Xoshiro256PlusPlus| {
        if uniform(rng) < p_inf {
            f64::NEG_INFINITY
        } else {
            2.0 * uniform(rng) - 1.0
        }
    };
    let mut factors = Vec::new();
    let mut next = 1;
    while next < n {
        let old = (rng.next_u64() % next as u64) as usize;
        let fresh = if next + 1 < n && rng.next_u64() % 3 == 0 {
            2
        } else {
            1
        };
        let mut scope: Vec<usize> = (next..next + fresh).collect();
        scope.push(old);
        if rng.next_u64() % 2 == 0 {
            scope.reverse();
        }
        next += fresh;
        let fc: Vec<usize> = scope.iter().map(|&v| cards[v]).collect();
        let len: usize = fc.iter().product();
        let values = (0..len).map(|_| value(&mut rng)).collect();
        factors.push(Factor::new(scope.into_iter().map(VarId::new).collect(), fc, values).unwrap());
    }
    for (v, &c) in cards.iter().enumerate() {
        if rng.next_u64() % 2 == 0 {
            let values = (0..c).map(|_| value(&mut rng)).collect();
            factors.push(Factor::new(vec![VarId::new(v)], vec![c], values).unwrap());
        }
    }
    factors.push(Factor::constant(0.25).unwrap());
    CoordinationGraph::new(cards, factors).unwrap()
}

fn ring(n: usize, actions: usize, seed: u64) -> CoordinationGraph {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let factors = (0..n)
        .map(|i| {
            let values = (0..actions * actions).map(|_| uniform(&mut rng)).collect();
            Factor::new(
                vec![VarId::new(i), VarId::new((i + 1) % n)],
                vec![actions; 2],
                values,
            )
            .unwrap()
        })
        .collect();
    CoordinationGraph::new(vec![actions; n], factors).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// On a tree, max-plus converges and returns an exact optimum, for every schedule and
    /// damping, with the value of the returned action computed exactly.
    #[test]
    fn exact_on_random_trees(seed in any::<u64>(), which in 0usize..4,
                             damping in prop::sample::select(vec![0.0, 0.3, 0.7]),
                             p_inf in prop::sample::select(vec![0.0, 0.1])) {
        let graph = random_tree(seed, 14, p_inf);
        let schedule = match which {
            0 => MaxPlusSchedule::InOrder,
            1 | 2 => MaxPlusSchedule::Random { seed: seed ^ which as u64 },
            _ => MaxPlusSchedule::Given(
                (0..graph.num_factors()).rev().map(FactorId::new).collect(),
            ),
        };
        let options = MaxPlusOptions {
            schedule,
            damping,
            max_iterations: 400,
            ..Default::default()
        };
        let r = MaxPlus::new(&graph, &options).unwrap().solve();
        let exact = exact_max(&graph);
        prop_assert!(r.converged, "no convergence in {} iterations (residual {})",
                     r.iterations, r.residual);
        prop_assert!(r.residual <= options.tolerance);
        prop_assert_eq!(r.value, graph.eval(&r.assignment).unwrap());
        if exact == f64::NEG_INFINITY {
            prop_assert_eq!(r.value, f64::NEG_INFINITY);
        } else {
            prop_assert!((r.value - exact).abs() <= 1e-9 * (1.0 + exact.abs()),
                         "max-plus {} vs exact {exact}", r.value);
        }
    }

    /// On a ring (one loop), the value is that of the returned action, never above the optimum,
    /// and `converged` agrees with the residual.
    #[test]
    fn honest_on_rings(seed in any::<u64>(), n in 3usize..12, actions in 2usize..4,
                       damping in prop::sample::select(vec![0.0, 0.5])) {
        let graph = ring(n, actions, seed);
        let options = MaxPlusOptions { damping, max_iterations: 50, ..Default::default() };
        let r = MaxPlus::new(&graph, &options).unwrap().solve();
        prop_assert_eq!(r.value, graph.eval(&r.assignment).unwrap());
        prop_assert!(r.value <= exact_max(&graph) + 1e-12);
        prop_assert_eq!(r.converged, r.residual <= options.tolerance);
        prop_assert!(r.iterations <= 50 && (r.converged || r.iterations == 50));
        prop_assert!(r.best_iteration >= 1 && r.best_iteration <= r.iterations);
    }
}

#[test]
fn random_schedule_is_a_function_of_the_seed() {
    let graph = ring(200, 3, 5);
    let opts = |seed| MaxPlusOptions {
        schedule: MaxPlusSchedule::Random { seed },
        max_iterations: 30,
        ..Default::default()
    };
    let a = MaxPlus::new(&graph, &opts(1)).unwrap().solve();
    let mut solver = MaxPlus::new(&graph, &opts(1)).unwrap();
    assert_eq!(solver.solve(), a);
    assert_eq!(
        solver.solve(),
        a,
        "a second solve restarts from zero messages"
    );
    let c = MaxPlus::new(&graph, &opts(2)).unwrap().solve();
    assert_ne!((a.residual, a.assignment), (c.residual, c.assignment));
}

#[test]
fn options_are_validated() {
    let graph = ring(4, 2, 1);
    let bad = [
        MaxPlusOptions {
            damping: 1.0,
            ..Default::default()
        },
        MaxPlusOptions {
            damping: -0.1,
            ..Default::default()
        },
        MaxPlusOptions {
            max_iterations: 0,
            ..Default::default()
        },
        MaxPlusOptions {
            tolerance: f64::NAN,
            ..Default::default()
        },
        MaxPlusOptions {
            schedule: MaxPlusSchedule::Given(vec![FactorId::new(0), FactorId::new(0)]),
            ..Default::default()
        },
        MaxPlusOptions {
            schedule: MaxPlusSchedule::Given(vec![FactorId::new(4)]),
            ..Default::default()
        },
        MaxPlusOptions {
            schedule: MaxPlusSchedule::Given(vec![FactorId::new(1), FactorId::new(0)]),
            ..Default::default()
        },
    ];
    let fields = [
        "damping",
        "damping",
        "max_iterations",
        "tolerance",
        "schedule",
        "schedule",
        "schedule",
    ];
    for (o, field) in bad.iter().zip(fields) {
        match MaxPlus::new(&graph, o) {
            Err(Error::InvalidConfig { field: f, .. }) => {
                assert_eq!(f, format!("MaxPlusOptions.{field}"))
            }
            other => panic!("{o:?}: expected InvalidConfig, got {other:?}"),
        }
    }
    let tiny = MaxPlusOptions {
        memory_cap: MemoryCap::from_bytes(64).unwrap(),
        ..Default::default()
    };
    assert!(matches!(
        MaxPlus::new(&graph, &tiny),
        Err(Error::ResourceLimit { .. })
    ));
}

/// A 40-agent clique is refused by the exact plan; with the fallback, max-plus answers and says
/// so; below the cap, the exact solver answers even with the fallback on.
#[test]
fn plan_builder_falls_back_to_max_plus_only_when_asked() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
    let mut factors = Vec::new();
    for i in 0..40 {
        for j in i + 1..40 {
            let values = (0..4).map(|_| uniform(&mut rng)).collect();
            factors
                .push(Factor::new(vec![VarId::new(i), VarId::new(j)], vec![2, 2], values).unwrap());
        }
    }
    let clique = CoordinationGraph::new(vec![2; 40], factors).unwrap();
    assert!(matches!(
        maximize(&clique, &PlanOptions::default()),
        Err(Error::TableTooLarge { .. })
    ));
    let with = PlanOptions {
        max_plus_fallback: Some(MaxPlusOptions {
            max_iterations: 50,
            ..Default::default()
        }),
        ..Default::default()
    };
    let sol = maximize(&clique, &with).unwrap();
    assert!(!sol.is_optimal());
    match &sol.solver {
        MaxSolver::MaxPlus {
            iterations,
            refused,
            ..
        } => {
            assert!(*iterations >= 1 && *iterations <= 50);
            assert!(refused.contains("cap"), "{refused}");
        }
        other => panic!("expected max-plus, got {other:?}"),
    }
    assert_eq!(sol.value, clique.eval(&sol.assignment).unwrap());

    let small = ring(30, 3, 4);
    let sol = maximize(&small, &with).unwrap();
    assert_eq!(sol.solver, MaxSolver::Exact);
    assert!(sol.is_optimal());
    assert_eq!(sol.value, exact_max(&small));
    assert_eq!(sol.value, small.eval(&sol.assignment).unwrap());
}
