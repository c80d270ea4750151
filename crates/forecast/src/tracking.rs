//! Instances from masks, for the baselines that reason per object: 8-connected components of
//! each dynamic channel, and a greedy frame-to-frame tracker (SORT-like association without a
//! motion model: largest pixel overlap first, then nearest centroid within a radius).
//!
//! The `wayguard-seq-1` masks carry no instance ids, so an instance is a connected blob;
//! two people walking side by side are one blob until they part. That is what the baselines
//! would see from any semantic mask, and the ConvGRU sees the same masks.

use crate::{DYNAMIC_CHANNELS, MaskFrame};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// One connected blob of one channel.
#[derive(Clone, Debug, PartialEq)]
pub struct Component {
    pub channel: usize,
    /// Pixel indices `y * width + x`.
    pub pixels: Vec<u32>,
    /// Centroid (x, y) in pixels.
    pub centroid: (f64, f64),
    /// Bounding box width and height in pixels.
    pub size: (f64, f64),
}

/// Tracker constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// Blobs smaller than this many pixels are noise and not tracked.
    #[serde(default = "d_min_area")]
    pub min_area: usize,
    /// A blob that overlaps no blob of the previous frame joins the nearest one whose centroid
    /// is within this many pixels (a fast or small object can move past its own size).
    #[serde(default = "d_max_jump")]
    pub max_jump_px: f64,
    /// Frames over which the constant-velocity baseline averages a track's velocity.
    #[serde(default = "d_window")]
    pub velocity_window: usize,
}

fn d_min_area() -> usize {
    2
}
fn d_max_jump() -> f64 {
    12.0
}
fn d_window() -> usize {
    3
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            min_area: d_min_area(),
            max_jump_px: d_max_jump(),
            velocity_window: d_window(),
        }
    }
}

