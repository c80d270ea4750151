//! Text in pictures: `font8x8` bitmap glyphs blitted into a `tiny_skia` pixmap, so every
//! picture wayguard draws (top-down maps, plots, annotated camera frames) labels itself
//! without a font file or a text shaper.

use font8x8::UnicodeFonts;

/// Blits 8x8 `font8x8` glyphs, each set bit a `scale` x `scale` square; unknown characters
/// show as '?'. Pixels outside the image are dropped. Shared by every picture wayguard draws.
pub fn blit_text(
    pixmap: &mut tiny_skia::Pixmap,
    x: f32,
    y: f32,
    text: &str,
    scale: u32,
    colour: tiny_skia::PremultipliedColorU8,
) {
    let (w, h) = (pixmap.width() as i64, pixmap.height() as i64);
    let pixels = pixmap.pixels_mut();
    let (x0, y0, s) = (x.round() as i64, y.round() as i64, scale as i64);
    for (i, ch) in text.chars().enumerate() {
        let glyph = font8x8::BASIC_FONTS
            .get(ch)
            .or_else(|| font8x8::BASIC_FONTS.get('?'))
            .unwrap_or([0; 8]);
        let gx = x0 + i as i64 * 8 * s;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits >> col & 1 == 0 {
                    continue;
                }
                for dy in 0..s {
                    for dx in 0..s {
                        let px = gx + col * s + dx;
                        let py = y0 + row as i64 * s + dy;
                        if (0..w).contains(&px) && (0..h).contains(&py) {
                            pixels[(py * w + px) as usize] = colour;
                        }
                    }
                }
            }
        }
    }
}

/// Width in pixels of `text` drawn by [`blit_text`].
pub fn text_width(text: &str, scale: u32) -> u32 {
    text.chars().count() as u32 * 8 * scale
}
