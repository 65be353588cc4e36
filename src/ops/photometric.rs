//! Fused photometric error (Monodepth2's `compute_reprojection_loss`):
//! `0.85 * mean_c SSIM(pred, target) + 0.15 * mean_c |pred - target|` per pixel, where
//! SSIM is Monodepth2's: 3x3 mean pooling after 1-pixel reflection padding,
//! C1 = 0.01^2, C2 = 0.03^2, output `clamp((1 - SSIM) / 2, 0, 1)`.
//!
//! Forward and backward are computed in one pass per image plane over raw buffers; the
//! gradient flows to `pred` only (`target` is always data: the target frame). On the `gpu`
//! feature's devices the same passes run as CubeCL kernels (`cube`, the project's first);
//! elsewhere [`photometric_error`] runs [`reference()`], the same formula composed of burn ops.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::{AvgPoolOptions, PadMode};
use rayon::prelude::*;

use super::{dims, flex_from_vec, flex_to_vec, kernel_runs};

/// SSIM stabilisers (Monodepth2's `SSIM.C1`, `SSIM.C2`).
pub const C1: f32 = 0.01 * 0.01;
pub const C2: f32 = 0.03 * 0.03;
/// Weight of the SSIM term; the L1 term gets `1 - SSIM_WEIGHT`.
pub const SSIM_WEIGHT: f32 = 0.85;

/// Index of the left/upper and right/lower neighbour with 1-pixel reflection padding
/// (`x[-1] = x[1]`, `x[n] = x[n-2]`).
#[inline(always)]
fn reflect(i: usize, n: usize) -> (usize, usize) {
    (if i == 0 { 1 } else { i - 1 }, if i + 1 == n { n - 2 } else { i + 1 })
}

/// Horizontal 3-tap sums (reflection padded) of x, y, x^2, y^2, xy, kept for three rows at
/// a time (a ring indexed by `row % 3`): the 3x3 means are the vertical 3-tap sums of these
/// / 9, and a 3-row window stays in cache.
struct RowSums {
    w: usize,
    sums: [Vec<f32>; 5],
}

impl RowSums {
    fn new(w: usize) -> Self {
        Self { w, sums: std::array::from_fn(|_| vec![0.0f32; 3 * w]) }
    }

    #[inline(always)]
    fn compute(&mut self, x: &[f32], y: &[f32], r: usize) {
        let w = self.w;
        let (xr, yr) = (&x[r * w..(r + 1) * w], &y[r * w..(r + 1) * w]);
        let o = (r % 3) * w;
        let [s0, s1, s2, s3, s4] = &mut self.sums;
        let out = [&mut s0[o..o + w], &mut s1[o..o + w], &mut s2[o..o + w], &mut s3[o..o + w], &mut s4[o..o + w]];
        let [s0, s1, s2, s3, s4] = out;
        // Interior columns: plain 3-tap sums (vectorisable); the two edges reflect.
        for j in 1..w - 1 {
            let (a, b, c) = (xr[j - 1], xr[j], xr[j + 1]);
            let (d, e, f) = (yr[j - 1], yr[j], yr[j + 1]);
            s0[j] = a + b + c;
            s1[j] = d + e + f;
            s2[j] = a * a + b * b + c * c;
            s3[j] = d * d + e * e + f * f;
            s4[j] = a * d + b * e + c * f;
        }
        for (j, n) in [(0, 1), (w - 1, w - 2)] {
            let (a, b) = (xr[j], xr[n]);
            let (d, e) = (yr[j], yr[n]);
            s0[j] = a + 2.0 * b;
            s1[j] = d + 2.0 * e;
            s2[j] = a * a + 2.0 * b * b;
            s3[j] = d * d + 2.0 * e * e;
            s4[j] = a * d + 2.0 * b * e;
        }
    }

