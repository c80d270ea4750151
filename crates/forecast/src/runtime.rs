//! The ConvGRU as a runtime [`Forecaster`]: it keeps the recurrent state between frames, so a
//! new frame costs one encoder step plus the 12-step rollout, not 16 re-encodings.
//!
//! **MC dropout and the fused confidence.** The N dropout masks on h3 are drawn once, from
//! `mc_seed`, when the forecaster is built: every forecast runs the same N thinned decoders,
//! so a forecast is a pure function of the history (the streaming and batch forms agree, and
//! a run replays exactly). At each rollout step the N passes give per pixel and class the
//! mean probability `p̄` (the forecast, which is also what the next step re-encodes) and the
//! population variance `σ²`; the epistemic uncertainty of a pixel is `u = max over classes of
//! σ²`, in [0, 1/4]. The fused confidence is
//!
//! `c_fused = c̄ · (1 - 4u)`,
//!
//! with `c̄` the mean of the confidence decoder over the passes (its estimate that the
//! thresholded forecast is right there): full where the passes agree, zero where they split
//! half and half. A step's scalar uncertainty is the mean of `u` over its pixels.
//!
//! Dropout is applied to the decoders' input only, not inside the recurrence: MC over the
//! whole rollout would cost N rollouts a frame, this costs N decoder passes a step (the
//! "last layers" form of MC dropout).

use crate::model::{DecoderDropout, ForecastNet, ModelConfig, Rollout, dropout_masks, turn_states};
use crate::{
    DYNAMIC_CHANNELS, Forecast, ForecastError, ForecastSpec, Forecaster, MaskFrame, no_frames_yet,
};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

pub struct ConvGruForecaster {
    net: ForecastNet,
    config: ModelConfig,
    spec: ForecastSpec,
    device: Device,
    dropout: DecoderDropout,
    states: Option<Vec<burn::tensor::Tensor<4>>>,
    last: Option<MaskFrame>,
}

impl ConvGruForecaster {
    /// Wraps a network for inference (`net` on a non-autodiff device).
    pub fn new(net: ForecastNet, config: ModelConfig, device: Device) -> Self {
        let spec = ForecastSpec {
            width: config.width,
            height: config.height,
            past: config.past,
            future: config.future,
            step_s: config.step_s,
            context: config.static_context,
        };
        let dropout = if config.mc_samples > 1 {
            let (gh, gw) = config.grid();
            let mut rng = ChaCha8Rng::seed_from_u64(config.mc_seed);
            DecoderDropout::Mc(dropout_masks(
                &mut rng,
                config.future,
                [config.mc_samples, config.hidden, gh, gw],
                config.dropout,
                &device,
            ))
        } else {
            DecoderDropout::Off
        };
        Self {
            net,
            config,
            spec,
            device,
            dropout,
            states: None,
            last: None,
        }
    }

