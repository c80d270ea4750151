//! A broken camera through the built binary, as a program embedding `wayguard guide --stdin`
//! would meet it: a camera that sends garbage or frames of the wrong size, and a stream that
//! ends abnormally, must end in STOP with guidance unavailable and why; images too small to
//! perceive are refused. The clean frames come from the simulator and go through the shipped
//! perception network, so that the clean lines are guidance and the broken ones are not.

use rand::Rng;
use rand_chacha::rand_core::SeedableRng;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const W: usize = 512;
const H: usize = 260;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "wayguard-camera-faults-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models")
}

/// Two rendered 512 x 260 frames of the simulator, as raw RGB.
fn rendered_frames(dir: &Path) -> Vec<Vec<u8>> {
    let data = dir.join("data");
    let out = Command::new(env!("CARGO_BIN_EXE_wayguard"))
        .args(["dataset", "gen", "--scenario", "mixed", "--frames", "2"])
        .args(["--size", "512x260", "--seed", "5", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let names = wayguard_datagen::dataset::list_frames(&data).unwrap();
    names
        .iter()
        .map(|n| {
            let img = wayguard_core::image::read_png(&n.image(&data)).unwrap();
            assert_eq!((img.width, img.height, img.channels), (W, H, 3));
            img.data8
        })
        .collect()
}

/// `guide --stdin SIZE` fed `input`: exit status, the advice lines, standard error.
fn guide_stdin(size: &str, input: &[u8]) -> (bool, Vec<serde_json::Value>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_wayguard"))
        .args(["guide", "--stdin", size, "--fps", "10", "--models"])
        .arg(models())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let bytes = input.to_vec();
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(&bytes);
    });
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (
        out.status.success(),
        lines,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn stops_because(line: &serde_json::Value, why: &str) -> bool {
    line["executed"] == "stop"
        && line["available"] == false
        && line["reason"]
            .as_str()
            .is_some_and(|r| r.starts_with("guidance unavailable") && r.contains(why))
}

#[test]
fn noise_and_sheared_frames_withdraw_guidance_that_clean_frames_give() {
    let dir = scratch("signal");
    let clean = rendered_frames(&dir);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let noise: Vec<u8> = (0..W * H * 3).map(|_| rng.random()).collect();
    let stream: Vec<u8> = [&clean[0], &clean[1], &noise, &noise]
        .into_iter()
        .flatten()
        .copied()
        .collect();
    let (ok, lines, stderr) = guide_stdin("512x260", &stream);
    assert!(ok, "{stderr}");
    assert_eq!(lines.len(), 4, "{stderr}");
    // The premise: the shipped network sees the rendered street well enough to guide.
    for line in &lines[..2] {
        assert_eq!(line["available"], true, "{line}");
    }
    for line in &lines[2..] {
        assert!(stops_because(line, "not a camera image"), "{line}");
    }

    // The same clean frames declared 8 px wider: every row is sheared.
    let repeated: Vec<u8> = clean
        .iter()
        .flatten()
        .copied()
        .cycle()
        .take(3 * 520 * 255 * 3)
        .collect();
    let (ok, lines, stderr) = guide_stdin("520x255", &repeated);
    assert!(ok, "{stderr}");
    assert_eq!(lines.len(), 3, "{stderr}");
    for line in &lines {
        assert!(
            stops_because(line, "camera image") || stops_because(line, "sheared"),
            "{line}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stream_that_ends_abnormally_ends_on_stop() {
    let dir = scratch("stream");
    let clean = rendered_frames(&dir);
    let mut cut = clean[0].clone();
    cut.extend_from_slice(&clean[1][..1000]);
    let (ok, lines, stderr) = guide_stdin("512x260", &cut);
    assert!(!ok, "a cut stream must fail");
    assert!(stderr.contains("frame 1 cut short"), "{stderr}");
    assert_eq!(lines.len(), 2, "{stderr}");
    assert_eq!(lines[0]["available"], true, "{}", lines[0]);
    assert!(stops_because(&lines[1], "camera lost"), "{}", lines[1]);
    assert!(lines[1]["reason"].as_str().unwrap().contains("cut short"));
    // The person is told, not only the log.
    assert!(
        !lines[1]["messages"].as_array().unwrap().is_empty(),
        "{}",
        lines[1]
    );

    let (ok, lines, stderr) = guide_stdin("512x260", &[]);
    assert!(!ok && stderr.contains("no frames"), "{stderr}");
    assert_eq!(lines.len(), 1);
    assert!(stops_because(&lines[0], "no frames"), "{}", lines[0]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn images_too_small_to_perceive_are_refused_by_name() {
    let dir = scratch("small");
    let tiny = dir.join("tiny.png");
    wayguard_core::image::write_rgb(&tiny, 1, 1, &[10, 20, 30]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_wayguard"))
        .args(["infer", "perception", "--model"])
        .arg(models().join("perception/perception.safetensors"))
        .arg("--input")
        .arg(&tiny)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("tiny.png") && stderr.contains("smaller than the 128 x 64"),
        "{stderr}"
    );
    let (ok, lines, stderr) = guide_stdin("64x32", &[0u8; 64 * 32 * 3]);
    assert!(!ok && stderr.contains("at least 128x64"), "{stderr}");
    assert!(lines.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}
