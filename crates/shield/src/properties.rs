//! Property tests of the shield's safety claim, on random danger fields and random logits.
//!
//! The footprint check is re-derived here by brute force: every cell of the field is tested
//! against the disc at every sampled pose of both sweeps of the action (poses from
//! `motion_primitive` directly), so that the raster walk, the unions, the time window, the
//! thresholds and the selection in the shield are all checked against an independent sweep.

use crate::config::ShieldConfig;
use crate::decide::{PedestrianSignal, ShieldState, Stage, decide};
use crate::field::{DangerField, GroundProjector, RememberedBase, StaticMemory};
use crate::forecast::DangerClass;
use crate::testkit::{Scene, decide_scene as run, decision_input, ego, mount};
use proptest::prelude::*;
use wayguard_core::math::Vec2;
use wayguard_core::{Action, Pose, motion_primitive};

const STEPS: usize = 6;

#[derive(Clone, Debug)]
struct Blob {
    step: usize,
    class: u8,
    x: f64,
    y: f64,
    r: f64,
    p: f32,
}

fn blob() -> impl Strategy<Value = Blob> {
    (
        0..STEPS,
        0u8..4,
        0.0..6.0f64,
        -3.0..3.0f64,
        0.1..1.2f64,
        0.0..=1.0f32,
    )
        .prop_map(|(step, class, x, y, r, p)| Blob {
            step,
            class,
            x,
            y,
            r,
            p,
        })
}

/// A thing cut off by the bottom edge: columns, top row, probability.
fn strip() -> impl Strategy<Value = (usize, usize, usize, usize, f32)> {
    (0..STEPS, 0usize..64, 1usize..30, 20usize..32, 0.0..=1.0f32)
        .prop_map(|(s, x0, w, y0, p)| (s, x0, (x0 + w).min(64), y0, p))
}

fn scene(blobs: &[Blob], strips: &[(usize, usize, usize, usize, f32)], confidence: f32) -> Scene {
    let mut scene = Scene::new(mount(64, 32, -5.0), STEPS);
    for b in blobs {
        let c = Vec2::new(b.x, b.y);
        match b.class {
            0 => scene.vehicle_at(b.step, c, b.r, b.p),
            1 => scene.person_at(b.step, c, b.r, b.p),
            2 => scene.obstacle_at(c, b.r, b.p),
            _ => scene.non_walkable_at(c, b.r, b.p),
        }
    }
    for &(s, x0, x1, y0, p) in strips {
        scene.vehicle_at_bottom(s, x0, x1, y0, p);
    }
    for c in &mut scene.confidence {
        c.iter_mut().for_each(|v| *v = confidence);
    }
    scene
}

fn small_config() -> ShieldConfig {
    let mut c = ShieldConfig::preset("tuned").unwrap();
    // A smaller field keeps the brute force quick; it still holds every footprint.
    c.field.forward_m = 5.0;
    c.field.half_width_m = 2.5;
    c
}

/// What the shield remembers: obstacle bases near the person (in the blind zone under the
/// camera, where only memory knows them) and, given a kerb's distance ahead, the ground
/// around the person: sidewalk before it, road beyond.
fn memory(bases: &[(f64, f64)], kerb: Option<f64>) -> StaticMemory {
    let ground = match kerb {
        Some(kerb) => (-12..=24)
            .flat_map(|i| (-12..=12).map(move |j| Vec2::new(0.05 * i as f64, 0.05 * j as f64)))
            .map(|p| {
                let road = f32::from(u8::from(p.x > kerb));
                (p, road, road)
            })
            .collect(),
        None => Vec::new(),
    };
    StaticMemory {
        bases: bases
            .iter()
            .map(|&(x, y)| RememberedBase {
                pos: Vec2::new(x, y),
                probability: 1.0,
                walked_m: 0.0,
                height_m: 0.0,
                bottom_m: 0.0,
            })
            .collect(),
        ground,
    }
}

