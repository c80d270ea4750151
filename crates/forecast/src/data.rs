//! Training and evaluation data: sequences of dynamic-object masks.
//!
//! The primary source is a `wayguard-seq-1` folder written by `wayguard dataset gen-seq`
//! (`wayguard_datagen::sequences`). Every file is checked against its index and the model before
//! the simulator's loader reads it: a truncated or foreign file is an error that names the
//! file and what is wrong, never a panic. The second source is the perception-outputs mode
//! (`perception`), whose sequences are built in memory, bit-packed like the files.
//!
//! A sample is the last `past` observed frames before the file's split point and the first
//! `future` frames after it. Batches are assembled on a worker thread ahead of the training
//! step, in an order that depends only on (seed, step).

use crate::model::{ModelConfig, WarpSource};
use crate::{CONTEXT_CHANNELS, DYNAMIC_CHANNELS, ForecastError, MaskFrame};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use wayguard_datagen::sequences::{FORMAT, SeqIndex, read_sequence, unpack_masks};

/// Which static-context channel a Cityscapes train id belongs to: 0 walkable ground
/// (sidewalk, terrain), 1 static obstacles (building, wall, fence, pole, traffic light and
/// sign, vegetation).
pub fn context_channel_of_train_id(train_id: u8) -> Option<usize> {
    match train_id {
        1 | 9 => Some(0),
        2..=8 => Some(1),
        _ => None,
    }
}

/// Static context [2, H, W] of 0/1 bytes from a map of train ids.
pub fn context_from_train_ids(train_ids: &[u8], width: usize, height: usize) -> Vec<u8> {
    let n = width * height;
    let mut out = vec![0u8; CONTEXT_CHANNELS * n];
    for (i, &t) in train_ids.iter().enumerate().take(n) {
        if let Some(c) = context_channel_of_train_id(t) {
            out[c * n + i] = 1;
        }
    }
    out
}

/// Packs 0/1 bytes `[C, H, W]` into bits `[C, H, ceil(W / 8)]`, the `wayguard-seq-1` layout.
pub fn pack_bits(values: &[u8], channels: usize, width: usize, height: usize) -> Vec<u8> {
    let row = width.div_ceil(8);
    let mut out = vec![0u8; channels * height * row];
    for c in 0..channels {
        for y in 0..height {
            for x in 0..width {
                if values[(c * height + y) * width + x] != 0 {
                    out[(c * height + y) * row + x / 8] |= 1 << (x % 8);
                }
            }
        }
    }
    out
}

/// One sequence in memory: 0/1 bytes, frames in time order.
#[derive(Clone, Debug, PartialEq)]
pub struct SeqData {
    pub width: usize,
    pub height: usize,
    /// Observed frames (the split point).
    pub past: usize,
    pub frames: usize,
    /// [T, DYNAMIC_CHANNELS, H, W].
    pub masks: Vec<u8>,
    /// [T, CONTEXT_CHANNELS, H, W] when the source has semantic maps.
    pub context: Option<Vec<u8>>,
    /// [T, H, W] instance values of masked pixels (0 elsewhere) when the source has them:
    /// what [`SeqData::motion_target`] is made from.
    pub instances: Option<Vec<u16>>,
    /// [T, 4] the person's x, y, heading and speed at each frame (world frame) when the source
    /// has them: what [`SeqData::ego_motion`] is made from.
    pub ego: Option<Vec<f32>>,
}

/// One frame's instance values [H, W] (0: nothing): each instance's pixel count, centroid
/// and whether its box touches the image border.
pub(crate) fn instance_stats(values: &[u16], width: usize) -> BTreeMap<u16, (f64, f64, f64, bool)> {
    let height = values.len() / width;
    let mut stats: BTreeMap<u16, (f64, f64, f64, bool)> = BTreeMap::new();
    for (i, &v) in values.iter().enumerate() {
        if v == 0 {
            continue;
        }
        let (x, y) = (i % width, i / width);
        let e = stats.entry(v).or_insert((0.0, 0.0, 0.0, false));
        e.0 += 1.0;
        e.1 += x as f64;
        e.2 += y as f64;
        e.3 |= x == 0 || y == 0 || x + 1 == width || y + 1 == height;
    }
    for e in stats.values_mut() {
        e.1 /= e.0;
        e.2 /= e.0;
    }
    stats
}

