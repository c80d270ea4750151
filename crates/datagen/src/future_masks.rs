//! Ground-truth futures for the action shield: what a perfect forecaster would predict, and
//! what perfect perception would see now.
//!
//! The world is cloned and rolled forward `steps` decisions with the ego standing still
//! (the hypothesis under which a forecast is well defined: the person waits while the advice
//! is decided); after each decision every moving vehicle and walker is drawn into masks seen
//! from the *current* head camera, so that all steps share one image geometry. The shapes are
//! the simulator's own bodies, exactly: a vehicle is its footprint box extruded to its
//! kind's height, a walker a vertical cylinder of its radius and height, each ray cast per
//! pixel centre (the renderer's sampling) and depth tested against each other and against
//! the static scene of the current frame. Casting bodies instead of rendering twelve frames
//! costs about a tenth of a millisecond a step instead of a few; the masks differ from
//! rendered ones only where a mesh is thinner than its body (a car's cabin, a person's legs),
//! which makes them slightly larger, never smaller.
//!
//! The scene masks come from one rendered frame: static obstacles (buildings, walls, fences,
//! poles, signs, lights, vegetation, benches and parked vehicles, with how high their
//! outside's bottom is), and ground the person may or must
//! not walk on (sidewalks, crossings and terrain; road and parking outside crossings) and
//! that vehicles drive on (road and crossings), decided from the ground point of each pixel.

use wayguard_core::Action;
use wayguard_core::camera::Camera;
use wayguard_core::labels::id;
use wayguard_core::math::{Vec2, Vec3};
use wayguard_render::raster::CURB_HEIGHT_M;
use wayguard_render::shade::Appearance;
use wayguard_render::things::{BENCH_SIDE_BOTTOM_M, side_bottom_m};
use wayguard_render::{RenderedFrame, Renderer};
use wayguard_sim::scenario::CameraConfig;
use wayguard_sim::town::Ground;
use wayguard_sim::world::World;

/// Moving things farther than this from the camera are not drawn (at 128 px across a 90
/// degree view a car 60 m away is 4 px wide, and the shield's field ends long before).
const FUTURE_RANGE_M: f64 = 60.0;
/// Corners nearer the camera plane than this make a body's projected box unreliable, so the
/// whole image is searched for it.
const NEAR_PLANE_M: f64 = 0.05;
/// Instance numbers from this one up are parked vehicles (see `render::parked_instance`).
const PARKED_INSTANCE: u16 = 500;

/// Per-pixel masks of one future step, row-major, 0 or 1.
#[derive(Clone, Debug, PartialEq)]
pub struct StepMasks {
    /// Moving vehicles: cars, trucks, buses, motorcycles and bicycles with their riders.
    pub vehicle: Vec<f32>,
    /// Walkers.
    pub person: Vec<f32>,
}

/// What perfect perception sees in the current frame, row-major, 0 or 1.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneMasks {
    pub obstacle: Vec<f32>,
    /// Ground the person may walk on: sidewalks, crossings, terrain.
    pub walkable: Vec<f32>,
    /// Ground the person must not walk on: road and parking outside crossings.
    pub non_walkable: Vec<f32>,
    /// Ground vehicles drive on: road and crossings.
    pub drivable: Vec<f32>,
    /// Metres: for a parked vehicle's pixel, how high above the ground the person stands on
    /// its line of sight enters the vehicle's outline (its footprint's box), capped at the
    /// height of the bottom of its outside ([`side_bottom_m`]); for a bench's,
    /// [`BENCH_SIDE_BOTTOM_M`]; 0 for the rest, which stand on the ground. At the lowest pixel
    /// of a column above visible ground (box body, cab or a wheel further in) the base placed
    /// where the ray under it comes down to this height is the side's, neither behind it nor in
    /// front of it. With the cap alone, a truck's wheels (1 m taken for their bottom) stood
    /// 2.7 times nearer than they are, phantoms in front of the person that the bottom row
    /// could not refute (it passes under a raised body); with the height of the point each
    /// pixel shows, a wheel's base stood at the wheel, under the body's overhang.
    pub side_bottom_m: Vec<f32>,
}

