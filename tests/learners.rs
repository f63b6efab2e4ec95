//! Coordinated Q-learning and softmax policy search on small SysAdmin networks, checked with
//! the exact solver; the policy-gradient score against finite differences of ln π.

use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis};
use coordinated_rl::eval::{collect_protocol_samples, stream_rng};
use coordinated_rl::learn::lspi::{LspiConfig, lspi};
use coordinated_rl::learn::policy_gradient::{
    PolicyGradientConfig, policy_gradient, score_function,
};
use coordinated_rl::learn::qlearning::{QCredit, QLearningConfig, coordinated_q_learning};
use coordinated_rl::qfunction::LocalCredit;
use std::cell::Cell;

use coordinated_rl::Error;
use coordinated_rl::basis::CustomFeatures;
use coordinated_rl::mdp::{AgentId, StateVar};
use coordinated_rl::mdp::{ExactConfig, ExactSolver};
use coordinated_rl::mdp::{Simulator, StepStatus};
use coordinated_rl::qfunction::{LinearQFunction, SparseFeatures, TdSession};
use coordinated_rl::{SysAdmin, SysAdminParams, Topology};
use rand::RngExt;

struct Setup {
    sys: SysAdmin,
    q: LinearQFunction,
    solver: ExactSolver,
    x0: usize,
}

