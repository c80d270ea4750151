//! The town builder: its state, the order of its steps (streets, walkways, lots), and the
//! small geometric helpers the steps share.

use super::*;

pub(super) struct Builder {
    pub(super) spec: TownSpec,
    pub(super) rng: ChaCha8Rng,
    pub(super) town: Town,
    pub(super) block_sidewalk: Vec<f64>,
    pub(super) outer_sidewalk: f64,
}

impl Builder {
    pub(super) fn new(preset: TownPreset, seed: u64) -> Self {
        let spec = spec(preset);
        let empty_bounds = Rect::new(0.0, 0.0, 1.0, 1.0);
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7077_6e00 ^ (preset as u64) << 40),
            town: Town {
                preset,
                seed,
                bounds: empty_bounds,
                roads: Vec::new(),
                intersections: Vec::new(),
                segments: Vec::new(),
                lanes: Vec::new(),
                connectors: Vec::new(),
                crossings: Vec::new(),
                rings: Vec::new(),
                walk_nodes: Vec::new(),
                obstacles: Vec::new(),
                parking: Vec::new(),
                ground: Raster::new(empty_bounds, 1.0, Ground::Building),
                walker_map: Raster::new(empty_bounds, 1.0, 1),
                obstacle_grid: BucketGrid::build(empty_bounds, 4.0, &[]),
            },
            spec,
            block_sidewalk: Vec::new(),
            outer_sidewalk: 0.0,
        }
    }

    pub(super) fn build(mut self) -> Town {
        self.roads();
        self.intersections_and_segments();
        self.crossings();
        self.lanes_and_connectors();
        self.rings_and_walk_graph();
        self.parking_strips();
        self.rasterize_ground();
        self.buildings();
        self.furniture();
        self.finish_rasters();
        self.town
    }
}

/// A point on a ring's centre line, and the crossing end (crossing, end 0/1) it serves.
pub(super) type Attachment = (Vec2, Option<(usize, usize)>);

/// Position along a rectangle's perimeter, counter-clockwise from its min corner.
pub(super) fn loop_param(r: &Rect, p: Vec2) -> f64 {
    let (w, h) = (r.size().x, r.size().y);
    let eps = 1e-6;
    if (p.y - r.min.y).abs() < eps && p.x < r.max.x - eps {
        p.x - r.min.x
    } else if (p.x - r.max.x).abs() < eps && p.y < r.max.y - eps {
        w + (p.y - r.min.y)
    } else if (p.y - r.max.y).abs() < eps && p.x > r.min.x + eps {
        w + h + (r.max.x - p.x)
    } else {
        2.0 * w + h + (r.max.y - p.y)
    }
}

pub(super) fn arm_towards(d: Vec2) -> Arm {
    if d.y > 0.5 {
        Arm::North
    } else if d.y < -0.5 {
        Arm::South
    } else if d.x > 0.5 {
        Arm::East
    } else {
        Arm::West
    }
}

/// Rounds to 0.25 m so that features line up with the ground raster.
pub(super) fn quantize(v: f64) -> f64 {
    (v * 4.0).round() / 4.0
}

pub(super) trait AbsAxis {
    fn abs_axis(self) -> Vec2;
}

impl AbsAxis for Vec2 {
    /// The unit axis vector this direction lies on, with a positive sign.
    fn abs_axis(self) -> Vec2 {
        Vec2::new(self.x.abs(), self.y.abs())
    }
}
