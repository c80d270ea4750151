//! Top-down debug view of a world as a PNG, the picture people look at before trusting any
//! number the simulator reports.
//!
//! The view is a plan of the town (x right, y up in the world, so y is flipped on the way to
//! pixels) over the whole town or a square crop, drawn back to front: the ground raster,
//! buildings and street furniture, lane centres and stop lines, zebra stripes, pedestrian and
//! vehicle signals in their current state, the ego's route and goal, parked and moving
//! vehicles (coloured by kind, heading shown by a light triangle at the front, non-compliant
//! drivers outlined in red), walkers (waiting ones highlighted), the ego with its heading and
//! trail, and conflict / collision markers, and a 10 m scale bar in the map's bottom-right
//! corner.
//!
//! Nothing else covers the map. The image is the map with a title strip above it (only when
//! there is a title) and a legend panel to its right listing the colours that appear in the
//! map, in as many columns as the map's height needs; text is `font8x8` bitmap glyphs, doubled
//! when the map is at least 600 px wide. The map occupies columns `0..map_w` and rows
//! `title_h..title_h + map_h` of the image, which [`map_area`] returns.
//!
//! Sizes are in metres scaled by `pixels_per_m`, with a floor in pixels so that small things
//! (poles, walkers, the ego, markers) stay visible in a whole-town overview.

mod canvas;
mod colours;
mod frame;
mod layers;
mod legend;
#[cfg(test)]
mod tests;
mod view;

use canvas::*;
use colours::*;
use legend::*;
use tiny_skia::{
    ColorU8, FillRule, IntRect, LineCap, LineJoin, Paint, PathBuilder, Pixmap,
    PremultipliedColorU8, Stroke, Transform,
};
use view::*;
use wayguard_core::math::{Rect, Vec2, cos, sin};
use wayguard_core::text::{blit_text, text_width};
use wayguard_sim::geom::Obb;
use wayguard_sim::route::Route;
use wayguard_sim::signals::{PedSignal, VehicleSignal};
use wayguard_sim::town::{Axis, Ground, LANE_WIDTH, ObstacleKind, Raster, Shape};
use wayguard_sim::traffic::VehicleKind;
use wayguard_sim::world::World;

/// What a marker marks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum MarkerKind {
    TtcConflict,
    PetConflict,
    Collision,
}

/// A point of interest drawn over everything else.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Marker {
    pub pos: Vec2,
    pub kind: MarkerKind,
}

impl Marker {
    /// The markers one decision leaves: a TTC or PET conflict at the ego's position after the
    /// step, a collision where it happened.
    pub fn from_step(step: &wayguard_sim::episode::StepResult) -> Vec<Marker> {
        let at = step.obs.ego.pos;
        let mut out = Vec::new();
        if step.info.ttc_conflicts > 0 {
            out.push(Marker {
                pos: at,
                kind: MarkerKind::TtcConflict,
            });
        }
        if step.info.pet_conflicts > 0 {
            out.push(Marker {
                pos: at,
                kind: MarkerKind::PetConflict,
            });
        }
        out.extend(step.info.collisions.iter().map(|c| Marker {
            pos: c.pos,
            kind: MarkerKind::Collision,
        }));
        out
    }
}

#[derive(Clone, Debug)]
pub struct SnapshotOptions {
    /// Image scale; 3.0 by default (a whole town is then about 1300 px wide).
    pub pixels_per_m: f64,
    /// (centre, half-size in m): draw only that square instead of the whole town.
    pub crop: Option<(Vec2, f64)>,
    /// The ego's trajectory so far.
    pub trail: Vec<Vec2>,
    pub markers: Vec<Marker>,
    /// Printed at the top, e.g. "signalized-crossing  seed 3  t = 12.5 s".
    pub title: String,
}

