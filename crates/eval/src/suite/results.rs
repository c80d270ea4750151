//! The suite's `results.json` (a versioned schema: every figure with its interval, n, seed,
//! the models' manifests and the git commit), its Markdown report, and `eval compare`.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

/// The schema's name and version; a reader refuses any other. Bump it when a field changes
/// meaning or is removed (adding a figure is not a change of schema).
pub const SCHEMA: &str = "wayguard-suite/1";

/// Which way a figure is better.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Better {
    Higher,
    Lower,
    /// Neither (a share of actions, a count of frames).
    Neither,
}

/// A published figure of the reference thesis beside ours, with where it comes from (its
/// data is CARLA / Cityscapes, not this simulator: comparable in kind, not in value).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    pub value: f64,
    pub source: String,
}

/// One measured number.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    /// Stable machine name inside its section (`miou`, `success_rate`, ...).
    pub key: String,
    pub label: String,
    /// `None` where the quantity does not exist (a class never seen), never 0 for it.
    pub value: Option<f64>,
    /// 95 % interval, where the figure has one.
    pub ci95: Option<(f64, f64)>,
    /// What the figure is computed over (frames, episodes, decisions, pairs).
    pub n: u64,
    pub unit: String,
    pub better: Better,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<Reference>,
    /// Whether the report's figure table shows it; the others (per class, per horizon, per
    /// policy row) are in the section's own tables and charts, and in results.json and
    /// `eval compare` like every figure.
    #[serde(default = "shown")]
    pub headline: bool,
}

fn shown() -> bool {
    true
}

/// One section of the suite: its figures, the full report of the command it ran (`detail`,
/// that command's own JSON), its charts (file names beside `results.json`) and notes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Section {
    pub id: String,
    pub title: String,
    /// The git commit the section ran at (a suite run may keep sections of an earlier run).
    pub commit: String,
    /// The command that gives the same numbers on its own.
    pub command: String,
    pub seed: u64,
    pub wall_s: f64,
    pub figures: Vec<Figure>,
    /// Extra Markdown tables (already rendered) for the report.
    pub tables: Vec<String>,
    pub charts: Vec<String>,
    pub notes: Vec<String>,
    pub detail: serde_json::Value,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SuiteResults {
    pub schema: String,
    /// "full" or "quick".
    pub profile: String,
    pub commit: String,
    /// Seconds of every section, summed (some may be kept from an earlier run).
    pub wall_s: f64,
    /// This run's wall time.
    #[serde(default)]
    pub run_wall_s: f64,
    /// The suite's configuration as run.
    pub config: serde_json::Value,
    /// Each shipped model's manifest (by model folder name), or `null` where it is absent.
    pub models: BTreeMap<String, serde_json::Value>,
    pub sections: Vec<Section>,
}

#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    #[error("{path}: {message}")]
    Read { path: String, message: String },
    #[error("{path}: schema `{found}`, this wayguard reads `{SCHEMA}`")]
    Schema { path: String, found: String },
}

