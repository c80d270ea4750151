//! Closed-loop shielded rollouts: every action a baseline policy proposes goes through the
//! action shield, fed with the simulator's ground-truth futures (`wayguard_datagen::future_masks`),
//! before the environment steps; and the shield's decision-time benchmark.
//!
//! Episode `e` of a run with seed `K` uses the same environment and policy seeds as the
//! unshielded rollout (`derive_seed(K, 0, e)`, `derive_seed(K, 1, e)`), so the two runs are
//! paired episode by episode until the shield first changes an action.

use crate::rollout::{
    DecisionLog, PolicySource, RasterOracle, RolloutError, RolloutSummary, summarize,
};
use crate::stats::{Spread, spread};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::time::Instant;
use wayguard_core::math::Vec2;
use wayguard_core::{EgoParams, Pose};
use wayguard_datagen::future_masks::ground_truth;
use wayguard_render::RendererCache;
use wayguard_render::shade::Appearance;
use wayguard_shield::audit::{AuditContact, AuditRecord};
use wayguard_shield::{Shield, ShieldConfig, ShieldError, Stage};
use wayguard_sim::episode::EpisodeStats;
use wayguard_sim::policy::{EgoPolicy, baseline};
use wayguard_sim::world::{ContactTarget, World};
use wayguard_sim::{Env, Scenario, SimError, derive_seed};

pub use wayguard_shield::oracle::{
    FORECAST_HEIGHT, FORECAST_STEPS, FORECAST_WIDTH, forecast_camera, shield_inputs,
};

/// The logits a deterministic baseline is given; they live with the shield, which the guide's
/// pipeline feeds the same way.
pub use wayguard_shield::{BASELINE_LOGIT_GAP, baseline_logits};

#[derive(Debug, thiserror::Error)]
pub enum ShieldedError {
    #[error(transparent)]
    Rollout(#[from] RolloutError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Shield(#[from] ShieldError),
}

/// What the shield did in one episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShieldCounts {
    pub decisions: u32,
    /// Decisions whose executed action differs from the proposed one.
    pub interventions: u32,
    /// Interventions by responsible stage, in `Stage::ALL` order.
    pub by_stage: [u32; Stage::ALL.len()],
    /// Decisions in which some stage masked or shifted a logit.
    pub active: u32,
    /// Decisions with every move masked.
    pub all_moves_blocked: u32,
    /// Decisions that carried the evade flag.
    pub evade: u32,
    /// Walkers touched, and of them those outside the head camera's horizontal view (or
    /// behind the person) when the decision that led to the contact was taken.
    pub walker_contacts: u32,
    pub walker_contacts_out_of_view: u32,
}

impl ShieldCounts {
    /// Counts the walker contacts of one decision: `near` is [`road_users_near`] at the
    /// decision, `hfov_rad` the head camera's horizontal view.
    pub fn add_contacts(
        &mut self,
        near: &HashMap<(bool, u32), Vec2>,
        collisions: &[wayguard_sim::world::Collision],
        hfov_rad: f64,
    ) {
        for c in collisions {
            if let ContactTarget::Walker { id } = c.target {
                self.walker_contacts += 1;
                let seen = near
                    .get(&(false, id))
                    .is_some_and(|p| p.x > 0.0 && p.y.atan2(p.x).abs() <= 0.5 * hfov_rad);
                if !seen {
                    self.walker_contacts_out_of_view += 1;
                }
            }
        }
    }

