//! A hand-made camera image for the tests of the guide and of the commands around it: what
//! the watchdog must accept. Not a scene anyone perceives, but with a camera image's
//! statistics: smooth shading, edges at no regular spacing, and sensor noise in every block.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A `width` x `height` RGB street-like image: a sky that darkens upwards over a ground that
/// darkens towards the horizon, three buildings and a pole at irregular places, and +-3
/// levels of noise from a ChaCha8 generator seeded with `seed`.
pub fn street_like(width: usize, height: usize, seed: u64) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let horizon = height * 9 / 20;
    // (left, right, top) as fractions of the frame; the pole is the narrow one.
    let boxes = [
        (0.04, 0.29, 0.12, [150.0, 120.0, 100.0]),
        (0.37, 0.41, 0.05, [70.0, 70.0, 80.0]),
        (0.53, 0.71, 0.22, [180.0, 175.0, 160.0]),
        (0.79, 0.97, 0.17, [110.0, 90.0, 140.0]),
    ];
    let mut rgb = Vec::with_capacity(width * height * 3);
    for y in 0..height {
        for x in 0..width {
            let (u, v) = (x as f64 / width as f64, y as f64 / height as f64);
            let mut c = if y < horizon {
                [120.0 + 80.0 * v, 150.0 + 70.0 * v, 200.0 + 40.0 * v]
            } else {
                let d = (y - horizon) as f64 / (height - horizon) as f64;
                [60.0 + 60.0 * d, 60.0 + 55.0 * d, 65.0 + 50.0 * d]
            };
            for &(left, right, top, colour) in &boxes {
                if (left..right).contains(&u) && v >= top && y < horizon + height / 10 {
                    // Shaded across the facade so no block is one colour.
                    c = colour.map(|k| k * (0.8 + 0.4 * (u - left) / (right - left)));
                }
            }
            for k in c {
                let noisy = k + rng.random_range(-3.0..=3.0);
                rgb.push(noisy.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    rgb
}
