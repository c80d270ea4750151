//! Spatial audio: each hazard is a train of short beeps, panned to its bearing with a
//! constant-power law (equal loudness across the stereo field), higher and faster the more
//! urgent it is, the parking-sensor convention. "Guidance unavailable" is a falling two-note
//! chime in both ears, which no hazard beep resembles; hazards are muted meanwhile, since
//! they come from frames the watchdog rejected.
//!
//! The track is 16-bit stereo WAV, one `frame_s` block per frame, so it lasts exactly
//! frames x frame_s and lines up with the video. Beeps carry over frame boundaries and each
//! keeps the pitch and pan it started with; raised-cosine attack and decay ramps keep them
//! free of clicks.

use crate::GuideError;
use crate::config::{AudioConfig, HazardConfig};
use crate::cues::Hazard;
use std::f64::consts::{FRAC_1_SQRT_2, FRAC_PI_2, FRAC_PI_4, PI, TAU};
use std::io::{Seek, Write};

/// What one frame of the track sounds.
#[derive(Clone, Copy, Debug)]
pub struct AudioFrame<'a> {
    pub hazards: &'a [Hazard],
    /// Guidance unavailable (the watchdog's verdict).
    pub unavailable: bool,
}

/// One tone being played.
#[derive(Clone, Copy, Debug)]
struct Note {
    /// Samples to wait before it starts.
    delay: usize,
    pos: usize,
    len: usize,
    attack: usize,
    decay: usize,
    step: f64,
    phase: f64,
    gains: [f64; 2],
}

impl Note {
    fn envelope(&self) -> f64 {
        let ramp = |i: usize, n: usize| 0.5 - 0.5 * (PI * i as f64 / n as f64).cos();
        if self.pos < self.attack {
            ramp(self.pos, self.attack)
        } else if self.len - self.pos <= self.decay {
            ramp(self.len - self.pos, self.decay)
        } else {
            1.0
        }
    }
}

/// The hazard-tone track, written as it is rendered.
pub struct AudioTrack<W: Write + Seek> {
    config: AudioConfig,
    hazards: HazardConfig,
    origin: String,
    writer: hound::WavWriter<W>,
    frames: usize,
    /// Beep clock of each voice, in periods; at 1 the voice beeps on its next sample.
    voices: Vec<f64>,
    unavailable_clock: f64,
    notes: Vec<Note>,
}

impl AudioTrack<std::io::BufWriter<std::fs::File>> {
    /// A track written to a WAV file.
    pub fn create(
        path: &std::path::Path,
        config: AudioConfig,
        hazards: HazardConfig,
    ) -> Result<Self, GuideError> {
        let origin = path.display().to_string();
        let spec = spec(&config);
        let writer = hound::WavWriter::create(path, spec).map_err(|cause| GuideError::Wav {
            path: origin.clone(),
            cause,
        })?;
        Ok(Self::with_writer(writer, origin, config, hazards))
    }
}

impl<W: Write + Seek> AudioTrack<W> {
    /// A track written to any seekable writer (`origin` names it in errors).
    pub fn new(
        out: W,
        origin: &str,
        config: AudioConfig,
        hazards: HazardConfig,
    ) -> Result<Self, GuideError> {
        let writer =
            hound::WavWriter::new(out, spec(&config)).map_err(|cause| GuideError::Wav {
                path: origin.to_owned(),
                cause,
            })?;
        Ok(Self::with_writer(
            writer,
            origin.to_owned(),
            config,
            hazards,
        ))
    }

