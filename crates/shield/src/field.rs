//! The ground-plane danger field: image masks projected onto the ground with the camera's
//! intrinsics and mount, giving metric rasters in the person's frame.
//!
//! Frame: origin on the ground under the camera (the person's centre), x forward along the
//! walking direction, y to the left, z up. The projection is inverse perspective mapping
//! under a flat-ground assumption: the ray through a pixel meets the plane z = 0. It is
//! exact for ground pixels on the level the person stands on, and it breaks where the world
//! is not that plane:
//! - across a kerb: seen from a raised sidewalk, road points lie 0.15 m lower and project too
//!   near by 0.15 / 1.6 of their distance (9 %); seen from the road, sidewalk points project
//!   too far by 0.15 / 1.45 (10 %); slopes and ramps do the same;
//! - on anything standing on the ground: a body's pixels above its ground contact project
//!   behind it (a car's roof line lands metres beyond the car), so a mask becomes the body's
//!   ground contact plus a "shadow" away from the camera; only the lowest pixels of a body
//!   that touches the ground are placed right, and a body whose lowest visible part is above
//!   the ground (a car's sills) is placed too far by that part's height over the camera's;
//! - with head motion: the shield takes the mount's height and pitch as given, so an error in
//!   them (a nod of the head, the walking bob if left out) shifts every point; 1 degree of
//!   pitch moves a point 10 m away by about 1.2 m.
//!
//! The camera cannot see the ground nearer than where the bottom image row meets it (about
//! 2.6 m ahead for wayguard's head camera: 1.6 m high, 5 degrees down, 53 degree vertical
//! view). For vehicles the field continues every bottom-row pixel along the ground from where
//! its ray meets the ground back to the person: a vehicle cut off by the image's bottom edge
//! may stand anywhere in between, and a shield must assume the worst; but a vehicle that
//! stands still over the horizon cannot come to the person and is not continued, and
//! vehicles keep to the carriageway, so on ground the camera saw to be sidewalk (remembered,
//! see below) the field holds no vehicle. That assumption is the shield's: a car mounting the kerb is not
//! predicted, and a forecast of one would be ignored. People are not continued: every ray of such a fan passes the person, so a continued thing blocks every
//! move whatever its bearing; done for people it froze the classical planner on the sidewalk
//! (success 88 % -> 5 % in 20 episodes of `signalized-crossing`), while people walk at a few
//! km/h and give way to a person with a cane (the simulator's walkers never enter the
//! person's disc). A person cut off by the bottom edge is placed instead where their apparent
//! width puts them (`cut_off_people`), and so is an obstacle cut off there whose base was never
//! seen. Static hazards do not move, so what the camera saw of them is remembered
//! ([`StaticMemory`]) and carried along with the person's motion: the ground under and just
//! ahead of the person was in view a moment earlier. Static obstacles are placed only where
//! they meet visible ground (see [`DangerField::build`]); placed by plain projection, their
//! upper parts would leave phantom obstacles behind them that the person later walks into;
//! a remembered one that the bottom row now sees through (ground past where it would cut the
//! ray) is dropped.

use crate::ShieldError;
use crate::config::FieldConfig;
use crate::forecast::{DangerClass, DangerForecast, StaticMasks};
use serde::{Deserialize, Serialize};
use wayguard_core::Pose;
use wayguard_core::camera::{Camera, CameraPose, Intrinsics};
use wayguard_core::math::{PI, Vec2, Vec3, cos, sin, wrap_angle};

/// The head camera in the person's frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraMount {
    pub intrinsics: Intrinsics,
    /// Height of the optical centre above the ground the person stands on.
    pub height_m: f64,
    /// Elevation of the optical axis; negative looks down.
    pub pitch_rad: f64,
    /// Heading of the optical axis relative to the walking direction, counter-clockwise.
    pub yaw_rad: f64,
}

impl CameraMount {
    /// The mount of a simulator head camera worn by a person heading `heading` (world frame),
    /// its optical centre `height_m` above the ground the person stands on
    /// (`wayguard_datagen::future_masks::height_above_ground`).
    pub fn of_camera(camera: &Camera, height_m: f64, heading: f64) -> Self {
        Self {
            intrinsics: camera.intrinsics,
            height_m,
            pitch_rad: camera.pose.pitch,
            yaw_rad: wrap_angle(camera.pose.yaw - heading),
        }
    }
}

/// Pixel <-> ground point under the flat-ground assumption.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundProjector {
    camera: Camera,
    /// Ground points of the centres of the bottom row's first and last pixels, if that row
    /// looks down at all.
    bottom_row: Option<(Vec2, Vec2)>,
}

impl GroundProjector {
    pub fn new(mount: &CameraMount) -> Result<Self, ShieldError> {
        let k = &mount.intrinsics;
        let finite = [
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            mount.height_m,
            mount.pitch_rad,
            mount.yaw_rad,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite {
            return Err(ShieldError::Invalid(format!(
                "camera mount has a non-finite value: {mount:?}"
            )));
        }
        if !(1..=4096).contains(&k.width) || !(1..=4096).contains(&k.height) {
            return Err(ShieldError::Invalid(format!(
                "camera image must be 1..=4096 px a side, got {}x{}",
                k.width, k.height
            )));
        }
        if k.fx <= 0.0 || k.fy <= 0.0 {
            return Err(ShieldError::Invalid(format!(
                "focal lengths must be > 0 px, got fx {} fy {}",
                k.fx, k.fy
            )));
        }
        if !(0.0 < mount.height_m && mount.height_m <= 10.0) {
            return Err(ShieldError::Invalid(format!(
                "camera height must lie in (0, 10] m, got {}",
                mount.height_m
            )));
        }
        if mount.pitch_rad.abs() >= 1.5 {
            return Err(ShieldError::Invalid(format!(
                "camera pitch must lie within +-1.5 rad, got {}",
                mount.pitch_rad
            )));
        }
        let camera = Camera::new(
            CameraPose {
                position: Vec3::new(0.0, 0.0, mount.height_m),
                yaw: mount.yaw_rad,
                pitch: mount.pitch_rad,
            },
            *k,
        );
        let mut p = Self {
            camera,
            bottom_row: None,
        };
        let v = k.height as f64 - 0.5;
        p.bottom_row = p
            .pixel_to_ground(0.5, v)
            .zip(p.pixel_to_ground(k.width as f64 - 0.5, v));
        Ok(p)
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.camera.intrinsics
    }

    /// Where the ray through pixel coordinates (u, v) meets the ground, if it points down.
    pub fn pixel_to_ground(&self, u: f64, v: f64) -> Option<Vec2> {
        self.pixel_to_height(u, v, 0.0)
    }

    /// The ground point under where the ray through pixel coordinates (u, v) comes down to
    /// `z` above the ground, if it points down and `z` is below the camera.
    fn pixel_to_height(&self, u: f64, v: f64, z: f64) -> Option<Vec2> {
        let ray = self.camera.ray(u, v);
        let drop = self.camera.pose.position.z - z;
        if ray.z >= 0.0 || drop <= 0.0 {
            return None;
        }
        let t = drop / -ray.z;
        Some(Vec2::new(ray.x * t, ray.y * t))
    }

    /// Pixel coordinates of a ground point, if it is in front of the camera.
    pub fn ground_to_pixel(&self, p: Vec2) -> Option<(f64, f64)> {
        self.camera
            .project(Vec3::from_xy(p, 0.0))
            .map(|(u, v, _)| (u, v))
    }

    /// Bearing in the ground plane (counter-clockwise from the walking direction) of the ray
    /// through pixel coordinates (u, v).
    fn azimuth(&self, u: f64, v: f64) -> f64 {
        let ray = self.ray(u, v);
        ray.y.atan2(ray.x)
    }

    /// Direction of the ray through pixel coordinates (u, v), from the optical centre
    /// (`camera_height` above the point under the camera).
    pub(crate) fn ray(&self, u: f64, v: f64) -> Vec3 {
        self.camera.ray(u, v)
    }

    pub(crate) fn camera_height(&self) -> f64 {
        self.camera.pose.position.z
    }

    /// Height above the ground of the ray through pixel coordinates (u, v) where it has come
    /// `distance` along the ground from the point under the camera.
    fn ray_height(&self, u: f64, v: f64, distance: f64) -> f64 {
        let ray = self.ray(u, v);
        let along = ray.x.hypot(ray.y).max(1e-12);
        self.camera_height() + ray.z * distance / along
    }

    /// For a ground point below the image: the bottom-row column whose ground ray (from the
    /// point under the camera through the column's ground point) passes it, if the point lies
    /// nearer than that ground point.
    fn continued_column(&self, q: Vec2) -> Option<usize> {
        let (a, b) = self.bottom_row?;
        let e = b - a;
        // Solve s q = a + l e for s (along q) and l (along the row).
        let det = e.cross(q);
        if det.abs() < 1e-12 {
            return None;
        }
        let s = e.cross(a) / det;
        let l = q.cross(a) / det;
        let w = self.camera.intrinsics.width;
        let half_px = 0.5 / (w.max(2) - 1) as f64;
        if s < 1.0 || !(-half_px..=1.0 + half_px).contains(&l) {
            return None;
        }
        Some(((l * (w - 1) as f64).round().max(0.0) as usize).min(w - 1))
    }
}

/// Square cells over a rectangle of the person's frame; cell (i, j) has index j * nx + i and
/// centre (x0 + (i + 0.5) cell, y0 + (j + 0.5) cell).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub x0: f64,
    pub y0: f64,
    pub cell: f64,
    pub nx: usize,
    pub ny: usize,
}

