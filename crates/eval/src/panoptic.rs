//! Panoptic quality (PQ = SQ x DQ) exactly as panopticapi's `pq_compute` (and its copy in
//! cityscapesScripts' `evalPanopticSemanticLabeling`) computes it, and AP@0.5 for thing
//! classes from the same per-image pass.
//!
//! The design follows panopticapi: one pass over the pixels builds the table of
//! intersections keyed by (ground-truth segment, predicted segment), VOID included; segment
//! areas and every IoU come from that table, so no step loops over the image per segment.
//! Per image, with VOID = segment id 0:
//!
//! * a (gt, pred) pair matches when both have the same category, the gt is not crowd, and
//!   IoU > 0.5 (strict), where union = |pred| + |gt| - |pred ∩ gt| - |pred ∩ VOID|; each match
//!   is a TP and adds its IoU (IoU > 0.5 makes matches unique);
//! * an unmatched non-crowd gt is a FN; crowd gt segments are never matched and never FN;
//! * an unmatched prediction is a FP unless (|pred ∩ VOID| + |pred ∩ crowd of its category|)
//!   / |pred| > 0.5. As in panopticapi, the crowd region of a category is the *last* crowd
//!   segment of that category in the gt's segment list (Cityscapes has at most one).
//!
//! Counts accumulate per category over the dataset; per category PQ = ΣIoU / (TP + FP/2 +
//! FN/2), SQ = ΣIoU / TP (0 when TP = 0, as panopticapi has it), DQ (panopticapi's RQ) = TP /
//! (TP + FP/2 + FN/2). Categories with TP + FP + FN = 0 are skipped; All, Things and Stuff
//! are plain means over the remaining categories of each group.
//!
//! AP@0.5 per thing category (see [`crate::ap`] for the ranking and interpolation): per
//! image, predictions of the category in descending score take the unmatched non-crowd gt of
//! the category with the highest mask IoU >= 0.5 (plain IoU, |pred| + |gt| - |pred ∩ gt|,
//! as COCO and Cityscapes' instance evaluation compute it; COCOeval's greedy rule, ties to the
//! later gt). Crowd gt is never matched and is not counted among the instances; an unmatched
//! prediction lying more than half on VOID or on crowd of its category (all such segments)
//! is ignored rather than counted as a FP, Cityscapes' instance-evaluation rule and the
//! same as PQ's.
//!
//! Validation is panopticapi's and a little more: every non-VOID id in an id map must be a
//! listed segment, every listed segment must have pixels, ids are unique, categories known.
//! panopticapi checks the first two only for predictions; here ground truth is held to the
//! same rules, because a gt that breaks them would be scored on areas its map does not have.

use crate::ap::ApCounts;
use crate::segmentation::IGNORE;
use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};
use std::fmt;
use wayguard_core::labels::{self, LABELS};

/// The segment id of unlabelled pixels.
pub const VOID: u32 = 0;

/// A match needs IoU strictly above this (PQ) or at least this (AP@0.5).
pub const IOU_THRESHOLD: f64 = 0.5;

/// Which side of a comparison an error is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    GroundTruth,
    Prediction,
}

impl fmt::Display for Side {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Side::GroundTruth => "ground truth",
            Side::Prediction => "prediction",
        })
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PanopticError {
    #[error("{side}: {len} pixel ids for a {width}x{height} image")]
    IdsLength {
        side: Side,
        len: usize,
        width: usize,
        height: usize,
    },
    #[error("prediction is {pred_width}x{pred_height} but ground truth is {gt_width}x{gt_height}")]
    SizeMismatch {
        gt_width: usize,
        gt_height: usize,
        pred_width: usize,
        pred_height: usize,
    },
    #[error("{side}: segment id 0 is reserved for VOID and cannot be listed")]
    VoidSegment { side: Side },
    #[error("{side}: segment id {id} is listed twice")]
    DuplicateSegment { side: Side, id: u32 },
    #[error("{side}: segment {id} has unknown category_id {category_id}")]
    UnknownCategory {
        side: Side,
        id: u32,
        category_id: u32,
    },
    #[error("{side}: segment {id} has score NaN")]
    NanScore { side: Side, id: u32 },
    #[error("{side}: segment id {id} is in the id map but not in the segment list")]
    UnlistedSegment { side: Side, id: u32 },
    #[error("{side}: segment {id} is in the segment list but has no pixels in the id map")]
    EmptySegment { side: Side, id: u32 },
    #[error("category id {0} is listed twice")]
    DuplicateCategory(u32),
    #[error("{0} categories do not fit 8-bit class maps (at most 254)")]
    TooManyCategories(usize),
    #[error("pixel {pixel} has class {value}, not a category index below {categories} nor 255")]
    BadClass {
        pixel: usize,
        value: u8,
        categories: usize,
    },
    #[error("{len} {what} for a {width}x{height} image")]
    LabelLength {
        what: &'static str,
        len: usize,
        width: usize,
        height: usize,
    },
    #[error(
        "pixel {pixel}: instance value {value} encodes label id {label}, not a Cityscapes label"
    )]
    BadCityscapesValue {
        pixel: usize,
        value: u16,
        label: u32,
    },
    #[error(
        "pixel {pixel}: labelTrainIds says {train_id} but instanceIds value {value} means train id {expected}"
    )]
    CityscapesDisagree {
        pixel: usize,
        train_id: u8,
        value: u16,
        expected: u8,
    },
    #[error("statistics over {left} and {right} categories cannot be merged")]
    CategoryCountMismatch { left: usize, right: usize },
}

