//! The actor-critic networks. The vector-state form follows Stable-Baselines3's `MlpPolicy`
//! and CleanRL's `ppo.py`: separate tanh MLPs (64, 64) for the actor, the reward critic and
//! (for the Lagrangian) the cost critic, orthogonal weights with gain sqrt(2) in the hidden
//! layers, 0.01 on the action logits and 1 on the values, zero biases (Engstrom et al. 2020,
//! "Implementation matters").
//!
//! The multi-input form (observation `raster`, [`crate::raster`]) follows Stable-Baselines3's
//! `MultiInputPolicy`: one features extractor shared by the three heads, a small CNN over the
//! raster (NatureCNN's pattern, Mnih et al. 2015: strided convolutions with ReLU, flattened,
//! then a ReLU linear layer; orthogonal gain sqrt(2), as CleanRL's Atari PPO) whose features
//! are concatenated with the vector state, then the same tanh MLP heads. Three stride-2 3x3
//! convolutions take the 35 x 35 raster to 5 x 5, i.e. 1 m cells that each see about 3 m.
//!
//! Initialisation draws from a ChaCha generator seeded by the caller, not from burn's device
//! generator, so that a network is a pure function of its seed whatever else runs at the same
//! time.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::{relu, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetConfig {
    /// Hidden layer widths of each MLP (SB3 and CleanRL: 64, 64).
    #[serde(default = "d_hidden")]
    pub hidden: Vec<usize>,
    /// The raster's CNN, for the multi-input observation (`observation = "raster"`); absent
    /// for the vector state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub raster: Option<RasterNetConfig>,
}

fn d_hidden() -> Vec<usize> {
    vec![64, 64]
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            hidden: d_hidden(),
            raster: None,
        }
    }
}

/// The raster features extractor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RasterNetConfig {
    /// Output channels of each 3x3 stride-2 convolution.
    #[serde(default = "d_conv_channels")]
    pub channels: Vec<usize>,
    /// Width of the linear layer after them (the raster's features).
    #[serde(default = "d_features")]
    pub features: usize,
}

fn d_conv_channels() -> Vec<usize> {
    vec![16, 32, 32]
}
fn d_features() -> usize {
    128
}

impl Default for RasterNetConfig {
    fn default() -> Self {
        Self {
            channels: d_conv_channels(),
            features: d_features(),
        }
    }
}

impl RasterNetConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.channels.is_empty() || self.channels.contains(&0) || self.features == 0 {
            return Err(format!(
                "ppo.net.raster: channels must be a non-empty list of positive widths and features positive, got {:?} and {}",
                self.channels, self.features
            ));
        }
        Ok(())
    }
}

/// A standard normal draw (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A `rows` x `cols` matrix with orthonormal rows or columns (whichever are fewer), times
/// `gain`: PyTorch's `nn.init.orthogonal_` (Saxe et al. 2014), by Gram-Schmidt on a Gaussian
/// matrix, which gives the QR factor with a positive diagonal, as PyTorch's sign correction
/// does. Row-major.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let (tall, short) = (rows.max(cols), rows.min(cols));
    // `short` vectors of length `tall`, orthonormalised.
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(short);
    while q.len() < short {
        let mut v: Vec<f64> = (0..tall).map(|_| normal(rng)).collect();
        for u in &q {
            let d: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= d * b);
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-8 {
            v.iter_mut().for_each(|a| *a /= norm);
            q.push(v);
        }
    }
    let mut out = vec![0.0; rows * cols];
    for (i, u) in q.iter().enumerate() {
        for (j, &x) in u.iter().enumerate() {
            // Orthonormal rows when rows <= cols, orthonormal columns otherwise.
            let (r, c) = if rows <= cols { (i, j) } else { (j, i) };
            out[r * cols + c] = gain * x;
        }
    }
    out
}

