//! The panoptic network in ONNX Runtime: the deployment runtime for phones and desktops, which
//! runs the same exported graph several times faster than burn's `flex` on a CPU.
//!
//! ONNX Runtime is a C++ library; wayguard never links or downloads it. The `ort` crate loads it
//! at run time (`load-dynamic`) from `ORT_DYLIB_PATH` or, failing that, from the Python package
//! `onnxruntime` (`pip install onnxruntime`), so a plain build still needs nothing but
//! crates.io and the flex runtime works without the library. The network is exported in
//! memory from the loaded weights ([`crate::onnx::export`]), so both runtimes always run the
//! same model.

use crate::model::PanopticNet;
use crate::postprocess::RawOutput;
use anyhow::{Context, Result, anyhow, bail};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

/// Which engine runs the panoptic network.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Runtime {
    /// burn 0.22 on its pure-Rust `flex` CPU backend (always available).
    #[default]
    Flex,
    /// The exported graph in ONNX Runtime, loaded at run time.
    Onnx,
    /// ONNX Runtime where it can be loaded, else flex.
    Auto,
}

impl Runtime {
    pub fn name(self) -> &'static str {
        match self {
            Runtime::Flex => "flex",
            Runtime::Onnx => "onnx",
            Runtime::Auto => "auto",
        }
    }
}

impl std::str::FromStr for Runtime {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "flex" => Ok(Runtime::Flex),
            "onnx" => Ok(Runtime::Onnx),
            "auto" => Ok(Runtime::Auto),
            other => Err(format!("unknown runtime {other:?}: flex, onnx or auto")),
        }
    }
}

/// Where the ONNX Runtime shared library is: `ORT_DYLIB_PATH`, else the `capi` folder of a
/// pip-installed `onnxruntime` found through `python3`.
pub fn library_path() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        if !p.is_file() {
            bail!("ORT_DYLIB_PATH={}: no such file", p.display());
        }
        return Ok(p);
    }
    let out = std::process::Command::new("python3")
        .args([
            "-c",
            "import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))",
        ])
        .output();
    let not_found = || {
        anyhow!(
            "ONNX Runtime not found: set ORT_DYLIB_PATH to libonnxruntime.so (or .dylib/.dll), \
             or `pip install onnxruntime`"
        )
    };
    let out = out.map_err(|_| not_found())?;
    if !out.status.success() {
        return Err(not_found());
    }
    let capi = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()).join("capi");
    let mut libs: Vec<PathBuf> = std::fs::read_dir(&capi)
        .map_err(|_| not_found())?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("libonnxruntime.") || n == "onnxruntime.dll")
        })
        .collect();
    libs.sort();
    libs.pop().ok_or_else(not_found)
}

/// Loads the library once per process; later calls return the first outcome.
fn environment() -> Result<&'static ort::environment::Environment> {
    static ENV: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();
    ENV.get_or_init(|| {
        let path = library_path().map_err(|e| e.to_string())?;
        ort::init_from(&path)
            .map_err(|e| format!("{}: cannot load ONNX Runtime: {e}", path.display()))?
            .with_name("wayguard")
            .build()
            .map_err(|e| format!("{}: ONNX Runtime environment: {e}", path.display()))
    })
    .as_ref()
    .map_err(|e| anyhow!("{e}"))
}

/// Whether ONNX Runtime can be loaded here (tests skip the comparison when it cannot).
pub fn available() -> bool {
    environment().is_ok()
}

/// The exported panoptic network in an ONNX Runtime session, for one input size.
pub struct OnnxNet {
    session: Mutex<Session>,
    height: usize,
    width: usize,
}

impl OnnxNet {
    /// Exports `net` (unfolded: the export folds its batch norms) for `height` x `width` and
    /// opens it with `threads` intra-op threads (0: ONNX Runtime's choice, one per core).
    pub fn new(net: PanopticNet, height: usize, width: usize, threads: usize) -> Result<Self> {
        let bytes = crate::onnx::export(net, height, width);
        let session = Session::builder(environment()?)
            .and_then(|b| {
                b.with_optimization_level(GraphOptimizationLevel::Level3)
                    .map_err(|e| e.into())
            })
            .and_then(|b| b.with_intra_threads(threads).map_err(|e| e.into()))
            .and_then(|mut b| b.commit_from_memory(&bytes))
            .map_err(|e| anyhow!("ONNX Runtime rejected the exported network: {e}"))?;
        Ok(Self {
            session: Mutex::new(session),
            height,
            width,
        })
    }

