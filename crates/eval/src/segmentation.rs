//! Semantic segmentation scores: a confusion matrix accumulated over a whole dataset, per-class
//! IoU = TP / (TP + FP + FN) and their mean, with cityscapesScripts'
//! `evalPixelLevelSemanticLabeling` conventions:
//!
//! * ground-truth pixels labelled [`IGNORE`] (255) are skipped entirely;
//! * a prediction of [`IGNORE`] on a valid ground-truth pixel is a miss (FN of the true class)
//!   and a false positive of no class, as a prediction of an ignored Cityscapes label is there;
//! * a class with TP + FP + FN = 0 (absent from the ground truth and never predicted on a
//!   valid pixel) has no IoU (cityscapesScripts' `nan`): it is reported as absent and left
//!   out of the mean, never counted as 0.
//!
//! For Cityscapes the classes are the 19 train ids; any other class count works the same way
//! (the panoptic evaluation uses the categories' positions in its category table).

use serde::{Deserialize, Serialize};

/// The label that marks a pixel as not evaluated.
pub const IGNORE: u8 = 255;

/// Cityscapes' evaluated classes (train ids 0-18).
pub const CITYSCAPES_CLASSES: usize = 19;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SegmentationError {
    #[error("ground truth has {gt} pixels but the prediction has {pred}")]
    LengthMismatch { gt: usize, pred: usize },
    #[error("{which} pixel {pixel} has label {value}, not a class id below {classes} nor {IGNORE}")]
    BadLabel {
        which: &'static str,
        pixel: usize,
        value: u8,
        classes: usize,
    },
    #[error("confusion matrices over {left} and {right} classes cannot be merged")]
    ClassCountMismatch { left: usize, right: usize },
    #[error("{0} classes do not fit 8-bit labels below the ignore value {IGNORE}")]
    TooManyClasses(usize),
}

/// Pixel counts by (ground-truth class, predicted class). Rows are the `n` ground-truth
/// classes; columns are the `n` predicted classes plus one last column for predictions of
/// [`IGNORE`], which are misses of the true class but false positives of none.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConfusionMatrix {
    classes: usize,
    counts: Vec<u64>,
}

impl ConfusionMatrix {
    pub fn new(classes: usize) -> Result<Self, SegmentationError> {
        if classes >= IGNORE as usize {
            return Err(SegmentationError::TooManyClasses(classes));
        }
        Ok(Self {
            classes,
            counts: vec![0; classes * (classes + 1)],
        })
    }

    /// The 19 Cityscapes train-id classes.
    pub fn cityscapes() -> Self {
        Self::new(CITYSCAPES_CLASSES).expect("19 classes fit")
    }

    pub fn classes(&self) -> usize {
        self.classes
    }

    /// Adds one image's labels (same pixel order in both).
    pub fn add(&mut self, gt: &[u8], pred: &[u8]) -> Result<(), SegmentationError> {
        if gt.len() != pred.len() {
            return Err(SegmentationError::LengthMismatch {
                gt: gt.len(),
                pred: pred.len(),
            });
        }
        let n = self.classes;
        // Validate before counting so that a bad image leaves the matrix untouched.
        for (which, labels) in [("ground-truth", gt), ("predicted", pred)] {
            if let Some(pixel) = labels.iter().position(|&v| v != IGNORE && v as usize >= n) {
                return Err(SegmentationError::BadLabel {
                    which,
                    pixel,
                    value: labels[pixel],
                    classes: n,
                });
            }
        }
        for (&g, &p) in gt.iter().zip(pred) {
            if g == IGNORE {
                continue;
            }
            let col = if p == IGNORE { n } else { p as usize };
            self.counts[g as usize * (n + 1) + col] += 1;
        }
        Ok(())
    }

    pub fn merge(&mut self, other: &Self) -> Result<(), SegmentationError> {
        if other.classes != self.classes {
            return Err(SegmentationError::ClassCountMismatch {
                left: self.classes,
                right: other.classes,
            });
        }
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        Ok(())
    }

    /// Pixels of ground-truth class `gt` predicted as `pred` (`None`: predicted [`IGNORE`]).
    pub fn count(&self, gt: usize, pred: Option<usize>) -> u64 {
        self.counts[gt * (self.classes + 1) + pred.unwrap_or(self.classes)]
    }

    /// TP, FP and FN of class `c`.
    pub fn tp_fp_fn(&self, c: usize) -> (u64, u64, u64) {
        let n = self.classes;
        let tp = self.count(c, Some(c));
        let fp = (0..n).map(|g| self.count(g, Some(c))).sum::<u64>() - tp;
        let row: u64 = self.counts[c * (n + 1)..(c + 1) * (n + 1)].iter().sum();
        (tp, fp, row - tp)
    }

    /// IoU of every class; `None` where TP + FP + FN = 0.
    pub fn iou(&self) -> Vec<Option<f64>> {
        (0..self.classes)
            .map(|c| {
                let (tp, fp, fn_) = self.tp_fp_fn(c);
                let denom = tp + fp + fn_;
                (denom > 0).then(|| tp as f64 / denom as f64)
            })
            .collect()
    }

    /// Mean IoU over the classes that have one; `None` if none has.
    pub fn miou(&self) -> Option<f64> {
        let present: Vec<f64> = self.iou().into_iter().flatten().collect();
        (!present.is_empty()).then(|| present.iter().sum::<f64>() / present.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_case() {
        let mut m = ConfusionMatrix::new(3).unwrap();
        // class 0: gt 3 px, 2 right, 1 predicted ignore; class 1: gt 1 px predicted 0;
        // class 2 never appears; one ignored gt pixel predicted 2 counts nowhere.
        m.add(&[0, 0, 0, 1, 255], &[0, 0, 255, 0, 2]).unwrap();
        assert_eq!(m.tp_fp_fn(0), (2, 1, 1));
        assert_eq!(m.tp_fp_fn(1), (0, 0, 1));
        let iou = m.iou();
        assert_eq!(iou, vec![Some(0.5), Some(0.0), None]);
        assert_eq!(m.miou(), Some(0.25));
    }

    #[test]
    fn bad_labels_are_named_and_leave_the_matrix_alone() {
        let mut m = ConfusionMatrix::new(3).unwrap();
        let e = m.add(&[0, 1], &[0, 7]).unwrap_err();
        assert_eq!(
            e,
            SegmentationError::BadLabel {
                which: "predicted",
                pixel: 1,
                value: 7,
                classes: 3
            }
        );
        assert!(e.to_string().contains("predicted pixel 1 has label 7"));
        assert!(matches!(
            m.add(&[5], &[0]),
            Err(SegmentationError::BadLabel {
                which: "ground-truth",
                ..
            })
        ));
        assert!(matches!(
            m.add(&[0], &[0, 0]),
            Err(SegmentationError::LengthMismatch { gt: 1, pred: 2 })
        ));
        assert_eq!(m, ConfusionMatrix::new(3).unwrap());
        assert_eq!(m.miou(), None);
        assert!(ConfusionMatrix::new(255).is_err());
    }
}
