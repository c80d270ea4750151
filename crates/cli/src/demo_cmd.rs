//! `wayguard demo` and `wayguard bench guide`: one simulator episode (or a run of frames)
//! through the guide's real-time pipeline, camera frame to cue. The stage loading and the
//! outputs ([`Recorder`], [`summary_sections`]) serve `wayguard guide` too.

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use wayguard_forecast::baselines::CopyLast;
use wayguard_forecast::{ConvGruForecaster, ForecastSpec, Forecaster};
use wayguard_guide::picture::advice_picture;
use wayguard_guide::{
    Advice, AudioFrame, AudioTrack, Frame, GuideConfig, LatencyReport, PerceptionSource, Pipeline,
    Proposer, SimView,
};
use wayguard_render::Renderer;
use wayguard_render::shade::Appearance;
use wayguard_render::topdown::{Marker, SnapshotOptions, save_png};
use wayguard_shield::ShieldConfig;
use wayguard_sim::scenario::CameraConfig;
use wayguard_sim::world::World;
use wayguard_sim::{Env, Scenario, derive_seed};
use wayguard_vision::Device;

/// The camera frame the pipeline reads: the perception network's input size.
const CAMERA_WIDTH: usize = 512;
const CAMERA_HEIGHT: usize = 260;
/// The forecaster's mask size when no model file says otherwise (the shield's 128 x 64).
const MASK_WIDTH: usize = 128;
const MASK_HEIGHT: usize = 64;

/// Where the stages' models and settings come from.
#[derive(Args)]
pub struct StageArgs {
    /// Folder of the shipped models: perception/perception.safetensors (with
    /// perception/signals.safetensors for traffic lights) and forecast/forecast.safetensors.
    /// Without the perception model the simulator's exact labels stand in (ground truth,
    /// privileged); without the forecast model the copy-last baseline does.
    #[arg(long, default_value = "models")]
    pub(crate) models: PathBuf,
    /// The proposal the shield judges: a simulator baseline (heuristic: the classical planner)
    /// or a trained policy file (`wayguard train policy`), whose logits the shield reads. Both
    /// read the simulator's state (privileged).
    #[arg(long, default_value = "heuristic")]
    pub(crate) policy: String,
    /// What the policy reads: privileged (the simulator's state of every road user and
    /// signal) or learned (the road users and signal perception sees, tracked between frames;
    /// the route from navigation).
    #[arg(long, default_value = "privileged", value_parser = ["privileged", "learned"])]
    pub(crate) obs: String,
    /// Perception: learned (the shipped network, where models/ has it) or ground-truth (the
    /// simulator's exact labels, privileged: the other stages as they would run with perfect
    /// perception).
    #[arg(long, default_value = "learned", value_parser = ["learned", "ground-truth"])]
    pub(crate) perception: String,
    #[command(flatten)]
    pub(crate) configs: ConfigArgs,
}

/// The guide's and the shield's settings.
#[derive(Args)]
pub struct ConfigArgs {
    /// TOML file merged over configs/guide.toml.
    #[arg(long)]
    pub(crate) guide_config: Option<PathBuf>,
    /// Shield preset: tuned (thresholds 0.2 / 0.6) or spec (0.1 / 0.5).
    #[arg(long, default_value = "tuned")]
    pub(crate) shield_preset: String,
    /// Engine that runs the perception network: flex (burn, pure Rust), onnx (the same
    /// network exported in memory and run by ONNX Runtime, loaded from ORT_DYLIB_PATH or a
    /// pip-installed onnxruntime; several times faster on a CPU), or auto (onnx where ONNX
    /// Runtime loads, else flex).
    #[arg(long, default_value = "auto")]
    pub(crate) runtime: wayguard_vision::onnx_runtime::Runtime,
}

impl ConfigArgs {
    pub(crate) fn load(&self) -> Result<(GuideConfig, ShieldConfig)> {
        Ok((
            GuideConfig::load(self.guide_config.as_deref())?,
            ShieldConfig::load(&self.shield_preset, None)?,
        ))
    }
}