/// A linear layer `input -> output` with orthogonal weights of `gain` and zero bias.
fn linear(input: usize, output: usize, gain: f64, rng: &mut ChaCha8Rng, device: &Device) -> Linear {
    let mut layer = LinearConfig::new(input, output).init(device);
    // PyTorch's weight is [output, input]; burn's is [input, output]: transpose.
    let w = orthogonal(output, input, gain, rng);
    let mut t = vec![0.0f32; input * output];
    for o in 0..output {
        for i in 0..input {
            t[i * output + o] = w[o * input + i] as f32;
        }
    }
    layer.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(t, [input, output]),
        device,
    ));
    layer.bias = Some(Param::from_tensor(Tensor::zeros([output], device)));
    layer
}

/// A 3x3 stride-2 convolution (padding 1) with orthogonal weights of `gain` (PyTorch's
/// `orthogonal_` on the weight viewed as [out, in * 3 * 3]) and zero bias.
fn conv(input: usize, output: usize, gain: f64, rng: &mut ChaCha8Rng, device: &Device) -> Conv2d {
    let mut layer = Conv2dConfig::new([input, output], [3, 3])
        .with_stride([2, 2])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(device);
    let w: Vec<f32> = orthogonal(output, input * 9, gain, rng)
        .into_iter()
        .map(|v| v as f32)
        .collect();
    layer.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(w, [output, input, 3, 3]),
        device,
    ));
    layer.bias = Some(Param::from_tensor(Tensor::zeros([output], device)));
    layer
}

/// The raster's CNN: strided convolutions with ReLU, flattened, a ReLU linear layer.
#[derive(Module, Debug)]
pub struct RasterEncoder {
    pub convs: Vec<Conv2d>,
    pub linear: Linear,
    #[module(skip)]
    pub shape: [usize; 3],
}

impl RasterEncoder {
    fn new(
        shape: [usize; 3],
        config: &RasterNetConfig,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let [mut c, mut h, mut w] = shape;
        let mut convs = Vec::with_capacity(config.channels.len());
        for &out in &config.channels {
            convs.push(conv(c, out, 2f64.sqrt(), rng, device));
            (c, h, w) = (out, h.div_ceil(2), w.div_ceil(2));
        }
        Self {
            convs,
            linear: linear(c * h * w, config.features, 2f64.sqrt(), rng, device),
            shape,
        }
    }

    /// Features [B, F] of rasters [B, C * H * W] (flattened row-major).
    pub fn forward(&self, raster: Tensor<2>) -> Tensor<2> {
        let [b, _] = raster.dims();
        let [c, h, w] = self.shape;
        let mut x = raster.reshape([b, c, h, w]);
        for layer in &self.convs {
            x = relu(layer.forward(x));
        }
        let [_, c, h, w] = x.dims();
        relu(self.linear.forward(x.reshape([b, c * h * w])))
    }
}

/// Tanh MLP; no activation after the last layer.
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

impl Mlp {
    fn new(
        input: usize,
        hidden: &[usize],
        output: usize,
        out_gain: f64,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let mut layers = Vec::with_capacity(hidden.len() + 1);
        let mut width = input;
        for &h in hidden {
            layers.push(linear(width, h, 2f64.sqrt(), rng, device));
            width = h;
        }
        layers.push(linear(width, output, out_gain, rng, device));
        Self { layers }
    }

    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(x);
            if i < last {
                x = tanh(x);
            }
        }
        x
    }
}

/// Actor, reward critic and cost critic over a vector observation, or over the raster
/// features and the vector state of a multi-input one.
#[derive(Module, Debug)]
pub struct ActorCritic {
    pub raster: Option<RasterEncoder>,
    pub actor: Mlp,
    pub critic: Mlp,
    pub cost_critic: Mlp,
}

