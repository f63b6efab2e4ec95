//! The learner matrix: every learner of the library, with its defaults, on every model we
//! have, at several sizes and over several seeds — the check that nothing works only where it
//! was tuned.
//!
//! ```text
//! cargo run --release --example learner_matrix                     # everything (about 14 min on 2 cores)
//! cargo run --release --example learner_matrix -- --out docs       # regenerate docs/learner_matrix.*
//! cargo run --release --example learner_matrix -- --models supply-chain,pumps --sizes 3,5 --seeds 3
//! ```
//!
//! **Models** (`--models`): SysAdmin on its five topologies (`sysadmin-chain`, `-ring`,
//! `-star`, `-ring-of-rings`, `-star-and-ring`), FireFightingGraph (`ffg`), and four models
//! that no learner was tuned on: the supply line and the repair crew of `env::zoo`, and the
//! `pumps` and `chorded-ring` models that the tests build themselves
//! (`tests/common/models.rs`). Every model is used through its `FactoredMdp` only: the same
//! generic simulator, generic bases and generic local view for all.
//!
//! **Sizes** (`--sizes`, default 3, 5, 10, 50): the number of agents; ring-of-rings has
//! 3 × rings machines and maps 3, 5, 10, 50 to 6, 9, 15, 51 (2, 3, 5, 17 rings).
//!
//! **Learners** (`--learners`), each with the library's defaults (only the discount is the
//! model's): `lspi_single` and `lspi_pair` (generic local bases, independent indicators,
//! the spec's 600·n samples from random episodes), `qlearning` (coordinated Q-learning,
//! one-hot pair basis), `pg_scratch` (softmax policy gradient from zero weights, one-hot pair
//! basis), `pg_lspi` (policy gradient from `lspi_pair`'s weights), `lp_single` (the factored
//! LP, single state basis; deterministic), `dr` and `dvf` (tabular baselines on the generic
//! local view), `random` (uniform) and `hand` (the model's best hand-written rule).
//! Opt-in (`--learners lspi-rounds,...`, not in the default run, whose 15-minute budget it
//! would exceed): `lspi_rounds` (`lspi_rounds`: the same 600·n sample budget and pair basis
//! as `lspi_pair`, collected in 6 rounds, each after the first from the ε-greedy policy of
//! the weights fitted so far).
//!
//! **Scores.** Where the flat model fits the exact solver (n ≤ `--exact-max`), every policy
//! is scored by its exact 100-step value from the initial distribution, and a cell holds
//! q = (V − V_random) / (V* − V_random) per seed (V* the optimal policy's exact 100-step value).
//! Elsewhere every policy is scored by the Monte-Carlo protocol (20 runs of 100 steps, the
//! same runs for every learner of one seed), and a cell holds the value relative to the best
//! method of its column, (V − V_random) / (V_best − V_random), V_best the best mean of the
//! column. A run that fails (any error: divergence, a singular system, a refused resource)
//! is counted in `failed` and has no value. Wall time is per training run.
//!
//! Seeds: run (model, size, seed, learner, purpose) draws from `derive_seed(--seed, id)`, so
//! results do not depend on the thread count. The files `learner_matrix.{csv,json,svg}` go to
//! `--out` as one set (see `shared/cli.rs`); the JSON records the whole configuration.

