//! wayguard-render: pictures of the simulated world. It owns the head camera, a CPU software
//! renderer with pixel-exact ground truth (this module, with its meshes, ground raster,
//! shading, shadows and the things it draws), and the top-down debug view ([`topdown`]). It
//! depends on `wayguard-core` (the camera model, labels, maths and text) and `wayguard-sim`
//! (the world it draws), and never changes the world: a frame is a pure function of the world,
//! the camera and the episode's look. Data writers (`wayguard-datagen`), perception training,
//! the guide and evaluation depend on it.
//!
//! One pass per frame produces RGB, Cityscapes label ids, instance ids, metric depth and the
//! list of visible instances. The ground (road, parking, crossings, sidewalks with their
//! curbs, terrain) is ray cast per pixel against the town's ground raster as a two-level
//! height field; everything standing on it is triangle meshes rasterised with a z-buffer.

pub mod mesh;
pub mod raster;
pub mod shade;
pub mod shadow;
pub mod things;
pub mod topdown;

use mesh::{Mesh, Triangle};
use raster::{Buffers, CURB_HEIGHT_M, Hit};
use serde::{Deserialize, Serialize};
use shade::Appearance;
use std::sync::Arc;
use things::LampState;
use wayguard_core::camera::{Camera, CameraPose, Intrinsics};
use wayguard_core::labels::{self, id};
use wayguard_core::math::{PI, Rect, Vec2, Vec3, sin};
use wayguard_sim::scenario::CameraConfig;
use wayguard_sim::town::{CrossingKind, Ground, ObstacleKind, Raster, Shape, Town};
use wayguard_sim::world::World;

/// Things farther than this from the camera are not drawn.
pub const DRAW_RANGE_M: f64 = 150.0;
/// Cell size of the static scene's culling grid.
const CULL_CELL_M: f64 = 16.0;

/// A thing instance seen in a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct VisibleInstance {
    /// Cityscapes instance value: label id * 1000 + k.
    pub value: u16,
    pub label: u8,
    pub pixels: u32,
    /// Inclusive pixel box: x0, y0, x1, y1.
    pub bbox: [u32; 4],
}

/// What a traffic light shows, as the dataset records it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SignalShown {
    Stop,
    Wait,
    Go,
}

impl SignalShown {
    fn of(lamp: LampState) -> Self {
        match lamp {
            LampState::Green => SignalShown::Go,
            LampState::Yellow => SignalShown::Wait,
            LampState::Red | LampState::Off => SignalShown::Stop,
        }
    }
}

/// A traffic light in view: what its vehicle and pedestrian heads show, and where its
/// traffic-light pixels are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct VisibleLight {
    pub vehicle: SignalShown,
    pub pedestrian: SignalShown,
    pub pixels: u32,
    pub bbox: [u32; 4],
}

/// Everything one render produces. Images are row-major, top row first.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderedFrame {
    pub intrinsics: Intrinsics,
    pub pose: CameraPose,
    /// RGB, 3 bytes a pixel.
    pub rgb: Vec<u8>,
    /// Cityscapes label ids.
    pub labels: Vec<u8>,
    /// Cityscapes instance values (label * 1000 + k for things, label id for stuff).
    pub instances: Vec<u16>,
    /// Depth along the optical axis, metres (infinite for sky).
    pub depth: Vec<f32>,
    pub visible: Vec<VisibleInstance>,
    pub lights: Vec<VisibleLight>,
}

impl RenderedFrame {
    /// The RGB image and the colour-coded labels side by side, as a PNG.
    pub fn preview_png(&self) -> Result<Vec<u8>, String> {
        let (w, h) = (self.width(), self.height());
        let mut pix = tiny_skia::Pixmap::new(2 * w as u32, h as u32).ok_or("empty frame")?;
        let data = pix.data_mut();
        for j in 0..h {
            for i in 0..w {
                let k = j * w + i;
                let left = 4 * (j * 2 * w + i);
                let right = left + 4 * w;
                data[left..left + 3].copy_from_slice(&self.rgb[3 * k..3 * k + 3]);
                data[left + 3] = 255;
                let c = labels::label(self.labels[k]).map_or([0, 0, 0], |l| l.color);
                data[right..right + 3].copy_from_slice(&c);
                data[right + 3] = 255;
            }
        }
        pix.encode_png().map_err(|e| e.to_string())
    }