impl Grid {
    pub fn new(cfg: &FieldConfig) -> Self {
        Self {
            x0: -cfg.back_m,
            y0: -cfg.half_width_m,
            cell: cfg.cell_m,
            nx: ((cfg.back_m + cfg.forward_m) / cfg.cell_m).ceil() as usize,
            ny: (2.0 * cfg.half_width_m / cfg.cell_m).ceil() as usize,
        }
    }

    pub fn len(&self) -> usize {
        self.nx * self.ny
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cell containing `p`, if any.
    pub fn cell_at(&self, p: Vec2) -> Option<usize> {
        let i = (p.x - self.x0) / self.cell;
        let j = (p.y - self.y0) / self.cell;
        // Truncation is the floor for the non-negative values that lie in the grid.
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny)
            .then(|| j as usize * self.nx + i as usize)
    }

    pub fn centre(&self, index: usize) -> Vec2 {
        let (i, j) = (index % self.nx, index / self.nx);
        Vec2::new(
            self.x0 + (i as f64 + 0.5) * self.cell,
            self.y0 + (j as f64 + 0.5) * self.cell,
        )
    }

    /// Calls `f` with the index of every cell whose centre lies within `r` of `c`.
    pub fn for_disc(&self, c: Vec2, r: f64, mut f: impl FnMut(usize)) {
        let span = |lo: f64, hi: f64, origin: f64, n: usize| {
            let a = ((lo - origin) / self.cell - 0.5).ceil().max(0.0);
            let b = ((hi - origin) / self.cell - 0.5)
                .floor()
                .min(n as f64 - 1.0);
            (a as usize, b)
        };
        let (i0, i1) = span(c.x - r, c.x + r, self.x0, self.nx);
        let (j0, j1) = span(c.y - r, c.y + r, self.y0, self.ny);
        if i1 < 0.0 || j1 < 0.0 {
            return;
        }
        let r2 = r * r;
        for j in j0..=j1 as usize {
            let dy = self.y0 + (j as f64 + 0.5) * self.cell - c.y;
            for i in i0..=i1 as usize {
                let dx = self.x0 + (i as f64 + 0.5) * self.cell - c.x;
                if dx * dx + dy * dy <= r2 {
                    f(j * self.nx + i);
                }
            }
        }
    }
}

/// How the camera sees a cell of the field.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Seen {
    /// The cell's centre projects into the image.
    Observed,
    /// Nearer than the nearest visible ground: vehicles are continued into it from the
    /// bottom row.
    BelowImage,
    /// Outside the view (to the side or behind): only remembered static hazards are known.
    Unseen,
}

/// What the camera saw of the static world, as points in the person's current frame, moved
/// with the person (dead reckoning): obstacle bases, and ground with whether it is walkable
/// and whether vehicles drive on it. Points keep their exact positions (no resampling, so no
/// drift from the raster); a point is dropped when the camera sees its cell's ground again
/// (what is seen now wins) or when it leaves the field, an obstacle base also when the bottom
/// row sees ground past where it stood, too low to have missed it, and once the
/// person has walked `field.obstacle_memory_m` since it was last seen: a body whose lowest
/// visible edge is above the ground by more than perception knows (`side_bottom_m`: a tree's
/// crown, anything on learned perception) is placed behind itself,
/// and such a phantom must not hold the person back for good once they walk where it seems to
/// be. The age is distance, not time, on purpose: a person held still (waiting for a car)
/// in front of a pole in the blind zone must not forget the pole because time passed.
#[derive(Clone, PartialEq, Default)]
pub struct StaticMemory {
    pub bases: Vec<RememberedBase>,
    /// Position, non-walkable and drivable probabilities of ground seen there.
    pub ground: Vec<(Vec2, f32, f32)>,
}

/// Where an obstacle was seen to meet the ground.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RememberedBase {
    /// In the person's current frame.
    pub pos: Vec2,
    /// Probability that an obstacle stands there.
    pub probability: f32,
    /// Metres the person has walked since it was last seen.
    pub walked_m: f64,
    /// How high at least the obstacle stood there: the top of the column of obstacle pixels
    /// above its base, at the base's distance (a lower bound where the column reached the
    /// image's top edge).
    pub height_m: f64,
    /// How high its outside's bottom was at most (`StaticMasks::side_bottom_m`): 0 for what
    /// stands on the ground, a parked vehicle's sills.
    pub bottom_m: f64,
}

impl std::fmt::Debug for StaticMemory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "StaticMemory {{ {} bases, {} ground points }}",
            self.bases.len(),
            self.ground.len()
        )
    }
}

impl StaticMemory {
    /// The memory seen from the person's new pose, `motion` being that pose in the old frame
    /// (a straight step: its length is the distance walked).
    pub fn moved(&self, motion: Pose) -> StaticMemory {
        let walked = motion.pos.norm();
        let (c, s) = (cos(motion.heading), sin(motion.heading));
        let to_new = |p: Vec2| {
            let d = p - motion.pos;
            Vec2::new(c * d.x + s * d.y, -s * d.x + c * d.y)
        };
        StaticMemory {
            bases: self
                .bases
                .iter()
                .map(|b| RememberedBase {
                    pos: to_new(b.pos),
                    walked_m: b.walked_m + walked,
                    ..*b
                })
                .collect(),
            ground: self
                .ground
                .iter()
                .map(|&(p, n, d)| (to_new(p), n, d))
                .collect(),
        }
    }
}

