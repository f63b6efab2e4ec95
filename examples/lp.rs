//! The factored approximate LP on SysAdmin: LP size, solve time, objective, and a Monte-Carlo
//! estimate of its greedy policy's value per agent.
//!
//! ```text
//! cargo run --release --example lp -- --topology star --n 15
//! cargo run --release --example lp -- --topology ring-of-rings --rings 6 --json
//! cargo run --release --features lp-faer --example lp -- --topology ring --n 15 --basis pair
//! ```
//!
//! `--features lp-faer` factors the interior-point steps' KKT systems with faer's supernodal
//! LDLᵀ (JSON field `kkt_solver`), 4–5× faster on the pair basis's LPs.
//!
//! The LP and the evaluation predict their memory and refuse above `--memory-cap` (default
//! 4G) before allocating. Errors print one `error: …` line: exit status 2 for bad flags or a
//! refused resource, 1 for an internal failure (the solver did not reach an optimum); a closed
//! stdout ends the run quietly.

#[path = "shared/cli.rs"]
mod cli;

use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use coordinated_rl::elimination::{OrderHeuristic, PlanOptions};
use coordinated_rl::env::sysadmin::SysAdminBasis;
use coordinated_rl::env::sysadmin::sysadmin_state_basis;
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
use coordinated_rl::eval::{EvalConfig, evaluate_with_seed};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::planning::{FactoredLp, KKT_SOLVER, LpConfig, StateRelevance, lp_q_function};
use coordinated_rl::qfunction::GreedyPolicy;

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

/// Value bases of the LP.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum BasisArg {
    /// Per machine, indicators of (S_i, L_i).
    Single,
    /// Single plus, per edge, indicators of (S_p, S_i).
    Pair,
}

/// State-relevance weights of the objective.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum RelevanceArg {
    /// Uniform over all states.
    Uniform,
    /// The initial state.
    Initial,
}

#[derive(Parser, Debug)]
#[command(about = "Solve SysAdmin with the factored approximate LP")]
struct Args {
    /// Network shape.
    #[arg(long, value_enum, default_value_t = TopologyArg::Star)]
    topology: TopologyArg,
    /// Number of machines (all topologies but ring-of-rings).
    #[arg(long, default_value_t = 15)]
    n: usize,
    /// Number of rings of 3 (ring-of-rings).
    #[arg(long, default_value_t = 6)]
    rings: usize,
    /// Value basis.
    #[arg(long, value_enum, default_value_t = BasisArg::Single)]
    basis: BasisArg,
    /// State-relevance weights α.
    #[arg(long, value_enum, default_value_t = RelevanceArg::Uniform)]
    relevance: RelevanceArg,
    /// Elimination-order heuristic over state and action variables: min-fill, min-degree or
    /// weighted-min-fill.
    #[arg(long, default_value = "min-fill")]
    order: OrderHeuristic,
    /// Build the LP and print its size, without solving it.
    #[arg(long)]
    size_only: bool,
    /// Monte-Carlo runs of the greedy policy.
    #[arg(long, default_value_t = 20)]
    runs: usize,
    /// Steps per run.
    #[arg(long, default_value_t = 100)]
    steps: usize,
    /// Seed of the Monte-Carlo runs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Cap on the predicted memory of the LP and the evaluation (`4G`, `512M`, ...).
    #[arg(long, default_value = "4G", value_parser = cli::parse_memory_cap)]
    memory_cap: MemoryCap,
}

fn main() -> ExitCode {
    cli::main_with(|| run(cli::parse_args()))
}

