//! Rain streaks in screen space: their layout in columns of the sheared image.

use super::*;

/// A frame's rain streak layout: streaks stand in columns of the sheared image (along a
/// streak `u = x - slant y` is constant), at most one in each segment of a column, each
/// placed and sized by hashes of its column and segment.
pub(super) struct StreakLayout {
    pub(super) slant: f32,
    pub(super) column_px: f32,
    pub(super) segment_px: f32,
    pub(super) half_width: f32,
    pub(super) length_px: (f32, f32),
    pub(super) density: f32,
    pub(super) alpha: f32,
    pub(super) key: u32,
}

/// One column's streak line and segment phase.
pub(super) struct StreakColumn {
    pub(super) centre: f32,
    pub(super) phase_px: f32,
}

impl StreakLayout {
    pub(super) fn new(rain: &Rain, rows_scale: f32, salt: u64) -> Self {
        let s = rows_scale.max(0.25);
        Self {
            slant: rain.slant,
            column_px: rain.column_px * s,
            segment_px: rain.segment_px * s,
            half_width: 0.55 + 0.25 * s,
            length_px: (rain.length_px.0 * s, rain.length_px.1 * s),
            density: rain.density,
            alpha: rain.alpha,
            key: fold(rain.seed ^ salt),
        }
    }

    pub(super) fn column(&self, col: i32) -> StreakColumn {
        let hc = hash32(col as u32, 0x51ED_270B, self.key);
        let free = (self.column_px - 2.0 * self.half_width).max(0.0);
        StreakColumn {
            centre: col as f32 * self.column_px + self.half_width + unit16(hc) * free,
            phase_px: unit16(hc >> 16) * self.segment_px,
        }
    }

    /// The streak in segment `seg` of column `col`, if any: where it starts and how long
    /// it is, along v = y + phase.
    pub(super) fn segment(&self, col: i32, seg: i32) -> Option<(f32, f32)> {
        let h = hash32(col as u32, seg as u32, self.key);
        if unit16(h) >= self.density {
            return None;
        }
        let (l0, l1) = self.length_px;
        let len = l0 + (l1 - l0) * unit16(h >> 16);
        let h2 = hash32(h, 0x2545_F491, self.key);
        let start = seg as f32 * self.segment_px + unit16(h2) * (self.segment_px - len).max(0.0);
        Some((start, len))
    }

    /// Opacity at a point `across` pixels beside a streak's line, a fraction `along` of
    /// its length down it: brightest along the middle.
    pub(super) fn opacity(&self, across: f32, along: f32) -> f32 {
        if across >= self.half_width || !(0.0..1.0).contains(&along) {
            return 0.0;
        }
        self.alpha * (1.0 - across / self.half_width) * (4.0 * along * (1.0 - along)).min(1.0)
    }

    /// How much of pixel (i, j) a streak covers, 0 to `alpha`.
    pub(super) fn at(&self, i: usize, j: usize) -> f32 {
        let (x, y) = (i as f32 + 0.5, j as f32 + 0.5);
        let u = x - self.slant * y;
        let col = floor_f32(u / self.column_px) as i32;
        let c = self.column(col);
        let across = (u - c.centre).abs();
        if across >= self.half_width {
            return 0.0;
        }
        let v = y + c.phase_px;
        let seg = floor_f32(v / self.segment_px) as i32;
        match self.segment(col, seg) {
            Some((start, len)) => self.opacity(across, (v - start) / len),
            None => 0.0,
        }
    }

    /// Every pixel's streak opacity for a `width` x `height` image, drawn streak by streak
    /// (the same values as [`Self::at`] pixel by pixel, for a fraction of the work).
    pub(super) fn mask(&self, width: usize, height: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; width * height];
        let (w, h) = (width as f32, height as f32);
        let u_lo = (-self.slant * h).min(0.0) - 1.0;
        let u_hi = w + (-self.slant * h).max(0.0) + 1.0;
        let c0 = floor_f32(u_lo / self.column_px) as i32;
        let c1 = floor_f32(u_hi / self.column_px) as i32;
        for col in c0..=c1 {
            let c = self.column(col);
            let s0 = floor_f32(c.phase_px / self.segment_px) as i32;
            let s1 = floor_f32((h + c.phase_px) / self.segment_px) as i32;
            for seg in s0..=s1 {
                let Some((start, len)) = self.segment(col, seg) else {
                    continue;
                };
                // Rows whose centre y (v = y + phase) falls in [start, start + len).
                let j0 = (start - c.phase_px - 0.5).max(0.0);
                let j1 = (start + len - c.phase_px - 0.5).min(h - 1.0);
                let (j0, j1) = (ceil_f32(j0) as i64, floor_f32(j1) as i64);
                for j in j0.max(0)..=j1.min(height as i64 - 1) {
                    let y = j as f32 + 0.5;
                    let along = (y + c.phase_px - start) / len;
                    let x_mid = c.centre + self.slant * y;
                    let i0 = ceil_f32(x_mid - self.half_width - 0.5).max(0.0) as i64;
                    let i1 = floor_f32(x_mid + self.half_width - 0.5).min(w - 1.0) as i64;
                    for i in i0..=i1 {
                        let u = i as f32 + 0.5 - self.slant * y;
                        // Pixels near the line but in the next column belong to that one.
                        if floor_f32(u / self.column_px) as i32 != col {
                            continue;
                        }
                        let k = self.opacity((u - c.centre).abs(), along);
                        if k > 0.0 {
                            out[j as usize * width + i as usize] = k;
                        }
                    }
                }
            }
        }
        out
    }
}
