//! Building the streets: roads and their lanes, intersections and segments, crossings, and
//! the lanes and connectors vehicles drive on.

use super::*;

impl Builder {
    /// Inner arterials get four lanes; the ring roads keep two, so that at the ring's corners
    /// (where the only way on is a turn) every lane can make that turn.
    pub(super) fn road_lanes(&self, index: usize, last: usize) -> usize {
        match self.spec.four_lane_every {
            Some(k) if index % k == 1 && index != last => 4,
            _ => 2,
        }
    }

    pub(super) fn roads(&mut self) {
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

    pub(super) fn vroad(&self, i: usize) -> &Road {
        &self.town.roads[i]
    }

    pub(super) fn hroad(&self, j: usize) -> &Road {
        &self.town.roads[self.spec.blocks.0 + 1 + j]
    }

    pub(super) fn intersection_id(&self, i: usize, j: usize) -> usize {
        j * (self.spec.blocks.0 + 1) + i
    }

    pub(super) fn intersections_and_segments(&mut self) {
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

    pub(super) fn crossings(&mut self) {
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

    pub(super) fn lanes_and_connectors(&mut self) {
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
}
