//! The legend: the keys a map can show (each with its swatch and its words), the grid of the
//! panel that lists the keys in use, and the glyph sizes of the text around the map.

use super::*;

/// How a legend entry's swatch looks, so the legend reads like the map.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum Swatch {
    Fill,
    Disc,
    Line,
    Outline,
    Cross,
}

/// Every colour the view can use. Declaration order is legend order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Key {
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
    pub(super) const ALL: [Key; 42] = [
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
    pub(super) fn entry(self) -> (&'static str, Rgba, Swatch) {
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

pub(super) fn ground_key(g: Option<Ground>) -> Key {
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

pub(super) fn vehicle_key(kind: VehicleKind) -> Key {
    match kind {
        VehicleKind::Car => Key::Car,
        VehicleKind::Truck => Key::Truck,
        VehicleKind::Bus => Key::Bus,
        VehicleKind::Motorcycle => Key::Motorcycle,
        VehicleKind::Bicycle => Key::Bicycle,
    }
}

/// Glyph scale for a map `map_w` px wide: doubled from 600 px.
pub(super) fn text_scale(map_w: u32) -> u32 {
    if map_w >= 600 { 2 } else { 1 }
}

/// The title strip: one line of glyphs with `4 * scale` px above and below; none without a
/// title.
pub(super) fn title_height(title: &str, scale: u32) -> u32 {
    if title.is_empty() { 0 } else { 16 * scale }
}

/// The legend panel's grid: entries top to bottom, in a further column each time the map's
/// height runs out, so that none is dropped.
#[derive(Clone, Debug)]
pub(super) struct Legend {
    pub(super) keys: Vec<Key>,
    pub(super) scale: u32,
    pub(super) rows: usize,
    /// A column's width: swatch, gap, the longest label and `2 * pad` to the next column.
    pub(super) col_step: f32,
    /// The panel's width in pixels, 0 without entries.
    pub(super) width: u32,
}

impl Legend {
    /// Lays out `keys` in a panel `height` px tall (the map's height).
    pub(super) fn new(keys: Vec<Key>, height: u32, scale: u32) -> Self {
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
    pub(super) fn cols(&self) -> usize {
        self.keys.len().div_ceil(self.rows.max(1))
    }

    /// Top-left corner of entry `i`'s swatch, from the panel's top-left corner.
    pub(super) fn slot(&self, i: usize) -> (f32, f32) {
        let s = self.scale as f32;
        let (pad, row_h) = (4.0 * s, 9.0 * s);
        (
            pad + (i / self.rows) as f32 * self.col_step,
            pad + (i % self.rows) as f32 * row_h,
        )
    }
}
