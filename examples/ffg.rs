//! The FireFightingGraph figure: value per agent against the number of firefighters (2 to 10),
//! for every learner of the library, the two reference policies and the exact optimum.
//!
//! ```text
//! cargo run --release --example ffg                          # all lines, 10 sets, n = 2..10
//! cargo run --release --example ffg -- --out docs            # regenerate docs/ffg.* and the README table
//! cargo run --release --example ffg -- --sets 2 --sizes 3,5 --out /tmp/ffg
//! ```
//!
//! For every size n and every one of `--sets` independent repetitions (each with its own seeds):
//! - LSPI with the single basis (the generic one: indicators of each agent's two houses) and
//!   with the FireFightingGraph pair basis (also the joint local states of adjacent agents,
//!   `firefighting_basis`; the generic pair basis is the single one on this model) on the
//!   spec's sample protocol (600·n samples from 40·n random episodes of 15 steps; both bases
//!   learn from the same samples);
//! - softmax policy gradient started from the LSPI (pair basis) weights of the same set;
//! - coordinated Q-learning with the library's defaults on the single basis with one-hot
//!   indicators (`IndicatorCoding::OneHot`: what gradient learners need);
//! - the DR and DVF baselines (tabular, on the environment's local view) with their defaults;
//! - the factored LP (single basis; model-based and deterministic, solved once per size — the
//!   pair basis is no better for it here, and 10–30 times slower);
//! - the reference policies: uniform random and "fight the hotter neighbour, ties to the left".
//!
//! Every policy is evaluated by the library's protocol, 20 runs of 100 steps from the uniform
//! initial distribution (γ = 0.95), on the dedicated simulator, all methods of one (size, set)
//! on the same runs (common random numbers); the repetitions give the error bars (±1 std),
//! which include the evaluation's own Monte-Carlo spread (20 runs from random initial
//! states). For n ≤ `--exact-max` the exact optimum (its exact 100-step value, no
//! Monte-Carlo error) is drawn as the black reference line. Results go to
//! `<out>/ffg.{csv,json,svg}`; the JSON records the whole configuration. The table printed at
//! the end is the README's.

#[path = "shared/figure.rs"]
#[allow(dead_code)]
mod figure;

use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;
use coordinated_rl::basis::{BasisKind, IndicatorCoding, local_basis, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::firefighting::{
    FireFightingGraph, FireFightingParams, FireFightingPolicy, firefighting_basis,
};
use coordinated_rl::eval::{
    EvalConfig, collect_protocol_samples, derive_seed, evaluate_with_seed, stream_rng,
};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::lspi::{LspiConfig, lspi};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{ExactConfig, Policy};
use coordinated_rl::planning::{FactoredLp, LpConfig, local_state_basis, lp_q_function};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use figure::cli;
use rayon::prelude::*;
use serde::Serialize;

/// Reproduce the FireFightingGraph figure (value per agent against the number of agents).
#[derive(Debug, Parser, Serialize)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    figure: figure::FigureArgs,
    /// Numbers of agents (comma-separated), each in 2..=64.
    #[arg(long, value_delimiter = ',', default_values_t = (2..=10).collect::<Vec<usize>>())]
    sizes: Vec<usize>,
    /// Largest n whose exact optimum is computed (3^(n+1)·2^n state-action pairs), at most 7.
    #[arg(long, default_value_t = 5)]
    exact_max: usize,
    /// Fire levels N_f of every house.
    #[arg(long, default_value_t = 3)]
    fire_levels: usize,
}

/// The lines of the figure, in legend order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Method {
    LspiSingle,
    LspiPair,
    PolicyGradient,
    QLearning,
    Lp,
    Dr,
    Dvf,
    Hotter,
    Random,
}

impl Method {
    const ALL: [Method; 9] = [
        Method::LspiSingle,
        Method::LspiPair,
        Method::PolicyGradient,
        Method::QLearning,
        Method::Lp,
        Method::Dr,
        Method::Dvf,
        Method::Hotter,
        Method::Random,
    ];

