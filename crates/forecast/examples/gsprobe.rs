use burn::tensor::{Device, Tensor, Distribution};
use std::time::Instant;
use wayguard_forecast::model::*;
use wayguard_forecast::loss::*;
fn main() {
    let d = Device::flex().autodiff();
    let cfg = ModelConfig::default();
    let net = cfg.init(&d);
    for b in [8usize, 4] {
    for _ in 0..3 {
        let t = Instant::now();
        let hist = Tensor::<5>::random([b, 16, 2, 64, 128], Distribution::Bernoulli(0.05), &d);
        let fut = Tensor::<5>::random([b, 12, 2, 64, 128], Distribution::Bernoulli(0.05), &d);
        let last = hist.clone().narrow(1, 15, 1).reshape([b, 2, 64, 128]);
        let states = net.encode(hist);
        let t1 = t.elapsed();
        let out = net.rollout(states, last, None, 12, &DecoderDropout::Off, None);
        let masks = Tensor::stack::<5>(out.masks, 1);
        let conf = Tensor::stack::<5>(out.confidence, 1);
        let l = forecast_loss(masks, conf, fut, &LossConfig::default());
        let t2 = t.elapsed();
        let g = l.total.backward();
        drop(g);
        println!("b{b} encode {:?} fwd {:?} total {:?}", t1, t2, t.elapsed());
    }
    }
}
