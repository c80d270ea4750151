//! Policy files and the trained policy as a simulator [`EgoPolicy`], so that every rollout,
//! shielded rollout and benchmark that runs the baselines runs it the same way.
//!
//! A policy file is safetensors weights of the [`ActorCritic`] with its [`PolicyMeta`] in the
//! header (key `wayguard.policy`), so it loads only into the network it was saved from.

use crate::config::ObservationKind;
use crate::net::{ActorCritic, NetConfig};
use crate::ppo::greedy_actions;
use crate::sim_env::{ACTIONS, policy_obs};
use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use wayguard_core::{Action, EgoParams};
use wayguard_sim::policy::EgoPolicy;
use wayguard_sim::{Observation, Town};

const META_KEY: &str = "wayguard.policy";

/// What a policy file says about its network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyMeta {
    /// `ppo` or `ppo-lag` (with or without the shield in training: see the run's config).
    pub algo: String,
    /// `vector`: the 50-number state of [`crate::sim_env`]; `vector-map`: the same and the
    /// navigation map's clearance rays ([`crate::sim_env::map_clearance`]); `raster`: the
    /// multi-input state of [`crate::raster`].
    pub observation: String,
    pub obs_dim: usize,
    pub actions: usize,
    pub net: NetConfig,
}

#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct PolicyFileError {
    pub path: String,
    pub message: String,
}

fn file_err(path: &Path, message: impl Into<String>) -> PolicyFileError {
    PolicyFileError {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Saves the network with its meta, atomically (burn-store writes a scratch file and renames).
pub fn save<M: Module>(net: &M, meta: &PolicyMeta, path: &Path) -> Result<(), PolicyFileError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e.to_string()))?;
    }
    let json = serde_json::to_string(meta).expect("meta serialises");
    let mut store = SafetensorsStore::from_file(path)
        .overwrite(true)
        .metadata(META_KEY, json);
    net.save_into(&mut store)
        .map_err(|e| file_err(path, format!("cannot write: {e}")))
}

pub fn read_meta(path: &Path) -> Result<PolicyMeta, PolicyFileError> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, format!("cannot read: {e}")))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| file_err(path, format!("not a safetensors file: {e}")))?;
    let text = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get(META_KEY))
        .ok_or_else(|| file_err(path, format!("not a wayguard policy: no `{META_KEY}`")))?;
    serde_json::from_str(text).map_err(|e| file_err(path, format!("bad `{META_KEY}`: {e}")))
}

/// Loads weights into `net`; every tensor must be present and used.
pub fn load_into(net: &mut ActorCritic, path: &Path) -> Result<(), PolicyFileError> {
    let mut store = SafetensorsStore::from_file(path).allow_partial(true);
    let r = net
        .load_from(&mut store)
        .map_err(|e| file_err(path, format!("cannot read: {e}")))?;
    if !r.missing.is_empty() || !r.unused.is_empty() || !r.errors.is_empty() {
        return Err(file_err(
            path,
            format!(
                "weights do not fit the network in its own header: missing {:?}, unused {:?}, errors {:?}",
                r.missing.iter().map(|(m, _)| m).collect::<Vec<_>>(),
                r.unused,
                r.errors.iter().map(|e| e.to_string()).collect::<Vec<_>>()
            ),
        ));
    }
    Ok(())
}

/// Loads a policy file for inference, with the observation its network reads.
pub fn load(
    path: &Path,
    device: &Device,
) -> Result<(ActorCritic, PolicyMeta, ObservationKind), PolicyFileError> {
    let meta = read_meta(path)?;
    let kind = observation_kind(&meta).map_err(|m| file_err(path, m))?;
    if meta.obs_dim != kind.dim()
        || meta.actions != 4
        || meta.net.raster.is_some() != (kind == ObservationKind::Raster)
    {
        return Err(file_err(
            path,
            format!(
                "observation `{}` with {} numbers, {} actions and raster CNN {:?}: expected {} numbers, 4 actions and a CNN exactly for `raster`",
                meta.observation,
                meta.obs_dim,
                meta.actions,
                meta.net.raster,
                kind.dim()
            ),
        ));
    }
    // The weights are overwritten by the file; the seed only fills the shapes.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut net = ActorCritic::new(meta.obs_dim, meta.actions, &meta.net, &mut rng, device);
    load_into(&mut net, path)?;
    Ok((net, meta, kind))
}

