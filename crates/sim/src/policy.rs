//! Baseline ego policies: random, straight, and the heuristic "classical modular planner".
//!
//! The heuristic is a reactive planner with a map, the kind of stack the reference compared
//! against: follow the route waypoint; at a crossing, wait for WALK and for a gap in traffic;
//! before each decision, roll out a few short plans, predict every road user at constant
//! velocity, and drop plans that come too close to one, leave the walkway or hit a static
//! obstacle; take the best remaining plan's first action; stop when none is safe.

use crate::episode::{ActorClass, Observation};
use crate::geom::Obb;
use crate::signals::PedSignal;
use crate::town::Town;
use crate::world::turn_meets_kerb;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wayguard_core::ego::{Action, EgoParams, Pose, motion_primitive};

/// Anything that chooses the ego's next action. `town` is the map (only map-based planners
/// read it).
pub trait EgoPolicy: Send {
    fn name(&self) -> &'static str;
    /// Called at the start of each episode with a seed for the policy's own randomness.
    fn reset(&mut self, _seed: u64) {}
    fn act(&mut self, obs: &Observation, town: &Town) -> Action;
    /// The logits of FORWARD, LEFT, RIGHT, STOP, for a policy that has them (a learned one, or
    /// the classical planner's ranking): what the action shield reads; `None` for a baseline
    /// with no preference beyond its choice, which the shield judges by that action alone.
    fn logits(&mut self, _obs: &Observation, _town: &Town) -> Option<[f64; 4]> {
        None
    }
    /// The action executed for the last decision, which a shield may have changed; a policy
    /// that reads its previous action keeps this one.
    fn executed(&mut self, _action: Action) {}
    /// Whether the policy also reads a top-down raster of the scene (the multi-input policy of
    /// `wayguard-rl`, whose raster comes from the action shield's danger field): a rollout
    /// then hands it over with [`Self::set_raster`] before each decision.
    fn reads_raster(&self) -> bool {
        false
    }
    /// The raster for the next decision (see [`Self::reads_raster`]).
    fn set_raster(&mut self, _raster: Vec<f32>) {}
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
    /// Prediction horizons for vehicles and for walkers (slower, and they give way), seconds.
    pub vehicle_horizon_s: f64,
    pub walker_horizon_s: f64,
    /// Clearance kept from vehicles, from walkers and from static obstacles, metres.
    pub vehicle_margin_m: f64,
    pub walker_margin_m: f64,
    pub wall_margin_m: f64,
}

/// Longest sampling step of the planner's rollouts, seconds.
const PLAN_STEP_S: f64 = 0.25;

impl HeuristicPolicy {
    pub fn new(params: EgoParams) -> Self {
        Self {
            params,
            vehicle_horizon_s: 2.5,
            walker_horizon_s: 1.5,
            vehicle_margin_m: 0.5,
            walker_margin_m: 0.1,
            wall_margin_m: 0.05,
        }
    }

    /// Rolls out `first` repeated `repeats` times, then FORWARD, over the longer horizon.
    /// Returns the sampled (time, pose) pairs, a whole number of samples per decision and at
    /// most `PLAN_STEP_S` apart, or `None` if the plan leaves walkable ground or touches a
    /// static obstacle at once. A turn whose arc is blocked turns in place, as the world does
    /// (at obstacles and at the kerb, `turn_meets_kerb`).
    fn rollout(
        &self,
        obs: &Observation,
        town: &Town,
        first: Action,
        repeats: usize,
    ) -> Option<Vec<(f64, Pose)>> {
        let p = &self.params;
        let stranded = obs.ground.is_road();
        let horizon = self.vehicle_horizon_s.max(self.walker_horizon_s);
        let per_decision = ((p.decision_s / PLAN_STEP_S).ceil() as usize).max(1);
        let step = p.decision_s / per_decision as f64;
        let steps = (horizon / step).ceil() as usize;
        let mut poses = Vec::with_capacity(steps);
        let mut pose = obs.ego;
        for k in 0..steps {
            let action = if k < repeats * per_decision {
                first
            } else {
                Action::Forward
            };
            let next = motion_primitive(pose, action, step, p);
            let turn = matches!(action, Action::Left | Action::Right);
            let blocked = town
                .obstacle_hit(next.pos, p.radius + self.wall_margin_m)
                .is_some()
                || !town.walkable(next.pos, stranded)
                || (turn && turn_meets_kerb(town, pose, next, p.radius));
            pose = match (blocked, action) {
                (false, _) => next,
                (true, Action::Left | Action::Right) => Pose {
                    pos: pose.pos,
                    heading: next.heading,
                },
                (true, _) if k > 0 => break,
                (true, _) => return None,
            };
            poses.push(((k + 1) as f64 * step, pose));
        }
        Some(poses)
    }

