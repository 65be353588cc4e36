//! FeatDepth's feature-metric loss (Shu et al., ECCV 2020): the warped source's features
//! against the target's, beside the photometric error, so that a depth tens of pixels off in
//! a textureless region still has a gradient towards the truth; and the loss that trains the
//! feature network ([`crate::model::feature::FeatureNet`]): reconstruction, plus the
//! discriminative term (large first-order feature gradients where the image gradient is
//! small, weighted `exp(-|grad I|)`) and the convergent term (small second-order gradients:
//! smooth, wide basins), as the paper's equations; the weights 1e-3 of both are the paper's.

use burn::tensor::Tensor;

use super::smoothness::gradients;

/// FeatDepth's weights of the discriminative and convergent terms.
pub const DISCRIMINATIVE_WEIGHT: f32 = 1e-3;
pub const CONVERGENT_WEIGHT: f32 = 1e-3;

/// The feature-metric error per pixel, `[B, 1, H, W]`: the mean over channels of
/// `|a - b|` for feature maps `[B, C, H, W]`.
pub fn feature_error(a: Tensor<4>, b: Tensor<4>) -> Tensor<4> {
    (a - b).abs().mean_dim(1)
}

/// The discriminative term `-mean(exp(-|d I|) |d phi|)` over x and y (`|.|` averaged over
/// channels) of features `[B, C, H, W]` and their image `[B, 3, H, W]`.
pub fn discriminative(features: Tensor<4>, image: Tensor<4>) -> Tensor<1> {
    let (ix, iy) = gradients(image.detach());
    let (fx, fy) = gradients(features);
    let term = |f: Tensor<4>, i: Tensor<4>| (f.abs().mean_dim(1) * i.abs().mean_dim(1).neg().exp()).mean();
    (term(fx, ix) + term(fy, iy)).neg()
}

/// The convergent term `mean(|d2 phi / dx2|) + mean(|d2 phi / dy2|)`.
pub fn convergent(features: Tensor<4>) -> Tensor<1> {
    let (fx, fy) = gradients(features);
    let (fxx, _) = gradients(fx);
    let (_, fyy) = gradients(fy);
    fxx.abs().mean() + fyy.abs().mean()
}

/// The feature network's loss on images `[B, 3, H, W]`: `mean |recon - image|` plus the
/// weighted discriminative and convergent terms of its features.
pub fn feature_net_loss(features: Tensor<4>, recon: Tensor<4>, image: Tensor<4>) -> Tensor<1> {
    let rec = (recon - image.clone()).abs().mean();
    rec + discriminative(features.clone(), image).mul_scalar(DISCRIMINATIVE_WEIGHT)
        + convergent(features).mul_scalar(CONVERGENT_WEIGHT)
}
