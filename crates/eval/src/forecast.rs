//! Scoring danger forecasts: the reference's table 5.3 (and 5.8) for every method side by side,
//! IoU per horizon step, calibration of the fused confidence, paired margins of the learned
//! model over the baselines, and the streaming latency benchmark.
//!
//! Definitions (thesis eq. 5.10-5.14; where the thesis leaves a choice, the one taken):
//! * Per sequence and future step, pixels are counted over both dynamic classes (a pixel
//!   predicted as a vehicle where a person walks is a false positive and a false negative),
//!   with the forecast thresholded at the forecaster's threshold (0.5, or the ConvGRU's
//!   `model.threshold` chosen on the validation set by [`tune_threshold`]): TP, FP, FN.
//! * IoU = TP / (TP + FP + FN), Dice = F1 = 2 TP / (2 TP + FP + FN) (eq. 5.10 = 5.12),
//!   precision TP / (TP + FP), recall TP / (TP + FN); a ratio with a zero denominator (nothing
//!   there and nothing predicted) is undefined and left out, as cityscapesScripts leaves out
//!   classes without pixels. A sequence's value is the mean over its defined steps; the
//!   tables give the mean and the sample standard deviation over sequences.
//! * Temporal consistency (eq. 5.14): the mean IoU between consecutive thresholded forecast
//!   steps, pairs with both empty left out.
//! * Mean confidence and mean uncertainty: the fused confidence and the epistemic variance
//!   averaged over every pixel and step of a sequence. Obstacle confidence: the fused
//!   confidence averaged over the pixels forecast as a moving thing.
//! * IoU per horizon step: the mean over sequences where that step is defined.
//! * Calibration: the fused confidence against whether the thresholded forecast is right at
//!   the pixel (for every class), in 10 equal-width bins; expected calibration error (ECE,
//!   Guo et al. 2017) = Σ n_b / N |accuracy_b - confidence_b|, over all pixels and over the
//!   "dynamic" pixels where the forecast or the truth shows a moving thing (most pixels are
//!   empty road and sky that any forecaster gets right).

use crate::plot::{PlotError, Series, SeriesPanel, draw_series};
use crate::stats::{MeanCi, Spread, mean_ci, spread};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;
use wayguard_forecast::data::{SeqData, Source};
use wayguard_forecast::model::{ForecastNet, ModelConfig};
use wayguard_forecast::oracle::OracleMotion;
use wayguard_forecast::train::Validator;
use wayguard_forecast::{
    ConvGruForecaster, DYNAMIC_CHANNELS, Forecast, ForecastError, Forecaster, MaskFrame,
};

pub const CALIBRATION_BINS: usize = 10;

/// Pixel counts of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Counts {
    tp: u64,
    fp: u64,
    fn_: u64,
}

fn ratio(num: u64, den: u64) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// One sequence's scores; `None` where undefined.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SequenceScores {
    pub iou: Option<f64>,
    pub dice: Option<f64>,
    pub precision: Option<f64>,
    pub recall: Option<f64>,
    pub temporal_consistency: Option<f64>,
    pub confidence: f64,
    pub uncertainty: f64,
    pub obstacle_confidence: Option<f64>,
    pub iou_per_step: Vec<Option<f64>>,
}

fn mean_defined(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v.flatten() {
        s += x;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

/// Equal-width reliability bins.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    count: Vec<u64>,
    confidence: Vec<f64>,
    correct: Vec<u64>,
}

impl Default for Calibration {
    fn default() -> Self {
        Self {
            count: vec![0; CALIBRATION_BINS],
            confidence: vec![0.0; CALIBRATION_BINS],
            correct: vec![0; CALIBRATION_BINS],
        }
    }
}

/// One reliability bin as reported.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReliabilityBin {
    pub lo: f64,
    pub hi: f64,
    pub pixels: u64,
    pub mean_confidence: Option<f64>,
    pub accuracy: Option<f64>,
}

impl Calibration {
    pub fn add(&mut self, confidence: f32, correct: bool) {
        let b = ((confidence as f64 * CALIBRATION_BINS as f64) as usize).min(CALIBRATION_BINS - 1);
        self.count[b] += 1;
        self.confidence[b] += confidence as f64;
        self.correct[b] += u64::from(correct);
    }

