//! MobileNetV3-Large exactly as torchvision defines it (`torchvision.models.mobilenet_v3_large`,
//! Howard et al. 2019, "Searching for MobileNetV3"): the block table, channel rounding, SE with
//! hard sigmoid, hard-swish, BN eps 1e-3 / momentum 0.01. Only `features` is built (no
//! classifier); taps C2..C5 sit at output strides 4, 8, 16 and 32.

use super::layers::{Activation, BACKBONE_NORM, ConvBnAct, ConvSpec, SqueezeExcite};
use burn::module::Module;
use burn::tensor::{Device, Tensor};

/// One row of torchvision's `_mobilenet_v3_conf("mobilenet_v3_large")` table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockRow {
    pub in_channels: usize,
    pub kernel: usize,
    pub expanded: usize,
    pub out_channels: usize,
    pub squeeze_excite: bool,
    pub hard_swish: bool,
    pub stride: usize,
}

const fn row(i: usize, k: usize, e: usize, o: usize, se: bool, hs: bool, s: usize) -> BlockRow {
    BlockRow {
        in_channels: i,
        kernel: k,
        expanded: e,
        out_channels: o,
        squeeze_excite: se,
        hard_swish: hs,
        stride: s,
    }
}

/// The 15 inverted-residual blocks of MobileNetV3-Large at width 1.0 (features.1 ..= 15).
pub const LARGE_BLOCKS: [BlockRow; 15] = [
    row(16, 3, 16, 16, false, false, 1),
    row(16, 3, 64, 24, false, false, 2), // C2 after the next block (stride 4)
    row(24, 3, 72, 24, false, false, 1),
    row(24, 5, 72, 40, true, false, 2), // C3 after two more (stride 8)
    row(40, 5, 120, 40, true, false, 1),
    row(40, 5, 120, 40, true, false, 1),
    row(40, 3, 240, 80, false, true, 2), // C4 after five more (stride 16)
    row(80, 3, 200, 80, false, true, 1),
    row(80, 3, 184, 80, false, true, 1),
    row(80, 3, 184, 80, false, true, 1),
    row(80, 3, 480, 112, true, true, 1),
    row(112, 3, 672, 112, true, true, 1),
    row(112, 5, 672, 160, true, true, 2), // C5 after the last conv (stride 32)
    row(160, 5, 960, 160, true, true, 1),
    row(160, 5, 960, 160, true, true, 1),
];

/// Indices into `features` whose outputs are C2, C3, C4 (C5 is the last conv, features.16).
const TAPS: [usize; 3] = [3, 6, 12];

/// torchvision's `_make_divisible`: round to the nearest multiple of 8, never more than 10 %
/// below the unrounded value.
pub fn make_divisible(value: f64, divisor: usize) -> usize {
    let d = divisor as f64;
    let mut rounded = (((value + d / 2.0) as usize) / divisor * divisor).max(divisor);
    if (rounded as f64) < 0.9 * value {
        rounded += divisor;
    }
    rounded
}

/// The block table at a width multiplier (torchvision's `InvertedResidualConfig.adjust_channels`).
pub fn scaled_blocks(width: f64) -> Vec<BlockRow> {
    let adjust = |c: usize| make_divisible(c as f64 * width, 8);
    LARGE_BLOCKS
        .iter()
        .map(|r| BlockRow {
            in_channels: adjust(r.in_channels),
            expanded: adjust(r.expanded),
            out_channels: adjust(r.out_channels),
            ..*r
        })
        .collect()
}

/// Channel counts of the taps C2, C3, C4, C5 at a width multiplier.
pub fn tap_channels(width: f64) -> [usize; 4] {
    let blocks = scaled_blocks(width);
    [
        blocks[TAPS[0] - 1].out_channels,
        blocks[TAPS[1] - 1].out_channels,
        blocks[TAPS[2] - 1].out_channels,
        6 * blocks[14].out_channels,
    ]
}

