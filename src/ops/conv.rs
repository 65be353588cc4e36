//! 2-D convolution with stride 1, dilation 1, one group and symmetric zero padding (every
//! 3x3 and 1x1 convolution of DCMNet, the U-Net decoder, the pose decoder and the stride-1
//! ResNet convolutions), as one `gemm` per kernel tap over shifted views of the padded input,
//! forward and backward.
//!
//! Shift-GEMM (no im2col): the input is zero-padded once to `[Cin, H+2p, W+2p]`; on that
//! grid, output pixel `(y, x)` of tap `(ky, kx)` reads padded pixel `(y+ky, x+kx)`, i.e. the
//! flat index `j + ky*(W+2p) + kx` for `j = y*(W+2p) + x`. So every tap is one matrix product
//! over a *shifted contiguous view*: `Y_wide += W_tap (Cout x Cin) · Xpad[:, off..]`, where
//! `Y_wide` has rows of `W+2p` pixels whose last `2p` columns are garbage and are cropped.
//! Backward: `dW_tap = dY_wide · Xpad[:, off..]ᵀ`, `dXpad[:, off..] += W_tapᵀ · dY_wide` (the
//! garbage columns of `dY_wide` are zero), `db = Σ dY`. Compared with unfolding `k²` copies
//! of the input this reads it `k²` times instead of writing and reading `k²` copies, and each
//! product is as large as the whole image (1.5x faster on DCMNet's full-resolution 3x3).
//! A 1x1 convolution without padding is one product on the input itself. burn's generic conv
//! backward goes through a 3-D transposed convolution, which is what made training slow.

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::Tensor;
use gemm::Parallelism;
use rayon::prelude::*;

use super::{dims, flex_from_vec, flex_to_vec, kernel_runs, par_transpose};

/// Shapes of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    pub n: usize,
    pub cin: usize,
    pub h: usize,
    pub w: usize,
    pub cout: usize,
    pub k: usize,
    pub pad: usize,
}

impl ConvShape {
    pub fn ho(&self) -> usize {
        self.h + 2 * self.pad + 1 - self.k
    }
    pub fn wo(&self) -> usize {
        self.w + 2 * self.pad + 1 - self.k
    }
    /// Weights per output channel.
    fn kk(&self) -> usize {
        self.cin * self.k * self.k
    }
    /// Whether the input itself is the matrix (1x1, no padding).
    fn direct(&self) -> bool {
        self.k == 1 && self.pad == 0
    }
    /// Whether the products go through the unfolded input (im2col) instead of the per-tap
    /// shifts: when an image has no more output pixels than there are output channels, the
    /// weights outweigh the pixels (the pose ResNet's deep layers: 512 channels on 1x4
    /// pixels), and the shifted path's regrouping of the weights and its per-image products
    /// that each read all of them cost more than unfolding the few pixels once.
    fn unfolded(&self) -> bool {
        !self.direct() && self.ho() * self.wo() <= self.cout
    }
    /// Padded plane `(rows, cols)`; `cols` is also the row stride of the wide output.
    fn padded(&self) -> (usize, usize) {
        (self.h + 2 * self.pad, self.w + 2 * self.pad)
    }
    /// Wide-output pixels a tap's product covers: the last row stops at its last real pixel,
    /// so the largest tap offset stays inside the padded plane.
    fn wide_len(&self) -> usize {
        (self.ho() - 1) * self.padded().1 + self.wo()
    }
    /// Flat offset of tap `t = ky * k + kx` in the padded plane.
    fn tap_offset(&self, t: usize) -> usize {
        (t / self.k) * self.padded().1 + t % self.k
    }
}

fn par() -> Parallelism {
    Parallelism::Rayon(rayon::current_num_threads())
}

/// `dst (m x n, row stride dst_rs) (+)= lhs (m x k) · rhs (k x n)`, all row-major with the
/// given row strides; `lhs_t`/`rhs_t` read the operand transposed (its rows are columns).
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    lhs: *const f32,
    lhs_rs: usize,
    lhs_t: bool,
    rhs: *const f32,
    rhs_rs: usize,
    rhs_t: bool,
) {
    let (lcs, lrs) = if lhs_t { (lhs_rs as isize, 1) } else { (1, lhs_rs as isize) };
    let (rcs, rrs) = if rhs_t { (rhs_rs as isize, 1) } else { (1, rhs_rs as isize) };
    // SAFETY: the caller guarantees the extents fit the buffers.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            accumulate,
            lhs,
            lcs,
            lrs,
            rhs,
            rcs,
            rrs,
            1.0,
            1.0,
            false,
            false,
            false,
            par(),
        )
    }
}

