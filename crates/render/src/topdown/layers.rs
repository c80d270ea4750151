//! The map's layers, back to front: ground, buildings and furniture, lanes, crossings,
//! signals, the route, parked and moving vehicles, walkers, the ego and the markers.

use super::*;

impl Canvas {
    // Layers, in drawing order.

    /// Writes pixels straight from the raster: one path per 0.25 m cell would be far slower.
    pub(super) fn ground(&mut self, ground: &Raster<Ground>) {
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

    pub(super) fn obstacles(&mut self, world: &World) {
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

    pub(super) fn lanes(&mut self, world: &World) {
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

    pub(super) fn crossings(&mut self, world: &World) {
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

    pub(super) fn signals(&mut self, world: &World) {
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

    pub(super) fn route(&mut self, route: &Route) {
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

    pub(super) fn parked(&mut self, world: &World) {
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

    pub(super) fn vehicles(&mut self, world: &World) {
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

    pub(super) fn walkers(&mut self, world: &World) {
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

    pub(super) fn ego(&mut self, world: &World, trail: &[Vec2]) {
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

    pub(super) fn markers(&mut self, markers: &[Marker]) {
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
}
