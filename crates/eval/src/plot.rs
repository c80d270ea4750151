//! Training curves as pictures: a grid of line charts, one panel per column of a run's
//! `curves.csv` (and `validation.jsonl`), drawn with tiny-skia and the simulator's bitmap font,
//! so no system fonts or native libraries are needed.

use std::path::Path;
use tiny_skia::{
    Color, LineCap, Paint, PathBuilder, Pixmap, PremultipliedColorU8, Stroke, Transform,
};
use wayguard_core::text::{blit_text, text_width};

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: {message}")]
    Read { path: String, message: String },
    #[error("{path}: line {line}: {message}")]
    Parse {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{path}: cannot write the picture: {message}")]
    Write { path: String, message: String },
}

/// One panel: a title and (x, y) points.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub title: String,
    pub points: Vec<(f64, f64)>,
    /// Plot log10(y) (for losses spanning decades).
    pub log_y: bool,
}

/// Columns of a CSV with a header row, as panels against the first column. Columns named in
/// `skip` are left out.
pub fn panels_from_csv(path: &Path, skip: &[&str]) -> Result<Vec<Panel>, PlotError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| PlotError::Read {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or(PlotError::Read {
            path: p.clone(),
            message: "empty file".into(),
        })?
        .split(',')
        .collect();
    let mut panels: Vec<Panel> = header
        .iter()
        .skip(1)
        .map(|h| Panel {
            title: (*h).to_owned(),
            points: Vec::new(),
            log_y: h.starts_with("loss"),
        })
        .collect();
    for (i, line) in lines.enumerate() {
        let values: Vec<f64> = line
            .split(',')
            .map(|v| v.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| PlotError::Parse {
                path: p.clone(),
                line: i + 2,
                message: e.to_string(),
            })?;
        if values.len() != header.len() {
            return Err(PlotError::Parse {
                path: p.clone(),
                line: i + 2,
                message: format!("{} values for {} columns", values.len(), header.len()),
            });
        }
        for (panel, &v) in panels.iter_mut().zip(&values[1..]) {
            panel.points.push((values[0], v));
        }
    }
    panels.retain(|pl| !skip.contains(&pl.title.as_str()));
    Ok(panels)
}

/// Numeric fields of a JSON-lines file as panels against `x_key`.
pub fn panels_from_jsonl(path: &Path, x_key: &str) -> Result<Vec<Panel>, PlotError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| PlotError::Read {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let mut panels: Vec<Panel> = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| PlotError::Parse {
            path: p.clone(),
            line: i + 1,
            message: e.to_string(),
        })?;
        let Some(x) = v.get(x_key).and_then(|x| x.as_f64()) else {
            continue;
        };
        for (k, y) in v.as_object().into_iter().flatten() {
            let Some(y) = y.as_f64().filter(|_| k != x_key) else {
                continue;
            };
            let title = format!("val {k}");
            match panels.iter_mut().find(|pl| pl.title == title) {
                Some(pl) => pl.points.push((x, y)),
                None => panels.push(Panel {
                    title,
                    points: vec![(x, y)],
                    log_y: false,
                }),
            }
        }
    }
    Ok(panels)
}

const PANEL_W: u32 = 420;
const PANEL_H: u32 = 260;
const MARGIN: f32 = 44.0;

fn colour(r: u8, g: u8, b: u8) -> PremultipliedColorU8 {
    PremultipliedColorU8::from_rgba(r, g, b, 255).expect("opaque colours are valid")
}

/// Draws the panels in a grid of `columns` and writes a PNG.
pub fn draw(panels: &[Panel], title: &str, columns: usize, out: &Path) -> Result<(), PlotError> {
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns).max(1);
    let top = 28;
    let width = PANEL_W * columns as u32;
    let height = top + PANEL_H * rows as u32;
    let mut pm = Pixmap::new(width, height).expect("non-zero size");
    pm.fill(Color::WHITE);
    blit_text(&mut pm, 8.0, 8.0, title, 2, colour(20, 20, 20));
    for (i, panel) in panels.iter().enumerate() {
        let ox = (i % columns) as f32 * PANEL_W as f32;
        let oy = top as f32 + (i / columns) as f32 * PANEL_H as f32;
        draw_panel(&mut pm, panel, ox, oy);
    }
    pm.save_png(out).map_err(|e| PlotError::Write {
        path: out.display().to_string(),
        message: e.to_string(),
    })
}