/// Ground-truth futures seen from the current head camera.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruthFutures {
    pub camera: Camera,
    /// Height of the optical centre above the ground the ego stands on (the camera pose's z
    /// includes a sidewalk's kerb height; the shield's flat-ground model needs this instead).
    pub height_above_ground_m: f64,
    /// Time between steps: one decision.
    pub step_s: f64,
    /// Step k is (k + 1) * step_s after now.
    pub steps: Vec<StepMasks>,
    pub scene: SceneMasks,
    /// The pedestrian head of the largest traffic light in view (the one the guide would
    /// speak of): `Some(true)` when it shows WALK, `Some(false)` for DON'T WALK, steady or
    /// flashing; `None` with no light in view.
    pub walk_signal: Option<bool>,
}

/// Height of the ground at `p`: sidewalks are raised by the kerb.
fn ground_z(world: &World, p: Vec2) -> f64 {
    if world.town.ground_at(p).is_raised() {
        CURB_HEIGHT_M
    } else {
        0.0
    }
}

/// Height of `camera`'s optical centre above the ground the ego stands on: its pose's z less
/// a sidewalk's kerb height, which the shield's flat-ground model must not count.
pub fn height_above_ground(world: &World, camera: &Camera) -> f64 {
    camera.pose.position.z - ground_z(world, world.ego.pos)
}

/// The futures of `world` over `steps` decisions, seen from its current head camera.
pub fn ground_truth(
    world: &World,
    renderer: &Renderer,
    cfg: &CameraConfig,
    appearance: &Appearance,
    steps: usize,
) -> GroundTruthFutures {
    let frame = renderer.render(world, cfg, appearance);
    let camera = Renderer::camera(world, cfg);
    let (scene, static_depth) = scene_masks(world, &frame, &camera);
    let rays = pixel_rays(&camera);
    let mut future = world.clone();
    let ticks = world.config.ticks_per_decision();
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        for _ in 0..ticks {
            future.tick(Action::Stop, false);
        }
        out.push(draw_bodies(&future, &camera, &rays, &static_depth));
    }
    GroundTruthFutures {
        camera,
        height_above_ground_m: height_above_ground(world, &camera),
        step_s: world.config.timing.decision_s,
        steps: out,
        scene,
        walk_signal: frame
            .lights
            .iter()
            .max_by_key(|l| l.pixels)
            .map(|l| l.pedestrian == wayguard_render::SignalShown::Go),
    }
}

