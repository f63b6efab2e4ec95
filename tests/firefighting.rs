//! FireFightingGraph against independent computations: the CPTs and rewards against the rules
//! of issue 12 written out again here, the dedicated simulator against the factored model
//! (trajectory by trajectory, and a chi-square test of its next levels against the rules), the
//! exact optimum against a plain value iteration over an explicitly enumerated model, and the
//! learning floors of issue 12 (exact evaluation of the greedy policies).
//!
//! `cargo test --release --test firefighting -- --nocapture` prints the measured values.

use coordinated_rl::basis::{BasisKind, IndicatorCoding, local_basis, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::firefighting::{
    ExactReference, FIGHT_LEFT, FIGHT_RIGHT, FireFightingGraph, FireFightingParams,
    FireFightingPolicy,
};
use coordinated_rl::env::firefighting::{firefighting_basis, firefighting_state_basis};
use coordinated_rl::eval::{collect_protocol_samples, stream_rng};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::lspi::{LspiConfig, lspi};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{
    ExactConfig, FactoredLocalView, FactoredMdp, LocalView, Policy, Simulator, StateVar,
};
use coordinated_rl::planning::{FactoredLp, LpConfig, local_state_basis, lp_q_function};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use coordinated_rl::rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
use coordinated_rl::{AgentId, Error};

/// Seeds of the learning floors (the issue asks for the mean over 10).
const SEEDS: u64 = 10;

fn ffg(n: usize, fire_levels: usize) -> FireFightingGraph {
    FireFightingGraph::new(
        n,
        FireFightingParams {
            fire_levels,
            ..FireFightingParams::default()
        },
    )
    .unwrap()
}

/// The rule of issue 12, item 1, written independently of the library: P(level' = v) for a
/// house at `level` with `k` agents fighting it, `burns` when an adjacent house has level > 0.
fn rule(nf: usize, level: usize, burns: bool, k: usize) -> Vec<f64> {
    let mut p = vec![0.0; nf];
    let higher = if level + 1 < nf { level + 1 } else { nf - 1 };
    let lower = if level > 0 { level - 1 } else { 0 };
    if k >= 2 {
        p[0] = 1.0;
    } else if k == 1 {
        if burns {
            p[lower] += 0.6;
            p[level] += 0.4;
        } else if level == 0 {
            p[0] = 1.0;
        } else {
            p[lower] = 1.0;
        }
    } else if burns {
        p[higher] += 0.8;
        p[level] += 0.2;
    } else if level == 0 {
        p[0] = 1.0;
    } else {
        p[higher] += 0.4;
        p[level] += 0.6;
    }
    p
}

/// (burns, k) of house h in (x, a), from the wording.
fn house_case(x: &[usize], a: &[usize], h: usize) -> (bool, usize) {
    let n = a.len();
    let burns = (h > 0 && x[h - 1] > 0) || (h < n && x[h + 1] > 0);
    let k = usize::from(h > 0 && a[h - 1] == 1) + usize::from(h < n && a[h] == 0);
    (burns, k)
}

/// P(x' | x, a) and −Σ_h E[level'_h], enumerated.
fn explicit_law(nf: usize, x: &[usize], a: &[usize]) -> (Vec<Vec<f64>>, f64) {
    let mut laws = Vec::new();
    let mut reward = 0.0;
    for h in 0..x.len() {
        let (burns, k) = house_case(x, a, h);
        let p = rule(nf, x[h], burns, k);
        reward -= p.iter().enumerate().map(|(v, q)| v as f64 * q).sum::<f64>();
        laws.push(p);
    }
    (laws, reward)
}

fn decode(mut index: usize, cards: &[usize]) -> Vec<usize> {
    let mut x = vec![0; cards.len()];
    for j in (0..cards.len()).rev() {
        x[j] = index % cards[j];
        index /= cards[j];
    }
    x
}

#[test]
fn cpts_follow_the_rules_for_every_parent_configuration() {
    for n in 1..=4 {
        for nf in [2, 3, 4] {
            let mdp = ffg(n, nf).to_factored_mdp().unwrap();
            assert_eq!(mdp.num_state_vars(), n + 1);
            assert_eq!(mdp.action_counts(), vec![2; n].as_slice());
            for h in 0..=n {
                let cpt = mdp.transition(StateVar::new(h)).unwrap();
                let sp: Vec<usize> = cpt.state_parents().iter().map(|v| v.index()).collect();
                let ap: Vec<usize> = cpt.agent_parents().iter().map(|a| a.index()).collect();
                assert_eq!(
                    sp,
                    (h.saturating_sub(1)..=(h + 1).min(n)).collect::<Vec<_>>()
                );
                let guards: Vec<usize> = (h.checked_sub(1).into_iter())
                    .chain((h < n).then_some(h))
                    .collect();
                assert_eq!(ap, guards);
                let mut parents = vec![0; sp.len() + ap.len()];
                for row in 0..cpt.num_rows() {
                    cpt.row_parents(row, &mut parents).unwrap();
                    // Rebuild a full (x, a) with these parent values, zeros elsewhere.
                    let mut x = vec![0; n + 1];
                    let mut a = vec![0; n];
                    for (j, &v) in sp.iter().enumerate() {
                        x[v] = parents[j];
                    }
                    for (j, &i) in ap.iter().enumerate() {
                        a[i] = parents[sp.len() + j];
                    }
                    let (burns, k) = house_case(&x, &a, h);
                    assert_eq!(
                        cpt.row(row).unwrap(),
                        rule(nf, x[h], burns, k).as_slice(),
                        "n {n}, N_f {nf}, house {h}, parents {parents:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn rewards_are_minus_expected_next_levels_shared_by_the_guards() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    for n in 1..=4 {
        let nf = 3;
        let mdp = ffg(n, nf).to_factored_mdp().unwrap();
        for _ in 0..200 {
            let x: Vec<usize> = (0..=n).map(|_| rng.random_range(0..nf)).collect();
            let a: Vec<usize> = (0..n).map(|_| rng.random_range(0..2)).collect();
            let (laws, total) = explicit_law(nf, &x, &a);
            assert!((mdp.reward(&x, &a).unwrap() - total).abs() < 1e-12);
            let mut per_agent = vec![0.0; n];
            mdp.agent_rewards(&x, &a, &mut per_agent).unwrap();
            for (i, got) in per_agent.iter().enumerate() {
                // Agent i owns houses i and i + 1, each whole when it is its only guard.
                let mut want = 0.0;
                for h in [i, i + 1] {
                    let guards = usize::from(h > 0) + usize::from(h < n);
                    let e: f64 = laws[h].iter().enumerate().map(|(v, q)| v as f64 * q).sum();
                    want -= e / guards as f64;
                }
                assert!((got - want).abs() < 1e-12, "n {n}, agent {i}");
            }
        }
    }
}

/// The dedicated simulator and the model's generic simulator, fed the same generator, walk the
/// same trajectories with the same rewards, for n on both sides of the simulator's batch of 64
/// houses and several N_f.
#[test]
fn simulator_walks_the_models_trajectories() {
    for (n, nf) in [(1, 3), (2, 2), (5, 3), (7, 5), (63, 3), (64, 3), (150, 4)] {
        let env = ffg(n, nf);
        let mdp = env.to_factored_mdp().unwrap();
        let mut r1 = Xoshiro256PlusPlus::seed_from_u64(n as u64);
        let mut r2 = r1.clone();
        let mut actions = Xoshiro256PlusPlus::seed_from_u64(99);
        let mut x = env.reset(&mut r1);
        assert_eq!(x, mdp.reset(&mut r2));
        let (mut nx, mut ny) = (x.clone(), x.clone());
        let (mut rx, mut ry) = (vec![0.0; n], vec![0.0; n]);
        for t in 0..300 {
            let a: Vec<usize> = (0..n).map(|_| actions.random_range(0..2)).collect();
            env.step_into(&x, &a, &mut nx, &mut rx, &mut r1).unwrap();
            mdp.step_into(&x, &a, &mut ny, &mut ry, &mut r2).unwrap();
            assert_eq!(nx, ny, "n {n}, N_f {nf}, step {t}");
            assert_eq!(rx, ry, "n {n}, N_f {nf}, step {t}");
            std::mem::swap(&mut x, &mut nx);
            // Restart now and then so that the burning states are visited too.
            if t % 20 == 19 {
                x = env.reset(&mut r1);
                assert_eq!(x, mdp.reset(&mut r2));
            }
        }
    }
}

/// Upper quantile of the chi-square distribution with `df` degrees of freedom at about
/// p = 10⁻⁶ (Wilson–Hilferty, z = 4.75).
fn chi2_critical(df: f64) -> f64 {
    let z = 4.75;
    let c = 2.0 / (9.0 * df);
    df * (1.0 - c + z * c.sqrt()).powi(3)
}

#[test]
fn simulator_next_levels_pass_a_chi_square_test_against_the_rules() {
    let n = 4;
    let nf = 3;
    let env = ffg(n, nf);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(2024);
    let mut pick = Xoshiro256PlusPlus::seed_from_u64(7);
    let draws = 4000;
    let (mut chi2, mut df) = (0.0, 0.0);
    let mut next = vec![0; n + 1];
    let mut rewards = vec![0.0; n];
    for _ in 0..30 {
        let x: Vec<usize> = (0..=n).map(|_| pick.random_range(0..nf)).collect();
        let a: Vec<usize> = (0..n).map(|_| pick.random_range(0..2)).collect();
        let (laws, _) = explicit_law(nf, &x, &a);
        let mut counts = vec![vec![0usize; nf]; n + 1];
        for _ in 0..draws {
            env.step_into(&x, &a, &mut next, &mut rewards, &mut rng)
                .unwrap();
            for (h, &v) in next.iter().enumerate() {
                counts[h][v] += 1;
            }
        }
        for h in 0..=n {
            let cells: Vec<usize> = (0..nf).filter(|&v| laws[h][v] > 0.0).collect();
            for v in 0..nf {
                if laws[h][v] == 0.0 {
                    assert_eq!(counts[h][v], 0, "impossible level drawn");
                }
            }
            for &v in &cells {
                let e = laws[h][v] * draws as f64;
                chi2 += (counts[h][v] as f64 - e).powi(2) / e;
            }
            df += (cells.len() - 1) as f64;
        }
    }
    assert!(df > 20.0);
    assert!(chi2 < chi2_critical(df), "chi2 {chi2:.1} with {df} df");
}

/// Plain value iteration over the explicitly enumerated model (transition laws from [`rule`]),
/// for V* and for the uniform random policy, per agent in expectation over the uniform initial
/// distribution.
fn independent_values(n: usize, nf: usize, gamma: f64) -> (f64, f64) {
    let cards = vec![nf; n + 1];
    let ns: usize = cards.iter().product();
    let na = 1usize << n;
    // P[s][a] as (s', p) lists, R[s][a].
    let mut model = Vec::with_capacity(ns);
    for s in 0..ns {
        let x = decode(s, &cards);
        let mut per_action = Vec::with_capacity(na);
        for ja in 0..na {
            let a = decode(ja, &vec![2; n]);
            let (laws, r) = explicit_law(nf, &x, &a);
            let mut next = Vec::new();
            for s2 in 0..ns {
                let y = decode(s2, &cards);
                let p: f64 = (0..=n).map(|h| laws[h][y[h]]).product();
                if p > 0.0 {
                    next.push((s2, p));
                }
            }
            per_action.push((r, next));
        }
        model.push(per_action);
    }
    let sweep = |v: &[f64], optimal: bool| -> Vec<f64> {
        model
            .iter()
            .map(|acts| {
                let q = acts.iter().map(|(r, next)| {
                    r + gamma * next.iter().map(|&(s2, p)| p * v[s2]).sum::<f64>()
                });
                if optimal {
                    q.fold(f64::NEG_INFINITY, f64::max)
                } else {
                    q.sum::<f64>() / na as f64
                }
            })
            .collect()
    };
    let mut out = [0.0; 2];
    for (slot, optimal) in [(0, true), (1, false)] {
        let mut v = vec![0.0; ns];
        // γ^2000 < 1e-44: far below the tolerance.
        for _ in 0..2000 {
            v = sweep(&v, optimal);
        }
        out[slot] = v.iter().sum::<f64>() / ns as f64 / n as f64;
    }
    (out[0], out[1])
}

#[test]
fn exact_optimum_matches_an_independent_value_iteration() {
    for (n, nf) in [(1, 3), (2, 3), (2, 2), (1, 4)] {
        let reference = ffg(n, nf).exact_reference(&ExactConfig::default()).unwrap();
        let (opt, random) = independent_values(n, nf, 0.95);
        assert!(
            (reference.optimal_per_agent() - opt).abs() < 1e-8,
            "n {n}: {} vs {opt}",
            reference.optimal_per_agent()
        );
        assert!((reference.random_per_agent() - random).abs() < 1e-8);
        assert!(opt > random);
        // The optimal policy, evaluated as a policy, has the optimal value.
        let table = reference
            .solver()
            .table_policy(&reference.solution().policy)
            .unwrap();
        assert!((reference.value_per_agent(&table).unwrap() - opt).abs() < 1e-8);
    }
}

/// A policy that fights at an invalid position, or fails, in every state.
struct BadPolicy {
    fail: bool,
}

impl Policy<Vec<usize>> for BadPolicy {
    fn act(
        &self,
        _state: &Vec<usize>,
        out: &mut [usize],
        _rng: &mut dyn coordinated_rl::rand::Rng,
    ) -> coordinated_rl::Result<()> {
        if self.fail {
            return Err(Error::EmptyCorpus { what: "bad policy" });
        }
        out.fill(7);
        Ok(())
    }
}

#[test]
fn exact_reference_refuses_invalid_actions_and_passes_errors_on() {
    let reference = ffg(2, 3).exact_reference(&ExactConfig::default()).unwrap();
    for horizon in [None, Some(10)] {
        let value = |p: &BadPolicy| match horizon {
            None => reference.value_per_agent(p),
            Some(h) => reference.value_per_agent_horizon(p, h),
        };
        assert!(matches!(
            value(&BadPolicy { fail: false }),
            Err(Error::InvalidAssignment { .. })
        ));
        assert!(matches!(
            value(&BadPolicy { fail: true }),
            Err(Error::EmptyCorpus { what: "bad policy" })
        ));
    }
}

#[test]
fn hotter_neighbour_policy() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let mut a = [9; 4];
    let pi = FireFightingPolicy::HotterNeighbour;
    pi.act(&vec![0, 0, 2, 1, 1], &mut a, &mut rng).unwrap();
    assert_eq!(a, [FIGHT_LEFT, FIGHT_RIGHT, FIGHT_LEFT, FIGHT_LEFT]);
    pi.act(&vec![1, 2, 2, 0, 2], &mut a, &mut rng).unwrap();
    assert_eq!(a, [FIGHT_RIGHT, FIGHT_LEFT, FIGHT_LEFT, FIGHT_RIGHT]);
    assert!(matches!(
        pi.act(&vec![0, 0, 0], &mut a, &mut rng),
        Err(Error::ShapeMismatch { .. })
    ));
    assert!(Policy::<Vec<usize>>::check_action_counts(&pi, &[2, 2]).is_ok());
    assert!(matches!(
        Policy::<Vec<usize>>::check_action_counts(&pi, &[2, 3]),
        Err(Error::ShapeMismatch { .. })
    ));
    // The random reference draws both actions.
    let mut seen = [0; 2];
    for _ in 0..100 {
        FireFightingPolicy::UniformRandom
            .act(&vec![0, 0, 0, 0, 0], &mut a, &mut rng)
            .unwrap();
        seen[a[0]] += 1;
    }
    assert!(seen[0] > 20 && seen[1] > 20);
}

#[test]
fn local_view_matches_the_generic_local_state() {
    let env = ffg(5, 3);
    let mdp = env.to_factored_mdp().unwrap();
    let generic = FactoredLocalView::new(&mdp).unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    for i in 0..5 {
        let vars: Vec<usize> = mdp
            .local_state_vars(AgentId::new(i))
            .iter()
            .map(|v| v.index())
            .collect();
        assert_eq!(vars, vec![i, i + 1]);
    }
    for _ in 0..100 {
        let x = env.reset(&mut rng);
        for i in 0..5 {
            let a = AgentId::new(i);
            assert_eq!(env.local_state(&x, a), generic.local_state(&x, a));
            assert!(
                env.local_state(&x, a).unwrap()
                    < LocalView::<Vec<usize>>::local_state_count(&env, a)
            );
        }
    }
    let nb = LocalView::<Vec<usize>>::neighbours(&env);
    for (i, list) in nb.iter().enumerate() {
        for j in list {
            assert!(nb[j.index()].contains(&AgentId::new(i)));
            assert!(generic.neighbours()[i].contains(j));
        }
    }
    assert_eq!(env.local_state(&vec![0; 5], AgentId::new(0)), None);
    assert_eq!(
        env.local_state(&vec![0, 0, 0, 0, 0, 3], AgentId::new(4)),
        None
    );
}

#[test]
fn bad_inputs_are_typed_errors() {
    let env = ffg(3, 3);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let mut next = vec![];
    let mut r = vec![0.0; 3];
    // Wrong lengths.
    for (x, a) in [
        (vec![0, 0, 0], vec![0, 0, 0]),
        (vec![0, 0, 0, 0], vec![0, 0]),
    ] {
        assert!(matches!(
            env.step_into(&x, &a, &mut next, &mut r, &mut rng),
            Err(Error::ShapeMismatch { .. })
        ));
    }
    assert!(matches!(
        env.step_into(&vec![0; 4], &[0, 0, 0], &mut next, &mut [0.0; 2], &mut rng),
        Err(Error::ShapeMismatch { .. })
    ));
    // Values outside their domains: which entry, which value, which cardinality.
    for (x, a, what, index, value, cardinality) in [
        (vec![0, 3, 0, 0], vec![0, 0, 0], "state", 1, 3, 3),
        (vec![0, 0, 0, 0], vec![0, 2, 0], "joint action", 1, 2, 2),
        (
            vec![0, 0, 0, usize::MAX],
            vec![0, 0, 0],
            "state",
            3,
            usize::MAX,
            3,
        ),
    ] {
        assert_eq!(
            env.step_into(&x, &a, &mut next, &mut r, &mut rng),
            Err(Error::InvalidAssignment {
                what: what.into(),
                index,
                value,
                cardinality
            })
        );
    }
    assert!(matches!(
        FireFightingParams::default().next_level_distribution(3, true, 0),
        Err(Error::InvalidAssignment { .. })
    ));
    // Too large for the exact solver: refused, not attempted.
    assert!(ffg(12, 3).exact_reference(&ExactConfig::default()).is_err());
}

/// The pair basis's state functions are linearly independent (with the constant), and the
/// generic pair basis coincides with the single one on this model.
#[test]
fn pair_basis_is_free_of_redundancy() {
    for n in 2..=3 {
        let env = ffg(n, 3);
        let mdp = env.to_factored_mdp().unwrap();
        let basis = firefighting_state_basis(&env, &mdp, BasisKind::Pair).unwrap();
        let k = basis.num_features();
        let cards = vec![3; n + 1];
        let ns: usize = cards.iter().product();
        // Feature j on every state, by unit weights.
        let mut rows: Vec<Vec<f64>> = Vec::with_capacity(k);
        for j in 0..k {
            let mut w = vec![0.0; k];
            w[j] = 1.0;
            rows.push(
                (0..ns)
                    .map(|s| basis.value(&w, &decode(s, &cards)).unwrap())
                    .collect(),
            );
        }
        assert_eq!(rank(rows), k, "n {n}");
        assert_eq!(
            local_basis(&mdp, BasisKind::Pair).unwrap().num_features(),
            firefighting_basis(&env, &mdp, BasisKind::Single)
                .unwrap()
                .num_features()
        );
    }
}

/// Rank by Gaussian elimination with partial pivoting.
fn rank(mut rows: Vec<Vec<f64>>) -> usize {
    let cols = rows.first().map_or(0, Vec::len);
    let mut r = 0;
    for c in 0..cols {
        let Some(p) =
            (r..rows.len()).max_by(|&a, &b| rows[a][c].abs().total_cmp(&rows[b][c].abs()))
        else {
            break;
        };
        if rows[p][c].abs() < 1e-9 {
            continue;
        }
        rows.swap(r, p);
        let pivot = rows[r].clone();
        for row in rows.iter_mut().skip(r + 1) {
            let f = row[c] / pivot[c];
            row.iter_mut().zip(&pivot).for_each(|(x, y)| *x -= f * y);
        }
        r += 1;
    }
    r
}

// ----- learning floors (issue 12): exact evaluation of the greedy policies -----

struct Setup {
    env: FireFightingGraph,
    mdp: FactoredMdp,
    reference: ExactReference,
}

fn setup(n: usize) -> Setup {
    let env = ffg(n, 3);
    let mdp = env.to_factored_mdp().unwrap();
    let reference = env.exact_reference(&ExactConfig::default()).unwrap();
    Setup {
        env,
        mdp,
        reference,
    }
}

/// LSPI with the FireFightingGraph pair basis on the spec's sample protocol, seed `seed`.
fn lspi_q(s: &Setup, seed: u64) -> LinearQFunction {
    let corpus = collect_protocol_samples(&s.env, &mut stream_rng(seed, 0)).unwrap();
    let mut q = LinearQFunction::new(
        firefighting_basis(&s.env, &s.mdp, BasisKind::Pair).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    lspi(&mut q, &corpus, &LspiConfig::default()).unwrap();
    q
}

fn q_of<P: Policy<Vec<usize>>>(s: &Setup, pi: &P) -> f64 {
    s.reference
        .share_of_optimum(s.reference.value_per_agent(pi).unwrap())
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn floor_lspi_pair_and_policy_gradient_seeded_from_it() {
    for n in 3..=5 {
        let s = setup(n);
        let (mut q_lspi, mut q_pg) = (Vec::new(), Vec::new());
        for seed in 0..SEEDS {
            let mut q = lspi_q(&s, seed);
            q_lspi.push(q_of(&s, &GreedyPolicy::new(&q)));
            policy_gradient(
                &s.env,
                &mut q,
                &PolicyGradientConfig::default(),
                &mut stream_rng(seed, 1),
            )
            .unwrap();
            q_pg.push(q_of(&s, &GreedyPolicy::new(&q)));
        }
        let (l, p) = (mean(&q_lspi), mean(&q_pg));
        println!(
            "n {n}: V* {:.4}, V_random {:.4}, hotter {:.4}; q(LSPI pair) {l:.4} (min {:.4}), q(PG from LSPI) {p:.4}",
            s.reference.optimal_per_agent(),
            s.reference.random_per_agent(),
            q_of(&s, &FireFightingPolicy::HotterNeighbour),
            q_lspi.iter().cloned().fold(f64::INFINITY, f64::min),
        );
        assert!(l >= 0.95, "n {n}: q(LSPI) = {l}");
        assert!(
            p >= l - 0.01,
            "n {n}: q(PG) = {p} < q(LSPI) − 0.01 = {}",
            l - 0.01
        );
    }
}

#[test]
fn floor_factored_lp() {
    for n in 3..=5 {
        let s = setup(n);
        // The single basis: the generic pair basis is the same on this model, and the
        // FireFightingGraph pair basis is no better for the LP and 10-30 times slower.
        let basis = local_state_basis(&s.mdp, BasisKind::Single).unwrap();
        let lp = FactoredLp::new(&s.mdp, &basis, &LpConfig::default())
            .unwrap()
            .solve()
            .unwrap();
        let q = lp_q_function(&s.mdp, &basis, &lp.weights, &PlanOptions::default()).unwrap();
        let share = q_of(&s, &GreedyPolicy::new(q));
        println!("n {n}: q(LP single) {share:.4}");
        assert!(share >= 0.95, "n {n}: q(LP) = {share}");
    }
}

#[test]
fn floor_dr_and_dvf() {
    for n in 3..=5 {
        let s = setup(n);
        for (name, scheme) in [
            ("DR", DistributedScheme::Reward),
            ("DVF", DistributedScheme::ValueFunction),
        ] {
            let shares: Vec<f64> = (0..SEEDS)
                .map(|seed| {
                    let rep = train_distributed(
                        &s.env,
                        &s.env,
                        scheme,
                        &DistributedConfig::default(),
                        &mut stream_rng(seed, 2),
                    )
                    .unwrap();
                    q_of(&s, &rep.policy)
                })
                .collect();
            let m = mean(&shares);
            println!("n {n}: q({name}) {m:.4}");
            assert!(m > 0.0, "n {n}: q({name}) = {m}");
        }
    }
}

/// Issue 12's Q-learning floor, with the defaults the examples use (the library's config and
/// the one-hot single basis).
#[test]
fn floor_coordinated_q_learning() {
    for n in 3..=5 {
        let s = setup(n);
        let shares: Vec<f64> = (0..SEEDS)
            .map(|seed| {
                let basis =
                    local_basis_coded(&s.mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
                let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
                coordinated_q_learning(
                    &s.env,
                    &mut q,
                    &QLearningConfig::default(),
                    &mut stream_rng(seed, 3),
                )
                .unwrap();
                q_of(&s, &GreedyPolicy::new(&q))
            })
            .collect();
        let m = mean(&shares);
        println!("n {n}: q(Q-learning) {m:.4}");
        assert!(m >= 0.90, "n {n}: q(Q-learning) = {m}");
    }
}

#[test]
fn reference_policies_order() {
    for n in 3..=5 {
        let s = setup(n);
        let hotter = s
            .reference
            .value_per_agent(&FireFightingPolicy::HotterNeighbour)
            .unwrap();
        assert!(s.reference.random_per_agent() < hotter);
        assert!(hotter <= s.reference.optimal_per_agent() + 1e-9);
        // The 100-step values bracket the same way and are close to the discounted ones.
        let h = s.reference.optimal_per_agent_horizon(100).unwrap();
        assert!((h - s.reference.optimal_per_agent()).abs() < 0.01 * h.abs() + 1e-9);
    }
}
