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
//! Absent road users are zeros (the simulator's collision ends the episode before anyone is at
//! the person's own position, so zeros are unambiguous). Privileged: positions and velocities
//! are the simulator's ground truth; the learned-observation source comes with the image
//! policy.
//!
//! Training episodes come from `VecEnv` with base seed [`training_base_seed`]`(seed)`, a
//! stream no `sim run --seed K` evaluation draws from (those use `derive_seed(K, 0, e)`).

use crate::RlError;
use crate::env::{EpisodeEnd, Transition, VecEnvironment};
use wayguard_sim::episode::Outcome;
use wayguard_sim::math::Vec2;
use wayguard_sim::signals::PedSignal;
use wayguard_sim::{Action, EgoParams, Observation, Scenario, VecEnv, derive_seed};

pub const VECTOR_OBS_DIM: usize = 50;
pub const NEAREST_ACTORS: usize = 10;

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

/// `n` simulator environments (threads) of one scenario, with the vector state.
pub struct SimVecEnv {
    inner: VecEnv,
    params: EgoParams,
    current: Vec<Observation>,
    previous: Vec<Action>,
}

impl SimVecEnv {
    pub fn new(scenario: &Scenario, n: usize, seed: u64) -> Result<Self, RlError> {
        let sim = |e: wayguard_sim::SimError| RlError::Env(e.to_string());
        let mut inner = VecEnv::new(scenario, n, training_base_seed(seed)).map_err(sim)?;
        let current = inner.reset().map_err(sim)?;
        let c = &scenario.variants[0];
        Ok(Self {
            params: EgoParams::new(&c.ego, c.timing.decision_s),
            inner,
            current,
            previous: vec![Action::Stop; n],
        })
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
        VECTOR_OBS_DIM
    }
    fn num_actions(&self) -> usize {
        ACTIONS.len()
    }
    fn observe(&mut self) -> Result<Vec<Vec<f32>>, RlError> {
        Ok(self
            .current
            .iter()
            .zip(&self.previous)
            .map(|(o, p)| vector_obs(o, *p, &self.params))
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
                Some((last, stats)) => {
                    let fin = vector_obs(&last, acts[e], &self.params);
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
                obs: vector_obs(&self.current[e], self.previous[e], &self.params),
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
        let mut env = SimVecEnv::new(&scenario, 2, 0).unwrap();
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
}
