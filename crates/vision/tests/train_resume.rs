//! The training loop on tiny generated data: it runs, logs every term, checkpoints, validates,
//! resumes where it stopped, and skips-and-counts an unreadable sample.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use wayguard_core::run::{RunDir, RunStart};
use wayguard_datagen::dataset::{GenSpec, generate};
use wayguard_vision::data::FrameList;
use wayguard_vision::train::{TrainConfig, TrainError, TrainJob, Validator, train};
use wayguard_vision::{Device, PanopticNet};

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wayguard-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn tiny_data(root: &Path) {
    let spec = GenSpec {
        scenario: wayguard_sim::Scenario::load("signalized-crossing", None).unwrap(),
        frames: 6,
        width: 64,
        height: 32,
        every: 6,
        per_sequence: 3,
        val_every: 2,
        seed: 1,
    };
    generate(&spec, root, || {}).unwrap();
}

fn config_text(data: &Path, steps: u64) -> String {
    format!(
        r#"
seed = 3
[model]
width = 0.25
aspp_channels = 16
fpn_channels = 16
semantic_blocks = 1
instance_channels = 16
projector_channels = 8
context_dilations = [2]
head_channels = 8
[data]
train = ["{d}"]
val = "{d}"
val_frames = 2
[optim]
steps = {steps}
batch_size = 2
lr = 0.001
warmup_steps = 1
checkpoint_every = 2
val_every = 2
log_every = 1
[[resolution]]
from_step = 0
height = 32
width = 64
[[resolution]]
from_step = 3
height = 48
width = 96
"#,
        d = data.display()
    )
}

struct CountingValidator(usize);

impl Validator for CountingValidator {
    fn validate(
        &mut self,
        _: &PanopticNet,
        step: u64,
    ) -> Result<BTreeMap<String, f64>, TrainError> {
        self.0 += 1;
        Ok(BTreeMap::from([("score".to_owned(), step as f64)]))
    }
    fn key_metric(&self) -> &str {
        "score"
    }
}

#[test]
fn trains_checkpoints_and_resumes() {
    let data = temp("data");
    tiny_data(&data);
    let run_root = temp("run");
    let run = RunDir {
        root: run_root.clone(),
    };
    let device = Device::flex();

    let text = config_text(&data, 4);
    let config = TrainConfig::from_toml(Path::new("tiny.toml"), &text).unwrap();
    let job = TrainJob {
        config: &config,
        config_text: &text,
        run: &run,
        start: RunStart::Fresh,
        git_commit: "test",
    };
    let mut v = CountingValidator(0);
    let mut seen = Vec::new();
    train(&job, &device, &mut v, &mut |r| {
        seen.push((r.step, r.losses.len()))
    })
    .unwrap();
    assert_eq!(seen, vec![(1, 5), (2, 5), (3, 5), (4, 5)]);
    assert_eq!(v.0, 2);
    let curves = std::fs::read_to_string(run.curves()).unwrap();
    assert_eq!(curves.lines().count(), 5, "{curves}");
    assert!(
        curves.lines().nth(4).unwrap().contains(",48,96,"),
        "{curves}"
    );
    assert!(run.checkpoint_model().exists() && run.best_model().exists());

    // An interrupted run may have logged steps after its last checkpoint; they run again on
    // resume and are logged once.
    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .open(run.curves())
        .unwrap();
    writeln!(log, "5,0,48,96,1,1,1,1,1,1,0").unwrap();
    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .open(run.validation())
        .unwrap();
    writeln!(log, "{{\"score\":5.0,\"step\":5}}").unwrap();

    // Resume to 6 steps: only steps 5 and 6 run.
    let text6 = config_text(&data, 6);
    let config6 = TrainConfig::from_toml(Path::new("tiny.toml"), &text6).unwrap();
    let job6 = TrainJob {
        config: &config6,
        start: RunStart::Resume,
        config_text: &text6,
        ..job
    };
    let mut steps = Vec::new();
    train(&job6, &device, &mut v, &mut |r| steps.push(r.step)).unwrap();
    assert_eq!(steps, vec![5, 6]);
    let curves = std::fs::read_to_string(run.curves()).unwrap();
    assert_eq!(curves.lines().count(), 7, "{curves}");
    let logged: Vec<&str> = curves.lines().skip(1).map(|l| &l[..2]).collect();
    assert_eq!(logged, ["1,", "2,", "3,", "4,", "5,", "6,"], "{curves}");
    let validation = std::fs::read_to_string(run.validation()).unwrap();
    assert!(!validation.contains("5.0"), "{validation}");

    // A corrupt image is skipped and counted, not fatal.
    let list = FrameList::cityscapes(&data, "train").unwrap();
    let (root, name) = &list.frames[0];
    std::fs::write(name.image(root), b"not a png").unwrap();
    let run2 = RunDir { root: temp("run2") };
    let job2 = TrainJob {
        run: &run2,
        start: RunStart::Fresh,
        ..job
    };
    let mut skipped = 0;
    train(&job2, &device, &mut v, &mut |r| skipped = r.skipped_total).unwrap();
    assert!(skipped > 0);

    for d in [data, run_root, run2.root.clone()] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn config_errors_name_the_file_and_field() {
    let text = config_text(Path::new("/nonexistent"), 4).replace("lr = 0.001", "lr = \"fast\"");
    let err = TrainConfig::from_toml(Path::new("bad.toml"), &text)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bad.toml") && err.contains("optim.lr"),
        "{err}"
    );
    let text = config_text(Path::new("/x"), 4).replace("seed = 3", "seed = 3\nsede = 4");
    let err = TrainConfig::from_toml(Path::new("bad.toml"), &text)
        .unwrap_err()
        .to_string();
    assert!(err.contains("sede"), "{err}");
}