#[path = "shared/figure.rs"]
#[allow(dead_code)]
mod figure;
#[path = "../tests/common/models.rs"]
mod models;

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use coordinated_rl::basis::{BasisKind, IndicatorCoding, local_basis, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::firefighting::{
    FireFightingGraph, FireFightingParams, FireFightingPolicy,
};
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use coordinated_rl::env::zoo::{
    LocalRule, RepairCrew, RepairCrewParams, SupplyChain, SupplyChainParams,
};
use coordinated_rl::eval::{
    EvalConfig, PROTOCOL_EPISODE_LENGTH, PROTOCOL_EPISODES_PER_AGENT,
    collect_protocol_samples_capped, derive_seed, evaluate_with_seed, stream_rng,
};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::lspi::{LspiConfig, LspiRounds, lspi, lspi_rounds};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{
    ExactConfig, ExactSolver, FactoredLocalView, FactoredMdp, Policy, UniformRandomPolicy,
};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::planning::{FactoredLp, LpConfig, local_state_basis, lp_q_function};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
use figure::cli;
use rayon::prelude::*;
use serde::Serialize;

/// The models of the matrix.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
enum ModelArg {
    SysadminChain,
    SysadminRing,
    SysadminStar,
    SysadminRingOfRings,
    SysadminStarAndRing,
    Ffg,
    SupplyChain,
    RepairCrew,
    Pumps,
    ChordedRing,
}

impl ModelArg {
    const ALL: [ModelArg; 10] = [
        ModelArg::SysadminChain,
        ModelArg::SysadminRing,
        ModelArg::SysadminStar,
        ModelArg::SysadminRingOfRings,
        ModelArg::SysadminStarAndRing,
        ModelArg::Ffg,
        ModelArg::SupplyChain,
        ModelArg::RepairCrew,
        ModelArg::Pumps,
        ModelArg::ChordedRing,
    ];

    fn key(self) -> &'static str {
        match self {
            ModelArg::SysadminChain => "sysadmin-chain",
            ModelArg::SysadminRing => "sysadmin-ring",
            ModelArg::SysadminStar => "sysadmin-star",
            ModelArg::SysadminRingOfRings => "sysadmin-ring-of-rings",
            ModelArg::SysadminStarAndRing => "sysadmin-star-and-ring",
            ModelArg::Ffg => "ffg",
            ModelArg::SupplyChain => "supply-chain",
            ModelArg::RepairCrew => "repair-crew",
            ModelArg::Pumps => "pumps",
            ModelArg::ChordedRing => "chorded-ring",
        }
    }

    fn index(self) -> u64 {
        ModelArg::ALL.iter().position(|&m| m == self).unwrap_or(0) as u64
    }

    /// The model at `size` and its best hand-written rule.
    fn build(self, size: usize) -> Result<(FactoredMdp, HandRule), coordinated_rl::Error> {
        let sysadmin = |topology: Topology| -> Result<(FactoredMdp, HandRule), _> {
            let sys = SysAdmin::new(topology, SysAdminParams::default())?;
            Ok((
                sys.to_factored_mdp()?,
                Box::new(SysAdminPolicy::RebootWhenFaultyOrDead) as HandRule,
            ))
        };
        match self {
            ModelArg::SysadminChain => sysadmin(Topology::Chain { n: size }),
            ModelArg::SysadminRing => sysadmin(Topology::Ring { n: size }),
            ModelArg::SysadminStar => sysadmin(Topology::Star { n: size }),
            ModelArg::SysadminRingOfRings => sysadmin(Topology::RingOfRings { rings: rings(size) }),
            ModelArg::SysadminStarAndRing => sysadmin(Topology::StarAndRing { n: size }),
            ModelArg::Ffg => {
                let ffg = FireFightingGraph::new(size, FireFightingParams::default())?;
                Ok((
                    ffg.to_factored_mdp()?,
                    Box::new(FireFightingPolicy::HotterNeighbour),
                ))
            }
            ModelArg::SupplyChain => {
                let m = SupplyChain::new(size, SupplyChainParams::default())?;
                Ok((m.to_factored_mdp()?, Box::new(m.base_stock_policy())))
            }
            ModelArg::RepairCrew => {
                let m = RepairCrew::new(size, RepairCrewParams::default())?;
                Ok((m.to_factored_mdp()?, Box::new(m.hand_policy())))
            }
            ModelArg::Pumps => Ok((
                models::pumps(size),
                Box::new(LocalRule::new(
                    "pump while not full",
                    size,
                    vec![2; size],
                    models::pumps_rule,
                )),
            )),
            ModelArg::ChordedRing => Ok((
                models::chorded_ring(size),
                Box::new(LocalRule::new(
                    "repair when failed",
                    size,
                    vec![2; size],
                    models::chorded_ring_rule,
                )),
            )),
        }
    }
}

/// Rings of 3 of ring-of-rings at matrix size `size` (3, 5, 10, 50 → 2, 3, 5, 17).
fn rings(size: usize) -> usize {
    match size {
        0..=3 => 2,
        4..=5 => 3,
        6..=10 => size / 2,
        _ => size.div_ceil(3),
    }
}

type HandRule = Box<dyn Policy<Vec<usize>> + Send + Sync>;

/// The learners and reference policies of the matrix.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
enum LearnerArg {
    LspiSingle,
    LspiPair,
    Qlearning,
    PgScratch,
    PgLspi,
    LpSingle,
    Dr,
    Dvf,
    Random,
    Hand,
    LspiRounds,
}

impl LearnerArg {
    const ALL: [LearnerArg; 10] = [
        LearnerArg::LspiSingle,
        LearnerArg::LspiPair,
        LearnerArg::Qlearning,
        LearnerArg::PgScratch,
        LearnerArg::PgLspi,
        LearnerArg::LpSingle,
        LearnerArg::Dr,
        LearnerArg::Dvf,
        LearnerArg::Random,
        LearnerArg::Hand,
    ];

    fn key(self) -> &'static str {
        match self {
            LearnerArg::LspiSingle => "lspi_single",
            LearnerArg::LspiPair => "lspi_pair",
            LearnerArg::Qlearning => "qlearning",
            LearnerArg::PgScratch => "pg_scratch",
            LearnerArg::PgLspi => "pg_lspi",
            LearnerArg::LpSingle => "lp_single",
            LearnerArg::Dr => "dr",
            LearnerArg::Dvf => "dvf",
            LearnerArg::Random => "random",
            LearnerArg::Hand => "hand",
            LearnerArg::LspiRounds => "lspi_rounds",
        }
    }

    fn index(self) -> u64 {
        // Opt-in learners come after the default ones, so that adding one changes no seed.
        match self {
            LearnerArg::LspiRounds => LearnerArg::ALL.len() as u64,
            _ => LearnerArg::ALL.iter().position(|&m| m == self).unwrap_or(0) as u64,
        }
    }

    /// Deterministic methods run once per cell, not once per seed.
    fn deterministic(self) -> bool {
        matches!(self, LearnerArg::LpSingle | LearnerArg::Hand)
    }
}

