//! Adam's parameter update (Kingma & Ba; `torch.optim.Adam`, burn's `Adam`) as one pass over
//! each parameter, its gradient and its two moments. burn's `Adam` composes it of 13
//! whole-tensor operations (each a pass over memory, most of them single-threaded in
//! burn-flex): 27–30 ms of the demo's 0.27 s step at batch 6, for its 15 M parameters.
//!
//! The arithmetic is burn's, operation for operation in `f32` (no fused multiply-adds), so the
//! update is the same to the bit (`tests/adam.rs`): with `c = sqrt(1 - β₂ᵗ)`,
//!
//! `m ← β₁ m + (1 - β₁) g`, `v ← β₂ v + (1 - β₂) g²`,
//! `p ← p - lr · (m · c / (1 - β₁ᵗ)) / (sqrt(v) + ε c)`
//!
//! The first step is the same pass over moments of `-0.0`: `-0 β + x` is `x` exactly, signed
//! zeros included, so it gives burn's first step, `m = (1 - β₁) g`, `v = (1 - β₂) g²`, bit for
//! bit. The moments are burn's [`AdamState`], so checkpoints written with either optimizer load
//! into the other.

use std::mem::MaybeUninit;

use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Dispatch, Flex, backend_extension};
use burn::optim::{AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer};
use burn::tensor::{Device, Tensor};
use rayon::prelude::*;

use super::{dims, flex_from_vec, flex_into_vec, flex_to_vec, kernel_runs};

/// The per-step constants of the update (`f32`, computed as burn computes them).
#[derive(Clone, Copy, Debug)]
struct Coefficients {
    b1: f32,
    b2: f32,
    /// `1 - β₁`, `1 - β₂`.
    c1: f32,
    c2: f32,
    /// `sqrt(1 - β₂ᵗ) / (1 - β₁ᵗ)` (burn's `combined_factor`).
    cf: f32,
    /// `ε sqrt(1 - β₂ᵗ)`.
    eps: f32,
    lr: f32,
}

impl Coefficients {
    fn new(b1: f32, b2: f32, epsilon: f32, time: usize, lr: LearningRate) -> Self {
        let t = time as i32;
        let bc2 = (1.0 - b2.powi(t)).sqrt();
        Self { b1, b2, c1: 1.0 - b1, c2: 1.0 - b2, cf: bc2 / (1.0 - b1.powi(t)), eps: epsilon * bc2, lr: lr as f32 }
    }
    fn as_array(&self) -> [f32; 7] {
        [self.b1, self.b2, self.c1, self.c2, self.cf, self.eps, self.lr]
    }
    fn from_array([b1, b2, c1, c2, cf, eps, lr]: [f32; 7]) -> Self {
        Self { b1, b2, c1, c2, cf, eps, lr }
    }
}

/// One step: `m`, `v` updated in place, the new parameters written to `out`.
#[inline(always)]
fn update_chunk(p: &[f32], g: &[f32], m: &mut [f32], v: &mut [f32], out: &mut [MaybeUninit<f32>], k: &Coefficients) {
    for ((((o, &p), &g), m), v) in out.iter_mut().zip(p).zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m = *m * k.b1 + g * k.c1;
        *v = *v * k.b2 + (g * g) * k.c2;
        o.write(p - (*m * k.cf) / (v.sqrt() + k.eps) * k.lr);
    }
}

avx2_variant!(update_chunk_avx2 => update_chunk(
    p: &[f32], g: &[f32], m: &mut [f32], v: &mut [f32], out: &mut [MaybeUninit<f32>], k: &Coefficients
));

const CHUNK: usize = 1 << 14;