/// The scene masks of a rendered frame, and the depth of what does not move (infinite where
/// a moving thing hides it: nobody knows what stands behind a passing car).
fn scene_masks(world: &World, frame: &RenderedFrame, camera: &Camera) -> (SceneMasks, Vec<f32>) {
    let (w, h) = (frame.width(), frame.height());
    let n = w * h;
    let mut obstacle = vec![0.0; n];
    let mut walkable = vec![0.0; n];
    let mut non_walkable = vec![0.0; n];
    let mut drivable = vec![0.0; n];
    let mut side_bottom = vec![0.0; n];
    let mut depth = frame.depth.clone();
    let point_seen = |k: usize| {
        camera.pose.position
            + camera.ray((k % w) as f64 + 0.5, (k / w) as f64 + 0.5) * frame.depth[k] as f64
    };
    let ego_ground = ground_z(world, world.ego.pos);
    for k in 0..n {
        let label = frame.labels[k];
        let parked = (frame.instances[k] % 1000)
            .checked_sub(PARKED_INSTANCE)
            .and_then(|i| world.traffic.parked.get(i as usize));
        match label {
            id::BUILDING
            | id::WALL
            | id::FENCE
            | id::POLE
            | id::TRAFFIC_LIGHT
            | id::TRAFFIC_SIGN
            | id::VEGETATION => obstacle[k] = 1.0,
            // Benches, the only street furniture labelled "static" (void in Cityscapes, so
            // learned perception does not see them): people walk into them too.
            id::STATIC => {
                obstacle[k] = 1.0;
                side_bottom[k] = BENCH_SIDE_BOTTOM_M as f32;
            }
            id::CAR | id::TRUCK | id::BUS | id::MOTORCYCLE | id::BICYCLE
                if let Some(p) = parked =>
            {
                obstacle[k] = 1.0;
                let outline = Body::Box {
                    center: p.footprint.center,
                    axis: Vec2::from_angle(p.footprint.heading),
                    half: p.footprint.half,
                };
                let ray = camera.ray((k % w) as f64 + 0.5, (k / w) as f64 + 0.5);
                let cap = side_bottom_m(p.kind);
                // An unbounded prism over the footprint: where the line of sight crosses its
                // sides (the cap takes care of the heights that are not the side's bottom).
                side_bottom[k] = entry_depth(outline, f64::MIN, f64::MAX, camera.pose.position, ray)
                    .map_or(cap, |t| {
                        (camera.pose.position.z + ray.z * t - ego_ground).clamp(0.0, cap)
                    }) as f32;
            }
            id::PERSON
            | id::RIDER
            | id::CAR
            | id::TRUCK
            | id::BUS
            | id::MOTORCYCLE
            | id::BICYCLE => depth[k] = f32::INFINITY,
            id::ROAD | id::SIDEWALK | id::PARKING | id::TERRAIN => {
                let g = world.town.ground_at(point_seen(k).xy());
                if g.is_walkway() || g == Ground::Terrain {
                    walkable[k] = 1.0;
                } else {
                    non_walkable[k] = 1.0;
                }
                if matches!(g, Ground::Road | Ground::Crossing) {
                    drivable[k] = 1.0;
                }
            }
            _ => {}
        }
    }
    (
        SceneMasks {
            obstacle,
            walkable,
            non_walkable,
            drivable,
            side_bottom_m: side_bottom,
        },
        depth,
    )
}

/// The ray through every pixel centre, scaled to unit depth.
fn pixel_rays(camera: &Camera) -> Vec<Vec3> {
    let k = &camera.intrinsics;
    (0..k.height)
        .flat_map(|j| (0..k.width).map(move |i| (i, j)))
        .map(|(i, j)| camera.ray(i as f64 + 0.5, j as f64 + 0.5))
        .collect()
}

/// A body as the futures cast it: a box (vehicle; `axis` is the unit vector along its
/// heading) or an upright cylinder (walker).
#[derive(Clone, Copy)]
pub enum Body {
    Box {
        center: Vec2,
        axis: Vec2,
        half: Vec2,
    },
    Cylinder {
        center: Vec2,
        radius: f64,
    },
}

/// Depth (along the optical axis, for `d` scaled to unit depth) at which the ray
/// `origin + d * t` enters the body standing between heights `z0` and `z1`; 0 if the camera is
/// inside it.
pub fn entry_depth(body: Body, z0: f64, z1: f64, origin: Vec3, d: Vec3) -> Option<f64> {
    let (mut lo, mut hi) = slab(origin.z, d.z, z0, z1)?;
    match body {
        Body::Box { center, axis, half } => {
            let local = |v: Vec2| Vec2::new(v.dot(axis), axis.cross(v));
            let rel = local(origin.xy() - center);
            let dir = local(d.xy());
            let (a, b) = slab(rel.x, dir.x, -half.x, half.x)?;
            let (c, e) = slab(rel.y, dir.y, -half.y, half.y)?;
            lo = lo.max(a).max(c);
            hi = hi.min(b).min(e);
        }
        Body::Cylinder { center, radius } => {
            let p = origin.xy() - center;
            let v = d.xy();
            let a = v.norm2();
            let c = p.norm2() - radius * radius;
            if a == 0.0 {
                if c > 0.0 {
                    return None;
                }
            } else {
                let b = p.dot(v);
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                lo = lo.max((-b - s) / a);
                hi = hi.min((-b + s) / a);
            }
        }
    }
    (lo <= hi && hi > 0.0).then_some(lo.max(0.0))
}

