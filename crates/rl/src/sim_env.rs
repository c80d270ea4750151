//! The simulator as a learning environment, with the reference's initial observation: a
//! 50-dimensional vector state (thesis section 4.4.2's baseline input), 10 numbers about the
//! person and their route and 4 for each of the 10 nearest road users:
//!
//! | index | feature | scale |
//! |---|---|---|
//! | 0, 1 | steering waypoint in the person's frame (x forward, y left) | / 10 m, clamped to +-1 |
//! | 2, 3 | sin, cos of the goal's bearing | |
//! | 4 | route remaining | / 100 m, clamped to 1 |
//! | 5 | walking speed | / the person's walking speed |
//! | 6 | standing on the carriageway outside a crossing | 0 / 1 |
//! | 7 | distance to the next crossing's kerb | / 20 m, clamped to +-1; 1 without one |
//! | 8 | its pedestrian signal: WALK 1, clearance or DON'T WALK -1, none 0 | |
//! | 9 | previous action: FORWARD 1, LEFT 2/3, RIGHT 1/3, STOP 0 | |
//! | 10 + 4k .. | k-th nearest road user: position and velocity relative to the person, in their frame | / 20 m, / 10 m/s |
//!
//! The `vector-map` observation appends [`MAP_RAYS`] numbers from the navigation map
//! ([`map_clearance`]):
//!
//! | index | feature | scale |
//! |---|---|---|
//! | 50 + k | free distance along the bearing k * 45 degrees (counter-clockwise from ahead) before the person's disc meets a mapped building, wall or fence, or their centre leaves walkable ground | / [`MAP_RANGE_M`] |
//!
//! Absent road users are zeros (the simulator's collision ends the episode before anyone is at
//! the person's own position, so zeros are unambiguous). Privileged: positions and velocities
//! are the simulator's ground truth; the learned-observation source comes with the image
//! policy.
//!
//! Training episodes come from `VecEnv` with base seed [`training_base_seed`]`(seed)`, a
//! stream no `sim run --seed K` evaluation draws from (those use `derive_seed(K, 0, e)`).

use crate::RlError;
use crate::env::{EpisodeEnd, Transition, VecEnvironment};
use wayguard_core::math::Vec2;
use wayguard_core::{Action, EgoParams};
use wayguard_sim::episode::Outcome;
use wayguard_sim::signals::PedSignal;
use wayguard_sim::vec_env::FinishedEpisode;
use wayguard_sim::{Observation, Scenario, Town, VecEnv, derive_seed};

pub const VECTOR_OBS_DIM: usize = 50;
pub const NEAREST_ACTORS: usize = 10;
/// Bearings of the map's clearance rays, every 45 degrees from straight ahead.
pub const MAP_RAYS: usize = 8;
/// The vector state with the map's clearance rays (`vector-map`).
pub const VECTOR_MAP_OBS_DIM: usize = VECTOR_OBS_DIM + MAP_RAYS;
/// How far the rays look: about two seconds' walk (1.4 m/s, eight or nine decisions), enough
/// to turn before a wall or kerb, short enough that the rays describe the person's
/// surroundings rather than the street.
pub const MAP_RANGE_M: f64 = 3.0;
/// Spacing of the samples along a ray: a third of the body's radius, so that a wall or a kerb
/// corner is not stepped over.
const MAP_RAY_STEP_M: f64 = 0.1;

/// The simulator's four actions, in the policy's logit order.
pub const ACTIONS: [Action; 4] = [Action::Forward, Action::Left, Action::Right, Action::Stop];

/// The stream the training environments' episode seeds come from.
pub fn training_base_seed(seed: u64) -> u64 {
    derive_seed(seed, 1000, 0)
}

fn previous_action_code(a: Action) -> f32 {
    match a {
        Action::Forward => 1.0,
        Action::Left => 2.0 / 3.0,
        Action::Right => 1.0 / 3.0,
        Action::Stop => 0.0,
    }
}

