//! Cityscapes-layout datasets: frames from the head camera written exactly as Cityscapes
//! stores them, a loader that reads any such folder (ours or the real Cityscapes), and a
//! checker that names every defect it finds.
//!
//! Layout (cityscapesScripts conventions; towns play the role of cities):
//! `leftImg8bit/{split}/{city}/{city}_{seq:06}_{frame:06}_leftImg8bit.png` (RGB, 8 bit) and
//! `gtFine/{split}/{city}/{stem}_gtFine_labelIds.png` (8-bit grey, label ids 0-33),
//! `_gtFine_instanceIds.png` (16-bit grey, `label * 1000 + k` for things, the label id for
//! stuff), `_gtFine_labelTrainIds.png` (8-bit grey, 0-18 and 255), `_gtFine_color.png`
//! (RGB palette), plus wayguard's `_wayguard.json` sidecar (camera, visible instances,
//! traffic-light states, the episode's look).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use wayguard_core::image::{ImageError, read_png, write_gray8, write_gray16, write_rgb};
use wayguard_core::labels::{self, LABELS};
use wayguard_render::RenderedFrame;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    // The OS error is part of the message and not a `source`: a source would print it a
    // second time in an error chain.
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}: {message}")]
    Format { path: String, message: String },
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Output(#[from] wayguard_core::output::OutputError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |cause| DatasetError::Io {
        path: path.display().to_string(),
        cause,
    }
}

/// Where one frame's files live.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct FrameName {
    pub split: String,
    pub city: String,
    pub seq: u32,
    pub frame: u32,
}

impl FrameName {
    pub fn stem(&self) -> String {
        format!("{}_{:06}_{:06}", self.city, self.seq, self.frame)
    }

    pub fn image(&self, root: &Path) -> PathBuf {
        root.join("leftImg8bit")
            .join(&self.split)
            .join(&self.city)
            .join(format!("{}_leftImg8bit.png", self.stem()))
    }

    /// A ground-truth file: `kind` is labelIds, instanceIds, labelTrainIds or color.
    pub fn gt(&self, root: &Path, kind: &str) -> PathBuf {
        root.join("gtFine")
            .join(&self.split)
            .join(&self.city)
            .join(format!("{}_gtFine_{kind}.png", self.stem()))
    }

    pub fn sidecar(&self, root: &Path) -> PathBuf {
        root.join("gtFine")
            .join(&self.split)
            .join(&self.city)
            .join(format!("{}_wayguard.json", self.stem()))
    }

    /// Parses `{city}_{seq}_{frame}_leftImg8bit.png` (Cityscapes numbers need not be 6 wide).
    fn from_image_file(split: &str, file: &str) -> Option<Self> {
        let stem = file.strip_suffix("_leftImg8bit.png")?;
        let mut parts = stem.rsplitn(3, '_');
        let frame = parts.next()?.parse().ok()?;
        let seq = parts.next()?.parse().ok()?;
        let city = parts.next()?.to_owned();
        Some(Self {
            split: split.to_owned(),
            city,
            seq,
            frame,
        })
    }
}

/// One labelled frame as the loader returns it.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub name: FrameName,
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
    pub labels: Vec<u8>,
    pub instances: Vec<u16>,
}

/// Every frame of a Cityscapes-layout folder, in sorted order.
pub fn list_frames(root: &Path) -> Result<Vec<FrameName>, DatasetError> {
    let images = root.join("leftImg8bit");
    let mut out = Vec::new();
    let dirs = |p: &Path| -> Result<Vec<PathBuf>, DatasetError> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(p)
            .map_err(io_err(p))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        v.sort();
        Ok(v)
    };
    if !images.is_dir() {
        return Err(DatasetError::Format {
            path: root.display().to_string(),
            message: "no leftImg8bit folder: not a Cityscapes-layout dataset".into(),
        });
    }
    for split in dirs(&images)? {
        if !split.is_dir() {
            continue;
        }
        let split_name = split
            .file_name()
            .and_then(|s| s.to_str())
            .unwrap_or_default()
            .to_owned();
        for city in dirs(&split)? {
            if !city.is_dir() {
                continue;
            }
            for file in dirs(&city)? {
                let Some(name) = file.file_name().and_then(|s| s.to_str()) else {
                    continue;
                };
                if let Some(f) = FrameName::from_image_file(&split_name, name) {
                    out.push(f);
                }
            }
        }
    }
    Ok(out)
}

