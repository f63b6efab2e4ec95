//! The matrix-free Krylov LSTDQ solver against the dense one: same greedy policy on the
//! corpus's states and weights within 1e-6 relative (n ≤ 100), the V* floor at n = 3, the
//! streamed corpus equal to the stored one, determinism whatever the thread count, memory
//! caps, and an unconverged solve reported rather than hidden.

use coordinated_rl::Error;
use coordinated_rl::basis::Basis;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis};
use coordinated_rl::eval::{
    PROTOCOL_EPISODE_LENGTH, PROTOCOL_EPISODES_PER_AGENT, collect_protocol_samples, stream_rng,
};
use coordinated_rl::learn::lspi::{
    LspiConfig, LspiCorpus, LspiMethod, LspiReport, LspiSolver, lspi, lspi_corpus,
};
use coordinated_rl::mdp::{
    ExactConfig, ExactSolver, FactoredMdpBuilder, SampleCorpus, UniformRandomPolicy,
    collect_samples,
};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::qfunction::LinearQFunction;
use coordinated_rl::{SysAdmin, SysAdminParams, Topology};

fn setup(topology: Topology) -> (SysAdmin, LinearQFunction, SampleCorpus<Vec<usize>>) {
    let sys = SysAdmin::new(topology, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let basis = sysadmin_basis(&sys, &mdp, SysAdminBasis::Pair).unwrap();
    let q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let data = collect_protocol_samples(&sys, &mut stream_rng(7, 0)).unwrap();
    (sys, q, data)
}

fn with(solver: LspiSolver) -> LspiConfig {
    LspiConfig::default().with_solver(solver)
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    d / n.max(f64::MIN_POSITIVE)
}

/// Greedy joint actions of `q` on every state and next state of the corpus.
fn greedy_on_corpus(q: &LinearQFunction, data: &SampleCorpus<Vec<usize>>) -> Vec<Vec<usize>> {
    let mut ws = q.workspace();
    let mut out = Vec::new();
    for s in data.samples() {
        for x in [&s.state, &s.next_state] {
            q.greedy(&mut ws, x).unwrap();
            out.push(ws.action().to_vec());
        }
    }
    out
}

/// The equivalence: on n ≤ 100 the two solvers end with the same greedy policy on the
/// corpus's states, iteration by iteration, and weights within 1e-6 relative at a Krylov
/// tolerance of 1e-10 (within 1e-4 at the default 1e-8, whose greedy policies are the same).
#[test]
fn krylov_matches_dense_on_small_rings_and_stars() {
    for topology in [
        Topology::Ring { n: 10 },
        Topology::Star { n: 6 },
        Topology::Ring { n: 30 },
    ] {
        let (_, q0, data) = setup(topology.clone());
        let mut qd = q0.clone();
        let rd = lspi(&mut qd, &data, &with(LspiSolver::Dense)).unwrap();
        assert_eq!(rd.solver, LspiMethod::Dense);
        for (tol, bound) in [
            (LspiConfig::default().krylov_tolerance, 1e-4),
            (1e-10, 1e-6),
        ] {
            let mut qk = q0.clone();
            let config = with(LspiSolver::Krylov)
                .with_krylov_tolerance(tol)
                .with_krylov_forcing(0.0);
            let rk = lspi(&mut qk, &data, &config).unwrap();
            assert_eq!(rk.solver, LspiMethod::Krylov);
            assert_eq!(rk.unconverged_solves, 0, "{topology:?}");
            assert_eq!(rd.num_iterations(), rk.num_iterations(), "{topology:?}");
            for (a, b) in rk.iterations.iter().zip(&rd.iterations) {
                assert_eq!(a.greedy_changes, b.greedy_changes, "{topology:?}");
                assert!(a.solve_converged && a.residual <= tol);
                let d = rel_diff(&a.weights, &b.weights);
                assert!(
                    d <= bound,
                    "{topology:?} at {tol:e}: weights differ by {d:e}"
                );
            }
            assert_eq!(rd.stop, rk.stop);
            assert_eq!(
                greedy_on_corpus(&qd, &data),
                greedy_on_corpus(&qk, &data),
                "{topology:?}"
            );
        }
        // The default, inexact early solves: another path, the same final greedy policy, and
        // a last solve at the full tolerance.
        let mut qf = q0.clone();
        let rf = lspi(&mut qf, &data, &with(LspiSolver::Krylov)).unwrap();
        let last = rf.iterations.last().unwrap();
        let tol = LspiConfig::default().krylov_tolerance;
        assert!(
            last.solve_tolerance == tol && last.residual <= tol,
            "{topology:?}"
        );
        assert_eq!(
            greedy_on_corpus(&qd, &data),
            greedy_on_corpus(&qf, &data),
            "{topology:?}"
        );
    }
}

/// The V* floor of the dense solver holds for the Krylov one (n = 3, 10 sample sets, exact
/// evaluation).
#[test]
fn krylov_is_near_optimal_on_three_machines() {
    let (sys, q0, _) = setup(Topology::Ring { n: 3 });
    let mdp = sys.to_factored_mdp().unwrap();
    let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
    let x0 = solver.space().state_index(&sys.initial_state()).unwrap();
    let v_star = solver.solve().unwrap().values[x0];
    let mut total = 0.0;
    for set in 0..10 {
        let data = collect_protocol_samples(&sys, &mut stream_rng(set, 0)).unwrap();
        let mut q = q0.clone();
        lspi(&mut q, &data, &with(LspiSolver::Krylov)).unwrap();
        let mut ws = q.workspace();
        let v = solver
            .evaluate_policy(|x, a| {
                q.greedy(&mut ws, x).unwrap();
                a.copy_from_slice(ws.action());
            })
            .unwrap()
            .values[x0];
        total += v / v_star;
    }
    assert!(total / 10.0 >= 0.97, "{}", total / 10.0);
}

/// Collecting straight into an [`LspiCorpus`] draws the same samples as `collect_samples`:
/// the reports agree exactly.
#[test]
fn streamed_corpus_equals_the_stored_one() {
    let (sys, q0, _) = setup(Topology::Ring { n: 8 });
    let config = with(LspiSolver::Krylov);
    let policy = UniformRandomPolicy::new(vec![2; 8]).unwrap();
    let episodes = PROTOCOL_EPISODES_PER_AGENT * 8;
    let data = collect_samples(
        &sys,
        &policy,
        episodes,
        PROTOCOL_EPISODE_LENGTH,
        &mut stream_rng(3, 0),
    )
    .unwrap();
    let mut streamed = LspiCorpus::collect(
        &sys,
        &policy,
        episodes,
        PROTOCOL_EPISODE_LENGTH,
        &q0,
        &config,
        &mut stream_rng(3, 0),
    )
    .unwrap();
    assert_eq!(streamed.len(), data.len());
    let (mut q1, mut q2) = (q0.clone(), q0.clone());
    let r1 = lspi(&mut q1, &data, &config).unwrap();
    let r2 = lspi_corpus(&mut q2, &mut streamed, &config).unwrap();
    assert_eq!(r1, r2);
}

fn run_in_pool(threads: usize, f: impl FnOnce() -> LspiReport + Send) -> LspiReport {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn krylov_is_deterministic_whatever_the_thread_count() {
    let (_, q0, data) = setup(Topology::Ring { n: 12 });
    let config = with(LspiSolver::Krylov);
    let one = run_in_pool(1, || lspi(&mut q0.clone(), &data, &config).unwrap());
    let two = run_in_pool(2, || lspi(&mut q0.clone(), &data, &config).unwrap());
    let three = run_in_pool(3, || lspi(&mut q0.clone(), &data, &config).unwrap());
    assert_eq!(one, two);
    assert_eq!(one, three);
}

/// A solve cut short is counted and flagged with its residual, never silent.
#[test]
fn an_unconverged_solve_is_reported() {
    let (_, q0, data) = setup(Topology::Ring { n: 6 });
    let config = with(LspiSolver::Krylov)
        .with_krylov_max_iterations(3)
        .with_max_iterations(2);
    let r = lspi(&mut q0.clone(), &data, &config).unwrap();
    assert!(r.unconverged_solves > 0);
    let it = &r.iterations[0];
    assert!(!it.solve_converged);
    assert_eq!(it.solver_iterations, 3);
    assert!(it.residual > config.krylov_tolerance);
}

#[test]
fn auto_picks_by_size_and_memory_and_caps_hold() {
    let (_, q0, data) = setup(Topology::Ring { n: 30 });
    // k = 391 < KRYLOV_MIN_FEATURES: dense.
    let r = lspi(&mut q0.clone(), &data, &LspiConfig::default()).unwrap();
    assert_eq!(r.solver, LspiMethod::Dense);
    // A cap below the dense systems (9 × 391² doubles ≈ 11 MB plus the actions) but above
    // the tape: Krylov.
    let tape = LspiCorpus::estimate(&q0, data.len(), &LspiConfig::default())
        .unwrap()
        .bytes();
    let cap = MemoryCap::from_bytes(tape as u64 + 100_000).unwrap();
    let r = lspi(
        &mut q0.clone(),
        &data,
        &LspiConfig::default().with_memory_cap(cap),
    )
    .unwrap();
    assert_eq!(r.solver, LspiMethod::Krylov);
    // Below both: refused before allocating, for either solver.
    let tiny = MemoryCap::from_bytes(1000).unwrap();
    for solver in [LspiSolver::Auto, LspiSolver::Dense, LspiSolver::Krylov] {
        let c = with(solver).with_memory_cap(tiny);
        assert!(
            matches!(
                lspi(&mut q0.clone(), &data, &c),
                Err(Error::ResourceLimit { .. })
            ),
            "{solver:?}"
        );
    }
}

#[test]
fn typed_errors_of_the_krylov_path() {
    // A custom block cannot be tabulated: Krylov refuses, Auto falls back to dense.
    let mut b = FactoredMdpBuilder::new(0.9);
    let x = b.add_state_var("x", 2);
    let me = b.add_agent("me", 2);
    b.set_transition_fn(x, vec![x], vec![me], |s, a, row| {
        row[(s[0] + a[0]) % 2] += 1.0;
    })
    .unwrap();
    b.add_reward(me, vec![x], vec![], vec![0.0, 1.0]);
    let mdp = b.build().unwrap();
    let mut basis = Basis::for_mdp(&mdp);
    basis
        .add_custom(
            "c",
            me,
            vec![x],
            vec![me],
            2,
            coordinated_rl::basis::CustomFeatures::new(|s, a, out| {
                out[0] = (s[0] + a[0]) as f64;
                out[1] = 1.0;
            }),
        )
        .unwrap();
    let q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let pi = UniformRandomPolicy::new(vec![2]).unwrap();
    let data = collect_samples(&mdp, &pi, 20, 10, &mut stream_rng(1, 0)).unwrap();
    let cfg = LspiConfig::default().with_discount(0.9);
    assert!(matches!(
        lspi(&mut q.clone(), &data, &cfg.clone().with_solver(LspiSolver::Krylov)),
        Err(Error::InvalidConfig { ref field, .. }) if field == "LspiConfig.solver"
    ));
    assert_eq!(
        lspi(&mut q.clone(), &data, &cfg).unwrap().solver,
        LspiMethod::Dense
    );

    // Non-finite rewards: Diverged; an empty corpus: EmptyCorpus; another basis: ShapeMismatch.
    let (_, q0, data) = setup(Topology::Ring { n: 4 });
    let mut samples = data.samples().to_vec();
    samples[5].rewards[0] = f64::NAN;
    let mut bad = SampleCorpus::from_samples(samples);
    bad.set_discount(data.discount());
    assert!(matches!(
        lspi(&mut q0.clone(), &bad, &with(LspiSolver::Krylov)),
        Err(Error::Diverged { .. })
    ));
    assert!(matches!(
        lspi(
            &mut q0.clone(),
            &SampleCorpus::<Vec<usize>>::new(),
            &with(LspiSolver::Krylov)
        ),
        Err(Error::EmptyCorpus { .. })
    ));
    let (_, q5, _) = setup(Topology::Ring { n: 5 });
    let mut stored = LspiCorpus::from_corpus(&q0, &data, &with(LspiSolver::Krylov)).unwrap();
    assert!(matches!(
        lspi_corpus(&mut q5.clone(), &mut stored, &with(LspiSolver::Krylov)),
        Err(Error::ShapeMismatch { .. })
    ));
    // The same number of features but other tables (other failure probabilities), or another
    // structure of the same size: refused too, not run on the stored rows (nor a panic).
    let params = SysAdminParams {
        p_fail_base: 0.1,
        ..SysAdminParams::default()
    };
    let sys2 = SysAdmin::new(Topology::Ring { n: 4 }, params).unwrap();
    let mdp2 = sys2.to_factored_mdp().unwrap();
    let basis2 = sysadmin_basis(&sys2, &mdp2, SysAdminBasis::Pair).unwrap();
    let q2 = LinearQFunction::new(basis2, &PlanOptions::default()).unwrap();
    assert_eq!(q2.num_features(), q0.num_features());
    let (_, qs, _) = setup(Topology::Star { n: 4 });
    for mut other in [q2, qs] {
        if other.num_features() != q0.num_features() {
            continue;
        }
        assert!(matches!(
            lspi_corpus(&mut other, &mut stored, &with(LspiSolver::Krylov)),
            Err(Error::ShapeMismatch { .. })
        ));
    }
    // The last allowed iteration solves exactly, whatever the forcing.
    let cfg = with(LspiSolver::Krylov)
        .with_max_iterations(2)
        .with_krylov_forcing(0.5);
    let r = lspi_corpus(&mut q0.clone(), &mut stored, &cfg).unwrap();
    let last = r.iterations.last().unwrap();
    assert_eq!(last.solve_tolerance, cfg.krylov_tolerance);
    assert!(r.iterations[0].solve_tolerance > cfg.krylov_tolerance);
    for bad in [
        LspiConfig::default().with_krylov_tolerance(0.0),
        LspiConfig::default().with_krylov_tolerance(f64::NAN),
        LspiConfig::default().with_krylov_restart(0),
        LspiConfig::default().with_krylov_max_iterations(0),
    ] {
        assert!(matches!(bad.validate(), Err(Error::InvalidConfig { .. })));
    }
}
