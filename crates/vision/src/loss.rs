//! The panoptic losses with the design's weights (design.md section 2): semantic cross-entropy
//! with label smoothing 0.05 and ignore label 255; the auxiliary P3 head's cross-entropy at
//! weight 0.2; center heatmap BCE-with-logits with pos_weight 2 (at weight 200 by default, the
//! design's; `configs/perception.toml` uses 10, see there why); offset Smooth-L1 on thing
//! pixels, offsets divided by 20, at weight 0.01 (the design's defaults; `configs/perception.toml`
//! uses Panoptic-DeepLab's effective strength instead, see there why). Each term is kept for
//! logging.

use crate::model::NetOutput;
use burn::tensor::activation::{log_sigmoid, log_softmax};
use burn::tensor::{Int, Tensor};
use serde::{Deserialize, Serialize};

/// Loss weights and constants. Defaults are the design's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    /// Label smoothing of the semantic cross-entropy.
    #[serde(default = "d_smoothing")]
    pub label_smoothing: f64,
    /// Fraction of each image's pixels, the hardest first, that the semantic cross-entropy
    /// averages over (deeplab2's `top_k_percent_pixels`; Panoptic-DeepLab uses 0.2). 1 averages
    /// over every valid pixel, the design's plain cross-entropy.
    #[serde(default = "d_top_k")]
    pub semantic_top_k: f64,
    /// Weight of the auxiliary (P3) semantic cross-entropy.
    #[serde(default = "d_aux")]
    pub aux_weight: f64,
    /// Weight of the center-heatmap BCE.
    #[serde(default = "d_center")]
    pub center_weight: f64,
    /// BCE positive weight for center pixels.
    #[serde(default = "d_pos")]
    pub center_pos_weight: f64,
    /// Weight of the offset Smooth-L1.
    #[serde(default = "d_offset")]
    pub offset_weight: f64,
    /// Offsets are regressed divided by this many pixels.
    #[serde(default = "d_offset_scale")]
    pub offset_scale: f64,
    /// Smooth-L1's beta for the offsets, in the scaled units (quadratic below it, linear above).
    #[serde(default = "d_offset_beta")]
    pub offset_beta: f64,
}

fn d_smoothing() -> f64 {
    0.05
}
fn d_top_k() -> f64 {
    1.0
}
fn d_aux() -> f64 {
    0.2
}
fn d_center() -> f64 {
    200.0
}
fn d_pos() -> f64 {
    2.0
}
fn d_offset() -> f64 {
    0.01
}
fn d_offset_scale() -> f64 {
    20.0
}
fn d_offset_beta() -> f64 {
    1.0
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            label_smoothing: d_smoothing(),
            semantic_top_k: d_top_k(),
            aux_weight: d_aux(),
            center_weight: d_center(),
            center_pos_weight: d_pos(),
            offset_weight: d_offset(),
            offset_scale: d_offset_scale(),
            offset_beta: d_offset_beta(),
        }
    }
}

/// Batch targets as tensors.
pub struct TargetTensors {
    /// [B, H, W] train ids, 255 ignored.
    pub semantic: Tensor<3, Int>,
    /// [B, 1, H, W] heatmap in [0, 1].
    pub center: Tensor<4>,
    /// [B, 2, H, W] offsets in pixels.
    pub offsets: Tensor<4>,
    /// [B, 1, H, W] 1 on thing pixels.
    pub thing_mask: Tensor<4>,
}

/// The weighted total and each unweighted term.
pub struct LossTerms {
    pub total: Tensor<1>,
    pub semantic: Tensor<1>,
    pub aux: Option<Tensor<1>>,
    pub center: Tensor<1>,
    pub offset: Tensor<1>,
}

/// Cross-entropy with label smoothing over valid pixels, as PyTorch's
/// `F.cross_entropy(..., ignore_index=255, label_smoothing=eps)`: (1 - eps) * NLL + eps * mean
/// over classes of -log p, averaged over non-ignored pixels.
pub fn cross_entropy(logits: Tensor<4>, target: Tensor<3, Int>, smoothing: f64) -> Tensor<1> {
    let (per_pixel, valid) = cross_entropy_per_pixel(logits, target, smoothing);
    let count = valid.clone().sum().clamp_min(1.0);
    (per_pixel * valid).sum() / count
}