/// Loads a frame's image, label ids and instance ids.
pub fn load(root: &Path, name: &FrameName) -> Result<Sample, DatasetError> {
    let img = read_png(&name.image(root))?;
    let lab = read_png(&name.gt(root, "labelIds"))?;
    let inst = read_png(&name.gt(root, "instanceIds"))?;
    let fmt = |p: PathBuf, m: String| DatasetError::Format {
        path: p.display().to_string(),
        message: m,
    };
    if img.channels < 3 || !img.data16.is_empty() {
        return Err(fmt(name.image(root), "expected an 8-bit RGB image".into()));
    }
    if lab.channels != 1 || !lab.data16.is_empty() {
        return Err(fmt(
            name.gt(root, "labelIds"),
            "expected 8-bit greyscale label ids".into(),
        ));
    }
    if inst.channels != 1 {
        return Err(fmt(
            name.gt(root, "instanceIds"),
            "expected greyscale instance ids".into(),
        ));
    }
    for (what, w, h) in [
        ("labelIds", lab.width, lab.height),
        ("instanceIds", inst.width, inst.height),
    ] {
        if (w, h) != (img.width, img.height) {
            return Err(fmt(
                name.gt(root, what),
                format!(
                    "size {w}x{h} differs from the image's {}x{}",
                    img.width, img.height
                ),
            ));
        }
    }
    let rgb = if img.channels == 3 {
        img.data8
    } else {
        img.data8
            .chunks_exact(img.channels)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect()
    };
    let instances = if inst.data16.is_empty() {
        inst.data8.iter().map(|&v| v as u16).collect()
    } else {
        inst.data16
    };
    Ok(Sample {
        name: name.clone(),
        width: img.width,
        height: img.height,
        rgb,
        labels: lab.data8,
        instances,
    })
}

/// The per-frame sidecar.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    pub format: String,
    pub scenario: String,
    pub episode_seed: u64,
    pub time_s: f64,
    pub intrinsics: wayguard_core::camera::Intrinsics,
    pub pose: wayguard_core::camera::CameraPose,
    pub visible: Vec<wayguard_render::VisibleInstance>,
    pub traffic_lights: Vec<wayguard_render::VisibleLight>,
    /// The episode's time of day, weather and camera response.
    pub conditions: wayguard_render::shade::Conditions,
    /// The [`Recipe::id`] of the `generate` run that wrote the frame; absent in frames written
    /// before recipes were recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recipe: Option<String>,
}

pub const SIDECAR_FORMAT: &str = "wayguard-frame-1";

/// The file at a generated dataset's root that holds its [`Recipe`].
pub const RECIPE_FILE: &str = "wayguard-dataset.json";
pub const RECIPE_FORMAT: &str = "wayguard-dataset-1";

/// Everything a generated dataset is a function of, written to [`RECIPE_FILE`] before the
/// first frame. [`generate`] writes into a folder only the frames of the recipe it already
/// holds (a folder of mixed seeds or sizes passes every per-frame check and silently skews
/// what is trained on it), each frame's sidecar names its recipe's id, and [`check`] reports
/// a folder whose frames come from more than one recipe.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Recipe {
    pub format: String,
    pub scenario: String,
    /// The scenario's configurations as loaded: its preset with any user file merged over it.
    pub variants: Vec<wayguard_sim::SimConfig>,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    pub every: usize,
    pub per_sequence: usize,
    pub val_every: usize,
    pub seed: u64,
}

impl Recipe {
    /// The recipe as [`RECIPE_FILE`] holds it.
    pub fn text(&self) -> String {
        serde_json::to_string_pretty(self).expect("a recipe serialises") + "\n"
    }

    /// The recipe's id: 16 hex digits of the FNV-1a hash of its [`Recipe::text`].
    pub fn id(&self) -> String {
        recipe_id(self.text().as_bytes())
    }
}

/// The id of a recipe file's bytes. Ids are taken from the text, not from re-serialised
/// values: a float read back from JSON need not print the same.
fn recipe_id(text: &[u8]) -> String {
    let hash = text.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    format!("{hash:016x}")
}

