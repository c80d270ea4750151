//! Walkers: social-force motion on sidewalks and crossings, routed over the walk graph.
//!
//! Each walker steers towards the next node of its route with the social-force model of
//! Helbing and Molnar (1995): a relaxation towards the preferred velocity, exponential
//! repulsion from nearby walkers (anisotropic, weaker from behind, as in Helbing, Farkas and
//! Vicsek 2000) and from the ego, and repulsion from the edges of the walkway. Two hard
//! rules keep the model honest where forces alone are soft: a walker's centre never leaves
//! the walkway (sidewalks and crossings) and never moves into the ego's disc. Neighbours come
//! from a spatial hash rebuilt every tick, so the cost is linear in the number of walkers.

use crate::scenario::CrowdConfig;
use crate::signals::{PedSignal, SignalPlan};
use crate::town::{CrossingKind, Town, WalkEdgeKind};
use crate::traffic::Traffic;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BinaryHeap;
use wayguard_core::math::{PI, Vec2, exp};

/// Walkers notice each other within this distance.
const NEIGHBOUR_RANGE_M: f64 = 2.0;
/// Cell size of the neighbour grid: a query of up to half a cell touches at most 2 x 2 cells.
const GRID_CELL_M: f64 = 4.0;
/// Anisotropy of the walker-walker force (lambda in Helbing et al. 2000).
const ANISOTROPY: f64 = 0.35;
/// Unsignalised crossing: wait while a vehicle would reach the crossing sooner than this.
const CROSSING_GAP_S: f64 = 5.0;
/// A route node counts as reached within this distance.
const ARRIVAL_M: f64 = 0.8;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Walker {
    pub id: u32,
    pub pos: Vec2,
    pub vel: Vec2,
    pub radius: f64,
    pub preferred_speed: f64,
    /// Remaining route: walk-graph nodes, next first.
    pub route: Vec<usize>,
    /// Node the walker last reached.
    pub last_node: usize,
    /// Keeps to this side of the path (metres right of the direction of travel).
    pub lateral_offset: f64,
    pub signal_compliant: bool,
    /// Crossing the walker's current leg goes over.
    pub crossing: Option<usize>,
    /// Crossing of the leg after the current one, so that the walker stops at the kerb
    /// before it arrives at the crossing's end node.
    pub next_crossing: Option<usize>,
    /// The current leg of the route, from `last_node` to `route[0]`.
    pub leg: Leg,
    pub waiting: bool,
    /// Height and appearance for the renderer; `gait_phase` advances with distance walked.
    pub height: f64,
    pub style: u32,
    pub gait_phase: f64,
}

/// One leg of a walker's route, precomputed when the walker reaches a node.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct Leg {
    pub from: Vec2,
    pub dir: Vec2,
    pub length: f64,
    /// The end node shifted to the walker's side of the leg.
    pub target: Vec2,
}

impl Leg {
    fn new(town: &Town, from: usize, to: usize, lateral_offset: f64) -> Self {
        let (a, b) = (town.walk_nodes[from].pos, town.walk_nodes[to].pos);
        let dir = (b - a).normalized();
        let half_width = edge_between(town, from, to).map_or(0.0, |e| e.half_width);
        Self {
            from: a,
            dir,
            length: a.distance(b),
            target: b - dir.perp() * lateral_offset.min(half_width),
        }
    }
}

#[derive(Clone, Debug, Default)]
pub struct Crowd {
    pub walkers: Vec<Walker>,
    grid: NeighbourGrid,
}

/// Uniform grid over the town with a linked list of walkers per cell. Rebuilding touches only
/// the walkers and the cells occupied last time, so its cost is linear in the number of
/// walkers, not in the town's area.
#[derive(Clone, Debug, Default)]
struct NeighbourGrid {
    origin: Vec2,
    width: usize,
    height: usize,
    head: Vec<u32>,
    next: Vec<u32>,
    occupied: Vec<u32>,
}

const EMPTY: u32 = u32::MAX;

impl NeighbourGrid {
    fn new(bounds: wayguard_core::math::Rect) -> Self {
        let width = (bounds.size().x / GRID_CELL_M) as usize + 1;
        let height = (bounds.size().y / GRID_CELL_M) as usize + 1;
        Self {
            origin: bounds.min,
            width,
            height,
            head: vec![EMPTY; width * height],
            next: Vec::new(),
            occupied: Vec::new(),
        }
    }