impl PanopticError {
    /// The side an error is about, where it is about one.
    pub fn side(&self) -> Option<Side> {
        match self {
            PanopticError::IdsLength { side, .. }
            | PanopticError::VoidSegment { side }
            | PanopticError::DuplicateSegment { side, .. }
            | PanopticError::UnknownCategory { side, .. }
            | PanopticError::NanScore { side, .. }
            | PanopticError::UnlistedSegment { side, .. }
            | PanopticError::EmptySegment { side, .. } => Some(*side),
            _ => None,
        }
    }
}

/// One category of the evaluation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Category {
    pub id: u32,
    pub name: String,
    pub isthing: bool,
}

/// The categories an evaluation scores, in report order. A category's position here is its
/// class index in 8-bit class maps (for Cityscapes, its train id).
#[derive(Clone, Debug, PartialEq)]
pub struct Categories {
    list: Vec<Category>,
    index: FxHashMap<u32, usize>,
}

impl Categories {
    pub fn new(list: Vec<Category>) -> Result<Self, PanopticError> {
        if list.len() >= IGNORE as usize {
            return Err(PanopticError::TooManyCategories(list.len()));
        }
        let mut index = FxHashMap::default();
        for (i, c) in list.iter().enumerate() {
            if index.insert(c.id, i).is_some() {
                return Err(PanopticError::DuplicateCategory(c.id));
            }
        }
        Ok(Self { list, index })
    }

    /// The 19 Cityscapes train-id classes (category id = train id; things are the classes
    /// with instances), as cityscapesScripts' `createPanopticImgs --use-train-id` lists them.
    pub fn cityscapes() -> Self {
        let mut list: Vec<Category> = LABELS
            .iter()
            .filter(|l| !l.ignore_in_eval)
            .map(|l| Category {
                id: l.train_id as u32,
                name: l.name.to_owned(),
                isthing: l.has_instances,
            })
            .collect();
        list.sort_by_key(|c| c.id);
        Self::new(list).expect("the Cityscapes table has 19 distinct train ids")
    }

    pub fn list(&self) -> &[Category] {
        &self.list
    }

    pub fn len(&self) -> usize {
        self.list.len()
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    /// Position of the category with this id.
    pub fn index_of(&self, id: u32) -> Option<usize> {
        self.index.get(&id).copied()
    }
}

/// One segment of a panoptic image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    pub id: u32,
    pub category_id: u32,
    pub iscrowd: bool,
    /// Detection confidence, used to rank predictions for AP; ignored for PQ.
    pub score: Option<f32>,
}

/// A panoptic map: a segment id per pixel (row-major, [`VOID`] = unlabelled) and the
/// segments it contains.
#[derive(Clone, Debug, PartialEq)]
pub struct PanopticImage {
    pub ids: Vec<u32>,
    pub width: usize,
    pub height: usize,
    pub segments: Vec<Segment>,
}

