//! How well the guide's watchdog tells a camera image from a broken camera signal: its false
//! alarms on clean rendered frames (by time of day and weather) and its misses on each
//! corruption of the same frames, with Wilson 95 % intervals.
//!
//! The corruptions are the faults a camera link really has, each made from a clean frame's
//! bytes as the fault would deliver them: random bytes (a broken cable, a decoder reading
//! garbage), a decoder that loses the lower half of the frame, frames read with the wrong row
//! length (a size or stride mismatch: every row shifted against the one above), and frames of
//! another pixel format read as RGB (RGBA, YUYV 4:2:2, 8-bit grey), whose rows drift against
//! the declared ones. Each is judged at the size it would be declared with, by the same
//! [`Watchdog::image_fault`] the pipeline asks before perception runs.

use crate::stats::wilson_interval;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use wayguard_datagen::dataset::{self, FrameName, Sidecar};
use wayguard_guide::config::WatchdogConfig;
use wayguard_guide::watchdog::{FrameStats, Watchdog};

/// A camera-link fault, made from a clean frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Corruption {
    /// Every byte random.
    Noise,
    /// The lower half random: a decoder that lost the rest of the frame.
    LowerHalfNoise,
    /// The lower half one flat grey, as libjpeg fills a truncated frame.
    LowerHalfGrey,
    /// Rows read `px` pixels too long (negative: too short): a size or stride mismatch.
    RowLength(i32),
    /// RGBA bytes read as RGB.
    RgbaAsRgb,
    /// YUYV 4:2:2 bytes (the common USB-camera format) read as RGB.
    YuyvAsRgb,
    /// 8-bit grey bytes read as RGB.
    GreyAsRgb,
}

/// Every corruption the evaluation applies, in report order.
pub const CORRUPTIONS: [Corruption; 10] = [
    Corruption::Noise,
    Corruption::LowerHalfNoise,
    Corruption::LowerHalfGrey,
    Corruption::RowLength(1),
    Corruption::RowLength(-1),
    Corruption::RowLength(8),
    Corruption::RowLength(-8),
    Corruption::RgbaAsRgb,
    Corruption::YuyvAsRgb,
    Corruption::GreyAsRgb,
];

impl Corruption {
    pub fn name(&self) -> String {
        match self {
            Corruption::Noise => "noise".into(),
            Corruption::LowerHalfNoise => "lower-half-noise".into(),
            Corruption::LowerHalfGrey => "lower-half-grey".into(),
            Corruption::RowLength(px) => format!("row-length{px:+}"),
            Corruption::RgbaAsRgb => "rgba-as-rgb".into(),
            Corruption::YuyvAsRgb => "yuyv-as-rgb".into(),
            Corruption::GreyAsRgb => "grey-as-rgb".into(),
        }
    }

    pub fn description(&self) -> String {
        match self {
            Corruption::Noise => {
                "every byte random (a broken cable, a decoder reading garbage)".into()
            }
            Corruption::LowerHalfNoise => "lower half random bytes (a decoder fault)".into(),
            Corruption::LowerHalfGrey => {
                "lower half flat grey (a truncated JPEG, as libjpeg fills it)".into()
            }
            Corruption::RowLength(px) => format!(
                "read with rows {} px too {} (a frame size or stride mismatch)",
                px.abs(),
                if *px > 0 { "long" } else { "short" }
            ),
            Corruption::RgbaAsRgb => "RGBA bytes read as RGB".into(),
            Corruption::YuyvAsRgb => "YUYV 4:2:2 bytes read as RGB".into(),
            Corruption::GreyAsRgb => "8-bit grey bytes read as RGB".into(),
        }
    }

