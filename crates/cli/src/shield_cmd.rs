//! `wayguard shield ...`, `wayguard bench shield`, and the `--shield` option of `sim run` and
//! `sim table`.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use std::io::Write;
use std::path::PathBuf;
use wayguard_eval::shielded::{
    FORECAST_HEIGHT, FORECAST_STEPS, FORECAST_WIDTH, ShieldedSummary, bench_shield, run_shielded,
    summarize_shielded,
};
use wayguard_shield::ShieldConfig;
use wayguard_shield::audit::explain;
use wayguard_sim::Scenario;

#[derive(Subcommand)]
pub enum ShieldCommand {
    /// Summarise an audit log (from `sim run --shield gt --audit LOG`): intervention rate,
    /// policy-shield agreement (thesis eq. 5.15 / 5.16), interventions per stage, top reasons.
    Explain(ExplainArgs),
}

#[derive(Args)]
pub struct ExplainArgs {
    /// The JSON-lines audit log.
    log: PathBuf,
    /// How many of the most frequent override reasons to list.
    #[arg(long, default_value_t = 10)]
    top: usize,
}

/// Where the shield's forecast comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ShieldSource {
    /// No shield: the policy's action is executed.
    Off,
    /// Ground-truth futures from the simulator (a perfect forecaster).
    Gt,
}

/// The shield options of `sim run` and `sim table`.
#[derive(Args)]
pub struct ShieldArgs {
    /// Run every proposed action through the action shield, fed with this forecast.
    #[arg(long, value_enum, default_value = "off")]
    shield: ShieldSource,
    /// Shield preset: tuned (thresholds 0.2 / 0.6) or spec (0.1 / 0.5).
    #[arg(long, default_value = "tuned")]
    shield_preset: String,
    /// TOML file merged over the shield preset (same layout as configs/shield.toml).
    #[arg(long)]
    shield_config: Option<PathBuf>,
    /// Write every shielded decision to this JSON-lines audit log (`sim run` only).
    #[arg(long)]
    audit: Option<PathBuf>,
}

impl ShieldArgs {
    /// The shield's configuration when it is on, `None` when it is off. The preset and
    /// `--shield-config` are loaded and validated either way: a bad file is a mistake to
    /// hear of now, not on the day the shield is turned on. `--audit` needs the shield and a
    /// path that can be written, checked before any episode runs.
    pub fn resolve(&self) -> Result<Option<ShieldConfig>> {
        let config = ShieldConfig::load(&self.shield_preset, self.shield_config.as_deref())?;
        if let Some(audit) = &self.audit {
            if self.shield == ShieldSource::Off {
                bail!("--audit needs --shield gt");
            }
            wayguard_core::output::file(audit).context("--audit")?;
        }
        Ok((self.shield != ShieldSource::Off).then_some(config))
    }

    /// [`ShieldArgs::resolve`] for `sim table`, which writes no audit log.
    pub fn resolve_without_audit(&self) -> Result<Option<ShieldConfig>> {
        if self.audit.is_some() {
            bail!("--audit works with `sim run` only");
        }
        self.resolve()
    }

    /// Where `--audit` writes, if anywhere.
    pub fn audit(&self) -> Option<&std::path::Path> {
        self.audit.as_deref()
    }
}

