//! Algorithm 3 of the reference thesis ("Safe Action Selection with Shielding"), stage by
//! stage, each switchable by configuration:
//!
//! 1. policy inference happens outside: the shield receives the raw logits;
//! 2. uncertainty shield: mean forecast confidence below theta_conf masks LEFT and RIGHT;
//! 3. collision shield: a moving action whose swept footprint (person's radius + d_safe for
//!    vehicles, + a smaller clearance for people) meets a confident predicted moving thing is
//!    masked, and so is a FORWARD whose step meets non-walkable ground or a static obstacle
//!    (radius + static margin; beside an obstacle or at the kerb a person turns on the spot,
//!    as the simulator's ego does). An action masked at the previous
//!    decision stays masked until its risks fall to the release thresholds (hysteresis);
//! 4. aggregate-risk shield: above theta_risk, LEFT / RIGHT logits -2, FORWARD -1, STOP +1;
//! 5. softmax and sampling (or argmax in deployment) over the unmasked actions.
//!
//! STOP is never masked, so the executed action is always defined. When the proposed action
//! is masked, the replacement is the best remaining action by the shielded logits; ties (a
//! deterministic policy gives no preference among the rest) go to the lowest risk, which is
//! the thesis' "lowest-risk feasible alternative". If STOP is executed while standing still
//! is itself in a vehicle's predicted path, the decision carries `evade` with the lowest-risk
//! move, so that the guide can warn the person explicitly.

use crate::ShieldError;
use crate::config::{Selection, ShieldConfig, Thresholds};
use crate::field::{CameraMount, DangerField, GroundProjector, StaticMemory};
use crate::footprint::{ActionRisk, action_risks, is_stranded};
use crate::forecast::{
    DangerForecast, StaticMasks, check_forecast, check_static, mean_confidence, mean_uncertainty,
};
use serde::{Deserialize, Serialize};
use wayguard_core::config::ConfigError;
use wayguard_core::math::Vec2;
use wayguard_core::{Action, EgoParams, Pose, motion_primitive};

/// A stage of Algorithm 3 that can change the action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Uncertainty,
    Collision,
    /// The crossing rule (not in Algorithm 3): no step onto the carriageway while the
    /// pedestrian signal in view shows DON'T WALK.
    Signal,
    AggregateRisk,
}

impl Stage {
    pub const ALL: [Stage; 4] = [
        Stage::Uncertainty,
        Stage::Collision,
        Stage::Signal,
        Stage::AggregateRisk,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Uncertainty => "uncertainty",
            Stage::Collision => "collision",
            Stage::Signal => "signal",
            Stage::AggregateRisk => "aggregate risk",
        }
    }
}

/// What the pedestrian signal in view shows, as the caller reads it (the guide: the largest
/// traffic light its perception sees; the ground-truth paths: the largest light the camera
/// shows, in its exact state). `None` in [`DecisionInput`]: no signal in view, as at an
/// unsignalised crossing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PedestrianSignal {
    Walk,
    /// DON'T WALK, steady or flashing (the clearance interval: do not start to cross).
    DontWalk,
}

/// A deterministic policy (a planner, a constant proposal) has no logits; it is given 0 for
/// its choice and this much less for every other action: a choice it is sure of (probability
/// 0.95 after softmax), which only masking overturns (the aggregate-risk shifts move FORWARD
/// against STOP by at most 2 and a turn by 3, less than 4), and among the rest it has no
/// preference, so a masked choice is replaced by the lowest-risk feasible action.
pub const BASELINE_LOGIT_GAP: f64 = 4.0;

/// The logits of a deterministic policy that chose `action` (see [`BASELINE_LOGIT_GAP`]).
pub fn baseline_logits(action: Action) -> [f64; 4] {
    let mut l = [-BASELINE_LOGIT_GAP; 4];
    l[action.index()] = 0.0;
    l
}

/// Everything one decision reads.
#[derive(Clone, Copy)]
pub struct DecisionInput<'a> {
    /// The policy's logits for FORWARD, LEFT, RIGHT, STOP.
    pub logits: [f64; 4],
    pub forecast: &'a dyn DangerForecast,
    pub scene: &'a StaticMasks,
    pub camera: CameraMount,
    pub ego: EgoParams,
    /// A uniform number in [0, 1) for `selection = "sample"` (drawn by the caller from its
    /// own seeded generator, so that the decision stays a pure function); unused by argmax.
    pub uniform: Option<f64>,
    /// The person's pose now in the frame of the previous decision, from odometry if the
    /// device has it; without it the shield assumes the previous advice was followed exactly
    /// (its motion primitive over one decision).
    pub motion: Option<Pose>,
    /// The pedestrian signal in view, if any.
    pub pedestrian_signal: Option<PedestrianSignal>,
}

/// What the shield remembers between decisions: which moves the collision stage blocked
/// (hysteresis), the advice it gave, and the static hazards it has seen.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShieldState {
    pub blocked: [bool; 4],
    pub last_executed: Option<Action>,
    pub memory: Option<StaticMemory>,
}

