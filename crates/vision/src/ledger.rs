//! The training ledger of a shipped perception model: every training leg that made it, in
//! order, with what it cost and what it scored, and the running totals.
//!
//! The network is trained in legs: each starts from the shipped weights (`init`), trains as long
//! as a machine is available, and is shipped only if it scores better on the held-out set than
//! the model it started from. A leg restarts the learning-rate schedule (warm-up, then decay)
//! from the config: a warm restart, as in SGDR (Loshchilov & Hutter 2017), which the ledger
//! records per leg. The manifest (`models/perception/manifest.json`) carries the ledger under
//! `ledger`; a manifest written before ledgers existed gets its one run reconstructed as leg 1.

use wayguard_core::run::{CheckpointState, RunInfo};

use crate::train::{ResolutionStage, TrainConfig};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What a leg scored on the held-out set, by `eval perception` on the shipped (f16) file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LegScore {
    /// The held-out folder as it was named.
    pub data: String,
    pub images: u64,
    /// `None` where the report had no score (no class scored).
    pub miou: Option<f64>,
    pub pq: Option<f64>,
    pub pq_things: Option<f64>,
}

/// One training leg.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Leg {
    /// 1-based position in the ledger.
    pub leg: usize,
    /// Optimiser steps of this leg.
    pub steps: u64,
    pub batch_size: usize,
    /// steps * batch_size.
    pub frames_seen: u64,
    /// The resolution schedule (height x width from a step on).
    pub resolution: Vec<ResolutionStage>,
    /// Training wall time of this leg in seconds (validation included, data generation not).
    pub wall_s: f64,
    /// The commit the leg trained at (`-dirty` when the tree had changes).
    pub commit: String,
    pub seed: u64,
    /// The model file the leg started from; `None` for a leg from scratch or from ImageNet.
    pub init: Option<String>,
    /// The learning-rate schedule of the leg, restarted at its start.
    pub schedule: String,
    pub started_unix_s: u64,
    /// The commands that rendered the leg's training and held-out frames.
    pub data_recipe: Option<String>,
    /// The training config file of the leg, as it was.
    pub training_config: String,
    pub score: LegScore,
    /// How the row was made, when it was not written at shipping time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// Sums over every leg.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Totals {
    pub legs: usize,
    pub steps: u64,
    pub frames_seen: u64,
    pub wall_s: f64,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Ledger {
    pub legs: Vec<Leg>,
    pub totals: Totals,
}

#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct LedgerError {
    pub path: String,
    pub message: String,
}

fn field<'a>(
    manifest: &'a serde_json::Value,
    path: &Path,
    pointer: &str,
) -> Result<&'a serde_json::Value, LedgerError> {
    manifest.pointer(pointer).ok_or_else(|| LedgerError {
        path: path.display().to_string(),
        message: format!("field `{}` is missing", pointer.trim_start_matches('/')),
    })
}

fn number(manifest: &serde_json::Value, path: &Path, pointer: &str) -> Result<f64, LedgerError> {
    field(manifest, path, pointer)?
        .as_f64()
        .ok_or_else(|| LedgerError {
            path: path.display().to_string(),
            message: format!(
                "field `{}` is not a number",
                pointer.trim_start_matches('/')
            ),
        })
}

fn score(
    value: &serde_json::Value,
    path: &Path,
    pointer: &str,
) -> Result<Option<f64>, LedgerError> {
    let v = field(value, path, pointer)?;
    if v.is_null() {
        return Ok(None);
    }
    number(value, path, pointer).map(Some)
}

/// The held-out score in an `eval perception` report (the manifest's `evaluation`).
pub fn score_of(evaluation: &serde_json::Value, path: &Path) -> Result<LegScore, LedgerError> {
    Ok(LegScore {
        data: field(evaluation, path, "/data")?
            .as_str()
            .unwrap_or_default()
            .to_owned(),
        images: number(evaluation, path, "/metrics/images")? as u64,
        miou: score(evaluation, path, "/metrics/miou")?,
        pq: score(evaluation, path, "/metrics/pq")?,
        pq_things: score(evaluation, path, "/metrics/things/pq")?,
    })
}

fn schedule_of(config: &TrainConfig) -> String {
    let o = &config.optim;
    format!(
        "AdamW lr {:e}, {} warm-up steps, {:?} decay to 0 over {} steps (restarted at the leg's start)",
        o.lr, o.warmup_steps, o.decay, o.steps
    )
    .replace("Poly", "poly 0.9")
    .replace("Cosine", "cosine")
}

