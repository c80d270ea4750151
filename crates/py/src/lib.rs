//! wayguard-py: the native core of the `wayguard` Python package (`python/wayguard`, a
//! Gymnasium environment). [`Sim`] is one simulator environment whose `reset` and `step` run in
//! Rust with the interpreter released, returning the observation's parts as bytes that the
//! Python side views as numpy arrays: the policies' vector state (`vector`, `vector-map`:
//! [`wayguard_rl::sim_env::policy_obs`]), and for the image modes the head camera's RGB
//! (`camera`) or its Cityscapes train ids (`semantic`), rendered by `wayguard-render`.
//! [`VecSim`] is N of them on the vector states, stepped in parallel threads with automatic
//! resets (wayguard's own training environment, [`wayguard_rl::sim_env::SimVecEnv`]).
//!
//! With `shield="gt"` every action of a [`Sim`] is first judged by the action shield on the
//! simulator's exact futures, as `wayguard sim run --shield gt` judges a policy's.
//!
//! It depends on `wayguard-core` (actions, labels), `wayguard-sim` (the world, episodes and
//! their seeds), `wayguard-render` (the head camera), `wayguard-datagen` (the exact future
//! masks), `wayguard-shield` (the shield and its oracle inputs) and `wayguard-rl` (the vector
//! observation, so that Python agents see what wayguard's own policies see); nothing depends on
//! it. The design follows Gymnasium's `Env` API and, for the cost, OmniSafe's Safety-Gymnasium
//! convention (`info["cost"]` beside the reward).

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use wayguard_core::{Action, EgoParams, Pose};
use wayguard_datagen::future_masks::ground_truth;
use wayguard_render::shade::Appearance;
use wayguard_render::{RenderedFrame, RendererCache};
use wayguard_rl::env::VecEnvironment;
use wayguard_rl::sim_env::{ACTIONS, SimVecEnv, VECTOR_MAP_OBS_DIM, VECTOR_OBS_DIM, policy_obs};
use wayguard_shield::oracle::{FORECAST_STEPS, forecast_camera, shield_inputs};
use wayguard_shield::{Decision, Shield, ShieldConfig, baseline_logits};
use wayguard_sim::episode::{Outcome, StepInfo};
use wayguard_sim::scenario::{CameraConfig, preset_names};
use wayguard_sim::{Env, Observation, Scenario, derive_seed};

/// What an observation holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ObsMode {
    /// The 50-number vector state.
    Vector,
    /// The vector state and the navigation map's 8 clearance rays.
    VectorMap,
    /// The vector state and the head camera's Cityscapes train ids.
    Semantic,
    /// The vector state and the head camera's RGB.
    Camera,
}

impl ObsMode {
    const NAMES: [&'static str; 4] = ["vector", "vector-map", "semantic", "camera"];

    fn parse(name: &str) -> PyResult<Self> {
        Ok(match name {
            "vector" => Self::Vector,
            "vector-map" => Self::VectorMap,
            "semantic" => Self::Semantic,
            "camera" => Self::Camera,
            other => {
                return Err(PyValueError::new_err(format!(
                    "obs: unknown observation `{other}`; known: {}",
                    Self::NAMES.join(", ")
                )));
            }
        })
    }

    fn renders(self) -> bool {
        matches!(self, Self::Semantic | Self::Camera)
    }
}

/// The smallest camera image accepted: the renderer's projection needs a few pixels a side.
const MIN_IMAGE_SIDE: usize = 8;

/// One environment of a scenario preset.
#[pyclass(module = "wayguard._wayguard")]
struct Sim {
    env: Env,
    mode: ObsMode,
    /// The camera image's (width, height); the rest of the camera (mount, field of view) is
    /// the current episode's scenario variant's.
    image_size: (usize, usize),
    renderers: RendererCache,
    /// The look of the current episode (weather, light, noise), drawn from its seed.
    appearance: Appearance,
    params: Option<EgoParams>,
    previous: Action,
    current: Option<Observation>,
    /// The action shield on the simulator's exact futures (`shield="gt"`), with the person's
    /// pose at its last decision (its odometry).
    shield: Option<Shield>,
    last_pose: Option<Pose>,
}

fn outcome_name(o: Outcome) -> &'static str {
    match o {
        Outcome::Success => "success",
        Outcome::VehicleCollision => "vehicle_collision",
        Outcome::WalkerCollision => "walker_collision",
        Outcome::StaticCollision => "static_collision",
        Outcome::Timeout => "timeout",
    }
}

