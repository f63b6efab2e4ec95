//! Queries on a compiled plan must not touch the heap: a counting global allocator checks it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
use coordinated_rl::{CoordinationGraph, Factor, FactorId, VarId};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    // Per thread, so that tests running in parallel do not see each other's allocations.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn record() {
    if ARMED.with(|a| a.get()) {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn count(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.with(|n| n.get());
    ARMED.with(|a| a.set(true));
    f();
    ARMED.with(|a| a.set(false));
    ALLOCATIONS.with(|n| n.get()) - before
}

fn graph(with_zeros: bool) -> CoordinationGraph {
    // A ring of 50 ternary agents plus a factor over three of them (steps with 1–4 inputs).
    // With zeros, agent 4 may never take action 2: whole message rows become exact zeros,
    // which sends the sum pass to log space.
    let n = 50;
    let mut factors: Vec<Factor> = (0..n)
        .map(|i| {
            Factor::from_fn(
                vec![VarId::new(i), VarId::new((i + 1) % n)],
                vec![3, 3],
                |a| {
                    if with_zeros && i == 3 && a[1] == 2 {
                        f64::NEG_INFINITY
                    } else {
                        ((a[0] * 7 + a[1] * 3 + i) % 5) as f64 * 0.3
                    }
                },
            )
            .unwrap()
        })
        .collect();
    factors.push(
        Factor::from_fn(
            vec![VarId::new(0), VarId::new(10), VarId::new(20)],
            vec![3; 3],
            |a| (a[0] + a[1] * a[2]) as f64 * 0.1,
        )
        .unwrap(),
    );
    // A scope declared unsorted: refilled and read back through the precomputed permutation.
    factors.push(
        Factor::from_fn(
            vec![VarId::new(30), VarId::new(7), VarId::new(15)],
            vec![3; 3],
            |a| (a[0] * 2 + a[1] + a[2] * a[0]) as f64 * 0.05,
        )
        .unwrap(),
    );
    CoordinationGraph::new(vec![3; n], factors).unwrap()
}

#[test]
fn queries_do_not_allocate() {
    // The counter itself works.
    assert!(count(|| drop(std::hint::black_box(vec![1u8; 10]))) > 0);
    for with_zeros in [false, true] {
        let g = graph(with_zeros);
        let plan = EliminationPlan::new(&g, &PlanOptions::default()).unwrap();
        let mut ws = plan.workspace();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        // Warm-up: the log-space fallback allocates its scratch table once per workspace.
        plan.marginals(&mut ws, 1.0).unwrap();
        let unsorted = FactorId::new(51);
        let mut declared: Vec<f64> = g.factors()[51].declared_values();
        let mut ring_last = vec![0.0; 9]; // factor 49, declared (x49, x0)
        let mut marginal = vec![0.0; 27];
        let n = count(|| {
            for step in 0..20 {
                let values = ws.factor_values_mut(FactorId::new(step % 49)).unwrap();
                values[0] += 0.25;
                declared[step % 27] -= 0.125;
                ws.set_factor_values(unsorted, &declared).unwrap();
                ws.copy_factor_values(FactorId::new(49), &mut ring_last)
                    .unwrap();
                plan.max(&mut ws).unwrap();
                plan.ln_partition(&mut ws, 1.5).unwrap();
                plan.marginals(&mut ws, 1.0).unwrap();
                ws.copy_factor_marginal(unsorted, &mut marginal).unwrap();
                plan.sample(&mut ws, 0.5, &mut rng).unwrap();
                plan.sample(&mut ws, 0.5, &mut rng).unwrap();
            }
        });
        assert_eq!(
            n, 0,
            "{n} heap allocations during queries (with_zeros = {with_zeros})"
        );
        // The declared-order paths really did their work.
        let mut back = vec![0.0; 27];
        ws.copy_factor_values(unsorted, &mut back).unwrap();
        assert_eq!(back, declared);
        assert!((marginal.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert!(ring_last.iter().all(|x| x.is_finite()));
        // The log-space path really was exercised in the second graph.
        plan.ln_partition(&mut ws, 1.0).unwrap();
        assert_eq!(ws.sum_in_log_space(), with_zeros);
    }
}

fn ws_tables(plan: &EliminationPlan) -> Vec<f64> {
    plan.workspace().sorted_factor_tables().to_vec()
}

#[test]
fn batched_queries_do_not_allocate() {
    use coordinated_rl::memory::MemoryCap;
    for with_zeros in [false, true] {
        let g = graph(with_zeros);
        let plan = EliminationPlan::new(&g, &PlanOptions::default()).unwrap();
        let mut bws = plan.batch_workspace(11, MemoryCap::DEFAULT).unwrap();
        // Warm-up: the log-space fallback allocates its scratch table once per workspace.
        plan.marginals_batch(&mut bws, 1.0).unwrap();
        let declared: Vec<f64> = g.factors()[51].declared_values();
        let mut tables = ws_tables(&plan);
        let n = count(|| {
            for step in 0..10 {
                tables[step] += 0.25;
                bws.set_sorted_tables(step % 8, &tables).unwrap();
                bws.set_factor_values(step % 8, FactorId::new(51), &declared)
                    .unwrap();
                plan.max_batch(&mut bws).unwrap();
                // With zeros, every instance goes through the single-instance log-space pass.
                plan.ln_partition_batch(&mut bws, 1.5).unwrap();
                plan.marginals_batch(&mut bws, 1.0).unwrap();
                plan.sample_batch(&mut bws, 0.5, step as u64).unwrap();
            }
        });
        assert_eq!(
            n, 0,
            "{n} heap allocations during batched queries (with_zeros = {with_zeros})"
        );
        assert!(
            plan.ln_partition_batch(&mut bws, 1.0)
                .unwrap()
                .iter()
                .all(|z| z.is_finite())
        );
        // The batched marginals really were computed.
        let m = bws.var_marginal(10, VarId::new(4));
        assert!((m.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert_eq!(with_zeros, m[2] == 0.0);
    }
}

/// The hub of a large star (exponent-tracked products in every sum pass) allocates nothing.
#[test]
fn hub_steps_do_not_allocate() {
    let n = 3000;
    let factors: Vec<Factor> = (1..n)
        .map(|i| {
            Factor::from_fn(vec![VarId::new(0), VarId::new(i)], vec![2, 2], |a| {
                ((a[0] * 3 + a[1] + i) % 4) as f64 * 0.7
            })
            .unwrap()
        })
        .collect();
    let g = CoordinationGraph::new(vec![2; n], factors).unwrap();
    let plan = EliminationPlan::new(&g, &PlanOptions::default()).unwrap();
    let mut ws = plan.workspace();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let allocations = count(|| {
        for step in 0..5 {
            ws.factor_values_mut(FactorId::new(step)).unwrap()[0] += 0.5;
            plan.marginals(&mut ws, 1.0).unwrap();
            plan.sample(&mut ws, 1.0, &mut rng).unwrap();
        }
    });
    assert_eq!(allocations, 0);
    assert!(!ws.sum_in_log_space(), "the hub stayed in linear space");
}

#[test]
fn real_feature_queries_do_not_allocate() {
    use coordinated_rl::basis::{Basis, RbfGrid, RealFeatures, StateParts};
    use coordinated_rl::mdp::AgentId;
    use coordinated_rl::qfunction::{LinearQFunction, SparseFeatures, TdSession};
    // A line of 20 agents, each with an RBF grid over its own level and a polynomial over its
    // and its neighbour's levels across both actions.
    let n = 20;
    let rbf = RealFeatures::rbf(RbfGrid::default()).unwrap();
    let poly = RealFeatures::polynomial(2, vec![0.0; 2], vec![1.0; 2]).unwrap();
    let mut basis = Basis::with_real_inputs(vec![], n, vec![2; n]).unwrap();
    basis.add_constant("c", AgentId::new(0)).unwrap();
    for i in 0..n {
        let a = AgentId::new(i);
        basis
            .add_real("rbf", a, vec![i], vec![a], rbf.clone())
            .unwrap();
        if i + 1 < n {
            let b = AgentId::new(i + 1);
            basis
                .add_real("poly", a, vec![i, i + 1], vec![a, b], poly.clone())
                .unwrap();
        }
    }
    let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let w: Vec<f64> = (0..q.num_features())
        .map(|k| ((k * 37) % 11) as f64 * 0.1 - 0.5)
        .collect();
    q.set_weights(&w).unwrap();
    let mut ws = q.workspace();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let states: Vec<StateParts> = (0..4)
        .map(|s| StateParts {
            discrete: vec![],
            real: (0..n)
                .map(|i| ((i * 7 + s * 3) % 10) as f64 / 10.0)
                .collect(),
        })
        .collect();
    let mut phi = SparseFeatures::default();
    let mut expected = vec![0.0; q.num_features()];
    let action = vec![1; n];
    // Warm-up: the sparse feature buffer grows once.
    q.features_into(&mut ws, &states[0], &action, &mut phi)
        .unwrap();
    let allocations = count(|| {
        for x in &states {
            q.greedy(&mut ws, x).unwrap();
            q.max_value(&mut ws, x).unwrap();
            q.expected_features(&mut ws, x, 1.0, &mut expected).unwrap();
            q.sample_action(&mut ws, x, 1.0, &mut rng).unwrap();
            q.features_into(&mut ws, x, &action, &mut phi).unwrap();
            q.value_and_norm(&mut ws, x, &action).unwrap();
        }
    });
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in real-feature queries"
    );
    // A TD session on the plain path: its state buffers grow in the first episode only.
    let mut session = TdSession::new(&mut q);
    let episode = |session: &mut TdSession<'_>| {
        let mut ep = session.start(&states[0]).unwrap();
        for x in &states[1..] {
            ep.greedy().unwrap();
            let a = ep.action().to_vec();
            let mut step = ep.step(&a, x).unwrap();
            let target = -1.0 + 0.9 * step.max_value().unwrap();
            step.update(target, 0.1).unwrap();
        }
    };
    episode(&mut session);
    let mut a = vec![0; n];
    let allocations = count(|| {
        let mut ep = session.start(&states[0]).unwrap();
        for x in &states[1..] {
            ep.greedy().unwrap();
            a.copy_from_slice(ep.action());
            let mut step = ep.step(&a, x).unwrap();
            let target = -1.0 + 0.9 * step.max_value().unwrap();
            step.update(target, 0.1).unwrap();
        }
    });
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in TD steps on real features"
    );
}