    pub fn width(&self) -> usize {
        self.intrinsics.width
    }

    pub fn height(&self) -> usize {
        self.intrinsics.height
    }

    /// Train ids (0-18, 255 ignored) of every pixel.
    pub fn train_ids(&self) -> Vec<u8> {
        self.labels.iter().map(|&l| labels::train_id(l)).collect()
    }
}

/// Instance numbers k (the `label * 1000 + k` of Cityscapes) of the world's things: moving
/// vehicles and their riders use the vehicle id, parked vehicles 500 + their index, walkers
/// their id (validation keeps every count below 500 or 1000).
pub fn vehicle_instance(id: u32) -> u32 {
    id
}

pub fn parked_instance(index: usize) -> u32 {
    500 + index as u32
}

/// The town's static meshes (buildings, walls, fences, furniture), bucketed for culling, and a
/// paint raster for lane lines, stop lines and zebra stripes.
pub struct StaticScene {
    mesh: Mesh,
    cells: Vec<Vec<u32>>,
    origin: Vec2,
    width: usize,
    height: usize,
    /// 0 no paint, 1 white paint.
    pub paint: Raster<u8>,
    /// Traffic-light poles: position, the crossing they belong to, head yaw.
    lights: Vec<(Vec2, usize, f64)>,
    /// `mesh.surfaces` with the street lights' lamps lit, for night.
    night_surfaces: Vec<mesh::Surface>,
}

fn base_z(town: &Town, p: Vec2) -> f64 {
    if town.ground_at(p).is_raised() {
        CURB_HEIGHT_M
    } else {
        0.0
    }
}

impl StaticScene {
    pub fn new(town: &Town) -> Self {
        let mut mesh = Mesh::default();
        let mut lights = Vec::new();
        let mut night = Vec::new();
        for o in &town.obstacles {
            let center = match o.shape {
                Shape::Disc { center, .. } => center,
                Shape::Box(b) => b.center,
            };
            if o.kind == ObstacleKind::TrafficLightPole {
                if let Some((crossing, yaw)) = light_for_pole(town, center) {
                    lights.push((center, crossing, yaw));
                }
                continue;
            }
            let first = mesh.surfaces.len();
            things::obstacle(&mut mesh, o, base_z(town, center));
            if o.kind == ObstacleKind::StreetLight {
                // The same surfaces in the same order, with the lamp lit.
                let mut lit = Mesh::default();
                things::street_light(&mut lit, center, o.height, base_z(town, center), true);
                night.extend((first..).zip(lit.surfaces));
            }
        }
        let mut night_surfaces = mesh.surfaces.clone();
        for (k, s) in night {
            night_surfaces[k] = s;
        }
        let b = town.bounds;
        let width = (b.size().x / CULL_CELL_M).ceil() as usize + 1;
        let height = (b.size().y / CULL_CELL_M).ceil() as usize + 1;
        let mut cells = vec![Vec::new(); width * height];
        for (i, t) in mesh.triangles.iter().enumerate() {
            let c = (t.v[0] + t.v[1] + t.v[2]) * (1.0 / 3.0);
            let cx = (((c.x - b.min.x) / CULL_CELL_M) as usize).min(width - 1);
            let cy = (((c.y - b.min.y) / CULL_CELL_M) as usize).min(height - 1);
            cells[cy * width + cx].push(i as u32);
        }
        Self {
            mesh,
            cells,
            origin: b.min,
            width,
            height,
            paint: paint_raster(town),
            lights,
            night_surfaces,
        }
    }

