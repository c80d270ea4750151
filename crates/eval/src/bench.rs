//! Simulator throughput: world ticks per second, one world on one thread and N worlds on N
//! threads, each repeated to show the spread. A world tick is one physics step (`tick_s`,
//! 0.05 s by default) of every vehicle, walker, signal and the ego, including the safety
//! measures; a decision is `decision_s / tick_s` ticks plus the observation.

use crate::stats::{Spread, spread};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use wayguard_core::Action;
use wayguard_sim::{Env, Scenario, SimError, VecEnv};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimBench {
    pub scenario: String,
    pub vehicles: usize,
    pub walkers: usize,
    pub threads: usize,
    pub repeats: usize,
    pub decisions_per_repeat: usize,
    pub ticks_per_decision: usize,
    /// World ticks per second, one environment on one thread.
    pub steps_per_s_single: Spread,
    /// World ticks per second summed over `threads` environments stepped in parallel.
    pub steps_per_s_vec: Spread,
    /// Decisions (env steps, with observation and resets) per second, one thread.
    pub decisions_per_s_single: Spread,
}

fn random_actions(rng: &mut ChaCha8Rng) -> Action {
    // Mostly forward so the ego moves through the scene like a walker does.
    if rng.random_bool(0.7) {
        Action::Forward
    } else {
        Action::ALL[rng.random_range(0..4)]
    }
}

pub fn bench_sim(
    scenario: &Scenario,
    repeats: usize,
    decisions: usize,
    threads: usize,
    seed: u64,
    on_repeat: impl Fn(),
) -> Result<SimBench, SimError> {
    let config = &scenario.variants[0];
    let tpd = config.ticks_per_decision();
    let mut single = Vec::new();
    let mut single_decisions = Vec::new();
    let mut vec = Vec::new();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    for r in 0..repeats {
        let mut env = Env::new(scenario.clone())?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ r as u64);
        let mut episode = 0u64;
        env.reset(wayguard_sim::derive_seed(seed, r as u64, episode))?;
        let start = Instant::now();
        for _ in 0..decisions {
            let step = env.step(random_actions(&mut rng));
            if step.terminated || step.truncated {
                episode += 1;
                env.reset(wayguard_sim::derive_seed(seed, r as u64, episode))?;
            }
        }
        let secs = start.elapsed().as_secs_f64();
        single.push((decisions * tpd) as f64 / secs);
        single_decisions.push(decisions as f64 / secs);
        let mut venv = VecEnv::new(scenario, threads, seed ^ (r as u64) << 8)?;
        pool.install(|| venv.reset())?;
        let mut rngs: Vec<ChaCha8Rng> = (0..threads)
            .map(|i| ChaCha8Rng::seed_from_u64(seed ^ i as u64))
            .collect();
        let start = Instant::now();
        for _ in 0..decisions {
            let actions: Vec<Action> = rngs.iter_mut().map(random_actions).collect();
            pool.install(|| venv.step(&actions))?;
        }
        let secs = start.elapsed().as_secs_f64();
        vec.push((decisions * tpd * threads) as f64 / secs);
        on_repeat();
    }
    Ok(SimBench {
        scenario: scenario.name.clone(),
        vehicles: config.traffic.vehicles,
        walkers: config.crowd.walkers,
        threads,
        repeats,
        decisions_per_repeat: decisions,
        ticks_per_decision: tpd,
        steps_per_s_single: spread(&single),
        steps_per_s_vec: spread(&vec),
        decisions_per_s_single: spread(&single_decisions),
    })
}

/// Camera frames per second at one resolution, one thread.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraBench {
    pub width: usize,
    pub height: usize,
    pub frames_per_repeat: usize,
    pub frames_per_s: Spread,
}

