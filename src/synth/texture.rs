//! Procedural textures: hashed value noise and fractal sums of it, so that every surface
//! has the fine detail photometric learning needs.

/// A 32-bit integer hash (lowbias32) of lattice coordinates and a seed -> [0, 1).
#[inline]
pub fn hash3(x: i32, y: i32, seed: u32) -> f32 {
    let mut h =
        (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 16;
    h = h.wrapping_mul(0x7feb_352d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846c_a68b);
    h ^= h >> 16;
    (h >> 8) as f32 / (1u32 << 24) as f32
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Smooth value noise in [0, 1) with unit lattice spacing.
pub fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i32, yf as i32);
    let (tx, ty) = (smooth(x - xf), smooth(y - yf));
    let a = hash3(xi, yi, seed);
    let b = hash3(xi + 1, yi, seed);
    let c = hash3(xi, yi + 1, seed);
    let d = hash3(xi + 1, yi + 1, seed);
    let top = a + (b - a) * tx;
    let bottom = c + (d - c) * tx;
    top + (bottom - top) * ty
}

/// Fractal sum of `octaves` noise layers, each twice the frequency and half the amplitude;
/// normalised to [0, 1). `footprint` is the size of one pixel in the units of `x` and `y`:
/// octaves finer than about two pixels fade to their mean, so that textures are band-limited
/// (no aliasing shimmer between frames, which photometric losses would see as noise).
pub fn fbm(x: f32, y: f32, octaves: u32, seed: u32, footprint: f32) -> f32 {
    let (mut sum, mut amp, mut freq, mut norm) = (0.0, 1.0, 1.0, 0.0);
    for o in 0..octaves {
        let cycles_per_pixel = freq * footprint;
        let keep = 1.0 - smooth(((cycles_per_pixel - 0.2) / 0.25).clamp(0.0, 1.0));
        if keep > 0.0 {
            sum += amp * (0.5 + keep * (value_noise(x * freq, y * freq, seed.wrapping_add(o * 7919)) - 0.5));
        } else {
            sum += amp * 0.5;
        }
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

/// RGB colour.
pub type Rgb = [f32; 3];

pub fn scale(c: Rgb, s: f32) -> Rgb {
    [c[0] * s, c[1] * s, c[2] * s]
}

pub fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

/// A colour from hue (wrapped into [0, 1)), saturation and value.
pub fn hsv(h: f32, s: f32, v: f32) -> Rgb {
    let (r, g, b) = crate::data::augment::hsv_to_rgb(h.rem_euclid(1.0), s, v);
    [r, g, b]
}
