//! The swept footprint of each action and its risk.
//!
//! Moving things: STOP is never masked, so after any advice the person may stop; an action is
//! therefore safe only if walking it for one decision and then standing still stays clear of
//! predicted vehicles for the whole horizon (the fallback sweep); people give way to a person
//! who stands, so against them only the ground the move newly covers counts (not the disc
//! the person stands on, not the standing after the step). It must also not walk into
//! predicted things if the person keeps it up (the held sweep), which is where a person ahead
//! in the walking line shows; against people over the first second only
//! (`person_horizon_steps`): they walk slowly, and a person told STOP stops. At forecast step k
//! each sweep's footprint is the person's disc (radius + d_safe against vehicles, radius +
//! a smaller clearance against people, who move slowly and give way) at every pose passed through
//! between steps k - 1 and k (the exact primitive of `wayguard_core::motion_primitive`),
//! compared with the danger of step k and `time_window_steps` either side. The fallback sweep
//! looks before it steps: the place the person will stand is ahead, where the camera looks,
//! so a vehicle that will come to it is in view when it does, even one that a camera at that
//! place, facing the same way, could not see coming from the side.
//!
//! Static hazards do not move; they matter only if the person walks into them, and the next
//! decision can always stop or turn, so they are checked on the ground the one-decision move
//! newly covers (disc radius + static margin, less the back half of the disc the person
//! stands on: the step moves away from what touches it there), in the
//! static field with its memory of what the camera saw before. They count against FORWARD
//! only: beside an obstacle or at the kerb a person turns on the spot, as the simulator's ego
//! does, so a turn never carries the person into either. A person already on the
//! carriageway (on the road, or on a crossing, where vehicles drive too) must be able to walk
//! off it by the shortest way, so non-walkable ground then counts for nothing unless the step
//! takes them further onto it, as in the classical planner of `wayguard_sim::policy`: held at
//! the edge of a crossing for the road beside it, a person was left standing there until the
//! signal changed and a car came.

use crate::config::FootprintConfig;
use crate::field::DangerField;
use crate::forecast::DangerClass;
use serde::{Deserialize, Serialize};
use wayguard_core::math::Vec2;
use wayguard_core::{Action, EgoParams, Pose, motion_primitive};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StaticKind {
    Obstacle,
    NonWalkable,
}

impl StaticKind {
    pub fn name(self) -> &'static str {
        match self {
            StaticKind::Obstacle => "obstacle",
            StaticKind::NonWalkable => "road (not walkable)",
        }
    }
}

/// The risks of one action.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionRisk {
    pub action: Action,
    /// Highest confidence-weighted probability of a moving thing under the footprint.
    pub dynamic: f32,
    /// What and when (0-based forecast step) that maximum is, and the forecast's confidence.
    pub dynamic_class: Option<DangerClass>,
    pub dynamic_step: Option<usize>,
    pub dynamic_confidence: f32,
    /// The same maximum over vehicles alone (standing in a vehicle's path raises `evade`).
    pub vehicle: f32,
    pub vehicle_step: Option<usize>,
    /// Highest static risk (obstacle or non-walkable ground) along the held action, what it
    /// is and how far from the person.
    pub static_risk: f32,
    pub static_kind: Option<StaticKind>,
    pub static_distance_m: f32,
    /// Confidence-weighted probability integrated over the fallback footprint's area and
    /// time, m^2 s.
    pub integrated: f32,
    /// Whether the action's step (one decision) ends with the person on the carriageway (a
    /// crossing or the road, by [`on_carriageway`]); never for STOP.
    #[serde(default)]
    pub onto_carriageway: bool,
}

impl ActionRisk {
    /// An action that meets nothing.
    pub fn clear(action: Action) -> Self {
        ActionRisk {
            action,
            dynamic: 0.0,
            dynamic_class: None,
            dynamic_step: None,
            dynamic_confidence: 0.0,
            vehicle: 0.0,
            vehicle_step: None,
            static_risk: 0.0,
            static_kind: None,
            static_distance_m: 0.0,
            integrated: 0.0,
            onto_carriageway: false,
        }
    }

    /// The larger of the two risks, for ranking actions.
    pub fn peak(&self) -> f32 {
        self.dynamic.max(self.static_risk)
    }
}

/// Marks cells already visited in the current union without clearing a whole raster.
struct Union {
    stamp: Vec<u32>,
    generation: u32,
    cells: Vec<usize>,
}

impl Union {
    fn new(n: usize) -> Self {
        Self {
            stamp: vec![0; n],
            generation: 0,
            cells: Vec::new(),
        }
    }