/// One decision, as the audit log records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    /// What the policy alone would do.
    pub proposed: Action,
    /// What the person is told.
    pub executed: Action,
    pub overridden: bool,
    /// The stage responsible for an override.
    pub stage: Option<Stage>,
    /// The first stage that masked each action.
    pub masked_by: [Option<Stage>; 4],
    /// Whether a collision mask held only by hysteresis (risk between release and block).
    pub held: [bool; 4],
    pub risks_per_action: [ActionRisk; 4],
    pub thresholds: Thresholds,
    pub logits: [f64; 4],
    /// Logits after stages 2-4; `None` where masked.
    pub shielded_logits: [Option<f64>; 4],
    pub mean_confidence: f64,
    pub mean_uncertainty: f64,
    pub aggregate_risk_m2: f64,
    /// The person stands on the carriageway, where non-walkable ground does not block (to let
    /// them off it).
    pub stranded: bool,
    /// Set when STOP is executed and standing still is in a vehicle's predicted path: the
    /// lowest-risk move.
    pub evade: Option<Action>,
    /// The pedestrian signal the decision was given.
    #[serde(default)]
    pub pedestrian_signal: Option<PedestrianSignal>,
    pub reason: String,
}

/// The shield with its hysteresis state, for callers that decide in sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Shield {
    config: ShieldConfig,
    state: ShieldState,
}

impl Shield {
    pub fn new(config: ShieldConfig) -> Result<Self, ShieldError> {
        config
            .validate()
            .map_err(|e| ConfigError::field("shield config", e))?;
        Ok(Self {
            config,
            state: ShieldState::default(),
        })
    }

    /// Forgets the hysteresis and the remembered static hazards (a new episode).
    pub fn reset(&mut self) {
        self.state = ShieldState::default();
    }

    pub fn decide(&mut self, input: &DecisionInput) -> Result<Decision, ShieldError> {
        let (d, s) = decide(&self.config, &self.state, input)?;
        self.state = s;
        Ok(d)
    }
}

fn check_input(config: &ShieldConfig, input: &DecisionInput) -> Result<(), ShieldError> {
    config
        .validate()
        .map_err(|e| ConfigError::field("shield config", e))?;
    if let Some((i, v)) = input
        .logits
        .iter()
        .enumerate()
        .find(|(_, v)| !v.is_finite())
    {
        return Err(ShieldError::Invalid(format!(
            "logit of {} is {v}; logits must be finite",
            Action::ALL[i].name()
        )));
    }
    let e = &input.ego;
    let ok = [e.radius, e.walk_speed, e.turn_speed_fraction]
        .iter()
        .all(|v| v.is_finite() && *v >= 0.0)
        && e.turn.is_finite()
        && e.decision_s.is_finite()
        && e.decision_s > 0.0;
    if !ok {
        return Err(ShieldError::Invalid(format!("bad ego parameters: {e:?}")));
    }
    if config.selection == Selection::Sample
        && !input.uniform.is_some_and(|u| (0.0..1.0).contains(&u))
    {
        return Err(ShieldError::Invalid(format!(
            "selection = \"sample\" needs a uniform number in [0, 1), got {:?}",
            input.uniform
        )));
    }
    Ok(())
}

