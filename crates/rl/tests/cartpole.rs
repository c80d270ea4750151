//! The check that PPO is implemented right: it solves CartPole-v1 (mean greedy return >= 475
//! over 10 evaluation episodes) within 100k steps on a fixed seed, with rl-baselines3-zoo's
//! tuned CartPole hyper-parameters (8 environments, 32 steps each, minibatch 256, 20 epochs,
//! gamma 0.98, GAE 0.8, lr 1e-3 annealed linearly, no entropy bonus).

use wayguard_rl::cartpole::{CartPole, CartPoleVec};
use wayguard_rl::ppo::{Agent, PpoConfig, greedy_actions};
use wayguard_rl::train::learn;

fn rl_zoo_cartpole() -> PpoConfig {
    PpoConfig {
        num_envs: 8,
        rollout_steps: 32,
        minibatch_size: 256,
        epochs: 20,
        lr: 1e-3,
        anneal_lr: true,
        gamma: 0.98,
        gae_lambda: 0.8,
        ..PpoConfig::sb3(100_000)
    }
}

fn greedy_return(agent: &Agent, seed: u64) -> f64 {
    let net = burn::module::Module::valid(&agent.net);
    let mut env = CartPole::new(seed);
    let mut obs = env.reset();
    let mut total = 0.0;
    loop {
        let a = greedy_actions(&net, &[obs.clone()], &agent.device)[0];
        let (r, terminated, truncated) = env.step(a);
        total += r;
        if terminated || truncated {
            return total;
        }
        obs = env.obs();
    }
}

#[test]
fn ppo_solves_cartpole_within_100k_steps() {
    let device = burn::tensor::Device::flex();
    let config = rl_zoo_cartpole();
    let mut agent = Agent::new(config, 4, 2, 0, &device).unwrap();
    let mut env = CartPoleVec::new(8, 0);
    let mut last_returns = Vec::new();
    learn(&mut agent, &mut env, 0, |_, rollout, stats| {
        assert!(stats.approx_kl.is_finite() && stats.value_loss.is_finite());
        last_returns.extend(rollout.episodes.iter().map(|e| e.reward));
        Ok(true)
    })
    .unwrap();
    assert_eq!(agent.updates, 100_000 / 256);
    let eval: Vec<f64> = (0..10).map(|k| greedy_return(&agent, 1000 + k)).collect();
    let mean = eval.iter().sum::<f64>() / eval.len() as f64;
    assert!(mean >= 475.0, "greedy returns {eval:?}");
}
