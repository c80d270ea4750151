//! The things' meshes: labels, instances, sizes against their footprints, and bit-identical
//! builds.

use super::*;
use wayguard_core::labels;

const THINGS: [u8; 7] = [
    id::PERSON,
    id::RIDER,
    id::CAR,
    id::TRUCK,
    id::BUS,
    id::MOTORCYCLE,
    id::BICYCLE,
];

fn obstacle_of(kind: ObstacleKind, shape: Shape, height: f64, style: u32) -> Obstacle {
    Obstacle {
        kind,
        shape,
        height,
        style,
    }
}

fn disc(x: f64, y: f64, r: f64) -> Shape {
    Shape::Disc {
        center: Vec2::new(x, y),
        radius: r,
    }
}

fn boxed(x: f64, y: f64, hx: f64, hy: f64, heading: f64) -> Shape {
    Shape::Box(Obb {
        center: Vec2::new(x, y),
        half: Vec2::new(hx, hy),
        heading,
    })
}

fn sample_obstacles() -> Vec<Obstacle> {
    vec![
        obstacle_of(
            ObstacleKind::Building,
            boxed(10.0, 20.0, 8.0, 6.0, 0.0),
            18.0,
            5,
        ),
        obstacle_of(
            ObstacleKind::Building,
            boxed(-4.0, 3.0, 5.0, 9.0, 0.4),
            7.0,
            12,
        ),
        obstacle_of(ObstacleKind::Wall, boxed(0.0, 0.0, 6.0, 0.15, 0.0), 2.0, 1),
        obstacle_of(ObstacleKind::Fence, boxed(1.0, 2.0, 0.1, 7.3, 0.0), 1.4, 2),
        obstacle_of(ObstacleKind::StreetLight, disc(3.0, 4.0, 0.12), 6.0, 0),
        obstacle_of(ObstacleKind::SignPole, disc(3.0, 5.0, 0.08), 2.6, 0),
        obstacle_of(ObstacleKind::SignPole, disc(3.0, 6.0, 0.08), 2.6, 1),
        obstacle_of(ObstacleKind::SignPole, disc(3.0, 7.0, 0.08), 2.6, 2),
        obstacle_of(ObstacleKind::Tree, disc(-2.0, 1.0, 0.25), 7.5, 3),
        obstacle_of(ObstacleKind::Bench, boxed(5.0, 5.0, 0.9, 0.3, 1.2), 0.8, 4),
        obstacle_of(ObstacleKind::Bollard, disc(6.0, 6.0, 0.1), 0.9, 0),
        obstacle_of(ObstacleKind::TrafficLightPole, disc(6.0, 7.0, 0.12), 4.5, 0),
    ]
}

/// A built thing: its name, its mesh, and the instance each thing label must carry.
type Case = (String, Mesh, Vec<(u8, u32)>);

/// One mesh per builder call.
fn every_thing() -> Vec<Case> {
    let mut out = Vec::new();
    for (k, kind) in VehicleKind::ALL.into_iter().enumerate() {
        for lights in [false, true] {
            let mut m = Mesh::default();
            let inst = 7 + k as u32;
            vehicle(
                &mut m,
                kind,
                Vec2::new(3.0, -2.0),
                0.7,
                k as u32 * 3,
                inst,
                Some(40 + k as u32),
                1.3,
                lights,
            );
            out.push((
                format!("{kind:?} lights {lights}"),
                m,
                vec![(vehicle_label(kind), inst), (id::RIDER, 40 + k as u32)],
            ));
        }
    }
    let mut m = Mesh::default();
    person(
        &mut m,
        Vec2::new(1.0, 1.0),
        2.0,
        1.72,
        0.26,
        0.9,
        11,
        0.15,
        3,
    );
    out.push(("person".into(), m, vec![(id::PERSON, 3)]));
    for o in sample_obstacles() {
        let mut m = Mesh::default();
        obstacle(&mut m, &o, 0.15);
        out.push((format!("{:?}", o.kind), m, vec![]));
    }
    for lit in [false, true] {
        let mut m = Mesh::default();
        street_light(&mut m, Vec2::new(0.0, 0.0), 6.0, 0.15, lit);
        out.push((format!("street light lit {lit}"), m, vec![]));
    }
    let mut m = Mesh::default();
    traffic_light(
        &mut m,
        Vec2::new(2.0, 2.0),
        0.15,
        1.0,
        Some(LampState::Green),
        Some((2.5, LampState::Red)),
    );
    out.push(("traffic light".into(), m, vec![]));
    out
}

