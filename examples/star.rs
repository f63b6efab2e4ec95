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
//! error bars. Results go to `results/star.{csv,json,svg}`.

#[path = "shared/figure.rs"]
mod figure;

use clap::Parser;
use coordinated_rl::Topology;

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

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let instances = args
        .sizes
        .iter()
        .map(|&n| (n, Topology::Star { n }))
        .collect();
    let fig = figure::run("star", instances, &args.figure).inspect_err(|e| {
        eprintln!("error: {e}");
        std::process::exit(2);
    })?;
    figure::print_table(&fig);
    Ok(())
}
