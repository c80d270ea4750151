//! PPO (Schulman et al. 2017) and PPO-Lagrangian (Ray et al. 2019), one readable file in the
//! manner of CleanRL's `ppo.py`: rollouts of `rollout_steps` over `num_envs` environments,
//! GAE(lambda), `epochs` passes of shuffled minibatches with the clipped surrogate, an
//! (optionally clipped) value loss, an entropy bonus, global gradient-norm clipping and Adam
//! with linearly annealed learning rate.
//!
//! Defaults are Stable-Baselines3's PPO (lr 3e-4, 2048 steps per environment, minibatch 64,
//! 10 epochs, gamma 0.99, GAE 0.95, clip 0.2, no value clipping, entropy 0, value weight 0.5,
//! max gradient norm 0.5, Adam eps 1e-5). Deviations, each on purpose:
//! * Advantages are standardised over the whole rollout (OmniSafe), not per minibatch (SB3,
//!   CleanRL), so that the Lagrangian combination below sees one scale per update.
//! * Learning-rate annealing is a switch (CleanRL anneals, SB3 does not by default).
//!
//! PPO-Lagrangian (with a `[lagrangian]` section): a cost critic learns the cost value like the
//! reward critic; cost advantages are centred (OmniSafe: not scaled, so that lambda keeps its
//! meaning), and the surrogate reads `(A_r - lambda A_c) / (1 + lambda)` (OmniSafe's form);
//! lambda follows [`crate::lagrange`] on the mean cost of the episodes that ended in the
//! rollout.
//!
//! The shield in the loop: before sampling, the environment may add an offset to each logit
//! (a large negative one masks an action, as MaskablePPO does); the executed action is the one
//! stored, and the update recomputes its probability under the same offset, so the ratio
//! compares like with like.

use crate::RlError;
use crate::env::{EpisodeEnd, LogitFilter, VecEnvironment};
use crate::lagrange::{Lagrange, LagrangeConfig};
use crate::net::{ActorCritic, NetConfig};
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PpoConfig {
    /// Environment steps in all, summed over the environments.
    pub total_steps: u64,
    #[serde(default = "d_envs")]
    pub num_envs: usize,
    /// Steps per environment per rollout (SB3's n_steps).
    #[serde(default = "d_rollout")]
    pub rollout_steps: usize,
    #[serde(default = "d_minibatch")]
    pub minibatch_size: usize,
    #[serde(default = "d_epochs")]
    pub epochs: usize,
    #[serde(default = "d_lr")]
    pub lr: f64,
    /// Anneal the learning rate linearly to 0 over the run.
    #[serde(default)]
    pub anneal_lr: bool,
    #[serde(default = "d_gamma")]
    pub gamma: f64,
    #[serde(default = "d_gae")]
    pub gae_lambda: f64,
    /// Discount of the cost critic and cost advantages (OmniSafe's `cost_gamma`); `gamma`
    /// when absent. The constraint bounds the undiscounted episode cost, and episodes here end
    /// at the goal or a time limit, so 1 makes the cost advantage count what an action adds
    /// to that sum; under 0.99, dawdling through a crowd looks cheaper than it is.
    #[serde(default)]
    pub cost_gamma: Option<f64>,
    /// Ratio clip of the surrogate.
    #[serde(default = "d_clip")]
    pub clip: f64,
    /// Clip of the value change per update (SB3's clip_range_vf; none by default).
    #[serde(default)]
    pub clip_value: Option<f64>,
    #[serde(default)]
    pub entropy_coef: f64,
    #[serde(default = "d_vf")]
    pub value_coef: f64,
    /// Global L2 norm of all gradients together, as `torch.nn.utils.clip_grad_norm_`.
    #[serde(default = "d_grad")]
    pub max_grad_norm: f64,
    #[serde(default = "d_eps")]
    pub adam_eps: f64,
    /// Stop an update's epochs early once the approximate KL exceeds this (SB3's target_kl).
    #[serde(default)]
    pub target_kl: Option<f64>,
    #[serde(default)]
    pub net: NetConfig,
    /// PPO-Lagrangian when present.
    #[serde(default)]
    pub lagrangian: Option<LagrangeConfig>,
    /// CPO's settings (`train policy --algo cpo`); when present the update is CPO's, with
    /// the rollout, critics and their settings above.
    #[serde(default)]
    pub cpo: Option<CpoConfig>,
}

