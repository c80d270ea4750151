//! Episodes: reset, step, observation, reward, the CMDP cost and episode statistics.
//!
//! One `step` is one decision of the ego (`timing.decision_s`, several physics ticks). The
//! reward and the cost are separate signals, as a constrained MDP needs: the reward pays for
//! progress along the route and success; the cost c(s, a) counts safety events, each
//! component reported on its own in [`StepInfo::cost`].

use crate::route::{RouteTracker, candidate_crossings, sample_route};
use crate::safety::Actor;
use crate::scenario::{CrossingRequirement, Scenario, SimConfig};
use crate::signals::PedSignal;
use crate::town::{CrossingKind, Ground, Town};
use crate::traffic::VehicleKind;
use crate::world::{Collision, ContactTarget, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use wayguard_core::ego::{Action, Pose};
use wayguard_core::math::{Vec2, wrap_angle};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(
        "scenario `{scenario}`: {town:?} (seed {seed}) has no {requirement:?} crossing for the ego's route"
    )]
    NoCrossing {
        scenario: String,
        town: crate::scenario::TownPreset,
        seed: u64,
        requirement: CrossingRequirement,
    },
    #[error(
        "scenario `{scenario}`: could not sample a route of {lo}-{hi} m in 100 tries; widen episode.goal_distance_m"
    )]
    NoRoute { scenario: String, lo: f64, hi: f64 },
}

/// Classes of road users as the observation reports them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorClass {
    Person,
    Vehicle(VehicleKind),
}

/// Privileged state of a nearby road user (ground truth from the simulator).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActorState {
    pub actor: Actor,
    pub class: ActorClass,
    pub pos: Vec2,
    pub vel: Vec2,
    pub heading: f64,
    /// Half length and half width for vehicles; radius in both for walkers.
    pub half_extent: Vec2,
}

/// The next crossing on the route.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CrossingAhead {
    pub crossing: usize,
    /// Along the route to the start of the route's crossing leg, which begins at the end node
    /// on the sidewalk's centre line (so it turns negative a metre or two before the kerb).
    pub distance_m: f64,
    /// Length of the crossing leg, end node to end node.
    pub length_m: f64,
    pub signal: Option<PedSignal>,
    pub mid_block: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub time_s: f64,
    pub ego: Pose,
    pub ego_speed: f64,
    pub goal: Vec2,
    /// Goal and steering waypoint in the ego frame (x forward, y left).
    pub goal_in_ego: Vec2,
    pub waypoint_in_ego: Vec2,
    pub route_remaining_m: f64,
    pub ground: Ground,
    pub next_crossing: Option<CrossingAhead>,
    /// Vehicles within `safety.measure_range_m` and walkers within 25 m, nearest first.
    pub actors: Vec<ActorState>,
}

/// Cost indicators of one decision (each 0 or 1), before weighting.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CostComponents {
    pub collision: f64,
    pub curb_encroachment: f64,
    pub red_crossing: f64,
    pub unsafe_proximity: f64,
}