    fn start(&mut self) {
        self.generation += 1;
        self.cells.clear();
    }

    fn add_disc(&mut self, field: &DangerField, c: Vec2, r: f64) {
        let (stamp, generation, cells) = (&mut self.stamp, self.generation, &mut self.cells);
        field.grid.for_disc(c, r, |i| {
            if stamp[i] != generation {
                stamp[i] = generation;
                cells.push(i);
            }
        });
    }
}

/// Whether the person stands on the carriageway: [`on_carriageway`] at their own place.
pub fn is_stranded(field: &DangerField, radius: f64) -> bool {
    on_carriageway(field, Vec2::ZERO, radius)
}

/// Whether a disc at `centre` stands on the carriageway: more than half of the cells under it
/// are ground the camera saw (now or before) that is more likely non-walkable or drivable
/// than not (the road, or a crossing, which vehicles drive over too).
pub fn on_carriageway(field: &DangerField, centre: Vec2, radius: f64) -> bool {
    let (mut on, mut all) = (0usize, 0usize);
    field.grid.for_disc(centre, radius, |c| {
        all += 1;
        if field.ground_known(c) && (field.non_walkable(c) > 0.5 || field.drivable(c) > 0.5) {
            on += 1;
        }
    });
    2 * on > all
}

/// How far onto the carriageway a disc at `centre` stands, over the cells under it whose
/// ground is known: each counts 1 for non-walkable and 1 for drivable ground (parking 1, a
/// crossing 1, a lane vehicles drive 2); the sum and the number of known cells.
fn carriageway_depth(field: &DangerField, centre: Vec2, radius: f64) -> (usize, usize) {
    let (mut depth, mut known) = (0usize, 0usize);
    field.grid.for_disc(centre, radius, |c| {
        if field.ground_known(c) {
            known += 1;
            depth +=
                usize::from(field.non_walkable(c) > 0.5) + usize::from(field.drivable(c) > 0.5);
        }
    });
    (depth, known)
}

/// The risks of every action, in `Action::ALL` order; `stranded` from [`is_stranded`].
pub fn action_risks(
    field: &DangerField,
    cfg: &FootprintConfig,
    ego: &EgoParams,
    stranded: bool,
) -> [ActionRisk; 4] {
    let mut union = Union::new(field.grid.len());
    Action::ALL.map(|a| action_risk(field, cfg, ego, a, stranded, &mut union))
}