/// Copies image `x` `[C, H, W]` into the interior of `padded` `[C, H+2p, W+2p]` (borders stay 0).
fn pad_into(x: &[f32], c: usize, h: usize, w: usize, pad: usize, padded: &mut [f32]) {
    let (hp, wp) = (h + 2 * pad, w + 2 * pad);
    padded.par_chunks_mut(hp * wp).take(c).enumerate().for_each(|(ci, plane)| {
        for y in 0..h {
            let d = (y + pad) * wp + pad;
            plane[d..d + w].copy_from_slice(&x[(ci * h + y) * w..(ci * h + y + 1) * w]);
        }
    });
}

/// Copies the `[C, Ho, Wo]` interior of a wide `[C, Ho, stride]` buffer (row stride `stride`,
/// plane stride `plane`) into `out` (`crop`), or spreads `out` into it (`!crop`).
fn wide_copy(wide: &mut [f32], plane: usize, stride: usize, out: &mut [f32], ho: usize, wo: usize, crop: bool) {
    wide.par_chunks_mut(plane).zip(out.par_chunks_mut(ho * wo)).for_each(|(wp, op)| {
        for y in 0..ho {
            let (w, o) = (&mut wp[y * stride..y * stride + wo], &mut op[y * wo..(y + 1) * wo]);
            if crop { o.copy_from_slice(w) } else { w.copy_from_slice(o) }
        }
    });
}

/// `weight` `[Cout, Cin, k, k]` regrouped per tap: `[k*k, Cout, Cin]`, the transpose of
/// `[(Cout, Cin), k*k]`.
fn weights_per_tap(weight: &[f32], s: &ConvShape) -> Vec<f32> {
    let mut taps = vec![0f32; weight.len()];
    par_transpose(weight, s.cout * s.cin, s.k * s.k, &mut taps);
    taps
}

/// The inverse of [`weights_per_tap`]: `[k*k, Cout, Cin]` -> `[Cout, Cin, k, k]`.
fn weights_from_taps(taps: &[f32], s: &ConvShape) -> Vec<f32> {
    let mut weight = vec![0f32; taps.len()];
    par_transpose(taps, s.k * s.k, s.cout * s.cin, &mut weight);
    weight
}

/// Forward: `x` `[N, Cin, H, W]`, `w` `[Cout, Cin, k, k]`, `bias` `[Cout]` -> `[N, Cout, Ho, Wo]`.
pub fn forward(x: &[f32], weight: &[f32], bias: Option<&[f32]>, s: ConvShape) -> Vec<f32> {
    let (ho, wo) = (s.ho(), s.wo());
    let (plane_in, plane_out) = (s.cin * s.h * s.w, s.cout * ho * wo);
    let mut out = vec![0f32; s.n * plane_out];
    let fill_bias = |yi: &mut [f32], plane: usize| {
        if let Some(b) = bias {
            for (c, p) in yi.chunks_mut(plane).enumerate() {
                p.fill(b[c]);
            }
        }
    };
    if s.direct() {
        for n in 0..s.n {
            let yi = &mut out[n * plane_out..(n + 1) * plane_out];
            fill_bias(yi, ho * wo);
            // SAFETY: W is cout x cin, X cin x HW, the destination cout x HW.
            unsafe {
                matmul(
                    s.cout,
                    ho * wo,
                    s.cin,
                    yi.as_mut_ptr(),
                    ho * wo,
                    bias.is_some(),
                    weight.as_ptr(),
                    s.cin,
                    false,
                    x[n * plane_in..].as_ptr(),
                    ho * wo,
                    false,
                )
            };
        }
        return out;
    }
    if s.unfolded() {
        return forward_unfolded(x, weight, bias, &s);
    }
    let (hp, wp) = s.padded();
    let taps = weights_per_tap(weight, &s);
    let mut xpad = vec![0f32; s.cin * hp * wp];
    let mut wide = vec![0f32; s.cout * ho * wp];
    for n in 0..s.n {
        pad_into(&x[n * plane_in..(n + 1) * plane_in], s.cin, s.h, s.w, s.pad, &mut xpad);
        fill_bias(&mut wide, ho * wp);
        for t in 0..s.k * s.k {
            // SAFETY: tap t's weights are cout x cin; the view of xpad starting at the tap
            // offset spans cin rows (stride hp*wp) of wide_len columns, inside the plane.
            unsafe {
                matmul(
                    s.cout,
                    s.wide_len(),
                    s.cin,
                    wide.as_mut_ptr(),
                    ho * wp,
                    bias.is_some() || t > 0,
                    taps[t * s.cout * s.cin..].as_ptr(),
                    s.cin,
                    false,
                    xpad[s.tap_offset(t)..].as_ptr(),
                    hp * wp,
                    false,
                )
            };
        }
        wide_copy(&mut wide, ho * wp, wp, &mut out[n * plane_out..(n + 1) * plane_out], ho, wo, true);
    }
    out
}

