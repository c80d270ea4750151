//! The forecaster's training loop, with perception's conventions (`wayguard_vision::train`):
//! every hyper-parameter in [`TrainConfig`] (TOML, unknown keys rejected, errors naming the
//! file and field); a run directory with the config copy, `run.json` (seed, git commit),
//! `curves.csv` and atomic checkpoints (model + optimizer + `state.json`) to `--resume` from;
//! a [`Validator`] hook that selects `best.safetensors`; batches prepared on a worker thread;
//! sample order, flips, dropout masks and scheduled-sampling draws all pure functions of
//! (seed, step), so a resumed run sees what an uninterrupted one would.
//!
//! Each step encodes the 16 observed frames, rolls out 12 steps re-encoding its own
//! predictions, and back-propagates Dice + Focal + calibration through the whole rollout.
//! Scheduled sampling (Bengio et al. 2015): with probability `teacher_forcing` a sample's
//! rollout step re-encodes the ground truth instead of the prediction; the probability decays
//! linearly from `sampling.teacher_forcing_start` to 0 at `sampling.teacher_forcing_until`,
//! after which training runs exactly as inference does.

use crate::centroid_gru::CentroidGruConfig;
use crate::data::{BatchPlan, Prefetcher, SeqSet, Source, plan};
use crate::loss::{LossConfig, MaskGradient, MotionTerms, forecast_loss};
use crate::model::{DecoderDropout, ForecastNet, ModelConfig, Teacher, dropout_masks, turn_states};
use crate::{DYNAMIC_CHANNELS, ForecastError, io_err};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
pub use wayguard_core::run::{CheckpointState, RunDir, RunStart, expand_home};
pub use wayguard_nn::{load_resume_weights, save_resume_state, seeded_init};
pub use wayguard_vision::train::{Decay, OptimConfig};

/// `configs/forecast.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed for weight init, sample order, flips, dropout and scheduled sampling.
    pub seed: u64,
    #[serde(default)]
    pub model: ModelConfig,
    #[serde(default)]
    pub loss: LossConfig,
    pub data: DataConfig,
    pub optim: OptimConfig,
    #[serde(default)]
    pub sampling: SamplingConfig,
    /// The centroid-GRU baseline (`wayguard train forecast --centroid-gru`).
    #[serde(default)]
    pub centroid_gru: CentroidGruConfig,
}

/// Ground-truth masks from `wayguard dataset gen-seq`, or perception outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputSource {
    /// `wayguard-seq-1` folders.
    Sequences,
    /// Cityscapes-layout folders with one frame per decision, observed masks from
    /// `perception_model` (see `perception`).
    Perception,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    #[serde(default = "d_source")]
    pub source: InputSource,
    /// Training folder.
    pub train: PathBuf,
    /// Held-out folder for validation during training.
    pub val: PathBuf,
    /// Validation sequences used during training (the first n; `eval forecast` uses all).
    #[serde(default = "d_val_sequences")]
    pub val_sequences: usize,
    /// Random horizontal flip of a whole sequence with p = 0.5.
    #[serde(default = "d_true")]
    pub flip: bool,
    /// Batches prepared ahead of the step.
    #[serde(default = "d_prefetch")]
    pub prefetch: usize,
    /// Perception mode: the panoptic model file.
    #[serde(default)]
    pub perception_model: Option<PathBuf>,
    /// Perception mode: the network input size [height, width].
    #[serde(default = "d_perception_size")]
    pub perception_size: [usize; 2],
    /// Perception mode: split names inside the training and validation folders.
    #[serde(default = "d_train_split")]
    pub train_split: String,
    #[serde(default = "d_val_split")]
    pub val_split: String,
}

