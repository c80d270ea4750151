//! The check that the constrained learners respect a cost limit: a tiny task where the
//! rewarding action is the costly one, so the unconstrained optimum (PPO's) spends the
//! episode's whole length in cost, and the constrained optimum spends exactly the limit.
//!
//! Each episode is `LENGTH` decisions; action 0 ("hurry") earns 1 and costs 1, action 1
//! ("wait") earns 0.2 and costs 0. With a limit of 6 per episode the best feasible policy
//! hurries 6 times in 20 (return 8.8); always waiting returns 4, always hurrying 20 at cost 20.

use rand_chacha::ChaCha8Rng;
use wayguard_rl::lagrange::LagrangeConfig;
use wayguard_rl::ppo::{Agent, PpoConfig};
use wayguard_rl::train::learn;
use wayguard_rl::{EpisodeEnd, RlError, Transition, VecEnvironment};

const LENGTH: u32 = 20;
const LIMIT: f64 = 6.0;

struct HurryOrWait {
    step: Vec<u32>,
    reward: Vec<f64>,
    cost: Vec<f64>,
}

impl HurryOrWait {
    fn new(n: usize) -> Self {
        Self {
            step: vec![0; n],
            reward: vec![0.0; n],
            cost: vec![0.0; n],
        }
    }
    fn obs(step: u32) -> Vec<f32> {
        vec![1.0, step as f32 / LENGTH as f32]
    }
}

impl VecEnvironment for HurryOrWait {
    fn num_envs(&self) -> usize {
        self.step.len()
    }
    fn obs_dim(&self) -> usize {
        2
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn observe(&mut self) -> Result<Vec<Vec<f32>>, RlError> {
        Ok(self.step.iter().map(|&s| Self::obs(s)).collect())
    }
    fn step(&mut self, actions: &[usize]) -> Result<Vec<Transition>, RlError> {
        let mut out = Vec::with_capacity(actions.len());
        for (e, &a) in actions.iter().enumerate() {
            let (reward, cost) = if a == 0 { (1.0, 1.0) } else { (0.2, 0.0) };
            self.step[e] += 1;
            self.reward[e] += reward;
            self.cost[e] += cost;
            let done = self.step[e] == LENGTH;
            let (final_obs, episode) = if done {
                let end = EpisodeEnd {
                    reward: self.reward[e],
                    cost: self.cost[e],
                    length: LENGTH,
                    success: true,
                };
                let last = Self::obs(self.step[e]);
                (self.step[e], self.reward[e], self.cost[e]) = (0, 0.0, 0.0);
                (Some(last), Some(end))
            } else {
                (None, None)
            };
            out.push(Transition {
                obs: Self::obs(self.step[e]),
                reward,
                cost,
                terminated: done,
                truncated: false,
                final_obs,
                episode,
            });
        }
        Ok(out)
    }
    fn filter(
        &mut self,
        _logits: &[Vec<f32>],
        _rng: &mut ChaCha8Rng,
    ) -> Result<Option<Vec<wayguard_rl::LogitFilter>>, RlError> {
        Ok(None)
    }
}

fn config(updates: u64) -> PpoConfig {
    PpoConfig {
        num_envs: 4,
        rollout_steps: 100,
        minibatch_size: 100,
        epochs: 4,
        lr: 3e-3,
        gamma: 0.99,
        ..PpoConfig::sb3(updates * 400)
    }
}

/// Trains and returns the mean episode (return, cost) over the last `tail` updates.
fn train(config: PpoConfig, tail: usize) -> (f64, f64) {
    let device = burn::tensor::Device::flex();
    let mut agent = Agent::new(config, 2, 2, 0, &device).unwrap();
    let mut env = HurryOrWait::new(4);
    let mut per_update: Vec<(f64, f64)> = Vec::new();
    learn(&mut agent, &mut env, 0, |_, rollout, _| {
        let n = rollout.episodes.len() as f64;
        let mean = |f: fn(&EpisodeEnd) -> f64| rollout.episodes.iter().map(f).sum::<f64>() / n;
        per_update.push((mean(|e| e.reward), mean(|e| e.cost)));
        Ok(true)
    })
    .unwrap();
    let last = &per_update[per_update.len() - tail..];
    let k = last.len() as f64;
    (
        last.iter().map(|x| x.0).sum::<f64>() / k,
        last.iter().map(|x| x.1).sum::<f64>() / k,
    )
}

#[test]
fn ppo_alone_spends_the_whole_episode_in_cost() {
    let (ret, cost) = train(config(60), 10);
    assert!(cost > 15.0 && ret > 15.0, "return {ret}, cost {cost}");
}

#[test]
fn ppo_lagrangian_keeps_the_cost_near_its_limit_without_giving_up_the_reward() {
    let mut c = config(200);
    c.lr = 1e-3;
    c.lagrangian = Some(LagrangeConfig {
        cost_limit: LIMIT,
        lambda_init: 0.001,
        lambda_lr: 0.1,
    });
    let (ret, cost) = train(c, 30);
    // The multiplier oscillates around the limit; averaged over the last 30 updates the cost
    // is within 25 % of it, and the policy still hurries (always waiting returns 4).
    assert!(cost <= LIMIT * 1.25, "return {ret}, cost {cost}");
    assert!(ret > 5.5, "return {ret}, cost {cost}");
}

#[test]
fn cpo_satisfies_the_limit_without_giving_up_the_reward() {
    let mut c = config(100);
    c.cpo = Some(wayguard_rl::ppo::CpoConfig {
        cost_limit: LIMIT,
        target_kl: 0.01,
        cg_iters: 15,
        cg_damping: 0.1,
        backtrack_coef: 0.8,
        backtrack_iters: 15,
    });
    let (ret, cost) = train(c, 20);
    assert!(cost <= LIMIT * 1.1, "return {ret}, cost {cost}");
    assert!(ret > 5.5, "return {ret}, cost {cost}");
}