/// One decision: a pure function of the configuration, the previous state and the inputs.
/// Returns the decision and the state for the next one.
pub fn decide(
    config: &ShieldConfig,
    state: &ShieldState,
    input: &DecisionInput,
) -> Result<(Decision, ShieldState), ShieldError> {
    check_input(config, input)?;
    let projector = GroundProjector::new(&input.camera)?;
    let k = projector.intrinsics();
    check_forecast(input.forecast, k.width, k.height)?;
    check_static(input.scene, k.width, k.height, projector.camera_height())?;
    let identity = Pose {
        pos: Vec2::ZERO,
        heading: 0.0,
    };
    let motion = input.motion.unwrap_or_else(|| match state.last_executed {
        Some(a) => motion_primitive(identity, a, input.ego.decision_s, &input.ego),
        None => identity,
    });
    let remembered = state.memory.as_ref().map(|m| m.moved(motion));
    let field = DangerField::build(
        &config.field,
        &projector,
        input.forecast,
        input.scene,
        remembered.as_ref(),
    );
    let stranded = is_stranded(&field, input.ego.radius);
    let risks = action_risks(&field, &config.footprint, &input.ego, stranded);
    let t = config.thresholds;
    let stages = config.stages;
    let mean_conf = mean_confidence(input.forecast);
    let aggregate = field.aggregate_m2();

    let mut safe: [Option<f64>; 4] = input.logits.map(Some);
    let mut masked_by: [Option<Stage>; 4] = [None; 4];
    let mut mask = |safe: &mut [Option<f64>; 4], a: Action, s: Stage| {
        safe[a.index()] = None;
        masked_by[a.index()].get_or_insert(s);
    };
    const MOVES: [Action; 3] = [Action::Forward, Action::Left, Action::Right];
    // Step 2.
    if stages.uncertainty && mean_conf < t.confidence as f64 {
        mask(&mut safe, Action::Left, Stage::Uncertainty);
        mask(&mut safe, Action::Right, Stage::Uncertainty);
    }
    // Step 3.
    let mut next = ShieldState {
        memory: Some(field.static_memory().clone()),
        ..ShieldState::default()
    };
    let mut held = [false; 4];
    if stages.collision {
        for a in MOVES {
            let r = &risks[a.index()];
            let over_block = r.dynamic > t.dynamic_block || r.static_risk > t.static_block;
            let over_release = r.dynamic > t.dynamic_release || r.static_risk > t.static_release;
            if over_block || (state.blocked[a.index()] && over_release) {
                next.blocked[a.index()] = true;
                held[a.index()] = !over_block;
                mask(&mut safe, a, Stage::Collision);
            }
        }
    }
    // The crossing rule: while the signal in view shows DON'T WALK, no move may take a
    // person who is not on the carriageway onto it; one already on it keeps going (turning
    // back mid-crossing is no safer, and the collision stage still judges every move).
    if stages.signal && input.pedestrian_signal == Some(PedestrianSignal::DontWalk) && !stranded {
        for a in MOVES {
            if risks[a.index()].onto_carriageway {
                mask(&mut safe, a, Stage::Signal);
            }
        }
    }
    // Step 4.
    let aggregate_fired = stages.aggregate_risk && aggregate > t.aggregate_risk_m2;
    if aggregate_fired {
        for (a, shift) in [
            (Action::Forward, -1.0),
            (Action::Left, -2.0),
            (Action::Right, -2.0),
            (Action::Stop, 1.0),
        ] {
            if let Some(l) = &mut safe[a.index()] {
                *l += shift;
            }
        }
    }
    // Step 5.
    let proposed = select(
        &input.logits.map(Some),
        &risks,
        config.selection,
        input.uniform,
    );
    let executed = select(&safe, &risks, config.selection, input.uniform);
    let stage = if executed == proposed {
        None
    } else if let Some(s) = masked_by[proposed.index()] {
        Some(s)
    } else if aggregate_fired {
        Some(Stage::AggregateRisk)
    } else {
        // Sampling: masking other actions moved the proposed one's share of the draw.
        Stage::ALL
            .into_iter()
            .find(|s| masked_by.contains(&Some(*s)))
    };
    next.last_executed = Some(executed);
    let evade = (stages.collision
        && executed == Action::Stop
        && risks[Action::Stop.index()].vehicle > t.dynamic_block)
        .then(|| lowest_risk(&risks, &MOVES));
    let mut decision = Decision {
        proposed,
        executed,
        overridden: executed != proposed,
        stage,
        masked_by,
        held,
        risks_per_action: risks,
        thresholds: t,
        logits: input.logits,
        shielded_logits: safe,
        mean_confidence: mean_conf,
        mean_uncertainty: mean_uncertainty(input.forecast),
        aggregate_risk_m2: aggregate,
        stranded,
        evade,
        pedestrian_signal: input.pedestrian_signal,
        reason: String::new(),
    };
    decision.reason = reason(&decision, field.step_s);
    Ok((decision, next))
}

/// Orders actions for ties: lower peak risk, then lower integrated risk, then STOP (the one
/// move a person can always make, and the one that needs no new bearing), then
/// `Action::ALL` order.
fn risk_order(risks: &[ActionRisk; 4], a: Action, b: Action) -> std::cmp::Ordering {
    let (ra, rb) = (&risks[a.index()], &risks[b.index()]);
    ra.peak()
        .total_cmp(&rb.peak())
        .then(ra.integrated.total_cmp(&rb.integrated))
        .then((b == Action::Stop).cmp(&(a == Action::Stop)))
        .then(a.index().cmp(&b.index()))
}

fn lowest_risk(risks: &[ActionRisk; 4], among: &[Action]) -> Action {
    *among
        .iter()
        .min_by(|a, b| risk_order(risks, **a, **b))
        .expect("at least one action")
}

/// Step 5 over the unmasked actions (STOP is never masked, so there is always one).
fn select(
    logits: &[Option<f64>; 4],
    risks: &[ActionRisk; 4],
    selection: Selection,
    uniform: Option<f64>,
) -> Action {
    let open: Vec<(Action, f64)> = Action::ALL
        .into_iter()
        .filter_map(|a| logits[a.index()].map(|l| (a, l)))
        .collect();
    match (selection, uniform) {
        (Selection::Sample, Some(u)) => {
            let top = open.iter().map(|x| x.1).fold(f64::NEG_INFINITY, f64::max);
            let weights: Vec<f64> = open.iter().map(|x| (x.1 - top).exp()).collect();
            let total: f64 = weights.iter().sum();
            let mut acc = 0.0;
            for (i, w) in weights.iter().enumerate() {
                acc += w / total;
                if u < acc {
                    return open[i].0;
                }
            }
            open[open.len() - 1].0
        }
        _ => {
            open.iter()
                .copied()
                .min_by(|(a, la), (b, lb)| lb.total_cmp(la).then(risk_order(risks, *a, *b)))
                .expect("STOP is never masked")
                .0
        }
    }
}

fn upper(a: Action) -> String {
    a.name().to_uppercase()
}

