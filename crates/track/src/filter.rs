//! The constant-velocity Kalman filter of one track: state `[x, y, vx, vy]` on the ground in
//! the odometry frame, a white-acceleration process (the discrete Wiener process model of
//! Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to Tracking and Navigation",
//! 2001, section 6.2), and position measurements. Constant velocity is a strong model for
//! pedestrians over a few seconds (Schöller et al., "What the Constant Velocity Model Can
//! Teach Us About Pedestrian Motion Prediction", 2020).

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstantVelocity {
    pub state: Vector4<f64>,
    pub covariance: Matrix4<f64>,
    /// Spectral density of the white acceleration, m^2/s^3.
    pub acceleration_noise: f64,
}

const H: Matrix2x4<f64> = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);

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

    /// The innovation of a measurement and its covariance.
    fn innovation(&self, z: Vector2<f64>, r: Matrix2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        (z - H * self.state, H * self.covariance * H.transpose() + r)
    }

    /// Squared Mahalanobis distance of a measurement from the predicted position (infinite if
    /// the innovation covariance is singular).
    pub fn mahalanobis2(&self, z: Vector2<f64>, r: Matrix2<f64>) -> f64 {
        let (y, s) = self.innovation(z, r);
        s.try_inverse()
            .map_or(f64::INFINITY, |si| (y.transpose() * si * y)[(0, 0)])
    }

    /// Takes a position measurement in (Joseph form, which keeps the covariance symmetric and
    /// positive definite under rounding). A singular innovation covariance leaves it as is.
    pub fn update(&mut self, z: Vector2<f64>, r: Matrix2<f64>) {
        let (y, s) = self.innovation(z, r);
        let Some(si) = s.try_inverse() else {
            return;
        };
        let k = self.covariance * H.transpose() * si;
        self.state += k * y;
        let a = Matrix4::identity() - k * H;
        self.covariance = a * self.covariance * a.transpose() + k * r * k.transpose();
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