fn d_source() -> InputSource {
    InputSource::Sequences
}
fn d_val_sequences() -> usize {
    200
}
fn d_true() -> bool {
    true
}
fn d_prefetch() -> usize {
    2
}
fn d_perception_size() -> [usize; 2] {
    [260, 512]
}
fn d_train_split() -> String {
    "train".into()
}
fn d_val_split() -> String {
    "val".into()
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingConfig {
    /// Probability of re-encoding the ground truth at step 0 of training.
    #[serde(default = "d_tf_start")]
    pub teacher_forcing_start: f64,
    /// Step at which the probability reaches 0.
    #[serde(default = "d_tf_until")]
    pub teacher_forcing_until: u64,
}

fn d_tf_start() -> f64 {
    0.0
}
fn d_tf_until() -> u64 {
    1000
}

impl Default for SamplingConfig {
    fn default() -> Self {
        Self {
            teacher_forcing_start: d_tf_start(),
            teacher_forcing_until: d_tf_until(),
        }
    }
}

impl TrainConfig {
    /// Parses and validates a config file; errors name the file and the field.
    pub fn from_toml(path: &Path, text: &str) -> Result<Self, ForecastError> {
        let p = path.display().to_string();
        let cfg: Self =
            wayguard_core::config::deserialize(text).map_err(|message| ForecastError::Config {
                path: p.clone(),
                message,
            })?;
        cfg.validate()
            .map_err(|message| ForecastError::Config { path: p, message })?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        self.model.validate()?;
        self.loss.validate()?;
        self.centroid_gru.validate()?;
        let o = &self.optim;
        if o.steps == 0 || o.batch_size == 0 {
            return Err("optim.steps and optim.batch_size must be positive".into());
        }
        if !(o.lr.is_finite() && o.lr > 0.0) {
            return Err(format!("optim.lr must be positive, got {}", o.lr));
        }
        if !(o.grad_clip_norm.is_finite() && o.grad_clip_norm > 0.0) {
            return Err(format!(
                "optim.grad_clip_norm must be positive, got {}",
                o.grad_clip_norm
            ));
        }
        if o.checkpoint_every == 0 || o.log_every == 0 {
            return Err("optim.checkpoint_every and optim.log_every must be positive".into());
        }
        if !(0.0..=1.0).contains(&self.sampling.teacher_forcing_start) {
            return Err("sampling.teacher_forcing_start must be in [0, 1]".into());
        }
        if self.data.val_sequences == 0 {
            return Err("data.val_sequences must be positive".into());
        }
        if self.data.source == InputSource::Perception && self.data.perception_model.is_none() {
            return Err(
                "data.source = \"perception\" needs data.perception_model (a panoptic model file)"
                    .into(),
            );
        }
        Ok(())
    }

    /// Learning rate at a step (see [`OptimConfig::lr_at`]).
    pub fn lr_at(&self, step: u64) -> f64 {
        self.optim.lr_at(step)
    }

    /// Scheduled-sampling probability at a step.
    pub fn teacher_forcing_at(&self, step: u64) -> f64 {
        let s = &self.sampling;
        if s.teacher_forcing_until == 0 || step >= s.teacher_forcing_until {
            return 0.0;
        }
        s.teacher_forcing_start * (1.0 - step as f64 / s.teacher_forcing_until as f64)
    }

    /// The training and validation sources: the sequence folders, or (perception mode) the
    /// sequences built by running the perception model; `on_sequence` sees each built one.
    pub fn sources(
        &self,
        on_sequence: &mut dyn FnMut(),
    ) -> Result<(Source, Source), ForecastError> {
        let d = &self.data;
        match d.source {
            InputSource::Sequences => {
                let open = |p: &Path| -> Result<Source, ForecastError> {
                    let set = SeqSet::open(&expand_home(p))?;
                    set.check_against(&self.model)?;
                    Ok(Source::Files(set))
                };
                Ok((open(&d.train)?, open(&d.val)?))
            }
            InputSource::Perception => {
                let path = expand_home(d.perception_model.as_ref().expect("validated"));
                let device = Device::flex();
                let (net, _) = wayguard_vision::checkpoint::load(&path, &device).map_err(|e| {
                    ForecastError::Model {
                        path: path.display().to_string(),
                        message: e.to_string(),
                    }
                })?;
                let [ph, pw] = d.perception_size;
                let panoptic = wayguard_vision::infer::Panoptic::new(net, (ph, pw), device);
                let mut build = |root: &Path, split: &str, limit: Option<usize>| {
                    let root = expand_home(root);
                    let spec = crate::perception::PerceptionSpec {
                        root: &root,
                        split,
                        past: self.model.past,
                        future: self.model.future,
                        width: self.model.width,
                        height: self.model.height,
                        context: self.model.static_context,
                        limit,
                    };
                    crate::perception::build_sequences(&spec, &panoptic, on_sequence)
                        .map(|v| Source::Memory(std::sync::Arc::new(v)))
                };
                let train = build(&d.train, &d.train_split, None)?;
                let val = build(&d.val, &d.val_split, Some(d.val_sequences))?;
                Ok((train, val))
            }
        }
    }
}

/// A validation pass supplied by the caller (the CLI scores with `wayguard-eval`): it gets the
/// network in inference mode and returns named metrics; `key_metric` selects the best
/// checkpoint (higher is better).
pub trait Validator {
    fn validate(
        &mut self,
        net: &ForecastNet,
        config: &ModelConfig,
        step: u64,
    ) -> Result<BTreeMap<String, f64>, ForecastError>;
    fn key_metric(&self) -> &str;
}

/// What the trainer reports after each step, for a progress bar.
#[derive(Clone, Debug)]
pub struct StepReport {
    pub step: u64,
    pub total_steps: u64,
    pub lr: f64,
    pub teacher_forcing: f64,
    pub losses: BTreeMap<&'static str, f64>,
    pub steps_per_s: f64,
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
    /// Stop (with a checkpoint) after this many steps of this invocation, for runs sliced
    /// into sessions; `None`: run to `optim.steps`.
    pub max_steps: Option<u64>,
}

const CURVES_HEADER: &str = "step,lr,teacher_forcing,loss_total,loss_dice,loss_focal,loss_calibration,loss_motion,steps_per_s\n";

/// Trains (or resumes) a run on `train`; `on_step` sees every step.
pub fn train(
    job: &TrainJob<'_>,
    train: Source,
    device: &Device,
    validator: &mut dyn Validator,
    on_step: &mut dyn FnMut(&StepReport),
) -> Result<ForecastNet, ForecastError> {
    let TrainJob {
        config,
        config_text,
        run,
        start,
        git_commit,
        max_steps,
    } = *job;
    let m = &config.model;
    let train_device = device.clone().autodiff();
    let mut net = seeded_init(&train_device, config.seed, || m.init(&train_device));
    let mut optim = config.optim.adamw().init();
    let mut state = CheckpointState {
        step: 0,
        wall_s: 0.0,
        skipped_total: 0,
        best_metric: None,
    };
    let state_path = run.checkpoint_state();
    if start == RunStart::Resume {
        let text = std::fs::read_to_string(&state_path).map_err(io_err(&state_path))?;
        state = serde_json::from_str(&text).map_err(|e| ForecastError::Config {
            path: state_path.display().to_string(),
            message: e.to_string(),
        })?;
        load_resume_weights(&mut net, &run.resume_weights())?;
        let optim_path = run.checkpoint_optim();
        optim = optim.load(&optim_path).map_err(|e| ForecastError::Io {
            path: optim_path.display().to_string(),
            message: e.to_string(),
        })?;
        run.trim_logs_after(state.step)?;
        tracing::info!("resumed {} at step {}", run.root.display(), state.step);
    } else {
        run.start(config_text, config.seed, git_commit, CURVES_HEADER)?;
    }
    net.mask_decoder.mask_gradient = config.loss.mask_gradient;
    let end = max_steps.map_or(config.optim.steps, |n| {
        (state.step + n).min(config.optim.steps)
    });
    let plans: Vec<BatchPlan> = plan(
        config.seed,
        state.step,
        end,
        config.optim.batch_size,
        train.len(),
        config.data.flip,
    );
    let mut prefetcher = Prefetcher::start(train, plans, m.clone(), config.data.prefetch);
    let mut curves = std::fs::OpenOptions::new()
        .append(true)
        .open(run.curves())
        .map_err(io_err(&run.curves()))?;
    let started = Instant::now();
    let wall_before = state.wall_s;
    let mut window = (Instant::now(), 0u64);
    let mut steps_per_s = 0.0;
    let (w, h) = (m.width, m.height);
    let (gh, gw) = m.grid();
    let cin = m.in_channels();

    while let Some((step, batch)) = prefetcher.next_batch() {
        let batch = batch?;
        let b = batch.size;
        let history = Tensor::<5>::from_data(
            TensorData::new(batch.history, [b, m.past, cin, h, w]),
            &train_device,
        );
        let future = Tensor::<5>::from_data(
            TensorData::new(batch.future, [b, m.future, DYNAMIC_CHANNELS, h, w]),
            &train_device,
        );
        let last = history
            .clone()
            .narrow(1, m.past - 1, 1)
            .reshape([b, cin, h, w]);
        let dynamic = last.clone().narrow(1, 0, DYNAMIC_CHANNELS);
        let context = m
            .static_context
            .then(|| last.narrow(1, DYNAMIC_CHANNELS, cin - DYNAMIC_CHANNELS));
        let turns = m.turn_grids(&batch.turns, b, &train_device);
        let mut states = net.encode_all_but_last(history, turns.as_deref());
        if let Some(grids) = &turns {
            states = turn_states(states, &grids[m.past - 1]);
        }
        // Every random draw of this step from one stream seeded by (seed, step).
        let mut rng =
            ChaCha8Rng::seed_from_u64(config.seed ^ step.wrapping_mul(0x94D0_49BB_1331_11EB));
        let dropout = if m.dropout > 0.0 {
            DecoderDropout::Single(dropout_masks(
                &mut rng,
                m.future,
                [b, m.hidden, gh, gw],
                m.dropout,
                &train_device,
            ))
        } else {
            DecoderDropout::Off
        };
        let tf = config.teacher_forcing_at(step);
        let truth: Vec<Tensor<4>> = (0..m.future)
            .map(|k| {
                future
                    .clone()
                    .narrow(1, k, 1)
                    .reshape([b, DYNAMIC_CHANNELS, h, w])
            })
            .collect();
        let teacher = (tf > 0.0).then(|| Teacher {
            truth: truth.clone(),
            weight: (0..m.future)
                .map(|_| {
                    let v: Vec<f32> = (0..b)
                        .map(|_| f32::from(rng.random::<f64>() < tf))
                        .collect();
                    Tensor::from_data(TensorData::new(v, [b, 1, 1, 1]), &train_device)
                })
                .collect(),
        });
        let out = net.rollout(
            states,
            dynamic,
            context,
            m.future,
            &dropout,
            teacher.as_ref(),
        );
        let masks = Tensor::stack::<5>(out.masks, 1);
        let confidence = Tensor::stack::<5>(out.confidence, 1);
        if config.loss.mask_gradient != MaskGradient::FlowAndGates && batch.motion.is_none() {
            return Err(ForecastError::Input(format!(
                "loss.mask_gradient = {:?} trains the flow on motion targets alone, but the batch of step {step} has none: the training sequences need instance values (`wayguard dataset gen-seq --instances`)",
                config.loss.mask_gradient
            )));
        }
        // Without a motion weight the targets are not read: no tensors for them.
        let motion = batch
            .motion
            .filter(|_| config.loss.motion_weight > 0.0)
            .map(|(target, mut weight)| {
                crate::loss::drop_small_things(&mut weight, config.loss.motion_min_area);
                (target, weight)
            })
            .map(|(target, weight)| MotionTerms {
                flow: Tensor::stack::<5>(out.flows, 1),
                target: Tensor::from_data(
                    TensorData::new(target, [b, m.future, 2, h, w]),
                    &train_device,
                ),
                weight: Tensor::from_data(
                    TensorData::new(weight, [b, m.future, 1, h, w]),
                    &train_device,
                ),
            });
        let terms = forecast_loss(masks, confidence, future, motion, &config.loss);
        let mut losses = BTreeMap::new();
        let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
        losses.insert("total", scalar(&terms.total));
        losses.insert("dice", scalar(&terms.dice));
        losses.insert("focal", scalar(&terms.focal));
        losses.insert("calibration", scalar(&terms.calibration));
        losses.insert("motion", scalar(&terms.motion));
        if let Some((what, _)) = losses.iter().find(|(_, v)| !v.is_finite()) {
            return Err(ForecastError::Diverged {
                step,
                what: (*what).to_owned(),
            });
        }
        let grads = GradientsParams::from_grads(terms.total.backward(), &net);
        let lr = config.lr_at(step);
        net = optim.step(lr, net, grads);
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
                "{},{:.6e},{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{:.4}",
                state.step,
                lr,
                tf,
                losses["total"],
                losses["dice"],
                losses["focal"],
                losses["calibration"],
                losses["motion"],
                steps_per_s
            )
            .map_err(io_err(&run.curves()))?;
        }
        on_step(&StepReport {
            step: state.step,
            total_steps: config.optim.steps,
            lr,
            teacher_forcing: tf,
            losses,
            steps_per_s,
        });

        let last_step = state.step == config.optim.steps;
        let validate_now = last_step
            || (config.optim.val_every > 0 && state.step.is_multiple_of(config.optim.val_every));
        if validate_now {
            let metrics = validator.validate(&net.valid(), m, state.step)?;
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
                crate::checkpoint::save(&net.valid(), m, &run.best_model(), false)?;
            }
        }
        if last_step
            || state.step == end
            || state.step.is_multiple_of(config.optim.checkpoint_every)
        {
            state.wall_s = wall_before + started.elapsed().as_secs_f64();
            save_checkpoint(run, &net, &optim, m, &state)?;
        }
    }
    Ok(net.valid())
}

