//! Sun shadows: a shadow map (Williams 1978) rasterised from the scene's triangles.
//!
//! The map is an oblique orthographic projection along the sun's rays onto the ground plane:
//! a point `p` lands at `p.xy - slope * p.z` (with `slope = sun.xy / sun.z`), so texels are
//! square on the ground (2R / N metres) whatever the sun's elevation, and the map covers
//! exactly the square of ground `center +- R` that the camera sees. Each texel keeps the
//! highest z at which a triangle crosses its sun ray: everything on that ray above a point
//! lies between it and the sun, so a point is in shadow when the stored height exceeds its
//! own (plus a slope-scaled bias). The projection is affine, so triangles stay triangles and
//! height interpolates linearly across them; lookups use 2x2 percentage-closer filtering and
//! fade to lit over the map's last few metres, so its border leaves no line in the image.

use super::StaticScene;
use super::mesh::Triangle;
use wayguard_core::camera::Camera;
use wayguard_core::math::{Rect, Vec2, Vec3};

/// Below this sun elevation there is no shadow map: the sun is too low (or set) to light.
pub const MIN_SUN_ELEVATION_DEG: f64 = 5.0;
/// Half the side of the square of ground a map covers, metres.
pub const DEFAULT_HALF_EXTENT_M: f64 = 60.0;
/// Texels along a side.
pub const DEFAULT_RESOLUTION: usize = 512;
/// How far ahead of the camera the map's centre lies, as a fraction of the half extent: the
/// map then reaches from a quarter R behind the eye to 1.75 R ahead.
pub const AHEAD_FRACTION: f64 = 0.75;
/// Static casters taller than this are only partly searched for (see [`ShadowMap::add_scene`]).
pub const MAX_CASTER_HEIGHT_M: f64 = 40.0;
/// Over this band at the map's border shadows fade out, metres.
const FADE_M: f64 = 8.0;
/// Constant depth bias, metres.
const BIAS_M: f64 = 0.03;
/// Bias per unit of the receiver's height gradient across a texel.
const SLOPE_BIAS: f64 = 1.5;

/// An oblique height map of the scene along the sun's rays.
#[derive(Clone, Debug)]
pub struct ShadowMap {
    /// Unit vector towards the sun.
    sun: Vec3,
    /// Horizontal displacement per metre of height along a sun ray: `sun.xy / sun.z`.
    slope: Vec2,
    /// Ground position of the map's corner (texel (0, 0)'s outer corner).
    origin: Vec2,
    texel: f64,
    inv_texel: f64,
    n: usize,
    /// Highest z of any triangle on each texel's sun ray; `NEG_INFINITY` where none.
    top: Vec<f32>,
}

/// Whether a sun this high gets a shadow map (and lights anything at all).
pub fn sun_casts_shadows(sun: Vec3) -> bool {
    let s = sun.normalized();
    s.z >= wayguard_core::math::sin(MIN_SUN_ELEVATION_DEG.to_radians())
}

impl ShadowMap {
    /// An empty map for the unit vector `sun` (towards the sun) covering the ground square
    /// `center +- half_extent_m` with `resolution` x `resolution` texels. A sun lower than
    /// [`MIN_SUN_ELEVATION_DEG`] gives no map.
    pub fn new(sun: Vec3, center: Vec2, half_extent_m: f64, resolution: usize) -> Option<Self> {
        if !sun_casts_shadows(sun) || resolution == 0 || half_extent_m <= 0.0 {
            return None;
        }
        let sun = sun.normalized();
        let texel = 2.0 * half_extent_m / resolution as f64;
        Some(Self {
            sun,
            slope: Vec2::new(sun.x / sun.z, sun.y / sun.z),
            origin: center - Vec2::new(half_extent_m, half_extent_m),
            texel,
            inv_texel: 1.0 / texel,
            n: resolution,
            top: vec![f32::NEG_INFINITY; resolution * resolution],
        })
    }