    /// Makes the rows around `r` available (call for r = 0, 1, 2, ... in order).
    #[inline(always)]
    fn advance(&mut self, x: &[f32], y: &[f32], r: usize, h: usize) {
        if r == 0 {
            self.compute(x, y, 0);
            self.compute(x, y, 1);
        } else if r + 1 < h {
            self.compute(x, y, r + 1);
        }
    }

    /// Ring offsets of the reflected upper, own and lower rows of row `r`.
    #[inline(always)]
    fn rows(&self, r: usize, h: usize) -> (usize, usize, usize) {
        let (u, d) = reflect(r, h);
        ((u % 3) * self.w, (r % 3) * self.w, (d % 3) * self.w)
    }

    /// The local statistics of a whole row, one vector per statistic (vectorises better than
    /// [`Self::stats`] where the per-pixel work is large).
    #[inline(always)]
    fn stats_row(&self, (up, mid, down): (usize, usize, usize), out: &mut [Vec<f32>; 5]) {
        let k = 1.0 / 9.0;
        for (q, o) in out.iter_mut().enumerate() {
            let s = &self.sums[q];
            for (j, v) in o.iter_mut().enumerate() {
                *v = (s[up + j] + s[mid + j] + s[down + j]) * k;
            }
        }
    }

    /// The local statistics `(mx, my, exx, eyy, exy)` at column `j` (3x3 means).
    #[inline(always)]
    fn stats(&self, (up, mid, down): (usize, usize, usize), j: usize) -> [f32; 5] {
        let k = 1.0 / 9.0;
        std::array::from_fn(|q| (self.sums[q][up + j] + self.sums[q][mid + j] + self.sums[q][down + j]) * k)
    }
}

/// The SSIM numerator and denominator factors at one pixel:
/// `n = a * b`, `d = c * e` with `a = 2 mx my + C1`, `b = 2 sxy + C2`,
/// `c = mx^2 + my^2 + C1`, `e = sx + sy + C2`.
#[inline(always)]
fn ssim_parts(st: [f32; 5]) -> (f32, f32, f32, f32) {
    let [mx, my, exx, eyy, exy] = st;
    let sx = exx - mx * mx;
    let sy = eyy - my * my;
    let sxy = exy - mx * my;
    (2.0 * mx * my + C1, 2.0 * sxy + C2, mx * mx + my * my + C1, sx + sy + C2)
}

/// Image shape `[n, c, h, w]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlaneShape {
    pub n: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
}

/// One plane's `SSIM_WEIGHT * ssim + (1 - SSIM_WEIGHT) * |x - y|`, scaled by `k`, added to `out`.
#[inline(always)]
fn plane_forward(x: &[f32], y: &[f32], h: usize, w: usize, k: f32, out: &mut [f32]) {
    let mut sums = RowSums::new(w);
    for r in 0..h {
        sums.advance(x, y, r, h);
        let rows = sums.rows(r, h);
        let o = r * w;
        for j in 0..w {
            let (a, b, c, e) = ssim_parts(sums.stats(rows, j));
            let ssim = ((1.0 - a * b / (c * e)) * 0.5).clamp(0.0, 1.0);
            let i = o + j;
            out[i] += k * (SSIM_WEIGHT * ssim + (1.0 - SSIM_WEIGHT) * (x[i] - y[i]).abs());
        }
    }
}

/// Adjoint of the 3-tap reflection-padded sum along a line: `dst[i] = src[i-1] + src[i] +
/// src[i+1]` (zero outside), plus the reflected taps: `src[0]` also reached `x[1]`, and
/// `src[n-1]` also reached `x[n-2]`. `get(i)` reads element `i` of the line.
#[inline(always)]
fn sum3_adjoint_row(src: &[f32], dst: &mut [f32]) {
    let n = src.len();
    dst[0] = src[0] + src[1];
    for i in 1..n - 1 {
        dst[i] = src[i - 1] + src[i] + src[i + 1];
    }
    dst[n - 1] = src[n - 2] + src[n - 1];
    dst[1] += src[0];
    dst[n - 2] += src[n - 1];
}

