//! The shield's inputs from the simulator's exact futures: an oracle forecaster whose masks
//! are certain (confidence 1, uncertainty 0), for closed-loop evaluation and for training
//! with the shield in the loop before a learned forecaster is good enough. Privileged: it
//! reads the world.

use crate::{
    CameraMount, DecisionInput, ForecastStep, OwnedForecast, PedestrianSignal, ShieldError,
    StaticMasks,
};
use wayguard_core::{EgoParams, Pose};
use wayguard_datagen::future_masks::GroundTruthFutures;
use wayguard_sim::SimConfig;
use wayguard_sim::scenario::CameraConfig;
use wayguard_sim::world::World;

/// The forecast the shield reads: 12 steps (3 s at 0.25 s decisions) of 128x64 masks, the
/// forecaster's design (Algorithm 2) at its fast-learning resolution.
pub const FORECAST_STEPS: usize = 12;
pub const FORECAST_WIDTH: usize = 128;
pub const FORECAST_HEIGHT: usize = 64;

/// The shield's inputs from ground-truth futures, but for the policy's logits, the ego and
/// odometry.
pub struct OracleInputs {
    pub forecast: OwnedForecast,
    pub scene: StaticMasks,
    pub mount: CameraMount,
    /// The largest pedestrian signal in view, in its exact state.
    pub pedestrian_signal: Option<PedestrianSignal>,
}

impl OracleInputs {
    /// The decision input for these masks: the policy's `logits`, the person `ego`, the
    /// sampling draw and the odometry since the decision before.
    pub fn decision_input(
        &self,
        logits: [f64; 4],
        ego: EgoParams,
        uniform: Option<f64>,
        motion: Option<Pose>,
    ) -> DecisionInput<'_> {
        DecisionInput {
            logits,
            forecast: &self.forecast,
            scene: &self.scene,
            camera: self.mount,
            ego,
            uniform,
            motion,
            pedestrian_signal: self.pedestrian_signal,
        }
    }
}

/// The shield's inputs built from ground-truth futures: masks are certain (confidence 1,
/// uncertainty 0).
pub fn shield_inputs(gt: GroundTruthFutures, world: &World) -> Result<OracleInputs, ShieldError> {
    let k = gt.camera.intrinsics;
    let n = k.width * k.height;
    let steps = gt
        .steps
        .into_iter()
        .map(|s| ForecastStep {
            vehicle: s.vehicle,
            person: s.person,
            confidence: vec![1.0; n],
            uncertainty: 0.0,
        })
        .collect();
    let forecast = OwnedForecast::new(k.width, k.height, gt.step_s, steps)?;
    let mount = CameraMount::of_camera(&gt.camera, gt.height_above_ground_m, world.ego.heading);
    let scene = StaticMasks::from(gt.scene);
    Ok(OracleInputs {
        forecast,
        scene,
        mount,
        pedestrian_signal: gt.walk_signal.map(|walk| {
            if walk {
                PedestrianSignal::Walk
            } else {
                PedestrianSignal::DontWalk
            }
        }),
    })
}

/// The head camera at the forecast's size.
pub fn forecast_camera(config: &SimConfig) -> CameraConfig {
    CameraConfig {
        width: FORECAST_WIDTH,
        height: FORECAST_HEIGHT,
        ..config.camera.clone()
    }
}

impl From<wayguard_datagen::future_masks::SceneMasks> for StaticMasks {
    /// The simulator's exact scene masks: what perfect perception would see.
    fn from(s: wayguard_datagen::future_masks::SceneMasks) -> Self {
        Self {
            obstacle: s.obstacle,
            walkable: s.walkable,
            non_walkable: s.non_walkable,
            drivable: s.drivable,
            side_bottom_m: s.side_bottom_m,
        }
    }
}
