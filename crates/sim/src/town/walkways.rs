//! Building the walkways: the sidewalk rings and the walk graph, and the parking strips along
//! the kerbs.

use super::*;

impl Builder {
    /// Sidewalk loops, their nodes, and the crossings joining them.
    pub(super) fn rings_and_walk_graph(&mut self) {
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

    pub(super) fn parking_strips(&mut self) {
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
}
