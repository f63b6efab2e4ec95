//! The three passes against brute-force enumeration on random small graphs, for every ordering.

mod common;

use common::{EXACT_TOL, arb_graph, brute, close};
use coordinated_rl::elimination::{EliminationPlan, OrderHeuristic, PlanOptions};
use coordinated_rl::{CoordinationGraph, Factor, FactorId, VarId};
use proptest::prelude::*;

fn options(graph: &CoordinationGraph, which: usize, seed: u64) -> PlanOptions {
    let heuristic = [
        OrderHeuristic::MinFill,
        OrderHeuristic::MinDegree,
        OrderHeuristic::WeightedMinFill,
    ];
    if which < 3 {
        return PlanOptions {
            heuristic: heuristic[which],
            ..Default::default()
        };
    }
    // A random permutation as a user-given order.
    let mut order: Vec<VarId> = (0..graph.num_vars()).map(VarId::new).collect();
    let mut s = seed;
    for i in (1..order.len()).rev() {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
        order.swap(i, (s >> 33) as usize % (i + 1));
    }
    PlanOptions {
        order: Some(order),
        ..Default::default()
    }
}

fn check_graph(
    graph: &CoordinationGraph,
    opts: &PlanOptions,
    beta: f64,
) -> Result<(), TestCaseError> {
    let plan = EliminationPlan::new(graph, opts).unwrap();
    let mut ws = plan.workspace();
    let b = brute(graph, beta);

    let value = plan.max(&mut ws).unwrap();
    prop_assert!(
        close(value, b.max, EXACT_TOL),
        "max {value} vs brute {}",
        b.max
    );
    if value > f64::NEG_INFINITY {
        let at = graph.eval(ws.assignment()).unwrap();
        prop_assert!(
            close(at, b.max, EXACT_TOL),
            "assignment value {at} vs {}",
            b.max
        );
    }
    // The value-only pass: the same number, bit for bit, and the assignment left alone.
    let kept = ws.assignment().to_vec();
    prop_assert_eq!(plan.max_value(&mut ws).unwrap().to_bits(), value.to_bits());
    prop_assert_eq!(ws.assignment(), &kept[..]);

    let ln_z = plan.marginals(&mut ws, beta).unwrap();
    prop_assert!(
        close(ln_z, b.ln_z, EXACT_TOL),
        "ln Z {ln_z} vs brute {}",
        b.ln_z
    );
    if ln_z == f64::NEG_INFINITY {
        return Ok(());
    }
    for (k, f) in graph.factors().iter().enumerate() {
        // Marginals come back in the declared layout, whatever order the scope was declared in.
        let want = b.marginal(beta, f.declared_scope(), &f.declared_cards());
        let mut got = vec![0.0; f.num_entries()];
        ws.copy_factor_marginal(FactorId::new(k), &mut got).unwrap();
        if f.is_declared_sorted() {
            prop_assert_eq!(ws.factor_marginal(FactorId::new(k)).unwrap(), &got[..]);
        }
        prop_assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            prop_assert!(
                close(*g, *w, EXACT_TOL),
                "factor {k} marginal {got:?} vs {want:?}"
            );
        }
    }
    for v in 0..graph.num_vars() {
        let v = VarId::new(v);
        let want = b.marginal(beta, &[v], &[graph.cards()[v.index()]]);
        let got = ws.var_marginal(v);
        for (g, w) in got.iter().zip(&want) {
            prop_assert!(close(*g, *w, EXACT_TOL), "{v} marginal {got:?} vs {want:?}");
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn passes_match_brute_force(graph in arb_graph(8, 10), which in 0usize..4, seed in any::<u64>(),
                                beta in prop::sample::select(vec![1.0, 0.3, 2.5])) {
        let opts = options(&graph, which, seed);
        check_graph(&graph, &opts, beta)?;
    }

    /// Refilling the values of a compiled plan (factor by factor or all in one slice) gives the
    /// same answers as compiling afresh.
    #[test]
    fn refilled_workspace_matches_fresh_plan(g1 in arb_graph(6, 6), seed in any::<u64>()) {
        let plan = EliminationPlan::new(&g1, &PlanOptions::default()).unwrap();
        let mut ws = plan.workspace();
        plan.max(&mut ws).unwrap();
        plan.marginals(&mut ws, 1.0).unwrap();
        // New values on the same structure.
        let mut s = seed;
        let factors: Vec<Factor> = g1.factors().iter().map(|f| {
            Factor::from_fn(f.scope().to_vec(), f.cards().to_vec(), |_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(7);
                ((s >> 40) as f64 / (1u64 << 24) as f64) * 4.0 - 2.0
            }).unwrap()
        }).collect();
        let g2 = CoordinationGraph::new(g1.cards().to_vec(), factors).unwrap();
        let all: Vec<f64> = g2.factors().iter().flat_map(|f| f.values().iter().copied()).collect();
        if seed % 2 == 0 {
            for (k, f) in g2.factors().iter().enumerate() {
                ws.set_factor_values(FactorId::new(k), f.values()).unwrap();
            }
        } else {
            // The same refill through the one slice of all factors.
            ws.sorted_factor_tables_mut().copy_from_slice(&all);
        }
        prop_assert_eq!(ws.sorted_factor_tables(), &all[..]);
        let b = brute(&g2, 1.0);
        prop_assert!(close(plan.max(&mut ws).unwrap(), b.max, EXACT_TOL));
        prop_assert!(close(plan.marginals(&mut ws, 1.0).unwrap(), b.ln_z, EXACT_TOL));
        for (k, f) in g2.factors().iter().enumerate() {
            let want = b.marginal(1.0, f.scope(), f.cards());
            for (g, w) in ws.factor_marginal(FactorId::new(k)).unwrap().iter().zip(&want) {
                prop_assert!(close(*g, *w, EXACT_TOL));
            }
        }
    }
}

