//! `wayguard eval suite`: every table of the report in one command, on the held-out seed (1)
//! that no training run draws from, written as `results.json` ([`results`]: a versioned
//! schema, every figure with its interval and n) and `report.md` with its charts. Each section
//! calls the library function behind one `wayguard eval` / `bench` command and names that
//! command, so a section's numbers can be reproduced alone:
//!
//! | section | command |
//! |---|---|
//! | `perception` | `eval perception` on the held-out frames, and the ledger's learning curve |
//! | `world-model` | `eval tracker`: MOTA, displacement against holding still, danger answers |
//! | `policies` | `eval ablation`: table 5.7, each policy with and without the shield |
//! | `policy-privileged` | `eval policy --shield gt`: table 5.4, privileged observation |
//! | `policy-learned` | `eval policy --obs learned --shield pipeline`: table 5.4, the deployed pipeline |
//! | `latency` | `bench guide`: the pipeline's per-stage latency |
//! | `demo` | `demo --obs learned`: a strip of the deployed system's annotated frames, the map |
//!
//! What it does not run: the ConvGRU forecaster's table 5.3 (`eval forecast`), which needs a
//! shipped forecaster (`models/forecast/`; the deployed forecast is copy-last with the world
//! model, which `world-model` measures).

pub mod results;

use crate::chart::{Bar, Point, draw_bars, draw_scatter};
use crate::plot::{Series, SeriesPanel, draw_series};
use crate::policy_eval::{Execution, PolicyReport, evaluate, trained_lambda};
use crate::report::EvalReport;
use crate::rollout::{PolicySource, RolloutSummary};
use crate::stats::{MeanCi, Z95, wilson_interval};
use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use results::{Better, Figure, Reference, Section, SuiteResults};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use wayguard_core::run::expand_home;
use wayguard_guide::GuideConfig;
use wayguard_guide::assemble::{CAMERA_HEIGHT, CAMERA_WIDTH};
use wayguard_guide::assemble::{LiveStages, PerceptionChoice};
use wayguard_shield::ShieldConfig;
use wayguard_sim::Scenario;
use wayguard_vision::onnx_runtime::Runtime;

/// The sections in the order they run.
pub const SECTIONS: [&str; 7] = [
    "perception",
    "world-model",
    "policies",
    "policy-privileged",
    "policy-learned",
    "latency",
    "demo",
];

/// `configs/suite.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuiteConfig {
    /// Scenario of every closed-loop section.
    pub scenario: String,
    /// Evaluation seed: episode e uses derive_seed(seed, 0, e); no training run draws it.
    pub seed: u64,
    /// Held-out perception folder (Cityscapes layout), rendered by the fixed recipe of
    /// [`heldout_spec`] where it does not hold those frames.
    pub perception_data: PathBuf,
    /// Shield preset for every shielded row.
    pub shield_preset: String,
    /// Scenario of the latency section (`bench guide`'s default).
    pub latency_scenario: String,
    /// Scenario of the demo section (`demo`'s default).
    pub demo_scenario: String,
    /// Episode cost above which an episode violates the constraint (the policy's training
    /// cost limit).
    pub cost_limit: f64,
    /// The policies of table 5.7, each with and without the shield.
    pub variant: Vec<Variant>,
    pub full: Profile,
    pub quick: Profile,
}

/// One policy of table 5.7: a baseline name or a policy file (a leading `~/` is the home
/// directory; `{models}` is the models folder). A file that does not exist is reported as
/// absent, not run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    pub name: String,
    pub policy: String,
    /// The reference thesis' table 5.7 row this variant corresponds to, if any.
    #[serde(default)]
    pub reference: Option<TableRow57>,
}

/// A row of the reference's table 5.7 (CARLA, 100 episodes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableRow57 {
    pub success_pct: f64,
    pub collisions_per_episode: f64,
    /// Whether the row is the policy deployed with the shield.
    pub shield: bool,
}

/// How much each section runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub perception_frames: usize,
    pub bootstrap_replicates: usize,
    pub tracker_episodes: usize,
    pub ablation_episodes: usize,
    pub privileged_episodes: usize,
    pub learned_episodes: usize,
    pub latency_frames: usize,
    /// Decisions of the demo episode at most.
    pub demo_decisions: usize,
}

impl SuiteConfig {
    /// Reads and checks a suite config; errors name the file and the field.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let config: Self = wayguard_core::config::deserialize(&text)
            .map_err(|m| anyhow::anyhow!("{}: {m}", path.display()))?;
        for (name, p) in [("full", &config.full), ("quick", &config.quick)] {
            if p.perception_frames == 0
                || p.tracker_episodes == 0
                || p.ablation_episodes == 0
                || p.privileged_episodes == 0
                || p.learned_episodes == 0
                || p.latency_frames == 0
                || p.demo_decisions == 0
            {
                bail!(
                    "{}: [{name}]: every count must be at least 1",
                    path.display()
                );
            }
        }
        if !config.cost_limit.is_finite() {
            bail!("{}: cost_limit must be a finite number", path.display());
        }
        Ok(config)
    }
}

/// The fixed recipe of the held-out perception frames (`scripts/perception-data.sh`'s and
/// every training leg's validation set): 500 frames of `mixed`, episode seed base 1.
pub fn heldout_spec() -> Result<wayguard_datagen::dataset::GenSpec> {
    Ok(wayguard_datagen::dataset::GenSpec {
        scenario: Scenario::load("mixed", None)?,
        frames: 500,
        width: 512,
        height: 260,
        every: 10,
        per_sequence: 5,
        val_every: 1,
        seed: 1,
    })
}

/// What the CLI shows while the suite runs.
pub trait Progress: Sync {
    /// A section (or a part of one) begins with `total` units of work.
    fn start(&self, what: &str, total: u64);
    fn tick(&self);
}