/// The dynamic and static risk of `action` by brute force over the danger field.
fn brute_force(
    config: &ShieldConfig,
    scene: &Scene,
    memory: Option<&StaticMemory>,
    action: Action,
) -> (f32, f32) {
    let forecast = scene.forecast();
    let statics = scene.statics();
    let projector = GroundProjector::new(&scene.mount).unwrap();
    let field = DangerField::build(&config.field, &projector, &forecast, &statics, memory);
    let g = field.grid;
    let e = ego();
    let fp = &config.footprint;
    let origin = Pose {
        pos: Vec2::ZERO,
        heading: 0.0,
    };
    let (mut dynamic, mut stat) = (0.0f32, 0.0f32);
    let radius = |class: DangerClass| {
        e.radius
            + match class {
                DangerClass::Vehicle => fp.d_safe_m,
                DangerClass::Person => fp.person_clearance_m,
            }
    };
    for (k, held) in (0..field.steps).flat_map(|k| [(k, false), (k, true)]) {
        let n = fp.samples_per_step;
        let poses: Vec<Vec2> = (0..=n)
            .map(|j| {
                let t = (k as f64 + j as f64 / n as f64) * field.step_s;
                let t = if held { t } else { t.min(e.decision_s) };
                motion_primitive(origin, action, t, &e).pos
            })
            .collect();
        let lo = k.saturating_sub(fp.time_window_steps);
        let hi = (k + fp.time_window_steps).min(field.steps - 1);
        for c in 0..g.len() {
            let q = g.centre(c);
            for class in DangerClass::ALL {
                // Against people only newly covered ground counts: not standing after the
                // step, not the disc stood on now.
                let standing = !held && k as f64 * field.step_s >= e.decision_s;
                let beyond = k >= fp.person_horizon_steps;
                if class == DangerClass::Person && (standing || beyond || q.norm() <= radius(class))
                {
                    continue;
                }
                if poses.iter().any(|p| p.distance(q) <= radius(class)) {
                    for s in lo..=hi {
                        dynamic = dynamic.max(field.dynamic(s, class, c));
                    }
                }
            }
        }
    }
    // Static hazards: the one-decision step of FORWARD (a turn turns on the spot beside an
    // obstacle or at the kerb), less the back half of the disc the person stands on;
    // non-walkable ground not for a person on the carriageway unless the step takes them
    // further onto it.
    if action != Action::Forward {
        return (dynamic, stat);
    }
    let n = fp.samples_per_step;
    let step: Vec<Vec2> = (0..=n)
        .map(|j| motion_primitive(origin, action, e.decision_s * j as f64 / n as f64, &e).pos)
        .collect();
    let rs = e.radius + fp.static_margin_m + g.cell * std::f64::consts::FRAC_1_SQRT_2;
    let on = |c: usize| {
        field.ground_known(c) && (field.non_walkable(c) > 0.5 || field.drivable(c) > 0.5)
    };
    let under = |p: Vec2| -> Vec<usize> {
        (0..g.len())
            .filter(|c| g.centre(*c).distance(p) <= e.radius)
            .collect()
    };
    let now = under(Vec2::ZERO);
    let stranded = 2 * now.iter().filter(|c| on(**c)).count() > now.len();
    // Mean depth onto the carriageway over known ground: non-walkable 1, drivable 1.
    let depth = |cells: &[usize]| {
        let known: Vec<usize> = cells
            .iter()
            .copied()
            .filter(|&c| field.ground_known(c))
            .collect();
        let sum: usize = known
            .iter()
            .map(|&c| {
                usize::from(field.non_walkable(c) > 0.5) + usize::from(field.drivable(c) > 0.5)
            })
            .sum();
        (sum, known.len())
    };
    let ((d_now, k_now), (d_after, k_after)) = (depth(&now), depth(&under(*step.last().unwrap())));
    // Deeper by more than a quarter of a class.
    let further_onto = 4 * d_after * k_now > (4 * d_now + k_now) * k_after;
    for c in 0..g.len() {
        let q = g.centre(c);
        let road = if stranded && !further_onto {
            0.0
        } else {
            field.non_walkable(c)
        };
        let v = field.obstacle(c).max(road);
        let behind_under = q.norm() <= e.radius && q.x <= 0.0;
        if v > stat && !behind_under && step.iter().any(|p| p.distance(q) <= rs) {
            stat = v;
        }
    }
    (dynamic, stat)
}

