//! wayguard-sim: the deterministic pedestrian-world simulator in which wayguard is trained and
//! judged (the role CARLA plays in the reference thesis).
//!
//! It owns the town (map and queries), signals, vehicles, walkers, the guided ego in the
//! world, the surrogate safety measures (TTC, PET) and CMDP costs, episodes and vectorised
//! environments, scenario presets and configuration, baseline policies, the head-camera
//! renderer, a top-down debug view and the Cityscapes-layout data writers. It depends only on
//! `wayguard-core` (geometry, the ego's actions and motion primitives, the camera model, the
//! labels, config and PNG plumbing); every later stage may depend on it. Units are metres, seconds and radians; right-handed with z up; every random draw
//! comes from a seeded ChaCha generator passed down explicitly.

pub mod crowd;
pub mod episode;
pub mod geom;
pub mod policy;
pub mod route;
pub mod safety;
pub mod scenario;
pub mod signals;
pub mod town;
pub mod traffic;
pub mod vec_env;
pub mod world;

pub use episode::{Env, EpisodeStats, Observation, SimError, StepResult, derive_seed};
pub use scenario::{Scenario, ScenarioError, SimConfig};
pub use town::Town;
pub use vec_env::VecEnv;
