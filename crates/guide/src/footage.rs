//! Recorded footage through the pipeline (`wayguard guide`): a folder of PNG or JPEG images,
//! taken in file-name order at a fixed frame rate with the run's outputs recorded
//! ([`run_folder`]), or raw RGB frames on a byte stream with one JSON line of advice out per
//! frame ([`stream`]). Recorded frames carry nothing but pixels, so the pipeline is one for
//! recorded frames ([`crate::assemble::recorded_pipeline`]).

use crate::record::{Recorder, message_json};
use crate::{Advice, AudioFrame, CameraFrame, Hazard, Pipeline};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Png,
    Jpeg,
}

fn kind(path: &Path) -> Option<Kind> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    match ext.as_str() {
        "png" => Some(Kind::Png),
        "jpg" | "jpeg" => Some(Kind::Jpeg),
        _ => None,
    }
}

/// The images directly in `dir`, sorted by file name, and how many other files it holds.
/// The errors do not name the folder; the caller does.
pub fn list_images(dir: &Path) -> Result<(Vec<PathBuf>, usize)> {
    let listing = || "cannot list the folder";
    let mut images = Vec::new();
    let mut other = 0;
    for entry in std::fs::read_dir(dir).with_context(listing)? {
        let path = entry.with_context(listing)?.path();
        if !path.is_file() {
            continue;
        }
        match kind(&path) {
            Some(_) => images.push(path),
            None => other += 1,
        }
    }
    if images.is_empty() {
        bail!("no PNG or JPEG images in the folder ({other} other files)");
    }
    images.sort();
    Ok((images, other))
}

/// An image file as interleaved 8-bit RGB: grey is repeated, alpha dropped and 16-bit
/// samples keep their high byte. The error is the reason in words, without the path (the
/// decoders' messages begin with it; the caller names the file).
pub fn decode(path: &Path) -> Result<(usize, usize, Vec<u8>), String> {
    let without_path = |message: String| {
        let prefix = format!("{}: ", path.display());
        message
            .strip_prefix(&prefix)
            .map_or(message.clone(), str::to_owned)
    };
    if kind(path) == Some(Kind::Jpeg) {
        return wayguard_vision::vistas::read_jpeg(path).map_err(|e| without_path(e.to_string()));
    }
    let img = wayguard_core::image::read_png(path).map_err(|e| without_path(e.to_string()))?;
    let samples: Vec<u8> = if img.data16.is_empty() {
        img.data8
    } else {
        img.data16.iter().map(|v| (v >> 8) as u8).collect()
    };
    let c = img.channels;
    let rgb = samples
        .chunks_exact(c)
        .flat_map(|p| if c < 3 { [p[0]; 3] } else { [p[0], p[1], p[2]] })
        .collect();
    Ok((img.width, img.height, rgb))
}

/// An image that did not become a frame.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Skipped {
    pub frame: usize,
    pub file: String,
    pub reason: String,
}

/// Runs `images` through `pipeline` as footage at `fps` (image i at t = i / fps), recording
/// each processed frame's advice and the audio track with `recorder`. An image that cannot be
/// decoded or is no usable frame is skipped, as a frame the camera never delivered: the advice
/// in force keeps sounding and the next frame's watchdog check sees the gap. `skipped` hears
/// each skipped image with the reason, `progress` each image. Footage of which no image can be
/// used is an error. The pipeline must have been reset.
pub fn run_folder(
    pipeline: &mut Pipeline,
    recorder: &mut Recorder,
    images: &[PathBuf],
    fps: f64,
    skipped_image: &mut dyn FnMut(&Path, &str),
    progress: &mut dyn FnMut(),
) -> Result<Vec<Skipped>> {
    let mut skipped = Vec::new();
    // What the audio track sounds: the last advice's hazards, or guidance unavailable before
    // the first frame has been judged.
    let mut sounding: (Vec<Hazard>, bool) = (Vec::new(), true);
    for (i, path) in images.iter().enumerate() {
        let t = i as f64 / fps;
        let failed = match decode(path) {
            Ok((w, h, rgb)) => match CameraFrame::new(w, h, &rgb) {
                Ok(frame) => {
                    let advice = pipeline.step(&frame, t)?;
                    recorder.advice(i, &rgb, w, h, &advice)?;
                    sounding = (advice.hazards, !advice.health.available);
                    None
                }
                Err(e) => Some(e.to_string()),
            },
            Err(reason) => Some(reason),
        };
        if let Some(reason) = failed {
            skipped_image(path, &reason);
            let file = path.file_name().unwrap_or_default();
            skipped.push(Skipped {
                frame: i,
                file: file.to_string_lossy().into_owned(),
                reason,
            });
        }
        let frame = AudioFrame {
            hazards: &sounding.0,
            unavailable: sounding.1,
        };
        recorder.sound_until(&frame, (i + 1) as f64 / fps)?;
        progress();
    }
    if let Some(first) = skipped.first().filter(|_| skipped.len() == images.len()) {
        bail!(
            "none of the {} images could be used (the first, {}: {})",
            images.len(),
            first.file,
            first.reason
        );
    }
    Ok(skipped)
}

