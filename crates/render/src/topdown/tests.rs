//! The top-down view: what it draws where, its legend and its size limits.

use super::*;
use font8x8::UnicodeFonts;
use wayguard_sim::episode::Env;
use wayguard_sim::scenario::Scenario;

fn env() -> Env {
    let mut env = Env::new(Scenario::load("crowded-sidewalk", None).unwrap()).unwrap();
    env.reset(1).unwrap();
    env
}

fn rgb_at(p: &Pixmap, x: u32, y: u32) -> (u8, u8, u8) {
    let c = p.pixel(x, y).unwrap().demultiply();
    (c.red(), c.green(), c.blue())
}

fn rgb(c: Rgba) -> (u8, u8, u8) {
    (c.0, c.1, c.2)
}

#[test]
fn legend_keys_index_their_own_slot() {
    for (i, k) in Key::ALL.iter().enumerate() {
        assert_eq!(*k as usize, i, "{k:?}");
        assert!(k.entry().0.len() <= 13, "{k:?} label too long");
    }
}

#[test]
fn crop_around_ego_is_square_and_shows_the_ego_at_its_centre() {
    let env = env();
    let world = env.world().unwrap();
    let route = env.route().map(|t| &t.route);
    let opts = SnapshotOptions {
        pixels_per_m: 4.0,
        crop: Some((world.ego.pos, 40.0)),
        title: "crop".into(),
        ..Default::default()
    };
    let p = render(world, route, &opts).unwrap();
    let area = map_area(world, &opts).unwrap();
    // Below a 16 px title strip (x1 glyphs under 600 px), at the left edge.
    assert_eq!((area.x(), area.y()), (0, 16));
    assert_eq!((area.width(), area.height()), (320, 320));
    assert_eq!(p.height(), 16 + 320);
    assert!(p.width() > 320, "no room for the legend: {}", p.width());
    let (x, y) = View::new(world, &opts).unwrap().px(world.ego.pos);
    assert_eq!((x.floor(), y.floor()), (160.0, 160.0));
    let (x, y) = (x as u32, y as u32 + area.y() as u32);
    assert_eq!(rgb_at(&p, x, y), rgb(EGO));
    // The ego is a small disc, not the whole picture.
    assert_ne!(rgb_at(&p, x + 40, y), rgb(EGO));
}

#[test]
fn full_town_at_one_px_per_m_matches_town_bounds() {
    let env = env();
    let world = env.world().unwrap();
    let opts = SnapshotOptions {
        pixels_per_m: 1.0,
        title: "full town".into(),
        ..Default::default()
    };
    let p = render(world, None, &opts).unwrap();
    let area = map_area(world, &opts).unwrap();
    let size = world.town.bounds.size();
    assert_eq!(area.width(), size.x.ceil() as u32);
    assert_eq!(area.height(), size.y.ceil() as u32);
    let scale = text_scale(area.width());
    assert_eq!(area.y() as u32, title_height(&opts.title, scale));
    assert_eq!(p.height(), area.y() as u32 + area.height());
    assert!(p.width() > area.width());
    // The strip above the map is plain left of the title's padding, and the map's first
    // and last rows are the map drawn on its own.
    assert_eq!(rgb_at(&p, 0, 0), rgb(SIDE));
    let map = draw_map(world, None, &opts).unwrap().pixmap;
    for y in [0, area.height() - 1] {
        for x in 0..area.width() {
            assert_eq!(
                p.pixel(x, y + area.y() as u32),
                map.pixel(x, y),
                "({x}, {y})"
            );
        }
    }
}

#[test]
fn legend_panel_sits_right_of_the_map_and_hides_none_of_it() {
    let env = env();
    let world = env.world().unwrap();
    let route = env.route().map(|t| &t.route);
    let opts = SnapshotOptions {
        pixels_per_m: 7.0,
        crop: Some((world.ego.pos, 30.0)),
        trail: vec![world.ego.pos - Vec2::new(3.0, 0.0), world.ego.pos],
        markers: vec![Marker {
            pos: world.ego.pos + Vec2::new(2.0, 2.0),
            kind: MarkerKind::TtcConflict,
        }],
        title: "crowded-sidewalk  seed 1".into(),
    };
    let map = draw_map(world, route, &opts).unwrap();
    let keys = map.used_keys();
    let p = render(world, route, &opts).unwrap();
    let area = map_area(world, &opts).unwrap();
    let (map_w, map_h, top) = (area.width(), area.height(), area.y() as u32);
    assert_eq!((map_w, map_h), (420, 420));
    let legend = Legend::new(keys.clone(), map_h, text_scale(map_w));
    assert_eq!(legend.cols(), 1, "{} entries fit one column", keys.len());
    assert_eq!(p.width(), map_w + legend.width);
    assert_eq!(p.height(), top + map_h);
    // Every map pixel is what the map alone has there: the legend and title cover none.
    for y in 0..map_h {
        for x in 0..map_w {
            assert_eq!(
                p.pixel(x, y + top),
                map.pixmap.pixel(x, y),
                "map pixel ({x}, {y}) changed"
            );
        }
    }
    // Plain panel just right of the map, in the margin left of the swatches, all down.
    for y in 0..p.height() {
        assert_eq!(rgb_at(&p, map_w + 1, y), rgb(SIDE), "row {y}");
    }
    // Each entry's swatch is inside the panel.
    for i in 0..keys.len() {
        let (x, y) = legend.slot(i);
        assert!(x >= 0.0 && x + 8.0 <= legend.width as f32, "entry {i}");
        assert!(y >= 0.0 && y + 8.0 <= map_h as f32, "entry {i}");
    }
}