    /// The default map for a frame: R = 60 m, 512 texels, centred [`AHEAD_FRACTION`] R ahead
    /// of the camera on the ground.
    pub fn for_camera(sun: Vec3, cam: &Camera) -> Option<Self> {
        Self::new(
            sun,
            Self::center_for(cam, DEFAULT_HALF_EXTENT_M),
            DEFAULT_HALF_EXTENT_M,
            DEFAULT_RESOLUTION,
        )
    }

    /// The ground point a map of half extent `r` should be centred on for `cam`.
    pub fn center_for(cam: &Camera, r: f64) -> Vec2 {
        let fwd = Vec2::new(cam.forward.x, cam.forward.y).normalized();
        cam.pose.position.xy() + fwd * (AHEAD_FRACTION * r)
    }

    pub fn resolution(&self) -> usize {
        self.n
    }

    /// Side of a texel on the ground, metres.
    pub fn texel_m(&self) -> f64 {
        self.texel
    }

    /// The ground square the map covers.
    pub fn bounds(&self) -> Rect {
        let side = self.texel * self.n as f64;
        Rect::new(
            self.origin.x,
            self.origin.y,
            self.origin.x + side,
            self.origin.y + side,
        )
    }

    /// The region of the ground holding every point at most `max_height` high whose shadow
    /// can fall on the map: the map's square swept towards the sun.
    pub fn caster_bounds(&self, max_height: f64) -> Rect {
        let b = self.bounds();
        let d = self.slope * max_height.max(0.0);
        Rect::new(
            b.min.x + d.x.min(0.0),
            b.min.y + d.y.min(0.0),
            b.max.x + d.x.max(0.0),
            b.max.y + d.y.max(0.0),
        )
    }

    /// Map coordinates of a point, in texels (texel (i, j) spans [i, i + 1) x [j, j + 1)).
    fn to_map(&self, p: Vec3) -> (f64, f64) {
        (
            (p.x - self.slope.x * p.z - self.origin.x) * self.inv_texel,
            (p.y - self.slope.y * p.z - self.origin.y) * self.inv_texel,
        )
    }

    /// Rasterises one triangle as a shadow caster if it faces the sun (counter-clockwise seen
    /// from the sun; meshes are closed or capped towards the sky, and the highest crossing of
    /// a sun ray with a closed surface is where it enters, on a face towards the sun, so
    /// the faces turned away would only be overdrawn).
    pub fn add_triangle(&mut self, t: &Triangle) {
        self.rasterise(t, false);
    }

    /// [`Self::add_triangle`] for an open surface: casts whichever side faces the sun.
    pub fn add_two_sided(&mut self, t: &Triangle) {
        self.rasterise(t, true);
    }