fn d_envs() -> usize {
    1
}
fn d_rollout() -> usize {
    2048
}
fn d_minibatch() -> usize {
    64
}
fn d_epochs() -> usize {
    10
}
fn d_lr() -> f64 {
    3e-4
}
fn d_gamma() -> f64 {
    0.99
}
fn d_gae() -> f64 {
    0.95
}
fn d_clip() -> f64 {
    0.2
}
fn d_vf() -> f64 {
    0.5
}
fn d_grad() -> f64 {
    0.5
}
fn d_eps() -> f64 {
    1e-5
}

impl PpoConfig {
    /// SB3's defaults for `total_steps`.
    pub fn sb3(total_steps: u64) -> Self {
        Self {
            total_steps,
            num_envs: d_envs(),
            rollout_steps: d_rollout(),
            minibatch_size: d_minibatch(),
            epochs: d_epochs(),
            lr: d_lr(),
            anneal_lr: false,
            gamma: d_gamma(),
            gae_lambda: d_gae(),
            cost_gamma: None,
            clip: d_clip(),
            clip_value: None,
            entropy_coef: 0.0,
            value_coef: d_vf(),
            max_grad_norm: d_grad(),
            adam_eps: d_eps(),
            target_kl: None,
            net: NetConfig::default(),
            lagrangian: None,
            cpo: None,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("num_envs", self.num_envs),
            ("rollout_steps", self.rollout_steps),
            ("minibatch_size", self.minibatch_size),
            ("epochs", self.epochs),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(format!("ppo.{name} must be at least 1"));
            }
        }
        if let Some(r) = &self.net.raster {
            r.validate()?;
        }
        if self.minibatch_size > self.num_envs * self.rollout_steps {
            return Err(format!(
                "ppo.minibatch_size {} exceeds a rollout's {} transitions",
                self.minibatch_size,
                self.num_envs * self.rollout_steps
            ));
        }
        for (name, v, lo, hi) in [
            ("lr", self.lr, 0.0, 1.0),
            ("gamma", self.gamma, 0.0, 1.0),
            ("cost_gamma", self.cost_gamma(), 0.0, 1.0),
            ("gae_lambda", self.gae_lambda, 0.0, 1.0),
            ("clip", self.clip, 0.0, 1.0),
        ] {
            if !(v > lo && v <= hi) {
                return Err(format!("ppo.{name} must be in ({lo}, {hi}], got {v}"));
            }
        }
        for (name, v) in [
            ("entropy_coef", self.entropy_coef),
            ("value_coef", self.value_coef),
            ("max_grad_norm", self.max_grad_norm),
            ("adam_eps", self.adam_eps),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("ppo.{name} must be finite and >= 0, got {v}"));
            }
        }
        if let Some(l) = &self.lagrangian
            && !(l.cost_limit.is_finite() && l.lambda_lr > 0.0 && l.lambda_init >= 0.0)
        {
            return Err(
                "ppo.lagrangian: cost_limit finite, lambda_lr > 0, lambda_init >= 0".into(),
            );
        }
        if let Some(cpo) = &self.cpo {
            if self.lagrangian.is_some() {
                return Err("ppo.cpo and ppo.lagrangian exclude each other: pick one".into());
            }
            if self.net.raster.is_some() {
                // CPO's trust-region step flattens the actor MLP alone; with the multi-input
                // network the shared CNN in front of it would change outside the trust region.
                return Err(
                    "CPO works on the vector observation only (its trust region covers the actor MLP, not the shared raster CNN)"
                        .into(),
                );
            }
            cpo.validate()?;
        }
        Ok(())
    }

    /// The cost discount: `cost_gamma`, else `gamma`.
    pub fn cost_gamma(&self) -> f64 {
        self.cost_gamma.unwrap_or(self.gamma)
    }

    /// The learning rate of update `update` (linearly annealed to 0 when configured).
    pub fn lr_at(&self, update: u64) -> f64 {
        if self.anneal_lr {
            self.lr * (1.0 - update as f64 / self.updates().max(1) as f64)
        } else {
            self.lr
        }
    }

    pub fn updates(&self) -> u64 {
        self.total_steps / (self.num_envs * self.rollout_steps) as u64
    }
}

