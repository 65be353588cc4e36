//! (Shifted-)window multi-head self-attention on token maps in image layout, forward and
//! backward: the Swin block's `window_partition` -> W-MSA/SW-MSA core -> `window_reverse`
//! (and the cyclic shifts around it) as one kernel.
//!
//! Input: the qkv projection of every token, `[B, H, W, 3C]` with `H`, `W` multiples of the
//! window `w` (the caller pads first) and channels ordered `(3, heads, head_dim)` as the
//! official `qkv(x).reshape(B_, N, 3, heads, C // heads)`. Window token `t = (ty, tx)` of
//! window `(wy, wx)` is the image token `((wy*w + ty + s) mod H, (wx*w + tx + s) mod W)` for
//! shift `s` (the official `torch.roll(x, (-s, -s))` before partitioning, `+s` after), so no
//! copy of the map is ever partitioned, rolled or reversed. Per window and head:
//! `S = (q * head_dim^-0.5) kᵀ + bias[head] (+ mask[window])`, `P = softmax(S)`, `O = P v`,
//! written back at the tokens' own positions: output `[B, H, W, C]` (heads concatenated), the
//! input of the `proj` layer. `P` is kept for the backward pass:
//! `dV = Pᵀ dO`, `dP = dO vᵀ`, `dS = P ⊙ (dP - rowsum(P ⊙ dP))`, `dq = scale · dS k`,
//! `dk = dSᵀ (scale · q)`, `dbias[head] = Σ_windows dS`; the mask is a constant.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use burn::tensor::activation::softmax;
use rayon::prelude::*;

use super::{
    AVX2, AVX512, PORTABLE, SendPtr, dims, flex_from_vec, flex_to_vec, kernel_runs, sum_rows, transpose_strided,
};

/// Shapes of one attention: token map `[b, h, w, 3 * heads * head_dim]`, window `window`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttnShape {
    pub b: usize,
    pub h: usize,
    pub w: usize,
    pub heads: usize,
    pub head_dim: usize,
    pub window: usize,
    pub shift: usize,
}

impl AttnShape {
    fn c(&self) -> usize {
        self.heads * self.head_dim
    }
    /// Tokens per window.
    fn n(&self) -> usize {
        self.window * self.window
    }
    fn windows_per_image(&self) -> usize {
        (self.h / self.window) * (self.w / self.window)
    }
    fn check(&self) {
        assert!(
            self.window > 0 && self.h.is_multiple_of(self.window) && self.w.is_multiple_of(self.window),
            "window attention: {}x{} map is not a whole number of {} windows",
            self.h,
            self.w,
            self.window
        );
    }
    /// Image token index (`(b, y, x)` flattened) of token `t` of window `win` (over all images).
    #[inline(always)]
    fn token(&self, win: usize, t: usize) -> usize {
        let per = self.windows_per_image();
        let (b, wi) = (win / per, win % per);
        let nw = self.w / self.window;
        let (wy, wx) = (wi / nw, wi % nw);
        let y = (wy * self.window + t / self.window + self.shift) % self.h;
        let x = (wx * self.window + t % self.window + self.shift) % self.w;
        (b * self.h + y) * self.w + x
    }
}

/// Window `win`'s token rows of `src` (`width` floats per token) gathered into `dst`
/// `[N, width]`, and the tokens' indices.
#[inline(always)]
fn gather(src: &[f32], width: usize, s: &AttnShape, win: usize, dst: &mut [f32], tokens: &mut [usize]) {
    for (t, tok) in tokens.iter_mut().enumerate() {
        *tok = s.token(win, t);
        dst[t * width..(t + 1) * width].copy_from_slice(&src[*tok * width..(*tok + 1) * width]);
    }
}

/// `a[0] ∘ a[1] ∘ ... ∘ a[N-1]` for an associative `f` (max, +), over eight lanes and then a
/// tree: a serial fold is a chain of `N` dependent operations (for a row of 16 scores, longer
/// than the products that computed them), this one `N / 8 + 3` independent ones per lane.
#[inline(always)]
fn reduce<const N: usize>(a: &[f32; N], init: f32, f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut l = [init; 8];
    for (j, &v) in a.iter().enumerate() {
        l[j % 8] = f(l[j % 8], v);
    }
    let l = [f(l[0], l[4]), f(l[1], l[5]), f(l[2], l[6]), f(l[3], l[7])];
    f(f(l[0], l[2]), f(l[1], l[3]))
}

