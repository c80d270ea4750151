//! The motion filters of one track, on the ground in the odometry frame, with position
//! measurements.
//!
//! * [`ConstantVelocity`]: a Kalman filter on `[x, y, vx, vy]` with a white-acceleration
//!   process (the discrete Wiener process model of Bar-Shalom, Li and Kirubarajan,
//!   "Estimation with Applications to Tracking and Navigation", 2001, section 6.2). Constant
//!   velocity is a strong model for pedestrians over a few seconds (Schöller et al., "What
//!   the Constant Velocity Model Can Teach Us About Pedestrian Motion Prediction", 2020).
//! * [`ConstantTurnRate`]: an extended Kalman filter on `[x, y, heading, speed, yaw rate]`,
//!   the constant turn rate and velocity (CTRV) model that Schubert, Richter and Wanielik
//!   ("Comparison and Evaluation of Advanced Motion Models for Vehicle Tracking", 2008) found
//!   the better model for vehicles: a car turning at a corner follows an arc, which a
//!   straight line leaves within a second or two.
//! * [`MotionFilter`]: either, behind one interface. A vehicle's heading is unknown when its
//!   track is born (one place says nothing about it), so a vehicle starts on constant
//!   velocity and moves to CTRV once its velocity is known ([`ConstantTurnRate::from_velocity`]).

use nalgebra::{Matrix2, Matrix4, Matrix5, SMatrix, SVector, Vector2, Vector4, Vector5};
use wayguard_core::math::wrap_angle;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstantVelocity {
    pub state: Vector4<f64>,
    pub covariance: Matrix4<f64>,
    /// Spectral density of the white acceleration, m^2/s^3.
    pub acceleration_noise: f64,
}

/// The measurement model of both filters: their states begin with the place `[x, y]`.
fn place_rows<const N: usize>() -> SMatrix<f64, 2, N> {
    let mut h = SMatrix::zeros();
    h[(0, 0)] = 1.0;
    h[(1, 1)] = 1.0;
    h
}

/// The innovation of a place measurement `z` (covariance `r`) and its covariance.
fn innovation<const N: usize>(
    state: &SVector<f64, N>,
    covariance: &SMatrix<f64, N, N>,
    z: Vector2<f64>,
    r: Matrix2<f64>,
) -> (Vector2<f64>, Matrix2<f64>) {
    let h = place_rows::<N>();
    (z - h * state, h * covariance * h.transpose() + r)
}

/// Squared Mahalanobis distance of a place measurement from the predicted place (infinite if
/// the innovation covariance is singular).
fn mahalanobis2<const N: usize>(
    state: &SVector<f64, N>,
    covariance: &SMatrix<f64, N, N>,
    z: Vector2<f64>,
    r: Matrix2<f64>,
) -> f64 {
    let (y, s) = innovation(state, covariance, z, r);
    s.try_inverse()
        .map_or(f64::INFINITY, |si| (y.transpose() * si * y)[(0, 0)])
}

/// Takes a place measurement in (Joseph form, which keeps the covariance symmetric and
/// positive definite under rounding). A singular innovation covariance leaves it as is.
fn update_place<const N: usize>(
    state: &mut SVector<f64, N>,
    covariance: &mut SMatrix<f64, N, N>,
    z: Vector2<f64>,
    r: Matrix2<f64>,
) {
    let (y, s) = innovation(state, covariance, z, r);
    let Some(si) = s.try_inverse() else {
        return;
    };
    let h = place_rows::<N>();
    let k = *covariance * h.transpose() * si;
    *state += k * y;
    let a = SMatrix::<f64, N, N>::identity() - k * h;
    *covariance = a * *covariance * a.transpose() + k * r * k.transpose();
}

fn transition(dt: f64) -> Matrix4<f64> {
    Matrix4::new(
        1.0, 0.0, dt, 0.0, //
        0.0, 1.0, 0.0, dt, //
        0.0, 0.0, 1.0, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    )
}