    fn key(self) -> &'static str {
        match self {
            Method::LspiSingle => "lspi_single",
            Method::LspiPair => "lspi_pair",
            Method::PolicyGradient => "pg_from_lspi",
            Method::QLearning => "qlearning",
            Method::Lp => "lp_single",
            Method::Dr => "dr",
            Method::Dvf => "dvf",
            Method::Hotter => "hotter_neighbour",
            Method::Random => "random",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Method::LspiSingle => "LSPI (single basis)",
            Method::LspiPair => "LSPI (pair basis)",
            Method::PolicyGradient => "policy gradient (from LSPI pair)",
            Method::QLearning => "coordinated Q-learning",
            Method::Lp => "LP (single basis)",
            Method::Dr => "DR",
            Method::Dvf => "DVF",
            Method::Hotter => "fight the hotter neighbour",
            Method::Random => "uniform random",
        }
    }

    fn index(self) -> u64 {
        Method::ALL.iter().position(|&m| m == self).unwrap_or(0) as u64
    }
}

/// One size of the figure.
#[derive(Debug, Serialize)]
struct Row {
    agents: usize,
    /// The exact optimum's 100-step value per agent (n ≤ `exact_max`).
    optimal: Option<f64>,
    methods: Vec<(String, figure::Stats)>,
}

/// Everything a run produces, with the configuration that produced it.
#[derive(Debug, Serialize)]
struct FfgFigure<'a> {
    name: &'static str,
    config: &'a Args,
    params: FireFightingParams,
    eval: EvalConfig,
    lspi: LspiConfig,
    policy_gradient: PolicyGradientConfig,
    qlearning: QLearningConfig,
    distributed: DistributedConfig,
    lp: LpConfig,
    rows: Vec<Row>,
    wall_seconds: f64,
    threads: usize,
}

type Res<T> = Result<T, coordinated_rl::Error>;

/// The evaluation protocol of the flags (under the run's memory cap).
fn eval_config(args: &Args) -> EvalConfig {
    EvalConfig::default()
        .with_discount(FireFightingParams::default().discount)
        .with_runs(args.figure.runs)
        .with_horizon(args.figure.horizon)
        .with_memory_cap(args.figure.memory_cap)
}

/// The learners' settings: the library's defaults under the run's memory cap.
fn pg_config(args: &Args) -> PolicyGradientConfig {
    PolicyGradientConfig::default()
        .with_discount(FireFightingParams::default().discount)
        .with_memory_cap(args.figure.memory_cap)
}

/// See [`pg_config`].
fn ql_config(args: &Args) -> QLearningConfig {
    QLearningConfig::default()
        .with_discount(FireFightingParams::default().discount)
        .with_memory_cap(args.figure.memory_cap)
}

/// See [`pg_config`].
fn distributed_config(args: &Args) -> DistributedConfig {
    DistributedConfig::default()
        .with_discount(FireFightingParams::default().discount)
        .with_memory_cap(args.figure.memory_cap)
}

/// See [`pg_config`].
fn lspi_config(args: &Args) -> LspiConfig {
    LspiConfig::default()
        .with_discount(FireFightingParams::default().discount)
        .with_memory_cap(args.figure.memory_cap)
}

/// See [`pg_config`].
fn lp_config(args: &Args) -> LpConfig {
    LpConfig::default().with_memory_cap(args.figure.memory_cap)
}

/// The seed of (size, set, method, purpose): every stochastic step has its own stream.
fn seed(args: &Args, n: usize, set: usize, method: Method, purpose: u64) -> u64 {
    derive_seed(
        args.figure.seed,
        (((n as u64) * 1000 + set as u64) * 16 + method.index()) * 4 + purpose,
    )
}

