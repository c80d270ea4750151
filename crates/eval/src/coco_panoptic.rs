//! The COCO panoptic format, as panopticapi and cityscapesScripts' `createPanopticImgs`
//! read and write it: one JSON file (`annotations[]` with `image_id`, `file_name` and
//! `segments_info[]` of `{id, category_id, iscrowd, area, bbox}`; `categories[]` of `{id,
//! name, isthing}`; `images[]` optional) and one RGB PNG per image whose pixel is its
//! segment id as R + 256 G + 256² B (0 = VOID).
//!
//! Evaluation pairs files exactly as panopticapi's `pq_compute` does: every ground-truth
//! annotation needs a prediction with the same `image_id` (extra predictions are ignored),
//! categories come from the ground-truth JSON, predicted areas are counted from the PNG.
//! Where panopticapi would silently pick one of two duplicates or use a stated area the PNG
//! does not have, this module stops with an error naming the file and the field instead.

use crate::panoptic::{
    Categories, Category, PanopticError, PanopticImage, PanopticStats, Segment, Side, VOID,
};
use crate::segmentation::ConfusionMatrix;
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use wayguard_core::image::{ImageError, read_png, write_rgb};

/// The largest segment id an RGB PNG can hold.
pub const MAX_SEGMENT_ID: u32 = 0xFF_FFFF;

#[derive(Debug, thiserror::Error)]
// Causes are kept in the messages rather than as `source()`, so that a caller printing the
// error chain (anyhow's `{:#}`) shows each cause once.
pub enum CocoError {
    #[error("{path}: {error}")]
    Io { path: String, error: std::io::Error },
    /// Unparsable JSON, or a field with a value the format does not allow.
    #[error("{path}: {field}: {message}")]
    Field {
        path: String,
        field: String,
        message: String,
    },
    /// An unreadable or unwritable PNG (the message names it).
    #[error("{0}")]
    Png(ImageError),
    #[error("{path}: {message}")]
    PngKind { path: String, message: String },
    /// `context` names the PNG and its annotation in the JSON.
    #[error("{context}: {error}")]
    Image {
        context: String,
        error: PanopticError,
    },
    #[error("{gt_json} annotations[{index}]: no prediction for image_id {image_id} in {pred_json}")]
    MissingPrediction {
        gt_json: String,
        pred_json: String,
        index: usize,
        image_id: ImageId,
    },
    #[error(
        "{pred_png} is {pred_width}x{pred_height} but its ground truth {gt_png} is {gt_width}x{gt_height}"
    )]
    SizeMismatch {
        gt_png: String,
        pred_png: String,
        gt_width: usize,
        gt_height: usize,
        pred_width: usize,
        pred_height: usize,
    },
    #[error("{path}: segment id {id} is above {MAX_SEGMENT_ID} and does not fit an RGB id PNG")]
    IdTooLarge { path: String, id: u32 },
    #[error("{path}: {error}")]
    Segments { path: String, error: PanopticError },
}

fn shown(p: &Path) -> String {
    p.display().to_string()
}

fn field_err(path: &Path, field: String, message: impl Into<String>) -> CocoError {
    CocoError::Field {
        path: shown(path),
        field,
        message: message.into(),
    }
}

/// An image id: COCO uses integers, cityscapesScripts strings (the frame's stem).
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ImageId {
    Int(i64),
    Str(String),
}

impl fmt::Display for ImageId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImageId::Int(i) => write!(f, "{i}"),
            ImageId::Str(s) => write!(f, "{s:?}"),
        }
    }
}

