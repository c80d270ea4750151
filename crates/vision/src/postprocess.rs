//! Panoptic-DeepLab post-processing (Cheng et al. 2020; detectron2 / deeplab2 defaults, design.md
//! section 2): threshold the center heatmap at 0.1, keep local maxima of a 7x7 max-pool, take
//! the top 200; every thing pixel joins the nearest center after adding its predicted offset;
//! an instance's class is the majority vote of its pixels' semantic labels; stuff segments below
//! an area threshold (2048 px at 1024x2048, scaled with the image area) are dropped. NMS-free
//! and proposal-free.
//!
//! Everything is a fixed number of passes over the image (a separable max-pool, one
//! nearest-center pass whose inner loop runs over the few centers, histogram passes); no loop
//! visits the whole image once per instance.

use crate::targets::{IGNORE, is_thing};
use serde::{Deserialize, Serialize};

/// The network's outputs for one image as plain arrays at the network input size: what
/// post-processing reads, from the flex path ([`crate::infer`]) or ONNX Runtime.
#[derive(Clone, Debug)]
pub struct RawOutput {
    pub width: usize,
    pub height: usize,
    /// Argmax train id per pixel.
    pub semantic: Vec<u8>,
    /// Softmax probability of the argmax class per pixel.
    pub semantic_confidence: Vec<f32>,
    /// Sigmoid center heatmap.
    pub center: Vec<f32>,
    /// Offsets (dy, dx) in input pixels, channel-major, already multiplied by the offset scale.
    pub offsets: Vec<f32>,
}

/// Post-processing constants; defaults are the design's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PostConfig {
    #[serde(default = "d_threshold")]
    pub center_threshold: f32,
    #[serde(default = "d_kernel")]
    pub nms_kernel: usize,
    #[serde(default = "d_top_k")]
    pub top_k: usize,
    /// Stuff area threshold at Cityscapes' full 1024x2048; scaled by the image area.
    #[serde(default = "d_stuff_area")]
    pub stuff_area_at_full_res: usize,
}

fn d_threshold() -> f32 {
    0.1
}
fn d_kernel() -> usize {
    7
}
fn d_top_k() -> usize {
    200
}
fn d_stuff_area() -> usize {
    2048
}

impl Default for PostConfig {
    fn default() -> Self {
        Self {
            center_threshold: d_threshold(),
            nms_kernel: d_kernel(),
            top_k: d_top_k(),
            stuff_area_at_full_res: d_stuff_area(),
        }
    }
}

/// One detected thing instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    /// 1-based instance number within the frame (the k of Cityscapes' classId * 1000 + k is
    /// counted per class; this id is frame-wide).
    pub id: u32,
    pub train_id: u8,
    /// Center heatmap value times the mean semantic confidence of its pixels
    /// (Panoptic-DeepLab's instance score).
    pub score: f32,
    /// Predicted center (row, column) in pixels.
    pub center: (f32, f32),
    pub area: usize,
}

/// A panoptic map: a class for every pixel and an id for every thing.
#[derive(Clone, Debug, PartialEq)]
pub struct PanopticFrame {
    pub width: usize,
    pub height: usize,
    /// Train id per pixel (255 where a stuff segment was dropped as too small).
    pub semantic: Vec<u8>,
    /// Per pixel: 0 for stuff, else the `id` of the thing instance it belongs to.
    pub instance: Vec<u32>,
    pub instances: Vec<Instance>,
    /// Heatmap value per pixel, for overlays.
    pub center_heatmap: Vec<f32>,
    /// Traffic-light segments with their classified states (empty without a classifier).
    pub lights: Vec<crate::traffic_light::TrafficLight>,
}

impl PanopticFrame {
    /// The train id of pixel `i`: its instance's class where it belongs to one, else its
    /// semantic class.
    pub fn train_id_at(&self, i: usize) -> u8 {
        match self.instance[i] {
            0 => self.semantic[i],
            id => self
                .instances
                .get(id as usize - 1)
                .map_or(self.semantic[i], |inst| inst.train_id),
        }
    }
}

