//! Coordinated against independent learning on a simulator with continuous states: the line
//! of reservoirs of `env::zoo::Reservoirs` (levels in [0, 1]; neighbours pumping together
//! lose pressure), seen through its tile coding (`basis::tiles`).
//!
//! ```text
//! cargo run --release --example continuous                     # n = 3, 5, 10; 10 seeds
//! cargo run --release --example continuous -- --learners qlearning,independent --seeds 20
//! cargo run --release --example continuous -- --features rbf --sizes 20 --seeds 3 --out /tmp/c
//! ```
//!
//! Per size, seed and feature family (`--features`: `tiles`, the tile coding of
//! `Reservoirs::basis`, and `rbf`, the normalised radial basis functions of
//! `Reservoirs::rbf_basis` read from the `Vec<f64>` state directly; each level's features over
//! its own pump, each pair of neighbours' over both pumps), with every learner's defaults:
//! coordinated Q-learning, policy gradient from scratch and LSPI (`lspi_collected` on the
//! spec's 40·n random episodes of 15 steps) on the coordinated basis, and independent
//! Q-learning (`learn::independent`) on the same features over each owner's pump only
//! (`Basis::own_actions`), with the same budget of steps. Rows are named `learner_features`. References: the uniform random
//! policy, the best pump-below-a-threshold rule (`rule`: thresholds 0.3, 0.35, 0.4, 0.5,
//! 0.6) and the best coordinated rule over the same thresholds (`yielding_rule`,
//! `Reservoirs::pump_below_yielding`: the lowest wanting reservoir pumps, its neighbours
//! yield). Values per agent by the evaluation protocol (20 runs of 100 steps, an evaluation
//! seed per seed).
//!
//! Printed: mean ± standard deviation over the seeds, each one's share of the way from random to
//! the better of the two rules, and the gap between coordinated and independent Q-learning in
//! standard errors. Written to `--out` (default `docs`) as `continuous.{csv,json,svg}` with a
//! manifest, as one set; the JSON records the configuration. Errors print one `error: …` line and
//! exit 2.

#[path = "shared/figure.rs"]
// The chart writer (`plot_chart`) and the command-line helpers of the figures' module.
#[allow(dead_code)]
mod figure;

use std::path::PathBuf;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use coordinated_rl::Basis;
use coordinated_rl::Learner;
use coordinated_rl::basis::QState;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::zoo::{Reservoirs, ReservoirsParams};
use coordinated_rl::eval::{EvalConfig, derive_seed, evaluate_with_seed, stream_rng};
use coordinated_rl::learn::fit::{Independent, SampledLspi};
use coordinated_rl::learn::lspi::LspiConfig;
use coordinated_rl::learn::policy_gradient::PolicyGradientConfig;
use coordinated_rl::learn::qlearning::QLearningConfig;
use coordinated_rl::mdp::{Policy, Simulator, UniformRandomPolicy};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use figure::cli;
use serde::Serialize;

/// The learners.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
enum LearnerArg {
    /// Coordinated Q-learning on the coordinated tile basis.
    Qlearning,
    /// Independent Q-learning on the same tiles over each owner's pump.
    Independent,
    /// Policy gradient from scratch on the coordinated basis.
    Pg,
    /// LSPI on the coordinated basis.
    Lspi,
}

/// The feature families.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
enum FeaturesArg {
    /// Tile coding of the levels (`Reservoirs::basis`).
    Tiles,
    /// Normalised radial basis functions of the levels (`Reservoirs::rbf_basis`).
    Rbf,
}

