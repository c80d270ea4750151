//! Point lights: street lamps and vehicle headlights, and the grid of the ground around the
//! camera that bins them so that a pixel sums only the lights that can reach it.

use super::*;

/// A light near the ground: a street light's lamp or a vehicle's headlight. Its light falls
/// off with the squared distance and fades smoothly to nothing at `range_m`; it casts no
/// shadows.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointLight {
    pub position: Vec3,
    /// Linear RGB, about [0, 1].
    pub color: [f32; 3],
    /// Light at 1 m, in the units of the sun's intensity.
    pub intensity: f32,
    pub range_m: f32,
    /// Unit axis of a spot light; zero for a light shining all round.
    pub direction: Vec3,
    /// Cosine of a spot's half angle.
    pub cone_cos: f32,
}

pub(super) const STREET_LAMP_COLOR: [f32; 3] = [1.0, 0.82, 0.58];
pub(super) const STREET_LAMP_INTENSITY: f32 = 14.0;
pub(super) const STREET_LAMP_RANGE_M: f32 = 18.0;
pub(super) const HEADLIGHT_COLOR: [f32; 3] = [1.0, 0.96, 0.86];
pub(super) const HEADLIGHT_INTENSITY: f32 = 25.0;
pub(super) const HEADLIGHT_RANGE_M: f32 = 30.0;
/// The light sits just under the lamp box that `things::street_light` draws.
pub(super) const STREET_LAMP_ALONG_ARM_M: f64 = crate::things::STREET_LAMP_ALONG_ARM_M;
pub(super) const STREET_LAMP_BELOW_TOP_M: f64 =
    crate::things::STREET_LAMP_BOTTOM_BELOW_TOP_M + 0.05;

impl PointLight {
    /// A light shining all round.
    pub fn omni(position: Vec3, color: [f32; 3], intensity: f32, range_m: f32) -> Self {
        Self {
            position,
            color,
            intensity,
            range_m,
            direction: Vec3::default(),
            cone_cos: -1.0,
        }
    }

    /// A street light's lamp at `position`, shining down (fading out 75 degrees off the
    /// vertical: nothing above the lamp is lit).
    pub fn street_lamp(position: Vec3) -> Self {
        Self {
            direction: Vec3::new(0.0, 0.0, -1.0),
            cone_cos: 0.26,
            ..Self::omni(
                position,
                STREET_LAMP_COLOR,
                STREET_LAMP_INTENSITY,
                STREET_LAMP_RANGE_M,
            )
        }
    }

    /// A headlight at `position` shining along `direction` (a 30 degree half-angle cone).
    pub fn headlight(position: Vec3, direction: Vec3) -> Self {
        Self {
            position,
            color: HEADLIGHT_COLOR,
            intensity: HEADLIGHT_INTENSITY,
            range_m: HEADLIGHT_RANGE_M,
            direction: direction.normalized(),
            cone_cos: 0.866,
        }
    }
}

/// The lamps of the town's street lights (where `things::street_light` hangs them).
pub fn street_lamps(town: &Town) -> Vec<PointLight> {
    town.obstacles
        .iter()
        .filter(|o| o.kind == ObstacleKind::StreetLight)
        .map(|o| {
            let center = match o.shape {
                Shape::Disc { center, .. } => center,
                Shape::Box(b) => b.center,
            };
            let z = crate::base_z(town, center) + o.height - STREET_LAMP_BELOW_TOP_M;
            PointLight::street_lamp(Vec3::from_xy(
                center + Vec2::new(STREET_LAMP_ALONG_ARM_M, 0.0),
                z,
            ))
        })
        .collect()
}

