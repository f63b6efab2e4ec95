//! SysAdmin from the command line: one configurable run of any learner, the exact solution, or
//! a reference policy.
//!
//! ```text
//! cargo run --release --example sysadmin -- --topology star --n 3 --learner exact --json
//! cargo run --release --example sysadmin -- --topology ring --n 4 --learner heuristic --policy dead
//! cargo run --release --example sysadmin -- --topology star --n 15 --learner lspi --basis pair --json
//! cargo run --release --example sysadmin -- --topology ring-of-rings --rings 6 --learner lp
//! ```
//!
//! Learners are trained on `--samples` independent sample sets (LSPI: the spec's 600·n samples
//! from 40·n random episodes of 15 steps; online learners: their own budget) and each learned
//! greedy policy is evaluated by the spec's protocol (20 runs of 100 steps); `value_per_agent`
//! is the mean over the sets and `std` their standard deviation.
//!
//! Reference policies (`--learner heuristic`) are evaluated exactly (infinite-horizon and
//! 100-step values by the flat solver) when the flat state-action space fits the exact solver's
//! cap (SysAdmin: 18^n entries, n ≤ 5), and by the Monte-Carlo protocol alone otherwise; the
//! JSON field `evaluation` says which (`"exact"` or `"monte-carlo"`; the exact-only fields are
//! then `null`). `--learner exact` needs the flat space and refuses larger networks.
//!
//! Every computation predicts its memory and refuses above `--memory-cap` (default 4G) before
//! allocating. Errors print one `error: …` line: exit status 2 for bad flags or a refused
//! resource, 1 for an internal failure; a closed stdout ends the run quietly.

#[path = "shared/cli.rs"]
mod cli;

use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use coordinated_rl::basis::IndicatorCoding;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::sysadmin_state_basis;
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis_coded};
use coordinated_rl::eval::{
    EvalConfig, PROTOCOL_EPISODE_LENGTH, PROTOCOL_EPISODES_PER_AGENT, derive_seed,
    evaluate_with_seed, stream_rng,
};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::lspi::{LspiConfig, lspi_collected};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{ExactConfig, ExactSolver, UniformRandomPolicy};
use coordinated_rl::memory::{MemoryCap, MemoryEstimate};
use coordinated_rl::planning::{FactoredLp, LpConfig, lp_q_function};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use rayon::prelude::*;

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
    /// A hand-written reference policy (`--policy`), evaluated exactly and by Monte Carlo.
    Heuristic,
    /// Multiagent LSPI on the spec's sample protocol.
    Lspi,
    /// Coordinated Q-learning, online.
    Qlearning,
    /// Softmax policy gradient, seeded with LSPI's weights.
    PolicyGradient,
    /// Distributed-reward baseline (local Q-learning).
    Dr,
    /// Distributed-value-function baseline (local Q-learning).
    Dvf,
    /// The factored approximate LP planner (uses the model).
    Lp,
}

/// Basis for the learners and the LP.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum BasisArg {
    /// Indicators of (status, load) per machine.
    Single,
    /// Single plus indicators of (status, status) per network edge.
    Pair,
}

/// How the basis codes each scope's indicators (see `basis::IndicatorCoding`).
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum IndicatorsArg {
    /// One-hot for coordinated Q-learning (a gradient learner), independent for the others.
    Auto,
    /// Linearly independent (one joint value per scope left to the constant).
    Independent,
    /// Every joint value its own indicator.
    OneHot,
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
    /// Basis of LSPI, Q-learning, policy gradient and the LP.
    #[arg(long, value_enum, default_value = "pair")]
    basis: BasisArg,
    /// Indicator coding of the Q-function basis (auto: one-hot for qlearning, independent
    /// otherwise; the LP always uses the independent state basis).
    #[arg(long, value_enum, default_value = "auto")]
    indicators: IndicatorsArg,
    /// Independent sample sets (training repetitions) for the learners.
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// Master seed: every stochastic result is a function of it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads (default: all cores); results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Cap on the predicted memory of every computation (`4G`, `512M`, ...): refused before
    /// allocating when above it.
    #[arg(long, default_value = "4G", value_parser = cli::parse_memory_cap)]
    memory_cap: MemoryCap,
}

