//! `wayguard sim ...` and `wayguard bench sim`.

use crate::common::{parse_size, pct, print_summary, progress};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use wayguard_eval::bench::{bench_camera, bench_sim};
use wayguard_eval::rollout::{PolicySource, run_policy, summarize};
use wayguard_render::topdown::{Marker, SnapshotOptions, save_png};
use wayguard_sim::episode::Outcome;
use wayguard_sim::policy::{BASELINES, baseline};
use wayguard_sim::{Env, Scenario, derive_seed};

#[derive(Subcommand)]
pub enum SimCommand {
    /// Run episodes with a baseline policy and print success, collisions, costs and
    /// TTC/PET conflicts per km (with upper 95 % bounds).
    Run(RunArgs),
    /// Draw the town from above with vehicles, walkers, signals, the ego's route and
    /// conflicts (PNG with a legend).
    Snapshot(SnapshotArgs),
    /// Render the ego's head camera after some decisions: the RGB image and its colour-coded
    /// Cityscapes labels side by side (PNG).
    Camera(CameraArgs),
    /// Run `sim run` for every scenario preset and print one Markdown table row each (the
    /// simulator baselines table of results/README.md).
    Table(TableArgs),
    /// List the scenario presets.
    Scenarios,
}

/// One episode of a `sim run`: its seeds derive from both numbers, as in eval::rollout.
#[derive(Args)]
pub struct EpisodeArgs {
    /// Base seed, as for `sim run`.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which episode of `sim run --seed <seed>` to take.
    #[arg(long, default_value_t = 0)]
    episode: u64,
}

impl EpisodeArgs {
    fn env_seed(&self) -> u64 {
        derive_seed(self.seed, 0, self.episode)
    }

    fn policy_seed(&self) -> u64 {
        derive_seed(self.seed, 1, self.episode)
    }
}

#[derive(Args)]
pub struct CameraArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    #[command(flatten)]
    at: EpisodeArgs,
    /// Decisions of the heuristic planner before the frame is taken.
    #[arg(long, default_value_t = 20)]
    steps: usize,
    /// Image size WIDTHxHEIGHT (default: the config's camera.width x camera.height).
    #[arg(long)]
    size: Option<String>,
    /// Output PNG.
    #[arg(long, default_value = "camera.png")]
    out: PathBuf,
}

#[derive(Args)]
pub struct TableArgs {
    /// Episodes per scenario.
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    /// Ego policy: random, straight, stop or heuristic.
    #[arg(long, default_value = "heuristic")]
    policy: String,
    /// Base seed (the same for every scenario).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    shield: crate::shield_cmd::ShieldArgs,
}

#[derive(Args)]
pub struct ScenarioArgs {
    /// Scenario preset (see `wayguard sim scenarios`).
    #[arg(long, default_value = "mixed")]
    scenario: String,
    /// TOML file merged over the preset (same layout as configs/sim.toml).
    #[arg(long)]
    config: Option<PathBuf>,
}

impl ScenarioArgs {
    fn load(&self) -> Result<Scenario> {
        let scenario = Scenario::load(&self.scenario, self.config.as_deref())?;
        let towns: Vec<String> = scenario
            .variants
            .iter()
            .map(|v| format!("{}:{:?}", v.name, v.town))
            .collect();
        tracing::info!(scenario = %scenario.name, variants = ?towns, "scenario loaded");
        Ok(scenario)
    }
}

#[derive(Args)]
pub struct RunArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Number of episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Ego policy: random, straight, stop, heuristic (the classical reactive planner), or a
    /// trained policy file (`wayguard train policy`, *.safetensors; it acts greedily).
    #[arg(long, default_value = "heuristic")]
    policy: String,
    /// Base seed; episode e uses a seed derived from (seed, e).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write every episode's statistics to this file, one JSON object a line.
    #[arg(long)]
    per_episode: Option<PathBuf>,
    #[command(flatten)]
    shield: crate::shield_cmd::ShieldArgs,
}