#[derive(Args)]
pub struct DemoArgs {
    /// Scenario preset (see `wayguard sim scenarios`).
    #[arg(long, default_value = "signalized-crossing")]
    scenario: String,
    /// Seed: the episode is episode 0 of `sim run --seed <seed>`.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder: frames/NNNN.png, map.png, cues.jsonl, cues.wav, summary.md, and
    /// speech.wav where espeak-ng is on PATH.
    #[arg(long, default_value = "demo-out")]
    out: PathBuf,
    /// Stop after this many decisions (default: when the episode ends).
    #[arg(long)]
    max_decisions: Option<usize>,
    #[command(flatten)]
    stages: StageArgs,
}

#[derive(Args)]
pub struct BenchGuideArgs {
    /// Scenario whose episodes give the frames.
    #[arg(long, default_value = "signalized-crossing")]
    scenario: String,
    /// Frames to time (every one is processed: the real-time rule is off).
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Base seed of the episodes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    stages: StageArgs,
}

/// The panoptic network's file in a models folder.
pub(crate) fn perception_model(models: &Path) -> PathBuf {
    models.join("perception/perception.safetensors")
}

/// The panoptic network of `models` at the camera size, with its traffic-light classifier
/// where there is one, and a note on what it uses; `None` where the network's file is absent.
pub(crate) fn learned_perception(
    models: &Path,
    runtime: wayguard_vision::onnx_runtime::Runtime,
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
    let runtime = p.runtime();
    let signals = models.join("perception/signals.safetensors");
    let note = if signals.is_file() {
        let net = wayguard_vision::signal::load(&signals, device)?;
        p.signals = Some((net, wayguard_vision::signal::Thresholds::default()));
        format!(
            "perception: learned, {} on {} with traffic lights from {}",
            model.display(),
            runtime.name(),
            signals.display()
        )
    } else {
        format!(
            "perception: learned, {} on {} (no {}: no traffic-light states)",
            model.display(),
            runtime.name(),
            signals.display()
        )
    };
    Ok(Some((PerceptionSource::Learned(Box::new(p)), note)))
}

