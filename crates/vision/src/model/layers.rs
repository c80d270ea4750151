//! Building blocks shared by the backbone and the heads: conv + batch norm + activation,
//! depthwise-separable convs, squeeze-excitation (MobileNetV3) and efficient channel attention
//! (ECA-Net, Wang et al. 2020).

use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig, Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig1d, PaddingConfig2d};
use burn::tensor::activation::{hard_sigmoid, hard_swish, relu, sigmoid};
use burn::tensor::module::{adaptive_avg_pool2d, interpolate};
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// The non-linearity after a conv + norm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    Identity,
    Relu,
    HardSwish,
}

impl Activation {
    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Self::Identity => x,
            Self::Relu => relu(x),
            Self::HardSwish => hard_swish(x),
        }
    }
}

/// Batch-norm constants. torchvision's MobileNetV3 uses eps 1e-3 and momentum 0.01; the heads
/// use PyTorch's defaults (1e-5, 0.1).
#[derive(Clone, Copy, Debug)]
pub struct NormSpec {
    pub epsilon: f64,
    pub momentum: f64,
}

pub const BACKBONE_NORM: NormSpec = NormSpec {
    epsilon: 1e-3,
    momentum: 0.01,
};
pub const HEAD_NORM: NormSpec = NormSpec {
    epsilon: 1e-5,
    momentum: 0.1,
};

/// What a [`ConvBnAct`] looks like.
#[derive(Clone, Copy, Debug)]
pub struct ConvSpec {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub dilation: usize,
    pub groups: usize,
    pub activation: Activation,
    pub norm: NormSpec,
}

impl ConvSpec {
    pub fn new(in_channels: usize, out_channels: usize, kernel: usize) -> Self {
        Self {
            in_channels,
            out_channels,
            kernel,
            stride: 1,
            dilation: 1,
            groups: 1,
            activation: Activation::Relu,
            norm: HEAD_NORM,
        }
    }
    pub fn stride(mut self, stride: usize) -> Self {
        self.stride = stride;
        self
    }
    pub fn dilation(mut self, dilation: usize) -> Self {
        self.dilation = dilation;
        self
    }
    pub fn depthwise(mut self) -> Self {
        self.groups = self.in_channels;
        self
    }
    pub fn activation(mut self, activation: Activation) -> Self {
        self.activation = activation;
        self
    }
    pub fn norm(mut self, norm: NormSpec) -> Self {
        self.norm = norm;
        self
    }

    pub fn init(self, device: &Device) -> ConvBnAct {
        // torchvision's Conv2dNormActivation: symmetric "same" padding (k - 1) / 2 * dilation and
        // no conv bias, because the norm's shift makes it redundant.
        let pad = (self.kernel - 1) / 2 * self.dilation;
        ConvBnAct {
            conv: Conv2dConfig::new(
                [self.in_channels, self.out_channels],
                [self.kernel, self.kernel],
            )
            .with_stride([self.stride, self.stride])
            .with_dilation([self.dilation, self.dilation])
            .with_groups(self.groups)
            .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
            .with_bias(false)
            .init(device),
            bn: BatchNormConfig::new(self.out_channels)
                .with_epsilon(self.norm.epsilon)
                .with_momentum(self.norm.momentum)
                .init(device),
            activation: self.activation,
            folded: false,
        }
    }
}

/// Conv (no bias) -> batch norm -> activation: torchvision's `Conv2dNormActivation`.
#[derive(Module, Debug)]
pub struct ConvBnAct {
    pub conv: Conv2d,
    pub bn: BatchNorm,
    #[module(skip)]
    pub activation: Activation,
    /// The norm has been folded into the conv (inference only): skip it.
    #[module(skip)]
    pub folded: bool,
}

