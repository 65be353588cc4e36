//! Image resampling exactly as the `image` crate's `imageops::resize` computes it, to the
//! bit, in a row-major form that vectorises. The crate walks its images column by column
//! through bounds-checked pixel reads: 43 ms to take a 1884x1080 crop to 352x192 with Lanczos3
//! on this project's 2-core machine, which made decoding a clip for training three times
//! slower than decoding it. Here: the same weights (f32, the same formulas and order), the
//! same sums per output sample in the same order, the same rounding; the vertical pass first
//! into f32, then the horizontal pass clamped and rounded to u8, as the crate does.

use image::RgbImage;

/// The resampling kernels used here (the crate's `FilterType` of the same name).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filter {
    /// Windowed sinc, three lobes: frames to the training size.
    Lanczos3,
    /// Linear (a tent): the static-frame test's small view.
    Triangle,
}

impl Filter {
    /// The kernel's half-width in source pixels at scale 1.
    fn support(self) -> f32 {
        match self {
            Filter::Lanczos3 => 3.0,
            Filter::Triangle => 1.0,
        }
    }

    /// The kernel at `x` (the crate's `lanczos3_kernel` / `triangle_kernel`).
    fn eval(self, x: f32) -> f32 {
        match self {
            Filter::Lanczos3 => {
                if x.abs() < 3.0 {
                    sinc(x) * sinc(x / 3.0)
                } else {
                    0.0
                }
            }
            Filter::Triangle => {
                if x.abs() < 1.0 {
                    1.0 - x.abs()
                } else {
                    0.0
                }
            }
        }
    }
}

fn sinc(t: f32) -> f32 {
    let a = t * std::f32::consts::PI;
    if t == 0.0 { 1.0 } else { a.sin() / a }
}

/// One output sample's taps: the first source index and the normalised weights.
struct Taps {
    left: usize,
    weights: Vec<f32>,
}

/// The taps of every output sample along one axis of `src` samples resized to `dst`.
fn taps(src: usize, dst: usize, filter: Filter) -> Vec<Taps> {
    let ratio = src as f32 / dst as f32;
    let sratio = if ratio < 1.0 { 1.0 } else { ratio };
    let support = filter.support() * sratio;
    (0..dst)
        .map(|out| {
            let input = (out as f32 + 0.5) * ratio;
            let left = ((input - support).floor() as i64).clamp(0, src as i64 - 1);
            let right = ((input + support).ceil() as i64).clamp(left + 1, src as i64);
            let input = input - 0.5;
            let mut weights: Vec<f32> = (left..right).map(|i| filter.eval((i as f32 - input) / sratio)).collect();
            let mut sum = 0.0f32;
            for w in &weights {
                sum += w;
            }
            for w in weights.iter_mut() {
                *w /= sum;
            }
            Taps { left: left as usize, weights }
        })
        .collect()
}

/// `img` resized to `width x height` with `filter`: `image::imageops::resize`'s result, to
/// the bit (a copy where the size is already right).
pub fn resize(img: &RgbImage, width: usize, height: usize, filter: Filter) -> RgbImage {
    let region = (0, 0, img.width() as usize, img.height() as usize);
    resize_region(img, region, width, height, filter)
}

/// The `(x0, y0, w, h)` region of `img` resized to `width x height`: the crop's
/// [`resize`], without copying the crop out first.
pub fn resize_region(
    img: &RgbImage,
    (x0, y0, w, h): (usize, usize, usize, usize),
    width: usize,
    height: usize,
    filter: Filter,
) -> RgbImage {
    let stride = img.width() as usize * 3;
    assert!(x0 + w <= img.width() as usize && y0 + h <= img.height() as usize, "a region inside the image");
    if (w, h) == (width, height) || w == 0 || h == 0 {
        let mut out = RgbImage::new(width as u32, height as u32);
        if (w, h) == (width, height) {
            for (y, row) in out.chunks_exact_mut(width * 3).enumerate() {
                let a = (y0 + y) * stride + x0 * 3;
                row.copy_from_slice(&img.as_raw()[a..a + width * 3]);
            }
        }
        return out;
    }
    // The region's rows, `stride` apart, from its first sample.
    let src = &img.as_raw()[y0 * stride + x0 * 3..];
    let (down, across) = (taps(h, height, filter), taps(w, width, filter));
    let mut out = vec![0u8; height * width * 3];
    // Row by row: the vertical pass into one f32 row of the source's width (each sum over
    // the taps in order from 0), then the horizontal pass over it, clamped to [0, 255] and
    // rounded half away from zero.
    let mut mid = vec![0.0f32; w * 3];
    for (dst, t) in out.chunks_exact_mut(width * 3).zip(&down) {
        mid.fill(0.0);
        combine_rows(src, stride, w * 3, std::slice::from_ref(t), &mut mid);
        for (px, t) in dst.chunks_exact_mut(3).zip(&across) {
            let (mut r, mut g, mut b) = (0.0f32, 0.0f32, 0.0f32);
            let line = &mid[t.left * 3..(t.left + t.weights.len()) * 3];
            for (s, &wt) in line.chunks_exact(3).zip(&t.weights) {
                r += s[0] * wt;
                g += s[1] * wt;
                b += s[2] * wt;
            }
            for (o, v) in px.iter_mut().zip([r, g, b]) {
                *o = v.clamp(0.0, 255.0).round() as u8;
            }
        }
    }
    RgbImage::from_raw(width as u32, height as u32, out).expect("the buffer of the output size")
}

