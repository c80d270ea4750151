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

use crate::geom::{Obb, Path};
use crate::scenario::TownPreset;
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

struct Builder {
    spec: TownSpec,
    rng: ChaCha8Rng,
    town: Town,
    block_sidewalk: Vec<f64>,
    outer_sidewalk: f64,
}

impl Builder {
    fn new(preset: TownPreset, seed: u64) -> Self {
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

    fn build(mut self) -> Town {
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

    /// Inner arterials get four lanes; the ring roads keep two, so that at the ring's corners
    /// (where the only way on is a turn) every lane can make that turn.
    fn road_lanes(&self, index: usize, last: usize) -> usize {
        match self.spec.four_lane_every {
            Some(k) if index % k == 1 && index != last => 4,
            _ => 2,
        }
    }

    fn roads(&mut self) {
        let (nx, ny) = self.spec.blocks;
        let make_axis = |b: &mut Builder, axis: Axis, n: usize| {
            let mut roads = Vec::new();
            for i in 0..=n {
                let lanes = b.road_lanes(i, n);
                let parking = lanes == 2 && b.rng.random_bool(b.spec.parking_probability);
                let half_width =
                    lanes as f64 * LANE_WIDTH / 2.0 + if parking { PARKING_WIDTH } else { 0.0 };
                roads.push(Road {
                    axis,
                    center: 0.0,
                    lanes,
                    parking,
                    half_width,
                });
            }
            let mut c = 0.0;
            for i in 0..=n {
                if i > 0 {
                    let block = b.rng.random_range(b.spec.block_len.0..=b.spec.block_len.1);
                    c += roads[i - 1].half_width + block.round() + roads[i].half_width;
                }
                roads[i].center = c;
            }
            roads
        };
        let vertical = make_axis(self, Axis::Vertical, nx);
        let horizontal = make_axis(self, Axis::Horizontal, ny);
        let sw = self.spec.sidewalk_width;
        self.block_sidewalk = (0..nx * ny)
            .map(|_| quantize(self.rng.random_range(sw.0..=sw.1)))
            .collect();
        self.outer_sidewalk = quantize(self.rng.random_range(sw.0..=sw.1));
        let x0 = -vertical[0].half_width - self.outer_sidewalk - OUTER_MARGIN;
        let x1 = vertical[nx].center + vertical[nx].half_width + self.outer_sidewalk + OUTER_MARGIN;
        let y0 = -horizontal[0].half_width - self.outer_sidewalk - OUTER_MARGIN;
        let y1 =
            horizontal[ny].center + horizontal[ny].half_width + self.outer_sidewalk + OUTER_MARGIN;
        self.town.bounds = Rect::new(x0, y0, x1, y1);
        self.town.roads = vertical.into_iter().chain(horizontal).collect();
    }

    fn vroad(&self, i: usize) -> &Road {
        &self.town.roads[i]
    }

    fn hroad(&self, j: usize) -> &Road {
        &self.town.roads[self.spec.blocks.0 + 1 + j]
    }

    fn intersection_id(&self, i: usize, j: usize) -> usize {
        j * (self.spec.blocks.0 + 1) + i
    }

    fn intersections_and_segments(&mut self) {
        let (nx, ny) = self.spec.blocks;
        for j in 0..=ny {
            for i in 0..=nx {
                let (v, h) = (self.vroad(i).clone(), self.hroad(j).clone());
                let center = Vec2::new(v.center, h.center);
                let area = Rect::new(
                    v.center - v.half_width,
                    h.center - h.half_width,
                    v.center + v.half_width,
                    h.center + h.half_width,
                );
                let cycle_offset_frac = self.rng.random_range(0.0..1.0);
                self.town.intersections.push(Intersection {
                    grid: (i, j),
                    center,
                    area,
                    arms: [None; 4],
                    signalized: true,
                    cycle_offset_frac,
                    connectors: Vec::new(),
                });
            }
        }
        // Vertical segments (i, j) -> (i, j + 1), then horizontal (i, j) -> (i + 1, j).
        for i in 0..=nx {
            for j in 0..ny {
                let (a, b) = (self.intersection_id(i, j), self.intersection_id(i, j + 1));
                let v = self.vroad(i);
                let area = Rect::new(
                    v.center - v.half_width,
                    self.town.intersections[a].area.max.y,
                    v.center + v.half_width,
                    self.town.intersections[b].area.min.y,
                );
                let id = self.town.segments.len();
                self.town.segments.push(Segment {
                    road: i,
                    axis: Axis::Vertical,
                    ends: [a, b],
                    area,
                    crossings: Vec::new(),
                });
                self.town.intersections[a].arms[Arm::North as usize] = Some(id);
                self.town.intersections[b].arms[Arm::South as usize] = Some(id);
            }
        }
        for j in 0..=ny {
            for i in 0..nx {
                let (a, b) = (self.intersection_id(i, j), self.intersection_id(i + 1, j));
                let h = self.hroad(j);
                let area = Rect::new(
                    self.town.intersections[a].area.max.x,
                    h.center - h.half_width,
                    self.town.intersections[b].area.min.x,
                    h.center + h.half_width,
                );
                let id = self.town.segments.len();
                self.town.segments.push(Segment {
                    road: nx + 1 + j,
                    axis: Axis::Horizontal,
                    ends: [a, b],
                    area,
                    crossings: Vec::new(),
                });
                self.town.intersections[a].arms[Arm::East as usize] = Some(id);
                self.town.intersections[b].arms[Arm::West as usize] = Some(id);
            }
        }
    }

    fn crossings(&mut self) {
        for seg_id in 0..self.town.segments.len() {
            let seg = self.town.segments[seg_id].clone();
            let road = self.town.roads[seg.road].clone();
            let (lo, hi) = match seg.axis {
                Axis::Vertical => (seg.area.min.y, seg.area.max.y),
                Axis::Horizontal => (seg.area.min.x, seg.area.max.x),
            };
            let span = |a: f64, b: f64| match seg.axis {
                Axis::Vertical => Rect::new(seg.area.min.x, a, seg.area.max.x, b),
                Axis::Horizontal => Rect::new(a, seg.area.min.y, b, seg.area.max.y),
            };
            let near_lo = span(lo + CROSSWALK_GAP, lo + CROSSWALK_GAP + CROSSWALK_WIDTH);
            let near_hi = span(hi - CROSSWALK_GAP - CROSSWALK_WIDTH, hi - CROSSWALK_GAP);
            let arm_lo = match seg.axis {
                Axis::Vertical => Arm::North,
                Axis::Horizontal => Arm::East,
            };
            let arm_hi = match seg.axis {
                Axis::Vertical => Arm::South,
                Axis::Horizontal => Arm::West,
            };
            let add = |b: &mut Builder, area: Rect, kind: CrossingKind| {
                let signalized = match kind {
                    CrossingKind::Intersection { intersection, .. } => {
                        b.town.intersections[intersection].signalized
                    }
                    CrossingKind::MidBlock => false,
                };
                let id = b.town.crossings.len();
                b.town.crossings.push(Crossing {
                    kind,
                    segment: seg_id,
                    area,
                    nodes: [usize::MAX; 2],
                    road_axis: seg.axis,
                    signalized,
                    occludable: road.parking && kind == CrossingKind::MidBlock,
                });
                b.town.segments[seg_id].crossings.push(id);
            };
            add(
                self,
                near_lo,
                CrossingKind::Intersection {
                    intersection: seg.ends[0],
                    arm: arm_lo,
                },
            );
            let len = hi - lo;
            if len >= self.spec.midblock_min_len
                && self.rng.random_bool(self.spec.midblock_probability)
            {
                let mid = quantize(lo + len * self.rng.random_range(0.4..0.6));
                add(
                    self,
                    span(mid - CROSSWALK_WIDTH / 2.0, mid + CROSSWALK_WIDTH / 2.0),
                    CrossingKind::MidBlock,
                );
            }
            add(
                self,
                near_hi,
                CrossingKind::Intersection {
                    intersection: seg.ends[1],
                    arm: arm_hi,
                },
            );
        }
    }

    fn lanes_and_connectors(&mut self) {
        for seg_id in 0..self.town.segments.len() {
            let seg = self.town.segments[seg_id].clone();
            let road = self.town.roads[seg.road].clone();
            let (dir, a, b) = match seg.axis {
                Axis::Vertical => (
                    Vec2::new(0.0, 1.0),
                    Vec2::new(road.center, seg.area.min.y),
                    Vec2::new(road.center, seg.area.max.y),
                ),
                Axis::Horizontal => (
                    Vec2::new(1.0, 0.0),
                    Vec2::new(seg.area.min.x, road.center),
                    Vec2::new(seg.area.max.x, road.center),
                ),
            };
            let per_dir = road.lanes / 2;
            for forward in [true, false] {
                let (d, start, end, from, to) = if forward {
                    (dir, a, b, seg.ends[0], seg.ends[1])
                } else {
                    (-dir, b, a, seg.ends[1], seg.ends[0])
                };
                let right = -d.perp();
                let approach = arm_towards(-d);
                for k in 0..per_dir {
                    let offset = (per_dir as f64 - k as f64 - 0.5) * LANE_WIDTH;
                    let path = Path::line(start + right * offset, end + right * offset);
                    let len = path.length();
                    let crossings = seg
                        .crossings
                        .iter()
                        .map(|&c| {
                            let area = self.town.crossings[c].area;
                            let (c0, c1) = match seg.axis {
                                Axis::Vertical => (area.min.y, area.max.y),
                                Axis::Horizontal => (area.min.x, area.max.x),
                            };
                            let along0 = (Vec2::new(c0, c0) - start).dot(d.abs_axis());
                            let along1 = (Vec2::new(c1, c1) - start).dot(d.abs_axis());
                            let (s0, s1) = if forward {
                                (along0, along1)
                            } else {
                                (-along1, -along0)
                            };
                            LaneCrossing {
                                crossing: c,
                                s0,
                                s1,
                            }
                        })
                        .collect::<Vec<_>>();
                    let stop_s = len - CROSSWALK_GAP - CROSSWALK_WIDTH - STOP_LINE_GAP;
                    self.town.lanes.push(Lane {
                        segment: seg_id,
                        index: k,
                        path,
                        from_intersection: from,
                        to_intersection: to,
                        approach,
                        stop_s,
                        crossings,
                        connectors: Vec::new(),
                    });
                }
            }
        }
        // Connectors: from every lane into the lanes leaving through the other arms.
        for lane_id in 0..self.town.lanes.len() {
            let lane = self.town.lanes[lane_id].clone();
            let k = lane.to_intersection;
            let in_dir = -lane.approach.direction();
            let per_dir_in = self.town.roads[self.town.segments[lane.segment].road].lanes / 2;
            for arm in Arm::ALL {
                if arm == lane.approach {
                    continue;
                }
                let Some(out_seg) = self.town.intersections[k].arms[arm as usize] else {
                    continue;
                };
                let out_dir = arm.direction();
                let turn = match in_dir.cross(out_dir) {
                    c if c > 0.5 => Turn::Left,
                    c if c < -0.5 => Turn::Right,
                    _ => Turn::Straight,
                };
                let per_dir_out = self.town.roads[self.town.segments[out_seg].road].lanes / 2;
                let out_index = match turn {
                    Turn::Straight => lane.index.min(per_dir_out - 1),
                    Turn::Right if lane.index == 0 => 0,
                    Turn::Left if lane.index == per_dir_in - 1 => per_dir_out - 1,
                    _ => continue,
                };
                let to_lane = (0..self.town.lanes.len())
                    .find(|&l| {
                        let o = &self.town.lanes[l];
                        o.segment == out_seg && o.from_intersection == k && o.index == out_index
                    })
                    .expect("every arm has lanes leaving the intersection");
                let p0 = lane.path.end();
                let p1 = self.town.lanes[to_lane].path.start();
                let path = match turn {
                    Turn::Straight => Path::line(p0, p1),
                    _ => {
                        // Quarter-circle-like cubic: control points along the tangents at
                        // 0.5523 of the corner distance (the circle-arc Bezier constant).
                        let corner_x = (p1 - p0).dot(in_dir).abs();
                        let corner_y = (p1 - p0).dot(out_dir).abs();
                        Path::bezier(
                            p0,
                            p0 + in_dir * (0.5523 * corner_x),
                            p1 - out_dir * (0.5523 * corner_y),
                            p1,
                            12,
                        )
                    }
                };
                let id = self.town.connectors.len();
                self.town.connectors.push(Connector {
                    intersection: k,
                    from_lane: lane_id,
                    to_lane,
                    turn,
                    path,
                    conflicts: Vec::new(),
                });
                self.town.lanes[lane_id].connectors.push(id);
                self.town.intersections[k].connectors.push(id);
            }
        }
        // Two connectors conflict when vehicles on them could touch: they share an origin lane
        // (their paths start together and then diverge, so car-following alone cannot keep a
        // turning vehicle's swinging body clear of one going another way), share an exit
        // lane, or their centre lines pass closer than the widest vehicle (2.55 m bus) plus a
        // margin. On a turn a long vehicle's body also cuts inside its path by the chord's
        // sagitta (an 11 m bus on an 8 m radius: about 1.9 m), so pairs with a turn keep more.
        const CONFLICT_DISTANCE: f64 = 3.0;
        const TURN_EXTRA: f64 = 2.0;
        for inter in 0..self.town.intersections.len() {
            let ids = self.town.intersections[inter].connectors.clone();
            for (n, &a) in ids.iter().enumerate() {
                for &b in &ids[n + 1..] {
                    let (ca, cb) = (&self.town.connectors[a], &self.town.connectors[b]);
                    let shared_end = ca.from_lane == cb.from_lane || ca.to_lane == cb.to_lane;
                    let turning = ca.turn != Turn::Straight || cb.turn != Turn::Straight;
                    let limit = CONFLICT_DISTANCE + if turning { TURN_EXTRA } else { 0.0 };
                    if shared_end || ca.path.distance_to(&cb.path) < limit {
                        self.town.connectors[a].conflicts.push(b);
                        self.town.connectors[b].conflicts.push(a);
                    }
                }
            }
        }
    }

    /// Sidewalk loops, their nodes, and the crossings joining them.
    fn rings_and_walk_graph(&mut self) {
        let (nx, ny) = self.spec.blocks;
        // Inner rings, one per block, then the outer ring.
        for j in 0..ny {
            for i in 0..nx {
                let sw = self.block_sidewalk[j * nx + i];
                let curb = Rect::new(
                    self.vroad(i).center + self.vroad(i).half_width,
                    self.hroad(j).center + self.hroad(j).half_width,
                    self.vroad(i + 1).center - self.vroad(i + 1).half_width,
                    self.hroad(j + 1).center - self.hroad(j + 1).half_width,
                );
                self.town.rings.push(Ring {
                    line: curb.inset(sw / 2.0),
                    sidewalk_width: sw,
                    nodes: Vec::new(),
                    outer: false,
                });
            }
        }
        let sw = self.outer_sidewalk;
        let outer_curb = Rect::new(
            self.vroad(0).center - self.vroad(0).half_width,
            self.hroad(0).center - self.hroad(0).half_width,
            self.vroad(nx).center + self.vroad(nx).half_width,
            self.hroad(ny).center + self.hroad(ny).half_width,
        );
        let outer_ring = self.town.rings.len();
        self.town.rings.push(Ring {
            line: outer_curb.inset(-sw / 2.0),
            sidewalk_width: sw,
            nodes: Vec::new(),
            outer: true,
        });
        let ring_of_block = |i: isize, j: isize| -> usize {
            if i < 0 || j < 0 || i >= nx as isize || j >= ny as isize {
                outer_ring
            } else {
                j as usize * nx + i as usize
            }
        };
        // Attachment points: (ring, point on its line, crossing, which end).
        let mut attach: Vec<Vec<Attachment>> = vec![Vec::new(); self.town.rings.len()];
        for (cid, c) in self.town.crossings.iter().enumerate() {
            let seg = &self.town.segments[c.segment];
            let (gi, gj) = self.town.intersections[seg.ends[0]].grid;
            let mid = c.area.center();
            let (ra, rb) = match seg.axis {
                // Crossing runs along x over a vertical road: west ring, then east ring.
                Axis::Vertical => (
                    ring_of_block(gi as isize - 1, gj as isize),
                    ring_of_block(gi as isize, gj as isize),
                ),
                Axis::Horizontal => (
                    ring_of_block(gi as isize, gj as isize - 1),
                    ring_of_block(gi as isize, gj as isize),
                ),
            };
            for (end, ring) in [(0, ra), (1, rb)] {
                let line = self.town.rings[ring].line;
                let p = match seg.axis {
                    Axis::Vertical => {
                        let x = if (line.min.x - mid.x).abs() < (line.max.x - mid.x).abs() {
                            line.min.x
                        } else {
                            line.max.x
                        };
                        Vec2::new(x, mid.y.clamp(line.min.y, line.max.y))
                    }
                    Axis::Horizontal => {
                        let y = if (line.min.y - mid.y).abs() < (line.max.y - mid.y).abs() {
                            line.min.y
                        } else {
                            line.max.y
                        };
                        Vec2::new(mid.x.clamp(line.min.x, line.max.x), y)
                    }
                };
                attach[ring].push((p, Some((cid, end))));
            }
        }
        for (ring_id, points) in attach.iter_mut().enumerate() {
            let line = self.town.rings[ring_id].line;
            for corner in [
                line.min,
                Vec2::new(line.max.x, line.min.y),
                line.max,
                Vec2::new(line.min.x, line.max.y),
            ] {
                points.push((corner, None));
            }
            points.sort_by(|a, b| loop_param(&line, a.0).total_cmp(&loop_param(&line, b.0)));
            let mut nodes: Vec<usize> = Vec::new();
            for &(p, cross) in points.iter() {
                let reuse = nodes
                    .last()
                    .copied()
                    .filter(|&n| self.town.walk_nodes[n].pos.distance(p) < 0.3);
                let node = match reuse {
                    Some(n) => n,
                    None => {
                        let n = self.town.walk_nodes.len();
                        self.town.walk_nodes.push(WalkNode {
                            pos: p,
                            ring: ring_id,
                            edges: Vec::new(),
                            ring_next: usize::MAX,
                            ring_prev: usize::MAX,
                        });
                        nodes.push(n);
                        n
                    }
                };
                if let Some((cid, end)) = cross {
                    self.town.crossings[cid].nodes[end] = node;
                }
            }
            if nodes.len() > 1
                && self.town.walk_nodes[nodes[0]]
                    .pos
                    .distance(self.town.walk_nodes[*nodes.last().unwrap()].pos)
                    < 0.3
            {
                let last = nodes.pop().unwrap();
                for c in &mut self.town.crossings {
                    for n in &mut c.nodes {
                        if *n == last {
                            *n = nodes[0];
                        }
                    }
                }
                self.town.walk_nodes.truncate(last);
            }
            let half = (self.town.rings[ring_id].sidewalk_width / 2.0 - 0.5).max(0.3);
            for (k, &n) in nodes.iter().enumerate() {
                let next = nodes[(k + 1) % nodes.len()];
                let prev = nodes[(k + nodes.len() - 1) % nodes.len()];
                let len = self.town.walk_nodes[n]
                    .pos
                    .distance(self.town.walk_nodes[next].pos);
                self.town.walk_nodes[n].ring_next = next;
                self.town.walk_nodes[n].ring_prev = prev;
                self.town.walk_nodes[n].edges.push(WalkEdge {
                    to: next,
                    length: len,
                    kind: WalkEdgeKind::Sidewalk,
                    half_width: half,
                });
                self.town.walk_nodes[next].edges.push(WalkEdge {
                    to: n,
                    length: len,
                    kind: WalkEdgeKind::Sidewalk,
                    half_width: half,
                });
            }
            self.town.rings[ring_id].nodes = nodes;
        }
        for cid in 0..self.town.crossings.len() {
            let [a, b] = self.town.crossings[cid].nodes;
            let len = self.town.walk_nodes[a]
                .pos
                .distance(self.town.walk_nodes[b].pos);
            let kind = WalkEdgeKind::Crossing(cid);
            let half = CROSSWALK_WIDTH / 2.0 - 0.6;
            self.town.walk_nodes[a].edges.push(WalkEdge {
                to: b,
                length: len,
                kind,
                half_width: half,
            });
            self.town.walk_nodes[b].edges.push(WalkEdge {
                to: a,
                length: len,
                kind,
                half_width: half,
            });
        }
    }

    fn parking_strips(&mut self) {
        for seg_id in 0..self.town.segments.len() {
            let seg = self.town.segments[seg_id].clone();
            let road = self.town.roads[seg.road].clone();
            if !road.parking {
                continue;
            }
            let inner = road.lanes as f64 * LANE_WIDTH / 2.0;
            for side in [-1.0, 1.0] {
                let (area, heading) = match seg.axis {
                    Axis::Vertical => {
                        let (x0, x1) = (
                            road.center + side * inner,
                            road.center + side * road.half_width,
                        );
                        // East side carries northbound traffic.
                        (
                            Rect::new(x0, seg.area.min.y, x1, seg.area.max.y),
                            if side > 0.0 { PI / 2.0 } else { -PI / 2.0 },
                        )
                    }
                    Axis::Horizontal => {
                        let (y0, y1) = (
                            road.center + side * inner,
                            road.center + side * road.half_width,
                        );
                        (
                            Rect::new(seg.area.min.x, y0, seg.area.max.x, y1),
                            if side > 0.0 { PI } else { 0.0 },
                        )
                    }
                };
                self.town.parking.push(ParkingStrip {
                    segment: seg_id,
                    area,
                    axis: seg.axis,
                    heading,
                });
            }
        }
    }

    fn rasterize_ground(&mut self) {
        let mut g = Raster::new(self.town.bounds, GROUND_CELL, Ground::Building);
        // Everything inside the outer sidewalk's outer edge starts as terrain; then the
        // sidewalks, roads, parking and crossings are painted over it in that order.
        let outer = &self.town.rings[self.town.rings.len() - 1];
        let outer_edge = outer.line.inset(-outer.sidewalk_width / 2.0);
        g.fill_rect(outer_edge, Ground::Sidewalk);
        for ring in &self.town.rings[..self.town.rings.len() - 1] {
            let curb = ring.line.inset(-ring.sidewalk_width / 2.0);
            g.fill_rect(curb, Ground::Sidewalk);
            g.fill_rect(ring.line.inset(ring.sidewalk_width / 2.0), Ground::Terrain);
        }
        for seg in &self.town.segments {
            g.fill_rect(seg.area, Ground::Road);
        }
        for inter in &self.town.intersections {
            g.fill_rect(inter.area, Ground::Road);
        }
        for p in &self.town.parking {
            g.fill_rect(p.area, Ground::Parking);
        }
        for c in &self.town.crossings {
            g.fill_rect(c.area, Ground::Crossing);
        }
        self.town.ground = g;
    }

    /// Buildings on lots around each block's inner edge, walls and fences in the gaps,
    /// courtyards of terrain; the outer band gets a continuous building frontage.
    fn buildings(&mut self) {
        let inner_rings = self.town.rings.len() - 1;
        for ring_id in 0..inner_rings {
            let ring = self.town.rings[ring_id].clone();
            let inner = ring.line.inset(ring.sidewalk_width / 2.0);
            let setback = if self.rng.random_bool(0.5) {
                0.0
            } else {
                quantize(self.rng.random_range(1.0..3.0))
            };
            let depth = self
                .rng
                .random_range(10.0..16.0_f64)
                .min(inner.size().x / 2.0 - 1.0)
                .min(inner.size().y / 2.0 - 1.0);
            let lot_zone = inner.inset(setback);
            // Lots along the bottom and top take the full width; left and right fill between.
            let mut lots = Vec::new();
            let xs = self.split(lot_zone.min.x, lot_zone.max.x);
            for w in xs.windows(2) {
                lots.push(Rect::new(
                    w[0],
                    lot_zone.min.y,
                    w[1],
                    lot_zone.min.y + depth,
                ));
                lots.push(Rect::new(
                    w[0],
                    lot_zone.max.y - depth,
                    w[1],
                    lot_zone.max.y,
                ));
            }
            let ys = self.split(lot_zone.min.y + depth, lot_zone.max.y - depth);
            for w in ys.windows(2) {
                lots.push(Rect::new(
                    lot_zone.min.x,
                    w[0],
                    lot_zone.min.x + depth,
                    w[1],
                ));
                lots.push(Rect::new(
                    lot_zone.max.x - depth,
                    w[0],
                    lot_zone.max.x,
                    w[1],
                ));
            }
            for lot in lots {
                if self.rng.random_bool(0.8) {
                    self.add_building(lot);
                } else {
                    self.add_boundary(lot, inner);
                }
            }
        }
        let outer = self.town.rings[inner_rings].clone();
        let edge = outer.line.inset(-outer.sidewalk_width / 2.0);
        let b = self.town.bounds;
        let frame = [
            Rect::new(b.min.x, b.min.y, b.max.x, edge.min.y),
            Rect::new(b.min.x, edge.max.y, b.max.x, b.max.y),
            Rect::new(b.min.x, edge.min.y, edge.min.x, edge.max.y),
            Rect::new(edge.max.x, edge.min.y, b.max.x, edge.max.y),
        ];
        for band in frame {
            let horizontal = band.size().x > band.size().y;
            let cuts = if horizontal {
                self.split(band.min.x, band.max.x)
            } else {
                self.split(band.min.y, band.max.y)
            };
            for w in cuts.windows(2) {
                let lot = if horizontal {
                    Rect::new(w[0], band.min.y, w[1], band.max.y)
                } else {
                    Rect::new(band.min.x, w[0], band.max.x, w[1])
                };
                self.add_building(lot);
            }
        }
    }

    /// Cut points from `a` to `b` at lot widths of 10-25 m.
    fn split(&mut self, a: f64, b: f64) -> Vec<f64> {
        let mut cuts = vec![a];
        let mut x = a;
        while b - x > 30.0 {
            x += quantize(self.rng.random_range(10.0..25.0));
            cuts.push(x);
        }
        if b - a > 0.5 {
            cuts.push(b);
        }
        cuts
    }

    fn add_building(&mut self, lot: Rect) {
        if lot.size().x < 3.0 || lot.size().y < 3.0 {
            return;
        }
        let height = quantize(self.rng.random_range(6.0..30.0));
        let style = self.rng.random_range(0..16);
        self.town.ground.fill_rect(lot, Ground::Building);
        self.town.obstacles.push(Obstacle {
            kind: ObstacleKind::Building,
            shape: Shape::Box(Obb {
                center: lot.center(),
                half: lot.size() * 0.5,
                heading: 0.0,
            }),
            height,
            style,
        });
    }

    /// A wall or fence along the street side of an empty lot.
    fn add_boundary(&mut self, lot: Rect, inner: Rect) {
        let kind = if self.rng.random_bool(0.5) {
            ObstacleKind::Wall
        } else {
            ObstacleKind::Fence
        };
        let t = 0.2;
        let d = [
            (lot.min.y - inner.min.y).abs(),
            (inner.max.y - lot.max.y).abs(),
            (lot.min.x - inner.min.x).abs(),
            (inner.max.x - lot.max.x).abs(),
        ];
        let side = (0..4).min_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap_or(0);
        let r = match side {
            0 => Rect::new(lot.min.x, lot.min.y, lot.max.x, lot.min.y + t),
            1 => Rect::new(lot.min.x, lot.max.y - t, lot.max.x, lot.max.y),
            2 => Rect::new(lot.min.x, lot.min.y, lot.min.x + t, lot.max.y),
            _ => Rect::new(lot.max.x - t, lot.min.y, lot.max.x, lot.max.y),
        };
        let height = if kind == ObstacleKind::Wall { 2.0 } else { 1.4 };
        self.town.obstacles.push(Obstacle {
            kind,
            shape: Shape::Box(Obb {
                center: r.center(),
                half: r.size() * 0.5,
                heading: 0.0,
            }),
            height,
            style: self.rng.random_range(0..4),
        });
    }

    /// Street furniture in the 0.8 m strip along each curb: street lights, trees, signs,
    /// bollards by crossings, benches where the sidewalk is wide, and a traffic-light pole on
    /// each corner of a signalised intersection. Crossing ends and ring corners stay clear.
    fn furniture(&mut self) {
        let crossing_ends: Vec<Vec2> = self
            .town
            .crossings
            .iter()
            .flat_map(|c| c.nodes.map(|n| self.town.walk_nodes[n].pos))
            .collect();
        for ring_id in 0..self.town.rings.len() {
            let ring = self.town.rings[ring_id].clone();
            let l = ring.line;
            let to_curb = ring.sidewalk_width / 2.0 - 0.45;
            let sign = if ring.outer { -1.0 } else { 1.0 };
            // Sides: start, end, outward normal (towards the curb for inner rings).
            let sides = [
                (l.min, Vec2::new(l.max.x, l.min.y), Vec2::new(0.0, -1.0)),
                (Vec2::new(l.max.x, l.min.y), l.max, Vec2::new(1.0, 0.0)),
                (l.max, Vec2::new(l.min.x, l.max.y), Vec2::new(0.0, 1.0)),
                (Vec2::new(l.min.x, l.max.y), l.min, Vec2::new(-1.0, 0.0)),
            ];
            for (a, b, normal) in sides {
                let curb_dir = normal * sign;
                let len = a.distance(b);
                let dir = (b - a).normalized();
                let mut s = self.rng.random_range(4.0..8.0);
                while s < len - 4.0 {
                    let p = a + dir * s + curb_dir * to_curb;
                    let clear = crossing_ends.iter().all(|e| e.distance(p) > 3.5);
                    if clear {
                        let roll: f64 = self.rng.random();
                        let (kind, shape, height) = if roll < 0.3 {
                            (
                                ObstacleKind::StreetLight,
                                Shape::Disc {
                                    center: p,
                                    radius: 0.12,
                                },
                                6.0,
                            )
                        } else if roll < 0.7 {
                            (
                                ObstacleKind::Tree,
                                Shape::Disc {
                                    center: p,
                                    radius: 0.25,
                                },
                                self.rng.random_range(4.0..9.0),
                            )
                        } else if roll < 0.8 {
                            (
                                ObstacleKind::SignPole,
                                Shape::Disc {
                                    center: p,
                                    radius: 0.08,
                                },
                                2.6,
                            )
                        } else if roll < 0.9 && ring.sidewalk_width >= 3.5 {
                            let heading = dir.angle();
                            let q = p - curb_dir * 0.05;
                            (
                                ObstacleKind::Bench,
                                Shape::Box(Obb {
                                    center: q,
                                    half: Vec2::new(0.9, 0.3),
                                    heading,
                                }),
                                0.8,
                            )
                        } else {
                            s += 6.0;
                            continue;
                        };
                        self.town.obstacles.push(Obstacle {
                            kind,
                            shape,
                            height,
                            style: self.rng.random_range(0..8),
                        });
                    }
                    s += self.rng.random_range(8.0..16.0);
                }
            }
        }
        // Bollards at both sides of every crossing end, a traffic-light pole at signalised ones.
        for c in self.town.crossings.clone() {
            let across = match c.road_axis {
                Axis::Vertical => Vec2::new(0.0, 1.0),
                Axis::Horizontal => Vec2::new(1.0, 0.0),
            };
            for n in c.nodes {
                let node = self.town.walk_nodes[n].pos;
                let ring = &self.town.rings[self.town.walk_nodes[n].ring];
                let to_road = (c.area.center() - node).dot(across.perp()).signum();
                let curb_point =
                    node + across.perp() * (to_road * (ring.sidewalk_width / 2.0 - 0.3));
                for side in [-1.0, 1.0] {
                    let p = curb_point + across * (side * (CROSSWALK_WIDTH / 2.0 + 0.4));
                    self.town.obstacles.push(Obstacle {
                        kind: ObstacleKind::Bollard,
                        shape: Shape::Disc {
                            center: p,
                            radius: 0.1,
                        },
                        height: 0.9,
                        style: 0,
                    });
                }
                if c.signalized {
                    let p = curb_point
                        - across * (CROSSWALK_WIDTH / 2.0 + 0.9)
                        - across.perp() * (to_road * 0.15);
                    self.town.obstacles.push(Obstacle {
                        kind: ObstacleKind::TrafficLightPole,
                        shape: Shape::Disc {
                            center: p,
                            radius: 0.12,
                        },
                        height: 4.5,
                        style: c.segment as u32,
                    });
                }
            }
        }
    }

    fn finish_rasters(&mut self) {
        let g = &self.town.ground;
        let mut blocked = Raster {
            origin: g.origin,
            cell: g.cell,
            inv_cell: g.inv_cell,
            width: g.width,
            height: g.height,
            cells: g.cells.iter().map(|c| !c.is_walkway()).collect(),
        };
        const WALKER_REACH: f64 = 0.25;
        for o in &self.town.obstacles {
            let r = o.shape.bounds().inset(-WALKER_REACH);
            let shape = o.shape;
            blocked.fill_where(r, true, |p| shape.distance(p) < WALKER_REACH);
        }
        let (w, h) = (blocked.width, blocked.height);
        let at = |x: isize, y: isize| -> bool {
            x < 0
                || y < 0
                || x >= w as isize
                || y >= h as isize
                || blocked.cells[y as usize * w + x as usize]
        };
        let mut codes = vec![0u16; w * h];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut code = u16::from(at(x, y));
                for (k, (dx, dy)) in [(1, 0), (-1, 0), (0, 1), (0, -1)].into_iter().enumerate() {
                    let near = if at(x + dx, y + dy) {
                        2
                    } else if at(x + 2 * dx, y + 2 * dy) {
                        1
                    } else {
                        0
                    };
                    code |= near << (1 + 2 * k);
                }
                if g.cells[y as usize * w + x as usize] == Ground::Crossing {
                    code |= CROSSING_BIT;
                }
                codes[y as usize * w + x as usize] = code;
            }
        }
        self.town.walker_map = Raster {
            origin: blocked.origin,
            cell: blocked.cell,
            inv_cell: blocked.inv_cell,
            width: w,
            height: h,
            cells: codes,
        };
        let bounds: Vec<Rect> = self
            .town
            .obstacles
            .iter()
            .map(|o| o.shape.bounds())
            .collect();
        self.town.obstacle_grid = BucketGrid::build(self.town.bounds, 4.0, &bounds);
    }
}

/// A point on a ring's centre line, and the crossing end (crossing, end 0/1) it serves.
type Attachment = (Vec2, Option<(usize, usize)>);

/// Position along a rectangle's perimeter, counter-clockwise from its min corner.
fn loop_param(r: &Rect, p: Vec2) -> f64 {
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

fn arm_towards(d: Vec2) -> Arm {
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
fn quantize(v: f64) -> f64 {
    (v * 4.0).round() / 4.0
}

trait AbsAxis {
    fn abs_axis(self) -> Vec2;
}

impl AbsAxis for Vec2 {
    /// The unit axis vector this direction lies on, with a positive sign.
    fn abs_axis(self) -> Vec2 {
        Vec2::new(self.x.abs(), self.y.abs())
    }
}