fn fmt_tick(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.fract() == 0.0 && v.abs() < 1e7 {
        format!("{v:.0}")
    } else if v.abs() >= 1000.0 || v.abs() < 0.01 {
        format!("{v:.1e}")
    } else {
        format!("{v:.3}")
    }
}

fn draw_panel(pm: &mut Pixmap, panel: &Panel, ox: f32, oy: f32) {
    let line = [(panel.points.as_slice(), LINE_COLOURS[0])];
    draw_lines(pm, &panel.title, panel.log_y, None, &line, None, ox, oy);
}

/// One named line of a [`SeriesPanel`].
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// A panel of several named lines with a legend (method comparisons, reliability diagrams).
#[derive(Clone, Debug, PartialEq)]
pub struct SeriesPanel {
    pub title: String,
    pub series: Vec<Series>,
    pub log_y: bool,
    /// Fixed y range (e.g. 0..1 for probabilities); `None`: fitted to the data.
    pub y_range: Option<(f64, f64)>,
}

/// A line to draw: its points and its colour.
type Line<'a> = (&'a [(f64, f64)], (u8, u8, u8));

/// Colours of successive lines (the first is the single-series colour).
const LINE_COLOURS: [(u8, u8, u8); 6] = [
    (30, 90, 200),
    (150, 150, 150),
    (220, 80, 40),
    (40, 160, 70),
    (150, 60, 170),
    (200, 160, 0),
];

/// Draws panels of several lines each in a grid of `columns` and writes a PNG.
pub fn draw_series(
    panels: &[SeriesPanel],
    title: &str,
    columns: usize,
    out: &Path,
) -> Result<(), PlotError> {
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns).max(1);
    let top = 28;
    let mut pm =
        Pixmap::new(PANEL_W * columns as u32, top + PANEL_H * rows as u32).expect("non-zero size");
    pm.fill(Color::WHITE);
    blit_text(&mut pm, 8.0, 8.0, title, 2, colour(20, 20, 20));
    for (i, panel) in panels.iter().enumerate() {
        let ox = (i % columns) as f32 * PANEL_W as f32;
        let oy = top as f32 + (i / columns) as f32 * PANEL_H as f32;
        let lines: Vec<Line<'_>> = panel
            .series
            .iter()
            .enumerate()
            .map(|(k, s)| (s.points.as_slice(), LINE_COLOURS[k % LINE_COLOURS.len()]))
            .collect();
        let names: Vec<&str> = panel.series.iter().map(|s| s.name.as_str()).collect();
        draw_lines(
            &mut pm,
            &panel.title,
            panel.log_y,
            panel.y_range,
            &lines,
            Some(&names),
            ox,
            oy,
        );
    }
    pm.save_png(out).map_err(|e| PlotError::Write {
        path: out.display().to_string(),
        message: e.to_string(),
    })
}

