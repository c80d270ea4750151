//! Baseline ego policies: random, straight, and the heuristic "classical modular planner".
//!
//! The heuristic is a reactive planner with a map, the kind of stack the reference compared
//! against: follow the route waypoint; at a crossing, wait for WALK and for a gap in traffic;
//! before each decision, predict every road user at constant velocity over a short horizon
//! and drop candidate actions whose predicted path comes too close to one, or leaves the
//! walkway outside a crossing, or hits a static obstacle; stop when no candidate is safe.

use crate::ego::{Action, EgoParams, Pose, motion_primitive};
use crate::episode::{ActorClass, Observation};
use crate::geom::Obb;
use crate::math::Vec2;
use crate::signals::PedSignal;
use crate::town::Town;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Anything that chooses the ego's next action. `town` is the map (only map-based planners
/// read it).
pub trait EgoPolicy: Send {
    fn name(&self) -> &'static str;
    /// Called at the start of each episode with a seed for the policy's own randomness.
    fn reset(&mut self, _seed: u64) {}
    fn act(&mut self, obs: &Observation, town: &Town) -> Action;
}

/// Uniformly random actions.
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl EgoPolicy for RandomPolicy {
    fn name(&self) -> &'static str {
        "random"
    }
    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }
    fn act(&mut self, _obs: &Observation, _town: &Town) -> Action {
        Action::ALL[self.rng.random_range(0..4)]
    }
}

/// Always FORWARD.
pub struct StraightPolicy;

impl EgoPolicy for StraightPolicy {
    fn name(&self) -> &'static str {
        "straight"
    }
    fn act(&mut self, _obs: &Observation, _town: &Town) -> Action {
        Action::Forward
    }
}

/// Always STOP.
pub struct StopPolicy;

impl EgoPolicy for StopPolicy {
    fn name(&self) -> &'static str {
        "stop"
    }
    fn act(&mut self, _obs: &Observation, _town: &Town) -> Action {
        Action::Stop
    }
}

pub struct HeuristicPolicy {
    params: EgoParams,
    /// Prediction horizon for the path check, seconds.
    pub horizon_s: f64,
    /// Clearance kept from vehicles and from walkers, metres.
    pub vehicle_margin_m: f64,
    pub walker_margin_m: f64,
}

impl HeuristicPolicy {
    pub fn new(params: EgoParams) -> Self {
        Self {
            params,
            horizon_s: 2.0,
            vehicle_margin_m: 0.5,
            walker_margin_m: 0.1,
        }
    }

    /// Whether any road user, moving at constant velocity, comes within the margin of the ego
    /// following `action` for one decision and then walking straight on, over `horizon` s.
    fn conflicts(&self, obs: &Observation, action: Action, horizon: f64) -> bool {
        let p = &self.params;
        let step = 0.25;
        let n = (horizon / step).ceil() as usize;
        let after = motion_primitive(obs.ego, action, p.decision_s, p);
        let (v_after, _) = p.twist(Action::Forward);
        for k in 1..=n {
            let t = k as f64 * step;
            let ego_at = if t <= p.decision_s {
                motion_primitive(obs.ego, action, t, p).pos
            } else if action == Action::Stop {
                after.pos
            } else {
                after.pos + Vec2::from_angle(after.heading) * (v_after * (t - p.decision_s))
            };
            for a in &obs.actors {
                let at = a.pos + a.vel * t;
                let clearance = match a.class {
                    ActorClass::Person => {
                        at.distance(ego_at) - a.half_extent.x - p.radius - self.walker_margin_m
                    }
                    ActorClass::Vehicle(_) => {
                        let b = Obb {
                            center: at,
                            half: a.half_extent,
                            heading: a.heading,
                        };
                        b.distance(ego_at) - p.radius - self.vehicle_margin_m
                    }
                };
                if clearance < 0.0 {
                    return true;
                }
            }
        }
        false
    }

    /// Whether the pose after `action` is on the walkway (or on the route's crossing) and
    /// clear of static obstacles.
    fn admissible(&self, obs: &Observation, action: Action, town: &Town) -> bool {
        let end: Pose = motion_primitive(obs.ego, action, self.params.decision_s, &self.params);
        let probe = end.pos + Vec2::from_angle(end.heading) * self.params.radius;
        let ground_ok = [end.pos, probe].iter().all(|&q| {
            let g = town.ground_at(q);
            g.is_walkway() || g == crate::town::Ground::Terrain
        });
        ground_ok
            && town
                .obstacle_hit(end.pos, self.params.radius + 0.05)
                .is_none()
    }

    /// Whether to wait at the kerb: the next crossing is right ahead, and either its signal
    /// is not WALK or a vehicle would reach it before the ego is across.
    fn wait_at_kerb(&self, obs: &Observation) -> bool {
        let Some(c) = obs.next_crossing else {
            return false;
        };
        if c.distance_m > 1.0 || c.distance_m < -0.2 {
            return false;
        }
        if c.signal.is_some_and(|s| s != PedSignal::Walk) {
            return true;
        }
        let time_to_cross = c.length_m / self.params.walk_speed + 1.5;
        self.conflicts_along_route(obs, time_to_cross)
    }

    fn conflicts_along_route(&self, obs: &Observation, horizon: f64) -> bool {
        let straight = Pose {
            pos: obs.ego.pos,
            heading: obs.ego.heading + obs.waypoint_in_ego.angle(),
        };
        let probe = Observation {
            ego: straight,
            ..obs.clone()
        };
        self.conflicts(&probe, Action::Forward, horizon)
    }
}

impl EgoPolicy for HeuristicPolicy {
    fn name(&self) -> &'static str {
        "heuristic"
    }

    fn act(&mut self, obs: &Observation, town: &Town) -> Action {
        if self.wait_at_kerb(obs) {
            return Action::Stop;
        }
        let bearing = obs.waypoint_in_ego.angle();
        let half_turn = self.params.turn / 2.0;
        let order = if bearing > half_turn {
            [Action::Left, Action::Forward, Action::Right]
        } else if bearing < -half_turn {
            [Action::Right, Action::Forward, Action::Left]
        } else {
            [Action::Forward, Action::Left, Action::Right]
        };
        let on_crossing = obs.ground == crate::town::Ground::Crossing;
        for a in order {
            let ground_ok = on_crossing || self.admissible(obs, a, town);
            if ground_ok && !self.conflicts(obs, a, self.horizon_s) {
                return a;
            }
        }
        Action::Stop
    }
}

/// Builds a baseline policy by name.
pub fn baseline(name: &str, params: EgoParams, seed: u64) -> Option<Box<dyn EgoPolicy>> {
    match name {
        "random" => Some(Box::new(RandomPolicy::new(seed))),
        "straight" => Some(Box::new(StraightPolicy)),
        "stop" => Some(Box::new(StopPolicy)),
        "heuristic" => Some(Box::new(HeuristicPolicy::new(params))),
        _ => None,
    }
}

pub const BASELINES: &[&str] = &["random", "straight", "stop", "heuristic"];