/// Every learner × every model × several sizes × several seeds, with the defaults.
#[derive(Debug, Parser, Serialize)]
#[command(version, about)]
struct Args {
    /// Models (comma-separated; default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    models: Vec<ModelArg>,
    /// Learners and reference policies (comma-separated; default: all but the opt-in
    /// `lspi-rounds`).
    #[arg(long, value_enum, value_delimiter = ',')]
    learners: Vec<LearnerArg>,
    /// Numbers of agents (comma-separated), each in 2..=200.
    #[arg(long, value_delimiter = ',', default_values_t = vec![3, 5, 10, 50])]
    sizes: Vec<usize>,
    /// Seeds (independent training runs) per cell.
    #[arg(long, default_value_t = 10)]
    seeds: usize,
    /// Master seed; every result is a function of it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Largest number of agents scored exactly (when the flat model fits the exact solver).
    #[arg(long, default_value_t = 5)]
    exact_max: usize,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Output folder of learner_matrix.{csv,json,svg}.
    #[arg(long, default_value = "results")]
    out: PathBuf,
    /// Cap on the predicted memory of every computation (`4G`, `512M`, ...).
    #[arg(long, default_value = "4G", value_parser = cli::parse_memory_cap)]
    memory_cap: MemoryCap,
}

/// One (model, size) of the matrix: the model, its references and the deterministic policies.
struct Cell {
    model: ModelArg,
    size: usize,
    mdp: FactoredMdp,
    hand: HandRule,
    /// The exact solver and the optimal policy's table, where the flat model fits.
    exact: Option<(ExactSolver, Vec<usize>)>,
    /// The LP's greedy Q-function (when `lp_single` runs), or the error it ended with.
    lp: Option<Result<LinearQFunction, String>>,
    lp_seconds: f64,
}

/// What one training run produced, before scoring.
enum Outcome {
    /// A policy table over the flat states (exact cells).
    Table(Vec<usize>),
    /// The Monte-Carlo protocol's value per agent (other cells).
    Value(f64),
    /// The run's error.
    Failed(String),
}

/// One training run of one learner.
struct Run {
    cell: usize,
    learner: LearnerArg,
    outcome: Outcome,
    seconds: f64,
}

/// LSPI's Q-function (pair basis) of one (cell, seed), or its error, with its training time.
type LspiCache = (Result<LinearQFunction, String>, f64);

/// What a training run needs besides its learner.
struct Ctx<'a> {
    cell: &'a Cell,
    seed: usize,
    master: u64,
    cap: MemoryCap,
    lspi_pair: &'a LspiCache,
}

impl Ctx<'_> {
    /// LSPI pair of this (cell, seed), from the cache, and its training time.
    fn lspi_pair(&self) -> Result<(LinearQFunction, f64), coordinated_rl::Error> {
        match &self.lspi_pair.0 {
            Ok(q) => Ok((q.clone(), self.lspi_pair.1)),
            Err(e) => Err(coordinated_rl::Error::InvalidConfig {
                field: "lspi_pair".into(),
                value: "failed".into(),
                reason: e.clone(),
            }),
        }
    }
}

/// The summary of one (model, size, learner).
#[derive(Debug, Serialize)]
struct Entry {
    model: &'static str,
    size: usize,
    agents: usize,
    learner: &'static str,
    /// "exact" (q per seed) or "monte-carlo" (value relative to the column's best).
    scoring: &'static str,
    /// q (exact) or the relative value (Monte Carlo), per successful seed.
    scores: Vec<f64>,
    score_mean: Option<f64>,
    score_min: Option<f64>,
    /// Value per agent (exact 100-step value, or the protocol's estimate), per successful seed.
    values: Vec<f64>,
    value_mean: Option<f64>,
    value_std: Option<f64>,
    runs: usize,
    failed: usize,
    /// The first failure's message.
    failure: Option<String>,
    /// Mean wall time of one training run, seconds.
    seconds: f64,
}

/// Per-cell reference values.
#[derive(Debug, Serialize)]
struct Reference {
    model: &'static str,
    size: usize,
    agents: usize,
    scoring: &'static str,
    /// Exact 100-step value per agent of the optimal policy (exact cells).
    optimal: Option<f64>,
    /// Value per agent of the uniform random policy (exact, or Monte-Carlo mean).
    random: Option<f64>,
    /// The best mean value per agent over the methods (Monte-Carlo cells).
    best: Option<f64>,
    best_method: Option<&'static str>,
}

