//! What the pipeline reads off perception and the forecast between its stages: the shield's
//! static masks from semantic train ids, the simulator's exact panoptic frame (ground-truth
//! perception), the hazards the cue policy and the audio track speak of, and the danger heat
//! the demo draws.

use crate::cues::Hazard;
use wayguard_core::labels;
use wayguard_forecast::{DangerForecast, MaskFrame};
use wayguard_render::{RenderedFrame, SignalShown};
use wayguard_shield::{Action, DangerClass, Decision, GroundProjector, StaticMasks};
use wayguard_vision::postprocess::{Instance, PanopticFrame};
use wayguard_vision::traffic_light::{LightState, TrafficLight};

/// The shield's static masks from Cityscapes train ids (one per pixel, at the forecast size):
/// obstacles are building, wall, fence, pole, traffic light, traffic sign and vegetation
/// (2..=8), walkable ground sidewalk and terrain (1, 9), and the road (0) is both
/// non-walkable and drivable.
///
/// Cityscapes has no crossing class: with learned perception a zebra crossing is road, so the
/// shield holds the person at the kerb rather than let them onto it (conservative: a crossing
/// needs the person's own judgement, or ground-truth scene masks, until perception learns
/// crossings). Ignored pixels (255) are none of the four, which the shield reads as unseen.
/// Vehicles (cars, trucks, buses, two-wheelers) are the forecast's, parked or not, so no
/// obstacle here has a raised side bottom.
pub fn static_masks(train_ids: &[u8]) -> StaticMasks {
    let n = train_ids.len();
    let mut m = StaticMasks {
        obstacle: vec![0.0; n],
        walkable: vec![0.0; n],
        non_walkable: vec![0.0; n],
        drivable: vec![0.0; n],
        side_bottom_m: vec![0.0; n],
    };
    for (i, &t) in train_ids.iter().enumerate() {
        match t {
            0 => {
                m.non_walkable[i] = 1.0;
                m.drivable[i] = 1.0;
            }
            1 | 9 => m.walkable[i] = 1.0,
            2..=8 => m.obstacle[i] = 1.0,
            _ => {}
        }
    }
    m
}

fn light_state(s: SignalShown) -> LightState {
    match s {
        SignalShown::Stop => LightState::Stop,
        SignalShown::Wait => LightState::Wait,
        SignalShown::Go => LightState::Go,
    }
}

/// Certain probabilities (stop, wait, go) of a known state.
fn one_hot(s: LightState) -> [f32; 3] {
    match s {
        LightState::Stop => [1.0, 0.0, 0.0],
        LightState::Wait => [0.0, 1.0, 0.0],
        LightState::Go => [0.0, 0.0, 1.0],
        LightState::Unknown => [0.0; 3],
    }
}

/// The panoptic frame perfect perception would return for a rendered frame: the simulator's
/// exact train ids and thing instances (numbered in order of first appearance, score 1,
/// centre of mass as the centre) and the exact states of the lights in view. Privileged: only
/// a simulator knows these.
pub fn ground_truth_panoptic(render: &RenderedFrame) -> PanopticFrame {
    let (w, h) = (render.width(), render.height());
    let n = w * h;
    let mut instance = vec![0u32; n];
    let mut instances: Vec<Instance> = Vec::new();
    // Sums of (row, column) per instance for the centres of mass.
    let mut sums: Vec<(f64, f64)> = Vec::new();
    let mut ids = std::collections::HashMap::new();
    for (p, &value) in render.instances.iter().enumerate().take(n) {
        // Thing pixels carry label * 1000 + k; stuff carries the plain label id.
        if value < 1000 {
            continue;
        }
        let train_id = labels::train_id(labels::label_of_instance_value(value as u32) as u8);
        if train_id == 255 {
            continue;
        }
        let id = *ids.entry(value).or_insert_with(|| {
            instances.push(Instance {
                id: instances.len() as u32 + 1,
                train_id,
                score: 1.0,
                center: (0.0, 0.0),
                area: 0,
            });
            sums.push((0.0, 0.0));
            instances.len()
        });
        instance[p] = id as u32;
        instances[id - 1].area += 1;
        sums[id - 1].0 += (p / w) as f64;
        sums[id - 1].1 += (p % w) as f64;
    }
    for (inst, (sy, sx)) in instances.iter_mut().zip(&sums) {
        let a = inst.area.max(1) as f64;
        inst.center = ((sy / a) as f32, (sx / a) as f32);
    }
    let lights = render
        .lights
        .iter()
        .map(|l| {
            let (pedestrian, vehicle) = (light_state(l.pedestrian), light_state(l.vehicle));
            TrafficLight {
                bbox: l.bbox,
                pixels: l.pixels as usize,
                pedestrian,
                vehicle,
                pedestrian_probs: one_hot(pedestrian),
                vehicle_probs: one_hot(vehicle),
            }
        })
        .collect();
    PanopticFrame {
        width: w,
        height: h,
        semantic: render.train_ids(),
        instance,
        instances,
        center_heatmap: vec![0.0; n],
        lights,
    }
}

