//! Mesh builders for the things standing in the world: vehicles and their riders, people,
//! buildings, street furniture and traffic lights, appended to a [`Mesh`] in the world frame.
//!
//! Every part is a box or a closed prism built in the thing's local frame (x along its
//! heading, y to its left, z up from its base) and moved into the world with `math`'s `sin`
//! and `cos` only, so a mesh is bit-identical on every platform.
//!
//! Labels follow the Cityscapes annotation rules, so that the ground truth the camera renders
//! matches what a model trained on Cityscapes is scored against:
//! - Windows, wheels and lamps are part of their vehicle (same label, same instance): a
//!   Cityscapes vehicle mask is the vehicle's whole outline, glass included.
//! - A person on a bicycle or motorcycle is `rider` with an instance of its own; the
//!   two-wheeler keeps its own label and instance.
//! - Tree trunks are `vegetation`, not `pole`: Cityscapes' vegetation is the whole tree.
//! - Benches are `static` (void): Cityscapes has no bench class and files street furniture
//!   that fits no other class there; it is ignored in evaluation.
//! - A street light's lamp is `pole` (Cityscapes lets small things mounted on a pole take
//!   the pole's label), a sign's panel `traffic sign` and its post `pole`, a signal head's
//!   housing and lamps `traffic light`.
//!
//! Thing classes carry the caller's instance number; stuff classes carry none.

use super::mesh::{Material, Mesh, Surface, Texture};
use wayguard_core::labels::id;
use wayguard_core::math::{PI, Vec2, Vec3, cos, sin};
use wayguard_sim::geom::Obb;
use wayguard_sim::town::{Obstacle, ObstacleKind, Shape};
use wayguard_sim::traffic::{ParkedVehicle, VehicleKind};

type Rgb = [f32; 3];

const X: Vec3 = Vec3::new(1.0, 0.0, 0.0);
const Y: Vec3 = Vec3::new(0.0, 1.0, 0.0);
const Z: Vec3 = Vec3::new(0.0, 0.0, 1.0);

/// The state of one signal head, as its lamps show it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LampState {
    Red,
    Yellow,
    Green,
    Off,
}

// ---------------------------------------------------------------------------------------------
// Materials and palettes (linear RGB)

const GLASS: Material = Material {
    albedo: [0.02, 0.03, 0.035],
    texture: Texture::Glass,
    emissive: 0.0,
};
const RUBBER: Material = Material::plain([0.015, 0.015, 0.015]);
const DARK_METAL: Material = Material {
    albedo: [0.04, 0.04, 0.045],
    texture: Texture::Grain,
    emissive: 0.0,
};
const POLE_METAL: Material = Material {
    albedo: [0.16, 0.16, 0.17],
    texture: Texture::Grain,
    emissive: 0.0,
};

const VEHICLE_LAMP_GLOW: f32 = 0.9;
const HEADLIGHT_LIT: Rgb = [1.0, 0.95, 0.8];
const HEADLIGHT_DARK: Rgb = [0.45, 0.45, 0.42];
const TAIL_LIT: Rgb = [1.0, 0.04, 0.02];
const TAIL_DARK: Rgb = [0.25, 0.02, 0.015];

const CAR_PAINT: [Rgb; 10] = [
    [0.80, 0.80, 0.78],  // white
    [0.45, 0.46, 0.48],  // silver
    [0.03, 0.03, 0.035], // black
    [0.14, 0.14, 0.15],  // dark grey
    [0.02, 0.05, 0.20],  // dark blue
    [0.05, 0.18, 0.50],  // blue
    [0.45, 0.02, 0.02],  // red
    [0.04, 0.12, 0.06],  // green
    [0.50, 0.40, 0.25],  // beige
    [0.60, 0.28, 0.02],  // orange
];
const TRUCK_CAB: [Rgb; 5] = [
    [0.78, 0.78, 0.76],
    [0.45, 0.03, 0.02],
    [0.04, 0.12, 0.40],
    [0.12, 0.12, 0.13],
    [0.70, 0.50, 0.02],
];
const TRUCK_CARGO: [Rgb; 5] = [
    [0.75, 0.75, 0.73],
    [0.45, 0.45, 0.44],
    [0.10, 0.20, 0.45],
    [0.65, 0.48, 0.05],
    [0.05, 0.20, 0.08],
];
const BUS_PAINT: [Rgb; 5] = [
    [0.55, 0.02, 0.02],
    [0.70, 0.50, 0.02],
    [0.75, 0.75, 0.72],
    [0.05, 0.25, 0.10],
    [0.05, 0.15, 0.45],
];
const TWO_WHEELER_PAINT: [Rgb; 7] = [
    [0.03, 0.03, 0.03],
    [0.45, 0.02, 0.02],
    [0.04, 0.12, 0.45],
    [0.45, 0.46, 0.48],
    [0.05, 0.25, 0.06],
    [0.75, 0.75, 0.73],
    [0.60, 0.28, 0.02],
];

const CLOTHES_TOP: [Rgb; 10] = [
    [0.02, 0.02, 0.025], // black
    [0.60, 0.60, 0.60],  // white
    [0.02, 0.05, 0.20],  // navy
    [0.35, 0.02, 0.03],  // maroon
    [0.03, 0.10, 0.04],  // dark green
    [0.15, 0.15, 0.15],  // grey
    [0.60, 0.35, 0.05],  // mustard
    [0.08, 0.20, 0.45],  // blue
    [0.45, 0.12, 0.20],  // pink
    [0.25, 0.15, 0.08],  // brown
];
const CLOTHES_BOTTOM: [Rgb; 6] = [
    [0.02, 0.03, 0.08], // dark denim
    [0.06, 0.10, 0.22], // denim
    [0.02, 0.02, 0.02], // black
    [0.20, 0.17, 0.12], // khaki
    [0.12, 0.12, 0.12], // grey
    [0.30, 0.25, 0.18], // beige
];
const SKIN: [Rgb; 5] = [
    [0.75, 0.45, 0.32],
    [0.55, 0.32, 0.20],
    [0.42, 0.24, 0.14],
    [0.25, 0.13, 0.07],
    [0.12, 0.06, 0.035],
];
const HAIR: [Rgb; 5] = [
    [0.01, 0.008, 0.006],
    [0.04, 0.02, 0.01],
    [0.10, 0.05, 0.02],
    [0.45, 0.32, 0.15],
    [0.35, 0.35, 0.33],
];
const HELMET: [Rgb; 5] = [
    [0.02, 0.02, 0.02],
    [0.75, 0.75, 0.75],
    [0.45, 0.02, 0.02],
    [0.04, 0.12, 0.45],
    [0.45, 0.46, 0.48],
];

const BUILDING_WALLS: [Rgb; 8] = [
    [0.26, 0.07, 0.04], // brick
    [0.38, 0.14, 0.08], // light brick
    [0.62, 0.55, 0.40], // cream plaster
    [0.45, 0.50, 0.55], // grey-blue plaster
    [0.33, 0.33, 0.31], // concrete
    [0.48, 0.47, 0.44], // light concrete
    [0.06, 0.06, 0.07], // dark cladding
    [0.10, 0.07, 0.05], // dark brown
];
/// Flat roofs are tar and gravel, darker than the walls.
const ROOF_SHADE: f32 = 0.6;
const WALLS: [Rgb; 4] = [
    [0.33, 0.33, 0.31],
    [0.26, 0.07, 0.04],
    [0.62, 0.55, 0.40],
    [0.15, 0.14, 0.13],
];
const FENCE_METAL: [Rgb; 4] = [
    [0.02, 0.06, 0.03],
    [0.02, 0.02, 0.02],
    [0.20, 0.20, 0.21],
    [0.60, 0.60, 0.58],
];
const SIGN_PANEL: [Rgb; 3] = [[0.55, 0.02, 0.02], [0.02, 0.08, 0.45], [0.75, 0.75, 0.75]];
const BOLLARD: [Rgb; 3] = [[0.08, 0.08, 0.08], [0.02, 0.02, 0.02], [0.30, 0.30, 0.31]];
const BOLLARD_BAND: Rgb = [0.70, 0.70, 0.70];
const BARK: Rgb = [0.12, 0.07, 0.04];
const FOLIAGE: [Rgb; 4] = [
    [0.04, 0.12, 0.02],
    [0.06, 0.16, 0.03],
    [0.03, 0.09, 0.03],
    [0.10, 0.16, 0.02],
];
const BENCH_WOOD: [Rgb; 3] = [[0.22, 0.10, 0.04], [0.03, 0.10, 0.04], [0.30, 0.18, 0.08]];

/// Salts that make a thing's colours independent of each other although all come from one
/// `style` number (a red shirt must not always come with black trousers).
const SALT_TOP: u32 = 1;
const SALT_BOTTOM: u32 = 2;
const SALT_SKIN: u32 = 3;
const SALT_HAIR: u32 = 4;
const SALT_CARGO: u32 = 5;
const SALT_WALL: u32 = 6;

/// The thing's main colour: consecutive styles get different colours.
fn palette<T: Copy>(options: &[T], style: u32) -> T {
    options[style as usize % options.len()]
}

/// A secondary colour, decorrelated from the main one by hashing the style with a salt.
fn pick<T: Copy>(options: &[T], style: u32, salt: u32) -> T {
    let mut h = style.wrapping_mul(0x9E37_79B9) ^ salt.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    options[h as usize % options.len()]
}

fn paint(albedo: Rgb) -> Material {
    Material {
        albedo,
        texture: Texture::Grain,
        emissive: 0.0,
    }
}

fn lamp(lit: bool, lit_albedo: Rgb, dark_albedo: Rgb, glow: f32) -> Material {
    if lit {
        Material {
            albedo: lit_albedo,
            texture: Texture::Plain,
            emissive: glow,
        }
    } else {
        Material::plain(dark_albedo)
    }
}

fn thing_surface(mesh: &mut Mesh, label: u8, instance: u32, material: Material) -> u32 {
    mesh.add_surface(Surface {
        label,
        instance: Some(instance),
        material,
    })
}

fn stuff_surface(mesh: &mut Mesh, label: u8, material: Material) -> u32 {
    mesh.add_surface(Surface {
        label,
        instance: None,
        material,
    })
}

// ---------------------------------------------------------------------------------------------
// Geometry helpers

/// A thing's local frame: x along its heading, y to its left, z up from its base.
#[derive(Clone, Copy, Debug)]
struct LocalAxes {
    origin: Vec2,
    base_z: f64,
    x: Vec2,
    y: Vec2,
}

/// A horizontal rectangle in a local frame, one end of a tapered box.
#[derive(Clone, Copy, Debug)]
struct Section {
    back: f64,
    front: f64,
    half_width: f64,
    z: f64,
}

impl LocalAxes {
    fn new(origin: Vec2, heading: f64, base_z: f64) -> Self {
        let x = Vec2::from_angle(heading);
        Self {
            origin,
            base_z,
            x,
            y: x.perp(),
        }
    }

    /// Local to world.
    fn point(&self, l: Vec3) -> Vec3 {
        Vec3::from_xy(self.origin + self.x * l.x + self.y * l.y, self.base_z + l.z)
    }

    fn dir(&self, l: Vec3) -> Vec3 {
        let d = self.x * l.x + self.y * l.y;
        Vec3::new(d.x, d.y, l.z)
    }

    /// A box aligned with the frame, from corner `lo` to corner `hi`.
    fn block(&self, mesh: &mut Mesh, lo: Vec3, hi: Vec3, s: u32) {
        let c = |x: f64, y: f64, z: f64| self.point(Vec3::new(x, y, z));
        hexahedron(
            mesh,
            [
                c(lo.x, lo.y, lo.z),
                c(hi.x, lo.y, lo.z),
                c(hi.x, hi.y, lo.z),
                c(lo.x, hi.y, lo.z),
                c(lo.x, lo.y, hi.z),
                c(hi.x, lo.y, hi.z),
                c(hi.x, hi.y, hi.z),
                c(lo.x, hi.y, hi.z),
            ],
            s,
        );
    }

    /// The block and its mirror image across the frame's x-z plane (lamps, windows and
    /// wheels come in left-right pairs). `lo`, `hi` describe the left (+y) one.
    fn block_pair(&self, mesh: &mut Mesh, lo: Vec3, hi: Vec3, s: u32) {
        self.block(mesh, lo, hi, s);
        self.block(
            mesh,
            Vec3::new(lo.x, -hi.y, lo.z),
            Vec3::new(hi.x, -lo.y, hi.z),
            s,
        );
    }

    /// A box whose top is a different (smaller) rectangle than its bottom: a car cabin with
    /// raked windscreen and rear window.
    fn tapered(&self, mesh: &mut Mesh, bottom: Section, top: Section, s: u32) {
        let c = |q: Section, x: f64, y: f64| self.point(Vec3::new(x, y * q.half_width, q.z));
        let (b, t) = (bottom, top);
        hexahedron(
            mesh,
            [
                c(b, b.back, -1.0),
                c(b, b.front, -1.0),
                c(b, b.front, 1.0),
                c(b, b.back, 1.0),
                c(t, t.back, -1.0),
                c(t, t.front, -1.0),
                c(t, t.front, 1.0),
                c(t, t.back, 1.0),
            ],
            s,
        );
    }

