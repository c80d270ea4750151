//! Mapillary Vistas v2.0, read in its official layout and mapped onto wayguard's 19 Cityscapes
//! train ids, so that training sees Vistas frames exactly as it sees Cityscapes ones.
//!
//! Layout, as the official release ships it (confirmed against datumaro's Vistas importer,
//! `datumaro/plugins/mapillary_vistas_format/{format,extractor}.py`, and unipercept's
//! `sources/unipercept/data/sets/vistas.py`):
//! - `{root}/config_v2.0.json`: `{"labels": [{"name", "readable", "instances", "evaluate",
//!   "color"}, ...]}`; a label's position in the list is its index in the label PNGs. Only
//!   `name` and `instances` matter here: classes are matched by name, never by index.
//! - `{root}/{training,validation}/images/{key}.jpg`
//! - `{root}/{split}/v2.0/labels/{key}.png`: 8-bit label indices (a palette PNG; the indices
//!   are read, not the colours).
//! - `{root}/{split}/v2.0/instances/{key}.png`: 16-bit grey, `label * 256 + instance`
//!   (datumaro: `label_id, instance_id = uval >> 8, uval & 255`).
//!
//! Frames named in a skip list are left out: `configs/vistas-skip.txt` by default (see that
//! file for why).

use crate::labelled::LabelledImage;
use crate::targets::is_thing;
use serde::Deserialize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use wayguard_core::image::check_image_size;
use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

/// The label list's file name under the dataset root.
pub const CONFIG_FILE: &str = "config_v2.0.json";

/// The persistent skip list, compiled in so that the default does not depend on the working
/// directory; `data.vistas_skip` names another file.
const DEFAULT_SKIP_LIST: &str = include_str!("../../../configs/vistas-skip.txt");