/// A COCO panoptic JSON file. Unknown fields (`info`, `licenses`, ...) are ignored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoFile {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub images: Vec<CocoImage>,
    pub annotations: Vec<CocoAnnotation>,
    /// Required in ground truth; predictions may omit it (panopticapi reads the gt's).
    #[serde(default)]
    pub categories: Vec<CocoCategory>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    pub id: ImageId,
    pub file_name: String,
    pub width: u32,
    pub height: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    pub image_id: ImageId,
    pub file_name: String,
    pub segments_info: Vec<CocoSegment>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoSegment {
    pub id: u32,
    pub category_id: u32,
    /// 0 or 1; required in ground truth, ignored in predictions (as panopticapi does).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iscrowd: Option<u8>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub area: Option<u64>,
    /// [x, y, width, height]; written, never needed for scoring.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<[serde_json::Number; 4]>,
    /// A wayguard extension panopticapi ignores: detection confidence, for AP.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f32>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    pub id: u32,
    pub name: String,
    pub isthing: u8,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub supercategory: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color: Option<[u8; 3]>,
}

/// Reads a COCO panoptic JSON; a malformed file's error names the field's path
/// (`annotations[3].segments_info[0].category_id`) and the line.
pub fn read_json(path: &Path) -> Result<CocoFile, CocoError> {
    let file = std::fs::File::open(path).map_err(|error| CocoError::Io {
        path: shown(path),
        error,
    })?;
    let mut de = serde_json::Deserializer::from_reader(std::io::BufReader::new(file));
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let field = e.path().to_string();
        field_err(path, field, e.into_inner().to_string())
    })
}

/// The categories of a ground-truth file, in file order.
pub fn categories(file: &CocoFile, path: &Path) -> Result<Categories, CocoError> {
    if file.categories.is_empty() {
        return Err(field_err(path, "categories".into(), "missing or empty"));
    }
    let mut list = Vec::with_capacity(file.categories.len());
    for (i, c) in file.categories.iter().enumerate() {
        let isthing = match c.isthing {
            0 => false,
            1 => true,
            v => {
                return Err(field_err(
                    path,
                    format!("categories[{i}].isthing"),
                    format!("{v}, expected 0 or 1"),
                ));
            }
        };
        list.push(Category {
            id: c.id,
            name: c.name.clone(),
            isthing,
        });
    }
    Categories::new(list).map_err(|e| field_err(path, "categories".into(), e.to_string()))
}

/// Reads an RGB id PNG: ids as R + 256 G + 256² B (an alpha channel is ignored, as
/// panopticapi's `rgb2id` ignores it).
pub fn read_id_png(path: &Path) -> Result<(Vec<u32>, usize, usize), CocoError> {
    let img = read_png(path).map_err(CocoError::Png)?;
    if !img.data16.is_empty() || !(img.channels == 3 || img.channels == 4) {
        return Err(CocoError::PngKind {
            path: shown(path),
            message: format!(
                "expected an 8-bit RGB PNG of segment ids (R + 256 G + 65536 B), found {} channel(s) at {} bits",
                img.channels,
                if img.data16.is_empty() { 8 } else { 16 }
            ),
        });
    }
    let ids = img
        .data8
        .chunks_exact(img.channels)
        .map(|p| p[0] as u32 | (p[1] as u32) << 8 | (p[2] as u32) << 16)
        .collect();
    Ok((ids, img.width, img.height))
}

/// An annotation's segments, checked field by field.
fn segments_of(
    ann: &CocoAnnotation,
    index: usize,
    path: &Path,
    side: Side,
) -> Result<Vec<Segment>, CocoError> {
    let mut out = Vec::with_capacity(ann.segments_info.len());
    for (j, s) in ann.segments_info.iter().enumerate() {
        let field = |name: &str| format!("annotations[{index}].segments_info[{j}].{name}");
        let iscrowd = match (s.iscrowd, side) {
            (Some(0), _) => false,
            (Some(1), _) => true,
            (None, Side::Prediction) => false,
            (None, Side::GroundTruth) => {
                return Err(field_err(path, field("iscrowd"), "missing"));
            }
            (Some(v), _) => {
                return Err(field_err(
                    path,
                    field("iscrowd"),
                    format!("{v}, expected 0 or 1"),
                ));
            }
        };
        if s.id > MAX_SEGMENT_ID {
            return Err(field_err(
                path,
                field("id"),
                format!(
                    "{} does not fit an RGB id PNG (at most {MAX_SEGMENT_ID})",
                    s.id
                ),
            ));
        }
        out.push(Segment {
            id: s.id,
            category_id: s.category_id,
            iscrowd,
            score: s.score,
        });
    }
    Ok(out)
}