#[test]
fn legend_wraps_into_columns_instead_of_dropping_entries() {
    let all = Key::ALL.to_vec();
    for (height, scale) in [(100, 1), (420, 1), (120, 2), (1300, 2), (1, 1)] {
        let legend = Legend::new(all.clone(), height, scale);
        assert!(
            legend.rows * legend.cols() >= all.len(),
            "{height} px x{scale}"
        );
        // Even columns: no column is left empty.
        assert!(
            (legend.cols() - 1) * legend.rows < all.len(),
            "{height} px x{scale}"
        );
        let s = scale as f32;
        let last_row = legend.slot(legend.rows - 1).1 + 8.0 * s;
        assert!(
            legend.rows == 1 || last_row <= height as f32 - 4.0 * s,
            "{height} px x{scale}: rows end at {last_row}"
        );
        let last_col = legend.slot((legend.cols() - 1) * legend.rows).0;
        assert!(last_col < legend.width as f32);
    }
    assert_eq!(Legend::new(all.clone(), 100, 1).cols(), 5);
    assert_eq!(Legend::new(all.clone(), 1300, 2).cols(), 1);

    // A short map gets a wider panel, not a taller image or lost entries.
    let env = env();
    let world = env.world().unwrap();
    let opts = SnapshotOptions {
        pixels_per_m: 4.0,
        crop: Some((world.ego.pos, 6.0)),
        ..Default::default()
    };
    let keys = draw_map(world, None, &opts).unwrap().used_keys();
    let legend = Legend::new(keys.clone(), 48, 1);
    assert!(
        legend.cols() >= 2,
        "{} entries in {} column",
        keys.len(),
        legend.cols()
    );
    let p = render(world, None, &opts).unwrap();
    assert_eq!((p.width(), p.height()), (48 + legend.width, 48));
}

#[test]
fn oversized_request_is_refused() {
    let env = env();
    let world = env.world().unwrap();
    let opts = SnapshotOptions {
        pixels_per_m: 100.0,
        ..Default::default()
    };
    match render(world, None, &opts) {
        Err(e @ SnapshotError::TooLarge { width, height, max }) => {
            assert_eq!(max, MAX_SIDE);
            assert!(width > MAX_SIDE || height > MAX_SIDE, "{width}x{height}");
            assert!(e.to_string().contains("--pixels-per-m"), "{e}");
        }
        other => panic!("expected TooLarge, got {:?}", other.map(|p| p.width())),
    }
    assert!(matches!(
        map_area(world, &opts),
        Err(SnapshotError::TooLarge { .. })
    ));
    // A map within the limit is refused where the title strip or the panel takes the
    // whole image past it (before anything is drawn).
    let c = world.ego.pos;
    let cases = [
        // 7990 px square map, and the panel beside it.
        (Some((c, 3995.0)), "", (true, false)),
        // And a title strip above it.
        (Some((c, 3995.0)), "title", (true, true)),
    ];
    for (crop, title, (too_wide, too_tall)) in cases {
        let opts = SnapshotOptions {
            pixels_per_m: 1.0,
            crop,
            title: title.into(),
            ..Default::default()
        };
        let area = map_area(world, &opts).unwrap();
        assert!(area.width() <= MAX_SIDE && area.height() <= MAX_SIDE);
        match render(world, None, &opts) {
            Err(SnapshotError::TooLarge { width, height, .. }) => {
                assert_eq!(width > MAX_SIDE, too_wide, "{width}x{height}");
                assert_eq!(height > MAX_SIDE, too_tall, "{width}x{height}");
            }
            other => panic!("expected TooLarge, got {:?}", other.map(|p| p.width())),
        }
    }
}

#[test]
fn y_points_up_and_markers_land_where_they_are() {
    let env = env();
    let world = env.world().unwrap();
    let centre = world.ego.pos;
    let above = centre + Vec2::new(0.0, 20.0);
    let opts = SnapshotOptions {
        pixels_per_m: 4.0,
        crop: Some((centre, 40.0)),
        markers: vec![Marker {
            pos: above,
            kind: MarkerKind::Collision,
        }],
        ..Default::default()
    };
    let p = render(world, None, &opts).unwrap();
    let top = map_area(world, &opts).unwrap().y() as u32;
    // 20 m north of the centre is 80 px above it.
    assert_eq!(rgb_at(&p, 160, top + 80), rgb(COLLISION));
    assert_ne!(rgb_at(&p, 160, top + 240), rgb(COLLISION));
}