    /// The frame this fault delivers from a clean `width` x `height` RGB frame, with the
    /// size it is declared with. A stream of frames is the clean frame repeated, so that a
    /// misread frame takes its missing bytes from the next one.
    pub fn apply(
        &self,
        rgb: &[u8],
        width: usize,
        height: usize,
        rng: &mut impl Rng,
    ) -> (usize, usize, Vec<u8>) {
        let n = width * height;
        let luma =
            |p: &[u8]| ((77 * p[0] as u32 + 150 * p[1] as u32 + 29 * p[2] as u32 + 128) >> 8) as u8;
        // The first `len` bytes of an endless repetition of `stream`.
        let repeated = |stream: Vec<u8>, len: usize| -> Vec<u8> {
            stream.iter().copied().cycle().take(len).collect()
        };
        match *self {
            Corruption::Noise => (width, height, (0..3 * n).map(|_| rng.random()).collect()),
            Corruption::LowerHalfNoise | Corruption::LowerHalfGrey => {
                let mut out = rgb.to_vec();
                let grey = self == &Corruption::LowerHalfGrey;
                for b in &mut out[3 * width * (height / 2)..] {
                    *b = if grey { 128 } else { rng.random() };
                }
                (width, height, out)
            }
            Corruption::RowLength(px) => {
                let w = (width as i64 + px as i64).max(1) as usize;
                let h = n / w;
                (w, h, repeated(rgb.to_vec(), 3 * w * h))
            }
            Corruption::RgbaAsRgb => {
                let rgba = rgb.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 255]);
                (width, height, rgba.take(3 * n).collect())
            }
            Corruption::YuyvAsRgb => {
                // BT.601 studio range, one U and V per two pixels.
                let mut yuyv = Vec::with_capacity(2 * n);
                for pair in rgb.chunks_exact(6) {
                    let (a, b) = (&pair[..3], &pair[3..]);
                    let y = |p: &[u8]| luma(p) as f32 * 219.0 / 255.0 + 16.0;
                    let mean = |c: usize| (a[c] as f32 + b[c] as f32) / 2.0;
                    let (r, g, bl) = (mean(0), mean(1), mean(2));
                    let u = 128.0 - 0.148 * r - 0.291 * g + 0.439 * bl;
                    let v = 128.0 + 0.439 * r - 0.368 * g - 0.071 * bl;
                    yuyv.extend([y(a) as u8, u as u8, y(b) as u8, v as u8]);
                }
                (width, height, repeated(yuyv, 3 * n))
            }
            Corruption::GreyAsRgb => {
                let grey = rgb.chunks_exact(3).map(luma).collect();
                (width, height, repeated(grey, 3 * n))
            }
        }
    }
}

/// Qualities of the JPEG round trips that are judged as clean frames too: recorded footage is
/// compressed, and a codec's smoothed blocks must not read as a broken signal.
pub const JPEG_QUALITIES: [u8; 2] = [50, 90];

/// `rgb` through a JPEG encoder at `quality` and back, as recorded footage reaches the guide.
fn jpeg_round_trip(
    rgb: &[u8],
    width: usize,
    height: usize,
    quality: u8,
) -> anyhow::Result<Vec<u8>> {
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let mut bytes = Vec::new();
    let side =
        |v: usize| u16::try_from(v).map_err(|_| anyhow::anyhow!("{v} px is too wide for JPEG"));
    jpeg_encoder::Encoder::new(&mut bytes, quality).encode(
        rgb,
        side(width)?,
        side(height)?,
        jpeg_encoder::ColorType::Rgb,
    )?;
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let decoded = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(&bytes), options)
        .decode()
        .map_err(|e| anyhow::anyhow!("JPEG round trip: {e}"))?;
    anyhow::ensure!(
        decoded.len() == rgb.len(),
        "JPEG round trip changed the size"
    );
    Ok(decoded)
}

/// The clean frames after a JPEG round trip.
#[derive(Clone, Debug, Serialize)]
pub struct JpegRow {
    pub quality: u8,
    pub frames: usize,
    /// Frames the signal checks called broken.
    pub false_alarms: usize,
    pub false_alarm_ci95: (f64, f64),
    /// Frames with any image fault, by fault.
    pub any_fault: BTreeMap<String, usize>,
}

/// Clean frames of one time of day and weather.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ConditionRow {
    pub time_of_day: String,
    pub weather: String,
    pub frames: usize,
    /// Frames with any image fault (dark, overexposed and blurred included).
    pub any_fault: usize,
    /// Frames the signal checks (garbled, sheared, filled, combed, tiled) called broken: the
    /// false alarms.
    pub false_alarms: usize,
}

/// One corruption over every frame.
#[derive(Clone, Debug, Serialize)]
pub struct CorruptionRow {
    pub corruption: String,
    pub description: String,
    pub frames: usize,
    /// Frames that got no image fault: guidance would have gone on.
    pub missed: usize,
    pub miss_rate: f64,
    pub miss_ci95: (f64, f64),
    /// How the caught ones were caught, by fault.
    pub caught_by: BTreeMap<String, usize>,
}

