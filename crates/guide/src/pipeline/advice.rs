//! The pipeline's answer to one frame, and what the demo draws of it.

use super::*;

/// What the demo draws of a frame: the panoptic frame at the camera's size and the forecast's
/// danger heat ([`scene::danger_heat`]) at the forecaster's.
#[derive(Clone, Debug)]
pub struct View {
    pub panoptic: PanopticFrame,
    pub danger: Vec<f32>,
    pub danger_width: usize,
    pub danger_height: usize,
}

/// The pipeline's answer to one frame.
#[derive(Clone, Debug)]
pub struct Advice {
    pub t_s: f64,
    /// The frame arrived while the pipeline was busy and was not processed: the advice in
    /// force stays (STOP if the watchdog's timer has since found the camera stopped).
    pub dropped: bool,
    /// What the person is told.
    pub executed: Action,
    /// What the proposer wanted; `None` where no proposal was made.
    pub proposed: Option<Action>,
    /// The shield's one-sentence reason, when it overrode the proposal.
    pub shield_reason: Option<String>,
    /// The shield's whole decision, for the audit.
    pub decision: Option<Decision>,
    pub health: Health,
    /// The pedestrian signal seen (the largest light in view).
    pub signal: Option<LightState>,
    pub hazards: Vec<Hazard>,
    pub messages: Vec<Message>,
    pub haptics: Vec<HapticEvent>,
    pub timings: StageTimes,
    pub view: Option<View>,
}

impl Advice {
    /// What the spatial-audio track sounds while this advice is in force.
    pub fn audio_frame(&self) -> AudioFrame<'_> {
        AudioFrame {
            hazards: &self.hazards,
            unavailable: !self.health.available,
        }
    }
}
