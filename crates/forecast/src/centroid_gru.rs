//! The thesis' baseline GRU on centroids and velocities (table 5.8): each tracked blob becomes
//! a sequence of low-dimensional features, a GRU reads it and a linear head predicts the
//! blob's centroid displacement at every future step; the forecast shifts the blob's last
//! mask by the predicted displacements. It sees no pixels beyond the blob it moves, which is
//! the point of the comparison with the ConvGRU.
//!
//! Features per observed frame (zeros before the track appeared): present flag, centroid x and
//! y (divided by the image size, minus 0.5), velocity x and y (pixels per frame / 8), bounding
//! box width and height (divided by the image size), class (0 vehicle, 1 person). Targets are
//! displacements from the last observed centroid in pixels / 8, found by continuing the
//! tracker through the ground-truth future; steps where the track is lost are masked out of
//! the Smooth-L1 loss.

use crate::checkpoint::{load_module_into, read_config_as, save_module};
use crate::data::{SeqData, Source};
use crate::tracking::{Track, Tracker, TrackerConfig, frame_components, stamp};
use crate::{
    DYNAMIC_CHANNELS, Forecast, ForecastError, ForecastSpec, Forecaster, MaskFrame, io_err,
    no_frames_yet,
};
use burn::module::Module;
use burn::nn::gru::{Gru, GruConfig};
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

pub const CONFIG_KEY: &str = "wayguard.centroid_gru_config";
pub const FEATURES: usize = 8;
/// Pixels per unit of the velocity features and displacement targets.
const PX_SCALE: f64 = 8.0;

/// `[centroid_gru]` of the training config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CentroidGruConfig {
    #[serde(default = "d_hidden")]
    pub hidden: usize,
    #[serde(default = "d_steps")]
    pub steps: u64,
    #[serde(default = "d_batch")]
    pub batch_size: usize,
    #[serde(default = "d_lr")]
    pub lr: f64,
    #[serde(default)]
    pub tracker: TrackerConfig,
}

fn d_hidden() -> usize {
    64
}
fn d_steps() -> u64 {
    3000
}
fn d_batch() -> usize {
    256
}
fn d_lr() -> f64 {
    1e-3
}

impl Default for CentroidGruConfig {
    fn default() -> Self {
        Self {
            hidden: d_hidden(),
            steps: d_steps(),
            batch_size: d_batch(),
            lr: d_lr(),
            tracker: TrackerConfig::default(),
        }
    }
}

impl CentroidGruConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.hidden == 0 || self.steps == 0 || self.batch_size == 0 {
            return Err("centroid_gru.hidden, steps and batch_size must be positive".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(format!("centroid_gru.lr must be positive, got {}", self.lr));
        }
        Ok(())
    }
}

/// What a centroid-GRU model file carries in its header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CentroidGruFile {
    pub spec: ForecastSpec,
    pub hidden: usize,
    pub tracker: TrackerConfig,
}

#[derive(Module, Debug)]
pub struct CentroidGruNet {
    pub gru: Gru,
    pub head: Linear,
}

impl CentroidGruNet {
    pub fn new(hidden: usize, future: usize, device: &Device) -> Self {
        Self {
            gru: GruConfig::new(FEATURES, hidden, true).init(device),
            head: LinearConfig::new(hidden, 2 * future).init(device),
        }
    }

    /// Features [N, T, F] to displacements [N, 2 K] (x, y per step, in pixels / 8).
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let [n, t, _] = x.dims();
        let h = self.gru.forward(x, None);
        let [_, _, hid] = h.dims();
        self.head.forward(h.narrow(1, t - 1, 1).reshape([n, hid]))
    }
}

