//! Monodepth2's edge-aware first-order disparity smoothness.

use burn::tensor::Tensor;

/// Monodepth2's `get_smooth_loss`: edge-aware first-order smoothness of `disp`
/// `[B, 1, H, W]` weighted by `exp(-|grad img|)` of `img` `[B, 3, H, W]`.
pub fn smooth_loss(disp: Tensor<4>, img: Tensor<4>) -> Tensor<1> {
    let (ix, iy) = gradients(img.detach());
    let wx = ix.abs().mean_dim(1).neg().exp();
    let wy = iy.abs().mean_dim(1).neg().exp();
    let (dx, dy) = gradients(disp);
    (dx.abs() * wx).mean() + (dy.abs() * wy).mean()
}

/// First differences along x and y of `t` `[B, C, H, W]` (`t[x] - t[x + 1]`): `[B, C, H, W-1]`
/// and `[B, C, H-1, W]` (the smoothness's and the feature-metric terms' gradients).
pub fn gradients(t: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
    let [b, c, h, w] = t.dims();
    let dx = t.clone().slice([0..b, 0..c, 0..h, 0..w - 1]) - t.clone().slice([0..b, 0..c, 0..h, 1..w]);
    let dy = t.clone().slice([0..b, 0..c, 0..h - 1, 0..w]) - t.slice([0..b, 0..c, 1..h, 0..w]);
    (dx, dy)
}

/// Smoothness as Monodepth2's trainer applies it: on the disparity divided by its per-image
/// mean (`disp / (mean + 1e-7)`), so the term does not favour shrinking the disparity.
pub fn normalised_smooth_loss(disp: Tensor<4>, img: Tensor<4>) -> Tensor<1> {
    let mean = disp.clone().mean_dim(2).mean_dim(3);
    smooth_loss(disp / mean.add_scalar(1e-7), img)
}
