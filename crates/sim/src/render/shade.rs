//! Shading: materials with procedural textures from world coordinates, a sun and sky light,
//! distance haze, exposure and sensor noise, all drawn per episode from a seed (domain
//! randomisation).

use super::mesh::{Surface, Texture, Triangle};
use crate::math::{Vec3, cos, exp, sin};
use crate::town::Ground;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The look of an episode: sun, sky, haze, camera response.
#[derive(Clone, Debug, PartialEq)]
pub struct Appearance {
    /// Unit vector towards the sun.
    pub sun: Vec3,
    pub sun_intensity: f32,
    pub ambient: f32,
    pub sky_zenith: [f32; 3],
    pub sky_horizon: [f32; 3],
    /// Distance at which haze hides two thirds of a surface, metres.
    pub visibility_m: f64,
    pub exposure: f32,
    /// Standard deviation of sensor noise, in 8-bit steps.
    pub noise: f32,
    noise_seed: u64,
}

impl Appearance {
    /// A daylight appearance drawn from `seed`: sun elevation 20-70 degrees at any azimuth,
    /// clear to hazy skies, exposure +-20 %, mild sensor noise.
    pub fn draw(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_0F11_6417);
        let az: f64 = rng.random_range(0.0..2.0 * crate::math::PI);
        let el: f64 = rng.random_range(20f64.to_radians()..70f64.to_radians());
        let overcast: f32 = rng.random_range(0.0..1.0);
        Self {
            sun: Vec3::new(cos(el) * cos(az), cos(el) * sin(az), sin(el)),
            sun_intensity: 0.9 - 0.55 * overcast,
            ambient: 0.35 + 0.25 * overcast,
            sky_zenith: lerp3([0.25, 0.45, 0.85], [0.55, 0.58, 0.62], overcast),
            sky_horizon: lerp3([0.70, 0.80, 0.95], [0.75, 0.76, 0.78], overcast),
            visibility_m: rng.random_range(250.0..1500.0) * (1.0 - 0.5 * overcast as f64),
            exposure: rng.random_range(0.8..1.2),
            noise: rng.random_range(0.5..3.0),
            noise_seed: rng.random(),
        }
    }

    pub fn sky(&self, ray: Vec3) -> [f32; 3] {
        let up = (ray.z / ray.norm()).clamp(0.0, 1.0) as f32;
        lerp3(self.sky_horizon, self.sky_zenith, up.sqrt())
    }

    fn lit(&self, albedo: [f32; 3], normal: Vec3, emissive: f32) -> [f32; 3] {
        let sun = normal.dot(self.sun).max(0.0) as f32 * self.sun_intensity;
        let sky = self.ambient * (0.75 + 0.25 * normal.z.max(0.0) as f32);
        let light = sun + sky;
        albedo.map(|a| a * light + emissive * a.max(0.3) * 1.5)
    }

    fn haze(&self, c: [f32; 3], depth: f64) -> [f32; 3] {
        let keep = exp(-depth / self.visibility_m) as f32;
        let h = self.sky_horizon;
        [0, 1, 2].map(|i| c[i] * keep + h[i] * (1.0 - keep))
    }

    /// Colour of the ground at `p` (on a curb face when `curb`).
    pub fn ground(
        &self,
        g: Ground,
        curb: bool,
        painted: bool,
        p: Vec3,
        _ray: Vec3,
        depth: f64,
    ) -> [f32; 3] {
        let grain = value_noise(p.x * 6.0, p.y * 6.0) as f32;
        let coarse = value_noise(p.x * 0.3 + 17.0, p.y * 0.3) as f32;
        let (albedo, normal) = if curb {
            ([0.55, 0.55, 0.53], Vec3::new(0.0, 0.0, 0.0))
        } else {
            let a = match g {
                Ground::Road | Ground::Crossing => {
                    if painted {
                        [0.85, 0.85, 0.82]
                    } else {
                        scale([0.16, 0.16, 0.17], 0.8 + 0.3 * grain + 0.15 * coarse)
                    }
                }
                Ground::Parking => scale([0.22, 0.22, 0.23], 0.8 + 0.3 * grain),
                Ground::Sidewalk => {
                    // Paving slabs of 0.5 m with darker joints.
                    let joint = frac(p.x * 2.0) < 0.06 || frac(p.y * 2.0) < 0.06;
                    scale(
                        [0.58, 0.56, 0.52],
                        if joint { 0.7 } else { 0.9 + 0.15 * grain },
                    )
                }
                Ground::Terrain => scale([0.22, 0.42, 0.14], 0.7 + 0.5 * grain + 0.2 * coarse),
                Ground::Building => [0.35, 0.33, 0.30],
            };
            (a, Vec3::new(0.0, 0.0, 1.0))
        };
        let normal = if curb {
            Vec3::new(-_ray.x, -_ray.y, 0.0).normalized()
        } else {
            normal
        };
        self.haze(self.lit(albedo, normal, 0.0), depth)
    }

    /// Colour of a mesh surface at `p`.
    pub fn surface(&self, s: &Surface, t: &Triangle, p: Vec3, ray: Vec3, depth: f64) -> [f32; 3] {
        let mut n = (t.v[1] - t.v[0]).cross(t.v[2] - t.v[0]).normalized();
        if n.dot(ray) > 0.0 {
            n = -n;
        }
        let m = &s.material;
        let grain = value_noise(p.x * 8.0 + p.z * 3.0, p.y * 8.0 - p.z * 5.0) as f32;
        let albedo = match m.texture {
            super::mesh::Texture::Plain => m.albedo,
            Texture::Grain => scale(m.albedo, 0.9 + 0.2 * grain),
            Texture::Foliage => scale(
                m.albedo,
                0.6 + 0.8 * value_noise(p.x * 3.0 + p.z * 2.0, p.y * 3.0 - p.z * 2.0) as f32,
            ),
            Texture::Glass => {
                let sky = self.sky(Vec3::new(ray.x, ray.y, -ray.z));
                lerp3([0.05, 0.07, 0.09], sky, 0.35)
            }
            Texture::Facade { style } => facade(m.albedo, style, n, p, grain),
        };
        let lit = if m.texture == Texture::Glass {
            albedo
        } else {
            self.lit(albedo, n, m.emissive)
        };
        self.haze(lit, depth)
    }

    /// Exposure, sensor noise and quantisation of a linear colour.
    pub fn finish(&self, c: [f32; 3], i: usize, j: usize) -> [u8; 3] {
        let n = (hash3(i as i64, j as i64, self.noise_seed as i64) as f32 - 0.5)
            * 2.0
            * self.noise
            * 1.7;
        c.map(|v| {
            let encoded = (v * self.exposure).max(0.0).powf(1.0 / 2.2).min(1.0) * 255.0 + n;
            encoded.round().clamp(0.0, 255.0) as u8
        })
    }
}

