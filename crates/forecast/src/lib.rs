//! wayguard-forecast: the danger forecaster. From the last 16 dynamic-object masks of the head
//! camera (vehicles; people and riders) it predicts the next 12, each with a per-pixel fused
//! confidence and an epistemic uncertainty from MC dropout (design.md section 4, the thesis'
//! Algorithm 2).
//!
//! It owns the ConvGRU network ([`model`]) and its losses ([`loss`]), the sequence data
//! pipeline and its perception-outputs mode ([`data`], [`perception`]), the training loop
//! ([`train`]), model files ([`checkpoint`]), the streaming runtime ([`runtime`]), the
//! baselines behind the same [`Forecaster`] interface ([`baselines`], [`centroid_gru`]),
//! upper bounds that read the things' true motion ([`oracle`]) and the measure of how much of
//! the observed motion is the person's own turning ([`turns`]).
//!
//! It may depend on `wayguard-core` (labels, run directories), `wayguard-sim` (the
//! `wayguard-seq-1` sequence format),
//! `wayguard-vision` (the panoptic network whose outputs the perception mode trains on) and
//! `wayguard-shield` (whose [`DangerForecast`] trait every [`Forecast`] implements); `guide`,
//! `eval` and the CLI depend on it. Deep learning is burn 0.22 on the pure-Rust `flex` backend.

pub mod baselines;
pub mod centroid_gru;
pub mod checkpoint;
pub mod data;
pub mod loss;
pub mod model;
pub mod oracle;
pub mod perception;
pub mod runtime;
pub mod tracking;
pub mod train;
pub mod turns;

pub use burn::tensor::Device;
pub use model::{ForecastNet, ModelConfig};
pub use runtime::ConvGruForecaster;
pub use wayguard_shield::forecast::{DangerClass, DangerForecast};

/// Dynamic channels: 0 vehicles (car, truck, bus, motorcycle, bicycle), 1 people and riders,
/// as in the `wayguard-seq-1` files.
pub const DYNAMIC_CHANNELS: usize = wayguard_datagen::sequences::CHANNELS;
/// Optional static context channels: 0 walkable ground, 1 static obstacles.
pub const CONTEXT_CHANNELS: usize = 2;