/// A statistic's spread over some frames.
#[derive(Clone, Debug, Serialize)]
pub struct Quantiles {
    pub min: f64,
    pub p01: f64,
    pub median: f64,
    pub p99: f64,
    pub max: f64,
}

impl Quantiles {
    fn of(mut v: Vec<f64>) -> Option<Self> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        Some(Self {
            min: v[0],
            p01: q(0.01),
            median: q(0.5),
            p99: q(0.99),
            max: v[v.len() - 1],
        })
    }
}

/// The evaluation's result.
#[derive(Clone, Debug, Serialize)]
pub struct WatchdogEval {
    pub data: String,
    pub split: String,
    pub frames: usize,
    pub seed: u64,
    pub config: WatchdogConfig,
    /// Clean frames the signal checks called broken, of `frames`.
    pub false_alarms: usize,
    pub false_alarm_rate: f64,
    pub false_alarm_ci95: (f64, f64),
    /// Clean frames with any image fault (dark night frames are meant to stop).
    pub clean_any_fault: BTreeMap<String, usize>,
    /// The clean frames after a JPEG round trip at each of [`JPEG_QUALITIES`].
    pub jpeg: Vec<JpegRow>,
    pub conditions: Vec<ConditionRow>,
    pub corruptions: Vec<CorruptionRow>,
    /// `incoherent_fraction` on clean frames and on each corruption.
    pub incoherent_fraction: BTreeMap<String, Quantiles>,
    /// `shear_gain` of the frames whose rows line up shifted (`shear_px` not 0), clean and
    /// per corruption.
    pub shear_gain_when_shifted: BTreeMap<String, Quantiles>,
    /// Median wall time of [`FrameStats::of_rgb`] on the first (up to) 50 clean frames, one
    /// after another, milliseconds: what the watchdog adds to every frame.
    pub stats_ms_median: f64,
    /// `filled_fraction`, `comb_ratio` and `repeat_gain`, clean and per corruption.
    pub filled_fraction: BTreeMap<String, Quantiles>,
    pub comb_ratio: BTreeMap<String, Quantiles>,
    pub repeat_gain: BTreeMap<String, Quantiles>,
}

/// What one frame (clean or corrupted) showed.
struct Judged {
    fault: Option<String>,
    signal_fault: bool,
    stats: FrameStats,
}

fn judge(dog: &Watchdog, width: usize, height: usize, rgb: &[u8]) -> Judged {
    match FrameStats::of_rgb(width, height, rgb) {
        Ok(stats) => {
            let fault = dog.image_fault(&stats);
            use wayguard_guide::watchdog::Fault;
            let signal_fault = matches!(
                fault,
                Some(
                    Fault::Garbled { .. }
                        | Fault::Sheared { .. }
                        | Fault::Filled { .. }
                        | Fault::Combed { .. }
                        | Fault::Tiled { .. }
                )
            );
            Judged {
                fault: fault.map(|f| fault_name(&f)),
                signal_fault,
                stats,
            }
        }
        // Refused outright (too small): caught, with every statistic unknown.
        Err(_) => Judged {
            fault: Some("refused".into()),
            signal_fault: true,
            stats: FrameStats {
                width,
                height,
                mean_luma: f32::NAN,
                clipped_fraction: f32::NAN,
                sharpness: f32::NAN,
                incoherent_fraction: f32::NAN,
                shear_px: 0,
                shear_gain: f32::NAN,
                filled_fraction: f32::NAN,
                comb_ratio: f32::NAN,
                repeat_gain: f32::NAN,
            },
        },
    }
}

fn fault_name(f: &wayguard_guide::watchdog::Fault) -> String {
    serde_json::to_value(f)
        .ok()
        .and_then(|v| v.get("fault").and_then(|n| n.as_str().map(str::to_owned)))
        .unwrap_or_else(|| "fault".into())
}