/// The 50-number vector state of an observation (see the module doc).
pub fn vector_obs(obs: &Observation, previous: Action, params: &EgoParams) -> Vec<f32> {
    let mut v = Vec::with_capacity(VECTOR_OBS_DIM);
    let clamp = |x: f64| x.clamp(-1.0, 1.0) as f32;
    v.push(clamp(obs.waypoint_in_ego.x / 10.0));
    v.push(clamp(obs.waypoint_in_ego.y / 10.0));
    let bearing = obs.goal_in_ego.y.atan2(obs.goal_in_ego.x);
    v.push(bearing.sin() as f32);
    v.push(bearing.cos() as f32);
    v.push((obs.route_remaining_m / 100.0).min(1.0) as f32);
    v.push((obs.ego_speed / params.walk_speed.max(1e-6)) as f32);
    v.push(f32::from(obs.ground.is_road()));
    match &obs.next_crossing {
        Some(c) => {
            v.push(clamp(c.distance_m / 20.0));
            v.push(match c.signal {
                Some(PedSignal::Walk) => 1.0,
                Some(PedSignal::Clearance | PedSignal::DontWalk) => -1.0,
                None => 0.0,
            });
        }
        None => {
            v.push(1.0);
            v.push(0.0);
        }
    }
    v.push(previous_action_code(previous));
    let (c, s) = (obs.ego.heading.cos(), obs.ego.heading.sin());
    let to_ego = |d: Vec2| Vec2::new(c * d.x + s * d.y, -s * d.x + c * d.y);
    let ego_vel = Vec2::new(c * obs.ego_speed, s * obs.ego_speed);
    for k in 0..NEAREST_ACTORS {
        match obs.actors.get(k) {
            Some(a) => {
                let p = to_ego(a.pos - obs.ego.pos);
                let u = to_ego(a.vel - ego_vel);
                v.extend([
                    clamp(p.x / 20.0),
                    clamp(p.y / 20.0),
                    clamp(u.x / 10.0),
                    clamp(u.y / 10.0),
                ]);
            }
            None => v.extend([0.0; 4]),
        }
    }
    debug_assert_eq!(v.len(), VECTOR_OBS_DIM);
    v
}

/// The free distance along each of [`MAP_RAYS`] bearings (k * 45 degrees counter-clockwise
/// from the person's heading) before their disc would meet a building, wall or fence of the
/// navigation map ([`wayguard_sim::town::ObstacleKind::on_navigation_map`]) or their centre
/// would leave walkable ground (walkway or terrain; the carriageway too while they stand on
/// it), sampled every 0.1 m out to [`MAP_RANGE_M`], over the range: 1 is free all the way.
///
/// This is what a phone's map gives with the route (the person's pose on it is the
/// simulator's, as for the route features: real GPS errs by metres, which the deployed
/// system would have to absorb by matching the camera's view to the map). Street furniture
/// and parked vehicles are not on it: the camera and the shield must find them.
pub fn map_clearance(obs: &Observation, town: &Town, params: &EgoParams) -> [f32; MAP_RAYS] {
    let stranded = obs.ground.is_road();
    let blocked = |q: Vec2| {
        !town.walkable(q, stranded)
            || town
                .obstacle_hit_where(q, params.radius, |o| o.kind.on_navigation_map())
                .is_some()
    };
    let samples = (MAP_RANGE_M / MAP_RAY_STEP_M).round() as usize;
    std::array::from_fn(|k| {
        let bearing = obs.ego.heading + k as f64 * std::f64::consts::FRAC_PI_4;
        let dir = Vec2::new(bearing.cos(), bearing.sin());
        let free = (1..=samples)
            .find(|&i| blocked(obs.ego.pos + dir * (i as f64 * MAP_RAY_STEP_M)))
            .map_or(samples, |i| i - 1);
        (free as f64 / samples as f64) as f32
    })
}

/// The policy's input for one observation: the vector state, and the map's clearance rays
/// when `map` is set.
pub fn policy_obs(
    obs: &Observation,
    previous: Action,
    params: &EgoParams,
    map: Option<&Town>,
) -> Vec<f32> {
    let mut v = vector_obs(obs, previous, params);
    if let Some(town) = map {
        v.extend(map_clearance(obs, town, params));
    }
    v
}

/// `n` simulator environments (threads) of one scenario, with the vector state (and the
/// map's clearance rays when `map` is set).
pub struct SimVecEnv {
    inner: VecEnv,
    params: EgoParams,
    current: Vec<Observation>,
    previous: Vec<Action>,
    map: bool,
}

impl SimVecEnv {
    pub fn new(scenario: &Scenario, n: usize, seed: u64, map: bool) -> Result<Self, RlError> {
        let sim = |e: wayguard_sim::SimError| RlError::Env(e.to_string());
        let mut inner = VecEnv::new(scenario, n, training_base_seed(seed)).map_err(sim)?;
        let current = inner.reset().map_err(sim)?;
        let c = &scenario.variants[0];
        Ok(Self {
            params: EgoParams::new(&c.ego, c.timing.decision_s),
            inner,
            current,
            previous: vec![Action::Stop; n],
            map,
        })
    }

    /// Starts every environment's episode stream again from `seed`, as
    /// [`SimVecEnv::new`] with it would, keeping the towns already built.
    pub fn restart(&mut self, seed: u64) -> Result<(), RlError> {
        self.current = self
            .inner
            .reseed(training_base_seed(seed))
            .map_err(|e| RlError::Env(e.to_string()))?;
        self.previous.fill(Action::Stop);
        Ok(())
    }