/// A row of `N` of a slice, as an array.
#[inline(always)]
fn row<const N: usize>(x: &[f32], i: usize) -> &[f32; N] {
    x[i * N..(i + 1) * N].try_into().expect("a row of N")
}

/// Window sizes the kernel is compiled for (tokens per window `N` is a constant there, so a
/// row of scores lives in registers).
pub const WINDOWS: [usize; 4] = [2, 4, 7, 8];

/// One window, all heads: the output rows of its tokens, and `probs` `[heads, N, N]` where
/// the backward will need them.
#[inline(always)]
fn window_forward<const N: usize, const ISA: u8>(
    qkv: &[f32],
    bias: &[f32],
    mask: Option<&[f32]>,
    s: &AttnShape,
    win: usize,
    mut probs: Option<&mut [f32]>,
    out: SendPtr,
) {
    let (hd, c) = (s.head_dim, s.c());
    let scale = (hd as f32).powf(-0.5);
    let mut tokens = [0usize; N];
    let mut rows = vec![0f32; N * 3 * c];
    gather(qkv, 3 * c, s, win, &mut rows, &mut tokens);
    let mut kt = vec![[0f32; N]; hd];
    let mut o = vec![0f32; N * c];
    for head in 0..s.heads {
        // Kᵀ [hd, N]: the head's key columns of the window's rows.
        transpose_strided::<ISA>(&rows[c + head * hd..], N, hd, 3 * c, kt.as_flattened_mut());
        for i in 0..N {
            let mut acc = [0f32; N];
            acc.copy_from_slice(&bias[(head * N + i) * N..][..N]);
            if let Some(m) = mask {
                for (a, v) in acc.iter_mut().zip(&m[i * N..(i + 1) * N]) {
                    *a += v;
                }
            }
            let qi = &rows[i * 3 * c + head * hd..][..hd];
            sum_rows::<ISA>(&mut acc, true, qi.iter().zip(&kt).map(|(&q, k)| (q * scale, &k[..])));
            let max = reduce(&acc, f32::NEG_INFINITY, |a, b| if a > b { a } else { b });
            for a in acc.iter_mut() {
                *a = super::math::exp_neg(*a - max);
            }
            let inv = 1.0 / reduce(&acc, 0.0, |a, b| a + b);
            for a in acc.iter_mut() {
                *a *= inv;
            }
            if let Some(p) = probs.as_deref_mut() {
                p[(head * N + i) * N..][..N].copy_from_slice(&acc);
            }
            // O_i = Σ_j P_ij v_j: the head's value rows are contiguous.
            let v = |j: usize| &rows[j * 3 * c + 2 * c + head * hd..][..hd];
            sum_rows::<ISA>(&mut o[i * c + head * hd..][..hd], false, acc.iter().enumerate().map(|(j, &p)| (p, v(j))));
        }
    }
    for (t, &tok) in tokens.iter().enumerate() {
        // SAFETY: every token row belongs to exactly one window.
        let dst = unsafe { std::slice::from_raw_parts_mut(out.get().add(tok * c), c) };
        dst.copy_from_slice(&o[t * c..(t + 1) * c]);
    }
}

