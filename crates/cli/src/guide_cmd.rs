//! `wayguard guide`: the guide's real-time pipeline on a folder of recorded camera frames
//! (real footage, no simulator), with the demo's outputs but the map: annotated frames, the
//! spoken cues, the audio track and a summary.
//!
//! Recorded frames carry nothing but pixels, so every stage must work from them alone:
//! perception is the trained network (there is no ground truth), the proposal is constant
//! FORWARD, and the camera mount is the guide config's `[camera]`.

use crate::demo_cmd::{ConfigArgs, summary_sections, write_summary};
use anyhow::{Context, Result, bail};
use clap::Args;
use std::fmt::Write as _;
use std::path::PathBuf;
use wayguard_guide::assemble::{RecordedStages, recorded_pipeline};
use wayguard_guide::footage::{self, Skipped, list_images, run_folder};
use wayguard_guide::record::{Recorder, RunReport};

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    wayguard guide --frames walk/ --out guide-out --fps 10 --guide-config my-camera.toml\n  \
    ffmpeg -i walk.mp4 -f rawvideo -pix_fmt rgb24 -s 512x260 - | \\\n    \
    wayguard guide --stdin 512x260 --fps 25 > advice.jsonl\n\n\
    my-camera.toml sets the mount of the camera that recorded walk/, e.g.\n  \
    [camera]\n  height_m = 1.5\n  pitch_deg = -10.0\n  hfov_deg = 70.0")]
pub struct GuideArgs {
    /// Folder of camera frames: every .png, .jpg and .jpeg directly in it, in file-name
    /// order, of any size from 128 x 64 up (the network resizes). Unreadable images and
    /// smaller ones are skipped with a warning; a folder with no usable image is an error.
    #[arg(long, required_unless_present = "stdin", conflicts_with = "stdin")]
    frames: Option<PathBuf>,
    /// Read raw frames from standard input instead, for embedding in another program: each
    /// frame WIDTHxHEIGHT (at least 128x64) interleaved 8-bit RGB (width * height * 3 bytes,
    /// no header), until end of input. One JSON line of advice per frame goes to standard
    /// output (frame, t_s, executed, proposed, shield_reason, available, reason, messages
    /// with their haptic patterns), written by a separate thread so that a slow reader never
    /// stalls the loop; notes and the closing summary go to standard error; nothing is
    /// written to --out. A stream that ends abnormally (a frame cut short, a read error, no
    /// frame at all) ends with an advice line that says STOP, guidance unavailable and why,
    /// and the command fails.
    #[arg(long, value_name = "WIDTHxHEIGHT")]
    stdin: Option<String>,
    /// Output folder: frames/NNNN.png (NNNN: the image's place in --frames), cues.jsonl,
    /// cues.wav, summary.md, and speech.wav where espeak-ng is on PATH.
    #[arg(long, default_value = "guide-out")]
    out: PathBuf,
    /// Frame rate of the footage: image i (skipped ones count) is at t = i / fps seconds,
    /// and each frame is one decision.
    #[arg(long, default_value_t = 4.0)]
    fps: f64,
    /// Apply the real-time rule: a frame that arrives (at i / fps) while the pipeline is
    /// still busy with the previous one (its measured wall time) is dropped, as on a live
    /// camera. Off by default: every frame is processed, whatever it costs. Replaces
    /// pipeline.real_time of the guide config.
    #[arg(long)]
    real_time: bool,
    /// Folder of the models: perception/perception.safetensors (required: recorded frames
    /// have no ground truth), perception/signals.safetensors (optional: traffic-light
    /// states) and forecast/forecast.safetensors (optional: the copy-last baseline
    /// otherwise).
    #[arg(long, default_value = "models")]
    models: PathBuf,
    #[command(flatten)]
    configs: ConfigArgs,
}

/// What the run did, for summary.md and `--json`.
#[derive(serde::Serialize)]
struct GuideSummary {
    frames_dir: String,
    images: usize,
    fps: f64,
    footage_s: f64,
    real_time: bool,
    other_files: usize,
    skipped: Vec<Skipped>,
    #[serde(flatten)]
    run: RunReport,
}

impl GuideArgs {
    /// The stages these arguments name, for recorded frames.
    fn recorded(&self) -> Result<RecordedStages> {
        let (config, shield) = self.configs.load()?;
        Ok(RecordedStages {
            config,
            shield,
            models: self.models.clone(),
            runtime: self.configs.runtime,
            real_time: self.real_time,
        })
    }
}