    fn input(&self, obs: &Observation, previous: Action, town: &Town) -> Vec<f32> {
        policy_obs(obs, previous, &self.params, self.map.then_some(town))
    }
}

impl SimVecEnv {
    /// The simulator environments, for stages that read the world (the shield's oracle).
    pub fn envs(&self) -> &[wayguard_sim::Env] {
        self.inner.envs()
    }
}

impl VecEnvironment for SimVecEnv {
    fn num_envs(&self) -> usize {
        self.current.len()
    }
    fn obs_dim(&self) -> usize {
        if self.map {
            VECTOR_MAP_OBS_DIM
        } else {
            VECTOR_OBS_DIM
        }
    }
    fn num_actions(&self) -> usize {
        ACTIONS.len()
    }
    fn observe(&mut self) -> Result<Vec<Vec<f32>>, RlError> {
        Ok(self
            .current
            .iter()
            .zip(&self.previous)
            .zip(self.inner.envs())
            .map(|((o, p), env)| self.input(o, *p, env.town()))
            .collect())
    }
    fn step(&mut self, actions: &[usize]) -> Result<Vec<Transition>, RlError> {
        let acts: Vec<Action> = actions.iter().map(|&a| ACTIONS[a]).collect();
        let steps = self
            .inner
            .step(&acts)
            .map_err(|e| RlError::Env(e.to_string()))?;
        let mut out = Vec::with_capacity(steps.len());
        for (e, s) in steps.into_iter().enumerate() {
            let r = s.result;
            let (final_obs, episode) = match s.finished {
                Some(FinishedEpisode { last, stats, town }) => {
                    let fin = self.input(&last, acts[e], &town);
                    self.previous[e] = Action::Stop;
                    (
                        Some(fin),
                        Some(EpisodeEnd {
                            reward: stats.reward,
                            cost: stats.cost,
                            length: stats.steps,
                            success: stats.outcome == Some(Outcome::Success),
                        }),
                    )
                }
                None => {
                    self.previous[e] = acts[e];
                    (None, None)
                }
            };
            self.current[e] = r.obs;
            out.push(Transition {
                obs: self.input(
                    &self.current[e],
                    self.previous[e],
                    self.inner.envs()[e].town(),
                ),
                reward: r.reward,
                cost: r.cost,
                terminated: r.terminated,
                truncated: r.truncated,
                final_obs,
                episode,
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vector_state_has_fifty_bounded_numbers_and_episodes_restart() {
        let scenario = Scenario::load("signalized-crossing", None).unwrap();
        let mut env = SimVecEnv::new(&scenario, 2, 0, false).unwrap();
        let obs = env.observe().unwrap();
        assert_eq!(obs.len(), 2);
        let mut ended = 0;
        for _ in 0..600 {
            for o in env.observe().unwrap() {
                assert_eq!(o.len(), VECTOR_OBS_DIM);
                assert!(o.iter().all(|v| v.is_finite() && v.abs() <= 2.0), "{o:?}");
            }
            for t in env.step(&[0, 3]).unwrap() {
                if t.terminated || t.truncated {
                    ended += 1;
                    assert!(t.final_obs.is_some() && t.episode.is_some());
                }
            }
        }
        // Walking straight ahead ends the first environment's episodes (goal, collision or
        // the time limit); standing still ends the second's only at the time limit.
        assert!(ended >= 1, "no episode ended in 600 decisions");
    }

    use wayguard_core::Pose;

    fn town_and_observation() -> (std::sync::Arc<Town>, Observation, EgoParams) {
        let scenario = Scenario::load("crowded-sidewalk", None).unwrap();
        let mut env = wayguard_sim::Env::new(scenario).unwrap();
        let obs = env.reset(0).unwrap();
        let params = env.world().unwrap().ego_params;
        (std::sync::Arc::clone(env.town()), obs, params)
    }

    /// The first distance along `dir` from `from`, in centimetres, at which `hit` holds.
    fn first_hit(from: Vec2, dir: Vec2, hit: impl Fn(Vec2) -> bool) -> Option<f64> {
        (1..=400)
            .map(|i| i as f64 * 0.01)
            .find(|&s| hit(from + dir * s))
    }

    fn stand(obs: &Observation, town: &Town, pos: Vec2, heading: f64) -> Observation {
        let mut o = obs.clone();
        o.ego = Pose { pos, heading };
        o.ground = town.ground_at(pos);
        o
    }

    #[test]
    fn map_rays_end_at_buildings_in_every_bearing_and_pass_street_furniture() {
        let (town, obs, params) = town_and_observation();
        let dir = |a: f64| Vec2::new(a.cos(), a.sin());
        let mapped = |q: Vec2| {
            town.obstacle_hit_where(q, params.radius, |o| o.kind.on_navigation_map())
                .is_some()
        };
        let on_walkway = |from: Vec2, d: Vec2, to: f64| {
            (0..=(to * 100.0) as usize)
                .all(|i| town.ground_at(from + d * (i as f64 * 0.01)).is_walkway())
        };
        // A spot on the sidewalk facing east with a building's wall 1-2 m ahead.
        let mut checked = 0;
        'spots: for gx in 0..200 {
            for gy in 0..200 {
                let p = Vec2::new(
                    town.bounds.min.x + gx as f64 * (town.bounds.max.x - town.bounds.min.x) / 200.0,
                    town.bounds.min.y + gy as f64 * (town.bounds.max.y - town.bounds.min.y) / 200.0,
                );
                let Some(wall) = first_hit(p, dir(0.0), mapped) else {
                    continue;
                };
                if !(1.0..2.0).contains(&wall) || !on_walkway(p, dir(0.0), wall) || mapped(p) {
                    continue;
                }
                let east = map_clearance(&stand(&obs, &town, p, 0.0), &town, &params);
                let ray = east[0] as f64 * MAP_RANGE_M;
                assert!(ray <= wall && ray > wall - 0.1 - 1e-9, "{ray} vs {wall}");
                // Facing north the wall is at -90 degrees (ray 6); facing west, behind (4).
                for (heading, k) in [(std::f64::consts::FRAC_PI_2, 6), (std::f64::consts::PI, 4)] {
                    let turned = map_clearance(&stand(&obs, &town, p, heading), &town, &params);
                    assert!((turned[k] - east[0]).abs() < 1e-6, "{turned:?} vs {east:?}");
                }
                checked += 1;
                if checked == 5 {
                    break 'spots;
                }
            }
        }
        assert_eq!(checked, 5, "no sidewalk spots facing a wall");
        // Street furniture is the camera's: a ray passes a pole it points straight at.
        let mut passed = 0;
        for o in town
            .obstacles
            .iter()
            .filter(|o| !o.kind.on_navigation_map())
        {
            let wayguard_sim::town::Shape::Disc { center, radius } = o.shape else {
                continue;
            };
            for k in 0..8 {
                let d = dir(k as f64 * std::f64::consts::FRAC_PI_4);
                let p = center - d * (radius + 1.0);
                if !on_walkway(p, d, MAP_RANGE_M)
                    || first_hit(p, d, mapped).is_some_and(|s| s <= MAP_RANGE_M)
                {
                    continue;
                }
                let a = d.y.atan2(d.x);
                let rays = map_clearance(&stand(&obs, &town, p, a), &town, &params);
                assert_eq!(rays[0], 1.0, "{:?} at {center:?}: {rays:?}", o.kind);
                passed += 1;
            }
        }
        assert!(passed > 0, "no pole with open walkway round it");
    }

    #[test]
    fn map_rays_end_at_the_kerb_unless_the_person_is_already_on_the_carriageway() {
        let (town, obs, params) = town_and_observation();
        let mut checked = 0;
        for gx in 0..300 {
            let p = Vec2::new(
                town.bounds.min.x + gx as f64 * (town.bounds.max.x - town.bounds.min.x) / 300.0,
                (town.bounds.min.y + town.bounds.max.y) / 2.0,
            );
            for heading in [0.0, std::f64::consts::PI] {
                let d = Vec2::new(heading.cos(), heading.sin());
                let kerb = first_hit(p, d, |q| !town.ground_at(q).is_walkway());
                let Some(kerb) = kerb.filter(|k| (0.5..2.0).contains(k)) else {
                    continue;
                };
                let beyond = town.ground_at(p + d * (kerb + 0.01));
                let clear = |q: Vec2| town.obstacle_hit(q, params.radius).is_some();
                if !town.ground_at(p).is_walkway()
                    || !beyond.is_road()
                    || first_hit(p, d, clear).is_some_and(|s| s <= MAP_RANGE_M)
                {
                    continue;
                }
                let here = stand(&obs, &town, p, heading);
                let ray = map_clearance(&here, &town, &params)[0] as f64 * MAP_RANGE_M;
                assert!(
                    ray <= kerb && ray > kerb - 0.1 - 1e-9,
                    "{ray} vs kerb {kerb}"
                );
                let mut stranded = here.clone();
                stranded.ground = beyond;
                let on_road = map_clearance(&stranded, &town, &params)[0] as f64 * MAP_RANGE_M;
                assert!(on_road > kerb + 0.2, "{on_road} vs kerb {kerb}");
                checked += 1;
            }
        }
        assert!(checked >= 2, "{checked} kerbs checked");
    }
}
