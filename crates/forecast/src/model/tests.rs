//! The forecaster network: shapes, the untrained network as copy-last, warping, turning and
//! MC dropout.

use super::*;

fn data(t: Tensor<4>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn set(conv: &mut Conv2d, weight: Vec<f32>, shape: [usize; 4], bias: Option<Vec<f32>>) {
    let d = Device::flex();
    conv.weight = Param::from_tensor(Tensor::from_data(TensorData::new(weight, shape), &d));
    conv.bias = bias.map(|b| {
        let n = b.len();
        Param::from_tensor(Tensor::from_data(TensorData::new(b, [n]), &d))
    });
}

#[test]
fn conv_gru_cell_matches_a_hand_computed_step() {
    // One input and one hidden channel, 1x1 kernels on a 1x2 image: every conv is a
    // per-pixel product, so eq. 2.5 / 2.2 / 2.4 can be evaluated by hand.
    let d = Device::flex();
    let mut cell = ConvGruCell::new(1, 1, 1, &d);
    // W_z = 0.5, W_r = -1, W_h = 2; biases 0.1, 0.2, -0.3.
    set(
        &mut cell.w,
        vec![0.5, -1.0, 2.0],
        [3, 1, 1, 1],
        Some(vec![0.1, 0.2, -0.3]),
    );
    // U_z = 1.5, U_r = 0.25; U_h = -0.75.
    set(&mut cell.u_zr, vec![1.5, 0.25], [2, 1, 1, 1], None);
    set(&mut cell.u_h, vec![-0.75], [1, 1, 1, 1], None);
    let xs = [1.0f32, -2.0];
    let hs = [0.5f32, -0.25];
    let x = Tensor::<4>::from_data(TensorData::new(xs.to_vec(), [1, 1, 1, 2]), &d);
    let h = Tensor::<4>::from_data(TensorData::new(hs.to_vec(), [1, 1, 1, 2]), &d);
    let got = data(cell.forward(x, h));
    let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
    for i in 0..2 {
        let (x, h) = (xs[i], hs[i]);
        let z = sig(0.5 * x + 0.1 + 1.5 * h);
        let r = sig(-x + 0.2 + 0.25 * h);
        let cand = (2.0 * x - 0.3 - 0.75 * (r * h)).tanh();
        let want = (1.0 - z) * h + z * cand;
        assert!(
            (got[i] - want).abs() < 1e-6,
            "pixel {i}: {} vs {want}",
            got[i]
        );
    }
}

#[test]
fn shapes_through_the_whole_rollout() {
    let d = Device::flex();
    let cfg = ModelConfig::tiny();
    cfg.validate().unwrap();
    let _rng = crate::rng_test_lock();
    let net = cfg.init(&d);
    let (b, t) = (2, cfg.past);
    let frames = Tensor::<5>::zeros([b, t, cfg.in_channels(), cfg.height, cfg.width], &d);
    let states = net.encode(frames);
    assert_eq!(states.len(), cfg.layers);
    let (gh, gw) = cfg.grid();
    assert_eq!(states[2].dims(), [b, cfg.hidden, gh, gw]);
    let last = Tensor::<4>::zeros([b, DYNAMIC_CHANNELS, cfg.height, cfg.width], &d);
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    let masks = dropout_masks(
        &mut rng,
        cfg.future,
        [cfg.mc_samples, cfg.hidden, gh, gw],
        cfg.dropout,
        &d,
    );
    let out = net.rollout(
        states,
        last,
        None,
        cfg.future,
        &DecoderDropout::Mc(masks),
        None,
    );
    assert_eq!(out.masks.len(), cfg.future);
    for k in 0..cfg.future {
        assert_eq!(
            out.masks[k].dims(),
            [b, DYNAMIC_CHANNELS, cfg.height, cfg.width]
        );
        assert_eq!(out.confidence[k].dims(), [b, 1, cfg.height, cfg.width]);
        let v = out.variance.as_ref().unwrap()[k].clone();
        assert_eq!(v.dims(), [b, 1, cfg.height, cfg.width]);
        assert!(data(v).iter().all(|&x| (0.0..=0.25).contains(&x)));
        let p = data(out.masks[k].clone());
        assert!(p.iter().all(|&x| (0.0..=1.0).contains(&x)));
    }
}

#[test]
fn an_untrained_network_is_copy_last_at_either_flow_resolution() {
    let d = Device::flex();
    let _rng = crate::rng_test_lock();
    for flow_resolution in [FlowResolution::Pixel, FlowResolution::Grid] {
        let cfg = ModelConfig {
            flow_resolution,
            ..ModelConfig::tiny()
        };
        let net = cfg.init(&d);
        let (w, h) = (cfg.width, cfg.height);
        let mut last = vec![0.0f32; DYNAMIC_CHANNELS * w * h];
        for y in 5..9 {
            for x in 10..14 {
                last[y * w + x] = 1.0;
            }
        }
        let frames = Tensor::<5>::zeros([1, cfg.past - 1, cfg.in_channels(), h, w], &d);
        let states = net.encode(frames);
        let last = Tensor::<4>::from_data(
            TensorData::new(last.clone(), [1, DYNAMIC_CHANNELS, h, w]),
            &d,
        );
        let out = net.rollout(states, last.clone(), None, 2, &DecoderDropout::Off, None);
        assert_eq!(out.flows.len(), 2);
        for (k, flow) in out.flows.iter().enumerate() {
            assert_eq!(flow.dims(), [1, 2, h, w]);
            assert!(
                data(flow.clone()).iter().all(|&f| f == 0.0),
                "{flow_resolution:?}"
            );
            let moved: Vec<bool> = data(out.masks[k].clone())
                .iter()
                .map(|&p| p > 0.5)
                .collect();
            let want: Vec<bool> = data(last.clone()).iter().map(|&p| p > 0.5).collect();
            assert_eq!(moved, want, "{flow_resolution:?} step {k}");
        }
    }
}

/// A decoder whose flow is one pixel rightward everywhere: chained, step 2 is two pixels
/// on; warped from the last observed frame, every step is that frame moved by the flow.
#[test]
fn each_warp_source_moves_its_own_frame() {
    let d = Device::flex();
    let _rng = crate::rng_test_lock();
    for (warp_from, step2_shift) in [(WarpSource::Previous, 2), (WarpSource::LastObserved, 1)] {
        let cfg = ModelConfig {
            warp_from,
            ..ModelConfig::tiny()
        };
        let mut net = cfg.init(&d);
        let r = cfg.stride();
        let bias = net.mask_decoder.out.bias.as_ref().expect("bias").val();
        let mut b = bias
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("float data");
        // Backward flow dx = -1 px (rows 0..r² of the sub-pixel output are dx).
        b[..r * r].iter_mut().for_each(|v| *v = -1.0 / r as f32);
        let n = b.len();
        net.mask_decoder.out.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(b, [n]),
            &d,
        )));
        let (w, h) = (cfg.width, cfg.height);
        let mut last = vec![0.0f32; DYNAMIC_CHANNELS * w * h];
        for y in 5..9 {
            for x in 10..14 {
                last[y * w + x] = 1.0;
            }
        }
        let states = net.encode(Tensor::<5>::zeros(
            [1, cfg.past - 1, cfg.in_channels(), h, w],
            &d,
        ));
        let last_t = Tensor::<4>::from_data(
            TensorData::new(last.clone(), [1, DYNAMIC_CHANNELS, h, w]),
            &d,
        );
        let out = net.rollout(states, last_t, None, 2, &DecoderDropout::Off, None);
        for (k, shift) in [(0, 1), (1, step2_shift)] {
            let got: Vec<bool> = data(out.masks[k].clone())
                .iter()
                .map(|&p| p > 0.5)
                .collect();
            let want: Vec<bool> = (0..last.len())
                .map(|i| i % w >= shift && last[i - shift] > 0.5)
                .collect();
            assert_eq!(got, want, "{warp_from:?} step {}", k + 1);
        }
    }
}

