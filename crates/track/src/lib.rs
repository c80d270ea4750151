//! wayguard-track: the local world model. Road users seen by the head camera become
//! measurements on the ground plane ([`measure`]), the person's own motion is integrated into
//! a world-fixed odometry frame ([`odometry`]), each road user is followed by a Kalman filter
//! ([`filter`]) with a global assignment of measurements to tracks ([`tracker`]), and the
//! tracks' predicted places over the next seconds go to the shield as ground-plane discs
//! ([`wayguard_shield::GroundThing`]) beside the image forecast. Tracks outlive the frame:
//! a person who walked out of the 90 degree view a second ago is still beside the person.
//!
//! It owns the measurement model, the odometry integration and its simulated noise, the
//! filter, the association and the track lifecycle, and the forecast's discs. It depends on
//! `wayguard-core` (geometry, poses, the camera model), `wayguard-shield` (the camera projection and the danger
//! classes it forecasts into) and `wayguard-vision` (the panoptic frame it measures), and on
//! no deep-learning code of its own; it reads no clock: every update is given its time.
//!
//! People move on constant velocity; vehicles start on it and move to constant turn rate
//! and velocity once their heading is known ([`filter`]). What it does not do yet: the
//! navigation map's lanes give vehicles no prior.

pub mod filter;
pub mod measure;
pub mod odometry;
pub mod tracker;

/// The simulator's head camera at the forecast size, for the unit tests.
#[cfg(test)]
pub(crate) fn test_projector() -> wayguard_shield::GroundProjector {
    wayguard_shield::GroundProjector::new(&wayguard_shield::CameraMount {
        intrinsics: wayguard_core::camera::Intrinsics::from_fov(
            128,
            64,
            std::f64::consts::FRAC_PI_2,
        ),
        height_m: 1.6,
        pitch_rad: (-5.0f64).to_radians(),
        yaw_rad: 0.0,
    })
    .unwrap()
}

pub use measure::{Measurement, measurements};
pub use tracker::{GroundTracker, Track};

use serde::{Deserialize, Serialize};
use wayguard_core::config::{FieldError, check, non_negative, positive, unit_interval};

/// The defaults, fully documented.
pub const BASE_CONFIG: &str = include_str!("../../../configs/tracker.toml");

/// The tracker's configuration (`configs/tracker.toml`, the guide's `[tracker]` table).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    pub enabled: bool,
    pub gate_chi2: f64,
    pub confirm_hits: u32,
    pub max_misses_in_view: u32,
    pub view_range_m: f64,
    pub max_gap_s: f64,
    pub person: ClassModel,
    pub vehicle: ClassModel,
    pub vehicle_turn: TurnModel,
    pub measurement: MeasurementConfig,
    pub footprint: FootprintConfig,
    pub odometry: OdometryNoise,
}

/// When and how a vehicle track moves to the constant turn rate and velocity model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TurnModel {
    pub enabled: bool,
    pub from_hits: u32,
    pub from_speed_m_s: f64,
    pub yaw_rate_sigma_rad_s: f64,
    pub yaw_acceleration_noise: f64,
    pub max_yaw_rate_rad_s: f64,
}

/// How one class moves and is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassModel {
    pub body_radius_m: f64,
    pub half_length_m: f64,
    pub acceleration_noise: f64,
    pub birth_speed_sigma_m_s: f64,
    pub max_speed_m_s: f64,
    pub memory_s: f64,
    pub seen_probability: f64,
    pub half_life_s: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementConfig {
    pub min_pixels_512x260: f64,
    pub max_range_m: f64,
    pub range_sigma_m: f64,
    pub range_sigma_fraction: f64,
    pub cross_sigma_m: f64,
    pub cross_sigma_px: f64,
    pub cut_off_range_sigma_fraction: f64,
    pub person_radius_m: f64,
    pub vehicle_half_width_m: f64,
    pub cut_off_vehicles: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FootprintConfig {
    pub spread_sigmas: f64,
    pub max_spread_m: f64,
    pub vehicle_heading_speed_m_s: f64,
}

/// Noise added to exact (simulated) motion between frames.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OdometryNoise {
    pub translation_sigma_fraction: f64,
    pub heading_sigma_rad: f64,
    pub heading_drift_rad_s: f64,
}

impl OdometryNoise {
    /// No noise: the motion as given.
    pub fn exact() -> Self {
        Self {
            translation_sigma_fraction: 0.0,
            heading_sigma_rad: 0.0,
            heading_drift_rad_s: 0.0,
        }
    }
}