/// One run of the suite.
pub struct SuiteJob<'a> {
    pub config: &'a SuiteConfig,
    /// "full" or "quick".
    pub profile: &'a str,
    /// The shipped models: perception/, policy/, ...
    pub models: &'a Path,
    /// Where results.json, report.md and the charts go.
    pub out: &'a Path,
    /// The perception engine of the deployed pipeline (learned table 5.4, latency).
    pub runtime: Runtime,
    /// Sections to run (all of [`SECTIONS`] when empty).
    pub only: &'a [String],
    /// The config as given (recorded in results.json).
    pub config_path: &'a Path,
}

/// Runs the suite, writes `results.json`, `report.md` and the charts into `job.out` (after
/// every section), and returns the results. The suite's `wall_s` is the sum of its sections'
/// (some perhaps from an earlier run), `run_wall_s` this run's.
pub fn run(job: &SuiteJob<'_>, progress: &dyn Progress) -> Result<SuiteResults> {
    for s in job.only {
        if !SECTIONS.contains(&s.as_str()) {
            bail!("section `{s}`: not one of {}", SECTIONS.join(", "));
        }
    }
    let profile = match job.profile {
        "full" => &job.config.full,
        "quick" => &job.config.quick,
        other => bail!("profile `{other}`: expected full or quick"),
    };
    std::fs::create_dir_all(job.out)
        .with_context(|| format!("{}: cannot create", job.out.display()))?;
    let started = Instant::now();
    let wanted = |s: &str| job.only.is_empty() || job.only.iter().any(|o| o == s);
    let ctx = Sections {
        job,
        profile,
        progress,
    };
    // A run of some sections keeps the other sections of an earlier run of the same profile
    // in the same folder (each names its commit); every finished section is written at once,
    // so an interrupted suite loses only the section it was in.
    let json = job.out.join("results.json");
    let earlier = if json.exists() && !job.only.is_empty() {
        let earlier = SuiteResults::read(&json).with_context(|| {
            format!(
                "--section adds to the results in {}; move the file away to start afresh",
                job.out.display()
            )
        })?;
        if earlier.profile != job.profile {
            bail!(
                "{}: holds a {} run; --section would mix it with {} sections",
                json.display(),
                earlier.profile,
                job.profile
            );
        }
        Some(earlier)
    } else {
        None
    };
    let mut results = match earlier {
        Some(earlier) => earlier,
        None => SuiteResults {
            schema: results::SCHEMA.into(),
            profile: job.profile.into(),
            commit: String::new(),
            wall_s: 0.0,
            run_wall_s: 0.0,
            config: serde_json::Value::Null,
            models: BTreeMap::new(),
            sections: Vec::new(),
        },
    };
    // The commit is read once, as the run starts: edits made while it runs are not its code.
    results.commit = wayguard_core::run::git_commit();
    results.config = serde_json::json!({
        "file": job.config_path.display().to_string(),
        "suite": job.config,
        "runtime": job.runtime.name(),
    });
    results.models = shipped_manifests(job.models);
    for id in SECTIONS {
        if !wanted(id) {
            continue;
        }
        let t = Instant::now();
        let mut section = match id {
            "perception" => ctx.perception()?,
            "world-model" => ctx.world_model()?,
            "policies" => ctx.policies()?,
            "policy-privileged" => ctx.policy_privileged()?,
            "policy-learned" => ctx.policy_learned()?,
            "latency" => ctx.latency()?,
            "demo" => ctx.demo()?,
            _ => unreachable!("SECTIONS lists every arm"),
        };
        section.wall_s = t.elapsed().as_secs_f64();
        section.commit = results.commit.clone();
        results.sections.retain(|s| s.id != id);
        results.sections.push(section);
        results.sections.sort_by_key(|s| {
            SECTIONS
                .iter()
                .position(|&known| known == s.id)
                .unwrap_or(SECTIONS.len())
        });
        results.wall_s = results.sections.iter().map(|s| s.wall_s).sum();
        write(&results, job.out)?;
    }
    results.run_wall_s = started.elapsed().as_secs_f64();
    Ok(results)
}

/// Each shipped model's manifest, `null` where a folder has none.
fn shipped_manifests(models: &Path) -> BTreeMap<String, serde_json::Value> {
    ["perception", "policy", "policy-raster-ppo"]
        .into_iter()
        .map(|name| {
            let path = models.join(name).join("manifest.json");
            let manifest = std::fs::read_to_string(&path)
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
                .unwrap_or(serde_json::Value::Null);
            (name.to_owned(), manifest)
        })
        .collect()
}

/// Writes results.json and report.md into `out`, each atomically.
fn write(results: &SuiteResults, out: &Path) -> Result<()> {
    let json = out.join("results.json");
    wayguard_core::output::write_atomic(&json, serde_json::to_string_pretty(results)?.as_bytes())
        .with_context(|| format!("{}: cannot write", json.display()))?;
    let md = out.join("report.md");
    wayguard_core::output::write_atomic(&md, results.markdown().as_bytes())
        .with_context(|| format!("{}: cannot write", md.display()))?;
    Ok(())
}

/// What every section reads.
struct Sections<'a> {
    job: &'a SuiteJob<'a>,
    profile: &'a Profile,
    progress: &'a dyn Progress,
}

/// The guide's pipeline as deployed (learned perception, configs/guide.toml, the suite's
/// shield preset) proposing with `policy`, on the learned observation or the simulator's.
fn deployed_stages(
    config: &SuiteConfig,
    models: &Path,
    runtime: Runtime,
    policy: PolicySource,
    learned_observation: bool,
) -> Result<LiveStages> {
    Ok(LiveStages {
        config: GuideConfig::load(None)?,
        shield: ShieldConfig::load(&config.shield_preset, None)?,
        models: models.to_path_buf(),
        perception: PerceptionChoice::Learned,
        runtime,
        policy: Box::new(move |params| policy.make(params)),
        learned_observation,
    })
}

