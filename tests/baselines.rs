//! DR and DVF on small SysAdmin instances, against the random policy, "reboot when dead" and the
//! optimal policy of the exact solver, all by the evaluation protocol.
//!
//! `cargo test --release --test baselines -- --nocapture` prints the measured values.

use coordinated_rl::Error;
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use coordinated_rl::eval::{EvalConfig, evaluate_with_seed, stream_rng};
use coordinated_rl::learn::baselines::{
    DistributedConfig, DistributedScheme, LocalView, train_distributed,
};
use coordinated_rl::mdp::{AgentId, ExactConfig, ExactSolver, Simulator, UniformRandomPolicy};

/// Monte-Carlo checks accept deviations up to this many standard errors.
const MC_SIGMAS: f64 = 5.0;

/// "Improves clearly": at least this much value per agent above the random policy (whose value
/// is about 1.94 on these instances, against about 4.3 for the optimum).
const CLEAR_MARGIN: f64 = 1.0;

struct Reference {
    random: f64,
    reboot_when_dead: f64,
    optimal: f64,
}

fn references(env: &SysAdmin, eval: &EvalConfig) -> Reference {
    let n = env.num_machines() as f64;
    let mdp = env.to_factored_mdp().unwrap();
    let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
    let x0 = solver
        .space()
        .state_index(mdp.initial_state().unwrap())
        .unwrap();
    let sol = solver.solve().unwrap();
    let optimal = solver
        .evaluate_table_policy_horizon(&sol.policy, eval.horizon)
        .unwrap()[x0]
        / n;
    let random = UniformRandomPolicy::new(env.action_counts().to_vec()).unwrap();
    Reference {
        random: evaluate_with_seed(env, &random, eval, 9).unwrap().mean,
        reboot_when_dead: evaluate_with_seed(env, &SysAdminPolicy::RebootWhenDead, eval, 9)
            .unwrap()
            .mean,
        optimal,
    }
}

#[test]
fn dr_and_dvf_improve_clearly_over_random() {
    let eval = EvalConfig::default().with_runs(2000);
    for topology in [Topology::Star { n: 3 }, Topology::Ring { n: 3 }] {
        let env = SysAdmin::new(topology.clone(), SysAdminParams::default()).unwrap();
        let r = references(&env, &eval);
        eprintln!(
            "{} n=3: random {:.3}, reboot-when-dead {:.3}, optimal (100 steps) {:.3}",
            topology.name(),
            r.random,
            r.reboot_when_dead,
            r.optimal
        );
        for scheme in [DistributedScheme::Reward, DistributedScheme::ValueFunction] {
            let report = train_distributed(
                &env,
                &env,
                scheme,
                &DistributedConfig::default(),
                &mut stream_rng(1, 0),
            )
            .unwrap();
            assert_eq!(report.episode_returns.len(), 150);
            assert_eq!(report.steps, 150 * 100);
            let v = evaluate_with_seed(&env, &report.policy, &eval, 9).unwrap();
            eprintln!(
                "{} n=3: {} {:.3} ± {:.3}",
                topology.name(),
                scheme.name(),
                v.mean,
                v.std_error
            );
            assert!(
                v.mean > r.random + CLEAR_MARGIN,
                "{}: {} reaches {}, random {}",
                topology.name(),
                scheme.name(),
                v.mean,
                r.random
            );
            assert!(v.mean <= r.optimal + MC_SIGMAS * v.std_error);
            // The training episodes got better as ε decayed: last tenth against the first.
            let tenth = report.episode_returns.len() / 10;
            let first: f64 = report.episode_returns[..tenth].iter().sum();
            let last: f64 = report.episode_returns[9 * tenth..].iter().sum();
            assert!(last > first, "{first} -> {last}");
        }
    }
}