fn save_checkpoint(
    run: &RunDir,
    net: &ForecastNet,
    optim: &burn::optim::ModuleOptimizer,
    model: &ModelConfig,
    state: &CheckpointState,
) -> Result<(), ForecastError> {
    crate::checkpoint::save(&net.valid(), model, &run.checkpoint_model(), false)?;
    Ok(save_resume_state(run, net, optim, state)?)
}

/// The checkpoint's step of a run directory, if it has one.
pub fn checkpoint_step(run: &RunDir) -> Option<u64> {
    let text = std::fs::read_to_string(run.checkpoint_state()).ok()?;
    serde_json::from_str::<CheckpointState>(&text)
        .ok()
        .map(|s| s.step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baselines::CopyLast;
    use crate::data::testkit::moving_squares;
    use crate::{ConvGruForecaster, Forecaster};

    /// Mean IoU over the future steps of thresholded forecasts, for the test's own scoring.
    fn mean_iou(f: &mut dyn Forecaster, src: &Source) -> f64 {
        let spec = f.spec().clone();
        let (mut sum, mut n) = (0.0, 0usize);
        for i in 0..src.len() {
            let s = src.get(i).unwrap();
            let fc = f.forecast(&s.history(spec.past, false).unwrap()).unwrap();
            for k in 0..spec.future {
                let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
                for (p, &y) in fc.step_masks(k).iter().zip(s.future(k)) {
                    match (*p > 0.5, y == 1) {
                        (true, true) => tp += 1,
                        (true, false) => fp += 1,
                        (false, true) => fn_ += 1,
                        _ => {}
                    }
                }
                if tp + fp + fn_ > 0 {
                    sum += tp as f64 / (tp + fp + fn_) as f64;
                    n += 1;
                }
            }
        }
        sum / n.max(1) as f64
    }

    struct NoValidation;
    impl Validator for NoValidation {
        fn validate(
            &mut self,
            _: &ForecastNet,
            _: &ModelConfig,
            _: u64,
        ) -> Result<BTreeMap<String, f64>, ForecastError> {
            Ok(BTreeMap::new())
        }
        fn key_metric(&self) -> &str {
            "none"
        }
    }

    fn test_job<'a>(
        config: &'a TrainConfig,
        run: &'a RunDir,
        start: RunStart,
        max_steps: Option<u64>,
    ) -> TrainJob<'a> {
        TrainJob {
            config,
            config_text: "test",
            run,
            start,
            git_commit: "test",
            max_steps,
        }
    }

    fn tiny_config(root: &Path, steps: u64) -> TrainConfig {
        let text = format!(
            r#"seed = 0
[model]
height = 16
width = 32
past = 4
future = 3
stem_channels = [8, 16]
stem_patch = 2
hidden = 8
decoder_channels = 8
mc_samples = 1
[data]
train = "{0}/train"
val = "{0}/val"
[optim]
steps = {steps}
batch_size = 8
lr = 0.01
decay = "cosine"
grad_clip_norm = 1.0
warmup_steps = 5
checkpoint_every = 20
log_every = 5
val_every = 0
[sampling]
teacher_forcing_start = 0.0
"#,
            root.display()
        );
        TrainConfig::from_toml(Path::new("tiny.toml"), &text).unwrap()
    }

    #[test]
    fn a_tiny_run_on_moving_squares_learns_and_beats_copy_last() {
        let _rng = crate::rng_test_lock();
        let root = std::env::temp_dir().join(format!("wayguard-fc-train-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        moving_squares(&root.join("train"), 64, 4, 3, 32, 16, 11);
        moving_squares(&root.join("val"), 16, 4, 3, 32, 16, 12);
        // 800 steps of batch 8: about 20 s (measured: IoU 0.72 against copy-last's 0.35).
        let cfg = tiny_config(&root, 800);
        let (train_src, val_src) = cfg.sources(&mut || {}).unwrap();
        let run = RunDir {
            root: root.join("run"),
        };
        let job = test_job(&cfg, &run, RunStart::Fresh, None);
        let mut losses = Vec::new();
        let net = train(
            &job,
            train_src,
            &Device::flex(),
            &mut NoValidation,
            &mut |r| losses.push(r.losses["total"]),
        )
        .unwrap();
        let early: f64 = losses[..10].iter().sum::<f64>() / 10.0;
        let late: f64 = losses[losses.len() - 10..].iter().sum::<f64>() / 10.0;
        assert!(late < 0.7 * early, "loss {early} -> {late}");
        let mut convgru = ConvGruForecaster::new(net, cfg.model.clone(), Device::flex());
        let spec = convgru.spec().clone();
        let ours = mean_iou(&mut convgru, &val_src);
        let copy = mean_iou(&mut CopyLast::new(spec), &val_src);
        assert!(ours > copy + 0.1, "ConvGRU IoU {ours} vs copy-last {copy}");
        // The run directory has everything a resume needs.
        assert_eq!(checkpoint_step(&run), Some(800));
        for p in [
            run.checkpoint_model(),
            run.checkpoint_optim(),
            run.curves(),
            run.root.join("run.json"),
        ] {
            assert!(p.exists(), "{}", p.display());
        }
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_resumed_run_equals_an_uninterrupted_one() {
        let _rng = crate::rng_test_lock();
        let root = std::env::temp_dir().join(format!("wayguard-fc-resume-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        moving_squares(&root.join("train"), 16, 4, 3, 32, 16, 21);
        moving_squares(&root.join("val"), 4, 4, 3, 32, 16, 22);
        let cfg = tiny_config(&root, 8);
        let weights = |run: &RunDir, slices: &[Option<u64>]| {
            for (i, &max_steps) in slices.iter().enumerate() {
                let (src, _) = cfg.sources(&mut || {}).unwrap();
                let job = test_job(&cfg, run, run.prepare(i > 0, false).unwrap(), max_steps);
                train(&job, src, &Device::flex(), &mut NoValidation, &mut |_| {}).unwrap();
            }
            let (net, _) =
                crate::checkpoint::load(&run.checkpoint_model(), &Device::flex()).unwrap();
            net.cells[2]
                .w
                .weight
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        let a = weights(
            &RunDir {
                root: root.join("a"),
            },
            &[None],
        );
        let b = weights(
            &RunDir {
                root: root.join("b"),
            },
            &[Some(3), None],
        );
        assert_eq!(a, b);
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_flow_left_to_motion_targets_needs_instance_values() {
        let _rng = crate::rng_test_lock();
        let root = std::env::temp_dir().join(format!("wayguard-fc-noinst-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        moving_squares(&root.join("train"), 8, 4, 3, 32, 16, 31);
        moving_squares(&root.join("val"), 2, 4, 3, 32, 16, 32);
        let mut cfg = tiny_config(&root, 2);
        cfg.loss.motion_weight = 1.0;
        cfg.loss.mask_gradient = MaskGradient::Gates;
        let (src, _) = cfg.sources(&mut || {}).unwrap();
        let run = RunDir {
            root: root.join("run"),
        };
        let job = test_job(&cfg, &run, RunStart::Fresh, None);
        let e = train(&job, src, &Device::flex(), &mut NoValidation, &mut |_| {})
            .expect_err("moving squares have no instance values")
            .to_string();
        assert!(e.contains("--instances"), "{e}");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn config_errors_name_the_file_and_field() {
        let e = TrainConfig::from_toml(Path::new("f.toml"), "seed = 0\n[data]\ntrain = \"a\"\nval = \"b\"\nbogus = 1\n[optim]\nsteps = 1\nbatch_size = 1\nlr = 0.1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f.toml") && e.contains("bogus"), "{e}");
        let e = TrainConfig::from_toml(Path::new("g.toml"), "seed = 0\n[model]\nhidden = 0\n[data]\ntrain = \"a\"\nval = \"b\"\n[optim]\nsteps = 1\nbatch_size = 1\nlr = 0.1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("g.toml") && e.contains("model.hidden"), "{e}");
    }
}
