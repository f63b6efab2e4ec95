//! Rust-side companions of the Python bindings' tests and measurements, in a crate of their own
//! so that they build without PyO3 or a Python interpreter.
//!
//! ```text
//! crl-pycheck ring-max-batch N B REPS   # times the batched max on an N-agent ring (JSON line)
//! crl-pycheck qfile-write PATH          # writes a SysAdmin star-4 Q-function file (JSON)
//! crl-pycheck qfile-greedy PATH         # loads a Q-function file, prints greedy actions (JSON)
//! crl-pycheck sim-step N STEPS REPS     # times SysAdmin ring-N steps under random actions (JSON)
//! ```
//!
//! `ring-max-batch` runs the same call the Python `EliminationPlan.max_batch` makes with a
//! packed numpy input: scatter each instance's packed declared-order tables into the stored
//! layout (checking entries), `BatchWorkspace::set_sorted_tables`, `EliminationPlan::max_batch`,
//! and copy the maxima and assignments out. The tables are `ring_table_value(b, k, i)`, which
//! the Python measurement computes identically.

use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};

use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
use coordinated_rl::env::sysadmin::{
    SysAdmin, SysAdminBasis, SysAdminParams, Topology, sysadmin_basis,
};
use coordinated_rl::qfunction::LinearQFunction;
use coordinated_rl::{CoordinationGraph, Factor, FactorId, MemoryCap, VarId};

