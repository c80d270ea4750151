//! The perception training loop, in the spirit of CleanRL's single readable file: every
//! hyper-parameter lives in [`TrainConfig`] (TOML), the loop is plain code.
//!
//! - AdamW with linear warm-up, then poly (power 0.9, DeepLab) or cosine decay.
//! - A resolution schedule: the network is fully convolutional, so most steps run at a low
//!   resolution (cheap on a CPU) and the last ones at the deployment size.
//! - Batches are decoded and augmented on a worker thread ahead of the step ([`Prefetcher`]).
//! - The run directory holds the config, a `run.json` (seed, git commit, start), `curves.csv`
//!   (every loss term, learning rate, throughput) and `checkpoint/` (model + optimizer + step),
//!   written atomically so an interrupted run resumes from its last checkpoint with `--resume`.
//! - The sample order is a pure function of (seed, step), so a resumed run sees the same data as
//!   an uninterrupted one.

use crate::checkpoint::{self, ModelFileError};
use crate::data::{Augment, Batch, BatchPlan, DataError, FrameList, Framing, Layout, Prefetcher};
use crate::loss::{LossConfig, TargetTensors, panoptic_loss};
use crate::model::{ModelConfig, PanopticNet};
use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use wayguard_core::run::{CheckpointState, RunDir, RunStart, expand_home};
use wayguard_nn::{load_resume_weights, save_resume_state, seeded_init};

/// `configs/perception.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed for weight init, sample order and augmentation.
    pub seed: u64,
    #[serde(default)]
    pub model: ModelConfig,
    /// Optional torchvision-named MobileNetV3-Large weights (safetensors, `features.N...`) to
    /// start the backbone from, e.g. ImageNet weights; omitted: train from scratch.
    #[serde(default)]
    pub backbone_weights: Option<PathBuf>,
    /// Optional wayguard perception model file to start the whole network from (a training
    /// leg: usually the shipped `models/perception/perception.safetensors`); its architecture
    /// must equal `[model]`. Read only when a run starts, not on `--resume`. Omitted: the
    /// network starts from `backbone_weights` or from scratch.
    #[serde(default)]
    pub init: Option<PathBuf>,
    #[serde(default)]
    pub loss: LossConfig,
    pub data: DataConfig,
    pub optim: OptimConfig,
    /// Resolution stages in step order; the first must start at step 0.
    pub resolution: Vec<ResolutionStage>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Folders to train on, all in `layout`.
    pub train: Vec<PathBuf>,
    /// How the training folders are laid out: "cityscapes" (default; the simulator's export
    /// too) or "vistas" (Mapillary Vistas v2.0). `val` is always read as Cityscapes layout:
    /// the validator and `eval perception` read only that.
    #[serde(default)]
    pub layout: Layout,
    /// Vistas frames to leave out, one key a line; omitted: `configs/vistas-skip.txt` as built
    /// into wayguard. Only read when `layout = "vistas"`.
    #[serde(default)]
    pub vistas_skip: Option<PathBuf>,
    /// Split name inside the training folders ("training" for Vistas).
    #[serde(default = "d_train_split")]
    pub train_split: String,
    /// Held-out Cityscapes-layout folder for validation.
    pub val: PathBuf,
    /// Split name inside the validation folder.
    #[serde(default = "d_val_split")]
    pub val_split: String,
    /// Validation frames used during training (the first n; `eval perception` uses all).
    #[serde(default = "d_val_frames")]
    pub val_frames: usize,
    /// Random horizontal flip with p = 0.5.
    #[serde(default = "d_true")]
    pub flip: bool,
    /// Colour-jitter strength (brightness, contrast, saturation in [1 - j, 1 + j]).
    #[serde(default = "d_jitter")]
    pub jitter: f32,
    /// Batches prepared ahead of the step.
    #[serde(default = "d_prefetch")]
    pub prefetch: usize,
}