impl SuiteResults {
    /// Reads a `results.json`; errors name the file and, for a malformed one, the field.
    pub fn read(path: &Path) -> Result<Self, ResultsError> {
        let err = |message: String| ResultsError::Read {
            path: path.display().to_string(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        let found = value.get("schema").and_then(|s| s.as_str()).unwrap_or("");
        if found != SCHEMA {
            return Err(ResultsError::Schema {
                path: path.display().to_string(),
                found: found.to_owned(),
            });
        }
        serde_path_to_error::deserialize(value)
            .map_err(|e| err(format!("field `{}`: {}", e.path(), e.inner())))
    }

    /// The report: what was run, then each section's figures, tables, charts and notes.
    pub fn markdown(&self) -> String {
        let mut md = String::from("# wayguard evaluation report\n\n");
        let _ = writeln!(
            md,
            "`wayguard eval suite` ({} profile) at commit `{}`, {:.1} min. Every figure is in \
             [results.json](results.json) with its interval and n; each section names the \
             command that gives its numbers alone. Reference figures are the reference \
             thesis' (CARLA and Cityscapes, not this simulator): the same quantity, another \
             world.\n",
            self.profile,
            self.commit,
            self.wall_s / 60.0
        );
        md += "| model | shipped at | steps | note |\n|---|---|---|---|\n";
        for (name, manifest) in &self.models {
            let field = |k: &str| {
                manifest
                    .get(k)
                    .map(|v| v.as_str().map_or(v.to_string(), str::to_owned))
                    .unwrap_or_else(|| "-".into())
            };
            let steps = manifest
                .pointer("/checkpoint_state/step")
                .map_or("-".into(), |v| v.to_string());
            let note = if manifest.is_null() { "absent" } else { "" };
            let _ = writeln!(
                md,
                "| {name} | {} | {steps} | {note} |",
                field("shipped_at_commit")
            );
        }
        md += "\n";
        let headline: Vec<String> = HEADLINE
            .iter()
            .filter_map(|(section, key, label)| {
                let s = self.sections.iter().find(|s| s.id == *section)?;
                let f = s.figures.iter().find(|f| f.key == *key)?;
                let ci = f.ci95.map_or(String::new(), |(lo, hi)| {
                    format!(
                        " ({} - {})",
                        number(Some(lo), &f.unit),
                        number(Some(hi), &f.unit)
                    )
                });
                Some(format!(
                    "| {label} | {}{ci} | {} |",
                    number(f.value, &f.unit),
                    f.n
                ))
            })
            .collect();
        if !headline.is_empty() {
            md += "| headline | value (95 % interval) | n |\n|---|---|---|\n";
            md += &headline.join("\n");
            md += "\n\n";
        }
        let missing: Vec<&str> = super::SECTIONS
            .iter()
            .copied()
            .filter(|id| !self.sections.iter().any(|s| s.id == *id))
            .collect();
        if !missing.is_empty() {
            let _ = writeln!(
                md,
                "**Not in this report:** {} (`wayguard eval suite{} --section NAME --out DIR` \
                 adds a section to the results in DIR).\n",
                missing.join(", "),
                if self.profile == "quick" {
                    " --quick"
                } else {
                    ""
                }
            );
        }
        for s in &self.sections {
            let _ = writeln!(md, "## {}\n", s.title);
            let _ = writeln!(
                md,
                "`{}` (seed {}, {:.1} min, commit `{}`)\n",
                s.command,
                s.seed,
                s.wall_s / 60.0,
                &s.commit[..s.commit.len().min(12)]
            );
            if s.figures.iter().any(|f| f.headline) {
                md += "| figure | value | 95 % interval | n | reference |\n|---|---|---|---|---|\n";
                for f in s.figures.iter().filter(|f| f.headline) {
                    let reference = f.reference.as_ref().map_or(String::new(), |r| {
                        format!("{} ({})", number(Some(r.value), &f.unit), r.source)
                    });
                    let _ = writeln!(
                        md,
                        "| {} | {} | {} | {} | {reference} |",
                        f.label,
                        number(f.value, &f.unit),
                        f.ci95.map_or(String::new(), |(lo, hi)| format!(
                            "{} - {}",
                            number(Some(lo), &f.unit),
                            number(Some(hi), &f.unit)
                        )),
                        f.n
                    );
                }
                md += "\n";
            }
            for t in &s.tables {
                md += t;
                md += "\n";
            }
            for c in &s.charts {
                let _ = writeln!(md, "![{c}]({c})\n");
            }
            for n in &s.notes {
                let _ = writeln!(md, "- {n}");
            }
            if !s.notes.is_empty() {
                md += "\n";
            }
        }
        md
    }
}

/// The figures the report opens with: (section, key, label).
const HEADLINE: [(&str, &str, &str); 10] = [
    ("perception", "miou", "perception: mIoU"),
    ("perception", "pq", "perception: PQ"),
    ("perception", "pq_things", "perception: things PQ"),
    ("world-model", "mota", "world model: MOTA"),
    (
        "policy-privileged",
        "all.success_rate",
        "shipped policy, privileged, ground-truth shield: success",
    ),
    (
        "policy-privileged",
        "all.collision_episode_rate",
        "shipped policy, privileged, ground-truth shield: collision episodes",
    ),
    (
        "policy-learned",
        "all.success_rate",
        "shipped policy through the deployed pipeline: success",
    ),
    (
        "policy-learned",
        "all.collision_episode_rate",
        "shipped policy through the deployed pipeline: collision episodes",
    ),
    ("latency", "end_to_end_p95_ms", "pipeline latency, p95"),
    ("latency", "frames_per_s", "pipeline frames per second"),
];

/// A value as the report prints it: percentages for `%` (stored as fractions), else 3
/// significant decimals; `n/a` for a value that does not exist.
fn number(v: Option<f64>, unit: &str) -> String {
    match v {
        None => "n/a".into(),
        Some(v) if unit == "%" => format!("{:.1} %", 100.0 * v),
        Some(v) if v.abs() >= 100.0 => format!("{v:.0}{}", suffix(unit)),
        Some(v) if v.abs() >= 10.0 => format!("{v:.1}{}", suffix(unit)),
        Some(v) => format!("{v:.3}{}", suffix(unit)),
    }
}

fn suffix(unit: &str) -> String {
    if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    }
}

/// One figure in two runs.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Change {
    pub section: String,
    pub key: String,
    pub label: String,
    pub unit: String,
    pub a: Option<f64>,
    pub a_ci95: Option<(f64, f64)>,
    pub b: Option<f64>,
    pub b_ci95: Option<(f64, f64)>,
    /// b - a.
    pub change: Option<f64>,
    /// Both intervals exist and do not overlap.
    pub separated: bool,
    /// Whether the change is for the better (`None` where it cannot be said: no change, no
    /// direction, a missing side).
    pub improved: Option<bool>,
}