/// The parameter interval in which `o + d * t` lies in [lo, hi] (unbounded if d is 0 and o
/// lies inside).
fn slab(o: f64, d: f64, lo: f64, hi: f64) -> Option<(f64, f64)> {
    if d == 0.0 {
        return (lo <= o && o <= hi).then_some((f64::NEG_INFINITY, f64::INFINITY));
    }
    let (a, b) = ((lo - o) / d, (hi - o) / d);
    Some((a.min(b), a.max(b)))
}

/// The corners of a body's bounding box in the world.
fn corners(body: Body, z0: f64, z1: f64) -> [Vec3; 8] {
    let ground: [Vec2; 4] = match body {
        Body::Box { center, axis, half } => {
            let (x, y) = (axis * half.x, axis.perp() * half.y);
            [
                center + x + y,
                center + x - y,
                center - x + y,
                center - x - y,
            ]
        }
        Body::Cylinder { center, radius } => [
            center + Vec2::new(radius, radius),
            center + Vec2::new(radius, -radius),
            center + Vec2::new(-radius, radius),
            center + Vec2::new(-radius, -radius),
        ],
    };
    let mut out = [Vec3::default(); 8];
    for (i, g) in ground.iter().enumerate() {
        out[2 * i] = Vec3::from_xy(*g, z0);
        out[2 * i + 1] = Vec3::from_xy(*g, z1);
    }
    out
}

