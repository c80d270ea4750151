//! The fail-safe watchdog, after the fail-safe intent of ISO 9241-171 (an assistive system
//! must fail in a state the user can recognise and that does not endanger them): guidance that
//! cannot be trusted is withdrawn, loudly, and the advice becomes STOP.
//!
//! Triggers, checked in this order (the first one found is reported):
//!
//! | fault | when |
//! | --- | --- |
//! | no frame | more than `max_frame_gap_s` since the last frame: [`Watchdog::poll`] finds it between frames, and the frame that ends the gap reports it too (without a timer that is the first time it is known) |
//! | stage error | a stage (decoding, perception, forecast, shield) failed on the frame |
//! | dark | mean luminance below `dark_mean_luma` |
//! | overexposed | mean luminance above `bright_mean_luma`, or too many clipped pixels |
//! | blurred | variance of the Laplacian of luminance below `min_sharpness` |
//! | low confidence | mean perception confidence below `min_confidence` |
//!
//! Guidance comes back only after `recovery_frames` good frames in a row: one good frame
//! between bad ones says little about the next.

use crate::GuideError;
use crate::config::WatchdogConfig;
use serde::{Deserialize, Serialize};
use wayguard_sim::Action;

/// An 8-bit channel value at or above which a pixel counts as clipped: where 8-bit sensors
/// saturate, a little below 255 to include the knee of their response.
pub const CLIP_LEVEL: u8 = 250;

/// Cheap statistics of one RGB frame, computed in one pass over its bytes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameStats {
    pub width: usize,
    pub height: usize,
    /// Mean Rec. 601 luminance, 0 (black) to 1 (white).
    pub mean_luma: f32,
    /// Fraction of pixels with a channel at or above [`CLIP_LEVEL`].
    pub clipped_fraction: f32,
    /// Variance of the 4-neighbour Laplacian of the 8-bit luminance over the interior pixels
    /// (the usual focus measure: blur removes the high frequencies it responds to).
    pub sharpness: f32,
}

/// Checks that `rgb` holds a `width` x `height` RGB frame (3 bytes a pixel) of at least 3 x 3
/// pixels, the least the blur statistic's Laplacian reads.
pub fn check_rgb(width: usize, height: usize, rgb: &[u8]) -> Result<(), GuideError> {
    let expected = width.checked_mul(height).and_then(|n| n.checked_mul(3));
    if expected != Some(rgb.len()) {
        return Err(GuideError::FrameSize {
            width,
            height,
            expected: expected.unwrap_or(usize::MAX),
            got: rgb.len(),
        });
    }
    if width < 3 || height < 3 {
        return Err(GuideError::FrameTooSmall { width, height });
    }
    Ok(())
}

impl FrameStats {
    /// The statistics of a `width` x `height` RGB frame (3 bytes a pixel, row-major).
    pub fn of_rgb(width: usize, height: usize, rgb: &[u8]) -> Result<Self, GuideError> {
        check_rgb(width, height, rgb)?;
        // Three rows of luminance in a ring: the Laplacian of row y is taken once row y + 1
        // is read, so the bytes are read once.
        let mut rows = vec![0i32; 3 * width];
        let (mut luma_sum, mut clipped) = (0u64, 0u64);
        let (mut lap_sum, mut lap_sq) = (0i64, 0i64);
        for y in 0..height {
            let ring = y % 3;
            for x in 0..width {
                let p = &rgb[(y * width + x) * 3..][..3];
                let l = (77 * p[0] as i32 + 150 * p[1] as i32 + 29 * p[2] as i32 + 128) >> 8;
                rows[ring * width + x] = l;
                luma_sum += l as u64;
                if p.iter().any(|&c| c >= CLIP_LEVEL) {
                    clipped += 1;
                }
            }
            if y >= 2 {
                let (up, mid, down) = ((y - 2) % 3, (y - 1) % 3, ring);
                for x in 1..width - 1 {
                    let c = rows[mid * width + x];
                    let lap = 4 * c
                        - rows[up * width + x]
                        - rows[down * width + x]
                        - rows[mid * width + x - 1]
                        - rows[mid * width + x + 1];
                    lap_sum += lap as i64;
                    lap_sq += (lap as i64) * (lap as i64);
                }
            }
        }
        let n = (width * height) as f64;
        let interior = ((width - 2) * (height - 2)) as f64;
        let lap_mean = lap_sum as f64 / interior;
        Ok(Self {
            width,
            height,
            mean_luma: (luma_sum as f64 / n / 255.0) as f32,
            clipped_fraction: (clipped as f64 / n) as f32,
            sharpness: (lap_sq as f64 / interior - lap_mean * lap_mean).max(0.0) as f32,
        })
    }
}