fn process_noise(dt: f64, q: f64) -> Matrix4<f64> {
    let (a, b, c) = (dt.powi(3) / 3.0, dt.powi(2) / 2.0, dt);
    Matrix4::new(
        a, 0.0, b, 0.0, //
        0.0, a, 0.0, b, //
        b, 0.0, c, 0.0, //
        0.0, b, 0.0, c,
    ) * q
}

impl ConstantVelocity {
    /// A track born at `position` (covariance `r`), its velocity unknown: zero with standard
    /// deviation `speed_sigma` per axis.
    pub fn new(
        position: Vector2<f64>,
        r: Matrix2<f64>,
        speed_sigma: f64,
        acceleration_noise: f64,
    ) -> Self {
        let mut covariance = Matrix4::zeros();
        covariance.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
        covariance[(2, 2)] = speed_sigma * speed_sigma;
        covariance[(3, 3)] = speed_sigma * speed_sigma;
        Self {
            state: Vector4::new(position.x, position.y, 0.0, 0.0),
            covariance,
            acceleration_noise,
        }
    }

    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.state.x, self.state.y)
    }

    pub fn velocity(&self) -> Vector2<f64> {
        Vector2::new(self.state.z, self.state.w)
    }

    pub fn position_covariance(&self) -> Matrix2<f64> {
        self.covariance.fixed_view::<2, 2>(0, 0).into_owned()
    }

    /// The filter `dt` seconds on, without a measurement.
    pub fn predicted(&self, dt: f64) -> Self {
        let f = transition(dt);
        Self {
            state: f * self.state,
            covariance: f * self.covariance * f.transpose()
                + process_noise(dt, self.acceleration_noise),
            ..*self
        }
    }

    /// Squared Mahalanobis distance of a measurement from the predicted position (infinite if
    /// the innovation covariance is singular).
    pub fn mahalanobis2(&self, z: Vector2<f64>, r: Matrix2<f64>) -> f64 {
        mahalanobis2(&self.state, &self.covariance, z, r)
    }

    /// Takes a position measurement in (Joseph form).
    pub fn update(&mut self, z: Vector2<f64>, r: Matrix2<f64>) {
        update_place(&mut self.state, &mut self.covariance, z, r);
    }

    /// Caps the speed at `max` (m/s): a person does not run at 10 m/s because two noisy
    /// placements were far apart.
    pub fn cap_speed(&mut self, max: f64) {
        let v = self.velocity();
        let speed = v.norm();
        if speed > max {
            let scaled = v * (max / speed);
            self.state.z = scaled.x;
            self.state.w = scaled.y;
        }
    }
}

/// The constant turn rate and velocity model's extended Kalman filter (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstantTurnRate {
    /// `[x, y, heading, speed, yaw rate]`: metres, radians, m/s, rad/s.
    pub state: Vector5<f64>,
    pub covariance: Matrix5<f64>,
    /// Spectral densities of the white longitudinal acceleration (m^2/s^3) and of the white
    /// yaw acceleration (rad^2/s^3).
    pub acceleration_noise: f64,
    pub yaw_acceleration_noise: f64,
    /// Turn rates beyond this (rad/s) are noise: no road vehicle turns faster at speed.
    pub max_yaw_rate: f64,
}

/// Below this turn rate (rad/s) the arc is taken as its second-order expansion, which is
/// exact to rounding there and has no division by the rate.
const STRAIGHT_YAW_RATE: f64 = 1e-4;