impl Sim {
    /// The observation's parts: `vector` (f32, little-endian) and, for the image modes,
    /// `image` (RGB or train ids, row-major).
    fn parts<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (obs, params) = match (&self.current, &self.params) {
            (Some(o), Some(p)) => (o, p),
            _ => return Err(PyRuntimeError::new_err("no episode: call reset() first")),
        };
        let map = (self.mode == ObsMode::VectorMap).then(|| self.env.town().as_ref());
        let vector = policy_obs(obs, self.previous, params, map);
        let d = PyDict::new(py);
        d.set_item("vector", f32_bytes(py, [vector.as_slice()]))?;
        if self.mode.renders() {
            let frame = self.render(py)?;
            let image = match self.mode {
                ObsMode::Camera => frame.rgb,
                _ => frame
                    .labels
                    .iter()
                    .map(|&id| wayguard_core::labels::train_id(id))
                    .collect(),
            };
            d.set_item("image", PyBytes::new(py, &image))?;
        }
        Ok(d)
    }

    /// The shield's decision on `action` in the current world (see `eval::shielded`, whose
    /// ground-truth shield this is).
    fn shielded(&mut self, action: Action) -> PyResult<Option<Decision>> {
        let Some(shield) = self.shield.as_mut() else {
            return Ok(None);
        };
        let world = self
            .env
            .world()
            .ok_or_else(|| PyRuntimeError::new_err("no episode: call reset() first"))?;
        let renderer = self.renderers.get(self.env.town());
        let camera = forecast_camera(self.env.config());
        let gt = ground_truth(world, renderer, &camera, &self.appearance, FORECAST_STEPS);
        let shield_error = |e: wayguard_shield::ShieldError| PyRuntimeError::new_err(e.to_string());
        let oracle = shield_inputs(gt, world).map_err(shield_error)?;
        let motion = self.last_pose.map(|p| world.ego.since(p));
        self.last_pose = Some(world.ego);
        let decision = shield
            .decide(&oracle.decision_input(baseline_logits(action), world.ego_params, None, motion))
            .map_err(shield_error)?;
        Ok(Some(decision))
    }

    fn render(&mut self, py: Python<'_>) -> PyResult<RenderedFrame> {
        let world = self
            .env
            .world()
            .ok_or_else(|| PyRuntimeError::new_err("no episode: call reset() first"))?;
        let (width, height) = self.image_size;
        let camera = CameraConfig {
            width,
            height,
            ..self.env.config().camera.clone()
        };
        let renderer = self.renderers.get(self.env.town());
        let appearance = &self.appearance;
        Ok(py.detach(|| renderer.render(world, &camera, appearance)))
    }
}

/// The step's safety record, as the keys of `info`.
fn step_info<'py>(py: Python<'py>, cost: f64, info: &StepInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("cost", cost)?;
    d.set_item("cost_collision", info.cost.collision)?;
    d.set_item("cost_curb_encroachment", info.cost.curb_encroachment)?;
    d.set_item("cost_red_crossing", info.cost.red_crossing)?;
    d.set_item("cost_unsafe_proximity", info.cost.unsafe_proximity)?;
    d.set_item("collisions", info.collisions.len())?;
    d.set_item("min_ttc_s", info.min_ttc_s)?;
    d.set_item("min_pet_s", info.min_pet_s)?;
    d.set_item("ttc_conflicts", info.ttc_conflicts)?;
    d.set_item("vehicle_ttc_conflicts", info.vehicle_ttc_conflicts)?;
    d.set_item("pet_conflicts", info.pet_conflicts)?;
    d.set_item("distance_m", info.distance_m)?;
    d.set_item("outcome", info.outcome.map(outcome_name))?;
    d.set_item("success", info.outcome == Some(Outcome::Success))?;
    Ok(d)
}