/// Every Mapillary Vistas v2.0 label name and its Cityscapes train id (255: ignored).
///
/// Based on unipercept's `CLASSES_AS_CITYSCAPES` (kurt-stolle/unipercept,
/// `sources/unipercept/data/sets/vistas.py`), a Vistas v1.2 -> Cityscapes table that follows
/// the Cityscapes definitions (curbs and curb cuts are sidewalk, lane markings, manholes and
/// potholes are road, street lights and sign frames are poles, sign backs are ignored). v2.0
/// refines v1.2's classes; each refined class takes the id of the v1.2 class it splits
/// (`human--person` -> `--individual` / `--person-group`, `object--traffic-light` -> its six
/// kinds, `marking--general` -> the `marking--continuous/discrete--*` classes, billboards ->
/// `object--sign--*`, ...). Classes new in v2.0 without a clear v1.2 parent (driveway,
/// traffic island, traffic cone, parking meter, water valve, `marking-only--*`, the new
/// `void--*`) are ignored rather than guessed. The v2.0 names are those of datumaro's
/// `MapillaryVistasLabelMap_V20`.
pub const VISTAS_TO_CITYSCAPES: [(&str, u8); 124] = [
    ("animal--bird", 255),
    ("animal--ground-animal", 255),
    ("construction--barrier--ambiguous", 255),
    ("construction--barrier--concrete-block", 255),
    ("construction--barrier--curb", 1),
    ("construction--barrier--fence", 4),
    ("construction--barrier--guard-rail", 255),
    ("construction--barrier--other-barrier", 255),
    ("construction--barrier--road-median", 255),
    ("construction--barrier--road-side", 255),
    ("construction--barrier--separator", 255),
    ("construction--barrier--temporary", 255),
    ("construction--barrier--wall", 3),
    ("construction--flat--bike-lane", 0),
    ("construction--flat--crosswalk-plain", 0),
    ("construction--flat--curb-cut", 1),
    ("construction--flat--driveway", 255),
    ("construction--flat--parking", 255),
    ("construction--flat--parking-aisle", 255),
    ("construction--flat--pedestrian-area", 1),
    ("construction--flat--rail-track", 255),
    ("construction--flat--road", 0),
    ("construction--flat--road-shoulder", 0),
    ("construction--flat--service-lane", 0),
    ("construction--flat--sidewalk", 1),
    ("construction--flat--traffic-island", 255),
    ("construction--structure--bridge", 255),
    ("construction--structure--building", 2),
    ("construction--structure--garage", 2),
    ("construction--structure--tunnel", 255),
    ("human--person--individual", 11),
    ("human--person--person-group", 11),
    ("human--rider--bicyclist", 12),
    ("human--rider--motorcyclist", 12),
    ("human--rider--other-rider", 12),
    ("marking--continuous--dashed", 0),
    ("marking--continuous--solid", 0),
    ("marking--continuous--zigzag", 0),
    ("marking--discrete--ambiguous", 0),
    ("marking--discrete--arrow--left", 0),
    ("marking--discrete--arrow--other", 0),
    ("marking--discrete--arrow--right", 0),
    ("marking--discrete--arrow--split-left-or-straight", 0),
    ("marking--discrete--arrow--split-right-or-straight", 0),
    ("marking--discrete--arrow--straight", 0),
    ("marking--discrete--crosswalk-zebra", 0),
    ("marking--discrete--give-way-row", 0),
    ("marking--discrete--give-way-single", 0),
    ("marking--discrete--hatched--chevron", 0),
    ("marking--discrete--hatched--diagonal", 0),
    ("marking--discrete--other-marking", 0),
    ("marking--discrete--stop-line", 0),
    ("marking--discrete--symbol--bicycle", 0),
    ("marking--discrete--symbol--other", 0),
    ("marking--discrete--text", 0),
    ("marking-only--continuous--dashed", 255),
    ("marking-only--discrete--crosswalk-zebra", 255),
    ("marking-only--discrete--other-marking", 255),
    ("marking-only--discrete--text", 255),
    ("nature--mountain", 9),
    ("nature--sand", 9),
    ("nature--sky", 10),
    ("nature--snow", 255),
    ("nature--terrain", 9),
    ("nature--vegetation", 8),
    ("nature--water", 255),
    ("object--banner", 255),
    ("object--bench", 255),
    ("object--bike-rack", 255),
    ("object--catch-basin", 255),
    ("object--cctv-camera", 255),
    ("object--fire-hydrant", 255),
    ("object--junction-box", 255),
    ("object--mailbox", 255),
    ("object--manhole", 0),
    ("object--parking-meter", 255),
    ("object--phone-booth", 255),
    ("object--pothole", 0),
    ("object--sign--advertisement", 255),
    ("object--sign--ambiguous", 255),
    ("object--sign--back", 255),
    ("object--sign--information", 255),
    ("object--sign--other", 255),
    ("object--sign--store", 255),
    ("object--street-light", 5),
    ("object--support--pole", 5),
    ("object--support--pole-group", 5),
    ("object--support--traffic-sign-frame", 5),
    ("object--support--utility-pole", 5),
    ("object--traffic-cone", 255),
    ("object--traffic-light--cyclists", 6),
    ("object--traffic-light--general-horizontal", 6),
    ("object--traffic-light--general-single", 6),
    ("object--traffic-light--general-upright", 6),
    ("object--traffic-light--other", 6),
    ("object--traffic-light--pedestrians", 6),
    ("object--traffic-sign--ambiguous", 255),
    ("object--traffic-sign--back", 255),
    ("object--traffic-sign--direction-back", 255),
    ("object--traffic-sign--direction-front", 7),
    ("object--traffic-sign--front", 7),
    ("object--traffic-sign--information-parking", 7),
    ("object--traffic-sign--temporary-back", 255),
    ("object--traffic-sign--temporary-front", 7),
    ("object--trash-can", 255),
    ("object--vehicle--bicycle", 18),
    ("object--vehicle--boat", 255),
    ("object--vehicle--bus", 15),
    ("object--vehicle--car", 13),
    ("object--vehicle--caravan", 255),
    ("object--vehicle--motorcycle", 17),
    ("object--vehicle--on-rails", 16),
    ("object--vehicle--other-vehicle", 255),
    ("object--vehicle--trailer", 255),
    ("object--vehicle--truck", 14),
    ("object--vehicle--vehicle-group", 13),
    ("object--vehicle--wheeled-slow", 255),
    ("object--water-valve", 255),
    ("void--car-mount", 255),
    ("void--dynamic", 255),
    ("void--ego-vehicle", 255),
    ("void--ground", 255),
    ("void--static", 255),
    ("void--unlabeled", 255),
];

