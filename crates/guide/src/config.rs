//! The guide's configuration: `configs/guide.toml` (compiled in as the defaults) with a user
//! file merged over it, as the shield's configuration does. Every field is documented in
//! `configs/guide.toml`; unknown keys are rejected and every error names its file and field.

use crate::GuideError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The defaults, fully documented.
pub const BASE_CONFIG: &str = include_str!("../../../configs/guide.toml");

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuideConfig {
    pub cues: CueConfig,
    pub hazards: HazardConfig,
    pub watchdog: WatchdogConfig,
    pub audio: AudioConfig,
    pub pipeline: PipelineConfig,
    pub camera: MountConfig,
    /// The local world model: `configs/tracker.toml`, overridden under `[tracker]`.
    pub tracker: wayguard_track::TrackerConfig,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    pub budget_ms: f64,
    pub real_time: bool,
}

/// The head camera's mount for frames that carry none (recorded frames).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountConfig {
    pub height_m: f64,
    pub pitch_deg: f64,
    pub hfov_deg: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CueConfig {
    pub min_repeat_s: f64,
    pub urgent_repeat_s: f64,
    pub unavailable_repeat_s: f64,
    pub clear_hold_s: f64,
    pub signal_confirm_frames: u32,
    pub speech_words_per_s: f64,
    pub ahead_half_angle_deg: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HazardConfig {
    pub imminent_ttc_s: f64,
    pub imminent_distance_m: f64,
    pub far_ttc_s: f64,
    pub far_distance_m: f64,
    pub min_urgency: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogConfig {
    pub max_frame_gap_s: f64,
    pub dark_mean_luma: f32,
    pub bright_mean_luma: f32,
    pub max_clipped_fraction: f32,
    pub min_sharpness: f32,
    pub max_incoherent_fraction: f32,
    pub max_shear_gain: f32,
    pub max_filled_fraction: f32,
    pub max_comb_ratio: f32,
    pub max_repeat_gain: f32,
    pub min_confidence: f32,
    pub recovery_frames: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AudioConfig {
    pub sample_rate_hz: u32,
    pub frame_s: f64,
    pub gain: f32,
    pub tone_ms: f64,
    pub attack_ms: f64,
    pub decay_ms: f64,
    pub pitch_low_hz: f64,
    pub pitch_high_hz: f64,
    pub rate_low_hz: f64,
    pub rate_high_hz: f64,
    pub max_voices: usize,
    pub unavailable_notes_hz: Vec<f64>,
    pub unavailable_note_ms: f64,
    pub unavailable_period_s: f64,
}

impl AudioConfig {
    /// Samples (per channel) in one frame; whole by validation.
    pub fn frame_samples(&self) -> usize {
        (self.frame_s * self.sample_rate_hz as f64).round() as usize
    }
}

impl Default for GuideConfig {
    fn default() -> Self {
        Self::from_parts(None).expect("configs/guide.toml is valid (tested)")
    }
}

impl GuideConfig {
    /// The defaults with a user TOML file merged over them.
    pub fn load(overrides: Option<&Path>) -> Result<Self, GuideError> {
        match overrides {
            None => Self::from_parts(None),
            Some(path) => {
                let (origin, text) = config::read(path, "guide config")?;
                Self::from_parts(Some((&origin, &text)))
            }
        }
    }

    /// The defaults with overrides given as TOML text.
    pub fn with_text(overrides_toml: &str) -> Result<Self, GuideError> {
        Self::from_parts(Some(("overrides", overrides_toml)))
    }

    fn from_parts(user: Option<(&str, &str)>) -> Result<Self, GuideError> {
        let mut table = parse(BASE_CONFIG, "configs/guide.toml")?;
        table.insert(
            "tracker".into(),
            toml::Value::Table(parse(wayguard_track::BASE_CONFIG, "configs/tracker.toml")?),
        );
        let origin = match user {
            Some((origin, text)) => {
                merge(&mut table, &parse(text, origin)?);
                origin.to_owned()
            }
            None => "configs/guide.toml".to_owned(),
        };
        Ok(from_table(table, &origin, GuideConfig::validate)?)
    }

    /// Checks every range; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        let c = &self.cues;
        non_negative(c.min_repeat_s, "cues.min_repeat_s")?;
        non_negative(c.urgent_repeat_s, "cues.urgent_repeat_s")?;
        positive(c.unavailable_repeat_s, "cues.unavailable_repeat_s")?;
        non_negative(c.clear_hold_s, "cues.clear_hold_s")?;
        check(
            c.signal_confirm_frames >= 1,
            "cues.signal_confirm_frames",
            || "must be at least 1".into(),
        )?;
        positive(c.speech_words_per_s, "cues.speech_words_per_s")?;
        check(
            c.ahead_half_angle_deg.is_finite() && (0.0..=90.0).contains(&c.ahead_half_angle_deg),
            "cues.ahead_half_angle_deg",
            || format!("must lie in 0..=90 degrees, got {}", c.ahead_half_angle_deg),
        )?;
        let h = &self.hazards;
        non_negative(h.imminent_ttc_s, "hazards.imminent_ttc_s")?;
        non_negative(h.imminent_distance_m, "hazards.imminent_distance_m")?;
        positive(h.far_ttc_s, "hazards.far_ttc_s")?;
        positive(h.far_distance_m, "hazards.far_distance_m")?;
        check(
            (0.0..=1.0).contains(&h.min_urgency),
            "hazards.min_urgency",
            || format!("must lie in [0, 1], got {}", h.min_urgency),
        )?;
        let w = &self.watchdog;
        positive(w.max_frame_gap_s, "watchdog.max_frame_gap_s")?;
        unit(w.dark_mean_luma, "watchdog.dark_mean_luma")?;
        unit(w.bright_mean_luma, "watchdog.bright_mean_luma")?;
        check(
            w.dark_mean_luma < w.bright_mean_luma,
            "watchdog.bright_mean_luma",
            || format!("must exceed dark_mean_luma ({})", w.dark_mean_luma),
        )?;
        unit(w.max_clipped_fraction, "watchdog.max_clipped_fraction")?;
        non_negative(w.min_sharpness as f64, "watchdog.min_sharpness")?;
        unit(
            w.max_incoherent_fraction,
            "watchdog.max_incoherent_fraction",
        )?;
        unit(w.max_shear_gain, "watchdog.max_shear_gain")?;
        unit(w.max_filled_fraction, "watchdog.max_filled_fraction")?;
        positive(w.max_comb_ratio as f64, "watchdog.max_comb_ratio")?;
        unit(w.max_repeat_gain, "watchdog.max_repeat_gain")?;
        unit(w.min_confidence, "watchdog.min_confidence")?;
        check(w.recovery_frames >= 1, "watchdog.recovery_frames", || {
            "must be at least 1".into()
        })?;
        let a = &self.audio;
        check(
            (8000..=192_000).contains(&a.sample_rate_hz),
            "audio.sample_rate_hz",
            || format!("must lie in 8000..=192000, got {}", a.sample_rate_hz),
        )?;
        positive(a.frame_s, "audio.frame_s")?;
        let samples = a.frame_s * a.sample_rate_hz as f64;
        check(
            (samples - samples.round()).abs() < 1e-6 && samples.round() >= 1.0,
            "audio.frame_s",
            || {
                format!(
                    "frame_s x sample_rate_hz = {samples} must be a whole number of samples, so \
                     that the track lasts exactly frames x frame_s"
                )
            },
        )?;
        unit(a.gain, "audio.gain")?;
        positive(a.tone_ms, "audio.tone_ms")?;
        non_negative(a.attack_ms, "audio.attack_ms")?;
        non_negative(a.decay_ms, "audio.decay_ms")?;
        check(
            a.attack_ms + a.decay_ms <= a.tone_ms,
            "audio.decay_ms",
            || {
                format!(
                    "attack_ms + decay_ms must not exceed tone_ms ({})",
                    a.tone_ms
                )
            },
        )?;
        let nyquist = a.sample_rate_hz as f64 / 2.0;
        for (v, field) in [
            (a.pitch_low_hz, "audio.pitch_low_hz"),
            (a.pitch_high_hz, "audio.pitch_high_hz"),
        ] {
            check(v.is_finite() && v > 0.0 && v < nyquist, field, || {
                format!("must lie in (0, {nyquist}) Hz, got {v}")
            })?;
        }
        positive(a.rate_low_hz, "audio.rate_low_hz")?;
        positive(a.rate_high_hz, "audio.rate_high_hz")?;
        check((1..=8).contains(&a.max_voices), "audio.max_voices", || {
            format!("must lie in 1..=8, got {}", a.max_voices)
        })?;
        check(
            !a.unavailable_notes_hz.is_empty()
                && a.unavailable_notes_hz.len() <= 8
                && a.unavailable_notes_hz
                    .iter()
                    .all(|f| f.is_finite() && *f > 0.0 && *f < nyquist),
            "audio.unavailable_notes_hz",
            || format!("must be 1 to 8 pitches in (0, {nyquist}) Hz"),
        )?;
        check(
            a.unavailable_note_ms.is_finite()
                && a.unavailable_note_ms >= a.attack_ms + a.decay_ms
                && a.unavailable_note_ms > 0.0,
            "audio.unavailable_note_ms",
            || "must be > 0 and at least attack_ms + decay_ms".into(),
        )?;
        positive(a.unavailable_period_s, "audio.unavailable_period_s")?;
        positive(self.pipeline.budget_ms, "pipeline.budget_ms")?;
        // The simulator's ranges: the shield's ground projection is judged only there, and a
        // pitch of 89 degrees (a typo for -8.9?) would put every hazard in the wrong place.
        let m = &self.camera;
        let (height, pitch) = (CAMERA_HEIGHT_M, CAMERA_PITCH_DEG);
        check(height.contains(&m.height_m), "camera.height_m", || {
            format!(
                "must lie in [{}, {}] m (the simulator's range), got {}",
                height.start(),
                height.end(),
                m.height_m
            )
        })?;
        check(pitch.contains(&m.pitch_deg), "camera.pitch_deg", || {
            format!(
                "must lie in [{}, {}] degrees (the simulator's range; negative looks down), got {}",
                pitch.start(),
                pitch.end(),
                m.pitch_deg
            )
        })?;
        check(
            m.hfov_deg.is_finite() && m.hfov_deg > 0.0 && m.hfov_deg < 180.0,
            "camera.hfov_deg",
            || format!("must lie in (0, 180) degrees, got {}", m.hfov_deg),
        )?;
        self.tracker.validate()
    }
}

pub use wayguard_core::config::FieldError;
use wayguard_core::config::{
    self, check, from_table, merge, non_negative, positive, unit_interval,
};
use wayguard_sim::scenario::{CAMERA_HEIGHT_M, CAMERA_PITCH_DEG};

fn unit(v: f32, field: &str) -> Result<(), FieldError> {
    unit_interval(f64::from(v), field)
}

fn parse(text: &str, origin: &str) -> Result<toml::Table, GuideError> {
    Ok(config::parse_table(text, origin)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_load_and_bad_files_are_named_errors() {
        let c = GuideConfig::default();
        assert_eq!(c.watchdog.max_frame_gap_s, 0.3);
        assert_eq!(c.audio.frame_samples(), 1600);
        let e = GuideConfig::with_text("[watchdog]\nmax_gap = 1.0\n").unwrap_err();
        let s = e.to_string();
        assert!(s.contains("overrides") && s.contains("max_gap"), "{s}");
        let e = GuideConfig::with_text("[audio]\nframe_s = 0.00003\n").unwrap_err();
        assert!(e.to_string().contains("audio.frame_s"), "{e}");
        let e = GuideConfig::with_text("[cues]\nmin_repeat_s = \"soon\"\n").unwrap_err();
        assert!(e.to_string().contains("cues.min_repeat_s"), "{e}");
        let e = GuideConfig::with_text("[watchdog\n").unwrap_err();
        assert!(e.to_string().contains("syntax"), "{e}");
        let e = GuideConfig::with_text("[camera]\npitch_deg = 95.0\n").unwrap_err();
        assert!(e.to_string().contains("camera.pitch_deg"), "{e}");
        // Inside (-90, 90) but outside the simulator's [-60, 30]: refused too.
        let e = GuideConfig::with_text("[camera]\npitch_deg = 89.0\n").unwrap_err();
        assert!(
            e.to_string().contains("camera.pitch_deg") && e.to_string().contains("[-60, 30]"),
            "{e}"
        );
        let e = GuideConfig::with_text("[camera]\nheight_m = 4.0\n").unwrap_err();
        assert!(e.to_string().contains("camera.height_m"), "{e}");
        assert!(GuideConfig::with_text("[camera]\npitch_deg = -30.0\n").is_ok());
        let e = GuideConfig::with_text("[pipeline]\nlate = true\n").unwrap_err();
        assert!(e.to_string().contains("late"), "{e}");
        let ok = GuideConfig::with_text("[watchdog]\nrecovery_frames = 2\n").unwrap();
        assert_eq!(ok.watchdog.recovery_frames, 2);
    }
}
