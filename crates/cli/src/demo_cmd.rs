//! `wayguard demo` and `wayguard bench guide`: one simulator episode (or a run of frames)
//! through the guide's real-time pipeline, camera frame to cue (`wayguard_guide::demo` and
//! `wayguard_eval::bench::bench_guide` run them; this prints them). The stage arguments and
//! the summary's sections ([`summary_sections`]) serve `wayguard guide` too.

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use wayguard_eval::rollout::PolicySource;
use wayguard_guide::assemble::{CAMERA_HEIGHT, CAMERA_WIDTH, LiveStages, PerceptionChoice};
use wayguard_guide::demo::DemoSummary;
use wayguard_guide::record::RunReport;
use wayguard_guide::{GuideConfig, LatencyReport};
use wayguard_shield::ShieldConfig;
use wayguard_sim::Scenario;
use wayguard_sim::episode::EpisodeStats;

/// Where the stages' models and settings come from.
#[derive(Args)]
pub struct StageArgs {
    /// Folder of the shipped models: perception/perception.safetensors (with
    /// perception/signals.safetensors for traffic lights) and forecast/forecast.safetensors.
    /// Without the perception model the simulator's exact labels stand in (ground truth,
    /// privileged); without the forecast model the copy-last baseline does.
    #[arg(long, default_value = "models")]
    pub(crate) models: PathBuf,
    /// The proposal the shield judges: a simulator baseline (heuristic: the classical planner)
    /// or a trained policy file (`wayguard train policy`), whose logits the shield reads. Both
    /// read the simulator's state (privileged).
    #[arg(long, default_value = "heuristic")]
    pub(crate) policy: String,
    /// What the policy reads: privileged (the simulator's state of every road user and
    /// signal) or learned (the road users and signal perception sees, tracked between frames;
    /// the route from navigation).
    #[arg(long, default_value = "privileged", value_parser = ["privileged", "learned"])]
    pub(crate) obs: String,
    /// Perception: learned (the shipped network, where models/ has it) or ground-truth (the
    /// simulator's exact labels, privileged: the other stages as they would run with perfect
    /// perception).
    #[arg(long, default_value = "learned", value_parser = ["learned", "ground-truth"])]
    pub(crate) perception: String,
    #[command(flatten)]
    pub(crate) configs: ConfigArgs,
}

/// The guide's and the shield's settings.
#[derive(Args)]
pub struct ConfigArgs {
    /// TOML file merged over configs/guide.toml.
    #[arg(long)]
    pub(crate) guide_config: Option<PathBuf>,
    /// Shield preset: tuned (thresholds 0.2 / 0.6) or spec (0.1 / 0.5).
    #[arg(long, default_value = "tuned")]
    pub(crate) shield_preset: String,
    /// Engine that runs the perception network: flex (burn, pure Rust), onnx (the same
    /// network exported in memory and run by ONNX Runtime, loaded from ORT_DYLIB_PATH or a
    /// pip-installed onnxruntime; several times faster on a CPU), or auto (onnx where ONNX
    /// Runtime loads, else flex).
    #[arg(long, default_value = "auto")]
    pub(crate) runtime: wayguard_vision::onnx_runtime::Runtime,
}

impl StageArgs {
    /// The stages these arguments name, for a live simulation.
    pub(crate) fn live(&self) -> Result<LiveStages> {
        let (config, shield) = self.configs.load()?;
        let policy = PolicySource::parse(&self.policy)?;
        Ok(LiveStages {
            config,
            shield,
            models: self.models.clone(),
            perception: match self.perception.as_str() {
                "learned" => PerceptionChoice::Learned,
                _ => PerceptionChoice::GroundTruth,
            },
            runtime: self.configs.runtime,
            policy: Box::new(move |params| policy.make(params)),
            learned_observation: self.obs == "learned",
        })
    }
}

impl ConfigArgs {
    pub(crate) fn load(&self) -> Result<(GuideConfig, ShieldConfig)> {
        Ok((
            GuideConfig::load(self.guide_config.as_deref())?,
            ShieldConfig::load(&self.shield_preset, None)?,
        ))
    }
}

#[derive(Args)]
pub struct DemoArgs {
    /// Scenario preset (see `wayguard sim scenarios`).
    #[arg(long, default_value = "signalized-crossing")]
    scenario: String,
    /// Seed: the episode is episode 0 of `sim run --seed <seed>`.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder: frames/NNNN.png, map.png, cues.jsonl, cues.wav, summary.md, and
    /// speech.wav where espeak-ng is on PATH.
    #[arg(long, default_value = "demo-out")]
    out: PathBuf,
    /// Stop after this many decisions (default: when the episode ends).
    #[arg(long)]
    max_decisions: Option<usize>,
    #[command(flatten)]
    stages: StageArgs,
}

