//! The person's pose in a world-fixed odometry frame, integrated from their motion between
//! frames (a phone's visual-inertial odometry; the simulator gives the exact motion, to which
//! seeded noise and a heading drift are added so that the tracker is never judged on perfect
//! motion).

use crate::OdometryNoise;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wayguard_core::Pose;
use wayguard_core::math::{Vec2, wrap_angle};

#[derive(Clone, Debug)]
pub struct Odometry {
    pose: Pose,
    noise: OdometryNoise,
    /// Sign of this walk's heading drift (a gyroscope's bias keeps its sign).
    drift_sign: f64,
    rng: ChaCha8Rng,
}

/// A standard normal draw (Box-Muller).
pub(crate) fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

impl Odometry {
    /// The person at the odometry frame's origin, heading along its x axis.
    pub fn new(noise: OdometryNoise, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let drift_sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        Self {
            pose: Pose {
                pos: Vec2::new(0.0, 0.0),
                heading: 0.0,
            },
            noise,
            drift_sign,
            rng,
        }
    }

    pub fn pose(&self) -> Pose {
        self.pose
    }

    /// Moves by `motion` (the person's pose now in the frame of their previous pose) taken
    /// over `dt` seconds, with the configured noise.
    pub fn advance(&mut self, motion: Pose, dt: f64) {
        let n = self.noise;
        let step = motion.pos.norm();
        let translation_sigma = n.translation_sigma_fraction * step;
        let noisy = Pose {
            pos: motion.pos
                + Vec2::new(
                    translation_sigma * normal(&mut self.rng),
                    translation_sigma * normal(&mut self.rng),
                ),
            heading: motion.heading
                + n.heading_sigma_rad * normal(&mut self.rng)
                + self.drift_sign * n.heading_drift_rad_s * dt.max(0.0),
        };
        self.pose = Pose {
            pos: self.pose.pos + noisy.pos.rotated(self.pose.heading),
            heading: wrap_angle(self.pose.heading + noisy.heading),
        };
    }

    /// A point in the person's frame now, in the odometry frame.
    pub fn to_world(&self, p: Vec2) -> Vec2 {
        self.pose.pos + p.rotated(self.pose.heading)
    }

    /// A point of the odometry frame in the person's frame now.
    pub fn to_person(&self, p: Vec2) -> Vec2 {
        (p - self.pose.pos).in_frame(self.pose.heading)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_motion_composes_and_points_round_trip() {
        let mut o = Odometry::new(OdometryNoise::exact(), 0);
        // A step of 1 m forward, then a quarter turn left, then 1 m forward.
        o.advance(
            Pose {
                pos: Vec2::new(1.0, 0.0),
                heading: std::f64::consts::FRAC_PI_2,
            },
            0.25,
        );
        o.advance(
            Pose {
                pos: Vec2::new(1.0, 0.0),
                heading: 0.0,
            },
            0.25,
        );
        assert!(o.pose().pos.distance(Vec2::new(1.0, 1.0)) < 1e-12);
        let p = Vec2::new(2.0, -0.5);
        assert!(o.to_person(o.to_world(p)).distance(p) < 1e-12);
        // 1 m ahead of the person now is further along the odometry frame's y.
        assert!(
            o.to_world(Vec2::new(1.0, 0.0))
                .distance(Vec2::new(1.0, 2.0))
                < 1e-12
        );
    }

    #[test]
    fn noise_is_seeded_and_drift_accumulates() {
        let noise = OdometryNoise {
            translation_sigma_fraction: 0.05,
            heading_sigma_rad: 0.01,
            heading_drift_rad_s: 0.01,
        };
        let walk = |seed| {
            let mut o = Odometry::new(noise, seed);
            for _ in 0..400 {
                o.advance(
                    Pose {
                        pos: Vec2::new(0.35, 0.0),
                        heading: 0.0,
                    },
                    0.25,
                );
            }
            o.pose()
        };
        assert_eq!(walk(3), walk(3));
        assert_ne!(walk(3), walk(4));
        // 100 s of drift at 0.01 rad/s: about a radian, give or take the random walk.
        assert!(walk(3).heading.abs() > 0.5, "{:?}", walk(3));
    }
}
