//! How much of the observed image motion is the person's own turning: over every observed
//! step of a sequence set, the IoU of the dynamic masks with the frame before as seen, and
//! with the frame before carried through the person's turn by the same warp that
//! `model.turn_compensation` applies to the recurrent state ([`turn_grid`], here at full
//! resolution). A turn moves every point by its angle whatever its depth, so where the IoU
//! rises once the turn is undone, the frame-to-frame change was the camera's, not the
//! things'. `wayguard dataset seq-turns DIR`.

use crate::ForecastError;
use crate::data::SeqSet;
use crate::model::{turn_grid, turn_map};
use burn::tensor::{Device, Tensor, TensorData};
use serde::Serialize;

/// What [`turn_stats`] measures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TurnStats {
    pub sequences: usize,
    /// Observed steps (frame t - 1 to frame t, t >= 1).
    pub steps: usize,
    /// Steps on which the person turned by more than the threshold.
    pub turning_steps: usize,
    pub min_turn_rad: f64,
    /// Mean |turn| over all steps.
    pub mean_abs_turn_rad: f64,
    /// Mean IoU of frame t with frame t - 1 over the turning steps whose union is not empty.
    pub turning_iou_as_seen: f64,
    /// The same with frame t - 1 carried into frame t's camera.
    pub turning_iou_turn_undone: f64,
    /// Steps that entered the two means.
    pub turning_steps_measured: usize,
    /// For comparison, the mean IoU over the other steps (no turn to undo), and their count.
    pub still_iou: f64,
    pub still_steps_measured: usize,
}

/// Intersection over union of two 0/1 maps read at 0.5; `None` when both are empty.
fn iou(a: &[f32], b: &[f32]) -> Option<f64> {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x >= 0.5, y >= 0.5);
        inter += usize::from(x && y);
        union += usize::from(x || y);
    }
    (union > 0).then(|| inter as f64 / union as f64)
}

/// `masks` [C, H, W] as seen after the person turned by `turn` radians.
pub fn undo_turn(
    masks: &[f32],
    width: usize,
    height: usize,
    turn: f64,
    hfov_deg: f64,
    device: &Device,
) -> Vec<f32> {
    let c = masks.len() / (width * height);
    let x = Tensor::<4>::from_data(
        TensorData::new(masks.to_vec(), [1, c, height, width]),
        device,
    );
    let grid = turn_grid(&[turn], hfov_deg, height, width, device);
    turn_map(x, &grid)
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float data")
}

/// The statistics over every sequence of `set` (observed frames only); an error if a
/// sequence cannot be read or has no ego poses.
pub fn turn_stats(
    set: &SeqSet,
    hfov_deg: f64,
    min_turn_rad: f64,
    mut progress: impl FnMut(usize),
) -> Result<TurnStats, ForecastError> {
    let device = Device::flex();
    let (mut steps, mut turning, mut measured) = (0usize, 0usize, 0usize);
    let (mut turn_sum, mut seen_sum, mut undone_sum) = (0.0f64, 0.0f64, 0.0f64);
    let (mut still_sum, mut still) = (0.0f64, 0usize);
    for i in 0..set.len() {
        let s = set.load(i)?;
        if s.ego.is_none() {
            return Err(ForecastError::Input(format!(
                "sequence {i} has no ego poses: its person's turns are unknown"
            )));
        }
        let frames = s.history(s.past, false)?;
        for pair in frames.windows(2) {
            let (before, now) = (&pair[0], &pair[1]);
            let turn = now.turn_rad();
            steps += 1;
            turn_sum += turn.abs();
            if turn.abs() <= min_turn_rad {
                if let Some(v) = iou(before.dynamic(), now.dynamic()) {
                    still_sum += v;
                    still += 1;
                }
                continue;
            }
            turning += 1;
            let (w, h) = (now.width(), now.height());
            let undone = undo_turn(before.dynamic(), w, h, turn, hfov_deg, &device);
            if let (Some(a), Some(b)) = (
                iou(before.dynamic(), now.dynamic()),
                iou(&undone, now.dynamic()),
            ) {
                seen_sum += a;
                undone_sum += b;
                measured += 1;
            }
        }
        progress(i + 1);
    }
    let mean = |sum: f64, n: usize| if n == 0 { 0.0 } else { sum / n as f64 };
    Ok(TurnStats {
        sequences: set.len(),
        steps,
        turning_steps: turning,
        min_turn_rad,
        mean_abs_turn_rad: mean(turn_sum, steps),
        turning_iou_as_seen: mean(seen_sum, measured),
        turning_iou_turn_undone: mean(undone_sum, measured),
        turning_steps_measured: measured,
        still_iou: mean(still_sum, still),
        still_steps_measured: still,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DYNAMIC_CHANNELS;

    /// A still thing seen by a camera that turns left: drawn from its azimuths before and
    /// after the turn, it slides right as seen and stands where it was with the turn undone.
    #[test]
    fn a_still_thing_seen_while_turning_overlaps_itself_once_the_turn_is_undone() {
        let d = Device::flex();
        let (w, h) = (64, 16);
        // Azimuths (positive to the right) from 0 to 0.3 rad, rows 6..10, people.
        let seen_from = |heading: f64| -> Vec<f32> {
            let mut m = vec![0.0f32; DYNAMIC_CHANNELS * w * h];
            for u in 0..w {
                let a = ((2 * u + 1) as f64 / w as f64 - 1.0).atan();
                if (0.0..0.3).contains(&(a - heading)) {
                    for y in 6..10 {
                        m[(h + y) * w + u] = 1.0;
                    }
                }
            }
            m
        };
        let turn = 0.25;
        let (before, after) = (seen_from(0.0), seen_from(turn));
        let seen = iou(&before, &after).unwrap();
        let undone = iou(&undo_turn(&before, w, h, turn, 90.0, &d), &after).unwrap();
        assert!(seen < 0.2, "{seen}");
        assert!(undone > 0.85, "{undone}");
        // Empty frames have no IoU.
        assert_eq!(iou(&[0.0; 4], &[0.0; 4]), None);
    }
}
