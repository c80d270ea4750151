//! CPO, Constrained Policy Optimization (Achiam, Held, Tamar and Abbeel 2017), the reference's
//! stricter alternative to PPO-Lagrangian (thesis table 4.2), following the structure of
//! OmniSafe's `cpo.py`: a trust-region step on the actor that maximises the reward surrogate
//! under a linearised cost constraint, solved in closed form through its dual, then a
//! backtracking line search that checks the true KL, the reward surrogate and the cost
//! surrogate; the two critics learn by regression as in PPO.
//!
//! Per update, with `g` and `b` the gradients of the reward and cost surrogates
//! `mean(ratio * A)` at the rollout's policy and `F` the Fisher information of the policy:
//! `x = F^-1 g` and `p = F^-1 b` by conjugate gradients, `q = g.x`, `r = g.p`, `s = b.p`, and
//! the constraint value `c`; [`dual`] picks the step (feasible, partly feasible or a pure
//! recovery step that only lowers the cost), exactly OmniSafe's five cases.
//!
//! Choices, where the paper leaves room or OmniSafe differs:
//! * `c = (J_c - d) / H`, the paper's linearisation `J_c(pi') ~ J_c(pi) + H E[A_c ratio]`
//!   in the units of the per-step cost surrogate, with `H = 1 / (1 - gamma_c)` (the paper) or,
//!   for undiscounted costs, the mean episode length ([`cost_horizon`]); OmniSafe uses
//!   `J_c - d` unscaled, which makes almost every step a recovery step for episode costs in
//!   the tens.
//!   `J_c` is the mean cost of the episodes that ended in the rollout; when none did, the actor
//!   keeps its weights for that update (the critics still learn).
//! * Reward advantages are standardised; cost advantages are centred, not scaled, since `b`
//!   must stay in the cost's own units for the constraint.
//! * The Fisher-vector product is exact, not a double backward (burn has none): for a softmax
//!   policy `F = E[J^T (diag(pi) - pi pi^T) J]` with `J` the Jacobian of the logits, so `J v`
//!   is a forward-mode pass through the tanh MLP ([`jvp`]) and `J^T u` an ordinary backward
//!   pass. With the shield's logit offsets, `pi` is the filtered distribution the actions were
//!   drawn from, so masked actions carry no curvature.

