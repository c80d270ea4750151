//! The shield's flat-ground projection against the simulator's camera and renderer.
//!
//! For every ground pixel of rendered head-camera frames whose true ground point (from the
//! rendered depth) lies within 20 m, the shield's projection of the pixel centre must match:
//! - within 5 mm where the ground is at the level the person stands on;
//! - elsewhere (across a 15 cm kerb, or on a kerb's face) within the flat-ground error the
//!   docs state, |dz| / h of the distance, plus 5 mm; and exactly (5 mm) after scaling by
//!   (h - dz) / h, which is the geometry of a ray meeting a plane dz higher.

use std::sync::Arc;
use wayguard_core::labels::id;
use wayguard_core::math::wrap_angle;
use wayguard_render::raster::CURB_HEIGHT_M;
use wayguard_render::{Renderer, shade::Appearance};
use wayguard_shield::{CameraMount, GroundProjector};
use wayguard_sim::policy::{EgoPolicy, HeuristicPolicy};
use wayguard_sim::scenario::CameraConfig;
use wayguard_sim::{Env, Scenario};

const TOLERANCE_M: f64 = 0.005;

#[test]
fn projected_ground_pixels_match_the_rendered_ground_within_20_m() {
    let scenario = Scenario::load("signalized-crossing", None).unwrap();
    let cfg = CameraConfig {
        width: 256,
        height: 130,
        ..scenario.variants[0].camera.clone()
    };
    let mut env = Env::new(scenario).unwrap();
    let mut obs = env.reset(7).unwrap();
    let renderer = Renderer::new(Arc::clone(env.town()));
    let appearance = Appearance::draw(7);
    let mut policy = HeuristicPolicy::new(env.world().unwrap().ego_params);
    let (mut same_level, mut other_level, mut worst_flat) = (0usize, 0usize, 0.0f64);
    for decision in 0..240 {
        if decision % 12 == 0 {
            let world = env.world().unwrap();
            let frame = renderer.render(world, &cfg, &appearance);
            let camera = Renderer::camera(world, &cfg);
            let ego_z = if world.town.ground_at(world.ego.pos).is_raised() {
                CURB_HEIGHT_M
            } else {
                0.0
            };
            let h = camera.pose.position.z - ego_z;
            let projector = GroundProjector::new(&CameraMount {
                intrinsics: frame.intrinsics,
                height_m: h,
                pitch_rad: camera.pose.pitch,
                yaw_rad: wrap_angle(camera.pose.yaw - world.ego.heading),
            })
            .unwrap();
            for (k, &label) in frame.labels.iter().enumerate() {
                if !matches!(label, id::ROAD | id::SIDEWALK | id::PARKING | id::TERRAIN) {
                    continue;
                }
                let (u, v) = ((k % cfg.width) as f64 + 0.5, (k / cfg.width) as f64 + 0.5);
                let p = camera.pose.position + camera.ray(u, v) * frame.depth[k] as f64;
                let truth = (p.xy() - world.ego.pos).in_frame(world.ego.heading);
                if truth.norm() > 20.0 {
                    continue;
                }
                let dz = p.z - ego_z;
                let flat = projector
                    .pixel_to_ground(u, v)
                    .expect("a ground pixel looks down");
                let error = flat.distance(truth);
                if dz.abs() < 1e-6 {
                    same_level += 1;
                    assert!(
                        error < TOLERANCE_M,
                        "pixel {k}: {error} m off on level ground"
                    );
                } else {
                    other_level += 1;
                    let bound = dz.abs() / h * flat.norm() + TOLERANCE_M;
                    assert!(error <= bound, "pixel {k}: {error} m off, bound {bound} m");
                    let scaled = flat * ((h - dz) / h);
                    assert!(scaled.distance(truth) < TOLERANCE_M, "pixel {k}");
                    worst_flat = worst_flat.max(error / truth.norm());
                }
            }
        }
        let step = env.step(policy.act(&obs, env.town()));
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    assert!(
        same_level > 10_000,
        "{same_level} level ground pixels checked"
    );
    assert!(
        other_level > 100,
        "{other_level} pixels across a kerb checked"
    );
    // The kerb's error relative to the true distance, as the field's docs state it: at most
    // 0.15 / 1.45 (seen from the road, the camera 1.6 m up less its 3 cm bob).
    assert!(
        worst_flat <= 0.15 / (1.6 - 0.03 - 0.15) + 1e-3,
        "{worst_flat}"
    );
}
