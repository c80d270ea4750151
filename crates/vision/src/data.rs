//! Training data: Cityscapes-layout folders (the simulator's export and the real Cityscapes
//! gtFine, read by `wayguard_datagen::dataset`) and Mapillary Vistas v2.0 folders
//! ([`crate::vistas`]), the design's transforms (resize, horizontal flip
//! p = 0.5, colour jitter, ImageNet normalisation; masks nearest-neighbour only), Panoptic-
//! DeepLab's random-scale crops ([`Framing::Crop`]), and a batch
//! prefetcher that decodes and augments on a worker thread while the step runs (burn's
//! `DataLoader` idea, without its trait machinery).

use crate::labelled::LabelledImage;
use crate::targets::{self, Targets};
use crate::vistas::{self, SkipList, VistasFrame};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, sync_channel};
use std::thread::JoinHandle;
use wayguard_datagen::dataset::{self, FrameName};

/// ImageNet channel statistics (torchvision's `Normalize`).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The design's heatmap sigma: 8 px at the 260x512 network input. At other sizes it scales with
/// the image height, so a low-resolution step sees the same heatmap relative to the objects.
pub const CENTER_SIGMA_AT_260: f32 = 8.0;

/// Thing instances smaller than this many pixels at the 260x512 input (scaled with the image
/// area at other sizes) get no center and no offset target; their pixels keep their class.
/// Why: the simulator's streets show dozens of walkers a few pixels tall near the horizon (44
/// instances in a typical held-out frame); each gets the same sigma-8 Gaussian as a person two
/// metres away, so their heatmaps merge into a band along the horizon, and the first shipped
/// model learned exactly that band (heat everywhere along it, no peak on the near person).
/// 64 px is a person about 30 m away (14 x 5 px at the 90-degree camera): too far to matter in
/// the next 3 s, and below the one cell of the stride-8 heatmap that could hold its center.
/// They still count as ground truth in `eval perception`, so PQ pays for missing them.
pub const MIN_INSTANCE_AREA_AT_260: usize = 64;

/// The panoptic targets of one input `width` x `height` whose pixels are `scale` times the size
/// of the 260x512 frame's (`height / 260` for a whole resized frame; a crop's frame's): the
/// heatmap sigma and the minimum instance area scaled from their 260x512 values.
pub fn targets_at(
    width: usize,
    height: usize,
    scale: f32,
    semantic: &[u8],
    instances: &[u16],
) -> targets::Targets {
    let sigma = CENTER_SIGMA_AT_260 * scale;
    let min_area = (MIN_INSTANCE_AREA_AT_260 as f32 * scale * scale)
        .round()
        .max(1.0) as usize;
    targets::build(width, height, semantic, instances, sigma, min_area)
}

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error(transparent)]
    Dataset(#[from] dataset::DatasetError),
    #[error(transparent)]
    Vistas(#[from] vistas::VistasError),
    #[error("{path}: no frames found (expected leftImg8bit/<split>/<city>/*_leftImg8bit.png)")]
    Empty { path: String },
    #[error("{path}: split `{split}` has no frames")]
    EmptySplit { path: String, split: String },
}

/// How a dataset folder is laid out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `leftImg8bit/` + `gtFine/` (Cityscapes and the simulator's export).
    #[default]
    Cityscapes,
    /// Mapillary Vistas v2.0 (`config_v2.0.json`, `{split}/images`, `{split}/v2.0/...`).
    Vistas,
}

/// A list of frames from one or more dataset folders, of either layout. Cityscapes frames keep
/// their `(root, name)` pairs, which other crates read directly; Vistas frames follow them in
/// the index order.
#[derive(Clone, Debug, Default)]
pub struct FrameList {
    pub frames: Vec<(PathBuf, FrameName)>,
    pub vistas: Vec<VistasFrame>,
}

/// One frame of a [`FrameList`].
#[derive(Clone, Copy, Debug)]
pub enum DatasetFrame<'a> {
    Cityscapes(&'a Path, &'a FrameName),
    Vistas(&'a VistasFrame),
}

