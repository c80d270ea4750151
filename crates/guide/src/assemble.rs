//! Assembling the pipeline: from a stage spec (which perception, which proposal, which
//! settings) and a models folder to a [`Pipeline`], with one note per stage on what it uses
//! and why (a model file that is absent gives its stand-in, and the note says so). The demo,
//! `bench guide`, the guide on recorded frames and the closed-loop evaluation all build their
//! pipelines here, so that each runs the same stages the same way; [`advise_live`] is one
//! live simulator frame through such a pipeline.

use crate::{Advice, CameraFrame, GuideConfig, PerceptionSource, Pipeline, Proposer, SimView};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use wayguard_core::EgoParams;
use wayguard_forecast::baselines::CopyLast;
use wayguard_forecast::{ConvGruForecaster, ForecastSpec, Forecaster};
use wayguard_render::Renderer;
use wayguard_render::shade::Appearance;
use wayguard_shield::ShieldConfig;
use wayguard_sim::policy::EgoPolicy;
use wayguard_sim::scenario::CameraConfig;
use wayguard_sim::world::World;
use wayguard_sim::{Env, Scenario};
use wayguard_vision::Device;
use wayguard_vision::onnx_runtime::Runtime;

/// The camera frame the pipeline reads: the perception network's input size.
pub const CAMERA_WIDTH: usize = 512;
pub const CAMERA_HEIGHT: usize = 260;
/// The forecaster's mask size when no model file says otherwise (the shield's 128 x 64).
const MASK_WIDTH: usize = 128;
const MASK_HEIGHT: usize = 64;

/// Where perception comes from in a live simulation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PerceptionChoice {
    /// The shipped network, where the models folder has it (else the ground truth, noted).
    Learned,
    /// The simulator's exact labels (privileged): the other stages with perfect perception.
    GroundTruth,
}

/// The stages of a pipeline on live simulator frames.
pub struct LiveStages {
    pub config: GuideConfig,
    pub shield: ShieldConfig,
    /// Folder of the shipped models: perception/perception.safetensors (with
    /// perception/signals.safetensors) and forecast/forecast.safetensors.
    pub models: PathBuf,
    pub perception: PerceptionChoice,
    /// The engine that runs the perception network.
    pub runtime: Runtime,
    /// The proposal's policy for a person of the given size and pace.
    pub policy: Box<dyn Fn(EgoParams) -> Box<dyn EgoPolicy>>,
    /// Whether the policy reads what perception sees (tracked between frames) rather than
    /// the simulator's state.
    pub learned_observation: bool,
}

/// The stages of a pipeline on recorded frames: learned perception (footage has no ground
/// truth), the forecaster of the models folder, and the FORWARD proposal.
pub struct RecordedStages {
    pub config: GuideConfig,
    pub shield: ShieldConfig,
    pub models: PathBuf,
    pub runtime: Runtime,
    /// Whether the real-time rule judges the measured wall time against the frames' time
    /// stamps (a folder of frames has no live clock).
    pub real_time: bool,
}

/// The panoptic network's file in a models folder.
pub fn perception_model(models: &Path) -> PathBuf {
    models.join("perception/perception.safetensors")
}

