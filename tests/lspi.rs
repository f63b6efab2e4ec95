//! Multiagent LSPI: quality against the exact optimum on small SysAdmin networks, additivity of
//! the LSTDQ system, determinism whatever the thread count, and the two stop rules on the
//! figures' setting.

use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis};
use coordinated_rl::eval::{collect_protocol_samples, stream_rng};
use coordinated_rl::learn::lspi::{LspiConfig, LspiStop, LspiStopRule, LstdqSystem, lspi};
use coordinated_rl::mdp::{ExactConfig, ExactSolver, SampleCorpus};
use coordinated_rl::qfunction::LinearQFunction;
use coordinated_rl::{SysAdmin, SysAdminParams, Topology};

fn setup(topology: Topology, kind: SysAdminBasis) -> (SysAdmin, LinearQFunction) {
    let sys = SysAdmin::new(topology, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let basis = sysadmin_basis(&sys, &mdp, kind).unwrap();
    (
        sys,
        LinearQFunction::new(basis, &PlanOptions::default()).unwrap(),
    )
}

fn corpus(sys: &SysAdmin, seed: u64) -> SampleCorpus<Vec<usize>> {
    collect_protocol_samples(sys, &mut stream_rng(seed, 0)).unwrap()
}

/// The spec's protocol on n = 3: the pair-basis LSPI policy reaches at least 97% of V* per
/// agent, averaged over 10 sample sets (exact policy evaluation, infinite horizon).
#[test]
fn lspi_is_near_optimal_on_three_machines() {
    for topology in [
        Topology::Star { n: 3 },
        Topology::Ring { n: 3 },
        Topology::Chain { n: 3 },
    ] {
        let (sys, q0) = setup(topology.clone(), SysAdminBasis::Pair);
        let mdp = sys.to_factored_mdp().unwrap();
        let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
        let x0 = solver.space().state_index(&sys.initial_state()).unwrap();
        let v_star = solver.solve().unwrap().values[x0];
        let mut ratios = Vec::new();
        for set in 0..10 {
            let mut q = q0.clone();
            lspi(&mut q, &corpus(&sys, set), &LspiConfig::default()).unwrap();
            let mut ws = q.workspace();
            let v = solver
                .evaluate_policy(|x, a| {
                    q.greedy(&mut ws, x).unwrap();
                    a.copy_from_slice(ws.action());
                })
                .unwrap()
                .values[x0];
            ratios.push(v / v_star);
        }
        let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
        eprintln!("{topology:?}: LSPI pair / V* = {mean:.4} ({ratios:.3?})");
        assert!(mean >= 0.97, "{topology:?}: {mean}");
    }
}

#[test]
fn lstdq_is_additive_over_corpora() {
    let (sys, mut q) = setup(Topology::Ring { n: 4 }, SysAdminBasis::Pair);
    // A non-trivial policy: the weights after one LSPI iteration.
    let c1 = corpus(&sys, 1);
    let cfg = LspiConfig::default().with_max_iterations(1);
    lspi(&mut q, &c1, &cfg).unwrap();
    let c2 = corpus(&sys, 2);
    let mut merged = c1.clone();
    merged.extend(c2.clone());
    let whole = LstdqSystem::accumulate(&q, merged.samples(), 0.95).unwrap();
    let mut sum = LstdqSystem::accumulate(&q, c1.samples(), 0.95).unwrap();
    sum.add(&LstdqSystem::accumulate(&q, c2.samples(), 0.95).unwrap())
        .unwrap();
    assert_eq!(sum.num_samples(), whole.num_samples());
    let close = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-9 * (1.0 + x.abs().max(y.abs())))
    };
    assert!(close(sum.matrix(), whole.matrix()));
    assert!(close(sum.vector(), whole.vector()));
}

#[test]
fn lspi_is_deterministic_across_thread_counts() {
    let (sys, q0) = setup(Topology::Star { n: 6 }, SysAdminBasis::Pair);
    let data = corpus(&sys, 3);
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut q = q0.clone();
            let report = lspi(&mut q, &data, &LspiConfig::default()).unwrap();
            (q.weights().to_vec(), report.iterations.len())
        })
    };
    let (w1, i1) = run(1);
    let (w2, i2) = run(2);
    assert_eq!(i1, i2);
    assert!(w1.iter().zip(&w2).all(|(a, b)| a.to_bits() == b.to_bits()));
}

/// The figures run `lspi` with the default config. Switching to the classic stop rule would
/// change nothing when the default rule stops with `PolicyStable` (the extra iteration solves
/// the same system: bit-identical weights, one more iteration), but a run that stops on the
/// relative weight test may continue under the absolute one: the default stays.
#[test]
fn stop_rules_on_the_figure_setting() {
    let mut stable = 0;
    for (topology, kind) in [
        (Topology::Star { n: 3 }, SysAdminBasis::Single),
        (Topology::Star { n: 4 }, SysAdminBasis::Pair),
        (Topology::Ring { n: 4 }, SysAdminBasis::Pair),
    ] {
        let (sys, q0) = setup(topology.clone(), kind);
        for set in 0..3 {
            let data = corpus(&sys, set);
            let mut q_default = q0.clone();
            let default = lspi(&mut q_default, &data, &LspiConfig::default()).unwrap();
            let mut q_classic = q0.clone();
            let classic_cfg = LspiConfig::default().with_stop_rule(LspiStopRule::Classic);
            let classic = lspi(&mut q_classic, &data, &classic_cfg).unwrap();
            eprintln!(
                "{topology:?} {kind:?} set {set}: default {} iterations ({:?}), classic {} ({:?})",
                default.num_iterations(),
                default.stop,
                classic.num_iterations(),
                classic.stop
            );
            for (a, b) in default.iterations.iter().zip(&classic.iterations) {
                assert_eq!(a, b);
            }
            if default.stop == LspiStop::PolicyStable {
                stable += 1;
                assert_eq!(classic.num_iterations(), default.num_iterations() + 1);
                assert_eq!(classic.iterations.last().unwrap().weight_change, 0.0);
                assert!(
                    q_default
                        .weights()
                        .iter()
                        .zip(q_classic.weights())
                        .all(|(a, b)| a.to_bits() == b.to_bits())
                );
            }
        }
    }
    assert!(stable > 0, "no run stopped with PolicyStable");
}