/// Every figure of `a` and `b`, matched by section and key, in `a`'s order and then the
/// figures only `b` has.
pub fn compare(a: &SuiteResults, b: &SuiteResults) -> Vec<Change> {
    let index = |r: &SuiteResults| -> BTreeMap<(String, String), (Figure, usize)> {
        let mut m = BTreeMap::new();
        let mut order = 0;
        for s in &r.sections {
            for f in &s.figures {
                m.insert((s.id.clone(), f.key.clone()), (f.clone(), order));
                order += 1;
            }
        }
        m
    };
    let (ia, ib) = (index(a), index(b));
    let mut keys: Vec<(usize, usize, (String, String))> = Vec::new();
    for (k, (_, o)) in &ia {
        keys.push((0, *o, k.clone()));
    }
    for (k, (_, o)) in &ib {
        if !ia.contains_key(k) {
            keys.push((1, *o, k.clone()));
        }
    }
    keys.sort();
    keys.into_iter()
        .map(|(_, _, k)| {
            let fa = ia.get(&k).map(|(f, _)| f);
            let fb = ib.get(&k).map(|(f, _)| f);
            let any = fa.or(fb).expect("the key came from one side");
            let (va, vb) = (fa.and_then(|f| f.value), fb.and_then(|f| f.value));
            let (ca, cb) = (fa.and_then(|f| f.ci95), fb.and_then(|f| f.ci95));
            let change = va.zip(vb).map(|(x, y)| y - x);
            let separated = matches!((ca, cb), (Some(x), Some(y)) if x.1 < y.0 || y.1 < x.0);
            let improved = match (change, any.better) {
                (Some(d), Better::Higher) if d != 0.0 => Some(d > 0.0),
                (Some(d), Better::Lower) if d != 0.0 => Some(d < 0.0),
                _ => None,
            };
            Change {
                section: k.0.clone(),
                key: k.1.clone(),
                label: any.label.clone(),
                unit: any.unit.clone(),
                a: va,
                a_ci95: ca,
                b: vb,
                b_ci95: cb,
                change,
                separated,
                improved,
            }
        })
        .collect()
}