    /// Triangles in cells that may be seen: within range and not behind the camera.
    fn visible_triangles<'a>(
        &'a self,
        cam: &'a Camera,
    ) -> impl Iterator<Item = (u32, &'a Triangle)> + 'a {
        let eye = cam.pose.position.xy();
        let fwd = Vec2::new(cam.forward.x, cam.forward.y).normalized();
        let reach = (DRAW_RANGE_M / CULL_CELL_M).ceil() as isize;
        let cx = ((eye.x - self.origin.x) / CULL_CELL_M) as isize;
        let cy = ((eye.y - self.origin.y) / CULL_CELL_M) as isize;
        let cell_radius = CULL_CELL_M * std::f64::consts::FRAC_1_SQRT_2;
        (cy - reach..=cy + reach)
            .flat_map(move |y| (cx - reach..=cx + reach).map(move |x| (x, y)))
            .filter(move |&(x, y)| {
                x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height
            })
            .filter(move |&(x, y)| {
                let centre = self.origin
                    + Vec2::new(
                        (x as f64 + 0.5) * CULL_CELL_M,
                        (y as f64 + 0.5) * CULL_CELL_M,
                    );
                let rel = centre - eye;
                rel.norm() < DRAW_RANGE_M + cell_radius && rel.dot(fwd) > -cell_radius - 1.0
            })
            .flat_map(move |(x, y)| self.cells[y as usize * self.width + x as usize].iter())
            .map(move |&i| (i, &self.mesh.triangles[i as usize]))
    }
}

/// The crossing a traffic-light pole serves and the yaw its vehicle head faces (away from the
/// intersection, towards approaching traffic).
fn light_for_pole(town: &Town, p: Vec2) -> Option<(usize, f64)> {
    let (best, _) = town
        .crossings
        .iter()
        .enumerate()
        .filter(|(_, c)| c.signalized)
        .map(|(i, c)| (i, c.area.distance(p)))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let c = &town.crossings[best];
    let CrossingKind::Intersection { intersection, .. } = c.kind else {
        return None;
    };
    let away = c.area.center() - town.intersections[intersection].center;
    let yaw = match c.road_axis {
        wayguard_sim::town::Axis::Vertical => {
            if away.y > 0.0 {
                PI / 2.0
            } else {
                -PI / 2.0
            }
        }
        wayguard_sim::town::Axis::Horizontal => {
            if away.x > 0.0 {
                0.0
            } else {
                PI
            }
        }
    };
    Some((best, yaw))
}

/// Lane lines (dashed centre lines and lane dividers), stop lines and zebra stripes, 0.25 m
/// cells (the ground raster's), painted white.
fn paint_raster(town: &Town) -> Raster<u8> {
    let g = &town.ground;
    let bounds = Rect::new(
        g.origin.x,
        g.origin.y,
        g.origin.x + g.width as f64 * g.cell,
        g.origin.y + g.height as f64 * g.cell,
    );
    let mut paint = Raster::new(bounds, g.cell, 0u8);
    const LINE_M: f64 = 0.15;
    const DASH_M: f64 = 3.0;
    for lane in &town.lanes {
        let seg = &town.segments[lane.segment];
        let road = &town.roads[seg.road];
        let (a, b) = (lane.path.start(), lane.path.end());
        let dir = (b - a).normalized();
        let left = dir.perp();
        // The lane's left edge: the centre line for the inner lane, a divider otherwise.
        let edge = LANE_HALF;
        let len = a.distance(b);
        let dashed = road.lanes == 2 || lane.index + 1 < road.lanes / 2;
        let mut s = 0.0;
        while s < lane.stop_s {
            let on = !dashed || (s / DASH_M) as i64 % 2 == 0;
            if on {
                let p = a + dir * s + left * edge;
                paint.fill_rect(
                    Rect::new(p.x - LINE_M, p.y - LINE_M, p.x + LINE_M, p.y + LINE_M),
                    1,
                );
            }
            s += g.cell * 0.5;
        }
        let stop = a + dir * lane.stop_s.min(len);
        let half = left * LANE_HALF;
        let (p0, p1) = (stop - half, stop + half);
        let r = Rect::new(
            p0.x.min(p1.x) - 0.2,
            p0.y.min(p1.y) - 0.2,
            p0.x.max(p1.x) + 0.2,
            p0.y.max(p1.y) + 0.2,
        );
        paint.fill_rect(r, 1);
    }
    for c in &town.crossings {
        let a = c.area;
        paint.fill_where(a, 1, |p| {
            let along = match c.road_axis {
                wayguard_sim::town::Axis::Vertical => p.x - a.min.x,
                wayguard_sim::town::Axis::Horizontal => p.y - a.min.y,
            };
            (along / 0.5) as i64 % 2 == 0
        });
    }
    paint
}