/// Renders `frames` frames (every output: RGB, labels, instances, depth, visible instances)
/// of an episode of `scenario` per repeat and size, stepping the world one decision between
/// frames (the stepping is not timed).
pub fn bench_camera(
    scenario: &Scenario,
    sizes: &[(usize, usize)],
    repeats: usize,
    frames: usize,
    seed: u64,
    on_repeat: impl Fn(),
) -> Result<Vec<CameraBench>, SimError> {
    use wayguard_render::{Renderer, shade::Appearance};
    let mut out = Vec::new();
    for &(width, height) in sizes {
        let mut rates = Vec::new();
        for r in 0..repeats {
            let mut env = Env::new(scenario.clone())?;
            let episode_seed = wayguard_sim::derive_seed(seed, r as u64, 0);
            env.reset(episode_seed)?;
            let renderer = Renderer::new(std::sync::Arc::clone(env.town()));
            let appearance = Appearance::draw(episode_seed);
            let cfg = wayguard_sim::scenario::CameraConfig {
                width,
                height,
                ..env.config().camera.clone()
            };
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ r as u64);
            let mut busy = 0.0;
            for _ in 0..frames {
                let start = Instant::now();
                let frame = renderer.render(env.world().expect("reset"), &cfg, &appearance);
                busy += start.elapsed().as_secs_f64();
                std::hint::black_box(frame);
                let step = env.step(random_actions(&mut rng));
                if step.terminated || step.truncated {
                    env.reset(wayguard_sim::derive_seed(seed, r as u64, 1))?;
                }
            }
            rates.push(frames as f64 / busy);
            on_repeat();
        }
        out.push(CameraBench {
            width,
            height,
            frames_per_repeat: frames,
            frames_per_s: spread(&rates),
        });
    }
    Ok(out)
}

/// Perception latency at one input size, batch 1: the forward pass in inference mode, and the
/// Panoptic-DeepLab post-processing, each repeated; plus the process's peak resident memory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerceptionBench {
    pub width: usize,
    pub height: usize,
    pub params: usize,
    pub repeats: usize,
    /// The engine that ran the network: "flex" (burn) or "onnx" (ONNX Runtime).
    pub runtime: &'static str,
    /// rayon threads available to the flex backend (ONNX Runtime sizes its own pool, one
    /// thread per core by default).
    pub threads: usize,
    pub forward_ms: Spread,
    pub postprocess_ms: Spread,
    /// Peak resident set size of this process in MiB (Linux `VmHWM`), if known.
    pub peak_rss_mib: Option<f64>,
}

/// Peak resident memory of this process in MiB, from /proc/self/status (Linux only).
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Times the deployment path: `model` (batch norms folded, on its runtime) on a fixed
/// pseudo-random image at its input size, then the post-processing of each output.
pub fn bench_perception(
    model: &wayguard_vision::infer::Panoptic,
    repeats: usize,
    mut progress: impl FnMut(),
) -> anyhow::Result<PerceptionBench> {
    use wayguard_vision::postprocess::{PostConfig, panoptic};
    let (height, width) = model.input;
    let params = model.net.param_counts().params;
    // A fixed pseudo-random image: timings must not depend on a file.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let image: Vec<f32> = (0..3 * width * height)
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();
    // Warm-up: the first pass allocates and sizes the backend's buffers.
    std::hint::black_box(model.forward(&image)?);
    let cfg = PostConfig::default();
    let (mut fwd, mut post) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        let t = Instant::now();
        let raw = model.forward(&image)?;
        fwd.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let frame = panoptic(&raw, &cfg);
        post.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(frame);
        progress();
    }
    Ok(PerceptionBench {
        width,
        height,
        params,
        repeats,
        runtime: model.runtime().name(),
        threads: rayon::current_num_threads(),
        forward_ms: spread(&fwd),
        postprocess_ms: spread(&post),
        peak_rss_mib: peak_rss_mib(),
    })
}

/// Training-step throughput of one backend.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainStepBench {
    pub backend: String,
    pub height: usize,
    pub width: usize,
    pub batch: usize,
    pub params: usize,
    pub repeats: usize,
    /// One optimisation step (forward, loss, backward, AdamW), milliseconds.
    pub step_ms: Spread,
    /// 1000 / median step_ms.
    pub steps_per_s: f64,
    /// The loss of the first (warm-up) step, which every backend computes on the same weights
    /// and batch: backends that agree print the same number.
    pub first_loss: f64,
}

