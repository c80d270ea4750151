//! The forecaster's losses (design.md section 4: Dice + Focal on the masks) and the
//! calibration loss of the confidence head.
//!
//! * Soft Dice (Milletari et al. 2016) per future step and class over the whole batch ("batch
//!   Dice", as nnU-Net uses for small structures), `1 - 2 Σ p y / (Σ p + Σ y)`, averaged over
//!   steps and classes. Dice per sample and step instead (with the usual +1 smoothing)
//!   rewards predicting nothing for every small or uncertain object: a misplaced 3-pixel
//!   person scores 1 - 1/7 while an empty forecast scores 1 - 1/4, and training on the
//!   simulator's 64x128 masks faded every forecast to nothing within a few hundred steps.
//! * Focal loss (Lin et al. 2017) with `alpha` and `gamma` from the config, averaged over
//!   pixels (the segmentation form). RetinaNet's division by the number of positives instead
//!   made it the dominant term on masks covering a few percent of the image: it hedges every
//!   uncertain pixel below 0.5, and validation IoU at the 0.5 threshold fell from 0.15 to 0.10
//!   after 150 steps on the simulator's sequences. As a per-pixel mean it keeps Dice in charge
//!   of the mask's shape and adds a gentle push toward calibrated probabilities.
//! * Calibration: binary cross-entropy between the confidence c and whether the thresholded
//!   prediction is right at that pixel: target 1 when, for every class, `p > 0.5` agrees with
//!   the truth. The target is computed from the prediction with its gradient stopped, so this
//!   term trains the confidence head only. A confidence trained this way estimates the
//!   probability that the pixel's forecast is correct, which is what the reliability diagram
//!   and the expected calibration error check.
//! * Motion (where the data has instance values, `gen-seq --instances`): the smooth L1 loss
//!   (transition `motion_beta` pixels) between the decoder's backward flow and each thing's true centroid shift
//!   (`SeqData::motion_target`), every thing weighted alike. It supervises the flow directly,
//!   where the mask losses reach it only through the warp's local derivative.

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    #[serde(default = "one")]
    pub dice_weight: f64,
    #[serde(default = "one")]
    pub focal_weight: f64,
    /// Focal weight of positive pixels. 0.5 weighs both terms alike; RetinaNet's 0.25
    /// down-weights positives, which on masks covering a few percent of the image slowed
    /// learning markedly (moving-squares test: IoU 0.34 instead of 0.65 after 400 steps).
    #[serde(default = "d_alpha")]
    pub focal_alpha: f64,
    /// Focal focusing exponent (RetinaNet: 2).
    #[serde(default = "d_gamma")]
    pub focal_gamma: f64,
    #[serde(default = "d_cal")]
    pub calibration_weight: f64,
    /// Weight of the motion loss (pixels of flow error); 0 or data without instance values:
    /// off.
    #[serde(default)]
    pub motion_weight: f64,
    /// Where the motion loss turns from quadratic to linear (pixels; smooth L1's beta).
    /// Below it the loss is a squared error, whose minimiser is the mean of the motions a
    /// thing may have; above it the absolute error, whose minimiser is their median. A person
    /// who may stand or walk on averages to a drift that is wrong either way; the median picks
    /// the likelier one, which is what IoU rewards.
    #[serde(default = "one")]
    pub motion_beta: f64,
    /// Things smaller than this many pixels (in the truth frame) carry no motion target. At
    /// 128 x 64 most things are far people of a few pixels whose centroid shifts are
    /// rounding noise (on 64 fixed-camera sequences: median area 4 pixels, median shift
    /// 0.47 px; things under 10 pixels are 73 % of the things and 12 % of their pixels), and
    /// with every thing weighted alike they are most of the motion loss. 1: every thing.
    #[serde(default = "d_min_area")]
    pub motion_min_area: usize,
    /// What the mask losses (Dice, focal) train in the mask decoder's warp `σ(g)·warp(y, f)`:
    /// `flow-and-gates` (both, through the warp's straight-through gradient), `gates` (the
    /// fade gates; the flow answers to the motion loss alone) or `none` (the forecast is the
    /// motion loss's flow applied to the frame, with the gates as initialised). Trained
    /// jointly, the mask losses used the warp to hedge (pulling pixels from wherever lowers
    /// Dice on this batch) and the motion loss rose from its zero-flow value (0.35 to 0.70
    /// within 400 steps at lr 3e-4) instead of falling. Anything but `flow-and-gates` needs
    /// `motion_weight` > 0 and training data with instance values.
    #[serde(default)]
    pub mask_gradient: MaskGradient,
}

