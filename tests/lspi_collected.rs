//! `lspi_collected`, the one place where "stream the samples into the feature tape or hold
//! them as vectors" is decided: it picks the solver `LspiConfig::method_for` names, and gives
//! the weights of the two-step calls (collect vectors, then `lspi`) bit for bit, streamed or
//! not, on a model the test builds and on SysAdmin.

mod common;

use common::models::chorded_ring;
use coordinated_rl::basis::{BasisKind, local_basis};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::eval::stream_rng;
use coordinated_rl::learn::lspi::{
    KRYLOV_MIN_FEATURES, LspiConfig, LspiMethod, LspiSolver, lspi, lspi_collected,
};
use coordinated_rl::mdp::{FactoredMdp, UniformRandomPolicy, collect_samples};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::qfunction::LinearQFunction;
use coordinated_rl::{Error, SysAdmin, SysAdminParams, Topology};

fn fresh(mdp: &FactoredMdp, kind: BasisKind) -> LinearQFunction {
    LinearQFunction::new(local_basis(mdp, kind).unwrap(), &PlanOptions::default()).unwrap()
}

/// The two-step reference: collect the samples as vectors, then `lspi` (which makes its own
/// solver choice from the corpus; on the Krylov path it stores the vectors as a tape, so the
/// streamed tape of `lspi_collected` is compared with the stored one).
fn reference(
    mdp: &FactoredMdp,
    kind: BasisKind,
    episodes: usize,
    config: &LspiConfig,
    seed: u64,
) -> (Vec<f64>, LspiMethod) {
    let policy = UniformRandomPolicy::new(mdp.action_counts().to_vec()).unwrap();
    let mut q = fresh(mdp, kind);
    let data = collect_samples(mdp, &policy, episodes, 15, &mut stream_rng(seed, 0)).unwrap();
    let report = lspi(&mut q, &data, config).unwrap();
    (q.weights().to_vec(), report.solver)
}

#[test]
fn collected_lspi_equals_the_two_step_calls_for_each_solver() {
    let mdp = chorded_ring(5);
    for solver in [LspiSolver::Auto, LspiSolver::Dense, LspiSolver::Krylov] {
        let config = LspiConfig::default()
            .with_discount(mdp.discount())
            .with_solver(solver);
        let (want, method) = reference(&mdp, BasisKind::Pair, 100, &config, 3);
        let mut q = fresh(&mdp, BasisKind::Pair);
        let policy = UniformRandomPolicy::new(mdp.action_counts().to_vec()).unwrap();
        let run = lspi_collected(
            &mdp,
            &policy,
            100,
            15,
            &mut q,
            &config,
            &mut stream_rng(3, 0),
        )
        .unwrap();
        assert_eq!(run.samples, 1_500);
        assert_eq!(run.report.solver, method, "{solver:?}");
        assert_eq!(q.weights(), &want[..], "{solver:?}");
        let expected = match solver {
            LspiSolver::Krylov => LspiMethod::Krylov,
            // Few features: Auto is the dense solver.
            _ => LspiMethod::Dense,
        };
        assert_eq!(method, expected);
    }
}

/// Above the feature threshold Auto streams (the matrix-free solver), and the result is the
/// stored-vector Krylov run's; a cap the dense systems exceed also sends Auto to Krylov, and a
/// cap nothing fits is refused before collecting.
#[test]
fn auto_streams_above_the_threshold_and_under_a_tight_cap() {
    let sys = SysAdmin::new(Topology::Ring { n: 50 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let q0 = fresh(&mdp, BasisKind::Pair);
    assert!(q0.num_features() >= KRYLOV_MIN_FEATURES);
    let config = LspiConfig::default()
        .with_discount(mdp.discount())
        .with_max_iterations(2);
    assert_eq!(config.method_for(&q0, 3_000), LspiMethod::Krylov);
    let (want, method) = reference(&mdp, BasisKind::Pair, 200, &config, 5);
    assert_eq!(method, LspiMethod::Krylov);
    let mut q = q0.clone();
    let policy = UniformRandomPolicy::new(vec![2; 50]).unwrap();
    let run = lspi_collected(
        &mdp,
        &policy,
        200,
        15,
        &mut q,
        &config,
        &mut stream_rng(5, 0),
    )
    .unwrap();
    assert_eq!(run.report.solver, LspiMethod::Krylov);
    assert_eq!(q.weights(), &want[..]);

    // The single basis is below the threshold: dense, unless the cap is too small for it.
    let single = fresh(&mdp, BasisKind::Single);
    assert!(single.num_features() < KRYLOV_MIN_FEATURES);
    assert_eq!(config.method_for(&single, 3_000), LspiMethod::Dense);
    let tight = config.clone().with_memory_cap(
        MemoryCap::from_bytes((8 * single.num_features() * single.num_features()) as u64).unwrap(),
    );
    assert_eq!(tight.method_for(&single, 3_000), LspiMethod::Krylov);
    let none = config.with_memory_cap(MemoryCap::from_bytes(1_000).unwrap());
    let mut q = single.clone();
    assert!(matches!(
        lspi_collected(&mdp, &policy, 200, 15, &mut q, &none, &mut stream_rng(5, 0)),
        Err(Error::ResourceLimit { .. })
    ));
    assert_eq!(
        q.weights(),
        single.weights(),
        "a refused run leaves the weights"
    );
    // A discount other than the model's is refused (before collecting).
    let other = LspiConfig::default().with_discount(0.5);
    assert!(matches!(
        lspi_collected(
            &mdp,
            &policy,
            200,
            15,
            &mut q,
            &other,
            &mut stream_rng(5, 0)
        ),
        Err(Error::DiscountMismatch { .. })
    ));
}
