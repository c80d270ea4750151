//! The perception evaluation's report: headline numbers first (`miou`, `pq`, `sq`, `dq`,
//! `map50`, as JSON consumers expect them at the top level), then per-class detail and the
//! class-macro bootstrap intervals (and, where the frames' own counts are given, each class's
//! IoU interval from an image-level bootstrap); and its Markdown rendering, laid out like the reference
//! thesis' tables 5.1 (overall), 5.2 (AP@0.5 per thing class) and 5.5 (bootstrap intervals),
//! followed by a per-class table.
//!
//! A value that does not exist (a class with no IoU, a group with no scored class, AP of a
//! class without instances) is `null` in JSON and `n/a` in Markdown, never 0.

use crate::panoptic::{Categories, Group, PanopticError, PanopticStats, PqGroup};
use crate::segmentation::ConfusionMatrix;
use crate::stats::{BootstrapCi, bootstrap_mean_ci, percentile_sorted};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt::Write;

/// Reads one per-class value of a report.
type Pick = fn(&ClassReport) -> Option<f64>;

/// Replicates the reference uses for its intervals.
pub const BOOTSTRAP_REPLICATES: usize = 10_000;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub miou: Option<f64>,
    pub pq: Option<f64>,
    pub sq: Option<f64>,
    pub dq: Option<f64>,
    /// Mean AP@0.5 over thing classes that have ground-truth instances.
    pub map50: Option<f64>,
    pub images: usize,
    pub things: PqGroup,
    pub stuff: PqGroup,
    /// Categories in the PQ mean over all classes.
    pub pq_categories: usize,
    /// Thing predictions that carried no score (ranked first for AP).
    pub unscored_predictions: u64,
    pub classes: Vec<ClassReport>,
    pub bootstrap: BootstrapReport,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClassReport {
    pub id: u32,
    pub name: String,
    pub isthing: bool,
    pub iou: Option<f64>,
    /// 95 % interval of `iou`: frames resampled with replacement
    /// ([`EvalReport::with_iou_intervals`]); `None` when the frames' counts were not kept or
    /// the class never appears.
    #[serde(default)]
    pub iou_ci95: Option<(f64, f64)>,
    /// `None` for a category PQ skips (TP + FP + FN = 0).
    pub pq: Option<f64>,
    pub sq: Option<f64>,
    pub dq: Option<f64>,
    pub tp: u64,
    pub fp: u64,
    #[serde(rename = "fn")]
    pub fn_: u64,
    /// Thing classes only.
    pub ap50: Option<f64>,
    pub gt_instances: Option<u64>,
    /// Scored detections (ignored ones, mostly on VOID or crowd, excluded).
    pub detections: Option<u64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BootstrapReport {
    pub method: String,
    pub replicates: usize,
    pub level: f64,
    pub rows: Vec<CiRow>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CiRow {
    /// Machine name: `ap50_things`, `pq_all`, `sq_things`, ...
    pub metric: String,
    /// The thesis' row label.
    pub label: String,
    /// Classes resampled.
    pub classes: usize,
    pub ci: Option<BootstrapCi>,
}

impl EvalReport {
    /// Builds the report from the accumulated semantic and panoptic statistics (same
    /// categories, in the same order). The bootstrap draws from `rng` in row order, so a
    /// seeded generator gives the same intervals every time.
    pub fn new(
        categories: &Categories,
        semantic: &ConfusionMatrix,
        panoptic: &PanopticStats,
        replicates: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, PanopticError> {
        for n in [semantic.classes(), panoptic.pq.len()] {
            if n != categories.len() {
                return Err(PanopticError::CategoryCountMismatch {
                    left: categories.len(),
                    right: n,
                });
            }
        }
        let iou = semantic.iou();
        let classes: Vec<ClassReport> = categories
            .list()
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let counts = &panoptic.pq[i];
                let pq = counts.pq_sq_dq();
                let ap = &panoptic.ap[i];
                ClassReport {
                    id: c.id,
                    name: c.name.clone(),
                    isthing: c.isthing,
                    iou: iou[i],
                    iou_ci95: None,
                    pq: pq.map(|t| t.0),
                    sq: pq.map(|t| t.1),
                    dq: pq.map(|t| t.2),
                    tp: counts.tp,
                    fp: counts.fp,
                    fn_: counts.fn_,
                    ap50: c.isthing.then(|| ap.average_precision()).flatten(),
                    gt_instances: c.isthing.then_some(ap.gt_instances),
                    detections: c.isthing.then_some(ap.detections() as u64),
                }
            })
            .collect();
        let aps: Vec<f64> = classes.iter().filter_map(|c| c.ap50).collect();
        let map50 = (!aps.is_empty()).then(|| aps.iter().sum::<f64>() / aps.len() as f64);
        let all = panoptic.group(categories, Group::All);

        let mut rows = Vec::new();
        let mut row = |metric: &str, label: &str, xs: Vec<f64>| {
            rows.push(CiRow {
                metric: metric.to_owned(),
                label: label.to_owned(),
                classes: xs.len(),
                ci: bootstrap_mean_ci(&xs, replicates, rng),
            });
        };
        row("ap50_things", "AP@0.5 (thing classes)", aps);
        let scored = |group: Group, pick: Pick| -> Vec<f64> {
            classes
                .iter()
                .zip(categories.list())
                .filter(|(_, c)| group.contains(c))
                .filter_map(|(r, _)| pick(r))
                .collect()
        };
        let metrics: [(&str, &str, Pick); 3] = [
            ("pq", "PQ", |r| r.pq),
            ("sq", "SQ", |r| r.sq),
            ("dq", "DQ", |r| r.dq),
        ];
        for (key, name, pick) in metrics {
            for (group, gkey, glabel) in [
                (Group::All, "all", "all classes"),
                (Group::Things, "things", "thing only"),
                (Group::Stuff, "stuff", "stuff only"),
            ] {
                row(
                    &format!("{key}_{gkey}"),
                    &format!("{name} ({glabel})"),
                    scored(group, pick),
                );
            }
        }
        Ok(Self {
            miou: semantic.miou(),
            pq: all.pq,
            sq: all.sq,
            dq: all.dq,
            map50,
            images: panoptic.images,
            things: panoptic.group(categories, Group::Things),
            stuff: panoptic.group(categories, Group::Stuff),
            pq_categories: all.categories,
            unscored_predictions: panoptic.unscored_predictions,
            classes,
            bootstrap: BootstrapReport {
                method: "class-macro percentile bootstrap (classes resampled with replacement)"
                    .into(),
                replicates,
                level: 0.95,
                rows,
            },
        })
    }

    /// Each class's IoU interval by a percentile bootstrap over frames: `replicates`
    /// resamples of the frames with replacement, each class's IoU from the resample's summed
    /// counts, and the 2.5th and 97.5th percentiles (resamples in which a class never
    /// appears are left out of its percentiles). Pixels within a frame are not independent,
    /// so the frame is the unit resampled, as in the per-image bootstrap of segmentation
    /// benchmarks. `frames[f][c]` is frame `f`'s (true positive, false positive, false
    /// negative) pixels of class `c`; the draws follow the class-macro rows, whose intervals
    /// they leave as they were.
    pub fn with_iou_intervals(
        mut self,
        frames: &[Vec<(u64, u64, u64)>],
        replicates: usize,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let classes = self.classes.len();
        let n = frames.len();
        if n == 0 || replicates == 0 || frames.iter().any(|f| f.len() != classes) {
            return self;
        }
        let mut samples: Vec<Vec<f64>> = vec![Vec::with_capacity(replicates); classes];
        let mut sums = vec![(0u64, 0u64, 0u64); classes];
        for _ in 0..replicates {
            sums.fill((0, 0, 0));
            for _ in 0..n {
                for (sum, &(tp, fp, fn_)) in sums.iter_mut().zip(&frames[rng.random_range(0..n)]) {
                    sum.0 += tp;
                    sum.1 += fp;
                    sum.2 += fn_;
                }
            }
            for (c, &(tp, fp, fn_)) in sums.iter().enumerate() {
                let union = tp + fp + fn_;
                if union > 0 {
                    samples[c].push(tp as f64 / union as f64);
                }
            }
        }
        for (class, mut s) in self.classes.iter_mut().zip(samples) {
            if class.iou.is_some() && !s.is_empty() {
                s.sort_by(f64::total_cmp);
                class.iou_ci95 = Some((percentile_sorted(&s, 2.5), percentile_sorted(&s, 97.5)));
            }
        }
        self
    }

    /// The report as Markdown tables.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "Overall panoptic performance ({} images)\n", self.images);
        let _ = writeln!(s, "| Metric | Value |\n|---|---|");
        for (name, v) in [
            ("mIoU (mean IoU)", self.miou),
            ("PQ (Panoptic Quality)", self.pq),
            ("SQ (Segmentation Quality)", self.sq),
            ("DQ (Detection Quality)", self.dq),
            ("mAP@0.5 (mean AP)", self.map50),
        ] {
            let _ = writeln!(s, "| {name} | {} |", num(v));
        }

        let _ = writeln!(
            s,
            "\nPer-class average precision (AP@0.5) for thing classes\n"
        );
        let _ = writeln!(s, "| Class | Class ID | AP@0.5 |\n|---|---|---|");
        for c in self.classes.iter().filter(|c| c.isthing) {
            let _ = writeln!(s, "| {} | {} | {} |", title(&c.name), c.id, num(c.ap50));
        }
        if self.unscored_predictions > 0 {
            let _ = writeln!(
                s,
                "\n{} thing predictions carried no score and rank first for AP.",
                self.unscored_predictions
            );
        }

        let _ = writeln!(
            s,
            "\nClass-macro bootstrap 95% confidence intervals ({} replicates)\n",
            self.bootstrap.replicates
        );
        let _ = writeln!(
            s,
            "| Metric | Mean | 95% CI Lower | 95% CI Upper |\n|---|---|---|---|"
        );
        for r in &self.bootstrap.rows {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} |",
                r.label,
                num(r.ci.map(|c| c.mean)),
                num(r.ci.map(|c| c.lo95)),
                num(r.ci.map(|c| c.hi95))
            );
        }

        let _ = writeln!(s, "\nPer-class results\n");
        let _ = writeln!(
            s,
            "| Class | Class ID | Kind | IoU | IoU 95 % interval | PQ | SQ | DQ | TP | FP | FN |\n|---|---|---|---|---|---|---|---|---|---|---|"
        );
        for c in &self.classes {
            let interval = c
                .iou_ci95
                .map_or("n/a".to_owned(), |(lo, hi)| format!("{lo:.4} - {hi:.4}"));
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                title(&c.name),
                c.id,
                if c.isthing { "thing" } else { "stuff" },
                num(c.iou),
                interval,
                num(c.pq),
                num(c.sq),
                num(c.dq),
                c.tp,
                c.fp,
                c.fn_
            );
        }
        s
    }
}

/// A fraction as a bare percentage, for table cells under a `%` header: `0.253` -> `25.3`.
pub fn percent(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

fn num(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".to_owned(), |x| format!("{x:.4}"))
}

/// "traffic light" -> "Traffic light", as the thesis' tables write class names.
fn title(name: &str) -> String {
    let mut chars = name.chars();
    chars.next().map_or_else(String::new, |first| {
        first.to_uppercase().chain(chars).collect()
    })
}