    fn rasterise(&mut self, t: &Triangle, two_sided: bool) {
        let n = self.n as f64;
        let s = t.v.map(|p| {
            let (x, y) = self.to_map(p);
            (x, y, p.z)
        });
        let (ax, ay) = (s[1].0 - s[0].0, s[1].1 - s[0].1);
        let (bx, by) = (s[2].0 - s[0].0, s[2].1 - s[0].1);
        let area = ax * by - ay * bx;
        // Projected counter-clockwise: the triangle faces the sun.
        if area < 1e-9 && !(two_sided && area < -1e-9) {
            return; // Turned away from the sun, or edge-on to it.
        }
        let min_x = s[0].0.min(s[1].0).min(s[2].0);
        let max_x = s[0].0.max(s[1].0).max(s[2].0);
        let min_y = s[0].1.min(s[1].1).min(s[2].1);
        let max_y = s[0].1.max(s[1].1).max(s[2].1);
        // Texel centres (i + 0.5) inside the box.
        if max_x < 0.5 || max_y < 0.5 || min_x > n - 0.5 || min_y > n - 0.5 {
            return;
        }
        let i0 = ceil_i(min_x - 0.5).max(0);
        let i1 = floor_i(max_x - 0.5).min(self.n as i64 - 1);
        let j0 = ceil_i(min_y - 0.5).max(0);
        let j1 = floor_i(max_y - 0.5).min(self.n as i64 - 1);
        if i0 > i1 || j0 > j1 {
            return;
        }
        // Height plane z = z0 + gx (x - x0) + gy (y - y0).
        let (az, bz) = (s[1].2 - s[0].2, s[2].2 - s[0].2);
        let inv = 1.0 / area;
        let gx = (az * by - bz * ay) * inv;
        let gy = (ax * bz - bx * az) * inv;
        // Edges as a x + b y + c >= 0 inside, whatever the winding. An edge with a != 0
        // bounds each row's span: x >= m y + q (a > 0) or x <= m y + q (a < 0); one with
        // a = 0 bounds the rows.
        let sign = if area > 0.0 { 1.0 } else { -1.0 };
        let mut lower = [(0.0, f64::NEG_INFINITY); 3];
        let mut upper = [(0.0, f64::INFINITY); 3];
        let (mut y_lo, mut y_hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (k, (p, q)) in [(0, 1), (1, 2), (2, 0)].into_iter().enumerate() {
            let (p, q) = (s[p], s[q]);
            let a = -(q.1 - p.1) * sign;
            let b = (q.0 - p.0) * sign;
            let c = -(a * p.0 + b * p.1);
            if a > 0.0 {
                lower[k] = (-b / a, -c / a);
            } else if a < 0.0 {
                upper[k] = (-b / a, -c / a);
            } else if b > 0.0 {
                y_lo = -c / b;
            } else if b < 0.0 {
                y_hi = -c / b;
            }
        }
        let j0 = j0.max(ceil_i(y_lo - 0.5).max(j0));
        let j1 = j1.min(floor_i(y_hi - 0.5).min(j1));
        // Highest z the triangle reaches: interpolation at texel centres just outside an
        // edge's exact crossing cannot extrapolate beyond it.
        let z_max = s[0].2.max(s[1].2).max(s[2].2) as f32;
        let n = self.n;
        let at = |(m, q): (f64, f64), y: f64| m * y + q;
        for j in j0..=j1 {
            let y = j as f64 + 0.5;
            let lo = at(lower[0], y).max(at(lower[1], y)).max(at(lower[2], y));
            let hi = at(upper[0], y).min(at(upper[1], y)).min(at(upper[2], y));
            let ia = ceil_i(lo.max(min_x) - 0.5).max(i0);
            let ib = floor_i(hi.min(max_x) - 0.5).min(i1);
            if ia > ib {
                continue;
            }
            let row = &mut self.top[j as usize * n..(j as usize + 1) * n];
            let z_row = s[0].2 + gy * (y - s[0].1) + gx * (0.5 - s[0].0);
            for (i, cell) in row[ia as usize..=ib as usize].iter_mut().enumerate() {
                let z = ((z_row + gx * (ia + i as i64) as f64) as f32).min(z_max);
                if z > *cell {
                    *cell = z;
                }
            }
        }
    }

    pub fn add_triangles<'a>(&mut self, triangles: impl IntoIterator<Item = &'a Triangle>) {
        for t in triangles {
            self.add_triangle(t);
        }
    }

    /// Adds the static scene's triangles that may shadow the map: those in the culling cells
    /// that meet [`Self::caster_bounds`] for the scene's tallest point, widened by how far a
    /// triangle reaches from the centroid that buckets it.
    fn add_scene(&mut self, scene: &StaticScene, extent: &SceneExtent) {
        let r = self.caster_bounds(extent.max_z);
        let cell = super::CULL_CELL_M;
        let clamp = |v: f64, len: usize| (v.max(0.0) as usize).min(len - 1);
        let grow = extent.reach;
        let x0 = clamp((r.min.x - grow - scene.origin.x) / cell, scene.width);
        let x1 = clamp((r.max.x + grow - scene.origin.x) / cell, scene.width);
        let y0 = clamp((r.min.y - grow - scene.origin.y) / cell, scene.height);
        let y1 = clamp((r.max.y + grow - scene.origin.y) / cell, scene.height);
        for y in y0..=y1 {
            for x in x0..=x1 {
                for &i in &scene.cells[y * scene.width + x] {
                    self.add_triangle(&scene.mesh.triangles[i as usize]);
                }
            }
        }
    }