/// The comparison as a Markdown table; `a_name` and `b_name` head its columns.
pub fn compare_markdown(changes: &[Change], a_name: &str, b_name: &str) -> String {
    let mut md = format!(
        "| section | figure | {a_name} | {b_name} | change | intervals separate |\n\
         |---|---|---|---|---|---|\n"
    );
    let with_ci = |v: Option<f64>, ci: Option<(f64, f64)>, unit: &str| match ci {
        Some((lo, hi)) => format!(
            "{} ({} - {})",
            number(v, unit),
            number(Some(lo), unit),
            number(Some(hi), unit)
        ),
        None => number(v, unit),
    };
    for c in changes {
        let change = match (c.change, c.improved) {
            (Some(d), Some(better)) => format!(
                "{:+} {}",
                number(Some(d), &c.unit),
                if better { "better" } else { "worse" }
            ),
            (Some(d), None) => format!("{:+}", number(Some(d), &c.unit)),
            (None, _) => "-".into(),
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} |",
            c.section,
            c.label,
            with_ci(c.a, c.a_ci95, &c.unit),
            with_ci(c.b, c.b_ci95, &c.unit),
            change,
            if c.separated { "yes" } else { "no" }
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figure(key: &str, value: f64, ci: (f64, f64), better: Better) -> Figure {
        Figure {
            key: key.into(),
            label: key.into(),
            value: Some(value),
            ci95: Some(ci),
            n: 100,
            unit: "%".into(),
            better,
            reference: None,
            headline: true,
        }
    }

    fn results(figures: Vec<Figure>) -> SuiteResults {
        SuiteResults {
            schema: SCHEMA.into(),
            profile: "quick".into(),
            commit: "abc".into(),
            wall_s: 1.0,
            run_wall_s: 1.0,
            config: serde_json::Value::Null,
            models: BTreeMap::new(),
            sections: vec![Section {
                id: "policy".into(),
                title: "Policy".into(),
                commit: "abc".into(),
                command: "wayguard eval policy".into(),
                seed: 1,
                wall_s: 1.0,
                figures,
                tables: vec![],
                charts: vec![],
                notes: vec![],
                detail: serde_json::Value::Null,
            }],
        }
    }

    #[test]
    fn compare_matches_figures_and_says_which_changes_separate() {
        let a = results(vec![
            figure("success", 0.80, (0.75, 0.85), Better::Higher),
            figure("collisions", 0.25, (0.20, 0.30), Better::Lower),
        ]);
        let b = results(vec![
            figure("collisions", 0.10, (0.07, 0.14), Better::Lower),
            figure("success", 0.82, (0.77, 0.86), Better::Higher),
            figure("new", 0.5, (0.4, 0.6), Better::Neither),
        ]);
        let c = compare(&a, &b);
        let keys: Vec<&str> = c.iter().map(|c| c.key.as_str()).collect();
        assert_eq!(keys, ["success", "collisions", "new"]);
        assert!(!c[0].separated && c[0].improved == Some(true));
        assert!(c[1].separated && c[1].improved == Some(true));
        assert!((c[1].change.unwrap() + 0.15).abs() < 1e-12);
        assert_eq!((c[2].a, c[2].change, c[2].improved), (None, None, None));
        let md = compare_markdown(&c, "main", "change");
        assert!(
            md.contains("| policy | collisions | 25.0 % (20.0 % - 30.0 %) |"),
            "{md}"
        );
        assert!(md.contains("better | yes |"), "{md}");
    }

    #[test]
    fn results_round_trip_and_another_schema_is_refused() {
        let dir = std::env::temp_dir().join(format!("wayguard-suite-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("results.json");
        let r = results(vec![figure("success", 0.8, (0.7, 0.9), Better::Higher)]);
        std::fs::write(&path, serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(SuiteResults::read(&path).unwrap(), r);
        assert!(
            r.markdown()
                .contains("| success | 80.0 % | 70.0 % - 90.0 % | 100 |")
        );
        let mut v = serde_json::to_value(&r).unwrap();
        v["schema"] = "wayguard-suite/0".into();
        std::fs::write(&path, v.to_string()).unwrap();
        let err = SuiteResults::read(&path).unwrap_err().to_string();
        assert!(
            err.contains("results.json") && err.contains("wayguard-suite/0"),
            "{err}"
        );
        v["schema"] = SCHEMA.into();
        v["sections"][0]["figures"][0]["n"] = "many".into();
        std::fs::write(&path, v.to_string()).unwrap();
        let err = SuiteResults::read(&path).unwrap_err().to_string();
        assert!(err.contains("sections[0].figures[0].n"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
