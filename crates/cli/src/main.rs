//! The `wayguard` command-line tool: parses arguments, calls the library crates, prints
//! human-readable text (or JSON with `--json`). It holds no logic of its own.

mod dataset_cmd;
mod sim_cmd;

use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

#[derive(Parser)]
#[command(
    name = "wayguard",
    version,
    about = "Camera-only safe navigation guidance for blind and low-vision pedestrians",
    long_about = "wayguard tells a blind pedestrian what to do next (forward, left, right, stop) \
                  from one head camera, and never tells them to walk into danger. It is trained \
                  and judged in its own deterministic pedestrian-world simulator.\n\n\
                  Start with:\n  wayguard sim run --scenario signalized-crossing --episodes 20\n  \
                  wayguard sim snapshot --scenario occluded-crossing --out map.png\n  \
                  wayguard bench sim"
)]
struct Cli {
    /// Print machine-readable JSON instead of text.
    #[arg(long, global = true)]
    json: bool,
    /// More log output (repeat for more); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The pedestrian-world simulator: run episodes, draw the map, list scenarios.
    #[command(subcommand)]
    Sim(sim_cmd::SimCommand),
    /// Cityscapes-layout datasets from the head camera: generate, check.
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCommand),
    /// Benchmarks (speed, not correctness).
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Simulator throughput in world ticks per second, one thread and all cores.
    Sim(sim_cmd::BenchSimArgs),
}

fn main() {
    let cli = Cli::parse();
    let default_level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_level)),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Sim(cmd) => sim_cmd::run(cmd, cli.json),
        Command::Dataset(cmd) => dataset_cmd::run(cmd, cli.json),
        Command::Bench(BenchCommand::Sim(args)) => sim_cmd::bench(args, cli.json),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