/// One plane's gradient with respect to `x`, given the output gradient `g` scaled by `k`.
#[inline(always)]
fn plane_backward(x: &[f32], y: &[f32], g: &[f32], h: usize, w: usize, k: f32, grad: &mut [f32]) {
    let hw = h * w;
    let mut sums = RowSums::new(w);
    let mut st: [Vec<f32>; 5] = std::array::from_fn(|_| vec![0.0f32; w]);
    // Gradients with respect to the pooled statistics mx, E[x^2], E[xy], already divided by
    // 9 (the pooling weight).
    let mut gs: [Vec<f32>; 3] = std::array::from_fn(|_| vec![0.0f32; hw]);
    let scale = k * SSIM_WEIGHT / 9.0;
    for r in 0..h {
        sums.advance(x, y, r, h);
        sums.stats_row(sums.rows(r, h), &mut st);
        let o = r * w;
        for j in 0..w {
            let (mx, my) = (st[0][j], st[1][j]);
            let (a, b, c, e) = ssim_parts([mx, my, st[2][j], st[3][j], st[4][j]]);
            let (num, den) = (a * b, c * e);
            let inv = 1.0 / den;
            let v = (1.0 - num * inv) * 0.5;
            let i = o + j;
            // Zero gradient where the clamp to [0, 1] is active.
            let live = f32::from(u8::from((0.0..=1.0).contains(&v)));
            let gv = g[i] * scale * live;
            let d_num = -gv * 0.5 * inv;
            let d_den = gv * 0.5 * num * inv * inv;
            // d num/d mx = 2 my (b - a); d den/d mx = 2 mx (e - c).
            gs[0][i] = d_num * 2.0 * my * (b - a) + d_den * 2.0 * mx * (e - c);
            gs[1][i] = d_den * c;
            gs[2][i] = d_num * 2.0 * a;
        }
    }
    let mut ts: [Vec<f32>; 3] = std::array::from_fn(|_| vec![0.0f32; hw]);
    // Adjoint of the vertical sum.
    for q in 0..3 {
        let (src, dst) = (&gs[q], &mut ts[q]);
        for r in 0..h {
            let row = &mut dst[r * w..(r + 1) * w];
            row.copy_from_slice(&src[r * w..(r + 1) * w]);
            if r > 0 {
                for (o, v) in row.iter_mut().zip(&src[(r - 1) * w..r * w]) {
                    *o += v;
                }
            }
            if r + 1 < h {
                for (o, v) in row.iter_mut().zip(&src[(r + 1) * w..(r + 2) * w]) {
                    *o += v;
                }
            }
        }
        for j in 0..w {
            dst[w + j] += src[j];
            dst[(h - 2) * w + j] += src[(h - 1) * w + j];
        }
    }
    // Adjoint of the horizontal sum, then the chain rule through x, x^2 and xy.
    let l1 = (1.0 - SSIM_WEIGHT) * k;
    let mut rows: [Vec<f32>; 3] = std::array::from_fn(|_| vec![0.0f32; w]);
    for r in 0..h {
        let o = r * w;
        for q in 0..3 {
            sum3_adjoint_row(&ts[q][o..o + w], &mut rows[q]);
        }
        for j in 0..w {
            let i = o + j;
            let diff = x[i] - y[i];
            let sign = f32::from(u8::from(diff > 0.0)) - f32::from(u8::from(diff < 0.0));
            grad[i] = rows[0][j] + 2.0 * x[i] * rows[1][j] + y[i] * rows[2][j] + g[i] * l1 * sign;
        }
    }
}

avx2_variant!(plane_forward_avx2 => plane_forward(x: &[f32], y: &[f32], h: usize, w: usize, k: f32, out: &mut [f32]));

avx2_variant!(plane_backward_avx2 => plane_backward(x: &[f32], y: &[f32], g: &[f32], h: usize, w: usize, k: f32, grad: &mut [f32]));

