//! `wayguard dataset ...`: Cityscapes-layout datasets from the head camera.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use wayguard_core::image::write_rgb;
use wayguard_datagen::dataset::{GenSpec, check, contact_sheet, generate};
use wayguard_sim::Scenario;

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Write camera frames with Cityscapes ground truth (leftImg8bit/ and gtFine/).
    Gen(GenArgs),
    /// Write sequences of dynamic-object masks (past + future frames, one per decision) for
    /// the forecaster, as safetensors files with an index.json.
    GenSeq(GenSeqArgs),
    /// Validate a Cityscapes-layout folder (wayguard's or the real Cityscapes) and print
    /// per-class pixel statistics.
    Check(CheckArgs),
    /// A contact sheet: frames with their colour-coded labels and instance outlines side by
    /// side (PNG).
    Show(ShowArgs),
    /// How much of a sequence set's observed image motion is the person's own turning: the
    /// frame-to-frame IoU of the dynamic masks over the turning steps, as seen and with the
    /// turn undone (the warp of the forecaster's `model.turn_compensation`).
    SeqTurns(SeqTurnsArgs),
}

#[derive(Args)]
pub struct SeqTurnsArgs {
    /// A `wayguard dataset gen-seq` folder (its sequences must carry the person's poses).
    dir: PathBuf,
    /// The camera's horizontal field of view (configs/sim.toml).
    #[arg(long, default_value_t = 90.0)]
    hfov_deg: f64,
    /// Steps whose turn exceeds this many radians count as turning.
    #[arg(long, default_value_t = 0.01)]
    min_turn_rad: f64,
}

#[derive(Args)]
pub struct ShowArgs {
    /// The dataset's root.
    dir: PathBuf,
    /// Output PNG.
    #[arg(long, default_value = "sheet.png")]
    out: PathBuf,
    /// Frames on the sheet (the first ones in sorted order).
    #[arg(long, default_value_t = 12)]
    frames: usize,
    /// Frames per row.
    #[arg(long, default_value_t = 2)]
    columns: usize,
    /// Widest tile in pixels (frames are scaled down to it).
    #[arg(long, default_value_t = 384)]
    tile_width: usize,
}

#[derive(Args)]
pub struct GenArgs {
    /// Scenario preset.
    #[arg(long, default_value = "mixed")]
    scenario: String,
    /// TOML file merged over the preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Frames to write.
    #[arg(long, default_value_t = 100)]
    frames: usize,
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "512x260")]
    size: String,
    /// Decisions between frames of one episode.
    #[arg(long, default_value_t = 8)]
    every: usize,
    /// Most frames per episode (sequence).
    #[arg(long, default_value_t = 10)]
    per_sequence: usize,
    /// Every n-th sequence goes to the val split (0: none).
    #[arg(long, default_value_t = 5)]
    val_every: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (created). A folder that holds anything but a dataset of this very
    /// recipe (its wayguard-dataset.json) is refused; the same recipe is written again.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
pub struct GenSeqArgs {
    /// Scenario preset.
    #[arg(long, default_value = "mixed")]
    scenario: String,
    /// TOML file merged over the preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Sequences to write.
    #[arg(long, default_value_t = 100)]
    sequences: usize,
    /// Past frames per sequence (the forecaster's input).
    #[arg(long, default_value_t = 16)]
    past: usize,
    /// Future frames per sequence (the forecaster's target).
    #[arg(long, default_value_t = 12)]
    future: usize,
    /// Mask size WIDTHxHEIGHT.
    #[arg(long, default_value = "128x64")]
    size: String,
    /// Also store the Cityscapes label map of every frame.
    #[arg(long)]
    semantic: bool,
    /// Also store each masked pixel's instance value (the forecaster's motion targets).
    #[arg(long)]
    instances: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// What the person does over the future frames: keep walking with the planner (moving),
    /// or stand still from the last observed frame on (standing: the world's own motion from
    /// a fixed camera, the forecaster's target), or stand still throughout (still).
    #[arg(long, value_enum, default_value_t = FutureEgoArg::Moving)]
    future_ego: FutureEgoArg,
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum FutureEgoArg {
    Moving,
    Standing,
    /// Standing over the observed frames too (a fixed camera; a diagnostic data set).
    Still,
}

#[derive(Args)]
pub struct CheckArgs {
    /// The dataset's root (holding leftImg8bit/ and gtFine/).
    dir: PathBuf,
}

pub fn run(cmd: DatasetCommand, json: bool) -> Result<()> {
    match cmd {
        DatasetCommand::Gen(a) => gen_cmd(a, json),
        DatasetCommand::GenSeq(a) => gen_seq_cmd(a, json),
        DatasetCommand::Check(a) => check_cmd(a, json),
        DatasetCommand::Show(a) => show_cmd(a, json),
        DatasetCommand::SeqTurns(a) => seq_turns_cmd(a, json),
    }
}

fn gen_cmd(a: GenArgs, json: bool) -> Result<()> {
    let scenario = Scenario::load(&a.scenario, a.config.as_deref())?;
    let (width, height) = crate::common::parse_size(&a.size)?;
    if a.frames == 0 || a.every == 0 || a.per_sequence == 0 {
        bail!("--frames, --every and --per-sequence must be at least 1");
    }
    let spec = GenSpec {
        scenario,
        frames: a.frames,
        width,
        height,
        every: a.every,
        per_sequence: a.per_sequence,
        val_every: a.val_every,
        seed: a.seed,
    };
    let bar = indicatif::ProgressBar::new(a.frames as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "dataset gen [{bar:30}] {pos}/{len} frames ({per_sec}, {eta} left)",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let started = std::time::Instant::now();
    let report = generate(&spec, &a.out, || bar.inc(1)).map_err(|e| anyhow::anyhow!("{e}"))?;
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    if json {
        let out = serde_json::json!({ "out": a.out, "report": report, "seconds": secs, "frames_per_s": report.frames as f64 / secs });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "wrote {} frames ({} train, {} val) from {} sequences to {} in {:.1} s ({:.1} frames/s)",
            report.frames,
            report.train,
            report.val,
            report.sequences,
            a.out.display(),
            secs,
            report.frames as f64 / secs
        );
    }
    Ok(())
}

fn seq_turns_cmd(a: SeqTurnsArgs, json: bool) -> Result<()> {
    let set = wayguard_forecast::data::SeqSet::open(&a.dir)?;
    let bar = crate::common::bar(
        set.len() as u64,
        "{bar:40} {pos}/{len} sequences {elapsed}",
        json,
    );
    let stats = wayguard_forecast::turns::turn_stats(&set, a.hfov_deg, a.min_turn_rad, |n| {
        bar.set_position(n as u64)
    })
    .with_context(|| format!("in {}", a.dir.display()))?;
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&stats)?);
    } else {
        println!(
            "{}: {} sequences, {} observed steps, {} turning by more than {} rad ({:.1} %), mean |turn| {:.3} rad",
            a.dir.display(),
            stats.sequences,
            stats.steps,
            stats.turning_steps,
            stats.min_turn_rad,
            100.0 * stats.turning_steps as f64 / stats.steps.max(1) as f64,
            stats.mean_abs_turn_rad
        );
        println!(
            "  IoU of each frame with the one before, over {} turning steps: {:.3} as seen, {:.3} with the turn undone",
            stats.turning_steps_measured, stats.turning_iou_as_seen, stats.turning_iou_turn_undone
        );
        println!(
            "  (over the {} other steps: {:.3})",
            stats.still_steps_measured, stats.still_iou
        );
    }
    Ok(())
}

