//! The scripted scene the world model exists for: a walker comes towards the person and
//! passes on their left; once the walker is out of the camera's 90 degree view, the image
//! forecast shows nothing, yet a turn to the left, into them, must be refused, while walking
//! on stays allowed.

use wayguard_core::EgoParams;
use wayguard_core::camera::Intrinsics;
use wayguard_core::math::Vec2;
use wayguard_shield::{
    Action, CameraMount, DecisionInput, GroundProjector, OwnedForecast, Shield, ShieldConfig,
    StaticMasks, WithGround,
};
use wayguard_track::{GroundTracker, Measurement, TrackerConfig};

const W: usize = 128;
const H: usize = 64;
const STEP_S: f64 = 0.25;

fn mount() -> CameraMount {
    CameraMount {
        intrinsics: Intrinsics::from_fov(W, H, std::f64::consts::FRAC_PI_2),
        height_m: 1.6,
        pitch_rad: (-5.0f64).to_radians(),
        yaw_rad: 0.0,
    }
}

fn ego() -> EgoParams {
    EgoParams {
        radius: 0.3,
        walk_speed: 1.4,
        turn: 20f64.to_radians(),
        turn_speed_fraction: 0.5,
        decision_s: STEP_S,
    }
}

/// Open sidewalk everywhere.
fn sidewalk() -> StaticMasks {
    let n = W * H;
    StaticMasks {
        obstacle: vec![0.0; n],
        walkable: vec![1.0; n],
        non_walkable: vec![0.0; n],
        drivable: vec![0.0; n],
        side_bottom_m: vec![0.0; n],
    }
}

/// What the shield executes when the policy wants to turn left, with and without the
/// tracker's memory of the walker.
fn left_turn_after_the_walker_passed(with_tracker: bool) -> (Action, Action) {
    let projector = GroundProjector::new(&mount()).unwrap();
    let config = TrackerConfig {
        odometry: wayguard_track::OdometryNoise::exact(),
        ..TrackerConfig::default()
    };
    let mut tracker = GroundTracker::new(config, 7);
    // The person stands; the walker comes at 1.3 m/s along x, 0.9 m to their left, and is
    // seen while in the 90 degree view (their body, if not their feet, shows down to half a
    // metre ahead).
    let walker = |t: f64| Vec2::new(5.5 - 1.3 * t, 0.9);
    let in_view = |p: Vec2| p.x > 0.5 && p.y.abs() < p.x;
    let mut t = 0.0;
    while walker(t).x > -0.2 {
        let p = walker(t);
        let seen: Vec<Measurement> = if in_view(p) {
            vec![Measurement {
                class: wayguard_shield::DangerClass::Person,
                position: p,
                covariance: nalgebra::Matrix2::identity() * 0.04,
                cut_off: false,
            }]
        } else {
            Vec::new()
        };
        tracker.update(&seen, None, t, &projector);
        t += STEP_S;
    }
    // The walker left the view about 0.75 s ago and is now beside the person, a little
    // behind.
    assert!(!in_view(walker(t)));
    // The image forecast sees no moving thing: the walker is out of view.
    let image = OwnedForecast::empty(W, H, STEP_S, 12).unwrap();
    let ground = if with_tracker {
        tracker.forecast(12, STEP_S)
    } else {
        Vec::new()
    };
    let forecast = WithGround {
        image: &image,
        ground,
    };
    let decide = |logits: [f64; 4]| {
        let mut shield = Shield::new(ShieldConfig::preset("tuned").unwrap()).unwrap();
        shield
            .decide(&DecisionInput {
                logits,
                forecast: &forecast,
                scene: &sidewalk(),
                camera: mount(),
                ego: ego(),
                uniform: None,
                motion: None,
                pedestrian_signal: None,
            })
            .unwrap()
            .executed
    };
    (decide([0.0, 5.0, 0.0, 0.0]), decide([5.0, 0.0, 0.0, 0.0]))
}

#[test]
fn a_turn_into_a_walker_who_just_passed_out_of_view_is_refused() {
    let (left, forward) = left_turn_after_the_walker_passed(true);
    assert_ne!(
        left,
        Action::Left,
        "the turn into the walker beside the person"
    );
    assert_eq!(
        forward,
        Action::Forward,
        "walking on is not blocked by them"
    );
    // Without the world model the walker is forgotten: the same turn goes ahead.
    let (left, forward) = left_turn_after_the_walker_passed(false);
    assert_eq!(left, Action::Left);
    assert_eq!(forward, Action::Forward);
}