/// Forward: `[n, c, h, w]` x2 -> `[n, 1, h, w]`.
pub fn forward(pred: &[f32], target: &[f32], s: PlaneShape) -> Vec<f32> {
    let PlaneShape { n, c, h, w } = s;
    let hw = h * w;
    assert!(h >= 2 && w >= 2, "photometric error needs images of at least 2x2 (reflection padding)");
    assert_eq!(pred.len(), n * c * hw, "photometric: pred size");
    assert_eq!(target.len(), pred.len(), "photometric: target size");
    let k = 1.0 / c as f32;
    let simd = super::has_avx2_fma();
    let mut out = vec![0.0f32; n * hw];
    // One task per image; its channels accumulate into its own output plane.
    out.par_chunks_mut(hw).enumerate().for_each(|(b, o)| {
        for ch in 0..c {
            let p = (b * c + ch) * hw;
            let (x, y) = (&pred[p..p + hw], &target[p..p + hw]);
            #[cfg(target_arch = "x86_64")]
            if simd {
                // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                unsafe { plane_forward_avx2(x, y, h, w, k, o) };
                continue;
            }
            let _ = simd;
            plane_forward(x, y, h, w, k, o);
        }
    });
    out
}

/// Backward: gradient with respect to `pred` given the output gradient `[n, 1, h, w]`.
pub fn backward(pred: &[f32], target: &[f32], grad_out: &[f32], s: PlaneShape) -> Vec<f32> {
    let PlaneShape { n, c, h, w } = s;
    let hw = h * w;
    assert_eq!(grad_out.len(), n * hw, "photometric: grad size");
    let k = 1.0 / c as f32;
    let simd = super::has_avx2_fma();
    let mut grad = vec![0.0f32; n * c * hw];
    grad.par_chunks_mut(hw).enumerate().for_each(|(p, gp)| {
        let (x, y) = (&pred[p * hw..(p + 1) * hw], &target[p * hw..(p + 1) * hw]);
        let g = &grad_out[(p / c) * hw..(p / c + 1) * hw];
        #[cfg(target_arch = "x86_64")]
        if simd {
            // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
            unsafe { plane_backward_avx2(x, y, g, h, w, k, gp) };
            return;
        }
        let _ = simd;
        plane_backward(x, y, g, h, w, k, gp);
    });
    grad
}

fn shape_of(pred: &[usize], target: &[usize]) -> PlaneShape {
    assert!(pred.len() == 4, "photometric: images must be [N, C, H, W]");
    assert_eq!(pred, target, "photometric: pred and target shapes differ");
    PlaneShape { n: pred[0], c: pred[1], h: pred[2], w: pred[3] }
}