/// Pixels per segment id.
fn pixel_counts(ids: &[u32]) -> FxHashMap<u32, u64> {
    let mut counts: FxHashMap<u32, u64> = FxHashMap::default();
    for run in ids.chunk_by(|a, b| a == b) {
        *counts.entry(run[0]).or_default() += run.len() as u64;
    }
    counts
}

struct Pair {
    gt: usize,
    pred: usize,
    gt_segments: Vec<Segment>,
    pred_segments: Vec<Segment>,
}

/// A ground-truth and a prediction file set, paired and checked, ready to score.
pub struct CocoEval {
    categories: Categories,
    gt: CocoFile,
    pred: CocoFile,
    gt_json: PathBuf,
    gt_dir: PathBuf,
    pred_json: PathBuf,
    pred_dir: PathBuf,
    pairs: Vec<Pair>,
}

impl CocoEval {
    /// Reads both JSON files, checks every field and pairs annotations by `image_id`. PNGs
    /// are read later, one per image, by [`CocoEval::run`].
    pub fn open(
        gt_json: &Path,
        gt_dir: &Path,
        pred_json: &Path,
        pred_dir: &Path,
    ) -> Result<Self, CocoError> {
        let gt = read_json(gt_json)?;
        let pred = read_json(pred_json)?;
        let categories = categories(&gt, gt_json)?;
        if gt.annotations.is_empty() {
            return Err(field_err(
                gt_json,
                "annotations".into(),
                "empty: nothing to score",
            ));
        }
        let mut by_id: FxHashMap<&ImageId, usize> = FxHashMap::default();
        for (i, a) in pred.annotations.iter().enumerate() {
            if let Some(first) = by_id.insert(&a.image_id, i) {
                return Err(field_err(
                    pred_json,
                    format!("annotations[{i}].image_id"),
                    format!("{} repeats annotations[{first}]", a.image_id),
                ));
            }
        }
        let mut seen: FxHashMap<&ImageId, usize> = FxHashMap::default();
        let mut pairs = Vec::with_capacity(gt.annotations.len());
        for (i, a) in gt.annotations.iter().enumerate() {
            if let Some(first) = seen.insert(&a.image_id, i) {
                return Err(field_err(
                    gt_json,
                    format!("annotations[{i}].image_id"),
                    format!("{} repeats annotations[{first}]", a.image_id),
                ));
            }
            let &p = by_id
                .get(&a.image_id)
                .ok_or_else(|| CocoError::MissingPrediction {
                    gt_json: shown(gt_json),
                    pred_json: shown(pred_json),
                    index: i,
                    image_id: a.image_id.clone(),
                })?;
            pairs.push(Pair {
                gt: i,
                pred: p,
                gt_segments: segments_of(a, i, gt_json, Side::GroundTruth)?,
                pred_segments: segments_of(&pred.annotations[p], p, pred_json, Side::Prediction)?,
            });
        }
        Ok(Self {
            categories,
            gt,
            pred,
            gt_json: gt_json.to_owned(),
            gt_dir: gt_dir.to_owned(),
            pred_json: pred_json.to_owned(),
            pred_dir: pred_dir.to_owned(),
            pairs,
        })
    }

    /// Images to score (the ground truth's annotations).
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    pub fn categories(&self) -> &Categories {
        &self.categories
    }