/// The Cityscapes train id of a Vistas v2.0 label name; `None` for a name the table lacks.
pub fn cityscapes_train_id(name: &str) -> Option<u8> {
    VISTAS_TO_CITYSCAPES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|&(_, id)| id)
}

#[derive(Debug, thiserror::Error)]
pub enum VistasError {
    // The OS error is in the message, not a `source`, which would print it twice in a chain.
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}: {message}")]
    Config { path: String, message: String },
    #[error(
        "{path}: label {index} `{name}` has no Cityscapes mapping (expected a Mapillary Vistas \
         v2.0 label name)"
    )]
    UnknownLabel {
        path: String,
        index: usize,
        name: String,
    },
    #[error("{path}: line {line}: {message}")]
    SkipList {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{path}: not a readable PNG: {message}")]
    Png { path: String, message: String },
    #[error("{path}: not a readable JPEG: {message}")]
    Jpeg { path: String, message: String },
    #[error(transparent)]
    TooLarge(wayguard_core::image::ImageError),
    #[error("{path}: {message}")]
    Format { path: String, message: String },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> VistasError + '_ {
    move |cause| VistasError::Io {
        path: path.display().to_string(),
        cause,
    }
}

fn format_err(path: &Path, message: String) -> VistasError {
    VistasError::Format {
        path: path.display().to_string(),
        message,
    }
}

/// One label of `config_v2.0.json`; its other fields (readable, evaluate, color) are not needed.
#[derive(Deserialize)]
struct ConfigLabel {
    name: String,
    instances: bool,
}

#[derive(Deserialize)]
struct ConfigFile {
    labels: Vec<ConfigLabel>,
}

/// A dataset's label indices resolved to wayguard's classes.
#[derive(Clone, Debug, PartialEq)]
pub struct Classes {
    /// Cityscapes train id per Vistas label index.
    pub train_id: Vec<u8>,
    /// Whether the label is annotated per instance in Vistas.
    pub instances: Vec<bool>,
}

impl Classes {
    /// Reads `{root}/config_v2.0.json` and maps each label by name.
    pub fn load(root: &Path) -> Result<Self, VistasError> {
        let path = root.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let p = path.display().to_string();
        let de = &mut serde_json::Deserializer::from_str(&text);
        let config: ConfigFile =
            serde_path_to_error::deserialize(de).map_err(|e| VistasError::Config {
                path: p.clone(),
                message: format!("field `{}`: {}", e.path(), e.inner()),
            })?;
        if config.labels.is_empty() || config.labels.len() > 256 {
            return Err(VistasError::Config {
                path: p,
                message: format!(
                    "field `labels`: {} labels; 8-bit label PNGs need 1 to 256",
                    config.labels.len()
                ),
            });
        }
        let train_id = config
            .labels
            .iter()
            .enumerate()
            .map(|(index, l)| {
                cityscapes_train_id(&l.name).ok_or_else(|| VistasError::UnknownLabel {
                    path: p.clone(),
                    index,
                    name: l.name.clone(),
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self {
            train_id,
            instances: config.labels.iter().map(|l| l.instances).collect(),
        })
    }
}

/// Frame keys to leave out.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SkipList {
    pub keys: BTreeSet<String>,
}

impl SkipList {
    /// `configs/vistas-skip.txt` as built into wayguard.
    pub fn builtin() -> Self {
        Self::parse("configs/vistas-skip.txt", DEFAULT_SKIP_LIST)
            .expect("the shipped skip list parses (a test checks it)")
    }

    /// The file at `path`, or the built-in list.
    pub fn load(path: Option<&Path>) -> Result<Self, VistasError> {
        match path {
            None => Ok(Self::builtin()),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(io_err(p))?;
                Self::parse(&p.display().to_string(), &text)
            }
        }
    }

    /// One key a line; `#` starts a comment; blank lines are ignored.
    pub fn parse(source: &str, text: &str) -> Result<Self, VistasError> {
        let mut keys = BTreeSet::new();
        for (i, line) in text.lines().enumerate() {
            let key = line.split('#').next().unwrap_or_default().trim();
            if key.is_empty() {
                continue;
            }
            // Keys become file names: anything but Vistas' key alphabet is a typo or a path.
            if !key
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                return Err(VistasError::SkipList {
                    path: source.into(),
                    line: i + 1,
                    message: format!("`{key}` is not a Vistas key (letters, digits, - and _)"),
                });
            }
            keys.insert(key.to_owned());
        }
        Ok(Self { keys })
    }
}