    /// Whether any road user, moving at constant velocity, comes within its margin of the
    /// planned poses.
    fn conflicts(&self, obs: &Observation, poses: &[(f64, Pose)]) -> bool {
        let p = &self.params;
        poses.iter().any(|&(t, pose)| {
            obs.actors.iter().any(|a| {
                let at = a.pos + a.vel * t;
                match a.class {
                    ActorClass::Person => {
                        t <= self.walker_horizon_s
                            && at.distance(pose.pos)
                                < a.half_extent.x + p.radius + self.walker_margin_m
                    }
                    ActorClass::Vehicle(_) => {
                        let b = Obb {
                            center: at,
                            half: a.half_extent,
                            heading: a.heading,
                        };
                        t <= self.vehicle_horizon_s
                            && b.distance(pose.pos) < p.radius + self.vehicle_margin_m
                    }
                }
            })
        })
    }

    /// Whether to wait at the kerb: the next crossing is right ahead (or the ego is on the
    /// sidewalk part of the route's crossing leg, which starts at the sidewalk's centre
    /// line), and either its signal is not WALK or a vehicle is about to drive over it. At a
    /// signal the planner trusts WALK but still lets a vehicle arriving within
    /// `SIGNAL_GAP_S` pass (a red-light runner); at an unsignalised crossing it waits for a
    /// gap long enough to get across. Once on the crossing surface the ego keeps going.
    fn wait_at_kerb(&self, obs: &Observation, town: &Town) -> bool {
        const SIGNAL_GAP_S: f64 = 2.0;
        let Some(c) = obs.next_crossing else {
            return false;
        };
        if c.distance_m > 1.0 || obs.ground == crate::town::Ground::Crossing {
            return false;
        }
        if c.signal.is_some_and(|s| s != PedSignal::Walk) {
            return true;
        }
        let horizon = match c.signal {
            Some(_) => SIGNAL_GAP_S,
            None => (c.length_m + c.distance_m.max(0.0)) / self.params.walk_speed + 1.5,
        };
        let zone = town.crossings[c.crossing].area.inset(-1.5);
        obs.actors.iter().any(|a| {
            let ActorClass::Vehicle(_) = a.class else {
                return false;
            };
            let steps = (horizon / PLAN_STEP_S).ceil() as usize;
            (0..=steps).any(|k| zone.contains(a.pos + a.vel * (k as f64 * PLAN_STEP_S)))
        })
    }
}

/// A dynamic-window planner in the spirit of Fox, Burgard and Thrun (1997), over the ego's own
/// four actions: roll out each turn held for one to three decisions (then walking on) and
/// walking straight, drop rollouts that leave the walkway, touch an obstacle or come too
/// close to a road user predicted at constant velocity, and take the first action of the
/// rollout that ends nearest the route's waypoint. Kerb rules (WALK, gaps) come first; STOP
/// when nothing is safe.
impl EgoPolicy for HeuristicPolicy {
    fn name(&self) -> &'static str {
        "heuristic"
    }

    fn act(&mut self, obs: &Observation, town: &Town) -> Action {
        self.plan(obs, town).0
    }

    fn logits(&mut self, obs: &Observation, town: &Town) -> Option<[f64; 4]> {
        Some(self.plan(obs, town).1)
    }
}