/// A mask pixel counts as showing a thing at this probability, the thesis' predicted-danger
/// threshold (0.5).
const HOT: f32 = 0.5;
/// Blobs smaller than this (pixels at the forecast size) are not hazards: nearest-neighbour
/// downsizing leaves single-pixel speckle at edges, while a car 60 m away still covers about
/// 4 x 2 pixels of a 128 x 64 mask.
const MIN_PIXELS: usize = 3;

/// A moving thing in the current masks: one 8-connected blob of a class, placed on the
/// ground in the person's frame (x forward, y left, metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundBlob {
    pub class: DangerClass,
    pub ground: wayguard_core::math::Vec2,
}

/// The blobs of the vehicle and person channels of `mask`, each placed where its lowest row
/// meets the ground (the middle of that row's pixels, on their bottom edge): under the
/// flat-ground model only a body's ground contact projects to its true place, its upper
/// pixels land behind it. A blob whose lowest row lies above the horizon is too far to place
/// and left out; one cut off by the image's bottom edge is placed at the nearest ground in
/// view (about 2.6 m ahead), which is as near as the camera can tell.
pub fn ground_blobs(mask: &MaskFrame, projector: &GroundProjector) -> Vec<GroundBlob> {
    let (w, h) = (mask.width(), mask.height());
    let mut out = Vec::new();
    for (c, class) in [(0, DangerClass::Vehicle), (1, DangerClass::Person)] {
        let m = mask.channel(c);
        let mut seen = vec![false; w * h];
        let mut stack = Vec::new();
        for start in 0..w * h {
            if seen[start] || m[start] < HOT {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            let (mut count, mut lowest, mut cols, mut at_lowest) = (0usize, 0usize, 0usize, 0);
            while let Some(p) = stack.pop() {
                let (x, y) = (p % w, p / w);
                count += 1;
                if y > lowest || count == 1 {
                    (lowest, cols, at_lowest) = (y, 0, 0);
                }
                if y == lowest {
                    cols += x;
                    at_lowest += 1;
                }
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                        if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                            continue;
                        }
                        let q = ny as usize * w + nx as usize;
                        if !seen[q] && m[q] >= HOT {
                            seen[q] = true;
                            stack.push(q);
                        }
                    }
                }
            }
            if count < MIN_PIXELS {
                continue;
            }
            let u = cols as f64 / at_lowest as f64 + 0.5;
            if let Some(ground) = projector.pixel_to_ground(u, lowest as f64 + 1.0) {
                out.push(GroundBlob { class, ground });
            }
        }
    }
    out
}

/// The moving things in the current masks as hazards, one per [`ground_blobs`] blob.
///
/// The time to contact comes from the shield, not from the masks: the risk of the action the
/// person is told (`told`) names the first forecast step at which its swept footprint meets a
/// vehicle (or a person), with the shield's continuation of vehicles cut off by the image
/// edge; above the shield's release threshold that step's time goes to the nearest blob of
/// that class. Things the advice does not meet get no time to contact and are judged by their
/// distance alone, which keeps the speech for what the advice runs into.
pub fn hazards(
    mask: &MaskFrame,
    projector: &GroundProjector,
    decision: &Decision,
    told: Action,
    step_s: f64,
) -> Vec<Hazard> {
    let mut out: Vec<Hazard> = ground_blobs(mask, projector)
        .into_iter()
        .map(|b| Hazard {
            class: b.class,
            bearing_rad: b.ground.y.atan2(b.ground.x),
            distance_m: b.ground.norm(),
            ttc_s: None,
        })
        .collect();
    let r = &decision.risks_per_action[told.index()];
    let release = decision.thresholds.dynamic_release;
    let contacts = [
        (DangerClass::Vehicle, r.vehicle, r.vehicle_step),
        (
            DangerClass::Person,
            if r.dynamic_class == Some(DangerClass::Person) {
                r.dynamic
            } else {
                0.0
            },
            r.dynamic_step,
        ),
    ];
    for (class, risk, step) in contacts {
        let Some(k) = step.filter(|_| risk > release) else {
            continue;
        };
        if let Some(nearest) = out
            .iter_mut()
            .filter(|z| z.class == class)
            .min_by(|a, b| a.distance_m.total_cmp(&b.distance_m))
        {
            nearest.ttc_s = Some((k + 1) as f64 * step_s);
        }
    }
    out
}