/// The metric danger field of one decision.
#[derive(Clone, Debug, PartialEq)]
pub struct DangerField {
    pub grid: Grid,
    pub steps: usize,
    pub step_s: f64,
    /// Confidence-weighted probability of a vehicle / a person, `steps x cells`.
    vehicle: Vec<f32>,
    person: Vec<f32>,
    /// The forecast's confidence at each cell's pixel, `steps x cells` (0 where unseen).
    confidence: Vec<f32>,
    obstacle: Vec<f32>,
    non_walkable: Vec<f32>,
    /// Probability that vehicles drive on each cell's ground (1 where never seen).
    drivable: Vec<f32>,
    /// Whether each cell's ground was seen, now or before.
    ground_known: Vec<bool>,
    seen: Vec<Seen>,
    /// The static hazards to remember for the next decision.
    memory: StaticMemory,
}

const NONE: u32 = u32::MAX;

/// How much taller than the bottom row's ray over it a remembered obstacle must have been seen
/// for a view of the ground past it to refute it: the height estimate's pixel and the
/// kerb (0.15 m: what stood on the road is that much lower seen from the sidewalk).
const REFUTE_MARGIN_M: f64 = 0.2;

/// Share of a vehicle's bounding box whose mask may change between steps while it still counts
/// as standing still (a learned forecast is never pixel-identical from step to step).
const STILL_TOLERANCE: f64 = 0.02;

/// For each bottom-row column at step `k`: whether the vehicle cut off there moves. The
/// vehicle is the 4-connected component of the thresholded mask that reaches the column; it
/// stands still if its bounding box (grown by a pixel) looks the same at the steps before and
/// after. A vehicle standing still cannot come to the person; only walking into it can hurt.
fn moving_bottom_columns(forecast: &dyn DangerForecast, w: usize, h: usize, k: usize) -> Vec<bool> {
    let on = |s: usize, px: usize| forecast.mask(s, DangerClass::Vehicle)[px] >= 0.5;
    let mut moving = vec![false; w];
    let mut label = vec![false; w * h];
    let mut stack = Vec::new();
    for u in 0..w {
        let start = (h - 1) * w + u;
        if !on(k, start) || label[start] {
            continue;
        }
        let (mut x0, mut x1, mut y0, mut y1) = (u, u, h - 1, h - 1);
        let mut columns = Vec::new();
        label[start] = true;
        stack.push(start);
        while let Some(px) = stack.pop() {
            let (x, y) = (px % w, px / w);
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            if y == h - 1 {
                columns.push(x);
            }
            let mut visit = |q: usize| {
                if !label[q] && on(k, q) {
                    label[q] = true;
                    stack.push(q);
                }
            };
            if x > 0 {
                visit(px - 1);
            }
            if x + 1 < w {
                visit(px + 1);
            }
            if y > 0 {
                visit(px - w);
            }
            if y + 1 < h {
                visit(px + w);
            }
        }
        let (x0, x1, y0, y1) = (
            x0.saturating_sub(1),
            (x1 + 1).min(w - 1),
            y0.saturating_sub(1),
            y1,
        );
        let area = ((x1 - x0 + 1) * (y1 - y0 + 1)) as f64;
        let changed = |s: usize| {
            let mut n = 0usize;
            for y in y0..=y1 {
                for x in x0..=x1 {
                    n += usize::from(on(s, y * w + x) != on(k, y * w + x));
                }
            }
            n as f64 > STILL_TOLERANCE * area
        };
        let neighbours = [
            k.checked_sub(1),
            (k + 1 < forecast.steps()).then_some(k + 1),
        ];
        let still = neighbours.iter().flatten().all(|&s| !changed(s))
            && neighbours.iter().any(Option::is_some);
        for x in columns {
            moving[x] = !still;
        }
    }
    moving
}

/// For each bottom-row column at step `k` whose pixel shows a person: the distance from the
/// point under the camera at which, along that column's ground ray, the person's near side
/// may begin.
///
/// A person nearer than where the bottom row meets the ground (about 2.6 m) shows only from
/// above their feet, so plain projection places them behind that line, a metre or more
/// behind where they stand. Their apparent width gives their distance instead: an upright
/// body of radius r seen across an azimuth of 2a has its axis r / sin a away and its near
/// side r / sin a - r (exact for the simulator's cylinders, as the monocular size cue is for
/// any body of known width). The run of person pixels along the bottom row is widened by half
/// a pixel each side (the silhouette's edges lie between the sampled pixel centres) and r is
/// the narrowest body assumed (`person_radius_m`), so the estimate errs near; people side by
/// side make one wider run and are placed nearer still. A run cut off by the image's side
/// edge shows only part of the body, taken to be at least half of it (its centre in view); a
/// body beside the person whose centre is out of view is not seen as near. Continuing such
/// runs to the person instead (as for vehicles) put a person into every move's footprint
/// whenever anyone stood at the bottom corners of the image, up to 2.6 m away: the shielded
/// raster policy was left standing in 72 % of its decisions (success 32 % -> 4 % in 50
/// episodes of `mixed`).
fn cut_off_people(
    forecast: &dyn DangerForecast,
    projector: &GroundProjector,
    k: usize,
    person_radius_m: f64,
) -> Vec<Option<f64>> {
    let intrinsics = projector.intrinsics();
    let (w, h) = (intrinsics.width, intrinsics.height);
    let row = &forecast.mask(k, DangerClass::Person)[(h - 1) * w..];
    let mut near = vec![None; w];
    for (columns, nearest) in bottom_runs(row, projector, person_radius_m) {
        near[columns].fill(Some(nearest));
    }
    near
}

/// The runs of bottom-row pixels at or above 0.5, each with the distance from the point under
/// the camera at which the near side of an upright body of at least `radius` seen across it
/// may begin (see [`cut_off_people`]).
fn bottom_runs(
    row: &[f32],
    projector: &GroundProjector,
    radius: f64,
) -> Vec<(std::ops::Range<usize>, f64)> {
    let (w, v) = (row.len(), projector.intrinsics().height as f64 - 0.5);
    let mut runs = Vec::new();
    let mut u = 0;
    while u < w {
        if row[u] < 0.5 {
            u += 1;
            continue;
        }
        let start = u;
        while u < w && row[u] >= 0.5 {
            u += 1;
        }
        let (left, right) = (start as f64 - 0.5, u as f64 + 0.5);
        let width = wrap_angle(projector.azimuth(left, v) - projector.azimuth(right, v)).abs();
        // A body cut off by the side edge shows part of its width; taken as at least half (its
        // centre in view), the whole run is its half width.
        let half = if start == 0 || u == w {
            width
        } else {
            0.5 * width
        };
        let axis = radius / sin(half.clamp(1e-6, PI / 2.0));
        runs.push((start..u, (axis - radius).max(0.0)));
    }
    runs
}

/// Which pixel each cell of the grid reads, and how the camera sees it: an observed pixel, and
/// for vehicles also the continued bottom-row pixel of a cell below the image.
struct CellPixels {
    observed: Vec<u32>,
    vehicle: Vec<u32>,
    seen: Vec<Seen>,
}

