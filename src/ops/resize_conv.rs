//! A 3x3 convolution (zero padding 1, no bias) of bilinearly resized, concatenated maps,
//! computed at the maps' own resolution: DCMNet's `fpn_bottleneck` at scale 0 convolves its
//! four levels resized to the full input size (512 -> 128 channels at 192x640: 145 of the
//! depth network's 266 GFLOP, as PyTorch computes it).
//!
//! Resize and convolution are both linear, so for each kernel tap `t = (ky, kx)` and part `i`
//! `conv(cat_i resize(X_i))[co, y, x] = Σ_i Σ_t resize(Z_it)[co, y+ky-1, x+kx-1]` (zero outside
//! the image) with `Z_it = W_it · X_i` computed *before* resizing: one product
//! `Z [(Cout, 9), h*w] = W [(Cout, 9), Cin] · X [Cin, h*w]` per part at its own size (4x fewer
//! pixels for DCMNet's finest level, 16-256x for the coarser ones; 12 GFLOP instead of 145),
//! then per output channel a horizontal pass (three column taps of the resize's weights)
//! and a vertical pass (three row taps), all parts accumulating into one output plane. The
//! products run on transposed planes (`[w, h]`), so the horizontal pass combines contiguous
//! columns; its result is transposed once and the vertical pass combines contiguous rows:
//! both are vectorised `axpy`s, never gathers. The result equals `conv2d(cat(resize(x)))`
//! up to float rounding. Backward runs the passes transposed and two products per part at
//! its own size.
//!
//! Resize convention as [`super::resize`] (half-pixel centres, `align_corners = False`).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use rayon::prelude::*;

use super::conv::matmul;
use super::resize::taps;
use super::{AVX2, PORTABLE, dims, flex_from_vec, flex_to_vec, kernel_runs, transpose, transpose_strided};

/// Shapes of one resized convolution: parts `[n, cin_i, h_i, w_i]`, output `[n, cout, oh, ow]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ResizeConvShape {
    pub n: usize,
    /// `(cin, h, w)` of each part, in the weight's input-channel order.
    pub parts: Vec<(usize, usize, usize)>,
    pub cout: usize,
    pub oh: usize,
    pub ow: usize,
}

impl ResizeConvShape {
    fn cin(&self) -> usize {
        self.parts.iter().map(|p| p.0).sum()
    }
}

/// One part's geometry and tables.
struct Level {
    cin: usize,
    h: usize,
    w: usize,
    /// First input channel of this part in the weight.
    offset: usize,
    ty: ShiftedTaps,
    tx: ShiftedTaps,
}

impl Level {
    fn all(s: &ResizeConvShape) -> Vec<Level> {
        assert!(s.oh > 0 && s.ow > 0 && !s.parts.is_empty(), "resize_conv: empty output or no input {s:?}");
        let mut offset = 0;
        s.parts
            .iter()
            .map(|&(cin, h, w)| {
                assert!(h > 0 && w > 0, "resize_conv: empty input plane {s:?}");
                offset += cin;
                Level { cin, h, w, offset: offset - cin, ty: ShiftedTaps::new(h, s.oh), tx: ShiftedTaps::new(w, s.ow) }
            })
            .collect()
    }
    fn hw(&self) -> usize {
        self.h * self.w
    }
}

/// The resize's weights along one axis as seen by the three kernel offsets: for offset `k`
/// and output coordinate `o`, resized coordinate `o + k - 1` is `w0 * src[i0] + w1 * src[i1]`
/// (both weights zero where that coordinate is the convolution's zero padding).
struct ShiftedTaps {
    i0: [Vec<usize>; 3],
    i1: [Vec<usize>; 3],
    w0: [Vec<f32>; 3],
    w1: [Vec<f32>; 3],
}

