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

mod advice;
mod frame;
mod latency;
mod sources;
/// The shield's reading of the perceived pedestrian signal: WALK only when the classifier says
/// so; a stop or wait (flashing) state is DON'T WALK; unknown is no signal in view, so the
/// crossing rule stays out of the way of a classifier that cannot tell.
fn shield_signal(
    state: Option<wayguard_vision::traffic_light::LightState>,
) -> Option<wayguard_shield::PedestrianSignal> {
    use wayguard_shield::PedestrianSignal;
    use wayguard_vision::traffic_light::LightState;
    match state? {
        LightState::Go => Some(PedestrianSignal::Walk),
        LightState::Stop | LightState::Wait => Some(PedestrianSignal::DontWalk),
        LightState::Unknown => None,
    }
}

#[cfg(test)]
mod tests;

pub use advice::{Advice, View};
pub use frame::{CameraFrame, SimView};
use latency::LatencyLog;
pub use latency::{Latency, LatencyReport, PipelineStage, StageLatency, StageTimes};
pub use sources::{PerceptionSource, Proposer, Sources};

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
                pedestrian_signal: shield_signal(pedestrian_signal(&panoptic.lights)),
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
        let motion = self.previous_pose.map(|p| world.ego.since(p));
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
