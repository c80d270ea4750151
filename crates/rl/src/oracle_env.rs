//! The simulator environments with what the privileged oracle adds: the action shield in
//! the loop and the multi-input observation, both computed from the simulator's exact
//! futures (`wayguard_shield::oracle`: certain masks, rendered once per decision and shared).
//!
//! **Shield in the loop** (design.md section 5, the thesis' Algorithm 3; preemptive shielding
//! as in Alshiekh et al. 2018, masking before sampling as in MaskablePPO). Before each
//! decision the shield reads the policy's logits and the oracle's masks, masks or shifts the
//! logits, and draws the executed action from the filtered distribution itself (`selection =
//! "sample"`, with a uniform number from the rollout's generator), so that its hysteresis
//! knows what was done. The rollout stores that executed action with its probability under
//! the filtered logits (see `ppo`). An override (the shield changed what the policy's own draw
//! would have been) adds `override_cost` to the decision's safety cost: the Lagrangian then
//! learns to need the shield less, which aligns training with the constraint.
//!
//! **Multi-input observation** ([`crate::raster`]): the vector state's head and the raster of
//! a danger field built from the same masks, with its own memory of static hazards carried
//! along with the person's motion, as the shield keeps one. The final observation of a
//! finished episode (for bootstrapping a time limit's value) has that episode's last vector
//! state and the raster of the decision before it: the world has already moved on to the next
//! episode when the simulator reports the end, and a quarter-second-old raster biases one
//! bootstrapped value among hundreds of decisions.

use crate::RlError;
use crate::env::{LogitFilter, MASKED, Transition, VecEnvironment};
use crate::raster::{RASTER_OBS_DIM, RasterTracker, join};
use crate::sim_env::SimVecEnv;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use wayguard_core::Pose;
use wayguard_datagen::future_masks::ground_truth;
use wayguard_render::RendererCache;
use wayguard_render::shade::Appearance;
use wayguard_shield::config::FieldConfig;
use wayguard_shield::oracle::{FORECAST_STEPS, OracleInputs, forecast_camera, shield_inputs};
use wayguard_shield::{Selection, Shield, ShieldConfig};
use wayguard_sim::Env;

/// The shield in the loop: one shield per environment and the cost of an override.
pub struct InLoopShield {
    pub config: ShieldConfig,
    pub override_cost: f64,
}

/// The oracle's masks of one environment's current state and the person's motion since the
/// decision before.
pub struct OracleStep {
    pub oracle: OracleInputs,
    pub motion: Option<Pose>,
}

/// Per-environment state kept between decisions.
#[derive(Default)]
struct Slot {
    renderers: RendererCache,
    inputs: Option<OracleStep>,
    previous_pose: Option<Pose>,
    shield: Option<Shield>,
    overridden: bool,
    /// The multi-input observation's rasters, and the raster of the current state.
    tracker: Option<RasterTracker>,
    raster: Option<Vec<f32>>,
}

pub struct OracleSimVecEnv {
    inner: SimVecEnv,
    slots: Vec<Slot>,
    override_cost: f64,
    /// Whether the observation is the multi-input one (else the vector state).
    raster: bool,
    /// Masks depend on what is where, not on the light: one appearance serves every frame.
    appearance: Appearance,
}

impl OracleSimVecEnv {
    /// `shield`: the shield in the loop, if any; `raster_field`: observe the multi-input
    /// state with this field geometry (the shield preset's), if any.
    pub fn new(
        inner: SimVecEnv,
        shield: Option<InLoopShield>,
        raster_field: Option<FieldConfig>,
    ) -> Result<Self, RlError> {
        let n = inner.num_envs();
        let mut slots: Vec<Slot> = (0..n).map(|_| Slot::default()).collect();
        let raster = raster_field.is_some();
        if let Some(field) = raster_field {
            let tracker = RasterTracker::new(field).map_err(RlError::Config)?;
            for slot in &mut slots {
                slot.tracker = Some(tracker.clone());
            }
        }
        let mut override_cost = 0.0;
        if let Some(s) = shield {
            let mut config = s.config;
            config.selection = Selection::Sample;
            for slot in &mut slots {
                slot.shield = Some(
                    Shield::new(config.clone())
                        .map_err(|e| RlError::Config(format!("shield: {e}")))?,
                );
            }
            override_cost = s.override_cost;
        }
        Ok(Self {
            inner,
            slots,
            override_cost,
            raster,
            appearance: Appearance::draw(0),
        })
    }

