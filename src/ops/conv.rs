//! 2-D convolution with stride 1, dilation 1, one group and symmetric zero padding (every
//! 3x3 and 1x1 convolution of DCMNet, the U-Net decoder, the pose decoder and the stride-1
//! ResNet convolutions), as im2col + `gemm` over row tiles, forward and backward.
//!
//! Per image and per tile of output rows, the input patches are unfolded into a
//! `[Cin * k * k, T]` matrix (a 1x1 convolution without padding uses the input itself):
//! forward `Y = W · col`, backward `dW += dY · colᵀ`, `dcol = Wᵀ · dY` folded back into `dX`
//! (col2im), `db = Σ dY`. Tiles bound the unfolded matrix to [`TILE_FLOATS`] so full-resolution
//! layers do not need gigabytes. burn's generic conv backward goes through a 3-D transposed
//! convolution, which is what made training slow.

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

use super::{dims, flex_from_vec, flex_to_vec, is_flex};

/// Largest unfolded tile in floats (16 MiB).
pub const TILE_FLOATS: usize = 4 << 20;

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
    /// Largest unfolded tile in floats ([`TILE_FLOATS`] unless testing the tiling).
    pub tile_floats: usize,
}

impl ConvShape {
    pub fn ho(&self) -> usize {
        self.h + 2 * self.pad + 1 - self.k
    }
    pub fn wo(&self) -> usize {
        self.w + 2 * self.pad + 1 - self.k
    }
    /// Rows of the unfolded matrix.
    fn kk(&self) -> usize {
        self.cin * self.k * self.k
    }
    /// Whether the input itself is the unfolded matrix (1x1, no padding).
    fn direct(&self) -> bool {
        self.k == 1 && self.pad == 0
    }
    /// Output rows per tile.
    fn tile_rows(&self) -> usize {
        (self.tile_floats / (self.kk() * self.wo()).max(1)).clamp(1, self.ho())
    }
}

fn par() -> Parallelism {
    Parallelism::Rayon(rayon::current_num_threads())
}