/// The forecast's danger per pixel: the most probable moving thing of either class over the
/// whole horizon, weighted by the forecast's confidence (what the shield weighs too).
pub fn danger_heat(f: &dyn DangerForecast) -> Vec<f32> {
    let mut heat = vec![0.0f32; f.width() * f.height()];
    for k in 0..f.steps() {
        let conf = f.confidence(k);
        for class in DangerClass::ALL {
            for ((v, m), c) in heat.iter_mut().zip(f.mask(k, class)).zip(conf) {
                *v = v.max(m * c);
            }
        }
    }
    heat
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_core::camera::Intrinsics;
    use wayguard_shield::{ActionRisk, CameraMount, ShieldConfig};

    fn mount() -> CameraMount {
        CameraMount {
            intrinsics: Intrinsics::from_fov(128, 64, std::f64::consts::FRAC_PI_2),
            height_m: 1.6,
            pitch_rad: (-5.0f64).to_radians(),
            yaw_rad: 0.0,
        }
    }

    fn decision() -> Decision {
        Decision {
            proposed: Action::Forward,
            executed: Action::Forward,
            overridden: false,
            stage: None,
            masked_by: [None; 4],
            held: [false; 4],
            risks_per_action: Action::ALL.map(ActionRisk::clear),
            thresholds: ShieldConfig::preset("tuned").unwrap().thresholds,
            logits: [0.0; 4],
            shielded_logits: [Some(0.0); 4],
            mean_confidence: 1.0,
            mean_uncertainty: 0.0,
            aggregate_risk_m2: 0.0,
            stranded: false,
            evade: None,
            pedestrian_signal: None,
            reason: String::new(),
        }
    }

    #[test]
    fn static_masks_follow_the_train_ids() {
        let m = static_masks(&[0, 1, 2, 8, 9, 10, 13, 255]);
        assert_eq!(m.obstacle, [0., 0., 1., 1., 0., 0., 0., 0.]);
        assert_eq!(m.walkable, [0., 1., 0., 0., 1., 0., 0., 0.]);
        assert_eq!(m.non_walkable, [1., 0., 0., 0., 0., 0., 0., 0.]);
        assert_eq!(m.drivable, m.non_walkable);
    }

    #[test]
    fn blobs_become_placed_hazards_and_the_shield_gives_the_time_to_contact() {
        let (w, h) = (128, 64);
        let mut dynamic = vec![0.0f32; 2 * w * h];
        // A car right of centre whose lowest row is 20 rows below the image centre, a speck
        // of a person (too small) and a person on the left.
        for y in 45..52 {
            for x in 90..100 {
                dynamic[y * w + x] = 1.0;
            }
        }
        dynamic[w * h + 40 * w + 5] = 1.0;
        for y in 40..50 {
            for x in 20..22 {
                dynamic[w * h + y * w + x] = 1.0;
            }
        }
        let mask = MaskFrame::new(w, h, dynamic, None).unwrap();
        let projector = GroundProjector::new(&mount()).unwrap();
        let mut d = decision();
        let hz = hazards(&mask, &projector, &d, Action::Forward, 0.25);
        assert_eq!(hz.len(), 2, "{hz:?}");
        let (car, person) = (&hz[0], &hz[1]);
        assert_eq!(car.class, DangerClass::Vehicle);
        assert!(car.bearing_rad < 0.0 && person.bearing_rad > 0.0, "{hz:?}");
        assert!(car.distance_m > 2.0 && car.distance_m < 10.0, "{car:?}");
        assert!(hz.iter().all(|z| z.ttc_s.is_none()));
        d.risks_per_action[Action::Stop.index()].vehicle = 0.9;
        d.risks_per_action[Action::Stop.index()].vehicle_step = Some(3);
        let hz = hazards(&mask, &projector, &d, Action::Stop, 0.25);
        assert_eq!(hz[0].ttc_s, Some(1.0));
        assert_eq!(hz[1].ttc_s, None);
    }
}