    /// How much sun reaches `p` on a surface with unit `normal`: 1 fully lit, 0 in shadow,
    /// between on a shadow's edge (2x2 percentage-closer filtering). Surfaces facing away
    /// from the sun get 0; points outside the map get 1.
    pub fn light(&self, p: Vec3, normal: Vec3) -> f32 {
        let facing = normal.dot(self.sun);
        if facing <= 0.0 {
            return 0.0;
        }
        let (x, y) = self.to_map(p);
        let n = self.n as f64;
        if !(x > 0.0 && y > 0.0 && x < n && y < n) {
            return 1.0;
        }
        // Slope-scaled bias: how fast the receiver's height changes across a texel of the
        // map (0 on the ground, tan(elevation) on a wall facing the sun).
        let limit = if normal.z >= 0.9999 {
            p.z + BIAS_M
        } else {
            let horizontal = (normal.x * normal.x + normal.y * normal.y).sqrt();
            let gradient = (horizontal * self.sun.z / facing.max(0.05)).min(20.0);
            p.z + BIAS_M + SLOPE_BIAS * self.texel * gradient
        } as f32;
        // Bilinear weights between the four texel centres around (x, y).
        let (fx, fy) = (x - 0.5, y - 0.5);
        let (ix, iy) = (floor_i(fx), floor_i(fy));
        let (tx, ty) = ((fx - ix as f64) as f32, (fy - iy as f64) as f32);
        let last = self.n as i64 - 1;
        let (xa, xb) = (ix.clamp(0, last) as usize, (ix + 1).clamp(0, last) as usize);
        let (ya, yb) = (iy.clamp(0, last) as usize, (iy + 1).clamp(0, last) as usize);
        let lit = |xi: usize, yi: usize| (self.top[yi * self.n + xi] <= limit) as u8 as f32;
        let top = lit(xa, ya) + (lit(xb, ya) - lit(xa, ya)) * tx;
        let bottom = lit(xa, yb) + (lit(xb, yb) - lit(xa, yb)) * tx;
        let pcf = top + (bottom - top) * ty;
        // Fade out near the border.
        let edge = x.min(y).min(n - x).min(n - y) * self.texel;
        if edge < FADE_M {
            let k = (edge / FADE_M) as f32;
            1.0 + (pcf - 1.0) * k
        } else {
            pcf
        }
    }
}

/// How tall the static scene is and how far its triangles reach from their centroids.
#[derive(Clone, Copy, Debug)]
struct SceneExtent {
    max_z: f64,
    reach: f64,
}

impl SceneExtent {
    fn of(scene: &StaticScene) -> Self {
        let (mut max_z, mut reach) = (0.0f64, 0.0f64);
        for t in &scene.mesh.triangles {
            let c = (t.v[0] + t.v[1] + t.v[2]) * (1.0 / 3.0);
            for v in t.v {
                max_z = max_z.max(v.z);
                reach = reach.max(v.xy().distance(c.xy()));
            }
        }
        Self { max_z, reach }
    }
}

/// Grid on which cached static maps are centred, metres.
const SNAP_M: f64 = 8.0;
/// Static maps kept (1 MB each): threads rendering different places or episodes with
/// different suns may share a renderer.
const CACHE_ENTRIES: usize = 8;

type CacheKey = (i64, i64, [u64; 3]);

/// The static scene's shadow maps, cached by sun and by centre (snapped to an 8 m grid), so
/// that a frame copies one and only rasterises what moves. What a frame gets depends only
/// on the scene, the sun, the camera and the moving triangles, never on what was cached
/// before, so frames stay bit-identical whatever order they are rendered in.
#[derive(Debug)]
pub struct ShadowCache {
    extent: SceneExtent,
    maps: std::sync::Mutex<Vec<(CacheKey, std::sync::Arc<ShadowMap>)>>,
}

