//! `wayguard eval policy`: the reference's table 5.4 for one policy on evaluation seeds, each
//! figure with a 95 % interval, the SSAM conflict rates with their upper bounds, and the same
//! per scenario preset (the `mixed` scenario draws several).
//!
//! Definitions where the reference is silent: a *risky action* is a decision whose step
//! incurred a safety-cost event (collision, curb encroachment, red crossing or unsafe
//! proximity: the constraint's own events); a *near miss* is a TTC conflict (TTC < 1.5 s with
//! any road user, as `sim run` counts them); a *constraint violation* is an episode whose cost
//! exceeds the cost limit the policy was trained under.

use crate::pipeline::pipeline_episodes;
use crate::report::percent;
use crate::rollout::{DecisionLog, RolloutSummary, summarize};
use crate::rollout::{PolicySource, run_policy_logged};
use crate::shielded::run_shielded;
use crate::shielded::{ShieldSummary, ShieldedEpisode, summarize_shielded};
use crate::stats::{MeanCi, Z95, mean_ci, wilson_interval};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use wayguard_guide::assemble::LiveStages;
use wayguard_rl::train::final_lambda;
use wayguard_shield::ShieldConfig;
use wayguard_sim::Scenario;
use wayguard_sim::episode::EpisodeStats;

/// How the policy's decisions are executed in `eval policy`.
pub enum Execution {
    /// On the privileged observation, without a shield.
    Unshielded,
    /// On the privileged observation, judged by the shield on the simulator's exact futures.
    GroundTruthShield(ShieldConfig),
    /// The deployed pipeline: the learned observation and the pipeline's own shield, with the
    /// stages `stages` builds, one pipeline per thread ([`crate::pipeline::pipeline_episodes`]).
    Pipeline {
        stages: Box<dyn Fn() -> anyhow::Result<LiveStages> + Sync>,
        threads: usize,
    },
}

/// The Lagrange multiplier a trained policy ended its training with, read from the
/// `curves.csv` beside its file; `None` for a baseline or where there are no curves.
pub fn trained_lambda(policy: &PolicySource) -> Option<f64> {
    match policy {
        PolicySource::Learned { path, .. } => {
            let curves = std::path::Path::new(path).with_file_name("curves.csv");
            std::fs::read_to_string(curves)
                .ok()
                .and_then(|c| final_lambda(&c))
        }
        PolicySource::Baseline(_) => None,
    }
}

/// Table 5.4 for `policy`: `episodes` episodes of `scenario` from evaluation seed `seed`,
/// executed as `execution` says; `cost_limit` marks the constraint violations and `lambda`
/// (see [`trained_lambda`]) is reported beside them. `progress` hears each finished episode.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    scenario: &Scenario,
    policy: &PolicySource,
    execution: &Execution,
    episodes: usize,
    seed: u64,
    cost_limit: f64,
    lambda: Option<f64>,
    progress: impl Fn() + Sync,
) -> anyhow::Result<PolicyReport> {
    let (name, shielded) = match execution {
        Execution::Pipeline { stages, threads } => {
            let eps =
                pipeline_episodes(stages, scenario, seed, episodes as u64, *threads, &progress)?;
            let name = format!("{} (learned observation, pipeline shield)", policy.name());
            (name, Some(eps))
        }
        Execution::GroundTruthShield(shield) => {
            let eps: Vec<_> =
                run_shielded(scenario, policy, shield, episodes, seed, false, &progress)?
                    .into_iter()
                    .map(|(e, _)| e)
                    .collect();
            (
                format!("{} + shield (ground truth)", policy.name()),
                Some(eps),
            )
        }
        Execution::Unshielded => (policy.name().to_owned(), None),
    };
    let logged = match &shielded {
        Some(eps) => eps.iter().map(|e| (e.stats.clone(), e.log)).collect(),
        None => run_policy_logged(scenario, policy, episodes, seed, &progress)?,
    };
    Ok(report(
        scenario,
        &name,
        seed,
        cost_limit,
        &logged,
        shielded.as_deref(),
        lambda,
    ))
}

/// Shares of the executed actions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionShares {
    pub forward: f64,
    pub left: f64,
    pub right: f64,
    pub stop: f64,
}