/// Makes `root` the home of `recipe`'s frames before one is rendered: a missing or empty
/// folder gets the recipe file; a folder that holds the same recipe (an interrupted or
/// repeated run) is written again, frame for frame the same; anything else is refused.
fn claim(root: &Path, recipe: &Recipe) -> Result<(), DatasetError> {
    wayguard_core::output::dir(root)?;
    let path = root.join(RECIPE_FILE);
    let wanted = recipe.text();
    let refuse = |message: String| DatasetError::Format {
        path: root.display().to_string(),
        message,
    };
    match std::fs::read_to_string(&path) {
        Ok(held) if held == wanted => Ok(()),
        Ok(held) => Err(refuse(format!(
            "holds a dataset of another recipe ({}; see its {RECIPE_FILE}); write to an empty \
             or new folder, or remove this one first",
            recipe_differences(&held, &wanted)
        ))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if std::fs::read_dir(root)
                .map_err(io_err(root))?
                .next()
                .is_some()
            {
                return Err(refuse(format!(
                    "is not empty and holds no {RECIPE_FILE}, so its files may be of another \
                     recipe; write to an empty or new folder"
                )));
            }
            Ok(wayguard_core::output::write_atomic(
                &path,
                wanted.as_bytes(),
            )?)
        }
        Err(e) => Err(io_err(&path)(e)),
    }
}

/// How a held recipe differs from the one asked for, field by field, in words.
fn recipe_differences(held: &str, wanted: &str) -> String {
    let (Ok(serde_json::Value::Object(held)), Ok(serde_json::Value::Object(wanted))) = (
        serde_json::from_str::<serde_json::Value>(held),
        serde_json::from_str::<serde_json::Value>(wanted),
    ) else {
        return "its recipe file is not a recipe".into();
    };
    let differences: Vec<String> = wanted
        .iter()
        .filter(|(key, value)| held.get(*key) != Some(value))
        .map(|(key, value)| match (key.as_str(), held.get(key)) {
            ("variants", _) => "the scenario's configuration".to_owned(),
            (_, Some(old)) => format!("{key} {old} there, {value} asked"),
            (_, None) => format!("no {key} there"),
        })
        .collect();
    if differences.is_empty() {
        // Equal values in different text: a recipe file of another wayguard version.
        "a recipe file of another wayguard version".into()
    } else {
        differences.join(", ")
    }
}

/// Writes all files of one rendered frame.
pub fn write_frame(
    root: &Path,
    name: &FrameName,
    frame: &RenderedFrame,
    sidecar: &Sidecar,
) -> Result<(), DatasetError> {
    let (w, h) = (frame.width(), frame.height());
    write_rgb(&name.image(root), w, h, &frame.rgb)?;
    write_gray8(&name.gt(root, "labelIds"), w, h, &frame.labels)?;
    write_gray16(&name.gt(root, "instanceIds"), w, h, &frame.instances)?;
    write_gray8(&name.gt(root, "labelTrainIds"), w, h, &frame.train_ids())?;
    let color: Vec<u8> = frame
        .labels
        .iter()
        .flat_map(|&l| labels::label(l).map_or([0, 0, 0], |x| x.color))
        .collect();
    write_rgb(&name.gt(root, "color"), w, h, &color)?;
    let path = name.sidecar(root);
    let text = serde_json::to_string_pretty(sidecar).map_err(|e| DatasetError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(wayguard_core::output::write_atomic(&path, text.as_bytes())?)
}

/// What `check` found.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CheckReport {
    pub frames: usize,
    pub problems: Vec<String>,
    /// Pixels per label id over every frame.
    pub pixels_per_label: Vec<u64>,
}

