//! The ConvGRU forecaster of the thesis' Algorithm 2 (design.md section 4):
//!
//! * **Stem**, two Conv2d blocks to 64 channels: a non-overlapping `patch` x `patch` conv with
//!   stride `patch` (ConvNeXt's "patchify" stem; 4 by default) to `stem_channels[0]`, then a
//!   3x3 stride-2 conv to `stem_channels[1]`, each followed by ReLU. Output stride `2 * patch`
//!   (8): a 64x128 mask becomes an 8x16 grid. Downsampling this far is what makes the
//!   recurrence affordable on a CPU (the thesis downsampled for the same reason); no norm
//!   layers, because batch statistics across recurrent steps are ill-defined.
//! * **Three stacked ConvGRU cells** (hidden 32), gates exactly as eq. 2.5 with convolutional
//!   W and U, candidate as eq. 2.2 and update as eq. 2.4:
//!   `z = σ(W_z*x + U_z*h)`, `r = σ(W_r*x + U_r*h)`, `h~ = tanh(W_h*x + U_h*(r⊙h))`,
//!   `h' = (1 - z)⊙h + z⊙h~`. W carries the bias; U has none (one bias per gate suffices).
//! * **Autoregressive rollout**: the encoder reads the first 15 observed frames; rollout step τ
//!   reads the frame before it (the 16th observed frame at τ = 1, then its own previous
//!   prediction), advances the stack and decodes; no teacher forcing at inference. Each frame
//!   is read once: re-reading the last observed frame at τ = 1 (as a literal reading of
//!   Algorithm 2 does) shows the recurrence a frame of no motion exactly where it must
//!   extrapolate motion, and on the moving-squares test the forecaster then stayed below
//!   copy-last. Training may mix in the ground truth (scheduled sampling, Bengio et
//!   al. 2015; see `train`).
//! * **Mask decoder**: 3x3 conv + ReLU on h3, a 1x1 conv to `(2 + C) r²` channels and a pixel
//!   shuffle by the stride r back to input resolution (sub-pixel convolution, Shi et al. 2016),
//!   giving per pixel a backward flow f = (dx, dy) and per pixel and class a fade gate g:
//!   `p = σ(g) · warp(y_prev, f)`, the frame the step read moved by the flow (or, with
//!   `warp_from = "last-observed"`, the last observed frame moved by the displacement since
//!   then; [`WarpSource`]). This is the one
//!   place the design is extended: its decoder reads h3 alone, and from the stride-8 grid
//!   that blurs every shape (an 8x8-pixel cell is bigger than a pedestrian at 64x128). The
//!   warp keeps shapes sharp at full resolution, as flow-based video predictors do (the
//!   ConvLSTM-with-warping forecaster of the anchors); the gate lets things fade (occluded,
//!   or leaving). An earlier form also had a new-content path, `p = σ(g)·moved +
//!   (1 - σ(g))·σ(n)`; measured on the moving-squares test, its gates closed within a hundred
//!   steps (blobs from the coarse grid lower the loss sooner), the flow then got no gradient
//!   and the forecaster never beat copy-last (IoU 0.29 against 0.35 after 1200 steps, 0.66
//!   without the path). Things entering the view are therefore not predicted, as by every
//!   baseline. Flow and gate start at zero and +4, so an untrained network is copy-last.
//! * **Confidence decoder**: the same form with one sigmoid output per pixel.
//! * **Dropout** on h3 before both decoders (element-wise, p = `dropout`): trained with it, and
//!   at inference MC dropout (Gal and Ghahramani 2016) runs the decoders on N masked copies of
//!   h3; see [`DecoderDropout`] and `runtime` for the fusion.
//!
//! Everything is fully convolutional; the configured size is the one trained and checked.

use crate::loss::MaskGradient;
use crate::{CONTEXT_CHANNELS, DYNAMIC_CHANNELS, EGO_CHANNELS};
use burn::module::{Module, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::{relu, sigmoid, tanh};
use burn::tensor::module::{conv2d, interpolate};
use burn::tensor::ops::{ConvOptions, InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Architecture and inference hyper-parameters; the defaults are the design's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Mask height the model is trained and checked at (multiple of the stride).
    #[serde(default = "d_height")]
    pub height: usize,
    #[serde(default = "d_width")]
    pub width: usize,
    /// Observed frames (Algorithm 2: 16).
    #[serde(default = "d_past")]
    pub past: usize,
    /// Forecast steps (12; at 0.25 s, 3 s ahead).
    #[serde(default = "d_future")]
    pub future: usize,
    /// Seconds between frames; must match the data.
    #[serde(default = "d_step_s")]
    pub step_s: f64,
    /// Also read static context (walkable ground, static obstacles) from the semantic map.
    #[serde(default)]
    pub static_context: bool,
    /// Also read the person's own motion since the frame before (odometry: forward, left,
    /// turn; `ego_motion_features`), as constant input planes. The rollout's steps read zero
    /// motion: the forecast holds the person still, as the shield asks of it.
    #[serde(default)]
    pub ego_motion: bool,
    /// Carry the recurrent state through the person's turns (read from each frame's ego
    /// motion): before the cells read frame t, every state, which holds frames up to t - 1 in
    /// the camera of frame t - 1, is resampled into frame t's camera by the image warp of the
    /// turn (see [`turn_grid`]). Measured on the validation sequences, the person's turns, not
    /// the things' own motion, dominate the past image motion (docs/forecast.md); without this
    /// the cells must learn a heading-dependent global shift of their memory.
    #[serde(default)]
    pub turn_compensation: bool,
    /// Horizontal field of view of the camera the masks come from (`turn_compensation`; the
    /// head camera's, configs/sim.toml).
    #[serde(default = "d_camera_hfov_deg")]
    pub camera_hfov_deg: f64,
    /// Channels of the two stem blocks; the second is the stem's output (64).
    #[serde(default = "d_stem_channels")]
    pub stem_channels: [usize; 2],
    /// Kernel and stride of the first stem block; the output stride is twice this.
    #[serde(default = "d_stem_patch")]
    pub stem_patch: usize,
    /// Hidden channels of every ConvGRU cell (32 after the thesis' bottleneck fix).
    #[serde(default = "d_hidden")]
    pub hidden: usize,
    /// Stacked ConvGRU cells (3).
    #[serde(default = "d_layers")]
    pub layers: usize,
    /// Kernel of the W and U convolutions.
    #[serde(default = "d_kernel")]
    pub kernel: usize,
    /// Channels of the mask decoder's 3x3 conv (the confidence decoder uses half).
    #[serde(default = "d_decoder_channels")]
    pub decoder_channels: usize,
    /// Where the mask decoder's flow is predicted (see [`FlowResolution`]).
    #[serde(default)]
    pub flow_resolution: FlowResolution,
    /// Which frame each forecast step's flow warps (see [`WarpSource`]).
    #[serde(default)]
    pub warp_from: WarpSource,
    /// Dropout probability on h3 before the decoders, in training and for MC dropout.
    #[serde(default = "d_dropout")]
    pub dropout: f64,
    /// MC dropout passes at inference (1: one deterministic pass without dropout).
    #[serde(default = "d_mc_samples")]
    pub mc_samples: usize,
    /// Seed of the MC dropout masks (drawn once; see `runtime`).
    #[serde(default)]
    pub mc_seed: u64,
    /// Probability above which a pixel counts as occupied when the forecast is read as a mask
    /// (IoU, Dice, precision, recall). Chosen after training on the validation set
    /// (`wayguard eval forecast --tune-threshold VAL`), never on the test sets: for calibrated
    /// probabilities the F1-optimal threshold is half the best F1 (Lipton, Elkan and
    /// Naryanaswamy 2014), far below 0.5 for 3-second forecasts, so a calibrated forecaster
    /// read at 0.5 drops every thing it is unsure of while copy-last keeps them all. The
    /// shield reads the probabilities with its own thresholds.
    #[serde(default = "d_threshold")]
    pub threshold: f64,
}

/// The frame that forecast step k's flow warps (the step's recurrence reads its own previous
/// prediction either way: the rollout stays autoregressive).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WarpSource {
    /// The frame the step read (the previous prediction; the last observed frame at k = 1):
    /// the flow is one step's motion, and twelve warps chain.
    #[default]
    Previous,
    /// The last observed frame at every step: the flow is the whole displacement since then,
    /// so a forecast is never a warp of a warp, and its motion target is a thing's centroid
    /// shift since the last observed frame. Why: per step, a thing's centroid shift is mostly
    /// noise on these masks (rendered gait, partial occlusion, whole-pixel rounding of a median
    /// 4-pixel thing). On the fixed-camera validation sequences the best extrapolation of the
    /// observed centroids (6-frame velocity) lowers the one-step motion loss by only 8 % below
    /// zero flow, the displacement since the last observed frame by 18 % (docs/forecast.md):
    /// the part a forecaster can predict grows with the horizon, the noise does not.
    LastObserved,
}

