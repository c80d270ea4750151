//! The local world model measured against the simulator's road users: tracking quality
//! (CLEAR-MOT's MOTA and identity switches, Bernardin and Stiefelhagen 2008), prediction
//! error on the ground at 1, 2 and 3 s against holding the last place (what copy-last
//! predicts), and memory: how many of the walkers near the person but out of the camera's
//! view a track still covers.
//!
//! The person walks with a simulator policy (the classical planner by default; privileged,
//! so the walk does not depend on what is measured); each decision the head camera's frame is rendered, its exact panoptic
//! frame (or, later, a network's) is measured and tracked with the odometry noise of the
//! configuration. Ground truth is the simulator's state: the road users whose instance shows
//! in the frame (at least `min_pixels`) are the objects to be tracked in it; a confirmed track
//! in view matched to none is a false positive. Matches are within 1 m for people and 2.5 m
//! for vehicles (a vehicle's measured centre is its near side pushed half a width on),
//! assigned globally.
//!
//! Danger, vehicles: for each decision and each action, does a vehicle enter the action's
//! swept footprint within 1.5 s and within 3 s? The truth is the shield's own footprint sweep
//! against the moving vehicles' true future bodies; the answers are the deployed pipeline's (exact
//! perception, copy-last image forecast) with and without the world model, and the shield on
//! the simulator's exact future masks. An answer is "danger" where the action's vehicle risk
//! reaches the shield's block threshold within the horizon.

use crate::rollout::{PolicySource, RolloutError};
use crate::stats::{MeanCi, Z95, mean_ci, wilson_interval};
use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;
use wayguard_core::Pose;
use wayguard_core::labels::id;
use wayguard_core::math::Vec2;
use wayguard_datagen::future_masks::height_above_ground;
use wayguard_render::Renderer;
use wayguard_render::shade::Appearance;
use wayguard_shield::{CameraMount, DangerClass, GroundProjector};
use wayguard_sim::episode::derive_seed;
use wayguard_sim::scenario::CameraConfig;
use wayguard_sim::world::World;
use wayguard_sim::{Env, Scenario};
use wayguard_track::{GroundTracker, TrackerConfig};

/// Prediction horizons, seconds.
pub const HORIZONS_S: [f64; 3] = [1.0, 2.0, 3.0];
/// Out-of-view walkers nearer than this count for memory.
const NEAR_M: f64 = 3.0;

/// Upper edges of the distance bands of the recall table, metres (the last band is open).
pub const RANGE_BANDS_M: [f64; 4] = [10.0, 20.0, 30.0, 40.0];
/// The kinds of road user the recall table keeps apart.
pub const RECALL_KINDS: [&str; 3] = ["person", "moving vehicle", "parked vehicle"];

/// Danger horizons, forecast steps of 0.25 s: 1.5 s and 3 s.
pub const DANGER_HORIZONS: [usize; 2] = [6, 12];
/// The forecasts whose danger answers are scored.
pub const DANGER_FORECASTS: [&str; 3] = ["copy-last", "copy-last + tracker", "exact futures"];

/// A road user of the simulator: (is a vehicle, id); parked vehicles are ids 500 and up, as
/// in the instance image.
type Key = (bool, u32);

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DisplacementRow {
    pub class: DangerClass,
    pub horizon_s: f64,
    /// Matched (track, road user) pairs with a future that long in the episode.
    pub pairs: usize,
    /// Metres: the tracker's prediction, and the place the track has now held still.
    pub tracker_m: MeanCi,
    pub hold_m: MeanCi,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackingReport {
    pub scenario: String,
    /// The policy that walked (a simulator baseline).
    pub walker: String,
    pub episodes: usize,
    pub seed: u64,
    pub decisions: usize,
    pub width: usize,
    pub height: usize,
    /// Road-user appearances in the frames (the objects to track), misses, false positives
    /// and identity switches, and MOTA = 1 - (misses + false positives + switches) / objects.
    pub objects: usize,
    pub misses: usize,
    pub false_positives: usize,
    pub id_switches: usize,
    pub mota: f64,
    /// Of the matched objects, people and vehicles apart: matched share (recall).
    pub person_recall: f64,
    pub vehicle_recall: f64,
    pub displacement: Vec<DisplacementRow>,
    /// Walkers within 3 m of the person and out of the camera's view, and the share of them
    /// a confirmed person track covers (within 1 m), with its 95 % interval.
    pub near_out_of_view: usize,
    pub near_out_of_view_covered: f64,
    pub near_out_of_view_covered_ci95: (f64, f64),
    pub danger: Vec<DangerRow>,
    /// Recall by kind of road user and distance: where the misses are, and whether the
    /// camera's measurements found the missed ones (then the tracker lost them) or not.
    pub recall_by_range: Vec<RangeRecallRow>,
}

/// The objects of one kind in one distance band.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RangeRecallRow {
    /// One of [`RECALL_KINDS`].
    pub kind: String,
    /// The band's distances from the person, metres (`to_m` is `None` for the last, open
    /// band).
    pub from_m: f64,
    pub to_m: Option<f64>,
    pub objects: usize,
    /// Matched to a confirmed track.
    pub matched: usize,
    /// Missed, though a measurement of the class lay within the match distance.
    pub missed_measured: usize,
}