/// Values per agent of one (size, set) task group: LSPI single, LSPI pair and the policy
/// gradient seeded from it share one sample set, so they run together.
fn run_task(
    args: &Args,
    env: &FireFightingGraph,
    lp_q: Option<&LinearQFunction>,
    set: usize,
    method: Method,
) -> Res<Vec<(Method, f64)>> {
    let n = env.num_houses() - 1;
    let eval = eval_config(args);
    // Common random numbers: every method of a (size, set) is evaluated on the same runs (the
    // same initial states and uniforms), so that their differences are less noisy.
    let eval_seed = derive_seed(args.figure.seed, ((n as u64) * 1000 + set as u64) * 64 + 63);
    let value = |m: Method, pi: &(dyn Policy<Vec<usize>> + Sync)| -> Res<(Method, f64)> {
        Ok((m, evaluate_with_seed(env, &pi, &eval, eval_seed)?.mean))
    };
    let opts = PlanOptions::default();
    let mdp = env.to_factored_mdp()?;
    match method {
        Method::LspiSingle | Method::LspiPair | Method::PolicyGradient => {
            let data = collect_protocol_samples(
                env,
                &mut stream_rng(args.figure.seed, (n * 1000 + set) as u64),
            )?;
            let mut out = Vec::new();
            let mut q = LinearQFunction::new(local_basis(&mdp, BasisKind::Single)?, &opts)?;
            lspi(&mut q, &data, &lspi_config(args))?;
            out.push(value(Method::LspiSingle, &GreedyPolicy::new(&q))?);
            let basis = firefighting_basis(env, &mdp, BasisKind::Pair)?;
            let mut q = LinearQFunction::new(basis, &opts)?;
            lspi(&mut q, &data, &lspi_config(args))?;
            out.push(value(Method::LspiPair, &GreedyPolicy::new(&q))?);
            policy_gradient(
                env,
                &mut q,
                &pg_config(args),
                &mut stream_rng(seed(args, n, set, Method::PolicyGradient, 0), 0),
            )?;
            out.push(value(Method::PolicyGradient, &GreedyPolicy::new(&q))?);
            Ok(out)
        }
        Method::QLearning => {
            // Gradient steps want every joint value its own indicator (`IndicatorCoding`).
            let basis = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot)?;
            let mut q = LinearQFunction::new(basis, &opts)?;
            coordinated_q_learning(
                env,
                &mut q,
                &ql_config(args),
                &mut stream_rng(seed(args, n, set, method, 0), 0),
            )?;
            Ok(vec![value(method, &GreedyPolicy::new(&q))?])
        }
        Method::Dr | Method::Dvf => {
            let scheme = if method == Method::Dr {
                DistributedScheme::Reward
            } else {
                DistributedScheme::ValueFunction
            };
            let report = train_distributed(
                env,
                env,
                scheme,
                &distributed_config(args),
                &mut stream_rng(seed(args, n, set, method, 0), 0),
            )?;
            Ok(vec![value(method, &report.policy)?])
        }
        Method::Lp => match lp_q {
            Some(q) => Ok(vec![value(method, &GreedyPolicy::new(q))?]),
            None => Ok(Vec::new()),
        },
        Method::Hotter => Ok(vec![value(method, &FireFightingPolicy::HotterNeighbour)?]),
        Method::Random => Ok(vec![value(method, &FireFightingPolicy::UniformRandom)?]),
    }
}

/// Checks the arguments and that `--out` is a writable folder (created if missing), before
/// anything is computed.
fn check(args: &Args) -> Result<(usize, std::path::PathBuf), cli::Failure> {
    let f = &args.figure;
    if f.sets == 0 || f.runs == 0 || f.horizon == 0 {
        return Err(cli::Failure::input(
            "--sets, --runs and --horizon must be at least 1",
        ));
    }
    if args.sizes.is_empty() {
        return Err(cli::Failure::input("--sizes needs at least one size"));
    }
    if let Some(&bad) = args.sizes.iter().find(|&&n| !(2..=64).contains(&n)) {
        return Err(cli::Failure::input(format!(
            "--sizes {bad} is outside 2..=64"
        )));
    }
    if args.exact_max > 7 {
        return Err(cli::Failure::input(format!(
            "--exact-max {} is above 7 (the exact solver's flat space grows as 3^(n+1)·2^n)",
            args.exact_max
        )));
    }
    FireFightingParams {
        fire_levels: args.fire_levels,
        ..FireFightingParams::default()
    }
    .validate()?;
    let threads = cli::thread_count(f.threads, f.memory_cap)?;
    // Everything the flags decide is checked before the first computation.
    let out = cli::prepare_out_dir(&f.out)?;
    Ok((threads, out))
}

