//! Monodepth2's edge-aware first-order disparity smoothness.

use burn::tensor::Tensor;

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
