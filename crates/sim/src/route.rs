//! The ego's route: sampled over the walk graph, tracked by arc length.
//!
//! The route stands in for what a phone navigation app gives a blind traveller (turn-by-turn
//! waypoints along sidewalks and crossings); the policy sees the next waypoint and the goal,
//! and the reward measures progress along the route, so that cutting across a road outside a
//! crossing earns nothing.

use crate::crowd::{route_to, walk_distances};
use crate::geom::Path;
use crate::scenario::{CrossingRequirement, Range};
use crate::town::{CrossingKind, Town};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use wayguard_core::math::Vec2;

/// A crossing on the route, with the arc-length span it occupies.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RouteCrossing {
    pub crossing: usize,
    pub s0: f64,
    pub s1: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Route {
    pub path: Path,
    pub crossings: Vec<RouteCrossing>,
}

/// Distance ahead of the ego's projection at which the steering waypoint sits.
pub const WAYPOINT_LOOKAHEAD_M: f64 = 3.0;

impl Route {
    pub fn length(&self) -> f64 {
        self.path.length()
    }

    pub fn start(&self) -> Vec2 {
        self.path.start()
    }

    pub fn goal(&self) -> Vec2 {
        self.path.end()
    }

    fn from_points(town: &Town, mut points: Vec<Vec2>) -> Option<Self> {
        points.dedup_by(|a, b| a.distance(*b) < 1e-6);
        if points.len() < 2 {
            return None;
        }
        let path = Path::new(points);
        let mut crossings = Vec::new();
        for (cid, c) in town.crossings.iter().enumerate() {
            let ends = c.nodes.map(|n| town.walk_nodes[n].pos);
            let (sa, la) = path.project(ends[0]);
            let (sb, lb) = path.project(ends[1]);
            if la.abs() < 0.05 && lb.abs() < 0.05 && (sa - sb).abs() > 1.0 {
                let mid = path.point_at((sa + sb) / 2.0);
                if c.area.contains(mid) {
                    crossings.push(RouteCrossing {
                        crossing: cid,
                        s0: sa.min(sb),
                        s1: sa.max(sb),
                    });
                }
            }
        }
        crossings.sort_by(|a, b| a.s0.total_cmp(&b.s0));
        Some(Self { path, crossings })
    }
}

/// Points from node `start` along its sidewalk ring for `distance` metres.
fn ring_walk(town: &Town, start: usize, forward: bool, distance: f64) -> Vec<Vec2> {
    let mut points = vec![town.walk_nodes[start].pos];
    let mut left = distance;
    let mut node = start;
    while left > 0.0 {
        let n = &town.walk_nodes[node];
        let next = if forward { n.ring_next } else { n.ring_prev };
        let (a, b) = (n.pos, town.walk_nodes[next].pos);
        let len = a.distance(b);
        if len >= left {
            points.push(a.lerp(b, left / len));
            break;
        }
        points.push(b);
        left -= len;
        node = next;
    }
    points
}

/// Crossings that satisfy a requirement.
pub fn candidate_crossings(town: &Town, req: CrossingRequirement) -> Vec<usize> {
    town.crossings
        .iter()
        .enumerate()
        .filter(|(_, c)| match req {
            CrossingRequirement::Signalized => {
                c.signalized && matches!(c.kind, CrossingKind::Intersection { .. })
            }
            CrossingRequirement::Unsignalized => c.kind == CrossingKind::MidBlock,
            CrossingRequirement::Occluded => c.occludable,
            CrossingRequirement::None | CrossingRequirement::Any => true,
        })
        .map(|(i, _)| i)
        .collect()
}