impl ActionShares {
    fn of(counts: [u64; 4]) -> Self {
        let n = counts.iter().sum::<u64>().max(1) as f64;
        Self {
            forward: counts[0] as f64 / n,
            left: counts[1] as f64 / n,
            right: counts[2] as f64 / n,
            stop: counts[3] as f64 / n,
        }
    }
}

/// Table 5.4 for a set of episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyTable {
    /// `sim run`'s keys: success_rate, collision_episode_rate, cost, SSAM rates, ...
    #[serde(flatten)]
    pub rollout: RolloutSummary,
    pub collision_rate_per_step: f64,
    pub reward_per_episode: MeanCi,
    pub episode_length: MeanCi,
    pub risky_actions_per_episode: MeanCi,
    pub near_misses_per_episode: MeanCi,
    pub constraint_cost_per_episode: MeanCi,
    pub cost_limit: f64,
    pub constraint_violation_rate: f64,
    pub constraint_violation_rate_ci95: (f64, f64),
    pub inference_ms_per_step: f64,
    pub action_distribution: ActionShares,
    /// Collisions by what was hit, over every episode.
    pub collision_parties: CollisionParties,
}

/// Collisions by their other party.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CollisionParties {
    pub vehicle: u64,
    pub walker: u64,
    /// Walls, bollards, poles, trees, benches, parked vehicles' bodies.
    pub static_objects: u64,
    /// The static ones by what was hit.
    pub static_by_kind: BTreeMap<String, u64>,
}

/// The whole report: the table over every episode, the shield's share when it was on, and
/// the table per scenario preset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyReport {
    #[serde(flatten)]
    pub table: PolicyTable,
    /// Final Lagrange multiplier of the training run, where its curves were found.
    pub final_lambda: Option<f64>,
    pub shield: Option<ShieldSummary>,
    pub per_scenario: Vec<PolicyTable>,
}

/// Table 5.4 of `episodes` (statistics and decision logs) of `policy` on `scenario`.
pub fn table(
    scenario: &Scenario,
    policy: &str,
    seed: u64,
    cost_limit: f64,
    episodes: &[(EpisodeStats, DecisionLog)],
) -> PolicyTable {
    let stats: Vec<EpisodeStats> = episodes.iter().map(|(s, _)| s.clone()).collect();
    let per = |f: &dyn Fn(&EpisodeStats, &DecisionLog) -> f64| {
        mean_ci(&episodes.iter().map(|(s, l)| f(s, l)).collect::<Vec<_>>())
    };
    let steps: u64 = stats.iter().map(|s| s.steps as u64).sum();
    let collisions: u64 = stats.iter().map(|s| s.collisions() as u64).sum();
    let violations = stats.iter().filter(|s| s.cost > cost_limit).count();
    let mut actions = [0u64; 4];
    let mut policy_s = 0.0;
    let mut decisions = 0u64;
    for (_, l) in episodes {
        for (total, n) in actions.iter_mut().zip(l.actions) {
            *total += n as u64;
        }
        policy_s += l.policy_s;
        decisions += l.decisions() as u64;
    }
    PolicyTable {
        rollout: summarize(scenario, policy, seed, &stats),
        collision_rate_per_step: collisions as f64 / steps.max(1) as f64,
        reward_per_episode: per(&|s, _| s.reward),
        episode_length: per(&|s, _| s.steps as f64),
        risky_actions_per_episode: per(&|_, l| l.risky as f64),
        near_misses_per_episode: per(&|s, _| s.ttc_conflicts as f64),
        constraint_cost_per_episode: per(&|s, _| s.cost),
        cost_limit,
        constraint_violation_rate: violations as f64 / stats.len().max(1) as f64,
        constraint_violation_rate_ci95: wilson_interval(violations, stats.len(), Z95),
        inference_ms_per_step: 1e3 * policy_s / decisions.max(1) as f64,
        action_distribution: ActionShares::of(actions),
        collision_parties: CollisionParties {
            vehicle: stats.iter().map(|s| s.vehicle_collisions as u64).sum(),
            walker: stats.iter().map(|s| s.walker_collisions as u64).sum(),
            static_objects: stats.iter().map(|s| s.static_collisions as u64).sum(),
            static_by_kind: stats
                .iter()
                .flat_map(|s| &s.static_collisions_by_kind)
                .fold(BTreeMap::new(), |mut m, (kind, n)| {
                    *m.entry(kind.clone()).or_default() += *n as u64;
                    m
                }),
        },
    }
}

