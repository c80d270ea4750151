//! Triangle meshes with per-triangle surfaces (Cityscapes label, instance, material), and the
//! builders that turn the world's things into meshes.

use wayguard_core::math::{Vec2, Vec3, cos, sin};

/// How a surface is textured by the shader (procedurally, from world coordinates).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Texture {
    /// Uniform colour.
    Plain,
    /// Fine grain (asphalt, concrete, paint wear).
    Grain,
    /// Building facade with a grid of windows; `style` varies window size and spacing.
    Facade { style: u8 },
    /// Leafy noise.
    Foliage,
    /// Glass: dark, reflective.
    Glass,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Linear RGB in [0, 1].
    pub albedo: [f32; 3],
    pub texture: Texture,
    /// Light the surface emits itself, 0 for none (lit lamps, headlights), in [0, 1].
    pub emissive: f32,
}

impl Material {
    pub const fn plain(albedo: [f32; 3]) -> Self {
        Self {
            albedo,
            texture: Texture::Plain,
            emissive: 0.0,
        }
    }
}

/// What a triangle is: its Cityscapes label id, its instance number for thing classes (the
/// instance image stores `label * 1000 + k`), and how it looks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    pub label: u8,
    pub instance: Option<u32>,
    pub material: Material,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triangle {
    /// World-frame vertices (x east, y north, z up), counter-clockwise seen from outside.
    pub v: [Vec3; 3],
    /// Index into [`Mesh::surfaces`].
    pub surface: u32,
}

#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub triangles: Vec<Triangle>,
    pub surfaces: Vec<Surface>,
}

impl Mesh {
    pub fn add_surface(&mut self, s: Surface) -> u32 {
        self.surfaces.push(s);
        (self.surfaces.len() - 1) as u32
    }

    pub fn push(&mut self, v: [Vec3; 3], surface: u32) {
        self.triangles.push(Triangle { v, surface });
    }

    /// Two triangles for the quad a-b-c-d (counter-clockwise seen from outside).
    pub fn quad(&mut self, a: Vec3, b: Vec3, c: Vec3, d: Vec3, surface: u32) {
        self.push([a, b, c], surface);
        self.push([a, c, d], surface);
    }

    /// A box: centre, half-extents along its own axes, rotated by `yaw` about z.
    pub fn cuboid(&mut self, center: Vec3, half: Vec3, yaw: f64, surface: u32) {
        let (c, s) = (cos(yaw), sin(yaw));
        let corner = |sx: f64, sy: f64, sz: f64| {
            let (lx, ly) = (sx * half.x, sy * half.y);
            Vec3::new(
                center.x + c * lx - s * ly,
                center.y + s * lx + c * ly,
                center.z + sz * half.z,
            )
        };
        let p = [
            corner(-1.0, -1.0, -1.0),
            corner(1.0, -1.0, -1.0),
            corner(1.0, 1.0, -1.0),
            corner(-1.0, 1.0, -1.0),
            corner(-1.0, -1.0, 1.0),
            corner(1.0, -1.0, 1.0),
            corner(1.0, 1.0, 1.0),
            corner(-1.0, 1.0, 1.0),
        ];
        self.quad(p[4], p[5], p[6], p[7], surface); // top
        self.quad(p[0], p[3], p[2], p[1], surface); // bottom
        self.quad(p[0], p[1], p[5], p[4], surface); // -y side
        self.quad(p[1], p[2], p[6], p[5], surface); // +x side
        self.quad(p[2], p[3], p[7], p[6], surface); // +y side
        self.quad(p[3], p[0], p[4], p[7], surface); // -x side
    }

    /// A vertical n-sided prism (a cylinder for poles and trunks) from `z0` to `z1`.
    pub fn prism(
        &mut self,
        center: Vec2,
        radius: f64,
        z0: f64,
        z1: f64,
        sides: usize,
        surface: u32,
    ) {
        let ring: Vec<Vec2> = (0..sides)
            .map(|k| {
                let a = 2.0 * wayguard_core::math::PI * k as f64 / sides as f64;
                center + Vec2::new(cos(a), sin(a)) * radius
            })
            .collect();
        for k in 0..sides {
            let (a, b) = (ring[k], ring[(k + 1) % sides]);
            self.quad(
                Vec3::from_xy(a, z0),
                Vec3::from_xy(b, z0),
                Vec3::from_xy(b, z1),
                Vec3::from_xy(a, z1),
                surface,
            );
            self.push(
                [
                    Vec3::from_xy(center, z1),
                    Vec3::from_xy(a, z1),
                    Vec3::from_xy(b, z1),
                ],
                surface,
            );
        }
    }
}
