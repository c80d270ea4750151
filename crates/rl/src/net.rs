//! The actor-critic networks. The vector-state form follows Stable-Baselines3's `MlpPolicy`
//! and CleanRL's `ppo.py`: separate tanh MLPs (64, 64) for the actor, the reward critic and
//! (for the Lagrangian) the cost critic, orthogonal weights with gain sqrt(2) in the hidden
//! layers, 0.01 on the action logits and 1 on the values, zero biases (Engstrom et al. 2020,
//! "Implementation matters").
//!
//! Initialisation draws from a ChaCha generator seeded by the caller, not from burn's device
//! generator, so that a network is a pure function of its seed whatever else runs at the same
//! time.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::tanh;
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
}

fn d_hidden() -> Vec<usize> {
    vec![64, 64]
}

impl Default for NetConfig {
    fn default() -> Self {
        Self { hidden: d_hidden() }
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

/// Actor, reward critic and cost critic over a vector observation.
#[derive(Module, Debug)]
pub struct ActorCritic {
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
        Self {
            actor: Mlp::new(obs_dim, h, actions, 0.01, rng, device),
            critic: Mlp::new(obs_dim, h, 1, 1.0, rng, device),
            cost_critic: Mlp::new(obs_dim, h, 1, 1.0, rng, device),
        }
    }

    pub fn forward(&self, obs: Tensor<2>, with_cost: bool) -> Heads {
        let [b, _] = obs.dims();
        Heads {
            logits: self.actor.forward(obs.clone()),
            value: self.critic.forward(obs.clone()).reshape([b]),
            cost_value: with_cost.then(|| self.cost_critic.forward(obs).reshape([b])),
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
}