/// Smallest ratio of an instance's pixel counts in two consecutive frames for its centroid
/// shift to count as its motion: below it, occlusion or leaving the view moved the centroid.
const MIN_AREA_RATIO: f64 = 0.5;

impl SeqData {
    fn frame_len(&self) -> usize {
        DYNAMIC_CHANNELS * self.width * self.height
    }

    /// Frame `t` as forecaster input (with context when `context` is asked for).
    pub fn frame(&self, t: usize, context: bool) -> Result<MaskFrame, ForecastError> {
        let n = self.frame_len();
        let f = MaskFrame::from_bits(self.width, self.height, &self.masks[t * n..(t + 1) * n])?;
        if !context {
            return Ok(f);
        }
        let c = self.context.as_ref().ok_or_else(|| {
            ForecastError::Input(
                "the model reads static context but the sequence has no semantic maps \
                 (generate with `dataset gen-seq --semantic`)"
                    .into(),
            )
        })?;
        let m = CONTEXT_CHANNELS * self.width * self.height;
        f.with_context(
            c[t * m..(t + 1) * m]
                .iter()
                .map(|&b| f32::from(b))
                .collect(),
        )
    }

    /// The model's history: the `past` frames before the split point, each with the person's
    /// motion since the frame before where the source has poses.
    pub fn history(&self, past: usize, context: bool) -> Result<Vec<MaskFrame>, ForecastError> {
        (self.past - past..self.past)
            .map(|t| {
                let f = self.frame(t, context)?;
                match self.ego_motion(t) {
                    Some(m) => f.with_ego(m),
                    None => Ok(f),
                }
            })
            .collect()
    }