/// `out` row `k` = the sum over `taps[k]` in order of weight x `src` row (`len` samples each,
/// rows `stride` apart).
fn combine_rows(src: &[u8], stride: usize, len: usize, taps: &[Taps], out: &mut [f32]) {
    // The kernels' one instruction-set policy (`SWINDEPTH_SIMD` included); the copies sum
    // alike, so the choice changes the time only.
    #[cfg(target_arch = "x86_64")]
    if crate::ops::has_avx2_fma() {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(src: &[u8], stride: usize, len: usize, taps: &[Taps], out: &mut [f32]) {
            combine(src, stride, len, taps, out)
        }
        // SAFETY: the CPU has AVX2 (checked above); the body is safe code.
        return unsafe { avx2(src, stride, len, taps, out) };
    }
    combine(src, stride, len, taps, out)
}

/// The body of [`combine_rows`], inlined into each instruction-set copy (LLVM vectorises the
/// inner loop; Rust never fuses the multiply and the add, so every copy sums alike).
#[inline(always)]
fn combine(src: &[u8], stride: usize, len: usize, taps: &[Taps], out: &mut [f32]) {
    for (row, t) in out.chunks_exact_mut(len).zip(taps) {
        for (i, &wt) in t.weights.iter().enumerate() {
            let line = &src[(t.left + i) * stride..(t.left + i) * stride + len];
            for (acc, &v) in row.iter_mut().zip(line) {
                *acc += v as f32 * wt;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic test image with edges and texture.
    fn image(w: u32, h: u32, seed: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            let v = (x.wrapping_mul(2654435761).wrapping_add(y.wrapping_mul(40503)).wrapping_add(seed)) >> 7;
            let edge = if (x / 7 + y / 5) % 2 == 0 { 255 } else { 0 };
            image::Rgb([(v & 255) as u8, edge as u8, ((x * 3 + y) % 256) as u8])
        })
    }

    #[test]
    fn equals_the_image_crates_resize_to_the_bit() {
        for (w, h, nw, nh) in [(1884, 1080, 352, 192), (375, 1242, 192, 640), (61, 37, 128, 96), (40, 30, 39, 31)] {
            let img = image(w, h, w ^ h);
            for (ours, theirs) in [
                (Filter::Lanczos3, image::imageops::FilterType::Lanczos3),
                (Filter::Triangle, image::imageops::FilterType::Triangle),
            ] {
                let a = resize(&img, nw, nh, ours);
                let b = image::imageops::resize(&img, nw as u32, nh as u32, theirs);
                assert!(a == b, "{w}x{h} -> {nw}x{nh} with {ours:?} differs from image's resize");
            }
            // A region: the crop's resize.
            let (x0, y0, cw, ch) = (w as usize / 5, h as usize / 7, w as usize / 2, h as usize / 2);
            let crop = image::imageops::crop_imm(&img, x0 as u32, y0 as u32, cw as u32, ch as u32).to_image();
            let a = resize_region(&img, (x0, y0, cw, ch), nw, nh, Filter::Lanczos3);
            assert!(a == resize(&crop, nw, nh, Filter::Lanczos3), "the region's resize is the crop's");
            assert!(resize_region(&img, (x0, y0, cw, ch), cw, ch, Filter::Lanczos3) == crop, "a region at its size");
        }
    }
}