/// Every tensor of a model file but the batch norms' running statistics, which a training
/// forward pass moves whatever the learning rate.
fn learned_tensors(path: &Path) -> BTreeMap<String, Vec<f32>> {
    let bytes = std::fs::read(path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    file.tensors()
        .into_iter()
        .filter(|(name, _)| !name.contains("running"))
        .map(|(name, view)| {
            assert_eq!(view.dtype(), safetensors::Dtype::F32, "{name}");
            let values = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (name, values)
        })
        .collect()
}

fn max_difference(a: &BTreeMap<String, Vec<f32>>, b: &BTreeMap<String, Vec<f32>>) -> f32 {
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    a.iter()
        .flat_map(|(name, x)| x.iter().zip(&b[name]).map(|(p, q)| (p - q).abs()))
        .fold(0.0, f32::max)
}

#[test]
fn a_leg_starts_from_its_init_weights_and_refuses_another_architecture() {
    let data = temp("leg-data");
    tiny_data(&data);
    let device = Device::flex();
    let run = |name: &str, text: &str| {
        let config = TrainConfig::from_toml(Path::new("leg.toml"), text)?;
        let run = RunDir { root: temp(name) };
        let job = TrainJob {
            config: &config,
            config_text: text,
            run: &run,
            start: RunStart::Fresh,
            git_commit: "test",
        };
        train(&job, &device, &mut CountingValidator(0), &mut |_| {})?;
        Ok::<_, TrainError>(run)
    };
    // The first leg trains from scratch; the second starts from its best model at a learning
    // rate too small to move a weight, so its weights must be the first leg's.
    let first = run("leg-first", &config_text(&data, 4)).unwrap();
    let init = first.best_model();
    let still = config_text(&data, 1).replace("lr = 0.001", "lr = 1e-12");
    let leg = format!("init = {:?}\n{still}", init.display().to_string());
    let second = run("leg-second", &leg).unwrap();
    let scratch = run("leg-scratch", &still).unwrap();
    let trained = learned_tensors(&init);
    let started = learned_tensors(&second.checkpoint_model());
    assert!(max_difference(&trained, &started) < 1e-6);
    // Without init the same run starts elsewhere, so the comparison above can fail.
    assert!(max_difference(&trained, &learned_tensors(&scratch.checkpoint_model())) > 1e-3);

    // Weights of another architecture are refused, naming the file.
    let other = leg.replace("head_channels = 8", "head_channels = 16");
    let err = match run("leg-other", &other) {
        Ok(_) => panic!("init of another architecture was accepted"),
        Err(e) => e.to_string(),
    };
    assert!(
        err.contains(&init.display().to_string()) && err.contains("architecture"),
        "{err}"
    );
    for d in [data, first.root, second.root, scratch.root] {
        let _ = std::fs::remove_dir_all(d);
    }
}