impl TrackingReport {
    /// Matched objects and objects of `kind` (one of [`RECALL_KINDS`]) nearer than `max_m`
    /// (a band edge of [`RANGE_BANDS_M`]).
    pub fn recall_within(&self, kind: &str, max_m: f64) -> (usize, usize) {
        self.recall_by_range
            .iter()
            .filter(|r| r.kind == kind && r.to_m.is_some_and(|to| to <= max_m))
            .fold((0, 0), |(m, n), r| (m + r.matched, n + r.objects))
    }
}

/// Vehicle danger answers of one forecast at one horizon, over every decision and action.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DangerRow {
    pub forecast: String,
    pub horizon_s: f64,
    pub true_positives: usize,
    pub false_positives: usize,
    /// Of the false positives, those where a parked vehicle stands in the action's path
    /// (within the horizon's sweep): a refusal for the wrong reason, not a wrong refusal.
    pub false_positives_at_parked: usize,
    pub false_negatives: usize,
    pub recall: f64,
    pub recall_ci95: (f64, f64),
    pub precision: f64,
    pub precision_ci95: (f64, f64),
}

/// What one episode contributes.
#[derive(Default)]
struct EpisodeCounts {
    decisions: usize,
    objects: [usize; 2],
    matched: [usize; 2],
    false_positives: usize,
    id_switches: usize,
    /// (class, horizon index, tracker error, hold error).
    errors: Vec<(DangerClass, usize, f64, f64)>,
    near_out_of_view: usize,
    near_covered: usize,
    /// [forecast][horizon]: (true positives, false positives, false negatives, false
    /// positives where a parked vehicle stands in the action's path).
    danger: [[(usize, usize, usize, usize); 2]; 3],
    /// [kind][band]: (objects, matched, missed but measured).
    by_range: [[(usize, usize, usize); RANGE_BANDS_M.len() + 1]; RECALL_KINDS.len()],
}

/// A vehicle's body: centre, heading, length, width.
type Body = (Vec2, f64, f64, f64);

/// Whether each action's vehicle risk reaches `level` within each danger horizon.
fn danger_answers(d: &wayguard_shield::Decision, level: f32) -> [[bool; 2]; 4] {
    d.risks_per_action.map(|r| {
        DANGER_HORIZONS.map(|h| r.vehicle >= level && r.vehicle_step.is_some_and(|s| s < h))
    })
}

/// The shield's answer for the vehicles' true future bodies (`future[s]` at step `s`, in the
/// person's frame of the decision): discs of half the body's width along its length, certain,
/// on ground where vehicles may drive.
fn true_danger(
    shield_config: &wayguard_shield::ShieldConfig,
    mount: CameraMount,
    ego: wayguard_core::EgoParams,
    step_s: f64,
    future: &[Vec<Body>],
) -> Result<[[bool; 2]; 4], RolloutError> {
    use wayguard_shield::{DecisionInput, GroundThing, OwnedForecast, StaticMasks};
    let (w, h) = (mount.intrinsics.width, mount.intrinsics.height);
    let n = w * h;
    let image = OwnedForecast::empty(w, h, step_s, future.len())
        .map_err(|e| RolloutError::Camera(e.to_string()))?;
    let mut ground = Vec::new();
    for (step, bodies) in future.iter().enumerate() {
        for &(c, heading, length, width) in bodies {
            let r = 0.5 * width;
            let reach = (0.5 * length - r).max(0.0);
            let n = (2.0 * reach / r).ceil() as usize;
            for i in 0..=n {
                let o = if n == 0 {
                    0.0
                } else {
                    -reach + 2.0 * reach * i as f64 / n as f64
                };
                ground.push(GroundThing {
                    class: DangerClass::Vehicle,
                    step,
                    centre: c + Vec2::from_angle(heading) * o,
                    radius_m: r,
                    probability: 1.0,
                });
            }
        }
    }
    let scene = StaticMasks {
        obstacle: vec![0.0; n],
        walkable: vec![1.0; n],
        non_walkable: vec![0.0; n],
        drivable: vec![1.0; n],
        side_bottom_m: vec![0.0; n],
    };
    let forecast = wayguard_shield::WithGround {
        image: &image,
        ground,
    };
    let mut shield = wayguard_shield::Shield::new(shield_config.clone())
        .map_err(|e| RolloutError::Camera(e.to_string()))?;
    let d = shield
        .decide(&DecisionInput {
            logits: wayguard_shield::baseline_logits(wayguard_core::Action::Forward),
            forecast: &forecast,
            scene: &scene,
            camera: mount,
            ego,
            uniform: None,
            motion: None,
            pedestrian_signal: None,
        })
        .map_err(|e| RolloutError::Camera(e.to_string()))?;
    Ok(danger_answers(&d, 0.5))
}

