//! Batched passes against B single queries: the same numbers, bit for bit.

mod common;

use common::arb_graph;
use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::{CoordinationGraph, Error, FactorId};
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
}
