//! The cue policy: decisions become few, short, prioritised spoken messages, written for a
//! person, not for a log. Silence means nothing to report, as in the navigation apps blind
//! people use (Microsoft Soundscape, BlindSquare, Lazarillo keep speech for changes and let
//! the user ask for the rest): a person who hears "clear ahead" every second stops listening.
//!
//! Urgency classes ([`Priority`], highest first):
//!
//! 1. fail-safe: "stop, guidance unavailable, too dark", and "guidance restored";
//! 2. imminent vehicle: "car approaching from the right", and the shield's `evade`
//!    ("car from the right, step left"), and a STOP caused by a vehicle ("stop, car ahead");
//! 3. STOP: "stop", "stop, obstacle ahead", "stop, person on the left";
//! 4. turn advice: "step left", "step right";
//! 5. pedestrian signal state: "walk sign on", "signal red, wait", "signal changing, wait",
//!    "signal unknown";
//! 6. "clear ahead", once, when FORWARD returns after STOP or a turn.
//!
//! Rules:
//!
//! - state, not frames: advice, signal and imminent vehicles are spoken when they change,
//!   never because they persist (de-duplication); only "guidance unavailable" repeats, every
//!   `unavailable_repeat_s`, since it must not be missed;
//! - one message at a time: a message is held while a message of at least its priority is
//!   still playing (estimated at `speech_words_per_s`), and spoken when that one ends if its
//!   state still holds, so a superseded advice is never spoken late; a message of a higher
//!   class is spoken at once with `interrupts` set, which tells the speech engine to cut the
//!   one playing and drop anything it queued (pre-emption);
//! - rate limit: the same text is not repeated within `min_repeat_s` (`urgent_repeat_s` for
//!   classes 2 and 3; the fail-safe is never held back); an outage resets the limits;
//! - hysteresis: FORWARD must hold `clear_hold_s` before "clear ahead" is said, and a signal
//!   state must be seen `signal_confirm_frames` frames in a row, so flicker stays quiet;
//! - while guidance is unavailable nothing else is said: hazards and signals read from frames
//!   the watchdog rejected are not to be trusted;
//! - the words "walk" and "cross" are said only for a pedestrian signal classified `Go`; a
//!   signal the classifier is unsure of is "signal unknown", never a guess (OKO's rule: say
//!   nothing rather than guess, and the vision crate's stricter threshold for "go"). "Wait"
//!   replaces "don't walk", which noise can clip to "walk", as accessible pedestrian signals
//!   (MUTCD 4E) also say "wait".

use crate::config::{CueConfig, HazardConfig};
use crate::watchdog::{Fault, Health};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::f64::consts::PI;
use wayguard_core::Action;
use wayguard_shield::{DangerClass, Decision, Stage, StaticKind};
use wayguard_vision::traffic_light::{LightState, TrafficLight};

/// A moving thing near the person, as the pipeline reads it off the danger field.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hazard {
    pub class: DangerClass,
    /// Bearing from straight ahead, radians, positive to the left (counter-clockwise, the
    /// simulator's heading convention).
    pub bearing_rad: f64,
    pub distance_m: f64,
    /// Time to contact, s; `None` when it is not approaching.
    pub ttc_s: Option<f64>,
}