impl Default for TrackerConfig {
    fn default() -> Self {
        let c: Self = toml::from_str(BASE_CONFIG).expect("configs/tracker.toml parses (tested)");
        c.validate()
            .expect("configs/tracker.toml is valid (tested)");
        c
    }
}

impl Default for MeasurementConfig {
    fn default() -> Self {
        TrackerConfig::default().measurement
    }
}

impl TrackerConfig {
    /// Checks every range; the error names the field (under `tracker.`).
    pub fn validate(&self) -> Result<(), FieldError> {
        positive(self.gate_chi2, "tracker.gate_chi2")?;
        check(self.confirm_hits >= 1, "tracker.confirm_hits", || {
            "must be at least 1".into()
        })?;
        positive(self.view_range_m, "tracker.view_range_m")?;
        positive(self.max_gap_s, "tracker.max_gap_s")?;
        for (name, m) in [("person", &self.person), ("vehicle", &self.vehicle)] {
            let f = |s: &str| format!("tracker.{name}.{s}");
            positive(m.body_radius_m, &f("body_radius_m"))?;
            positive(m.half_length_m, &f("half_length_m"))?;
            non_negative(m.acceleration_noise, &f("acceleration_noise"))?;
            non_negative(m.birth_speed_sigma_m_s, &f("birth_speed_sigma_m_s"))?;
            positive(m.max_speed_m_s, &f("max_speed_m_s"))?;
            non_negative(m.memory_s, &f("memory_s"))?;
            unit_interval(m.seen_probability, &f("seen_probability"))?;
            positive(m.half_life_s, &f("half_life_s"))?;
        }
        let turn = &self.vehicle_turn;
        check(
            turn.from_hits >= 2,
            "tracker.vehicle_turn.from_hits",
            || "must be at least 2 (one place gives no heading)".into(),
        )?;
        positive(turn.from_speed_m_s, "tracker.vehicle_turn.from_speed_m_s")?;
        non_negative(
            turn.yaw_rate_sigma_rad_s,
            "tracker.vehicle_turn.yaw_rate_sigma_rad_s",
        )?;
        non_negative(
            turn.yaw_acceleration_noise,
            "tracker.vehicle_turn.yaw_acceleration_noise",
        )?;
        positive(
            turn.max_yaw_rate_rad_s,
            "tracker.vehicle_turn.max_yaw_rate_rad_s",
        )?;
        let m = &self.measurement;
        non_negative(
            m.min_pixels_512x260,
            "tracker.measurement.min_pixels_512x260",
        )?;
        positive(m.max_range_m, "tracker.measurement.max_range_m")?;
        positive(m.range_sigma_m, "tracker.measurement.range_sigma_m")?;
        non_negative(
            m.range_sigma_fraction,
            "tracker.measurement.range_sigma_fraction",
        )?;
        positive(m.cross_sigma_m, "tracker.measurement.cross_sigma_m")?;
        non_negative(m.cross_sigma_px, "tracker.measurement.cross_sigma_px")?;
        non_negative(
            m.cut_off_range_sigma_fraction,
            "tracker.measurement.cut_off_range_sigma_fraction",
        )?;
        positive(m.person_radius_m, "tracker.measurement.person_radius_m")?;
        non_negative(
            m.vehicle_half_width_m,
            "tracker.measurement.vehicle_half_width_m",
        )?;
        let fp = &self.footprint;
        non_negative(fp.spread_sigmas, "tracker.footprint.spread_sigmas")?;
        non_negative(fp.max_spread_m, "tracker.footprint.max_spread_m")?;
        non_negative(
            fp.vehicle_heading_speed_m_s,
            "tracker.footprint.vehicle_heading_speed_m_s",
        )?;
        let o = &self.odometry;
        non_negative(
            o.translation_sigma_fraction,
            "tracker.odometry.translation_sigma_fraction",
        )?;
        non_negative(o.heading_sigma_rad, "tracker.odometry.heading_sigma_rad")?;
        non_negative(
            o.heading_drift_rad_s,
            "tracker.odometry.heading_drift_rad_s",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_config_parses_validates_and_rejects_unknown_fields() {
        let c = TrackerConfig::default();
        assert!(c.enabled);
        let bad = BASE_CONFIG.replace("gate_chi2 = 9.21", "gate_chi2 = 9.21\ngait = 1");
        assert!(toml::from_str::<TrackerConfig>(&bad).is_err());
        let mut c2 = c;
        c2.person.seen_probability = 1.5;
        assert_eq!(
            c2.validate().unwrap_err().0,
            "tracker.person.seen_probability"
        );
    }
}