/// Trains `learner` on sample set `set` and returns the protocol value per agent of its greedy
/// policy.
#[allow(clippy::too_many_arguments)]
fn learn_once(
    env: &SysAdmin,
    learner: LearnerArg,
    basis: SysAdminBasis,
    coding: IndicatorCoding,
    set: u64,
    seed: u64,
    cap: MemoryCap,
    lp_q: Option<&LinearQFunction>,
) -> Result<f64, coordinated_rl::Error> {
    let eval = EvalConfig::default()
        .with_discount(SysAdminParams::default().discount)
        .with_memory_cap(cap);
    let eval_seed = derive_seed(seed, 2 * set + 1);
    let train_rng = || stream_rng(derive_seed(seed, 2 * set), 0);
    let fresh_q = || -> Result<LinearQFunction, coordinated_rl::Error> {
        let mdp = env.to_factored_mdp()?;
        LinearQFunction::new(
            sysadmin_basis_coded(env, &mdp, basis, coding)?,
            &PlanOptions::default(),
        )
    };
    let lspi_q = || -> Result<LinearQFunction, coordinated_rl::Error> {
        let mut q = fresh_q()?;
        let config = LspiConfig::default()
            .with_discount(SysAdminParams::default().discount)
            .with_memory_cap(cap);
        // The spec's protocol; where LSPI goes matrix-free the library streams the samples
        // into its compact corpus (a corpus of state vectors would need n² memory).
        let n = env.num_machines();
        let policy = UniformRandomPolicy::new(vec![2; n])?;
        lspi_collected(
            env,
            &policy,
            PROTOCOL_EPISODES_PER_AGENT.saturating_mul(n),
            PROTOCOL_EPISODE_LENGTH,
            &mut q,
            &config,
            &mut train_rng(),
        )?;
        Ok(q)
    };
    let q = match learner {
        LearnerArg::Lspi => lspi_q()?,
        LearnerArg::Qlearning => {
            let mut q = fresh_q()?;
            let config = QLearningConfig::default()
                .with_discount(SysAdminParams::default().discount)
                .with_memory_cap(cap);
            coordinated_q_learning(env, &mut q, &config, &mut train_rng())?;
            q
        }
        LearnerArg::PolicyGradient => {
            let mut q = lspi_q()?;
            let mut rng = stream_rng(derive_seed(seed, 2 * set), 1);
            let config = PolicyGradientConfig::default()
                .with_discount(SysAdminParams::default().discount)
                .with_memory_cap(cap);
            policy_gradient(env, &mut q, &config, &mut rng)?;
            q
        }
        LearnerArg::Dr | LearnerArg::Dvf => {
            let scheme = if learner == LearnerArg::Dr {
                DistributedScheme::Reward
            } else {
                DistributedScheme::ValueFunction
            };
            let report = train_distributed(
                env,
                env,
                scheme,
                &DistributedConfig::default()
                    .with_discount(SysAdminParams::default().discount)
                    .with_memory_cap(cap),
                &mut train_rng(),
            )?;
            return Ok(evaluate_with_seed(env, &report.policy, &eval, eval_seed)?.mean);
        }
        LearnerArg::Lp | LearnerArg::Exact | LearnerArg::Heuristic => match lp_q {
            Some(q) => q.clone(),
            None => {
                return Err(coordinated_rl::Error::InvalidConfig {
                    field: "--learner".into(),
                    value: format!("{learner:?}"),
                    reason: "not a learner".into(),
                });
            }
        },
    };
    Ok(evaluate_with_seed(env, &GreedyPolicy::new(q), &eval, eval_seed)?.mean)
}

