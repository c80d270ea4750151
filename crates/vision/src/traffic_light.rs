//! Traffic-light states (design.md section 2): for each traffic-light segment, stop / wait / go
//! for the pedestrian head and for the vehicle head, or unknown. A small crop classifier runs
//! on the segment's box (RGB plus the segment mask, resized to 16x8), trained from the
//! simulator's sidecar states. Below its confidence threshold the answer is `Unknown`, and "go"
//! needs a stricter threshold than the other states: a wrong "go" can send a person into
//! traffic, a wrong "stop" only delays them (the asymmetry OKO's "say nothing rather than
//! guess" also follows).

use crate::model::layers::{ConvBnAct, ConvSpec};
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use wayguard_core::labels::id as label_id;
use wayguard_datagen::dataset::{self, FrameName, Sidecar};
use wayguard_render::SignalShown;

pub const CROP_H: usize = 16;
pub const CROP_W: usize = 8;
/// Traffic-light segments smaller than this many pixels are not classified (too little to see).
pub const MIN_PIXELS: usize = 3;

/// A classified state, or unknown.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LightState {
    Stop,
    Wait,
    Go,
    Unknown,
}

const STATES: [LightState; 3] = [LightState::Stop, LightState::Wait, LightState::Go];

fn class_of(s: SignalShown) -> usize {
    match s {
        SignalShown::Stop => 0,
        SignalShown::Wait => 1,
        SignalShown::Go => 2,
    }
}

/// Confidence thresholds: the top softmax probability must reach `threshold` (and `go_threshold`
/// for "go"), else the answer is unknown.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Thresholds {
    pub threshold: f32,
    pub go_threshold: f32,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            threshold: 0.6,
            go_threshold: 0.9,
        }
    }
}

impl Thresholds {
    pub fn decide(&self, probs: &[f32]) -> LightState {
        let (k, &p) = probs
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .expect("three classes");
        let needed = if k == 2 {
            self.go_threshold
        } else {
            self.threshold
        };
        if p >= needed {
            STATES[k]
        } else {
            LightState::Unknown
        }
    }
}

/// Crop classifier: three conv + BN + ReLU layers, global pool, one linear head per signal.
#[derive(Module, Debug)]
pub struct SignalNet {
    pub convs: Vec<ConvBnAct>,
    pub pedestrian: Linear,
    pub vehicle: Linear,
}

impl SignalNet {
    pub fn new(device: &Device) -> Self {
        Self {
            convs: vec![
                ConvSpec::new(4, 16, 3).init(device),
                ConvSpec::new(16, 32, 3).stride(2).init(device),
                ConvSpec::new(32, 32, 3).stride(2).init(device),
            ],
            pedestrian: LinearConfig::new(32, 3).init(device),
            vehicle: LinearConfig::new(32, 3).init(device),
        }
    }

    /// [B, 4, 16, 8] crops -> (pedestrian, vehicle) logits [B, 3].
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let mut y = x;
        for c in &self.convs {
            y = c.forward(y);
        }
        let [b, c, _, _] = y.dims();
        let f: Tensor<2> = adaptive_avg_pool2d(y, [1, 1]).reshape([b, c]);
        (self.pedestrian.forward(f.clone()), self.vehicle.forward(f))
    }
}

/// The 4 x 16 x 8 input for a box [x0, y0, x1, y1] (inclusive) of an image: the box grown by one
/// pixel and to a 2:1 aspect, RGB normalised to [-1, 1] plus the segment mask, nearest sampled.
pub fn crop(rgb: &[u8], mask: &[bool], width: usize, height: usize, bbox: [u32; 4]) -> Vec<f32> {
    let [x0, y0, x1, y1] = bbox.map(|v| v as f32);
    let (cx, cy) = ((x0 + x1 + 1.0) / 2.0, (y0 + y1 + 1.0) / 2.0);
    let h = ((y1 - y0 + 3.0).max(2.0 * (x1 - x0 + 3.0))).max(4.0);
    let w = h / 2.0;
    let mut out = vec![0.0f32; 4 * CROP_H * CROP_W];
    let n = CROP_H * CROP_W;
    for r in 0..CROP_H {
        for c in 0..CROP_W {
            let y = (cy - h / 2.0 + (r as f32 + 0.5) * h / CROP_H as f32).floor();
            let x = (cx - w / 2.0 + (c as f32 + 0.5) * w / CROP_W as f32).floor();
            if y < 0.0 || x < 0.0 || y >= height as f32 || x >= width as f32 {
                continue;
            }
            let p = y as usize * width + x as usize;
            let q = r * CROP_W + c;
            for k in 0..3 {
                out[k * n + q] = rgb[p * 3 + k] as f32 / 127.5 - 1.0;
            }
            out[3 * n + q] = if mask[p] { 1.0 } else { 0.0 };
        }
    }
    out
}

