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
//! | camera lost | the camera stream ended or broke (a frame cut short, a read error): [`Watchdog::camera_lost`] |
//! | garbled | more than `max_incoherent_fraction` of the frame's blocks are incoherent (noise, a decoder's garbage, a wrong pixel format) |
//! | sheared | the rows line up best shifted (`shear_px` not 0), with a mean difference under `max_shear_gain` of the median over all shifts (a wrong frame size or stride) |
//! | filled | more than `max_filled_fraction` of the frame's height, from the bottom, one exact lit value (a decoder filling a truncated frame) |
//! | combed | neighbouring rows more unlike than rows two apart, by more than `max_comb_ratio` (another pixel format read as RGB) |
//! | tiled | the frame matches itself a half, third or quarter width along, below `max_repeat_gain` (grey read as RGB) |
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
use wayguard_core::Action;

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
    /// Fraction of the frame's [`BLOCK`] x [`BLOCK`] blocks that are incoherent: contrasty
    /// (luminance standard deviation at least [`INCOHERENT_MIN_STD`]) yet with neighbouring
    /// pixels about as unlike as any two pixels of the block (neighbour correlation below
    /// [`INCOHERENT_MAX_CORRELATION`]). Natural images are smooth at the pixel scale (their
    /// neighbour correlation is near 1: the spectrum of a natural image falls as 1/f^2, Field
    /// 1987), so the flat blocks a real sensor's noise dominates are left out by the contrast
    /// floor and a contrasty block without correlation is not a picture of anything: random
    /// bytes from a broken cable, a decoder's garbage, a wrong pixel format.
    pub incoherent_fraction: f32,
    /// The horizontal shift, in pixels, at which each row best matches the row below it
    /// (searched in -[`MAX_SHEAR_PX`]..=[`MAX_SHEAR_PX`], on every [`SHEAR_ROW_STEP`]th
    /// pair of rows). 0 in a camera image, whose vertical structure lines up from row to
    /// row; a frame read with the wrong row length (a stride or size mismatch) is sheared and
    /// lines up at the row-length error.
    pub shear_px: i32,
    /// Mean absolute luminance difference of the row pairs at `shear_px`, over its median
    /// over all the shifts searched: far below 1 where rows line up at one shift only (a
    /// camera image at 0, a sheared frame elsewhere), near 1 where they line up nowhere
    /// (noise, a blank wall), whose best shift is chance.
    pub shear_gain: f32,
    /// Fraction of the frame's rows of blocks, counted from the bottom, that are one exact
    /// luminance throughout, neither black nor clipped: what a decoder leaves where a
    /// truncated frame ended (libjpeg fills it grey). No sensor's noise leaves whole rows so;
    /// a strong codec smooths single blocks flat (a sky at JPEG quality 50), not the bottom
    /// of the frame at one value.
    pub filled_fraction: f32,
    /// Mean absolute luminance difference between neighbouring rows over the same two rows
    /// apart (on the rows the shear search reads). Below 1 in a camera image, whose nearer
    /// rows are the more alike; above 1 when alternate rows come from different places, as
    /// when another pixel format's rows are read at the wrong length (YUYV read as RGB).
    pub comb_ratio: f32,
    /// How well the frame matches itself shifted by a half, a third or a quarter of its width
    /// (mean absolute difference at that lag over the same 8 px further, the least of the
    /// three). About 1 in a camera image; far below 1 for a frame tiled with copies of a
    /// smaller one, as 8-bit grey read as RGB gives.
    pub repeat_gain: f32,
}