#[derive(Serialize)]
struct Output<'a> {
    name: &'static str,
    config: &'a Args,
    lspi: LspiConfig,
    qlearning: QLearningConfig,
    policy_gradient: PolicyGradientConfig,
    distributed: DistributedConfig,
    lp: LpConfig,
    eval: EvalConfig,
    references: Vec<Reference>,
    entries: Vec<Entry>,
    wall_seconds: f64,
    threads: usize,
}

fn main() -> ExitCode {
    cli::main_with(|| run(cli::parse_args()))
}

/// The evaluation protocol, with the model's discount.
fn eval_config(cap: MemoryCap, discount: f64) -> EvalConfig {
    EvalConfig::default()
        .with_memory_cap(cap)
        .with_discount(discount)
}

const HORIZON: usize = 100;

fn run(mut args: Args) -> Result<(), cli::Failure> {
    if args.models.is_empty() {
        args.models = ModelArg::ALL.to_vec();
    }
    if args.learners.is_empty() {
        args.learners = LearnerArg::ALL.to_vec();
    }
    if args.seeds == 0 || args.seeds > 1000 {
        return Err(cli::Failure::input("--seeds must lie in 1..=1000"));
    }
    if args.sizes.is_empty() || args.sizes.iter().any(|&n| !(2..=200).contains(&n)) {
        return Err(cli::Failure::input("--sizes must lie in 2..=200"));
    }
    let threads = cli::thread_count(args.threads, args.memory_cap)?;
    let pool = cli::thread_pool(threads)?;
    let out_dir = cli::prepare_out_dir(&args.out)?;
    let started = Instant::now();
    let cells: Vec<(ModelArg, usize)> = args
        .models
        .iter()
        .flat_map(|&m| args.sizes.iter().map(move |&n| (m, n)))
        .collect();
    let cap = args.memory_cap;
    let exact_max = args.exact_max;
    let want_lp = args.learners.contains(&LearnerArg::LpSingle);
    let progress = figure::Progress::new("learner matrix: cells", cells.len());
    let cells: Vec<Cell> = pool.install(|| {
        cells
            .par_iter()
            .map(|&(model, size)| {
                let c = build_cell(model, size, cap, exact_max, want_lp);
                progress.inc();
                c
            })
            .collect::<Result<_, _>>()
    })?;
    progress.finish();
    let tasks: Vec<(usize, LearnerArg, usize)> = (0..cells.len())
        .flat_map(|c| {
            args.learners.iter().flat_map(move |&l| {
                let seeds = if l.deterministic() { 1 } else { args.seeds };
                (0..seeds).map(move |s| (c, l, s))
            })
        })
        .collect();
    let progress = figure::Progress::new("learner matrix: runs", tasks.len());
    // LSPI (pair basis) once per (cell, seed), for `lspi_pair` and `pg_lspi`, before the
    // other runs (a run waiting on another's result inside rayon could deadlock).
    let want_pair = args
        .learners
        .iter()
        .any(|l| matches!(l, LearnerArg::LspiPair | LearnerArg::PgLspi));
    let cache: Vec<LspiCache> = pool.install(|| {
        (0..cells.len() * args.seeds)
            .into_par_iter()
            .map(|i| {
                if !want_pair {
                    return (Err("not run".into()), 0.0);
                }
                let (c, seed) = (i / args.seeds, i % args.seeds);
                let t = Instant::now();
                let q = lspi_q(&cells[c], BasisKind::Pair, seed, args.seed, cap)
                    .map_err(|e| e.to_string());
                (q, t.elapsed().as_secs_f64())
            })
            .collect()
    });
    let runs: Vec<Run> = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(c, learner, seed)| {
                let t = Instant::now();
                let ctx = Ctx {
                    cell: &cells[c],
                    seed,
                    master: args.seed,
                    cap,
                    lspi_pair: &cache[c * args.seeds + seed],
                };
                let (outcome, extra) = match train(&ctx, learner) {
                    Ok(o) => o,
                    Err(e) => (Outcome::Failed(e.to_string()), 0.0),
                };
                progress.inc();
                Run {
                    cell: c,
                    learner,
                    outcome,
                    seconds: t.elapsed().as_secs_f64()
                        + extra
                        + if learner == LearnerArg::LpSingle {
                            cells[c].lp_seconds
                        } else {
                            0.0
                        },
                }
            })
            .collect()
    });
    progress.finish();
    // Exact scores: every table of a cell in one batched evaluation.
    let progress = figure::Progress::new("learner matrix: exact scores", cells.len());
    let scored: Vec<CellScores> = pool.install(|| {
        (0..cells.len())
            .into_par_iter()
            .map(|c| {
                let s = score_cell(&cells[c], c, &runs, args.seed, cap);
                progress.inc();
                s
            })
            .collect::<Result<_, _>>()
    })?;
    progress.finish();
    let (references, entries) = summarise(&cells, &runs, &scored, &args);
    let wall_seconds = started.elapsed().as_secs_f64();
    let output = Output {
        name: "learner_matrix",
        config: &args,
        lspi: LspiConfig::default(),
        qlearning: QLearningConfig::default(),
        policy_gradient: PolicyGradientConfig::default(),
        distributed: DistributedConfig::default(),
        lp: LpConfig::default(),
        // Each cell evaluates with its model's own discount (`eval_config`).
        eval: EvalConfig::default().with_memory_cap(cap),
        references,
        entries,
        wall_seconds,
        threads,
    };
    let json = serde_json::to_string_pretty(&output)
        .map_err(|e| cli::Failure::internal(format!("json: {e}")))?;
    let svg = heat_map(&output, &args).map_err(|e| cli::Failure::internal(format!("svg: {e}")))?;
    let mut set = cli::ResultSet::new(&out_dir, "learner_matrix");
    set.add("learner_matrix.csv", csv(&output).as_bytes())?;
    set.add("learner_matrix.json", json.as_bytes())?;
    set.add("learner_matrix.svg", svg.as_bytes())?;
    set.commit()?;
    print_summary(&output, &args);
    Ok(())
}