    /// A limb or tube: a box from local point `a` to local point `b`, `half_width` across
    /// the frame's y axis (as far as the segment allows) and `half_depth` across both.
    fn segment(&self, mesh: &mut Mesh, a: Vec3, b: Vec3, half_depth: f64, half_width: f64, s: u32) {
        let axis = b - a;
        let len = axis.norm();
        let u = if len > 0.0 { axis * (1.0 / len) } else { Z };
        // A segment along y (a handlebar) has no width across y; measure it across x then.
        let reference = if u.dot(Y).abs() > 0.9 { X } else { Y };
        let lat = (reference - u * reference.dot(u)).normalized();
        // (n, lat, u) is right-handed, so the corners come in `Mesh::cuboid`'s order and
        // every face winds counter-clockwise seen from outside.
        let n = lat.cross(u);
        let c = |end: Vec3, sx: f64, sy: f64| {
            self.point(end + n * (sx * half_depth) + lat * (sy * half_width))
        };
        hexahedron(
            mesh,
            [
                c(a, -1.0, -1.0),
                c(a, 1.0, -1.0),
                c(a, 1.0, 1.0),
                c(a, -1.0, 1.0),
                c(b, -1.0, -1.0),
                c(b, 1.0, -1.0),
                c(b, 1.0, 1.0),
                c(b, -1.0, 1.0),
            ],
            s,
        );
    }

    /// A wheel: a disc in the frame's x-z plane around the local point `center`, turned by
    /// `phase` so that the polygon visibly rolls.
    fn wheel(
        &self,
        mesh: &mut Mesh,
        center: Vec3,
        radius: f64,
        half_width: f64,
        phase: f64,
        s: u32,
    ) {
        // Rolling forwards turns the top of the wheel towards +x, from z to x: negative
        // about the ring's x-to-z orientation.
        let phase = -phase;
        // A rolling polygon bobs; lowering the hub to put its lowest corner on the ground
        // keeps the vehicle from floating or sinking by up to a few centimetres.
        let lowest = (0..WHEEL_SIDES)
            .map(|k| sin(ring_angle(phase, k, WHEEL_SIDES)))
            .fold(f64::INFINITY, f64::min);
        let hub = Vec3::new(center.x, center.y, center.z - radius * (1.0 + lowest));
        round_slab(
            mesh,
            self.point(hub),
            self.dir(X),
            Z,
            radius,
            half_width,
            WHEEL_SIDES,
            phase,
            s,
        );
    }

    /// A pair of wheels on one axle at local `x`, their outer faces just inside ±`half_width`.
    #[allow(clippy::too_many_arguments)]
    fn axle(
        &self,
        mesh: &mut Mesh,
        x: f64,
        half_width: f64,
        radius: f64,
        tyre_half: f64,
        phase: f64,
        s: u32,
    ) {
        let y = half_width - WHEEL_INSET - tyre_half;
        for side in [1.0, -1.0] {
            self.wheel(
                mesh,
                Vec3::new(x, side * y, radius),
                radius,
                tyre_half,
                phase,
                s,
            );
        }
    }
}

/// A closed prism (vertical column) from `z0` to `z1` in world z; unlike `Mesh::prism` it
/// has a bottom, which one sees from below under tree crowns and heads.
#[allow(clippy::too_many_arguments)]
fn column(
    mesh: &mut Mesh,
    center: Vec2,
    radius: f64,
    z0: f64,
    z1: f64,
    sides: usize,
    phase: f64,
    s: u32,
) {
    let mid = Vec3::from_xy(center, 0.5 * (z0 + z1));
    round_slab(mesh, mid, X, Y, radius, 0.5 * (z1 - z0), sides, phase, s);
}

/// The 12 triangles of a hexahedron with corners in `Mesh::cuboid`'s order (bottom face
/// -y-x, +x, +y, ... then the top face likewise).
fn hexahedron(mesh: &mut Mesh, p: [Vec3; 8], s: u32) {
    mesh.quad(p[4], p[5], p[6], p[7], s);
    mesh.quad(p[0], p[3], p[2], p[1], s);
    mesh.quad(p[0], p[1], p[5], p[4], s);
    mesh.quad(p[1], p[2], p[6], p[5], s);
    mesh.quad(p[2], p[3], p[7], p[6], s);
    mesh.quad(p[3], p[0], p[4], p[7], s);
}

/// A closed n-sided prism around `center`: the polygon of `radius` spans the unit,
/// orthogonal directions `u` (at angle `phase`) and `v`, and is extruded by ±`half_len`
/// along `u × v`. Wheels, lamps, heads, crowns.
#[allow(clippy::too_many_arguments)]
fn round_slab(
    mesh: &mut Mesh,
    center: Vec3,
    u: Vec3,
    v: Vec3,
    radius: f64,
    half_len: f64,
    sides: usize,
    phase: f64,
    s: u32,
) {
    let w = u.cross(v) * half_len;
    let ring: Vec<Vec3> = (0..sides)
        .map(|k| {
            let a = ring_angle(phase, k, sides);
            center + u * (radius * cos(a)) + v * (radius * sin(a))
        })
        .collect();
    for (k, &a) in ring.iter().enumerate() {
        let b = ring[(k + 1) % sides];
        mesh.quad(a - w, b - w, b + w, a + w, s);
    }
    // The ring runs counter-clockwise seen from +w: the +w cap keeps its order, the -w cap
    // reverses it.
    for pair in ring[1..].windows(2) {
        mesh.push([ring[0] + w, pair[0] + w, pair[1] + w], s);
        mesh.push([ring[0] - w, pair[1] - w, pair[0] - w], s);
    }
}

/// Angle of corner `k` of a ring of `sides` corners starting at `phase`.
fn ring_angle(phase: f64, k: usize, sides: usize) -> f64 {
    phase + 2.0 * PI * k as f64 / sides as f64
}

/// The knee of a leg from `hip` to `foot` with the given bone lengths, bent forwards (+x)
/// in the x-z plane; on the hip-foot line when the leg is stretched.
fn knee(hip: Vec3, foot: Vec3, thigh: f64, shin: f64) -> Vec3 {
    let (dx, dz) = (foot.x - hip.x, foot.z - hip.z);
    let d = (dx * dx + dz * dz).sqrt().max(1e-9);
    let (ux, uz) = (dx / d, dz / d);
    let y = 0.5 * (hip.y + foot.y);
    if d >= thigh + shin {
        let a = d * thigh / (thigh + shin);
        return Vec3::new(hip.x + ux * a, y, hip.z + uz * a);
    }
    let a = (thigh * thigh - shin * shin + d * d) / (2.0 * d);
    let h = (thigh * thigh - a * a).max(0.0).sqrt();
    // (-uz, ux) is the hip-foot direction turned towards +x for a leg pointing down.
    Vec3::new(hip.x + ux * a - uz * h, y, hip.z + uz * a + ux * h)
}

// ---------------------------------------------------------------------------------------------
// Vehicles

const WHEEL_SIDES: usize = 12;
/// How far a tyre's outer face sits inside the footprint's side.
const WHEEL_INSET: f64 = 0.005;
/// Lamps stand this far proud of the body so they are not coplanar with it.
const LAMP_DEPTH: f64 = 0.03;
/// The body's sides and ends sit this far inside the footprint, so that tyres and lamps
/// stand proud of them without leaving the footprint.
const BODY_INSET: f64 = 0.03;

const CAR_WHEEL_RADIUS: f64 = 0.32;
const CAR_TYRE_HALF: f64 = 0.11;
const CAR_AXLE_INSET: f64 = 0.85;
const CAR_BODY_BOTTOM: f64 = 0.25;
/// Top of the lower body, bottom of the windows.
const CAR_BELT: f64 = 0.9;
/// Bonnet length: the cabin starts this far behind the front.
const CAR_BONNET: f64 = 1.25;
const CAR_BOOT: f64 = 0.55;
const CAR_ROOF: f64 = 0.06;

const TRUCK_WHEEL_RADIUS: f64 = 0.5;
const TRUCK_TYRE_HALF: f64 = 0.15;
const TRUCK_CAB_LENGTH: f64 = 2.1;
const TRUCK_CAB_TOP: f64 = 2.9;
const TRUCK_CARGO_BOTTOM: f64 = 1.0;
const TRUCK_CHASSIS: (f64, f64) = (0.5, 0.95);

const BUS_WHEEL_RADIUS: f64 = 0.5;
const BUS_TYRE_HALF: f64 = 0.15;
const BUS_BODY_BOTTOM: f64 = 0.3;
const BUS_WINDOWS: (f64, f64) = (1.25, 2.75);

/// How high above the ground the bottom of a vehicle's outside is, at most: the body's
/// sills (car, bus), a truck's box body (its cab sits lower, its chassis further in), none for
/// a two-wheeler (its wheels are its outline's lowest part). A camera looking down past a
/// vehicle sees the ground under it; where the lowest vehicle pixel of an image column crosses
/// the vehicle's outline, the ray under it is this high or lower (the wheels and the chassis
/// stand further in), never higher, so a base placed where that ray comes down to this height
/// is never behind the vehicle's side.
pub fn side_bottom_m(kind: VehicleKind) -> f64 {
    match kind {
        VehicleKind::Car => CAR_BODY_BOTTOM,
        VehicleKind::Truck => TRUCK_CARGO_BOTTOM,
        VehicleKind::Bus => BUS_BODY_BOTTOM,
        VehicleKind::Motorcycle | VehicleKind::Bicycle => 0.0,
    }
}

const MOTO_WHEEL_RADIUS: f64 = 0.31;
const MOTO_TYRE_HALF: f64 = 0.07;
const BIKE_WHEEL_RADIUS: f64 = 0.34;
const BIKE_TYRE_HALF: f64 = 0.02;
const BIKE_TUBE: f64 = 0.018;
const BIKE_CRANK: f64 = 0.17;
/// Crank turns per wheel turn (a bicycle's gearing turns the wheel about twice per stroke).
const BIKE_CRANK_PER_WHEEL: f64 = 0.5;

/// Appends a vehicle centred at `pos` (on the road, z = 0) facing `heading`.
///
/// `wheel_phase` is the wheels' rotation angle in radians (distance travelled / wheel radius
/// will do); a bicycle's cranks, and so its rider's legs, turn at half of it. Lamps glow when
/// `lights_on`. Motorcycles and bicycles carry a rider labelled `rider` with instance
/// `rider_instance`; without one they are drawn riderless.
#[allow(clippy::too_many_arguments)]
pub fn vehicle(
    mesh: &mut Mesh,
    kind: VehicleKind,
    pos: Vec2,
    heading: f64,
    style: u32,
    instance: u32,
    rider_instance: Option<u32>,
    wheel_phase: f64,
    lights_on: bool,
) {
    let f = LocalAxes::new(pos, heading, 0.0);
    let dims = kind.dimensions();
    vehicle_sized(
        mesh,
        kind,
        f,
        dims,
        style,
        instance,
        rider_instance,
        wheel_phase,
        lights_on,
    );
}

/// [`vehicle`] at the frame `f`, `dims` long, wide and high.
#[allow(clippy::too_many_arguments)]
fn vehicle_sized(
    mesh: &mut Mesh,
    kind: VehicleKind,
    f: LocalAxes,
    dims: (f64, f64, f64),
    style: u32,
    instance: u32,
    rider_instance: Option<u32>,
    wheel_phase: f64,
    lights_on: bool,
) {
    match kind {
        VehicleKind::Car => car(mesh, &f, dims, style, instance, wheel_phase, lights_on),
        VehicleKind::Truck => truck(mesh, &f, dims, style, instance, wheel_phase, lights_on),
        VehicleKind::Bus => bus(mesh, &f, dims, style, instance, wheel_phase, lights_on),
        VehicleKind::Motorcycle => {
            motorcycle(mesh, &f, dims, style, instance, wheel_phase, lights_on);
            if let Some(r) = rider_instance {
                motorcycle_rider(mesh, &f, style, r);
            }
        }
        VehicleKind::Bicycle => {
            let crank = wheel_phase * BIKE_CRANK_PER_WHEEL;
            bicycle(
                mesh,
                &f,
                dims,
                style,
                instance,
                wheel_phase,
                crank,
                lights_on,
            );
            if let Some(r) = rider_instance {
                bicycle_rider(mesh, &f, dims, style, r, crank);
            }
        }
    }
}

/// Appends a parked vehicle: the same mesh as [`vehicle`] at the footprint's pose and of its
/// size (a truck in a parking strip is narrower than on the road: what the person bumps into is
/// what the camera sees), lamps off, wheels at rest, nobody on it.
pub fn parked(mesh: &mut Mesh, p: &ParkedVehicle, instance: u32) {
    let f = LocalAxes::new(p.footprint.center, p.footprint.heading, 0.0);
    let dims = (
        2.0 * p.footprint.half.x,
        2.0 * p.footprint.half.y,
        p.kind.dimensions().2,
    );
    vehicle_sized(mesh, p.kind, f, dims, p.style, instance, None, 0.0, false);
}

