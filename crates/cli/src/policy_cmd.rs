//! `wayguard train policy`: PPO, PPO-Lagrangian or CPO on the simulator's vector state, in the run
//! directory layout of the other trainers (config, run.json, curves.csv, atomic checkpoints,
//! `--resume`).

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;
use wayguard_core::run::{CheckpointState, RunDir, RunStart, expand_home};
use wayguard_rl::VecEnvironment;
use wayguard_rl::config::{ObservationKind, PolicyTrainConfig};
use wayguard_rl::oracle_env::{InLoopShield, OracleSimVecEnv};
use wayguard_rl::policy::PolicyMeta;
use wayguard_rl::ppo::{Agent, learn};
use wayguard_rl::sim_env::{ACTIONS, SimVecEnv};
use wayguard_sim::{Scenario, derive_seed};
use wayguard_vision::train::save_resume_state;

const DEFAULT_CONFIG: &str = include_str!("../../../configs/policy.toml");

const CURVES_HEADER: &str = "update,env_steps,steps_per_s,episodes,mean_return,mean_cost,success_rate,mean_length,lambda,policy_loss,value_loss,cost_value_loss,entropy,approx_kl,clip_fraction,explained_variance,lr,shield_overrides\n";

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Algo {
    /// PPO on the reward alone.
    Ppo,
    /// PPO-Lagrangian: the reward under the config's cost limit.
    PpoLag,
    /// CPO: trust-region steps under the linearised cost constraint (the config's [cpo]).
    Cpo,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ShieldMode {
    /// The policy acts alone.
    Off,
    /// The action shield filters every decision (the config's [shield] section).
    On,
}

#[derive(Args)]
pub struct TrainPolicyArgs {
    #[arg(long, value_enum, default_value = "ppo-lag")]
    algo: Algo,
    /// The action shield in the training loop (its exact-futures oracle; about 8 ms of CPU per
    /// decision).
    #[arg(long, value_enum, default_value = "off")]
    shield: ShieldMode,
    /// Training config (default: the built-in configs/policy.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value = "~/.cache/wayguard/runs/policy")]
    run_dir: PathBuf,
    /// Continue the run in --run-dir from its last checkpoint.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Discard the run already in --run-dir (its checkpoint, policy, curves) and start again;
    /// without --resume or --force a run directory that holds a run is refused.
    #[arg(long)]
    force: bool,
    /// Stop after this many updates in this invocation (the run resumes later).
    #[arg(long)]
    max_updates: Option<u64>,
    /// Start from a trained policy's weights (a `train policy` file with the same network)
    /// instead of a fresh initialisation; PPO-Lagrangian also starts from the final lambda in
    /// the `curves.csv` beside it. The optimiser and learning-rate schedule start afresh.
    /// Used to train the shielded variants on top of their unshielded twins, since the
    /// shield's oracle makes a decision ~10x dearer.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Decisions to train for, overriding the config's `ppo.total_steps` (recorded in the
    /// run directory's command.txt).
    #[arg(long)]
    steps: Option<u64>,
    /// What the policy observes, overriding the config's `observation`: `vector` (the
    /// 50-number state), `vector-map` (the same and 8 clearance rays from the navigation
    /// map's buildings, walls, fences and kerbs) or `raster` (the multi-input state: a
    /// top-down raster of the danger field and a 10-number vector; each decision renders the
    /// simulator's futures).
    #[arg(long, value_enum)]
    observation: Option<ObservationArg>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ObservationArg {
    Vector,
    VectorMap,
    Raster,
}

/// What a checkpoint keeps besides the weights and the optimizer.
#[derive(serde::Serialize, serde::Deserialize)]
struct AgentState {
    lagrange: Option<wayguard_rl::lagrange::Lagrange>,
    env_steps: u64,
}

fn policy_meta(algo: Algo, shield: ShieldMode, config: &PolicyTrainConfig) -> PolicyMeta {
    let name = match algo {
        Algo::Ppo => "ppo",
        Algo::PpoLag => "ppo-lag",
        Algo::Cpo => "cpo",
    };
    PolicyMeta {
        algo: match shield {
            ShieldMode::Off => name.to_owned(),
            ShieldMode::On => format!("{name}+shield"),
        },
        observation: config.observation.name().into(),
        obs_dim: config.observation.dim(),
        actions: ACTIONS.len(),
        net: config.ppo.net.clone(),
    }
}

pub fn train_policy(a: TrainPolicyArgs) -> Result<()> {
    let (name, text) =
        crate::common::config_text(a.config.as_deref(), "configs/policy.toml", DEFAULT_CONFIG)?;
    let mut config = PolicyTrainConfig::from_toml(&name, &text)?;
    match a.algo {
        Algo::Ppo => config.ppo.lagrangian = None,
        Algo::PpoLag if config.ppo.lagrangian.is_none() => bail!(
            "{}: --algo ppo-lag needs a [ppo.lagrangian] section with cost_limit",
            name.display()
        ),
        Algo::PpoLag => {}
        Algo::Cpo => {
            config.ppo.lagrangian = None;
            config.ppo.cpo = Some(config.cpo.clone().with_context(|| {
                format!(
                    "{}: --algo cpo needs a [cpo] section with cost_limit",
                    name.display()
                )
            })?);
        }
    }
    if let Some(o) = a.observation {
        let kind = match o {
            ObservationArg::Vector => ObservationKind::Vector,
            ObservationArg::VectorMap => ObservationKind::VectorMap,
            ObservationArg::Raster => ObservationKind::Raster,
        };
        config
            .set_observation(kind)
            .map_err(|m| anyhow::anyhow!("--observation: {}: {m}", name.display()))?;
    }
    if let Some(steps) = a.steps {
        config.ppo.total_steps = steps;
        config
            .ppo
            .validate()
            .map_err(|m| anyhow::anyhow!("--steps {steps}: {m}"))?;
    }
    let scenario = Scenario::load(&config.scenario, None)
        .with_context(|| format!("{}: field `scenario`", name.display()))?;
    let run = RunDir {
        root: expand_home(&a.run_dir),
    };
    let start = run.prepare(a.resume, a.force)?;
    let device = wayguard_vision::Device::flex();
    let mut agent = Agent::new(
        config.ppo.clone(),
        config.observation.dim(),
        ACTIONS.len(),
        config.seed,
        &device,
    )?;
    let mut state = CheckpointState {
        step: 0,
        wall_s: 0.0,
        skipped_total: 0,
        best_metric: None,
    };
    let mut env_steps = 0u64;
    let state_path = run.checkpoint_state();
    let agent_path = run.root.join("checkpoint").join("agent.json");
    if start == RunStart::Resume {
        let read = |p: &std::path::Path| {
            std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))
        };
        state = serde_json::from_str(&read(&state_path)?)
            .with_context(|| format!("{}: bad checkpoint state", state_path.display()))?;
        let saved: AgentState = serde_json::from_str(&read(&agent_path)?)
            .with_context(|| format!("{}: bad agent state", agent_path.display()))?;
        wayguard_vision::train::load_resume_weights(&mut agent.net, &run.resume_weights())?;
        agent.load_optimizer(&run.checkpoint_optim())?;
        agent.lagrange = saved.lagrange;
        agent.updates = state.step;
        env_steps = saved.env_steps;
        run.trim_logs_after(state.step)?;
    } else {
        if let Some(init) = &a.init {
            init_from(&mut agent, init)?;
        }
        run.start(
            &text,
            config.seed,
            &crate::common::git_commit(),
            CURVES_HEADER,
        )?;
        let command: Vec<String> = std::env::args().collect();
        wayguard_core::output::write_atomic(
            &run.root.join("command.txt"),
            format!("{}\n", command.join(" ")).as_bytes(),
        )?;
    }
    let total = config.ppo.updates();
    let stop_at = a
        .max_updates
        .map_or(total, |m| (agent.updates + m).min(total));
    // A resumed run starts fresh episodes (environment state is not saved), from a seed
    // stream of its own so that no episode repeats.
    let sim = SimVecEnv::new(
        &scenario,
        config.ppo.num_envs,
        derive_seed(config.seed, 3000, agent.updates),
        config.observation.reads_map(),
    )?;
    let shield_config = || {
        wayguard_shield::ShieldConfig::preset(&config.shield.preset)
            .with_context(|| format!("{}: field `shield.preset`", name.display()))
    };
    let in_loop = match a.shield {
        ShieldMode::Off => None,
        ShieldMode::On => Some(InLoopShield {
            config: shield_config()?,
            override_cost: config.shield.override_cost,
        }),
    };
    let raster_field = match config.observation {
        ObservationKind::Vector | ObservationKind::VectorMap => None,
        ObservationKind::Raster => Some(shield_config()?.field),
    };
    let mut env: Box<dyn VecEnvironment> = if in_loop.is_none() && raster_field.is_none() {
        Box::new(sim)
    } else {
        Box::new(OracleSimVecEnv::new(sim, in_loop, raster_field)?)
    };
    let meta = policy_meta(a.algo, a.shield, &config);
    let bar = crate::common::bar(
        total,
        "train policy {pos}/{len} updates [{bar:30}] ETA {eta} {msg}",
        false,
    );
    bar.set_position(agent.updates);
    let mut curves = std::fs::OpenOptions::new()
        .append(true)
        .open(run.curves())
        .with_context(|| format!("{}: cannot append", run.curves().display()))?;
    let started = Instant::now();
    let wall_before = state.wall_s;
    let per_update = (config.ppo.num_envs * config.ppo.rollout_steps) as u64;
    let mut window = Instant::now();
    learn(
        &mut agent,
        env.as_mut(),
        config.seed,
        |agent, rollout, s| {
            env_steps += per_update;
            let steps_per_s = per_update as f64 / window.elapsed().as_secs_f64().max(1e-9);
            window = Instant::now();
            let eps = &rollout.episodes;
            let n = eps.len().max(1) as f64;
            let mean = |f: &dyn Fn(&wayguard_rl::EpisodeEnd) -> f64| {
                if eps.is_empty() {
                    f64::NAN
                } else {
                    eps.iter().map(f).sum::<f64>() / n
                }
            };
            let (ret, cost) = (mean(&|e| e.reward), mean(&|e| e.cost));
            let success = mean(&|e| f64::from(u8::from(e.success)));
            let length = mean(&|e| e.length as f64);
            writeln!(
            curves,
            "{},{},{:.1},{},{:.4},{:.4},{:.4},{:.1},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{:.3e},{}",
            agent.updates,
            env_steps,
            steps_per_s,
            eps.len(),
            ret,
            cost,
            success,
            length,
            s.lambda,
            s.policy_loss,
            s.value_loss,
            s.cost_value_loss,
            s.entropy,
            s.approx_kl,
            s.clip_fraction,
            s.explained_variance,
            s.lr,
            rollout.overrides
        )
        .map_err(|e| wayguard_rl::RlError::Env(format!("curves.csv: {e}")))?;
            bar.set_position(agent.updates);
            bar.set_message(format!(
            "{steps_per_s:.0} steps/s  return {ret:.1}  cost {cost:.1}  success {:.0}%  lambda {:.3}",
            success * 100.0,
            s.lambda
        ));
            let last = agent.updates >= stop_at;
            if last || agent.updates.is_multiple_of(config.checkpoint_every) {
                state.step = agent.updates;
                state.wall_s = wall_before + started.elapsed().as_secs_f64();
                checkpoint(&run, agent, &meta, &state, env_steps)
                    .map_err(|e| wayguard_rl::RlError::Env(format!("checkpoint: {e:#}")))?;
            }
            Ok(!last)
        },
    )?;
    bar.finish();
    let done = agent.updates;
    if done >= total {
        let out = run.root.join("policy.safetensors");
        wayguard_rl::policy::save(&agent.inference_net(), &meta, &out)?;
        println!(
            "done: {done} updates, {env_steps} decisions; policy {}",
            out.display()
        );
    } else {
        println!("stopped at update {done} of {total}; resume with the same command and --resume");
    }
    Ok(())
}

