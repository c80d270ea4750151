//! The policy trainer's config file (`configs/policy.toml`): the run's seed, scenario,
//! checkpoint cadence and the PPO hyper-parameters ([`PpoConfig`]); unknown fields are
//! rejected and errors name the file and the field.

use crate::RlError;
use crate::ppo::PpoConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyTrainConfig {
    /// Seeds the network's initialisation, every sampling and shuffling draw, and the
    /// training episodes (a stream no evaluation uses: see `sim_env`).
    pub seed: u64,
    /// Scenario preset the episodes are drawn from (`wayguard sim scenarios`).
    pub scenario: String,
    /// Updates between checkpoints.
    pub checkpoint_every: u64,
    pub ppo: PpoConfig,
    /// The shield in the loop (`train policy --shield on`).
    #[serde(default)]
    pub shield: ShieldInLoop,
    /// CPO's settings (`train policy --algo cpo` moves them into `ppo.cpo`; PPO and
    /// PPO-Lagrangian ignore them).
    #[serde(default)]
    pub cpo: Option<crate::cpo::CpoConfig>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShieldInLoop {
    /// Shield preset (`configs/shield.toml` presets: `spec` or `tuned`).
    #[serde(default = "d_preset")]
    pub preset: String,
    /// Safety cost added to a decision whose action the shield changed.
    #[serde(default = "d_override_cost")]
    pub override_cost: f64,
}

fn d_preset() -> String {
    "tuned".into()
}
fn d_override_cost() -> f64 {
    1.0
}

impl Default for ShieldInLoop {
    fn default() -> Self {
        Self {
            preset: d_preset(),
            override_cost: d_override_cost(),
        }
    }
}

impl PolicyTrainConfig {
    pub fn from_toml(path: &Path, text: &str) -> Result<Self, RlError> {
        let p = path.display().to_string();
        let de = toml::Deserializer::parse(text)
            .map_err(|e| RlError::Config(format!("{p}: TOML syntax error: {e}")))?;
        let cfg: Self = serde_path_to_error::deserialize(de)
            .map_err(|e| RlError::Config(format!("{p}: field `{}`: {}", e.path(), e.inner())))?;
        if cfg.checkpoint_every == 0 {
            return Err(RlError::Config(format!(
                "{p}: field `checkpoint_every` must be at least 1"
            )));
        }
        if !(cfg.shield.override_cost.is_finite() && cfg.shield.override_cost >= 0.0) {
            return Err(RlError::Config(format!(
                "{p}: field `shield.override_cost` must be finite and >= 0, got {}",
                cfg.shield.override_cost
            )));
        }
        if let Some(cpo) = &cfg.cpo {
            cpo.validate()
                .map_err(|m| RlError::Config(format!("{p}: {}", m.replace("ppo.cpo", "cpo"))))?;
        }
        cfg.ppo
            .validate()
            .map_err(|m| RlError::Config(format!("{p}: {m}")))?;
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_config_parses_and_errors_name_the_field() {
        let path = Path::new("configs/policy.toml");
        let text = include_str!("../../../configs/policy.toml");
        let c = PolicyTrainConfig::from_toml(path, text).unwrap();
        assert!(c.ppo.lagrangian.is_some());
        let bad = text.replace("epochs = 10", "epochs = 10\nepoch = 3");
        let e = PolicyTrainConfig::from_toml(path, &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("policy.toml") && e.contains("epoch"), "{e}");
        let bad = text.replace("gamma = 0.99", "gamma = 1.5");
        let e = PolicyTrainConfig::from_toml(path, &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("gamma"), "{e}");
    }
}