/// Resolution of the mask decoder's flow.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FlowResolution {
    /// One flow per pixel from the sub-pixel convolution, like the fade gates: each of the
    /// r² sub-pixel positions of a cell has its own output weights, which learn only from
    /// the things that happen to cover that position.
    #[default]
    Pixel,
    /// One flow per recurrent cell (a 1x1 conv on the decoder's features), bilinearly
    /// upsampled to the pixels: every pixel of a thing trains the same weights and a thing's
    /// pixels move together, as in coarse-flow video predictors. A person at 64x128 fits in
    /// one 8x8 cell.
    Grid,
}

fn d_height() -> usize {
    64
}
fn d_width() -> usize {
    128
}
fn d_past() -> usize {
    16
}
fn d_future() -> usize {
    12
}
fn d_step_s() -> f64 {
    0.25
}
fn d_stem_channels() -> [usize; 2] {
    [32, 64]
}
fn d_stem_patch() -> usize {
    4
}
fn d_hidden() -> usize {
    32
}
fn d_layers() -> usize {
    3
}
fn d_kernel() -> usize {
    3
}
fn d_decoder_channels() -> usize {
    32
}
fn d_dropout() -> f64 {
    0.1
}
fn d_mc_samples() -> usize {
    8
}
fn d_threshold() -> f64 {
    0.5
}
fn d_camera_hfov_deg() -> f64 {
    90.0
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            height: d_height(),
            width: d_width(),
            past: d_past(),
            future: d_future(),
            step_s: d_step_s(),
            static_context: false,
            ego_motion: false,
            turn_compensation: false,
            camera_hfov_deg: d_camera_hfov_deg(),
            stem_channels: d_stem_channels(),
            stem_patch: d_stem_patch(),
            hidden: d_hidden(),
            layers: d_layers(),
            kernel: d_kernel(),
            decoder_channels: d_decoder_channels(),
            flow_resolution: FlowResolution::default(),
            warp_from: WarpSource::default(),
            dropout: d_dropout(),
            mc_samples: d_mc_samples(),
            mc_seed: 0,
            threshold: d_threshold(),
        }
    }
}

impl ModelConfig {
    /// A tiny variant for tests: the same structure on 16x32 masks with few channels.
    pub fn tiny() -> Self {
        Self {
            height: 16,
            width: 32,
            past: 4,
            future: 3,
            stem_channels: [8, 16],
            stem_patch: 2,
            hidden: 8,
            decoder_channels: 8,
            mc_samples: 4,
            ..Self::default()
        }
    }

    pub fn stride(&self) -> usize {
        2 * self.stem_patch
    }

    /// The recurrent grid (rows, columns).
    pub fn grid(&self) -> (usize, usize) {
        (self.height / self.stride(), self.width / self.stride())
    }

    pub fn in_channels(&self) -> usize {
        DYNAMIC_CHANNELS
            + if self.static_context {
                CONTEXT_CHANNELS
            } else {
                0
            }
            + if self.ego_motion { EGO_CHANNELS } else { 0 }
    }

    /// The [`turn_grid`]s of a batch with `turn_compensation`: `turns` is [B, T] row-major
    /// (the person's turn into each frame from the one before, radians), the result one grid
    /// per frame; `None` without `turn_compensation`.
    pub fn turn_grids(
        &self,
        turns: &[f64],
        batch: usize,
        device: &Device,
    ) -> Option<Vec<Tensor<4>>> {
        if !self.turn_compensation || batch == 0 {
            return None;
        }
        let t = turns.len() / batch;
        let (gh, gw) = self.grid();
        Some(
            (0..t)
                .map(|i| {
                    let at: Vec<f64> = (0..batch).map(|b| turns[b * t + i]).collect();
                    turn_grid(&at, self.camera_hfov_deg, gh, gw, device)
                })
                .collect(),
        )
    }

    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("past", self.past),
            ("future", self.future),
            ("stem_channels[0]", self.stem_channels[0]),
            ("stem_channels[1]", self.stem_channels[1]),
            ("stem_patch", self.stem_patch),
            ("hidden", self.hidden),
            ("layers", self.layers),
            ("decoder_channels", self.decoder_channels),
            ("mc_samples", self.mc_samples),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(format!("model.{name} must be positive"));
            }
        }
        if self.kernel.is_multiple_of(2) {
            return Err(format!(
                "model.kernel must be odd (same padding), got {}",
                self.kernel
            ));
        }
        let s = self.stride();
        if self.height == 0
            || self.width == 0
            || !self.height.is_multiple_of(s)
            || !self.width.is_multiple_of(s)
        {
            return Err(format!(
                "model.height and model.width must be positive multiples of the stride {s} \
                 (2 x stem_patch), got {}x{}",
                self.width, self.height
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!(
                "model.dropout must be in [0, 1), got {}",
                self.dropout
            ));
        }
        if self.mc_samples > 1 && self.dropout == 0.0 {
            return Err("model.mc_samples > 1 needs model.dropout > 0".into());
        }
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return Err(format!(
                "model.threshold must be in (0, 1), got {}",
                self.threshold
            ));
        }
        if !(self.camera_hfov_deg > 0.0 && self.camera_hfov_deg < 180.0) {
            return Err(format!(
                "model.camera_hfov_deg must be in (0, 180), got {}",
                self.camera_hfov_deg
            ));
        }
        if !(self.step_s.is_finite() && self.step_s > 0.0) {
            return Err(format!(
                "model.step_s must be positive, got {}",
                self.step_s
            ));
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> ForecastNet {
        let [c0, c1] = self.stem_channels;
        let p = self.stem_patch;
        let stem = Stem {
            patch: Conv2dConfig::new([self.in_channels(), c0], [p, p])
                .with_stride([p, p])
                .init(device),
            down: Conv2dConfig::new([c0, c1], [3, 3])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device),
        };
        let cells = (0..self.layers)
            .map(|l| {
                let input = if l == 0 { c1 } else { self.hidden };
                ConvGruCell::new(input, self.hidden, self.kernel, device)
            })
            .collect();
        let r = self.stride();
        let mask_decoder = Decoder::new(
            self.hidden,
            self.decoder_channels,
            r,
            DecoderKind::Mask {
                classes: DYNAMIC_CHANNELS,
                flow: self.flow_resolution,
            },
            device,
        );
        let confidence_decoder = Decoder::new(
            self.hidden,
            self.decoder_channels.div_ceil(2),
            r,
            DecoderKind::Confidence,
            device,
        );
        ForecastNet {
            stem,
            cells,
            mask_decoder,
            confidence_decoder,
            hidden: self.hidden,
            warp_from: self.warp_from,
        }
    }
}

/// The two-block stem.
#[derive(Module, Debug)]
pub struct Stem {
    pub patch: Conv2d,
    pub down: Conv2d,
}

impl Stem {
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.down.forward(relu(self.patch.forward(x))))
    }
}