    pub fn ece(&self) -> Option<f64> {
        let n: u64 = self.count.iter().sum();
        if n == 0 {
            return None;
        }
        let mut e = 0.0;
        for b in 0..CALIBRATION_BINS {
            if self.count[b] > 0 {
                let c = self.count[b] as f64;
                e += c / n as f64 * (self.correct[b] as f64 / c - self.confidence[b] / c).abs();
            }
        }
        Some(e)
    }

    pub fn bins(&self) -> Vec<ReliabilityBin> {
        (0..CALIBRATION_BINS)
            .map(|b| {
                let c = self.count[b];
                ReliabilityBin {
                    lo: b as f64 / CALIBRATION_BINS as f64,
                    hi: (b + 1) as f64 / CALIBRATION_BINS as f64,
                    pixels: c,
                    mean_confidence: (c > 0).then(|| self.confidence[b] / c as f64),
                    accuracy: ratio(self.correct[b], c),
                }
            })
            .collect()
    }
}

/// Scores a forecast against the truth of its steps (0/1 bytes [C, H, W] each), adding every
/// pixel to the calibration bins.
pub fn score(
    f: &Forecast,
    truth: &[&[u8]],
    threshold: f32,
    all: &mut Calibration,
    dynamic: &mut Calibration,
) -> SequenceScores {
    let k = f.steps().min(truth.len());
    let n = f.width() * f.height();
    let mut counts = vec![Counts::default(); k];
    let (mut conf_sum, mut unc_sum) = (0.0f64, 0.0f64);
    let (mut obstacle_sum, mut obstacle_n) = (0.0f64, 0u64);
    let mut positive: Vec<Vec<bool>> = Vec::with_capacity(k);
    for (step, c) in counts.iter_mut().enumerate() {
        let p = f.step_masks(step);
        let y = truth[step];
        let conf = f.confidence_map(step);
        let var = f.variance_map(step);
        let mut pos = vec![false; n];
        for i in 0..n {
            let mut right = true;
            let (mut any_p, mut any_y) = (false, false);
            for ch in 0..DYNAMIC_CHANNELS {
                let (pp, yy) = (p[ch * n + i] > threshold, y[ch * n + i] != 0);
                match (pp, yy) {
                    (true, true) => c.tp += 1,
                    (true, false) => c.fp += 1,
                    (false, true) => c.fn_ += 1,
                    (false, false) => {}
                }
                right &= pp == yy;
                any_p |= pp;
                any_y |= yy;
            }
            all.add(conf[i], right);
            if any_p || any_y {
                dynamic.add(conf[i], right);
            }
            if any_p {
                obstacle_sum += conf[i] as f64;
                obstacle_n += 1;
            }
            pos[i] = any_p;
            conf_sum += conf[i] as f64;
            unc_sum += var[i] as f64;
        }
        positive.push(pos);
    }
    let iou: Vec<Option<f64>> = counts
        .iter()
        .map(|c| ratio(c.tp, c.tp + c.fp + c.fn_))
        .collect();
    let tc = mean_defined(positive.windows(2).map(|w| {
        let inter = w[0].iter().zip(&w[1]).filter(|(a, b)| **a && **b).count() as u64;
        let union = w[0].iter().zip(&w[1]).filter(|(a, b)| **a || **b).count() as u64;
        ratio(inter, union)
    }));
    let total = (k * n).max(1) as f64;
    SequenceScores {
        iou: mean_defined(iou.iter().copied()),
        dice: mean_defined(
            counts
                .iter()
                .map(|c| ratio(2 * c.tp, 2 * c.tp + c.fp + c.fn_)),
        ),
        precision: mean_defined(counts.iter().map(|c| ratio(c.tp, c.tp + c.fp))),
        recall: mean_defined(counts.iter().map(|c| ratio(c.tp, c.tp + c.fn_))),
        temporal_consistency: tc,
        confidence: conf_sum / total,
        uncertainty: unc_sum / total,
        obstacle_confidence: (obstacle_n > 0).then(|| obstacle_sum / obstacle_n as f64),
        iou_per_step: iou,
    }
}

/// Mean and sample standard deviation over the sequences where a value is defined.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    pub std: f64,
    pub n: usize,
}

fn stat(v: impl Iterator<Item = Option<f64>>) -> Stat {
    let xs: Vec<f64> = v.flatten().collect();
    let n = xs.len();
    if n == 0 {
        return Stat {
            mean: f64::NAN,
            std: f64::NAN,
            n,
        };
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    let std = if n > 1 {
        (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0)).sqrt()
    } else {
        0.0
    };
    Stat { mean, std, n }
}

