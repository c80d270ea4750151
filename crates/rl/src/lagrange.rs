//! The Lagrange multiplier of PPO-Lagrangian, as OmniSafe's `Lagrange` (Ray et al. 2019's
//! PPO-Lag; OmniSafe's defaults): lambda starts at 0.001 and descends the loss
//! `-lambda (J_c - d)` with Adam at learning rate 0.035, then is projected onto lambda >= 0.
//! The gradient is `-(J_c - d)`: lambda rises while the mean episode cost J_c exceeds the limit
//! d and falls (to 0 at most) while it does not.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LagrangeConfig {
    /// The constraint d on the mean episode cost.
    pub cost_limit: f64,
    /// OmniSafe: 0.001.
    #[serde(default = "d_init")]
    pub lambda_init: f64,
    /// Adam's learning rate for lambda (OmniSafe: 0.035).
    #[serde(default = "d_lr")]
    pub lambda_lr: f64,
}

fn d_init() -> f64 {
    0.001
}
fn d_lr() -> f64 {
    0.035
}

/// Lambda and the state of its Adam optimiser (PyTorch's defaults: betas 0.9, 0.999, eps
/// 1e-8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lagrange {
    pub lambda: f64,
    m: f64,
    v: f64,
    t: u32,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const ADAM_EPS: f64 = 1e-8;

impl Lagrange {
    pub fn new(config: &LagrangeConfig) -> Self {
        Self {
            lambda: config.lambda_init.max(0.0),
            m: 0.0,
            v: 0.0,
            t: 0,
        }
    }

    /// One dual-ascent step on the mean episode cost of the last rollout.
    pub fn update(&mut self, mean_episode_cost: f64, config: &LagrangeConfig) {
        let grad = -(mean_episode_cost - config.cost_limit);
        self.t += 1;
        self.m = BETA1 * self.m + (1.0 - BETA1) * grad;
        self.v = BETA2 * self.v + (1.0 - BETA2) * grad * grad;
        let m_hat = self.m / (1.0 - BETA1.powi(self.t as i32));
        let v_hat = self.v / (1.0 - BETA2.powi(self.t as i32));
        self.lambda -= config.lambda_lr * m_hat / (v_hat.sqrt() + ADAM_EPS);
        self.lambda = self.lambda.max(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> LagrangeConfig {
        LagrangeConfig {
            cost_limit: 5.0,
            lambda_init: d_init(),
            lambda_lr: d_lr(),
        }
    }

    #[test]
    fn lambda_rises_over_the_limit_and_falls_to_zero_under_it() {
        let c = config();
        let mut l = Lagrange::new(&c);
        for _ in 0..20 {
            let before = l.lambda;
            l.update(9.0, &c);
            assert!(l.lambda > before);
        }
        // Adam's first steps move by about the learning rate whatever the gradient's size.
        assert!(
            (l.lambda - (0.001 + 20.0 * 0.035)).abs() < 0.01,
            "{}",
            l.lambda
        );
        for _ in 0..200 {
            l.update(1.0, &c);
            assert!(l.lambda >= 0.0);
        }
        assert_eq!(l.lambda, 0.0);
    }
}