/// Samples a route whose length lies in `length`, using a crossing as `req` demands.
pub fn sample_route(
    town: &Town,
    req: CrossingRequirement,
    length: Range,
    rng: &mut ChaCha8Rng,
) -> Option<Route> {
    for _ in 0..100 {
        let target = rng.random_range(length.lo..=length.hi);
        let route = match req {
            CrossingRequirement::None => {
                let inner: Vec<usize> = (0..town.rings.len())
                    .filter(|&r| !town.rings[r].outer)
                    .collect();
                let ring = &town.rings[inner[rng.random_range(0..inner.len())]];
                let start = ring.nodes[rng.random_range(0..ring.nodes.len())];
                let lead = rng.random_range(0.0..10.0);
                let forward = rng.random_bool(0.5);
                // Once round the block at most: a longer route would overlap itself.
                let perimeter = 2.0 * (ring.line.size().x + ring.line.size().y);
                if lead + target > perimeter - 1.0 {
                    continue;
                }
                let walk = Path::new(dedup(ring_walk(town, start, forward, lead + target)));
                if walk.length() < lead + target - 1e-6 {
                    continue;
                }
                Route::from_points(town, sub_path(&walk, lead, lead + target))
            }
            CrossingRequirement::Any => {
                let start = rng.random_range(0..town.walk_nodes.len());
                let (dist, prev) = walk_distances(town, start);
                let goals: Vec<usize> = (0..dist.len())
                    .filter(|&n| (length.lo..=length.hi).contains(&dist[n]))
                    .collect();
                if goals.is_empty() {
                    continue;
                }
                let goal = goals[rng.random_range(0..goals.len())];
                let Some(nodes) = route_to(&dist, &prev, goal) else {
                    continue;
                };
                let mut points = vec![town.walk_nodes[start].pos];
                points.extend(nodes.iter().map(|&n| town.walk_nodes[n].pos));
                match Route::from_points(town, points) {
                    Some(r) if (length.lo..=length.hi).contains(&r.length()) => Some(r),
                    _ => continue,
                }
            }
            _ => {
                let candidates = candidate_crossings(town, req);
                if candidates.is_empty() {
                    return None;
                }
                let c = &town.crossings[candidates[rng.random_range(0..candidates.len())]];
                let [a, b] = if rng.random_bool(0.5) {
                    c.nodes
                } else {
                    [c.nodes[1], c.nodes[0]]
                };
                let span = town.walk_nodes[a].pos.distance(town.walk_nodes[b].pos);
                let rest = target - span;
                if rest < 4.0 {
                    continue;
                }
                let before = rest * rng.random_range(0.3..0.7);
                let mut approach = ring_walk(town, a, rng.random_bool(0.5), before);
                approach.reverse();
                let leave = ring_walk(town, b, rng.random_bool(0.5), rest - before);
                approach.extend(leave);
                Route::from_points(town, dedup(approach))
            }
        };
        let Some(route) = route else { continue };
        let uses = |k: &RouteCrossing| match req {
            CrossingRequirement::None => false,
            CrossingRequirement::Any => true,
            _ => candidate_crossings(town, req).contains(&k.crossing),
        };
        let ok = match req {
            CrossingRequirement::None => route.crossings.is_empty(),
            CrossingRequirement::Any => true,
            _ => route.crossings.iter().any(uses),
        };
        let on_walkway = route
            .path
            .points()
            .iter()
            .all(|p| town.ground_at(*p).is_walkway());
        if ok && on_walkway {
            return Some(route);
        }
    }
    None
}

fn dedup(mut points: Vec<Vec2>) -> Vec<Vec2> {
    points.dedup_by(|a, b| a.distance(*b) < 1e-6);
    points
}

/// The part of `p` between arc lengths `s0` and `s1`.
fn sub_path(p: &Path, s0: f64, s1: f64) -> Vec<Vec2> {
    let mut out = vec![p.point_at(s0)];
    let mut s = 0.0;
    for w in p.points().windows(2) {
        s += w[0].distance(w[1]);
        if s > s0 && s < s1 {
            out.push(w[1]);
        }
    }
    out.push(p.point_at(s1));
    dedup(out)
}

/// Follows the ego's progress along a route.
#[derive(Clone, Debug)]
pub struct RouteTracker {
    pub route: Route,
    /// Arc length of the ego's projection.
    pub s: f64,
}

impl RouteTracker {
    pub fn new(route: Route) -> Self {
        Self { route, s: 0.0 }
    }

    /// Updates the projection, searching near the previous one so that the progress cannot
    /// jump to a distant part of the route that happens to pass close by.
    pub fn update(&mut self, p: Vec2) {
        let path = &self.route.path;
        let lo = (self.s - 5.0).max(0.0);
        let hi = (self.s + 15.0).min(path.length());
        let mut best = (f64::INFINITY, self.s);
        let steps = ((hi - lo) / 0.25).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let s = lo + (hi - lo) * k as f64 / steps as f64;
            let d = path.point_at(s).distance(p);
            if d < best.0 {
                best = (d, s);
            }
        }
        self.s = best.1;
    }

    pub fn remaining(&self) -> f64 {
        self.route.length() - self.s
    }

    pub fn waypoint(&self) -> Vec2 {
        self.route
            .path
            .point_at((self.s + WAYPOINT_LOOKAHEAD_M).min(self.route.length()))
    }

    /// The next crossing not yet left behind, with the distance to its start.
    pub fn next_crossing(&self) -> Option<(RouteCrossing, f64)> {
        self.route
            .crossings
            .iter()
            .find(|c| c.s1 > self.s)
            .map(|c| (*c, c.s0 - self.s))
    }
}