/// Runs a learner over the sample sets and prints its report.
fn run_learner(env: &SysAdmin, args: &Args, learner_name: &str) -> Result<(), cli::Failure> {
    if args.samples == 0 {
        return Err(cli::Failure::input("--samples must be at least 1"));
    }
    // One value per sample set.
    let mut need = MemoryEstimate::new(format!("{} sample sets", args.samples));
    need.add::<f64>(args.samples);
    args.memory_cap.check(&need)?;
    let basis = match args.basis {
        BasisArg::Single => SysAdminBasis::Single,
        BasisArg::Pair => SysAdminBasis::Pair,
    };
    // The LP's state basis is always independent (an LP needs unique weights).
    let coding = match (args.indicators, args.learner) {
        (IndicatorsArg::Independent, _) | (_, LearnerArg::Lp) => IndicatorCoding::Independent,
        (IndicatorsArg::OneHot, _) | (IndicatorsArg::Auto, LearnerArg::Qlearning) => {
            IndicatorCoding::OneHot
        }
        (IndicatorsArg::Auto, _) => IndicatorCoding::Independent,
    };
    let threads = cli::thread_count(args.threads, args.memory_cap)?;
    let pool = cli::thread_pool(threads)?;
    let started = Instant::now();
    let lp_q = if args.learner == LearnerArg::Lp {
        let mdp = env.to_factored_mdp()?;
        let sb = sysadmin_state_basis(env, &mdp, basis)?;
        let config = LpConfig::default().with_memory_cap(args.memory_cap);
        let sol = FactoredLp::new(&mdp, &sb, &config)?.solve()?;
        Some(lp_q_function(
            &mdp,
            &sb,
            &sol.weights,
            &PlanOptions::default(),
        )?)
    } else {
        None
    };
    let values: Vec<f64> = pool.install(|| {
        (0..args.samples as u64)
            .into_par_iter()
            .map(|set| {
                learn_once(
                    env,
                    args.learner,
                    basis,
                    coding,
                    set,
                    args.seed,
                    args.memory_cap,
                    lp_q.as_ref(),
                )
            })
            .collect::<Result<_, _>>()
    })?;
    let seconds = started.elapsed().as_secs_f64();
    let m = values.len() as f64;
    let mean = values.iter().sum::<f64>() / m;
    let std = if values.len() > 1 {
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m - 1.0)).sqrt()
    } else {
        0.0
    };
    let n = env.num_machines();
    let report = serde_json::json!({
        "topology": env.topology().name(),
        "n": n,
        "learner": learner_name,
        "basis": if matches!(args.learner, LearnerArg::Dr | LearnerArg::Dvf) { "local-tabular" } else { match basis { SysAdminBasis::Single => "single", _ => "pair" } },
        "indicators": match coding { IndicatorCoding::OneHot => "one-hot", _ => "independent" },
        "value_per_agent": mean,
        "std": std,
        "values": values,
        "samples": args.samples,
        "seed": args.seed,
        "threads": threads,
        "utopic_value_per_agent_100": env.utopic_value_per_agent_horizon(100),
        "seconds": seconds,
    });
    let mut out = cli::stdout();
    if args.json {
        writeln!(out, "{report}");
    } else {
        writeln!(
            out,
            "{} n={n} {learner_name}: value/agent {mean:.4} ± {std:.4} over {} sets; utopic {:.4}; {seconds:.2}s",
            env.topology().name(),
            args.samples,
            env.utopic_value_per_agent_horizon(100),
        );
    }
    Ok(())
}

/// The flat state-action space of SysAdmin with `n` machines: 9^n states (status and load of
/// each machine) times 2^n joint actions, saturating at `u128::MAX`.
fn flat_space(n: usize) -> (u128, u128) {
    let pow = |b: u128| {
        u32::try_from(n)
            .ok()
            .and_then(|e| b.checked_pow(e))
            .unwrap_or(u128::MAX)
    };
    (pow(9), pow(2))
}

fn main() -> ExitCode {
    cli::main_with(|| run(cli::parse_args()))
}