/// Per-pixel smoothed cross-entropy [B, 1, H, W] and the valid-pixel mask (1 off the ignore
/// label).
fn cross_entropy_per_pixel(
    logits: Tensor<4>,
    target: Tensor<3, Int>,
    smoothing: f64,
) -> (Tensor<4>, Tensor<4>) {
    let valid = target
        .clone()
        .not_equal_elem(255)
        .float()
        .unsqueeze_dim::<4>(1);
    let safe = target.clone().mask_fill(target.equal_elem(255), 0);
    let logp = log_softmax(logits, 1);
    let nll = -logp.clone().gather(1, safe.unsqueeze_dim::<4>(1));
    let uniform = -logp.mean_dim(1);
    (nll * (1.0 - smoothing) + uniform * smoothing, valid)
}

/// The cross-entropy of [`cross_entropy`] averaged over each image's `top_k` fraction of
/// hardest pixels (deeplab2's hard-pixel mining, after Wu et al. 2016's bootstrapped
/// cross-entropy): thin and rare classes, which plain averaging drowns in road and sky, keep
/// their share of the gradient. Ignored pixels never count; `top_k >= 1` is plain averaging.
pub fn cross_entropy_hardest(
    logits: Tensor<4>,
    target: Tensor<3, Int>,
    smoothing: f64,
    top_k: f64,
) -> Tensor<1> {
    if top_k >= 1.0 {
        return cross_entropy(logits, target, smoothing);
    }
    let [batch, _, height, width] = logits.dims();
    let (per_pixel, valid) = cross_entropy_per_pixel(logits, target, smoothing);
    let pixels = height * width;
    let k = ((top_k * pixels as f64).ceil() as usize).clamp(1, pixels);
    // Smoothed cross-entropy is positive on every valid pixel, so the zeros of ignored pixels
    // enter the top k only when an image has fewer than k valid pixels; they are not counted.
    let hardest = (per_pixel * valid).reshape([batch, pixels]).topk(k, 1);
    let counted = hardest
        .clone()
        .greater_elem(0.0)
        .float()
        .sum()
        .clamp_min(1.0);
    hardest.sum() / counted
}

/// BCE with logits and a positive weight, PyTorch's formula:
/// (1 - y) x + (1 + (w - 1) y) softplus(-x), averaged over pixels.
pub fn bce_with_logits(logits: Tensor<4>, target: Tensor<4>, pos_weight: f64) -> Tensor<1> {
    let weight = target.clone() * (pos_weight - 1.0) + 1.0;
    let loss = (-target + 1.0) * logits.clone() - weight * log_sigmoid(logits);
    loss.mean()
}

/// Smooth-L1 averaged over masked elements, PyTorch's `smooth_l1_loss(beta)`: d^2 / (2 beta)
/// below beta, d - beta / 2 above; with c = min(|d|, beta), c (|d| - c / 2) / beta.
pub fn masked_smooth_l1(
    pred: Tensor<4>,
    target: Tensor<4>,
    mask: Tensor<4>,
    beta: f64,
) -> Tensor<1> {
    let d = (pred - target).abs();
    let c = d.clone().clamp_max(beta);
    let per = c.clone() * (d - c * 0.5) / beta;
    let [_, channels, _, _] = per.dims();
    let count = (mask.clone().sum() * channels as f64).clamp_min(1.0);
    (per * mask).sum() / count
}

