//! The stages, their per-frame wall times and the latency report over a run.

use super::*;

/// The stages, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PipelineStage {
    Watchdog,
    Perception,
    Masks,
    Forecast,
    StaticMasks,
    Proposal,
    Shield,
    Cues,
}

impl PipelineStage {
    pub const ALL: [PipelineStage; 8] = [
        PipelineStage::Watchdog,
        PipelineStage::Perception,
        PipelineStage::Masks,
        PipelineStage::Forecast,
        PipelineStage::StaticMasks,
        PipelineStage::Proposal,
        PipelineStage::Shield,
        PipelineStage::Cues,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PipelineStage::Watchdog => "watchdog",
            PipelineStage::Perception => "perception",
            PipelineStage::Masks => "masks",
            PipelineStage::Forecast => "forecast",
            PipelineStage::StaticMasks => "static_masks",
            PipelineStage::Proposal => "proposal",
            PipelineStage::Shield => "shield",
            PipelineStage::Cues => "cues",
        }
    }
}

/// Wall time of each stage of one frame (ms; `None` where a stage did not run) and of the
/// whole step. Stages are read and written by name; the array is the serialised form, in the
/// order of [`PipelineStage::ALL`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StageTimes {
    ms: [Option<f64>; PipelineStage::ALL.len()],
    pub total_ms: f64,
}

impl StageTimes {
    /// The stage's wall time, ms; `None` where it did not run.
    pub fn of(&self, stage: PipelineStage) -> Option<f64> {
        self.ms[stage as usize]
    }

    pub(super) fn record(&mut self, stage: PipelineStage, ms: f64) {
        self.ms[stage as usize] = Some(ms);
    }

    /// Every stage's time, in the order of [`PipelineStage::ALL`].
    pub fn stages(&self) -> [Option<f64>; PipelineStage::ALL.len()] {
        self.ms
    }
}

/// Latency of one stage (or of the whole step) over the frames it ran in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Latency {
    pub frames: usize,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub max_ms: f64,
}

impl Latency {
    /// Nearest-rank percentiles of `ms` (all zero when empty).
    pub fn of(ms: &[f64]) -> Self {
        let mut v = ms.to_vec();
        v.sort_by(f64::total_cmp);
        let rank = |p: f64| {
            if v.is_empty() {
                0.0
            } else {
                v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
            }
        };
        Self {
            frames: v.len(),
            p50_ms: rank(0.5),
            p95_ms: rank(0.95),
            max_ms: v.last().copied().unwrap_or(0.0),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StageLatency {
    pub stage: PipelineStage,
    #[serde(flatten)]
    pub latency: Latency,
}

/// Per-stage and end-to-end latency, with the frames dropped by the real-time rule and those
/// over the budget.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LatencyReport {
    pub budget_ms: f64,
    pub processed: usize,
    pub dropped: usize,
    pub over_budget: usize,
    pub end_to_end: Latency,
    pub stages: Vec<StageLatency>,
}

#[derive(Clone, Debug, Default)]
pub(super) struct LatencyLog {
    pub(super) stages: [Vec<f64>; 8],
    pub(super) total: Vec<f64>,
    pub(super) dropped: usize,
}