/// The backward of one window: writes its tokens' rows of `dqkv`, adds its `dS` to `dbias`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn window_backward<const N: usize, const ISA: u8>(
    qkv: &[f32],
    probs: &[f32],
    dout: &[f32],
    s: &AttnShape,
    win: usize,
    dqkv: SendPtr,
    dbias: &mut [f32],
) {
    let (hd, c) = (s.head_dim, s.c());
    let scale = (hd as f32).powf(-0.5);
    let mut tokens = [0usize; N];
    let mut rows = vec![0f32; N * 3 * c];
    let mut dy = vec![0f32; N * c];
    gather(qkv, 3 * c, s, win, &mut rows, &mut tokens);
    gather(dout, c, s, win, &mut dy, &mut tokens);
    let mut drows = vec![0f32; N * 3 * c];
    let mut vt = vec![[0f32; N]; hd];
    let mut ds = vec![[0f32; N]; N];
    let mut ds_t = vec![[0f32; N]; N];
    for head in 0..s.heads {
        let (qo, ko, vo) = (head * hd, c + head * hd, 2 * c + head * hd);
        for t in 0..N {
            for (d, v) in vt.iter_mut().enumerate() {
                v[t] = rows[t * 3 * c + vo + d];
            }
        }
        let p = &probs[head * N * N..(head + 1) * N * N];
        for (i, dsi) in ds.iter_mut().enumerate() {
            let pi = &p[i * N..(i + 1) * N];
            let dyi = &dy[i * c + head * hd..][..hd];
            // dP_i = dO_i vᵀ; dS_i = P_i ⊙ (dP_i - P_i · dP_i).
            let mut acc = [0f32; N];
            sum_rows::<ISA>(&mut acc, false, dyi.iter().zip(&vt).map(|(&g, v)| (g, &v[..])));
            let mut prod = [0f32; N];
            for ((o, a), b) in prod.iter_mut().zip(pi).zip(&acc) {
                *o = a * b;
            }
            let dot = reduce(&prod, 0.0, |a, b| a + b);
            for j in 0..N {
                dsi[j] = pi[j] * (acc[j] - dot);
                ds_t[j][i] = dsi[j];
            }
        }
        for d in 0..hd {
            // dVᵀ[d] = Σ_i dO_i[d] P_i;  dKᵀ[d] = scale Σ_i q_i[d] dS_i;  dQᵀ[d] = scale Σ_j k_j[d] dSᵀ_j.
            let (mut av, mut ak, mut aq) = ([0f32; N], [0f32; N], [0f32; N]);
            let (g, q, k) = (
                |i: usize| dy[i * c + head * hd + d],
                |i: usize| rows[i * 3 * c + qo + d],
                |i: usize| rows[i * 3 * c + ko + d],
            );
            sum_rows::<ISA>(&mut av, false, (0..N).map(|i| (g(i), &row::<N>(p, i)[..])));
            sum_rows::<ISA>(&mut ak, false, ds.iter().enumerate().map(|(i, dsi)| (q(i), &dsi[..])));
            sum_rows::<ISA>(&mut aq, false, ds_t.iter().enumerate().map(|(i, dsti)| (k(i), &dsti[..])));
            for j in 0..N {
                drows[j * 3 * c + vo + d] = av[j];
                drows[j * 3 * c + ko + d] = ak[j] * scale;
                drows[j * 3 * c + qo + d] = aq[j] * scale;
            }
        }
        for (i, dsi) in ds.iter().enumerate() {
            for (b, v) in dbias[(head * N + i) * N..][..N].iter_mut().zip(dsi) {
                *b += v;
            }
        }
    }
    for (t, &tok) in tokens.iter().enumerate() {
        // SAFETY: every token row belongs to exactly one window.
        let dst = unsafe { std::slice::from_raw_parts_mut(dqkv.get().add(tok * 3 * c), 3 * c) };
        dst.copy_from_slice(&drows[t * 3 * c..(t + 1) * 3 * c]);
    }
}

// The AVX2 and AVX-512 copies use the explicit 8- and 16-wide rows (`ISA`).
avx2_variant!(window_forward_avx2<const N: usize> => window_forward::<N, AVX2>(
    qkv: &[f32], bias: &[f32], mask: Option<&[f32]>, s: &AttnShape, win: usize, probs: Option<&mut [f32]>, out: SendPtr
));
avx2_variant!(window_backward_avx2<const N: usize> => window_backward::<N, AVX2>(
    qkv: &[f32], probs: &[f32], dout: &[f32], s: &AttnShape, win: usize, dqkv: SendPtr, dbias: &mut [f32]
));
avx512_variant!(window_forward_avx512<const N: usize> => window_forward::<N, AVX512>(
    qkv: &[f32], bias: &[f32], mask: Option<&[f32]>, s: &AttnShape, win: usize, probs: Option<&mut [f32]>, out: SendPtr
));
avx512_variant!(window_backward_avx512<const N: usize> => window_backward::<N, AVX512>(
    qkv: &[f32], probs: &[f32], dout: &[f32], s: &AttnShape, win: usize, dqkv: SendPtr, dbias: &mut [f32]
));

type ForwardFn = fn(&[f32], &[f32], Option<&[f32]>, &AttnShape, usize, Option<&mut [f32]>, SendPtr);
type BackwardFn = fn(&[f32], &[f32], &[f32], &AttnShape, usize, SendPtr, &mut [f32]);

