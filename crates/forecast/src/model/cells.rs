//! The network's parts: the stem, the ConvGRU cell and the warping mask and confidence
//! decoders.

use super::*;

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
pub(super) const GATE_BIAS: f32 = 4.0;

/// Probabilities are clamped to [e, 1 - e] before taking logits (|logit| <= 9.2).
pub(super) const LOGIT_EPS: f64 = 1e-4;

/// Pixels of flow per unit of the decoder's flow output: one recurrent cell.
pub(super) fn flow_scale(upscale: usize) -> f64 {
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
    pub(super) fn new(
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

    pub(super) fn shuffled(&self, h: Tensor<4>) -> Tensor<4> {
        self.shuffle(self.out.forward(relu(self.conv.forward(h))))
    }

    pub(super) fn shuffle(&self, y: Tensor<4>) -> Tensor<4> {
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
