//! Ground-plane measurements from a panoptic frame: every thing instance of a moving class
//! becomes a point on the ground in the person's frame (x forward, y left), with a
//! covariance, through the camera model.
//!
//! An instance stands where its lowest visible pixels meet the ground under the flat-ground
//! model (the shield's field places obstacle bases the same way): exact for a body that
//! touches the ground level the person stands on, about 10 % of the distance off across a
//! kerb. A person cut off by the image's bottom edge (nearer than about 2.6 m, where the
//! camera sees no ground) is placed at the distance their apparent width gives
//! (`DangerField`'s `cut_off_people` rule); a vehicle cut off there stands where its lowest
//! visible row meets the ground, less certain along the line of sight (the shield's field
//! also continues it to the person). A vehicle's lowest pixels are its near side: its centre
//! is taken half a body width further along the line of sight.
//!
//! Pixels are grouped by class channel and instance id (8-connected), so an instance split
//! by an occluder gives two measurements, and the semantic-only pixels of a class (no
//! instance id) form blobs of their own.

use crate::MeasurementConfig;
use nalgebra::{Matrix2, Vector2};
use wayguard_core::math::{PI, Vec2, sin, wrap_angle};
use wayguard_shield::{DangerClass, GroundProjector};
use wayguard_vision::postprocess::PanopticFrame;

/// One road user seen now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    pub class: DangerClass,
    /// Where it stands, person's frame, metres.
    pub position: Vec2,
    /// Covariance of `position`, person's frame, square metres.
    pub covariance: Matrix2<f64>,
    /// Whether the image's edge cut it off (its place is then less certain).
    pub cut_off: bool,
}

/// The danger class of a Cityscapes train id: person and rider walk; car, truck, bus, train,
/// motorcycle and bicycle drive (the forecaster's two channels).
pub fn class_of_train_id(train_id: u8) -> Option<DangerClass> {
    match train_id {
        11 | 12 => Some(DangerClass::Person),
        13..=18 => Some(DangerClass::Vehicle),
        _ => None,
    }
}

/// What a connected group of pixels of one class and instance spans.
#[derive(Clone, Copy, Debug)]
struct Blob {
    class: DangerClass,
    pixels: usize,
    lowest: usize,
    /// Sum, minimum and maximum of the columns of the pixels in the lowest row.
    lowest_sum: usize,
    lowest_count: usize,
    lowest_min: usize,
    lowest_max: usize,
    touches_side: bool,
}