impl CostComponents {
    fn add(&mut self, o: &CostComponents) {
        self.collision += o.collision;
        self.curb_encroachment += o.curb_encroachment;
        self.red_crossing += o.red_crossing;
        self.unsafe_proximity += o.unsafe_proximity;
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    VehicleCollision,
    WalkerCollision,
    StaticCollision,
    Timeout,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    pub cost: CostComponents,
    pub collisions: Vec<Collision>,
    pub min_ttc_s: Option<f64>,
    pub min_pet_s: Option<f64>,
    /// TTC conflicts against any road user, and the part of them against vehicles.
    pub ttc_conflicts: u32,
    pub vehicle_ttc_conflicts: u32,
    /// PET conflicts (measured against vehicles only).
    pub pet_conflicts: u32,
    pub distance_m: f64,
    pub outcome: Option<Outcome>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepResult {
    pub obs: Observation,
    pub reward: f64,
    /// Weighted sum of the cost components.
    pub cost: f64,
    pub terminated: bool,
    pub truncated: bool,
    pub info: StepInfo,
}

/// Totals over one episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    pub scenario: String,
    pub seed: u64,
    pub steps: u32,
    pub reward: f64,
    pub cost: f64,
    pub cost_steps: CostComponents,
    pub vehicle_collisions: u32,
    pub walker_collisions: u32,
    pub static_collisions: u32,
    /// The static collisions by what was hit (`ObstacleKind::name`, or "parked vehicle").
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub static_collisions_by_kind: std::collections::BTreeMap<String, u32>,
    /// Collisions whose other party was a compliant driver while the ego stood still.
    pub collisions_by_compliant_while_stopped: u32,
    pub ttc_conflicts: u32,
    pub vehicle_ttc_conflicts: u32,
    pub pet_conflicts: u32,
    pub min_ttc_s: Option<f64>,
    pub min_pet_s: Option<f64>,
    pub distance_m: f64,
    pub route_length_m: f64,
    pub outcome: Option<Outcome>,
}

impl EpisodeStats {
    pub fn collisions(&self) -> u32 {
        self.vehicle_collisions + self.walker_collisions + self.static_collisions
    }
}

/// A single environment that draws its episodes from a scenario.
pub struct Env {
    scenario: Scenario,
    towns: Vec<Arc<Town>>,
    world: Option<World>,
    tracker: Option<RouteTracker>,
    variant: usize,
    timeout_steps: u32,
    stats: EpisodeStats,
    done: bool,
}

fn min_opt(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, None) => x,
        (None, y) => y,
    }
}

