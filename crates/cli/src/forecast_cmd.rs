//! `wayguard train forecast`, `wayguard eval forecast` and `wayguard bench forecast`.

use anyhow::{Context, Result, bail};
use clap::Args;
use std::io::Write;
use std::path::{Path, PathBuf};
use wayguard_eval::forecast::{ForecastValidator, bench_streaming, evaluate, tune_threshold};
use wayguard_eval::ship::{forecast_fields, place_forecast};
use wayguard_forecast::baselines::{ConstantVelocity, CopyLast};
use wayguard_forecast::centroid_gru::CentroidGru;
use wayguard_forecast::data::{SeqSet, Source};
use wayguard_forecast::oracle::OracleMotion;
use wayguard_forecast::train::{
    RunDir, RunStart, TrainConfig, TrainJob, checkpoint_step, expand_home, train,
};
use wayguard_forecast::{ConvGruForecaster, Device, Forecaster, MaskFrame};

const DEFAULT_CONFIG: &str = include_str!("../../../configs/forecast.toml");

fn load_config(path: Option<&Path>) -> Result<(TrainConfig, String)> {
    let (name, text) = crate::common::config_text(path, "configs/forecast.toml", DEFAULT_CONFIG)?;
    Ok((TrainConfig::from_toml(&name, &text)?, text))
}

#[derive(Args)]
pub struct TrainForecastArgs {
    /// Training config (default: the built-in configs/forecast.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run directory: config copy, run.json, curves.csv, checkpoints, best model.
    #[arg(long, default_value = "~/.cache/wayguard/runs/forecast")]
    run_dir: PathBuf,
    /// Continue from the run directory's last checkpoint.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Discard the run already in --run-dir (or, with --centroid-gru, the baseline in
    /// RUN_DIR/centroid_gru/) and start again; without --resume or --force a run directory
    /// that holds a run is refused.
    #[arg(long)]
    force: bool,
    /// Stop after this many steps of this invocation (with a checkpoint); resume later.
    #[arg(long)]
    max_steps: Option<u64>,
    /// Train the centroid-GRU baseline ([centroid_gru] of the config) instead, into
    /// RUN_DIR/centroid_gru/.
    #[arg(long)]
    centroid_gru: bool,
}

pub fn train_forecast(a: TrainForecastArgs) -> Result<()> {
    let (config, text) = load_config(a.config.as_deref())?;
    let run = RunDir {
        root: expand_home(&a.run_dir),
    };
    // Before the sequences are built: a run directory that holds a run and no --resume or
    // --force is refused at once. The centroid-GRU baseline trains in one go into a folder
    // of its own, with the same rule.
    let start = if a.centroid_gru {
        anyhow::ensure!(
            !a.resume,
            "--resume: the centroid-GRU baseline trains in one go and cannot resume"
        );
        RunDir {
            root: run.root.join("centroid_gru"),
        }
        .prepare(false, a.force)?
    } else {
        run.prepare(a.resume, a.force)?
    };
    let building = crate::common::bar(
        0,
        "building perception-mode sequences: {pos} {per_sec}",
        false,
    );
    let (train_src, val_src) = config.sources(&mut || building.inc(1))?;
    building.finish_and_clear();
    if a.centroid_gru {
        let c = &config.centroid_gru;
        let b = crate::common::bar(
            c.steps,
            "train centroid GRU {pos}/{len} [{bar:30}] ETA {eta} {msg}",
            false,
        );
        let spec = wayguard_forecast::ForecastSpec {
            width: config.model.width,
            height: config.model.height,
            past: config.model.past,
            future: config.model.future,
            step_s: config.model.step_s,
            context: false,
        };
        let out = run.root.join("centroid_gru");
        let val = wayguard_forecast::centroid_gru::train(
            c,
            &spec,
            config.seed,
            &train_src,
            &val_src,
            &out,
            &mut |s, l| {
                b.set_position(s);
                b.set_message(format!("loss {l:.4}"));
            },
        )?;
        b.finish();
        println!(
            "done: {} steps; validation Smooth-L1 {val:.4}; model {}",
            c.steps,
            out.join("centroid_gru.safetensors").display()
        );
        return Ok(());
    }
    let mut validator = ForecastValidator {
        source: val_src,
        limit: config.data.val_sequences,
    };
    let b = crate::common::bar(
        config.optim.steps,
        "train forecast {pos}/{len} [{bar:30}] ETA {eta} {msg}",
        false,
    );
    if start == RunStart::Resume
        && let Some(s) = checkpoint_step(&run)
    {
        b.set_position(s);
    }
    let commit = wayguard_core::run::git_commit();
    let job = TrainJob {
        config: &config,
        config_text: &text,
        run: &run,
        start,
        git_commit: &commit,
        max_steps: a.max_steps,
    };
    let net = train(&job, train_src, &Device::flex(), &mut validator, &mut |r| {
        b.set_position(r.step);
        b.set_message(format!(
            "lr {:.2e} tf {:.2} loss {:.3} (dice {:.3} focal {:.3} cal {:.3}) {:.2} it/s",
            r.lr,
            r.teacher_forcing,
            r.losses["total"],
            r.losses["dice"],
            r.losses["focal"],
            r.losses["calibration"],
            r.steps_per_s
        ));
    })?;
    b.finish();
    let done = checkpoint_step(&run).unwrap_or(0);
    println!(
        "{} of {} steps; run directory {} (best model: {})",
        done,
        config.optim.steps,
        run.root.display(),
        run.best_model().display()
    );
    if done < config.optim.steps {
        println!("resume with the same command and --resume");
    }
    println!("network: {} trainable parameters", net.num_params());
    Ok(())
}

