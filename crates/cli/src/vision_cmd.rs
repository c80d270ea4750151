//! `wayguard vision ...` and `wayguard train perception`.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use wayguard_core::output;
use wayguard_core::run::{RunDir, expand_home};
use wayguard_eval::perception::SemanticValidator;
use wayguard_eval::ship::{ShipOutcome, ShipRequest, ship_perception};
use wayguard_vision::backend::Backend;
use wayguard_vision::train::{TrainConfig, TrainJob, train};
use wayguard_vision::{Device, ModelConfig};

const DEFAULT_CONFIG: &str = include_str!("../../../configs/perception.toml");

#[derive(Subcommand)]
pub enum VisionCommand {
    /// Parameter counts of the panoptic network, by part.
    Info(InfoArgs),
    /// Write the network as ONNX (opset 17, batch norms folded) for ONNX Runtime, plus a
    /// check file (a test input and wayguard's outputs for it) for scripts/check_onnx.py.
    ExportOnnx(ExportOnnxArgs),
    /// Draw the instance branch's targets beside a model's outputs on dataset frames (panoptic
    /// overlay, center heatmap, offsets coloured by direction), and print how far apart they
    /// are: the check of whether centers and offsets were learned.
    ShowTargets(ShowTargetsArgs),
    /// The training ledger of a shipped model: every leg that made it and the totals.
    Ledger(LedgerArgs),
}

#[derive(Args)]
pub struct LedgerArgs {
    /// The model's manifest.
    #[arg(default_value = "models/perception/manifest.json")]
    manifest: PathBuf,
}