    /// Renders the oracle's masks for every environment whose current state has none yet,
    /// and (multi-input) builds its raster.
    fn prepare(&mut self) -> Result<(), RlError> {
        let appearance = &self.appearance;
        self.inner
            .envs()
            .par_iter()
            .zip(self.slots.par_iter_mut())
            .filter(|(_, slot)| slot.inputs.is_none())
            .try_for_each(|(env, slot)| {
                let inputs = oracle_inputs(
                    env,
                    &mut slot.renderers,
                    appearance,
                    &mut slot.previous_pose,
                )?;
                if let Some(tracker) = slot.tracker.as_mut() {
                    let r = tracker
                        .next(
                            &inputs.oracle.forecast,
                            &inputs.oracle.scene,
                            &inputs.oracle.mount,
                            inputs.motion,
                        )
                        .map_err(|e| RlError::Env(format!("raster field: {e}")))?;
                    slot.raster = Some(r);
                }
                slot.inputs = Some(inputs);
                Ok(())
            })
    }

    fn observation(&self, e: usize, vector_state: Vec<f32>) -> Vec<f32> {
        match &self.slots[e].raster {
            Some(r) if self.raster => join(&vector_state, r),
            _ => vector_state,
        }
    }
}

/// The oracle's masks of `env`'s current state, and the person's motion since
/// `previous_pose`, which becomes the current pose.
pub fn oracle_inputs(
    env: &Env,
    renderers: &mut RendererCache,
    appearance: &Appearance,
    previous_pose: &mut Option<Pose>,
) -> Result<OracleStep, RlError> {
    let world = env
        .world()
        .ok_or_else(|| RlError::Env("environment without a world".into()))?;
    let camera = forecast_camera(env.config());
    let gt = ground_truth(
        world,
        renderers.get(env.town()),
        &camera,
        appearance,
        FORECAST_STEPS,
    );
    let oracle =
        shield_inputs(gt, world).map_err(|e| RlError::Env(format!("shield inputs: {e}")))?;
    let motion = previous_pose.map(|p| world.ego.since(p));
    *previous_pose = Some(world.ego);
    Ok(OracleStep { oracle, motion })
}

/// The shield's filter for one environment's logits.
fn shield_one(
    env: &Env,
    slot: &mut Slot,
    logits: &[f32],
    uniform: f64,
) -> Result<LogitFilter, RlError> {
    let (Some(shield), Some(inputs)) = (slot.shield.as_mut(), slot.inputs.as_ref()) else {
        return Err(RlError::Env(
            "shield filter without a shield or its inputs".into(),
        ));
    };
    let world = env
        .world()
        .ok_or_else(|| RlError::Env("environment without a world".into()))?;
    let raw = [0, 1, 2, 3].map(|a| logits[a] as f64);
    let d = shield
        .decide(
            &inputs
                .oracle
                .decision_input(raw, world.ego_params, Some(uniform), inputs.motion),
        )
        .map_err(|e| RlError::Env(format!("shield: {e}")))?;
    slot.overridden = d.overridden;
    Ok(LogitFilter {
        offset: d
            .shielded_logits
            .iter()
            .zip(raw)
            .map(|(s, l)| s.map_or(MASKED, |s| (s - l) as f32))
            .collect(),
        action: Some(d.executed.index()),
        overridden: d.overridden,
    })
}