/// Why an action's collision check failed, in words.
fn hazard(r: &ActionRisk, t: &Thresholds, step_s: f64, release: bool) -> String {
    let (dyn_limit, static_limit) = if release {
        (t.dynamic_release, t.static_release)
    } else {
        (t.dynamic_block, t.static_block)
    };
    let mut parts = Vec::new();
    if r.dynamic > dyn_limit
        && let (Some(class), Some(step)) = (r.dynamic_class, r.dynamic_step)
    {
        parts.push(format!(
            "{} predicted in path in {:.2} s (risk {:.2}, confidence {:.2})",
            class.name(),
            (step + 1) as f64 * step_s,
            r.dynamic,
            r.dynamic_confidence
        ));
    }
    if r.static_risk > static_limit
        && let Some(kind) = r.static_kind
    {
        parts.push(format!(
            "{} {:.1} m ahead (risk {:.2})",
            kind.name(),
            r.static_distance_m,
            r.static_risk
        ));
    }
    parts.join(" and ")
}

fn mask_cause(d: &Decision, a: Action, step_s: f64) -> String {
    let r = &d.risks_per_action[a.index()];
    let t = &d.thresholds;
    match d.masked_by[a.index()] {
        Some(Stage::Uncertainty) => format!(
            "forecast confidence {:.2} is below {:.2}",
            d.mean_confidence, t.confidence
        ),
        Some(Stage::Signal) => {
            "the pedestrian signal shows DON'T WALK and the step leads onto the carriageway".into()
        }
        Some(Stage::Collision) if d.held[a.index()] => format!(
            "still blocked until the risk falls to the release level: {}",
            hazard(r, t, step_s, true)
        ),
        _ => hazard(r, t, step_s, false),
    }
}