fn action_risk(
    field: &DangerField,
    cfg: &FootprintConfig,
    ego: &EgoParams,
    action: Action,
    stranded: bool,
    union: &mut Union,
) -> ActionRisk {
    let origin = Pose {
        pos: Vec2::ZERO,
        heading: 0.0,
    };
    let mut risk = ActionRisk::clear(action);
    risk.onto_carriageway = action != Action::Stop
        && on_carriageway(
            field,
            motion_primitive(origin, action, ego.decision_s, ego).pos,
            ego.radius,
        );
    let dt = field.step_s;
    let cell_area = (field.grid.cell * field.grid.cell) as f32;
    let held = |t: f64| motion_primitive(origin, action, t, ego);
    let fallback = |t: f64| held(t.min(ego.decision_s));
    // STOP held is STOP.
    let sweeps: &[&dyn Fn(f64) -> Pose] = if action == Action::Stop {
        &[&fallback]
    } else {
        &[&fallback, &held]
    };
    for class in DangerClass::ALL {
        let radius = ego.radius
            + match class {
                DangerClass::Vehicle => cfg.d_safe_m,
                DangerClass::Person => cfg.person_clearance_m,
            };
        for (sweep, at) in sweeps.iter().enumerate() {
            let mut standing_built = false;
            for k in 0..field.steps {
                let (t0, t1) = (k as f64 * dt, (k + 1) as f64 * dt);
                if sweep == 0 && t0 >= ego.decision_s {
                    // Standing from here on: every later step has the same disc.
                    if !standing_built {
                        union.start();
                        union.add_disc(field, at(t1).pos, radius);
                        standing_built = true;
                    }
                } else {
                    union.start();
                    let n = cfg.samples_per_step;
                    for j in 0..=n {
                        let t = t0 + (t1 - t0) * j as f64 / n as f64;
                        union.add_disc(field, at(t).pos, radius);
                    }
                }
                let lo = k.saturating_sub(cfg.time_window_steps);
                let hi = (k + cfg.time_window_steps).min(field.steps - 1);
                // People give way to a person who stands (the simulator's walkers never step
                // into the person's disc), so against people only moving counts, and only on
                // ground it newly covers: not after the step, not on the disc stood on now;
                // and a kept-up move only over `person_horizon_steps`.
                let standing = sweep == 0 && t0 >= ego.decision_s;
                let person = class == DangerClass::Person;
                let beyond = k >= cfg.person_horizon_steps;
                for &c in &union.cells {
                    if sweep == 0 {
                        risk.integrated += field.dynamic(k, class, c) * cell_area * dt as f32;
                    }
                    if person && (standing || beyond || field.grid.centre(c).norm() <= radius) {
                        continue;
                    }
                    for s in lo..=hi {
                        let d = field.dynamic(s, class, c);
                        // Ties go to the earliest step: the reason gives the soonest danger.
                        if d > risk.dynamic
                            || (d == risk.dynamic
                                && d > 0.0
                                && risk.dynamic_step.is_some_and(|x| s < x))
                        {
                            risk.dynamic = d;
                            risk.dynamic_class = Some(class);
                            risk.dynamic_step = Some(s);
                            risk.dynamic_confidence = field.confidence(s, c);
                        }
                        if class == DangerClass::Vehicle && d > risk.vehicle {
                            risk.vehicle = d;
                            risk.vehicle_step = Some(s);
                        }
                    }
                }
            }
        }
    }
    // A person beside an obstacle or at the kerb turns on the spot (as the simulator's ego
    // does, `wayguard_sim::world::turn_meets_kerb`), so static hazards count against FORWARD
    // only. Counted against turns, the road left a person who faced it at the kerb unable to
    // turn away (a turn's arc bulges half a metre forward): every move blocked, standing
    // there for the rest of the episode, in 32 of the shipped policy's 50 episodes of seed 2.
    if action != Action::Forward {
        return risk;
    }
    // A cell stands for every point in it: it counts if any of it lies within the margin, so
    // that rasterising a remembered base (kept at its exact position) never moves it out of
    // reach. Tested at the cell's centre, a pole 0.27 m beside the walking line was placed in
    // a cell centred 0.35 m from it, and the person walked into it.
    let static_radius =
        ego.radius + cfg.static_margin_m + field.grid.cell * std::f64::consts::FRAC_1_SQRT_2;
    union.start();
    let n = cfg.samples_per_step;
    for j in 0..=n {
        let t = ego.decision_s * j as f64 / n as f64;
        union.add_disc(
            field,
            motion_primitive(origin, action, t, ego).pos,
            static_radius,
        );
    }
    // Walking off the carriageway or along it, non-walkable ground does not count for a
    // person on it; walking further onto it (deeper, on the mean over the ground known under
    // the disc, after the step than now by more than a quarter of a class: a few stray cells
    // do not make a step along a parking lane one into the traffic), it does. Zeroed for
    // every step, a person whom a turn's arc had carried half onto the road at the kerb
    // walked on into the lane.
    let (depth_now, known_now) = carriageway_depth(field, Vec2::ZERO, ego.radius);
    let (depth_after, known_after) = carriageway_depth(field, held(ego.decision_s).pos, ego.radius);
    let further_onto = 4 * depth_after * known_now > (4 * depth_now + known_now) * known_after;
    let road_counts = !stranded || further_onto;
    // Of the disc stood on, the front half counts: the step carries the body into what
    // touches it there. Skipping the whole disc, the person pushed against an obstacle
    // touching the front of their body decision after decision (seed 3: 28 of the shipped
    // policy's 60 contacts with static things and parked vehicles were with one 0.30-0.33 m
    // from the centre, ahead of its side). What is beside or behind the centre the step
    // moves away from.
    for &c in &union.cells {
        let q = field.grid.centre(c);
        if q.norm() <= ego.radius && q.x <= 0.0 {
            continue;
        }
        let non_walkable = if road_counts {
            field.non_walkable(c)
        } else {
            0.0
        };
        for (kind, v) in [
            (StaticKind::Obstacle, field.obstacle(c)),
            (StaticKind::NonWalkable, non_walkable),
        ] {
            let distance = q.norm() as f32;
            // Ties go to the nearest cell: the reason gives the hazard's near edge.
            if v > risk.static_risk
                || (v == risk.static_risk && v > 0.0 && distance < risk.static_distance_m)
            {
                risk.static_risk = v;
                risk.static_kind = Some(kind);
                risk.static_distance_m = distance;
            }
        }
    }
    risk
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ShieldConfig;
    use crate::field::{GroundProjector, RememberedBase, StaticMemory};
    use crate::testkit::{Scene, ego, mount};

    #[test]
    fn a_remembered_obstacle_within_reach_of_the_step_blocks_it_wherever_it_lies_in_its_cell() {
        let cfg = ShieldConfig::preset("tuned").unwrap();
        let scene = Scene::new(mount(128, 64, -5.0), 12);
        let (forecast, statics) = (scene.forecast(), scene.statics());
        let projector = GroundProjector::new(&scene.mount).unwrap();
        let ego = ego();
        let step = ego.walk_speed * ego.decision_s;
        let reach = ego.radius + cfg.footprint.static_margin_m;
        // Points up to the edge of the step's reach, on an irregular lattice so that they
        // fall anywhere in a cell: ahead of the centre also in the disc stood on (the step
        // carries the body into them), not a cell's width or less from its back half.
        let mut checked = 0;
        for i in 0..=60 {
            for j in -40..=40 {
                let p = Vec2::new(-0.3 + 0.0173 * i as f64, 0.0157 * j as f64);
                let along = p.x.clamp(0.0, step);
                let distance = p.distance(Vec2::new(along, 0.0));
                let by_back_half =
                    p.norm() <= ego.radius + cfg.field.cell_m && p.x <= cfg.field.cell_m;
                if distance > reach || by_back_half {
                    continue;
                }
                let memory = StaticMemory {
                    // Low enough that the bottom row's view past it does not refute it.
                    bases: vec![RememberedBase {
                        pos: p,
                        probability: 1.0,
                        walked_m: 0.0,
                        height_m: 0.0,
                        bottom_m: 0.0,
                    }],
                    ground: Vec::new(),
                };
                let field =
                    DangerField::build(&cfg.field, &projector, &forecast, &statics, Some(&memory));
                let risks = action_risks(&field, &cfg.footprint, &ego, false);
                assert_eq!(
                    (risks[0].static_risk, risks[0].static_kind),
                    (1.0, Some(StaticKind::Obstacle)),
                    "an obstacle at {p:?}, {distance:.3} m from the step's line"
                );
                checked += 1;
            }
        }
        assert!(checked > 500, "{checked}");
    }

    #[test]
    fn on_the_carriageway_the_road_blocks_only_the_step_further_onto_it() {
        // Remembered ground around the person, (non-walkable, drivable) beyond a line across
        // the walking direction and before it.
        const SIDEWALK: (f32, f32) = (0.0, 0.0);
        const PARKING: (f32, f32) = (1.0, 0.0);
        const LANE: (f32, f32) = (1.0, 1.0);
        let cfg = ShieldConfig::preset("tuned").unwrap();
        let scene = Scene::new(mount(128, 64, -5.0), 12);
        let (forecast, statics) = (scene.forecast(), scene.statics());
        let projector = GroundProjector::new(&scene.mount).unwrap();
        let forward = |before: (f32, f32), line_m: f64, beyond: (f32, f32)| {
            let ground = (-20..=20)
                .flat_map(|i| (-12..=12).map(move |j| Vec2::new(0.05 * i as f64, 0.05 * j as f64)))
                .map(|p| {
                    let (nw, dr) = if p.x > line_m { beyond } else { before };
                    (p, nw, dr)
                })
                .collect();
            let memory = StaticMemory {
                bases: Vec::new(),
                ground,
            };
            let field =
                DangerField::build(&cfg.field, &projector, &forecast, &statics, Some(&memory));
            let stranded = is_stranded(&field, ego().radius);
            let risk = action_risks(&field, &cfg.footprint, &ego(), stranded)[0];
            (stranded, risk.static_risk)
        };
        // Half onto the road at the kerb, facing it: the step further onto it is blocked.
        assert_eq!(forward(SIDEWALK, -0.1, LANE), (true, 1.0));
        // In a parking lane facing the lane vehicles drive: blocked too.
        assert_eq!(forward(PARKING, 0.1, LANE), (true, 1.0));
        // Facing the sidewalk or the parking lane from the road, the step off it is free; so
        // is one along it.
        assert_eq!(forward(LANE, 0.1, SIDEWALK), (true, 0.0));
        assert_eq!(forward(LANE, 0.1, PARKING), (true, 0.0));
        assert_eq!(forward(LANE, -1.0, LANE), (true, 0.0));
        // On the sidewalk facing the road: blocked, as ever.
        assert_eq!(forward(SIDEWALK, 0.2, LANE), (false, 1.0));
    }
}
