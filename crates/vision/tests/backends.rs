//! The libtorch backend (cargo feature `tch`) trains what flex trains: the same loss on the same
//! weights and batch, before and after an optimisation step. A build without the feature (the
//! default, and CI's) says that it skipped.

#[test]
fn libtorch_and_flex_give_the_same_losses_on_the_same_batch() {
    #[cfg(not(feature = "tch"))]
    eprintln!(
        "skipped: built without the `tch` feature (libtorch); run with \
         `LIBTORCH_USE_PYTORCH=1 cargo test --release -p wayguard-vision --features tch`"
    );
    #[cfg(feature = "tch")]
    with_libtorch::same_losses();
}

#[cfg(feature = "tch")]
mod with_libtorch {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use wayguard_nn::seeded_init;
    use wayguard_vision::backend::Backend;
    use wayguard_vision::data::Batch;
    use wayguard_vision::loss::LossConfig;
    use wayguard_vision::train::{OptimConfig, batch_tensors, optimisation_step};
    use wayguard_vision::{Device, ModelConfig};

    fn small_model() -> ModelConfig {
        toml::from_str(
            "width = 0.25\naspp_channels = 16\nfpn_channels = 16\nsemantic_blocks = 1\n\
             instance_channels = 16\nprojector_channels = 8\ncontext_dilations = [2]\n\
             head_channels = 8",
        )
        .unwrap()
    }

    fn batch() -> Batch {
        let (size, height, width) = (2, 32, 64);
        let n = size * height * width;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let semantic: Vec<i64> = (0..n)
            .map(|_| {
                if rng.random_bool(0.1) {
                    255
                } else {
                    rng.random_range(0..19)
                }
            })
            .collect();
        Batch {
            size,
            height,
            width,
            images: (0..3 * n).map(|_| rng.random_range(-2.0..2.0)).collect(),
            thing_mask: semantic
                .iter()
                .map(|&c| f32::from((11..19).contains(&c)))
                .collect(),
            semantic,
            center: (0..n).map(|_| rng.random_range(0.0..1.0)).collect(),
            offsets: (0..2 * n).map(|_| rng.random_range(-30.0..30.0)).collect(),
            skipped: Vec::new(),
        }
    }

    /// The losses of two optimisation steps on `device`, from the weights in `file`.
    fn two_steps(file: &std::path::Path, device: &Device) -> Vec<f64> {
        let train_device = device.clone().autodiff();
        let (mut net, _) = wayguard_vision::checkpoint::load(file, &train_device).unwrap();
        let optim: OptimConfig = toml::from_str("steps = 2\nbatch_size = 2\nlr = 0.001").unwrap();
        let mut optim = optim.adamw().init();
        let batch = batch();
        let mut totals = Vec::new();
        for _ in 0..2 {
            let (image, targets) = batch_tensors(&batch, &train_device);
            let (stepped, losses) = optimisation_step(
                net,
                &mut optim,
                image,
                &targets,
                &LossConfig::default(),
                1e-3,
            );
            net = stepped;
            totals.push(losses["total"]);
        }
        totals
    }

    pub fn same_losses() {
        let model = small_model();
        let cpu = Device::flex();
        let net = seeded_init(&cpu, 1, || model.init(&cpu));
        let file =
            std::env::temp_dir().join(format!("wayguard-backends-{}.st", std::process::id()));
        wayguard_vision::checkpoint::save(&net, &model, &file, false).unwrap();
        let flex = two_steps(&file, &cpu);
        let libtorch = two_steps(&file, &Backend::Libtorch.device().unwrap());
        std::fs::remove_file(&file).ok();
        for (step, (a, b)) in flex.iter().zip(&libtorch).enumerate() {
            assert!(
                (a - b).abs() <= 1e-4 * a.abs().max(1.0),
                "step {step}: flex {a} vs libtorch {b}"
            );
        }
        // The step moved the weights: the second loss differs from the first.
        assert!((flex[0] - flex[1]).abs() > 1e-6, "{flex:?}");
    }
}