impl DatasetFrame<'_> {
    /// The name that skip-and-count reports.
    pub fn stem(&self) -> String {
        match self {
            Self::Cityscapes(_, name) => name.stem(),
            Self::Vistas(f) => f.key.clone(),
        }
    }

    /// Decodes the frame's image, train ids and instance ids.
    pub fn decode(&self) -> Result<LabelledImage, DataError> {
        match *self {
            Self::Cityscapes(root, name) => {
                let s = dataset::load(root, name)?;
                let table = targets::train_id_table();
                Ok(LabelledImage {
                    width: s.width,
                    height: s.height,
                    train_ids: s.labels.iter().map(|&l| table[l as usize]).collect(),
                    rgb: s.rgb,
                    instances: s.instances,
                })
            }
            Self::Vistas(f) => Ok(vistas::load(f)?),
        }
    }
}

impl FrameList {
    /// Every frame of `split` (e.g. "train", "val") under `root`.
    pub fn cityscapes(root: &Path, split: &str) -> Result<Self, DataError> {
        let all = dataset::list_frames(root)?;
        if all.is_empty() {
            return Err(DataError::Empty {
                path: root.display().to_string(),
            });
        }
        let frames: Vec<_> = all
            .into_iter()
            .filter(|f| f.split == split)
            .map(|f| (root.to_path_buf(), f))
            .collect();
        if frames.is_empty() {
            return Err(DataError::EmptySplit {
                path: root.display().to_string(),
                split: split.into(),
            });
        }
        Ok(Self {
            frames,
            vistas: Vec::new(),
        })
    }

    /// Every frame of Vistas split `split` ("training", "validation") under `root` but those in
    /// `skip`, and how many the skip list removed.
    pub fn vistas(root: &Path, split: &str, skip: &SkipList) -> Result<(Self, usize), DataError> {
        let (frames, skipped) = vistas::list_frames(root, split, skip)?;
        if frames.is_empty() {
            return Err(DataError::EmptySplit {
                path: root.display().to_string(),
                split: split.into(),
            });
        }
        let list = Self {
            frames: Vec::new(),
            vistas: frames,
        };
        Ok((list, skipped))
    }

    /// Adds `other`'s frames after this list's (per layout).
    pub fn append(&mut self, mut other: Self) {
        self.frames.append(&mut other.frames);
        self.vistas.append(&mut other.vistas);
    }

    /// Frame `i`, `i < len()`.
    pub fn get(&self, i: usize) -> DatasetFrame<'_> {
        match self.frames.get(i) {
            Some((root, name)) => DatasetFrame::Cityscapes(root, name),
            None => DatasetFrame::Vistas(&self.vistas[i - self.frames.len()]),
        }
    }

    pub fn len(&self) -> usize {
        self.frames.len() + self.vistas.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Augmentation settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augment {
    pub flip: bool,
    /// Colour jitter strength: brightness, contrast and saturation factors are drawn uniformly
    /// from [1 - j, 1 + j] (torchvision `ColorJitter(j, j, j)`).
    pub jitter: f32,
}

impl Augment {
    pub const NONE: Self = Self {
        flip: false,
        jitter: 0.0,
    };
}

/// How a frame becomes a network input of a given size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Framing {
    /// The whole frame resized to the input.
    Resize,
    /// Panoptic-DeepLab's training crop: the frame resized to `frame_width` x `frame_height`
    /// times a factor drawn uniformly from `scale` (at least the input's size), and a window
    /// of the input's size at a uniformly drawn place in it.
    Crop {
        frame_width: usize,
        frame_height: usize,
        scale: [f32; 2],
    },
}

/// One decoded, resized, augmented sample.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// Normalised CHW floats.
    pub image: Vec<f32>,
    pub targets: Targets,
}