use crate::net::Mlp;
use crate::ppo::{
    Agent, CpoConfig, Rollout, UpdateStats, clip_global_norm, explained_variance, mean_std,
    rollout_advantages,
};
use burn::optim::GradientsParams;
use burn::tensor::activation::{log_softmax, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The `(input, output)` widths of each layer of an MLP.
pub fn layer_shapes(mlp: &Mlp) -> Vec<(usize, usize)> {
    mlp.layers
        .iter()
        .map(|l| {
            let [i, o] = l.weight.val().dims();
            (i, o)
        })
        .collect()
}

/// The MLP's parameters as one vector: per layer the weight `[input, output]` row-major, then
/// the bias.
pub fn flatten(mlp: &Mlp) -> Vec<f32> {
    let mut out = Vec::new();
    for l in &mlp.layers {
        out.extend(to_vec(l.weight.val().into_data()));
        if let Some(b) = &l.bias {
            out.extend(to_vec(b.val().into_data()));
        }
    }
    out
}

/// The MLP with its parameters replaced by `flat` (the layout of [`flatten`]), keeping each
/// parameter's identity so that checkpoints and optimisers still recognise it.
pub fn assign(mut mlp: Mlp, flat: &[f32]) -> Mlp {
    let mut at = 0;
    for l in &mut mlp.layers {
        let [i, o] = l.weight.val().dims();
        let w = flat[at..at + i * o].to_vec();
        at += i * o;
        l.weight = l
            .weight
            .clone()
            .map(|old| like(old, TensorData::new(w, [i, o])));
        if let Some(b) = l.bias.take() {
            let v = flat[at..at + o].to_vec();
            at += o;
            l.bias = Some(b.map(|old| like(old, TensorData::new(v, [o]))));
        }
    }
    mlp
}

/// `data` as a tensor on `old`'s device, tracked for gradients when `old` was.
fn like<const D: usize>(old: Tensor<D>, data: TensorData) -> Tensor<D> {
    let t = Tensor::from_data(data, &old.device());
    if old.is_require_grad() {
        t.require_grad()
    } else {
        t
    }
}

fn to_vec(d: TensorData) -> Vec<f32> {
    d.convert::<f32>().try_to_vec::<f32>().expect("f32")
}

/// Weight `[i, o]` and bias `[1, o]` of layer `k` from a flat parameter tensor.
fn layer(theta: &Tensor<1>, at: &mut usize, (i, o): (usize, usize)) -> (Tensor<2>, Tensor<2>) {
    let w = theta.clone().narrow(0, *at, i * o).reshape([i, o]);
    *at += i * o;
    let b = theta.clone().narrow(0, *at, o).reshape([1, o]);
    *at += o;
    (w, b)
}

/// The tanh MLP's output with parameters `theta` (the layout of [`flatten`]); on an autodiff
/// device its gradient flows to `theta`.
pub fn forward_flat(theta: &Tensor<1>, shapes: &[(usize, usize)], obs: Tensor<2>) -> Tensor<2> {
    let mut x = obs;
    let mut at = 0;
    for (k, &shape) in shapes.iter().enumerate() {
        let (w, b) = layer(theta, &mut at, shape);
        x = x.matmul(w) + b;
        if k + 1 < shapes.len() {
            x = tanh(x);
        }
    }
    x
}

/// Forward-mode derivative of the MLP's output along the parameter direction `tangent`:
/// `J v` with `J = d output / d theta`, by propagating tangents layer by layer
/// (`dz = x dW + dx W + db`, and `tanh' = 1 - tanh^2`).
pub fn jvp(
    theta: &Tensor<1>,
    tangent: &Tensor<1>,
    shapes: &[(usize, usize)],
    obs: Tensor<2>,
) -> Tensor<2> {
    let mut x = obs;
    let mut dx: Option<Tensor<2>> = None;
    let (mut at, mut at_t) = (0, 0);
    for (k, &shape) in shapes.iter().enumerate() {
        let (w, b) = layer(theta, &mut at, shape);
        let (dw, db) = layer(tangent, &mut at_t, shape);
        let mut dz = x.clone().matmul(dw) + db;
        if let Some(d) = dx {
            dz = dz + d.matmul(w.clone());
        }
        let z = x.matmul(w) + b;
        if k + 1 == shapes.len() {
            return dz;
        }
        let h = tanh(z);
        dz = dz * (h.clone().powi_scalar(2).neg() + 1.0);
        x = h;
        dx = Some(dz);
    }
    unreachable!("an MLP has at least one layer")
}

/// Conjugate gradients for `A x = rhs` with `A` symmetric positive definite, given as a
/// product `apply(v) = A v`; stops after `iters` or when the residual's squared norm falls
/// under 1e-10 (OmniSafe's `conjugate_gradients`).
pub fn conjugate_gradients(
    mut apply: impl FnMut(&[f64]) -> Vec<f64>,
    rhs: &[f64],
    iters: usize,
) -> Vec<f64> {
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let mut x = vec![0.0; rhs.len()];
    let mut r = rhs.to_vec();
    let mut p = rhs.to_vec();
    let mut rr = dot(&r, &r);
    for _ in 0..iters {
        if rr < 1e-10 {
            break;
        }
        let ap = apply(&p);
        let alpha = rr / dot(&p, &ap).max(1e-12);
        x.iter_mut().zip(&p).for_each(|(x, p)| *x += alpha * p);
        r.iter_mut().zip(&ap).for_each(|(r, a)| *r -= alpha * a);
        let next = dot(&r, &r);
        let beta = next / rr;
        p.iter_mut().zip(&r).for_each(|(p, r)| *p = r + beta * *p);
        rr = next;
    }
    x
}

/// The dual solution of CPO's step: which case holds and the multipliers of the trust region
/// (`lambda`) and of the cost constraint (`nu`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dual {
    /// OmniSafe's numbering: 0 infeasible (recovery step), 1 infeasible now but a feasible
    /// step exists, 2 feasible with the constraint active, 3 the whole trust region feasible,
    /// 4 no cost gradient and feasible.
    pub case: u8,
    pub lambda: f64,
    pub nu: f64,
}

