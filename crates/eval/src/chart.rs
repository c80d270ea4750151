//! The report's comparison charts, beside [`crate::plot`]'s line charts and drawn the same way
//! (tiny-skia and the simulator's bitmap font, no system fonts): horizontal bars with their
//! 95 % intervals as whiskers and an optional reference tick (per-class IoU, latency per
//! stage, interventions by reason), and a scatter of labelled points with intervals on both
//! axes (success against collision episodes, one point per policy).

use crate::plot::PlotError;
use std::path::Path;
use tiny_skia::{Color, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};
use wayguard_core::text::{blit_text, text_width};

/// One bar: its label, value, optional 95 % interval and optional reference value (drawn as a
/// tick, e.g. the reference thesis' figure).
#[derive(Clone, Debug, PartialEq)]
pub struct Bar {
    pub label: String,
    pub value: f64,
    pub ci95: Option<(f64, f64)>,
    pub reference: Option<f64>,
}

/// One labelled point with optional intervals on each axis.
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    pub label: String,
    pub x: f64,
    pub y: f64,
    pub x_ci95: Option<(f64, f64)>,
    pub y_ci95: Option<(f64, f64)>,
}

/// A fixed axis range, or `None`: fitted to the data (from 0).
pub type AxisRange = Option<(f64, f64)>;

const INK: (u8, u8, u8) = (30, 30, 30);
const BAR: (u8, u8, u8) = (30, 90, 200);
const WHISKER: (u8, u8, u8) = (20, 20, 20);
const REFERENCE: (u8, u8, u8) = (220, 80, 40);
const ROW_H: f32 = 16.0;

fn paint((r, g, b): (u8, u8, u8)) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(r, g, b, 255);
    p
}

fn ink((r, g, b): (u8, u8, u8)) -> tiny_skia::PremultipliedColorU8 {
    tiny_skia::PremultipliedColorU8::from_rgba(r, g, b, 255).expect("opaque colours are valid")
}

fn segment(pm: &mut Pixmap, (x0, y0): (f32, f32), (x1, y1): (f32, f32), colour: (u8, u8, u8)) {
    let mut path = PathBuilder::new();
    path.move_to(x0, y0);
    path.line_to(x1, y1);
    if let Some(path) = path.finish() {
        let stroke = Stroke {
            width: 1.2,
            ..Stroke::default()
        };
        pm.stroke_path(&path, &paint(colour), &stroke, Transform::identity(), None);
    }
}

/// The chart's title, at double size where it fits the picture's width.
fn title_text(pm: &mut Pixmap, title: &str) {
    let scale = if text_width(title, 2) + 16 <= pm.width() {
        2
    } else {
        1
    };
    blit_text(pm, 8.0, 8.0, title, scale, ink(INK));
}

fn save(pm: &Pixmap, out: &Path) -> Result<(), PlotError> {
    pm.save_png(out).map_err(|e| PlotError::Write {
        path: out.display().to_string(),
        message: e.to_string(),
    })
}