/// The value of entry `i` of factor `k` in instance `b` of the ring measurement.
fn ring_table_value(b: usize, k: usize, i: usize) -> f64 {
    ((b * 7919 + k * 104_729 + i * 31) % 1000) as f64 / 1000.0
}

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn ring_max_batch(n: usize, batch: usize, reps: usize) -> Res<()> {
    let factors = (0..n)
        .map(|k| {
            Factor::new(
                vec![VarId::new(k), VarId::new((k + 1) % n)],
                vec![2, 2],
                vec![0.0; 4],
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let graph = CoordinationGraph::new(vec![2; n], factors)?;
    let plan = EliminationPlan::new(&graph, &PlanOptions::default())?;
    // Packed declared entry -> stored entry, as the bindings precompute it.
    let mut perm = Vec::new();
    let mut sizes = Vec::new();
    for k in 0..plan.num_factors() {
        let fl = plan.factor_layout(FactorId::new(k))?;
        sizes.push(fl.num_entries());
        for i in 0..fl.num_entries() {
            perm.push(fl.offset() + fl.stored_index(i).unwrap_or(i));
        }
    }
    let total = perm.len();
    let mut packed = vec![0.0; batch * total];
    for b in 0..batch {
        let mut off = 0;
        for (k, &s) in sizes.iter().enumerate() {
            for i in 0..s {
                packed[b * total + off + i] = ring_table_value(b, k, i);
            }
            off += s;
        }
    }
    let mut ws = plan.batch_workspace(batch, MemoryCap::DEFAULT)?;
    let mut scratch = vec![0.0; total];
    let mut times = Vec::with_capacity(reps);
    let mut checksum = 0.0;
    for _ in 0..reps {
        let t = Instant::now();
        for b in 0..batch {
            let src = &packed[b * total..(b + 1) * total];
            for (&x, &j) in src.iter().zip(&perm) {
                if x.is_nan() || x == f64::INFINITY {
                    return Err(format!("instance {b}: entry {x}").into());
                }
                scratch[j] = x;
            }
            ws.set_sorted_tables(b, &scratch)?;
        }
        let values = plan.max_batch(&mut ws)?.to_vec();
        let mut assign: Vec<i64> = Vec::with_capacity(batch * n);
        for b in 0..batch {
            assign.extend(ws.assignment(b).iter().map(|&a| a as i64));
        }
        times.push(t.elapsed().as_secs_f64());
        checksum = values.iter().sum::<f64>() + assign.iter().sum::<i64>() as f64;
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{}",
        serde_json::json!({
            "n": n, "batch": batch, "reps": reps,
            "median_seconds": times[times.len() / 2],
            "min_seconds": times[0],
            "checksum": checksum,
        })
    );
    Ok(())
}

/// The SysAdmin star-4 Q-function with weights 0.01 · (i + 1) (pair basis).
fn star4_q() -> Res<LinearQFunction> {
    let env = SysAdmin::new(Topology::Star { n: 4 }, SysAdminParams::default())?;
    let mdp = env.to_factored_mdp()?;
    let mut q = LinearQFunction::new(
        sysadmin_basis(&env, &mdp, SysAdminBasis::Pair)?,
        &PlanOptions::default(),
    )?;
    let w: Vec<f64> = (0..q.num_features())
        .map(|i| 0.01 * (i as f64 + 1.0) * if i % 3 == 0 { -1.0 } else { 1.0 })
        .collect();
    q.set_weights(&w)?;
    Ok(q)
}

/// Every state of a star-4 SysAdmin whose loads are idle, for the greedy comparison.
fn probe_states() -> Vec<Vec<usize>> {
    (0..81usize)
        .map(|code| {
            let mut s = vec![0; 8];
            let mut c = code;
            for m in 0..4 {
                s[2 * m] = c % 3;
                c /= 3;
            }
            s
        })
        .collect()
}

fn qfile_greedy(path: &str) -> Res<()> {
    let json = std::fs::read_to_string(path)?;
    let q = LinearQFunction::from_json(&json, &PlanOptions::default())?;
    let mut ws = q.workspace();
    let mut out = Vec::new();
    for s in probe_states() {
        let value = q.greedy(&mut ws, &s)?;
        out.push(serde_json::json!({"state": s, "action": ws.action(), "value": value}));
    }
    println!(
        "{}",
        serde_json::json!({"num_features": q.num_features(), "weights": q.weights(), "greedy": out})
    );
    Ok(())
}

/// The joint actions of the step measurement: action of agent i at step t, as the Python
/// measurement computes it.
fn step_action(t: usize, i: usize) -> usize {
    (t * 7919 + i * 104_729) % 1000 / 500
}

/// Times `SysAdmin::step_into` on a ring of `n` machines, `steps` steps per rep (from the
/// initial state, seed 0), and prints the median and minimum seconds per step over `reps` and
/// the sum of the final state (which the Python measurement compares with its own).
fn sim_step(n: usize, steps: usize, reps: usize) -> Res<()> {
    use coordinated_rl::Simulator as _;
    use coordinated_rl::rng::stream_rng;
    let env = SysAdmin::new(Topology::Ring { n }, SysAdminParams::default())?;
    let actions: Vec<Vec<usize>> = (0..steps)
        .map(|t| (0..n).map(|i| step_action(t, i)).collect())
        .collect();
    let mut rewards = vec![0.0; n];
    let mut times = Vec::with_capacity(reps);
    let mut final_sum = 0;
    for _ in 0..reps {
        let mut rng = stream_rng(0, 0);
        let mut state = env.reset(&mut rng);
        let mut next = state.clone();
        let start = Instant::now();
        for a in &actions {
            env.step_into(&state, a, &mut next, &mut rewards, &mut rng)?;
            std::mem::swap(&mut state, &mut next);
        }
        times.push(start.elapsed().as_secs_f64() / steps as f64);
        final_sum = std::hint::black_box(&state).iter().sum::<usize>();
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{}",
        serde_json::json!({"n": n, "steps": steps, "reps": reps,
                           "median_s": times[reps / 2], "min_s": times[0],
                           "final_state_sum": final_sum})
    );
    Ok(())
}

/// Rust-side companions of the Python bindings' tests and measurements.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Times the batched max on an N-agent ring with B instances (one JSON line).
    RingMaxBatch {
        /// Number of agents (>= 3).
        n: usize,
        /// Number of instances B (>= 1).
        batch: usize,
        /// Timed calls (>= 1); the median and minimum are reported.
        reps: usize,
    },
    /// Writes the SysAdmin star-4 Q-function file (JSON, atomically).
    QfileWrite {
        /// Where to write it.
        path: String,
    },
    /// Loads a Q-function file and prints its weights and greedy actions (JSON).
    QfileGreedy {
        /// The file to read.
        path: String,
    },
    /// Times SysAdmin ring-N simulator steps under fixed pseudo-random actions (one JSON line).
    SimStep {
        /// Number of machines (>= 3).
        n: usize,
        /// Steps per rep (>= 1).
        steps: usize,
        /// Timed reps (>= 1); the median and minimum seconds per step are reported.
        reps: usize,
    },
}

fn run(args: Args) -> Res<()> {
    match args.command {
        Command::RingMaxBatch { n, batch, reps } => {
            if n < 3 || batch == 0 || reps == 0 {
                return Err("N must be >= 3, B and REPS >= 1".into());
            }
            ring_max_batch(n, batch, reps)
        }
        Command::QfileWrite { path } => {
            let json = star4_q()?.to_json()?;
            let tmp = format!("{path}.tmp");
            std::fs::write(&tmp, json)?;
            std::fs::rename(&tmp, &path)?;
            Ok(())
        }
        Command::QfileGreedy { path } => qfile_greedy(&path),
        Command::SimStep { n, steps, reps } => {
            if n < 3 || steps == 0 || reps == 0 {
                return Err("N must be >= 3, STEPS and REPS >= 1".into());
            }
            sim_step(n, steps, reps)
        }
    }
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