#[derive(Args)]
pub struct BenchShieldArgs {
    /// Scenario whose scenes are recorded as inputs.
    #[arg(long, default_value = "signalized-crossing")]
    scenario: String,
    /// Distinct recorded decisions.
    #[arg(long, default_value_t = 50)]
    inputs: usize,
    /// Times each input is decided.
    #[arg(long, default_value_t = 20)]
    repeats: usize,
    #[arg(long, default_value = "tuned")]
    preset: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(cmd: ShieldCommand, json: bool) -> Result<()> {
    match cmd {
        ShieldCommand::Explain(args) => explain_log(args, json),
    }
}

fn explain_log(args: ExplainArgs, json: bool) -> Result<()> {
    let file = std::fs::File::open(&args.log)
        .with_context(|| format!("cannot open {}", args.log.display()))?;
    let e = explain(std::io::BufReader::new(file), args.top)
        .with_context(|| args.log.display().to_string())?;
    if json {
        println!("{}", serde_json::to_string_pretty(&e)?);
        return Ok(());
    }
    println!(
        "{}: {} decisions in {} episodes",
        args.log.display(),
        e.decisions,
        e.episodes
    );
    println!(
        "  interventions               {:>8}  ({} of decisions)",
        e.interventions,
        crate::common::pct(e.intervention_rate)
    );
    println!(
        "  policy-shield agreement     {:>8}  (eq. 5.15 / 5.16)",
        crate::common::pct(e.policy_shield_agreement)
    );
    for a in &e.agreement_by_proposed {
        if a.proposed > 0 {
            println!(
                "    proposed {:<8} {:>8}  kept {}",
                a.action.name(),
                a.proposed,
                crate::common::pct(a.kept as f64 / a.proposed as f64)
            );
        }
    }
    println!(
        "  shield active               {:>8}  (decisions with a logit masked or shifted)",
        e.active
    );
    for (stage, n) in &e.interventions_by_stage {
        println!("  interventions, {:<13}{:>8}", stage.name(), n);
    }
    println!("  evade flags                 {:>8}", e.evade);
    if e.contacts > 0 {
        println!(
            "  contacts                    {:>8}  ({} after an override)",
            e.contacts, e.contacts_after_override
        );
        for (kind, n) in &e.contacts_by_kind {
            println!("    with {kind:<22}{n:>8}");
        }
        for (action, n) in &e.contacts_by_executed {
            if *n > 0 {
                println!("    executing {:<17}{n:>8}", action.name());
            }
        }
    }
    if !e.top_reasons.is_empty() {
        println!("  top override reasons:");
        for (reason, n) in &e.top_reasons {
            println!("  {n:>8}  {reason}");
        }
    }
    Ok(())
}

fn print_shield(s: &ShieldedSummary) {
    let h = &s.shield;
    println!(
        "  shield interventions      {:>9}  ({} of {} decisions; {:.2} per episode)",
        h.interventions,
        crate::common::pct(h.intervention_rate),
        h.decisions,
        h.interventions_per_episode
    );
    let stages: Vec<String> = h
        .interventions_by_stage
        .iter()
        .map(|(s, n)| format!("{} {n}", s.name()))
        .collect();
    println!("    by stage                {}", stages.join(", "));
    println!(
        "  policy-shield agreement   {:>9}  (eq. 5.15 / 5.16)",
        crate::common::pct(h.policy_shield_agreement)
    );
    println!(
        "  every move blocked        {:>9}  of decisions; evade flagged {}",
        crate::common::pct(h.all_moves_blocked_rate),
        crate::common::pct(h.evade_rate)
    );
}

/// `sim run --shield gt`; the output paths are checked by the caller.
#[allow(clippy::too_many_arguments)] // `sim run`'s own arguments, passed on one by one.
pub fn sim_run(
    scenario: &Scenario,
    config: &ShieldConfig,
    audit: Option<&std::path::Path>,
    policy: &str,
    episodes: usize,
    seed: u64,
    per_episode: Option<&std::path::Path>,
    json: bool,
) -> Result<()> {
    let source = wayguard_eval::rollout::PolicySource::parse(policy)?;
    let bar = crate::common::progress(
        episodes as u64,
        &format!("{} / {} + shield", scenario.name, policy),
        json,
    );
    let runs = run_shielded(
        scenario,
        &source,
        config,
        episodes,
        seed,
        audit.is_some(),
        || bar.inc(1),
    )?;
    bar.finish_and_clear();
    if let Some(path) = audit {
        let mut out = std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot write {}", path.display()))?,
        );
        for (_, lines) in &runs {
            for line in lines {
                writeln!(out, "{line}")?;
            }
        }
        out.flush()?;
    }
    let eps: Vec<_> = runs.into_iter().map(|(e, _)| e).collect();
    if let Some(path) = per_episode {
        let mut text = String::new();
        for (index, e) in eps.iter().enumerate() {
            let line =
                serde_json::json!({ "episode": index, "stats": e.stats, "shield": e.shield });
            text.push_str(&serde_json::to_string(&line)?);
            text.push('\n');
        }
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let summary = summarize_shielded(scenario, policy, seed, &eps);
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        crate::common::print_summary(&summary.rollout);
        print_shield(&summary);
    }
    Ok(())
}