/// A batch in the layouts the tensors want (NCHW, row-major).
#[derive(Clone, Debug)]
pub struct Batch {
    pub size: usize,
    pub height: usize,
    pub width: usize,
    pub images: Vec<f32>,
    pub semantic: Vec<i64>,
    pub center: Vec<f32>,
    pub offsets: Vec<f32>,
    pub thing_mask: Vec<f32>,
    /// Samples that could not be read and were replaced (skip-and-count).
    pub skipped: Vec<String>,
}

/// Nearest-neighbour resize with half-pixel centres, `ch` interleaved channels: the only
/// resize labels and ids may get.
pub fn resize_nearest<T: Copy>(
    src: &[T],
    sw: usize,
    sh: usize,
    dw: usize,
    dh: usize,
    ch: usize,
) -> Vec<T> {
    let mut out = Vec::with_capacity(dw * dh * ch);
    for y in 0..dh {
        let sy = ((y as f64 + 0.5) * sh as f64 / dh as f64) as usize;
        let row = sy.min(sh - 1) * sw;
        for x in 0..dw {
            let sx = (((x as f64 + 0.5) * sw as f64 / dw as f64) as usize).min(sw - 1);
            let p = (row + sx) * ch;
            out.extend_from_slice(&src[p..p + ch]);
        }
    }
    out
}

/// Bilinear RGB resize with half-pixel centres (PIL / torchvision without antialias), to floats
/// in [0, 1], interleaved.
pub fn resize_rgb_to_unit(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; dw * dh * 3];
    let sample = |x: usize, y: usize, c: usize| src[(y * sw + x) * 3 + c] as f32 / 255.0;
    for y in 0..dh {
        let fy = ((y as f32 + 0.5) * sh as f32 / dh as f32 - 0.5).clamp(0.0, (sh - 1) as f32);
        let (y0, ty) = (fy.floor() as usize, fy.fract());
        let y1 = (y0 + 1).min(sh - 1);
        for x in 0..dw {
            let fx = ((x as f32 + 0.5) * sw as f32 / dw as f32 - 0.5).clamp(0.0, (sw - 1) as f32);
            let (x0, tx) = (fx.floor() as usize, fx.fract());
            let x1 = (x0 + 1).min(sw - 1);
            for c in 0..3 {
                let top = sample(x0, y0, c) * (1.0 - tx) + sample(x1, y0, c) * tx;
                let bottom = sample(x0, y1, c) * (1.0 - tx) + sample(x1, y1, c) * tx;
                out[(y * dw + x) * 3 + c] = top * (1.0 - ty) + bottom * ty;
            }
        }
    }
    out
}

fn flip_rows<T: Copy>(v: &mut [T], width: usize, ch: usize) {
    for row in v.chunks_exact_mut(width * ch) {
        for x in 0..width / 2 {
            for c in 0..ch {
                row.swap(x * ch + c, (width - 1 - x) * ch + c);
            }
        }
    }
}

/// Colour jitter on interleaved [0, 1] RGB: brightness, contrast and saturation factors as
/// torchvision's `ColorJitter`, applied in a fixed order (torchvision permutes it; the fixed
/// order still randomises all three and keeps a sample reproducible from its seed).
fn jitter(rgb: &mut [f32], strength: f32, rng: &mut ChaCha8Rng) {
    if strength <= 0.0 {
        return;
    }
    let mut draw = || rng.random_range(1.0 - strength..=1.0 + strength);
    let (b, c, s) = (draw(), draw(), draw());
    let gray = |p: &[f32]| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
    for v in rgb.iter_mut() {
        *v = (*v * b).clamp(0.0, 1.0);
    }
    let mean = rgb.chunks_exact(3).map(gray).sum::<f32>() / (rgb.len() / 3).max(1) as f32;
    for p in rgb.chunks_exact_mut(3) {
        let g = gray(p);
        for v in p.iter_mut() {
            let contrasted = (*v - mean) * c + mean;
            let saturated = (contrasted - g) * s + g;
            *v = saturated.clamp(0.0, 1.0);
        }
    }
}

