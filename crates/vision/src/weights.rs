//! Importing torchvision-named MobileNetV3-Large weights (`features.N...` as in
//! `torchvision.models.mobilenet_v3_large().state_dict()`, saved with
//! `safetensors.torch.save_file`), so a user's ImageNet weights drop into the backbone. Every
//! expected tensor is checked by name and shape first; a file that does not fit is rejected with
//! the full list of missing and mis-shaped tensors, and nothing is half-loaded.

use crate::model::backbone::{InvertedResidual, MobileNetV3};
use crate::model::layers::{ConvBnAct, SqueezeExcite};
use burn::module::{Param, RunningState};
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor, TensorData};
use safetensors::{Dtype, SafeTensors};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{path}: cannot read: {message}")]
    Read { path: String, message: String },
    #[error("{path}: tensor `{name}` has dtype {dtype}; expected F32, F16 or BF16")]
    Dtype {
        path: String,
        name: String,
        dtype: String,
    },
    #[error(
        "{path}: does not fit MobileNetV3-Large at this width ({} missing, {} mis-shaped):{}{}",
        missing.len(), misshaped.len(), list("missing", missing), list("mis-shaped", misshaped)
    )]
    Mismatch {
        path: String,
        missing: Vec<String>,
        misshaped: Vec<String>,
    },
}

fn list(what: &str, items: &[String]) -> String {
    if items.is_empty() {
        String::new()
    } else {
        format!("\n  {what}: {}", items.join(", "))
    }
}

/// What an import did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImportReport {
    pub loaded: usize,
    /// Tensors in the file that the backbone does not use (e.g. `classifier.*`,
    /// `num_batches_tracked`).
    pub unused: Vec<String>,
}

/// The torchvision name -> shape of every backbone tensor, in torchvision's order.
fn expected(net: &MobileNetV3, prefix: &str) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    let mut conv_bn = |name: String, c: &ConvBnAct| {
        out.push((format!("{name}.0.weight"), c.conv.weight.dims().to_vec()));
        let ch = c.bn.gamma.dims()[0];
        for t in ["weight", "bias", "running_mean", "running_var"] {
            out.push((format!("{name}.1.{t}"), vec![ch]));
        }
    };
    conv_bn(format!("{prefix}0"), &net.stem);
    let mut se_entries = Vec::new();
    for (i, block) in net.blocks.iter().enumerate() {
        let base = format!("{prefix}{}.block", i + 1);
        let mut j = 0;
        if let Some(e) = &block.expand {
            conv_bn(format!("{base}.{j}"), e);
            j += 1;
        }
        conv_bn(format!("{base}.{j}"), &block.depthwise);
        j += 1;
        if let Some(se) = &block.squeeze_excite {
            se_entries.push((format!("{base}.{j}"), se_shapes(se)));
            j += 1;
        }
        conv_bn(format!("{base}.{j}"), &block.project);
    }
    conv_bn(format!("{prefix}16"), &net.last);
    for (name, shapes) in se_entries {
        for (leaf, shape) in shapes {
            out.push((format!("{name}.{leaf}"), shape));
        }
    }
    out
}

fn se_shapes(se: &SqueezeExcite) -> Vec<(&'static str, Vec<usize>)> {
    let bias = |c: &Conv2d| c.bias.as_ref().map_or(vec![0], |b| b.dims().to_vec());
    vec![
        ("fc1.weight", se.fc1.weight.dims().to_vec()),
        ("fc1.bias", bias(&se.fc1)),
        ("fc2.weight", se.fc2.weight.dims().to_vec()),
        ("fc2.bias", bias(&se.fc2)),
    ]
}