#[allow(clippy::too_many_arguments)]
fn draw_lines(
    pm: &mut Pixmap,
    title: &str,
    log_y: bool,
    y_range: Option<(f64, f64)>,
    lines: &[Line<'_>],
    legend: Option<&[&str]>,
    ox: f32,
    oy: f32,
) {
    let ink = colour(30, 30, 30);
    let (pw, ph) = (
        PANEL_W as f32 - MARGIN - 12.0,
        PANEL_H as f32 - MARGIN - 24.0,
    );
    let (x0, y0) = (ox + MARGIN, oy + 20.0);
    let label = if log_y {
        format!("{title} (log10)")
    } else {
        title.to_owned()
    };
    blit_text(pm, x0, oy + 4.0, &label, 1, ink);
    let tf = |y: f64| if log_y { y.max(1e-12).log10() } else { y };
    let sets: Vec<Vec<(f64, f64)>> = lines
        .iter()
        .map(|(points, _)| {
            points
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|&(x, y)| (x, tf(y)))
                .collect()
        })
        .collect();
    let mut frame = PathBuilder::new();
    frame.move_to(x0, y0);
    frame.line_to(x0, y0 + ph);
    frame.line_to(x0 + pw, y0 + ph);
    let mut paint = Paint::default();
    paint.set_color_rgba8(120, 120, 120, 255);
    let thin = Stroke {
        width: 1.0,
        ..Stroke::default()
    };
    if let Some(path) = frame.finish() {
        pm.stroke_path(&path, &paint, &thin, Transform::identity(), None);
    }
    if sets.iter().all(|s| s.is_empty()) {
        blit_text(pm, x0 + 10.0, y0 + ph / 2.0, "no data", 1, ink);
        return;
    }
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in sets.iter().flatten() {
        xmin = xmin.min(x);
        xmax = xmax.max(x);
        ymin = ymin.min(y);
        ymax = ymax.max(y);
    }
    if let Some((lo, hi)) = y_range {
        (ymin, ymax) = (tf(lo), tf(hi));
    }
    if xmax <= xmin {
        xmax = xmin + 1.0;
    }
    if ymax <= ymin {
        ymax = ymin + 1.0;
    }
    let sx = |x: f64| x0 + ((x - xmin) / (xmax - xmin)) as f32 * pw;
    let sy = |y: f64| y0 + ph - ((y - ymin) / (ymax - ymin)) as f32 * ph;
    let s = Stroke {
        width: 1.5,
        line_cap: LineCap::Round,
        ..Stroke::default()
    };
    for (pts, &(_, (r, g, b))) in sets.iter().zip(lines) {
        let Some(first) = pts.first() else {
            continue;
        };
        let mut line = PathBuilder::new();
        line.move_to(sx(first.0), sy(first.1));
        for &(x, y) in &pts[1..] {
            line.line_to(sx(x), sy(y));
        }
        if pts.len() == 1 {
            line.line_to(sx(first.0) + 1.0, sy(first.1));
        }
        paint.set_color_rgba8(r, g, b, 255);
        if let Some(path) = line.finish() {
            pm.stroke_path(&path, &paint, &s, Transform::identity(), None);
        }
    }
    if let Some(names) = legend {
        for (k, (name, &(_, (r, g, b)))) in names.iter().zip(lines).enumerate() {
            let y = y0 + 4.0 + 11.0 * k as f32;
            blit_text(
                pm,
                x0 + pw - text_width(name, 1) as f32 - 4.0,
                y,
                name,
                1,
                colour(r, g, b),
            );
        }
    }
    let untf = |y: f64| if log_y { 10f64.powf(y) } else { y };
    let top_label = fmt_tick(untf(ymax));
    let bottom_label = fmt_tick(untf(ymin));
    blit_text(pm, ox + 2.0, y0, &top_label, 1, ink);
    blit_text(pm, ox + 2.0, y0 + ph - 8.0, &bottom_label, 1, ink);
    blit_text(pm, x0, y0 + ph + 6.0, &fmt_tick(xmin), 1, ink);
    let right = fmt_tick(xmax);
    blit_text(
        pm,
        x0 + pw - text_width(&right, 1) as f32,
        y0 + ph + 6.0,
        &right,
        1,
        ink,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_columns_become_panels_and_bad_rows_name_the_line() {
        let dir = std::env::temp_dir().join(format!("wayguard-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("curves.csv");
        std::fs::write(&csv, "step,lr,loss_total\n10,0.001,3.0\n20,0.002,2.0\n").unwrap();
        let panels = panels_from_csv(&csv, &[]).unwrap();
        assert_eq!(panels.len(), 2);
        assert_eq!(panels[1].points, vec![(10.0, 3.0), (20.0, 2.0)]);
        assert!(panels[1].log_y);
        let out = dir.join("curves.png");
        draw(&panels, "test", 2, &out).unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 100);
        std::fs::write(&csv, "step,lr\n10,abc\n").unwrap();
        let err = panels_from_csv(&csv, &[]).unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn several_series_draw_with_a_legend() {
        let dir = std::env::temp_dir().join(format!("wayguard-plot-series-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("series.png");
        let panel = SeriesPanel {
            title: "iou".into(),
            series: vec![
                Series {
                    name: "a".into(),
                    points: vec![(1.0, 0.5), (2.0, 0.4)],
                },
                Series {
                    name: "b".into(),
                    points: vec![(1.0, 0.3), (2.0, f64::NAN)],
                },
            ],
            log_y: false,
            y_range: Some((0.0, 1.0)),
        };
        draw_series(&[panel], "test", 1, &out).unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 100);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