/// A frame's camera image as interleaved 8-bit RGB (alpha dropped).
fn read_rgb(root: &Path, name: &FrameName) -> anyhow::Result<(usize, usize, Vec<u8>)> {
    let path = name.image(root);
    let image = wayguard_core::image::read_png(&path)?;
    if image.channels < 3 || !image.data16.is_empty() {
        anyhow::bail!("{}: expected an 8-bit RGB image", path.display());
    }
    let rgb = image
        .data8
        .chunks_exact(image.channels)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    Ok((image.width, image.height, rgb))
}

/// Scores the watchdog with `config` on up to `max_frames` frames of `split` in the
/// Cityscapes-layout folder `root` (frames with wayguard sidecars give their conditions);
/// corruptions draw from a ChaCha8 generator seeded by `seed` and the frame's index, so the
/// result does not depend on the number of threads. `on_frame` is called after each frame.
pub fn evaluate(
    root: &Path,
    split: &str,
    max_frames: usize,
    seed: u64,
    config: WatchdogConfig,
    on_frame: impl Fn() + Sync,
) -> anyhow::Result<WatchdogEval> {
    let names: Vec<FrameName> = dataset::list_frames(root)?
        .into_iter()
        .filter(|f| f.split == split)
        .take(max_frames)
        .collect();
    if names.is_empty() {
        anyhow::bail!(
            "{}: no frames in split `{split}` (Cityscapes layout: leftImg8bit/{split}/CITY/...)",
            root.display()
        );
    }
    let dog = Watchdog::new(config);
    type PerFrame = (Option<(String, String)>, Judged, Vec<Judged>, Vec<Judged>);
    let judged: Vec<PerFrame> = names
        .par_iter()
        .enumerate()
        .map(|(i, name)| -> anyhow::Result<PerFrame> {
            let (w, h, rgb) = read_rgb(root, name)?;
            let conditions = std::fs::read_to_string(name.sidecar(root))
                .ok()
                .and_then(|t| serde_json::from_str::<Sidecar>(&t).ok())
                .map(|s| {
                    let c = s.conditions;
                    let word = |v: serde_json::Value| v.as_str().unwrap_or("?").to_owned();
                    (
                        word(serde_json::json!(c.time_of_day)),
                        word(serde_json::json!(c.weather)),
                    )
                });
            let mut rng = ChaCha8Rng::seed_from_u64(wayguard_sim::derive_seed(seed, 0, i as u64));
            let corrupted = CORRUPTIONS
                .iter()
                .map(|c| {
                    let (cw, ch, bytes) = c.apply(&rgb, w, h, &mut rng);
                    judge(&dog, cw, ch, &bytes)
                })
                .collect();
            let compressed = JPEG_QUALITIES
                .iter()
                .map(|&q| Ok(judge(&dog, w, h, &jpeg_round_trip(&rgb, w, h, q)?)))
                .collect::<anyhow::Result<_>>()?;
            on_frame();
            Ok((conditions, judge(&dog, w, h, &rgb), corrupted, compressed))
        })
        .collect::<anyhow::Result<_>>()?;

    let frames = judged.len();
    let mut stats_ms = Vec::new();
    for name in names.iter().take(50) {
        let (w, h, rgb) = read_rgb(root, name)?;
        let start = std::time::Instant::now();
        let _ = std::hint::black_box(FrameStats::of_rgb(w, h, &rgb));
        stats_ms.push(start.elapsed().as_secs_f64() * 1e3);
    }
    stats_ms.sort_by(f64::total_cmp);
    let mut conditions: BTreeMap<(String, String), ConditionRow> = BTreeMap::new();
    let mut clean_any_fault = BTreeMap::new();
    let mut false_alarms = 0;
    for (cond, clean, _, _) in &judged {
        let (t, w) = cond.clone().unwrap_or(("unknown".into(), "unknown".into()));
        let row = conditions
            .entry((t.clone(), w.clone()))
            .or_insert(ConditionRow {
                time_of_day: t,
                weather: w,
                ..ConditionRow::default()
            });
        row.frames += 1;
        if let Some(f) = &clean.fault {
            row.any_fault += 1;
            *clean_any_fault.entry(f.clone()).or_insert(0) += 1;
        }
        if clean.signal_fault {
            row.false_alarms += 1;
            false_alarms += 1;
        }
    }
    let quantiles = |pick: &dyn Fn(&Judged) -> Option<f64>, which: Option<usize>| {
        Quantiles::of(
            judged
                .iter()
                .filter_map(|(_, clean, corrupted, _)| pick(which.map_or(clean, |k| &corrupted[k])))
                .collect(),
        )
    };
    let incoherent = |j: &Judged| Some(j.stats.incoherent_fraction as f64);
    let shear = |j: &Judged| (j.stats.shear_px != 0).then_some(j.stats.shear_gain as f64);
    let flat = |j: &Judged| Some(j.stats.filled_fraction as f64);
    let comb = |j: &Judged| Some(j.stats.comb_ratio as f64);
    let repeat = |j: &Judged| Some(j.stats.repeat_gain as f64);
    let mut incoherent_fraction = BTreeMap::new();
    let mut shear_gain_when_shifted = BTreeMap::new();
    let (mut filled_fraction, mut comb_ratio, mut repeat_gain) =
        (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
    let labels = std::iter::once(("clean".to_owned(), None)).chain(
        CORRUPTIONS
            .iter()
            .enumerate()
            .map(|(k, c)| (c.name(), Some(k))),
    );
    for (label, which) in labels {
        if let Some(q) = quantiles(&incoherent, which) {
            incoherent_fraction.insert(label.clone(), q);
        }
        if let Some(q) = quantiles(&shear, which) {
            shear_gain_when_shifted.insert(label.clone(), q);
        }
        for (pick, table) in [
            (
                &flat as &dyn Fn(&Judged) -> Option<f64>,
                &mut filled_fraction,
            ),
            (&comb, &mut comb_ratio),
            (&repeat, &mut repeat_gain),
        ] {
            if let Some(q) = quantiles(pick, which) {
                table.insert(label.clone(), q);
            }
        }
    }
    let corruptions = CORRUPTIONS
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let mut caught_by = BTreeMap::new();
            let mut missed = 0;
            for (_, _, corrupted, _) in &judged {
                match &corrupted[k].fault {
                    Some(f) => *caught_by.entry(f.clone()).or_insert(0) += 1,
                    None => missed += 1,
                }
            }
            CorruptionRow {
                corruption: c.name(),
                description: c.description(),
                frames,
                missed,
                miss_rate: missed as f64 / frames as f64,
                miss_ci95: wilson_interval(missed, frames, 1.96),
                caught_by,
            }
        })
        .collect();
    let jpeg = JPEG_QUALITIES
        .iter()
        .enumerate()
        .map(|(k, &quality)| {
            let mut any_fault = BTreeMap::new();
            let mut false_alarms = 0;
            for (_, _, _, compressed) in &judged {
                if let Some(f) = &compressed[k].fault {
                    *any_fault.entry(f.clone()).or_insert(0) += 1;
                }
                false_alarms += compressed[k].signal_fault as usize;
            }
            JpegRow {
                quality,
                frames,
                false_alarms,
                false_alarm_ci95: wilson_interval(false_alarms, frames, 1.96),
                any_fault,
            }
        })
        .collect();
    Ok(WatchdogEval {
        data: root.display().to_string(),
        split: split.to_owned(),
        frames,
        seed,
        config,
        false_alarms,
        false_alarm_rate: false_alarms as f64 / frames as f64,
        false_alarm_ci95: wilson_interval(false_alarms, frames, 1.96),
        stats_ms_median: stats_ms[stats_ms.len() / 2],
        clean_any_fault,
        jpeg,
        conditions: conditions.into_values().collect(),
        corruptions,
        incoherent_fraction,
        shear_gain_when_shifted,
        filled_fraction,
        comb_ratio,
        repeat_gain,
    })
}