impl Hazard {
    /// 0 (far, or no time to contact within `far_ttc_s`) to 1 (contact now): the larger of
    /// the time and distance ramps. A non-finite value counts for nothing: the watchdog, not
    /// the cue policy, judges broken perception.
    pub fn urgency(&self, c: &HazardConfig) -> f64 {
        let ramp = |v: f64, far: f64| {
            let u = 1.0 - v / far;
            if u.is_finite() {
                u.clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        let by_ttc = self.ttc_s.map_or(0.0, |t| ramp(t, c.far_ttc_s));
        by_ttc.max(ramp(self.distance_m, c.far_distance_m))
    }

    /// A vehicle about to reach the person.
    pub fn imminent(&self, c: &HazardConfig) -> bool {
        self.class == DangerClass::Vehicle
            && (self.ttc_s.is_some_and(|t| t <= c.imminent_ttc_s)
                || self.distance_m <= c.imminent_distance_m)
    }

    pub fn side(&self, ahead_half_angle_deg: f64) -> Side {
        // Wrapped to (-pi, pi] so that a bearing given as 350 degrees is 10 degrees right.
        let b = (self.bearing_rad + PI).rem_euclid(2.0 * PI) - PI;
        // An unknown bearing names no side rather than a wrong one.
        if !b.is_finite() || b.abs() <= ahead_half_angle_deg.to_radians() {
            Side::Ahead
        } else if b > 0.0 {
            Side::Left
        } else {
            Side::Right
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Ahead,
    Right,
}

impl Side {
    /// Where a thing approaches from: "from the left", "ahead".
    fn approach_phrase(self) -> &'static str {
        match self {
            Side::Left => "from the left",
            Side::Ahead => "ahead",
            Side::Right => "from the right",
        }
    }

    /// Where a thing stands: "on the left", "ahead".
    fn place_phrase(self) -> &'static str {
        match self {
            Side::Left => "on the left",
            Side::Ahead => "ahead",
            Side::Right => "on the right",
        }
    }

    fn of_action(a: Action) -> Side {
        match a {
            Action::Left => Side::Left,
            Action::Right => Side::Right,
            Action::Forward | Action::Stop => Side::Ahead,
        }
    }
}

/// The pedestrian state of the largest visible traffic light (the largest is taken for the
/// nearest, the one the person is about to use), or `None` when none is visible.
pub fn pedestrian_signal(lights: &[TrafficLight]) -> Option<LightState> {
    lights
        .iter()
        .reduce(|best, l| if l.pixels > best.pixels { l } else { best })
        .map(|l| l.pedestrian)
}

/// Urgency classes, lowest first (so `Ord` ranks them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Priority {
    Clear,
    Signal,
    Turn,
    Stop,
    Imminent,
    FailSafe,
}

/// Why the person is told to stop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "cause", rename_all = "snake_case")]
pub enum StopCause {
    Vehicle { side: Option<Side> },
    Person { side: Side },
    Obstacle { side: Side },
    Road { side: Side },
}

/// What a message is about, for the haptic and audio renderings and the log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum CueKind {
    Unavailable { fault: Option<Fault> },
    Restored,
    Vehicle { side: Side },
    Evade { to: Action, from: Option<Side> },
    Stop { cause: Option<StopCause> },
    Turn { to: Action },
    Signal { state: LightState },
    Clear,
}

impl CueKind {
    pub fn priority(&self) -> Priority {
        match self {
            CueKind::Unavailable { .. } | CueKind::Restored => Priority::FailSafe,
            CueKind::Vehicle { .. }
            | CueKind::Evade { .. }
            | CueKind::Stop {
                cause: Some(StopCause::Vehicle { .. }),
            } => Priority::Imminent,
            CueKind::Stop { .. } => Priority::Stop,
            CueKind::Turn { .. } => Priority::Turn,
            CueKind::Signal { .. } => Priority::Signal,
            CueKind::Clear => Priority::Clear,
        }
    }

    /// The words, as short and concrete as the situation allows.
    pub fn text(&self) -> String {
        match self {
            CueKind::Unavailable { fault: Some(f) } => {
                format!("stop, guidance unavailable, {}", f.spoken())
            }
            CueKind::Unavailable { fault: None } => "stop, guidance unavailable".into(),
            CueKind::Restored => "guidance restored".into(),
            CueKind::Vehicle { side: Side::Ahead } => "car ahead".into(),
            CueKind::Vehicle { side } => format!("car approaching {}", side.approach_phrase()),
            CueKind::Evade { to, from } => {
                let car = match from {
                    Some(Side::Ahead) => "car ahead".to_owned(),
                    Some(s) => format!("car {}", s.approach_phrase()),
                    None => "car coming".to_owned(),
                };
                format!("{car}, {}", step_phrase(*to))
            }
            CueKind::Stop { cause: None } => "stop".into(),
            CueKind::Stop { cause: Some(c) } => match c {
                StopCause::Vehicle { side: None } => "stop, car coming".into(),
                StopCause::Vehicle { side: Some(s) } => {
                    format!("stop, car {}", s.approach_phrase())
                }
                StopCause::Person { side } => format!("stop, person {}", side.place_phrase()),
                StopCause::Obstacle { side } => format!("stop, obstacle {}", side.place_phrase()),
                StopCause::Road { side } => format!("stop, road {}", side.place_phrase()),
            },
            CueKind::Turn { to } => step_phrase(*to).into(),
            CueKind::Signal { state } => match state {
                LightState::Go => "walk sign on",
                LightState::Stop => "signal red, wait",
                LightState::Wait => "signal changing, wait",
                LightState::Unknown => "signal unknown",
            }
            .into(),
            CueKind::Clear => "clear ahead".into(),
        }
    }
}