/// `--init`: the weights of a trained policy and, for the Lagrangian, its run's final lambda.
fn init_from(agent: &mut Agent, path: &std::path::Path) -> Result<()> {
    let meta = wayguard_rl::policy::read_meta(path)?;
    if meta.obs_dim != agent.obs_dim
        || meta.actions != agent.actions
        || meta.net != agent.config.net
    {
        bail!(
            "{}: --init needs a policy with the configured network ({} observations, {} actions, {:?}); it has {}, {}, {:?}",
            path.display(),
            agent.obs_dim,
            agent.actions,
            agent.config.net,
            meta.obs_dim,
            meta.actions,
            meta.net
        );
    }
    wayguard_rl::policy::load_into(&mut agent.net, path)?;
    if let Some(l) = agent.lagrange.as_mut() {
        let curves = path.with_file_name("curves.csv");
        if let Some(lambda) = std::fs::read_to_string(&curves)
            .ok()
            .and_then(|c| wayguard_eval::policy_eval::final_lambda(&c))
        {
            l.lambda = lambda.max(0.0);
        }
    }
    Ok(())
}

fn checkpoint(
    run: &RunDir,
    agent: &Agent,
    meta: &PolicyMeta,
    state: &CheckpointState,
    env_steps: u64,
) -> Result<()> {
    wayguard_rl::policy::save(
        &agent.inference_net(),
        meta,
        &run.root.join("checkpoint").join("policy.safetensors"),
    )?;
    let agent_state = AgentState {
        lagrange: agent.lagrange.clone(),
        env_steps,
    };
    wayguard_core::output::write_atomic(
        &run.root.join("checkpoint").join("agent.json"),
        serde_json::to_string_pretty(&agent_state)?.as_bytes(),
    )?;
    save_resume_state(run, &agent.net, &agent.optim, state)?;
    Ok(())
}

