//! The decoders on top of the backbone.
//!
//! Semantic path (design section 2): ASPP on C5 (torchvision's DeepLabV3 `ASPP`, Chen et al.
//! 2017: a plain, not depthwise-separable, ASPP, which is where most of the reference's 11.2 M
//! parameters sit), an FPN (Lin et al. 2017) top-down pathway P5 -> P2 with 1x1 laterals, and a
//! light semantic head of depthwise-separable convs on P2; an auxiliary head on P3 for training.
//!
//! Instance tower: LRASPP-Lite on C4 (torchvision's LRASPP branch pair: 1x1 conv, gated by a
//! global-pool sigmoid), a MiniContext of dilated depthwise-separable convs, x2 upsampling to
//! stride 8, concatenation with a 1x1 projection of C3, a DSConv, ECA attention, then the center
//! heatmap head (1 channel, bias -4.6 so the initial sigmoid is 0.01, the RetinaNet prior) and
//! the offset head (2 channels), both at stride 8 (Panoptic-DeepLab, Cheng et al. 2020).
//! Convolutions in the heads are depthwise-separable where they run at stride 4 or 8: the
//! reference leaves their form open, and full 3x3 convs at stride 4 would triple the forward cost.

use super::layers::{ConvBnAct, ConvSpec, DsConv, Eca, pointwise_conv, resize_bilinear};
use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::{Dropout, DropoutConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::{Device, Tensor};

/// torchvision's DeepLabV3 ASPP: 1x1 branch, three 3x3 atrous branches, image pooling, 1x1
/// projection with dropout 0.5.
#[derive(Module, Debug)]
pub struct Aspp {
    pub branch_1x1: ConvBnAct,
    pub atrous: Vec<ConvBnAct>,
    pub pooling: ConvBnAct,
    pub project: ConvBnAct,
    pub dropout: Dropout,
}

impl Aspp {
    pub fn new(in_channels: usize, channels: usize, rates: &[usize], device: &Device) -> Self {
        Self {
            branch_1x1: ConvSpec::new(in_channels, channels, 1).init(device),
            atrous: rates
                .iter()
                .map(|&r| {
                    ConvSpec::new(in_channels, channels, 3)
                        .dilation(r)
                        .init(device)
                })
                .collect(),
            pooling: ConvSpec::new(in_channels, channels, 1).init(device),
            project: ConvSpec::new((rates.len() + 2) * channels, channels, 1).init(device),
            dropout: DropoutConfig::new(0.5).init(),
        }
    }

    pub fn fold(self) -> Self {
        Self {
            branch_1x1: self.branch_1x1.fold(),
            atrous: self.atrous.into_iter().map(ConvBnAct::fold).collect(),
            pooling: self.pooling.fold(),
            project: self.project.fold(),
            dropout: self.dropout,
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = x.dims();
        let mut branches = vec![self.branch_1x1.forward(x.clone())];
        branches.extend(self.atrous.iter().map(|b| b.forward(x.clone())));
        let pooled = self.pooling.forward(adaptive_avg_pool2d(x, [1, 1]));
        branches.push(pooled.expand([-1, -1, h as i64, w as i64]));
        self.dropout
            .forward(self.project.forward(Tensor::cat(branches, 1)))
    }
}

/// FPN over (C2, C3, C4, ASPP(C5)) and the semantic + auxiliary heads.
#[derive(Module, Debug)]
pub struct SemanticPath {
    pub aspp: Aspp,
    /// 1x1 laterals for C2, C3, C4 and the ASPP output.
    pub laterals: Vec<ConvBnAct>,
    /// Smoothing after the top-down sum, on P2 and P3 (P4 and P5 feed only the pathway).
    pub smooth_p2: DsConv,
    pub smooth_p3: DsConv,
    pub head: Vec<DsConv>,
    pub classifier: Conv2d,
    pub aux_head: DsConv,
    pub aux_classifier: Conv2d,
}

/// Semantic logits at stride 4 and (training only) auxiliary logits at stride 8.
pub struct SemanticOut {
    pub logits: Tensor<4>,
    pub aux_logits: Option<Tensor<4>>,
}

impl SemanticPath {
    pub fn new(
        taps: [usize; 4],
        aspp_channels: usize,
        aspp_rates: &[usize],
        fpn_channels: usize,
        head_blocks: usize,
        classes: usize,
        device: &Device,
    ) -> Self {
        let lateral_in = [taps[0], taps[1], taps[2], aspp_channels];
        Self {
            aspp: Aspp::new(taps[3], aspp_channels, aspp_rates, device),
            laterals: lateral_in
                .iter()
                .map(|&c| ConvSpec::new(c, fpn_channels, 1).init(device))
                .collect(),
            smooth_p2: DsConv::new(fpn_channels, fpn_channels, 1, device),
            smooth_p3: DsConv::new(fpn_channels, fpn_channels, 1, device),
            head: (0..head_blocks)
                .map(|_| DsConv::new(fpn_channels, fpn_channels, 1, device))
                .collect(),
            classifier: pointwise_conv(fpn_channels, classes, device),
            aux_head: DsConv::new(fpn_channels, fpn_channels, 1, device),
            aux_classifier: pointwise_conv(fpn_channels, classes, device),
        }
    }

    pub fn fold(self) -> Self {
        Self {
            aspp: self.aspp.fold(),
            laterals: self.laterals.into_iter().map(ConvBnAct::fold).collect(),
            smooth_p2: self.smooth_p2.fold(),
            smooth_p3: self.smooth_p3.fold(),
            head: self.head.into_iter().map(DsConv::fold).collect(),
            aux_head: self.aux_head.fold(),
            ..self
        }
    }

    pub fn forward(
        &self,
        c2: Tensor<4>,
        c3: Tensor<4>,
        c4: Tensor<4>,
        c5: Tensor<4>,
        with_aux: bool,
    ) -> SemanticOut {
        let top_down = |coarse: Tensor<4>, lateral: Tensor<4>| {
            let [_, _, h, w] = lateral.dims();
            lateral + resize_bilinear(coarse, h, w)
        };
        let p5 = self.laterals[3].forward(self.aspp.forward(c5));
        let p4 = top_down(p5, self.laterals[2].forward(c4));
        let p3 = top_down(p4, self.laterals[1].forward(c3));
        let p2 = top_down(p3.clone(), self.laterals[0].forward(c2));
        let mut x = self.smooth_p2.forward(p2);
        for block in &self.head {
            x = block.forward(x);
        }
        let logits = self.classifier.forward(x);
        // The auxiliary head only regularises training; inference skips it.
        let aux_logits = with_aux.then(|| {
            self.aux_classifier
                .forward(self.aux_head.forward(self.smooth_p3.forward(p3)))
        });
        SemanticOut { logits, aux_logits }
    }
}

/// torchvision's LRASPP branch pair on one feature map: a 1x1 conv + BN + ReLU, gated by a
/// sigmoid of a 1x1 conv of the global average.
#[derive(Module, Debug)]
pub struct LrAsppLite {
    pub cbr: ConvBnAct,
    pub scale: Conv2d,
}

impl LrAsppLite {
    pub fn new(in_channels: usize, channels: usize, device: &Device) -> Self {
        Self {
            cbr: ConvSpec::new(in_channels, channels, 1).init(device),
            scale: pointwise_conv(in_channels, channels, device),
        }
    }

    pub fn fold(self) -> Self {
        Self {
            cbr: self.cbr.fold(),
            scale: self.scale,
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let gate = sigmoid(self.scale.forward(adaptive_avg_pool2d(x.clone(), [1, 1])));
        self.cbr.forward(x) * gate
    }
}

/// Center heatmap and offsets at stride 8.
pub struct InstanceOut {
    pub center_logits: Tensor<4>,
    pub offsets: Tensor<4>,
}

#[derive(Module, Debug)]
pub struct InstanceTower {
    pub lraspp: LrAsppLite,
    /// Dilated depthwise-separable convs with residual sums, widening the receptive field at
    /// stride 16 cheaply so that a center can collect evidence from a whole car.
    pub context: Vec<DsConv>,
    pub project_c3: ConvBnAct,
    pub fuse: DsConv,
    pub eca: Eca,
    pub center_tower: DsConv,
    pub center: Conv2d,
    pub offset_tower: DsConv,
    pub offset: Conv2d,
}

impl InstanceTower {
    pub fn new(
        c3: usize,
        c4: usize,
        channels: usize,
        projector_channels: usize,
        context_dilations: &[usize],
        head_channels: usize,
        device: &Device,
    ) -> Self {
        let mut center = pointwise_conv(head_channels, 1, device);
        // Bias -4.6: sigmoid(-4.6) = 0.01, so the untrained heatmap predicts "no center"
        // almost everywhere and the positive-weighted BCE does not start with a huge loss.
        center.bias = center
            .bias
            .map(|b| Param::from_tensor(b.val().zeros_like().add_scalar(-4.6)));
        Self {
            lraspp: LrAsppLite::new(c4, channels, device),
            context: context_dilations
                .iter()
                .map(|&d| DsConv::new(channels, channels, d, device))
                .collect(),
            project_c3: ConvSpec::new(c3, projector_channels, 1).init(device),
            fuse: DsConv::new(channels + projector_channels, channels, 1, device),
            eca: Eca::new(device),
            center_tower: DsConv::new(channels, head_channels, 1, device),
            center,
            offset_tower: DsConv::new(channels, head_channels, 1, device),
            offset: pointwise_conv(head_channels, 2, device),
        }
    }

    pub fn fold(self) -> Self {
        Self {
            lraspp: self.lraspp.fold(),
            context: self.context.into_iter().map(DsConv::fold).collect(),
            project_c3: self.project_c3.fold(),
            fuse: self.fuse.fold(),
            center_tower: self.center_tower.fold(),
            offset_tower: self.offset_tower.fold(),
            ..self
        }
    }

    pub fn forward(&self, c3: Tensor<4>, c4: Tensor<4>) -> InstanceOut {
        let mut x = self.lraspp.forward(c4);
        for block in &self.context {
            x = x.clone() + block.forward(x);
        }
        let [_, _, h, w] = c3.dims();
        let x = Tensor::cat(
            vec![resize_bilinear(x, h, w), self.project_c3.forward(c3)],
            1,
        );
        let x = self.eca.forward(self.fuse.forward(x));
        InstanceOut {
            center_logits: self.center.forward(self.center_tower.forward(x.clone())),
            offsets: self.offset.forward(self.offset_tower.forward(x)),
        }
    }
}
