//! The shader: lighting, weather, textures and their determinism.

use super::*;
use crate::mesh::{Material, Mesh};
use wayguard_core::camera::{CameraPose, Intrinsics};
use wayguard_core::labels::id;

fn camera(width: usize, height: usize) -> Camera {
    let pose = CameraPose {
        position: Vec3::new(0.0, 0.0, 1.6),
        yaw: 0.0,
        pitch: 0.0,
    };
    Camera::new(pose, Intrinsics::from_fov(width, height, PI / 2.0))
}

/// The first appearance drawn with these conditions.
fn find(time: TimeOfDay, weather: Weather) -> Appearance {
    (0..10_000)
        .map(Appearance::draw)
        .find(|a| a.conditions.time_of_day == time && a.conditions.weather == weather)
        .unwrap()
}

#[test]
fn drawing_is_deterministic_and_varies_with_the_seed() {
    for seed in 0..200 {
        assert_eq!(Appearance::draw(seed), Appearance::draw(seed));
    }
    let distinct: std::collections::BTreeSet<u64> = (0..200)
        .map(|s| Appearance::draw(s).sun.x.to_bits())
        .collect();
    assert_eq!(distinct.len(), 200);
}

#[test]
fn times_of_day_and_weathers_come_at_their_rates() {
    let n = 2000;
    let mut times = [0usize; 3];
    let mut weathers = [0usize; 4];
    for seed in 0..n {
        let a = Appearance::draw(seed as u64 * 7919 + 13);
        let c = a.conditions;
        times[c.time_of_day as usize] += 1;
        weathers[c.weather as usize] += 1;
        // Each condition's ranges.
        match c.time_of_day {
            TimeOfDay::Day => assert!((20.0..=70.0).contains(&c.sun_elevation_deg)),
            TimeOfDay::Dusk => assert!((8.0..=20.0).contains(&c.sun_elevation_deg)),
            TimeOfDay::Night => {
                assert!(c.sun_elevation_deg < 0.0 && c.sun_intensity == 0.0);
                assert!((0.05..=0.1).contains(&c.ambient), "{}", c.ambient);
                assert!(!a.casts_shadows());
            }
        }
        assert_eq!(c.lamps_on, c.time_of_day == TimeOfDay::Night);
        assert_eq!(c.rain_streaks, c.weather == Weather::Rain);
        assert_eq!(a.rain.is_some(), c.weather == Weather::Rain);
        if c.weather == Weather::Fog {
            assert!((40.0..=150.0).contains(&c.visibility_m));
        } else {
            assert!(c.visibility_m >= 400.0);
        }
        if c.weather == Weather::Rain {
            assert!(c.wetness >= 0.6);
        }
        let el = c.sun_elevation_deg.to_radians();
        assert!((a.sun.z - wayguard_core::math::sin(el)).abs() < 1e-12);
    }
    let pct = |k: usize| 100.0 * k as f64 / n as f64;
    for (got, want) in times.iter().zip([60.0, 25.0, 15.0]) {
        assert!((pct(*got) - want).abs() < 5.0, "times {times:?}");
    }
    for (got, want) in weathers.iter().zip([50.0, 25.0, 15.0, 10.0]) {
        assert!((pct(*got) - want).abs() < 5.0, "weathers {weathers:?}");
    }
}

#[test]
fn conditions_serialise() {
    let a = find(TimeOfDay::Dusk, Weather::Rain);
    let text = toml::to_string(&a.conditions).unwrap();
    assert!(text.contains("time_of_day = \"dusk\""), "{text}");
    assert!(text.contains("weather = \"rain\""), "{text}");
    let back: Conditions = toml::from_str(&text).unwrap();
    assert_eq!(back, a.conditions);
}