/// Labelled crops from a Cityscapes-layout folder written by the simulator (sidecars needed).
pub struct SignalSamples {
    pub crops: Vec<f32>,
    pub pedestrian: Vec<i64>,
    pub vehicle: Vec<i64>,
}

impl SignalSamples {
    pub fn len(&self) -> usize {
        self.pedestrian.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pedestrian.is_empty()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SignalError {
    #[error(transparent)]
    Dataset(#[from] dataset::DatasetError),
    #[error("{path}: {message}")]
    Sidecar { path: String, message: String },
    #[error("{path}: no traffic lights of at least {MIN_PIXELS} pixels in split `{split}`")]
    NoSamples { path: String, split: String },
    #[error("{path}: {message}")]
    Model { path: String, message: String },
}

pub fn samples(
    root: &Path,
    split: &str,
    limit: Option<usize>,
) -> Result<SignalSamples, SignalError> {
    let mut frames: Vec<FrameName> = dataset::list_frames(root)?
        .into_iter()
        .filter(|f| f.split == split)
        .collect();
    if let Some(n) = limit {
        frames.truncate(n);
    }
    let mut s = SignalSamples {
        crops: Vec::new(),
        pedestrian: Vec::new(),
        vehicle: Vec::new(),
    };
    for name in &frames {
        let path = name.sidecar(root);
        let text = std::fs::read_to_string(&path).map_err(|e| SignalError::Sidecar {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let side: Sidecar = serde_json::from_str(&text).map_err(|e| SignalError::Sidecar {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        if side
            .traffic_lights
            .iter()
            .all(|l| (l.pixels as usize) < MIN_PIXELS)
        {
            continue;
        }
        let sample = dataset::load(root, name)?;
        let mask: Vec<bool> = sample
            .labels
            .iter()
            .map(|&l| l == label_id::TRAFFIC_LIGHT)
            .collect();
        for l in side
            .traffic_lights
            .iter()
            .filter(|l| l.pixels as usize >= MIN_PIXELS)
        {
            s.crops.extend(crop(
                &sample.rgb,
                &mask,
                sample.width,
                sample.height,
                l.bbox,
            ));
            s.pedestrian.push(class_of(l.pedestrian) as i64);
            s.vehicle.push(class_of(l.vehicle) as i64);
        }
    }
    if s.is_empty() {
        return Err(SignalError::NoSamples {
            path: root.display().to_string(),
            split: split.into(),
        });
    }
    Ok(s)
}

fn batch(
    s: &SignalSamples,
    idx: &[usize],
    device: &Device,
) -> (Tensor<4>, Tensor<1, Int>, Tensor<1, Int>) {
    let m = 4 * CROP_H * CROP_W;
    let crops: Vec<f32> = idx
        .iter()
        .flat_map(|&i| s.crops[i * m..(i + 1) * m].iter().copied())
        .collect();
    let b = idx.len();
    (
        Tensor::from_data(TensorData::new(crops, [b, 4, CROP_H, CROP_W]), device),
        Tensor::from_data(
            TensorData::new(
                idx.iter().map(|&i| s.pedestrian[i]).collect::<Vec<_>>(),
                [b],
            ),
            device,
        ),
        Tensor::from_data(
            TensorData::new(idx.iter().map(|&i| s.vehicle[i]).collect::<Vec<_>>(), [b]),
            device,
        ),
    )
}

fn ce(logits: Tensor<2>, target: Tensor<1, Int>) -> Tensor<1> {
    let logp = log_softmax(logits, 1);
    -logp.gather(1, target.unsqueeze_dim::<2>(1)).mean()
}

/// Trains the classifier with AdamW for `steps` mini-batches of `batch_size`.
pub fn train(
    s: &SignalSamples,
    steps: usize,
    batch_size: usize,
    lr: f64,
    seed: u64,
    device: &Device,
    mut on_step: impl FnMut(usize, f64),
) -> SignalNet {
    let d = device.clone().autodiff();
    let mut net = wayguard_nn::seeded_init(&d, seed, || SignalNet::new(&d));
    let mut optim = AdamWConfig::new().init();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut order: Vec<usize> = (0..s.len()).collect();
    let mut cursor = order.len();
    for step in 0..steps {
        let mut idx = Vec::with_capacity(batch_size);
        while idx.len() < batch_size {
            if cursor == order.len() {
                order.shuffle(&mut rng);
                cursor = 0;
            }
            idx.push(order[cursor]);
            cursor += 1;
        }
        let (x, ped, veh) = batch(s, &idx, &d);
        let (lp, lv) = net.forward(x);
        let loss = ce(lp, ped) + ce(lv, veh);
        let value = loss.clone().into_scalar::<f32>() as f64;
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * step as f64 / steps as f64).cos());
        net = optim.step(lr * cosine, net, grads);
        on_step(step + 1, value);
    }
    net.valid()
}

/// Softmax probabilities (pedestrian, vehicle) for crops.
pub fn predict(net: &SignalNet, crops: &[f32], device: &Device) -> Vec<([f32; 3], [f32; 3])> {
    let m = 4 * CROP_H * CROP_W;
    let b = crops.len() / m;
    if b == 0 {
        return Vec::new();
    }
    let x = Tensor::<4>::from_data(
        TensorData::new(crops.to_vec(), [b, 4, CROP_H, CROP_W]),
        device,
    );
    let (lp, lv) = net.forward(x);
    let to_vec = |t: Tensor<2>| -> Vec<f32> {
        softmax(t, 1)
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("floats")
    };
    let (p, v) = (to_vec(lp), to_vec(lv));
    (0..b)
        .map(|i| {
            (
                [p[3 * i], p[3 * i + 1], p[3 * i + 2]],
                [v[3 * i], v[3 * i + 1], v[3 * i + 2]],
            )
        })
        .collect()
}

/// Held-out scores for one head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadScores {
    pub samples: usize,
    /// Accuracy of the argmax, ignoring thresholds.
    pub argmax_accuracy: f64,
    /// Share answered (not unknown) at the thresholds.
    pub answered: f64,
    /// Accuracy among answered.
    pub answered_accuracy: f64,
    /// Share of all samples answered "go" while the truth was not go (the dangerous error).
    pub false_go: f64,
}

pub fn score(probs: &[[f32; 3]], truth: &[i64], t: &Thresholds) -> HeadScores {
    let n = truth.len().max(1) as f64;
    let (mut argmax_ok, mut answered, mut answered_ok, mut false_go) = (0, 0, 0, 0);
    for (p, &y) in probs.iter().zip(truth) {
        let k = (0..3).max_by(|&a, &b| p[a].total_cmp(&p[b])).expect("3");
        argmax_ok += (k as i64 == y) as usize;
        let d = t.decide(p);
        if d != LightState::Unknown {
            answered += 1;
            answered_ok += (STATES[y as usize] == d) as usize;
            false_go += (d == LightState::Go && y != 2) as usize;
        }
    }
    HeadScores {
        samples: truth.len(),
        argmax_accuracy: argmax_ok as f64 / n,
        answered: answered as f64 / n,
        answered_accuracy: answered_ok as f64 / answered.max(1) as f64,
        false_go: false_go as f64 / n,
    }
}

pub fn save(net: &SignalNet, path: &Path) -> Result<(), SignalError> {
    let mut store = SafetensorsStore::from_file(path)
        .overwrite(true)
        .metadata("wayguard.model", "signal-crop-classifier-1");
    net.save_into(&mut store).map_err(|e| SignalError::Model {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

pub fn load(path: &Path, device: &Device) -> Result<SignalNet, SignalError> {
    let mut net = SignalNet::new(device);
    // Partial and unvalidated: what does not fit comes back as data, named in one sentence,
    // instead of the store's "Tensor not found" and its table of every tensor.
    let mut store = SafetensorsStore::from_file(path)
        .allow_partial(true)
        .validate(false);
    let r = net.load_from(&mut store).map_err(|e| SignalError::Model {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    if !r.missing.is_empty() || !r.errors.is_empty() {
        return Err(SignalError::Model {
            path: path.display().to_string(),
            message: format!(
                "not a traffic-light state classifier (`wayguard train signals`): {}",
                wayguard_nn::misfit(&r).unwrap_or_default()
            ),
        });
    }
    Ok(net)
}

/// A traffic-light segment and what the classifier says of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrafficLight {
    /// [x0, y0, x1, y1], inclusive, in image pixels.
    pub bbox: [u32; 4],
    pub pixels: usize,
    pub pedestrian: LightState,
    pub vehicle: LightState,
    /// Softmax probabilities of stop, wait, go for each head.
    pub pedestrian_probs: [f32; 3],
    pub vehicle_probs: [f32; 3],
}

/// Classifies every traffic-light segment of at least [`MIN_PIXELS`] pixels in a semantic map.
pub fn classify_lights(
    net: &SignalNet,
    thresholds: &Thresholds,
    rgb: &[u8],
    semantic: &[u8],
    width: usize,
    height: usize,
    device: &Device,
) -> Vec<TrafficLight> {
    let segments: Vec<([u32; 4], usize)> = light_segments(semantic, width, height)
        .into_iter()
        .filter(|s| s.1 >= MIN_PIXELS)
        .collect();
    let mask: Vec<bool> = semantic.iter().map(|&s| s == 6).collect();
    let crops: Vec<f32> = segments
        .iter()
        .flat_map(|(b, _)| crop(rgb, &mask, width, height, *b))
        .collect();
    predict(net, &crops, device)
        .into_iter()
        .zip(segments)
        .map(|((p, v), (bbox, pixels))| TrafficLight {
            bbox,
            pixels,
            pedestrian: thresholds.decide(&p),
            vehicle: thresholds.decide(&v),
            pedestrian_probs: p,
            vehicle_probs: v,
        })
        .collect()
}

/// Traffic-light segments of a semantic map (train id 6) as 4-connected components with their
/// boxes and pixel counts, by one union-find pass.
pub fn light_segments(semantic: &[u8], width: usize, height: usize) -> Vec<([u32; 4], usize)> {
    const LIGHT: u8 = 6;
    let n = width * height;
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(p: &mut [u32], mut i: u32) -> u32 {
        while p[i as usize] != i {
            p[i as usize] = p[p[i as usize] as usize];
            i = p[i as usize];
        }
        i
    }
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            if semantic[i] != LIGHT {
                continue;
            }
            for j in [(x > 0).then(|| i - 1), (y > 0).then(|| i - width)]
                .into_iter()
                .flatten()
            {
                if semantic[j] == LIGHT {
                    let (a, b) = (find(&mut parent, i as u32), find(&mut parent, j as u32));
                    if a != b {
                        parent[a.max(b) as usize] = a.min(b);
                    }
                }
            }
        }
    }
    let mut boxes: std::collections::BTreeMap<u32, ([u32; 4], usize)> = Default::default();
    for (i, &s) in semantic.iter().enumerate().take(n) {
        if s != LIGHT {
            continue;
        }
        let r = find(&mut parent, i as u32);
        let (x, y) = ((i % width) as u32, (i / width) as u32);
        let e = boxes.entry(r).or_insert(([x, y, x, y], 0));
        e.0 = [e.0[0].min(x), e.0[1].min(y), e.0[2].max(x), e.0[3].max(y)];
        e.1 += 1;
    }
    boxes.into_values().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn go_needs_the_stricter_threshold() {
        let t = Thresholds::default();
        assert_eq!(t.decide(&[0.7, 0.2, 0.1]), LightState::Stop);
        assert_eq!(t.decide(&[0.1, 0.1, 0.8]), LightState::Unknown);
        assert_eq!(t.decide(&[0.02, 0.03, 0.95]), LightState::Go);
        assert_eq!(t.decide(&[0.4, 0.35, 0.25]), LightState::Unknown);
    }

    #[test]
    fn segments_are_connected_components() {
        let (w, h) = (6, 4);
        let mut s = vec![0u8; w * h];
        for (x, y) in [(0, 0), (1, 0), (1, 1), (4, 2), (4, 3)] {
            s[y * w + x] = 6;
        }
        let segs = light_segments(&s, w, h);
        assert_eq!(segs, vec![([0, 0, 1, 1], 3), ([4, 2, 4, 3], 2)]);
    }

    #[test]
    fn a_tiny_classifier_learns_red_from_green() {
        // Red crops are "stop", green crops "go" for both heads.
        let device = Device::flex();
        let m = 4 * CROP_H * CROP_W;
        let n = CROP_H * CROP_W;
        let mut s = SignalSamples {
            crops: Vec::new(),
            pedestrian: Vec::new(),
            vehicle: Vec::new(),
        };
        for i in 0..32 {
            let go = i % 2 == 1;
            let mut c = vec![-1.0f32; m];
            for q in 0..n {
                c[if go { n + q } else { q }] = 1.0;
                c[3 * n + q] = 1.0;
            }
            s.crops.extend(c);
            s.pedestrian.push(if go { 2 } else { 0 });
            s.vehicle.push(if go { 2 } else { 0 });
        }
        let net = train(&s, 60, 16, 0.01, 1, &device, |_, _| {});
        let probs = predict(&net, &s.crops, &device);
        let ped: Vec<[f32; 3]> = probs.iter().map(|p| p.0).collect();
        let sc = score(&ped, &s.pedestrian, &Thresholds::default());
        assert_eq!(sc.argmax_accuracy, 1.0, "{sc:?}");
        assert_eq!(sc.false_go, 0.0);
    }
}