/// A figure with no interval.
fn plain(key: &str, label: &str, value: Option<f64>, n: u64, unit: &str, better: Better) -> Figure {
    Figure {
        key: key.into(),
        label: label.into(),
        value,
        ci95: None,
        n,
        unit: unit.into(),
        better,
        reference: None,
        headline: true,
    }
}

/// `f`, left out of the report's figure table (it is in a table or chart of its section).
fn detail(f: Figure) -> Figure {
    Figure {
        headline: false,
        ..f
    }
}

/// A figure with an interval.
fn ranged(
    key: &str,
    label: &str,
    value: f64,
    ci95: (f64, f64),
    n: u64,
    unit: &str,
    better: Better,
) -> Figure {
    Figure {
        ci95: Some(ci95),
        ..plain(key, label, Some(value), n, unit, better)
    }
}

fn mean(key: &str, label: &str, m: &MeanCi, n: u64, unit: &str, better: Better) -> Figure {
    ranged(key, label, m.mean, (m.lo95, m.hi95), n, unit, better)
}

fn with_reference(mut f: Figure, value: f64, source: &str) -> Figure {
    f.reference = Some(Reference {
        value,
        source: source.into(),
    });
    f
}

fn section(id: &str, title: &str, command: String, seed: u64) -> Section {
    Section {
        id: id.into(),
        title: title.into(),
        commit: String::new(),
        command,
        seed,
        wall_s: 0.0,
        figures: Vec::new(),
        tables: Vec::new(),
        charts: Vec::new(),
        notes: Vec::new(),
        detail: serde_json::Value::Null,
    }
}

