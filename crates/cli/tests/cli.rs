//! The `wayguard` binary: clear errors on bad input, JSON keys that say what they are.

use std::process::Command;

fn wayguard(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_wayguard"))
        .args(args)
        .output()
        .expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wayguard-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn unknown_scenario_is_a_clear_error() {
    let (code, _, err) = wayguard(&["sim", "run", "--scenario", "moon-base", "--episodes", "1"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("unknown scenario `moon-base`") && err.contains("signalized-crossing"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_config_files_name_the_file_and_the_field() {
    let cases = [
        (
            "negative.toml",
            "[traffic]\nvehicles = -3\n",
            "traffic.vehicles",
        ),
        (
            "unknown.toml",
            "[crowd]\nwalker_count = 3\n",
            "walker_count",
        ),
        (
            "range.toml",
            "[crowd]\nsignal_compliance = [0.2, 1.7]\n",
            "crowd.signal_compliance",
        ),
        ("syntax.toml", "[traffic\n", "syntax"),
    ];
    for (name, text, needle) in cases {
        let path = temp_file(name, text);
        let p = path.to_str().unwrap();
        let (code, _, err) = wayguard(&[
            "sim",
            "run",
            "--scenario",
            "mixed",
            "--config",
            p,
            "--episodes",
            "1",
        ]);
        assert_eq!(code, 1, "{name}: {err}");
        assert!(err.contains(needle) && err.contains(name), "{name}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let (code, _, err) = wayguard(&[
        "sim",
        "run",
        "--config",
        "/nonexistent/x.toml",
        "--episodes",
        "1",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("/nonexistent/x.toml"), "{err}");
}

#[test]
fn sim_run_json_has_the_documented_keys() {
    let (code, out, err) = wayguard(&[
        "sim",
        "run",
        "--scenario",
        "crowded-sidewalk",
        "--episodes",
        "3",
        "--seed",
        "5",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON on stdout");
    for key in [
        "success_rate",
        "collisions_per_episode",
        "collision_episode_rate",
        "mean_episode_length",
        "cost",
        "ttc_conflicts_per_km",
        "ttc_conflicts_per_km_upper95",
        "pet_conflicts_per_km",
        "pet_conflicts_per_km_upper95",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {out}");
    }
    for key in [
        "collision",
        "curb_encroachment",
        "red_crossing",
        "unsafe_proximity",
    ] {
        assert!(v["cost"].get(key).is_some(), "missing cost.{key}");
    }
    assert_eq!(v["episodes"], 3);
    // Same seed, same numbers.
    let (_, again, _) = wayguard(&[
        "sim",
        "run",
        "--scenario",
        "crowded-sidewalk",
        "--episodes",
        "3",
        "--seed",
        "5",
        "--json",
    ]);
    assert_eq!(out, again);
}

#[test]
fn snapshot_writes_a_png() {
    let dir = std::env::temp_dir().join(format!("wayguard-cli-snap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("map.png");
    let (code, _, err) = wayguard(&[
        "sim",
        "snapshot",
        "--scenario",
        "occluded-crossing",
        "--seed",
        "2",
        "--steps",
        "8",
        "--crop-m",
        "20",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn unknown_policy_is_a_clear_error() {
    let (code, _, err) = wayguard(&["sim", "run", "--policy", "telepathy", "--episodes", "1"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("unknown policy `telepathy`") && err.contains("heuristic"),
        "{err}"
    );
}

#[test]
fn the_shipped_perception_ledger_prints_and_adds_up() {
    let manifest = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../models/perception/manifest.json"
    );
    let (code, out, err) = wayguard(&["vision", "ledger", manifest]);
    assert_eq!(code, 0, "{err}");
    assert!(out.starts_with("| leg | steps |"), "{out}");
    let (code, json, err) = wayguard(&["vision", "ledger", manifest, "--json"]);
    assert_eq!(code, 0, "{err}");
    let ledger: serde_json::Value = serde_json::from_str(&json).unwrap();
    let legs = ledger["legs"].as_array().unwrap();
    assert!(!legs.is_empty());
    let steps: u64 = legs.iter().map(|l| l["steps"].as_u64().unwrap()).sum();
    assert_eq!(ledger["totals"]["steps"].as_u64().unwrap(), steps);
    assert_eq!(
        ledger["totals"]["legs"].as_u64().unwrap(),
        legs.len() as u64
    );
}

/// A fresh, empty folder for one test.
fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wayguard-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the binary and kills it after `limit`: a check that must come before the work fails
/// the test at once instead of letting the work run to its end.
fn wayguard_within(limit: std::time::Duration, args: &[&str]) -> (i32, String, String) {
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_wayguard"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("runs");
    let started = std::time::Instant::now();
    while child.try_wait().expect("waits").is_none() {
        if started.elapsed() > limit {
            let _ = child.kill();
            panic!(
                "`wayguard {}` still ran after {limit:?}: the check did not come first",
                args.join(" ")
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let out = child.wait_with_output().expect("output");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn path(p: &std::path::Path) -> &str {
    p.to_str().unwrap()
}

/// The shipped perception config with data folders that do not exist, so that a trainer that
/// gets past its run-directory check stops at the data instead of training.
fn perception_config_without_data(dir: &std::path::Path) -> std::path::PathBuf {
    let text = include_str!("../../../configs/perception.toml")
        .replace(
            "train = [\"~/.cache/wayguard/data/sim-train\"]",
            "train = [\"/nonexistent/wayguard-train\"]",
        )
        .replace(
            "val = \"~/.cache/wayguard/data/sim-val\"",
            "val = \"/nonexistent/wayguard-val\"",
        );
    let config = dir.join("perception.toml");
    std::fs::write(&config, text).unwrap();
    config
}

#[test]
fn a_trainer_never_overwrites_a_run_and_never_resumes_nothing() {
    let dir = temp_dir("rundir");
    let config = perception_config_without_data(&dir);
    let config = path(&config);
    // A run with a checkpoint and a best model: starting over it is refused.
    let run = dir.join("run");
    std::fs::create_dir_all(run.join("checkpoint")).unwrap();
    std::fs::write(run.join("run.json"), "{}").unwrap();
    std::fs::write(run.join("checkpoint/state.json"), "{}").unwrap();
    std::fs::write(run.join("best.safetensors"), "weights").unwrap();
    for trainer in ["perception", "forecast", "policy"] {
        let (code, _, err) = wayguard(&["train", trainer, "--run-dir", path(&run)]);
        assert_eq!(code, 1, "{trainer}: {err}");
        assert!(
            err.contains("holds a previous run")
                && err.contains("best.safetensors")
                && err.contains("--resume")
                && err.contains("--force"),
            "{trainer}: {err}"
        );
    }
    assert_eq!(
        std::fs::read(run.join("best.safetensors")).unwrap(),
        b"weights"
    );
    // --resume where there is nothing to resume.
    let empty = dir.join("empty");
    for trainer in ["perception", "forecast", "policy"] {
        let (code, _, err) = wayguard(&["train", trainer, "--run-dir", path(&empty), "--resume"]);
        assert_eq!(code, 1, "{trainer}: {err}");
        assert!(err.contains("no run here to resume"), "{trainer}: {err}");
    }
    // A leg's folder with only its recipe (scripts/perception-leg.sh) starts: the trainer
    // gets past the run directory and stops at the missing data.
    let leg = dir.join("leg");
    std::fs::create_dir_all(&leg).unwrap();
    std::fs::write(leg.join("recipe.sh"), "# the data\n").unwrap();
    let (code, _, err) = wayguard(&[
        "train",
        "perception",
        "--config",
        config,
        "--run-dir",
        path(&leg),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("/nonexistent/wayguard-val"), "{err}");
    // --force discards the previous run's files and starts; the data stops it the same way.
    let (code, _, err) = wayguard(&[
        "train",
        "perception",
        "--config",
        config,
        "--run-dir",
        path(&run),
        "--force",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("/nonexistent/wayguard-val"), "{err}");
    assert!(!run.join("best.safetensors").exists() && !run.join("checkpoint").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Copies every file under `from` over `to` except the recipe: the mix an older wayguard let
/// `dataset gen` make.
fn copy_frames_over(from: &std::path::Path, to: &std::path::Path) {
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            std::fs::create_dir_all(&target).unwrap();
            copy_frames_over(&entry.path(), &target);
        } else if entry.file_name() != "wayguard-dataset.json" {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

#[test]
fn dataset_gen_refuses_another_recipe_and_check_reports_a_mix() {
    let dir = temp_dir("recipe");
    let (a, b) = (dir.join("a"), dir.join("b"));
    let gen_args = |out: &std::path::Path, seed: &str, size: &str, every: &str| {
        let out = path(out).to_owned();
        let args = [
            "dataset",
            "gen",
            "--scenario",
            "signalized-crossing",
            "--frames",
            "2",
            "--size",
            size,
            "--every",
            every,
            "--per-sequence",
            "2",
            "--seed",
            seed,
            "--out",
        ];
        let mut v: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        v.push(out);
        v
    };
    let run = |v: Vec<String>| wayguard(&v.iter().map(String::as_str).collect::<Vec<_>>());
    let (code, _, err) = run(gen_args(&a, "3", "32x16", "5"));
    assert_eq!(code, 0, "{err}");
    // Another seed and size into it: refused before a frame is written.
    let (code, _, err) = run(gen_args(&a, "4", "48x24", "5"));
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("another recipe") && err.contains("seed 3 there, 4 asked"),
        "{err}"
    );
    // The same recipe again (an interrupted run repeated) is written again.
    let (code, _, err) = run(gen_args(&a, "3", "32x16", "5"));
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = wayguard(&["dataset", "check", path(&a)]);
    assert_eq!(code, 0, "{out}{err}");
    // A mix made by hand (or by an older wayguard): check names it. Frames every 7 decisions
    // leave some of the first set's frames beside the second's.
    let (code, _, err) = run(gen_args(&b, "4", "48x24", "7"));
    assert_eq!(code, 0, "{err}");
    copy_frames_over(&b, &a);
    let (code, out, _) = wayguard(&["dataset", "check", path(&a)]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("mixed sizes") && out.contains("48x24 px"),
        "{out}"
    );
    assert!(out.contains("mixed recipes"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_output_path_fails_before_the_work_starts() {
    let dir = temp_dir("outputs");
    let file = dir.join("plain");
    std::fs::write(&file, "x").unwrap();
    let under_file = |name: &str| path(&file.join(name)).to_owned();
    let soon = std::time::Duration::from_secs(20);
    // Each of these would run for minutes before writing.
    let audit = under_file("a.jsonl");
    let per_episode = under_file("p.jsonl");
    let md = under_file("r.md");
    let data = under_file("data");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "sim",
                "run",
                "--episodes",
                "500",
                "--shield",
                "gt",
                "--audit",
                &audit,
            ],
            "--audit",
        ),
        (
            vec![
                "sim",
                "run",
                "--episodes",
                "5000",
                "--per-episode",
                &per_episode,
            ],
            "--per-episode",
        ),
        (
            vec![
                "eval",
                "policy",
                "--model",
                "heuristic",
                "--episodes",
                "5000",
                "--out",
                &md,
            ],
            "--out",
        ),
        (
            vec![
                "dataset", "gen", "--frames", "5000", "--size", "64x32", "--out", &data,
            ],
            "data",
        ),
    ];
    for (args, flag) in cases {
        let (code, _, err) = wayguard_within(soon, &args);
        assert_eq!(code, 1, "{args:?}: {err}");
        assert!(
            err.contains(flag) && err.contains("plain is a file, not a directory"),
            "{args:?}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A PNG that declares `width` x `height` RGB pixels and holds a token of data: what a
/// decompression bomb looks like to a header reader.
fn png_header_only(width: u32, height: u32) -> Vec<u8> {
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }
    let chunk = |kind: &[u8], data: &[u8]| {
        let mut c = (data.len() as u32).to_be_bytes().to_vec();
        let body: Vec<u8> = kind.iter().chain(data).copied().collect();
        c.extend(&body);
        c.extend(crc32(&body).to_be_bytes());
        c
    };
    let mut ihdr = width.to_be_bytes().to_vec();
    ihdr.extend(height.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    png.extend(chunk(
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    ));
    png.extend(chunk(b"IEND", &[]));
    png
}

const SHIPPED_PERCEPTION: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/perception/perception.safetensors"
);
const SHIPPED_POLICY: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/policy/policy.safetensors"
);

#[test]
fn an_image_over_the_pixel_limit_is_refused_from_its_header() {
    let dir = temp_dir("bomb");
    let bomb = dir.join("bomb.png");
    std::fs::write(&bomb, png_header_only(20_000, 20_000)).unwrap();
    let out = dir.join("out");
    let (code, _, err) = wayguard_within(
        std::time::Duration::from_secs(60),
        &[
            "infer",
            "perception",
            "--model",
            SHIPPED_PERCEPTION,
            "--input",
            path(&bomb),
            "--out",
            path(&out),
        ],
    );
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("bomb.png")
            && err.contains("20000x20000 px")
            && err.contains("limit of 8000 px a side"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A copy of a safetensors file with one field of its `wayguard.model_config` changed: a
/// model whose config does not fit its tensors.
fn with_model_config_field(model: &str, field: &str, value: u64, out: &std::path::Path) {
    let bytes = std::fs::read(model).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let meta = &mut header["__metadata__"]["wayguard.model_config"];
    let mut config: serde_json::Value = serde_json::from_str(meta.as_str().unwrap()).unwrap();
    config[field] = value.into();
    *meta = config.to_string().into();
    let mut text = header.to_string().into_bytes();
    while !text.len().is_multiple_of(8) {
        text.push(b' ');
    }
    let mut file = (text.len() as u64).to_le_bytes().to_vec();
    file.extend(text);
    file.extend(&bytes[8 + n..]);
    std::fs::write(out, file).unwrap();
}

#[test]
fn errors_name_the_tensor_the_field_and_the_path_once() {
    let dir = temp_dir("errors");
    let image = dir.join("small.png");
    wayguard_core::image::write_rgb(&image, 64, 32, &[90; 64 * 32 * 3]).unwrap();
    let out = dir.join("out");
    let infer = |model: &str, more: &[&str]| {
        let mut args = vec![
            "infer",
            "perception",
            "--model",
            model,
            "--input",
            path(&image),
            "--out",
            path(&out),
        ];
        args.extend(more);
        wayguard(&args)
    };
    // A config that does not fit the tensors: one tensor with both shapes, in one line.
    let misfit = dir.join("misfit.safetensors");
    with_model_config_field(SHIPPED_PERCEPTION, "fpn_channels", 96, &misfit);
    let (code, _, err) = infer(path(&misfit), &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("misfit.safetensors")
            && err.contains("tensor `semantic.laterals.0.conv.weight` is [128, 24, 1, 1]")
            && err.contains("wants [96, 24, 1, 1]"),
        "{err}"
    );
    assert!(err.len() < 500, "{} bytes: {err}", err.len());
    // A policy file given as the signal classifier: the missing tensor and the file.
    let (code, _, err) = infer(SHIPPED_PERCEPTION, &["--signals", SHIPPED_POLICY]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("policy.safetensors")
            && err.contains("not a traffic-light state classifier")
            && err.contains("tensor `convs.0.bn.beta` is missing"),
        "{err}"
    );
    assert!(err.len() < 500, "{} bytes: {err}", err.len());
    // A run directory that is a file.
    let file = dir.join("plain");
    std::fs::write(&file, "x").unwrap();
    let (code, _, err) = wayguard(&["train", "perception", "--run-dir", path(&file)]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("plain: is a file, not a directory"), "{err}");
    // A partial config names the missing field, top-level or in a table.
    for (text, field) in [
        (
            "[optim]\nsteps = 3\nbatch_size = 1\nlr = 0.1\n",
            "field `seed` is missing",
        ),
        (
            "seed = 1\n[optim]\nsteps = 3\n",
            "field `optim.batch_size` is missing",
        ),
    ] {
        let config = dir.join("partial.toml");
        std::fs::write(&config, text).unwrap();
        let run = dir.join("partial-run");
        let (code, _, err) = wayguard(&[
            "train",
            "perception",
            "--config",
            path(&config),
            "--run-dir",
            path(&run),
        ]);
        assert_eq!(code, 1, "{err}");
        assert!(err.contains("partial.toml") && err.contains(field), "{err}");
    }
    // An OS error is printed once.
    let (code, _, err) = wayguard(&["sim", "run", "--config", "/nonexistent/x.toml"]);
    assert_eq!(code, 1);
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
    // A failed PNG write names the user's path, never its temporary.
    let sheet = dir.join("sheet.png");
    std::fs::create_dir_all(sheet.join("inside")).unwrap();
    let (code, _, err) = wayguard(&["dataset", "show", path(&dir), "--out", path(&sheet)]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("sheet.png") && !err.contains("partial"),
        "{err}"
    );
    // A negative count is an invalid value, not an unknown flag.
    let (code, _, err) = wayguard(&["sim", "run", "--episodes", "-1"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("invalid value '-1' for '--episodes"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn given_values_are_validated_even_when_unused() {
    let dir = temp_dir("values");
    // A bad shield config with the shield off.
    let bad = dir.join("shield.toml");
    std::fs::write(&bad, "[thresholds]\nstatic_block = 7.0\n").unwrap();
    let (code, _, err) = wayguard(&[
        "sim",
        "run",
        "--episodes",
        "1",
        "--shield-config",
        path(&bad),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("shield.toml") && err.contains("static_block"),
        "{err}"
    );
    // Scales, crops, counts and names out of range.
    let png = path(&dir.join("map.png")).to_owned();
    let jpg = path(&dir.join("map.jpg")).to_owned();
    let snapshot = |more: &[&str], out: &str| {
        let mut args = vec!["sim", "snapshot", "--steps", "1", "--out", out];
        args.extend(more);
        wayguard(&args)
    };
    for (more, needle) in [
        (&["--crop-m", "-5"][..], "--crop-m must be 0"),
        (&["--crop-m", "NaN"][..], "--crop-m must be 0"),
        (
            &["--pixels-per-m", "1e-9"][..],
            "--pixels-per-m must lie in",
        ),
        (&["--pixels-per-m", "inf"][..], "--pixels-per-m must lie in"),
    ] {
        let (code, _, err) = snapshot(more, &png);
        assert_eq!(code, 1, "{more:?}: {err}");
        assert!(err.contains(needle), "{more:?}: {err}");
    }
    let (code, _, err) = snapshot(&[], &jpg);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("map.jpg") && err.contains(".png name"),
        "{err}"
    );
    assert!(!dir.join("map.jpg").exists());
    let (code, _, err) = wayguard(&[
        "eval",
        "perception",
        "--model",
        SHIPPED_PERCEPTION,
        "--data",
        path(&dir),
        "--limit",
        "0",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("'--limit <LIMIT>': must be at least 1"),
        "{err}"
    );
    // An audit log without decisions has no agreement to report.
    let empty = dir.join("empty.jsonl");
    std::fs::write(&empty, "").unwrap();
    let (code, out, err) = wayguard(&["shield", "explain", path(&empty)]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(
        err.contains("no decisions") && !out.contains('%'),
        "{out}{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