/// Separable max filter (rows then columns), window `k` (odd), edges clamped.
fn max_filter(v: &[f32], w: usize, h: usize, k: usize) -> Vec<f32> {
    let r = k / 2;
    let mut rows = vec![0.0f32; v.len()];
    for y in 0..h {
        let line = &v[y * w..(y + 1) * w];
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            rows[y * w + x] = line[a..=b].iter().copied().fold(f32::MIN, f32::max);
        }
    }
    let mut out = vec![0.0f32; v.len()];
    for x in 0..w {
        for y in 0..h {
            let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
            out[y * w + x] = (a..=b).map(|yy| rows[yy * w + x]).fold(f32::MIN, f32::max);
        }
    }
    out
}

/// Centers: heatmap local maxima above the threshold, best `top_k` first.
pub fn find_centers(heat: &[f32], w: usize, h: usize, cfg: &PostConfig) -> Vec<(usize, f32)> {
    let pooled = max_filter(heat, w, h, cfg.nms_kernel.max(1) | 1);
    let mut peaks: Vec<(usize, f32)> = heat
        .iter()
        .enumerate()
        .filter(|&(p, &v)| v > cfg.center_threshold && v >= pooled[p])
        .map(|(p, &v)| (p, v))
        .collect();
    peaks.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    peaks.truncate(cfg.top_k);
    peaks
}

