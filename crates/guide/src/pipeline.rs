//! The guide's real-time pipeline: one camera frame in, one piece of advice out, along the
//! data flow sim -> vision -> forecast -> shield -> guide.
//!
//! Stages, each timed every frame ([`PipelineStage`]):
//!
//! 1. watchdog: cheap image statistics ([`FrameStats`]); a dark, overexposed or blurred frame
//!    goes no further and the advice is STOP with "guidance unavailable";
//! 2. perception: the panoptic network ([`PerceptionSource::Learned`]) or, for live
//!    simulator frames only, the simulator's exact labels ([`PerceptionSource::GroundTruth`],
//!    privileged);
//! 3. masks: the dynamic masks (vehicles; people and riders) at the forecaster's size, and its
//!    static context if it was trained with one;
//! 4. forecast: any [`Forecaster`] (the ConvGRU, or the copy-last baseline), one push a frame,
//!    and, with `[tracker] enabled`, the local world model ([`GroundTracker`]): the frame's
//!    road users tracked on the ground, their predicted places handed to the shield beside
//!    the image forecast, and remembered out of view;
//! 5. static masks for the shield: from the semantic train ids ([`scene::static_masks`]), or
//!    the simulator's exact scene masks with ground-truth perception;
//! 6. proposal: four logits from a [`Proposer`];
//! 7. shield: [`Shield::decide`], with the simulator's head-camera mount for live frames or
//!    the `[camera]` mount of `configs/guide.toml` for recorded ones;
//! 8. cues: hazards, the cue policy's messages, their haptic patterns and the signal rhythm.
//!
//! A stage that fails makes the watchdog report a stage error (STOP, "system error"); low
//! mean perception confidence is judged once perception has run. The real-time rule: with
//! `pipeline.real_time`, a frame that arrives (time `t`) before the previous step's measured
//! wall time has elapsed is dropped and counted, not queued, so the advice is always about
//! now; the advice in force stays and only the watchdog's timer runs.

use crate::GuideError;
use crate::audio::AudioFrame;
use crate::config::GuideConfig;
use crate::cues::{CueInput, CuePolicy, Hazard, Message, pedestrian_signal};
use crate::haptics::{HapticEvent, SignalRhythm, for_message};
use crate::perceived::ActorTracker;
use crate::scene;
use crate::watchdog::{FrameStats, Health, Watchdog};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use wayguard_core::camera::Intrinsics;
use wayguard_core::math::wrap_angle;
use wayguard_core::{Action, EgoParams, Pose};
use wayguard_datagen::future_masks::{ground_truth, height_above_ground};
use wayguard_forecast::perception::{dynamic_from_panoptic, resize_planes};
use wayguard_forecast::{DYNAMIC_CHANNELS, Forecaster, MaskFrame};
use wayguard_render::shade::Appearance;
use wayguard_render::{RenderedFrame, Renderer};
use wayguard_shield::{
    CameraMount, Decision, DecisionInput, GroundProjector, Selection, Shield, ShieldConfig,
    StaticMasks, WithGround, baseline_logits,
};
use wayguard_sim::Observation;
use wayguard_sim::policy::EgoPolicy;
use wayguard_sim::scenario::CameraConfig;
use wayguard_sim::world::World;
use wayguard_track::GroundTracker;
use wayguard_vision::data::resize_nearest;
use wayguard_vision::infer::Panoptic;
use wayguard_vision::postprocess::PanopticFrame;
use wayguard_vision::traffic_light::LightState;

/// What a live simulator frame carries besides its pixels: privileged access to the world
/// that rendered it, for ground-truth perception, the simulator's planner and the exact
/// camera mount. A real camera has none of this.
#[derive(Clone, Copy)]
pub struct SimView<'a> {
    /// The rendered frame: RGB and its exact labels, instances and lights.
    pub render: &'a RenderedFrame,
    pub world: &'a World,
    pub renderer: &'a Renderer,
    pub appearance: &'a Appearance,
    pub observation: &'a Observation,
}

/// One camera frame: interleaved RGB bytes, row-major, top row first.
#[derive(Clone, Copy)]
pub struct CameraFrame<'a> {
    width: usize,
    height: usize,
    rgb: &'a [u8],
    sim: Option<SimView<'a>>,
}

impl<'a> CameraFrame<'a> {
    /// A frame from a camera or a file; checked so that every stage can read it.
    pub fn new(width: usize, height: usize, rgb: &'a [u8]) -> Result<Self, GuideError> {
        crate::watchdog::check_rgb(width, height, rgb)?;
        Ok(Self {
            width,
            height,
            rgb,
            sim: None,
        })
    }

