//! The ego walker (the person being guided), its four actions and their exact kinematics.
//!
//! Each decision lasts `decision_s` seconds. FORWARD walks straight at `walk_speed`. LEFT and
//! RIGHT turn by `turn` radians over the decision at a constant yaw rate while walking at
//! `turn_speed_fraction * walk_speed`, which traces a circular arc. STOP stands still. These
//! are unicycle motions with piecewise-constant speed and yaw rate, integrated in closed
//! form, so [`motion_primitive`] is exact and the shield can predict the ego with it.

use crate::math::{Vec2, cos, sin, wrap_angle};
use serde::{Deserialize, Serialize};

/// The ego's `[ego]` table of the simulator config (configs/sim.toml documents each field).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoConfig {
    pub radius_m: f64,
    pub walk_speed_mps: f64,
    pub turn_deg: f64,
    pub turn_speed_fraction: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    Forward = 0,
    Left = 1,
    Right = 2,
    Stop = 3,
}

impl Action {
    pub const ALL: [Action; 4] = [Action::Forward, Action::Left, Action::Right, Action::Stop];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            Action::Forward => "forward",
            Action::Left => "left",
            Action::Right => "right",
            Action::Stop => "stop",
        }
    }
}

/// Position and heading in the world frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub pos: Vec2,
    pub heading: f64,
}

impl Pose {
    /// The motion from `earlier` to this pose in `earlier`'s frame (x forward, y left), the
    /// heading change wrapped to (-pi, pi]: what odometry reports between two decisions.
    pub fn since(self, earlier: Pose) -> Pose {
        Pose {
            pos: (self.pos - earlier.pos).in_frame(earlier.heading),
            heading: wrap_angle(self.heading - earlier.heading),
        }
    }
}

/// The kinematic parameters of the ego's motion primitives.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EgoParams {
    pub radius: f64,
    pub walk_speed: f64,
    /// Heading change of LEFT / RIGHT over one decision, radians.
    pub turn: f64,
    pub turn_speed_fraction: f64,
    pub decision_s: f64,
}

impl EgoParams {
    pub fn new(c: &EgoConfig, decision_s: f64) -> Self {
        Self {
            radius: c.radius_m,
            walk_speed: c.walk_speed_mps,
            turn: c.turn_deg.to_radians(),
            turn_speed_fraction: c.turn_speed_fraction,
            decision_s,
        }
    }

    /// Speed (m/s) and yaw rate (rad/s) of an action.
    pub fn twist(&self, action: Action) -> (f64, f64) {
        let turn_speed = self.walk_speed * self.turn_speed_fraction;
        let yaw_rate = self.turn / self.decision_s;
        match action {
            Action::Forward => (self.walk_speed, 0.0),
            Action::Left => (turn_speed, yaw_rate),
            Action::Right => (turn_speed, -yaw_rate),
            Action::Stop => (0.0, 0.0),
        }
    }
}

/// The pose `t` seconds after starting `action` from `start` (0 <= t; the motion is defined
/// for any t, so a caller may extend a primitive past one decision).
pub fn motion_primitive(start: Pose, action: Action, t: f64, params: &EgoParams) -> Pose {
    let (v, w) = params.twist(action);
    let h0 = start.heading;
    if w == 0.0 {
        return Pose {
            pos: start.pos + Vec2::from_angle(h0) * (v * t),
            heading: h0,
        };
    }
    let h1 = h0 + w * t;
    let r = v / w;
    let pos = start.pos + Vec2::new(r * (sin(h1) - sin(h0)), r * (cos(h0) - cos(h1)));
    Pose {
        pos,
        heading: wrap_angle(h1),
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn odometry_is_the_motion_in_the_earlier_frame() {
        let earlier = Pose {
            pos: Vec2::new(1.0, 1.0),
            heading: std::f64::consts::FRAC_PI_2,
        };
        let now = Pose {
            pos: Vec2::new(1.0, 3.0),
            heading: -3.0,
        };
        let m = now.since(earlier);
        // Two metres north is two metres ahead for someone facing north.
        assert!(
            (m.pos.x - 2.0).abs() < 1e-12 && m.pos.y.abs() < 1e-12,
            "{m:?}"
        );
        // -3 - pi/2 wraps to 2 pi - 4.5708.
        let turn = -3.0 - std::f64::consts::FRAC_PI_2 + std::f64::consts::TAU;
        assert!((m.heading - turn).abs() < 1e-12, "{m:?}");
    }

    use super::*;
    use crate::math::PI;

    fn params() -> EgoParams {
        EgoParams {
            radius: 0.3,
            walk_speed: 1.4,
            turn: 20f64.to_radians(),
            turn_speed_fraction: 0.5,
            decision_s: 0.25,
        }
    }

    #[test]
    fn forward_walks_straight_at_walking_speed() {
        let start = Pose {
            pos: Vec2::new(1.0, 2.0),
            heading: PI / 2.0,
        };
        let end = motion_primitive(start, Action::Forward, 0.25, &params());
        assert!(
            (end.pos - Vec2::new(1.0, 2.35)).norm() < 1e-12,
            "{:?}",
            end.pos
        );
        assert_eq!(end.heading, PI / 2.0);
    }

    #[test]
    fn stop_stands_still() {
        let start = Pose {
            pos: Vec2::new(1.0, 2.0),
            heading: 0.3,
        };
        assert_eq!(
            motion_primitive(start, Action::Stop, 0.25, &params()),
            start
        );
    }

    #[test]
    fn left_turns_twenty_degrees_on_an_arc_of_the_documented_radius() {
        let p = params();
        let start = Pose {
            pos: Vec2::ZERO,
            heading: 0.0,
        };
        let end = motion_primitive(start, Action::Left, 0.25, &p);
        assert!((end.heading - 20f64.to_radians()).abs() < 1e-12);
        // Arc length 0.7 m/s * 0.25 s = 0.175 m at radius v / w.
        let r = 0.7 / (20f64.to_radians() / 0.25);
        let expected = Vec2::new(
            r * sin(20f64.to_radians()),
            r * (1.0 - cos(20f64.to_radians())),
        );
        assert!((end.pos - expected).norm() < 1e-12);
        assert!(end.pos.y > 0.0, "left is counter-clockwise");
        let right = motion_primitive(start, Action::Right, 0.25, &p);
        assert!((right.pos.y + end.pos.y).abs() < 1e-12 && right.pos.x == end.pos.x);
    }

    #[test]
    fn primitives_compose_over_consecutive_decisions() {
        let p = params();
        let start = Pose {
            pos: Vec2::new(-3.0, 4.0),
            heading: 1.0,
        };
        let once = motion_primitive(start, Action::Left, 0.5, &p);
        let half = motion_primitive(start, Action::Left, 0.25, &p);
        let twice = motion_primitive(half, Action::Left, 0.25, &p);
        assert!((once.pos - twice.pos).norm() < 1e-12);
        assert!((once.heading - twice.heading).abs() < 1e-12);
    }
}