/// One ConvGRU cell (eq. 2.5, 2.2, 2.4). The three W convolutions are one conv with stacked
/// outputs (z, r, h~), so the input projection of a whole observed sequence is one batched
/// conv; U_z and U_r are stacked likewise; U_h reads r⊙h and is separate.
#[derive(Module, Debug)]
pub struct ConvGruCell {
    /// [3 hidden, in, k, k] with bias: W_z, W_r, W_h.
    pub w: Conv2d,
    /// [2 hidden, hidden, k, k], no bias: U_z, U_r.
    pub u_zr: Conv2d,
    /// [hidden, hidden, k, k], no bias: U_h.
    pub u_h: Conv2d,
    #[module(skip)]
    pub hidden: usize,
}

impl ConvGruCell {
    pub fn new(input: usize, hidden: usize, kernel: usize, device: &Device) -> Self {
        let pad = kernel / 2;
        let conv = |i: usize, o: usize, bias: bool| {
            Conv2dConfig::new([i, o], [kernel, kernel])
                .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
                .with_bias(bias)
                .init(device)
        };
        Self {
            w: conv(input, 3 * hidden, true),
            u_zr: conv(hidden, 2 * hidden, false),
            u_h: conv(hidden, hidden, false),
            hidden,
        }
    }

    /// W * x for the three gates, [B, 3 hidden, H, W].
    pub fn project_input(&self, x: Tensor<4>) -> Tensor<4> {
        self.w.forward(x)
    }

    /// One step from a precomputed input projection.
    pub fn step_projected(&self, wx: Tensor<4>, h: Tensor<4>) -> Tensor<4> {
        let n = self.hidden;
        let uzr = self.u_zr.forward(h.clone());
        let z = sigmoid(wx.clone().narrow(1, 0, n) + uzr.clone().narrow(1, 0, n));
        let r = sigmoid(wx.clone().narrow(1, n, n) + uzr.narrow(1, n, n));
        let candidate = tanh(wx.narrow(1, 2 * n, n) + self.u_h.forward(r * h.clone()));
        // (1 - z) h + z h~, written as h + z (h~ - h): one multiply fewer.
        h.clone() + z * (candidate - h)
    }

    pub fn forward(&self, x: Tensor<4>, h: Tensor<4>) -> Tensor<4> {
        self.step_projected(self.project_input(x), h)
    }
}

/// What a [`Decoder`] produces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecoderKind {
    /// One sigmoid output per pixel.
    Confidence,
    /// Per pixel a flow (dx, dy) that warps the previous frame, and per class a fade gate.
    Mask {
        classes: usize,
        flow: FlowResolution,
    },
}

/// Initial bias of the fade gates: σ(4) = 0.982, so an untrained rollout keeps a thing above
/// 0.5 for all 12 steps (0.982^12 = 0.80): it starts as copy-last.
const GATE_BIAS: f32 = 4.0;

/// Probabilities are clamped to [e, 1 - e] before taking logits (|logit| <= 9.2).
const LOGIT_EPS: f64 = 1e-4;

/// Pixels of flow per unit of the decoder's flow output: one recurrent cell.
fn flow_scale(upscale: usize) -> f64 {
    upscale as f64
}

/// 3x3 conv + ReLU on the grid, 1x1 conv, pixel shuffle to input resolution (see the module
/// doc for the mask decoder's warp and gate).
#[derive(Module, Debug)]
pub struct Decoder {
    pub conv: Conv2d,
    pub out: Conv2d,
    /// The flow's 1x1 conv at grid resolution (`FlowResolution::Grid` only).
    pub grid_flow: Option<Conv2d>,
    #[module(skip)]
    pub upscale: usize,
    #[module(skip)]
    pub kind: DecoderKind,
    /// What gradients of the masks reach (training only; see `LossConfig::mask_gradient`).
    /// Not saved: the trainer sets it from its config.
    #[module(skip)]
    pub mask_gradient: MaskGradient,
}

impl Decoder {
    fn new(
        input: usize,
        channels: usize,
        upscale: usize,
        kind: DecoderKind,
        device: &Device,
    ) -> Self {
        let conv = Conv2dConfig::new([input, channels], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(device);
        // Sub-pixel flow rows come first in `out`; a grid flow has its own conv instead.
        let pixel_flow = match kind {
            DecoderKind::Mask {
                flow: FlowResolution::Pixel,
                ..
            } => 2,
            _ => 0,
        };
        let outputs = match kind {
            DecoderKind::Confidence => 1,
            DecoderKind::Mask { classes, .. } => pixel_flow + classes,
        };
        let per = upscale * upscale;
        let mut out = Conv2dConfig::new([channels, outputs * per], [1, 1]).init(device);
        let grid_flow = match kind {
            DecoderKind::Mask {
                flow: FlowResolution::Grid,
                ..
            } => {
                // Zero weights and bias: no motion at the start.
                let mut conv = Conv2dConfig::new([channels, 2], [1, 1]).init(device);
                conv.weight = Param::from_tensor(Tensor::zeros([2, channels, 1, 1], device));
                conv.bias = Some(Param::from_tensor(Tensor::zeros([2], device)));
                Some(conv)
            }
            _ => None,
        };
        if let DecoderKind::Mask { .. } = kind {
            // Flow rows start at zero (no motion) and the fade gates at GATE_BIAS, so training
            // starts from a copy-last forecast, not from noise.
            let w = out
                .weight
                .val()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("float data");
            let w: Vec<f32> = w
                .chunks_exact(channels)
                .enumerate()
                .flat_map(|(row, r)| {
                    let is_gate = row >= pixel_flow * per;
                    r.iter().map(move |&v| if is_gate { v } else { 0.0 })
                })
                .collect();
            out.weight = Param::from_tensor(Tensor::from_data(
                TensorData::new(w, [outputs * per, channels, 1, 1]),
                device,
            ));
            let bias: Vec<f32> = (0..outputs * per)
                .map(|i| {
                    if i >= pixel_flow * per {
                        GATE_BIAS
                    } else {
                        0.0
                    }
                })
                .collect();
            out.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(bias, [outputs * per]),
                device,
            )));
        }
        Self {
            conv,
            out,
            grid_flow,
            upscale,
            kind,
            mask_gradient: MaskGradient::FlowAndGates,
        }
    }

    fn shuffled(&self, h: Tensor<4>) -> Tensor<4> {
        self.shuffle(self.out.forward(relu(self.conv.forward(h))))
    }

    fn shuffle(&self, y: Tensor<4>) -> Tensor<4> {
        let [b, c, gh, gw] = y.dims();
        let r = self.upscale;
        let o = c / (r * r);
        y.reshape([b, o, r, r, gh, gw])
            .permute([0, 1, 4, 2, 5, 3])
            .reshape([b, o, gh * r, gw * r])
    }

    /// Probabilities at input resolution: [B, C, H, W] for the mask decoder (given the
    /// previous frame's dynamic masks), [B, 1, H, W] for the confidence decoder.
    pub fn forward(&self, h: Tensor<4>, previous: Option<Tensor<4>>) -> Tensor<4> {
        match previous {
            Some(prev) if matches!(self.kind, DecoderKind::Mask { .. }) => {
                self.masks_and_flow(h, prev).0
            }
            _ => sigmoid(self.shuffled(h)),
        }
    }

    /// The mask decoder's probabilities [B, C, H, W] and the backward flow [B, 2, H, W] (in
    /// pixels) that moved `prev` to them.
    pub fn masks_and_flow(&self, h: Tensor<4>, prev: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let features = relu(self.conv.forward(h));
        let y = self.shuffle(self.out.forward(features.clone()));
        let [_, outputs, height, width] = y.dims();
        let (flow, gates) = match &self.grid_flow {
            Some(conv) => {
                let coarse = conv.forward(features);
                let options = InterpolateOptions::new(InterpolateMode::Bilinear)
                    .with_align_corners(false)
                    .with_output_size([height, width]);
                (interpolate(coarse, options), y)
            }
            None => (y.clone().narrow(1, 0, 2), y.narrow(1, 2, outputs - 2)),
        };
        let flow = flow * flow_scale(self.upscale);
        let masks = match self.mask_gradient {
            MaskGradient::FlowAndGates => motion(prev, flow.clone()) * sigmoid(gates),
            MaskGradient::Gates => sharp_motion(prev, flow.clone().detach()) * sigmoid(gates),
            MaskGradient::None => {
                (sharp_motion(prev, flow.clone().detach()) * sigmoid(gates)).detach()
            }
        };
        (masks, flow)
    }
}

