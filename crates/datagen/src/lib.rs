//! wayguard-datagen: the data the simulator makes for the learned stages. It owns the
//! Cityscapes-layout datasets (writer, reader and checker, [`dataset`]), the forecaster's
//! sequence files (`wayguard-seq-1`, [`sequences`]) and the exact future masks that a perfect
//! forecaster would predict and perfect perception would see ([`future_masks`]), which the
//! shield's oracle and the closed-loop evaluation read. It depends on `wayguard-core`,
//! `wayguard-sim` (the world, rolled forward for the futures) and `wayguard-render` (the
//! head camera); perception and forecast training, the shield's `sim` feature, the guide and
//! evaluation depend on it.

pub mod dataset;
pub mod future_masks;
pub mod sequences;