#[test]
fn the_confidence_loss_trains_the_confidence_head_only() {
    let d = Device::flex().autodiff();
    let cfg = ModelConfig::tiny();
    let _rng = crate::rng_test_lock();
    let net = cfg.init(&d);
    let (w, h) = (cfg.width, cfg.height);
    let frames = Tensor::<5>::ones([1, cfg.past - 1, cfg.in_channels(), h, w], &d);
    let states = net.encode(frames);
    let last = Tensor::<4>::ones([1, DYNAMIC_CHANNELS, h, w], &d);
    let out = net.rollout(states, last, None, 2, &DecoderDropout::Off, None);
    let confidence = Tensor::stack::<5>(out.confidence, 1);
    let loss = (-confidence + 1.0).powi_scalar(2).mean();
    let grads = loss.backward();
    let head = net.confidence_decoder.out.weight.grad(&grads);
    assert!(head.is_some_and(|g| data(g).iter().any(|&v| v != 0.0)));
    assert!(
        net.stem.patch.weight.grad(&grads).is_none(),
        "the stem got a gradient"
    );
    assert!(
        net.cells[2].w.weight.grad(&grads).is_none(),
        "the recurrence got a gradient"
    );
}

/// What the masks' loss trains follows `mask_gradient`: the flow (the grid flow's own conv)
/// only under `flow-and-gates`, the fade gates under all but `none`.
#[test]
fn the_mask_loss_reaches_the_flow_only_when_asked() {
    let d = Device::flex().autodiff();
    let _rng = crate::rng_test_lock();
    for mask_gradient in [
        MaskGradient::FlowAndGates,
        MaskGradient::Gates,
        MaskGradient::None,
    ] {
        let cfg = ModelConfig {
            flow_resolution: FlowResolution::Grid,
            ..ModelConfig::tiny()
        };
        let mut net = cfg.init(&d);
        net.mask_decoder.mask_gradient = mask_gradient;
        let (w, h) = (cfg.width, cfg.height);
        let frames = Tensor::<5>::random(
            [1, cfg.past - 1, cfg.in_channels(), h, w],
            burn::tensor::Distribution::Uniform(0.0, 1.0),
            &d,
        );
        let states = net.encode(frames);
        let mut last = vec![0.0f32; DYNAMIC_CHANNELS * w * h];
        for y in 2..6 {
            for x in 3..7 {
                last[y * w + x] = 1.0;
            }
        }
        let last = Tensor::<4>::from_data(TensorData::new(last, [1, DYNAMIC_CHANNELS, h, w]), &d);
        let out = net.rollout(states, last.clone(), None, 1, &DecoderDropout::Off, None);
        // The flow's zero-weighted term keeps the loss tracked when the masks are not.
        let loss = (out.masks[0].clone() - last.roll_dim(3, 1))
            .powi_scalar(2)
            .sum()
            + out.flows[0].clone().sum() * 0.0;
        let grads = loss.backward();
        let flow_conv = net.mask_decoder.grid_flow.as_ref().expect("grid flow");
        let flow_grad = flow_conv
            .weight
            .grad(&grads)
            .is_some_and(|g| data(g).iter().any(|&v| v != 0.0));
        assert_eq!(flow_grad, mask_gradient == MaskGradient::FlowAndGates);
        let gates = net
            .mask_decoder
            .out
            .weight
            .grad(&grads)
            .is_some_and(|g| data(g).iter().any(|&v| v != 0.0));
        assert_eq!(gates, mask_gradient != MaskGradient::None);
    }
}