/// A track's features over the last `past` frames, [past, F].
pub fn track_features(track: &Track, past: usize, width: usize, height: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; past * FEATURES];
    let n = track.centroids.len().min(past);
    let first = track.centroids.len() - n;
    for i in 0..n {
        let j = first + i;
        let (cx, cy) = track.centroids[j];
        let (vx, vy) = if j > 0 {
            let (px, py) = track.centroids[j - 1];
            (cx - px, cy - py)
        } else {
            (0.0, 0.0)
        };
        let (bw, bh) = track.sizes[j];
        let row = past - n + i;
        out[row * FEATURES..(row + 1) * FEATURES].copy_from_slice(&[
            1.0,
            (cx / width as f64 - 0.5) as f32,
            (cy / height as f64 - 0.5) as f32,
            (vx / PX_SCALE) as f32,
            (vy / PX_SCALE) as f32,
            (bw / width as f64) as f32,
            (bh / height as f64) as f32,
            track.last.channel as f32,
        ]);
    }
    out
}

/// Training examples of one sequence: for every blob tracked at the last observed frame, its
/// features, its future displacements [2 K] and which steps are known [K].
pub struct Examples {
    pub features: Vec<f32>,
    pub targets: Vec<f32>,
    pub valid: Vec<f32>,
    pub count: usize,
}

pub fn examples(
    seq: &SeqData,
    past: usize,
    future: usize,
    tracker: &TrackerConfig,
) -> Result<Examples, ForecastError> {
    let mut tr = Tracker::new(tracker.clone(), seq.width, seq.height);
    for f in seq.history(past, false)? {
        tr.update(frame_components(&f, tracker.min_area));
    }
    let tracks: Vec<Track> = tr.tracks().to_vec();
    let mut ex = Examples {
        features: Vec::new(),
        targets: vec![0.0; tracks.len() * 2 * future],
        valid: vec![0.0; tracks.len() * future],
        count: tracks.len(),
    };
    for t in &tracks {
        ex.features
            .extend(track_features(t, past, seq.width, seq.height));
    }
    for k in 0..future {
        let bits = seq.future(k);
        let f = MaskFrame::from_bits(seq.width, seq.height, bits)?;
        tr.update(frame_components(&f, tracker.min_area));
        for (i, t) in tracks.iter().enumerate() {
            if let Some(now) = tr.tracks().iter().find(|n| n.id == t.id) {
                let (a, b) = (t.last.centroid, now.last.centroid);
                ex.targets[i * 2 * future + 2 * k] = ((b.0 - a.0) / PX_SCALE) as f32;
                ex.targets[i * 2 * future + 2 * k + 1] = ((b.1 - a.1) / PX_SCALE) as f32;
                ex.valid[i * future + k] = 1.0;
            }
        }
    }
    Ok(ex)
}

fn collect(
    source: &Source,
    spec: &ForecastSpec,
    tracker: &TrackerConfig,
) -> Result<Examples, ForecastError> {
    let mut all = Examples {
        features: Vec::new(),
        targets: Vec::new(),
        valid: Vec::new(),
        count: 0,
    };
    for i in 0..source.len() {
        let e = examples(&source.get(i)?, spec.past, spec.future, tracker)?;
        all.features.extend(e.features);
        all.targets.extend(e.targets);
        all.valid.extend(e.valid);
        all.count += e.count;
    }
    if all.count == 0 {
        return Err(ForecastError::Input(
            "no tracked blobs in the training sequences: nothing to train the centroid GRU on"
                .into(),
        ));
    }
    Ok(all)
}

/// Masked Smooth-L1 (beta 1) of [N, 2K] displacements; `valid` is [N, K].
fn masked_loss(pred: Tensor<2>, target: Tensor<2>, valid: Tensor<2>) -> Tensor<1> {
    let [n, k2] = pred.dims();
    let mask = valid
        .unsqueeze_dim::<3>(2)
        .repeat_dim(2, 2)
        .reshape([n, k2]);
    let d = (pred - target).abs();
    let c = d.clone().clamp_max(1.0);
    let per = c.clone() * (d - c * 0.5);
    (per * mask.clone()).sum() / mask.sum().clamp_min(1.0)
}

