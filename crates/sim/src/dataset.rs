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

use crate::labels::{self, LABELS};
use crate::render::Frame;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    // The OS error is part of the message and not a `source`: a source would print it a
    // second time in an error chain.
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}: not a readable PNG: {message}")]
    Png { path: String, message: String },
    #[error("{path}: {message}")]
    Format { path: String, message: String },
    #[error(
        "{path}: a {width}x{height} px image is over the limit of {max} px a side; it is not decoded"
    )]
    TooLarge {
        path: String,
        width: u32,
        height: u32,
        max: u32,
    },
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |cause| DatasetError::Io {
        path: path.display().to_string(),
        cause,
    }
}

/// The largest image side, in pixels, that wayguard decodes or draws. An image file's header
/// is read first and a larger image refused before its pixels are allocated: a compressed
/// file of 1 MB can declare 20000x20000 px and take gigabytes to decode. The largest images
/// wayguard reads (Mapillary Vistas, up to about 5000 px wide) fit with room to spare; at
/// the limit an RGBA image takes 256 MB.
pub const MAX_IMAGE_SIDE: u32 = 8000;

/// Refuses an image whose header declares a side over [`MAX_IMAGE_SIDE`].
pub fn check_image_size(path: &Path, width: u32, height: u32) -> Result<(), DatasetError> {
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(DatasetError::TooLarge {
            path: path.display().to_string(),
            width,
            height,
            max: MAX_IMAGE_SIDE,
        });
    }
    Ok(())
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

/// A decoded PNG: 8-bit samples in `data8` or 16-bit in `data16`.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data8: Vec<u8>,
    pub data16: Vec<u16>,
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), DatasetError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    // Write to a temporary name and rename, so an interrupted run never leaves a torn file.
    // Errors name `path`, the file the caller asked for, and a failed write removes the
    // temporary.
    let tmp = path.with_extension("png.partial");
    let written = (|| {
        let file = std::fs::File::create(&tmp).map_err(io_err(path))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
        enc.set_color(color);
        enc.set_depth(depth);
        enc.set_compression(png::Compression::Fast);
        let png_err = |e: png::EncodingError| DatasetError::Png {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let mut w = enc.write_header().map_err(png_err)?;
        w.write_image_data(data).map_err(png_err)?;
        w.finish().map_err(png_err)?;
        std::fs::rename(&tmp, path).map_err(io_err(path))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

pub fn write_rgb(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<(), DatasetError> {
    write_png(
        path,
        width,
        height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        rgb,
    )
}

pub fn write_gray8(path: &Path, width: usize, height: usize, v: &[u8]) -> Result<(), DatasetError> {
    write_png(
        path,
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        v,
    )
}

pub fn write_gray16(
    path: &Path,
    width: usize,
    height: usize,
    v: &[u16],
) -> Result<(), DatasetError> {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_be_bytes()).collect();
    write_png(
        path,
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &bytes,
    )
}

pub fn read_png(path: &Path) -> Result<Image, DatasetError> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let png_err = |e: png::DecodingError| DatasetError::Png {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec.read_info().map_err(png_err)?;
    let header = reader.info();
    check_image_size(path, header.width, header.height)?;
    let mut buf = vec![
        0;
        reader
            .output_buffer_size()
            .ok_or_else(|| DatasetError::Png {
                path: path.display().to_string(),
                message: "image too large".into()
            })?
    ];
    let info = reader.next_frame(&mut buf).map_err(png_err)?;
    buf.truncate(info.buffer_size());
    let channels = info.color_type.samples();
    let (width, height) = (info.width as usize, info.height as usize);
    Ok(match info.bit_depth {
        png::BitDepth::Sixteen => Image {
            width,
            height,
            channels,
            data8: Vec::new(),
            data16: buf
                .chunks_exact(2)
                .map(|b| u16::from_be_bytes([b[0], b[1]]))
                .collect(),
        },
        _ => Image {
            width,
            height,
            channels,
            data8: buf,
            data16: Vec::new(),
        },
    })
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
    pub intrinsics: crate::render::camera::Intrinsics,
    pub pose: crate::render::camera::CameraPose,
    pub visible: Vec<crate::render::VisibleInstance>,
    pub traffic_lights: Vec<crate::render::VisibleLight>,
    /// The episode's time of day, weather and camera response.
    pub conditions: crate::render::shade::Conditions,
}

pub const SIDECAR_FORMAT: &str = "wayguard-frame-1";

/// Writes all files of one rendered frame.
pub fn write_frame(
    root: &Path,
    name: &FrameName,
    frame: &Frame,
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
    Ok(crate::output::write_atomic(&path, text.as_bytes())?)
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
/// from label ids. Problems are collected, not fatal.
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
    for name in &frames {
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
            Err(DatasetError::Io { .. }) => continue,
            Err(e) => {
                report.problems.push(e.to_string());
                continue;
            }
        };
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

/// What `generate` writes.
#[derive(Clone, Debug)]
pub struct GenSpec {
    pub scenario: crate::Scenario,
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
/// of the spec alone. `on_frame` is called after each frame is written.
pub fn generate(
    spec: &GenSpec,
    root: &Path,
    on_frame: impl Fn() + Sync,
) -> Result<GenReport, Box<dyn std::error::Error + Send + Sync>> {
    use crate::policy::{EgoPolicy, HeuristicPolicy};
    use crate::render::shade::Appearance;
    let mut env = crate::Env::new(spec.scenario.clone())?;
    let mut renderers = crate::render::RendererCache::default();
    let mut report = GenReport::default();
    let mut seq = 0u32;
    while report.frames < spec.frames {
        let episode_seed = crate::derive_seed(spec.seed, 0, seq as u64);
        let mut obs = env.reset(episode_seed)?;
        let renderer = renderers.get(env.town());
        let appearance = Appearance::draw(episode_seed);
        let config = env.config().clone();
        let cam = crate::scenario::CameraConfig {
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
        let mut shots: Vec<(u32, crate::world::World)> = Vec::with_capacity(wanted);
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
            scenario: crate::Scenario::load("signalized-crossing", None).unwrap(),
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
        let mut env = crate::Env::new(s.scenario.clone()).unwrap();
        env.reset(crate::derive_seed(s.seed, 0, 0)).unwrap();
        let renderer = crate::render::Renderer::new(std::sync::Arc::clone(env.town()));
        let cam = crate::scenario::CameraConfig {
            width: s.width,
            height: s.height,
            ..env.config().camera.clone()
        };
        let frame = renderer.render(
            env.world().unwrap(),
            &cam,
            &crate::render::shade::Appearance::draw(crate::derive_seed(s.seed, 0, 0)),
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