impl CellPixels {
    fn of(grid: &Grid, projector: &GroundProjector) -> Self {
        let k = projector.intrinsics();
        let (w, h) = (k.width, k.height);
        let n = grid.len();
        let mut px = Self {
            observed: vec![NONE; n],
            vehicle: vec![NONE; n],
            seen: vec![Seen::Unseen; n],
        };
        for c in 0..n {
            let q = grid.centre(c);
            match projector.ground_to_pixel(q) {
                Some((u, v)) if (0.0..w as f64).contains(&u) && (0.0..h as f64).contains(&v) => {
                    let p = (v as usize * w + u as usize) as u32;
                    px.observed[c] = p;
                    px.vehicle[c] = p;
                    px.seen[c] = Seen::Observed;
                }
                _ => {
                    if let Some(col) = projector.continued_column(q) {
                        px.vehicle[c] = ((h - 1) * w + col) as u32;
                        px.seen[c] = Seen::BelowImage;
                    }
                }
            }
        }
        px
    }

    /// The cells with a pixel in `of`, each with that pixel.
    fn pairs(of: &[u32]) -> Vec<(usize, usize)> {
        (0..of.len())
            .filter(|&c| of[c] != NONE)
            .map(|c| (c, of[c] as usize))
            .collect()
    }
}

/// The static layers of a field while [`DangerField::build`] fills them, step by step: what is
/// seen now first, then what is remembered, then the obstacles cut off by the bottom edge.
struct StaticLayers<'a> {
    cfg: &'a FieldConfig,
    projector: &'a GroundProjector,
    scene: &'a StaticMasks,
    grid: &'a Grid,
    px: &'a CellPixels,
    /// The image's width and height.
    w: usize,
    h: usize,
    obstacle: Vec<f32>,
    /// Whether a base is seen in each cell now.
    has_base: Vec<bool>,
    non_walkable: Vec<f32>,
    drivable: Vec<f32>,
    remembered_ground: Vec<bool>,
    memory: StaticMemory,
}

impl<'a> StaticLayers<'a> {
    fn new(
        cfg: &'a FieldConfig,
        projector: &'a GroundProjector,
        scene: &'a StaticMasks,
        grid: &'a Grid,
        px: &'a CellPixels,
    ) -> Self {
        let k = projector.intrinsics();
        let n = grid.len();
        Self {
            cfg,
            projector,
            scene,
            grid,
            px,
            w: k.width,
            h: k.height,
            obstacle: vec![0.0; n],
            has_base: vec![false; n],
            non_walkable: vec![0.0; n],
            drivable: vec![1.0; n],
            remembered_ground: vec![false; n],
            memory: StaticMemory::default(),
        }
    }

    /// The probability that pixel `px` shows ground.
    fn ground_probability(&self, px: usize) -> f32 {
        (self.scene.walkable[px] + self.scene.non_walkable[px]).min(1.0)
    }

    fn ground(&self, px: usize) -> bool {
        self.ground_probability(px) >= 0.5
    }

    /// Whether cell `c` shows ground now.
    fn shows_ground(&self, c: usize) -> bool {
        self.px.observed[c] != NONE && self.ground(self.px.observed[c] as usize)
    }

    /// Obstacles stand where they meet the ground: the lowest obstacle pixel of a column
    /// above visible ground (the base of a stixel, after Badino, Franke and Pfeiffer's
    /// "The Stixel World", 2009), with the probability that the pixel is an obstacle and
    /// the one below it ground. Its upper pixels would land behind it on the ground. A
    /// body whose outside starts above the ground (a parked car's sills) stands where the
    /// ray under its lowest pixel comes down to that height: on the ground that ray meets
    /// the ground under the body, behind its side (a car's by half a metre seen from
    /// 2.6 m, a truck's box body, 1 m up, by 1.7 times the distance), and the person
    /// walked into it: 22 of the shipped policy's 90 contacts in 100 episodes of seed 3,
    /// all with trucks; none with this rule.
    fn place_seen_bases(&mut self) {
        let (w, h, scene, projector) = (self.w, self.h, self.scene, self.projector);
        for v in 0..h - 1 {
            for u in 0..w {
                let (px, below) = (v * w + u, (v + 1) * w + u);
                let base = scene.obstacle[px] * self.ground_probability(below);
                let bottom = f64::from(scene.side_bottom_m[px]);
                if base > 0.0
                    && let Some(p) =
                        projector.pixel_to_height(u as f64 + 0.5, (v + 1) as f64, bottom)
                    && let Some(c) = self.grid.cell_at(p)
                {
                    self.obstacle[c] = self.obstacle[c].max(base);
                    self.has_base[c] = true;
                    let mut top = v;
                    while top > 0 && scene.obstacle[(top - 1) * w + u] >= 0.5 {
                        top -= 1;
                    }
                    self.memory.bases.push(RememberedBase {
                        pos: p,
                        probability: base,
                        walked_m: 0.0,
                        height_m: projector.ray_height(u as f64 + 0.5, top as f64 + 0.5, p.norm()),
                        bottom_m: bottom,
                    });
                }
            }
        }
    }

    /// Ground: what is seen now (then [`Self::keep_remembered`]: what was seen before); ground
    /// never seen may be drivable.
    fn take_seen_ground(&mut self) {
        for c in 0..self.grid.len() {
            if self.shows_ground(c) {
                let px = self.px.observed[c] as usize;
                self.non_walkable[c] = self.scene.non_walkable[px];
                self.drivable[c] = self.scene.drivable[px];
                self.memory.ground.push((
                    self.grid.centre(c),
                    self.non_walkable[c],
                    self.drivable[c],
                ));
            }
        }
    }

    /// A remembered obstacle in the blind zone that stood taller than where the bottom row's
    /// ray passes over it would cut that ray: if the bottom pixel there shows ground beyond,
    /// the ray went through empty space, and the obstacle is not there (free-space ray
    /// casting, as in occupancy grids since Elfes' "Using occupancy grids for mobile robot
    /// perception and navigation", 1989). That is how phantoms go: a body whose lowest
    /// visible edge is above the ground by more than perception knows is placed behind
    /// itself, and one placed ahead of a person who stands never aged away: the classical
    /// planner stood in front of empty sidewalk for the rest of 5 of its 50 episodes of
    /// seed 2 (parked cars' sills, before their height was known).
    /// Low things the ray passes over (a bench, a bollard near the person) stay, and so
    /// do bodies it passes under (a parked car seen through under its sills).
    fn refuted(&self, b: &RememberedBase, c: usize) -> bool {
        let (w, h, projector) = (self.w, self.h, self.projector);
        self.px.seen[c] == Seen::BelowImage
            && projector.continued_column(b.pos).is_some_and(|u| {
                let ray = projector.ray_height(u as f64 + 0.5, h as f64 - 0.5, b.pos.norm());
                let under = b.bottom_m > 0.0 && ray <= b.bottom_m + REFUTE_MARGIN_M;
                self.ground((h - 1) * w + u) && b.height_m > ray + REFUTE_MARGIN_M && !under
            })
    }

