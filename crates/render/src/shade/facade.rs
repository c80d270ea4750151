//! The procedural facade texture: window grids from a wall's own coordinates.

use super::*;

pub(super) fn unit16(bits: u32) -> f32 {
    (bits & 0xFFFF) as f32 * (1.0 / 65536.0)
}

/// Windows on a grid of storeys (3.2 m) and bays; `style` varies bay width and window size.
/// With `lamps_on` three windows in ten are lit. Returns albedo and glow.
pub(super) fn facade(
    wall: [f32; 3],
    style: u8,
    n: Vec3,
    p: Vec3,
    grain: f32,
    lamps_on: bool,
) -> ([f32; 3], f32) {
    if n.z.abs() > 0.5 {
        return (scale(wall, 0.8), 0.0);
    }
    let along = if n.x.abs() > n.y.abs() { p.y } else { p.x };
    let bay = 2.2 + 0.4 * (style % 4) as f64;
    let (u, v) = (frac(along / bay), frac(p.z / 3.2));
    let window_w = 0.35 + 0.1 * (style / 4) as f64;
    let is_window = p.z > 1.0 && (u - 0.5).abs() < window_w / 2.0 && (0.3..0.8).contains(&v);
    if !is_window {
        return (scale(wall, 0.85 + 0.3 * grain), 0.0);
    }
    if lamps_on {
        let (bay_k, storey) = (floor_f64(along / bay) as i64, floor_f64(p.z / 3.2) as i64);
        // Which way the wall faces (its position would flicker on a wall at a round x).
        let side = if n.x.abs() > n.y.abs() {
            (n.x > 0.0) as i64
        } else {
            2 + (n.y > 0.0) as i64
        };
        if hash3(bay_k, storey, side + 4 * style as i64) < 0.3 {
            return ([0.9, 0.72, 0.45], 0.3);
        }
    }
    ([0.08, 0.10, 0.13], 0.0)
}