/// Entries of ±1e6 force the log-space path; results must still be exact.
#[test]
fn extreme_dynamic_range_is_exact() {
    let v = VarId::new;
    // Two factors that disagree by 2000 nats: linear space alone would give Z = 0.
    let f = Factor::new(vec![v(0)], vec![2], vec![0.0, -1000.0]).unwrap();
    let g = Factor::new(
        vec![v(0), v(1)],
        vec![2, 2],
        vec![-1000.0, -1000.5, 0.0, 1e6],
    )
    .unwrap();
    let h = Factor::new(vec![v(1)], vec![2], vec![-1e6, -1e6]).unwrap();
    let graph = CoordinationGraph::new(vec![2, 2], vec![f, g, h]).unwrap();
    check_graph(&graph, &PlanOptions::default(), 1.0).unwrap();
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    plan.ln_partition(&mut ws, 1.0).unwrap();
    assert!(ws.sum_in_log_space());
}

#[test]
fn ties_break_to_lowest_values() {
    let v = VarId::new;
    let f = Factor::new(vec![v(0), v(1)], vec![3, 2], vec![0.0; 6]).unwrap();
    let graph = CoordinationGraph::new(vec![3, 2, 4], vec![f]).unwrap();
    for h in [
        OrderHeuristic::MinFill,
        OrderHeuristic::MinDegree,
        OrderHeuristic::WeightedMinFill,
    ] {
        let plan = EliminationPlan::new(
            &graph,
            &PlanOptions {
                heuristic: h,
                ..Default::default()
            },
        )
        .unwrap();
        let mut ws = plan.workspace();
        assert_eq!(plan.max(&mut ws).unwrap(), 0.0);
        assert_eq!(ws.assignment(), &[0, 0, 0]);
    }
}