fn batch_of(
    ex: &Examples,
    idx: &[usize],
    past: usize,
    future: usize,
    device: &Device,
) -> (Tensor<3>, Tensor<2>, Tensor<2>) {
    let f = past * FEATURES;
    let mut x = Vec::with_capacity(idx.len() * f);
    let mut y = Vec::with_capacity(idx.len() * 2 * future);
    let mut v = Vec::with_capacity(idx.len() * future);
    for &i in idx {
        x.extend_from_slice(&ex.features[i * f..(i + 1) * f]);
        y.extend_from_slice(&ex.targets[i * 2 * future..(i + 1) * 2 * future]);
        v.extend_from_slice(&ex.valid[i * future..(i + 1) * future]);
    }
    let b = idx.len();
    (
        Tensor::from_data(TensorData::new(x, [b, past, FEATURES]), device),
        Tensor::from_data(TensorData::new(y, [b, 2 * future]), device),
        Tensor::from_data(TensorData::new(v, [b, future]), device),
    )
}

/// Trains the baseline on the tracks of `train`, reports the loss on `val`, writes
/// `curves.csv` and `centroid_gru.safetensors` into `out_dir`; returns the validation loss.
pub fn train(
    cfg: &CentroidGruConfig,
    spec: &ForecastSpec,
    seed: u64,
    train: &Source,
    val: &Source,
    out_dir: &Path,
    on_step: &mut dyn FnMut(u64, f64),
) -> Result<f64, ForecastError> {
    std::fs::create_dir_all(out_dir).map_err(io_err(out_dir))?;
    let ex = collect(train, spec, &cfg.tracker)?;
    let vex = collect(val, spec, &cfg.tracker)?;
    tracing::info!(
        "centroid GRU: {} training tracks, {} validation tracks",
        ex.count,
        vex.count
    );
    let device = Device::flex().autodiff();
    let mut net = wayguard_nn::seeded_init(&device, seed, || {
        CentroidGruNet::new(cfg.hidden, spec.future, &device)
    });
    let mut optim = AdamWConfig::new().init();
    let curves = out_dir.join("curves.csv");
    let mut csv = std::fs::File::create(&curves).map_err(io_err(&curves))?;
    writeln!(csv, "step,loss").map_err(io_err(&curves))?;
    for step in 0..cfg.steps {
        let idx = wayguard_vision::train::step_indices(seed, step, cfg.batch_size, ex.count);
        let (x, y, v) = batch_of(&ex, &idx, spec.past, spec.future, &device);
        let loss = masked_loss(net.forward(x), y, v);
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            return Err(ForecastError::Diverged {
                step,
                what: "centroid GRU loss".into(),
            });
        }
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        // Cosine decay to zero over the run.
        let lr =
            cfg.lr * 0.5 * (1.0 + (std::f64::consts::PI * step as f64 / cfg.steps as f64).cos());
        net = optim.step(lr, net, grads);
        if (step + 1) % 50 == 0 {
            writeln!(csv, "{},{value:.6}", step + 1).map_err(io_err(&curves))?;
        }
        on_step(step + 1, value);
    }
    let net = net.valid();
    let cpu = Device::flex();
    let mut val_loss = 0.0;
    let mut seen = 0usize;
    for chunk in (0..vex.count).collect::<Vec<_>>().chunks(1024) {
        let (x, y, v) = batch_of(&vex, chunk, spec.past, spec.future, &cpu);
        val_loss +=
            masked_loss(net.forward(x), y, v).into_scalar::<f32>() as f64 * chunk.len() as f64;
        seen += chunk.len();
    }
    let file = CentroidGruFile {
        spec: spec.clone(),
        hidden: cfg.hidden,
        tracker: cfg.tracker.clone(),
    };
    save_module(
        &net,
        &file,
        CONFIG_KEY,
        &out_dir.join("centroid_gru.safetensors"),
        false,
    )?;
    Ok(val_loss / seen.max(1) as f64)
}

/// The baseline as a forecaster.
pub struct CentroidGru {
    net: CentroidGruNet,
    file: CentroidGruFile,
    tracker: Tracker,
    device: Device,
    seen: usize,
}

impl CentroidGru {
    pub fn new(net: CentroidGruNet, file: CentroidGruFile, device: Device) -> Self {
        let tracker = Tracker::new(file.tracker.clone(), file.spec.width, file.spec.height);
        Self {
            net,
            file,
            tracker,
            device,
            seen: 0,
        }
    }