/// Pixel rectangle `[x0, x1) x [y0, y1)` that may show the body: none if it lies wholly
/// behind the camera, the whole image if it reaches behind it.
fn pixel_bounds(camera: &Camera, body: Body, z0: f64, z1: f64) -> Option<[usize; 4]> {
    let k = &camera.intrinsics;
    let corners = corners(body, z0, z1);
    let depths = corners.map(|c| camera.to_camera(c).z);
    if depths.iter().all(|&z| z < NEAR_PLANE_M) {
        return None;
    }
    if depths.iter().any(|&z| z < NEAR_PLANE_M) {
        return Some([0, k.width, 0, k.height]);
    }
    let (mut u0, mut u1, mut v0, mut v1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for c in corners {
        let (u, v, _) = camera.project(c)?;
        (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
    }
    let clamp = |x: f64, n: usize| x.clamp(0.0, n as f64) as usize;
    let b = [
        clamp(u0.floor(), k.width),
        clamp(u1.ceil(), k.width),
        clamp(v0.floor(), k.height),
        clamp(v1.ceil(), k.height),
    ];
    (b[0] < b[1] && b[2] < b[3]).then_some(b)
}

/// The moving bodies of `world` drawn into masks seen from `camera`.
fn draw_bodies(world: &World, camera: &Camera, rays: &[Vec3], static_depth: &[f32]) -> StepMasks {
    let k = &camera.intrinsics;
    let n = k.width * k.height;
    let mut depth: Vec<f64> = static_depth.iter().map(|&d| d as f64).collect();
    // 0 nothing, 1 vehicle, 2 walker.
    let mut class = vec![0u8; n];
    let eye = camera.pose.position;
    let near = |p: Vec2| p.distance(eye.xy()) < FUTURE_RANGE_M;
    let vehicles = world
        .traffic
        .vehicles
        .iter()
        .filter(|v| near(v.pos))
        .map(|v| {
            let body = Body::Box {
                center: v.pos,
                axis: v.dir,
                half: Vec2::new(v.length / 2.0, v.width / 2.0),
            };
            (body, 0.0, v.kind.dimensions().2, 1u8)
        });
    let walkers = world.crowd.walkers.iter().filter(|w| near(w.pos)).map(|w| {
        let z0 = ground_z(world, w.pos);
        let body = Body::Cylinder {
            center: w.pos,
            radius: w.radius,
        };
        (body, z0, z0 + w.height, 2u8)
    });
    for (body, z0, z1, c) in vehicles.chain(walkers) {
        let Some([x0, x1, y0, y1]) = pixel_bounds(camera, body, z0, z1) else {
            continue;
        };
        for j in y0..y1 {
            for i in x0..x1 {
                let p = j * k.width + i;
                if let Some(t) = entry_depth(body, z0, z1, eye, rays[p])
                    && t < depth[p]
                {
                    depth[p] = t;
                    class[p] = c;
                }
            }
        }
    }
    StepMasks {
        vehicle: class.iter().map(|&c| f32::from(c == 1)).collect(),
        person: class.iter().map(|&c| f32::from(c == 2)).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use wayguard_sim::episode::{Env, Observation};
    use wayguard_sim::policy::{EgoPolicy, HeuristicPolicy};
    use wayguard_sim::scenario::Scenario;
    use wayguard_sim::traffic::VehicleKind;

    /// Episode `seed` of `scenario` just reset, its first observation, the scenario's camera
    /// at `size`, a renderer of its town and the episode's appearance.
    fn episode(
        scenario: &str,
        seed: u64,
        (width, height): (usize, usize),
    ) -> (Env, Observation, CameraConfig, Renderer, Appearance) {
        let sc = Scenario::load(scenario, None).unwrap();
        let cfg = CameraConfig {
            width,
            height,
            ..sc.variants[0].camera.clone()
        };
        let mut env = Env::new(sc).unwrap();
        let obs = env.reset(seed).unwrap();
        let renderer = Renderer::new(Arc::clone(env.town()));
        (env, obs, cfg, renderer, Appearance::draw(seed))
    }

    fn iou(a: &[bool], b: &[bool]) -> (f64, usize) {
        let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
        let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
        (inter as f64 / union.max(1) as f64, union)
    }

    /// The cast bodies agree with the renderer's meshes: the world rolled forward and
    /// rendered from the same (standing) camera shows the same vehicles and walkers.
    #[test]
    fn cast_bodies_match_rendered_future_frames() {
        let (mut env, mut obs, cfg, renderer, appearance) =
            episode("signalized-crossing", 11, (128, 64));
        let mut policy = HeuristicPolicy::new(env.world().unwrap().ego_params);
        let (mut vehicle_px, mut person_px) = (0, 0);
        for decision in 0..120 {
            if decision % 20 == 0 {
                let world = env.world().unwrap();
                let gt = ground_truth(world, &renderer, &cfg, &appearance, 4);
                let mut future = world.clone();
                for step in &gt.steps {
                    for _ in 0..world.config.ticks_per_decision() {
                        future.tick(Action::Stop, false);
                    }
                    let frame = renderer.render(&future, &cfg, &appearance);
                    let moving = |k: usize, labels: &[u8]| {
                        labels.contains(&frame.labels[k])
                            && frame.instances[k] % 1000 < PARKED_INSTANCE
                    };
                    let n = frame.labels.len();
                    let rv: Vec<bool> = (0..n)
                        .map(|k| {
                            moving(
                                k,
                                &[
                                    id::CAR,
                                    id::TRUCK,
                                    id::BUS,
                                    id::MOTORCYCLE,
                                    id::BICYCLE,
                                    id::RIDER,
                                ],
                            )
                        })
                        .collect();
                    let rp: Vec<bool> = (0..n).map(|k| moving(k, &[id::PERSON])).collect();
                    let cv: Vec<bool> = step.vehicle.iter().map(|&m| m > 0.5).collect();
                    let cp: Vec<bool> = step.person.iter().map(|&m| m > 0.5).collect();
                    let (v_iou, v_union) = iou(&rv, &cv);
                    let (p_iou, p_union) = iou(&rp, &cp);
                    if v_union >= 30 {
                        assert!(v_iou > 0.6, "vehicle IoU {v_iou} over {v_union} px");
                    }
                    if p_union >= 30 {
                        assert!(p_iou > 0.4, "person IoU {p_iou} over {p_union} px");
                    }
                    vehicle_px += v_union;
                    person_px += p_union;
                }
            }
            let step = env.step(policy.act(&obs, env.town()));
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        assert!(vehicle_px + person_px > 0, "the test saw no moving thing");
    }

    /// A parked truck seen from 3.5 m off its side: the lowest pixel of each of its columns
    /// above visible ground, placed where the ray under it comes down to the height the masks
    /// give, lies at the truck's side, box body, cab and wheels alike (with a wheel's bottom
    /// taken for the box's, 1 m up, it lies metres in front; at the wheel's own height, under
    /// the body's overhang).
    #[test]
    fn a_parked_trucks_lowest_pixels_are_placed_at_its_side() {
        let (env, _, cfg, renderer, appearance) = episode("occluded-crossing", 5, (256, 128));
        let mut world = env.world().unwrap().clone();
        let (index, truck) = world
            .traffic
            .parked
            .iter()
            .enumerate()
            .find(|(_, p)| p.kind == VehicleKind::Truck)
            .map(|(i, p)| (i, p.footprint))
            .expect("occluded crossings have trucks");
        let (_, side) = truck.axes();
        world.ego.pos = truck.center + side * (truck.half.y + 3.5);
        world.ego.heading = (-side).angle();
        let gt = ground_truth(&world, &renderer, &cfg, &appearance, 1);
        let frame = renderer.render(&world, &cfg, &appearance);
        let (w, h) = (frame.width(), frame.height());
        let masks = &gt.scene;
        let ground = |k: usize| masks.walkable[k] + masks.non_walkable[k] >= 0.5;
        let (mut columns, mut low) = (0, 0);
        for u in 0..w {
            let Some(v) = (0..h - 1).rev().find(|&v| masks.obstacle[v * w + u] >= 0.5) else {
                continue;
            };
            let k = v * w + u;
            if !ground(k + w) || frame.instances[k] % 1000 != PARKED_INSTANCE + index as u16 {
                continue;
            }
            let bottom = f64::from(masks.side_bottom_m[k]);
            let d = gt.camera.ray(u as f64 + 0.5, (v + 1) as f64);
            let t = (gt.height_above_ground_m - bottom) / -d.z;
            let placed = gt.camera.pose.position.xy() + d.xy() * t;
            let off = truck.distance(placed);
            let (along, across) = truck.axes();
            let rel = placed - truck.center;
            let inside =
                (truck.half.x - rel.dot(along).abs()).min(truck.half.y - rel.dot(across).abs());
            assert!(
                off <= 0.15 && inside <= 0.05,
                "column {u}: bottom {bottom:.2} m placed {off:.2} m off, {inside:.2} m inside"
            );
            columns += 1;
            low += usize::from(bottom < 0.5);
        }
        assert!(
            columns >= 40 && low >= 5,
            "{columns} columns, {low} below the box body"
        );
    }

    #[test]
    fn futures_are_deterministic_and_leave_the_world_alone() {
        let (env, _, cfg, renderer, appearance) = episode("crowded-sidewalk", 3, (64, 32));
        let world = env.world().unwrap();
        let time = world.time;
        let a = ground_truth(world, &renderer, &cfg, &appearance, 3);
        let b = ground_truth(world, &renderer, &cfg, &appearance, 3);
        assert_eq!(a, b);
        assert_eq!(env.world().unwrap().time, time);
        assert_eq!(a.steps.len(), 3);
        assert!((a.height_above_ground_m - 1.6).abs() <= 0.03 + 1e-9);
    }
}