fn bounds(m: &Mesh, keep: impl Fn(u32) -> bool) -> (Vec3, Vec3) {
    let mut lo = Vec3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut hi = -lo;
    for t in m.triangles.iter().filter(|t| keep(t.surface)) {
        for v in t.v {
            lo = Vec3::new(lo.x.min(v.x), lo.y.min(v.y), lo.z.min(v.z));
            hi = Vec3::new(hi.x.max(v.x), hi.y.max(v.y), hi.z.max(v.z));
        }
    }
    (lo, hi)
}

fn signed_volume(m: &Mesh) -> f64 {
    m.triangles
        .iter()
        .map(|t| t.v[0].dot(t.v[1].cross(t.v[2])) / 6.0)
        .sum()
}

/// Moller-Trumbore: whether the ray from `o` along `d` meets triangle `t` ahead.
fn ray_hits(o: Vec3, d: Vec3, t: &crate::mesh::Triangle) -> bool {
    let (e1, e2) = (t.v[1] - t.v[0], t.v[2] - t.v[0]);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-12 {
        return false;
    }
    let s = o - t.v[0];
    let u = s.dot(p) / det;
    let q = s.cross(e1);
    let v = d.dot(q) / det;
    u >= 0.0 && v >= 0.0 && u + v <= 1.0 && e2.dot(q) / det > 0.0
}

fn vertices_with_label(m: &Mesh, label: u8) -> Vec<Vec3> {
    m.triangles
        .iter()
        .filter(|t| m.surfaces[t.surface as usize].label == label)
        .flat_map(|t| t.v)
        .collect()
}

#[test]
fn every_surface_is_valid_used_and_labelled_by_the_rules() {
    for (name, m, instances) in every_thing() {
        assert!(
            !m.triangles.is_empty() || name == "TrafficLightPole",
            "{name}: empty"
        );
        let mut used = vec![false; m.surfaces.len()];
        for t in &m.triangles {
            assert!(
                (t.surface as usize) < m.surfaces.len(),
                "{name}: surface {} out of range",
                t.surface
            );
            used[t.surface as usize] = true;
            assert!(
                t.v.iter()
                    .all(|v| v.x.is_finite() && v.y.is_finite() && v.z.is_finite()),
                "{name}: {t:?}"
            );
        }
        assert!(
            used.iter().all(|&u| u),
            "{name}: a surface without triangles"
        );
        for s in &m.surfaces {
            assert!(
                labels::label(s.label).is_some(),
                "{name}: label {}",
                s.label
            );
            if THINGS.contains(&s.label) {
                let want = instances
                    .iter()
                    .find(|(l, _)| *l == s.label)
                    .map(|&(_, i)| i);
                assert!(want.is_some(), "{name}: unexpected thing label {}", s.label);
                assert_eq!(s.instance, want, "{name}: label {}", s.label);
            } else {
                assert_eq!(
                    s.instance, None,
                    "{name}: stuff label {} has an instance",
                    s.label
                );
            }
            let a = s.material.albedo;
            assert!(
                a.iter().all(|c| (0.0..=1.0).contains(c)),
                "{name}: albedo {a:?}"
            );
            assert!((0.0..=1.0).contains(&s.material.emissive), "{name}");
        }
    }
}

