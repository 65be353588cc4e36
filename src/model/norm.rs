//! BatchNorm with PyTorch's running-statistics update, fused with the ReLU (or the residual
//! addition and ReLU) that follows it in our networks.
//!
//! burn's `BatchNorm` updates `running_var` with the biased batch variance; PyTorch (and so
//! every official checkpoint) uses the unbiased one, `var * n / (n - 1)` with `n = B * H * W`.
//! All our conv + BN blocks go through [`batch_norm`], [`batch_norm_relu`] or
//! [`batch_norm_add_relu`] so training matches PyTorch; the arithmetic is
//! [`crate::ops::batch_norm`]'s.

use burn::nn::BatchNorm;
use burn::tensor::Tensor;

use crate::ops::batch_norm::{self as kernel, Tail};

/// `bn` applied to `x` `[B, C, H, W]`: batch statistics and a running-statistics update
/// (momentum as configured, unbiased variance) when training on an autodiff device, the
/// running statistics otherwise (eval mode).
pub fn batch_norm(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    norm(bn, x, None, Tail::Identity)
}

/// `relu(batch_norm(bn, x))`.
pub fn batch_norm_relu(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    norm(bn, x, None, Tail::Relu)
}

/// `relu(batch_norm(bn, x) + residual)` (the tail of torchvision's `BasicBlock`).
pub fn batch_norm_add_relu(bn: &BatchNorm, x: Tensor<4>, residual: Tensor<4>) -> Tensor<4> {
    norm(bn, x, Some(residual), Tail::Relu)
}

fn norm(bn: &BatchNorm, x: Tensor<4>, residual: Option<Tensor<4>>, tail: Tail) -> Tensor<4> {
    let (gamma, beta) = (bn.gamma.val(), bn.beta.val());
    if !(x.device().is_autodiff() && bn.training.is_enabled()) {
        let device = x.device();
        let (mean, var) = (bn.running_mean.value().to_device(&device), bn.running_var.value().to_device(&device));
        return kernel::eval(x, gamma, beta, mean, var, residual, bn.epsilon, tail);
    }
    let [b, _, h, w] = x.dims();
    let n = (b * h * w) as f64;
    let device = x.device();
    let result = match residual {
        None => kernel::train(x, gamma, beta, bn.epsilon, tail),
        Some(r) => kernel::train_add_relu(x, gamma, beta, r, bn.epsilon),
    };
    let unbiased = if n > 1.0 { n / (n - 1.0) } else { 1.0 };
    let m = bn.momentum;
    let mean = bn.running_mean.value_sync().to_device(&device);
    let var = bn.running_var.value_sync().to_device(&device);
    bn.running_mean.update(mean.mul_scalar(1.0 - m).add(result.mean.detach().mul_scalar(m)).detach());
    bn.running_var.update(var.mul_scalar(1.0 - m).add(result.variance.detach().mul_scalar(m * unbiased)).detach());
    result.output
}
