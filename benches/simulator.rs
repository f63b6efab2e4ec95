//! SysAdmin and FireFightingGraph simulators (agent-steps per second) and the exact solver.

use std::hint::black_box;
use std::time::Duration;

use coordinated_rl::env::firefighting::{FireFightingGraph, FireFightingParams};
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
use coordinated_rl::mdp::{ExactConfig, ExactSolver, Simulator};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};

fn topology(name: &str, n: usize) -> Topology {
    match name {
        "ring" => Topology::Ring { n },
        _ => Topology::Star { n },
    }
}

/// A cycle of joint actions in which each machine reboots with probability 1/10 per step, so
/// that machines keep passing through all statuses: a fixed action vector would let the
/// never-rebooted machines die, and dead machines need no random draws (flattering numbers).
fn action_cycle(n: usize, rng: &mut Xoshiro256PlusPlus) -> Vec<Vec<usize>> {
    (0..16)
        .map(|_| (0..n).map(|_| rng.random_bool(0.1) as usize).collect())
        .collect()
}

/// Steps `sim` in place, one step per iteration; throughput is n machine-steps.
fn bench_steps<S: Simulator<State = Vec<usize>>>(
    c: &mut Criterion,
    group_name: &str,
    sizes: &[usize],
    make: impl Fn(&str, usize) -> S,
) {
    let mut group = c.benchmark_group(group_name);
    for t in ["ring", "star"] {
        for &n in sizes {
            let sim = make(t, n);
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(n as u64);
            let actions = action_cycle(n, &mut rng);
            let mut x = sim.reset(&mut rng);
            let mut next = x.clone();
            let mut rewards = vec![0.0; n];
            group.throughput(Throughput::Elements(n as u64));
            group.bench_function(format!("{t}/{n}"), |b| {
                let mut k = 0;
                b.iter(|| {
                    let a = &actions[k % actions.len()];
                    k += 1;
                    sim.step_into(&x, black_box(a), &mut next, &mut rewards, &mut rng)
                        .unwrap();
                    std::mem::swap(&mut x, &mut next);
                    black_box(&rewards);
                })
            });
        }
    }
    group.finish();
}

fn simulators(c: &mut Criterion) {
    let params = SysAdminParams::default();
    bench_steps(c, "step", &[10, 100, 1000, 10_000], |t, n| {
        SysAdmin::new(topology(t, n), params.clone()).unwrap()
    });
    // The generic simulator samples the CPTs of the equivalent factored MDP.
    bench_steps(c, "generic_step", &[10, 100, 1000], |t, n| {
        SysAdmin::new(topology(t, n), params.clone())
            .unwrap()
            .to_factored_mdp()
            .unwrap()
    });
}

/// FireFightingGraph's dedicated simulator (`step/ffg/n`, next to SysAdmin's `step/ring/n`) and
/// the generic simulator of its factored model (`generic_step/ffg/n`); throughput is n
/// agent-steps (n + 1 houses). The joint actions are uniformly random, which keeps houses
/// burning (a good policy would put every fire out and leave only the level-0 cases).
fn firefighting(c: &mut Criterion) {
    for (group_name, sizes) in [
        ("step", &[10usize, 100, 1000, 10_000][..]),
        ("generic_step", &[10, 100, 1000][..]),
    ] {
        let mut group = c.benchmark_group(group_name);
        for &n in sizes {
            let env = FireFightingGraph::new(n, FireFightingParams::default()).unwrap();
            let sim: Box<dyn Simulator<State = Vec<usize>>> = if group_name == "step" {
                Box::new(env)
            } else {
                Box::new(env.to_factored_mdp().unwrap())
            };
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(n as u64);
            let actions: Vec<Vec<usize>> = (0..16)
                .map(|_| (0..n).map(|_| rng.random_range(0..2)).collect())
                .collect();
            let mut x = sim.reset(&mut rng);
            let mut next = x.clone();
            let mut rewards = vec![0.0; n];
            group.throughput(Throughput::Elements(n as u64));
            group.bench_function(format!("ffg/{n}"), |b| {
                let mut k = 0;
                b.iter(|| {
                    let a = &actions[k % actions.len()];
                    k += 1;
                    sim.step_into(&x, black_box(a), &mut next, &mut rewards, &mut rng)
                        .unwrap();
                    std::mem::swap(&mut x, &mut next);
                    black_box(&rewards);
                })
            });
        }
        group.finish();
    }
}

fn exact(c: &mut Criterion) {
    let mut group = c.benchmark_group("exact");
    group.sample_size(10);
    for t in ["ring", "star"] {
        for n in [3, 4] {
            let mdp = SysAdmin::new(topology(t, n), SysAdminParams::default())
                .unwrap()
                .to_factored_mdp()
                .unwrap();
            group.bench_function(format!("{t}/{n}"), |b| {
                b.iter(|| {
                    let solver = ExactSolver::new(black_box(&mdp), ExactConfig::default()).unwrap();
                    black_box(solver.solve().unwrap())
                })
            });
        }
    }
    group.finish();
}

criterion_group! {
    name = benches;
    // Short defaults keep the whole run to about a minute; command-line flags override them.
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = simulators, firefighting, exact
}
criterion_main!(benches);