/// Width (pixels) of the Gaussian through which the flow head also learns. A bilinear warp's
/// derivative with respect to the sampling position only sees the pixel's immediate
/// neighbour, and only on one side at an exact pixel centre (the sample sits on `floor`);
/// with the flow starting at zero on binary masks, in logit space where the sigmoid is
/// saturated, the flow got almost no gradient and the network learnt blobs instead of motion
/// (moving-squares test: IoU 0.27 against copy-last's 0.35). Warping a blurred copy gives a
/// smooth, two-sided signal toward the right displacement a few pixels away, as
/// coarse-to-fine optical-flow estimation does; the forecast itself stays the sharp warp.
const MOTION_GRADIENT_SIGMA: f64 = 2.0;

/// `prev` [B, C, H, W] moved by the backward `flow` [B, 2, H, W].
///
/// Warped in logit space: bilinear resampling of probabilities at fractional offsets is a
/// blur, and twelve of them diffuse a 3-pixel person below 0.5; blurred logits of a sharp mask
/// stay sharp after the sigmoid. Logits are shifted to be >= 0 so that the warp's zero padding
/// means "nothing there". Straight-through gradient for the flow: the forward value is that
/// sharp warp; the gradient also comes from warping a blurred copy of the frame, which reaches
/// MOTION_GRADIENT_SIGMA-scale distances on both sides of every edge.
pub fn motion(prev: Tensor<4>, flow: Tensor<4>) -> Tensor<4> {
    if !flow.is_autodiff() {
        // Inference (no autodiff): the straight-through term is zero in value; skip its warp
        // and blur.
        return sharp_motion(prev, flow);
    }
    let soft = warp(
        gaussian_blur(prev.clone().detach(), MOTION_GRADIENT_SIGMA),
        flow.clone(),
    );
    sharp_motion(prev, flow.detach()) + soft.clone() - soft.detach()
}

/// The forward value of [`motion`]: `prev` warped in logit space, no gradient path of its own
/// to the flow beyond the bilinear sampling's.
fn sharp_motion(prev: Tensor<4>, flow: Tensor<4>) -> Tensor<4> {
    let max = ((1.0 - LOGIT_EPS) / LOGIT_EPS).ln();
    let q = prev.clamp(LOGIT_EPS, 1.0 - LOGIT_EPS);
    let shifted = (q.clone() / (-q + 1.0)).log() + max;
    sigmoid(warp(shifted, flow) - max)
}

/// Separable Gaussian blur of each channel, zero padding.
pub fn gaussian_blur(x: Tensor<4>, sigma: f64) -> Tensor<4> {
    let [_, c, _, _] = x.dims();
    let radius = (2.0 * sigma).ceil() as usize;
    let taps: Vec<f32> = (0..=2 * radius)
        .map(|i| {
            let d = i as f64 - radius as f64;
            (-d * d / (2.0 * sigma * sigma)).exp() as f32
        })
        .collect();
    let total: f32 = taps.iter().sum();
    let taps: Vec<f32> = taps.iter().map(|t| t / total).collect();
    let k = taps.len();
    let device = x.device();
    let kernel = |shape: [usize; 4]| {
        let v: Vec<f32> = (0..c).flat_map(|_| taps.iter().copied()).collect();
        Tensor::<4>::from_data(TensorData::new(v, shape), &device)
    };
    let options = |padding: [usize; 2]| ConvOptions::new([1, 1], padding, [1, 1], c);
    let x = conv2d(x, kernel([c, 1, 1, k]), None, options([0, radius]));
    conv2d(x, kernel([c, 1, k, 1]), None, options([radius, 0]))
}

/// Samples `x` [B, C, H, W] at each pixel displaced by `flow` [B, 2, H, W] (dx, dy in
/// pixels), bilinearly, zero outside the image: backward warping as in flow-based video
/// prediction (the ConvLSTM-with-warping forecaster of the anchors).
pub fn warp(x: Tensor<4>, flow: Tensor<4>) -> Tensor<4> {
    let [b, _, h, w] = x.dims();
    let device = x.device();
    // Pixel centres in grid_sample's [-1, 1] coordinates (align_corners = false).
    let mut base = Vec::with_capacity(h * w * 2);
    for y in 0..h {
        for xx in 0..w {
            base.push((2 * xx + 1) as f32 / w as f32 - 1.0);
            base.push((2 * y + 1) as f32 / h as f32 - 1.0);
        }
    }
    let base = Tensor::<4>::from_data(TensorData::new(base, [1, h, w, 2]), &device);
    let scale = Tensor::<4>::from_data(
        TensorData::new(vec![2.0 / w as f32, 2.0 / h as f32], [1, 2, 1, 1]),
        &device,
    );
    let grid = base + (flow * scale).permute([0, 2, 3, 1]);
    debug_assert_eq!(grid.dims(), [b, h, w, 2]);
    x.grid_sample_2d(grid, burn::tensor::ops::GridSampleOptions::default())
}

/// The backward sampling grid [B, gh, gw, 2] (grid_sample's coordinates, align_corners =
/// false) that carries a map of the camera of one frame into the camera of the next, when the
/// person turned by `turns[b]` radians in between (counter-clockwise seen from above, the
/// heading's sense: a left turn moves what is seen to the right). A rotation about the
/// camera's centre moves every point by the same angle whatever its depth, so this part of
/// the person's motion is exact without depth: a pixel of azimuth `a` (positive to the right)
/// in the new camera saw azimuth `a - turn` in the old one, `x = tan(a) / tan(hfov / 2)`.
/// The head camera's 5 degree pitch is neglected (rows move by under 0.2 cells of an 8-row
/// grid at the corners for a 20 degree turn); what turns into view samples outside the old
/// map and reads zero. Rotation-only ego-motion compensation of a recurrent memory, in the
/// manner of FIERY's (Hu et al. 2021) warping of past features into the present frame.
pub fn turn_grid(turns: &[f64], hfov_deg: f64, gh: usize, gw: usize, device: &Device) -> Tensor<4> {
    let half = (hfov_deg.to_radians() / 2.0).tan();
    let mut v = Vec::with_capacity(turns.len() * gh * gw * 2);
    for &turn in turns {
        for y in 0..gh {
            let gy = (2 * y + 1) as f64 / gh as f64 - 1.0;
            for x in 0..gw {
                let gx = (2 * x + 1) as f64 / gw as f64 - 1.0;
                let seen = (gx * half).atan() - turn;
                // Behind the old camera: nothing seen there (far outside the map).
                let src = if seen.abs() < std::f64::consts::FRAC_PI_2 {
                    seen.tan() / half
                } else {
                    4.0
                };
                v.push(src.clamp(-4.0, 4.0) as f32);
                v.push(gy as f32);
            }
        }
    }
    Tensor::from_data(TensorData::new(v, [turns.len(), gh, gw, 2]), device)
}

/// A map [B, C, gh, gw] resampled by a [`turn_grid`] of the same size (bilinear, zero
/// outside).
pub fn turn_map(x: Tensor<4>, grid: &Tensor<4>) -> Tensor<4> {
    x.grid_sample_2d(
        grid.clone(),
        burn::tensor::ops::GridSampleOptions::default(),
    )
}

/// Every layer's state [B, hidden, gh, gw] resampled by a [`turn_grid`].
pub fn turn_states(states: Vec<Tensor<4>>, grid: &Tensor<4>) -> Vec<Tensor<4>> {
    states.into_iter().map(|h| turn_map(h, grid)).collect()
}