impl ShiftedTaps {
    fn new(input: usize, output: usize) -> Self {
        let t = taps(input, output);
        let mut s =
            Self { i0: Default::default(), i1: Default::default(), w0: Default::default(), w1: Default::default() };
        for k in 0..3 {
            for o in 0..output {
                let r = (o + k).checked_sub(1).filter(|&r| r < output);
                let (i0, i1, w0, w1) = match r {
                    Some(r) => (t[r].0, t[r].1, 1.0 - t[r].2, t[r].2),
                    None => (0, 0, 0.0, 0.0),
                };
                s.i0[k].push(i0);
                s.i1[k].push(i1);
                s.w0[k].push(w0);
                s.w1[k].push(w1);
            }
        }
        s
    }
}

/// The part's slice of `weight` `[Cout, Cin_total, 3, 3]` as the product's left matrix
/// `[(Cout, 9), Cin]`: per output channel its `[Cin, 9]` block transposed.
fn lhs_of(weight: &[f32], cout: usize, cin_total: usize, l: &Level) -> Vec<f32> {
    let mut lhs = vec![0f32; cout * 9 * l.cin];
    for (co, dst) in lhs.chunks_mut(9 * l.cin).enumerate() {
        transpose(&weight[(co * cin_total + l.offset) * 9..][..l.cin * 9], l.cin, 9, dst);
    }
    lhs
}

/// `acc += a * src`, elementwise.
#[inline(always)]
fn axpy(acc: &mut [f32], a: f32, src: &[f32]) {
    for (d, s) in acc.iter_mut().zip(src) {
        *d += a * s;
    }
}

/// `dst (+)= Σ_k w[k] src[k]` in one pass over `dst` (where `ADD`; overwritten otherwise): the
/// up to six taps of a resized row or column, instead of six read-modify-write passes. The
/// number of terms is a constant here, so they stay in registers: [`super::sum_rows`], whose
/// terms are read per register, made the resized convolution's share of the forward 6.9% ->
/// 8.9% on its short columns.
#[inline(always)]
fn combine_k<const K: usize, const ADD: bool>(dst: &mut [f32], w: &[f32], src: &[&[f32]]) {
    let n = dst.len();
    let w: [f32; K] = w.try_into().expect("K weights");
    let src: [&[f32]; K] = std::array::from_fn(|k| &src[k][..n]);
    for i in 0..n {
        let mut a = if ADD { dst[i] } else { 0.0 };
        for k in 0..K {
            a += w[k] * src[k][i];
        }
        dst[i] = a;
    }
}

/// [`combine_k`] for the terms given (at most six).
#[inline(always)]
fn combine<const ADD: bool>(dst: &mut [f32], w: &[f32], src: &[&[f32]]) {
    match w.len() {
        0 if !ADD => dst.fill(0.0),
        0 => {}
        1 => combine_k::<1, ADD>(dst, w, src),
        2 => combine_k::<2, ADD>(dst, w, src),
        3 => combine_k::<3, ADD>(dst, w, src),
        4 => combine_k::<4, ADD>(dst, w, src),
        5 => combine_k::<5, ADD>(dst, w, src),
        6 => combine_k::<6, ADD>(dst, w, src),
        k => unreachable!("{k} taps: a 3-tap kernel over a 2-tap resize has at most six"),
    }
}

/// Up to six `(weight, source)` terms, the zero weights left out.
struct Terms<'a> {
    w: [f32; 6],
    src: [&'a [f32]; 6],
    k: usize,
}

impl<'a> Terms<'a> {
    #[inline(always)]
    fn new() -> Self {
        Self { w: [0.0; 6], src: [&[]; 6], k: 0 }
    }
    #[inline(always)]
    fn push(&mut self, w: f32, src: &'a [f32]) {
        if w != 0.0 {
            self.w[self.k] = w;
            self.src[self.k] = src;
            self.k += 1;
        }
    }
    #[inline(always)]
    fn write<const ADD: bool>(&self, dst: &mut [f32]) {
        combine::<ADD>(dst, &self.w[..self.k], &self.src[..self.k]);
    }
}

