//! Shipping trained models into the models folder, so that what ships is what was scored.
//!
//! Perception ([`ship_perception`]): the candidate is written as f16 into the models folder
//! and scored from that file, the shipped model is re-scored on the same frames in the same
//! run (not read from its manifest: the renderer may have changed since it shipped), and the
//! candidate replaces it only if it scores higher on the chosen metric. A shipped model gets a
//! manifest ([`wayguard_core::manifest`]) whose ledger gains the leg that trained it
//! ([`wayguard_vision::ledger`]).
//!
//! The forecaster ([`place_forecast`]) and the policy ([`place_policy`]) are placed in the
//! folder before they are scored, and the caller scores the placed files; their manifest
//! fields say what was placed.
use crate::report::EvalReport;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use wayguard_core::manifest::{self, Provenance};
use wayguard_core::run::RunDir;
use wayguard_vision::ledger::{self, Ledger};
use wayguard_vision::{Device, ModelConfig};

/// The file name of a shipped perception model inside its folder.
pub const PERCEPTION_FILE: &str = "perception.safetensors";

/// The metrics a candidate can be required to beat the shipped model on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShipMetric {
    /// Mean IoU over the 19 classes.
    Miou,
    /// Panoptic quality over every class.
    Pq,
}

impl ShipMetric {
    pub const ALL: [Self; 2] = [Self::Miou, Self::Pq];

    pub fn name(self) -> &'static str {
        match self {
            Self::Miou => "miou",
            Self::Pq => "pq",
        }
    }

    /// The report's score on this metric; a report with none (no classes scored) ranks below
    /// any score.
    pub fn of(self, report: &EvalReport) -> f64 {
        match self {
            Self::Miou => report.miou,
            Self::Pq => report.pq,
        }
        .unwrap_or(f64::NEG_INFINITY)
    }
}

impl std::str::FromStr for ShipMetric {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("`{s}` is not a ship metric (miou, pq)"))
    }
}

/// What to ship where, and what to record of it.
pub struct ShipRequest {
    /// The models folder (`models/perception`).
    pub dir: std::path::PathBuf,
    /// Ship only if the candidate beats the shipped model on this metric.
    pub only_if_better: Option<ShipMetric>,
    pub provenance: Provenance,
    /// The ledger row's note (what happened to the leg that its run directory does not say).
    pub leg_note: Option<String>,
    /// What the evaluation scored (data folder, split, size); the metrics are added.
    pub evaluation: serde_json::Value,
}

/// A scorer: a model file and what to call it in progress output, to its report, parameter
/// count and config.
pub type Scorer<'a> = dyn FnMut(&Path, &str) -> Result<(EvalReport, usize, ModelConfig)> + 'a;

/// How a ship ended. `old` is the shipped model's score on the metric, re-measured.
pub enum ShipOutcome {
    Shipped {
        report: EvalReport,
        beaten: Option<(ShipMetric, f64, f64)>,
    },
    /// The candidate did not beat the shipped model; the folder is unchanged.
    Kept {
        report: EvalReport,
        metric: ShipMetric,
        new: f64,
        old: f64,
    },
}