/// Side of the square blocks [`FrameStats::incoherent_fraction`] judges, pixels.
pub const BLOCK: usize = 16;
/// A block with less luminance standard deviation than this (8-bit steps) is flat: sensor
/// noise may dominate it in any camera, so its correlation says nothing.
pub const INCOHERENT_MIN_STD: f32 = 20.0;
/// A contrasty block whose neighbouring pixels correlate less than this is incoherent.
/// Independent noise correlates 0; the least smooth natural textures well above this.
pub const INCOHERENT_MAX_CORRELATION: f32 = 0.3;
/// Largest row-to-row shift [`FrameStats::shear_px`] searches, pixels.
pub const MAX_SHEAR_PX: usize = 16;
/// Rows between the row pairs the shear, comb and repeat statistics compare: a quarter of
/// the rows keeps them under a millisecond at 512 x 260.
pub const SHEAR_ROW_STEP: usize = 4;
/// The tile widths [`FrameStats::repeat_gain`] looks for, as divisors of the frame width.
const REPEAT_DIVISORS: [usize; 3] = [2, 3, 4];
/// The lag beyond a tile width that [`FrameStats::repeat_gain`] compares with.
const REPEAT_REFERENCE_PX: usize = 8;

/// Checks that `rgb` holds a `width` x `height` RGB frame (3 bytes a pixel) of at least
/// [`MIN_FRAME_WIDTH`] x [`MIN_FRAME_HEIGHT`] pixels.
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
    if width < MIN_FRAME_WIDTH || height < MIN_FRAME_HEIGHT {
        return Err(GuideError::FrameTooSmall { width, height });
    }
    Ok(())
}

/// The smallest frame the guide accepts, a quarter of the deployment input (512 x 260) each
/// way: the perception network's coarsest features are 1/32 of the input, so 128 x 64 leaves
/// them 4 x 2 cells, and a person 20 m away about 2 pixels wide at a 70-degree field of
/// view. Smaller images are refused rather than upscaled into confident guesses.
pub const MIN_FRAME_WIDTH: usize = wayguard_vision::MIN_INPUT_WIDTH;
/// See [`MIN_FRAME_WIDTH`].
pub const MIN_FRAME_HEIGHT: usize = wayguard_vision::MIN_INPUT_HEIGHT;

/// Running sums of one block for [`FrameStats::incoherent_fraction`].
#[derive(Clone, Copy)]
struct BlockSums {
    sum: i64,
    sum_sq: i64,
    /// Squared differences of horizontal and vertical neighbours inside the block.
    diff_sq: i64,
    pairs: i64,
    min: i32,
    max: i32,
}

impl Default for BlockSums {
    fn default() -> Self {
        Self {
            sum: 0,
            sum_sq: 0,
            diff_sq: 0,
            pairs: 0,
            min: i32::MAX,
            max: i32::MIN,
        }
    }
}

impl BlockSums {
    fn incoherent(&self) -> bool {
        let n = (BLOCK * BLOCK) as f64;
        let mean = self.sum as f64 / n;
        let var = self.sum_sq as f64 / n - mean * mean;
        if var < (INCOHERENT_MIN_STD as f64).powi(2) {
            return false;
        }
        // For a stationary signal E[(a - b)^2] = 2 var (1 - rho) for neighbours a, b.
        let rho = 1.0 - self.diff_sq as f64 / self.pairs as f64 / (2.0 * var);
        rho < INCOHERENT_MAX_CORRELATION as f64
    }