    pub fn load(path: &Path, device: &Device) -> Result<Self, ForecastError> {
        let file: CentroidGruFile = read_config_as(path, CONFIG_KEY)?;
        let mut net = CentroidGruNet::new(file.hidden, file.spec.future, device);
        load_module_into(&mut net, path)?;
        Ok(Self::new(net, file, device.clone()))
    }

    pub fn save(&self, path: &Path, half: bool) -> Result<(), ForecastError> {
        save_module(&self.net, &self.file, CONFIG_KEY, path, half)
    }
}

impl Forecaster for CentroidGru {
    fn name(&self) -> &'static str {
        "centroid_gru"
    }
    fn spec(&self) -> &ForecastSpec {
        &self.file.spec
    }
    fn reset(&mut self) {
        self.tracker.reset();
        self.seen = 0;
    }
    fn observe(&mut self, frame: &MaskFrame) -> Result<(), ForecastError> {
        self.file.spec.check_frame(frame)?;
        self.tracker
            .update(frame_components(frame, self.tracker.config.min_area));
        self.seen += 1;
        Ok(())
    }
    fn predict(&mut self) -> Result<Forecast, ForecastError> {
        if self.seen == 0 {
            return Err(no_frames_yet());
        }
        let s = &self.file.spec;
        let (w, h, k) = (s.width, s.height, s.future);
        let per = DYNAMIC_CHANNELS * w * h;
        let mut masks = vec![0.0f32; k * per];
        let tracks = self.tracker.tracks();
        if !tracks.is_empty() {
            let feats: Vec<f32> = tracks
                .iter()
                .flat_map(|t| track_features(t, s.past, w, h))
                .collect();
            let x = Tensor::<3>::from_data(
                TensorData::new(feats, [tracks.len(), s.past, FEATURES]),
                &self.device,
            );
            let d: Vec<f32> = self
                .net
                .forward(x)
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("float data");
            for (i, t) in tracks.iter().enumerate() {
                for step in 0..k {
                    let dx = d[i * 2 * k + 2 * step] as f64 * PX_SCALE;
                    let dy = d[i * 2 * k + 2 * step + 1] as f64 * PX_SCALE;
                    stamp(
                        &mut masks[step * per..(step + 1) * per],
                        &t.last,
                        dx.round() as i64,
                        dy.round() as i64,
                        w,
                        h,
                    );
                }
            }
        }
        Forecast::certain(w, h, s.step_s, masks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{SeqSet, testkit::moving_squares};

    #[test]
    fn learns_constant_motion_of_squares_and_round_trips() {
        let _rng = crate::rng_test_lock();
        let root = std::env::temp_dir().join(format!("wayguard-fc-cgru-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        moving_squares(&root.join("train"), 24, 4, 3, 32, 16, 5);
        moving_squares(&root.join("val"), 6, 4, 3, 32, 16, 6);
        let train_src = Source::Files(SeqSet::open(&root.join("train")).unwrap());
        let val_src = Source::Files(SeqSet::open(&root.join("val")).unwrap());
        let spec = crate::baselines::tests::spec(32, 16, 4, 3);
        let cfg = CentroidGruConfig {
            hidden: 16,
            steps: 150,
            batch_size: 32,
            lr: 1e-2,
            ..Default::default()
        };
        let mut first = None;
        let mut last = 0.0;
        let val = train(
            &cfg,
            &spec,
            0,
            &train_src,
            &val_src,
            &root.join("run"),
            &mut |s, l| {
                if s == 1 {
                    first = Some(l);
                }
                last = l;
            },
        )
        .unwrap();
        assert!(last < 0.5 * first.unwrap(), "loss {first:?} -> {last}");
        assert!(val.is_finite());
        let d = Device::flex();
        let mut m = CentroidGru::load(&root.join("run/centroid_gru.safetensors"), &d).unwrap();
        let s = val_src.get(0).unwrap();
        let f = m.forecast(&s.history(4, false).unwrap()).unwrap();
        assert_eq!(f.steps(), 3);
        std::fs::remove_dir_all(&root).unwrap();
    }
}
