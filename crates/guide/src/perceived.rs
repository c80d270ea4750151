//! The learned observation source: the policy's observation rebuilt from what the head camera
//! sees, so that a policy trained on the simulator's privileged vector state can run on
//! perception (`wayguard eval policy --obs learned`, and the pipeline's
//! [`crate::pipeline::Proposer::Perceiving`]).
//!
//! What changes against the privileged observation: the road users are the moving-thing blobs
//! of the current masks ([`crate::scene::ground_blobs`]: placed on the ground under the
//! flat-ground model, so a person seen only in part, or beyond ~40 m, is misplaced or missed),
//! tracked from decision to decision by nearest-neighbour association for their velocities;
//! and the pedestrian signal is the one perception reads off the largest light in view.
//! What stays: the route, goal, distance to the next crossing, walking speed, whether the
//! person stands on the carriageway and (for a `vector-map` policy) the clearance rays to the
//! map's buildings, walls, fences and kerbs. Those are what a phone's navigation (GPS, map,
//! IMU) provides, not the camera; the person's own pose between decisions is the odometry the
//! shield uses as well.

use crate::scene::GroundBlob;
use wayguard_core::Pose;
use wayguard_core::math::Vec2;
use wayguard_shield::DangerClass;
use wayguard_sim::Observation;
use wayguard_sim::episode::{ActorClass, ActorState};
use wayguard_sim::safety::Actor;
use wayguard_sim::signals::PedSignal;
use wayguard_sim::traffic::VehicleKind;
use wayguard_vision::traffic_light::LightState;

/// Largest distance (m) between a thing's place at one decision and the next at which the two
/// are taken for the same thing: a walker covers ~0.4 m in a 0.25 s decision and placement
/// errs by ~10 % of the distance; a vehicle at 50 km/h covers 3.5 m.
const PERSON_GATE_M: f64 = 1.5;
const VEHICLE_GATE_M: f64 = 5.0;
/// The privileged observation's ranges (`Observation::actors`): walkers within 25 m,
/// vehicles within `safety.measure_range_m` (50 m).
const PERSON_RANGE_M: f64 = 25.0;
const VEHICLE_RANGE_M: f64 = 50.0;

#[derive(Clone, Copy, Debug, PartialEq)]
struct Track {
    id: u32,
    class: DangerClass,
    /// World frame.
    pos: Vec2,
    vel: Vec2,
}

/// Road users as the camera sees them, remembered for one decision so that each gets a
/// velocity.
#[derive(Clone, Debug, Default)]
pub struct ActorTracker {
    tracks: Vec<Track>,
    next_id: u32,
    last_time_s: Option<f64>,
}

