//! `wayguard train policy` (the driver is `wayguard_rl::train`), `wayguard eval ablation`
//! and `wayguard eval policy`: arguments in, the drivers' reports out.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use wayguard_core::run::{RunDir, expand_home};
use wayguard_rl::config::{ObservationKind, PolicyTrainConfig};
use wayguard_rl::train::{Algorithm, PolicyTrainJob, TrainOutcome, train};
use wayguard_sim::Scenario;

const DEFAULT_CONFIG: &str = include_str!("../../../configs/policy.toml");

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

pub fn train_policy(a: TrainPolicyArgs) -> Result<()> {
    let (name, text) =
        crate::common::config_text(a.config.as_deref(), "configs/policy.toml", DEFAULT_CONFIG)?;
    let mut config = PolicyTrainConfig::from_toml(&name, &text)?;
    let algorithm = match a.algo {
        Algo::Ppo => Algorithm::Ppo,
        Algo::PpoLag => Algorithm::PpoLagrangian,
        Algo::Cpo => Algorithm::Cpo,
    };
    algorithm.configure(&mut config, &name)?;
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
    let run = RunDir {
        root: expand_home(&a.run_dir),
    };
    let start = run.prepare(a.resume, a.force)?;
    let total = config.ppo.updates();
    let bar = crate::common::bar(
        total,
        "train policy {pos}/{len} updates [{bar:30}] ETA {eta} {msg}",
        false,
    );
    let command: Vec<String> = std::env::args().collect();
    let job = PolicyTrainJob {
        config,
        config_text: &text,
        config_origin: &name,
        algorithm,
        shield: a.shield == ShieldMode::On,
        run: &run,
        start,
        init: a.init.as_deref(),
        max_updates: a.max_updates,
        git_commit: &wayguard_core::run::git_commit(),
        command_line: &command.join(" "),
    };
    let outcome = train(
        job,
        |done| bar.set_position(done),
        |u| {
            bar.set_position(u.updates);
            bar.set_message(format!(
                "{:.0} steps/s  return {:.1}  cost {:.1}  success {:.0}%  lambda {:.3}",
                u.steps_per_s,
                u.mean_return,
                u.mean_cost,
                u.success_rate * 100.0,
                u.lambda
            ));
        },
    )?;
    bar.finish();
    match outcome {
        TrainOutcome::Finished {
            updates,
            env_steps,
            policy,
        } => println!(
            "done: {updates} updates, {env_steps} decisions; policy {}",
            policy.display()
        ),
        TrainOutcome::Stopped { updates, total } => println!(
            "stopped at update {updates} of {total}; resume with the same command and --resume"
        ),
    }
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

/// `wayguard eval ablation`: every policy with and without the shield at deployment, on the
/// same evaluation episodes (the reference's table 5.7, with intervals).
pub fn ablation(a: AblationArgs, json: bool) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if let Some(out) = &a.out {
        wayguard_core::output::file(out).context("--out")?;
    }
    let policies = a
        .policies
        .iter()
        .map(|spec| {
            let (name, policy) = spec
                .split_once('=')
                .with_context(|| format!("--policy `{spec}`: expected NAME=POLICY"))?;
            Ok((name.to_owned(), policy.to_owned()))
        })
        .collect::<Result<Vec<_>>>()?;
    let scenario = Scenario::load(&a.scenario, None)?;
    let shield = wayguard_shield::ShieldConfig::preset(&a.shield_preset)?;
    let bar = crate::common::progress((2 * policies.len() * a.episodes) as u64, "ablation", json);
    let rows =
        wayguard_eval::ablation::run(&scenario, &policies, &shield, a.episodes, a.seed, || {
            bar.inc(1)
        })?;
    bar.finish_and_clear();
    let md = wayguard_eval::ablation::markdown(
        &rows,
        &scenario.name,
        a.episodes,
        a.seed,
        &a.shield_preset,
    );
    if let Some(out) = &a.out {
        std::fs::write(out, &md).with_context(|| format!("{}: cannot write", out.display()))?;
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::to_value(&rows)?)?
        );
    } else {
        print!("{md}");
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
    ship: crate::common::ShipArgs,
}

/// `wayguard eval policy`: table 5.4 for one policy.
pub fn eval_policy(a: EvalPolicyArgs, json: bool) -> Result<()> {
    use wayguard_eval::policy_eval::{Execution, evaluate, markdown, trained_lambda};
    use wayguard_eval::rollout::PolicySource;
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
    let lambda = trained_lambda(&PolicySource::parse(&a.model)?);
    let shipped = match &a.ship.ship {
        Some(dir) => Some(wayguard_eval::ship::place_policy(
            &expand_home(std::path::Path::new(&a.model)),
            dir,
            a.ship.manifest_from.as_deref(),
        )?),
        None => None,
    };
    let model = match &shipped {
        Some((path, _)) => path.display().to_string(),
        None => a.model.clone(),
    };
    let source = PolicySource::parse(&model)?;
    let bar = crate::common::progress(a.episodes as u64, "eval policy", json);
    let execution = if a.obs == "learned" {
        learned_execution(&a, &model)?
    } else if a.shield == "gt" {
        Execution::GroundTruthShield(wayguard_shield::ShieldConfig::preset(&a.shield_preset)?)
    } else {
        Execution::Unshielded
    };
    let r = evaluate(
        &scenario,
        &source,
        &execution,
        a.episodes,
        a.seed,
        a.cost_limit,
        lambda,
        || bar.inc(1),
    )?;
    bar.finish_and_clear();
    let md = markdown(&r);
    if let Some(out) = &a.out {
        std::fs::write(out, &md).with_context(|| format!("{}: cannot write", out.display()))?;
    }
    if let (Some((path, fields)), Some(dir)) = (shipped, &a.ship.ship) {
        wayguard_core::manifest::write(
            dir,
            fields,
            serde_json::to_value(&r)?,
            &a.ship.provenance(),
        )
        .with_context(|| format!("{}: manifest", path.display()))?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{md}");
    }
    Ok(())
}

/// `eval policy --obs learned`: the deployed pipeline with the stages these arguments name.
fn learned_execution(
    a: &EvalPolicyArgs,
    model: &str,
) -> Result<wayguard_eval::policy_eval::Execution> {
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
    Ok(wayguard_eval::policy_eval::Execution::Pipeline {
        stages: Box::new(move || stages.live()),
        threads: a.threads,
    })
}