/// The panoptic network of `models` at the camera size, with its traffic-light classifier
/// where there is one, and a note on what it uses; `None` where the network's file is absent.
pub fn learned_perception(
    models: &Path,
    runtime: Runtime,
    device: &Device,
) -> Result<Option<(PerceptionSource, String)>> {
    let model = perception_model(models);
    if !model.is_file() {
        return Ok(None);
    }
    let (net, _) = wayguard_vision::checkpoint::load(&model, device)?;
    let mut p =
        wayguard_vision::infer::Panoptic::new(net, (CAMERA_HEIGHT, CAMERA_WIDTH), device.clone())
            .with_runtime(runtime, 0)
            .with_context(|| format!("{}: --runtime {}", model.display(), runtime.name()))?;
    let requested = runtime;
    let runtime = p.runtime();
    let signals = models.join("perception/signals.safetensors");
    // Said once, where the run starts: the pure-Rust engine is several times slower than
    // ONNX Runtime on a CPU, and `auto` falls back to it silently otherwise.
    let fallback = if requested == Runtime::Auto && runtime == Runtime::Flex {
        "; ONNX Runtime was not found, so the network runs in pure Rust: `pip install \
         onnxruntime` (or ORT_DYLIB_PATH=/path/to/libonnxruntime.so) makes it several times \
         faster"
    } else {
        ""
    };
    let note = if signals.is_file() {
        let net = wayguard_vision::traffic_light::load(&signals, device)?;
        p.signals = Some((net, wayguard_vision::traffic_light::Thresholds::default()));
        format!(
            "perception: learned, {} on {} with traffic lights from {}{fallback}",
            model.display(),
            runtime.name(),
            signals.display()
        )
    } else {
        format!(
            "perception: learned, {} on {} (no {}: no traffic-light states){fallback}",
            model.display(),
            runtime.name(),
            signals.display()
        )
    };
    Ok(Some((PerceptionSource::Learned(Box::new(p)), note)))
}

/// The ConvGRU of `models` or, where its file is absent, the copy-last baseline pushed every
/// `step_s`, and a note on which.
pub fn forecaster(
    models: &Path,
    step_s: f64,
    device: &Device,
) -> Result<(Box<dyn Forecaster>, String)> {
    let model = models.join("forecast/forecast.safetensors");
    if model.is_file() {
        let f = ConvGruForecaster::load(&model, None, device)?;
        return Ok((
            Box::new(f),
            format!("forecast: convgru, {}", model.display()),
        ));
    }
    let note = format!(
        "forecast: copy_last baseline (every future step is the last mask), because {} does \
         not exist",
        model.display()
    );
    let spec = ForecastSpec {
        width: MASK_WIDTH,
        height: MASK_HEIGHT,
        past: 16,
        future: 12,
        step_s,
        context: false,
    };
    Ok((Box::new(CopyLast::new(spec)), note))
}

/// A pipeline for live simulator frames of `world`'s person, with a note per stage on what
/// it uses and why.
pub fn live_pipeline(
    stages: &LiveStages,
    world: &World,
    real_time: bool,
) -> Result<(Pipeline, Vec<String>)> {
    let (mut config, shield) = (stages.config.clone(), stages.shield.clone());
    config.pipeline.real_time &= real_time;
    let device = Device::flex();
    let mut notes = Vec::new();
    let learned = match stages.perception {
        PerceptionChoice::Learned => learned_perception(&stages.models, stages.runtime, &device)?,
        PerceptionChoice::GroundTruth => None,
    };
    let perception = match learned {
        Some((p, note)) => {
            notes.push(note);
            p
        }
        None if stages.perception == PerceptionChoice::GroundTruth => {
            notes.push(
                "perception: ground truth (privileged: the simulator's exact labels), as \
                 --perception ground-truth asks"
                    .into(),
            );
            PerceptionSource::GroundTruth
        }
        None => {
            notes.push(format!(
                "perception: ground truth (privileged: the simulator's exact labels), because \
                 {} does not exist",
                perception_model(&stages.models).display()
            ));
            PerceptionSource::GroundTruth
        }
    };
    let (forecaster, note) = forecaster(&stages.models, world.config.timing.decision_s, &device)?;
    notes.push(note);
    notes.push(if config.tracker.enabled {
        "world model: road users tracked on the ground, their predicted places given to the \
         shield beside the forecast ([tracker] of the guide config)"
            .into()
    } else {
        "world model: off ([tracker] enabled = false): the shield sees the forecast alone".into()
    });
    let planner = (stages.policy)(world.ego_params);
    let proposer = if stages.learned_observation {
        Proposer::Perceiving {
            policy: planner,
            tracker: Default::default(),
        }
    } else {
        Proposer::Planner(planner)
    };
    let pipeline = Pipeline::new(
        config,
        shield,
        world.ego_params,
        perception,
        forecaster,
        proposer,
    )?;
    notes.push(format!("proposal: {}", pipeline.sources().proposal));
    notes.push("camera mount: the simulator's head camera".into());
    Ok((pipeline, notes))
}