fn vehicle_label(kind: VehicleKind) -> u8 {
    match kind {
        VehicleKind::Car => id::CAR,
        VehicleKind::Truck => id::TRUCK,
        VehicleKind::Bus => id::BUS,
        VehicleKind::Motorcycle => id::MOTORCYCLE,
        VehicleKind::Bicycle => id::BICYCLE,
    }
}

/// The surfaces every motor vehicle has, all with the vehicle's label and instance.
struct VehicleSurfaces {
    body: u32,
    glass: u32,
    tyre: u32,
    head: u32,
    tail: u32,
}

impl VehicleSurfaces {
    fn new(mesh: &mut Mesh, kind: VehicleKind, instance: u32, body: Rgb, lights_on: bool) -> Self {
        let label = vehicle_label(kind);
        Self {
            body: thing_surface(mesh, label, instance, paint(body)),
            glass: thing_surface(mesh, label, instance, GLASS),
            tyre: thing_surface(mesh, label, instance, RUBBER),
            head: thing_surface(
                mesh,
                label,
                instance,
                lamp(lights_on, HEADLIGHT_LIT, HEADLIGHT_DARK, VEHICLE_LAMP_GLOW),
            ),
            tail: thing_surface(
                mesh,
                label,
                instance,
                lamp(lights_on, TAIL_LIT, TAIL_DARK, VEHICLE_LAMP_GLOW),
            ),
        }
    }
}

/// Head lamps on the front face at `front`, tail lamps on the back face at `back`, both pairs
/// standing `LAMP_DEPTH` proud of a body face that is `LAMP_DEPTH` inside the footprint.
fn lamp_pairs(
    mesh: &mut Mesh,
    f: &LocalAxes,
    hl: f64,
    y: (f64, f64),
    head_z: (f64, f64),
    tail_z: (f64, f64),
    sf: &VehicleSurfaces,
) {
    // The lamp boxes reach into the body so they look mounted, not glued on.
    let into_body = 2.0 * LAMP_DEPTH;
    f.block_pair(
        mesh,
        Vec3::new(hl - into_body, y.0, head_z.0),
        Vec3::new(hl, y.1, head_z.1),
        sf.head,
    );
    f.block_pair(
        mesh,
        Vec3::new(-hl, y.0, tail_z.0),
        Vec3::new(-hl + into_body, y.1, tail_z.1),
        sf.tail,
    );
}

fn car(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, w, h): (f64, f64, f64),
    style: u32,
    instance: u32,
    phase: f64,
    lights: bool,
) {
    let (hl, hw) = (l / 2.0, w / 2.0);
    let sf = VehicleSurfaces::new(
        mesh,
        VehicleKind::Car,
        instance,
        palette(&CAR_PAINT, style),
        lights,
    );
    f.block(
        mesh,
        Vec3::new(-hl + LAMP_DEPTH, -hw + BODY_INSET, CAR_BODY_BOTTOM),
        Vec3::new(hl - LAMP_DEPTH, hw - BODY_INSET, CAR_BELT),
        sf.body,
    );
    // The glass cabin tapers inwards and its ends rake back, like windscreens do.
    let cabin_bottom = Section {
        back: -hl + CAR_BOOT,
        front: hl - CAR_BONNET,
        half_width: hw - 0.08,
        z: CAR_BELT,
    };
    let cabin_top = Section {
        back: cabin_bottom.back + 0.3,
        front: cabin_bottom.front - 0.5,
        half_width: hw - 0.2,
        z: h - CAR_ROOF,
    };
    f.tapered(mesh, cabin_bottom, cabin_top, sf.glass);
    let roof = Section {
        back: cabin_top.back + 0.02,
        front: cabin_top.front - 0.02,
        half_width: cabin_top.half_width - 0.02,
        z: h,
    };
    f.tapered(mesh, cabin_top, roof, sf.body);
    for x in [hl - CAR_AXLE_INSET, -hl + CAR_AXLE_INSET] {
        f.axle(mesh, x, hw, CAR_WHEEL_RADIUS, CAR_TYRE_HALF, phase, sf.tyre);
    }
    lamp_pairs(
        mesh,
        f,
        hl,
        (hw - 0.35, hw - 0.1),
        (0.62, 0.75),
        (0.7, 0.82),
        &sf,
    );
}

fn truck(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, w, h): (f64, f64, f64),
    style: u32,
    instance: u32,
    phase: f64,
    lights: bool,
) {
    let (hl, hw) = (l / 2.0, w / 2.0);
    let sf = VehicleSurfaces::new(
        mesh,
        VehicleKind::Truck,
        instance,
        palette(&TRUCK_CAB, style),
        lights,
    );
    let cargo = thing_surface(
        mesh,
        id::TRUCK,
        instance,
        paint(pick(&TRUCK_CARGO, style, SALT_CARGO)),
    );
    let chassis = thing_surface(mesh, id::TRUCK, instance, DARK_METAL);
    let cab_back = hl - TRUCK_CAB_LENGTH;
    f.block(
        mesh,
        Vec3::new(-hl + LAMP_DEPTH, -hw + 0.5, TRUCK_CHASSIS.0),
        Vec3::new(hl - LAMP_DEPTH, hw - 0.5, TRUCK_CHASSIS.1),
        chassis,
    );
    f.block(
        mesh,
        Vec3::new(cab_back, -hw + BODY_INSET, TRUCK_CHASSIS.0 + 0.05),
        Vec3::new(hl - LAMP_DEPTH, hw - BODY_INSET, TRUCK_CAB_TOP),
        sf.body,
    );
    // The box body is the widest part of a truck; it fills the footprint.
    f.block(
        mesh,
        Vec3::new(-hl + LAMP_DEPTH, -hw, TRUCK_CARGO_BOTTOM),
        Vec3::new(cab_back - 0.15, hw, h),
        cargo,
    );
    f.block(
        mesh,
        Vec3::new(hl - 2.0 * LAMP_DEPTH, -hw + 0.2, 1.65),
        Vec3::new(hl, hw - 0.2, 2.6),
        sf.glass,
    );
    f.block_pair(
        mesh,
        Vec3::new(hl - 1.2, hw - 2.0 * BODY_INSET, 1.65),
        Vec3::new(hl - 0.3, hw - 0.01, 2.5),
        sf.glass,
    );
    for x in [hl - 1.1, -hl + 1.3, -hl + 2.35] {
        f.axle(
            mesh,
            x,
            hw,
            TRUCK_WHEEL_RADIUS,
            TRUCK_TYRE_HALF,
            phase,
            sf.tyre,
        );
    }
    lamp_pairs(
        mesh,
        f,
        hl,
        (hw - 0.45, hw - 0.15),
        (0.75, 0.95),
        (1.05, 1.25),
        &sf,
    );
}

fn bus(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, w, h): (f64, f64, f64),
    style: u32,
    instance: u32,
    phase: f64,
    lights: bool,
) {
    let (hl, hw) = (l / 2.0, w / 2.0);
    let sf = VehicleSurfaces::new(
        mesh,
        VehicleKind::Bus,
        instance,
        palette(&BUS_PAINT, style),
        lights,
    );
    f.block(
        mesh,
        Vec3::new(-hl + LAMP_DEPTH, -hw + BODY_INSET, BUS_BODY_BOTTOM),
        Vec3::new(hl - LAMP_DEPTH, hw - BODY_INSET, h),
        sf.body,
    );
    // One continuous band of side windows, as on a city bus seen from the kerb.
    f.block_pair(
        mesh,
        Vec3::new(-hl + 0.8, hw - 2.0 * BODY_INSET, BUS_WINDOWS.0),
        Vec3::new(hl - 0.6, hw - 0.01, BUS_WINDOWS.1),
        sf.glass,
    );
    f.block(
        mesh,
        Vec3::new(hl - 2.0 * LAMP_DEPTH, -hw + 0.12, 0.95),
        Vec3::new(hl, hw - 0.12, h - 0.3),
        sf.glass,
    );
    f.block(
        mesh,
        Vec3::new(-hl, -hw + 0.3, 1.8),
        Vec3::new(-hl + 2.0 * LAMP_DEPTH, hw - 0.3, 2.7),
        sf.glass,
    );
    for x in [hl - 2.6, -hl + 3.0] {
        f.axle(mesh, x, hw, BUS_WHEEL_RADIUS, BUS_TYRE_HALF, phase, sf.tyre);
    }
    lamp_pairs(
        mesh,
        f,
        hl,
        (hw - 0.45, hw - 0.15),
        (0.5, 0.7),
        (0.6, 0.9),
        &sf,
    );
}

fn motorcycle(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, _w, _h): (f64, f64, f64),
    style: u32,
    instance: u32,
    phase: f64,
    lights: bool,
) {
    let hl = l / 2.0;
    let sf = VehicleSurfaces::new(
        mesh,
        VehicleKind::Motorcycle,
        instance,
        palette(&TWO_WHEELER_PAINT, style),
        lights,
    );
    let metal = thing_surface(mesh, id::MOTORCYCLE, instance, DARK_METAL);
    let axle_x = hl - MOTO_WHEEL_RADIUS - 0.02;
    for x in [axle_x, -axle_x] {
        f.wheel(
            mesh,
            Vec3::new(x, 0.0, MOTO_WHEEL_RADIUS),
            MOTO_WHEEL_RADIUS,
            MOTO_TYRE_HALF,
            phase,
            sf.tyre,
        );
    }
    let hub = |x: f64, y: f64| Vec3::new(x, y, MOTO_WHEEL_RADIUS);
    for y in [0.09, -0.09] {
        f.segment(
            mesh,
            hub(-axle_x, y),
            Vec3::new(-0.2, y, 0.35),
            0.03,
            0.02,
            metal,
        );
        f.segment(
            mesh,
            hub(axle_x, y),
            Vec3::new(0.58, y, 0.95),
            0.025,
            0.02,
            metal,
        );
    }
    f.block(
        mesh,
        Vec3::new(-0.25, -0.17, 0.22),
        Vec3::new(0.35, 0.17, 0.58),
        metal,
    );
    f.block(
        mesh,
        Vec3::new(0.0, -0.15, 0.58),
        Vec3::new(0.42, 0.15, 0.82),
        sf.body,
    );
    f.block(
        mesh,
        Vec3::new(-0.62, -0.14, 0.68),
        Vec3::new(0.02, 0.14, 0.8),
        sf.tyre,
    );
    f.block(
        mesh,
        Vec3::new(-0.85, -0.1, 0.6),
        Vec3::new(-0.55, 0.1, 0.72),
        sf.body,
    );
    f.block(
        mesh,
        Vec3::new(0.54, -0.36, 0.95),
        Vec3::new(0.6, 0.36, 0.99),
        metal,
    );
    f.block(
        mesh,
        Vec3::new(0.6, -0.08, 0.8),
        Vec3::new(0.7, 0.08, 0.92),
        sf.head,
    );
    // A small windscreen above the headlamp.
    f.segment(
        mesh,
        Vec3::new(0.64, 0.0, 0.92),
        Vec3::new(0.56, 0.0, 1.12),
        0.005,
        0.17,
        sf.glass,
    );
    f.block(
        mesh,
        Vec3::new(-0.89, -0.06, 0.63),
        Vec3::new(-0.83, 0.06, 0.7),
        sf.tail,
    );
}

#[allow(clippy::too_many_arguments)]
fn bicycle(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, _w, _h): (f64, f64, f64),
    style: u32,
    instance: u32,
    phase: f64,
    crank: f64,
    lights: bool,
) {
    let hl = l / 2.0;
    let frame = thing_surface(
        mesh,
        id::BICYCLE,
        instance,
        paint(palette(&TWO_WHEELER_PAINT, style)),
    );
    let tyre = thing_surface(mesh, id::BICYCLE, instance, RUBBER);
    let metal = thing_surface(mesh, id::BICYCLE, instance, DARK_METAL);
    let head = thing_surface(
        mesh,
        id::BICYCLE,
        instance,
        lamp(lights, HEADLIGHT_LIT, HEADLIGHT_DARK, VEHICLE_LAMP_GLOW),
    );
    let tail = thing_surface(
        mesh,
        id::BICYCLE,
        instance,
        lamp(lights, TAIL_LIT, TAIL_DARK, VEHICLE_LAMP_GLOW),
    );
    let axle_x = hl - BIKE_WHEEL_RADIUS;
    let (rear, front) = (
        Vec3::new(-axle_x, 0.0, BIKE_WHEEL_RADIUS),
        Vec3::new(axle_x, 0.0, BIKE_WHEEL_RADIUS),
    );
    for hub in [rear, front] {
        f.wheel(mesh, hub, BIKE_WHEEL_RADIUS, BIKE_TYRE_HALF, phase, tyre);
    }
    let (bb, seat, head_top, head_bottom) = bike_joints();
    let t = BIKE_TUBE;
    f.segment(mesh, bb, seat, t, t, frame);
    f.segment(mesh, seat, head_top, t, t, frame);
    f.segment(mesh, bb, head_bottom, t, t, frame);
    f.segment(mesh, head_bottom, head_top, t, t, frame);
    // Stays and fork blades straddle the wheels instead of cutting through them.
    let side = |p: Vec3, y: f64| Vec3::new(p.x, y, p.z);
    for y in [0.05, -0.05] {
        f.segment(mesh, side(rear, y), side(bb, y), t, t, frame);
        f.segment(mesh, side(rear, y), side(seat, y), t, t, frame);
        f.segment(mesh, side(front, y), side(head_bottom, y), t, t, frame);
    }
    let bar = Vec3::new(0.38, 0.0, 1.0);
    f.segment(mesh, head_top, bar, t, t, metal);
    f.block(
        mesh,
        Vec3::new(bar.x - 0.02, -0.26, bar.z - 0.015),
        Vec3::new(bar.x + 0.02, 0.26, bar.z + 0.015),
        metal,
    );
    f.block(
        mesh,
        Vec3::new(seat.x - 0.1, -0.07, seat.z),
        Vec3::new(seat.x + 0.1, 0.07, seat.z + 0.05),
        tyre,
    );
    for pedal in bike_pedals(crank) {
        f.segment(
            mesh,
            Vec3::new(bb.x, pedal.y, bb.z),
            pedal,
            0.015,
            0.01,
            metal,
        );
        let half = Vec3::new(0.05, 0.04, 0.012);
        f.block(mesh, pedal - half, pedal + half, metal);
    }
    f.block(
        mesh,
        Vec3::new(bar.x, -0.04, 0.9),
        Vec3::new(bar.x + 0.06, 0.04, 0.96),
        head,
    );
    f.block(
        mesh,
        Vec3::new(-hl + 0.2, -0.04, 0.8),
        Vec3::new(-hl + 0.26, 0.04, 0.86),
        tail,
    );
}

