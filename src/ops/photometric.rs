//! Fused photometric error (Monodepth2's `compute_reprojection_loss`):
//! `0.85 * mean_c SSIM(pred, target) + 0.15 * mean_c |pred - target|` per pixel, where
//! SSIM is Monodepth2's: 3x3 mean pooling after 1-pixel reflection padding,
//! C1 = 0.01^2, C2 = 0.03^2, output `clamp((1 - SSIM) / 2, 0, 1)`.
//!
//! Forward and backward are computed in one pass per image plane over raw buffers; the
//! gradient flows to `pred` only (`target` is always data: the target frame). On other
//! backends [`photometric_error`] composes burn ops (`crate::loss::reference_photometric`).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use rayon::prelude::*;

use super::{SendPtr, dims, flex_from_vec, flex_to_vec, is_flex};

/// SSIM stabilisers (Monodepth2's `SSIM.C1`, `SSIM.C2`).
pub const C1: f32 = 0.01 * 0.01;
pub const C2: f32 = 0.03 * 0.03;
/// Weight of the SSIM term; the L1 term gets `1 - SSIM_WEIGHT`.
pub const SSIM_WEIGHT: f32 = 0.85;

/// 3-tap mean along rows with 1-pixel reflection padding: `dst[j] = (x[j-1] + x[j] + x[j+1]) / 3`
/// with `x[-1] = x[1]`, `x[w] = x[w-2]`.
fn box_rows(src: &[f32], dst: &mut [f32], h: usize, w: usize) {
    for y in 0..h {
        let s = &src[y * w..(y + 1) * w];
        let d = &mut dst[y * w..(y + 1) * w];
        d[0] = (2.0 * s[1] + s[0]) / 3.0;
        for j in 1..w - 1 {
            d[j] = (s[j - 1] + s[j] + s[j + 1]) / 3.0;
        }
        d[w - 1] = (2.0 * s[w - 2] + s[w - 1]) / 3.0;
    }
}

/// The same mean along columns.
fn box_cols(src: &[f32], dst: &mut [f32], h: usize, w: usize) {
    for y in 0..h {
        let up = if y == 0 { 1 } else { y - 1 };
        let down = if y == h - 1 { h - 2 } else { y + 1 };
        let (a, b, c) = (&src[up * w..(up + 1) * w], &src[y * w..(y + 1) * w], &src[down * w..(down + 1) * w]);
        for (j, d) in dst[y * w..(y + 1) * w].iter_mut().enumerate() {
            *d = (a[j] + b[j] + c[j]) / 3.0;
        }
    }
}

/// Transpose (adjoint) of [`box_rows`].
fn box_rows_t(src: &[f32], dst: &mut [f32], h: usize, w: usize) {
    for y in 0..h {
        let g = &src[y * w..(y + 1) * w];
        let d = &mut dst[y * w..(y + 1) * w];
        for j in 0..w {
            let l = if j > 0 { g[j - 1] } else { 0.0 };
            let r = if j + 1 < w { g[j + 1] } else { 0.0 };
            d[j] = (l + g[j] + r) / 3.0;
        }
        // The reflected taps: x[-1] is x[1], x[w] is x[w-2].
        d[1] += g[0] / 3.0;
        d[w - 2] += g[w - 1] / 3.0;
    }
}

/// Transpose (adjoint) of [`box_cols`].
fn box_cols_t(src: &[f32], dst: &mut [f32], h: usize, w: usize) {
    for y in 0..h {
        for j in 0..w {
            let u = if y > 0 { src[(y - 1) * w + j] } else { 0.0 };
            let d = if y + 1 < h { src[(y + 1) * w + j] } else { 0.0 };
            dst[y * w + j] = (u + src[y * w + j] + d) / 3.0;
        }
    }
    for j in 0..w {
        dst[w + j] += src[j] / 3.0;
        dst[(h - 2) * w + j] += src[(h - 1) * w + j] / 3.0;
    }
}

/// Monodepth2's 3x3 reflection-padded mean pooling of one `[h, w]` plane.
fn pool(src: &[f32], tmp: &mut [f32], dst: &mut [f32], h: usize, w: usize) {
    box_rows(src, tmp, h, w);
    box_cols(tmp, dst, h, w);
}

fn pool_t(src: &[f32], tmp: &mut [f32], dst: &mut [f32], h: usize, w: usize) {
    box_cols_t(src, tmp, h, w);
    box_rows_t(tmp, dst, h, w);
}

/// Local statistics of one plane pair: means, second moments and the cross moment.
struct Stats {
    mx: Vec<f32>,
    my: Vec<f32>,
    exx: Vec<f32>,
    eyy: Vec<f32>,
    exy: Vec<f32>,
}

fn stats(x: &[f32], y: &[f32], h: usize, w: usize) -> Stats {
    let n = h * w;
    let mut tmp = vec![0.0f32; n];
    let mut prod = vec![0.0f32; n];
    let mut out = |f: &dyn Fn(usize) -> f32, tmp: &mut Vec<f32>| {
        for (i, p) in prod.iter_mut().enumerate() {
            *p = f(i);
        }
        let mut dst = vec![0.0f32; n];
        pool(&prod, tmp, &mut dst, h, w);
        dst
    };
    Stats {
        mx: out(&|i| x[i], &mut tmp),
        my: out(&|i| y[i], &mut tmp),
        exx: out(&|i| x[i] * x[i], &mut tmp),
        eyy: out(&|i| y[i] * y[i], &mut tmp),
        exy: out(&|i| x[i] * y[i], &mut tmp),
    }
}