/// The fused photometric error as a backend operation: the Flex kernel above, and on the
/// `gpu` feature's devices the CubeCL kernels of `cube`.
#[backend_extension(Flex, Autodiff, Cube: cfg(feature = "gpu"))]
pub trait PhotometricBackend: burn::backend::Backend {
    /// `pred`, `target` `[N, C, H, W]` -> `[N, 1, H, W]`.
    fn photometric_error(pred: FloatTensor<Self>, target: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// The forward and backward passes of a backend that has them as kernels; the autodiff
/// registration below is shared.
trait PhotometricKernels: burn::backend::Backend {
    fn forward(pred: &FloatTensor<Self>, target: &FloatTensor<Self>) -> FloatTensor<Self>;
    /// The gradient with respect to `pred` `[N, C, H, W]` of the output gradient `[N, 1, H, W]`.
    fn backward(pred: &FloatTensor<Self>, target: &FloatTensor<Self>, grad: &FloatTensor<Self>) -> FloatTensor<Self>;
}

impl PhotometricKernels for Flex {
    fn forward(pred: &FlexTensor, target: &FlexTensor) -> FlexTensor {
        let s = shape_of(&dims(pred), &dims(target));
        flex_from_vec(forward(&flex_to_vec(pred), &flex_to_vec(target), s), vec![s.n, 1, s.h, s.w])
    }

    fn backward(pred: &FlexTensor, target: &FlexTensor, grad: &FlexTensor) -> FlexTensor {
        let s = shape_of(&dims(pred), &dims(target));
        let g = backward(&flex_to_vec(pred), &flex_to_vec(target), &flex_to_vec(grad), s);
        flex_from_vec(g, vec![s.n, s.c, s.h, s.w])
    }
}

impl PhotometricBackend for Flex {
    fn photometric_error(pred: FloatTensor<Self>, target: FloatTensor<Self>) -> FloatTensor<Self> {
        <Flex as PhotometricKernels>::forward(&pred, &target)
    }
}

#[cfg(feature = "gpu")]
impl PhotometricBackend for burn_cubecl::CubeBackend {
    fn photometric_error(pred: FloatTensor<Self>, target: FloatTensor<Self>) -> FloatTensor<Self> {
        <Self as PhotometricKernels>::forward(&pred, &target)
    }
}

#[derive(Debug)]
struct PhotometricBackward;

impl<B: PhotometricKernels> Backward<B, 1> for PhotometricBackward {
    type State = (FloatTensor<B>, FloatTensor<B>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_pred] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (pred, target) = ops.state;
        if let Some(node) = node_pred {
            grads.register::<B>(node.id, B::backward(&pred, &target, &grad));
        }
    }
}

impl<B: PhotometricKernels, C: CheckpointStrategy> PhotometricBackend for Autodiff<B, C> {
    fn photometric_error(pred: FloatTensor<Self>, target: FloatTensor<Self>) -> FloatTensor<Self> {
        // `target` is treated as a constant: only `pred` is a parent in the graph.
        let target = target.into_primitive();
        match PhotometricBackward.prepare::<C>([pred.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = B::forward(pred.primitive(), &target);
                prep.finish((pred.into_primitive(), target), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::forward(pred.primitive(), &target)),
        }
    }
}

/// The same operation as CubeCL kernels (the `gpu` feature), float32 and contiguous: the
/// forward pass one thread per output pixel; the backward pass in two kernels, first the
/// gradient with respect to each window's pooled statistics (mean of x, of x^2, of xy), then
/// per input pixel the sum over the windows that read it (counting a pixel twice where the
/// reflection padding reads it twice), plus the L1 term's.
#[cfg(feature = "gpu")]
pub mod cube {
    use burn::backend::tensor::FloatTensor;
    use burn::tensor::{DType, Shape};
    use burn_cubecl::cubecl::prelude::*;
    // `cubecl` by name: the `#[cube]` expansion refers to it.
    use burn_cubecl::cubecl::{self, calculate_cube_count_elemwise};
    use burn_cubecl::kernel::into_contiguous;
    use burn_cubecl::ops::numeric::empty_device_dtype;
    use burn_cubecl::tensor::CubeTensor;

    use super::{C1, C2, PhotometricKernels, SSIM_WEIGHT, shape_of};

    /// `i` in `[-1, n]` reflected into `[0, n)` (`x[-1] = x[1]`, `x[n] = x[n - 2]`).
    #[cube]
    fn reflect(i: i32, n: i32) -> i32 {
        select(i < 0, -i, select(i >= n, n + n - 2 - i, i))
    }

    /// How many of the 3 taps of the window centred at `p` read pixel `q` (a row or column
    /// coordinate, `n` long).
    #[cube]
    fn taps(p: i32, q: i32, n: i32) -> u32 {
        let mut count = 0u32;
        for d in 0..3u32 {
            if reflect(p + d as i32 - 1, n) == q {
                count += 1u32;
            }
        }
        count
    }

