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

mod cells;
mod config;
#[cfg(test)]
mod tests;
mod warp;

use crate::loss::MaskGradient;
use crate::{CONTEXT_CHANNELS, DYNAMIC_CHANNELS, EGO_CHANNELS};
use burn::module::{Module, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::{relu, sigmoid, tanh};
use burn::tensor::module::{conv2d, interpolate};
use burn::tensor::ops::{ConvOptions, InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, TensorData};
pub use cells::*;
pub use config::*;
use rand::Rng;
use serde::{Deserialize, Serialize};
pub use warp::*;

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
