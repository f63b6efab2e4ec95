//! Every model-free learner on a simulator with continuous states: the line of reservoirs of
//! `env::zoo::Reservoirs`, seen through its tile coding (`basis::tiles`), with each learner's
//! defaults.
//!
//! ```text
//! cargo run --release --example reservoirs                         # n = 4, 8; 3 seeds
//! cargo run --release --example reservoirs -- --sizes 5,10,20 --seeds 2 --json
//! cargo run --release --example reservoirs -- --learners qlearning,pg --sizes 50
//! ```
//!
//! Per size and seed: the value per agent (the evaluation protocol: 20 runs of 100 steps) of
//! the uniform random policy, the best pump-below-a-threshold rule (thresholds 0.3, 0.35, 0.4,
//! 0.5), and the greedy policies of coordinated Q-learning, policy gradient from scratch and
//! LSPI (`lspi_collected` on the spec's 40·n random episodes of 15 steps), with each one's
//! share of the way from random to the rule and its training time. `--json` prints one JSON
//! object with the configuration. Errors print one `error: …` line and exit 2.

#[path = "shared/cli.rs"]
mod cli;

use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use coordinated_rl::Learner;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::zoo::{Reservoirs, ReservoirsParams, TiledReservoirs};
use coordinated_rl::eval::{EvalConfig, derive_seed, evaluate_with_seed, stream_rng};
use coordinated_rl::learn::fit::{Independent, SampledLspi};
use coordinated_rl::learn::lspi::LspiConfig;
use coordinated_rl::learn::policy_gradient::PolicyGradientConfig;
use coordinated_rl::learn::qlearning::QLearningConfig;
use coordinated_rl::mdp::{Policy, UniformRandomPolicy};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use serde::Serialize;

/// The learners.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
enum LearnerArg {
    Qlearning,
    Pg,
    Lspi,
    /// Independent Q-learning on the same tile features, each over its owner's pump only.
    Independent,
}

#[derive(Parser, Debug, Serialize)]
#[command(about = "Every model-free learner on the continuous reservoirs, through tile coding")]
struct Args {
    /// Numbers of reservoirs (comma-separated), each in 2..=1000.
    #[arg(long, value_delimiter = ',', default_values_t = vec![4, 8])]
    sizes: Vec<usize>,
    /// Seeds per size.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Master seed; every result is a function of it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Learners (comma-separated; default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    learners: Vec<LearnerArg>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// One (size, seed).
#[derive(Serialize)]
struct Row {
    size: usize,
    seed: u64,
    features: usize,
    random: f64,
    best_rule: f64,
    best_threshold: f64,
    /// (learner, value per agent, share of the way from random to the rule, seconds).
    learners: Vec<(LearnerArg, f64, f64, f64)>,
}

fn main() -> ExitCode {
    cli::main_with(|| run(cli::parse_args()))
}

fn value<P>(env: &TiledReservoirs, policy: &P, seed: u64) -> coordinated_rl::Result<f64>
where
    P: Policy<coordinated_rl::basis::TiledState<Vec<f64>>> + Sync,
{
    Ok(evaluate_with_seed(env, policy, &EvalConfig::default(), seed)?.mean)
}

fn run(mut args: Args) -> Result<(), cli::Failure> {
    if let Some(&n) = args.sizes.iter().find(|&&n| !(2..=1000).contains(&n)) {
        return Err(cli::Failure::input(format!(
            "--sizes: {n} is outside 2..=1000"
        )));
    }
    if args.seeds == 0 {
        return Err(cli::Failure::input("--seeds must be at least 1"));
    }
    if args.learners.is_empty() {
        args.learners = vec![
            LearnerArg::Qlearning,
            LearnerArg::Pg,
            LearnerArg::Lspi,
            LearnerArg::Independent,
        ];
    }
    let mut rows = Vec::new();
    let mut out = cli::stdout();
    for &n in &args.sizes {
        let line = Reservoirs::new(n, ReservoirsParams::default())?;
        let env = line.clone().tiled()?;
        let basis = line.basis(env.coding())?;
        let own = basis.own_actions()?;
        let fresh =
            |b: &coordinated_rl::Basis| LinearQFunction::new(b.clone(), &PlanOptions::default());
        let random = UniformRandomPolicy::new(vec![2; n])?;
        for s in 0..args.seeds {
            let seed = derive_seed(args.seed, (n as u64) * 1000 + s);
            let v_random = value(&env, &random, seed)?;
            let (mut best_rule, mut best_threshold) = (f64::NEG_INFINITY, 0.0);
            for t in [0.3, 0.35, 0.4, 0.5] {
                let v = value(&env, &Reservoirs::pump_below(t), seed)?;
                if v > best_rule {
                    (best_rule, best_threshold) = (v, t);
                }
            }
            let mut learners = Vec::new();
            for (k, &l) in args.learners.iter().enumerate() {
                let mut q = fresh(if l == LearnerArg::Independent {
                    &own
                } else {
                    &basis
                })?;
                let mut rng = stream_rng(seed, 1 + k as u64);
                let t = Instant::now();
                // One call shape for every learner (`Learner::fit`); LSPI on the spec's
                // 40·n random episodes of 15 steps.
                let rng = &mut rng;
                match l {
                    LearnerArg::Qlearning => {
                        QLearningConfig::default().fit(&env, &mut q, rng).map(drop)
                    }
                    LearnerArg::Independent => {
                        Independent::default().fit(&env, &mut q, rng).map(drop)
                    }
                    LearnerArg::Pg => PolicyGradientConfig::default()
                        .fit(&env, &mut q, rng)
                        .map(drop),
                    LearnerArg::Lspi => SampledLspi::default().fit(&env, &mut q, rng).map(drop),
                }?;
                let secs = t.elapsed().as_secs_f64();
                let v = value(&env, &GreedyPolicy::new(&q), seed)?;
                learners.push((l, v, (v - v_random) / (best_rule - v_random), secs));
            }
            let row = Row {
                size: n,
                seed,
                features: basis.num_features(),
                random: v_random,
                best_rule,
                best_threshold,
                learners,
            };
            if !args.json {
                let cells: Vec<String> = row
                    .learners
                    .iter()
                    .map(|(l, v, q, t)| format!("{l:?} {v:.3} ({q:.2} of the way, {t:.1} s)"))
                    .collect();
                out.write_fmt(format_args!(
                    "n {n:3} seed {s}: {} features, random {:.3}, rule (below {}) {:.3}; {}\n",
                    row.features,
                    row.random,
                    row.best_threshold,
                    row.best_rule,
                    cells.join(", ")
                ));
            }
            rows.push(row);
        }
    }
    if args.json {
        let json = serde_json::json!({
            "name": "reservoirs",
            "config": &args,
            "params": ReservoirsParams::default(),
            "qlearning": QLearningConfig::default(),
            "policy_gradient": PolicyGradientConfig::default(),
            "lspi": LspiConfig::default(),
            "eval": EvalConfig::default(),
            "rows": rows,
        });
        out.write_fmt(format_args!("{json}\n"));
    }
    out.flush();
    Ok(())
}