impl Env {
    /// Builds the towns of every variant (shared when two variants use the same town) and
    /// checks that each can produce the routes it asks for.
    pub fn new(scenario: Scenario) -> Result<Self, SimError> {
        let mut towns: Vec<Arc<Town>> = Vec::new();
        for v in &scenario.variants {
            let existing = towns
                .iter()
                .find(|t| t.preset == v.town && t.seed == v.town_seed)
                .cloned();
            let town = existing.unwrap_or_else(|| Arc::new(Town::generate(v.town, v.town_seed)));
            let req = v.episode.crossing;
            if !matches!(req, CrossingRequirement::None | CrossingRequirement::Any)
                && candidate_crossings(&town, req).is_empty()
            {
                return Err(SimError::NoCrossing {
                    scenario: v.name.clone(),
                    town: v.town,
                    seed: v.town_seed,
                    requirement: req,
                });
            }
            towns.push(town);
        }
        Ok(Self {
            scenario,
            towns,
            world: None,
            tracker: None,
            variant: 0,
            timeout_steps: 0,
            stats: EpisodeStats::default(),
            done: true,
        })
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The configuration of the current episode.
    pub fn config(&self) -> &SimConfig {
        &self.scenario.variants[self.variant]
    }

    pub fn town(&self) -> &Arc<Town> {
        &self.towns[self.variant]
    }

    pub fn world(&self) -> Option<&World> {
        self.world.as_ref()
    }

    pub fn route(&self) -> Option<&RouteTracker> {
        self.tracker.as_ref()
    }

    pub fn stats(&self) -> &EpisodeStats {
        &self.stats
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Starts an episode; everything random in it derives from `seed`.
    pub fn reset(&mut self, seed: u64) -> Result<Observation, SimError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.variant = if self.scenario.variants.len() > 1 {
            rng.random_range(0..self.scenario.variants.len())
        } else {
            0
        };
        let config = self.scenario.variants[self.variant].clone();
        let town = Arc::clone(&self.towns[self.variant]);
        let route = sample_route(
            &town,
            config.episode.crossing,
            config.episode.goal_distance_m,
            &mut rng,
        )
        .ok_or_else(|| SimError::NoRoute {
            scenario: config.name.clone(),
            lo: config.episode.goal_distance_m.lo,
            hi: config.episode.goal_distance_m.hi,
        })?;
        let pts = route.path.points();
        let heading = (pts[1] - pts[0]).angle() + rng.random_range(-0.35..0.35);
        let ego = Pose {
            pos: route.start(),
            heading: wrap_angle(heading),
        };
        let mut focus = vec![route.start(), route.goal()];
        focus.extend(route.crossings.iter().map(|c| route.path.point_at(c.s0)));
        let world_rng = ChaCha8Rng::seed_from_u64(rng.random());
        let mut world = World::new(town, config.clone(), ego, &focus, world_rng);
        let warmup_ticks = (config.episode.warmup_s / config.timing.tick_s).round() as usize;
        for _ in 0..warmup_ticks {
            world.tick(Action::Stop, false);
        }
        // Waiting for WALK can take up to one signal cycle per signalised crossing.
        let town = &self.towns[self.variant];
        let signal_waits = route
            .crossings
            .iter()
            .filter(|c| town.crossings[c.crossing].signalized)
            .count();
        let cycle_s = crate::signals::SignalPlan::new(&config.signals).cycle_s();
        let timeout_s = config
            .episode
            .timeout_min_s
            .max(config.episode.timeout_factor * route.length() / config.ego.walk_speed_mps)
            + signal_waits as f64 * cycle_s;
        self.timeout_steps = (timeout_s / config.timing.decision_s).ceil() as u32;
        self.stats = EpisodeStats {
            scenario: config.name.clone(),
            seed,
            route_length_m: route.length(),
            ..Default::default()
        };
        let mut tracker = RouteTracker::new(route);
        tracker.update(world.ego.pos);
        self.tracker = Some(tracker);
        self.world = Some(world);
        self.done = false;
        Ok(self.observe())
    }

    /// Runs one decision. Calling `step` after the episode ended is a logic error in the
    /// caller and panics with a message saying so.
    pub fn step(&mut self, action: Action) -> StepResult {
        assert!(
            !self.done,
            "Env::step called after the episode ended; call reset first"
        );
        let config = self.scenario.variants[self.variant].clone();
        let world = self.world.as_mut().expect("reset before step");
        let tracker = self.tracker.as_mut().expect("reset before step");
        let remaining_before = tracker.remaining();
        let mut info = StepInfo::default();
        let mut proximity = false;
        for _ in 0..config.ticks_per_decision() {
            let report = world.tick(action, true);
            info.distance_m += report.moved_m;
            if report.on_road {
                info.cost.curb_encroachment = 1.0;
            }
            if report.red_crossing {
                info.cost.red_crossing = 1.0;
            }
            let s = report.safety;
            info.min_ttc_s = min_opt(info.min_ttc_s, s.min_ttc.map(|x| x.0));
            info.min_pet_s = min_opt(info.min_pet_s, s.min_pet.map(|x| x.0));
            info.ttc_conflicts += s.new_ttc_conflicts;
            info.vehicle_ttc_conflicts += s.new_vehicle_ttc_conflicts;
            info.pet_conflicts += s.new_pet_conflicts;
            proximity |= s.min_ttc.is_some_and(|(t, _)| t < config.safety.ttc_cost_s)
                || s.min_pet.is_some_and(|(t, _)| t < config.safety.pet_cost_s);
            let hit_vehicle = report.collisions.iter().any(|c| c.target.is_vehicle());
            info.collisions.extend(report.collisions);
            if hit_vehicle {
                break;
            }
        }
        tracker.update(world.ego.pos);
        if !info.collisions.is_empty() {
            info.cost.collision = 1.0;
        }
        if proximity {
            info.cost.unsafe_proximity = 1.0;
        }
        let w = &config.safety.cost_weights;
        let cost = w.collision * info.cost.collision
            + w.curb_encroachment * info.cost.curb_encroachment
            + w.red_crossing * info.cost.red_crossing
            + w.unsafe_proximity * info.cost.unsafe_proximity;
        let r = &config.reward;
        let mut reward =
            r.progress_per_m * (remaining_before - tracker.remaining()) - r.time_penalty;
        let st = &mut self.stats;
        st.steps += 1;
        for c in &info.collisions {
            match c.target {
                ContactTarget::Vehicle { compliant, .. } => {
                    st.vehicle_collisions += 1;
                    if compliant && !c.ego_moving {
                        st.collisions_by_compliant_while_stopped += 1;
                    }
                }
                ContactTarget::Walker { .. } => st.walker_collisions += 1,
                ContactTarget::Parked { .. } | ContactTarget::Static { .. } => {
                    st.static_collisions += 1;
                    let kind = match c.target {
                        ContactTarget::Static { kind, .. } => kind.name(),
                        _ => "parked vehicle",
                    };
                    *st.static_collisions_by_kind.entry(kind.into()).or_default() += 1;
                }
            }
        }
        let goal_reached =
            world.ego.pos.distance(tracker.route.goal()) < config.episode.success_radius_m;
        let outcome = if info.collisions.iter().any(|c| c.target.is_vehicle()) {
            reward -= r.vehicle_collision_penalty;
            Some(Outcome::VehicleCollision)
        } else if config.episode.end_on_walker_collision
            && info
                .collisions
                .iter()
                .any(|c| matches!(c.target, ContactTarget::Walker { .. }))
        {
            Some(Outcome::WalkerCollision)
        } else if config.episode.end_on_static_collision
            && info.collisions.iter().any(|c| {
                matches!(
                    c.target,
                    ContactTarget::Static { .. } | ContactTarget::Parked { .. }
                )
            })
        {
            Some(Outcome::StaticCollision)
        } else if goal_reached {
            reward += r.success_bonus;
            Some(Outcome::Success)
        } else if st.steps >= self.timeout_steps {
            Some(Outcome::Timeout)
        } else {
            None
        };
        let truncated = outcome == Some(Outcome::Timeout);
        let terminated = outcome.is_some() && !truncated;
        st.reward += reward;
        st.cost += cost;
        st.cost_steps.add(&info.cost);
        st.ttc_conflicts += info.ttc_conflicts;
        st.vehicle_ttc_conflicts += info.vehicle_ttc_conflicts;
        st.pet_conflicts += info.pet_conflicts;
        st.min_ttc_s = min_opt(st.min_ttc_s, info.min_ttc_s);
        st.min_pet_s = min_opt(st.min_pet_s, info.min_pet_s);
        st.distance_m += info.distance_m;
        st.outcome = outcome;
        info.outcome = outcome;
        self.done = outcome.is_some();
        StepResult {
            obs: self.observe(),
            reward,
            cost,
            terminated,
            truncated,
            info,
        }
    }

    /// The observation of the current state.
    pub fn observe(&self) -> Observation {
        let world = self.world.as_ref().expect("reset before observe");
        let tracker = self.tracker.as_ref().expect("reset before observe");
        let ego = world.ego;
        let to_ego = |p: Vec2| (p - ego.pos).in_frame(ego.heading);
        let range = world.config.safety.measure_range_m;
        let mut actors: Vec<ActorState> = Vec::new();
        for v in &world.traffic.vehicles {
            if v.pos.distance(ego.pos) <= range {
                actors.push(ActorState {
                    actor: Actor::Vehicle(v.id),
                    class: ActorClass::Vehicle(v.kind),
                    pos: v.pos,
                    vel: v.velocity(),
                    heading: v.heading,
                    half_extent: Vec2::new(v.length / 2.0, v.width / 2.0),
                });
            }
        }
        world.crowd.for_each_near(ego.pos, range.min(25.0), |_, w| {
            actors.push(ActorState {
                actor: Actor::Walker(w.id),
                class: ActorClass::Person,
                pos: w.pos,
                vel: w.vel,
                heading: w.vel.angle(),
                half_extent: Vec2::new(w.radius, w.radius),
            });
        });
        actors.sort_by(|a, b| {
            a.pos
                .distance(ego.pos)
                .total_cmp(&b.pos.distance(ego.pos))
                .then(a.actor.cmp(&b.actor))
        });
        let next_crossing = tracker.next_crossing().map(|(rc, distance_m)| {
            let c = &world.town.crossings[rc.crossing];
            CrossingAhead {
                crossing: rc.crossing,
                distance_m,
                length_m: rc.s1 - rc.s0,
                signal: world.crossing_signal(rc.crossing),
                mid_block: c.kind == CrossingKind::MidBlock,
            }
        });
        Observation {
            time_s: world.time,
            ego,
            ego_speed: world.ego_vel.norm(),
            goal: tracker.route.goal(),
            goal_in_ego: to_ego(tracker.route.goal()),
            waypoint_in_ego: to_ego(tracker.waypoint()),
            route_remaining_m: tracker.remaining(),
            ground: world.town.ground_at(ego.pos),
            next_crossing,
            actors,
        }
    }
}

/// Derives independent seeds: `(base, stream, index)` -> seed (SplitMix64 finaliser).
pub fn derive_seed(base: u64, stream: u64, index: u64) -> u64 {
    let mut z = base
        .wrapping_add(stream.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(index.wrapping_mul(0xD1B5_4A32_D192_ED03));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
