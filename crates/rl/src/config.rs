//! The policy trainer's config file (`configs/policy.toml`): the run's seed, scenario,
//! checkpoint cadence and the PPO hyper-parameters ([`PpoConfig`]); unknown fields are
//! rejected and errors name the file and the field.

use crate::RlError;
use crate::ppo::{CpoConfig, PpoConfig};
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
    /// What the policy observes: `vector` (the 50-number state, `sim_env`), `vector-map` (the
    /// same and the navigation map's 8 clearance rays, `sim_env::map_clearance`) or `raster`
    /// (the multi-input state: a top-down raster of the oracle's danger field and a 10-number
    /// vector, `raster`; its CNN is `ppo.net.raster`, SB3-like defaults when absent).
    #[serde(default)]
    pub observation: ObservationKind,
    pub ppo: PpoConfig,
    /// The shield in the loop (`train policy --shield on`).
    #[serde(default)]
    pub shield: ShieldInLoop,
    /// CPO's settings (`train policy --algo cpo` moves them into `ppo.cpo`; PPO and
    /// PPO-Lagrangian ignore them).
    #[serde(default)]
    pub cpo: Option<CpoConfig>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObservationKind {
    #[default]
    Vector,
    VectorMap,
    Raster,
}

impl ObservationKind {
    pub const ALL: [Self; 3] = [Self::Vector, Self::VectorMap, Self::Raster];

    pub fn name(self) -> &'static str {
        match self {
            Self::Vector => "vector",
            Self::VectorMap => "vector-map",
            Self::Raster => "raster",
        }
    }

    /// The kind a policy file's `observation` names.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Numbers in one observation.
    pub fn dim(self) -> usize {
        match self {
            Self::Vector => crate::sim_env::VECTOR_OBS_DIM,
            Self::VectorMap => crate::sim_env::VECTOR_MAP_OBS_DIM,
            Self::Raster => crate::raster::RASTER_OBS_DIM,
        }
    }

    /// Whether the vector part carries the navigation map's clearance rays.
    pub fn reads_map(self) -> bool {
        self == Self::VectorMap
    }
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
        let mut cfg: Self = wayguard_core::config::deserialize(text)
            .map_err(|message| RlError::Config(format!("{p}: {message}")))?;
        cfg.set_observation(cfg.observation)
            .map_err(|m| RlError::Config(format!("{p}: {m}")))?;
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

impl PolicyTrainConfig {
    /// Chooses the observation (`train policy --observation` overrides the file's): the raster
    /// needs the CNN (SB3-like defaults when `ppo.net.raster` is absent), the vector refuses
    /// one.
    pub fn set_observation(&mut self, kind: ObservationKind) -> Result<(), String> {
        self.observation = kind;
        match (kind, &self.ppo.net.raster) {
            (ObservationKind::Raster, None) => {
                self.ppo.net.raster = Some(crate::net::RasterNetConfig::default());
            }
            (ObservationKind::Vector | ObservationKind::VectorMap, Some(_)) => {
                return Err("field `ppo.net.raster` needs `observation = \"raster\"`".into());
            }
            _ => {}
        }
        self.ppo.validate()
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
        let raster = text.replace("observation = \"vector\"", "observation = \"raster\"");
        let c = PolicyTrainConfig::from_toml(path, &raster).unwrap();
        assert_eq!(c.observation, ObservationKind::Raster);
        assert!(c.ppo.net.raster.is_some(), "the CNN's defaults fill in");
        let map = text.replace("observation = \"vector\"", "observation = \"vector-map\"");
        let c = PolicyTrainConfig::from_toml(path, &map).unwrap();
        assert_eq!(c.observation, ObservationKind::VectorMap);
        assert_eq!(c.observation.dim(), 58);
        assert!(c.ppo.net.raster.is_none());
        let bad = text.replace("[ppo.net]", "[ppo.net.raster]\n[ppo.net]");
        let e = PolicyTrainConfig::from_toml(path, &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("observation"), "{e}");
    }
}