/// Calls `f(output pixel, input pixel)` for every output pixel of tap `(ky, kx)` that reads
/// inside the input plane (not its padding): the index map of [`unfold`] and of its fold.
#[inline(always)]
fn tap_pixels(s: &ConvShape, ky: usize, kx: usize, mut f: impl FnMut(usize, usize)) {
    let wo = s.wo();
    for y in 0..s.ho() {
        let Some(yy) = (y + ky).checked_sub(s.pad).filter(|&v| v < s.h) else { continue };
        for xo in 0..wo {
            if let Some(xx) = (xo + kx).checked_sub(s.pad).filter(|&v| v < s.w) {
                f(y * wo + xo, yy * s.w + xx);
            }
        }
    }
}

/// The unfolded input of all images: `[Cin*k*k, N*Ho*Wo]`, row `(ci*k + ky)*k + kx` (the
/// weight's own column order), column `i*Ho*Wo + y*Wo + x`, zero where the tap reads padding.
fn unfold(x: &[f32], s: &ConvShape) -> Vec<f32> {
    let (hw, cols, k) = (s.ho() * s.wo(), s.n * s.ho() * s.wo(), s.k);
    let mut xcol = vec![0f32; s.kk() * cols];
    xcol.par_chunks_mut(cols).enumerate().for_each(|(r, row)| {
        let (ci, ky, kx) = (r / (k * k), r / k % k, r % k);
        for (i, out) in row.chunks_exact_mut(hw).enumerate() {
            let plane = &x[(i * s.cin + ci) * s.h * s.w..][..s.h * s.w];
            tap_pixels(s, ky, kx, |o, p| out[o] = plane[p]);
        }
    });
    xcol
}

/// The forward through the unfolded input: one product `W [Cout, Cin*k*k] · Xcol` for all
/// images, on the weight as it is stored.
fn forward_unfolded(x: &[f32], weight: &[f32], bias: Option<&[f32]>, s: &ConvShape) -> Vec<f32> {
    let (hw, cols, kk) = (s.ho() * s.wo(), s.n * s.ho() * s.wo(), s.kk());
    let xcol = unfold(x, s);
    let mut y = vec![0f32; s.cout * cols];
    if let Some(b) = bias {
        y.chunks_mut(cols).zip(b).for_each(|(row, &b)| row.fill(b));
    }
    // SAFETY: W is cout x kk, Xcol kk x cols, the destination cout x cols.
    unsafe {
        matmul(
            s.cout,
            cols,
            kk,
            y.as_mut_ptr(),
            cols,
            bias.is_some(),
            weight.as_ptr(),
            kk,
            false,
            xcol.as_ptr(),
            cols,
            false,
        )
    };
    let mut out = vec![0f32; s.n * s.cout * hw];
    out.par_chunks_mut(hw).enumerate().for_each(|(j, o)| {
        let (i, c) = (j / s.cout, j % s.cout);
        o.copy_from_slice(&y[c * cols + i * hw..][..hw]);
    });
    out
}

