//! Procedural towns: a grid of blocks with roads, lanes, intersections, crossings, sidewalks,
//! buildings and street furniture, and the queries everyone else makes of them.
//!
//! Layout (right-handed, z up, metres): vertical roads run along y at x = `road_x[i]`,
//! horizontal roads along x at y = `road_y[j]`. The outermost roads form a ring, so every
//! intersection has at least two arms and vehicles never meet a dead end. Blocks sit between
//! roads; each is wrapped by a sidewalk, and one more sidewalk runs outside the ring road.
//! Traffic is right-handed. The sidewalk centre lines form rectangular loops ("rings"); the
//! walk graph is those loops plus zebra crossings joining them, which is what walkers route on
//! and what the ego's route is drawn from.

mod builder;
mod lots;
mod streets;
mod walkways;

use crate::geom::{Obb, Path};
use crate::scenario::TownPreset;
use builder::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use wayguard_core::math::{PI, Rect, Vec2};

pub const LANE_WIDTH: f64 = 3.25;
/// Lane and parking widths are multiples of the 0.25 m ground raster, so that the raster and
/// the exact rectangles agree on where every surface begins.
pub const PARKING_WIDTH: f64 = 2.25;
/// Zebra crossings: distance from the intersection box and width along the road.
pub const CROSSWALK_GAP: f64 = 0.5;
pub const CROSSWALK_WIDTH: f64 = 3.0;
/// Vehicles stop this far before a crossing.
pub const STOP_LINE_GAP: f64 = 1.0;
/// Bit of `Town::walker_map` set on crossing surface.
const CROSSING_BIT: u16 = 1 << 9;
/// Raster resolution of the ground map.
pub const GROUND_CELL: f64 = 0.25;
/// Dead band of buildings around the outer sidewalk.
const OUTER_MARGIN: f64 = 14.0;

/// What the ground is at a point. `Building` covers building footprints and the town edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Ground {
    Building = 0,
    Road = 1,
    Parking = 2,
    Crossing = 3,
    Sidewalk = 4,
    Terrain = 5,
}

impl Ground {
    /// On the carriageway, where a pedestrian outside a crossing is encroaching.
    pub fn is_road(self) -> bool {
        matches!(self, Ground::Road | Ground::Parking)
    }

    /// Raised by the kerb above the road's level.
    pub fn is_raised(self) -> bool {
        matches!(self, Ground::Sidewalk | Ground::Terrain | Ground::Building)
    }

    /// Where walkers walk.
    pub fn is_walkway(self) -> bool {
        matches!(self, Ground::Sidewalk | Ground::Crossing)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    /// Road runs along y.
    Vertical,
    /// Road runs along x.
    Horizontal,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Road {
    pub axis: Axis,
    /// x for vertical roads, y for horizontal ones.
    pub center: f64,
    /// Travel lanes in both directions together (2 or 4).
    pub lanes: usize,
    pub parking: bool,
    pub half_width: f64,
}

/// Arms of an intersection, in the order N, E, S, W.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Arm {
    North = 0,
    East = 1,
    South = 2,
    West = 3,
}

impl Arm {
    pub const ALL: [Arm; 4] = [Arm::North, Arm::East, Arm::South, Arm::West];

    /// Unit vector pointing out of the intersection along this arm.
    pub fn direction(self) -> Vec2 {
        match self {
            Arm::North => Vec2::new(0.0, 1.0),
            Arm::East => Vec2::new(1.0, 0.0),
            Arm::South => Vec2::new(0.0, -1.0),
            Arm::West => Vec2::new(-1.0, 0.0),
        }
    }