/// `[ppo.cpo]`: CPO's trust region and solver; OmniSafe's CPO defaults unless noted. The
/// section belongs to the PPO config because CPO shares PPO's rollout, critics and their
/// settings; its update is [`crate::cpo`]'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CpoConfig {
    /// The constraint d on the mean episode cost (keep it equal to ppo.lagrangian.cost_limit
    /// to compare the two methods).
    pub cost_limit: f64,
    /// Trust-region radius: the largest mean KL(old || new) of an accepted step.
    #[serde(default = "d_target_kl")]
    pub target_kl: f64,
    #[serde(default = "d_cg_iters")]
    pub cg_iters: usize,
    /// Added to the Fisher matrix (times the identity) for the solves.
    #[serde(default = "d_cg_damping")]
    pub cg_damping: f64,
    /// Each rejected line-search step shrinks the step by this factor.
    #[serde(default = "d_backtrack_coef")]
    pub backtrack_coef: f64,
    #[serde(default = "d_backtrack_iters")]
    pub backtrack_iters: usize,
}

fn d_target_kl() -> f64 {
    0.01
}
fn d_cg_iters() -> usize {
    15
}
fn d_cg_damping() -> f64 {
    0.1
}
fn d_backtrack_coef() -> f64 {
    0.8
}
fn d_backtrack_iters() -> usize {
    15
}

impl CpoConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !self.cost_limit.is_finite() {
            return Err(format!(
                "ppo.cpo.cost_limit must be finite, got {}",
                self.cost_limit
            ));
        }
        if !(self.target_kl > 0.0 && self.target_kl.is_finite()) {
            return Err(format!(
                "ppo.cpo.target_kl must be > 0, got {}",
                self.target_kl
            ));
        }
        if !(self.cg_damping >= 0.0 && self.cg_damping.is_finite()) {
            return Err(format!(
                "ppo.cpo.cg_damping must be >= 0, got {}",
                self.cg_damping
            ));
        }
        if !(self.backtrack_coef > 0.0 && self.backtrack_coef < 1.0) {
            return Err(format!(
                "ppo.cpo.backtrack_coef must be in (0, 1), got {}",
                self.backtrack_coef
            ));
        }
        if self.cg_iters == 0 || self.backtrack_iters == 0 {
            return Err("ppo.cpo.cg_iters and ppo.cpo.backtrack_iters must be at least 1".into());
        }
        Ok(())
    }
}

/// The learner: network (on the autodiff device), optimiser and multiplier.
pub struct Agent {
    pub net: ActorCritic,
    pub optim: ModuleOptimizer,
    pub lagrange: Option<Lagrange>,
    pub config: PpoConfig,
    pub obs_dim: usize,
    pub actions: usize,
    pub device: Device,
    /// Updates done so far.
    pub updates: u64,
}

impl Agent {
    /// A fresh agent whose weights are a function of `seed`.
    pub fn new(
        config: PpoConfig,
        obs_dim: usize,
        actions: usize,
        seed: u64,
        device: &Device,
    ) -> Result<Self, RlError> {
        config.validate().map_err(RlError::Config)?;
        let train_device = device.clone().autodiff();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let net = ActorCritic::new(obs_dim, actions, &config.net, &mut rng, &train_device);
        Ok(Self {
            net,
            optim: Self::fresh_optimizer(&config),
            lagrange: config.lagrangian.as_ref().map(Lagrange::new),
            config,
            obs_dim,
            actions,
            device: device.clone(),
            updates: 0,
        })
    }

    pub fn lambda(&self) -> f64 {
        self.lagrange.as_ref().map_or(0.0, |l| l.lambda)
    }

    /// The network for inference (no autodiff).
    pub fn inference_net(&self) -> ActorCritic {
        self.net.valid()
    }

    fn fresh_optimizer(config: &PpoConfig) -> ModuleOptimizer {
        AdamConfig::new()
            .with_epsilon(config.adam_eps as f32)
            .init()
    }

    /// Restores the optimizer's moments from a checkpoint's `optim.bpk`.
    pub fn load_optimizer(&mut self, path: &std::path::Path) -> Result<(), RlError> {
        let fresh = Self::fresh_optimizer(&self.config);
        self.optim = std::mem::replace(&mut self.optim, fresh)
            .load(path)
            .map_err(|e| RlError::Env(format!("{}: {e}", path.display())))?;
        Ok(())
    }
}