/// See [`LossConfig::mask_gradient`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MaskGradient {
    #[default]
    FlowAndGates,
    Gates,
    None,
}

fn one() -> f64 {
    1.0
}
fn d_alpha() -> f64 {
    0.5
}
fn d_gamma() -> f64 {
    2.0
}
fn d_cal() -> f64 {
    0.5
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            dice_weight: one(),
            focal_weight: one(),
            focal_alpha: d_alpha(),
            focal_gamma: d_gamma(),
            calibration_weight: d_cal(),
            motion_weight: 0.0,
            motion_beta: one(),
            motion_min_area: d_min_area(),
            mask_gradient: MaskGradient::default(),
        }
    }
}

fn d_min_area() -> usize {
    1
}

/// Drops the motion targets of things smaller than `min_area` pixels: a target pixel's weight
/// is 1 / its thing's area ([`crate::data::SeqData::motion_target`]).
pub fn drop_small_things(weight: &mut [f32], min_area: usize) {
    let largest = 1.0 / min_area.max(1) as f32;
    for w in weight.iter_mut() {
        if *w > largest * (1.0 + 1e-4) {
            *w = 0.0;
        }
    }
}

impl LossConfig {
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("loss.dice_weight", self.dice_weight),
            ("loss.focal_weight", self.focal_weight),
            ("loss.focal_gamma", self.focal_gamma),
            ("loss.calibration_weight", self.calibration_weight),
            ("loss.motion_weight", self.motion_weight),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(self.motion_beta.is_finite() && self.motion_beta > 0.0) {
            return Err(format!(
                "loss.motion_beta must be finite and > 0, got {}",
                self.motion_beta
            ));
        }
        if !(0.0..=1.0).contains(&self.focal_alpha) {
            return Err(format!(
                "loss.focal_alpha must be in [0, 1], got {}",
                self.focal_alpha
            ));
        }
        if self.mask_gradient != MaskGradient::FlowAndGates && self.motion_weight == 0.0 {
            return Err(format!(
                "loss.mask_gradient = {:?} needs loss.motion_weight > 0: nothing would train the flow",
                self.mask_gradient
            ));
        }
        if self.dice_weight + self.focal_weight == 0.0 {
            return Err("loss: dice_weight and focal_weight cannot both be 0".into());
        }
        Ok(())
    }
}

/// The weighted total and each unweighted term.
pub struct LossTerms {
    pub total: Tensor<1>,
    pub dice: Tensor<1>,
    pub focal: Tensor<1>,
    pub calibration: Tensor<1>,
    /// Zero without motion targets.
    pub motion: Tensor<1>,
}

const EPS: f64 = 1e-6;

/// Batch soft Dice loss of [N, P] rows (one row per step and class, the batch's pixels
/// concatenated), averaged over rows; a row with nothing predicted and nothing there is 0.
pub fn dice_loss(p: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    let inter = (p.clone() * y.clone()).sum_dim(1);
    let total = p.sum_dim(1) + y.sum_dim(1);
    let dice = (inter * 2.0 + EPS) / (total + EPS);
    (-dice + 1.0).mean()
}