#[derive(Parser, Debug, Serialize)]
#[command(about = "Coordinated against independent learners on the continuous reservoirs")]
struct Args {
    /// Numbers of reservoirs (comma-separated), each in 2..=1000.
    #[arg(long, value_delimiter = ',', default_values_t = vec![3, 5, 10])]
    sizes: Vec<usize>,
    /// Seeds per size (at least 2, for a standard deviation).
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// Master seed; every result is a function of it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Learners (comma-separated; default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    learners: Vec<LearnerArg>,
    /// Feature families (comma-separated; default: both).
    #[arg(long, value_enum, value_delimiter = ',')]
    features: Vec<FeaturesArg>,
    /// Directory of the result files.
    #[arg(long, default_value = "docs")]
    out: PathBuf,
}

/// One (size, seed, learner or reference).
#[derive(Serialize)]
struct Run {
    size: usize,
    seed: u64,
    /// A learner's name, `random` or `rule`.
    policy: String,
    value: f64,
    seconds: f64,
}

/// One (size, learner or reference) over the seeds.
#[derive(Serialize)]
struct Summary {
    size: usize,
    policy: String,
    seeds: usize,
    mean: f64,
    std: f64,
    /// Standard error of the mean, std / √seeds.
    se: f64,
    /// (mean − random's mean) / (best rule's mean − random's mean), the best rule being the
    /// threshold or the yielding rule, whichever has the larger mean at this size.
    share_of_best_rule: f64,
    mean_seconds: f64,
}

fn main() -> std::process::ExitCode {
    cli::main_with(|| run(cli::parse_args()))
}

fn value<E, P>(env: &E, policy: &P, seed: u64) -> coordinated_rl::Result<f64>
where
    E: Simulator + Sync,
    P: Policy<E::State> + Sync,
{
    Ok(evaluate_with_seed(env, policy, &EvalConfig::default(), seed)?.mean)
}

/// Mean and sample standard deviation.
fn mean_std(v: &[f64]) -> (f64, f64) {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() as f64 - 1.0);
    (m, var.sqrt())
}

/// Value per agent against the number of reservoirs: Q-learning and policy gradient on both
/// feature families, the independent learners, the threshold rule, and the yielding rule as
/// the reference line (random acting and LSPI, far below, would flatten the rest).
fn chart(summaries: &[Summary]) -> Result<String, std::fmt::Error> {
    let line = |policy: &str, label: &str| figure::Line {
        label: label.to_string(),
        points: summaries
            .iter()
            .filter(|s| s.policy == policy)
            .map(|s| (s.size as f64, s.mean, s.std))
            .collect(),
    };
    let lines: Vec<figure::Line> = [
        ("qlearning_tiles", "coordinated Q-learning, tiles"),
        ("qlearning_rbf", "coordinated Q-learning, RBF"),
        ("pg_tiles", "policy gradient, tiles"),
        ("pg_rbf", "policy gradient, RBF"),
        ("independent_tiles", "independent Q-learning, tiles"),
        ("independent_rbf", "independent Q-learning, RBF"),
        ("rule", "best threshold rule"),
    ]
    .iter()
    .map(|(p, l)| line(p, l))
    .filter(|l| !l.points.is_empty())
    .collect();
    figure::plot_chart(&figure::Chart {
        title: "Reservoirs: coordinated and independent learners".to_string(),
        y_label: "value per agent (20 runs of 100 steps, γ = 0.95)".to_string(),
        lines,
        reference: Some(line("yielding_rule", "best yielding rule (coordinated)")),
        legend_room: 0.6,
    })
}

fn name(l: LearnerArg) -> &'static str {
    match l {
        LearnerArg::Qlearning => "qlearning",
        LearnerArg::Independent => "independent",
        LearnerArg::Pg => "pg",
        LearnerArg::Lspi => "lspi",
    }
}