#[test]
fn save_png_writes_a_png_and_reports_unwritable_paths() {
    let env = env();
    let world = env.world().unwrap();
    let route = env.route().map(|t| &t.route);
    let opts = SnapshotOptions {
        pixels_per_m: 2.0,
        crop: Some((world.ego.pos, 30.0)),
        title: "crowded-sidewalk  seed 1  t = 0.0 s".into(),
        ..Default::default()
    };
    let path = std::env::temp_dir().join(format!("wayguard-topdown-{}.png", std::process::id()));
    save_png(world, route, &opts, &path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::remove_file(&path).ok();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"));

    let bad = std::env::temp_dir().join("wayguard-no-such-dir/x/y.png");
    match save_png(world, route, &opts, &bad) {
        Err(SnapshotError::Write { path, .. }) => assert!(path.contains("y.png")),
        other => panic!("expected Write error, got {other:?}"),
    }
}

#[test]
fn text_blits_glyph_bits() {
    let env = env();
    let world = env.world().unwrap();
    let opts = SnapshotOptions {
        pixels_per_m: 1.0,
        crop: Some((world.ego.pos, 10.0)),
        ..Default::default()
    };
    let view = View::new(world, &opts).unwrap();
    let mut c = Canvas {
        pixmap: Pixmap::new(view.width, view.height).unwrap(),
        view,
        used: [false; Key::ALL.len()],
    };
    c.draw_text(0.0, 0.0, "A", 2, INK);
    let glyph = font8x8::BASIC_FONTS.get('A').unwrap();
    let bits: u32 = glyph.iter().map(|b| b.count_ones()).sum();
    let inked = c
        .pixmap
        .pixels()
        .iter()
        .filter(|p| p.alpha() == 255)
        .count();
    assert_eq!(inked as u32, bits * 4);
}

/// Writes example images for a person to look at:
/// `cargo test -p wayguard-sim topdown::tests::example_images -- --ignored`.
#[test]
#[ignore]
fn example_images() {
    let mut env = Env::new(Scenario::load("signalized-crossing", None).unwrap()).unwrap();
    env.reset(3).unwrap();
    let mut trail = Vec::new();
    for _ in 0..20 {
        trail.push(env.world().unwrap().ego.pos);
        env.step(wayguard_core::ego::Action::Forward);
    }
    let world = env.world().unwrap();
    let route = env.route().map(|t| &t.route);
    trail.push(world.ego.pos);
    let ego = world.ego.pos;
    let markers = vec![
        Marker {
            pos: ego + Vec2::new(4.0, 3.0),
            kind: MarkerKind::TtcConflict,
        },
        Marker {
            pos: ego + Vec2::new(-4.0, 3.0),
            kind: MarkerKind::PetConflict,
        },
        Marker {
            pos: ego + Vec2::new(0.0, -5.0),
            kind: MarkerKind::Collision,
        },
    ];
    let title = format!("signalized-crossing  seed 3  t = {:.1} s", world.time);
    let full = SnapshotOptions {
        trail: trail.clone(),
        markers: markers.clone(),
        title: title.clone(),
        ..Default::default()
    };
    save_png(
        world,
        route,
        &full,
        std::path::Path::new("/tmp/topdown_full.png"),
    )
    .unwrap();
    let crop = SnapshotOptions {
        pixels_per_m: 6.0,
        crop: Some((ego, 30.0)),
        trail,
        markers,
        title,
    };
    save_png(
        world,
        route,
        &crop,
        std::path::Path::new("/tmp/topdown_crop.png"),
    )
    .unwrap();

    // What `wayguard sim snapshot --crop-m 30 --pixels-per-m 7` shows: a 420 px crop
    // around the ego after 200 decisions of the heuristic policy.
    use wayguard_sim::policy::{EgoPolicy, HeuristicPolicy};
    let mut env = Env::new(Scenario::load("signalized-crossing", None).unwrap()).unwrap();
    let mut obs = env.reset(1).unwrap();
    let mut policy = HeuristicPolicy::new(env.world().unwrap().ego_params);
    let mut trail = vec![obs.ego.pos];
    let mut markers = Vec::new();
    let mut steps = 0;
    for _ in 0..200 {
        let step = env.step(policy.act(&obs, env.town()));
        steps += 1;
        markers.extend(Marker::from_step(&step));
        obs = step.obs;
        trail.push(obs.ego.pos);
        if step.terminated || step.truncated {
            break;
        }
    }
    let world = env.world().unwrap();
    let opts = SnapshotOptions {
        pixels_per_m: 7.0,
        crop: Some((obs.ego.pos, 30.0)),
        trail,
        markers,
        title: format!(
            "signalized-crossing  seed 1  t = {:.1} s  heuristic, {steps} steps",
            world.time
        ),
    };
    let path = std::path::Path::new("/tmp/topdown_crop_panel.png");
    save_png(world, env.route().map(|t| &t.route), &opts, path).unwrap();
    let area = map_area(world, &opts).unwrap();
    let p = render(world, env.route().map(|t| &t.route), &opts).unwrap();
    eprintln!(
        "{}: {}x{} image, map {}x{} at (0, {}), {steps} steps",
        path.display(),
        p.width(),
        p.height(),
        area.width(),
        area.height(),
        area.y()
    );
}