/// Focal loss on probabilities, averaged over elements.
pub fn focal_loss<const D: usize>(p: Tensor<D>, y: Tensor<D>, alpha: f64, gamma: f64) -> Tensor<1> {
    let p = p.clamp(EPS, 1.0 - EPS);
    let pos = y.clone() * (-p.clone() + 1.0).powf_scalar(gamma) * p.clone().log() * alpha;
    let neg = (-y + 1.0) * p.clone().powf_scalar(gamma) * (-p + 1.0).log() * (1.0 - alpha);
    -(pos + neg).mean()
}

/// Smooth L1 loss (Fast R-CNN's, transition at `beta` pixels: `0.5 e² / beta` below, `e -
/// 0.5 beta` above; beta 1 is Huber's delta 1) of a flow [B, K, 2, H, W] against its target,
/// weighted per pixel by `weight` [B, K, 1, H, W] and normalised by the total weight.
pub fn motion_loss(flow: Tensor<5>, target: Tensor<5>, weight: Tensor<5>, beta: f64) -> Tensor<1> {
    let e = (flow - target).abs();
    let smooth =
        e.clone().clamp_max(beta).powi_scalar(2) * (0.5 / beta) + (e - beta).clamp_min(0.0);
    let per_pixel = smooth.sum_dim(2);
    (per_pixel * weight.clone()).sum() / (weight.sum() + EPS)
}

/// Binary cross-entropy on probabilities, averaged.
pub fn bce<const D: usize>(p: Tensor<D>, target: Tensor<D>) -> Tensor<1> {
    let p = p.clamp(EPS, 1.0 - EPS);
    -(target.clone() * p.clone().log() + (-target + 1.0) * (-p + 1.0).log()).mean()
}

/// Whether the thresholded prediction is right at each pixel for every class: [B, K, 1, H, W]
/// of 0/1 from masks [B, K, C, H, W]. No gradient flows through it.
pub fn correctness(p: Tensor<5>, y: Tensor<5>) -> Tensor<5> {
    let pb = p.detach().greater_elem(0.5).float();
    let yb = y.greater_elem(0.5).float();
    -(pb - yb).abs().max_dim(2) + 1.0
}

/// The motion part of a step's loss: the rollout's flows [B, K, 2, H, W], their targets and
/// weights (see [`motion_loss`]).
pub struct MotionTerms {
    pub flow: Tensor<5>,
    pub target: Tensor<5>,
    pub weight: Tensor<5>,
}