impl WatchdogEval {
    /// The tables as Markdown.
    pub fn markdown(&self) -> String {
        let pct = |v: f64| format!("{:.1}", 100.0 * v);
        let ci = |(lo, hi): (f64, f64)| format!("{}-{}", pct(lo), pct(hi));
        let mut out = String::new();
        let _ = writeln!(
            out,
            "Watchdog on {} frames of `{}` (split `{}`), corruption seed {}; signal limits: \
             max_incoherent_fraction {}, max_shear_gain {}, max_filled_fraction {}, \
             max_comb_ratio {}, max_repeat_gain {}.\n",
            self.frames,
            self.data,
            self.split,
            self.seed,
            self.config.max_incoherent_fraction,
            self.config.max_shear_gain,
            self.config.max_filled_fraction,
            self.config.max_comb_ratio,
            self.config.max_repeat_gain
        );
        let _ = writeln!(
            out,
            "False alarms of the signal checks (garbled, sheared, filled, combed, tiled) on \
             clean frames: {} of {} \
             ({} %, 95 % CI {} %). Clean frames with any image fault: {}. The statistics \
             cost {:.2} ms a frame (median of {} clean frames, one after another).\n",
            self.false_alarms,
            self.frames,
            pct(self.false_alarm_rate),
            ci(self.false_alarm_ci95),
            fault_counts(&self.clean_any_fault),
            self.stats_ms_median,
            self.frames.min(50)
        );
        for j in &self.jpeg {
            let _ = writeln!(
                out,
                "After a JPEG round trip at quality {}: {} signal false alarms of {} (95 % CI \
                 {} %); any image fault: {}.\n",
                j.quality,
                j.false_alarms,
                j.frames,
                ci(j.false_alarm_ci95),
                fault_counts(&j.any_fault)
            );
        }
        let _ = writeln!(
            out,
            "| time of day | weather | frames | any image fault | signal false alarms |\n\
             |---|---|---|---|---|"
        );
        for r in &self.conditions {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} |",
                r.time_of_day, r.weather, r.frames, r.any_fault, r.false_alarms
            );
        }
        let _ = writeln!(
            out,
            "\n| corruption | what it is | missed | miss % (95 % CI) | caught by |\n\
             |---|---|---|---|---|"
        );
        for r in &self.corruptions {
            let caught = fault_counts(&r.caught_by);
            let _ = writeln!(
                out,
                "| {} | {} | {} of {} | {} ({}) | {} |",
                r.corruption,
                r.description,
                r.missed,
                r.frames,
                pct(r.miss_rate),
                ci(r.miss_ci95),
                caught
            );
        }
        for (title, table) in [
            ("incoherent_fraction", &self.incoherent_fraction),
            (
                "shear_gain (frames whose rows line up shifted)",
                &self.shear_gain_when_shifted,
            ),
            ("filled_fraction", &self.filled_fraction),
            ("comb_ratio", &self.comb_ratio),
            ("repeat_gain", &self.repeat_gain),
        ] {
            let _ = writeln!(
                out,
                "\n{title}:\n\n| frames | min | p1 | median | p99 | max |\n|---|---|---|---|---|---|"
            );
            for (label, q) in table {
                let _ = writeln!(
                    out,
                    "| {label} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
                    q.min, q.p01, q.median, q.p99, q.max
                );
            }
        }
        out
    }
}

