//! BatchNorm over `[B, C, ...]` fused with what follows it in the networks: nothing, ReLU, or
//! a residual addition and ReLU (torchvision's `BasicBlock` tail). burn composes training-mode
//! BatchNorm out of about ten full-size element-wise ops and reductions (and as many in its
//! backward), each with its own buffer, and ReLU and the residual sum are more; here each is
//! two passes over a channel forward (statistics, output) and two backward.
//!
//! Training (the batch's statistics, biased variance, as PyTorch): per channel
//! `x̂ = (x - mean) rstd`, `z = x̂ γ + β (+ r)`, `y = max(z, 0)` with ReLU. Backward:
//! `dz = dy [z > 0]`, `dγ = Σ dz x̂`, `dβ = Σ dz`, `dr = dz`,
//! `dx = γ rstd (dz - Σ dz / n - x̂ Σ dz x̂ / n)`, `n = B H W` (z is recomputed from `x`
//! exactly as the forward computed it). Sums run over a channel in a fixed order (blocks
//! summed in `f32`, blocks added in `f64`), so results do not depend on scheduling.
//! Inference (running statistics): one pass, `y = act((x - mean) γ / sqrt(var + eps) + β)`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use rayon::prelude::*;

use super::{SendPtr, dims, flex_from_vec, flex_to_vec, kernel_runs};

/// What follows the normalisation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tail {
    /// The normalised values as they are.
    Identity,
    /// `max(·, 0)`.
    Relu,
}

/// The layout of `[B, C, ...]`: `b` images of `c` channels of `plane` values each.
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    pub b: usize,
    pub c: usize,
    pub plane: usize,
}

impl Layout {
    fn of(shape: &[usize]) -> Self {
        assert!(shape.len() >= 2, "batch norm of a tensor of rank {} (needs [B, C, ...])", shape.len());
        Self { b: shape[0], c: shape[1], plane: shape[2..].iter().product() }
    }

    fn len(&self) -> usize {
        self.b * self.c * self.plane
    }

    /// Values per channel (`n`).
    fn n(&self) -> usize {
        self.b * self.plane
    }

    /// The start of channel `ch`'s plane in image `i`.
    #[inline(always)]
    fn at(&self, i: usize, ch: usize) -> usize {
        (i * self.c + ch) * self.plane
    }
}

/// Blocks summed in `f32` (eight lanes, so the loop vectorises) before they are added in `f64`.
const BLOCK: usize = 512;

/// Values per parallel task of the element-wise passes (whole planes, at least one).
const TASK: usize = 1 << 14;