fn run(args: &Args) -> Result<FfgFigure<'_>, cli::Failure> {
    let (threads, out) = check(args)?;
    let start = Instant::now();
    let pool = cli::thread_pool(threads)?;
    let params = FireFightingParams {
        fire_levels: args.fire_levels,
        memory_cap: args.figure.memory_cap,
        ..FireFightingParams::default()
    };
    let envs: Vec<FireFightingGraph> = args
        .sizes
        .iter()
        .map(|&n| FireFightingGraph::new(n, params.clone()))
        .collect::<Res<_>>()?;
    let methods: Vec<Method> = Method::ALL
        .into_iter()
        .filter(|&m| !(args.figure.no_lp && m == Method::Lp))
        .collect();

    // Per size, in parallel: the LP (deterministic, shared by all sets) and the exact optimum.
    let per_size: Vec<(Option<LinearQFunction>, Option<f64>)> = pool.install(|| {
        envs.par_iter()
            .map(|env| -> Res<(Option<LinearQFunction>, Option<f64>)> {
                let n = env.num_houses() - 1;
                let mdp = env.to_factored_mdp()?;
                let lp = if args.figure.no_lp {
                    None
                } else {
                    let basis = local_state_basis(&mdp, BasisKind::Single)?;
                    let sol = FactoredLp::new(&mdp, &basis, &lp_config(args))?.solve()?;
                    Some(lp_q_function(
                        &mdp,
                        &basis,
                        &sol.weights,
                        &PlanOptions::default(),
                    )?)
                };
                let optimal = if n <= args.exact_max {
                    let reference = env.exact_reference(&ExactConfig::default())?;
                    Some(reference.optimal_per_agent_horizon(args.figure.horizon)?)
                } else {
                    None
                };
                Ok((lp, optimal))
            })
            .collect::<Res<_>>()
    })?;

    // LSPI single, LSPI pair and PG run as one task (they share the sample set).
    let task_methods: Vec<Method> = methods
        .iter()
        .copied()
        .filter(|m| !matches!(m, Method::LspiPair | Method::PolicyGradient))
        .collect();
    let tasks: Vec<(usize, usize, Method)> = (0..envs.len())
        .flat_map(|i| {
            let ms = &task_methods;
            (0..args.figure.sets).flat_map(move |s| ms.iter().map(move |&m| (i, s, m)))
        })
        .collect();
    let progress = figure::Progress::new("ffg", tasks.len());
    let values: Vec<Vec<(Method, f64)>> = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(i, s, m)| {
                let v = run_task(args, &envs[i], per_size[i].0.as_ref(), s, m);
                progress.inc();
                v
            })
            .collect::<Res<_>>()
    })?;
    progress.finish();

    let rows = envs
        .iter()
        .enumerate()
        .map(|(i, _)| Row {
            agents: args.sizes[i],
            optimal: per_size[i].1,
            methods: methods
                .iter()
                .map(|&m| {
                    let vals: Vec<f64> = tasks
                        .iter()
                        .zip(&values)
                        .filter(|((ti, _, _), _)| *ti == i)
                        .flat_map(|(_, v)| v.iter().filter(|(vm, _)| *vm == m).map(|(_, x)| *x))
                        .collect();
                    (m.key().to_string(), figure::Stats::of(vals))
                })
                .collect(),
        })
        .collect();
    let fig = FfgFigure {
        name: "ffg",
        config: args,
        params,
        eval: eval_config(args),
        lspi: lspi_config(args),
        policy_gradient: pg_config(args),
        qlearning: ql_config(args),
        distributed: distributed_config(args),
        lp: lp_config(args),
        rows,
        wall_seconds: start.elapsed().as_secs_f64(),
        threads,
    };
    write_outputs(&fig, &methods, &out)?;
    Ok(fig)
}

