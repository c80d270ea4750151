//! Training a policy: PPO, PPO-Lagrangian or CPO on the simulator (vector, vector-map or raster
//! observations, the shield in the loop or not), in the run-directory layout the other trainers
//! share: the config as given, run.json, command.txt, curves.csv (one row an update), and an
//! atomic checkpoint (the policy file, the optimiser and the weights with their ids, the
//! multiplier and the decision count) every `checkpoint_every` updates, from which `--resume`
//! continues. The structure is CleanRL's `ppo.py` loop: [`learn`] collects a rollout and
//! updates, by PPO's rule ([`crate::ppo`]) or CPO's ([`crate::cpo`]), and the job around it
//! keeps the per-update bookkeeping.

use crate::config::{ObservationKind, PolicyTrainConfig};
use crate::oracle_env::{InLoopShield, OracleSimVecEnv};
use crate::policy::PolicyMeta;
use crate::ppo::{Agent, Rollout, UpdateStats, collect};
use crate::sim_env::{ACTIONS, SimVecEnv};
use crate::{RlError, VecEnvironment};
use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use wayguard_core::run::{CheckpointState, RunDir, RunStart};
use wayguard_nn::{load_resume_weights, save_resume_state};
use wayguard_sim::{Scenario, derive_seed};

/// The columns of a policy run's curves.csv.
pub const CURVES_HEADER: &str = "update,env_steps,steps_per_s,episodes,mean_return,mean_cost,success_rate,mean_length,lambda,policy_loss,value_loss,cost_value_loss,entropy,approx_kl,clip_fraction,explained_variance,lr,shield_overrides\n";

// ---------------------------------------------------------------------------------------------
// The loop

/// The generator of update `update`'s draws (sampling, shuffling): a function of the run's
/// seed and the update, so that a resumed run draws what an uninterrupted one would have.
pub fn update_rng(seed: u64, update: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(wayguard_sim::derive_seed(seed, 2000, update))
}

/// Trains until the configured number of updates, calling `on_update` after each (progress,
/// logging, checkpoints); it may stop early by returning `false`.
pub fn learn(
    agent: &mut Agent,
    env: &mut dyn VecEnvironment,
    seed: u64,
    mut on_update: impl FnMut(&Agent, &Rollout, &UpdateStats) -> Result<bool, RlError>,
) -> Result<(), RlError> {
    if env.obs_dim() != agent.obs_dim || env.num_actions() != agent.actions {
        return Err(RlError::Env(format!(
            "the environment has {} observations and {} actions, the agent {} and {}",
            env.obs_dim(),
            env.num_actions(),
            agent.obs_dim,
            agent.actions
        )));
    }
    if env.num_envs() != agent.config.num_envs {
        return Err(RlError::Env(format!(
            "the environment runs {} copies, ppo.num_envs is {}",
            env.num_envs(),
            agent.config.num_envs
        )));
    }
    let mut obs = env.observe()?;
    while agent.updates < agent.config.updates() {
        let mut rng = update_rng(seed, agent.updates);
        let rollout = collect(agent, env, &mut obs, &mut rng)?;
        let stats = update(agent, &rollout, &mut rng);
        if !on_update(agent, &rollout, &stats)? {
            break;
        }
    }
    Ok(())
}

/// One update on a rollout: CPO's ([`crate::cpo::update`]) when the config has a `[ppo.cpo]`
/// section, PPO's or PPO-Lagrangian's ([`crate::ppo::update`]) otherwise.
pub fn update(agent: &mut Agent, r: &Rollout, rng: &mut ChaCha8Rng) -> UpdateStats {
    match agent.config.cpo.clone() {
        Some(cpo) => crate::cpo::update(agent, r, rng, &cpo),
        None => crate::ppo::update(agent, r, rng),
    }
}

// ---------------------------------------------------------------------------------------------
// The job