/// One rollout, time-major (`t * num_envs + e`).
#[derive(Clone, Debug, Default)]
pub struct Rollout {
    pub obs: Vec<f32>,
    pub actions: Vec<usize>,
    pub log_probs: Vec<f32>,
    pub offsets: Vec<f32>,
    pub values: Vec<f32>,
    pub cost_values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub costs: Vec<f32>,
    pub next_values: Vec<f32>,
    pub next_cost_values: Vec<f32>,
    pub ends: Vec<bool>,
    pub episodes: Vec<EpisodeEnd>,
    pub overrides: u64,
}

/// Log-probabilities of `logits + offset` (numerically stable, f64).
fn log_probs(logits: &[f32], offset: &[f32]) -> Vec<f64> {
    let z: Vec<f64> = logits
        .iter()
        .zip(offset)
        .map(|(l, o)| (*l + *o) as f64)
        .collect();
    let max = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let lse = max + z.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
    z.iter().map(|v| v - lse).collect()
}

/// Samples an index from log-probabilities with one uniform draw.
fn sample(logp: &[f64], rng: &mut ChaCha8Rng) -> usize {
    let u: f64 = rng.random();
    let mut acc = 0.0;
    for (i, lp) in logp.iter().enumerate() {
        acc += lp.exp();
        if u < acc {
            return i;
        }
    }
    logp.iter()
        .enumerate()
        .rev()
        .find(|(_, lp)| lp.exp() > 0.0)
        .map_or(0, |(i, _)| i)
}

/// The inference network's heads on a batch of observations, as plain vectors.
fn evaluate(
    net: &ActorCritic,
    obs: &[f32],
    rows: usize,
    dim: usize,
    device: &Device,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let x = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [rows, dim]), device);
    let h = net.forward(x, true);
    let v = |t: Tensor<1>| {
        t.into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .expect("f32")
    };
    let logits = h
        .logits
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32");
    (logits, v(h.value), h.cost_value.map(v).unwrap_or_default())
}

/// Runs the current policy for `rollout_steps` in every environment, starting from `obs`
/// (updated in place), with the environment's shield filter applied before sampling.
pub fn collect(
    agent: &Agent,
    env: &mut dyn VecEnvironment,
    obs: &mut [Vec<f32>],
    rng: &mut ChaCha8Rng,
) -> Result<Rollout, RlError> {
    let (n, d, a) = (env.num_envs(), agent.obs_dim, agent.actions);
    let steps = agent.config.rollout_steps;
    let net = agent.net.valid();
    let dev = &agent.device;
    let mut r = Rollout::default();
    // Per transition: terminated, or the final observation's index among `finals`.
    let mut bootstrap: Vec<Option<Option<usize>>> = Vec::with_capacity(steps * n);
    let mut finals: Vec<f32> = Vec::new();
    for _ in 0..steps {
        let flat: Vec<f32> = obs.iter().flatten().copied().collect();
        let (logits, values, cost_values) = evaluate(&net, &flat, n, d, dev);
        let rows: Vec<Vec<f32>> = logits.chunks(a).map(<[f32]>::to_vec).collect();
        let filters = env
            .filter(&rows, rng)?
            .unwrap_or_else(|| vec![LogitFilter::default(); n]);
        let mut actions = Vec::with_capacity(n);
        for (e, row) in rows.iter().enumerate() {
            let offset = if filters[e].offset.is_empty() {
                vec![0.0; a]
            } else {
                filters[e].offset.clone()
            };
            let lp = log_probs(row, &offset);
            let act = match filters[e].action {
                Some(a) => a,
                None => sample(&lp, rng),
            };
            r.log_probs.push(lp[act] as f32);
            r.offsets.extend_from_slice(&offset);
            r.overrides += u64::from(filters[e].overridden);
            actions.push(act);
        }
        let transitions = env.step(&actions)?;
        r.obs.extend_from_slice(&flat);
        r.actions.extend_from_slice(&actions);
        r.values.extend_from_slice(&values);
        r.cost_values.extend_from_slice(&cost_values);
        for (e, t) in transitions.into_iter().enumerate() {
            r.rewards.push(t.reward as f32);
            r.costs.push(t.cost as f32);
            r.ends.push(t.terminated || t.truncated);
            bootstrap.push(if t.terminated {
                None
            } else if t.truncated {
                let last = t.final_obs.ok_or_else(|| {
                    RlError::Env("a truncated episode came without its final observation".into())
                })?;
                finals.extend_from_slice(&last);
                Some(Some(finals.len() / d - 1))
            } else {
                Some(None)
            });
            if let Some(end) = t.episode {
                r.episodes.push(end);
            }
            obs[e] = t.obs;
        }
    }
    let flat: Vec<f32> = obs.iter().flatten().copied().collect();
    let (_, last_v, last_c) = evaluate(&net, &flat, n, d, dev);
    let (final_v, final_c) = if finals.is_empty() {
        (Vec::new(), Vec::new())
    } else {
        let (_, v, c) = evaluate(&net, &finals, finals.len() / d, d, dev);
        (v, c)
    };
    for (i, b) in bootstrap.iter().enumerate() {
        let next = |own: &[f32], last: &[f32], fin: &[f32]| match b {
            None => 0.0,
            Some(Some(k)) => fin[*k],
            Some(None) if i + n < steps * n => own[i + n],
            Some(None) => last[i % n],
        };
        r.next_values.push(next(&r.values, &last_v, &final_v));
        r.next_cost_values
            .push(next(&r.cost_values, &last_c, &final_c));
    }
    Ok(r)
}