/// The forecaster network.
#[derive(Module, Debug)]
pub struct ForecastNet {
    pub stem: Stem,
    pub cells: Vec<ConvGruCell>,
    pub mask_decoder: Decoder,
    pub confidence_decoder: Decoder,
    #[module(skip)]
    pub hidden: usize,
    #[module(skip)]
    pub warp_from: WarpSource,
}

/// Dropout on h3 before the decoders.
#[derive(Clone, Debug)]
pub enum DecoderDropout {
    /// No dropout: one deterministic pass.
    Off,
    /// One masked pass per sample (training): per rollout step, a [B, hidden, gh, gw] mask of 0
    /// and 1 / keep.
    Single(Vec<Tensor<4>>),
    /// MC dropout: per rollout step, N masks [N, hidden, gh, gw]; each sample's h3 is decoded
    /// under all N, and the mean is fed back.
    Mc(Vec<Tensor<4>>),
}

/// Scheduled sampling: per rollout step, the ground truth [B, C, H, W] and a per-sample
/// weight [B, 1, 1, 1] (1: feed the truth, 0: feed the prediction).
pub struct Teacher {
    pub truth: Vec<Tensor<4>>,
    pub weight: Vec<Tensor<4>>,
}

/// A rollout's outputs, one entry per future step.
pub struct Rollout {
    /// [B, C, H, W] probabilities (the MC mean under `Mc`).
    pub masks: Vec<Tensor<4>>,
    /// [B, 1, H, W] confidence-decoder output (the MC mean under `Mc`).
    pub confidence: Vec<Tensor<4>>,
    /// [B, 1, H, W] MC variance of the masks, the larger of the channels (`Mc` only).
    pub variance: Option<Vec<Tensor<4>>>,
    /// [B, 2, H, W] backward flow of each step in pixels (not under `Mc`: empty).
    pub flows: Vec<Tensor<4>>,
}

/// Draws `count` dropout masks of `shape` (0 or 1 / keep) from `rng`.
pub fn dropout_masks(
    rng: &mut impl Rng,
    count: usize,
    shape: [usize; 4],
    p: f64,
    device: &Device,
) -> Vec<Tensor<4>> {
    let keep = 1.0 - p;
    let scale = (1.0 / keep) as f32;
    let n: usize = shape.iter().product();
    (0..count)
        .map(|_| {
            let v: Vec<f32> = (0..n)
                .map(|_| {
                    if rng.random::<f64>() < keep {
                        scale
                    } else {
                        0.0
                    }
                })
                .collect();
            Tensor::from_data(TensorData::new(v, shape), device)
        })
        .collect()
}

impl ForecastNet {
    fn zero_states(&self, b: usize, gh: usize, gw: usize, device: &Device) -> Vec<Tensor<4>> {
        (0..self.cells.len())
            .map(|_| Tensor::zeros([b, self.hidden, gh, gw], device))
            .collect()
    }

    /// Zero hidden states for a batch of `b` frames of `height` x `width`.
    pub fn initial_states(
        &self,
        b: usize,
        height: usize,
        width: usize,
        device: &Device,
    ) -> Vec<Tensor<4>> {
        let s = self.stride();
        self.zero_states(b, height / s, width / s, device)
    }

    pub fn stride(&self) -> usize {
        let [_, _, k, _] = self.stem.patch.weight.dims();
        2 * k
    }

    /// One recurrent step on a frame [B, Cin, H, W] (streaming and rollout).
    pub fn step(&self, x: Tensor<4>, states: Vec<Tensor<4>>) -> Vec<Tensor<4>> {
        let mut input = self.stem.forward(x);
        let mut out = Vec::with_capacity(states.len());
        for (cell, h) in self.cells.iter().zip(states) {
            let h = cell.forward(input, h);
            input = h.clone();
            out.push(h);
        }
        out
    }

    /// Encodes observed frames [B, T, Cin, H, W] from zero states and returns the final state
    /// of every layer. Layer by layer: the stem and each cell's input projection run once over
    /// all T frames, only the recurrence runs step by step; the same arithmetic as T calls of
    /// [`Self::step`].
    pub fn encode(&self, frames: Tensor<5>) -> Vec<Tensor<4>> {
        self.encode_turning(frames, None)
    }

    /// [`Self::encode`] with the states carried through the person's turns: `turns[i]` is the
    /// [`turn_grid`] from frame i - 1 to frame i, applied before the cells read frame i
    /// (`turns[0]` is not read: the states start at zero).
    pub fn encode_turning(&self, frames: Tensor<5>, turns: Option<&[Tensor<4>]>) -> Vec<Tensor<4>> {
        let [b, t, c, h, w] = frames.dims();
        let device = frames.device();
        let mut seq = self.stem.forward(frames.reshape([b * t, c, h, w]));
        let [_, _, gh, gw] = seq.dims();
        let mut finals = Vec::with_capacity(self.cells.len());
        for cell in &self.cells {
            let wx = cell.project_input(seq);
            let [_, cw, _, _] = wx.dims();
            let wx = wx.reshape([b, t, cw, gh, gw]);
            let mut state = Tensor::zeros([b, self.hidden, gh, gw], &device);
            let mut outs = Vec::with_capacity(t);
            for i in 0..t {
                if let (Some(grids), true) = (turns, i > 0) {
                    state = turn_map(state, &grids[i]);
                }
                let wxi = wx.clone().narrow(1, i, 1).reshape([b, cw, gh, gw]);
                state = cell.step_projected(wxi, state);
                outs.push(state.clone());
            }
            finals.push(state);
            seq = Tensor::stack::<5>(outs, 1).reshape([b * t, self.hidden, gh, gw]);
        }
        finals
    }

    /// Encodes every observed frame but the last (the rollout's first input): the states
    /// [`Self::rollout`] starts from. With turns they are left in the camera of the frame
    /// before the last (as the streaming runtime keeps them); the caller carries them into the
    /// last frame's camera with `turns[t - 1]` ([`turn_states`]) before the rollout. Zero
    /// states for a one-frame history.
    pub fn encode_all_but_last(
        &self,
        frames: Tensor<5>,
        turns: Option<&[Tensor<4>]>,
    ) -> Vec<Tensor<4>> {
        let [b, t, _, h, w] = frames.dims();
        if t <= 1 {
            return self.initial_states(b, h, w, &frames.device());
        }
        self.encode_turning(frames.narrow(1, 0, t - 1), turns)
    }