const EPS: f64 = 1e-8;

/// Achiam et al.'s closed-form dual for `max g.d s.t. d^T F d / 2 <= delta, c + b.d <= 0`,
/// with `q = g F^-1 g`, `s = b F^-1 b`, `bb = |b|^2` and `r` in the sign of the paper's
/// appendix, whose `g` is the gradient of the loss: `r = -(g F^-1 b)` for the reward gradient
/// `g` used here. (OmniSafe feeds the reward gradient's `r` into the same formulas; the step
/// `(x - nu p) / lambda` then meets the linearised constraint only when `r = 0`, which the
/// test below checks.)
pub fn dual(q: f64, r: f64, s: f64, c: f64, bb: f64, delta: f64) -> Dual {
    if bb <= 1e-8 && c < 0.0 {
        return Dual {
            case: 4,
            lambda: (q / (2.0 * delta)).sqrt(),
            nu: 0.0,
        };
    }
    let a = q - r * r / (s + EPS);
    let bq = 2.0 * delta - c * c / (s + EPS);
    let case = match (c < 0.0, bq < 0.0) {
        (true, true) => 3,
        (true, false) => 2,
        (false, false) => 1,
        (false, true) => 0,
    };
    match case {
        3 => Dual {
            case,
            lambda: (q / (2.0 * delta)).sqrt(),
            nu: 0.0,
        },
        1 | 2 => {
            let (range_a, range_b) = if c < 0.0 {
                ((0.0, r / c), (r / c, f64::INFINITY))
            } else {
                ((r / c, f64::INFINITY), (0.0, r / c))
            };
            let project = |x: f64, (lo, hi): (f64, f64)| x.min(hi).max(lo);
            let lambda_a = project((a / (bq + EPS)).sqrt(), range_a);
            let lambda_b = project((q / (2.0 * delta)).sqrt(), range_b);
            let f_a = |l: f64| -0.5 * (a / (l + EPS) + bq * l) - r * c / (s + EPS);
            let f_b = |l: f64| -0.5 * (q / (l + EPS) + 2.0 * delta * l);
            let lambda = if f_a(lambda_a) >= f_b(lambda_b) {
                lambda_a
            } else {
                lambda_b
            };
            Dual {
                case,
                lambda,
                nu: (lambda * c - r).max(0.0) / (s + EPS),
            }
        }
        _ => Dual {
            case,
            lambda: 0.0,
            nu: (2.0 * delta / (s + EPS)).sqrt(),
        },
    }
}

/// The step `(x - nu p) / lambda`, or the pure recovery step `-nu p` in case 0.
pub fn step_direction(d: &Dual, x: &[f64], p: &[f64]) -> Vec<f64> {
    if d.case == 0 {
        p.iter().map(|p| -d.nu * p).collect()
    } else {
        x.iter()
            .zip(p)
            .map(|(x, p)| (x - d.nu * p) / (d.lambda + EPS))
            .collect()
    }
}

/// The rollout's actor inputs on one device.
struct Batch {
    obs: Tensor<2>,
    offsets: Tensor<2>,
    one_hot: Tensor<2>,
    old_log_probs: Tensor<1>,
}

impl Batch {
    fn new(r: &Rollout, dim: usize, actions: usize, device: &Device) -> Self {
        let rows = r.actions.len();
        let one_hot: Vec<f32> = r
            .actions
            .iter()
            .flat_map(|&x| (0..actions).map(move |k| f32::from(x == k)))
            .collect();
        let t2 = |v: Vec<f32>, cols: usize| {
            Tensor::<2>::from_data(TensorData::new(v, [rows, cols]), device)
        };
        Self {
            obs: t2(r.obs.clone(), dim),
            offsets: t2(r.offsets.clone(), actions),
            one_hot: t2(one_hot, actions),
            old_log_probs: Tensor::from_data(TensorData::new(r.log_probs.clone(), [rows]), device),
        }
    }

