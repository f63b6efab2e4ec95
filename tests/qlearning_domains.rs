//! Coordinated Q-learning beyond SysAdmin: the floors of the issue "learners that work beyond
//! SysAdmin" with the defaults the examples use (the library's `QLearningConfig` and a one-hot
//! local basis), on SysAdmin and on a user-built fire-fighting line whose reward is paid on
//! the current fire level (the model on which the former defaults learned policies worse than
//! random). The FireFightingGraph floors are in `tests/firefighting.rs`. Greedy policies are
//! evaluated exactly; q = (V − V_random) / (V* − V_random), the share of the way from the
//! uniform random policy to the optimum.

mod common;

use common::ModelReference;
use coordinated_rl::basis::{BasisKind, IndicatorCoding, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis_coded};
use coordinated_rl::eval::stream_rng;
use coordinated_rl::learn::qlearning::{QCredit, QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{FactoredMdp, FactoredMdpBuilder, InitialDistribution, Simulator};
use coordinated_rl::qfunction::LocalCredit;
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use coordinated_rl::{Error, SysAdmin, SysAdminParams, Topology};

const SEEDS: u64 = 10;

/// Mean q over the seeds of Q-learning with the defaults from a fresh `q0` in `env`.
fn mean_share<E: Simulator<State = Vec<usize>>>(
    env: &E,
    r: &ModelReference,
    q0: &LinearQFunction,
) -> f64 {
    let shares: Vec<f64> = (0..SEEDS)
        .map(|seed| {
            let mut q = q0.clone();
            coordinated_q_learning(
                env,
                &mut q,
                &QLearningConfig::default(),
                &mut stream_rng(seed, 7),
            )
            .unwrap();
            r.share(r.value(&GreedyPolicy::new(&q)))
        })
        .collect();
    shares.iter().sum::<f64>() / shares.len() as f64
}

/// SysAdmin n = 3 (star, ring, chain): q ≥ 0.90 with the `sysadmin` example's Q-learning setup
/// (pair basis by default, one-hot indicators), and with the single basis.
#[test]
fn sysadmin_three_machines_floor() {
    for topology in [
        Topology::Star { n: 3 },
        Topology::Ring { n: 3 },
        Topology::Chain { n: 3 },
    ] {
        let sys = SysAdmin::new(topology.clone(), SysAdminParams::default()).unwrap();
        let mdp = sys.to_factored_mdp().unwrap();
        let r = ModelReference::new(&mdp);
        for kind in [SysAdminBasis::Pair, SysAdminBasis::Single] {
            let basis = sysadmin_basis_coded(&sys, &mdp, kind, IndicatorCoding::OneHot).unwrap();
            let q0 = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
            let m = mean_share(&sys, &r, &q0);
            println!("{topology:?} {kind:?}: q(Q-learning) {m:.4}");
            assert!(m >= 0.90, "{topology:?} {kind:?}: q = {m}");
        }
    }
}

/// A fire-fighting line built through the public API: n agents between n + 1 houses with fire
/// levels 0..=2 and the FireFightingGraph rules, but the reward −level paid on the *current*
/// level, owned by agent min(h, n − 1). The former Q-learning defaults learned policies three
/// times worse than random here.
fn current_level_fire_line(n: usize) -> FactoredMdp {
    let mut b = FactoredMdpBuilder::new(0.95);
    let houses: Vec<_> = (0..=n)
        .map(|h| b.add_state_var(format!("house{h}"), 3))
        .collect();
    let agents: Vec<_> = (0..n).map(|i| b.add_agent(format!("ff{i}"), 2)).collect();
    for h in 0..=n {
        let parents: Vec<_> = (h.saturating_sub(1)..=(h + 1).min(n))
            .map(|j| houses[j])
            .collect();
        let mine = usize::from(h > 0);
        let left = h.checked_sub(1).map(|j| agents[j]);
        let right = (h < n).then(|| agents[h]);
        let acting: Vec<_> = left.into_iter().chain(right).collect();
        let (has_left, has_right) = (left.is_some(), right.is_some());
        b.set_transition_fn(houses[h], parents, acting, move |x, a, row| {
            let level = x[mine];
            let burns = x.iter().enumerate().any(|(j, &v)| j != mine && v > 0);
            let k = usize::from(has_left && a[0] == 1)
                + usize::from(has_right && a[usize::from(has_left)] == 0);
            let (up, down) = ((level + 1).min(2), level.saturating_sub(1));
            match (k, burns, level) {
                (0, true, _) => {
                    row[up] += 0.8;
                    row[level] += 0.2;
                }
                (0 | 1, false, 0) => row[0] += 1.0,
                (0, false, _) => {
                    row[up] += 0.4;
                    row[level] += 0.6;
                }
                (1, true, _) => {
                    row[down] += 0.6;
                    row[level] += 0.4;
                }
                (1, false, _) => row[down] += 1.0,
                _ => row[0] += 1.0,
            }
        })
        .unwrap();
        b.add_reward(
            agents[h.min(n - 1)],
            vec![houses[h]],
            vec![],
            vec![0.0, -1.0, -2.0],
        );
    }
    b.set_initial_distribution(InitialDistribution::uniform(&vec![3; n + 1]));
    b.build().unwrap()
}

#[test]
fn current_level_fire_line_floor() {
    for n in [3, 4] {
        let mdp = current_level_fire_line(n);
        let r = ModelReference::new(&mdp);
        let basis = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
        let q0 = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
        let m = mean_share(&mdp, &r, &q0);
        println!("fire line n = {n}: q(Q-learning) {m:.4}");
        assert!(m >= 0.90, "n = {n}: q = {m}");
    }
}

/// The report's traces: one entry per episode, positive and finite TD-error RMS, weight norms
/// that stop growing (the last tenth's mean within 25% of the previous tenth's), a reward
/// offset with the sign of the rewards that went into the constant feature, and the second
/// half averaged.
#[test]
fn report_traces_and_offset() {
    let sys = SysAdmin::new(Topology::Ring { n: 3 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let fire = current_level_fire_line(3);
    for (env, mdp, positive) in [(&mdp, &mdp, true), (&fire, &fire, false)] {
        let basis = local_basis_coded(mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
        let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
        let config = QLearningConfig::default();
        let rep = coordinated_q_learning(env, &mut q, &config, &mut stream_rng(1, 0)).unwrap();
        let episodes = (config.episodes_per_agent * 3).min(config.max_episodes);
        assert_eq!(rep.td_error_rms.len(), episodes);
        assert_eq!(rep.weight_norms.len(), episodes);
        assert_eq!(rep.averaged_episodes, episodes / 2);
        assert!(rep.td_error_rms.iter().all(|e| e.is_finite() && *e > 0.0));
        let tenth = episodes / 10;
        let last: f64 = rep.weight_norms[episodes - tenth..].iter().sum();
        let before: f64 = rep.weight_norms[episodes - 2 * tenth..episodes - tenth]
            .iter()
            .sum();
        assert!(
            (last - before).abs() < 0.25 * before,
            "norms {before} then {last}"
        );
        assert_eq!(rep.reward_offset > 0.0, positive, "{}", rep.reward_offset);
        assert!(rep.offset_in_constant);
    }
}

/// Averaging and centering can be turned off; without centering nothing is added to the
/// constant, and without averaging the weights are the last ones (a second run from them with
/// no steps left to take is impossible, so compare with a run of the same length: the
/// last-iterate weights differ from the averaged ones).
#[test]
fn averaging_and_centering_switch_off() {
    let sys = SysAdmin::new(Topology::Star { n: 3 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let basis = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
    let q0 = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let short = QLearningConfig::default().with_episodes_per_agent(4);
    let plain = short
        .clone()
        .with_reward_centering(0.0)
        .with_average_weights(false);
    let (mut a, mut b) = (q0.clone(), q0.clone());
    let ra = coordinated_q_learning(&sys, &mut a, &short, &mut stream_rng(2, 0)).unwrap();
    let rb = coordinated_q_learning(&sys, &mut b, &plain, &mut stream_rng(2, 0)).unwrap();
    assert_eq!(rb.reward_offset, 0.0);
    assert!(!rb.offset_in_constant);
    assert_eq!(rb.averaged_episodes, 0);
    assert!(ra.averaged_episodes > 0);
    assert_ne!(a.weights(), b.weights());
    // The plain run's last weights have the norm its trace recorded last.
    let norm = b.weights().iter().map(|w| w * w).sum::<f64>().sqrt();
    assert!((norm - rb.weight_norms.last().unwrap()).abs() <= 1e-12 * norm.max(1.0));
}

/// Weights that are huge but finite: |Q(x, a)| far above divergence_factor · max|r − r̄|/(1 − γ)
/// is reported as divergence, not trained on; an infinite factor turns the check off.
#[test]
fn exploding_values_are_divergence() {
    let sys = SysAdmin::new(Topology::Ring { n: 3 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let basis = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
    let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    q.weights_mut().fill(1e9);
    for credit in [
        QCredit::Team,
        QCredit::Local(LocalCredit::Owner),
        QCredit::Local(LocalCredit::Scope),
    ] {
        let config = QLearningConfig::default().with_credit(credit);
        match coordinated_q_learning(&sys, &mut q.clone(), &config, &mut stream_rng(3, 0)) {
            Err(Error::Diverged {
                learner, quantity, ..
            }) => {
                assert_eq!(learner, "coordinated Q-learning");
                assert!(quantity.starts_with("Q(x, a)"), "{quantity}");
            }
            other => panic!("credit {credit:?}: {other:?}"),
        }
    }
    let off = QLearningConfig::default()
        .with_episodes_per_agent(1)
        .with_divergence_factor(f64::INFINITY);
    assert!(coordinated_q_learning(&sys, &mut q, &off, &mut stream_rng(3, 0)).is_ok());
}

#[test]
fn new_config_fields_are_validated() {
    for (config, field) in [
        (
            QLearningConfig::default().with_reward_centering(1.5),
            "QLearningConfig.reward_centering",
        ),
        (
            QLearningConfig::default().with_reward_centering(f64::NAN),
            "QLearningConfig.reward_centering",
        ),
        (
            QLearningConfig::default().with_divergence_factor(1.0),
            "QLearningConfig.divergence_factor",
        ),
        (
            QLearningConfig::default().with_divergence_factor(f64::NAN),
            "QLearningConfig.divergence_factor",
        ),
    ] {
        match config.validate() {
            Err(Error::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

/// The budget is min(episodes_per_agent × n, max_episodes) episodes, whatever the credit; a
/// zero cap is a typed error naming the field.
#[test]
fn max_episodes_caps_the_budget() {
    let sys = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let basis = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
    let q0 = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    for (max_episodes, expected) in [(usize::MAX, 12), (12, 12), (7, 7), (1, 1)] {
        for credit in [QCredit::Team, QCredit::default()] {
            let config = QLearningConfig::default()
                .with_episodes_per_agent(3)
                .with_max_episodes(max_episodes)
                .with_episode_length(5)
                .with_credit(credit);
            assert_eq!(config.episodes(4), expected);
            let rep = coordinated_q_learning(&sys, &mut q0.clone(), &config, &mut stream_rng(4, 0))
                .unwrap();
            assert_eq!(
                rep.episode_returns.len(),
                expected,
                "{max_episodes} {credit:?}"
            );
            assert_eq!(rep.steps, expected as u64 * 5);
        }
    }
    let zero = QLearningConfig::default().with_max_episodes(0);
    match coordinated_q_learning(&sys, &mut q0.clone(), &zero, &mut stream_rng(4, 0)) {
        Err(Error::InvalidConfig { field, .. }) => {
            assert_eq!(field, "QLearningConfig.max_episodes")
        }
        other => panic!("{other:?}"),
    }
}