/// 8-connected components of `mask > 0.5` (one channel, [H, W]) with at least `min_area`
/// pixels, in raster order of their first pixel.
pub fn components(
    mask: &[f32],
    width: usize,
    height: usize,
    channel: usize,
    min_area: usize,
) -> Vec<Component> {
    let mut seen = vec![false; width * height];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..width * height {
        if seen[start] || mask[start] <= 0.5 {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let mut pixels = Vec::new();
        while let Some(p) = stack.pop() {
            pixels.push(p as u32);
            let (x, y) = ((p % width) as i64, (p / width) as i64);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
                        continue;
                    }
                    let q = ny as usize * width + nx as usize;
                    if !seen[q] && mask[q] > 0.5 {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
        }
        if pixels.len() < min_area {
            continue;
        }
        pixels.sort_unstable();
        let (mut sx, mut sy) = (0.0, 0.0);
        let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
        for &p in &pixels {
            let (x, y) = (p as usize % width, p as usize / width);
            sx += x as f64;
            sy += y as f64;
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        let n = pixels.len() as f64;
        out.push(Component {
            channel,
            pixels,
            centroid: (sx / n, sy / n),
            size: ((x1 - x0 + 1) as f64, (y1 - y0 + 1) as f64),
        });
    }
    out
}

/// The components of every dynamic channel of a frame.
pub fn frame_components(frame: &MaskFrame, min_area: usize) -> Vec<Component> {
    (0..DYNAMIC_CHANNELS)
        .flat_map(|c| components(frame.channel(c), frame.width(), frame.height(), c, min_area))
        .collect()
}

/// Sets to 1 the pixels of `c` shifted by (dx, dy) in `out` ([C, H, W]), clipping at the
/// image border.
pub fn stamp(out: &mut [f32], c: &Component, dx: i64, dy: i64, width: usize, height: usize) {
    let base = c.channel * width * height;
    for &p in &c.pixels {
        let (x, y) = (
            (p as usize % width) as i64 + dx,
            (p as usize / width) as i64 + dy,
        );
        if x >= 0 && y >= 0 && x < width as i64 && y < height as i64 {
            out[base + y as usize * width + x as usize] = 1.0;
        }
    }
}

/// A tracked blob: its latest component and its centroid and size in every frame since it
/// appeared (oldest first; one entry per consecutive frame).
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub id: u64,
    pub last: Component,
    pub centroids: Vec<(f64, f64)>,
    pub sizes: Vec<(f64, f64)>,
}

impl Track {
    /// Mean centroid velocity in pixels per frame over the last `window` frames (0 for a track
    /// seen once).
    pub fn velocity(&self, window: usize) -> (f64, f64) {
        let n = self.centroids.len();
        let m = window.min(n.saturating_sub(1));
        if m == 0 {
            return (0.0, 0.0);
        }
        let (a, b) = (self.centroids[n - 1 - m], self.centroids[n - 1]);
        ((b.0 - a.0) / m as f64, (b.1 - a.1) / m as f64)
    }
}

/// Frame-to-frame association; only tracks matched in the latest frame are kept.
#[derive(Clone, Debug)]
pub struct Tracker {
    pub config: TrackerConfig,
    width: usize,
    height: usize,
    tracks: Vec<Track>,
    next_id: u64,
}

impl Tracker {
    pub fn new(config: TrackerConfig, width: usize, height: usize) -> Self {
        Self {
            config,
            width,
            height,
            tracks: Vec::new(),
            next_id: 0,
        }
    }

    pub fn reset(&mut self) {
        self.tracks.clear();
        self.next_id = 0;
    }

    /// The tracks alive in the latest frame.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Associates the next frame's components with the live tracks.
    pub fn update(&mut self, comps: Vec<Component>) {
        let n = self.width * self.height;
        // Which live track owns each pixel of the previous frame, per channel.
        let mut owner: HashMap<(usize, u32), usize> = HashMap::new();
        for (t, track) in self.tracks.iter().enumerate() {
            for &p in &track.last.pixels {
                owner.insert((track.last.channel, p), t);
            }
        }
        // Candidate pairs (overlap, component, track), largest overlap first.
        let mut pairs: Vec<(usize, usize, usize)> = Vec::new();
        for (ci, c) in comps.iter().enumerate() {
            let mut counts: HashMap<usize, usize> = HashMap::new();
            for &p in &c.pixels {
                if let Some(&t) = owner.get(&(c.channel, p)) {
                    *counts.entry(t).or_default() += 1;
                }
            }
            pairs.extend(counts.into_iter().map(|(t, k)| (k, ci, t)));
        }
        pairs.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut comp_track: Vec<Option<usize>> = vec![None; comps.len()];
        let mut track_taken = vec![false; self.tracks.len()];
        for (_, ci, t) in pairs {
            if comp_track[ci].is_none() && !track_taken[t] {
                comp_track[ci] = Some(t);
                track_taken[t] = true;
            }
        }
        // Then nearest centroids for what overlapped nothing.
        let mut near: Vec<(f64, usize, usize)> = Vec::new();
        for (ci, c) in comps.iter().enumerate() {
            if comp_track[ci].is_some() {
                continue;
            }
            for (t, track) in self.tracks.iter().enumerate() {
                if track_taken[t] || track.last.channel != c.channel {
                    continue;
                }
                let (a, b) = (c.centroid, track.last.centroid);
                let d = ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
                if d <= self.config.max_jump_px {
                    near.push((d, ci, t));
                }
            }
        }
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for (_, ci, t) in near {
            if comp_track[ci].is_none() && !track_taken[t] {
                comp_track[ci] = Some(t);
                track_taken[t] = true;
            }
        }
        let old = std::mem::take(&mut self.tracks);
        for (ci, c) in comps.into_iter().enumerate() {
            debug_assert!(c.pixels.iter().all(|&p| (p as usize) < n));
            let track = match comp_track[ci] {
                Some(t) => {
                    let mut tr = old[t].clone();
                    tr.centroids.push(c.centroid);
                    tr.sizes.push(c.size);
                    tr.last = c;
                    tr
                }
                None => {
                    self.next_id += 1;
                    Track {
                        id: self.next_id,
                        centroids: vec![c.centroid],
                        sizes: vec![c.size],
                        last: c,
                    }
                }
            };
            self.tracks.push(track);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(w: usize, h: usize, x: usize, y: usize, side: usize) -> Vec<f32> {
        let mut m = vec![0.0; w * h];
        for yy in y..y + side {
            for xx in x..x + side {
                m[yy * w + xx] = 1.0;
            }
        }
        m
    }

    #[test]
    fn components_are_eight_connected_and_filtered_by_area() {
        let (w, h) = (8, 4);
        let mut m = square(w, h, 0, 0, 2);
        m[2 * w + 2] = 1.0; // touches the square diagonally: same component
        m[3 * w + 7] = 1.0; // a lone pixel: dropped at min_area 2
        let c = components(&m, w, h, 1, 2);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].pixels.len(), 5);
        assert_eq!(c[0].channel, 1);
        assert_eq!(c[0].size, (3.0, 3.0));
    }

    #[test]
    fn a_moving_square_keeps_its_track_and_velocity() {
        let (w, h) = (32, 16);
        let mut tr = Tracker::new(TrackerConfig::default(), w, h);
        for t in 0..5 {
            // Moves 4 px a frame: more than its side of 3, so frames do not overlap and the
            // centroid rule must carry the track.
            tr.update(components(&square(w, h, 2 + 4 * t, 5, 3), w, h, 0, 2));
        }
        assert_eq!(tr.tracks().len(), 1);
        assert_eq!(tr.tracks()[0].id, 1);
        assert_eq!(tr.tracks()[0].velocity(3), (4.0, 0.0));
        assert_eq!(tr.tracks()[0].centroids.len(), 5);
        let mut out = vec![0.0; 2 * w * h];
        stamp(&mut out, &tr.tracks()[0].last, 30, 0, w, h);
        assert_eq!(
            out.iter().filter(|&&v| v == 1.0).count(),
            0,
            "shifted off the image"
        );
    }
}