const LANE_HALF: f64 = wayguard_sim::town::LANE_WIDTH / 2.0;

/// One renderer per town, built the first time a town is asked for (a `mixed` scenario
/// switches towns between episodes; building a town's static scene is not free).
#[derive(Default)]
pub struct RendererCache {
    renderers: Vec<Renderer>,
}

impl RendererCache {
    pub fn get(&mut self, town: &Arc<Town>) -> &Renderer {
        let i = match self
            .renderers
            .iter()
            .position(|r| Arc::ptr_eq(&r.town, town))
        {
            Some(i) => i,
            None => {
                self.renderers.push(Renderer::new(Arc::clone(town)));
                self.renderers.len() - 1
            }
        };
        &self.renderers[i]
    }
}

/// Grows an inclusive pixel box to contain (x, y).
fn grow_bbox(b: &mut [u32; 4], x: u32, y: u32) {
    *b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
}

/// Renders frames of one town.
pub struct Renderer {
    pub town: Arc<Town>,
    pub scene: StaticScene,
    /// The static scene's sun shadow maps, cached by sun and map centre.
    shadows: shadow::ShadowCache,
    /// The lamps of the town's street lights.
    street_lamps: Vec<shade::PointLight>,
}

impl Renderer {
    pub fn new(town: Arc<Town>) -> Self {
        let scene = StaticScene::new(&town);
        let shadows = shadow::ShadowCache::new(&scene);
        let street_lamps = shade::street_lamps(&town);
        Self {
            town,
            scene,
            shadows,
            street_lamps,
        }
    }

    /// The ego's head camera in `world`.
    pub fn camera(world: &World, cfg: &CameraConfig) -> Camera {
        let step_length = 0.7;
        let bob = cfg.bob_m * sin(2.0 * PI * world.ego_odometer / step_length);
        let pose = CameraPose {
            position: Vec3::from_xy(
                world.ego.pos,
                cfg.height_m + bob + base_z(&world.town, world.ego.pos),
            ),
            yaw: world.ego.heading,
            pitch: cfg.pitch_deg.to_radians(),
        };
        Camera::new(
            pose,
            Intrinsics::from_fov(cfg.width, cfg.height, cfg.hfov_deg.to_radians()),
        )
    }

