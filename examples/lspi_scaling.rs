//! How multiagent LSPI scales with the number of agents: SysAdmin rings, pair basis, the
//! spec's protocol (600·n samples from 40·n random episodes of 15 steps, one sample set), and
//! optionally the protocol's evaluation of the greedy policy against reboot-when-dead.
//!
//! ```text
//! cargo run --release --example lspi_scaling -- --n 10,30,100,300,1000 --threads 2 --evaluate
//! cargo run --release --example lspi_scaling -- --n 100 --solver dense --json
//! ```
//!
//! Each row reports the features k, the samples, the wall time of collecting the corpus, of
//! LSPI and of the evaluation (separately), the peak resident memory of that row (Linux: the
//! high-water mark is reset before each row), the LSPI iterations and Krylov products, and the
//! values per agent. Seeds follow the `sysadmin` example's (sample set 0), so `--n 100` gives
//! the same corpus and evaluation as `sysadmin --topology ring --n 100 --learner lspi
//! --samples 1`.

use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::{
    SysAdmin, SysAdminBasis, SysAdminParams, SysAdminPolicy, Topology, sysadmin_basis,
};
use coordinated_rl::eval::{
    EvalConfig, PROTOCOL_EPISODE_LENGTH, PROTOCOL_EPISODES_PER_AGENT, collect_protocol_samples,
    derive_seed, evaluate_with_seed, stream_rng,
};
use coordinated_rl::learn::lspi::{
    LspiConfig, LspiCorpus, LspiMethod, LspiReport, LspiSolver, lspi, lspi_corpus,
};
use coordinated_rl::mdp::UniformRandomPolicy;
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};

/// Which LSTDQ solver to run.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum SolverArg {
    /// Dense below the library's threshold, Krylov above it.
    Auto,
    /// Dense accumulation and LU.
    Dense,
    /// Matrix-free GMRES over the compact corpus.
    Krylov,
}

/// Print LSPI's scaling table on SysAdmin rings.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Ring sizes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "10,30,100,300,1000")]
    n: Vec<usize>,
    /// LSTDQ solver.
    #[arg(long, value_enum, default_value = "auto")]
    solver: SolverArg,
    /// Worker threads; results do not depend on it.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Master seed (sample set 0 of the `sysadmin` example's derivation).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also evaluate the greedy policy and reboot-when-dead by the spec's protocol.
    #[arg(long)]
    evaluate: bool,
    /// Memory cap for LSPI (e.g. 4G, 1500M).
    #[arg(long, default_value = "4G")]
    memory_cap: String,
    /// GMRES restart length (default: the library's).
    #[arg(long)]
    krylov_restart: Option<usize>,
    /// Relative residual tolerance of each Krylov solve (default: the library's).
    #[arg(long)]
    krylov_tolerance: Option<f64>,
    /// Inexact early Krylov solves: an iteration that changed a fraction c of the greedy
    /// actions is solved to max(tolerance, f · c) (default: the library's, 0 = exact).
    #[arg(long)]
    krylov_forcing: Option<f64>,
    /// Print one JSON object per row instead of a table.
    #[arg(long)]
    json: bool,
}

