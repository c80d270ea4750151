//! What the shield reads each decision besides the logits: the danger forecast (through a
//! small trait, so that the learned forecaster, a baseline and the simulator's ground truth
//! are interchangeable) and the current static masks from perception.
//!
//! Every image is row-major, top row first, at the camera's resolution, with values in [0, 1].

use crate::ShieldError;
use serde::{Deserialize, Serialize};

/// The two classes of moving things the forecast predicts (the channels of the forecaster's
/// training masks, format `wayguard-seq-1`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DangerClass {
    /// Cars, trucks, buses, motorcycles and bicycles.
    Vehicle,
    /// People walking.
    Person,
}

impl DangerClass {
    pub const ALL: [DangerClass; 2] = [DangerClass::Vehicle, DangerClass::Person];

    pub fn name(self) -> &'static str {
        match self {
            DangerClass::Vehicle => "vehicle",
            DangerClass::Person => "person",
        }
    }
}

/// A forecast of moving things over K future steps, seen from the current camera.
///
/// Step `k` (0-based) is `(k + 1) * step_s()` seconds ahead. The forecaster's Algorithm 2
/// yields per-step masks and confidence maps; MC dropout adds an epistemic uncertainty and
/// fuses it into the confidence, which is what `confidence` returns.
pub trait DangerForecast {
    fn width(&self) -> usize;
    fn height(&self) -> usize;
    fn steps(&self) -> usize;
    fn step_s(&self) -> f64;
    /// Probability that each pixel shows a thing of `class` at step `step`.
    fn mask(&self, step: usize, class: DangerClass) -> &[f32];
    /// Fused confidence of each pixel's prediction at step `step`.
    fn confidence(&self, step: usize) -> &[f32];
    /// Mean epistemic uncertainty at step `step` (reported in the audit).
    fn uncertainty(&self, step: usize) -> f32;
    /// Road users predicted on the ground rather than in the image: a world model's tracks,
    /// which outlive the current frame (a person who walked out of view a second ago). The
    /// field marks them beside the projected masks. An image-space forecast has none.
    fn ground(&self) -> &[GroundThing] {
        &[]
    }
}

/// A road user's predicted place at one forecast step, on the ground in the person's frame
/// of this decision (x forward, y left, metres): a disc that the danger field marks with
/// `probability` (a vehicle's body is several discs along its heading).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundThing {
    pub class: DangerClass,
    /// 0-based forecast step: `(step + 1) * step_s()` seconds ahead.
    pub step: usize,
    pub centre: wayguard_core::math::Vec2,
    pub radius_m: f64,
    pub probability: f32,
}

/// An image-space forecast with a world model's ground-plane predictions beside it.
pub struct WithGround<'a> {
    pub image: &'a dyn DangerForecast,
    pub ground: Vec<GroundThing>,
}

impl DangerForecast for WithGround<'_> {
    fn width(&self) -> usize {
        self.image.width()
    }
    fn height(&self) -> usize {
        self.image.height()
    }
    fn steps(&self) -> usize {
        self.image.steps()
    }
    fn step_s(&self) -> f64 {
        self.image.step_s()
    }
    fn mask(&self, step: usize, class: DangerClass) -> &[f32] {
        self.image.mask(step, class)
    }
    fn confidence(&self, step: usize) -> &[f32] {
        self.image.confidence(step)
    }
    fn uncertainty(&self, step: usize) -> f32 {
        self.image.uncertainty(step)
    }
    fn ground(&self) -> &[GroundThing] {
        &self.ground
    }
}

/// One step of an owned forecast.
#[derive(Clone, Debug, PartialEq)]
pub struct ForecastStep {
    pub vehicle: Vec<f32>,
    pub person: Vec<f32>,
    pub confidence: Vec<f32>,
    pub uncertainty: f32,
}

/// A forecast held in memory, checked on construction.
#[derive(Clone, Debug, PartialEq)]
pub struct OwnedForecast {
    width: usize,
    height: usize,
    step_s: f64,
    steps: Vec<ForecastStep>,
}

impl OwnedForecast {
    pub fn new(
        width: usize,
        height: usize,
        step_s: f64,
        steps: Vec<ForecastStep>,
    ) -> Result<Self, ShieldError> {
        let f = Self {
            width,
            height,
            step_s,
            steps,
        };
        check_forecast(&f, width, height)?;
        Ok(f)
    }

    /// A forecast of `steps` steps that sees no moving thing, with full confidence.
    pub fn empty(
        width: usize,
        height: usize,
        step_s: f64,
        steps: usize,
    ) -> Result<Self, ShieldError> {
        let n = width * height;
        let step = ForecastStep {
            vehicle: vec![0.0; n],
            person: vec![0.0; n],
            confidence: vec![1.0; n],
            uncertainty: 0.0,
        };
        Self::new(width, height, step_s, vec![step; steps])
    }
}