/// Rows `y0..y0 + height` and columns `x0..x0 + width` of a `src_width`-wide image with `ch`
/// interleaved channels.
fn window<T: Copy>(
    src: &[T],
    src_width: usize,
    ch: usize,
    (x0, y0): (usize, usize),
    (width, height): (usize, usize),
) -> Vec<T> {
    let mut out = Vec::with_capacity(width * height * ch);
    for y in y0..y0 + height {
        let row = (y * src_width + x0) * ch;
        out.extend_from_slice(&src[row..row + width * ch]);
    }
    out
}

/// Loads one frame, brings it to the `width` x `height` input as `framing` says, augments it
/// and builds its targets. A whole-frame resize draws nothing from `rng` before the flip, so
/// its samples do not depend on the crop code.
pub fn prepare(
    frame: DatasetFrame<'_>,
    (width, height): (usize, usize),
    framing: Framing,
    augment: Augment,
    rng: &mut ChaCha8Rng,
) -> Result<Prepared, DataError> {
    let s = frame.decode()?;
    let (mut rgb, mut sem, mut inst, scale) = match framing {
        Framing::Resize => (
            resize_rgb_to_unit(&s.rgb, s.width, s.height, width, height),
            resize_nearest(&s.train_ids, s.width, s.height, width, height, 1),
            resize_nearest(&s.instances, s.width, s.height, width, height, 1),
            height as f32 / 260.0,
        ),
        Framing::Crop {
            frame_width,
            frame_height,
            scale: [low, high],
        } => {
            let factor = if high > low {
                rng.random_range(low..=high)
            } else {
                low
            };
            let fw = ((frame_width as f32 * factor).round() as usize).max(width);
            let fh = ((frame_height as f32 * factor).round() as usize).max(height);
            let x0 = rng.random_range(0..=fw - width);
            let y0 = rng.random_range(0..=fh - height);
            let (at, size) = ((x0, y0), (width, height));
            let rgb = resize_rgb_to_unit(&s.rgb, s.width, s.height, fw, fh);
            let sem = resize_nearest(&s.train_ids, s.width, s.height, fw, fh, 1);
            let inst = resize_nearest(&s.instances, s.width, s.height, fw, fh, 1);
            (
                window(&rgb, fw, 3, at, size),
                window(&sem, fw, 1, at, size),
                window(&inst, fw, 1, at, size),
                fh as f32 / 260.0,
            )
        }
    };
    if augment.flip && rng.random_bool(0.5) {
        flip_rows(&mut rgb, width, 3);
        flip_rows(&mut sem, width, 1);
        flip_rows(&mut inst, width, 1);
    }
    jitter(&mut rgb, augment.jitter, rng);
    let n = width * height;
    let mut image = vec![0.0f32; 3 * n];
    for (p, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            image[c * n + p] = (px[c] - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    Ok(Prepared {
        image,
        targets: targets_at(width, height, scale, &sem, &inst),
    })
}

/// Assembles a batch from `indices` into `list`, decoding in parallel. An unreadable sample is
/// replaced by the next readable frame of the list (and named in `skipped`), so that bad files
/// never stop a long run; only a list with no readable frame at all is an error.
pub fn make_batch(
    list: &FrameList,
    indices: &[usize],
    (width, height): (usize, usize),
    framing: Framing,
    augment: Augment,
    seed: u64,
) -> Result<Batch, DataError> {
    let load = |k: usize, i: usize| {
        let frame = list.get(i % list.len());
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (k as u64).wrapping_mul(0x9E37_79B9));
        prepare(frame, (width, height), framing, augment, &mut rng).map_err(|e| (frame.stem(), e))
    };
    let results: Vec<Result<Prepared, (String, DataError)>> = indices
        .par_iter()
        .enumerate()
        .map(|(k, &i)| load(k, i))
        .collect();
    let mut skipped = Vec::new();
    let mut good = Vec::with_capacity(indices.len());
    for (k, r) in results.into_iter().enumerate() {
        let mut attempt = r;
        let mut next = indices[k];
        let mut tries = 0;
        loop {
            match attempt {
                Ok(p) => {
                    good.push(p);
                    break;
                }
                Err((stem, e)) => {
                    tracing::warn!("skipping unreadable sample {stem}: {e}");
                    skipped.push(stem);
                    tries += 1;
                    if tries >= list.len() {
                        return Err(e);
                    }
                    next += 1;
                    attempt = load(k, next);
                }
            }
        }
    }
    let n = width * height;
    let mut b = Batch {
        size: good.len(),
        height,
        width,
        images: Vec::with_capacity(good.len() * 3 * n),
        semantic: Vec::with_capacity(good.len() * n),
        center: Vec::with_capacity(good.len() * n),
        offsets: Vec::with_capacity(good.len() * 2 * n),
        thing_mask: Vec::with_capacity(good.len() * n),
        skipped,
    };
    for p in good {
        b.images.extend_from_slice(&p.image);
        b.semantic
            .extend(p.targets.semantic.iter().map(|&v| v as i64));
        b.center.extend_from_slice(&p.targets.center);
        b.offsets.extend_from_slice(&p.targets.offsets);
        b.thing_mask.extend_from_slice(&p.targets.thing_mask);
    }
    Ok(b)
}

/// What the prefetcher should build for one step.
#[derive(Clone, Debug)]
pub struct BatchPlan {
    pub step: u64,
    pub indices: Vec<usize>,
    pub width: usize,
    pub height: usize,
    pub framing: Framing,
    pub seed: u64,
}

/// Builds batches on a worker thread, `depth` ahead of the consumer.
pub struct Prefetcher {
    receiver: Receiver<(u64, Result<Batch, DataError>)>,
    worker: Option<JoinHandle<()>>,
}

impl Prefetcher {
    pub fn start(list: FrameList, plans: Vec<BatchPlan>, augment: Augment, depth: usize) -> Self {
        let (tx, rx) = sync_channel(depth.max(1));
        let worker = std::thread::spawn(move || {
            for plan in plans {
                let batch = make_batch(
                    &list,
                    &plan.indices,
                    (plan.width, plan.height),
                    plan.framing,
                    augment,
                    plan.seed,
                );
                if tx.send((plan.step, batch)).is_err() {
                    return;
                }
            }
        });
        Self {
            receiver: rx,
            worker: Some(worker),
        }
    }

    /// The next batch, or `None` when the plan is exhausted.
    pub fn next_batch(&mut self) -> Option<(u64, Result<Batch, DataError>)> {
        self.receiver.recv().ok()
    }
}

impl Drop for Prefetcher {
    fn drop(&mut self) {
        // Dropping the receiver makes the worker's next send fail, which ends it.
        let (_, dummy) = sync_channel(1);
        drop(std::mem::replace(&mut self.receiver, dummy));
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_resize_keeps_ids_and_bilinear_keeps_flat_colour() {
        let ids: Vec<u8> = (0..16).collect();
        let half = resize_nearest(&ids, 4, 4, 2, 2, 1);
        assert_eq!(half, vec![5, 7, 13, 15]);
        let flat = vec![128u8; 5 * 3 * 3];
        let up = resize_rgb_to_unit(&flat, 5, 3, 11, 7);
        assert!(up.iter().all(|&v| (v - 128.0 / 255.0).abs() < 1e-6));
    }

    /// A one-frame Cityscapes folder, 32x16: every pixel's colour is its own (x, y), the left
    /// half is road and a car (instance 26001) stands in the right half.
    fn one_frame_folder(name: &str) -> (PathBuf, FrameList) {
        use wayguard_core::image::{write_gray8, write_gray16, write_rgb};
        let root =
            std::env::temp_dir().join(format!("wayguard-data-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let (w, h) = (32, 16);
        let frame = FrameName {
            split: "train".into(),
            city: "town".into(),
            seq: 0,
            frame: 0,
        };
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|p| [(p % w * 8) as u8, (p / w * 16) as u8, 100])
            .collect();
        let car = |p: usize| p % w >= 20 && p % w < 28 && p / w >= 4 && p / w < 12;
        let labels: Vec<u8> = (0..w * h)
            .map(|p| {
                if car(p) {
                    26
                } else if p % w < 16 {
                    7
                } else {
                    8
                }
            })
            .collect();
        let ids: Vec<u16> = (0..w * h)
            .map(|p| if car(p) { 26001 } else { labels[p] as u16 })
            .collect();
        write_rgb(&frame.image(&root), w, h, &rgb).unwrap();
        write_gray8(&frame.gt(&root, "labelIds"), w, h, &labels).unwrap();
        write_gray16(&frame.gt(&root, "instanceIds"), w, h, &ids).unwrap();
        let list = FrameList::cityscapes(&root, "train").unwrap();
        (root, list)
    }

    #[test]
    fn a_crop_is_a_window_of_the_frame_resized_to_its_scale() {
        let (root, list) = one_frame_folder("crop");
        let whole = |size: (usize, usize)| {
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            prepare(list.get(0), size, Framing::Resize, Augment::NONE, &mut rng).unwrap()
        };
        let crop = |scale: [f32; 2], seed: u64| {
            let framing = Framing::Crop {
                frame_width: 32,
                frame_height: 16,
                scale,
            };
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            prepare(list.get(0), (8, 8), framing, Augment::NONE, &mut rng).unwrap()
        };
        // Where in `frame` (fw wide, fh high) the 8x8 sample sits, if anywhere: its red plane
        // gives the column, its green plane the row.
        let place = |sample: &Prepared, frame: &Prepared, (fw, fh): (usize, usize)| {
            let planes =
                |p: &Prepared, n: usize| [p.image[..n].to_vec(), p.image[n..2 * n].to_vec()];
            let full = planes(frame, fw * fh);
            let cut = planes(sample, 64);
            (0..=fh - 8)
                .flat_map(|y| (0..=fw - 8).map(move |x| (x, y)))
                .find(|&at| (0..2).all(|c| window(&full[c], fw, 1, at, (8, 8)) == cut[c]))
        };
        let mut places = Vec::new();
        for seed in 0..6 {
            let sample = crop([1.0, 1.0], seed);
            let frame = whole((32, 16));
            let at = place(&sample, &frame, (32, 16)).expect("the crop is a window of the frame");
            // Its labels are the same window of the frame's labels.
            assert_eq!(
                sample.targets.semantic,
                window(&frame.targets.semantic, 32, 1, at, (8, 8))
            );
            places.push(at);
            // Seeded: the same seed cuts the same window.
            assert_eq!(crop([1.0, 1.0], seed).image, sample.image);
        }
        places.dedup();
        assert!(
            places.len() > 1,
            "the window moves with the seed: {places:?}"
        );
        // At scale 2 the window is cut from the frame resized to 64x32.
        let doubled = crop([2.0, 2.0], 3);
        assert!(place(&doubled, &whole((64, 32)), (64, 32)).is_some());
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn window_cuts_rows_and_columns() {
        let v: Vec<u8> = (0..20).collect();
        assert_eq!(
            window(&v, 5, 1, (1, 2), (3, 2)),
            vec![11, 12, 13, 16, 17, 18]
        );
        let rgb: Vec<u8> = (0..24).collect();
        assert_eq!(window(&rgb, 4, 3, (2, 1), (1, 1)), vec![18, 19, 20]);
    }

    #[test]
    fn flip_reverses_each_row() {
        let mut v = vec![1, 2, 3, 4, 5, 6];
        flip_rows(&mut v, 3, 1);
        assert_eq!(v, vec![3, 2, 1, 6, 5, 4]);
    }
}
