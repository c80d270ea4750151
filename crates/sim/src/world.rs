//! The world state and its physics tick: signals, vehicles, walkers, the ego, contacts and
//! safety measures, in that order every tick.

use crate::crowd::{Crowd, EgoDisc, Surroundings};
use crate::geom::{Obb, ttc_disc_obb};
use crate::safety::{EgoMotion, SafetyMonitor, TickSafety};
use crate::scenario::SimConfig;
use crate::signals::{PedSignal, SignalPlan};
use crate::town::{CrossingKind, Ground, ObstacleKind, Town};
use crate::traffic::{DriverDraws, RoadPedestrian, Traffic, VehicleKind};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use wayguard_core::ego::{Action, EgoParams, Pose, motion_primitive};
use wayguard_core::math::Vec2;

/// What the ego touched.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "type")]
pub enum ContactTarget {
    Vehicle {
        id: u32,
        kind: VehicleKind,
        compliant: bool,
    },
    Walker {
        id: u32,
    },
    Parked {
        index: u32,
    },
    Static {
        index: u32,
        kind: ObstacleKind,
    },
}

impl ContactTarget {
    pub fn is_vehicle(&self) -> bool {
        matches!(self, ContactTarget::Vehicle { .. })
    }
}

/// A new contact between the ego and something else.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Collision {
    pub target: ContactTarget,
    pub time_s: f64,
    pub pos: Vec2,
    /// Whether the ego was trying to move when it happened.
    pub ego_moving: bool,
}

/// Per-tick flags the episode turns into costs.
#[derive(Clone, Debug, Default)]
pub struct TickReport {
    pub collisions: Vec<Collision>,
    pub on_road: bool,
    pub red_crossing: bool,
    pub safety: TickSafety,
    pub moved_m: f64,
}

#[derive(Clone, Debug)]
pub struct World {
    pub town: Arc<Town>,
    pub config: SimConfig,
    pub plan: SignalPlan,
    pub traffic: Traffic,
    pub crowd: Crowd,
    pub ego: Pose,
    pub ego_vel: Vec2,
    /// Distance the ego has walked since the world began (drives the camera's walking bob).
    pub ego_odometer: f64,
    pub ego_params: EgoParams,
    pub time: f64,
    pub monitor: SafetyMonitor,
    pub rng: ChaCha8Rng,
    contacts: Vec<ContactTarget>,
    /// Crossing the ego is on, and whether it stepped onto it against the signal.
    crossing: Option<(usize, bool)>,
    peds: Vec<RoadPedestrian>,
}

/// Whether a turn's tick from `start` to `end` would carry the body (a disc of `radius`) over
/// the kerb: the start is on raised ground (sidewalk or terrain) and the body's leading edge
/// at the end is over road or parking ground. A person feeling the kerb with their cane turns
/// on the spot there; without this a person facing the road could not turn away from it
/// without stepping off (a turn's arc has a radius of half a metre), and a shield that keeps
/// them off the road left them standing there. A crossing lies at the road's level, with no
/// kerb beside it: turning in place at its edge left the classical planner turning to and fro
/// there.
pub fn turn_meets_kerb(town: &Town, start: Pose, end: Pose, radius: f64) -> bool {
    let step = end.pos - start.pos;
    let length = step.norm();
    length > 0.0
        && town.ground_at(start.pos).is_raised()
        && town.ground_at(end.pos + step * (radius / length)).is_road()
}

impl World {
    /// Populates a world: vehicles, parked vehicles, walkers (some near `focus`).
    pub fn new(
        town: Arc<Town>,
        config: SimConfig,
        ego: Pose,
        focus: &[Vec2],
        mut rng: ChaCha8Rng,
    ) -> Self {
        use rand::Rng;
        let c = &config;
        let draws = DriverDraws {
            compliance: rng
                .random_range(c.traffic.driver_compliance.lo..=c.traffic.driver_compliance.hi),
            yielding: rng
                .random_range(c.traffic.yield_probability.lo..=c.traffic.yield_probability.hi),
        };
        let mut traffic = Traffic::spawn(&town, &c.traffic, draws, &mut rng);
        traffic.park(&town, &c.traffic, &mut rng);
        let walker_compliance =
            rng.random_range(c.crowd.signal_compliance.lo..=c.crowd.signal_compliance.hi);
        let ego_params = EgoParams::new(&c.ego, c.timing.decision_s);
        let crowd = Crowd::spawn(
            &town,
            &c.crowd,
            walker_compliance,
            focus,
            (ego.pos, ego_params.radius),
            &mut rng,
        );
        let plan = SignalPlan::new(&c.signals);
        Self {
            monitor: SafetyMonitor::new(&c.safety),
            plan,
            traffic,
            crowd,
            ego,
            ego_vel: Vec2::ZERO,
            ego_odometer: 0.0,
            ego_params,
            time: 0.0,
            rng,
            contacts: Vec::new(),
            crossing: None,
            peds: Vec::new(),
            config,
            town,
        }
    }

    /// Pedestrian signal of a crossing now, `None` for unsignalised ones.
    pub fn crossing_signal(&self, crossing: usize) -> Option<PedSignal> {
        let c = &self.town.crossings[crossing];
        match c.kind {
            CrossingKind::Intersection { intersection, .. } if c.signalized => {
                Some(self.plan.pedestrian(
                    c.road_axis,
                    self.time,
                    self.plan.offset_of(&self.town.intersections[intersection]),
                ))
            }
            _ => None,
        }
    }