/// Builds a cell: the model, its exact reference where it fits, the LP.
fn build_cell(
    model: ModelArg,
    size: usize,
    cap: MemoryCap,
    exact_max: usize,
    want_lp: bool,
) -> Result<Cell, coordinated_rl::Error> {
    let (mdp, hand) = model.build(size)?;
    let exact = if mdp.num_agents() <= exact_max {
        match ExactSolver::new(&mdp, ExactConfig::default().with_memory_cap(cap)) {
            Ok(solver) => {
                let policy = solver.solve()?.policy;
                Some((solver, policy))
            }
            Err(coordinated_rl::Error::FlatSpaceTooLarge { .. }) => None,
            Err(e) => return Err(e),
        }
    } else {
        None
    };
    let t = Instant::now();
    let lp = want_lp.then(|| {
        let solve = || -> Result<LinearQFunction, coordinated_rl::Error> {
            let basis = local_state_basis(&mdp, BasisKind::Single)?;
            let config = LpConfig::default().with_memory_cap(cap);
            let sol = FactoredLp::new(&mdp, &basis, &config)?.solve()?;
            lp_q_function(&mdp, &basis, &sol.weights, &PlanOptions::default())
        };
        solve().map_err(|e| e.to_string())
    });
    Ok(Cell {
        model,
        size,
        mdp,
        hand,
        exact,
        lp,
        lp_seconds: t.elapsed().as_secs_f64(),
    })
}

/// The seed of (cell, seed, learner, purpose).
fn run_seed(master: u64, cell: &Cell, seed: usize, learner: u64, purpose: u64) -> u64 {
    let id = ((cell.model.index() * 1000 + cell.size as u64) * 1000 + seed as u64) * 64
        + learner * 4
        + purpose;
    derive_seed(master, id)
}

/// A fresh Q-function over a generic local basis of the cell's model.
fn fresh_q(
    mdp: &FactoredMdp,
    kind: BasisKind,
    coding: IndicatorCoding,
) -> Result<LinearQFunction, coordinated_rl::Error> {
    LinearQFunction::new(
        local_basis_coded(mdp, kind, coding)?,
        &PlanOptions::default(),
    )
}

/// LSPI with the defaults on the spec's sample protocol; the sample set depends on (cell,
/// seed) only, so both bases and `pg_lspi` learn from the same samples.
fn lspi_q(
    cell: &Cell,
    kind: BasisKind,
    seed: usize,
    master: u64,
    cap: MemoryCap,
) -> Result<LinearQFunction, coordinated_rl::Error> {
    let mdp = &cell.mdp;
    let mut q = LinearQFunction::new(local_basis(mdp, kind)?, &PlanOptions::default())?;
    let data = collect_protocol_samples_capped(
        mdp,
        cap,
        &mut stream_rng(run_seed(master, cell, seed, 63, 0), 0),
    )?;
    let config = LspiConfig::default()
        .with_discount(mdp.discount())
        .with_memory_cap(cap);
    lspi(&mut q, &data, &config)?;
    Ok(q)
}