/// Trains learner `l` from zero weights and returns its greedy policy's Q-function.
fn train<E>(
    l: LearnerArg,
    env: &E,
    basis: &Basis,
    own: &Basis,
    seed: u64,
) -> coordinated_rl::Result<LinearQFunction>
where
    E: Simulator + Sync,
    E::State: QState,
{
    let b = if l == LearnerArg::Independent {
        own
    } else {
        basis
    };
    let mut q = LinearQFunction::new(b.clone(), &PlanOptions::default())?;
    // The same training stream for every learner of a seed; one call shape for all four.
    let rng = &mut stream_rng(seed, 1);
    match l {
        LearnerArg::Qlearning => QLearningConfig::default().fit(env, &mut q, rng).map(drop),
        LearnerArg::Independent => Independent::default().fit(env, &mut q, rng).map(drop),
        LearnerArg::Pg => PolicyGradientConfig::default()
            .fit(env, &mut q, rng)
            .map(drop),
        // The spec's 40·n random episodes of 15 steps.
        LearnerArg::Lspi => SampledLspi::default().fit(env, &mut q, rng).map(drop),
    }?;
    Ok(q)
}

fn run(mut args: Args) -> Result<(), cli::Failure> {
    if let Some(&n) = args.sizes.iter().find(|&&n| !(2..=1000).contains(&n)) {
        return Err(cli::Failure::input(format!(
            "--sizes: {n} is outside 2..=1000"
        )));
    }
    if args.seeds < 2 {
        return Err(cli::Failure::input("--seeds must be at least 2"));
    }
    if args.learners.is_empty() {
        args.learners = vec![
            LearnerArg::Qlearning,
            LearnerArg::Independent,
            LearnerArg::Pg,
            LearnerArg::Lspi,
        ];
    }
    if args.features.is_empty() {
        args.features = vec![FeaturesArg::Tiles, FeaturesArg::Rbf];
    }
    let out_dir = cli::prepare_out_dir(&args.out)?;
    let mut out = cli::stdout();
    let mut runs = Vec::new();
    let mut summaries = Vec::new();
    for &n in &args.sizes {
        let line = Reservoirs::new(n, ReservoirsParams::default())?;
        let env = line.clone().tiled()?;
        let tiles = line.basis(env.coding())?;
        let rbf = line.rbf_basis()?;
        let bases: Vec<(FeaturesArg, Basis, Basis)> = args
            .features
            .iter()
            .map(|&f| {
                let b = if f == FeaturesArg::Tiles {
                    tiles.clone()
                } else {
                    rbf.clone()
                };
                let own = b.own_actions()?;
                Ok((f, b, own))
            })
            .collect::<coordinated_rl::Result<_>>()?;
        let random = UniformRandomPolicy::new(vec![2; n])?;
        let thresholds = [0.3, 0.35, 0.4, 0.5, 0.6];
        // Per policy: per seed (value, seconds).
        let mut names: Vec<String> = vec!["random".into(), "rule".into(), "yielding_rule".into()];
        for (f, ..) in &bases {
            let suffix = if *f == FeaturesArg::Tiles {
                "tiles"
            } else {
                "rbf"
            };
            names.extend(
                args.learners
                    .iter()
                    .map(|&l| format!("{}_{suffix}", name(l))),
            );
        }
        let mut table: Vec<Vec<(f64, f64)>> = vec![Vec::new(); names.len()];
        for s in 0..args.seeds {
            let seed = derive_seed(args.seed, (n as u64) * 1000 + s);
            table[0].push((value(&env, &random, seed)?, 0.0));
            let (mut rule, mut yielding) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
            for t in thresholds {
                rule = rule.max(value(&env, &Reservoirs::pump_below(t), seed)?);
                yielding = yielding.max(value(&env, &Reservoirs::pump_below_yielding(t), seed)?);
            }
            table[1].push((rule, 0.0));
            table[2].push((yielding, 0.0));
            let mut column = 3;
            for (f, basis, own) in &bases {
                for &l in &args.learners {
                    let t = Instant::now();
                    // The same simulator: the tiled one carries each state's tiles, the plain
                    // one its levels (the same draws, so the same evaluation runs).
                    let (v, secs) = if *f == FeaturesArg::Tiles {
                        let q = train(l, &env, basis, own, seed)?;
                        let secs = t.elapsed().as_secs_f64();
                        (value(&env, &GreedyPolicy::new(&q), seed)?, secs)
                    } else {
                        let q = train(l, &line, basis, own, seed)?;
                        let secs = t.elapsed().as_secs_f64();
                        (value(&line, &GreedyPolicy::new(&q), seed)?, secs)
                    };
                    table[column].push((v, secs));
                    column += 1;
                }
            }
            for (p, column) in names.iter().zip(&table) {
                let (v, secs) = column[column.len() - 1];
                runs.push(Run {
                    size: n,
                    seed,
                    policy: p.clone(),
                    value: v,
                    seconds: secs,
                });
            }
        }
        let stats: Vec<(f64, f64)> = table
            .iter()
            .map(|c| mean_std(&c.iter().map(|r| r.0).collect::<Vec<_>>()))
            .collect();
        let (random_mean, rule_mean) = (stats[0].0, stats[1].0.max(stats[2].0));
        let root = (args.seeds as f64).sqrt();
        for ((p, column), &(mean, std)) in names.iter().zip(&table).zip(&stats) {
            let s = Summary {
                size: n,
                policy: p.clone(),
                seeds: column.len(),
                mean,
                std,
                se: std / root,
                share_of_best_rule: (mean - random_mean) / (rule_mean - random_mean),
                mean_seconds: column.iter().map(|r| r.1).sum::<f64>() / column.len() as f64,
            };
            out.write_fmt(format_args!(
                "n {n:3} {:17} {:8.4} ± {:.4} (se {:.4}), {:5.2} of the way to the best rule, {:.2} s\n",
                s.policy, s.mean, s.std, s.se, s.share_of_best_rule, s.mean_seconds
            ));
            summaries.push(s);
        }
        let find = |p: &str| {
            summaries
                .iter()
                .rev()
                .find(|s| s.size == n && s.policy == p)
        };
        for suffix in ["tiles", "rbf"] {
            let (c, i) = (
                find(&format!("qlearning_{suffix}")),
                find(&format!("independent_{suffix}")),
            );
            if let (Some(c), Some(i)) = (c, i) {
                let gap = (c.mean - i.mean) / (c.se * c.se + i.se * i.se).sqrt();
                out.write_fmt(format_args!(
                    "n {n:3} {suffix}: coordinated − independent Q-learning {:.4} per agent = \
                     {gap:.1} standard errors\n",
                    c.mean - i.mean
                ));
            }
        }
    }
    let mut csv = String::from("size,policy,seeds,mean,std,se,share_of_best_rule,mean_seconds\n");
    for s in &summaries {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            s.size, s.policy, s.seeds, s.mean, s.std, s.se, s.share_of_best_rule, s.mean_seconds
        ));
    }
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "name": "continuous",
        "config": &args,
        "params": ReservoirsParams::default(),
        "tile_coding": "Reservoirs::tile_coding(8)",
        "rbf": "Reservoirs::rbf_basis: RbfGrid::default per level, a normalised 4 x 4 grid per pair",
        "thresholds": [0.3, 0.35, 0.4, 0.5, 0.6],
        "qlearning": QLearningConfig::default(),
        "policy_gradient": PolicyGradientConfig::default(),
        "lspi": LspiConfig::default(),
        "lspi_episodes": "40·n random episodes of 15 steps",
        "eval": EvalConfig::default(),
        "summary": summaries,
        "runs": runs,
    }))
    .map_err(|e| cli::Failure::internal(format!("cannot serialise the results: {e}")))?;
    let svg = chart(&summaries)
        .map_err(|e| cli::Failure::internal(format!("cannot draw the figure: {e}")))?;
    let mut set = cli::ResultSet::new(&out_dir, "continuous");
    set.add("continuous.csv", csv.as_bytes())?;
    set.add("continuous.json", json.as_bytes())?;
    set.add("continuous.svg", svg.as_bytes())?;
    set.commit()?;
    out.flush();
    Ok(())
}