/// The index in [`RANGE_BANDS_M`]'s bands of a distance.
fn band_of(distance_m: f64) -> usize {
    RANGE_BANDS_M
        .iter()
        .position(|&edge| distance_m < edge)
        .unwrap_or(RANGE_BANDS_M.len())
}

/// The match distance of a class, metres.
fn match_gate_m(c: DangerClass) -> f64 {
    match c {
        DangerClass::Person => 1.0,
        DangerClass::Vehicle => 2.5,
    }
}

fn class_index(c: DangerClass) -> usize {
    match c {
        DangerClass::Person => 0,
        DangerClass::Vehicle => 1,
    }
}

/// The road users whose instance shows with at least `min_pixels` pixels.
fn visible(instances: &[u16], min_pixels: usize) -> Vec<(Key, DangerClass)> {
    let mut count: HashMap<u32, usize> = HashMap::new();
    for &v in instances {
        if v >= 1000 {
            *count.entry(u32::from(v)).or_default() += 1;
        }
    }
    let mut out: Vec<(Key, DangerClass)> = count
        .into_iter()
        .filter(|&(_, n)| n >= min_pixels)
        .filter_map(|(v, _)| {
            let (label, k) = ((v / 1000) as u8, v % 1000);
            match label {
                id::PERSON => Some(((false, k), DangerClass::Person)),
                id::CAR | id::TRUCK | id::BUS | id::MOTORCYCLE | id::BICYCLE => {
                    Some(((true, k), DangerClass::Vehicle))
                }
                _ => None,
            }
        })
        .collect();
    out.sort_by_key(|(k, _)| *k);
    out.dedup_by_key(|(k, _)| *k);
    out
}

/// Every road user's place in the world.
fn places(world: &World) -> HashMap<Key, Vec2> {
    let mut out = HashMap::new();
    for w in &world.crowd.walkers {
        out.insert((false, w.id), w.pos);
    }
    for v in &world.traffic.vehicles {
        out.insert((true, wayguard_render::vehicle_instance(v.id)), v.pos);
    }
    for (i, p) in world.traffic.parked.iter().enumerate() {
        out.insert(
            (true, wayguard_render::parked_instance(i)),
            p.footprint.center,
        );
    }
    out
}

/// Pairs of (object index, track index) within the gate of their class, assigned to
/// minimise the summed distance.
fn match_objects(
    objects: &[(DangerClass, Vec2)],
    tracks: &[(DangerClass, Vec2)],
) -> Vec<(usize, usize)> {
    if objects.is_empty() || tracks.is_empty() {
        return Vec::new();
    }
    let gate = match_gate_m;
    const SCALE: f64 = 1e4;
    let forbidden = (10.0 * SCALE) as i64 * (objects.len() as i64 + 2);
    let columns = tracks.len() + objects.len();
    let mut w = Matrix::new(objects.len(), columns, forbidden);
    for (i, (c, p)) in objects.iter().enumerate() {
        for (j, (tc, q)) in tracks.iter().enumerate() {
            let d = p.distance(*q);
            if c == tc && d <= gate(*c) {
                w[(i, j)] = (d * SCALE) as i64;
            }
        }
        w[(i, tracks.len() + i)] = (gate(*c) * SCALE) as i64 + 1;
    }
    let (_, cols) = kuhn_munkres_min(&w);
    cols.into_iter()
        .enumerate()
        .filter(|&(_, j)| j < tracks.len())
        .collect()
}