impl ConstantTurnRate {
    /// A CTRV filter that takes over from a constant-velocity one: heading and speed from its
    /// velocity (their covariance through the Jacobian of the polar map), yaw rate zero with
    /// standard deviation `yaw_rate_sigma`.
    pub fn from_velocity(
        cv: &ConstantVelocity,
        yaw_rate_sigma: f64,
        yaw_acceleration_noise: f64,
        max_yaw_rate: f64,
    ) -> Self {
        let (vx, vy) = (cv.state.z, cv.state.w);
        let speed = vx.hypot(vy).max(1e-6);
        let heading = vy.atan2(vx);
        // d(x, y, heading, speed) / d(x, y, vx, vy).
        let mut j = Matrix4::zeros();
        j[(0, 0)] = 1.0;
        j[(1, 1)] = 1.0;
        j[(2, 2)] = -vy / (speed * speed);
        j[(2, 3)] = vx / (speed * speed);
        j[(3, 2)] = vx / speed;
        j[(3, 3)] = vy / speed;
        let polar = j * cv.covariance * j.transpose();
        let mut covariance = Matrix5::zeros();
        covariance.fixed_view_mut::<4, 4>(0, 0).copy_from(&polar);
        covariance[(4, 4)] = yaw_rate_sigma * yaw_rate_sigma;
        Self {
            state: Vector5::new(cv.state.x, cv.state.y, heading, speed, 0.0),
            covariance,
            acceleration_noise: cv.acceleration_noise,
            yaw_acceleration_noise,
            max_yaw_rate,
        }
    }

    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.state[0], self.state[1])
    }

    pub fn velocity(&self) -> Vector2<f64> {
        let (heading, speed) = (self.state[2], self.state[3]);
        Vector2::new(heading.cos(), heading.sin()) * speed
    }

    pub fn position_covariance(&self) -> Matrix2<f64> {
        self.covariance.fixed_view::<2, 2>(0, 0).into_owned()
    }

    /// The state `dt` on along the arc, and the Jacobian of that map.
    fn transition(&self, dt: f64) -> (Vector5<f64>, Matrix5<f64>) {
        let [x, y, heading, speed, yaw_rate] = [0, 1, 2, 3, 4].map(|i| self.state[i]);
        let (s0, c0) = heading.sin_cos();
        let mut f = Matrix5::identity();
        f[(2, 4)] = dt;
        let (nx, ny) = if yaw_rate.abs() < STRAIGHT_YAW_RATE {
            // x + v dt cos(h + w dt / 2), expanded to first order in w.
            let (a, b) = (speed * dt, 0.5 * speed * yaw_rate * dt * dt);
            f[(0, 2)] = -a * s0 - b * c0;
            f[(0, 3)] = dt * c0 - 0.5 * yaw_rate * dt * dt * s0;
            f[(0, 4)] = -0.5 * speed * dt * dt * s0;
            f[(1, 2)] = a * c0 - b * s0;
            f[(1, 3)] = dt * s0 + 0.5 * yaw_rate * dt * dt * c0;
            f[(1, 4)] = 0.5 * speed * dt * dt * c0;
            (x + a * c0 - b * s0, y + a * s0 + b * c0)
        } else {
            let (s1, c1) = (heading + yaw_rate * dt).sin_cos();
            let r = speed / yaw_rate;
            f[(0, 2)] = r * (c1 - c0);
            f[(0, 3)] = (s1 - s0) / yaw_rate;
            f[(0, 4)] = r * dt * c1 - r * (s1 - s0) / yaw_rate;
            f[(1, 2)] = r * (s1 - s0);
            f[(1, 3)] = (c0 - c1) / yaw_rate;
            f[(1, 4)] = r * dt * s1 - r * (c0 - c1) / yaw_rate;
            (x + r * (s1 - s0), y + r * (c0 - c1))
        };
        let next = Vector5::new(nx, ny, heading + yaw_rate * dt, speed, yaw_rate);
        (next, f)
    }

    /// The process noise over `dt`: white longitudinal acceleration drives speed and the
    /// place along the heading, white yaw acceleration drives yaw rate and heading (each the
    /// integrated Wiener process of [`ConstantVelocity`], on its own axis).
    fn process_noise(&self, dt: f64) -> Matrix5<f64> {
        let (a, b, c) = (dt.powi(3) / 3.0, dt.powi(2) / 2.0, dt);
        let (s, co) = self.state[2].sin_cos();
        let qa = self.acceleration_noise;
        let qw = self.yaw_acceleration_noise;
        let mut q = Matrix5::zeros();
        q[(0, 0)] = qa * a * co * co;
        q[(0, 1)] = qa * a * co * s;
        q[(1, 0)] = q[(0, 1)];
        q[(1, 1)] = qa * a * s * s;
        q[(0, 3)] = qa * b * co;
        q[(3, 0)] = q[(0, 3)];
        q[(1, 3)] = qa * b * s;
        q[(3, 1)] = q[(1, 3)];
        q[(3, 3)] = qa * c;
        q[(2, 2)] = qw * a;
        q[(2, 4)] = qw * b;
        q[(4, 2)] = q[(2, 4)];
        q[(4, 4)] = qw * c;
        q
    }

    /// The filter `dt` seconds on, without a measurement.
    pub fn predicted(&self, dt: f64) -> Self {
        let (state, f) = self.transition(dt);
        Self {
            state,
            covariance: f * self.covariance * f.transpose() + self.process_noise(dt),
            ..*self
        }
    }

    /// Squared Mahalanobis distance of a measurement from the predicted position.
    pub fn mahalanobis2(&self, z: Vector2<f64>, r: Matrix2<f64>) -> f64 {
        mahalanobis2(&self.state, &self.covariance, z, r)
    }

    /// Takes a position measurement in (Joseph form), keeps the heading in (-pi, pi] and the
    /// yaw rate within its bound.
    pub fn update(&mut self, z: Vector2<f64>, r: Matrix2<f64>) {
        update_place(&mut self.state, &mut self.covariance, z, r);
        self.state[2] = wrap_angle(self.state[2]);
        self.state[4] = self.state[4].clamp(-self.max_yaw_rate, self.max_yaw_rate);
    }

    /// Caps the speed at `max` (m/s); a negative speed (the filter's heading turned round)
    /// is capped the same.
    pub fn cap_speed(&mut self, max: f64) {
        self.state[3] = self.state[3].clamp(-max, max);
    }
}