impl PanopticImage {
    /// Builds a prediction from a class map and an instance map, as panoptic post-processing
    /// produces them. `classes` holds category indices into `categories` (255 = VOID);
    /// `instances` holds instance ids (0 = none). Every stuff class becomes one segment;
    /// every (thing class, instance id) pair becomes one, instance 0 included (thing pixels
    /// no instance claimed). Segment ids are 1, 2, ... in raster order of first appearance;
    /// `score(instance_id)` gives each instance's confidence.
    pub fn from_labels(
        classes: &[u8],
        instances: &[u32],
        width: usize,
        height: usize,
        categories: &Categories,
        score: impl Fn(u32) -> Option<f32>,
    ) -> Result<Self, PanopticError> {
        for (what, len) in [
            ("classes", classes.len()),
            ("instance ids", instances.len()),
        ] {
            if len != width * height {
                return Err(PanopticError::LabelLength {
                    what,
                    len,
                    width,
                    height,
                });
            }
        }
        let mut key_to_id: FxHashMap<(u8, u32), u32> = FxHashMap::default();
        let mut segments = Vec::new();
        let mut ids = Vec::with_capacity(classes.len());
        // Neighbouring pixels usually share a segment: look the key up once per run.
        let mut last: Option<((u8, u32), u32)> = None;
        for (pixel, (&c, &inst)) in classes.iter().zip(instances).enumerate() {
            if c == IGNORE {
                ids.push(VOID);
                continue;
            }
            let cat = categories
                .list
                .get(c as usize)
                .ok_or(PanopticError::BadClass {
                    pixel,
                    value: c,
                    categories: categories.len(),
                })?;
            let key = (c, if cat.isthing { inst } else { 0 });
            let id = match last {
                Some((k, id)) if k == key => id,
                _ => {
                    let next = segments.len() as u32 + 1;
                    let id = *key_to_id.entry(key).or_insert_with(|| {
                        segments.push(Segment {
                            id: next,
                            category_id: cat.id,
                            iscrowd: false,
                            score: if cat.isthing && inst != 0 {
                                score(inst)
                            } else {
                                None
                            },
                        });
                        next
                    });
                    last = Some((key, id));
                    id
                }
            };
            ids.push(id);
        }
        Ok(Self {
            ids,
            width,
            height,
            segments,
        })
    }

    /// Checks what scoring and writing rely on: one id per pixel, unique non-VOID segment
    /// ids, known categories, no NaN score, every non-VOID pixel id listed, every listed
    /// segment with pixels.
    pub fn validate(&self, categories: &Categories, side: Side) -> Result<(), PanopticError> {
        let seg = index_segments(self, categories, side)?;
        let mut present = vec![false; self.segments.len()];
        for run in self.ids.chunk_by(|a, b| a == b) {
            let id = run[0];
            if id != VOID {
                let &i = seg
                    .by_id
                    .get(&id)
                    .ok_or(PanopticError::UnlistedSegment { side, id })?;
                present[i] = true;
            }
        }
        match present.iter().position(|&p| !p) {
            Some(i) => Err(PanopticError::EmptySegment {
                side,
                id: self.segments[i].id,
            }),
            None => Ok(()),
        }
    }

    /// The class map (category index per pixel, 255 on VOID) this panoptic map implies,
    /// crowd regions included: what a semantic evaluation of it scores.
    pub fn classes(&self, categories: &Categories, side: Side) -> Result<Vec<u8>, PanopticError> {
        let seg = index_segments(self, categories, side)?;
        let mut out = Vec::with_capacity(self.ids.len());
        let mut last: Option<(u32, u8)> = None;
        for &id in &self.ids {
            let class = match last {
                Some((l, c)) if l == id => c,
                _ => {
                    let c = if id == VOID {
                        IGNORE
                    } else {
                        let i = *seg
                            .by_id
                            .get(&id)
                            .ok_or(PanopticError::UnlistedSegment { side, id })?;
                        seg.category[i] as u8
                    };
                    last = Some((id, c));
                    c
                }
            };
            out.push(class);
        }
        Ok(out)
    }
}

