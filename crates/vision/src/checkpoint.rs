//! Model files: safetensors weights that carry their architecture config in the header
//! metadata (key `wayguard.model_config`), so a file can only be loaded into the network it was
//! saved from. Saving is atomic (burn-store writes a scratch sibling and renames it). Training
//! saves f32; the shipped model is f16 (half the size in git; loading converts back to f32, and
//! `eval perception --ship` scores the f16 file itself).

use crate::model::{ModelConfig, PanopticNet};
use burn::module::Module;
use burn::store::{FloatCastAdapter, ModuleSnapshot, SafetensorsStore};
use burn::tensor::{DType, Device};
use std::path::Path;
use wayguard_nn::misfit;

const CONFIG_KEY: &str = "wayguard.model_config";

#[derive(Debug, thiserror::Error)]
pub enum ModelFileError {
    #[error("{path}: cannot read: {message}")]
    Read { path: String, message: String },
    #[error(
        "{path}: not a wayguard perception model: no `{CONFIG_KEY}` in the safetensors metadata"
    )]
    NoConfig { path: String },
    #[error("{path}: bad `{CONFIG_KEY}`: {message}")]
    BadConfig { path: String, message: String },
    #[error("{path}: the weights do not fit the architecture in its own config: {misfit}")]
    Mismatch { path: String, misfit: String },
    #[error("{path}: tensor `{tensor}` holds NaN or infinite values")]
    NonFinite { path: String, tensor: String },
    #[error("{path}: cannot write: {message}")]
    Write { path: String, message: String },
}

/// Reads the architecture config stored in a model file's header.
pub fn read_config(path: &Path) -> Result<ModelConfig, ModelFileError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| ModelFileError::Read {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| ModelFileError::Read {
            path: p.clone(),
            message: e.to_string(),
        })?;
    let text = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get(CONFIG_KEY))
        .ok_or(ModelFileError::NoConfig { path: p.clone() })?;
    let config: ModelConfig =
        serde_json::from_str(text).map_err(|e| ModelFileError::BadConfig {
            path: p.clone(),
            message: e.to_string(),
        })?;
    config
        .validate()
        .map_err(|message| ModelFileError::BadConfig { path: p, message })?;
    Ok(config)
}

/// Saves the network with its config; `half` stores floats as f16.
pub fn save(
    net: &PanopticNet,
    config: &ModelConfig,
    path: &Path,
    half: bool,
) -> Result<(), ModelFileError> {
    let p = path.display().to_string();
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| ModelFileError::Write {
            path: p.clone(),
            message: e.to_string(),
        })?;
    }
    let json = serde_json::to_string(config).expect("config serialises");
    let mut store = SafetensorsStore::from_file(path)
        .overwrite(true)
        .metadata(CONFIG_KEY, json);
    if half {
        store = store.with_to_adapter(FloatCastAdapter::to(DType::F16));
    }
    net.save_into(&mut store)
        .map_err(|e| ModelFileError::Write {
            path: p,
            message: e.to_string(),
        })
}

/// Loads a model file: builds the network its config describes, loads every tensor (all must be
/// present and used), and rejects NaN or infinite weights.
pub fn load(path: &Path, device: &Device) -> Result<(PanopticNet, ModelConfig), ModelFileError> {
    let config = read_config(path)?;
    let mut net = config.init(device);
    load_into(&mut net, path)?;
    Ok((net, config))
}

/// Loads weights into an existing network of the right architecture.
pub fn load_into(net: &mut PanopticNet, path: &Path) -> Result<(), ModelFileError> {
    let p = path.display().to_string();
    // Partial and unvalidated, so that what does not fit comes back as data for `misfit`
    // instead of the store's own report, which lists every tensor.
    let mut store = SafetensorsStore::from_file(path)
        .allow_partial(true)
        .validate(false)
        .with_from_adapter(FloatCastAdapter::to(DType::F32));
    let result = net
        .load_from(&mut store)
        .map_err(|e| ModelFileError::Read {
            path: p.clone(),
            message: e.to_string(),
        })?;
    if let Some(misfit) = misfit(&result) {
        return Err(ModelFileError::Mismatch { path: p, misfit });
    }
    if let Some(tensor) = first_non_finite(net) {
        return Err(ModelFileError::NonFinite { path: p, tensor });
    }
    Ok(())
}

/// The path of the first parameter holding a NaN or infinity, if any.
pub fn first_non_finite<M: Module>(net: &M) -> Option<String> {
    use burn::module::{ModuleVisitor, Param};
    use burn::tensor::Tensor;
    struct Finder {
        path: Vec<String>,
        found: Option<String>,
    }
    impl ModuleVisitor for Finder {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if self.found.is_some() {
                return;
            }
            let finite = param.val().into_data().iter::<f32>().all(|v| v.is_finite());
            if !finite {
                self.found = Some(self.path.join("."));
            }
        }
    }
    let mut f = Finder {
        path: Vec::new(),
        found: None,
    };
    net.visit(&mut f);
    f.found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_clear_errors() {
        let dir = std::env::temp_dir().join(format!("wayguard-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let device = Device::flex();
        let config = ModelConfig::tiny();
        let net = config.init(&device);
        let path = dir.join("m.safetensors");
        save(&net, &config, &path, false).unwrap();
        let (loaded, c2) = load(&path, &device).unwrap();
        assert_eq!(c2, config);
        let a = net.backbone.stem.conv.weight.val().into_data();
        let b = loaded.backbone.stem.conv.weight.val().into_data();
        assert_eq!(a, b);

        // f16: half the bytes, loads back as f32 within f16's rounding.
        let half = dir.join("h.safetensors");
        save(&net, &config, &half, true).unwrap();
        let size = |p: &Path| std::fs::metadata(p).unwrap().len();
        assert!(
            size(&half) * 10 < size(&path) * 6,
            "{} {}",
            size(&half),
            size(&path)
        );
        let (h, _) = load(&half, &device).unwrap();
        let hb = h.backbone.stem.conv.weight.val().into_data();
        for (x, y) in a.iter::<f32>().zip(hb.iter::<f32>()) {
            assert!((x - y).abs() <= 1e-3 * x.abs().max(1e-2), "{x} {y}");
        }

        // A file of another architecture: loading it into the default network fails by name.
        // It names the first tensor that does not fit with both shapes, in a line or two.
        let mut other = ModelConfig::default().init(&device);
        let err = load_into(&mut other, &path).unwrap_err().to_string();
        assert!(err.contains("m.safetensors"), "{err}");
        assert!(
            err.contains("tensor `") && err.contains("where the network wants ["),
            "{err}"
        );
        assert!(err.contains("tensors do not fit"), "{err}");
        assert!(err.len() < 400, "{} bytes: {err}", err.len());

        // A model whose weights hold a NaN.
        let mut broken = config.init(&device);
        let w = broken.backbone.stem.conv.weight.val();
        let nan = w.clone().mask_fill(w.ones_like().equal_elem(1.0), f32::NAN);
        broken.backbone.stem.conv.weight = burn::module::Param::from_tensor(nan);
        let nan_path = dir.join("nan.safetensors");
        save(&broken, &config, &nan_path, false).unwrap();
        let err = load(&nan_path, &device).unwrap_err().to_string();
        assert!(
            err.contains("nan.safetensors") && err.contains("NaN"),
            "{err}"
        );

        // Not a model file at all.
        let junk = dir.join("junk.safetensors");
        std::fs::write(&junk, b"not safetensors").unwrap();
        let err = load(&junk, &device).unwrap_err().to_string();
        assert!(err.contains("junk.safetensors"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