#[test]
fn at_night_street_lights_light_the_ground_beneath_them() {
    let a = find(TimeOfDay::Night, Weather::Clear);
    let cam = camera(256, 130);
    let lamp = PointLight::street_lamp(Vec3::new(0.0, 0.0, 5.75));
    let shader = a.shader(None, &[lamp], &cam, 0);
    let ray = Vec3::new(1.0, 0.0, -0.2);
    let at = |x: f64| {
        let c = shader.ground(Ground::Road, false, false, Vec3::new(x, 0.3, 0.0), ray, 5.0);
        c.iter().sum::<f32>()
    };
    let (under, near, far) = (at(0.0), at(2.0), at(30.0));
    assert!(near > 4.0 * far, "2 m {near} vs 30 m {far}");
    assert!(under > 4.0 * far, "under {under} vs 30 m {far}");
    // Without lamps it is as dark as far away.
    let dark = a.shader(None, &[], &cam, 0);
    let off = dark.ground(
        Ground::Road,
        false,
        false,
        Vec3::new(2.0, 0.3, 0.0),
        ray,
        5.0,
    );
    assert!(off.iter().sum::<f32>() < near / 4.0);
    // By day the lamps are off whatever is passed.
    let day = find(TimeOfDay::Day, Weather::Clear);
    let p = Vec3::new(2.0, 0.3, 0.0);
    assert_eq!(
        day.shader(None, &[lamp], &cam, 0)
            .ground(Ground::Road, false, false, p, ray, 5.0),
        day.ground(Ground::Road, false, false, p, ray, 5.0)
    );
    // A headlight lights what is ahead of it, not behind.
    let head = PointLight::headlight(Vec3::new(0.0, 0.0, 0.7), Vec3::new(1.0, 0.0, -0.08));
    let shader = a.shader(None, &[head], &cam, 0);
    let wall = |x: f64, n: Vec3| {
        let t = Triangle {
            v: [
                Vec3::new(x, -1.0, 0.0),
                Vec3::new(x, 1.0, 0.0),
                Vec3::new(x, 0.0, 2.0),
            ],
            surface: 0,
        };
        let s = Surface {
            label: id::WALL,
            instance: None,
            material: Material::plain([0.5; 3]),
        };
        shader.surface(&s, &t, Vec3::new(x, 0.0, 0.7), n, 5.0)[0]
    };
    assert!(wall(8.0, Vec3::new(1.0, 0.0, 0.0)) > 5.0 * wall(-8.0, Vec3::new(-1.0, 0.0, 0.0)));
}

#[test]
fn lamps_glow_at_night() {
    let a = find(TimeOfDay::Night, Weather::Clear);
    let mut mesh = Mesh::default();
    let lit = mesh.add_surface(Surface {
        label: id::POLE,
        instance: None,
        material: Material {
            albedo: [1.0, 0.85, 0.6],
            texture: Texture::Plain,
            emissive: 1.0,
        },
    });
    let dark = mesh.add_surface(Surface {
        label: id::POLE,
        instance: None,
        material: Material::plain([1.0, 0.85, 0.6]),
    });
    let t = Triangle {
        v: [
            Vec3::new(5.0, -1.0, 0.0),
            Vec3::new(5.0, 1.0, 0.0),
            Vec3::new(5.0, 0.0, 2.0),
        ],
        surface: 0,
    };
    let ray = Vec3::new(1.0, 0.0, 0.0);
    let p = Vec3::new(5.0, 0.0, 1.0);
    let glow = a.finish(
        a.surface(&mesh.surfaces[lit as usize], &t, p, ray, 5.0),
        3,
        3,
    );
    let off = a.finish(
        a.surface(&mesh.surfaces[dark as usize], &t, p, ray, 5.0),
        3,
        3,
    );
    assert!(glow[0] > 200 && off[0] < 90, "glow {glow:?} off {off:?}");
}