/// Cityscapes ground truth as panoptic ground truth, exactly as cityscapesScripts'
/// `createPanopticImgs --use-train-id` converts it: segment id = the instanceIds value
/// (`label_id * 1000 + k` for a thing instance, the plain label id otherwise); a thing-class
/// value below 1000 (thing pixels without an instance) is a crowd segment; labels flagged
/// ignoreInEval are VOID; segments are listed in ascending id. `train_ids` (labelTrainIds)
/// must agree with what each instance value implies, which catches mismatched files.
pub fn cityscapes_panoptic(
    train_ids: &[u8],
    instance_ids: &[u16],
    width: usize,
    height: usize,
) -> Result<PanopticImage, PanopticError> {
    for (what, len) in [
        ("labelTrainIds pixels", train_ids.len()),
        ("instanceIds pixels", instance_ids.len()),
    ] {
        if len != width * height {
            return Err(PanopticError::LabelLength {
                what,
                len,
                width,
                height,
            });
        }
    }
    let mut ids = Vec::with_capacity(instance_ids.len());
    let mut seen: FxHashMap<u16, Segment> = FxHashMap::default();
    let mut last: Option<(u16, u8, u32)> = None;
    for (pixel, (&v, &t)) in instance_ids.iter().zip(train_ids).enumerate() {
        let (expected, id) = match last {
            Some((lv, e, id)) if lv == v => (e, id),
            _ => {
                let label_id = labels::label_of_instance_value(v as u32);
                let label = u8::try_from(label_id).ok().and_then(labels::label).ok_or(
                    PanopticError::BadCityscapesValue {
                        pixel,
                        value: v,
                        label: label_id,
                    },
                )?;
                let id = if label.ignore_in_eval {
                    VOID
                } else {
                    seen.entry(v).or_insert(Segment {
                        id: v as u32,
                        category_id: label.train_id as u32,
                        iscrowd: label.has_instances && v < 1000,
                        score: None,
                    });
                    v as u32
                };
                last = Some((v, label.train_id, id));
                (label.train_id, id)
            }
        };
        if t != expected {
            return Err(PanopticError::CityscapesDisagree {
                pixel,
                train_id: t,
                value: v,
                expected,
            });
        }
        ids.push(id);
    }
    let mut segments: Vec<Segment> = seen.into_values().collect();
    segments.sort_by_key(|s| s.id);
    Ok(PanopticImage {
        ids,
        width,
        height,
        segments,
    })
}

/// One image's segments, checked and indexed.
struct Indexed {
    by_id: FxHashMap<u32, usize>,
    /// Category index of each segment.
    category: Vec<usize>,
}

fn index_segments(
    img: &PanopticImage,
    categories: &Categories,
    side: Side,
) -> Result<Indexed, PanopticError> {
    if img.ids.len() != img.width * img.height {
        return Err(PanopticError::IdsLength {
            side,
            len: img.ids.len(),
            width: img.width,
            height: img.height,
        });
    }
    let mut by_id = FxHashMap::default();
    let mut category = Vec::with_capacity(img.segments.len());
    for (i, s) in img.segments.iter().enumerate() {
        if s.id == VOID {
            return Err(PanopticError::VoidSegment { side });
        }
        if by_id.insert(s.id, i).is_some() {
            return Err(PanopticError::DuplicateSegment { side, id: s.id });
        }
        if s.score.is_some_and(f32::is_nan) {
            return Err(PanopticError::NanScore { side, id: s.id });
        }
        category.push(categories.index_of(s.category_id).ok_or(
            PanopticError::UnknownCategory {
                side,
                id: s.id,
                category_id: s.category_id,
            },
        )?);
    }
    Ok(Indexed { by_id, category })
}

/// panopticapi's per-category counts.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PqCounts {
    pub tp: u64,
    pub fp: u64,
    #[serde(rename = "fn")]
    pub fn_: u64,
    pub iou_sum: f64,
}

impl PqCounts {
    /// (PQ, SQ, DQ), or `None` for a skipped category (TP + FP + FN = 0).
    pub fn pq_sq_dq(&self) -> Option<(f64, f64, f64)> {
        if self.tp + self.fp + self.fn_ == 0 {
            return None;
        }
        let denom = self.tp as f64 + 0.5 * self.fp as f64 + 0.5 * self.fn_ as f64;
        let sq = if self.tp == 0 {
            0.0
        } else {
            self.iou_sum / self.tp as f64
        };
        Some((self.iou_sum / denom, sq, self.tp as f64 / denom))
    }
}

/// PQ, SQ and DQ of one group of categories (means over its non-skipped categories).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PqGroup {
    pub pq: Option<f64>,
    pub sq: Option<f64>,
    pub dq: Option<f64>,
    /// Categories in the means.
    pub categories: usize,
}

/// Which categories a PQ mean covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Group {
    All,
    Things,
    Stuff,
}

impl Group {
    pub fn contains(self, c: &Category) -> bool {
        match self {
            Group::All => true,
            Group::Things => c.isthing,
            Group::Stuff => !c.isthing,
        }
    }
}