/// Losses and diagnostics of one update, averaged over its minibatches.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub cost_value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_fraction: f64,
    /// 1 - Var(returns - values) / Var(returns) of the reward critic, before the update.
    pub explained_variance: f64,
    pub lr: f64,
    /// Lambda after the update (0 for PPO).
    pub lambda: f64,
    /// Mean cost of the episodes that ended in the rollout (None if none did).
    pub mean_episode_cost: Option<f64>,
    pub epochs_run: usize,
}

pub(crate) fn mean_std(v: &[f32]) -> (f32, f32) {
    let n = v.len() as f64;
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
    (mean as f32, var.sqrt() as f32)
}

pub(crate) fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let (_, sr) = mean_std(returns);
    let diff: Vec<f32> = returns.iter().zip(values).map(|(r, v)| r - v).collect();
    let (_, sd) = mean_std(&diff);
    if sr == 0.0 {
        0.0
    } else {
        1.0 - (sd as f64 / sr as f64).powi(2)
    }
}

/// The squared global norm of the gradients of `net`'s parameters.
struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    total: f64,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.total += g.powi_scalar(2).sum().into_scalar::<f32>() as f64;
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f64,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, g * self.factor);
        }
    }
}

/// Scales all gradients together so that their global L2 norm is at most `max_norm`
/// (`torch.nn.utils.clip_grad_norm_`; burn's own clipping acts per tensor). Returns the norm
/// before clipping.
pub fn clip_global_norm<M: Module>(net: &M, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    let mut sq = SquaredNorm { grads, total: 0.0 };
    net.visit(&mut sq);
    let norm = sq.total.sqrt();
    if max_norm > 0.0 && norm > max_norm {
        let mut scale = Scale {
            grads,
            factor: max_norm / (norm + 1e-6),
        };
        net.visit(&mut scale);
    }
    norm
}

/// The clipped surrogate, value and entropy terms on one minibatch (all means).
pub struct MinibatchLoss {
    pub total: Tensor<1>,
    pub policy: Tensor<1>,
    pub value: Tensor<1>,
    pub cost_value: Tensor<1>,
    pub entropy: Tensor<1>,
    /// Per-sample log-ratio (new - old), without gradient, for KL and clip statistics.
    pub log_ratio: Vec<f32>,
}

/// Inputs of one minibatch on the training device.
pub struct Minibatch {
    pub obs: Tensor<2>,
    pub one_hot: Tensor<2>,
    pub offsets: Tensor<2>,
    pub old_log_probs: Tensor<1>,
    pub advantages: Tensor<1>,
    pub returns: Tensor<1>,
    pub old_values: Tensor<1>,
    pub cost_returns: Tensor<1>,
    pub old_cost_values: Tensor<1>,
}

pub(crate) fn value_loss(
    new: Tensor<1>,
    old: Tensor<1>,
    ret: Tensor<1>,
    clip: Option<f64>,
) -> Tensor<1> {
    let unclipped = (new.clone() - ret.clone()).powi_scalar(2);
    match clip {
        Some(c) => {
            let clipped = old.clone() + (new - old).clamp(-c, c);
            unclipped.max_pair((clipped - ret).powi_scalar(2)).mean() * 0.5
        }
        None => unclipped.mean() * 0.5,
    }
}