    /// The remembered hazards (already moved to the current frame) where the camera does not
    /// see now.
    fn keep_remembered(&mut self, m: &StaticMemory) {
        // A remembered base stays unless its cell's ground is seen now, a base is seen
        // there now, or the bottom row sees through it.
        for b in &m.bases {
            if b.walked_m <= self.cfg.obstacle_memory_m
                && let Some(c) = self.grid.cell_at(b.pos)
                && !(self.shows_ground(c) || self.has_base[c] || self.refuted(b, c))
            {
                self.obstacle[c] = self.obstacle[c].max(b.probability);
                self.memory.bases.push(*b);
            }
        }
        // Each ground point stands for the cell-sized patch around it; spread over the
        // cells that patch overlaps, moved points leave no holes between them.
        let half = self.grid.cell / 2.0;
        for &(p, nw, dr) in &m.ground {
            let mut kept = false;
            for corner in [(-half, -half), (-half, half), (half, -half), (half, half)] {
                if let Some(c) = self.grid.cell_at(p + Vec2::new(corner.0, corner.1))
                    && !self.shows_ground(c)
                {
                    if self.remembered_ground[c] {
                        self.non_walkable[c] = self.non_walkable[c].max(nw);
                        self.drivable[c] = self.drivable[c].max(dr);
                    } else {
                        (self.non_walkable[c], self.drivable[c]) = (nw, dr);
                        self.remembered_ground[c] = true;
                    }
                    kept = true;
                }
            }
            if kept && self.grid.cell_at(p).is_some_and(|c| !self.shows_ground(c)) {
                self.memory.ground.push((p, nw, dr));
            }
        }
    }

    /// An obstacle cut off by the bottom edge whose base the camera never saw (it came into
    /// view there as the person turned towards it) stands somewhere along its columns' rays,
    /// nearer than the ground the bottom row sees; unless known bases on those rays explain
    /// it, it is placed by its width, as a person is: the poles and trunks the shipped
    /// policy walked into after turning towards them. Known bases explain the columns from
    /// the first to the last they lie on (the base runs on between them), not the whole
    /// run: a truck's side filling the image down to its bottom edge 0.8 m ahead of a person
    /// on the road was explained away by its cab's bases, remembered 1.4 m off to the left,
    /// and the person walked into it (seed 3, episode 95). Not remembered: it is placed
    /// afresh while in view.
    fn place_cut_off_obstacles(&mut self) {
        let (w, h, projector, grid, px) = (self.w, self.h, self.projector, self.grid, self.px);
        let n = grid.len();
        let scene = self.scene;
        let row = &scene.obstacle[(h - 1) * w..];
        let runs = bottom_runs(row, projector, self.cfg.obstacle_radius_m);
        if runs.is_empty() {
            return;
        }
        let seen = &px.seen;
        let column = |c: usize| px.vehicle[c] as usize % w;
        // A known base explains the columns whose rays pass its cell.
        let mut explained = vec![false; w];
        let half = grid.cell / 2.0;
        for (c, &sight) in seen.iter().enumerate() {
            if sight == Seen::BelowImage && self.obstacle[c] >= 0.5 {
                let q = grid.centre(c);
                let corners = [(-half, -half), (-half, half), (half, -half), (half, half)]
                    .map(|(dx, dy)| projector.continued_column(q + Vec2::new(dx, dy)));
                let (lo, hi) = corners
                    .into_iter()
                    .flatten()
                    .fold((column(c), column(c)), |(lo, hi), u| (lo.min(u), hi.max(u)));
                explained[lo..=hi].fill(true);
            }
        }
        let mut near = vec![None; w];
        for (columns, nearest) in runs {
            // Out to an image edge the run reaches, the body runs on out of view, where
            // nothing says that the known bases stop (a wall beside the person).
            let first = columns.clone().find(|&u| explained[u]);
            let last = columns.clone().rev().find(|&u| explained[u]);
            let first = first.map(|f| if columns.start == 0 { 0 } else { f });
            let last = last.map(|l| if columns.end == w { w - 1 } else { l });
            let span = first.zip(last).map(|(f, l)| f..=l);
            for u in columns {
                if !span.as_ref().is_some_and(|s| s.contains(&u)) {
                    near[u] = Some(nearest);
                }
            }
        }
        for c in 0..n {
            if seen[c] == Seen::BelowImage
                && let Some(d) = near[column(c)]
                && grid.centre(c).norm() >= d
            {
                self.obstacle[c] = self.obstacle[c].max(row[column(c)]);
            }
        }
    }
}

/// The dynamic layers of a field, `steps x cells` each: confidence-weighted vehicle and person
/// probabilities and the forecast's confidence.
struct DynamicLayers {
    vehicle: Vec<f32>,
    person: Vec<f32>,
    confidence: Vec<f32>,
}

impl DynamicLayers {
    /// The forecast's masks at the cells' pixels (vehicles on ground they may drive on only),
    /// then a world model's ground-plane predictions.
    fn project(
        cfg: &FieldConfig,
        projector: &GroundProjector,
        forecast: &dyn DangerForecast,
        grid: &Grid,
        px: &CellPixels,
        drivable: &[f32],
    ) -> Self {
        let k = projector.intrinsics();
        let (w, h) = (k.width, k.height);
        let n = grid.len();
        let seen = &px.seen;
        let (vehicle_cells, observed_cells) = (
            CellPixels::pairs(&px.vehicle),
            CellPixels::pairs(&px.observed),
        );
        let steps = forecast.steps();
        let mut vehicle = vec![0.0; steps * n];
        let mut person = vec![0.0; steps * n];
        let mut confidence = vec![0.0; steps * n];
        for s in 0..steps {
            let (mv, mp) = (
                forecast.mask(s, DangerClass::Vehicle),
                forecast.mask(s, DangerClass::Person),
            );
            let conf = forecast.confidence(s);
            let base = s * n;
            let moving = moving_bottom_columns(forecast, w, h, s);
            let people = cut_off_people(forecast, projector, s, cfg.person_radius_m);
            for &(c, px) in &vehicle_cells {
                // A person cut off by the bottom edge: from where their width places them.
                if seen[c] == Seen::BelowImage
                    && people[px % w].is_some_and(|d| grid.centre(c).norm() >= d)
                {
                    person[base + c] = mp[px] * conf[px];
                    confidence[base + c] = conf[px];
                }
                if seen[c] == Seen::BelowImage && !moving[px % w] {
                    continue;
                }
                // Vehicles keep to the carriageway: on ground known to be sidewalk a vehicle
                // pixel is the projection of one further off, not a vehicle.
                vehicle[base + c] = mv[px] * conf[px] * drivable[c];
                confidence[base + c] = conf[px];
            }
            for &(c, px) in &observed_cells {
                person[base + c] = mp[px] * conf[px];
            }
        }
        // A world model's ground-plane predictions: each disc at its step, vehicles on
        // ground they may drive on only (as above).
        for g in forecast.ground() {
            let base = g.step * n;
            grid.for_disc(g.centre, g.radius_m, |c| {
                let (layer, p) = match g.class {
                    DangerClass::Vehicle => (&mut vehicle, g.probability * drivable[c]),
                    DangerClass::Person => (&mut person, g.probability),
                };
                layer[base + c] = layer[base + c].max(p);
                confidence[base + c] = confidence[base + c].max(g.probability);
            });
        }
        Self {
            vehicle,
            person,
            confidence,
        }
    }
}

