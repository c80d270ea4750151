//! Average precision at one IoU threshold from ranked detections, COCO style.
//!
//! Choices (stated because AP has many variants):
//! * precision is interpolated at COCO's 101 recall points 0, 0.01, ..., 1 (pycocotools
//!   `COCOeval.accumulate`: the precision envelope, then for each recall threshold the
//!   envelope at the first detection whose recall reaches it, 0 beyond the last one); AP is
//!   their mean. The thresholds are built as numpy's `linspace` builds them (`i * 0.01`,
//!   the last exactly 1) so that a recall landing exactly on a threshold is treated alike.
//! * detections are ranked by descending score with a stable sort, so ties keep the order
//!   they were pushed in (image order, then the order within an image), as COCOeval's
//!   mergesort does; a detection without a score ranks above every scored one.
//! * precision is TP / (TP + FP) exactly; pycocotools adds `np.spacing(1)` to the
//!   denominator, which changes results by at most 2.2e-16 relative.
//! * no per-image detection cap (COCO's `maxDets = 100`): Cityscapes' instance evaluation
//!   has none, and the post-processing's own top-k bounds the count.
//! * a class without ground-truth instances has no AP (COCO's -1) and is left out of means;
//!   one with instances but no detections has AP 0.

use serde::{Deserialize, Serialize};

/// One class's ranked detections and its number of ground-truth instances.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ApCounts {
    pub gt_instances: u64,
    /// (score, true positive) in push order; an absent score is stored as +inf.
    detections: Vec<(f32, bool)>,
}

impl ApCounts {
    pub fn push(&mut self, score: Option<f32>, true_positive: bool) {
        self.detections
            .push((score.unwrap_or(f32::INFINITY), true_positive));
    }

    /// Appends `other` after `self` (keep image order for reproducible tie-breaking).
    pub fn merge(&mut self, other: &Self) {
        self.gt_instances += other.gt_instances;
        self.detections.extend_from_slice(&other.detections);
    }

    pub fn detections(&self) -> usize {
        self.detections.len()
    }

    pub fn true_positives(&self) -> usize {
        self.detections.iter().filter(|d| d.1).count()
    }

    /// 101-point interpolated AP; `None` without ground-truth instances.
    pub fn average_precision(&self) -> Option<f64> {
        if self.gt_instances == 0 {
            return None;
        }
        let mut ranked = self.detections.clone();
        // `sort_by` is stable: equal scores keep push order.
        ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
        let n_gt = self.gt_instances as f64;
        let (mut tp, mut fp) = (0u64, 0u64);
        let mut recall = Vec::with_capacity(ranked.len());
        let mut precision = Vec::with_capacity(ranked.len());
        for &(_, is_tp) in &ranked {
            if is_tp {
                tp += 1;
            } else {
                fp += 1;
            }
            recall.push(tp as f64 / n_gt);
            precision.push(tp as f64 / (tp + fp) as f64);
        }
        // Precision envelope: the best precision at this recall or any higher one.
        for i in (1..precision.len()).rev() {
            if precision[i] > precision[i - 1] {
                precision[i - 1] = precision[i];
            }
        }
        let sum: f64 = (0..=100)
            .map(|i| {
                let threshold = if i == 100 { 1.0 } else { i as f64 * 0.01 };
                // numpy `searchsorted(side='left')`: the first recall >= threshold.
                let at = recall.partition_point(|&r| r < threshold);
                precision.get(at).copied().unwrap_or(0.0)
            })
            .sum();
        Some(sum / 101.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(gt: u64, dets: &[(f32, bool)]) -> ApCounts {
        let mut c = ApCounts {
            gt_instances: gt,
            ..Default::default()
        };
        for &(s, tp) in dets {
            c.push(Some(s), tp);
        }
        c
    }

    #[test]
    fn perfect_and_empty() {
        assert_eq!(
            counts(2, &[(0.9, true), (0.8, true)]).average_precision(),
            Some(1.0)
        );
        assert_eq!(counts(2, &[]).average_precision(), Some(0.0));
        assert_eq!(counts(0, &[(0.9, false)]).average_precision(), None);
    }

    #[test]
    fn half_recall_gives_51_of_101_points() {
        // One of two instances found, first in the ranking: precision 1 up to recall 0.5.
        let ap = counts(2, &[(0.9, true), (0.1, false)])
            .average_precision()
            .unwrap();
        assert!((ap - 51.0 / 101.0).abs() < 1e-12, "{ap}");
    }

    #[test]
    fn the_envelope_carries_later_precision_back_to_lower_recall() {
        // FP (0.9), TP (0.8), TP (0.7): precisions 0, 1/2, 2/3 at recalls 0, 1/2, 1.
        // The envelope is 2/3 everywhere, so AP = 2/3.
        let ap = counts(2, &[(0.9, false), (0.8, true), (0.7, true)])
            .average_precision()
            .unwrap();
        assert!((ap - 2.0 / 3.0).abs() < 1e-12, "{ap}");
        // TP (0.9), FP (0.8), TP (0.7): precision 1 to recall 0.5, then 2/3 to recall 1.
        let ap = counts(2, &[(0.9, true), (0.8, false), (0.7, true)])
            .average_precision()
            .unwrap();
        let want = (51.0 + 50.0 * 2.0 / 3.0) / 101.0;
        assert!((ap - want).abs() < 1e-12, "{ap} vs {want}");
    }

    #[test]
    fn ties_keep_push_order_and_unscored_rank_first() {
        let mut c = counts(1, &[(0.5, false), (0.5, true)]);
        // FP then TP at the same score: precision 1/2 at recall 1.
        assert!((c.average_precision().unwrap() - 0.5).abs() < 1e-12);
        c.push(None, true);
        c.gt_instances = 2;
        // The unscored TP now ranks first: precision 1 at recall 1/2, then 2/3 at recall 1.
        let want = (51.0 + 50.0 * 2.0 / 3.0) / 101.0;
        assert!((c.average_precision().unwrap() - want).abs() < 1e-12);
        let mut m = counts(1, &[(0.2, true)]);
        m.merge(&counts(1, &[(0.3, false)]));
        assert_eq!(
            (m.gt_instances, m.detections(), m.true_positives()),
            (2, 2, 1)
        );
    }
}