/// PPO's loss on a minibatch (CleanRL's `ppo.py`, lines "Policy loss", "Value loss").
pub fn minibatch_loss(net: &ActorCritic, mb: &Minibatch, config: &PpoConfig) -> MinibatchLoss {
    let heads = net.forward(mb.obs.clone(), config.lagrangian.is_some());
    let logp_all = log_softmax(heads.logits + mb.offsets.clone(), 1);
    let logp = (logp_all.clone() * mb.one_hot.clone())
        .sum_dim(1)
        .flatten::<1>(0, 1);
    let entropy = -(logp_all.clone().exp() * logp_all).sum_dim(1).mean();
    let log_ratio = logp - mb.old_log_probs.clone();
    let ratio = log_ratio.clone().exp();
    let adv = mb.advantages.clone();
    let surrogate = (-adv.clone() * ratio.clone())
        .max_pair(-adv * ratio.clamp(1.0 - config.clip, 1.0 + config.clip));
    let policy = surrogate.mean();
    let value = value_loss(
        heads.value,
        mb.old_values.clone(),
        mb.returns.clone(),
        config.clip_value,
    );
    let cost_value = match heads.cost_value {
        Some(c) => value_loss(
            c,
            mb.old_cost_values.clone(),
            mb.cost_returns.clone(),
            config.clip_value,
        ),
        None => value.zeros_like(),
    };
    let total = policy.clone() - entropy.clone() * config.entropy_coef
        + (value.clone() + cost_value.clone()) * config.value_coef;
    let log_ratio = log_ratio
        .detach()
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32");
    MinibatchLoss {
        total,
        policy,
        value,
        cost_value,
        entropy,
        log_ratio,
    }
}

/// GAE advantages and returns of the rollout's rewards and of its costs (the latter with the
/// cost discount).
pub(crate) type AdvantagesAndReturns = (Vec<f32>, Vec<f32>);

pub(crate) fn rollout_advantages(
    r: &Rollout,
    c: &PpoConfig,
) -> (AdvantagesAndReturns, AdvantagesAndReturns) {
    let lam = c.gae_lambda as f32;
    let reward = crate::gae::advantages(
        &r.rewards,
        &r.values,
        &r.next_values,
        &r.ends,
        c.num_envs,
        c.gamma as f32,
        lam,
    );
    let cost = crate::gae::advantages(
        &r.costs,
        &r.cost_values,
        &r.next_cost_values,
        &r.ends,
        c.num_envs,
        c.cost_gamma() as f32,
        lam,
    );
    (reward, cost)
}

