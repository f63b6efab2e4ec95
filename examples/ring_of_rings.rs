//! The ring-of-rings figure of the papers: 2 to 6 rings of 3 machines (6 to 18 agents).
//!
//! ```text
//! cargo run --release --example ring_of_rings
//! cargo run --release --example ring_of_rings -- --sets 2 --rings 2,3 --out /tmp/ror
//! ```
//!
//! Same protocol and lines as the `star` example; results go to
//! `results/ring_of_rings.{csv,json,svg}`, written as one set with
//! `results/ring_of_rings.manifest.json` last (see `shared/figure.rs`). Errors as in `star`.

#[path = "shared/figure.rs"]
mod figure;

use std::process::ExitCode;

use clap::Parser;
use coordinated_rl::Topology;
use figure::cli;

/// Reproduce the ring-of-rings figure (value per agent against the number of agents).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    figure: figure::FigureArgs,
    /// Numbers of rings of 3 (comma-separated), each at least 1.
    #[arg(long, value_delimiter = ',', default_values_t = (2..=6).collect::<Vec<usize>>())]
    rings: Vec<usize>,
}

fn main() -> ExitCode {
    cli::main_with(|| {
        let args: Args = cli::parse_args();
        // 3 · rings agents, saturating: an absurd count is refused by the topology check.
        let instances = args
            .rings
            .iter()
            .map(|&rings| (rings.saturating_mul(3), Topology::RingOfRings { rings }))
            .collect();
        let fig = figure::run("ring_of_rings", instances, &args.figure)?;
        figure::print_table(&fig);
        Ok(())
    })
}