/// Why guidance is unavailable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "fault", rename_all = "snake_case")]
pub enum Fault {
    NoFrame {
        gap_s: f64,
    },
    StageError {
        message: String,
    },
    Dark {
        mean_luma: f32,
    },
    Overexposed {
        mean_luma: f32,
        clipped_fraction: f32,
    },
    Blurred {
        sharpness: f32,
    },
    LowConfidence {
        confidence: f32,
    },
}

impl Fault {
    /// The cause in the fewest words a person can act on (move to light, wipe the lens).
    pub fn spoken(&self) -> &'static str {
        match self {
            Fault::NoFrame { .. } => "camera stopped",
            Fault::StageError { .. } => "system error",
            Fault::Dark { .. } => "too dark",
            Fault::Overexposed { .. } => "too bright",
            Fault::Blurred { .. } => "picture blurred",
            Fault::LowConfidence { .. } => "scene unclear",
        }
    }

    /// The cause with its numbers, for the log.
    pub fn describe(&self, c: &WatchdogConfig) -> String {
        match self {
            Fault::NoFrame { gap_s } => format!(
                "no frame for {:.0} ms (limit {:.0} ms)",
                gap_s * 1e3,
                c.max_frame_gap_s * 1e3
            ),
            Fault::StageError { message } => format!("stage error: {message}"),
            Fault::Dark { mean_luma } => format!(
                "frame too dark (mean luminance {mean_luma:.3} < {:.3})",
                c.dark_mean_luma
            ),
            Fault::Overexposed {
                mean_luma,
                clipped_fraction,
            } => format!(
                "frame overexposed (mean luminance {mean_luma:.3}, limit {:.3}; clipped \
                 {clipped_fraction:.3}, limit {:.3})",
                c.bright_mean_luma, c.max_clipped_fraction
            ),
            Fault::Blurred { sharpness } => format!(
                "frame too blurred (Laplacian variance {sharpness:.1} < {:.1})",
                c.min_sharpness
            ),
            Fault::LowConfidence { confidence } => format!(
                "perception confidence {confidence:.2} below {:.2}",
                c.min_confidence
            ),
        }
    }
}

/// The watchdog's verdict at one time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Health {
    pub t_s: f64,
    pub available: bool,
    /// What keeps guidance unavailable: this check's fault, or while recovering the fault
    /// that started the outage. `None` while available.
    pub fault: Option<Fault>,
    /// Good frames in a row up to this check.
    pub good_frames: u32,
    pub reason: String,
}

impl Health {
    /// The advice the watchdog imposes: STOP while guidance is unavailable.
    pub fn advice(&self) -> Option<Action> {
        (!self.available).then_some(Action::Stop)
    }
}

/// The watchdog with its recovery state.
#[derive(Clone, Debug, PartialEq)]
pub struct Watchdog {
    config: WatchdogConfig,
    available: bool,
    outage: Option<Fault>,
    good_frames: u32,
    /// The last frame's time, or the first call's before any frame: the reference for gaps.
    last_frame_s: Option<f64>,
}

impl Watchdog {
    /// A watchdog that trusts the first frame it is shown (the first check judges it).
    pub fn new(config: WatchdogConfig) -> Self {
        Self {
            config,
            available: true,
            outage: None,
            good_frames: 0,
            last_frame_s: None,
        }
    }

    /// Judges a frame at `t_s`: its statistics, or the error of a stage that failed on it,
    /// and the mean perception confidence (unused with an error).
    pub fn check(&mut self, t_s: f64, frame: Result<&FrameStats, &str>, confidence: f32) -> Health {
        let c = &self.config;
        let gap = self.last_frame_s.map(|last| t_s - last);
        if t_s.is_finite() {
            self.last_frame_s = Some(t_s);
        }
        let fault = if !t_s.is_finite() {
            Some(Fault::StageError {
                message: format!("frame time is {t_s}"),
            })
        } else if let Some(gap_s) = gap.filter(|g| *g > c.max_frame_gap_s) {
            Some(Fault::NoFrame { gap_s })
        } else {
            match frame {
                Err(message) => Some(Fault::StageError {
                    message: message.to_owned(),
                }),
                Ok(s) => frame_fault(c, s, confidence),
            }
        };
        self.apply(t_s, fault)
    }