/// What the network says about a batch of observations.
pub struct Heads {
    /// [B, A] action logits.
    pub logits: Tensor<2>,
    /// [B] reward value.
    pub value: Tensor<1>,
    /// [B] cost value, when asked for. A head whose output no loss reads must not be run in
    /// training: burn's autodiff keeps the graph of every tracked tensor until a backward
    /// pass consumes it, and PPO's unread cost head made each update slower than the last.
    pub cost_value: Option<Tensor<1>>,
}

impl ActorCritic {
    pub fn new(
        obs_dim: usize,
        actions: usize,
        config: &NetConfig,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let h = &config.hidden;
        // A multi-input observation is [vector | raster]; the heads read the vector state and
        // the raster's features.
        let raster = config.raster.as_ref().map(|r| {
            let shape = crate::raster::RASTER_SHAPE;
            assert!(
                obs_dim > shape.iter().product::<usize>(),
                "a raster observation has more than {} numbers, got {obs_dim}",
                shape.iter().product::<usize>()
            );
            RasterEncoder::new(shape, r, rng, device)
        });
        let head_input = match (&raster, &config.raster) {
            (Some(_), Some(r)) => {
                obs_dim - crate::raster::RASTER_SHAPE.iter().product::<usize>() + r.features
            }
            _ => obs_dim,
        };
        Self {
            raster,
            actor: Mlp::new(head_input, h, actions, 0.01, rng, device),
            critic: Mlp::new(head_input, h, 1, 1.0, rng, device),
            cost_critic: Mlp::new(head_input, h, 1, 1.0, rng, device),
        }
    }

    pub fn forward(&self, obs: Tensor<2>, with_cost: bool) -> Heads {
        let [b, dim] = obs.dims();
        let obs = match &self.raster {
            Some(encoder) => {
                let pixels: usize = encoder.shape.iter().product();
                let vector = obs.clone().narrow(1, 0, dim - pixels);
                let features = encoder.forward(obs.narrow(1, dim - pixels, pixels));
                Tensor::cat(vec![vector, features], 1)
            }
            None => obs,
        };
        Heads {
            logits: self.actor.forward(obs.clone()),
            value: self.critic.forward(obs.clone()).reshape([b]),
            // The cost critic reads the shared features detached: its targets are undiscounted
            // episode costs in the hundreds (`ppo.cost_gamma`), so its loss would rewrite the
            // features the actor reads. Measured: fine-tuning the raster PPO policy with
            // PPO-Lagrangian, the untrained cost critic's first update moved the policy by a
            // KL of 0.42 and success fell from 70-80 % to 0-50 % within ten updates
            // (results/policy-runs/raster-ppo-lag-shared-cost). OmniSafe keeps the cost critic
            // a separate network for the same reason; the vector state's critics are
            // separate MLPs, so there this changes nothing.
            cost_value: with_cost.then(|| self.cost_critic.forward(obs.detach()).reshape([b])),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn orthogonal_matrices_are_orthogonal_in_both_shapes() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for (rows, cols) in [(3, 5), (5, 3), (4, 4)] {
            let w = orthogonal(rows, cols, 2.0, &mut rng);
            let (n, len) = (rows.min(cols), rows.max(cols));
            let vec = |k: usize| -> Vec<f64> {
                (0..len)
                    .map(|j| {
                        if rows <= cols {
                            w[k * cols + j]
                        } else {
                            w[j * cols + k]
                        }
                    })
                    .collect()
            };
            for a in 0..n {
                for b in 0..n {
                    let d: f64 = vec(a).iter().zip(vec(b)).map(|(x, y)| x * y).sum();
                    let want = if a == b { 4.0 } else { 0.0 };
                    assert!((d - want).abs() < 1e-9, "{rows}x{cols}: {d}");
                }
            }
        }
    }

    #[test]
    fn the_network_is_a_function_of_its_seed() {
        let device = Device::flex();
        let make = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            ActorCritic::new(4, 2, &NetConfig::default(), &mut rng, &device)
        };
        let x = Tensor::<2>::from_data(
            TensorData::new(vec![0.1f32, -0.2, 0.3, 0.4], [1, 4]),
            &device,
        );
        let out = |n: &ActorCritic| n.forward(x.clone(), false).logits.into_data();
        assert_eq!(out(&make(1)), out(&make(1)));
        assert_ne!(out(&make(1)), out(&make(2)));
    }

