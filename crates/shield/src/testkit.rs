//! Hand-made scenes for the tests: things painted into masks where their ground points are.

use crate::config::ShieldConfig;
use crate::decide::{Decision, DecisionInput, ShieldState, decide};
use crate::field::{CameraMount, GroundProjector};
use crate::forecast::{ForecastStep, OwnedForecast, StaticMasks};
use wayguard_core::EgoParams;
use wayguard_core::camera::Intrinsics;
use wayguard_core::math::{PI, Vec2, Vec3};
use wayguard_datagen::future_masks::{Body, entry_depth};

/// wayguard's head camera at the forecast resolution, or a smaller one.
pub fn mount(width: usize, height: usize, pitch_deg: f64) -> CameraMount {
    CameraMount {
        intrinsics: Intrinsics::from_fov(width, height, PI / 2.0),
        height_m: 1.6,
        pitch_rad: pitch_deg.to_radians(),
        yaw_rad: 0.0,
    }
}

/// The simulator's default ego.
pub fn ego() -> EgoParams {
    EgoParams {
        radius: 0.3,
        walk_speed: 1.4,
        turn: 20f64.to_radians(),
        turn_speed_fraction: 0.5,
        decision_s: 0.25,
    }
}

/// The shield's input for a scene's masks, without odometry or a sampling draw.
pub fn decision_input<'a>(
    scene: &Scene,
    forecast: &'a OwnedForecast,
    statics: &'a StaticMasks,
    logits: [f64; 4],
) -> DecisionInput<'a> {
    DecisionInput {
        logits,
        forecast,
        scene: statics,
        camera: scene.mount,
        ego: ego(),
        uniform: None,
        motion: None,
        pedestrian_signal: None,
    }
}

/// The shield's decision on a scene, without odometry or a sampling draw.
pub fn decide_scene(
    config: &ShieldConfig,
    state: &ShieldState,
    scene: &Scene,
    logits: [f64; 4],
) -> (Decision, ShieldState) {
    let (forecast, statics) = (scene.forecast(), scene.statics());
    decide(
        config,
        state,
        &decision_input(scene, &forecast, &statics, logits),
    )
    .unwrap()
}

pub struct Scene {
    pub mount: CameraMount,
    projector: GroundProjector,
    pub vehicle: Vec<Vec<f32>>,
    pub person: Vec<Vec<f32>>,
    pub confidence: Vec<Vec<f32>>,
    pub obstacle: Vec<f32>,
    pub walkable: Vec<f32>,
    pub non_walkable: Vec<f32>,
    /// 1 by default: the ground is a crossing unless a test says otherwise.
    pub drivable: Vec<f32>,
    pub side_bottom_m: Vec<f32>,
}

impl Scene {
    pub fn new(mount: CameraMount, steps: usize) -> Self {
        let n = mount.intrinsics.width * mount.intrinsics.height;
        Self {
            projector: GroundProjector::new(&mount).unwrap(),
            mount,
            vehicle: vec![vec![0.0; n]; steps],
            person: vec![vec![0.0; n]; steps],
            confidence: vec![vec![1.0; n]; steps],
            obstacle: vec![0.0; n],
            walkable: vec![1.0; n],
            non_walkable: vec![0.0; n],
            drivable: vec![1.0; n],
            side_bottom_m: vec![0.0; n],
        }
    }

    fn width(&self) -> usize {
        self.mount.intrinsics.width
    }

    /// Sets `value` (keeping the larger) at every pixel whose ground point lies within `r` of
    /// `c` (person's frame).
    pub fn paint_ground(
        projector: &GroundProjector,
        image: &mut [f32],
        w: usize,
        c: Vec2,
        r: f64,
        value: f32,
    ) {
        for (k, px) in image.iter_mut().enumerate() {
            let (i, j) = (k % w, k / w);
            if let Some(g) = projector.pixel_to_ground(i as f64 + 0.5, j as f64 + 0.5)
                && g.distance(c) <= r
            {
                *px = px.max(value);
            }
        }
    }

    pub fn vehicle_at(&mut self, step: usize, c: Vec2, r: f64, value: f32) {
        let w = self.width();
        Self::paint_ground(&self.projector, &mut self.vehicle[step], w, c, r, value);
    }

    pub fn person_at(&mut self, step: usize, c: Vec2, r: f64, value: f32) {
        let w = self.width();
        Self::paint_ground(&self.projector, &mut self.person[step], w, c, r, value);
    }

    /// A person as the simulator draws a walker: an upright cylinder of radius `r` and height
    /// `height` standing at `c` (unlike `person_at`, which paints its ground disc, this one
    /// shows the body, cut off by the image edges when near).
    pub fn person_standing_at(&mut self, step: usize, c: Vec2, r: f64, height: f64) {
        let w = self.width();
        Self::cast_cylinder(&self.projector, &mut self.person[step], w, c, r, height);
    }

