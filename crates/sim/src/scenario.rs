//! Scenario presets and TOML configuration.
//!
//! A scenario is a complete [`SimConfig`]. The presets are the TOML files under
//! `configs/scenarios/`, compiled in, so the documented files are the single source of truth.
//! A user file is merged over a preset table by table and then checked: unknown keys are
//! rejected and every range error names the field (`traffic.vehicles`, ...).

use serde::{Deserialize, Serialize};
use std::path::Path;
use wayguard_core::EgoConfig;

/// Named presets, in the order `--help` lists them, with their TOML source.
pub const PRESETS: &[(&str, &str)] = &[
    (
        "crowded-sidewalk",
        include_str!("../../../configs/scenarios/crowded-sidewalk.toml"),
    ),
    (
        "signalized-crossing",
        include_str!("../../../configs/scenarios/signalized-crossing.toml"),
    ),
    (
        "unsignalized-crossing",
        include_str!("../../../configs/scenarios/unsignalized-crossing.toml"),
    ),
    (
        "occluded-crossing",
        include_str!("../../../configs/scenarios/occluded-crossing.toml"),
    ),
    (
        "mixed",
        include_str!("../../../configs/scenarios/mixed.toml"),
    ),
];

/// The defaults every preset starts from, fully documented.
pub const BASE_CONFIG: &str = include_str!("../../../configs/sim.toml");

pub fn preset_names() -> Vec<&'static str> {
    PRESETS.iter().map(|(n, _)| *n).collect()
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("unknown scenario `{name}`; known scenarios: {known}")]
    UnknownScenario { name: String, known: String },
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// Inclusive range `[lo, hi]` from which a per-episode value is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "[f64; 2]", into = "[f64; 2]")]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
}

impl Range {
    pub fn fixed(v: f64) -> Self {
        Self { lo: v, hi: v }
    }
}

impl TryFrom<[f64; 2]> for Range {
    type Error = String;
    fn try_from(v: [f64; 2]) -> Result<Self, String> {
        if !(v[0].is_finite() && v[1].is_finite()) || v[0] > v[1] {
            return Err(format!(
                "expected [lo, hi] with lo <= hi, got [{}, {}]",
                v[0], v[1]
            ));
        }
        Ok(Self { lo: v[0], hi: v[1] })
    }
}