/// One step over raw buffers: `m` and `v` (the moments before) updated in place, the new
/// parameters returned.
fn update_with(p: &[f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: &Coefficients) -> Vec<f32> {
    let n = p.len();
    assert!(
        g.len() == n && m.len() == n && v.len() == n,
        "adam: {n} parameters, {} / {} / {}",
        g.len(),
        m.len(),
        v.len()
    );
    let simd = super::has_avx2_fma();
    // SAFETY: the chunks cover every element and each chunk's kernel writes all of its own.
    unsafe {
        super::written(n, |out| {
            out.par_chunks_mut(CHUNK).zip(m.par_chunks_mut(CHUNK)).zip(v.par_chunks_mut(CHUNK)).enumerate().for_each(
                |(i, ((o, m), v))| {
                    let r = i * CHUNK..i * CHUNK + o.len();
                    #[cfg(target_arch = "x86_64")]
                    if simd {
                        // SAFETY: the CPU has AVX2 and FMA (checked at run time).
                        return update_chunk_avx2(&p[r.clone()], &g[r], m, v, o, k);
                    }
                    let _ = simd;
                    update_chunk(&p[r.clone()], &g[r], m, v, o, k)
                },
            )
        })
    }
}

/// Adam's update as backend operations; `k` is the step's coefficients `[β₁, β₂, 1 - β₁,
/// 1 - β₂, sqrt(1 - β₂ᵗ) / (1 - β₁ᵗ), ε sqrt(1 - β₂ᵗ), lr]`.
#[backend_extension(Flex)]
pub trait AdamBackend: burn::backend::Backend {
    /// One step: (parameter, `m`, `v`) after it.
    fn adam_update(
        p: FloatTensor<Self>,
        g: FloatTensor<Self>,
        m: FloatTensor<Self>,
        v: FloatTensor<Self>,
        k: [f32; 7],
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

/// A moment's buffer to update in place: its own storage when the tensor holds it alone and
/// contiguously, else a copy.
fn owned(t: FlexTensor) -> FlexTensor {
    let n = t.layout().num_elements();
    let whole = t.is_unique()
        && matches!(t.layout().contiguous_offsets(), Some((0, e)) if e == n)
        && t.storage::<f32>().len() == n;
    if whole {
        return t;
    }
    let shape = dims(&t);
    flex_from_vec(flex_into_vec(t), shape)
}

impl AdamBackend for Flex {
    fn adam_update(
        p: FlexTensor,
        g: FlexTensor,
        m: FlexTensor,
        v: FlexTensor,
        k: [f32; 7],
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let (mut m, mut v) = (owned(m), owned(v));
        let shape = dims(&p);
        let out = update_with(
            &flex_to_vec(&p),
            &flex_to_vec(&g),
            m.try_storage_mut().expect("owned"),
            v.try_storage_mut().expect("owned"),
            &Coefficients::from_array(k),
        );
        (flex_from_vec(out, shape), m, v)
    }
}

/// Adam without weight decay or AMSGrad, as the trainer runs it: the kernel on Flex, burn's
/// [`burn::optim::Adam`] (the reference) elsewhere.
#[derive(Clone, Debug)]
pub struct FusedAdam {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
}

impl FusedAdam {
    /// burn's Adam with the same constants (the kernel's reference).
    pub fn reference(&self) -> burn::optim::Adam {
        AdamConfig::new().with_beta_1(self.beta_1).with_beta_2(self.beta_2).with_epsilon(self.epsilon).build()
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<AdamState<D>>,
    ) -> (Tensor<D>, Option<AdamState<D>>) {
        let usable = state.as_ref().is_none_or(|s| s.momentum.max_moment_2.is_none());
        if !(kernel_runs(&tensor.device()) && usable) {
            return self.reference().step(lr, tensor, grad, state);
        }
        let time = state.as_ref().map_or(1, |s| s.momentum.time + 1);
        let k = Coefficients::new(self.beta_1, self.beta_2, self.epsilon, time, lr).as_array();
        let (m, v) = match state {
            Some(s) => (s.momentum.moment_1, s.momentum.moment_2),
            None => {
                let zero = || Tensor::full(tensor.shape(), -0.0f32, &tensor.device());
                (zero(), zero())
            }
        };
        let (p, m, v) = <Dispatch as AdamBackend>::adam_update(
            tensor.into_dispatch(),
            grad.into_dispatch(),
            m.into_dispatch(),
            v.into_dispatch(),
            k,
        );
        let (m, v) = (Tensor::from_dispatch(m), Tensor::from_dispatch(v));
        (Tensor::from_dispatch(p), Some(AdamState::new(AdaptiveMomentumState::new(time, m, v))))
    }

    fn to_device<const D: usize>(mut state: AdamState<D>, device: &Device) -> AdamState<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

/// The training's optimizer: Adam with PyTorch's defaults (β 0.9, 0.999, ε 1e-8); the rate is
/// given per step.
pub fn adam() -> ModuleOptimizer {
    ModuleOptimizer::from(FusedAdam { beta_1: 0.9, beta_2: 0.999, epsilon: 1e-8 })
}