/// Writes `ffg.{csv,json,svg}` into `out` as one set (`cli::ResultSet`: temporary files, renamed
/// into place, the manifest `ffg.manifest.json` last).
fn write_outputs(fig: &FfgFigure<'_>, methods: &[Method], out: &Path) -> Result<(), cli::Failure> {
    let mut set = cli::ResultSet::new(out, "ffg");
    let mut csv = String::from("agents,method,mean,std,min,max,sets\n");
    for row in &fig.rows {
        for (key, st) in &row.methods {
            csv += &format!(
                "{},{},{:.6},{:.6},{:.6},{:.6},{}\n",
                row.agents,
                key,
                st.mean,
                st.std,
                st.min,
                st.max,
                st.values.len()
            );
        }
        if let Some(v) = row.optimal {
            csv += &format!("{},optimal,{v:.6},0,{v:.6},{v:.6},1\n", row.agents);
        }
    }
    set.add("ffg.csv", csv.as_bytes())?;
    let json = serde_json::to_string_pretty(fig)
        .map_err(|e| cli::Failure::internal(format!("cannot encode ffg.json: {e}")))?;
    set.add("ffg.json", json.as_bytes())?;
    let lines = methods
        .iter()
        .map(|&m| figure::Line {
            label: m.label().to_string(),
            points: fig
                .rows
                .iter()
                .filter_map(|r| {
                    let st = &r.methods.iter().find(|(k, _)| k == m.key())?.1;
                    Some((r.agents as f64, st.mean, st.std))
                })
                .collect(),
        })
        .collect();
    let optimal: Vec<(f64, f64, f64)> = fig
        .rows
        .iter()
        .filter_map(|r| r.optimal.map(|v| (r.agents as f64, v, 0.0)))
        .collect();
    let svg = figure::plot_chart(&figure::Chart {
        title: "FireFightingGraph: estimated value per agent".to_string(),
        y_label: format!(
            "estimated value per agent ({} steps, γ = {})",
            fig.eval.horizon,
            fig.eval
                .discount
                .map_or_else(|| "the model's".to_string(), |g| g.to_string())
        ),
        lines,
        reference: (!optimal.is_empty()).then(|| figure::Line {
            label: "exact optimum".to_string(),
            points: optimal,
        }),
        // The random line falls far below the others at small n, leaving room for the legend
        // at the lower right.
        legend_room: 0.1,
    })
    .map_err(|_| cli::Failure::internal("cannot draw ffg.svg (no finite point)"))?;
    set.add("ffg.svg", svg.as_bytes())?;
    set.commit()
}

/// The figure as a Markdown table (the README's): mean ± std per method and size.
fn print_table(fig: &FfgFigure<'_>) {
    let mut out = cli::stdout();
    let keys: Vec<&str> = fig.rows[0]
        .methods
        .iter()
        .map(|(k, _)| k.as_str())
        .collect();
    writeln!(out, "| n | optimal | {} |", keys.join(" | "));
    writeln!(out, "|---|---|{}", "---|".repeat(keys.len()));
    for r in &fig.rows {
        let opt = r.optimal.map_or("–".to_string(), |v| format!("{v:.3}"));
        let cells: Vec<String> = r
            .methods
            .iter()
            .map(|(_, st)| format!("{:.3} ± {:.3}", st.mean, st.std))
            .collect();
        writeln!(out, "| {} | {opt} | {} |", r.agents, cells.join(" | "));
    }
    writeln!(
        out,
        "wall time {:.1} s on {} threads; files in {}",
        fig.wall_seconds,
        fig.threads,
        fig.config.figure.out.display()
    );
}

fn main() -> ExitCode {
    cli::main_with(|| {
        let args: Args = cli::parse_args();
        let fig = run(&args)?;
        print_table(&fig);
        Ok(())
    })
}