fn setup(kind: SysAdminBasis) -> Setup {
    let sys = SysAdmin::new(Topology::Star { n: 3 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let basis = sysadmin_basis(&sys, &mdp, kind).unwrap();
    let q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
    let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
    let x0 = solver.space().state_index(&sys.initial_state()).unwrap();
    Setup { sys, q, solver, x0 }
}

/// Exact V^π(x0) / n of the greedy policy of `q`.
fn greedy_value(s: &Setup, q: &LinearQFunction) -> f64 {
    let mut ws = q.workspace();
    let v = s
        .solver
        .evaluate_policy(|x, a| {
            q.greedy(&mut ws, x).unwrap();
            a.copy_from_slice(ws.action());
        })
        .unwrap()
        .values[s.x0];
    v / 3.0
}

fn random_value(s: &Setup) -> f64 {
    s.solver
        .evaluate_stochastic_policy(|_, p| p.fill(1.0 / p.len() as f64))
        .unwrap()
        .values[s.x0]
        / 3.0
}

#[test]
fn score_matches_finite_differences() {
    let s = setup(SysAdminBasis::Pair);
    let mut q = s.q.clone();
    let mut rng = stream_rng(4, 0);
    let w: Vec<f64> = (0..q.num_features())
        .map(|_| rng.random::<f64>() - 0.5)
        .collect();
    q.set_weights(&w).unwrap();
    let beta = 1.3;
    let ln_pi = |q: &LinearQFunction, x: &[usize], a: &[usize]| {
        let mut ws = q.workspace();
        beta * q.value(x, a).unwrap() - q.ln_partition(&mut ws, x, beta).unwrap()
    };
    let mut ws = q.workspace();
    let mut phi = SparseFeatures::default();
    let mut score = vec![0.0; q.num_features()];
    for trial in 0..5 {
        let x: Vec<usize> = (0..6).map(|_| rng.random_range(0..3)).collect();
        let a: Vec<usize> = (0..3).map(|_| rng.random_range(0..2)).collect();
        score_function(&q, &mut ws, &x, &a, beta, &mut phi, &mut score).unwrap();
        for i in (trial..q.num_features()).step_by(7) {
            let h = 1e-5;
            let (mut up, mut down) = (q.clone(), q.clone());
            up.weights_mut()[i] += h;
            down.weights_mut()[i] -= h;
            let fd = (ln_pi(&up, &x, &a) - ln_pi(&down, &x, &a)) / (2.0 * h);
            assert!(
                (fd - score[i]).abs() < 1e-6,
                "feature {i}: fd {fd} vs {}",
                score[i]
            );
        }
    }
}

#[test]
fn q_learning_improves_over_random() {
    let s = setup(SysAdminBasis::Pair);
    let mut q = s.q.clone();
    let report = coordinated_q_learning(
        &s.sys,
        &mut q,
        &QLearningConfig::default(),
        &mut stream_rng(1, 0),
    )
    .unwrap();
    let (v, r) = (greedy_value(&s, &q), random_value(&s));
    eprintln!(
        "Q-learning: {v:.3} per agent vs random {r:.3} ({} steps)",
        report.steps
    );
    assert!(v > r + 1.0, "{v} vs random {r}");
}

/// Coordinated Q-learning with the global reward as a plain loop over the public primitives
/// (greedy by a max pass, one normalised LMS step), on the learner's random stream, for at
/// most `max_steps` steps. Returns the weights and the number of steps taken.
fn reference_q_learning(
    sys: &SysAdmin,
    q0: &LinearQFunction,
    config: &QLearningConfig,
    seed: u64,
    max_steps: u64,
) -> (LinearQFunction, u64) {
    // The learner's discount: the config's, else the simulator's.
    let config = &config
        .clone()
        .with_discount(config.discount.unwrap_or(sys.discount()));
    let mut q = q0.clone();
    let mut ws = q.workspace();
    let mut rng = stream_rng(seed, 0);
    let n = sys.num_agents();
    let episodes = (config.episodes_per_agent * n).min(config.max_episodes);
    let (mut action, mut rewards) = (vec![0; n], vec![0.0; n]);
    let mut steps = 0u64;
    let mut tail = Tail::new(config, episodes, q.num_features());
    for episode in 0..episodes {
        let eps = config.exploration.at(episode, episodes);
        let mut state = sys.reset(&mut rng);
        let mut next = state.clone();
        for _ in 0..config.episode_length {
            if steps == max_steps {
                tail.fold(&mut q, config, false);
                return (q, steps);
            }
            if rng.random::<f64>() < eps {
                for a in action.iter_mut() {
                    *a = rng.random_range(0..2);
                }
            } else {
                q.greedy(&mut ws, &state).unwrap();
                action.copy_from_slice(ws.action());
            }
            sys.step_into(&state, &action, &mut next, &mut rewards, &mut rng)
                .unwrap();
            let alpha = config.learning_rate.at(steps);
            steps += 1;
            let r = tail.centre(rewards.iter().sum::<f64>());
            let target = r + config.discount.unwrap() * q.greedy(&mut ws, &next).unwrap();
            q.lms_step(&mut ws, &state, &action, target, alpha).unwrap();
            std::mem::swap(&mut state, &mut next);
        }
        tail.add(episode, q.weights());
    }
    tail.fold(&mut q, config, true);
    (q, steps)
}

/// The learner's reward centering, tail averaging and final offset, written out for the
/// reference loops: r̄ ← r̄ + η (r − r̄); the mean of the end-of-episode weights from the first
/// episode at the final ε; r̄/(1 − γ) added to the constant feature (feature 0 here).
struct Tail {
    offset: f64,
    eta: f64,
    from: usize,
    sum: Vec<f64>,
    count: usize,
}

impl Tail {
    fn new(config: &QLearningConfig, episodes: usize, k: usize) -> Self {
        let from = if config.average_weights {
            ((config.exploration.decay_fraction * episodes as f64).ceil() as usize)
                .min(episodes - 1)
        } else {
            usize::MAX
        };
        Tail {
            offset: 0.0,
            eta: config.reward_centering,
            from,
            sum: vec![0.0; k],
            count: 0,
        }
    }

    fn centre(&mut self, r: f64) -> f64 {
        let c = r - self.offset;
        self.offset += self.eta * c;
        c
    }

    fn add(&mut self, episode: usize, w: &[f64]) {
        if episode >= self.from {
            self.sum.iter_mut().zip(w).for_each(|(s, w)| *s += w);
            self.count += 1;
        }
    }

    /// The final weights: averaged when `completed` (and averaging ran), then offset.
    fn fold(&self, q: &mut LinearQFunction, config: &QLearningConfig, completed: bool) {
        if completed && self.count > 0 {
            let mean: Vec<f64> = self.sum.iter().map(|s| s / self.count as f64).collect();
            q.set_weights(&mean).unwrap();
        }
        assert_eq!(q.basis().blocks()[0].name(), "constant");
        q.weights_mut()[0] += self.offset / (1.0 - config.discount.unwrap());
    }
}

/// Asserts equal weights up to floating-point association.
fn assert_same_weights(got: &LinearQFunction, reference: &LinearQFunction, what: &str) {
    let scale = reference
        .weights()
        .iter()
        .fold(1.0f64, |m, w| m.max(w.abs()));
    for (i, (a, b)) in got.weights().iter().zip(reference.weights()).enumerate() {
        assert!(
            (a - b).abs() < 1e-9 * scale,
            "{what}: weight {i}: {a} vs reference {b}"
        );
    }
}

/// The learner's one-sweep-per-step implementation against the plain reference loop.
#[test]
fn q_learning_matches_a_plain_reference_loop() {
    for topology in [Topology::Star { n: 3 }, Topology::Ring { n: 7 }] {
        let sys = SysAdmin::new(topology.clone(), SysAdminParams::default()).unwrap();
        let mdp = sys.to_factored_mdp().unwrap();
        let basis = sysadmin_basis(&sys, &mdp, SysAdminBasis::Pair).unwrap();
        let q0 = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
        let config = QLearningConfig::default()
            .with_credit(QCredit::Team)
            .with_episodes_per_agent(3)
            .with_episode_length(40);
        let mut learned = q0.clone();
        let report =
            coordinated_q_learning(&sys, &mut learned, &config, &mut stream_rng(9, 0)).unwrap();
        let (reference, steps) = reference_q_learning(&sys, &q0, &config, 9, u64::MAX);
        assert_eq!(report.steps, steps);
        assert_same_weights(&learned, &reference, &format!("{topology:?}"));
    }
}

/// The learner's loop written by hand over a [`TdSession`] (the same behaviour, schedule and
/// random stream as `coordinated_q_learning`), for at most `max_steps` steps. With `finish`
/// false the session is dropped, mid-episode when `max_steps` falls inside one.
fn session_q_learning(
    sys: &SysAdmin,
    q0: &LinearQFunction,
    config: &QLearningConfig,
    seed: u64,
    max_steps: u64,
    finish: bool,
) -> (LinearQFunction, u64) {
    // The learner's discount: the config's, else the simulator's.
    let config = &config
        .clone()
        .with_discount(config.discount.unwrap_or(sys.discount()));
    let mut q = q0.clone();
    let mut rng = stream_rng(seed, 0);
    let n = sys.num_agents();
    let episodes = (config.episodes_per_agent * n).min(config.max_episodes);
    let (mut action, mut rewards) = (vec![0; n], vec![0.0; n]);
    let mut steps = 0u64;
    let mut tail = Tail::new(config, episodes, q.num_features());
    let mut session = TdSession::new(&mut q);
    let mut completed = true;
    'run: for episode in 0..episodes {
        let eps = config.exploration.at(episode, episodes);
        let mut state = sys.reset(&mut rng);
        let mut next = state.clone();
        let mut ep = session.start(&state).unwrap();
        for _ in 0..config.episode_length {
            if steps == max_steps {
                completed = false;
                break 'run;
            }
            if rng.random::<f64>() < eps {
                for a in action.iter_mut() {
                    *a = rng.random_range(0..2);
                }
            } else {
                ep.greedy().unwrap();
                action.copy_from_slice(ep.action());
            }
            sys.step_into(&state, &action, &mut next, &mut rewards, &mut rng)
                .unwrap();
            let alpha = config.learning_rate.at(steps);
            steps += 1;
            let mut step = ep.step(&action, &next).unwrap();
            let r = tail.centre(rewards.iter().sum::<f64>());
            let target = r + config.discount.unwrap() * step.max_value().unwrap();
            step.update(target, alpha).unwrap();
            std::mem::swap(&mut state, &mut next);
        }
        tail.add(episode, session.weights());
    }
    if finish {
        session.finish();
    } else {
        drop(session);
    }
    tail.fold(&mut q, config, completed);
    (q, steps)
}

/// The pair basis of the 3-star with one more, custom block: its sessions take the plain path.
fn with_custom_block(sys: &SysAdmin) -> LinearQFunction {
    let mdp = sys.to_factored_mdp().unwrap();
    let mut basis = sysadmin_basis(sys, &mdp, SysAdminBasis::Pair).unwrap();
    let (a0, a1) = (AgentId::new(0), AgentId::new(1));
    basis
        .add_custom(
            "custom",
            a0,
            vec![StateVar::new(0)],
            vec![a0, a1],
            1,
            CustomFeatures::new(|s, a, out| out[0] = 0.5 * s[0] as f64 - (a[0] + a[1]) as f64),
        )
        .unwrap();
    LinearQFunction::new(basis, &PlanOptions::default()).unwrap()
}

/// A user's Q-learning loop over a `TdSession` gives the learner's weights exactly, and the
/// plain reference loop's up to association: on the swept path and on the plain path.
#[test]
fn td_session_loop_matches_the_learner_and_the_reference_loop() {
    let sys = SysAdmin::new(Topology::Ring { n: 5 }, SysAdminParams::default()).unwrap();
    let mdp = sys.to_factored_mdp().unwrap();
    let pair = LinearQFunction::new(
        sysadmin_basis(&sys, &mdp, SysAdminBasis::Pair).unwrap(),
        &PlanOptions::default(),
    )
    .unwrap();
    let config = QLearningConfig::default()
        .with_credit(QCredit::Team)
        .with_episodes_per_agent(3)
        .with_episode_length(30);
    for (q0, swept) in [(pair, true), (with_custom_block(&sys), false)] {
        assert_eq!(TdSession::new(&mut q0.clone()).swept(), swept);
        let (by_hand, steps) = session_q_learning(&sys, &q0, &config, 11, u64::MAX, true);
        assert_eq!(steps, 450);
        let mut learned = q0.clone();
        let report =
            coordinated_q_learning(&sys, &mut learned, &config, &mut stream_rng(11, 0)).unwrap();
        assert_eq!(report.steps, steps);
        assert_eq!(by_hand.weights(), learned.weights(), "swept: {swept}");
        let (reference, _) = reference_q_learning(&sys, &q0, &config, 11, u64::MAX);
        assert_same_weights(&by_hand, &reference, &format!("swept: {swept}"));
    }
}

/// Dropping a session mid-episode applies the deferred update of the last step.
#[test]
fn dropping_a_td_session_mid_episode_flushes() {
    let s = setup(SysAdminBasis::Pair);
    let config = QLearningConfig::default()
        .with_credit(QCredit::Team)
        .with_episodes_per_agent(2)
        .with_episode_length(20);
    // 47 steps: the seventh step of the third episode is the last.
    let (dropped, steps) = session_q_learning(&s.sys, &s.q, &config, 6, 47, false);
    assert_eq!(steps, 47);
    let (reference, _) = reference_q_learning(&s.sys, &s.q, &config, 6, 47);
    let (before_last, _) = reference_q_learning(&s.sys, &s.q, &config, 6, 46);
    assert_ne!(reference.weights(), before_last.weights());
    assert_same_weights(&dropped, &reference, "dropped mid-episode");
}

/// Weights that overflow make the TD error non-finite: the learner stops with `Diverged`
/// (global and local rewards) instead of training on NaN.
#[test]
fn diverging_q_learning_is_an_error() {
    let s = setup(SysAdminBasis::Pair);
    for credit in [
        QCredit::Team,
        QCredit::Local(LocalCredit::Owner),
        QCredit::Local(LocalCredit::Scope),
    ] {
        let mut q = s.q.clone();
        q.weights_mut().fill(1e308);
        let config = QLearningConfig::default().with_credit(credit);
        let err = coordinated_q_learning(&s.sys, &mut q, &config, &mut stream_rng(1, 0));
        match err {
            Err(Error::Diverged { learner, at, .. }) => {
                assert_eq!(learner, "coordinated Q-learning");
                assert!(at.starts_with("step 1 "), "{at}");
            }
            other => panic!("credit {credit:?}: {other:?}"),
        }
        // Nothing was applied.
        assert!(q.weights().iter().all(|&w| w == 1e308));
    }
}

/// A bad config names its field.
#[test]
fn q_learning_config_errors_name_the_field() {
    let bad = [
        (
            QLearningConfig::default().with_episode_length(0),
            "QLearningConfig.episode_length",
        ),
        (
            QLearningConfig::default().with_discount(1.0),
            "QLearningConfig.discount",
        ),
        (
            QLearningConfig::default().with_learning_rate(
                coordinated_rl::learn::baselines::LearningRate {
                    initial: 2.0,
                    exponent: 0.5,
                    min: 0.01,
                },
            ),
            "QLearningConfig.learning_rate",
        ),
        (
            QLearningConfig::default().with_exploration(
                coordinated_rl::learn::baselines::Exploration {
                    start: 1.5,
                    end: 0.1,
                    decay_fraction: 0.5,
                },
            ),
            "QLearningConfig.exploration",
        ),
    ];
    for (config, want) in bad {
        match config.validate() {
            Err(Error::InvalidConfig { field, .. }) => assert_eq!(field, want),
            other => panic!("{want}: {other:?}"),
        }
    }
}

/// SysAdmin that fails on its `fail_at`-th step (counting from 1).
struct FailingAt {
    sys: SysAdmin,
    fail_at: usize,
    steps: Cell<usize>,
}

impl Simulator for FailingAt {
    type State = Vec<usize>;
    fn num_agents(&self) -> usize {
        self.sys.num_agents()
    }
    fn action_counts(&self) -> &[usize] {
        self.sys.action_counts()
    }
    fn discount(&self) -> f64 {
        self.sys.discount()
    }
    fn reset(&self, rng: &mut dyn rand::Rng) -> Vec<usize> {
        self.sys.reset(rng)
    }
    fn step_into(
        &self,
        state: &Vec<usize>,
        joint_action: &[usize],
        next_state: &mut Vec<usize>,
        rewards: &mut [f64],
        rng: &mut dyn rand::Rng,
    ) -> coordinated_rl::Result<StepStatus> {
        self.steps.set(self.steps.get() + 1);
        if self.steps.get() == self.fail_at {
            return Err(coordinated_rl::Error::InvalidInput {
                what: "test environment".into(),
                reason: "the test environment fails here".into(),
            });
        }
        self.sys
            .step_into(state, joint_action, next_state, rewards, rng)
    }
}

/// An environment error mid-episode returns the error with every completed step's update
/// applied (the learner defers each update to the next step's sweep).
#[test]
fn q_learning_keeps_completed_updates_on_error() {
    let s = setup(SysAdminBasis::Pair);
    let config = QLearningConfig::default()
        .with_credit(QCredit::Team)
        .with_episodes_per_agent(2)
        .with_episode_length(20);
    // The fifth step of the third episode fails: 44 steps completed.
    let failing = FailingAt {
        sys: s.sys.clone(),
        fail_at: 45,
        steps: Cell::new(0),
    };
    let mut q = s.q.clone();
    let err = coordinated_q_learning(&failing, &mut q, &config, &mut stream_rng(5, 0));
    assert!(err.is_err());
    let (reference, steps) = reference_q_learning(&s.sys, &s.q, &config, 5, 44);
    assert_eq!(steps, 44);
    assert_same_weights(&q, &reference, "after the error");
}

#[test]
fn policy_gradient_improves_and_keeps_its_seed() {
    let s = setup(SysAdminBasis::Single);
    // From zero weights (the uniform policy).
    let mut q = s.q.clone();
    let cfg = PolicyGradientConfig::default();
    let rep = policy_gradient(&s.sys, &mut q, &cfg, &mut stream_rng(2, 0)).unwrap();
    let (v, r) = (greedy_value(&s, &q), random_value(&s));
    eprintln!(
        "policy gradient from 0: {v:.3} vs random {r:.3}; returns {:.3?}",
        rep.iteration_returns
    );
    assert!(rep.iteration_returns.last().unwrap() > &(rep.iteration_returns[0] + 0.5));
    assert!(v > r + 1.0);
    // Seeded with LSPI weights: it must not end worse than its seed.
    let mut seed = s.q.clone();
    let data = collect_protocol_samples(&s.sys, &mut stream_rng(3, 0)).unwrap();
    lspi(&mut seed, &data, &LspiConfig::default()).unwrap();
    let v_seed = greedy_value(&s, &seed);
    let mut tuned = seed.clone();
    let short = cfg.with_iterations(10);
    policy_gradient(&s.sys, &mut tuned, &short, &mut stream_rng(4, 0)).unwrap();
    let v_tuned = greedy_value(&s, &tuned);
    eprintln!("LSPI seed {v_seed:.4} -> policy gradient {v_tuned:.4}");
    assert!(v_tuned >= v_seed - 0.02, "{v_tuned} < seed {v_seed}");
}
