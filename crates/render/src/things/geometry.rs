//! The geometry every thing is built from: a thing's local axes (x along its heading, y to its
//! left, z up from its base) with the boxes, tapered boxes, prisms and wheels placed in them,
//! and the few free-standing solids (columns, hexahedra, rounded slabs, a knee's joint).

use super::*;

/// A thing's local frame: x along its heading, y to its left, z up from its base.
#[derive(Clone, Copy, Debug)]
pub(super) struct LocalAxes {
    pub(super) origin: Vec2,
    pub(super) base_z: f64,
    pub(super) x: Vec2,
    pub(super) y: Vec2,
}

/// A horizontal rectangle in a local frame, one end of a tapered box.
#[derive(Clone, Copy, Debug)]
pub(super) struct Section {
    pub(super) back: f64,
    pub(super) front: f64,
    pub(super) half_width: f64,
    pub(super) z: f64,
}

impl LocalAxes {
    pub(super) fn new(origin: Vec2, heading: f64, base_z: f64) -> Self {
        let x = Vec2::from_angle(heading);
        Self {
            origin,
            base_z,
            x,
            y: x.perp(),
        }
    }

    /// Local to world.
    pub(super) fn point(&self, l: Vec3) -> Vec3 {
        Vec3::from_xy(self.origin + self.x * l.x + self.y * l.y, self.base_z + l.z)
    }

    pub(super) fn dir(&self, l: Vec3) -> Vec3 {
        let d = self.x * l.x + self.y * l.y;
        Vec3::new(d.x, d.y, l.z)
    }

    /// A box aligned with the frame, from corner `lo` to corner `hi`.
    pub(super) fn block(&self, mesh: &mut Mesh, lo: Vec3, hi: Vec3, s: u32) {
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
    pub(super) fn block_pair(&self, mesh: &mut Mesh, lo: Vec3, hi: Vec3, s: u32) {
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
    pub(super) fn tapered(&self, mesh: &mut Mesh, bottom: Section, top: Section, s: u32) {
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
    pub(super) fn segment(
        &self,
        mesh: &mut Mesh,
        a: Vec3,
        b: Vec3,
        half_depth: f64,
        half_width: f64,
        s: u32,
    ) {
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
    pub(super) fn wheel(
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
    pub(super) fn axle(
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
pub(super) fn column(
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
pub(super) fn hexahedron(mesh: &mut Mesh, p: [Vec3; 8], s: u32) {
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
pub(super) fn round_slab(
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
pub(super) fn ring_angle(phase: f64, k: usize, sides: usize) -> f64 {
    phase + 2.0 * PI * k as f64 / sides as f64
}

/// The knee of a leg from `hip` to `foot` with the given bone lengths, bent forwards (+x)
/// in the x-z plane; on the hip-foot line when the leg is stretched.
pub(super) fn knee(hip: Vec3, foot: Vec3, thigh: f64, shin: f64) -> Vec3 {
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