fn logits() -> impl Strategy<Value = [f64; 4]> {
    prop::array::uniform4(-5.0..5.0f64)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// The executed move's footprint never exceeds a blocking threshold (the release level
    /// if it was blocked before); STOP is executed when every move does.
    #[test]
    fn executed_moves_are_feasible_and_stop_when_none_is(
        blobs in prop::collection::vec(blob(), 0..8),
        strips in prop::collection::vec(strip(), 0..2),
        confidence in 0.3..=1.0f32,
        logits in logits(),
        previously in prop::array::uniform4(any::<bool>()),
        uncertainty in any::<bool>(),
        aggregate in any::<bool>(),
        bases in prop::collection::vec((-0.3..1.0f64, -0.7..0.7f64), 0..4),
        // Clear of the person's centre, so that they stand on the road or not by a margin.
        kerb in prop::option::of(prop_oneof![-0.4..-0.1f64, 0.1..0.4f64]),
    ) {
        let mut config = small_config();
        config.stages.uncertainty = uncertainty;
        config.stages.aggregate_risk = aggregate;
        let sc = scene(&blobs, &strips, confidence);
        let remembered = memory(&bases, kerb);
        let state = ShieldState {
            blocked: previously,
            memory: Some(remembered.clone()),
            ..ShieldState::default()
        };
        let (d, next) = run(&config, &state, &sc, logits);
        prop_assert_eq!(d.stranded, kerb.is_some_and(|k| k < 0.0));
        let t = config.thresholds;
        let limits = |a: Action| if previously[a.index()] {
            (t.dynamic_release, t.static_release)
        } else {
            (t.dynamic_block, t.static_block)
        };
        let feasible = |a: Action| {
            let (dy, st) = brute_force(&config, &sc, Some(&remembered), a);
            let (ld, ls) = limits(a);
            dy <= ld && st <= ls
        };
        prop_assert!(d.shielded_logits[Action::Stop.index()].is_some(), "STOP is never masked");
        if d.executed != Action::Stop {
            prop_assert!(feasible(d.executed), "{:?} executed but infeasible: {}", d.executed, d.reason);
        }
        let moves = [Action::Forward, Action::Left, Action::Right];
        if moves.iter().all(|a| !feasible(*a)) {
            prop_assert_eq!(d.executed, Action::Stop);
        }
        for a in moves {
            prop_assert_eq!(next.blocked[a.index()], !feasible(a));
        }
        prop_assert!(!next.blocked[Action::Stop.index()]);
        if d.evade.is_some() {
            prop_assert_eq!(d.executed, Action::Stop);
            prop_assert!(d.risks_per_action[Action::Stop.index()].vehicle > t.dynamic_block);
        }
    }

    /// The crossing rule refuses exactly the moves whose step ends on the carriageway (its
    /// end disc's centre past a straight crossing edge `kerb` metres ahead, by more than a
    /// grid cell), only under DON'T WALK and only for a person not on it yet; STOP never.
    /// Under WALK it changes nothing: the decision is the one with no signal in view.
    #[test]
    fn the_crossing_rule_refuses_exactly_the_steps_onto_the_carriageway(
        blobs in prop::collection::vec(blob(), 0..6),
        logits in logits(),
        kerb in -0.5..0.8f64,
    ) {
        let config = small_config();
        let e = ego();
        let origin = Pose { pos: Vec2::ZERO, heading: 0.0 };
        let moves = [Action::Forward, Action::Left, Action::Right];
        let ends = moves.map(|a| motion_primitive(origin, a, e.decision_s, &e).pos);
        prop_assume!(kerb.abs() > 0.15 && ends.iter().all(|p| (p.x - kerb).abs() > 0.15));
        // A crossing beyond the kerb (walkable, drivable), sidewalk before it, around the
        // person, where the camera does not see.
        let ground = (-12..=24)
            .flat_map(|i| (-12..=12).map(move |j| Vec2::new(0.05 * i as f64, 0.05 * j as f64)))
            .map(|p| (p, 0.0, f32::from(u8::from(p.x > kerb))))
            .collect();
        let state = ShieldState {
            memory: Some(StaticMemory { bases: Vec::new(), ground }),
            ..ShieldState::default()
        };
        let sc = scene(&blobs, &[], 1.0);
        let (forecast, statics) = (sc.forecast(), sc.statics());
        let with = |signal| {
            let input = crate::decide::DecisionInput {
                pedestrian_signal: signal,
                ..decision_input(&sc, &forecast, &statics, logits)
            };
            decide(&config, &state, &input).unwrap().0
        };
        let (none, walk, dont) = (with(None), with(Some(PedestrianSignal::Walk)),
            with(Some(PedestrianSignal::DontWalk)));
        prop_assert_eq!((walk.executed, walk.masked_by), (none.executed, none.masked_by));
        prop_assert!(!none.masked_by.contains(&Some(Stage::Signal)));
        prop_assert_eq!(dont.stranded, kerb < 0.0);
        prop_assert!(dont.shielded_logits[Action::Stop.index()].is_some(), "STOP is never masked");
        for (a, end) in moves.into_iter().zip(ends) {
            let refused = kerb > 0.0 && end.x > kerb;
            let i = a.index();
            if refused {
                prop_assert!(dont.shielded_logits[i].is_none(), "{:?} allowed: {}", a, dont.reason);
                prop_assert!(none.masked_by[i].is_some() || dont.masked_by[i] == Some(Stage::Signal));
            } else {
                prop_assert_eq!(dont.masked_by[i], none.masked_by[i], "{:?}: {}", a, dont.reason);
            }
        }
    }

    /// With every stage off the shield returns the policy's argmax.
    #[test]
    fn with_every_stage_off_the_policy_decides(
        blobs in prop::collection::vec(blob(), 0..6),
        logits in logits(),
    ) {
        let mut config = small_config();
        config.stages.uncertainty = false;
        config.stages.collision = false;
        config.stages.signal = false;
        config.stages.aggregate_risk = false;
        let (d, next) = run(&config, &ShieldState::default(), &scene(&blobs, &[], 1.0), logits);
        let best = Action::ALL
            .into_iter()
            .max_by(|a, b| logits[a.index()].total_cmp(&logits[b.index()]))
            .unwrap();
        let unique = logits.iter().filter(|l| **l == logits[best.index()]).count() == 1;
        prop_assert_eq!(d.executed, d.proposed);
        prop_assert!(!d.overridden && d.evade.is_none());
        if unique {
            prop_assert_eq!(d.executed, best);
        }
        prop_assert_eq!(next.blocked, [false; 4]);
    }

    /// Same inputs, same output: no hidden state, no clock.
    #[test]
    fn decisions_are_pure(
        blobs in prop::collection::vec(blob(), 0..6),
        strips in prop::collection::vec(strip(), 0..2),
        logits in logits(),
        previously in prop::array::uniform4(any::<bool>()),
    ) {
        let config = small_config();
        let state = ShieldState { blocked: previously, ..ShieldState::default() };
        let a = run(&config, &state, &scene(&blobs, &strips, 0.8), logits);
        let b = run(&config, &state, &scene(&blobs, &strips, 0.8), logits);
        prop_assert_eq!(a, b);
    }
}
