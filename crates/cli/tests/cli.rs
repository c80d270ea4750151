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