/// Trains `learner` once and scores its policy (Monte Carlo) or tabulates it (exact cells);
/// also returns the seconds of a cached LSPI run it used but did not time itself.
fn train(ctx: &Ctx<'_>, learner: LearnerArg) -> Result<(Outcome, f64), coordinated_rl::Error> {
    let (cell, seed, master, cap) = (ctx.cell, ctx.seed, ctx.master, ctx.cap);
    let mdp = &cell.mdp;
    let gamma = mdp.discount();
    let rng = |purpose| stream_rng(run_seed(master, cell, seed, learner.index(), purpose), 0);
    let mut extra = 0.0;
    let policy: Box<dyn Policy<Vec<usize>> + Send + Sync> = match learner {
        LearnerArg::LspiSingle => Box::new(GreedyPolicy::new(lspi_q(
            cell,
            BasisKind::Single,
            seed,
            master,
            cap,
        )?)),
        LearnerArg::LspiPair => {
            let (q, secs) = ctx.lspi_pair()?;
            extra = secs;
            Box::new(GreedyPolicy::new(q))
        }
        LearnerArg::LspiRounds => {
            let mut q =
                LinearQFunction::new(local_basis(mdp, BasisKind::Pair)?, &PlanOptions::default())?;
            let config = LspiConfig::default()
                .with_discount(gamma)
                .with_memory_cap(cap);
            let n = mdp.num_agents();
            lspi_rounds(
                mdp,
                PROTOCOL_EPISODES_PER_AGENT * n,
                PROTOCOL_EPISODE_LENGTH,
                &LspiRounds::default(),
                &mut q,
                &config,
                &mut rng(0),
            )?;
            Box::new(GreedyPolicy::new(q))
        }
        LearnerArg::Qlearning => {
            let mut q = fresh_q(mdp, BasisKind::Pair, IndicatorCoding::OneHot)?;
            let config = QLearningConfig::default()
                .with_discount(gamma)
                .with_memory_cap(cap);
            coordinated_q_learning(mdp, &mut q, &config, &mut rng(0))?;
            Box::new(GreedyPolicy::new(q))
        }
        LearnerArg::PgScratch | LearnerArg::PgLspi => {
            let mut q = if learner == LearnerArg::PgScratch {
                fresh_q(mdp, BasisKind::Pair, IndicatorCoding::OneHot)?
            } else {
                let (q, secs) = ctx.lspi_pair()?;
                extra = secs;
                q
            };
            let config = PolicyGradientConfig::default()
                .with_discount(gamma)
                .with_memory_cap(cap);
            policy_gradient(mdp, &mut q, &config, &mut rng(0))?;
            Box::new(GreedyPolicy::new(q))
        }
        LearnerArg::LpSingle => match &cell.lp {
            Some(Ok(q)) => Box::new(GreedyPolicy::new(q.clone())),
            Some(Err(e)) => return Ok((Outcome::Failed(e.clone()), 0.0)),
            None => return Ok((Outcome::Failed("the LP was not solved".into()), 0.0)),
        },
        LearnerArg::Dr | LearnerArg::Dvf => {
            let scheme = if learner == LearnerArg::Dr {
                DistributedScheme::Reward
            } else {
                DistributedScheme::ValueFunction
            };
            let view = FactoredLocalView::new(mdp)?;
            let config = DistributedConfig::default()
                .with_discount(gamma)
                .with_memory_cap(cap);
            Box::new(train_distributed(mdp, &view, scheme, &config, &mut rng(0))?.policy)
        }
        LearnerArg::Random => {
            if cell.exact.is_some() {
                // Scored exactly as a stochastic policy in `score_cell`.
                return Ok((Outcome::Table(Vec::new()), 0.0));
            }
            Box::new(UniformRandomPolicy::new(mdp.action_counts().to_vec())?)
        }
        LearnerArg::Hand => return Ok((outcome(cell, &*cell.hand, seed, master, cap)?, 0.0)),
    };
    Ok((outcome(cell, &*policy, seed, master, cap)?, extra))
}

/// The policy's table (exact cells) or its Monte-Carlo value per agent, on the evaluation
/// runs of `seed` (the same for every learner).
fn outcome(
    cell: &Cell,
    policy: &(dyn Policy<Vec<usize>> + Send + Sync),
    seed: usize,
    master: u64,
    cap: MemoryCap,
) -> Result<Outcome, coordinated_rl::Error> {
    match &cell.exact {
        Some((solver, _)) => {
            let space = solver.space();
            let mut x = vec![0; cell.mdp.num_state_vars()];
            let mut a = vec![0; cell.mdp.num_agents()];
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
            let table = (0..space.num_states())
                .map(|i| {
                    space.state_into(i, &mut x)?;
                    policy.act(&x, &mut a, &mut rng)?;
                    space.joint_action_index(&a)
                })
                .collect::<Result<Vec<_>, _>>()?;
            Ok(Outcome::Table(table))
        }
        None => {
            let eval_seed = run_seed(master, cell, seed, 62, 0);
            let v = evaluate_with_seed(
                &cell.mdp,
                &policy,
                &eval_config(cap, cell.mdp.discount()),
                eval_seed,
            )?;
            Ok(Outcome::Value(v.mean))
        }
    }
}

/// Exact values per agent of a cell's runs (index into `runs`), and of its references.
struct CellScores {
    values: Vec<(usize, f64)>,
    optimal: Option<f64>,
    random: Option<f64>,
}

