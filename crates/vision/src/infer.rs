//! Running the network on images: preprocessing to the model input, the forward pass in
//! inference mode, and reading the outputs back as plain arrays for post-processing.

use crate::data::{IMAGENET_MEAN, IMAGENET_STD, resize_nearest};
use crate::model::PanopticNet;
use crate::postprocess::RawOutput;
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor, TensorData};

/// The smallest image perception accepts, a quarter of the deployment input (260 x 512) each
/// way: the network's coarsest features are 1/32 of its input, which leaves a 128 x 64 image
/// 4 x 2 cells of context, and a person 20 m away about 2 pixels wide at a 70-degree field of
/// view. A smaller image is refused rather than upscaled into a confident guess.
pub const MIN_INPUT_WIDTH: usize = 128;
/// See [`MIN_INPUT_WIDTH`].
pub const MIN_INPUT_HEIGHT: usize = 64;

/// Normalised CHW floats from interleaved RGB bytes (already at the network size).
pub fn normalise(rgb: &[u8], width: usize, height: usize) -> Vec<f32> {
    let n = width * height;
    let mut out = vec![0.0f32; 3 * n];
    for (p, px) in rgb.chunks_exact(3).enumerate().take(n) {
        for c in 0..3 {
            out[c * n + p] = (px[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    out
}

/// Forward pass on a batch of normalised CHW images of one size, in inference mode.
pub fn run_batch(
    net: &PanopticNet,
    images: &[Vec<f32>],
    width: usize,
    height: usize,
    offset_scale: f32,
    device: &Device,
) -> Vec<RawOutput> {
    let b = images.len();
    let flat: Vec<f32> = images.iter().flatten().copied().collect();
    let x = Tensor::<4>::from_data(TensorData::new(flat, [b, 3, height, width]), device);
    let out = net.forward(x, false);
    let probs = burn::tensor::activation::softmax(out.semantic, 1);
    let (conf, arg) = probs.max_dim_with_indices(1);
    let semantic: Vec<i64> = arg
        .into_data()
        .convert::<i64>()
        .try_into_vec::<i64>()
        .expect("int data");
    let conf: Vec<f32> = conf
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float data");
    let center: Vec<f32> = sigmoid(out.center)
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float data");
    let offsets: Vec<f32> = (out.offsets * offset_scale as f64)
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float data");
    let n = width * height;
    (0..b)
        .map(|i| RawOutput {
            width,
            height,
            semantic: semantic[i * n..(i + 1) * n]
                .iter()
                .map(|&v| v as u8)
                .collect(),
            semantic_confidence: conf[i * n..(i + 1) * n].to_vec(),
            center: center[i * n..(i + 1) * n].to_vec(),
            offsets: offsets[i * 2 * n..(i + 1) * 2 * n].to_vec(),
        })
        .collect()
}

/// A loaded network in its deployment form (batch norms folded) with its post-processing:
/// `infer` takes an RGB image of any size and returns the panoptic frame at that size (the
/// network runs at `input`).
pub struct Panoptic {
    pub net: PanopticNet,
    /// Traffic-light state classifier; without it `lights` stay empty.
    pub signals: Option<(
        crate::traffic_light::SignalNet,
        crate::traffic_light::Thresholds,
    )>,
    pub input: (usize, usize),
    pub post: crate::postprocess::PostConfig,
    pub offset_scale: f32,
    pub device: Device,
    /// The same network in ONNX Runtime ([`Panoptic::with_runtime`]); `None`: flex runs it.
    onnx: Option<crate::onnx_runtime::OnnxNet>,
}

impl Panoptic {
    pub fn new(net: PanopticNet, (height, width): (usize, usize), device: Device) -> Self {
        Self {
            net: net.fold_batch_norms(),
            signals: None,
            input: (height, width),
            post: crate::postprocess::PostConfig::default(),
            offset_scale: crate::loss::LossConfig::default().offset_scale as f32,
            device,
            onnx: None,
        }
    }

    /// Runs the network on `runtime` from now on; for ONNX Runtime the loaded network is
    /// exported in memory at the input size and opened with `threads` intra-op threads (0: one
    /// per core). `Onnx` fails where ONNX Runtime cannot be loaded, naming what to install;
    /// `Auto` then falls back to flex.
    pub fn with_runtime(
        mut self,
        runtime: crate::onnx_runtime::Runtime,
        threads: usize,
    ) -> anyhow::Result<Self> {
        use crate::onnx_runtime::{Runtime, available};
        self.onnx = match runtime {
            Runtime::Flex => None,
            Runtime::Auto if !available() => None,
            Runtime::Onnx | Runtime::Auto => {
                let (h, w) = self.input;
                Some(crate::onnx_runtime::OnnxNet::new(
                    self.net.clone(),
                    h,
                    w,
                    threads,
                )?)
            }
        };
        Ok(self)
    }

    /// The engine that runs the network (never `Auto`).
    pub fn runtime(&self) -> crate::onnx_runtime::Runtime {
        match self.onnx {
            Some(_) => crate::onnx_runtime::Runtime::Onnx,
            None => crate::onnx_runtime::Runtime::Flex,
        }
    }

    /// The raw network output at the network input size; only ONNX Runtime can fail.
    pub fn raw(&self, rgb: &[u8], width: usize, height: usize) -> anyhow::Result<RawOutput> {
        if width < MIN_INPUT_WIDTH || height < MIN_INPUT_HEIGHT {
            anyhow::bail!(
                "image of {width} x {height} is smaller than the {MIN_INPUT_WIDTH} x \
                 {MIN_INPUT_HEIGHT} perception accepts"
            );
        }
        if Some(rgb.len()) != width.checked_mul(height).and_then(|n| n.checked_mul(3)) {
            anyhow::bail!(
                "image of {width} x {height} RGB needs {} bytes, got {}",
                width.saturating_mul(height).saturating_mul(3),
                rgb.len()
            );
        }
        let (h, w) = self.input;
        let resized = if (width, height) == (w, h) {
            normalise(rgb, w, h)
        } else {
            let image = crate::data::resize_rgb_to_unit(rgb, width, height, w, h);
            let n = w * h;
            let mut out = vec![0.0f32; 3 * n];
            for (p, px) in image.chunks_exact(3).enumerate() {
                for c in 0..3 {
                    out[c * n + p] = (px[c] - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
                }
            }
            out
        };
        self.forward(&resized)
    }

    /// The raw output for one normalised CHW image at the network input size, on the runtime
    /// in use.
    pub fn forward(&self, image: &[f32]) -> anyhow::Result<RawOutput> {
        if let Some(onnx) = &self.onnx {
            return onnx.run(image, self.offset_scale);
        }
        let (h, w) = self.input;
        if image.len() != 3 * h * w {
            anyhow::bail!(
                "network input: {} floats for a 3x{h}x{w} image",
                image.len()
            );
        }
        Ok(run_batch(
            &self.net,
            &[image.to_vec()],
            w,
            h,
            self.offset_scale,
            &self.device,
        )
        .pop()
        .expect("one image in, one out"))
    }

    /// Panoptic frame at the image's own size.
    pub fn infer(
        &self,
        rgb: &[u8],
        width: usize,
        height: usize,
    ) -> anyhow::Result<crate::postprocess::PanopticFrame> {
        Ok(self.infer_with_confidence(rgb, width, height)?.0)
    }

    /// [`Panoptic::infer`] and the mean semantic confidence (softmax probability of the
    /// argmax class) over the network's pixels, which a fail-safe can hold against a floor.
    pub fn infer_with_confidence(
        &self,
        rgb: &[u8],
        width: usize,
        height: usize,
    ) -> anyhow::Result<(crate::postprocess::PanopticFrame, f32)> {
        let raw = self.raw(rgb, width, height)?;
        let confidence = (raw
            .semantic_confidence
            .iter()
            .map(|&c| c as f64)
            .sum::<f64>()
            / raw.semantic_confidence.len().max(1) as f64) as f32;
        let mut f = self.resized(
            crate::postprocess::panoptic(&raw, &self.post),
            width,
            height,
        );
        if let Some((net, thresholds)) = &self.signals {
            f.lights = crate::traffic_light::classify_lights(
                net,
                thresholds,
                rgb,
                &f.semantic,
                width,
                height,
                &self.device,
            );
        }
        Ok((f, confidence))
    }

    fn resized(
        &self,
        f: crate::postprocess::PanopticFrame,
        width: usize,
        height: usize,
    ) -> crate::postprocess::PanopticFrame {
        if (f.width, f.height) == (width, height) {
            return f;
        }
        let sy = height as f32 / f.height as f32;
        let sx = width as f32 / f.width as f32;
        crate::postprocess::PanopticFrame {
            width,
            height,
            semantic: resize_nearest(&f.semantic, f.width, f.height, width, height, 1),
            instance: resize_nearest(&f.instance, f.width, f.height, width, height, 1),
            instances: f
                .instances
                .into_iter()
                .map(|mut i| {
                    i.center = (i.center.0 * sy, i.center.1 * sx);
                    i
                })
                .collect(),
            center_heatmap: resize_nearest(&f.center_heatmap, f.width, f.height, width, height, 1),
            lights: f.lights,
        }
    }
}