/// Validates a Cityscapes-layout folder: every image has its label and instance files, sizes
/// agree, ids are valid, instance ids agree with label ids, train ids (when present) follow
/// from label ids, and the frames are of one size and (by their sidecars) of one [`Recipe`].
/// Problems are collected, not fatal.
pub fn check(root: &Path) -> Result<CheckReport, DatasetError> {
    let frames = list_frames(root)?;
    let mut report = CheckReport {
        frames: frames.len(),
        problems: Vec::new(),
        pixels_per_label: vec![0; 256],
    };
    if frames.is_empty() {
        report.problems.push(format!(
            "{}: no *_leftImg8bit.png files under leftImg8bit/<split>/<city>/",
            root.display()
        ));
    }
    // Frames of several sizes or recipes pass every per-frame check: they are counted here.
    let mut sizes: BTreeMap<(usize, usize), usize> = BTreeMap::new();
    let mut recipes: BTreeMap<Option<String>, usize> = BTreeMap::new();
    for name in &frames {
        let sidecar = name.sidecar(root);
        if sidecar.is_file() {
            *recipes.entry(frame_recipe(&sidecar)).or_default() += 1;
        }
        for kind in ["labelIds", "instanceIds"] {
            let p = name.gt(root, kind);
            if !p.is_file() {
                report.problems.push(format!(
                    "{}: missing (the ground truth of {})",
                    p.display(),
                    name.stem()
                ));
            }
        }
        let sample = match load(root, name) {
            Ok(s) => s,
            Err(DatasetError::Io { .. } | DatasetError::Image(ImageError::Io { .. })) => continue,
            Err(e) => {
                report.problems.push(e.to_string());
                continue;
            }
        };
        *sizes.entry((sample.width, sample.height)).or_default() += 1;
        let lab_path = name.gt(root, "labelIds").display().to_string();
        let mut bad_label = None;
        let mut mismatch = None;
        for (k, (&l, &v)) in sample.labels.iter().zip(&sample.instances).enumerate() {
            report.pixels_per_label[l as usize] += 1;
            if labels::label(l).is_none() && bad_label.is_none() {
                bad_label = Some((k, l));
            }
            if labels::label_of_instance_value(v as u32) != l as u32 && mismatch.is_none() {
                mismatch = Some((k, l, v));
            }
        }
        if let Some((k, l)) = bad_label {
            report.problems.push(format!(
                "{lab_path}: label id {l} at pixel ({}, {}) is not a Cityscapes id (0-33)",
                k % sample.width,
                k / sample.width
            ));
        }
        if let Some((k, l, v)) = mismatch {
            report.problems.push(format!(
                "{}: instance id {v} at pixel ({}, {}) does not belong to its label id {l}",
                name.gt(root, "instanceIds").display(),
                k % sample.width,
                k / sample.width
            ));
        }
        let train = name.gt(root, "labelTrainIds");
        if train.is_file() {
            match read_png(&train) {
                Ok(t) if (t.width, t.height) != (sample.width, sample.height) => {
                    report.problems.push(format!(
                        "{}: size {}x{} differs from the image's",
                        train.display(),
                        t.width,
                        t.height
                    ));
                }
                Ok(t) => {
                    if let Some(k) = t
                        .data8
                        .iter()
                        .zip(&sample.labels)
                        .position(|(&tr, &l)| tr != labels::train_id(l))
                    {
                        report.problems.push(format!(
                            "{}: train id at pixel ({}, {}) does not follow from its label id",
                            train.display(),
                            k % sample.width,
                            k / sample.width
                        ));
                    }
                }
                Err(e) => report.problems.push(e.to_string()),
            }
        }
    }
    if sizes.len() > 1 {
        let counts: Vec<String> = sizes
            .iter()
            .map(|((w, h), n)| format!("{w}x{h} px ({n} frames)"))
            .collect();
        report.problems.push(format!(
            "{}: mixed sizes: {}",
            root.display(),
            counts.join(", ")
        ));
    }
    if let Some(problem) = mixed_recipes(root, &recipes) {
        report.problems.push(problem);
    }
    report.pixels_per_label.truncate(
        LABELS.len().max(
            report
                .pixels_per_label
                .iter()
                .rposition(|&c| c > 0)
                .map_or(0, |i| i + 1),
        ),
    );
    Ok(report)
}

/// The recipe id a frame's sidecar names, if it names one.
fn frame_recipe(sidecar: &Path) -> Option<String> {
    let text = std::fs::read_to_string(sidecar).ok()?;
    let value: serde_json::Value = serde_json::from_str(&text).ok()?;
    value.get("recipe")?.as_str().map(str::to_owned)
}

