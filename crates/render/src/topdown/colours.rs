//! The top-down view's colours, one per thing it draws (RGBA, straight alpha).

use super::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Rgba(pub(super) u8, pub(super) u8, pub(super) u8, pub(super) u8);

impl Rgba {
    pub(super) const fn opaque(r: u8, g: u8, b: u8) -> Self {
        Rgba(r, g, b, 255)
    }

    pub(super) fn premultiplied(self) -> PremultipliedColorU8 {
        ColorU8::from_rgba(self.0, self.1, self.2, self.3).premultiply()
    }

    pub(super) fn lerp(self, o: Rgba, t: f64) -> Rgba {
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

pub(super) const OUTSIDE: Rgba = Rgba::opaque(30, 30, 34);
pub(super) const GROUND_BUILDING: Rgba = Rgba::opaque(96, 86, 78);
pub(super) const GROUND_ROAD: Rgba = Rgba::opaque(72, 72, 76);
pub(super) const GROUND_PARKING: Rgba = Rgba::opaque(100, 100, 106);
pub(super) const GROUND_CROSSING: Rgba = Rgba::opaque(128, 128, 132);
pub(super) const GROUND_SIDEWALK: Rgba = Rgba::opaque(214, 207, 188);
pub(super) const GROUND_TERRAIN: Rgba = Rgba::opaque(122, 165, 96);

pub(super) const BUILDING_LOW: Rgba = Rgba::opaque(178, 162, 146);
pub(super) const BUILDING_TALL: Rgba = Rgba::opaque(84, 70, 60);
pub(super) const BUILDING_EDGE: Rgba = Rgba::opaque(44, 36, 30);
/// Building heights the shading spans (the generator draws 6..30 m).
pub(super) const BUILDING_HEIGHTS_M: (f64, f64) = (6.0, 30.0);
pub(super) const WALL: Rgba = Rgba::opaque(125, 45, 35);
pub(super) const FENCE: Rgba = Rgba::opaque(165, 118, 62);
pub(super) const TREE_CANOPY: Rgba = Rgba(70, 180, 60, 205);
pub(super) const TREE_EDGE: Rgba = Rgba(30, 100, 30, 230);
pub(super) const TREE_TRUNK: Rgba = Rgba::opaque(92, 62, 34);
pub(super) const POLE: Rgba = Rgba::opaque(35, 35, 40);
pub(super) const BENCH: Rgba = Rgba::opaque(122, 76, 38);

pub(super) const LANE_CENTRE: Rgba = Rgba(215, 215, 215, 110);
pub(super) const STOP_LINE: Rgba = Rgba::opaque(250, 250, 250);
pub(super) const ZEBRA: Rgba = Rgba::opaque(245, 245, 245);

pub(super) const PED_WALK: Rgba = Rgba::opaque(140, 255, 170);
pub(super) const PED_CLEARANCE: Rgba = Rgba::opaque(255, 150, 0);
pub(super) const PED_DONT_WALK: Rgba = Rgba::opaque(230, 30, 30);
pub(super) const VEH_GREEN: Rgba = Rgba::opaque(30, 210, 60);
pub(super) const VEH_YELLOW: Rgba = Rgba::opaque(255, 220, 0);
pub(super) const VEH_RED: Rgba = Rgba::opaque(230, 30, 30);

pub(super) const ROUTE: Rgba = Rgba(40, 110, 255, 125);
pub(super) const ROUTE_START: Rgba = Rgba::opaque(20, 70, 210);
pub(super) const GOAL: Rgba = Rgba::opaque(230, 0, 200);

pub(super) const PARKED: Rgba = Rgba::opaque(128, 122, 136);
pub(super) const OCCLUDER_EDGE: Rgba = Rgba::opaque(255, 140, 0);
pub(super) const CAR: Rgba = Rgba::opaque(60, 130, 220);
pub(super) const TRUCK: Rgba = Rgba::opaque(0, 150, 135);
pub(super) const BUS: Rgba = Rgba::opaque(235, 175, 25);
pub(super) const MOTORCYCLE: Rgba = Rgba::opaque(245, 115, 175);
pub(super) const BICYCLE: Rgba = Rgba::opaque(150, 215, 40);
pub(super) const VEHICLE_FRONT: Rgba = Rgba(255, 255, 255, 175);
pub(super) const NON_COMPLIANT: Rgba = Rgba::opaque(235, 20, 20);

pub(super) const WALKER: Rgba = Rgba::opaque(45, 45, 150);
pub(super) const WALKER_WAITING: Rgba = Rgba::opaque(240, 205, 0);

pub(super) const EGO: Rgba = Rgba::opaque(0, 235, 255);
pub(super) const EGO_TRAIL: Rgba = Rgba(0, 150, 190, 230);

pub(super) const TTC_CONFLICT: Rgba = Rgba::opaque(255, 125, 0);
pub(super) const PET_CONFLICT: Rgba = Rgba::opaque(150, 40, 225);
pub(super) const COLLISION: Rgba = Rgba::opaque(230, 20, 20);

pub(super) const INK: Rgba = Rgba::opaque(20, 20, 20);
pub(super) const SWATCH_EDGE: Rgba = Rgba::opaque(90, 90, 90);
/// Behind the scale bar, over the map.
pub(super) const PANEL: Rgba = Rgba(255, 255, 255, 205);
/// The title strip and the legend panel, beside the map.
pub(super) const SIDE: Rgba = Rgba::opaque(240, 240, 240);