    /// Scores every image (in parallel, one image's pixels in memory per thread) and merges
    /// the results in file order, so the numbers do not depend on the thread count. The
    /// semantic confusion matrix is over the classes the panoptic maps imply (category
    /// index per pixel; gt VOID ignored, predicted VOID a miss). `on_image` is called after
    /// each image.
    pub fn run(
        &self,
        on_image: impl Fn() + Sync,
    ) -> Result<(ConfusionMatrix, PanopticStats), CocoError> {
        let per_image: Vec<(ConfusionMatrix, PanopticStats)> = self
            .pairs
            .par_iter()
            .map(|pair| {
                let r = self.score(pair);
                on_image();
                r
            })
            .collect::<Result<_, _>>()?;
        let mut semantic = ConfusionMatrix::new(self.categories.len())
            .expect("Categories holds at most 254 categories");
        let mut stats = PanopticStats::new(&self.categories);
        for (m, s) in &per_image {
            semantic.merge(m).expect("same category count");
            stats.merge(s).expect("same category count");
        }
        Ok((semantic, stats))
    }

    fn score(&self, pair: &Pair) -> Result<(ConfusionMatrix, PanopticStats), CocoError> {
        let gt_ann = &self.gt.annotations[pair.gt];
        let pred_ann = &self.pred.annotations[pair.pred];
        let gt_png = self.gt_dir.join(&gt_ann.file_name);
        let pred_png = self.pred_dir.join(&pred_ann.file_name);
        let (gt_ids, gw, gh) = read_id_png(&gt_png)?;
        let (pred_ids, pw, ph) = read_id_png(&pred_png)?;
        if (gw, gh) != (pw, ph) {
            return Err(CocoError::SizeMismatch {
                gt_png: shown(&gt_png),
                pred_png: shown(&pred_png),
                gt_width: gw,
                gt_height: gh,
                pred_width: pw,
                pred_height: ph,
            });
        }
        // panopticapi takes gt areas from the JSON; they must be the PNG's, or the scores
        // would rest on pixels the map does not have.
        let counts = pixel_counts(&gt_ids);
        for (j, s) in gt_ann.segments_info.iter().enumerate() {
            let n = counts.get(&s.id).copied().unwrap_or(0);
            if let Some(area) = s.area
                && area != n
            {
                return Err(field_err(
                    &self.gt_json,
                    format!("annotations[{}].segments_info[{j}].area", pair.gt),
                    format!(
                        "{area}, but {} has {n} pixels with id {}",
                        shown(&gt_png),
                        s.id
                    ),
                ));
            }
        }
        let gt = PanopticImage {
            ids: gt_ids,
            width: gw,
            height: gh,
            segments: pair.gt_segments.clone(),
        };
        let pred = PanopticImage {
            ids: pred_ids,
            width: pw,
            height: ph,
            segments: pair.pred_segments.clone(),
        };
        let image_err = |error: PanopticError| {
            let (png, json, index, ann) = match &error {
                e if e.side() == Some(Side::Prediction) => {
                    (&pred_png, &self.pred_json, pair.pred, pred_ann)
                }
                _ => (&gt_png, &self.gt_json, pair.gt, gt_ann),
            };
            CocoError::Image {
                context: format!(
                    "{} ({} annotations[{index}], image_id {})",
                    shown(png),
                    shown(json),
                    ann.image_id
                ),
                error,
            }
        };
        let stats = PanopticStats::image(&self.categories, &gt, &pred).map_err(image_err)?;
        let mut semantic = ConfusionMatrix::new(self.categories.len())
            .expect("Categories holds at most 254 categories");
        let gt_classes = gt
            .classes(&self.categories, Side::GroundTruth)
            .map_err(image_err)?;
        let pred_classes = pred
            .classes(&self.categories, Side::Prediction)
            .map_err(image_err)?;
        semantic
            .add(&gt_classes, &pred_classes)
            .expect("class maps come from the same categories and size");
        Ok((semantic, stats))
    }
}

/// Writes panoptic images in the COCO panoptic format: each PNG as it is added (to a
/// temporary name, then renamed), the JSON at the end. Areas and boxes are computed from
/// the pixels, as `createPanopticImgs` does.
pub struct CocoWriter {
    png_dir: PathBuf,
    categories: Categories,
    side: Side,
    images: Vec<CocoImage>,
    annotations: Vec<CocoAnnotation>,
}

