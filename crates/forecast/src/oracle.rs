//! Upper bounds that read the future: forecasts that know every thing's true motion from the
//! sequences' instance values (`gen-seq --instances`), to tell how far above copy-last a
//! forecaster that moves each thing's last mask could get at all. Not forecasters (they read
//! the truth), so not behind [`crate::Forecaster`]; `wayguard eval forecast --oracle` scores
//! them beside the methods.
//!
//! Every thing seen in the last observed frame keeps that frame's mask, shifted by whole
//! pixels; pixels of the mask without an instance value stay where they are; a thing not seen
//! again keeps its last shift (none at the first step).
//!
//! * [`OracleMotion::Velocity`]: step k shifts by k times the thing's true centroid shift from
//!   the last observed frame to the first future one (perfect current velocity, constant),
//!   optionally capped at `cap` steps' worth (a forecast that stops extrapolating).
//! * [`OracleMotion::Shift`]: step k shifts by the true centroid shift to step k: where each
//!   thing really goes, with the shape it had.

use crate::data::{SeqData, instance_stats};
use crate::{DYNAMIC_CHANNELS, Forecast, ForecastError};
use std::collections::BTreeMap;

/// Which truth the bound reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OracleMotion {
    Velocity { cap: Option<usize> },
    Shift,
}

impl OracleMotion {
    /// The bounds `eval forecast --oracle` reports.
    pub const ALL: [OracleMotion; 3] = [
        OracleMotion::Velocity { cap: None },
        OracleMotion::Velocity { cap: Some(4) },
        OracleMotion::Shift,
    ];

    pub fn name(self) -> &'static str {
        match self {
            OracleMotion::Velocity { cap: None } => "oracle_velocity",
            OracleMotion::Velocity { cap: Some(_) } => "oracle_velocity_capped",
            OracleMotion::Shift => "oracle_shift",
        }
    }

    /// The bound's forecast of `future` steps for `s`; an error without instance values.
    pub fn forecast(
        self,
        s: &SeqData,
        future: usize,
        step_s: f64,
    ) -> Result<Forecast, ForecastError> {
        let inst = s.instances.as_ref().ok_or_else(|| {
            ForecastError::Input(format!(
                "{}: the sequences carry no instance values (gen-seq --instances)",
                self.name()
            ))
        })?;
        if s.frames < s.past + future || s.past == 0 {
            return Err(ForecastError::Input(format!(
                "{}: a sequence has {} frames, {} observed; the bound needs {future} future ones",
                self.name(),
                s.frames,
                s.past
            )));
        }
        let (w, h) = (s.width, s.height);
        let n = w * h;
        let last_t = s.past - 1;
        let values = |t: usize| &inst[t * n..(t + 1) * n];
        let last_values = values(last_t);
        let last_masks =
            &s.masks[last_t * DYNAMIC_CHANNELS * n..(last_t + 1) * DYNAMIC_CHANNELS * n];
        let centres = |t: usize| -> BTreeMap<u16, (f64, f64)> {
            instance_stats(values(t), w)
                .into_iter()
                .map(|(v, (_, x, y, _))| (v, (x, y)))
                .collect()
        };
        let start = centres(last_t);
        let shift_to = |t: usize| -> BTreeMap<u16, (f64, f64)> {
            let now = centres(t);
            start
                .iter()
                .filter_map(|(v, a)| now.get(v).map(|b| (*v, (b.0 - a.0, b.1 - a.1))))
                .collect()
        };
        let first = shift_to(s.past);
        let mut kept: BTreeMap<u16, (f64, f64)> = BTreeMap::new();
        let per = DYNAMIC_CHANNELS * n;
        let mut masks = vec![0.0f32; future * per];
        for k in 0..future {
            let shift: BTreeMap<u16, (f64, f64)> = match self {
                OracleMotion::Velocity { cap } => {
                    let steps = cap.map_or(k + 1, |c| (k + 1).min(c)) as f64;
                    first
                        .iter()
                        .map(|(v, d)| (*v, (d.0 * steps, d.1 * steps)))
                        .collect()
                }
                OracleMotion::Shift => {
                    kept.extend(shift_to(s.past + k));
                    kept.clone()
                }
            };
            let out = &mut masks[k * per..(k + 1) * per];
            for c in 0..DYNAMIC_CHANNELS {
                for i in 0..n {
                    if last_masks[c * n + i] == 0 {
                        continue;
                    }
                    let (dx, dy) = shift.get(&last_values[i]).copied().unwrap_or((0.0, 0.0));
                    let x = (i % w) as i64 + dx.round() as i64;
                    let y = (i / w) as i64 + dy.round() as i64;
                    if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                        out[c * n + y as usize * w + x as usize] = 1.0;
                    }
                }
            }
        }
        Forecast::certain(w, h, step_s, masks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A person (instance 7) walks 2 pixels right per frame, then stops after the first future
    /// frame: the velocity bound keeps walking, the capped one stops at its cap, the shift
    /// bound is exact.
    #[test]
    fn the_bounds_move_each_thing_by_its_true_motion() {
        let (w, h, past, future) = (16usize, 4usize, 2usize, 3usize);
        let frames = past + future;
        let n = w * h;
        let xs = [2usize, 4, 6, 6, 6];
        let mut masks = vec![0u8; frames * DYNAMIC_CHANNELS * n];
        let mut inst = vec![0u16; frames * n];
        for (t, &x) in xs.iter().enumerate() {
            for y in 1..3 {
                masks[(t * DYNAMIC_CHANNELS + 1) * n + y * w + x] = 1;
                inst[t * n + y * w + x] = 7;
            }
        }
        let s = SeqData {
            width: w,
            height: h,
            past,
            frames,
            masks,
            context: None,
            instances: Some(inst),
            ego: None,
        };
        let column = |f: &Forecast, k: usize| -> Vec<usize> {
            (0..w)
                .filter(|&x| f.step_masks(k)[n + w + x] > 0.5)
                .collect()
        };
        let v = OracleMotion::Velocity { cap: None }
            .forecast(&s, future, 0.25)
            .unwrap();
        assert_eq!(
            (column(&v, 0), column(&v, 1), column(&v, 2)),
            (vec![6], vec![8], vec![10])
        );
        let capped = OracleMotion::Velocity { cap: Some(2) }
            .forecast(&s, future, 0.25)
            .unwrap();
        assert_eq!(column(&capped, 2), vec![8]);
        let shift = OracleMotion::Shift.forecast(&s, future, 0.25).unwrap();
        for k in 0..future {
            assert_eq!(column(&shift, k), vec![6], "step {k}");
        }
        let without = SeqData {
            instances: None,
            ..s
        };
        let e = OracleMotion::Shift
            .forecast(&without, future, 0.25)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--instances"), "{e}");
    }
}
