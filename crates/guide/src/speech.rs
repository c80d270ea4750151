//! Spoken cues: the cue policy's messages synthesised by `espeak-ng` (when it is on PATH) into
//! one WAV track at the audio track's rate, each message at the time it was issued, so the
//! recording can be listened to as the person would hear it. Speech is optional: without
//! espeak-ng nothing is written and the text and timing stay in cues.jsonl.
//!
//! Playback follows the cue policy's rules: a message that interrupts (a more urgent class)
//! cuts the one playing; any other waits until the voice is free, as a screen reader's queue
//! does.

use crate::GuideError;
use crate::cues::Message;
use std::path::Path;
use std::process::Command;

/// The speech synthesiser's program name.
pub const ESPEAK: &str = "espeak-ng";

/// Whether espeak-ng can be run here.
pub fn available() -> bool {
    Command::new(ESPEAK)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// One message spoken by espeak-ng at `words_per_minute`, as mono samples in -1..1 at
/// espeak's own rate, with that rate.
fn synthesise(text: &str, words_per_minute: u32) -> Result<(Vec<f32>, u32), String> {
    let out = Command::new(ESPEAK)
        .args(["--stdout", "-s", &words_per_minute.to_string(), "--", text])
        .output()
        .map_err(|e| format!("cannot run {ESPEAK}: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "{ESPEAK} failed on {text:?}: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let mut wav = hound::WavReader::new(std::io::Cursor::new(out.stdout))
        .map_err(|e| format!("{ESPEAK} output for {text:?}: {e}"))?;
    let spec = wav.spec();
    let channels = spec.channels.max(1) as usize;
    let scale = (1u64 << (spec.bits_per_sample.clamp(1, 32) - 1)) as f32;
    // espeak writes its WAV to a pipe, so the header's length may be unset: read what comes.
    let samples: Vec<f32> = wav
        .samples::<i32>()
        .map_while(Result::ok)
        .map(|s| s as f32 / scale)
        .collect();
    let mono = samples
        .chunks(channels)
        .map(|c| c.iter().sum::<f32>() / c.len() as f32)
        .collect();
    Ok((mono, spec.sample_rate))
}

/// Linear resampling from `from` Hz to `to` Hz.
pub fn resample(samples: &[f32], from: u32, to: u32) -> Vec<f32> {
    if from == to || samples.is_empty() {
        return samples.to_vec();
    }
    let n = (samples.len() as f64 * to as f64 / from as f64).round() as usize;
    (0..n)
        .map(|i| {
            let x = i as f64 * from as f64 / to as f64;
            let j = x.floor() as usize;
            let f = (x - j as f64) as f32;
            let a = samples[j.min(samples.len() - 1)];
            let b = samples[(j + 1).min(samples.len() - 1)];
            a + (b - a) * f
        })
        .collect()
}

/// Places each message's `voice` (mono samples at `rate`) on a track of `duration_s`:
/// from its issue time, or later while the voice is busy; an interrupting message cuts the
/// one playing. Returns the track and how many messages were cut or never started.
pub fn lay_out(
    messages: &[Message],
    voices: &[Vec<f32>],
    rate: u32,
    duration_s: f64,
) -> (Vec<f32>, usize) {
    let len = (duration_s.max(0.0) * rate as f64).round() as usize;
    let mut track = vec![0.0f32; len];
    // The sample where the voice is free, and where the message playing began.
    let mut free_at = 0usize;
    let mut playing_from: Option<usize> = None;
    let mut cut = 0;
    for (m, voice) in messages.iter().zip(voices) {
        let issued = (m.t_s.max(0.0) * rate as f64).round() as usize;
        let start = if m.interrupts || issued >= free_at {
            if let Some(from) = playing_from.filter(|_| issued < free_at) {
                // Silence the rest of the one playing.
                track[issued.max(from)..free_at.min(len)].fill(0.0);
                cut += 1;
            }
            issued
        } else {
            free_at
        };
        if start >= len {
            cut += 1;
            continue;
        }
        let end = (start + voice.len()).min(len);
        track[start..end].copy_from_slice(&voice[..end - start]);
        cut += usize::from(end - start < voice.len());
        playing_from = Some(start);
        free_at = start + voice.len();
    }
    (track, cut)
}

/// What [`write_track`] wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SpeechTrack {
    pub messages: usize,
    /// Messages cut by a more urgent one or by the end of the recording.
    pub cut: usize,
    pub duration_s: f64,
}

/// Speaks `messages` into `path` (mono 16-bit PCM at `rate` Hz, `duration_s` long) with
/// espeak-ng; `Ok(None)` when espeak-ng is not on PATH.
pub fn write_track(
    messages: &[Message],
    duration_s: f64,
    rate: u32,
    words_per_minute: u32,
    path: &Path,
) -> Result<Option<SpeechTrack>, GuideError> {
    if !available() {
        return Ok(None);
    }
    let speech_error = |message: String| GuideError::Speech { message };
    let voices = messages
        .iter()
        .map(|m| synthesise(&m.text, words_per_minute).map(|(v, from)| resample(&v, from, rate)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(speech_error)?;
    let (track, cut) = lay_out(messages, &voices, rate, duration_s);
    let wav_error = |cause| GuideError::Wav {
        path: path.display().to_string(),
        cause,
    };
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).map_err(wav_error)?;
    for s in &track {
        w.write_sample((s.clamp(-1.0, 1.0) * i16::MAX as f32) as i16)
            .map_err(wav_error)?;
    }
    w.finalize().map_err(wav_error)?;
    Ok(Some(SpeechTrack {
        messages: messages.len(),
        cut,
        duration_s,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cues::{CueKind, Priority};

    fn message(t_s: f64, interrupts: bool, text: &str) -> Message {
        Message {
            t_s,
            priority: Priority::Clear,
            interrupts,
            text: text.into(),
            kind: CueKind::Clear,
        }
    }

    #[test]
    fn messages_queue_while_the_voice_is_busy_and_urgent_ones_cut_in() {
        // Rate 10 Hz: message 0 at 0.0 s lasts 0.5 s; message 1 at 0.2 s waits until 0.5 s;
        // message 2 at 0.6 s interrupts message 1 (which would play until 1.0 s).
        let voices = vec![vec![0.1; 5], vec![0.2; 5], vec![0.3; 2]];
        let messages = [
            message(0.0, false, "a"),
            message(0.2, false, "b"),
            message(0.6, true, "c"),
        ];
        let (track, cut) = lay_out(&messages, &voices, 10, 1.2);
        let expected = [0.1, 0.1, 0.1, 0.1, 0.1, 0.2, 0.3, 0.3, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(track, expected);
        assert_eq!(cut, 1);
        // A message past the end of the recording is cut, as is one that runs over it.
        let (track, cut) = lay_out(&[message(2.0, false, "late")], &voices[..1], 10, 1.0);
        assert_eq!((track.len(), cut), (10, 1));
        assert!(track.iter().all(|&s| s == 0.0));
    }

    #[test]
    fn resampling_keeps_duration_and_interpolates() {
        let up = resample(&[0.0, 1.0], 1, 2);
        assert_eq!(up, [0.0, 0.5, 1.0, 1.0]);
        assert_eq!(resample(&[0.5; 22050], 22050, 16000).len(), 16000);
    }

    /// With espeak-ng on PATH the track is a valid WAV of the recording's length with speech
    /// in it; without it nothing is written (skipped with a message).
    #[test]
    fn speech_track_is_written_when_espeak_is_there() {
        let path = std::env::temp_dir().join(format!("wayguard-speech-{}.wav", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let messages = [message(0.5, false, "stop"), message(2.0, true, "step left")];
        let written = write_track(&messages, 4.0, 16000, 175, &path).unwrap();
        let Some(track) = written else {
            eprintln!("skipped: {ESPEAK} is not on PATH");
            assert!(!path.exists());
            return;
        };
        assert_eq!((track.messages, track.cut), (2, 0));
        let mut wav = hound::WavReader::open(&path).unwrap();
        assert_eq!(wav.spec().sample_rate, 16000);
        assert_eq!(wav.duration(), 64000);
        let samples: Vec<i16> = wav.samples::<i16>().map(Result::unwrap).collect();
        let loud = |from: usize, to: usize| samples[from..to].iter().any(|s| s.abs() > 1000);
        assert!(!loud(0, 7000), "silence before the first message");
        assert!(loud(8000, 16000), "the first message is spoken");
        let _ = std::fs::remove_file(&path);
    }
}
