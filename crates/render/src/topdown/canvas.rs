//! The canvas the map is drawn on: paths, discs, rings and boxes in pixels or in metres, and
//! which legend keys the drawing used.

use super::*;

pub(super) fn paint(c: Rgba) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(c.0, c.1, c.2, c.3);
    p.anti_alias = true;
    p
}

pub(super) fn stroke(width: f32, cap: LineCap) -> Stroke {
    Stroke {
        width,
        line_cap: cap,
        line_join: LineJoin::Round,
        ..Stroke::default()
    }
}

pub(super) fn px_path(points: &[(f32, f32)], closed: bool) -> Option<tiny_skia::Path> {
    let (first, rest) = points.split_first()?;
    let mut pb = PathBuilder::new();
    pb.move_to(first.0, first.1);
    for p in rest {
        pb.line_to(p.0, p.1);
    }
    if closed {
        pb.close();
    }
    pb.finish()
}

pub(super) struct Canvas {
    pub(super) pixmap: Pixmap,
    pub(super) view: View,
    pub(super) used: [bool; Key::ALL.len()],
}

impl Canvas {
    pub(super) fn mark(&mut self, key: Key) {
        self.used[key as usize] = true;
    }

    // Pixel-space primitives. Degenerate paths (zero size, NaN) are skipped, not errors.

    pub(super) fn fill_path(&mut self, path: Option<tiny_skia::Path>, c: Rgba) {
        if let Some(path) = path {
            self.pixmap.fill_path(
                &path,
                &paint(c),
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }

    pub(super) fn stroke_path(&mut self, path: Option<tiny_skia::Path>, c: Rgba, s: &Stroke) {
        if let Some(path) = path {
            self.pixmap
                .stroke_path(&path, &paint(c), s, Transform::identity(), None);
        }
    }

    pub(super) fn fill_px_rect(&mut self, x: f32, y: f32, w: f32, h: f32, c: Rgba) {
        if let Some(r) = tiny_skia::Rect::from_xywh(x, y, w, h) {
            self.pixmap
                .fill_rect(r, &paint(c), Transform::identity(), None);
        }
    }

    pub(super) fn stroke_px_rect(&mut self, x: f32, y: f32, w: f32, h: f32, width: f32, c: Rgba) {
        let pts = [(x, y), (x + w, y), (x + w, y + h), (x, y + h)];
        self.stroke_path(px_path(&pts, true), c, &stroke(width, LineCap::Butt));
    }

    pub(super) fn px_disc(&mut self, (x, y): (f32, f32), r: f32, c: Rgba) {
        self.fill_path(PathBuilder::from_circle(x, y, r), c);
    }

    pub(super) fn px_ring(&mut self, (x, y): (f32, f32), r: f32, width: f32, c: Rgba) {
        self.stroke_path(
            PathBuilder::from_circle(x, y, r),
            c,
            &stroke(width, LineCap::Butt),
        );
    }

    pub(super) fn px_cross(&mut self, (x, y): (f32, f32), half: f32, width: f32, c: Rgba) {
        let s = stroke(width, LineCap::Round);
        self.stroke_path(
            px_path(&[(x - half, y - half), (x + half, y + half)], false),
            c,
            &s,
        );
        self.stroke_path(
            px_path(&[(x - half, y + half), (x + half, y - half)], false),
            c,
            &s,
        );
    }

    // World-space primitives.

    pub(super) fn fill_polygon(&mut self, points: &[Vec2], c: Rgba) {
        let pts: Vec<_> = points.iter().map(|&p| self.view.px(p)).collect();
        self.fill_path(px_path(&pts, true), c);
    }

    pub(super) fn stroke_polyline(&mut self, points: &[Vec2], width: f32, c: Rgba, cap: LineCap) {
        let pts: Vec<_> = points.iter().map(|&p| self.view.px(p)).collect();
        self.stroke_path(px_path(&pts, false), c, &stroke(width, cap));
    }

    pub(super) fn fill_obb(&mut self, b: &Obb, c: Rgba) {
        self.fill_polygon(&b.corners(), c);
    }

    pub(super) fn outline_obb(&mut self, b: &Obb, width: f32, c: Rgba) {
        let pts: Vec<_> = b.corners().iter().map(|&p| self.view.px(p)).collect();
        self.stroke_path(px_path(&pts, true), c, &stroke(width, LineCap::Butt));
    }

    /// Fills a box, but draws one thinner than `min_px` as a line of that width along its
    /// long axis: a 0.2 m wall would otherwise fade to nothing under anti-aliasing.
    pub(super) fn fill_obb_min(&mut self, b: &Obb, min_px: f32, c: Rgba) {
        let (ax, ay) = b.axes();
        let (long, long_half, short_half) = if b.half.x >= b.half.y {
            (ax, b.half.x, b.half.y)
        } else {
            (ay, b.half.y, b.half.x)
        };
        let thickness = (2.0 * short_half * self.view.ppm) as f32;
        if thickness >= min_px {
            self.fill_obb(b, c);
            return;
        }
        let cap = if (2.0 * long_half * self.view.ppm) as f32 >= min_px {
            LineCap::Butt
        } else {
            LineCap::Square
        };
        let ends = [b.center - long * long_half, b.center + long * long_half];
        self.stroke_polyline(&ends, min_px, c, cap);
    }

    pub(super) fn fill_shape_min(&mut self, shape: &Shape, min_px: f32, c: Rgba) {
        match *shape {
            Shape::Disc { center, radius } => {
                let r = self.view.len(radius, min_px / 2.0);
                self.px_disc(self.view.px(center), r, c);
            }
            Shape::Box(b) => self.fill_obb_min(&b, min_px, c),
        }
    }
}