#[test]
fn vehicles_fill_their_footprint_and_stay_inside_it() {
    for kind in VehicleKind::ALL {
        let (l, w, h) = kind.dimensions();
        for (k, heading) in [0.0, 0.7, -2.3, PI].into_iter().enumerate() {
            let pos = Vec2::new(-5.0 + k as f64, 12.0);
            let mut m = Mesh::default();
            vehicle(
                &mut m,
                kind,
                pos,
                heading,
                k as u32,
                1,
                Some(2),
                0.37 * k as f64,
                true,
            );
            let (ax, ay) = (Vec2::from_angle(heading), Vec2::from_angle(heading).perp());
            let (mut max_x, mut max_y, mut min_z, mut max_z) =
                (0.0f64, 0.0f64, f64::INFINITY, 0.0f64);
            for v in m.triangles.iter().flat_map(|t| t.v) {
                let d = v.xy() - pos;
                max_x = max_x.max(d.dot(ax).abs());
                max_y = max_y.max(d.dot(ay).abs());
                min_z = min_z.min(v.z);
                max_z = max_z.max(v.z);
            }
            let tag = format!("{kind:?} at heading {heading}");
            assert!(
                max_x <= l / 2.0 + 0.05 && max_x >= l / 2.0 - 0.05,
                "{tag}: length {max_x}"
            );
            assert!(
                max_y <= w / 2.0 + 0.05 && max_y >= w / 2.0 - 0.15,
                "{tag}: width {max_y}"
            );
            assert!((-1e-9..0.01).contains(&min_z), "{tag}: bottom {min_z}");
            assert!(max_z <= h + 0.05 && max_z >= h - 0.05, "{tag}: top {max_z}");
        }
    }
}

#[test]
fn parked_vehicles_are_vehicles_at_rest() {
    for kind in [VehicleKind::Car, VehicleKind::Truck] {
        let (l, w, _) = kind.dimensions();
        let p = ParkedVehicle {
            kind,
            footprint: Obb {
                center: Vec2::new(4.0, 9.0),
                half: Vec2::new(l / 2.0, w / 2.0),
                heading: -1.1,
            },
            style: 6,
            occluder: false,
        };
        let (mut a, mut b) = (Mesh::default(), Mesh::default());
        parked(&mut a, &p, 5);
        vehicle(
            &mut b,
            kind,
            p.footprint.center,
            p.footprint.heading,
            6,
            5,
            None,
            0.0,
            false,
        );
        assert_eq!(a.triangles, b.triangles);
        assert_eq!(a.surfaces, b.surfaces);
        assert!(a.surfaces.iter().all(|s| s.material.emissive == 0.0));
        // Parked narrower than it drives (a truck in a 2.1 m strip), it is drawn so.
        let narrow = ParkedVehicle {
            footprint: Obb {
                center: Vec2::ZERO,
                half: Vec2::new(l / 2.0, 1.05f64.min(w / 2.0)),
                heading: 0.0,
            },
            ..p
        };
        let mut m = Mesh::default();
        parked(&mut m, &narrow, 5);
        let (lo, hi) = bounds(&m, |_| true);
        assert!(
            lo.y >= -narrow.footprint.half.y - 1e-9 && hi.y <= narrow.footprint.half.y + 1e-9,
            "{kind:?}: {lo:?} {hi:?}"
        );
        assert!((hi.x - lo.x - l).abs() < 1e-9, "{kind:?}: {lo:?} {hi:?}");
    }
}

#[test]
fn vehicles_and_benches_are_solid_at_their_sides_from_their_side_bottom_up() {
    // Horizontal rays aimed square at a long side (a bench's back), just above the side
    // bottom, meet the body within its inset of the footprint's side; just below it,
    // somewhere along the side they pass under it: the height is the highest bottom of
    // the sides, not lower, and (checked here for the box bodies) not higher.
    let mut cases = Vec::new();
    for kind in [VehicleKind::Car, VehicleKind::Truck, VehicleKind::Bus] {
        let mut m = Mesh::default();
        vehicle(&mut m, kind, Vec2::ZERO, 0.0, 0, 1, None, 0.0, false);
        let (l, w, _) = kind.dimensions();
        cases.push((format!("{kind:?}"), m, l, w, side_bottom_m(kind)));
    }
    let mut m = Mesh::default();
    let bench = obstacle_of(ObstacleKind::Bench, boxed(0.0, 0.0, 0.9, 0.3, 0.0), 0.8, 0);
    obstacle(&mut m, &bench, 0.0);
    cases.push(("bench".into(), m, 1.8, 0.6, BENCH_SIDE_BOTTOM_M));
    for (name, m, l, w, bottom) in cases {
        let meets_side = |x: f64, z: f64| {
            let (o, d) = (Vec3::new(x, w, z), Vec3::new(0.0, -1.0, 0.0));
            m.triangles.iter().any(|t| {
                ray_hits(o, d, t) && {
                    let n = (t.v[1] - t.v[0]).cross(t.v[2] - t.v[0]);
                    let depth = (t.v[0] - o).dot(n) / d.dot(n);
                    depth <= w / 2.0 + BODY_INSET + 0.01
                }
            })
        };
        let xs: Vec<f64> = (0..=100)
            .map(|k| (k as f64 / 100.0 - 0.5) * (l - 0.2))
            .collect();
        let above = xs.iter().filter(|&&x| meets_side(x, bottom + 0.02)).count();
        assert!(
            above >= 95,
            "{name}: side met at {above} of 101 points above {bottom} m"
        );
        let below = xs.iter().filter(|&&x| meets_side(x, bottom - 0.02)).count();
        assert!(below < 95, "{name}: the side reaches below {bottom} m");
    }
}

