//! Pictures of predictions: the image blended with the Cityscapes colour of each pixel's class,
//! instance outlines in white and predicted centers as crosses.

use crate::postprocess::PanopticFrame;
use crate::targets::IGNORE;
use wayguard_sim::labels::LABELS;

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
            crate::signal::LightState::Stop => [255, 0, 0],
            crate::signal::LightState::Wait => [255, 200, 0],
            crate::signal::LightState::Go => [0, 255, 0],
            crate::signal::LightState::Unknown => [160, 160, 160],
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