fn run(args: Args) -> Result<(), cli::Failure> {
    let topology = match args.topology {
        TopologyArg::Chain => Topology::Chain { n: args.n },
        TopologyArg::Ring => Topology::Ring { n: args.n },
        TopologyArg::Star => Topology::Star { n: args.n },
        TopologyArg::RingOfRings => Topology::RingOfRings { rings: args.rings },
        TopologyArg::StarAndRing => Topology::StarAndRing { n: args.n },
    };
    let sys = SysAdmin::new(topology, SysAdminParams::default())?;
    let mdp = sys.to_factored_mdp()?;
    let kind = match args.basis {
        BasisArg::Single => SysAdminBasis::Single,
        BasisArg::Pair => SysAdminBasis::Pair,
    };
    let basis = sysadmin_state_basis(&sys, &mdp, kind)?;
    let config = LpConfig::default()
        .with_relevance(match args.relevance {
            RelevanceArg::Uniform => StateRelevance::Uniform,
            RelevanceArg::Initial => StateRelevance::InitialState,
        })
        .with_heuristic(args.order)
        .with_memory_cap(args.memory_cap);
    // The evaluation's flags are checked before the LP is built and solved.
    let eval = EvalConfig::default()
        .with_runs(args.runs)
        .with_horizon(args.steps)
        .with_discount(mdp.discount())
        .with_memory_cap(args.memory_cap);
    eval.validate()?;
    let n = sys.num_machines();
    args.memory_cap.check(&eval.memory_estimate(
        n,
        n.saturating_mul(16),
        rayon::current_num_threads(),
    ))?;
    let mut out = cli::stdout();

    // Build (backprojections, elimination order, rows) and solve.
    let lp = FactoredLp::new(&mdp, &basis, &config)?;
    if args.size_only {
        let p = lp.program();
        writeln!(
            out,
            "LP: {} variables, {} constraints, {} nonzeros (induced width {})",
            p.num_variables(),
            p.num_constraints(),
            p.num_nonzeros(),
            lp.induced_width()
        );
        return Ok(());
    }
    let sol = lp.solve()?;
    let initial = mdp
        .initial_state()
        .ok_or_else(|| cli::Failure::internal("the SysAdmin model has no initial state"))?;
    let v0 = basis.value(&sol.weights, initial)?;

    // The greedy policy of the LP value function, evaluated by simulation.
    let q = lp_q_function(&mdp, &basis, &sol.weights, &PlanOptions::default())?;
    let per_agent = evaluate_with_seed(&sys, &GreedyPolicy::new(q), &eval, args.seed)?.mean;

    if args.json {
        let stdout = &mut out;
        let out = serde_json::json!({
            "topology": sys.topology().name(),
            "n": n,
            "basis": format!("{:?}", args.basis).to_lowercase(),
            "weights": sol.weights.len(),
            "lp_variables": sol.num_variables,
            "lp_constraints": sol.num_constraints,
            "lp_nonzeros": sol.num_nonzeros,
            "induced_width": sol.induced_width,
            "build_seconds": sol.build_seconds,
            "solve_seconds": sol.solve_seconds,
            "iterations": sol.iterations,
            "kkt_solver": KKT_SOLVER,
            "status": format!("{:?}", sol.status),
            "objective": sol.objective,
            "lp_value_x0_per_agent": v0 / n as f64,
            "policy_value_per_agent": per_agent,
        });
        writeln!(stdout, "{out}");
    } else {
        writeln!(
            out,
            "{} n={n}, {:?} basis: {} weights",
            sys.topology().name(),
            args.basis,
            sol.weights.len()
        );
        writeln!(
            out,
            "LP: {} variables, {} constraints, {} nonzeros (induced width {})",
            sol.num_variables, sol.num_constraints, sol.num_nonzeros, sol.induced_width
        );
        writeln!(
            out,
            "build {:.3} s, solve {:.3} s ({} iterations, {:?}, {KKT_SOLVER} KKT solves), objective {:.4}",
            sol.build_seconds, sol.solve_seconds, sol.iterations, sol.status, sol.objective
        );
        writeln!(out, "LP value at x0 per agent: {:.4}", v0 / n as f64);
        writeln!(
            out,
            "greedy policy, {} runs x {} steps: value per agent {per_agent:.4}",
            args.runs, args.steps
        );
    }
    Ok(())
}