/// `x` `[C, h, w]` -> `[C, w, h]` (each plane transposed), planes in parallel.
fn transpose_planes(x: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut t = vec![0f32; x.len()];
    t.par_chunks_mut(h * w).zip(x.par_chunks(h * w)).for_each(|(t, x)| transpose(x, h, w, t));
    t
}

/// One output channel, one part: `out` `[oh, ow]` += the part's contribution, from `z`
/// `[9, w, h]` (this channel's tap products on transposed planes). `gt` and `g` are scratch
/// of `3 * h * ow`. Horizontal pass on columns (contiguous in `z`): `gt[ky]` `[ow, h]`;
/// transposed to `g[ky]` `[h, ow]`; vertical pass on rows into `out`.
#[inline(always)]
fn channel_forward<const ISA: u8>(z: &[f32], gt: &mut [f32], g: &mut [f32], l: &Level, ow: usize, out: &mut [f32]) {
    let (h, hw) = (l.h, l.h * l.w);
    let (tx, ty) = (&l.tx, &l.ty);
    for ky in 0..3 {
        for x in 0..ow {
            let mut t = Terms::new();
            for kx in 0..3 {
                let zt = &z[(ky * 3 + kx) * hw..][..hw];
                t.push(tx.w0[kx][x], &zt[tx.i0[kx][x] * h..][..h]);
                t.push(tx.w1[kx][x], &zt[tx.i1[kx][x] * h..][..h]);
            }
            t.write::<false>(&mut gt[(ky * ow + x) * h..][..h]);
        }
        transpose_strided::<ISA>(&gt[ky * ow * h..][..ow * h], ow, h, h, &mut g[ky * h * ow..][..h * ow]);
    }
    for (y, row) in out.chunks_mut(ow).enumerate() {
        let mut t = Terms::new();
        for ky in 0..3 {
            t.push(ty.w0[ky][y], &g[(ky * h + ty.i0[ky][y]) * ow..][..ow]);
            t.push(ty.w1[ky][y], &g[(ky * h + ty.i1[ky][y]) * ow..][..ow]);
        }
        t.write::<true>(row);
    }
}

/// [`channel_forward`] transposed: `dout` `[oh, ow]` -> `dz` `[9, w, h]` (overwritten).
#[inline(always)]
fn channel_backward<const ISA: u8>(dout: &[f32], g: &mut [f32], gt: &mut [f32], l: &Level, ow: usize, dz: &mut [f32]) {
    let (h, hw) = (l.h, l.h * l.w);
    let (tx, ty) = (&l.tx, &l.ty);
    g.fill(0.0);
    for (y, row) in dout.chunks(ow).enumerate() {
        for ky in 0..3 {
            let (w0, w1) = (ty.w0[ky][y], ty.w1[ky][y]);
            if w0 != 0.0 {
                axpy(&mut g[(ky * h + ty.i0[ky][y]) * ow..][..ow], w0, row);
            }
            if w1 != 0.0 {
                axpy(&mut g[(ky * h + ty.i1[ky][y]) * ow..][..ow], w1, row);
            }
        }
    }
    dz.fill(0.0);
    for ky in 0..3 {
        transpose_strided::<ISA>(&g[ky * h * ow..][..h * ow], h, ow, ow, &mut gt[ky * ow * h..][..ow * h]);
        for x in 0..ow {
            let col = &gt[(ky * ow + x) * h..][..h];
            for kx in 0..3 {
                let dzt = &mut dz[(ky * 3 + kx) * hw..][..hw];
                let (w0, w1) = (tx.w0[kx][x], tx.w1[kx][x]);
                if w0 != 0.0 {
                    axpy(&mut dzt[tx.i0[kx][x] * h..][..h], w0, col);
                }
                if w1 != 0.0 {
                    axpy(&mut dzt[tx.i1[kx][x] * h..][..h], w1, col);
                }
            }
        }
    }
}

