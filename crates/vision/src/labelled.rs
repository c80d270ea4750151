//! A training frame decoded at its own size: the one type both dataset readers produce (the
//! Cityscapes layout through `wayguard_datagen::dataset`, Mapillary Vistas through
//! [`crate::vistas`]) and [`crate::data`] consumes, so that neither reader imports the other's
//! consumer.

/// A frame decoded at its own size, whatever its layout: what [`crate::data::prepare`]
/// resizes and augments.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelledImage {
    pub width: usize,
    pub height: usize,
    /// Interleaved 8-bit RGB.
    pub rgb: Vec<u8>,
    /// Cityscapes train ids, 255 ignored.
    pub train_ids: Vec<u8>,
    /// Instance ids as [`crate::targets::build`] reads them: >= 1000 for thing instances.
    pub instances: Vec<u16>,
}
