//! Model files, as `wayguard_vision::checkpoint`: safetensors weights that carry their
//! architecture config in the header metadata (key `wayguard.forecast_config`), so a file can
//! only be loaded into the network it was saved from. Training saves f32; a shipped model may
//! be f16 (half the size; loading converts back to f32). Loading rejects NaN and infinite
//! weights.

use crate::ForecastError;
use crate::model::{ForecastNet, ModelConfig};
use burn::module::Module;
use burn::store::{FloatCastAdapter, ModuleSnapshot, SafetensorsStore};
use burn::tensor::{DType, Device};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::Path;

pub const CONFIG_KEY: &str = "wayguard.forecast_config";

fn model_err(path: &Path, message: impl Into<String>) -> ForecastError {
    ForecastError::Model {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Reads the config stored under `key` in a safetensors file's header.
pub fn read_config_as<C: DeserializeOwned>(path: &Path, key: &str) -> Result<C, ForecastError> {
    let bytes = std::fs::read(path).map_err(|e| model_err(path, format!("cannot read: {e}")))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| model_err(path, format!("not a safetensors file: {e}")))?;
    let text = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get(key))
        .ok_or_else(|| {
            model_err(
                path,
                format!("no `{key}` in the safetensors metadata: not a model file of this kind"),
            )
        })?;
    serde_json::from_str(text).map_err(|e| model_err(path, format!("bad `{key}`: {e}")))
}

/// The forecaster config stored in a model file.
pub fn read_config(path: &Path) -> Result<ModelConfig, ForecastError> {
    let c: ModelConfig = read_config_as(path, CONFIG_KEY)?;
    c.validate().map_err(|m| model_err(path, m))?;
    Ok(c)
}

/// Saves any module with its config under `key`, atomically (burn-store writes a scratch
/// sibling and renames it); `half` stores floats as f16.
pub fn save_module<M: Module, C: Serialize>(
    module: &M,
    config: &C,
    key: &str,
    path: &Path,
    half: bool,
) -> Result<(), ForecastError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(crate::io_err(dir))?;
    }
    let json = serde_json::to_string(config).expect("configs serialise");
    let mut store = SafetensorsStore::from_file(path)
        .overwrite(true)
        .metadata(key, json);
    if half {
        store = store.with_to_adapter(FloatCastAdapter::to(DType::F16));
    }
    module
        .save_into(&mut store)
        .map_err(|e| model_err(path, format!("cannot write: {e}")))
}

/// Loads weights into a module of the right architecture: every tensor must be present and
/// used, and finite.
pub fn load_module_into<M: Module>(module: &mut M, path: &Path) -> Result<(), ForecastError> {
    // Partial and unvalidated, so that what does not fit is named in one sentence instead of
    // the store's report of every tensor.
    let mut store = SafetensorsStore::from_file(path)
        .allow_partial(true)
        .validate(false)
        .with_from_adapter(FloatCastAdapter::to(DType::F32));
    let result = module.load_from(&mut store).map_err(|e| {
        model_err(
            path,
            format!("cannot load the weights (another architecture, or a damaged file): {e}"),
        )
    })?;
    if let Some(misfit) = wayguard_nn::misfit(&result) {
        return Err(model_err(
            path,
            format!("the weights do not fit the architecture in its own config: {misfit}"),
        ));
    }
    if let Some(tensor) = wayguard_vision::checkpoint::first_non_finite(module) {
        return Err(model_err(
            path,
            format!("tensor `{tensor}` holds NaN or infinite values"),
        ));
    }
    Ok(())
}

pub fn save(
    net: &ForecastNet,
    config: &ModelConfig,
    path: &Path,
    half: bool,
) -> Result<(), ForecastError> {
    save_module(net, config, CONFIG_KEY, path, half)
}

/// Loads a forecaster model file: the network its config describes, with its weights.
pub fn load(path: &Path, device: &Device) -> Result<(ForecastNet, ModelConfig), ForecastError> {
    let config = read_config(path)?;
    let mut net = config.init(device);
    load_module_into(&mut net, path)?;
    Ok((net, config))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_in_f32_and_f16_and_clear_errors() {
        let dir = std::env::temp_dir().join(format!("wayguard-fc-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let d = Device::flex();
        let cfg = ModelConfig::tiny();
        let _rng = crate::rng_test_lock();
        let net = cfg.init(&d);
        let w = |n: &ForecastNet| {
            n.cells[0]
                .w
                .weight
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        let p32 = dir.join("m32.safetensors");
        save(&net, &cfg, &p32, false).unwrap();
        let (back, c2) = load(&p32, &d).unwrap();
        assert_eq!(c2, cfg);
        assert_eq!(w(&back), w(&net));
        let p16 = dir.join("m16.safetensors");
        save(&net, &cfg, &p16, true).unwrap();
        assert!(std::fs::metadata(&p16).unwrap().len() < std::fs::metadata(&p32).unwrap().len());
        let (half, _) = load(&p16, &d).unwrap();
        for (a, b) in w(&half).iter().zip(w(&net)) {
            assert!((a - b).abs() <= 1e-3 * b.abs().max(1e-2), "{a} vs {b}");
        }
        // A file of another architecture, a foreign file, garbage.
        let mut other = ModelConfig::default().init(&d);
        let e = load_module_into(&mut other, &p32).unwrap_err().to_string();
        assert!(
            e.contains("m32.safetensors")
                && e.contains("tensor `stem.patch.weight` is [8, 2, 2, 2]")
                && e.contains("where the network wants [32, 2, 4, 4]"),
            "{e}"
        );
        let junk = dir.join("junk.safetensors");
        std::fs::write(&junk, b"not safetensors").unwrap();
        let e = load(&junk, &d).unwrap_err().to_string();
        assert!(e.contains("junk.safetensors"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