/// The compiled forward and backward for `N` tokens per window, for the best instruction set
/// the CPU has.
fn kernels<const N: usize>() -> (ForwardFn, BackwardFn) {
    #[cfg(target_arch = "x86_64")]
    if super::has_avx512() {
        // SAFETY (both): the CPU supports AVX-512 F and VL, AVX2 and FMA (checked just above).
        return (
            |q, b, m, s, w, p, o| unsafe { window_forward_avx512::<N>(q, b, m, s, w, p, o) },
            |q, p, g, s, w, d, b| unsafe { window_backward_avx512::<N>(q, p, g, s, w, d, b) },
        );
    }
    #[cfg(target_arch = "x86_64")]
    if super::has_avx2_fma() {
        // SAFETY (both): the CPU supports AVX2 and FMA (checked just above).
        return (
            |q, b, m, s, w, p, o| unsafe { window_forward_avx2::<N>(q, b, m, s, w, p, o) },
            |q, p, g, s, w, d, b| unsafe { window_backward_avx2::<N>(q, p, g, s, w, d, b) },
        );
    }
    (window_forward::<N, PORTABLE>, window_backward::<N, PORTABLE>)
}

fn kernels_for(s: &AttnShape) -> (ForwardFn, BackwardFn) {
    match s.window {
        2 => kernels::<4>(),
        4 => kernels::<16>(),
        7 => kernels::<49>(),
        8 => kernels::<64>(),
        w => panic!("window attention: window {w} is not compiled (supported: {WINDOWS:?})"),
    }
}

/// Forward: `qkv` `[B, H, W, 3C]`, `bias` `[heads, N, N]`, `mask` `[nW, N, N]` (per image's
/// windows, shifted blocks) -> (`out` `[B, H, W, C]`, `probs` `[B * nW, heads, N, N]` where
/// `keep_probs`: the backward's input, not written in inference).
pub fn forward(
    qkv: &[f32],
    bias: &[f32],
    mask: Option<&[f32]>,
    s: &AttnShape,
    keep_probs: bool,
) -> (Vec<f32>, Option<Vec<f32>>) {
    s.check();
    let (n, c) = (s.n(), s.c());
    let windows = s.b * s.windows_per_image();
    assert_eq!(qkv.len(), s.b * s.h * s.w * 3 * c, "window attention: qkv size");
    assert_eq!(bias.len(), s.heads * n * n, "window attention: bias size");
    if let Some(m) = mask {
        assert_eq!(m.len(), s.windows_per_image() * n * n, "window attention: mask size");
    }
    let mut out = vec![0f32; s.b * s.h * s.w * c];
    let ptr = SendPtr(out.as_mut_ptr());
    let (kernel, _) = kernels_for(s);
    let m = |win: usize| mask.map(|m| &m[(win % s.windows_per_image()) * n * n..][..n * n]);
    if !keep_probs {
        (0..windows).into_par_iter().for_each(|win| kernel(qkv, bias, m(win), s, win, None, ptr));
        return (out, None);
    }
    let mut probs = vec![0f32; windows * s.heads * n * n];
    probs
        .par_chunks_mut(s.heads * n * n)
        .enumerate()
        .for_each(|(win, p)| kernel(qkv, bias, m(win), s, win, Some(p), ptr));
    (out, Some(probs))
}

/// Backward: (`dqkv` `[B, H, W, 3C]`, `dbias` `[heads, N, N]`) given `dout` `[B, H, W, C]`.
pub fn backward(qkv: &[f32], probs: &[f32], dout: &[f32], s: &AttnShape) -> (Vec<f32>, Vec<f32>) {
    s.check();
    let (n, c) = (s.n(), s.c());
    let windows = s.b * s.windows_per_image();
    let mut dqkv = vec![0f32; s.b * s.h * s.w * 3 * c];
    let ptr = SendPtr(dqkv.as_mut_ptr());
    let (_, kernel) = kernels_for(s);
    let bias_len = s.heads * n * n;
    // Partial bias gradients over fixed runs of windows, summed in order: the result does not
    // depend on how rayon schedules the work (training runs are reproducible).
    const RUN: usize = 32;
    let partials: Vec<Vec<f32>> = (0..windows.div_ceil(RUN))
        .into_par_iter()
        .map(|r| {
            let mut acc = vec![0f32; bias_len];
            for win in r * RUN..((r + 1) * RUN).min(windows) {
                kernel(qkv, &probs[win * bias_len..][..bias_len], dout, s, win, ptr, &mut acc);
            }
            acc
        })
        .collect();
    let mut dbias = vec![0f32; bias_len];
    for p in &partials {
        dbias.iter_mut().zip(p).for_each(|(x, y)| *x += y);
    }
    (dqkv, dbias)
}