impl ActorTracker {
    /// Forgets every track (a new walk).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// The blobs seen at `time_s` by a person at `ego`, as the simulator's actor states
    /// (nearest first). A blob matched to one seen at the last decision moves at the
    /// displacement over the time between; a new one is taken to stand still.
    pub fn update(&mut self, blobs: &[GroundBlob], ego: Pose, time_s: f64) -> Vec<ActorState> {
        let dt = self
            .last_time_s
            .map(|t| time_s - t)
            .filter(|d| *d > 1e-6 && *d < 2.0);
        self.last_time_s = Some(time_s);
        let seen: Vec<(DangerClass, Vec2)> = blobs
            .iter()
            .map(|b| (b.class, ego.pos + b.ground.rotated(ego.heading)))
            .collect();
        // Greedy association, closest pairs first.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (i, (class, pos)) in seen.iter().enumerate() {
            let gate = match class {
                DangerClass::Person => PERSON_GATE_M,
                DangerClass::Vehicle => VEHICLE_GATE_M,
            };
            for (j, t) in self.tracks.iter().enumerate() {
                let d = t.pos.distance(*pos);
                if t.class == *class && d <= gate {
                    pairs.push((d, i, j));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut matched: Vec<Option<usize>> = vec![None; seen.len()];
        let mut taken = vec![false; self.tracks.len()];
        for (_, i, j) in pairs {
            if matched[i].is_none() && !taken[j] {
                matched[i] = Some(j);
                taken[j] = true;
            }
        }
        let tracks: Vec<Track> = seen
            .iter()
            .zip(&matched)
            .map(|(&(class, pos), m)| match (m, dt) {
                (Some(j), Some(dt)) => {
                    let old = self.tracks[*j];
                    Track {
                        id: old.id,
                        class,
                        pos,
                        vel: (pos - old.pos) * (1.0 / dt),
                    }
                }
                _ => {
                    self.next_id += 1;
                    Track {
                        id: self.next_id,
                        class,
                        pos,
                        vel: Vec2::new(0.0, 0.0),
                    }
                }
            })
            .collect();
        self.tracks = tracks;
        let mut out: Vec<ActorState> = self
            .tracks
            .iter()
            .filter(|t| {
                let range = match t.class {
                    DangerClass::Person => PERSON_RANGE_M,
                    DangerClass::Vehicle => VEHICLE_RANGE_M,
                };
                t.pos.distance(ego.pos) <= range
            })
            .map(actor_state)
            .collect();
        out.sort_by(|a, b| a.pos.distance(ego.pos).total_cmp(&b.pos.distance(ego.pos)));
        out
    }
}

fn actor_state(t: &Track) -> ActorState {
    let heading = if t.vel.norm() > 1e-6 {
        t.vel.y.atan2(t.vel.x)
    } else {
        0.0
    };
    match t.class {
        DangerClass::Person => ActorState {
            actor: Actor::Walker(t.id),
            class: ActorClass::Person,
            pos: t.pos,
            vel: t.vel,
            heading,
            half_extent: Vec2::new(0.3, 0.3),
        },
        // The masks do not tell a car from a bus; the vector state does not either.
        DangerClass::Vehicle => ActorState {
            actor: Actor::Vehicle(t.id),
            class: ActorClass::Vehicle(VehicleKind::Car),
            pos: t.pos,
            vel: t.vel,
            heading,
            half_extent: Vec2::new(2.2, 0.9),
        },
    }
}

/// The pedestrian signal a light state stands for: GO is WALK, WAIT (flashing) is the
/// clearance interval, STOP is DON'T WALK; an unknown or unseen light is no signal.
pub fn signal_of(light: Option<LightState>) -> Option<PedSignal> {
    match light? {
        LightState::Go => Some(PedSignal::Walk),
        LightState::Wait => Some(PedSignal::Clearance),
        LightState::Stop => Some(PedSignal::DontWalk),
        LightState::Unknown => None,
    }
}

/// `privileged` with its road users and signal replaced by what perception saw.
pub fn perceived_observation(
    privileged: &Observation,
    actors: Vec<ActorState>,
    light: Option<LightState>,
) -> Observation {
    let mut obs = privileged.clone();
    obs.actors = actors;
    if let Some(c) = obs.next_crossing.as_mut() {
        c.signal = signal_of(light);
    }
    obs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(class: DangerClass, x: f64, y: f64) -> GroundBlob {
        GroundBlob {
            class,
            ground: Vec2::new(x, y),
        }
    }

    #[test]
    fn a_thing_seen_twice_gets_its_velocity_in_the_world_frame() {
        let mut t = ActorTracker::default();
        // The person faces +y (heading 90 degrees): 5 m ahead is world (0, 5).
        let ego = Pose {
            pos: Vec2::new(0.0, 0.0),
            heading: std::f64::consts::FRAC_PI_2,
        };
        let first = t.update(&[blob(DangerClass::Person, 5.0, 0.0)], ego, 10.0);
        assert_eq!(first.len(), 1);
        assert!(first[0].pos.distance(Vec2::new(0.0, 5.0)) < 1e-9);
        assert_eq!(first[0].vel, Vec2::new(0.0, 0.0));
        // A quarter second later it is 0.4 m further to the person's left (world -x).
        let second = t.update(&[blob(DangerClass::Person, 5.0, 0.4)], ego, 10.25);
        assert_eq!(second[0].actor, first[0].actor);
        assert!(
            second[0].vel.distance(Vec2::new(-1.6, 0.0)) < 1e-9,
            "{:?}",
            second[0].vel
        );
    }

    #[test]
    fn classes_do_not_mix_far_jumps_start_new_tracks_and_order_is_nearest_first() {
        let mut t = ActorTracker::default();
        let ego = Pose {
            pos: Vec2::new(0.0, 0.0),
            heading: 0.0,
        };
        t.update(
            &[
                blob(DangerClass::Person, 10.0, 0.0),
                blob(DangerClass::Vehicle, 20.0, 5.0),
            ],
            ego,
            0.0,
        );
        let next = t.update(
            &[
                blob(DangerClass::Vehicle, 10.2, 0.0),
                blob(DangerClass::Person, 13.0, 0.0),
                blob(DangerClass::Vehicle, 60.0, 0.0),
            ],
            ego,
            0.25,
        );
        // The vehicle near the old person is new (wrong class); the person jumped 3 m (new);
        // the vehicle 60 m away is out of range.
        assert_eq!(next.len(), 2);
        assert!(next.iter().all(|a| a.vel == Vec2::new(0.0, 0.0)));
        assert!(next[0].pos.x < next[1].pos.x);
        assert!(matches!(next[0].class, ActorClass::Vehicle(_)));
    }

    #[test]
    fn the_signal_comes_from_the_light_in_view() {
        assert_eq!(signal_of(Some(LightState::Go)), Some(PedSignal::Walk));
        assert_eq!(signal_of(Some(LightState::Stop)), Some(PedSignal::DontWalk));
        assert_eq!(signal_of(Some(LightState::Unknown)), None);
        assert_eq!(signal_of(None), None);
    }
}