    /// `[B, A]` log-probabilities of the filtered policy with parameters `theta`.
    fn log_probs(&self, theta: &Tensor<1>, shapes: &[(usize, usize)]) -> Tensor<2> {
        log_softmax(
            forward_flat(theta, shapes, self.obs.clone()) + self.offsets.clone(),
            1,
        )
    }

    /// The probability ratio of each taken action under `theta` against the rollout's policy.
    fn ratio(&self, logp: Tensor<2>) -> Tensor<1> {
        ((logp * self.one_hot.clone()).sum_dim(1).flatten::<1>(0, 1) - self.old_log_probs.clone())
            .exp()
    }
}

/// The damped Fisher-vector product `(F + damping I) v` of the policy on a batch.
struct Fisher<'a> {
    theta: &'a Tensor<1>,
    /// The same parameters as a leaf on the autodiff device, for `J^T u`.
    theta_ad: &'a Tensor<1>,
    shapes: &'a [(usize, usize)],
    obs: Tensor<2>,
    obs_ad: Tensor<2>,
    /// `[B, A]` the (filtered) policy's probabilities.
    probs: Tensor<2>,
    damping: f64,
}

impl Fisher<'_> {
    fn apply(&self, v: &[f64]) -> Vec<f64> {
        let v32: Vec<f32> = v.iter().map(|&x| x as f32).collect();
        let tangent = Tensor::<1>::from_data(TensorData::new(v32, [v.len()]), &self.theta.device());
        let jv = jvp(self.theta, &tangent, self.shapes, self.obs.clone());
        let pj = self.probs.clone() * jv;
        let u = pj.clone() - self.probs.clone() * pj.sum_dim(1);
        let u = Tensor::<2>::from_data(u.into_data(), &self.theta_ad.device());
        let rows = u.dims()[0];
        let logits = forward_flat(self.theta_ad, self.shapes, self.obs_ad.clone());
        let loss = (logits * u).sum() / rows as f32;
        let grads = loss.backward();
        let fv = self
            .theta_ad
            .grad(&grads)
            .expect("theta takes part in the loss");
        to_vec(fv.into_data())
            .into_iter()
            .zip(v)
            .map(|(f, v)| f as f64 + self.damping * v)
            .collect()
    }
}

/// What one candidate step gives on the rollout: reward and cost surrogates and mean
/// KL(old || new), on the inference device.
fn evaluate_step(
    batch: &Batch,
    theta: &[f32],
    shapes: &[(usize, usize)],
    old_logp: &Tensor<2>,
    adv_r: &Tensor<1>,
    adv_c: &Tensor<1>,
    device: &Device,
) -> (f64, f64, f64) {
    let t = Tensor::<1>::from_data(TensorData::new(theta.to_vec(), [theta.len()]), device);
    let logp = batch.log_probs(&t, shapes);
    let ratio = batch.ratio(logp.clone());
    let scalar = |x: Tensor<1>| x.into_scalar::<f32>() as f64;
    let surrogate_r = scalar((ratio.clone() * adv_r.clone()).mean());
    let surrogate_c = scalar((ratio * adv_c.clone()).mean());
    let kl = (old_logp.clone().exp() * (old_logp.clone() - logp))
        .sum_dim(1)
        .mean();
    (surrogate_r, surrogate_c, scalar(kl))
}

