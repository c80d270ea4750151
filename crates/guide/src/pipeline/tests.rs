use super::*;
use wayguard_forecast::ForecastSpec;
use wayguard_forecast::baselines::CopyLast;
use wayguard_render::RendererCache;
use wayguard_sim::{Env, Scenario};

fn copy_last(step_s: f64) -> Box<dyn Forecaster> {
    Box::new(CopyLast::new(ForecastSpec {
        width: 128,
        height: 64,
        past: 16,
        future: 12,
        step_s,
        context: false,
    }))
}

/// What must repeat exactly between runs (timings may not).
type Said = (Action, Option<Action>, Option<String>, Vec<String>, bool);

/// Runs `decisions` decisions of a signalized-crossing episode through a ground-truth
/// pipeline with the heuristic planner, the environment stepping on the advice, and
/// returns what was said and done.
fn episode(seed: u64, decisions: usize, config: GuideConfig) -> (Vec<Said>, LatencyReport) {
    let scenario = Scenario::load("signalized-crossing", None).unwrap();
    let mut env = Env::new(scenario).unwrap();
    let mut obs = env.reset(seed).unwrap();
    let world = env.world().unwrap();
    let params = world.ego_params;
    let step_s = world.config.timing.decision_s;
    let planner = wayguard_sim::policy::baseline("heuristic", params, 0).unwrap();
    let mut p = Pipeline::new(
        config,
        ShieldConfig::preset("tuned").unwrap(),
        params,
        PerceptionSource::GroundTruth,
        copy_last(step_s),
        Proposer::Planner(planner),
    )
    .unwrap();
    p.reset(seed);
    let appearance = Appearance::draw(seed);
    let mut renderers = RendererCache::default();
    let mut cam = env.config().camera.clone();
    (cam.width, cam.height) = (256, 130);
    let mut out = Vec::new();
    for _ in 0..decisions {
        let world = env.world().unwrap();
        let renderer = renderers.get(env.town());
        let render = renderer.render(world, &cam, &appearance);
        let frame = CameraFrame::simulated(SimView {
            render: &render,
            world,
            renderer,
            appearance: &appearance,
            observation: &obs,
        })
        .unwrap();
        let a = p.step(&frame, obs.time_s).unwrap();
        assert!(
            a.timings.stages().iter().all(Option::is_some),
            "{:?}",
            a.timings
        );
        out.push((
            a.executed,
            a.proposed,
            a.shield_reason.clone(),
            a.messages.iter().map(|m| m.text.clone()).collect(),
            a.health.available,
        ));
        let step = env.step(a.executed);
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    (out, p.latency())
}

fn offline() -> GuideConfig {
    GuideConfig::with_text("[pipeline]\nreal_time = false\n").unwrap()
}

/// Stops every time and keeps the road users it was shown.
struct Spy(std::sync::Arc<std::sync::Mutex<Vec<Vec<wayguard_sim::episode::ActorState>>>>);

impl EgoPolicy for Spy {
    fn name(&self) -> &'static str {
        "spy"
    }
    fn act(&mut self, obs: &wayguard_sim::Observation, _: &wayguard_sim::Town) -> Action {
        self.0.lock().unwrap().push(obs.actors.clone());
        Action::Stop
    }
}

/// Stops every time and keeps each raster it was handed, marking any act without a new one.
struct RasterSpy {
    seen: std::sync::Arc<std::sync::Mutex<Vec<Option<Vec<f32>>>>>,
    pending: Option<Vec<f32>>,
}

impl EgoPolicy for RasterSpy {
    fn name(&self) -> &'static str {
        "raster spy"
    }
    fn act(&mut self, _: &wayguard_sim::Observation, _: &wayguard_sim::Town) -> Action {
        self.seen.lock().unwrap().push(self.pending.take());
        Action::Stop
    }
    fn reads_raster(&self) -> bool {
        true
    }
    fn set_raster(&mut self, raster: Vec<f32>) {
        self.pending = Some(raster);
    }
}

