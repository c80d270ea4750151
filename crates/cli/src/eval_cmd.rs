//! `wayguard eval ...`: score a stage's outputs with the public metrics.

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use std::io::Write;
use std::path::PathBuf;
use wayguard_eval::coco_panoptic::CocoEval;
use wayguard_eval::report::{BOOTSTRAP_REPLICATES, EvalReport};

/// One variant per thing to score; each carries its own arguments.
#[derive(Subcommand)]
pub enum EvalCommand {
    /// PQ / SQ / DQ (panopticapi rules), AP@0.5 and mIoU for predictions in the COCO
    /// panoptic format (segments JSON + RGB id PNGs, as panopticapi and cityscapesScripts'
    /// createPanopticImgs write them), with class-macro bootstrap 95 % intervals.
    #[command(after_help = "Example:\n  wayguard eval panoptic \
        --gt-json gtFine/cityscapes_panoptic_val.json --gt-dir gtFine/cityscapes_panoptic_val \
        --pred-json pred/panoptic.json --pred-dir pred/panoptic")]
    Panoptic(PanopticArgs),
    /// Score a perception model on a Cityscapes-layout folder: mIoU, PQ/SQ/DQ, AP@0.5 and
    /// mAP with class-macro bootstrap 95 % intervals (JSON with --json, else Markdown tables).
    Perception(crate::vision_cmd::EvalPerceptionArgs),
    /// Score the ConvGRU forecaster against copy-last, constant velocity and (with
    /// --centroid-gru) the centroid GRU on held-out sequences: the reference's table 5.3 side
    /// by side, IoU per horizon, calibration (ECE, reliability diagram), paired margins.
    #[command(
        after_help = "Example:\n  wayguard eval forecast --model models/forecast/forecast.safetensors \
        --centroid-gru models/forecast/centroid_gru.safetensors \
        --data ~/.cache/wayguard/data/forecast/test --out eval-forecast"
    )]
    Forecast(crate::forecast_cmd::EvalForecastArgs),
    /// Policies with and without the action shield at deployment on the same evaluation
    /// episodes: success, collision episodes (Wilson 95 % intervals), collisions, cost,
    /// reward, interventions and agreement (the reference's table 5.7).
    #[command(after_help = "Example:
  wayguard eval ablation --policy heuristic=heuristic \
    --policy ppo-lag=~/.cache/wayguard/runs/policy-ppo-lag/policy.safetensors \
    --scenario mixed --episodes 200 --seed 1 --out results/ablation.md")]
    Ablation(crate::policy_cmd::AblationArgs),
    /// One policy on evaluation seeds: the reference's table 5.4 (success, collisions per
    /// step and episode, reward, length, risky actions, near misses, shield interventions and
    /// agreement, constraint violations and cost, final lambda, inference ms/step, action
    /// distribution) with 95 % intervals, SSAM conflicts per km, and per scenario preset.
    #[command(after_help = "Example:
  wayguard eval policy --model ~/.cache/wayguard/runs/policy-ppo-lag/policy.safetensors \
    --episodes 1000 --scenario mixed --seed 1 --shield gt --out results/ppo-lag-shield.md")]
    Policy(crate::policy_cmd::EvalPolicyArgs),
    /// The guide's fail-safe watchdog against a broken camera signal: its false alarms on the
    /// clean frames of a Cityscapes-layout folder (by time of day and weather, from the
    /// sidecars) and its misses on each corruption of them (random bytes, a lost lower half,
    /// wrong row lengths, other pixel formats read as RGB), with Wilson 95 % intervals.
    #[command(after_help = "Example (results/watchdog.md is made so, by \
        scripts/watchdog-results.sh):
  wayguard eval watchdog --data ~/.cache/wayguard/data/sim-val --split val --out watchdog.json")]
    Watchdog(WatchdogArgs),
    /// The local world model against the simulator's road users, the classical planner
    /// walking: MOTA and identity switches, ground-plane displacement at 1, 2 and 3 s against
    /// holding the last place (copy-last), and the share of walkers near the person but out
    /// of the camera's view that a track still covers.
    #[command(
        after_help = "Example (results/track.md is made so, by scripts/track-results.sh):
  wayguard eval tracker --scenario mixed --episodes 100 --seed 1 --out tracker.json"
    )]
    Tracker(TrackerArgs),
}