/// Masks [B, K, C, H, W] and confidence [B, K, 1, H, W] against the truth [B, K, C, H, W].
pub fn forecast_loss(
    masks: Tensor<5>,
    confidence: Tensor<5>,
    truth: Tensor<5>,
    motion: Option<MotionTerms>,
    cfg: &LossConfig,
) -> LossTerms {
    let [b, k, c, h, w] = masks.dims();
    // [B, K, C, H, W] -> [K, C, B, H, W]: one row per step and class over the batch.
    let rows = |t: Tensor<5>| t.permute([1, 2, 0, 3, 4]).reshape([k * c, b * h * w]);
    let dice = dice_loss(rows(masks.clone()), rows(truth.clone()));
    let focal = focal_loss(
        masks.clone(),
        truth.clone(),
        cfg.focal_alpha,
        cfg.focal_gamma,
    );
    let device = masks.device();
    let calibration = bce(confidence, correctness(masks, truth));
    let motion = match motion {
        Some(m) if cfg.motion_weight > 0.0 => {
            motion_loss(m.flow, m.target, m.weight, cfg.motion_beta)
        }
        _ => Tensor::zeros([1], &device),
    };
    let total = dice.clone() * cfg.dice_weight
        + focal.clone() * cfg.focal_weight
        + calibration.clone() * cfg.calibration_weight
        + motion.clone() * cfg.motion_weight;
    LossTerms {
        total,
        dice,
        focal,
        calibration,
        motion,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn small_things_lose_their_motion_targets() {
        // Pixels of things of 2, 10 and 40 pixels, and nothing.
        let mut w = vec![0.5, 0.1, 0.025, 0.0];
        drop_small_things(&mut w, 10);
        assert_eq!(w, vec![0.0, 0.1, 0.025, 0.0]);
        drop_small_things(&mut w, 1);
        assert_eq!(w, vec![0.0, 0.1, 0.025, 0.0]);
    }

    fn t<const D: usize>(v: Vec<f32>, shape: [usize; D]) -> Tensor<D> {
        Tensor::from_data(TensorData::new(v, shape), &Device::flex())
    }
    fn scalar(x: Tensor<1>) -> f64 {
        x.into_scalar::<f32>() as f64
    }

    #[test]
    fn dice_is_zero_for_a_perfect_mask_and_empty_rows_cost_nothing() {
        let y = t(vec![1.0, 1.0, 0.0, 0.0], [1, 4]);
        assert!(scalar(dice_loss(y.clone(), y.clone())).abs() < 1e-6);
        // p = 0.5 everywhere: 1 - 2 * 1 / (2 + 2) = 0.5.
        let p = t(vec![0.5; 4], [1, 4]);
        assert!((scalar(dice_loss(p, y.clone())) - 0.5).abs() < 1e-6);
        // Nothing predicted where nothing is: no loss; nothing predicted where something is:
        // the full loss, however small the thing.
        let z = t(vec![0.0; 4], [1, 4]);
        assert!(scalar(dice_loss(z.clone(), z.clone())).abs() < 1e-6);
        assert!((scalar(dice_loss(z, y)) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn focal_matches_the_formula_on_two_pixels() {
        // One positive at p = 0.8, one negative at p = 0.3; alpha 0.25, gamma 2; two pixels.
        let p = t(vec![0.8, 0.3], [2]);
        let y = t(vec![1.0, 0.0], [2]);
        let want =
            -(0.25 * 0.2f64.powi(2) * 0.8f64.ln() + 0.75 * 0.3f64.powi(2) * 0.7f64.ln()) / 2.0;
        let got = scalar(focal_loss(p, y, 0.25, 2.0));
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }

    #[test]
    fn motion_loss_is_huber_weighted_by_pixel() {
        // One sample, one step, two pixels: errors (0.5, 0) and (3, -2); weights 1 and 3.
        let flow = t(vec![0.5, 3.0, 0.0, -2.0], [1, 1, 2, 1, 2]);
        let target = t(vec![0.0; 4], [1, 1, 2, 1, 2]);
        let weight = t(vec![1.0, 3.0], [1, 1, 1, 1, 2]);
        let first = 0.5 * 0.25;
        let second = (0.5 + 2.0) + (0.5 + 1.0);
        let want = (first + 3.0 * second) / 4.0;
        let got = scalar(motion_loss(
            flow.clone(),
            target.clone(),
            weight.clone(),
            1.0,
        ));
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        // At beta 0.1 every error here is in the L1 part: |e| - 0.05.
        let want = ((0.5 - 0.05) + 3.0 * ((3.0 - 0.05) + (2.0 - 0.05))) / 4.0;
        let got = scalar(motion_loss(flow.clone(), target.clone(), weight, 0.1));
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        // No weight anywhere: nothing to learn from, no loss.
        let none = t(vec![0.0; 2], [1, 1, 1, 1, 2]);
        assert!(scalar(motion_loss(flow, target, none, 1.0)).abs() < 1e-6);
    }

    #[test]
    fn calibration_target_is_whether_every_class_is_right() {
        // Two classes, two pixels: pixel 0 right in both, pixel 1 wrong in class 1.
        let p = t(vec![0.9, 0.1, 0.2, 0.7], [1, 1, 2, 1, 2]);
        let y = t(vec![1.0, 0.0, 0.0, 0.0], [1, 1, 2, 1, 2]);
        let c = correctness(p, y).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(c, vec![1.0, 0.0]);
    }
}