/// One episode of `seed`'s stream `e`.
fn episode(
    walker: &str,
    scenario: &Scenario,
    config: TrackerConfig,
    size: (usize, usize),
    seed: u64,
    e: u64,
    min_pixels: usize,
) -> Result<EpisodeCounts, RolloutError> {
    let mut env = Env::new(scenario.clone())?;
    let episode_seed = derive_seed(seed, 0, e);
    let mut obs = env.reset(episode_seed)?;
    let world = env.world().expect("reset");
    let mut planner = PolicySource::parse(walker)?.make(world.ego_params);
    planner.reset(derive_seed(seed, 1, e));
    let renderer = Renderer::new(Arc::clone(env.town()));
    let appearance = Appearance::draw(episode_seed);
    let camera = CameraConfig {
        width: size.0,
        height: size.1,
        ..env.config().camera.clone()
    };
    let decision_s = world.config.timing.decision_s;
    let world_ego_params = world.ego_params;
    let hfov = camera.hfov_deg.to_radians();
    let mut tracker = GroundTracker::new(config, derive_seed(seed, 2, e));
    // The deployed pipeline with exact perception and the copy-last forecast, without and
    // with the world model, and the shield on the exact futures, for the danger answers.
    let shield_config = wayguard_shield::ShieldConfig::preset("tuned")
        .map_err(|e| RolloutError::Camera(e.to_string()))?;
    let pipeline = |enabled: bool| -> Result<wayguard_guide::Pipeline, RolloutError> {
        let mut guide = wayguard_guide::GuideConfig::default();
        guide.pipeline.real_time = false;
        guide.tracker = TrackerConfig { enabled, ..config };
        let spec = wayguard_forecast::ForecastSpec {
            width: wayguard_shield::oracle::FORECAST_WIDTH,
            height: wayguard_shield::oracle::FORECAST_HEIGHT,
            past: 16,
            future: wayguard_shield::oracle::FORECAST_STEPS,
            step_s: decision_s,
            context: false,
        };
        let mut p = wayguard_guide::Pipeline::new(
            guide,
            shield_config.clone(),
            world.ego_params,
            wayguard_guide::pipeline::PerceptionSource::GroundTruth,
            Box::new(wayguard_forecast::baselines::CopyLast::new(spec)),
            wayguard_guide::pipeline::Proposer::Forward,
        )
        .map_err(|e| RolloutError::Camera(e.to_string()))?;
        p.reset(derive_seed(seed, 3, e));
        Ok(p)
    };
    let mut pipelines = [pipeline(false)?, pipeline(true)?];
    let mut exact_shield = wayguard_shield::Shield::new(shield_config.clone())
        .map_err(|e| RolloutError::Camera(e.to_string()))?;
    let forecast_camera = wayguard_shield::oracle::forecast_camera(env.config());
    // Per decision: the answers of each forecast, and what the truth needs.
    let mut answers: Vec<[[[bool; 2]; 4]; 3]> = Vec::new();
    let mut poses: Vec<(Pose, CameraMount)> = Vec::new();
    let mut bodies: Vec<Vec<Body>> = Vec::new();
    let mut counts = EpisodeCounts::default();
    let mut previous: Option<Pose> = None;
    let mut last_match: HashMap<Key, u32> = HashMap::new();
    // Per decision: the true places, and each matched pair's predictions (key, class, held
    // place, predicted places at the horizons), all in the world frame.
    let mut history: Vec<HashMap<Key, Vec2>> = Vec::new();
    let mut pending: Vec<(usize, Key, DangerClass, Vec2, [Vec2; 3])> = Vec::new();
    let mut t = 0.0;
    loop {
        let world = env.world().expect("reset");
        let frame = renderer.render(world, &camera, &appearance);
        let cam = Renderer::camera(world, &camera);
        let mount =
            CameraMount::of_camera(&cam, height_above_ground(world, &cam), world.ego.heading);
        let projector =
            GroundProjector::new(&mount).map_err(|e| RolloutError::Camera(e.to_string()))?;
        let panoptic = wayguard_guide::scene::ground_truth_panoptic(&frame);
        let seen = wayguard_track::measurements(&panoptic, &projector, &config.measurement);
        let motion = previous.map(|p| world.ego.since(p));
        previous = Some(world.ego);
        tracker.update(&seen, motion, t, &projector);
        let ego = world.ego;
        let odometry = tracker.ego();
        // A track's place in the world: where it is relative to the person (as the tracker
        // believes, odometry noise and all), put at the person's true pose.
        let to_world = |p: Vec2| {
            let rel = (p - odometry.pos).in_frame(odometry.heading);
            ego.pos + rel.rotated(ego.heading)
        };
        let truth = places(world);
        let objects: Vec<(Key, DangerClass, Vec2)> = visible(&frame.instances, min_pixels)
            .into_iter()
            .filter_map(|(k, c)| truth.get(&k).map(|p| (k, c, *p)))
            .collect();
        let confirmed: Vec<_> = tracker.tracks().iter().filter(|t| t.confirmed).collect();
        let track_places: Vec<(DangerClass, Vec2)> = confirmed
            .iter()
            .map(|t| (t.class, to_world(t.position())))
            .collect();
        let pairs = match_objects(
            &objects.iter().map(|(_, c, p)| (*c, *p)).collect::<Vec<_>>(),
            &track_places,
        );
        counts.decisions += 1;
        let mut track_matched = vec![false; confirmed.len()];
        for (_, c, _) in &objects {
            counts.objects[class_index(*c)] += 1;
        }
        let mut object_matched = vec![false; objects.len()];
        for &(i, _) in &pairs {
            object_matched[i] = true;
        }
        for (i, &((is_vehicle, k), class, place)) in objects.iter().enumerate() {
            let kind = match (is_vehicle, k >= wayguard_render::parked_instance(0)) {
                (false, _) => 0,
                (true, false) => 1,
                (true, true) => 2,
            };
            let cell = &mut counts.by_range[kind][band_of(place.distance(ego.pos))];
            cell.0 += 1;
            if object_matched[i] {
                cell.1 += 1;
            } else if seen.iter().any(|m| {
                m.class == class
                    && (ego.pos + m.position.rotated(ego.heading)).distance(place)
                        <= match_gate_m(class)
            }) {
                cell.2 += 1;
            }
        }
        for &(i, j) in &pairs {
            let (key, class, _) = objects[i];
            counts.matched[class_index(class)] += 1;
            track_matched[j] = true;
            let id = confirmed[j].id;
            if last_match.insert(key, id).is_some_and(|old| old != id) {
                counts.id_switches += 1;
            }
            let held = track_places[j].1;
            let predicted = HORIZONS_S.map(|h| {
                let p = confirmed[j].filter.predicted(h).position();
                to_world(Vec2::new(p.x, p.y))
            });
            pending.push((history.len(), key, class, held, predicted));
        }
        // False positives: confirmed tracks the camera should see now, matched to nothing.
        for (j, t) in confirmed.iter().enumerate() {
            let here = (to_world(t.position()) - ego.pos).in_frame(ego.heading);
            let in_view = here.x > 0.0
                && here.y.atan2(here.x).abs() <= 0.5 * hfov
                && here.norm() <= config.view_range_m;
            if in_view && !track_matched[j] {
                counts.false_positives += 1;
            }
        }
        // Memory: walkers near the person, out of view, and whether a person track is there.
        for w in &world.crowd.walkers {
            let rel = (w.pos - ego.pos).in_frame(ego.heading);
            let in_view = rel.x > 0.0 && rel.y.atan2(rel.x).abs() <= 0.5 * hfov;
            if rel.norm() <= NEAR_M && !in_view {
                counts.near_out_of_view += 1;
                let covered = track_places
                    .iter()
                    .any(|(c, p)| *c == DangerClass::Person && p.distance(w.pos) <= 1.0);
                counts.near_covered += usize::from(covered);
            }
        }
        history.push(truth);
        // Danger answers of the three forecasts.
        let mut row = [[[false; 2]; 4]; 3];
        for (i, p) in pipelines.iter_mut().enumerate() {
            let view = wayguard_guide::pipeline::SimView {
                render: &frame,
                world,
                renderer: &renderer,
                appearance: &appearance,
                observation: &obs,
            };
            let frame = wayguard_guide::pipeline::CameraFrame::simulated(view)
                .map_err(|e| RolloutError::Camera(e.to_string()))?;
            let advice = p
                .step(&frame, t)
                .map_err(|e| RolloutError::Camera(e.to_string()))?;
            if let Some(d) = &advice.decision {
                row[i] = danger_answers(d, shield_config.thresholds.dynamic_block);
            }
        }
        let gt = wayguard_datagen::future_masks::ground_truth(
            world,
            &renderer,
            &forecast_camera,
            &appearance,
            wayguard_shield::oracle::FORECAST_STEPS,
        );
        let oracle = wayguard_shield::oracle::shield_inputs(gt, world)
            .map_err(|e| RolloutError::Camera(e.to_string()))?;
        let forward = wayguard_shield::baseline_logits(wayguard_core::Action::Forward);
        let d = exact_shield
            .decide(&oracle.decision_input(forward, world.ego_params, None, motion))
            .map_err(|e| RolloutError::Camera(e.to_string()))?;
        row[2] = danger_answers(&d, shield_config.thresholds.dynamic_block);
        answers.push(row);
        poses.push((ego, oracle.mount));
        bodies.push(
            world
                .traffic
                .vehicles
                .iter()
                .map(|v| (v.pos, v.heading, v.length, v.width))
                .collect(),
        );
        let action = planner.act(&obs, env.town());
        planner.executed(action);
        let step = env.step(action);
        obs = step.obs;
        t += decision_s;
        if step.terminated || step.truncated {
            break;
        }
    }
    // The truth needs the future: each decision's vehicles at the next steps, in its frame.
    // Parked vehicles are not in it (nothing enters a footprint that stands still), but an
    // answer of danger where one stands in the path is told apart: the shield's vehicle
    // channel holds every vehicle the camera sees, and a step into a parked car is one the
    // shield should refuse anyway.
    let parked: Vec<Body> = env
        .world()
        .expect("reset")
        .traffic
        .parked
        .iter()
        .map(|p| {
            let f = &p.footprint;
            (f.center, f.heading, 2.0 * f.half.x, 2.0 * f.half.y)
        })
        .collect();
    let steps = wayguard_shield::oracle::FORECAST_STEPS;
    for k in 0..answers.len() {
        if k + steps >= bodies.len() {
            break;
        }
        let (pose, mount) = poses[k];
        let local = |&(c, heading, l, w): &Body| -> Body {
            (
                (c - pose.pos).in_frame(pose.heading),
                heading - pose.heading,
                l,
                w,
            )
        };
        let future: Vec<Vec<Body>> = (1..=steps)
            .map(|s| bodies[k + s].iter().map(local).collect())
            .collect();
        let truth = true_danger(&shield_config, mount, world_ego_params, decision_s, &future)?;
        let near_parked: Vec<Body> = parked
            .iter()
            .filter(|b| b.0.distance(pose.pos) < 20.0)
            .map(local)
            .collect();
        let at_parked = if near_parked.is_empty() {
            [[false; 2]; 4]
        } else {
            let standing = vec![near_parked; steps];
            true_danger(
                &shield_config,
                mount,
                world_ego_params,
                decision_s,
                &standing,
            )?
        };
        for (f, answer) in answers[k].iter().enumerate() {
            for a in 0..4 {
                for h in 0..2 {
                    let c = &mut counts.danger[f][h];
                    match (answer[a][h], truth[a][h]) {
                        (true, true) => c.0 += 1,
                        (true, false) => {
                            c.1 += 1;
                            c.3 += usize::from(at_parked[a][h]);
                        }
                        (false, true) => c.2 += 1,
                        (false, false) => {}
                    }
                }
            }
        }
    }
    for (k, key, class, held, predicted) in pending {
        for (h, horizon) in HORIZONS_S.iter().enumerate() {
            let later = k + (horizon / decision_s).round() as usize;
            if let Some(p) = history.get(later).and_then(|m| m.get(&key)) {
                counts
                    .errors
                    .push((class, h, predicted[h].distance(*p), held.distance(*p)));
            }
        }
    }
    Ok(counts)
}