/// The observation a policy file's network reads.
pub fn observation_kind(meta: &PolicyMeta) -> Result<ObservationKind, String> {
    ObservationKind::from_name(&meta.observation).ok_or_else(|| {
        format!(
            "observation `{}`: known are `vector`, `vector-map` and `raster`",
            meta.observation
        )
    })
}

/// A trained policy acting greedily (the most likely action), as Stable-Baselines3 evaluates
/// with `deterministic=True`.
#[derive(Clone)]
pub struct LearnedPolicy {
    net: ActorCritic,
    params: EgoParams,
    previous: Action,
    device: Device,
    /// Whether the input carries the navigation map's clearance rays (`vector-map`).
    map: bool,
    /// The multi-input policy's raster for the next decision (`None` for a vector policy).
    raster: Option<Vec<f32>>,
}

impl LearnedPolicy {
    pub fn new(
        net: ActorCritic,
        observation: ObservationKind,
        params: EgoParams,
        device: Device,
    ) -> Self {
        Self {
            net,
            params,
            previous: Action::Stop,
            device,
            map: observation.reads_map(),
            raster: None,
        }
    }

    /// The network's input for an observation in `town`: the vector state (with the map's
    /// rays for `vector-map`), joined with the raster the rollout handed over for a
    /// multi-input policy.
    fn input(&self, obs: &Observation, town: &Town) -> Vec<f32> {
        let v = policy_obs(obs, self.previous, &self.params, self.map.then_some(town));
        if self.net.raster.is_none() {
            return v;
        }
        let raster = self
            .raster
            .as_ref()
            .expect("a rollout hands a raster policy its raster before each decision");
        crate::raster::join(&v, raster)
    }

    /// The action logits for an observation in `town`, in [`ACTIONS`] order (what the shield
    /// reads).
    pub fn logits(&self, obs: &Observation, town: &Town) -> [f64; 4] {
        let x = self.input(obs, town);
        let dim = x.len();
        let t = burn::tensor::Tensor::<2>::from_data(
            burn::tensor::TensorData::new(x, [1, dim]),
            &self.device,
        );
        let l = self
            .net
            .forward(t, false)
            .logits
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .expect("f32");
        [l[0] as f64, l[1] as f64, l[2] as f64, l[3] as f64]
    }
}

impl EgoPolicy for LearnedPolicy {
    fn name(&self) -> &'static str {
        "learned"
    }
    fn reset(&mut self, _seed: u64) {
        self.previous = Action::Stop;
    }
    fn act(&mut self, obs: &Observation, town: &Town) -> Action {
        let x = self.input(obs, town);
        let a = ACTIONS[greedy_actions(&self.net, &[x], &self.device)[0]];
        self.previous = a;
        a
    }
    fn logits(&mut self, obs: &Observation, town: &Town) -> Option<[f64; 4]> {
        Some(LearnedPolicy::logits(self, obs, town))
    }
    fn executed(&mut self, action: Action) {
        self.previous = action;
    }
    fn reads_raster(&self) -> bool {
        self.net.raster.is_some()
    }
    fn set_raster(&mut self, raster: Vec<f32>) {
        self.raster = Some(raster);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim_env::VECTOR_OBS_DIM;

    #[test]
    fn a_saved_policy_acts_the_same_after_loading_and_bad_files_are_named() {
        let device = Device::flex();
        let meta = PolicyMeta {
            algo: "ppo".into(),
            observation: "vector".into(),
            obs_dim: VECTOR_OBS_DIM,
            actions: 4,
            net: NetConfig::default(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let net = ActorCritic::new(VECTOR_OBS_DIM, 4, &meta.net, &mut rng, &device);
        let dir = std::env::temp_dir().join(format!("wayguard-policy-{}", std::process::id()));
        let path = dir.join("p.safetensors");
        save(&net, &meta, &path).unwrap();
        let (loaded, m, _) = load(&path, &device).unwrap();
        assert_eq!(m, meta);
        let obs: Vec<Vec<f32>> = (0..8)
            .map(|k| {
                (0..VECTOR_OBS_DIM)
                    .map(|i| ((i * 7 + k * 3) % 11) as f32 / 5.0 - 1.0)
                    .collect()
            })
            .collect();
        assert_eq!(
            greedy_actions(&net, &obs, &device),
            greedy_actions(&loaded, &obs, &device)
        );
        let junk = dir.join("junk.safetensors");
        std::fs::write(&junk, b"not a model").unwrap();
        let e = load(&junk, &device).unwrap_err().to_string();
        assert!(e.contains("junk.safetensors"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