#[test]
fn headlights_glow_only_when_on() {
    for kind in VehicleKind::ALL {
        for on in [false, true] {
            let mut m = Mesh::default();
            vehicle(&mut m, kind, Vec2::ZERO, 0.0, 0, 0, Some(1), 0.0, on);
            let glowing = m
                .surfaces
                .iter()
                .filter(|s| s.material.emissive > 0.0)
                .count();
            assert_eq!(glowing, if on { 2 } else { 0 }, "{kind:?} on {on}");
        }
    }
}

#[test]
fn two_wheelers_carry_a_rider_only_when_given_one() {
    for kind in [VehicleKind::Motorcycle, VehicleKind::Bicycle] {
        let (mut with, mut without) = (Mesh::default(), Mesh::default());
        vehicle(&mut with, kind, Vec2::ZERO, 0.0, 0, 0, Some(9), 0.0, false);
        vehicle(&mut without, kind, Vec2::ZERO, 0.0, 0, 0, None, 0.0, false);
        assert!(
            !vertices_with_label(&with, id::RIDER).is_empty(),
            "{kind:?}"
        );
        assert!(
            without.surfaces.iter().all(|s| s.label != id::RIDER),
            "{kind:?}"
        );
    }
    for kind in [VehicleKind::Car, VehicleKind::Truck, VehicleKind::Bus] {
        let mut m = Mesh::default();
        vehicle(&mut m, kind, Vec2::ZERO, 0.0, 0, 0, Some(9), 0.0, false);
        assert!(m.surfaces.iter().all(|s| s.label != id::RIDER), "{kind:?}");
    }
}