    pub fn axis(self) -> Axis {
        match self {
            Arm::North | Arm::South => Axis::Vertical,
            Arm::East | Arm::West => Axis::Horizontal,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Intersection {
    pub grid: (usize, usize),
    pub center: Vec2,
    pub area: Rect,
    /// Road segment leaving through each arm, if that arm exists.
    pub arms: [Option<usize>; 4],
    pub signalized: bool,
    /// Offset into the signal cycle, as a fraction of the cycle.
    pub cycle_offset_frac: f64,
    pub connectors: Vec<usize>,
}

/// A stretch of road between two intersections.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Segment {
    pub road: usize,
    pub axis: Axis,
    /// Intersection at the lower coordinate end, and at the upper end.
    pub ends: [usize; 2],
    /// Carriageway, curb to curb, between the two intersection areas.
    pub area: Rect,
    pub crossings: Vec<usize>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Lane {
    pub segment: usize,
    /// 0 is the curbside lane.
    pub index: usize,
    pub path: Path,
    pub from_intersection: usize,
    pub to_intersection: usize,
    /// Arm of `to_intersection` this lane arrives from.
    pub approach: Arm,
    /// Arc length of the stop line before the downstream intersection.
    pub stop_s: f64,
    /// Crossings over this lane with their arc-length span.
    pub crossings: Vec<LaneCrossing>,
    pub connectors: Vec<usize>,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct LaneCrossing {
    pub crossing: usize,
    pub s0: f64,
    pub s1: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Turn {
    Straight,
    Left,
    Right,
}

/// A path through an intersection from the end of one lane to the start of another.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Connector {
    pub intersection: usize,
    pub from_lane: usize,
    pub to_lane: usize,
    pub turn: Turn,
    pub path: Path,
    /// Connectors of the same intersection whose swept paths meet this one's.
    pub conflicts: Vec<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CrossingKind {
    /// On an arm of an intersection.
    Intersection { intersection: usize, arm: Arm },
    /// Mid-block zebra, never signalised.
    MidBlock,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Crossing {
    pub kind: CrossingKind,
    pub segment: usize,
    pub area: Rect,
    /// Walk-graph nodes at its two ends.
    pub nodes: [usize; 2],
    /// Axis of the road it crosses.
    pub road_axis: Axis,
    pub signalized: bool,
    /// Whether the road has parking strips where large vehicles can hide it.
    pub occludable: bool,
}

impl Crossing {
    /// Centre of the crossing along the road it crosses.
    pub fn along_road(&self) -> f64 {
        match self.road_axis {
            Axis::Vertical => self.area.center().y,
            Axis::Horizontal => self.area.center().x,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum WalkEdgeKind {
    Sidewalk,
    Crossing(usize),
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct WalkEdge {
    pub to: usize,
    pub length: f64,
    pub kind: WalkEdgeKind,
    /// How far to either side of the edge's line a walker may keep.
    pub half_width: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WalkNode {
    pub pos: Vec2,
    pub ring: usize,
    pub edges: Vec<WalkEdge>,
    /// Neighbours along the sidewalk ring: counter-clockwise next and previous.
    pub ring_next: usize,
    pub ring_prev: usize,
}

/// A sidewalk loop around a block (or outside the ring road).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Ring {
    /// The loop's centre line as a rectangle.
    pub line: Rect,
    pub sidewalk_width: f64,
    /// Nodes in counter-clockwise order.
    pub nodes: Vec<usize>,
    pub outer: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum ObstacleKind {
    Building,
    Wall,
    Fence,
    StreetLight,
    TrafficLightPole,
    SignPole,
    Tree,
    Bench,
    Bollard,
}

impl ObstacleKind {
    pub fn name(self) -> &'static str {
        match self {
            ObstacleKind::Building => "building",
            ObstacleKind::Wall => "wall",
            ObstacleKind::Fence => "fence",
            ObstacleKind::StreetLight => "street light",
            ObstacleKind::TrafficLightPole => "traffic light",
            ObstacleKind::SignPole => "sign",
            ObstacleKind::Tree => "tree",
            ObstacleKind::Bench => "bench",
            ObstacleKind::Bollard => "bollard",
        }
    }

    /// Whether a pedestrian navigation map holds it: building outlines and walls or fences
    /// along lots (OpenStreetMap's `building`, `barrier=wall`, `barrier=fence`), not the street
    /// furniture, which maps miss or misplace and the camera must find.
    pub fn on_navigation_map(self) -> bool {
        matches!(
            self,
            ObstacleKind::Building | ObstacleKind::Wall | ObstacleKind::Fence
        )
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    Disc { center: Vec2, radius: f64 },
    Box(Obb),
}

impl Shape {
    pub fn distance(&self, p: Vec2) -> f64 {
        match *self {
            Shape::Disc { center, radius } => (p.distance(center) - radius).max(0.0),
            Shape::Box(b) => b.distance(p),
        }
    }

    pub fn bounds(&self) -> Rect {
        match *self {
            Shape::Disc { center, radius } => Rect::new(
                center.x - radius,
                center.y - radius,
                center.x + radius,
                center.y + radius,
            ),
            Shape::Box(b) => {
                let c = b.corners();
                let xs = c.map(|p| p.x);
                let ys = c.map(|p| p.y);
                Rect::new(
                    xs.iter().copied().fold(f64::INFINITY, f64::min),
                    ys.iter().copied().fold(f64::INFINITY, f64::min),
                    xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                    ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                )
            }
        }
    }
}

/// A static obstacle; `height` and `style` are for the renderer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    pub kind: ObstacleKind,
    pub shape: Shape,
    pub height: f64,
    pub style: u32,
}

/// A parking strip along one side of a segment.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct ParkingStrip {
    pub segment: usize,
    pub area: Rect,
    pub axis: Axis,
    /// Heading a car parked here faces (traffic direction of the adjacent lane).
    pub heading: f64,
}

/// A rectangular grid of cells over the town.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Raster<T> {
    pub origin: Vec2,
    pub cell: f64,
    inv_cell: f64,
    pub width: usize,
    pub height: usize,
    pub cells: Vec<T>,
}

impl<T: Copy> Raster<T> {
    pub fn new(bounds: Rect, cell: f64, fill: T) -> Self {
        let width = (bounds.size().x / cell).ceil() as usize;
        let height = (bounds.size().y / cell).ceil() as usize;
        Self {
            origin: bounds.min,
            cell,
            inv_cell: 1.0 / cell,
            width,
            height,
            cells: vec![fill; width * height],
        }
    }

    fn index(&self, p: Vec2) -> Option<usize> {
        let fx = (p.x - self.origin.x) * self.inv_cell;
        let fy = (p.y - self.origin.y) * self.inv_cell;
        // Also rejects NaN, which would otherwise cast to cell 0.
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (x, y) = (fx as usize, fy as usize);
        (x < self.width && y < self.height).then_some(y * self.width + x)
    }

    pub fn get(&self, p: Vec2) -> Option<T> {
        self.index(p).map(|i| self.cells[i])
    }

    /// Sets every cell whose centre lies inside `r`.
    pub fn fill_rect(&mut self, r: Rect, v: T) {
        self.fill_where(r, v, |_| true);
    }

    /// Sets every cell in `r`'s bounding box whose centre satisfies `inside`.
    pub fn fill_where(&mut self, r: Rect, v: T, inside: impl Fn(Vec2) -> bool) {
        let x0 = (((r.min.x - self.origin.x) / self.cell) - 0.5)
            .ceil()
            .max(0.0) as usize;
        let y0 = (((r.min.y - self.origin.y) / self.cell) - 0.5)
            .ceil()
            .max(0.0) as usize;
        let x1 = ((((r.max.x - self.origin.x) / self.cell) - 0.5).floor() as isize)
            .min(self.width as isize - 1);
        let y1 = ((((r.max.y - self.origin.y) / self.cell) - 0.5).floor() as isize)
            .min(self.height as isize - 1);
        if x1 < 0 || y1 < 0 {
            return;
        }
        for y in y0..=y1 as usize {
            for x in x0..=x1 as usize {
                let c = Vec2::new(
                    self.origin.x + (x as f64 + 0.5) * self.cell,
                    self.origin.y + (y as f64 + 0.5) * self.cell,
                );
                if inside(c) {
                    self.cells[y * self.width + x] = v;
                }
            }
        }
    }
}

/// Size and richness of each town preset.
#[derive(Clone, Debug)]
struct TownSpec {
    blocks: (usize, usize),
    block_len: (f64, f64),
    four_lane_every: Option<usize>,
    parking_probability: f64,
    midblock_min_len: f64,
    midblock_probability: f64,
    sidewalk_width: (f64, f64),
}

fn spec(preset: TownPreset) -> TownSpec {
    match preset {
        TownPreset::Town01 => TownSpec {
            blocks: (3, 2),
            block_len: (55.0, 75.0),
            four_lane_every: None,
            parking_probability: 0.0,
            midblock_min_len: f64::INFINITY,
            midblock_probability: 0.0,
            sidewalk_width: (3.0, 5.0),
        },
        TownPreset::Town02 => TownSpec {
            blocks: (4, 3),
            block_len: (65.0, 95.0),
            four_lane_every: Some(2),
            parking_probability: 0.5,
            midblock_min_len: 70.0,
            midblock_probability: 0.6,
            sidewalk_width: (2.5, 4.5),
        },
        TownPreset::Town03 => TownSpec {
            blocks: (5, 4),
            block_len: (75.0, 115.0),
            four_lane_every: Some(2),
            parking_probability: 1.0,
            midblock_min_len: 70.0,
            midblock_probability: 0.9,
            sidewalk_width: (2.5, 5.0),
        },
    }
}

/// The generated town. Immutable once built; shared between environments.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Town {
    pub preset: TownPreset,
    pub seed: u64,
    pub bounds: Rect,
    pub roads: Vec<Road>,
    pub intersections: Vec<Intersection>,
    pub segments: Vec<Segment>,
    pub lanes: Vec<Lane>,
    pub connectors: Vec<Connector>,
    pub crossings: Vec<Crossing>,
    pub rings: Vec<Ring>,
    pub walk_nodes: Vec<WalkNode>,
    pub obstacles: Vec<Obstacle>,
    pub parking: Vec<ParkingStrip>,
    pub ground: Raster<Ground>,
    /// Per 0.25 m cell: bit 0 set where a walker's centre may not go (off the walkway or
    /// within reach of an obstacle); then two bits for each direction k = +x, -x, +y, -y (bits
    /// 1 + 2k and 2 + 2k) saying whether the nearest such cell that way is 1 cell away (value
    /// 2), 2 cells away (1) or farther (0). One lookup gives a walker both the hard constraint
    /// and the walls it feels. Bit 9 (`CROSSING_BIT`) marks crossing surface.
    pub walker_map: Raster<u16>,
    obstacle_grid: BucketGrid,
}

/// Static lookup of obstacles by 4 m cells.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct BucketGrid {
    origin: Vec2,
    cell: f64,
    width: usize,
    height: usize,
    start: Vec<u32>,
    items: Vec<u32>,
}

impl BucketGrid {
    fn build(bounds: Rect, cell: f64, shapes: &[Rect]) -> Self {
        let width = (bounds.size().x / cell).ceil() as usize + 1;
        let height = (bounds.size().y / cell).ceil() as usize + 1;
        let mut lists = vec![Vec::new(); width * height];
        for (i, r) in shapes.iter().enumerate() {
            let cx0 = ((r.min.x - bounds.min.x) / cell).floor().max(0.0) as usize;
            let cy0 = ((r.min.y - bounds.min.y) / cell).floor().max(0.0) as usize;
            let cx1 = (((r.max.x - bounds.min.x) / cell).floor() as usize).min(width - 1);
            let cy1 = (((r.max.y - bounds.min.y) / cell).floor() as usize).min(height - 1);
            for cy in cy0..=cy1 {
                for cx in cx0..=cx1 {
                    lists[cy * width + cx].push(i as u32);
                }
            }
        }
        let mut start = Vec::with_capacity(lists.len() + 1);
        let mut items = Vec::new();
        for l in &lists {
            start.push(items.len() as u32);
            items.extend_from_slice(l);
        }
        start.push(items.len() as u32);
        Self {
            origin: bounds.min,
            cell,
            width,
            height,
            start,
            items,
        }
    }

    fn cell_items(&self, p: Vec2) -> &[u32] {
        let cx = ((p.x - self.origin.x) / self.cell).floor();
        let cy = ((p.y - self.origin.y) / self.cell).floor();
        if cx < 0.0 || cy < 0.0 || cx as usize >= self.width || cy as usize >= self.height {
            return &[];
        }
        let i = cy as usize * self.width + cx as usize;
        &self.items[self.start[i] as usize..self.start[i + 1] as usize]
    }
}

impl Town {
    pub fn generate(preset: TownPreset, seed: u64) -> Self {
        Builder::new(preset, seed).build()
    }

    pub fn ground_at(&self, p: Vec2) -> Ground {
        self.ground.get(p).unwrap_or(Ground::Building)
    }

    /// Whether the person may walk at `p`: walkway, terrain, or (when they are already
    /// stranded there) the road.
    pub fn walkable(&self, p: Vec2, stranded: bool) -> bool {
        let g = self.ground_at(p);
        g.is_walkway() || g == Ground::Terrain || (stranded && g.is_road())
    }

    /// Whether a walker's centre may be at `p`: on the walkway, clear of obstacles, and on
    /// crossing surface only within the crossing `allowed` names (asked only on crossing
    /// surface, since finding it can cost a search).
    pub fn walker_may_enter(&self, p: Vec2, allowed: impl Fn() -> Option<usize>) -> bool {
        self.walker_map.get(p).is_some_and(|c| {
            c & 1 == 0
                && (c & CROSSING_BIT == 0
                    || allowed().is_some_and(|k| self.crossings[k].area.contains(p)))
        })
    }

    /// Distance to the nearest blocked cell in the directions +x, -x, +y, -y, if within
    /// two cells (0.5 m).
    pub fn walkway_edges(&self, p: Vec2) -> [Option<f64>; 4] {
        let code = self.walker_map.get(p).unwrap_or(0x1FF);
        std::array::from_fn(|k| match (code >> (1 + 2 * k)) & 3 {
            2 => Some(GROUND_CELL),
            1 => Some(2.0 * GROUND_CELL),
            _ => None,
        })
    }

    /// Obstacles (with their indices) registered in the 4 m cell containing `p`; each
    /// obstacle is registered in every cell its bounds touch.
    pub fn obstacles_near(&self, p: Vec2) -> impl Iterator<Item = (usize, &Obstacle)> {
        self.obstacle_grid
            .cell_items(p)
            .iter()
            .map(|&i| (i as usize, &self.obstacles[i as usize]))
    }

    /// Closest static obstacle whose footprint lies within `r` (< 4 m) of `p`.
    pub fn obstacle_hit(&self, p: Vec2, r: f64) -> Option<(usize, &Obstacle)> {
        self.obstacle_hit_where(p, r, |_| true)
    }

    /// Closest static obstacle that `keep` admits whose footprint lies within `r` (< 4 m) of
    /// `p`.
    pub fn obstacle_hit_where(
        &self,
        p: Vec2,
        r: f64,
        keep: impl Fn(&Obstacle) -> bool,
    ) -> Option<(usize, &Obstacle)> {
        let mut hit: Option<(usize, &Obstacle, f64)> = None;
        for dx in [-r, r] {
            for dy in [-r, r] {
                for (i, o) in self.obstacles_near(p + Vec2::new(dx, dy)) {
                    let d = o.shape.distance(p);
                    if d < r && keep(o) && hit.is_none_or(|(_, _, best)| d < best) {
                        hit = Some((i, o, d));
                    }
                }
            }
        }
        hit.map(|(i, o, _)| (i, o))
    }

    /// The crossing whose surface contains `p`.
    pub fn crossing_at(&self, p: Vec2) -> Option<usize> {
        if self.ground_at(p) != Ground::Crossing {
            return None;
        }
        self.crossings.iter().position(|c| c.area.contains(p))
    }
}