fn to_f32(
    path: &str,
    name: &str,
    view: &safetensors::tensor::TensorView<'_>,
) -> Result<Vec<f32>, ImportError> {
    let b = view.data();
    Ok(match view.dtype() {
        Dtype::F32 => b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Dtype::F16 => b
            .chunks_exact(2)
            .map(|c| half_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        Dtype::BF16 => b
            .chunks_exact(2)
            .map(|c| f32::from_bits((u16::from_le_bytes([c[0], c[1]]) as u32) << 16))
            .collect(),
        other => {
            return Err(ImportError::Dtype {
                path: path.into(),
                name: name.into(),
                dtype: format!("{other:?}"),
            });
        }
    })
}

/// IEEE 754 binary16 to binary32.
fn half_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, f) => {
            // Subnormal: value = f * 2^-24.
            let v = f as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        (0x1f, f) => sign | 0x7f80_0000 | (f << 13),
        (e, f) => sign | ((e + 127 - 15) << 23) | (f << 13),
    };
    f32::from_bits(bits)
}

/// Loads torchvision-named weights into the backbone. `prefix` is the name prefix of
/// `features` in the file (`"features."` for a plain `mobilenet_v3_large().state_dict()`).
pub fn import_torchvision(
    net: &mut MobileNetV3,
    path: &Path,
    prefix: &str,
    device: &Device,
) -> Result<ImportReport, ImportError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| ImportError::Read {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let file = SafeTensors::deserialize(&bytes).map_err(|e| ImportError::Read {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let want = expected(net, prefix);
    let mut missing = Vec::new();
    let mut misshaped = Vec::new();
    let mut values: BTreeMap<String, Tensor<1>> = BTreeMap::new();
    for (name, shape) in &want {
        match file.tensor(name) {
            Err(_) => missing.push(name.clone()),
            Ok(view) if view.shape() != shape.as_slice() => {
                misshaped.push(format!("{name} {:?} (expected {shape:?})", view.shape()));
            }
            Ok(view) => {
                let data = to_f32(&p, name, &view)?;
                let n = data.len();
                values.insert(
                    name.clone(),
                    Tensor::from_data(TensorData::new(data, [n]), device),
                );
            }
        }
    }
    if !missing.is_empty() || !misshaped.is_empty() {
        return Err(ImportError::Mismatch {
            path: p,
            missing,
            misshaped,
        });
    }
    let used: BTreeSet<&str> = want.iter().map(|(n, _)| n.as_str()).collect();
    let unused = file
        .names()
        .into_iter()
        .filter(|n| !used.contains(*n))
        .map(str::to_owned)
        .collect();

    let mut take = |name: String| values.remove(&name).expect("checked above");
    let mut set_conv_bn = |name: String, c: &mut ConvBnAct| {
        let shape: [usize; 4] = c.conv.weight.dims();
        c.conv.weight = Param::from_tensor(take(format!("{name}.0.weight")).reshape(shape));
        c.bn.gamma = Param::from_tensor(take(format!("{name}.1.weight")));
        c.bn.beta = Param::from_tensor(take(format!("{name}.1.bias")));
        c.bn.running_mean = RunningState::new(take(format!("{name}.1.running_mean")));
        c.bn.running_var = RunningState::new(take(format!("{name}.1.running_var")));
    };
    set_conv_bn(format!("{prefix}0"), &mut net.stem);
    let mut se_names = Vec::new();
    for (i, block) in net.blocks.iter_mut().enumerate() {
        let base = format!("{prefix}{}.block", i + 1);
        let mut j = 0;
        if let Some(e) = &mut block.expand {
            set_conv_bn(format!("{base}.{j}"), e);
            j += 1;
        }
        set_conv_bn(format!("{base}.{j}"), &mut block.depthwise);
        j += 1;
        if block.squeeze_excite.is_some() {
            se_names.push((i, format!("{base}.{j}")));
            j += 1;
        }
        set_conv_bn(format!("{base}.{j}"), &mut block.project);
    }
    set_conv_bn(format!("{prefix}16"), &mut net.last);
    for (i, name) in se_names {
        set_se(&mut net.blocks[i], &name, &mut take);
    }
    Ok(ImportReport {
        loaded: want.len(),
        unused,
    })
}

fn set_se(block: &mut InvertedResidual, name: &str, take: &mut impl FnMut(String) -> Tensor<1>) {
    let se = block.squeeze_excite.as_mut().expect("caller checked");
    for (conv, fc) in [(&mut se.fc1, "fc1"), (&mut se.fc2, "fc2")] {
        let shape: [usize; 4] = conv.weight.dims();
        conv.weight = Param::from_tensor(take(format!("{name}.{fc}.weight")).reshape(shape));
        conv.bias = Some(Param::from_tensor(take(format!("{name}.{fc}.bias"))));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelConfig;
    use safetensors::tensor::TensorView;

    /// Writes a torchvision-style file for the backbone at `width`, with value = running index,
    /// optionally dropping or reshaping one tensor, plus a classifier tensor that is unused.
    fn write_file(
        path: &Path,
        width: f64,
        drop: Option<&str>,
        reshape: Option<&str>,
    ) -> Vec<(String, Vec<usize>)> {
        let device = Device::flex();
        let net = ModelConfig {
            width,
            ..ModelConfig::tiny()
        }
        .init(&device)
        .backbone;
        let mut want = expected(&net, "features.");
        want.push(("classifier.0.weight".into(), vec![4, 2]));
        let mut buffers: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (k, (name, shape)) in want.iter().enumerate() {
            if Some(name.as_str()) == drop {
                continue;
            }
            let mut shape = shape.clone();
            if Some(name.as_str()) == reshape {
                shape[0] += 1;
            }
            let n: usize = shape.iter().product();
            let bytes: Vec<u8> = (0..n)
                .flat_map(|i| ((k * 1000 + i) as f32).to_le_bytes())
                .collect();
            buffers.push((name.clone(), shape, bytes));
        }
        let views: Vec<(String, TensorView<'_>)> = buffers
            .iter()
            .map(|(n, s, b)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
                )
            })
            .collect();
        safetensors::serialize_to_file(views, None, path).unwrap();
        want
    }

    #[test]
    fn torchvision_names_load_into_the_right_tensors() {
        let dir = std::env::temp_dir().join(format!("wayguard-tv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("mnv3.safetensors");
        let want = write_file(&path, 0.25, None, None);
        let device = Device::flex();
        let mut net = ModelConfig::tiny().init(&device).backbone;
        let report = import_torchvision(&mut net, &path, "features.", &device).unwrap();
        assert_eq!(report.loaded, want.len() - 1);
        assert_eq!(report.unused, vec!["classifier.0.weight".to_owned()]);
        // The stem conv is entry 0: values 0, 1, 2, ...
        let stem: Vec<f32> = net
            .stem
            .conv
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(&stem[..3], &[0.0, 1.0, 2.0]);
        // An SE block's fc2 bias.
        let k = want
            .iter()
            .position(|(n, _)| n == "features.4.block.2.fc2.bias")
            .unwrap();
        let b: Vec<f32> = net.blocks[3]
            .squeeze_excite
            .as_ref()
            .unwrap()
            .fc2
            .bias
            .as_ref()
            .unwrap()
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(b[0], (k * 1000) as f32);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_and_misshaped_tensors_are_all_listed() {
        let dir = std::env::temp_dir().join(format!("wayguard-tv-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.safetensors");
        write_file(
            &path,
            0.25,
            Some("features.16.1.running_var"),
            Some("features.3.block.1.0.weight"),
        );
        let device = Device::flex();
        let mut net = ModelConfig::tiny().init(&device).backbone;
        let err = import_torchvision(&mut net, &path, "features.", &device)
            .unwrap_err()
            .to_string();
        assert!(err.contains("bad.safetensors"), "{err}");
        assert!(err.contains("missing: features.16.1.running_var"), "{err}");
        assert!(err.contains("features.3.block.1.0.weight"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn half_precision_converts_exactly() {
        assert_eq!(half_to_f32(0x3c00), 1.0);
        assert_eq!(half_to_f32(0xc000), -2.0);
        assert_eq!(half_to_f32(0x0001), 5.960_464_5e-8);
        assert!(half_to_f32(0x7e00).is_nan());
    }
}