impl Default for SnapshotOptions {
    fn default() -> Self {
        Self {
            pixels_per_m: 3.0,
            crop: None,
            trail: Vec::new(),
            markers: Vec::new(),
            title: String::new(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error(
        "image of {width}x{height} px is too large (max {max} px a side); lower --pixels-per-m or crop"
    )]
    TooLarge { width: u32, height: u32, max: u32 },
    #[error("cannot write {path}: {message}")]
    Write { path: String, message: String },
}

/// Largest image side; beyond it the PNG is too big to look at and slow to encode. The same
/// limit as for the images wayguard reads.
const MAX_SIDE: u32 = wayguard_core::image::MAX_IMAGE_SIDE;

/// Draws the world, with `route` if given, as `opts` asks: the map where [`map_area`] says,
/// the title strip above it and the legend panel to its right.
pub fn render(
    world: &World,
    route: Option<&Route>,
    opts: &SnapshotOptions,
) -> Result<Pixmap, SnapshotError> {
    draw_map(world, route, opts)?.frame(&opts.title)
}

/// Where [`render`] puts the map in its image: x 0, y the title strip's height (0 without a
/// title), and the map's own size, `ceil(side * pixels_per_m)` each way. The legend panel
/// takes the columns right of the map.
pub fn map_area(world: &World, opts: &SnapshotOptions) -> Result<IntRect, SnapshotError> {
    let view = View::new(world, opts)?;
    let title_h = title_height(&opts.title, text_scale(view.width));
    Ok(
        IntRect::from_xywh(0, title_h as i32, view.width, view.height)
            .expect("a map is at least 1x1 px and at most MAX_SIDE"),
    )
}

fn too_large(width: u32, height: u32) -> SnapshotError {
    SnapshotError::TooLarge {
        width,
        height,
        max: MAX_SIDE,
    }
}

fn check_size(width: u32, height: u32) -> Result<(), SnapshotError> {
    if width > MAX_SIDE || height > MAX_SIDE {
        Err(too_large(width, height))
    } else {
        Ok(())
    }
}

/// The map alone, scale bar included, with the legend entries it used.
fn draw_map(
    world: &World,
    route: Option<&Route>,
    opts: &SnapshotOptions,
) -> Result<Canvas, SnapshotError> {
    let view = View::new(world, opts)?;
    // Refuse before drawing what the title strip and the narrowest possible legend panel
    // (the ground always gives an entry) would take past the limit.
    let scale = text_scale(view.width);
    let min_panel = Key::ALL
        .iter()
        .map(|&k| Legend::new(vec![k], view.height, scale).width)
        .min()
        .unwrap_or(0);
    check_size(
        view.width.saturating_add(min_panel),
        view.height + title_height(&opts.title, scale),
    )?;
    // Within MAX_SIDE this fails only if the buffer cannot be had, which is a size problem too.
    let pixmap = Pixmap::new(view.width, view.height).ok_or(too_large(view.width, view.height))?;
    let mut c = Canvas {
        pixmap,
        view,
        used: [false; Key::ALL.len()],
    };
    c.ground(&world.town.ground);
    c.obstacles(world);
    c.lanes(world);
    c.crossings(world);
    c.signals(world);
    if let Some(route) = route {
        c.route(route);
    }
    c.parked(world);
    c.vehicles(world);
    c.walkers(world);
    c.ego(world, &opts.trail);
    c.markers(&opts.markers);
    c.scale_bar(scale);
    Ok(c)
}

/// Renders and writes a PNG to `path`.
pub fn save_png(
    world: &World,
    route: Option<&Route>,
    opts: &SnapshotOptions,
    path: &std::path::Path,
) -> Result<(), SnapshotError> {
    let write_error = |message: String| SnapshotError::Write {
        path: path.display().to_string(),
        message,
    };
    let png = render(world, route, opts)?
        .encode_png()
        .map_err(|e| write_error(e.to_string()))?;
    std::fs::write(path, png).map_err(|e| write_error(e.to_string()))
}
