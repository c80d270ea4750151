//! Fixed-cycle traffic signals for vehicles and pedestrians.
//!
//! Each signalised intersection runs a two-phase cycle (Webster's fixed-time plan): the
//! vertical road's approaches get green, yellow, all-red, then the horizontal road's do.
//! Pedestrians crossing a road walk parallel to the *other* road, so a crossing over a
//! vertical arm shows WALK during the start of the horizontal road's green, then flashing
//! DON'T WALK through the rest of that green and its yellow, and DON'T WALK otherwise.

use crate::scenario::SignalConfig;
use crate::town::{Axis, Intersection};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleSignal {
    Green,
    Yellow,
    Red,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PedSignal {
    Walk,
    /// Flashing DON'T WALK: finish crossing, do not start.
    Clearance,
    DontWalk,
}

/// The timing plan shared by every signalised intersection of an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalPlan {
    pub green_s: f64,
    pub yellow_s: f64,
    pub all_red_s: f64,
    pub walk_s: f64,
    /// Whether intersections use their own cycle offsets or all start in phase.
    pub use_offsets: bool,
}

impl SignalPlan {
    pub fn new(c: &SignalConfig) -> Self {
        Self {
            green_s: c.green_s,
            yellow_s: c.yellow_s,
            all_red_s: c.all_red_s,
            walk_s: c.walk_s,
            use_offsets: c.random_offsets,
        }
    }

    /// The cycle offset this plan applies at an intersection.
    pub fn offset_of(&self, intersection: &Intersection) -> f64 {
        if self.use_offsets {
            intersection.cycle_offset_frac
        } else {
            0.0
        }
    }

    fn half_cycle(&self) -> f64 {
        self.green_s + self.yellow_s + self.all_red_s
    }

    pub fn cycle_s(&self) -> f64 {
        2.0 * self.half_cycle()
    }

    /// Seconds into the given axis' own half of the cycle, or `None` while the other axis is
    /// served. `offset` is the intersection's fraction of a cycle.
    fn time_in_phase(&self, axis: Axis, t: f64, offset: f64) -> Option<f64> {
        let c = self.cycle_s();
        let tau = (t + offset * c).rem_euclid(c);
        let start = match axis {
            Axis::Vertical => 0.0,
            Axis::Horizontal => self.half_cycle(),
        };
        let local = tau - start;
        (0.0..self.half_cycle()).contains(&local).then_some(local)
    }

    /// Signal shown to vehicles travelling along `axis`.
    pub fn vehicle(&self, axis: Axis, t: f64, offset: f64) -> VehicleSignal {
        match self.time_in_phase(axis, t, offset) {
            Some(l) if l < self.green_s => VehicleSignal::Green,
            Some(l) if l < self.green_s + self.yellow_s => VehicleSignal::Yellow,
            _ => VehicleSignal::Red,
        }
    }

    /// Signal shown to pedestrians on a crossing over a road of axis `road_axis`.
    pub fn pedestrian(&self, road_axis: Axis, t: f64, offset: f64) -> PedSignal {
        let parallel = match road_axis {
            Axis::Vertical => Axis::Horizontal,
            Axis::Horizontal => Axis::Vertical,
        };
        match self.time_in_phase(parallel, t, offset) {
            Some(l) if l < self.walk_s => PedSignal::Walk,
            Some(l) if l < self.green_s + self.yellow_s => PedSignal::Clearance,
            _ => PedSignal::DontWalk,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> SignalPlan {
        SignalPlan {
            green_s: 20.0,
            yellow_s: 3.0,
            all_red_s: 2.0,
            walk_s: 10.0,
            use_offsets: true,
        }
    }

    #[test]
    fn the_two_axes_are_never_green_together() {
        let p = plan();
        let mut t = 0.0;
        while t < 2.0 * p.cycle_s() {
            let v = p.vehicle(Axis::Vertical, t, 0.3);
            let h = p.vehicle(Axis::Horizontal, t, 0.3);
            assert!(
                v == VehicleSignal::Red || h == VehicleSignal::Red,
                "t = {t}"
            );
            t += 0.05;
        }
    }

    #[test]
    fn walk_only_while_the_crossed_road_is_red() {
        let p = plan();
        let mut t = 0.0;
        let mut walked = false;
        while t < p.cycle_s() {
            for axis in [Axis::Vertical, Axis::Horizontal] {
                if p.pedestrian(axis, t, 0.0) != PedSignal::DontWalk {
                    assert_eq!(p.vehicle(axis, t, 0.0), VehicleSignal::Red, "t = {t}");
                    walked = true;
                }
            }
            t += 0.05;
        }
        assert!(walked);
    }

    #[test]
    fn cycle_timing_is_as_configured() {
        let p = plan();
        assert_eq!(p.vehicle(Axis::Vertical, 0.0, 0.0), VehicleSignal::Green);
        assert_eq!(p.vehicle(Axis::Vertical, 21.0, 0.0), VehicleSignal::Yellow);
        assert_eq!(p.vehicle(Axis::Vertical, 24.0, 0.0), VehicleSignal::Red);
        assert_eq!(p.vehicle(Axis::Horizontal, 25.0, 0.0), VehicleSignal::Green);
        assert_eq!(p.pedestrian(Axis::Vertical, 26.0, 0.0), PedSignal::Walk);
        assert_eq!(
            p.pedestrian(Axis::Vertical, 36.0, 0.0),
            PedSignal::Clearance
        );
        assert_eq!(p.pedestrian(Axis::Vertical, 49.0, 0.0), PedSignal::DontWalk);
    }
}
