//! The simple baselines every learned forecast must beat (anchors: constant velocity is a
//! strong pedestrian baseline, ETH/UCY ADE/FDE 0.39/0.83), behind the same [`Forecaster`]
//! interface as the ConvGRU so that evaluation and the shield can swap them.
//!
//! * [`CopyLast`]: every future step is the last observed frame.
//! * [`ConstantVelocity`]: every tracked blob keeps its centroid velocity (averaged over the
//!   last `velocity_window` frames); step k shifts its last mask by k times it, rounded to
//!   whole pixels.
//!
//! Both are certain of their masks: confidence 1 and no epistemic variance. The thesis'
//! centroid GRU baseline is in `centroid_gru`.

use crate::tracking::{Tracker, TrackerConfig, frame_components, stamp};
use crate::{
    DYNAMIC_CHANNELS, Forecast, ForecastError, ForecastSpec, Forecaster, MaskFrame, no_frames_yet,
};

/// Repeats the last frame.
pub struct CopyLast {
    spec: ForecastSpec,
    last: Option<MaskFrame>,
}

impl CopyLast {
    pub fn new(spec: ForecastSpec) -> Self {
        Self { spec, last: None }
    }
}

impl Forecaster for CopyLast {
    fn name(&self) -> &'static str {
        "copy_last"
    }
    fn spec(&self) -> &ForecastSpec {
        &self.spec
    }
    fn reset(&mut self) {
        self.last = None;
    }
    fn observe(&mut self, frame: &MaskFrame) -> Result<(), ForecastError> {
        self.spec.check_frame(frame)?;
        self.last = Some(frame.clone());
        Ok(())
    }
    fn predict(&mut self) -> Result<Forecast, ForecastError> {
        let last = self.last.as_ref().ok_or_else(no_frames_yet)?;
        let masks = last.dynamic().repeat(self.spec.future);
        Forecast::certain(self.spec.width, self.spec.height, self.spec.step_s, masks)
    }
}

/// Shifts each tracked blob by its centroid velocity.
pub struct ConstantVelocity {
    spec: ForecastSpec,
    tracker: Tracker,
    seen: usize,
}

impl ConstantVelocity {
    pub fn new(spec: ForecastSpec, config: TrackerConfig) -> Self {
        let tracker = Tracker::new(config, spec.width, spec.height);
        Self {
            spec,
            tracker,
            seen: 0,
        }
    }
}

impl Forecaster for ConstantVelocity {
    fn name(&self) -> &'static str {
        "const_velocity"
    }
    fn spec(&self) -> &ForecastSpec {
        &self.spec
    }
    fn reset(&mut self) {
        self.tracker.reset();
        self.seen = 0;
    }
    fn observe(&mut self, frame: &MaskFrame) -> Result<(), ForecastError> {
        self.spec.check_frame(frame)?;
        self.tracker
            .update(frame_components(frame, self.tracker.config.min_area));
        self.seen += 1;
        Ok(())
    }
    fn predict(&mut self) -> Result<Forecast, ForecastError> {
        if self.seen == 0 {
            return Err(no_frames_yet());
        }
        let (w, h) = (self.spec.width, self.spec.height);
        let per = DYNAMIC_CHANNELS * w * h;
        let mut masks = vec![0.0f32; self.spec.future * per];
        let window = self.tracker.config.velocity_window;
        for track in self.tracker.tracks() {
            let (vx, vy) = track.velocity(window);
            for k in 0..self.spec.future {
                let s = (k + 1) as f64;
                stamp(
                    &mut masks[k * per..(k + 1) * per],
                    &track.last,
                    (vx * s).round() as i64,
                    (vy * s).round() as i64,
                    w,
                    h,
                );
            }
        }
        Forecast::certain(w, h, self.spec.step_s, masks)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub fn spec(w: usize, h: usize, past: usize, future: usize) -> ForecastSpec {
        ForecastSpec {
            width: w,
            height: h,
            past,
            future,
            step_s: 0.25,
            context: false,
        }
    }

    /// A square of `side` at (x, y) in channel `c`.
    pub fn square_frame(w: usize, h: usize, c: usize, x: i64, y: i64, side: i64) -> MaskFrame {
        let mut m = vec![0.0; DYNAMIC_CHANNELS * w * h];
        for yy in y..y + side {
            for xx in x..x + side {
                if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                    m[(c * h + yy as usize) * w + xx as usize] = 1.0;
                }
            }
        }
        MaskFrame::new(w, h, m, None).unwrap()
    }

    #[test]
    fn constant_velocity_is_exact_on_a_square_at_constant_velocity() {
        let (w, h, past, future) = (48, 24, 6, 5);
        let (vx, vy) = (2i64, -1i64);
        let at = |t: i64| square_frame(w, h, 1, 4 + vx * t, 14 + vy * t, 4);
        let history: Vec<MaskFrame> = (0..past as i64).map(at).collect();
        let mut cv = ConstantVelocity::new(spec(w, h, past, future), TrackerConfig::default());
        let f = cv.forecast(&history).unwrap();
        for k in 0..future {
            let truth = at(past as i64 + k as i64);
            assert_eq!(f.step_masks(k), truth.dynamic(), "step {k}");
        }
        // Copy-last is exact only where nothing moves.
        let mut cl = CopyLast::new(spec(w, h, past, future));
        let f = cl.forecast(&history).unwrap();
        assert_eq!(f.step_masks(0), history[past - 1].dynamic());
        assert_ne!(f.step_masks(0), at(past as i64).dynamic());
    }

    #[test]
    fn streaming_and_batch_agree_and_bad_input_is_an_error() {
        let (w, h) = (32, 16);
        let history: Vec<MaskFrame> = (0..4).map(|t| square_frame(w, h, 0, 2 + t, 3, 3)).collect();
        let mut cv = ConstantVelocity::new(spec(w, h, 4, 3), TrackerConfig::default());
        let batch = cv.forecast(&history).unwrap();
        cv.reset();
        let mut last = None;
        for f in &history {
            last = Some(cv.push(f).unwrap());
        }
        assert_eq!(last.unwrap(), batch);
        let e = cv.forecast(&history[..3]).unwrap_err().to_string();
        assert!(e.contains("exactly 4"), "{e}");
        let e = cv
            .push(&square_frame(16, 16, 0, 0, 0, 2))
            .unwrap_err()
            .to_string();
        assert!(e.contains("16x16"), "{e}");
        cv.reset();
        assert!(cv.predict().unwrap_err().to_string().contains("no frame"));
    }
}
