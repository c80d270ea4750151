//! People: walkers in mid-stride, and the riders of bicycles and motorcycles.

use super::*;

pub(super) const LEG: f64 = 0.47;
pub(super) const TORSO_BOTTOM: f64 = 0.45;
pub(super) const SHOULDER: f64 = 0.80;
pub(super) const NECK_TOP: f64 = 0.88;
pub(super) const HEAD: f64 = 0.13;
/// Hair covers the top of the head, slightly wider than the face.
pub(super) const HAIR_CAP: f64 = 0.05;
pub(super) const HEAD_RADIUS: f64 = 0.05;
pub(super) const ARM: f64 = 0.37;
/// Peak leg swing of a walking gait, radians (about 25 degrees).
pub(super) const LEG_SWING: f64 = 0.44;
/// Arms swing less than legs.
pub(super) const ARM_SWING: f64 = 0.7;
// Widths as fractions of the walker's radius, so that the body fills its collision disc.
pub(super) const HIP_SPREAD: f64 = 0.34;
pub(super) const LEG_HALF: f64 = 0.24;
pub(super) const TORSO_HALF_WIDTH: f64 = 0.68;
pub(super) const TORSO_HALF_DEPTH: f64 = 0.42;
pub(super) const ARM_HALF: f64 = 0.16;
pub(super) const NECK_HALF: f64 = 0.18;
pub(super) const HEAD_SIDES: usize = 8;

/// Clothing and skin of a person or rider.
pub(super) struct Outfit {
    pub(super) top: u32,
    pub(super) bottom: u32,
    pub(super) skin: u32,
    pub(super) hair: u32,
}

impl Outfit {
    pub(super) fn new(mesh: &mut Mesh, label: u8, instance: u32, style: u32) -> Self {
        let hair = pick(&HAIR, style, SALT_HAIR);
        Self::with_head_cover(mesh, label, instance, style, paint(hair))
    }

    /// An outfit whose `hair` is `cover` (a helmet, say).
    pub(super) fn with_head_cover(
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
pub(super) fn head(
    mesh: &mut Mesh,
    f: &LocalAxes,
    x: f64,
    radius: f64,
    z0: f64,
    z1: f64,
    o: &Outfit,
) {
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

pub(super) const RIDER_THIGH: f64 = 0.46;
pub(super) const RIDER_SHIN: f64 = 0.46;
pub(super) const RIDER_LIMB_HALF: f64 = 0.06;
pub(super) const RIDER_TORSO_HALF_DEPTH: f64 = 0.11;
pub(super) const RIDER_TORSO_HALF_WIDTH: f64 = 0.18;
pub(super) const RIDER_ARM_HALF: f64 = 0.045;

/// Where a rider's body meets its vehicle, in the vehicle's frame.
pub(super) struct RiderPose {
    pub(super) hip: Vec3,
    pub(super) shoulder: Vec3,
    pub(super) hands: [Vec3; 2],
    pub(super) feet: [Vec3; 2],
}

pub(super) fn rider_body(mesh: &mut Mesh, f: &LocalAxes, p: &RiderPose, o: &Outfit) {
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

pub(super) fn bicycle_rider(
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

pub(super) fn motorcycle_rider(mesh: &mut Mesh, f: &LocalAxes, style: u32, instance: u32) {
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