impl HeuristicPolicy {
    /// The chosen action and the planner's ranking of all four as logits, for a shield that
    /// masks its choice: the choice 0; every other move whose plan gets nearer the waypoint
    /// from -4 to -4.5, the better its plan the higher; STOP -5 (0 when chosen); moves with no
    /// such plan -8. Masked, the choice gives way to the planner's next best move rather than
    /// to STOP, as a person steps round a pole; 4 below the choice, the others cannot
    /// overturn it through the aggregate-risk shifts (at most 3).
    fn plan(&self, obs: &Observation, town: &Town) -> (Action, [f64; 4]) {
        const NONE: f64 = -8.0;
        let chose = |a: Action| {
            let mut l = [NONE; 4];
            l[a.index()] = 0.0;
            (a, l)
        };
        if self.wait_at_kerb(obs, town) {
            return chose(Action::Stop);
        }
        let target = obs.ego.pos + obs.waypoint_in_ego.rotated(obs.ego.heading);
        let plans = [
            (Action::Forward, 0),
            (Action::Left, 1),
            (Action::Right, 1),
            (Action::Left, 2),
            (Action::Right, 2),
            (Action::Left, 3),
            (Action::Right, 3),
        ];
        let mut best: Option<(f64, Action)> = None;
        let mut by_first = [f64::INFINITY; 4];
        for (first, repeats) in plans {
            let Some(poses) = self.rollout(obs, town, first, repeats) else {
                continue;
            };
            if poses.is_empty() || self.conflicts(obs, &poses) {
                continue;
            }
            // Distance left to the waypoint, plus a small price per extra turning decision so
            // that ties go to the simpler plan.
            let end = poses[poses.len() - 1].1.pos;
            let score = end.distance(target) + 0.05 * repeats as f64;
            by_first[first.index()] = by_first[first.index()].min(score);
            if best.is_none_or(|(b, _)| score < b) {
                best = Some((score, first));
            }
        }
        let good = obs.waypoint_in_ego.norm() + 0.5;
        match best {
            Some((score, action)) if score < good => {
                let mut l = by_first.map(|s| {
                    if s < good {
                        -4.0 - (0.1 * (s - score)).min(0.5)
                    } else {
                        NONE
                    }
                });
                l[Action::Stop.index()] = -5.0;
                l[action.index()] = 0.0;
                (action, l)
            }
            _ => chose(Action::Stop),
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Env, Scenario};

    #[test]
    fn the_planner_ranks_its_other_moves_above_stop_and_chooses_the_top_one() {
        let mut env = Env::new(Scenario::load("crowded-sidewalk", None).unwrap()).unwrap();
        let mut obs = env.reset(3).unwrap();
        let mut planner = HeuristicPolicy::new(env.world().unwrap().ego_params);
        let mut runner_up_moves = 0;
        for _ in 0..150 {
            let logits = planner.logits(&obs, env.town()).unwrap();
            let action = planner.act(&obs, env.town());
            assert_eq!(logits[action.index()], 0.0, "{logits:?}");
            for a in Action::ALL.into_iter().filter(|&a| a != action) {
                let l = logits[a.index()];
                match a {
                    Action::Stop => assert_eq!(l, -5.0, "{logits:?}"),
                    _ if action == Action::Stop => assert_eq!(l, -8.0, "{logits:?}"),
                    _ => assert!(l == -8.0 || (-4.5..=-4.0).contains(&l), "{logits:?}"),
                }
                runner_up_moves += usize::from(a != Action::Stop && l > -5.0);
            }
            let step = env.step(action);
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        assert!(runner_up_moves > 50, "{runner_up_moves}");
    }
}