#[test]
fn layer_wise_encoding_equals_step_by_step() {
    let d = Device::flex();
    let cfg = ModelConfig::tiny();
    let _rng = crate::rng_test_lock();
    let net = cfg.init(&d);
    let frames = Tensor::<5>::random(
        [1, cfg.past, cfg.in_channels(), cfg.height, cfg.width],
        burn::tensor::Distribution::Uniform(0.0, 1.0),
        &d,
    );
    let batch = net.encode(frames.clone());
    let mut states = net.initial_states(1, cfg.height, cfg.width, &d);
    for t in 0..cfg.past {
        let x =
            frames
                .clone()
                .narrow(1, t, 1)
                .reshape([1, cfg.in_channels(), cfg.height, cfg.width]);
        states = net.step(x, states);
    }
    for (a, b) in batch.into_iter().zip(states) {
        for (x, y) in data(a).iter().zip(data(b)) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
    }
}

#[test]
fn warp_moves_content_by_whole_pixels_exactly() {
    let d = Device::flex();
    let (h, w) = (4, 6);
    let mut v = vec![0.0f32; h * w];
    v[2 * w + 3] = 1.0;
    let x = Tensor::<4>::from_data(TensorData::new(v, [1, 1, h, w]), &d);
    // Backward flow (+1, -1): every pixel reads the one right of and above it, so the
    // content moves one left and one down.
    let mut f = vec![1.0f32; h * w];
    f.extend(vec![-1.0f32; h * w]);
    let flow = Tensor::<4>::from_data(TensorData::new(f, [1, 2, h, w]), &d);
    let y = data(warp(x, flow));
    for (i, &val) in y.iter().enumerate() {
        let want = if i == 3 * w + 2 { 1.0 } else { 0.0 };
        assert!((val - want).abs() < 1e-6, "pixel {i}: {val}");
    }
}

