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

use tiny_skia::{
    ColorU8, FillRule, IntRect, LineCap, LineJoin, Paint, PathBuilder, Pixmap,
    PremultipliedColorU8, Stroke, Transform,
};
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

// ---------------------------------------------------------------------------------------------
// Colours

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Rgba(u8, u8, u8, u8);

impl Rgba {
    const fn opaque(r: u8, g: u8, b: u8) -> Self {
        Rgba(r, g, b, 255)
    }

    fn premultiplied(self) -> PremultipliedColorU8 {
        ColorU8::from_rgba(self.0, self.1, self.2, self.3).premultiply()
    }

    fn lerp(self, o: Rgba, t: f64) -> Rgba {
        let t = t.clamp(0.0, 1.0);
        let mix = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * t).round() as u8;
        Rgba(
            mix(self.0, o.0),
            mix(self.1, o.1),
            mix(self.2, o.2),
            mix(self.3, o.3),
        )
    }
}

const OUTSIDE: Rgba = Rgba::opaque(30, 30, 34);
const GROUND_BUILDING: Rgba = Rgba::opaque(96, 86, 78);
const GROUND_ROAD: Rgba = Rgba::opaque(72, 72, 76);
const GROUND_PARKING: Rgba = Rgba::opaque(100, 100, 106);
const GROUND_CROSSING: Rgba = Rgba::opaque(128, 128, 132);
const GROUND_SIDEWALK: Rgba = Rgba::opaque(214, 207, 188);
const GROUND_TERRAIN: Rgba = Rgba::opaque(122, 165, 96);

const BUILDING_LOW: Rgba = Rgba::opaque(178, 162, 146);
const BUILDING_TALL: Rgba = Rgba::opaque(84, 70, 60);
const BUILDING_EDGE: Rgba = Rgba::opaque(44, 36, 30);
/// Building heights the shading spans (the generator draws 6..30 m).
const BUILDING_HEIGHTS_M: (f64, f64) = (6.0, 30.0);
const WALL: Rgba = Rgba::opaque(125, 45, 35);
const FENCE: Rgba = Rgba::opaque(165, 118, 62);
const TREE_CANOPY: Rgba = Rgba(70, 180, 60, 205);
const TREE_EDGE: Rgba = Rgba(30, 100, 30, 230);
const TREE_TRUNK: Rgba = Rgba::opaque(92, 62, 34);
const POLE: Rgba = Rgba::opaque(35, 35, 40);
const BENCH: Rgba = Rgba::opaque(122, 76, 38);

const LANE_CENTRE: Rgba = Rgba(215, 215, 215, 110);
const STOP_LINE: Rgba = Rgba::opaque(250, 250, 250);
const ZEBRA: Rgba = Rgba::opaque(245, 245, 245);

const PED_WALK: Rgba = Rgba::opaque(140, 255, 170);
const PED_CLEARANCE: Rgba = Rgba::opaque(255, 150, 0);
const PED_DONT_WALK: Rgba = Rgba::opaque(230, 30, 30);
const VEH_GREEN: Rgba = Rgba::opaque(30, 210, 60);
const VEH_YELLOW: Rgba = Rgba::opaque(255, 220, 0);
const VEH_RED: Rgba = Rgba::opaque(230, 30, 30);

const ROUTE: Rgba = Rgba(40, 110, 255, 125);
const ROUTE_START: Rgba = Rgba::opaque(20, 70, 210);
const GOAL: Rgba = Rgba::opaque(230, 0, 200);

const PARKED: Rgba = Rgba::opaque(128, 122, 136);
const OCCLUDER_EDGE: Rgba = Rgba::opaque(255, 140, 0);
const CAR: Rgba = Rgba::opaque(60, 130, 220);
const TRUCK: Rgba = Rgba::opaque(0, 150, 135);
const BUS: Rgba = Rgba::opaque(235, 175, 25);
const MOTORCYCLE: Rgba = Rgba::opaque(245, 115, 175);
const BICYCLE: Rgba = Rgba::opaque(150, 215, 40);
const VEHICLE_FRONT: Rgba = Rgba(255, 255, 255, 175);
const NON_COMPLIANT: Rgba = Rgba::opaque(235, 20, 20);

const WALKER: Rgba = Rgba::opaque(45, 45, 150);
const WALKER_WAITING: Rgba = Rgba::opaque(240, 205, 0);

const EGO: Rgba = Rgba::opaque(0, 235, 255);
const EGO_TRAIL: Rgba = Rgba(0, 150, 190, 230);

const TTC_CONFLICT: Rgba = Rgba::opaque(255, 125, 0);
const PET_CONFLICT: Rgba = Rgba::opaque(150, 40, 225);
const COLLISION: Rgba = Rgba::opaque(230, 20, 20);

const INK: Rgba = Rgba::opaque(20, 20, 20);
const SWATCH_EDGE: Rgba = Rgba::opaque(90, 90, 90);
/// Behind the scale bar, over the map.
const PANEL: Rgba = Rgba(255, 255, 255, 205);
/// The title strip and the legend panel, beside the map.
const SIDE: Rgba = Rgba::opaque(240, 240, 240);

// ---------------------------------------------------------------------------------------------
// Legend

/// How a legend entry's swatch looks, so the legend reads like the map.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Swatch {
    Fill,
    Disc,
    Line,
    Outline,
    Cross,
}

/// Every colour the view can use. Declaration order is legend order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Key {
    Outside,
    GroundBuilding,
    GroundRoad,
    GroundParking,
    GroundCrossing,
    GroundSidewalk,
    GroundTerrain,
    BuildingLow,
    BuildingTall,
    Wall,
    Fence,
    Tree,
    Pole,
    Bench,
    LaneCentre,
    StopLine,
    Zebra,
    PedWalk,
    PedClearance,
    PedDontWalk,
    VehGreen,
    VehYellow,
    VehRed,
    Route,
    RouteStart,
    Goal,
    Parked,
    Occluder,
    Car,
    Truck,
    Bus,
    Motorcycle,
    Bicycle,
    VehicleFront,
    NonCompliant,
    Walker,
    WalkerWaiting,
    Ego,
    EgoTrail,
    TtcConflict,
    PetConflict,
    Collision,
}

impl Key {
    const ALL: [Key; 42] = [
        Key::Outside,
        Key::GroundBuilding,
        Key::GroundRoad,
        Key::GroundParking,
        Key::GroundCrossing,
        Key::GroundSidewalk,
        Key::GroundTerrain,
        Key::BuildingLow,
        Key::BuildingTall,
        Key::Wall,
        Key::Fence,
        Key::Tree,
        Key::Pole,
        Key::Bench,
        Key::LaneCentre,
        Key::StopLine,
        Key::Zebra,
        Key::PedWalk,
        Key::PedClearance,
        Key::PedDontWalk,
        Key::VehGreen,
        Key::VehYellow,
        Key::VehRed,
        Key::Route,
        Key::RouteStart,
        Key::Goal,
        Key::Parked,
        Key::Occluder,
        Key::Car,
        Key::Truck,
        Key::Bus,
        Key::Motorcycle,
        Key::Bicycle,
        Key::VehicleFront,
        Key::NonCompliant,
        Key::Walker,
        Key::WalkerWaiting,
        Key::Ego,
        Key::EgoTrail,
        Key::TtcConflict,
        Key::PetConflict,
        Key::Collision,
    ];

