//! Criterion benches of the elimination engine. Ids: `PASS/TOPOLOGY/N/ACTIONS`.
//!
//! - `max`: max pass (value and assignment) on a compiled plan;
//! - `sum`: ln Z plus the marginals of every factor and variable;
//! - `sample`: one exact sample after new factor values (forward sum pass + backward draw);
//! - `compile`: ordering heuristic + plan compilation; `compile_max`: compile plus one max query;
//! - `refill`: every factor refilled in declared order (`Workspace::set_factor_values`) plus a
//!   max pass; `refill/sorted/..` keeps the scopes as built, `refill/reversed/..` declares every
//!   pairwise scope the other way round, so each refill goes through the declared-to-stored map;
//! - `max_batch/ring/1000/2/B`, `sum_batch/ring/1000/2/B`, `lnz_batch/ring/1000/2/B`,
//!   `sample_batch/ring/1000/2/B` (B = 1, 16, 256): for B instances at once on one plan, the max
//!   pass (values and assignments), ln Z plus all marginals (what `sum` measures), the forward
//!   sum pass alone (ln Z), and one sample per instance (forward pass and draws, what `sample`
//!   measures); per-instance time is the median divided by B;
//! - `maxplus`: a max-plus solve (default options: damping 0.5, up to 200 iterations) on a ring of
//!   10 000 ternary agents and a 30×30 binary grid (induced width 30: past the exact plan's cap);
//!   the setup prints its value against the exact optimum where that is computable;
//! - `brute`: enumeration of all joint actions, for n ≤ 16 (exponential vs linear).
//!
//! Throughput is reported in combined-table entries per pass (`Elements`).

mod common;

use std::hint::black_box;

use common::{Topology, brute_max, pairwise_graph};
use coordinated_rl::elimination::{EliminationPlan, MaxPlus, MaxPlusOptions, PlanOptions};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::{CoordinationGraph, Factor, FactorId, VarId};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

const TOPOLOGIES: [Topology; 4] = [
    Topology::Chain,
    Topology::Ring,
    Topology::Star,
    Topology::Random,
];
const SIZES: [usize; 4] = [10, 100, 1000, 10_000];
const ACTIONS: [usize; 3] = [2, 3, 5];
/// Grids have width k, so they stay small: 4×4, 6×6, 10×10.
const GRID_SIZES: [usize; 3] = [16, 36, 100];

fn cases() -> Vec<(Topology, usize, usize)> {
    let mut v = Vec::new();
    for t in TOPOLOGIES {
        for n in SIZES {
            for a in ACTIONS {
                v.push((t, n, a));
            }
        }
    }
    for n in GRID_SIZES {
        for a in [2, 3] {
            v.push((Topology::Grid, n, a));
        }
    }
    v
}

fn label(t: Topology, n: usize, a: usize) -> String {
    format!("{}/{n}/{a}", t.name())
}

fn passes(c: &mut Criterion) {
    let setups: Vec<_> = cases()
        .into_iter()
        .map(|(t, n, a)| {
            let graph = pairwise_graph(t, n, a, 1);
            let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
            (label(t, n, a), plan)
        })
        .collect();
    let mut group = c.benchmark_group("max");
    for (name, plan) in &setups {
        let mut ws = plan.workspace();
        group.throughput(Throughput::Elements(plan.total_entries() as u64));
        group.bench_function(name.as_str(), |b| {
            b.iter(|| black_box(plan.max(black_box(&mut ws)).unwrap()))
        });
    }
    group.finish();
    let mut group = c.benchmark_group("sum");
    for (name, plan) in &setups {
        let mut ws = plan.workspace();
        group.throughput(Throughput::Elements(plan.total_entries() as u64));
        group.bench_function(name.as_str(), |b| {
            b.iter(|| {
                ws.sorted_factor_tables_mut(); // new values: redo the forward pass
                black_box(plan.marginals(black_box(&mut ws), 1.0).unwrap())
            })
        });
    }
    group.finish();
    let mut group = c.benchmark_group("sample");
    for (name, plan) in &setups {
        let mut ws = plan.workspace();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        group.throughput(Throughput::Elements(plan.total_entries() as u64));
        group.bench_function(name.as_str(), |b| {
            b.iter(|| {
                ws.sorted_factor_tables_mut();
                black_box(plan.sample(black_box(&mut ws), 1.0, &mut rng).unwrap()[0])
            })
        });
    }
    group.finish();
}

/// The same graph with every factor's scope declared in reverse order (the same function).
fn reversed(graph: &CoordinationGraph) -> CoordinationGraph {
    let factors = graph
        .factors()
        .iter()
        .map(|f| {
            let scope: Vec<VarId> = f.declared_scope().iter().rev().copied().collect();
            let cards: Vec<usize> = f.declared_cards().into_iter().rev().collect();
            let mut full = vec![0; graph.num_vars()];
            Factor::from_fn(scope.clone(), cards, |a| {
                for (v, &x) in scope.iter().zip(a) {
                    full[v.index()] = x;
                }
                f.eval(&full).unwrap_or(0.0)
            })
            .unwrap()
        })
        .collect();
    CoordinationGraph::new(graph.cards().to_vec(), factors).unwrap()
}