#[derive(Args)]
pub struct SnapshotArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    #[command(flatten)]
    at: EpisodeArgs,
    /// Output PNG.
    #[arg(long, default_value = "map.png")]
    out: PathBuf,
    /// Decisions to simulate before drawing (the ego's trail and conflicts are drawn).
    #[arg(long, default_value_t = 40)]
    steps: usize,
    /// Ego policy while simulating.
    #[arg(long, default_value = "heuristic")]
    policy: String,
    /// Resolution, in 0.5..=100 px/m (the image may be at most 8000 px a side).
    #[arg(long, default_value_t = 3.0)]
    pixels_per_m: f64,
    /// Draw only a square of this half-size (m, at least 1) around the ego; 0 draws the whole
    /// town.
    #[arg(long, default_value_t = 0.0)]
    crop_m: f64,
}

/// `--pixels-per-m` bounds: below, a whole town is a few pixels and nothing can be told
/// apart; above, a person's footprint is over a hundred pixels and crops beg the question.
const PIXELS_PER_M: std::ops::RangeInclusive<f64> = 0.5..=100.0;
/// The narrowest `--crop-m` half-size: about a person's reach either way.
const MIN_CROP_M: f64 = 1.0;

impl SnapshotArgs {
    /// Refuses a scale or crop that is not a number, negative or absurd, before simulating.
    fn check(&self) -> Result<()> {
        if !PIXELS_PER_M.contains(&self.pixels_per_m) {
            bail!(
                "--pixels-per-m must lie in {}..={} px/m, got {}",
                PIXELS_PER_M.start(),
                PIXELS_PER_M.end(),
                self.pixels_per_m
            );
        }
        if !(self.crop_m == 0.0 || (self.crop_m.is_finite() && self.crop_m >= MIN_CROP_M)) {
            bail!(
                "--crop-m must be 0 (the whole town) or a half-size of at least {MIN_CROP_M} m, \
                 got {}",
                self.crop_m
            );
        }
        wayguard_core::output::png_file(&self.out).context("--out")
    }
}

#[derive(Args)]
pub struct BenchSimArgs {
    /// Scenario preset; the default uses the default densities (30 vehicles, 180 walkers).
    #[arg(long, default_value = "signalized-crossing")]
    scenario: String,
    /// Repeats (min / median / max are reported).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Decisions per repeat and environment.
    #[arg(long, default_value_t = 2000)]
    decisions: usize,
    /// Environments stepped in parallel for the vectorised figure (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also measure the head camera's frames/s (all outputs, one thread) at each of --camera-sizes.
    #[arg(long)]
    camera: bool,
    /// Camera sizes for --camera, WIDTHxHEIGHT, comma-separated (default: the four presets).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "128x64,256x130,512x260,1024x512"
    )]
    camera_sizes: Vec<String>,
    /// Frames per repeat and size for --camera.
    #[arg(long, default_value_t = 100)]
    frames: usize,
}

pub fn run(cmd: SimCommand, json: bool) -> Result<()> {
    match cmd {
        SimCommand::Run(args) => sim_run(args, json),
        SimCommand::Snapshot(args) => snapshot(args, json),
        SimCommand::Table(args) => table(args, json),
        SimCommand::Camera(args) => camera(args, json),
        SimCommand::Scenarios => scenarios(json),
    }
}

fn scenarios(json: bool) -> Result<()> {
    let mut rows = Vec::new();
    for (name, text) in wayguard_sim::scenario::PRESETS {
        let about = text
            .lines()
            .next()
            .unwrap_or("")
            .trim_start_matches('#')
            .trim()
            .to_owned();
        rows.push(serde_json::json!({ "name": name, "about": about }));
        if !json {
            println!("{name:<24} {about}");
        }
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    }
    Ok(())
}

fn sim_run(args: RunArgs, json: bool) -> Result<()> {
    let scenario = args.scenario.load()?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    // Every output is checked before the episodes run, so that a bad path cannot throw away
    // a finished run.
    if let Some(path) = &args.per_episode {
        wayguard_core::output::file(path).context("--per-episode")?;
    }
    if let Some(config) = args.shield.resolve()? {
        return crate::shield_cmd::sim_run(
            &scenario,
            &config,
            args.shield.audit(),
            &args.policy,
            args.episodes,
            args.seed,
            args.per_episode.as_deref(),
            json,
        );
    }
    let bar = progress(
        args.episodes as u64,
        &format!("{} / {}", scenario.name, args.policy),
        json,
    );
    let source = PolicySource::parse(&args.policy)?;
    let episodes = run_policy(&scenario, &source, args.episodes, args.seed, || bar.inc(1))?;
    bar.finish_and_clear();
    if let Some(path) = &args.per_episode {
        let mut text = String::new();
        for (index, e) in episodes.iter().enumerate() {
            let line = serde_json::json!({ "episode": index, "stats": e });
            text.push_str(&serde_json::to_string(&line)?);
            text.push('\n');
        }
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let summary = summarize(&scenario, &args.policy, args.seed, &episodes);
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(&summary);
    }
    Ok(())
}