#[derive(Args)]
pub struct BenchGuideArgs {
    /// Scenario whose episodes give the frames.
    #[arg(long, default_value = "signalized-crossing")]
    scenario: String,
    /// Frames to time (every one is processed: the real-time rule is off).
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Base seed of the episodes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    stages: StageArgs,
}

/// Writes `markdown` to `out`/summary.md and, with `--json`, prints `summary`.
pub(crate) fn write_summary(
    out: &Path,
    markdown: &str,
    summary: &impl serde::Serialize,
    json: bool,
) -> Result<()> {
    let md = out.join("summary.md");
    std::fs::write(&md, markdown).with_context(|| format!("cannot write {}", md.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(summary)?);
    }
    Ok(())
}

pub fn demo(a: DemoArgs, json: bool) -> Result<()> {
    let scenario = Scenario::load(&a.scenario, None)?;
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("demo {spinner} {pos} decisions, {msg} ({elapsed})")
            .expect("valid template"),
    );
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let (summary, stats) = wayguard_guide::demo::run(
        &a.stages.live()?,
        scenario,
        a.seed,
        &a.out,
        a.max_decisions,
        |notes| {
            if !json {
                for n in notes {
                    println!("{n}");
                }
            }
        },
        |decisions, t| {
            bar.set_position(decisions as u64);
            bar.set_message(format!("t = {t:.1} s"));
        },
    )?;
    bar.finish_and_clear();
    write_summary(&a.out, &summary_markdown(&summary, &stats), &summary, json)?;
    if !json {
        let r = &summary.run;
        println!(
            "{} decisions ({:.1} s simulated, {:.1} s wall): {}; {} interventions, {} messages, \
             {} frames dropped; end to end p50 {:.1} ms, p95 {:.1} ms",
            summary.decisions,
            summary.simulated_s,
            r.wall_s,
            summary.outcome,
            r.interventions.len(),
            r.messages,
            r.latency.dropped,
            r.latency.end_to_end.p50_ms,
            r.latency.end_to_end.p95_ms
        );
        println!(
            "wrote {} (frames/, map.png, cues.jsonl, cues.wav, speech.wav with espeak-ng, summary.md)",
            a.out.display()
        );
    }
    Ok(())
}

fn latency_table(out: &mut String, l: &LatencyReport) {
    let _ = writeln!(out, "| stage | frames | p50 ms | p95 ms | max ms |");
    let _ = writeln!(out, "|---|---|---|---|---|");
    for s in &l.stages {
        let _ = writeln!(
            out,
            "| {} | {} | {:.2} | {:.2} | {:.2} |",
            s.stage.name(),
            s.latency.frames,
            s.latency.p50_ms,
            s.latency.p95_ms,
            s.latency.max_ms
        );
    }
    let e = &l.end_to_end;
    let _ = writeln!(
        out,
        "| **end to end** | {} | {:.2} | {:.2} | {:.2} |",
        e.frames, e.p50_ms, e.p95_ms, e.max_ms
    );
}

/// The sections of summary.md that `demo` and `guide` share: the stage sources, the latency
/// (`uncounted` says what the frames cost before the pipeline, which is not timed) and the
/// shield's interventions.
pub(crate) fn summary_sections(out: &mut String, run: &RunReport, uncounted: &str) {
    let _ = writeln!(
        out,
        "- messages spoken: {}; decisions with guidance unavailable: {}",
        run.messages, run.unavailable_decisions
    );
    let _ = match &run.speech {
        Some(s) => writeln!(
            out,
            "- speech.wav: the messages spoken by {} ({} cut by a more urgent one or the end)",
            wayguard_guide::speech::ESPEAK,
            s.cut
        ),
        None => writeln!(
            out,
            "- no speech.wav: {} is not on PATH (the messages' text and times are in \
             cues.jsonl)",
            wayguard_guide::speech::ESPEAK
        ),
    };
    let _ = writeln!(out, "- wall time: {:.1} s\n", run.wall_s);
    let _ = writeln!(out, "## Stage sources\n");
    for n in &run.sources {
        let _ = writeln!(out, "- {n}");
    }
    let l = &run.latency;
    let _ = writeln!(
        out,
        "\n## Latency\n\nBudget {:.0} ms end to end: {} of {} processed frames over it; {} \
         frames dropped by the real-time rule (arrived while the pipeline was busy). \
         {uncounted}\n",
        l.budget_ms, l.over_budget, l.processed, l.dropped
    );
    latency_table(out, l);
    let interventions = &run.interventions;
    let _ = writeln!(out, "\n## Shield interventions ({})\n", interventions.len());
    if interventions.is_empty() {
        let _ = writeln!(out, "None: every proposal was executed.");
    } else {
        let _ = writeln!(
            out,
            "| frame | t s | proposed | executed | stage | reason |"
        );
        let _ = writeln!(out, "|---|---|---|---|---|---|");
        for i in interventions {
            let _ = writeln!(
                out,
                "| {:04} | {:.2} | {} | {} | {} | {} |",
                i.frame,
                i.t_s,
                i.proposed,
                i.executed,
                i.stage,
                i.reason.replace('|', "/")
            );
        }
    }
}

