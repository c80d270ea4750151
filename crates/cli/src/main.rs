//! The `wayguard` command-line tool: parses arguments, calls the library crates, prints
//! human-readable text (or JSON with `--json`). It holds no logic of its own.

mod common;
mod dataset_cmd;
mod demo_cmd;
mod eval_cmd;
mod forecast_cmd;
mod guide_cmd;
mod policy_cmd;
mod shield_cmd;
mod sim_cmd;
mod vision_cmd;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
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
                  wayguard demo --scenario signalized-crossing --out demo-out\n  \
                  wayguard guide --frames walk/ --out guide-out\n  \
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
    /// The panoptic perception network: parameter counts.
    #[command(subcommand)]
    Vision(vision_cmd::VisionCommand),
    /// Train a stage's model (perception).
    #[command(subcommand)]
    Train(TrainCommand),
    /// Score outputs with the public metrics (panopticapi PQ, mIoU, AP@0.5).
    #[command(subcommand)]
    Eval(eval_cmd::EvalCommand),
    /// Run a trained model on images (overlays, label PNGs, COCO panoptic).
    #[command(subcommand)]
    Infer(InferCommand),
    /// Draw a training run's curves (curves.csv, validation.jsonl) to PNG.
    Plot(vision_cmd::PlotArgs),
    /// The action shield: explain audit logs.
    #[command(subcommand)]
    Shield(shield_cmd::ShieldCommand),
    /// Benchmarks (speed, not correctness).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// One simulator episode through the guide's real-time pipeline (camera frame to cue):
    /// annotated frames, the map, the spoken cues (JSON lines), the audio track and a summary
    /// with per-stage latency.
    Demo(demo_cmd::DemoArgs),
    /// The guide's pipeline on a folder of recorded camera frames (real footage, no
    /// simulator): learned perception, constant FORWARD proposals, the shield and the cues;
    /// annotated frames, the spoken cues (JSON lines), the audio track and a summary.
    Guide(guide_cmd::GuideArgs),
}

#[derive(Subcommand)]
enum InferCommand {
    /// Panoptic perception on PNG images.
    Perception(vision_cmd::InferPerceptionArgs),
}

#[derive(Subcommand)]
enum TrainCommand {
    /// Train the panoptic network on Cityscapes-layout data (resumable).
    Perception(vision_cmd::TrainPerceptionArgs),
    /// Train the traffic-light state classifier on the simulator's sidecar states.
    Signals(vision_cmd::TrainSignalsArgs),
    /// Train the ConvGRU danger forecaster (or, with --centroid-gru, its centroid-GRU
    /// baseline) on `dataset gen-seq` sequences (resumable).
    Forecast(forecast_cmd::TrainForecastArgs),
    /// Train the decision policy (PPO, PPO-Lagrangian or CPO) on the simulator's vector state
    /// (resumable).
    Policy(policy_cmd::TrainPolicyArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Simulator throughput in world ticks per second, one thread and all cores.
    Sim(sim_cmd::BenchSimArgs),
    /// Shield decision time at 128x64 forecasts with K = 12, one thread.
    Shield(shield_cmd::BenchShieldArgs),
    /// Perception latency: forward pass and post-processing, peak memory.
    Perception(vision_cmd::BenchPerceptionArgs),
    /// Perception training steps per second on each backend, side by side in one run.
    TrainStep(vision_cmd::BenchTrainStepArgs),
    /// Forecaster streaming step at 64x128: one encoder step, the rollout and MC passes.
    Forecast(forecast_cmd::BenchForecastArgs),
    /// The guide's pipeline on simulator frames at 260x512: per-stage and end-to-end latency,
    /// frames/s, peak memory.
    Guide(demo_cmd::BenchGuideArgs),
}

/// A count option's parser: at least 1, since `--limit 0` would score nothing and report it.
pub(crate) fn at_least_one(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

/// Lets every option's value begin with a minus sign, so that `--episodes -1` is judged by
/// the option's own parser ("invalid value '-1' for '--episodes'") instead of being taken for
/// an unknown flag; `--crop-m -5` reaches its range check the same way.
fn with_negative_values(command: clap::Command) -> clap::Command {
    command
        .mut_args(|arg| {
            if arg.get_action().takes_values() {
                arg.allow_negative_numbers(true)
            } else {
                arg
            }
        })
        .mut_subcommands(with_negative_values)
}

fn main() {
    let matches = with_negative_values(Cli::command()).get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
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
        Command::Vision(cmd) => vision_cmd::run(cmd, cli.json),
        Command::Train(TrainCommand::Perception(args)) => vision_cmd::train_perception(args),
        Command::Train(TrainCommand::Signals(args)) => vision_cmd::train_signals(args, cli.json),
        Command::Train(TrainCommand::Forecast(args)) => forecast_cmd::train_forecast(args),
        Command::Train(TrainCommand::Policy(args)) => policy_cmd::train_policy(args),
        Command::Plot(args) => vision_cmd::plot(args),
        Command::Infer(InferCommand::Perception(args)) => vision_cmd::infer_perception(args),
        Command::Eval(cmd) => eval_cmd::run(cmd, cli.json),
        Command::Bench(BenchCommand::Sim(args)) => sim_cmd::bench(args, cli.json),
        Command::Shield(cmd) => shield_cmd::run(cmd, cli.json),
        Command::Bench(BenchCommand::Shield(args)) => shield_cmd::bench(args, cli.json),
        Command::Bench(BenchCommand::TrainStep(args)) => {
            vision_cmd::bench_train_step(args, cli.json)
        }
        Command::Bench(BenchCommand::Perception(args)) => {
            vision_cmd::bench_perception(args, cli.json)
        }
        Command::Bench(BenchCommand::Forecast(args)) => {
            forecast_cmd::bench_forecast(args, cli.json)
        }
        Command::Bench(BenchCommand::Guide(args)) => demo_cmd::bench(args, cli.json),
        Command::Demo(args) => demo_cmd::demo(args, cli.json),
        Command::Guide(args) => guide_cmd::guide(args, cli.json),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