    /// A live simulator frame with its privileged context.
    pub fn simulated(view: SimView<'a>) -> Result<Self, GuideError> {
        let r = view.render;
        Ok(Self {
            sim: Some(view),
            ..Self::new(r.width(), r.height(), &r.rgb)?
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn rgb(&self) -> &'a [u8] {
        self.rgb
    }
    pub fn sim(&self) -> Option<&SimView<'a>> {
        self.sim.as_ref()
    }
}

/// Where the panoptic frame comes from.
pub enum PerceptionSource {
    /// The panoptic network with its post-processing (and traffic-light classifier if set).
    Learned(Box<Panoptic>),
    /// The simulator's exact labels, instances and light states: privileged, live simulator
    /// frames only; perfect perception, so that the other stages can be judged before a
    /// perception model exists.
    GroundTruth,
}

impl PerceptionSource {
    pub fn describe(&self) -> &'static str {
        match self {
            PerceptionSource::Learned(_) => "learned (panoptic network)",
            PerceptionSource::GroundTruth => "ground truth (privileged: the simulator's labels)",
        }
    }
}

/// Where the four logits the shield judges come from: a policy's own logits, or, for a
/// deterministic proposer, [`baseline_logits`] of its choice. The trained policies read the
/// simulator's vector state, so recorded frames get the constant FORWARD until an image
/// policy exists.
pub enum Proposer {
    /// A simulator baseline (`wayguard_sim::policy::baseline`, the heuristic planner in the
    /// demo) or a trained policy on the simulator's vector state: privileged, it reads the
    /// world's exact state; live simulator frames only. A policy with logits gives them to the
    /// shield and is told the executed action.
    Planner(Box<dyn EgoPolicy>),
    /// A trained policy (or baseline) reading the learned observation source: the road users
    /// and the signal come from this frame's perception, tracked between frames
    /// ([`crate::perceived`]); the route and the person's own motion from navigation. Live
    /// simulator frames only (the route comes from the simulator's map).
    Perceiving {
        policy: Box<dyn EgoPolicy>,
        tracker: ActorTracker,
    },
    /// FORWARD every frame, for recorded frames where nothing else can propose: the shield
    /// alone then decides when to stop or turn.
    Forward,
}

impl Proposer {
    /// The simulator policy behind the proposals, if any.
    fn policy_mut(&mut self) -> Option<&mut Box<dyn EgoPolicy>> {
        match self {
            Proposer::Planner(p) | Proposer::Perceiving { policy: p, .. } => Some(p),
            Proposer::Forward => None,
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Proposer::Planner(p) if p.name() == "learned" => {
                "trained policy on the simulator's vector state (privileged: reads the simulator's world)"
                    .into()
            }
            Proposer::Planner(p) => format!(
                "{} planner (privileged: reads the simulator's world)",
                p.name()
            ),
            Proposer::Perceiving { policy, .. } => format!(
                "{} policy on the learned observation (road users and signal from perception, route from navigation)",
                if policy.name() == "learned" {
                    "trained"
                } else {
                    policy.name()
                }
            ),
            Proposer::Forward => {
                "constant FORWARD (no policy reads camera images yet; the shield decides)".into()
            }
        }
    }
}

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

    fn record(&mut self, stage: PipelineStage, ms: f64) {
        self.ms[stage as usize] = Some(ms);
    }

    /// Every stage's time, in the order of [`PipelineStage::ALL`].
    pub fn stages(&self) -> [Option<f64>; PipelineStage::ALL.len()] {
        self.ms
    }
}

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

/// The sources each stage uses, in words for reports.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sources {
    pub perception: String,
    pub forecast: String,
    pub proposal: String,
}

#[derive(Clone, Debug, Default)]
struct LatencyLog {
    stages: [Vec<f64>; 8],
    total: Vec<f64>,
    dropped: usize,
}

/// What the stages 2-7 produced for one frame.
struct Outputs {
    panoptic: PanopticFrame,
    confidence: f32,
    mask: MaskFrame,
    danger: Vec<f32>,
    projector: GroundProjector,
    proposed: Action,
    decision: Decision,
}

/// The pipeline with every stage's state.
pub struct Pipeline {
    config: GuideConfig,
    selection: Selection,
    ego: EgoParams,
    perception: PerceptionSource,
    forecaster: Box<dyn Forecaster>,
    /// The local world model (run when `config.tracker.enabled`).
    tracker: GroundTracker,
    proposer: Proposer,
    shield: Shield,
    watchdog: Watchdog,
    cues: CuePolicy,
    rhythm: SignalRhythm,
    /// The uniform draws of `selection = "sample"`.
    rng: ChaCha8Rng,
    /// Arrival time plus measured wall time of the last processed frame.
    busy_until: f64,
    /// The advice in force and the hazards sounding with it.
    executed: Action,
    hazards: Vec<Hazard>,
    /// The person's pose at the last processed live frame (odometry for the shield).
    previous_pose: Option<Pose>,
    /// A multi-input policy's rasters, built from the danger field of what the pipeline
    /// sees (its forecast and static masks, the shield's own inputs).
    raster: Option<wayguard_rl::raster::RasterTracker>,
    log: LatencyLog,
}

