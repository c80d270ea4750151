//! Traffic lights: a pole with a vehicle head and a pedestrian head, their lamps lit as the
//! signal shows.

use super::*;

pub(super) const SIGNAL_POLE_HEIGHT: f64 = 4.5;
pub(super) const SIGNAL_POLE_RADIUS: f64 = 0.07;
/// Vehicle head: centre height, half depth, half width, half height, lamp pitch, lamp radius.
pub(super) const VEHICLE_HEAD_Z: f64 = 3.95;
pub(super) const VEHICLE_HEAD_HALF: Vec3 = Vec3::new(0.12, 0.17, 0.46);
pub(super) const VEHICLE_LAMP_PITCH: f64 = 0.3;
pub(super) const VEHICLE_LAMP_RADIUS: f64 = 0.1;
pub(super) const PED_HEAD_Z: f64 = 2.5;
pub(super) const PED_HEAD_HALF: Vec3 = Vec3::new(0.1, 0.15, 0.25);
pub(super) const PED_LAMP_PITCH: f64 = 0.12;
pub(super) const PED_LAMP_HALF: f64 = 0.09;
/// How far the lamps stand proud of the housing's face, towards the viewer.
pub(super) const LAMP_PROTRUSION: f64 = 0.03;
pub(super) const SIGNAL_GLOW: f32 = 1.0;
pub(super) const SIGNAL_LAMP_SIDES: usize = 12;
pub(super) const HOUSING: Material = Material {
    albedo: [0.025, 0.025, 0.025],
    texture: Texture::Grain,
    emissive: 0.0,
};
pub(super) const RED_LIT: Rgb = [1.0, 0.08, 0.04];
pub(super) const RED_DARK: Rgb = [0.10, 0.015, 0.01];
pub(super) const YELLOW_LIT: Rgb = [1.0, 0.55, 0.02];
pub(super) const YELLOW_DARK: Rgb = [0.10, 0.06, 0.01];
pub(super) const GREEN_LIT: Rgb = [0.05, 1.0, 0.45];
pub(super) const GREEN_DARK: Rgb = [0.01, 0.08, 0.04];
pub(super) const WALK_LIT: Rgb = [0.45, 1.0, 0.7];
pub(super) const WALK_DARK: Rgb = [0.03, 0.06, 0.05];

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
pub(super) fn housing(mesh: &mut Mesh, f: &LocalAxes, z: f64, half: Vec3) -> f64 {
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