impl ShadowCache {
    pub fn new(scene: &StaticScene) -> Self {
        Self {
            extent: SceneExtent::of(scene),
            maps: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// The shadow map for a frame seen by `cam` under `sun`: the static scene's casters and
    /// `dynamic` (the frame's moving things). `None` when the sun is too low to cast.
    pub fn frame_map<'a>(
        &self,
        scene: &StaticScene,
        sun: Vec3,
        cam: &Camera,
        dynamic: impl IntoIterator<Item = &'a Triangle>,
    ) -> Option<ShadowMap> {
        if !sun_casts_shadows(sun) {
            return None;
        }
        let want = ShadowMap::center_for(cam, DEFAULT_HALF_EXTENT_M);
        let (gx, gy) = (
            floor_i(want.x / SNAP_M + 0.5),
            floor_i(want.y / SNAP_M + 0.5),
        );
        let key = (gx, gy, [sun.x.to_bits(), sun.y.to_bits(), sun.z.to_bits()]);
        let cached = {
            let mut maps = self.maps.lock().unwrap_or_else(|e| e.into_inner());
            let hit = maps.iter().position(|(k, _)| *k == key);
            hit.map(|i| {
                let entry = maps.remove(i);
                let map = std::sync::Arc::clone(&entry.1);
                maps.insert(0, entry);
                map
            })
        };
        let base = match cached {
            Some(m) => m,
            None => {
                let center = Vec2::new(gx as f64 * SNAP_M, gy as f64 * SNAP_M);
                let mut m = ShadowMap::new(sun, center, DEFAULT_HALF_EXTENT_M, DEFAULT_RESOLUTION)?;
                m.add_scene(scene, &self.extent);
                let m = std::sync::Arc::new(m);
                let mut maps = self.maps.lock().unwrap_or_else(|e| e.into_inner());
                if !maps.iter().any(|(k, _)| *k == key) {
                    maps.insert(0, (key, std::sync::Arc::clone(&m)));
                    maps.truncate(CACHE_ENTRIES);
                }
                m
            }
        };
        let mut map = (*base).clone();
        map.add_triangles(dynamic);
        Some(map)
    }
}

/// Floor and ceiling to integers without a libm call (exact for |x| < 2^53).
fn floor_i(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x { t - 1 } else { t }
}

fn ceil_i(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) < x { t + 1 } else { t }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{Material, Mesh, Surface};
    use wayguard_core::labels::id;
    use wayguard_core::math::{cos, sin};

    fn sun_at(elevation_deg: f64, azimuth_deg: f64) -> Vec3 {
        let (e, a) = (elevation_deg.to_radians(), azimuth_deg.to_radians());
        Vec3::new(cos(e) * cos(a), cos(e) * sin(a), sin(e))
    }

    fn cube_map(sun: Vec3) -> ShadowMap {
        let mut mesh = Mesh::default();
        let s = mesh.add_surface(Surface {
            label: id::WALL,
            instance: None,
            material: Material::plain([0.5; 3]),
        });
        // A 1 m cube standing on the ground at the origin.
        mesh.cuboid(Vec3::new(0.0, 0.0, 0.5), Vec3::new(0.5, 0.5, 0.5), 0.0, s);
        let mut map = ShadowMap::new(sun, Vec2::new(3.0, -2.0), 20.0, 512).unwrap();
        map.add_triangles(&mesh.triangles);
        map
    }

    const UP: Vec3 = Vec3 {
        x: 0.0,
        y: 0.0,
        z: 1.0,
    };