#[derive(Args)]
pub struct ShowTargetsArgs {
    /// Cityscapes-layout folder.
    #[arg(long)]
    data: PathBuf,
    /// Split inside the folder.
    #[arg(long, default_value = "val")]
    split: String,
    /// The first N frames of the split.
    #[arg(long, default_value_t = 4)]
    frames: usize,
    /// Model file.
    #[arg(long, default_value = "models/perception/perception.safetensors")]
    model: PathBuf,
    /// Network input size WIDTHxHEIGHT (targets are built at this size too).
    #[arg(long, default_value = "512x260")]
    size: String,
    /// Output PNG: one row per frame, targets on the left, the model's outputs on the right.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
pub struct ExportOnnxArgs {
    /// Model file (default: an untrained network of the default config).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Output .onnx file; the check file goes beside it as <out>.check.safetensors.
    #[arg(long)]
    out: PathBuf,
    /// Fixed input size WIDTHxHEIGHT of the exported graph.
    #[arg(long, default_value = "512x260")]
    size: String,
}

#[derive(Args)]
pub struct InfoArgs {
    /// Training config whose [model] table to build (default: configs/perception.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// A model file: count the network it was saved from.
    #[arg(long, conflicts_with = "config")]
    model: Option<PathBuf>,
}

#[derive(Args)]
pub struct TrainPerceptionArgs {
    /// Training config (default: the built-in configs/perception.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run directory: config copy, run.json, curves.csv, checkpoints, best model.
    #[arg(long, default_value = "~/.cache/wayguard/runs/perception")]
    run_dir: PathBuf,
    /// Continue from the run directory's last checkpoint.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Discard the run already in --run-dir (its checkpoint, best model, curves) and start
    /// again; without --resume or --force a run directory that holds a run is refused.
    #[arg(long)]
    force: bool,
    /// Backend that trains: flex (pure Rust), libtorch or libtorch-cuda (built with
    /// `--features tch`), cuda (built with `--features cuda`).
    #[arg(long, default_value = "flex")]
    backend: Backend,
    /// Start the whole network from this perception model file (a training leg from the
    /// shipped models/perception/perception.safetensors); overrides the config's `init`.
    #[arg(long)]
    init: Option<PathBuf>,
}

fn load_config(path: Option<&Path>) -> Result<(TrainConfig, String)> {
    let (name, text) = crate::common::config_text(path, "configs/perception.toml", DEFAULT_CONFIG)?;
    Ok((TrainConfig::from_toml(&name, &text)?, text))
}

pub fn run(cmd: VisionCommand, json: bool) -> Result<()> {
    match cmd {
        VisionCommand::Info(a) => info(a, json),
        VisionCommand::ExportOnnx(a) => export_onnx(a),
        VisionCommand::ShowTargets(a) => show_targets(a, json),
        VisionCommand::Ledger(a) => {
            let ledger = wayguard_vision::ledger::Ledger::of_manifest(
                &wayguard_core::manifest::read_json(&a.manifest)?,
                &a.manifest,
            )?;
            if json {
                println!("{}", serde_json::to_string_pretty(&ledger)?);
            } else {
                print!("{}", ledger.markdown());
            }
            Ok(())
        }
    }
}

fn info(a: InfoArgs, json: bool) -> Result<()> {
    let config: ModelConfig = match (&a.model, &a.config) {
        (Some(m), _) => wayguard_vision::checkpoint::read_config(m)?,
        (None, c) => load_config(c.as_deref())?.0.model,
    };
    let net = config.init(&Device::flex());
    let counts = net.param_counts();
    if json {
        let out = serde_json::json!({
            "params": counts.params,
            "parts": {
                "backbone": counts.backbone,
                "semantic_path": counts.semantic_path,
                "instance_tower": counts.instance_tower,
            },
            "config": config,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "MobileNetV3-FPN panoptic network (width {}, ASPP {} ch, FPN {} ch, instance tower {} ch)",
        config.width, config.aspp_channels, config.fpn_channels, config.instance_channels
    );
    let m = |n: usize| format!("{:>12} ({:.2} M)", n, n as f64 / 1e6);
    println!(
        "  backbone (MobileNetV3-Large features) {}",
        m(counts.backbone)
    );
    println!(
        "  semantic path (ASPP, FPN, heads)      {}",
        m(counts.semantic_path)
    );
    println!(
        "  instance tower (centers, offsets)     {}",
        m(counts.instance_tower)
    );
    println!(
        "  total trainable parameters            {}",
        m(counts.params)
    );
    Ok(())
}

pub fn train_perception(a: TrainPerceptionArgs) -> Result<()> {
    let (mut config, mut text) = load_config(a.config.as_deref())?;
    if let Some(init) = a.init {
        anyhow::ensure!(
            config.init.is_none() && config.backbone_weights.is_none(),
            "--init: the config already names `init` or `backbone_weights`; give one of them"
        );
        // The run directory's config.toml records the leg's start like any other field.
        text = format!(
            "# Set by --init.\ninit = {}\n{text}",
            serde_json::to_string(&init.display().to_string())?
        );
        config.init = Some(init);
    }
    let run = RunDir {
        root: expand_home(&a.run_dir),
    };
    // Before the validation frames are read: a run directory that is a file, or one that
    // holds a run and no --resume or --force, is refused at once.
    let start = run.prepare(a.resume, a.force)?;
    let device = a.backend.device()?;
    let last_stage = config.resolution.last().expect("validated");
    let mut validator = SemanticValidator::new(
        &expand_home(&config.data.val),
        &config.data.val_split,
        config.data.val_frames,
        last_stage.frame_size(),
        config.loss.offset_scale as f32,
        device.clone(),
    )?;
    let bar = ProgressBar::new(config.optim.steps);
    bar.set_style(
        ProgressStyle::with_template("train {pos}/{len} [{bar:30}] {per_sec} ETA {eta} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let commit = wayguard_core::run::git_commit();
    let job = TrainJob {
        config: &config,
        config_text: &text,
        run: &run,
        start,
        git_commit: &commit,
    };
    let net = train(&job, &device, &mut validator, &mut |r| {
        bar.set_position(r.step);
        bar.set_message(format!(
            "lr {:.2e} loss {:.3} (sem {:.3} aux {:.3} ctr {:.5} off {:.3}) {:.2} it/s skipped {}",
            r.lr,
            r.losses["total"],
            r.losses["semantic"],
            r.losses["aux"],
            r.losses["center"],
            r.losses["offset"],
            r.steps_per_s,
            r.skipped_total
        ));
    })?;
    bar.finish();
    let counts = net.param_counts();
    println!(
        "done: {} steps; run directory {} (best model: {})",
        config.optim.steps,
        run.root.display(),
        run.best_model().display()
    );
    println!("network: {} trainable parameters", counts.params);
    Ok(())
}

#[derive(Args)]
pub struct BenchPerceptionArgs {
    /// Model file (default: an untrained network of the default config, same cost).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Input size WIDTHxHEIGHT.
    #[arg(long, default_value = "512x260")]
    size: String,
    /// Timed repeats after one warm-up pass.
    #[arg(long, default_value_t = 20)]
    repeats: usize,
    /// Engine that runs the network: flex (burn, pure Rust) or onnx (ONNX Runtime, loaded
    /// from ORT_DYLIB_PATH or a pip-installed onnxruntime).
    #[arg(long, default_value = "flex")]
    runtime: wayguard_vision::onnx_runtime::Runtime,
}

#[derive(Args)]
pub struct BenchTrainStepArgs {
    /// Training config whose network, loss and optimiser to time (default: the built-in
    /// configs/perception.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Backends to time, one after the other in this run (repeat the flag): flex, libtorch,
    /// libtorch-cuda, cuda. The first is the reference of the ratios.
    #[arg(long = "backend", default_values = ["flex"])]
    backends: Vec<Backend>,
    /// Training input size WIDTHxHEIGHT (the config's first resolution stage is 256x130).
    #[arg(long, default_value = "256x130")]
    size: String,
    /// Batch size (default: the config's).
    #[arg(long)]
    batch: Option<usize>,
    /// Timed steps per backend after one warm-up step.
    #[arg(long, default_value_t = 10)]
    repeats: usize,
}

pub fn bench_train_step(a: BenchTrainStepArgs, json: bool) -> Result<()> {
    let (config, _) = load_config(a.config.as_deref())?;
    let (width, height) = crate::common::parse_size(&a.size)?;
    anyhow::ensure!(a.repeats > 0, "--repeats must be at least 1");
    let batch = a.batch.unwrap_or(config.optim.batch_size);
    let mut rows = Vec::new();
    for backend in &a.backends {
        let device = backend.device()?;
        let bar = ProgressBar::new(a.repeats as u64);
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "bench train-step ({backend}) [{{bar:30}}] {{pos}}/{{len}} steps"
            ))
            .expect("valid template")
            .progress_chars("=> "),
        );
        if json {
            bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        rows.push(wayguard_eval::bench::bench_train_step(
            &config,
            &device,
            backend.name(),
            (height, width),
            batch,
            a.repeats,
            || bar.inc(1),
        )?);
        bar.finish_and_clear();
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    println!(
        "training step, {width}x{height} batch {batch}, {} parameters, {} timed steps each \
         after one warm-up, one run",
        rows[0].params, a.repeats
    );
    println!();
    println!(
        "| backend | median ms | min ms | max ms | steps/s | x {} | first loss |",
        rows[0].backend
    );
    println!("|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {:.0} | {:.0} | {:.0} | {:.2} | {:.2} | {:.5} |",
            r.backend,
            r.step_ms.median,
            r.step_ms.min,
            r.step_ms.max,
            r.steps_per_s,
            rows[0].step_ms.median / r.step_ms.median,
            r.first_loss
        );
    }
    Ok(())
}

pub fn bench_perception(a: BenchPerceptionArgs, json: bool) -> Result<()> {
    let device = Device::flex();
    let (width, height) = crate::common::parse_size(&a.size)?;
    let net = match &a.model {
        Some(m) => wayguard_vision::checkpoint::load(m, &device)?.0,
        None => ModelConfig::default().init(&device),
    };
    let bar = ProgressBar::new(a.repeats as u64);
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let model = wayguard_vision::infer::Panoptic::new(net, (height, width), device)
        .with_runtime(a.runtime, 0)?;
    let b = wayguard_eval::bench::bench_perception(&model, a.repeats, || bar.inc(1))?;
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
        return Ok(());
    }
    println!(
        "perception {}x{} batch 1, {} parameters, runtime {} ({} flex threads), {} repeats",
        b.width, b.height, b.params, b.runtime, b.threads, b.repeats
    );
    let row = |name: &str, s: &wayguard_eval::stats::Spread| {
        println!(
            "  {name:<22} min {:>8.2}  median {:>8.2}  max {:>8.2}",
            s.min, s.median, s.max
        );
    };
    row("forward ms", &b.forward_ms);
    row("post-processing ms", &b.postprocess_ms);
    match b.peak_rss_mib {
        Some(m) => println!("  peak RSS {m:.0} MiB"),
        None => println!("  peak RSS unknown on this OS"),
    }
    Ok(())
}

#[derive(Args)]
pub struct PlotArgs {
    /// A run directory (with curves.csv, and validation.jsonl if it validated).
    run_dir: PathBuf,
    /// Output PNG (default: RUN_DIR/curves.png).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn plot(a: PlotArgs) -> Result<()> {
    use wayguard_eval::plot::{draw, panels_from_csv, panels_from_jsonl};
    let dir = expand_home(&a.run_dir);
    let mut panels = panels_from_csv(&dir.join("curves.csv"), &["height", "width"])?;
    let val = dir.join("validation.jsonl");
    if val.exists() {
        panels.extend(panels_from_jsonl(&val, "step")?);
    }
    let out = a.out.unwrap_or_else(|| dir.join("curves.png"));
    output::png_file(&out).context("--out")?;
    draw(
        &panels,
        &format!("training curves: {}", dir.display()),
        3,
        &out,
    )?;
    println!("wrote {}", out.display());
    Ok(())
}

#[derive(Args)]
pub struct InferPerceptionArgs {
    /// Model file (safetensors with its config).
    #[arg(long)]
    model: PathBuf,
    /// A PNG image or a folder searched recursively for *.png; an image over 8000 px a side
    /// is refused from its header, before it is decoded.
    #[arg(long)]
    input: PathBuf,
    /// Output folder: overlays, *_pred_labelTrainIds.png, and COCO panoptic (panoptic.json +
    /// panoptic/*.png).
    #[arg(long)]
    out: PathBuf,
    /// Network input size WIDTHxHEIGHT; images of other sizes are resized to it and the outputs
    /// back to the image size.
    #[arg(long, default_value = "512x260")]
    size: String,
    /// Traffic-light state classifier (`wayguard train signals`): adds lights.jsonl and state
    /// boxes in the overlays.
    #[arg(long)]
    signals: Option<PathBuf>,
}

pub fn infer_perception(a: InferPerceptionArgs) -> Result<()> {
    use wayguard_eval::predictions::{pngs_under, write_predictions};
    let device = Device::flex();
    let (width, height) = crate::common::parse_size(&a.size)?;
    output::dir(&a.out).context("--out")?;
    let (net, _) = wayguard_vision::checkpoint::load(&a.model, &device)?;
    let mut model = wayguard_vision::infer::Panoptic::new(net, (height, width), device.clone());
    if let Some(path) = &a.signals {
        let signals = wayguard_vision::traffic_light::load(path, &device)?;
        model.signals = Some((
            signals,
            wayguard_vision::traffic_light::Thresholds::default(),
        ));
    }
    let inputs = pngs_under(&a.input)?;
    let bar = ProgressBar::new(inputs.len() as u64);
    write_predictions(&mut model, &inputs, &a.out, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    println!(
        "{} images -> {} (overlays, *_pred_labelTrainIds.png, panoptic.json + panoptic/)",
        inputs.len(),
        a.out.display()
    );
    Ok(())
}

#[derive(Args)]
pub struct EvalPerceptionArgs {
    /// Model file.
    #[arg(long)]
    model: PathBuf,
    /// Cityscapes-layout folder (the simulator's held-out export, or the real Cityscapes).
    #[arg(long)]
    data: PathBuf,
    /// Split inside the folder.
    #[arg(long, default_value = "val")]
    split: String,
    /// Score only the first N frames (at least 1).
    #[arg(long, value_parser = crate::at_least_one)]
    limit: Option<usize>,
    /// Network input size WIDTHxHEIGHT.
    #[arg(long, default_value = "512x260")]
    size: String,
    /// Seed of the bootstrap's ChaCha8 generator.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Bootstrap replicates.
    #[arg(long, default_value_t = wayguard_eval::report::BOOTSTRAP_REPLICATES)]
    replicates: usize,
    /// Instance grouping: the center heatmap's threshold (default: the post-processor's).
    #[arg(long)]
    center_threshold: Option<f32>,
    /// Instance grouping: the side of the max-pool window that keeps one center per peak,
    /// pixels, odd (default: the post-processor's).
    #[arg(long)]
    nms_kernel: Option<usize>,
    /// Also write the JSON report here.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    ship: crate::common::ShipArgs,
}

pub fn eval_perception(a: EvalPerceptionArgs, json: bool) -> Result<()> {
    anyhow::ensure!(a.replicates > 0, "--replicates must be at least 1");
    let mut post = wayguard_vision::postprocess::PostConfig::default();
    if let Some(t) = a.center_threshold {
        anyhow::ensure!(
            t > 0.0 && t < 1.0,
            "--center-threshold must lie strictly between 0 and 1, got {t}"
        );
        post.center_threshold = t;
    }
    if let Some(k) = a.nms_kernel {
        anyhow::ensure!(k % 2 == 1, "--nms-kernel must be odd, got {k}");
        post.nms_kernel = k;
    }
    let device = Device::flex();
    let (width, height) = crate::common::parse_size(&a.size)?;
    a.ship.check()?;
    if let Some(out) = &a.out {
        output::file(out).context("--out")?;
    }
    let data = expand_home(&a.data);
    let mut score = |model_path: &Path, what: &str| -> Result<_> {
        use rand_chacha::rand_core::SeedableRng;
        let (net, config) = wayguard_vision::checkpoint::load(model_path, &device)?;
        let params = net.param_counts().params;
        let mut model = wayguard_vision::infer::Panoptic::new(net, (height, width), device.clone());
        model.post = post.clone();
        let total = a
            .limit
            .unwrap_or(usize::MAX)
            .min(wayguard_vision::data::FrameList::cityscapes(&data, &a.split)?.len());
        let bar = ProgressBar::new(total as u64);
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "eval perception ({what}) [{{bar:30}}] {{pos}}/{{len}} frames ({{eta}} left)"
            ))
            .expect("valid template")
            .progress_chars("=> "),
        );
        if json {
            bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
        let report = wayguard_eval::perception::evaluate(
            &model,
            &data,
            &a.split,
            a.limit,
            a.replicates,
            &mut rng,
            |i| bar.set_position(i as u64),
        )?;
        bar.finish_and_clear();
        Ok((report, params, config))
    };

    let Some(dir) = &a.ship.ship else {
        let (report, _, _) = score(&a.model, "model")?;
        return print_report(&report, a.out.as_deref(), json);
    };
    let request = ShipRequest {
        dir: dir.clone(),
        only_if_better: a.ship.only_if_better,
        provenance: a.ship.provenance(),
        leg_note: a.ship.leg_note.clone(),
        evaluation: serde_json::json!({ "data": a.data, "split": a.split, "size": a.size }),
    };
    let report = match ship_perception(&a.model, &request, &device, &mut score)? {
        ShipOutcome::Kept {
            report,
            metric,
            new,
            old,
        } => {
            println!(
                "not shipped: {metric:?} {new:.4} does not beat the shipped model's {old:.4} \
                 on the same {} frames; {} is unchanged",
                report.images,
                dir.display()
            );
            report
        }
        ShipOutcome::Shipped { report, beaten } => {
            if let Some((metric, new, old)) = beaten {
                println!("shipped: {metric:?} {new:.4} beats the shipped model's {old:.4}");
            }
            report
        }
    };
    print_report(&report, a.out.as_deref(), json)
}

fn print_report(
    report: &wayguard_eval::report::EvalReport,
    out: Option<&Path>,
    json: bool,
) -> Result<()> {
    let text = serde_json::to_string_pretty(report)?;
    if let Some(out) = out {
        std::fs::write(out, &text).with_context(|| format!("{}: cannot write", out.display()))?;
    }
    if json {
        println!("{text}");
    } else {
        print!("{}", report.markdown());
    }
    Ok(())
}

fn show_targets(a: ShowTargetsArgs, json: bool) -> Result<()> {
    use wayguard_vision::data::FrameList;
    use wayguard_vision::overlay::instance_branch::target_sheet;
    anyhow::ensure!(a.frames > 0, "--frames must be at least 1");
    let (width, height) = crate::common::parse_size(&a.size)?;
    output::png_file(&a.out).context("--out")?;
    let device = Device::flex();
    let (net, config) = wayguard_vision::checkpoint::load(&a.model, &device)?;
    let model = wayguard_vision::infer::Panoptic::new(net, (height, width), device);
    let list = FrameList::cityscapes(&expand_home(&a.data), &a.split)?;
    let sheet = target_sheet(&model, &list, a.frames, width, height)?;
    let (w, h, checks) = (sheet.width, sheet.height, &sheet.checks);
    wayguard_core::image::write_rgb(&a.out, w, h, &sheet.rgb)?;
    if json {
        let rows: Vec<_> = checks
            .iter()
            .map(|(stem, c)| serde_json::json!({ "frame": stem, "check": c }))
            .collect();
        println!(
            "{}",
            serde_json::json!({ "out": a.out, "model_config": config, "frames": rows })
        );
        return Ok(());
    }
    println!(
        "{} ({w}x{h}): per frame, targets (panoptic, heatmap, offsets) then the model's",
        a.out.display()
    );
    println!();
    println!(
        "| frame | instances | centers found | heat at true centers | offset error px | offset length px |"
    );
    println!("|---|---|---|---|---|---|");
    for (stem, c) in checks {
        println!(
            "| {stem} | {} | {} | {:.3} | {:.1} | {:.1} |",
            c.instances,
            c.predicted_centers,
            c.heat_at_centers,
            c.offset_error_px,
            c.offset_length_px
        );
    }
    println!();
    println!("offset length px is the error of predicting no offset at all.");
    Ok(())
}

fn export_onnx(a: ExportOnnxArgs) -> Result<()> {
    let device = Device::flex();
    let (width, height) = crate::common::parse_size(&a.size)?;
    output::file(&a.out).context("--out")?;
    let net = match &a.model {
        Some(m) => wayguard_vision::checkpoint::load(m, &device)?.0,
        None => ModelConfig::default().init(&device),
    };
    let check = PathBuf::from(format!("{}.check.safetensors", a.out.display()));
    let (onnx, check_bytes) = wayguard_vision::onnx::export_with_check(net, height, width)?;
    std::fs::write(&a.out, &onnx).with_context(|| format!("{}: cannot write", a.out.display()))?;
    std::fs::write(&check, &check_bytes)
        .with_context(|| format!("{}: cannot write", check.display()))?;
    println!(
        "wrote {} ({:.1} MB, input 1x3x{height}x{width}) and {}\ncheck it: python3 scripts/check_onnx.py {} {}",
        a.out.display(),
        onnx.len() as f64 / 1e6,
        check.display(),
        a.out.display(),
        check.display()
    );
    Ok(())
}

#[derive(Args)]
pub struct TrainSignalsArgs {
    /// Training folder (simulator export with wayguard.json sidecars).
    #[arg(long, default_value = "~/.cache/wayguard/data/sim-train")]
    data: PathBuf,
    #[arg(long, default_value = "train")]
    split: String,
    /// Held-out folder scored after training.
    #[arg(long, default_value = "~/.cache/wayguard/data/sim-val")]
    val: PathBuf,
    #[arg(long, default_value = "val")]
    val_split: String,
    /// Use only the first N frames of the training split (at least 1).
    #[arg(long, value_parser = crate::at_least_one)]
    limit: Option<usize>,
    #[arg(long, default_value_t = 3000)]
    steps: usize,
    #[arg(long, default_value_t = 64)]
    batch_size: usize,
    #[arg(long, default_value_t = 0.003)]
    lr: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output model file; the held-out scores go beside it as <out>.json.
    #[arg(long)]
    out: PathBuf,
}

pub fn train_signals(a: TrainSignalsArgs, json: bool) -> Result<()> {
    use wayguard_vision::traffic_light::{Thresholds, predict, samples, save, score, train};
    anyhow::ensure!(
        a.steps > 0 && a.batch_size > 0,
        "--steps and --batch-size must be at least 1"
    );
    anyhow::ensure!(
        a.lr.is_finite() && a.lr > 0.0,
        "--lr must be a positive number, got {}",
        a.lr
    );
    output::file(&a.out).context("--out")?;
    let device = Device::flex();
    let train_set = samples(&expand_home(&a.data), &a.split, a.limit)?;
    let val_set = samples(&expand_home(&a.val), &a.val_split, None)?;
    let bar = ProgressBar::new(a.steps as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "train signals {pos}/{len} [{bar:30}] {per_sec} ETA {eta} {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let started = std::time::Instant::now();
    let net = train(
        &train_set,
        a.steps,
        a.batch_size,
        a.lr,
        a.seed,
        &device,
        |s, loss| {
            bar.set_position(s as u64);
            bar.set_message(format!("loss {loss:.4}"));
        },
    );
    bar.finish_and_clear();
    let probs = predict(&net, &val_set.crops, &device);
    let t = Thresholds::default();
    let ped: Vec<[f32; 3]> = probs.iter().map(|p| p.0).collect();
    let veh: Vec<[f32; 3]> = probs.iter().map(|p| p.1).collect();
    let report = serde_json::json!({
        "model": "traffic-light state crop classifier (wayguard_vision::traffic_light)",
        "git_commit": wayguard_core::run::git_commit(),
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "train_data": format!("{} (split {}, first {} frames)", a.data.display(), a.split,
            a.limit.map_or("all".to_owned(), |n| n.to_string())),
        "val_data": format!("{} (split {})", a.val.display(), a.val_split),
        "train_crops": train_set.len(),
        "val_crops": val_set.len(),
        "steps": a.steps,
        "batch_size": a.batch_size,
        "lr": a.lr,
        "seed": a.seed,
        "wall_s": started.elapsed().as_secs_f64(),
        "thresholds": t,
        "pedestrian": score(&ped, &val_set.pedestrian, &t),
        "vehicle": score(&veh, &val_set.vehicle, &t),
    });
    save(&net, &a.out)?;
    let report_path = PathBuf::from(format!("{}.json", a.out.display()));
    std::fs::write(&report_path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("{}: cannot write", report_path.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{} training crops, {} held-out crops; wrote {} and {}",
            train_set.len(),
            val_set.len(),
            a.out.display(),
            report_path.display()
        );
        for head in ["pedestrian", "vehicle"] {
            let h = &report[head];
            println!(
                "  {head:<10} argmax accuracy {:.3}  answered {:.3}  accuracy when answered {:.3}  false go {:.4}",
                h["argmax_accuracy"].as_f64().unwrap_or(0.0),
                h["answered"].as_f64().unwrap_or(0.0),
                h["answered_accuracy"].as_f64().unwrap_or(0.0),
                h["false_go"].as_f64().unwrap_or(0.0)
            );
        }
    }
    Ok(())
}