#[derive(Args)]
pub struct EvalForecastArgs {
    /// ConvGRU model file (safetensors with its config).
    #[arg(long)]
    model: PathBuf,
    /// Held-out `wayguard dataset gen-seq` folder.
    #[arg(long)]
    data: PathBuf,
    /// Centroid-GRU baseline model file (default: left out of the comparison).
    #[arg(long)]
    centroid_gru: Option<PathBuf>,
    /// MC dropout passes (default: the model file's).
    #[arg(long)]
    mc_samples: Option<usize>,
    /// Score only the first N sequences (at least 1).
    #[arg(long, value_parser = crate::at_least_one)]
    limit: Option<usize>,
    /// Folder for report.json, iou_per_horizon.png and reliability.png.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Before scoring, choose the ConvGRU's mask threshold on this validation folder (never a
    /// test folder): the candidate 0.05, 0.10, ..., 0.95 of the highest mean IoU; scored
    /// and shipped with it. Without: the model file's threshold.
    #[arg(long)]
    tune_threshold: Option<PathBuf>,
    /// Also score the upper bounds that read every thing's true motion (`oracle_velocity`,
    /// `oracle_velocity_capped` at 4 steps, `oracle_shift`; crates/forecast/src/oracle.rs):
    /// how far above copy-last moving each thing's last mask can get. Needs sequences with
    /// instance values (gen-seq --instances).
    #[arg(long)]
    oracle: bool,
    /// Ships forecast.safetensors (and centroid_gru.safetensors) as f16.
    #[command(flatten)]
    ship: crate::common::ShipArgs,
}

pub fn eval_forecast(a: EvalForecastArgs, json: bool) -> Result<()> {
    let device = Device::flex();
    a.ship.check()?;
    if let Some(out) = &a.out {
        wayguard_core::output::dir(out).context("--out")?;
    }
    let (mut model, mut cgru) = (a.model.clone(), a.centroid_gru.clone());
    let sweep = match &a.tune_threshold {
        Some(val) => {
            let mut convgru = ConvGruForecaster::load(&model, a.mc_samples, &device)?;
            let set = SeqSet::open(&expand_home(val))?;
            let b = crate::common::bar(
                set.len() as u64,
                "tune threshold [{bar:30}] {pos}/{len} validation sequences ({eta} left)",
                json,
            );
            let sweep = tune_threshold(&mut convgru, &Source::Files(set), None, &mut |i| {
                b.set_position(i as u64)
            })?;
            b.finish_and_clear();
            Some(sweep)
        }
        None => None,
    };
    let placed = match &a.ship.ship {
        Some(dir) => {
            let placed = place_forecast(
                &model,
                cgru.as_deref(),
                sweep.as_ref().map(|s| s.best),
                dir,
                &device,
            )?;
            model = placed.convgru.clone();
            cgru = placed.centroid_gru.clone();
            Some(placed)
        }
        None => None,
    };
    let mut convgru = ConvGruForecaster::load(&model, a.mc_samples, &device)?;
    if let Some(s) = &sweep {
        convgru.set_threshold(s.best);
    }
    let spec = convgru.spec().clone();
    let mut methods: Vec<Box<dyn Forecaster>> = vec![
        Box::new(convgru),
        Box::new(CopyLast::new(spec.clone())),
        Box::new(ConstantVelocity::new(spec.clone(), Default::default())),
    ];
    if let Some(c) = &cgru {
        methods.push(Box::new(CentroidGru::load(c, &device)?));
    }
    let set = SeqSet::open(&expand_home(&a.data))?;
    let total = a.limit.unwrap_or(usize::MAX).min(set.len());
    let source = Source::Files(set);
    let b = crate::common::bar(
        total as u64,
        "eval forecast [{bar:30}] {pos}/{len} sequences ({eta} left)",
        json,
    );
    let oracles: &[OracleMotion] = if a.oracle { &OracleMotion::ALL } else { &[] };
    let report = evaluate(&mut methods, oracles, &source, a.limit, &mut |i| {
        b.set_position(i as u64)
    })?;
    b.finish_and_clear();
    let mut value = report.to_json();
    if let (Some(s), Some(val)) = (&sweep, &a.tune_threshold) {
        value["threshold_sweep"] = serde_json::json!({ "data": val, "sweep": s });
    }
    if let Some(out) = &a.out {
        std::fs::write(
            out.join("report.json"),
            serde_json::to_string_pretty(&value)?,
        )?;
        report.plot_per_horizon(&out.join("iou_per_horizon.png"))?;
        report.plot_reliability(&out.join("reliability.png"))?;
    }
    if let (Some(dir), Some(placed)) = (&a.ship.ship, &placed) {
        wayguard_core::manifest::write(
            dir,
            forecast_fields(placed)?,
            serde_json::json!({
                "data": a.data,
                "mc_samples": a.mc_samples,
                "metrics": value,
            }),
            &a.ship.provenance(),
        )?;
    }
    let mut out = std::io::stdout().lock();
    if json {
        writeln!(out, "{}", serde_json::to_string_pretty(&value)?)?;
    } else {
        if let (Some(s), Some(val)) = (&sweep, &a.tune_threshold) {
            writeln!(
                out,
                "ConvGRU mask threshold {:.2}, chosen on {} ({} sequences): mean IoU {:.4} \
                 there, {:.4} at 0.5\n",
                s.best,
                val.display(),
                s.sequences,
                s.best_mean_iou,
                s.mean_iou_at_half
            )?;
        }
        write!(out, "{}", report.markdown())?;
    }
    Ok(())
}