    /// The 3x3 window sums (reflection padded) of x, y, x^2, y^2, xy around `(y, x)` of the
    /// plane starting at `base`.
    #[cube]
    fn window<F: Float>(pred: &[F], target: &[F], base: usize, y: i32, x: i32, h: i32, w: i32) -> (F, F, F, F, F) {
        let mut s = (F::new(0.0), F::new(0.0), F::new(0.0), F::new(0.0), F::new(0.0));
        for dy in 0..3u32 {
            let ry = reflect(y + dy as i32 - 1, h);
            for dx in 0..3u32 {
                let rx = reflect(x + dx as i32 - 1, w);
                let i = base + (ry * w + rx) as usize;
                let (a, b) = (pred[i], target[i]);
                s.0 += a;
                s.1 += b;
                s.2 += a * a;
                s.3 += b * b;
                s.4 += a * b;
            }
        }
        s
    }

    /// SSIM's four factors from the window sums: `(2 mx my + C1, 2 sxy + C2, mx^2 + my^2 + C1,
    /// sx + sy + C2)` and the means `mx`, `my`.
    #[cube]
    fn factors<F: Float>(s: (F, F, F, F, F)) -> (F, F, F, F, F, F) {
        let k = F::new(1.0 / 9.0);
        let (mx, my) = (s.0 * k, s.1 * k);
        let (c1, c2) = (F::new(C1), F::new(C2));
        let a = F::new(2.0) * mx * my + c1;
        let b = F::new(2.0) * (s.4 * k - mx * my) + c2;
        let c = mx * mx + my * my + c1;
        let e = (s.2 * k - mx * mx) + (s.3 * k - my * my) + c2;
        (a, b, c, e, mx, my)
    }

    #[cube(launch)]
    fn forward_kernel<F: Float>(
        pred: &[F],
        target: &[F],
        out: &mut [F],
        len: usize,
        channels: usize,
        h: usize,
        w: usize,
    ) {
        let pos = ABSOLUTE_POS;
        if pos >= len {
            terminate!();
        }
        let hw = h * w;
        let (n, p) = (pos / hw, pos % hw);
        let (y, x) = ((p / w) as i32, (p % w) as i32);
        let mut total = F::new(0.0);
        for c in 0..channels {
            let base = (n * channels + c) * hw;
            let (a, b, cc, e, _mx, _my) = factors::<F>(window::<F>(pred, target, base, y, x, h as i32, w as i32));
            let v = (F::new(1.0) - (a * b) / (cc * e)) * F::new(0.5);
            let ssim = select(v < F::new(0.0), F::new(0.0), select(v > F::new(1.0), F::new(1.0), v));
            let l1 = F::abs(pred[base + p] - target[base + p]);
            total += F::new(SSIM_WEIGHT) * ssim + F::new(1.0 - SSIM_WEIGHT) * l1;
        }
        out[pos] = total / F::cast_from(channels as u32);
    }

    /// Per input element: the gradients of its window's SSIM term with respect to the window's
    /// means of x, x^2 and xy (already divided by 9, the pooling weight), in `coef[3 i..3 i + 3]`.
    #[cube(launch)]
    fn statistics_kernel<F: Float>(
        pred: &[F],
        target: &[F],
        grad_out: &[F],
        coef: &mut [F],
        len: usize,
        channels: usize,
        h: usize,
        w: usize,
    ) {
        let i = ABSOLUTE_POS;
        if i >= len {
            terminate!();
        }
        let hw = h * w;
        let (plane, p) = (i / hw, i % hw);
        let n = plane / channels;
        let (y, x) = ((p / w) as i32, (p % w) as i32);
        let (a, b, c, e, mx, my) = factors::<F>(window::<F>(pred, target, plane * hw, y, x, h as i32, w as i32));
        let (num, inv) = (a * b, F::new(1.0) / (c * e));
        let v = (F::new(1.0) - num * inv) * F::new(0.5);
        // Zero where the clamp to [0, 1] is active.
        let live = v >= F::new(0.0) && v <= F::new(1.0);
        let scale = F::new(SSIM_WEIGHT / 9.0) / F::cast_from(channels as u32);
        let gv = select(live, grad_out[n * hw + p] * scale, F::new(0.0));
        let d_num = -gv * F::new(0.5) * inv;
        let d_den = gv * F::new(0.5) * num * inv * inv;
        // d num / d mx = 2 my (b - a); d den / d mx = 2 mx (e - c).
        coef[3 * i] = d_num * F::new(2.0) * my * (b - a) + d_den * F::new(2.0) * mx * (e - c);
        coef[3 * i + 1] = d_den * c;
        coef[3 * i + 2] = d_num * F::new(2.0) * a;
    }

