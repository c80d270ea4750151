//! The panoptic network: MobileNetV3-Large backbone, semantic path (ASPP + FPN + heads) and the
//! instance tower (centers + offsets), split as deeplab2 splits a model: encoder
//! ([`backbone`]), decoders ([`heads`]); losses and post-processing live in their own modules.

pub mod backbone;
pub mod heads;
pub mod layers;

use backbone::{MobileNetV3, tap_channels};
use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor};
use heads::{InstanceTower, SemanticPath};
use layers::resize_bilinear;
use serde::{Deserialize, Serialize};

/// Architecture hyper-parameters. The defaults are the reference design (design.md section 2);
/// an edge variant is a smaller `width` and narrower heads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Semantic classes (Cityscapes train ids 0..19).
    #[serde(default = "default_classes")]
    pub classes: usize,
    /// Backbone width multiplier (torchvision's `width_mult`); 1.0 is MobileNetV3-Large.
    #[serde(default = "default_width")]
    pub width: f64,
    /// ASPP output channels (torchvision DeepLabV3: 256).
    #[serde(default = "default_aspp_channels")]
    pub aspp_channels: usize,
    /// ASPP atrous rates (torchvision DeepLabV3: 12, 24, 36 at stride 8; 6, 12, 18 at stride 16
    /// and here; at stride 32 most taps of the widest rates fall on padding, as in the reference).
    #[serde(default = "default_aspp_rates")]
    pub aspp_rates: Vec<usize>,
    /// FPN and semantic-head channels.
    #[serde(default = "default_fpn_channels")]
    pub fpn_channels: usize,
    /// Depthwise-separable blocks in the semantic head on P2 before the 1x1 classifier.
    #[serde(default = "default_semantic_blocks")]
    pub semantic_blocks: usize,
    /// Instance tower channels (LRASPP-Lite output, MiniContext, fused features).
    #[serde(default = "default_instance_channels")]
    pub instance_channels: usize,
    /// Channels of the 1x1 projection of C3 concatenated into the tower.
    #[serde(default = "default_projector_channels")]
    pub projector_channels: usize,
    /// Dilations of the MiniContext depthwise-separable convs.
    #[serde(default = "default_context_dilations")]
    pub context_dilations: Vec<usize>,
    /// Channels of the center and offset head towers.
    #[serde(default = "default_head_channels")]
    pub head_channels: usize,
}

fn default_classes() -> usize {
    19
}
fn default_width() -> f64 {
    1.0
}
fn default_aspp_channels() -> usize {
    256
}
fn default_aspp_rates() -> Vec<usize> {
    vec![6, 12, 18]
}
fn default_fpn_channels() -> usize {
    128
}
fn default_semantic_blocks() -> usize {
    2
}
fn default_instance_channels() -> usize {
    128
}
fn default_projector_channels() -> usize {
    64
}
fn default_context_dilations() -> Vec<usize> {
    vec![2, 4]
}
fn default_head_channels() -> usize {
    64
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            classes: default_classes(),
            width: default_width(),
            aspp_channels: default_aspp_channels(),
            aspp_rates: default_aspp_rates(),
            fpn_channels: default_fpn_channels(),
            semantic_blocks: default_semantic_blocks(),
            instance_channels: default_instance_channels(),
            projector_channels: default_projector_channels(),
            context_dilations: default_context_dilations(),
            head_channels: default_head_channels(),
        }
    }
}

impl ModelConfig {
    /// A tiny variant for tests: same structure, a fraction of the channels.
    pub fn tiny() -> Self {
        Self {
            width: 0.25,
            aspp_channels: 16,
            fpn_channels: 16,
            semantic_blocks: 1,
            instance_channels: 16,
            projector_channels: 8,
            context_dilations: vec![2],
            head_channels: 8,
            ..Self::default()
        }
    }

    /// Checks the values a network cannot be built from.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("classes", self.classes),
            ("aspp_channels", self.aspp_channels),
            ("fpn_channels", self.fpn_channels),
            ("instance_channels", self.instance_channels),
            ("projector_channels", self.projector_channels),
            ("head_channels", self.head_channels),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(format!("model.{name} must be positive"));
            }
        }
        if !(self.width.is_finite() && self.width > 0.0 && self.width <= 4.0) {
            return Err(format!("model.width must be in (0, 4], got {}", self.width));
        }
        if self
            .aspp_rates
            .iter()
            .chain(&self.context_dilations)
            .any(|&d| d == 0)
        {
            return Err("model.aspp_rates and model.context_dilations must be positive".into());
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> PanopticNet {
        let taps = tap_channels(self.width);
        PanopticNet {
            backbone: MobileNetV3::new(self.width, device),
            semantic: SemanticPath::new(
                taps,
                self.aspp_channels,
                &self.aspp_rates,
                self.fpn_channels,
                self.semantic_blocks,
                self.classes,
                device,
            ),
            instance: InstanceTower::new(
                taps[1],
                taps[2],
                self.instance_channels,
                self.projector_channels,
                &self.context_dilations,
                self.head_channels,
                device,
            ),
        }
    }
}

#[derive(Module, Debug)]
pub struct PanopticNet {
    pub backbone: MobileNetV3,
    pub semantic: SemanticPath,
    pub instance: InstanceTower,
}

