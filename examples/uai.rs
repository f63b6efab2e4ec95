//! Exact inference on a model in the UAI competition format: the most probable explanation
//! (MPE), the partition function (PR), every variable's marginal (MAR) and exact samples
//! (SAMPLE), all by variable elimination over the model's coordination graph.
//!
//! ```text
//! cargo run --release --example uai -- examples/data/asia.uai --evid examples/data/asia.evid
//! cargo run --release --example uai -- examples/data/grid3x3.uai --task SAMPLE --samples 5 --json
//! ```
//!
//! A malformed model or evidence file (including a `BAYES` network whose CPT rows do not sum
//! to 1, a variable without exactly one CPT, or a cycle), a file longer than `--max-input`, or
//! a computation above `--memory-cap` ends the run with one `error: …` line on stderr and exit
//! status 2 (1 for an internal failure); a closed stdout (`… | head -1`) ends it quietly.

#[path = "shared/cli.rs"]
mod cli;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use coordinated_rl::elimination::{EliminationPlan, OrderHeuristic, PlanOptions};
use coordinated_rl::memory::{MemoryCap, MemoryEstimate};
use coordinated_rl::uai::{Conditioned, UaiModel, parse_evidence_bytes, read_capped};
use coordinated_rl::{Error, VarId};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde_json::{Map, Value, json};

/// Exact inference on a UAI model by variable elimination.
#[derive(Parser, Debug)]
struct Args {
    /// The model file, in the UAI format (MARKOV or BAYES).
    model: PathBuf,
    /// An evidence file (`n v1 x1 ... vn xn`, or the old one-sample form `1 n v1 x1 ...`) to
    /// condition on.
    #[arg(long)]
    evid: Option<PathBuf>,
    /// The task to run. Without it, MPE, PR and MAR are all run.
    #[arg(long, value_enum, ignore_case = true)]
    task: Option<Task>,
    /// Number of exact samples SAMPLE draws.
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// Seed of the sampler's random number generator (Xoshiro256++); a seed always gives the
    /// same samples.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Heuristic that chooses the elimination order.
    #[arg(long, value_enum, default_value_t = Order::MinFill)]
    order: Order,
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    json: bool,
    /// Largest model or evidence file read (`1G`, `64M`, ...); longer input (or an endless
    /// stream) is refused.
    #[arg(long, default_value = "1G", value_parser = cli::parse_memory_cap)]
    max_input: MemoryCap,
    /// Cap on the predicted memory of the samples (`4G`, `512M`, ...).
    #[arg(long, default_value = "4G", value_parser = cli::parse_memory_cap)]
    memory_cap: MemoryCap,
}

/// What to compute.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum Task {
    /// Most probable explanation: a maximising assignment and the natural log of its product of
    /// potentials.
    #[value(name = "MPE")]
    Mpe,
    /// ln Z, the natural log of the partition function (ln P(evidence) for a BAYES model).
    #[value(name = "PR")]
    Pr,
    /// The marginal distribution of every variable given the evidence.
    #[value(name = "MAR")]
    Mar,
    /// Exact samples from the distribution given the evidence.
    #[value(name = "SAMPLE")]
    Sample,
}

/// Elimination-order heuristics.
#[derive(Copy, Clone, Debug, ValueEnum)]
enum Order {
    /// Eliminate the variable whose elimination adds the fewest edges.
    MinFill,
    /// Eliminate the variable with the fewest neighbours.
    MinDegree,
    /// Min-fill with edges weighted by the cardinalities they join.
    WeightedMinFill,
}

impl From<Order> for OrderHeuristic {
    fn from(o: Order) -> Self {
        match o {
            Order::MinFill => OrderHeuristic::MinFill,
            Order::MinDegree => OrderHeuristic::MinDegree,
            Order::WeightedMinFill => OrderHeuristic::WeightedMinFill,
        }
    }
}

/// Reads (at most `max` bytes) and parses a file; a failure names the file.
fn load<T>(
    path: &Path,
    max: MemoryCap,
    parse: impl FnOnce(&[u8]) -> coordinated_rl::Result<T>,
) -> Result<T, cli::Failure> {
    let at = |e: &dyn std::fmt::Display| cli::Failure::input(format!("{}: {e}", path.display()));
    let file = std::fs::File::open(path).map_err(|e| at(&e))?;
    let bytes = read_capped(file, max.bytes()).map_err(|e| at(&e))?;
    parse(&bytes).map_err(|e| at(&e))
}

/// ln of a nonnegative quantity as JSON: null for ln 0 = -inf, which JSON cannot hold.
fn ln_json(x: f64) -> Value {
    if x == f64::NEG_INFINITY {
        Value::Null
    } else {
        json!(x)
    }
}

fn main() -> ExitCode {
    cli::main_with(|| run(cli::parse_args()))
}