/// Everything reported for one method.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodReport {
    pub method: String,
    /// Probability above which a pixel was scored as occupied.
    pub threshold: f64,
    pub sequences: usize,
    pub mean_iou: f64,
    pub mean_iou_std: f64,
    pub mean_dice: f64,
    pub mean_dice_std: f64,
    pub mean_precision: f64,
    pub mean_precision_std: f64,
    pub mean_recall: f64,
    pub mean_recall_std: f64,
    pub mean_f1: f64,
    pub mean_f1_std: f64,
    pub temporal_consistency: f64,
    pub temporal_consistency_std: f64,
    pub mean_confidence: f64,
    pub mean_confidence_std: f64,
    pub mean_uncertainty: f64,
    pub mean_uncertainty_std: f64,
    pub obstacle_confidence: f64,
    pub obstacle_confidence_std: f64,
    /// Mean IoU at each future step 1..K.
    pub iou_per_horizon: Vec<f64>,
    pub ece: Option<f64>,
    pub ece_dynamic: Option<f64>,
    pub reliability: Vec<ReliabilityBin>,
    pub reliability_dynamic: Vec<ReliabilityBin>,
    #[serde(skip)]
    scores: Vec<SequenceScores>,
}

impl MethodReport {
    fn new(
        method: &str,
        threshold: f32,
        scores: Vec<SequenceScores>,
        all: &Calibration,
        dynamic: &Calibration,
    ) -> Self {
        let s = &scores;
        let iou = stat(s.iter().map(|x| x.iou));
        let dice = stat(s.iter().map(|x| x.dice));
        let precision = stat(s.iter().map(|x| x.precision));
        let recall = stat(s.iter().map(|x| x.recall));
        let tc = stat(s.iter().map(|x| x.temporal_consistency));
        let conf = stat(s.iter().map(|x| Some(x.confidence)));
        let unc = stat(s.iter().map(|x| Some(x.uncertainty)));
        let obst = stat(s.iter().map(|x| x.obstacle_confidence));
        let k = s.iter().map(|x| x.iou_per_step.len()).max().unwrap_or(0);
        let iou_per_horizon = (0..k)
            .map(|j| stat(s.iter().map(|x| x.iou_per_step.get(j).copied().flatten())).mean)
            .collect();
        Self {
            method: method.to_owned(),
            threshold: (f64::from(threshold) * 1e4).round() / 1e4,
            sequences: s.len(),
            mean_iou: iou.mean,
            mean_iou_std: iou.std,
            mean_dice: dice.mean,
            mean_dice_std: dice.std,
            mean_precision: precision.mean,
            mean_precision_std: precision.std,
            mean_recall: recall.mean,
            mean_recall_std: recall.std,
            // F1 = Dice step by step (eq. 5.10 = 5.12).
            mean_f1: dice.mean,
            mean_f1_std: dice.std,
            temporal_consistency: tc.mean,
            temporal_consistency_std: tc.std,
            mean_confidence: conf.mean,
            mean_confidence_std: conf.std,
            mean_uncertainty: unc.mean,
            mean_uncertainty_std: unc.std,
            obstacle_confidence: obst.mean,
            obstacle_confidence_std: obst.std,
            iou_per_horizon,
            ece: all.ece(),
            ece_dynamic: dynamic.ece(),
            reliability: all.bins(),
            reliability_dynamic: dynamic.bins(),
            scores,
        }
    }
}

/// The learned model's paired advantage over one baseline: per-sequence differences of mean
/// IoU and of last-step IoU, with normal 95 % intervals, over sequences where both are
/// defined.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Margin {
    pub method: String,
    pub baseline: String,
    pub mean_iou_gain: MeanCi,
    pub last_step_iou_gain: MeanCi,
    pub sequences: usize,
    pub last_step_sequences: usize,
}

fn paired(
    a: &[SequenceScores],
    b: &[SequenceScores],
    pick: impl Fn(&SequenceScores) -> Option<f64>,
) -> Vec<f64> {
    a.iter()
        .zip(b)
        .filter_map(|(x, y)| Some(pick(x)? - pick(y)?))
        .collect()
}

