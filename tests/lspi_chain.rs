//! LSPI on the chain walk of Lagoudakis & Parr (2003, Section 9.1), built by the test as a
//! factored MDP with one agent: the two stop rules, LSPI written from public pieces, the exact
//! optimum, and typed errors.
//!
//! The chain: 20 states, actions L and R that move in the intended direction w.p. 0.9 and the
//! other way w.p. 0.1 (the ends are walls), reward 1 in the paper's states 1 and 20 (0 and 19
//! here, 0-based), γ = 0.9. Samples come from the uniformly random policy. Bases: tabular
//! (one indicator per (state, action)), the paper's polynomial basis (1, s, …, s⁴ per action)
//! and its RBF basis (per action a constant and 5 Gaussians centred every 4 states, width 8).

use coordinated_rl::Error;
use coordinated_rl::basis::Basis;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::learn::lspi::{
    LspiConfig, LspiReport, LspiStop, LspiStopRule, LstdqSystem, Ridge, lspi,
};
use coordinated_rl::mdp::{
    AgentId, ExactConfig, ExactSolver, FactoredMdp, FactoredMdpBuilder, SampleCorpus, StateVar,
    UniformRandomPolicy, collect_samples,
};
use coordinated_rl::qfunction::LinearQFunction;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

const STATES: usize = 20;
const GAMMA: f64 = 0.9;

struct Chain {
    mdp: FactoredMdp,
    x: StateVar,
    me: AgentId,
}

fn chain() -> Chain {
    let mut b = FactoredMdpBuilder::new(GAMMA);
    let x = b.add_state_var("position", STATES);
    let me = b.add_agent("walker", 2);
    b.set_transition_fn(x, vec![x], vec![me], |s, a, row| {
        let left = s[0].saturating_sub(1);
        let right = (s[0] + 1).min(STATES - 1);
        let (go, slip) = if a[0] == 0 {
            (left, right)
        } else {
            (right, left)
        };
        row[go] += 0.9;
        row[slip] += 0.1;
    })
    .unwrap();
    let reward = (0..STATES)
        .map(|s| if s == 0 || s == STATES - 1 { 1.0 } else { 0.0 })
        .collect();
    b.add_reward(me, vec![x], vec![], reward);
    // Episodes start in the middle so that a random walk of a few hundred steps covers the chain.
    b.set_initial_state(vec![STATES / 2 - 1]);
    Chain {
        mdp: b.build().unwrap(),
        x,
        me,
    }
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Tabular,
    Polynomial,
    Rbf,
}

/// Per (state, action) the features of one action's segment; the other segment is zero.
fn segmented(per_action: usize, f: impl Fn(usize) -> Vec<f64>) -> Vec<f64> {
    let mut values = Vec::with_capacity(STATES * 2 * 2 * per_action);
    for s in 0..STATES {
        for a in 0..2 {
            let phi = f(s);
            for seg in 0..2 {
                if seg == a {
                    values.extend_from_slice(&phi);
                } else {
                    values.extend(std::iter::repeat_n(0.0, per_action));
                }
            }
        }
    }
    values
}

fn q_function(c: &Chain, kind: Kind) -> LinearQFunction {
    let mut basis = Basis::for_mdp(&c.mdp);
    match kind {
        Kind::Tabular => {
            basis
                .add_indicator("table", c.me, vec![c.x], vec![c.me])
                .unwrap();
        }
        Kind::Polynomial => {
            // The paper's powers of the 1-based state, rescaled to (0, 1] (same span, better
            // conditioned).
            let values = segmented(5, |s| {
                let t = (s + 1) as f64 / STATES as f64;
                (0..5).map(|i| t.powi(i)).collect()
            });
            basis
                .add_tables("polynomial", c.me, vec![c.x], vec![c.me], 10, values)
                .unwrap();
        }
        Kind::Rbf => {
            let values = segmented(6, |s| {
                let s1 = (s + 1) as f64;
                let mut phi: Vec<f64> = (0..5)
                    .map(|i| {
                        let centre = (4 * i + 1) as f64;
                        (-((s1 - centre) / 8.0).powi(2)).exp()
                    })
                    .collect();
                phi.push(1.0);
                phi
            });
            basis
                .add_tables("rbf", c.me, vec![c.x], vec![c.me], 12, values)
                .unwrap();
        }
    }
    LinearQFunction::new(basis, &PlanOptions::default()).unwrap()
}

fn corpus(c: &Chain, seed: u64) -> SampleCorpus<Vec<usize>> {
    let pi = UniformRandomPolicy::new(vec![2]).unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    collect_samples(&c.mdp, &pi, 10, 500, &mut rng).unwrap()
}

