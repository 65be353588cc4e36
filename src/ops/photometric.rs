//! Fused photometric error (Monodepth2's `compute_reprojection_loss`):
//! `0.85 * mean_c SSIM(pred, target) + 0.15 * mean_c |pred - target|` per pixel, where
//! SSIM is Monodepth2's: 3x3 mean pooling after 1-pixel reflection padding,
//! C1 = 0.01^2, C2 = 0.03^2, output `clamp((1 - SSIM) / 2, 0, 1)`.
//!
//! Forward and backward are computed in one pass per image plane over raw buffers; the
//! gradient flows to `pred` only (`target` is always data: the target frame). On other
//! backends [`photometric_error`] runs [`reference`], the same formula composed of burn ops.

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

/// The fused photometric error as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait PhotometricBackend: burn::backend::Backend {
    /// `pred`, `target` `[N, C, H, W]` -> `[N, 1, H, W]`.
    fn photometric_error(pred: FloatTensor<Self>, target: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn flex_forward(pred: &FlexTensor, target: &FlexTensor) -> FlexTensor {
    let s = shape_of(&dims(pred), &dims(target));
    flex_from_vec(forward(&flex_to_vec(pred), &flex_to_vec(target), s), vec![s.n, 1, s.h, s.w])
}

impl PhotometricBackend for Flex {
    fn photometric_error(pred: FloatTensor<Self>, target: FloatTensor<Self>) -> FloatTensor<Self> {
        flex_forward(&pred, &target)
    }
}

#[derive(Debug)]
struct PhotometricBackward;

impl Backward<Flex, 1> for PhotometricBackward {
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_pred] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (pred, target) = ops.state;
        if let Some(node) = node_pred {
            let s = shape_of(&dims(&pred), &dims(&target));
            let g = backward(&flex_to_vec(&pred), &flex_to_vec(&target), &flex_to_vec(&grad), s);
            grads.register::<Flex>(node.id, flex_from_vec(g, vec![s.n, s.c, s.h, s.w]));
        }
    }
}

impl<C: CheckpointStrategy> PhotometricBackend for Autodiff<Flex, C> {
    fn photometric_error(pred: FloatTensor<Self>, target: FloatTensor<Self>) -> FloatTensor<Self> {
        // `target` is treated as a constant: only `pred` is a parent in the graph.
        let target = target.into_primitive();
        match PhotometricBackward.prepare::<C>([pred.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = flex_forward(pred.primitive(), &target);
                prep.finish((pred.into_primitive(), target), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_forward(pred.primitive(), &target)),
        }
    }
}

/// Per-pixel photometric error `[N, 1, H, W]` of `pred` against `target` (`[N, C, H, W]`,
/// at least 2x2). Differentiable with respect to `pred`; `target` is treated as a constant.
pub fn photometric_error(pred: Tensor<4>, target: Tensor<4>) -> Tensor<4> {
    if kernel_runs(&pred.device()) {
        Tensor::from_dispatch(<Dispatch as PhotometricBackend>::photometric_error(
            pred.into_dispatch(),
            target.detach().into_dispatch(),
        ))
    } else {
        reference(pred, target.detach())
    }
}

/// Monodepth2's `SSIM` module composed from burn ops (part of [`reference`]):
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
    let l1 = (target.clone() - pred.clone()).abs().mean_dim(1);
    let s = ssim(pred, target).mean_dim(1);
    s.mul_scalar(SSIM_WEIGHT) + l1.mul_scalar(1.0 - SSIM_WEIGHT)
}