    /// The raw outputs for one normalised CHW image at the session's size, with the same
    /// read-out as the flex path ([`crate::infer::run_batch`]): argmax class and its softmax
    /// probability, sigmoid centers, offsets times `offset_scale`.
    pub fn run(&self, image: &[f32], offset_scale: f32) -> Result<RawOutput> {
        let (h, w) = (self.height, self.width);
        if image.len() != 3 * h * w {
            bail!("ONNX input: {} floats for a 3x{h}x{w} image", image.len());
        }
        let input = TensorRef::from_array_view(([1usize, 3, h, w], image))
            .map_err(|e| anyhow!("ONNX input tensor: {e}"))?;
        let mut session = self
            .session
            .lock()
            .map_err(|_| anyhow!("ONNX session poisoned by an earlier panic"))?;
        let outputs = session
            .run(ort::inputs!["image" => input])
            .map_err(|e| anyhow!("ONNX Runtime run failed: {e}"))?;
        let n = h * w;
        let read = |name: &str| -> Result<Vec<f32>> {
            let value = outputs
                .get(name)
                .with_context(|| format!("ONNX output {name:?} missing"))?;
            let (_, data) = value
                .try_extract_tensor::<f32>()
                .map_err(|e| anyhow!("ONNX output {name:?}: {e}"))?;
            Ok(data.to_vec())
        };
        let (logits, center, offsets) = (read("semantic")?, read("center")?, read("offsets")?);
        let classes = logits.len() / n;
        if !(1..=255).contains(&classes) || logits.len() != classes * n {
            bail!(
                "ONNX output \"semantic\": {} values for {h}x{w} pixels",
                logits.len()
            );
        }
        if center.len() != n || offsets.len() != 2 * n {
            bail!(
                "ONNX outputs \"center\"/\"offsets\": {}/{} values, expected {n}/{}",
                center.len(),
                offsets.len(),
                2 * n
            );
        }
        let (semantic, semantic_confidence) = argmax_softmax(&logits, n);
        Ok(RawOutput {
            width: w,
            height: h,
            semantic,
            semantic_confidence,
            center: center.iter().map(|&v| 1.0 / (1.0 + (-v).exp())).collect(),
            offsets: offsets.iter().map(|&v| v * offset_scale).collect(),
        })
    }
}

/// Per pixel of channel-major logits: the argmax channel and its softmax probability,
/// `1 / sum_c exp(l_c - l_max)`.
pub fn argmax_softmax(logits: &[f32], pixels: usize) -> (Vec<u8>, Vec<f32>) {
    let classes = logits.len() / pixels.max(1);
    let mut best = vec![0u8; pixels];
    let mut max = logits[..pixels].to_vec();
    for c in 1..classes {
        let plane = &logits[c * pixels..(c + 1) * pixels];
        for p in 0..pixels {
            if plane[p] > max[p] {
                max[p] = plane[p];
                best[p] = c as u8;
            }
        }
    }
    let mut sum = vec![0.0f32; pixels];
    for c in 0..classes {
        let plane = &logits[c * pixels..(c + 1) * pixels];
        for p in 0..pixels {
            sum[p] += (plane[p] - max[p]).exp();
        }
    }
    (best, sum.iter().map(|s| 1.0 / s).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::infer::{normalise, run_batch};
    use crate::model::ModelConfig;

    #[test]
    fn argmax_softmax_matches_a_hand_computed_case() {
        // Two pixels, three classes: pixel 0 logits (0, ln 2, 0), pixel 1 (1, 1, 1).
        let logits = [0.0, 1.0, 2f32.ln(), 1.0, 0.0, 1.0];
        let (best, conf) = argmax_softmax(&logits, 2);
        assert_eq!(best, [1, 0]);
        assert!((conf[0] - 0.5).abs() < 1e-6);
        assert!((conf[1] - 1.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn runtime_names_round_trip() {
        for r in [Runtime::Flex, Runtime::Onnx, Runtime::Auto] {
            assert_eq!(r.name().parse::<Runtime>(), Ok(r));
        }
        assert!("tch".parse::<Runtime>().is_err());
    }

    /// ONNX Runtime and flex give the same raw outputs for the same network and image. Needs the
    /// library (ORT_DYLIB_PATH or `pip install onnxruntime`); skipped with a message without it.
    #[test]
    fn onnx_runtime_matches_flex() {
        if let Err(e) = environment() {
            eprintln!("skipped: {e}");
            return;
        }
        let device = crate::Device::default();
        let net = ModelConfig::tiny().init(&device);
        let (h, w) = (32, 64);
        let rgb: Vec<u8> = (0..h * w * 3).map(|i| ((i * 37) % 251) as u8).collect();
        let image = normalise(&rgb, w, h);
        let flex = run_batch(
            &net.clone().fold_batch_norms(),
            std::slice::from_ref(&image),
            w,
            h,
            20.0,
            &device,
        )
        .pop()
        .unwrap();
        let onnx = OnnxNet::new(net, h, w, 1)
            .unwrap()
            .run(&image, 20.0)
            .unwrap();
        let max_diff = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max)
        };
        assert!(max_diff(&flex.center, &onnx.center) < 1e-4);
        assert!(max_diff(&flex.offsets, &onnx.offsets) < 1e-3);
        assert!(max_diff(&flex.semantic_confidence, &onnx.semantic_confidence) < 1e-4);
        let agree = flex
            .semantic
            .iter()
            .zip(&onnx.semantic)
            .filter(|(a, b)| a == b)
            .count();
        // Near-ties may flip the argmax under float rounding, nothing more.
        assert!(agree as f64 >= 0.999 * (h * w) as f64);
        assert!(
            OnnxNet::new(ModelConfig::tiny().init(&device), h, w, 1)
                .unwrap()
                .run(&image[1..], 20.0)
                .is_err()
        );
    }
}