/// The whole evaluation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ForecastReport {
    pub sequences: usize,
    pub steps: usize,
    pub step_s: f64,
    pub methods: Vec<MethodReport>,
    pub margins: Vec<Margin>,
}

/// Forecasts every sequence of `source` (the first `limit`) with every forecaster from its
/// history and scores against the truth; `on_sequence(i)` after each.
pub fn evaluate(
    forecasters: &mut [Box<dyn Forecaster>],
    oracles: &[OracleMotion],
    source: &Source,
    limit: Option<usize>,
    on_sequence: &mut dyn FnMut(usize),
) -> Result<ForecastReport, ForecastError> {
    let first = forecasters
        .first()
        .ok_or_else(|| ForecastError::Input("no forecaster to evaluate".into()))?
        .spec()
        .clone();
    for f in forecasters.iter() {
        let s = f.spec();
        if (s.width, s.height, s.future, s.past)
            != (first.width, first.height, first.future, first.past)
        {
            return Err(ForecastError::Input(format!(
                "{} forecasts {} steps of {}x{} from {} frames; {} forecasts {} of {}x{} from {}",
                f.name(),
                s.future,
                s.width,
                s.height,
                s.past,
                forecasters[0].name(),
                first.future,
                first.width,
                first.height,
                first.past
            )));
        }
    }
    let context = forecasters.iter().any(|f| f.spec().context);
    let n = limit.unwrap_or(usize::MAX).min(source.len());
    let rows = forecasters.len() + oracles.len();
    let mut scores: Vec<Vec<SequenceScores>> = vec![Vec::with_capacity(n); rows];
    let mut cal_all = vec![Calibration::default(); rows];
    let mut cal_dyn = vec![Calibration::default(); rows];
    for i in 0..n {
        let s: SeqData = source.get(i)?;
        if s.past < first.past || s.frames - s.past < first.future {
            return Err(ForecastError::Input(format!(
                "sequence {i} has {} + {} frames; the forecasters need {} + {}",
                s.past,
                s.frames - s.past,
                first.past,
                first.future
            )));
        }
        let history: Vec<MaskFrame> = s.history(first.past, context)?;
        let truth: Vec<&[u8]> = (0..first.future).map(|k| s.future(k)).collect();
        for (m, f) in forecasters.iter_mut().enumerate() {
            let fc = f.forecast(&history)?;
            let t = f.threshold();
            scores[m].push(score(&fc, &truth, t, &mut cal_all[m], &mut cal_dyn[m]));
        }
        for (j, o) in oracles.iter().enumerate() {
            let m = forecasters.len() + j;
            let fc = o.forecast(&s, first.future, first.step_s)?;
            scores[m].push(score(&fc, &truth, 0.5, &mut cal_all[m], &mut cal_dyn[m]));
        }
        on_sequence(i + 1);
    }
    let rows: Vec<(&'static str, f32)> = forecasters
        .iter()
        .map(|f| (f.name(), f.threshold()))
        .chain(oracles.iter().map(|o| (o.name(), 0.5)))
        .collect();
    let methods: Vec<MethodReport> = rows
        .into_iter()
        .zip(scores)
        .zip(cal_all.iter().zip(&cal_dyn))
        .map(|(((name, t), s), (a, d))| MethodReport::new(name, t, s, a, d))
        .collect();
    let mut margins = Vec::new();
    if let Some(learned) = methods.iter().find(|m| m.method == "convgru") {
        for b in methods.iter().filter(|m| m.method != "convgru") {
            let gain = paired(&learned.scores, &b.scores, |x| x.iou);
            let last = paired(&learned.scores, &b.scores, |x| {
                x.iou_per_step.last().copied().flatten()
            });
            margins.push(Margin {
                method: learned.method.clone(),
                baseline: b.method.clone(),
                mean_iou_gain: mean_ci(&gain),
                last_step_iou_gain: mean_ci(&last),
                sequences: gain.len(),
                last_step_sequences: last.len(),
            });
        }
    }
    Ok(ForecastReport {
        sequences: n,
        steps: first.future,
        step_s: first.step_s,
        methods,
        margins,
    })
}

/// Mean IoU over sequences at each candidate mask threshold, and the best.
#[derive(Clone, Debug, Serialize)]
pub struct ThresholdSweep {
    pub sequences: usize,
    pub thresholds: Vec<f64>,
    pub mean_iou: Vec<f64>,
    /// The threshold of the highest mean IoU (the lower one on a tie).
    pub best: f64,
    pub best_mean_iou: f64,
    /// Mean IoU at 0.5, for comparison.
    pub mean_iou_at_half: f64,
}

/// Candidate thresholds 0.05, 0.10, ..., 0.95 (0.5 among them).
pub fn threshold_grid() -> Vec<f32> {
    (1..20).map(|k| k as f32 / 20.0).collect()
}

/// Chooses a forecaster's mask threshold on `source` (a validation set, never a test set):
/// the candidate of [`threshold_grid`] with the highest mean IoU over sequences, each
/// sequence forecast once and scored at every candidate.
pub fn tune_threshold(
    forecaster: &mut dyn Forecaster,
    source: &Source,
    limit: Option<usize>,
    on_sequence: &mut dyn FnMut(usize),
) -> Result<ThresholdSweep, ForecastError> {
    let spec = forecaster.spec().clone();
    let grid = threshold_grid();
    let n = limit.unwrap_or(usize::MAX).min(source.len());
    let mut per: Vec<Vec<SequenceScores>> = vec![Vec::with_capacity(n); grid.len()];
    let (mut all, mut dynamic) = (Calibration::default(), Calibration::default());
    for i in 0..n {
        let s: SeqData = source.get(i)?;
        let history = s.history(spec.past, spec.context)?;
        let truth: Vec<&[u8]> = (0..spec.future).map(|k| s.future(k)).collect();
        let fc = forecaster.forecast(&history)?;
        for (scores, &t) in per.iter_mut().zip(&grid) {
            scores.push(score(&fc, &truth, t, &mut all, &mut dynamic));
        }
        on_sequence(i + 1);
    }
    let mean_iou: Vec<f64> = per
        .iter()
        .map(|scores| stat(scores.iter().map(|x| x.iou)).mean)
        .collect();
    let (best, best_iou) =
        grid.iter()
            .zip(&mean_iou)
            .fold((0.5f32, f64::NEG_INFINITY), |acc, (&t, &v)| {
                if v > acc.1 { (t, v) } else { acc }
            });
    let half = grid
        .iter()
        .position(|&t| t == 0.5)
        .map_or(f64::NAN, |i| mean_iou[i]);
    Ok(ThresholdSweep {
        sequences: n,
        thresholds: grid.iter().map(|&t| f64::from(t)).collect(),
        mean_iou,
        best: f64::from(best),
        best_mean_iou: best_iou,
        mean_iou_at_half: half,
    })
}

impl ForecastReport {
    /// JSON: one object per method keyed by its name, plus the margins.
    pub fn to_json(&self) -> serde_json::Value {
        let mut obj = serde_json::Map::new();
        for m in &self.methods {
            obj.insert(
                m.method.clone(),
                serde_json::to_value(m).expect("serialises"),
            );
        }
        obj.insert(
            "margins".into(),
            serde_json::to_value(&self.margins).expect("serialises"),
        );
        obj.insert("sequences".into(), self.sequences.into());
        obj.insert("steps".into(), self.steps.into());
        obj.insert("step_s".into(), self.step_s.into());
        serde_json::Value::Object(obj)
    }

    /// Markdown: table 5.3 side by side, IoU per horizon, calibration, margins.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let names: Vec<&str> = self.methods.iter().map(|m| m.method.as_str()).collect();
        s += &format!(
            "Forecast metrics over {} held-out sequences, {} steps of {} s (mean ± std over sequences)\n\n",
            self.sequences, self.steps, self.step_s
        );
        s += &format!(
            "| metric | {} |\n|---|{}\n",
            names.join(" | "),
            "---|".repeat(names.len())
        );
        let row = |label: &str, f: &dyn Fn(&MethodReport) -> (f64, f64)| {
            let cells: Vec<String> = self
                .methods
                .iter()
                .map(|m| {
                    let (a, b) = f(m);
                    format!("{a:.4} ± {b:.4}")
                })
                .collect();
            format!("| {label} | {} |\n", cells.join(" | "))
        };
        s += &format!(
            "| Number of sequences | {} |\n",
            self.methods
                .iter()
                .map(|m| m.sequences.to_string())
                .collect::<Vec<_>>()
                .join(" | ")
        );
        s += &format!(
            "| Mask threshold | {} |\n",
            self.methods
                .iter()
                .map(|m| format!("{:.2}", m.threshold))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        s += &row("Mean IoU", &|m| (m.mean_iou, m.mean_iou_std));
        s += &row("Mean Dice", &|m| (m.mean_dice, m.mean_dice_std));
        s += &row("Mean Precision", &|m| {
            (m.mean_precision, m.mean_precision_std)
        });
        s += &row("Mean Recall", &|m| (m.mean_recall, m.mean_recall_std));
        s += &row("Mean F1 Score", &|m| (m.mean_f1, m.mean_f1_std));
        s += &row("Mean Temporal Consistency", &|m| {
            (m.temporal_consistency, m.temporal_consistency_std)
        });
        s += &row("Mean Confidence", &|m| {
            (m.mean_confidence, m.mean_confidence_std)
        });
        s += &row("Mean Uncertainty", &|m| {
            (m.mean_uncertainty, m.mean_uncertainty_std)
        });
        s += &row("Obstacle Confidence", &|m| {
            (m.obstacle_confidence, m.obstacle_confidence_std)
        });
        let opt = |v: Option<f64>| v.map_or("-".to_owned(), |x| format!("{x:.4}"));
        s += &format!(
            "| ECE (all pixels) | {} |\n",
            self.methods
                .iter()
                .map(|m| opt(m.ece))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        s += &format!(
            "| ECE (dynamic pixels) | {} |\n",
            self.methods
                .iter()
                .map(|m| opt(m.ece_dynamic))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        s += "\nIoU per horizon step\n\n";
        s += &format!(
            "| step | t (s) | {} |\n|---|---|{}\n",
            names.join(" | "),
            "---|".repeat(names.len())
        );
        for k in 0..self.steps {
            let cells: Vec<String> = self
                .methods
                .iter()
                .map(|m| {
                    m.iou_per_horizon
                        .get(k)
                        .map_or("-".into(), |v| format!("{v:.4}"))
                })
                .collect();
            s += &format!(
                "| {} | {:.2} | {} |\n",
                k + 1,
                (k + 1) as f64 * self.step_s,
                cells.join(" | ")
            );
        }
        if !self.margins.is_empty() {
            s += "\nPaired gain of the ConvGRU over each baseline (per-sequence difference, 95 % CI)\n\n";
            s += "| baseline | mean IoU gain | last-step IoU gain |\n|---|---|---|\n";
            for m in &self.margins {
                let ci = |c: &MeanCi| format!("{:+.4} ({:+.4} .. {:+.4})", c.mean, c.lo95, c.hi95);
                s += &format!(
                    "| {} | {} | {} |\n",
                    m.baseline,
                    ci(&m.mean_iou_gain),
                    ci(&m.last_step_iou_gain)
                );
            }
        }
        s
    }

    /// IoU per horizon step, one line per method.
    pub fn plot_per_horizon(&self, out: &Path) -> Result<(), PlotError> {
        let panel = SeriesPanel {
            title: "mean IoU by horizon (seconds ahead)".into(),
            series: self
                .methods
                .iter()
                .map(|m| Series {
                    name: m.method.clone(),
                    points: m
                        .iou_per_horizon
                        .iter()
                        .enumerate()
                        .map(|(k, &v)| ((k + 1) as f64 * self.step_s, v))
                        .collect(),
                })
                .collect(),
            log_y: false,
            y_range: None,
        };
        draw_series(&[panel], "forecast IoU per horizon", 1, out)
    }

    /// Reliability diagrams (accuracy against confidence per bin), all pixels and dynamic
    /// pixels, one line per method and the diagonal of perfect calibration.
    pub fn plot_reliability(&self, out: &Path) -> Result<(), PlotError> {
        let lines = |dynamic: bool| -> Vec<Series> {
            let mut v = vec![Series {
                name: "perfect".into(),
                points: vec![(0.0, 0.0), (1.0, 1.0)],
            }];
            v.extend(self.methods.iter().map(|m| {
                Series {
                    name: m.method.clone(),
                    points: if dynamic {
                        &m.reliability_dynamic
                    } else {
                        &m.reliability
                    }
                    .iter()
                    .filter_map(|b| Some((b.mean_confidence?, b.accuracy?)))
                    .collect(),
                }
            }));
            v
        };
        let panels = [
            SeriesPanel {
                title: "accuracy vs fused confidence, all pixels".into(),
                series: lines(false),
                log_y: false,
                y_range: Some((0.0, 1.0)),
            },
            SeriesPanel {
                title: "accuracy vs fused confidence, dynamic pixels".into(),
                series: lines(true),
                log_y: false,
                y_range: Some((0.0, 1.0)),
            },
        ];
        draw_series(&panels, "forecast reliability diagram", 2, out)
    }
}

/// Validation during training: deterministic forecasts (no MC dropout) of the first
/// `limit` sequences; metrics `tuned_mean_iou` (the key: the mean IoU at the best threshold
/// of [`threshold_grid`], see [`tune_threshold`]), `tuned_threshold`, and at the model's own
/// threshold `mean_iou`, `last_step_iou` and `mean_dice`.
pub struct ForecastValidator {
    pub source: Source,
    pub limit: usize,
}

impl Validator for ForecastValidator {
    fn validate(
        &mut self,
        net: &ForecastNet,
        config: &ModelConfig,
        _step: u64,
    ) -> Result<BTreeMap<String, f64>, ForecastError> {
        let mut cfg = config.clone();
        cfg.mc_samples = 1;
        let mut f: Vec<Box<dyn Forecaster>> = vec![Box::new(ConvGruForecaster::new(
            net.clone(),
            cfg,
            wayguard_forecast::Device::flex(),
        ))];
        let r = evaluate(&mut f, &[], &self.source, Some(self.limit), &mut |_| {})?;
        let sweep = tune_threshold(f[0].as_mut(), &self.source, Some(self.limit), &mut |_| {})?;
        let m = &r.methods[0];
        Ok(BTreeMap::from([
            ("tuned_mean_iou".to_owned(), sweep.best_mean_iou),
            ("tuned_threshold".to_owned(), sweep.best),
            ("mean_iou".to_owned(), m.mean_iou),
            (
                "last_step_iou".to_owned(),
                m.iou_per_horizon.last().copied().unwrap_or(f64::NAN),
            ),
            ("mean_dice".to_owned(), m.mean_dice),
        ]))
    }
    fn key_metric(&self) -> &str {
        "tuned_mean_iou"
    }
}

/// Streaming latency: after `warmup` pushes, the wall time of each further push (one encoder
/// step plus the rollout and MC passes), in milliseconds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StreamBench {
    pub method: String,
    pub width: usize,
    pub height: usize,
    pub steps: usize,
    pub repeats: usize,
    pub threads: usize,
    pub push_ms: Spread,
}

pub fn bench_streaming(
    f: &mut dyn Forecaster,
    frames: &[MaskFrame],
    warmup: usize,
    on_push: &mut dyn FnMut(),
) -> Result<StreamBench, ForecastError> {
    f.reset();
    let mut times = Vec::with_capacity(frames.len());
    for (i, frame) in frames.iter().enumerate() {
        let t = Instant::now();
        let fc = f.push(frame)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        // Keep the forecast alive until timed, so no work is skipped.
        std::hint::black_box(&fc);
        if i >= warmup {
            times.push(ms);
        }
        on_push();
    }
    let spec = f.spec();
    Ok(StreamBench {
        method: f.name().to_owned(),
        width: spec.width,
        height: spec.height,
        steps: spec.future,
        repeats: times.len(),
        threads: rayon::current_num_threads(),
        push_ms: spread(&times),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn forecast_of(masks: Vec<f32>, w: usize, h: usize, conf: f32) -> Forecast {
        let k = masks.len() / (DYNAMIC_CHANNELS * w * h);
        Forecast::new(
            w,
            h,
            0.25,
            masks,
            vec![conf; k * w * h],
            vec![0.0; k * w * h],
        )
        .unwrap()
    }

    #[test]
    fn metrics_match_hand_counts() {
        // 2x1 image, one step. Vehicle channel: predicted [1, 1], truth [1, 0]; person channel:
        // predicted [0, 0], truth [0, 1]: TP 1, FP 1, FN 1.
        let f = forecast_of(vec![1.0, 1.0, 0.0, 0.0], 2, 1, 0.8);
        let truth: Vec<u8> = vec![1, 0, 0, 1];
        let (mut a, mut d) = (Calibration::default(), Calibration::default());
        let s = score(&f, &[&truth], 0.5, &mut a, &mut d);
        assert!((s.iou.unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert!((s.dice.unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(s.precision, Some(0.5));
        assert_eq!(s.recall, Some(0.5));
        assert_eq!(s.temporal_consistency, None);
        assert!((s.obstacle_confidence.unwrap() - 0.8).abs() < 1e-6);
        // Pixel 0 right, pixel 1 wrong (vehicle predicted where a person is), both at 0.8.
        assert!((a.ece().unwrap() - 0.3).abs() < 1e-6);
    }

    #[test]
    fn empty_steps_are_undefined_and_temporal_consistency_uses_predictions() {
        // Two steps on a 2x1 image: step 0 predicts pixel 0, step 1 pixels 0 and 1; truth empty
        // at step 0 and pixel 0 at step 1.
        let f = forecast_of(vec![1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0], 2, 1, 1.0);
        let t0: Vec<u8> = vec![0; 4];
        let t1: Vec<u8> = vec![1, 0, 0, 0];
        let (mut a, mut d) = (Calibration::default(), Calibration::default());
        let s = score(&f, &[&t0, &t1], 0.5, &mut a, &mut d);
        assert_eq!(s.iou_per_step, vec![Some(0.0), Some(0.5)]);
        assert_eq!(s.temporal_consistency, Some(0.5));
        let nothing = forecast_of(vec![0.0; 4], 2, 1, 1.0);
        let s = score(&nothing, &[&t0], 0.5, &mut a, &mut d);
        assert_eq!((s.iou, s.precision, s.recall), (None, None, None));
    }

    /// Forecasts the last frame at probability 0.3 for every step.
    struct Unsure {
        spec: wayguard_forecast::ForecastSpec,
        last: Option<MaskFrame>,
    }

    impl Forecaster for Unsure {
        fn name(&self) -> &'static str {
            "unsure"
        }
        fn spec(&self) -> &wayguard_forecast::ForecastSpec {
            &self.spec
        }
        fn reset(&mut self) {
            self.last = None;
        }
        fn observe(&mut self, frame: &MaskFrame) -> Result<(), ForecastError> {
            self.last = Some(frame.clone());
            Ok(())
        }
        fn predict(&mut self) -> Result<Forecast, ForecastError> {
            let (w, h, k) = (self.spec.width, self.spec.height, self.spec.future);
            let last = self.last.as_ref().expect("observed");
            let masks: Vec<f32> = (0..k)
                .flat_map(|_| last.dynamic().iter().map(|v| 0.3 * v))
                .collect();
            Forecast::new(
                w,
                h,
                0.25,
                masks,
                vec![1.0; k * w * h],
                vec![0.0; k * w * h],
            )
        }
    }

    #[test]
    fn the_tuned_threshold_keeps_what_an_unsure_forecaster_gets_right() {
        // Still things: the truth is the last frame, forecast at 0.3. At 0.5 nothing is
        // predicted (IoU 0); below 0.3 everything is right (IoU 1).
        let (w, h, past, future) = (8usize, 4usize, 2usize, 2usize);
        let mut masks = vec![0u8; (past + future) * DYNAMIC_CHANNELS * w * h];
        for t in 0..past + future {
            masks[t * DYNAMIC_CHANNELS * w * h + 9] = 1;
        }
        let seq = SeqData {
            width: w,
            height: h,
            past,
            frames: past + future,
            masks,
            context: None,
            instances: None,
            ego: None,
        };
        let source = Source::Memory(std::sync::Arc::new(vec![seq.pack()]));
        let mut f = Unsure {
            spec: wayguard_forecast::ForecastSpec {
                width: w,
                height: h,
                past,
                future,
                step_s: 0.25,
                context: false,
            },
            last: None,
        };
        let sweep = tune_threshold(&mut f, &source, None, &mut |_| {}).unwrap();
        assert_eq!(sweep.thresholds.len(), 19);
        assert_eq!(sweep.mean_iou_at_half, 0.0);
        assert_eq!(sweep.best_mean_iou, 1.0);
        assert!(sweep.best < 0.3, "{}", sweep.best);
    }

    #[test]
    fn perfect_calibration_has_zero_ece() {
        let mut c = Calibration::default();
        for i in 0..10 {
            c.add(0.75, i < 7);
        }
        // 7 of 10 right at 0.75: ECE 0.05.
        assert!((c.ece().unwrap() - 0.05).abs() < 1e-9);
        let mut p = Calibration::default();
        for i in 0..4 {
            p.add(0.5, i % 2 == 0);
        }
        assert!(p.ece().unwrap().abs() < 1e-12);
    }
}
