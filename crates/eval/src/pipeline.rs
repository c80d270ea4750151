//! The deployed pipeline in closed loop: each evaluation episode through the guide's pipeline
//! on the rendered head-camera frames (every frame processed, as if perception kept up), the
//! policy reading what the pipeline gives it and the pipeline's shield judging each decision.
//!
//! Episodes run in parallel on `threads` threads (0: one per core), each with its own
//! simulator, renderer and pipeline: episode e is a function of (seed, e) alone, and the
//! results come back in episode order, so they do not depend on the number of threads or on
//! which finishes first (only the measured inference times do).

use crate::rollout::DecisionLog;
use crate::shielded::{ShieldCounts, ShieldedEpisode, road_users_near};
use anyhow::{Context, Result};
use rayon::prelude::*;
use wayguard_guide::PipelineStage;
use wayguard_guide::assemble::{LiveStages, advise_live, camera_config, live_pipeline};
use wayguard_render::Renderer;
use wayguard_render::shade::Appearance;
use wayguard_sim::{Scenario, derive_seed};

/// `episodes` evaluation episodes of seed `seed`, each through a pipeline of the stages
/// `stages` makes (called once an episode, on the episode's thread); `progress` is called as
/// each ends.
pub fn pipeline_episodes(
    stages: impl Fn() -> Result<LiveStages> + Sync,
    scenario: &Scenario,
    seed: u64,
    episodes: u64,
    threads: usize,
    progress: impl Fn() + Sync,
) -> Result<Vec<ShieldedEpisode>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("--threads: cannot start the thread pool")?;
    pool.install(|| {
        (0..episodes)
            .into_par_iter()
            .map(|e| {
                let episode = stages()
                    .and_then(|stages| pipeline_episode(&stages, scenario, seed, e))
                    .with_context(|| format!("episode {e}"));
                progress();
                episode
            })
            .collect()
    })
}

/// Evaluation episode `e` of seed `seed` through its own pipeline (see [`pipeline_episodes`]).
fn pipeline_episode(
    stages: &LiveStages,
    scenario: &Scenario,
    seed: u64,
    e: u64,
) -> Result<ShieldedEpisode> {
    let mut env = wayguard_sim::Env::new(scenario.clone())?;
    let episode_seed = derive_seed(seed, 0, e);
    let mut obs = env.reset(episode_seed)?;
    let world = env.world().context("world after reset")?;
    // Built per episode: a mixed scenario's variants differ in the person and timing.
    let (mut pipeline, _) = live_pipeline(stages, world, false)?;
    pipeline.reset(derive_seed(seed, 1, e));
    let renderer = Renderer::new(std::sync::Arc::clone(env.town()));
    let appearance = Appearance::draw(episode_seed);
    let camera = camera_config(&env);
    let (mut counts, mut log) = (ShieldCounts::default(), DecisionLog::default());
    let start_s = obs.time_s;
    loop {
        let (advice, _) = advise_live(
            &mut pipeline,
            &env,
            &renderer,
            &camera,
            &appearance,
            &obs,
            obs.time_s - start_s,
        )?;
        if let Some(d) = &advice.decision {
            counts.add(d);
        }
        let world = env.world().context("world before the step")?;
        let near = road_users_near(world);
        let hfov_rad = world.config.camera.hfov_deg.to_radians();
        let policy_s = advice.timings.of(PipelineStage::Proposal).unwrap_or(0.0) * 1e-3;
        let step = env.step(advice.executed);
        log.record(advice.executed, step.cost, policy_s);
        counts.add_contacts(&near, &step.info.collisions, hfov_rad);
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(ShieldedEpisode {
        stats: env.stats().clone(),
        shield: counts,
        log,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_guide::assemble::PerceptionChoice;
    use wayguard_vision::onnx_runtime::Runtime;

    /// Learned-observation episodes with the shipped models on 1 and on 2 threads: the same
    /// episodes, in the same order, decision for decision (all but the measured times).
    #[test]
    fn learned_episodes_do_not_depend_on_the_number_of_threads() {
        let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
        let policy = models.join("policy/policy.safetensors");
        let mut scenario = Scenario::load("crowded-sidewalk", None).unwrap();
        // Short walks, so that the episodes take seconds on the pure-Rust runtime.
        for v in &mut scenario.variants {
            v.episode.goal_distance_m = wayguard_sim::scenario::Range { lo: 5.0, hi: 7.0 };
            v.episode.timeout_factor = 1.0;
            v.episode.timeout_min_s = 2.0;
            v.episode.warmup_s = 0.0;
        }
        let run = |threads: usize| {
            let stages = || {
                let source = crate::rollout::PolicySource::parse(&policy.display().to_string())?;
                Ok(LiveStages {
                    config: wayguard_guide::GuideConfig::load(None)?,
                    shield: wayguard_shield::ShieldConfig::load("tuned", None)?,
                    models: models.clone(),
                    perception: PerceptionChoice::Learned,
                    runtime: Runtime::Flex,
                    policy: Box::new(move |params| source.make(params)),
                    learned_observation: true,
                })
            };
            let episodes = pipeline_episodes(stages, &scenario, 1, 2, threads, || {}).unwrap();
            episodes
                .iter()
                .map(|e| {
                    format!(
                        "{:?} {:?} {:?} {}",
                        e.stats, e.shield, e.log.actions, e.log.risky
                    )
                })
                .collect::<Vec<_>>()
        };
        let one = run(1);
        assert_eq!(one.len(), 2);
        // Different episodes: an order mixed up between threads would show.
        assert!(one[0] != one[1], "{one:#?}");
        assert_eq!(one, run(2));
    }
}