/// Gradient descent on a uniform flow from zero finds a square's one-pixel diagonal
/// motion. Without the straight-through blur in `motion` it moves the wrong way (measured:
/// +0.06 after 200 steps): the one-sided derivative of bilinear sampling at pixel centres.
#[test]
fn the_flow_descends_to_the_true_motion() {
    let d = Device::flex().autodiff();
    let (h, w) = (16, 16);
    let square = |x0: usize, y0: usize| {
        let mut v = vec![0.0f32; h * w];
        for y in y0..y0 + 4 {
            for x in x0..x0 + 4 {
                v[y * w + x] = 1.0;
            }
        }
        Tensor::<4>::from_data(TensorData::new(v, [1, 1, h, w]), &d)
    };
    let (prev, target) = (square(5, 6), square(6, 7));
    let mut flow = Tensor::<4>::zeros([1, 2, 1, 1], &d).require_grad();
    for _ in 0..400 {
        let moved = motion(prev.clone(), flow.clone().repeat_dim(2, h).repeat_dim(3, w));
        let loss = (moved - target.clone()).powi_scalar(2).sum();
        let g = loss.backward();
        let grad = flow
            .grad(&g)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let now = flow.clone().into_data().try_to_vec::<f32>().unwrap();
        let next: Vec<f32> = now.iter().zip(&grad).map(|(f, g)| f - 0.05 * g).collect();
        flow = Tensor::<4>::from_data(TensorData::new(next, [1, 2, 1, 1]), &d).require_grad();
    }
    // The logit-space warp looks like a whole-pixel shift from about 0.6 px on, where the
    // residual and so the descent stop; thresholded, the forecast is the truth.
    let f = flow.clone().into_data().try_to_vec::<f32>().unwrap();
    assert!(f.iter().all(|&v| (-1.2..-0.6).contains(&v)), "{f:?}");
    let moved = motion(prev, flow.repeat_dim(2, h).repeat_dim(3, w));
    let thresholded: Vec<bool> = data(moved.inner()).iter().map(|&v| v > 0.5).collect();
    let truth: Vec<bool> = data(target.inner()).iter().map(|&v| v > 0.5).collect();
    assert_eq!(thresholded, truth);
}

/// A left turn moves what the state holds to the right by the turn's angle: a column one
/// cell left of the centre lands one cell right of it when the person turns by the angle
/// between the two cells' centres; no turn leaves the state as it is; what was behind the
/// camera reads zero.
#[test]
fn a_turn_carries_the_state_by_its_angle() {
    let d = Device::flex();
    let (gh, gw) = (4, 16);
    let mut v = vec![0.0f32; gh * gw];
    for y in 0..gh {
        v[y * gw + 7] = 1.0;
    }
    let state = Tensor::<4>::from_data(TensorData::new(v.clone(), [1, 1, gh, gw]), &d);
    // Pixel centres at x = -1/16 and +1/16 of the half-width; tan(45 deg) = 1.
    let between = 2.0 * (1.0f64 / 16.0).atan();
    let turned = |turn: f64| -> Vec<f32> {
        let grid = turn_grid(&[turn], 90.0, gh, gw, &d);
        data(turn_states(vec![state.clone()], &grid).remove(0))
    };
    let left = turned(between);
    for y in 0..gh {
        assert!((left[y * gw + 8] - 1.0).abs() < 1e-4, "{left:?}");
        assert!(left[y * gw + 7].abs() < 1e-4, "{left:?}");
    }
    // The other way the column lands near, not on, the next centre (perspective).
    let right = turned(-between);
    assert!(right[6] > 0.95 && right[7] < 0.05, "{right:?}");
    for (a, b) in turned(0.0).iter().zip(&v) {
        assert!((a - b).abs() < 1e-5);
    }
    assert!(turned(std::f64::consts::PI).iter().all(|x| x.abs() < 1e-6));
    // One grid per frame of a batch, only with turn compensation.
    let cfg = ModelConfig {
        turn_compensation: true,
        ..ModelConfig::tiny()
    };
    let grids = cfg
        .turn_grids(&[0.0, 0.1, 0.2, 0.0, -0.1, -0.2], 2, &d)
        .unwrap();
    assert_eq!(grids.len(), 3);
    assert_eq!(grids[0].dims(), [2, cfg.grid().0, cfg.grid().1, 2]);
    assert!(ModelConfig::tiny().turn_grids(&[0.1], 1, &d).is_none());
}

