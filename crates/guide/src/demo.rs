//! The demo: one simulator episode through a live pipeline, camera frame to cue, with the
//! run's outputs ([`crate::record`]: annotated frames, cues, audio) and the walk drawn from
//! above (map.png). The episode is episode 0 of `sim run --seed <seed>`.

use crate::assemble::{LiveStages, advise_live, camera_config, live_pipeline};
use crate::record::{Recorder, RunReport, create_out};
use anyhow::{Context, Result, bail};
use std::path::Path;
use wayguard_core::math::Vec2;
use wayguard_render::Renderer;
use wayguard_render::shade::Appearance;
use wayguard_render::topdown::{Marker, SnapshotOptions, save_png};
use wayguard_sim::episode::EpisodeStats;
use wayguard_sim::{Env, Scenario, derive_seed};

/// What the demo did, for its summary.
#[derive(serde::Serialize)]
pub struct DemoSummary {
    pub scenario: String,
    pub seed: u64,
    pub decisions: usize,
    pub simulated_s: f64,
    pub outcome: String,
    #[serde(flatten)]
    pub run: RunReport,
}

/// Runs the demo into `out` (created first, so that a bad folder is refused before the
/// episode and the models are set up), stopping after `max_decisions` if given.
/// `on_notes` hears what each stage uses, once the pipeline is built; `on_decision` hears
/// each decision's number and time. Returns the summary and the episode's statistics.
pub fn run(
    stages: &LiveStages,
    scenario: Scenario,
    seed: u64,
    out: &Path,
    max_decisions: Option<usize>,
    on_notes: impl FnOnce(&[String]),
    mut on_decision: impl FnMut(usize, f64),
) -> Result<(DemoSummary, EpisodeStats)> {
    let started = std::time::Instant::now();
    if max_decisions == Some(0) {
        bail!("--max-decisions must be at least 1");
    }
    create_out(out)?;
    let mut env = Env::new(scenario)?;
    let env_seed = derive_seed(seed, 0, 0);
    let mut obs = env.reset(env_seed)?;
    let world = env.world().context("world after reset")?;
    let (mut pipeline, notes) = live_pipeline(stages, world, true)?;
    pipeline.reset(derive_seed(seed, 1, 0));
    on_notes(&notes);
    let step_s = world.config.timing.decision_s;
    let renderer = Renderer::new(std::sync::Arc::clone(env.town()));
    let appearance = Appearance::draw(env_seed);
    let cam = camera_config(&env);
    let mut recorder = Recorder::create(out, pipeline.config())?;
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
        on_decision(decisions, t);
        let step = env.step(advice.executed);
        markers.extend(Marker::from_step(&step));
        obs = step.obs;
        trail.push(obs.ego.pos);
        if step.terminated || step.truncated {
            ended = Some(step.info.outcome);
            break;
        }
        if max_decisions.is_some_and(|n| decisions >= n) {
            break;
        }
    }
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
            Vec2::new(lo.x.min(p.x), lo.y.min(p.y)),
            Vec2::new(hi.x.max(p.x), hi.y.max(p.y)),
        )
    });
    let centre = (lo + hi) * 0.5;
    let half = 0.5 * (hi.x - lo.x).max(hi.y - lo.y) + 20.0;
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
                seed,
                world.time,
                outcome
            ),
        },
        &out.join("map.png"),
    )?;
    let summary = DemoSummary {
        scenario: env.config().name.clone(),
        seed,
        decisions,
        simulated_s: decisions as f64 * step_s,
        outcome,
        run,
    };
    Ok((summary, env.stats().clone()))
}