/// The attention as a backend operation (`mask` is a constant: no gradient flows to it).
#[backend_extension(Flex, Autodiff)]
pub trait WindowAttentionBackend: burn::backend::Backend {
    /// `qkv` `[B, H, W, 3C]`, `bias` `[heads, N, N]` -> `[B, H, W, C]`; non-shifted windows.
    fn window_attention(qkv: FloatTensor<Self>, bias: FloatTensor<Self>, heads: usize) -> FloatTensor<Self>;
    /// The same for windows shifted by `shift`, with `mask` `[nW, N, N]`.
    fn shifted_window_attention(
        qkv: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        mask: FloatTensor<Self>,
        heads: usize,
        shift: usize,
    ) -> FloatTensor<Self>;
}

fn shape_of(qkv: &FlexTensor, bias: &FlexTensor, heads: usize, shift: usize) -> AttnShape {
    let (d, bd) = (dims(qkv), dims(bias));
    assert_eq!(d[3] % (3 * heads), 0, "window attention: {} channels do not split into 3 x {heads} heads", d[3]);
    let window = (bd[1] as f64).sqrt().round() as usize;
    assert_eq!(window * window, bd[1], "window attention: bias {bd:?} is not over a square window");
    AttnShape { b: d[0], h: d[1], w: d[2], heads, head_dim: d[3] / (3 * heads), window, shift }
}

fn flex_forward(
    qkv: &FlexTensor,
    bias: &FlexTensor,
    mask: Option<&FlexTensor>,
    heads: usize,
    shift: usize,
    keep_probs: bool,
) -> (FlexTensor, Option<FlexTensor>, AttnShape) {
    let s = shape_of(qkv, bias, heads, shift);
    let m = mask.map(flex_to_vec);
    let (out, probs) = forward(&flex_to_vec(qkv), &flex_to_vec(bias), m.as_deref(), &s, keep_probs);
    let windows = s.b * s.windows_per_image();
    let probs = probs.map(|p| flex_from_vec(p, vec![windows, s.heads, s.n(), s.n()]));
    (flex_from_vec(out, vec![s.b, s.h, s.w, s.c()]), probs, s)
}

impl WindowAttentionBackend for Flex {
    fn window_attention(qkv: FlexTensor, bias: FlexTensor, heads: usize) -> FlexTensor {
        flex_forward(&qkv, &bias, None, heads, 0, false).0
    }
    fn shifted_window_attention(
        qkv: FlexTensor,
        bias: FlexTensor,
        mask: FlexTensor,
        heads: usize,
        shift: usize,
    ) -> FlexTensor {
        flex_forward(&qkv, &bias, Some(&mask), heads, shift, false).0
    }
}

#[derive(Debug)]
struct AttnBackward;

impl Backward<Flex, 2> for AttnBackward {
    /// `qkv`, the probabilities and the shape.
    type State = (FlexTensor, FlexTensor, AttnShape);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_qkv, node_bias] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (qkv, probs, s) = ops.state;
        let (dqkv, dbias) = backward(&flex_to_vec(&qkv), &flex_to_vec(&probs), &flex_to_vec(&grad), &s);
        if let Some(node) = node_qkv {
            grads.register::<Flex>(node.id, flex_from_vec(dqkv, vec![s.b, s.h, s.w, 3 * s.c()]));
        }
        if let Some(node) = node_bias {
            grads.register::<Flex>(node.id, flex_from_vec(dbias, vec![s.heads, s.n(), s.n()]));
        }
    }
}

fn tracked<C: CheckpointStrategy>(
    qkv: FloatTensor<Autodiff<Flex, C>>,
    bias: FloatTensor<Autodiff<Flex, C>>,
    mask: Option<&FlexTensor>,
    heads: usize,
    shift: usize,
) -> FloatTensor<Autodiff<Flex, C>> {
    match AttnBackward.prepare::<C>([qkv.node(), bias.node()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let (out, probs, s) = flex_forward(qkv.primitive(), bias.primitive(), mask, heads, shift, true);
            let probs = probs.expect("kept for the backward");
            prep.finish((qkv.into_primitive(), probs, s), out)
        }
        OpsKind::UnTracked(prep) => {
            prep.finish(flex_forward(qkv.primitive(), bias.primitive(), mask, heads, shift, false).0)
        }
    }
}

impl<C: CheckpointStrategy> WindowAttentionBackend for Autodiff<Flex, C> {
    fn window_attention(qkv: FloatTensor<Self>, bias: FloatTensor<Self>, heads: usize) -> FloatTensor<Self> {
        tracked::<C>(qkv, bias, None, heads, 0)
    }
    fn shifted_window_attention(
        qkv: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        mask: FloatTensor<Self>,
        heads: usize,
        shift: usize,
    ) -> FloatTensor<Self> {
        tracked::<C>(qkv, bias, Some(mask.primitive()), heads, shift)
    }
}