/// A track's motion filter: constant velocity, or CTRV once a vehicle's heading is known.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MotionFilter {
    ConstantVelocity(ConstantVelocity),
    ConstantTurnRate(ConstantTurnRate),
}

impl MotionFilter {
    pub fn position(&self) -> Vector2<f64> {
        match self {
            Self::ConstantVelocity(f) => f.position(),
            Self::ConstantTurnRate(f) => f.position(),
        }
    }

    pub fn velocity(&self) -> Vector2<f64> {
        match self {
            Self::ConstantVelocity(f) => f.velocity(),
            Self::ConstantTurnRate(f) => f.velocity(),
        }
    }

    pub fn position_covariance(&self) -> Matrix2<f64> {
        match self {
            Self::ConstantVelocity(f) => f.position_covariance(),
            Self::ConstantTurnRate(f) => f.position_covariance(),
        }
    }

    pub fn predicted(&self, dt: f64) -> Self {
        match self {
            Self::ConstantVelocity(f) => Self::ConstantVelocity(f.predicted(dt)),
            Self::ConstantTurnRate(f) => Self::ConstantTurnRate(f.predicted(dt)),
        }
    }

    pub fn mahalanobis2(&self, z: Vector2<f64>, r: Matrix2<f64>) -> f64 {
        match self {
            Self::ConstantVelocity(f) => f.mahalanobis2(z, r),
            Self::ConstantTurnRate(f) => f.mahalanobis2(z, r),
        }
    }

    pub fn update(&mut self, z: Vector2<f64>, r: Matrix2<f64>) {
        match self {
            Self::ConstantVelocity(f) => f.update(z, r),
            Self::ConstantTurnRate(f) => f.update(z, r),
        }
    }

    pub fn cap_speed(&mut self, max: f64) {
        match self {
            Self::ConstantVelocity(f) => f.cap_speed(max),
            Self::ConstantTurnRate(f) => f.cap_speed(max),
        }
    }
}