/// The SSIM numerator and denominator factors at one pixel:
/// `n = a * b`, `d = c * e` with `a = 2 mx my + C1`, `b = 2 sxy + C2`,
/// `c = mx^2 + my^2 + C1`, `e = sx + sy + C2`.
#[inline]
fn ssim_parts(mx: f32, my: f32, exx: f32, eyy: f32, exy: f32) -> (f32, f32, f32, f32) {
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

/// Forward: `[n, c, h, w]` x2 -> `[n, 1, h, w]`.
pub fn forward(pred: &[f32], target: &[f32], s: PlaneShape) -> Vec<f32> {
    let PlaneShape { n, c, h, w } = s;
    let hw = h * w;
    assert!(h >= 2 && w >= 2, "photometric error needs images of at least 2x2 (reflection padding)");
    assert_eq!(pred.len(), n * c * hw, "photometric: pred size");
    assert_eq!(target.len(), pred.len(), "photometric: target size");
    let inv_c = 1.0 / c as f32;
    let planes: Vec<Vec<f32>> = (0..n * c)
        .into_par_iter()
        .map(|p| {
            let x = &pred[p * hw..(p + 1) * hw];
            let y = &target[p * hw..(p + 1) * hw];
            let st = stats(x, y, h, w);
            (0..hw)
                .map(|i| {
                    let (a, b, cc, e) = ssim_parts(st.mx[i], st.my[i], st.exx[i], st.eyy[i], st.exy[i]);
                    let ssim = ((1.0 - a * b / (cc * e)) * 0.5).clamp(0.0, 1.0);
                    (SSIM_WEIGHT * ssim + (1.0 - SSIM_WEIGHT) * (x[i] - y[i]).abs()) * inv_c
                })
                .collect()
        })
        .collect();
    let mut out = vec![0.0f32; n * hw];
    for (p, plane) in planes.iter().enumerate() {
        for (o, v) in out[(p / c) * hw..(p / c + 1) * hw].iter_mut().zip(plane) {
            *o += *v;
        }
    }
    out
}

/// Backward: gradient with respect to `pred` given the output gradient `[n, 1, h, w]`.
pub fn backward(pred: &[f32], target: &[f32], grad_out: &[f32], s: PlaneShape) -> Vec<f32> {
    let PlaneShape { n, c, h, w } = s;
    let hw = h * w;
    assert_eq!(grad_out.len(), n * hw, "photometric: grad size");
    let inv_c = 1.0 / c as f32;
    let mut grad = vec![0.0f32; n * c * hw];
    let gp = SendPtr(grad.as_mut_ptr());
    (0..n * c).into_par_iter().for_each(|p| {
        let x = &pred[p * hw..(p + 1) * hw];
        let y = &target[p * hw..(p + 1) * hw];
        let g = &grad_out[(p / c) * hw..(p / c + 1) * hw];
        let st = stats(x, y, h, w);
        // Gradients with respect to the pooled statistics mx, E[x^2], E[xy].
        let mut g_mx = vec![0.0f32; hw];
        let mut g_exx = vec![0.0f32; hw];
        let mut g_exy = vec![0.0f32; hw];
        for i in 0..hw {
            let (mx, my) = (st.mx[i], st.my[i]);
            let (a, b, cc, e) = ssim_parts(mx, my, st.exx[i], st.eyy[i], st.exy[i]);
            let (num, den) = (a * b, cc * e);
            let v = (1.0 - num / den) * 0.5;
            if !(0.0..=1.0).contains(&v) {
                continue;
            }
            let gs = g[i] * SSIM_WEIGHT * inv_c;
            let d_num = -gs * 0.5 / den;
            let d_den = gs * 0.5 * num / (den * den);
            // d num/d mx = 2 my b - 2 my a ; d den/d mx = 2 mx e - 2 mx c
            g_mx[i] = d_num * 2.0 * my * (b - a) + d_den * 2.0 * mx * (e - cc);
            g_exx[i] = d_den * cc;
            g_exy[i] = d_num * 2.0 * a;
        }
        let mut tmp = vec![0.0f32; hw];
        let mut t_mx = vec![0.0f32; hw];
        let mut t_exx = vec![0.0f32; hw];
        let mut t_exy = vec![0.0f32; hw];
        pool_t(&g_mx, &mut tmp, &mut t_mx, h, w);
        pool_t(&g_exx, &mut tmp, &mut t_exx, h, w);
        pool_t(&g_exy, &mut tmp, &mut t_exy, h, w);
        let l1 = (1.0 - SSIM_WEIGHT) * inv_c;
        for i in 0..hw {
            let d = x[i] - y[i];
            let sign = if d > 0.0 {
                1.0
            } else if d < 0.0 {
                -1.0
            } else {
                0.0
            };
            let v = t_mx[i] + 2.0 * x[i] * t_exx[i] + y[i] * t_exy[i] + g[i] * l1 * sign;
            // SAFETY: plane `p` owns grad[p*hw..(p+1)*hw].
            unsafe { *gp.get().add(p * hw + i) = v };
        }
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
    if is_flex(&pred.device()) {
        Tensor::from_dispatch(<Dispatch as PhotometricBackend>::photometric_error(
            pred.into_dispatch(),
            target.detach().into_dispatch(),
        ))
    } else {
        crate::loss::reference_photometric(pred, target.detach())
    }
}