/// `Σ f(a_k, b_k)`, in `f32` within blocks of [`BLOCK`] (eight lanes), the blocks added in `f64`.
#[inline(always)]
fn block_sum(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f64 {
    let mut total = 0f64;
    for (ab, bb) in a.chunks(BLOCK).zip(b.chunks(BLOCK)) {
        let mut lanes = [0f32; 8];
        let (ac, bc) = (ab.chunks_exact(8), bb.chunks_exact(8));
        let mut rest = 0f32;
        for (x, y) in ac.remainder().iter().zip(bc.remainder()) {
            rest += f(*x, *y);
        }
        for (x, y) in ac.zip(bc) {
            let (x, y): (&[f32; 8], &[f32; 8]) = (x.try_into().unwrap(), y.try_into().unwrap());
            for l in 0..8 {
                lanes[l] += f(x[l], y[l]);
            }
        }
        total += lanes.iter().map(|&v| v as f64).sum::<f64>() + rest as f64;
    }
    total
}

/// The value before the tail; forward and backward compute it with this one expression, so
/// the backward's ReLU mask is the forward's exactly.
#[inline(always)]
fn pre(x: f32, mean: f32, scale: f32, beta: f32, r: f32) -> f32 {
    (x - mean) * scale + beta + r
}

/// `1 / sqrt(var + eps)` as both passes compute it.
fn rstd(var: f32, eps: f64) -> f32 {
    (1.0 / (var as f64 + eps).sqrt()) as f32
}

/// One plane's share of a channel's statistics: `out += Σ p` (`second` false), then, given
/// the channel's mean `m`, `out += Σ (p - m)²` (`second` true).
#[inline(always)]
fn plane_sums(p: &[f32], m: f32, second: bool, out: &mut f64) {
    *out += if second { block_sum(p, p, |x, _| (x - m) * (x - m)) } else { block_sum(p, p, |x, _| x) };
}

/// The per-channel constants of [`apply_plane`] and the backward: mean, `γ rstd`, `β`, `rstd`.
#[derive(Clone, Copy)]
struct Channel {
    mean: f32,
    scale: f32,
    beta: f32,
    rstd: f32,
}

/// `y = tail(pre(x (+ r)))` over one plane (`r` empty: no residual).
#[inline(always)]
fn apply_plane(x: &[f32], r: &[f32], y: &mut [f32], c: Channel, relu: bool) {
    let (m, s, b) = (c.mean, c.scale, c.beta);
    match (r.is_empty(), relu) {
        (true, false) => y.iter_mut().zip(x).for_each(|(o, &v)| *o = pre(v, m, s, b, 0.0)),
        (true, true) => y.iter_mut().zip(x).for_each(|(o, &v)| *o = pre(v, m, s, b, 0.0).max(0.0)),
        (false, false) => y.iter_mut().zip(x).zip(r).for_each(|((o, &v), &rv)| *o = pre(v, m, s, b, rv)),
        (false, true) => y.iter_mut().zip(x).zip(r).for_each(|((o, &v), &rv)| *o = pre(v, m, s, b, rv).max(0.0)),
    }
}

/// One plane of the backward's first pass: `dz` (ReLU's mask applied to `dy`) and `sums` +=
/// (Σ dz, Σ dz (x - mean)).
#[inline(always)]
fn dz_plane(x: &[f32], r: &[f32], dy: &[f32], dz: &mut [f32], c: Channel, relu: bool, sums: &mut [f64; 2]) {
    let (m, s, b) = (c.mean, c.scale, c.beta);
    let pass = |z: f32, g: f32| if z > 0.0 { g } else { 0.0 };
    match (relu, r.is_empty()) {
        (false, _) => dz.copy_from_slice(dy),
        (true, true) => dz.iter_mut().zip(x).zip(dy).for_each(|((d, &v), &g)| *d = pass(pre(v, m, s, b, 0.0), g)),
        (true, false) => {
            dz.iter_mut().zip(x).zip(dy).zip(r).for_each(|(((d, &v), &g), &rv)| *d = pass(pre(v, m, s, b, rv), g))
        }
    }
    sums[0] += block_sum(dz, dz, |d, _| d);
    sums[1] += block_sum(dz, x, |d, v| d * (v - m));
}

/// The backward's second pass over one plane: `d` holds `dz` and becomes `dx`.
#[inline(always)]
fn dx_plane(x: &[f32], d: &mut [f32], c: Channel, mean_dz: f32, mean_dzx: f32) {
    let (m, rs, s) = (c.mean, c.rstd, c.scale);
    d.iter_mut().zip(x).for_each(|(v, &xv)| *v = s * (*v - mean_dz - (xv - m) * rs * mean_dzx));
}

avx2_variant!(plane_sums_avx2 => plane_sums(p: &[f32], m: f32, second: bool, out: &mut f64));
avx2_variant!(apply_plane_avx2 => apply_plane(x: &[f32], r: &[f32], y: &mut [f32], c: Channel, relu: bool));
avx2_variant!(dz_plane_avx2 => dz_plane(
    x: &[f32], r: &[f32], dy: &[f32], dz: &mut [f32], c: Channel, relu: bool, sums: &mut [f64; 2]
));
avx2_variant!(dx_plane_avx2 => dx_plane(x: &[f32], d: &mut [f32], c: Channel, mean_dz: f32, mean_dzx: f32));

/// Calls the AVX2+FMA copy where the CPU has them, else the portable body.
macro_rules! simd {
    ($avx2:ident, $portable:ident($($arg:expr),* $(,)?)) => {{
        #[cfg(target_arch = "x86_64")]
        if super::has_avx2_fma() {
            // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
            unsafe { $avx2($($arg),*) }
        } else {
            $portable($($arg),*)
        }
        #[cfg(not(target_arch = "x86_64"))]
        $portable($($arg),*)
    }};
}

/// The per-channel statistics of the batch: (mean, biased variance), two passes per channel.
pub fn statistics(x: &[f32], l: Layout) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(x.len(), l.len(), "batch norm: {} values for {l:?}", x.len());
    let n = l.n() as f64;
    let stats: Vec<(f32, f32)> = (0..l.c)
        .into_par_iter()
        .map(|ch| {
            let planes = || (0..l.b).map(|i| &x[l.at(i, ch)..][..l.plane]);
            let (mut sum, mut dev) = (0f64, 0f64);
            planes().for_each(|p| simd!(plane_sums_avx2, plane_sums(p, 0.0, false, &mut sum)));
            let mean = (sum / n) as f32;
            planes().for_each(|p| simd!(plane_sums_avx2, plane_sums(p, mean, true, &mut dev)));
            (mean, (dev / n) as f32)
        })
        .collect();
    stats.into_iter().unzip()
}

