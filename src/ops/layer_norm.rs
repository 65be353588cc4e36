//! LayerNorm over the last dimension with affine `γ`, `β`, forward and backward as single
//! passes. burn-flex fuses the forward, but burn's autodiff records LayerNorm as its eight
//! composed ops (mean, subtraction, square, mean, add, sqrt, division, scale and shift), each
//! with its own full-size buffers and backward; the Swin encoder has 55 of them.
//!
//! Per row of `C` values: `x̂ = (x - mean) / sqrt(var + eps)` (biased variance, as PyTorch),
//! `y = x̂ γ + β`. Backward (the row statistics are recomputed from `x`): `g = dy γ`,
//! `dx = rstd (g - mean(g) - x̂ mean(g x̂))`, `dγ = Σ_rows dy x̂`, `dβ = Σ_rows dy`, the row
//! sums taken over fixed runs of rows in order, so results do not depend on scheduling.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::nn::LayerNorm;
use burn::tensor::Tensor;
use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::{dims, flex_from_vec, flex_to_vec, kernel_runs};

/// Rows per parallel task (and per partial sum of the parameter gradients).
const RUN: usize = 64;

/// The sum of sixteen lanes as a tree.
#[inline(always)]
fn fold_lanes(mut l: [f32; 16]) -> f32 {
    let mut w = 8;
    while w > 0 {
        for j in 0..w {
            l[j] += l[j + w];
        }
        w /= 2;
    }
    l[0]
}

/// `Σ_i f(x_i)` over sixteen lanes and then a tree (a serial sum is a chain of `C` dependent
/// additions and does not vectorise); in f32, as PyTorch's kernel, within one row.
#[inline(always)]
fn lane_sum(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut l = [0f32; 16];
    let mut chunks = x.chunks_exact(16);
    for c in &mut chunks {
        for j in 0..16 {
            l[j] += f(c[j]);
        }
    }
    fold_lanes(l) + chunks.remainder().iter().map(|&v| f(v)).sum::<f32>()
}

/// `Σ_i a_i b_i`, as [`lane_sum`].
#[inline(always)]
fn lane_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut l = [0f32; 16];
    let (mut ca, mut cb) = (a.chunks_exact(16), b.chunks_exact(16));
    for (x, y) in (&mut ca).zip(&mut cb) {
        for j in 0..16 {
            l[j] += x[j] * y[j];
        }
    }
    fold_lanes(l) + ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum::<f32>()
}

/// Mean and reciprocal standard deviation of one row (two passes: the mean, then the squared
/// deviations from it).
#[inline(always)]
fn stats(x: &[f32], eps: f64) -> (f32, f32) {
    let n = x.len() as f32;
    let mean = lane_sum(x, |v| v) / n;
    let var = lane_sum(x, |v| (v - mean) * (v - mean)) / n;
    (mean, (1.0 / (var as f64 + eps).sqrt()) as f32)
}

/// One run of rows of `C = gamma.len()`: `y` (uninitialised) gets the normalised rows of `x`.
#[inline(always)]
fn forward_run(x: &[f32], y: &mut [MaybeUninit<f32>], gamma: &[f32], beta: &[f32], eps: f64) {
    let c = gamma.len();
    for (yo, xi) in y.chunks_mut(c).zip(x.chunks(c)) {
        let (mean, rstd) = stats(xi, eps);
        for (((o, &v), &g), &b) in yo.iter_mut().zip(xi).zip(gamma).zip(beta) {
            o.write((v - mean) * rstd * g + b);
        }
    }
}

/// One run of rows of the backward: writes `dx`, adds to the run's `dγ`, `dβ` partial sums.
#[inline(always)]
fn backward_run(x: &[f32], dy: &[f32], dx: &mut [f32], gamma: &[f32], eps: f64, sums: &mut Sums) {
    let c = gamma.len();
    let Sums { dg, db, xhat, g } = sums;
    for ((dxo, xi), gi) in dx.chunks_mut(c).zip(x.chunks(c)).zip(dy.chunks(c)) {
        let (mean, rstd) = stats(xi, eps);
        for k in 0..c {
            xhat[k] = (xi[k] - mean) * rstd;
            g[k] = gi[k] * gamma[k];
            dg[k] += gi[k] * xhat[k];
            db[k] += gi[k];
        }
        let mg = lane_sum(g, |v| v) / c as f32;
        let mgx = lane_dot(xhat, g) / c as f32;
        for k in 0..c {
            dxo[k] = rstd * (g[k] - mg - xhat[k] * mgx);
        }
    }
}

/// A run's partial parameter gradients and its scratch rows.
struct Sums {
    dg: Vec<f32>,
    db: Vec<f32>,
    xhat: Vec<f32>,
    g: Vec<f32>,
}

avx2_variant!(forward_run_avx2 => forward_run(
    x: &[f32], y: &mut [MaybeUninit<f32>], gamma: &[f32], beta: &[f32], eps: f64
));
avx2_variant!(backward_run_avx2 => backward_run(
    x: &[f32], dy: &[f32], dx: &mut [f32], gamma: &[f32], eps: f64, sums: &mut Sums
));