/// Bottom bracket, seat-tube top, head-tube top and bottom of a bicycle frame.
fn bike_joints() -> (Vec3, Vec3, Vec3, Vec3) {
    (
        Vec3::new(0.02, 0.0, 0.3),
        Vec3::new(-0.2, 0.0, 0.88),
        Vec3::new(0.4, 0.0, 0.92),
        Vec3::new(0.44, 0.0, 0.75),
    )
}

/// Left and right pedals at crank angle `crank` (0: left crank forward).
fn bike_pedals(crank: f64) -> [Vec3; 2] {
    let (bb, ..) = bike_joints();
    let (c, s) = (cos(crank), sin(crank));
    [
        Vec3::new(bb.x + BIKE_CRANK * c, 0.1, bb.z + BIKE_CRANK * s),
        Vec3::new(bb.x - BIKE_CRANK * c, -0.1, bb.z - BIKE_CRANK * s),
    ]
}

// ---------------------------------------------------------------------------------------------
// People

const LEG: f64 = 0.47;
const TORSO_BOTTOM: f64 = 0.45;
const SHOULDER: f64 = 0.80;
const NECK_TOP: f64 = 0.88;
const HEAD: f64 = 0.13;
/// Hair covers the top of the head, slightly wider than the face.
const HAIR_CAP: f64 = 0.05;
const HEAD_RADIUS: f64 = 0.05;
const ARM: f64 = 0.37;
/// Peak leg swing of a walking gait, radians (about 25 degrees).
const LEG_SWING: f64 = 0.44;
/// Arms swing less than legs.
const ARM_SWING: f64 = 0.7;
// Widths as fractions of the walker's radius, so that the body fills its collision disc.
const HIP_SPREAD: f64 = 0.34;
const LEG_HALF: f64 = 0.24;
const TORSO_HALF_WIDTH: f64 = 0.68;
const TORSO_HALF_DEPTH: f64 = 0.42;
const ARM_HALF: f64 = 0.16;
const NECK_HALF: f64 = 0.18;
const HEAD_SIDES: usize = 8;

/// Clothing and skin of a person or rider.
struct Outfit {
    top: u32,
    bottom: u32,
    skin: u32,
    hair: u32,
}

impl Outfit {
    fn new(mesh: &mut Mesh, label: u8, instance: u32, style: u32) -> Self {
        let hair = pick(&HAIR, style, SALT_HAIR);
        Self::with_head_cover(mesh, label, instance, style, paint(hair))
    }

    /// An outfit whose `hair` is `cover` (a helmet, say).
    fn with_head_cover(
        mesh: &mut Mesh,
        label: u8,
        instance: u32,
        style: u32,
        cover: Material,
    ) -> Self {
        let mut s = |rgb: Rgb, texture: Texture| {
            thing_surface(
                mesh,
                label,
                instance,
                Material {
                    albedo: rgb,
                    texture,
                    emissive: 0.0,
                },
            )
        };
        Self {
            top: s(pick(&CLOTHES_TOP, style, SALT_TOP), Texture::Grain),
            bottom: s(pick(&CLOTHES_BOTTOM, style, SALT_BOTTOM), Texture::Grain),
            skin: s(pick(&SKIN, style, SALT_SKIN), Texture::Plain),
            hair: mesh.add_surface(Surface {
                label,
                instance: Some(instance),
                material: cover,
            }),
        }
    }
}

/// A head with hair from `z0` to `z1` (local) at local (x, 0).
fn head(mesh: &mut Mesh, f: &LocalAxes, x: f64, radius: f64, z0: f64, z1: f64, o: &Outfit) {
    let c = f.point(Vec3::new(x, 0.0, 0.0)).xy();
    let hair0 = z1 - HAIR_CAP / HEAD * (z1 - z0);
    column(
        mesh,
        c,
        radius,
        f.base_z + z0,
        f.base_z + hair0 + 0.01,
        HEAD_SIDES,
        0.0,
        o.skin,
    );
    column(
        mesh,
        c,
        radius * 1.06,
        f.base_z + hair0,
        f.base_z + z1,
        HEAD_SIDES,
        0.0,
        o.hair,
    );
}

/// Appends a pedestrian standing on `base_z`, walking towards `heading`, `height` tall and as
/// wide as the disc of `radius`; the legs and arms swing with `sin(gait_phase)`.
#[allow(clippy::too_many_arguments)]
pub fn person(
    mesh: &mut Mesh,
    pos: Vec2,
    heading: f64,
    height: f64,
    radius: f64,
    gait_phase: f64,
    style: u32,
    base_z: f64,
    instance: u32,
) {
    let f = LocalAxes::new(pos, heading, base_z);
    let o = Outfit::new(mesh, id::PERSON, instance, style);
    let (h, r) = (height, radius);
    let swing = LEG_SWING * sin(gait_phase);
    let leg = LEG * h;
    let shoulder_y = (TORSO_HALF_WIDTH + ARM_HALF) * r;
    for side in [1.0, -1.0] {
        // Opposite legs swing in opposite phase, and each arm against its own side's leg.
        let leg_angle = side * swing;
        let hip = Vec3::new(0.0, side * HIP_SPREAD * r, leg);
        let (s, c) = (sin(leg_angle), cos(leg_angle));
        // A swinging leg is stretched a little so that its lowest corner stays on the
        // ground while the hip, and so the head, keeps its height.
        let reach = (leg - LEG_HALF * r * s.abs()) / c;
        let foot = hip + Vec3::new(s * reach, 0.0, -c * reach);
        f.segment(mesh, hip, foot, LEG_HALF * r, LEG_HALF * r, o.bottom);
        let arm_angle = -ARM_SWING * leg_angle;
        let shoulder = Vec3::new(0.0, side * shoulder_y, SHOULDER * h - ARM_HALF * r);
        let hand = shoulder + Vec3::new(sin(arm_angle) * ARM * h, 0.0, -cos(arm_angle) * ARM * h);
        f.segment(mesh, shoulder, hand, ARM_HALF * r, ARM_HALF * r, o.top);
    }
    f.block(
        mesh,
        Vec3::new(
            -TORSO_HALF_DEPTH * r,
            -TORSO_HALF_WIDTH * r,
            TORSO_BOTTOM * h,
        ),
        Vec3::new(TORSO_HALF_DEPTH * r, TORSO_HALF_WIDTH * r, SHOULDER * h),
        o.top,
    );
    let neck = NECK_HALF * r;
    f.block(
        mesh,
        Vec3::new(-neck, -neck, SHOULDER * h - 0.01),
        Vec3::new(neck, neck, NECK_TOP * h),
        o.skin,
    );
    head(mesh, &f, 0.0, HEAD_RADIUS * h, (1.0 - HEAD) * h, h, &o);
}

const RIDER_THIGH: f64 = 0.46;
const RIDER_SHIN: f64 = 0.46;
const RIDER_LIMB_HALF: f64 = 0.06;
const RIDER_TORSO_HALF_DEPTH: f64 = 0.11;
const RIDER_TORSO_HALF_WIDTH: f64 = 0.18;
const RIDER_ARM_HALF: f64 = 0.045;

/// Where a rider's body meets its vehicle, in the vehicle's frame.
struct RiderPose {
    hip: Vec3,
    shoulder: Vec3,
    hands: [Vec3; 2],
    feet: [Vec3; 2],
}

fn rider_body(mesh: &mut Mesh, f: &LocalAxes, p: &RiderPose, o: &Outfit) {
    for (side, (&hand, &foot)) in [1.0, -1.0].into_iter().zip(p.hands.iter().zip(&p.feet)) {
        let hip = p.hip + Vec3::new(0.0, side * 0.09, 0.0);
        let k = knee(hip, foot, RIDER_THIGH, RIDER_SHIN);
        f.segment(mesh, hip, k, RIDER_LIMB_HALF, RIDER_LIMB_HALF, o.bottom);
        f.segment(
            mesh,
            k,
            foot,
            RIDER_LIMB_HALF * 0.85,
            RIDER_LIMB_HALF * 0.85,
            o.bottom,
        );
        let shoulder =
            p.shoulder + Vec3::new(0.0, side * (RIDER_TORSO_HALF_WIDTH - RIDER_ARM_HALF), 0.0);
        f.segment(mesh, shoulder, hand, RIDER_ARM_HALF, RIDER_ARM_HALF, o.top);
    }
    f.segment(
        mesh,
        p.hip,
        p.shoulder,
        RIDER_TORSO_HALF_DEPTH,
        RIDER_TORSO_HALF_WIDTH,
        o.top,
    );
}

fn bicycle_rider(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (_l, _w, h): (f64, f64, f64),
    style: u32,
    instance: u32,
    crank: f64,
) {
    let o = Outfit::new(mesh, id::RIDER, instance, style);
    let (_, seat, ..) = bike_joints();
    let pose = RiderPose {
        hip: Vec3::new(seat.x + 0.02, 0.0, seat.z + 0.1),
        shoulder: Vec3::new(0.12, 0.0, 1.4),
        hands: [Vec3::new(0.38, 0.24, 1.0), Vec3::new(0.38, -0.24, 1.0)],
        feet: bike_pedals(crank),
    };
    rider_body(mesh, f, &pose, &o);
    f.segment(
        mesh,
        pose.shoulder,
        Vec3::new(0.17, 0.0, 1.47),
        0.045,
        0.045,
        o.skin,
    );
    // Cyclists ride head up; the head tops out at the vehicle's listed height.
    head(mesh, f, 0.19, 0.095, h - 0.24, h, &o);
}

fn motorcycle_rider(mesh: &mut Mesh, f: &LocalAxes, style: u32, instance: u32) {
    let helmet = paint(palette(&HELMET, style));
    let o = Outfit::with_head_cover(mesh, id::RIDER, instance, style, helmet);
    let (_, _, h) = VehicleKind::Motorcycle.dimensions();
    let pose = RiderPose {
        hip: Vec3::new(-0.3, 0.0, 0.88),
        shoulder: Vec3::new(0.05, 0.0, 1.18),
        hands: [Vec3::new(0.56, 0.32, 0.98), Vec3::new(0.56, -0.32, 0.98)],
        feet: [Vec3::new(-0.05, 0.2, 0.33), Vec3::new(-0.05, -0.2, 0.33)],
    };
    rider_body(mesh, f, &pose, &o);
    // An open-face helmet: the chin shows below it.
    let c = f.point(Vec3::new(0.1, 0.0, 0.0)).xy();
    column(
        mesh,
        c,
        0.09,
        f.base_z + h - 0.3,
        f.base_z + h - 0.18,
        HEAD_SIDES,
        0.0,
        o.skin,
    );
    column(
        mesh,
        c,
        0.13,
        f.base_z + h - 0.22,
        f.base_z + h,
        HEAD_SIDES,
        PI / 8.0,
        o.hair,
    );
}

// ---------------------------------------------------------------------------------------------
// Buildings and street furniture