pub fn guide(a: GuideArgs, json: bool) -> Result<()> {
    let started = std::time::Instant::now();
    if !(a.fps.is_finite() && a.fps > 0.0) {
        bail!(
            "--fps must be a positive number of frames per second, got {}",
            a.fps
        );
    }
    let frames_dir = match (&a.frames, &a.stdin) {
        (_, Some(size)) => return guide_stdin(&a, size),
        (Some(dir), None) => dir,
        (None, None) => bail!("give --frames DIR or --stdin WIDTHxHEIGHT"),
    };
    let folder = || format!("--frames {}", frames_dir.display());
    let (images, other_files) = list_images(frames_dir).with_context(folder)?;
    let (mut pipeline, notes) = recorded_pipeline(&a.recorded()?, a.fps)?;
    // One walk; a fixed seed keeps the shield's draws (selection = "sample") repeatable.
    pipeline.reset(0);
    if !json {
        for n in &notes {
            println!("{n}");
        }
    }
    let mut recorder = Recorder::create(&a.out, pipeline.config())?;
    let bar = crate::common::progress(images.len() as u64, "guide", json);
    let skipped = run_folder(
        &mut pipeline,
        &mut recorder,
        &images,
        a.fps,
        &mut |path, reason| {
            bar.suspend(|| eprintln!("warning: {}: {reason}; skipped", path.display()))
        },
        &mut || bar.inc(1),
    )
    .with_context(folder);
    bar.finish_and_clear();
    let skipped = skipped?;
    let run = recorder.finish(&pipeline, notes, started)?;
    let summary = GuideSummary {
        frames_dir: frames_dir.display().to_string(),
        images: images.len(),
        fps: a.fps,
        footage_s: images.len() as f64 / a.fps,
        real_time: a.real_time,
        other_files,
        skipped,
        run,
    };
    write_summary(&a.out, &summary_markdown(&summary), &summary, json)?;
    if !json {
        let r = &summary.run;
        println!(
            "{} images ({:.2} s of footage, {:.1} s wall): {} processed, {} dropped, {} \
             skipped; {} interventions, {} messages; end to end p50 {:.1} ms, p95 {:.1} ms",
            summary.images,
            summary.footage_s,
            r.wall_s,
            r.latency.processed,
            r.latency.dropped,
            summary.skipped.len(),
            r.interventions.len(),
            r.messages,
            r.latency.end_to_end.p50_ms,
            r.latency.end_to_end.p95_ms
        );
        println!(
            "wrote {} (frames/, cues.jsonl, cues.wav, speech.wav with espeak-ng, summary.md)",
            a.out.display()
        );
    }
    Ok(())
}

/// `--stdin`: raw frames in, one JSON line of advice out per frame.
fn guide_stdin(a: &GuideArgs, size: &str) -> Result<()> {
    stream(a, size, std::io::stdin().lock(), std::io::stdout()).map(|_| ())
}

/// Raw frames of `size` from `input` through a pipeline for recorded frames, one JSON line of
/// advice a frame to `output` ([`footage::stream`]); the number of frames.
fn stream(
    a: &GuideArgs,
    size: &str,
    input: impl std::io::Read,
    output: impl std::io::Write + Send + 'static,
) -> Result<usize> {
    let (width, height) =
        crate::common::parse_size(size).with_context(|| format!("--stdin {size}"))?;
    let (min_w, min_h) = (
        wayguard_guide::watchdog::MIN_FRAME_WIDTH,
        wayguard_guide::watchdog::MIN_FRAME_HEIGHT,
    );
    if width < min_w || height < min_h {
        bail!("--stdin {size}: frames must be at least {min_w}x{min_h}");
    }
    let (mut pipeline, notes) = recorded_pipeline(&a.recorded()?, a.fps)?;
    pipeline.reset(0);
    for n in &notes {
        eprintln!("{n}");
    }
    let frames = footage::stream(&mut pipeline, (width, height), a.fps, input, output)?;
    let l = pipeline.latency();
    eprintln!(
        "{frames} frames: {} processed, {} dropped; end to end p50 {:.1} ms, p95 {:.1} ms",
        l.processed, l.dropped, l.end_to_end.p50_ms, l.end_to_end.p95_ms
    );
    Ok(frames)
}

