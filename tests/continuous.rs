//! Learners on simulators whose states are not discrete (issue 22, in part): every learner
//! takes any state the Q-function reads through `QState`; continuous observations get there
//! by tile coding (`basis::tiles`) or real feature blocks (`tests/real_features.rs`).

use coordinated_rl::basis::{BasisKind, QState, local_basis};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::zoo::{Reservoirs, ReservoirsParams, TiledReservoirs};
use coordinated_rl::eval::{EvalConfig, evaluate_with_seed, stream_rng};
use coordinated_rl::learn::lspi::{LspiConfig, LspiMethod, LspiSolver, lspi_collected};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{Policy, Simulator, StepStatus, UniformRandomPolicy};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use coordinated_rl::rand::Rng;
use coordinated_rl::{SysAdmin, SysAdminParams, Topology};

/// A state type of the user's own holding the discrete values (and something else).
#[derive(Clone, Debug, PartialEq)]
struct Wrapped {
    values: Vec<usize>,
    steps: u32,
}

impl QState for Wrapped {
    fn discrete(&self) -> &[usize] {
        &self.values
    }
}

/// A simulator over `Wrapped` states: SysAdmin underneath.
struct WrappedSysAdmin(SysAdmin);

impl Simulator for WrappedSysAdmin {
    type State = Wrapped;
    fn num_agents(&self) -> usize {
        self.0.num_agents()
    }
    fn action_counts(&self) -> &[usize] {
        self.0.action_counts()
    }
    fn discount(&self) -> f64 {
        self.0.discount()
    }
    fn reset(&self, rng: &mut dyn Rng) -> Wrapped {
        Wrapped {
            values: self.0.reset(rng),
            steps: 0,
        }
    }
    fn step_into(
        &self,
        state: &Wrapped,
        joint_action: &[usize],
        next: &mut Wrapped,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> coordinated_rl::Result<StepStatus> {
        next.steps = state.steps + 1;
        self.0
            .step_into(&state.values, joint_action, &mut next.values, rewards, rng)
    }
}

/// The generic path changes nothing: on a state type of the user's own, Q-learning, policy
/// gradient and LSPI learn bit for bit the weights they learn on `Vec<usize>`.
#[test]
fn learners_on_a_user_state_type_match_the_vector_states_bit_for_bit() {
    let sys = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let wrapped = WrappedSysAdmin(sys.clone());
    let fresh = || {
        LinearQFunction::new(
            local_basis(&mdp, BasisKind::Pair).unwrap(),
            &PlanOptions::default(),
        )
        .unwrap()
    };
    let ql = QLearningConfig::default().with_episodes_per_agent(20);
    let (mut a, mut b) = (fresh(), fresh());
    coordinated_q_learning(&sys, &mut a, &ql, &mut stream_rng(1, 0)).unwrap();
    coordinated_q_learning(&wrapped, &mut b, &ql, &mut stream_rng(1, 0)).unwrap();
    assert_eq!(a.weights(), b.weights());
    assert!(a.weights().iter().any(|&w| w != 0.0));
    let pg = PolicyGradientConfig::default()
        .with_iterations(3)
        .with_episodes_per_iteration(4)
        .with_episode_length(20);
    let (mut a, mut b) = (fresh(), fresh());
    policy_gradient(&sys, &mut a, &pg, &mut stream_rng(2, 0)).unwrap();
    policy_gradient(&wrapped, &mut b, &pg, &mut stream_rng(2, 0)).unwrap();
    assert_eq!(a.weights(), b.weights());
    let random = UniformRandomPolicy::new(vec![2; 4]).unwrap();
    // Both storages: sample vectors for the dense solver, the feature tape for Krylov.
    for (solver, method) in [
        (LspiSolver::Dense, LspiMethod::Dense),
        (LspiSolver::Krylov, LspiMethod::Krylov),
    ] {
        let cfg = LspiConfig::default().with_solver(solver);
        let (mut a, mut b) = (fresh(), fresh());
        let ra = lspi_collected(&sys, &random, 40, 15, &mut a, &cfg, &mut stream_rng(3, 0));
        let rb = lspi_collected(
            &wrapped,
            &random,
            40,
            15,
            &mut b,
            &cfg,
            &mut stream_rng(3, 0),
        );
        let (ra, rb) = (ra.unwrap(), rb.unwrap());
        assert_eq!(ra.report.solver, method);
        assert_eq!(ra, rb);
        assert_eq!(a.weights(), b.weights());
    }
    let mut a = fresh();
    lspi_collected(
        &sys,
        &random,
        40,
        15,
        &mut a,
        &LspiConfig::default(),
        &mut stream_rng(3, 0),
    )
    .unwrap();
    // The greedy policy reads the same values from both.
    let mut rng = stream_rng(4, 0);
    let x = wrapped.reset(&mut rng);
    let (mut ja, mut jb) = (vec![0; 4], vec![0; 4]);
    let pa = GreedyPolicy::new(&a);
    pa.act(&x.values, &mut ja, &mut rng).unwrap();
    pa.act(&x, &mut jb, &mut rng).unwrap();
    assert_eq!(ja, jb);
}

/// Value per agent of `policy` on the tiled reservoirs (the evaluation protocol's runs of
/// `seed`).
fn value<P>(env: &TiledReservoirs, policy: &P, seed: u64) -> f64
where
    P: Policy<coordinated_rl::basis::TiledState<Vec<f64>>> + Sync,
{
    evaluate_with_seed(env, policy, &EvalConfig::default(), seed)
        .unwrap()
        .mean
}

/// Continuous levels through tile coding, with every learner's defaults: coordinated
/// Q-learning does better than the best pump-below-a-threshold rule (neighbours take turns on
/// the shared main, which no local threshold does), policy gradient from scratch covers
/// more than 0.9 of the way from random to that rule, LSPI (median of three sample sets) more
/// than 0.8.
#[test]
fn every_learner_learns_the_continuous_reservoirs_through_tile_coding() {
    for (n, seed) in [(4usize, 1u64), (8, 2)] {
        let r = Reservoirs::new(n, ReservoirsParams::default()).unwrap();
        let env = r.clone().tiled().unwrap();
        let basis = r.basis(env.coding()).unwrap();
        let fresh = || LinearQFunction::new(basis.clone(), &PlanOptions::default()).unwrap();
        let random = UniformRandomPolicy::new(vec![2; n]).unwrap();
        let v_random = value(&env, &random, seed);
        let v_hand = [0.3, 0.35, 0.4, 0.5]
            .iter()
            .map(|&t| value(&env, &Reservoirs::pump_below(t), seed))
            .fold(f64::NEG_INFINITY, f64::max);
        let share = |v: f64| (v - v_random) / (v_hand - v_random);
        let mut q = fresh();
        coordinated_q_learning(
            &env,
            &mut q,
            &QLearningConfig::default(),
            &mut stream_rng(seed, 1),
        )
        .unwrap();
        let v_q = value(&env, &GreedyPolicy::new(&q), seed);
        assert!(
            v_q > v_hand,
            "n {n}: Q-learning {v_q} vs the best rule {v_hand}"
        );
        let mut q = fresh();
        policy_gradient(
            &env,
            &mut q,
            &PolicyGradientConfig::default(),
            &mut stream_rng(seed, 2),
        )
        .unwrap();
        let v_pg = value(&env, &GreedyPolicy::new(&q), seed);
        assert!(
            share(v_pg) > 0.9,
            "n {n}: policy gradient {v_pg}, random {v_random}, rule {v_hand}"
        );
        if n == 4 {
            // LSPI from the protocol's 600·n random samples is bimodal here: most sample sets
            // give a policy near the rule, some one near random (measured: 7 of 8 seeds at
            // 0.93-0.97 of the way, one at 0.0). The median of three must be most of the way.
            let mut shares: Vec<f64> = (0..3)
                .map(|k| {
                    let mut q = fresh();
                    lspi_collected(
                        &env,
                        &random,
                        40 * n,
                        15,
                        &mut q,
                        &LspiConfig::default(),
                        &mut stream_rng(seed, 3 + k),
                    )
                    .unwrap();
                    share(value(&env, &GreedyPolicy::new(&q), seed))
                })
                .collect();
            shares.sort_by(f64::total_cmp);
            assert!(
                shares[1] > 0.8,
                "n {n}: LSPI's shares of the way {shares:?}"
            );
        }
    }
}

/// The tiled simulator carries each state's tile indices: those of the coding of its
/// observation, after reset and after every step; rewards and levels are the wrapped
/// simulator's.
#[test]
fn tiled_states_carry_the_tiles_of_their_observation() {
    let r = Reservoirs::new(3, ReservoirsParams::default()).unwrap();
    let env = r.clone().tiled().unwrap();
    let mut rng = stream_rng(5, 0);
    let mut x = env.reset(&mut rng);
    let mut tiles = vec![0; env.coding().cards().len()];
    let (mut rewards, mut inner_rewards) = (vec![0.0; 3], vec![0.0; 3]);
    for t in 0..50 {
        env.coding().encode(|d| x.inner[d], &mut tiles).unwrap();
        assert_eq!(x.tiles, tiles, "step {t}");
        // The observation the tiles came from, for real blocks of a mixed basis.
        assert_eq!(QState::real(&x), &x.inner[..]);
        let a = [t % 2, (t / 2) % 2, 1];
        let mut next = x.clone();
        let mut inner_next = x.inner.clone();
        // The same draws give the same levels and rewards as the wrapped simulator.
        let mut r1 = stream_rng(6, t as u64);
        let mut r2 = stream_rng(6, t as u64);
        env.step_into(&x, &a, &mut next, &mut rewards, &mut r1)
            .unwrap();
        r.step_into(&x.inner, &a, &mut inner_next, &mut inner_rewards, &mut r2)
            .unwrap();
        assert_eq!(next.inner, inner_next);
        assert_eq!(rewards, inner_rewards);
        x = next;
    }
}

/// Bad levels and codings of another line are refused, typed.
#[test]
fn reservoirs_refuse_bad_levels_and_foreign_codings() {
    let r = Reservoirs::new(3, ReservoirsParams::default()).unwrap();
    let mut rng = stream_rng(7, 0);
    let (mut next, mut rewards) = (vec![0.0; 3], vec![0.0; 3]);
    for bad in [f64::NAN, 1.5, -0.1] {
        assert!(matches!(
            r.step_into(
                &vec![0.5, bad, 0.5],
                &[0, 0, 0],
                &mut next,
                &mut rewards,
                &mut rng
            ),
            Err(coordinated_rl::Error::InvalidInput { .. })
        ));
    }
    assert!(matches!(
        r.step_into(&vec![0.5; 3], &[0, 2, 0], &mut next, &mut rewards, &mut rng),
        Err(coordinated_rl::Error::InvalidAssignment {
            index: 1,
            value: 2,
            ..
        })
    ));
    let other = Reservoirs::new(4, ReservoirsParams::default()).unwrap();
    assert!(matches!(
        r.basis(&other.tile_coding(8).unwrap()),
        Err(coordinated_rl::Error::ShapeMismatch { .. })
    ));
    assert!(r.basis(&r.tile_coding(5).unwrap()).is_ok());
}

#[test]
fn the_yielding_rule_takes_turns_and_beats_the_threshold_rule() {
    // Levels below 0.3: reservoirs 0, 1, 2 and 4; the lowest (1) pumps and its neighbours 0 and
    // 2 yield; 4's neighbour 3 does not pump, so 4 pumps too.
    let levels = vec![0.1, 0.05, 0.1, 0.5, 0.2];
    let mut a = vec![9; 5];
    let mut rng = stream_rng(0, 0);
    Reservoirs::pump_below_yielding(0.3)
        .act(&levels, &mut a, &mut rng)
        .unwrap();
    assert_eq!(a, [0, 1, 0, 0, 1]);
    // Equal levels: the lower index goes first.
    Reservoirs::pump_below_yielding(0.3)
        .act(&vec![0.1; 4], &mut a[..4], &mut rng)
        .unwrap();
    assert_eq!(&a[..4], [1, 0, 1, 0]);
    Reservoirs::pump_below(0.3)
        .act(&levels, &mut a, &mut rng)
        .unwrap();
    assert_eq!(a, [1, 1, 1, 0, 1]);
    // Taking turns on the main pays, each rule at its best threshold of 0.3 … 0.6: measured
    // −0.395 against −0.457 per agent at n = 5.
    let env = Reservoirs::new(5, ReservoirsParams::default())
        .unwrap()
        .tiled()
        .unwrap();
    // (A reservoir that yields waits a step, so the yielding rule wants a higher threshold:
    // measured at n = 5, yielding at 0.5 −0.395, at 0.35 −1.38.)
    let turns = value(&env, &Reservoirs::pump_below_yielding(0.5), 3);
    let alone = value(&env, &Reservoirs::pump_below(0.35), 3);
    assert!(
        turns > alone + 0.02,
        "yielding {turns} vs threshold {alone}"
    );
}