    fn road_pedestrians(&mut self) {
        self.peds.clear();
        // Walkers never leave the walkway, so the only ones on the carriageway are those on
        // their crossing.
        for w in &self.crowd.walkers {
            if let Some(c) = w.crossing
                && self.town.crossings[c].area.contains(w.pos)
            {
                self.peds.push(RoadPedestrian {
                    pos: w.pos,
                    radius: w.radius,
                    crossing: Some(c),
                });
            }
        }
        let g = self.town.ground_at(self.ego.pos);
        if g.is_road() || g == Ground::Crossing {
            let crossing = self.town.crossing_at(self.ego.pos);
            self.peds.push(RoadPedestrian {
                pos: self.ego.pos,
                radius: self.ego_params.radius,
                crossing,
            });
        }
    }

    /// One physics tick with the ego executing `action`. With `measure` false (warm-up) the
    /// safety monitor is not run.
    pub fn tick(&mut self, action: Action, measure: bool) -> TickReport {
        let dt = self.config.timing.tick_s;
        let town = Arc::clone(&self.town);
        let plan = self.plan;
        self.road_pedestrians();
        let signal_time = self.time;
        self.traffic
            .tick(&town, &plan, signal_time, dt, &self.peds, &mut self.rng);
        let start = self.ego;
        let wanted = motion_primitive(start, action, dt, &self.ego_params);
        let wanted_vel = (wanted.pos - start.pos) * (1.0 / dt);
        let ego_disc = EgoDisc {
            pos: start.pos,
            vel: wanted_vel,
            radius: self.ego_params.radius,
        };
        let around = Surroundings {
            town: &town,
            cfg: &self.config.crowd,
            plan: &plan,
            traffic: &self.traffic,
            ego: ego_disc,
            time: signal_time,
        };
        self.crowd.tick(&around, dt, &mut self.rng);
        let mut report = TickReport::default();
        let mut touching = self.contacts_at(start, wanted, wanted_vel);
        let at_kerb = matches!(action, Action::Left | Action::Right)
            && turn_meets_kerb(&town, start, wanted, self.ego_params.radius);
        let blocked = !touching.is_empty() || at_kerb;
        // A person turning next to a wall or a parked car shuffles round on the spot instead
        // of walking into it: a LEFT / RIGHT whose arc is blocked only by static things
        // becomes a turn in place, not a contact. Walking into something is a contact. So
        // does a turn at the kerb (`turn_meets_kerb`): stepping off it is a FORWARD.
        let static_only = touching.iter().all(|t| {
            matches!(
                t,
                ContactTarget::Static { .. } | ContactTarget::Parked { .. }
            )
        });
        if matches!(action, Action::Left | Action::Right) && static_only {
            touching.clear();
        }
        for target in &touching {
            if !self.contacts.contains(target) {
                report.collisions.push(Collision {
                    target: *target,
                    time_s: self.time + dt,
                    pos: start.pos,
                    ego_moving: action != Action::Stop,
                });
            }
        }
        self.contacts = touching;
        if blocked {
            self.ego = Pose {
                pos: start.pos,
                heading: wanted.heading,
            };
            self.ego_vel = Vec2::ZERO;
        } else {
            self.ego = wanted;
            self.ego_vel = wanted_vel;
        }
        report.moved_m = self.ego.pos.distance(start.pos);
        self.ego_odometer += report.moved_m;
        self.time += dt;
        let ground = town.ground_at(self.ego.pos);
        report.on_road = ground.is_road();
        let on_crossing = town.crossing_at(self.ego.pos);
        self.crossing = match (on_crossing, self.crossing) {
            (None, _) => None,
            (Some(c), Some((prev, against))) if c == prev => Some((c, against)),
            (Some(c), _) => {
                let against = self
                    .crossing_signal(c)
                    .is_some_and(|s| s != PedSignal::Walk);
                Some((c, against))
            }
        };
        report.red_crossing = self.crossing.is_some_and(|(_, against)| against);
        if measure {
            let ego = EgoMotion {
                pos: self.ego.pos,
                vel: self.ego_vel,
                radius: self.ego_params.radius,
            };
            report.safety =
                self.monitor
                    .measure(self.time, dt, ego, &self.traffic.vehicles, &self.crowd);
        }
        report
    }

    /// Everything the ego would touch moving from `start` to `end` during this tick.
    fn contacts_at(&self, start: Pose, end: Pose, vel: Vec2) -> Vec<ContactTarget> {
        let dt = self.config.timing.tick_s;
        let r = self.ego_params.radius;
        let mut out = Vec::new();
        for v in &self.traffic.vehicles {
            if v.pos.distance(start.pos) > 20.0 {
                continue;
            }
            // Swept test over the tick: from the vehicle's pose at the start of the tick
            // (its current pose moved back along its velocity) with both velocities constant.
            let before = Obb {
                center: v.pos - v.velocity() * dt,
                ..v.footprint()
            };
            let swept =
                ttc_disc_obb(start.pos, vel, r, &before, v.velocity()).is_some_and(|t| t <= dt);
            if swept || v.footprint().distance(end.pos) < r {
                out.push(ContactTarget::Vehicle {
                    id: v.id,
                    kind: v.kind,
                    compliant: v.compliant,
                });
            }
        }
        self.crowd.for_each_near(end.pos, 2.0, |_, w| {
            if w.pos.distance(end.pos) < w.radius + r {
                out.push(ContactTarget::Walker { id: w.id });
            }
        });
        for (i, p) in self.traffic.parked.iter().enumerate() {
            if p.footprint.distance(end.pos) < r {
                out.push(ContactTarget::Parked { index: i as u32 });
            }
        }
        if let Some((index, o)) = self.town.obstacle_hit(end.pos, r) {
            out.push(ContactTarget::Static {
                index: index as u32,
                kind: o.kind,
            });
        }
        out.sort();
        out.dedup();
        out
    }
}
