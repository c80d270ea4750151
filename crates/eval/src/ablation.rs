//! The shield ablation (the reference's table 5.7, with intervals): every policy with and
//! without the shield at deployment, the shield fed with the simulator's exact futures, on the
//! same evaluation episodes.

use crate::report::percent;
use crate::rollout::{PolicySource, RolloutSummary, run_policy, summarize};
use crate::shielded::{ShieldedSummary, run_shielded, summarize_shielded};
use anyhow::{Context, Result};
use serde::Serialize;
use wayguard_shield::ShieldConfig;
use wayguard_sim::Scenario;

/// One policy's two rows.
#[derive(Clone, Debug, Serialize)]
pub struct AblationRow {
    pub name: String,
    /// The policy as given: a baseline's name or a policy file.
    pub policy: String,
    pub shield_off: RolloutSummary,
    pub shield_on: ShieldedSummary,
}

/// Runs each `(name, policy)` for `episodes` episodes of `scenario` from `seed`, without the
/// shield and with it; `on_done` is called once per finished episode (for progress bars).
pub fn run(
    scenario: &Scenario,
    policies: &[(String, String)],
    shield: &ShieldConfig,
    episodes: usize,
    seed: u64,
    on_done: impl Fn() + Sync,
) -> Result<Vec<AblationRow>> {
    let mut rows = Vec::new();
    for (name, policy) in policies {
        let source = PolicySource::parse(policy)?;
        let plain = run_policy(scenario, &source, episodes, seed, &on_done)
            .with_context(|| format!("policy {name}"))?;
        let shielded = run_shielded(scenario, &source, shield, episodes, seed, false, &on_done)
            .with_context(|| format!("policy {name}, shielded"))?;
        let shielded: Vec<_> = shielded.into_iter().map(|(e, _)| e).collect();
        rows.push(AblationRow {
            name: name.clone(),
            policy: policy.clone(),
            shield_off: summarize(scenario, name, seed, &plain),
            shield_on: summarize_shielded(scenario, name, seed, &shielded),
        });
    }
    Ok(rows)
}

fn ci_pct((lo, hi): (f64, f64)) -> String {
    format!("{:.1}-{:.1}", 100.0 * lo, 100.0 * hi)
}

/// The table, two rows a policy, under a line that says what was run.
pub fn markdown(
    rows: &[AblationRow],
    scenario: &str,
    episodes: usize,
    seed: u64,
    shield_preset: &str,
) -> String {
    let mut table = format!(
        "Scenario {scenario}, {episodes} episodes per row, evaluation seed {seed} (episode e: derive_seed({seed}, 0, e)); shield preset {shield_preset}.\n\n",
    );
    table.push_str(
        "| policy | shield at deployment | success % (95 % CI) | collision episodes % (95 % CI) | vehicle-collision episodes % | collisions / episode | cost / episode | reward / episode | decisions / episode | shield interventions % | policy-shield agreement % |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for row in rows {
        for (setting, r, shield) in [
            ("off", &row.shield_off, None),
            (
                "on (exact futures)",
                &row.shield_on.rollout,
                Some(&row.shield_on.shield),
            ),
        ] {
            table.push_str(&format!(
                "| {} | {setting} | {} ({}) | {} ({}) | {} | {:.2} | {:.1} | {:.1} | {:.0} | {} | {} |\n",
                row.name,
                percent(r.success_rate),
                ci_pct(r.success_rate_ci95),
                percent(r.collision_episode_rate),
                ci_pct(r.collision_episode_rate_ci95),
                percent(r.vehicle_collision_episode_rate),
                r.collisions_per_episode.mean,
                r.cost.total,
                r.mean_reward,
                r.mean_episode_length,
                shield.map_or("-".into(), |s| percent(s.intervention_rate)),
                shield.map_or("-".into(), |s| percent(s.policy_shield_agreement)),
            ));
        }
    }
    table
}