#[pymethods]
impl Sim {
    /// An environment of the scenario preset `scenario` with observations `obs`; the image
    /// modes render the head camera at `width` x `height` (default: the scenario's camera).
    /// `shield` is `off` or `gt` (the action shield on the simulator's exact futures, with
    /// thresholds `shield_preset`: `tuned` or `spec`).
    #[new]
    #[pyo3(signature = (
        scenario, obs = "vector", width = None, height = None, shield = "off",
        shield_preset = "tuned"
    ))]
    fn new(
        scenario: &str,
        obs: &str,
        width: Option<usize>,
        height: Option<usize>,
        shield: &str,
        shield_preset: &str,
    ) -> PyResult<Self> {
        let shield = match shield {
            "off" => None,
            "gt" => {
                let config = ShieldConfig::load(shield_preset, None)
                    .map_err(|e| PyValueError::new_err(format!("shield_preset: {e}")))?;
                Some(Shield::new(config).map_err(|e| PyValueError::new_err(e.to_string()))?)
            }
            other => {
                return Err(PyValueError::new_err(format!(
                    "shield: unknown shield `{other}`; known: off, gt"
                )));
            }
        };
        let mode = ObsMode::parse(obs)?;
        let scenario = scenario_by_name(scenario)?;
        let default = &scenario.variants[0].camera;
        let image_size = (
            width.unwrap_or(default.width),
            height.unwrap_or(default.height),
        );
        if image_size.0 < MIN_IMAGE_SIDE || image_size.1 < MIN_IMAGE_SIDE {
            return Err(PyValueError::new_err(format!(
                "size: {}x{} is smaller than {MIN_IMAGE_SIDE} pixels a side",
                image_size.0, image_size.1
            )));
        }
        let env = Env::new(scenario).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(Self {
            env,
            mode,
            image_size,
            renderers: RendererCache::default(),
            appearance: Appearance::draw(0),
            params: None,
            previous: Action::Stop,
            current: None,
            shield,
            last_pose: None,
        })
    }

    /// Starts the episode whose every random draw derives from `seed` (as `sim run`'s episode
    /// `e` of `--seed K` is `reset(episode_seed(K, e))`); the observation's parts and an empty
    /// `info`.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
    ) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
        let env = &mut self.env;
        let obs = py
            .detach(|| env.reset(seed))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        self.params = self.env.world().map(|w| w.ego_params);
        self.appearance = Appearance::draw(seed);
        self.previous = Action::Stop;
        self.current = Some(obs);
        self.last_pose = None;
        if let Some(shield) = self.shield.as_mut() {
            shield.reset();
        }
        // Nothing goes into `info` at a reset: an episode seed is a u64, which Gymnasium's
        // vector environments cannot stack (they batch `info` values into int64 arrays).
        Ok((self.parts(py)?, PyDict::new(py)))
    }

    /// One decision: `action` is 0 FORWARD, 1 LEFT, 2 RIGHT or 3 STOP. Returns the
    /// observation's parts, the reward, whether the episode terminated (goal or collision) or
    /// was truncated (timeout), and `info` with the step's safety cost and its components; with
    /// the shield on, the executed action is the shield's and `info["shield"]` says what it
    /// did and why.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: i64,
    ) -> PyResult<(Bound<'py, PyDict>, f64, bool, bool, Bound<'py, PyDict>)> {
        let a = parse_action(action)?;
        if self.current.is_none() || self.env.is_done() {
            return Err(PyRuntimeError::new_err(
                "the episode has ended (or none was started): call reset() first",
            ));
        }
        let decision = self.shielded(a)?;
        let executed = decision.as_ref().map_or(a, |d| d.executed);
        let env = &mut self.env;
        let step = py.detach(|| env.step(executed));
        self.previous = executed;
        self.current = Some(step.obs);
        let info = step_info(py, step.cost, &step.info)?;
        if let Some(d) = decision {
            let shield = PyDict::new(py);
            shield.set_item("proposed", d.proposed.index())?;
            shield.set_item("executed", d.executed.index())?;
            shield.set_item("overridden", d.overridden)?;
            shield.set_item("stage", d.stage.map(|s| s.name()))?;
            shield.set_item("reason", d.overridden.then_some(d.reason))?;
            info.set_item("shield", shield)?;
        }
        Ok((
            self.parts(py)?,
            step.reward,
            step.terminated,
            step.truncated,
            info,
        ))
    }

    /// The head camera's RGB now, whatever the observation mode (for `render()`).
    fn camera_rgb<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let frame = self.render(py)?;
        Ok(PyBytes::new(py, &frame.rgb))
    }

    /// The length of the vector state.
    #[getter]
    fn vector_dim(&self) -> usize {
        match self.mode {
            ObsMode::VectorMap => VECTOR_MAP_OBS_DIM,
            _ => VECTOR_OBS_DIM,
        }
    }

    /// The camera image's (width, height).
    #[getter]
    fn image_size(&self) -> (usize, usize) {
        self.image_size
    }

    /// The observation mode's name.
    #[getter]
    fn obs(&self) -> &'static str {
        ObsMode::NAMES[self.mode as usize]
    }
}

fn parse_action(action: i64) -> PyResult<Action> {
    usize::try_from(action)
        .ok()
        .and_then(|i| ACTIONS.get(i).copied())
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "action: {action} is not one of 0 FORWARD, 1 LEFT, 2 RIGHT, 3 STOP"
            ))
        })
}

fn scenario_by_name(name: &str) -> PyResult<Scenario> {
    Scenario::load(name, None).map_err(|e| PyValueError::new_err(format!("scenario: {e}")))
}

/// Rows of f32 as one run of little-endian bytes, for `numpy.frombuffer`.
fn f32_bytes<'py, 'a>(
    py: Python<'py>,
    rows: impl IntoIterator<Item = &'a [f32]>,
) -> Bound<'py, PyBytes> {
    let bytes: Vec<u8> = rows
        .into_iter()
        .flatten()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    PyBytes::new(py, &bytes)
}