    /// Cell coordinates, clamped to the grid (walkers never leave the town).
    fn cell(&self, p: Vec2) -> (usize, usize) {
        let x = ((p.x - self.origin.x) / GRID_CELL_M).max(0.0) as usize;
        let y = ((p.y - self.origin.y) / GRID_CELL_M).max(0.0) as usize;
        (x.min(self.width - 1), y.min(self.height - 1))
    }

    fn rebuild(&mut self, walkers: &[Walker]) {
        for &c in &self.occupied {
            self.head[c as usize] = EMPTY;
        }
        self.occupied.clear();
        self.next.clear();
        self.next.resize(walkers.len(), EMPTY);
        for (i, w) in walkers.iter().enumerate() {
            let (x, y) = self.cell(w.pos);
            let c = y * self.width + x;
            if self.head[c] == EMPTY {
                self.occupied.push(c as u32);
            }
            self.next[i] = self.head[c];
            self.head[c] = i as u32;
        }
    }
}

/// Everything outside the crowd that walkers react to during a tick.
#[derive(Clone, Copy)]
pub struct Surroundings<'a> {
    pub town: &'a Town,
    pub cfg: &'a CrowdConfig,
    pub plan: &'a SignalPlan,
    pub traffic: &'a Traffic,
    pub ego: EgoDisc,
    /// Simulation time, for the signals.
    pub time: f64,
}

/// What the crowd needs to know about the ego.
#[derive(Clone, Copy, Debug)]
pub struct EgoDisc {
    pub pos: Vec2,
    pub vel: Vec2,
    pub radius: f64,
}