/// Window attention of `qkv` `[B, H, W, 3C]` (see the module documentation) with `bias`
/// `[heads, N, N]`, and for shifted windows `(mask [nW, N, N], shift)` -> `[B, H, W, C]`: the
/// kernel on Flex for the compiled window sizes, [`reference()`] elsewhere.
pub fn window_attention(
    qkv: Tensor<4>,
    bias: Tensor<3>,
    shifted: Option<(Tensor<3>, usize)>,
    heads: usize,
) -> Tensor<4> {
    let window = (bias.dims()[1] as f64).sqrt().round() as usize;
    if !(kernel_runs(&qkv.device()) && WINDOWS.contains(&window)) {
        return reference(qkv, bias, shifted, heads);
    }
    let out = match shifted {
        None => {
            <Dispatch as WindowAttentionBackend>::window_attention(qkv.into_dispatch(), bias.into_dispatch(), heads)
        }
        Some((mask, shift)) => <Dispatch as WindowAttentionBackend>::shifted_window_attention(
            qkv.into_dispatch(),
            bias.into_dispatch(),
            mask.into_dispatch(),
            heads,
            shift,
        ),
    };
    Tensor::from_dispatch(out)
}

/// The official composition of burn ops (the kernel's reference and its path elsewhere):
/// `torch.roll` by `-shift`, `window_partition`, `S = (q * head_dim^-0.5) kᵀ + bias (+ mask)`,
/// softmax, `P v`, `window_reverse`, roll back. The qkv and output projections are per token,
/// so they commute with the shift and the partition and stay outside.
pub fn reference(qkv: Tensor<4>, bias: Tensor<3>, shifted: Option<(Tensor<3>, usize)>, heads: usize) -> Tensor<4> {
    let [b, hp, wp, c3] = qkv.dims();
    let n = bias.dims()[1];
    let win = (n as f64).sqrt().round() as usize;
    let (c, hd) = (c3 / 3, c3 / (3 * heads));
    let roll = |x: Tensor<4>, by: i64| x.roll(&[by, by], &[1, 2]);
    let (mask, shift) = match shifted {
        Some((mask, shift)) => (Some(mask), shift as i64),
        None => (None, 0),
    };
    let windows = window_partition(if shift > 0 { roll(qkv, -shift) } else { qkv }, win); // [B_, N, 3C]
    let bw = windows.dims()[0];
    let qkv = windows.reshape([bw, n, 3, heads, hd]).permute([2, 0, 3, 1, 4]); // [3, B_, h, N, hd]
    let part = |i: usize| qkv.clone().slice([i..i + 1, 0..bw, 0..heads, 0..n, 0..hd]).reshape([bw, heads, n, hd]);
    let (q, k, v) = (part(0).mul_scalar((hd as f64).powf(-0.5)), part(1), part(2));
    let mut attn = q.matmul(k.swap_dims(2, 3)) + bias.unsqueeze_dim::<4>(0); // [B_, h, N, N]
    if let Some(mask) = mask {
        let nw = mask.dims()[0];
        attn = (attn.reshape([bw / nw, nw, heads, n, n]) + mask.unsqueeze_dim::<4>(1).unsqueeze_dim::<5>(0))
            .reshape([bw, heads, n, n]);
    }
    let out = softmax(attn, 3).matmul(v).swap_dims(1, 2).reshape([bw, n, c]); // [B_, N, C]
    let y = window_reverse(out, win, b, hp, wp);
    if shift > 0 { roll(y, shift) } else { y }
}

/// `[B, Hp, Wp, C]` -> `[B * nW, w * w, C]` (windows in row-major order).
pub fn window_partition(x: Tensor<4>, w: usize) -> Tensor<3> {
    let [b, h, wd, c] = x.dims();
    x.reshape([b, h / w, w, wd / w, w, c]).permute([0, 1, 3, 2, 4, 5]).reshape([b * (h / w) * (wd / w), w * w, c])
}

/// Inverse of [`window_partition`].
pub fn window_reverse(windows: Tensor<3>, w: usize, b: usize, h: usize, wd: usize) -> Tensor<4> {
    let c = windows.dims()[2];
    windows.reshape([b, h / w, wd / w, w, w, c]).permute([0, 1, 3, 2, 4, 5]).reshape([b, h, wd, c])
}