/// The problem of a folder whose frames (counted by the recipe id their sidecars name) are
/// not all of one recipe: of the folder's [`RECIPE_FILE`] where it has one, else of any one.
fn mixed_recipes(root: &Path, recipes: &BTreeMap<Option<String>, usize>) -> Option<String> {
    let describe = |(id, n): (&Option<String>, &usize)| match id {
        Some(id) => format!("{n} of recipe {id}"),
        None => format!("{n} without a recipe"),
    };
    match std::fs::read(root.join(RECIPE_FILE)) {
        Ok(text) => {
            let own = recipe_id(&text);
            let others: Vec<String> = recipes
                .iter()
                .filter(|(id, _)| id.as_deref() != Some(own.as_str()))
                .map(describe)
                .collect();
            (!others.is_empty()).then(|| {
                format!(
                    "{}: mixed recipes: frames not of the recipe in its {RECIPE_FILE} ({own}): {}",
                    root.display(),
                    others.join(", ")
                )
            })
        }
        Err(_) => (recipes.len() > 1).then(|| {
            let all: Vec<String> = recipes.iter().map(describe).collect();
            format!("{}: mixed recipes: {}", root.display(), all.join(", "))
        }),
    }
}

/// What `generate` writes.
#[derive(Clone, Debug)]
pub struct GenSpec {
    pub scenario: wayguard_sim::Scenario,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// Decisions between two frames of one sequence.
    pub every: usize,
    /// Most frames taken from one episode (sequence).
    pub per_sequence: usize,
    /// Every n-th sequence goes to the `val` split, the rest to `train`.
    pub val_every: usize,
    pub seed: u64,
}

impl GenSpec {
    pub fn recipe(&self) -> Recipe {
        Recipe {
            format: RECIPE_FORMAT.into(),
            scenario: self.scenario.name.clone(),
            variants: self.scenario.variants.clone(),
            frames: self.frames,
            width: self.width,
            height: self.height,
            every: self.every,
            per_sequence: self.per_sequence,
            val_every: self.val_every,
            seed: self.seed,
        }
    }
}

/// Counts of what `generate` wrote.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GenReport {
    pub frames: usize,
    pub sequences: usize,
    pub train: usize,
    pub val: usize,
}

/// Runs episodes of the heuristic planner and writes a frame every `every` decisions.
/// Sequence `s` uses the episode seed `derive_seed(seed, 0, s)`, so the output is a function
/// of the spec alone. A folder that already holds anything but this spec's [`Recipe`] is
/// refused before the first frame. `on_frame` is called after each frame is written.
pub fn generate(
    spec: &GenSpec,
    root: &Path,
    on_frame: impl Fn() + Sync,
) -> Result<GenReport, Box<dyn std::error::Error + Send + Sync>> {
    use wayguard_render::shade::Appearance;
    use wayguard_sim::policy::{EgoPolicy, HeuristicPolicy};
    let mut env = wayguard_sim::Env::new(spec.scenario.clone())?;
    let recipe = spec.recipe();
    claim(root, &recipe)?;
    let recipe_id = recipe.id();
    let mut renderers = wayguard_render::RendererCache::default();
    let mut report = GenReport::default();
    let mut seq = 0u32;
    while report.frames < spec.frames {
        let episode_seed = wayguard_sim::derive_seed(spec.seed, 0, seq as u64);
        let mut obs = env.reset(episode_seed)?;
        let renderer = renderers.get(env.town());
        let appearance = Appearance::draw(episode_seed);
        let config = env.config().clone();
        let cam = wayguard_sim::scenario::CameraConfig {
            width: spec.width,
            height: spec.height,
            ..config.camera.clone()
        };
        let mut policy = HeuristicPolicy::new(env.world().expect("reset").ego_params);
        let split = if spec.val_every > 0 && (seq as usize) % spec.val_every == spec.val_every - 1 {
            "val"
        } else {
            "train"
        };
        let city = format!("{:?}s{}", config.town, config.town_seed).to_lowercase();
        // Step the episode and keep a copy of the world at every frame to take, then render
        // and write those frames in parallel: each depends only on its own copy.
        let wanted = spec.per_sequence.min(spec.frames - report.frames);
        let mut shots: Vec<(u32, wayguard_sim::world::World)> = Vec::with_capacity(wanted);
        let mut decision = 0usize;
        loop {
            if decision.is_multiple_of(spec.every) {
                shots.push((decision as u32, env.world().expect("reset").clone()));
                if shots.len() >= wanted {
                    break;
                }
            }
            let step = env.step(policy.act(&obs, env.town()));
            obs = step.obs;
            decision += 1;
            if step.terminated || step.truncated {
                break;
            }
        }
        use rayon::prelude::*;
        shots.par_iter().try_for_each(|(decision, world)| {
            let frame = renderer.render(world, &cam, &appearance);
            let name = FrameName {
                split: split.into(),
                city: city.clone(),
                seq,
                frame: *decision,
            };
            let sidecar = Sidecar {
                format: SIDECAR_FORMAT.into(),
                scenario: config.name.clone(),
                episode_seed,
                time_s: world.time,
                intrinsics: frame.intrinsics,
                pose: frame.pose,
                visible: frame.visible.clone(),
                traffic_lights: frame.lights.clone(),
                conditions: appearance.conditions,
                recipe: Some(recipe_id.clone()),
            };
            write_frame(root, &name, &frame, &sidecar)?;
            on_frame();
            Ok::<(), DatasetError>(())
        })?;
        report.frames += shots.len();
        if split == "val" {
            report.val += shots.len();
        } else {
            report.train += shots.len();
        }
        report.sequences += 1;
        seq += 1;
    }
    Ok(report)
}

