//! Haptics: a small vocabulary of vibration patterns a wearable with a left and a right motor
//! (a belt, two wristbands, a cane handle) can play, for deafblind users and for streets too
//! loud to hear speech. Side patterns play on the motor of that side, the tactile convention
//! of vibrotactile belts and of WeWALK's and Sunu's cues; everything about the person as a
//! whole plays on both.
//!
//! | pattern | motor | pulses (on ms, off ms) | meaning |
//! | --- | --- | --- | --- |
//! | `stop` | both | (500, 0) | stop now: one long buzz, the strongest pattern |
//! | `left` | left | (120, 80) x 2 | step left |
//! | `right` | right | (120, 80) x 2 | step right |
//! | `forward` | both | (120, 0) | clear ahead |
//! | `hazard_left` | left | (60, 40) x 5 | vehicle approaching from the left: a fast flutter |
//! | `hazard_right` | right | (60, 40) x 5 | vehicle approaching from the right |
//! | `hazard_ahead` | both | (60, 40) x 5 | vehicle ahead |
//! | `unavailable` | both | (300, 150) x 3 | guidance unavailable: stop |
//! | `restored` | both | (80, 80), (80, 80), (250, 0) | guidance restored |
//! | `walk` | both | (50, 75) x 8 | walk signal: a rapid tick, 8 a second, repeated |
//! | `wait` | both | (50, 950) | red or changing signal: a slow tick once a second, repeated |
//! | `signal_unknown` | both | (250, 250), (250, 0) | signal state unknown, once |
//!
//! The signal rhythms follow OKO's crossing feedback and the accessible pedestrian signals of
//! MUTCD 4E it imitates (a slow locator tick while one must wait, a rapid tick while one may
//! walk): [`SignalRhythm`] repeats them while the announced state holds. An unknown state has
//! no rhythm, so that nothing can be felt as "walk" by mistake.
//!
//! Spoken messages map to patterns through [`for_message`], so haptics inherit the cue
//! policy's priorities, rate limits and silence.

use crate::cues::{CueKind, Message, Side, StopCause};
use serde::Serialize;
use wayguard_core::Action;
use wayguard_vision::traffic_light::LightState;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Motor {
    Left,
    Right,
    Both,
}

/// A vibration pattern: pulses played in order on one motor or both.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Pattern {
    pub name: &'static str,
    pub motor: Motor,
    /// (on ms, off ms) pairs.
    pub pulses: &'static [(u16, u16)],
}

impl Pattern {
    pub fn duration_ms(&self) -> u32 {
        self.pulses.iter().map(|(a, b)| *a as u32 + *b as u32).sum()
    }
}

const fn pattern(name: &'static str, motor: Motor, pulses: &'static [(u16, u16)]) -> Pattern {
    Pattern {
        name,
        motor,
        pulses,
    }
}

pub const STOP: Pattern = pattern("stop", Motor::Both, &[(500, 0)]);
pub const LEFT: Pattern = pattern("left", Motor::Left, &[(120, 80), (120, 80)]);
pub const RIGHT: Pattern = pattern("right", Motor::Right, &[(120, 80), (120, 80)]);
pub const FORWARD: Pattern = pattern("forward", Motor::Both, &[(120, 0)]);
const FLUTTER: &[(u16, u16)] = &[(60, 40); 5];
pub const HAZARD_LEFT: Pattern = pattern("hazard_left", Motor::Left, FLUTTER);
pub const HAZARD_RIGHT: Pattern = pattern("hazard_right", Motor::Right, FLUTTER);
pub const HAZARD_AHEAD: Pattern = pattern("hazard_ahead", Motor::Both, FLUTTER);
pub const UNAVAILABLE: Pattern = pattern("unavailable", Motor::Both, &[(300, 150); 3]);
pub const RESTORED: Pattern = pattern("restored", Motor::Both, &[(80, 80), (80, 80), (250, 0)]);
pub const WALK: Pattern = pattern("walk", Motor::Both, &[(50, 75); 8]);
pub const WAIT: Pattern = pattern("wait", Motor::Both, &[(50, 950)]);
pub const SIGNAL_UNKNOWN: Pattern = pattern("signal_unknown", Motor::Both, &[(250, 250), (250, 0)]);

/// Every pattern, in the order of the table above.
pub const VOCABULARY: [Pattern; 12] = [
    STOP,
    LEFT,
    RIGHT,
    FORWARD,
    HAZARD_LEFT,
    HAZARD_RIGHT,
    HAZARD_AHEAD,
    UNAVAILABLE,
    RESTORED,
    WALK,
    WAIT,
    SIGNAL_UNKNOWN,
];

/// A pattern to play, written as a JSON line with the messages.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HapticEvent {
    pub t_s: f64,
    /// Cut the pattern playing (a message that interrupts speech interrupts touch too).
    pub interrupts: bool,
    pub pattern: Pattern,
}

/// The pattern for an advised move.
pub fn for_action(a: Action) -> Pattern {
    match a {
        Action::Forward => FORWARD,
        Action::Left => LEFT,
        Action::Right => RIGHT,
        Action::Stop => STOP,
    }
}

/// The pattern for a vehicle approaching from `side`.
pub fn for_hazard(side: Side) -> Pattern {
    match side {
        Side::Left => HAZARD_LEFT,
        Side::Ahead => HAZARD_AHEAD,
        Side::Right => HAZARD_RIGHT,
    }
}

