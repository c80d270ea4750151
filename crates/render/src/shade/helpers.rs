//! Small numeric helpers of the shader: a gamma table, fog transmittance, integer hashes and
//! value noise (bit-identical on every platform).

use super::*;

/// Smallest value the gamma table resolves (2^-24, encoded 0.1 of a step); below it 0.
pub(super) const GAMMA_FLOOR_BITS: u32 = 103 << 23;
/// Table entries per power of two: 2^(23 - GAMMA_SHIFT) (the mantissa's top 7 bits).
pub(super) const GAMMA_SHIFT: u32 = 16;
pub(super) const GAMMA_ENTRIES: usize =
    (((127 << 23) - GAMMA_FLOOR_BITS) >> GAMMA_SHIFT) as usize + 1;

/// 255 v^(1/2.2) (8-bit gamma 2.2 encoding) from a table indexed by the float's exponent and
/// top mantissa bits, interpolated linearly in between: within 0.01 of a step, with no
/// call to a platform `powf`, so the same on every machine.
#[inline]
pub(super) fn gamma(v: f32) -> f32 {
    static TABLE: LazyLock<Vec<f32>> = LazyLock::new(|| {
        (0..GAMMA_ENTRIES)
            .map(|k| {
                let x = f32::from_bits(GAMMA_FLOOR_BITS + ((k as u32) << GAMMA_SHIFT)) as f64;
                (255.0 * libm::pow(x.min(1.0), 1.0 / 2.2)) as f32
            })
            .collect()
    });
    if v >= 1.0 {
        return 255.0;
    }
    // Negative values and NaN fall here too: their bit patterns are above 1.0's.
    let bits = v.to_bits();
    if !(GAMMA_FLOOR_BITS..(127 << 23)).contains(&bits) {
        return 0.0;
    }
    let off = bits - GAMMA_FLOOR_BITS;
    let k = (off >> GAMMA_SHIFT) as usize;
    let t = (off & ((1 << GAMMA_SHIFT) - 1)) as f32 * (1.0 / (1 << GAMMA_SHIFT) as f32);
    let table = &*TABLE;
    table[k] + (table[k + 1] - table[k]) * t
}

/// Optical depths the transmittance table covers, and its entries per unit.
pub(super) const TRANSMITTANCE_MAX: f32 = 24.0;
pub(super) const TRANSMITTANCE_PER_UNIT: f32 = 128.0;

/// exp(-x) for x >= 0 from a table (libm-built), interpolated: within 1e-5.
#[inline]
pub(super) fn transmittance(x: f32) -> f32 {
    static TABLE: LazyLock<Vec<f32>> = LazyLock::new(|| {
        let n = (TRANSMITTANCE_MAX * TRANSMITTANCE_PER_UNIT) as usize + 2;
        (0..n)
            .map(|k| exp(-(k as f64) / TRANSMITTANCE_PER_UNIT as f64) as f32)
            .collect()
    });
    if x.is_nan() || x >= TRANSMITTANCE_MAX {
        return 0.0;
    }
    let s = x.max(0.0) * TRANSMITTANCE_PER_UNIT;
    let k = s as usize;
    let table = &*TABLE;
    table[k] + (table[k + 1] - table[k]) * (s - k as f32)
}

/// Folds a 64-bit seed to 32 bits.
pub(super) fn fold(seed: u64) -> u32 {
    (seed ^ (seed >> 32)) as u32
}

/// 32-bit integer hash (lowbias32-style mixing).
#[inline]
pub(super) fn hash32(x: u32, y: u32, key: u32) -> u32 {
    let mut h = x.wrapping_mul(0x9E37_79B1) ^ y.wrapping_mul(0x85EB_CA77) ^ key;
    h ^= h >> 16;
    h = h.wrapping_mul(0x7FEB_352D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846C_A68B);
    h ^ (h >> 16)
}

/// [`hash32`] to [0, 1).
#[inline]
pub(super) fn unit_hash(x: u32, y: u32, key: u32) -> f32 {
    (hash32(x, y, key) >> 8) as f32 * (1.0 / (1 << 24) as f32)
}

#[inline]
pub(super) fn floor_f64(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

pub(super) fn floor_f32(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

pub(super) fn ceil_f32(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t < x { t + 1.0 } else { t }
}

pub(super) fn frac(x: f64) -> f64 {
    x - floor_f64(x)
}

pub(super) fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    c.map(|v| v * k)
}

pub(super) fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * t)
}

/// Integer hash (a small avalanche mix).
pub(super) fn mix64(x: i64, y: i64, z: u64) -> u64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ z.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h
}

/// Integer hash to [0, 1).
pub(super) fn hash3(x: i64, y: i64, z: i64) -> f64 {
    (mix64(x, y, z as u64) >> 11) as f64 / (1u64 << 53) as f64
}

/// Bilinear value noise in [0, 1) (smoothstep-blended hashes of the integer lattice).
#[inline]
pub(super) fn value_noise(x: f64, y: f64) -> f32 {
    let (x0, y0) = (floor_f64(x), floor_f64(y));
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let (ix, iy) = (x0 as i64 as u32, y0 as i64 as u32);
    let corner =
        |dx: u32, dy: u32| unit_hash(ix.wrapping_add(dx), iy.wrapping_add(dy), 0x6E01_5EED);
    let (a, b) = (corner(0, 0), corner(1, 0));
    let (c, d) = (corner(0, 1), corner(1, 1));
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}
