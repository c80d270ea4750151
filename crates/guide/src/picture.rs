//! The demo's annotated camera picture of one piece of advice: the camera view blended with
//! the panoptic colours (instance outlines, centres and light boxes as
//! `wayguard_vision::overlay` draws them), the forecast's danger heat in red, and below it a
//! text panel with the time, the proposed and executed actions, the shield's or the
//! watchdog's reason and what the person is told.

use crate::pipeline::Advice;
use tiny_skia::{Pixmap, PremultipliedColorU8};
use wayguard_core::Action;
use wayguard_core::text::blit_text;
use wayguard_vision::traffic_light::LightState;

/// Text lines below the image, 10 px each at glyph scale 1.
const PANEL_LINES: usize = 6;
const LINE_PX: usize = 10;
/// Opacity of the danger heat at probability 1: the scene stays readable beneath it.
const HEAT_ALPHA: f32 = 0.6;

/// An RGB picture, 3 bytes a pixel, row-major.
pub struct Picture {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

fn colour(c: [u8; 3]) -> PremultipliedColorU8 {
    PremultipliedColorU8::from_rgba(c[0], c[1], c[2], 255).expect("opaque colours are valid")
}

/// Splits `text` into lines of at most `width` characters at spaces (a longer word is cut).
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = vec![String::new()];
    for word in text.split_whitespace() {
        let line = lines.last_mut().expect("never empty");
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(String::new());
        }
        let line = lines.last_mut().expect("never empty");
        if !line.is_empty() {
            line.push(' ');
        }
        line.extend(word.chars().take(width));
    }
    lines
}

fn action_colour(a: Action) -> [u8; 3] {
    match a {
        Action::Forward => [90, 230, 90],
        Action::Left | Action::Right => [250, 210, 60],
        Action::Stop => [255, 80, 80],
    }
}

/// The picture of `advice` over its camera frame (`rgb`, `width` x `height`).
pub fn advice_picture(rgb: &[u8], width: usize, height: usize, advice: &Advice) -> Picture {
    let mut image = match &advice.view {
        Some(v) => wayguard_vision::overlay::overlay(rgb, &v.panoptic),
        None => rgb.to_vec(),
    };
    if let Some(v) = &advice.view {
        for y in 0..height {
            for x in 0..width {
                let (mx, my) = (x * v.danger_width / width, y * v.danger_height / height);
                let a = (HEAT_ALPHA * v.danger[my * v.danger_width + mx]).clamp(0.0, 1.0);
                let p = &mut image[(y * width + x) * 3..][..3];
                for (k, c) in p.iter_mut().enumerate() {
                    let red = if k == 0 { 255.0 } else { 0.0 };
                    *c = (*c as f32 * (1.0 - a) + red * a).round() as u8;
                }
            }
        }
    }
    let total_h = height + PANEL_LINES * LINE_PX + 4;
    let mut pix = Pixmap::new(width as u32, total_h as u32).expect("a frame has pixels");
    let panel = colour([24, 24, 24]);
    for (i, px) in pix.pixels_mut().iter_mut().enumerate() {
        *px = if i < width * height {
            colour([image[3 * i], image[3 * i + 1], image[3 * i + 2]])
        } else {
            panel
        };
    }
    let chars = (width / 8).max(1);
    let mut y = (height + 3) as f32;
    let mut line = |pix: &mut Pixmap, text: &str, c: [u8; 3]| {
        blit_text(pix, 2.0, y, text, 1, colour(c));
        y += LINE_PX as f32;
    };
    let white = [235, 235, 235];
    let head = match (advice.dropped, advice.proposed) {
        (true, _) => format!("t {:.2} s  frame dropped (busy)", advice.t_s),
        (false, Some(p)) => format!("t {:.2} s  proposed {}", advice.t_s, p.name()),
        (false, None) => format!("t {:.2} s  no proposal", advice.t_s),
    };
    line(&mut pix, &head, white);
    let mut exec = format!("executed {}", advice.executed.name());
    if let Some(d) = advice.decision.as_ref().filter(|d| d.overridden) {
        exec.push_str(&format!(
            "  (shield: {})",
            d.stage.map_or("override", |s| s.name())
        ));
    }
    if let Some(s) = advice.signal {
        exec.push_str(&format!(
            "  signal {}",
            match s {
                LightState::Go => "go",
                LightState::Stop => "stop",
                LightState::Wait => "wait",
                LightState::Unknown => "unknown",
            }
        ));
    }
    line(&mut pix, &exec, action_colour(advice.executed));
    let why = match (&advice.shield_reason, advice.health.available) {
        (_, false) => advice.health.reason.clone(),
        (Some(r), true) => r.clone(),
        (None, true) => String::new(),
    };
    let mut why_lines = wrap(&why, chars);
    why_lines.resize(2, String::new());
    for l in why_lines.iter().take(2) {
        line(&mut pix, l, [200, 200, 200]);
    }
    let said: Vec<&str> = advice.messages.iter().map(|m| m.text.as_str()).collect();
    let said = if said.is_empty() {
        String::new()
    } else {
        format!("says: \"{}\"", said.join("\" / \""))
    };
    line(
        &mut pix,
        wrap(&said, chars).first().map_or("", |s| s.as_str()),
        [120, 200, 255],
    );
    line(
        &mut pix,
        "red: forecast danger over the horizon",
        [255, 120, 120],
    );
    let rgb = pix
        .pixels()
        .iter()
        .flat_map(|p| [p.red(), p.green(), p.blue()])
        .collect();
    Picture {
        width,
        height: total_h,
        rgb,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_wraps_at_spaces_within_the_width() {
        let l = wrap("the shield stopped a walk into the road ahead", 12);
        assert!(l.iter().all(|s| s.chars().count() <= 12), "{l:?}");
        assert_eq!(l.join(" "), "the shield stopped a walk into the road ahead");
        assert_eq!(wrap("", 5), [""]);
        assert_eq!(wrap("abcdefgh", 3), ["abc"]);
    }
}