/// Everything the panoptic evaluation accumulates, per category in the order of the
/// [`Categories`] it was built with. Merging keeps order, so parallel per-image results
/// merged in image order give the same numbers as a sequential run.
#[derive(Clone, Debug, PartialEq)]
pub struct PanopticStats {
    pub images: usize,
    pub pq: Vec<PqCounts>,
    /// AP counts; used for thing categories only (stuff entries stay empty).
    pub ap: Vec<ApCounts>,
    /// Thing predictions without a score (they rank first for AP).
    pub unscored_predictions: u64,
}

impl PanopticStats {
    pub fn new(categories: &Categories) -> Self {
        Self {
            images: 0,
            pq: vec![PqCounts::default(); categories.len()],
            ap: vec![ApCounts::default(); categories.len()],
            unscored_predictions: 0,
        }
    }

    /// One image's statistics.
    pub fn image(
        categories: &Categories,
        gt: &PanopticImage,
        pred: &PanopticImage,
    ) -> Result<Self, PanopticError> {
        let mut s = Self::new(categories);
        s.score_image(categories, gt, pred)?;
        Ok(s)
    }

    /// Scores one more image into these statistics.
    pub fn add(
        &mut self,
        categories: &Categories,
        gt: &PanopticImage,
        pred: &PanopticImage,
    ) -> Result<(), PanopticError> {
        // Score into a fresh value so that a bad image leaves `self` untouched.
        let s = Self::image(categories, gt, pred)?;
        self.merge(&s)
    }

    pub fn merge(&mut self, other: &Self) -> Result<(), PanopticError> {
        if other.pq.len() != self.pq.len() {
            return Err(PanopticError::CategoryCountMismatch {
                left: self.pq.len(),
                right: other.pq.len(),
            });
        }
        self.images += other.images;
        self.unscored_predictions += other.unscored_predictions;
        for (a, b) in self.pq.iter_mut().zip(&other.pq) {
            a.tp += b.tp;
            a.fp += b.fp;
            a.fn_ += b.fn_;
            a.iou_sum += b.iou_sum;
        }
        for (a, b) in self.ap.iter_mut().zip(&other.ap) {
            a.merge(b);
        }
        Ok(())
    }

    /// PQ, SQ, DQ over one group of categories.
    pub fn group(&self, categories: &Categories, group: Group) -> PqGroup {
        let per: Vec<(f64, f64, f64)> = categories
            .list
            .iter()
            .zip(&self.pq)
            .filter(|(c, _)| group.contains(c))
            .filter_map(|(_, p)| p.pq_sq_dq())
            .collect();
        let n = per.len();
        let mean = |f: fn(&(f64, f64, f64)) -> f64| {
            (n > 0).then(|| per.iter().map(f).sum::<f64>() / n as f64)
        };
        PqGroup {
            pq: mean(|t| t.0),
            sq: mean(|t| t.1),
            dq: mean(|t| t.2),
            categories: n,
        }
    }

    fn score_image(
        &mut self,
        categories: &Categories,
        gt: &PanopticImage,
        pred: &PanopticImage,
    ) -> Result<(), PanopticError> {
        let g = index_segments(gt, categories, Side::GroundTruth)?;
        let p = index_segments(pred, categories, Side::Prediction)?;
        if (gt.width, gt.height) != (pred.width, pred.height) {
            return Err(PanopticError::SizeMismatch {
                gt_width: gt.width,
                gt_height: gt.height,
                pred_width: pred.width,
                pred_height: pred.height,
            });
        }
        let table = Table::build(gt, pred, &g, &p)?;
        self.images += 1;
        self.score_pq(gt, pred, &g, &p, &table);
        self.score_ap(categories, gt, pred, &g, &p, &table);
        Ok(())
    }

