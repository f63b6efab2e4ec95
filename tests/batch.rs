//! Batched passes against B single queries: the same numbers, bit for bit, for any thread count.

mod common;

use common::arb_graph;
use coordinated_rl::elimination::{
    BatchWorkspace, EliminationPlan, Parallelism, PlanOptions, Workspace, instance_rng,
};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::{CoordinationGraph, Error, Factor, FactorId, VarId};
use proptest::prelude::*;

/// Instance `b`'s values for every factor (declared layout): entries in [-3, 3], some −∞, and
/// with `wide` a factor 400 times larger (which sends the linear sum pass to its fallback).
fn instance_values(graph: &CoordinationGraph, seed: u64, b: usize, wide: bool) -> Vec<Vec<f64>> {
    let mut s = seed ^ (b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    graph
        .factors()
        .iter()
        .map(|f| {
            (0..f.num_entries())
                .map(|_| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let u = (s >> 11) as f64 / (1u64 << 53) as f64;
                    let scale = if wide && b % 2 == 1 { 400.0 } else { 1.0 };
                    if u < 0.05 {
                        f64::NEG_INFINITY
                    } else {
                        scale * (6.0 * u - 3.0)
                    }
                })
                .collect()
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn batch_equals_single_queries(graph in arb_graph(8, 10), batch in prop::sample::select(vec![1usize, 3, 8, 9, 20]),
                                   seed in any::<u64>(), wide in any::<bool>(),
                                   beta in prop::sample::select(vec![1.0, 0.3, 2.5])) {
        let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
        let mut bws = plan.batch_workspace(batch, MemoryCap::DEFAULT).unwrap();
        let mut ws = plan.workspace();
        let tables: Vec<_> = (0..batch).map(|b| instance_values(&graph, seed, b, wide)).collect();
        for (b, t) in tables.iter().enumerate() {
            for (k, v) in t.iter().enumerate() {
                bws.set_factor_values(b, FactorId::new(k), v).unwrap();
            }
        }
        let maxima = plan.max_batch(&mut bws).unwrap().to_vec();
        let ln_zs = plan.ln_partition_batch(&mut bws, beta).unwrap().to_vec();
        for (b, t) in tables.iter().enumerate() {
            for (k, v) in t.iter().enumerate() {
                ws.set_factor_values(FactorId::new(k), v).unwrap();
            }
            let m = plan.max(&mut ws).unwrap();
            prop_assert_eq!(maxima[b].to_bits(), m.to_bits(), "instance {}: {} vs {}", b, maxima[b], m);
            prop_assert_eq!(bws.assignment(b), ws.assignment(), "instance {}", b);
            let z = plan.ln_partition(&mut ws, beta).unwrap();
            prop_assert_eq!(ln_zs[b].to_bits(), z.to_bits(), "instance {}: {} vs {}", b, ln_zs[b], z);
        }
    }

    #[test]
    fn batch_marginals_and_samples_equal_single_queries(
        graph in arb_graph(8, 10), batch in prop::sample::select(vec![1usize, 3, 8, 9]),
        seed in any::<u64>(), wide in any::<bool>(),
        beta in prop::sample::select(vec![1.0, 0.3, 2.5])) {
        let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
        let mut bws = plan.batch_workspace(batch, MemoryCap::DEFAULT).unwrap();
        let tables: Vec<_> = (0..batch).map(|b| instance_values(&graph, seed, b, wide)).collect();
        fill(&mut bws, &tables);
        let ln_zs = plan.marginals_batch(&mut bws, beta).unwrap().to_vec();
        let samples = plan.sample_batch(&mut bws, beta, seed).map(|s| s.to_vec());
        let mut ws = plan.workspace();
        for (b, t) in tables.iter().enumerate() {
            for (k, v) in t.iter().enumerate() {
                ws.set_factor_values(FactorId::new(k), v).unwrap();
            }
            let z = plan.marginals(&mut ws, beta).unwrap();
            prop_assert_eq!(ln_zs[b].to_bits(), z.to_bits(), "instance {}: {} vs {}", b, ln_zs[b], z);
            assert_same_marginals(&graph, &bws, b, &ws);
            match &samples {
                // Some instance is infeasible (every assignment −∞): the batch says so.
                Err(Error::Infeasible) => {}
                Err(e) => prop_assert!(false, "unexpected error {e}"),
                Ok(_) => {
                    let mut rng = instance_rng(seed, b);
                    let single = plan.sample(&mut ws, beta, &mut rng).unwrap();
                    prop_assert_eq!(bws.sample(b), single, "instance {}", b);
                }
            }
        }
        if samples.is_err() {
            prop_assert!(ln_zs.contains(&f64::NEG_INFINITY));
        }
    }
}

fn fill(bws: &mut BatchWorkspace, tables: &[Vec<Vec<f64>>]) {
    for (b, t) in tables.iter().enumerate() {
        for (k, v) in t.iter().enumerate() {
            bws.set_factor_values(b, FactorId::new(k), v).unwrap();
        }
    }
}

/// Instance `b`'s marginals in the batch are the single workspace's, bit for bit (NaN as NaN).
fn assert_same_marginals(
    graph: &CoordinationGraph,
    bws: &BatchWorkspace,
    b: usize,
    ws: &Workspace,
) {
    let bits = |xs: &[f64]| xs.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for v in 0..graph.num_vars() {
        let v = VarId::new(v);
        assert_eq!(
            bits(bws.var_marginal(b, v)),
            bits(ws.var_marginal(v)),
            "instance {b}, {v:?}"
        );
    }
    for (k, f) in graph.factors().iter().enumerate() {
        let (mut got, mut want) = (vec![0.0; f.num_entries()], vec![0.0; f.num_entries()]);
        bws.copy_factor_marginal(b, FactorId::new(k), &mut got)
            .unwrap();
        ws.copy_factor_marginal(FactorId::new(k), &mut want)
            .unwrap();
        assert_eq!(bits(&got), bits(&want), "instance {b}, factor {k}");
    }
}

/// A ring of `n` ternary agents plus, with `hub`, 20 leaves on agent 0 (a step of more than 16
/// inputs, which the batch runs instance by instance), and B instances of distinct values.
fn ring_batch(n: usize, hub: bool, batch: usize) -> (CoordinationGraph, Vec<Vec<Vec<f64>>>) {
    let v = VarId::new;
    let mut factors: Vec<Factor> = (0..n)
        .map(|i| Factor::new(vec![v(i), v((i + 1) % n)], vec![3, 3], vec![0.0; 9]).unwrap())
        .collect();
    let mut cards = vec![3; n];
    if hub {
        for j in 0..20 {
            cards.push(2);
            factors.push(Factor::new(vec![v(0), v(n + j)], vec![3, 2], vec![0.0; 6]).unwrap());
        }
    }
    let graph = CoordinationGraph::new(cards, factors).unwrap();
    let tables = (0..batch)
        .map(|b| {
            instance_values(&graph, 11, b, false)
                .into_iter()
                .map(|t| {
                    t.into_iter()
                        .map(|x| if x == f64::NEG_INFINITY { 0.5 } else { x })
                        .collect()
                })
                .collect()
        })
        .collect();
    (graph, tables)
}

#[test]
fn hub_plans_run_instance_by_instance_with_the_same_results() {
    let (graph, tables) = ring_batch(6, true, 6);
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let mut bws = plan.batch_workspace(6, MemoryCap::DEFAULT).unwrap();
    fill(&mut bws, &tables);
    let ln_zs = plan.marginals_batch(&mut bws, 1.0).unwrap().to_vec();
    let z_only = plan.ln_partition_batch(&mut bws, 1.0).unwrap().to_vec();
    plan.sample_batch(&mut bws, 1.0, 9).unwrap();
    let mut ws = plan.workspace();
    for (b, t) in tables.iter().enumerate() {
        for (k, v) in t.iter().enumerate() {
            ws.set_factor_values(FactorId::new(k), v).unwrap();
        }
        let z = plan.marginals(&mut ws, 1.0).unwrap();
        assert_eq!(ln_zs[b].to_bits(), z.to_bits());
        assert_eq!(z_only[b].to_bits(), z.to_bits());
        assert_same_marginals(&graph, &bws, b, &ws);
        let single = plan.sample(&mut ws, 1.0, &mut instance_rng(9, b)).unwrap();
        assert_eq!(bws.sample(b), single);
    }
}

/// Every batched pass gives the same bits on a 1-thread pool, a 2-thread pool and sequentially.
#[test]
fn parallel_passes_do_not_depend_on_the_thread_count() {
    let batch = 37; // ten chunks, the last one partial
    let (graph, tables) = ring_batch(40, false, batch);
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    type Run = (
        Vec<u64>,
        Vec<usize>,
        Vec<u64>,
        Vec<u64>,
        Vec<u64>,
        Vec<usize>,
    );
    let run = |threads: Option<usize>| -> Run {
        let mut bws = plan.batch_workspace(batch, MemoryCap::DEFAULT).unwrap();
        fill(&mut bws, &tables);
        let bits = |xs: &[f64]| xs.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let go = |bws: &mut BatchWorkspace, par: bool| -> Run {
            bws.set_parallelism(if par {
                Parallelism::Threads
            } else {
                Parallelism::Sequential
            });
            let max = bits(plan.max_batch(bws).unwrap());
            let args: Vec<usize> = (0..batch)
                .flat_map(|b| bws.assignment(b).to_vec())
                .collect();
            let z = bits(plan.ln_partition_batch(bws, 0.7).unwrap());
            let mz = bits(plan.marginals_batch(bws, 1.3).unwrap());
            let mut marg = Vec::new();
            for b in 0..batch {
                for v in 0..40 {
                    marg.extend(bits(bws.var_marginal(b, VarId::new(v))));
                }
            }
            let samples = plan.sample_batch(bws, 1.0, 5).unwrap().to_vec();
            (max, args, z, mz, marg, samples)
        };
        match threads {
            None => go(&mut bws, false),
            Some(t) => rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| go(&mut bws, true)),
        }
    };
    let sequential = run(None);
    assert_eq!(run(Some(1)), sequential);
    assert_eq!(run(Some(2)), sequential);
    // And the samples are each instance's single-query sample.
    let mut ws = plan.workspace();
    for (k, v) in tables[36].iter().enumerate() {
        ws.set_factor_values(FactorId::new(k), v).unwrap();
    }
    let single = plan.sample(&mut ws, 1.0, &mut instance_rng(5, 36)).unwrap();
    assert_eq!(&sequential.5[36 * 40..], single);
}

#[test]
fn batch_workspace_is_checked() {
    let g = CoordinationGraph::new(vec![2, 2], vec![]).unwrap();
    let plan = EliminationPlan::new(&g, &PlanOptions::default()).unwrap();
    let other = EliminationPlan::new(&g, &PlanOptions::default()).unwrap();
    assert!(matches!(
        plan.batch_workspace(0, MemoryCap::DEFAULT),
        Err(Error::InvalidConfig { .. })
    ));
    assert!(matches!(
        plan.batch_workspace(1 << 40, MemoryCap::DEFAULT),
        Err(Error::ResourceLimit { .. })
    ));
    let mut bws = plan.batch_workspace(3, MemoryCap::DEFAULT).unwrap();
    assert!(matches!(
        other.max_batch(&mut bws),
        Err(Error::WorkspaceMismatch)
    ));
    assert!(matches!(
        plan.ln_partition_batch(&mut bws, 0.0),
        Err(Error::InvalidBeta { .. })
    ));
    assert!(matches!(
        bws.set_factor_values(3, FactorId::new(0), &[]),
        Err(Error::InvalidConfig { .. })
    ));
    assert!(matches!(
        bws.set_sorted_tables(0, &[1.0]),
        Err(Error::InvalidConfig { .. })
    ));
    // Two free binary variables: max 0, ln Z = ln 4, for every instance.
    assert_eq!(plan.max_batch(&mut bws).unwrap(), &[0.0; 3]);
    for z in plan.ln_partition_batch(&mut bws, 1.0).unwrap() {
        assert!((z - 4f64.ln()).abs() < 1e-15);
    }
    assert!(bws.assignment(3).is_empty());
    assert!(bws.sample(3).is_empty());
    assert!(bws.var_marginal(3, VarId::new(0)).is_empty());
    assert!(matches!(
        bws.factor_marginal(3, FactorId::new(0)),
        Err(Error::InvalidConfig { .. })
    ));
    assert!(matches!(
        plan.marginals_batch(&mut bws, f64::NAN),
        Err(Error::InvalidBeta { .. })
    ));
    assert!(matches!(
        other.sample_batch(&mut bws, 1.0, 0),
        Err(Error::WorkspaceMismatch)
    ));
    // Uniform marginals for two free binary variables.
    plan.marginals_batch(&mut bws, 1.0).unwrap();
    assert_eq!(bws.var_marginal(2, VarId::new(1)), &[0.5, 0.5]);
}

/// Degenerate plans (no variables; one free variable; constant factors only) run every batched
/// pass like the single ones instead of failing.
#[test]
fn degenerate_plans_run_batched() {
    let constant = |c: f64| Factor::new(vec![], vec![], vec![c]).unwrap();
    let graphs = [
        CoordinationGraph::new(vec![], vec![]).unwrap(),
        CoordinationGraph::new(vec![3], vec![]).unwrap(),
        CoordinationGraph::new(vec![], vec![constant(0.5), constant(-2.0)]).unwrap(),
        CoordinationGraph::new(vec![2], vec![constant(1.5)]).unwrap(),
    ];
    for g in &graphs {
        let plan = EliminationPlan::new(g, &PlanOptions::default()).unwrap();
        let mut ws = plan.workspace();
        let max = plan.max(&mut ws).unwrap();
        let lnz = plan.ln_partition(&mut ws, 1.0).unwrap();
        for batch in [1, 5] {
            let mut bws = plan.batch_workspace(batch, MemoryCap::DEFAULT).unwrap();
            assert_eq!(plan.max_batch(&mut bws).unwrap(), vec![max; batch]);
            for b in 0..batch {
                assert_eq!(bws.assignment(b), ws.assignment());
            }
            for z in plan.ln_partition_batch(&mut bws, 1.0).unwrap() {
                assert!((z - lnz).abs() < 1e-12, "{z} vs {lnz}");
            }
            for z in plan.marginals_batch(&mut bws, 1.0).unwrap() {
                assert!((z - lnz).abs() < 1e-12, "{z} vs {lnz}");
            }
            let samples = plan.sample_batch(&mut bws, 1.0, 3).unwrap().to_vec();
            assert_eq!(samples.len(), batch * g.num_vars());
        }
    }
}