    /// The autoregressive rollout of Algorithm 2 from encoded states. `last` is the last
    /// observed frame's dynamic masks [B, C, H, W]; `context` its static context, held for
    /// every future step (a forecast cannot see the future scene).
    pub fn rollout(
        &self,
        mut states: Vec<Tensor<4>>,
        last: Tensor<4>,
        context: Option<Tensor<4>>,
        steps: usize,
        dropout: &DecoderDropout,
        teacher: Option<&Teacher>,
    ) -> Rollout {
        let mut y = last.clone();
        let mut masks = Vec::with_capacity(steps);
        let mut confidence = Vec::with_capacity(steps);
        let mut variance = Vec::with_capacity(steps);
        let mut flows = Vec::with_capacity(steps);
        let [_, cin, _, _] = self.stem.patch.weight.dims();
        for k in 0..steps {
            let mut x = match &context {
                Some(c) => Tensor::cat(vec![y.clone(), c.clone()], 1),
                None => y.clone(),
            };
            // An ego-motion model's rollout holds the person still: zero motion planes.
            let [b, have, h, w] = x.dims();
            if have < cin {
                let device = x.device();
                x = Tensor::cat(vec![x, Tensor::zeros([b, cin - have, h, w], &device)], 1);
            }
            states = self.step(x, states);
            let h3 = states.last().expect("at least one layer").clone();
            let source = match self.warp_from {
                WarpSource::Previous => y.clone(),
                WarpSource::LastObserved => last.clone(),
            };
            let (p, c) = match dropout {
                DecoderDropout::Off | DecoderDropout::Single(_) => {
                    let hd = match dropout {
                        DecoderDropout::Single(m) => h3 * m[k].clone(),
                        _ => h3,
                    };
                    let (p, flow) = self.mask_decoder.masks_and_flow(hd.clone(), source);
                    flows.push(flow);
                    // The calibration loss trains the confidence head only (see `loss`): its
                    // input is detached, so it cannot pull the shared recurrence away from the
                    // masks (measured before: on the same unseen training batches the trunk
                    // traded Dice 0.426 -> 0.449 for a better confidence).
                    (p, self.confidence_decoder.forward(hd.detach(), None))
                }
                DecoderDropout::Mc(m) => {
                    let [b, hid, gh, gw] = h3.dims();
                    let [n, _, _, _] = m[k].dims();
                    let [_, ch, hh, ww] = source.dims();
                    let hb =
                        h3.unsqueeze_dim::<5>(1)
                            .repeat_dim(1, n)
                            .reshape([b * n, hid, gh, gw])
                            * m[k].clone().repeat_dim(0, b);
                    let yb =
                        source
                            .unsqueeze_dim::<5>(1)
                            .repeat_dim(1, n)
                            .reshape([b * n, ch, hh, ww]);
                    let p = self
                        .mask_decoder
                        .forward(hb.clone(), Some(yb))
                        .reshape([b, n, ch, hh, ww]);
                    let c = self
                        .confidence_decoder
                        .forward(hb, None)
                        .reshape([b, n, 1, hh, ww]);
                    let mean = p.clone().mean_dim(1);
                    // Population variance over the N passes, per channel, then the larger of
                    // the channels: the pixel is as uncertain as its least certain class.
                    let var = (p.powi_scalar(2).mean_dim(1) - mean.clone().powi_scalar(2))
                        .clamp_min(0.0)
                        .max_dim(2)
                        .reshape([b, 1, hh, ww]);
                    variance.push(var);
                    (
                        mean.reshape([b, ch, hh, ww]),
                        c.mean_dim(1).reshape([b, 1, hh, ww]),
                    )
                }
            };
            y = match teacher {
                Some(t) => {
                    let w = t.weight[k].clone();
                    p.clone() * (-w.clone() + 1.0) + t.truth[k].clone() * w
                }
                None => p.clone(),
            };
            masks.push(p);
            confidence.push(c);
        }
        Rollout {
            masks,
            confidence,
            variance: matches!(dropout, DecoderDropout::Mc(_)).then_some(variance),
            flows,
        }
    }