    fn with_writer(
        writer: hound::WavWriter<W>,
        origin: String,
        config: AudioConfig,
        hazards: HazardConfig,
    ) -> Self {
        Self {
            voices: vec![1.0; config.max_voices],
            config,
            hazards,
            origin,
            writer,
            frames: 0,
            unavailable_clock: 1.0,
            notes: Vec::new(),
        }
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Renders and writes one frame: exactly `frame_s` of audio.
    pub fn push_frame(&mut self, frame: &AudioFrame) -> Result<(), GuideError> {
        let c = &self.config;
        let sr = c.sample_rate_hz as f64;
        let ms = |v: f64| (v * 1e-3 * sr).round() as usize;
        let mut loud: Vec<(f64, &Hazard)> = if frame.unavailable {
            Vec::new()
        } else {
            frame
                .hazards
                .iter()
                .map(|h| (h.urgency(&self.hazards), h))
                .filter(|(u, _)| *u >= self.hazards.min_urgency)
                .collect()
        };
        loud.sort_by(|a, b| b.0.total_cmp(&a.0));
        for _ in 0..c.frame_samples() {
            if frame.unavailable {
                self.unavailable_clock += 1.0 / (c.unavailable_period_s * sr);
                if self.unavailable_clock >= 1.0 {
                    self.unavailable_clock -= 1.0;
                    let len = ms(c.unavailable_note_ms);
                    for (k, f) in c.unavailable_notes_hz.iter().enumerate() {
                        self.notes.push(Note {
                            delay: k * len,
                            pos: 0,
                            len,
                            attack: ms(c.attack_ms),
                            decay: ms(c.decay_ms),
                            step: f / sr,
                            phase: 0.0,
                            gains: [FRAC_1_SQRT_2; 2],
                        });
                    }
                }
            } else {
                self.unavailable_clock = 1.0;
            }
            for (v, clock) in self.voices.iter_mut().enumerate() {
                let Some(&(u, h)) = loud.get(v) else {
                    *clock = 1.0;
                    continue;
                };
                *clock += (c.rate_low_hz + u * (c.rate_high_hz - c.rate_low_hz)) / sr;
                if *clock >= 1.0 {
                    *clock = (*clock - 1.0).min(1.0);
                    let pitch = c.pitch_low_hz + u * (c.pitch_high_hz - c.pitch_low_hz);
                    self.notes.push(Note {
                        delay: 0,
                        pos: 0,
                        len: ms(c.tone_ms),
                        attack: ms(c.attack_ms),
                        decay: ms(c.decay_ms),
                        step: pitch / sr,
                        phase: 0.0,
                        gains: pan(h.bearing_rad),
                    });
                }
            }
            let mut mix = [0.0f64; 2];
            for n in &mut self.notes {
                if n.delay > 0 {
                    n.delay -= 1;
                    continue;
                }
                let s = c.gain as f64 * n.envelope() * (TAU * n.phase).sin();
                mix[0] += s * n.gains[0];
                mix[1] += s * n.gains[1];
                n.phase = (n.phase + n.step).fract();
                n.pos += 1;
            }
            self.notes.retain(|n| n.pos < n.len);
            for m in mix {
                let v = (m.clamp(-1.0, 1.0) * i16::MAX as f64).round() as i16;
                self.writer
                    .write_sample(v)
                    .map_err(|cause| GuideError::Wav {
                        path: self.origin.clone(),
                        cause,
                    })?;
            }
        }
        self.frames += 1;
        Ok(())
    }

    /// Writes the WAV header's lengths and flushes.
    pub fn finish(self) -> Result<(), GuideError> {
        self.writer.finalize().map_err(|cause| GuideError::Wav {
            path: self.origin,
            cause,
        })
    }
}

fn spec(c: &AudioConfig) -> hound::WavSpec {
    hound::WavSpec {
        channels: 2,
        sample_rate: c.sample_rate_hz,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    }
}

/// Constant-power gains (left, right) for a bearing (positive to the left): hard left at
/// +90 degrees or more, hard right at -90, both at 1/sqrt 2 straight ahead.
fn pan(bearing_rad: f64) -> [f64; 2] {
    let b = (bearing_rad + PI).rem_euclid(TAU) - PI;
    let p = if b.is_finite() {
        (-b / FRAC_PI_2).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let theta = (p + 1.0) * FRAC_PI_4;
    [theta.cos(), theta.sin()]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GuideConfig;
    use std::io::Cursor;
    use wayguard_shield::DangerClass;

    fn car(bearing_deg: f64, ttc_s: f64) -> Hazard {
        Hazard {
            class: DangerClass::Vehicle,
            bearing_rad: bearing_deg.to_radians(),
            distance_m: 20.0,
            ttc_s: Some(ttc_s),
        }
    }

    /// Renders `frames` and reads the WAV back: (spec, frames in the file, left, right).
    fn render(frames: &[AudioFrame]) -> (hound::WavSpec, u32, Vec<i16>, Vec<i16>) {
        let c = GuideConfig::default();
        let mut bytes = Vec::new();
        let mut track =
            AudioTrack::new(Cursor::new(&mut bytes), "memory", c.audio, c.hazards).unwrap();
        for f in frames {
            track.push_frame(f).unwrap();
        }
        assert_eq!(track.frames(), frames.len());
        track.finish().unwrap();
        let reader = hound::WavReader::new(Cursor::new(bytes)).unwrap();
        let (spec, len) = (reader.spec(), reader.duration());
        let s: Vec<i16> = reader.into_samples().map(|s| s.unwrap()).collect();
        let left = s.iter().step_by(2).copied().collect();
        let right = s.iter().skip(1).step_by(2).copied().collect();
        (spec, len, left, right)
    }

    fn energy(v: &[i16]) -> f64 {
        v.iter().map(|s| (*s as f64).powi(2)).sum()
    }

    /// Beeps: runs of sound after at least 20 silent samples.
    fn onsets(v: &[i16]) -> Vec<usize> {
        let mut quiet = 20;
        let mut out = Vec::new();
        for (i, s) in v.iter().enumerate() {
            if *s == 0 {
                quiet += 1;
            } else {
                if quiet >= 20 {
                    out.push(i);
                }
                quiet = 0;
            }
        }
        out
    }

    #[test]
    fn the_wav_is_valid_and_lasts_frames_times_frame_s() {
        let hazards = [car(30.0, 2.0)];
        let frames: Vec<AudioFrame> = (0..25)
            .map(|i| AudioFrame {
                hazards: &hazards,
                unavailable: i >= 20,
            })
            .collect();
        let (spec, len, left, right) = render(&frames);
        assert_eq!(
            (spec.channels, spec.bits_per_sample, spec.sample_rate),
            (2, 16, 16000)
        );
        let c = GuideConfig::default().audio;
        assert_eq!(len as usize, 25 * c.frame_samples());
        assert_eq!(len as f64 / spec.sample_rate as f64, 25.0 * c.frame_s);
        assert_eq!((left.len(), right.len()), (len as usize, len as usize));
        assert!(energy(&left) > 0.0);
    }

    #[test]
    fn tones_pan_by_bearing_and_speed_up_with_urgency() {
        let right = [car(-80.0, 2.0)];
        let frames = vec![
            AudioFrame {
                hazards: &right,
                unavailable: false
            };
            20
        ];
        let (_, _, l, r) = render(&frames);
        assert!(
            energy(&r) > 20.0 * energy(&l),
            "{} {}",
            energy(&r),
            energy(&l)
        );
        let near = [car(0.0, 0.5)];
        let far = [car(0.0, 6.0)];
        let beeps = |h: &[Hazard]| {
            let frames = vec![
                AudioFrame {
                    hazards: h,
                    unavailable: false
                };
                20
            ];
            onsets(&render(&frames).2).len()
        };
        let (n, f) = (beeps(&near), beeps(&far));
        assert!(n > 2 * f && f >= 4, "near {n} far {f}");
        let silent = [car(0.0, 30.0)];
        assert_eq!(beeps(&silent), 0);
    }

    #[test]
    fn beeps_start_and_end_without_clicks() {
        let h = [car(10.0, 1.0), car(-60.0, 3.0)];
        let frames = vec![
            AudioFrame {
                hazards: &h,
                unavailable: false
            };
            20
        ];
        let (_, _, l, r) = render(&frames);
        for ch in [&l, &r] {
            let starts = onsets(ch);
            assert!(!starts.is_empty());
            for i in starts {
                assert!(ch[i].unsigned_abs() < 200, "onset at {i}: {}", ch[i]);
            }
            // A beep's last sound sample, before the silence, is as small.
            for w in ch.windows(21) {
                if w[0] != 0 && w[1..].iter().all(|s| *s == 0) {
                    assert!(w[0].unsigned_abs() < 200, "{}", w[0]);
                }
            }
        }
    }

    #[test]
    fn guidance_unavailable_is_a_centred_chime_over_muted_hazards() {
        let h = [car(-80.0, 1.0)];
        let frames = vec![
            AudioFrame {
                hazards: &h,
                unavailable: true
            };
            20
        ];
        let (_, _, l, r) = render(&frames);
        assert_eq!(l, r, "centred: both ears alike");
        // Two notes per period of 1.5 s: two chimes in 2 s, each of two notes.
        assert!(energy(&l) > 0.0);
        assert_eq!(onsets(&l).len(), 2, "{:?}", onsets(&l));
    }

    #[test]
    fn pan_is_constant_power() {
        for deg in [-120.0, -90.0, -30.0, 0.0, 45.0, 90.0, 200.0] {
            let [a, b] = pan(f64::to_radians(deg));
            assert!((a * a + b * b - 1.0).abs() < 1e-12);
        }
        assert!(pan(FRAC_PI_2)[0] > 0.999 && pan(-FRAC_PI_2)[1] > 0.999);
        let [a, b] = pan(f64::NAN);
        assert!((a - FRAC_1_SQRT_2).abs() < 1e-12 && (b - FRAC_1_SQRT_2).abs() < 1e-12);
    }
}
