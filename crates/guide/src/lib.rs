//! wayguard-guide: the last stage of the data flow, from camera frame to the cues a blind
//! person can act on. It owns the real-time [`Pipeline`] (per-stage timing, frame dropping,
//! the latency report), the cue policy (short prioritised speech messages, rate-limited,
//! silence when clear), the spatial-audio and haptic renderings, the fail-safe watchdog, the
//! hazards read off the masks, the demo's annotated camera pictures ([`picture`]), the
//! assembly of a pipeline from a stage spec and a models folder ([`assemble`]), a run's
//! written outputs ([`record`]), the demo's episode ([`demo`]) and recorded footage through
//! the pipeline ([`footage`]).
//!
//! It depends on every stage before it: `wayguard-core` (actions, the camera model, labels,
//! config and text), `wayguard-sim`, `wayguard-render` and `wayguard-datagen` (live
//! simulator frames: the privileged world, the planner, the exact masks), `wayguard-vision`
//! (the panoptic
//! network and traffic-light states), `wayguard-forecast` (the danger forecasters and their
//! masks), `wayguard-track` (the local world model: road users tracked on the ground),
//! `wayguard-shield` (decisions) and `wayguard-rl` (the multi-input policy's raster,
//! built here from what the pipeline sees); nothing depends on it but the CLI and
//! `wayguard-eval`, which scores its watchdog and runs it in closed loop.
//!
//! Per frame the [`Pipeline`] runs the [`Watchdog`] on the frame's statistics, perception,
//! the forecaster, the shield and the [`CuePolicy`], whose [`Message`]s are spoken, played as
//! [`haptics`] patterns and written as JSON lines; the [`AudioTrack`] sounds the hazards as
//! panned tones and [`speech`] speaks the messages through espeak-ng where it is installed.
//! Every threshold and rate is in `configs/guide.toml` ([`GuideConfig`]).

pub mod assemble;
pub mod audio;
pub mod config;
pub mod cues;
pub mod demo;
pub mod footage;
pub mod haptics;
pub mod perceived;
pub mod picture;
pub mod pipeline;
pub mod record;
pub mod scene;
pub mod speech;
#[doc(hidden)]
pub mod testkit;
pub mod watchdog;

pub use audio::{AudioFrame, AudioTrack};
pub use config::GuideConfig;
pub use cues::{CueInput, CueKind, CuePolicy, Hazard, Message, Priority, Side, pedestrian_signal};
pub use haptics::{HapticEvent, Motor, Pattern};
pub use pipeline::{
    Advice, CameraFrame, LatencyReport, PerceptionSource, Pipeline, PipelineStage, Proposer,
    SimView,
};
pub use watchdog::{Fault, FrameStats, Health, Watchdog};

#[derive(Debug, thiserror::Error)]
pub enum GuideError {
    #[error(transparent)]
    Config(#[from] wayguard_core::config::ConfigError),
    #[error("frame of {width} x {height} RGB needs {expected} bytes, got {got}")]
    FrameSize {
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },
    #[error(
        "frame of {width} x {height} is smaller than the guide accepts (at least {} x {})",
        crate::watchdog::MIN_FRAME_WIDTH,
        crate::watchdog::MIN_FRAME_HEIGHT
    )]
    FrameTooSmall { width: usize, height: usize },
    #[error("audio track {path}: {cause}")]
    Wav { path: String, cause: hound::Error },
    #[error("speech: {message}")]
    Speech { message: String },
    #[error(
        "{what} reads the simulator's world, which only live simulator frames carry; use \
         learned perception and the FORWARD proposer for recorded frames"
    )]
    NeedsSimulator { what: &'static str },
    #[error(transparent)]
    Shield(#[from] wayguard_shield::ShieldError),
    #[error("the proposer's raster: {0}")]
    Raster(String),
}