/// The constrained-RL algorithm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Algorithm {
    /// PPO on the reward alone.
    Ppo,
    /// PPO-Lagrangian: the reward under the config's cost limit.
    PpoLagrangian,
    /// CPO: trust-region steps under the linearised cost constraint (the config's [cpo]).
    Cpo,
}

impl Algorithm {
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Ppo => "ppo",
            Algorithm::PpoLagrangian => "ppo-lag",
            Algorithm::Cpo => "cpo",
        }
    }

    /// Sets `config` up for this algorithm (from the file `origin`): PPO drops the
    /// multiplier, CPO takes the `[cpo]` section; each refuses a config that lacks its own.
    pub fn configure(self, config: &mut PolicyTrainConfig, origin: &Path) -> Result<()> {
        match self {
            Algorithm::Ppo => config.ppo.lagrangian = None,
            Algorithm::PpoLagrangian if config.ppo.lagrangian.is_none() => bail!(
                "{}: --algo ppo-lag needs a [ppo.lagrangian] section with cost_limit",
                origin.display()
            ),
            Algorithm::PpoLagrangian => {}
            Algorithm::Cpo => {
                config.ppo.lagrangian = None;
                config.ppo.cpo = Some(config.cpo.clone().with_context(|| {
                    format!(
                        "{}: --algo cpo needs a [cpo] section with cost_limit",
                        origin.display()
                    )
                })?);
            }
        }
        Ok(())
    }
}

/// A training run: what to train, where, and from what.
pub struct PolicyTrainJob<'a> {
    /// The config, set up for the algorithm ([`Algorithm::configure`]).
    pub config: PolicyTrainConfig,
    /// The config file's text (written into the run directory) and where it came from.
    pub config_text: &'a str,
    pub config_origin: &'a Path,
    pub algorithm: Algorithm,
    /// The action shield in the training loop (its exact-futures oracle).
    pub shield: bool,
    pub run: &'a RunDir,
    /// Start or resume, as [`RunDir::prepare`] decided.
    pub start: RunStart,
    /// Start from a trained policy's weights (and, for the Lagrangian, its run's final
    /// lambda) instead of a fresh initialisation.
    pub init: Option<&'a Path>,
    /// Stop after this many updates in this invocation (the run resumes later).
    pub max_updates: Option<u64>,
    /// The code's commit and the command line, recorded in the run directory.
    pub git_commit: &'a str,
    pub command_line: &'a str,
}

/// What the trainer reports after each update, for a progress bar.
pub struct UpdateReport {
    pub updates: u64,
    pub steps_per_s: f64,
    pub mean_return: f64,
    pub mean_cost: f64,
    pub success_rate: f64,
    pub lambda: f64,
}

/// How a call of [`train`] ended.
pub enum TrainOutcome {
    /// Every update done; the policy is written.
    Finished {
        updates: u64,
        env_steps: u64,
        policy: PathBuf,
    },
    /// Stopped at `--max-updates`; resume later.
    Stopped { updates: u64, total: u64 },
}

/// What a checkpoint keeps besides the weights and the optimizer.
#[derive(serde::Serialize, serde::Deserialize)]
struct AgentState {
    lagrange: Option<crate::lagrange::Lagrange>,
    env_steps: u64,
}