/// [`backward`] through the unfolded input: `dW = dY · Xcolᵀ` in the weight's layout, and
/// `dXcol = Wᵀ · dY` folded back (each tap's contributions added into the input's pixels).
/// Returns dW and writes dX where given.
fn backward_unfolded(x: &[f32], weight: &[f32], grad: &[f32], s: &ConvShape, dx: Option<&mut Vec<f32>>) -> Vec<f32> {
    let (ho, wo, k) = (s.ho(), s.wo(), s.k);
    let (hw, cols, kk) = (ho * wo, s.n * ho * wo, s.kk());
    let xcol = unfold(x, s);
    // dY as [Cout, N*Ho*Wo], the unfolded columns' order.
    let mut gy = vec![0f32; s.cout * cols];
    gy.par_chunks_mut(cols).enumerate().for_each(|(c, row)| {
        for i in 0..s.n {
            row[i * hw..][..hw].copy_from_slice(&grad[(i * s.cout + c) * hw..][..hw]);
        }
    });
    let mut dw = vec![0f32; s.cout * kk];
    // SAFETY: dY is cout x cols, Xcolᵀ reads Xcol's kk rows as columns; dW is cout x kk.
    unsafe {
        matmul(s.cout, kk, cols, dw.as_mut_ptr(), kk, false, gy.as_ptr(), cols, false, xcol.as_ptr(), cols, true)
    };
    if let Some(dx) = dx {
        let mut dcol = vec![0f32; kk * cols];
        // SAFETY: Wᵀ reads W's cout rows as columns (kk x cout), dY is cout x cols.
        unsafe {
            matmul(
                kk,
                cols,
                s.cout,
                dcol.as_mut_ptr(),
                cols,
                false,
                weight.as_ptr(),
                kk,
                true,
                gy.as_ptr(),
                cols,
                false,
            )
        };
        dx.par_chunks_mut(s.h * s.w).enumerate().for_each(|(j, plane)| {
            let (i, ci) = (j / s.cin, j % s.cin);
            for t in 0..k * k {
                let row = &dcol[(ci * k * k + t) * cols + i * hw..][..hw];
                tap_pixels(s, t / k, t % k, |o, p| plane[p] += row[o]);
            }
        });
    }
    dw
}

/// Backward: gradients to the input (when `want_x`), the weight and the bias.
pub fn backward(
    x: &[f32],
    weight: &[f32],
    grad: &[f32],
    s: ConvShape,
    want_x: bool,
    want_bias: bool,
) -> (Option<Vec<f32>>, Vec<f32>, Option<Vec<f32>>) {
    let mut dx = want_x.then(|| vec![0f32; s.n * s.cin * s.h * s.w]);
    let dw = if s.direct() {
        backward_direct(x, weight, grad, s, dx.as_mut())
    } else if s.unfolded() {
        backward_unfolded(x, weight, grad, &s, dx.as_mut())
    } else {
        backward_taps(x, weight, grad, s, dx.as_mut())
    };
    (dx, dw, want_bias.then(|| bias_grad(grad, s)))
}

/// [`backward`] of a 1x1 convolution: one gemm per image for each gradient. Returns dW and
/// writes dX where given.
fn backward_direct(x: &[f32], weight: &[f32], grad: &[f32], s: ConvShape, mut dx: Option<&mut Vec<f32>>) -> Vec<f32> {
    let (ho, wo) = (s.ho(), s.wo());
    let (plane_in, plane_out) = (s.cin * s.h * s.w, s.cout * ho * wo);
    let mut dw = vec![0f32; s.cout * s.kk()];
    let hw = ho * wo;
    for n in 0..s.n {
        let (xi, g) = (x[n * plane_in..].as_ptr(), grad[n * plane_out..].as_ptr());
        // dW (cout x cin) += dY (cout x HW) · Xᵀ (HW x cin).
        // SAFETY: extents as stated; Xᵀ reads X's rows as columns.
        unsafe { matmul(s.cout, s.cin, hw, dw.as_mut_ptr(), s.cin, true, g, hw, false, xi, hw, true) };
        if let Some(dx) = dx.as_deref_mut() {
            // dX (cin x HW) = Wᵀ (cin x cout) · dY (cout x HW).
            // SAFETY: the destination is image n's cin x HW block.
            unsafe {
                matmul(
                    s.cin,
                    hw,
                    s.cout,
                    dx[n * plane_in..].as_mut_ptr(),
                    hw,
                    false,
                    weight.as_ptr(),
                    s.cin,
                    true,
                    g,
                    hw,
                    false,
                )
            };
        }
    }
    dw
}