#[test]
fn shadows_darken_the_ground_through_the_shader() {
    let a = find(TimeOfDay::Day, Weather::Clear);
    let mut mesh = Mesh::default();
    let s = mesh.add_surface(Surface {
        label: id::WALL,
        instance: None,
        material: Material::plain([0.5; 3]),
    });
    mesh.cuboid(Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 1.0, 1.0), 0.0, s);
    let mut map = ShadowMap::new(a.sun, Vec2::ZERO, 30.0, 512).unwrap();
    map.add_triangles(&mesh.triangles);
    let cam = camera(256, 130);
    let shader = a.shader(Some(&map), &[], &cam, 0);
    let behind = Vec2::new(-a.sun.x, -a.sun.y).normalized() * 1.5;
    let ground = |q: Vec2| {
        let p = Vec3::from_xy(q, 0.0);
        shader.ground(
            Ground::Building,
            false,
            false,
            p,
            Vec3::new(1.0, 0.0, -0.2),
            5.0,
        )[1]
    };
    let (shade, sun) = (ground(behind), ground(-behind));
    assert!(shade < 0.6 * sun, "shadow {shade} vs sun {sun}");
    let plain = a.ground(
        Ground::Building,
        false,
        false,
        Vec3::from_xy(behind, 0.0),
        Vec3::new(1.0, 0.0, -0.2),
        5.0,
    )[1];
    assert!((plain - sun).abs() < 1e-6);
}

#[test]
fn fog_hides_the_distance_and_wet_roads_shine() {
    let fog = find(TimeOfDay::Day, Weather::Fog);
    let ray = Vec3::new(1.0, 0.0, -0.02);
    let p = Vec3::new(80.0, 0.0, 0.0);
    let far = fog.ground(Ground::Road, false, false, p, ray, 300.0);
    for (c, h) in far.iter().zip(fog.haze_color) {
        assert!((c - h).abs() < 0.01);
    }
    assert_eq!(fog.sky(Vec3::new(1.0, 0.3, 0.0)), fog.haze_color);
    // Rain: at a grazing view the road reflects the sky and is brighter than when dry.
    let rain = find(TimeOfDay::Day, Weather::Rain);
    let mut dry = rain.clone();
    dry.wetness = 0.0;
    let p = Vec3::new(30.0, 0.5, 0.0);
    let wet = rain.ground(Ground::Road, false, false, p, ray, 30.0);
    let not = dry.ground(Ground::Road, false, false, p, ray, 30.0);
    assert!(wet[2] > not[2] * 1.2, "wet {wet:?} dry {not:?}");
}

#[test]
fn rain_streaks_only_touch_the_finish_and_repeat_for_a_seed() {
    let rain = find(TimeOfDay::Day, Weather::Rain);
    let mut dry = rain.clone();
    dry.rain = None;
    let cam = camera(256, 130);
    let (w, h) = (256, 130);
    let image = |a: &Appearance, frame: u64| {
        let shader = a.shader(None, &[], &cam, frame);
        let mut out = Vec::with_capacity(w * h);
        for j in 0..h {
            for i in 0..w {
                out.push(shader.finish([0.1, 0.1, 0.12], i, j));
            }
        }
        out
    };
    let (a, b) = (image(&rain, 4), image(&dry, 4));
    let changed = a.iter().zip(&b).filter(|(x, y)| x != y).count();
    let share = changed as f64 / (w * h) as f64;
    assert!(share > 0.003 && share < 0.08, "{changed} streak pixels");
    assert!(
        a.iter().zip(&b).all(|(x, y)| x[0] >= y[0]),
        "streaks are bright"
    );
    assert_eq!(a, image(&rain, 4), "same frame, same streaks");
    assert_ne!(a, image(&rain, 5), "streaks move between frames");
    // Drawn streak by streak, the mask matches the streaks pixel by pixel.
    for (frame, rows) in [(4u64, 130usize), (9, 260), (1, 64)] {
        let cols = 2 * rows;
        let layout = StreakLayout::new(rain.rain.as_ref().unwrap(), rows as f32 / 130.0, frame);
        let mask = layout.mask(cols, rows);
        for j in 0..rows {
            for i in 0..cols {
                assert_eq!(mask[j * cols + i], layout.at(i, j), "pixel ({i}, {j})");
            }
        }
        assert!(mask.iter().any(|&k| k > 0.0));
    }
    // The other stages never see them.
    let ray = Vec3::new(1.0, 0.2, -0.1);
    let p = Vec3::new(10.0, 2.0, 0.0);
    assert_eq!(rain.sky(ray), dry.sky(ray));
    assert_eq!(
        rain.ground(Ground::Road, false, false, p, ray, 10.0),
        dry.ground(Ground::Road, false, false, p, ray, 10.0)
    );
    // No rain, no streaks.
    let clear = find(TimeOfDay::Day, Weather::Clear);
    let mut none = clear.clone();
    none.rain = None;
    assert_eq!(image(&clear, 4), image(&none, 4));
}