fn config(rule: LspiStopRule) -> LspiConfig {
    // The plain algorithm, which the hand-written loops below reproduce.
    LspiConfig::without_safeguards()
        .with_discount(GAMMA)
        .with_max_iterations(50)
        // The paper solves without a ridge; every (state, action) is visited.
        .with_ridge(0.0)
        .with_stop_rule(rule)
}

fn greedy_policy(q: &LinearQFunction) -> Vec<usize> {
    let mut ws = q.workspace();
    (0..STATES)
        .map(|s| {
            q.greedy(&mut ws, &[s]).unwrap();
            ws.action()[0]
        })
        .collect()
}

/// Number of states where `policy` is not optimal, Q*(s, π(s)) < V*(s) (robust to ties).
fn suboptimal_states(c: &Chain, policy: &[usize]) -> usize {
    let solver = ExactSolver::new(&c.mdp, ExactConfig::default()).unwrap();
    let v = solver.solve().unwrap().values;
    let q = solver.q_values(&v).unwrap();
    let na = solver.space().num_joint_actions();
    (0..STATES)
        .filter(|&s| {
            let i = solver.space().state_index(&[s]).unwrap();
            let ja = solver.space().joint_action_index(&[policy[s]]).unwrap();
            q[i * na + ja] < v[i] - 1e-6
        })
        .count()
}

fn run(
    c: &Chain,
    kind: Kind,
    data: &SampleCorpus<Vec<usize>>,
    rule: LspiStopRule,
) -> (LspiReport, LinearQFunction) {
    let mut q = q_function(c, kind);
    let report = lspi(&mut q, data, &config(rule)).unwrap();
    (report, q)
}

/// The classic rule runs the iteration whose policy is unchanged; it solves the same system,
/// so the weights are bit-identical and it reports exactly one more iteration. The learned
/// policy is compared with the exact optimum.
#[test]
fn classic_rule_runs_one_more_iteration_and_ends_with_the_same_weights() {
    let c = chain();
    let mut stable_runs = 0;
    for kind in [Kind::Tabular, Kind::Polynomial, Kind::Rbf] {
        for seed in 0..5 {
            let data = corpus(&c, seed);
            let (today, q_today) = run(&c, kind, &data, LspiStopRule::StableOrRelative);
            let (classic, q_classic) = run(&c, kind, &data, LspiStopRule::Classic);
            eprintln!(
                "{kind:?} seed {seed}: default rule {} iterations ({:?}), classic {} ({:?}); \
                 suboptimal states: {}",
                today.num_iterations(),
                today.stop,
                classic.num_iterations(),
                classic.stop,
                suboptimal_states(&c, &greedy_policy(&q_today)),
            );

            assert_eq!(today.stop_rule, LspiStopRule::StableOrRelative);
            assert_eq!(classic.stop_rule, LspiStopRule::Classic);
            // The iterations both rules ran are the same computation.
            for (a, b) in today.iterations.iter().zip(&classic.iterations) {
                assert_eq!(a, b);
            }
            if today.stop == LspiStop::PolicyStable {
                stable_runs += 1;
                assert_eq!(classic.num_iterations(), today.num_iterations() + 1);
                assert_eq!(classic.stop, LspiStop::WeightsConverged);
                let last = classic.iterations.last().unwrap();
                assert_eq!(last.greedy_changes, 0);
                assert_eq!(last.weight_change, 0.0);
                let bits = |w: &[f64]| w.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(q_today.weights()), bits(q_classic.weights()));
                assert_eq!(today.final_weights(), classic.final_weights());
            }
            // Tabular and polynomial LSPI find the optimal policy (L in states 0..9, R in
            // 10..19); the RBF basis misses it by at most two states next to the middle.
            let wrong = suboptimal_states(&c, &greedy_policy(&q_today));
            match kind {
                Kind::Tabular | Kind::Polynomial => assert_eq!(wrong, 0, "{kind:?} seed {seed}"),
                Kind::Rbf => assert!(wrong <= 2, "seed {seed}: {wrong}"),
            }
            assert_eq!(greedy_policy(&q_today), greedy_policy(&q_classic));
        }
    }
    assert!(
        stable_runs >= 10,
        "only {stable_runs} runs stopped with PolicyStable"
    );
}

