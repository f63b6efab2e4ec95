//! `eval::evaluate_sequential` (for simulators that cannot be shared between threads) against
//! the parallel evaluation.

use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use coordinated_rl::eval::{EvalConfig, evaluate_sequential, evaluate_with_seed};
use coordinated_rl::mdp::{Simulator, UniformRandomPolicy};

/// The same runs and sums: bit for bit the parallel result; the same refusals.
#[test]
fn sequential_equals_parallel() {
    let env = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default()).unwrap();
    let random = UniformRandomPolicy::new(env.action_counts().to_vec()).unwrap();
    let config = EvalConfig::default().with_runs(7).with_horizon(30);
    for seed in [0, 11] {
        let a = evaluate_with_seed(&env, &random, &config, seed).unwrap();
        let b = evaluate_sequential(&env, &random, &config, seed).unwrap();
        assert_eq!(a, b);
        let p = SysAdminPolicy::RebootWhenDead;
        assert_eq!(
            evaluate_with_seed(&env, &p, &config, seed).unwrap(),
            evaluate_sequential(&env, &p, &config, seed).unwrap()
        );
    }
    let wrong = UniformRandomPolicy::new(vec![2; 3]).unwrap();
    assert!(evaluate_sequential(&env, &wrong, &config, 0).is_err());
    let bad = EvalConfig::default().with_runs(0);
    assert!(evaluate_sequential(&env, &random, &bad, 0).is_err());
}