#[test]
fn empty_and_constant_graphs() {
    let graph = CoordinationGraph::new(vec![], vec![Factor::constant(1.5).unwrap()]).unwrap();
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    assert_eq!(plan.max(&mut ws).unwrap(), 1.5);
    assert_eq!(plan.marginals(&mut ws, 2.0).unwrap(), 3.0);
    assert_eq!(ws.factor_marginal(FactorId::new(0)).unwrap(), &[1.0]);
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(1);
    assert!(plan.sample(&mut ws, 1.0, &mut rng).unwrap().is_empty());
}

#[test]
fn infeasible_model_reports_minus_infinity() {
    let v = VarId::new;
    let f = Factor::new(vec![v(0)], vec![2], vec![0.0, f64::NEG_INFINITY]).unwrap();
    let g = Factor::new(vec![v(0)], vec![2], vec![f64::NEG_INFINITY, 0.0]).unwrap();
    let graph = CoordinationGraph::new(vec![2], vec![f, g]).unwrap();
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    assert_eq!(plan.max(&mut ws).unwrap(), f64::NEG_INFINITY);
    assert_eq!(plan.marginals(&mut ws, 1.0).unwrap(), f64::NEG_INFINITY);
    assert!(ws.var_marginal(v(0))[0].is_nan());
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(1);
    assert!(matches!(
        plan.sample(&mut ws, 1.0, &mut rng),
        Err(coordinated_rl::Error::Infeasible)
    ));
}

#[test]
fn bad_inputs_are_errors() {
    let v = VarId::new;
    let f = Factor::new(vec![v(0), v(1)], vec![2, 2], vec![0.0; 4]).unwrap();
    let graph = CoordinationGraph::new(vec![2, 2], vec![f]).unwrap();
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let other = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let mut ws = other.workspace();
    assert!(plan.max(&mut ws).is_err());
    let mut ws = plan.workspace();
    assert!(plan.ln_partition(&mut ws, 0.0).is_err());
    assert!(plan.ln_partition(&mut ws, f64::NAN).is_err());
    assert!(ws.set_factor_values(FactorId::new(0), &[0.0; 3]).is_err());
    assert!(
        ws.set_factor_values(FactorId::new(0), &[0.0, f64::NAN, 0.0, 0.0])
            .is_err()
    );
    assert!(ws.set_factor_values(FactorId::new(1), &[0.0; 4]).is_err());
    let opts = PlanOptions {
        order: Some(vec![v(0), v(0)]),
        ..Default::default()
    };
    assert!(EliminationPlan::new(&graph, &opts).is_err());
}

#[test]
fn cap_is_checked_before_allocating() {
    // A 30-clique of binary variables: the first elimination alone needs 2^30 entries.
    let mut factors = Vec::new();
    for a in 0..30 {
        for b in a + 1..30 {
            factors.push(
                Factor::new(vec![VarId::new(a), VarId::new(b)], vec![2, 2], vec![0.0; 4]).unwrap(),
            );
        }
    }
    let graph = CoordinationGraph::new(vec![2; 30], factors).unwrap();
    let err = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("cap"), "{msg}");
    assert!(matches!(
        err,
        coordinated_rl::Error::TableTooLarge { width: 29, .. }
    ));
}

use rand::SeedableRng;

// ----- declared scope order: refilling and reading back without silent transposition -----