    /// Meshes of everything that moves or changes: vehicles, parked vehicles, walkers and the
    /// traffic lights' lamps, within drawing range.
    fn dynamic_mesh(&self, world: &World, eye: Vec2, lamps_on: bool) -> (Mesh, Vec<LightDraw>) {
        let mut mesh = Mesh::default();
        let mut lights = Vec::new();
        let near = |p: Vec2| p.distance(eye) < DRAW_RANGE_M;
        for v in world.traffic.vehicles.iter().filter(|v| near(v.pos)) {
            let k = vehicle_instance(v.id);
            let rider = matches!(
                v.kind,
                wayguard_sim::traffic::VehicleKind::Motorcycle
                    | wayguard_sim::traffic::VehicleKind::Bicycle
            )
            .then_some(k);
            things::vehicle(
                &mut mesh, v.kind, v.pos, v.heading, v.style, k, rider, v.s, lamps_on,
            );
        }
        for (i, p) in world
            .traffic
            .parked
            .iter()
            .enumerate()
            .filter(|(_, p)| near(p.footprint.center))
        {
            things::parked(&mut mesh, p, parked_instance(i));
        }
        for w in world.crowd.walkers.iter().filter(|w| near(w.pos)) {
            let heading = if w.vel.norm() > 0.05 {
                w.vel.angle()
            } else {
                w.leg.dir.angle()
            };
            things::person(
                &mut mesh,
                w.pos,
                heading,
                w.height,
                w.radius,
                w.gait_phase,
                w.style,
                base_z(&self.town, w.pos),
                w.id,
            );
        }
        for &(pos, crossing, yaw) in self
            .scene
            .lights
            .iter()
            .filter(|l| near(l.0) && l.0.distance(eye) < 80.0)
        {
            let c = &self.town.crossings[crossing];
            let CrossingKind::Intersection { intersection, .. } = c.kind else {
                continue;
            };
            let offset = world.plan.offset_of(&self.town.intersections[intersection]);
            let vehicle = match world.plan.vehicle(c.road_axis, world.time, offset) {
                wayguard_sim::signals::VehicleSignal::Green => LampState::Green,
                wayguard_sim::signals::VehicleSignal::Yellow => LampState::Yellow,
                wayguard_sim::signals::VehicleSignal::Red => LampState::Red,
            };
            let ped = match world.crossing_signal(crossing) {
                Some(wayguard_sim::signals::PedSignal::Walk) => LampState::Green,
                _ => LampState::Red,
            };
            let across = match c.road_axis {
                wayguard_sim::town::Axis::Vertical => {
                    if (c.area.center() - pos).x > 0.0 {
                        PI
                    } else {
                        0.0
                    }
                }
                wayguard_sim::town::Axis::Horizontal => {
                    if (c.area.center() - pos).y > 0.0 {
                        -PI / 2.0
                    } else {
                        PI / 2.0
                    }
                }
            };
            let first = mesh.triangles.len() as u32;
            things::traffic_light(
                &mut mesh,
                pos,
                base_z(&self.town, pos),
                yaw,
                Some(vehicle),
                Some((across, ped)),
            );
            lights.push(LightDraw {
                triangles: first..mesh.triangles.len() as u32,
                vehicle,
                pedestrian: ped,
            });
        }
        (mesh, lights)
    }

    /// Renders the ego's view of `world` with the episode's `appearance`.
    pub fn render(
        &self,
        world: &World,
        cfg: &CameraConfig,
        appearance: &Appearance,
    ) -> RenderedFrame {
        let cam = Self::camera(world, cfg);
        let (w, h) = (cfg.width, cfg.height);
        let mut buf = Buffers::new(w, h);
        buf.cast_ground(&cam, &self.town);
        for (i, t) in self.scene.visible_triangles(&cam) {
            buf.triangle(&cam, t, Hit::Triangle { mesh: 0, index: i });
        }
        let lamps_on = appearance.lamps_on();
        let (dynamic, light_draws) = self.dynamic_mesh(world, cam.pose.position.xy(), lamps_on);
        let mut lights: Vec<VisibleLight> = light_draws
            .iter()
            .map(|d| VisibleLight {
                vehicle: SignalShown::of(d.vehicle),
                pedestrian: SignalShown::of(d.pedestrian),
                pixels: 0,
                bbox: [u32::MAX, u32::MAX, 0, 0],
            })
            .collect();
        for (i, t) in dynamic.triangles.iter().enumerate() {
            buf.triangle(
                &cam,
                t,
                Hit::Triangle {
                    mesh: 1,
                    index: i as u32,
                },
            );
        }
        // Sun shadows from the static scene (cached) and everything that moves.
        let shadow = if appearance.casts_shadows() {
            self.shadows
                .frame_map(&self.scene, appearance.sun, &cam, &dynamic.triangles)
        } else {
            None
        };
        // At night: street lights and the headlights of vehicles in range.
        let mut point_lights = Vec::new();
        if lamps_on {
            point_lights.extend_from_slice(&self.street_lamps);
            let eye = cam.pose.position.xy();
            for v in &world.traffic.vehicles {
                if v.pos.distance(eye) < DRAW_RANGE_M {
                    shade::vehicle_lamps(&mut point_lights, v.kind, v.pos, v.heading);
                }
            }
        }
        let shader = appearance.shader(shadow.as_ref(), &point_lights, &cam, world.time.to_bits());
        let meshes = [&self.scene.mesh, &dynamic];
        let surfaces = [
            if lamps_on {
                &self.scene.night_surfaces
            } else {
                &self.scene.mesh.surfaces
            },
            &dynamic.surfaces,
        ];
        let mut labels_img = vec![0u8; w * h];
        let mut instances = vec![0u16; w * h];
        let mut rgb = vec![0u8; 3 * w * h];
        for j in 0..h {
            for i in 0..w {
                let k = j * w + i;
                let depth = buf.depth[k] as f64;
                let ray = cam.ray(i as f64 + 0.5, j as f64 + 0.5);
                let (label, instance, color) = match buf.hit[k] {
                    Hit::Sky => (id::SKY, id::SKY as u16, shader.sky(ray)),
                    Hit::Ground(g) | Hit::Curb(g) => {
                        let p = cam.pose.position + ray * depth;
                        let curb = matches!(buf.hit[k], Hit::Curb(_));
                        let label = if curb { id::SIDEWALK } else { ground_label(g) };
                        let painted =
                            !curb && !g.is_raised() && self.scene.paint.get(p.xy()) == Some(1);
                        (
                            label,
                            label as u16,
                            shader.ground(g, curb, painted, p, ray, depth),
                        )
                    }
                    Hit::Triangle { mesh, index } => {
                        let m = meshes[mesh as usize];
                        let t = &m.triangles[index as usize];
                        let s = &surfaces[mesh as usize][t.surface as usize];
                        let p = cam.pose.position + ray * depth;
                        let value = labels::instance_value(s.label, s.instance) as u16;
                        if mesh == 1
                            && s.label == id::TRAFFIC_LIGHT
                            && let Some(n) = light_draws
                                .iter()
                                .position(|d| d.triangles.contains(&index))
                        {
                            let l = &mut lights[n];
                            let (x, y) = (i as u32, j as u32);
                            l.pixels += 1;
                            grow_bbox(&mut l.bbox, x, y);
                        }
                        (s.label, value, shader.surface(s, t, p, ray, depth))
                    }
                };
                labels_img[k] = label;
                instances[k] = instance;
                let c = shader.finish(color, i, j);
                rgb[3 * k..3 * k + 3].copy_from_slice(&c);
            }
        }
        let visible = visible_instances(&instances, w);
        lights.retain(|l| l.pixels > 0);
        RenderedFrame {
            intrinsics: cam.intrinsics,
            pose: cam.pose,
            rgb,
            labels: labels_img,
            instances,
            depth: buf.depth,
            visible,
            lights,
        }
    }
}