    fn score_pq(
        &mut self,
        gt: &PanopticImage,
        pred: &PanopticImage,
        g: &Indexed,
        p: &Indexed,
        t: &Table,
    ) {
        let mut gt_matched = vec![false; gt.segments.len()];
        let mut pred_matched = vec![false; pred.segments.len()];
        for &(gi, pi, inter) in &t.pairs {
            let (Some(gi), Some(pi)) = (gi, pi) else {
                continue;
            };
            if gt.segments[gi].iscrowd || g.category[gi] != p.category[pi] {
                continue;
            }
            let union = t.pred_area[pi] + t.gt_area[gi] - inter - t.pred_void[pi];
            let iou = inter as f64 / union as f64;
            if iou > IOU_THRESHOLD {
                let c = &mut self.pq[g.category[gi]];
                c.tp += 1;
                c.iou_sum += iou;
                gt_matched[gi] = true;
                pred_matched[pi] = true;
            }
        }
        // panopticapi's `crowd_labels_dict`: a later crowd segment of a category replaces an
        // earlier one.
        let mut crowd_of: FxHashMap<usize, usize> = FxHashMap::default();
        for (gi, s) in gt.segments.iter().enumerate() {
            if gt_matched[gi] {
                continue;
            }
            if s.iscrowd {
                crowd_of.insert(g.category[gi], gi);
                continue;
            }
            self.pq[g.category[gi]].fn_ += 1;
        }
        for (pi, _) in pred_matched.iter().enumerate().filter(|(_, m)| !**m) {
            let mut ignored = t.pred_void[pi];
            if let Some(&gi) = crowd_of.get(&p.category[pi]) {
                ignored += t.get(gt.segments[gi].id, pred.segments[pi].id);
            }
            if ignored as f64 / t.pred_area[pi] as f64 > 0.5 {
                continue;
            }
            self.pq[p.category[pi]].fp += 1;
        }
    }

    fn score_ap(
        &mut self,
        categories: &Categories,
        gt: &PanopticImage,
        pred: &PanopticImage,
        g: &Indexed,
        p: &Indexed,
        t: &Table,
    ) {
        // The gt segments each thing prediction overlaps, in gt list order (COCOeval's order,
        // which decides ties), and its overlap with crowd of its own category.
        let mut overlaps: Vec<Vec<(usize, u64)>> = vec![Vec::new(); pred.segments.len()];
        let mut on_crowd = vec![0u64; pred.segments.len()];
        for &(gi, pi, inter) in &t.pairs {
            let (Some(gi), Some(pi)) = (gi, pi) else {
                continue;
            };
            if g.category[gi] != p.category[pi] || !categories.list[p.category[pi]].isthing {
                continue;
            }
            if gt.segments[gi].iscrowd {
                on_crowd[pi] += inter;
            } else {
                overlaps[pi].push((gi, inter));
            }
        }
        for o in &mut overlaps {
            o.sort_unstable_by_key(|&(gi, _)| gi);
        }
        for (gi, s) in gt.segments.iter().enumerate() {
            if !s.iscrowd && categories.list[g.category[gi]].isthing {
                self.ap[g.category[gi]].gt_instances += 1;
            }
        }
        let mut ranked: Vec<usize> = (0..pred.segments.len())
            .filter(|&pi| categories.list[p.category[pi]].isthing)
            .collect();
        // Descending score, stable (ties keep list order); unscored first.
        ranked.sort_by(|&a, &b| {
            let key = |i: usize| pred.segments[i].score.unwrap_or(f32::INFINITY);
            key(b).total_cmp(&key(a))
        });
        let mut gt_taken = vec![false; gt.segments.len()];
        for pi in ranked {
            let seg = &pred.segments[pi];
            if seg.score.is_none() {
                self.unscored_predictions += 1;
            }
            let mut best = IOU_THRESHOLD;
            let mut matched = None;
            for &(gi, inter) in &overlaps[pi] {
                if gt_taken[gi] {
                    continue;
                }
                let iou = inter as f64 / (t.pred_area[pi] + t.gt_area[gi] - inter) as f64;
                if iou >= best {
                    best = iou;
                    matched = Some(gi);
                }
            }
            let ap = &mut self.ap[p.category[pi]];
            if let Some(gi) = matched {
                gt_taken[gi] = true;
                ap.push(seg.score, true);
            } else if (t.pred_void[pi] + on_crowd[pi]) as f64 / t.pred_area[pi] as f64 <= 0.5 {
                ap.push(seg.score, false);
            }
        }
    }
}

/// The intersection table of one image (panopticapi's `gt_pred_map`) and the areas derived
/// from it.
struct Table {
    /// (gt segment index, pred segment index, pixels); `None` is VOID. Sorted by (gt id,
    /// pred id), the order of panopticapi's `np.unique`, so sums run in its order.
    pairs: Vec<(Option<usize>, Option<usize>, u64)>,
    counts: FxHashMap<u64, u64>,
    gt_area: Vec<u64>,
    pred_area: Vec<u64>,
    /// Pixels of each prediction on gt VOID.
    pred_void: Vec<u64>,
}