/// The patterns of a message, played in order: what to do first, then why. Known signal
/// states map to nothing here: their rhythm ([`SignalRhythm`]) carries them.
pub fn for_message(m: &Message) -> Vec<HapticEvent> {
    let patterns = match &m.kind {
        CueKind::Unavailable { .. } => vec![UNAVAILABLE],
        CueKind::Restored => vec![RESTORED],
        CueKind::Vehicle { side } => vec![for_hazard(*side)],
        // The car first here: the move only makes sense once the person knows why.
        CueKind::Evade { to, from } => {
            vec![for_hazard(from.unwrap_or(Side::Ahead)), for_action(*to)]
        }
        CueKind::Stop {
            cause: Some(StopCause::Vehicle { side }),
        } => vec![STOP, for_hazard(side.unwrap_or(Side::Ahead))],
        CueKind::Stop { .. } => vec![STOP],
        CueKind::Turn { to } => vec![for_action(*to)],
        CueKind::Signal {
            state: LightState::Unknown,
        } => vec![SIGNAL_UNKNOWN],
        CueKind::Signal { .. } => Vec::new(),
        CueKind::Clear => vec![FORWARD],
    };
    patterns
        .into_iter()
        .enumerate()
        .map(|(i, pattern)| HapticEvent {
            t_s: m.t_s,
            interrupts: m.interrupts && i == 0,
            pattern,
        })
        .collect()
}

/// Repeats the crossing rhythm of the announced pedestrian signal: `walk` for go, `wait` for
/// stop and changing, nothing for unknown or no signal.
#[derive(Clone, Debug, Default)]
pub struct SignalRhythm {
    playing: Option<(LightState, f64)>,
}

impl SignalRhythm {
    /// The rhythm's next beat at `t_s`, if one is due; `signal` is
    /// [`crate::CuePolicy::announced_signal`].
    pub fn update(&mut self, t_s: f64, signal: Option<LightState>) -> Option<HapticEvent> {
        let (state, pattern) = match signal {
            Some(s @ LightState::Go) => (s, WALK),
            Some(s @ (LightState::Stop | LightState::Wait)) => (s, WAIT),
            Some(LightState::Unknown) | None => {
                self.playing = None;
                return None;
            }
        };
        let period_s = pattern.duration_ms() as f64 * 1e-3;
        let due = match self.playing {
            Some((s, started)) if s == state => t_s - started >= period_s,
            _ => true,
        };
        if !due {
            return None;
        }
        self.playing = Some((state, t_s));
        Some(HapticEvent {
            t_s,
            interrupts: false,
            pattern,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cues::Priority;

    #[test]
    fn the_vocabulary_is_distinct_and_sided() {
        for (i, a) in VOCABULARY.iter().enumerate() {
            for b in &VOCABULARY[i + 1..] {
                assert_ne!(a.name, b.name);
                assert!(
                    a.motor != b.motor || a.pulses != b.pulses,
                    "{} {}",
                    a.name,
                    b.name
                );
            }
            assert!(a.duration_ms() > 0 && a.duration_ms() <= 1500, "{}", a.name);
        }
        assert_eq!(for_action(Action::Left).motor, Motor::Left);
        assert_eq!(for_hazard(Side::Right).motor, Motor::Right);
    }

    #[test]
    fn messages_map_to_patterns() {
        let m = |kind: CueKind, interrupts| Message {
            t_s: 1.0,
            priority: kind.priority(),
            interrupts,
            text: kind.text(),
            kind,
        };
        let names =
            |m: &Message| -> Vec<&str> { for_message(m).iter().map(|e| e.pattern.name).collect() };
        let evade = m(
            CueKind::Evade {
                to: Action::Left,
                from: Some(Side::Right),
            },
            true,
        );
        assert_eq!(evade.priority, Priority::Imminent);
        assert_eq!(names(&evade), ["hazard_right", "left"]);
        let e = for_message(&evade);
        assert!(e[0].interrupts && !e[1].interrupts);
        assert_eq!(
            names(&m(CueKind::Unavailable { fault: None }, true)),
            ["unavailable"]
        );
        assert_eq!(names(&m(CueKind::Clear, false)), ["forward"]);
        let unknown = m(
            CueKind::Signal {
                state: LightState::Unknown,
            },
            false,
        );
        assert_eq!(names(&unknown), ["signal_unknown"]);
        let go = m(
            CueKind::Signal {
                state: LightState::Go,
            },
            false,
        );
        assert!(names(&go).is_empty());
        let line = serde_json::to_string(&e[0]).unwrap();
        assert!(line.contains("\"name\":\"hazard_right\""), "{line}");
    }

    #[test]
    fn the_signal_rhythm_repeats_and_never_walks_on_unknown() {
        let mut r = SignalRhythm::default();
        let beats = |r: &mut SignalRhythm, t0: f64, s: Option<LightState>| {
            (0..30)
                .filter_map(|i| r.update(t0 + i as f64 * 0.1, s))
                .map(|e| e.pattern.name)
                .collect::<Vec<_>>()
        };
        assert_eq!(beats(&mut r, 0.0, Some(LightState::Stop)), ["wait"; 3]);
        assert_eq!(beats(&mut r, 3.0, Some(LightState::Go)), ["walk"; 3]);
        assert!(beats(&mut r, 6.0, Some(LightState::Unknown)).is_empty());
        assert!(beats(&mut r, 9.0, None).is_empty());
    }
}