    #[cube(launch)]
    #[allow(clippy::too_many_arguments)]
    fn gather_kernel<F: Float>(
        pred: &[F],
        target: &[F],
        grad_out: &[F],
        coef: &[F],
        grad: &mut [F],
        len: usize,
        channels: usize,
        h: usize,
        w: usize,
    ) {
        let i = ABSOLUTE_POS;
        if i >= len {
            terminate!();
        }
        let hw = h * w;
        let (plane, p) = (i / hw, i % hw);
        let n = plane / channels;
        let (hi, wi) = (h as i32, w as i32);
        let (qy, qx) = ((p / w) as i32, (p % w) as i32);
        let (xq, yq) = (pred[i], target[i]);
        let mut acc = F::new(0.0);
        for dy in 0..3u32 {
            let py = qy + dy as i32 - 1;
            if py >= 0 && py < hi {
                let my = taps(py, qy, hi);
                for dx in 0..3u32 {
                    let px = qx + dx as i32 - 1;
                    if px >= 0 && px < wi {
                        let m = F::cast_from(my * taps(px, qx, wi));
                        let j = 3 * (plane * hw + (py * wi + px) as usize);
                        acc += m * (coef[j] + F::new(2.0) * xq * coef[j + 1] + yq * coef[j + 2]);
                    }
                }
            }
        }
        let diff = xq - yq;
        let sign = select(diff > F::new(0.0), F::new(1.0), select(diff < F::new(0.0), F::new(-1.0), F::new(0.0)));
        let l1 = F::new(1.0 - SSIM_WEIGHT) / F::cast_from(channels as u32);
        grad[i] = acc + grad_out[n * hw + p] * l1 * sign;
    }

    /// A float32, contiguous copy (or the tensor itself where it already is one).
    fn prepared(t: &CubeTensor) -> CubeTensor {
        assert_eq!(t.dtype, DType::F32, "photometric: float32 tensors only");
        into_contiguous(t.clone())
    }

    fn buffer(t: &CubeTensor) -> BufferArg {
        let len = t.meta.shape().num_elements();
        // SAFETY: `t` is contiguous with `len` elements.
        unsafe { BufferArg::from_raw_parts(t.handle.clone(), len) }
    }

    fn empty(like: &CubeTensor, shape: Vec<usize>) -> CubeTensor {
        empty_device_dtype(like.client.clone(), like.device.clone(), Shape::from(shape), DType::F32)
    }

    fn launch_size(t: &CubeTensor, len: usize) -> (CubeCount, CubeDim) {
        let dim = CubeDim::new(&t.client, len);
        (calculate_cube_count_elemwise(&t.client, len, dim), dim)
    }

    impl PhotometricKernels for burn_cubecl::CubeBackend {
        fn forward(pred: &FloatTensor<Self>, target: &FloatTensor<Self>) -> FloatTensor<Self> {
            let s = shape_of(pred.meta.shape(), target.meta.shape());
            let (pred, target) = (prepared(pred), prepared(target));
            let out = empty(&pred, vec![s.n, 1, s.h, s.w]);
            let len = s.n * s.h * s.w;
            let (count, dim) = launch_size(&pred, len);
            forward_kernel::launch::<f32>(
                &pred.client,
                count,
                dim,
                buffer(&pred),
                buffer(&target),
                buffer(&out),
                len,
                s.c,
                s.h,
                s.w,
            );
            out
        }