fn run(args: Args) -> Result<(), cli::Failure> {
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
    let env = SysAdmin::new(topology, params)?;
    let n = env.num_machines();
    let learner_name = match args.learner {
        LearnerArg::Exact => "exact",
        LearnerArg::Heuristic => "heuristic",
        LearnerArg::Lspi => "lspi",
        LearnerArg::Qlearning => "qlearning",
        LearnerArg::PolicyGradient => "policy-gradient",
        LearnerArg::Dr => "dr",
        LearnerArg::Dvf => "dvf",
        LearnerArg::Lp => "lp",
    };
    if !matches!(args.learner, LearnerArg::Exact | LearnerArg::Heuristic) {
        return run_learner(&env, &args, learner_name);
    }
    let threads = cli::thread_count(args.threads, args.memory_cap)?;
    let pool = cli::thread_pool(threads)?;
    let eval = EvalConfig::default()
        .with_discount(SysAdminParams::default().discount)
        .with_memory_cap(args.memory_cap);
    let exact_config = ExactConfig::default().with_memory_cap(args.memory_cap);
    let (states, joint_actions) = flat_space(n);
    let fits = states.saturating_mul(joint_actions) <= u128::from(exact_config.max_entries);
    let (pi, policy_name) = match args.policy {
        PolicyArg::Never => (SysAdminPolicy::NeverReboot, "never"),
        PolicyArg::Dead => (SysAdminPolicy::RebootWhenDead, "dead"),
        PolicyArg::FaultyOrDead => (SysAdminPolicy::RebootWhenFaultyOrDead, "faulty-or-dead"),
        PolicyArg::Random => (SysAdminPolicy::UniformRandom, "random"),
    };
    let started = Instant::now();
    if !fits {
        if args.learner == LearnerArg::Exact {
            // The optimal policy needs the flat space; say how large it is and what to use.
            return Err(coordinated_rl::Error::FlatSpaceTooLarge {
                states,
                joint_actions,
                cap: exact_config.max_entries,
            }
            .into());
        }
        // A reference policy at any size: the Monte-Carlo protocol alone.
        let mc = pool.install(|| evaluate_with_seed(&env, &pi, &eval, args.seed))?;
        let seconds = started.elapsed().as_secs_f64();
        let report = serde_json::json!({
            "topology": env.topology().name(),
            "n": n,
            "learner": learner_name,
            "policy": policy_name,
            "evaluation": "monte-carlo",
            "value_per_agent_infinite": null,
            "value_per_agent_100": null,
            "utopic_value_per_agent_infinite": env.utopic_value_per_agent(),
            "utopic_value_per_agent_100": env.utopic_value_per_agent_horizon(100),
            "seconds": seconds,
            "value_per_agent": mc.mean,
            "std": mc.std,
        });
        let mut out = cli::stdout();
        if args.json {
            writeln!(out, "{report}");
        } else {
            writeln!(
                out,
                "Monte-Carlo protocol (20 runs x 100 steps): {:.4} ± {:.4}",
                mc.mean, mc.std
            );
            writeln!(
                out,
                "{} n={n} {learner_name} ({policy_name}): value/agent {:.4} (Monte Carlo; the flat space of {} entries is too large for exact values); utopic {:.6}; {seconds:.3}s",
                env.topology().name(),
                mc.mean,
                states.saturating_mul(joint_actions),
                env.utopic_value_per_agent(),
            );
        }
        return Ok(());
    }
    let mdp = env.to_factored_mdp()?;
    let solver = ExactSolver::new(&mdp, exact_config)?;
    let initial = mdp
        .initial_state()
        .ok_or_else(|| cli::Failure::internal("the SysAdmin model has no initial state"))?;
    let x0 = solver.space().state_index(initial)?;

    // Both values are exact: the infinite-horizon one by bounded value iteration to 1e-10, the
    // 100-step one (what the papers' Monte-Carlo protocol estimates) by backward recursion.
    let mc;
    let (v_inf, v_100, policy_name) = match args.learner {
        LearnerArg::Exact => {
            let sol = solver.solve()?;
            let h = solver.evaluate_table_policy_horizon(&sol.policy, 100)?;
            // The optimal policy under the same Monte-Carlo protocol as the learners.
            let table = solver.table_policy(&sol.policy)?;
            mc = Some(pool.install(|| evaluate_with_seed(&env, &table, &eval, args.seed))?);
            (sol.values[x0], h[x0], "optimal")
        }
        LearnerArg::Heuristic => {
            let na = solver.space().num_joint_actions() as f64;
            let name = policy_name;
            // The same Monte-Carlo protocol as the learners, beside the exact values.
            mc = Some(pool.install(|| evaluate_with_seed(&env, &pi, &eval, args.seed))?);
            if pi == SysAdminPolicy::UniformRandom {
                let uniform = |_: &[usize], p: &mut [f64]| p.fill(1.0 / na);
                let v = solver.evaluate_stochastic_policy(uniform)?;
                let h = solver.evaluate_stochastic_policy_horizon(uniform, 100)?;
                (v.values[x0], h[x0], name)
            } else {
                // The solver only hands valid states to the policy; an error would come back
                // from the evaluation.
                let act = |x: &[usize], a: &mut [usize]| pi.deterministic_action(x, a);
                let v = solver.evaluate_policy(act)?;
                let h = solver.evaluate_policy_horizon(act, 100)?;
                (v.values[x0], h[x0], name)
            }
        }
        _ => return Err(cli::Failure::internal("learners returned above")),
    };
    let seconds = started.elapsed().as_secs_f64();
    let learner = learner_name;
    let mut report = serde_json::json!({
        "topology": env.topology().name(),
        "n": n,
        "learner": learner,
        "policy": policy_name,
        "evaluation": "exact",
        "value_per_agent_infinite": v_inf / n as f64,
        "value_per_agent_100": v_100 / n as f64,
        "utopic_value_per_agent_infinite": env.utopic_value_per_agent(),
        "utopic_value_per_agent_100": env.utopic_value_per_agent_horizon(100),
        "seconds": seconds,
    });
    if let Some(mc) = &mc {
        report["value_per_agent"] = serde_json::json!(mc.mean);
        report["std"] = serde_json::json!(mc.std);
    }
    let mut out = cli::stdout();
    if args.json {
        writeln!(out, "{report}");
    } else {
        if let Some(mc) = &mc {
            writeln!(
                out,
                "Monte-Carlo protocol (20 runs x 100 steps): {:.4} ± {:.4}",
                mc.mean, mc.std
            );
        }
        writeln!(
            out,
            "{} n={n} {learner} ({policy_name}): value/agent {:.6} (infinite), {:.6} (100 steps); utopic {:.6}; {:.3}s",
            env.topology().name(),
            v_inf / n as f64,
            v_100 / n as f64,
            env.utopic_value_per_agent(),
            seconds
        );
    }
    Ok(())
}