/// The exact 100-step value per agent of every table of cell `c`, in one batched evaluation.
fn score_cell(
    cell: &Cell,
    c: usize,
    runs: &[Run],
    master: u64,
    _cap: MemoryCap,
) -> Result<CellScores, coordinated_rl::Error> {
    let _ = master;
    let Some((solver, optimal)) = &cell.exact else {
        return Ok(CellScores {
            values: Vec::new(),
            optimal: None,
            random: None,
        });
    };
    let n = cell.mdp.num_agents() as f64;
    let mut idx = Vec::new();
    let mut tables: Vec<&[usize]> = vec![optimal.as_slice()];
    for (i, r) in runs.iter().enumerate() {
        if let (true, Outcome::Table(t)) = (r.cell == c, &r.outcome)
            && !t.is_empty()
        {
            idx.push(i);
            tables.push(t);
        }
    }
    let values = solver.evaluate_table_policies_horizon(&tables, HORIZON)?;
    let per_agent = |v: &[f64]| solver.initial_value(v).map(|x| x / n);
    let optimal = per_agent(&values[0])?;
    let k = solver.space().num_joint_actions() as f64;
    let random = solver.evaluate_stochastic_policy_horizon(|_, p| p.fill(1.0 / k), HORIZON)?;
    let random = per_agent(&random)?;
    let scored = idx
        .iter()
        .zip(&values[1..])
        .map(|(&i, v)| per_agent(v).map(|x| (i, x)))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(CellScores {
        values: scored,
        optimal: Some(optimal),
        random: Some(random),
    })
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn std(v: &[f64]) -> Option<f64> {
    let m = mean(v)?;
    Some(if v.len() > 1 {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
    } else {
        0.0
    })
}

/// The entries and references of the matrix, cell by cell and learner by learner.
/// One learner's runs in one cell: its values (seed order), the failed runs, the first
/// failure's message, the mean seconds per run and the number of runs.
type LearnerRuns = (LearnerArg, Vec<f64>, usize, Option<String>, f64, usize);

fn summarise(
    cells: &[Cell],
    runs: &[Run],
    scored: &[CellScores],
    args: &Args,
) -> (Vec<Reference>, Vec<Entry>) {
    let mut references = Vec::new();
    let mut entries = Vec::new();
    for (c, cell) in cells.iter().enumerate() {
        let exact: std::collections::HashMap<usize, f64> =
            scored[c].values.iter().copied().collect();
        // Values per learner (seed order), failures, time.
        let mut per: Vec<LearnerRuns> = Vec::new();
        for &l in &args.learners {
            let mut values = Vec::new();
            let (mut failed, mut failure, mut secs, mut count) = (0, None, 0.0, 0);
            for (i, r) in runs.iter().enumerate() {
                if r.cell != c || r.learner != l {
                    continue;
                }
                count += 1;
                secs += r.seconds;
                match &r.outcome {
                    Outcome::Value(v) => values.push(*v),
                    Outcome::Table(t) if t.is_empty() => {
                        if let Some(v) = scored[c].random {
                            values.push(v);
                        }
                    }
                    Outcome::Table(_) => {
                        if let Some(&v) = exact.get(&i) {
                            values.push(v);
                        }
                    }
                    Outcome::Failed(e) => {
                        failed += 1;
                        failure.get_or_insert_with(|| e.clone());
                    }
                }
            }
            per.push((
                l,
                values,
                failed,
                failure,
                secs / count.max(1) as f64,
                count,
            ));
        }
        let is_exact = cell.exact.is_some();
        let random = if is_exact {
            scored[c].random
        } else {
            per.iter()
                .find(|p| p.0 == LearnerArg::Random)
                .and_then(|p| mean(&p.1))
        };
        let best = per
            .iter()
            .filter(|p| p.0 != LearnerArg::Random)
            .filter_map(|p| mean(&p.1).map(|m| (p.0, m)))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let top = if is_exact {
            scored[c].optimal
        } else {
            best.map(|b| b.1)
        };
        references.push(Reference {
            model: cell.model.key(),
            size: cell.size,
            agents: cell.mdp.num_agents(),
            scoring: if is_exact { "exact" } else { "monte-carlo" },
            optimal: scored[c].optimal,
            random,
            best: best.map(|b| b.1),
            best_method: best.map(|b| b.0.key()),
        });
        for (l, values, failed, failure, seconds, count) in per {
            let scores: Vec<f64> = match (random, top) {
                (Some(r), Some(t)) if t > r => values.iter().map(|v| (v - r) / (t - r)).collect(),
                _ => Vec::new(),
            };
            entries.push(Entry {
                model: cell.model.key(),
                size: cell.size,
                agents: cell.mdp.num_agents(),
                learner: l.key(),
                scoring: if is_exact { "exact" } else { "monte-carlo" },
                score_mean: mean(&scores),
                score_min: scores.iter().copied().reduce(f64::min),
                scores,
                value_mean: mean(&values),
                value_std: std(&values),
                values,
                runs: count,
                failed,
                failure,
                seconds,
            });
        }
    }
    (references, entries)
}

fn csv(out: &Output) -> String {
    let mut s = String::from(
        "model,size,agents,learner,scoring,score_mean,score_min,value_mean,value_std,runs,failed,seconds\n",
    );
    let f = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.6}"));
    for e in &out.entries {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{:.4}",
            e.model,
            e.size,
            e.agents,
            e.learner,
            e.scoring,
            f(e.score_mean),
            f(e.score_min),
            f(e.value_mean),
            f(e.value_std),
            e.runs,
            e.failed,
            e.seconds
        );
    }
    s
}