/// Forward: `x` rows of `gamma.len()` values -> normalised, scaled and shifted rows.
pub fn forward(x: &[f32], gamma: &[f32], beta: &[f32], eps: f64) -> Vec<f32> {
    let c = gamma.len();
    assert!(c > 0 && x.len().is_multiple_of(c), "layer norm: {} values are not rows of {c}", x.len());
    let simd = super::has_avx2_fma();
    // SAFETY: the runs cover every row, and forward_run writes each row it is given.
    unsafe {
        super::written(x.len(), |y| {
            y.par_chunks_mut(RUN * c).zip(x.par_chunks(RUN * c)).for_each(|(yr, xr)| {
                #[cfg(target_arch = "x86_64")]
                if simd {
                    // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                    return forward_run_avx2(xr, yr, gamma, beta, eps);
                }
                let _ = simd;
                forward_run(xr, yr, gamma, beta, eps)
            })
        })
    }
}

/// Backward: (`dx`, `dγ`, `dβ`) given the output gradient `dy`.
pub fn backward(x: &[f32], gamma: &[f32], dy: &[f32], eps: f64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let c = gamma.len();
    let simd = super::has_avx2_fma();
    let mut dx = vec![0f32; x.len()];
    let partials: Vec<Sums> = dx
        .par_chunks_mut(RUN * c)
        .zip(x.par_chunks(RUN * c).zip(dy.par_chunks(RUN * c)))
        .map(|(dxr, (xr, gr))| {
            let mut sums = Sums { dg: vec![0f32; c], db: vec![0f32; c], xhat: vec![0f32; c], g: vec![0f32; c] };
            #[cfg(target_arch = "x86_64")]
            if simd {
                // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                unsafe { backward_run_avx2(xr, gr, dxr, gamma, eps, &mut sums) };
                return sums;
            }
            let _ = simd;
            backward_run(xr, gr, dxr, gamma, eps, &mut sums);
            sums
        })
        .collect();
    let (mut dgamma, mut dbeta) = (vec![0f32; c], vec![0f32; c]);
    for s in &partials {
        dgamma.iter_mut().zip(&s.dg).for_each(|(a, b)| *a += b);
        dbeta.iter_mut().zip(&s.db).for_each(|(a, b)| *a += b);
    }
    (dx, dgamma, dbeta)
}

/// LayerNorm as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait LayerNormBackend: burn::backend::Backend {
    /// `x` `[.., C]`, `gamma`, `beta` `[C]` -> `[.., C]`.
    fn layer_norm_affine(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self>;
}

fn flex_forward(x: &FlexTensor, gamma: &FlexTensor, beta: &FlexTensor, eps: f64) -> FlexTensor {
    flex_from_vec(forward(&flex_to_vec(x), &flex_to_vec(gamma), &flex_to_vec(beta), eps), dims(x))
}

impl LayerNormBackend for Flex {
    fn layer_norm_affine(x: FlexTensor, gamma: FlexTensor, beta: FlexTensor, eps: f64) -> FlexTensor {
        flex_forward(&x, &gamma, &beta, eps)
    }
}

#[derive(Debug)]
struct LayerNormBackward;

impl Backward<Flex, 3> for LayerNormBackward {
    /// `x`, `γ` and epsilon.
    type State = (FlexTensor, FlexTensor, f64);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_g, node_b] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, gamma, eps) = ops.state;
        let shape = dims(&x);
        let c = *shape.last().expect("layer norm of a scalar");
        let (dx, dg, db) = backward(&flex_to_vec(&x), &flex_to_vec(&gamma), &flex_to_vec(&grad), eps);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, flex_from_vec(dx, shape));
        }
        if let Some(node) = node_g {
            grads.register::<Flex>(node.id, flex_from_vec(dg, vec![c]));
        }
        if let Some(node) = node_b {
            grads.register::<Flex>(node.id, flex_from_vec(db, vec![c]));
        }
    }
}

impl<C: CheckpointStrategy> LayerNormBackend for Autodiff<Flex, C> {
    fn layer_norm_affine(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self> {
        match LayerNormBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = flex_forward(x.primitive(), gamma.primitive(), beta.primitive(), eps);
                prep.finish((x.into_primitive(), gamma.into_primitive(), eps), out)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(flex_forward(x.primitive(), gamma.primitive(), beta.primitive(), eps))
            }
        }
    }
}

/// `ln.forward(x)` for a LayerNorm built with epsilon `eps` (burn does not expose a module's
/// epsilon, so the caller states the one it built it with): the project kernel on Flex,
/// burn's module elsewhere or without `β`.
pub fn layer_norm<const D: usize>(ln: &LayerNorm, x: Tensor<D>, eps: f64) -> Tensor<D> {
    match &ln.beta {
        Some(beta) if kernel_runs(&x.device()) => {
            Tensor::from_dispatch(<Dispatch as LayerNormBackend>::layer_norm_affine(
                x.into_dispatch(),
                ln.gamma.val().into_dispatch(),
                beta.val().into_dispatch(),
                eps,
            ))
        }
        _ => reference(ln, x),
    }
}

/// burn's LayerNorm module (the kernel's reference; its epsilon is the module's own).
pub fn reference<const D: usize>(ln: &LayerNorm, x: Tensor<D>) -> Tensor<D> {
    ln.forward(x)
}