/// Runs the pipeline with `policy` on the learned observation (ground-truth perception,
/// copy-last) for `decisions` decisions of a crowded sidewalk, the person standing still;
/// returns the road users the simulator had at each decision, and where the person stood.
fn stand_in_a_crowd(
    policy: Box<dyn EgoPolicy>,
    decisions: usize,
) -> (
    Vec<Vec<wayguard_sim::episode::ActorState>>,
    wayguard_core::math::Vec2,
) {
    let scenario = Scenario::load("crowded-sidewalk", None).unwrap();
    let mut env = Env::new(scenario).unwrap();
    let mut obs = env.reset(3).unwrap();
    let world = env.world().unwrap();
    let mut p = Pipeline::new(
        offline(),
        ShieldConfig::preset("tuned").unwrap(),
        world.ego_params,
        PerceptionSource::GroundTruth,
        copy_last(world.config.timing.decision_s),
        Proposer::Perceiving {
            policy,
            tracker: ActorTracker::default(),
        },
    )
    .unwrap();
    p.reset(3);
    let appearance = Appearance::draw(3);
    let mut renderers = RendererCache::default();
    let cam = env.config().camera.clone();
    let mut truth = Vec::new();
    for _ in 0..decisions {
        let world = env.world().unwrap();
        let renderer = renderers.get(env.town());
        let render = renderer.render(world, &cam, &appearance);
        let frame = CameraFrame::simulated(SimView {
            render: &render,
            world,
            renderer,
            appearance: &appearance,
            observation: &obs,
        })
        .unwrap();
        truth.push(obs.actors.clone());
        p.step(&frame, obs.time_s).unwrap();
        obs = env.step(Action::Stop).obs;
    }
    (truth, obs.ego.pos)
}

/// A multi-input policy on the learned observation gets, before every decision, the raster
/// of the danger field the pipeline itself builds; on a crowded sidewalk people show.
#[test]
fn a_raster_policy_reads_the_pipelines_own_field() {
    use wayguard_rl::raster::{RASTER_CHANNELS, RASTER_SIZE};
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let spy = RasterSpy {
        seen: seen.clone(),
        pending: None,
    };
    stand_in_a_crowd(Box::new(spy), 12);
    let seen = seen.lock().unwrap();
    assert_eq!(seen.len(), 12);
    let cells = RASTER_SIZE * RASTER_SIZE;
    let mut with_people = 0;
    for r in seen.iter() {
        let r = r.as_ref().expect("a raster before every decision");
        assert_eq!(r.len(), RASTER_CHANNELS * cells);
        with_people += usize::from(r[5 * cells..6 * cells].iter().any(|&v| v > 0.5));
    }
    assert!(
        with_people > 0,
        "no person in 12 rasters of a crowded sidewalk"
    );
}

#[test]
fn the_learned_observation_places_the_people_the_camera_sees() {
    let shown = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let (truth, person) = stand_in_a_crowd(Box::new(Spy(shown.clone())), 24);
    let shown = shown.lock().unwrap();
    assert_eq!(shown.len(), truth.len());
    // Each perceived walker within 12 m lies near some true one (placement under the
    // flat-ground model, blobs of people in a row merged); the tracker gives the second
    // sighting onwards a velocity.
    let mut errors = Vec::new();
    let mut moving = 0;
    for (seen, real) in shown.iter().zip(&truth) {
        for a in seen.iter().filter(|a| a.pos.distance(person) < 12.0) {
            let nearest = real
                .iter()
                .map(|r| r.pos.distance(a.pos))
                .fold(f64::INFINITY, f64::min);
            errors.push(nearest);
            moving += usize::from(a.vel.norm() > 0.1);
        }
    }
    assert!(errors.len() >= 10, "only {} sightings", errors.len());
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    assert!(
        median < 1.0,
        "median placement error {median} m: {errors:?}"
    );
    assert!(moving > 0, "no perceived walker got a velocity");
}

#[test]
fn the_same_seed_gives_the_same_advice() {
    let (a, report) = episode(7, 12, offline());
    let (b, _) = episode(7, 12, offline());
    assert_eq!(a, b);
    assert_eq!(a.len(), 12);
    assert!(a.iter().all(|s| s.4), "guidance stays available: {a:?}");
    assert_eq!((report.processed, report.dropped), (12, 0));
    assert_eq!(report.stages.len(), 8);
    assert!(report.end_to_end.p50_ms > 0.0);
    assert!(report.end_to_end.max_ms >= report.end_to_end.p95_ms);
}