avx2_variant!(channel_forward_avx2 => channel_forward::<AVX2>(
    z: &[f32], gt: &mut [f32], g: &mut [f32], l: &Level, ow: usize, out: &mut [f32]
));
avx2_variant!(channel_backward_avx2 => channel_backward::<AVX2>(
    dout: &[f32], g: &mut [f32], gt: &mut [f32], l: &Level, ow: usize, dz: &mut [f32]
));

/// Forward: `parts[i]` `[N, Cin_i, h_i, w_i]`, `weight` `[Cout, Σ Cin_i, 3, 3]` ->
/// `[N, Cout, oh, ow]`.
pub fn forward(parts: &[&[f32]], weight: &[f32], s: &ResizeConvShape) -> Vec<f32> {
    let levels = Level::all(s);
    let (ohw, rows, cin) = (s.oh * s.ow, 9 * s.cout, s.cin());
    let lhs: Vec<Vec<f32>> = levels.iter().map(|l| lhs_of(weight, s.cout, cin, l)).collect();
    let mut z: Vec<Vec<f32>> = levels.iter().map(|l| vec![0f32; rows * l.hw()]).collect();
    let scratch = levels.iter().map(|l| 3 * l.h * s.ow).max().unwrap_or(0);
    let simd = super::has_avx2_fma();
    let mut out = vec![0f32; s.n * s.cout * ohw];
    for (n, on) in out.chunks_mut(s.cout * ohw).enumerate() {
        for (((l, zl), wl), xl) in levels.iter().zip(&mut z).zip(&lhs).zip(parts) {
            let hw = l.hw();
            let xt = transpose_planes(&xl[n * l.cin * hw..(n + 1) * l.cin * hw], l.h, l.w);
            // SAFETY: Z is (Cout*9) x hw, W (Cout*9) x Cin, Xᵗ Cin x hw, all row-major.
            unsafe {
                matmul(rows, hw, l.cin, zl.as_mut_ptr(), hw, false, wl.as_ptr(), l.cin, false, xt.as_ptr(), hw, false)
            };
        }
        on.par_chunks_mut(ohw).enumerate().for_each(|(co, o)| {
            let (mut gt, mut g) = (vec![0f32; scratch], vec![0f32; scratch]);
            for (l, zl) in levels.iter().zip(&z) {
                let zc = &zl[co * 9 * l.hw()..(co + 1) * 9 * l.hw()];
                let m = 3 * l.h * s.ow;
                #[cfg(target_arch = "x86_64")]
                if simd {
                    // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                    unsafe { channel_forward_avx2(zc, &mut gt[..m], &mut g[..m], l, s.ow, o) };
                    continue;
                }
                let _ = simd;
                channel_forward::<PORTABLE>(zc, &mut gt[..m], &mut g[..m], l, s.ow, o);
            }
        });
    }
    out
}

