//! Sequence datasets for the forecaster: per sequence, the dynamic-object masks of `past +
//! future` consecutive camera frames, optionally their semantic maps, and the ego's motion.
//!
//! Format `wayguard-seq-1`: one safetensors file per sequence, `seq_{index:06}.safetensors`,
//! holding
//! * `masks_bits` (u8, shape [T, C, H, ceil(W / 8)]): channel 0 vehicles (car, truck, bus,
//!   motorcycle, bicycle), channel 1 vulnerable road users (person, rider), one bit a pixel,
//!   row-major, least significant bit first within a byte;
//! * `ego` (f32, shape [T, 4]): x, y, heading, speed of the ego at each frame;
//! * `semantic` (u8, shape [T, H, W], only with `--semantic`): Cityscapes label ids;
//! * `instances` (u16, shape [T, H, W], only with `--instances`): the Cityscapes instance
//!   value (`label * 1000 + k`, k the world's id of the thing, the same in every frame) of
//!   each masked pixel, 0 elsewhere: what the forecaster's motion targets are made from;
//!
//! and metadata `format`, `past`, `future`, `dt_s`, `width`, `height`, `scenario`,
//! `episode_seed`, `future_ego` (`moving` or `standing`, see [`FutureEgo`]). An `index.json` lists the files. Safetensors loads by memory map with no
//! parsing beyond its JSON header, so training code reads a sequence in microseconds.

use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;
use wayguard_core::labels::id;
use wayguard_render::RenderedFrame;

pub const FORMAT: &str = "wayguard-seq-1";
pub const CHANNELS: usize = 2;

/// Which mask channel a label belongs to, if any.
pub fn channel_of(label: u8) -> Option<usize> {
    match label {
        id::CAR | id::TRUCK | id::BUS | id::MOTORCYCLE | id::BICYCLE => Some(0),
        id::PERSON | id::RIDER => Some(1),
        _ => None,
    }
}

/// Packs a frame's dynamic-object masks into `[C, H, ceil(W / 8)]` bytes.
pub fn pack_masks(frame: &RenderedFrame) -> Vec<u8> {
    let (w, h) = (frame.width(), frame.height());
    let row = w.div_ceil(8);
    let mut out = vec![0u8; CHANNELS * h * row];
    for y in 0..h {
        for x in 0..w {
            if let Some(c) = channel_of(frame.labels[y * w + x]) {
                out[(c * h + y) * row + x / 8] |= 1 << (x % 8);
            }
        }
    }
    out
}

/// Unpacks `[C, H, ceil(W / 8)]` bits into 0/1 bytes `[C, H, W]`.
pub fn unpack_masks(bits: &[u8], width: usize, height: usize) -> Vec<u8> {
    let row = width.div_ceil(8);
    let mut out = vec![0u8; CHANNELS * height * width];
    for c in 0..CHANNELS {
        for y in 0..height {
            for x in 0..width {
                out[(c * height + y) * width + x] =
                    (bits[(c * height + y) * row + x / 8] >> (x % 8)) & 1;
            }
        }
    }
    out
}

#[derive(Clone, Debug)]
pub struct SeqSpec {
    pub scenario: wayguard_sim::Scenario,
    pub sequences: usize,
    pub past: usize,
    pub future: usize,
    pub width: usize,
    pub height: usize,
    pub semantic: bool,
    /// Also store each masked pixel's instance value (`instances`).
    pub instances: bool,
    pub seed: u64,
    /// What the person does over the future frames (see [`FutureEgo`]).
    pub future_ego: FutureEgo,
}

/// The person's motion over a sequence's future frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FutureEgo {
    /// The planner keeps walking and turning: the future masks mix the traffic's motion with
    /// the camera's (a 20-degree turn shifts a 128-pixel image by about 30 pixels).
    Moving,
    /// The person stands still from the last observed frame on, so the future masks are the
    /// world's own motion seen from the camera at the split point: what the shield asks of a
    /// forecast (its ground-truth futures also hold the person still, `futures.rs`) and what a
    /// forecaster can learn from masks, since the person's next turns are not in them.
    Standing,
    /// The person stands still over every frame, observed ones included: a fixed camera, as a
    /// diagnostic of whether a forecaster learns the things' own motion at all when none of
    /// the observed image motion is the person's (not the runtime's input: a walking person's
    /// camera moves).
    Still,
}