/// One PPO update on a rollout: advantages, then `epochs` of shuffled minibatches; then the
/// multiplier's dual step. (With a `[ppo.cpo]` section the training loop calls CPO's update,
/// [`crate::cpo::update`], instead.)
pub fn update(agent: &mut Agent, r: &Rollout, rng: &mut ChaCha8Rng) -> UpdateStats {
    let c = agent.config.clone();
    let (d, a) = (agent.obs_dim, agent.actions);
    let ((adv_r, ret_r), (adv_c, ret_c)) = rollout_advantages(r, &c);
    let lambda = agent.lambda() as f32;
    let (mr, sr) = mean_std(&adv_r);
    let (mc, _) = mean_std(&adv_c);
    let advantages: Vec<f32> = adv_r
        .iter()
        .zip(&adv_c)
        .map(|(ar, ac)| {
            let ar = (ar - mr) / (sr + 1e-8);
            if c.lagrangian.is_some() {
                (ar - lambda * (ac - mc)) / (1.0 + lambda)
            } else {
                ar
            }
        })
        .collect();
    let total = r.actions.len();
    let lr = c.lr_at(agent.updates);
    let dev = agent.device.clone().autodiff();
    let gather = |src: &[f32], idx: &[usize], width: usize| -> Vec<f32> {
        idx.iter()
            .flat_map(|&i| src[i * width..(i + 1) * width].iter().copied())
            .collect()
    };
    let t1 = |v: Vec<f32>| {
        let len = v.len();
        Tensor::<1>::from_data(TensorData::new(v, [len]), &dev)
    };
    let t2 = |v: Vec<f32>, cols: usize| {
        let rows = v.len() / cols;
        Tensor::<2>::from_data(TensorData::new(v, [rows, cols]), &dev)
    };
    let mut stats = UpdateStats {
        explained_variance: explained_variance(&r.values, &ret_r),
        lr,
        ..Default::default()
    };
    let mut order: Vec<usize> = (0..total).collect();
    let mut minibatches = 0usize;
    let mut clipped = 0usize;
    let mut counted = 0usize;
    'epochs: for _ in 0..c.epochs {
        // Fisher-Yates from the run's generator.
        for i in (1..total).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        stats.epochs_run += 1;
        let mut epoch_kl = 0.0;
        let mut epoch_batches = 0usize;
        for idx in order.chunks(c.minibatch_size) {
            let one_hot: Vec<f32> = idx
                .iter()
                .flat_map(|&i| (0..a).map(move |k| f32::from(r.actions[i] == k)))
                .collect();
            let mb = Minibatch {
                obs: t2(gather(&r.obs, idx, d), d),
                one_hot: t2(one_hot, a),
                offsets: t2(gather(&r.offsets, idx, a), a),
                old_log_probs: t1(gather(&r.log_probs, idx, 1)),
                advantages: t1(gather(&advantages, idx, 1)),
                returns: t1(gather(&ret_r, idx, 1)),
                old_values: t1(gather(&r.values, idx, 1)),
                cost_returns: t1(gather(&ret_c, idx, 1)),
                old_cost_values: t1(gather(&r.cost_values, idx, 1)),
            };
            let loss = minibatch_loss(&agent.net, &mb, &c);
            let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
            stats.policy_loss += scalar(&loss.policy);
            stats.value_loss += scalar(&loss.value);
            stats.cost_value_loss += scalar(&loss.cost_value);
            stats.entropy += scalar(&loss.entropy);
            // Schulman's low-variance KL estimator, (r - 1) - log r, as CleanRL logs it.
            let kl = loss
                .log_ratio
                .iter()
                .map(|&lr| ((lr as f64).exp() - 1.0) - lr as f64)
                .sum::<f64>()
                / loss.log_ratio.len() as f64;
            clipped += loss
                .log_ratio
                .iter()
                .filter(|&&lr| ((lr as f64).exp() - 1.0).abs() > c.clip)
                .count();
            counted += loss.log_ratio.len();
            epoch_kl += kl;
            epoch_batches += 1;
            minibatches += 1;
            let mut grads = GradientsParams::from_grads(loss.total.backward(), &agent.net);
            clip_global_norm(&agent.net, &mut grads, c.max_grad_norm);
            agent.net = agent.optim.step(lr, agent.net.clone(), grads);
        }
        stats.approx_kl = epoch_kl / epoch_batches as f64;
        if let Some(target) = c.target_kl
            && stats.approx_kl > target
        {
            break 'epochs;
        }
    }
    let m = minibatches.max(1) as f64;
    stats.policy_loss /= m;
    stats.value_loss /= m;
    stats.cost_value_loss /= m;
    stats.entropy /= m;
    stats.clip_fraction = clipped as f64 / counted.max(1) as f64;
    if !r.episodes.is_empty() {
        let mean = r.episodes.iter().map(|e| e.cost).sum::<f64>() / r.episodes.len() as f64;
        stats.mean_episode_cost = Some(mean);
        if let (Some(l), Some(cfg)) = (agent.lagrange.as_mut(), c.lagrangian.as_ref()) {
            l.update(mean, cfg);
        }
    }
    stats.lambda = agent.lambda();
    agent.updates += 1;
    stats
}

