//! The exact (erf) GELU, `x * Φ(x)` with `Φ(x) = (1 + erf(x / √2)) / 2` (PyTorch's `nn.GELU()`
//! default, used by the Swin MLPs), forward and backward. burn-flex evaluates `erf` through
//! scalar libm calls (16% of the encoder's forward); here `erf` and `exp` are the branch-free
//! forms of [`super::math`], so the loops vectorise. Backward: `Φ(x) + x φ(x)`, `φ` the
//! normal density.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::math::{erf, exp_neg};
use super::{dims, flex_from_vec, flex_into_vec, flex_to_vec, kernel_runs};

#[inline(always)]
fn forward_chunk(x: &[f32], y: &mut [MaybeUninit<f32>]) {
    for (o, &v) in y.iter_mut().zip(x) {
        o.write(0.5 * v * (1.0 + erf(v * std::f32::consts::FRAC_1_SQRT_2)));
    }
}

#[inline(always)]
fn backward_chunk(x: &[f32], g: &mut [f32]) {
    const INV_SQRT_2PI: f32 = 0.398_942_3;
    for (d, &v) in g.iter_mut().zip(x) {
        let cdf = 0.5 * (1.0 + erf(v * std::f32::consts::FRAC_1_SQRT_2));
        let pdf = INV_SQRT_2PI * exp_neg(-0.5 * v * v);
        *d *= cdf + v * pdf;
    }
}

avx2_variant!(forward_chunk_avx2 => forward_chunk(x: &[f32], y: &mut [MaybeUninit<f32>]));
avx2_variant!(backward_chunk_avx2 => backward_chunk(x: &[f32], g: &mut [f32]));

const CHUNK: usize = 1 << 14;

/// `kernel` (or its AVX2+FMA copy `simd`, where the CPU has them) over matching chunks of
/// `x` and `out`, in parallel.
fn per_chunk<T: Send>(x: &[f32], out: &mut [T], kernel: fn(&[f32], &mut [T]), simd: unsafe fn(&[f32], &mut [T])) {
    let has_simd = super::has_avx2_fma();
    out.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(o, x)| {
        #[cfg(target_arch = "x86_64")]
        if has_simd {
            // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
            return unsafe { simd(x, o) };
        }
        let _ = (has_simd, simd);
        kernel(x, o)
    });
}

/// GELU of every element.
pub fn forward(x: &[f32]) -> Vec<f32> {
    // SAFETY: the chunks cover every element, and forward_chunk writes each one.
    unsafe { super::written(x.len(), |y| per_chunk(x, y, forward_chunk, forward_chunk_avx2)) }
}

/// The input gradient given the output gradient `g` (consumed).
pub fn backward(x: &[f32], mut g: Vec<f32>) -> Vec<f32> {
    per_chunk(x, &mut g, backward_chunk, backward_chunk_avx2);
    g
}

/// GELU as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait GeluBackend: burn::backend::Backend {
    fn gelu_erf(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn flex_forward(x: &FlexTensor) -> FlexTensor {
    flex_from_vec(forward(&flex_to_vec(x)), dims(x))
}

impl GeluBackend for Flex {
    fn gelu_erf(x: FlexTensor) -> FlexTensor {
        flex_forward(&x)
    }
}

#[derive(Debug)]
struct GeluBackward;

impl Backward<Flex, 1> for GeluBackward {
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let Some(node) = node else { return };
        let shape = dims(&grad);
        let dx = backward(&flex_to_vec(&ops.state), flex_into_vec(grad));
        grads.register::<Flex>(node.id, flex_from_vec(dx, shape));
    }
}

impl<C: CheckpointStrategy> GeluBackend for Autodiff<Flex, C> {
    fn gelu_erf(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match GeluBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = flex_forward(x.primitive());
                prep.finish(x.into_primitive(), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_forward(x.primitive())),
        }
    }
}

/// The exact GELU of `x`: the project kernel on Flex, burn's `gelu` elsewhere.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if kernel_runs(&x.device()) {
        return Tensor::from_dispatch(<Dispatch as GeluBackend>::gelu_erf(x.into_dispatch()));
    }
    reference(x)
}

/// burn's exact GELU (the kernel's reference).
pub fn reference<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    burn::tensor::activation::gelu(x)
}