/// `graph` with every factor's scope re-declared in a seeded shuffled order and new values
/// drawn in that declared layout; returns the new graph and each factor's declared table.
fn redeclared(graph: &CoordinationGraph, seed: u64) -> (CoordinationGraph, Vec<Vec<f64>>) {
    let mut s = seed;
    let mut next = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        s >> 33
    };
    let mut tables = Vec::new();
    let factors = graph
        .factors()
        .iter()
        .map(|f| {
            let mut scope = f.scope().to_vec();
            for i in (1..scope.len()).rev() {
                scope.swap(i, next() as usize % (i + 1));
            }
            let cards: Vec<usize> = scope.iter().map(|&v| graph.cards()[v.index()]).collect();
            let values: Vec<f64> = (0..f.num_entries())
                .map(|_| (next() % 1000) as f64 / 250.0 - 2.0)
                .collect();
            tables.push(values.clone());
            Factor::new(scope, cards, values).unwrap()
        })
        .collect();
    (
        CoordinationGraph::new(graph.cards().to_vec(), factors).unwrap(),
        tables,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// A plan compiled on factors declared in arbitrary scope orders, refilled in those declared
    /// orders with new values, answers exactly like brute force on the new factors; values and
    /// marginals come back in declared order, and the stored view agrees with the layout map.
    #[test]
    fn unsorted_scopes_refill_in_declared_order(g in arb_graph(6, 6), s1 in any::<u64>(),
                                                 s2 in any::<u64>()) {
        let (g1, _) = redeclared(&g, s1);
        // Same declared orders as g1 (same seed for the shuffle), new values.
        let (g2, tables) = {
            let (g2, _) = redeclared(&g, s1);
            let mut s = s2;
            let mut tables = Vec::new();
            let factors: Vec<Factor> = g2.factors().iter().map(|f| {
                let t: Vec<f64> = (0..f.num_entries()).map(|_| {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(7);
                    ((s >> 40) % 977) as f64 / 200.0 - 2.4
                }).collect();
                tables.push(t.clone());
                Factor::new(f.declared_scope().to_vec(), f.declared_cards(), t).unwrap()
            }).collect();
            (CoordinationGraph::new(g.cards().to_vec(), factors).unwrap(), tables)
        };
        let plan = EliminationPlan::new(&g1, &PlanOptions::default()).unwrap();
        let mut ws = plan.workspace();
        plan.max(&mut ws).unwrap();
        for (k, t) in tables.iter().enumerate() {
            ws.set_factor_values(FactorId::new(k), t).unwrap();
        }
        for (k, f) in g2.factors().iter().enumerate() {
            let id = FactorId::new(k);
            let mut back = vec![0.0; f.num_entries()];
            ws.copy_factor_values(id, &mut back).unwrap();
            prop_assert_eq!(&back, &tables[k]);
            let layout = plan.factor_layout(id).unwrap();
            prop_assert_eq!(layout.declared_scope(), f.declared_scope());
            prop_assert_eq!(layout.stored_scope(), f.scope());
            prop_assert_eq!(layout.is_sorted(), f.is_declared_sorted());
            let stored = &ws.sorted_factor_tables()[layout.offset()..][..f.num_entries()];
            prop_assert_eq!(stored, f.values());
            for (i, &x) in tables[k].iter().enumerate() {
                prop_assert_eq!(stored[layout.stored_index(i).unwrap()], x);
            }
            // Direct slices exist exactly for the factors declared sorted.
            prop_assert_eq!(ws.factor_values(id).is_ok(), f.is_declared_sorted());
        }
        check_graph(&g2, &PlanOptions::default(), 1.0)?;
        let b = brute(&g2, 1.0);
        let value = plan.max(&mut ws).unwrap();
        prop_assert!(close(value, b.max, EXACT_TOL), "max {value} vs brute {}", b.max);
        if value > f64::NEG_INFINITY {
            prop_assert!(close(g2.eval(ws.assignment()).unwrap(), b.max, EXACT_TOL));
        }
        let ln_z = plan.marginals(&mut ws, 1.0).unwrap();
        prop_assert!(close(ln_z, b.ln_z, EXACT_TOL), "ln Z {ln_z} vs brute {}", b.ln_z);
        for (k, f) in g2.factors().iter().enumerate() {
            let want = b.marginal(1.0, f.declared_scope(), &f.declared_cards());
            let mut got = vec![0.0; f.num_entries()];
            ws.copy_factor_marginal(FactorId::new(k), &mut got).unwrap();
            for (x, w) in got.iter().zip(&want) {
                prop_assert!(close(*x, *w, EXACT_TOL), "factor {k}: {got:?} vs {want:?}");
            }
        }
    }
}