impl VecEnvironment for OracleSimVecEnv {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn obs_dim(&self) -> usize {
        if self.raster {
            RASTER_OBS_DIM
        } else {
            self.inner.obs_dim()
        }
    }
    fn num_actions(&self) -> usize {
        self.inner.num_actions()
    }
    fn observe(&mut self) -> Result<Vec<Vec<f32>>, RlError> {
        if self.raster {
            self.prepare()?;
        }
        let vectors = self.inner.observe()?;
        Ok(vectors
            .into_iter()
            .enumerate()
            .map(|(e, v)| self.observation(e, v))
            .collect())
    }
    fn filter(
        &mut self,
        logits: &[Vec<f32>],
        rng: &mut ChaCha8Rng,
    ) -> Result<Option<Vec<LogitFilter>>, RlError> {
        if self.slots.iter().all(|s| s.shield.is_none()) {
            return Ok(None);
        }
        let uniforms: Vec<f64> = logits.iter().map(|_| rng.random()).collect();
        self.prepare()?;
        let filters = self
            .inner
            .envs()
            .par_iter()
            .zip(self.slots.par_iter_mut())
            .zip(logits.par_iter().zip(uniforms.par_iter()))
            .map(|((env, slot), (l, &u))| shield_one(env, slot, l, u))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Some(filters))
    }
    fn step(&mut self, actions: &[usize]) -> Result<Vec<Transition>, RlError> {
        let mut out = self.inner.step(actions)?;
        let previous_rasters: Vec<Option<Vec<f32>>> =
            self.slots.iter_mut().map(|s| s.raster.take()).collect();
        for (slot, t) in self.slots.iter_mut().zip(out.iter_mut()) {
            slot.inputs = None;
            if std::mem::take(&mut slot.overridden) {
                t.cost += self.override_cost;
            }
            if t.terminated || t.truncated {
                if let Some(s) = slot.shield.as_mut() {
                    s.reset();
                }
                slot.previous_pose = None;
                if let Some(t) = slot.tracker.as_mut() {
                    t.reset();
                }
            }
        }
        if self.raster {
            self.prepare()?;
            for (e, t) in out.iter_mut().enumerate() {
                t.obs = self.observation(e, std::mem::take(&mut t.obs));
                if let (Some(fin), Some(r)) = (t.final_obs.take(), &previous_rasters[e]) {
                    t.final_obs = Some(join(&fin, r));
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use wayguard_sim::Scenario;

    #[test]
    fn the_shield_filters_logits_and_its_overrides_cost() {
        let scenario = Scenario::load("signalized-crossing", None).unwrap();
        let inner = SimVecEnv::new(&scenario, 2, 0, false).unwrap();
        let config = ShieldConfig::preset("tuned").unwrap();
        let shield = InLoopShield {
            config,
            override_cost: 5.0,
        };
        let mut env = OracleSimVecEnv::new(inner, Some(shield), None).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        // A policy sure of FORWARD: the shield blocks it somewhere on the way (a kerb, a
        // person, a red crossing), and each override costs 5.
        let sure = vec![vec![8.0f32, 0.0, 0.0, 0.0]; 2];
        let (mut overrides, mut costed) = (0, 0);
        for _ in 0..200 {
            let f = env.filter(&sure, &mut rng).unwrap().unwrap();
            for x in &f {
                assert_eq!(x.offset.len(), 4);
                let a = x.action.unwrap();
                assert!(
                    x.offset[a] > MASKED,
                    "the executed action is never a masked one"
                );
            }
            let actions: Vec<usize> = f.iter().map(|x| x.action.unwrap()).collect();
            let flags: Vec<bool> = f.iter().map(|x| x.overridden).collect();
            for (t, o) in env.step(&actions).unwrap().into_iter().zip(flags) {
                overrides += usize::from(o);
                costed += usize::from(o && t.cost >= 5.0);
            }
        }
        assert!(overrides > 0, "no override in 200 decisions");
        assert_eq!(overrides, costed);
    }

    /// The multi-input observation: vector head then raster, bounded, with people and ground
    /// in it somewhere along a walk, and the same for the next state as for `observe`.
    #[test]
    fn the_raster_observation_follows_the_walk() {
        use crate::raster::RASTER_SIZE;
        let scenario = Scenario::load("crowded-sidewalk", None).unwrap();
        let inner = SimVecEnv::new(&scenario, 2, 0, false).unwrap();
        let field = ShieldConfig::preset("tuned").unwrap().field;
        let mut env = OracleSimVecEnv::new(inner, None, Some(field)).unwrap();
        assert_eq!(env.obs_dim(), RASTER_OBS_DIM);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(
            env.filter(&vec![vec![0.0; 4]; 2], &mut rng)
                .unwrap()
                .is_none()
        );
        let cells = RASTER_SIZE * RASTER_SIZE;
        let (mut people, mut ground) = (0, 0);
        let mut obs = env.observe().unwrap();
        for _ in 0..30 {
            for o in &obs {
                assert_eq!(o.len(), RASTER_OBS_DIM);
                assert!(o.iter().all(|v| v.is_finite() && v.abs() <= 2.0));
                let r = &o[crate::raster::RASTER_VECTOR_DIM..];
                people += usize::from(r[5 * cells..6 * cells].iter().any(|&v| v > 0.5));
                ground += usize::from(r[..cells].iter().any(|&v| v > 0.5));
            }
            let next = env.step(&[0, 3]).unwrap();
            let again = env.observe().unwrap();
            for (t, o) in next.iter().zip(&again) {
                assert_eq!(&t.obs, o, "step and observe disagree on the new state");
            }
            obs = again;
        }
        assert!(
            ground >= 50,
            "walkable ground in {ground} of 60 observations"
        );
        assert!(
            people > 0,
            "no person in 60 observations of a crowded sidewalk"
        );
    }
}
