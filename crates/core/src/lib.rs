//! wayguard-core: the foundation every other wayguard crate stands on, the tools that are
//! not any one stage's job.
//!
//! It owns 2-D/3-D vectors and the deterministic maths functions ([`math`]), the ego's four
//! actions, its pose and its exact motion primitives ([`ego`]), the pinhole head camera
//! ([`camera`]), the Cityscapes label table ([`labels`]), TOML config loading with checks that
//! name the field ([`config`]), output-path checks and atomic writes ([`output`]), PNG files
//! ([`image`]), bitmap text for pictures ([`text`]), trainers' run directories ([`run`]) and
//! the manifests of shipped models ([`manifest`]).
//! It depends on no other wayguard crate and on no deep-learning crate, so the deployment path
//! (shield, guide) can use it without linking the simulator. Units are metres, seconds and
//! radians; right-handed with z up.

pub mod camera;
pub mod config;
pub mod ego;
pub mod image;
pub mod labels;
pub mod manifest;
pub mod math;
pub mod output;
pub mod run;
pub mod text;

pub use ego::{Action, EgoConfig, EgoParams, Pose, motion_primitive};