/// [`backward`] as shift-GEMM: per tap, dW_tap from the wide output gradient and the shifted
/// padded input, and dX accumulated into the padded plane. Returns dW and writes dX where given.
fn backward_taps(x: &[f32], weight: &[f32], grad: &[f32], s: ConvShape, mut dx: Option<&mut Vec<f32>>) -> Vec<f32> {
    let (ho, wo) = (s.ho(), s.wo());
    let (plane_in, plane_out) = (s.cin * s.h * s.w, s.cout * ho * wo);
    let want_x = dx.is_some();
    let (hp, wp) = s.padded();
    let kk = s.k * s.k;
    let taps = weights_per_tap(weight, &s);
    let mut dtaps = vec![0f32; kk * s.cout * s.cin];
    let mut xpad = vec![0f32; s.cin * hp * wp];
    let mut dxpad = if want_x { vec![0f32; s.cin * hp * wp] } else { Vec::new() };
    // Garbage columns stay zero: only the interior is ever written.
    let mut gwide = vec![0f32; s.cout * ho * wp];
    let gstride = ho * wp;
    for n in 0..s.n {
        pad_into(&x[n * plane_in..(n + 1) * plane_in], s.cin, s.h, s.w, s.pad, &mut xpad);
        let mut gi = grad[n * plane_out..(n + 1) * plane_out].to_vec();
        wide_copy(&mut gwide, gstride, wp, &mut gi, ho, wo, false);
        if want_x {
            dxpad.fill(0.0);
        }
        for t in 0..kk {
            let off = s.tap_offset(t);
            // dW_tap (cout x cin) += dY_wide (cout x L) · Xpad[:, off..]ᵀ (L x cin).
            // SAFETY: as in the forward; the transposed view reads cin rows of L columns.
            unsafe {
                matmul(
                    s.cout,
                    s.cin,
                    s.wide_len(),
                    dtaps[t * s.cout * s.cin..].as_mut_ptr(),
                    s.cin,
                    true,
                    gwide.as_ptr(),
                    gstride,
                    false,
                    xpad[off..].as_ptr(),
                    hp * wp,
                    true,
                )
            };
            if want_x {
                // dXpad[:, off..] (cin x L) += W_tapᵀ (cin x cout) · dY_wide (cout x L).
                // SAFETY: the destination view lies inside the padded plane as the forward's source.
                unsafe {
                    matmul(
                        s.cin,
                        s.wide_len(),
                        s.cout,
                        dxpad[off..].as_mut_ptr(),
                        hp * wp,
                        true,
                        taps[t * s.cout * s.cin..].as_ptr(),
                        s.cin,
                        true,
                        gwide.as_ptr(),
                        gstride,
                        false,
                    )
                };
            }
        }
        if let Some(dx) = dx.as_deref_mut() {
            let dxi = &mut dx[n * plane_in..(n + 1) * plane_in];
            dxi.par_chunks_mut(s.h * s.w).enumerate().for_each(|(ci, plane)| {
                for y in 0..s.h {
                    let src = ci * hp * wp + (y + s.pad) * wp + s.pad;
                    plane[y * s.w..(y + 1) * s.w].copy_from_slice(&dxpad[src..src + s.w]);
                }
            });
        }
    }
    weights_from_taps(&dtaps, &s)
}

/// The bias gradient: dY summed over images and pixels (in f64), per output channel.
fn bias_grad(grad: &[f32], s: ConvShape) -> Vec<f32> {
    let plane = s.ho() * s.wo();
    (0..s.cout)
        .into_par_iter()
        .map(|c| {
            (0..s.n)
                .map(|n| grad[n * s.cout * plane + c * plane..][..plane].iter().map(|&v| v as f64).sum::<f64>())
                .sum::<f64>() as f32
        })
        .collect()
}

/// The convolution as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait ConvBackend: burn::backend::Backend {
    /// `x` `[N, Cin, H, W]`, `weight` `[Cout, Cin, k, k]`, `bias` `[Cout]` -> `[N, Cout, Ho, Wo]`.
    fn conv2d_s1(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        pad: usize,
    ) -> FloatTensor<Self>;
    /// The same without bias.
    fn conv2d_s1_nobias(x: FloatTensor<Self>, weight: FloatTensor<Self>, pad: usize) -> FloatTensor<Self>;
}

fn shape_of(x: &[usize], w: &[usize], pad: usize) -> ConvShape {
    assert_eq!(x[1], w[1], "conv: input channels {} vs weight {}", x[1], w[1]);
    assert_eq!(w[2], w[3], "conv: square kernels only");
    ConvShape { n: x[0], cin: x[1], h: x[2], w: x[3], cout: w[0], k: w[2], pad }
}

fn flex_forward(x: &FlexTensor, w: &FlexTensor, b: Option<&FlexTensor>, pad: usize) -> FlexTensor {
    let s = shape_of(&dims(x), &dims(w), pad);
    let bias = b.map(flex_to_vec);
    let out = forward(&flex_to_vec(x), &flex_to_vec(w), bias.as_deref(), s);
    flex_from_vec(out, vec![s.n, s.cout, s.ho(), s.wo()])
}

