//! Pictures of predictions: the image blended with the Cityscapes colour of each pixel's class,
//! instance outlines in white and predicted centers as crosses.

use crate::postprocess::PanopticFrame;
use crate::targets::IGNORE;
use wayguard_core::labels::LABELS;

/// Cityscapes colour per train id (black for 255).
pub fn train_id_colours() -> [[u8; 3]; 256] {
    let mut c = [[0u8; 3]; 256];
    for l in LABELS.iter().filter(|l| l.train_id != IGNORE) {
        c[l.train_id as usize] = l.color;
    }
    c
}

/// Interleaved RGB overlay of `frame` on `rgb` (same size).
pub fn overlay(rgb: &[u8], frame: &PanopticFrame) -> Vec<u8> {
    let (w, h) = (frame.width, frame.height);
    let colours = train_id_colours();
    let mut out = vec![0u8; w * h * 3];
    for p in 0..w * h {
        let c = colours[frame.semantic[p] as usize];
        for k in 0..3 {
            out[p * 3 + k] = ((rgb[p * 3 + k] as u16 + c[k] as u16) / 2) as u8;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            let id = frame.instance[p];
            let edge = (x + 1 < w && frame.instance[p + 1] != id)
                || (y + 1 < h && frame.instance[p + w] != id);
            if edge {
                out[p * 3..p * 3 + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
    }
    // Traffic-light boxes coloured by the pedestrian head's state (grey: unknown).
    for l in &frame.lights {
        let c = match l.pedestrian {
            crate::traffic_light::LightState::Stop => [255, 0, 0],
            crate::traffic_light::LightState::Wait => [255, 200, 0],
            crate::traffic_light::LightState::Go => [0, 255, 0],
            crate::traffic_light::LightState::Unknown => [160, 160, 160],
        };
        let [x0, y0, x1, y1] = l.bbox.map(|v| v as usize);
        let (x0, y0) = (x0.saturating_sub(1), y0.saturating_sub(1));
        let (x1, y1) = ((x1 + 1).min(w - 1), (y1 + 1).min(h - 1));
        for x in x0..=x1 {
            for y in [y0, y1] {
                out[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
            }
        }
        for y in y0..=y1 {
            for x in [x0, x1] {
                out[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
            }
        }
    }
    for inst in &frame.instances {
        let (cy, cx) = (inst.center.0.round() as i64, inst.center.1.round() as i64);
        for d in -3i64..=3 {
            for (y, x) in [(cy + d, cx), (cy, cx + d)] {
                if (0..h as i64).contains(&y) && (0..w as i64).contains(&x) {
                    let p = (y as usize * w + x as usize) * 3;
                    out[p..p + 3].copy_from_slice(&[255, 40, 200]);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::postprocess::Instance;

    #[test]
    fn outlines_and_centers_are_drawn() {
        let (w, h) = (10, 10);
        let mut instance = vec![0u32; w * h];
        for y in 2..6 {
            for x in 2..6 {
                instance[y * w + x] = 1;
            }
        }
        let frame = PanopticFrame {
            width: w,
            height: h,
            semantic: vec![0; w * h],
            instance,
            instances: vec![Instance {
                id: 1,
                train_id: 13,
                score: 1.0,
                center: (8.0, 8.0),
                area: 16,
            }],
            center_heatmap: vec![0.0; w * h],
            lights: Vec::new(),
        };
        let out = overlay(&vec![0u8; w * h * 3], &frame);
        let px = |x: usize, y: usize| &out[(y * w + x) * 3..(y * w + x) * 3 + 3];
        assert_eq!(px(5, 3), &[255, 255, 255]); // right edge of the square
        assert_eq!(px(8, 8), &[255, 40, 200]); // center cross
        assert_eq!(px(0, 0), &[64, 32, 64]); // road colour (128, 64, 128) blended with black
    }
}

/// Pictures of the instance branch's targets and outputs, to see whether centers and offsets
/// were learned (`wayguard vision show-targets`). Offsets are coloured as optical flow is in
/// the Middlebury benchmark (Baker et al. 2011): hue is the direction a pixel points, brightness
/// its length.
pub mod instance_branch {
    /// The heatmap (0..1) in "hot" colours over the image darkened to a third.
    pub fn heatmap(rgb: &[u8], heat: &[f32]) -> Vec<u8> {
        let mut out = Vec::with_capacity(rgb.len());
        for (p, &v) in heat.iter().enumerate() {
            let v = v.clamp(0.0, 1.0);
            let hot = [
                (3.0 * v).min(1.0),
                (3.0 * v - 1.0).clamp(0.0, 1.0),
                (3.0 * v - 2.0).clamp(0.0, 1.0),
            ];
            for (k, h) in hot.iter().enumerate() {
                let base = rgb[p * 3 + k] as f32 / 3.0;
                out.push((base + h * (255.0 - base)).round() as u8);
            }
        }
        out
    }

    /// Offsets (dy plane, then dx plane) as colours: hue from the direction, brightness from
    /// the length up to `full_length` pixels; black where the offset is zero.
    pub fn offsets(offsets: &[f32], full_length: f32) -> Vec<u8> {
        let n = offsets.len() / 2;
        let mut out = Vec::with_capacity(3 * n);
        for p in 0..n {
            let (dy, dx) = (offsets[p], offsets[n + p]);
            let length = (dy * dy + dx * dx).sqrt();
            let hue = (dy.atan2(dx).to_degrees() + 360.0) % 360.0;
            let value = (length / full_length).min(1.0);
            out.extend(hsv(hue, 1.0, value));
        }
        out
    }

    fn hsv(hue: f32, saturation: f32, value: f32) -> [u8; 3] {
        let c = value * saturation;
        let h = hue / 60.0;
        let x = c * (1.0 - (h % 2.0 - 1.0).abs());
        let (r, g, b) = match h as u32 {
            0 => (c, x, 0.0),
            1 => (x, c, 0.0),
            2 => (0.0, c, x),
            3 => (0.0, x, c),
            4 => (x, 0.0, c),
            _ => (c, 0.0, x),
        };
        let m = value - c;
        [r, g, b].map(|v| ((v + m) * 255.0).round() as u8)
    }

    /// Tiles of one size (interleaved RGB, `width` x `height`), `columns` to a row, with a
    /// 2-pixel grey gutter: the sheet's width, height and pixels.
    pub fn sheet(
        tiles: &[Vec<u8>],
        width: usize,
        height: usize,
        columns: usize,
    ) -> (usize, usize, Vec<u8>) {
        const GUTTER: usize = 2;
        let rows = tiles.len().div_ceil(columns.max(1));
        let sw = columns * (width + GUTTER) - GUTTER;
        let sh = rows * (height + GUTTER) - GUTTER;
        let mut out = vec![96u8; sw * sh * 3];
        for (i, tile) in tiles.iter().enumerate() {
            let (x0, y0) = (
                (i % columns) * (width + GUTTER),
                (i / columns) * (height + GUTTER),
            );
            for y in 0..height {
                let dst = ((y0 + y) * sw + x0) * 3;
                out[dst..dst + width * 3]
                    .copy_from_slice(&tile[y * width * 3..(y + 1) * width * 3]);
            }
        }
        (sw, sh, out)
    }

    /// The targets and the model's instance branch, side by side, for the first `frames`
    /// frames of a list: per frame six tiles (targets: panoptic, heatmap, offsets; then the
    /// model's), six to a row, and each frame's [`check`].
    pub struct TargetSheet {
        pub width: usize,
        pub height: usize,
        /// Interleaved 8-bit RGB.
        pub rgb: Vec<u8>,
        /// Each frame's name and check.
        pub checks: Vec<(String, BranchCheck)>,
    }

    /// Draws the [`TargetSheet`] of `frames` frames of `list` at the network input `width` x
    /// `height` (the frames resized nearest-neighbour, as training does).
    pub fn target_sheet(
        model: &crate::infer::Panoptic,
        list: &crate::data::FrameList,
        frames: usize,
        width: usize,
        height: usize,
    ) -> anyhow::Result<TargetSheet> {
        use crate::data::resize_nearest;
        use crate::postprocess::{PanopticFrame, PostConfig, panoptic};
        use crate::targets::is_thing;
        let n = width * height;
        // Offsets are drawn at full brightness from this length: the offset scale the network
        // regresses in.
        let full_length = crate::loss::LossConfig::default().offset_scale as f32;
        let (mut tiles, mut checks) = (Vec::new(), Vec::new());
        for i in 0..frames.min(list.len()) {
            let frame = list.get(i);
            let d = frame.decode()?;
            let rgb = resize_nearest(&d.rgb, d.width, d.height, width, height, 3);
            let sem = resize_nearest(&d.train_ids, d.width, d.height, width, height, 1);
            let inst = resize_nearest(&d.instances, d.width, d.height, width, height, 1);
            let targets =
                crate::data::targets_at(width, height, height as f32 / 260.0, &sem, &inst);
            let truth = PanopticFrame {
                width,
                height,
                semantic: sem.clone(),
                instance: inst
                    .iter()
                    .zip(&sem)
                    .map(|(&id, &c)| {
                        if id >= 1000 && is_thing(c) {
                            u32::from(id)
                        } else {
                            0
                        }
                    })
                    .collect(),
                instances: Vec::new(),
                center_heatmap: targets.center.clone(),
                lights: Vec::new(),
            };
            let raw = model.raw(&rgb, width, height)?;
            let predicted = panoptic(&raw, &PostConfig::default());
            checks.push((
                frame.stem(),
                check(&targets, &raw, predicted.instances.len()),
            ));
            tiles.push(super::overlay(&rgb, &truth));
            tiles.push(heatmap(&rgb, &targets.center));
            tiles.push(offsets(&targets.offsets, full_length));
            tiles.push(super::overlay(&rgb, &predicted));
            tiles.push(heatmap(&rgb, &raw.center));
            let mut predicted_offsets = raw.offsets.clone();
            // Offsets only mean something on thing pixels: the predicted ones are drawn there.
            for p in 0..n {
                if !is_thing(raw.semantic[p]) {
                    predicted_offsets[p] = 0.0;
                    predicted_offsets[n + p] = 0.0;
                }
            }
            tiles.push(offsets(&predicted_offsets, full_length));
        }
        let (width, height, rgb) = sheet(&tiles, width, height, 6);
        Ok(TargetSheet {
            width,
            height,
            rgb,
            checks,
        })
    }

    /// How well a frame's predicted instance branch matches its targets.
    #[derive(Clone, Debug, PartialEq, serde::Serialize)]
    pub struct BranchCheck {
        /// Thing instances with a center in the targets.
        pub instances: usize,
        /// Centers the post-processing found.
        pub predicted_centers: usize,
        /// Mean predicted heatmap at the targets' center pixels (1 is a perfect peak).
        pub heat_at_centers: f32,
        /// Mean length of (predicted - target) offset over thing pixels, in pixels.
        pub offset_error_px: f32,
        /// Mean target offset length over thing pixels: the error of predicting zero.
        pub offset_length_px: f32,
    }

    /// Compares the predicted heatmap and offsets with the targets.
    pub fn check(
        targets: &crate::targets::Targets,
        raw: &crate::postprocess::RawOutput,
        predicted_centers: usize,
    ) -> BranchCheck {
        let n = targets.width * targets.height;
        // The targets' centers: their heatmap's local maxima (a center's nearest pixel is at
        // least exp(-1 / (4 sigma^2)), above 0.9 for any sigma of a pixel or more).
        let peak_finder = crate::postprocess::PostConfig {
            center_threshold: 0.9,
            nms_kernel: 3,
            top_k: usize::MAX,
            ..Default::default()
        };
        let peaks: Vec<usize> = crate::postprocess::find_centers(
            &targets.center,
            targets.width,
            targets.height,
            &peak_finder,
        )
        .into_iter()
        .map(|(p, _)| p)
        .collect();
        let heat_at_centers = if peaks.is_empty() {
            0.0
        } else {
            peaks.iter().map(|&p| raw.center[p]).sum::<f32>() / peaks.len() as f32
        };
        let (mut error, mut length, mut count) = (0.0f64, 0.0f64, 0usize);
        for p in (0..n).filter(|&p| targets.thing_mask[p] > 0.0) {
            let (ty, tx) = (targets.offsets[p], targets.offsets[n + p]);
            let (py, px) = (raw.offsets[p], raw.offsets[n + p]);
            error += f64::from(((py - ty).powi(2) + (px - tx).powi(2)).sqrt());
            length += f64::from((ty * ty + tx * tx).sqrt());
            count += 1;
        }
        let mean = |v: f64| {
            if count == 0 {
                0.0
            } else {
                (v / count as f64) as f32
            }
        };
        BranchCheck {
            instances: peaks.len(),
            predicted_centers,
            heat_at_centers,
            offset_error_px: mean(error),
            offset_length_px: mean(length),
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn a_perfect_prediction_checks_clean_and_zero_offsets_err_by_their_length() {
            let (w, h) = (20, 10);
            let mut sem = vec![0u8; w * h];
            let mut inst = vec![7u16; w * h];
            for y in 2..7 {
                for x in 4..9 {
                    sem[y * w + x] = 13;
                    inst[y * w + x] = 26_001;
                }
            }
            let t = crate::targets::build(w, h, &sem, &inst, 2.0, 1);
            let mut raw = crate::postprocess::RawOutput {
                width: w,
                height: h,
                semantic: sem.clone(),
                semantic_confidence: vec![1.0; w * h],
                center: t.center.clone(),
                offsets: t.offsets.clone(),
            };
            let c = check(&t, &raw, 1);
            assert_eq!((c.instances, c.predicted_centers), (1, 1));
            assert!((c.heat_at_centers - 1.0).abs() < 1e-6 && c.offset_error_px == 0.0);
            raw.offsets = vec![0.0; 2 * w * h];
            let c = check(&t, &raw, 1);
            assert!(c.offset_length_px > 1.0 && c.offset_error_px == c.offset_length_px);
        }

        #[test]
        fn directions_get_distinct_hues_and_zero_is_black() {
            // Four pixels: right, down, left, zero (dy plane, then dx plane).
            let o = offsets(&[0.0, 5.0, 0.0, 0.0, 5.0, 0.0, -5.0, 0.0], 5.0);
            assert_eq!(&o[0..3], &[255, 0, 0]); // pointing right: red
            assert_eq!(&o[9..12], &[0, 0, 0]);
            assert_ne!(&o[3..6], &o[6..9]);
            let h = heatmap(&[30, 30, 30], &[1.0]);
            assert_eq!(h, vec![255, 255, 255]);
            let (w, hh, s) = sheet(&[vec![1; 12], vec![2; 12], vec![3; 12]], 2, 2, 2);
            assert_eq!((w, hh), (6, 6));
            assert_eq!(s[0], 1);
            assert_eq!(s[(4 * 6) * 3], 3);
        }
    }
}