    /// The person's motion from frame `t - 1` to frame `t` ([`crate::ego_motion_features`]:
    /// forward, left, turn in frame `t - 1`'s ego frame); zero at frame 0; `None` without
    /// poses.
    pub fn ego_motion(&self, t: usize) -> Option<[f32; crate::EGO_CHANNELS]> {
        let e = self.ego.as_ref()?;
        if t == 0 {
            return Some([0.0; crate::EGO_CHANNELS]);
        }
        let pose = |t: usize| {
            let p = &e[4 * t..4 * t + 3];
            (p[0] as f64, p[1] as f64, p[2] as f64)
        };
        let ((x0, y0, h0), (x1, y1, h1)) = (pose(t - 1), pose(t));
        let (dx, dy) = (x1 - x0, y1 - y0);
        let (c, s) = (h0.cos(), h0.sin());
        let turn = (h1 - h0 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        Some(crate::ego_motion_features(
            c * dx + s * dy,
            -s * dx + c * dy,
            turn,
        ))
    }

    /// The truth of future step `k` (0-based): dynamic masks [C, H, W] as 0/1 bytes.
    pub fn future(&self, k: usize) -> &[u8] {
        let n = self.frame_len();
        let t = self.past + k;
        &self.masks[t * n..(t + 1) * n]
    }

    /// The motion target of future step `k` (0-based), from the instance values: for every
    /// pixel of the truth frame on a thing also seen in the frame before, the backward flow
    /// (dx, dy) [2, H, W] that fetches it from there, the thing's centroid shift; and a weight
    /// [H, W], 1 / the thing's pixel count, so every thing counts alike, 0 where no target
    /// is defined (nothing there, a thing new to the view, touching the border or changing
    /// its pixel count by more than 1 / MIN_AREA_RATIO, where the centroid shift is not its
    /// motion). `None` without instance values.
    ///
    /// Why: the mask losses reach the flow only through the warp's local derivative, a weak
    /// and noisy signal on small masks; the simulator knows every thing's motion, and most
    /// things (parked cars, people waiting) do not move once the person stands, which the
    /// masks alone teach slowly (supervised flow as in flow-based video prediction, e.g.
    /// Liu et al. 2017's deep voxel flow uses it where it is known).
    ///
    /// `from` is the frame the flow fetches from: the step's previous frame, or the last
    /// observed one (the displacement since then; `model.warp_from`).
    pub fn motion_target(&self, k: usize, from: WarpSource) -> Option<(Vec<f32>, Vec<f32>)> {
        let inst = self.instances.as_ref()?;
        let n = self.width * self.height;
        let b = self.past + k;
        let a = match from {
            WarpSource::Previous => b - 1,
            WarpSource::LastObserved => self.past - 1,
        };
        let before = instance_stats(&inst[a * n..(a + 1) * n], self.width);
        let now_values = &inst[b * n..(b + 1) * n];
        let now = instance_stats(now_values, self.width);
        let mut flow = vec![0.0f32; 2 * n];
        let mut weight = vec![0.0f32; n];
        for (i, &v) in now_values.iter().enumerate() {
            if v == 0 {
                continue;
            }
            let (Some(&(area_a, xa, ya, edge_a)), Some(&(area_b, xb, yb, edge_b))) =
                (before.get(&v), now.get(&v))
            else {
                continue;
            };
            if edge_a || edge_b || area_a.min(area_b) < MIN_AREA_RATIO * area_a.max(area_b) {
                continue;
            }
            flow[i] = (xa - xb) as f32;
            flow[n + i] = (ya - yb) as f32;
            weight[i] = (1.0 / area_b) as f32;
        }
        Some((flow, weight))
    }

    /// Mirrors every frame left-right.
    pub fn flip(&mut self) {
        let (w, h) = (self.width, self.height);
        fn flip_rows<T>(v: &mut [T], w: usize) {
            for row in v.chunks_exact_mut(w) {
                row.reverse();
            }
        }
        flip_rows(&mut self.masks, w);
        if let Some(c) = &mut self.context {
            flip_rows(c, w);
        }
        if let Some(i) = &mut self.instances {
            flip_rows(i, w);
        }
        // The mirror image of the world: leftward motion and turns change sign.
        if let Some(e) = &mut self.ego {
            for pose in e.chunks_exact_mut(4) {
                pose[1] = -pose[1];
                pose[2] = -pose[2];
            }
        }
        debug_assert_eq!(self.masks.len() % (w * h), 0);
    }

    /// Bit-packed copy (for holding thousands of sequences in memory).
    pub fn pack(&self) -> PackedSeq {
        let per = |v: &[u8], ch: usize| -> Vec<u8> {
            v.chunks_exact(ch * self.width * self.height)
                .flat_map(|f| pack_bits(f, ch, self.width, self.height))
                .collect()
        };
        PackedSeq {
            width: self.width,
            height: self.height,
            past: self.past,
            frames: self.frames,
            masks: per(&self.masks, DYNAMIC_CHANNELS),
            context: self.context.as_ref().map(|c| per(c, CONTEXT_CHANNELS)),
            instances: self.instances.clone(),
            ego: self.ego.clone(),
        }
    }
}

/// A [`SeqData`] with every frame bit-packed.
#[derive(Clone, Debug, PartialEq)]
pub struct PackedSeq {
    pub width: usize,
    pub height: usize,
    pub past: usize,
    pub frames: usize,
    masks: Vec<u8>,
    context: Option<Vec<u8>>,
    instances: Option<Vec<u16>>,
    ego: Option<Vec<f32>>,
}

impl PackedSeq {
    pub fn unpack(&self) -> SeqData {
        let row = self.width.div_ceil(8);
        let per = |v: &[u8], ch: usize| -> Vec<u8> {
            // Both channel groups have two channels, the count `unpack_masks` assumes.
            debug_assert_eq!(ch, wayguard_datagen::sequences::CHANNELS);
            v.chunks_exact(ch * self.height * row)
                .flat_map(|f| unpack_masks(f, self.width, self.height))
                .collect()
        };
        SeqData {
            width: self.width,
            height: self.height,
            past: self.past,
            frames: self.frames,
            masks: per(&self.masks, DYNAMIC_CHANNELS),
            context: self.context.as_ref().map(|c| per(c, CONTEXT_CHANNELS)),
            instances: self.instances.clone(),
            ego: self.ego.clone(),
        }
    }
}

/// A `wayguard-seq-1` folder: its index, checked against what the model needs.
#[derive(Clone, Debug)]
pub struct SeqSet {
    pub root: PathBuf,
    pub index: SeqIndex,
}

fn data_err(path: &Path, message: impl Into<String>) -> ForecastError {
    ForecastError::Data {
        path: path.display().to_string(),
        message: message.into(),
    }
}

impl SeqSet {
    /// Opens a folder's `index.json`.
    pub fn open(root: &Path) -> Result<Self, ForecastError> {
        let path = root.join("index.json");
        let text = std::fs::read_to_string(&path).map_err(|e| {
            data_err(
                &path,
                format!("{e} (is this a `wayguard dataset gen-seq` folder?)"),
            )
        })?;
        let index: SeqIndex =
            serde_json::from_str(&text).map_err(|e| data_err(&path, e.to_string()))?;
        if index.format != FORMAT {
            return Err(data_err(
                &path,
                format!("format `{}`, expected `{FORMAT}`", index.format),
            ));
        }
        if index.files.is_empty() {
            return Err(data_err(&path, "the index lists no sequences"));
        }
        Ok(Self {
            root: root.to_path_buf(),
            index,
        })
    }