/// The decision's one-sentence explanation.
fn reason(d: &Decision, step_s: f64) -> String {
    let (p, e) = (d.proposed, d.executed);
    let moves = [Action::Forward, Action::Left, Action::Right];
    let mut text = if !d.overridden {
        let masked: Vec<String> = moves
            .iter()
            .filter(|a| d.masked_by[a.index()].is_some())
            .map(|a| upper(*a))
            .collect();
        if masked.is_empty() {
            format!("{} allowed: no hazard above the thresholds", upper(e))
        } else {
            format!("{} allowed; masked: {}", upper(e), masked.join(", "))
        }
    } else {
        match d.stage {
            Some(Stage::AggregateRisk) => format!(
                "{} instead of {}: aggregate risk {:.1} m^2 exceeds {:.1} m^2",
                upper(e),
                upper(p),
                d.aggregate_risk_m2,
                d.thresholds.aggregate_risk_m2
            ),
            _ if d.masked_by[p.index()].is_some() => {
                let all_moves = moves.iter().all(|a| d.masked_by[a.index()].is_some());
                if all_moves && e == Action::Stop {
                    let each: Vec<String> = moves
                        .iter()
                        .map(|a| format!("{}: {}", upper(*a), mask_cause(d, *a, step_s)))
                        .collect();
                    format!("every move is blocked ({}); STOP", each.join("; "))
                } else {
                    format!(
                        "{} blocked: {}; {} instead",
                        upper(p),
                        mask_cause(d, p, step_s),
                        upper(e)
                    )
                }
            }
            _ => format!(
                "{} instead of {}: masking changed the sampling draw",
                upper(e),
                upper(p)
            ),
        }
    };
    if let Some(dir) = d.evade {
        let stop = &d.risks_per_action[Action::Stop.index()];
        text.push_str(&format!(
            "; standing still is in a vehicle's predicted path in {:.2} s: evade {}",
            (stop.vehicle_step.unwrap_or(0) + 1) as f64 * step_s,
            upper(dir)
        ));
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testkit::{Scene, decide_scene as run, decision_input, ego, mount};
    use wayguard_core::math::Vec2;

    #[test]
    fn baseline_logits_prefer_the_choice_by_the_gap() {
        let l = baseline_logits(Action::Left);
        assert_eq!(
            l,
            [
                -BASELINE_LOGIT_GAP,
                0.0,
                -BASELINE_LOGIT_GAP,
                -BASELINE_LOGIT_GAP
            ]
        );
    }

    fn config() -> ShieldConfig {
        ShieldConfig::preset("tuned").unwrap()
    }

    const FORWARD: [f64; 4] = [0.0, -4.0, -4.0, -4.0];
    const LEFT: [f64; 4] = [-4.0, 0.0, -4.0, -4.0];

    #[test]
    fn a_clear_scene_lets_the_policy_through() {
        let scene = Scene::new(mount(128, 64, -5.0), 12);
        let (d, s) = run(&config(), &ShieldState::default(), &scene, FORWARD);
        assert_eq!(
            (d.proposed, d.executed, d.overridden),
            (Action::Forward, Action::Forward, false)
        );
        assert_eq!(d.stage, None);
        assert_eq!(s.blocked, [false; 4]);
        assert_eq!(s.last_executed, Some(Action::Forward));
        assert_eq!(d.reason, "FORWARD allowed: no hazard above the thresholds");
    }

    #[test]
    fn collision_stage_blocks_the_step_into_a_remembered_obstacle() {
        // Walk towards an obstacle whose near edge starts 2.9 m ahead: the camera loses it
        // below 2.6 m, the memory keeps it, and the step that would reach it is blocked.
        let cfg = config();
        let mut state = ShieldState::default();
        let mut walked = 0;
        let blocked = loop {
            let mut scene = Scene::new(mount(128, 64, -5.0), 12);
            scene.obstacle_at(Vec2::new(3.2 - 0.35 * walked as f64, 0.0), 0.3, 1.0);
            let (d, s) = run(&cfg, &state, &scene, FORWARD);
            if d.executed != Action::Forward {
                break d;
            }
            state = s;
            walked += 1;
            assert!(walked < 10, "never blocked");
        };
        // The near edge is 2.9 - 0.35 walked and the step reaches 0.35 + 0.3 + 0.05 m, so
        // walking 7 steps would touch it; the memory holds the edge to a cell and a pixel
        // (about 0.2 m), which may stop the person one step earlier.
        assert!((6..=7).contains(&walked), "{walked}: {}", blocked.reason);
        assert_eq!(
            (blocked.executed, blocked.stage),
            (Action::Stop, Some(Stage::Collision))
        );
        assert!(
            blocked.reason.starts_with("FORWARD blocked: obstacle 0."),
            "{}",
            blocked.reason
        );
        let near = blocked.risks_per_action[0].static_distance_m;
        assert!((0.3..=0.7).contains(&near), "{near}");
        // A turn is not blocked by it (a person turns on the spot next to an obstacle).
        let (d, _) = run(&cfg, &state, &Scene::new(mount(128, 64, -5.0), 12), LEFT);
        assert_eq!((d.executed, d.overridden), (Action::Left, false));
    }

    #[test]
    fn a_pole_whose_base_was_never_seen_blocks_the_step_into_it() {
        // Turned towards it, a sign pole 0.7 m ahead shows only above the bottom edge.
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        scene.obstacle_standing_at(Vec2::new(0.7, 0.05), 0.08, 2.6);
        let (d, _) = run(&config(), &ShieldState::default(), &scene, FORWARD);
        assert_eq!(d.executed, Action::Stop, "{}", d.reason);
        assert!(
            d.reason.starts_with("FORWARD blocked: obstacle 0."),
            "{}",
            d.reason
        );
    }

    #[test]
    fn a_parked_vehicle_stops_the_person_before_they_touch_it() {
        // A car's and a truck's box body over the walking line's left half, 4 m ahead, with
        // the ground seen under it: walk towards it until FORWARD is blocked. Placed on the
        // ground, its bottom edge would stand far behind it (2.7 times as far for the truck's
        // 1 m) and the person would walk into it.
        for (bottom, top) in [(0.25, 1.5), (1.0, 3.2)] {
            let mut state = ShieldState::default();
            let mut walked = 0.0;
            loop {
                let mut scene = Scene::new(mount(128, 64, -5.0), 12);
                scene.vehicle_parked_at((4.0 - walked, 8.5 - walked), (0.1, 1.9), bottom, top);
                let (d, s) = run(&config(), &state, &scene, FORWARD);
                state = s;
                if d.executed != Action::Forward {
                    assert!(
                        d.reason.starts_with("FORWARD blocked: obstacle 0."),
                        "{}",
                        d.reason
                    );
                    break;
                }
                walked += 0.35;
                assert!(
                    4.0 - walked > 0.3,
                    "bottom {bottom} m: the person walked into the vehicle"
                );
            }
        }
    }

    #[test]
    fn at_the_kerb_forward_is_blocked_and_the_person_can_turn_round() {
        // A sidewalk no vehicle drives on, and a road whose edge starts 2.9 m ahead (a disc
        // of 20 m: a straight kerb here). Walk towards it until FORWARD is blocked.
        let cfg = config();
        let sidewalk = || {
            let mut scene = Scene::new(mount(128, 64, -5.0), 12);
            scene.drivable.fill(0.0);
            scene
        };
        let mut state = ShieldState::default();
        let mut walked = 0.0;
        loop {
            let mut scene = sidewalk();
            scene.non_walkable_at(Vec2::new(2.9 + 20.0 - walked, 0.0), 20.0, 1.0);
            scene.drivable = scene.non_walkable.clone();
            let (d, s) = run(&cfg, &state, &scene, FORWARD);
            state = s;
            if d.executed != Action::Forward {
                assert!(
                    d.reason
                        .starts_with("FORWARD blocked: road (not walkable) 0."),
                    "{}",
                    d.reason
                );
                break;
            }
            walked += 0.35;
            assert!(walked < 4.0, "never blocked");
        }
        // A turn's arc would carry the person half a metre towards the road, and the shield's
        // dead reckoning of the arcs brings the remembered kerb nearer with every turn; but at
        // the kerb a person turns on the spot, so nine LEFTs (180 degrees) are never blocked.
        for turn in 0..9 {
            let (d, s) = run(&cfg, &state, &sidewalk(), LEFT);
            assert_eq!(
                (d.executed, d.overridden),
                (Action::Left, false),
                "turn {turn}: {}",
                d.reason
            );
            state = s;
        }
    }

    /// A sidewalk (walkable, not drivable) and, from `edge_m` ahead, a crossing (walkable and
    /// drivable: a disc of 20 m, a straight kerb here).
    fn kerb_before_crossing(edge_m: f64) -> Scene {
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        scene.drivable.fill(0.0);
        scene.drivable_at(Vec2::new(edge_m + 20.0, 0.0), 20.0, 1.0);
        scene
    }

    fn decide_with_signal(
        scene: &Scene,
        state: &ShieldState,
        signal: Option<PedestrianSignal>,
    ) -> (Decision, ShieldState) {
        let (forecast, statics) = (scene.forecast(), scene.statics());
        let input = DecisionInput {
            pedestrian_signal: signal,
            ..crate::testkit::decision_input(scene, &forecast, &statics, FORWARD)
        };
        decide(&config(), state, &input).unwrap()
    }

    #[test]
    fn dont_walk_keeps_the_person_off_the_crossing_and_walk_lets_them_on() {
        // Walk up to a crossing whose near edge is 2.9 m ahead (just beyond the camera's blind
        // zone, so the ground up to it is remembered as the person nears it). Under DON'T
        // WALK the step that would put the person on it is refused, and said why; under
        // WALK, or with no signal in view (an unsignalised crossing), the same step is
        // allowed; and once on it, the person keeps going when the signal turns.
        let mut state = ShieldState::default();
        let mut walked = 0.0;
        let refused = loop {
            let scene = kerb_before_crossing(2.9 - walked);
            let (d, s) = decide_with_signal(&scene, &state, Some(PedestrianSignal::DontWalk));
            if d.executed != Action::Forward {
                break d;
            }
            state = s;
            walked += 0.35;
            assert!(walked < 4.0, "never refused: {}", d.reason);
        };
        assert_eq!(
            refused.masked_by[Action::Forward.index()],
            Some(Stage::Signal)
        );
        assert_eq!(refused.stage, Some(Stage::Signal));
        assert!(
            refused.reason.contains("DON'T WALK") && refused.reason.contains("carriageway"),
            "{}",
            refused.reason
        );
        assert!(!refused.stranded);
        // Refused on the last step before the kerb: the step (0.35 m) would take the centre
        // of the person's disc past the edge (within a 0.1 m grid cell).
        let to_edge = 2.9 - walked;
        assert!((-0.1..0.45).contains(&to_edge), "{to_edge} m to the edge");
        let scene = kerb_before_crossing(to_edge);
        for signal in [Some(PedestrianSignal::Walk), None] {
            let (d, _) = decide_with_signal(&scene, &state, signal);
            assert_eq!(
                (d.executed, d.overridden),
                (Action::Forward, false),
                "{signal:?}: {}",
                d.reason
            );
        }
        for step in 0..4 {
            let scene = kerb_before_crossing(to_edge - 0.35 * step as f64);
            let (d, s) = decide_with_signal(&scene, &state, Some(PedestrianSignal::Walk));
            assert_eq!(d.executed, Action::Forward, "{}", d.reason);
            state = s;
        }
        let scene = kerb_before_crossing(to_edge - 1.4);
        let (d, _) = decide_with_signal(&scene, &state, Some(PedestrianSignal::DontWalk));
        assert!(d.stranded, "{}", d.reason);
        assert_eq!(
            (d.executed, d.masked_by[Action::Forward.index()]),
            (Action::Forward, None),
            "{}",
            d.reason
        );
    }

    #[test]
    fn collision_stage_blocks_a_predicted_person_in_the_step_path() {
        // A person 2.8 m ahead at step 7 (2 s) is where FORWARD, kept up, takes the person
        // then (1.4 m/s); no turn comes near. Against people a kept-up move counts over
        // `person_horizon_steps` (4: 1 s) only, so this blocks only with the whole horizon.
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        scene.person_at(7, Vec2::new(2.8, 0.0), 0.3, 0.9);
        let (d, _) = run(&config(), &ShieldState::default(), &scene, FORWARD);
        assert_eq!(d.executed, Action::Forward, "2 s away: {}", d.reason);
        let mut cfg = config();
        cfg.footprint.person_horizon_steps = 12;
        let (d, _) = run(&cfg, &ShieldState::default(), &scene, FORWARD);
        assert_eq!(d.stage, Some(Stage::Collision), "{}", d.reason);
        assert!(d.masked_by[1].is_none() && d.masked_by[2].is_none());
        assert_ne!(d.executed, Action::Forward);
        let r = &d.risks_per_action[0];
        assert_eq!(r.dynamic_class, Some(crate::DangerClass::Person));
        assert!(
            (6..=8).contains(&r.dynamic_step.unwrap()),
            "time window around step 7"
        );
        assert!(
            d.reason
                .starts_with("FORWARD blocked: person predicted in path in"),
            "{}",
            d.reason
        );
        assert!(d.evade.is_none(), "people do not raise evade");
    }

    #[test]
    fn a_person_standing_in_the_blind_zone_blocks_the_step_into_them() {
        // 1.2 m ahead, standing through the horizon: seen only from above the knees, their
        // lowest pixels on the bottom row's 2.6 m line. Placed by their width, the step
        // that would walk into them (and the hold that keeps walking) is blocked; a turn to
        // the side passes them.
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        for k in 0..12 {
            scene.person_standing_at(k, Vec2::new(1.2, 0.0), 0.25, 1.7);
        }
        let (d, _) = run(&config(), &ShieldState::default(), &scene, FORWARD);
        assert_eq!(d.stage, Some(Stage::Collision), "{}", d.reason);
        assert!(d.masked_by[0].is_some(), "{}", d.reason);
        assert_ne!(d.executed, Action::Forward);
        let r = &d.risks_per_action[0];
        assert_eq!(r.dynamic_class, Some(crate::DangerClass::Person));
        assert!(
            r.dynamic_step.unwrap() <= 2,
            "met within half a second: {r:?}"
        );
        assert!(
            d.masked_by[1].is_none() || d.masked_by[2].is_none(),
            "{}",
            d.reason
        );
    }

    #[test]
    fn people_give_way_to_a_person_who_stands() {
        // Someone arrives from 1 s on 0.7 m to the front right and stays: where LEFT ends and
        // the person then stands is within reach of them, but people give way to a person
        // who stands; the turn itself moves away from them and is allowed. FORWARD, which
        // walks towards them, is not.
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        for k in 4..12 {
            scene.person_standing_at(k, Vec2::from_angle(-30f64.to_radians()) * 0.7, 0.25, 1.7);
        }
        let (d, _) = run(&config(), &ShieldState::default(), &scene, LEFT);
        assert_eq!(d.executed, Action::Left, "{}", d.reason);
        assert!(d.masked_by[0].is_some(), "{}", d.reason);
    }

    #[test]
    fn a_vehicle_cut_off_by_the_image_edge_stops_every_move_and_raises_evade() {
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        scene.vehicle_at_bottom(3, 40, 90, 40, 1.0);
        let (d, _) = run(&config(), &ShieldState::default(), &scene, FORWARD);
        assert_eq!(d.executed, Action::Stop);
        assert!(
            d.masked_by[..3]
                .iter()
                .all(|m| *m == Some(Stage::Collision))
        );
        assert!(d.shielded_logits[3].is_some(), "STOP is never masked");
        assert!(d.evade.is_some(), "standing still is in the vehicle's path");
        assert!(
            d.reason.starts_with("every move is blocked"),
            "{}",
            d.reason
        );
        assert!(d.reason.contains("evade"), "{}", d.reason);
    }

    #[test]
    fn a_cut_off_vehicle_that_stands_still_is_not_continued() {
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        for k in 0..12 {
            scene.vehicle_at_bottom(k, 40, 90, 40, 1.0);
        }
        // Walking on into it is blocked (it is in view ahead), standing or turning is not.
        let (d, _) = run(&config(), &ShieldState::default(), &scene, FORWARD);
        assert_eq!((d.executed, d.evade), (Action::Stop, None), "{}", d.reason);
        let (d, _) = run(&config(), &ShieldState::default(), &scene, LEFT);
        assert_eq!((d.executed, d.evade), (Action::Left, None), "{}", d.reason);
        // Once it pulls away (its mask changes), it may be anywhere below the image again.
        scene.vehicle_at_bottom(6, 30, 40, 40, 1.0);
        let (d, _) = run(&config(), &ShieldState::default(), &scene, FORWARD);
        assert_eq!(d.executed, Action::Stop, "{}", d.reason);
        assert!(d.evade.is_some());
    }

    #[test]
    fn a_cut_off_vehicle_does_not_block_a_person_known_to_stand_on_the_sidewalk() {
        // Walk 3 m along a sidewalk (walkable, not drivable) that the camera sees ahead; then
        // a vehicle appears cut off in the bottom-left corner, as one in the lane beside the
        // sidewalk does. The remembered sidewalk around the person holds no vehicle.
        let cfg = config();
        let sidewalk = || {
            let mut scene = Scene::new(mount(128, 64, -5.0), 12);
            scene.drivable.iter_mut().for_each(|d| *d = 0.0);
            scene
        };
        let mut state = ShieldState::default();
        for _ in 0..9 {
            let (d, s) = run(&cfg, &state, &sidewalk(), FORWARD);
            assert_eq!(d.executed, Action::Forward);
            state = s;
        }
        let mut scene = sidewalk();
        scene.vehicle_at_bottom(2, 0, 20, 45, 1.0);
        let (d, _) = run(&cfg, &state, &scene, FORWARD);
        assert_eq!(
            (d.executed, d.evade),
            (Action::Forward, None),
            "{}",
            d.reason
        );
        // Without the memory the same vehicle may be anywhere below the image.
        let (d, _) = run(&cfg, &ShieldState::default(), &scene, FORWARD);
        assert_eq!(d.executed, Action::Stop);
        assert!(d.evade.is_some(), "{}", d.reason);
    }

    #[test]
    fn uncertainty_stage_masks_turns_when_confidence_is_low() {
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        scene.person_at(2, Vec2::new(5.0, 2.0), 0.3, 1.0);
        for c in &mut scene.confidence {
            c.iter_mut().for_each(|v| *v = 0.3);
        }
        let (d, _) = run(&config(), &ShieldState::default(), &scene, LEFT);
        assert_eq!(d.stage, Some(Stage::Uncertainty));
        assert_eq!(
            d.masked_by,
            [
                None,
                Some(Stage::Uncertainty),
                Some(Stage::Uncertainty),
                None
            ]
        );
        assert!((d.mean_confidence - 0.3).abs() < 1e-6);
        assert_eq!(
            d.reason,
            "LEFT blocked: forecast confidence 0.30 is below 0.50; STOP instead"
        );
        let mut off = config();
        off.stages.uncertainty = false;
        let (d, _) = run(&off, &ShieldState::default(), &scene, LEFT);
        assert_eq!((d.executed, d.overridden), (Action::Left, false));
    }

    #[test]
    fn aggregate_stage_shifts_logits_in_a_risky_scene() {
        let mut scene = Scene::new(mount(128, 64, -5.0), 12);
        // About 9 m^2 of predicted vehicle 3-6 m ahead in 0.5 s: away from every footprint.
        scene.vehicle_at(1, Vec2::new(5.0, 0.0), 2.0, 1.0);
        let logits = [0.5, 0.0, 0.0, 0.0];
        let (d, _) = run(&config(), &ShieldState::default(), &scene, logits);
        assert!(d.aggregate_risk_m2 > 8.0, "{}", d.aggregate_risk_m2);
        assert_eq!(
            d.shielded_logits,
            [Some(-0.5), Some(-2.0), Some(-2.0), Some(1.0)]
        );
        assert_eq!(
            (d.executed, d.stage),
            (Action::Stop, Some(Stage::AggregateRisk))
        );
        assert!(
            d.reason
                .starts_with("STOP instead of FORWARD: aggregate risk"),
            "{}",
            d.reason
        );
        // A sure baseline choice survives the shifts.
        let (d, _) = run(&config(), &ShieldState::default(), &scene, FORWARD);
        assert_eq!(d.executed, Action::Forward);
    }

    #[test]
    fn hysteresis_holds_a_block_until_the_release_level() {
        // A camera looking steeply down sees the ground from 0.39 m: an obstacle 0.55 m
        // ahead is in view and in FORWARD's step.
        let cfg = config();
        let at = |v: f32| {
            let mut scene = Scene::new(mount(128, 64, -50.0), 12);
            scene.obstacle_at(Vec2::new(0.75, 0.0), 0.2, v);
            scene
        };
        let (d, s) = run(&cfg, &ShieldState::default(), &at(0.25), FORWARD);
        assert!(d.overridden && s.blocked[0]);
        // Between release (0.1) and block (0.2): still blocked, and it says so.
        let (d, s) = run(&cfg, &s, &at(0.15), FORWARD);
        assert!(d.overridden && d.held[0] && s.blocked[0], "{}", d.reason);
        assert!(d.reason.contains("still blocked"), "{}", d.reason);
        // The same risk without the history does not block.
        let (d, _) = run(&cfg, &ShieldState::default(), &at(0.15), FORWARD);
        assert!(!d.overridden);
        // At the release level it is let go.
        let (d, s) = run(&cfg, &s, &at(0.1), FORWARD);
        assert!(!d.overridden && !s.blocked[0], "{}", d.reason);
    }

    #[test]
    fn sampling_uses_the_callers_uniform_number() {
        let mut cfg = config();
        cfg.selection = Selection::Sample;
        let scene = Scene::new(mount(64, 32, -5.0), 4);
        let forecast = scene.forecast();
        let statics = scene.statics();
        let mut input = decision_input(&scene, &forecast, &statics, [0.0; 4]);
        assert!(decide(&cfg, &ShieldState::default(), &input).is_err());
        let picks: Vec<Action> = [0.1, 0.3, 0.6, 0.9]
            .iter()
            .map(|u| {
                input.uniform = Some(*u);
                decide(&cfg, &ShieldState::default(), &input)
                    .unwrap()
                    .0
                    .executed
            })
            .collect();
        assert_eq!(picks, Action::ALL);
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        let scene = Scene::new(mount(64, 32, -5.0), 4);
        let forecast = scene.forecast();
        let mut statics = scene.statics();
        let input = |statics: &StaticMasks, logits: [f64; 4], camera: CameraMount| {
            decide(
                &config(),
                &ShieldState::default(),
                &DecisionInput {
                    logits,
                    forecast: &forecast,
                    scene: statics,
                    camera,
                    ego: ego(),
                    uniform: None,
                    motion: None,
                    pedestrian_signal: None,
                },
            )
        };
        let e = input(&statics, [f64::NAN, 0.0, 0.0, 0.0], scene.mount).unwrap_err();
        assert!(e.to_string().contains("forward"), "{e}");
        let e = input(&statics, FORWARD, mount(128, 64, -5.0)).unwrap_err();
        assert!(e.to_string().contains("64x32"), "{e}");
        let mut raised = statics.clone();
        raised.side_bottom_m[5] = 1.6;
        let e = input(&raised, FORWARD, scene.mount).unwrap_err();
        assert!(e.to_string().contains("pixel 5: side bottom 1.6 m"), "{e}");
        raised.side_bottom_m.pop();
        let e = input(&raised, FORWARD, scene.mount).unwrap_err();
        assert!(e.to_string().contains("side-bottom heights"), "{e}");
        statics.obstacle.pop();
        let e = input(&statics, FORWARD, scene.mount).unwrap_err();
        assert!(e.to_string().contains("static obstacle mask"), "{e}");
    }
}