/// The greedy action (argmax of the logits) for each observation: evaluation's policy.
pub fn greedy_actions(net: &ActorCritic, obs: &[Vec<f32>], device: &Device) -> Vec<usize> {
    let d = obs.first().map_or(0, Vec::len);
    let flat: Vec<f32> = obs.iter().flatten().copied().collect();
    let (logits, _, _) = evaluate(net, &flat, obs.len(), d, device);
    let a = logits.len() / obs.len().max(1);
    logits
        .chunks(a)
        .map(|row| {
            row.iter()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |best, (i, &v)| {
                    if v > best.1 { (i, v) } else { best }
                })
                .0
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_batch(device: &Device, adv: [f32; 2], old_logp: [f32; 2]) -> Minibatch {
        let t1 = |v: [f32; 2]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [2]), device);
        Minibatch {
            obs: Tensor::from_data(
                TensorData::new(vec![0.5f32, -0.5, 0.1, 0.2], [2, 2]),
                device,
            ),
            one_hot: Tensor::from_data(
                TensorData::new(vec![1.0f32, 0.0, 0.0, 1.0], [2, 2]),
                device,
            ),
            offsets: Tensor::zeros([2, 2], device),
            old_log_probs: t1(old_logp),
            advantages: t1(adv),
            returns: t1([1.0, 2.0]),
            old_values: t1([0.0, 0.0]),
            cost_returns: t1([0.0, 0.0]),
            old_cost_values: t1([0.0, 0.0]),
        }
    }

    #[test]
    fn the_clipped_surrogate_matches_hand_computed_values() {
        let device = Device::flex();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let net = ActorCritic::new(2, 2, &NetConfig::default(), &mut rng, &device);
        let config = PpoConfig::sb3(1000);
        // The current log-probabilities of the two taken actions.
        let probe = tiny_batch(&device, [0.0, 0.0], [0.0, 0.0]);
        let heads = net.forward(probe.obs.clone(), false);
        let lp: Vec<f32> = log_softmax(heads.logits, 1)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let (lp0, lp1) = (lp[0], lp[3]);
        // Old log-probs make ratio 1.5 for sample 0 (advantage +1: clipped at 1.2) and 0.5
        // for sample 1 (advantage -2: clipped at 0.8, the max of -A r and -A clip(r) is
        // 2 * 0.8 = 1.6).
        let old = [lp0 - 1.5f32.ln(), lp1 - 0.5f32.ln()];
        let mb = tiny_batch(&device, [1.0, -2.0], old);
        let loss = minibatch_loss(&net, &mb, &config);
        let policy = loss.policy.into_scalar::<f32>();
        // Sample 0: -A r = -1 * 1.2 (clipped); sample 1: -A r = 2 * 0.8 (clipped).
        let want = (-1.2 + 2.0 * 0.8) / 2.0;
        assert!((policy - want).abs() < 1e-4, "{policy} vs {want}");
        // Unclipped value loss: 0.5 mean((v - ret)^2).
        let v: Vec<f32> = heads.value.into_data().try_to_vec::<f32>().unwrap();
        let want_v = 0.5 * ((v[0] - 1.0).powi(2) + (v[1] - 2.0).powi(2)) / 2.0;
        let value = loss.value.into_scalar::<f32>();
        assert!((value - want_v).abs() < 1e-4, "{value} vs {want_v}");
        // With clipping at 0.1, the clipped prediction (old 0 +- 0.1) is further from the
        // return, so it is the one counted.
        let clipped = PpoConfig {
            clip_value: Some(0.1),
            ..config
        };
        let loss = minibatch_loss(&net, &mb, &clipped);
        let pick = |vi: f32, ret: f32| (vi - ret).powi(2).max((vi.clamp(-0.1, 0.1) - ret).powi(2));
        let want_c = 0.5 * (pick(v[0], 1.0) + pick(v[1], 2.0)) / 2.0;
        let value_c = loss.value.into_scalar::<f32>();
        assert!((value_c - want_c).abs() < 1e-4, "{value_c} vs {want_c}");
    }

    #[test]
    fn a_masked_action_is_never_sampled() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let lp = log_probs(&[5.0, 0.0, 0.0], &[crate::env::MASKED, 0.0, 0.0]);
        assert!(lp.iter().all(|v| v.is_finite()));
        for _ in 0..1000 {
            assert_ne!(sample(&lp, &mut rng), 0);
        }
    }

    #[test]
    fn global_norm_clipping_scales_every_gradient_alike() {
        let device = Device::flex().autodiff();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let net = ActorCritic::new(2, 2, &NetConfig::default(), &mut rng, &device);
        let x = Tensor::<2>::from_data(TensorData::new(vec![3.0f32, -1.0], [1, 2]), &device);
        let h = net.forward(x, false);
        let loss = (h.logits.sum() + h.value.sum() * 100.0).reshape([1]);
        let mut grads = GradientsParams::from_grads(loss.backward(), &net);
        let before = clip_global_norm(&net, &mut grads, 0.5);
        assert!(before > 0.5, "{before}");
        let after = clip_global_norm(&net, &mut grads, 0.0);
        assert!((after - 0.5).abs() < 1e-3, "{after}");
    }
}