    /// The cost critic's loss trains the cost head alone; the reward critic's also reaches the
    /// shared raster features (as in PPO, where the trunk learnt with it).
    #[test]
    fn only_the_reward_critic_trains_the_shared_features() {
        use crate::raster::RASTER_OBS_DIM;
        let device = Device::flex().autodiff();
        let config = NetConfig {
            raster: Some(RasterNetConfig::default()),
            ..NetConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let net = ActorCritic::new(RASTER_OBS_DIM, 4, &config, &mut rng, &device);
        let obs: Vec<f32> = (0..2 * RASTER_OBS_DIM)
            .map(|i| ((i * 7) % 11) as f32 / 11.0)
            .collect();
        let x = Tensor::<2>::from_data(TensorData::new(obs, [2, RASTER_OBS_DIM]), &device);
        let encoder = net.raster.as_ref().expect("a raster network");
        let grad_sum = |grad: Option<Tensor<2>>| grad.map(|g| g.abs().sum().into_scalar::<f32>());
        let cost = net.forward(x.clone(), true).cost_value.expect("asked for");
        let grads = cost.sum().backward();
        let head = grad_sum(net.cost_critic.layers[0].weight.val().grad(&grads));
        assert!(head.is_some_and(|g| g > 0.0), "the cost head did not learn");
        let features = grad_sum(encoder.linear.weight.val().grad(&grads));
        assert!(
            features.is_none_or(|g| g == 0.0),
            "the cost critic reached the shared features"
        );
        let grads = net.forward(x, false).value.sum().backward();
        let feature_grad = grad_sum(encoder.linear.weight.val().grad(&grads));
        assert!(feature_grad.is_some_and(|g| g > 0.0));
    }

    /// The multi-input network reads both parts of `[vector | raster]`: changing either
    /// changes the logits, and every head has one output per observation.
    #[test]
    fn the_multi_input_network_reads_the_vector_and_the_raster() {
        use crate::raster::{RASTER_OBS_DIM, RASTER_VECTOR_DIM};
        let device = Device::flex();
        let config = NetConfig {
            raster: Some(RasterNetConfig::default()),
            ..NetConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let net = ActorCritic::new(RASTER_OBS_DIM, 4, &config, &mut rng, &device);
        let base: Vec<f32> = (0..RASTER_OBS_DIM)
            .map(|i| ((i * 13) % 7) as f32 / 7.0)
            .collect();
        let mut vector_changed = base.clone();
        vector_changed[2] += 1.0;
        let mut raster_changed = base.clone();
        for v in &mut raster_changed[RASTER_VECTOR_DIM..RASTER_VECTOR_DIM + 200] {
            *v = 1.0 - *v;
        }
        let batch: Vec<f32> = [base, vector_changed, raster_changed].concat();
        let x = Tensor::<2>::from_data(TensorData::new(batch, [3, RASTER_OBS_DIM]), &device);
        let heads = net.forward(x, true);
        assert_eq!(heads.logits.dims(), [3, 4]);
        assert_eq!(heads.value.dims(), [3]);
        assert_eq!(heads.cost_value.expect("asked for").dims(), [3]);
        let l = heads.logits.into_data().try_to_vec::<f32>().unwrap();
        let (a, b, c) = (&l[0..4], &l[4..8], &l[8..12]);
        assert!(
            a.iter().zip(b).any(|(x, y)| x != y),
            "the vector is ignored"
        );
        assert!(
            a.iter().zip(c).any(|(x, y)| x != y),
            "the raster is ignored"
        );
    }
}
