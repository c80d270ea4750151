//! wayguard-vision: panoptic perception. It owns the MobileNetV3-FPN panoptic network
//! (Panoptic-DeepLab style: semantic logits, instance centers and offsets), its losses, training
//! loop and data loaders (Cityscapes layout, Mapillary Vistas), the NMS-free post-processing into
//! a panoptic map, and the torchvision weight importer.
//!
//! It depends on `wayguard-core` (the Cityscapes label table, PNG files, run directories),
//! `wayguard-nn` (seeded initialisation, resumable checkpoints), and `wayguard-datagen`
//! with `wayguard-sim` and `wayguard-render` (the Cityscapes-layout dataset reader and the
//! frames it renders for a leg); later
//! stages (forecast, guide, eval) and the CLI depend on it. Deep learning is burn 0.22 on the
//! pure-Rust `flex` CPU backend; tensors carry their backend in their `Device`.

pub mod backend;
pub mod checkpoint;
pub mod data;
pub mod infer;
pub mod labelled;
pub mod ledger;
pub mod loss;
pub mod model;
pub mod onnx;
pub mod onnx_runtime;
pub mod overlay;
pub mod postprocess;
pub mod targets;
pub mod traffic_light;
pub mod train;
pub mod vistas;
pub mod weights;

pub use burn::tensor::Device;
pub use infer::{MIN_INPUT_HEIGHT, MIN_INPUT_WIDTH};
pub use model::{ModelConfig, NetOutput, PanopticNet, ParamCounts};
