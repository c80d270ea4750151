//! The multi-input policy's observation (design.md section 5, the issue's "multi-input
//! policy"): a low-resolution top-down raster of the person's surroundings plus a short
//! vector state, flattened into one observation `[vector | raster]` that
//! [`crate::net::ActorCritic`] splits again.
//!
//! The raster is the shield's own metric danger field ([`DangerField`]: the forecast and the
//! static masks projected onto the ground in the person's frame, 0.1 m cells from 1 m behind
//! to 6 m ahead and 3.5 m to either side), pooled 2 x 2 to 35 x 35 cells of 0.2 m. Reading the
//! field rather than the image means the policy sees what the shield judges, metric and
//! upright whatever the camera's tilt, and the same computation serves both observation
//! sources: `privileged` feeds the field the simulator's exact futures (`shield::oracle`),
//! `learned` the perception network's masks and the forecaster's forecast.
//!
//! | channel | content | pooling |
//! |---|---|---|
//! | 0 walkable | ground seen, not carriageway outside a crossing | mean |
//! | 1 road | ground seen that vehicles drive on | mean |
//! | 2 crossing | seen, drivable and walkable | mean |
//! | 3 obstacle | static obstacles (seen now or remembered) | max |
//! | 4 vehicles | vehicles at the first forecast step | max |
//! | 5 people | people at the first forecast step | max |
//! | 6 horizon risk | highest confidence-weighted vehicle or person probability over the forecast's steps | max |
//! | 7 confidence | the forecast's confidence, mean over its steps (0 where unseen) | mean |
//!
//! Max-pooling for the hazards keeps a pole or a 0.3 m-wide person from being averaged away.
//! Row 0 is the far edge (6 m ahead), column 0 the left edge: a picture of the raster looks
//! like a map with the walking direction up.
//!
//! The vector part is the first [`RASTER_VECTOR_DIM`] numbers of the 50-number state
//! ([`crate::sim_env`]): waypoint, goal bearing (sin, cos), route remaining, speed, on the
//! carriageway, distance to the next crossing, its signal, previous action. The road users'
//! positions are not in it: the raster carries them.

use wayguard_core::Pose;
use wayguard_shield::config::FieldConfig;
use wayguard_shield::field::{Grid, StaticMemory};
use wayguard_shield::{
    CameraMount, DangerClass, DangerField, DangerForecast, GroundProjector, ShieldError,
    StaticMasks,
};

/// Channels of the raster (see the module doc).
pub const RASTER_CHANNELS: usize = 8;
/// Field cells per raster cell along each axis.
pub const RASTER_POOL: usize = 2;
/// Raster cells along each axis: the field's 70 (the shield's shipped presets) pooled by 2.
pub const RASTER_SIZE: usize = 35;
/// Numbers of the vector state in front of the raster.
pub const RASTER_VECTOR_DIM: usize = 10;
/// The whole observation: vector then raster.
pub const RASTER_OBS_DIM: usize = RASTER_VECTOR_DIM + RASTER_CHANNELS * RASTER_SIZE * RASTER_SIZE;
/// The raster's shape [channels, rows, columns], as the network reads it.
pub const RASTER_SHAPE: [usize; 3] = [RASTER_CHANNELS, RASTER_SIZE, RASTER_SIZE];

/// Whether a field of this grid pools to the raster: an error naming the sizes if not.
fn check_grid(g: &Grid) -> Result<(), String> {
    let want = RASTER_SIZE * RASTER_POOL;
    if g.nx != want || g.ny != want {
        return Err(format!(
            "the policy raster needs a {want} x {want} danger field (shield [field] of the shipped presets), got {} x {}",
            g.nx, g.ny
        ));
    }
    Ok(())
}

/// The rasters of one episode's successive decisions: each decision's field remembers the
/// static hazards of the one before, carried along with the person's motion, as the shield's
/// own field does.
#[derive(Clone, Debug)]
pub struct RasterTracker {
    field: FieldConfig,
    memory: Option<StaticMemory>,
}