/// The ConvGRU of `models` or, where its file is absent, the copy-last baseline pushed every
/// `step_s`, and a note on which.
pub(crate) fn forecaster(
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
pub(crate) fn build_pipeline(
    stages: &StageArgs,
    world: &World,
    real_time: bool,
) -> Result<(Pipeline, Vec<String>)> {
    let (mut config, shield) = stages.configs.load()?;
    config.pipeline.real_time &= real_time;
    let device = Device::flex();
    let mut notes = Vec::new();
    let learned = match stages.perception.as_str() {
        "learned" => learned_perception(&stages.models, stages.configs.runtime, &device)?,
        _ => None,
    };
    let perception = match learned {
        Some((p, note)) => {
            notes.push(note);
            p
        }
        None if stages.perception != "learned" => {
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
    let planner =
        wayguard_eval::rollout::PolicySource::parse(&stages.policy)?.make(world.ego_params);
    let proposer = match stages.obs.as_str() {
        "learned" => Proposer::Perceiving {
            policy: planner,
            tracker: Default::default(),
        },
        _ => Proposer::Planner(planner),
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

/// The head camera's view of `env`'s world now, and the pipeline's advice for it at `t`
/// (seconds on the camera's clock).
pub(crate) fn advise_live(
    pipeline: &mut Pipeline,
    env: &Env,
    renderer: &Renderer,
    camera: &CameraConfig,
    appearance: &Appearance,
    obs: &wayguard_sim::Observation,
    t: f64,
) -> Result<(Advice, wayguard_render::Frame)> {
    let world = env.world().context("world after reset")?;
    let render = renderer.render(world, camera, appearance);
    let frame = Frame::simulated(SimView {
        render: &render,
        world,
        renderer,
        appearance,
        observation: obs,
    })?;
    let advice = pipeline.step(&frame, t)?;
    Ok((advice, render))
}

pub(crate) fn camera_config(env: &Env) -> CameraConfig {
    CameraConfig {
        width: CAMERA_WIDTH,
        height: CAMERA_HEIGHT,
        ..env.config().camera.clone()
    }
}

/// Creates `dir` (and `dir/frames`), naming it in the error.
fn create_out(dir: &Path) -> Result<PathBuf> {
    if dir.exists() && !dir.is_dir() {
        bail!("--out {}: exists and is not a folder", dir.display());
    }
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).with_context(|| {
        format!(
            "--out {}: cannot create {}",
            dir.display(),
            frames.display()
        )
    })?;
    Ok(frames)
}

/// A message as JSON with the haptic patterns it plays (`haptics`).
pub(crate) fn message_json(m: &wayguard_guide::Message) -> Result<serde_json::Value> {
    let mut v = serde_json::to_value(m)?;
    let patterns: Vec<&str> = wayguard_guide::haptics::for_message(m)
        .iter()
        .map(|h| h.pattern.name)
        .collect();
    v["haptics"] = serde_json::json!(patterns);
    Ok(v)
}

/// One line of cues.jsonl: the message with the haptic patterns it plays.
fn cue_line(m: &wayguard_guide::Message) -> Result<String> {
    Ok(serde_json::to_string(&message_json(m)?)?)
}

/// A shield override, for the summaries.
#[derive(serde::Serialize)]
pub(crate) struct Intervention {
    frame: usize,
    t_s: f64,
    proposed: String,
    executed: String,
    stage: String,
    reason: String,
}

/// What the advice written so far said, for the summaries.
#[derive(Default)]
struct Tally {
    interventions: Vec<Intervention>,
    /// Decisions (frames) whose advice had guidance unavailable.
    unavailable: usize,
    messages: usize,
}

/// What the summaries of `demo` and `guide` both report of a run, and its wall time.
#[derive(serde::Serialize)]
pub(crate) struct RunReport {
    /// The spoken track (speech.wav); `None` without espeak-ng.
    pub(crate) speech: Option<wayguard_guide::speech::SpeechTrack>,
    pub(crate) sources: Vec<String>,
    pub(crate) latency: LatencyReport,
    pub(crate) interventions: Vec<Intervention>,
    pub(crate) unavailable_decisions: usize,
    pub(crate) messages: usize,
    pub(crate) wall_s: f64,
}

/// The outputs of a run of frames through the pipeline, written as the advice comes:
/// frames/NNNN.png (the annotated camera frames), cues.jsonl and cues.wav, with the tally
/// that summary.md reports. `demo` and `guide` share it.
pub(crate) struct Recorder {
    frames: PathBuf,
    cues_path: PathBuf,
    cues: std::io::BufWriter<std::fs::File>,
    track: AudioTrack<std::io::BufWriter<std::fs::File>>,
    frame_s: f64,
    tally: Tally,
    /// Every message so far, for the spoken track.
    spoken: Vec<wayguard_guide::Message>,
    speech_path: PathBuf,
    sample_rate_hz: u32,
    words_per_minute: u32,
}

impl Recorder {
    /// Creates `out` with its frames/ folder, cues.jsonl and cues.wav (as `config` says).
    pub(crate) fn create(out: &Path, config: &GuideConfig) -> Result<Self> {
        let frames = create_out(out)?;
        let track =
            AudioTrack::create(&out.join("cues.wav"), config.audio.clone(), config.hazards)?;
        let cues_path = out.join("cues.jsonl");
        let cues = std::io::BufWriter::new(
            std::fs::File::create(&cues_path)
                .with_context(|| format!("cannot create {}", cues_path.display()))?,
        );
        Ok(Self {
            frames,
            cues_path,
            cues,
            track,
            frame_s: config.audio.frame_s,
            tally: Tally::default(),
            spoken: Vec::new(),
            speech_path: out.join("speech.wav"),
            sample_rate_hz: config.audio.sample_rate_hz,
            words_per_minute: (config.cues.speech_words_per_s * 60.0).round() as u32,
        })
    }

    /// Writes the advice for camera frame number `index` (`rgb`, `width` x `height`): its
    /// picture as frames/`index`.png and its messages as cue lines, and counts it.
    pub(crate) fn advice(
        &mut self,
        index: usize,
        rgb: &[u8],
        width: usize,
        height: usize,
        advice: &Advice,
    ) -> Result<()> {
        let pic = advice_picture(rgb, width, height, advice);
        wayguard_core::image::write_rgb(
            &self.frames.join(format!("{index:04}.png")),
            pic.width,
            pic.height,
            &pic.rgb,
        )?;
        for m in &advice.messages {
            writeln!(self.cues, "{}", cue_line(m)?)
                .with_context(|| format!("cannot write {}", self.cues_path.display()))?;
        }
        self.spoken.extend(advice.messages.iter().cloned());
        let t = &mut self.tally;
        t.messages += advice.messages.len();
        t.unavailable += usize::from(!advice.health.available);
        if let (Some(d), Some(reason)) = (&advice.decision, &advice.shield_reason) {
            t.interventions.push(Intervention {
                frame: index,
                t_s: advice.t_s,
                proposed: d.proposed.name().into(),
                executed: advice.executed.name().into(),
                stage: d.stage.map_or("-", |s| s.name()).into(),
                reason: reason.clone(),
            });
        }
        Ok(())
    }

    /// Extends the audio track to `until_s` (whole audio frames, so up to one frame past it)
    /// sounding `frame`: each advice sounds until the next.
    pub(crate) fn sound_until(&mut self, frame: &AudioFrame, until_s: f64) -> Result<()> {
        while (self.track.frames() as f64) * self.frame_s < until_s - 1e-9 {
            self.track.push_frame(frame)?;
        }
        Ok(())
    }

    /// Flushes the cue lines, closes the audio track and reports the run of `pipeline`
    /// (whose stages `sources` describe), begun at `started`.
    pub(crate) fn finish(
        mut self,
        pipeline: &Pipeline,
        sources: Vec<String>,
        started: std::time::Instant,
    ) -> Result<RunReport> {
        self.cues
            .flush()
            .with_context(|| format!("cannot write {}", self.cues_path.display()))?;
        let duration_s = self.track.frames() as f64 * self.frame_s;
        self.track.finish()?;
        let speech = wayguard_guide::speech::write_track(
            &self.spoken,
            duration_s,
            self.sample_rate_hz,
            self.words_per_minute,
            &self.speech_path,
        )?;
        let t = self.tally;
        Ok(RunReport {
            speech,
            sources,
            latency: pipeline.latency(),
            interventions: t.interventions,
            unavailable_decisions: t.unavailable,
            messages: t.messages,
            wall_s: started.elapsed().as_secs_f64(),
        })
    }
}

/// Writes `markdown` to `out`/summary.md and, with `--json`, prints `summary`.
pub(crate) fn write_summary(
    out: &Path,
    markdown: &str,
    summary: &impl serde::Serialize,
    json: bool,
) -> Result<()> {
    let md = out.join("summary.md");
    std::fs::write(&md, markdown).with_context(|| format!("cannot write {}", md.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(summary)?);
    }
    Ok(())
}

/// What the demo did, for the summary and `--json`.
#[derive(serde::Serialize)]
struct DemoSummary {
    scenario: String,
    seed: u64,
    decisions: usize,
    simulated_s: f64,
    outcome: String,
    #[serde(flatten)]
    run: RunReport,
}

pub fn demo(a: DemoArgs, json: bool) -> Result<()> {
    let started = std::time::Instant::now();
    let scenario = Scenario::load(&a.scenario, None)?;
    if a.max_decisions == Some(0) {
        bail!("--max-decisions must be at least 1");
    }
    // A bad --out is refused before the episode and the models are set up.
    create_out(&a.out)?;
    let mut env = Env::new(scenario)?;
    let env_seed = derive_seed(a.seed, 0, 0);
    let mut obs = env.reset(env_seed)?;
    let world = env.world().context("world after reset")?;
    let (mut pipeline, notes) = build_pipeline(&a.stages, world, true)?;
    pipeline.reset(derive_seed(a.seed, 1, 0));
    if !json {
        for n in &notes {
            println!("{n}");
        }
    }
    let step_s = world.config.timing.decision_s;
    let renderer = Renderer::new(std::sync::Arc::clone(env.town()));
    let appearance = Appearance::draw(env_seed);
    let cam = camera_config(&env);
    let mut recorder = Recorder::create(&a.out, pipeline.config())?;
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("demo {spinner} {pos} decisions, {msg} ({elapsed})")
            .expect("valid template"),
    );
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut trail = vec![obs.ego.pos];
    let mut markers = Vec::new();
    let mut decisions = 0usize;
    let mut ended = None;
    let start_s = obs.time_s;
    loop {
        // Seconds since the episode began (the world's clock starts after a warm-up), so that
        // frame i, the cues and the audio track share one time line; the clock sums 50 ms
        // ticks, and microseconds are all a reader needs.
        let t = ((obs.time_s - start_s) * 1e6).round() / 1e6;
        let (advice, render) =
            advise_live(&mut pipeline, &env, &renderer, &cam, &appearance, &obs, t)?;
        recorder.advice(
            decisions,
            &render.rgb,
            render.width(),
            render.height(),
            &advice,
        )?;
        recorder.sound_until(&advice.audio_frame(), t + step_s)?;
        decisions += 1;
        bar.set_position(decisions as u64);
        bar.set_message(format!("t = {t:.1} s"));
        let step = env.step(advice.executed);
        markers.extend(Marker::from_step(&step));
        obs = step.obs;
        trail.push(obs.ego.pos);
        if step.terminated || step.truncated {
            ended = Some(step.info.outcome);
            break;
        }
        if a.max_decisions.is_some_and(|n| decisions >= n) {
            break;
        }
    }
    bar.finish_and_clear();
    let run = recorder.finish(&pipeline, notes, started)?;
    let outcome = match ended {
        Some(Some(o)) => format!("{o:?}"),
        Some(None) => "ended".into(),
        None => "cut short by --max-decisions".into(),
    };
    let world = env.world().context("world after reset")?;
    // The map around the walk: the path's bounding square with a margin.
    let (lo, hi) = trail.iter().fold((trail[0], trail[0]), |(lo, hi), p| {
        (
            wayguard_core::math::Vec2::new(lo.x.min(p.x), lo.y.min(p.y)),
            wayguard_core::math::Vec2::new(hi.x.max(p.x), hi.y.max(p.y)),
        )
    });
    let centre = (lo + hi) * 0.5;
    let half = 0.5 * (hi.x - lo.x).max(hi.y - lo.y) + 20.0;
    let map = a.out.join("map.png");
    save_png(
        world,
        env.route().map(|t| &t.route),
        &SnapshotOptions {
            pixels_per_m: 6.0,
            crop: Some((centre, half)),
            trail,
            markers,
            title: format!(
                "demo {}  seed {}  t = {:.1} s  {}",
                env.config().name,
                a.seed,
                world.time,
                outcome
            ),
        },
        &map,
    )?;
    let summary = DemoSummary {
        scenario: env.config().name.clone(),
        seed: a.seed,
        decisions,
        simulated_s: decisions as f64 * step_s,
        outcome,
        run,
    };
    write_summary(&a.out, &summary_markdown(&summary, &env), &summary, json)?;
    if !json {
        let r = &summary.run;
        println!(
            "{} decisions ({:.1} s simulated, {:.1} s wall): {}; {} interventions, {} messages, \
             {} frames dropped; end to end p50 {:.1} ms, p95 {:.1} ms",
            summary.decisions,
            summary.simulated_s,
            r.wall_s,
            summary.outcome,
            r.interventions.len(),
            r.messages,
            r.latency.dropped,
            r.latency.end_to_end.p50_ms,
            r.latency.end_to_end.p95_ms
        );
        println!(
            "wrote {} (frames/, map.png, cues.jsonl, cues.wav, speech.wav with espeak-ng, summary.md)",
            a.out.display()
        );
    }
    Ok(())
}

fn latency_table(out: &mut String, l: &LatencyReport) {
    let _ = writeln!(out, "| stage | frames | p50 ms | p95 ms | max ms |");
    let _ = writeln!(out, "|---|---|---|---|---|");
    for s in &l.stages {
        let _ = writeln!(
            out,
            "| {} | {} | {:.2} | {:.2} | {:.2} |",
            s.stage.name(),
            s.latency.frames,
            s.latency.p50_ms,
            s.latency.p95_ms,
            s.latency.max_ms
        );
    }
    let e = &l.end_to_end;
    let _ = writeln!(
        out,
        "| **end to end** | {} | {:.2} | {:.2} | {:.2} |",
        e.frames, e.p50_ms, e.p95_ms, e.max_ms
    );
}

/// The sections of summary.md that `demo` and `guide` share: the stage sources, the latency
/// (`uncounted` says what the frames cost before the pipeline, which is not timed) and the
/// shield's interventions.
pub(crate) fn summary_sections(out: &mut String, run: &RunReport, uncounted: &str) {
    let _ = writeln!(
        out,
        "- messages spoken: {}; decisions with guidance unavailable: {}",
        run.messages, run.unavailable_decisions
    );
    let _ = match &run.speech {
        Some(s) => writeln!(
            out,
            "- speech.wav: the messages spoken by {} ({} cut by a more urgent one or the end)",
            wayguard_guide::speech::ESPEAK,
            s.cut
        ),
        None => writeln!(
            out,
            "- no speech.wav: {} is not on PATH (the messages' text and times are in \
             cues.jsonl)",
            wayguard_guide::speech::ESPEAK
        ),
    };
    let _ = writeln!(out, "- wall time: {:.1} s\n", run.wall_s);
    let _ = writeln!(out, "## Stage sources\n");
    for n in &run.sources {
        let _ = writeln!(out, "- {n}");
    }
    let l = &run.latency;
    let _ = writeln!(
        out,
        "\n## Latency\n\nBudget {:.0} ms end to end: {} of {} processed frames over it; {} \
         frames dropped by the real-time rule (arrived while the pipeline was busy). \
         {uncounted}\n",
        l.budget_ms, l.over_budget, l.processed, l.dropped
    );
    latency_table(out, l);
    let interventions = &run.interventions;
    let _ = writeln!(out, "\n## Shield interventions ({})\n", interventions.len());
    if interventions.is_empty() {
        let _ = writeln!(out, "None: every proposal was executed.");
    } else {
        let _ = writeln!(
            out,
            "| frame | t s | proposed | executed | stage | reason |"
        );
        let _ = writeln!(out, "|---|---|---|---|---|---|");
        for i in interventions {
            let _ = writeln!(
                out,
                "| {:04} | {:.2} | {} | {} | {} | {} |",
                i.frame,
                i.t_s,
                i.proposed,
                i.executed,
                i.stage,
                i.reason.replace('|', "/")
            );
        }
    }
}

fn summary_markdown(s: &DemoSummary, env: &Env) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# wayguard demo: {}, seed {}\n", s.scenario, s.seed);
    let st = env.stats();
    let _ = writeln!(
        out,
        "- outcome: {} after {} decisions ({:.1} s simulated; {:.1} m walked of a {:.1} m \
         route; collisions {}, TTC conflicts {})",
        s.outcome,
        s.decisions,
        s.simulated_s,
        st.distance_m,
        st.route_length_m,
        st.collisions(),
        st.ttc_conflicts
    );
    summary_sections(
        &mut out,
        &s.run,
        "The simulator's rendering is not counted.",
    );
    out
}

pub fn bench(a: BenchGuideArgs, json: bool) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let scenario = Scenario::load(&a.scenario, None)?;
    let mut env = Env::new(scenario)?;
    let mut episode = 0;
    let mut obs = env.reset(derive_seed(a.seed, 0, episode))?;
    let world = env.world().context("world after reset")?;
    let (mut pipeline, notes) = build_pipeline(&a.stages, world, false)?;
    pipeline.reset(derive_seed(a.seed, 1, episode));
    let renderer = Renderer::new(std::sync::Arc::clone(env.town()));
    let cam = camera_config(&env);
    let mut appearance = Appearance::draw(derive_seed(a.seed, 0, episode));
    let bar = crate::sim_cmd::progress(a.frames as u64, "bench guide");
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut total_ms = 0.0;
    for _ in 0..a.frames {
        let (advice, _) = advise_live(
            &mut pipeline,
            &env,
            &renderer,
            &cam,
            &appearance,
            &obs,
            obs.time_s,
        )?;
        total_ms += advice.timings.total_ms;
        bar.inc(1);
        let step = env.step(advice.executed);
        obs = step.obs;
        if step.terminated || step.truncated {
            episode += 1;
            let seed = derive_seed(a.seed, 0, episode);
            obs = env.reset(seed)?;
            appearance = Appearance::draw(seed);
            pipeline.reset(derive_seed(a.seed, 1, episode));
        }
    }
    bar.finish_and_clear();
    let l = pipeline.latency();
    let fps = l.processed as f64 / (total_ms * 1e-3);
    let rss = wayguard_eval::bench::peak_rss_mib();
    if json {
        let stages: serde_json::Map<String, serde_json::Value> = l
            .stages
            .iter()
            .map(|s| {
                (
                    s.stage.name().to_owned(),
                    serde_json::json!({
                        "p50_ms": s.latency.p50_ms,
                        "p95_ms": s.latency.p95_ms,
                        "max_ms": s.latency.max_ms,
                        "frames": s.latency.frames,
                    }),
                )
            })
            .collect();
        let out = serde_json::json!({
            "scenario": env.config().name,
            "frames": l.processed,
            "width": CAMERA_WIDTH,
            "height": CAMERA_HEIGHT,
            "p50_ms": l.end_to_end.p50_ms,
            "p95_ms": l.end_to_end.p95_ms,
            "max_ms": l.end_to_end.max_ms,
            "fps": fps,
            "peak_rss_mib": rss,
            "stages": stages,
            "sources": notes,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    for n in &notes {
        println!("{n}");
    }
    println!(
        "{} frames of {}x{} from {} (rendering not counted), one thread of the pipeline",
        l.processed,
        CAMERA_WIDTH,
        CAMERA_HEIGHT,
        env.config().name
    );
    let mut table = String::new();
    latency_table(&mut table, &l);
    print!("{table}");
    println!(
        "{fps:.1} frames/s; peak RSS {}",
        rss.map_or("unknown".into(), |m| format!("{m:.0} MiB"))
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_demo_writes_every_output() {
        let dir = std::env::temp_dir().join(format!("wayguard-demo-cli-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let args = |out: PathBuf| DemoArgs {
            scenario: "signalized-crossing".into(),
            seed: 1,
            out,
            max_decisions: Some(3),
            stages: StageArgs {
                // No models there: ground-truth perception and copy-last, whatever ships.
                models: dir.join("no-models"),
                policy: "heuristic".into(),
                obs: "privileged".into(),
                perception: "learned".into(),
                configs: ConfigArgs {
                    guide_config: None,
                    shield_preset: "tuned".into(),
                    runtime: wayguard_vision::onnx_runtime::Runtime::Auto,
                },
            },
        };
        demo(args(dir.join("out")), true).unwrap();
        let out = dir.join("out");
        for f in [
            "frames/0000.png",
            "frames/0002.png",
            "map.png",
            "cues.jsonl",
            "cues.wav",
            "summary.md",
        ] {
            assert!(out.join(f).is_file(), "{f} missing");
        }
        assert!(!out.join("frames/0003.png").exists());
        let wav = hound_len(&out.join("cues.wav"));
        // Three decisions of 0.25 s in frames of 0.1 s: 0.8 s of audio.
        assert!((wav - 0.8).abs() < 1e-9, "{wav}");
        let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(
            md.contains("ground truth") && md.contains("copy_last"),
            "{md}"
        );
        assert!(md.contains("end to end"), "{md}");
        // An --out that is a file is refused by name.
        let file = dir.join("a-file");
        std::fs::write(&file, "x").unwrap();
        let e = demo(args(file), true).unwrap_err();
        assert!(format!("{e:#}").contains("a-file"), "{e:#}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Seconds of audio in a WAV file, from its header.
    fn hound_len(path: &Path) -> f64 {
        let bytes = std::fs::read(path).unwrap();
        // A canonical 44-byte header: sample rate at 24, data size at 40, 2 channels x 16 bits.
        let rate = u32::from_le_bytes(bytes[24..28].try_into().unwrap()) as f64;
        let data = u32::from_le_bytes(bytes[40..44].try_into().unwrap()) as f64;
        data / 4.0 / rate
    }
}