fn camera(args: CameraArgs, json: bool) -> Result<()> {
    use wayguard_render::{Renderer, shade::Appearance};
    let scenario = args.scenario.load()?;
    wayguard_core::output::png_file(&args.out).context("--out")?;
    let mut env = Env::new(scenario)?;
    let episode_seed = args.at.env_seed();
    let mut obs = env.reset(episode_seed)?;
    let params = env.world().context("world after reset")?.ego_params;
    let mut policy = wayguard_sim::policy::HeuristicPolicy::new(params);
    use wayguard_sim::policy::EgoPolicy;
    for _ in 0..args.steps {
        let step = env.step(policy.act(&obs, env.town()));
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    let mut cfg = env.config().camera.clone();
    if let Some(size) = &args.size {
        (cfg.width, cfg.height) = parse_size(size)?;
    }
    let renderer = Renderer::new(std::sync::Arc::clone(env.town()));
    let world = env.world().context("world after reset")?;
    let frame = renderer.render(world, &cfg, &Appearance::draw(episode_seed));
    let png = frame.preview_png().map_err(anyhow::Error::msg)?;
    std::fs::write(&args.out, png)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    if json {
        let out = serde_json::json!({
            "out": args.out, "width": cfg.width, "height": cfg.height, "time_s": world.time,
            "intrinsics": frame.intrinsics, "pose": frame.pose, "visible": frame.visible,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "wrote {} ({}x{}, {} visible instances, t = {:.1} s)",
            args.out.display(),
            cfg.width,
            cfg.height,
            frame.visible.len(),
            world.time
        );
    }
    Ok(())
}

fn table(args: TableArgs, json: bool) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if let Some(config) = args.shield.resolve_without_audit()? {
        return crate::shield_cmd::table(&config, args.episodes, &args.policy, args.seed, json);
    }
    let names = wayguard_sim::scenario::preset_names();
    let bar = progress(
        (names.len() * args.episodes) as u64,
        &format!("all scenarios / {}", args.policy),
        json,
    );
    let source = PolicySource::parse(&args.policy)?;
    let mut summaries = Vec::new();
    for name in names {
        let scenario = Scenario::load(name, None)?;
        let episodes = run_policy(&scenario, &source, args.episodes, args.seed, || bar.inc(1))?;
        summaries.push(summarize(&scenario, &args.policy, args.seed, &episodes));
    }
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&summaries)?);
        return Ok(());
    }
    println!(
        "| scenario | success (95 % CI) | collisions / episode | collision episodes (with a vehicle) | mean length (decisions) | cost / episode: collision, curb, red, proximity | TTC conflicts / km (upper 95 %) | with vehicles / km (upper 95 %) | PET conflicts / km (upper 95 %) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for s in &summaries {
        println!(
            "| {} | {} ({} - {}) | {:.3} | {} ({}) | {:.1} | {:.2}, {:.2}, {:.2}, {:.2} | {:.1} ({:.1}) | {:.2} ({:.2}) | {:.2} ({:.2}) |",
            s.scenario,
            pct(s.success_rate),
            pct(s.success_rate_ci95.0),
            pct(s.success_rate_ci95.1),
            s.collisions_per_episode.mean,
            pct(s.collision_episode_rate),
            pct(s.vehicle_collision_episode_rate),
            s.mean_episode_length,
            s.cost.collision,
            s.cost.curb_encroachment,
            s.cost.red_crossing,
            s.cost.unsafe_proximity,
            s.ttc_conflicts_per_km,
            s.ttc_conflicts_per_km_upper95,
            s.vehicle_ttc_conflicts_per_km,
            s.vehicle_ttc_conflicts_per_km_upper95,
            s.pet_conflicts_per_km,
            s.pet_conflicts_per_km_upper95,
        );
    }
    Ok(())
}