const FENCE_POST_SPACING: f64 = 2.0;
const FENCE_POST_HALF: f64 = 0.04;
const FENCE_RAIL_HALF: f64 = 0.03;
/// Rail centres as fractions of the fence's height.
const FENCE_RAILS: [f64; 2] = [0.2, 0.9];
const BENCH_SEAT: (f64, f64) = (0.42, 0.47);
const BENCH_BACK_BOTTOM: f64 = 0.55;
/// How high above the ground the bottom of a bench's outside is, at most (as
/// [`side_bottom_m`] for vehicles): its back rest's; the seat's front edge is lower, the legs
/// stand further in.
pub const BENCH_SIDE_BOTTOM_M: f64 = BENCH_BACK_BOTTOM;
const BENCH_SLAT: f64 = 0.06;
const BENCH_LEG_HALF: f64 = 0.03;
const POLE_SIDES: usize = 8;
const STREET_LIGHT_POLE_RADIUS: f64 = 0.08;
const STREET_LIGHT_ARM: f64 = 1.4;
const STREET_LAMP_LENGTH: f64 = 0.45;
/// Where a street light's lamp box is centred along its arm, from the pole's axis; the shader
/// puts the light there.
pub const STREET_LAMP_ALONG_ARM_M: f64 = STREET_LIGHT_ARM - STREET_LAMP_LENGTH / 2.0;
/// How far the lamp box's bottom hangs below the pole's top.
pub const STREET_LAMP_BOTTOM_BELOW_TOP_M: f64 = 0.2;
const STREET_LIGHT_GLOW: f32 = 1.0;
const SIGN_POLE_RADIUS: f64 = 0.04;
const SIGN_SIZE: f64 = 0.6;
const SIGN_THICKNESS: f64 = 0.03;
/// Which way a sign from `obstacle` faces. The obstacle record does not say where the road
/// is; at 45 degrees to the town's axis-aligned streets the panel is seen from every street.
const SIGN_YAW: f64 = PI / 4.0;
const TRUNK_FRACTION: f64 = 0.35;
const CROWN_SIDES: usize = 8;
/// Tiers of a tree crown: bottom and top (fractions of the tree's height) and radius
/// (fraction of the crown's radius). They overlap so the crown has no gaps.
const CROWN_TIERS: [(f64, f64, f64); 3] =
    [(0.35, 0.65, 1.0), (0.55, 0.85, 0.78), (0.75, 1.0, 0.55)];
const CROWN_RADIUS: (f64, f64) = (1.4, 2.0);

/// Appends a static obstacle standing on `base_z`. Traffic-light poles are left to
/// [`traffic_light`], which needs their signal states.
pub fn obstacle(mesh: &mut Mesh, o: &Obstacle, base_z: f64) {
    let (center, radius) = match o.shape {
        Shape::Disc { center, radius } => (center, radius),
        Shape::Box(b) => (b.center, b.half.x.min(b.half.y)),
    };
    let obb = match o.shape {
        Shape::Box(b) => b,
        Shape::Disc { center, radius } => Obb {
            center,
            half: Vec2::new(radius, radius),
            heading: 0.0,
        },
    };
    match o.kind {
        ObstacleKind::Building => building(mesh, &obb, o.height, o.style, base_z),
        ObstacleKind::Wall => {
            let s = stuff_surface(mesh, id::WALL, paint(palette(&WALLS, o.style)));
            let f = LocalAxes::new(obb.center, obb.heading, base_z);
            f.block(
                mesh,
                Vec3::new(-obb.half.x, -obb.half.y, 0.0),
                Vec3::new(obb.half.x, obb.half.y, o.height),
                s,
            );
        }
        ObstacleKind::Fence => fence(mesh, &obb, o.height, o.style, base_z),
        ObstacleKind::StreetLight => street_light(mesh, center, o.height, base_z, false),
        ObstacleKind::SignPole => sign_pole(mesh, center, o.height, base_z, SIGN_YAW, o.style),
        ObstacleKind::Tree => tree(mesh, center, radius, o.height, o.style, base_z),
        ObstacleKind::Bench => bench(mesh, &obb, o.height, o.style, base_z),
        ObstacleKind::Bollard => {
            let s = stuff_surface(mesh, id::POLE, paint(palette(&BOLLARD, o.style)));
            let band = stuff_surface(mesh, id::POLE, Material::plain(BOLLARD_BAND));
            let (z0, h) = (base_z, o.height);
            mesh.prism(center, radius, z0, z0 + h, POLE_SIDES, s);
            // A reflective band, slightly proud so it does not fight the post's faces.
            column(
                mesh,
                center,
                radius * 1.03,
                z0 + 0.75 * h,
                z0 + 0.85 * h,
                POLE_SIDES,
                0.0,
                band,
            );
        }
        ObstacleKind::TrafficLightPole => {}
    }
}

fn building(mesh: &mut Mesh, obb: &Obb, height: f64, style: u32, base_z: f64) {
    let wall = pick(&BUILDING_WALLS, style, SALT_WALL);
    let facade = Material {
        albedo: wall,
        texture: Texture::Facade {
            style: (style % 8) as u8,
        },
        emissive: 0.0,
    };
    let roof = wall.map(|c| c * ROOF_SHADE);
    let walls = stuff_surface(mesh, id::BUILDING, facade);
    let roof = stuff_surface(mesh, id::BUILDING, paint(roof));
    let f = LocalAxes::new(obb.center, obb.heading, base_z);
    let (hx, hy) = (obb.half.x, obb.half.y);
    // Counter-clockwise seen from above; no floor, nobody sees under a building.
    let ring = [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)];
    let at = |k: usize, z: f64| f.point(Vec3::new(ring[k % 4].0, ring[k % 4].1, z));
    for k in 0..4 {
        mesh.quad(
            at(k, 0.0),
            at(k + 1, 0.0),
            at(k + 1, height),
            at(k, height),
            walls,
        );
    }
    mesh.quad(
        at(0, height),
        at(1, height),
        at(2, height),
        at(3, height),
        roof,
    );
}

fn fence(mesh: &mut Mesh, obb: &Obb, height: f64, style: u32, base_z: f64) {
    let s = stuff_surface(mesh, id::FENCE, paint(palette(&FENCE_METAL, style)));
    // Run the fence along the box's long side whichever axis that is.
    let along_x = obb.half.x >= obb.half.y;
    let heading = if along_x {
        obb.heading
    } else {
        obb.heading + PI / 2.0
    };
    let (half_len, half_thick) = if along_x {
        (obb.half.x, obb.half.y)
    } else {
        (obb.half.y, obb.half.x)
    };
    let f = LocalAxes::new(obb.center, heading, base_z);
    let post = FENCE_POST_HALF.min(half_len);
    let post_depth = FENCE_POST_HALF.min(half_thick);
    let gaps = ((2.0 * half_len / FENCE_POST_SPACING).ceil() as usize).max(1);
    let step = 2.0 * (half_len - post) / gaps as f64;
    for k in 0..=gaps {
        let x = -half_len + post + step * k as f64;
        f.block(
            mesh,
            Vec3::new(x - post, -post_depth, 0.0),
            Vec3::new(x + post, post_depth, height),
            s,
        );
    }
    let rail_depth = (0.5 * FENCE_POST_HALF).min(half_thick);
    for frac in FENCE_RAILS {
        let z = frac * height;
        let (z0, z1) = (
            (z - FENCE_RAIL_HALF).max(0.0),
            (z + FENCE_RAIL_HALF).min(height),
        );
        f.block(
            mesh,
            Vec3::new(-half_len, -rail_depth, z0),
            Vec3::new(half_len, rail_depth, z1),
            s,
        );
    }
}

fn bench(mesh: &mut Mesh, obb: &Obb, height: f64, style: u32, base_z: f64) {
    let wood = stuff_surface(mesh, id::STATIC, paint(palette(&BENCH_WOOD, style)));
    let metal = stuff_surface(mesh, id::STATIC, DARK_METAL);
    let f = LocalAxes::new(obb.center, obb.heading, base_z);
    let (hx, hy) = (obb.half.x, obb.half.y);
    let back_y = hy - BENCH_SLAT;
    // The record does not say which side faces the street; the back rest is on the left
    // (+y), so on a block's sidewalk ring the sitter looks at the road.
    f.block(
        mesh,
        Vec3::new(-hx, -hy, BENCH_SEAT.0),
        Vec3::new(hx, back_y, BENCH_SEAT.1),
        wood,
    );
    f.block(
        mesh,
        Vec3::new(-hx, back_y, BENCH_BACK_BOTTOM),
        Vec3::new(hx, hy, height),
        wood,
    );
    let l = BENCH_LEG_HALF;
    for x in [hx - 0.1, -hx + 0.1] {
        for y in [hy - 2.0 * l, -hy + 2.0 * l] {
            f.block(
                mesh,
                Vec3::new(x - l, y - l, 0.0),
                Vec3::new(x + l, y + l, BENCH_SEAT.0),
                metal,
            );
        }
        f.block(
            mesh,
            Vec3::new(x - l, back_y, BENCH_SEAT.0),
            Vec3::new(x + l, hy, BENCH_BACK_BOTTOM),
            metal,
        );
    }
}

/// Appends a street light: a pole `height` tall with an arm along +x and a lamp at its end
/// that glows when `lit`.
pub fn street_light(mesh: &mut Mesh, center: Vec2, height: f64, base_z: f64, lit: bool) {
    street_light_facing(mesh, center, 0.0, height, base_z, lit);
}

/// [`street_light`] with its arm pointing towards `arm_yaw` (over the road, when the caller
/// knows where that is).
pub fn street_light_facing(
    mesh: &mut Mesh,
    center: Vec2,
    arm_yaw: f64,
    height: f64,
    base_z: f64,
    lit: bool,
) {
    let pole = stuff_surface(mesh, id::POLE, POLE_METAL);
    let lamp_s = stuff_surface(
        mesh,
        id::POLE,
        lamp(lit, [1.0, 0.85, 0.6], [0.55, 0.55, 0.52], STREET_LIGHT_GLOW),
    );
    mesh.prism(
        center,
        STREET_LIGHT_POLE_RADIUS,
        base_z,
        base_z + height,
        POLE_SIDES,
        pole,
    );
    let f = LocalAxes::new(center, arm_yaw, base_z);
    let arm = 0.04;
    f.block(
        mesh,
        Vec3::new(0.0, -arm, height - 0.12),
        Vec3::new(STREET_LIGHT_ARM - 0.1, arm, height - 0.04),
        pole,
    );
    f.block(
        mesh,
        Vec3::new(
            STREET_LIGHT_ARM - STREET_LAMP_LENGTH,
            -0.15,
            height - STREET_LAMP_BOTTOM_BELOW_TOP_M,
        ),
        Vec3::new(STREET_LIGHT_ARM, 0.15, height - 0.06),
        lamp_s,
    );
}

/// Appends a sign post `height` tall with a panel at its top facing `facing`: a red octagon,
/// a blue disc or a white rectangle by `style`.
pub fn sign_pole(mesh: &mut Mesh, center: Vec2, height: f64, base_z: f64, facing: f64, style: u32) {
    let pole = stuff_surface(mesh, id::POLE, POLE_METAL);
    let kind = style as usize % SIGN_PANEL.len();
    let panel = stuff_surface(mesh, id::TRAFFIC_SIGN, paint(SIGN_PANEL[kind]));
    mesh.prism(
        center,
        SIGN_POLE_RADIUS,
        base_z,
        base_z + height - 0.05,
        POLE_SIDES,
        pole,
    );
    let f = LocalAxes::new(center, facing, base_z);
    // In front of the post, so the post does not poke through the panel's face.
    let x = SIGN_POLE_RADIUS + 0.5 * SIGN_THICKNESS;
    let mid = height - 0.5 * SIGN_SIZE;
    match kind {
        0 | 1 => {
            let sides = if kind == 0 { 8 } else { 16 };
            let r = 0.5 * SIGN_SIZE;
            // A stop sign's octagon has flat top and bottom edges.
            round_slab(
                mesh,
                f.point(Vec3::new(x, 0.0, mid)),
                f.dir(Y),
                Z,
                r,
                0.5 * SIGN_THICKNESS,
                sides,
                PI / 8.0,
                panel,
            );
        }
        _ => {
            let h = 0.5 * SIGN_SIZE;
            let t = 0.5 * SIGN_THICKNESS;
            f.block(
                mesh,
                Vec3::new(x - t, -0.7 * h, mid - h),
                Vec3::new(x + t, 0.7 * h, mid + h),
                panel,
            );
        }
    }
}