/// Backward: the gradient of each part (where `want[i]`) and of the weight.
pub fn backward(
    parts: &[&[f32]],
    weight: &[f32],
    grad: &[f32],
    s: &ResizeConvShape,
    want: &[bool],
) -> (Vec<Option<Vec<f32>>>, Vec<f32>) {
    let levels = Level::all(s);
    let (ohw, rows, cin) = (s.oh * s.ow, 9 * s.cout, s.cin());
    let simd = super::has_avx2_fma();
    let mut dw = vec![0f32; s.cout * cin * 9];
    let mut dx = Vec::new();
    for ((l, xl), &wanted) in levels.iter().zip(parts).zip(want) {
        let hw = l.hw();
        let lhs = lhs_of(weight, s.cout, cin, l);
        let mut dz = vec![0f32; rows * hw];
        let mut dlhs = vec![0f32; rows * l.cin];
        let mut dxl = wanted.then(|| vec![0f32; s.n * l.cin * hw]);
        let mut dxt = if wanted { vec![0f32; l.cin * hw] } else { Vec::new() };
        for n in 0..s.n {
            let gn = &grad[n * s.cout * ohw..(n + 1) * s.cout * ohw];
            dz.par_chunks_mut(9 * hw).zip(gn.par_chunks(ohw)).for_each(|(dzc, go)| {
                let m = 3 * l.h * s.ow;
                let (mut g, mut gt) = (vec![0f32; m], vec![0f32; m]);
                #[cfg(target_arch = "x86_64")]
                if simd {
                    // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                    unsafe { channel_backward_avx2(go, &mut g, &mut gt, l, s.ow, dzc) };
                    return;
                }
                let _ = simd;
                channel_backward::<PORTABLE>(go, &mut g, &mut gt, l, s.ow, dzc);
            });
            let xt = transpose_planes(&xl[n * l.cin * hw..(n + 1) * l.cin * hw], l.h, l.w);
            // dW (Cout*9 x Cin) += dZ (Cout*9 x hw) · Xᵗᵀ (hw x Cin).
            // SAFETY: extents as stated; the transposed operand reads Xᵗ's rows as columns.
            unsafe {
                matmul(rows, l.cin, hw, dlhs.as_mut_ptr(), l.cin, true, dz.as_ptr(), hw, false, xt.as_ptr(), hw, true)
            };
            if let Some(dxl) = dxl.as_mut() {
                // dXᵗ (Cin x hw) = Wᵀ (Cin x Cout*9) · dZ (Cout*9 x hw).
                // SAFETY: dxt is Cin x hw.
                unsafe {
                    matmul(
                        l.cin,
                        hw,
                        rows,
                        dxt.as_mut_ptr(),
                        hw,
                        false,
                        lhs.as_ptr(),
                        l.cin,
                        true,
                        dz.as_ptr(),
                        hw,
                        false,
                    )
                };
                dxl[n * l.cin * hw..(n + 1) * l.cin * hw]
                    .par_chunks_mut(hw)
                    .zip(dxt.par_chunks(hw))
                    .for_each(|(d, t)| transpose(t, l.w, l.h, d));
            }
        }
        // Back to the weight's layout: each output channel's `[9, Cin]` block transposed.
        for (co, src) in dlhs.chunks(9 * l.cin).enumerate() {
            transpose(src, 9, l.cin, &mut dw[(co * cin + l.offset) * 9..][..l.cin * 9]);
        }
        dx.push(dxl);
    }
    (dx, dw)
}

/// The resized convolution as a backend operation, one method per number of parts (the
/// extension macro takes tensors one by one): `a, b, ..` `[N, Cin_i, h_i, w_i]`, `weight`
/// `[Cout, Σ Cin_i, 3, 3]` -> `[N, Cout, height, width]`.
#[backend_extension(Flex, Autodiff)]
pub trait ResizeConvBackend: burn::backend::Backend {
    fn resize_conv3x3_1(
        a: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        height: usize,
        width: usize,
    ) -> FloatTensor<Self>;
    fn resize_conv3x3_2(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        height: usize,
        width: usize,
    ) -> FloatTensor<Self>;
    fn resize_conv3x3_3(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        c: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        height: usize,
        width: usize,
    ) -> FloatTensor<Self>;
    fn resize_conv3x3_4(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        c: FloatTensor<Self>,
        d: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        height: usize,
        width: usize,
    ) -> FloatTensor<Self>;
}

/// The most parts one operation takes (DCMNet's four levels).
pub const MAX_PARTS: usize = 4;

