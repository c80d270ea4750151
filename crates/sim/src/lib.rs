//! wayguard-sim: the deterministic pedestrian-world simulator in which wayguard is trained and
//! judged (the role CARLA plays in the reference thesis).
//!
//! It owns the town (map and queries), signals, vehicles, walkers, the guided ego and its
//! motion primitives, the surrogate safety measures (TTC, PET) and CMDP costs, episodes and
//! vectorised environments, scenario presets and configuration, baseline policies, a
//! top-down debug view, and the checks every writer of user-named output paths makes first
//! ([`output`]). It depends on no other wayguard crate; every later stage may depend
//! on it. Units are metres, seconds and radians; right-handed with z up; every random draw
//! comes from a seeded ChaCha generator passed down explicitly.

pub mod crowd;
pub mod dataset;
pub mod ego;
pub mod episode;
pub mod futures;
pub mod geom;
pub mod labels;
pub mod math;
pub mod output;
pub mod policy;
pub mod render;
pub mod route;
pub mod safety;
pub mod scenario;
pub mod sequences;
pub mod signals;
pub mod toml_config;
pub mod topdown;
pub mod town;
pub mod traffic;
pub mod vec_env;
pub mod world;

pub use ego::{Action, EgoParams, Pose, motion_primitive};
pub use episode::{Env, EpisodeStats, Observation, SimError, StepResult, derive_seed};
pub use scenario::{ConfigError, Scenario, SimConfig};
pub use town::Town;
pub use vec_env::VecEnv;
