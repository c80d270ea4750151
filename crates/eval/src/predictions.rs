//! A folder of images through the panoptic network to the files people and the public tools
//! read: an overlay per image, the semantic prediction as `*_pred_labelTrainIds.png`
//! (cityscapesScripts' layout), the panoptic prediction in the COCO panoptic format
//! (`panoptic.json` + `panoptic/*.png`, [`crate::coco_panoptic`]), and, with a traffic-light
//! classifier, the lights of each image (`lights.jsonl`).

use crate::coco_panoptic::{CocoWriter, ImageId};
use crate::panoptic::{Categories, PanopticImage, Side};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use wayguard_core::image::{read_png, write_gray8, write_rgb};
use wayguard_vision::infer::Panoptic;

/// `path` itself if it is a file, else every `*.png` below it (recursively), sorted.
pub fn pngs_under(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut out = Vec::new();
    let mut stack = vec![path.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let entries =
            std::fs::read_dir(&dir).with_context(|| format!("{}: cannot list", dir.display()))?;
        for e in entries {
            let p = e?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")) {
                out.push(p);
            }
        }
    }
    out.sort();
    anyhow::ensure!(!out.is_empty(), "{}: no PNG images found", path.display());
    Ok(out)
}

/// Runs `model` on each of `inputs` (8-bit RGB(A) PNGs) and writes its predictions into the
/// folder `out` (see the module doc); an image's outputs are named by its file stem less a
/// Cityscapes `_leftImg8bit` suffix. `progress` hears each finished image.
pub fn write_predictions(
    model: &mut Panoptic,
    inputs: &[PathBuf],
    out: &Path,
    progress: &mut dyn FnMut(),
) -> Result<()> {
    let mut lights = Vec::new();
    let categories = Categories::cityscapes();
    let mut coco = CocoWriter::new(&out.join("panoptic"), categories.clone(), Side::Prediction);
    for path in inputs {
        let img = read_png(path)?;
        anyhow::ensure!(
            img.channels >= 3 && img.data16.is_empty(),
            "{}: expected an 8-bit RGB(A) PNG",
            path.display()
        );
        let rgb: Vec<u8> = img
            .data8
            .chunks_exact(img.channels)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        let frame = model
            .infer(&rgb, img.width, img.height)
            .with_context(|| path.display().to_string())?;
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("image")
            .trim_end_matches("_leftImg8bit")
            .to_owned();
        let overlay = wayguard_vision::overlay::overlay(&rgb, &frame);
        write_rgb(
            &out.join(format!("{stem}_overlay.png")),
            img.width,
            img.height,
            &overlay,
        )?;
        write_gray8(
            &out.join(format!("{stem}_pred_labelTrainIds.png")),
            img.width,
            img.height,
            &frame.semantic,
        )?;
        let pan = PanopticImage::from_labels(
            &frame.semantic,
            &frame.instance,
            img.width,
            img.height,
            &categories,
            |id| frame.instances.get(id as usize - 1).map(|i| i.score),
        )
        .with_context(|| format!("{}: panoptic conversion", path.display()))?;
        coco.add(ImageId::Str(stem.clone()), &format!("{stem}.png"), &pan)?;
        if model.signals.is_some() {
            lights.push(serde_json::json!({ "image": stem, "lights": frame.lights }).to_string());
        }
        progress();
    }
    if model.signals.is_some() {
        let path = out.join("lights.jsonl");
        std::fs::write(&path, lights.join("\n") + "\n")
            .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    coco.finish(&out.join("panoptic.json"))?;
    Ok(())
}