/// One CPO update: the actor's constrained trust-region step, then the critics' regression.
pub fn update(
    agent: &mut Agent,
    r: &Rollout,
    rng: &mut ChaCha8Rng,
    cpo: &CpoConfig,
) -> UpdateStats {
    let c = agent.config.clone();
    let ((adv_r, ret_r), (adv_c, ret_c)) = rollout_advantages(r, &c);
    let (mr, sr) = mean_std(&adv_r);
    let (mc, _) = mean_std(&adv_c);
    let adv_r: Vec<f32> = adv_r.iter().map(|x| (x - mr) / (sr + 1e-8)).collect();
    let adv_c: Vec<f32> = adv_c.iter().map(|x| x - mc).collect();
    let mut stats = UpdateStats {
        explained_variance: explained_variance(&r.values, &ret_r),
        ..Default::default()
    };
    let mean_episode_cost = (!r.episodes.is_empty())
        .then(|| r.episodes.iter().map(|e| e.cost).sum::<f64>() / r.episodes.len() as f64);
    stats.mean_episode_cost = mean_episode_cost;
    if let Some(cost) = mean_episode_cost {
        let constraint = (cost - cpo.cost_limit) / cost_horizon(r, c.cost_gamma());
        let (actor, step) = actor_step(agent, r, &adv_r, &adv_c, constraint, cpo);
        agent.net.actor = actor;
        stats.policy_loss = -step.reward_gain;
        stats.approx_kl = step.kl;
        stats.entropy = step.entropy;
        stats.lambda = step.nu;
    }
    critic_epochs(agent, r, &ret_r, &ret_c, rng, &mut stats);
    agent.updates += 1;
    stats
}

/// The number of steps over which a change in the mean per-step cost surrogate adds up to
/// a change in the episode cost: `1 / (1 - gamma_c)` for discounted costs (the paper's
/// factor), at most the mean length of the rollout's finished episodes (undiscounted costs
/// over finite episodes).
fn cost_horizon(r: &Rollout, cost_gamma: f64) -> f64 {
    let discounted = 1.0 / (1.0 - cost_gamma).max(1e-9);
    let length =
        r.episodes.iter().map(|e| e.length as f64).sum::<f64>() / r.episodes.len().max(1) as f64;
    discounted.min(length.max(1.0))
}

/// What the actor's step did.
struct ActorStep {
    reward_gain: f64,
    kl: f64,
    entropy: f64,
    nu: f64,
}

fn actor_step(
    agent: &Agent,
    r: &Rollout,
    adv_r: &[f32],
    adv_c: &[f32],
    constraint: f64,
    cpo: &CpoConfig,
) -> (Mlp, ActorStep) {
    let (d, a) = (agent.obs_dim, agent.actions);
    let infer = agent.device.clone();
    let train = infer.clone().autodiff();
    let shapes = layer_shapes(&agent.net.actor);
    let theta = flatten(&agent.net.actor);
    let batch = Batch::new(r, d, a, &infer);
    let batch_ad = Batch::new(r, d, a, &train);
    let vec1 = |v: &[f32], dev: &Device| {
        Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), dev)
    };
    let theta_ad = vec1(&theta, &train).require_grad();
    let gradient = |weights: Tensor<1>| -> Vec<f64> {
        let ratio = batch_ad.ratio(batch_ad.log_probs(&theta_ad, &shapes));
        let loss = (ratio * weights).mean();
        let grads = loss.backward();
        let g = theta_ad.grad(&grads).expect("theta takes part in the loss");
        to_vec(g.into_data()).into_iter().map(f64::from).collect()
    };
    let g = gradient(vec1(adv_r, &train));
    let b = gradient(vec1(adv_c, &train));
    let theta_inf = vec1(&theta, &infer);
    let old_logp = batch.log_probs(&theta_inf, &shapes);
    let probs = old_logp.clone().exp();
    let entropy = -(probs.clone() * old_logp.clone())
        .sum_dim(1)
        .mean()
        .into_scalar::<f32>() as f64;
    let fisher = Fisher {
        theta: &theta_inf,
        theta_ad: &theta_ad,
        shapes: &shapes,
        obs: batch.obs.clone(),
        obs_ad: batch_ad.obs.clone(),
        probs: probs.clone(),
        damping: cpo.cg_damping,
    };
    let x = conjugate_gradients(|v| fisher.apply(v), &g, cpo.cg_iters);
    let p = conjugate_gradients(|v| fisher.apply(v), &b, cpo.cg_iters);
    let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
    let (q, rr, s, bb) = (dot(&g, &x), -dot(&g, &p), dot(&b, &p), dot(&b, &b));
    let solution = dual(q, rr, s, constraint, bb, cpo.target_kl);
    let direction = step_direction(&solution, &x, &p);
    let adv_r_inf = vec1(adv_r, &infer);
    let adv_c_inf = vec1(adv_c, &infer);
    let (base_r, base_c, _) = evaluate_step(
        &batch, &theta, &shapes, &old_logp, &adv_r_inf, &adv_c_inf, &infer,
    );
    let mut accepted: Option<(Vec<f32>, f64, f64)> = None;
    let mut scale = 1.0;
    for _ in 0..cpo.backtrack_iters {
        let candidate: Vec<f32> = theta
            .iter()
            .zip(&direction)
            .map(|(t, s)| t + (scale * s) as f32)
            .collect();
        let (sr, sc, kl) = evaluate_step(
            &batch, &candidate, &shapes, &old_logp, &adv_r_inf, &adv_c_inf, &infer,
        );
        let (gain, cost_rise) = (sr - base_r, sc - base_c);
        let ok = [sr, sc, kl].iter().all(|v| v.is_finite())
            && kl <= cpo.target_kl
            && !(solution.case > 1 && gain < 0.0)
            && cost_rise <= (-constraint).max(0.0);
        if ok {
            accepted = Some((candidate, gain, kl));
            break;
        }
        scale *= cpo.backtrack_coef;
    }
    let (weights, reward_gain, kl) = accepted.unwrap_or((theta, 0.0, 0.0));
    tracing::debug!(
        case = solution.case,
        nu = solution.nu,
        lambda = solution.lambda,
        step_scale = scale,
        reward_gain,
        kl,
        "cpo actor step"
    );
    (
        assign(agent.net.actor.clone(), &weights),
        ActorStep {
            reward_gain,
            kl,
            entropy,
            nu: solution.nu,
        },
    )
}