/// Times the training loop's own step ([`wayguard_vision::train::optimisation_step`]) on
/// `device` with the config's network, loss and optimiser: the network initialised from seed 0
/// on flex and copied to the device, so every backend steps the same weights on the same fixed
/// pseudo-random batch.
pub fn bench_train_step(
    config: &wayguard_vision::train::TrainConfig,
    device: &wayguard_vision::Device,
    backend: &str,
    (height, width): (usize, usize),
    batch: usize,
    repeats: usize,
    mut progress: impl FnMut(),
) -> anyhow::Result<TrainStepBench> {
    use wayguard_nn::seeded_init;
    use wayguard_vision::data::Batch;
    use wayguard_vision::train::{batch_tensors, optimisation_step};
    // The same initial weights on every backend: made on flex, moved through a model file.
    let cpu = wayguard_vision::Device::flex();
    let (model, loss) = (&config.model, &config.loss);
    let net = seeded_init(&cpu, 0, || model.init(&cpu));
    let params = net.param_counts().params;
    let file = tempfile_path("wayguard-bench-train-step");
    wayguard_vision::checkpoint::save(&net, model, &file, false)?;
    let train_device = device.clone().autodiff();
    let loaded = wayguard_vision::checkpoint::load(&file, &train_device);
    std::fs::remove_file(&file).ok();
    let (mut net, _) = loaded?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let n = batch * height * width;
    let semantic: Vec<i64> = (0..n).map(|_| rng.random_range(0..19)).collect();
    let fixed = Batch {
        size: batch,
        height,
        width,
        images: (0..3 * n).map(|_| rng.random_range(-2.0..2.0)).collect(),
        thing_mask: semantic.iter().map(|&c| f32::from(c >= 11)).collect(),
        semantic,
        center: (0..n).map(|_| rng.random_range(0.0..1.0)).collect(),
        offsets: (0..2 * n).map(|_| rng.random_range(-30.0..30.0)).collect(),
        skipped: Vec::new(),
    };
    let mut optim = config.optim.adamw().init();
    // Warm-up: the first step allocates and sizes the backend's buffers.
    let (image, targets) = batch_tensors(&fixed, &train_device);
    let (stepped, losses) = optimisation_step(net, &mut optim, image, &targets, loss, 1e-4);
    net = stepped;
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t = Instant::now();
        let (image, targets) = batch_tensors(&fixed, &train_device);
        let (stepped, _) = optimisation_step(net, &mut optim, image, &targets, loss, 1e-4);
        net = stepped;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        progress();
    }
    let step_ms = spread(&times);
    Ok(TrainStepBench {
        backend: backend.to_owned(),
        height,
        width,
        batch,
        params,
        repeats,
        steps_per_s: 1e3 / step_ms.median,
        step_ms,
        first_loss: losses["total"],
    })
}

/// What [`bench_guide`] measured: the pipeline's latency report over the frames, what each
/// stage used, and the frames per second of pipeline time.
pub struct GuideBench {
    pub scenario: String,
    pub latency: wayguard_guide::LatencyReport,
    pub sources: Vec<String>,
    pub fps: f64,
}

/// Times the guide's pipeline (`stages`, every frame processed) on `frames` head-camera
/// frames of `scenario`'s episodes from `seed` (a new episode where one ends); rendering is
/// not counted. `on_frame` is called after each.
pub fn bench_guide(
    stages: &wayguard_guide::assemble::LiveStages,
    scenario: Scenario,
    frames: usize,
    seed: u64,
    on_frame: impl Fn(),
) -> anyhow::Result<GuideBench> {
    use anyhow::{Context, bail};
    use wayguard_guide::assemble::{advise_live, camera_config, live_pipeline};
    use wayguard_render::Renderer;
    use wayguard_render::shade::Appearance;
    use wayguard_sim::derive_seed;
    if frames == 0 {
        bail!("--frames must be at least 1");
    }
    let mut env = Env::new(scenario)?;
    let mut episode = 0;
    let mut obs = env.reset(derive_seed(seed, 0, episode))?;
    let world = env.world().context("world after reset")?;
    let (mut pipeline, notes) = live_pipeline(stages, world, false)?;
    pipeline.reset(derive_seed(seed, 1, episode));
    let renderer = Renderer::new(std::sync::Arc::clone(env.town()));
    let cam = camera_config(&env);
    let mut appearance = Appearance::draw(derive_seed(seed, 0, episode));
    let mut total_ms = 0.0;
    for _ in 0..frames {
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
        on_frame();
        let step = env.step(advice.executed);
        obs = step.obs;
        if step.terminated || step.truncated {
            episode += 1;
            let episode_seed = derive_seed(seed, 0, episode);
            obs = env.reset(episode_seed)?;
            appearance = Appearance::draw(episode_seed);
            pipeline.reset(derive_seed(seed, 1, episode));
        }
    }
    let latency = pipeline.latency();
    let fps = latency.processed as f64 / (total_ms * 1e-3);
    Ok(GuideBench {
        scenario: env.config().name.clone(),
        latency,
        sources: notes,
        fps,
    })
}

fn tempfile_path(stem: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("{stem}-{}.safetensors", std::process::id()))
}