impl Sections<'_> {
    fn chart(&self, name: &str) -> (PathBuf, String) {
        let file = format!("charts/{name}.png");
        (self.job.out.join(&file), file)
    }

    fn charts_dir(&self) -> Result<()> {
        let dir = self.job.out.join("charts");
        std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))
    }

    fn scenario(&self) -> Result<Scenario> {
        Ok(Scenario::load(&self.job.config.scenario, None)?)
    }

    fn policy_path(&self, policy: &str) -> String {
        let p = policy.replace("{models}", &self.job.models.display().to_string());
        if PolicySource::parse(&p).is_ok_and(|s| matches!(s, PolicySource::Baseline(_))) {
            p
        } else {
            expand_home(Path::new(&p)).display().to_string()
        }
    }

    fn shipped_policy(&self) -> String {
        self.job
            .models
            .join("policy/policy.safetensors")
            .display()
            .to_string()
    }

    fn perception(&self) -> Result<Section> {
        let p = self.profile;
        let data = expand_home(&self.job.config.perception_data);
        let spec = heldout_spec()?;
        let have = wayguard_vision::data::FrameList::cityscapes(&data, "val")
            .map(|l| l.len())
            .unwrap_or(0);
        if have < spec.frames {
            self.progress.start("held-out frames", spec.frames as u64);
            wayguard_datagen::dataset::generate(&spec, &data, || self.progress.tick())
                .map_err(|e| anyhow::anyhow!("{}: {e}", data.display()))?;
        }
        let model_path = wayguard_guide::assemble::perception_model(self.job.models);
        let device = wayguard_vision::Device::flex();
        let (net, _) = wayguard_vision::checkpoint::load(&model_path, &device)?;
        let model =
            wayguard_vision::infer::Panoptic::new(net, (CAMERA_HEIGHT, CAMERA_WIDTH), device);
        let frames = p.perception_frames.min(spec.frames);
        self.progress.start("perception", frames as u64);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let r = crate::perception::evaluate(
            &model,
            &data,
            "val",
            Some(frames),
            p.bootstrap_replicates,
            &mut rng,
            |_| self.progress.tick(),
        )?;
        let mut s = section(
            "perception",
            "Perception (held-out simulator frames)",
            format!(
                "wayguard eval perception --model {} --data {} --limit {frames} --replicates {}",
                model_path.display(),
                self.job.config.perception_data.display(),
                p.bootstrap_replicates
            ),
            spec.seed,
        );
        s.figures = perception_figures(&r);
        s.tables.push(r.markdown());
        self.charts_dir()?;
        let (path, file) = self.chart("perception-iou");
        let bars: Vec<Bar> = r
            .classes
            .iter()
            .map(|c| Bar {
                label: c.name.clone(),
                value: c.iou.unwrap_or(f64::NAN),
                ci95: c.iou_ci95,
                reference: None,
            })
            .collect();
        draw_bars(
            "IoU per class, held-out frames",
            &bars,
            Some((0.0, 1.0)),
            &path,
        )?;
        s.charts.push(file);
        if let Some(file) = self.ledger_chart(&model_path)? {
            s.charts.push(file);
        }
        s.notes.push(
            "Per-class IoU has no interval: the report's intervals are class-macro bootstraps \
             of the means (the reference's table 5.5)."
                .into(),
        );
        s.detail = serde_json::to_value(&r)?;
        Ok(s)
    }

    /// The learning curve of the shipped perception model: the held-out scores of each leg
    /// of its ledger against the steps trained so far.
    fn ledger_chart(&self, model_path: &Path) -> Result<Option<String>> {
        let manifest_path = model_path.with_file_name("manifest.json");
        let Ok(text) = std::fs::read_to_string(&manifest_path) else {
            return Ok(None);
        };
        let manifest: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{}: not JSON", manifest_path.display()))?;
        let ledger = wayguard_vision::ledger::Ledger::of_manifest(&manifest, &manifest_path)
            .map_err(|e| anyhow::anyhow!("{}: {}", e.path, e.message))?;
        let mut steps = 0u64;
        let mut series: [Vec<(f64, f64)>; 3] = Default::default();
        for leg in &ledger.legs {
            steps += leg.steps;
            for (k, v) in [leg.score.miou, leg.score.pq, leg.score.pq_things]
                .into_iter()
                .enumerate()
            {
                if let Some(v) = v {
                    series[k].push((steps as f64, v));
                }
            }
        }
        let [miou, pq, things] = series;
        let panel = SeriesPanel {
            title: "held-out score after each leg, against steps trained".into(),
            series: vec![
                Series {
                    name: "mIoU".into(),
                    points: miou,
                },
                Series {
                    name: "PQ".into(),
                    points: pq,
                },
                Series {
                    name: "things PQ".into(),
                    points: things,
                },
            ],
            log_y: false,
            y_range: Some((0.0, 1.0)),
        };
        let (path, file) = self.chart("perception-ledger");
        draw_series(&[panel], "perception training ledger", 1, &path)?;
        Ok(Some(file))
    }

    fn world_model(&self) -> Result<Section> {
        let p = self.profile;
        let scenario = self.scenario()?;
        let tracker = GuideConfig::load(None)?.tracker;
        self.progress
            .start("world model", p.tracker_episodes as u64);
        let r = crate::tracking::evaluate_tracking(
            "heuristic",
            &scenario,
            tracker,
            (CAMERA_WIDTH, CAMERA_HEIGHT),
            p.tracker_episodes,
            self.job.config.seed,
            || self.progress.tick(),
        )?;
        let mut s = section(
            "world-model",
            "World model (tracks on the ground, the classical planner walking)",
            format!(
                "wayguard eval tracker --scenario {} --episodes {} --seed {}",
                self.job.config.scenario, p.tracker_episodes, self.job.config.seed
            ),
            self.job.config.seed,
        );
        let objects = r.objects as u64;
        s.figures.push(plain(
            "mota",
            "MOTA",
            Some(r.mota),
            objects,
            "",
            Better::Higher,
        ));
        s.figures.push(plain(
            "id_switches",
            "identity switches",
            Some(r.id_switches as f64),
            objects,
            "",
            Better::Lower,
        ));
        s.figures.push(plain(
            "person_recall",
            "people matched",
            Some(r.person_recall),
            objects,
            "%",
            Better::Higher,
        ));
        s.figures.push(plain(
            "vehicle_recall",
            "vehicles matched",
            Some(r.vehicle_recall),
            objects,
            "%",
            Better::Higher,
        ));
        for (key, label, kind, max_m) in [
            (
                "near_person_recall",
                "people within 10 m matched",
                "person",
                10.0,
            ),
            (
                "near_moving_vehicle_recall",
                "moving vehicles within 20 m matched",
                "moving vehicle",
                20.0,
            ),
        ] {
            let (matched, n) = r.recall_within(kind, max_m);
            s.figures.push(ranged(
                key,
                label,
                matched as f64 / n.max(1) as f64,
                wilson_interval(matched, n, Z95),
                n as u64,
                "%",
                Better::Higher,
            ));
        }
        s.figures.push(ranged(
            "near_out_of_view_covered",
            "walkers near and out of view still tracked",
            r.near_out_of_view_covered,
            r.near_out_of_view_covered_ci95,
            r.near_out_of_view as u64,
            "%",
            Better::Higher,
        ));
        let mut lines: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        for d in &r.displacement {
            let class = format!("{:?}", d.class).to_lowercase();
            let h = d.horizon_s;
            s.figures.push(detail(mean(
                &format!("displacement_{class}_{h}s"),
                &format!("{class} displacement at {h} s, tracker"),
                &d.tracker_m,
                d.pairs as u64,
                "m",
                Better::Lower,
            )));
            s.figures.push(detail(mean(
                &format!("displacement_{class}_{h}s_hold"),
                &format!("{class} displacement at {h} s, holding the last place"),
                &d.hold_m,
                d.pairs as u64,
                "m",
                Better::Lower,
            )));
            lines
                .entry(format!("{class}, tracker"))
                .or_default()
                .push((h, d.tracker_m.mean));
            lines
                .entry(format!("{class}, hold"))
                .or_default()
                .push((h, d.hold_m.mean));
        }
        for d in &r.danger {
            let key = d.forecast.replace([' ', '+'], "");
            for (what, value, ci95, n) in [
                (
                    "recall",
                    d.recall,
                    d.recall_ci95,
                    d.true_positives + d.false_negatives,
                ),
                (
                    "precision",
                    d.precision,
                    d.precision_ci95,
                    d.true_positives + d.false_positives,
                ),
            ] {
                s.figures.push(detail(ranged(
                    &format!("vehicle_danger_{what}_{key}_{}s", d.horizon_s),
                    &format!(
                        "vehicle danger {what} within {} s, {}",
                        d.horizon_s, d.forecast
                    ),
                    value,
                    ci95,
                    n as u64,
                    "%",
                    Better::Higher,
                )));
            }
        }
        self.charts_dir()?;
        let (path, file) = self.chart("world-model-displacement");
        let panel = SeriesPanel {
            title: "mean displacement (m) against horizon (s)".into(),
            series: lines
                .into_iter()
                .map(|(name, points)| Series { name, points })
                .collect(),
            log_y: false,
            y_range: None,
        };
        draw_series(&[panel], "world model: prediction error", 1, &path)?;
        s.charts.push(file);
        s.tables.push(crate::tracking::markdown(&r));
        s.detail = serde_json::to_value(&r)?;
        Ok(s)
    }

    fn policies(&self) -> Result<Section> {
        let p = self.profile;
        let config = self.job.config;
        let scenario = self.scenario()?;
        let shield = ShieldConfig::preset(&config.shield_preset)?;
        let mut runnable = Vec::new();
        let mut absent = Vec::new();
        for v in &config.variant {
            let policy = self.policy_path(&v.policy);
            let is_file = !matches!(PolicySource::parse(&policy), Ok(PolicySource::Baseline(_)));
            if is_file && !Path::new(&policy).is_file() {
                absent.push(format!("{} ({policy})", v.name));
            } else {
                runnable.push((v.name.clone(), policy));
            }
        }
        self.progress.start(
            "policies",
            (2 * runnable.len() * p.ablation_episodes) as u64,
        );
        let rows = crate::ablation::run(
            &scenario,
            &runnable,
            &shield,
            p.ablation_episodes,
            config.seed,
            || self.progress.tick(),
        )?;
        let mut s = section(
            "policies",
            "Policies with and without the shield (table 5.7)",
            format!(
                "wayguard eval ablation --scenario {} --episodes {} --seed {} {}",
                config.scenario,
                p.ablation_episodes,
                config.seed,
                runnable
                    .iter()
                    .map(|(n, p)| format!("--policy '{n}={p}'"))
                    .collect::<Vec<_>>()
                    .join(" ")
            ),
            config.seed,
        );
        let mut points = Vec::new();
        for row in &rows {
            let reference = config
                .variant
                .iter()
                .find(|v| v.name == row.name)
                .and_then(|v| v.reference);
            for (shielded, summary) in [(false, &row.shield_off), (true, &row.shield_on.rollout)] {
                let name = if shielded {
                    format!("{} + shield", row.name)
                } else {
                    row.name.clone()
                };
                let key = name.replace(' ', "_");
                let mut figures = rollout_figures(&key, &name, summary);
                if let Some(row) = reference.filter(|r| r.shield == shielded) {
                    let source = "thesis table 5.7 (CARLA)";
                    figures[0] =
                        with_reference(figures[0].clone(), row.success_pct / 100.0, source);
                    figures[2] =
                        with_reference(figures[2].clone(), row.collisions_per_episode, source);
                }
                s.figures.extend(
                    figures
                        .into_iter()
                        .map(|f| if f.reference.is_some() { f } else { detail(f) }),
                );
                points.push(Point {
                    label: name,
                    x: summary.collision_episode_rate,
                    y: summary.success_rate,
                    x_ci95: Some(summary.collision_episode_rate_ci95),
                    y_ci95: Some(summary.success_rate_ci95),
                });
            }
        }
        self.charts_dir()?;
        let (path, file) = self.chart("policies");
        draw_scatter(
            "success against collision episodes (95 % intervals)",
            ("collision episodes", "success"),
            &points,
            (Some((0.0, 1.0)), Some((0.0, 1.0))),
            &path,
        )?;
        s.charts.push(file);
        s.tables.push(crate::ablation::markdown(
            &rows,
            &config.scenario,
            p.ablation_episodes,
            config.seed,
            &config.shield_preset,
        ));
        for a in absent {
            s.notes.push(format!(
                "{a}: no such file; `scripts/train-policies.sh` trains the variants"
            ));
        }
        s.detail = serde_json::to_value(&rows)?;
        Ok(s)
    }

    fn policy_privileged(&self) -> Result<Section> {
        let config = self.job.config;
        let episodes = self.profile.privileged_episodes;
        let execution = Execution::GroundTruthShield(ShieldConfig::preset(&config.shield_preset)?);
        let mut s = self.policy_table(
            "policy-privileged",
            "Shipped policy, privileged observation, ground-truth shield (table 5.4)",
            &execution,
            episodes,
            "--shield gt",
        )?;
        s.notes.push(
            "Privileged: the policy reads the simulator's state and the shield the simulator's \
             exact futures; the deployed system's row is the learned one."
                .into(),
        );
        Ok(s)
    }

    fn policy_learned(&self) -> Result<Section> {
        let config = self.job.config.clone();
        let models = self.job.models.to_path_buf();
        let runtime = self.job.runtime;
        let policy = self.shipped_policy();
        let perception = wayguard_guide::assemble::perception_model(&models);
        if !perception.is_file() {
            bail!(
                "{}: the learned-observation section needs the shipped perception model",
                perception.display()
            );
        }
        let execution = Execution::Pipeline {
            stages: Box::new(move || {
                let source = PolicySource::parse(&policy)?;
                deployed_stages(&config, &models, runtime, source, true)
            }),
            threads: 0,
        };
        let mut s = self.policy_table(
            "policy-learned",
            "Shipped policy, learned observation, the deployed pipeline (table 5.4)",
            &execution,
            self.profile.learned_episodes,
            &format!(
                "--obs learned --shield pipeline --runtime {}",
                self.job.runtime.name()
            ),
        )?;
        s.notes.push(
            "Learned: the shipped perception network on the rendered head-camera frames, the \
             road users and signal it sees tracked into the policy's observation, the world \
             model's forecast and the pipeline's shield on what the camera sees."
                .into(),
        );
        Ok(s)
    }

    /// Table 5.4 of the shipped policy executed as `execution` says.
    fn policy_table(
        &self,
        id: &str,
        title: &str,
        execution: &Execution,
        episodes: usize,
        flags: &str,
    ) -> Result<Section> {
        let config = self.job.config;
        let scenario = self.scenario()?;
        let policy = self.shipped_policy();
        if !Path::new(&policy).is_file() {
            bail!("{policy}: the policy sections need the shipped policy");
        }
        let source = PolicySource::parse(&policy)?;
        let lambda = trained_lambda(&source);
        self.progress.start(id, episodes as u64);
        let r = evaluate(
            &scenario,
            &source,
            execution,
            episodes,
            config.seed,
            config.cost_limit,
            lambda,
            || self.progress.tick(),
        )?;
        let mut s = section(
            id,
            title,
            format!(
                "wayguard eval policy --model {policy} --scenario {} --episodes {episodes} --seed {} {flags}",
                config.scenario, config.seed
            ),
            config.seed,
        );
        s.figures = policy_figures(&r);
        self.charts_dir()?;
        if let Some(shield) = &r.shield {
            let (path, file) = self.chart(&format!("{id}-interventions"));
            let bars: Vec<Bar> = shield
                .interventions_by_stage
                .iter()
                .map(|(stage, n)| Bar {
                    label: format!("{stage:?}"),
                    value: *n as f64 / r.table.rollout.episodes.max(1) as f64,
                    ci95: None,
                    reference: None,
                })
                .collect();
            draw_bars(
                "shield interventions per episode, by stage",
                &bars,
                None,
                &path,
            )?;
            s.charts.push(file);
        }
        let (path, file) = self.chart(&format!("{id}-collisions"));
        let parties = &r.table.collision_parties;
        let per = |n: u64| n as f64 / r.table.rollout.episodes.max(1) as f64;
        let mut bars = vec![
            Bar {
                label: "vehicles".into(),
                value: per(parties.vehicle),
                ci95: None,
                reference: None,
            },
            Bar {
                label: "walkers".into(),
                value: per(parties.walker),
                ci95: None,
                reference: None,
            },
        ];
        bars.extend(parties.static_by_kind.iter().map(|(kind, n)| Bar {
            label: kind.clone(),
            value: per(*n),
            ci95: None,
            reference: None,
        }));
        if let Some(shield) = &r.shield {
            bars.insert(
                2,
                Bar {
                    label: "  walkers out of view".into(),
                    value: per(shield.walker_contacts_out_of_view),
                    ci95: None,
                    reference: None,
                },
            );
        }
        draw_bars(
            "collisions per episode, by what was hit",
            &bars,
            None,
            &path,
        )?;
        s.charts.push(file);
        s.tables.push(crate::policy_eval::markdown(&r));
        s.detail = serde_json::to_value(&r)?;
        Ok(s)
    }

    fn latency(&self) -> Result<Section> {
        let frames = self.profile.latency_frames;
        let config = self.job.config;
        let scenario = Scenario::load(&config.latency_scenario, None)?;
        let stages = deployed_stages(
            config,
            self.job.models,
            self.job.runtime,
            PolicySource::Baseline("heuristic".into()),
            false,
        )?;
        self.progress.start("latency", frames as u64);
        let b = crate::bench::bench_guide(&stages, scenario, frames, config.seed, || {
            self.progress.tick()
        })?;
        let mut s = section(
            "latency",
            "Latency of the guide's pipeline (2-core development machine unless noted)",
            format!(
                "wayguard bench guide --scenario {} --frames {frames} --seed {} --runtime {}",
                config.latency_scenario,
                config.seed,
                self.job.runtime.name()
            ),
            config.seed,
        );
        let l = &b.latency;
        let n = l.processed as u64;
        let e2e = &l.end_to_end;
        s.figures.push(plain(
            "end_to_end_p50_ms",
            "end to end, median",
            Some(e2e.p50_ms),
            n,
            "ms",
            Better::Lower,
        ));
        s.figures.push(with_reference(
            plain(
                "end_to_end_p95_ms",
                "end to end, 95th percentile",
                Some(e2e.p95_ms),
                n,
                "ms",
                Better::Lower,
            ),
            48.2,
            "thesis table 5.4, inference per step on a GPU",
        ));
        s.figures.push(plain(
            "frames_per_s",
            "frames per second of pipeline time",
            Some(b.fps),
            n,
            "",
            Better::Higher,
        ));
        if let Some(rss) = crate::bench::peak_rss_mib() {
            s.figures.push(plain(
                "peak_rss_mib",
                "peak memory of the whole suite process",
                Some(rss),
                n,
                "MiB",
                Better::Lower,
            ));
        }
        let mut bars = Vec::new();
        for st in &l.stages {
            let name = st.stage.name();
            let lat = &st.latency;
            for (key, label, ms) in [
                ("p50", "median", lat.p50_ms),
                ("p95", "95th percentile", lat.p95_ms),
            ] {
                s.figures.push(plain(
                    &format!("{name}_{key}_ms"),
                    &format!("{name}, {label}"),
                    Some(ms),
                    lat.frames as u64,
                    "ms",
                    Better::Lower,
                ));
                bars.push(Bar {
                    label: format!("{name} {key}"),
                    value: ms,
                    ci95: None,
                    reference: None,
                });
            }
        }
        self.charts_dir()?;
        let (path, file) = self.chart("latency");
        draw_bars("latency per stage (ms)", &bars, None, &path)?;
        s.charts.push(file);
        s.notes.extend(b.sources.iter().cloned());
        s.notes.push(
            "Percentiles of one run; timings on a shared 2-core machine vary by up to about \
             30 % between runs, so compare them only within one run."
                .into(),
        );
        s.detail = serde_json::json!({
            "scenario": b.scenario,
            "frames": l.processed,
            "dropped": l.dropped,
            "over_budget": l.over_budget,
            "budget_ms": l.budget_ms,
            "end_to_end": e2e,
            "stages": l.stages,
            "fps": b.fps,
            "sources": b.sources,
        });
        Ok(s)
    }
}

