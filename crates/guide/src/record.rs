//! A run's outputs, written as the advice comes: frames/NNNN.png (each camera frame annotated
//! with what the pipeline saw and decided), cues.jsonl (every message with the haptic
//! patterns it plays), cues.wav (the spatial-audio track), speech.wav (the spoken messages,
//! where espeak-ng is installed), and the tally the run's summary reports. The demo and the
//! guide on recorded frames share it.

use crate::picture::advice_picture;
use crate::{Advice, AudioFrame, AudioTrack, GuideConfig, LatencyReport, Pipeline};
use anyhow::{Context, Result, bail};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Creates `dir` (and `dir/frames`), naming it in the error.
pub fn create_out(dir: &Path) -> Result<PathBuf> {
    if dir.exists() && !dir.is_dir() {
        bail!("--out {}: exists and is not a folder", dir.display());
    }
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).with_context(|| {
        format!(
            "--out {}: cannot create {}",
            dir.display(),
            frames.display()
        )
    })?;
    Ok(frames)
}

/// A message as JSON with the haptic patterns it plays (`haptics`).
pub fn message_json(m: &crate::Message) -> Result<serde_json::Value> {
    let mut v = serde_json::to_value(m)?;
    let patterns: Vec<&str> = crate::haptics::for_message(m)
        .iter()
        .map(|h| h.pattern.name)
        .collect();
    v["haptics"] = serde_json::json!(patterns);
    Ok(v)
}

/// One line of cues.jsonl: the message with the haptic patterns it plays.
fn cue_line(m: &crate::Message) -> Result<String> {
    Ok(serde_json::to_string(&message_json(m)?)?)
}

/// A shield override, for the summaries.
#[derive(serde::Serialize)]
pub struct Intervention {
    pub frame: usize,
    pub t_s: f64,
    pub proposed: String,
    pub executed: String,
    pub stage: String,
    pub reason: String,
}

/// What the advice written so far said, for the summaries.
#[derive(Default)]
struct Tally {
    interventions: Vec<Intervention>,
    /// Decisions (frames) whose advice had guidance unavailable.
    unavailable: usize,
    messages: usize,
}

/// What the summaries of `demo` and `guide` both report of a run, and its wall time.
#[derive(serde::Serialize)]
pub struct RunReport {
    /// The spoken track (speech.wav); `None` without espeak-ng.
    pub speech: Option<crate::speech::SpeechTrack>,
    pub sources: Vec<String>,
    pub latency: LatencyReport,
    pub interventions: Vec<Intervention>,
    pub unavailable_decisions: usize,
    pub messages: usize,
    pub wall_s: f64,
}

/// The outputs of a run of frames through the pipeline, written as the advice comes:
/// frames/NNNN.png (the annotated camera frames), cues.jsonl and cues.wav, with the tally
/// that summary.md reports. `demo` and `guide` share it.
pub struct Recorder {
    frames: PathBuf,
    cues_path: PathBuf,
    cues: std::io::BufWriter<std::fs::File>,
    track: AudioTrack<std::io::BufWriter<std::fs::File>>,
    frame_s: f64,
    tally: Tally,
    /// Every message so far, for the spoken track.
    spoken: Vec<crate::Message>,
    speech_path: PathBuf,
    sample_rate_hz: u32,
    words_per_minute: u32,
}

impl Recorder {
    /// Creates `out` with its frames/ folder, cues.jsonl and cues.wav (as `config` says).
    pub fn create(out: &Path, config: &GuideConfig) -> Result<Self> {
        let frames = create_out(out)?;
        let track =
            AudioTrack::create(&out.join("cues.wav"), config.audio.clone(), config.hazards)?;
        let cues_path = out.join("cues.jsonl");
        let cues = std::io::BufWriter::new(
            std::fs::File::create(&cues_path)
                .with_context(|| format!("cannot create {}", cues_path.display()))?,
        );
        Ok(Self {
            frames,
            cues_path,
            cues,
            track,
            frame_s: config.audio.frame_s,
            tally: Tally::default(),
            spoken: Vec::new(),
            speech_path: out.join("speech.wav"),
            sample_rate_hz: config.audio.sample_rate_hz,
            words_per_minute: (config.cues.speech_words_per_s * 60.0).round() as u32,
        })
    }

    /// Writes the advice for camera frame number `index` (`rgb`, `width` x `height`): its
    /// picture as frames/`index`.png and its messages as cue lines, and counts it.
    pub fn advice(
        &mut self,
        index: usize,
        rgb: &[u8],
        width: usize,
        height: usize,
        advice: &Advice,
    ) -> Result<()> {
        let pic = advice_picture(rgb, width, height, advice);
        wayguard_core::image::write_rgb(
            &self.frames.join(format!("{index:04}.png")),
            pic.width,
            pic.height,
            &pic.rgb,
        )?;
        for m in &advice.messages {
            writeln!(self.cues, "{}", cue_line(m)?)
                .with_context(|| format!("cannot write {}", self.cues_path.display()))?;
        }
        self.spoken.extend(advice.messages.iter().cloned());
        let t = &mut self.tally;
        t.messages += advice.messages.len();
        t.unavailable += usize::from(!advice.health.available);
        if let (Some(d), Some(reason)) = (&advice.decision, &advice.shield_reason) {
            t.interventions.push(Intervention {
                frame: index,
                t_s: advice.t_s,
                proposed: d.proposed.name().into(),
                executed: advice.executed.name().into(),
                stage: d.stage.map_or("-", |s| s.name()).into(),
                reason: reason.clone(),
            });
        }
        Ok(())
    }

    /// Extends the audio track to `until_s` (whole audio frames, so up to one frame past it)
    /// sounding `frame`: each advice sounds until the next.
    pub fn sound_until(&mut self, frame: &AudioFrame, until_s: f64) -> Result<()> {
        while (self.track.frames() as f64) * self.frame_s < until_s - 1e-9 {
            self.track.push_frame(frame)?;
        }
        Ok(())
    }

    /// Flushes the cue lines, closes the audio track and reports the run of `pipeline`
    /// (whose stages `sources` describe), begun at `started`.
    pub fn finish(
        mut self,
        pipeline: &Pipeline,
        sources: Vec<String>,
        started: std::time::Instant,
    ) -> Result<RunReport> {
        self.cues
            .flush()
            .with_context(|| format!("cannot write {}", self.cues_path.display()))?;
        let duration_s = self.track.frames() as f64 * self.frame_s;
        self.track.finish()?;
        let speech = crate::speech::write_track(
            &self.spoken,
            duration_s,
            self.sample_rate_hz,
            self.words_per_minute,
            &self.speech_path,
        )?;
        let t = self.tally;
        Ok(RunReport {
            speech,
            sources,
            latency: pipeline.latency(),
            interventions: t.interventions,
            unavailable_decisions: t.unavailable,
            messages: t.messages,
            wall_s: started.elapsed().as_secs_f64(),
        })
    }
}
