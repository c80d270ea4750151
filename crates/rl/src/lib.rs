//! wayguard-rl: the decision-maker. It owns the safe-RL agents (PPO, PPO-Lagrangian and CPO,
//! design.md section 5), their actor-critic networks, generalised advantage estimation, the
//! Lagrange multiplier, the vectorised environment interface through which the action shield
//! filters the policy's logits during training, the training driver with its run directory
//! and checkpoints ([`train`]), and the CartPole port that checks the PPO implementation
//! against CleanRL's and Stable-Baselines3's results.
//!
//! It depends on `wayguard-core` (actions, poses, config, run directories), `wayguard-nn`
//! (resumable checkpoints), `wayguard-sim` (the environment, its rewards and CMDP costs) and
//! `wayguard-shield` (the shield in the training loop, and the danger field that the raster
//! observation is drawn from), and on no perception or forecast crate: the learned observation
//! source lives in `wayguard-guide`. `guide`, `eval` and the CLI depend on it. Deep learning is
//! burn 0.22 on the pure-Rust `flex` backend; the networks are small, so the rollout batches
//! every environment's forward pass into one call.

pub mod cartpole;
pub mod config;
pub mod cpo;
pub mod env;
pub mod gae;
pub mod lagrange;
pub mod net;
pub mod oracle_env;
pub mod policy;
pub mod ppo;
pub mod raster;
pub mod sim_env;
pub mod train;

pub use env::{EpisodeEnd, LogitFilter, Transition, VecEnvironment};
pub use policy::{LearnedPolicy, PolicyMeta};
pub use ppo::{Agent, PpoConfig, UpdateStats};

#[derive(Debug, thiserror::Error)]
pub enum RlError {
    #[error("bad PPO config: {0}")]
    Config(String),
    #[error("environment: {0}")]
    Env(String),
}