/// `dst (m x n, row stride dst_rs) (+)= lhs (m x k) · rhs (k x n)`, all row-major with the
/// given row strides; `lhs_t`/`rhs_t` read the operand transposed (its rows are columns).
#[allow(clippy::too_many_arguments)]
unsafe fn matmul(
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

/// Unfolds output rows `r0..r1` of image `x` `[Cin, H, W]` into `col` `[Cin*k*k, (r1-r0)*Wo]`.
fn im2col(x: &[f32], s: &ConvShape, r0: usize, r1: usize, col: &mut [f32]) {
    let (k, p, wo, h, w) = (s.k, s.pad as isize, s.wo(), s.h as isize, s.w);
    let t = (r1 - r0) * wo;
    col[..s.kk() * t].par_chunks_mut(k * k * t).enumerate().for_each(|(c, rows)| {
        let plane = &x[c * s.h * w..(c + 1) * s.h * w];
        for ky in 0..k {
            for kx in 0..k {
                let row = &mut rows[(ky * k + kx) * t..(ky * k + kx + 1) * t];
                let dx = kx as isize - p;
                // Output columns whose input column x + dx is inside the image.
                let x_lo = (-dx).max(0) as usize;
                let x_hi = ((w as isize - dx).min(wo as isize)).max(x_lo as isize) as usize;
                for (i, r) in (r0..r1).enumerate() {
                    let out = &mut row[i * wo..(i + 1) * wo];
                    let iy = r as isize + ky as isize - p;
                    if iy < 0 || iy >= h {
                        out.fill(0.0);
                        continue;
                    }
                    let src = &plane[iy as usize * w..(iy as usize + 1) * w];
                    out[..x_lo].fill(0.0);
                    out[x_hi..].fill(0.0);
                    let (a, b) = ((x_lo as isize + dx) as usize, (x_hi as isize + dx) as usize);
                    out[x_lo..x_hi].copy_from_slice(&src[a..b]);
                }
            }
        }
    });
}

/// Adds the unfolded gradient `col` of output rows `r0..r1` back into `dx` `[Cin, H, W]`.
fn col2im(col: &[f32], s: &ConvShape, r0: usize, r1: usize, dx: &mut [f32]) {
    let (k, p, wo, h, w) = (s.k, s.pad as isize, s.wo(), s.h as isize, s.w);
    let t = (r1 - r0) * wo;
    dx.par_chunks_mut(s.h * w).enumerate().for_each(|(c, plane)| {
        let rows = &col[c * k * k * t..(c + 1) * k * k * t];
        for ky in 0..k {
            for kx in 0..k {
                let row = &rows[(ky * k + kx) * t..(ky * k + kx + 1) * t];
                let dxo = kx as isize - p;
                let x_lo = (-dxo).max(0) as usize;
                let x_hi = ((w as isize - dxo).min(wo as isize)).max(x_lo as isize) as usize;
                for (i, r) in (r0..r1).enumerate() {
                    let iy = r as isize + ky as isize - p;
                    if iy < 0 || iy >= h {
                        continue;
                    }
                    let src = &row[i * wo + x_lo..i * wo + x_hi];
                    let a = (x_lo as isize + dxo) as usize;
                    let dst = &mut plane[iy as usize * w + a..iy as usize * w + a + src.len()];
                    for (d, v) in dst.iter_mut().zip(src) {
                        *d += v;
                    }
                }
            }
        }
    });
}

/// Forward: `x` `[N, Cin, H, W]`, `w` `[Cout, Cin, k, k]`, `bias` `[Cout]` -> `[N, Cout, Ho, Wo]`.
pub fn forward(x: &[f32], weight: &[f32], bias: Option<&[f32]>, s: ConvShape) -> Vec<f32> {
    let (ho, wo) = (s.ho(), s.wo());
    let (plane_in, plane_out) = (s.cin * s.h * s.w, s.cout * ho * wo);
    let mut out = vec![0f32; s.n * plane_out];
    let rows = s.tile_rows();
    let mut col = if s.direct() { Vec::new() } else { vec![0f32; s.kk() * rows * wo] };
    for n in 0..s.n {
        let xi = &x[n * plane_in..(n + 1) * plane_in];
        let yi = &mut out[n * plane_out..(n + 1) * plane_out];
        if let Some(b) = bias {
            for (c, plane) in yi.chunks_mut(ho * wo).enumerate() {
                plane.fill(b[c]);
            }
        }
        for r0 in (0..ho).step_by(rows) {
            let r1 = (r0 + rows).min(ho);
            let t = (r1 - r0) * wo;
            let (rhs, rhs_rs) = if s.direct() {
                (xi[r0 * wo..].as_ptr(), ho * wo)
            } else {
                im2col(xi, &s, r0, r1, &mut col);
                (col.as_ptr(), t)
            };
            // SAFETY: W is cout x kk, rhs kk x t, the destination cout x t inside `yi`.
            unsafe {
                matmul(
                    s.cout,
                    t,
                    s.kk(),
                    yi[r0 * wo..].as_mut_ptr(),
                    ho * wo,
                    bias.is_some(),
                    weight.as_ptr(),
                    s.kk(),
                    false,
                    rhs,
                    rhs_rs,
                    false,
                )
            };
        }
    }
    out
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
    let (ho, wo) = (s.ho(), s.wo());
    let (plane_in, plane_out) = (s.cin * s.h * s.w, s.cout * ho * wo);
    let mut dw = vec![0f32; s.cout * s.kk()];
    let mut dx = want_x.then(|| vec![0f32; s.n * plane_in]);
    let rows = s.tile_rows();
    let mut col = if s.direct() { Vec::new() } else { vec![0f32; s.kk() * rows * wo] };
    let mut dcol = if want_x && !s.direct() { vec![0f32; s.kk() * rows * wo] } else { Vec::new() };
    for n in 0..s.n {
        let xi = &x[n * plane_in..(n + 1) * plane_in];
        let gi = &grad[n * plane_out..(n + 1) * plane_out];
        for r0 in (0..ho).step_by(rows) {
            let r1 = (r0 + rows).min(ho);
            let t = (r1 - r0) * wo;
            let (cols, cols_rs) = if s.direct() {
                (xi[r0 * wo..].as_ptr(), ho * wo)
            } else {
                im2col(xi, &s, r0, r1, &mut col);
                (col.as_ptr(), t)
            };
            let g = gi[r0 * wo..].as_ptr();
            // dW (cout x kk) += dY (cout x t) · colᵀ (t x kk).
            // SAFETY: extents as above; colᵀ reads `cols` with its rows as columns.
            unsafe { matmul(s.cout, s.kk(), t, dw.as_mut_ptr(), s.kk(), true, g, ho * wo, false, cols, cols_rs, true) };
            if let Some(dx) = dx.as_mut() {
                let dxi = &mut dx[n * plane_in..(n + 1) * plane_in];
                if s.direct() {
                    // dX[:, tile] += Wᵀ (cin x cout) · dY (cout x t).
                    // SAFETY: the destination is cin x t inside `dxi` with row stride H*W.
                    unsafe {
                        matmul(
                            s.cin,
                            t,
                            s.cout,
                            dxi[r0 * wo..].as_mut_ptr(),
                            ho * wo,
                            true,
                            weight.as_ptr(),
                            s.kk(),
                            true,
                            g,
                            ho * wo,
                            false,
                        )
                    };
                } else {
                    // SAFETY: dcol is kk x t.
                    unsafe {
                        matmul(
                            s.kk(),
                            t,
                            s.cout,
                            dcol.as_mut_ptr(),
                            t,
                            false,
                            weight.as_ptr(),
                            s.kk(),
                            true,
                            g,
                            ho * wo,
                            false,
                        )
                    };
                    col2im(&dcol, &s, r0, r1, dxi);
                }
            }
        }
    }
    let db = want_bias.then(|| {
        (0..s.cout)
            .into_par_iter()
            .map(|c| {
                (0..s.n)
                    .map(|n| grad[n * plane_out + c * ho * wo..][..ho * wo].iter().map(|&v| v as f64).sum::<f64>())
                    .sum::<f64>() as f32
            })
            .collect()
    });
    (dx, dw, db)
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
    ConvShape { n: x[0], cin: x[1], h: x[2], w: x[3], cout: w[0], k: w[2], pad, tile_floats: TILE_FLOATS }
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
/// [`kernel_padding`]), burn's otherwise.
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    match kernel_padding(conv) {
        Some(pad) if is_flex(&x.device()) => {
            let w = conv.weight.val().into_dispatch();
            let out = match &conv.bias {
                Some(b) => <Dispatch as ConvBackend>::conv2d_s1(x.into_dispatch(), w, b.val().into_dispatch(), pad),
                None => <Dispatch as ConvBackend>::conv2d_s1_nobias(x.into_dispatch(), w, pad),
            };
            Tensor::from_dispatch(out)
        }
        _ => conv.forward(x),
    }
}