/// torchvision's `InvertedResidual`: optional 1x1 expansion, depthwise kxk, optional SE, 1x1
/// linear projection, residual when shape is kept.
#[derive(Module, Debug)]
pub struct InvertedResidual {
    pub expand: Option<ConvBnAct>,
    pub depthwise: ConvBnAct,
    pub squeeze_excite: Option<SqueezeExcite>,
    pub project: ConvBnAct,
    pub residual: bool,
}

impl InvertedResidual {
    pub fn new(r: &BlockRow, device: &Device) -> Self {
        let act = if r.hard_swish {
            Activation::HardSwish
        } else {
            Activation::Relu
        };
        let spec = |i, o, k| ConvSpec::new(i, o, k).activation(act).norm(BACKBONE_NORM);
        Self {
            expand: (r.expanded != r.in_channels)
                .then(|| spec(r.in_channels, r.expanded, 1).init(device)),
            depthwise: spec(r.expanded, r.expanded, r.kernel)
                .stride(r.stride)
                .depthwise()
                .init(device),
            squeeze_excite: r.squeeze_excite.then(|| {
                SqueezeExcite::new(
                    r.expanded,
                    make_divisible(r.expanded as f64 / 4.0, 8),
                    device,
                )
            }),
            project: spec(r.expanded, r.out_channels, 1)
                .activation(Activation::Identity)
                .init(device),
            residual: r.stride == 1 && r.in_channels == r.out_channels,
        }
    }

    pub fn fold(self) -> Self {
        Self {
            expand: self.expand.map(ConvBnAct::fold),
            depthwise: self.depthwise.fold(),
            project: self.project.fold(),
            ..self
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut y = match &self.expand {
            Some(e) => e.forward(x.clone()),
            None => x.clone(),
        };
        y = self.depthwise.forward(y);
        if let Some(se) = &self.squeeze_excite {
            y = se.forward(y);
        }
        y = self.project.forward(y);
        if self.residual { y + x } else { y }
    }
}

/// `mobilenet_v3_large().features`: stem (features.0), 15 blocks (features.1..=15), last 1x1
/// conv to 960 channels (features.16).
#[derive(Module, Debug)]
pub struct MobileNetV3 {
    pub stem: ConvBnAct,
    pub blocks: Vec<InvertedResidual>,
    pub last: ConvBnAct,
}

/// The four taps.
#[derive(Clone, Debug)]
pub struct Features {
    pub c2: Tensor<4>,
    pub c3: Tensor<4>,
    pub c4: Tensor<4>,
    pub c5: Tensor<4>,
}

impl MobileNetV3 {
    pub fn new(width: f64, device: &Device) -> Self {
        let blocks = scaled_blocks(width);
        let stem_out = blocks[0].in_channels;
        let last_in = blocks[14].out_channels;
        Self {
            stem: ConvSpec::new(3, stem_out, 3)
                .stride(2)
                .activation(Activation::HardSwish)
                .norm(BACKBONE_NORM)
                .init(device),
            blocks: blocks
                .iter()
                .map(|r| InvertedResidual::new(r, device))
                .collect(),
            last: ConvSpec::new(last_in, 6 * last_in, 1)
                .activation(Activation::HardSwish)
                .norm(BACKBONE_NORM)
                .init(device),
        }
    }

    pub fn fold(self) -> Self {
        Self {
            stem: self.stem.fold(),
            blocks: self
                .blocks
                .into_iter()
                .map(InvertedResidual::fold)
                .collect(),
            last: self.last.fold(),
        }
    }

    pub fn forward(&self, image: Tensor<4>) -> Features {
        let mut x = self.stem.forward(image);
        let mut taps = Vec::with_capacity(3);
        for (i, block) in self.blocks.iter().enumerate() {
            x = block.forward(x);
            if TAPS.contains(&(i + 1)) {
                taps.push(x.clone());
            }
        }
        let c5 = self.last.forward(x);
        let [c2, c3, c4]: [Tensor<4>; 3] = taps.try_into().expect("three taps in the table");
        Features { c2, c3, c4, c5 }
    }
}
