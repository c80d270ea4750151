//! Footprints, overlap tests, time-to-collision and arc-length paths.
//!
//! Time-to-collision follows the FHWA SSAM definition: the time until two road users touch if
//! both keep their current velocity. Walkers and the ego are discs; vehicles are oriented boxes
//! that translate without rotating over the prediction (SSAM's constant-velocity assumption).
//! A disc meets a box when the disc's centre enters the box grown by the disc's radius (their
//! Minkowski sum, a rounded rectangle), so every TTC here reduces to a ray cast.

use serde::{Deserialize, Serialize};
use wayguard_core::math::Vec2;

/// An oriented box: centre, half-extents along its own axes, heading of its x axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obb {
    pub center: Vec2,
    /// Half length (along the heading) and half width.
    pub half: Vec2,
    pub heading: f64,
}

impl Obb {
    pub fn axes(&self) -> (Vec2, Vec2) {
        let ax = Vec2::from_angle(self.heading);
        (ax, ax.perp())
    }

    /// Distance from `p` to the box (0 inside).
    pub fn distance(&self, p: Vec2) -> f64 {
        self.frame().distance(p)
    }

    /// The box with its axes evaluated, for many queries against one box.
    pub fn frame(&self) -> ObbFrame {
        let (x, y) = self.axes();
        ObbFrame {
            center: self.center,
            half: self.half,
            x,
            y,
        }
    }

    pub fn corners(&self) -> [Vec2; 4] {
        let (ax, ay) = self.axes();
        let (hx, hy) = (ax * self.half.x, ay * self.half.y);
        [
            self.center + hx + hy,
            self.center - hx + hy,
            self.center - hx - hy,
            self.center + hx - hy,
        ]
    }

    /// Radius of the circle around the centre that contains the box.
    pub fn bounding_radius(&self) -> f64 {
        self.half.norm()
    }
}

/// An oriented box with its unit axes precomputed (no trigonometry per query).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObbFrame {
    pub center: Vec2,
    pub half: Vec2,
    pub x: Vec2,
    pub y: Vec2,
}

impl ObbFrame {
    /// `p` in the box's own coordinates.
    pub fn local(&self, p: Vec2) -> Vec2 {
        let d = p - self.center;
        Vec2::new(d.dot(self.x), d.dot(self.y))
    }

    /// Distance from `p` to the box (0 inside).
    pub fn distance(&self, p: Vec2) -> f64 {
        let local = self.local(p);
        let dx = (local.x.abs() - self.half.x).max(0.0);
        let dy = (local.y.abs() - self.half.y).max(0.0);
        (dx * dx + dy * dy).sqrt()
    }
}

/// Separating-axis test for two oriented boxes.
pub fn obb_overlap(a: &Obb, b: &Obb) -> bool {
    let d = b.center - a.center;
    if d.norm() > a.bounding_radius() + b.bounding_radius() {
        return false;
    }
    let (ax, ay) = a.axes();
    let (bx, by) = b.axes();
    for axis in [ax, ay, bx, by] {
        let ra = a.half.x * ax.dot(axis).abs() + a.half.y * ay.dot(axis).abs();
        let rb = b.half.x * bx.dot(axis).abs() + b.half.y * by.dot(axis).abs();
        if d.dot(axis).abs() >= ra + rb {
            return false;
        }
    }
    true
}

