//! Which burn backend runs the network: `flex` (pure Rust, the default and the only one a plain
//! `cargo build` has), libtorch through burn's `tch` backend (cargo feature `tch`; a training
//! accelerator on CPU and the GPU path for users with CUDA), or burn's CubeCL `cuda` backend
//! (cargo feature `cuda`). The code above this module is the same for every backend: burn 0.22
//! tensors carry their backend in their [`Device`].
//!
//! libtorch comes from PyPI's `torch==2.9.0`, the version burn-tch 0.22 is built against (see
//! `docs/training.md`): build with `LIBTORCH_USE_PYTORCH=1 cargo build --release --features
//! tch`, run with `LD_LIBRARY_PATH` set to the wheel's `torch/lib`.

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

/// A backend by name, as `--backend` takes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// burn's pure-Rust CPU backend.
    Flex,
    /// libtorch on the CPU (cargo feature `tch`).
    Libtorch,
    /// libtorch on the first CUDA GPU (cargo feature `tch`, libtorch's CUDA build).
    LibtorchCuda,
    /// burn's CubeCL CUDA backend on the first GPU (cargo feature `cuda`).
    Cuda,
}

#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error(
        "backend `{name}`: this wayguard was built without the cargo feature `{feature}`; \
         rebuild with `cargo build --release --features {feature}` (docs/training.md)"
    )]
    NotBuilt {
        name: &'static str,
        feature: &'static str,
    },
    #[error("unknown backend `{0}`: one of flex, libtorch, libtorch-cuda, cuda")]
    Unknown(String),
}

impl std::str::FromStr for Backend {
    type Err = BackendError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "flex" => Ok(Backend::Flex),
            "libtorch" => Ok(Backend::Libtorch),
            "libtorch-cuda" => Ok(Backend::LibtorchCuda),
            "cuda" => Ok(Backend::Cuda),
            other => Err(BackendError::Unknown(other.to_owned())),
        }
    }
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Flex => "flex",
            Backend::Libtorch => "libtorch",
            Backend::LibtorchCuda => "libtorch-cuda",
            Backend::Cuda => "cuda",
        }
    }

    /// The cargo feature the backend needs (`None` for flex, always built).
    pub fn feature(self) -> Option<&'static str> {
        match self {
            Backend::Flex => None,
            Backend::Libtorch | Backend::LibtorchCuda => Some("tch"),
            Backend::Cuda => Some("cuda"),
        }
    }

    /// The backend's device, or why this build has none.
    pub fn device(self) -> Result<Device, BackendError> {
        let not_built = || BackendError::NotBuilt {
            name: self.name(),
            feature: self.feature().unwrap_or_default(),
        };
        match self {
            Backend::Flex => Ok(Device::flex()),
            // burn marks its tch backend deprecated upstream; wayguard keeps it as an optional
            // training accelerator (PyTorch's CPU kernels are ~4x flex's on this network).
            #[cfg(feature = "tch")]
            #[allow(deprecated)]
            Backend::Libtorch => Ok(Device::libtorch()),
            #[cfg(feature = "tch")]
            #[allow(deprecated)]
            Backend::LibtorchCuda => Ok(Device::libtorch_cuda(0)),
            #[cfg(feature = "cuda")]
            Backend::Cuda => Ok(Device::cuda(0)),
            #[allow(unreachable_patterns)]
            _ => Err(not_built()),
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for b in [
            Backend::Flex,
            Backend::Libtorch,
            Backend::LibtorchCuda,
            Backend::Cuda,
        ] {
            assert_eq!(b.name().parse::<Backend>().unwrap(), b);
        }
        let err = "torch".parse::<Backend>().unwrap_err().to_string();
        assert!(err.contains("torch") && err.contains("libtorch"), "{err}");
    }

    #[test]
    fn flex_is_always_built_and_a_missing_feature_is_named() {
        assert!(Backend::Flex.device().is_ok());
        if cfg!(not(feature = "tch")) {
            let err = Backend::Libtorch.device().unwrap_err().to_string();
            assert!(err.contains("--features tch"), "{err}");
        }
    }
}
