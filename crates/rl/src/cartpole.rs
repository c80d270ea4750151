//! CartPole-v1, ported from Gymnasium's `classic_control/cartpole.py` (Barto, Sutton and
//! Anderson 1983): the standard check that a PPO implementation is right (CleanRL and
//! Stable-Baselines3 PPO reach a mean return of ~500 within 100k steps). Constants, Euler
//! integration, the 12 degree / 2.4 m termination, reward 1 per step (the terminal step
//! included) and the 500-step truncation are Gymnasium's.

use crate::env::{EpisodeEnd, Transition, VecEnvironment};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const HALF_POLE_LENGTH: f64 = 0.5;
const FORCE: f64 = 10.0;
const TAU: f64 = 0.02;
const THETA_LIMIT: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_LIMIT: f64 = 2.4;
pub const MAX_STEPS: u32 = 500;

/// One cart-pole: state (x, x_dot, theta, theta_dot).
#[derive(Clone, Debug)]
pub struct CartPole {
    state: [f64; 4],
    steps: u32,
    episode_return: f64,
    rng: ChaCha8Rng,
}

impl CartPole {
    pub fn new(seed: u64) -> Self {
        let mut c = Self {
            state: [0.0; 4],
            steps: 0,
            episode_return: 0.0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        c.reset();
        c
    }

    pub fn reset(&mut self) -> Vec<f32> {
        for s in &mut self.state {
            *s = self.rng.random_range(-0.05..0.05);
        }
        self.steps = 0;
        self.episode_return = 0.0;
        self.obs()
    }

    pub fn obs(&self) -> Vec<f32> {
        self.state.iter().map(|&v| v as f32).collect()
    }

    /// Action 0 pushes left, 1 right. Returns (reward, terminated, truncated).
    pub fn step(&mut self, action: usize) -> (f64, bool, bool) {
        let [x, x_dot, theta, theta_dot] = self.state;
        let force = if action == 1 { FORCE } else { -FORCE };
        let (cos, sin) = (theta.cos(), theta.sin());
        let total_mass = MASS_CART + MASS_POLE;
        let pole_mass_length = MASS_POLE * HALF_POLE_LENGTH;
        let temp = (force + pole_mass_length * theta_dot * theta_dot * sin) / total_mass;
        let theta_acc = (GRAVITY * sin - cos * temp)
            / (HALF_POLE_LENGTH * (4.0 / 3.0 - MASS_POLE * cos * cos / total_mass));
        let x_acc = temp - pole_mass_length * theta_acc * cos / total_mass;
        self.state = [
            x + TAU * x_dot,
            x_dot + TAU * x_acc,
            theta + TAU * theta_dot,
            theta_dot + TAU * theta_acc,
        ];
        self.steps += 1;
        self.episode_return += 1.0;
        let terminated = self.state[0].abs() > X_LIMIT || self.state[2].abs() > THETA_LIMIT;
        (1.0, terminated, !terminated && self.steps >= MAX_STEPS)
    }
}

/// `n` cart-poles with automatic reset, seeded `seed + i`.
pub struct CartPoleVec {
    envs: Vec<CartPole>,
}

impl CartPoleVec {
    pub fn new(n: usize, seed: u64) -> Self {
        Self {
            envs: (0..n as u64).map(|i| CartPole::new(seed + i)).collect(),
        }
    }
}

impl VecEnvironment for CartPoleVec {
    fn num_envs(&self) -> usize {
        self.envs.len()
    }
    fn obs_dim(&self) -> usize {
        4
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn observe(&mut self) -> Result<Vec<Vec<f32>>, crate::RlError> {
        Ok(self.envs.iter().map(CartPole::obs).collect())
    }
    fn step(&mut self, actions: &[usize]) -> Result<Vec<Transition>, crate::RlError> {
        Ok(self
            .envs
            .iter_mut()
            .zip(actions)
            .map(|(env, &a)| {
                let (reward, terminated, truncated) = env.step(a);
                let (final_obs, episode) = if terminated || truncated {
                    let end = EpisodeEnd {
                        reward: env.episode_return,
                        cost: 0.0,
                        length: env.steps,
                        success: env.steps >= MAX_STEPS,
                    };
                    let last = env.obs();
                    env.reset();
                    (Some(last), Some(end))
                } else {
                    (None, None)
                };
                Transition {
                    obs: env.obs(),
                    reward,
                    cost: 0.0,
                    terminated,
                    truncated,
                    final_obs,
                    episode,
                }
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pushing_one_way_topples_the_pole_and_episodes_reset() {
        let mut env = CartPoleVec::new(1, 3);
        let mut steps = 0;
        loop {
            steps += 1;
            let t = env.step(&[1]).unwrap().pop().unwrap();
            if t.terminated {
                let end = t.episode.unwrap();
                assert_eq!(end.length, steps);
                assert_eq!(end.reward, steps as f64);
                assert!(t.obs.iter().all(|v| v.abs() <= 0.05), "reset state");
                break;
            }
            assert!(
                steps < 100,
                "pushing right always must fail within 100 steps"
            );
        }
        assert!((8..40).contains(&steps), "{steps}");
    }
}
