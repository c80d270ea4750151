//! Around the map: the title strip, the legend panel and the scale bar.

use super::*;

impl Canvas {
    // Around the map: title strip and legend panel.

    pub(super) fn used_keys(&self) -> Vec<Key> {
        Key::ALL
            .iter()
            .copied()
            .filter(|&k| self.used[k as usize])
            .collect()
    }

    /// The whole image: the map under the title strip, with the legend panel to its right.
    /// The image is as wide as the map and the panel together, or as the title where that is
    /// wider (up to the size limit, beyond which the title is cut).
    pub(super) fn frame(self, title: &str) -> Result<Pixmap, SnapshotError> {
        let (map_w, map_h) = (self.view.width, self.view.height);
        let scale = text_scale(map_w);
        let pad = 4 * scale;
        let title_h = title_height(title, scale);
        let legend = Legend::new(self.used_keys(), map_h, scale);
        let title_w = if title.is_empty() {
            0
        } else {
            text_width(title, scale) + 2 * pad
        };
        let width = map_w
            .saturating_add(legend.width)
            .max(title_w.min(MAX_SIDE));
        let height = title_h + map_h;
        check_size(width, height)?;
        let mut out = Pixmap::new(width, height).ok_or(too_large(width, height))?;
        out.pixels_mut().fill(SIDE.premultiplied());
        let (map_w, w) = (map_w as usize, width as usize);
        for (y, row) in self.pixmap.pixels().chunks_exact(map_w).enumerate() {
            let at = (y + title_h as usize) * w;
            out.pixels_mut()[at..at + map_w].copy_from_slice(row);
        }
        let mut c = Canvas {
            pixmap: out,
            ..self
        };
        c.draw_text(pad as f32, pad as f32, title, scale, INK);
        c.legend(&legend, map_w as f32, title_h as f32);
        Ok(c.pixmap)
    }

    /// Draws `legend` in its panel, whose top-left corner is (`x0`, `y0`).
    pub(super) fn legend(&mut self, legend: &Legend, x0: f32, y0: f32) {
        let s = legend.scale as f32;
        let (swatch, gap) = (8.0 * s, 3.0 * s);
        for (i, key) in legend.keys.iter().enumerate() {
            let (label, colour, kind) = key.entry();
            let (x, y) = legend.slot(i);
            let (x, y) = (x0 + x, y0 + y);
            self.swatch(x, y, swatch, colour, kind);
            self.draw_text(x + swatch + gap, y, label, legend.scale, INK);
        }
    }

    pub(super) fn swatch(&mut self, x: f32, y: f32, size: f32, c: Rgba, kind: Swatch) {
        let centre = (x + size / 2.0, y + size / 2.0);
        match kind {
            Swatch::Fill => {
                self.fill_px_rect(x, y, size, size, c);
                self.stroke_px_rect(x, y, size, size, 1.0, SWATCH_EDGE);
            }
            Swatch::Disc => {
                self.px_disc(centre, size / 2.0, c);
                self.px_ring(centre, size / 2.0, 1.0, SWATCH_EDGE);
            }
            Swatch::Line => {
                // Dark behind the line so white and translucent lines still show.
                self.fill_px_rect(x, y, size, size, GROUND_ROAD);
                let pts = [(x, centre.1), (x + size, centre.1)];
                self.stroke_path(px_path(&pts, false), c, &stroke(size / 3.0, LineCap::Butt));
            }
            Swatch::Outline => {
                self.fill_px_rect(x, y, size, size, PARKED);
                let w = (size / 4.0).max(1.5);
                self.stroke_px_rect(x + w / 2.0, y + w / 2.0, size - w, size - w, w, c);
            }
            Swatch::Cross => self.px_cross(centre, size / 2.0 - 1.0, (size / 5.0).max(1.5), c),
        }
    }

    /// A 10 m bar in the map's bottom-right corner.
    pub(super) fn scale_bar(&mut self, scale: u32) {
        let s = scale as f32;
        let pad = 4.0 * s;
        let label = "10 m";
        let bar = (10.0 * self.view.ppm) as f32;
        let inner_w = bar.max(text_width(label, scale) as f32);
        let (box_w, box_h) = (inner_w + 2.0 * pad, 8.0 * s + 7.0 * s + 2.0 * pad);
        let x0 = self.view.width as f32 - box_w - pad;
        let y0 = self.view.height as f32 - box_h - pad;
        self.fill_px_rect(x0, y0, box_w, box_h, PANEL);
        let text_x = x0 + pad + (inner_w - text_width(label, scale) as f32) / 2.0;
        self.draw_text(text_x, y0 + pad, label, scale, INK);
        let bar_x = x0 + pad + (inner_w - bar) / 2.0;
        let bar_y = y0 + box_h - pad - 2.0 * s;
        self.fill_px_rect(bar_x, bar_y, bar, 2.0 * s, INK);
        for x in [bar_x, bar_x + bar - s] {
            self.fill_px_rect(x, bar_y - 4.0 * s, s, 4.0 * s, INK);
        }
    }

    pub(super) fn draw_text(&mut self, x: f32, y: f32, text: &str, scale: u32, c: Rgba) {
        blit_text(&mut self.pixmap, x, y, text, scale, c.premultiplied());
    }
}