    #[test]
    fn a_cube_shadows_the_ground_behind_it_and_not_in_front() {
        let map = cube_map(sun_at(45.0, 0.0));
        // The sun is at +x, 45 degrees up: the shadow reaches 1 m beyond the cube's -x face.
        assert_eq!(map.light(Vec3::new(-0.9, 0.0, 0.0), UP), 0.0);
        assert_eq!(map.light(Vec3::new(-1.3, 0.2, 0.0), UP), 0.0);
        assert_eq!(map.light(Vec3::new(-1.0, -0.3, 0.0), UP), 0.0);
        // Sun side, beside, far away, and beyond the end of the shadow.
        assert_eq!(map.light(Vec3::new(1.5, 0.0, 0.0), UP), 1.0);
        assert_eq!(map.light(Vec3::new(-1.0, 1.5, 0.0), UP), 1.0);
        assert_eq!(map.light(Vec3::new(12.0, -9.0, 0.0), UP), 1.0);
        assert_eq!(map.light(Vec3::new(-2.0, 0.0, 0.0), UP), 1.0);
        // Outside the map.
        assert_eq!(map.light(Vec3::new(300.0, 0.0, 0.0), UP), 1.0);
        // The top face and the face towards the sun are lit, the far face is dark.
        assert_eq!(map.light(Vec3::new(0.1, 0.2, 1.0), UP), 1.0);
        assert_eq!(map.light(Vec3::new(-0.4, -0.4, 1.0), UP), 1.0);
        let east = Vec3::new(1.0, 0.0, 0.0);
        assert_eq!(map.light(Vec3::new(0.5, 0.1, 0.5), east), 1.0);
        assert_eq!(map.light(Vec3::new(0.5, -0.3, 0.15), east), 1.0);
        assert_eq!(map.light(Vec3::new(-0.5, 0.0, 0.5), -east), 0.0);
        // A side face parallel to the sun's azimuth, facing +y: lit from 45 degrees.
        let north = Vec3::new(0.0, 1.0, 0.0);
        assert_eq!(map.light(Vec3::new(0.0, 0.5, 0.5), north), 0.0, "grazing");
    }

    #[test]
    fn shadows_follow_the_sun_and_soften_at_their_edge() {
        // Sun from the north-west at 30 degrees: the shadow falls south-east, 1.73 m long.
        let sun = sun_at(30.0, 135.0);
        let map = cube_map(sun);
        let away = Vec2::new(-sun.x, -sun.y).normalized();
        let at = |d: f64| {
            let q = away * d;
            map.light(Vec3::new(q.x, q.y, 0.0), UP)
        };
        assert_eq!(at(1.2), 0.0);
        assert_eq!(at(2.0), 0.0);
        assert_eq!(at(3.5), 1.0);
        assert_eq!(at(-1.5), 1.0);
        // Across the shadow's end the light rises through partial values.
        let samples: Vec<f32> = (0..80).map(|k| at(2.0 + k as f64 * 0.02)).collect();
        assert!(samples.windows(2).all(|w| w[1] >= w[0] - 1e-6));
        assert!(samples.iter().any(|&l| l > 0.05 && l < 0.95));
    }

    #[test]
    fn a_taller_box_shadows_a_lower_one() {
        let mut mesh = Mesh::default();
        let s = mesh.add_surface(Surface {
            label: id::WALL,
            instance: None,
            material: Material::plain([0.5; 3]),
        });
        // A 6 m tower with the sun behind it at 45 degrees, and a 1 m box 3 m down-sun.
        mesh.cuboid(Vec3::new(0.0, 0.0, 3.0), Vec3::new(1.0, 1.0, 3.0), 0.0, s);
        mesh.cuboid(Vec3::new(-3.0, 0.0, 0.5), Vec3::new(0.5, 0.5, 0.5), 0.0, s);
        let mut map = ShadowMap::new(sun_at(45.0, 0.0), Vec2::ZERO, 20.0, 512).unwrap();
        map.add_triangles(&mesh.triangles);
        assert_eq!(map.light(Vec3::new(-3.0, 0.0, 1.0), UP), 0.0);
        assert_eq!(map.light(Vec3::new(-3.0, 0.0, 1.0), UP), 0.0);
        // The tower's own roof is lit.
        assert_eq!(map.light(Vec3::new(0.0, 0.0, 6.0), UP), 1.0);
    }

