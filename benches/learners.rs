//! Criterion benches of the learners on SysAdmin with the pair basis.
//!
//! - `lspi_iteration/star/15`: one LSPI iteration (greedy next actions, accumulation, solve)
//!   on 9 000 samples;
//! - `lspi_run/ring/N`: a full LSPI run on 600·N samples (N = 10, 30: dense; N = 100, 300:
//!   the Krylov solver, as [`LspiSolver::Auto`] picks it), from the stored corpus
//!   ([`LspiCorpus`], built outside the timed routine) for N = 300;
//! - `qlearning/ring/N`, `policy_gradient/ring/N`: environment steps per second (`qlearning/ring/N`
//!   on the independent pair basis with the default local credit; `qlearning/ring/N/team`
//!   the same with the team TD error; `qlearning/ring/N/one-hot` on the one-hot pair basis
//!   the `sysadmin` example uses).

use std::hint::black_box;

use coordinated_rl::basis::IndicatorCoding;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis, sysadmin_basis_coded};
use coordinated_rl::eval::{PROTOCOL_EPISODE_LENGTH, PROTOCOL_EPISODES_PER_AGENT};
use coordinated_rl::eval::{collect_protocol_samples, stream_rng};
use coordinated_rl::learn::baselines::Exploration;
use coordinated_rl::learn::lspi::{LspiConfig, LspiCorpus, LspiSolver, lspi, lspi_corpus};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QCredit, QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::SampleCorpus;
use coordinated_rl::mdp::UniformRandomPolicy;
use coordinated_rl::qfunction::LinearQFunction;
use coordinated_rl::{SysAdmin, SysAdminParams, Topology};
use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};

fn setup(t: Topology) -> (SysAdmin, LinearQFunction, SampleCorpus<Vec<usize>>) {
    let (sys, q) = setup_q(t);
    let data = collect_protocol_samples(&sys, &mut stream_rng(1, 0)).unwrap();
    (sys, q, data)
}

/// The environment and a pair-basis Q-function, without the sample corpus (the online
/// learners' benches: at ring n = 500 the protocol's corpus is above the default memory cap).
fn setup_q(t: Topology) -> (SysAdmin, LinearQFunction) {
    let sys = SysAdmin::new(t, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let q = LinearQFunction::new(
        sysadmin_basis(&sys, &mdp, SysAdminBasis::Pair).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    (sys, q)
}

fn lspi_benches(c: &mut Criterion) {
    let mut group = c.benchmark_group("lspi_iteration");
    group.sample_size(10);
    let (_, q, data) = setup(Topology::Star { n: 15 });
    assert_eq!(data.len(), 9000);
    let one = LspiConfig::default().with_max_iterations(1);
    group.bench_function("star/15", |b| {
        b.iter(|| {
            let mut q = q.clone();
            black_box(lspi(&mut q, &data, &one).unwrap())
        })
    });
    group.finish();
    let mut group = c.benchmark_group("lspi_run");
    group.sample_size(10);
    for n in [10, 30, 100] {
        let (_, q, data) = setup(Topology::Ring { n });
        group.bench_function(format!("ring/{n}"), |b| {
            b.iter(|| {
                let mut q = q.clone();
                black_box(lspi(&mut q, &data, &LspiConfig::default()).unwrap())
            })
        });
    }
    // n = 300: a corpus of `Vec<usize>` states would take ~2.6 GB; the stored corpus ~0.2 GB.
    let n = 300;
    let sys = SysAdmin::new(Topology::Ring { n }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let q = LinearQFunction::new(
        sysadmin_basis(&sys, &mdp, SysAdminBasis::Pair).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    let config = LspiConfig::default().with_solver(LspiSolver::Krylov);
    let mut corpus = LspiCorpus::collect(
        &sys,
        &UniformRandomPolicy::new(vec![2; n]).unwrap(),
        PROTOCOL_EPISODES_PER_AGENT * n,
        PROTOCOL_EPISODE_LENGTH,
        &q,
        &config,
        &mut stream_rng(1, 0),
    )
    .unwrap();
    group.bench_function(format!("ring/{n}"), |b| {
        b.iter(|| {
            let mut q = q.clone();
            black_box(lspi_corpus(&mut q, &mut corpus, &config).unwrap())
        })
    });
    group.finish();
}

fn online_benches(c: &mut Criterion) {
    let mut group = c.benchmark_group("qlearning");
    for n in [100, 500] {
        let (sys, q) = setup_q(Topology::Ring { n });
        let cfg = QLearningConfig::default()
            .with_episodes_per_agent(1)
            .with_episode_length(10)
            .with_exploration(Exploration {
                start: 0.1,
                end: 0.1,
                decay_fraction: 0.5,
            });
        group.throughput(Throughput::Elements((n * 10) as u64));
        let mut rng = stream_rng(2, 0);
        // The copy of the untrained Q-function is made outside the timed routine.
        group.bench_function(format!("ring/{n}"), |b| {
            b.iter_batched_ref(
                || q.clone(),
                |q| black_box(coordinated_q_learning(&sys, q, &cfg, &mut rng).unwrap()),
                BatchSize::LargeInput,
            )
        });
        // The paper's team TD error (`QCredit::Team`, the default before local credit): the
        // cost of the local errors' per-block values is the difference.
        let team = cfg.clone().with_credit(QCredit::Team);
        group.bench_function(format!("ring/{n}/team"), |b| {
            b.iter_batched_ref(
                || q.clone(),
                |q| black_box(coordinated_q_learning(&sys, q, &team, &mut rng).unwrap()),
                BatchSize::LargeInput,
            )
        });
        // The basis the `sysadmin` example trains Q-learning on: pair, one-hot indicators.
        let mdp = sys.to_factored_mdp().unwrap();
        let hot = LinearQFunction::new(
            sysadmin_basis_coded(&sys, &mdp, SysAdminBasis::Pair, IndicatorCoding::OneHot).unwrap(),
            &PlanOptions::default(),
        )
        .unwrap();
        group.bench_function(format!("ring/{n}/one-hot"), |b| {
            b.iter_batched_ref(
                || hot.clone(),
                |q| black_box(coordinated_q_learning(&sys, q, &cfg, &mut rng).unwrap()),
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
    let mut group = c.benchmark_group("policy_gradient");
    group.sample_size(10);
    for n in [100, 500] {
        let (sys, q) = setup_q(Topology::Ring { n });
        let cfg = PolicyGradientConfig::default()
            .with_iterations(1)
            .with_episodes_per_iteration(2)
            .with_episode_length(10);
        group.throughput(Throughput::Elements(20));
        let mut rng = stream_rng(3, 0);
        group.bench_function(format!("ring/{n}"), |b| {
            b.iter_batched_ref(
                || q.clone(),
                |q| black_box(policy_gradient(&sys, q, &cfg, &mut rng).unwrap()),
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, lspi_benches, online_benches);
criterion_main!(benches);