/// Tracks `episodes` episodes of `scenario` (seed stream `seed`, rendered at `size`) and
/// scores them; episodes run in parallel, each a function of (seed, e) alone.
pub fn evaluate_tracking(
    walker: &str,
    scenario: &Scenario,
    config: TrackerConfig,
    size: (usize, usize),
    episodes: usize,
    seed: u64,
    on_done: impl Fn() + Sync,
) -> Result<TrackingReport, RolloutError> {
    // 20 pixels of a 512 x 260 frame, scaled with the frame's area.
    let min_pixels = ((20.0 * (size.0 * size.1) as f64 / (512.0 * 260.0)).round() as usize).max(1);
    let all: Vec<EpisodeCounts> = (0..episodes as u64)
        .into_par_iter()
        .map(|e| {
            let c = episode(walker, scenario, config, size, seed, e, min_pixels);
            on_done();
            c
        })
        .collect::<Result<_, _>>()?;
    let sum = |f: &dyn Fn(&EpisodeCounts) -> usize| all.iter().map(f).sum::<usize>();
    let objects = sum(&|c| c.objects[0] + c.objects[1]);
    let matched = sum(&|c| c.matched[0] + c.matched[1]);
    let (false_positives, id_switches) = (sum(&|c| c.false_positives), sum(&|c| c.id_switches));
    let misses = objects - matched;
    let recall = |i: usize| sum(&|c| c.matched[i]) as f64 / sum(&|c| c.objects[i]).max(1) as f64;
    let mut displacement = Vec::new();
    for class in DangerClass::ALL {
        for (h, horizon) in HORIZONS_S.iter().enumerate() {
            let rows: Vec<(f64, f64)> = all
                .iter()
                .flat_map(|c| c.errors.iter())
                .filter(|(c, i, _, _)| *c == class && *i == h)
                .map(|&(_, _, a, b)| (a, b))
                .collect();
            displacement.push(DisplacementRow {
                class,
                horizon_s: *horizon,
                pairs: rows.len(),
                tracker_m: mean_ci(&rows.iter().map(|r| r.0).collect::<Vec<_>>()),
                hold_m: mean_ci(&rows.iter().map(|r| r.1).collect::<Vec<_>>()),
            });
        }
    }
    let mut danger = Vec::new();
    for (f, name) in DANGER_FORECASTS.iter().enumerate() {
        for (h, steps) in DANGER_HORIZONS.iter().enumerate() {
            let (tp, fp, fn_, fp_parked) = all.iter().fold((0, 0, 0, 0), |acc, c| {
                let d = c.danger[f][h];
                (acc.0 + d.0, acc.1 + d.1, acc.2 + d.2, acc.3 + d.3)
            });
            danger.push(DangerRow {
                forecast: (*name).to_owned(),
                horizon_s: *steps as f64 * 0.25,
                true_positives: tp,
                false_positives: fp,
                false_positives_at_parked: fp_parked,
                false_negatives: fn_,
                recall: tp as f64 / (tp + fn_).max(1) as f64,
                recall_ci95: wilson_interval(tp, tp + fn_, Z95),
                precision: tp as f64 / (tp + fp).max(1) as f64,
                precision_ci95: wilson_interval(tp, tp + fp, Z95),
            });
        }
    }
    let mut recall_by_range = Vec::new();
    for (kind, name) in RECALL_KINDS.iter().enumerate() {
        for band in 0..=RANGE_BANDS_M.len() {
            let cell = all.iter().fold((0, 0, 0), |acc, c| {
                let d = c.by_range[kind][band];
                (acc.0 + d.0, acc.1 + d.1, acc.2 + d.2)
            });
            recall_by_range.push(RangeRecallRow {
                kind: (*name).to_owned(),
                from_m: if band == 0 {
                    0.0
                } else {
                    RANGE_BANDS_M[band - 1]
                },
                to_m: RANGE_BANDS_M.get(band).copied(),
                objects: cell.0,
                matched: cell.1,
                missed_measured: cell.2,
            });
        }
    }
    let near = sum(&|c| c.near_out_of_view);
    let covered = sum(&|c| c.near_covered);
    Ok(TrackingReport {
        scenario: scenario.name.clone(),
        walker: walker.to_owned(),
        episodes,
        seed,
        decisions: sum(&|c| c.decisions),
        width: size.0,
        height: size.1,
        objects,
        misses,
        false_positives,
        id_switches,
        mota: 1.0 - (misses + false_positives + id_switches) as f64 / objects.max(1) as f64,
        person_recall: recall(0),
        vehicle_recall: recall(1),
        displacement,
        near_out_of_view: near,
        near_out_of_view_covered: covered as f64 / near.max(1) as f64,
        near_out_of_view_covered_ci95: wilson_interval(covered, near, Z95),
        danger,
        recall_by_range,
    })
}