    pub fn add(&mut self, d: &wayguard_shield::Decision) {
        self.decisions += 1;
        if d.overridden {
            self.interventions += 1;
            if let Some(s) = d.stage {
                self.by_stage[Stage::ALL.iter().position(|x| *x == s).unwrap_or(0)] += 1;
            }
        }
        if d.shielded_logits
            .iter()
            .zip(&d.logits)
            .any(|(s, l)| *s != Some(*l))
        {
            self.active += 1;
        }
        if d.masked_by[..3].iter().all(Option::is_some) {
            self.all_moves_blocked += 1;
        }
        if d.evade.is_some() {
            self.evade += 1;
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShieldedEpisode {
    pub stats: EpisodeStats,
    pub shield: ShieldCounts,
    /// The executed (shielded) actions; the time is the policy's alone, not the shield's.
    pub log: DecisionLog,
}

/// Runs one episode with every proposal shielded. With `audit`, every decision is also
/// returned as an audit-log line.
pub fn run_shielded_episode(
    env: &mut Env,
    policy: &mut dyn EgoPolicy,
    shield: &mut Shield,
    renderers: &mut RendererCache,
    seed: u64,
    policy_seed: u64,
    audit: Option<(u64, &mut Vec<String>)>,
) -> Result<ShieldedEpisode, ShieldedError> {
    let mut obs = env.reset(seed)?;
    policy.reset(policy_seed);
    shield.reset();
    // Masks do not depend on the light, only on what is where.
    let appearance = Appearance::draw(seed);
    let camera = forecast_camera(env.config());
    let mut counts = ShieldCounts::default();
    let mut audit = audit;
    // Odometry: the device knows how the person moved since the last decision (the
    // simulator's ego may have been stopped by a contact or turned on the spot).
    let mut previous: Option<Pose> = None;
    let mut log = DecisionLog::default();
    let mut raster = if policy.reads_raster() {
        Some(RasterOracle::new().map_err(RolloutError::Raster)?)
    } else {
        None
    };
    loop {
        let world = env.world().expect("reset");
        let renderer = renderers.get(env.town());
        let gt = ground_truth(world, renderer, &camera, &appearance, FORECAST_STEPS);
        let oracle = shield_inputs(gt, world)?;
        let motion = previous.map(|p| world.ego.since(p));
        previous = Some(world.ego);
        if let Some(r) = raster.as_mut() {
            policy.set_raster(r.from_masks(
                &oracle.forecast,
                &oracle.scene,
                &oracle.mount,
                motion,
            )?);
        }
        let t = std::time::Instant::now();
        let logits = match policy.logits(&obs, env.town()) {
            Some(l) => l,
            None => baseline_logits(policy.act(&obs, env.town())),
        };
        let policy_s = t.elapsed().as_secs_f64();
        let decision =
            shield.decide(&oracle.decision_input(logits, world.ego_params, None, motion))?;
        counts.add(&decision);
        let near = road_users_near(world);
        let hfov_rad = world.config.camera.hfov_deg.to_radians();
        let record = audit.is_some().then(|| {
            (
                AuditRecord {
                    scenario: env.config().name.clone(),
                    episode: 0,
                    step: env.stats().steps,
                    // The clock sums 50 ms ticks; microseconds are all a reader needs.
                    time_s: (world.time * 1e6).round() / 1e6,
                    ego: world.ego,
                    decision: decision.clone(),
                    contacts: Vec::new(),
                },
                near.clone(),
            )
        });
        policy.executed(decision.executed);
        let step = env.step(decision.executed);
        log.record(decision.executed, step.cost, policy_s);
        counts.add_contacts(&near, &step.info.collisions, hfov_rad);
        if let (Some((episode, lines)), Some((mut record, near))) = (&mut audit, record) {
            record.episode = *episode;
            record.contacts = step
                .info
                .collisions
                .iter()
                .map(|c| AuditContact {
                    target: c.target,
                    relative: contact_position(
                        env.world().expect("stepped"),
                        record.ego,
                        &near,
                        &c.target,
                    ),
                })
                .collect();
            lines.push(record.to_line());
        }
        obs = step.obs;
        if step.terminated || step.truncated {
            return Ok(ShieldedEpisode {
                stats: env.stats().clone(),
                shield: counts,
                log,
            });
        }
    }
}

/// Where a thing the person touched was when the decision was taken (the person at `ego`),
/// in the person's frame: a walker's or vehicle's centre (from `near`, taken then), the
/// nearest point of a parked vehicle's or static thing's outline (which do not move).
fn contact_position(
    world: &World,
    ego: Pose,
    near: &HashMap<(bool, u32), Vec2>,
    target: &ContactTarget,
) -> Option<Vec2> {
    let nearest = |distance: &dyn Fn(Vec2) -> f64| {
        // Outlines are convex pieces whose distance grows at unit rate away from them: the
        // nearest point is the ego's position less the distance along its gradient.
        let h = 1e-4;
        let d = distance(ego.pos);
        let grad = Vec2::new(
            distance(ego.pos + Vec2::new(h, 0.0)) - distance(ego.pos - Vec2::new(h, 0.0)),
            distance(ego.pos + Vec2::new(0.0, h)) - distance(ego.pos - Vec2::new(0.0, h)),
        ) * (0.5 / h);
        let p = ego.pos - grad.normalized() * d;
        (p - ego.pos).in_frame(ego.heading)
    };
    match *target {
        ContactTarget::Vehicle { id, .. } => near.get(&(true, id)).copied(),
        ContactTarget::Walker { id } => near.get(&(false, id)).copied(),
        ContactTarget::Parked { index } => {
            let footprint = world.traffic.parked.get(index as usize)?.footprint;
            Some(nearest(&|p| footprint.distance(p)))
        }
        ContactTarget::Static { index, .. } => {
            let shape = &world.town.obstacles.get(index as usize)?.shape;
            Some(nearest(&|p| shape.distance(p)))
        }
    }
}

/// Where the walkers and vehicles near the person are, in the person's frame, keyed by
/// (is a vehicle, id). One decision walks well under 2 m, and a vehicle covers at most ~4 m
/// in it, so nothing farther can be touched before the next.
pub fn road_users_near(world: &World) -> HashMap<(bool, u32), Vec2> {
    let ego = world.ego;
    let rel = |p: Vec2| (p - ego.pos).in_frame(ego.heading);
    let mut near = HashMap::new();
    world.crowd.for_each_near(ego.pos, 3.0, |_, w| {
        near.insert((false, w.id), rel(w.pos));
    });
    for v in &world.traffic.vehicles {
        if v.pos.distance(ego.pos) < 20.0 {
            near.insert((true, v.id), rel(v.pos));
        }
    }
    near
}

fn ego_params(scenario: &Scenario) -> EgoParams {
    let c = &scenario.variants[0];
    EgoParams::new(&c.ego, c.timing.decision_s)
}

/// Runs `episodes` shielded episodes of a policy in parallel. With `audit`, each episode's
/// audit lines are returned as well (in episode order).
pub fn run_shielded(
    scenario: &Scenario,
    policy: &PolicySource,
    config: &ShieldConfig,
    episodes: usize,
    seed: u64,
    audit: bool,
    on_done: impl Fn() + Sync,
) -> Result<Vec<(ShieldedEpisode, Vec<String>)>, ShieldedError> {
    let params = ego_params(scenario);
    Env::new(scenario.clone())?;
    Shield::new(config.clone())?;
    (0..episodes)
        .into_par_iter()
        .map_init(
            || {
                let env = Env::new(scenario.clone()).expect("checked above");
                let policy = policy.make(params);
                let shield = Shield::new(config.clone()).expect("checked above");
                (env, policy, shield, RendererCache::default())
            },
            |(env, pol, shield, renderers), e| {
                let mut lines = Vec::new();
                let out = run_shielded_episode(
                    env,
                    pol.as_mut(),
                    shield,
                    renderers,
                    derive_seed(seed, 0, e as u64),
                    derive_seed(seed, 1, e as u64),
                    audit.then_some((e as u64, &mut lines)),
                );
                on_done();
                out.map(|ep| (ep, lines))
            },
        )
        .collect()
}

/// The shield's share in a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShieldSummary {
    pub decisions: u64,
    pub interventions: u64,
    pub intervention_rate: f64,
    /// Policy-shield agreement, thesis eq. 5.15 / 5.16.
    pub policy_shield_agreement: f64,
    pub interventions_per_episode: f64,
    pub interventions_by_stage: Vec<(Stage, u64)>,
    pub active_rate: f64,
    pub all_moves_blocked_rate: f64,
    pub evade_rate: f64,
    /// Walkers touched, and of them those out of the camera's view at the decision before.
    pub walker_contacts: u64,
    pub walker_contacts_out_of_view: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShieldedSummary {
    pub rollout: RolloutSummary,
    pub shield: ShieldSummary,
}

pub fn summarize_shielded(
    scenario: &Scenario,
    policy: &str,
    seed: u64,
    eps: &[ShieldedEpisode],
) -> ShieldedSummary {
    let stats: Vec<EpisodeStats> = eps.iter().map(|e| e.stats.clone()).collect();
    let sum =
        |f: &dyn Fn(&ShieldCounts) -> u32| eps.iter().map(|e| f(&e.shield) as u64).sum::<u64>();
    let decisions = sum(&|c| c.decisions);
    let interventions = sum(&|c| c.interventions);
    let n = decisions.max(1) as f64;
    ShieldedSummary {
        rollout: summarize(
            scenario,
            &format!("{policy} + shield (ground truth)"),
            seed,
            &stats,
        ),
        shield: ShieldSummary {
            decisions,
            interventions,
            intervention_rate: interventions as f64 / n,
            policy_shield_agreement: 1.0 - interventions as f64 / n,
            interventions_per_episode: interventions as f64 / eps.len().max(1) as f64,
            interventions_by_stage: Stage::ALL
                .iter()
                .enumerate()
                .map(|(i, s)| (*s, sum(&|c| c.by_stage[i])))
                .collect(),
            active_rate: sum(&|c| c.active) as f64 / n,
            all_moves_blocked_rate: sum(&|c| c.all_moves_blocked) as f64 / n,
            evade_rate: sum(&|c| c.evade) as f64 / n,
            walker_contacts: sum(&|c| c.walker_contacts),
            walker_contacts_out_of_view: sum(&|c| c.walker_contacts_out_of_view),
        },
    }
}

/// Decision time of the shield alone on recorded inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShieldBench {
    pub scenario: String,
    pub width: usize,
    pub height: usize,
    pub steps: usize,
    /// Distinct recorded inputs, each decided `repeats` times.
    pub inputs: usize,
    pub repeats: usize,
    /// Time of one decision (validation, danger field, footprints, Algorithm 3, reason),
    /// microseconds, over every timed decision.
    pub decision_us: Spread,
}

/// Records `inputs` decisions' ground-truth inputs along a heuristic episode of `scenario`
/// (one every few decisions, so that they differ), then times the shield deciding each of
/// them `repeats` times on the calling thread.
pub fn bench_shield(
    scenario: &Scenario,
    config: &ShieldConfig,
    inputs: usize,
    repeats: usize,
    seed: u64,
) -> Result<ShieldBench, ShieldedError> {
    const EVERY: usize = 4;
    let mut env = Env::new(scenario.clone())?;
    let mut episode = 0;
    let mut obs = env.reset(derive_seed(seed, 0, episode))?;
    let mut policy = baseline("heuristic", ego_params(scenario), 0).expect("a baseline");
    let mut renderers = RendererCache::default();
    let appearance = Appearance::draw(seed);
    let mut recorded = Vec::with_capacity(inputs);
    let mut decision = 0usize;
    while recorded.len() < inputs {
        let proposal = policy.act(&obs, env.town());
        if decision.is_multiple_of(EVERY) {
            let world = env.world().expect("reset");
            let gt = ground_truth(
                world,
                renderers.get(env.town()),
                &forecast_camera(env.config()),
                &appearance,
                FORECAST_STEPS,
            );
            recorded.push((
                shield_inputs(gt, world)?,
                world.ego_params,
                baseline_logits(proposal),
            ));
        }
        decision += 1;
        let step = env.step(proposal);
        obs = step.obs;
        if step.terminated || step.truncated {
            episode += 1;
            obs = env.reset(derive_seed(seed, 0, episode))?;
        }
    }
    let mut shield = Shield::new(config.clone())?;
    let mut times = Vec::with_capacity(inputs * repeats);
    for _ in 0..repeats {
        for (oracle, ego, logits) in &recorded {
            let input = oracle.decision_input(*logits, *ego, None, None);
            let start = Instant::now();
            let d = shield.decide(&input)?;
            times.push(start.elapsed().as_secs_f64() * 1e6);
            std::hint::black_box(d);
        }
    }
    Ok(ShieldBench {
        scenario: scenario.name.clone(),
        width: FORECAST_WIDTH,
        height: FORECAST_HEIGHT,
        steps: FORECAST_STEPS,
        inputs,
        repeats,
        decision_us: spread(&times),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::run_episode;
    use wayguard_sim::policy::RandomPolicy;

    /// Episodes of `sim run --scenario signalized-crossing --policy random --seed 0` in which
    /// the unshielded random walker is hit by a vehicle early; with the ground-truth shield
    /// it is not. Episodes are cut short here (route at walking speed, at least 30 s, plus the
    /// signal wait) to keep the test quick.
    #[test]
    fn the_shield_keeps_a_random_walker_from_the_vehicles_that_hit_it_unshielded() {
        let scenario = Scenario::load_with_text(
            "signalized-crossing",
            "[episode]\ntimeout_factor = 1.0\ntimeout_min_s = 30.0\n",
        )
        .unwrap();
        let config = ShieldConfig::preset("tuned").unwrap();
        let mut env = Env::new(scenario).unwrap();
        let mut shield = Shield::new(config).unwrap();
        let mut renderers = RendererCache::default();
        let mut interventions = 0;
        for e in [0u64, 10, 14] {
            let (seed, policy_seed) = (derive_seed(0, 0, e), derive_seed(0, 1, e));
            let mut policy = RandomPolicy::new(0);
            let (plain, _) = run_episode(&mut env, &mut policy, seed, policy_seed).unwrap();
            assert!(
                plain.vehicle_collisions > 0,
                "episode {e} should be hit unshielded"
            );
            let shielded = run_shielded_episode(
                &mut env,
                &mut policy,
                &mut shield,
                &mut renderers,
                seed,
                policy_seed,
                None,
            )
            .unwrap();
            assert_eq!(shielded.stats.vehicle_collisions, 0, "episode {e}");
            interventions += shielded.shield.interventions;
        }
        assert!(interventions > 0);
    }
}
