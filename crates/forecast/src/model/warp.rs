//! Moving masks: warping by a flow field (with the blurred copy whose gradient finds the
//! motion), the Gaussian blur, and the remapping of the view as the head turns.

use super::*;

/// Width (pixels) of the Gaussian through which the flow head also learns. A bilinear warp's
/// derivative with respect to the sampling position only sees the pixel's immediate
/// neighbour, and only on one side at an exact pixel centre (the sample sits on `floor`);
/// with the flow starting at zero on binary masks, in logit space where the sigmoid is
/// saturated, the flow got almost no gradient and the network learnt blobs instead of motion
/// (moving-squares test: IoU 0.27 against copy-last's 0.35). Warping a blurred copy gives a
/// smooth, two-sided signal toward the right displacement a few pixels away, as
/// coarse-to-fine optical-flow estimation does; the forecast itself stays the sharp warp.
pub(super) const MOTION_GRADIENT_SIGMA: f64 = 2.0;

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
pub(super) fn sharp_motion(prev: Tensor<4>, flow: Tensor<4>) -> Tensor<4> {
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