    /// One exact luminance, neither black nor within the clipping knee.
    fn flat(&self) -> bool {
        self.min == self.max && self.min > 2 && self.max < CLIP_LEVEL as i32
    }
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
        let (blocks_x, blocks_y) = (width / BLOCK, height / BLOCK);
        let mut blocks = vec![BlockSums::default(); blocks_x * blocks_y];
        let shifts = 2 * MAX_SHEAR_PX + 1;
        let mut shear_cost = vec![0i64; shifts];
        let (mut near_rows, mut far_rows) = (0i64, 0i64);
        let mut repeat = [(0i64, 0i64); REPEAT_DIVISORS.len()];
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
            let row = &rows[ring * width..][..width];
            let above = (y >= 1).then(|| &rows[((y - 1) % 3) * width..][..width]);
            // A block's vertical pairs stay inside it: none across its top edge.
            let above_in_block = above.filter(|_| y % BLOCK != 0);
            if y < blocks_y * BLOCK {
                let block_row = &mut blocks[(y / BLOCK) * blocks_x..][..blocks_x];
                for (bx, b) in block_row.iter_mut().enumerate() {
                    let x0 = bx * BLOCK;
                    for x in x0..x0 + BLOCK {
                        let l = row[x] as i64;
                        b.sum += l;
                        b.sum_sq += l * l;
                        b.min = b.min.min(row[x]);
                        b.max = b.max.max(row[x]);
                        if x + 1 < x0 + BLOCK {
                            let d = l - row[x + 1] as i64;
                            b.diff_sq += d * d;
                            b.pairs += 1;
                        }
                        if let Some(up) = above_in_block {
                            let d = l - up[x] as i64;
                            b.diff_sq += d * d;
                            b.pairs += 1;
                        }
                    }
                }
            }
            if let Some(up) = above.filter(|_| y % SHEAR_ROW_STEP == 0) {
                // Every other column: the shear is a property of whole rows.
                for (k, cost) in shear_cost.iter_mut().enumerate() {
                    let mut sad = 0i64;
                    for x in (MAX_SHEAR_PX..width - MAX_SHEAR_PX).step_by(2) {
                        sad += (row[x] - up[x + k - MAX_SHEAR_PX]).abs() as i64;
                    }
                    *cost += sad;
                }
                if y >= 2 {
                    let two_up = &rows[((y - 2) % 3) * width..][..width];
                    for x in (0..width).step_by(2) {
                        near_rows += (row[x] - up[x]).abs() as i64;
                        far_rows += (row[x] - two_up[x]).abs() as i64;
                    }
                }
                for (d, (at_tile, beyond)) in REPEAT_DIVISORS.iter().zip(&mut repeat) {
                    let lag = width / d;
                    for x in (0..width - lag - REPEAT_REFERENCE_PX).step_by(2) {
                        *at_tile += (row[x] - row[x + lag]).abs() as i64;
                        *beyond += (row[x] - row[x + lag + REPEAT_REFERENCE_PX]).abs() as i64;
                    }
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
        let incoherent = blocks.iter().filter(|b| b.incoherent()).count();
        // Rows of blocks from the bottom up while each is flat at the one value of the lowest.
        let fill = blocks.last().filter(|b| b.flat()).map(|b| b.min);
        let filled_rows = blocks
            .chunks_exact(blocks_x.max(1))
            .rev()
            .take_while(|row| row.iter().all(|b| b.flat() && Some(b.min) == fill))
            .count();
        // A ratio of two sums of differences, 1 where the reference sum is 0 (a flat frame
        // is judged by the other checks).
        let ratio = |num: i64, den: i64| {
            if den > 0 {
                (num as f64 / den as f64) as f32
            } else {
                1.0
            }
        };
        // The best shift; ties go to the smallest shift, so a frame that lines up nowhere
        // (flat, or noise) reads as unsheared.
        let median_cost = {
            let mut sorted = shear_cost.clone();
            sorted.sort_unstable();
            sorted[shifts / 2]
        };
        let (best, best_cost) = (0..shifts)
            .map(|k| (k as i32 - MAX_SHEAR_PX as i32, shear_cost[k]))
            .min_by_key(|&(shift, cost)| (cost, shift.abs()))
            .expect("at least one shift");
        Ok(Self {
            width,
            height,
            mean_luma: (luma_sum as f64 / n / 255.0) as f32,
            clipped_fraction: (clipped as f64 / n) as f32,
            sharpness: (lap_sq as f64 / interior - lap_mean * lap_mean).max(0.0) as f32,
            incoherent_fraction: (incoherent as f64 / blocks.len().max(1) as f64) as f32,
            shear_px: best,
            shear_gain: ratio(best_cost, median_cost),
            filled_fraction: (filled_rows as f64 / blocks_y.max(1) as f64) as f32,
            comb_ratio: ratio(near_rows, far_rows),
            repeat_gain: repeat
                .iter()
                .map(|&(at_tile, beyond)| ratio(at_tile, beyond))
                .fold(f32::INFINITY, f32::min),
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
    CameraLost {
        message: String,
    },
    Garbled {
        incoherent_fraction: f32,
    },
    Sheared {
        shear_px: i32,
        shear_gain: f32,
    },
    Filled {
        filled_fraction: f32,
    },
    Combed {
        comb_ratio: f32,
    },
    Tiled {
        repeat_gain: f32,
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
            Fault::CameraLost { .. } => "camera stopped",
            Fault::Garbled { .. }
            | Fault::Sheared { .. }
            | Fault::Filled { .. }
            | Fault::Combed { .. }
            | Fault::Tiled { .. } => "camera fault",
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
            Fault::CameraLost { message } => format!("camera lost: {message}"),
            Fault::Garbled {
                incoherent_fraction,
            } => format!(
                "frame is not a camera image: {incoherent_fraction:.3} of its blocks are \
                 incoherent, like noise (limit {:.3}); a broken cable, a decoder fault or a \
                 wrong pixel format?",
                c.max_incoherent_fraction
            ),
            Fault::Sheared {
                shear_px,
                shear_gain,
            } => format!(
                "frame is sheared: its rows line up {shear_px} px apart (difference \
                 {shear_gain:.3} of the median shift's, limit {:.3}); a wrong frame size or \
                 stride?",
                c.max_shear_gain
            ),
            Fault::Filled { filled_fraction } => format!(
                "the lower {filled_fraction:.3} of the frame is one flat colour, as no sensor \
                 gives (limit {:.3}); a truncated frame?",
                c.max_filled_fraction
            ),
            Fault::Combed { comb_ratio } => format!(
                "alternate rows of the frame come from different places (neighbouring rows \
                 differ {comb_ratio:.2} times as much as rows two apart, limit {:.2}); another \
                 pixel format read as RGB?",
                c.max_comb_ratio
            ),
            Fault::Tiled { repeat_gain } => format!(
                "frame repeats itself across its width (difference {repeat_gain:.3} at a tile \
                 width, limit {:.3}); another pixel format read as RGB?",
                c.max_repeat_gain
            ),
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

    /// The camera stream ended or broke at `t_s` (a frame cut short, a read error): guidance
    /// is withdrawn at once, whatever came before.
    pub fn camera_lost(&mut self, t_s: f64, message: &str) -> Health {
        self.apply(
            t_s,
            Some(Fault::CameraLost {
                message: message.to_owned(),
            }),
        )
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
    // A frame that is not a camera image first: its other statistics mean nothing.
    if s.incoherent_fraction.is_nan() || s.incoherent_fraction > c.max_incoherent_fraction {
        Some(Fault::Garbled {
            incoherent_fraction: s.incoherent_fraction,
        })
    } else if s.shear_px != 0 && below(s.shear_gain, c.max_shear_gain) {
        Some(Fault::Sheared {
            shear_px: s.shear_px,
            shear_gain: s.shear_gain,
        })
    } else if s.filled_fraction > c.max_filled_fraction {
        Some(Fault::Filled {
            filled_fraction: s.filled_fraction,
        })
    } else if s.comb_ratio > c.max_comb_ratio {
        Some(Fault::Combed {
            comb_ratio: s.comb_ratio,
        })
    } else if below(s.repeat_gain, c.max_repeat_gain) {
        Some(Fault::Tiled {
            repeat_gain: s.repeat_gain,
        })
    } else if below(s.mean_luma, c.dark_mean_luma) {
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
    use crate::testkit::street_like;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const W: usize = 128;
    const H: usize = 64;

    /// Box blur of each channel, `r` pixels each way, repeated: a defocused lens.
    fn blurred(rgb: &[u8], r: usize, passes: usize) -> Vec<u8> {
        let mut g: Vec<f32> = rgb.iter().map(|&v| v as f32).collect();
        for _ in 0..passes {
            let src = g.clone();
            for y in 0..H {
                for x in 0..W {
                    for c in 0..3 {
                        let (mut s, mut n) = (0.0, 0.0);
                        for yy in y.saturating_sub(r)..(y + r + 1).min(H) {
                            for xx in x.saturating_sub(r)..(x + r + 1).min(W) {
                                s += src[(yy * W + xx) * 3 + c];
                                n += 1.0;
                            }
                        }
                        g[(y * W + x) * 3 + c] = s / n;
                    }
                }
            }
        }
        g.iter().map(|v| *v as u8).collect()
    }

    /// The street image with every level mapped into lo..=hi.
    fn squeezed(lo: u8, hi: u8) -> Vec<u8> {
        let span = (hi - lo) as f32 / 255.0;
        street_like(W, H, 0)
            .iter()
            .map(|&v| lo + (v as f32 * span) as u8)
            .collect()
    }

    fn stats_of(w: usize, h: usize, rgb: &[u8]) -> FrameStats {
        FrameStats::of_rgb(w, h, rgb).unwrap()
    }

    fn stats(rgb: &[u8]) -> FrameStats {
        stats_of(W, H, rgb)
    }

    fn good() -> FrameStats {
        stats(&street_like(W, H, 0))
    }

    fn dog() -> Watchdog {
        Watchdog::new(GuideConfig::default().watchdog)
    }

    #[test]
    fn statistics_of_known_frames() {
        let flat = stats(&[128u8; W * H * 3]);
        assert!((flat.mean_luma - 128.0 / 255.0).abs() < 1e-3);
        assert_eq!((flat.clipped_fraction, flat.sharpness), (0.0, 0.0));
        assert_eq!(flat.filled_fraction, 1.0);
        let sharp = good();
        let soft = stats(&blurred(&street_like(W, H, 0), 3, 4));
        assert!(
            sharp.sharpness > 15.0 && soft.sharpness < 15.0,
            "{sharp:?} {soft:?}"
        );
        assert_eq!(
            (
                sharp.incoherent_fraction,
                sharp.shear_px,
                sharp.filled_fraction
            ),
            (0.0, 0, 0.0),
            "{sharp:?}"
        );
        let limits = GuideConfig::default().watchdog;
        assert!(
            sharp.comb_ratio < 1.0 && sharp.repeat_gain > limits.max_repeat_gain,
            "{sharp:?}"
        );
        assert_eq!(stats(&[255u8; W * H * 3]).clipped_fraction, 1.0);
        assert!(FrameStats::of_rgb(W, H, &[0u8; 10]).is_err());
        assert!(FrameStats::of_rgb(usize::MAX, 3, &[]).is_err());
        // The least frame accepted, and one pixel less each way.
        assert!(
            FrameStats::of_rgb(MIN_FRAME_WIDTH, MIN_FRAME_HEIGHT, &street_like(W, H, 0)).is_ok()
        );
        let e = FrameStats::of_rgb(W - 1, H, &vec![0u8; (W - 1) * H * 3]).unwrap_err();
        assert!(e.to_string().contains("at least 128 x 64"), "{e}");
        assert!(FrameStats::of_rgb(W, H - 1, &vec![0u8; W * (H - 1) * 3]).is_err());
        assert!(FrameStats::of_rgb(8, 8, &[0u8; 192]).is_err());
    }

    #[test]
    fn each_trigger_stops_with_its_fault() {
        let cases: [(Result<FrameStats, &str>, f32, &str); 5] = [
            (Ok(stats(&squeezed(0, 30))), 0.9, "too dark"),
            (Ok(stats(&squeezed(225, 255))), 0.9, "too bright"),
            (
                Ok(stats(&blurred(&street_like(W, H, 0), 3, 4))),
                0.9,
                "picture blurred",
            ),
            (Ok(good()), 0.2, "scene unclear"),
            (Err("perception failed"), 0.9, "system error"),
        ];
        for (frame, conf, spoken) in cases {
            let mut w = dog();
            assert!(w.check(0.0, Ok(&good()), 0.9).available);
            let h = w.check(0.1, frame.as_ref().map_err(|e| *e), conf);
            assert!(!h.available && h.advice() == Some(Action::Stop), "{h:?}");
            assert_eq!(h.fault.as_ref().map(Fault::spoken), Some(spoken), "{h:?}");
            assert!(h.reason.starts_with("guidance unavailable"), "{}", h.reason);
        }
    }

    /// The bytes a broken camera link delivers, judged as the frame they are declared as.
    #[test]
    fn a_broken_camera_signal_is_a_camera_fault_whatever_the_network_thinks() {
        let clean = street_like(W, H, 0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let noise: Vec<u8> = (0..W * H * 3).map(|_| rng.random()).collect();
        let mut half_grey = clean.clone();
        half_grey[3 * W * H / 2..].fill(128);
        // A stream of clean frames read with rows 8 px too long.
        let stream: Vec<u8> = clean.iter().chain(&clean).copied().collect();
        let sheared = &stream[..3 * (W + 8) * H];
        // YUYV (2 bytes a pixel: luma, chroma alternating) read as RGB.
        let yuyv: Vec<u8> = clean
            .chunks_exact(3)
            .enumerate()
            .flat_map(|(i, p)| [p[1], if i % 2 == 0 { 110 } else { 150 }])
            .cycle()
            .take(3 * W * H)
            .collect();
        // 8-bit grey read as RGB: three frames' bytes in one.
        let grey: Vec<u8> = clean
            .chunks_exact(3)
            .map(|p| p[1])
            .cycle()
            .take(3 * W * H)
            .collect();
        let c = GuideConfig::default().watchdog;
        // Each corruption, and the statistic that must see it (others may see it first).
        type Seen<'a> = &'a dyn Fn(&FrameStats) -> bool;
        let cases: [(FrameStats, Seen, &str); 5] = [
            (
                stats(&noise),
                &|s| s.incoherent_fraction > c.max_incoherent_fraction,
                "noise",
            ),
            (
                stats(&half_grey),
                &|s| s.filled_fraction > c.max_filled_fraction,
                "grey half",
            ),
            (
                stats_of(W + 8, H, sheared),
                &|s| s.shear_px == 8 && s.shear_gain < c.max_shear_gain,
                "rows 8 px long",
            ),
            (stats(&yuyv), &|s| s.comb_ratio > c.max_comb_ratio, "YUYV"),
            (stats(&grey), &|s| s.repeat_gain < c.max_repeat_gain, "grey"),
        ];
        for (s, seen, fault) in cases {
            assert!(seen(&s), "{fault}: {s:?}");
            let mut w = dog();
            assert!(w.check(0.0, Ok(&good()), 0.9).available);
            // A network confident in nonsense does not bring guidance back.
            let h = w.check(0.1, Ok(&s), 1.0);
            assert!(
                !h.available && h.advice() == Some(Action::Stop),
                "{fault}: {s:?}"
            );
            let f = h.fault.as_ref().unwrap();
            assert_eq!(f.spoken(), "camera fault", "{fault}: {s:?}");
            assert!(w.image_fault(&s).is_some());
        }
    }

    #[test]
    fn a_lost_camera_stops_at_once() {
        let mut w = dog();
        assert!(w.check(0.0, Ok(&good()), 0.9).available);
        let h = w.camera_lost(0.1, "frame 3 cut short");
        assert!(!h.available && h.advice() == Some(Action::Stop), "{h:?}");
        assert_eq!(h.fault.as_ref().map(Fault::spoken), Some("camera stopped"));
        assert!(h.reason.contains("frame 3 cut short"), "{}", h.reason);
    }

    #[test]
    fn missing_frames_are_found_between_frames_and_at_the_next() {
        let good = good();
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
        let good = good();
        let dark = stats(&squeezed(0, 30));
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
        let good = good();
        let mut w = dog();
        assert!(!w.check(0.0, Ok(&good), f32::NAN).available);
        let mut w = dog();
        assert!(!w.check(f64::NAN, Ok(&good), 0.9).available);
    }
}