/// The report for unshielded (`shielded` = `None`) or shielded episodes.
pub fn report(
    scenario: &Scenario,
    policy: &str,
    seed: u64,
    cost_limit: f64,
    episodes: &[(EpisodeStats, DecisionLog)],
    shielded: Option<&[ShieldedEpisode]>,
    final_lambda: Option<f64>,
) -> PolicyReport {
    let mut by_scenario: BTreeMap<&str, Vec<(EpisodeStats, DecisionLog)>> = BTreeMap::new();
    for (s, l) in episodes {
        by_scenario
            .entry(s.scenario.as_str())
            .or_default()
            .push((s.clone(), *l));
    }
    let per_scenario = by_scenario
        .into_iter()
        .map(|(name, eps)| {
            let mut t = table(scenario, policy, seed, cost_limit, &eps);
            t.rollout.scenario = name.to_owned();
            t
        })
        .collect();
    PolicyReport {
        table: table(scenario, policy, seed, cost_limit, episodes),
        final_lambda,
        shield: shielded.map(|eps| summarize_shielded(scenario, policy, seed, eps).shield),
        per_scenario,
    }
}

/// A rate and its interval, in per cent.
fn rate(x: f64, (lo, hi): (f64, f64)) -> String {
    format!("{} ({} - {})", percent(x), percent(lo), percent(hi))
}

fn ci(m: &MeanCi, digits: usize) -> String {
    format!(
        "{:.d$} ({:.d$} - {:.d$})",
        m.mean,
        m.lo95,
        m.hi95,
        d = digits
    )
}