pub fn panoptic_loss(out: &NetOutput, t: &TargetTensors, cfg: &LossConfig) -> LossTerms {
    let semantic = cross_entropy_hardest(
        out.semantic.clone(),
        t.semantic.clone(),
        cfg.label_smoothing,
        cfg.semantic_top_k,
    );
    let aux = out
        .aux
        .clone()
        .map(|a| cross_entropy(a, t.semantic.clone(), cfg.label_smoothing));
    let center = bce_with_logits(out.center.clone(), t.center.clone(), cfg.center_pos_weight);
    let offset = masked_smooth_l1(
        out.offsets.clone(),
        t.offsets.clone() / cfg.offset_scale,
        t.thing_mask.clone(),
        cfg.offset_beta,
    );
    let mut total =
        semantic.clone() + center.clone() * cfg.center_weight + offset.clone() * cfg.offset_weight;
    if let Some(a) = &aux {
        total = total + a.clone() * cfg.aux_weight;
    }
    LossTerms {
        total,
        semantic,
        aux,
        center,
        offset,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn scalar(t: Tensor<1>) -> f64 {
        t.into_scalar::<f32>() as f64
    }

    #[test]
    fn cross_entropy_matches_hand_computation_and_ignores_255() {
        let d = Device::flex();
        // Two pixels, two classes: logits (0, ln 3) so p = (1/4, 3/4); the second is ignored.
        let logits = Tensor::<4>::from_data(
            TensorData::new(vec![0.0f32, 0.0, 3f32.ln(), 3f32.ln()], [1, 2, 1, 2]),
            &d,
        );
        let target = Tensor::<3, Int>::from_data(TensorData::new(vec![1i64, 255], [1, 1, 2]), &d);
        let plain = scalar(cross_entropy(logits.clone(), target.clone(), 0.0));
        assert!((plain - (4.0f64 / 3.0).ln()).abs() < 1e-5, "{plain}");
        let smooth = scalar(cross_entropy(logits, target, 0.1));
        let expected = 0.9 * (4.0f64 / 3.0).ln() + 0.1 * 0.5 * (4.0f64.ln() + (4.0f64 / 3.0).ln());
        assert!((smooth - expected).abs() < 1e-5, "{smooth} vs {expected}");
    }

    #[test]
    fn hard_pixel_mining_averages_the_hardest_valid_pixels() {
        let d = Device::flex();
        // Four pixels, two classes, all logits 0 but pixel 0's (which is confident and right):
        // pixel losses (no smoothing) are ~0, ln 2, ln 2 and ignored.
        let logits = Tensor::<4>::from_data(
            TensorData::new(
                vec![0.0f32, 0.0, 0.0, 0.0, 9.0, 0.0, 0.0, 0.0],
                [1, 2, 1, 4],
            ),
            &d,
        );
        let target =
            Tensor::<3, Int>::from_data(TensorData::new(vec![1i64, 0, 1, 255], [1, 1, 4]), &d);
        let all = scalar(cross_entropy(logits.clone(), target.clone(), 0.0));
        assert!((all - 2.0 * 2f64.ln() / 3.0).abs() < 1e-3, "{all}");
        // The hardest half (2 of 4 pixels): the two at ln 2.
        let half = scalar(cross_entropy_hardest(
            logits.clone(),
            target.clone(),
            0.0,
            0.5,
        ));
        assert!((half - 2f64.ln()).abs() < 1e-4, "{half}");
        // A fraction above the valid share never counts the ignored pixel.
        let most = scalar(cross_entropy_hardest(
            logits.clone(),
            target.clone(),
            0.0,
            0.99,
        ));
        assert!((most - all).abs() < 1e-4, "{most} vs {all}");
        let plain = scalar(cross_entropy_hardest(logits, target, 0.0, 1.0));
        assert_eq!(plain, all);
    }

    #[test]
    fn bce_pos_weight_scales_the_positive_term() {
        let d = Device::flex();
        let x = Tensor::<4>::from_data(TensorData::new(vec![0.0f32], [1, 1, 1, 1]), &d);
        let y = Tensor::<4>::from_data(TensorData::new(vec![1.0f32], [1, 1, 1, 1]), &d);
        let l = scalar(bce_with_logits(x, y, 2.0));
        assert!((l - 2.0 * 2f64.ln()).abs() < 1e-5, "{l}");
    }

    #[test]
    fn smooth_l1_is_quadratic_then_linear_and_masked() {
        let d = Device::flex();
        let pred =
            Tensor::<4>::from_data(TensorData::new(vec![0.5f32, 3.0, 9.0], [1, 1, 1, 3]), &d);
        let target = Tensor::<4>::zeros([1, 1, 1, 3], &d);
        let mask =
            Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 1.0, 0.0], [1, 1, 1, 3]), &d);
        let l = scalar(masked_smooth_l1(
            pred.clone(),
            target.clone(),
            mask.clone(),
            1.0,
        ));
        assert!((l - (0.125 + 2.5) / 2.0).abs() < 1e-6, "{l}");
        // beta 0.25: both unmasked errors are past it, so the loss is |d| - beta / 2.
        let l = scalar(masked_smooth_l1(pred, target, mask, 0.25));
        assert!((l - (0.375 + 2.875) / 2.0).abs() < 1e-6, "{l}");
    }
}
