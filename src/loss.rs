//! The self-supervised losses of Monodepth2 (used unchanged by SwinDepth): SSIM, the
//! photometric error, per-pixel minimum reprojection with auto-masking, and edge-aware
//! smoothness. The multi-scale objective that combines them is in [`crate::objective`].

use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::{AvgPoolOptions, PadMode};
use burn::tensor::{Tensor, TensorData};
use rand::Rng;
use rand_distr::StandardNormal;

pub use crate::ops::photometric::{C1, C2, SSIM_WEIGHT, photometric_error};

/// Monodepth2's `SSIM` module composed from burn ops (the reference for the fused kernel):
/// `[N, C, H, W]` x2 -> `clamp((1 - SSIM) / 2, 0, 1)` `[N, C, H, W]`.
pub fn ssim(x: Tensor<4>, y: Tensor<4>) -> Tensor<4> {
    let x = x.pad([(1, 1), (1, 1)], PadMode::Reflect);
    let y = y.pad([(1, 1), (1, 1)], PadMode::Reflect);
    let pool = |t: Tensor<4>| avg_pool2d(t, AvgPoolOptions::new([3, 3]).with_stride([1, 1]));
    let mu_x = pool(x.clone());
    let mu_y = pool(y.clone());
    let sigma_x = pool(x.clone() * x.clone()) - mu_x.clone() * mu_x.clone();
    let sigma_y = pool(y.clone() * y.clone()) - mu_y.clone() * mu_y.clone();
    let sigma_xy = pool(x * y) - mu_x.clone() * mu_y.clone();
    let n = (mu_x.clone() * mu_y.clone()).mul_scalar(2.0).add_scalar(C1) * sigma_xy.mul_scalar(2.0).add_scalar(C2);
    let d = (mu_x.clone() * mu_x + mu_y.clone() * mu_y).add_scalar(C1) * (sigma_x + sigma_y).add_scalar(C2);
    (n / d).neg().add_scalar(1.0).mul_scalar(0.5).clamp(0.0, 1.0)
}

/// Monodepth2's `compute_reprojection_loss` composed from burn ops: `[N, 1, H, W]`.
/// [`photometric_error`] is the fused equivalent used everywhere else.
pub fn reference_photometric(pred: Tensor<4>, target: Tensor<4>) -> Tensor<4> {
    let l1 = (target.clone() - pred.clone()).abs().mean_dim(1);
    let s = ssim(pred, target).mean_dim(1);
    s.mul_scalar(SSIM_WEIGHT) + l1.mul_scalar(1.0 - SSIM_WEIGHT)
}

/// How reprojection errors of several source frames are combined.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ReprojectionOptions {
    /// Average over source frames instead of the per-pixel minimum (Monodepth2
    /// `--avg_reprojection`).
    pub avg_reprojection: bool,
    /// Drop the identity (un-warped) errors from the competition (Monodepth2
    /// `--disable_automasking`).
    pub disable_automasking: bool,
}

/// Standard deviation of the tie-breaking noise on identity errors (Monodepth2: 1e-5).
pub const IDENTITY_NOISE: f32 = 1e-5;

/// The per-pixel minimum reprojection loss with auto-masking, averaged over pixels.
///
/// `reprojection`: one `[B, 1, H, W]` error per source frame (warped source vs target).
/// `identity`: the errors of the un-warped sources vs the target (ignored when
/// `disable_automasking`); as in Monodepth2 they get Gaussian noise of std 1e-5 (drawn from
/// `rng`, so runs are reproducible) to break exact ties. Returns the scalar loss `[1]` and the
/// per-pixel map that was minimised over, `[B, 1, H, W]`.
pub fn min_reprojection(
    reprojection: Vec<Tensor<4>>,
    identity: Option<Vec<Tensor<4>>>,
    opts: ReprojectionOptions,
    rng: &mut impl Rng,
) -> (Tensor<1>, Tensor<4>) {
    assert!(!reprojection.is_empty(), "min_reprojection: no source frames");
    let reproj = Tensor::cat(reprojection, 1);
    let reproj = if opts.avg_reprojection { reproj.mean_dim(1) } else { reproj };
    let combined = match identity {
        Some(identity) if !opts.disable_automasking => {
            let ident = Tensor::cat(identity, 1);
            let ident = if opts.avg_reprojection { ident.mean_dim(1) } else { ident };
            let shape = ident.dims();
            let noise: Vec<f32> = (0..shape.iter().product::<usize>())
                .map(|_| rng.sample::<f32, _>(StandardNormal) * IDENTITY_NOISE)
                .collect();
            let noise = Tensor::from_data(TensorData::new(noise, shape), &ident.device());
            // Identity errors are data: no gradient flows through them.
            Tensor::cat(vec![ident.detach() + noise, reproj], 1)
        }
        _ => reproj,
    };
    let per_pixel = if combined.dims()[1] == 1 { combined } else { combined.min_dim(1) };
    (per_pixel.clone().mean(), per_pixel)
}

/// Monodepth2's `get_smooth_loss`: edge-aware first-order smoothness of `disp`
/// `[B, 1, H, W]` weighted by `exp(-|grad img|)` of `img` `[B, 3, H, W]`.
pub fn smooth_loss(disp: Tensor<4>, img: Tensor<4>) -> Tensor<1> {
    let [b, _, h, w] = disp.dims();
    let c = img.dims()[1];
    let dx = |t: Tensor<4>, ch: usize| {
        (t.clone().slice([0..b, 0..ch, 0..h, 0..w - 1]) - t.slice([0..b, 0..ch, 0..h, 1..w])).abs()
    };
    let dy = |t: Tensor<4>, ch: usize| {
        (t.clone().slice([0..b, 0..ch, 0..h - 1, 0..w]) - t.slice([0..b, 0..ch, 1..h, 0..w])).abs()
    };
    let img = img.detach();
    let wx = dx(img.clone(), c).mean_dim(1).neg().exp();
    let wy = dy(img, c).mean_dim(1).neg().exp();
    (dx(disp.clone(), 1) * wx).mean() + (dy(disp, 1) * wy).mean()
}

/// Smoothness as Monodepth2's trainer applies it: on the disparity divided by its per-image
/// mean (`disp / (mean + 1e-7)`), so the term does not favour shrinking the disparity.
pub fn normalised_smooth_loss(disp: Tensor<4>, img: Tensor<4>) -> Tensor<1> {
    let mean = disp.clone().mean_dim(2).mean_dim(3);
    smooth_loss(disp / mean.add_scalar(1e-7), img)
}