fn summary_markdown(s: &DemoSummary, st: &EpisodeStats) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# wayguard demo: {}, seed {}\n", s.scenario, s.seed);
    let _ = writeln!(
        out,
        "- outcome: {} after {} decisions ({:.1} s simulated; {:.1} m walked of a {:.1} m \
         route; collisions {}, TTC conflicts {})",
        s.outcome,
        s.decisions,
        s.simulated_s,
        st.distance_m,
        st.route_length_m,
        st.collisions(),
        st.ttc_conflicts
    );
    summary_sections(
        &mut out,
        &s.run,
        "The simulator's rendering is not counted.",
    );
    out
}

pub fn bench(a: BenchGuideArgs, json: bool) -> Result<()> {
    let scenario = Scenario::load(&a.scenario, None)?;
    let bar = crate::common::progress(a.frames as u64, "bench guide", json);
    let b =
        wayguard_eval::bench::bench_guide(&a.stages.live()?, scenario, a.frames, a.seed, || {
            bar.inc(1)
        })?;
    bar.finish_and_clear();
    let (l, fps, notes) = (b.latency, b.fps, b.sources);
    let rss = wayguard_eval::bench::peak_rss_mib();
    if json {
        let stages: serde_json::Map<String, serde_json::Value> = l
            .stages
            .iter()
            .map(|s| {
                (
                    s.stage.name().to_owned(),
                    serde_json::json!({
                        "p50_ms": s.latency.p50_ms,
                        "p95_ms": s.latency.p95_ms,
                        "max_ms": s.latency.max_ms,
                        "frames": s.latency.frames,
                    }),
                )
            })
            .collect();
        let out = serde_json::json!({
            "scenario": b.scenario,
            "frames": l.processed,
            "width": CAMERA_WIDTH,
            "height": CAMERA_HEIGHT,
            "p50_ms": l.end_to_end.p50_ms,
            "p95_ms": l.end_to_end.p95_ms,
            "max_ms": l.end_to_end.max_ms,
            "fps": fps,
            "peak_rss_mib": rss,
            "stages": stages,
            "sources": notes,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    for n in &notes {
        println!("{n}");
    }
    println!(
        "{} frames of {}x{} from {} (rendering not counted), one thread of the pipeline",
        l.processed, CAMERA_WIDTH, CAMERA_HEIGHT, b.scenario
    );
    let mut table = String::new();
    latency_table(&mut table, &l);
    print!("{table}");
    println!(
        "{fps:.1} frames/s; peak RSS {}",
        rss.map_or("unknown".into(), |m| format!("{m:.0} MiB"))
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_demo_writes_every_output() {
        let dir = std::env::temp_dir().join(format!("wayguard-demo-cli-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let args = |out: PathBuf| DemoArgs {
            scenario: "signalized-crossing".into(),
            seed: 1,
            out,
            max_decisions: Some(3),
            stages: StageArgs {
                // No models there: ground-truth perception and copy-last, whatever ships.
                models: dir.join("no-models"),
                policy: "heuristic".into(),
                obs: "privileged".into(),
                perception: "learned".into(),
                configs: ConfigArgs {
                    guide_config: None,
                    shield_preset: "tuned".into(),
                    runtime: wayguard_vision::onnx_runtime::Runtime::Auto,
                },
            },
        };
        demo(args(dir.join("out")), true).unwrap();
        let out = dir.join("out");
        for f in [
            "frames/0000.png",
            "frames/0002.png",
            "map.png",
            "cues.jsonl",
            "cues.wav",
            "summary.md",
        ] {
            assert!(out.join(f).is_file(), "{f} missing");
        }
        assert!(!out.join("frames/0003.png").exists());
        let wav = hound_len(&out.join("cues.wav"));
        // Three decisions of 0.25 s in frames of 0.1 s: 0.8 s of audio.
        assert!((wav - 0.8).abs() < 1e-9, "{wav}");
        let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(
            md.contains("ground truth") && md.contains("copy_last"),
            "{md}"
        );
        assert!(md.contains("end to end"), "{md}");
        // An --out that is a file is refused by name.
        let file = dir.join("a-file");
        std::fs::write(&file, "x").unwrap();
        let e = demo(args(file), true).unwrap_err();
        assert!(format!("{e:#}").contains("a-file"), "{e:#}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Seconds of audio in a WAV file, from its header.
    fn hound_len(path: &Path) -> f64 {
        let bytes = std::fs::read(path).unwrap();
        // A canonical 44-byte header: sample rate at 24, data size at 40, 2 channels x 16 bits.
        let rate = u32::from_le_bytes(bytes[24..28].try_into().unwrap()) as f64;
        let data = u32::from_le_bytes(bytes[40..44].try_into().unwrap()) as f64;
        data / 4.0 / rate
    }
}
