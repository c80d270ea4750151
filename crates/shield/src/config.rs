//! The shield's configuration: `configs/shield.toml` (preset `tuned`, compiled in) and
//! `configs/shield-spec.toml` (preset `spec`, merged over it), with a user file merged over
//! either. Every field is documented in `configs/shield.toml`; unknown keys are rejected and
//! every range error names its field.

use crate::ShieldError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The defaults, fully documented.
pub const BASE_CONFIG: &str = include_str!("../../../configs/shield.toml");

/// Named presets and the TOML merged over the defaults for each.
pub const PRESETS: &[(&str, &str)] = &[
    ("tuned", ""),
    ("spec", include_str!("../../../configs/shield-spec.toml")),
];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    Argmax,
    Sample,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShieldConfig {
    pub selection: Selection,
    pub stages: Stages,
    pub thresholds: Thresholds,
    pub footprint: FootprintConfig,
    pub field: FieldConfig,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stages {
    pub uncertainty: bool,
    pub collision: bool,
    /// The crossing rule ([`crate::Stage::Signal`]).
    pub signal: bool,
    pub aggregate_risk: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thresholds {
    pub static_block: f32,
    pub static_release: f32,
    pub dynamic_block: f32,
    pub dynamic_release: f32,
    pub confidence: f32,
    pub aggregate_risk_m2: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FootprintConfig {
    pub d_safe_m: f64,
    pub person_clearance_m: f64,
    pub person_horizon_steps: usize,
    pub static_margin_m: f64,
    pub time_window_steps: usize,
    pub samples_per_step: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldConfig {
    pub cell_m: f64,
    pub back_m: f64,
    pub forward_m: f64,
    pub half_width_m: f64,
    pub obstacle_memory_m: f64,
    pub person_radius_m: f64,
    pub obstacle_radius_m: f64,
}

impl ShieldConfig {
    /// A preset by name (`tuned` or `spec`).
    pub fn preset(name: &str) -> Result<Self, ShieldError> {
        Self::from_parts(name, None)
    }

    /// A preset with a user TOML file merged over it.
    pub fn load(preset: &str, overrides: Option<&Path>) -> Result<Self, ShieldError> {
        match overrides {
            None => Self::preset(preset),
            Some(path) => {
                let (origin, text) = config::read(path, "shield config")?;
                Self::from_parts(preset, Some((&origin, &text)))
            }
        }
    }

    /// A preset with overrides given as TOML text.
    pub fn with_text(preset: &str, overrides_toml: &str) -> Result<Self, ShieldError> {
        Self::from_parts(preset, Some(("overrides", overrides_toml)))
    }

    fn from_parts(preset: &str, user: Option<(&str, &str)>) -> Result<Self, ShieldError> {
        let (_, preset_text) = PRESETS.iter().find(|(n, _)| *n == preset).ok_or_else(|| {
            ShieldError::UnknownPreset {
                name: preset.to_owned(),
                known: PRESETS
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            }
        })?;
        let mut table = parse(BASE_CONFIG, "configs/shield.toml")?;
        merge(
            &mut table,
            &parse(preset_text, &format!("preset `{preset}`"))?,
        );
        let origin = match user {
            Some((origin, text)) => {
                merge(&mut table, &parse(text, origin)?);
                origin.to_owned()
            }
            None => format!("preset `{preset}`"),
        };
        Ok(from_table(table, &origin, ShieldConfig::validate)?)
    }

    /// Checks every range; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        let t = &self.thresholds;
        probability(t.static_block, "thresholds.static_block")?;
        probability(t.static_release, "thresholds.static_release")?;
        probability(t.dynamic_block, "thresholds.dynamic_block")?;
        probability(t.dynamic_release, "thresholds.dynamic_release")?;
        probability(t.confidence, "thresholds.confidence")?;
        check(
            t.static_release <= t.static_block,
            "thresholds.static_release",
            || format!("must not exceed static_block ({})", t.static_block),
        )?;
        check(
            t.dynamic_release <= t.dynamic_block,
            "thresholds.dynamic_release",
            || format!("must not exceed dynamic_block ({})", t.dynamic_block),
        )?;
        non_negative(t.aggregate_risk_m2, "thresholds.aggregate_risk_m2")?;
        let f = &self.footprint;
        non_negative(f.d_safe_m, "footprint.d_safe_m")?;
        non_negative(f.person_clearance_m, "footprint.person_clearance_m")?;
        non_negative(f.static_margin_m, "footprint.static_margin_m")?;
        check(
            (1..=64).contains(&f.samples_per_step),
            "footprint.samples_per_step",
            || format!("must lie in 1..=64, got {}", f.samples_per_step),
        )?;
        check(
            (1..=64).contains(&f.person_horizon_steps),
            "footprint.person_horizon_steps",
            || format!("must lie in 1..=64, got {}", f.person_horizon_steps),
        )?;
        check(
            f.time_window_steps <= 64,
            "footprint.time_window_steps",
            || format!("must be at most 64, got {}", f.time_window_steps),
        )?;
        let g = &self.field;
        check(
            g.cell_m.is_finite() && (0.01..=1.0).contains(&g.cell_m),
            "field.cell_m",
            || format!("must lie in 0.01..=1.0 m, got {}", g.cell_m),
        )?;
        non_negative(g.back_m, "field.back_m")?;
        positive(g.forward_m, "field.forward_m")?;
        positive(g.half_width_m, "field.half_width_m")?;
        non_negative(g.obstacle_memory_m, "field.obstacle_memory_m")?;
        check(
            0.0 < g.person_radius_m && g.person_radius_m <= 1.0,
            "field.person_radius_m",
            || format!("must lie in (0, 1] m, got {}", g.person_radius_m),
        )?;
        check(
            0.0 < g.obstacle_radius_m && g.obstacle_radius_m <= 1.0,
            "field.obstacle_radius_m",
            || format!("must lie in (0, 1] m, got {}", g.obstacle_radius_m),
        )?;
        let cells = ((g.back_m + g.forward_m) / g.cell_m) * (2.0 * g.half_width_m / g.cell_m);
        check(cells <= 4.0e6, "field", || {
            format!("{cells:.0} cells is more than 4 million; use larger cells or a smaller field")
        })?;
        Ok(())
    }
}

use wayguard_core::config::{
    self, FieldError, check, from_table, merge, non_negative, positive, unit_interval,
};

/// A probability threshold.
fn probability(v: f32, field: &str) -> Result<(), FieldError> {
    unit_interval(f64::from(v), field)
}

fn parse(text: &str, origin: &str) -> Result<toml::Table, ShieldError> {
    Ok(config::parse_table(text, origin)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_load_with_the_design_thresholds() {
        let tuned = ShieldConfig::preset("tuned").unwrap();
        assert_eq!(
            (
                tuned.thresholds.static_block,
                tuned.thresholds.dynamic_block
            ),
            (0.2, 0.6)
        );
        let spec = ShieldConfig::preset("spec").unwrap();
        assert_eq!(
            (spec.thresholds.static_block, spec.thresholds.dynamic_block),
            (0.1, 0.5)
        );
        assert_eq!(spec.footprint, tuned.footprint);
    }

    #[test]
    fn bad_files_are_named_errors() {
        let e = ShieldConfig::with_text("tuned", "[thresholds]\nstatic_blok = 0.3\n").unwrap_err();
        assert!(e.to_string().contains("static_blok"), "{e}");
        let e =
            ShieldConfig::with_text("tuned", "[thresholds]\ndynamic_release = 0.9\n").unwrap_err();
        assert!(e.to_string().contains("thresholds.dynamic_release"), "{e}");
        let e = ShieldConfig::with_text("tuned", "selection = \"greedy\"\n").unwrap_err();
        assert!(e.to_string().contains("selection"), "{e}");
        let e = ShieldConfig::with_text("tuned", "[field\n").unwrap_err();
        assert!(e.to_string().contains("syntax"), "{e}");
        assert!(ShieldConfig::preset("loose").is_err());
        let ok = ShieldConfig::with_text("spec", "[stages]\naggregate_risk = false\n").unwrap();
        assert!(!ok.stages.aggregate_risk && ok.thresholds.static_block == 0.1);
    }
}
