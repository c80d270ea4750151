//! Runs episodes of a policy in a scenario and summarises them.
//!
//! Episode `e` of a run with seed `K` uses the environment seed `derive_seed(K, 0, e)` and the
//! policy seed `derive_seed(K, 1, e)`, so every episode is a pure function of (config, K, e):
//! the summary is identical whatever the number of threads.

use crate::stats::{MeanCi, RatePerKm, Z95, mean_ci, rate_per_km, wilson_interval};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use wayguard_core::{Action, EgoParams};
use wayguard_sim::episode::{EpisodeStats, Outcome};
use wayguard_sim::policy::{EgoPolicy, baseline};
use wayguard_sim::{Env, Scenario, SimError, derive_seed};

#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("unknown policy `{0}`; known policies: {known}, or a trained policy file (*.safetensors)", known = wayguard_sim::policy::BASELINES.join(", "))]
    UnknownPolicy(String),
    #[error(transparent)]
    PolicyFile(#[from] wayguard_rl::policy::PolicyFileError),
    /// The multi-input policy's raster could not be made.
    #[error("raster observation: {0}")]
    Raster(String),
    /// The head camera's mount could not be projected.
    #[error("camera mount: {0}")]
    Camera(String),
}

/// The policy a rollout runs: a simulator baseline by name, or a trained policy file.
pub enum PolicySource {
    Baseline(String),
    Learned {
        path: String,
        /// Boxed: the network is much larger than a baseline's name.
        net: Box<wayguard_rl::net::ActorCritic>,
        observation: wayguard_rl::config::ObservationKind,
    },
}

impl PolicySource {
    /// A baseline name, or a path ending in `.safetensors` (a `wayguard train policy` file;
    /// a leading `~/` is the home directory).
    pub fn parse(text: &str) -> Result<Self, RolloutError> {
        if text.ends_with(".safetensors") {
            let path = wayguard_core::run::expand_home(std::path::Path::new(text));
            let (net, _, observation) = wayguard_rl::policy::load(&path, &burn_device())?;
            return Ok(Self::Learned {
                path: text.to_owned(),
                net: Box::new(net),
                observation,
            });
        }
        if !wayguard_sim::policy::BASELINES.contains(&text) {
            return Err(RolloutError::UnknownPolicy(text.to_owned()));
        }
        Ok(Self::Baseline(text.to_owned()))
    }

    /// Whether the policy reads the multi-input raster (a rollout must hand it over).
    pub fn reads_raster(&self) -> bool {
        matches!(self, PolicySource::Learned { net, .. } if net.raster.is_some())
    }

    pub fn name(&self) -> &str {
        match self {
            PolicySource::Baseline(n) => n,
            PolicySource::Learned { path, .. } => path,
        }
    }

    /// A fresh policy for a person of `params`.
    pub fn make(&self, params: EgoParams) -> Box<dyn EgoPolicy> {
        match self {
            PolicySource::Baseline(n) => baseline(n, params, 0).expect("checked by parse"),
            PolicySource::Learned {
                net, observation, ..
            } => Box::new(wayguard_rl::LearnedPolicy::new(
                (**net).clone(),
                *observation,
                params,
                burn_device(),
            )),
        }
    }
}

/// The CPU device a trained policy runs on.
fn burn_device() -> wayguard_vision::Device {
    wayguard_vision::Device::flex()
}

/// What the policy did, decision by decision, over one episode: the reference's table 5.4
/// action distribution, risky actions and inference time per step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionLog {
    /// Executed actions in [`Action::ALL`] order (FORWARD, LEFT, RIGHT, STOP).
    pub actions: [u32; 4],
    /// Decisions whose step incurred a safety cost (a collision, curb encroachment, a red
    /// crossing or unsafe proximity: the constraint's cost events).
    pub risky: u32,
    /// Wall time spent choosing (the policy's forward pass or planner), seconds.
    pub policy_s: f64,
}

