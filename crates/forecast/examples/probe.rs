use burn::nn::conv::Conv2dConfig;
use burn::nn::PaddingConfig2d;
use burn::tensor::{Device, Tensor, Distribution};
use std::time::Instant;

fn time<F: FnMut()>(name: &str, mut f: F) {
    f();
    let mut v = vec![];
    for _ in 0..20 { let t = Instant::now(); f(); v.push(t.elapsed().as_secs_f64()*1e3); }
    v.sort_by(|a,b| a.partial_cmp(b).unwrap());
    println!("{name}: median {:.3} ms min {:.3}", v[10], v[0]);
}

fn main() {
    let d = Device::flex();
    for &(b, cin, cout, h, w, k) in &[(1,64,96,8,16,3),(1,32,64,8,16,3),(1,32,32,8,16,3),(8,64,96,8,16,3),(1,64,96,16,32,3),(8,64,96,16,32,3),(1,32,64,16,32,3),(1,2,32,64,128,3),(1,16,2,64,128,3),(8,16,2,64,128,3)] {
        let conv = Conv2dConfig::new([cin,cout],[k,k]).with_padding(PaddingConfig2d::Same).init(&d);
        let x = Tensor::<4>::random([b,cin,h,w], Distribution::Normal(0.0,1.0), &d);
        let mac = (b*cin*cout*k*k*h*w) as f64;
        time(&format!("conv b{b} {cin}->{cout} {h}x{w} ({:.1}M MAC)", mac/1e6), || { let y = conv.forward(x.clone()); let _ = y.into_data(); });
    }
    let x = Tensor::<4>::random([1,32,8,16], Distribution::Normal(0.0,1.0), &d);
    time("sigmoid+mul small", || { let y = burn::tensor::activation::sigmoid(x.clone()) * x.clone(); let _ = y.into_data(); });
    let a = d.clone().autodiff();
    let conv = Conv2dConfig::new([64,96],[3,3]).with_padding(PaddingConfig2d::Same).init(&a);
    let x = Tensor::<4>::random([8,64,16,32], Distribution::Normal(0.0,1.0), &a);
    time("train conv b8 64->96 16x32 fwd+bwd", || { let y = conv.forward(x.clone()); let g = y.sum().backward(); drop(g); });
    println!("threads {}", rayon::current_num_threads());
}