#[test]
fn training_is_reproducible() {
    let env = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default()).unwrap();
    let cfg = DistributedConfig::default().with_episodes_per_agent(5);
    for scheme in [DistributedScheme::Reward, DistributedScheme::ValueFunction] {
        let a = train_distributed(&env, &env, scheme, &cfg, &mut stream_rng(3, 1)).unwrap();
        let b = train_distributed(&env, &env, scheme, &cfg, &mut stream_rng(3, 1)).unwrap();
        assert_eq!(a, b);
        let c = train_distributed(&env, &env, scheme, &cfg, &mut stream_rng(3, 2)).unwrap();
        assert_ne!(a.episode_returns, c.episode_returns);
        for i in 0..4 {
            assert_eq!(a.policy.q_table(AgentId::new(i)).unwrap().len(), 18);
        }
        assert!(a.policy.q_table(AgentId::new(4)).is_none());
    }
}

#[test]
fn local_view_of_sysadmin() {
    let env = SysAdmin::new(Topology::Star { n: 3 }, SysAdminParams::default()).unwrap();
    let x = vec![0, 2, 1, 0, 2, 1];
    let ls: Vec<_> = (0..3)
        .map(|i| env.local_state(&x, AgentId::new(i)))
        .collect();
    assert_eq!(ls, vec![Some(2), Some(3), Some(7)]);
    assert_eq!(
        env.local_state(&vec![0, 3, 0, 0, 0, 0], AgentId::new(0)),
        None
    );
    assert_eq!(env.local_state(&vec![0, 0], AgentId::new(0)), None);
    assert_eq!(env.local_state(&x, AgentId::new(3)), None);
    assert_eq!(env.local_state_count(AgentId::new(1)), 9);
}

#[test]
fn invalid_configs_are_rejected() {
    let env = SysAdmin::new(Topology::Star { n: 3 }, SysAdminParams::default()).unwrap();
    let mut cfg = DistributedConfig::default();
    cfg.exploration.end = 1.5;
    assert!(matches!(
        train_distributed(
            &env,
            &env,
            DistributedScheme::Reward,
            &cfg,
            &mut stream_rng(0, 0)
        ),
        Err(Error::InvalidConfig { .. })
    ));
    let mut cfg = DistributedConfig::default();
    cfg.learning_rate.initial = 0.0;
    assert!(cfg.validate().is_err());
    let cfg = DistributedConfig::default().with_episodes_per_agent(usize::MAX);
    assert!(matches!(
        train_distributed(
            &env,
            &env,
            DistributedScheme::Reward,
            &cfg,
            &mut stream_rng(0, 0)
        ),
        Err(Error::InvalidConfig { .. })
    ));
}

#[test]
fn one_dvf_update_by_hand() {
    // One step from the initial state of a star of 3: every machine is (Good, Success),
    // local state 3·0 + 2 = 2, pays 1, and moves to (·, Idle). With zero tables, every
    // target is the agent's own reward (DVF) and the first step size is 1.
    let env = SysAdmin::new(Topology::Star { n: 3 }, SysAdminParams::default()).unwrap();
    let config = DistributedConfig::default()
        .with_episodes_per_agent(1)
        .with_episode_length(1);
    let mut rng = <rand::rngs::Xoshiro256PlusPlus as rand::SeedableRng>::seed_from_u64(0);
    // One agent-episode each: 3 episodes of 1 step, always from the initial state.
    let rep = train_distributed(
        &env,
        &env,
        DistributedScheme::ValueFunction,
        &config,
        &mut rng,
    )
    .unwrap();
    assert_eq!(rep.steps, 3);
    for i in 0..3 {
        let q = rep.policy.q_values(AgentId::new(i), 2).unwrap();
        // Each taken entry saw target 1 with α = 1 first, then α < 1 towards 1 again.
        assert!(
            q.iter().all(|&v| v == 0.0 || (v - 1.0).abs() < 1e-12),
            "{q:?}"
        );
        assert!(q.contains(&1.0));
    }
}
