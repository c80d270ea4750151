//! Rasterisation into a depth buffer with a per-pixel record of what was hit.
//!
//! Triangles are clipped against the near plane, projected, and filled by edge functions over
//! their screen bounding box, testing pixel centres; depth is interpolated perspective-
//! correctly (1/z is linear in screen space). The ground is ray cast per pixel before the
//! triangles, so triangles only need to beat it in the depth test.

use super::mesh::Triangle;
use wayguard_core::camera::Camera;
use wayguard_core::math::Vec3;
use wayguard_sim::town::{Ground, Town};

/// What a pixel shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hit {
    Sky,
    /// The ground surface (at road level or on top of a raised surface).
    Ground(Ground),
    /// The vertical face of a curb between road level and a raised surface.
    Curb(Ground),
    /// Triangle `index` of mesh `mesh` (0 static, 1 dynamic).
    Triangle {
        mesh: u8,
        index: u32,
    },
}

/// Height of sidewalks, terrain and building plots above the road.
pub const CURB_HEIGHT_M: f64 = 0.15;
/// Nothing closer than this to the camera is drawn.
pub const NEAR_M: f64 = 0.05;
/// Ground farther than this along the ray is not looked for.
pub const MAX_GROUND_M: f64 = 400.0;

pub struct Buffers {
    pub width: usize,
    pub height: usize,
    pub depth: Vec<f32>,
    pub hit: Vec<Hit>,
}

impl Buffers {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            depth: vec![f32::INFINITY; width * height],
            hit: vec![Hit::Sky; width * height],
        }
    }

    /// Ray casts the ground for every pixel. The ground is a two-level height field: road,
    /// parking and crossings at z = 0, everything else at `CURB_HEIGHT_M`; a ray that passes
    /// the raised level over low ground and meets raised ground before reaching z = 0 has
    /// hit a curb face, found by bisection.
    pub fn cast_ground(&mut self, cam: &Camera, town: &Town) {
        let origin = cam.pose.position;
        for j in 0..self.height {
            for i in 0..self.width {
                let ray = cam.ray(i as f64 + 0.5, j as f64 + 0.5);
                if ray.z >= -1e-9 {
                    continue;
                }
                let t_top = (CURB_HEIGHT_M - origin.z) / ray.z;
                let t_low = -origin.z / ray.z;
                if t_top > MAX_GROUND_M {
                    continue;
                }
                let at = |t: f64| town.ground_at((origin + ray * t).xy());
                let top = at(t_top);
                let (t, hit) = if top.is_raised() {
                    (t_top, Hit::Ground(top))
                } else {
                    let low = at(t_low);
                    if !low.is_raised() {
                        (t_low, Hit::Ground(low))
                    } else {
                        // Low ground at the upper crossing, raised at the lower one: the ray
                        // enters the raised block through its side somewhere in between.
                        let (mut a, mut b) = (t_top, t_low);
                        for _ in 0..12 {
                            let m = 0.5 * (a + b);
                            if at(m).is_raised() { b = m } else { a = m }
                        }
                        (b, Hit::Curb(low))
                    }
                };
                let k = j * self.width + i;
                self.depth[k] = t as f32;
                self.hit[k] = hit;
            }
        }
    }

    /// Draws one triangle with the depth test.
    pub fn triangle(&mut self, cam: &Camera, tri: &Triangle, id: Hit) {
        let c = tri.v.map(|p| cam.to_camera(p));
        if c.iter().all(|p| p.z < NEAR_M) {
            return;
        }
        let mut poly: [Vec3; 4] = [Vec3::default(); 4];
        let n = clip_near(&c, &mut poly);
        for k in 1..n.saturating_sub(1) {
            self.fill(cam, [poly[0], poly[k], poly[k + 1]], id);
        }
    }

    fn fill(&mut self, cam: &Camera, c: [Vec3; 3], id: Hit) {
        let k = &cam.intrinsics;
        let s = c.map(|p| {
            (
                (k.fx * p.x / p.z + k.cx),
                (k.fy * p.y / p.z + k.cy),
                1.0 / p.z,
            )
        });
        let area = (s[1].0 - s[0].0) * (s[2].1 - s[0].1) - (s[1].1 - s[0].1) * (s[2].0 - s[0].0);
        if area.abs() < 1e-12 {
            return;
        }
        let min_x = s
            .iter()
            .map(|p| p.0)
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let max_x = s
            .iter()
            .map(|p| p.0)
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil()
            .min(self.width as f64) as usize;
        let min_y = s
            .iter()
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let max_y = s
            .iter()
            .map(|p| p.1)
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil()
            .min(self.height as f64) as usize;
        if min_x >= max_x || min_y >= max_y {
            return;
        }
        let inv_area = 1.0 / area;
        let edge = |a: (f64, f64, f64), b: (f64, f64, f64), x: f64, y: f64| {
            (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0)
        };
        for y in min_y..max_y {
            let py = y as f64 + 0.5;
            for x in min_x..max_x {
                let px = x as f64 + 0.5;
                let w0 = edge(s[1], s[2], px, py) * inv_area;
                let w1 = edge(s[2], s[0], px, py) * inv_area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let inv_z = w0 * s[0].2 + w1 * s[1].2 + w2 * s[2].2;
                let z = (1.0 / inv_z) as f32;
                let i = y * self.width + x;
                if z < self.depth[i] {
                    self.depth[i] = z;
                    self.hit[i] = id;
                }
            }
        }
    }
}

/// Clips a camera-space triangle to z >= NEAR_M (Sutherland-Hodgman against one plane);
/// returns the number of polygon vertices written (0, 3 or 4).
fn clip_near(c: &[Vec3; 3], out: &mut [Vec3; 4]) -> usize {
    let mut n = 0;
    for i in 0..3 {
        let (a, b) = (c[i], c[(i + 1) % 3]);
        let (ina, inb) = (a.z >= NEAR_M, b.z >= NEAR_M);
        if ina {
            out[n] = a;
            n += 1;
        }
        if ina != inb {
            let t = (NEAR_M - a.z) / (b.z - a.z);
            out[n] = a + (b - a) * t;
            n += 1;
        }
    }
    n
}