impl DangerForecast for OwnedForecast {
    fn width(&self) -> usize {
        self.width
    }
    fn height(&self) -> usize {
        self.height
    }
    fn steps(&self) -> usize {
        self.steps.len()
    }
    fn step_s(&self) -> f64 {
        self.step_s
    }
    fn mask(&self, step: usize, class: DangerClass) -> &[f32] {
        match class {
            DangerClass::Vehicle => &self.steps[step].vehicle,
            DangerClass::Person => &self.steps[step].person,
        }
    }
    fn confidence(&self, step: usize) -> &[f32] {
        &self.steps[step].confidence
    }
    fn uncertainty(&self, step: usize) -> f32 {
        self.steps[step].uncertainty
    }
}

/// The current static masks from perception. `walkable + non_walkable` is the probability
/// that a pixel shows ground at all (it must not exceed 1).
#[derive(Clone, Debug, PartialEq)]
pub struct StaticMasks {
    /// Probability that each pixel shows a static obstacle (building, wall, fence, pole,
    /// vegetation, a parked vehicle...).
    pub obstacle: Vec<f32>,
    /// Probability that each pixel shows ground the person may walk on (sidewalk, crossing,
    /// terrain).
    pub walkable: Vec<f32>,
    /// Probability that each pixel shows ground the person must not walk on (the carriageway
    /// outside a crossing).
    pub non_walkable: Vec<f32>,
    /// Probability that each pixel shows ground vehicles drive on (the carriageway and its
    /// crossings).
    pub drivable: Vec<f32>,
    /// Metres, per pixel: how high above the ground the bottom of the outside of the obstacle
    /// it shows is at most; 0 for what stands on the ground (walls, poles, trunks), a parked
    /// vehicle's sills (a car's about 0.25 m), which perception knows from the class (the
    /// simulator's ground truth gives the height at which each pixel's line of sight enters a
    /// parked vehicle's outline, so that its wheels, further in, count as its side). An
    /// obstacle's base is placed where the ray under its lowest pixel comes down to this
    /// height: placed on the ground, a car's side would stand behind itself, under the car.
    pub side_bottom_m: Vec<f32>,
}

fn check_image(what: &str, values: &[f32], expected: usize) -> Result<(), ShieldError> {
    if values.len() != expected {
        return Err(ShieldError::ImageSize {
            what: what.to_owned(),
            expected,
            got: values.len(),
        });
    }
    // A branch-free pass (it vectorises; NaN fails both comparisons), then a search for the
    // culprit only when there is one.
    let ok = values
        .iter()
        .fold(true, |ok, v| ok & (*v >= 0.0) & (*v <= 1.0));
    if ok {
        return Ok(());
    }
    let (index, &value) = values
        .iter()
        .enumerate()
        .find(|(_, v)| !(**v >= 0.0 && **v <= 1.0))
        .expect("the pass above found one");
    Err(ShieldError::NotProbability {
        what: what.to_owned(),
        index,
        value,
    })
}

/// Checks a forecast against the camera's image size: step count and period, every image's
/// size and every value's range.
pub fn check_forecast(
    f: &dyn DangerForecast,
    width: usize,
    height: usize,
) -> Result<(), ShieldError> {
    if f.width() != width || f.height() != height {
        return Err(ShieldError::Invalid(format!(
            "forecast is {}x{} but the camera is {width}x{height}",
            f.width(),
            f.height()
        )));
    }
    if f.steps() == 0 || f.steps() > 256 {
        return Err(ShieldError::Invalid(format!(
            "forecast has {} steps; expected 1 to 256",
            f.steps()
        )));
    }
    if !(f.step_s().is_finite() && f.step_s() > 0.0) {
        return Err(ShieldError::Invalid(format!(
            "forecast step period must be > 0 s, got {}",
            f.step_s()
        )));
    }
    let n = width * height;
    for k in 0..f.steps() {
        for class in DangerClass::ALL {
            check_image(
                &format!("forecast step {k} {} mask", class.name()),
                f.mask(k, class),
                n,
            )?;
        }
        check_image(&format!("forecast step {k} confidence"), f.confidence(k), n)?;
        let u = f.uncertainty(k);
        if !(u.is_finite() && u >= 0.0) {
            return Err(ShieldError::Invalid(format!(
                "forecast step {k}: uncertainty must be finite and >= 0, got {u}"
            )));
        }
    }
    for (i, g) in f.ground().iter().enumerate() {
        let fine = g.step < f.steps()
            && g.centre.x.is_finite()
            && g.centre.y.is_finite()
            && g.radius_m.is_finite()
            && (0.0..=20.0).contains(&g.radius_m)
            && (0.0..=1.0).contains(&g.probability);
        if !fine {
            return Err(ShieldError::Invalid(format!(
                "forecast ground thing {i} is not a disc at a forecast step with a \
                 probability: {g:?}"
            )));
        }
    }
    Ok(())
}