impl DangerField {
    /// Projects the forecast and the static masks (already checked against the camera's
    /// image size) onto the ground; static cells the camera does not see now take the
    /// `remembered` hazards (already moved to the current frame) that lie in them.
    pub fn build(
        cfg: &FieldConfig,
        projector: &GroundProjector,
        forecast: &dyn DangerForecast,
        scene: &StaticMasks,
        remembered: Option<&StaticMemory>,
    ) -> Self {
        let grid = Grid::new(cfg);
        let px = CellPixels::of(&grid, projector);
        let mut layers = StaticLayers::new(cfg, projector, scene, &grid, &px);
        layers.place_seen_bases();
        layers.take_seen_ground();
        if let Some(m) = remembered {
            layers.keep_remembered(m);
        }
        layers.place_cut_off_obstacles();
        let dynamic =
            DynamicLayers::project(cfg, projector, forecast, &grid, &px, &layers.drivable);
        let ground_known = (0..grid.len())
            .map(|c| layers.shows_ground(c) || layers.remembered_ground[c])
            .collect();
        let StaticLayers {
            obstacle,
            non_walkable,
            drivable,
            memory,
            ..
        } = layers;
        Self {
            steps: forecast.steps(),
            step_s: forecast.step_s(),
            vehicle: dynamic.vehicle,
            person: dynamic.person,
            confidence: dynamic.confidence,
            obstacle,
            non_walkable,
            drivable,
            ground_known,
            memory,
            seen: px.seen,
            grid,
        }
    }

    /// Confidence-weighted probability of a thing of `class` at `cell` at forecast step `step`.
    pub fn dynamic(&self, step: usize, class: DangerClass, cell: usize) -> f32 {
        let i = step * self.grid.len() + cell;
        match class {
            DangerClass::Vehicle => self.vehicle[i],
            DangerClass::Person => self.person[i],
        }
    }

    pub fn confidence(&self, step: usize, cell: usize) -> f32 {
        self.confidence[step * self.grid.len() + cell]
    }

    pub fn obstacle(&self, cell: usize) -> f32 {
        self.obstacle[cell]
    }

    pub fn non_walkable(&self, cell: usize) -> f32 {
        self.non_walkable[cell]
    }

    pub fn drivable(&self, cell: usize) -> f32 {
        self.drivable[cell]
    }

    pub fn ground_known(&self, cell: usize) -> bool {
        self.ground_known[cell]
    }

    pub fn seen(&self, cell: usize) -> Seen {
        self.seen[cell]
    }

    /// The static hazards to remember for the next decision.
    pub fn static_memory(&self) -> &StaticMemory {
        &self.memory
    }