/// Everything that can go wrong in this crate, each with what and where.
#[derive(Debug, thiserror::Error)]
pub enum ForecastError {
    /// Input that does not fit the forecaster (sizes, frame counts, values).
    #[error("{0}")]
    Input(String),
    #[error("{path}: {message}")]
    Data { path: String, message: String },
    #[error("{path}: {message}")]
    Config { path: String, message: String },
    #[error("{path}: {message}")]
    Model { path: String, message: String },
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("step {step}: loss is not finite ({what}); lower optim.lr or check the data")]
    Diverged { step: u64, what: String },
    /// The run directory: refusing to overwrite a run, resuming one, its logs.
    #[error(transparent)]
    RunDir(#[from] wayguard_core::run::RunError),
    /// The resumable part of a checkpoint: weights with their ids, the optimiser state.
    #[error(transparent)]
    Resume(#[from] wayguard_nn::ResumeError),
}

/// Serialises this crate's tests that draw from burn's device generators: it is one per
/// device and shared by every thread, so a test initialising a network unseeded while another
/// seeds and initialises would change the other's weights (the resume test compares two runs
/// bit for bit). Seeded initialisation in the library takes `wayguard_nn::device_rng_lock` as well.
#[cfg(test)]
pub(crate) fn rng_test_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

pub(crate) fn io_err(path: &std::path::Path) -> impl Fn(std::io::Error) -> ForecastError + '_ {
    move |e| ForecastError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Checks that every value of `values` is a probability; NaN fails too.
fn check_unit(what: &str, values: &[f32]) -> Result<(), ForecastError> {
    match values.iter().position(|v| !(*v >= 0.0 && *v <= 1.0)) {
        Some(i) => Err(ForecastError::Input(format!(
            "{what}: value {} at index {i} is not in [0, 1]",
            values[i]
        ))),
        None => Ok(()),
    }
}

/// Constant input planes of a model with `ego_motion`: the person's motion since the frame
/// before (see [`ego_motion_features`]).
pub const EGO_CHANNELS: usize = 3;

/// A decision's walk (1.4 m/s for 0.25 s) and turn (20 degrees): the scales that bring the
/// person's own motion to about [-1, 1].
const EGO_STEP_M: f64 = 0.35;
const EGO_TURN_RAD: f64 = 0.349;

/// The person's motion between two frames as a forecaster reads it: forward and leftward
/// displacement (metres) and heading change (radians, counter-clockwise) in the earlier
/// frame's ego frame, scaled to about [-1, 1] by a decision's walk and turn.
pub fn ego_motion_features(forward_m: f64, left_m: f64, turn_rad: f64) -> [f32; EGO_CHANNELS] {
    [
        (forward_m / EGO_STEP_M) as f32,
        (left_m / EGO_STEP_M) as f32,
        (turn_rad / EGO_TURN_RAD) as f32,
    ]
}

/// One frame of forecaster input: dynamic-object masks and, for models trained with them, the
/// static context and the person's motion since the frame before, row-major with the top row
/// first.
#[derive(Clone, Debug, PartialEq)]
pub struct MaskFrame {
    width: usize,
    height: usize,
    /// [DYNAMIC_CHANNELS, H, W] in [0, 1].
    dynamic: Vec<f32>,
    /// [CONTEXT_CHANNELS, H, W] in [0, 1].
    context: Option<Vec<f32>>,
    /// [`ego_motion_features`]; `None`: unknown, read as standing still.
    ego: Option<[f32; EGO_CHANNELS]>,
}

impl MaskFrame {
    pub fn new(
        width: usize,
        height: usize,
        dynamic: Vec<f32>,
        context: Option<Vec<f32>>,
    ) -> Result<Self, ForecastError> {
        if width == 0 || height == 0 {
            return Err(ForecastError::Input(format!(
                "mask frame of size {width}x{height}"
            )));
        }
        let n = width * height;
        if dynamic.len() != DYNAMIC_CHANNELS * n {
            return Err(ForecastError::Input(format!(
                "dynamic masks hold {} values; a {width}x{height} frame needs {}",
                dynamic.len(),
                DYNAMIC_CHANNELS * n
            )));
        }
        check_unit("dynamic masks", &dynamic)?;
        if let Some(c) = &context {
            if c.len() != CONTEXT_CHANNELS * n {
                return Err(ForecastError::Input(format!(
                    "static context holds {} values; a {width}x{height} frame needs {}",
                    c.len(),
                    CONTEXT_CHANNELS * n
                )));
            }
            check_unit("static context", c)?;
        }
        Ok(Self {
            width,
            height,
            dynamic,
            context,
            ego: None,
        })
    }

    /// A frame from 0/1 bytes `[C, H, W]` (as `wayguard_datagen::sequences` unpacks them).
    pub fn from_bits(width: usize, height: usize, bits: &[u8]) -> Result<Self, ForecastError> {
        Self::new(
            width,
            height,
            bits.iter().map(|&b| f32::from(b.min(1))).collect(),
            None,
        )
    }

    pub fn with_context(self, context: Vec<f32>) -> Result<Self, ForecastError> {
        let ego = self.ego;
        let mut f = Self::new(self.width, self.height, self.dynamic, Some(context))?;
        f.ego = ego;
        Ok(f)
    }

    /// The person's motion since the frame before ([`ego_motion_features`]); an error if a
    /// value is not finite.
    pub fn with_ego(mut self, ego: [f32; EGO_CHANNELS]) -> Result<Self, ForecastError> {
        if let Some(v) = ego.iter().find(|v| !v.is_finite()) {
            return Err(ForecastError::Input(format!(
                "ego motion value {v} is not finite"
            )));
        }
        self.ego = Some(ego);
        Ok(self)
    }

    pub fn ego(&self) -> Option<[f32; EGO_CHANNELS]> {
        self.ego
    }

    /// The person's turn since the frame before, radians counter-clockwise (0 when unknown).
    pub fn turn_rad(&self) -> f64 {
        self.ego.map_or(0.0, |e| f64::from(e[2]) * EGO_TURN_RAD)
    }

    /// The network's input planes [C, H, W]: the dynamic masks, then the static context if
    /// `context`, then [`EGO_CHANNELS`] constant planes of the ego motion (zero when unknown)
    /// if `ego`.
    pub fn input_planes(&self, context: bool, ego: bool) -> Vec<f32> {
        let n = self.width * self.height;
        let mut v = self.dynamic.clone();
        if context && let Some(c) = &self.context {
            v.extend_from_slice(c);
        }
        if ego {
            for m in self.ego.unwrap_or_default() {
                v.extend(std::iter::repeat_n(m, n));
            }
        }
        v
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    /// [DYNAMIC_CHANNELS, H, W].
    pub fn dynamic(&self) -> &[f32] {
        &self.dynamic
    }
    /// One dynamic channel, [H, W].
    pub fn channel(&self, c: usize) -> &[f32] {
        let n = self.width * self.height;
        &self.dynamic[c * n..(c + 1) * n]
    }
    pub fn context(&self) -> Option<&[f32]> {
        self.context.as_deref()
    }
}

/// The shape of a forecaster's input and output.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ForecastSpec {
    pub width: usize,
    pub height: usize,
    /// Frames of history the forecaster was built for (the batch API takes exactly these).
    pub past: usize,
    /// Future steps forecast.
    pub future: usize,
    /// Seconds between frames.
    pub step_s: f64,
    /// Whether input frames must carry static context.
    pub context: bool,
}

impl ForecastSpec {
    /// Checks one input frame against the spec.
    pub fn check_frame(&self, f: &MaskFrame) -> Result<(), ForecastError> {
        if (f.width, f.height) != (self.width, self.height) {
            return Err(ForecastError::Input(format!(
                "frame is {}x{} but the forecaster takes {}x{}",
                f.width, f.height, self.width, self.height
            )));
        }
        if self.context && f.context.is_none() {
            return Err(ForecastError::Input(
                "this forecaster was trained with static context; the frame has none".into(),
            ));
        }
        Ok(())
    }

    /// Checks a whole history for the batch API.
    pub fn check_history(&self, history: &[MaskFrame]) -> Result<(), ForecastError> {
        if history.len() != self.past {
            return Err(ForecastError::Input(format!(
                "got {} frames of history; this forecaster takes exactly {}",
                history.len(),
                self.past
            )));
        }
        history.iter().try_for_each(|f| self.check_frame(f))
    }
}

/// A forecast of the dynamic channels over `steps` future steps, from the current camera.
/// Step `k` (0-based) is `(k + 1) * step_s` seconds ahead.
#[derive(Clone, Debug, PartialEq)]
pub struct Forecast {
    width: usize,
    height: usize,
    step_s: f64,
    steps: usize,
    /// [K, DYNAMIC_CHANNELS, H, W] probabilities (the MC mean for the ConvGRU).
    masks: Vec<f32>,
    /// [K, H, W] fused confidence in [0, 1].
    confidence: Vec<f32>,
    /// [K, H, W] epistemic variance (MC dropout), in [0, 1/4].
    variance: Vec<f32>,
}

impl Forecast {
    pub fn new(
        width: usize,
        height: usize,
        step_s: f64,
        masks: Vec<f32>,
        confidence: Vec<f32>,
        variance: Vec<f32>,
    ) -> Result<Self, ForecastError> {
        let n = width * height;
        if n == 0 || !(step_s.is_finite() && step_s > 0.0) {
            return Err(ForecastError::Input(format!(
                "forecast of size {width}x{height} with step {step_s} s"
            )));
        }
        if masks.is_empty() || !masks.len().is_multiple_of(DYNAMIC_CHANNELS * n) {
            return Err(ForecastError::Input(format!(
                "forecast masks hold {} values, not a whole number of {width}x{height} steps",
                masks.len()
            )));
        }
        let steps = masks.len() / (DYNAMIC_CHANNELS * n);
        for (what, v) in [("confidence", &confidence), ("variance", &variance)] {
            if v.len() != steps * n {
                return Err(ForecastError::Input(format!(
                    "forecast {what} holds {} values; {steps} steps need {}",
                    v.len(),
                    steps * n
                )));
            }
        }
        check_unit("forecast masks", &masks)?;
        check_unit("forecast confidence", &confidence)?;
        check_unit("forecast variance", &variance)?;
        Ok(Self {
            width,
            height,
            step_s,
            steps,
            masks,
            confidence,
            variance,
        })
    }

    /// A forecast that is certain of binary masks `[K, C, H, W]` (the baselines): confidence 1
    /// and variance 0 everywhere.
    pub fn certain(
        width: usize,
        height: usize,
        step_s: f64,
        masks: Vec<f32>,
    ) -> Result<Self, ForecastError> {
        let n = (masks.len() / DYNAMIC_CHANNELS.max(1)).max(1);
        Self::new(width, height, step_s, masks, vec![1.0; n], vec![0.0; n])
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn steps(&self) -> usize {
        self.steps
    }
    pub fn step_s(&self) -> f64 {
        self.step_s
    }
    /// Probabilities of channel `c` at step `k`, [H, W].
    pub fn channel(&self, k: usize, c: usize) -> &[f32] {
        let n = self.width * self.height;
        let at = (k * DYNAMIC_CHANNELS + c) * n;
        &self.masks[at..at + n]
    }
    /// All channels of step `k`, [C, H, W].
    pub fn step_masks(&self, k: usize) -> &[f32] {
        let n = DYNAMIC_CHANNELS * self.width * self.height;
        &self.masks[k * n..(k + 1) * n]
    }
    pub fn confidence_map(&self, k: usize) -> &[f32] {
        let n = self.width * self.height;
        &self.confidence[k * n..(k + 1) * n]
    }
    pub fn variance_map(&self, k: usize) -> &[f32] {
        let n = self.width * self.height;
        &self.variance[k * n..(k + 1) * n]
    }
    /// Mean epistemic variance over the pixels of step `k`.
    pub fn mean_variance(&self, k: usize) -> f32 {
        let v = self.variance_map(k);
        (v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64) as f32
    }
}

impl DangerForecast for Forecast {
    fn width(&self) -> usize {
        self.width
    }
    fn height(&self) -> usize {
        self.height
    }
    fn steps(&self) -> usize {
        self.steps
    }
    fn step_s(&self) -> f64 {
        self.step_s
    }
    fn mask(&self, step: usize, class: DangerClass) -> &[f32] {
        match class {
            DangerClass::Vehicle => self.channel(step, 0),
            DangerClass::Person => self.channel(step, 1),
        }
    }
    fn confidence(&self, step: usize) -> &[f32] {
        self.confidence_map(step)
    }
    fn uncertainty(&self, step: usize) -> f32 {
        self.mean_variance(step)
    }
}

/// A danger forecaster: the learned ConvGRU, a baseline, or an oracle. Streaming is the
/// primary form: `push` one frame and get the forecast from everything pushed since `reset`
/// (`observe` + `predict`). `forecast` is the batch form on a whole history of exactly
/// `spec().past` frames.
pub trait Forecaster {
    /// The method's name in reports: `convgru`, `copy_last`, `const_velocity`, `centroid_gru`.
    fn name(&self) -> &'static str;
    fn spec(&self) -> &ForecastSpec;
    /// Probability above which a forecast pixel counts as occupied when it is scored as a
    /// mask; the baselines forecast 0 or 1.
    fn threshold(&self) -> f32 {
        0.5
    }
    /// Forgets every frame seen so far.
    fn reset(&mut self);
    /// Takes the next frame into the state without forecasting.
    fn observe(&mut self, frame: &MaskFrame) -> Result<(), ForecastError>;
    /// Forecasts from the frames seen so far (an error before the first).
    fn predict(&mut self) -> Result<Forecast, ForecastError>;
    /// Takes the next frame and forecasts: the runtime's call, once per camera frame.
    fn push(&mut self, frame: &MaskFrame) -> Result<Forecast, ForecastError> {
        self.observe(frame)?;
        self.predict()
    }
    /// Forecast from a whole history; leaves the forecaster as if the history had been pushed.
    fn forecast(&mut self, history: &[MaskFrame]) -> Result<Forecast, ForecastError> {
        self.spec().check_history(history)?;
        self.reset();
        for f in history {
            self.observe(f)?;
        }
        self.predict()
    }
}

pub(crate) fn no_frames_yet() -> ForecastError {
    ForecastError::Input("no frame observed yet: push at least one frame before forecasting".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_and_forecasts_are_checked_on_construction() {
        assert!(MaskFrame::new(4, 2, vec![0.0; 16], None).is_ok());
        let e = MaskFrame::new(4, 2, vec![0.0; 15], None).unwrap_err();
        assert!(e.to_string().contains("needs 16"), "{e}");
        let e = MaskFrame::new(4, 2, vec![f32::NAN; 16], None).unwrap_err();
        assert!(e.to_string().contains("not in [0, 1]"), "{e}");
        let e = MaskFrame::new(4, 2, vec![0.0; 16], Some(vec![0.0; 3])).unwrap_err();
        assert!(e.to_string().contains("static context"), "{e}");
        let f = Forecast::certain(4, 2, 0.25, vec![1.0; 16 * 3]).unwrap();
        assert_eq!(f.steps(), 3);
        assert_eq!(DangerForecast::uncertainty(&f, 2), 0.0);
        assert!(Forecast::new(4, 2, 0.25, vec![0.5; 16], vec![1.0; 7], vec![0.0; 8]).is_err());
        // The shield accepts every forecast this crate builds.
        wayguard_shield::forecast::check_forecast(&f, 4, 2).unwrap();
    }

    #[test]
    fn a_spec_rejects_wrong_histories_by_name() {
        let spec = ForecastSpec {
            width: 4,
            height: 2,
            past: 3,
            future: 2,
            step_s: 0.25,
            context: false,
        };
        let f = MaskFrame::new(4, 2, vec![0.0; 16], None).unwrap();
        let e = spec.check_history(&[f.clone(), f.clone()]).unwrap_err();
        assert!(e.to_string().contains("exactly 3"), "{e}");
        let wide = MaskFrame::new(8, 1, vec![0.0; 16], None).unwrap();
        let e = spec.check_history(&[f.clone(), f, wide]).unwrap_err();
        assert!(e.to_string().contains("8x1"), "{e}");
    }
}
