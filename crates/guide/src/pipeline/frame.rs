//! A camera frame as the pipeline takes it, with a live simulator frame's privileged view.

use super::*;

/// What a live simulator frame carries besides its pixels: privileged access to the world
/// that rendered it, for ground-truth perception, the simulator's planner and the exact
/// camera mount. A real camera has none of this.
#[derive(Clone, Copy)]
pub struct SimView<'a> {
    /// The rendered frame: RGB and its exact labels, instances and lights.
    pub render: &'a RenderedFrame,
    pub world: &'a World,
    pub renderer: &'a Renderer,
    pub appearance: &'a Appearance,
    pub observation: &'a Observation,
}

/// One camera frame: interleaved RGB bytes, row-major, top row first.
#[derive(Clone, Copy)]
pub struct CameraFrame<'a> {
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) rgb: &'a [u8],
    pub(super) sim: Option<SimView<'a>>,
}

impl<'a> CameraFrame<'a> {
    /// A frame from a camera or a file; checked so that every stage can read it.
    pub fn new(width: usize, height: usize, rgb: &'a [u8]) -> Result<Self, GuideError> {
        crate::watchdog::check_rgb(width, height, rgb)?;
        Ok(Self {
            width,
            height,
            rgb,
            sim: None,
        })
    }

    /// A live simulator frame with its privileged context.
    pub fn simulated(view: SimView<'a>) -> Result<Self, GuideError> {
        let r = view.render;
        Ok(Self {
            sim: Some(view),
            ..Self::new(r.width(), r.height(), &r.rgb)?
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn rgb(&self) -> &'a [u8] {
        self.rgb
    }
    pub fn sim(&self) -> Option<&SimView<'a>> {
        self.sim.as_ref()
    }
}