/// Brute force over every assignment of `cards`: (max, first argmax, ln Z, marginal of each
/// factor in its declared layout).
fn enumerate(graph: &CoordinationGraph) -> (f64, Vec<usize>, f64, Vec<Vec<f64>>) {
    let cards = graph.cards();
    let mut x = vec![0usize; cards.len()];
    let (mut best, mut arg) = (f64::NEG_INFINITY, x.clone());
    let mut all = Vec::new();
    loop {
        let v = graph.eval(&x).unwrap();
        if v > best {
            best = v;
            arg = x.clone();
        }
        all.push((x.clone(), v));
        let Some(j) = (0..x.len()).rev().find(|&j| x[j] + 1 < cards[j]) else {
            break;
        };
        x[j] += 1;
        x[j + 1..].iter_mut().for_each(|y| *y = 0);
    }
    let ln_z = all.iter().map(|(_, v)| v.exp()).sum::<f64>().ln();
    let marginals = graph
        .factors()
        .iter()
        .map(|f| {
            let dc = f.declared_cards();
            let mut m = vec![0.0; f.num_entries()];
            for (a, v) in &all {
                let i = f
                    .declared_scope()
                    .iter()
                    .zip(&dc)
                    .fold(0, |i, (u, &c)| i * c + a[u.index()]);
                m[i] += (v - ln_z).exp();
            }
            m
        })
        .collect();
    (best, arg, ln_z, marginals)
}

/// Explicit 2- and 3-variable factors declared unsorted with mixed cardinalities: one entry is
/// the unique maximum, at a position whose transposed reading is a different assignment.
#[test]
fn declared_order_refill_matches_enumeration() {
    let v = VarId::new;
    // f(x2, x0), cards (3, 2); g(x2, x0, x1), cards (3, 2, 4).
    let f = Factor::new(vec![v(2), v(0)], vec![3, 2], vec![0.0; 6]).unwrap();
    let g = Factor::new(vec![v(2), v(0), v(1)], vec![3, 2, 4], vec![0.0; 24]).unwrap();
    let graph = CoordinationGraph::new(vec![2, 4, 3], vec![f, g]).unwrap();
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    // Declared entry 1 of f is (x2 = 0, x0 = 1); read sorted (x0, x2) it would be (x0 = 0,
    // x2 = 1).
    let mut tf: Vec<f64> = (0..6).map(|i| 0.1 * i as f64).collect();
    tf[1] = 10.0;
    // Declared entry (x2 = 1, x0 = 0, x1 = 3) = (1 * 2 + 0) * 4 + 3 = 11.
    let mut tg: Vec<f64> = (0..24).map(|i| ((i * 7) % 5) as f64 * 0.2).collect();
    tg[11] = 20.0;
    ws.set_factor_values(FactorId::new(0), &tf).unwrap();
    ws.set_factor_values(FactorId::new(1), &tg).unwrap();
    let reference = CoordinationGraph::new(
        vec![2, 4, 3],
        vec![
            Factor::new(vec![v(2), v(0)], vec![3, 2], tf.clone()).unwrap(),
            Factor::new(vec![v(2), v(0), v(1)], vec![3, 2, 4], tg.clone()).unwrap(),
        ],
    )
    .unwrap();
    let (best, arg, ln_z, marginals) = enumerate(&reference);
    // The unique maximum of g (20) plus f at (x2 = 1, x0 = 0), which is 0.1 * 2.
    assert_eq!(arg, vec![0, 3, 1]);
    assert!((best - 20.2).abs() < 1e-12);
    assert!((plan.max(&mut ws).unwrap() - best).abs() < 1e-12);
    assert_eq!(ws.assignment(), &arg[..]);
    assert!((plan.marginals(&mut ws, 1.0).unwrap() - ln_z).abs() < 1e-12);
    for (k, want) in marginals.iter().enumerate() {
        let mut got = vec![0.0; want.len()];
        ws.copy_factor_marginal(FactorId::new(k), &mut got).unwrap();
        for (a, b) in got.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "factor {k}: {got:?} vs {want:?}");
        }
    }
    // Variable marginals agree with the factor marginals summed out.
    let p0: f64 = marginals[0].iter().skip(1).step_by(2).sum(); // x0 = 1
    assert!((ws.var_marginal(v(0))[1] - p0).abs() < 1e-12);
}