/// One line of the advice stream.
#[derive(serde::Serialize)]
struct AdviceLine {
    frame: usize,
    t_s: f64,
    dropped: bool,
    executed: wayguard_core::Action,
    proposed: Option<wayguard_core::Action>,
    shield_reason: Option<String>,
    available: bool,
    reason: String,
    messages: Vec<serde_json::Value>,
}

impl AdviceLine {
    fn new(frame: usize, advice: &Advice) -> Result<Self> {
        let messages = advice
            .messages
            .iter()
            .map(message_json)
            .collect::<Result<_>>()?;
        Ok(Self {
            frame,
            t_s: advice.t_s,
            dropped: advice.dropped,
            executed: advice.executed,
            proposed: advice.proposed,
            shield_reason: advice.shield_reason.clone(),
            available: advice.health.available,
            reason: advice.health.reason.clone(),
            messages,
        })
    }
}

/// Reads exactly one frame into `buf`: `Ok(false)` at a clean end of input, an error for a
/// frame cut short (the bytes it had are named).
fn read_frame(input: &mut impl std::io::Read, buf: &mut [u8], index: usize) -> Result<bool> {
    let mut filled = 0;
    while filled < buf.len() {
        match input.read(&mut buf[filled..]) {
            Ok(0) if filled == 0 => return Ok(false),
            Ok(0) => bail!(
                "frame {index} cut short at end of input: {filled} of {} bytes",
                buf.len()
            ),
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e).context("cannot read the input"),
        }
    }
    Ok(true)
}

/// Raw `width` x `height` RGB frames from `input` through `pipeline` at `fps`, one JSON line of
/// advice a frame to `output` from a writer thread; the number of frames. A stream that ends
/// abnormally (a frame cut short, a read error, no frame at all) ends on STOP: its last line
/// says guidance is unavailable and why, so that a reader of the advice alone never keeps the
/// last FORWARD. The pipeline must have been reset.
pub fn stream(
    pipeline: &mut Pipeline,
    (width, height): (usize, usize),
    fps: f64,
    mut input: impl std::io::Read,
    output: impl std::io::Write + Send + 'static,
) -> Result<usize> {
    // The writer thread owns the output: the loop hands each line over and goes on at once.
    let (send, receive) = std::sync::mpsc::channel::<String>();
    let writer = std::thread::spawn(move || -> std::io::Result<()> {
        use std::io::Write as _;
        let mut out = std::io::BufWriter::new(output);
        for line in receive {
            writeln!(out, "{line}")?;
            out.flush()?;
        }
        Ok(())
    });
    let mut buf = vec![0u8; width * height * 3];
    let mut frames = 0;
    let outcome = (|| -> Result<()> {
        while read_frame(&mut input, &mut buf, frames)? {
            let frame = CameraFrame::new(width, height, &buf)?;
            let advice = pipeline.step(&frame, frames as f64 / fps)?;
            let line = serde_json::to_string(&AdviceLine::new(frames, &advice)?)?;
            if send.send(line).is_err() {
                bail!("standard output closed");
            }
            frames += 1;
        }
        if frames == 0 {
            bail!("no frames: the input ended before the first one");
        }
        Ok(())
    })();
    if let Err(e) = &outcome {
        let advice = pipeline.camera_lost(frames as f64 / fps, &format!("{e:#}"));
        if let Ok(line) = AdviceLine::new(frames, &advice)
            .and_then(|l| serde_json::to_string(&l).map_err(Into::into))
        {
            // The output may be what failed; the error below says so either way.
            let _ = send.send(line);
        }
    }
    drop(send);
    let written = writer
        .join()
        .map_err(|_| anyhow::anyhow!("the advice writer thread panicked"))?;
    outcome?;
    written.context("cannot write the advice to standard output")?;
    Ok(frames)
}