/// Checks the static masks against the camera's image size and height above the ground.
pub fn check_static(
    s: &StaticMasks,
    width: usize,
    height: usize,
    camera_height_m: f64,
) -> Result<(), ShieldError> {
    check_image("static obstacle mask", &s.obstacle, width * height)?;
    check_image("walkable mask", &s.walkable, width * height)?;
    check_image("non-walkable mask", &s.non_walkable, width * height)?;
    check_image("drivable mask", &s.drivable, width * height)?;
    if s.side_bottom_m.len() != width * height {
        return Err(ShieldError::ImageSize {
            what: "side-bottom heights".to_owned(),
            expected: width * height,
            got: s.side_bottom_m.len(),
        });
    }
    // A bottom at or above the camera would never be seen from above.
    if let Some((i, v)) = s
        .side_bottom_m
        .iter()
        .enumerate()
        .find(|(_, v)| !(**v >= 0.0 && f64::from(**v) < camera_height_m))
    {
        return Err(ShieldError::Invalid(format!(
            "pixel {i}: side bottom {v} m must lie in [0, {camera_height_m}) m, below the camera"
        )));
    }
    if let Some(i) = (0..s.walkable.len()).find(|&i| s.walkable[i] + s.non_walkable[i] > 1.0 + 1e-4)
    {
        return Err(ShieldError::Invalid(format!(
            "pixel {i}: walkable {} + non-walkable {} exceeds 1",
            s.walkable[i], s.non_walkable[i]
        )));
    }
    Ok(())
}

/// Algorithm 3's mean prediction confidence: the mean over predicted objects, here the
/// confidence averaged over all steps weighted by the predicted probability of a thing at
/// each pixel; with nothing predicted, the plain mean of the confidence maps.
pub fn mean_confidence(f: &dyn DangerForecast) -> f64 {
    let (mut weighted, mut mass, mut plain, mut count) = (0.0f64, 0.0f64, 0.0f64, 0usize);
    for k in 0..f.steps() {
        let c = f.confidence(k);
        let (v, p) = (
            f.mask(k, DangerClass::Vehicle),
            f.mask(k, DangerClass::Person),
        );
        // One image's sums in f32 (they vectorise), accumulated over steps in f64.
        let (mut w, mut m, mut q) = (0.0f32, 0.0f32, 0.0f32);
        for ((&c, &v), &p) in c.iter().zip(v).zip(p) {
            let thing = (v + p).min(1.0);
            w += thing * c;
            m += thing;
            q += c;
        }
        (weighted, mass, plain) = (weighted + w as f64, mass + m as f64, plain + q as f64);
        count += c.len();
    }
    // Less than one pixel's worth of predicted things is "nothing predicted".
    if mass >= 1.0 {
        weighted / mass
    } else {
        plain / count.max(1) as f64
    }
}

/// Mean of the per-step uncertainties.
pub fn mean_uncertainty(f: &dyn DangerForecast) -> f64 {
    (0..f.steps()).map(|k| f.uncertainty(k) as f64).sum::<f64>() / f.steps().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(n: usize, v: f32, c: f32) -> ForecastStep {
        ForecastStep {
            vehicle: vec![v; n],
            person: vec![0.0; n],
            confidence: vec![c; n],
            uncertainty: 0.1,
        }
    }

    #[test]
    fn forecasts_are_checked_on_construction() {
        assert!(OwnedForecast::new(4, 2, 0.25, vec![step(8, 0.5, 1.0)]).is_ok());
        let e = OwnedForecast::new(4, 2, 0.25, vec![step(7, 0.5, 1.0)]).unwrap_err();
        assert!(e.to_string().contains("expected 8"), "{e}");
        let e = OwnedForecast::new(4, 2, 0.25, vec![step(8, f32::NAN, 1.0)]).unwrap_err();
        assert!(e.to_string().contains("vehicle mask"), "{e}");
        let e = OwnedForecast::new(4, 2, 0.25, vec![step(8, 0.5, 1.5)]).unwrap_err();
        assert!(e.to_string().contains("confidence"), "{e}");
        assert!(OwnedForecast::new(4, 2, 0.0, vec![step(8, 0.5, 1.0)]).is_err());
        assert!(OwnedForecast::new(4, 2, 0.25, vec![]).is_err());
    }

    #[test]
    fn mean_confidence_weighs_predicted_things() {
        let mut s = step(4, 0.0, 0.9);
        s.vehicle = vec![1.0, 1.0, 0.0, 0.0];
        s.confidence = vec![0.2, 0.4, 1.0, 1.0];
        let f = OwnedForecast::new(2, 2, 0.25, vec![s]).unwrap();
        assert!((mean_confidence(&f) - 0.3).abs() < 1e-6);
        let empty = OwnedForecast::new(2, 2, 0.25, vec![step(4, 0.0, 0.8)]).unwrap();
        assert!((mean_confidence(&empty) - 0.8).abs() < 1e-6);
    }
}