/// Shortest walking distances from `from` to every walk-graph node (Dijkstra), with each
/// node's predecessor on its shortest path (`usize::MAX` for `from` and unreachable nodes).
pub fn walk_distances(town: &Town, from: usize) -> (Vec<f64>, Vec<usize>) {
    #[derive(PartialEq)]
    struct Item(f64, usize);
    impl Eq for Item {}
    impl PartialOrd for Item {
        fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for Item {
        fn cmp(&self, o: &Self) -> std::cmp::Ordering {
            o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
        }
    }
    let n = town.walk_nodes.len();
    let mut dist = vec![f64::INFINITY; n];
    let mut prev = vec![usize::MAX; n];
    let mut heap = BinaryHeap::new();
    dist[from] = 0.0;
    heap.push(Item(0.0, from));
    while let Some(Item(d, u)) = heap.pop() {
        if d > dist[u] {
            continue;
        }
        for e in &town.walk_nodes[u].edges {
            let nd = d + e.length;
            if nd < dist[e.to] {
                dist[e.to] = nd;
                prev[e.to] = u;
                heap.push(Item(nd, e.to));
            }
        }
    }
    (dist, prev)
}

/// The nodes after `from` on the shortest route to `to`, or `None` if unreachable or equal.
pub fn shortest_route(town: &Town, from: usize, to: usize) -> Option<Vec<usize>> {
    let (dist, prev) = walk_distances(town, from);
    route_to(&dist, &prev, to)
}

/// Reconstructs the route to `to` from `walk_distances`' output.
pub fn route_to(dist: &[f64], prev: &[usize], to: usize) -> Option<Vec<usize>> {
    if !dist[to].is_finite() || prev[to] == usize::MAX {
        return None;
    }
    let mut route = vec![to];
    let mut u = to;
    while prev[prev[u]] != usize::MAX {
        u = prev[u];
        route.push(u);
    }
    route.reverse();
    Some(route)
}

fn edge_between(town: &Town, a: usize, b: usize) -> Option<&crate::town::WalkEdge> {
    town.walk_nodes[a].edges.iter().find(|e| e.to == b)
}

impl Crowd {
    /// Places `cfg.walkers` walkers on sidewalks; a fraction of them near `focus` points.
    pub fn spawn(
        town: &Town,
        cfg: &CrowdConfig,
        compliance: f64,
        focus: &[Vec2],
        keep_clear: (Vec2, f64),
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let mut crowd = Crowd {
            walkers: Vec::new(),
            grid: NeighbourGrid::new(town.bounds),
        };
        let sidewalk_edges: Vec<(usize, usize)> = town
            .walk_nodes
            .iter()
            .enumerate()
            .flat_map(|(a, n)| {
                n.edges
                    .iter()
                    .filter(move |e| e.kind == WalkEdgeKind::Sidewalk && e.to > a)
                    .map(move |e| (a, e.to))
            })
            .collect();
        let near: Vec<(usize, usize)> = sidewalk_edges
            .iter()
            .copied()
            .filter(|&(a, b)| {
                let mid = town.walk_nodes[a].pos.lerp(town.walk_nodes[b].pos, 0.5);
                focus.iter().any(|f| f.distance(mid) < 40.0)
            })
            .collect();
        let mut attempts = 0;
        while crowd.walkers.len() < cfg.walkers && attempts < cfg.walkers * 30 {
            attempts += 1;
            let pool = if !near.is_empty() && rng.random_bool(cfg.near_ego_fraction) {
                &near
            } else {
                &sidewalk_edges
            };
            let (a, b) = pool[rng.random_range(0..pool.len())];
            let edge = edge_between(town, a, b).expect("edge exists");
            let (pa, pb) = (town.walk_nodes[a].pos, town.walk_nodes[b].pos);
            let along = rng.random_range(0.0..1.0);
            let lateral = rng.random_range(-edge.half_width..edge.half_width);
            let pos = pa.lerp(pb, along) + (pb - pa).normalized().perp() * lateral;
            let radius = rng.random_range(0.22..0.3);
            if !town.walker_may_enter(pos, || None)
                || pos.distance(keep_clear.0) < keep_clear.1 + 1.0
            {
                continue;
            }
            if crowd
                .walkers
                .iter()
                .any(|w| w.pos.distance(pos) < w.radius + radius + 0.1)
            {
                continue;
            }
            let (last_node, first) = if rng.random_bool(0.5) { (a, b) } else { (b, a) };
            let id = crowd.walkers.len() as u32;
            let mut w = Walker {
                id,
                pos,
                vel: Vec2::ZERO,
                radius,
                preferred_speed: rng.random_range(cfg.speed_mps.lo..=cfg.speed_mps.hi),
                route: vec![first],
                last_node,
                lateral_offset: rng.random_range(0.0..edge.half_width.max(0.01)),
                signal_compliant: rng.random_bool(compliance),
                crossing: None,
                next_crossing: None,
                leg: Leg::default(),
                waiting: false,
                height: rng.random_range(1.5..1.95),
                style: rng.random_range(0..64),
                gait_phase: rng.random_range(0.0..2.0 * PI),
            };
            extend_route(town, &mut w, first, rng);
            w.leg = Leg::new(town, w.last_node, first, w.lateral_offset);
            w.next_crossing = crossing_after(town, &w.route);
            crowd.walkers.push(w);
        }
        crowd.grid.rebuild(&crowd.walkers);
        crowd
    }

    /// Calls `f` for every walker whose centre lies within `range` of `p`.
    pub fn for_each_near(&self, p: Vec2, range: f64, mut f: impl FnMut(usize, &Walker)) {
        let g = &self.grid;
        if g.head.is_empty() {
            return;
        }
        let (x0, y0) = g.cell(p - Vec2::new(range, range));
        let (x1, y1) = g.cell(p + Vec2::new(range, range));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let mut i = g.head[y * g.width + x];
                while i != EMPTY {
                    let w = &self.walkers[i as usize];
                    if w.pos.distance(p) <= range {
                        f(i as usize, w);
                    }
                    i = g.next[i as usize];
                }
            }
        }
    }

    /// Moves every walker by one tick of `dt` seconds.
    pub fn tick(&mut self, around: &Surroundings, dt: f64, rng: &mut ChaCha8Rng) {
        let Surroundings { town, ego, .. } = *around;
        let mut forces = Vec::with_capacity(self.walkers.len());
        for i in 0..self.walkers.len() {
            forces.push(self.force(around, i));
        }
        for (i, (force, waiting)) in forces.into_iter().enumerate() {
            let w = &mut self.walkers[i];
            w.waiting = waiting;
            let mut vel = w.vel + force * dt;
            let cap = 1.3 * w.preferred_speed;
            if vel.norm() > cap {
                vel = vel.normalized() * cap;
            }
            let step = vel * dt;
            let mut next = w.pos + step;
            // A walker waiting at the kerb does not drift onto the crossing.
            if waiting
                && let Some(c) = waiting_crossing(w)
                && town.crossings[c].area.contains(next)
            {
                next = w.pos;
                vel = Vec2::ZERO;
            }
            // Crossing surface is for the crossing the route takes; a walker that is on some
            // other crossing's surface (having just finished its crossing leg) may leave it.
            let (leg_crossing, here) = (w.crossing, w.pos);
            let own_crossing = || leg_crossing.or_else(|| town.crossing_at(here));
            if !town.walker_may_enter(next, own_crossing) {
                // Slide along the walkway edge: keep whichever axis stays walkable.
                let xs = Vec2::new(w.pos.x + step.x, w.pos.y);
                let ys = Vec2::new(w.pos.x, w.pos.y + step.y);
                if town.walker_may_enter(xs, own_crossing) {
                    next = xs;
                    vel.y = 0.0;
                } else if town.walker_may_enter(ys, own_crossing) {
                    next = ys;
                    vel.x = 0.0;
                } else {
                    next = w.pos;
                    vel = Vec2::ZERO;
                }
            }
            let min_gap = w.radius + ego.radius + 0.02;
            let to_ego = next - ego.pos;
            if to_ego.norm() < min_gap {
                let pushed = ego.pos + to_ego.normalized() * min_gap;
                if to_ego.norm() > 1e-9
                    && town.walker_may_enter(pushed, own_crossing)
                    && w.pos.distance(ego.pos) >= min_gap
                {
                    next = pushed;
                } else {
                    next = w.pos;
                }
                vel = Vec2::ZERO;
            }
            w.gait_phase = (w.gait_phase + next.distance(w.pos) * 2.2) % (2.0 * PI);
            w.pos = next;
            w.vel = vel;
            advance_route(town, w, rng);
        }
        // Queries between ticks (contacts, safety measures, observations) see where the
        // walkers are now.
        self.grid.rebuild(&self.walkers);
    }

    /// Social force on walker `i`, and whether it is waiting at a crossing.
    fn force(&self, around: &Surroundings, i: usize) -> (Vec2, bool) {
        let Surroundings { town, cfg, ego, .. } = *around;
        let w = &self.walkers[i];
        let (edge_dir, target) = (w.leg.dir, w.leg.target);
        let waiting = self.must_wait(around, w);
        let desired = if waiting {
            Vec2::ZERO
        } else {
            (target - w.pos).normalized() * w.preferred_speed
        };
        let mut f = (desired - w.vel) * (1.0 / cfg.relaxation_s);
        let heading = if w.vel.norm() > 0.05 {
            w.vel.normalized()
        } else {
            edge_dir
        };
        let mut repel = |p: Vec2, r: f64, strength: f64| {
            let d = w.pos - p;
            let dist = d.norm().max(1e-6);
            if dist > w.radius + r + 6.0 * cfg.repulsion_range_m {
                return;
            }
            let n = d * (1.0 / dist);
            let cos_phi = -n.dot(heading);
            let aniso = ANISOTROPY + (1.0 - ANISOTROPY) * (1.0 + cos_phi) / 2.0;
            f += n * (strength * exp((w.radius + r - dist) / cfg.repulsion_range_m) * aniso);
        };
        self.for_each_near(w.pos, NEIGHBOUR_RANGE_M, |j, o| {
            if j != i {
                repel(o.pos, o.radius, cfg.repulsion_n);
            }
        });
        if w.pos.distance(ego.pos) < NEIGHBOUR_RANGE_M + 1.0 {
            repel(ego.pos + ego.vel * 0.5, ego.radius, 2.0 * cfg.repulsion_n);
        }
        let axes = [
            Vec2::new(1.0, 0.0),
            Vec2::new(-1.0, 0.0),
            Vec2::new(0.0, 1.0),
            Vec2::new(0.0, -1.0),
        ];
        for (axis, edge) in axes.into_iter().zip(town.walkway_edges(w.pos)) {
            if let Some(d) = edge {
                f -= axis * (cfg.wall_repulsion_n * exp(-(d - 0.25) / 0.2));
            }
        }
        (f, waiting)
    }

    /// A walker at the start of a crossing waits for WALK (if it complies) or for a gap in
    /// the traffic (at unsignalised crossings, and for non-compliant walkers).
    fn must_wait(&self, around: &Surroundings, w: &Walker) -> bool {
        let Surroundings {
            town,
            plan,
            traffic,
            time: t,
            ..
        } = *around;
        let Some(c) = waiting_crossing(w) else {
            return false;
        };
        let crossing = &town.crossings[c];
        if crossing.area.contains(w.pos) {
            return false;
        }
        // At the kerb: close to the crossing's surface. Walkers keep to their side of the
        // sidewalk, so the end node can be metres away; the margin covers the distance a
        // walker needs to stop (preferred speed times the relaxation time, about 0.8 m).
        if crossing.area.distance(w.pos) > 2.0 {
            return false;
        }
        if let (true, CrossingKind::Intersection { intersection, .. }) =
            (crossing.signalized, crossing.kind)
            && w.signal_compliant
        {
            let offset = plan.offset_of(&town.intersections[intersection]);
            return plan.pedestrian(crossing.road_axis, t, offset) != PedSignal::Walk;
        }
        let center = crossing.area.center();
        traffic.vehicles.iter().any(|v| {
            let rel = center - v.pos;
            let d2 = rel.norm2();
            if d2 > 60.0 * 60.0 {
                return false;
            }
            let dist = d2.sqrt();
            let closing = v.velocity().dot(rel) / dist.max(1e-9);
            closing > 1.0 && dist / closing < CROSSING_GAP_S
        })
    }
}

