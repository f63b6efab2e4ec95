//! The star figure of the papers: SysAdmin with a server and 2 to 14 clients (3 to 15 agents).
//!
//! ```text
//! cargo run --release --example star                 # all lines, 10 sample sets, all sizes
//! cargo run --release --example star -- --sets 2 --sizes 3,5 --out /tmp/star
//! ```
//!
//! For every size: 600·n samples from 40·n random episodes of 15 steps, LSPI with the single
//! and the pair basis, the DR and DVF baselines, the factored LP planner, and the "reboot when
//! dead" heuristic, each evaluated by 20 runs of 100 steps; 10 independent sample sets give the
//! error bars. Results go to `results/star.{csv,json,svg}`, written as one set with
//! `results/star.manifest.json` last (see `shared/figure.rs`); `--out` is created and checked
//! before anything is computed. Errors: one `error: …` line, exit status 2 (bad flags, an
//! unwritable `--out`, a refused `--memory-cap` or `--threads`), 1 (an internal failure).

#[path = "shared/figure.rs"]
mod figure;

use std::process::ExitCode;

use clap::Parser;
use coordinated_rl::Topology;
use figure::cli;

/// Reproduce the star figure (value per agent against the number of agents).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    figure: figure::FigureArgs,
    /// Numbers of agents (comma-separated), each at least 2.
    #[arg(long, value_delimiter = ',', default_values_t = (3..=15).collect::<Vec<usize>>())]
    sizes: Vec<usize>,
}

fn main() -> ExitCode {
    cli::main_with(|| {
        let args: Args = cli::parse_args();
        let instances = args
            .sizes
            .iter()
            .map(|&n| (n, Topology::Star { n }))
            .collect();
        let fig = figure::run("star", instances, &args.figure)?;
        figure::print_table(&fig);
        Ok(())
    })
}