/// The action with the largest logit (the first on ties, in FORWARD, LEFT, RIGHT, STOP order).
fn argmax(logits: &[f64; 4]) -> Action {
    Action::ALL
        .into_iter()
        .fold((Action::Stop, f64::NEG_INFINITY), |best, a| {
            if logits[a.index()] > best.1 {
                (a, logits[a.index()])
            } else {
                best
            }
        })
        .0
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

impl Pipeline {
    /// A pipeline for a person of `ego`'s size and pace; call [`Pipeline::reset`] before the
    /// first frame of each walk.
    pub fn new(
        config: GuideConfig,
        shield: ShieldConfig,
        ego: EgoParams,
        perception: PerceptionSource,
        forecaster: Box<dyn Forecaster>,
        proposer: Proposer,
    ) -> Result<Self, GuideError> {
        let reads_raster = match &proposer {
            Proposer::Planner(p) | Proposer::Perceiving { policy: p, .. } => p.reads_raster(),
            Proposer::Forward => false,
        };
        let raster = if reads_raster {
            Some(
                wayguard_rl::raster::RasterTracker::new(shield.field)
                    .map_err(GuideError::Raster)?,
            )
        } else {
            None
        };
        Ok(Self {
            selection: shield.selection,
            raster,
            shield: Shield::new(shield)?,
            watchdog: Watchdog::new(config.watchdog),
            cues: CuePolicy::new(config.cues, config.hazards),
            tracker: GroundTracker::new(config.tracker, 0),
            config,
            ego,
            perception,
            forecaster,
            proposer,
            rhythm: SignalRhythm::default(),
            rng: ChaCha8Rng::seed_from_u64(0),
            busy_until: f64::NEG_INFINITY,
            executed: Action::Stop,
            hazards: Vec::new(),
            previous_pose: None,
            log: LatencyLog::default(),
        })
    }

    /// Starts a new walk: every stage forgets what it saw and said; `seed` seeds the
    /// proposer's and the shield's draws. The latency log is kept (it is about the machine).
    pub fn reset(&mut self, seed: u64) {
        self.watchdog = Watchdog::new(self.config.watchdog);
        self.cues = CuePolicy::new(self.config.cues, self.config.hazards);
        self.rhythm = SignalRhythm::default();
        self.forecaster.reset();
        self.tracker.reset(seed);
        self.shield.reset();
        if let Proposer::Perceiving { tracker, .. } = &mut self.proposer {
            tracker.reset();
        }
        if let Some(r) = &mut self.raster {
            r.reset();
        }
        if let Some(p) = self.proposer.policy_mut() {
            p.reset(seed);
        }
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.busy_until = f64::NEG_INFINITY;
        self.executed = Action::Stop;
        self.hazards.clear();
        self.previous_pose = None;
    }

    pub fn config(&self) -> &GuideConfig {
        &self.config
    }

    pub fn sources(&self) -> Sources {
        Sources {
            perception: self.perception.describe().into(),
            forecast: self.forecaster.name().into(),
            proposal: self.proposer.describe(),
        }
    }

    /// The latency of every frame processed since the pipeline was built.
    pub fn latency(&self) -> LatencyReport {
        let budget_ms = self.config.pipeline.budget_ms;
        LatencyReport {
            budget_ms,
            processed: self.log.total.len(),
            dropped: self.log.dropped,
            over_budget: self.log.total.iter().filter(|t| **t > budget_ms).count(),
            end_to_end: Latency::of(&self.log.total),
            stages: PipelineStage::ALL
                .iter()
                .zip(&self.log.stages)
                .map(|(s, v)| StageLatency {
                    stage: *s,
                    latency: Latency::of(v),
                })
                .collect(),
        }
    }

    /// The advice for a frame that arrived at `t` (seconds, the camera's clock). An error is a
    /// caller's mistake (a privileged stage given a frame without a simulator); whatever goes
    /// wrong in a stage is the watchdog's to report, as STOP.
    pub fn step(&mut self, frame: &CameraFrame, t: f64) -> Result<Advice, GuideError> {
        if frame.sim.is_none() {
            if matches!(self.perception, PerceptionSource::GroundTruth) {
                return Err(GuideError::NeedsSimulator {
                    what: "ground-truth perception",
                });
            }
            if self.proposer.policy_mut().is_some() {
                return Err(GuideError::NeedsSimulator {
                    what: "the simulator's planner",
                });
            }
        }
        if self.config.pipeline.real_time && t < self.busy_until {
            return Ok(self.dropped(t));
        }
        let start = Instant::now();
        let mut times = StageTimes::default();
        let s = Instant::now();
        let stats = FrameStats::of_rgb(frame.width, frame.height, frame.rgb)?;
        let image_fault = self.watchdog.image_fault(&stats);
        times.record(PipelineStage::Watchdog, ms(s));
        let (health, outputs) = if image_fault.is_some() {
            // The image fault comes before confidence in the watchdog's order, so the
            // confidence given here is never read.
            (self.watchdog.check(t, Ok(&stats), 1.0), None)
        } else {
            match self.run_stages(frame, t, &mut times) {
                Ok(o) => (self.watchdog.check(t, Ok(&stats), o.confidence), Some(o)),
                Err(message) => (self.watchdog.check(t, Err(&message), 0.0), None),
            }
        };
        let s = Instant::now();
        let executed = health
            .advice()
            .or(outputs.as_ref().map(|o| o.decision.executed))
            .unwrap_or(Action::Stop);
        let step_s = self.forecaster.spec().step_s;
        let (hazards, signal) = match &outputs {
            Some(o) => (
                scene::hazards(&o.mask, &o.projector, &o.decision, executed, step_s),
                pedestrian_signal(&o.panoptic.lights),
            ),
            None => (Vec::new(), None),
        };
        let messages = self.cues.update(&CueInput {
            t_s: t,
            health: &health,
            decision: outputs.as_ref().map(|o| &o.decision),
            signal,
            hazards: &hazards,
        });
        let haptics = self.haptics(t, &messages);
        times.record(PipelineStage::Cues, ms(s));
        times.total_ms = ms(start);
        for (log, v) in self.log.stages.iter_mut().zip(times.stages()) {
            log.extend(v);
        }
        self.log.total.push(times.total_ms);
        self.busy_until = t + times.total_ms * 1e-3;
        self.executed = executed;
        self.hazards = hazards.clone();
        let (proposed, decision, view) = match outputs {
            Some(o) => (
                Some(o.proposed),
                Some(o.decision),
                Some(View {
                    panoptic: o.panoptic,
                    danger: o.danger,
                    danger_width: o.mask.width(),
                    danger_height: o.mask.height(),
                }),
            ),
            None => (None, None, None),
        };
        Ok(Advice {
            t_s: t,
            dropped: false,
            executed,
            proposed,
            shield_reason: decision
                .as_ref()
                .filter(|d| d.overridden)
                .map(|d| d.reason.clone()),
            decision,
            health,
            signal,
            hazards,
            messages,
            haptics,
            timings: times,
            view,
        })
    }

    /// A frame dropped by the real-time rule: the advice in force stays unless the watchdog's
    /// timer finds the camera stopped, which it says at once.
    fn dropped(&mut self, t: f64) -> Advice {
        self.log.dropped += 1;
        let health = self.watchdog.poll(t);
        self.advice_without_frame(t, health, true)
    }

    /// The camera stream ended or broke at `t` (a frame cut short, a read error, no frame at
    /// all): guidance is withdrawn, the advice is STOP, and the cues say so at once. The last
    /// advice of a stream that ends abnormally.
    pub fn camera_lost(&mut self, t: f64, message: &str) -> Advice {
        let health = self.watchdog.camera_lost(t, message);
        self.advice_without_frame(t, health, false)
    }

    /// Advice at `t` with no frame to read: the advice in force while `health` is available,
    /// else STOP with the cues of guidance unavailable.
    fn advice_without_frame(&mut self, t: f64, health: Health, dropped: bool) -> Advice {
        let messages = if health.available {
            Vec::new()
        } else {
            self.executed = Action::Stop;
            self.hazards.clear();
            self.cues.update(&CueInput {
                t_s: t,
                health: &health,
                decision: None,
                signal: None,
                hazards: &[],
            })
        };
        let haptics = messages.iter().flat_map(for_message).collect();
        Advice {
            t_s: t,
            dropped,
            executed: self.executed,
            proposed: None,
            shield_reason: None,
            decision: None,
            health,
            signal: None,
            hazards: self.hazards.clone(),
            messages,
            haptics,
            timings: StageTimes::default(),
            view: None,
        }
    }

    fn haptics(&mut self, t: f64, messages: &[Message]) -> Vec<HapticEvent> {
        let mut out: Vec<HapticEvent> = messages.iter().flat_map(for_message).collect();
        out.extend(self.rhythm.update(t, self.cues.announced_signal()));
        out
    }

    /// Stages 2 to 7 for the frame that arrived at `t`; an error is a stage's, in words.
    fn run_stages(
        &mut self,
        frame: &CameraFrame,
        t: f64,
        times: &mut StageTimes,
    ) -> Result<Outputs, String> {
        let (w, h) = (frame.width, frame.height);
        let s = Instant::now();
        let (panoptic, confidence) = match (&self.perception, &frame.sim) {
            (PerceptionSource::Learned(p), _) => p
                .infer_with_confidence(frame.rgb, w, h)
                .map_err(|e| format!("perception: {e}"))?,
            (PerceptionSource::GroundTruth, Some(v)) => {
                (scene::ground_truth_panoptic(v.render), 1.0)
            }
            (PerceptionSource::GroundTruth, None) => {
                return Err("ground-truth perception needs a simulator frame".into());
            }
        };
        times.record(PipelineStage::Perception, ms(s));

        let s = Instant::now();
        let spec = self.forecaster.spec().clone();
        let (mw, mh) = (spec.width, spec.height);
        let dynamic: Vec<f32> = resize_planes(
            &dynamic_from_panoptic(&panoptic),
            DYNAMIC_CHANNELS,
            w,
            h,
            mw,
            mh,
        )
        .into_iter()
        .map(f32::from)
        .collect();
        let semantic = resize_nearest(&panoptic.semantic, w, h, mw, mh, 1);
        let context = spec.context.then(|| {
            wayguard_forecast::data::context_from_train_ids(&semantic, mw, mh)
                .into_iter()
                .map(f32::from)
                .collect()
        });
        let mask = MaskFrame::new(mw, mh, dynamic, context).map_err(|e| e.to_string())?;
        times.record(PipelineStage::Masks, ms(s));

        // Before the forecast: a forecaster with `ego_motion` reads the person's motion.
        let s = Instant::now();
        let (scene, mount, motion) = self.static_inputs(frame, &semantic, mw, mh);
        times.record(PipelineStage::StaticMasks, ms(s));

        let s = Instant::now();
        let mask = match motion {
            Some(m) => mask
                .with_ego(wayguard_forecast::ego_motion_features(
                    m.pos.x, m.pos.y, m.heading,
                ))
                .map_err(|e| e.to_string())?,
            None => mask,
        };
        let image_forecast = self
            .forecaster
            .push(&mask)
            .map_err(|e| format!("forecast: {e}"))?;
        let danger = scene::danger_heat(&image_forecast);
        let projector = GroundProjector::new(&mount).map_err(|e| format!("camera mount: {e}"))?;
        let ground = if self.config.tracker.enabled {
            let seen = wayguard_track::measurements(
                &panoptic,
                &projector,
                &self.config.tracker.measurement,
            );
            self.tracker.update(&seen, motion, t, &projector);
            self.tracker
                .forecast(image_forecast.steps(), image_forecast.step_s())
        } else {
            Vec::new()
        };
        let forecast = WithGround {
            image: &image_forecast,
            ground,
        };
        times.record(PipelineStage::Forecast, ms(s));

        let s = Instant::now();
        // A learned policy gives its logits; a deterministic one its choice, which the shield
        // reads as `baseline_logits`.
        let perceived;
        let (mut policy, observation) = match (&mut self.proposer, &frame.sim) {
            (Proposer::Planner(p), Some(v)) => (Some(p), Some(v.observation)),
            (Proposer::Perceiving { policy, tracker }, Some(v)) => {
                let privileged = v.observation;
                let blobs = scene::ground_blobs(&mask, &projector);
                let actors = tracker.update(&blobs, privileged.ego, privileged.time_s);
                perceived = crate::perceived::perceived_observation(
                    privileged,
                    actors,
                    pedestrian_signal(&panoptic.lights),
                );
                (Some(policy), Some(&perceived))
            }
            (Proposer::Forward, _) => (None, None),
            (_, None) => return Err("the simulator's planner needs a simulator frame".into()),
        };
        if let (Some(p), Some(tracker)) = (policy.as_deref_mut(), self.raster.as_mut()) {
            let r = tracker
                .next(&forecast, &scene, &mount, motion)
                .map_err(|e| format!("raster: {e}"))?;
            p.set_raster(r);
        }
        let (proposed, logits) = match (policy, observation, &frame.sim) {
            (Some(p), Some(obs), Some(v)) => match p.logits(obs, &v.world.town) {
                Some(l) => (argmax(&l), l),
                None => {
                    let a = p.act(obs, &v.world.town);
                    (a, baseline_logits(a))
                }
            },
            _ => (Action::Forward, baseline_logits(Action::Forward)),
        };
        times.record(PipelineStage::Proposal, ms(s));

        let s = Instant::now();
        let uniform = (self.selection == Selection::Sample).then(|| self.rng.random::<f64>());
        let decision = self
            .shield
            .decide(&DecisionInput {
                logits,
                forecast: &forecast,
                scene: &scene,
                camera: mount,
                ego: self.ego,
                uniform,
                motion,
            })
            .map_err(|e| format!("shield: {e}"))?;
        if let Some(p) = self.proposer.policy_mut() {
            p.executed(decision.executed);
        }
        times.record(PipelineStage::Shield, ms(s));
        Ok(Outputs {
            panoptic,
            confidence,
            mask,
            danger,
            projector,
            proposed,
            decision,
        })
    }

    /// The shield's static masks, the camera mount at the forecast size and, for live frames,
    /// the person's motion since the last processed frame.
    ///
    /// The simulator's camera is rendered at the forecast size with square pixels, while the
    /// masks are the camera frame downsized (512 x 260 to 128 x 64 scales rows by 1.5 % less
    /// than columns); the recorded-frame mount assumes square pixels the same way. Both
    /// misplace ground points by about 1.5 % of their distance, far below the kerb's 9 %.
    fn static_inputs(
        &mut self,
        frame: &CameraFrame,
        semantic: &[u8],
        mw: usize,
        mh: usize,
    ) -> (StaticMasks, CameraMount, Option<Pose>) {
        let Some(v) = &frame.sim else {
            let c = &self.config.camera;
            let mount = CameraMount {
                intrinsics: Intrinsics::from_fov(mw, mh, c.hfov_deg.to_radians()),
                height_m: c.height_m,
                pitch_rad: c.pitch_deg.to_radians(),
                yaw_rad: 0.0,
            };
            return (scene::static_masks(semantic), mount, None);
        };
        let world = v.world;
        let cfg = CameraConfig {
            width: mw,
            height: mh,
            ..world.config.camera.clone()
        };
        let motion = self.previous_pose.map(|p| Pose {
            pos: (world.ego.pos - p.pos).in_frame(p.heading),
            heading: wrap_angle(world.ego.heading - p.heading),
        });
        self.previous_pose = Some(world.ego);
        match self.perception {
            PerceptionSource::GroundTruth => {
                // The exact scene masks (crossings included), as the shielded rollouts of
                // `wayguard_eval::shielded::shield_inputs` read them; no futures are cast.
                let gt = ground_truth(world, v.renderer, &cfg, v.appearance, 0);
                let mount =
                    CameraMount::of_camera(&gt.camera, gt.height_above_ground_m, world.ego.heading);
                (StaticMasks::from(gt.scene), mount, motion)
            }
            PerceptionSource::Learned(_) => {
                let camera = Renderer::camera(world, &cfg);
                let mount = CameraMount::of_camera(
                    &camera,
                    height_above_ground(world, &camera),
                    world.ego.heading,
                );
                (scene::static_masks(semantic), mount, motion)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_forecast::ForecastSpec;
    use wayguard_forecast::baselines::CopyLast;
    use wayguard_render::RendererCache;
    use wayguard_sim::{Env, Scenario};

    fn copy_last(step_s: f64) -> Box<dyn Forecaster> {
        Box::new(CopyLast::new(ForecastSpec {
            width: 128,
            height: 64,
            past: 16,
            future: 12,
            step_s,
            context: false,
        }))
    }

    /// What must repeat exactly between runs (timings may not).
    type Said = (Action, Option<Action>, Option<String>, Vec<String>, bool);

    /// Runs `decisions` decisions of a signalized-crossing episode through a ground-truth
    /// pipeline with the heuristic planner, the environment stepping on the advice, and
    /// returns what was said and done.
    fn episode(seed: u64, decisions: usize, config: GuideConfig) -> (Vec<Said>, LatencyReport) {
        let scenario = Scenario::load("signalized-crossing", None).unwrap();
        let mut env = Env::new(scenario).unwrap();
        let mut obs = env.reset(seed).unwrap();
        let world = env.world().unwrap();
        let params = world.ego_params;
        let step_s = world.config.timing.decision_s;
        let planner = wayguard_sim::policy::baseline("heuristic", params, 0).unwrap();
        let mut p = Pipeline::new(
            config,
            ShieldConfig::preset("tuned").unwrap(),
            params,
            PerceptionSource::GroundTruth,
            copy_last(step_s),
            Proposer::Planner(planner),
        )
        .unwrap();
        p.reset(seed);
        let appearance = Appearance::draw(seed);
        let mut renderers = RendererCache::default();
        let mut cam = env.config().camera.clone();
        (cam.width, cam.height) = (256, 130);
        let mut out = Vec::new();
        for _ in 0..decisions {
            let world = env.world().unwrap();
            let renderer = renderers.get(env.town());
            let render = renderer.render(world, &cam, &appearance);
            let frame = CameraFrame::simulated(SimView {
                render: &render,
                world,
                renderer,
                appearance: &appearance,
                observation: &obs,
            })
            .unwrap();
            let a = p.step(&frame, obs.time_s).unwrap();
            assert!(
                a.timings.stages().iter().all(Option::is_some),
                "{:?}",
                a.timings
            );
            out.push((
                a.executed,
                a.proposed,
                a.shield_reason.clone(),
                a.messages.iter().map(|m| m.text.clone()).collect(),
                a.health.available,
            ));
            let step = env.step(a.executed);
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        (out, p.latency())
    }

    fn offline() -> GuideConfig {
        GuideConfig::with_text("[pipeline]\nreal_time = false\n").unwrap()
    }

    /// Stops every time and keeps the road users it was shown.
    struct Spy(std::sync::Arc<std::sync::Mutex<Vec<Vec<wayguard_sim::episode::ActorState>>>>);

    impl EgoPolicy for Spy {
        fn name(&self) -> &'static str {
            "spy"
        }
        fn act(&mut self, obs: &wayguard_sim::Observation, _: &wayguard_sim::Town) -> Action {
            self.0.lock().unwrap().push(obs.actors.clone());
            Action::Stop
        }
    }

    /// Stops every time and keeps each raster it was handed, marking any act without a new one.
    struct RasterSpy {
        seen: std::sync::Arc<std::sync::Mutex<Vec<Option<Vec<f32>>>>>,
        pending: Option<Vec<f32>>,
    }

    impl EgoPolicy for RasterSpy {
        fn name(&self) -> &'static str {
            "raster spy"
        }
        fn act(&mut self, _: &wayguard_sim::Observation, _: &wayguard_sim::Town) -> Action {
            self.seen.lock().unwrap().push(self.pending.take());
            Action::Stop
        }
        fn reads_raster(&self) -> bool {
            true
        }
        fn set_raster(&mut self, raster: Vec<f32>) {
            self.pending = Some(raster);
        }
    }

    /// Runs the pipeline with `policy` on the learned observation (ground-truth perception,
    /// copy-last) for `decisions` decisions of a crowded sidewalk, the person standing still;
    /// returns the road users the simulator had at each decision, and where the person stood.
    fn stand_in_a_crowd(
        policy: Box<dyn EgoPolicy>,
        decisions: usize,
    ) -> (
        Vec<Vec<wayguard_sim::episode::ActorState>>,
        wayguard_core::math::Vec2,
    ) {
        let scenario = Scenario::load("crowded-sidewalk", None).unwrap();
        let mut env = Env::new(scenario).unwrap();
        let mut obs = env.reset(3).unwrap();
        let world = env.world().unwrap();
        let mut p = Pipeline::new(
            offline(),
            ShieldConfig::preset("tuned").unwrap(),
            world.ego_params,
            PerceptionSource::GroundTruth,
            copy_last(world.config.timing.decision_s),
            Proposer::Perceiving {
                policy,
                tracker: ActorTracker::default(),
            },
        )
        .unwrap();
        p.reset(3);
        let appearance = Appearance::draw(3);
        let mut renderers = RendererCache::default();
        let cam = env.config().camera.clone();
        let mut truth = Vec::new();
        for _ in 0..decisions {
            let world = env.world().unwrap();
            let renderer = renderers.get(env.town());
            let render = renderer.render(world, &cam, &appearance);
            let frame = CameraFrame::simulated(SimView {
                render: &render,
                world,
                renderer,
                appearance: &appearance,
                observation: &obs,
            })
            .unwrap();
            truth.push(obs.actors.clone());
            p.step(&frame, obs.time_s).unwrap();
            obs = env.step(Action::Stop).obs;
        }
        (truth, obs.ego.pos)
    }

    /// A multi-input policy on the learned observation gets, before every decision, the raster
    /// of the danger field the pipeline itself builds; on a crowded sidewalk people show.
    #[test]
    fn a_raster_policy_reads_the_pipelines_own_field() {
        use wayguard_rl::raster::{RASTER_CHANNELS, RASTER_SIZE};
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let spy = RasterSpy {
            seen: seen.clone(),
            pending: None,
        };
        stand_in_a_crowd(Box::new(spy), 12);
        let seen = seen.lock().unwrap();
        assert_eq!(seen.len(), 12);
        let cells = RASTER_SIZE * RASTER_SIZE;
        let mut with_people = 0;
        for r in seen.iter() {
            let r = r.as_ref().expect("a raster before every decision");
            assert_eq!(r.len(), RASTER_CHANNELS * cells);
            with_people += usize::from(r[5 * cells..6 * cells].iter().any(|&v| v > 0.5));
        }
        assert!(
            with_people > 0,
            "no person in 12 rasters of a crowded sidewalk"
        );
    }

    #[test]
    fn the_learned_observation_places_the_people_the_camera_sees() {
        let shown = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let (truth, person) = stand_in_a_crowd(Box::new(Spy(shown.clone())), 24);
        let shown = shown.lock().unwrap();
        assert_eq!(shown.len(), truth.len());
        // Each perceived walker within 12 m lies near some true one (placement under the
        // flat-ground model, blobs of people in a row merged); the tracker gives the second
        // sighting onwards a velocity.
        let mut errors = Vec::new();
        let mut moving = 0;
        for (seen, real) in shown.iter().zip(&truth) {
            for a in seen.iter().filter(|a| a.pos.distance(person) < 12.0) {
                let nearest = real
                    .iter()
                    .map(|r| r.pos.distance(a.pos))
                    .fold(f64::INFINITY, f64::min);
                errors.push(nearest);
                moving += usize::from(a.vel.norm() > 0.1);
            }
        }
        assert!(errors.len() >= 10, "only {} sightings", errors.len());
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        assert!(
            median < 1.0,
            "median placement error {median} m: {errors:?}"
        );
        assert!(moving > 0, "no perceived walker got a velocity");
    }

    #[test]
    fn the_same_seed_gives_the_same_advice() {
        let (a, report) = episode(7, 12, offline());
        let (b, _) = episode(7, 12, offline());
        assert_eq!(a, b);
        assert_eq!(a.len(), 12);
        assert!(a.iter().all(|s| s.4), "guidance stays available: {a:?}");
        assert_eq!((report.processed, report.dropped), (12, 0));
        assert_eq!(report.stages.len(), 8);
        assert!(report.end_to_end.p50_ms > 0.0);
        assert!(report.end_to_end.max_ms >= report.end_to_end.p95_ms);
    }

    /// A pipeline for recorded frames: a tiny untrained network, copy-last, FORWARD.
    fn learned() -> Pipeline {
        let device = wayguard_vision::Device::flex();
        let net = wayguard_vision::ModelConfig::tiny().init(&device);
        let panoptic = Panoptic::new(net, (64, 128), device);
        let scenario = Scenario::load("signalized-crossing", None).unwrap();
        let c = &scenario.variants[0];
        let ego = EgoParams::new(&c.ego, c.timing.decision_s);
        let mut p = Pipeline::new(
            GuideConfig::default(),
            ShieldConfig::preset("tuned").unwrap(),
            ego,
            PerceptionSource::Learned(Box::new(panoptic)),
            copy_last(c.timing.decision_s),
            Proposer::Forward,
        )
        .unwrap();
        p.reset(0);
        p
    }

    /// 128 x 64 grey with sharp vertical stripes: an image the watchdog accepts.
    fn stripes() -> Vec<u8> {
        (0..128 * 64)
            .flat_map(|i| [if (i % 128) / 4 % 2 == 0 { 60 } else { 190 }; 3])
            .collect()
    }

    #[test]
    fn a_black_frame_stops_with_guidance_unavailable() {
        let mut p = learned();
        let black = vec![0u8; 128 * 64 * 3];
        let a = p
            .step(&CameraFrame::new(128, 64, &black).unwrap(), 0.0)
            .unwrap();
        assert_eq!(a.executed, Action::Stop);
        assert!(!a.health.available && a.proposed.is_none() && a.view.is_none());
        assert_eq!(a.messages.len(), 1);
        assert_eq!(a.messages[0].text, "stop, guidance unavailable, too dark");
        assert_eq!(a.haptics[0].pattern, crate::haptics::UNAVAILABLE);
        // Only the watchdog and the cues ran.
        assert!(a.timings.of(PipelineStage::Watchdog).is_some());
        assert!(a.timings.of(PipelineStage::Cues).is_some());
        assert!(a.timings.stages()[1..7].iter().all(Option::is_none));
        assert!(a.audio_frame().unavailable);
        // A recorded frame has no simulator: privileged stages are refused by name.
        let mut gt = learned();
        gt.perception = PerceptionSource::GroundTruth;
        let e = gt.step(&CameraFrame::new(128, 64, &black).unwrap(), 0.0);
        assert!(
            e.unwrap_err()
                .to_string()
                .contains("ground-truth perception")
        );
    }

    #[test]
    fn a_frame_that_arrives_too_early_is_dropped_and_counted() {
        let mut p = learned();
        let rgb = stripes();
        let frame = CameraFrame::new(128, 64, &rgb).unwrap();
        let first = p.step(&frame, 10.0).unwrap();
        assert!(!first.dropped && first.proposed == Some(Action::Forward));
        // Every stage ran; an untrained network is unsure of everything, which the watchdog
        // reports as an unclear scene.
        assert!(first.timings.stages().iter().all(Option::is_some));
        assert_eq!(
            first.health.fault.as_ref().map(|f| f.spoken()),
            Some("scene unclear")
        );
        // The same instant: the pipeline is still busy with the first frame.
        let second = p.step(&frame, 10.0).unwrap();
        assert!(second.dropped && second.executed == first.executed);
        assert!(second.messages.is_empty() && second.view.is_none());
        let r = p.latency();
        assert_eq!((r.processed, r.dropped), (1, 1));
        // A frame a second later finds it idle again, and the watchdog found the gap.
        let third = p.step(&frame, 11.0).unwrap();
        assert!(!third.dropped && third.executed == Action::Stop);
        assert_eq!(
            third.health.fault.as_ref().map(|f| f.spoken()),
            Some("camera stopped")
        );
        assert_eq!(p.latency().processed, 2);
    }

    #[test]
    fn frames_are_checked_and_percentiles_are_nearest_rank() {
        assert!(CameraFrame::new(4, 4, &[0; 47]).is_err());
        assert!(CameraFrame::new(2, 8, &[0; 48]).is_err());
        let l = Latency::of(&[5.0, 1.0, 3.0, 2.0, 4.0]);
        assert_eq!((l.frames, l.p50_ms, l.p95_ms, l.max_ms), (5, 3.0, 5.0, 5.0));
        assert_eq!(Latency::of(&[]).max_ms, 0.0);
    }
}