#[derive(Args)]
pub struct TrackerArgs {
    #[arg(long, default_value = "mixed")]
    scenario: String,
    /// The simulator policy that walks (heuristic: the classical planner; random walks into
    /// the road, where vehicle danger is).
    #[arg(long, default_value = "heuristic")]
    policy: String,
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,
    /// Evaluation seed: episode e uses derive_seed(seed, 0, e).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Size of the rendered camera frames, WIDTHxHEIGHT.
    #[arg(long, default_value = "512x260", value_parser = crate::common::parse_size)]
    size: (usize, usize),
    /// Guide config (TOML) merged over configs/guide.toml: its `[tracker]` is the one tested.
    #[arg(long)]
    guide_config: Option<PathBuf>,
    /// Also write the result as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
pub struct WatchdogArgs {
    /// Cityscapes-layout folder of clean camera frames (`wayguard dataset gen` writes one).
    #[arg(long)]
    data: PathBuf,
    /// Split to read (leftImg8bit/SPLIT/...).
    #[arg(long, default_value = "val")]
    split: String,
    /// At most this many frames (in file-name order).
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    frames: u64,
    /// Seed of the corruptions' ChaCha8 generator.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Guide config (TOML) merged over configs/guide.toml: the watchdog's limits under test.
    #[arg(long)]
    guide_config: Option<PathBuf>,
    /// Also write the result as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
pub struct PanopticArgs {
    /// Ground-truth segments JSON (its `categories` define the classes scored).
    #[arg(long)]
    gt_json: PathBuf,
    /// Folder of the ground truth's id PNGs (`file_name` of each annotation).
    #[arg(long)]
    gt_dir: PathBuf,
    /// Predicted segments JSON (one annotation per ground-truth `image_id`).
    #[arg(long)]
    pred_json: PathBuf,
    /// Folder of the predicted id PNGs.
    #[arg(long)]
    pred_dir: PathBuf,
    /// Seed of the bootstrap's ChaCha8 generator.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Bootstrap replicates.
    #[arg(long, default_value_t = BOOTSTRAP_REPLICATES)]
    replicates: usize,
}

pub fn run(cmd: EvalCommand, json: bool) -> Result<()> {
    match cmd {
        EvalCommand::Panoptic(args) => panoptic(args, json),
        EvalCommand::Perception(args) => crate::vision_cmd::eval_perception(args, json),
        EvalCommand::Forecast(args) => crate::forecast_cmd::eval_forecast(args, json),
        EvalCommand::Ablation(args) => crate::policy_cmd::ablation(args, json),
        EvalCommand::Policy(args) => crate::policy_cmd::eval_policy(args, json),
        EvalCommand::Watchdog(args) => watchdog(args, json),
        EvalCommand::Tracker(args) => tracker(args, json),
    }
}

fn tracker(a: TrackerArgs, json: bool) -> Result<()> {
    let config = wayguard_guide::GuideConfig::load(a.guide_config.as_deref())?.tracker;
    let scenario = wayguard_sim::Scenario::load(&a.scenario, None)?;
    let bar = crate::common::progress(a.episodes, "eval tracker", json);
    let report = wayguard_eval::tracking::evaluate_tracking(
        &a.policy,
        &scenario,
        config,
        a.size,
        a.episodes as usize,
        a.seed,
        || bar.inc(1),
    )?;
    bar.finish_and_clear();
    emit(
        &report,
        &wayguard_eval::tracking::markdown(&report),
        a.out.as_deref(),
        json,
    )
}

/// Writes `report` as JSON to `out` (atomically) if given, and prints it: as JSON with
/// `--json`, else as `markdown`.
fn emit(
    report: &impl serde::Serialize,
    markdown: &str,
    out: Option<&std::path::Path>,
    json: bool,
) -> Result<()> {
    if let Some(path) = out {
        wayguard_core::output::write_atomic(
            path,
            serde_json::to_string_pretty(report)?.as_bytes(),
        )?;
    }
    let mut stdout = std::io::stdout().lock();
    if json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(report)?)?;
    } else {
        write!(stdout, "{markdown}")?;
    }
    Ok(())
}

fn watchdog(a: WatchdogArgs, json: bool) -> Result<()> {
    let config = wayguard_guide::GuideConfig::load(a.guide_config.as_deref())?.watchdog;
    let bar = crate::common::progress(a.frames, "eval watchdog", json);
    let eval = wayguard_eval::watchdog::evaluate(
        &a.data,
        &a.split,
        a.frames as usize,
        a.seed,
        config,
        || bar.inc(1),
    )?;
    bar.finish_and_clear();
    emit(&eval, &eval.markdown(), a.out.as_deref(), json)
}

fn panoptic(a: PanopticArgs, json: bool) -> Result<()> {
    if a.replicates == 0 {
        bail!("--replicates must be at least 1");
    }
    let eval = CocoEval::open(&a.gt_json, &a.gt_dir, &a.pred_json, &a.pred_dir)?;
    let bar = ProgressBar::new(eval.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("eval panoptic [{bar:30}] {pos}/{len} images ({eta} left)")
            .expect("valid template")
            .progress_chars("=> "),
    );
    if json {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    let (semantic, stats) = eval.run(|| bar.inc(1))?;
    bar.finish_and_clear();
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let report = EvalReport::new(eval.categories(), &semantic, &stats, a.replicates, &mut rng)?;
    // Write rather than print!, so that a closed pipe (`| head`) is an error, not a panic.
    let mut out = std::io::stdout().lock();
    if json {
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        write!(out, "{}", report.markdown())?;
    }
    Ok(())
}