    pub fn len(&self) -> usize {
        self.index.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.files.is_empty()
    }

    /// Checks that the folder can feed a model of this config: size, time step, frame counts,
    /// and semantic maps when the model reads static context (checked on the first file).
    pub fn check_against(&self, m: &ModelConfig) -> Result<(), ForecastError> {
        let path = self.root.join("index.json");
        let i = &self.index;
        if (i.width, i.height) != (m.width, m.height) {
            return Err(data_err(
                &path,
                format!(
                    "sequences are {}x{} but the model takes {}x{}",
                    i.width, i.height, m.width, m.height
                ),
            ));
        }
        if (i.dt_s - m.step_s).abs() > 1e-9 {
            return Err(data_err(
                &path,
                format!(
                    "sequences step {} s but the model's step_s is {} s",
                    i.dt_s, m.step_s
                ),
            ));
        }
        if i.past < m.past || i.future < m.future {
            return Err(data_err(
                &path,
                format!(
                    "sequences hold {} past + {} future frames; the model needs {} + {}",
                    i.past, i.future, m.past, m.future
                ),
            ));
        }
        if m.static_context && self.load(0)?.context.is_none() {
            return Err(data_err(
                &self.root.join(&i.files[0]),
                "no semantic maps for the model's static context (generate with \
                 `dataset gen-seq --semantic`)",
            ));
        }
        Ok(())
    }

    /// Reads sequence `i`, checking the file's header before the simulator's loader runs.
    pub fn load(&self, i: usize) -> Result<SeqData, ForecastError> {
        let name = self
            .index
            .files
            .get(i)
            .ok_or_else(|| data_err(&self.root, format!("no sequence {i}")))?;
        load_file(&self.root.join(name), &self.index)
    }
}

/// Reads one sequence file and checks it against its index.
pub fn load_file(path: &Path, index: &SeqIndex) -> Result<SeqData, ForecastError> {
    use safetensors::{Dtype, SafeTensors};
    let bytes = std::fs::read(path).map_err(|e| data_err(path, e.to_string()))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| data_err(path, format!("not a readable safetensors file: {e}")))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| data_err(path, format!("unreadable header: {e}")))?;
    let info = meta.metadata().clone().unwrap_or_default();
    if info.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(data_err(path, format!("not a {FORMAT} file")));
    }
    let (w, h) = (index.width, index.height);
    for (key, want) in [("width", w), ("height", h)] {
        let got = info.get(key).and_then(|v| v.parse::<usize>().ok());
        if got != Some(want) {
            return Err(data_err(
                path,
                format!("metadata {key} is {got:?}, the index says {want}"),
            ));
        }
    }
    let frames = index.past + index.future;
    let bits = st
        .tensor("masks_bits")
        .map_err(|e| data_err(path, format!("masks_bits: {e}")))?;
    let want = [frames, DYNAMIC_CHANNELS, h, w.div_ceil(8)];
    if bits.dtype() != Dtype::U8 || bits.shape() != want {
        return Err(data_err(
            path,
            format!(
                "masks_bits is {:?} {:?}, expected U8 {want:?}",
                bits.dtype(),
                bits.shape()
            ),
        ));
    }
    if let Ok(s) = st.tensor("semantic")
        && (s.dtype() != Dtype::U8 || s.shape() != [frames, h, w])
    {
        return Err(data_err(
            path,
            format!(
                "semantic is {:?} {:?}, expected U8 {:?}",
                s.dtype(),
                s.shape(),
                [frames, h, w]
            ),
        ));
    }
    let seq = read_sequence(path).map_err(|e| data_err(path, e.to_string()))?;
    let context = seq.semantic.as_ref().map(|sem| {
        sem.chunks_exact(w * h)
            .flat_map(|f| {
                let train: Vec<u8> = f
                    .iter()
                    .map(|&l| wayguard_core::labels::train_id(l))
                    .collect();
                context_from_train_ids(&train, w, h)
            })
            .collect()
    });
    Ok(SeqData {
        width: w,
        height: h,
        past: index.past,
        frames,
        masks: seq.masks,
        context,
        instances: seq.instances,
        ego: (seq.ego.len() == 4 * frames).then_some(seq.ego),
    })
}