/// Resets the peak-RSS high-water mark (Linux; elsewhere a no-op).
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The peak resident set since the last reset, in MiB (Linux), if known.
fn peak_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// One row of the table.
fn row(args: &Args, n: usize, cap: MemoryCap) -> Result<serde_json::Value, coordinated_rl::Error> {
    reset_peak();
    let env = SysAdmin::new(Topology::Ring { n }, SysAdminParams::default())?;
    let mdp = env.to_factored_mdp()?;
    let mut q = LinearQFunction::new(
        sysadmin_basis(&env, &mdp, SysAdminBasis::Pair)?,
        &PlanOptions::default(),
    )?;
    let k = q.num_features();
    let config = LspiConfig::default()
        .with_discount(SysAdminParams::default().discount)
        .with_solver(match args.solver {
            SolverArg::Auto => LspiSolver::Auto,
            SolverArg::Dense => LspiSolver::Dense,
            SolverArg::Krylov => LspiSolver::Krylov,
        })
        .with_memory_cap(cap);
    let (restart, tolerance, forcing) = (
        args.krylov_restart.unwrap_or(config.krylov_restart),
        args.krylov_tolerance.unwrap_or(config.krylov_tolerance),
        args.krylov_forcing.unwrap_or(config.krylov_forcing),
    );
    let config = config
        .with_krylov_restart(restart)
        .with_krylov_tolerance(tolerance)
        .with_krylov_forcing(forcing);
    // The library's choice (its `Auto` rule for `--solver auto`), asked rather than copied:
    // the collection and LSPI are timed apart here, so `lspi_collected` is not used.
    let krylov = config.method_for(
        &q,
        PROTOCOL_EPISODES_PER_AGENT * n * PROTOCOL_EPISODE_LENGTH,
    ) == LspiMethod::Krylov;
    let mut rng = stream_rng(derive_seed(args.seed, 0), 0);
    let started = Instant::now();
    // Krylov rows collect straight into the compact corpus: a corpus of `Vec<usize>` states
    // at n = 1 000 would take ~29 GB.
    let (report, samples, collect_s, lspi_s): (LspiReport, usize, f64, f64) = if krylov {
        let policy = UniformRandomPolicy::new(vec![2; n])?;
        let mut corpus = LspiCorpus::collect(
            &env,
            &policy,
            PROTOCOL_EPISODES_PER_AGENT * n,
            PROTOCOL_EPISODE_LENGTH,
            &q,
            &config,
            &mut rng,
        )?;
        let collect_s = started.elapsed().as_secs_f64();
        let t = Instant::now();
        let report = lspi_corpus(&mut q, &mut corpus, &config)?;
        (report, corpus.len(), collect_s, t.elapsed().as_secs_f64())
    } else {
        let corpus = collect_protocol_samples(&env, &mut rng)?;
        let collect_s = started.elapsed().as_secs_f64();
        let t = Instant::now();
        let report = lspi(&mut q, &corpus, &config)?;
        (report, corpus.len(), collect_s, t.elapsed().as_secs_f64())
    };
    let peak = peak_mib();
    let products: usize = report.iterations.iter().map(|i| i.solver_iterations).sum();
    let mut out = serde_json::json!({
        "topology": "ring",
        "basis": "pair",
        "n": n,
        "features": k,
        "samples": samples,
        "solver": match report.solver { LspiMethod::Krylov => "krylov", _ => "dense" },
        "collect_seconds": collect_s,
        "lspi_seconds": lspi_s,
        "peak_rss_mib": peak,
        "lspi_iterations": report.num_iterations(),
        "krylov_products": products,
        "unconverged_solves": report.unconverged_solves,
        "last_residual": report.iterations.last().map(|i| i.residual),
        "products_per_iteration": report.iterations.iter().map(|i| i.solver_iterations).collect::<Vec<_>>(),
        "greedy_changes": report.iterations.iter().map(|i| i.greedy_changes).collect::<Vec<_>>(),
        "stop": format!("{:?}", report.stop),
        "threads": args.threads,
        "seed": args.seed,
        "config": config,
    });
    if args.evaluate {
        let eval = EvalConfig::default().with_discount(SysAdminParams::default().discount);
        let eval_seed = derive_seed(args.seed, 1);
        let t = Instant::now();
        let v = evaluate_with_seed(&env, &GreedyPolicy::new(&q), &eval, eval_seed)?.mean;
        let eval_s = t.elapsed().as_secs_f64();
        let dead = evaluate_with_seed(&env, &SysAdminPolicy::RebootWhenDead, &eval, eval_seed)?;
        out["value_per_agent"] = serde_json::json!(v);
        out["reboot_when_dead_per_agent"] = serde_json::json!(dead.mean);
        out["gain_per_agent"] = serde_json::json!(v - dead.mean);
        out["eval_seconds"] = serde_json::json!(eval_s);
    }
    Ok(out)
}

fn main() -> ExitCode {
    let args = Args::parse();
    let fail = |msg: String| {
        eprintln!("error: {msg}");
        ExitCode::from(2)
    };
    let cap = match MemoryCap::parse(&args.memory_cap) {
        Ok(c) => c,
        Err(e) => return fail(e.to_string()),
    };
    if args.n.iter().any(|&n| n < 3) {
        return fail("--n: every ring needs at least 3 machines".into());
    }
    let pool = match rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.max(1))
        .build()
    {
        Ok(p) => p,
        Err(e) => return fail(e.to_string()),
    };
    if !args.json {
        println!(
            "| n | features k | samples | solver | collect s | LSPI s | peak MiB | LSPI iter | Krylov products | value/agent | dead/agent | gain/agent | eval s |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    }
    for &n in &args.n {
        let r = match pool.install(|| row(&args, n, cap)) {
            Ok(r) => r,
            Err(e) => return fail(format!("n = {n}: {e}")),
        };
        if args.json {
            println!("{r}");
        } else {
            let f = |key: &str, digits: usize| {
                r[key]
                    .as_f64()
                    .map_or("–".to_string(), |v| format!("{v:.digits$}"))
            };
            println!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                n,
                r["features"],
                r["samples"],
                r["solver"].as_str().unwrap_or("?"),
                f("collect_seconds", 2),
                f("lspi_seconds", 2),
                f("peak_rss_mib", 0),
                r["lspi_iterations"],
                r["krylov_products"],
                f("value_per_agent", 4),
                f("reboot_when_dead_per_agent", 4),
                f("gain_per_agent", 4),
                f("eval_seconds", 1),
            );
        }
    }
    ExitCode::SUCCESS
}
