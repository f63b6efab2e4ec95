//! SysAdmin from the command line: exact solution and reference policies, evaluated exactly.
//!
//! ```text
//! cargo run --release --example sysadmin -- --topology star --n 3 --learner exact --json
//! cargo run --release --example sysadmin -- --topology ring --n 4 --learner heuristic --policy dead
//! ```
//!
//! Later issues add the learners (LSPI, Q-learning, ...) to `--learner`.

use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use coordinated_rl::mdp::{ExactConfig, ExactSolver};

/// Network shapes of the SysAdmin benchmark.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum TopologyArg {
    /// Pa(0) = {}, Pa(i) = {i-1}.
    Chain,
    /// One-way ring.
    Ring,
    /// Machine 0 is the server of all others.
    Star,
    /// `--rings` rings of 3 machines whose heads form a ring.
    RingOfRings,
    /// A wheel: a centre and a one-way rim.
    StarAndRing,
}

/// How the joint policy is obtained.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum LearnerArg {
    /// Solve the flat MDP exactly (value iteration); small n only.
    Exact,
    /// A hand-written reference policy (`--policy`), evaluated exactly.
    Heuristic,
}

/// Reference policies.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum PolicyArg {
    /// Never reboot.
    Never,
    /// Reboot a machine when it is dead.
    Dead,
    /// Reboot a machine when it is faulty or dead.
    FaultyOrDead,
    /// Each agent reboots with probability 1/2.
    Random,
}

/// Solve or evaluate a SysAdmin network exactly and report values per agent.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Network topology.
    #[arg(long, value_enum, default_value = "star")]
    topology: TopologyArg,
    /// Number of machines (ignored by ring-of-rings, which has 3 x --rings).
    #[arg(long, default_value_t = 3)]
    n: usize,
    /// Number of rings of 3 for the ring-of-rings topology.
    #[arg(long, default_value_t = 2)]
    rings: usize,
    /// Where the policy comes from.
    #[arg(long, value_enum, default_value = "exact")]
    learner: LearnerArg,
    /// Reference policy used by `--learner heuristic`.
    #[arg(long, value_enum, default_value = "dead")]
    policy: PolicyArg,
    /// Base probability that a good machine becomes faulty (default 0.05).
    #[arg(long)]
    p_fail_base: Option<f64>,
    /// Weight of faulty parents in the failure bonus (default 0.0).
    #[arg(long)]
    p_fail_bonus: Option<f64>,
    /// Base probability that a faulty machine dies (default 0.05).
    #[arg(long)]
    p_dead_base: Option<f64>,
    /// Weight of dead parents in the failure bonus (default 0.30).
    #[arg(long)]
    p_dead_bonus: Option<f64>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Exits with status 2 after a one-line message: the convention for invalid input.
fn usage_error(msg: impl std::fmt::Display) -> ! {
    eprintln!("error: {msg}");
    std::process::exit(2)
}

fn main() -> Result<ExitCode, Box<dyn std::error::Error>> {
    // clap's own messages span several lines; keep only the first, so that every invalid
    // input gives exactly one line on stderr (help and version still print in full).
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) if !e.use_stderr() => {
            e.print()?;
            return Ok(ExitCode::SUCCESS);
        }
        Err(e) => usage_error(
            e.to_string()
                .lines()
                .next()
                .unwrap_or("invalid arguments")
                .trim_start_matches("error: "),
        ),
    };

    // Every number of the model is a parameter; the command line overrides the status ones.
    let defaults = SysAdminParams::default();
    let params = SysAdminParams {
        p_fail_base: args.p_fail_base.unwrap_or(defaults.p_fail_base),
        p_fail_bonus: args.p_fail_bonus.unwrap_or(defaults.p_fail_bonus),
        p_dead_base: args.p_dead_base.unwrap_or(defaults.p_dead_base),
        p_dead_bonus: args.p_dead_bonus.unwrap_or(defaults.p_dead_bonus),
        ..defaults
    };
    let topology = match args.topology {
        TopologyArg::Chain => Topology::Chain { n: args.n },
        TopologyArg::Ring => Topology::Ring { n: args.n },
        TopologyArg::Star => Topology::Star { n: args.n },
        TopologyArg::RingOfRings => Topology::RingOfRings { rings: args.rings },
        TopologyArg::StarAndRing => Topology::StarAndRing { n: args.n },
    };
    // Validation happens once, in the constructors; any error there is the user's input
    // (a probability outside [0, 1], n = 0, a network too large to solve exactly, ...).
    let env = SysAdmin::new(topology, params).unwrap_or_else(|e| usage_error(e));
    let n = env.num_machines();
    let mdp = env.to_factored_mdp().unwrap_or_else(|e| usage_error(e));
    let started = Instant::now();
    let solver = ExactSolver::new(&mdp, ExactConfig::default()).unwrap_or_else(|e| usage_error(e));
    let x0 = solver.space().state_index(mdp.initial_state())?;

    // Both values are exact: the infinite-horizon one by bounded value iteration to 1e-10, the
    // 100-step one (what the papers' Monte-Carlo protocol estimates) by backward recursion.
    let (v_inf, v_100, policy_name) = match args.learner {
        LearnerArg::Exact => {
            let sol = solver.solve()?;
            let h = solver.evaluate_table_policy_horizon(&sol.policy, 100)?;
            (sol.values[x0], h[x0], "optimal")
        }
        LearnerArg::Heuristic => {
            let na = solver.space().num_joint_actions() as f64;
            let (pi, name) = match args.policy {
                PolicyArg::Never => (SysAdminPolicy::NeverReboot, "never"),
                PolicyArg::Dead => (SysAdminPolicy::RebootWhenDead, "dead"),
                PolicyArg::FaultyOrDead => {
                    (SysAdminPolicy::RebootWhenFaultyOrDead, "faulty-or-dead")
                }
                PolicyArg::Random => (SysAdminPolicy::UniformRandom, "random"),
            };
            if pi == SysAdminPolicy::UniformRandom {
                let uniform = |_: &[usize], p: &mut [f64]| p.fill(1.0 / na);
                let v = solver.evaluate_stochastic_policy(uniform)?;
                let h = solver.evaluate_stochastic_policy_horizon(uniform, 100)?;
                (v.values[x0], h[x0], name)
            } else {
                // The solver only hands valid states to the policy, which is total on them.
                let act = |x: &[usize], a: &mut [usize]| {
                    pi.deterministic_action(x, a)
                        .expect("deterministic policy on a valid state")
                };
                let v = solver.evaluate_policy(act)?;
                let h = solver.evaluate_policy_horizon(act, 100)?;
                (v.values[x0], h[x0], name)
            }
        }
    };
    let seconds = started.elapsed().as_secs_f64();
    let learner = match args.learner {
        LearnerArg::Exact => "exact",
        LearnerArg::Heuristic => "heuristic",
    };
    let report = serde_json::json!({
        "topology": env.topology().name(),
        "n": n,
        "learner": learner,
        "policy": policy_name,
        "value_per_agent_infinite": v_inf / n as f64,
        "value_per_agent_100": v_100 / n as f64,
        "utopic_value_per_agent_infinite": env.utopic_value_per_agent(),
        "utopic_value_per_agent_100": env.utopic_value_per_agent_horizon(100),
        "seconds": seconds,
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "{} n={n} {learner} ({policy_name}): value/agent {:.6} (infinite), {:.6} (100 steps); utopic {:.6}; {:.3}s",
            env.topology().name(),
            v_inf / n as f64,
            v_100 / n as f64,
            env.utopic_value_per_agent(),
            seconds
        );
    }
    Ok(ExitCode::SUCCESS)
}
