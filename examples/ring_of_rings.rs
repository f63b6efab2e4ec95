//! The ring-of-rings figure of the papers: 2 to 6 rings of 3 machines (6 to 18 agents).
//!
//! ```text
//! cargo run --release --example ring_of_rings
//! cargo run --release --example ring_of_rings -- --sets 2 --rings 2,3 --out /tmp/ror
//! ```
//!
//! Same protocol and lines as the `star` example; results go to
//! `results/ring_of_rings.{csv,json,svg}`.

#[path = "shared/figure.rs"]
mod figure;

use clap::Parser;
use coordinated_rl::Topology;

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

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let instances = args
        .rings
        .iter()
        .map(|&rings| (3 * rings, Topology::RingOfRings { rings }))
        .collect();
    let fig = figure::run("ring_of_rings", instances, &args.figure).inspect_err(|e| {
        eprintln!("error: {e}");
        std::process::exit(2);
    })?;
    figure::print_table(&fig);
    Ok(())
}