/// LSPI written from the public pieces (accumulate for the greedy policy of the current
/// weights, solve, set the weights) gives the same iterations as `lspi` with the classic rule.
/// `lspi` updates A incrementally, the hand loop re-accumulates it: equal up to rounding.
#[test]
fn lspi_from_public_pieces_matches_lspi() {
    let c = chain();
    for kind in [Kind::Tabular, Kind::Rbf] {
        let data = corpus(&c, 11);
        let cfg = config(LspiStopRule::Classic).with_ridge(1e-3);
        let mut q_lspi = q_function(&c, kind);
        let report = lspi(&mut q_lspi, &data, &cfg).unwrap();

        let mut q = q_function(&c, kind);
        let mut iterations = 0;
        for _ in 0..cfg.max_iterations {
            let system = LstdqSystem::accumulate(&q, data.samples(), GAMMA).unwrap();
            assert_eq!(system.num_samples(), data.len());
            let sol = system.solve(Ridge::Relative(cfg.ridge)).unwrap();
            let change = sol
                .weights
                .iter()
                .zip(q.weights())
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt();
            q.set_weights(&sol.weights).unwrap();
            let reference = &report.iterations[iterations];
            let scale = 1.0 + reference.weights.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for (a, b) in sol.weights.iter().zip(&reference.weights) {
                assert!((a - b).abs() <= 1e-8 * scale, "{kind:?}: {a} vs {b}");
            }
            assert!((sol.residual - reference.residual).abs() < 1e-8);
            iterations += 1;
            if change <= cfg.weight_tolerance {
                break;
            }
        }
        assert_eq!(iterations, report.num_iterations(), "{kind:?}");
        assert_eq!(greedy_policy(&q), greedy_policy(&q_lspi));
    }
}

/// The relative ridge is the mean |A_ii| times r, as documented, and `lspi` uses it: one
/// iteration of `lspi` equals one explicit solve with that λ.
#[test]
fn one_lspi_iteration_is_one_explicit_solve() {
    let c = chain();
    let data = corpus(&c, 4);
    let q0 = q_function(&c, Kind::Polynomial);
    let system = LstdqSystem::accumulate(&q0, data.samples(), GAMMA).unwrap();
    let k = system.num_features();
    let mean_diag = (0..k)
        .map(|i| system.matrix()[i * k + i].abs())
        .sum::<f64>()
        / k as f64;
    let rel = system.solve(Ridge::Relative(0.05)).unwrap();
    assert_eq!(rel.ridge, 0.05 * mean_diag);
    let abs = system.solve(Ridge::Absolute(0.05 * mean_diag)).unwrap();
    assert_eq!(rel.weights, abs.weights);
    // Independent check of (A + λI) w = b.
    for i in 0..k {
        let row = &system.matrix()[i * k..(i + 1) * k];
        let lhs: f64 = row
            .iter()
            .zip(&rel.weights)
            .map(|(a, w)| a * w)
            .sum::<f64>()
            + rel.ridge * rel.weights[i];
        assert!((lhs - system.vector()[i]).abs() < 1e-8 * (1.0 + system.vector()[i].abs()));
    }
    let mut q = q0.clone();
    let cfg = config(LspiStopRule::Classic)
        .with_max_iterations(1)
        .with_ridge(0.05);
    let report = lspi(&mut q, &data, &cfg).unwrap();
    assert_eq!(report.stop, LspiStop::MaxIterations);
    for (a, b) in q.weights().iter().zip(&rel.weights) {
        assert!((a - b).abs() <= 1e-9 * (1.0 + b.abs()));
    }
}

#[test]
fn bad_data_gets_typed_errors() {
    let c = chain();
    let mut q = q_function(&c, Kind::Tabular);
    assert!(matches!(
        lspi(
            &mut q,
            &SampleCorpus::<Vec<usize>>::new(),
            &config(LspiStopRule::Classic)
        ),
        Err(Error::EmptyCorpus { .. })
    ));
    let mut data = corpus(&c, 1);
    let mut bad = data.samples()[3].clone();
    bad.rewards[0] = f64::NAN;
    data.push(bad);
    match lspi(&mut q, &data, &config(LspiStopRule::Classic)) {
        Err(Error::Diverged { learner, at, .. }) => {
            assert_eq!(learner, "LSPI");
            assert_eq!(at, "iteration 1");
        }
        other => panic!("{other:?}"),
    }
    // A feature never active (state 19 never visited under action R) leaves A singular
    // without a ridge.
    let data = corpus(&c, 1);
    let mut kept = SampleCorpus::new();
    for s in data.iter() {
        if !(s.state[0] == STATES - 1 && s.joint_action[0] == 1) {
            kept.push(s.clone());
        }
    }
    let mut q = q_function(&c, Kind::Tabular);
    assert!(matches!(
        lspi(&mut q, &kept, &config(LspiStopRule::Classic)),
        Err(Error::Singular { .. })
    ));
    let with_ridge = config(LspiStopRule::Classic).with_ridge(1e-2);
    assert!(lspi(&mut q, &kept, &with_ridge).is_ok());
}