/// First time t >= 0 at which the point `p + v t` is within `r` of the origin.
/// Returns 0 when it already is, `None` when it never gets there.
pub fn ray_circle(p: Vec2, v: Vec2, r: f64) -> Option<f64> {
    let c = p.norm2() - r * r;
    if c <= 0.0 {
        return Some(0.0);
    }
    let a = v.norm2();
    let b = p.dot(v);
    if a == 0.0 || b >= 0.0 {
        return None;
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    Some((-b - disc.sqrt()) / a)
}

/// First time t >= 0 at which the point `p + v t` is inside the origin-centred axis-aligned
/// box with half-extents `half` (slab method).
pub fn ray_aabb(p: Vec2, v: Vec2, half: Vec2) -> Option<f64> {
    let mut t_enter = 0.0_f64;
    let mut t_exit = f64::INFINITY;
    for (pc, vc, h) in [(p.x, v.x, half.x), (p.y, v.y, half.y)] {
        if vc == 0.0 {
            if pc.abs() > h {
                return None;
            }
        } else {
            let t0 = (-h - pc) / vc;
            let t1 = (h - pc) / vc;
            let (lo, hi) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
            t_enter = t_enter.max(lo);
            t_exit = t_exit.min(hi);
            if t_enter > t_exit {
                return None;
            }
        }
    }
    Some(t_enter)
}

/// Time to collision of two discs under constant velocities.
pub fn ttc_disc_disc(pa: Vec2, va: Vec2, ra: f64, pb: Vec2, vb: Vec2, rb: f64) -> Option<f64> {
    ray_circle(pa - pb, va - vb, ra + rb)
}

/// Time to collision of a disc (centre `p`, velocity `v`, radius `r`) and a translating box.
pub fn ttc_disc_obb(p: Vec2, v: Vec2, r: f64, b: &Obb, vb: Vec2) -> Option<f64> {
    let f = b.frame();
    let local_p = f.local(p);
    let rel_v = v - vb;
    let local_v = Vec2::new(rel_v.dot(f.x), rel_v.dot(f.y));
    let h = b.half;
    let candidates = [
        ray_aabb(local_p, local_v, Vec2::new(h.x + r, h.y)),
        ray_aabb(local_p, local_v, Vec2::new(h.x, h.y + r)),
        ray_circle(local_p - Vec2::new(h.x, h.y), local_v, r),
        ray_circle(local_p - Vec2::new(-h.x, h.y), local_v, r),
        ray_circle(local_p - Vec2::new(h.x, -h.y), local_v, r),
        ray_circle(local_p - Vec2::new(-h.x, -h.y), local_v, r),
    ];
    candidates.into_iter().flatten().reduce(f64::min)
}

/// Closest distance between segments `a0-a1` and `b0-b1`.
pub fn segment_distance(a0: Vec2, a1: Vec2, b0: Vec2, b1: Vec2) -> f64 {
    if segments_intersect(a0, a1, b0, b1) {
        return 0.0;
    }
    [
        point_segment_distance(a0, b0, b1),
        point_segment_distance(a1, b0, b1),
        point_segment_distance(b0, a0, a1),
        point_segment_distance(b1, a0, a1),
    ]
    .into_iter()
    .fold(f64::INFINITY, f64::min)
}

pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let t = if ab.norm2() > 0.0 {
        ((p - a).dot(ab) / ab.norm2()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(a + ab * t)
}

fn segments_intersect(a0: Vec2, a1: Vec2, b0: Vec2, b1: Vec2) -> bool {
    let d1 = (a1 - a0).cross(b0 - a0);
    let d2 = (a1 - a0).cross(b1 - a0);
    let d3 = (b1 - b0).cross(a0 - b0);
    let d4 = (b1 - b0).cross(a1 - b0);
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

/// A polyline parameterised by arc length: lanes are two-point paths, intersection
/// connectors are sampled Bezier curves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Path {
    points: Vec<Vec2>,
    /// Arc length at each point; `cumulative[0] == 0`.
    cumulative: Vec<f64>,
}

impl Path {
    /// A path through `points` (at least two, consecutive points distinct).
    pub fn new(points: Vec<Vec2>) -> Self {
        assert!(points.len() >= 2, "a path needs two points");
        let mut cumulative = Vec::with_capacity(points.len());
        let mut s = 0.0;
        cumulative.push(0.0);
        for w in points.windows(2) {
            s += w[0].distance(w[1]);
            cumulative.push(s);
        }
        Self { points, cumulative }
    }

    pub fn line(a: Vec2, b: Vec2) -> Self {
        Self::new(vec![a, b])
    }

    /// Cubic Bezier from `a` to `b` with control points `ca`, `cb`, sampled at `n` segments.
    pub fn bezier(a: Vec2, ca: Vec2, cb: Vec2, b: Vec2, n: usize) -> Self {
        let pts = (0..=n)
            .map(|i| {
                let t = i as f64 / n as f64;
                let u = 1.0 - t;
                a * (u * u * u) + ca * (3.0 * u * u * t) + cb * (3.0 * u * t * t) + b * (t * t * t)
            })
            .collect();
        Self::new(pts)
    }

    pub fn length(&self) -> f64 {
        *self.cumulative.last().expect("non-empty")
    }

    pub fn points(&self) -> &[Vec2] {
        &self.points
    }

    pub fn start(&self) -> Vec2 {
        self.points[0]
    }

    pub fn end(&self) -> Vec2 {
        *self.points.last().expect("non-empty")
    }

    fn segment_at(&self, s: f64) -> usize {
        let n = self.points.len() - 1;
        match self.cumulative.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(i) => i.min(n - 1),
            Err(i) => i.saturating_sub(1).min(n - 1),
        }
    }

    /// Position and heading at arc length `s` (clamped to the path, extrapolated linearly
    /// beyond its ends so that a vehicle slightly past the end stays on the tangent).
    pub fn pose_at(&self, s: f64) -> (Vec2, f64) {
        let (p, dir) = self.point_and_direction_at(s);
        (p, dir.angle())
    }

    /// Position and unit tangent at arc length `s` (see [`Path::pose_at`]).
    pub fn point_and_direction_at(&self, s: f64) -> (Vec2, Vec2) {
        let i = self.segment_at(s);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = b - a;
        let dir = seg * (1.0 / (self.cumulative[i + 1] - self.cumulative[i]));
        (a + dir * (s - self.cumulative[i]), dir)
    }

    pub fn point_at(&self, s: f64) -> Vec2 {
        self.pose_at(s).0
    }

    /// Arc length of the closest point to `p` and the signed lateral offset (left positive).
    pub fn project(&self, p: Vec2) -> (f64, f64) {
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for (i, w) in self.points.windows(2).enumerate() {
            let ab = w[1] - w[0];
            let len2 = ab.norm2();
            let t = ((p - w[0]).dot(ab) / len2).clamp(0.0, 1.0);
            let q = w[0] + ab * t;
            let d = p.distance(q);
            if d < best.0 {
                let side = ab.cross(p - w[0]).signum();
                best = (d, self.cumulative[i] + t * len2.sqrt(), side * d);
            }
        }
        (best.1, best.2)
    }

    /// Smallest distance between this path and `other`.
    pub fn distance_to(&self, other: &Path) -> f64 {
        let mut best = f64::INFINITY;
        for a in self.points.windows(2) {
            for b in other.points.windows(2) {
                best = best.min(segment_distance(a[0], a[1], b[0], b[1]));
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayguard_core::math::PI;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn head_on_discs_meet_when_gap_closes() {
        // 10 m apart centre to centre, radii 0.3 + 0.3, closing at 1.4 + 1.4 m/s.
        let t = ttc_disc_disc(
            Vec2::new(0.0, 0.0),
            Vec2::new(1.4, 0.0),
            0.3,
            Vec2::new(10.0, 0.0),
            Vec2::new(-1.4, 0.0),
            0.3,
        )
        .unwrap();
        assert!(close(t, (10.0 - 0.6) / 2.8), "{t}");
    }

    #[test]
    fn diverging_discs_have_no_ttc() {
        let t = ttc_disc_disc(
            Vec2::ZERO,
            Vec2::new(-1.0, 0.0),
            0.3,
            Vec2::new(5.0, 0.0),
            Vec2::new(1.0, 0.0),
            0.3,
        );
        assert_eq!(t, None);
        // Parallel, same speed: never closer.
        let t = ttc_disc_disc(
            Vec2::ZERO,
            Vec2::new(1.0, 0.0),
            0.3,
            Vec2::new(0.0, 2.0),
            Vec2::new(1.0, 0.0),
            0.3,
        );
        assert_eq!(t, None);
    }

    #[test]
    fn overlapping_discs_have_zero_ttc() {
        let t = ttc_disc_disc(
            Vec2::ZERO,
            Vec2::ZERO,
            0.3,
            Vec2::new(0.5, 0.0),
            Vec2::ZERO,
            0.3,
        );
        assert_eq!(t, Some(0.0));
    }

    #[test]
    fn pedestrian_crossing_in_front_of_car_at_right_angles() {
        // Car 4.5 x 1.8 m heading +x at 10 m/s, centre at x = -20. Pedestrian (r 0.3) walks
        // +y at 1.5 m/s from y = -3 towards the car's path at x = 0.
        let car = Obb {
            center: Vec2::new(-20.0, 0.0),
            half: Vec2::new(2.25, 0.9),
            heading: 0.0,
        };
        let vcar = Vec2::new(10.0, 0.0);
        let t = ttc_disc_obb(Vec2::new(0.0, -3.0), Vec2::new(0.0, 1.5), 0.3, &car, vcar).unwrap();
        // In the car's frame the pedestrian moves (-10, 1.5) from (20, -3); the rounded box
        // has half-extents 2.55 (x, grown) and 1.2 (y, grown). The y slab is entered at
        // t = (3 - 1.2) / 1.5 = 1.2 s, when x = 20 - 12 = 8 > 2.55: no contact yet. The x slab
        // is entered at t = (20 - 2.55) / 10 = 1.745 s, when y = -3 + 2.6175 = -0.3825,
        // inside |y| <= 0.9: contact with the car's front face.
        assert!(close(t, (20.0 - 2.55) / 10.0), "{t}");
    }

    #[test]
    fn pedestrian_passing_behind_the_car_has_no_ttc() {
        let car = Obb {
            center: Vec2::new(0.0, 0.0),
            half: Vec2::new(2.25, 0.9),
            heading: 0.0,
        };
        // Pedestrian crosses 5 m behind a car driving away.
        let t = ttc_disc_obb(
            Vec2::new(-8.0, -3.0),
            Vec2::new(0.0, 1.5),
            0.3,
            &car,
            Vec2::new(10.0, 0.0),
        );
        assert_eq!(t, None);
    }

    #[test]
    fn disc_hits_rotated_box_corner() {
        let b = Obb {
            center: Vec2::ZERO,
            half: Vec2::new(1.0, 1.0),
            heading: PI / 4.0,
        };
        // The box's corner points along +x at distance sqrt(2).
        let t = ttc_disc_obb(
            Vec2::new(5.0, 0.0),
            Vec2::new(-1.0, 0.0),
            0.5,
            &b,
            Vec2::ZERO,
        )
        .unwrap();
        assert!(close(t, 5.0 - 2f64.sqrt() - 0.5), "{t}");
    }

    #[test]
    fn box_overlap_by_separating_axes() {
        let a = Obb {
            center: Vec2::ZERO,
            half: Vec2::new(2.0, 1.0),
            heading: 0.0,
        };
        let b = Obb {
            center: Vec2::new(3.5, 0.0),
            half: Vec2::new(2.0, 1.0),
            heading: 0.0,
        };
        assert!(obb_overlap(&a, &b));
        let c = Obb {
            center: Vec2::new(4.1, 0.0),
            half: Vec2::new(2.0, 1.0),
            heading: 0.0,
        };
        assert!(!obb_overlap(&a, &c));
        // Rotated a quarter turn, the long axis is vertical: it reaches 2 m above its centre.
        let d = Obb {
            center: Vec2::new(0.0, 3.1),
            half: Vec2::new(2.0, 1.0),
            heading: PI / 2.0,
        };
        assert!(!obb_overlap(&a, &d));
        let e = Obb {
            center: Vec2::new(0.0, 2.9),
            half: Vec2::new(2.0, 1.0),
            heading: PI / 2.0,
        };
        assert!(obb_overlap(&a, &e));
    }

    #[test]
    fn path_arc_length_and_projection() {
        let p = Path::new(vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(10.0, 0.0),
            Vec2::new(10.0, 5.0),
        ]);
        assert!(close(p.length(), 15.0));
        let (q, h) = p.pose_at(12.0);
        assert!((q - Vec2::new(10.0, 2.0)).norm() < 1e-12);
        assert!(close(h, PI / 2.0));
        let (s, lat) = p.project(Vec2::new(4.0, 1.0));
        assert!(close(s, 4.0) && close(lat, 1.0));
        let (s, lat) = p.project(Vec2::new(11.0, 3.0));
        assert!(close(s, 13.0) && close(lat, -1.0));
    }

    mod properties {
        use super::super::*;
        use proptest::prelude::*;

        fn v2() -> impl Strategy<Value = Vec2> {
            (-20.0..20.0f64, -20.0..20.0f64).prop_map(|(x, y)| Vec2::new(x, y))
        }

        proptest! {
            /// TTC is exactly the first time of contact: touching then, apart just before, and
            /// never touching when there is no TTC.
            #[test]
            fn disc_disc_ttc_is_first_contact(pa in v2(), va in v2(), pb in v2(), vb in v2(), ra in 0.1..1.0f64, rb in 0.1..1.0f64) {
                let dist = |t: f64| (pa + va * t).distance(pb + vb * t);
                match ttc_disc_disc(pa, va, ra, pb, vb, rb) {
                    Some(t) if t > 0.0 => {
                        prop_assert!((dist(t) - (ra + rb)).abs() < 1e-6);
                        prop_assert!(dist(t * 0.999) > ra + rb - 1e-6);
                    }
                    Some(_) => prop_assert!(dist(0.0) <= ra + rb + 1e-9),
                    None => {
                        for k in 0..200 {
                            prop_assert!(dist(k as f64 * 0.5) > ra + rb - 1e-9);
                        }
                    }
                }
            }

            #[test]
            fn disc_box_ttc_is_first_contact(p in v2(), v in v2(), c in v2(), vb in v2(), r in 0.1..1.0f64,
                                             hx in 0.3..6.0f64, hy in 0.3..2.0f64, heading in -3.2..3.2f64) {
                let b0 = Obb { center: c, half: Vec2::new(hx, hy), heading };
                let gap = |t: f64| Obb { center: c + vb * t, ..b0 }.distance(p + v * t) - r;
                match ttc_disc_obb(p, v, r, &b0, vb) {
                    Some(t) if t > 0.0 => {
                        prop_assert!(gap(t).abs() < 1e-6, "gap at ttc {}", gap(t));
                        prop_assert!(gap(t * 0.999) > -1e-6);
                    }
                    Some(_) => prop_assert!(gap(0.0) <= 1e-9),
                    None => {
                        for k in 0..200 {
                            prop_assert!(gap(k as f64 * 0.5) > -1e-9);
                        }
                    }
                }
            }
        }
    }
}