#[derive(Args)]
pub struct AblationArgs {
    /// A policy to compare, as NAME=POLICY where POLICY is a baseline (heuristic, random, ...)
    /// or a `train policy` file; repeat for each row.
    #[arg(long = "policy", required = true, value_name = "NAME=POLICY")]
    policies: Vec<String>,
    #[arg(long, default_value = "mixed")]
    scenario: String,
    /// Episodes per policy and shield setting.
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    /// Evaluation seed: episode e uses derive_seed(seed, 0, e), a stream training never draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Shield preset for the shielded rows (fed with the simulator's exact futures).
    #[arg(long, default_value = "tuned")]
    shield_preset: String,
    /// Also write the Markdown table here.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn ci_pct((lo, hi): (f64, f64)) -> String {
    format!("{:.1}-{:.1}", 100.0 * lo, 100.0 * hi)
}

/// `wayguard eval ablation`: every policy with and without the shield at deployment, on the
/// same evaluation episodes (the reference's table 5.7, with intervals).
pub fn ablation(a: AblationArgs, json: bool) -> Result<()> {
    use wayguard_eval::rollout::{PolicySource, run_policy, summarize};
    use wayguard_eval::shielded::{run_shielded, summarize_shielded};
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if let Some(out) = &a.out {
        wayguard_core::output::file(out).context("--out")?;
    }
    let scenario = Scenario::load(&a.scenario, None)?;
    let shield = wayguard_shield::ShieldConfig::preset(&a.shield_preset)?;
    let mut rows = Vec::new();
    let mut table = String::from(
        "| policy | shield at deployment | success % (95 % CI) | collision episodes % (95 % CI) | vehicle-collision episodes % | collisions / episode | cost / episode | reward / episode | decisions / episode | shield interventions % | policy-shield agreement % |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let bar = crate::common::progress((2 * a.policies.len() * a.episodes) as u64, "ablation");
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    for spec in &a.policies {
        let (name, policy) = spec
            .split_once('=')
            .with_context(|| format!("--policy `{spec}`: expected NAME=POLICY"))?;
        let source = PolicySource::parse(policy)?;
        let plain = run_policy(&scenario, &source, a.episodes, a.seed, || bar.inc(1))?;
        let s = summarize(&scenario, name, a.seed, &plain);
        let shielded = run_shielded(
            &scenario,
            &source,
            &shield,
            a.episodes,
            a.seed,
            false,
            || bar.inc(1),
        )?;
        let eps: Vec<_> = shielded.into_iter().map(|(e, _)| e).collect();
        let sh = summarize_shielded(&scenario, name, a.seed, &eps);
        for (setting, r, shield_part) in [
            ("off", &s, None),
            ("on (exact futures)", &sh.rollout, Some(&sh.shield)),
        ] {
            table.push_str(&format!(
                "| {name} | {setting} | {} ({}) | {} ({}) | {} | {:.2} | {:.1} | {:.1} | {:.0} | {} | {} |\n",
                crate::common::pct_number(r.success_rate),
                ci_pct(r.success_rate_ci95),
                crate::common::pct_number(r.collision_episode_rate),
                ci_pct(r.collision_episode_rate_ci95),
                crate::common::pct_number(r.vehicle_collision_episode_rate),
                r.collisions_per_episode.mean,
                r.cost.total,
                r.mean_reward,
                r.mean_episode_length,
                shield_part.map_or("-".into(), |x| crate::common::pct_number(x.intervention_rate)),
                shield_part.map_or("-".into(), |x| crate::common::pct_number(x.policy_shield_agreement)),
            ));
        }
        rows.push(serde_json::json!({
            "name": name,
            "policy": policy,
            "shield_off": s,
            "shield_on": sh,
        }));
    }
    bar.finish_and_clear();
    let header = format!(
        "Scenario {}, {} episodes per row, evaluation seed {} (episode e: derive_seed({}, 0, e)); shield preset {}.\n\n",
        scenario.name, a.episodes, a.seed, a.seed, a.shield_preset
    );
    if let Some(out) = &a.out {
        std::fs::write(out, format!("{header}{table}"))
            .with_context(|| format!("{}: cannot write", out.display()))?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print!("{header}{table}");
    }
    Ok(())
}

#[derive(Args)]
pub struct EvalPolicyArgs {
    /// The policy: a `train policy` file or a baseline (heuristic, straight, random, stop).
    #[arg(long)]
    model: String,
    #[arg(long, default_value = "mixed")]
    scenario: String,
    #[arg(long, default_value_t = 1000)]
    episodes: usize,
    /// Evaluation seed: episode e uses derive_seed(seed, 0, e), a stream training never draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Observation source: privileged (the simulator's state, as trained) or learned (the
    /// guide's whole pipeline on the rendered camera frames: the shipped perception network,
    /// the road users and signal it sees tracked into the policy's observation, the forecast
    /// and the shield on what the camera sees; needs --shield pipeline). Learned runs
    /// --threads episodes at a time, each about 0.1 s per decision with ONNX Runtime.
    #[arg(long, default_value = "privileged", value_parser = ["privileged", "learned"])]
    obs: String,
    /// Perception for --obs learned: learned (the shipped network) or ground-truth (the
    /// simulator's exact labels and instances, privileged: every later stage as it would run
    /// with perfect perception, at a fraction of the cost).
    #[arg(long, default_value = "learned", value_parser = ["learned", "ground-truth"])]
    perception: String,
    /// TOML file merged over configs/guide.toml for --obs learned (e.g. `[tracker]
    /// enabled = false` to run the pipeline without its world model).
    #[arg(long)]
    guide_config: Option<PathBuf>,
    /// Episodes run at once for --obs learned, each with its own pipeline (0: one per core).
    /// The results do not depend on it, but for the measured inference times.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// The action shield at deployment: off, gt (fed with the simulator's exact futures) or
    /// pipeline (the deployed guide's, fed by perception and the forecast; --obs learned).
    #[arg(long, default_value = "off", value_parser = ["off", "gt", "pipeline"])]
    shield: String,
    #[arg(long, default_value = "tuned")]
    shield_preset: String,
    /// Shipped models for --obs learned (perception/perception.safetensors, and
    /// forecast/forecast.safetensors where there is one; else the copy-last forecast).
    #[arg(long, default_value = "models")]
    models: PathBuf,
    /// Engine of the perception network for --obs learned: flex, onnx or auto.
    #[arg(long, default_value = "auto")]
    runtime: wayguard_vision::onnx_runtime::Runtime,
    /// Episode cost above which an episode counts as a constraint violation
    /// (configs/policy.toml's ppo.lagrangian.cost_limit).
    #[arg(long, default_value_t = 50.0)]
    cost_limit: f64,
    /// Also write the Markdown tables here.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    ship: crate::vision_cmd::ShipArgs,
}

/// `eval policy --ship DIR`: the policy file copied into DIR (the copy is what is scored) and,
/// with --manifest-from, the manifest's fields.
fn ship_policy(a: &EvalPolicyArgs) -> Result<Option<(PathBuf, serde_json::Value)>> {
    let Some(dir) = &a.ship.ship else {
        return Ok(None);
    };
    let from = expand_home(std::path::Path::new(&a.model));
    let meta = wayguard_rl::policy::read_meta(&from)?;
    let to = dir.join("policy.safetensors");
    std::fs::copy(&from, &to)
        .with_context(|| format!("{} -> {}: cannot copy", from.display(), to.display()))?;
    let mut fields = serde_json::json!({
        "format": "safetensors, f32, with the policy meta in the header (key wayguard.policy)",
        "files": ["policy.safetensors"],
        "policy": meta,
        "shipped_from": from.display().to_string(),
    });
    if let Some(run) = &a.ship.manifest_from {
        let command = expand_home(run).join("command.txt");
        if let Ok(text) = std::fs::read_to_string(&command) {
            fields["training_command"] = text.trim().into();
        }
    }
    Ok(Some((to, fields)))
}

/// `wayguard eval policy`: table 5.4 for one policy.
pub fn eval_policy(a: EvalPolicyArgs, json: bool) -> Result<()> {
    use wayguard_eval::policy_eval::{final_lambda, markdown, report};
    use wayguard_eval::rollout::{PolicySource, run_policy_logged};
    use wayguard_eval::shielded::run_shielded;
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    match (a.obs.as_str(), a.shield.as_str()) {
        ("learned", "pipeline") | ("privileged", "off" | "gt") => {}
        ("learned", _) => bail!(
            "--obs learned runs the deployed pipeline, whose shield judges every decision on \
             what the camera sees: pass --shield pipeline"
        ),
        _ => bail!(
            "--shield pipeline is the deployed pipeline's shield and needs --obs learned; with \
             --obs privileged use --shield off or gt"
        ),
    }
    if !a.cost_limit.is_finite() {
        bail!("--cost-limit must be a finite number, got {}", a.cost_limit);
    }
    // The outputs are checked before the episodes, which may take hours.
    if let Some(out) = &a.out {
        wayguard_core::output::file(out).context("--out")?;
    }
    a.ship.check()?;
    let scenario = Scenario::load(&a.scenario, None)?;
    let lambda = match PolicySource::parse(&a.model)? {
        PolicySource::Learned { path, .. } => {
            let curves = std::path::Path::new(&path).with_file_name("curves.csv");
            std::fs::read_to_string(curves)
                .ok()
                .and_then(|c| final_lambda(&c))
        }
        PolicySource::Baseline(_) => None,
    };
    let shipped = ship_policy(&a)?;
    let model = match &shipped {
        Some((path, _)) => path.display().to_string(),
        None => a.model.clone(),
    };
    let source = PolicySource::parse(&model)?;
    let bar = crate::common::progress(a.episodes as u64, "eval policy");
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let (name, shielded) = if a.obs == "learned" {
        let eps = learned_episodes(&a, &model, &scenario, || bar.inc(1))?;
        let name = format!("{} (learned observation, pipeline shield)", source.name());
        (name, Some(eps))
    } else if a.shield == "gt" {
        let shield = wayguard_shield::ShieldConfig::preset(&a.shield_preset)?;
        let eps: Vec<_> = run_shielded(
            &scenario,
            &source,
            &shield,
            a.episodes,
            a.seed,
            false,
            || bar.inc(1),
        )?
        .into_iter()
        .map(|(e, _)| e)
        .collect();
        (
            format!("{} + shield (ground truth)", source.name()),
            Some(eps),
        )
    } else {
        (source.name().to_owned(), None)
    };
    let logged = match &shielded {
        Some(eps) => eps.iter().map(|e| (e.stats.clone(), e.log)).collect(),
        None => run_policy_logged(&scenario, &source, a.episodes, a.seed, || bar.inc(1))?,
    };
    let r = report(
        &scenario,
        &name,
        a.seed,
        a.cost_limit,
        &logged,
        shielded.as_deref(),
        lambda,
    );
    bar.finish_and_clear();
    let md = markdown(&r);
    if let Some(out) = &a.out {
        std::fs::write(out, &md).with_context(|| format!("{}: cannot write", out.display()))?;
    }
    if let (Some((path, fields)), Some(dir)) = (shipped, &a.ship.ship) {
        a.ship
            .write_manifest(dir, fields, serde_json::to_value(&r)?)
            .with_context(|| format!("{}: manifest", path.display()))?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{md}");
    }
    Ok(())
}

/// `eval policy --obs learned`: the deployed pipeline's episodes, with the stages these
/// arguments name (see [`wayguard_eval::pipeline::pipeline_episodes`]).
fn learned_episodes(
    a: &EvalPolicyArgs,
    model: &str,
    scenario: &Scenario,
    progress: impl Fn() + Sync,
) -> Result<Vec<wayguard_eval::shielded::ShieldedEpisode>> {
    use crate::demo_cmd::{ConfigArgs, StageArgs};
    let stages = StageArgs {
        models: a.models.clone(),
        policy: model.to_owned(),
        obs: "learned".into(),
        perception: a.perception.clone(),
        configs: ConfigArgs {
            guide_config: a.guide_config.clone(),
            shield_preset: a.shield_preset.clone(),
            runtime: a.runtime,
        },
    };
    let perception = wayguard_guide::assemble::perception_model(&a.models);
    if a.perception == "learned" && !perception.exists() {
        bail!(
            "{}: --obs learned needs the shipped perception model",
            perception.display()
        );
    }
    wayguard_eval::pipeline::pipeline_episodes(
        || stages.live(),
        scenario,
        a.seed,
        a.episodes as u64,
        a.threads,
        progress,
    )
}