    /// Label (kept to 13 characters so the legend stays narrow), colour and swatch.
    fn entry(self) -> (&'static str, Rgba, Swatch) {
        use Swatch::*;
        match self {
            Key::Outside => ("outside town", OUTSIDE, Fill),
            Key::GroundBuilding => ("building lot", GROUND_BUILDING, Fill),
            Key::GroundRoad => ("road", GROUND_ROAD, Fill),
            Key::GroundParking => ("parking lane", GROUND_PARKING, Fill),
            Key::GroundCrossing => ("crossing", GROUND_CROSSING, Fill),
            Key::GroundSidewalk => ("sidewalk", GROUND_SIDEWALK, Fill),
            Key::GroundTerrain => ("terrain", GROUND_TERRAIN, Fill),
            Key::BuildingLow => ("low building", BUILDING_LOW, Fill),
            Key::BuildingTall => ("tall building", BUILDING_TALL, Fill),
            Key::Wall => ("wall", WALL, Fill),
            Key::Fence => ("fence", FENCE, Fill),
            Key::Tree => ("tree", TREE_CANOPY, Disc),
            Key::Pole => ("pole, bollard", POLE, Disc),
            Key::Bench => ("bench", BENCH, Fill),
            Key::LaneCentre => ("lane centre", LANE_CENTRE, Line),
            Key::StopLine => ("stop line", STOP_LINE, Line),
            Key::Zebra => ("zebra", ZEBRA, Fill),
            Key::PedWalk => ("ped WALK", PED_WALK, Fill),
            Key::PedClearance => ("ped clearance", PED_CLEARANCE, Fill),
            Key::PedDontWalk => ("ped DONT WALK", PED_DONT_WALK, Fill),
            Key::VehGreen => ("veh green", VEH_GREEN, Disc),
            Key::VehYellow => ("veh yellow", VEH_YELLOW, Disc),
            Key::VehRed => ("veh red", VEH_RED, Disc),
            Key::Route => ("route", ROUTE, Line),
            Key::RouteStart => ("route start", ROUTE_START, Disc),
            Key::Goal => ("goal", GOAL, Cross),
            Key::Parked => ("parked", PARKED, Fill),
            Key::Occluder => ("occluder", OCCLUDER_EDGE, Outline),
            Key::Car => ("car", CAR, Fill),
            Key::Truck => ("truck", TRUCK, Fill),
            Key::Bus => ("bus", BUS, Fill),
            Key::Motorcycle => ("motorcycle", MOTORCYCLE, Fill),
            Key::Bicycle => ("bicycle", BICYCLE, Fill),
            Key::VehicleFront => ("vehicle front", VEHICLE_FRONT, Fill),
            Key::NonCompliant => ("non-compliant", NON_COMPLIANT, Outline),
            Key::Walker => ("walker", WALKER, Disc),
            Key::WalkerWaiting => ("waiting", WALKER_WAITING, Disc),
            Key::Ego => ("ego", EGO, Disc),
            Key::EgoTrail => ("ego trail", EGO_TRAIL, Line),
            Key::TtcConflict => ("TTC conflict", TTC_CONFLICT, Cross),
            Key::PetConflict => ("PET conflict", PET_CONFLICT, Cross),
            Key::Collision => ("collision", COLLISION, Disc),
        }
    }
}

fn ground_key(g: Option<Ground>) -> Key {
    match g {
        None => Key::Outside,
        Some(Ground::Building) => Key::GroundBuilding,
        Some(Ground::Road) => Key::GroundRoad,
        Some(Ground::Parking) => Key::GroundParking,
        Some(Ground::Crossing) => Key::GroundCrossing,
        Some(Ground::Sidewalk) => Key::GroundSidewalk,
        Some(Ground::Terrain) => Key::GroundTerrain,
    }
}

fn vehicle_key(kind: VehicleKind) -> Key {
    match kind {
        VehicleKind::Car => Key::Car,
        VehicleKind::Truck => Key::Truck,
        VehicleKind::Bus => Key::Bus,
        VehicleKind::Motorcycle => Key::Motorcycle,
        VehicleKind::Bicycle => Key::Bicycle,
    }
}

// ---------------------------------------------------------------------------------------------
// World-to-pixel mapping

/// The world square or rectangle the image shows and how it maps to pixels.
#[derive(Clone, Copy, Debug)]
struct View {
    region: Rect,
    ppm: f64,
    width: u32,
    height: u32,
}

/// Pixels needed to cover `px` (rounded up), tolerating floating-point noise so that
/// 80.000000000001 px is 80, not 81. Never zero, so a degenerate request still gives an image.
fn pixel_count(px: f64) -> u32 {
    ((px - 1e-6).ceil() as u32).max(1)
}

impl View {
    fn new(world: &World, opts: &SnapshotOptions) -> Result<Self, SnapshotError> {
        let ppm = opts.pixels_per_m;
        let (region, side) = match opts.crop {
            // The side is taken from the half-size, not from max - min, so that a 40 m
            // half-size at 4 px/m is exactly 320 px wherever the centre is.
            Some((c, half)) => {
                let h = half.abs();
                (
                    Rect::new(c.x - h, c.y - h, c.x + h, c.y + h),
                    Vec2::new(2.0 * h, 2.0 * h),
                )
            }
            None => (world.town.bounds, world.town.bounds.size()),
        };
        let (width, height) = (pixel_count(side.x * ppm), pixel_count(side.y * ppm));
        if width > MAX_SIDE || height > MAX_SIDE {
            return Err(SnapshotError::TooLarge {
                width,
                height,
                max: MAX_SIDE,
            });
        }
        Ok(Self {
            region,
            ppm,
            width,
            height,
        })
    }

    fn px(&self, p: Vec2) -> (f32, f32) {
        (
            ((p.x - self.region.min.x) * self.ppm) as f32,
            ((self.region.max.y - p.y) * self.ppm) as f32,
        )
    }

    /// World point at the centre of pixel (`px`, `py`), kept inside the region: the last
    /// column and row of a rounded-up image reach past it, and should repeat the town's edge
    /// rather than show (and list) "outside town".
    fn pixel_centre(&self, px: u32, py: u32) -> Vec2 {
        Vec2::new(
            (self.region.min.x + (px as f64 + 0.5) / self.ppm).min(self.region.max.x),
            (self.region.max.y - (py as f64 + 0.5) / self.ppm).max(self.region.min.y),
        )
    }

    /// A length in metres in pixels, but never under `min_px`.
    fn len(&self, m: f64, min_px: f32) -> f32 {
        ((m * self.ppm) as f32).max(min_px)
    }