/// A pipeline for recorded frames: a tiny untrained network, copy-last, FORWARD.
fn learned() -> Pipeline {
    let device = wayguard_vision::Device::flex();
    let net = wayguard_vision::ModelConfig::tiny().init(&device);
    let panoptic = Panoptic::new(net, (64, 128), device);
    let scenario = Scenario::load("signalized-crossing", None).unwrap();
    let c = &scenario.variants[0];
    let ego = EgoParams::new(&c.ego, c.timing.decision_s);
    let mut p = Pipeline::new(
        GuideConfig::default(),
        ShieldConfig::preset("tuned").unwrap(),
        ego,
        PerceptionSource::Learned(Box::new(panoptic)),
        copy_last(c.timing.decision_s),
        Proposer::Forward,
    )
    .unwrap();
    p.reset(0);
    p
}

/// 128 x 64 grey with sharp vertical stripes: an image the watchdog accepts.
fn stripes() -> Vec<u8> {
    (0..128 * 64)
        .flat_map(|i| [if (i % 128) / 4 % 2 == 0 { 60 } else { 190 }; 3])
        .collect()
}

#[test]
fn a_black_frame_stops_with_guidance_unavailable() {
    let mut p = learned();
    let black = vec![0u8; 128 * 64 * 3];
    let a = p
        .step(&CameraFrame::new(128, 64, &black).unwrap(), 0.0)
        .unwrap();
    assert_eq!(a.executed, Action::Stop);
    assert!(!a.health.available && a.proposed.is_none() && a.view.is_none());
    assert_eq!(a.messages.len(), 1);
    assert_eq!(a.messages[0].text, "stop, guidance unavailable, too dark");
    assert_eq!(a.haptics[0].pattern, crate::haptics::UNAVAILABLE);
    // Only the watchdog and the cues ran.
    assert!(a.timings.of(PipelineStage::Watchdog).is_some());
    assert!(a.timings.of(PipelineStage::Cues).is_some());
    assert!(a.timings.stages()[1..7].iter().all(Option::is_none));
    assert!(a.audio_frame().unavailable);
    // A recorded frame has no simulator: privileged stages are refused by name.
    let mut gt = learned();
    gt.perception = PerceptionSource::GroundTruth;
    let e = gt.step(&CameraFrame::new(128, 64, &black).unwrap(), 0.0);
    assert!(
        e.unwrap_err()
            .to_string()
            .contains("ground-truth perception")
    );
}

#[test]
fn a_frame_that_arrives_too_early_is_dropped_and_counted() {
    let mut p = learned();
    let rgb = stripes();
    let frame = CameraFrame::new(128, 64, &rgb).unwrap();
    let first = p.step(&frame, 10.0).unwrap();
    assert!(!first.dropped && first.proposed == Some(Action::Forward));
    // Every stage ran; an untrained network is unsure of everything, which the watchdog
    // reports as an unclear scene.
    assert!(first.timings.stages().iter().all(Option::is_some));
    assert_eq!(
        first.health.fault.as_ref().map(|f| f.spoken()),
        Some("scene unclear")
    );
    // The same instant: the pipeline is still busy with the first frame.
    let second = p.step(&frame, 10.0).unwrap();
    assert!(second.dropped && second.executed == first.executed);
    assert!(second.messages.is_empty() && second.view.is_none());
    let r = p.latency();
    assert_eq!((r.processed, r.dropped), (1, 1));
    // A frame a second later finds it idle again, and the watchdog found the gap.
    let third = p.step(&frame, 11.0).unwrap();
    assert!(!third.dropped && third.executed == Action::Stop);
    assert_eq!(
        third.health.fault.as_ref().map(|f| f.spoken()),
        Some("camera stopped")
    );
    assert_eq!(p.latency().processed, 2);
}

#[test]
fn frames_are_checked_and_percentiles_are_nearest_rank() {
    assert!(CameraFrame::new(4, 4, &[0; 47]).is_err());
    assert!(CameraFrame::new(2, 8, &[0; 48]).is_err());
    let l = Latency::of(&[5.0, 1.0, 3.0, 2.0, 4.0]);
    assert_eq!((l.frames, l.p50_ms, l.p95_ms, l.max_ms), (5, 3.0, 5.0, 5.0));
    assert_eq!(Latency::of(&[]).max_ms, 0.0);
}