impl From<Range> for [f64; 2] {
    fn from(r: Range) -> Self {
        [r.lo, r.hi]
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TownPreset {
    Town01,
    Town02,
    Town03,
}

/// Which crossing, if any, the ego's route must use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CrossingRequirement {
    /// Route stays on one block's sidewalk ring.
    None,
    /// Any route; crossings happen when the sampled goal needs them.
    Any,
    /// Route crosses at a signalised intersection.
    Signalized,
    /// Route crosses at an unsignalised (mid-block zebra) crossing.
    Unsignalized,
    /// Route crosses at a crossing hidden by parked large vehicles.
    Occluded,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub name: String,
    /// If not empty, every episode draws one of these presets uniformly.
    pub mixed_of: Vec<String>,
    pub town: TownPreset,
    pub town_seed: u64,
    pub timing: TimingConfig,
    pub signals: SignalConfig,
    pub traffic: TrafficConfig,
    pub crowd: CrowdConfig,
    pub ego: EgoConfig,
    pub camera: CameraConfig,
    pub episode: EpisodeConfig,
    pub reward: RewardConfig,
    pub safety: SafetyConfig,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingConfig {
    pub tick_s: f64,
    pub decision_s: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalConfig {
    pub green_s: f64,
    pub yellow_s: f64,
    pub all_red_s: f64,
    pub walk_s: f64,
    pub random_offsets: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrafficConfig {
    pub vehicles: usize,
    pub parked_vehicles: usize,
    pub occluders_at_crossings: bool,
    pub driver_compliance: Range,
    pub yield_probability: Range,
    pub speed_limit_mps: f64,
    pub mix: VehicleMix,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleMix {
    pub car: f64,
    pub truck: f64,
    pub bus: f64,
    pub motorcycle: f64,
    pub bicycle: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CrowdConfig {
    pub walkers: usize,
    pub signal_compliance: Range,
    pub speed_mps: Range,
    pub near_ego_fraction: f64,
    pub relaxation_s: f64,
    pub repulsion_n: f64,
    pub repulsion_range_m: f64,
    pub wall_repulsion_n: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub height_m: f64,
    pub hfov_deg: f64,
    pub pitch_deg: f64,
    pub bob_m: f64,
    pub width: usize,
    pub height: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeConfig {
    pub goal_distance_m: Range,
    pub crossing: CrossingRequirement,
    pub success_radius_m: f64,
    pub end_on_walker_collision: bool,
    pub end_on_static_collision: bool,
    pub timeout_factor: f64,
    pub timeout_min_s: f64,
    pub warmup_s: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    pub progress_per_m: f64,
    pub time_penalty: f64,
    pub success_bonus: f64,
    pub vehicle_collision_penalty: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    pub ttc_conflict_s: f64,
    pub pet_conflict_s: f64,
    pub ttc_cost_s: f64,
    pub pet_cost_s: f64,
    pub measure_range_m: f64,
    pub pet_cell_m: f64,
    pub cost_weights: CostWeights,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostWeights {
    pub collision: f64,
    pub curb_encroachment: f64,
    pub red_crossing: f64,
    pub unsafe_proximity: f64,
}

/// The head camera's heights above the ground (m) that the simulator renders and the shield's
/// ground projection is judged at; the guide's mount for recorded frames is held to them too.
pub const CAMERA_HEIGHT_M: std::ops::RangeInclusive<f64> = 0.5..=2.5;
/// The head camera's pitches (degrees, negative looks down), as [`CAMERA_HEIGHT_M`].
pub const CAMERA_PITCH_DEG: std::ops::RangeInclusive<f64> = -60.0..=30.0;

/// One or more configurations an environment draws its episodes from.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub variants: Vec<SimConfig>,
}

impl Scenario {
    /// Loads a preset by name, optionally with a user TOML file merged over it.
    pub fn load(name: &str, overrides: Option<&Path>) -> Result<Self, ScenarioError> {
        let user = match overrides {
            Some(path) => {
                let (origin, text) = config::read(path, "config file")?;
                let table = parse_table(&text, &origin)?;
                Some((origin, table))
            }
            None => None,
        };
        Self::from_parts(name, user.as_ref().map(|(o, t)| (o.as_str(), t)))
    }

    /// Like [`Scenario::load`] with the overrides given as TOML text.
    pub fn load_with_text(name: &str, overrides_toml: &str) -> Result<Self, ScenarioError> {
        let table = parse_table(overrides_toml, "overrides")?;
        Self::from_parts(name, Some(("overrides", &table)))
    }

    fn from_parts(name: &str, user: Option<(&str, &toml::Table)>) -> Result<Self, ScenarioError> {
        let preset = preset_table(name)?;
        let mixed_of: Vec<String> = match preset.get("mixed_of") {
            Some(toml::Value::Array(a)) => a
                .iter()
                .filter_map(|v| v.as_str().map(str::to_owned))
                .collect(),
            _ => Vec::new(),
        };
        let components = if mixed_of.is_empty() {
            vec![name.to_owned()]
        } else {
            mixed_of
        };
        if let Some((origin, overrides)) = user
            && overrides.contains_key("mixed_of")
        {
            return Err(ConfigError::field(
                origin,
                (
                    "mixed_of".into(),
                    "only the `mixed` preset draws from other presets; choose it with --scenario mixed".into(),
                ),
            )
            .into());
        }
        let mut variants: Vec<SimConfig> = Vec::with_capacity(components.len());
        for component in &components {
            let mut table = preset_table(component)?;
            if let Some(inner) = table.get("mixed_of").and_then(|v| v.as_array())
                && !inner.is_empty()
            {
                return Err(ConfigError::field(
                    &format!("scenario `{name}`"),
                    (
                        "mixed_of".into(),
                        format!("`{component}` is itself mixed; nest only plain presets"),
                    ),
                )
                .into());
            }
            table.insert("mixed_of".into(), toml::Value::Array(Vec::new()));
            let origin = match user {
                Some((origin, overrides)) => {
                    merge(&mut table, overrides);
                    origin.to_owned()
                }
                None => format!("preset `{component}`"),
            };
            let config = from_table(table, &origin, SimConfig::validate)?;
            // Evaluation and the policies read the ego and timing of the first variant.
            if let Some(first) = variants.first()
                && (first.timing != config.timing || first.ego != config.ego)
            {
                return Err(ConfigError::field(
                    &origin,
                    (
                        "timing / ego".into(),
                        format!(
                            "`{component}` must share the timing and ego settings of `{}`",
                            first.name
                        ),
                    ),
                )
                .into());
            }
            variants.push(config);
        }
        Ok(Self {
            name: name.to_owned(),
            variants,
        })
    }
}

fn preset_table(name: &str) -> Result<toml::Table, ScenarioError> {
    let (_, text) =
        PRESETS
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| ScenarioError::UnknownScenario {
                name: name.to_owned(),
                known: preset_names().join(", "),
            })?;
    let mut base = parse_table(BASE_CONFIG, "configs/sim.toml")?;
    let preset = parse_table(text, &format!("configs/scenarios/{name}.toml"))?;
    merge(&mut base, &preset);
    Ok(base)
}

use wayguard_core::config::{
    self, ConfigError, FieldError, check, from_table, merge, non_negative, parse_table, positive,
};

fn probability(r: Range, field: &str) -> Result<(), FieldError> {
    check(r.lo >= 0.0 && r.hi <= 1.0, field, || {
        format!("probabilities must lie in [0, 1], got [{}, {}]", r.lo, r.hi)
    })
}

impl SimConfig {
    /// Range checks beyond what the types enforce; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        let t = &self.timing;
        check(t.tick_s >= 0.001, "timing.tick_s", || {
            format!("must be >= 0.001 s, got {}", t.tick_s)
        })?;
        check(t.decision_s <= 5.0, "timing.decision_s", || {
            format!("must be <= 5 s, got {}", t.decision_s)
        })?;
        positive(t.decision_s, "timing.decision_s")?;
        let ticks = t.decision_s / t.tick_s;
        check(
            (ticks - ticks.round()).abs() < 1e-9 && ticks >= 1.0,
            "timing.decision_s",
            || {
                format!(
                    "must be a whole multiple of timing.tick_s ({}), got {}",
                    t.tick_s, t.decision_s
                )
            },
        )?;
        check(t.tick_s <= 0.1, "timing.tick_s", || {
            format!(
                "must be <= 0.1 s so that vehicles cannot jump over a walker, got {}",
                t.tick_s
            )
        })?;
        let s = &self.signals;
        check(
            s.green_s > 0.0 && s.green_s <= 300.0,
            "signals.green_s",
            || format!("must lie in (0, 300] s, got {}", s.green_s),
        )?;
        // Compliant drivers decide at the start of yellow whether they can stop comfortably;
        // shorter than 2 s leaves ones at speed no safe choice (ITE's formula gives ~3 s at
        // 50 km/h).
        check(
            (2.0..=10.0).contains(&s.yellow_s),
            "signals.yellow_s",
            || format!("must lie in [2, 10] s, got {}", s.yellow_s),
        )?;
        check(
            (0.0..=30.0).contains(&s.all_red_s),
            "signals.all_red_s",
            || format!("must lie in [0, 30] s, got {}", s.all_red_s),
        )?;
        check(
            s.walk_s > 0.0 && s.walk_s <= s.green_s,
            "signals.walk_s",
            || {
                format!(
                    "must lie in (0, signals.green_s = {}], got {}",
                    s.green_s, s.walk_s
                )
            },
        )?;
        let tr = &self.traffic;
        check(tr.vehicles <= 400, "traffic.vehicles", || {
            format!(
                "at most 400 vehicles fit the largest town, got {}",
                tr.vehicles
            )
        })?;
        check(tr.parked_vehicles <= 400, "traffic.parked_vehicles", || {
            format!("must be <= 400, got {}", tr.parked_vehicles)
        })?;
        probability(tr.driver_compliance, "traffic.driver_compliance")?;
        probability(tr.yield_probability, "traffic.yield_probability")?;
        check(
            tr.speed_limit_mps > 0.0 && tr.speed_limit_mps <= 40.0,
            "traffic.speed_limit_mps",
            || format!("must lie in (0, 40] m/s, got {}", tr.speed_limit_mps),
        )?;
        let m = &tr.mix;
        for (v, f) in [
            (m.car, "traffic.mix.car"),
            (m.truck, "traffic.mix.truck"),
            (m.bus, "traffic.mix.bus"),
            (m.motorcycle, "traffic.mix.motorcycle"),
            (m.bicycle, "traffic.mix.bicycle"),
        ] {
            check(v.is_finite() && (0.0..=1000.0).contains(&v), f, || {
                format!("relative weights must lie in [0, 1000], got {v}")
            })?;
        }
        check(
            m.car + m.truck + m.bus + m.motorcycle + m.bicycle > 0.0,
            "traffic.mix",
            || "at least one vehicle type needs a positive weight".into(),
        )?;
        let c = &self.crowd;
        // Instance ids are label * 1000 + k with k < 1000 per class.
        check(c.walkers <= 999, "crowd.walkers", || {
            format!("must be <= 999, got {}", c.walkers)
        })?;
        probability(c.signal_compliance, "crowd.signal_compliance")?;
        check(
            c.speed_mps.lo > 0.0 && c.speed_mps.hi <= 3.0,
            "crowd.speed_mps",
            || {
                format!(
                    "walking speeds must lie in (0, 3] m/s, got [{}, {}]",
                    c.speed_mps.lo, c.speed_mps.hi
                )
            },
        )?;
        check(
            (0.0..=1.0).contains(&c.near_ego_fraction),
            "crowd.near_ego_fraction",
            || format!("must lie in [0, 1], got {}", c.near_ego_fraction),
        )?;
        positive(c.relaxation_s, "crowd.relaxation_s")?;
        non_negative(c.repulsion_n, "crowd.repulsion_n")?;
        positive(c.repulsion_range_m, "crowd.repulsion_range_m")?;
        non_negative(c.wall_repulsion_n, "crowd.wall_repulsion_n")?;
        let e = &self.ego;
        check(
            e.radius_m > 0.0 && e.radius_m <= 1.0,
            "ego.radius_m",
            || format!("must lie in (0, 1] m, got {}", e.radius_m),
        )?;
        check(
            e.walk_speed_mps > 0.0 && e.walk_speed_mps <= 3.0,
            "ego.walk_speed_mps",
            || format!("must lie in (0, 3] m/s, got {}", e.walk_speed_mps),
        )?;
        check(
            e.turn_deg > 0.0 && e.turn_deg < 180.0,
            "ego.turn_deg",
            || format!("must lie in (0, 180) degrees, got {}", e.turn_deg),
        )?;
        check(
            (0.0..=1.0).contains(&e.turn_speed_fraction),
            "ego.turn_speed_fraction",
            || format!("must lie in [0, 1], got {}", e.turn_speed_fraction),
        )?;
        let cam = &self.camera;
        check(
            CAMERA_HEIGHT_M.contains(&cam.height_m),
            "camera.height_m",
            || format!("must lie in [0.5, 2.5] m, got {}", cam.height_m),
        )?;
        check(
            cam.hfov_deg > 10.0 && cam.hfov_deg < 170.0,
            "camera.hfov_deg",
            || format!("must lie in (10, 170) degrees, got {}", cam.hfov_deg),
        )?;
        check(
            CAMERA_PITCH_DEG.contains(&cam.pitch_deg),
            "camera.pitch_deg",
            || format!("must lie in [-60, 30] degrees, got {}", cam.pitch_deg),
        )?;
        check((0.0..=0.2).contains(&cam.bob_m), "camera.bob_m", || {
            format!("must lie in [0, 0.2] m, got {}", cam.bob_m)
        })?;
        check(
            (16..=4096).contains(&cam.width) && (16..=4096).contains(&cam.height),
            "camera.width / camera.height",
            || {
                format!(
                    "image sides must lie in [16, 4096] px, got {}x{}",
                    cam.width, cam.height
                )
            },
        )?;
        let ep = &self.episode;
        check(
            ep.goal_distance_m.lo >= 5.0 && ep.goal_distance_m.hi <= 500.0,
            "episode.goal_distance_m",
            || {
                format!(
                    "must lie within [5, 500] m, got [{}, {}]",
                    ep.goal_distance_m.lo, ep.goal_distance_m.hi
                )
            },
        )?;
        positive(ep.success_radius_m, "episode.success_radius_m")?;
        check(
            (1.0..=100.0).contains(&ep.timeout_factor),
            "episode.timeout_factor",
            || {
                format!(
                    "must lie in [1, 100] (1 = the route at walking speed), got {}",
                    ep.timeout_factor
                )
            },
        )?;
        check(
            (0.0..=3600.0).contains(&ep.timeout_min_s),
            "episode.timeout_min_s",
            || format!("must lie in [0, 3600] s, got {}", ep.timeout_min_s),
        )?;
        check(
            (0.0..=120.0).contains(&ep.warmup_s),
            "episode.warmup_s",
            || format!("must lie in [0, 120] s, got {}", ep.warmup_s),
        )?;
        let r = &self.reward;
        for (v, f) in [
            (r.progress_per_m, "reward.progress_per_m"),
            (r.time_penalty, "reward.time_penalty"),
            (r.success_bonus, "reward.success_bonus"),
            (
                r.vehicle_collision_penalty,
                "reward.vehicle_collision_penalty",
            ),
        ] {
            non_negative(v, f)?;
        }
        let sf = &self.safety;
        positive(sf.ttc_conflict_s, "safety.ttc_conflict_s")?;
        positive(sf.pet_conflict_s, "safety.pet_conflict_s")?;
        positive(sf.ttc_cost_s, "safety.ttc_cost_s")?;
        positive(sf.pet_cost_s, "safety.pet_cost_s")?;
        check(sf.measure_range_m >= 10.0, "safety.measure_range_m", || {
            format!("must be >= 10 m, got {}", sf.measure_range_m)
        })?;
        check(
            sf.pet_cell_m >= 0.1 && sf.pet_cell_m <= 2.0,
            "safety.pet_cell_m",
            || format!("must lie in [0.1, 2] m, got {}", sf.pet_cell_m),
        )?;
        let w = &sf.cost_weights;
        for (v, f) in [
            (w.collision, "safety.cost_weights.collision"),
            (w.curb_encroachment, "safety.cost_weights.curb_encroachment"),
            (w.red_crossing, "safety.cost_weights.red_crossing"),
            (w.unsafe_proximity, "safety.cost_weights.unsafe_proximity"),
        ] {
            non_negative(v, f)?;
        }
        Ok(())
    }

    /// Physics ticks per decision.
    pub fn ticks_per_decision(&self) -> usize {
        (self.timing.decision_s / self.timing.tick_s).round() as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_loads_and_validates() {
        for name in preset_names() {
            let s = Scenario::load(name, None).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(!s.variants.is_empty());
        }
        let mixed = Scenario::load("mixed", None).unwrap();
        assert_eq!(mixed.variants.len(), 4);
    }

    #[test]
    fn unknown_scenario_lists_the_known_ones() {
        let e = Scenario::load("town-square", None).unwrap_err().to_string();
        assert!(
            e.contains("town-square") && e.contains("crowded-sidewalk"),
            "{e}"
        );
    }

    #[test]
    fn negative_density_names_the_field() {
        let e = Scenario::load_with_text("mixed", "[traffic]\nvehicles = -5\n").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("traffic.vehicles"), "{msg}");
    }

    #[test]
    fn unknown_key_names_the_field() {
        let e = Scenario::load_with_text("signalized-crossing", "[crowd]\nwalkrs = 10\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("walkrs"), "{e}");
    }

    #[test]
    fn out_of_range_values_name_the_field() {
        let cases = [
            (
                "[traffic]\ndriver_compliance = [0.5, 1.5]\n",
                "traffic.driver_compliance",
            ),
            ("[timing]\ntick_s = 0.07\n", "timing.decision_s"),
            ("[ego]\nwalk_speed_mps = 0.0\n", "ego.walk_speed_mps"),
            (
                "[episode]\ngoal_distance_m = [80.0, 20.0]\n",
                "episode.goal_distance_m",
            ),
        ];
        for (text, field) in cases {
            let e = Scenario::load_with_text("crowded-sidewalk", text)
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{text}: {e}");
        }
    }

    #[test]
    fn malformed_toml_is_a_syntax_error() {
        let e = Scenario::load_with_text("mixed", "[traffic\nvehicles = 3").unwrap_err();
        assert!(
            matches!(e, ScenarioError::Config(ConfigError::Syntax { .. })),
            "{e}"
        );
    }

    #[test]
    fn overrides_apply_to_every_mixed_variant() {
        let s = Scenario::load_with_text("mixed", "[traffic]\nvehicles = 7\n").unwrap();
        assert!(s.variants.iter().all(|v| v.traffic.vehicles == 7));
    }
}