fn step_phrase(a: Action) -> &'static str {
    match a {
        Action::Forward => "step forward",
        Action::Left => "step left",
        Action::Right => "step right",
        Action::Stop => "stop",
    }
}

/// One spoken message, also written as a JSON line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Message {
    pub t_s: f64,
    pub priority: Priority,
    /// Cut the message playing and drop queued ones (a more urgent class pre-empts).
    pub interrupts: bool,
    pub text: String,
    pub kind: CueKind,
}

/// Everything the policy reads for one frame.
#[derive(Clone, Copy, Debug)]
pub struct CueInput<'a> {
    pub t_s: f64,
    pub health: &'a Health,
    /// The shield's decision; `None` where no decision was made (the watchdog then reports
    /// the stage error).
    pub decision: Option<&'a Decision>,
    /// The pedestrian signal ([`pedestrian_signal`]), `None` when no light is visible.
    pub signal: Option<LightState>,
    pub hazards: &'a [Hazard],
}

/// The advice last told to the person.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Advice {
    Forward,
    Turn(Action),
    Stop,
    Evade(Action),
}

/// What emitting a candidate settles, so that it is not said again.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Settles {
    Unavailable,
    Restored,
    Advice(Advice, Option<Side>),
    Vehicle(Side),
    Signal(LightState),
}

struct Candidate {
    kind: CueKind,
    settles: Settles,
}

/// The cue policy with what it has said.
#[derive(Clone, Debug)]
pub struct CuePolicy {
    cues: CueConfig,
    hazards: HazardConfig,
    /// Whether the person was last told guidance is available.
    available: bool,
    unavailable_said_s: f64,
    advice: Advice,
    forward_since_s: Option<f64>,
    /// Sides with an imminent vehicle already announced (cleared when it is no longer so).
    vehicles: Vec<Side>,
    /// The signal as last announced, and the run of identical observations behind it.
    signal: Option<LightState>,
    seen: (Option<LightState>, u32),
    said: HashMap<String, f64>,
    /// The priority of the message playing and when it ends.
    speaking: Option<(Priority, f64)>,
}

impl CuePolicy {
    /// A policy that assumes the person is walking on with nothing announced.
    pub fn new(cues: CueConfig, hazards: HazardConfig) -> Self {
        Self {
            cues,
            hazards,
            available: true,
            unavailable_said_s: f64::NEG_INFINITY,
            advice: Advice::Forward,
            forward_since_s: None,
            vehicles: Vec::new(),
            signal: None,
            seen: (None, 0),
            said: HashMap::new(),
            speaking: None,
        }
    }

    /// The pedestrian signal state last announced (`None` when none is, or after an outage
    /// until it is announced again), for the haptic rhythm.
    pub fn announced_signal(&self) -> Option<LightState> {
        self.signal
    }

    /// The messages for one frame: at most one, often none.
    pub fn update(&mut self, input: &CueInput) -> Vec<Message> {
        let t = input.t_s;
        let mut candidates = Vec::new();
        if !input.health.available {
            if self.available || t - self.unavailable_said_s >= self.cues.unavailable_repeat_s {
                candidates.push(Candidate {
                    kind: CueKind::Unavailable {
                        fault: input.health.fault.clone(),
                    },
                    settles: Settles::Unavailable,
                });
            }
        } else {
            if !self.available {
                candidates.push(Candidate {
                    kind: CueKind::Restored,
                    settles: Settles::Restored,
                });
            }
            self.guidance(input, &mut candidates);
        }
        self.arbitrate(t, candidates).into_iter().collect()
    }