impl ConvBnAct {
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = self.conv.forward(x);
        let y = if self.folded { y } else { self.bn.forward(y) };
        self.activation.apply(y)
    }

    /// Folds the batch norm's running statistics into the conv for inference:
    /// w' = w * s, b' = beta - mean * s (+ b * s), with s = gamma / sqrt(var + eps). The result
    /// equals the unfolded module in inference mode up to float rounding and skips one pass
    /// over the activations.
    pub fn fold(mut self) -> Self {
        if self.folded {
            return self;
        }
        let eps = self.bn.epsilon;
        let scale = self.bn.gamma.val() / (self.bn.running_var.value() + eps).sqrt();
        let shift = self.bn.beta.val() - self.bn.running_mean.value() * scale.clone();
        let [out, _, _, _] = self.conv.weight.dims();
        let weight = self.conv.weight.val() * scale.clone().reshape([out, 1, 1, 1]);
        let bias = match &self.conv.bias {
            Some(b) => shift + b.val() * scale,
            None => shift,
        };
        self.conv.weight = burn::module::Param::from_tensor(weight);
        self.conv.bias = Some(burn::module::Param::from_tensor(bias));
        self.folded = true;
        self
    }
}

/// A 1x1 conv with bias and no norm: classifiers and attention projections.
pub fn pointwise_conv(in_channels: usize, out_channels: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([in_channels, out_channels], [1, 1]).init(device)
}

/// Depthwise kxk conv + BN + ReLU, then pointwise 1x1 conv + BN + ReLU (MobileNetV1's
/// depthwise-separable conv, as used by deeplab2's light heads).
#[derive(Module, Debug)]
pub struct DsConv {
    pub depthwise: ConvBnAct,
    pub pointwise: ConvBnAct,
}

impl DsConv {
    pub fn new(in_channels: usize, out_channels: usize, dilation: usize, device: &Device) -> Self {
        Self {
            depthwise: ConvSpec::new(in_channels, in_channels, 3)
                .depthwise()
                .dilation(dilation)
                .init(device),
            pointwise: ConvSpec::new(in_channels, out_channels, 1).init(device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.pointwise.forward(self.depthwise.forward(x))
    }

    pub fn fold(self) -> Self {
        Self {
            depthwise: self.depthwise.fold(),
            pointwise: self.pointwise.fold(),
        }
    }
}

/// MobileNetV3's squeeze-excitation: global pool -> 1x1 (ReLU) -> 1x1 (hard sigmoid) -> scale.
/// Field names follow torchvision's `SqueezeExcitation` (`fc1`, `fc2`).
#[derive(Module, Debug)]
pub struct SqueezeExcite {
    pub fc1: Conv2d,
    pub fc2: Conv2d,
}

impl SqueezeExcite {
    pub fn new(channels: usize, squeeze: usize, device: &Device) -> Self {
        Self {
            fc1: pointwise_conv(channels, squeeze, device),
            fc2: pointwise_conv(squeeze, channels, device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let s = adaptive_avg_pool2d(x.clone(), [1, 1]);
        let s = relu(self.fc1.forward(s));
        // PyTorch's Hardsigmoid: relu6(x + 3) / 6.
        let s = hard_sigmoid(self.fc2.forward(s), 1.0 / 6.0, 0.5);
        x * s
    }
}

/// Efficient channel attention (ECA-Net): global pool, a 1-D conv of size 3 across channels,
/// sigmoid, scale. Adds 3 parameters where an SE block would add thousands.
#[derive(Module, Debug)]
pub struct Eca {
    pub conv: Conv1d,
}

impl Eca {
    pub fn new(device: &Device) -> Self {
        Self {
            conv: Conv1dConfig::new(1, 1, 3)
                .with_padding(PaddingConfig1d::Explicit(1, 1))
                .with_bias(false)
                .init(device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, c, _, _] = x.dims();
        let s = adaptive_avg_pool2d(x.clone(), [1, 1]).reshape([b, 1, c]);
        let s = sigmoid(self.conv.forward(s)).reshape([b, c, 1, 1]);
        x * s
    }
}

/// Bilinear resize to an exact size (half-pixel centres, PyTorch's `align_corners=False`).
/// Exact sizes rather than scale factors, because odd feature maps (e.g. 65 rows at stride 4 of
/// a 260-row input) do not double exactly.
pub fn resize_bilinear(x: Tensor<4>, height: usize, width: usize) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    if (h, w) == (height, width) {
        return x;
    }
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear)
            .with_align_corners(false)
            .with_output_size([height, width]),
    )
}