/// Where one Vistas frame's files live.
#[derive(Clone, Debug, PartialEq)]
pub struct VistasFrame {
    /// `{root}/{split}`.
    pub split_dir: PathBuf,
    pub key: String,
    pub classes: Arc<Classes>,
}

impl VistasFrame {
    pub fn image(&self) -> PathBuf {
        self.split_dir
            .join("images")
            .join(format!("{}.jpg", self.key))
    }

    pub fn labels(&self) -> PathBuf {
        self.split_dir
            .join("v2.0/labels")
            .join(format!("{}.png", self.key))
    }

    pub fn instances(&self) -> PathBuf {
        self.split_dir
            .join("v2.0/instances")
            .join(format!("{}.png", self.key))
    }
}

/// Every frame of `split` ("training" or "validation") under `root` not in `skip`, in key
/// order, and how many frames the skip list removed.
pub fn list_frames(
    root: &Path,
    split: &str,
    skip: &SkipList,
) -> Result<(Vec<VistasFrame>, usize), VistasError> {
    let classes = Arc::new(Classes::load(root)?);
    let split_dir = root.join(split);
    let images = split_dir.join("images");
    if !images.is_dir() {
        return Err(format_err(
            &images,
            format!(
                "no such folder: split `{split}` is missing (Vistas splits are `training` and \
                 `validation`)"
            ),
        ));
    }
    let mut keys: Vec<String> = std::fs::read_dir(&images)
        .map_err(io_err(&images))?
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            name.strip_suffix(".jpg").map(str::to_owned)
        })
        .collect();
    keys.sort();
    let before = keys.len();
    keys.retain(|k| !skip.keys.contains(k));
    let skipped = before - keys.len();
    let frames = keys
        .into_iter()
        .map(|key| VistasFrame {
            split_dir: split_dir.clone(),
            key,
            classes: Arc::clone(&classes),
        })
        .collect();
    Ok((frames, skipped))
}

/// Decodes a JPEG to interleaved 8-bit RGB.
pub fn read_jpeg(path: &Path) -> Result<(usize, usize, Vec<u8>), VistasError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    // The decoder's own size limits are lifted so that `check_image_size` judges every image
    // by wayguard's one limit, with its message.
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_max_width(usize::from(u16::MAX))
        .set_max_height(usize::from(u16::MAX));
    let mut dec = JpegDecoder::new_with_options(ZCursor::new(&bytes), options);
    let jpeg_err = |message: String| VistasError::Jpeg {
        path: path.display().to_string(),
        message,
    };
    // The header first: a small file can declare an image too large to decode.
    dec.decode_headers().map_err(|e| jpeg_err(e.to_string()))?;
    let info = dec
        .info()
        .ok_or_else(|| jpeg_err("no image header".into()))?;
    check_image_size(path, u32::from(info.width), u32::from(info.height))
        .map_err(VistasError::TooLarge)?;
    let rgb = dec.decode().map_err(|e| jpeg_err(e.to_string()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    if rgb.len() != w * h * 3 {
        return Err(jpeg_err(format!(
            "decoded {} bytes, expected {w}x{h} RGB",
            rgb.len()
        )));
    }
    Ok((w, h, rgb))
}

/// A PNG's samples exactly as stored (no palette expansion: label PNGs are palette images
/// whose indices are the labels).
struct RawPng {
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
    data: Vec<u8>,
}

fn read_png_raw(path: &Path) -> Result<RawPng, VistasError> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let png_err = |message: String| VistasError::Png {
        path: path.display().to_string(),
        message,
    };
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::IDENTITY);
    let mut reader = dec.read_info().map_err(|e| png_err(e.to_string()))?;
    let header = reader.info();
    check_image_size(path, header.width, header.height).map_err(VistasError::TooLarge)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| png_err("image too large".into()))?;
    let mut data = vec![0; size];
    let info = reader
        .next_frame(&mut data)
        .map_err(|e| png_err(e.to_string()))?;
    data.truncate(info.buffer_size());
    Ok(RawPng {
        width: info.width as usize,
        height: info.height as usize,
        color: info.color_type,
        depth: info.bit_depth,
        data,
    })
}