/// Scores `model` as a candidate for `request.dir` and ships it there unless the shipped model
/// scores at least as high (see the module doc).
pub fn ship_perception(
    model: &Path,
    request: &ShipRequest,
    device: &Device,
    score: &mut Scorer,
) -> Result<ShipOutcome> {
    let dir = &request.dir;
    let shipped = dir.join(PERCEPTION_FILE);
    let manifest_path = dir.join("manifest.json");
    let previous_manifest = manifest_path
        .exists()
        .then(|| manifest::read_json(&manifest_path))
        .transpose()?;
    let incumbent = match request.only_if_better {
        Some(metric) if shipped.exists() => {
            let (report, _, _) = score(&shipped, "shipped")?;
            Some((metric, metric.of(&report)))
        }
        _ => None,
    };
    let candidate = dir.join("perception.candidate.safetensors");
    let (net, config) = wayguard_vision::checkpoint::load(model, device)?;
    wayguard_vision::checkpoint::save(&net, &config, &candidate, true)?;
    let (report, params, config) = score(&candidate, "candidate")?;
    let mut beaten = None;
    if let Some((metric, old)) = incumbent {
        let new = metric.of(&report);
        if new <= old {
            std::fs::remove_file(&candidate)
                .with_context(|| format!("{}: cannot remove", candidate.display()))?;
            return Ok(ShipOutcome::Kept {
                report,
                metric,
                new,
                old,
            });
        }
        beaten = Some((metric, new, old));
    }
    std::fs::rename(&candidate, &shipped)
        .with_context(|| format!("{}: cannot move into place", shipped.display()))?;
    let mut evaluation = request.evaluation.clone();
    evaluation["metrics"] = serde_json::to_value(&report)?;
    let mut fields = serde_json::json!({
        "format": "wayguard-perception-model-1",
        "files": { "perception": PERCEPTION_FILE },
        "weights_dtype": "f16",
        "params": params,
        "config": config,
    });
    if let Some(run) = &request.provenance.run {
        let run = RunDir {
            root: wayguard_core::run::expand_home(run),
        };
        let mut ledger = match &previous_manifest {
            Some(m) => Ledger::of_manifest(m, &manifest_path)?,
            None => Ledger::default(),
        };
        let score = ledger::score_of(&evaluation, &manifest_path)?;
        let recipe = match &request.provenance.recipe {
            Some(r) => Some(
                std::fs::read_to_string(r)
                    .with_context(|| format!("{}: cannot read", r.display()))?,
            ),
            None => None,
        };
        let mut leg = ledger::leg_of_run(&run, score, recipe)?;
        leg.note = request.leg_note.clone();
        ledger.push(leg);
        fields["ledger"] = serde_json::to_value(&ledger)?;
    }
    manifest::write(dir, fields, evaluation, &request.provenance)?;
    Ok(ShipOutcome::Shipped { report, beaten })
}

/// The forecast models as placed in a models folder: the files that are then scored.
pub struct PlacedForecast {
    pub convgru: PathBuf,
    pub centroid_gru: Option<PathBuf>,
}

/// Writes the ConvGRU `convgru` (with its mask threshold set to `threshold` where one was
/// chosen) and the centroid-GRU baseline `centroid_gru`, if any, into `dir` as f16
/// (`forecast.safetensors`, `centroid_gru.safetensors`).
pub fn place_forecast(
    convgru: &Path,
    centroid_gru: Option<&Path>,
    threshold: Option<f64>,
    dir: &Path,
    device: &wayguard_forecast::Device,
) -> Result<PlacedForecast> {
    let (net, mut config) = wayguard_forecast::checkpoint::load(convgru, device)?;
    if let Some(t) = threshold {
        config.threshold = t;
    }
    let placed = dir.join("forecast.safetensors");
    wayguard_forecast::checkpoint::save(&net, &config, &placed, true)?;
    let centroid_gru = match centroid_gru {
        Some(c) => {
            let out = dir.join("centroid_gru.safetensors");
            wayguard_forecast::centroid_gru::CentroidGru::load(c, device)?.save(&out, true)?;
            Some(out)
        }
        None => None,
    };
    Ok(PlacedForecast {
        convgru: placed,
        centroid_gru,
    })
}

/// The forecast manifest's own fields: format, files and the ConvGRU's config as placed.
pub fn forecast_fields(placed: &PlacedForecast) -> Result<serde_json::Value> {
    Ok(serde_json::json!({
        "format": "wayguard-forecast-model-1",
        "files": {
            "forecast": "forecast.safetensors",
            "centroid_gru": placed.centroid_gru.as_ref().map(|_| "centroid_gru.safetensors"),
        },
        "weights_dtype": "f16",
        "config": wayguard_forecast::checkpoint::read_config(&placed.convgru)?,
    }))
}

/// Copies the policy file `model` into `dir` (`policy.safetensors`, f32 with its meta) and
/// returns the placed file and the policy manifest's own fields; with the run directory it
/// was trained in (`run`), the command that trained it (the run's `command.txt`) is recorded.
pub fn place_policy(
    model: &Path,
    dir: &Path,
    run: Option<&Path>,
) -> Result<(PathBuf, serde_json::Value)> {
    let meta = wayguard_rl::policy::read_meta(model)?;
    let placed = dir.join("policy.safetensors");
    std::fs::copy(model, &placed)
        .with_context(|| format!("{} -> {}: cannot copy", model.display(), placed.display()))?;
    let mut fields = serde_json::json!({
        "format": "safetensors, f32, with the policy meta in the header (key wayguard.policy)",
        "files": ["policy.safetensors"],
        "policy": meta,
        "shipped_from": model.display().to_string(),
    });
    if let Some(run) = run {
        let command = wayguard_core::run::expand_home(run).join("command.txt");
        if let Ok(text) = std::fs::read_to_string(&command) {
            fields["training_command"] = text.trim().into();
        }
    }
    Ok((placed, fields))
}