fn snapshot(args: SnapshotArgs, json: bool) -> Result<()> {
    let scenario = args.scenario.load()?;
    args.check()?;
    let mut env = Env::new(scenario.clone())?;
    // The same seeds as episode `--episode` of `sim run --seed <seed>` (see eval::rollout).
    let mut obs = env.reset(args.at.env_seed())?;
    let params = env.world().context("world after reset")?.ego_params;
    let mut policy = baseline(&args.policy, params, args.at.policy_seed()).with_context(|| {
        format!(
            "unknown policy `{}`; known policies: {}",
            args.policy,
            BASELINES.join(", ")
        )
    })?;
    let mut trail = vec![obs.ego.pos];
    let mut markers = Vec::new();
    let mut outcome = None;
    for _ in 0..args.steps {
        let step = env.step(policy.act(&obs, env.town()));
        markers.extend(Marker::from_step(&step));
        obs = step.obs;
        trail.push(obs.ego.pos);
        if step.terminated || step.truncated {
            outcome = step.info.outcome;
            break;
        }
    }
    let world = env.world().context("world after reset")?;
    let crop = (args.crop_m > 0.0).then_some((obs.ego.pos, args.crop_m));
    let title = format!(
        "{}  seed {} episode {}  t = {:.1} s  policy {}{}",
        env.config().name,
        args.at.seed,
        args.at.episode,
        world.time,
        args.policy,
        outcome.map(|o| format!("  ({o:?})")).unwrap_or_default()
    );
    let opts = SnapshotOptions {
        pixels_per_m: args.pixels_per_m,
        crop,
        trail,
        markers,
        title,
    };
    save_png(world, env.route().map(|t| &t.route), &opts, &args.out)?;
    if json {
        let summary = serde_json::json!({
            "out": args.out,
            "scenario": env.config().name,
            "seed": args.at.seed,
            "episode": args.at.episode,
            "time_s": world.time,
            "outcome": outcome,
            "stats": env.stats(),
        });
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "wrote {} ({}, seed {} episode {}, {:.1} s simulated{})",
            args.out.display(),
            env.config().name,
            args.at.seed,
            args.at.episode,
            world.time,
            match outcome {
                Some(Outcome::Success) => ", goal reached".to_owned(),
                Some(o) => format!(", ended: {o:?}"),
                None => String::new(),
            }
        );
    }
    Ok(())
}

pub fn bench(args: BenchSimArgs, json: bool) -> Result<()> {
    let scenario = Scenario::load(&args.scenario, None)?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if args.repeats == 0 || args.decisions == 0 || threads == 0 {
        bail!("--repeats, --decisions and --threads must be at least 1");
    }
    let bar = progress(args.repeats as u64, "bench sim", json);
    let b = bench_sim(
        &scenario,
        args.repeats,
        args.decisions,
        threads,
        args.seed,
        || bar.inc(1),
    )?;
    bar.finish_and_clear();
    let sizes = args
        .camera_sizes
        .iter()
        .map(|s| parse_size(s))
        .collect::<Result<Vec<_>>>()?;
    let cameras = if args.camera {
        let bar = progress((args.repeats * sizes.len()) as u64, "bench camera", json);
        let c = bench_camera(
            &scenario,
            &sizes,
            args.repeats,
            args.frames,
            args.seed,
            || bar.inc(1),
        )?;
        bar.finish_and_clear();
        c
    } else {
        Vec::new()
    };
    if json {
        let out = serde_json::json!({ "sim": b, "camera": cameras });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "scenario {}  ({} vehicles, {} walkers; {} ticks per decision; {} repeats of {} decisions)",
        b.scenario, b.vehicles, b.walkers, b.ticks_per_decision, b.repeats, b.decisions_per_repeat
    );
    let row = |name: &str, s: &wayguard_eval::stats::Spread| {
        println!(
            "  {name:<34} min {:>9.1}  median {:>9.1}  max {:>9.1}",
            s.min, s.median, s.max
        );
    };
    row("world ticks/s, 1 thread", &b.steps_per_s_single);
    row(
        &format!("world ticks/s, {} threads (VecEnv)", b.threads),
        &b.steps_per_s_vec,
    );
    row("decisions/s, 1 thread", &b.decisions_per_s_single);
    for c in &cameras {
        row(
            &format!("camera {}x{} frames/s, 1 thread", c.width, c.height),
            &c.frames_per_s,
        );
    }
    Ok(())
}