/// The constants of channel `ch`.
fn channel(ch: usize, mean: &[f32], var: &[f32], gamma: &[f32], beta: &[f32], eps: f64) -> Channel {
    let rs = rstd(var[ch], eps);
    Channel { mean: mean[ch], scale: gamma[ch] * rs, beta: beta[ch], rstd: rs }
}

/// Runs of whole planes per task: `f(first plane, values)` over `out` in parallel.
fn per_run(out: &mut [f32], l: Layout, f: impl Fn(usize, &mut [f32]) + Sync) {
    let planes = (TASK / l.plane.max(1)).max(1);
    out.par_chunks_mut(planes * l.plane.max(1)).enumerate().for_each(|(t, run)| f(t * planes, run));
}

/// `tail((x - mean) γ rstd + β (+ residual))` for every value, with each channel's `mean`
/// and `var` (the batch's, or the running statistics).
#[allow(clippy::too_many_arguments)]
pub fn apply(
    x: &[f32],
    l: Layout,
    mean: &[f32],
    var: &[f32],
    gamma: &[f32],
    beta: &[f32],
    residual: Option<&[f32]>,
    eps: f64,
    tail: Tail,
) -> Vec<f32> {
    assert_eq!(x.len(), l.len(), "batch norm: {} values for {l:?}", x.len());
    assert!(residual.is_none_or(|r| r.len() == x.len()), "batch norm: residual of another shape");
    let channels: Vec<Channel> = (0..l.c).map(|ch| channel(ch, mean, var, gamma, beta, eps)).collect();
    let mut y = vec![0f32; x.len()];
    per_run(&mut y, l, |first, run| {
        for (k, out) in run.chunks_mut(l.plane.max(1)).enumerate() {
            let start = (first + k) * l.plane;
            let xs = &x[start..start + out.len()];
            let rs = residual.map_or(&[][..], |r| &r[start..start + out.len()]);
            let c = channels[(first + k) % l.c];
            simd!(apply_plane_avx2, apply_plane(xs, rs, out, c, tail == Tail::Relu));
        }
    });
    y
}

/// Training-mode forward: (`y`, the batch mean, the biased variance).
pub fn forward(
    x: &[f32],
    l: Layout,
    gamma: &[f32],
    beta: &[f32],
    residual: Option<&[f32]>,
    eps: f64,
    tail: Tail,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (mean, var) = statistics(x, l);
    (apply(x, l, &mean, &var, gamma, beta, residual, eps, tail), mean, var)
}