fn pair_key(gt_id: u32, pred_id: u32) -> u64 {
    (gt_id as u64) << 32 | pred_id as u64
}

impl Table {
    fn build(
        gt: &PanopticImage,
        pred: &PanopticImage,
        g: &Indexed,
        p: &Indexed,
    ) -> Result<Self, PanopticError> {
        let mut counts: FxHashMap<u64, u64> = FxHashMap::default();
        // Count runs of equal pairs before touching the map: most neighbours share both ids.
        let mut run_key = None;
        let mut run = 0u64;
        for (&a, &b) in gt.ids.iter().zip(&pred.ids) {
            let key = pair_key(a, b);
            if Some(key) == run_key {
                run += 1;
            } else {
                if let Some(k) = run_key {
                    *counts.entry(k).or_default() += run;
                }
                run_key = Some(key);
                run = 1;
            }
        }
        if let Some(k) = run_key {
            *counts.entry(k).or_default() += run;
        }
        let mut keys: Vec<u64> = counts.keys().copied().collect();
        keys.sort_unstable();
        let mut gt_area = vec![0u64; gt.segments.len()];
        let mut pred_area = vec![0u64; pred.segments.len()];
        let mut pred_void = vec![0u64; pred.segments.len()];
        let mut pairs = Vec::with_capacity(keys.len());
        for key in keys {
            let n = counts[&key];
            let (a, b) = ((key >> 32) as u32, key as u32);
            let lookup = |ix: &Indexed, id: u32, side| -> Result<Option<usize>, PanopticError> {
                if id == VOID {
                    Ok(None)
                } else {
                    ix.by_id
                        .get(&id)
                        .map(|&i| Some(i))
                        .ok_or(PanopticError::UnlistedSegment { side, id })
                }
            };
            let gi = lookup(g, a, Side::GroundTruth)?;
            let pi = lookup(p, b, Side::Prediction)?;
            if let Some(gi) = gi {
                gt_area[gi] += n;
            }
            if let Some(pi) = pi {
                pred_area[pi] += n;
                if gi.is_none() {
                    pred_void[pi] += n;
                }
            }
            pairs.push((gi, pi, n));
        }
        for (side, img, area) in [
            (Side::GroundTruth, gt, &gt_area),
            (Side::Prediction, pred, &pred_area),
        ] {
            if let Some(i) = area.iter().position(|&a| a == 0) {
                return Err(PanopticError::EmptySegment {
                    side,
                    id: img.segments[i].id,
                });
            }
        }
        Ok(Self {
            pairs,
            counts,
            gt_area,
            pred_area,
            pred_void,
        })
    }

    fn get(&self, gt_id: u32, pred_id: u32) -> u64 {
        self.counts
            .get(&pair_key(gt_id, pred_id))
            .copied()
            .unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cityscapes_categories_are_the_19_train_ids() {
        let c = Categories::cityscapes();
        assert_eq!(c.len(), 19);
        for (i, cat) in c.list().iter().enumerate() {
            assert_eq!(cat.id as usize, i);
        }
        let things: Vec<&str> = c
            .list()
            .iter()
            .filter(|c| c.isthing)
            .map(|c| c.name.as_str())
            .collect();
        assert_eq!(
            things,
            [
                "person",
                "rider",
                "car",
                "truck",
                "bus",
                "train",
                "motorcycle",
                "bicycle"
            ]
        );
    }

    #[test]
    fn from_labels_groups_pixels_into_segments() {
        let cats = Categories::cityscapes();
        // road, road, car#5, car#5, car#0, void, car#7
        let classes = [0, 0, 13, 13, 13, 255, 13];
        let inst = [9, 3, 5, 5, 0, 0, 7];
        let img =
            PanopticImage::from_labels(&classes, &inst, 7, 1, &cats, |i| Some(i as f32 / 10.0))
                .unwrap();
        assert_eq!(img.ids, [1, 1, 2, 2, 3, 0, 4]);
        assert_eq!(img.segments.len(), 4);
        assert_eq!(img.segments[1].score, Some(0.5));
        assert_eq!(img.segments[2].score, None);
        assert_eq!(img.classes(&cats, Side::Prediction).unwrap(), classes);
        assert!(matches!(
            PanopticImage::from_labels(&[40], &[0], 1, 1, &cats, |_| None),
            Err(PanopticError::BadClass { value: 40, .. })
        ));
    }
}