impl Ledger {
    /// The ledger of a manifest: its `ledger` field, or for a manifest written before ledgers,
    /// its one training run as leg 1 (from `run`, `checkpoint_state`, `training_config` and
    /// `evaluation`).
    pub fn of_manifest(manifest: &serde_json::Value, path: &Path) -> Result<Self, LedgerError> {
        if let Some(ledger) = manifest.get("ledger") {
            return serde_json::from_value(ledger.clone()).map_err(|e| LedgerError {
                path: path.display().to_string(),
                message: format!("field `ledger`: {e}"),
            });
        }
        let text = field(manifest, path, "/training_config")?
            .as_str()
            .unwrap_or_default();
        let config = TrainConfig::from_toml(path, text).map_err(|e| LedgerError {
            path: path.display().to_string(),
            message: format!("field `training_config`: {e}"),
        })?;
        let steps = number(manifest, path, "/checkpoint_state/step")? as u64;
        let mut ledger = Ledger::default();
        ledger.push(Leg {
            leg: 1,
            steps,
            batch_size: config.optim.batch_size,
            frames_seen: steps * config.optim.batch_size as u64,
            resolution: config.resolution.clone(),
            wall_s: number(manifest, path, "/checkpoint_state/wall_s")?,
            commit: field(manifest, path, "/run/git_commit")?
                .as_str()
                .unwrap_or_default()
                .to_owned(),
            seed: number(manifest, path, "/run/seed")? as u64,
            init: config.init.as_ref().map(|p| p.display().to_string()),
            schedule: schedule_of(&config),
            started_unix_s: number(manifest, path, "/run/started_unix_s")? as u64,
            training_config: text.to_owned(),
            data_recipe: manifest
                .get("data_recipe")
                .and_then(|r| r.as_str())
                .map(str::to_owned),
            score: score_of(field(manifest, path, "/evaluation")?, path)?,
            note: Some(
                "reconstructed from the manifest's run fields (shipped before the ledger existed)"
                    .into(),
            ),
        });
        Ok(ledger)
    }

    /// The ledger as a Markdown table, one row per leg and a totals row.
    pub fn markdown(&self) -> String {
        let score = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.3}"));
        let hours = |s: f64| format!("{:.2}", s / 3600.0);
        let mut out = String::from(
            "| leg | steps | frames seen | resolution (from step: HxW) | wall h | commit | held-out mIoU | PQ | things PQ |\n\
             |---|---|---|---|---|---|---|---|---|\n",
        );
        for l in &self.legs {
            let resolution: Vec<String> = l
                .resolution
                .iter()
                .map(|r| {
                    let crop = match (r.crop_from, r.scale) {
                        (None, _) => String::new(),
                        (Some([h, w]), None) => format!(" crops of {h}x{w}"),
                        (Some([h, w]), Some([low, high])) => {
                            format!(" crops of {h}x{w} x{low}-{high}")
                        }
                    };
                    format!("{}: {}x{}{crop}", r.from_step, r.height, r.width)
                })
                .collect();
            out += &format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                l.leg,
                l.steps,
                l.frames_seen,
                resolution.join(", "),
                hours(l.wall_s),
                &l.commit[..l.commit.len().min(12)],
                score(l.score.miou),
                score(l.score.pq),
                score(l.score.pq_things),
            );
        }
        out += &format!(
            "| all {} | {} | {} | | {} | | | | |\n",
            self.totals.legs,
            self.totals.steps,
            self.totals.frames_seen,
            hours(self.totals.wall_s)
        );
        out
    }

    /// Appends a leg, numbering it and updating the totals.
    pub fn push(&mut self, mut leg: Leg) {
        leg.leg = self.legs.len() + 1;
        self.totals.legs += 1;
        self.totals.steps += leg.steps;
        self.totals.frames_seen += leg.frames_seen;
        self.totals.wall_s += leg.wall_s;
        self.legs.push(leg);
    }
}