/// The network's raw outputs, all resized to the input resolution.
#[derive(Clone, Debug)]
pub struct NetOutput {
    /// [B, classes, H, W] semantic logits.
    pub semantic: Tensor<4>,
    /// [B, classes, H, W] auxiliary logits from P3, when requested (training).
    pub aux: Option<Tensor<4>>,
    /// [B, 1, H, W] center heatmap logits.
    pub center: Tensor<4>,
    /// [B, 2, H, W] offsets (dy, dx) to the instance center, in input pixels divided by the
    /// offset scale (design: 20).
    pub offsets: Tensor<4>,
}

/// Parameter counts by part, as `wayguard vision info` prints them.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParamCounts {
    pub params: usize,
    pub backbone: usize,
    pub semantic_path: usize,
    pub instance_tower: usize,
}

impl PanopticNet {
    /// `image` is [B, 3, H, W], ImageNet-normalised. Predictions come out at the input size
    /// (bilinear x4 for the semantic logits, x8 for centers and offsets), as deeplab2 does
    /// before its losses and post-processing.
    pub fn forward(&self, image: Tensor<4>, with_aux: bool) -> NetOutput {
        let [_, _, h, w] = image.dims();
        let f = self.backbone.forward(image);
        let sem = self
            .semantic
            .forward(f.c2, f.c3.clone(), f.c4.clone(), f.c5, with_aux);
        let inst = self.instance.forward(f.c3, f.c4);
        NetOutput {
            semantic: resize_bilinear(sem.logits, h, w),
            aux: sem.aux_logits.map(|a| resize_bilinear(a, h, w)),
            center: resize_bilinear(inst.center_logits, h, w),
            offsets: resize_bilinear(inst.offsets, h, w),
        }
    }

    /// The deployment form: every batch norm folded into its conv (inference only; do not
    /// train or save the result).
    pub fn fold_batch_norms(self) -> Self {
        Self {
            backbone: self.backbone.fold(),
            semantic: self.semantic.fold(),
            instance: self.instance.fold(),
        }
    }

    pub fn param_counts(&self) -> ParamCounts {
        let backbone = trainable_params(&self.backbone);
        let semantic_path = trainable_params(&self.semantic);
        let instance_tower = trainable_params(&self.instance);
        ParamCounts {
            params: backbone + semantic_path + instance_tower,
            backbone,
            semantic_path,
            instance_tower,
        }
    }
}

/// Trainable parameters, as PyTorch counts them: burn's `num_params` also counts batch-norm
/// running statistics, which are buffers, not parameters.
pub fn trainable_params<M: Module>(module: &M) -> usize {
    struct Counter {
        path: Vec<String>,
        count: usize,
    }
    impl ModuleVisitor for Counter {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let buffer = self
                .path
                .last()
                .is_some_and(|n| n == "running_mean" || n == "running_var");
            if !buffer {
                self.count += param.lazy_shape().num_elements();
            }
        }
    }
    let mut counter = Counter {
        path: Vec::new(),
        count: 0,
    };
    module.visit(&mut counter);
    counter.count
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backbone_has_exactly_torchvisions_parameter_count() {
        let net = ModelConfig::default().init(&Device::flex());
        let counts = net.param_counts();
        // torchvision: sum(p.numel() for p in mobilenet_v3_large().features.parameters())
        assert_eq!(counts.backbone, 2_971_952);
        assert!(
            (10_000_000..=12_500_000).contains(&counts.params),
            "{counts:?}"
        );
    }

    #[test]
    fn outputs_come_back_at_the_input_size_for_odd_sizes() {
        let device = Device::flex();
        let net = ModelConfig::tiny().init(&device);
        let out = net.forward(Tensor::zeros([2, 3, 66, 130], &device), true);
        assert_eq!(out.semantic.dims(), [2, 19, 66, 130]);
        assert_eq!(out.aux.expect("requested").dims(), [2, 19, 66, 130]);
        assert_eq!(out.center.dims(), [2, 1, 66, 130]);
        assert_eq!(out.offsets.dims(), [2, 2, 66, 130]);
    }

    #[test]
    fn folding_batch_norms_keeps_the_outputs() {
        let device = Device::flex();
        let train_device = device.clone().autodiff();
        let net = ModelConfig::tiny().init(&train_device);
        // A few training-mode passes give the norms non-trivial running statistics.
        for seed in 0..3 {
            train_device.seed(seed);
            let x = Tensor::<4>::random(
                [2, 3, 32, 64],
                burn::tensor::Distribution::Normal(0.5, 2.0),
                &train_device,
            );
            let _ = net.forward(x, false);
        }
        let net = net.valid();
        device.seed(9);
        let x = Tensor::<4>::random([1, 3, 32, 64], burn::tensor::Distribution::Default, &device);
        let before = net.forward(x.clone(), false);
        let after = net.fold_batch_norms().forward(x, false);
        let diff = (before.semantic - after.semantic)
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 1e-3, "{diff}");
        let diff = (before.center - after.center)
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 1e-3, "{diff}");
    }

    #[test]
    fn untrained_center_heatmap_starts_near_one_percent() {
        let device = Device::flex();
        let net = ModelConfig::tiny().init(&device);
        let out = net.forward(Tensor::zeros([1, 3, 32, 64], &device), false);
        let mean = burn::tensor::activation::sigmoid(out.center)
            .mean()
            .into_scalar::<f32>();
        assert!((0.0..0.05).contains(&mean), "{mean}");
    }
}