/// A contact sheet of up to `max_frames` frames of a dataset: for each frame the image and,
/// beside it, its colour-coded labels with instance outlines (white where the instance id
/// changes between neighbouring thing pixels). Frames are scaled by nearest neighbour to at
/// most `tile_width` pixels wide; `columns` frames a row. Returns (width, height, RGB).
pub fn contact_sheet(
    root: &Path,
    max_frames: usize,
    columns: usize,
    tile_width: usize,
) -> Result<(usize, usize, Vec<u8>), DatasetError> {
    let names: Vec<FrameName> = list_frames(root)?.into_iter().take(max_frames).collect();
    if names.is_empty() {
        return Err(DatasetError::Format {
            path: root.display().to_string(),
            message: "no frames to show".into(),
        });
    }
    let samples = names
        .iter()
        .map(|n| load(root, n))
        .collect::<Result<Vec<_>, _>>()?;
    let scale = |s: &Sample| {
        (
            s.width.min(tile_width),
            (s.height * s.width.min(tile_width)).div_ceil(s.width),
        )
    };
    let (tw, th) = samples
        .iter()
        .map(scale)
        .fold((0, 0), |a, b| (a.0.max(b.0), a.1.max(b.1)));
    const GAP: usize = 4;
    let columns = columns.max(1);
    let rows = samples.len().div_ceil(columns);
    let (w, h) = (columns * (2 * tw + 3 * GAP), rows * (th + GAP) + GAP);
    let mut out = vec![255u8; 3 * w * h];
    for (n, s) in samples.iter().enumerate() {
        let (ox, oy) = (
            (n % columns) * (2 * tw + 3 * GAP) + GAP,
            (n / columns) * (th + GAP) + GAP,
        );
        let (sw, sh) = scale(s);
        for y in 0..sh {
            for x in 0..sw {
                let (sx, sy) = (x * s.width / sw, y * s.height / sh);
                let k = sy * s.width + sx;
                let v = s.instances[k];
                let edge = v >= 1000
                    && [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                        .iter()
                        .any(|&(dx, dy)| {
                            let (nx, ny) = (sx as i64 + dx, sy as i64 + dy);
                            nx >= 0
                                && ny >= 0
                                && (nx as usize) < s.width
                                && (ny as usize) < s.height
                                && s.instances[ny as usize * s.width + nx as usize] != v
                        });
                let label = if edge {
                    [255, 255, 255]
                } else {
                    labels::label(s.labels[k]).map_or([0, 0, 0], |l| l.color)
                };
                let left = 3 * ((oy + y) * w + ox + x);
                out[left..left + 3].copy_from_slice(&s.rgb[3 * k..3 * k + 3]);
                let right = left + 3 * (tw + GAP);
                out[right..right + 3].copy_from_slice(&label);
            }
        }
    }
    Ok((w, h, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(frames: usize) -> GenSpec {
        GenSpec {
            scenario: wayguard_sim::Scenario::load("signalized-crossing", None).unwrap(),
            frames,
            width: 96,
            height: 48,
            every: 6,
            per_sequence: 2,
            val_every: 2,
            seed: 4,
        }
    }

    fn temp(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("wayguard-dataset-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn written_frames_read_back_bit_exactly_and_check_clean() {
        let root = temp("roundtrip");
        let report = generate(&spec(4), &root, || {}).unwrap();
        assert_eq!((report.frames, report.sequences), (4, 2));
        assert_eq!((report.train, report.val), (2, 2));
        let names = list_frames(&root).unwrap();
        assert_eq!(names.len(), 4);
        // Re-render the first frame and compare with what the loader reads.
        let s = spec(4);
        let mut env = wayguard_sim::Env::new(s.scenario.clone()).unwrap();
        env.reset(wayguard_sim::derive_seed(s.seed, 0, 0)).unwrap();
        let renderer = wayguard_render::Renderer::new(std::sync::Arc::clone(env.town()));
        let cam = wayguard_sim::scenario::CameraConfig {
            width: s.width,
            height: s.height,
            ..env.config().camera.clone()
        };
        let frame = renderer.render(
            env.world().unwrap(),
            &cam,
            &wayguard_render::shade::Appearance::draw(wayguard_sim::derive_seed(s.seed, 0, 0)),
        );
        let first = names.iter().find(|n| n.seq == 0 && n.frame == 0).unwrap();
        let sample = load(&root, first).unwrap();
        assert_eq!(sample.rgb, frame.rgb);
        assert_eq!(sample.labels, frame.labels);
        assert_eq!(sample.instances, frame.instances);
        let sidecar: Sidecar =
            serde_json::from_str(&std::fs::read_to_string(first.sidecar(&root)).unwrap()).unwrap();
        assert_eq!(sidecar.visible, frame.visible);
        let checked = check(&root).unwrap();
        assert!(checked.problems.is_empty(), "{:?}", checked.problems);
        assert_eq!(checked.frames, 4);
        assert_eq!(checked.pixels_per_label.iter().sum::<u64>(), 4 * 96 * 48);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn contact_sheet_shows_image_and_labels_side_by_side() {
        let root = temp("sheet");
        generate(&spec(3), &root, || {}).unwrap();
        let (w, h, rgb) = contact_sheet(&root, 3, 2, 64).unwrap();
        // Two frames a row, each 64 px image + 64 px labels + gaps; two rows of 32 px tiles.
        assert_eq!((w, h), (2 * (2 * 64 + 12), 2 * (32 + 4) + 4));
        assert_eq!(rgb.len(), 3 * w * h);
        let first = load(&root, &list_frames(&root).unwrap()[0]).unwrap();
        let c = labels::label(first.labels[0]).unwrap().color;
        let right = 3 * (4 * w + 4 + 64 + 4);
        assert!(rgb[right..right + 3] == c || rgb[right..right + 3] == [255, 255, 255]);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn generation_is_deterministic() {
        let (a, b) = (temp("det-a"), temp("det-b"));
        generate(&spec(2), &a, || {}).unwrap();
        generate(&spec(2), &b, || {}).unwrap();
        for n in list_frames(&a).unwrap() {
            for p in [
                n.image(&a),
                n.gt(&a, "labelIds"),
                n.gt(&a, "instanceIds"),
                n.sidecar(&a),
            ] {
                let q = b.join(p.strip_prefix(&a).unwrap());
                assert_eq!(
                    std::fs::read(&p).unwrap(),
                    std::fs::read(&q).unwrap(),
                    "{}",
                    p.display()
                );
            }
        }
        let _ = (std::fs::remove_dir_all(&a), std::fs::remove_dir_all(&b));
    }

    #[test]
    fn a_folder_of_another_recipe_is_refused_and_the_same_recipe_is_written_again() {
        let root = temp("recipe");
        generate(&spec(2), &root, || {}).unwrap();
        let before = list_frames(&root).unwrap();
        let other = GenSpec {
            seed: 5,
            width: 64,
            height: 32,
            ..spec(2)
        };
        let e = generate(&other, &root, || {}).unwrap_err().to_string();
        assert!(e.contains("another recipe"), "{e}");
        assert!(e.contains("seed 4 there, 5 asked"), "{e}");
        assert!(e.contains("width 96 there, 64 asked"), "{e}");
        assert_eq!(list_frames(&root).unwrap(), before);
        // The same recipe again (an interrupted run repeated) writes the same frames.
        generate(&spec(2), &root, || {}).unwrap();
        assert_eq!(list_frames(&root).unwrap(), before);
        assert!(check(&root).unwrap().problems.is_empty());
        // A folder with files but no recipe may hold anything: refused too.
        let foreign = temp("recipe-foreign");
        std::fs::create_dir_all(&foreign).unwrap();
        std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
        let e = generate(&spec(2), &foreign, || {}).unwrap_err().to_string();
        assert!(e.contains("not empty") && e.contains(RECIPE_FILE), "{e}");
        let _ = (
            std::fs::remove_dir_all(&root),
            std::fs::remove_dir_all(&foreign),
        );
    }

    /// Copies every file under `from` into `to`, over what is there: a mix as an older
    /// wayguard wrote it, which had no recipe check.
    fn copy_over(from: &Path, to: &Path) {
        for entry in std::fs::read_dir(from).unwrap() {
            let entry = entry.unwrap();
            let target = to.join(entry.file_name());
            if entry.path().is_dir() {
                std::fs::create_dir_all(&target).unwrap();
                copy_over(&entry.path(), &target);
            } else if entry.file_name() != RECIPE_FILE {
                std::fs::copy(entry.path(), &target).unwrap();
            }
        }
    }

    #[test]
    fn check_reports_a_folder_of_mixed_sizes_and_recipes() {
        let (root, other) = (temp("mixed"), temp("mixed-other"));
        generate(&spec(2), &root, || {}).unwrap();
        let second = GenSpec {
            seed: 5,
            width: 64,
            height: 32,
            every: 5,
            ..spec(3)
        };
        generate(&second, &other, || {}).unwrap();
        copy_over(&other, &root);
        let all = check(&root).unwrap().problems.join("\n");
        assert!(
            all.contains("mixed sizes") && all.contains("64x32 px"),
            "{all}"
        );
        assert!(all.contains("96x48 px"), "{all}");
        assert!(
            all.contains("mixed recipes") && all.contains(&second.recipe().id()),
            "{all}"
        );
        // Without the folder's recipe file the mix is still seen.
        std::fs::remove_file(root.join(RECIPE_FILE)).unwrap();
        let all = check(&root).unwrap().problems.join("\n");
        assert!(
            all.contains("mixed recipes") && all.contains(&spec(2).recipe().id()),
            "{all}"
        );
        let _ = (
            std::fs::remove_dir_all(&root),
            std::fs::remove_dir_all(&other),
        );
    }

    #[test]
    fn a_failed_png_write_names_the_file_asked_for_and_leaves_no_temporary() {
        let root = temp("write");
        let taken = root.join("sheet.png");
        std::fs::create_dir_all(taken.join("inside")).unwrap();
        let e = write_rgb(&taken, 1, 1, &[0, 0, 0]).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}:", taken.display())), "{e}");
        assert!(!e.contains(".partial"), "{e}");
        assert!(!root.join("sheet.png.partial").exists());
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn check_names_each_planted_defect() {
        let root = temp("defects");
        generate(&spec(4), &root, || {}).unwrap();
        let names = list_frames(&root).unwrap();
        // 1. A missing label file.
        std::fs::remove_file(names[0].gt(&root, "labelIds")).unwrap();
        // 2. A size mismatch.
        write_gray8(&names[1].gt(&root, "labelIds"), 10, 10, &[7; 100]).unwrap();
        // 3. An out-of-range label id, and 4. an instance id of the wrong class.
        let s = load(&root, &names[2]).unwrap();
        let mut bad = s.labels.clone();
        bad[5] = 99;
        write_gray8(&names[2].gt(&root, "labelIds"), s.width, s.height, &bad).unwrap();
        let t = load(&root, &names[3]).unwrap();
        let mut inst = t.instances.clone();
        inst[7] = 26005;
        write_gray16(&names[3].gt(&root, "instanceIds"), t.width, t.height, &inst).unwrap();
        let report = check(&root).unwrap();
        let all = report.problems.join("\n");
        assert!(
            all.contains("missing") && all.contains(&names[0].stem()),
            "{all}"
        );
        assert!(all.contains("size 10x10"), "{all}");
        assert!(all.contains("label id 99"), "{all}");
        assert!(all.contains("instance id 26005"), "{all}");
        let _ = std::fs::remove_dir_all(&root);
    }
}
