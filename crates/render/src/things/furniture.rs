//! Buildings and street furniture: walls, fences, benches, street lights, sign poles and trees.

use super::*;

pub(super) const FENCE_POST_SPACING: f64 = 2.0;
pub(super) const FENCE_POST_HALF: f64 = 0.04;
pub(super) const FENCE_RAIL_HALF: f64 = 0.03;
/// Rail centres as fractions of the fence's height.
pub(super) const FENCE_RAILS: [f64; 2] = [0.2, 0.9];
pub(super) const BENCH_SEAT: (f64, f64) = (0.42, 0.47);
pub(super) const BENCH_BACK_BOTTOM: f64 = 0.55;
/// How high above the ground the bottom of a bench's outside is, at most (as
/// [`side_bottom_m`] for vehicles): its back rest's; the seat's front edge is lower, the legs
/// stand further in.
pub const BENCH_SIDE_BOTTOM_M: f64 = BENCH_BACK_BOTTOM;
pub(super) const BENCH_SLAT: f64 = 0.06;
pub(super) const BENCH_LEG_HALF: f64 = 0.03;
pub(super) const POLE_SIDES: usize = 8;
pub(super) const STREET_LIGHT_POLE_RADIUS: f64 = 0.08;
pub(super) const STREET_LIGHT_ARM: f64 = 1.4;
pub(super) const STREET_LAMP_LENGTH: f64 = 0.45;
/// Where a street light's lamp box is centred along its arm, from the pole's axis; the shader
/// puts the light there.
pub const STREET_LAMP_ALONG_ARM_M: f64 = STREET_LIGHT_ARM - STREET_LAMP_LENGTH / 2.0;
/// How far the lamp box's bottom hangs below the pole's top.
pub const STREET_LAMP_BOTTOM_BELOW_TOP_M: f64 = 0.2;
pub(super) const STREET_LIGHT_GLOW: f32 = 1.0;
pub(super) const SIGN_POLE_RADIUS: f64 = 0.04;
pub(super) const SIGN_SIZE: f64 = 0.6;
pub(super) const SIGN_THICKNESS: f64 = 0.03;
/// Which way a sign from `obstacle` faces. The obstacle record does not say where the road
/// is; at 45 degrees to the town's axis-aligned streets the panel is seen from every street.
pub(super) const SIGN_YAW: f64 = PI / 4.0;
pub(super) const TRUNK_FRACTION: f64 = 0.35;
pub(super) const CROWN_SIDES: usize = 8;
/// Tiers of a tree crown: bottom and top (fractions of the tree's height) and radius
/// (fraction of the crown's radius). They overlap so the crown has no gaps.
pub(super) const CROWN_TIERS: [(f64, f64, f64); 3] =
    [(0.35, 0.65, 1.0), (0.55, 0.85, 0.78), (0.75, 1.0, 0.55)];
pub(super) const CROWN_RADIUS: (f64, f64) = (1.4, 2.0);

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

pub(super) fn building(mesh: &mut Mesh, obb: &Obb, height: f64, style: u32, base_z: f64) {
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

pub(super) fn fence(mesh: &mut Mesh, obb: &Obb, height: f64, style: u32, base_z: f64) {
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

pub(super) fn bench(mesh: &mut Mesh, obb: &Obb, height: f64, style: u32, base_z: f64) {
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

pub(super) fn tree(
    mesh: &mut Mesh,
    center: Vec2,
    trunk_radius: f64,
    height: f64,
    style: u32,
    base_z: f64,
) {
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