    fn guidance(&mut self, input: &CueInput, out: &mut Vec<Candidate>) {
        let t = input.t_s;
        let half = self.cues.ahead_half_angle_deg;
        let by_urgency = |a: &&Hazard, b: &&Hazard| {
            a.urgency(&self.hazards)
                .total_cmp(&b.urgency(&self.hazards))
        };
        let worst_vehicle = input
            .hazards
            .iter()
            .filter(|h| h.class == DangerClass::Vehicle)
            .max_by(by_urgency)
            .map(|h| h.side(half));
        let mut imminent: Vec<(f64, Side)> = input
            .hazards
            .iter()
            .filter(|h| h.imminent(&self.hazards))
            .map(|h| (h.urgency(&self.hazards), h.side(half)))
            .collect();
        imminent.sort_by(|a, b| b.0.total_cmp(&a.0));
        self.vehicles
            .retain(|s| imminent.iter().any(|(_, i)| i == s));

        let mut advice_side = None;
        if let Some(d) = input.decision {
            let (desired, kind) = match (d.executed, d.evade) {
                (Action::Stop, Some(to)) => (
                    Advice::Evade(to),
                    Some(CueKind::Evade {
                        to,
                        from: worst_vehicle,
                    }),
                ),
                (Action::Stop, None) => (
                    Advice::Stop,
                    Some(CueKind::Stop {
                        cause: stop_cause(d, worst_vehicle),
                    }),
                ),
                (Action::Forward, _) => {
                    let since = *self.forward_since_s.get_or_insert(t);
                    let held = t - since >= self.cues.clear_hold_s;
                    (Advice::Forward, held.then_some(CueKind::Clear))
                }
                (a, _) => (Advice::Turn(a), Some(CueKind::Turn { to: a })),
            };
            if d.executed != Action::Forward {
                self.forward_since_s = None;
            }
            if desired != self.advice
                && let Some(kind) = kind
            {
                advice_side = match &kind {
                    CueKind::Evade { from, .. }
                    | CueKind::Stop {
                        cause: Some(StopCause::Vehicle { side: from }),
                    } => *from,
                    _ => None,
                };
                out.push(Candidate {
                    kind,
                    settles: Settles::Advice(desired, advice_side),
                });
            }
        }
        for (_, side) in imminent {
            if !self.vehicles.contains(&side) && advice_side != Some(side) {
                out.push(Candidate {
                    kind: CueKind::Vehicle { side },
                    settles: Settles::Vehicle(side),
                });
            }
        }

        let run = if self.seen.0 == input.signal {
            self.seen.1.saturating_add(1)
        } else {
            1
        };
        self.seen = (input.signal, run);
        if run >= self.cues.signal_confirm_frames && input.signal != self.signal {
            match input.signal {
                Some(state) => out.push(Candidate {
                    kind: CueKind::Signal { state },
                    settles: Settles::Signal(state),
                }),
                // A light gone from view needs no words; its next sighting is news again.
                None => self.signal = None,
            }
        }
    }

    /// Picks the one candidate to speak now, if any, and settles what it says.
    fn arbitrate(&mut self, t: f64, mut candidates: Vec<Candidate>) -> Option<Message> {
        candidates.sort_by_key(|c| std::cmp::Reverse(c.kind.priority()));
        let (candidate, text) = candidates.into_iter().find_map(|c| {
            let text = c.kind.text();
            let gap = match c.kind.priority() {
                Priority::FailSafe => 0.0,
                Priority::Imminent | Priority::Stop => self.cues.urgent_repeat_s,
                _ => self.cues.min_repeat_s,
            };
            let due = self.said.get(&text).is_none_or(|s| t - s >= gap);
            due.then_some((c, text))
        })?;
        let priority = candidate.kind.priority();
        let busy = self.speaking.filter(|(_, end)| t < *end);
        let interrupts = match busy {
            Some((playing, _)) if priority > playing => true,
            Some(_) => return None,
            None => false,
        };
        match candidate.settles {
            Settles::Unavailable => {
                self.available = false;
                self.unavailable_said_s = t;
                // The person was told to stop and may have missed changes: after recovery
                // the advice and the signal are told afresh.
                self.advice = Advice::Stop;
                self.forward_since_s = None;
                self.signal = None;
                self.vehicles.clear();
                // Rate limits start again too: whatever follows an outage is news.
                self.said.clear();
            }
            Settles::Restored => self.available = true,
            Settles::Advice(a, side) => {
                self.advice = a;
                if let Some(s) = side {
                    self.vehicles.push(s);
                }
            }
            Settles::Vehicle(s) => self.vehicles.push(s),
            Settles::Signal(s) => self.signal = Some(s),
        }
        let words = text.split_whitespace().count() as f64;
        self.speaking = Some((priority, t + words / self.cues.speech_words_per_s));
        self.said.insert(text.clone(), t);
        Some(Message {
            t_s: t,
            priority,
            interrupts,
            text,
            kind: candidate.kind,
        })
    }
}