/// The old trap: a scope declared (x1, x0) refilled through a raw slice in declared order would
/// have been read as (x0, x1). The raw slices now refuse such a factor with a typed error, and
/// the sorted-layout bulk slice says so in its name.
#[test]
fn raw_slices_refuse_unsorted_declared_scopes() {
    use coordinated_rl::Error;
    let v = VarId::new;
    let f = Factor::new(vec![v(1), v(0)], vec![2, 3], vec![0.0; 6]).unwrap();
    let h = Factor::new(vec![v(0), v(1)], vec![3, 2], vec![0.0; 6]).unwrap();
    let graph = CoordinationGraph::new(vec![3, 2], vec![f, h]).unwrap();
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    let id = FactorId::new(0);
    let unsorted = |e: Error| {
        matches!(e, Error::UnsortedScope { factor: 0, ref declared, ref sorted }
            if declared == &[1, 0] && sorted == &[0, 1])
    };
    assert!(unsorted(ws.factor_values_mut(id).unwrap_err()));
    assert!(unsorted(ws.factor_values(id).unwrap_err()));
    plan.marginals(&mut ws, 1.0).unwrap();
    assert!(unsorted(ws.factor_marginal(id).unwrap_err()));
    // The factor declared sorted still has its zero-copy slices.
    assert_eq!(ws.factor_values_mut(FactorId::new(1)).unwrap().len(), 6);
    assert_eq!(ws.factor_marginal(FactorId::new(1)).unwrap().len(), 6);
    // Unknown ids are errors, not empty slices.
    assert!(matches!(
        ws.factor_values_mut(FactorId::new(2)),
        Err(Error::UnknownFactor { factor: 2, .. })
    ));
    assert!(plan.factor_layout(FactorId::new(2)).is_err());
    // The declared-order refill puts the maximum where it was declared: x1 = 0, x0 = 2.
    ws.set_factor_values(id, &[0., 0., 9., 0., 0., 0.]).unwrap();
    plan.max(&mut ws).unwrap();
    assert_eq!(ws.assignment(), &[2, 0]);
    // Wrong lengths name the declared scope.
    assert!(matches!(
        ws.set_factor_values(id, &[0.0; 5]),
        Err(Error::TableLength { ref scope, expected: 6, got: 5 }) if scope == &[1, 0]
    ));
    let mut short = [0.0; 2];
    assert!(ws.copy_factor_values(id, &mut short).is_err());
    assert!(ws.copy_factor_marginal(id, &mut short).is_err());
    // The layout object maps declared assignments to stored indices.
    let layout = plan.factor_layout(id).unwrap();
    assert_eq!(layout.declared_cards(), &[2, 3]);
    assert_eq!(layout.index_of(&[0, 2]).unwrap(), 2 * 2); // stored (x0 = 2, x1 = 0)
    assert!(layout.index_of(&[2, 0]).is_err());
    assert_eq!(layout.stored_index(6), None);
}

#[test]
fn heuristic_names_parse_with_typed_errors() {
    use coordinated_rl::Error;
    assert_eq!(
        "weighted-min-fill".parse::<OrderHeuristic>().unwrap(),
        OrderHeuristic::WeightedMinFill
    );
    assert!(matches!(
        "fastest".parse::<OrderHeuristic>(),
        Err(Error::InvalidConfig { ref field, ref value, .. })
            if field == "PlanOptions.heuristic" && value == "fastest"
    ));
}