fn d_train_split() -> String {
    "train".into()
}
fn d_val_split() -> String {
    "val".into()
}
fn d_val_frames() -> usize {
    100
}
fn d_true() -> bool {
    true
}
fn d_jitter() -> f32 {
    0.3
}
fn d_prefetch() -> usize {
    2
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Decay {
    /// lr * (1 - t)^0.9 (DeepLab's poly schedule).
    Poly,
    /// lr * (1 + cos(pi t)) / 2.
    Cosine,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    /// Total optimisation steps.
    pub steps: u64,
    pub batch_size: usize,
    /// Peak learning rate (after warm-up).
    pub lr: f64,
    /// AdamW decoupled weight decay.
    #[serde(default = "d_wd")]
    pub weight_decay: f64,
    /// Linear warm-up steps from 0 to `lr`.
    #[serde(default = "d_warmup")]
    pub warmup_steps: u64,
    #[serde(default = "d_decay")]
    pub decay: Decay,
    /// Steps between checkpoints.
    #[serde(default = "d_ckpt")]
    pub checkpoint_every: u64,
    /// Steps between validations (0: only at the end).
    #[serde(default = "d_val_every")]
    pub val_every: u64,
    /// Steps between curve rows.
    #[serde(default = "d_log_every")]
    pub log_every: u64,
    /// Global gradient-norm clip; 0 turns clipping off.
    #[serde(default)]
    pub grad_clip_norm: f64,
}

impl OptimConfig {
    /// Learning rate at a step: linear warm-up, then the configured decay to 0 at `steps`.
    pub fn lr_at(&self, step: u64) -> f64 {
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).min(1.0);
        match self.decay {
            Decay::Poly => self.lr * (1.0 - t).powf(0.9),
            Decay::Cosine => self.lr * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()),
        }
    }

    /// AdamW with the configured weight decay and gradient clipping.
    pub fn adamw(&self) -> AdamWConfig {
        let adamw = AdamWConfig::new().with_weight_decay(self.weight_decay as f32);
        if self.grad_clip_norm > 0.0 {
            adamw.with_grad_clipping(Some(GradientClippingConfig::Norm(
                self.grad_clip_norm as f32,
            )))
        } else {
            adamw
        }
    }
}