    /// Trainable parameters.
    pub fn num_params(&self) -> usize {
        Module::num_params(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(t: Tensor<4>) -> Vec<f32> {
        t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
    }

    fn set(conv: &mut Conv2d, weight: Vec<f32>, shape: [usize; 4], bias: Option<Vec<f32>>) {
        let d = Device::flex();
        conv.weight = Param::from_tensor(Tensor::from_data(TensorData::new(weight, shape), &d));
        conv.bias = bias.map(|b| {
            let n = b.len();
            Param::from_tensor(Tensor::from_data(TensorData::new(b, [n]), &d))
        });
    }

    #[test]
    fn conv_gru_cell_matches_a_hand_computed_step() {
        // One input and one hidden channel, 1x1 kernels on a 1x2 image: every conv is a
        // per-pixel product, so eq. 2.5 / 2.2 / 2.4 can be evaluated by hand.
        let d = Device::flex();
        let mut cell = ConvGruCell::new(1, 1, 1, &d);
        // W_z = 0.5, W_r = -1, W_h = 2; biases 0.1, 0.2, -0.3.
        set(
            &mut cell.w,
            vec![0.5, -1.0, 2.0],
            [3, 1, 1, 1],
            Some(vec![0.1, 0.2, -0.3]),
        );
        // U_z = 1.5, U_r = 0.25; U_h = -0.75.
        set(&mut cell.u_zr, vec![1.5, 0.25], [2, 1, 1, 1], None);
        set(&mut cell.u_h, vec![-0.75], [1, 1, 1, 1], None);
        let xs = [1.0f32, -2.0];
        let hs = [0.5f32, -0.25];
        let x = Tensor::<4>::from_data(TensorData::new(xs.to_vec(), [1, 1, 1, 2]), &d);
        let h = Tensor::<4>::from_data(TensorData::new(hs.to_vec(), [1, 1, 1, 2]), &d);
        let got = data(cell.forward(x, h));
        let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
        for i in 0..2 {
            let (x, h) = (xs[i], hs[i]);
            let z = sig(0.5 * x + 0.1 + 1.5 * h);
            let r = sig(-x + 0.2 + 0.25 * h);
            let cand = (2.0 * x - 0.3 - 0.75 * (r * h)).tanh();
            let want = (1.0 - z) * h + z * cand;
            assert!(
                (got[i] - want).abs() < 1e-6,
                "pixel {i}: {} vs {want}",
                got[i]
            );
        }
    }

    #[test]
    fn shapes_through_the_whole_rollout() {
        let d = Device::flex();
        let cfg = ModelConfig::tiny();
        cfg.validate().unwrap();
        let _rng = crate::rng_test_lock();
        let net = cfg.init(&d);
        let (b, t) = (2, cfg.past);
        let frames = Tensor::<5>::zeros([b, t, cfg.in_channels(), cfg.height, cfg.width], &d);
        let states = net.encode(frames);
        assert_eq!(states.len(), cfg.layers);
        let (gh, gw) = cfg.grid();
        assert_eq!(states[2].dims(), [b, cfg.hidden, gh, gw]);
        let last = Tensor::<4>::zeros([b, DYNAMIC_CHANNELS, cfg.height, cfg.width], &d);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        let masks = dropout_masks(
            &mut rng,
            cfg.future,
            [cfg.mc_samples, cfg.hidden, gh, gw],
            cfg.dropout,
            &d,
        );
        let out = net.rollout(
            states,
            last,
            None,
            cfg.future,
            &DecoderDropout::Mc(masks),
            None,
        );
        assert_eq!(out.masks.len(), cfg.future);
        for k in 0..cfg.future {
            assert_eq!(
                out.masks[k].dims(),
                [b, DYNAMIC_CHANNELS, cfg.height, cfg.width]
            );
            assert_eq!(out.confidence[k].dims(), [b, 1, cfg.height, cfg.width]);
            let v = out.variance.as_ref().unwrap()[k].clone();
            assert_eq!(v.dims(), [b, 1, cfg.height, cfg.width]);
            assert!(data(v).iter().all(|&x| (0.0..=0.25).contains(&x)));
            let p = data(out.masks[k].clone());
            assert!(p.iter().all(|&x| (0.0..=1.0).contains(&x)));
        }
    }

    #[test]
    fn an_untrained_network_is_copy_last_at_either_flow_resolution() {
        let d = Device::flex();
        let _rng = crate::rng_test_lock();
        for flow_resolution in [FlowResolution::Pixel, FlowResolution::Grid] {
            let cfg = ModelConfig {
                flow_resolution,
                ..ModelConfig::tiny()
            };
            let net = cfg.init(&d);
            let (w, h) = (cfg.width, cfg.height);
            let mut last = vec![0.0f32; DYNAMIC_CHANNELS * w * h];
            for y in 5..9 {
                for x in 10..14 {
                    last[y * w + x] = 1.0;
                }
            }
            let frames = Tensor::<5>::zeros([1, cfg.past - 1, cfg.in_channels(), h, w], &d);
            let states = net.encode(frames);
            let last = Tensor::<4>::from_data(
                TensorData::new(last.clone(), [1, DYNAMIC_CHANNELS, h, w]),
                &d,
            );
            let out = net.rollout(states, last.clone(), None, 2, &DecoderDropout::Off, None);
            assert_eq!(out.flows.len(), 2);
            for (k, flow) in out.flows.iter().enumerate() {
                assert_eq!(flow.dims(), [1, 2, h, w]);
                assert!(
                    data(flow.clone()).iter().all(|&f| f == 0.0),
                    "{flow_resolution:?}"
                );
                let moved: Vec<bool> = data(out.masks[k].clone())
                    .iter()
                    .map(|&p| p > 0.5)
                    .collect();
                let want: Vec<bool> = data(last.clone()).iter().map(|&p| p > 0.5).collect();
                assert_eq!(moved, want, "{flow_resolution:?} step {k}");
            }
        }
    }

    /// A decoder whose flow is one pixel rightward everywhere: chained, step 2 is two pixels
    /// on; warped from the last observed frame, every step is that frame moved by the flow.
    #[test]
    fn each_warp_source_moves_its_own_frame() {
        let d = Device::flex();
        let _rng = crate::rng_test_lock();
        for (warp_from, step2_shift) in [(WarpSource::Previous, 2), (WarpSource::LastObserved, 1)] {
            let cfg = ModelConfig {
                warp_from,
                ..ModelConfig::tiny()
            };
            let mut net = cfg.init(&d);
            let r = cfg.stride();
            let bias = net.mask_decoder.out.bias.as_ref().expect("bias").val();
            let mut b = bias
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("float data");
            // Backward flow dx = -1 px (rows 0..r² of the sub-pixel output are dx).
            b[..r * r].iter_mut().for_each(|v| *v = -1.0 / r as f32);
            let n = b.len();
            net.mask_decoder.out.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(b, [n]),
                &d,
            )));
            let (w, h) = (cfg.width, cfg.height);
            let mut last = vec![0.0f32; DYNAMIC_CHANNELS * w * h];
            for y in 5..9 {
                for x in 10..14 {
                    last[y * w + x] = 1.0;
                }
            }
            let states = net.encode(Tensor::<5>::zeros(
                [1, cfg.past - 1, cfg.in_channels(), h, w],
                &d,
            ));
            let last_t = Tensor::<4>::from_data(
                TensorData::new(last.clone(), [1, DYNAMIC_CHANNELS, h, w]),
                &d,
            );
            let out = net.rollout(states, last_t, None, 2, &DecoderDropout::Off, None);
            for (k, shift) in [(0, 1), (1, step2_shift)] {
                let got: Vec<bool> = data(out.masks[k].clone())
                    .iter()
                    .map(|&p| p > 0.5)
                    .collect();
                let want: Vec<bool> = (0..last.len())
                    .map(|i| i % w >= shift && last[i - shift] > 0.5)
                    .collect();
                assert_eq!(got, want, "{warp_from:?} step {}", k + 1);
            }
        }
    }

    #[test]
    fn the_confidence_loss_trains_the_confidence_head_only() {
        let d = Device::flex().autodiff();
        let cfg = ModelConfig::tiny();
        let _rng = crate::rng_test_lock();
        let net = cfg.init(&d);
        let (w, h) = (cfg.width, cfg.height);
        let frames = Tensor::<5>::ones([1, cfg.past - 1, cfg.in_channels(), h, w], &d);
        let states = net.encode(frames);
        let last = Tensor::<4>::ones([1, DYNAMIC_CHANNELS, h, w], &d);
        let out = net.rollout(states, last, None, 2, &DecoderDropout::Off, None);
        let confidence = Tensor::stack::<5>(out.confidence, 1);
        let loss = (-confidence + 1.0).powi_scalar(2).mean();
        let grads = loss.backward();
        let head = net.confidence_decoder.out.weight.grad(&grads);
        assert!(head.is_some_and(|g| data(g).iter().any(|&v| v != 0.0)));
        assert!(
            net.stem.patch.weight.grad(&grads).is_none(),
            "the stem got a gradient"
        );
        assert!(
            net.cells[2].w.weight.grad(&grads).is_none(),
            "the recurrence got a gradient"
        );
    }

    /// What the masks' loss trains follows `mask_gradient`: the flow (the grid flow's own conv)
    /// only under `flow-and-gates`, the fade gates under all but `none`.
    #[test]
    fn the_mask_loss_reaches_the_flow_only_when_asked() {
        let d = Device::flex().autodiff();
        let _rng = crate::rng_test_lock();
        for mask_gradient in [
            MaskGradient::FlowAndGates,
            MaskGradient::Gates,
            MaskGradient::None,
        ] {
            let cfg = ModelConfig {
                flow_resolution: FlowResolution::Grid,
                ..ModelConfig::tiny()
            };
            let mut net = cfg.init(&d);
            net.mask_decoder.mask_gradient = mask_gradient;
            let (w, h) = (cfg.width, cfg.height);
            let frames = Tensor::<5>::random(
                [1, cfg.past - 1, cfg.in_channels(), h, w],
                burn::tensor::Distribution::Uniform(0.0, 1.0),
                &d,
            );
            let states = net.encode(frames);
            let mut last = vec![0.0f32; DYNAMIC_CHANNELS * w * h];
            for y in 2..6 {
                for x in 3..7 {
                    last[y * w + x] = 1.0;
                }
            }
            let last =
                Tensor::<4>::from_data(TensorData::new(last, [1, DYNAMIC_CHANNELS, h, w]), &d);
            let out = net.rollout(states, last.clone(), None, 1, &DecoderDropout::Off, None);
            // The flow's zero-weighted term keeps the loss tracked when the masks are not.
            let loss = (out.masks[0].clone() - last.roll_dim(3, 1))
                .powi_scalar(2)
                .sum()
                + out.flows[0].clone().sum() * 0.0;
            let grads = loss.backward();
            let flow_conv = net.mask_decoder.grid_flow.as_ref().expect("grid flow");
            let flow_grad = flow_conv
                .weight
                .grad(&grads)
                .is_some_and(|g| data(g).iter().any(|&v| v != 0.0));
            assert_eq!(flow_grad, mask_gradient == MaskGradient::FlowAndGates);
            let gates = net
                .mask_decoder
                .out
                .weight
                .grad(&grads)
                .is_some_and(|g| data(g).iter().any(|&v| v != 0.0));
            assert_eq!(gates, mask_gradient != MaskGradient::None);
        }
    }

    #[test]
    fn layer_wise_encoding_equals_step_by_step() {
        let d = Device::flex();
        let cfg = ModelConfig::tiny();
        let _rng = crate::rng_test_lock();
        let net = cfg.init(&d);
        let frames = Tensor::<5>::random(
            [1, cfg.past, cfg.in_channels(), cfg.height, cfg.width],
            burn::tensor::Distribution::Uniform(0.0, 1.0),
            &d,
        );
        let batch = net.encode(frames.clone());
        let mut states = net.initial_states(1, cfg.height, cfg.width, &d);
        for t in 0..cfg.past {
            let x = frames.clone().narrow(1, t, 1).reshape([
                1,
                cfg.in_channels(),
                cfg.height,
                cfg.width,
            ]);
            states = net.step(x, states);
        }
        for (a, b) in batch.into_iter().zip(states) {
            for (x, y) in data(a).iter().zip(data(b)) {
                assert!((x - y).abs() < 1e-5, "{x} vs {y}");
            }
        }
    }

    #[test]
    fn warp_moves_content_by_whole_pixels_exactly() {
        let d = Device::flex();
        let (h, w) = (4, 6);
        let mut v = vec![0.0f32; h * w];
        v[2 * w + 3] = 1.0;
        let x = Tensor::<4>::from_data(TensorData::new(v, [1, 1, h, w]), &d);
        // Backward flow (+1, -1): every pixel reads the one right of and above it, so the
        // content moves one left and one down.
        let mut f = vec![1.0f32; h * w];
        f.extend(vec![-1.0f32; h * w]);
        let flow = Tensor::<4>::from_data(TensorData::new(f, [1, 2, h, w]), &d);
        let y = data(warp(x, flow));
        for (i, &val) in y.iter().enumerate() {
            let want = if i == 3 * w + 2 { 1.0 } else { 0.0 };
            assert!((val - want).abs() < 1e-6, "pixel {i}: {val}");
        }
    }

    /// Gradient descent on a uniform flow from zero finds a square's one-pixel diagonal
    /// motion. Without the straight-through blur in `motion` it moves the wrong way (measured:
    /// +0.06 after 200 steps): the one-sided derivative of bilinear sampling at pixel centres.
    #[test]
    fn the_flow_descends_to_the_true_motion() {
        let d = Device::flex().autodiff();
        let (h, w) = (16, 16);
        let square = |x0: usize, y0: usize| {
            let mut v = vec![0.0f32; h * w];
            for y in y0..y0 + 4 {
                for x in x0..x0 + 4 {
                    v[y * w + x] = 1.0;
                }
            }
            Tensor::<4>::from_data(TensorData::new(v, [1, 1, h, w]), &d)
        };
        let (prev, target) = (square(5, 6), square(6, 7));
        let mut flow = Tensor::<4>::zeros([1, 2, 1, 1], &d).require_grad();
        for _ in 0..400 {
            let moved = motion(prev.clone(), flow.clone().repeat_dim(2, h).repeat_dim(3, w));
            let loss = (moved - target.clone()).powi_scalar(2).sum();
            let g = loss.backward();
            let grad = flow
                .grad(&g)
                .unwrap()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            let now = flow.clone().into_data().try_to_vec::<f32>().unwrap();
            let next: Vec<f32> = now.iter().zip(&grad).map(|(f, g)| f - 0.05 * g).collect();
            flow = Tensor::<4>::from_data(TensorData::new(next, [1, 2, 1, 1]), &d).require_grad();
        }
        // The logit-space warp looks like a whole-pixel shift from about 0.6 px on, where the
        // residual and so the descent stop; thresholded, the forecast is the truth.
        let f = flow.clone().into_data().try_to_vec::<f32>().unwrap();
        assert!(f.iter().all(|&v| (-1.2..-0.6).contains(&v)), "{f:?}");
        let moved = motion(prev, flow.repeat_dim(2, h).repeat_dim(3, w));
        let thresholded: Vec<bool> = data(moved.inner()).iter().map(|&v| v > 0.5).collect();
        let truth: Vec<bool> = data(target.inner()).iter().map(|&v| v > 0.5).collect();
        assert_eq!(thresholded, truth);
    }

    /// A left turn moves what the state holds to the right by the turn's angle: a column one
    /// cell left of the centre lands one cell right of it when the person turns by the angle
    /// between the two cells' centres; no turn leaves the state as it is; what was behind the
    /// camera reads zero.
    #[test]
    fn a_turn_carries_the_state_by_its_angle() {
        let d = Device::flex();
        let (gh, gw) = (4, 16);
        let mut v = vec![0.0f32; gh * gw];
        for y in 0..gh {
            v[y * gw + 7] = 1.0;
        }
        let state = Tensor::<4>::from_data(TensorData::new(v.clone(), [1, 1, gh, gw]), &d);
        // Pixel centres at x = -1/16 and +1/16 of the half-width; tan(45 deg) = 1.
        let between = 2.0 * (1.0f64 / 16.0).atan();
        let turned = |turn: f64| -> Vec<f32> {
            let grid = turn_grid(&[turn], 90.0, gh, gw, &d);
            data(turn_states(vec![state.clone()], &grid).remove(0))
        };
        let left = turned(between);
        for y in 0..gh {
            assert!((left[y * gw + 8] - 1.0).abs() < 1e-4, "{left:?}");
            assert!(left[y * gw + 7].abs() < 1e-4, "{left:?}");
        }
        // The other way the column lands near, not on, the next centre (perspective).
        let right = turned(-between);
        assert!(right[6] > 0.95 && right[7] < 0.05, "{right:?}");
        for (a, b) in turned(0.0).iter().zip(&v) {
            assert!((a - b).abs() < 1e-5);
        }
        assert!(turned(std::f64::consts::PI).iter().all(|x| x.abs() < 1e-6));
        // One grid per frame of a batch, only with turn compensation.
        let cfg = ModelConfig {
            turn_compensation: true,
            ..ModelConfig::tiny()
        };
        let grids = cfg
            .turn_grids(&[0.0, 0.1, 0.2, 0.0, -0.1, -0.2], 2, &d)
            .unwrap();
        assert_eq!(grids.len(), 3);
        assert_eq!(grids[0].dims(), [2, cfg.grid().0, cfg.grid().1, 2]);
        assert!(ModelConfig::tiny().turn_grids(&[0.1], 1, &d).is_none());
    }

    /// The motion loss alone trains the flow through the whole network: on a square moving
    /// one pixel per frame, 200 AdamW steps bring the loss from its zero-flow value to almost
    /// nothing (a check that the supervision path works, done because on real sequences the
    /// motion loss barely moves; docs/forecast.md).
    #[test]
    fn the_motion_loss_alone_fits_the_flow_to_a_moving_square() {
        use burn::optim::{AdamWConfig, GradientsParams};
        let d = Device::flex().autodiff();
        let cfg = ModelConfig::tiny();
        let _rng = crate::rng_test_lock();
        let mut net = cfg.init(&d);
        let (w, h) = (cfg.width, cfg.height);
        let n = w * h;
        let square = |x0: usize, out: &mut [f32], value: f32| {
            for y in 5..9 {
                for x in x0..x0 + 4 {
                    out[y * w + x] = value;
                }
            }
        };
        let mut history = vec![0.0f32; cfg.past * DYNAMIC_CHANNELS * n];
        for t in 0..cfg.past {
            let person = (t * DYNAMIC_CHANNELS + 1) * n;
            square(4 + t, &mut history[person..person + n], 1.0);
        }
        // Backward flow -1 px where the square is at each future step, weight 1 / its area.
        let mut target = vec![0.0f32; cfg.future * 2 * n];
        let mut weight = vec![0.0f32; cfg.future * n];
        for k in 0..cfg.future {
            square(
                4 + cfg.past + k,
                &mut target[k * 2 * n..k * 2 * n + n],
                -1.0,
            );
            square(
                4 + cfg.past + k,
                &mut weight[k * n..(k + 1) * n],
                1.0 / 16.0,
            );
        }
        let tensor = |v: &[f32], shape: [usize; 5]| {
            Tensor::<5>::from_data(TensorData::new(v.to_vec(), shape), &d)
        };
        let mut optim = AdamWConfig::new().init();
        let mut losses = Vec::new();
        for _ in 0..200 {
            let frames = tensor(&history, [1, cfg.past, DYNAMIC_CHANNELS, h, w]);
            let last =
                frames
                    .clone()
                    .narrow(1, cfg.past - 1, 1)
                    .reshape([1, DYNAMIC_CHANNELS, h, w]);
            let states = net.encode_all_but_last(frames, None);
            let out = net.rollout(states, last, None, cfg.future, &DecoderDropout::Off, None);
            let loss = crate::loss::motion_loss(
                Tensor::stack::<5>(out.flows, 1),
                tensor(&target, [1, cfg.future, 2, h, w]),
                tensor(&weight, [1, cfg.future, 1, h, w]),
                1.0,
            );
            losses.push(loss.clone().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(1e-3, net, grads);
        }
        // Zero flow against -1 px: smooth L1 0.5.
        assert!((losses[0] - 0.5).abs() < 1e-3, "{}", losses[0]);
        assert!(losses[199] < 0.01, "{:?}", &losses[190..]);
    }

    #[test]
    fn bad_configs_name_the_field() {
        let c = ModelConfig {
            width: 100,
            ..ModelConfig::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .contains("multiples of the stride 8")
        );
        let c = ModelConfig {
            kernel: 2,
            ..ModelConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("model.kernel"));
        let c = ModelConfig {
            dropout: 0.0,
            ..ModelConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("mc_samples"));
        let c = ModelConfig {
            camera_hfov_deg: 180.0,
            ..ModelConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("model.camera_hfov_deg"));
    }
}
