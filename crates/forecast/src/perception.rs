//! The perception-outputs mode: train on what the perception network sees instead of the
//! simulator's exact masks, so the forecaster learns the noise it will meet at run time.
//!
//! The data are Cityscapes-layout folders written by `wayguard dataset gen` with one frame per
//! decision (`--every 1 --per-sequence <past + future>`): consecutive frames of an episode
//! share a sequence number. For each sequence with at least `past + future` consecutive
//! frames, the observed frames' dynamic masks (and static context) come from running
//! [`Panoptic`] on the RGB image, and the future frames' targets from the ground-truth label
//! ids, both resized (nearest neighbour, the only resize labels may get) to the forecaster's
//! size. A pixel is dynamic when the thing instance it belongs to (or, outside any instance,
//! its semantic class) is a vehicle (car, truck, bus, train, motorcycle, bicycle: channel 0)
//! or a person or rider (channel 1), the channels of `wayguard_datagen::sequences`.
//!
//! Tested with an untrained tiny network only: no trained perception model exists yet.

use crate::data::{PackedSeq, SeqData, context_from_train_ids};
use crate::{CONTEXT_CHANNELS, DYNAMIC_CHANNELS, ForecastError};
use std::collections::BTreeMap;
use std::path::Path;
use wayguard_datagen::dataset::{FrameName, list_frames, load};
use wayguard_vision::data::resize_nearest;
use wayguard_vision::infer::Panoptic;
use wayguard_vision::postprocess::PanopticFrame;

/// The dynamic channel of a Cityscapes train id.
pub fn channel_of_train_id(train_id: u8) -> Option<usize> {
    match train_id {
        13..=18 => Some(0),
        11 | 12 => Some(1),
        _ => None,
    }
}

/// Dynamic masks [C, H, W] (0/1 bytes) of a panoptic frame at its own size.
pub fn dynamic_from_panoptic(f: &PanopticFrame) -> Vec<u8> {
    let n = f.width * f.height;
    let mut out = vec![0u8; DYNAMIC_CHANNELS * n];
    for i in 0..n {
        if let Some(c) = channel_of_train_id(f.train_id_at(i)) {
            out[c * n + i] = 1;
        }
    }
    out
}

/// Resizes `[C, H, W]` planes by nearest neighbour (the only resize masks may get).
pub fn resize_planes(v: &[u8], ch: usize, sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<u8> {
    v.chunks_exact(sw * sh)
        .take(ch)
        .flat_map(|p| resize_nearest(p, sw, sh, dw, dh, 1))
        .collect()
}

/// Where the perception-mode sequences come from and what they must be.
pub struct PerceptionSpec<'a> {
    pub root: &'a Path,
    pub split: &'a str,
    pub past: usize,
    pub future: usize,
    pub width: usize,
    pub height: usize,
    pub context: bool,
    /// Use at most this many sequences (the first in sorted order).
    pub limit: Option<usize>,
}

/// Builds the sequences of a Cityscapes-layout folder with `model` producing the observed
/// masks; `on_sequence` is called after each.
pub fn build_sequences(
    spec: &PerceptionSpec<'_>,
    model: &Panoptic,
    on_sequence: &mut dyn FnMut(),
) -> Result<Vec<PackedSeq>, ForecastError> {
    let frames = list_frames(spec.root).map_err(|e| ForecastError::Data {
        path: spec.root.display().to_string(),
        message: e.to_string(),
    })?;
    let mut groups: BTreeMap<(String, u32), Vec<FrameName>> = BTreeMap::new();
    for f in frames.into_iter().filter(|f| f.split == spec.split) {
        groups.entry((f.city.clone(), f.seq)).or_default().push(f);
    }
    let total = spec.past + spec.future;
    let mut out = Vec::new();
    for ((_, _), mut names) in groups {
        names.sort_by_key(|n| n.frame);
        // Only runs of consecutive decisions form a sequence.
        let run = names
            .windows(2)
            .take_while(|w| w[1].frame == w[0].frame + 1)
            .count()
            + 1;
        if run < total {
            continue;
        }
        out.push(build_one(spec, model, &names[..total])?.pack());
        on_sequence();
        if spec.limit.is_some_and(|l| out.len() >= l) {
            break;
        }
    }
    if out.is_empty() {
        return Err(ForecastError::Data {
            path: spec.root.display().to_string(),
            message: format!(
                "no sequence of {total} consecutive frames in split `{}` (write one with \
                 `wayguard dataset gen --every 1 --per-sequence {total}`)",
                spec.split
            ),
        });
    }
    Ok(out)
}