    /// Whether anything within `margin_m` of `r` can show; keeps the legend to what is drawn.
    fn sees(&self, r: Rect, margin_m: f64) -> bool {
        let m = margin_m + 10.0 / self.ppm.max(1e-9);
        r.max.x >= self.region.min.x - m
            && r.min.x <= self.region.max.x + m
            && r.max.y >= self.region.min.y - m
            && r.min.y <= self.region.max.y + m
    }

    fn sees_point(&self, p: Vec2, margin_m: f64) -> bool {
        self.sees(Rect { min: p, max: p }, margin_m)
    }
}

fn bounds_of(points: &[Vec2]) -> Option<Rect> {
    let first = *points.first()?;
    Some(points.iter().fold(
        Rect {
            min: first,
            max: first,
        },
        |r, p| Rect {
            min: Vec2::new(r.min.x.min(p.x), r.min.y.min(p.y)),
            max: Vec2::new(r.max.x.max(p.x), r.max.y.max(p.y)),
        },
    ))
}

// ---------------------------------------------------------------------------------------------
// Drawing primitives

fn paint(c: Rgba) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(c.0, c.1, c.2, c.3);
    p.anti_alias = true;
    p
}

fn stroke(width: f32, cap: LineCap) -> Stroke {
    Stroke {
        width,
        line_cap: cap,
        line_join: LineJoin::Round,
        ..Stroke::default()
    }
}

fn px_path(points: &[(f32, f32)], closed: bool) -> Option<tiny_skia::Path> {
    let (first, rest) = points.split_first()?;
    let mut pb = PathBuilder::new();
    pb.move_to(first.0, first.1);
    for p in rest {
        pb.line_to(p.0, p.1);
    }
    if closed {
        pb.close();
    }
    pb.finish()
}

struct Canvas {
    pixmap: Pixmap,
    view: View,
    used: [bool; Key::ALL.len()],
}

impl Canvas {
    fn mark(&mut self, key: Key) {
        self.used[key as usize] = true;
    }

    // Pixel-space primitives. Degenerate paths (zero size, NaN) are skipped, not errors.