fn d_wd() -> f64 {
    1e-4
}
fn d_warmup() -> u64 {
    200
}
fn d_decay() -> Decay {
    Decay::Poly
}
fn d_ckpt() -> u64 {
    200
}
fn d_val_every() -> u64 {
    1000
}
fn d_log_every() -> u64 {
    10
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResolutionStage {
    /// First step of this stage.
    pub from_step: u64,
    /// The network input of the stage's steps.
    pub height: usize,
    pub width: usize,
    /// Crops (Panoptic-DeepLab's training crops): each frame is resized to this `[height,
    /// width]` (times a factor drawn from `scale`) and a random `height` x `width` window of
    /// it is the input, so a cheap small input keeps the pixel scale of a large one. Omitted:
    /// the whole frame is resized to the input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop_from: Option<[usize; 2]>,
    /// Random scale factors `[low, high]` applied to `crop_from` (uniform; Panoptic-DeepLab
    /// draws from [0.5, 2.0]); only with `crop_from`; omitted: `[1, 1]`. `low` times
    /// `crop_from` must still hold the input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<[f32; 2]>,
}

impl ResolutionStage {
    /// How the stage's frames become inputs.
    pub fn framing(&self) -> Framing {
        match self.crop_from {
            None => Framing::Resize,
            Some([frame_height, frame_width]) => Framing::Crop {
                frame_height,
                frame_width,
                scale: self.scale.unwrap_or([1.0, 1.0]),
            },
        }
    }

    /// The size a whole frame has at this stage's pixel scale (the crops' frame, or the input):
    /// what validation runs at.
    pub fn frame_size(&self) -> (usize, usize) {
        self.crop_from
            .map_or((self.height, self.width), |[h, w]| (h, w))
    }

    fn validate(&self) -> Result<(), String> {
        let at = format!("resolution (from_step {})", self.from_step);
        if self.height < 32 || self.width < 32 {
            return Err(format!("{at}: height and width must be at least 32"));
        }
        match (self.crop_from, self.scale) {
            (None, Some(_)) => Err(format!("{at}: scale needs crop_from")),
            (None, None) => Ok(()),
            (Some([fh, fw]), scale) => {
                let [low, high] = scale.unwrap_or([1.0, 1.0]);
                if !(low.is_finite() && high.is_finite() && low > 0.0 && low <= high) {
                    return Err(format!(
                        "{at}: scale must be [low, high] with 0 < low <= high, got [{low}, {high}]"
                    ));
                }
                if (fh as f32 * low).round() < self.height as f32
                    || (fw as f32 * low).round() < self.width as f32
                {
                    return Err(format!(
                        "{at}: crop_from [{fh}, {fw}] at scale {low} is smaller than the \
                         {}x{} input",
                        self.height, self.width
                    ));
                }
                Ok(())
            }
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{path}: {message}")]
    Config { path: String, message: String },
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Model(#[from] ModelFileError),
    #[error(transparent)]
    Import(#[from] crate::weights::ImportError),
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("step {step}: loss is not finite ({what}); lower optim.lr or check the data")]
    Diverged { step: u64, what: String },
    #[error(transparent)]
    Output(#[from] wayguard_core::output::OutputError),
    #[error(transparent)]
    Run(#[from] wayguard_core::run::RunError),
    #[error(transparent)]
    Resume(#[from] wayguard_nn::ResumeError),
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

impl TrainConfig {
    /// Parses and validates a config file; errors name the file and the field.
    pub fn from_toml(path: &Path, text: &str) -> Result<Self, TrainError> {
        let p = path.display().to_string();
        let cfg: Self =
            wayguard_core::config::deserialize(text).map_err(|message| TrainError::Config {
                path: p.clone(),
                message,
            })?;
        cfg.validate()
            .map_err(|message| TrainError::Config { path: p, message })?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        self.model.validate()?;
        if self.init.is_some() && self.backbone_weights.is_some() {
            return Err(
                "init and backbone_weights: name at most one (init holds the backbone too)".into(),
            );
        }
        let o = &self.optim;
        if o.steps == 0 || o.batch_size == 0 {
            return Err("optim.steps and optim.batch_size must be positive".into());
        }
        if !(o.lr.is_finite() && o.lr > 0.0) {
            return Err(format!("optim.lr must be positive, got {}", o.lr));
        }
        if o.checkpoint_every == 0 || o.log_every == 0 {
            return Err("optim.checkpoint_every and optim.log_every must be positive".into());
        }
        match self.resolution.first() {
            Some(s) if s.from_step == 0 => {}
            _ => return Err("resolution: the first stage must have from_step = 0".into()),
        }
        if self
            .resolution
            .windows(2)
            .any(|w| w[1].from_step <= w[0].from_step)
        {
            return Err("resolution: stages must be in increasing from_step order".into());
        }
        for stage in &self.resolution {
            stage.validate()?;
        }
        if self.data.train.is_empty() {
            return Err("data.train: name at least one folder".into());
        }
        if !(0.0..1.0).contains(&self.data.jitter) {
            return Err("data.jitter must be in [0, 1)".into());
        }
        Ok(())
    }

    /// The resolution stage a step is in.
    pub fn stage_at(&self, step: u64) -> &ResolutionStage {
        self.resolution
            .iter()
            .rev()
            .find(|s| s.from_step <= step)
            .expect("validated: the first stage starts at 0")
    }

    /// Learning rate at a step (see [`OptimConfig::lr_at`]).
    pub fn lr_at(&self, step: u64) -> f64 {
        self.optim.lr_at(step)
    }
}

/// The sample indices of step `step`: epoch-wise permutations drawn from (seed, epoch), so the
/// order depends only on the seed and the step.
pub fn step_indices(seed: u64, step: u64, batch: usize, n: usize) -> Vec<usize> {
    let mut out = Vec::with_capacity(batch);
    let mut cached: Option<(u64, Vec<usize>)> = None;
    for k in 0..batch as u64 {
        let g = step * batch as u64 + k;
        let (epoch, pos) = (g / n as u64, (g % n as u64) as usize);
        if cached.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let mut perm: Vec<usize> = (0..n).collect();
            perm.shuffle(&mut ChaCha8Rng::seed_from_u64(
                seed ^ epoch.wrapping_mul(0xA076_1D64_78BD_642F),
            ));
            cached = Some((epoch, perm));
        }
        out.push(cached.as_ref().expect("just set").1[pos]);
    }
    out
}

/// What the trainer reports after each step, for a progress bar.
#[derive(Clone, Debug)]
pub struct StepReport {
    pub step: u64,
    pub total_steps: u64,
    pub lr: f64,
    pub losses: BTreeMap<&'static str, f64>,
    pub steps_per_s: f64,
    pub skipped_total: u64,
}

/// A batch as tensors on `device`: the image and the loss targets.
pub fn batch_tensors(b: &Batch, device: &Device) -> (Tensor<4>, TargetTensors) {
    let (n, h, w) = (b.size, b.height, b.width);
    let image = Tensor::<4>::from_data(TensorData::new(b.images.clone(), [n, 3, h, w]), device);
    let t = TargetTensors {
        semantic: Tensor::<3, Int>::from_data(
            TensorData::new(b.semantic.clone(), [n, h, w]),
            device,
        ),
        center: Tensor::<4>::from_data(TensorData::new(b.center.clone(), [n, 1, h, w]), device),
        offsets: Tensor::<4>::from_data(TensorData::new(b.offsets.clone(), [n, 2, h, w]), device),
        thing_mask: Tensor::<4>::from_data(
            TensorData::new(b.thing_mask.clone(), [n, 1, h, w]),
            device,
        ),
    };
    (image, t)
}

/// A validation pass supplied by the caller (the CLI scores with `wayguard-eval`): it gets the
/// network in inference mode and returns named metrics; `key_metric` names the one that selects
/// the best checkpoint (higher is better).
pub trait Validator {
    fn validate(
        &mut self,
        net: &PanopticNet,
        step: u64,
    ) -> Result<BTreeMap<String, f64>, TrainError>;
    fn key_metric(&self) -> &str;
}

/// One training run to start or resume.
pub struct TrainJob<'a> {
    pub config: &'a TrainConfig,
    /// The config file's text, copied into the run directory as it was.
    pub config_text: &'a str,
    pub run: &'a RunDir,
    /// Start or resume, as [`RunDir::prepare`] decided.
    pub start: RunStart,
    /// Recorded in `run.json`.
    pub git_commit: &'a str,
}

/// Trains (or resumes) a run; `on_step` sees every step.
pub fn train(
    job: &TrainJob<'_>,
    device: &Device,
    validator: &mut dyn Validator,
    on_step: &mut dyn FnMut(&StepReport),
) -> Result<PanopticNet, TrainError> {
    let TrainJob {
        config,
        config_text,
        run,
        start,
        git_commit,
    } = *job;
    let resume = start == RunStart::Resume;
    let data = &config.data;
    let skip = match data.layout {
        Layout::Cityscapes => crate::vistas::SkipList::default(),
        Layout::Vistas => {
            crate::vistas::SkipList::load(data.vistas_skip.as_deref().map(expand_home).as_deref())
                .map_err(DataError::from)?
        }
    };
    let mut list = FrameList::default();
    for p in &data.train {
        let root = expand_home(p);
        list.append(match data.layout {
            Layout::Cityscapes => FrameList::cityscapes(&root, &data.train_split)?,
            Layout::Vistas => {
                let (l, skipped) = FrameList::vistas(&root, &data.train_split, &skip)?;
                tracing::info!(
                    "{}: {} Vistas frames, {skipped} left out by the skip list",
                    root.display(),
                    l.len()
                );
                l
            }
        });
    }

    let train_device = device.clone().autodiff();
    let mut net = seeded_init(&train_device, config.seed, || {
        config.model.init(&train_device)
    });
    if let Some(w) = &config.backbone_weights
        && !resume
    {
        let report = crate::weights::import_torchvision(
            &mut net.backbone,
            &expand_home(w),
            "features.",
            &train_device,
        )?;
        tracing::info!(
            "backbone: {} tensors from {} ({} unused)",
            report.loaded,
            w.display(),
            report.unused.len()
        );
    }
    if let Some(init) = &config.init
        && !resume
    {
        let init = expand_home(init);
        let stored = checkpoint::read_config(&init)?;
        if stored != config.model {
            return Err(TrainError::Config {
                path: init.display().to_string(),
                message: format!(
                    "init: its architecture {stored:?} differs from the config's [model] {:?}",
                    config.model
                ),
            });
        }
        checkpoint::load_into(&mut net, &init)?;
        tracing::info!("init: every weight from {}", init.display());
    }
    let mut optim = config.optim.adamw().init();
    let mut state = CheckpointState {
        step: 0,
        wall_s: 0.0,
        skipped_total: 0,
        best_metric: None,
    };
    let state_path = run.checkpoint_state();
    if resume {
        let text = std::fs::read_to_string(&state_path).map_err(io_err(&state_path))?;
        state = serde_json::from_str(&text).map_err(|e| TrainError::Config {
            path: state_path.display().to_string(),
            message: e.to_string(),
        })?;
        if run.resume_weights().exists() {
            load_resume_weights(&mut net, &run.resume_weights())?;
        } else {
            checkpoint::load_into(&mut net, &run.checkpoint_model())?;
            tracing::warn!(
                "{} has no model.bpk (a checkpoint from before it was written): the weights \
                 resume, AdamW's moments restart",
                run.root.display()
            );
        }
        let optim_path = run.checkpoint_optim();
        optim = optim.load(&optim_path).map_err(|e| TrainError::Io {
            path: optim_path.display().to_string(),
            message: e.to_string(),
        })?;
        run.trim_logs_after(state.step)?;
        tracing::info!("resumed {} at step {}", run.root.display(), state.step);
    } else {
        run.start(
            config_text,
            config.seed,
            git_commit,
            "step,lr,height,width,loss_total,loss_semantic,loss_aux,loss_center,loss_offset,steps_per_s,skipped_total\n",
        )?;
    }

    let plans: Vec<BatchPlan> = (state.step..config.optim.steps)
        .map(|step| {
            let stage = config.stage_at(step);
            BatchPlan {
                step,
                indices: step_indices(config.seed, step, config.optim.batch_size, list.len()),
                width: stage.width,
                height: stage.height,
                framing: stage.framing(),
                seed: config.seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            }
        })
        .collect();
    let augment = Augment {
        flip: config.data.flip,
        jitter: config.data.jitter,
    };
    let mut prefetcher = Prefetcher::start(list, plans, augment, config.data.prefetch);
    let mut curves = std::fs::OpenOptions::new()
        .append(true)
        .open(run.curves())
        .map_err(io_err(&run.curves()))?;
    let started = Instant::now();
    let wall_before = state.wall_s;
    let mut window = (Instant::now(), 0u64);
    let mut steps_per_s = 0.0;

    while let Some((step, batch)) = prefetcher.next_batch() {
        let batch = batch?;
        state.skipped_total += batch.skipped.len() as u64;
        let (image, targets) = batch_tensors(&batch, &train_device);
        let lr = config.lr_at(step);
        let (stepped, losses) =
            optimisation_step(net, &mut optim, image, &targets, &config.loss, lr);
        net = stepped;
        if let Some((what, _)) = losses.iter().find(|(_, v)| !v.is_finite()) {
            return Err(TrainError::Diverged {
                step,
                what: (*what).to_owned(),
            });
        }
        state.step = step + 1;

        window.1 += 1;
        let elapsed = window.0.elapsed().as_secs_f64();
        if elapsed >= 5.0 {
            steps_per_s = window.1 as f64 / elapsed;
            window = (Instant::now(), 0);
        }
        if state.step.is_multiple_of(config.optim.log_every) {
            writeln!(
                curves,
                "{},{:.6e},{},{},{:.5},{:.5},{:.5},{:.6},{:.5},{:.3},{}",
                state.step,
                lr,
                batch.height,
                batch.width,
                losses["total"],
                losses["semantic"],
                losses["aux"],
                losses["center"],
                losses["offset"],
                steps_per_s,
                state.skipped_total
            )
            .map_err(io_err(&run.curves()))?;
        }
        on_step(&StepReport {
            step: state.step,
            total_steps: config.optim.steps,
            lr,
            losses,
            steps_per_s,
            skipped_total: state.skipped_total,
        });

        let last = state.step == config.optim.steps;
        let validate_now = last
            || (config.optim.val_every > 0 && state.step.is_multiple_of(config.optim.val_every));
        if validate_now {
            let metrics = validator.validate(&net.valid(), state.step)?;
            let key = metrics.get(validator.key_metric()).copied();
            let mut line = serde_json::Map::new();
            line.insert("step".into(), state.step.into());
            for (k, v) in &metrics {
                line.insert(k.clone(), (*v).into());
            }
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(run.validation())
                .map_err(io_err(&run.validation()))?;
            writeln!(f, "{}", serde_json::Value::Object(line))
                .map_err(io_err(&run.validation()))?;
            if let Some(k) = key
                && state.best_metric.is_none_or(|b| k > b)
            {
                state.best_metric = Some(k);
                checkpoint::save(&net.valid(), &config.model, &run.best_model(), false)?;
            }
        }
        if last || state.step.is_multiple_of(config.optim.checkpoint_every) {
            state.wall_s = wall_before + started.elapsed().as_secs_f64();
            save_checkpoint(run, &net, &optim, &config.model, &state)?;
        }
    }
    Ok(net.valid())
}

/// One optimisation step of the training loop, as `bench train-step` times it too: forward
/// (with the auxiliary head), the panoptic loss, backward, AdamW at `lr`. Returns the stepped
/// network and the loss terms before the step (total and unweighted terms, by name). A
/// non-finite term is the caller's to report; the step is taken regardless.
pub fn optimisation_step(
    net: PanopticNet,
    optim: &mut burn::optim::ModuleOptimizer,
    image: Tensor<4>,
    targets: &TargetTensors,
    loss: &LossConfig,
    lr: f64,
) -> (PanopticNet, BTreeMap<&'static str, f64>) {
    let out = net.forward(image, true);
    let terms = panoptic_loss(&out, targets, loss);
    let value = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
    let mut losses = BTreeMap::new();
    losses.insert("total", value(&terms.total));
    losses.insert("semantic", value(&terms.semantic));
    losses.insert("aux", terms.aux.as_ref().map_or(0.0, value));
    losses.insert("center", value(&terms.center));
    losses.insert("offset", value(&terms.offset));
    let grads = GradientsParams::from_grads(terms.total.backward(), &net);
    (optim.step(lr, net, grads), losses)
}

fn save_checkpoint(
    run: &RunDir,
    net: &PanopticNet,
    optim: &burn::optim::ModuleOptimizer,
    model: &ModelConfig,
    state: &CheckpointState,
) -> Result<(), TrainError> {
    checkpoint::save(&net.valid(), model, &run.checkpoint_model(), false)?;
    Ok(save_resume_state(run, net, optim, state)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_stages_are_checked_and_validate_at_their_frame_size() {
        let stage = |crop_from, scale| ResolutionStage {
            from_step: 0,
            height: 130,
            width: 256,
            crop_from,
            scale,
        };
        let plain = stage(None, None);
        assert_eq!(
            (plain.framing(), plain.frame_size()),
            (Framing::Resize, (130, 256))
        );
        let crops = stage(Some([260, 512]), Some([0.5, 1.5]));
        assert!(crops.validate().is_ok());
        assert_eq!(crops.frame_size(), (260, 512));
        assert_eq!(
            crops.framing(),
            Framing::Crop {
                frame_height: 260,
                frame_width: 512,
                scale: [0.5, 1.5]
            }
        );
        let err = |s: ResolutionStage| s.validate().unwrap_err();
        assert!(err(stage(None, Some([1.0, 1.0]))).contains("scale needs crop_from"));
        assert!(err(stage(Some([260, 512]), Some([0.4, 1.0]))).contains("smaller than"));
        assert!(err(stage(Some([260, 512]), Some([1.5, 1.0]))).contains("low <= high"));
        assert!(err(stage(Some([100, 512]), None)).contains("smaller than"));
    }

    #[test]
    fn sample_order_depends_only_on_seed_and_step_and_covers_each_epoch() {
        let a: Vec<usize> = (0..5).flat_map(|s| step_indices(3, s, 4, 20)).collect();
        let b: Vec<usize> = (0..5).flat_map(|s| step_indices(3, s, 4, 20)).collect();
        assert_eq!(a, b);
        let mut epoch = a.clone();
        epoch.sort_unstable();
        assert_eq!(epoch, (0..20).collect::<Vec<_>>());
        assert_ne!(step_indices(4, 0, 4, 20), step_indices(3, 0, 4, 20));
    }
}