impl ConvBackend for Flex {
    fn conv2d_s1(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        pad: usize,
    ) -> FloatTensor<Self> {
        flex_forward(&x, &weight, Some(&bias), pad)
    }
    fn conv2d_s1_nobias(x: FloatTensor<Self>, weight: FloatTensor<Self>, pad: usize) -> FloatTensor<Self> {
        flex_forward(&x, &weight, None, pad)
    }
}

/// Computes and registers the gradients of one convolution for the parents that want them
/// (`[input, weight, bias]` node ids).
fn register(
    grads: &mut Gradients,
    x: &FlexTensor,
    w: &FlexTensor,
    grad: &FlexTensor,
    pad: usize,
    ids: [Option<NodeId>; 3],
) {
    let [id_x, id_w, id_b] = ids;
    let s = shape_of(&dims(x), &dims(w), pad);
    let (dx, dw, db) =
        backward(&flex_to_vec(x), &flex_to_vec(w), &flex_to_vec(grad), s, id_x.is_some(), id_b.is_some());
    if let (Some(id), Some(dx)) = (id_x, dx) {
        grads.register::<Flex>(id, flex_from_vec(dx, vec![s.n, s.cin, s.h, s.w]));
    }
    if let Some(id) = id_w {
        grads.register::<Flex>(id, flex_from_vec(dw, vec![s.cout, s.cin, s.k, s.k]));
    }
    if let (Some(id), Some(db)) = (id_b, db) {
        grads.register::<Flex>(id, flex_from_vec(db, vec![s.cout]));
    }
}

#[derive(Debug)]
struct ConvBackward;

impl Backward<Flex, 3> for ConvBackward {
    type State = (FlexTensor, FlexTensor, usize, bool);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, w, pad, has_bias) = ops.state;
        let ids = [node_x.map(|n| n.id), node_w.map(|n| n.id), node_b.filter(|_| has_bias).map(|n| n.id)];
        register(grads, &x, &w, &grad, pad, ids);
    }
}

#[derive(Debug)]
struct ConvNoBiasBackward;

impl Backward<Flex, 2> for ConvNoBiasBackward {
    type State = (FlexTensor, FlexTensor, usize);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, w, pad) = ops.state;
        register(grads, &x, &w, &grad, pad, [node_x.map(|n| n.id), node_w.map(|n| n.id), None]);
    }
}

impl<C: CheckpointStrategy> ConvBackend for Autodiff<Flex, C> {
    fn conv2d_s1(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        pad: usize,
    ) -> FloatTensor<Self> {
        match ConvBackward.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = flex_forward(x.primitive(), weight.primitive(), Some(bias.primitive()), pad);
                prep.finish((x.into_primitive(), weight.into_primitive(), pad, true), out)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(flex_forward(x.primitive(), weight.primitive(), Some(bias.primitive()), pad))
            }
        }
    }

    fn conv2d_s1_nobias(x: FloatTensor<Self>, weight: FloatTensor<Self>, pad: usize) -> FloatTensor<Self> {
        match ConvNoBiasBackward.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = flex_forward(x.primitive(), weight.primitive(), None, pad);
                prep.finish((x.into_primitive(), weight.into_primitive(), pad), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_forward(x.primitive(), weight.primitive(), None, pad)),
        }
    }
}

/// The zero padding of `conv` when our kernel applies to it (stride 1, dilation 1, one group,
/// square kernel, symmetric explicit or valid padding).
fn kernel_padding(conv: &Conv2d) -> Option<usize> {
    let [kh, kw] = conv.kernel_size;
    if conv.stride != [1, 1] || conv.dilation != [1, 1] || conv.groups != 1 || kh != kw {
        return None;
    }
    match conv.padding {
        PaddingConfig2d::Valid => Some(0),
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => Some(t),
        _ => None,
    }
}

/// `conv.forward(x)`, through the project kernel on Flex when the convolution has stride 1 (see
/// `kernel_padding`), burn's otherwise.
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    match kernel_padding(conv) {
        Some(pad) if kernel_runs(&x.device()) => {
            let w = conv.weight.val().into_dispatch();
            let out = match &conv.bias {
                Some(b) => <Dispatch as ConvBackend>::conv2d_s1(x.into_dispatch(), w, b.val().into_dispatch(), pad),
                None => <Dispatch as ConvBackend>::conv2d_s1_nobias(x.into_dispatch(), w, pad),
            };
            Tensor::from_dispatch(out)
        }
        _ => reference(conv, x),
    }
}

/// burn's own convolution module (the kernel's reference).
pub fn reference(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    conv.forward(x)
}
