//! `wayguard eval ...`: score a stage's outputs with the public metrics.

use anyhow::{Context, Result, bail};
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
    /// Every table of the report in one run, on the held-out evaluation seed: perception
    /// (mIoU, PQ/SQ/DQ, AP@0.5 with intervals, the ledger's learning curve), the world model,
    /// table 5.7 (each policy with and without the shield), table 5.4 of the shipped policy
    /// (privileged, and learned through the deployed pipeline) and the pipeline's latency.
    /// Writes OUT/results.json (schema wayguard-suite/1), OUT/report.md and OUT/charts/.
    #[command(after_help = "Examples:
  wayguard eval suite --quick --out /tmp/suite        # a few minutes: every section, tiny n
  wayguard eval suite --out results                   # the committed report (hours on 2 cores)
  wayguard eval suite --section perception --out /tmp/p")]
    Suite(SuiteArgs),
    /// Two suite results side by side: every figure with both values, their intervals, the
    /// change, and whether the intervals separate.
    #[command(after_help = "Example:
  wayguard eval compare results/results.json /tmp/suite/results.json --out compare.md")]
    Compare(CompareArgs),
}

#[derive(Args)]
pub struct SuiteArgs {
    /// The [quick] counts of the config (CI runs this), instead of [full].
    #[arg(long)]
    quick: bool,
    /// Output folder: results.json, report.md, charts/.
    #[arg(long)]
    out: PathBuf,
    /// Suite configuration.
    #[arg(long, default_value = "configs/suite.toml")]
    config: PathBuf,
    /// Shipped models: perception/, policy/.
    #[arg(long, default_value = "models")]
    models: PathBuf,
    /// Engine of the perception network in the deployed pipeline (learned table 5.4,
    /// latency): flex, onnx or auto (ONNX Runtime where it loads, else flex). The perception
    /// section's scores always use flex, as `eval perception` does.
    #[arg(long, default_value = "auto")]
    runtime: wayguard_vision::onnx_runtime::Runtime,
    /// Run only these sections (repeatable): perception, world-model, policies,
    /// policy-privileged, policy-learned, latency, demo.
    #[arg(long = "section")]
    sections: Vec<String>,
}

#[derive(Args)]
pub struct CompareArgs {
    /// The baseline's results.json.
    a: PathBuf,
    /// The change's results.json.
    b: PathBuf,
    /// Also write the Markdown table here.
    #[arg(long)]
    out: Option<PathBuf>,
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
        EvalCommand::Suite(args) => suite(args, json),
        EvalCommand::Compare(args) => compare(args, json),
    }
}

/// The suite's progress: one bar, restarted for each part.
struct SuiteBar(ProgressBar);

impl wayguard_eval::suite::Progress for SuiteBar {
    fn start(&self, what: &str, total: u64) {
        self.0.set_message(what.to_owned());
        self.0.set_length(total);
        self.0.set_position(0);
        self.0.reset_eta();
    }
    fn tick(&self) {
        self.0.inc(1);
    }
}

fn suite(a: SuiteArgs, json: bool) -> Result<()> {
    use wayguard_eval::suite::{SuiteConfig, SuiteJob, run};
    let config = SuiteConfig::load(&a.config)?;
    wayguard_core::output::dir(&a.out).context("--out")?;
    let job = SuiteJob {
        config: &config,
        profile: if a.quick { "quick" } else { "full" },
        models: &a.models,
        out: &a.out,
        runtime: a.runtime,
        only: &a.sections,
        config_path: &a.config,
    };
    let bar = SuiteBar(crate::common::progress(1, "suite", json));
    let results = run(&job, &bar)?;
    bar.0.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        println!(
            "suite ({} profile): {} sections, {:.1} min in this run; wrote {} and {}",
            results.profile,
            results.sections.len(),
            results.run_wall_s / 60.0,
            a.out.join("results.json").display(),
            a.out.join("report.md").display()
        );
        for s in &results.sections {
            println!("  {:<18} {:>7.1} min  {}", s.id, s.wall_s / 60.0, s.command);
        }
    }
    Ok(())
}

fn compare(a: CompareArgs, json: bool) -> Result<()> {
    use wayguard_eval::suite::results::{SuiteResults, compare, compare_markdown};
    if let Some(out) = &a.out {
        wayguard_core::output::file(out).context("--out")?;
    }
    let (ra, rb) = (SuiteResults::read(&a.a)?, SuiteResults::read(&a.b)?);
    let changes = compare(&ra, &rb);
    let md = format!(
        "A: {} ({} profile, commit {})\nB: {} ({} profile, commit {})\n\n{}",
        a.a.display(),
        ra.profile,
        ra.commit,
        a.b.display(),
        rb.profile,
        rb.commit,
        compare_markdown(&changes, "A", "B")
    );
    emit(&changes, &md, None, json)?;
    if let Some(out) = &a.out {
        wayguard_core::output::write_atomic(out, md.as_bytes())?;
    }
    Ok(())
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