/// The report as Markdown: table 5.4 (metric, value with 95 % interval), then one row per
/// scenario preset.
pub fn markdown(r: &PolicyReport) -> String {
    let t = &r.table;
    let s = &t.rollout;
    let a = &t.action_distribution;
    let mut rows: Vec<(String, String)> = vec![
        (
            "success rate %".into(),
            rate(s.success_rate, s.success_rate_ci95),
        ),
        (
            "collision rate / step".into(),
            format!("{:.4}", t.collision_rate_per_step),
        ),
        (
            "collisions / episode".into(),
            ci(&s.collisions_per_episode, 2),
        ),
        (
            "collision episodes %".into(),
            rate(s.collision_episode_rate, s.collision_episode_rate_ci95),
        ),
        (
            "vehicle-collision episodes %".into(),
            rate(
                s.vehicle_collision_episode_rate,
                s.vehicle_collision_episode_rate_ci95,
            ),
        ),
        ("reward / episode".into(), ci(&t.reward_per_episode, 1)),
        (
            "episode length (decisions)".into(),
            ci(&t.episode_length, 1),
        ),
        (
            "risky actions / episode".into(),
            ci(&t.risky_actions_per_episode, 1),
        ),
        (
            "near misses (TTC < 1.5 s) / episode".into(),
            ci(&t.near_misses_per_episode, 1),
        ),
    ];
    if let Some(sh) = &r.shield {
        rows.push((
            "shield interventions (rate %)".into(),
            format!("{} ({})", sh.interventions, percent(sh.intervention_rate)),
        ));
        rows.push((
            "policy-shield agreement %".into(),
            percent(sh.policy_shield_agreement),
        ));
        rows.push((
            "walker contacts (of them out of the camera's view)".into(),
            format!(
                "{} ({})",
                sh.walker_contacts, sh.walker_contacts_out_of_view
            ),
        ));
    } else {
        rows.push(("shield".into(), "off".into()));
    }
    rows.extend([
        (
            format!("constraint violations % (cost > {})", t.cost_limit),
            rate(
                t.constraint_violation_rate,
                t.constraint_violation_rate_ci95,
            ),
        ),
        (
            "constraint cost / episode".into(),
            ci(&t.constraint_cost_per_episode, 1),
        ),
        (
            "final lambda".into(),
            r.final_lambda.map_or("-".into(), |l| format!("{l:.3}")),
        ),
        (
            "inference ms / step".into(),
            format!("{:.3}", t.inference_ms_per_step),
        ),
        (
            "actions % (forward / left / right / stop)".into(),
            format!(
                "{} / {} / {} / {}",
                percent(a.forward),
                percent(a.left),
                percent(a.right),
                percent(a.stop)
            ),
        ),
        (
            "TTC conflicts / km (upper 95 %)".into(),
            format!(
                "{:.1} ({:.1})",
                s.ttc_conflicts_per_km, s.ttc_conflicts_per_km_upper95
            ),
        ),
        (
            "PET conflicts / km (upper 95 %)".into(),
            format!(
                "{:.1} ({:.1})",
                s.pet_conflicts_per_km, s.pet_conflicts_per_km_upper95
            ),
        ),
    ]);
    let mut out = format!(
        "{} on {}, {} episodes, seed {}\n\n| metric | value (95 % CI) |\n|---|---|\n",
        s.policy, s.scenario, s.episodes, s.seed
    );
    for (k, v) in rows {
        out.push_str(&format!("| {k} | {v} |\n"));
    }
    out.push_str(
        "\n| scenario | episodes | success % (95 % CI) | collision episodes % (95 % CI) | collisions / episode | cost / episode | risky actions / episode | near misses / episode |\n|---|---|---|---|---|---|---|---|\n",
    );
    for p in &r.per_scenario {
        let s = &p.rollout;
        out.push_str(&format!(
            "| {} | {} | {} ({} - {}) | {} ({} - {}) | {:.2} | {:.1} | {:.1} | {:.1} |\n",
            s.scenario,
            s.episodes,
            percent(s.success_rate),
            percent(s.success_rate_ci95.0),
            percent(s.success_rate_ci95.1),
            percent(s.collision_episode_rate),
            percent(s.collision_episode_rate_ci95.0),
            percent(s.collision_episode_rate_ci95.1),
            s.collisions_per_episode.mean,
            p.constraint_cost_per_episode.mean,
            p.risky_actions_per_episode.mean,
            p.near_misses_per_episode.mean,
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_core::Action;
    use wayguard_sim::episode::Outcome;

    fn episode(scenario: &str, cost: f64, collisions: u32, steps: u32) -> EpisodeStats {
        EpisodeStats {
            scenario: scenario.into(),
            steps,
            cost,
            walker_collisions: collisions,
            ttc_conflicts: 2,
            outcome: Some(if collisions == 0 {
                Outcome::Success
            } else {
                Outcome::WalkerCollision
            }),
            ..Default::default()
        }
    }

    #[test]
    fn the_table_counts_what_it_says() {
        let scenario = Scenario::load("mixed", None).unwrap();
        let mut log = DecisionLog::default();
        log.record(Action::Forward, 0.0, 0.001);
        log.record(Action::Forward, 1.0, 0.001);
        log.record(Action::Stop, 0.0, 0.002);
        let mut quiet = DecisionLog::default();
        quiet.record(Action::Left, 0.0, 0.0);
        let eps = vec![
            (episode("a", 30.0, 1, 3), log),
            (episode("b", 10.0, 0, 1), quiet),
        ];
        let r = report(&scenario, "p", 7, 25.0, &eps, None, Some(0.5));
        let t = &r.table;
        assert_eq!(t.rollout.success_rate, 0.5);
        assert_eq!(t.constraint_violation_rate, 0.5);
        assert!((t.collision_rate_per_step - 0.25).abs() < 1e-12);
        assert!((t.risky_actions_per_episode.mean - 0.5).abs() < 1e-12);
        assert!((t.near_misses_per_episode.mean - 2.0).abs() < 1e-12);
        assert!((t.inference_ms_per_step - 1.0).abs() < 1e-9);
        assert_eq!(t.action_distribution.forward, 0.5);
        assert_eq!(t.action_distribution.left, 0.25);
        assert_eq!(r.per_scenario.len(), 2);
        assert_eq!(r.per_scenario[0].rollout.scenario, "a");
        assert_eq!(r.per_scenario[1].rollout.success_rate, 1.0);
        let md = markdown(&r);
        assert!(md.contains("| final lambda | 0.500 |"), "{md}");
        assert!(md.contains("| shield | off |"), "{md}");
        let json = serde_json::to_value(&r).unwrap();
        for key in [
            "success_rate",
            "collision_episode_rate",
            "action_distribution",
        ] {
            assert!(json.get(key).is_some(), "{key} missing");
        }
    }
}