impl Sections<'_> {
    /// One episode of the deployed system (learned perception, the shipped policy on the
    /// learned observation, the pipeline's shield), recorded into a scratch folder, of which
    /// four annotated frames become a strip and the walk from above is kept.
    fn demo(&self) -> Result<Section> {
        let config = self.job.config;
        let decisions = self.profile.demo_decisions;
        let scenario = Scenario::load(&config.demo_scenario, None)?;
        let policy = self.shipped_policy();
        let source = PolicySource::parse(&policy)?;
        let stages = deployed_stages(config, self.job.models, self.job.runtime, source, true)?;
        let scratch =
            std::env::temp_dir().join(format!("wayguard-suite-demo-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&scratch);
        self.progress.start("demo", decisions as u64);
        let mut notes = Vec::new();
        let (summary, stats) = wayguard_guide::demo::run(
            &stages,
            scenario,
            config.seed,
            &scratch,
            Some(decisions),
            |n| notes = n.to_vec(),
            |_, _| self.progress.tick(),
        )?;
        let mut s = section(
            "demo",
            "The deployed system, one episode",
            format!(
                "wayguard demo --scenario {} --seed {} --obs learned --policy {policy} \
                 --max-decisions {decisions} --runtime {}",
                config.demo_scenario,
                config.seed,
                self.job.runtime.name()
            ),
            config.seed,
        );
        let n = summary.decisions as u64;
        s.figures.push(plain(
            "decisions",
            "decisions",
            Some(n as f64),
            n,
            "",
            Better::Neither,
        ));
        s.figures.push(plain(
            "collisions",
            "collisions",
            Some(stats.collisions() as f64),
            n,
            "",
            Better::Lower,
        ));
        self.charts_dir()?;
        let picks: Vec<usize> = (0..4).map(|k| k * (summary.decisions - 1) / 3).collect();
        let frames: Vec<PathBuf> = picks
            .iter()
            .map(|i| scratch.join(format!("frames/{i:04}.png")))
            .collect();
        let (path, file) = self.chart("demo-strip");
        strip(&frames, &path)?;
        s.charts.push(file);
        let (map_path, map_file) = self.chart("demo-map");
        std::fs::copy(scratch.join("map.png"), &map_path)
            .with_context(|| format!("{}: cannot write", map_path.display()))?;
        s.charts.push(map_file);
        s.notes.push(format!(
            "Outcome: {}; frames {} of the episode in the strip, each annotated with the \
             advice given on it.",
            summary.outcome,
            picks
                .iter()
                .map(|i| i.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ));
        s.notes.extend(notes);
        s.detail = serde_json::to_value(&summary)?;
        let _ = std::fs::remove_dir_all(&scratch);
        Ok(s)
    }
}

/// The RGB PNGs `frames` side by side in a 2-column grid (all of the first one's size).
fn strip(frames: &[PathBuf], out: &Path) -> Result<()> {
    let images = frames
        .iter()
        .map(|f| wayguard_core::image::read_png(f))
        .collect::<Result<Vec<_>, _>>()?;
    let Some(first) = images.first() else {
        bail!("no frames for the strip");
    };
    let (w, h) = (first.width, first.height);
    let (cols, rows) = (2, images.len().div_ceil(2));
    let mut rgb = vec![255u8; cols * w * rows * h * 3];
    for (k, img) in images.iter().enumerate() {
        if img.width != w || img.height != h || img.channels < 3 || img.data8.is_empty() {
            bail!("{}: not a {w}x{h} RGB frame", frames[k].display());
        }
        let (ox, oy) = ((k % cols) * w, (k / cols) * h);
        for y in 0..h {
            for x in 0..w {
                let src = (y * w + x) * img.channels;
                let dst = ((oy + y) * cols * w + ox + x) * 3;
                rgb[dst..dst + 3].copy_from_slice(&img.data8[src..src + 3]);
            }
        }
    }
    wayguard_core::image::write_rgb(out, cols * w, rows * h, &rgb)?;
    Ok(())
}

/// The perception section's figures, with the reference's table 5.1 beside them.
fn perception_figures(r: &EvalReport) -> Vec<Figure> {
    let n = r.images as u64;
    let ci = |metric: &str| {
        r.bootstrap
            .rows
            .iter()
            .find(|row| row.metric == metric)
            .and_then(|row| row.ci.as_ref())
            .map(|c| (c.lo95, c.hi95))
    };
    let fig = |key: &str, label: &str, value: Option<f64>, metric: &str| Figure {
        ci95: ci(metric),
        ..plain(key, label, value, n, "", Better::Higher)
    };
    let table51 = "thesis table 5.1 (Cityscapes val)";
    let mut out = vec![
        with_reference(fig("miou", "mIoU", r.miou, "miou"), 0.618, table51),
        with_reference(fig("pq", "PQ", r.pq, "pq_all"), 0.153, table51),
        with_reference(fig("sq", "SQ", r.sq, "sq_all"), 0.778, table51),
        with_reference(fig("dq", "DQ", r.dq, "dq_all"), 0.197, table51),
        fig("pq_things", "things PQ", r.things.pq, "pq_things"),
        fig("pq_stuff", "stuff PQ", r.stuff.pq, "pq_stuff"),
        fig("map50", "mAP@0.5 (things)", r.map50, "ap50_things"),
    ];
    for c in &r.classes {
        let name = c.name.replace(' ', "_");
        let pq = c.isthing.then_some(("pq", "PQ", c.pq, None));
        for (key, label, value, ci95) in
            std::iter::once(("iou", "IoU", c.iou, c.iou_ci95)).chain(pq)
        {
            out.push(detail(Figure {
                ci95,
                ..plain(
                    &format!("{key}_{name}"),
                    &format!("{label} {}", c.name),
                    value,
                    n,
                    "",
                    Better::Higher,
                )
            }));
        }
    }
    out
}

/// Success, collision episodes, collisions per episode, vehicle-collision episodes, timeouts
/// and the SSAM conflicts of a rollout summary, keyed `{key}.{figure}`.
fn rollout_figures(key: &str, name: &str, r: &RolloutSummary) -> Vec<Figure> {
    let n = r.episodes as u64;
    vec![
        ranged(
            &format!("{key}.success_rate"),
            &format!("{name}: success"),
            r.success_rate,
            r.success_rate_ci95,
            n,
            "%",
            Better::Higher,
        ),
        ranged(
            &format!("{key}.collision_episode_rate"),
            &format!("{name}: collision episodes"),
            r.collision_episode_rate,
            r.collision_episode_rate_ci95,
            n,
            "%",
            Better::Lower,
        ),
        mean(
            &format!("{key}.collisions_per_episode"),
            &format!("{name}: collisions per episode"),
            &r.collisions_per_episode,
            n,
            "",
            Better::Lower,
        ),
        ranged(
            &format!("{key}.vehicle_collision_episode_rate"),
            &format!("{name}: vehicle-collision episodes"),
            r.vehicle_collision_episode_rate,
            r.vehicle_collision_episode_rate_ci95,
            n,
            "%",
            Better::Lower,
        ),
        plain(
            &format!("{key}.ttc_conflicts_per_km"),
            &format!("{name}: TTC conflicts per km (upper 95 % bound in detail)"),
            Some(r.ttc_conflicts_per_km),
            n,
            "/km",
            Better::Lower,
        ),
    ]
}

/// Table 5.4's figures, with the reference's beside them.
fn policy_figures(r: &PolicyReport) -> Vec<Figure> {
    let t = &r.table;
    let n = t.rollout.episodes as u64;
    let table54 = "thesis table 5.4 (CARLA)";
    let mut out = rollout_figures("all", "all episodes", &t.rollout);
    out[0] = with_reference(out[0].clone(), 0.664, table54);
    out[2] = with_reference(out[2].clone(), 2.3, table54);
    out.push(with_reference(
        plain(
            "collision_rate_per_step",
            "collisions per step",
            Some(t.collision_rate_per_step),
            n,
            "",
            Better::Lower,
        ),
        0.0536,
        table54,
    ));
    out.push(with_reference(
        mean(
            "reward_per_episode",
            "reward per episode",
            &t.reward_per_episode,
            n,
            "",
            Better::Higher,
        ),
        18.1,
        table54,
    ));
    out.push(with_reference(
        mean(
            "episode_length",
            "episode length (steps)",
            &t.episode_length,
            n,
            "",
            Better::Neither,
        ),
        42.5,
        table54,
    ));
    out.push(with_reference(
        mean(
            "risky_actions_per_episode",
            "risky actions per episode",
            &t.risky_actions_per_episode,
            n,
            "",
            Better::Lower,
        ),
        3.2,
        table54,
    ));
    out.push(with_reference(
        mean(
            "near_misses_per_episode",
            "near misses per episode",
            &t.near_misses_per_episode,
            n,
            "",
            Better::Lower,
        ),
        2.1,
        table54,
    ));
    out.push(with_reference(
        ranged(
            "constraint_violation_rate",
            "constraint violations (episodes)",
            t.constraint_violation_rate,
            t.constraint_violation_rate_ci95,
            n,
            "%",
            Better::Lower,
        ),
        0.151,
        table54,
    ));
    out.push(mean(
        "constraint_cost_per_episode",
        "constraint cost per episode",
        &t.constraint_cost_per_episode,
        n,
        "",
        Better::Lower,
    ));
    out.push(with_reference(
        plain(
            "inference_ms_per_step",
            "policy inference per step",
            Some(t.inference_ms_per_step),
            n,
            "ms",
            Better::Lower,
        ),
        48.2,
        table54,
    ));
    if let Some(shield) = &r.shield {
        out.push(with_reference(
            plain(
                "intervention_rate",
                "shield interventions (decisions)",
                Some(shield.intervention_rate),
                shield.decisions,
                "%",
                Better::Neither,
            ),
            0.068,
            table54,
        ));
        out.push(with_reference(
            plain(
                "policy_shield_agreement",
                "policy-shield agreement",
                Some(shield.policy_shield_agreement),
                shield.decisions,
                "%",
                Better::Higher,
            ),
            0.68,
            table54,
        ));
        out.push(plain(
            "walker_contacts_out_of_view",
            "walker contacts out of the camera's view",
            Some(shield.walker_contacts_out_of_view as f64),
            shield.walker_contacts,
            "",
            Better::Lower,
        ));
    }
    let parties = &t.collision_parties;
    for (key, label, count) in [
        (
            "vehicle_collisions",
            "collisions with vehicles",
            parties.vehicle,
        ),
        (
            "walker_collisions",
            "collisions with walkers",
            parties.walker,
        ),
        (
            "static_collisions",
            "collisions with static objects",
            parties.static_objects,
        ),
    ] {
        out.push(plain(key, label, Some(count as f64), n, "", Better::Lower));
    }
    for (kind, count) in &parties.static_by_kind {
        out.push(plain(
            &format!("static_collisions_{}", kind.replace(' ', "_")),
            &format!("  of them with a {kind}"),
            Some(*count as f64),
            n,
            "",
            Better::Lower,
        ));
    }
    let a = &t.action_distribution;
    for (key, share, reference) in [
        ("forward", a.forward, 0.56),
        ("left", a.left, 0.16),
        ("right", a.right, 0.15),
        ("stop", a.stop, 0.13),
    ] {
        out.push(with_reference(
            plain(
                &format!("action_{key}"),
                &format!("{key} actions"),
                Some(share),
                n,
                "%",
                Better::Neither,
            ),
            reference,
            table54,
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_suite_config_loads_and_bad_counts_name_the_profile() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/suite.toml");
        let config = SuiteConfig::load(&path).unwrap();
        assert_eq!(config.seed, 1);
        assert!(config.quick.learned_episodes <= config.full.learned_episodes);
        let text = std::fs::read_to_string(&path)
            .unwrap()
            .replace("learned_episodes = 1\n", "learned_episodes = 0\n");
        let bad = std::env::temp_dir().join(format!("wayguard-suite-{}.toml", std::process::id()));
        std::fs::write(&bad, text).unwrap();
        let err = SuiteConfig::load(&bad).unwrap_err().to_string();
        assert!(err.contains("[quick]"), "{err}");
        std::fs::write(&bad, "scenario = 3\n").unwrap();
        let err = SuiteConfig::load(&bad).unwrap_err().to_string();
        assert!(err.contains("scenario"), "{err}");
        std::fs::remove_file(&bad).unwrap();
    }
}