    /// A pole, a bollard or a tree trunk: an upright cylinder, standing on ground.
    pub fn obstacle_standing_at(&mut self, c: Vec2, r: f64, height: f64) {
        let w = self.width();
        Self::cast_cylinder(&self.projector, &mut self.obstacle, w, c, r, height);
        self.settle_ground();
    }

    /// Sets 1 at every pixel whose centre's ray meets an upright cylinder of radius `r` and
    /// height `height` standing at `c`.
    fn cast_cylinder(
        projector: &GroundProjector,
        image: &mut [f32],
        w: usize,
        c: Vec2,
        r: f64,
        height: f64,
    ) {
        let body = Body::Cylinder {
            center: c,
            radius: r,
        };
        for k in Self::hits(projector, image.len(), w, body, 0.0, height) {
            image[k] = 1.0;
        }
    }

    /// The pixels whose centre's ray meets `body` between heights `z0` and `z1` (the
    /// simulator's own ray cast of bodies, `wayguard_datagen::future_masks::entry_depth`).
    fn hits(
        projector: &GroundProjector,
        n: usize,
        w: usize,
        body: Body,
        z0: f64,
        z1: f64,
    ) -> Vec<usize> {
        let camera = Vec3::new(0.0, 0.0, projector.camera_height());
        (0..n)
            .filter(|k| {
                let d = projector.ray((k % w) as f64 + 0.5, (k / w) as f64 + 0.5);
                entry_depth(body, z0, z1, camera, d).is_some()
            })
            .collect()
    }

    /// A parked vehicle as a box over the ground: `x` and `y` its extent in the person's frame,
    /// its outside from `bottom` to `top` metres up; the camera sees the ground under it.
    pub fn vehicle_parked_at(&mut self, x: (f64, f64), y: (f64, f64), bottom: f64, top: f64) {
        let w = self.width();
        let body = Body::Box {
            center: Vec2::new((x.0 + x.1) / 2.0, (y.0 + y.1) / 2.0),
            axis: Vec2::new(1.0, 0.0),
            half: Vec2::new((x.1 - x.0) / 2.0, (y.1 - y.0) / 2.0),
        };
        for k in Self::hits(&self.projector, self.obstacle.len(), w, body, bottom, top) {
            self.obstacle[k] = 1.0;
            self.side_bottom_m[k] = bottom as f32;
        }
        self.settle_ground();
    }

    /// A flat obstacle: it stands where its near edge meets the ground.
    pub fn obstacle_at(&mut self, c: Vec2, r: f64, value: f32) {
        let w = self.width();
        Self::paint_ground(&self.projector, &mut self.obstacle, w, c, r, value);
        self.settle_ground();
    }

    pub fn non_walkable_at(&mut self, c: Vec2, r: f64, value: f32) {
        let w = self.width();
        Self::paint_ground(&self.projector, &mut self.non_walkable, w, c, r, value);
        self.settle_ground();
    }

    /// Ground vehicles drive on (a crossing where it stays walkable).
    pub fn drivable_at(&mut self, c: Vec2, r: f64, value: f32) {
        let w = self.width();
        Self::paint_ground(&self.projector, &mut self.drivable, w, c, r, value);
    }

    /// What is not obstacle or non-walkable ground is walkable ground.
    fn settle_ground(&mut self) {
        for k in 0..self.walkable.len() {
            self.walkable[k] = (1.0 - self.obstacle[k] - self.non_walkable[k]).max(0.0);
            self.non_walkable[k] = self.non_walkable[k].min(1.0 - self.obstacle[k]);
        }
    }

    /// A vehicle filling image columns `x0..x1` from row `y0` to the bottom edge.
    pub fn vehicle_at_bottom(&mut self, step: usize, x0: usize, x1: usize, y0: usize, value: f32) {
        let (w, h) = (self.width(), self.mount.intrinsics.height);
        for j in y0..h {
            for i in x0..x1 {
                let px = &mut self.vehicle[step][j * w + i];
                *px = px.max(value);
            }
        }
    }

    pub fn forecast(&self) -> OwnedForecast {
        let k = &self.mount.intrinsics;
        let steps = (0..self.vehicle.len())
            .map(|s| ForecastStep {
                vehicle: self.vehicle[s].clone(),
                person: self.person[s].clone(),
                confidence: self.confidence[s].clone(),
                uncertainty: 0.05,
            })
            .collect();
        OwnedForecast::new(k.width, k.height, 0.25, steps).unwrap()
    }

    pub fn statics(&self) -> StaticMasks {
        StaticMasks {
            obstacle: self.obstacle.clone(),
            walkable: self.walkable.clone(),
            non_walkable: self.non_walkable.clone(),
            drivable: self.drivable.clone(),
            side_bottom_m: self.side_bottom_m.clone(),
        }
    }
}