/// The gradients of the training-mode forward given `dy`: (`dx`, `dγ`, `dβ`, and `dr`, the
/// residual's gradient `dz`, when there is one).
#[allow(clippy::too_many_arguments)]
pub fn backward(
    x: &[f32],
    l: Layout,
    gamma: &[f32],
    beta: &[f32],
    residual: Option<&[f32]>,
    mean: &[f32],
    var: &[f32],
    eps: f64,
    tail: Tail,
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Option<Vec<f32>>) {
    assert_eq!(dy.len(), l.len(), "batch norm: output gradient of another shape");
    let n = l.n() as f64;
    let channels: Vec<Channel> = (0..l.c).map(|ch| channel(ch, mean, var, gamma, beta, eps)).collect();
    // First pass, per channel in parallel: dz (kept in dx until the second pass) and its sums.
    let mut dx = vec![0f32; x.len()];
    let dx_ptr = SendPtr(dx.as_mut_ptr());
    let sums: Vec<[f64; 2]> = (0..l.c)
        .into_par_iter()
        .map(|ch| {
            let mut sums = [0f64; 2];
            for i in 0..l.b {
                let o = l.at(i, ch);
                let (xs, gs) = (&x[o..][..l.plane], &dy[o..][..l.plane]);
                let rs = residual.map_or(&[][..], |r| &r[o..][..l.plane]);
                // SAFETY: channel ch's planes are written by this task alone, inside dx.
                let dz = unsafe { std::slice::from_raw_parts_mut(dx_ptr.get().add(o), l.plane) };
                simd!(dz_plane_avx2, dz_plane(xs, rs, gs, dz, channels[ch], tail == Tail::Relu, &mut sums));
            }
            sums
        })
        .collect();
    let dbeta: Vec<f32> = sums.iter().map(|s| s[0] as f32).collect();
    let dgamma: Vec<f32> = sums.iter().zip(&channels).map(|(s, c)| (s[1] * c.rstd as f64) as f32).collect();
    let dr = residual.map(|_| dx.clone());
    per_run(&mut dx, l, |first, run| {
        for (k, d) in run.chunks_mut(l.plane.max(1)).enumerate() {
            let (p, ch) = (first + k, (first + k) % l.c);
            let xs = &x[p * l.plane..][..d.len()];
            let (mean_dz, mean_dzx) = ((sums[ch][0] / n) as f32, (dgamma[ch] as f64 / n) as f32);
            simd!(dx_plane_avx2, dx_plane(xs, d, channels[ch], mean_dz, mean_dzx));
        }
    });
    (dx, dgamma, dbeta, dr)
}

/// BatchNorm and its tail as backend operations.
#[backend_extension(Flex, Autodiff)]
pub trait BatchNormBackend: burn::backend::Backend {
    /// Training mode: `x` `[B, C, ...]`, `gamma`, `beta` `[C]` -> (`y`, batch mean `[C]`,
    /// biased variance `[C]`); ReLU when `relu`. The statistics are not differentiated.
    fn batch_norm_train_tail(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f64,
        relu: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// Training mode followed by `+ residual` and ReLU.
    fn batch_norm_train_add_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        eps: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// Inference with the given statistics, then ReLU when `relu`.
    fn batch_norm_eval_tail(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
        eps: f64,
        relu: bool,
    ) -> FloatTensor<Self>;

    /// Inference with the given statistics, then `+ residual` and ReLU.
    #[allow(clippy::too_many_arguments)]
    fn batch_norm_eval_add_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self>;
}

fn tail_of(relu: bool) -> Tail {
    if relu { Tail::Relu } else { Tail::Identity }
}

fn flex_train(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    residual: Option<&FlexTensor>,
    eps: f64,
    tail: Tail,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let shape = dims(x);
    let l = Layout::of(&shape);
    let r = residual.map(flex_to_vec);
    let (y, mean, var) = forward(&flex_to_vec(x), l, &flex_to_vec(gamma), &flex_to_vec(beta), r.as_deref(), eps, tail);
    (flex_from_vec(y, shape), flex_from_vec(mean, vec![l.c]), flex_from_vec(var, vec![l.c]))
}

#[allow(clippy::too_many_arguments)]
fn flex_eval(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    mean: &FlexTensor,
    var: &FlexTensor,
    residual: Option<&FlexTensor>,
    eps: f64,
    tail: Tail,
) -> FlexTensor {
    let shape = dims(x);
    let l = Layout::of(&shape);
    let r = residual.map(flex_to_vec);
    let (g, b) = (flex_to_vec(gamma), flex_to_vec(beta));
    flex_from_vec(
        apply(&flex_to_vec(x), l, &flex_to_vec(mean), &flex_to_vec(var), &g, &b, r.as_deref(), eps, tail),
        shape,
    )
}

impl BatchNormBackend for Flex {
    fn batch_norm_train_tail(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        eps: f64,
        relu: bool,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        flex_train(&x, &gamma, &beta, None, eps, tail_of(relu))
    }