fn build_one(
    spec: &PerceptionSpec<'_>,
    model: &Panoptic,
    names: &[FrameName],
) -> Result<SeqData, ForecastError> {
    let (w, h) = (spec.width, spec.height);
    let mut masks = Vec::with_capacity(names.len() * DYNAMIC_CHANNELS * w * h);
    let mut context = Vec::with_capacity(names.len() * CONTEXT_CHANNELS * w * h);
    for (t, name) in names.iter().enumerate() {
        let s = load(spec.root, name).map_err(|e| ForecastError::Data {
            path: name.image(spec.root).display().to_string(),
            message: e.to_string(),
        })?;
        if t < spec.past {
            let f = model
                .infer(&s.rgb, s.width, s.height)
                .map_err(|e| ForecastError::Data {
                    path: name.image(spec.root).display().to_string(),
                    message: e.to_string(),
                })?;
            let d = dynamic_from_panoptic(&f);
            masks.extend(resize_planes(&d, DYNAMIC_CHANNELS, f.width, f.height, w, h));
            let c = context_from_train_ids(&f.semantic, f.width, f.height);
            context.extend(resize_planes(&c, CONTEXT_CHANNELS, f.width, f.height, w, h));
        } else {
            let n = s.width * s.height;
            let mut d = vec![0u8; DYNAMIC_CHANNELS * n];
            for (i, &l) in s.labels.iter().enumerate() {
                if let Some(c) = wayguard_datagen::sequences::channel_of(l) {
                    d[c * n + i] = 1;
                }
            }
            masks.extend(resize_planes(&d, DYNAMIC_CHANNELS, s.width, s.height, w, h));
            // The future's context is never read (the rollout holds the last observed one).
            context.extend(std::iter::repeat_n(0u8, CONTEXT_CHANNELS * w * h));
        }
    }
    Ok(SeqData {
        width: w,
        height: h,
        past: spec.past,
        frames: names.len(),
        masks,
        context: spec.context.then_some(context),
        instances: None,
        ego: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_vision::{Device, ModelConfig};

    #[test]
    fn an_untrained_perception_network_feeds_the_forecaster_sequences() {
        let root = std::env::temp_dir().join(format!("wayguard-fc-perc-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let spec = wayguard_datagen::dataset::GenSpec {
            scenario: wayguard_sim::Scenario::load("crowded-sidewalk", None).unwrap(),
            frames: 7,
            width: 128,
            height: 64,
            every: 1,
            per_sequence: 7,
            val_every: 0,
            seed: 3,
        };
        wayguard_datagen::dataset::generate(&spec, &root, || {}).unwrap();
        let d = Device::flex();
        let _rng = crate::rng_test_lock();
        let net = ModelConfig::tiny().init(&d);
        let model = Panoptic::new(net, (64, 128), d);
        let ps = PerceptionSpec {
            root: &root,
            split: "train",
            past: 4,
            future: 3,
            width: 32,
            height: 16,
            context: true,
            limit: None,
        };
        let seqs = build_sequences(&ps, &model, &mut || {}).unwrap();
        assert_eq!(seqs.len(), 1);
        let s = seqs[0].unpack();
        assert_eq!((s.width, s.height, s.past, s.frames), (32, 16, 4, 7));
        assert_eq!(s.masks.len(), 7 * DYNAMIC_CHANNELS * 32 * 16);
        assert!(
            s.history(4, true)
                .unwrap()
                .iter()
                .all(|f| f.context().is_some())
        );
        // Too long a sequence asked for: a clear error naming the command that writes one.
        let long = PerceptionSpec { past: 6, ..ps };
        let e = build_sequences(&long, &model, &mut || {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("--per-sequence 9"), "{e}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