/// A star: hub 0 and `leaves` leaves, one random pairwise factor per leaf (entries in [-2, 2]),
/// a unary factor on the hub; the hub's elimination step has one input per leaf.
fn star(leaves: usize, card: usize, seed: u64) -> CoordinationGraph {
    let mut s = seed;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        4.0 * ((s >> 11) as f64 / (1u64 << 53) as f64) - 2.0
    };
    let mut factors: Vec<Factor> = (1..=leaves)
        .map(|i| {
            let values = (0..card * card).map(|_| next()).collect();
            Factor::new(vec![VarId::new(0), VarId::new(i)], vec![card; 2], values).unwrap()
        })
        .collect();
    factors.push(
        Factor::new(
            vec![VarId::new(0)],
            vec![card],
            (0..card).map(|_| next()).collect(),
        )
        .unwrap(),
    );
    CoordinationGraph::new(vec![card; leaves + 1], factors).unwrap()
}

/// Steps with many inputs multiply with exponent tracking: small stars against brute force.
#[test]
fn hub_steps_match_brute_force() {
    for (leaves, card, seed) in [(17, 2, 1), (17, 2, 2)] {
        let graph = star(leaves, card, seed);
        for beta in [1.0, 2.5] {
            check_graph(&graph, &PlanOptions::default(), beta).unwrap();
        }
    }
}

/// A star of 5 000 leaves stays in linear space (a plain product over the hub's inputs would
/// underflow) and agrees with an independent log-space computation; samples follow the hub's
/// marginal.
#[test]
fn large_star_stays_linear_and_exact() {
    use coordinated_rl::factor::log_sum_exp;
    use rand::SeedableRng;
    let (leaves, card) = (5000, 3);
    let graph = star(leaves, card, 7);
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    let beta = 1.0;
    let ln_z = plan.marginals(&mut ws, beta).unwrap();
    assert!(!ws.sum_in_log_space());
    // Reference: ln Z = lse_x0 [u(x0) + Σ_i lse_xi f_i(x0, xi)].
    let f = graph.factors();
    let inner: Vec<f64> = (0..card)
        .map(|x0| {
            f[leaves].values()[x0]
                + f[..leaves]
                    .iter()
                    .map(|fi| log_sum_exp((0..card).map(|xi| fi.values()[x0 * card + xi])))
                    .sum::<f64>()
        })
        .collect();
    let want = log_sum_exp(inner.iter().copied());
    assert!((ln_z - want).abs() <= 1e-9 * want.abs(), "{ln_z} vs {want}");
    let hub: Vec<f64> = inner.iter().map(|l| (l - want).exp()).collect();
    for (g, w) in ws.var_marginal(VarId::new(0)).iter().zip(&hub) {
        assert!((g - w).abs() < 1e-9, "hub marginal {g} vs {w}");
    }
    // Leaf 1's factor marginal: P(x0) · exp(f(x0, x1)) / Σ_x1 exp(f(x0, x1)).
    let f1 = f[0].values();
    let got = ws.factor_marginal(FactorId::new(0)).unwrap();
    for x0 in 0..card {
        let l = log_sum_exp((0..card).map(|x| f1[x0 * card + x]));
        for x1 in 0..card {
            let w = hub[x0] * (f1[x0 * card + x1] - l).exp();
            assert!((got[x0 * card + x1] - w).abs() < 1e-9);
        }
    }
    // Samples: the hub's frequencies within 5 standard errors of its marginal.
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(11);
    let draws = 2000;
    let mut counts = vec![0usize; card];
    for _ in 0..draws {
        counts[plan.sample(&mut ws, beta, &mut rng).unwrap()[0]] += 1;
    }
    for (c, p) in counts.iter().zip(&hub) {
        let se = (p * (1.0 - p) / draws as f64).sqrt().max(1e-3);
        assert!(
            (*c as f64 / draws as f64 - p).abs() < 5.0 * se,
            "{counts:?} vs {hub:?}"
        );
    }
}