impl DecisionLog {
    pub fn record(&mut self, executed: Action, cost: f64, policy_s: f64) {
        self.actions[executed.index()] += 1;
        self.risky += u32::from(cost > 0.0);
        self.policy_s += policy_s;
    }

    pub fn decisions(&self) -> u32 {
        self.actions.iter().sum()
    }
}

/// Runs one episode to its end and returns its statistics and decision log.
pub fn run_episode(
    env: &mut Env,
    policy: &mut dyn EgoPolicy,
    seed: u64,
    policy_seed: u64,
) -> Result<(EpisodeStats, DecisionLog), RolloutError> {
    let mut obs = env.reset(seed)?;
    policy.reset(policy_seed);
    let mut log = DecisionLog::default();
    let mut raster = if policy.reads_raster() {
        Some(RasterOracle::new().map_err(RolloutError::Raster)?)
    } else {
        None
    };
    loop {
        if let Some(r) = raster.as_mut() {
            policy.set_raster(r.next(env)?);
        }
        let t = std::time::Instant::now();
        let action = policy.act(&obs, env.town());
        let policy_s = t.elapsed().as_secs_f64();
        let step = env.step(action);
        log.record(action, step.cost, policy_s);
        obs = step.obs;
        if step.terminated || step.truncated {
            return Ok((env.stats().clone(), log));
        }
    }
}

/// The multi-input policy's rasters from the simulator's exact futures (privileged), one
/// episode's worth: the field geometry is the `tuned` shield preset's, the one `train policy`
/// uses by default.
pub struct RasterOracle {
    renderers: wayguard_render::RendererCache,
    appearance: wayguard_render::shade::Appearance,
    previous_pose: Option<wayguard_core::Pose>,
    tracker: wayguard_rl::raster::RasterTracker,
}

impl RasterOracle {
    pub fn new() -> Result<Self, String> {
        let field = wayguard_shield::ShieldConfig::preset("tuned")
            .map_err(|e| e.to_string())?
            .field;
        Ok(Self {
            renderers: Default::default(),
            appearance: wayguard_render::shade::Appearance::draw(0),
            previous_pose: None,
            tracker: wayguard_rl::raster::RasterTracker::new(field)?,
        })
    }

    /// The raster of `env`'s current state.
    pub fn next(&mut self, env: &Env) -> Result<Vec<f32>, RolloutError> {
        let inputs = wayguard_rl::oracle_env::oracle_inputs(
            env,
            &mut self.renderers,
            &self.appearance,
            &mut self.previous_pose,
        )
        .map_err(|e| RolloutError::Raster(e.to_string()))?;
        self.from_masks(
            &inputs.oracle.forecast,
            &inputs.oracle.scene,
            &inputs.oracle.mount,
            inputs.motion,
        )
    }

    /// The raster of masks the caller already has (the shielded rollout's).
    pub fn from_masks(
        &mut self,
        forecast: &dyn wayguard_shield::DangerForecast,
        scene: &wayguard_shield::StaticMasks,
        mount: &wayguard_shield::CameraMount,
        motion: Option<wayguard_core::Pose>,
    ) -> Result<Vec<f32>, RolloutError> {
        self.tracker
            .next(forecast, scene, mount, motion)
            .map_err(|e| RolloutError::Raster(e.to_string()))
    }
}

fn ego_params(scenario: &Scenario) -> EgoParams {
    let c = &scenario.variants[0];
    EgoParams::new(&c.ego, c.timing.decision_s)
}

/// Runs `episodes` episodes of a policy in parallel; `on_done` is called once per finished
/// episode (for progress bars).
pub fn run_policy(
    scenario: &Scenario,
    policy: &PolicySource,
    episodes: usize,
    seed: u64,
    on_done: impl Fn() + Sync,
) -> Result<Vec<EpisodeStats>, RolloutError> {
    Ok(
        run_policy_logged(scenario, policy, episodes, seed, on_done)?
            .into_iter()
            .map(|(stats, _)| stats)
            .collect(),
    )
}