/// The motion loss alone trains the flow through the whole network: on a square moving
/// one pixel per frame, 200 AdamW steps bring the loss from its zero-flow value to almost
/// nothing (a check that the supervision path works, done because on real sequences the
/// motion loss barely moves; docs/forecast.md).
#[test]
fn the_motion_loss_alone_fits_the_flow_to_a_moving_square() {
    use burn::optim::{AdamWConfig, GradientsParams};
    let d = Device::flex().autodiff();
    let cfg = ModelConfig::tiny();
    let _rng = crate::rng_test_lock();
    let mut net = cfg.init(&d);
    let (w, h) = (cfg.width, cfg.height);
    let n = w * h;
    let square = |x0: usize, out: &mut [f32], value: f32| {
        for y in 5..9 {
            for x in x0..x0 + 4 {
                out[y * w + x] = value;
            }
        }
    };
    let mut history = vec![0.0f32; cfg.past * DYNAMIC_CHANNELS * n];
    for t in 0..cfg.past {
        let person = (t * DYNAMIC_CHANNELS + 1) * n;
        square(4 + t, &mut history[person..person + n], 1.0);
    }
    // Backward flow -1 px where the square is at each future step, weight 1 / its area.
    let mut target = vec![0.0f32; cfg.future * 2 * n];
    let mut weight = vec![0.0f32; cfg.future * n];
    for k in 0..cfg.future {
        square(
            4 + cfg.past + k,
            &mut target[k * 2 * n..k * 2 * n + n],
            -1.0,
        );
        square(
            4 + cfg.past + k,
            &mut weight[k * n..(k + 1) * n],
            1.0 / 16.0,
        );
    }
    let tensor = |v: &[f32], shape: [usize; 5]| {
        Tensor::<5>::from_data(TensorData::new(v.to_vec(), shape), &d)
    };
    let mut optim = AdamWConfig::new().init();
    let mut losses = Vec::new();
    for _ in 0..200 {
        let frames = tensor(&history, [1, cfg.past, DYNAMIC_CHANNELS, h, w]);
        let last = frames
            .clone()
            .narrow(1, cfg.past - 1, 1)
            .reshape([1, DYNAMIC_CHANNELS, h, w]);
        let states = net.encode_all_but_last(frames, None);
        let out = net.rollout(states, last, None, cfg.future, &DecoderDropout::Off, None);
        let loss = crate::loss::motion_loss(
            Tensor::stack::<5>(out.flows, 1),
            tensor(&target, [1, cfg.future, 2, h, w]),
            tensor(&weight, [1, cfg.future, 1, h, w]),
            1.0,
        );
        losses.push(loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(1e-3, net, grads);
    }
    // Zero flow against -1 px: smooth L1 0.5.
    assert!((losses[0] - 0.5).abs() < 1e-3, "{}", losses[0]);
    assert!(losses[199] < 0.01, "{:?}", &losses[190..]);
}

#[test]
fn bad_configs_name_the_field() {
    let c = ModelConfig {
        width: 100,
        ..ModelConfig::default()
    };
    assert!(
        c.validate()
            .unwrap_err()
            .contains("multiples of the stride 8")
    );
    let c = ModelConfig {
        kernel: 2,
        ..ModelConfig::default()
    };
    assert!(c.validate().unwrap_err().contains("model.kernel"));
    let c = ModelConfig {
        dropout: 0.0,
        ..ModelConfig::default()
    };
    assert!(c.validate().unwrap_err().contains("mc_samples"));
    let c = ModelConfig {
        camera_hfov_deg: 180.0,
        ..ModelConfig::default()
    };
    assert!(c.validate().unwrap_err().contains("model.camera_hfov_deg"));
}