/// Appends the headlights of a vehicle of `kind` at `pos` facing `heading` (two for cars,
/// trucks and buses, one for motorcycles and bicycles, the bicycle's weaker).
pub fn vehicle_lamps(out: &mut Vec<PointLight>, kind: VehicleKind, pos: Vec2, heading: f64) {
    let (length, width, _) = kind.dimensions();
    let fwd = Vec2::from_angle(heading);
    let left = fwd.perp();
    let front = pos + fwd * (length / 2.0 + 0.05);
    let dir = Vec3::new(fwd.x, fwd.y, -0.08);
    match kind {
        VehicleKind::Car | VehicleKind::Truck | VehicleKind::Bus => {
            let z = if kind == VehicleKind::Car { 0.7 } else { 0.9 };
            let side = width / 2.0 - 0.35;
            for s in [-1.0, 1.0] {
                let p = front + left * (s * side);
                out.push(PointLight::headlight(Vec3::from_xy(p, z), dir));
            }
        }
        VehicleKind::Motorcycle => out.push(PointLight::headlight(Vec3::from_xy(front, 1.0), dir)),
        VehicleKind::Bicycle => {
            let mut l = PointLight::headlight(Vec3::from_xy(front, 0.9), dir);
            l.intensity *= 0.15;
            l.range_m = 15.0;
            out.push(l);
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub(super) struct Packed {
    pub(super) pos: Vec3,
    /// Position relative to the grid's origin (at z = 0), single precision.
    pub(super) rel: [f32; 3],
    /// Colour times intensity.
    pub(super) rgb: [f32; 3],
    pub(super) r2: f32,
    pub(super) inv_r2: f32,
    pub(super) dir: [f32; 3],
    pub(super) cone_cos: f32,
    pub(super) inv_cone: f32,
    pub(super) spot: bool,
}

pub(super) const LIGHT_CELL_M: f64 = 4.0;
pub(super) const MAX_LIGHT_CELLS: usize = 128;

/// A frame's point lights, each listed in the ground cells its range reaches.
#[derive(Clone, Debug, Default)]
pub(super) struct LightGrid {
    pub(super) lights: Vec<Packed>,
    pub(super) origin: Vec2,
    pub(super) inv_cell: f64,
    pub(super) width: usize,
    pub(super) height: usize,
    /// Cell k's lights are `items[start[k]..start[k + 1]]`.
    pub(super) start: Vec<u32>,
    pub(super) items: Vec<u32>,
}

impl LightGrid {
    /// The grid of the `lights` that may light what a camera at `eye` looking along
    /// `forward` (horizontal) sees: those within drawing range and not wholly behind it.
    pub(super) fn new(lights: &[PointLight], eye: Vec2, forward: Vec2) -> Self {
        let reach = crate::DRAW_RANGE_M;
        let fwd = forward.normalized();
        let packed: Vec<Packed> = lights
            .iter()
            .filter(|l| {
                let range = l.range_m as f64;
                let rel = l.position.xy() - eye;
                l.intensity > 0.0
                    && range > 0.0
                    && rel.norm() < reach + range
                    && rel.dot(fwd) > -(range + 5.0)
            })
            .map(|l| {
                let spot = l.direction.norm() > 0.0 && l.cone_cos > -1.0;
                let d = l.direction.normalized();
                Packed {
                    pos: l.position,
                    rel: [0.0; 3],
                    rgb: scale(l.color, l.intensity),
                    r2: l.range_m * l.range_m,
                    inv_r2: 1.0 / (l.range_m * l.range_m),
                    dir: [d.x as f32, d.y as f32, d.z as f32],
                    cone_cos: l.cone_cos,
                    inv_cone: 1.0 / (1.0 - l.cone_cos).max(1e-3),
                    spot,
                }
            })
            .collect();
        if packed.is_empty() {
            return Self::default();
        }
        let range = |l: &Packed| l.r2.sqrt() as f64;
        let (mut lo, mut hi) = (
            Vec2::new(f64::INFINITY, f64::INFINITY),
            Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        for l in &packed {
            let r = range(l);
            lo = Vec2::new(lo.x.min(l.pos.x - r), lo.y.min(l.pos.y - r));
            hi = Vec2::new(hi.x.max(l.pos.x + r), hi.y.max(l.pos.y + r));
        }
        let size = (hi.x - lo.x).max(hi.y - lo.y);
        let cell = LIGHT_CELL_M.max(size / MAX_LIGHT_CELLS as f64);
        let width = ((hi.x - lo.x) / cell) as usize + 1;
        let height = ((hi.y - lo.y) / cell) as usize + 1;
        let r_cell = cell * std::f64::consts::FRAC_1_SQRT_2;
        // Every (cell, light) pair where the light's range meets the cell and, for a spot
        // pointing sideways (a headlight), its cone may: the cone is widened by 5 degrees
        // for the spot's tilt and by the cell's angular radius (conservatively, since
        // cos(a + d) >= cos(a) - d and d <= pi/2 r_cell / distance).
        let (cos_m, sin_m) = (0.996_194_7, 0.087_155_74);
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        for (i, l) in packed.iter().enumerate() {
            let r = range(l);
            let r2 = l.r2 as f64;
            let x0 = ((l.pos.x - r - lo.x) / cell) as usize;
            let x1 = (((l.pos.x + r - lo.x) / cell) as usize).min(width - 1);
            let y0 = ((l.pos.y - r - lo.y) / cell) as usize;
            let y1 = (((l.pos.y + r - lo.y) / cell) as usize).min(height - 1);
            let horizontal = Vec2::new(l.dir[0] as f64, l.dir[1] as f64);
            let sideways = l.spot && horizontal.norm() >= 0.5;
            let h = horizontal.normalized();
            let cos_t = l.cone_cos as f64;
            let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
            let cos_w = cos_t * cos_m - sin_t * sin_m;
            let gap = |d: f64| (d.abs() - 0.5 * cell).max(0.0);
            for y in y0..=y1 {
                let cy = lo.y + (y as f64 + 0.5) * cell - l.pos.y;
                let gy = gap(cy);
                for x in x0..=x1 {
                    let cx = lo.x + (x as f64 + 0.5) * cell - l.pos.x;
                    let gx = gap(cx);
                    if gx * gx + gy * gy >= r2 {
                        continue;
                    }
                    if sideways {
                        let dist = (cx * cx + cy * cy).sqrt();
                        if cx * h.x + cy * h.y < cos_w * dist - std::f64::consts::FRAC_PI_2 * r_cell
                        {
                            continue;
                        }
                    }
                    pairs.push(((y * width + x) as u32, i as u32));
                }
            }
        }
        let mut start = vec![0u32; width * height + 1];
        for &(c, _) in &pairs {
            start[c as usize + 1] += 1;
        }
        for k in 1..start.len() {
            start[k] += start[k - 1];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; pairs.len()];
        for &(c, i) in &pairs {
            items[fill[c as usize] as usize] = i;
            fill[c as usize] += 1;
        }
        let mut packed = packed;
        for l in &mut packed {
            l.rel = [
                (l.pos.x - lo.x) as f32,
                (l.pos.y - lo.y) as f32,
                l.pos.z as f32,
            ];
        }
        Self {
            lights: packed,
            origin: lo,
            inv_cell: 1.0 / cell,
            width,
            height,
            start,
            items,
        }
    }

    pub(super) fn near(&self, p: Vec3) -> &[u32] {
        if self.lights.is_empty() {
            return &[];
        }
        let (x, y) = (
            (p.x - self.origin.x) * self.inv_cell,
            (p.y - self.origin.y) * self.inv_cell,
        );
        if !(x >= 0.0 && y >= 0.0) {
            return &[];
        }
        let (x, y) = (x as usize, y as usize);
        if x >= self.width || y >= self.height {
            return &[];
        }
        let k = y * self.width + x;
        &self.items[self.start[k] as usize..self.start[k + 1] as usize]
    }

    /// Adds the lamps' light on a surface at `p` with unit `normal`: 1/d^2, Lambert, a
    /// smooth fade to the range, the spot's cone.
    #[inline]
    pub(super) fn diffuse(&self, p: Vec3, normal: Vec3, out: &mut [f32; 3]) {
        if self.lights.is_empty() {
            return;
        }
        let q = self.local(p);
        let (nx, ny, nz) = (normal.x as f32, normal.y as f32, normal.z as f32);
        for &k in self.near(p) {
            let l = &self.lights[k as usize];
            let (dx, dy, dz) = (l.rel[0] - q[0], l.rel[1] - q[1], l.rel[2] - q[2]);
            let d2 = dx * dx + dy * dy + dz * dz;
            let along = nx * dx + ny * dy + nz * dz;
            if d2 >= l.r2 || along <= 0.0 {
                continue;
            }
            // along / d (Lambert) / (d^2 + 1) (falloff), with one root and one division.
            let soft = d2 + 1.0;
            let inv = 1.0 / (d2.sqrt() * soft);
            let fade = 1.0 - d2 * l.inv_r2;
            let mut k = along * fade * fade * inv;
            if l.spot {
                let c = -(dx * l.dir[0] + dy * l.dir[1] + dz * l.dir[2]) * inv * soft;
                let s = ((c - l.cone_cos) * l.inv_cone).min(1.0);
                if s <= 0.0 {
                    continue;
                }
                k *= s;
            }
            for (o, c) in out.iter_mut().zip(l.rgb) {
                *o += c * k;
            }
        }
    }

    /// Adds the lamps' glints seen in a wet surface at `p` along the unit mirror direction.
    pub(super) fn glints(&self, p: Vec3, mirror: Vec3, out: &mut [f32; 3]) {
        if self.lights.is_empty() {
            return;
        }
        let q = self.local(p);
        let (mx, my, mz) = (mirror.x as f32, mirror.y as f32, mirror.z as f32);
        for &k in self.near(p) {
            let l = &self.lights[k as usize];
            let (dx, dy, dz) = (l.rel[0] - q[0], l.rel[1] - q[1], l.rel[2] - q[2]);
            let d2 = dx * dx + dy * dy + dz * dz;
            let along = mx * dx + my * dy + mz * dz;
            // Within about 25 degrees of the mirror direction.
            if d2 >= l.r2 || along <= 0.0 || along * along <= 0.81 * d2 {
                continue;
            }
            let c = along / d2.sqrt();
            let c2 = c * c;
            let c8 = c2 * c2 * c2 * c2;
            let fade = 1.0 - d2 * l.inv_r2;
            let k = c8 * c8 * c8 * c8 * fade * fade * 4.0 / (d2 + 1.0);
            for (o, c) in out.iter_mut().zip(l.rgb) {
                *o += c * k;
            }
        }
    }

    /// A point relative to the grid's origin, single precision.
    pub(super) fn local(&self, p: Vec3) -> [f32; 3] {
        [
            (p.x - self.origin.x) as f32,
            (p.y - self.origin.y) as f32,
            p.z as f32,
        ]
    }
}