fn shape_of(parts: &[&FlexTensor], w: &FlexTensor, oh: usize, ow: usize) -> ResizeConvShape {
    let wd = dims(w);
    let n = dims(parts[0])[0];
    let parts: Vec<(usize, usize, usize)> = parts
        .iter()
        .map(|p| {
            let d = dims(p);
            assert_eq!(d[0], n, "resize_conv: parts differ in batch size");
            (d[1], d[2], d[3])
        })
        .collect();
    let s = ResizeConvShape { n, parts, cout: wd[0], oh, ow };
    assert_eq!(s.cin(), wd[1], "resize_conv: parts have {} channels, weight {wd:?}", s.cin());
    assert_eq!((wd[2], wd[3]), (3, 3), "resize_conv: 3x3 kernels only");
    s
}

fn flex_forward(parts: &[&FlexTensor], w: &FlexTensor, oh: usize, ow: usize) -> FlexTensor {
    let s = shape_of(parts, w, oh, ow);
    let data: Vec<_> = parts.iter().map(|p| flex_to_vec(p)).collect();
    let views: Vec<&[f32]> = data.iter().map(|d| d.as_ref()).collect();
    flex_from_vec(forward(&views, &flex_to_vec(w), &s), vec![s.n, s.cout, oh, ow])
}

impl ResizeConvBackend for Flex {
    fn resize_conv3x3_1(a: FlexTensor, weight: FlexTensor, height: usize, width: usize) -> FlexTensor {
        flex_forward(&[&a], &weight, height, width)
    }
    fn resize_conv3x3_2(a: FlexTensor, b: FlexTensor, weight: FlexTensor, height: usize, width: usize) -> FlexTensor {
        flex_forward(&[&a, &b], &weight, height, width)
    }
    fn resize_conv3x3_3(
        a: FlexTensor,
        b: FlexTensor,
        c: FlexTensor,
        weight: FlexTensor,
        height: usize,
        width: usize,
    ) -> FlexTensor {
        flex_forward(&[&a, &b, &c], &weight, height, width)
    }
    fn resize_conv3x3_4(
        a: FlexTensor,
        b: FlexTensor,
        c: FlexTensor,
        d: FlexTensor,
        weight: FlexTensor,
        height: usize,
        width: usize,
    ) -> FlexTensor {
        flex_forward(&[&a, &b, &c, &d], &weight, height, width)
    }
}

/// Backward of an operation on `N - 1` parts (parents: the parts, then the weight).
#[derive(Debug)]
struct ResizeConvBackward<const N: usize>;

impl<const N: usize> Backward<Flex, N> for ResizeConvBackward<N> {
    type State = (Vec<FlexTensor>, FlexTensor);

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let (parts, w) = ops.state;
        let gd = dims(&grad);
        let refs: Vec<&FlexTensor> = parts.iter().collect();
        let s = shape_of(&refs, &w, gd[2], gd[3]);
        let data: Vec<_> = parts.iter().map(flex_to_vec).collect();
        let views: Vec<&[f32]> = data.iter().map(|d| d.as_ref()).collect();
        let want: Vec<bool> = ops.parents[..N - 1].iter().map(Option::is_some).collect();
        let (dx, dw) = backward(&views, &flex_to_vec(&w), &flex_to_vec(&grad), &s, &want);
        for ((node, dx), &(c, h, wd)) in ops.parents[..N - 1].iter().zip(dx).zip(&s.parts) {
            if let (Some(node), Some(dx)) = (node, dx) {
                grads.register::<Flex>(node.id, flex_from_vec(dx, vec![s.n, c, h, wd]));
            }
        }
        if let Some(node) = &ops.parents[N - 1] {
            grads.register::<Flex>(node.id, flex_from_vec(dw, vec![s.cout, s.cin(), 3, 3]));
        }
    }
}