    /// The aggregate risk of Algorithm 3 in raster form: the area (m^2) predicted things are
    /// expected to cover somewhere in the field within the horizon, each cell counted with
    /// its highest confidence-weighted probability over the steps and classes.
    pub fn aggregate_m2(&self) -> f64 {
        let n = self.grid.len();
        let mut total = 0.0f64;
        for c in 0..n {
            let mut m = 0.0f32;
            for s in 0..self.steps {
                m = m.max(self.vehicle[s * n + c]).max(self.person[s * n + c]);
            }
            total += m as f64;
        }
        total * self.grid.cell * self.grid.cell
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ShieldConfig;
    use crate::forecast::{ForecastStep, OwnedForecast};
    use wayguard_core::math::PI;

    fn mount() -> CameraMount {
        CameraMount {
            intrinsics: Intrinsics::from_fov(128, 64, PI / 2.0),
            height_m: 1.6,
            pitch_rad: -5f64.to_radians(),
            yaw_rad: 0.0,
        }
    }

    #[test]
    fn pixels_and_ground_points_round_trip() {
        let p = GroundProjector::new(&mount()).unwrap();
        for &(u, v) in &[(10.5, 40.5), (64.0, 63.5), (127.5, 33.0)] {
            let g = p.pixel_to_ground(u, v).unwrap();
            let (u2, v2) = p.ground_to_pixel(g).unwrap();
            assert!((u - u2).abs() < 1e-9 && (v - v2).abs() < 1e-9);
        }
        assert!(p.pixel_to_ground(64.0, 10.0).is_none(), "above the horizon");
        // Straight ahead, the bottom row meets the ground at 1.6 / tan(5 + 26.18 deg) m
        // (the bottom pixel centre is 31.5 px below the principal point at f = 64 px).
        let expected = 1.6 / (5f64.to_radians() + (31.5f64 / 64.0).atan()).tan();
        let near = p.pixel_to_ground(64.0, 63.5).unwrap();
        assert!(
            (near.x - expected).abs() < 1e-9 && near.y.abs() < 1e-9,
            "{near:?} vs {expected}"
        );
    }

    #[test]
    fn a_remembered_obstacle_goes_when_the_bottom_row_sees_ground_where_it_would_show() {
        use crate::testkit::Scene;
        let cfg = ShieldConfig::preset("tuned").unwrap().field;
        let proj = GroundProjector::new(&mount()).unwrap();
        let empty = Scene::new(mount(), 1);
        let f = empty.forecast();
        // Seen 4 m ahead, a 2.5 m pole and a 0.5 m bollard are remembered with their heights.
        let mut seen = Scene::new(mount(), 1);
        seen.obstacle_standing_at(Vec2::new(4.1, 0.6), 0.1, 2.5);
        seen.obstacle_standing_at(Vec2::new(4.1, -0.6), 0.1, 0.5);
        let field = DangerField::build(&cfg, &proj, &f, &seen.statics(), None);
        let height_near = |y: f64| {
            let bases = &field.static_memory().bases;
            let b = bases.iter().filter(|b| (b.pos.y - y).abs() < 0.2);
            b.map(|b| b.height_m).fold(f64::NAN, f64::max)
        };
        assert!(
            (height_near(0.6) - 2.5).abs() < 0.15,
            "{}",
            height_near(0.6)
        );
        assert!(
            (height_near(-0.6) - 0.5).abs() < 0.15,
            "{}",
            height_near(-0.6)
        );
        // Walk 3.2 m towards them: both are 0.8 m ahead, below the image, where the bottom
        // row's ray passes 1.1 m above the ground.
        let walked = field.static_memory().moved(Pose {
            pos: Vec2::new(3.2, 0.0),
            heading: 0.0,
        });
        let at = |field: &DangerField, y: f64| {
            let c = field.grid.cell_at(Vec2::new(0.85, y)).unwrap();
            assert_eq!(field.seen(c), Seen::BelowImage);
            (
                field.obstacle(c),
                field.obstacle(field.grid.cell_at(Vec2::new(0.95, y)).unwrap()),
            )
        };
        // The pole is there: the bottom row shows it, and it stays remembered.
        let mut pole = Scene::new(mount(), 1);
        pole.obstacle_standing_at(Vec2::new(0.9, 0.6), 0.1, 2.5);
        let there = DangerField::build(&cfg, &proj, &f, &pole.statics(), Some(&walked));
        assert!(at(&there, 0.6).0.max(at(&there, 0.6).1) > 0.5);
        // The bottom row shows ground where the pole would cut it: it was a phantom, and goes;
        // the bollard, which the ray passes over, stays.
        let gone = DangerField::build(&cfg, &proj, &f, &empty.statics(), Some(&walked));
        assert_eq!(at(&gone, 0.6), (0.0, 0.0));
        assert!(at(&gone, -0.6).0.max(at(&gone, -0.6).1) > 0.5);
        // A truck's box body, 1 m up, seen ahead where the ray passes 1.1 m up: the ray may
        // have passed under it, so it stays; the same height from the ground up would not.
        for (bottom, stays) in [(1.0, true), (0.0, false)] {
            let mut memory = walked.clone();
            memory.bases.push(RememberedBase {
                pos: Vec2::new(0.9, 0.0),
                probability: 1.0,
                walked_m: 3.2,
                height_m: 3.2,
                bottom_m: bottom,
            });
            let field = DangerField::build(&cfg, &proj, &f, &empty.statics(), Some(&memory));
            let (a, b) = at(&field, 0.0);
            assert_eq!(a.max(b) > 0.5, stays, "bottom {bottom} m");
        }
    }

    /// A memory of obstacle bases at `points`, seen a metre of walking ago, half a metre tall.
    fn bases_known_at(points: &[Vec2]) -> StaticMemory {
        StaticMemory {
            bases: points
                .iter()
                .map(|&pos| RememberedBase {
                    pos,
                    probability: 1.0,
                    walked_m: 1.0,
                    height_m: 0.5,
                    bottom_m: 0.0,
                })
                .collect(),
            ground: Vec::new(),
        }
    }

    #[test]
    fn an_obstacle_cut_off_by_the_bottom_edge_is_placed_by_its_width_unless_a_known_base_explains_it()
     {
        use crate::testkit::Scene;
        let cfg = ShieldConfig::preset("tuned").unwrap().field;
        let proj = GroundProjector::new(&mount()).unwrap();
        let f = Scene::new(mount(), 1).forecast();
        // A sign pole (radius 0.08 m) 1.2 m ahead shows from above its base only.
        let mut scene = Scene::new(mount(), 1);
        scene.obstacle_standing_at(Vec2::new(1.2, 0.0), 0.08, 2.6);
        let statics = scene.statics();
        let cell = |field: &DangerField, x: f64| {
            let c = field.grid.cell_at(Vec2::new(x, 0.05)).unwrap();
            assert_eq!(field.seen(c), Seen::BelowImage);
            field.obstacle(c)
        };
        let fresh = DangerField::build(&cfg, &proj, &f, &statics, None);
        // Taken for a pole of 0.05 m, its width places its near side about 0.7 m away, nearer
        // than it is (1.12 m): the estimate errs near.
        assert_eq!(cell(&fresh, 0.45), 0.0);
        assert_eq!(cell(&fresh, 0.85), 1.0);
        assert_eq!(cell(&fresh, 1.15), 1.0);
        assert!(
            fresh.static_memory().bases.is_empty(),
            "placed afresh, not remembered"
        );
        // Its base seen before and remembered: that explains it, and only the base counts.
        let memory = bases_known_at(&[Vec2::new(1.12, 0.02)]);
        let known = DangerField::build(&cfg, &proj, &f, &statics, Some(&memory));
        assert_eq!(cell(&known, 0.85), 0.0);
        assert_eq!(cell(&known, 1.15), 1.0);
    }

    #[test]
    fn known_bases_explain_a_cut_off_obstacle_between_them_and_out_to_the_image_edge() {
        use crate::testkit::Scene;
        let cfg = ShieldConfig::preset("tuned").unwrap().field;
        let proj = GroundProjector::new(&mount()).unwrap();
        let f = Scene::new(mount(), 1).forecast();
        // A wide body (a truck's side seen end on, radius 0.5 m) 0.8 m ahead shows from above
        // its base only; its left edge's base is known.
        let mut scene = Scene::new(mount(), 1);
        scene.obstacle_standing_at(Vec2::new(1.3, 0.0), 0.5, 2.6);
        let statics = scene.statics();
        let left_edge = Vec2::new(1.3, 0.0) + Vec2::from_angle(100f64.to_radians()) * 0.5;
        let memory = bases_known_at(&[left_edge]);
        let known = DangerField::build(&cfg, &proj, &f, &statics, Some(&memory));
        let at = |x: f64, y: f64| known.obstacle(known.grid.cell_at(Vec2::new(x, y)).unwrap());
        assert_eq!(at(left_edge.x, left_edge.y), 1.0);
        // The rest of it, ahead and to the right, is not explained by that base.
        for (x, y) in [(0.85, -0.05), (0.85, -0.25), (1.0, -0.35)] {
            assert_eq!(at(x, y), 1.0, "({x}, {y})");
        }
        // A body beside the person, cut off by the bottom and the right edge (a wall along
        // the sidewalk), whose base is known where the camera saw it, 20 to 35 degrees to the
        // right: it runs on out of view, and the columns out to the edge are explained too.
        let mut scene = Scene::new(mount(), 1);
        let (centre, radius) = (Vec2::new(0.8, -1.2), 0.9);
        scene.obstacle_standing_at(centre, radius, 2.6);
        let statics = scene.statics();
        let seen: Vec<Vec2> = (20..=35)
            .filter_map(|deg| {
                let d = Vec2::from_angle(-f64::from(deg).to_radians());
                let along = d.dot(centre);
                let hit = along - (radius * radius - (centre.dot(centre) - along * along)).sqrt();
                hit.is_finite().then_some(d * hit)
            })
            .collect();
        let memory = bases_known_at(&seen);
        let fresh = DangerField::build(&cfg, &proj, &f, &statics, None);
        let known = DangerField::build(&cfg, &proj, &f, &statics, Some(&memory));
        let near_edge = Vec2::from_angle(-45f64.to_radians()) * 0.35;
        let c = known.grid.cell_at(near_edge).unwrap();
        assert_eq!((fresh.obstacle(c), known.obstacle(c)), (1.0, 0.0));
    }

    #[test]
    fn bad_mounts_are_errors() {
        let mut m = mount();
        m.height_m = -1.0;
        assert!(GroundProjector::new(&m).is_err());
        let mut m = mount();
        m.intrinsics.fx = f64::NAN;
        assert!(GroundProjector::new(&m).is_err());
        let mut m = mount();
        m.pitch_rad = 2.0;
        assert!(GroundProjector::new(&m).is_err());
    }

    /// The field of one person standing at `c` (radius 0.25 m, 1.7 m tall), at step 0.
    fn field_with_person_at(c: Vec2) -> DangerField {
        let mut scene = crate::testkit::Scene::new(mount(), 1);
        scene.person_standing_at(0, c, 0.25, 1.7);
        let proj = GroundProjector::new(&scene.mount).unwrap();
        let cfg = ShieldConfig::preset("tuned").unwrap().field;
        DangerField::build(&cfg, &proj, &scene.forecast(), &scene.statics(), None)
    }

    fn person_at(field: &DangerField, x: f64, y: f64) -> f32 {
        let c = field.grid.cell_at(Vec2::new(x, y)).unwrap();
        field.dynamic(0, DangerClass::Person, c)
    }

    #[test]
    fn a_person_in_the_blind_zone_stands_where_their_width_puts_them() {
        // 0.9 m ahead, the near side at 0.65 m: the image shows the body from 1.2 m up, whose
        // lowest pixels project to the bottom row's 2.6 m. From the body's width the near side
        // is placed at 0.22 / sin(a) - 0.22 (a the half width, widened by half a pixel each
        // side): about 0.54 m, nearer than the truth (0.22 is the narrowest body assumed).
        let f = field_with_person_at(Vec2::new(0.9, 0.0));
        for x in [0.57, 0.75, 1.25, 2.05] {
            assert_eq!(person_at(&f, x, 0.0), 1.0, "{x} m ahead");
        }
        for x in [0.35, 0.45] {
            assert_eq!(person_at(&f, x, 0.0), 0.0, "{x} m ahead");
        }
        // 2 m away at 30 degrees to the left: placed along its own bearing, not on the walking
        // line (a fan continued to the person would cross it).
        let c = Vec2::from_angle(30f64.to_radians()) * 2.0;
        let f = field_with_person_at(c);
        assert_eq!(person_at(&f, c.x * 0.9, c.y * 0.9), 1.0);
        for x in [0.25, 0.55, 1.05, 1.55] {
            assert_eq!(person_at(&f, x, 0.0), 0.0, "{x} m ahead");
        }
    }

    #[test]
    fn a_person_cut_off_by_the_side_edge_is_placed_from_the_half_in_view() {
        // Centred on the image's left edge (bearing 45 degrees), 0.8 m away: half the body is
        // in view, the near side placed at about 0.48 m along the edge column.
        let edge = Vec2::from_angle(44f64.to_radians());
        let f = field_with_person_at(Vec2::from_angle(45f64.to_radians()) * 0.8);
        for d in [0.65, 1.25] {
            let p = edge * d;
            assert_eq!(person_at(&f, p.x, p.y), 1.0, "{d} m along the edge column");
        }
        let p = edge * 0.25;
        assert_eq!(person_at(&f, p.x, p.y), 0.0);
        assert_eq!(person_at(&f, 1.0, 0.0), 0.0, "the walking line stays clear");
        // 2 m away at 50 degrees, its centre out of view: a sliver in the corner, not placed
        // beside the person.
        let f = field_with_person_at(Vec2::from_angle(50f64.to_radians()) * 2.0);
        for d in [0.35, 0.65, 1.05] {
            let p = edge * d;
            assert_eq!(person_at(&f, p.x, p.y), 0.0, "{d} m along the edge column");
        }
    }

    #[test]
    fn a_bottom_edge_vehicle_is_continued_to_the_person_and_obstacles_stand_on_their_base() {
        let m = mount();
        let proj = GroundProjector::new(&m).unwrap();
        let (w, h) = (128, 64);
        let block = |rows: std::ops::Range<usize>| {
            let mut img = vec![0.0f32; w * h];
            for j in rows {
                for i in 60..68 {
                    img[j * w + i] = 1.0;
                }
            }
            img
        };
        // A vehicle covering the bottom rows of the middle columns, and an obstacle standing
        // on the ground above it in the image (rows 40-51; its base, the bottom edge of row
        // 51, meets the ground 1.6 / tan(5 deg + atan(20 / 64)) = 3.89 m ahead).
        let vehicle = block(50..64);
        let obstacle = block(40..52);
        let f = OwnedForecast::new(
            w,
            h,
            0.25,
            vec![ForecastStep {
                vehicle: vehicle.clone(),
                person: vec![0.0; w * h],
                confidence: vec![1.0; w * h],
                uncertainty: 0.0,
            }],
        )
        .unwrap();
        let scene = StaticMasks {
            walkable: obstacle.iter().map(|o| 1.0 - o).collect(),
            drivable: obstacle.iter().map(|o| 1.0 - o).collect(),
            side_bottom_m: vec![0.0; w * h],
            obstacle,
            non_walkable: vec![0.0; w * h],
        };
        let cfg = ShieldConfig::preset("tuned").unwrap().field;
        let field = DangerField::build(&cfg, &proj, &f, &scene, None);
        let g = field.grid;
        let at = |x: f64, y: f64| g.cell_at(Vec2::new(x, y)).unwrap();
        let near = at(1.0, 0.0);
        assert_eq!(field.seen(near), Seen::BelowImage);
        assert_eq!(field.dynamic(0, DangerClass::Vehicle, near), 1.0);
        let ahead = at(3.0, 0.0);
        assert_eq!(field.seen(ahead), Seen::Observed);
        assert_eq!(field.dynamic(0, DangerClass::Vehicle, ahead), 1.0);
        assert_eq!(field.dynamic(0, DangerClass::Vehicle, at(1.0, 0.9)), 0.0);
        assert_eq!(field.seen(at(0.5, 3.0)), Seen::Unseen);
        assert_eq!(field.seen(at(-0.5, 0.0)), Seen::Unseen);
        assert_eq!(field.obstacle(at(3.89, 0.0)), 1.0, "the base");
        assert_eq!(field.obstacle(ahead), 0.0, "ground in front of it");
        assert_eq!(
            field.obstacle(at(4.5, 0.0)),
            0.0,
            "its upper pixels are not obstacles"
        );
        // Walk 1 m forward and turn a quarter left: the base seen 3.89 m ahead is remembered
        // 2.89 m to the right, where the camera no longer looks.
        let memory = field.static_memory().moved(Pose {
            pos: Vec2::new(1.0, 0.0),
            heading: std::f64::consts::FRAC_PI_2,
        });
        let ground = StaticMasks {
            obstacle: vec![0.0; w * h],
            walkable: vec![1.0; w * h],
            non_walkable: vec![0.0; w * h],
            drivable: vec![1.0; w * h],
            side_bottom_m: vec![0.0; w * h],
        };
        let later = DangerField::build(&cfg, &proj, &f, &ground, Some(&memory));
        assert_eq!(later.seen(at(0.0, -2.89)), Seen::Unseen);
        assert_eq!(later.obstacle(at(0.0, -2.89)), 1.0);
        assert_eq!(later.static_memory().bases.len(), memory.bases.len());
        // Standing still, however long, it is remembered; not seen again, it is forgotten
        // once the person has walked obstacle_memory_m (here sideways along its row).
        let still_pose = Pose {
            pos: Vec2::ZERO,
            heading: 0.0,
        };
        let mut waited = later.static_memory().clone();
        for _ in 0..100 {
            waited = DangerField::build(&cfg, &proj, &f, &ground, Some(&waited.moved(still_pose)))
                .static_memory()
                .clone();
        }
        assert_eq!(
            DangerField::build(&cfg, &proj, &f, &ground, Some(&waited)).obstacle(at(0.0, -2.89)),
            1.0
        );
        let step = |m: &StaticMemory, metres: f64| {
            m.moved(Pose {
                pos: Vec2::new(0.0, metres),
                heading: 0.0,
            })
        };
        let there_and_back = |metres: f64| {
            let m = step(&step(later.static_memory(), metres / 2.0), -metres / 2.0);
            DangerField::build(&cfg, &proj, &f, &ground, Some(&m)).obstacle(at(0.0, -2.89))
        };
        // It was last seen 1 m of walking ago.
        let left = cfg.obstacle_memory_m - 1.0;
        assert_eq!(there_and_back(left - 0.1), 1.0);
        let forgotten = there_and_back(left + 0.1);
        assert_eq!(forgotten, 0.0);
        // Turned back to face it, with the ground in view: what is seen now wins.
        let back = later.static_memory().moved(Pose {
            pos: Vec2::ZERO,
            heading: -std::f64::consts::FRAC_PI_2,
        });
        let again = DangerField::build(&cfg, &proj, &f, &ground, Some(&back));
        assert_eq!(again.obstacle(at(2.89, 0.0)), 0.0);
        assert!(again.static_memory().bases.is_empty());
        // Standing still in front of it, the memory does not grow.
        let mut still = field.static_memory().clone();
        for _ in 0..5 {
            still = DangerField::build(&cfg, &proj, &f, &scene, Some(&still))
                .static_memory()
                .clone();
        }
        assert_eq!(still.bases.len(), field.static_memory().bases.len());
        assert_eq!(still.ground.len(), field.static_memory().ground.len());
    }
}
