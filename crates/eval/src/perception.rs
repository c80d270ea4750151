//! Scoring the perception network on a held-out Cityscapes-layout folder (mIoU, PQ/SQ/DQ,
//! AP@0.5 with bootstrap intervals, see [`crate::report`]), and the validation hook the trainer
//! calls (semantic mIoU with cityscapesScripts' conventions, see [`crate::segmentation`]).

use crate::panoptic::{
    Categories, PanopticError, PanopticImage, PanopticStats, cityscapes_panoptic,
};
use crate::report::EvalReport;
use crate::segmentation::ConfusionMatrix;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;
use wayguard_datagen::dataset;
use wayguard_vision::PanopticNet;
use wayguard_vision::data::{Augment, DataError, FrameList, Framing, make_batch};
use wayguard_vision::infer::{Panoptic, run_batch};
use wayguard_vision::targets::train_id_table;
use wayguard_vision::train::{TrainError, Validator};

#[derive(Debug, thiserror::Error)]
pub enum PerceptionEvalError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Dataset(#[from] dataset::DatasetError),
    #[error("{frame}: {cause}")]
    Panoptic { frame: String, cause: PanopticError },
    #[error("{frame}: {message}")]
    Network { frame: String, message: String },
}

/// Scores `model` on every frame of `split` under `root` (or the first `limit`), at each
/// frame's own size (the model resizes internally). `on_frame` is called after each frame.
pub fn evaluate(
    model: &Panoptic,
    root: &Path,
    split: &str,
    limit: Option<usize>,
    replicates: usize,
    rng: &mut ChaCha8Rng,
    mut on_frame: impl FnMut(usize),
) -> Result<EvalReport, PerceptionEvalError> {
    let mut list = FrameList::cityscapes(root, split)?;
    if let Some(n) = limit {
        list.frames.truncate(n);
    }
    let categories = Categories::cityscapes();
    let mut semantic = ConfusionMatrix::cityscapes();
    // Each frame's per-class counts, for the per-class IoU intervals.
    let mut frame_counts: Vec<Vec<(u64, u64, u64)>> = Vec::with_capacity(list.frames.len());
    let mut panoptic = PanopticStats::new(&categories);
    let table = train_id_table();
    for (i, (dir, name)) in list.frames.iter().enumerate() {
        let sample = dataset::load(dir, name)?;
        let (w, h) = (sample.width, sample.height);
        let gt_train: Vec<u8> = sample.labels.iter().map(|&l| table[l as usize]).collect();
        let frame = model
            .infer(&sample.rgb, w, h)
            .map_err(|e| PerceptionEvalError::Network {
                frame: name.stem(),
                message: e.to_string(),
            })?;
        let wrap = |cause| PerceptionEvalError::Panoptic {
            frame: name.stem(),
            cause,
        };
        let mut counts = ConfusionMatrix::cityscapes();
        counts
            .add(&gt_train, &frame.semantic)
            .expect("same size, ids below 19 or 255 by construction");
        semantic.merge(&counts).expect("both Cityscapes-sized");
        frame_counts.push((0..counts.classes()).map(|c| counts.tp_fp_fn(c)).collect());
        let gt = cityscapes_panoptic(&gt_train, &sample.instances, w, h).map_err(wrap)?;
        let pred =
            PanopticImage::from_labels(&frame.semantic, &frame.instance, w, h, &categories, |id| {
                frame.instances.get(id as usize - 1).map(|i| i.score)
            })
            .map_err(wrap)?;
        panoptic.add(&categories, &gt, &pred).map_err(wrap)?;
        on_frame(i + 1);
    }
    let report =
        EvalReport::new(&categories, &semantic, &panoptic, replicates, rng).map_err(|cause| {
            PerceptionEvalError::Panoptic {
                frame: root.display().to_string(),
                cause,
            }
        })?;
    Ok(report.with_iou_intervals(&frame_counts, replicates, rng))
}

/// Semantic validation at a fixed size on the first `frames` frames of a split, on `device`
/// (the training backend's, so the network needs no copy).
pub struct SemanticValidator {
    list: FrameList,
    width: usize,
    height: usize,
    offset_scale: f32,
    device: wayguard_vision::Device,
}

impl SemanticValidator {
    pub fn new(
        root: &Path,
        split: &str,
        frames: usize,
        (height, width): (usize, usize),
        offset_scale: f32,
        device: wayguard_vision::Device,
    ) -> Result<Self, TrainError> {
        let mut list = FrameList::cityscapes(root, split)?;
        list.frames.truncate(frames.max(1));
        Ok(Self {
            list,
            width,
            height,
            offset_scale,
            device,
        })
    }
}

/// Images scored per forward pass during validation.
const VALIDATION_BATCH: usize = 4;

impl Validator for SemanticValidator {
    fn validate(
        &mut self,
        net: &PanopticNet,
        _step: u64,
    ) -> Result<BTreeMap<String, f64>, TrainError> {
        let mut cm = ConfusionMatrix::cityscapes();
        let n = self.width * self.height;
        let indices: Vec<usize> = (0..self.list.len()).collect();
        for chunk in indices.chunks(VALIDATION_BATCH) {
            let batch = make_batch(
                &self.list,
                chunk,
                (self.width, self.height),
                Framing::Resize,
                Augment::NONE,
                0,
            )?;
            let images: Vec<Vec<f32>> = batch.images.chunks(3 * n).map(<[f32]>::to_vec).collect();
            let outs = run_batch(
                net,
                &images,
                self.width,
                self.height,
                self.offset_scale,
                &self.device,
            );
            for (k, out) in outs.iter().enumerate() {
                let gt: Vec<u8> = batch.semantic[k * n..(k + 1) * n]
                    .iter()
                    .map(|&v| v as u8)
                    .collect();
                cm.add(&gt, &out.semantic)
                    .expect("same size and valid ids by construction");
            }
        }
        let mut m = BTreeMap::new();
        m.insert("miou".to_owned(), cm.miou().unwrap_or(0.0));
        Ok(m)
    }

    fn key_metric(&self) -> &str {
        "miou"
    }
}