    /// The fault a frame's image statistics alone show (dark, overexposed, blurred), without
    /// changing any state: the pipeline asks before spending perception on a frame it cannot
    /// use. Confidence is judged by [`Watchdog::check`] once perception has run.
    pub fn image_fault(&self, s: &FrameStats) -> Option<Fault> {
        frame_fault(&self.config, s, f32::INFINITY)
    }

    /// Called between frames (a timer): finds a frame gap longer than `max_frame_gap_s`
    /// without waiting for the next frame, which may never come.
    pub fn poll(&mut self, t_s: f64) -> Health {
        let last = *self.last_frame_s.get_or_insert(t_s);
        let gap_s = t_s - last;
        if gap_s > self.config.max_frame_gap_s {
            self.apply(t_s, Some(Fault::NoFrame { gap_s }))
        } else {
            self.health(t_s)
        }
    }

    fn apply(&mut self, t_s: f64, fault: Option<Fault>) -> Health {
        match fault {
            Some(f) => {
                self.available = false;
                self.outage = Some(f);
                self.good_frames = 0;
            }
            None => {
                self.good_frames = self.good_frames.saturating_add(1);
                if !self.available && self.good_frames >= self.config.recovery_frames {
                    self.available = true;
                    self.outage = None;
                }
            }
        }
        self.health(t_s)
    }

    fn health(&self, t_s: f64) -> Health {
        let reason = match (&self.outage, self.available) {
            (Some(f), false) if self.good_frames == 0 => {
                format!("guidance unavailable: {}", f.describe(&self.config))
            }
            (Some(f), false) => format!(
                "guidance unavailable, recovering ({} of {} good frames) after: {}",
                self.good_frames,
                self.config.recovery_frames,
                f.describe(&self.config)
            ),
            _ => "ok".to_owned(),
        };
        Health {
            t_s,
            available: self.available,
            fault: self.outage.clone(),
            good_frames: self.good_frames,
            reason,
        }
    }
}

/// Whether `v` is below `floor`; NaN counts as below: an unknown measure is not a good one.
fn below(v: f32, floor: f32) -> bool {
    v.is_nan() || v < floor
}

