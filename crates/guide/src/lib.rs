//! wayguard-guide: turns the shield's decisions into cues a blind person can act on. It owns
//! the cue policy (short prioritised speech messages, rate-limited, silence when clear), the
//! spatial-audio and haptic renderings, and the fail-safe watchdog. It depends on
//! `wayguard-sim` (actions), `wayguard-shield` (decisions) and `wayguard-vision` (traffic-light
//! states), the last stages of the data flow, and nothing depends on it but the CLI.
//!
//! Per frame the caller runs the [`Watchdog`] on the frame's statistics (or the error of a
//! stage), then gives its [`Health`], the shield's decision, the pedestrian signal and the
//! hazards to the [`CuePolicy`], whose [`Message`]s are spoken, played as [`haptics`]
//! patterns and written as JSON lines; the [`AudioTrack`] sounds the hazards as panned tones.
//! Every threshold and rate is in `configs/guide.toml` ([`GuideConfig`]).

pub mod audio;
pub mod config;
pub mod cues;
pub mod haptics;
pub mod watchdog;

pub use audio::{AudioFrame, AudioTrack};
pub use config::GuideConfig;
pub use cues::{CueInput, CueKind, CuePolicy, Hazard, Message, Priority, Side, pedestrian_signal};
pub use haptics::{HapticEvent, Motor, Pattern};
pub use watchdog::{Fault, FrameStats, Health, Watchdog};

#[derive(Debug, thiserror::Error)]
pub enum GuideError {
    #[error("cannot read guide config {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{origin}: TOML syntax error: {message}")]
    Syntax { origin: String, message: String },
    #[error("{origin}: field `{field}`: {message}")]
    Field {
        origin: String,
        field: String,
        message: String,
    },
    #[error("frame of {width} x {height} RGB needs {expected} bytes, got {got}")]
    FrameSize {
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },
    #[error(
        "frame of {width} x {height} is too small for the sharpness statistic (3 x 3 at least)"
    )]
    FrameTooSmall { width: usize, height: usize },
    #[error("audio track {path}: {source}")]
    Wav { path: String, source: hound::Error },
}
