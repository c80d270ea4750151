//! Building what stands beside the streets: the ground raster, buildings and the walls around
//! their lots, street furniture, and the rasters and grids the queries read.

use super::*;

impl Builder {
    pub(super) fn rasterize_ground(&mut self) {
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
    pub(super) fn buildings(&mut self) {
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
    pub(super) fn split(&mut self, a: f64, b: f64) -> Vec<f64> {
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

    pub(super) fn add_building(&mut self, lot: Rect) {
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
    pub(super) fn add_boundary(&mut self, lot: Rect, inner: Rect) {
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
    pub(super) fn furniture(&mut self) {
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

    pub(super) fn finish_rasters(&mut self) {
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