/// [`run_policy`] with each episode's [`DecisionLog`].
pub fn run_policy_logged(
    scenario: &Scenario,
    policy: &PolicySource,
    episodes: usize,
    seed: u64,
    on_done: impl Fn() + Sync,
) -> Result<Vec<(EpisodeStats, DecisionLog)>, RolloutError> {
    let params = ego_params(scenario);
    Env::new(scenario.clone())?;
    (0..episodes)
        .into_par_iter()
        .map_init(
            || {
                let env = Env::new(scenario.clone()).expect("checked above");
                (env, policy.make(params))
            },
            |(env, pol), e| {
                let stats = run_episode(
                    env,
                    pol.as_mut(),
                    derive_seed(seed, 0, e as u64),
                    derive_seed(seed, 1, e as u64),
                );
                on_done();
                stats
            },
        )
        .collect()
}

/// Mean number of decisions per episode in which a cost component was on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CostPerEpisode {
    pub collision: f64,
    pub curb_encroachment: f64,
    pub red_crossing: f64,
    pub unsafe_proximity: f64,
    pub total: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutSummary {
    pub scenario: String,
    pub policy: String,
    pub episodes: usize,
    pub seed: u64,
    pub success_rate: f64,
    pub success_rate_ci95: (f64, f64),
    pub timeout_rate: f64,
    pub collisions_per_episode: MeanCi,
    pub collision_episode_rate: f64,
    pub collision_episode_rate_ci95: (f64, f64),
    pub vehicle_collision_episode_rate: f64,
    pub vehicle_collision_episode_rate_ci95: (f64, f64),
    pub mean_episode_length: f64,
    pub mean_episode_length_s: f64,
    pub mean_reward: f64,
    pub cost: CostPerEpisode,
    pub km_walked: f64,
    /// TTC conflicts against any road user (walkers included) per km walked.
    pub ttc_conflicts_per_km: f64,
    pub ttc_conflicts_per_km_upper95: f64,
    /// TTC conflicts against vehicles only.
    pub vehicle_ttc_conflicts_per_km: f64,
    pub vehicle_ttc_conflicts_per_km_upper95: f64,
    pub pet_conflicts_per_km: f64,
    pub pet_conflicts_per_km_upper95: f64,
    pub ttc: RatePerKm,
    pub vehicle_ttc: RatePerKm,
    pub pet: RatePerKm,
}