/// The report as Markdown tables.
pub fn markdown(r: &TrackingReport) -> String {
    let mut s = format!(
        "Tracking on `{}`, {} episodes of seed {} ({} decisions, policy `{}` walking, exact \
         panoptic frames at {}x{}):\n\n",
        r.scenario, r.episodes, r.seed, r.decisions, r.walker, r.width, r.height
    );
    s += "| objects | misses | false positives | ID switches | MOTA | person recall | vehicle recall |\n|---|---|---|---|---|---|---|\n";
    s += &format!(
        "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} |\n\n",
        r.objects,
        r.misses,
        r.false_positives,
        r.id_switches,
        r.mota,
        r.person_recall,
        r.vehicle_recall
    );
    s += "Recall by distance from the person (objects seen in the frame; *measured* counts the \
          missed ones a measurement of their class found within the match distance, so the \
          tracker, not the camera, lost them):\n\n| kind | metres | objects | recall | missed, \
          measured | missed, not measured |\n|---|---|---|---|---|---|\n";
    for row in r.recall_by_range.iter().filter(|row| row.objects > 0) {
        let band = match row.to_m {
            Some(to) => format!("{:.0}-{:.0}", row.from_m, to),
            None => format!("{:.0}+", row.from_m),
        };
        s += &format!(
            "| {} | {} | {} | {:.3} | {} | {} |\n",
            row.kind,
            band,
            row.objects,
            row.matched as f64 / row.objects as f64,
            row.missed_measured,
            row.objects - row.matched - row.missed_measured
        );
    }
    s += "\n";
    s += "Displacement on the ground of matched tracks (mean m, 95 % interval):\n\n| class | horizon s | pairs | tracker | hold the last place (copy-last) |\n|---|---|---|---|---|\n";
    for d in &r.displacement {
        s += &format!(
            "| {} | {:.0} | {} | {:.2} ({:.2}-{:.2}) | {:.2} ({:.2}-{:.2}) |\n",
            d.class.name(),
            d.horizon_s,
            d.pairs,
            d.tracker_m.mean,
            d.tracker_m.lo95,
            d.tracker_m.hi95,
            d.hold_m.mean,
            d.hold_m.lo95,
            d.hold_m.hi95
        );
    }
    s += &format!(
        "\nWalkers within 3 m of the person, out of the camera's view: {} decision-walker \
         pairs, {:.1} % covered by a person track within 1 m ({:.1}-{:.1} %; the image \
         forecast covers none of them).\n",
        r.near_out_of_view,
        100.0 * r.near_out_of_view_covered,
        100.0 * r.near_out_of_view_covered_ci95.0,
        100.0 * r.near_out_of_view_covered_ci95.1
    );
    s += "\nVehicle danger, every decision and action: does a vehicle enter the action's swept \
          footprint within the horizon (truth: the moving vehicles' true future bodies; *at a parked car* counts the false \
          positives where a parked vehicle stands in the action's path). Recall and precision \
          with 95 % intervals:\n\n| forecast | horizon s | true pos. | false pos. | of them at \
          a parked car | false neg. | recall | precision |\n|---|---|---|---|---|---|---|---|\n";
    for d in &r.danger {
        s += &format!(
            "| {} | {:.1} | {} | {} | {} | {} | {:.3} ({:.3}-{:.3}) | {:.3} ({:.3}-{:.3}) |\n",
            d.forecast,
            d.horizon_s,
            d.true_positives,
            d.false_positives,
            d.false_positives_at_parked,
            d.false_negatives,
            d.recall,
            d.recall_ci95.0,
            d.recall_ci95.1,
            d.precision,
            d.precision_ci95.0,
            d.precision_ci95.1
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn objects_are_matched_globally_within_their_class_gate() {
        let objects = [
            (DangerClass::Person, Vec2::new(0.0, 0.0)),
            (DangerClass::Person, Vec2::new(0.8, 0.0)),
            (DangerClass::Vehicle, Vec2::new(10.0, 0.0)),
        ];
        let tracks = [
            (DangerClass::Person, Vec2::new(0.5, 0.0)),
            (DangerClass::Person, Vec2::new(1.2, 0.0)),
            (DangerClass::Person, Vec2::new(10.0, 0.0)),
        ];
        // Greedy would give the first track to the nearer second object and leave the first
        // unmatched; the vehicle has no vehicle track.
        let mut m = match_objects(&objects, &tracks);
        m.sort();
        assert_eq!(m, vec![(0, 0), (1, 1)]);
    }

    #[test]
    fn the_truth_of_danger_is_the_footprint_sweep_against_the_true_bodies() {
        let mount = CameraMount {
            intrinsics: wayguard_core::camera::Intrinsics::from_fov(
                128,
                64,
                std::f64::consts::FRAC_PI_2,
            ),
            height_m: 1.6,
            pitch_rad: (-5.0f64).to_radians(),
            yaw_rad: 0.0,
        };
        let ego = wayguard_core::EgoParams {
            radius: 0.3,
            walk_speed: 1.4,
            turn: 20f64.to_radians(),
            turn_speed_fraction: 0.5,
            decision_s: 0.25,
        };
        let config = wayguard_shield::ShieldConfig::preset("tuned").unwrap();
        // A car standing across the way 2 m ahead: walking on meets it within 1.5 s, standing
        // does not; one 20 m away meets nothing.
        let near = vec![vec![(Vec2::new(2.0, 0.0), std::f64::consts::FRAC_PI_2, 4.4, 1.8)]; 12];
        let truth = true_danger(&config, mount, ego, 0.25, &near).unwrap();
        let [forward, _, _, stop] = truth;
        assert_eq!(forward, [true, true]);
        assert_eq!(stop, [false, false]);
        let far = vec![vec![(Vec2::new(20.0, 0.0), 0.0, 4.4, 1.8)]; 12];
        let truth = true_danger(&config, mount, ego, 0.25, &far).unwrap();
        assert!(truth.iter().flatten().all(|d| !d));
    }

    #[test]
    fn distances_fall_in_their_bands_and_recall_adds_up_within_a_distance() {
        assert_eq!(band_of(0.0), 0);
        assert_eq!(band_of(9.99), 0);
        assert_eq!(band_of(10.0), 1);
        assert_eq!(band_of(39.0), 3);
        assert_eq!(band_of(400.0), RANGE_BANDS_M.len());
        let row = |kind: &str, from_m: f64, to_m: Option<f64>, objects, matched| RangeRecallRow {
            kind: kind.into(),
            from_m,
            to_m,
            objects,
            matched,
            missed_measured: 0,
        };
        let report = TrackingReport {
            scenario: "mixed".into(),
            walker: "heuristic".into(),
            episodes: 1,
            seed: 1,
            decisions: 1,
            width: 512,
            height: 260,
            objects: 0,
            misses: 0,
            false_positives: 0,
            id_switches: 0,
            mota: 0.0,
            person_recall: 0.0,
            vehicle_recall: 0.0,
            displacement: Vec::new(),
            near_out_of_view: 0,
            near_out_of_view_covered: 0.0,
            near_out_of_view_covered_ci95: (0.0, 0.0),
            danger: Vec::new(),
            recall_by_range: vec![
                row("person", 0.0, Some(10.0), 10, 9),
                row("person", 10.0, Some(20.0), 10, 5),
                row("person", 40.0, None, 10, 0),
                row("moving vehicle", 0.0, Some(10.0), 4, 1),
            ],
        };
        assert_eq!(report.recall_within("person", 10.0), (9, 10));
        assert_eq!(report.recall_within("person", 20.0), (14, 20));
        assert_eq!(report.recall_within("person", 1000.0), (14, 20));
        assert_eq!(report.recall_within("moving vehicle", 20.0), (1, 4));
    }

    #[test]
    fn visible_road_users_come_from_the_instance_image() {
        let person = id::PERSON as u16 * 1000 + 7;
        let car = id::CAR as u16 * 1000 + 3;
        let parked = id::CAR as u16 * 1000 + 501;
        let mut inst = vec![person; 30];
        inst.extend(vec![car; 5]);
        inst.extend(vec![parked; 40]);
        inst.extend(vec![id::ROAD as u16; 100]);
        let v = visible(&inst, 20);
        assert_eq!(
            v,
            vec![
                ((false, 7), DangerClass::Person),
                ((true, 501), DangerClass::Vehicle)
            ]
        );
    }
}