fn tick(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// The axis range: from 0 (or the smallest value below it) to the largest value, interval or
/// reference, or `fixed`.
fn range(values: impl Iterator<Item = f64>, fixed: AxisRange) -> (f64, f64) {
    if let Some(r) = fixed {
        return r;
    }
    let (mut lo, mut hi) = (0.0f64, f64::MIN);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if hi <= lo { (lo, lo + 1.0) } else { (lo, hi) }
}

/// Horizontal bars, one row each, with whiskers for their intervals and ticks for their
/// reference values; `x_range` fixes the axis (e.g. 0..1 for IoU). Writes a PNG.
pub fn draw_bars(
    title: &str,
    bars: &[Bar],
    x_range: AxisRange,
    out: &Path,
) -> Result<(), PlotError> {
    let label_w = bars
        .iter()
        .map(|b| text_width(&b.label, 1))
        .max()
        .unwrap_or(0) as f32
        + 12.0;
    let (plot_w, top) = (420.0f32, 40.0f32);
    let width = (label_w + plot_w + 70.0) as u32;
    let height = (top + ROW_H * bars.len().max(1) as f32 + 24.0) as u32;
    let mut pm = Pixmap::new(width, height).expect("non-zero size");
    pm.fill(Color::WHITE);
    title_text(&mut pm, title);
    let (lo, hi) = range(
        bars.iter().flat_map(|b| {
            [Some(b.value), b.ci95.map(|c| c.1), b.reference]
                .into_iter()
                .flatten()
        }),
        x_range,
    );
    let sx = |v: f64| label_w + ((v.clamp(lo, hi) - lo) / (hi - lo)) as f32 * plot_w;
    for (i, b) in bars.iter().enumerate() {
        let y = top + ROW_H * i as f32;
        blit_text(&mut pm, 4.0, y + 4.0, &b.label, 1, ink(INK));
        if b.value.is_finite() {
            let (a, z) = (sx(lo.max(0.0).min(b.value)), sx(b.value.max(lo.max(0.0))));
            if let Some(rect) = Rect::from_ltrb(a, y + 3.0, z.max(a + 1.0), y + ROW_H - 3.0) {
                pm.fill_rect(rect, &paint(BAR), Transform::identity(), None);
            }
            blit_text(
                &mut pm,
                label_w + plot_w + 6.0,
                y + 4.0,
                &tick(b.value),
                1,
                ink(INK),
            );
        }
        if let Some((l, h)) = b.ci95 {
            let mid = y + ROW_H / 2.0;
            segment(&mut pm, (sx(l), mid), (sx(h), mid), WHISKER);
            segment(&mut pm, (sx(l), mid - 4.0), (sx(l), mid + 4.0), WHISKER);
            segment(&mut pm, (sx(h), mid - 4.0), (sx(h), mid + 4.0), WHISKER);
        }
        if let Some(r) = b.reference {
            segment(
                &mut pm,
                (sx(r), y + 1.0),
                (sx(r), y + ROW_H - 1.0),
                REFERENCE,
            );
        }
    }
    let axis_y = top + ROW_H * bars.len().max(1) as f32 + 4.0;
    segment(
        &mut pm,
        (label_w, axis_y),
        (label_w + plot_w, axis_y),
        (120, 120, 120),
    );
    blit_text(&mut pm, label_w, axis_y + 4.0, &tick(lo), 1, ink(INK));
    let right = tick(hi);
    let right_x = label_w + plot_w - text_width(&right, 1) as f32;
    blit_text(&mut pm, right_x, axis_y + 4.0, &right, 1, ink(INK));
    if bars.iter().any(|b| b.reference.is_some()) {
        let note = "| reference";
        let x = width as f32 - text_width(note, 1) as f32 - 8.0;
        blit_text(&mut pm, x, 24.0, note, 1, ink(REFERENCE));
    }
    save(&pm, out)
}

/// Labelled points with cross-shaped intervals on a plane with the axes named `x_name` and
/// `y_name`; `x_range` / `y_range` fix the axes. Writes a PNG.
pub fn draw_scatter(
    title: &str,
    (x_name, y_name): (&str, &str),
    points: &[Point],
    (x_range, y_range): (AxisRange, AxisRange),
    out: &Path,
) -> Result<(), PlotError> {
    let (w, h, left, top) = (760u32, 460u32, 56.0f32, 56.0f32);
    let (pw, ph) = (w as f32 - left - 24.0, h as f32 - top - 40.0);
    let mut pm = Pixmap::new(w, h).expect("non-zero size");
    pm.fill(Color::WHITE);
    title_text(&mut pm, title);
    let (xl, xh) = range(
        points
            .iter()
            .flat_map(|p| [p.x, p.x_ci95.map_or(p.x, |c| c.1)]),
        x_range,
    );
    let (yl, yh) = range(
        points
            .iter()
            .flat_map(|p| [p.y, p.y_ci95.map_or(p.y, |c| c.1)]),
        y_range,
    );
    let sx = |v: f64| left + ((v.clamp(xl, xh) - xl) / (xh - xl)) as f32 * pw;
    let sy = |v: f64| top + ph - ((v.clamp(yl, yh) - yl) / (yh - yl)) as f32 * ph;
    let grey = (120, 120, 120);
    segment(&mut pm, (left, top), (left, top + ph), grey);
    segment(&mut pm, (left, top + ph), (left + pw, top + ph), grey);
    blit_text(&mut pm, 2.0, top, &tick(yh), 1, ink(INK));
    blit_text(&mut pm, 2.0, top + ph - 8.0, &tick(yl), 1, ink(INK));
    blit_text(&mut pm, left, top + ph + 6.0, &tick(xl), 1, ink(INK));
    let right = tick(xh);
    let right_x = left + pw - text_width(&right, 1) as f32;
    blit_text(&mut pm, right_x, top + ph + 6.0, &right, 1, ink(INK));
    let x_label_x = left + pw / 2.0 - text_width(x_name, 1) as f32 / 2.0;
    blit_text(&mut pm, x_label_x, top + ph + 20.0, x_name, 1, ink(INK));
    blit_text(&mut pm, left + 4.0, top - 16.0, y_name, 1, ink(INK));
    const COLOURS: [(u8, u8, u8); 6] = [
        (30, 90, 200),
        (220, 80, 40),
        (40, 160, 70),
        (150, 60, 170),
        (200, 160, 0),
        (90, 90, 90),
    ];
    for (i, p) in points.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let (x, y) = (sx(p.x), sy(p.y));
        if let Some((l, h)) = p.x_ci95 {
            segment(&mut pm, (sx(l), y), (sx(h), y), c);
        }
        if let Some((l, h)) = p.y_ci95 {
            segment(&mut pm, (x, sy(l)), (x, sy(h)), c);
        }
        if let Some(rect) = Rect::from_xywh(x - 3.0, y - 3.0, 6.0, 6.0) {
            pm.fill_rect(rect, &paint(c), Transform::identity(), None);
        }
        // Labels that would run off the right edge go to the left of their point.
        let label_w = text_width(&p.label, 1) as f32;
        let lx = if x + 5.0 + label_w > w as f32 - 4.0 {
            (x - 5.0 - label_w).max(2.0)
        } else {
            x + 5.0
        };
        blit_text(&mut pm, lx, y - 10.0, &p.label, 1, ink(c));
    }
    save(&pm, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bars_and_points_draw_pictures_and_a_bad_path_is_named() {
        let dir = std::env::temp_dir().join(format!("wayguard-chart-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bars = [
            Bar {
                label: "road".into(),
                value: 0.9,
                ci95: Some((0.85, 0.95)),
                reference: Some(0.8),
            },
            Bar {
                label: "rider".into(),
                value: f64::NAN,
                ci95: None,
                reference: None,
            },
        ];
        draw_bars("IoU", &bars, Some((0.0, 1.0)), &dir.join("bars.png")).unwrap();
        let points = [Point {
            label: "planner".into(),
            x: 0.03,
            y: 0.83,
            x_ci95: Some((0.01, 0.08)),
            y_ci95: Some((0.75, 0.89)),
        }];
        let out = dir.join("points.png");
        draw_scatter(
            "policies",
            ("collision", "success"),
            &points,
            (None, None),
            &out,
        )
        .unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 100);
        let bad = dir.join("missing/bars.png");
        let err = draw_bars("IoU", &bars, None, &bad).unwrap_err().to_string();
        assert!(err.contains("missing/bars.png"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