fn frame_fault(c: &WatchdogConfig, s: &FrameStats, confidence: f32) -> Option<Fault> {
    if below(s.mean_luma, c.dark_mean_luma) {
        Some(Fault::Dark {
            mean_luma: s.mean_luma,
        })
    } else if s.mean_luma > c.bright_mean_luma || s.clipped_fraction > c.max_clipped_fraction {
        Some(Fault::Overexposed {
            mean_luma: s.mean_luma,
            clipped_fraction: s.clipped_fraction,
        })
    } else if below(s.sharpness, c.min_sharpness) {
        Some(Fault::Blurred {
            sharpness: s.sharpness,
        })
    } else if below(confidence, c.min_confidence) {
        Some(Fault::LowConfidence { confidence })
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GuideConfig;

    /// A 64 x 48 frame of 8 x 8 checks between two grey levels: sharp edges everywhere.
    fn checker(lo: u8, hi: u8) -> Vec<u8> {
        let (w, h) = (64, 48);
        let mut v = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let g = if (x / 8 + y / 8) % 2 == 0 { lo } else { hi };
                v.extend_from_slice(&[g, g, g]);
            }
        }
        v
    }

    /// Box blur of a grey frame, `r` pixels each way, repeated: a defocused lens.
    fn blurred(rgb: &[u8], w: usize, h: usize, r: usize, passes: usize) -> Vec<u8> {
        let mut g: Vec<f32> = rgb.chunks(3).map(|p| p[0] as f32).collect();
        for _ in 0..passes {
            let src = g.clone();
            for y in 0..h {
                for x in 0..w {
                    let (mut s, mut n) = (0.0, 0.0);
                    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                            s += src[yy * w + xx];
                            n += 1.0;
                        }
                    }
                    g[y * w + x] = s / n;
                }
            }
        }
        g.iter().flat_map(|v| [*v as u8; 3]).collect()
    }

    fn stats(rgb: &[u8]) -> FrameStats {
        FrameStats::of_rgb(64, 48, rgb).unwrap()
    }

    fn dog() -> Watchdog {
        Watchdog::new(GuideConfig::default().watchdog)
    }

    #[test]
    fn statistics_of_known_frames() {
        let flat = stats(&[128u8; 64 * 48 * 3]);
        assert!((flat.mean_luma - 128.0 / 255.0).abs() < 1e-3);
        assert_eq!((flat.clipped_fraction, flat.sharpness), (0.0, 0.0));
        let sharp = stats(&checker(60, 190));
        let soft = stats(&blurred(&checker(60, 190), 64, 48, 3, 4));
        assert!(
            sharp.sharpness > 1000.0 && soft.sharpness < 15.0,
            "{sharp:?} {soft:?}"
        );
        assert_eq!(stats(&[255u8; 64 * 48 * 3]).clipped_fraction, 1.0);
        assert!(FrameStats::of_rgb(64, 48, &[0u8; 10]).is_err());
        assert!(FrameStats::of_rgb(2, 2, &[0u8; 12]).is_err());
        assert!(FrameStats::of_rgb(usize::MAX, 3, &[]).is_err());
    }

    #[test]
    fn each_trigger_stops_with_its_fault() {
        let good = stats(&checker(60, 190));
        let cases: [(Result<FrameStats, &str>, f32, &str); 5] = [
            (Ok(stats(&checker(2, 12))), 0.9, "too dark"),
            (Ok(stats(&checker(240, 255))), 0.9, "too bright"),
            (
                Ok(stats(&blurred(&checker(60, 190), 64, 48, 3, 4))),
                0.9,
                "picture blurred",
            ),
            (Ok(good), 0.2, "scene unclear"),
            (Err("perception failed"), 0.9, "system error"),
        ];
        for (frame, conf, spoken) in cases {
            let mut w = dog();
            assert!(w.check(0.0, Ok(&good), 0.9).available);
            let h = w.check(0.1, frame.as_ref().map_err(|e| *e), conf);
            assert!(!h.available && h.advice() == Some(Action::Stop), "{h:?}");
            assert_eq!(h.fault.as_ref().map(Fault::spoken), Some(spoken), "{h:?}");
            assert!(h.reason.starts_with("guidance unavailable"), "{}", h.reason);
        }
    }

    #[test]
    fn missing_frames_are_found_between_frames_and_at_the_next() {
        let good = stats(&checker(60, 190));
        let mut w = dog();
        assert!(w.check(0.0, Ok(&good), 0.9).available);
        assert!(w.poll(0.25).available);
        let h = w.poll(0.35);
        assert!(!h.available && matches!(h.fault, Some(Fault::NoFrame { .. })));
        let mut w = dog();
        w.check(0.0, Ok(&good), 0.9);
        let h = w.check(0.5, Ok(&good), 0.9);
        assert_eq!(h.fault.as_ref().map(Fault::spoken), Some("camera stopped"));
        // Before any frame, time counts from the first poll.
        let mut w = dog();
        assert!(w.poll(10.0).available);
        assert!(!w.poll(10.4).available);
    }

    #[test]
    fn recovery_needs_consecutive_good_frames() {
        let good = stats(&checker(60, 190));
        let dark = stats(&checker(2, 12));
        let mut w = dog();
        let n = GuideConfig::default().watchdog.recovery_frames;
        w.check(0.0, Ok(&dark), 0.9);
        let mut t = 0.0;
        for i in 1..n {
            t += 0.1;
            let h = w.check(t, Ok(&good), 0.9);
            assert!(!h.available && h.good_frames == i, "{h:?}");
            assert!(h.reason.contains("recovering"), "{}", h.reason);
        }
        // One bad frame starts the count again.
        t += 0.1;
        assert_eq!(w.check(t, Ok(&dark), 0.9).good_frames, 0);
        for _ in 0..n - 1 {
            t += 0.1;
            assert!(!w.check(t, Ok(&good), 0.9).available);
        }
        t += 0.1;
        let h = w.check(t, Ok(&good), 0.9);
        assert!(
            h.available && h.fault.is_none() && h.advice().is_none(),
            "{h:?}"
        );
    }

    #[test]
    fn nonsense_inputs_fail_safe() {
        let good = stats(&checker(60, 190));
        let mut w = dog();
        assert!(!w.check(0.0, Ok(&good), f32::NAN).available);
        let mut w = dog();
        assert!(!w.check(f64::NAN, Ok(&good), 0.9).available);
    }
}
