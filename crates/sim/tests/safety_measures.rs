//! Post-encroachment time against a constructed crossing, and the conflict counting rules.

use wayguard_core::math::Vec2;
use wayguard_sim::crowd::Crowd;
use wayguard_sim::safety::{EgoMotion, SafetyMonitor};
use wayguard_sim::scenario::Scenario;
use wayguard_sim::traffic::{Track, Vehicle, VehicleKind};

fn car(pos: Vec2, heading: f64, speed: f64) -> Vehicle {
    Vehicle {
        id: 7,
        kind: VehicleKind::Car,
        length: 4.5,
        width: 1.8,
        track: Track::Lane(0),
        s: 0.0,
        speed,
        desired_speed: speed,
        compliant: true,
        yields: true,
        next_connector: None,
        prev_track: None,
        claim: None,
        pos,
        heading,
        dir: Vec2::from_angle(heading),
        style: 0,
    }
}

/// A car drives along +x over y = 0 at 10 m/s; the ego walks +y at 1.4 m/s along x = 0.25
/// and reaches the car's path `gap_s` after the car has left it. Returns (min PET, conflicts).
fn crossing(gap_s: f64, ego_dir: Vec2) -> (Option<f64>, u32) {
    let cfg = Scenario::load("signalized-crossing", None)
        .unwrap()
        .variants[0]
        .safety
        .clone();
    let mut monitor = SafetyMonitor::new(&cfg);
    let crowd = Crowd::default();
    let dt = 0.05;
    // Conflict cells are 0.5 m squares. The car's box (4.5 x 1.8 m) overlaps the cell column
    // x in [0, 0.5] while its centre x_c < 2.75: it last does at t = 1.25 s. The ego's disc
    // (r 0.3, centred on x = 0.25) overlaps that column's lowest cell of the car's path,
    // y in [-1, -0.5], once y_e > -1.3; it gets there at 1.25 + gap_s (the neighbouring
    // columns are reached later and left earlier, so give larger PETs).
    let arrive = 1.25 + gap_s;
    let y0 = -1.3 + 0.01 - 1.4 * arrive;
    let mut min_pet: Option<f64> = None;
    let mut conflicts = 0;
    for k in 0..=80 {
        let t = k as f64 * dt;
        let vehicles = [car(Vec2::new(-10.0 + 10.0 * t, 0.0), 0.0, 10.0)];
        let ego_pos = if ego_dir.y != 0.0 {
            Vec2::new(0.25, y0 + 1.4 * t)
        } else {
            Vec2::new(-12.0 + 1.4 * t, 0.0)
        };
        let ego = EgoMotion {
            pos: ego_pos,
            vel: ego_dir * 1.4,
            radius: 0.3,
        };
        let m = monitor.measure(t, dt, ego, &vehicles, &crowd);
        if let Some((p, _)) = m.min_pet {
            min_pet = Some(min_pet.map_or(p, |q: f64| q.min(p)));
        }
        conflicts += m.new_pet_conflicts;
    }
    (min_pet, conflicts)
}

#[test]
fn pet_is_the_time_between_the_car_leaving_and_the_ego_arriving() {
    let (pet, conflicts) = crossing(1.0, Vec2::new(0.0, 1.0));
    let pet = pet.expect("a PET is measured");
    assert!((pet - 1.0).abs() < 1e-6, "PET {pet}");
    assert_eq!(conflicts, 1, "PET 1.0 s < 1.5 s is one conflict");
}

#[test]
fn late_arrival_is_measured_but_not_a_conflict() {
    let (pet, conflicts) = crossing(2.0, Vec2::new(0.0, 1.0));
    assert!((pet.unwrap() - 2.0).abs() < 1e-6);
    assert_eq!(conflicts, 0);
}

#[test]
fn following_in_line_is_not_a_pet_event() {
    // The ego walks along the car's path behind it: a rear-end situation, not a crossing.
    let (pet, conflicts) = crossing(1.0, Vec2::new(1.0, 0.0));
    assert_eq!(pet, None);
    assert_eq!(conflicts, 0);
}

#[test]
fn approaching_car_is_one_ttc_conflict_per_encounter() {
    let cfg = Scenario::load("signalized-crossing", None)
        .unwrap()
        .variants[0]
        .safety
        .clone();
    let mut monitor = SafetyMonitor::new(&cfg);
    let crowd = Crowd::default();
    let mut conflicts = 0;
    let mut min_ttc = f64::INFINITY;
    // The ego stands in the lane; the car approaches at 10 m/s from 30 m, brakes at 8 m/s^2
    // from 12 m out and stops about 5.75 m short.
    let mut x = -30.0;
    let mut speed: f64 = 10.0;
    for k in 0..100 {
        let t = k as f64 * 0.05;
        if -x - 2.25 < 12.0 {
            speed = (speed - 8.0 * 0.05).max(0.0);
        }
        x += speed * 0.05;
        let vehicles = [car(Vec2::new(x, 0.0), 0.0, speed)];
        let ego = EgoMotion {
            pos: Vec2::ZERO,
            vel: Vec2::ZERO,
            radius: 0.3,
        };
        let m = monitor.measure(t, 0.05, ego, &vehicles, &crowd);
        if let Some((ttc, _)) = m.min_ttc {
            min_ttc = min_ttc.min(ttc);
        }
        conflicts += m.new_ttc_conflicts;
    }
    assert!(min_ttc < 1.5, "{min_ttc}");
    assert_eq!(conflicts, 1);
}