/// `sim table --shield gt`: every scenario preset, one Markdown row each.
pub fn table(
    config: &ShieldConfig,
    episodes: usize,
    policy: &str,
    seed: u64,
    json: bool,
) -> Result<()> {
    let source = wayguard_eval::rollout::PolicySource::parse(policy)?;
    let names = wayguard_sim::scenario::preset_names();
    let bar = crate::common::progress(
        (names.len() * episodes) as u64,
        &format!("all scenarios / {policy} + shield"),
        json,
    );
    let mut summaries = Vec::new();
    for name in names {
        let scenario = Scenario::load(name, None)?;
        let runs = run_shielded(&scenario, &source, config, episodes, seed, false, || {
            bar.inc(1)
        })?;
        let eps: Vec<_> = runs.into_iter().map(|(e, _)| e).collect();
        summaries.push(summarize_shielded(&scenario, policy, seed, &eps));
    }
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&summaries)?);
        return Ok(());
    }
    println!(
        "| scenario | success (95 % CI) | collisions / episode | collision episodes (with a vehicle) | mean length (decisions) | TTC conflicts with vehicles / km (upper 95 %) | shield interventions (of decisions) | every move blocked | evade |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for s in &summaries {
        let r = &s.rollout;
        println!(
            "| {} | {} ({} - {}) | {:.3} | {} ({}) | {:.1} | {:.2} ({:.2}) | {} | {} | {} |",
            r.scenario,
            crate::common::pct(r.success_rate),
            crate::common::pct(r.success_rate_ci95.0),
            crate::common::pct(r.success_rate_ci95.1),
            r.collisions_per_episode.mean,
            crate::common::pct(r.collision_episode_rate),
            crate::common::pct(r.vehicle_collision_episode_rate),
            r.mean_episode_length,
            r.vehicle_ttc_conflicts_per_km,
            r.vehicle_ttc_conflicts_per_km_upper95,
            crate::common::pct(s.shield.intervention_rate),
            crate::common::pct(s.shield.all_moves_blocked_rate),
            crate::common::pct(s.shield.evade_rate),
        );
    }
    Ok(())
}

pub fn bench(args: BenchShieldArgs, json: bool) -> Result<()> {
    if args.inputs == 0 || args.repeats == 0 {
        bail!("--inputs and --repeats must be at least 1");
    }
    let scenario = Scenario::load(&args.scenario, None)?;
    let config = ShieldConfig::preset(&args.preset)?;
    let b = bench_shield(&scenario, &config, args.inputs, args.repeats, args.seed)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
        return Ok(());
    }
    println!(
        "shield decision at {}x{}, K = {} (scenario {}; {} recorded inputs x {} repeats, one thread)",
        FORECAST_WIDTH, FORECAST_HEIGHT, FORECAST_STEPS, b.scenario, b.inputs, b.repeats
    );
    let s = &b.decision_us;
    println!(
        "  decision time, microseconds   min {:>8.1}  median {:>8.1}  max {:>8.1}",
        s.min, s.median, s.max
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(shield: ShieldSource, audit: Option<PathBuf>) -> ShieldArgs {
        ShieldArgs {
            shield,
            shield_preset: "tuned".into(),
            shield_config: None,
            audit,
        }
    }

    #[test]
    fn a_shielded_run_writes_an_audit_log_that_explain_reads() {
        let dir = std::env::temp_dir().join(format!("wayguard-shield-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("audit.jsonl");
        let scenario = Scenario::load_with_text(
            "signalized-crossing",
            "[episode]\ntimeout_factor = 1.0\ntimeout_min_s = 30.0\ngoal_distance_m = [20.0, 25.0]\n",
        )
        .unwrap();
        let a = args(ShieldSource::Gt, Some(log.clone()));
        let config = a.resolve().unwrap().expect("the shield is on");
        sim_run(&scenario, &config, a.audit(), "random", 1, 3, None, true).unwrap();
        let text = std::fs::read_to_string(&log).unwrap();
        let lines = text.lines().count();
        assert!(lines > 10, "{lines} audit lines");
        let e = explain(text.as_bytes(), 3).unwrap();
        assert_eq!((e.decisions, e.episodes), (lines, 1));
        explain_log(
            ExplainArgs {
                log: log.clone(),
                top: 3,
            },
            false,
        )
        .unwrap();
        std::fs::write(&log, "not json\n").unwrap();
        let err = explain_log(ExplainArgs { log, top: 3 }, false).unwrap_err();
        assert!(format!("{err:#}").contains("line 1"), "{err:#}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn audit_without_the_shield_is_an_error() {
        assert!(
            args(ShieldSource::Off, Some("x.jsonl".into()))
                .resolve()
                .is_err()
        );
        assert!(args(ShieldSource::Off, None).resolve().unwrap().is_none());
    }

    #[test]
    fn a_bad_shield_config_is_an_error_with_the_shield_off_too() {
        let dir = std::env::temp_dir().join(format!("wayguard-shield-off-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[thresholds]\nstatic_block = 7.0\n").unwrap();
        for source in [ShieldSource::Off, ShieldSource::Gt] {
            let a = ShieldArgs {
                shield_config: Some(bad.clone()),
                ..args(source, None)
            };
            let e = format!("{:#}", a.resolve().unwrap_err());
            assert!(e.contains("bad.toml"), "{e}");
        }
        let unknown = ShieldArgs {
            shield_preset: "paranoid".into(),
            ..args(ShieldSource::Off, None)
        };
        assert!(unknown.resolve().is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
