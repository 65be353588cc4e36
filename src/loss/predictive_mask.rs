//! Monodepth2's predictive-mask baseline (`--predictive_mask`; Zhou et al.'s explainability
//! mask, CVPR 2017): a second decoder predicts one mask per source frame, each source's
//! reprojection error is multiplied by its mask, and `0.2 BCE(mask, 1)` keeps the masks from
//! falling to zero. It replaces auto-masking (Monodepth2 asserts `--disable_automasking`).

use burn::tensor::Tensor;

use crate::ops::resize::resize;

/// The weight of the term pushing the mask to 1 (Monodepth2's `0.2 * nn.BCELoss()`).
pub const MASK_WEIGHT: f32 = 0.2;

/// PyTorch's `BCELoss` clamps its logarithms at -100 (a mask of exactly 0 costs 100).
const LOG_FLOOR: f32 = -100.0;

/// The mask of one scale, `[B, S, h, w]`, at the loss's `h x w` (Monodepth2 upsamples it
/// bilinearly, as the disparity, unless `--v1_multiscale`).
pub fn at_size(mask: &Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    let [_, _, mh, mw] = mask.dims();
    if (mh, mw) == (h, w) { mask.clone() } else { resize(mask.clone(), h, w) }
}

/// Each source's reprojection error `[B, 1, H, W]` times its mask, channel `i` of `mask`
/// `[B, S, H, W]` (`reprojection_losses *= mask`).
pub fn apply(reprojection: Vec<Tensor<4>>, mask: &Tensor<4>) -> Vec<Tensor<4>> {
    let [b, s, h, w] = mask.dims();
    assert_eq!(reprojection.len(), s, "one mask per source frame");
    reprojection.into_iter().enumerate().map(|(i, e)| e * mask.clone().slice([0..b, i..i + 1, 0..h, 0..w])).collect()
}

/// `MASK_WEIGHT x BCE(mask, 1)`: the mean of `-max(ln mask, -100)` over every element, times
/// 0.2, `[1]`.
pub fn regularisation(mask: &Tensor<4>) -> Tensor<1> {
    mask.clone().log().clamp_min(LOG_FLOOR).neg().mean().mul_scalar(MASK_WEIGHT)
}