/// Counts by fault as "fault n, fault n", or "none".
fn fault_counts(counts: &BTreeMap<String, usize>) -> String {
    if counts.is_empty() {
        return "none".to_owned();
    }
    counts
        .iter()
        .map(|(f, n)| format!("{f} {n}"))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corruptions_keep_the_bytes_a_fault_would_deliver() {
        let (w, h) = (20, 10);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for c in CORRUPTIONS {
            let (cw, ch, bytes) = c.apply(&rgb, w, h, &mut rng);
            assert_eq!(bytes.len(), cw * ch * 3, "{c:?}");
        }
        // A row 8 px too long reads straight on through the clean bytes.
        let (cw, ch, bytes) = Corruption::RowLength(8).apply(&rgb, w, h, &mut rng);
        assert_eq!((cw, ch), (28, 7));
        assert_eq!(bytes[..], rgb[..bytes.len()]);
        // The upper half survives a lost lower half.
        let (_, _, bytes) = Corruption::LowerHalfGrey.apply(&rgb, w, h, &mut rng);
        assert_eq!(bytes[..3 * w * 5], rgb[..3 * w * 5]);
        assert!(bytes[3 * w * 5..].iter().all(|&b| b == 128));
        // Grey read as RGB: the first pixel's three bytes are three pixels' grey levels.
        let (_, _, bytes) = Corruption::GreyAsRgb.apply(&rgb, w, h, &mut rng);
        let luma = |p: &[u8]| (77 * p[0] as u32 + 150 * p[1] as u32 + 29 * p[2] as u32 + 128) >> 8;
        assert_eq!(bytes[1] as u32, luma(&rgb[3..6]));
    }
}