#[test]
fn cyclists_pedal_motorcyclists_sit_still_and_wheels_roll() {
    let rider_and_tyres = |kind: VehicleKind, phase: f64| {
        let mut m = Mesh::default();
        vehicle(
            &mut m,
            kind,
            Vec2::new(1.0, 2.0),
            0.3,
            0,
            0,
            Some(1),
            phase,
            false,
        );
        let tyres: Vec<Vec3> = m
            .triangles
            .iter()
            .filter(|t| m.surfaces[t.surface as usize].material == RUBBER)
            .flat_map(|t| t.v)
            .collect();
        (vertices_with_label(&m, id::RIDER), tyres)
    };
    let (bike0, bike_tyres0) = rider_and_tyres(VehicleKind::Bicycle, 0.0);
    let (bike1, bike_tyres1) = rider_and_tyres(VehicleKind::Bicycle, 1.0);
    assert_ne!(bike0, bike1);
    assert_ne!(bike_tyres0, bike_tyres1);
    let (moto0, _) = rider_and_tyres(VehicleKind::Motorcycle, 0.0);
    let (moto1, _) = rider_and_tyres(VehicleKind::Motorcycle, 1.0);
    assert_eq!(moto0, moto1);
    // Feet stay on the pedals: some rider vertex is near each pedal all the way round.
    for phase in [0.0, 1.0, 2.5, 4.0, 5.5] {
        let (rider, _) = rider_and_tyres(VehicleKind::Bicycle, phase);
        let f = LocalAxes::new(Vec2::new(1.0, 2.0), 0.3, 0.0);
        for pedal in bike_pedals(phase * BIKE_CRANK_PER_WHEEL) {
            let p = f.point(pedal);
            let near = rider
                .iter()
                .map(|v| (*v - p).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(near < 0.1, "phase {phase}: foot {near} m from the pedal");
        }
    }
}

#[test]
fn building_fills_its_box_exactly() {
    for (shape, height, base_z) in [
        (boxed(10.0, 20.0, 8.0, 6.0, 0.0), 18.0, 0.15),
        (boxed(-4.0, 3.0, 5.0, 9.0, 0.4), 7.0, 0.0),
    ] {
        let Shape::Box(obb) = shape else {
            unreachable!()
        };
        let mut m = Mesh::default();
        obstacle(
            &mut m,
            &obstacle_of(ObstacleKind::Building, shape, height, 3),
            base_z,
        );
        let (lo, hi) = bounds(&m, |_| true);
        let cs = obb.corners();
        let min = |f: fn(&Vec2) -> f64| cs.iter().map(f).fold(f64::INFINITY, f64::min);
        let max = |f: fn(&Vec2) -> f64| cs.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        let want_lo = Vec3::new(min(|c| c.x), min(|c| c.y), base_z);
        let want_hi = Vec3::new(max(|c| c.x), max(|c| c.y), base_z + height);
        assert!(
            (lo - want_lo).norm() < 1e-9 && (hi - want_hi).norm() < 1e-9,
            "{lo:?} {hi:?}"
        );
        // Walls and roof face outwards.
        let c = Vec3::from_xy(obb.center, base_z + height / 2.0);
        for t in &m.triangles {
            let n = (t.v[1] - t.v[0]).cross(t.v[2] - t.v[0]);
            let centroid = (t.v[0] + t.v[1] + t.v[2]) * (1.0 / 3.0);
            assert!(n.dot(centroid - c) > 0.0, "{t:?} faces inwards");
        }
        assert!(matches!(
            m.surfaces[0].material.texture,
            Texture::Facade { style: 3 }
        ));
    }
}

#[test]
fn primitives_wind_outwards() {
    // A closed mesh wound counter-clockwise from outside has a positive signed volume
    // equal to its volume, wherever it is.
    let f = LocalAxes::new(Vec2::new(3.0, -7.0), 2.2, 0.4);
    let mut m = Mesh::default();
    f.block(
        &mut m,
        Vec3::new(-1.0, -0.5, 0.0),
        Vec3::new(1.0, 0.5, 2.0),
        0,
    );
    assert!((signed_volume(&m) - 4.0).abs() < 1e-9);
    for (a, b) in [
        (Z, -Z),
        (-Z, Z),
        (X, Y),
        (Y, -Y),
        (Vec3::new(0.3, -0.2, 1.0), Vec3::new(-0.4, 0.5, -0.7)),
    ] {
        let mut m = Mesh::default();
        f.segment(&mut m, a, b, 0.1, 0.2, 0);
        let want = 0.2 * 0.4 * (b - a).norm();
        assert!(
            (signed_volume(&m) - want).abs() < 1e-9,
            "segment {a:?} {b:?}: {}",
            signed_volume(&m)
        );
    }
    let polygon = |r: f64, n: usize| 0.5 * n as f64 * r * r * sin(2.0 * PI / n as f64);
    let mut m = Mesh::default();
    f.wheel(&mut m, Vec3::new(1.0, 1.0, 0.5), 0.5, 0.1, 0.3, 0);
    assert!((signed_volume(&m) - polygon(0.5, WHEEL_SIDES) * 0.2).abs() < 1e-9);
    let mut m = Mesh::default();
    column(&mut m, Vec2::new(-2.0, 5.0), 1.5, 1.0, 3.0, 8, 0.2, 0);
    assert!((signed_volume(&m) - polygon(1.5, 8) * 2.0).abs() < 1e-9);
    let mut m = Mesh::default();
    f.tapered(
        &mut m,
        Section {
            back: -1.0,
            front: 1.0,
            half_width: 1.0,
            z: 0.0,
        },
        Section {
            back: -1.0,
            front: 1.0,
            half_width: 1.0,
            z: 1.0,
        },
        0,
    );
    assert!((signed_volume(&m) - 4.0).abs() < 1e-9);
    // Whole people and vehicles are unions of such parts: positive volume.
    for kind in VehicleKind::ALL {
        let mut m = Mesh::default();
        vehicle(
            &mut m,
            kind,
            Vec2::new(50.0, -20.0),
            1.0,
            0,
            0,
            Some(1),
            0.5,
            false,
        );
        assert!(signed_volume(&m) > 0.0, "{kind:?}");
    }
}

#[test]
fn person_walks_and_is_as_tall_as_asked() {
    let build = |phase: f64| {
        let mut m = Mesh::default();
        person(
            &mut m,
            Vec2::new(2.0, 3.0),
            0.8,
            1.81,
            0.27,
            phase,
            4,
            0.15,
            0,
        );
        m
    };
    let (a, b) = (build(0.0), build(PI / 2.0));
    assert_eq!(a.triangles.len(), b.triangles.len());
    let moved = a
        .triangles
        .iter()
        .zip(&b.triangles)
        .filter(|(s, t)| s.v != t.v)
        .count();
    assert!(moved >= 4 * 12, "only {moved} triangles moved");
    for m in [&a, &b] {
        let (lo, hi) = bounds(m, |_| true);
        assert!((hi.z - 0.15 - 1.81).abs() <= 0.01, "top {}", hi.z);
        assert!(
            lo.z >= 0.15 - 0.01 && lo.z <= 0.15 + 0.01,
            "bottom {}",
            lo.z
        );
        assert!((hi.xy() - Vec2::new(2.0, 3.0)).norm() < 1.0);
    }
    // At phase pi/2 the left foot (+y side) is ahead: the frontmost vertex is well
    // forward of the body, at phase 0 the body is upright.
    let reach = |m: &Mesh| {
        m.triangles
            .iter()
            .flat_map(|t| t.v)
            .map(|v| (v.xy() - Vec2::new(2.0, 3.0)).dot(Vec2::from_angle(0.8)))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    assert!(
        reach(&b) > 0.3 && reach(&a) < 0.2,
        "{} {}",
        reach(&a),
        reach(&b)
    );
    // Same clothes and skin at every phase.
    assert_eq!(a.surfaces, b.surfaces);
}

#[test]
fn traffic_light_lights_only_the_current_lamp() {
    let glowing = |state: Option<LampState>, ped: Option<(f64, LampState)>| {
        let mut m = Mesh::default();
        traffic_light(&mut m, Vec2::new(1.0, 1.0), 0.15, 0.5, state, ped);
        assert!(m.surfaces.iter().all(|s| s.instance.is_none()));
        m.surfaces
            .iter()
            .filter(|s| s.material.emissive > 0.0)
            .map(|s| s.material.albedo)
            .collect::<Vec<_>>()
    };
    let red = |a: &Rgb| a[0] > 2.0 * a[1] && a[0] > 2.0 * a[2];
    let green = |a: &Rgb| a[1] > a[0] && a[1] > a[2];
    let yellow = |a: &Rgb| a[0] > 0.5 && a[1] > 0.3 && a[2] < 0.2;
    let lit = glowing(Some(LampState::Red), None);
    assert!(lit.len() == 1 && red(&lit[0]), "{lit:?}");
    let lit = glowing(Some(LampState::Green), None);
    assert!(lit.len() == 1 && green(&lit[0]), "{lit:?}");
    let lit = glowing(Some(LampState::Yellow), None);
    assert!(lit.len() == 1 && yellow(&lit[0]), "{lit:?}");
    assert!(glowing(Some(LampState::Off), None).is_empty());
    assert!(glowing(None, None).is_empty());
    let lit = glowing(Some(LampState::Red), Some((2.0, LampState::Green)));
    assert!(lit.len() == 2 && red(&lit[0]) && green(&lit[1]), "{lit:?}");
    let lit = glowing(None, Some((2.0, LampState::Red)));
    assert!(lit.len() == 1 && red(&lit[0]), "{lit:?}");
    assert!(glowing(Some(LampState::Off), Some((2.0, LampState::Off))).is_empty());
}

#[test]
fn signal_lamps_stand_proud_of_their_housing_towards_the_viewer() {
    let (pole, yaw) = (Vec2::new(4.0, -1.0), 2.0);
    let mut m = Mesh::default();
    traffic_light(
        &mut m,
        pole,
        0.0,
        yaw,
        Some(LampState::Red),
        Some((yaw - PI / 2.0, LampState::Green)),
    );
    // Housings are the dark traffic-light surfaces; the rest are lamps.
    for (dir, z_range) in [(yaw, (3.0, 4.5)), (yaw - PI / 2.0, (2.0, 3.0))] {
        let d = Vec2::from_angle(dir);
        let reach = |is_lamp: bool| {
            m.triangles
                .iter()
                .filter(|t| {
                    let s = &m.surfaces[t.surface as usize];
                    s.label == id::TRAFFIC_LIGHT && (s.material != HOUSING) == is_lamp
                })
                .flat_map(|t| t.v)
                .filter(|v| v.z > z_range.0 && v.z < z_range.1)
                .map(|v| (v.xy() - pole).dot(d))
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let (housing, lamps) = (reach(false), reach(true));
        assert!(
            lamps - housing > 0.01 && lamps - housing < 0.1,
            "housing {housing}, lamps {lamps}"
        );
    }
    let (_, hi) = bounds(&m, |_| true);
    assert!((hi.z - SIGNAL_POLE_HEIGHT).abs() < 1e-9);
}

#[test]
fn fence_can_be_seen_through() {
    let o = obstacle_of(ObstacleKind::Fence, boxed(0.0, 0.0, 0.1, 5.0, 0.0), 1.4, 0);
    let mut m = Mesh::default();
    obstacle(&mut m, &o, 0.15);
    // 10 m of fence: 5 gaps of 2 m, 6 posts and 2 rails.
    assert_eq!(m.triangles.len(), (6 + 2) * 12);
    // Whether a horizontal ray across the fence (along +x, at height z above y) hits it.
    let blocked = |y: f64, z: f64| {
        m.triangles
            .iter()
            .any(|t| ray_hits(Vec3::new(-1.0, y, z), X, t))
    };
    let z = |above: f64| 0.15 + above;
    // Between two posts and between the rails one sees through.
    assert!(!blocked(-4.0, z(0.7)));
    assert!(!blocked(4.0, z(1.0)));
    // Rails and posts block the view.
    assert!(blocked(-4.0, z(0.2 * 1.4)));
    assert!(blocked(-4.0, z(0.9 * 1.4)));
    assert!(blocked(-5.0 + 0.04, z(0.7)));
    assert!(blocked(5.0 - 0.04, z(0.7)));
}

#[test]
fn trees_are_vegetation_with_a_leafy_crown() {
    let o = obstacle_of(ObstacleKind::Tree, disc(5.0, 5.0, 0.25), 8.0, 2);
    let mut m = Mesh::default();
    obstacle(&mut m, &o, 0.15);
    assert!(m.surfaces.iter().all(|s| s.label == id::VEGETATION));
    let leafy = |s: u32| m.surfaces[s as usize].material.texture == Texture::Foliage;
    let (lo, hi) = bounds(&m, leafy);
    assert!((lo.z - (0.15 + 0.35 * 8.0)).abs() < 1e-9 && (hi.z - 8.15).abs() < 1e-9);
    let crown = 0.5 * (hi.x - lo.x);
    assert!((1.2..=2.0 + 1e-9).contains(&crown), "crown radius {crown}");
    let (tlo, thi) = bounds(&m, |s| !leafy(s));
    assert!(
        (tlo.z - 0.15).abs() < 1e-9 && thi.z > lo.z,
        "trunk {tlo:?} {thi:?}"
    );
}

#[test]
fn furniture_labels() {
    let labels_of = |o: &Obstacle| {
        let mut m = Mesh::default();
        obstacle(&mut m, o, 0.0);
        let mut ls: Vec<u8> = m.surfaces.iter().map(|s| s.label).collect();
        ls.dedup();
        ls
    };
    let all = sample_obstacles();
    let of = |k: ObstacleKind| labels_of(all.iter().find(|o| o.kind == k).unwrap());
    assert_eq!(labels::label(id::STATIC).unwrap().name, "static");
    assert_eq!(of(ObstacleKind::Bench), vec![id::STATIC]);
    assert_eq!(of(ObstacleKind::Bollard), vec![id::POLE]);
    assert_eq!(of(ObstacleKind::StreetLight), vec![id::POLE]);
    assert_eq!(of(ObstacleKind::SignPole), vec![id::POLE, id::TRAFFIC_SIGN]);
    assert_eq!(of(ObstacleKind::Wall), vec![id::WALL]);
    assert_eq!(of(ObstacleKind::Fence), vec![id::FENCE]);
    assert!(of(ObstacleKind::TrafficLightPole).is_empty());
    // A lit street light glows, an unlit one does not.
    for lit in [false, true] {
        let mut m = Mesh::default();
        street_light(&mut m, Vec2::ZERO, 6.0, 0.15, lit);
        assert_eq!(m.surfaces.iter().any(|s| s.material.emissive > 0.0), lit);
    }
}

#[test]
fn styles_vary_colours() {
    let body = |style: u32| {
        let mut m = Mesh::default();
        vehicle(
            &mut m,
            VehicleKind::Car,
            Vec2::ZERO,
            0.0,
            style,
            0,
            None,
            0.0,
            false,
        );
        m.surfaces[0].material.albedo
    };
    let cars: Vec<Rgb> = (0..CAR_PAINT.len() as u32).map(body).collect();
    assert!(cars.windows(2).all(|w| w[0] != w[1]));
    let clothes = |style: u32| {
        let mut m = Mesh::default();
        person(&mut m, Vec2::ZERO, 0.0, 1.7, 0.25, 0.0, style, 0.0, 0);
        (
            m.surfaces[0].material.albedo,
            m.surfaces[1].material.albedo,
            m.surfaces[2].material.albedo,
        )
    };
    let mut seen: Vec<(Rgb, Rgb, Rgb)> = (0..32).map(clothes).collect();
    seen.sort_by(|a, b| a.partial_cmp(b).unwrap());
    seen.dedup();
    assert!(
        seen.len() >= 20,
        "only {} distinct outfits in 32 styles",
        seen.len()
    );
}

#[test]
fn building_twice_gives_identical_meshes() {
    let scene = || {
        let mut m = Mesh::default();
        for (k, kind) in VehicleKind::ALL.into_iter().enumerate() {
            vehicle(
                &mut m,
                kind,
                Vec2::new(k as f64 * 3.1, 0.7),
                0.3 * k as f64,
                k as u32,
                k as u32,
                Some(9),
                2.1,
                k % 2 == 0,
            );
        }
        person(&mut m, Vec2::new(1.0, 2.0), 0.4, 1.7, 0.25, 1.9, 5, 0.15, 1);
        for o in sample_obstacles() {
            obstacle(&mut m, &o, 0.15);
        }
        traffic_light(
            &mut m,
            Vec2::new(3.0, 3.0),
            0.15,
            0.2,
            Some(LampState::Yellow),
            Some((1.0, LampState::Green)),
        );
        m
    };
    let (a, b) = (scene(), scene());
    assert_eq!(a.surfaces, b.surfaces);
    assert_eq!(a.triangles.len(), b.triangles.len());
    let bits = |m: &Mesh| -> Vec<u64> {
        m.triangles
            .iter()
            .flat_map(|t| t.v)
            .flat_map(|v| [v.x, v.y, v.z])
            .map(f64::to_bits)
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert!(
        a.triangles
            .iter()
            .zip(&b.triangles)
            .all(|(s, t)| s.surface == t.surface)
    );
}

#[test]
fn triangle_budget() {
    // Guards against a builder silently growing; prints the counts for the record.
    let count = |f: &dyn Fn(&mut Mesh)| {
        let mut m = Mesh::default();
        f(&mut m);
        m.triangles.len()
    };
    let mut report = Vec::new();
    for kind in VehicleKind::ALL {
        report.push((
            format!("{kind:?}"),
            count(&|m| vehicle(m, kind, Vec2::ZERO, 0.0, 0, 0, Some(1), 0.0, false)),
        ));
    }
    report.push((
        "Person".into(),
        count(&|m| person(m, Vec2::ZERO, 0.0, 1.7, 0.25, 0.0, 0, 0.0, 0)),
    ));
    for o in sample_obstacles() {
        report.push((format!("{:?}", o.kind), count(&|m| obstacle(m, &o, 0.0))));
    }
    report.push((
        "TrafficLight (vehicle + pedestrian head)".into(),
        count(&|m| {
            traffic_light(
                m,
                Vec2::ZERO,
                0.0,
                0.0,
                Some(LampState::Red),
                Some((1.0, LampState::Red)),
            )
        }),
    ));
    for (name, n) in &report {
        eprintln!("{name}: {n} triangles");
        assert!(*n <= 800, "{name}: {n} triangles");
    }
}