/// The triangles of one traffic light in the dynamic mesh and the states it shows.
struct LightDraw {
    triangles: std::ops::Range<u32>,
    vehicle: LampState,
    pedestrian: LampState,
}

pub fn ground_label(g: Ground) -> u8 {
    match g {
        Ground::Road | Ground::Crossing => id::ROAD,
        Ground::Parking => id::PARKING,
        Ground::Sidewalk => id::SIDEWALK,
        Ground::Terrain => id::TERRAIN,
        Ground::Building => id::BUILDING,
    }
}

/// Pixel counts and boxes of the thing instances in an instance image.
pub fn visible_instances(instances: &[u16], width: usize) -> Vec<VisibleInstance> {
    let mut found: std::collections::BTreeMap<u16, VisibleInstance> =
        std::collections::BTreeMap::new();
    for (k, &v) in instances.iter().enumerate() {
        if v < 1000 {
            continue;
        }
        let (x, y) = ((k % width) as u32, (k / width) as u32);
        let e = found.entry(v).or_insert(VisibleInstance {
            value: v,
            label: (v / 1000) as u8,
            pixels: 0,
            bbox: [x, y, x, y],
        });
        e.pixels += 1;
        grow_bbox(&mut e.bbox, x, y);
    }
    found.into_values().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_sim::episode::Env;
    use wayguard_sim::policy::{EgoPolicy, HeuristicPolicy};
    use wayguard_sim::scenario::Scenario;

    #[test]
    fn a_box_lands_where_the_intrinsics_say_at_the_analytic_depth() {
        let pose = CameraPose {
            position: Vec3::new(0.0, 0.0, 1.6),
            yaw: 0.0,
            pitch: 0.0,
        };
        let cam = Camera::new(pose, Intrinsics::from_fov(256, 130, PI / 2.0));
        let mut mesh = Mesh::default();
        let s = mesh.add_surface(mesh::Surface {
            label: id::CAR,
            instance: Some(3),
            material: mesh::Material::plain([0.5, 0.5, 0.5]),
        });
        // A 1 m cube centred 10 m ahead at eye height: its front face is at depth 9.5 and
        // spans fx * 0.5 / 9.5 = 13.47 px either side of the principal point.
        mesh.cuboid(Vec3::new(10.0, 0.0, 1.6), Vec3::new(0.5, 0.5, 0.5), 0.0, s);
        let mut buf = Buffers::new(256, 130);
        for (i, t) in mesh.triangles.iter().enumerate() {
            buf.triangle(
                &cam,
                t,
                Hit::Triangle {
                    mesh: 0,
                    index: i as u32,
                },
            );
        }
        let half = 128.0 * 0.5 / 9.5;
        for j in 0..130 {
            for i in 0..256 {
                let (u, v) = (i as f64 + 0.5, j as f64 + 0.5);
                let inside = (u - 128.0).abs() < half - 0.01 && (v - 65.0).abs() < half - 0.01;
                let outside = (u - 128.0).abs() > half + 0.01 || (v - 65.0).abs() > half + 0.01;
                let k = j * 256 + i;
                if inside {
                    assert!(
                        (buf.depth[k] - 9.5).abs() < 1e-4,
                        "pixel ({i},{j}) depth {}",
                        buf.depth[k]
                    );
                } else if outside {
                    assert_eq!(buf.hit[k], Hit::Sky, "pixel ({i},{j}) should miss the box");
                }
            }
        }
    }

    fn frames(scenario: &str, seed: u64, every: usize, count: usize) -> Vec<RenderedFrame> {
        let sc = Scenario::load(scenario, None).unwrap();
        let cfg = CameraConfig {
            width: 128,
            height: 64,
            ..sc.variants[0].camera.clone()
        };
        let mut env = Env::new(sc).unwrap();
        let mut obs = env.reset(seed).unwrap();
        let renderer = Renderer::new(Arc::clone(env.town()));
        let appearance = Appearance::draw(seed);
        let mut policy = HeuristicPolicy::new(env.world().unwrap().ego_params);
        let mut out = Vec::new();
        for k in 0..count * every {
            if k % every == 0 {
                out.push(renderer.render(env.world().unwrap(), &cfg, &appearance));
            }
            let r = env.step(policy.act(&obs, env.town()));
            obs = r.obs;
            if r.terminated || r.truncated {
                obs = env.reset(seed + k as u64 + 1).unwrap();
            }
        }
        out
    }

    #[test]
    fn every_pixel_is_labelled_consistently() {
        let mut things_seen = 0;
        for f in frames("signalized-crossing", 5, 15, 8) {
            let n = f.width() * f.height();
            assert_eq!(f.labels.len(), n);
            let mut counts = std::collections::BTreeMap::new();
            for k in 0..n {
                let (l, v) = (f.labels[k], f.instances[k]);
                assert!(
                    labels::label(l).is_some_and(|x| x.id != id::UNLABELED),
                    "pixel {k}: label {l}"
                );
                assert_eq!(
                    labels::label_of_instance_value(v as u32),
                    l as u32,
                    "pixel {k}: instance {v} vs label {l}"
                );
                if v >= 1000 {
                    assert!(labels::label(l).unwrap().has_instances);
                    *counts.entry(v).or_insert(0u32) += 1;
                }
                assert_eq!(
                    l == id::SKY,
                    f.depth[k].is_infinite(),
                    "pixel {k}: sky exactly where nothing is hit"
                );
            }
            let listed: std::collections::BTreeMap<u16, u32> =
                f.visible.iter().map(|v| (v.value, v.pixels)).collect();
            assert_eq!(listed, counts);
            things_seen += f.visible.len();
        }
        assert!(things_seen > 0, "some vehicles or people should be in view");
    }

    #[test]
    fn rendering_is_deterministic() {
        let a = frames("crowded-sidewalk", 2, 10, 3);
        let b = frames("crowded-sidewalk", 2, 10, 3);
        assert_eq!(a, b);
    }
}
