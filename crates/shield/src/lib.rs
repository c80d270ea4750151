//! wayguard-shield: the action shield, a hard and auditable safety layer between the policy
//! and the person. Each decision it reads the policy's four logits, a danger forecast (K
//! future masks of moving things with confidence), the current static-obstacle and
//! non-walkable masks and the head camera's intrinsics and mount; it projects the masks onto
//! the ground, sweeps the person's footprint along each action's motion primitive, runs the
//! stages of Algorithm 3 of the reference thesis and returns a [`Decision`] that says what to
//! do and, in one sentence, why.
//!
//! It owns the forecast trait ([`DangerForecast`], whose ground-plane predictions a world
//! model adds beside the masks), the ground projection and danger field,
//! the footprint sweep, Algorithm 3 with hysteresis, the decision record and the audit-log
//! summary. It depends only on `wayguard-core` (the ego's actions, its exact motion primitives
//! and the camera model) and on no deep-learning crate; the `sim` feature adds the oracle
//! forecaster made from the simulator's exact futures ([`oracle`]) and the audit log of
//! simulated runs ([`audit`]), the two parts that read the world (`wayguard-sim`); it reads no clock and keeps no global
//! state: a decision is a pure function of the configuration, the previous decision's
//! hysteresis state and the inputs.

#[cfg(feature = "sim")]
pub mod audit;
pub mod config;
pub mod decide;
pub mod field;
pub mod footprint;
pub mod forecast;
#[cfg(feature = "sim")]
pub mod oracle;
#[cfg(test)]
mod properties;
#[cfg(test)]
mod testkit;

pub use config::{Selection, ShieldConfig, Stages, Thresholds};
pub use decide::{
    BASELINE_LOGIT_GAP, Decision, DecisionInput, PedestrianSignal, Shield, ShieldState, Stage,
    baseline_logits, decide,
};
pub use field::{CameraMount, DangerField, GroundProjector};
pub use footprint::{ActionRisk, StaticKind};
pub use forecast::{
    DangerClass, DangerForecast, ForecastStep, GroundThing, OwnedForecast, StaticMasks, WithGround,
};
pub use wayguard_core::Action;

#[derive(Debug, thiserror::Error)]
pub enum ShieldError {
    #[error("unknown shield preset `{name}`; known presets: {known}")]
    UnknownPreset { name: String, known: String },
    #[error(transparent)]
    Config(#[from] wayguard_core::config::ConfigError),
    #[error("{what}: expected {expected} pixels, got {got}")]
    ImageSize {
        what: String,
        expected: usize,
        got: usize,
    },
    #[error("{what}: pixel {index} is {value}, not a probability in [0, 1]")]
    NotProbability {
        what: String,
        index: usize,
        value: f32,
    },
    #[error("{0}")]
    Invalid(String),
    #[error("audit log line {line}: {message}")]
    AuditLine { line: usize, message: String },
    #[error(
        "the audit log holds no decisions, so there is nothing to explain (a shielded run \
         writes one: `sim run --shield gt --audit LOG`)"
    )]
    EmptyAudit,
}