fn refill(c: &mut Criterion) {
    let mut group = c.benchmark_group("refill");
    for n in [100, 1000] {
        let base = pairwise_graph(Topology::Ring, n, 2, 1);
        for (kind, graph) in [("sorted", base.clone()), ("reversed", reversed(&base))] {
            let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
            let mut ws = plan.workspace();
            let tables: Vec<Vec<f64>> = graph
                .factors()
                .iter()
                .map(|f| f.declared_values())
                .collect();
            group.throughput(Throughput::Elements(plan.total_entries() as u64));
            group.bench_function(format!("{kind}/ring/{n}/2"), |b| {
                b.iter(|| {
                    for (k, t) in tables.iter().enumerate() {
                        ws.set_factor_values(FactorId::new(k), black_box(t))
                            .unwrap();
                    }
                    black_box(plan.max(black_box(&mut ws)).unwrap())
                })
            });
        }
    }
    group.finish();
}

fn compile(c: &mut Criterion) {
    let graphs: Vec<_> = cases()
        .into_iter()
        .map(|(t, n, a)| (label(t, n, a), n, pairwise_graph(t, n, a, 1)))
        .collect();
    let mut group = c.benchmark_group("compile");
    for (name, _, graph) in &graphs {
        group.bench_function(name.as_str(), |b| {
            b.iter(|| {
                black_box(EliminationPlan::new(black_box(graph), &PlanOptions::default()).unwrap())
            })
        });
    }
    group.finish();
    let mut group = c.benchmark_group("compile_max");
    for (name, _, graph) in graphs.iter().filter(|g| g.1 == 10_000) {
        group.bench_function(name.as_str(), |b| {
            b.iter(|| {
                let plan = EliminationPlan::new(black_box(graph), &PlanOptions::default()).unwrap();
                let mut ws = plan.workspace();
                black_box(plan.max(&mut ws).unwrap())
            })
        });
    }
    group.finish();
}

fn brute(c: &mut Criterion) {
    let mut group = c.benchmark_group("brute");
    group.sample_size(10);
    for n in [4, 8, 12, 16] {
        let graph = pairwise_graph(Topology::Ring, n, 2, 1);
        let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
        let mut ws = plan.workspace();
        assert_eq!(brute_max(&graph), plan.max(&mut ws).unwrap());
        group.bench_function(label(Topology::Ring, n, 2), |b| {
            b.iter(|| black_box(brute_max(black_box(&graph))))
        });
    }
    group.finish();
}

fn batch(c: &mut Criterion) {
    let graph = pairwise_graph(Topology::Ring, 1000, 2, 1);
    let plan = EliminationPlan::new(&graph, &PlanOptions::default()).unwrap();
    for pass in ["max_batch", "sum_batch", "lnz_batch", "sample_batch"] {
        let mut group = c.benchmark_group(pass);
        for b in [1, 16, 256] {
            let mut ws = plan.batch_workspace(b, MemoryCap::DEFAULT).unwrap();
            // Distinct instances: shift each one's tables a little.
            let base = plan.workspace().sorted_factor_tables().to_vec();
            for i in 0..b {
                let t: Vec<f64> = base.iter().map(|x| x + i as f64 * 1e-3).collect();
                ws.set_sorted_tables(i, &t).unwrap();
            }
            group.throughput(Throughput::Elements(plan.total_entries() as u64 * b as u64));
            group.bench_function(format!("ring/1000/2/{b}"), |bch| {
                let ws = &mut ws;
                match pass {
                    "max_batch" => {
                        bch.iter(|| black_box(plan.max_batch(black_box(ws)).unwrap()[0]))
                    }
                    "sum_batch" => {
                        bch.iter(|| black_box(plan.marginals_batch(black_box(ws), 1.0).unwrap()[0]))
                    }
                    "lnz_batch" => bch.iter(|| {
                        black_box(plan.ln_partition_batch(black_box(ws), 1.0).unwrap()[0])
                    }),
                    _ => {
                        bch.iter(|| black_box(plan.sample_batch(black_box(ws), 1.0, 2).unwrap()[0]))
                    }
                }
            });
        }
        group.finish();
    }
}

fn maxplus(c: &mut Criterion) {
    let mut group = c.benchmark_group("maxplus");
    group.sample_size(10);
    for (t, n, a) in [(Topology::Ring, 10_000, 3), (Topology::Grid, 900, 2)] {
        let graph = pairwise_graph(t, n, a, 1);
        let options = MaxPlusOptions::default();
        let mut solver = MaxPlus::new(&graph, &options).unwrap();
        let r = solver.solve();
        let exact = EliminationPlan::new(&graph, &PlanOptions::default())
            .ok()
            .map(|plan| plan.max(&mut plan.workspace()).unwrap());
        let gap = exact.map_or(
            "exact optimum not computable (plan above the cap)".into(),
            |e| {
                format!(
                    "exact {e:.6}, gap {:.4}%",
                    100.0 * (e - r.value) / e.abs() + 0.0
                )
            },
        );
        eprintln!(
            "maxplus/{}: value {:.6}, converged {}, {} iterations, residual {:.3e}; {gap}",
            label(t, n, a),
            r.value,
            r.converged,
            r.iterations,
            r.residual
        );
        group.bench_function(label(t, n, a), |b| {
            b.iter(|| black_box(solver.solve().value))
        });
    }
    group.finish();
}

criterion_group!(benches, passes, refill, compile, batch, maxplus, brute);
criterion_main!(benches);