#[test]
fn gamma_table_matches_the_power_law() {
    let mut worst = 0.0f64;
    for k in 0..=1_000_000 {
        let v = k as f32 / 1_000_000.0;
        let exact = 255.0 * libm::pow(v as f64, 1.0 / 2.2);
        worst = worst.max((gamma(v) as f64 - exact).abs());
    }
    assert!(worst < 0.12, "{worst}");
    for v in [1e-6f32, 1e-5, 3e-4, 0.01, 0.2, 0.73, 0.999] {
        let exact = 255.0 * libm::pow(v as f64, 1.0 / 2.2);
        assert!((gamma(v) as f64 - exact).abs() < 0.01, "{v}");
    }
    assert_eq!(gamma(-1.0), 0.0);
    assert_eq!(gamma(-0.0), 0.0);
    assert_eq!(gamma(f32::NAN), 0.0);
    assert_eq!(gamma(f32::NEG_INFINITY), 0.0);
    assert_eq!(gamma(3.0), 255.0);
    assert_eq!(gamma(f32::INFINITY), 255.0);
    let mut worst = 0.0f64;
    for k in 0..=30_000 {
        let x = k as f32 / 1000.0;
        worst = worst.max((transmittance(x) as f64 - exp(-x as f64)).abs());
    }
    assert!(worst < 1e-5, "{worst}");
    assert_eq!(transmittance(f32::INFINITY), 0.0);
}

#[test]
fn lights_are_binned_without_losing_any() {
    // Lamps on a 20 m grid: the binned sum equals the sum over every lamp.
    let mut lamps: Vec<PointLight> = (0..15)
        .flat_map(|x| {
            (0..15).map(move |y| {
                PointLight::street_lamp(Vec3::new(
                    x as f64 * 20.0 - 140.0,
                    y as f64 * 20.0 - 140.0,
                    5.75,
                ))
            })
        })
        .collect();
    for k in 0..40 {
        let pos = Vec2::new((k % 8) as f64 * 31.0 - 120.0, (k / 8) as f64 * 47.0 - 110.0);
        vehicle_lamps(&mut lamps, VehicleKind::Car, pos, k as f64 * 0.7);
    }
    let grid = LightGrid::new(&lamps, Vec2::ZERO, Vec2::new(1.0, 0.0));
    let singles: Vec<LightGrid> = lamps
        .iter()
        .map(|l| LightGrid::new(std::slice::from_ref(l), Vec2::ZERO, Vec2::new(1.0, 0.0)))
        .collect();
    let mut lit = 0;
    let mut worst = 0.0f32;
    for k in 0..40_000 {
        let p = Vec3::new(
            (k % 200) as f64 * 1.37 - 130.0,
            (k / 200) as f64 * 1.29 - 120.0,
            (k % 7) as f64 * 0.3,
        );
        let normal = if k % 2 == 0 {
            UP
        } else {
            Vec3::new(cos(k as f64), sin(k as f64), 0.0)
        };
        let mut binned = [0.0f32; 3];
        grid.diffuse(p, normal, &mut binned);
        let mut all = [0.0f32; 3];
        for g in &singles {
            g.diffuse(p, normal, &mut all);
        }
        worst = worst.max((binned[0] - all[0]).abs() / all[0].max(1.0));
        lit += (all[0] > 0.01) as usize;
    }
    assert!(worst < 1e-3, "{worst}");
    assert!(lit > 10_000, "{lit}");
}
