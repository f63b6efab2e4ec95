//! The Monte-Carlo evaluation protocol: determinism across thread counts and agreement with the
//! exact finite-horizon values of the flat solver.

use coordinated_rl::Error;
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use coordinated_rl::eval::{
    EvalConfig, collect_protocol_samples, evaluate, evaluate_with_seed, run_return, stream_rng,
};
use coordinated_rl::mdp::{ExactConfig, ExactSolver, Policy, Simulator, UniformRandomPolicy};
use rand::{Rng, SeedableRng, rngs::Xoshiro256PlusPlus};

/// Monte-Carlo checks accept |estimate − exact| up to this many standard errors.
const MC_SIGMAS: f64 = 5.0;

fn star3() -> SysAdmin {
    SysAdmin::new(Topology::Star { n: 3 }, SysAdminParams::default()).unwrap()
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn bit_identical_whatever_the_thread_count() {
    let env = SysAdmin::new(Topology::Ring { n: 5 }, SysAdminParams::default()).unwrap();
    let pi = UniformRandomPolicy::new(env.action_counts().to_vec()).unwrap();
    let cfg = EvalConfig::default().with_runs(64);
    let one = in_pool(1, || evaluate_with_seed(&env, &pi, &cfg, 42).unwrap());
    let two = in_pool(2, || evaluate_with_seed(&env, &pi, &cfg, 42).unwrap());
    let four = in_pool(4, || evaluate_with_seed(&env, &pi, &cfg, 42).unwrap());
    assert_eq!(one, two);
    assert_eq!(one, four);
    // And equal to the sequential definition: run k seeded by stream k, mean in run order.
    let seq: Vec<f64> = (0..64u64)
        .map(|k| run_return(&env, &pi, &cfg, &mut stream_rng(42, k)).unwrap())
        .collect();
    assert_eq!(one.run_values, seq);
    assert_eq!(one.mean, seq.iter().sum::<f64>() / 64.0);
    // Another seed, other runs.
    let other = evaluate_with_seed(&env, &pi, &cfg, 43).unwrap();
    assert_ne!(other.run_values, one.run_values);
}

/// Pins the protocol's seeded output (a change of seeding or summation order shows up here).
#[test]
fn value_stability() {
    let env = star3();
    let res = evaluate_with_seed(
        &env,
        &SysAdminPolicy::RebootWhenDead,
        &EvalConfig::default(),
        0,
    )
    .unwrap();
    let again = evaluate(
        &env,
        &SysAdminPolicy::RebootWhenDead,
        &EvalConfig::default(),
        &mut ConstRng(0),
    )
    .unwrap();
    assert_eq!(res, again);
    assert_eq!(res.run_values.len(), 20);
    assert_eq!(res.mean.to_bits(), PINNED_MEAN_BITS, "mean = {}", res.mean);
}

/// `res.mean` of `value_stability`, recorded when the protocol was written.
const PINNED_MEAN_BITS: u64 = 4616158353120286504; // 3.9861155799543617

/// A generator whose `next_u64` is a constant, to check that `evaluate` draws one seed.
struct ConstRng(u64);
impl rand::TryRng for ConstRng {
    type Error = std::convert::Infallible;
    fn try_next_u32(&mut self) -> Result<u32, Self::Error> {
        Ok(self.0 as u32)
    }
    fn try_next_u64(&mut self) -> Result<u64, Self::Error> {
        Ok(self.0)
    }
    fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Self::Error> {
        dst.fill(0);
        Ok(())
    }
}

#[test]
fn agrees_with_exact_finite_horizon_values() {
    let env = star3();
    let mdp = env.to_factored_mdp().unwrap();
    let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap();
    let x0 = solver
        .space()
        .state_index(mdp.initial_state().unwrap())
        .unwrap();
    let cfg = EvalConfig::default().with_runs(4000);
    for policy in [
        SysAdminPolicy::NeverReboot,
        SysAdminPolicy::RebootWhenDead,
        SysAdminPolicy::RebootWhenFaultyOrDead,
    ] {
        let exact = solver
            .evaluate_policy_horizon(|x, a| policy.deterministic_action(x, a), 100)
            .unwrap()[x0]
            / 3.0;
        let mc = evaluate_with_seed(&env, &policy, &cfg, 1).unwrap();
        assert!(
            (mc.mean - exact).abs() <= MC_SIGMAS * mc.std_error,
            "{policy:?}: Monte Carlo {} ± {}, exact {exact}",
            mc.mean,
            mc.std_error
        );
    }
    let uniform = UniformRandomPolicy::new(vec![2; 3]).unwrap();
    let exact = solver
        .evaluate_stochastic_policy_horizon(|_, p| p.fill(1.0 / 8.0), 100)
        .unwrap()[x0]
        / 3.0;
    let mc = evaluate_with_seed(&env, &uniform, &cfg, 2).unwrap();
    assert!(
        (mc.mean - exact).abs() <= MC_SIGMAS * mc.std_error,
        "uniform: Monte Carlo {} ± {}, exact {exact}",
        mc.mean,
        mc.std_error
    );
    // The utopic bound holds for every run's expectation, so for the mean up to noise.
    assert!(mc.mean < env.utopic_value_per_agent_horizon(100));
}

/// Writes an action the simulator rejects.
struct BadPolicy;
impl Policy<Vec<usize>> for BadPolicy {
    fn act(
        &self,
        _: &Vec<usize>,
        joint_action: &mut [usize],
        _: &mut dyn Rng,
    ) -> coordinated_rl::Result<()> {
        joint_action.fill(7);
        Ok(())
    }
}

#[test]
fn errors_are_typed() {
    let env = star3();
    let bad = EvalConfig::default().with_runs(0);
    assert!(matches!(
        evaluate_with_seed(&env, &SysAdminPolicy::RebootWhenDead, &bad, 0),
        Err(Error::InvalidConfig { .. })
    ));
    // A discount other than the environment's is refused, not silently used.
    let other = EvalConfig::default().with_discount(0.9);
    assert!(matches!(
        evaluate_with_seed(&env, &SysAdminPolicy::RebootWhenDead, &other, 0),
        Err(Error::DiscountMismatch { .. })
    ));
    assert!(matches!(
        evaluate_with_seed(&env, &BadPolicy, &EvalConfig::default(), 0),
        Err(Error::InvalidAssignment { .. })
    ));
}

#[test]
fn protocol_samples() {
    let env = star3();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
    let corpus = collect_protocol_samples(&env, &mut rng).unwrap();
    assert_eq!(corpus.len(), 600 * 3);
    for (k, s) in corpus.iter().enumerate() {
        if k % 15 == 0 {
            assert_eq!(s.state, env.initial_state());
        }
        assert_eq!(s.truncated, k % 15 == 14);
    }
    // Both actions appear for every agent (the random policy).
    for i in 0..3 {
        let reboots = corpus.iter().filter(|s| s.joint_action[i] == 1).count();
        assert!(reboots > 700 && reboots < 1100, "{reboots}");
    }
}