    fn batch_norm_train_add_relu(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        residual: FlexTensor,
        eps: f64,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        flex_train(&x, &gamma, &beta, Some(&residual), eps, Tail::Relu)
    }

    fn batch_norm_eval_tail(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        mean: FlexTensor,
        var: FlexTensor,
        eps: f64,
        relu: bool,
    ) -> FlexTensor {
        flex_eval(&x, &gamma, &beta, &mean, &var, None, eps, tail_of(relu))
    }

    fn batch_norm_eval_add_relu(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        mean: FlexTensor,
        var: FlexTensor,
        residual: FlexTensor,
        eps: f64,
    ) -> FlexTensor {
        flex_eval(&x, &gamma, &beta, &mean, &var, Some(&residual), eps, Tail::Relu)
    }
}

/// The backward's state: `x`, `γ`, `β`, the residual, the batch statistics, epsilon, the tail.
#[derive(Debug, Clone)]
struct TrainState {
    x: FlexTensor,
    gamma: FlexTensor,
    beta: FlexTensor,
    residual: Option<FlexTensor>,
    mean: FlexTensor,
    var: FlexTensor,
    eps: f64,
    tail: Tail,
}

impl TrainState {
    /// (`dx`, `dγ`, `dβ`, `dr`) given the output gradient.
    fn gradients(&self, grad: &FlexTensor) -> (FlexTensor, FlexTensor, FlexTensor, Option<FlexTensor>) {
        let shape = dims(&self.x);
        let l = Layout::of(&shape);
        let r = self.residual.as_ref().map(flex_to_vec);
        let (dx, dg, db, dr) = backward(
            &flex_to_vec(&self.x),
            l,
            &flex_to_vec(&self.gamma),
            &flex_to_vec(&self.beta),
            r.as_deref(),
            &flex_to_vec(&self.mean),
            &flex_to_vec(&self.var),
            self.eps,
            self.tail,
            &flex_to_vec(grad),
        );
        (
            flex_from_vec(dx, shape.clone()),
            flex_from_vec(dg, vec![l.c]),
            flex_from_vec(db, vec![l.c]),
            dr.map(|d| flex_from_vec(d, shape)),
        )
    }
}

/// The backward over the parents `x`, `γ`, `β` (`P` = 3) and the residual (`P` = 4).
#[derive(Debug)]
struct TrainBackward<const P: usize>;

impl<const P: usize> Backward<Flex, P> for TrainBackward<P> {
    type State = TrainState;