/// The leg a run directory holds (its `config.toml`, `run.json` and checkpoint state), scored
/// by `score`, its frames made by `data_recipe`.
pub fn leg_of_run(
    run: &wayguard_core::run::RunDir,
    score: LegScore,
    data_recipe: Option<String>,
) -> Result<Leg, LedgerError> {
    let read = |p: &Path| {
        std::fs::read_to_string(p).map_err(|e| LedgerError {
            path: p.display().to_string(),
            message: format!("cannot read: {e}"),
        })
    };
    let parse = |p: &Path, text: &str| -> Result<serde_json::Value, LedgerError> {
        serde_json::from_str(text).map_err(|e| LedgerError {
            path: p.display().to_string(),
            message: format!("not JSON: {e}"),
        })
    };
    let config_path = run.root.join("config.toml");
    let training_config = read(&config_path)?;
    let config =
        TrainConfig::from_toml(&config_path, &training_config).map_err(|e| LedgerError {
            path: config_path.display().to_string(),
            message: e.to_string(),
        })?;
    let info_path = run.root.join("run.json");
    let info: RunInfo =
        serde_json::from_value(parse(&info_path, &read(&info_path)?)?).map_err(|e| {
            LedgerError {
                path: info_path.display().to_string(),
                message: e.to_string(),
            }
        })?;
    let state_path = run.checkpoint_state();
    let state: CheckpointState = serde_json::from_value(parse(&state_path, &read(&state_path)?)?)
        .map_err(|e| LedgerError {
        path: state_path.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(Leg {
        leg: 0,
        steps: state.step,
        batch_size: config.optim.batch_size,
        frames_seen: state.step * config.optim.batch_size as u64,
        resolution: config.resolution.clone(),
        wall_s: state.wall_s,
        commit: info.git_commit,
        seed: info.seed,
        init: config.init.as_ref().map(|p| p.display().to_string()),
        schedule: schedule_of(&config),
        started_unix_s: info.started_unix_s,
        data_recipe,
        training_config,
        score,
        note: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: &str = r#"
seed = 3
[data]
train = ["t"]
val = "v"
[optim]
steps = 1800
batch_size = 4
lr = 0.001
[[resolution]]
from_step = 0
height = 130
width = 256
"#;

    fn evaluation(miou: f64) -> serde_json::Value {
        serde_json::json!({
            "data": "val",
            "metrics": { "images": 500, "miou": miou, "pq": 0.3, "things": { "pq": 0.01 } }
        })
    }

    #[test]
    fn a_manifest_without_a_ledger_becomes_leg_one_and_legs_add_up() {
        let manifest = serde_json::json!({
            "training_config": CONFIG,
            "checkpoint_state": { "step": 1800, "wall_s": 6000.0 },
            "run": { "git_commit": "abc", "seed": 3, "started_unix_s": 7 },
            "evaluation": evaluation(0.39),
        });
        let mut ledger = Ledger::of_manifest(&manifest, Path::new("m.json")).unwrap();
        assert_eq!(ledger.legs.len(), 1);
        let first = &ledger.legs[0];
        assert_eq!((first.leg, first.steps, first.frames_seen), (1, 1800, 7200));
        assert_eq!((first.seed, first.score.miou), (3, Some(0.39)));
        assert!(first.note.is_some());
        let mut second = first.clone();
        second.steps = 1000;
        second.frames_seen = 4000;
        second.wall_s = 10.0;
        ledger.push(second);
        assert_eq!(ledger.legs[1].leg, 2);
        assert_eq!(ledger.totals.steps, 2800);
        assert_eq!(ledger.totals.frames_seen, 11200);
        assert_eq!(ledger.totals.wall_s, 6010.0);
        let table = ledger.markdown();
        assert_eq!(table.lines().count(), 5, "{table}");
        assert!(
            table.contains("| 2 | 1000 | 4000 | 0: 130x256 |"),
            "{table}"
        );
        assert!(table.contains("| all 2 | 2800 | 11200 |"), "{table}");
        // A manifest with a ledger gives it back as written.
        let again = serde_json::json!({ "ledger": ledger });
        assert_eq!(
            Ledger::of_manifest(&again, Path::new("m.json")).unwrap(),
            ledger
        );
    }

    #[test]
    fn a_run_directory_becomes_a_leg_with_its_config_and_cost() {
        let root = std::env::temp_dir().join(format!("wayguard-ledger-{}", std::process::id()));
        let run = wayguard_core::run::RunDir { root: root.clone() };
        std::fs::create_dir_all(root.join("checkpoint")).unwrap();
        let leg_config = format!("init = \"m.safetensors\"\n{CONFIG}");
        std::fs::write(root.join("config.toml"), &leg_config).unwrap();
        std::fs::write(
            root.join("run.json"),
            r#"{"seed": 3, "git_commit": "abc", "started_unix_s": 9, "config_file": "config.toml"}"#,
        )
        .unwrap();
        std::fs::write(
            run.checkpoint_state(),
            r#"{"step": 500, "wall_s": 90.0, "skipped_total": 0, "best_metric": 0.3}"#,
        )
        .unwrap();
        let score = score_of(&evaluation(0.41), Path::new("e.json")).unwrap();
        let leg = leg_of_run(&run, score, Some("gen".into())).unwrap();
        std::fs::remove_dir_all(&root).ok();
        assert_eq!((leg.steps, leg.frames_seen, leg.wall_s), (500, 2000, 90.0));
        assert_eq!(leg.init.as_deref(), Some("m.safetensors"));
        assert_eq!(leg.training_config, leg_config);
        assert_eq!(leg.data_recipe.as_deref(), Some("gen"));
        assert_eq!(leg.score.miou, Some(0.41));
        assert!(leg.schedule.contains("restarted"), "{}", leg.schedule);
    }

    #[test]
    fn a_missing_field_is_named() {
        let manifest = serde_json::json!({ "training_config": CONFIG });
        let err = Ledger::of_manifest(&manifest, Path::new("m.json")).unwrap_err();
        assert!(err.to_string().contains("m.json"), "{err}");
        assert!(err.to_string().contains("checkpoint_state/step"), "{err}");
    }
}