impl RasterTracker {
    /// An error if `field` does not pool to the raster.
    pub fn new(field: FieldConfig) -> Result<Self, String> {
        check_grid(&Grid::new(&field))?;
        Ok(Self {
            field,
            memory: None,
        })
    }

    /// Forgets the remembered hazards (a new episode).
    pub fn reset(&mut self) {
        self.memory = None;
    }

    /// The raster of this decision's masks; `motion` is the person's pose now in the frame of
    /// the decision before (`None` at an episode's first).
    pub fn next(
        &mut self,
        forecast: &dyn DangerForecast,
        scene: &StaticMasks,
        mount: &CameraMount,
        motion: Option<Pose>,
    ) -> Result<Vec<f32>, ShieldError> {
        let projector = GroundProjector::new(mount)?;
        let remembered = match (&self.memory, motion) {
            (Some(m), Some(motion)) => Some(m.moved(motion)),
            _ => None,
        };
        let field = DangerField::build(
            &self.field,
            &projector,
            forecast,
            scene,
            remembered.as_ref(),
        );
        self.memory = Some(field.static_memory().clone());
        Ok(raster(&field).expect("the grid was checked in new"))
    }
}

/// The raster [`RASTER_SHAPE`] of a field, row-major; an error if the field's grid is not
/// the 70 x 70 the raster is made for.
pub fn raster(field: &DangerField) -> Result<Vec<f32>, String> {
    let g = field.grid;
    check_grid(&g)?;
    let steps = field.steps;
    let cells = RASTER_SIZE * RASTER_SIZE;
    let mut out = vec![0.0f32; RASTER_CHANNELS * cells];
    let share = 1.0 / (RASTER_POOL * RASTER_POOL) as f32;
    for row in 0..RASTER_SIZE {
        for col in 0..RASTER_SIZE {
            let r = row * RASTER_SIZE + col;
            for dx in 0..RASTER_POOL {
                for dy in 0..RASTER_POOL {
                    // Row 0 is the far edge: field x counts forward from behind the person.
                    let i = g.nx - 1 - (row * RASTER_POOL + dx);
                    // Column 0 is the left edge: field y counts leftward from the right.
                    let j = g.ny - 1 - (col * RASTER_POOL + dy);
                    let c = j * g.nx + i;
                    let known = f32::from(u8::from(field.ground_known(c)));
                    let walkable = known * (1.0 - field.non_walkable(c));
                    let road = known * field.drivable(c);
                    let mut risk = 0.0f32;
                    let mut confidence = 0.0f32;
                    for s in 0..steps {
                        risk = risk
                            .max(field.dynamic(s, DangerClass::Vehicle, c))
                            .max(field.dynamic(s, DangerClass::Person, c));
                        confidence += field.confidence(s, c) / steps.max(1) as f32;
                    }
                    let (vehicle, person) = if steps > 0 {
                        (
                            field.dynamic(0, DangerClass::Vehicle, c),
                            field.dynamic(0, DangerClass::Person, c),
                        )
                    } else {
                        (0.0, 0.0)
                    };
                    let mean = [
                        walkable,
                        road,
                        road * (1.0 - field.non_walkable(c)),
                        confidence,
                    ];
                    for (ch, v) in [0, 1, 2, 7].into_iter().zip(mean) {
                        out[ch * cells + r] += v * share;
                    }
                    let max = [field.obstacle(c), vehicle, person, risk];
                    for (ch, v) in [3, 4, 5, 6].into_iter().zip(max) {
                        let slot = &mut out[ch * cells + r];
                        *slot = slot.max(v);
                    }
                }
            }
        }
    }
    Ok(out)
}

/// The multi-input observation: the vector state's first [`RASTER_VECTOR_DIM`] numbers, then
/// the field's raster.
pub fn raster_obs(vector_state: &[f32], field: &DangerField) -> Result<Vec<f32>, String> {
    Ok(join(vector_state, &raster(field)?))
}