    fn backward(self, ops: Ops<Self::State, P>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let (dx, dg, db, dr) = ops.state.gradients(&grad);
        for (node, g) in ops.parents.into_iter().zip([Some(dx), Some(dg), Some(db), dr]) {
            if let (Some(node), Some(g)) = (node, g) {
                grads.register::<Flex>(node.id, g);
            }
        }
    }
}

type Ad<C> = Autodiff<Flex, C>;

/// The training operation's output and statistics on the autodiff backend.
type Outputs<C> = (FloatTensor<Ad<C>>, FloatTensor<Ad<C>>, FloatTensor<Ad<C>>);

/// The statistics as untracked tensors of the autodiff backend.
fn untracked<C: CheckpointStrategy>(t: FlexTensor) -> FloatTensor<Ad<C>> {
    <Ad<C> as AutodiffBackend>::from_inner(t)
}

/// The training operation on the autodiff backend: the kernel's forward, recorded with
/// [`TrainBackward`] over the parents `x`, `γ`, `β` (and the residual: `P` is 3 or 4).
fn train_tracked<C: CheckpointStrategy, const P: usize>(
    x: FloatTensor<Ad<C>>,
    gamma: FloatTensor<Ad<C>>,
    beta: FloatTensor<Ad<C>>,
    residual: Option<FloatTensor<Ad<C>>>,
    eps: f64,
    tail: Tail,
) -> Outputs<C> {
    let r = residual.as_ref().map(|r| r.primitive());
    let (y, mean, var) = flex_train(x.primitive(), gamma.primitive(), beta.primitive(), r, eps, tail);
    let stats = (untracked::<C>(mean.clone()), untracked::<C>(var.clone()));
    let mut parents = vec![x.node(), gamma.node(), beta.node()];
    parents.extend(residual.as_ref().map(|r| r.node()));
    let Ok(parents) = <[_; P]>::try_from(parents) else { unreachable!("a residual exactly when P is 4") };
    let y = match TrainBackward::<P>.prepare::<C>(parents).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let state = TrainState {
                x: x.into_primitive(),
                gamma: gamma.into_primitive(),
                beta: beta.into_primitive(),
                residual: residual.map(|r| r.into_primitive()),
                mean,
                var,
                eps,
                tail,
            };
            prep.finish(state, y)
        }
        OpsKind::UnTracked(prep) => prep.finish(y),
    };
    (y, stats.0, stats.1)
}

impl<C: CheckpointStrategy> BatchNormBackend for Autodiff<Flex, C> {
    fn batch_norm_train_tail(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f64,
        relu: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        train_tracked::<C, 3>(x, gamma, beta, None, eps, tail_of(relu))
    }

    fn batch_norm_train_add_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        eps: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        train_tracked::<C, 4>(x, gamma, beta, Some(residual), eps, Tail::Relu)
    }

    /// With autodiff, burn's composed (tracked) inference BatchNorm: `γ` and `β` keep their
    /// gradients (the kernel runs only where nothing is tracked).
    fn batch_norm_eval_tail(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
        eps: f64,
        relu: bool,
    ) -> FloatTensor<Self> {
        use burn::backend::ops::{ActivationOps, ModuleOps};
        let y = <Self as ModuleOps<Self>>::batch_norm(x, gamma, beta, mean, var, eps);
        if relu { <Self as ActivationOps<Self>>::relu(y) } else { y }
    }

    /// As [`Self::batch_norm_eval_tail`]: burn's composed ops.
    fn batch_norm_eval_add_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self> {
        use burn::backend::ops::{ActivationOps, FloatTensorOps, ModuleOps};
        let y = <Self as ModuleOps<Self>>::batch_norm(x, gamma, beta, mean, var, eps);
        <Self as ActivationOps<Self>>::relu(<Self as FloatTensorOps<Self>>::float_add(y, residual))
    }
}

/// The result of the training-mode operation: the output and the batch's statistics `[C]`
/// (mean, biased variance; not differentiated).
pub struct Trained<const D: usize> {
    pub output: Tensor<D>,
    pub mean: Tensor<1>,
    pub variance: Tensor<1>,
}