fn blobs(frame: &PanopticFrame) -> Vec<Blob> {
    let (w, h) = (frame.width, frame.height);
    let n = w * h;
    let key = |i: usize| class_of_train_id(frame.train_id_at(i)).map(|c| (c, frame.instance[i]));
    let mut seen = vec![false; n];
    let mut stack = Vec::new();
    let mut out = Vec::new();
    for start in 0..n {
        if seen[start] {
            continue;
        }
        let Some(k) = key(start) else {
            continue;
        };
        seen[start] = true;
        stack.push(start);
        let mut b = Blob {
            class: k.0,
            pixels: 0,
            lowest: start / w,
            lowest_sum: 0,
            lowest_count: 0,
            lowest_min: usize::MAX,
            lowest_max: 0,
            touches_side: false,
        };
        while let Some(p) = stack.pop() {
            let (x, y) = (p % w, p / w);
            b.pixels += 1;
            b.touches_side |= x == 0 || x + 1 == w;
            if y > b.lowest {
                (b.lowest, b.lowest_sum, b.lowest_count) = (y, 0, 0);
                (b.lowest_min, b.lowest_max) = (usize::MAX, 0);
            }
            if y == b.lowest {
                b.lowest_sum += x;
                b.lowest_count += 1;
                b.lowest_min = b.lowest_min.min(x);
                b.lowest_max = b.lowest_max.max(x);
            }
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let q = ny as usize * w + nx as usize;
                    if !seen[q] && key(q) == Some(k) {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
        }
        out.push(b);
    }
    out
}

/// Covariance of a point at `p` with `range` and `cross` standard deviations along and
/// across its line of sight.
fn sight_covariance(p: Vec2, range: f64, cross: f64) -> Matrix2<f64> {
    let bearing = p.y.atan2(p.x);
    let (c, s) = (bearing.cos(), bearing.sin());
    let rot = Matrix2::new(c, -s, s, c);
    rot * Matrix2::new(range * range, 0.0, 0.0, cross * cross) * rot.transpose()
}

/// The measurements of a panoptic frame seen through `projector` (the camera of that frame,
/// at any resolution: pixel positions are scaled to it).
pub fn measurements(
    frame: &PanopticFrame,
    projector: &GroundProjector,
    cfg: &MeasurementConfig,
) -> Vec<Measurement> {
    let k = projector.intrinsics();
    let (sx, sy) = (
        k.width as f64 / frame.width as f64,
        k.height as f64 / frame.height as f64,
    );
    // Angular size of one frame pixel, for the error across the line of sight.
    let pixel_rad = sx / k.fx;
    let min_pixels =
        (cfg.min_pixels_512x260 * (frame.width * frame.height) as f64 / (512.0 * 260.0)).max(1.0);
    let mut out = Vec::new();
    for b in blobs(frame) {
        if (b.pixels as f64) < min_pixels {
            continue;
        }
        let bottom_cut = b.lowest + 1 == frame.height;
        let v = (b.lowest + 1) as f64 * sy;
        let centre_u = (b.lowest_sum as f64 / b.lowest_count as f64 + 0.5) * sx;
        let cross_extra = if b.touches_side {
            // Part of the body is out of view: its centre is off by up to half its width.
            match b.class {
                DangerClass::Person => 0.3,
                DangerClass::Vehicle => 1.5,
            }
        } else {
            0.0
        };
        let measured = if bottom_cut && b.class == DangerClass::Person {
            // The bottom row's ground points at the run's edges give its azimuths; an upright
            // body of radius r seen across 2a has its axis r / sin a away.
            let left = projector.pixel_to_ground(b.lowest_min as f64 * sx, v - 0.5 * sy);
            let right = projector.pixel_to_ground((b.lowest_max + 1) as f64 * sx, v - 0.5 * sy);
            let (Some(l), Some(r)) = (left, right) else {
                continue;
            };
            let span = wrap_angle(l.angle() - r.angle()).abs();
            let half = if b.touches_side { span } else { 0.5 * span };
            let axis = cfg.person_radius_m / sin(half.clamp(1e-6, PI / 2.0));
            let bottom_distance = 0.5 * (l.norm() + r.norm());
            let distance = axis.min(bottom_distance);
            let bearing = wrap_angle(0.5 * (l.angle() + r.angle()));
            let p = Vec2::from_angle(bearing) * distance;
            let cross = cfg.cross_sigma_m + distance * cfg.cross_sigma_px * pixel_rad;
            Measurement {
                class: b.class,
                position: p,
                covariance: sight_covariance(
                    p,
                    cfg.range_sigma_m + cfg.cut_off_range_sigma_fraction * distance,
                    cross + cross_extra,
                ),
                cut_off: true,
            }
        } else {
            if bottom_cut && !cfg.cut_off_vehicles {
                continue;
            }
            // Where the lowest pixels meet the ground. A vehicle the bottom edge cuts off
            // covers the nearest ground the camera sees below it (the middle of the last row),
            // so its near side is at most there, and its place is known to the cut-off
            // fraction of its distance: a car pulling out beside the person is tracked, and so
            // has a velocity, from the first frame it covers the image's bottom edge.
            let row = if bottom_cut { v - 0.5 * sy } else { v };
            let Some(contact) = projector.pixel_to_ground(centre_u, row) else {
                continue;
            };
            let d = contact.norm();
            if d > cfg.max_range_m {
                continue;
            }
            let p = match b.class {
                DangerClass::Person => contact,
                DangerClass::Vehicle => contact + contact.normalized() * cfg.vehicle_half_width_m,
            };
            let range = if bottom_cut {
                cfg.range_sigma_m + cfg.cut_off_range_sigma_fraction * p.norm()
            } else {
                cfg.range_sigma_m + cfg.range_sigma_fraction * d
            };
            let cross = cfg.cross_sigma_m + d * cfg.cross_sigma_px * pixel_rad;
            Measurement {
                class: b.class,
                position: p,
                covariance: sight_covariance(p, range, cross + cross_extra),
                cut_off: bottom_cut || b.touches_side,
            }
        };
        out.push(measured);
    }
    out
}

/// `v` as a nalgebra vector.
pub fn vector(v: Vec2) -> Vector2<f64> {
    Vector2::new(v.x, v.y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_vision::postprocess::Instance;

    use crate::test_projector as projector;

    /// A 512 x 256 frame with `boxes` of (train id, x0, y0, x1, y1), each its own instance.
    fn frame(boxes: &[(u8, usize, usize, usize, usize)]) -> PanopticFrame {
        let (w, h) = (512, 256);
        let mut f = PanopticFrame {
            width: w,
            height: h,
            semantic: vec![0; w * h],
            instance: vec![0; w * h],
            instances: Vec::new(),
            center_heatmap: vec![0.0; w * h],
            lights: Vec::new(),
        };
        for (i, &(train_id, x0, y0, x1, y1)) in boxes.iter().enumerate() {
            f.instances.push(Instance {
                id: i as u32 + 1,
                train_id,
                score: 1.0,
                center: (0.0, 0.0),
                area: (x1 - x0) * (y1 - y0),
            });
            for y in y0..y1 {
                for x in x0..x1 {
                    f.semantic[y * w + x] = train_id;
                    f.instance[y * w + x] = i as u32 + 1;
                }
            }
        }
        f
    }

    #[test]
    fn a_person_stands_where_their_feet_meet_the_ground() {
        let p = projector();
        // Feet 6 m ahead on the axis: find the row, then draw a person whose bottom is there.
        let (u, v) = p.ground_to_pixel(Vec2::new(6.0, 0.0)).unwrap();
        let (bx, by) = ((u * 4.0) as usize, (v * 4.0).round() as usize);
        let m = measurements(
            &frame(&[(11, bx - 6, by - 60, bx + 6, by)]),
            &p,
            &MeasurementConfig::default(),
        );
        assert_eq!(m.len(), 1);
        assert_eq!(m[0].class, DangerClass::Person);
        assert!(
            m[0].position.distance(Vec2::new(6.0, 0.0)) < 0.1,
            "{:?}",
            m[0]
        );
        // More uncertain along the line of sight than across it.
        assert!(m[0].covariance[(0, 0)] > m[0].covariance[(1, 1)]);
        assert!(!m[0].cut_off);
    }

    #[test]
    fn a_person_cut_off_below_is_placed_by_width_and_a_cut_off_vehicle_by_the_nearest_ground() {
        let p = projector();
        // A body of radius 0.25 m whose axis is 1.2 m ahead spans 2 asin(0.25 / 1.2) = 24
        // degrees: 2 x 256 tan 12 = 109 of 512 columns at the image's centre (fx 256).
        let m = measurements(
            &frame(&[(11, 201, 150, 311, 256), (13, 20, 200, 120, 256)]),
            &p,
            &MeasurementConfig {
                person_radius_m: 0.25,
                ..MeasurementConfig::default()
            },
        );
        assert_eq!(m.len(), 2, "{m:?}");
        assert!(m.iter().all(|m| m.cut_off));
        let person = m.iter().find(|m| m.class == DangerClass::Person).unwrap();
        assert!((person.position.norm() - 1.2).abs() < 0.15, "{person:?}");
        // The car covers the bottom edge on the left: it stands beyond the nearest ground the
        // camera sees there (about 36 degrees left), and is far less certain along the line
        // of sight than across it.
        let car = m.iter().find(|m| m.class == DangerClass::Vehicle).unwrap();
        let bottom = p.pixel_to_ground(17.5, 63.9).unwrap();
        assert!(car.position.norm() > bottom.norm(), "{car:?} {bottom:?}");
        assert!(
            car.position.y > 0.0 && car.position.angle() > 0.5,
            "{car:?}"
        );
        let (major, minor, _) = crate::filter::ellipse(&car.covariance);
        assert!(major > 3.0 * minor, "{car:?}");
        // Switched off, the cut-off car is left to the shield.
        let without = measurements(
            &frame(&[(11, 201, 150, 311, 256), (13, 20, 200, 120, 256)]),
            &p,
            &MeasurementConfig {
                cut_off_vehicles: false,
                ..MeasurementConfig::default()
            },
        );
        assert_eq!(without.len(), 1);
        assert_eq!(without[0].class, DangerClass::Person);
    }

    #[test]
    fn specks_and_stuff_are_no_measurements_and_a_vehicle_centre_lies_beyond_its_side() {
        let p = projector();
        let (u, v) = p.ground_to_pixel(Vec2::new(10.0, 2.0)).unwrap();
        let (bx, by) = ((u * 4.0) as usize, (v * 4.0).round() as usize);
        let m = measurements(
            &frame(&[
                (13, bx - 20, by - 30, bx + 20, by),
                (11, 10, 10, 12, 12),
                (0, 300, 100, 400, 200),
            ]),
            &p,
            &MeasurementConfig::default(),
        );
        assert_eq!(m.len(), 1, "{m:?}");
        assert_eq!(m[0].class, DangerClass::Vehicle);
        let contact = Vec2::new(10.0, 2.0);
        assert!(m[0].position.norm() > contact.norm() + 0.5);
    }
}