/// Loads a frame: its image, its labels as Cityscapes train ids, and instance ids in the form
/// the targets want (>= 1000 and unique per instance for things; below 1000 for stuff and for
/// thing pixels without an instance, i.e. Vistas' group classes, which like Cityscapes crowds
/// get no center and no offset).
pub fn load(frame: &VistasFrame) -> Result<LabelledImage, VistasError> {
    let (image_path, labels_path, instances_path) =
        (frame.image(), frame.labels(), frame.instances());
    let (width, height, rgb) = read_jpeg(&image_path)?;
    let labels = read_png_raw(&labels_path)?;
    let instances = read_png_raw(&instances_path)?;
    if labels.depth != png::BitDepth::Eight
        || !matches!(
            labels.color,
            png::ColorType::Grayscale | png::ColorType::Indexed
        )
    {
        return Err(format_err(
            &labels_path,
            format!(
                "expected 8-bit label indices (grey or palette), got {:?} {:?}",
                labels.color, labels.depth
            ),
        ));
    }
    if instances.depth != png::BitDepth::Sixteen || instances.color != png::ColorType::Grayscale {
        return Err(format_err(
            &instances_path,
            format!(
                "expected 16-bit greyscale instance ids, got {:?} {:?}",
                instances.color, instances.depth
            ),
        ));
    }
    for (path, w, h) in [
        (&labels_path, labels.width, labels.height),
        (&instances_path, instances.width, instances.height),
    ] {
        if (w, h) != (width, height) {
            return Err(format_err(
                path,
                format!("size {w}x{h} differs from the image's {width}x{height}"),
            ));
        }
    }
    let classes = &frame.classes;
    let values: Vec<u16> = instances
        .data
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    let mut train_ids = Vec::with_capacity(width * height);
    for (p, (&label, &value)) in labels.data.iter().zip(&values).enumerate() {
        let at = || format!("pixel ({}, {})", p % width, p / width);
        let Some(&id) = classes.train_id.get(label as usize) else {
            return Err(format_err(
                &labels_path,
                format!(
                    "label index {label} at {} is beyond the {} labels of {CONFIG_FILE}",
                    at(),
                    classes.train_id.len()
                ),
            ));
        };
        // The two files must describe the same segments, or instances would straddle classes.
        if value >> 8 != label as u16 {
            return Err(format_err(
                &instances_path,
                format!(
                    "instance value {value} (label {}) at {} disagrees with label {label} in {}",
                    value >> 8,
                    at(),
                    labels_path.display()
                ),
            ));
        }
        train_ids.push(id);
    }
    let is_instance = |p: usize| {
        let label = labels.data[p] as usize;
        classes.instances[label] && is_thing(classes.train_id[label])
    };
    let mut distinct: Vec<u16> = (0..values.len())
        .filter(|&p| is_instance(p))
        .map(|p| values[p])
        .collect();
    distinct.sort_unstable();
    distinct.dedup();
    let instance_ids = (0..values.len())
        .map(|p| {
            if !is_instance(p) {
                // Any id below 1000 means "no instance"; the train id keeps it readable.
                return Ok(train_ids[p] as u16);
            }
            let rank = distinct.binary_search(&values[p]).expect("collected above");
            u16::try_from(1000 + rank).map_err(|_| {
                format_err(
                    &instances_path,
                    format!("{} thing instances do not fit 16-bit ids", distinct.len()),
                )
            })
        })
        .collect::<Result<Vec<u16>, _>>()?;
    Ok(LabelledImage {
        width,
        height,
        rgb,
        train_ids,
        instances: instance_ids,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{Augment, FrameList, Framing, make_batch};
    use crate::targets::IGNORE;
    use wayguard_core::image::{write_gray8, write_gray16, write_rgb};
    use wayguard_datagen::dataset::FrameName;

    /// The fixture's labels, deliberately not in the official order: a car (thing with
    /// instances), the road (stuff), a person group (thing without instances: a crowd) and a
    /// pedestrian traffic light (instances in Vistas, stuff in Cityscapes).
    const LABELS: [(&str, bool); 4] = [
        ("object--vehicle--car", true),
        ("construction--flat--road", false),
        ("human--person--person-group", false),
        ("object--traffic-light--pedestrians", true),
    ];
    const W: usize = 16;
    const H: usize = 12;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("wayguard-vistas-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn write_config(root: &Path, labels: &[(&str, bool)]) {
        let labels: Vec<serde_json::Value> = labels
            .iter()
            .map(|&(name, instances)| {
                serde_json::json!({
                    "name": name, "readable": name, "instances": instances,
                    "evaluate": true, "color": [1, 2, 3],
                })
            })
            .collect();
        let text = serde_json::json!({ "labels": labels, "version": "2.0" }).to_string();
        std::fs::write(root.join(CONFIG_FILE), text).unwrap();
    }

    fn jpeg(w: usize, h: usize) -> Vec<u8> {
        let rgb: Vec<u8> = (0..w * h).flat_map(|p| [(p * 7) as u8, 90, 200]).collect();
        let mut out = Vec::new();
        jpeg_encoder::Encoder::new(&mut out, 90)
            .encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        out
    }

    /// Road everywhere; car instance 0 at rows 0..4, cols 0..4; car instance 1 at rows 0..4,
    /// cols 8..12; a person group at rows 6..8; traffic light instance 0 at rows 9..12,
    /// cols 0..2.
    fn ground_truth() -> (Vec<u8>, Vec<u16>) {
        let mut labels = vec![1u8; W * H];
        let mut inst = vec![256u16; W * H];
        for y in 0..H {
            for x in 0..W {
                let (l, k) = match (y, x) {
                    (0..=3, 0..=3) => (0, 0),
                    (0..=3, 8..=11) => (0, 1),
                    (6..=7, _) => (2, 0),
                    (9..=11, 0..=1) => (3, 0),
                    _ => continue,
                };
                labels[y * W + x] = l;
                inst[y * W + x] = l as u16 * 256 + k;
            }
        }
        (labels, inst)
    }

    fn write_frame(split_dir: &Path, key: &str) {
        let (labels, inst) = ground_truth();
        std::fs::create_dir_all(split_dir.join("images")).unwrap();
        std::fs::write(split_dir.join(format!("images/{key}.jpg")), jpeg(W, H)).unwrap();
        write_gray8(
            &split_dir.join(format!("v2.0/labels/{key}.png")),
            W,
            H,
            &labels,
        )
        .unwrap();
        write_gray16(
            &split_dir.join(format!("v2.0/instances/{key}.png")),
            W,
            H,
            &inst,
        )
        .unwrap();
    }

    /// A Vistas-layout folder with three training frames.
    fn fixture(name: &str) -> PathBuf {
        let root = temp(name);
        write_config(&root, &LABELS);
        for key in ["aaa", "bbb", "ccc"] {
            write_frame(&root.join("training"), key);
        }
        root
    }

    fn only(root: &Path) -> Vec<VistasFrame> {
        list_frames(root, "training", &SkipList::default())
            .unwrap()
            .0
    }

    #[test]
    fn the_table_names_every_v2_label_once() {
        let names: BTreeSet<&str> = VISTAS_TO_CITYSCAPES.iter().map(|&(n, _)| n).collect();
        assert_eq!(names.len(), 124);
        assert!(
            VISTAS_TO_CITYSCAPES
                .iter()
                .all(|&(_, id)| id < 19 || id == IGNORE)
        );
        for (name, id) in [
            ("construction--flat--road", 0),
            ("construction--flat--sidewalk", 1),
            ("human--person--individual", 11),
            ("human--rider--bicyclist", 12),
            ("object--vehicle--car", 13),
            ("object--vehicle--on-rails", 16),
            ("object--traffic-light--pedestrians", 6),
            ("void--unlabeled", IGNORE),
        ] {
            assert_eq!(cityscapes_train_id(name), Some(id), "{name}");
        }
        assert_eq!(cityscapes_train_id("human--person"), None);
    }

    #[test]
    fn labels_map_by_name_and_things_become_instances() {
        let root = fixture("map");
        let frames = only(&root);
        assert_eq!(frames[0].classes.train_id, vec![13, 0, 11, 6]);
        let d = load(&frames[0]).unwrap();
        assert_eq!((d.width, d.height, d.rgb.len()), (W, H, W * H * 3));
        let at = |y: usize, x: usize| (d.train_ids[y * W + x], d.instances[y * W + x]);
        // Two cars: distinct instance ids of at least 1000.
        let (car_a, car_b) = (at(0, 0), at(0, 8));
        assert_eq!((car_a.0, car_b.0), (13, 13));
        assert!(car_a.1 >= 1000 && car_b.1 >= 1000 && car_a.1 != car_b.1);
        assert_eq!(at(3, 3), car_a);
        // Road (stuff), the person group (a crowd) and the traffic light (stuff here) get no
        // instance.
        assert_eq!(at(5, 5).0, 0);
        assert_eq!(at(6, 0).0, 11);
        assert_eq!(at(10, 1).0, 6);
        for (y, x) in [(5, 5), (6, 0), (10, 1)] {
            assert!(at(y, x).1 < 1000, "({y}, {x})");
        }
        // The targets see exactly the two cars.
        let t = crate::targets::build(W, H, &d.train_ids, &d.instances, 1.0, 1);
        assert_eq!(t.thing_mask.iter().sum::<f32>(), 32.0);
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn the_skip_list_removes_its_keys() {
        let builtin = SkipList::builtin();
        assert_eq!(builtin.keys.len(), 5);
        assert!(builtin.keys.contains("2Ix3yvNJY9fwQdZWum3t9g"));
        let root = fixture("skip");
        let file = root.join("skip.txt");
        std::fs::write(&file, "# why\nbbb  # overflows\n\n").unwrap();
        let skip = SkipList::load(Some(&file)).unwrap();
        let (frames, skipped) = list_frames(&root, "training", &skip).unwrap();
        let keys: Vec<&str> = frames.iter().map(|f| f.key.as_str()).collect();
        assert_eq!((keys, skipped), (vec!["aaa", "ccc"], 1));
        std::fs::write(&file, "aaa\n../etc/passwd\n").unwrap();
        let err = SkipList::load(Some(&file)).unwrap_err().to_string();
        assert!(err.contains("skip.txt: line 2"), "{err}");
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn a_vistas_batch_has_the_shapes_of_a_cityscapes_batch() {
        let root = fixture("batch");
        let (vistas, _) = FrameList::vistas(&root, "training", &SkipList::default()).unwrap();
        let cs_root = temp("batch-cs");
        let (labels, _) = ground_truth();
        for frame in 0..3 {
            let name = FrameName {
                split: "train".into(),
                city: "town".into(),
                seq: 0,
                frame,
            };
            write_rgb(&name.image(&cs_root), W, H, &vec![128; W * H * 3]).unwrap();
            write_gray8(&name.gt(&cs_root, "labelIds"), W, H, &labels).unwrap();
            write_gray16(&name.gt(&cs_root, "instanceIds"), W, H, &vec![7; W * H]).unwrap();
        }
        let cityscapes = FrameList::cityscapes(&cs_root, "train").unwrap();
        let augment = Augment {
            flip: true,
            jitter: 0.3,
        };
        let a = make_batch(&vistas, &[0, 1, 2], (8, 6), Framing::Resize, augment, 5).unwrap();
        let b = make_batch(&cityscapes, &[0, 1, 2], (8, 6), Framing::Resize, augment, 5).unwrap();
        let shape = |b: &crate::data::Batch| {
            (
                b.size,
                b.height,
                b.width,
                b.images.len(),
                b.semantic.len(),
                b.center.len(),
                b.offsets.len(),
                b.thing_mask.len(),
            )
        };
        assert_eq!(shape(&a), shape(&b));
        assert_eq!(
            shape(&a),
            (3, 6, 8, 3 * 3 * 48, 3 * 48, 3 * 48, 3 * 2 * 48, 3 * 48)
        );
        assert!(a.skipped.is_empty());
        assert!(a.semantic.contains(&13) && a.thing_mask.contains(&1.0));
        // One list may hold both layouts.
        let mut both = cityscapes.clone();
        both.append(vistas);
        assert_eq!(both.len(), 6);
        assert_eq!(
            make_batch(&both, &[2, 3], (8, 6), Framing::Resize, augment, 5)
                .unwrap()
                .size,
            2
        );
        let _ = (
            std::fs::remove_dir_all(root),
            std::fs::remove_dir_all(cs_root),
        );
    }

    #[test]
    fn each_bad_input_is_an_error_naming_its_file() {
        let root = fixture("bad");
        let frames = only(&root);
        let err = |e: VistasError| e.to_string();

        // An unreadable frame is skipped and counted in a batch, not fatal.
        std::fs::write(frames[0].image(), b"not a jpeg").unwrap();
        let list = FrameList::vistas(&root, "training", &SkipList::default())
            .unwrap()
            .0;
        let batch = make_batch(&list, &[0, 1], (8, 6), Framing::Resize, Augment::NONE, 0).unwrap();
        assert_eq!((batch.size, batch.skipped.clone()), (2, vec!["aaa".into()]));

        // A corrupt JPEG.
        let e = err(load(&frames[0]).unwrap_err());
        assert!(e.contains("aaa.jpg") && e.contains("JPEG"), "{e}");
        // A missing label PNG, and a missing instance PNG.
        std::fs::remove_file(frames[1].labels()).unwrap();
        let e = err(load(&frames[1]).unwrap_err());
        assert!(e.contains(&frames[1].labels().display().to_string()), "{e}");
        std::fs::remove_file(frames[2].instances()).unwrap();
        let e = err(load(&frames[2]).unwrap_err());
        assert!(
            e.contains(&frames[2].instances().display().to_string()),
            "{e}"
        );
        // Mismatched sizes.
        write_frame(&root.join("training"), "ddd");
        let ddd = VistasFrame {
            key: "ddd".into(),
            ..frames[0].clone()
        };
        write_gray8(&ddd.labels(), W, H - 1, &[1; W * (H - 1)]).unwrap();
        let e = err(load(&ddd).unwrap_err());
        assert!(
            e.contains(&ddd.labels().display().to_string()) && e.contains("size 16x11"),
            "{e}"
        );
        // An unknown label name in the config, and a missing config.
        let config = root.join(CONFIG_FILE).display().to_string();
        write_config(
            &root,
            &[("construction--flat--road", false), ("flat--road", false)],
        );
        let e = err(Classes::load(&root).unwrap_err());
        assert!(
            e.contains(&config) && e.contains("label 1 `flat--road`"),
            "{e}"
        );
        std::fs::write(root.join(CONFIG_FILE), r#"{"labels": [{"name": 3}]}"#).unwrap();
        let e = err(Classes::load(&root).unwrap_err());
        assert!(e.contains(&config) && e.contains("labels[0].name"), "{e}");
        std::fs::remove_file(root.join(CONFIG_FILE)).unwrap();
        let e = err(Classes::load(&root).unwrap_err());
        assert!(e.contains(&config), "{e}");
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn a_jpeg_over_the_size_limit_is_refused_from_its_header() {
        let root = temp("jpeg-limit");
        std::fs::create_dir_all(&root).unwrap();
        let wide = root.join("wide.jpg");
        let side = wayguard_core::image::MAX_IMAGE_SIDE as usize + 1;
        std::fs::write(&wide, jpeg(side, 1)).unwrap();
        let e = read_jpeg(&wide).unwrap_err().to_string();
        assert!(
            e.contains("wide.jpg") && e.contains(&format!("{side}x1 px")),
            "{e}"
        );
        assert!(e.contains("over the limit"), "{e}");
        let fine = root.join("fine.jpg");
        std::fs::write(&fine, jpeg(16, 8)).unwrap();
        assert_eq!(read_jpeg(&fine).unwrap().0, 16);
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn the_training_config_takes_a_layout_and_rejects_unknown_ones() {
        use crate::train::TrainConfig;
        let shipped = include_str!("../../../configs/perception.toml");
        let path = Path::new("configs/perception.toml");
        let cfg = TrainConfig::from_toml(path, shipped).unwrap();
        assert_eq!(cfg.data.layout, crate::data::Layout::Cityscapes);
        let vistas = shipped.replace("layout = \"cityscapes\"", "layout = \"vistas\"");
        let cfg = TrainConfig::from_toml(path, &vistas).unwrap();
        assert_eq!(cfg.data.layout, crate::data::Layout::Vistas);
        let bad = shipped.replace("layout = \"cityscapes\"", "layout = \"kitti\"");
        let e = TrainConfig::from_toml(path, &bad).unwrap_err().to_string();
        assert!(
            e.contains("configs/perception.toml") && e.contains("data.layout"),
            "{e}"
        );
    }
}