/// A heat map: one row per learner, one column per (model, size); the colour is the mean
/// score (q or relative value), a red frame marks a failed run.
fn heat_map(out: &Output, args: &Args) -> Result<String, std::fmt::Error> {
    let columns: Vec<(&str, usize)> = out.references.iter().map(|r| (r.model, r.size)).collect();
    let rows: Vec<&str> = args.learners.iter().map(|l| l.key()).collect();
    let (cw, ch, left, top) = (34.0, 22.0, 110.0, 150.0);
    let width = left + cw * columns.len() as f64 + 20.0;
    let height = top + ch * rows.len() as f64 + 70.0;
    let mut s = String::new();
    writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" font-size="10">"#
    )?;
    writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#)?;
    for (j, (m, n)) in columns.iter().enumerate() {
        let x = left + cw * (j as f64 + 0.5);
        writeln!(
            s,
            r#"<text transform="translate({x},{}) rotate(-60)">{} {n}</text>"#,
            top - 6.0,
            figure::escape(m)
        )?;
    }
    for (i, l) in rows.iter().enumerate() {
        let y = top + ch * (i as f64 + 0.65);
        writeln!(
            s,
            r#"<text x="{}" y="{y}" text-anchor="end">{l}</text>"#,
            left - 6.0
        )?;
        for (j, (m, n)) in columns.iter().enumerate() {
            let Some(e) = out
                .entries
                .iter()
                .find(|e| e.model == *m && e.size == *n && e.learner == *l)
            else {
                continue;
            };
            let (x, y0) = (left + cw * j as f64, top + ch * i as f64);
            let fill = match e.score_mean {
                Some(q) => colour(q),
                None => "#dddddd".to_string(),
            };
            let stroke = if e.failed > 0 {
                r#" stroke="red" stroke-width="2""#
            } else {
                ""
            };
            writeln!(
                s,
                r#"<rect x="{x}" y="{y0}" width="{cw}" height="{ch}" fill="{fill}"{stroke}/>"#
            )?;
            if let Some(q) = e.score_mean {
                writeln!(
                    s,
                    r#"<text x="{}" y="{}" text-anchor="middle" font-size="8">{}</text>"#,
                    x + cw / 2.0,
                    y0 + ch * 0.65,
                    if q <= -9.95 {
                        "<-10".to_string()
                    } else {
                        format!("{q:.2}")
                    }
                )?;
            }
        }
    }
    let y = top + ch * rows.len() as f64 + 22.0;
    writeln!(
        s,
        r#"<text x="{left}" y="{y}">Mean score: exact q = (V − V_random)/(V* − V_random) for n ≤ {}; else (V − V_random)/(V_best − V_random) over the column (Monte Carlo).</text>"#,
        args.exact_max
    )?;
    writeln!(
        s,
        r#"<text x="{left}" y="{}">{} seeds per cell; red frame: at least one failed run; grey: no value.</text>"#,
        y + 14.0,
        args.seeds
    )?;
    writeln!(s, "</svg>")?;
    Ok(s)
}

/// White (q ≤ 0) through yellow to green (q = 1); dark green above 1.
fn colour(q: f64) -> String {
    let t = q.clamp(0.0, 1.0);
    let (r, g, b) = if t < 0.5 {
        let u = t / 0.5;
        (255.0, 255.0 - 40.0 * u, 255.0 - 200.0 * u)
    } else {
        let u = (t - 0.5) / 0.5;
        (255.0 - 200.0 * u, 215.0 - 40.0 * u, 55.0 + 30.0 * u)
    };
    let (r, g, b) = if q > 1.0 {
        (30.0, 140.0, 70.0)
    } else {
        (r, g, b)
    };
    format!("#{:02x}{:02x}{:02x}", r as u8, g as u8, b as u8)
}

/// The matrix on stdout: one line per (model, size), mean scores per learner.
fn print_summary(out: &Output, args: &Args) {
    let mut o = cli::stdout();
    let mut head = format!("{:<26}{:>4}", "model", "n");
    for l in &args.learners {
        let _ = write!(head, " {:>11}", l.key());
    }
    writeln!(o, "{head}");
    for r in &out.references {
        let mut line = format!("{:<26}{:>4}", r.model, r.agents);
        for l in &args.learners {
            let e = out
                .entries
                .iter()
                .find(|e| e.model == r.model && e.size == r.size && e.learner == l.key());
            let cell = match e {
                Some(e) => {
                    let q = e.score_mean.map_or("-".to_string(), |q| format!("{q:.3}"));
                    if e.failed > 0 {
                        format!("{q}!{}", e.failed)
                    } else {
                        q
                    }
                }
                None => String::new(),
            };
            let _ = write!(line, " {cell:>11}");
        }
        writeln!(o, "{line}  [{}]", r.scoring);
    }
    let failed: usize = out.entries.iter().map(|e| e.failed).sum();
    writeln!(
        o,
        "{failed} failed runs; wall time {:.1} s on {} threads; files in {}",
        out.wall_seconds,
        out.threads,
        args.out.display()
    );
}