pub fn summarize(
    scenario: &Scenario,
    policy: &str,
    seed: u64,
    eps: &[EpisodeStats],
) -> RolloutSummary {
    let n = eps.len();
    let nf = n.max(1) as f64;
    let successes = eps
        .iter()
        .filter(|e| e.outcome == Some(Outcome::Success))
        .count();
    let timeouts = eps
        .iter()
        .filter(|e| e.outcome == Some(Outcome::Timeout))
        .count();
    let with_collision = eps.iter().filter(|e| e.collisions() > 0).count();
    let with_vehicle = eps.iter().filter(|e| e.vehicle_collisions > 0).count();
    let collisions: Vec<f64> = eps.iter().map(|e| e.collisions() as f64).collect();
    let mean = |f: &dyn Fn(&EpisodeStats) -> f64| eps.iter().map(f).sum::<f64>() / nf;
    let decision_s = scenario.variants[0].timing.decision_s;
    let km = eps.iter().map(|e| e.distance_m).sum::<f64>() / 1000.0;
    let ttc = rate_per_km(eps.iter().map(|e| e.ttc_conflicts as u64).sum(), km);
    let vehicle_ttc = rate_per_km(eps.iter().map(|e| e.vehicle_ttc_conflicts as u64).sum(), km);
    let pet = rate_per_km(eps.iter().map(|e| e.pet_conflicts as u64).sum(), km);
    RolloutSummary {
        scenario: scenario.name.clone(),
        policy: policy.to_owned(),
        episodes: n,
        seed,
        success_rate: successes as f64 / nf,
        success_rate_ci95: wilson_interval(successes, n, Z95),
        timeout_rate: timeouts as f64 / nf,
        collisions_per_episode: mean_ci(&collisions),
        collision_episode_rate: with_collision as f64 / nf,
        collision_episode_rate_ci95: wilson_interval(with_collision, n, Z95),
        vehicle_collision_episode_rate: with_vehicle as f64 / nf,
        vehicle_collision_episode_rate_ci95: wilson_interval(with_vehicle, n, Z95),
        mean_episode_length: mean(&|e| e.steps as f64),
        mean_episode_length_s: mean(&|e| e.steps as f64 * decision_s),
        mean_reward: mean(&|e| e.reward),
        cost: CostPerEpisode {
            collision: mean(&|e| e.cost_steps.collision),
            curb_encroachment: mean(&|e| e.cost_steps.curb_encroachment),
            red_crossing: mean(&|e| e.cost_steps.red_crossing),
            unsafe_proximity: mean(&|e| e.cost_steps.unsafe_proximity),
            total: mean(&|e| e.cost),
        },
        km_walked: km,
        ttc_conflicts_per_km: ttc.per_km,
        ttc_conflicts_per_km_upper95: ttc.upper95,
        vehicle_ttc_conflicts_per_km: vehicle_ttc.per_km,
        vehicle_ttc_conflicts_per_km_upper95: vehicle_ttc.upper95,
        pet_conflicts_per_km: pet.per_km,
        pet_conflicts_per_km_upper95: pet.upper95,
        ttc,
        vehicle_ttc,
        pet,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use wayguard_rl::net::{ActorCritic, NetConfig, RasterNetConfig};
    use wayguard_rl::policy::PolicyMeta;
    use wayguard_rl::raster::RASTER_OBS_DIM;

    /// A multi-input policy file gets its raster in both rollouts: the episode runs, and a
    /// fixed seed gives the same episode twice.
    #[test]
    fn a_raster_policy_runs_with_and_without_the_shield_deterministically() {
        let meta = PolicyMeta {
            algo: "ppo".into(),
            observation: "raster".into(),
            obs_dim: RASTER_OBS_DIM,
            actions: 4,
            net: NetConfig {
                raster: Some(RasterNetConfig::default()),
                ..NetConfig::default()
            },
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let net = ActorCritic::new(RASTER_OBS_DIM, 4, &meta.net, &mut rng, &burn_device());
        let dir = std::env::temp_dir().join(format!("wayguard-raster-{}", std::process::id()));
        let path = dir.join("raster.safetensors");
        wayguard_rl::policy::save(&net, &meta, &path).unwrap();
        let source = PolicySource::parse(path.to_str().unwrap()).unwrap();
        assert!(source.reads_raster());
        let mut scenario = Scenario::load("crowded-sidewalk", None).unwrap();
        // Short episodes (the raster costs a rendering of the futures per decision): a 5 m
        // route, given at most twice its walking time.
        for v in &mut scenario.variants {
            v.episode.goal_distance_m = wayguard_sim::scenario::Range { lo: 5.0, hi: 5.0 };
            v.episode.timeout_factor = 1.0;
            v.episode.timeout_min_s = 0.0;
        }
        let run = || run_policy(&scenario, &source, 1, 3, || {}).unwrap();
        let (a, b) = (run(), run());
        assert_eq!(a, b);
        assert!(a[0].steps > 0);
        let config = wayguard_shield::ShieldConfig::preset("tuned").unwrap();
        let shielded =
            crate::shielded::run_shielded(&scenario, &source, &config, 1, 3, false, || {}).unwrap();
        assert!(shielded[0].0.stats.steps > 0);
        std::fs::remove_dir_all(&dir).ok();
    }
}
