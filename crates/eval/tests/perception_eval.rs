//! `eval perception` end to end on tiny generated data with a tiny untrained network: every
//! frame is scored, the report carries the public metrics, and the same seed gives the same
//! report.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use wayguard_datagen::dataset::{GenSpec, generate};
use wayguard_eval::perception::evaluate;
use wayguard_vision::infer::Panoptic;
use wayguard_vision::{Device, ModelConfig};

#[test]
fn scores_every_frame_reproducibly() {
    let root = std::env::temp_dir().join(format!("wayguard-evalp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let spec = GenSpec {
        scenario: wayguard_sim::Scenario::load("signalized-crossing", None).unwrap(),
        frames: 3,
        width: 128,
        height: 64,
        every: 6,
        per_sequence: 3,
        val_every: 1,
        seed: 2,
    };
    generate(&spec, &root, || {}).unwrap();
    let device = Device::flex();
    device.seed(1);
    let model = Panoptic::new(ModelConfig::tiny().init(&device), (64, 128), device);
    let run = || {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        evaluate(&model, &root, "val", None, 50, &mut rng, |_| {}).unwrap()
    };
    let a = run();
    assert_eq!(a.images, 3);
    assert!(a.miou.is_some_and(|m| (0.0..=1.0).contains(&m)));
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&run()).unwrap()
    );
    std::fs::remove_dir_all(&root).unwrap();
}