/// Windows on a grid of storeys (3.2 m) and bays; `style` varies bay width and window size.
fn facade(wall: [f32; 3], style: u8, n: Vec3, p: Vec3, grain: f32) -> [f32; 3] {
    if n.z.abs() > 0.5 {
        return scale(wall, 0.8);
    }
    let along = if n.x.abs() > n.y.abs() { p.y } else { p.x };
    let bay = 2.2 + 0.4 * (style % 4) as f64;
    let (u, v) = (frac(along / bay), frac(p.z / 3.2));
    let window_w = 0.35 + 0.1 * (style / 4) as f64;
    let is_window = p.z > 1.0 && (u - 0.5).abs() < window_w / 2.0 && (0.3..0.8).contains(&v);
    if is_window {
        [0.08, 0.10, 0.13]
    } else {
        scale(wall, 0.85 + 0.3 * grain)
    }
}

fn frac(x: f64) -> f64 {
    x - x.floor()
}

fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    c.map(|v| v * k)
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * t)
}

/// Integer hash to [0, 1) (a small avalanche mix).
fn hash3(x: i64, y: i64, z: i64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Bilinear value noise in [0, 1).
fn value_noise(x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (ix, iy) = (x0 as i64, y0 as i64);
    let (a, b) = (hash3(ix, iy, 0), hash3(ix + 1, iy, 0));
    let (c, d) = (hash3(ix, iy + 1, 0), hash3(ix + 1, iy + 1, 0));
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}
