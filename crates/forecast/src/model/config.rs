//! The forecaster's architecture and inference hyper-parameters ([`ModelConfig`]), with the
//! design's defaults and their checks.

use super::*;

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

pub(super) fn d_height() -> usize {
    64
}
pub(super) fn d_width() -> usize {
    128
}
pub(super) fn d_past() -> usize {
    16
}
pub(super) fn d_future() -> usize {
    12
}
pub(super) fn d_step_s() -> f64 {
    0.25
}
pub(super) fn d_stem_channels() -> [usize; 2] {
    [32, 64]
}
pub(super) fn d_stem_patch() -> usize {
    4
}
pub(super) fn d_hidden() -> usize {
    32
}
pub(super) fn d_layers() -> usize {
    3
}
pub(super) fn d_kernel() -> usize {
    3
}
pub(super) fn d_decoder_channels() -> usize {
    32
}
pub(super) fn d_dropout() -> f64 {
    0.1
}
pub(super) fn d_mc_samples() -> usize {
    8
}
pub(super) fn d_threshold() -> f64 {
    0.5
}
pub(super) fn d_camera_hfov_deg() -> f64 {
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