fn summary_markdown(s: &GuideSummary) -> String {
    let mut out = String::new();
    let l = &s.run.latency;
    let _ = writeln!(out, "# wayguard guide: {}\n", s.frames_dir);
    let _ = writeln!(
        out,
        "- footage: {} images at {} frames/s ({:.2} s; image i at t = i / {}); {} other files \
         ignored",
        s.images, s.fps, s.footage_s, s.fps, s.other_files
    );
    let _ = writeln!(
        out,
        "- frames processed: {}; dropped by the real-time rule: {} ({}); skipped: {}",
        l.processed,
        l.dropped,
        if s.real_time { "on" } else { "off" },
        s.skipped.len()
    );
    summary_sections(&mut out, &s.run, "Decoding the image files is not counted.");
    let _ = writeln!(out, "\n## Skipped images ({})\n", s.skipped.len());
    if s.skipped.is_empty() {
        let _ = writeln!(out, "None: every image became a frame.");
        return out;
    }
    let _ = writeln!(
        out,
        "Each is a frame the camera never delivered: the advice in force stays, and the next \
         frame's watchdog check sees the gap.\n"
    );
    let _ = writeln!(out, "| frame | file | reason |");
    let _ = writeln!(out, "|---|---|---|");
    for k in &s.skipped {
        let _ = writeln!(
            out,
            "| {:04} | {} | {} |",
            k.frame,
            k.file.replace('|', "/"),
            k.reason.replace('|', "/")
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use std::path::Path;
    use wayguard_core::image::{write_gray8, write_rgb};
    use wayguard_guide::assemble::perception_model;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: GuideArgs,
    }

    /// The command's arguments as a user would type them.
    fn args(frames: &Path, out: &Path, models: &Path, more: &[&str]) -> GuideArgs {
        let paths = [frames, out, models].map(|p| p.display().to_string());
        let flags = ["--frames", "--out", "--models"];
        let words = flags.iter().zip(&paths).flat_map(|(f, p)| [*f, p.as_str()]);
        Cli::try_parse_from(
            ["guide"]
                .into_iter()
                .chain(words)
                .chain(more.iter().copied()),
        )
        .unwrap()
        .args
    }

    /// A fresh scratch folder for one test.
    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("wayguard-guide-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A models folder with an untrained tiny perception network and nothing else.
    fn tiny_models(dir: &Path) -> PathBuf {
        let models = dir.join("models");
        let config = wayguard_vision::ModelConfig::tiny();
        let net = config.init(&wayguard_vision::Device::flex());
        let path = perception_model(&models);
        wayguard_vision::checkpoint::save(&net, &config, &path, false).unwrap();
        models
    }

    /// An image the watchdog accepts, at the smallest size the guide takes.
    fn street() -> Vec<u8> {
        wayguard_guide::testkit::street_like(128, 64, 0)
    }

    #[test]
    fn a_folder_with_bad_images_gives_every_output_and_names_what_it_skipped() {
        let dir = scratch("run");
        let models = tiny_models(&dir);
        let frames = dir.join("frames");
        std::fs::create_dir_all(&frames).unwrap();
        write_rgb(&frames.join("0000.png"), 128, 64, &street()).unwrap();
        std::fs::write(frames.join("0001.png"), b"not a PNG").unwrap();
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 90)
            .encode(&street(), 128, 64, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        std::fs::write(frames.join("0002.JPG"), jpeg).unwrap();
        write_rgb(&frames.join("0003.png"), 8, 8, &[128; 192]).unwrap();
        // The smallest frame the pipeline takes, in grey.
        let grey: Vec<u8> = street().chunks_exact(3).map(|p| p[1]).collect();
        write_gray8(&frames.join("0004.png"), 128, 64, &grey).unwrap();
        std::fs::write(frames.join("notes.txt"), "not an image").unwrap();
        let out = dir.join("out");
        guide(args(&frames, &out, &models, &[]), true).unwrap();

        for f in ["0000", "0002", "0004"] {
            assert!(out.join(format!("frames/{f}.png")).is_file(), "{f} missing");
        }
        for f in ["0001", "0003"] {
            assert!(!out.join(format!("frames/{f}.png")).exists(), "{f} written");
        }
        assert!(out.join("cues.jsonl").is_file());
        let wav = hound::WavReader::open(out.join("cues.wav")).unwrap();
        let seconds = wav.duration() as f64 / wav.spec().sample_rate as f64;
        // Five images at 4 frames/s are 1.25 s, in whole audio frames of 0.1 s.
        assert!((seconds - 1.3).abs() < 1e-9, "{seconds}");
        let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
        for needle in [
            "## Skipped images (2)",
            "| 0001 | 0001.png | not a readable PNG",
            "| 0003 | 0003.png | frame of 8 x 8 is smaller than the guide accepts (at least 128 x 64)",
            "frames processed: 3; dropped by the real-time rule: 0 (off); skipped: 2",
            "1 other files ignored",
            "perception: learned",
            "copy_last",
            "constant FORWARD",
            "end to end",
        ] {
            assert!(md.contains(needle), "{needle:?} not in\n{md}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn raw_frames_on_stdin_give_one_advice_line_each_and_an_abnormal_end_says_stop() {
        let dir = scratch("stdin");
        let models = tiny_models(&dir);
        let a = Cli::try_parse_from([
            "guide",
            "--stdin",
            "128x64",
            "--models",
            &models.display().to_string(),
        ])
        .unwrap()
        .args;
        let frame = street();
        let three: Vec<u8> = frame.iter().chain(&frame).chain(&frame).copied().collect();
        let lines = dir.join("advice.jsonl");
        let out = || std::fs::File::create(&lines).unwrap();
        assert_eq!(stream(&a, "128x64", three.as_slice(), out()).unwrap(), 3);
        let text = std::fs::read_to_string(&lines).unwrap();
        let parsed: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(parsed.len(), 3);
        for (i, v) in parsed.iter().enumerate() {
            assert_eq!(v["frame"], i);
            assert!((v["t_s"].as_f64().unwrap() - i as f64 / 4.0).abs() < 1e-9);
            for key in ["executed", "available", "reason", "messages"] {
                assert!(v.get(key).is_some(), "{key} missing in {v}");
            }
        }
        // An untrained network is unsure of everything: the fail-safe says STOP.
        assert_eq!(parsed[0]["executed"], "stop");

        // A frame cut short, and a stream with no frame at all: an error, and the last line
        // of advice says STOP, guidance unavailable and why.
        let last_line = || {
            let text = std::fs::read_to_string(&lines).unwrap();
            let lines: Vec<serde_json::Value> = text
                .lines()
                .map(|l| serde_json::from_str(l).unwrap())
                .collect();
            (lines.len(), lines.last().cloned().unwrap())
        };
        let cut = &three[..2 * frame.len() + 100];
        let e = format!("{:#}", stream(&a, "128x64", cut, out()).unwrap_err());
        assert!(
            e.contains("frame 2 cut short") && e.contains("100 of 24576"),
            "{e}"
        );
        let (n, last) = last_line();
        assert_eq!(n, 3);
        assert_eq!(
            (&last["executed"], &last["available"]),
            (&"stop".into(), &false.into())
        );
        let reason = last["reason"].as_str().unwrap();
        assert!(
            reason.starts_with("guidance unavailable: camera lost") && reason.contains("cut short"),
            "{reason}"
        );
        let e = format!("{:#}", stream(&a, "128x64", &[][..], out()).unwrap_err());
        assert!(e.contains("no frames"), "{e}");
        let (n, last) = last_line();
        assert_eq!((n, &last["executed"]), (1, &"stop".into()));
        assert!(
            last["reason"].as_str().unwrap().contains("no frames"),
            "{last}"
        );
        for (size, needle) in [("128by64", "--stdin 128by64"), ("64x32", "at least 128x64")] {
            let e = format!(
                "{:#}",
                stream(&a, size, three.as_slice(), out()).unwrap_err()
            );
            assert!(e.contains(needle), "{e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_folders_models_and_rates_are_refused_by_name() {
        let dir = scratch("errors");
        let empty = dir.join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        let out = dir.join("out");
        let models = dir.join("no-models");
        let error = |a: GuideArgs| format!("{:#}", guide(a, true).unwrap_err());

        let e = error(args(&empty, &out, &models, &[]));
        assert!(
            e.contains(&empty.display().to_string()) && e.contains("no PNG"),
            "{e}"
        );
        std::fs::write(empty.join("readme.txt"), "x").unwrap();
        let e = error(args(&empty, &out, &models, &[]));
        assert!(e.contains("1 other files"), "{e}");
        let missing = dir.join("missing");
        let e = error(args(&missing, &out, &models, &[]));
        assert!(e.contains(&missing.display().to_string()), "{e}");

        let frames = dir.join("frames");
        std::fs::create_dir_all(&frames).unwrap();
        write_rgb(&frames.join("a.png"), 128, 64, &street()).unwrap();
        let e = error(args(&frames, &out, &models, &[]));
        let model = perception_model(&models);
        assert!(
            e.contains(&model.display().to_string()) && e.contains("trained perception network"),
            "{e}"
        );
        let e = error(args(&frames, &out, &models, &["--fps", "2"]));
        assert!(e.contains("max_frame_gap_s"), "{e}");
        let e = error(args(&frames, &out, &models, &["--fps", "0"]));
        assert!(e.contains("--fps"), "{e}");
        assert!(
            !out.exists(),
            "nothing is written before the inputs are checked"
        );

        // Footage of which no image can be used is an error, not a run of nothing.
        let broken = dir.join("broken");
        std::fs::create_dir_all(&broken).unwrap();
        std::fs::write(broken.join("0.png"), b"not a PNG").unwrap();
        write_rgb(&broken.join("1.png"), 8, 8, &[128; 192]).unwrap();
        let e = error(args(&broken, &out, &tiny_models(&dir), &[]));
        assert!(
            e.contains("none of the 2 images could be used") && e.contains("0.png"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