/// Moves to the next node when the current one is reached; picks a new destination at the
/// end of the route.
fn advance_route(town: &Town, w: &mut Walker, rng: &mut ChaCha8Rng) {
    let target = w.route[0];
    let leg = w.leg;
    let along = (w.pos - leg.from).dot(leg.dir);
    let to = leg.from + leg.dir * leg.length;
    let reached = along >= leg.length || w.pos.distance(to) < ARRIVAL_M + w.lateral_offset;
    if !reached {
        return;
    }
    w.last_node = target;
    w.route.remove(0);
    if w.route.is_empty() {
        extend_route(town, w, target, rng);
    }
    let next = w.route[0];
    w.leg = Leg::new(town, w.last_node, next, w.lateral_offset);
    w.crossing = crossing_of(town, w.last_node, next);
    w.next_crossing = crossing_after(town, &w.route);
}

fn crossing_of(town: &Town, a: usize, b: usize) -> Option<usize> {
    match edge_between(town, a, b).map(|e| e.kind) {
        Some(WalkEdgeKind::Crossing(c)) => Some(c),
        _ => None,
    }
}

/// The crossing of the leg that follows the current one (`route[0] -> route[1]`).
fn crossing_after(town: &Town, route: &[usize]) -> Option<usize> {
    (route.len() >= 2)
        .then(|| crossing_of(town, route[0], route[1]))
        .flatten()
}

/// The crossing a walker may have to wait for: the one its current leg starts with (until it
/// is half-way along that leg, i.e. on or past the crossing), else the next leg's.
fn waiting_crossing(w: &Walker) -> Option<usize> {
    let progress = (w.pos - w.leg.from).dot(w.leg.dir);
    match w.crossing {
        Some(c) if progress < w.leg.length / 2.0 => Some(c),
        Some(_) => None,
        None => w.next_crossing,
    }
}

/// Appends a route from `from` to a random destination node at least 30 m away.
fn extend_route(town: &Town, w: &mut Walker, from: usize, rng: &mut ChaCha8Rng) {
    let n = town.walk_nodes.len();
    for _ in 0..20 {
        let goal = rng.random_range(0..n);
        if town.walk_nodes[goal]
            .pos
            .distance(town.walk_nodes[from].pos)
            < 30.0
        {
            continue;
        }
        if let Some(route) = shortest_route(town, from, goal) {
            w.route.extend(route);
            return;
        }
    }
    let fallback = town.walk_nodes[from].ring_next;
    w.route.push(fallback);
}