    #[test]
    fn a_low_sun_gives_no_map_and_the_border_fades() {
        assert!(ShadowMap::new(sun_at(4.0, 10.0), Vec2::ZERO, 60.0, 512).is_none());
        assert!(ShadowMap::new(sun_at(-20.0, 10.0), Vec2::ZERO, 60.0, 512).is_none());
        assert!(ShadowMap::new(sun_at(6.0, 10.0), Vec2::ZERO, 60.0, 512).is_some());
        // A wall across the whole map, its shadow running to the border.
        let mut mesh = Mesh::default();
        let s = mesh.add_surface(Surface {
            label: id::WALL,
            instance: None,
            material: Material::plain([0.5; 3]),
        });
        mesh.cuboid(Vec3::new(0.0, 0.0, 5.0), Vec3::new(0.2, 100.0, 5.0), 0.0, s);
        let mut map = ShadowMap::new(sun_at(45.0, 0.0), Vec2::ZERO, 60.0, 512).unwrap();
        map.add_triangles(&mesh.triangles);
        assert_eq!(map.light(Vec3::new(-2.0, 0.0, 0.0), UP), 0.0);
        let near_edge = map.light(Vec3::new(-2.0, 58.0, 0.0), UP);
        assert!(near_edge > 0.5 && near_edge < 1.0, "{near_edge}");
    }

    #[test]
    fn casters_beyond_the_map_shadow_into_it() {
        let mut mesh = Mesh::default();
        let s = mesh.add_surface(Surface {
            label: id::WALL,
            instance: None,
            material: Material::plain([0.5; 3]),
        });
        // A 20 m tower 5 m beyond the map's +x edge, the sun low in the east.
        mesh.cuboid(
            Vec3::new(25.0, 0.0, 10.0),
            Vec3::new(2.0, 2.0, 10.0),
            0.0,
            s,
        );
        let mut map = ShadowMap::new(sun_at(20.0, 0.0), Vec2::ZERO, 20.0, 256).unwrap();
        assert!(map.caster_bounds(20.0).contains(Vec2::new(25.0, 0.0)));
        map.add_triangles(&mesh.triangles);
        assert_eq!(map.light(Vec3::new(0.0, 0.0, 0.0), UP), 0.0);
        assert_eq!(map.light(Vec3::new(0.0, 5.0, 0.0), UP), 1.0);
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::Renderer;
    use std::sync::Arc;
    use std::time::Instant;
    use wayguard_core::camera::{CameraPose, Intrinsics};
    use wayguard_core::math::{cos, sin};
    use wayguard_sim::episode::Env;
    use wayguard_sim::scenario::Scenario;

    /// Build cost of the static scene's maps in a real town, walking a camera along the
    /// ego's heading (run with `--ignored --nocapture`); cached and fresh maps agree.
    #[test]
    #[ignore]
    fn build_cost() {
        let sc = Scenario::load("signalized-crossing", None).unwrap();
        let mut env = Env::new(sc).unwrap();
        env.reset(3).unwrap();
        let renderer = Renderer::new(Arc::clone(env.town()));
        let cache = ShadowCache::new(&renderer.scene);
        let ego = env.world().unwrap().ego;
        println!(
            "static triangles {}, extent {:?}",
            renderer.scene.mesh.triangles.len(),
            cache.extent
        );
        for el in [60.0f64, 30.0, 10.0, 6.0] {
            let (e, a) = (el.to_radians(), 0.7f64);
            let sun = Vec3::new(cos(e) * cos(a), cos(e) * sin(a), sin(e));
            let (mut cached, mut fresh) = (0.0, 0.0);
            let frames = 100;
            for k in 0..frames {
                let pose = CameraPose {
                    position: Vec3::from_xy(
                        ego.pos + Vec2::from_angle(ego.heading) * (0.5 * k as f64),
                        1.6,
                    ),
                    yaw: ego.heading + 0.01 * k as f64,
                    pitch: -0.1,
                };
                let cam = Camera::new(pose, Intrinsics::from_fov(256, 130, 1.5));
                let start = Instant::now();
                let map = cache.frame_map(&renderer.scene, sun, &cam, std::iter::empty());
                cached += start.elapsed().as_secs_f64();
                let start = Instant::now();
                let other = ShadowCache::new(&renderer.scene);
                let again = other.frame_map(&renderer.scene, sun, &cam, std::iter::empty());
                fresh += start.elapsed().as_secs_f64();
                assert_eq!(map.unwrap().top, again.unwrap().top);
            }
            println!(
                "elevation {el}: {:.3} ms a frame cached, {:.3} ms fresh",
                1e3 * cached / frames as f64,
                1e3 * fresh / frames as f64,
            );
        }
    }
}