/// The multi-input observation of a 50-number vector state and a raster.
pub fn join(vector_state: &[f32], raster: &[f32]) -> Vec<f32> {
    let mut obs = Vec::with_capacity(RASTER_VECTOR_DIM + raster.len());
    obs.extend_from_slice(&vector_state[..RASTER_VECTOR_DIM]);
    obs.extend_from_slice(raster);
    obs
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_core::camera::Intrinsics;
    use wayguard_shield::{
        CameraMount, ForecastStep, GroundProjector, OwnedForecast, ShieldConfig, StaticMasks,
    };

    const W: usize = 128;
    const H: usize = 64;

    /// A field from hand-made masks: all ground walkable sidewalk, and one person in the
    /// image's left half, feet near the bottom.
    fn field_with_person_left() -> DangerField {
        let mount = CameraMount {
            intrinsics: Intrinsics::from_fov(W, H, std::f64::consts::FRAC_PI_2),
            height_m: 1.6,
            pitch_rad: (-5f64).to_radians(),
            yaw_rad: 0.0,
        };
        let projector = GroundProjector::new(&mount).unwrap();
        let mut person = vec![0.0f32; W * H];
        for y in 40..60 {
            for x in 20..26 {
                person[y * W + x] = 1.0;
            }
        }
        let ground: Vec<f32> = (0..W * H)
            .map(|px| if px / W >= H / 2 { 1.0 } else { 0.0 })
            .collect();
        let steps = (0..3)
            .map(|_| ForecastStep {
                vehicle: vec![0.0; W * H],
                person: person.clone(),
                confidence: vec![1.0; W * H],
                uncertainty: 0.0,
            })
            .collect();
        let forecast = OwnedForecast::new(W, H, 0.25, steps).unwrap();
        let scene = StaticMasks {
            obstacle: vec![0.0; W * H],
            walkable: ground,
            non_walkable: vec![0.0; W * H],
            drivable: vec![0.0; W * H],
            side_bottom_m: vec![0.0; W * H],
        };
        let cfg = ShieldConfig::preset("tuned").unwrap().field;
        DangerField::build(&cfg, &projector, &forecast, &scene, None)
    }

    #[test]
    fn the_raster_is_a_map_with_the_walking_direction_up() {
        let field = field_with_person_left();
        let r = raster(&field).unwrap();
        assert_eq!(r.len(), RASTER_CHANNELS * RASTER_SIZE * RASTER_SIZE);
        assert!(r.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
        let cells = RASTER_SIZE * RASTER_SIZE;
        let at = |ch: usize, row: usize, col: usize| r[ch * cells + row * RASTER_SIZE + col];
        // The person, seen in the image's left half, lies ahead (upper rows) and left (left
        // columns) of the person's own cell (1 m from the bottom edge, in the middle column).
        let person: Vec<(usize, usize)> = (0..RASTER_SIZE)
            .flat_map(|row| (0..RASTER_SIZE).map(move |col| (row, col)))
            .filter(|&(row, col)| at(5, row, col) > 0.5)
            .collect();
        assert!(!person.is_empty(), "no person in the raster");
        assert!(
            person
                .iter()
                .all(|&(row, col)| row < 30 && col < RASTER_SIZE / 2),
            "{person:?}"
        );
        // The horizon risk holds the person too; nothing is a vehicle or road.
        assert!(person.iter().all(|&(row, col)| at(6, row, col) > 0.5));
        assert!((0..cells).all(|c| r[4 * cells + c] == 0.0 && r[cells + c] == 0.0));
        // Ground is seen ahead, not behind the person (the camera looks forward).
        assert!(at(0, 5, RASTER_SIZE / 2) > 0.9);
        assert_eq!(at(0, RASTER_SIZE - 1, RASTER_SIZE / 2), 0.0);
        // The vector part comes first.
        let v: Vec<f32> = (0..50).map(|i| i as f32).collect();
        let obs = raster_obs(&v, &field).unwrap();
        assert_eq!(obs.len(), RASTER_OBS_DIM);
        assert_eq!(&obs[..RASTER_VECTOR_DIM], &v[..RASTER_VECTOR_DIM]);
    }
}