    fn fill_path(&mut self, path: Option<tiny_skia::Path>, c: Rgba) {
        if let Some(path) = path {
            self.pixmap.fill_path(
                &path,
                &paint(c),
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }

    fn stroke_path(&mut self, path: Option<tiny_skia::Path>, c: Rgba, s: &Stroke) {
        if let Some(path) = path {
            self.pixmap
                .stroke_path(&path, &paint(c), s, Transform::identity(), None);
        }
    }

    fn fill_px_rect(&mut self, x: f32, y: f32, w: f32, h: f32, c: Rgba) {
        if let Some(r) = tiny_skia::Rect::from_xywh(x, y, w, h) {
            self.pixmap
                .fill_rect(r, &paint(c), Transform::identity(), None);
        }
    }

    fn stroke_px_rect(&mut self, x: f32, y: f32, w: f32, h: f32, width: f32, c: Rgba) {
        let pts = [(x, y), (x + w, y), (x + w, y + h), (x, y + h)];
        self.stroke_path(px_path(&pts, true), c, &stroke(width, LineCap::Butt));
    }

    fn px_disc(&mut self, (x, y): (f32, f32), r: f32, c: Rgba) {
        self.fill_path(PathBuilder::from_circle(x, y, r), c);
    }

    fn px_ring(&mut self, (x, y): (f32, f32), r: f32, width: f32, c: Rgba) {
        self.stroke_path(
            PathBuilder::from_circle(x, y, r),
            c,
            &stroke(width, LineCap::Butt),
        );
    }

    fn px_cross(&mut self, (x, y): (f32, f32), half: f32, width: f32, c: Rgba) {
        let s = stroke(width, LineCap::Round);
        self.stroke_path(
            px_path(&[(x - half, y - half), (x + half, y + half)], false),
            c,
            &s,
        );
        self.stroke_path(
            px_path(&[(x - half, y + half), (x + half, y - half)], false),
            c,
            &s,
        );
    }

    // World-space primitives.

    fn fill_polygon(&mut self, points: &[Vec2], c: Rgba) {
        let pts: Vec<_> = points.iter().map(|&p| self.view.px(p)).collect();
        self.fill_path(px_path(&pts, true), c);
    }

    fn stroke_polyline(&mut self, points: &[Vec2], width: f32, c: Rgba, cap: LineCap) {
        let pts: Vec<_> = points.iter().map(|&p| self.view.px(p)).collect();
        self.stroke_path(px_path(&pts, false), c, &stroke(width, cap));
    }

    fn fill_obb(&mut self, b: &Obb, c: Rgba) {
        self.fill_polygon(&b.corners(), c);
    }

    fn outline_obb(&mut self, b: &Obb, width: f32, c: Rgba) {
        let pts: Vec<_> = b.corners().iter().map(|&p| self.view.px(p)).collect();
        self.stroke_path(px_path(&pts, true), c, &stroke(width, LineCap::Butt));
    }

    /// Fills a box, but draws one thinner than `min_px` as a line of that width along its
    /// long axis: a 0.2 m wall would otherwise fade to nothing under anti-aliasing.
    fn fill_obb_min(&mut self, b: &Obb, min_px: f32, c: Rgba) {
        let (ax, ay) = b.axes();
        let (long, long_half, short_half) = if b.half.x >= b.half.y {
            (ax, b.half.x, b.half.y)
        } else {
            (ay, b.half.y, b.half.x)
        };
        let thickness = (2.0 * short_half * self.view.ppm) as f32;
        if thickness >= min_px {
            self.fill_obb(b, c);
            return;
        }
        let cap = if (2.0 * long_half * self.view.ppm) as f32 >= min_px {
            LineCap::Butt
        } else {
            LineCap::Square
        };
        let ends = [b.center - long * long_half, b.center + long * long_half];
        self.stroke_polyline(&ends, min_px, c, cap);
    }

    fn fill_shape_min(&mut self, shape: &Shape, min_px: f32, c: Rgba) {
        match *shape {
            Shape::Disc { center, radius } => {
                let r = self.view.len(radius, min_px / 2.0);
                self.px_disc(self.view.px(center), r, c);
            }
            Shape::Box(b) => self.fill_obb_min(&b, min_px, c),
        }
    }

    // Layers, in drawing order.

    /// Writes pixels straight from the raster: one path per 0.25 m cell would be far slower.
    fn ground(&mut self, ground: &Raster<Ground>) {
        let view = self.view;
        let width = view.width as usize;
        let mut seen = [false; Key::ALL.len()];
        let pixels = self.pixmap.pixels_mut();
        for (py, row) in pixels.chunks_exact_mut(width).enumerate() {
            for (px, pixel) in row.iter_mut().enumerate() {
                let key = ground_key(ground.get(view.pixel_centre(px as u32, py as u32)));
                seen[key as usize] = true;
                *pixel = key.entry().1.premultiplied();
            }
        }
        for (used, seen) in self.used.iter_mut().zip(seen) {
            *used |= seen;
        }
    }

    fn obstacles(&mut self, world: &World) {
        let ppm = self.view.ppm;
        for o in &world.town.obstacles {
            let bounds = o.shape.bounds();
            if !self.view.sees(bounds, 1.5) {
                continue;
            }
            match o.kind {
                ObstacleKind::Building => {
                    let (lo, hi) = BUILDING_HEIGHTS_M;
                    let t = (o.height - lo) / (hi - lo);
                    self.fill_shape_min(&o.shape, 1.0, BUILDING_LOW.lerp(BUILDING_TALL, t));
                    if let Shape::Box(b) = o.shape {
                        self.outline_obb(&b, self.view.len(0.15, 1.0), BUILDING_EDGE);
                    }
                    self.mark(if t < 0.5 {
                        Key::BuildingLow
                    } else {
                        Key::BuildingTall
                    });
                }
                ObstacleKind::Wall => {
                    self.fill_shape_min(&o.shape, 2.0, WALL);
                    self.mark(Key::Wall);
                }
                ObstacleKind::Fence => {
                    self.fill_shape_min(&o.shape, 1.5, FENCE);
                    self.mark(Key::Fence);
                }
                ObstacleKind::Tree => {
                    // The trunk is the collision shape; the canopy is what one recognises.
                    let (center, trunk) = match o.shape {
                        Shape::Disc { center, radius } => (center, radius),
                        Shape::Box(b) => (b.center, b.half.x.min(b.half.y)),
                    };
                    let p = self.view.px(center);
                    let canopy = self.view.len(trunk.max(1.2), 2.0);
                    self.px_disc(p, canopy, TREE_CANOPY);
                    self.px_ring(p, canopy, (0.1 * ppm as f32).clamp(0.5, 2.0), TREE_EDGE);
                    self.px_disc(p, self.view.len(trunk, 0.75), TREE_TRUNK);
                    self.mark(Key::Tree);
                }
                ObstacleKind::StreetLight
                | ObstacleKind::SignPole
                | ObstacleKind::TrafficLightPole
                | ObstacleKind::Bollard => {
                    self.fill_shape_min(&o.shape, 3.0, POLE);
                    self.mark(Key::Pole);
                }
                ObstacleKind::Bench => {
                    self.fill_shape_min(&o.shape, 2.0, BENCH);
                    self.mark(Key::Bench);
                }
            }
        }
    }

    fn lanes(&mut self, world: &World) {
        for lane in &world.town.lanes {
            let pts = lane.path.points();
            if !bounds_of(pts).is_some_and(|b| self.view.sees(b, LANE_WIDTH)) {
                continue;
            }
            self.stroke_polyline(pts, 1.0, LANE_CENTRE, LineCap::Butt);
            self.mark(Key::LaneCentre);
            let (p, heading) = lane.path.pose_at(lane.stop_s);
            let across = Vec2::from_angle(heading).perp() * (LANE_WIDTH / 2.0);
            if self.view.sees_point(p, LANE_WIDTH) {
                let w = self.view.len(0.4, 1.0);
                self.stroke_polyline(&[p - across, p + across], w, STOP_LINE, LineCap::Butt);
                self.mark(Key::StopLine);
            }
        }
    }

    fn crossings(&mut self, world: &World) {
        const BAR_M: f64 = 0.5;
        const GAP_M: f64 = 0.5;
        for c in &world.town.crossings {
            let a = c.area;
            if !self.view.sees(a, 0.0) {
                continue;
            }
            // Bars run along the road, repeated across it, spanning the crossing's width.
            let (across_lo, across_hi) = match c.road_axis {
                Axis::Vertical => (a.min.x, a.max.x),
                Axis::Horizontal => (a.min.y, a.max.y),
            };
            let span = across_hi - across_lo;
            let n = ((span + GAP_M) / (BAR_M + GAP_M)).floor().max(0.0) as usize;
            let used = n as f64 * (BAR_M + GAP_M) - GAP_M;
            let start = across_lo + (span - used) / 2.0;
            for i in 0..n {
                let lo = start + i as f64 * (BAR_M + GAP_M);
                let bar = match c.road_axis {
                    Axis::Vertical => Rect::new(lo, a.min.y, lo + BAR_M, a.max.y),
                    Axis::Horizontal => Rect::new(a.min.x, lo, a.max.x, lo + BAR_M),
                };
                self.fill_polygon(
                    &[
                        bar.min,
                        Vec2::new(bar.max.x, bar.min.y),
                        bar.max,
                        Vec2::new(bar.min.x, bar.max.y),
                    ],
                    ZEBRA,
                );
            }
            if n > 0 {
                self.mark(Key::Zebra);
            }
        }
    }

    fn signals(&mut self, world: &World) {
        let town = &world.town;
        for (i, c) in town.crossings.iter().enumerate() {
            let Some(signal) = c.signalized.then(|| world.crossing_signal(i)).flatten() else {
                continue;
            };
            let (colour, key) = match signal {
                PedSignal::Walk => (PED_WALK, Key::PedWalk),
                PedSignal::Clearance => (PED_CLEARANCE, Key::PedClearance),
                PedSignal::DontWalk => (PED_DONT_WALK, Key::PedDontWalk),
            };
            for node in c.nodes {
                let Some(end) = town.walk_nodes.get(node).map(|n| n.pos) else {
                    continue;
                };
                if !self.view.sees_point(end, 1.0) {
                    continue;
                }
                let side = self.view.len(0.8, 5.0);
                let (x, y) = self.view.px(end);
                let (x, y) = (x - side / 2.0, y - side / 2.0);
                self.fill_px_rect(x, y, side, side, colour);
                self.stroke_px_rect(x, y, side, side, 1.0, INK);
                self.mark(key);
            }
        }
        for lane in &town.lanes {
            // Unsignalised intersections have no lights, whatever the plan would say.
            let Some(inter) = town
                .intersections
                .get(lane.to_intersection)
                .filter(|i| i.signalized)
            else {
                continue;
            };
            let Some(segment) = town.segments.get(lane.segment) else {
                continue;
            };
            let p = lane.path.point_at(lane.stop_s);
            if !self.view.sees_point(p, 1.0) {
                continue;
            }
            let signal = world
                .plan
                .vehicle(segment.axis, world.time, world.plan.offset_of(inter));
            let (colour, key) = match signal {
                VehicleSignal::Green => (VEH_GREEN, Key::VehGreen),
                VehicleSignal::Yellow => (VEH_YELLOW, Key::VehYellow),
                VehicleSignal::Red => (VEH_RED, Key::VehRed),
            };
            let r = self.view.len(0.5, 2.5);
            let px = self.view.px(p);
            self.px_disc(px, r, colour);
            self.px_ring(px, r, 1.0, INK);
            self.mark(key);
        }
    }

    fn route(&mut self, route: &Route) {
        let pts = route.path.points();
        if bounds_of(pts).is_some_and(|b| self.view.sees(b, 1.0)) {
            let w = self.view.len(1.0, 3.0);
            self.stroke_polyline(pts, w, ROUTE, LineCap::Round);
            self.mark(Key::Route);
        }
        let start = route.start();
        if self.view.sees_point(start, 1.0) {
            self.px_disc(self.view.px(start), self.view.len(0.5, 3.0), ROUTE_START);
            self.mark(Key::RouteStart);
        }
        let goal = route.goal();
        if self.view.sees_point(goal, 2.0) {
            let p = self.view.px(goal);
            let r = self.view.len(1.5, 6.0);
            let w = self.view.len(0.25, 2.0);
            self.px_ring(p, r, w, GOAL);
            self.px_cross(p, r * 0.6, w, GOAL);
            self.mark(Key::Goal);
        }
    }

    fn parked(&mut self, world: &World) {
        for v in &world.traffic.parked {
            let b = &v.footprint;
            if !self.view.sees_point(b.center, b.bounding_radius()) {
                continue;
            }
            self.fill_obb_min(b, 2.0, PARKED);
            self.mark(Key::Parked);
            if v.occluder {
                self.outline_obb(b, self.view.len(0.25, 2.0), OCCLUDER_EDGE);
                self.mark(Key::Occluder);
            } else {
                self.outline_obb(b, 1.0, Rgba(60, 60, 60, 200));
            }
        }
    }

    fn vehicles(&mut self, world: &World) {
        for v in &world.traffic.vehicles {
            let b = v.footprint();
            if !self.view.sees_point(b.center, b.bounding_radius()) {
                continue;
            }
            let key = vehicle_key(v.kind);
            self.fill_obb_min(&b, 2.0, key.entry().1);
            self.mark(key);
            // Below a few pixels the triangle would just smear the body colour.
            if (2.0 * b.half.y * self.view.ppm) >= 3.0 {
                let (ax, ay) = b.axes();
                let tip = b.half.x * 0.92;
                let base = tip - (b.half.x * 0.7).min(2.2 * b.half.y);
                self.fill_polygon(
                    &[
                        b.center + ax * base + ay * (b.half.y * 0.7),
                        b.center + ax * tip,
                        b.center + ax * base - ay * (b.half.y * 0.7),
                    ],
                    VEHICLE_FRONT,
                );
                self.mark(Key::VehicleFront);
            }
            if v.compliant {
                self.outline_obb(&b, 1.0, INK);
            } else {
                self.outline_obb(&b, self.view.len(0.3, 2.0), NON_COMPLIANT);
                self.mark(Key::NonCompliant);
            }
        }
    }

    fn walkers(&mut self, world: &World) {
        for w in &world.crowd.walkers {
            if !self.view.sees_point(w.pos, w.radius) {
                continue;
            }
            let (colour, key) = if w.waiting {
                (WALKER_WAITING, Key::WalkerWaiting)
            } else {
                (WALKER, Key::Walker)
            };
            self.px_disc(self.view.px(w.pos), self.view.len(w.radius, 1.5), colour);
            self.mark(key);
        }
    }

    fn ego(&mut self, world: &World, trail: &[Vec2]) {
        if trail.len() >= 2 && bounds_of(trail).is_some_and(|b| self.view.sees(b, 0.0)) {
            let w = self.view.len(0.15, 1.5);
            self.stroke_polyline(trail, w, EGO_TRAIL, LineCap::Round);
            self.mark(Key::EgoTrail);
        }
        let ego = world.ego;
        let r = self.view.len(world.ego_params.radius, 4.0);
        if !self
            .view
            .sees_point(ego.pos, 3.0 * r as f64 / self.view.ppm)
        {
            return;
        }
        let p = self.view.px(ego.pos);
        self.px_disc(p, r, EGO);
        self.px_ring(p, r, (r * 0.15).max(1.0), INK);
        // The arrow starts at the rim so the disc's centre keeps the ego colour.
        let (dx, dy) = (cos(ego.heading) as f32, -sin(ego.heading) as f32);
        let at = |k: f32| (p.0 + dx * r * k, p.1 + dy * r * k);
        let w = (r * 0.25).max(1.5);
        let s = stroke(w, LineCap::Round);
        self.stroke_path(px_path(&[at(1.0), at(2.2)], false), INK, &s);
        let tip = at(2.8);
        let back = at(2.0);
        let (nx, ny) = (-dy * r * 0.5, dx * r * 0.5);
        self.fill_path(
            px_path(
                &[tip, (back.0 + nx, back.1 + ny), (back.0 - nx, back.1 - ny)],
                true,
            ),
            INK,
        );
        self.mark(Key::Ego);
    }

    fn markers(&mut self, markers: &[Marker]) {
        for m in markers {
            if !self.view.sees_point(m.pos, 1.0) {
                continue;
            }
            let p = self.view.px(m.pos);
            match m.kind {
                MarkerKind::TtcConflict | MarkerKind::PetConflict => {
                    let (colour, key) = if m.kind == MarkerKind::TtcConflict {
                        (TTC_CONFLICT, Key::TtcConflict)
                    } else {
                        (PET_CONFLICT, Key::PetConflict)
                    };
                    let half = self.view.len(0.8, 5.0);
                    let w = self.view.len(0.25, 2.5);
                    // A dark underlay keeps the X readable on any ground.
                    self.px_cross(p, half, w + 2.0, INK);
                    self.px_cross(p, half, w, colour);
                    self.mark(key);
                }
                MarkerKind::Collision => {
                    let r = self.view.len(0.6, 5.0);
                    self.px_disc(p, r, COLLISION);
                    self.px_ring(p, r, 1.5, INK);
                    self.mark(Key::Collision);
                }
            }
        }
    }

    // Around the map: title strip and legend panel.

    fn used_keys(&self) -> Vec<Key> {
        Key::ALL
            .iter()
            .copied()
            .filter(|&k| self.used[k as usize])
            .collect()
    }

    /// The whole image: the map under the title strip, with the legend panel to its right.
    /// The image is as wide as the map and the panel together, or as the title where that is
    /// wider (up to the size limit, beyond which the title is cut).
    fn frame(self, title: &str) -> Result<Pixmap, SnapshotError> {
        let (map_w, map_h) = (self.view.width, self.view.height);
        let scale = text_scale(map_w);
        let pad = 4 * scale;
        let title_h = title_height(title, scale);
        let legend = Legend::new(self.used_keys(), map_h, scale);
        let title_w = if title.is_empty() {
            0
        } else {
            text_width(title, scale) + 2 * pad
        };
        let width = map_w
            .saturating_add(legend.width)
            .max(title_w.min(MAX_SIDE));
        let height = title_h + map_h;
        check_size(width, height)?;
        let mut out = Pixmap::new(width, height).ok_or(too_large(width, height))?;
        out.pixels_mut().fill(SIDE.premultiplied());
        let (map_w, w) = (map_w as usize, width as usize);
        for (y, row) in self.pixmap.pixels().chunks_exact(map_w).enumerate() {
            let at = (y + title_h as usize) * w;
            out.pixels_mut()[at..at + map_w].copy_from_slice(row);
        }
        let mut c = Canvas {
            pixmap: out,
            ..self
        };
        c.draw_text(pad as f32, pad as f32, title, scale, INK);
        c.legend(&legend, map_w as f32, title_h as f32);
        Ok(c.pixmap)
    }

    /// Draws `legend` in its panel, whose top-left corner is (`x0`, `y0`).
    fn legend(&mut self, legend: &Legend, x0: f32, y0: f32) {
        let s = legend.scale as f32;
        let (swatch, gap) = (8.0 * s, 3.0 * s);
        for (i, key) in legend.keys.iter().enumerate() {
            let (label, colour, kind) = key.entry();
            let (x, y) = legend.slot(i);
            let (x, y) = (x0 + x, y0 + y);
            self.swatch(x, y, swatch, colour, kind);
            self.draw_text(x + swatch + gap, y, label, legend.scale, INK);
        }
    }

    fn swatch(&mut self, x: f32, y: f32, size: f32, c: Rgba, kind: Swatch) {
        let centre = (x + size / 2.0, y + size / 2.0);
        match kind {
            Swatch::Fill => {
                self.fill_px_rect(x, y, size, size, c);
                self.stroke_px_rect(x, y, size, size, 1.0, SWATCH_EDGE);
            }
            Swatch::Disc => {
                self.px_disc(centre, size / 2.0, c);
                self.px_ring(centre, size / 2.0, 1.0, SWATCH_EDGE);
            }
            Swatch::Line => {
                // Dark behind the line so white and translucent lines still show.
                self.fill_px_rect(x, y, size, size, GROUND_ROAD);
                let pts = [(x, centre.1), (x + size, centre.1)];
                self.stroke_path(px_path(&pts, false), c, &stroke(size / 3.0, LineCap::Butt));
            }
            Swatch::Outline => {
                self.fill_px_rect(x, y, size, size, PARKED);
                let w = (size / 4.0).max(1.5);
                self.stroke_px_rect(x + w / 2.0, y + w / 2.0, size - w, size - w, w, c);
            }
            Swatch::Cross => self.px_cross(centre, size / 2.0 - 1.0, (size / 5.0).max(1.5), c),
        }
    }

    /// A 10 m bar in the map's bottom-right corner.
    fn scale_bar(&mut self, scale: u32) {
        let s = scale as f32;
        let pad = 4.0 * s;
        let label = "10 m";
        let bar = (10.0 * self.view.ppm) as f32;
        let inner_w = bar.max(text_width(label, scale) as f32);
        let (box_w, box_h) = (inner_w + 2.0 * pad, 8.0 * s + 7.0 * s + 2.0 * pad);
        let x0 = self.view.width as f32 - box_w - pad;
        let y0 = self.view.height as f32 - box_h - pad;
        self.fill_px_rect(x0, y0, box_w, box_h, PANEL);
        let text_x = x0 + pad + (inner_w - text_width(label, scale) as f32) / 2.0;
        self.draw_text(text_x, y0 + pad, label, scale, INK);
        let bar_x = x0 + pad + (inner_w - bar) / 2.0;
        let bar_y = y0 + box_h - pad - 2.0 * s;
        self.fill_px_rect(bar_x, bar_y, bar, 2.0 * s, INK);
        for x in [bar_x, bar_x + bar - s] {
            self.fill_px_rect(x, bar_y - 4.0 * s, s, 4.0 * s, INK);
        }
    }

    fn draw_text(&mut self, x: f32, y: f32, text: &str, scale: u32, c: Rgba) {
        blit_text(&mut self.pixmap, x, y, text, scale, c.premultiplied());
    }
}

/// Glyph scale for a map `map_w` px wide: doubled from 600 px.
fn text_scale(map_w: u32) -> u32 {
    if map_w >= 600 { 2 } else { 1 }
}

/// The title strip: one line of glyphs with `4 * scale` px above and below; none without a
/// title.
fn title_height(title: &str, scale: u32) -> u32 {
    if title.is_empty() { 0 } else { 16 * scale }
}

/// The legend panel's grid: entries top to bottom, in a further column each time the map's
/// height runs out, so that none is dropped.
#[derive(Clone, Debug)]
struct Legend {
    keys: Vec<Key>,
    scale: u32,
    rows: usize,
    /// A column's width: swatch, gap, the longest label and `2 * pad` to the next column.
    col_step: f32,
    /// The panel's width in pixels, 0 without entries.
    width: u32,
}

impl Legend {
    /// Lays out `keys` in a panel `height` px tall (the map's height).
    fn new(keys: Vec<Key>, height: u32, scale: u32) -> Self {
        let s = scale as f32;
        let (pad, row_h, swatch, gap) = (4.0 * s, 9.0 * s, 8.0 * s, 3.0 * s);
        let label_w = keys
            .iter()
            .map(|k| text_width(k.entry().0, scale))
            .max()
            .unwrap_or(0) as f32;
        let col_step = swatch + gap + label_w + 2.0 * pad;
        // Rows from `pad` down, the last glyph ending `pad` above the bottom; at least one.
        let fit = (((height as f32 - 2.0 * pad + s) / row_h).floor() as usize).max(1);
        let cols = keys.len().div_ceil(fit);
        // As many rows as the columns need, so the columns come out even.
        let rows = keys.len().div_ceil(cols.max(1));
        // `pad` left of the first column; the last one's `2 * pad` leaves `pad` on the right.
        let width = (cols as f32 * col_step).ceil() as u32;
        Self {
            keys,
            scale,
            rows,
            col_step,
            width,
        }
    }

    /// Columns in use; `new` leaves none empty.
    #[cfg(test)]
    fn cols(&self) -> usize {
        self.keys.len().div_ceil(self.rows.max(1))
    }

    /// Top-left corner of entry `i`'s swatch, from the panel's top-left corner.
    fn slot(&self, i: usize) -> (f32, f32) {
        let s = self.scale as f32;
        let (pad, row_h) = (4.0 * s, 9.0 * s);
        (
            pad + (i / self.rows) as f32 * self.col_step,
            pad + (i % self.rows) as f32 * row_h,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use font8x8::UnicodeFonts;
    use wayguard_sim::episode::Env;
    use wayguard_sim::scenario::Scenario;

    fn env() -> Env {
        let mut env = Env::new(Scenario::load("crowded-sidewalk", None).unwrap()).unwrap();
        env.reset(1).unwrap();
        env
    }

    fn rgb_at(p: &Pixmap, x: u32, y: u32) -> (u8, u8, u8) {
        let c = p.pixel(x, y).unwrap().demultiply();
        (c.red(), c.green(), c.blue())
    }

    fn rgb(c: Rgba) -> (u8, u8, u8) {
        (c.0, c.1, c.2)
    }

    #[test]
    fn legend_keys_index_their_own_slot() {
        for (i, k) in Key::ALL.iter().enumerate() {
            assert_eq!(*k as usize, i, "{k:?}");
            assert!(k.entry().0.len() <= 13, "{k:?} label too long");
        }
    }

    #[test]
    fn crop_around_ego_is_square_and_shows_the_ego_at_its_centre() {
        let env = env();
        let world = env.world().unwrap();
        let route = env.route().map(|t| &t.route);
        let opts = SnapshotOptions {
            pixels_per_m: 4.0,
            crop: Some((world.ego.pos, 40.0)),
            title: "crop".into(),
            ..Default::default()
        };
        let p = render(world, route, &opts).unwrap();
        let area = map_area(world, &opts).unwrap();
        // Below a 16 px title strip (x1 glyphs under 600 px), at the left edge.
        assert_eq!((area.x(), area.y()), (0, 16));
        assert_eq!((area.width(), area.height()), (320, 320));
        assert_eq!(p.height(), 16 + 320);
        assert!(p.width() > 320, "no room for the legend: {}", p.width());
        let (x, y) = View::new(world, &opts).unwrap().px(world.ego.pos);
        assert_eq!((x.floor(), y.floor()), (160.0, 160.0));
        let (x, y) = (x as u32, y as u32 + area.y() as u32);
        assert_eq!(rgb_at(&p, x, y), rgb(EGO));
        // The ego is a small disc, not the whole picture.
        assert_ne!(rgb_at(&p, x + 40, y), rgb(EGO));
    }

    #[test]
    fn full_town_at_one_px_per_m_matches_town_bounds() {
        let env = env();
        let world = env.world().unwrap();
        let opts = SnapshotOptions {
            pixels_per_m: 1.0,
            title: "full town".into(),
            ..Default::default()
        };
        let p = render(world, None, &opts).unwrap();
        let area = map_area(world, &opts).unwrap();
        let size = world.town.bounds.size();
        assert_eq!(area.width(), size.x.ceil() as u32);
        assert_eq!(area.height(), size.y.ceil() as u32);
        let scale = text_scale(area.width());
        assert_eq!(area.y() as u32, title_height(&opts.title, scale));
        assert_eq!(p.height(), area.y() as u32 + area.height());
        assert!(p.width() > area.width());
        // The strip above the map is plain left of the title's padding, and the map's first
        // and last rows are the map drawn on its own.
        assert_eq!(rgb_at(&p, 0, 0), rgb(SIDE));
        let map = draw_map(world, None, &opts).unwrap().pixmap;
        for y in [0, area.height() - 1] {
            for x in 0..area.width() {
                assert_eq!(
                    p.pixel(x, y + area.y() as u32),
                    map.pixel(x, y),
                    "({x}, {y})"
                );
            }
        }
    }

    #[test]
    fn legend_panel_sits_right_of_the_map_and_hides_none_of_it() {
        let env = env();
        let world = env.world().unwrap();
        let route = env.route().map(|t| &t.route);
        let opts = SnapshotOptions {
            pixels_per_m: 7.0,
            crop: Some((world.ego.pos, 30.0)),
            trail: vec![world.ego.pos - Vec2::new(3.0, 0.0), world.ego.pos],
            markers: vec![Marker {
                pos: world.ego.pos + Vec2::new(2.0, 2.0),
                kind: MarkerKind::TtcConflict,
            }],
            title: "crowded-sidewalk  seed 1".into(),
        };
        let map = draw_map(world, route, &opts).unwrap();
        let keys = map.used_keys();
        let p = render(world, route, &opts).unwrap();
        let area = map_area(world, &opts).unwrap();
        let (map_w, map_h, top) = (area.width(), area.height(), area.y() as u32);
        assert_eq!((map_w, map_h), (420, 420));
        let legend = Legend::new(keys.clone(), map_h, text_scale(map_w));
        assert_eq!(legend.cols(), 1, "{} entries fit one column", keys.len());
        assert_eq!(p.width(), map_w + legend.width);
        assert_eq!(p.height(), top + map_h);
        // Every map pixel is what the map alone has there: the legend and title cover none.
        for y in 0..map_h {
            for x in 0..map_w {
                assert_eq!(
                    p.pixel(x, y + top),
                    map.pixmap.pixel(x, y),
                    "map pixel ({x}, {y}) changed"
                );
            }
        }
        // Plain panel just right of the map, in the margin left of the swatches, all down.
        for y in 0..p.height() {
            assert_eq!(rgb_at(&p, map_w + 1, y), rgb(SIDE), "row {y}");
        }
        // Each entry's swatch is inside the panel.
        for i in 0..keys.len() {
            let (x, y) = legend.slot(i);
            assert!(x >= 0.0 && x + 8.0 <= legend.width as f32, "entry {i}");
            assert!(y >= 0.0 && y + 8.0 <= map_h as f32, "entry {i}");
        }
    }

    #[test]
    fn legend_wraps_into_columns_instead_of_dropping_entries() {
        let all = Key::ALL.to_vec();
        for (height, scale) in [(100, 1), (420, 1), (120, 2), (1300, 2), (1, 1)] {
            let legend = Legend::new(all.clone(), height, scale);
            assert!(
                legend.rows * legend.cols() >= all.len(),
                "{height} px x{scale}"
            );
            // Even columns: no column is left empty.
            assert!(
                (legend.cols() - 1) * legend.rows < all.len(),
                "{height} px x{scale}"
            );
            let s = scale as f32;
            let last_row = legend.slot(legend.rows - 1).1 + 8.0 * s;
            assert!(
                legend.rows == 1 || last_row <= height as f32 - 4.0 * s,
                "{height} px x{scale}: rows end at {last_row}"
            );
            let last_col = legend.slot((legend.cols() - 1) * legend.rows).0;
            assert!(last_col < legend.width as f32);
        }
        assert_eq!(Legend::new(all.clone(), 100, 1).cols(), 5);
        assert_eq!(Legend::new(all.clone(), 1300, 2).cols(), 1);

        // A short map gets a wider panel, not a taller image or lost entries.
        let env = env();
        let world = env.world().unwrap();
        let opts = SnapshotOptions {
            pixels_per_m: 4.0,
            crop: Some((world.ego.pos, 6.0)),
            ..Default::default()
        };
        let keys = draw_map(world, None, &opts).unwrap().used_keys();
        let legend = Legend::new(keys.clone(), 48, 1);
        assert!(
            legend.cols() >= 2,
            "{} entries in {} column",
            keys.len(),
            legend.cols()
        );
        let p = render(world, None, &opts).unwrap();
        assert_eq!((p.width(), p.height()), (48 + legend.width, 48));
    }

    #[test]
    fn oversized_request_is_refused() {
        let env = env();
        let world = env.world().unwrap();
        let opts = SnapshotOptions {
            pixels_per_m: 100.0,
            ..Default::default()
        };
        match render(world, None, &opts) {
            Err(e @ SnapshotError::TooLarge { width, height, max }) => {
                assert_eq!(max, MAX_SIDE);
                assert!(width > MAX_SIDE || height > MAX_SIDE, "{width}x{height}");
                assert!(e.to_string().contains("--pixels-per-m"), "{e}");
            }
            other => panic!("expected TooLarge, got {:?}", other.map(|p| p.width())),
        }
        assert!(matches!(
            map_area(world, &opts),
            Err(SnapshotError::TooLarge { .. })
        ));
        // A map within the limit is refused where the title strip or the panel takes the
        // whole image past it (before anything is drawn).
        let c = world.ego.pos;
        let cases = [
            // 7990 px square map, and the panel beside it.
            (Some((c, 3995.0)), "", (true, false)),
            // And a title strip above it.
            (Some((c, 3995.0)), "title", (true, true)),
        ];
        for (crop, title, (too_wide, too_tall)) in cases {
            let opts = SnapshotOptions {
                pixels_per_m: 1.0,
                crop,
                title: title.into(),
                ..Default::default()
            };
            let area = map_area(world, &opts).unwrap();
            assert!(area.width() <= MAX_SIDE && area.height() <= MAX_SIDE);
            match render(world, None, &opts) {
                Err(SnapshotError::TooLarge { width, height, .. }) => {
                    assert_eq!(width > MAX_SIDE, too_wide, "{width}x{height}");
                    assert_eq!(height > MAX_SIDE, too_tall, "{width}x{height}");
                }
                other => panic!("expected TooLarge, got {:?}", other.map(|p| p.width())),
            }
        }
    }

    #[test]
    fn y_points_up_and_markers_land_where_they_are() {
        let env = env();
        let world = env.world().unwrap();
        let centre = world.ego.pos;
        let above = centre + Vec2::new(0.0, 20.0);
        let opts = SnapshotOptions {
            pixels_per_m: 4.0,
            crop: Some((centre, 40.0)),
            markers: vec![Marker {
                pos: above,
                kind: MarkerKind::Collision,
            }],
            ..Default::default()
        };
        let p = render(world, None, &opts).unwrap();
        let top = map_area(world, &opts).unwrap().y() as u32;
        // 20 m north of the centre is 80 px above it.
        assert_eq!(rgb_at(&p, 160, top + 80), rgb(COLLISION));
        assert_ne!(rgb_at(&p, 160, top + 240), rgb(COLLISION));
    }

    #[test]
    fn save_png_writes_a_png_and_reports_unwritable_paths() {
        let env = env();
        let world = env.world().unwrap();
        let route = env.route().map(|t| &t.route);
        let opts = SnapshotOptions {
            pixels_per_m: 2.0,
            crop: Some((world.ego.pos, 30.0)),
            title: "crowded-sidewalk  seed 1  t = 0.0 s".into(),
            ..Default::default()
        };
        let path =
            std::env::temp_dir().join(format!("wayguard-topdown-{}.png", std::process::id()));
        save_png(world, route, &opts, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_file(&path).ok();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"));

        let bad = std::env::temp_dir().join("wayguard-no-such-dir/x/y.png");
        match save_png(world, route, &opts, &bad) {
            Err(SnapshotError::Write { path, .. }) => assert!(path.contains("y.png")),
            other => panic!("expected Write error, got {other:?}"),
        }
    }

    #[test]
    fn text_blits_glyph_bits() {
        let env = env();
        let world = env.world().unwrap();
        let opts = SnapshotOptions {
            pixels_per_m: 1.0,
            crop: Some((world.ego.pos, 10.0)),
            ..Default::default()
        };
        let view = View::new(world, &opts).unwrap();
        let mut c = Canvas {
            pixmap: Pixmap::new(view.width, view.height).unwrap(),
            view,
            used: [false; Key::ALL.len()],
        };
        c.draw_text(0.0, 0.0, "A", 2, INK);
        let glyph = font8x8::BASIC_FONTS.get('A').unwrap();
        let bits: u32 = glyph.iter().map(|b| b.count_ones()).sum();
        let inked = c
            .pixmap
            .pixels()
            .iter()
            .filter(|p| p.alpha() == 255)
            .count();
        assert_eq!(inked as u32, bits * 4);
    }

    /// Writes example images for a person to look at:
    /// `cargo test -p wayguard-sim topdown::tests::example_images -- --ignored`.
    #[test]
    #[ignore]
    fn example_images() {
        let mut env = Env::new(Scenario::load("signalized-crossing", None).unwrap()).unwrap();
        env.reset(3).unwrap();
        let mut trail = Vec::new();
        for _ in 0..20 {
            trail.push(env.world().unwrap().ego.pos);
            env.step(wayguard_core::ego::Action::Forward);
        }
        let world = env.world().unwrap();
        let route = env.route().map(|t| &t.route);
        trail.push(world.ego.pos);
        let ego = world.ego.pos;
        let markers = vec![
            Marker {
                pos: ego + Vec2::new(4.0, 3.0),
                kind: MarkerKind::TtcConflict,
            },
            Marker {
                pos: ego + Vec2::new(-4.0, 3.0),
                kind: MarkerKind::PetConflict,
            },
            Marker {
                pos: ego + Vec2::new(0.0, -5.0),
                kind: MarkerKind::Collision,
            },
        ];
        let title = format!("signalized-crossing  seed 3  t = {:.1} s", world.time);
        let full = SnapshotOptions {
            trail: trail.clone(),
            markers: markers.clone(),
            title: title.clone(),
            ..Default::default()
        };
        save_png(
            world,
            route,
            &full,
            std::path::Path::new("/tmp/topdown_full.png"),
        )
        .unwrap();
        let crop = SnapshotOptions {
            pixels_per_m: 6.0,
            crop: Some((ego, 30.0)),
            trail,
            markers,
            title,
        };
        save_png(
            world,
            route,
            &crop,
            std::path::Path::new("/tmp/topdown_crop.png"),
        )
        .unwrap();

        // What `wayguard sim snapshot --crop-m 30 --pixels-per-m 7` shows: a 420 px crop
        // around the ego after 200 decisions of the heuristic policy.
        use wayguard_sim::policy::{EgoPolicy, HeuristicPolicy};
        let mut env = Env::new(Scenario::load("signalized-crossing", None).unwrap()).unwrap();
        let mut obs = env.reset(1).unwrap();
        let mut policy = HeuristicPolicy::new(env.world().unwrap().ego_params);
        let mut trail = vec![obs.ego.pos];
        let mut markers = Vec::new();
        let mut steps = 0;
        for _ in 0..200 {
            let step = env.step(policy.act(&obs, env.town()));
            steps += 1;
            markers.extend(Marker::from_step(&step));
            obs = step.obs;
            trail.push(obs.ego.pos);
            if step.terminated || step.truncated {
                break;
            }
        }
        let world = env.world().unwrap();
        let opts = SnapshotOptions {
            pixels_per_m: 7.0,
            crop: Some((obs.ego.pos, 30.0)),
            trail,
            markers,
            title: format!(
                "signalized-crossing  seed 1  t = {:.1} s  heuristic, {steps} steps",
                world.time
            ),
        };
        let path = std::path::Path::new("/tmp/topdown_crop_panel.png");
        save_png(world, env.route().map(|t| &t.route), &opts, path).unwrap();
        let area = map_area(world, &opts).unwrap();
        let p = render(world, env.route().map(|t| &t.route), &opts).unwrap();
        eprintln!(
            "{}: {}x{} image, map {}x{} at (0, {}), {steps} steps",
            path.display(),
            p.width(),
            p.height(),
            area.width(),
            area.height(),
            area.y()
        );
    }
}