impl CocoWriter {
    /// `side` only words the errors: ground truth being converted, or predictions.
    pub fn new(png_dir: &Path, categories: Categories, side: Side) -> Self {
        Self {
            png_dir: png_dir.to_owned(),
            categories,
            side,
            images: Vec::new(),
            annotations: Vec::new(),
        }
    }

    /// Writes `png_dir/file_name` and records its annotation.
    pub fn add(
        &mut self,
        image_id: ImageId,
        file_name: &str,
        img: &PanopticImage,
    ) -> Result<(), CocoError> {
        let path = self.png_dir.join(file_name);
        if let Some(s) = img.segments.iter().find(|s| s.id > MAX_SEGMENT_ID) {
            return Err(CocoError::IdTooLarge {
                path: shown(&path),
                id: s.id,
            });
        }
        // Refuse what scoring would refuse, so that a written file always reads back.
        img.validate(&self.categories, self.side)
            .map_err(|error| CocoError::Segments {
                path: shown(&path),
                error,
            })?;
        let index: FxHashMap<u32, usize> = img
            .segments
            .iter()
            .enumerate()
            .map(|(i, s)| (s.id, i))
            .collect();
        // (area, min x, min y, max x, max y) per segment, in one pass.
        let mut boxes = vec![(0u64, usize::MAX, usize::MAX, 0usize, 0usize); img.segments.len()];
        let mut rgb = Vec::with_capacity(img.ids.len() * 3);
        for (pixel, &id) in img.ids.iter().enumerate() {
            rgb.extend_from_slice(&[id as u8, (id >> 8) as u8, (id >> 16) as u8]);
            if id == VOID {
                continue;
            }
            let b = &mut boxes[index[&id]];
            let (x, y) = (pixel % img.width, pixel / img.width);
            b.0 += 1;
            b.1 = b.1.min(x);
            b.2 = b.2.min(y);
            b.3 = b.3.max(x);
            b.4 = b.4.max(y);
        }
        write_rgb(&path, img.width, img.height, &rgb).map_err(CocoError::Png)?;
        let segments_info = img
            .segments
            .iter()
            .zip(&boxes)
            .map(|(s, &(area, x0, y0, x1, y1))| CocoSegment {
                id: s.id,
                category_id: s.category_id,
                iscrowd: Some(s.iscrowd as u8),
                area: Some(area),
                bbox: Some([x0, y0, x1 - x0 + 1, y1 - y0 + 1].map(|v| (v as u64).into())),
                score: s.score,
            })
            .collect();
        self.images.push(CocoImage {
            id: image_id.clone(),
            file_name: file_name.to_owned(),
            width: img.width as u32,
            height: img.height as u32,
        });
        self.annotations.push(CocoAnnotation {
            image_id,
            file_name: file_name.to_owned(),
            segments_info,
        });
        Ok(())
    }

    /// Writes the JSON (to a temporary name, then renamed).
    pub fn finish(self, json_path: &Path) -> Result<(), CocoError> {
        let file = CocoFile {
            images: self.images,
            annotations: self.annotations,
            categories: self
                .categories
                .list()
                .iter()
                .map(|c| CocoCategory {
                    id: c.id,
                    name: c.name.clone(),
                    isthing: c.isthing as u8,
                    supercategory: None,
                    color: None,
                })
                .collect(),
        };
        let io = |path: &Path| {
            let path = shown(path);
            move |error| CocoError::Io { path, error }
        };
        if let Some(dir) = json_path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io(dir))?;
        }
        let tmp = json_path.with_extension("json.partial");
        let text = serde_json::to_vec(&file).expect("COCO structures serialise");
        std::fs::write(&tmp, text).map_err(io(&tmp))?;
        std::fs::rename(&tmp, json_path).map_err(io(json_path))
    }
}
