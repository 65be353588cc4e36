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
use rayon::prelude::*;

use super::{dims, flex_from_vec, flex_to_vec, kernel_runs};

/// Rows per parallel task (and per partial sum of the parameter gradients).
const RUN: usize = 64;

/// Mean and reciprocal standard deviation of one row (accumulated in f64).
#[inline(always)]
fn stats(x: &[f32], eps: f64) -> (f32, f32) {
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean) * (v as f64 - mean)).sum::<f64>() / n;
    (mean as f32, (1.0 / (var + eps).sqrt()) as f32)
}

/// Forward: `x` rows of `gamma.len()` values -> normalised, scaled and shifted rows.
pub fn forward(x: &[f32], gamma: &[f32], beta: &[f32], eps: f64) -> Vec<f32> {
    let c = gamma.len();
    assert!(c > 0 && x.len().is_multiple_of(c), "layer norm: {} values are not rows of {c}", x.len());
    let mut y = vec![0f32; x.len()];
    y.par_chunks_mut(RUN * c).zip(x.par_chunks(RUN * c)).for_each(|(yr, xr)| {
        for (yo, xi) in yr.chunks_mut(c).zip(xr.chunks(c)) {
            let (mean, rstd) = stats(xi, eps);
            for (((o, &v), &g), &b) in yo.iter_mut().zip(xi).zip(gamma).zip(beta) {
                *o = (v - mean) * rstd * g + b;
            }
        }
    });
    y
}

/// Backward: (`dx`, `dγ`, `dβ`) given the output gradient `dy`.
pub fn backward(x: &[f32], gamma: &[f32], dy: &[f32], eps: f64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let c = gamma.len();
    let mut dx = vec![0f32; x.len()];
    let partials: Vec<(Vec<f32>, Vec<f32>)> = dx
        .par_chunks_mut(RUN * c)
        .zip(x.par_chunks(RUN * c).zip(dy.par_chunks(RUN * c)))
        .map(|(dxr, (xr, gr))| {
            let (mut dg, mut db) = (vec![0f32; c], vec![0f32; c]);
            let mut xhat = vec![0f32; c];
            for ((dxo, xi), gi) in dxr.chunks_mut(c).zip(xr.chunks(c)).zip(gr.chunks(c)) {
                let (mean, rstd) = stats(xi, eps);
                let (mut mg, mut mgx) = (0f32, 0f32);
                for k in 0..c {
                    xhat[k] = (xi[k] - mean) * rstd;
                    let g = gi[k] * gamma[k];
                    mg += g;
                    mgx += g * xhat[k];
                    dg[k] += gi[k] * xhat[k];
                    db[k] += gi[k];
                }
                let (mg, mgx) = (mg / c as f32, mgx / c as f32);
                for k in 0..c {
                    dxo[k] = rstd * (gi[k] * gamma[k] - mg - xhat[k] * mgx);
                }
            }
            (dg, db)
        })
        .collect();
    let (mut dgamma, mut dbeta) = (vec![0f32; c], vec![0f32; c]);
    for (dg, db) in &partials {
        dgamma.iter_mut().zip(dg).for_each(|(a, b)| *a += b);
        dbeta.iter_mut().zip(db).for_each(|(a, b)| *a += b);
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