/// Training-mode BatchNorm of `x` `[B, C, ...]` with `γ`, `β`, then `tail`: the kernel on
/// Flex, burn's `batch_norm_train` (and `relu`) elsewhere.
pub fn train<const D: usize>(x: Tensor<D>, gamma: Tensor<1>, beta: Tensor<1>, eps: f64, tail: Tail) -> Trained<D> {
    if !kernel_runs(&x.device()) {
        return reference_train(x, gamma, beta, None, eps, tail);
    }
    let (y, mean, var) = <Dispatch as BatchNormBackend>::batch_norm_train_tail(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        eps,
        tail == Tail::Relu,
    );
    Trained {
        output: Tensor::from_dispatch(y),
        mean: Tensor::from_dispatch(mean),
        variance: Tensor::from_dispatch(var),
    }
}

/// `relu(train(x) + residual)`: the kernel on Flex, burn's ops elsewhere.
pub fn train_add_relu<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    residual: Tensor<D>,
    eps: f64,
) -> Trained<D> {
    if !kernel_runs(&x.device()) {
        return reference_train(x, gamma, beta, Some(residual), eps, Tail::Relu);
    }
    let (y, mean, var) = <Dispatch as BatchNormBackend>::batch_norm_train_add_relu(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        residual.into_dispatch(),
        eps,
    );
    Trained {
        output: Tensor::from_dispatch(y),
        mean: Tensor::from_dispatch(mean),
        variance: Tensor::from_dispatch(var),
    }
}

/// Inference BatchNorm with the running statistics, `+ residual` (then the tail must be
/// ReLU), then `tail`: the kernel on Flex without autodiff, burn's `batch_norm` (and `relu`)
/// elsewhere.
#[allow(clippy::too_many_arguments)]
pub fn eval<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    mean: Tensor<1>,
    var: Tensor<1>,
    residual: Option<Tensor<D>>,
    eps: f64,
    tail: Tail,
) -> Tensor<D> {
    assert!(residual.is_none() || tail == Tail::Relu, "batch norm: a residual is only added before ReLU");
    if !kernel_runs(&x.device()) || x.device().is_autodiff() {
        return reference_eval(x, gamma, beta, mean, var, residual, eps, tail);
    }
    let (x, gamma, beta, mean, var) =
        (x.into_dispatch(), gamma.into_dispatch(), beta.into_dispatch(), mean.into_dispatch(), var.into_dispatch());
    Tensor::from_dispatch(match residual {
        None => {
            <Dispatch as BatchNormBackend>::batch_norm_eval_tail(x, gamma, beta, mean, var, eps, tail == Tail::Relu)
        }
        Some(r) => {
            <Dispatch as BatchNormBackend>::batch_norm_eval_add_relu(x, gamma, beta, mean, var, r.into_dispatch(), eps)
        }
    })
}

fn then<const D: usize>(y: Tensor<D>, tail: Tail) -> Tensor<D> {
    match tail {
        Tail::Identity => y,
        Tail::Relu => burn::tensor::activation::relu(y),
    }
}

/// burn's training-mode BatchNorm, `+ residual`, `tail` (the kernel's reference).
pub fn reference_train<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    residual: Option<Tensor<D>>,
    eps: f64,
    tail: Tail,
) -> Trained<D> {
    let r = burn::tensor::module::batch_norm_train(x, gamma, beta, eps);
    let output = match residual {
        Some(res) => r.output + res,
        None => r.output,
    };
    Trained { output: then(output, tail), mean: r.mean, variance: r.variance }
}

/// burn's inference BatchNorm, `+ residual`, `tail` (the kernel's reference).
#[allow(clippy::too_many_arguments)]
pub fn reference_eval<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    mean: Tensor<1>,
    var: Tensor<1>,
    residual: Option<Tensor<D>>,
    eps: f64,
    tail: Tail,
) -> Tensor<D> {
    let y = burn::tensor::module::batch_norm(x, gamma, beta, mean, var, eps);
    let y = match residual {
        Some(r) => y + r,
        None => y,
    };
    then(y, tail)
}
