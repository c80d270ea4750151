//! Multi-object tracking on the ground: one [`MotionFilter`] per road user in the
//! odometry frame (constant velocity, and CTRV for a vehicle once its heading is known), measurements assigned to tracks by a global assignment (Kuhn-Munkres) on
//! the Mahalanobis distance with a chi-square gate, as SORT (Bewley et al., "Simple Online
//! and Realtime Tracking", 2016) does on image boxes, here on the ground plane where motion is
//! linear. A track is born tentative and confirmed by repeated detections; it dies after a
//! few misses while the camera should see it, or after a time out of view that depends on its
//! class, predicting all the while with its uncertainty growing: the person a blind
//! pedestrian just passed is still there, beside them, where the camera no longer looks.

use crate::filter::{ConstantTurnRate, ConstantVelocity, MotionFilter, ellipse};
use crate::measure::{Measurement, vector};
use crate::odometry::Odometry;
use crate::{ClassModel, TrackerConfig};
use nalgebra::{Matrix2, Vector2};
use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;
use wayguard_core::Pose;
use wayguard_core::math::Vec2;
use wayguard_shield::{DangerClass, GroundProjector, GroundThing};

/// One road user followed over time.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub id: u32,
    pub class: DangerClass,
    pub filter: MotionFilter,
    /// Detections so far.
    pub hits: u32,
    pub confirmed: bool,
    /// Consecutive frames in which the camera should have seen it and did not.
    pub misses_in_view: u32,
    /// Time of the last detection, seconds.
    pub last_seen_s: f64,
}

impl Track {
    /// Position in the odometry frame.
    pub fn position(&self) -> Vec2 {
        let p = self.filter.position();
        Vec2::new(p.x, p.y)
    }
    pub fn velocity(&self) -> Vec2 {
        let v = self.filter.velocity();
        Vec2::new(v.x, v.y)
    }
}

/// The tracker with its odometry.
#[derive(Clone, Debug)]
pub struct GroundTracker {
    config: TrackerConfig,
    odometry: Odometry,
    tracks: Vec<Track>,
    next_id: u32,
    time_s: Option<f64>,
}

/// Scale of the integer costs handed to the assignment (it needs an ordered type).
const COST_SCALE: f64 = 1e4;

/// Assigns measurements to tracks of one class: for each measurement, the index of its
/// track, or `None` if no track is within the gate. Minimises the summed squared Mahalanobis
/// distance; a measurement may stay unassigned at the cost of the gate.
fn assign(
    tracks: &[&MotionFilter],
    seen: &[(Vector2<f64>, Matrix2<f64>)],
    gate: f64,
) -> Vec<Option<usize>> {
    if seen.is_empty() {
        return Vec::new();
    }
    if tracks.is_empty() {
        return vec![None; seen.len()];
    }
    // Columns: the tracks, then one "new track" column per measurement (its own at the gate's
    // cost, the others' forbidden), so that every row can be assigned and rows <= columns.
    let forbidden = (gate * COST_SCALE) as i64 * (seen.len() as i64 + 2) + 1;
    let columns = tracks.len() + seen.len();
    let mut weights = Matrix::new(seen.len(), columns, forbidden);
    for (i, (z, r)) in seen.iter().enumerate() {
        for (j, t) in tracks.iter().enumerate() {
            let d2 = t.mahalanobis2(*z, *r);
            if d2 <= gate {
                weights[(i, j)] = (d2 * COST_SCALE) as i64;
            }
        }
        weights[(i, tracks.len() + i)] = (gate * COST_SCALE) as i64;
    }
    let (_, columns_of_rows) = kuhn_munkres_min(&weights);
    columns_of_rows
        .into_iter()
        .map(|j| (j < tracks.len()).then_some(j))
        .collect()
}