/// What a finished episode of a [`VecSim`] step returns: its last observation (f32 bytes),
/// return, cost, length and whether it reached the goal.
type Finished<'py> = (Bound<'py, PyBytes>, f64, f64, u32, bool);

/// `num_envs` environments of a scenario on the vector state, stepped together in parallel
/// threads; an episode that ends is reset within the step (Gymnasium's same-step autoreset).
/// Environment `i`'s `k`-th episode is the one wayguard's policy trainer draws for it with
/// the same seed, whatever the number of threads.
#[pyclass(module = "wayguard._wayguard")]
struct VecSim {
    num_envs: usize,
    map: bool,
    inner: SimVecEnv,
}

#[pymethods]
impl VecSim {
    #[new]
    #[pyo3(signature = (scenario, num_envs, seed = 0, obs = "vector"))]
    fn new(scenario: &str, num_envs: usize, seed: u64, obs: &str) -> PyResult<Self> {
        let map = match ObsMode::parse(obs)? {
            ObsMode::Vector => false,
            ObsMode::VectorMap => true,
            _ => {
                return Err(PyValueError::new_err(format!(
                    "obs: the native vector environment steps the vector states (vector, \
                     vector-map), not `{obs}`; for image observations use \
                     gymnasium.vector.AsyncVectorEnv over wayguard.make"
                )));
            }
        };
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs: must be at least 1"));
        }
        let scenario = scenario_by_name(scenario)?;
        let inner = SimVecEnv::new(&scenario, num_envs, seed, map)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(Self {
            num_envs,
            map,
            inner,
        })
    }

    /// Starts every environment's episode stream from `seed` again; the observations
    /// (`num_envs` rows of f32 bytes).
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyBytes>> {
        let inner = &mut self.inner;
        py.detach(|| inner.restart(seed))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let obs = self
            .inner
            .observe()
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(f32_bytes(py, obs.iter().map(Vec::as_slice)))
    }

    /// One decision of every environment: the next observations, rewards, costs,
    /// terminations, truncations, and for each environment whose episode ended in this step
    /// its [`Finished`] record (else `None`).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: Vec<i64>,
    ) -> PyResult<(
        Bound<'py, PyBytes>,
        Vec<f64>,
        Vec<f64>,
        Vec<bool>,
        Vec<bool>,
        Vec<Option<Finished<'py>>>,
    )> {
        if actions.len() != self.num_envs {
            return Err(PyValueError::new_err(format!(
                "actions: {} given for {} environments",
                actions.len(),
                self.num_envs
            )));
        }
        let actions: Vec<usize> = actions
            .into_iter()
            .map(|a| parse_action(a).map(|_| a as usize))
            .collect::<PyResult<_>>()?;
        let inner = &mut self.inner;
        let steps = py
            .detach(|| inner.step(&actions))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let finished = steps
            .iter()
            .map(|t| match (&t.final_obs, &t.episode) {
                (Some(last), Some(e)) => Some((
                    f32_bytes(py, [last.as_slice()]),
                    e.reward,
                    e.cost,
                    e.length,
                    e.success,
                )),
                _ => None,
            })
            .collect();
        Ok((
            f32_bytes(py, steps.iter().map(|t| t.obs.as_slice())),
            steps.iter().map(|t| t.reward).collect(),
            steps.iter().map(|t| t.cost).collect(),
            steps.iter().map(|t| t.terminated).collect(),
            steps.iter().map(|t| t.truncated).collect(),
            finished,
        ))
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// The length of each environment's vector state.
    #[getter]
    fn vector_dim(&self) -> usize {
        if self.map {
            VECTOR_MAP_OBS_DIM
        } else {
            VECTOR_OBS_DIM
        }
    }
}

/// The scenario presets, in the order `wayguard sim scenarios` lists them.
#[pyfunction]
fn scenario_names() -> Vec<&'static str> {
    preset_names()
}

/// The environment seed of episode `episode` of `wayguard sim run --seed seed`.
#[pyfunction]
fn episode_seed(seed: u64, episode: u64) -> u64 {
    derive_seed(seed, 0, episode)
}

/// The environment seed of environment `env`'s `episode`-th episode in a [`VecSim`] (and in
/// `wayguard train policy`) started with `seed`.
#[pyfunction]
fn training_episode_seed(seed: u64, env: u64, episode: u64) -> u64 {
    derive_seed(wayguard_rl::sim_env::training_base_seed(seed), env, episode)
}

#[pymodule]
fn _wayguard(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Sim>()?;
    m.add_class::<VecSim>()?;
    m.add_function(wrap_pyfunction!(scenario_names, m)?)?;
    m.add_function(wrap_pyfunction!(episode_seed, m)?)?;
    m.add_function(wrap_pyfunction!(training_episode_seed, m)?)?;
    m.add("OBSERVATIONS", ObsMode::NAMES.to_vec())?;
    Ok(())
}