impl FutureEgo {
    pub fn name(self) -> &'static str {
        match self {
            FutureEgo::Moving => "moving",
            FutureEgo::Standing => "standing",
            FutureEgo::Still => "still",
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SeqIndex {
    pub format: String,
    pub past: usize,
    pub future: usize,
    pub width: usize,
    pub height: usize,
    pub dt_s: f64,
    pub files: Vec<String>,
    /// Episodes that ended before a whole sequence was recorded (skipped).
    pub skipped: usize,
}

/// A sequence as read back.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    /// 0/1 bytes [T, C, H, W].
    pub masks: Vec<u8>,
    pub ego: Vec<f32>,
    pub semantic: Option<Vec<u8>>,
    /// [T, H, W] instance values of masked pixels, 0 elsewhere.
    pub instances: Option<Vec<u16>>,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
}

type Error = Box<dyn std::error::Error + Send + Sync>;

/// Records sequences of the heuristic planner's episodes, one frame per decision. Sequence
/// attempt `a` uses the episode seed `derive_seed(seed, 2, a)`; episodes too short for a
/// whole sequence are skipped (and counted).
pub fn generate(spec: &SeqSpec, root: &Path, on_sequence: impl Fn()) -> Result<SeqIndex, Error> {
    use wayguard_render::shade::Appearance;
    use wayguard_sim::policy::{EgoPolicy, HeuristicPolicy};
    std::fs::create_dir_all(root).map_err(|e| format!("{}: {e}", root.display()))?;
    let t_total = spec.past + spec.future;
    let mut env = wayguard_sim::Env::new(spec.scenario.clone())?;
    let decision_s = env.scenario().variants[0].timing.decision_s;
    let mut index = SeqIndex {
        format: FORMAT.into(),
        past: spec.past,
        future: spec.future,
        width: spec.width,
        height: spec.height,
        dt_s: decision_s,
        ..Default::default()
    };
    let mut renderers = wayguard_render::RendererCache::default();
    let mut attempt = 0u64;
    while index.files.len() < spec.sequences {
        let episode_seed = wayguard_sim::derive_seed(spec.seed, 2, attempt);
        attempt += 1;
        let mut obs = env.reset(episode_seed)?;
        let renderer = renderers.get(env.town());
        let appearance = Appearance::draw(episode_seed);
        let cam = wayguard_sim::scenario::CameraConfig {
            width: spec.width,
            height: spec.height,
            ..env.config().camera.clone()
        };
        let mut policy = HeuristicPolicy::new(env.world().expect("reset").ego_params);
        let (mut masks, mut ego, mut semantic, mut instances) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut complete = true;
        for t in 0..t_total {
            let world = env.world().expect("reset");
            let frame = renderer.render(world, &cam, &appearance);
            masks.extend(pack_masks(&frame));
            ego.extend([
                world.ego.pos.x as f32,
                world.ego.pos.y as f32,
                world.ego.heading as f32,
                world.ego_vel.norm() as f32,
            ]);
            if spec.semantic {
                semantic.extend_from_slice(&frame.labels);
            }
            if spec.instances {
                instances.extend(frame.labels.iter().zip(&frame.instances).map(
                    |(&label, &value)| {
                        if channel_of(label).is_some() {
                            value
                        } else {
                            0
                        }
                    },
                ));
            }
            if t + 1 < t_total {
                let stands = match spec.future_ego {
                    FutureEgo::Moving => false,
                    FutureEgo::Standing => t + 1 >= spec.past,
                    FutureEgo::Still => true,
                };
                let action = if stands {
                    wayguard_core::Action::Stop
                } else {
                    policy.act(&obs, env.town())
                };
                let step = env.step(action);
                obs = step.obs;
                if step.terminated || step.truncated {
                    complete = false;
                    break;
                }
            }
        }
        if !complete {
            index.skipped += 1;
            continue;
        }
        let name = format!("seq_{:06}.safetensors", index.files.len());
        write_sequence(
            &root.join(&name),
            spec,
            t_total,
            decision_s,
            &env.config().name,
            episode_seed,
            &masks,
            &ego,
            spec.semantic.then_some(&semantic[..]),
            spec.instances.then_some(&instances[..]),
        )?;
        index.files.push(name);
        on_sequence();
    }
    let text = serde_json::to_string_pretty(&index)?;
    std::fs::write(root.join("index.json"), text)
        .map_err(|e| format!("{}: {e}", root.join("index.json").display()))?;
    Ok(index)
}

#[allow(clippy::too_many_arguments)]
fn write_sequence(
    path: &Path,
    spec: &SeqSpec,
    frames: usize,
    dt_s: f64,
    scenario: &str,
    episode_seed: u64,
    masks: &[u8],
    ego: &[f32],
    semantic: Option<&[u8]>,
    instances: Option<&[u16]>,
) -> Result<(), Error> {
    use safetensors::tensor::{Dtype, TensorView};
    let ego_bytes: Vec<u8> = ego.iter().flat_map(|v| v.to_le_bytes()).collect();
    let instance_bytes: Option<Vec<u8>> =
        instances.map(|v| v.iter().flat_map(|i| i.to_le_bytes()).collect());
    let row = spec.width.div_ceil(8);
    let mut tensors = vec![
        (
            "masks_bits".to_owned(),
            TensorView::new(Dtype::U8, vec![frames, CHANNELS, spec.height, row], masks)?,
        ),
        (
            "ego".to_owned(),
            TensorView::new(Dtype::F32, vec![frames, 4], &ego_bytes)?,
        ),
    ];
    if let Some(s) = semantic {
        tensors.push((
            "semantic".to_owned(),
            TensorView::new(Dtype::U8, vec![frames, spec.height, spec.width], s)?,
        ));
    }
    if let Some(b) = &instance_bytes {
        tensors.push((
            "instances".to_owned(),
            TensorView::new(Dtype::U16, vec![frames, spec.height, spec.width], b)?,
        ));
    }
    let meta: HashMap<String, String> = [
        ("format", FORMAT.to_owned()),
        ("past", spec.past.to_string()),
        ("future", spec.future.to_string()),
        ("dt_s", dt_s.to_string()),
        ("width", spec.width.to_string()),
        ("height", spec.height.to_string()),
        ("scenario", scenario.to_owned()),
        ("episode_seed", episode_seed.to_string()),
        ("future_ego", spec.future_ego.name().to_owned()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    let bytes = safetensors::serialize(tensors, Some(meta))?;
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(())
}

/// Reads a sequence file written by `generate`.
pub fn read_sequence(path: &Path) -> Result<Sequence, Error> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)?;
    let info = meta.metadata().clone().unwrap_or_default();
    if info.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(format!("{}: not a {FORMAT} file", path.display()).into());
    }
    let num = |k: &str| -> Result<usize, Error> {
        Ok(info
            .get(k)
            .ok_or_else(|| format!("{}: metadata lacks {k}", path.display()))?
            .parse()?)
    };
    let (width, height) = (num("width")?, num("height")?);
    let st = safetensors::SafeTensors::deserialize(&bytes)?;
    let bits = st.tensor("masks_bits")?;
    let frames = bits.shape()[0];
    let frame_bytes = CHANNELS * height * width.div_ceil(8);
    let mut masks = Vec::with_capacity(frames * CHANNELS * height * width);
    for t in 0..frames {
        masks.extend(unpack_masks(
            &bits.data()[t * frame_bytes..(t + 1) * frame_bytes],
            width,
            height,
        ));
    }
    let ego = st
        .tensor("ego")?
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let semantic = st.tensor("semantic").ok().map(|s| s.data().to_vec());
    let instances = match st.tensor("instances") {
        Ok(t) if t.dtype() != safetensors::Dtype::U16 || t.shape() != [frames, height, width] => {
            return Err(format!(
                "{}: instances is {:?} {:?}, expected U16 {:?}",
                path.display(),
                t.dtype(),
                t.shape(),
                [frames, height, width]
            )
            .into());
        }
        Ok(t) => Some(
            t.data()
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect(),
        ),
        Err(_) => None,
    };
    Ok(Sequence {
        masks,
        ego,
        semantic,
        instances,
        frames,
        width,
        height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_round_trip_and_match_the_renderer() {
        let root = std::env::temp_dir().join(format!("wayguard-seq-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let spec = SeqSpec {
            scenario: wayguard_sim::Scenario::load("crowded-sidewalk", None).unwrap(),
            sequences: 2,
            past: 4,
            future: 3,
            width: 40,
            height: 20,
            semantic: true,
            instances: true,
            seed: 1,
            future_ego: FutureEgo::Standing,
        };
        let index = generate(&spec, &root, || {}).unwrap();
        assert_eq!(index.files.len(), 2);
        let read: SeqIndex =
            serde_json::from_str(&std::fs::read_to_string(root.join("index.json")).unwrap())
                .unwrap();
        assert_eq!(read, index);
        let s = read_sequence(&root.join(&index.files[0])).unwrap();
        assert_eq!((s.frames, s.width, s.height), (7, 40, 20));
        assert_eq!(s.ego.len(), 7 * 4);
        // Standing from the last observed frame (t = 3) on: the pose no longer changes.
        for t in 4..7 {
            assert_eq!(
                s.ego[t * 4..t * 4 + 3],
                s.ego[3 * 4..3 * 4 + 3],
                "frame {t}"
            );
            assert_eq!(s.ego[t * 4 + 3], 0.0, "frame {t} speed");
        }
        let still = SeqSpec {
            future_ego: FutureEgo::Still,
            sequences: 1,
            ..spec.clone()
        };
        let still_root = root.join("still");
        let still_index = generate(&still, &still_root, || {}).unwrap();
        let st = read_sequence(&still_root.join(&still_index.files[0])).unwrap();
        for t in 1..7 {
            assert_eq!(st.ego[t * 4..t * 4 + 3], st.ego[..3], "still, frame {t}");
        }
        let sem = s.semantic.as_ref().unwrap();
        // The masks are exactly the dynamic classes of the semantic maps.
        for t in 0..7 {
            for y in 0..20 {
                for x in 0..40 {
                    let l = sem[(t * 20 + y) * 40 + x];
                    for c in 0..CHANNELS {
                        let m = s.masks[((t * CHANNELS + c) * 20 + y) * 40 + x];
                        assert_eq!(m == 1, channel_of(l) == Some(c));
                    }
                }
            }
        }
        assert!(s.masks.contains(&1), "a crowded sidewalk shows people");
        // Instance values sit exactly on the masked pixels and keep their id across frames.
        let inst = s.instances.as_ref().unwrap();
        for t in 0..7 {
            for p in 0..20 * 40 {
                let masked = (0..CHANNELS).any(|c| s.masks[(t * CHANNELS + c) * 800 + p] == 1);
                assert_eq!(inst[t * 800 + p] != 0, masked, "frame {t} pixel {p}");
            }
        }
        let ids = |t: usize| -> std::collections::BTreeSet<u16> {
            inst[t * 800..(t + 1) * 800]
                .iter()
                .copied()
                .filter(|&v| v != 0)
                .collect()
        };
        assert!(
            ids(5).intersection(&ids(6)).count() > 0,
            "a person seen in two consecutive frames keeps its instance value"
        );
        let _ = std::fs::remove_dir_all(&root);
    }
}