fn check_cmd(a: CheckArgs, json: bool) -> Result<()> {
    // The error names the folder already.
    let report = check(&a.dir)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{}: {} frames, {} problems",
            a.dir.display(),
            report.frames,
            report.problems.len()
        );
        for p in &report.problems {
            println!("  problem: {p}");
        }
        let total: u64 = report.pixels_per_label.iter().sum();
        println!(
            "  {:<22} {:>14} {:>8}",
            "class (label id)", "pixels", "share"
        );
        for (id, &n) in report.pixels_per_label.iter().enumerate() {
            if n > 0 {
                let name = wayguard_core::labels::label(id as u8).map_or("(invalid)", |l| l.name);
                println!(
                    "  {:<22} {:>14} {:>7.2} %",
                    format!("{name} ({id})"),
                    n,
                    100.0 * n as f64 / total.max(1) as f64
                );
            }
        }
    }
    if !report.problems.is_empty() {
        bail!("{} problems in {}", report.problems.len(), a.dir.display());
    }
    Ok(())
}

fn show_cmd(a: ShowArgs, json: bool) -> Result<()> {
    if a.frames == 0 || a.columns == 0 || a.tile_width < 16 {
        bail!("--frames and --columns must be at least 1, --tile-width at least 16");
    }
    wayguard_core::output::png_file(&a.out).context("--out")?;
    // The error names the folder or file already.
    let (w, h, rgb) = contact_sheet(&a.dir, a.frames, a.columns, a.tile_width)?;
    write_rgb(&a.out, w, h, &rgb)?;
    if json {
        println!(
            "{}",
            serde_json::json!({ "out": a.out, "width": w, "height": h })
        );
    } else {
        println!("wrote {} ({w}x{h})", a.out.display());
    }
    Ok(())
}

fn gen_seq_cmd(a: GenSeqArgs, json: bool) -> Result<()> {
    use wayguard_datagen::sequences::{FutureEgo, SeqSpec, generate as generate_sequences};
    let scenario = Scenario::load(&a.scenario, a.config.as_deref())?;
    let (width, height) = crate::common::parse_size(&a.size)?;
    if a.sequences == 0 || a.past == 0 || a.future == 0 {
        bail!("--sequences, --past and --future must be at least 1");
    }
    let spec = SeqSpec {
        scenario,
        sequences: a.sequences,
        past: a.past,
        future: a.future,
        width,
        height,
        semantic: a.semantic,
        instances: a.instances,
        seed: a.seed,
        future_ego: match a.future_ego {
            FutureEgoArg::Moving => FutureEgo::Moving,
            FutureEgoArg::Standing => FutureEgo::Standing,
            FutureEgoArg::Still => FutureEgo::Still,
        },
    };
    let bar = indicatif::ProgressBar::new(a.sequences as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "dataset gen-seq [{bar:30}] {pos}/{len} sequences ({per_sec}, {eta} left)",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    wayguard_core::output::dir(&a.out).context("--out")?;
    let started = std::time::Instant::now();
    let index =
        generate_sequences(&spec, &a.out, || bar.inc(1)).map_err(|e| anyhow::anyhow!("{e}"))?;
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    if json {
        println!(
            "{}",
            serde_json::json!({ "out": a.out, "sequences": index.files.len(), "skipped": index.skipped, "seconds": secs })
        );
    } else {
        println!(
            "wrote {} sequences of {}+{} frames at {}x{} to {} in {:.1} s ({} short episodes skipped)",
            index.files.len(),
            a.past,
            a.future,
            width,
            height,
            a.out.display(),
            secs,
            index.skipped
        );
    }
    Ok(())
}