fn run(args: Args) -> Result<(), cli::Failure> {
    let tasks = match args.task {
        Some(t) => vec![t],
        None => vec![Task::Mpe, Task::Pr, Task::Mar],
    };

    let model = load(&args.model, args.max_input, UaiModel::parse_bytes)?;
    let evidence = match &args.evid {
        Some(path) => load(path, args.max_input, |b| {
            parse_evidence_bytes(b, model.cards())
        })?,
        None => Vec::new(),
    };
    // Observed variables keep their index but get a single value, so elimination neither sums
    // nor maximises over them; `Conditioned` translates results back to the original values.
    let conditioned: Conditioned = model.condition(&evidence)?;
    let n = model.num_vars();

    // The plan (elimination order and table layouts) is compiled once and serves every task.
    let opts = PlanOptions {
        heuristic: args.order.into(),
        ..Default::default()
    };
    let plan = EliminationPlan::new(conditioned.graph(), &opts)?;
    let mut ws = plan.workspace();

    // The samples are kept until printed: one assignment of n values each.
    if tasks.contains(&Task::Sample) {
        let per_sample = (n as u128).saturating_mul(2).saturating_add(3);
        let mut need = MemoryEstimate::new(format!("{} samples", args.samples));
        need.add_u128::<usize>(per_sample.saturating_mul(args.samples as u128));
        args.memory_cap.check(&need)?;
    }

    let mut out = cli::stdout();
    let mut report = Map::new();
    report.insert("induced_width".into(), json!(plan.induced_width()));
    if !args.json {
        writeln!(
            out,
            "{}: {} model, {} variables, {} functions; evidence on {} variables",
            args.model.display(),
            model.kind(),
            n,
            model.factors().len(),
            evidence.len()
        );
        let order = args
            .order
            .to_possible_value()
            .map(|v| v.get_name().to_string());
        writeln!(
            out,
            "order {}, induced width {}",
            order.unwrap_or_default(),
            plan.induced_width()
        );
    }

    for task in tasks {
        match task {
            Task::Mpe => {
                let log_value = plan.max(&mut ws)?;
                // An infeasible model (every assignment has probability 0) has no MPE.
                let assignment = if log_value > f64::NEG_INFINITY {
                    Some(conditioned.original_assignment(ws.assignment())?)
                } else {
                    None
                };
                if args.json {
                    report.insert(
                        "mpe".into(),
                        json!({ "log_value": ln_json(log_value), "assignment": assignment }),
                    );
                } else {
                    match &assignment {
                        Some(a) => writeln!(out, "MPE: ln value = {log_value}, assignment {a:?}"),
                        None => {
                            writeln!(out, "MPE: infeasible (every assignment has probability 0)")
                        }
                    }
                }
            }
            Task::Pr | Task::Mar => {
                // One sum-product pass gives ln Z and every marginal; an engine may report a
                // zero partition function either as -inf or as `Infeasible`.
                let ln_z = match plan.marginals(&mut ws, 1.0) {
                    Ok(z) => z,
                    Err(Error::Infeasible) => f64::NEG_INFINITY,
                    Err(e) => return Err(e.into()),
                };
                if task == Task::Pr {
                    if args.json {
                        report.insert("log_z".into(), ln_json(ln_z));
                    } else {
                        writeln!(out, "PR: ln Z = {ln_z}");
                    }
                    continue;
                }
                let marginals = if ln_z > f64::NEG_INFINITY {
                    let per_var = (0..n)
                        .map(|i| {
                            let v = VarId::new(i);
                            conditioned.original_marginal(v, ws.var_marginal(v))
                        })
                        .collect::<Result<Vec<_>, _>>()?;
                    Some(per_var)
                } else {
                    None
                };
                if args.json {
                    report.insert("marginals".into(), json!(marginals));
                } else {
                    match &marginals {
                        Some(m) => {
                            writeln!(out, "MAR:");
                            for (i, p) in m.iter().enumerate() {
                                writeln!(out, "  x{i}: {p:?}");
                            }
                        }
                        None => writeln!(out, "MAR: undefined (the model is infeasible)"),
                    }
                }
            }
            Task::Sample => {
                // Seeded here, once: the same seed reproduces the same samples.
                let mut rng = Xoshiro256PlusPlus::seed_from_u64(args.seed);
                let mut samples = Vec::with_capacity(args.samples.min(1 << 20));
                for _ in 0..args.samples {
                    let s = match plan.sample(&mut ws, 1.0, &mut rng) {
                        Ok(s) => s.to_vec(),
                        Err(Error::Infeasible) => {
                            return Err(cli::Failure::input(
                                "cannot sample: every assignment has probability 0",
                            ));
                        }
                        Err(e) => return Err(e.into()),
                    };
                    samples.push(conditioned.original_assignment(&s)?);
                }
                if args.json {
                    report.insert("samples".into(), json!(samples));
                } else {
                    writeln!(
                        out,
                        "SAMPLE ({} samples, seed {}):",
                        args.samples, args.seed
                    );
                    for s in &samples {
                        writeln!(out, "  {s:?}");
                    }
                }
            }
        }
    }

    if args.json {
        writeln!(out, "{}", Value::Object(report));
    }
    Ok(())
}