impl GroundTracker {
    /// A tracker for a new walk; `seed` seeds the simulated odometry noise.
    pub fn new(config: TrackerConfig, seed: u64) -> Self {
        Self {
            odometry: Odometry::new(config.odometry, seed),
            config,
            tracks: Vec::new(),
            next_id: 0,
            time_s: None,
        }
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Forgets every track (a new walk).
    pub fn reset(&mut self, seed: u64) {
        *self = Self::new(self.config, seed);
    }

    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// The person's pose in the odometry frame.
    pub fn ego(&self) -> Pose {
        self.odometry.pose()
    }

    fn model(&self, class: DangerClass) -> &ClassModel {
        match class {
            DangerClass::Person => &self.config.person,
            DangerClass::Vehicle => &self.config.vehicle,
        }
    }

    /// One frame at `time_s`: the person moved by `motion` since the last frame (their pose
    /// now in the frame of the last one; `None`: not known, taken as standing still), and the
    /// camera, whose view `projector` gives, saw `measurements` (person's frame).
    pub fn update(
        &mut self,
        measurements: &[Measurement],
        motion: Option<Pose>,
        time_s: f64,
        projector: &GroundProjector,
    ) {
        let dt = self
            .time_s
            .map_or(0.0, |t| (time_s - t).clamp(0.0, self.config.max_gap_s));
        self.time_s = Some(time_s);
        if let Some(m) = motion {
            self.odometry.advance(m, dt);
        }
        for t in &mut self.tracks {
            t.filter = t.filter.predicted(dt);
        }
        // Measurements in the odometry frame, their covariance rotated with them.
        let heading = self.odometry.pose().heading;
        let rot = Matrix2::new(heading.cos(), -heading.sin(), heading.sin(), heading.cos());
        let world: Vec<(DangerClass, Vector2<f64>, Matrix2<f64>)> = measurements
            .iter()
            .map(|m| {
                (
                    m.class,
                    vector(self.odometry.to_world(m.position)),
                    rot * m.covariance * rot.transpose(),
                )
            })
            .collect();
        let mut matched = vec![false; self.tracks.len()];
        let mut born = Vec::new();
        for class in DangerClass::ALL {
            let track_idx: Vec<usize> = (0..self.tracks.len())
                .filter(|&j| self.tracks[j].class == class)
                .collect();
            let seen_idx: Vec<usize> = (0..world.len()).filter(|&i| world[i].0 == class).collect();
            let filters: Vec<&MotionFilter> =
                track_idx.iter().map(|&j| &self.tracks[j].filter).collect();
            let seen: Vec<(Vector2<f64>, Matrix2<f64>)> =
                seen_idx.iter().map(|&i| (world[i].1, world[i].2)).collect();
            let assignment = assign(&filters, &seen, self.config.gate_chi2);
            let model = *self.model(class);
            for (a, &i) in assignment.iter().zip(&seen_idx) {
                let (_, z, r) = world[i];
                match a {
                    Some(k) => {
                        let j = track_idx[*k];
                        let t = &mut self.tracks[j];
                        t.filter.update(z, r);
                        t.filter.cap_speed(model.max_speed_m_s);
                        t.hits += 1;
                        let turn = &self.config.vehicle_turn;
                        if let MotionFilter::ConstantVelocity(cv) = t.filter
                            && class == DangerClass::Vehicle
                            && turn.enabled
                            && t.hits >= turn.from_hits
                            && cv.velocity().norm() >= turn.from_speed_m_s
                        {
                            t.filter =
                                MotionFilter::ConstantTurnRate(ConstantTurnRate::from_velocity(
                                    &cv,
                                    turn.yaw_rate_sigma_rad_s,
                                    turn.yaw_acceleration_noise,
                                    turn.max_yaw_rate_rad_s,
                                ));
                        }
                        t.confirmed |= t.hits >= self.config.confirm_hits;
                        t.misses_in_view = 0;
                        t.last_seen_s = time_s;
                        matched[j] = true;
                    }
                    None => born.push((class, z, r, model)),
                }
            }
        }
        // Unmatched tracks: a tentative one was noise; a confirmed one is missed if the camera
        // should see it, else it is out of view and kept while its class's memory lasts.
        let odometry = &self.odometry;
        let cfg = &self.config;
        let mut kept = Vec::with_capacity(self.tracks.len() + born.len());
        for (t, m) in self.tracks.drain(..).zip(matched) {
            let mut t = t;
            let model = match t.class {
                DangerClass::Person => &cfg.person,
                DangerClass::Vehicle => &cfg.vehicle,
            };
            if !m {
                if !t.confirmed {
                    continue;
                }
                let here = odometry.to_person(t.position());
                let in_view = here.norm() <= cfg.view_range_m
                    && projector.ground_to_pixel(here).is_some_and(|(u, v)| {
                        let k = projector.intrinsics();
                        (0.0..k.width as f64).contains(&u) && (0.0..k.height as f64).contains(&v)
                    });
                if in_view {
                    t.misses_in_view += 1;
                }
                let lost = t.misses_in_view > cfg.max_misses_in_view
                    || time_s - t.last_seen_s > model.memory_s
                    || here.norm() > cfg.view_range_m + 10.0;
                if lost {
                    continue;
                }
            }
            kept.push(t);
        }
        for (class, z, r, model) in born {
            self.next_id += 1;
            kept.push(Track {
                id: self.next_id,
                class,
                filter: MotionFilter::ConstantVelocity(ConstantVelocity::new(
                    z,
                    r,
                    model.birth_speed_sigma_m_s,
                    model.acceleration_noise,
                )),
                hits: 1,
                confirmed: self.config.confirm_hits <= 1,
                misses_in_view: 0,
                last_seen_s: time_s,
            });
        }
        self.tracks = kept;
    }

    /// The confirmed tracks' predicted places over `steps` steps of `step_s`, in the
    /// person's frame now, as the discs the shield's field marks, with the probability that
    /// the track is still there, which halves every `half_life_s` out of sight.
    ///
    /// Each prediction is its body swept over its uncertainty ellipse: discs of the body's
    /// radius grown by `spread_sigmas` minor-axis deviations, strung along the major axis to
    /// `spread_sigmas` major-axis deviations either side (each spread at most
    /// `max_spread_m`). The ellipse of a walker is long along their path (their speed is the
    /// uncertain part) and narrow across it, so a walker passing at arm's length stays beside
    /// the person's path instead of swelling over it.
    pub fn forecast(&self, steps: usize, step_s: f64) -> Vec<GroundThing> {
        let Some(now) = self.time_s else {
            return Vec::new();
        };
        let f = &self.config.footprint;
        let heading = self.odometry.pose().heading;
        let mut out = Vec::new();
        for t in self.tracks.iter().filter(|t| t.confirmed) {
            let model = self.model(t.class);
            let unseen = (now - t.last_seen_s).max(0.0);
            let probability =
                (model.seen_probability * 0.5f64.powf(unseen / model.half_life_s)) as f32;
            for k in 0..steps {
                let ahead = t.filter.predicted((k + 1) as f64 * step_s);
                let p = ahead.position();
                let centre = self.odometry.to_person(Vec2::new(p.x, p.y));
                let (major, minor, angle) = ellipse(&ahead.position_covariance());
                let along_major = Vec2::from_angle(angle - heading);
                let reach_major = (f.spread_sigmas * major).min(f.max_spread_m);
                let grow = (f.spread_sigmas * minor).min(f.max_spread_m);
                let v = ahead.velocity();
                let along = Vec2::new(v.x, v.y).in_frame(heading);
                // A moving vehicle's body is a row of discs along its heading; a person's, or a
                // still vehicle's (heading unknown), one disc.
                let (radius, body) = if t.class == DangerClass::Vehicle
                    && along.norm() >= f.vehicle_heading_speed_m_s
                {
                    let reach = model.half_length_m - model.body_radius_m;
                    (model.body_radius_m, (along.normalized(), reach))
                } else {
                    (
                        model.half_length_m.max(model.body_radius_m),
                        (Vec2::new(1.0, 0.0), 0.0),
                    )
                };
                let radius = radius + grow;
                let spaced = |reach: f64| -> Vec<f64> {
                    // Discs no further apart than their radius leave no gap between them.
                    let n = (2.0 * reach / radius).ceil().max(0.0) as usize;
                    (0..=n)
                        .map(|i| {
                            if n == 0 {
                                0.0
                            } else {
                                -reach + 2.0 * reach * i as f64 / n as f64
                            }
                        })
                        .collect()
                };
                for a in spaced(body.1) {
                    for b in spaced(reach_major) {
                        out.push(GroundThing {
                            class: t.class,
                            step: k,
                            centre: centre + body.0 * a + along_major * b,
                            radius_m: radius,
                            probability,
                        });
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::Measurement;

    use crate::test_projector as projector;

    fn seen(class: DangerClass, x: f64, y: f64) -> Measurement {
        Measurement {
            class,
            position: Vec2::new(x, y),
            covariance: Matrix2::identity() * 0.01,
            cut_off: false,
        }
    }

    fn exact() -> TrackerConfig {
        TrackerConfig {
            odometry: crate::OdometryNoise::exact(),
            ..TrackerConfig::default()
        }
    }

    #[test]
    fn assignment_is_global_not_greedy_and_gated() {
        let r = Matrix2::identity() * 0.01;
        let a = MotionFilter::ConstantVelocity(ConstantVelocity::new(
            Vector2::new(0.0, 0.0),
            r,
            0.0,
            0.0,
        ));
        let b = MotionFilter::ConstantVelocity(ConstantVelocity::new(
            Vector2::new(0.5, 0.0),
            r,
            0.0,
            0.0,
        ));
        // The first measurement is nearest to b; greedy would give it b and leave the second
        // (near b only) unmatched or wrongly on a. Globally: first to a, second to b.
        let z = [
            (Vector2::new(0.3, 0.0), r),
            (Vector2::new(0.6, 0.0), r),
            (Vector2::new(9.0, 0.0), r),
        ];
        let got = assign(&[&a, &b], &z, 9.21);
        assert_eq!(got, vec![Some(0), Some(1), None]);
    }

    #[test]
    fn a_walker_is_confirmed_followed_and_given_a_velocity() {
        let mut t = GroundTracker::new(exact(), 0);
        let p = projector();
        for k in 0..12 {
            let time = k as f64 * 0.25;
            t.update(
                &[seen(DangerClass::Person, 8.0, -2.0 + 0.35 * k as f64)],
                None,
                time,
                &p,
            );
        }
        assert_eq!(t.tracks().len(), 1);
        let track = &t.tracks()[0];
        assert!(track.confirmed);
        assert_eq!(track.id, 1, "one identity throughout");
        assert!(
            track.velocity().distance(Vec2::new(0.0, 1.4)) < 0.2,
            "{:?}",
            track.velocity()
        );
    }

    #[test]
    fn a_tentative_track_that_is_not_seen_again_is_dropped() {
        let mut t = GroundTracker::new(exact(), 0);
        let p = projector();
        t.update(&[seen(DangerClass::Person, 8.0, 0.0)], None, 0.0, &p);
        t.update(&[], None, 0.25, &p);
        assert!(t.tracks().is_empty());
        assert!(t.forecast(12, 0.25).is_empty());
    }

    #[test]
    fn a_person_out_of_view_is_remembered_moving_and_fades() {
        let mut cfg = exact();
        // Uncapped, to see the uncertainty grow.
        cfg.footprint.max_spread_m = 100.0;
        let mut t = GroundTracker::new(cfg, 0);
        let p = projector();
        // A walker passes on the left, 1 m to the side, towards and past the person: seen
        // while ahead, then beside (out of the 90 degree view).
        let mut time = 0.0;
        for k in 0..8 {
            time = k as f64 * 0.25;
            t.update(
                &[seen(DangerClass::Person, 5.0 - 1.2 * time, 1.0)],
                None,
                time,
                &p,
            );
        }
        for k in 8..14 {
            time = k as f64 * 0.25;
            t.update(&[], None, time, &p);
        }
        assert_eq!(t.tracks().len(), 1, "kept out of view");
        let f = t.forecast(12, 0.25);
        assert!(!f.is_empty());
        // Now (3.25 s) at about x = 1.1, beside the person; a second on, behind them.
        let at = |k: usize| f.iter().filter(move |g| g.step == k);
        let expected = Vec2::new(5.0 - 1.2 * (time + 0.25), 1.0);
        assert!(at(0).any(|g| g.centre.distance(expected) < 0.3), "{f:?}");
        // The swept area grows with the horizon.
        let reach = |k: usize| {
            let n = at(k).count() as f64;
            let mean = at(k).fold(Vec2::new(0.0, 0.0), |s, g| s + g.centre) * (1.0 / n);
            at(k)
                .map(|g| g.centre.distance(mean) + g.radius_m)
                .fold(0.0, f64::max)
        };
        assert!(reach(11) > reach(0) + 0.5, "{} {}", reach(0), reach(11));
        assert!(at(0).all(|g| g.probability < cfg.person.seen_probability as f32));
        // Past the class's memory it is gone.
        t.update(&[], None, time + cfg.person.memory_s + 0.5, &p);
        assert!(t.tracks().is_empty());
    }

    #[test]
    fn a_person_who_should_be_in_view_and_is_not_is_dropped_after_a_few_misses() {
        let cfg = exact();
        let mut t = GroundTracker::new(cfg, 0);
        let p = projector();
        for k in 0..4 {
            t.update(
                &[seen(DangerClass::Person, 8.0, 0.0)],
                None,
                k as f64 * 0.25,
                &p,
            );
        }
        let mut k = 4;
        while !t.tracks().is_empty() {
            t.update(&[], None, k as f64 * 0.25, &p);
            k += 1;
            assert!(k < 20);
        }
        assert_eq!(k - 4, cfg.max_misses_in_view as usize + 1);
    }

    #[test]
    fn a_moving_vehicle_moves_to_ctrv_once_its_heading_is_known_and_a_person_never_does() {
        let p = projector();
        let run = |config: TrackerConfig, class: DangerClass| {
            let mut t = GroundTracker::new(config, 0);
            for k in 0..6 {
                let x = 20.0 - 3.0 * k as f64 * 0.25;
                t.update(&[seen(class, x, 4.0)], None, k as f64 * 0.25, &p);
            }
            assert_eq!(t.tracks().len(), 1);
            t.tracks()[0].filter
        };
        let mut turning = exact();
        turning.vehicle_turn.enabled = true;
        assert!(matches!(
            run(turning, DangerClass::Vehicle),
            MotionFilter::ConstantTurnRate(_)
        ));
        assert!(matches!(
            run(turning, DangerClass::Person),
            MotionFilter::ConstantVelocity(_)
        ));
        let mut straight = exact();
        straight.vehicle_turn.enabled = false;
        assert!(matches!(
            run(straight, DangerClass::Vehicle),
            MotionFilter::ConstantVelocity(_)
        ));
    }

    #[test]
    fn tracks_stay_put_in_the_world_as_the_person_turns() {
        let mut t = GroundTracker::new(exact(), 0);
        let p = projector();
        for k in 0..4 {
            t.update(
                &[seen(DangerClass::Vehicle, 10.0, 0.0)],
                None,
                k as f64 * 0.25,
                &p,
            );
        }
        // The person turns a quarter left: the parked car now lies to their right.
        t.update(
            &[],
            Some(Pose {
                pos: Vec2::new(0.0, 0.0),
                heading: std::f64::consts::FRAC_PI_2,
            }),
            1.0,
            &p,
        );
        let f = t.forecast(1, 0.25);
        assert!(
            f.iter()
                .all(|g| g.centre.distance(Vec2::new(0.0, -10.0)) < 1.0),
            "{f:?}"
        );
    }
}