/// Groups a raw network output into a panoptic frame.
pub fn panoptic(raw: &RawOutput, cfg: &PostConfig) -> PanopticFrame {
    let (w, h) = (raw.width, raw.height);
    let n = w * h;
    let centers = find_centers(&raw.center, w, h, cfg);
    let centers_yx: Vec<(f32, f32)> = centers
        .iter()
        .map(|&(p, _)| ((p / w) as f32, (p % w) as f32))
        .collect();

    // Nearest center for each thing pixel after adding its offset.
    let mut assignment = vec![u32::MAX; n];
    if !centers.is_empty() {
        for (p, slot) in assignment.iter_mut().enumerate() {
            if !is_thing(raw.semantic[p]) {
                continue;
            }
            let y = (p / w) as f32 + raw.offsets[p];
            let x = (p % w) as f32 + raw.offsets[n + p];
            let mut best = (f32::INFINITY, 0u32);
            for (k, &(cy, cx)) in centers_yx.iter().enumerate() {
                let d = (cy - y).powi(2) + (cx - x).powi(2);
                if d < best.0 {
                    best = (d, k as u32);
                }
            }
            *slot = best.1;
        }
    }

    // Majority class, pixel counts and confidence sums per center.
    let k = centers.len();
    let mut votes = vec![[0u32; 8]; k];
    let mut conf_sum = vec![0.0f32; k];
    for (p, &a) in assignment.iter().enumerate() {
        if a != u32::MAX {
            votes[a as usize][(raw.semantic[p] - 11) as usize] += 1;
            conf_sum[a as usize] += raw.semantic_confidence[p];
        }
    }
    let mut instances = Vec::new();
    let mut new_id = vec![0u32; k];
    for c in 0..k {
        let area: u32 = votes[c].iter().sum();
        if area == 0 {
            continue;
        }
        let (best_class, _) = votes[c]
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
            .expect("eight classes");
        let id = instances.len() as u32 + 1;
        new_id[c] = id;
        instances.push(Instance {
            id,
            train_id: 11 + best_class as u8,
            score: centers[c].1 * conf_sum[c] / area as f32,
            center: centers_yx[c],
            area: area as usize,
        });
    }

    let mut semantic = raw.semantic.clone();
    let mut instance = vec![0u32; n];
    for (p, &a) in assignment.iter().enumerate() {
        if a != u32::MAX {
            let id = new_id[a as usize];
            instance[p] = id;
            // The instance's class overrides the pixel's own thing label (majority vote).
            semantic[p] = instances[id as usize - 1].train_id;
        }
    }

    // Thing pixels with no center at all keep their semantic class but no instance; stuff
    // classes whose total area is below the scaled threshold are dropped (Panoptic-DeepLab
    // applies the threshold per stuff class).
    let min_stuff =
        (cfg.stuff_area_at_full_res as f64 * n as f64 / (1024.0 * 2048.0)).round() as usize;
    let mut stuff_area = [0usize; 256];
    for &s in &semantic {
        stuff_area[s as usize] += 1;
    }
    for s in semantic.iter_mut() {
        if *s != IGNORE && !is_thing(*s) && stuff_area[*s as usize] < min_stuff {
            *s = IGNORE;
        }
    }
    PanopticFrame {
        width: w,
        height: h,
        semantic,
        instance,
        instances,
        center_heatmap: raw.center.clone(),
        lights: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw_with_two_cars(w: usize, h: usize) -> RawOutput {
        let n = w * h;
        let mut semantic = vec![0u8; n];
        let mut center = vec![0.0f32; n];
        let mut offsets = vec![0.0f32; 2 * n];
        // Car A at columns 2..8, car B at 12..18, rows 2..8; centers at (5, 5) and (5, 15).
        for y in 2..8 {
            for x in (2..8).chain(12..18) {
                let p = y * w + x;
                semantic[p] = 13;
                let cx = if x < 10 { 5.0 } else { 15.0 };
                offsets[p] = 5.0 - y as f32;
                offsets[n + p] = cx - x as f32;
            }
        }
        center[5 * w + 5] = 0.9;
        center[5 * w + 6] = 0.5; // a weaker neighbour inside the 7x7 window: suppressed
        center[5 * w + 15] = 0.8;
        RawOutput {
            width: w,
            height: h,
            semantic,
            semantic_confidence: vec![1.0; n],
            center,
            offsets,
        }
    }

    #[test]
    fn two_cars_become_two_instances_with_their_pixels() {
        let raw = raw_with_two_cars(20, 10);
        let f = panoptic(&raw, &PostConfig::default());
        assert_eq!(f.instances.len(), 2);
        assert_eq!(f.instances[0].area, 36);
        assert_eq!(f.instances[1].area, 36);
        assert_eq!(f.instance[3 * 20 + 3], 1);
        assert_eq!(f.instance[3 * 20 + 13], 2);
        assert_eq!(f.instance[0], 0);
        assert!((f.instances[0].score - 0.9).abs() < 1e-6);
    }

    #[test]
    fn majority_vote_sets_the_instance_class() {
        let mut raw = raw_with_two_cars(20, 10);
        // Two pixels of car A look like a truck (14): the car majority wins and relabels them.
        raw.semantic[2 * 20 + 2] = 14;
        raw.semantic[2 * 20 + 3] = 14;
        let f = panoptic(&raw, &PostConfig::default());
        assert_eq!(f.semantic[2 * 20 + 2], 13);
        assert_eq!(f.instances[0].train_id, 13);
    }

    #[test]
    fn below_threshold_no_instances_and_small_stuff_dropped() {
        let mut raw = raw_with_two_cars(20, 10);
        raw.center.iter_mut().for_each(|c| *c *= 0.1);
        let cfg = PostConfig {
            // 150 px at this 20x10 image.
            stuff_area_at_full_res: 150 * 1024 * 2048 / 200,
            ..PostConfig::default()
        };
        let f = panoptic(&raw, &cfg);
        assert!(f.instances.is_empty());
        assert!(f.instance.iter().all(|&i| i == 0));
        // 128 road pixels < the scaled threshold of 150 px: dropped to 255.
        assert_eq!(f.semantic[0], IGNORE);
        assert_eq!(f.semantic[2 * 20 + 2], 13);
    }
}
