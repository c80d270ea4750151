//! Training with the action shield in the loop (design.md section 5, the thesis' Algorithm 3;
//! preemptive shielding as in Alshiekh et al. 2018, masking before sampling as in
//! MaskablePPO). Before each decision the shield reads the policy's logits and the
//! simulator's exact futures (`wayguard_shield::oracle`: privileged, certain masks), masks or
//! shifts them, and draws the executed action from the filtered distribution itself
//! (`selection = "sample"`, with a uniform number from the rollout's generator), so that its
//! hysteresis knows what was done. The rollout stores that executed action with its
//! probability under the filtered logits (see `ppo`).
//!
//! An override (the shield changed what the policy's own draw would have been) adds
//! `override_cost` to the decision's safety cost: the Lagrangian then learns to need the
//! shield less, which aligns training with the constraint.

use crate::RlError;
use crate::env::{LogitFilter, MASKED, Transition, VecEnvironment};
use crate::sim_env::SimVecEnv;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use wayguard_shield::oracle::{FORECAST_STEPS, forecast_camera, shield_inputs};
use wayguard_shield::{DecisionInput, Selection, Shield, ShieldConfig};
use wayguard_sim::futures::ground_truth;
use wayguard_sim::math::wrap_angle;
use wayguard_sim::render::RendererCache;
use wayguard_sim::render::shade::Appearance;
use wayguard_sim::{Env, Pose};

pub struct ShieldedSimVecEnv {
    inner: SimVecEnv,
    shields: Vec<Shield>,
    renderers: Vec<RendererCache>,
    previous_pose: Vec<Option<Pose>>,
    overridden: Vec<bool>,
    override_cost: f64,
    /// Masks depend on what is where, not on the light: one appearance serves every frame.
    appearance: Appearance,
}

impl ShieldedSimVecEnv {
    pub fn new(
        inner: SimVecEnv,
        mut config: ShieldConfig,
        override_cost: f64,
    ) -> Result<Self, RlError> {
        config.selection = Selection::Sample;
        let n = inner.num_envs();
        let shields = (0..n)
            .map(|_| Shield::new(config.clone()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| RlError::Config(format!("shield: {e}")))?;
        Ok(Self {
            inner,
            shields,
            renderers: (0..n).map(|_| RendererCache::default()).collect(),
            previous_pose: vec![None; n],
            overridden: vec![false; n],
            override_cost,
            appearance: Appearance::draw(0),
        })
    }
}

/// The shield's filter for one environment's logits.
fn shield_one(
    env: &Env,
    shield: &mut Shield,
    renderers: &mut RendererCache,
    previous_pose: &mut Option<Pose>,
    appearance: &Appearance,
    logits: &[f32],
    uniform: f64,
) -> Result<LogitFilter, RlError> {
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
    let (forecast, scene, mount) =
        shield_inputs(gt, world).map_err(|e| RlError::Env(format!("shield inputs: {e}")))?;
    let motion = previous_pose.map(|p| Pose {
        pos: (world.ego.pos - p.pos).in_frame(p.heading),
        heading: wrap_angle(world.ego.heading - p.heading),
    });
    *previous_pose = Some(world.ego);
    let raw = [0, 1, 2, 3].map(|a| logits[a] as f64);
    let d = shield
        .decide(&DecisionInput {
            logits: raw,
            forecast: &forecast,
            scene: &scene,
            camera: mount,
            ego: world.ego_params,
            uniform: Some(uniform),
            motion,
        })
        .map_err(|e| RlError::Env(format!("shield: {e}")))?;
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

impl VecEnvironment for ShieldedSimVecEnv {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    fn num_actions(&self) -> usize {
        self.inner.num_actions()
    }
    fn observe(&mut self) -> Vec<Vec<f32>> {
        self.inner.observe()
    }
    fn filter(
        &mut self,
        logits: &[Vec<f32>],
        rng: &mut ChaCha8Rng,
    ) -> Result<Option<Vec<LogitFilter>>, RlError> {
        let uniforms: Vec<f64> = logits.iter().map(|_| rng.random()).collect();
        let appearance = &self.appearance;
        let filters = self
            .inner
            .envs()
            .par_iter()
            .zip(self.shields.par_iter_mut())
            .zip(self.renderers.par_iter_mut())
            .zip(self.previous_pose.par_iter_mut())
            .zip(logits.par_iter().zip(uniforms.par_iter()))
            .map(|((((env, shield), renderers), pose), (l, &u))| {
                shield_one(env, shield, renderers, pose, appearance, l, u)
            })
            .collect::<Result<Vec<_>, _>>()?;
        for (o, f) in self.overridden.iter_mut().zip(&filters) {
            *o = f.overridden;
        }
        Ok(Some(filters))
    }
    fn step(&mut self, actions: &[usize]) -> Result<Vec<Transition>, RlError> {
        let mut out = self.inner.step(actions)?;
        for (e, t) in out.iter_mut().enumerate() {
            if std::mem::take(&mut self.overridden[e]) {
                t.cost += self.override_cost;
            }
            if t.terminated || t.truncated {
                self.shields[e].reset();
                self.previous_pose[e] = None;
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
        let inner = SimVecEnv::new(&scenario, 2, 0).unwrap();
        let config = ShieldConfig::preset("tuned").unwrap();
        let mut env = ShieldedSimVecEnv::new(inner, config, 5.0).unwrap();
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
}
