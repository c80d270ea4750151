//! The mapping from world metres to map pixels (y flipped), over the whole town or a crop.

use super::*;

/// The world square or rectangle the image shows and how it maps to pixels.
#[derive(Clone, Copy, Debug)]
pub(super) struct View {
    pub(super) region: Rect,
    pub(super) ppm: f64,
    pub(super) width: u32,
    pub(super) height: u32,
}

/// Pixels needed to cover `px` (rounded up), tolerating floating-point noise so that
/// 80.000000000001 px is 80, not 81. Never zero, so a degenerate request still gives an image.
pub(super) fn pixel_count(px: f64) -> u32 {
    ((px - 1e-6).ceil() as u32).max(1)
}

impl View {
    pub(super) fn new(world: &World, opts: &SnapshotOptions) -> Result<Self, SnapshotError> {
        let ppm = opts.pixels_per_m;
        let (region, side) = match opts.crop {
            // The side is taken from the half-size, not from max - min, so that a 40 m
            // half-size at 4 px/m is exactly 320 px wherever the centre is.
            Some((c, half)) => {
                let h = half.abs();
                (
                    Rect::new(c.x - h, c.y - h, c.x + h, c.y + h),
                    Vec2::new(2.0 * h, 2.0 * h),
                )
            }
            None => (world.town.bounds, world.town.bounds.size()),
        };
        let (width, height) = (pixel_count(side.x * ppm), pixel_count(side.y * ppm));
        if width > MAX_SIDE || height > MAX_SIDE {
            return Err(SnapshotError::TooLarge {
                width,
                height,
                max: MAX_SIDE,
            });
        }
        Ok(Self {
            region,
            ppm,
            width,
            height,
        })
    }

    pub(super) fn px(&self, p: Vec2) -> (f32, f32) {
        (
            ((p.x - self.region.min.x) * self.ppm) as f32,
            ((self.region.max.y - p.y) * self.ppm) as f32,
        )
    }

    /// World point at the centre of pixel (`px`, `py`), kept inside the region: the last
    /// column and row of a rounded-up image reach past it, and should repeat the town's edge
    /// rather than show (and list) "outside town".
    pub(super) fn pixel_centre(&self, px: u32, py: u32) -> Vec2 {
        Vec2::new(
            (self.region.min.x + (px as f64 + 0.5) / self.ppm).min(self.region.max.x),
            (self.region.max.y - (py as f64 + 0.5) / self.ppm).max(self.region.min.y),
        )
    }

    /// A length in metres in pixels, but never under `min_px`.
    pub(super) fn len(&self, m: f64, min_px: f32) -> f32 {
        ((m * self.ppm) as f32).max(min_px)
    }

    /// Whether anything within `margin_m` of `r` can show; keeps the legend to what is drawn.
    pub(super) fn sees(&self, r: Rect, margin_m: f64) -> bool {
        let m = margin_m + 10.0 / self.ppm.max(1e-9);
        r.max.x >= self.region.min.x - m
            && r.min.x <= self.region.max.x + m
            && r.max.y >= self.region.min.y - m
            && r.min.y <= self.region.max.y + m
    }

    pub(super) fn sees_point(&self, p: Vec2, margin_m: f64) -> bool {
        self.sees(Rect { min: p, max: p }, margin_m)
    }
}

pub(super) fn bounds_of(points: &[Vec2]) -> Option<Rect> {
    let first = *points.first()?;
    Some(points.iter().fold(
        Rect {
            min: first,
            max: first,
        },
        |r, p| Rect {
            min: Vec2::new(r.min.x.min(p.x), r.min.y.min(p.y)),
            max: Vec2::new(r.max.x.max(p.x), r.max.y.max(p.y)),
        },
    ))
}