/// Runs (or resumes) the job; `on_start(updates_done)` is called once the agent is ready and
/// `on_update` after every update.
pub fn train(
    job: PolicyTrainJob,
    on_start: impl FnOnce(u64),
    mut on_update: impl FnMut(&UpdateReport),
) -> Result<TrainOutcome> {
    let PolicyTrainJob {
        config,
        config_text,
        config_origin,
        algorithm,
        shield,
        run,
        start,
        init,
        max_updates,
        git_commit,
        command_line,
    } = job;
    let name = config_origin;
    let scenario = Scenario::load(&config.scenario, None)
        .with_context(|| format!("{}: field `scenario`", name.display()))?;
    let device = burn::tensor::Device::flex();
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
        load_resume_weights(&mut agent.net, &run.resume_weights())?;
        agent.load_optimizer(&run.checkpoint_optim())?;
        agent.lagrange = saved.lagrange;
        agent.updates = state.step;
        env_steps = saved.env_steps;
        run.trim_logs_after(state.step)?;
    } else {
        if let Some(init) = init {
            init_from(&mut agent, init)?;
        }
        run.start(config_text, config.seed, git_commit, CURVES_HEADER)?;
        wayguard_core::output::write_atomic(
            &run.root.join("command.txt"),
            format!("{command_line}\n").as_bytes(),
        )?;
    }
    let total = config.ppo.updates();
    let stop_at = max_updates.map_or(total, |m| (agent.updates + m).min(total));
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
    let in_loop = if shield {
        Some(InLoopShield {
            config: shield_config()?,
            override_cost: config.shield.override_cost,
        })
    } else {
        None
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
    let meta = policy_meta(algorithm, shield, &config);
    on_start(agent.updates);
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
            let mean = |f: &dyn Fn(&crate::EpisodeEnd) -> f64| {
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
        .map_err(|e| crate::RlError::Env(format!("curves.csv: {e}")))?;
            on_update(&UpdateReport {
                updates: agent.updates,
                steps_per_s,
                mean_return: ret,
                mean_cost: cost,
                success_rate: success,
                lambda: s.lambda,
            });
            let last = agent.updates >= stop_at;
            if last || agent.updates.is_multiple_of(config.checkpoint_every) {
                state.step = agent.updates;
                state.wall_s = wall_before + started.elapsed().as_secs_f64();
                checkpoint(run, agent, &meta, &state, env_steps)
                    .map_err(|e| crate::RlError::Env(format!("checkpoint: {e:#}")))?;
            }
            Ok(!last)
        },
    )?;
    let done = agent.updates;
    if done >= total {
        let out = run.root.join("policy.safetensors");
        crate::policy::save(&agent.inference_net(), &meta, &out)?;
        Ok(TrainOutcome::Finished {
            updates: done,
            env_steps,
            policy: out,
        })
    } else {
        Ok(TrainOutcome::Stopped {
            updates: done,
            total,
        })
    }
}

fn policy_meta(algorithm: Algorithm, shield: bool, config: &PolicyTrainConfig) -> PolicyMeta {
    let name = algorithm.name();
    PolicyMeta {
        algo: if shield {
            format!("{name}+shield")
        } else {
            name.to_owned()
        },
        observation: config.observation.name().into(),
        obs_dim: config.observation.dim(),
        actions: ACTIONS.len(),
        net: config.ppo.net.clone(),
    }
}

/// The last `lambda` of a policy run's curves.csv, if there is one.
pub fn final_lambda(curves_csv: &str) -> Option<f64> {
    let mut lines = curves_csv.lines();
    let column = lines.next()?.split(',').position(|c| c == "lambda")?;
    lines
        .rfind(|l| !l.trim().is_empty())?
        .split(',')
        .nth(column)?
        .parse()
        .ok()
}

/// `--init`: the weights of a trained policy and, for the Lagrangian, its run's final lambda.
fn init_from(agent: &mut Agent, path: &std::path::Path) -> Result<()> {
    let meta = crate::policy::read_meta(path)?;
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
    crate::policy::load_into(&mut agent.net, path)?;
    if let Some(l) = agent.lagrange.as_mut() {
        let curves = path.with_file_name("curves.csv");
        if let Some(lambda) = std::fs::read_to_string(&curves)
            .ok()
            .and_then(|c| final_lambda(&c))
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
    crate::policy::save(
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn final_lambda_is_the_last_row_of_the_lambda_column() {
        assert_eq!(final_lambda("update,lambda\n1,0.5\n2,0.75\n\n"), Some(0.75));
        assert_eq!(final_lambda("update,cost\n1,0.5\n"), None);
        assert_eq!(final_lambda(""), None);
    }
}