/// Where samples come from.
#[derive(Clone, Debug)]
pub enum Source {
    /// A `wayguard-seq-1` folder, read file by file.
    Files(SeqSet),
    /// Sequences built in memory (perception-outputs mode).
    Memory(Arc<Vec<PackedSeq>>),
}

impl Source {
    pub fn len(&self) -> usize {
        match self {
            Source::Files(s) => s.len(),
            Source::Memory(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn get(&self, i: usize) -> Result<SeqData, ForecastError> {
        match self {
            Source::Files(s) => s.load(i),
            Source::Memory(v) => v
                .get(i)
                .map(PackedSeq::unpack)
                .ok_or_else(|| ForecastError::Input(format!("no sequence {i}"))),
        }
    }
}

/// One training batch as flat arrays.
#[derive(Clone, Debug)]
pub struct Batch {
    pub size: usize,
    /// [B, past, Cin, H, W].
    pub history: Vec<f32>,
    /// [B, future, C, H, W].
    pub future: Vec<f32>,
    /// Motion targets when every sample has instance values: flow [B, future, 2, H, W] and
    /// weight [B, future, 1, H, W] (see [`SeqData::motion_target`]).
    pub motion: Option<(Vec<f32>, Vec<f32>)>,
    /// The person's turn into each observed frame [B, past] (radians; [`MaskFrame::turn_rad`]),
    /// what `model.turn_compensation` carries the recurrent state through.
    pub turns: Vec<f64>,
}

/// Assembles a batch from sequence indices; `flip[i]` mirrors sample i.
pub fn make_batch(
    source: &Source,
    indices: &[usize],
    flip: &[bool],
    m: &ModelConfig,
) -> Result<Batch, ForecastError> {
    let cin = m.in_channels();
    let n = m.width * m.height;
    let mut history = Vec::with_capacity(indices.len() * m.past * cin * n);
    let mut future = Vec::with_capacity(indices.len() * m.future * DYNAMIC_CHANNELS * n);
    let mut motion = Some((Vec::new(), Vec::new()));
    let mut turns = Vec::with_capacity(indices.len() * m.past);
    for (&i, &f) in indices.iter().zip(flip) {
        let mut s = source.get(i)?;
        if (s.width, s.height) != (m.width, m.height) || s.past < m.past {
            return Err(ForecastError::Input(format!(
                "sequence {i} is {}x{} with {} observed frames; the model needs {}x{} with {}",
                s.width, s.height, s.past, m.width, m.height, m.past
            )));
        }
        if f {
            s.flip();
        }
        if (m.ego_motion || m.turn_compensation) && s.ego.is_none() {
            return Err(ForecastError::Input(format!(
                "sequence {i} has no ego poses; the model reads the person's motion \
                 (model.ego_motion or model.turn_compensation)"
            )));
        }
        for frame in s.history(m.past, m.static_context)? {
            history.extend(frame.input_planes(m.static_context, m.ego_motion));
            turns.push(frame.turn_rad());
        }
        for k in 0..m.future {
            future.extend(s.future(k).iter().map(|&b| f32::from(b)));
            motion = motion.and_then(|(mut flows, mut weights)| {
                let (flow, weight) = s.motion_target(k, m.warp_from)?;
                flows.extend(flow);
                weights.extend(weight);
                Some((flows, weights))
            });
        }
    }
    Ok(Batch {
        size: indices.len(),
        history,
        future,
        motion,
        turns,
    })
}

/// What one step's batch is made of.
#[derive(Clone, Debug)]
pub struct BatchPlan {
    pub step: u64,
    pub indices: Vec<usize>,
    pub flip: Vec<bool>,
}

/// Batches planned for steps `from..to`: indices from `step_indices`, flips from a ChaCha
/// stream seeded by (seed, step).
pub fn plan(seed: u64, from: u64, to: u64, batch: usize, n: usize, flip: bool) -> Vec<BatchPlan> {
    (from..to)
        .map(|step| {
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed ^ step.wrapping_mul(0xD1B5_4A32_D192_ED03));
            BatchPlan {
                step,
                indices: wayguard_vision::train::step_indices(seed, step, batch, n),
                flip: (0..batch).map(|_| flip && rng.random::<bool>()).collect(),
            }
        })
        .collect()
}

/// Builds batches on a worker thread, `depth` ahead of the consumer.
pub struct Prefetcher {
    rx: Option<Receiver<(u64, Result<Batch, ForecastError>)>>,
    handle: Option<JoinHandle<()>>,
}

impl Prefetcher {
    pub fn start(source: Source, plans: Vec<BatchPlan>, model: ModelConfig, depth: usize) -> Self {
        let (tx, rx): (SyncSender<_>, _) = sync_channel(depth.max(1));
        let handle = std::thread::spawn(move || {
            for p in plans {
                let b = make_batch(&source, &p.indices, &p.flip, &model);
                if tx.send((p.step, b)).is_err() {
                    return;
                }
            }
        });
        Self {
            rx: Some(rx),
            handle: Some(handle),
        }
    }

    pub fn next_batch(&mut self) -> Option<(u64, Result<Batch, ForecastError>)> {
        self.rx.as_ref()?.recv().ok()
    }
}

impl Drop for Prefetcher {
    fn drop(&mut self) {
        // Dropping the receiver makes the worker's next send fail, so it ends.
        self.rx.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
pub(crate) mod testkit {
    use super::*;

    /// A synthetic `wayguard-seq-1` folder written with the simulator's own format: squares
    /// of side `side` moving at constant velocity (per sequence), class 0 or 1.
    pub fn moving_squares(
        root: &Path,
        sequences: usize,
        past: usize,
        future: usize,
        w: usize,
        h: usize,
        seed: u64,
    ) {
        use safetensors::tensor::{Dtype, TensorView};
        use std::collections::HashMap;
        std::fs::create_dir_all(root).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let frames = past + future;
        let mut files = Vec::new();
        for s in 0..sequences {
            let side = 3 + rng.random_range(0..3usize);
            let vx = rng.random_range(-1i32..=1);
            let vy = rng.random_range(-1i32..=1);
            let class = rng.random_range(0..DYNAMIC_CHANNELS);
            let x0 = rng.random_range(6..w as i32 - 6 - side as i32);
            let y0 = rng.random_range(4..h as i32 - 4 - side as i32);
            let mut bits = Vec::new();
            for t in 0..frames as i32 {
                let mut m = vec![0u8; DYNAMIC_CHANNELS * w * h];
                let (x, y) = (
                    x0 + vx * (t - past as i32 + 1),
                    y0 + vy * (t - past as i32 + 1),
                );
                for yy in y..y + side as i32 {
                    for xx in x..x + side as i32 {
                        if (0..w as i32).contains(&xx) && (0..h as i32).contains(&yy) {
                            m[(class * h + yy as usize) * w + xx as usize] = 1;
                        }
                    }
                }
                bits.extend(pack_bits(&m, DYNAMIC_CHANNELS, w, h));
            }
            let ego = vec![0u8; frames * 4 * 4];
            let tensors = vec![
                (
                    "masks_bits".to_owned(),
                    TensorView::new(
                        Dtype::U8,
                        vec![frames, DYNAMIC_CHANNELS, h, w.div_ceil(8)],
                        &bits,
                    )
                    .unwrap(),
                ),
                (
                    "ego".to_owned(),
                    TensorView::new(Dtype::F32, vec![frames, 4], &ego).unwrap(),
                ),
            ];
            let meta: HashMap<String, String> = [
                ("format", FORMAT.to_owned()),
                ("past", past.to_string()),
                ("future", future.to_string()),
                ("dt_s", "0.25".to_owned()),
                ("width", w.to_string()),
                ("height", h.to_string()),
                ("scenario", "moving-squares".to_owned()),
                ("episode_seed", s.to_string()),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v))
            .collect();
            let name = format!("seq_{s:06}.safetensors");
            std::fs::write(
                root.join(&name),
                safetensors::serialize(tensors, Some(meta)).unwrap(),
            )
            .unwrap();
            files.push(name);
        }
        let index = SeqIndex {
            format: FORMAT.into(),
            past,
            future,
            width: w,
            height: h,
            dt_s: 0.25,
            files,
            skipped: 0,
        };
        std::fs::write(
            root.join("index.json"),
            serde_json::to_string(&index).unwrap(),
        )
        .unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("wayguard-fc-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// A sequence of `past` observed frames whose only content is `instances` (the frames of
    /// w x h instance values, observed then future), with empty masks.
    fn instances_only(w: usize, h: usize, past: usize, instances: Vec<u16>) -> SeqData {
        let frames = instances.len() / (w * h);
        SeqData {
            width: w,
            height: h,
            past,
            frames,
            masks: vec![0; frames * DYNAMIC_CHANNELS * w * h],
            context: None,
            instances: Some(instances),
            ego: None,
        }
    }

    #[test]
    fn motion_targets_are_each_things_centroid_shift() {
        // 12x8, two frames (past 1, future 1): thing 7 (2x2) moves by (+2, +1), thing 9 (1x1)
        // stays, thing 5 touches the border and gets no target.
        let (w, h) = (12usize, 8usize);
        let mut inst = vec![0u16; 2 * w * h];
        let mut put = |t: usize, x: usize, y: usize, v: u16| inst[(t * h + y) * w + x] = v;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            put(0, 3 + dx, 2 + dy, 7);
            put(1, 5 + dx, 3 + dy, 7);
        }
        put(0, 9, 5, 9);
        put(1, 9, 5, 9);
        put(0, 0, 4, 5);
        put(1, 1, 4, 5);
        let seq = instances_only(w, h, 1, inst);
        let (flow, weight) = seq.motion_target(0, WarpSource::Previous).unwrap();
        let n = w * h;
        let at = |x: usize, y: usize| y * w + x;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let i = at(5 + dx, 3 + dy);
            assert_eq!((flow[i], flow[n + i], weight[i]), (-2.0, -1.0, 0.25));
        }
        assert_eq!(
            (flow[at(9, 5)], flow[n + at(9, 5)], weight[at(9, 5)]),
            (0.0, 0.0, 1.0)
        );
        assert_eq!(weight[at(1, 4)], 0.0, "a thing on the border has no target");
        assert_eq!(weight.iter().filter(|&&v| v > 0.0).count(), 5);
        // Mirrored, the shift's x turns round.
        let mut flipped = seq.clone();
        flipped.flip();
        let (flow, _) = flipped.motion_target(0, WarpSource::Previous).unwrap();
        let i = at(w - 1 - 5, 3);
        assert_eq!((flow[i], flow[n + i]), (2.0, -1.0));
        let without = SeqData {
            instances: None,
            ..seq
        };
        assert!(without.motion_target(0, WarpSource::Previous).is_none());
    }

    #[test]
    fn anchored_motion_targets_are_the_shift_since_the_last_observed_frame() {
        // 12x8, past 1, future 2: a single pixel moves +1 px in x each step. Step by step the
        // target is -1 both times; from the last observed frame it is -1, then -2.
        let (w, h) = (12usize, 8usize);
        let mut inst = vec![0u16; 3 * w * h];
        for t in 0..3 {
            inst[(t * h + 4) * w + 3 + t] = 7;
        }
        let seq = instances_only(w, h, 1, inst);
        let at = |x: usize| 4 * w + x;
        for (k, from, want) in [
            (0, WarpSource::Previous, -1.0),
            (1, WarpSource::Previous, -1.0),
            (0, WarpSource::LastObserved, -1.0),
            (1, WarpSource::LastObserved, -2.0),
        ] {
            let (flow, weight) = seq.motion_target(k, from).unwrap();
            assert_eq!(
                (flow[at(4 + k)], weight[at(4 + k)]),
                (want, 1.0),
                "{from:?} {k}"
            );
        }
    }

    /// The person walks a decision's step north (heading +90 degrees), then turns 20 degrees
    /// left standing: (1, 0, 0) and (0, 0, 1) in the walker's own frame; mirrored, the turn
    /// changes sign and the step does not.
    #[test]
    fn ego_motion_is_the_persons_step_in_their_own_frame() {
        let h = std::f32::consts::FRAC_PI_2;
        let turn = 0.349f32;
        let seq = SeqData {
            width: 4,
            height: 2,
            past: 2,
            frames: 3,
            masks: vec![0; 3 * DYNAMIC_CHANNELS * 8],
            context: None,
            instances: None,
            ego: Some(vec![
                5.0,
                1.0,
                h,
                0.0, //
                5.0,
                1.35,
                h,
                1.4, //
                5.0,
                1.35,
                h + turn,
                0.0,
            ]),
        };
        let close = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4);
        assert_eq!(seq.ego_motion(0), Some([0.0; 3]));
        assert!(
            close(seq.ego_motion(1).unwrap(), [1.0, 0.0, 0.0]),
            "{:?}",
            seq.ego_motion(1)
        );
        assert!(
            close(seq.ego_motion(2).unwrap(), [0.0, 0.0, 1.0]),
            "{:?}",
            seq.ego_motion(2)
        );
        let mut flipped = seq.clone();
        flipped.flip();
        assert!(close(flipped.ego_motion(1).unwrap(), [1.0, 0.0, 0.0]));
        assert!(close(flipped.ego_motion(2).unwrap(), [0.0, 0.0, -1.0]));
        // The history carries it; a sequence without poses has none.
        let frames = seq.history(2, false).unwrap();
        assert!(close(frames[1].ego().unwrap(), [1.0, 0.0, 0.0]));
        // A batch carries the turn into each observed frame, what turn compensation reads.
        let m = ModelConfig {
            width: 4,
            height: 2,
            past: 3,
            future: 0,
            turn_compensation: true,
            ..ModelConfig::tiny()
        };
        let three = SeqData {
            past: 3,
            ..seq.clone()
        };
        let b = make_batch(
            &Source::Memory(Arc::new(vec![three.pack()])),
            &[0],
            &[false],
            &m,
        )
        .unwrap();
        assert_eq!(b.turns.len(), 3);
        assert!(b.turns[..2].iter().all(|t| t.abs() < 1e-6), "{:?}", b.turns);
        assert!((b.turns[2] - f64::from(turn)).abs() < 1e-4, "{:?}", b.turns);
        let without = SeqData { ego: None, ..three };
        assert_eq!(without.ego_motion(1), None);
        let e = make_batch(
            &Source::Memory(Arc::new(vec![without.pack()])),
            &[0],
            &[false],
            &m,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("no ego poses") && e.contains("turn_compensation"),
            "{e}"
        );
    }

    #[test]
    fn packing_round_trips_and_batches_have_the_model_shapes() {
        let root = tmp("data");
        testkit::moving_squares(&root, 3, 4, 3, 32, 16, 1);
        let set = SeqSet::open(&root).unwrap();
        let m = ModelConfig::tiny();
        set.check_against(&m).unwrap();
        let s = set.load(1).unwrap();
        assert_eq!(s.pack().unpack(), s);
        assert!(s.masks.contains(&1));
        let b = make_batch(&Source::Files(set), &[0, 2], &[false, true], &m).unwrap();
        assert_eq!(b.history.len(), 2 * 4 * 2 * 32 * 16);
        assert_eq!(b.future.len(), 2 * 3 * 2 * 32 * 16);
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn corrupt_and_mismatched_files_give_clear_errors() {
        let root = tmp("corrupt");
        testkit::moving_squares(&root, 2, 4, 3, 32, 16, 2);
        let set = SeqSet::open(&root).unwrap();
        // Truncated file.
        let f = root.join(&set.index.files[0]);
        let bytes = std::fs::read(&f).unwrap();
        std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
        let e = set.load(0).unwrap_err().to_string();
        assert!(e.contains("seq_000000") && e.contains("safetensors"), "{e}");
        // Not safetensors at all.
        std::fs::write(&f, b"garbage").unwrap();
        let e = set.load(0).unwrap_err().to_string();
        assert!(e.contains("seq_000000"), "{e}");
        // An index that claims another size than the files.
        let mut wrong = set.clone();
        wrong.index.width = 40;
        let e = wrong.load(1).unwrap_err().to_string();
        assert!(e.contains("metadata width"), "{e}");
        // A model of another size or time step.
        let mut m = ModelConfig::tiny();
        m.width = 64;
        assert!(
            set.check_against(&m)
                .unwrap_err()
                .to_string()
                .contains("16 but the model takes 64")
        );
        let mut m = ModelConfig::tiny();
        m.step_s = 0.1;
        assert!(
            set.check_against(&m)
                .unwrap_err()
                .to_string()
                .contains("step_s")
        );
        let mut m = ModelConfig::tiny();
        m.past = 9;
        assert!(
            set.check_against(&m)
                .unwrap_err()
                .to_string()
                .contains("needs 9 + 3")
        );
        // No index.
        let e = SeqSet::open(&root.join("nope")).unwrap_err().to_string();
        assert!(e.contains("index.json"), "{e}");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn batch_plans_depend_only_on_seed_and_step() {
        let a = plan(3, 5, 9, 4, 10, true);
        let b = plan(3, 0, 9, 4, 10, true);
        assert_eq!(
            a.iter().map(|p| (&p.indices, &p.flip)).collect::<Vec<_>>(),
            b[5..]
                .iter()
                .map(|p| (&p.indices, &p.flip))
                .collect::<Vec<_>>()
        );
    }
}
