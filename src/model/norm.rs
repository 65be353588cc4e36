//! BatchNorm with PyTorch's running-statistics update.
//!
//! burn's `BatchNorm` updates `running_var` with the biased batch variance; PyTorch (and so
//! every official checkpoint) uses the unbiased one, `var * n / (n - 1)` with `n = B * H * W`.
//! All our conv + BN blocks go through [`batch_norm`] so training matches PyTorch.

use burn::nn::BatchNorm;
use burn::tensor::Tensor;

/// `bn` applied to `x` `[B, C, H, W]`: batch statistics and a running-statistics update
/// (momentum as configured, unbiased variance) when training on an autodiff device, the
/// running statistics otherwise (eval mode).
pub fn batch_norm(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    if !(x.device().is_autodiff() && bn.training.is_enabled()) {
        return bn.forward(x);
    }
    let [b, _, h, w] = x.dims();
    let n = (b * h * w) as f64;
    let device = x.device();
    let result = burn::tensor::module::batch_norm_train(x, bn.gamma.val(), bn.beta.val(), bn.epsilon);
    let unbiased = if n > 1.0 { n / (n - 1.0) } else { 1.0 };
    let m = bn.momentum;
    let mean = bn.running_mean.value_sync().to_device(&device);
    let var = bn.running_var.value_sync().to_device(&device);
    bn.running_mean.update(mean.mul_scalar(1.0 - m).add(result.mean.detach().mul_scalar(m)).detach());
    bn.running_var.update(var.mul_scalar(1.0 - m).add(result.variance.detach().mul_scalar(m * unbiased)).detach());
    result.output
}