        fn backward(
            pred: &FloatTensor<Self>,
            target: &FloatTensor<Self>,
            grad: &FloatTensor<Self>,
        ) -> FloatTensor<Self> {
            let s = shape_of(pred.meta.shape(), target.meta.shape());
            let (pred, target, grad_out) = (prepared(pred), prepared(target), prepared(grad));
            let len = s.n * s.c * s.h * s.w;
            let coef = empty(&pred, vec![3 * len]);
            let out = empty(&pred, vec![s.n, s.c, s.h, s.w]);
            let (count, dim) = launch_size(&pred, len);
            statistics_kernel::launch::<f32>(
                &pred.client,
                count.clone(),
                dim,
                buffer(&pred),
                buffer(&target),
                buffer(&grad_out),
                buffer(&coef),
                len,
                s.c,
                s.h,
                s.w,
            );
            gather_kernel::launch::<f32>(
                &pred.client,
                count,
                dim,
                buffer(&pred),
                buffer(&target),
                buffer(&grad_out),
                buffer(&coef),
                buffer(&out),
                len,
                s.c,
                s.h,
                s.w,
            );
            out
        }
    }
}

/// Per-pixel photometric error `[N, 1, H, W]` of `pred` against `target` (`[N, C, H, W]`,
/// at least 2x2). Differentiable with respect to `pred`; `target` is treated as a constant.
pub fn photometric_error(pred: Tensor<4>, target: Tensor<4>) -> Tensor<4> {
    let device = pred.device();
    if kernel_runs(&device) || super::cube_kernel_runs(&device) {
        Tensor::from_dispatch(<Dispatch as PhotometricBackend>::photometric_error(
            pred.into_dispatch(),
            target.detach().into_dispatch(),
        ))
    } else {
        reference(pred, target.detach())
    }
}

/// The L1 part of the photometric error alone, `|target - pred|` averaged over channels,
/// `[N, 1, H, W]`: Monodepth2's `compute_reprojection_loss` with `--no_ssim`.
pub fn l1_error(pred: Tensor<4>, target: Tensor<4>) -> Tensor<4> {
    (target.detach() - pred).abs().mean_dim(1)
}

/// Monodepth2's `SSIM` module composed from burn ops (part of [`reference()`]):
/// `[N, C, H, W]` x2 -> `clamp((1 - SSIM) / 2, 0, 1)` `[N, C, H, W]`.
pub fn ssim(x: Tensor<4>, y: Tensor<4>) -> Tensor<4> {
    let x = x.pad([(1, 1), (1, 1)], PadMode::Reflect);
    let y = y.pad([(1, 1), (1, 1)], PadMode::Reflect);
    let pool = |t: Tensor<4>| avg_pool2d(t, AvgPoolOptions::new([3, 3]).with_stride([1, 1]));
    let mu_x = pool(x.clone());
    let mu_y = pool(y.clone());
    let sigma_x = pool(x.clone() * x.clone()) - mu_x.clone() * mu_x.clone();
    let sigma_y = pool(y.clone() * y.clone()) - mu_y.clone() * mu_y.clone();
    let sigma_xy = pool(x * y) - mu_x.clone() * mu_y.clone();
    let n = (mu_x.clone() * mu_y.clone()).mul_scalar(2.0).add_scalar(C1) * sigma_xy.mul_scalar(2.0).add_scalar(C2);
    let d = (mu_x.clone() * mu_x + mu_y.clone() * mu_y).add_scalar(C1) * (sigma_x + sigma_y).add_scalar(C2);
    (n / d).neg().add_scalar(1.0).mul_scalar(0.5).clamp(0.0, 1.0)
}

/// Monodepth2's `compute_reprojection_loss` composed from burn ops, `[N, 1, H, W]`: the
/// kernel's reference and its path on other backends.
pub fn reference(pred: Tensor<4>, target: Tensor<4>) -> Tensor<4> {
    let l1 = l1_error(pred.clone(), target.clone());
    let s = ssim(pred, target).mean_dim(1);
    s.mul_scalar(SSIM_WEIGHT) + l1.mul_scalar(1.0 - SSIM_WEIGHT)
}