    /// Loads a model file; `mc_samples` overrides the file's MC pass count.
    pub fn load(
        path: &Path,
        mc_samples: Option<usize>,
        device: &Device,
    ) -> Result<Self, ForecastError> {
        let (net, mut config) = crate::checkpoint::load(path, device)?;
        if let Some(n) = mc_samples {
            config.mc_samples = n;
            config.validate().map_err(|m| ForecastError::Model {
                path: path.display().to_string(),
                message: m,
            })?;
        }
        Ok(Self::new(net, config, device.clone()))
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Sets the mask threshold (see [`ModelConfig::threshold`]).
    pub fn set_threshold(&mut self, threshold: f64) {
        self.config.threshold = threshold;
    }

    fn input(&self, f: &MaskFrame) -> Tensor<4> {
        let (w, h) = (self.spec.width, self.spec.height);
        let v = f.input_planes(self.spec.context, self.config.ego_motion);
        Tensor::from_data(
            TensorData::new(v, [1, self.config.in_channels(), h, w]),
            &self.device,
        )
    }

    /// `states` carried through the person's turn (one per batch row) with
    /// `turn_compensation`; unchanged without.
    fn turned(&self, states: Vec<Tensor<4>>, turns: &[f64]) -> Vec<Tensor<4>> {
        match self.config.turn_grids(turns, turns.len(), &self.device) {
            Some(grids) => turn_states(states, &grids[0]),
            None => states,
        }
    }

    fn split(&self, f: &MaskFrame) -> (Tensor<4>, Option<Tensor<4>>) {
        let (w, h) = (self.spec.width, self.spec.height);
        let dynamic = Tensor::from_data(
            TensorData::new(f.dynamic().to_vec(), [1, DYNAMIC_CHANNELS, h, w]),
            &self.device,
        );
        let context = f.context().filter(|_| self.spec.context).map(|c| {
            Tensor::from_data(
                TensorData::new(c.to_vec(), [1, crate::CONTEXT_CHANNELS, h, w]),
                &self.device,
            )
        });
        (dynamic, context)
    }

    fn to_forecast(&self, r: Rollout) -> Result<Forecast, ForecastError> {
        let flat = |t: Tensor<4>| -> Vec<f32> {
            t.into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("float data")
        };
        let (w, h) = (self.spec.width, self.spec.height);
        let n = w * h;
        let k = r.masks.len();
        let mut masks = Vec::with_capacity(k * DYNAMIC_CHANNELS * n);
        let mut confidence = Vec::with_capacity(k * n);
        let mut variance = Vec::with_capacity(k * n);
        let vars = r.variance.unwrap_or_default();
        for (i, (m, c)) in r.masks.into_iter().zip(r.confidence).enumerate() {
            masks.extend(flat(m).into_iter().map(|v| v.clamp(0.0, 1.0)));
            let c = flat(c);
            let u = match vars.get(i) {
                Some(v) => flat(v.clone()),
                None => vec![0.0; n],
            };
            for (ci, ui) in c.iter().zip(&u) {
                let ui = ui.clamp(0.0, 0.25);
                confidence.push((ci * (1.0 - 4.0 * ui)).clamp(0.0, 1.0));
                variance.push(ui);
            }
        }
        Forecast::new(w, h, self.spec.step_s, masks, confidence, variance)
    }
}

impl Forecaster for ConvGruForecaster {
    fn name(&self) -> &'static str {
        "convgru"
    }
    fn spec(&self) -> &ForecastSpec {
        &self.spec
    }
    fn threshold(&self) -> f32 {
        self.config.threshold as f32
    }
    fn reset(&mut self) {
        self.states = None;
        self.last = None;
    }
    fn observe(&mut self, frame: &MaskFrame) -> Result<(), ForecastError> {
        self.spec.check_frame(frame)?;
        let states = self.states.take().unwrap_or_else(|| {
            self.net
                .initial_states(1, self.spec.height, self.spec.width, &self.device)
        });
        // The states cover every frame but the last, which the rollout reads first; with turn
        // compensation they are kept in the camera of the frame before the last.
        self.states = Some(match self.last.take() {
            Some(previous) => {
                let states = self.turned(states, &[previous.turn_rad()]);
                self.net.step(self.input(&previous), states)
            }
            None => states,
        });
        self.last = Some(frame.clone());
        Ok(())
    }
    fn predict(&mut self) -> Result<Forecast, ForecastError> {
        let (Some(states), Some(last)) = (&self.states, &self.last) else {
            return Err(no_frames_yet());
        };
        let (dynamic, context) = self.split(last);
        let states = self.turned(states.clone(), &[last.turn_rad()]);
        let r = self.net.rollout(
            states,
            dynamic,
            context,
            self.spec.future,
            &self.dropout,
            None,
        );
        self.to_forecast(r)
    }
    /// The batch form encodes the whole history layer by layer (one batched conv per layer for
    /// the input projections), then rolls out like `predict`.
    fn forecast(&mut self, history: &[MaskFrame]) -> Result<Forecast, ForecastError> {
        self.spec.check_history(history)?;
        let (w, h) = (self.spec.width, self.spec.height);
        let cin = self.config.in_channels();
        let mut v = Vec::with_capacity(history.len() * cin * w * h);
        for f in history {
            v.extend(f.input_planes(self.spec.context, self.config.ego_motion));
        }
        let frames = Tensor::<5>::from_data(
            TensorData::new(v, [1, history.len(), cin, h, w]),
            &self.device,
        );
        let turns: Vec<f64> = history.iter().map(MaskFrame::turn_rad).collect();
        let grids = self.config.turn_grids(&turns, 1, &self.device);
        self.states = Some(self.net.encode_all_but_last(frames, grids.as_deref()));
        self.last = history.last().cloned();
        self.predict()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baselines::tests::square_frame;

    #[test]
    fn streaming_gives_the_batch_forecast_on_the_same_history() {
        let d = Device::flex();
        let cfg = ModelConfig::tiny();
        let _rng = crate::rng_test_lock();
        let net = cfg.init(&d);
        let mut f = ConvGruForecaster::new(net, cfg.clone(), d);
        let history: Vec<MaskFrame> = (0..cfg.past as i64)
            .map(|t| square_frame(cfg.width, cfg.height, (t % 2) as usize, 3 + 2 * t, 4, 4))
            .collect();
        let batch = f.forecast(&history).unwrap();
        f.reset();
        let mut streamed = None;
        for frame in &history {
            streamed = Some(f.push(frame).unwrap());
        }
        let streamed = streamed.unwrap();
        assert_eq!(batch.steps(), cfg.future);
        for k in 0..cfg.future {
            for (a, b) in batch.step_masks(k).iter().zip(streamed.step_masks(k)) {
                assert!((a - b).abs() < 1e-5, "step {k}: {a} vs {b}");
            }
            for (a, b) in batch
                .confidence_map(k)
                .iter()
                .zip(streamed.confidence_map(k))
            {
                assert!((a - b).abs() < 1e-5, "step {k}: {a} vs {b}");
            }
        }
        // MC dropout gives some epistemic variance, and the forecast replays exactly.
        assert!(batch.mean_variance(0) > 0.0);
        assert_eq!(f.forecast(&history).unwrap(), batch);
        // The shield reads it as is.
        wayguard_shield::forecast::check_forecast(&batch, cfg.width, cfg.height).unwrap();
    }

    /// With `ego_motion` (the motion as input planes) or `turn_compensation` (the states
    /// carried through the turns) the same holds, the person's motion reaching the network: a
    /// history with other motions gives another forecast.
    #[test]
    fn a_model_that_reads_the_persons_motion_streams_as_it_forecasts() {
        let d = Device::flex();
        let reads = [
            ModelConfig {
                ego_motion: true,
                ..ModelConfig::tiny()
            },
            ModelConfig {
                turn_compensation: true,
                ..ModelConfig::tiny()
            },
        ];
        let _rng = crate::rng_test_lock();
        for cfg in reads {
            let mut f = ConvGruForecaster::new(cfg.init(&d), cfg.clone(), d.clone());
            let history = |turn: f32| -> Vec<MaskFrame> {
                (0..cfg.past as i64)
                    .map(|t| {
                        square_frame(cfg.width, cfg.height, 0, 3 + 2 * t, 4, 4)
                            .with_ego([1.0, 0.0, turn * t as f32])
                            .unwrap()
                    })
                    .collect()
            };
            let batch = f.forecast(&history(0.5)).unwrap();
            f.reset();
            let mut streamed = None;
            for frame in &history(0.5) {
                streamed = Some(f.push(frame).unwrap());
            }
            let streamed = streamed.unwrap();
            for k in 0..cfg.future {
                for (a, b) in batch
                    .confidence_map(k)
                    .iter()
                    .zip(streamed.confidence_map(k))
                {
                    assert!((a - b).abs() < 1e-5, "{cfg:?} step {k}: {a} vs {b}");
                }
                for (a, b) in batch.step_masks(k).iter().zip(streamed.step_masks(k)) {
                    assert!((a - b).abs() < 1e-5, "{cfg:?} step {k}: {a} vs {b}");
                }
            }
            let other = f.forecast(&history(-0.5)).unwrap();
            assert_ne!(other.confidence_map(0), batch.confidence_map(0), "{cfg:?}");
        }
    }

    #[test]
    fn wrong_histories_are_errors() {
        let d = Device::flex();
        let cfg = ModelConfig::tiny();
        let _rng = crate::rng_test_lock();
        let mut f = ConvGruForecaster::new(cfg.init(&d), cfg.clone(), d);
        assert!(f.predict().unwrap_err().to_string().contains("no frame"));
        let frame = square_frame(cfg.width, cfg.height, 0, 1, 1, 2);
        let e = f
            .forecast(&vec![frame.clone(); cfg.past + 1])
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("exactly {}", cfg.past)), "{e}");
        let e = f
            .push(&square_frame(8, 8, 0, 1, 1, 2))
            .unwrap_err()
            .to_string();
        assert!(e.contains("8x8"), "{e}");
    }
}