/// The uncertainty ellipse of a 2x2 covariance: standard deviations along its major and
/// minor axes and the major axis' direction (radians).
pub fn ellipse(c: &Matrix2<f64>) -> (f64, f64, f64) {
    let (a, b, d) = (c[(0, 0)], c[(0, 1)], c[(1, 1)]);
    let mean = 0.5 * (a + d);
    let spread = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    (
        (mean + spread).max(0.0).sqrt(),
        (mean - spread).max(0.0).sqrt(),
        0.5 * (2.0 * b).atan2(a - d),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_walker_is_learned_from_noisy_positions_and_predicted_ahead() {
        // A walker at 1.4 m/s along x, measured every 0.25 s with 5 cm of error that
        // alternates in sign (a deterministic stand-in for noise).
        let r = Matrix2::identity() * 0.01;
        let mut f = ConstantVelocity::new(Vector2::new(0.0, 0.0), r, 1.0, 0.5);
        for k in 1..=16 {
            let t = k as f64 * 0.25;
            let noise = if k % 2 == 0 { 0.05 } else { -0.05 };
            f = f.predicted(0.25);
            f.update(Vector2::new(1.4 * t + noise, -noise), r);
        }
        assert!(
            (f.velocity() - Vector2::new(1.4, 0.0)).norm() < 0.15,
            "{f:?}"
        );
        let ahead = f.predicted(2.0);
        assert!((ahead.position() - Vector2::new(1.4 * 6.0, 0.0)).norm() < 0.5);
        // Uncertainty grows with the horizon.
        assert!(ellipse(&ahead.position_covariance()).0 > ellipse(&f.position_covariance()).0);
    }

    #[test]
    fn the_distance_of_a_measurement_counts_in_standard_deviations() {
        let f = ConstantVelocity::new(Vector2::new(0.0, 0.0), Matrix2::identity() * 0.04, 0.0, 0.0);
        // Innovation covariance 0.04 + 0.05 = 0.09 (sigma 0.3 m): 0.6 m is two sigma.
        let d2 = f.mahalanobis2(Vector2::new(0.6, 0.0), Matrix2::identity() * 0.05);
        assert!((d2 - 4.0).abs() < 1e-9, "{d2}");
        let certain = ConstantVelocity::new(Vector2::new(0.0, 0.0), Matrix2::zeros(), 0.0, 0.0);
        assert!(
            certain
                .mahalanobis2(Vector2::new(0.0, 0.0), Matrix2::zeros())
                .is_infinite()
        );
    }

    /// A car at 8 m/s on a circle of radius 16 m (0.5 rad/s) for 6 s, measured every 0.25 s
    /// with 0.3 m of Gaussian error (seeded), on CTRV from a constant-velocity start after
    /// 1 s: the errors of its place 2 s on, and of a constant-velocity filter's.
    fn turning_car(seed: u64) -> (f64, f64) {
        let at = |t: f64| {
            let a = 0.5 * t;
            Vector2::new(16.0 * a.sin(), 16.0 * (1.0 - a.cos()))
        };
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let mut measured = |t: f64| {
            let noise = Vector2::new(
                crate::odometry::normal(&mut rng),
                crate::odometry::normal(&mut rng),
            );
            at(t) + noise * 0.3
        };
        let r = Matrix2::identity() * 0.09;
        let mut cv = ConstantVelocity::new(measured(0.0), r, 8.0, 4.0);
        for k in 1..=4 {
            cv = cv.predicted(0.25);
            cv.update(measured(k as f64 * 0.25), r);
        }
        let mut ctrv = ConstantTurnRate::from_velocity(&cv, 0.3, 0.25, 1.0);
        for k in 5..=24 {
            let z = measured(k as f64 * 0.25);
            ctrv = ctrv.predicted(0.25);
            ctrv.update(z, r);
            cv = cv.predicted(0.25);
            cv.update(z, r);
        }
        let later = at(8.0);
        (
            (ctrv.predicted(2.0).position() - later).norm(),
            (cv.predicted(2.0).position() - later).norm(),
        )
    }

    #[test]
    fn a_turning_car_is_followed_round_the_arc_better_than_on_a_straight_line() {
        let runs: Vec<(f64, f64)> = (0..20).map(turning_car).collect();
        let mean = |f: fn(&(f64, f64)) -> f64| runs.iter().map(f).sum::<f64>() / 20.0;
        let (ctrv, cv) = (mean(|r| r.0), mean(|r| r.1));
        // A car turning 1 rad in the 2 s leaves the tangent by metres (about 10 m here).
        assert!(cv > 6.0, "{cv}");
        assert!(
            ctrv < 0.4 * cv,
            "CTRV {ctrv} m against constant velocity {cv} m"
        );
    }

    #[test]
    fn the_arc_jacobian_is_the_derivative_of_the_arc() {
        // Both branches: turning, and below STRAIGHT_YAW_RATE.
        for yaw_rate in [0.4, 3e-5] {
            let f = ConstantTurnRate {
                state: Vector5::new(1.0, -2.0, 0.7, 6.0, yaw_rate),
                covariance: Matrix5::identity(),
                acceleration_noise: 1.0,
                yaw_acceleration_noise: 0.1,
                max_yaw_rate: 1.0,
            };
            let (_, jacobian) = f.transition(0.5);
            for i in 0..5 {
                let h = 1e-6;
                let mut plus = f;
                plus.state[i] += h;
                let mut minus = f;
                minus.state[i] -= h;
                let numeric = (plus.transition(0.5).0 - minus.transition(0.5).0) / (2.0 * h);
                for row in 0..5 {
                    assert!(
                        (numeric[row] - jacobian[(row, i)]).abs() < 1e-5,
                        "rate {yaw_rate}: d{row}/d{i} {} vs {}",
                        numeric[row],
                        jacobian[(row, i)]
                    );
                }
            }
        }
    }

    #[test]
    fn a_ctrv_start_keeps_the_constant_velocity_place_and_motion() {
        let mut cv = ConstantVelocity::new(Vector2::new(3.0, 4.0), Matrix2::identity(), 1.0, 1.0);
        cv.state.z = 0.0;
        cv.state.w = -5.0;
        let ctrv = ConstantTurnRate::from_velocity(&cv, 0.2, 0.1, 1.0);
        assert!((ctrv.position() - cv.position()).norm() < 1e-12);
        assert!((ctrv.velocity() - cv.velocity()).norm() < 1e-12);
        assert!((ctrv.state[2] + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // Heading uncertainty: speed sigma 1 at 5 m/s is 0.2 rad.
        assert!((ctrv.covariance[(2, 2)].sqrt() - 0.2).abs() < 1e-9);
        let moved = MotionFilter::ConstantTurnRate(ctrv).predicted(1.0);
        assert!((moved.position() - Vector2::new(3.0, -1.0)).norm() < 1e-9);
    }

    #[test]
    fn speed_is_capped_and_the_ellipse_is_found() {
        let mut f = ConstantVelocity::new(Vector2::new(0.0, 0.0), Matrix2::identity(), 1.0, 0.1);
        f.state.z = 6.0;
        f.state.w = 8.0;
        f.cap_speed(2.0);
        assert!((f.velocity() - Vector2::new(1.2, 1.6)).norm() < 1e-12);
        let (major, minor, angle) = ellipse(&Matrix2::new(4.0, 0.0, 0.0, 1.0));
        assert!((major - 2.0).abs() < 1e-12 && (minor - 1.0).abs() < 1e-12 && angle.abs() < 1e-12);
        // Elongated along the diagonal.
        let (major, minor, angle) = ellipse(&Matrix2::new(2.5, 1.5, 1.5, 2.5));
        assert!((major - 2.0).abs() < 1e-12 && (minor - 1.0).abs() < 1e-12);
        assert!((angle - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }
}