/// The reward and cost critics' regression: `epochs` of shuffled minibatches with Adam, as in
/// PPO (the actor's parameters get no gradient here).
fn critic_epochs(
    agent: &mut Agent,
    r: &Rollout,
    ret_r: &[f32],
    ret_c: &[f32],
    rng: &mut ChaCha8Rng,
    stats: &mut UpdateStats,
) {
    let c = agent.config.clone();
    let d = agent.obs_dim;
    let lr = c.lr_at(agent.updates);
    stats.lr = lr;
    let dev = agent.device.clone().autodiff();
    let total = r.actions.len();
    let mut order: Vec<usize> = (0..total).collect();
    let mut batches = 0usize;
    for _ in 0..c.epochs {
        for i in (1..total).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        stats.epochs_run += 1;
        for idx in order.chunks(c.minibatch_size) {
            let pick = |src: &[f32]| -> Tensor<1> {
                let v: Vec<f32> = idx.iter().map(|&i| src[i]).collect();
                Tensor::from_data(TensorData::new(v, [idx.len()]), &dev)
            };
            let obs: Vec<f32> = idx
                .iter()
                .flat_map(|&i| r.obs[i * d..(i + 1) * d].iter().copied())
                .collect();
            let obs = Tensor::<2>::from_data(TensorData::new(obs, [idx.len(), d]), &dev);
            let value = agent.net.critic.forward(obs.clone()).flatten::<1>(0, 1);
            let cost = agent.net.cost_critic.forward(obs).flatten::<1>(0, 1);
            let value_loss =
                crate::ppo::value_loss(value, pick(&r.values), pick(ret_r), c.clip_value);
            let cost_loss =
                crate::ppo::value_loss(cost, pick(&r.cost_values), pick(ret_c), c.clip_value);
            stats.value_loss += value_loss.clone().into_scalar::<f32>() as f64;
            stats.cost_value_loss += cost_loss.clone().into_scalar::<f32>() as f64;
            let loss = (value_loss + cost_loss) * c.value_coef;
            let mut grads = GradientsParams::from_grads(loss.backward(), &agent.net);
            clip_global_norm(&agent.net, &mut grads, c.max_grad_norm);
            agent.net = agent.optim.step(lr, agent.net.clone(), grads);
            batches += 1;
        }
    }
    let m = batches.max(1) as f64;
    stats.value_loss /= m;
    stats.cost_value_loss /= m;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::NetConfig;
    use rand::SeedableRng;

    fn tiny_actor(device: &Device) -> Mlp {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let config = NetConfig {
            hidden: vec![5],
            ..NetConfig::default()
        };
        crate::net::ActorCritic::new(3, 3, &config, &mut rng, device).actor
    }

    fn tensor2(v: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v, [rows, cols]), device)
    }

    #[test]
    fn flatten_assign_and_the_flat_forward_agree_with_the_module() {
        let device = Device::flex();
        let actor = tiny_actor(&device);
        let theta = flatten(&actor);
        let shapes = layer_shapes(&actor);
        assert_eq!(theta.len(), 3 * 5 + 5 + 5 * 3 + 3);
        let obs = tensor2(vec![0.3, -0.1, 0.7, -0.5, 0.2, 0.9], 2, 3, &device);
        let t = Tensor::<1>::from_data(TensorData::new(theta.clone(), [theta.len()]), &device);
        let flat = to_vec(forward_flat(&t, &shapes, obs.clone()).into_data());
        let module = to_vec(actor.forward(obs.clone()).into_data());
        for (a, b) in flat.iter().zip(&module) {
            assert!((a - b).abs() < 1e-6, "{flat:?} vs {module:?}");
        }
        let shifted: Vec<f32> = theta.iter().map(|x| x + 0.25).collect();
        let moved = assign(actor, &shifted);
        assert_eq!(flatten(&moved), shifted);
    }

    #[test]
    fn the_forward_mode_derivative_matches_finite_differences() {
        let device = Device::flex();
        let actor = tiny_actor(&device);
        let theta = flatten(&actor);
        let shapes = layer_shapes(&actor);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let v: Vec<f32> = (0..theta.len())
            .map(|_| rng.random::<f32>() - 0.5)
            .collect();
        let obs = tensor2(vec![0.3, -0.1, 0.7, -0.5, 0.2, 0.9], 2, 3, &device);
        let t = |x: Vec<f32>| Tensor::<1>::from_data(TensorData::new(x, [theta.len()]), &device);
        let exact = to_vec(jvp(&t(theta.clone()), &t(v.clone()), &shapes, obs.clone()).into_data());
        let h = 1e-2f32;
        let at = |sign: f32| {
            let p: Vec<f32> = theta
                .iter()
                .zip(&v)
                .map(|(a, b)| a + sign * h * b)
                .collect();
            to_vec(forward_flat(&t(p), &shapes, obs.clone()).into_data())
        };
        let (plus, minus) = (at(1.0), at(-1.0));
        for k in 0..exact.len() {
            let fd = (plus[k] - minus[k]) / (2.0 * h);
            assert!((fd - exact[k]).abs() < 1e-3, "{k}: {fd} vs {}", exact[k]);
        }
    }

    #[test]
    fn conjugate_gradients_solve_a_small_spd_system() {
        let m = [[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]];
        let apply = |v: &[f64]| -> Vec<f64> {
            (0..3)
                .map(|i| (0..3).map(|j| m[i][j] * v[j]).sum())
                .collect()
        };
        let x = conjugate_gradients(apply, &[1.0, 2.0, 3.0], 10);
        let back = apply(&x);
        for (b, want) in back.iter().zip([1.0, 2.0, 3.0]) {
            assert!((b - want).abs() < 1e-8, "{back:?}");
        }
    }

    #[test]
    fn the_dual_picks_trpo_recovery_and_constrained_steps() {
        let delta = 0.01;
        // Far inside the constraint: the plain natural-gradient step of KL delta.
        let free = dual(4.0, 0.1, 1.0, -5.0, 1.0, delta);
        assert_eq!(free.case, 3);
        assert!((free.lambda - (4.0f64 / 0.02).sqrt()).abs() < 1e-9 && free.nu == 0.0);
        // Violated beyond what one trust-region step can repair: pure cost descent.
        let recover = dual(4.0, 0.1, 1.0, 5.0, 1.0, delta);
        assert_eq!(recover.case, 0);
        assert!((recover.nu - (0.02f64).sqrt()).abs() < 1e-6);
        let d = step_direction(&recover, &[1.0, 1.0], &[2.0, 0.0]);
        assert!(d[0] < 0.0 && d[1] == 0.0);
        // Slightly violated with a feasible step: the step satisfies the linear constraint
        // c + b.d <= 0 (here F = I, so x = g and p = b) and the trust region d.d/2 <= delta.
        let (g, b) = ([1.0, 0.0], [0.6, 0.8]);
        let (q, r, s) = (1.0, -0.6, 1.0);
        let c = 0.05;
        let sol = dual(q, r, s, c, 1.0, delta);
        assert_eq!(sol.case, 1);
        let step = step_direction(&sol, &g, &b);
        let lin = c + step[0] * b[0] + step[1] * b[1];
        let kl = 0.5 * (step[0] * step[0] + step[1] * step[1]);
        assert!(lin <= 1e-6, "constraint {lin}");
        assert!(kl <= delta * (1.0 + 1e-6), "trust region {kl}");
        // And it still improves the reward direction.
        assert!(step[0] * g[0] + step[1] * g[1] > 0.0);
    }

    #[test]
    fn the_fisher_product_is_the_softmax_fisher_information() {
        // F = mean_b J_b^T (diag(p_b) - p_b p_b^T) J_b, built column by column from the
        // forward-mode Jacobian, against the product the update uses.
        let device = Device::flex();
        let actor = tiny_actor(&device);
        let theta = flatten(&actor);
        let shapes = layer_shapes(&actor);
        let n = theta.len();
        let obs = tensor2(vec![0.3, -0.1, 0.7, -0.5, 0.2, 0.9], 2, 3, &device);
        let t = |x: Vec<f32>| Tensor::<1>::from_data(TensorData::new(x, [n]), &device);
        let logits = to_vec(forward_flat(&t(theta.clone()), &shapes, obs.clone()).into_data());
        let probs: Vec<Vec<f64>> = logits
            .chunks(3)
            .map(|row| {
                let z: f64 = row.iter().map(|&l| (l as f64).exp()).sum();
                row.iter().map(|&l| (l as f64).exp() / z).collect()
            })
            .collect();
        let jac: Vec<Vec<f32>> = (0..n)
            .map(|k| {
                let e: Vec<f32> = (0..n).map(|i| f32::from(i == k)).collect();
                to_vec(jvp(&t(theta.clone()), &t(e), &shapes, obs.clone()).into_data())
            })
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let v: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
        let mut want = vec![0.0; n];
        for (row, p) in probs.iter().enumerate() {
            let jv: Vec<f64> = (0..3)
                .map(|a| (0..n).map(|k| jac[k][row * 3 + a] as f64 * v[k]).sum())
                .collect();
            let pj: f64 = (0..3).map(|a| p[a] * jv[a]).sum();
            let u: Vec<f64> = (0..3).map(|a| p[a] * jv[a] - p[a] * pj).collect();
            for (k, w) in want.iter_mut().enumerate() {
                *w += (0..3)
                    .map(|a| jac[k][row * 3 + a] as f64 * u[a])
                    .sum::<f64>()
                    / 2.0;
            }
        }
        let train = device.clone().autodiff();
        let theta_inf = t(theta.clone());
        let theta_ad =
            Tensor::<1>::from_data(TensorData::new(theta.clone(), [n]), &train).require_grad();
        let flat_probs: Vec<f32> = probs.iter().flatten().map(|&p| p as f32).collect();
        let fisher = Fisher {
            theta: &theta_inf,
            theta_ad: &theta_ad,
            shapes: &shapes,
            obs_ad: Tensor::from_data(obs.clone().into_data(), &train),
            obs,
            probs: tensor2(flat_probs, 2, 3, &device),
            damping: 0.0,
        };
        let got = fisher.apply(&v);
        for k in 0..n {
            assert!(
                (got[k] - want[k]).abs() < 1e-4,
                "{k}: {} vs {}",
                got[k],
                want[k]
            );
        }
    }
}