/// The guided person's size and pace: configs/sim.toml's `[ego]`, which no scenario preset
/// changes, deciding once a frame.
fn person(decision_s: f64) -> Result<EgoParams> {
    let scenario = Scenario::load("signalized-crossing", None)?;
    Ok(EgoParams::new(&scenario.variants[0].ego, decision_s))
}

/// A pipeline for recorded frames at `fps` frames a second, with a note per stage on what it
/// uses.
pub fn recorded_pipeline(stages: &RecordedStages, fps: f64) -> Result<(Pipeline, Vec<String>)> {
    let period_s = 1.0 / fps;
    let (mut config, shield) = (stages.config.clone(), stages.shield.clone());
    // A folder of frames has no live clock: the flag, not the config, says whether the
    // real-time rule judges the measured wall time against the frames' time stamps.
    config.pipeline.real_time = stages.real_time;
    let gap = config.watchdog.max_frame_gap_s;
    if period_s > gap {
        bail!(
            "--fps {}: frames {period_s:.3} s apart exceed the watchdog's max_frame_gap_s of \
             {gap} s, so every frame would end in \"guidance unavailable, camera stopped\"; \
             give the footage's real rate (at least {:.2} frames/s) or raise \
             watchdog.max_frame_gap_s with --guide-config",
            fps,
            1.0 / gap
        );
    }
    let device = Device::flex();
    let model = perception_model(&stages.models);
    let Some((perception, perception_note)) =
        learned_perception(&stages.models, stages.runtime, &device)?
    else {
        bail!(
            "{} does not exist: recorded frames need the trained perception network (real \
             footage has no ground truth to stand in); train one with `wayguard train \
             perception` or point --models at the folder that holds it",
            model.display()
        );
    };
    let (forecaster, forecast_note) = forecaster(&stages.models, period_s, &device)?;
    let mut notes = vec![perception_note, forecast_note];
    let step_s = forecaster.spec().step_s;
    if (step_s - period_s).abs() > 1e-6 {
        notes.push(format!(
            "forecast: the model steps {step_s} s but the frames are {period_s} s apart, so \
             its forecast times are off by a factor {:.2}",
            period_s / step_s
        ));
    }
    notes.push(
        "proposal: constant FORWARD (the RL policy is not wired into the guide yet): the \
         shield alone decides when to stop or turn"
            .into(),
    );
    let c = &config.camera;
    notes.push(format!(
        "camera mount: [camera] of the guide config, {} m high, pitch {} deg, horizontal \
         field of view {} deg (set the recording camera's with --guide-config)",
        c.height_m, c.pitch_deg, c.hfov_deg
    ));
    notes.push(if stages.real_time {
        "real-time rule: on (--real-time): frames that arrive while the pipeline is busy are \
         dropped"
            .into()
    } else {
        "real-time rule: off: every frame is processed (--real-time drops the frames that \
         arrive while the pipeline is busy)"
            .into()
    });
    let pipeline = Pipeline::new(
        config,
        shield,
        person(period_s)?,
        perception,
        forecaster,
        Proposer::Forward,
    )?;
    Ok((pipeline, notes))
}

/// The head camera's view of `env`'s world now, and the pipeline's advice for it at `t`
/// (seconds on the camera's clock).
pub fn advise_live(
    pipeline: &mut Pipeline,
    env: &Env,
    renderer: &Renderer,
    camera: &CameraConfig,
    appearance: &Appearance,
    obs: &wayguard_sim::Observation,
    t: f64,
) -> Result<(Advice, wayguard_render::RenderedFrame)> {
    let world = env.world().context("world after reset")?;
    let render = renderer.render(world, camera, appearance);
    let frame = CameraFrame::simulated(SimView {
        render: &render,
        world,
        renderer,
        appearance,
        observation: obs,
    })?;
    let advice = pipeline.step(&frame, t)?;
    Ok((advice, render))
}

/// The head camera of `env` at the perception network's input size.
pub fn camera_config(env: &Env) -> CameraConfig {
    CameraConfig {
        width: CAMERA_WIDTH,
        height: CAMERA_HEIGHT,
        ..env.config().camera.clone()
    }
}