fn tracked<const N: usize, C: CheckpointStrategy>(
    parts: Vec<FloatTensor<Autodiff<Flex, C>>>,
    weight: FloatTensor<Autodiff<Flex, C>>,
    height: usize,
    width: usize,
) -> FloatTensor<Autodiff<Flex, C>> {
    let nodes = std::array::from_fn(|i| if i + 1 < N { parts[i].node() } else { weight.node() });
    let forward = |parts: &[FloatTensor<Autodiff<Flex, C>>], weight: &FloatTensor<Autodiff<Flex, C>>| {
        flex_forward(&parts.iter().map(|p| p.primitive()).collect::<Vec<_>>(), weight.primitive(), height, width)
    };
    match ResizeConvBackward::<N>.prepare::<C>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let out = forward(&parts, &weight);
            let state = (parts.into_iter().map(|p| p.into_primitive()).collect(), weight.into_primitive());
            prep.finish(state, out)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(&parts, &weight)),
    }
}

impl<C: CheckpointStrategy> ResizeConvBackend for Autodiff<Flex, C> {
    fn resize_conv3x3_1(
        a: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        height: usize,
        width: usize,
    ) -> FloatTensor<Self> {
        tracked::<2, C>(vec![a], weight, height, width)
    }
    fn resize_conv3x3_2(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        height: usize,
        width: usize,
    ) -> FloatTensor<Self> {
        tracked::<3, C>(vec![a, b], weight, height, width)
    }
    fn resize_conv3x3_3(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        c: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        height: usize,
        width: usize,
    ) -> FloatTensor<Self> {
        tracked::<4, C>(vec![a, b, c], weight, height, width)
    }
    fn resize_conv3x3_4(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        c: FloatTensor<Self>,
        d: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        height: usize,
        width: usize,
    ) -> FloatTensor<Self> {
        tracked::<5, C>(vec![a, b, c, d], weight, height, width)
    }
}

/// `conv3x3(cat(resize(parts[i], h, w)), weight)` with zero padding 1 and no bias: `parts`
/// `[N, C_i, *, *]`, `weight` `[Cout, Σ C_i, 3, 3]` -> `[N, Cout, h, w]`. On Flex (up to
/// [`MAX_PARTS`] parts) one source-resolution kernel; elsewhere the same composition as
/// [`reference()`] with the device's resize ([`super::resize::resize`]: burn-cubecl's bilinear
/// interpolation has no backward).
pub fn conv3x3_of_resized(parts: &[Tensor<4>], weight: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    assert!(!parts.is_empty(), "conv3x3_of_resized: no input");
    if !(kernel_runs(&weight.device()) && parts.len() <= MAX_PARTS) {
        return composed(parts, weight, h, w, super::resize::resize);
    }
    let mut p = parts.iter().map(|p| p.clone().into_dispatch());
    let mut next = || p.next().expect("counted");
    let weight = weight.into_dispatch();
    type D = Dispatch;
    Tensor::from_dispatch(match parts.len() {
        1 => <D as ResizeConvBackend>::resize_conv3x3_1(next(), weight, h, w),
        2 => <D as ResizeConvBackend>::resize_conv3x3_2(next(), next(), weight, h, w),
        3 => <D as ResizeConvBackend>::resize_conv3x3_3(next(), next(), next(), weight, h, w),
        _ => <D as ResizeConvBackend>::resize_conv3x3_4(next(), next(), next(), next(), weight, h, w),
    })
}

/// The composed reference: burn's bilinear interpolation, concatenation and convolution.
pub fn reference(parts: &[Tensor<4>], weight: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    composed(parts, weight, h, w, super::resize::reference)
}

/// `resize` of each part, concatenation, convolution.
fn composed(
    parts: &[Tensor<4>],
    weight: Tensor<4>,
    h: usize,
    w: usize,
    resize: fn(Tensor<4>, usize, usize) -> Tensor<4>,
) -> Tensor<4> {
    let resized = parts
        .iter()
        .map(|p| {
            let [_, _, ph, pw] = p.dims();
            if (ph, pw) == (h, w) { p.clone() } else { resize(p.clone(), h, w) }
        })
        .collect();
    conv2d(Tensor::cat(resized, 1), weight, None, ConvOptions::new([1, 1], [1, 1], [1, 1], 1))
}