/// Why the shield stopped the person, from the risks of the move it stopped.
fn stop_cause(d: &Decision, worst_vehicle: Option<Side>) -> Option<StopCause> {
    if !d.overridden || d.stage != Some(Stage::Collision) {
        return None;
    }
    let r = &d.risks_per_action[d.proposed.index()];
    let t = &d.thresholds;
    let side = Side::of_action(d.proposed);
    // Release thresholds: a move still held by hysteresis is blocked by the same thing.
    if r.dynamic > t.dynamic_release {
        match r.dynamic_class {
            Some(DangerClass::Vehicle) => {
                return Some(StopCause::Vehicle {
                    side: worst_vehicle,
                });
            }
            Some(DangerClass::Person) => return Some(StopCause::Person { side }),
            None => {}
        }
    }
    match r.static_kind.filter(|_| r.static_risk > t.static_release) {
        Some(StaticKind::Obstacle) => Some(StopCause::Obstacle { side }),
        Some(StaticKind::NonWalkable) => Some(StopCause::Road { side }),
        None => None,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::GuideConfig;
    use wayguard_shield::{ActionRisk, ShieldConfig};

    pub(crate) fn risk(action: Action) -> ActionRisk {
        ActionRisk::clear(action)
    }

    /// A decision that executes `executed` (overriding `proposed` by the collision stage
    /// when they differ).
    pub(crate) fn decision(proposed: Action, executed: Action) -> Decision {
        let overridden = proposed != executed;
        Decision {
            proposed,
            executed,
            overridden,
            stage: overridden.then_some(Stage::Collision),
            masked_by: [None; 4],
            held: [false; 4],
            risks_per_action: Action::ALL.map(risk),
            thresholds: ShieldConfig::preset("tuned").unwrap().thresholds,
            logits: [0.0; 4],
            shielded_logits: [Some(0.0); 4],
            mean_confidence: 0.9,
            mean_uncertainty: 0.1,
            aggregate_risk_m2: 0.0,
            stranded: false,
            evade: None,
            pedestrian_signal: None,
            reason: String::new(),
        }
    }

    pub(crate) fn ok(t_s: f64) -> Health {
        Health {
            t_s,
            available: true,
            fault: None,
            good_frames: 10,
            reason: "ok".into(),
        }
    }

    fn policy() -> CuePolicy {
        let c = GuideConfig::default();
        CuePolicy::new(c.cues, c.hazards)
    }

    fn car(bearing_deg: f64, ttc_s: f64) -> Hazard {
        Hazard {
            class: DangerClass::Vehicle,
            bearing_rad: bearing_deg.to_radians(),
            distance_m: 8.0,
            ttc_s: Some(ttc_s),
        }
    }

    /// Runs frames 0.1 s apart from `t0`; returns the messages with their times.
    fn run(
        p: &mut CuePolicy,
        t0: f64,
        frames: usize,
        d: &Decision,
        signal: Option<LightState>,
        hazards: &[Hazard],
    ) -> Vec<Message> {
        let mut out = Vec::new();
        for i in 0..frames {
            // Whole tenths, each the nearest double: times compare exactly with the limits.
            let t = ((t0 * 10.0).round() + i as f64) / 10.0;
            let h = ok(t);
            out.extend(p.update(&CueInput {
                t_s: t,
                health: &h,
                decision: Some(d),
                signal,
                hazards,
            }));
        }
        out
    }

    fn texts(m: &[Message]) -> Vec<&str> {
        m.iter().map(|m| m.text.as_str()).collect()
    }

    #[test]
    fn silence_while_forward_and_clear() {
        let mut p = policy();
        let fwd = decision(Action::Forward, Action::Forward);
        let far = Hazard {
            class: DangerClass::Person,
            bearing_rad: 0.3,
            distance_m: 30.0,
            ttc_s: None,
        };
        assert!(run(&mut p, 0.0, 300, &fwd, None, &[far]).is_empty());
    }

    #[test]
    fn a_stop_is_said_once_and_clear_ahead_after_the_hold() {
        let mut p = policy();
        let mut stop = decision(Action::Forward, Action::Stop);
        stop.risks_per_action[0].static_risk = 0.9;
        stop.risks_per_action[0].static_kind = Some(StaticKind::Obstacle);
        let m = run(&mut p, 0.0, 50, &stop, None, &[]);
        assert_eq!(texts(&m), ["stop, obstacle ahead"]);
        assert_eq!(m[0].priority, Priority::Stop);
        let fwd = decision(Action::Forward, Action::Forward);
        // A single FORWARD frame between stops is flicker: nothing is said.
        assert!(run(&mut p, 5.0, 1, &fwd, None, &[]).is_empty());
        assert!(run(&mut p, 5.1, 5, &stop, None, &[]).is_empty());
        let m = run(&mut p, 6.0, 30, &fwd, None, &[]);
        assert_eq!(texts(&m), ["clear ahead"]);
        assert!(
            (m[0].t_s - 7.0).abs() < 1e-9,
            "after clear_hold_s: {}",
            m[0].t_s
        );
    }

    #[test]
    fn the_same_text_is_rate_limited() {
        let mut p = policy();
        let (left, fwd) = (
            decision(Action::Left, Action::Left),
            decision(Action::Forward, Action::Forward),
        );
        let mut all = run(&mut p, 0.0, 1, &left, None, &[]);
        all.extend(run(&mut p, 0.1, 12, &fwd, None, &[]));
        // "step left" again at 1.3 s is held until min_repeat_s (4 s) has passed.
        all.extend(run(&mut p, 1.3, 40, &left, None, &[]));
        assert_eq!(texts(&all), ["step left", "clear ahead", "step left"]);
        assert!((all[2].t_s - 4.0).abs() < 1e-9, "{}", all[2].t_s);
    }

    #[test]
    fn urgent_messages_pre_empt_and_lower_ones_wait() {
        let mut p = policy();
        let right = decision(Action::Right, Action::Right);
        let m = run(&mut p, 0.0, 1, &right, None, &[]);
        assert_eq!((m[0].text.as_str(), m[0].interrupts), ("step right", false));
        // 0.1 s later, while "step right" plays, a car comes from the right.
        let mut evade = decision(Action::Right, Action::Stop);
        evade.evade = Some(Action::Left);
        evade.risks_per_action[2].dynamic = 0.9;
        evade.risks_per_action[2].dynamic_class = Some(DangerClass::Vehicle);
        let m = run(&mut p, 0.1, 1, &evade, None, &[car(-70.0, 1.5)]);
        assert_eq!(m[0].text, "car from the right, step left");
        assert!(m[0].interrupts && m[0].priority == Priority::Imminent);
        // The evade message already named the car: no separate warning follows; a signal
        // turning red waits until the warning has been spoken.
        let m = run(
            &mut p,
            0.2,
            30,
            &evade,
            Some(LightState::Stop),
            &[car(-70.0, 1.2)],
        );
        assert_eq!(texts(&m), ["signal red, wait"]);
        // Six words at 3 words/s from 0.1 s.
        assert!(m[0].t_s >= 2.1 - 1e-9 && !m[0].interrupts, "{:?}", m[0]);
    }

    #[test]
    fn an_imminent_car_is_announced_by_side_once() {
        let mut p = policy();
        let fwd = decision(Action::Forward, Action::Forward);
        let m = run(&mut p, 0.0, 20, &fwd, None, &[car(60.0, 2.0)]);
        assert_eq!(texts(&m), ["car approaching from the left"]);
        let m = run(&mut p, 2.0, 20, &fwd, None, &[car(5.0, 2.5)]);
        assert_eq!(texts(&m), ["car ahead"]);
        // A far car is not imminent; it only sounds in the audio track.
        assert!(run(&mut p, 4.0, 20, &fwd, None, &[car(-60.0, 6.0)]).is_empty());
    }

    #[test]
    fn signals_are_confirmed_and_never_walk_unless_go() {
        let mut p = policy();
        let fwd = decision(Action::Forward, Action::Forward);
        // Two frames are not enough to confirm.
        assert!(run(&mut p, 0.0, 2, &fwd, Some(LightState::Go), &[]).is_empty());
        let mut all = Vec::new();
        for (i, s) in [
            LightState::Unknown,
            LightState::Stop,
            LightState::Wait,
            LightState::Unknown,
            LightState::Go,
        ]
        .into_iter()
        .enumerate()
        {
            let m = run(&mut p, 1.0 + 5.0 * i as f64, 40, &fwd, Some(s), &[]);
            for msg in &m {
                let says_go = msg.text.contains("walk") || msg.text.contains("cross");
                assert_eq!(says_go, s == LightState::Go, "{s:?}: {}", msg.text);
            }
            all.extend(m);
        }
        assert_eq!(
            texts(&all),
            [
                "signal unknown",
                "signal red, wait",
                "signal changing, wait",
                "signal unknown",
                "walk sign on"
            ]
        );
        // Out of view and back: announced again, as news.
        assert!(run(&mut p, 30.0, 5, &fwd, None, &[]).is_empty());
        assert_eq!(
            texts(&run(&mut p, 31.0, 5, &fwd, Some(LightState::Go), &[])),
            ["walk sign on"]
        );
    }

    #[test]
    fn no_text_says_walk_or_cross_without_go() {
        let sides = [Side::Left, Side::Ahead, Side::Right];
        let mut kinds = vec![
            CueKind::Unavailable { fault: None },
            CueKind::Restored,
            CueKind::Clear,
            CueKind::Stop { cause: None },
        ];
        for s in sides {
            kinds.push(CueKind::Vehicle { side: s });
            kinds.push(CueKind::Stop {
                cause: Some(StopCause::Person { side: s }),
            });
            kinds.push(CueKind::Stop {
                cause: Some(StopCause::Road { side: s }),
            });
        }
        for a in Action::ALL {
            kinds.push(CueKind::Turn { to: a });
            kinds.push(CueKind::Evade { to: a, from: None });
        }
        for s in [LightState::Stop, LightState::Wait, LightState::Unknown] {
            kinds.push(CueKind::Signal { state: s });
        }
        for k in kinds {
            let t = k.text();
            assert!(!t.contains("walk") && !t.contains("cross"), "{t}");
            assert!(t.split_whitespace().count() <= 6, "too long: {t}");
        }
    }

    #[test]
    fn the_largest_light_gives_the_signal() {
        let light = |pixels, pedestrian| TrafficLight {
            bbox: [0, 0, 1, 1],
            pixels,
            pedestrian,
            vehicle: LightState::Unknown,
            pedestrian_probs: [0.0; 3],
            vehicle_probs: [0.0; 3],
        };
        assert_eq!(pedestrian_signal(&[]), None);
        let lights = [
            light(10, LightState::Go),
            light(40, LightState::Unknown),
            light(20, LightState::Stop),
        ];
        assert_eq!(pedestrian_signal(&lights), Some(LightState::Unknown));
    }

    #[test]
    fn hazard_geometry_and_urgency() {
        let c = GuideConfig::default();
        let h = car(350.0, 4.0);
        assert_eq!(h.side(20.0), Side::Ahead);
        assert_eq!(car(-90.0, 1.0).side(20.0), Side::Right);
        assert_eq!(car(f64::NAN, 1.0).side(20.0), Side::Ahead);
        assert!((h.urgency(&c.hazards) - 0.5).abs() < 1e-9);
        let nan = Hazard {
            distance_m: f64::NAN,
            ttc_s: Some(f64::NAN),
            ..h
        };
        assert_eq!(nan.urgency(&c.hazards), 0.0);
        assert!(!nan.imminent(&c.hazards));
    }

    #[test]
    fn each_watchdog_trigger_stops_with_the_unavailable_cue_and_recovers() {
        use crate::watchdog::{FrameStats, Watchdog};
        let c = GuideConfig::default();
        let street = crate::testkit::street_like(128, 64, 0);
        let good = FrameStats::of_rgb(128, 64, &street).unwrap();
        let dark: Vec<u8> = street.iter().map(|v| v / 12).collect();
        let dark = FrameStats::of_rgb(128, 64, &dark).unwrap();
        // One grey with a level of noise: no edges at all.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let flat: Vec<u8> = (0..128 * 64)
            .flat_map(|_| [120 + rng.random_range(0..2u8); 3])
            .collect();
        let flat = FrameStats::of_rgb(128, 64, &flat).unwrap();
        // (spoken cause, the bad frame or `None` for a gap, confidence)
        type Case<'a> = (&'a str, Option<Result<&'a FrameStats, &'a str>>, f32);
        let cases: [Case; 5] = [
            ("camera stopped", None, 0.9),
            ("too dark", Some(Ok(&dark)), 0.9),
            ("picture blurred", Some(Ok(&flat)), 0.9),
            ("scene unclear", Some(Ok(&good)), 0.1),
            ("system error", Some(Err("forecast failed")), 0.9),
        ];
        let right = decision(Action::Right, Action::Right);
        for (spoken, bad, conf) in cases {
            let mut dog = Watchdog::new(c.watchdog);
            let mut p = policy();
            let mut step = |t: f64, h: &Health, d: Option<&Decision>| {
                p.update(&CueInput {
                    t_s: t,
                    health: h,
                    decision: d,
                    signal: None,
                    hazards: &[],
                })
            };
            let h = dog.check(0.0, Ok(&good), 0.9);
            assert_eq!(texts(&step(0.0, &h, Some(&right))), ["step right"]);
            // 0.2 s later, while "step right" plays, the trigger.
            let h = match bad {
                None => dog.poll(0.4),
                Some(frame) => dog.check(0.2, frame, conf),
            };
            assert_eq!(h.advice(), Some(Action::Stop), "{spoken}");
            let d = bad.and_then(|f| f.ok()).map(|_| &right);
            let m = step(h.t_s, &h, d);
            assert_eq!(m.len(), 1, "{spoken}");
            assert_eq!(m[0].text, format!("stop, guidance unavailable, {spoken}"));
            assert!(m[0].interrupts && m[0].priority == Priority::FailSafe);
            let haptic = crate::haptics::for_message(&m[0]);
            assert_eq!(haptic[0].pattern, crate::haptics::UNAVAILABLE);
            // Recovery: silent until recovery_frames good frames, then "guidance restored"
            // and the advice told afresh. The frame that ends a gap still reports the gap.
            let first_good = if bad.is_none() { 2 } else { 1 };
            let mut said = Vec::new();
            for i in 1..=c.watchdog.recovery_frames + 30 {
                let t = h.t_s + i as f64 * 0.1;
                let h = dog.check(t, Ok(&good), 0.9);
                let m = step(t, &h, Some(&right));
                let n = c.watchdog.recovery_frames + first_good - 1;
                assert_eq!(h.available, i >= n, "{spoken} {i}");
                if !h.available {
                    assert!(m.is_empty(), "{m:?}");
                }
                said.extend(m);
            }
            assert_eq!(
                texts(&said),
                ["guidance restored", "step right"],
                "{spoken}"
            );
        }
    }

    #[test]
    fn guidance_unavailable_repeats_but_nothing_else_is_said() {
        let mut p = policy();
        let down = Health {
            available: false,
            fault: Some(Fault::Dark { mean_luma: 0.01 }),
            ..ok(0.0)
        };
        let stop = decision(Action::Forward, Action::Stop);
        let mut said = Vec::new();
        for i in 0..200 {
            let t = i as f64 / 10.0;
            said.extend(p.update(&CueInput {
                t_s: t,
                health: &down,
                decision: Some(&stop),
                signal: Some(LightState::Go),
                hazards: &[car(-60.0, 1.0)],
            }));
        }
        let times: Vec<f64> = said.iter().map(|m| m.t_s).collect();
        assert_eq!(times, [0.0, 8.0, 16.0]);
        assert!(
            said.iter()
                .all(|m| m.text == "stop, guidance unavailable, too dark")
        );
    }

    #[test]
    fn messages_are_json_lines() {
        let mut p = policy();
        let m = run(
            &mut p,
            0.0,
            1,
            &decision(Action::Left, Action::Left),
            None,
            &[],
        );
        let line = serde_json::to_string(&m[0]).unwrap();
        assert!(!line.contains('\n'));
        let back: Message = serde_json::from_str(&line).unwrap();
        assert_eq!(back, m[0]);
        assert!(line.contains("\"type\":\"turn\""), "{line}");
    }
}