fn tree(mesh: &mut Mesh, center: Vec2, trunk_radius: f64, height: f64, style: u32, base_z: f64) {
    let bark = stuff_surface(mesh, id::VEGETATION, paint(BARK));
    let leaves = stuff_surface(
        mesh,
        id::VEGETATION,
        Material {
            albedo: palette(&FOLIAGE, style),
            texture: Texture::Foliage,
            emissive: 0.0,
        },
    );
    // The trunk reaches into the crown so no sky shows between them.
    let trunk_top = base_z + (TRUNK_FRACTION + 0.05) * height;
    mesh.prism(center, trunk_radius, base_z, trunk_top, POLE_SIDES, bark);
    let radius = (0.25 * height).clamp(CROWN_RADIUS.0, CROWN_RADIUS.1);
    for (k, (z0, z1, r)) in CROWN_TIERS.into_iter().enumerate() {
        // Turning each tier by a bit hides the octagons' regularity.
        let phase = (k as f64 + 0.25 * (style % 4) as f64) * PI / 8.0;
        column(
            mesh,
            center,
            radius * r,
            base_z + z0 * height,
            base_z + z1 * height,
            CROWN_SIDES,
            phase,
            leaves,
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Traffic lights

const SIGNAL_POLE_HEIGHT: f64 = 4.5;
const SIGNAL_POLE_RADIUS: f64 = 0.07;
/// Vehicle head: centre height, half depth, half width, half height, lamp pitch, lamp radius.
const VEHICLE_HEAD_Z: f64 = 3.95;
const VEHICLE_HEAD_HALF: Vec3 = Vec3::new(0.12, 0.17, 0.46);
const VEHICLE_LAMP_PITCH: f64 = 0.3;
const VEHICLE_LAMP_RADIUS: f64 = 0.1;
const PED_HEAD_Z: f64 = 2.5;
const PED_HEAD_HALF: Vec3 = Vec3::new(0.1, 0.15, 0.25);
const PED_LAMP_PITCH: f64 = 0.12;
const PED_LAMP_HALF: f64 = 0.09;
/// How far the lamps stand proud of the housing's face, towards the viewer.
const LAMP_PROTRUSION: f64 = 0.03;
const SIGNAL_GLOW: f32 = 1.0;
const SIGNAL_LAMP_SIDES: usize = 12;
const HOUSING: Material = Material {
    albedo: [0.025, 0.025, 0.025],
    texture: Texture::Grain,
    emissive: 0.0,
};
const RED_LIT: Rgb = [1.0, 0.08, 0.04];
const RED_DARK: Rgb = [0.10, 0.015, 0.01];
const YELLOW_LIT: Rgb = [1.0, 0.55, 0.02];
const YELLOW_DARK: Rgb = [0.10, 0.06, 0.01];
const GREEN_LIT: Rgb = [0.05, 1.0, 0.45];
const GREEN_DARK: Rgb = [0.01, 0.08, 0.04];
const WALK_LIT: Rgb = [0.45, 1.0, 0.7];
const WALK_DARK: Rgb = [0.03, 0.06, 0.05];

/// Appends a signal pole at `pole` on `base_z`: a vehicle head near the top facing
/// `head_yaw` when `vehicle_state` is given, and a pedestrian head at about 2.5 m facing its
/// own yaw when `pedestrian` is. Only the lamp of the current state glows; `Off` darkens all.
/// A pedestrian head shows the red hand for `Red` and `Yellow` (the clearance interval; blink
/// it by alternating with `Off`) and the walker for `Green`.
pub fn traffic_light(
    mesh: &mut Mesh,
    pole: Vec2,
    base_z: f64,
    head_yaw: f64,
    vehicle_state: Option<LampState>,
    pedestrian: Option<(f64, LampState)>,
) {
    let pole_s = stuff_surface(mesh, id::POLE, POLE_METAL);
    mesh.prism(
        pole,
        SIGNAL_POLE_RADIUS,
        base_z,
        base_z + SIGNAL_POLE_HEIGHT,
        POLE_SIDES,
        pole_s,
    );
    if let Some(state) = vehicle_state {
        let f = LocalAxes::new(pole, head_yaw, base_z);
        let front = housing(mesh, &f, VEHICLE_HEAD_Z, VEHICLE_HEAD_HALF);
        let lamps = [
            (LampState::Red, RED_LIT, RED_DARK, VEHICLE_LAMP_PITCH),
            (LampState::Yellow, YELLOW_LIT, YELLOW_DARK, 0.0),
            (LampState::Green, GREEN_LIT, GREEN_DARK, -VEHICLE_LAMP_PITCH),
        ];
        for (when, lit, dark, dz) in lamps {
            let s = stuff_surface(
                mesh,
                id::TRAFFIC_LIGHT,
                lamp(state == when, lit, dark, SIGNAL_GLOW),
            );
            // Sunk half into the housing, half proud of it.
            let c = f.point(Vec3::new(front, 0.0, VEHICLE_HEAD_Z + dz));
            round_slab(
                mesh,
                c,
                f.dir(Y),
                Z,
                VEHICLE_LAMP_RADIUS,
                LAMP_PROTRUSION,
                SIGNAL_LAMP_SIDES,
                0.0,
                s,
            );
        }
    }
    if let Some((yaw, state)) = pedestrian {
        let f = LocalAxes::new(pole, yaw, base_z);
        let front = housing(mesh, &f, PED_HEAD_Z, PED_HEAD_HALF);
        let hand = matches!(state, LampState::Red | LampState::Yellow);
        let walk = state == LampState::Green;
        let lamps = [
            (hand, RED_LIT, RED_DARK, PED_LAMP_PITCH),
            (walk, WALK_LIT, WALK_DARK, -PED_LAMP_PITCH),
        ];
        for (on, lit, dark, dz) in lamps {
            let s = stuff_surface(mesh, id::TRAFFIC_LIGHT, lamp(on, lit, dark, SIGNAL_GLOW));
            let (z, a) = (PED_HEAD_Z + dz, PED_LAMP_HALF);
            f.block(
                mesh,
                Vec3::new(front - LAMP_PROTRUSION, -a, z - a),
                Vec3::new(front + LAMP_PROTRUSION, a, z + a),
                s,
            );
        }
    }
}

/// A signal housing mounted on the pole's side towards the frame's +x; returns the local x
/// of its face.
fn housing(mesh: &mut Mesh, f: &LocalAxes, z: f64, half: Vec3) -> f64 {
    let s = stuff_surface(mesh, id::TRAFFIC_LIGHT, HOUSING);
    let back = SIGNAL_POLE_RADIUS;
    let front = back + 2.0 * half.x;
    f.block(
        mesh,
        Vec3::new(back, -half.y, z - half.z),
        Vec3::new(front, half.y, z + half.z),
        s,
    );
    front
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_core::labels;

    const THINGS: [u8; 7] = [
        id::PERSON,
        id::RIDER,
        id::CAR,
        id::TRUCK,
        id::BUS,
        id::MOTORCYCLE,
        id::BICYCLE,
    ];

    fn obstacle_of(kind: ObstacleKind, shape: Shape, height: f64, style: u32) -> Obstacle {
        Obstacle {
            kind,
            shape,
            height,
            style,
        }
    }

    fn disc(x: f64, y: f64, r: f64) -> Shape {
        Shape::Disc {
            center: Vec2::new(x, y),
            radius: r,
        }
    }

    fn boxed(x: f64, y: f64, hx: f64, hy: f64, heading: f64) -> Shape {
        Shape::Box(Obb {
            center: Vec2::new(x, y),
            half: Vec2::new(hx, hy),
            heading,
        })
    }

    fn sample_obstacles() -> Vec<Obstacle> {
        vec![
            obstacle_of(
                ObstacleKind::Building,
                boxed(10.0, 20.0, 8.0, 6.0, 0.0),
                18.0,
                5,
            ),
            obstacle_of(
                ObstacleKind::Building,
                boxed(-4.0, 3.0, 5.0, 9.0, 0.4),
                7.0,
                12,
            ),
            obstacle_of(ObstacleKind::Wall, boxed(0.0, 0.0, 6.0, 0.15, 0.0), 2.0, 1),
            obstacle_of(ObstacleKind::Fence, boxed(1.0, 2.0, 0.1, 7.3, 0.0), 1.4, 2),
            obstacle_of(ObstacleKind::StreetLight, disc(3.0, 4.0, 0.12), 6.0, 0),
            obstacle_of(ObstacleKind::SignPole, disc(3.0, 5.0, 0.08), 2.6, 0),
            obstacle_of(ObstacleKind::SignPole, disc(3.0, 6.0, 0.08), 2.6, 1),
            obstacle_of(ObstacleKind::SignPole, disc(3.0, 7.0, 0.08), 2.6, 2),
            obstacle_of(ObstacleKind::Tree, disc(-2.0, 1.0, 0.25), 7.5, 3),
            obstacle_of(ObstacleKind::Bench, boxed(5.0, 5.0, 0.9, 0.3, 1.2), 0.8, 4),
            obstacle_of(ObstacleKind::Bollard, disc(6.0, 6.0, 0.1), 0.9, 0),
            obstacle_of(ObstacleKind::TrafficLightPole, disc(6.0, 7.0, 0.12), 4.5, 0),
        ]
    }

    /// A built thing: its name, its mesh, and the instance each thing label must carry.
    type Case = (String, Mesh, Vec<(u8, u32)>);

    /// One mesh per builder call.
    fn every_thing() -> Vec<Case> {
        let mut out = Vec::new();
        for (k, kind) in VehicleKind::ALL.into_iter().enumerate() {
            for lights in [false, true] {
                let mut m = Mesh::default();
                let inst = 7 + k as u32;
                vehicle(
                    &mut m,
                    kind,
                    Vec2::new(3.0, -2.0),
                    0.7,
                    k as u32 * 3,
                    inst,
                    Some(40 + k as u32),
                    1.3,
                    lights,
                );
                out.push((
                    format!("{kind:?} lights {lights}"),
                    m,
                    vec![(vehicle_label(kind), inst), (id::RIDER, 40 + k as u32)],
                ));
            }
        }
        let mut m = Mesh::default();
        person(
            &mut m,
            Vec2::new(1.0, 1.0),
            2.0,
            1.72,
            0.26,
            0.9,
            11,
            0.15,
            3,
        );
        out.push(("person".into(), m, vec![(id::PERSON, 3)]));
        for o in sample_obstacles() {
            let mut m = Mesh::default();
            obstacle(&mut m, &o, 0.15);
            out.push((format!("{:?}", o.kind), m, vec![]));
        }
        for lit in [false, true] {
            let mut m = Mesh::default();
            street_light(&mut m, Vec2::new(0.0, 0.0), 6.0, 0.15, lit);
            out.push((format!("street light lit {lit}"), m, vec![]));
        }
        let mut m = Mesh::default();
        traffic_light(
            &mut m,
            Vec2::new(2.0, 2.0),
            0.15,
            1.0,
            Some(LampState::Green),
            Some((2.5, LampState::Red)),
        );
        out.push(("traffic light".into(), m, vec![]));
        out
    }

    fn bounds(m: &Mesh, keep: impl Fn(u32) -> bool) -> (Vec3, Vec3) {
        let mut lo = Vec3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        for t in m.triangles.iter().filter(|t| keep(t.surface)) {
            for v in t.v {
                lo = Vec3::new(lo.x.min(v.x), lo.y.min(v.y), lo.z.min(v.z));
                hi = Vec3::new(hi.x.max(v.x), hi.y.max(v.y), hi.z.max(v.z));
            }
        }
        (lo, hi)
    }

    fn signed_volume(m: &Mesh) -> f64 {
        m.triangles
            .iter()
            .map(|t| t.v[0].dot(t.v[1].cross(t.v[2])) / 6.0)
            .sum()
    }

    /// Moller-Trumbore: whether the ray from `o` along `d` meets triangle `t` ahead.
    fn ray_hits(o: Vec3, d: Vec3, t: &crate::mesh::Triangle) -> bool {
        let (e1, e2) = (t.v[1] - t.v[0], t.v[2] - t.v[0]);
        let p = d.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-12 {
            return false;
        }
        let s = o - t.v[0];
        let u = s.dot(p) / det;
        let q = s.cross(e1);
        let v = d.dot(q) / det;
        u >= 0.0 && v >= 0.0 && u + v <= 1.0 && e2.dot(q) / det > 0.0
    }

    fn vertices_with_label(m: &Mesh, label: u8) -> Vec<Vec3> {
        m.triangles
            .iter()
            .filter(|t| m.surfaces[t.surface as usize].label == label)
            .flat_map(|t| t.v)
            .collect()
    }

    #[test]
    fn every_surface_is_valid_used_and_labelled_by_the_rules() {
        for (name, m, instances) in every_thing() {
            assert!(
                !m.triangles.is_empty() || name == "TrafficLightPole",
                "{name}: empty"
            );
            let mut used = vec![false; m.surfaces.len()];
            for t in &m.triangles {
                assert!(
                    (t.surface as usize) < m.surfaces.len(),
                    "{name}: surface {} out of range",
                    t.surface
                );
                used[t.surface as usize] = true;
                assert!(
                    t.v.iter()
                        .all(|v| v.x.is_finite() && v.y.is_finite() && v.z.is_finite()),
                    "{name}: {t:?}"
                );
            }
            assert!(
                used.iter().all(|&u| u),
                "{name}: a surface without triangles"
            );
            for s in &m.surfaces {
                assert!(
                    labels::label(s.label).is_some(),
                    "{name}: label {}",
                    s.label
                );
                if THINGS.contains(&s.label) {
                    let want = instances
                        .iter()
                        .find(|(l, _)| *l == s.label)
                        .map(|&(_, i)| i);
                    assert!(want.is_some(), "{name}: unexpected thing label {}", s.label);
                    assert_eq!(s.instance, want, "{name}: label {}", s.label);
                } else {
                    assert_eq!(
                        s.instance, None,
                        "{name}: stuff label {} has an instance",
                        s.label
                    );
                }
                let a = s.material.albedo;
                assert!(
                    a.iter().all(|c| (0.0..=1.0).contains(c)),
                    "{name}: albedo {a:?}"
                );
                assert!((0.0..=1.0).contains(&s.material.emissive), "{name}");
            }
        }
    }

    #[test]
    fn vehicles_fill_their_footprint_and_stay_inside_it() {
        for kind in VehicleKind::ALL {
            let (l, w, h) = kind.dimensions();
            for (k, heading) in [0.0, 0.7, -2.3, PI].into_iter().enumerate() {
                let pos = Vec2::new(-5.0 + k as f64, 12.0);
                let mut m = Mesh::default();
                vehicle(
                    &mut m,
                    kind,
                    pos,
                    heading,
                    k as u32,
                    1,
                    Some(2),
                    0.37 * k as f64,
                    true,
                );
                let (ax, ay) = (Vec2::from_angle(heading), Vec2::from_angle(heading).perp());
                let (mut max_x, mut max_y, mut min_z, mut max_z) =
                    (0.0f64, 0.0f64, f64::INFINITY, 0.0f64);
                for v in m.triangles.iter().flat_map(|t| t.v) {
                    let d = v.xy() - pos;
                    max_x = max_x.max(d.dot(ax).abs());
                    max_y = max_y.max(d.dot(ay).abs());
                    min_z = min_z.min(v.z);
                    max_z = max_z.max(v.z);
                }
                let tag = format!("{kind:?} at heading {heading}");
                assert!(
                    max_x <= l / 2.0 + 0.05 && max_x >= l / 2.0 - 0.05,
                    "{tag}: length {max_x}"
                );
                assert!(
                    max_y <= w / 2.0 + 0.05 && max_y >= w / 2.0 - 0.15,
                    "{tag}: width {max_y}"
                );
                assert!((-1e-9..0.01).contains(&min_z), "{tag}: bottom {min_z}");
                assert!(max_z <= h + 0.05 && max_z >= h - 0.05, "{tag}: top {max_z}");
            }
        }
    }

    #[test]
    fn parked_vehicles_are_vehicles_at_rest() {
        for kind in [VehicleKind::Car, VehicleKind::Truck] {
            let (l, w, _) = kind.dimensions();
            let p = ParkedVehicle {
                kind,
                footprint: Obb {
                    center: Vec2::new(4.0, 9.0),
                    half: Vec2::new(l / 2.0, w / 2.0),
                    heading: -1.1,
                },
                style: 6,
                occluder: false,
            };
            let (mut a, mut b) = (Mesh::default(), Mesh::default());
            parked(&mut a, &p, 5);
            vehicle(
                &mut b,
                kind,
                p.footprint.center,
                p.footprint.heading,
                6,
                5,
                None,
                0.0,
                false,
            );
            assert_eq!(a.triangles, b.triangles);
            assert_eq!(a.surfaces, b.surfaces);
            assert!(a.surfaces.iter().all(|s| s.material.emissive == 0.0));
            // Parked narrower than it drives (a truck in a 2.1 m strip), it is drawn so.
            let narrow = ParkedVehicle {
                footprint: Obb {
                    center: Vec2::ZERO,
                    half: Vec2::new(l / 2.0, 1.05f64.min(w / 2.0)),
                    heading: 0.0,
                },
                ..p
            };
            let mut m = Mesh::default();
            parked(&mut m, &narrow, 5);
            let (lo, hi) = bounds(&m, |_| true);
            assert!(
                lo.y >= -narrow.footprint.half.y - 1e-9 && hi.y <= narrow.footprint.half.y + 1e-9,
                "{kind:?}: {lo:?} {hi:?}"
            );
            assert!((hi.x - lo.x - l).abs() < 1e-9, "{kind:?}: {lo:?} {hi:?}");
        }
    }

    #[test]
    fn vehicles_and_benches_are_solid_at_their_sides_from_their_side_bottom_up() {
        // Horizontal rays aimed square at a long side (a bench's back), just above the side
        // bottom, meet the body within its inset of the footprint's side; just below it,
        // somewhere along the side they pass under it: the height is the highest bottom of
        // the sides, not lower, and (checked here for the box bodies) not higher.
        let mut cases = Vec::new();
        for kind in [VehicleKind::Car, VehicleKind::Truck, VehicleKind::Bus] {
            let mut m = Mesh::default();
            vehicle(&mut m, kind, Vec2::ZERO, 0.0, 0, 1, None, 0.0, false);
            let (l, w, _) = kind.dimensions();
            cases.push((format!("{kind:?}"), m, l, w, side_bottom_m(kind)));
        }
        let mut m = Mesh::default();
        let bench = obstacle_of(ObstacleKind::Bench, boxed(0.0, 0.0, 0.9, 0.3, 0.0), 0.8, 0);
        obstacle(&mut m, &bench, 0.0);
        cases.push(("bench".into(), m, 1.8, 0.6, BENCH_SIDE_BOTTOM_M));
        for (name, m, l, w, bottom) in cases {
            let meets_side = |x: f64, z: f64| {
                let (o, d) = (Vec3::new(x, w, z), Vec3::new(0.0, -1.0, 0.0));
                m.triangles.iter().any(|t| {
                    ray_hits(o, d, t) && {
                        let n = (t.v[1] - t.v[0]).cross(t.v[2] - t.v[0]);
                        let depth = (t.v[0] - o).dot(n) / d.dot(n);
                        depth <= w / 2.0 + BODY_INSET + 0.01
                    }
                })
            };
            let xs: Vec<f64> = (0..=100)
                .map(|k| (k as f64 / 100.0 - 0.5) * (l - 0.2))
                .collect();
            let above = xs.iter().filter(|&&x| meets_side(x, bottom + 0.02)).count();
            assert!(
                above >= 95,
                "{name}: side met at {above} of 101 points above {bottom} m"
            );
            let below = xs.iter().filter(|&&x| meets_side(x, bottom - 0.02)).count();
            assert!(below < 95, "{name}: the side reaches below {bottom} m");
        }
    }

    #[test]
    fn headlights_glow_only_when_on() {
        for kind in VehicleKind::ALL {
            for on in [false, true] {
                let mut m = Mesh::default();
                vehicle(&mut m, kind, Vec2::ZERO, 0.0, 0, 0, Some(1), 0.0, on);
                let glowing = m
                    .surfaces
                    .iter()
                    .filter(|s| s.material.emissive > 0.0)
                    .count();
                assert_eq!(glowing, if on { 2 } else { 0 }, "{kind:?} on {on}");
            }
        }
    }

    #[test]
    fn two_wheelers_carry_a_rider_only_when_given_one() {
        for kind in [VehicleKind::Motorcycle, VehicleKind::Bicycle] {
            let (mut with, mut without) = (Mesh::default(), Mesh::default());
            vehicle(&mut with, kind, Vec2::ZERO, 0.0, 0, 0, Some(9), 0.0, false);
            vehicle(&mut without, kind, Vec2::ZERO, 0.0, 0, 0, None, 0.0, false);
            assert!(
                !vertices_with_label(&with, id::RIDER).is_empty(),
                "{kind:?}"
            );
            assert!(
                without.surfaces.iter().all(|s| s.label != id::RIDER),
                "{kind:?}"
            );
        }
        for kind in [VehicleKind::Car, VehicleKind::Truck, VehicleKind::Bus] {
            let mut m = Mesh::default();
            vehicle(&mut m, kind, Vec2::ZERO, 0.0, 0, 0, Some(9), 0.0, false);
            assert!(m.surfaces.iter().all(|s| s.label != id::RIDER), "{kind:?}");
        }
    }

    #[test]
    fn cyclists_pedal_motorcyclists_sit_still_and_wheels_roll() {
        let rider_and_tyres = |kind: VehicleKind, phase: f64| {
            let mut m = Mesh::default();
            vehicle(
                &mut m,
                kind,
                Vec2::new(1.0, 2.0),
                0.3,
                0,
                0,
                Some(1),
                phase,
                false,
            );
            let tyres: Vec<Vec3> = m
                .triangles
                .iter()
                .filter(|t| m.surfaces[t.surface as usize].material == RUBBER)
                .flat_map(|t| t.v)
                .collect();
            (vertices_with_label(&m, id::RIDER), tyres)
        };
        let (bike0, bike_tyres0) = rider_and_tyres(VehicleKind::Bicycle, 0.0);
        let (bike1, bike_tyres1) = rider_and_tyres(VehicleKind::Bicycle, 1.0);
        assert_ne!(bike0, bike1);
        assert_ne!(bike_tyres0, bike_tyres1);
        let (moto0, _) = rider_and_tyres(VehicleKind::Motorcycle, 0.0);
        let (moto1, _) = rider_and_tyres(VehicleKind::Motorcycle, 1.0);
        assert_eq!(moto0, moto1);
        // Feet stay on the pedals: some rider vertex is near each pedal all the way round.
        for phase in [0.0, 1.0, 2.5, 4.0, 5.5] {
            let (rider, _) = rider_and_tyres(VehicleKind::Bicycle, phase);
            let f = LocalAxes::new(Vec2::new(1.0, 2.0), 0.3, 0.0);
            for pedal in bike_pedals(phase * BIKE_CRANK_PER_WHEEL) {
                let p = f.point(pedal);
                let near = rider
                    .iter()
                    .map(|v| (*v - p).norm())
                    .fold(f64::INFINITY, f64::min);
                assert!(near < 0.1, "phase {phase}: foot {near} m from the pedal");
            }
        }
    }

    #[test]
    fn building_fills_its_box_exactly() {
        for (shape, height, base_z) in [
            (boxed(10.0, 20.0, 8.0, 6.0, 0.0), 18.0, 0.15),
            (boxed(-4.0, 3.0, 5.0, 9.0, 0.4), 7.0, 0.0),
        ] {
            let Shape::Box(obb) = shape else {
                unreachable!()
            };
            let mut m = Mesh::default();
            obstacle(
                &mut m,
                &obstacle_of(ObstacleKind::Building, shape, height, 3),
                base_z,
            );
            let (lo, hi) = bounds(&m, |_| true);
            let cs = obb.corners();
            let min = |f: fn(&Vec2) -> f64| cs.iter().map(f).fold(f64::INFINITY, f64::min);
            let max = |f: fn(&Vec2) -> f64| cs.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
            let want_lo = Vec3::new(min(|c| c.x), min(|c| c.y), base_z);
            let want_hi = Vec3::new(max(|c| c.x), max(|c| c.y), base_z + height);
            assert!(
                (lo - want_lo).norm() < 1e-9 && (hi - want_hi).norm() < 1e-9,
                "{lo:?} {hi:?}"
            );
            // Walls and roof face outwards.
            let c = Vec3::from_xy(obb.center, base_z + height / 2.0);
            for t in &m.triangles {
                let n = (t.v[1] - t.v[0]).cross(t.v[2] - t.v[0]);
                let centroid = (t.v[0] + t.v[1] + t.v[2]) * (1.0 / 3.0);
                assert!(n.dot(centroid - c) > 0.0, "{t:?} faces inwards");
            }
            assert!(matches!(
                m.surfaces[0].material.texture,
                Texture::Facade { style: 3 }
            ));
        }
    }

    #[test]
    fn primitives_wind_outwards() {
        // A closed mesh wound counter-clockwise from outside has a positive signed volume
        // equal to its volume, wherever it is.
        let f = LocalAxes::new(Vec2::new(3.0, -7.0), 2.2, 0.4);
        let mut m = Mesh::default();
        f.block(
            &mut m,
            Vec3::new(-1.0, -0.5, 0.0),
            Vec3::new(1.0, 0.5, 2.0),
            0,
        );
        assert!((signed_volume(&m) - 4.0).abs() < 1e-9);
        for (a, b) in [
            (Z, -Z),
            (-Z, Z),
            (X, Y),
            (Y, -Y),
            (Vec3::new(0.3, -0.2, 1.0), Vec3::new(-0.4, 0.5, -0.7)),
        ] {
            let mut m = Mesh::default();
            f.segment(&mut m, a, b, 0.1, 0.2, 0);
            let want = 0.2 * 0.4 * (b - a).norm();
            assert!(
                (signed_volume(&m) - want).abs() < 1e-9,
                "segment {a:?} {b:?}: {}",
                signed_volume(&m)
            );
        }
        let polygon = |r: f64, n: usize| 0.5 * n as f64 * r * r * sin(2.0 * PI / n as f64);
        let mut m = Mesh::default();
        f.wheel(&mut m, Vec3::new(1.0, 1.0, 0.5), 0.5, 0.1, 0.3, 0);
        assert!((signed_volume(&m) - polygon(0.5, WHEEL_SIDES) * 0.2).abs() < 1e-9);
        let mut m = Mesh::default();
        column(&mut m, Vec2::new(-2.0, 5.0), 1.5, 1.0, 3.0, 8, 0.2, 0);
        assert!((signed_volume(&m) - polygon(1.5, 8) * 2.0).abs() < 1e-9);
        let mut m = Mesh::default();
        f.tapered(
            &mut m,
            Section {
                back: -1.0,
                front: 1.0,
                half_width: 1.0,
                z: 0.0,
            },
            Section {
                back: -1.0,
                front: 1.0,
                half_width: 1.0,
                z: 1.0,
            },
            0,
        );
        assert!((signed_volume(&m) - 4.0).abs() < 1e-9);
        // Whole people and vehicles are unions of such parts: positive volume.
        for kind in VehicleKind::ALL {
            let mut m = Mesh::default();
            vehicle(
                &mut m,
                kind,
                Vec2::new(50.0, -20.0),
                1.0,
                0,
                0,
                Some(1),
                0.5,
                false,
            );
            assert!(signed_volume(&m) > 0.0, "{kind:?}");
        }
    }

    #[test]
    fn person_walks_and_is_as_tall_as_asked() {
        let build = |phase: f64| {
            let mut m = Mesh::default();
            person(
                &mut m,
                Vec2::new(2.0, 3.0),
                0.8,
                1.81,
                0.27,
                phase,
                4,
                0.15,
                0,
            );
            m
        };
        let (a, b) = (build(0.0), build(PI / 2.0));
        assert_eq!(a.triangles.len(), b.triangles.len());
        let moved = a
            .triangles
            .iter()
            .zip(&b.triangles)
            .filter(|(s, t)| s.v != t.v)
            .count();
        assert!(moved >= 4 * 12, "only {moved} triangles moved");
        for m in [&a, &b] {
            let (lo, hi) = bounds(m, |_| true);
            assert!((hi.z - 0.15 - 1.81).abs() <= 0.01, "top {}", hi.z);
            assert!(
                lo.z >= 0.15 - 0.01 && lo.z <= 0.15 + 0.01,
                "bottom {}",
                lo.z
            );
            assert!((hi.xy() - Vec2::new(2.0, 3.0)).norm() < 1.0);
        }
        // At phase pi/2 the left foot (+y side) is ahead: the frontmost vertex is well
        // forward of the body, at phase 0 the body is upright.
        let reach = |m: &Mesh| {
            m.triangles
                .iter()
                .flat_map(|t| t.v)
                .map(|v| (v.xy() - Vec2::new(2.0, 3.0)).dot(Vec2::from_angle(0.8)))
                .fold(f64::NEG_INFINITY, f64::max)
        };
        assert!(
            reach(&b) > 0.3 && reach(&a) < 0.2,
            "{} {}",
            reach(&a),
            reach(&b)
        );
        // Same clothes and skin at every phase.
        assert_eq!(a.surfaces, b.surfaces);
    }

    #[test]
    fn traffic_light_lights_only_the_current_lamp() {
        let glowing = |state: Option<LampState>, ped: Option<(f64, LampState)>| {
            let mut m = Mesh::default();
            traffic_light(&mut m, Vec2::new(1.0, 1.0), 0.15, 0.5, state, ped);
            assert!(m.surfaces.iter().all(|s| s.instance.is_none()));
            m.surfaces
                .iter()
                .filter(|s| s.material.emissive > 0.0)
                .map(|s| s.material.albedo)
                .collect::<Vec<_>>()
        };
        let red = |a: &Rgb| a[0] > 2.0 * a[1] && a[0] > 2.0 * a[2];
        let green = |a: &Rgb| a[1] > a[0] && a[1] > a[2];
        let yellow = |a: &Rgb| a[0] > 0.5 && a[1] > 0.3 && a[2] < 0.2;
        let lit = glowing(Some(LampState::Red), None);
        assert!(lit.len() == 1 && red(&lit[0]), "{lit:?}");
        let lit = glowing(Some(LampState::Green), None);
        assert!(lit.len() == 1 && green(&lit[0]), "{lit:?}");
        let lit = glowing(Some(LampState::Yellow), None);
        assert!(lit.len() == 1 && yellow(&lit[0]), "{lit:?}");
        assert!(glowing(Some(LampState::Off), None).is_empty());
        assert!(glowing(None, None).is_empty());
        let lit = glowing(Some(LampState::Red), Some((2.0, LampState::Green)));
        assert!(lit.len() == 2 && red(&lit[0]) && green(&lit[1]), "{lit:?}");
        let lit = glowing(None, Some((2.0, LampState::Red)));
        assert!(lit.len() == 1 && red(&lit[0]), "{lit:?}");
        assert!(glowing(Some(LampState::Off), Some((2.0, LampState::Off))).is_empty());
    }

    #[test]
    fn signal_lamps_stand_proud_of_their_housing_towards_the_viewer() {
        let (pole, yaw) = (Vec2::new(4.0, -1.0), 2.0);
        let mut m = Mesh::default();
        traffic_light(
            &mut m,
            pole,
            0.0,
            yaw,
            Some(LampState::Red),
            Some((yaw - PI / 2.0, LampState::Green)),
        );
        // Housings are the dark traffic-light surfaces; the rest are lamps.
        for (dir, z_range) in [(yaw, (3.0, 4.5)), (yaw - PI / 2.0, (2.0, 3.0))] {
            let d = Vec2::from_angle(dir);
            let reach = |is_lamp: bool| {
                m.triangles
                    .iter()
                    .filter(|t| {
                        let s = &m.surfaces[t.surface as usize];
                        s.label == id::TRAFFIC_LIGHT && (s.material != HOUSING) == is_lamp
                    })
                    .flat_map(|t| t.v)
                    .filter(|v| v.z > z_range.0 && v.z < z_range.1)
                    .map(|v| (v.xy() - pole).dot(d))
                    .fold(f64::NEG_INFINITY, f64::max)
            };
            let (housing, lamps) = (reach(false), reach(true));
            assert!(
                lamps - housing > 0.01 && lamps - housing < 0.1,
                "housing {housing}, lamps {lamps}"
            );
        }
        let (_, hi) = bounds(&m, |_| true);
        assert!((hi.z - SIGNAL_POLE_HEIGHT).abs() < 1e-9);
    }

    #[test]
    fn fence_can_be_seen_through() {
        let o = obstacle_of(ObstacleKind::Fence, boxed(0.0, 0.0, 0.1, 5.0, 0.0), 1.4, 0);
        let mut m = Mesh::default();
        obstacle(&mut m, &o, 0.15);
        // 10 m of fence: 5 gaps of 2 m, 6 posts and 2 rails.
        assert_eq!(m.triangles.len(), (6 + 2) * 12);
        // Whether a horizontal ray across the fence (along +x, at height z above y) hits it.
        let blocked = |y: f64, z: f64| {
            m.triangles
                .iter()
                .any(|t| ray_hits(Vec3::new(-1.0, y, z), X, t))
        };
        let z = |above: f64| 0.15 + above;
        // Between two posts and between the rails one sees through.
        assert!(!blocked(-4.0, z(0.7)));
        assert!(!blocked(4.0, z(1.0)));
        // Rails and posts block the view.
        assert!(blocked(-4.0, z(0.2 * 1.4)));
        assert!(blocked(-4.0, z(0.9 * 1.4)));
        assert!(blocked(-5.0 + 0.04, z(0.7)));
        assert!(blocked(5.0 - 0.04, z(0.7)));
    }

    #[test]
    fn trees_are_vegetation_with_a_leafy_crown() {
        let o = obstacle_of(ObstacleKind::Tree, disc(5.0, 5.0, 0.25), 8.0, 2);
        let mut m = Mesh::default();
        obstacle(&mut m, &o, 0.15);
        assert!(m.surfaces.iter().all(|s| s.label == id::VEGETATION));
        let leafy = |s: u32| m.surfaces[s as usize].material.texture == Texture::Foliage;
        let (lo, hi) = bounds(&m, leafy);
        assert!((lo.z - (0.15 + 0.35 * 8.0)).abs() < 1e-9 && (hi.z - 8.15).abs() < 1e-9);
        let crown = 0.5 * (hi.x - lo.x);
        assert!((1.2..=2.0 + 1e-9).contains(&crown), "crown radius {crown}");
        let (tlo, thi) = bounds(&m, |s| !leafy(s));
        assert!(
            (tlo.z - 0.15).abs() < 1e-9 && thi.z > lo.z,
            "trunk {tlo:?} {thi:?}"
        );
    }

    #[test]
    fn furniture_labels() {
        let labels_of = |o: &Obstacle| {
            let mut m = Mesh::default();
            obstacle(&mut m, o, 0.0);
            let mut ls: Vec<u8> = m.surfaces.iter().map(|s| s.label).collect();
            ls.dedup();
            ls
        };
        let all = sample_obstacles();
        let of = |k: ObstacleKind| labels_of(all.iter().find(|o| o.kind == k).unwrap());
        assert_eq!(labels::label(id::STATIC).unwrap().name, "static");
        assert_eq!(of(ObstacleKind::Bench), vec![id::STATIC]);
        assert_eq!(of(ObstacleKind::Bollard), vec![id::POLE]);
        assert_eq!(of(ObstacleKind::StreetLight), vec![id::POLE]);
        assert_eq!(of(ObstacleKind::SignPole), vec![id::POLE, id::TRAFFIC_SIGN]);
        assert_eq!(of(ObstacleKind::Wall), vec![id::WALL]);
        assert_eq!(of(ObstacleKind::Fence), vec![id::FENCE]);
        assert!(of(ObstacleKind::TrafficLightPole).is_empty());
        // A lit street light glows, an unlit one does not.
        for lit in [false, true] {
            let mut m = Mesh::default();
            street_light(&mut m, Vec2::ZERO, 6.0, 0.15, lit);
            assert_eq!(m.surfaces.iter().any(|s| s.material.emissive > 0.0), lit);
        }
    }

    #[test]
    fn styles_vary_colours() {
        let body = |style: u32| {
            let mut m = Mesh::default();
            vehicle(
                &mut m,
                VehicleKind::Car,
                Vec2::ZERO,
                0.0,
                style,
                0,
                None,
                0.0,
                false,
            );
            m.surfaces[0].material.albedo
        };
        let cars: Vec<Rgb> = (0..CAR_PAINT.len() as u32).map(body).collect();
        assert!(cars.windows(2).all(|w| w[0] != w[1]));
        let clothes = |style: u32| {
            let mut m = Mesh::default();
            person(&mut m, Vec2::ZERO, 0.0, 1.7, 0.25, 0.0, style, 0.0, 0);
            (
                m.surfaces[0].material.albedo,
                m.surfaces[1].material.albedo,
                m.surfaces[2].material.albedo,
            )
        };
        let mut seen: Vec<(Rgb, Rgb, Rgb)> = (0..32).map(clothes).collect();
        seen.sort_by(|a, b| a.partial_cmp(b).unwrap());
        seen.dedup();
        assert!(
            seen.len() >= 20,
            "only {} distinct outfits in 32 styles",
            seen.len()
        );
    }

    #[test]
    fn building_twice_gives_identical_meshes() {
        let scene = || {
            let mut m = Mesh::default();
            for (k, kind) in VehicleKind::ALL.into_iter().enumerate() {
                vehicle(
                    &mut m,
                    kind,
                    Vec2::new(k as f64 * 3.1, 0.7),
                    0.3 * k as f64,
                    k as u32,
                    k as u32,
                    Some(9),
                    2.1,
                    k % 2 == 0,
                );
            }
            person(&mut m, Vec2::new(1.0, 2.0), 0.4, 1.7, 0.25, 1.9, 5, 0.15, 1);
            for o in sample_obstacles() {
                obstacle(&mut m, &o, 0.15);
            }
            traffic_light(
                &mut m,
                Vec2::new(3.0, 3.0),
                0.15,
                0.2,
                Some(LampState::Yellow),
                Some((1.0, LampState::Green)),
            );
            m
        };
        let (a, b) = (scene(), scene());
        assert_eq!(a.surfaces, b.surfaces);
        assert_eq!(a.triangles.len(), b.triangles.len());
        let bits = |m: &Mesh| -> Vec<u64> {
            m.triangles
                .iter()
                .flat_map(|t| t.v)
                .flat_map(|v| [v.x, v.y, v.z])
                .map(f64::to_bits)
                .collect()
        };
        assert_eq!(bits(&a), bits(&b));
        assert!(
            a.triangles
                .iter()
                .zip(&b.triangles)
                .all(|(s, t)| s.surface == t.surface)
        );
    }

    #[test]
    fn triangle_budget() {
        // Guards against a builder silently growing; prints the counts for the record.
        let count = |f: &dyn Fn(&mut Mesh)| {
            let mut m = Mesh::default();
            f(&mut m);
            m.triangles.len()
        };
        let mut report = Vec::new();
        for kind in VehicleKind::ALL {
            report.push((
                format!("{kind:?}"),
                count(&|m| vehicle(m, kind, Vec2::ZERO, 0.0, 0, 0, Some(1), 0.0, false)),
            ));
        }
        report.push((
            "Person".into(),
            count(&|m| person(m, Vec2::ZERO, 0.0, 1.7, 0.25, 0.0, 0, 0.0, 0)),
        ));
        for o in sample_obstacles() {
            report.push((format!("{:?}", o.kind), count(&|m| obstacle(m, &o, 0.0))));
        }
        report.push((
            "TrafficLight (vehicle + pedestrian head)".into(),
            count(&|m| {
                traffic_light(
                    m,
                    Vec2::ZERO,
                    0.0,
                    0.0,
                    Some(LampState::Red),
                    Some((1.0, LampState::Red)),
                )
            }),
        ));
        for (name, n) in &report {
            eprintln!("{name}: {n} triangles");
            assert!(*n <= 800, "{name}: {n} triangles");
        }
    }
}