#[derive(Args)]
pub struct BenchForecastArgs {
    /// Model file (default: an untrained network of the default config: the same cost).
    #[arg(long)]
    model: Option<PathBuf>,
    /// MC dropout passes (default: the model's, 8 for the default config).
    #[arg(long)]
    mc_samples: Option<usize>,
    /// Timed pushes after the warm-up.
    #[arg(long, default_value_t = 50)]
    repeats: usize,
    /// Untimed pushes first (fills the recurrent state, warms caches).
    #[arg(long, default_value_t = 16)]
    warmup: usize,
    /// Frames from this `gen-seq` folder (default: a synthetic moving blob; the cost does not
    /// depend on the content).
    #[arg(long)]
    data: Option<PathBuf>,
}

pub fn bench_forecast(a: BenchForecastArgs, json: bool) -> Result<()> {
    if a.repeats == 0 {
        bail!("--repeats must be at least 1");
    }
    let device = Device::flex();
    let mut f = match &a.model {
        Some(m) => ConvGruForecaster::load(m, a.mc_samples, &device)?,
        None => {
            let mut c = wayguard_forecast::ModelConfig::default();
            if let Some(n) = a.mc_samples {
                c.mc_samples = n;
            }
            c.validate().map_err(anyhow::Error::msg)?;
            ConvGruForecaster::new(c.init(&device), c, device.clone())
        }
    };
    let spec = f.spec().clone();
    let n = a.warmup + a.repeats;
    let frames: Vec<MaskFrame> = match &a.data {
        Some(d) => {
            let set = SeqSet::open(&expand_home(d))?;
            let mut v = Vec::with_capacity(n);
            'outer: for i in 0..set.len() {
                let s = set.load(i)?;
                for t in 0..s.frames {
                    v.push(s.frame(t, spec.context)?);
                    if v.len() == n {
                        break 'outer;
                    }
                }
            }
            v
        }
        None => (0..n)
            .map(|t| {
                let (w, h) = (spec.width, spec.height);
                let mut m = vec![0.0f32; wayguard_forecast::DYNAMIC_CHANNELS * w * h];
                let x0 = (t * 2) % (w - 8);
                for y in h / 2..h / 2 + 8 {
                    for x in x0..x0 + 8 {
                        m[y * w + x] = 1.0;
                    }
                }
                let ctx = spec
                    .context
                    .then(|| vec![0.0; wayguard_forecast::CONTEXT_CHANNELS * w * h]);
                MaskFrame::new(w, h, m, ctx)
            })
            .collect::<Result<_, _>>()?,
    };
    let b = crate::common::bar(
        frames.len() as u64,
        "bench forecast [{bar:30}] {pos}/{len}",
        json,
    );
    let r = bench_streaming(&mut f, &frames, a.warmup, &mut || b.inc(1))?;
    b.finish_and_clear();
    if json {
        let mut v = serde_json::to_value(&r)?;
        v["mc_samples"] = f.config().mc_samples.into();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "ConvGRU streaming step at {}x{}: one encoder step + {}-step rollout, {} MC passes, {} threads, {} timed pushes",
        r.width,
        r.height,
        r.steps,
        f.config().mc_samples,
        r.threads,
        r.repeats
    );
    println!(
        "  push ms   min {:>8.2}  median {:>8.2}  max {:>8.2}",
        r.push_ms.min, r.push_ms.median, r.push_ms.max
    );
    Ok(())
}
