//! Depth supervision (`train --supervision depth|both`): a loss on ground-truth depth where
//! the data set has it (the synthetic world's exact depth, KITTI's projected LiDAR or
//! improved ground truth, a sequence's `depth/`). `depth` trains on it alone (the supervised
//! ceiling of the same network and data); `both` adds it to the self-supervised objective, as
//! the semi-supervised training of Kuznietsov et al. (CVPR 2017) with sparse LiDAR.
//!
//! Two losses: the scale-invariant log error of Eigen et al. (NeurIPS 2014) in the square-root
//! form of BTS and AdaBins, `sqrt(mean(g^2) - lambda mean(g)^2)` with `g = log d - log d*` and
//! lambda 0.85 (Eigen's own lambda is 0.5; 0.85 keeps most of the scale term, so the depth is
//! metric), per image; and BerHu, the reverse Huber of Laina et al. (3DV 2016) on the depth
//! error, threshold a fifth of the batch's largest error. SILog is the default: chosen by
//! measurement (docs/demo.md).

use burn::tensor::Tensor;

use super::scales::{ScaleWeighting, combine_scales};
use crate::geometry::disp_to_depth;
use crate::ops::resize::resize;

/// Whether ground-truth depth enters training (`--supervision`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Supervision {
    /// Self-supervised only (the paper).
    #[default]
    None,
    /// The depth loss alone: no pose network, no source frames.
    Depth,
    /// The self-supervised objective plus the weighted depth loss.
    Both,
}

impl Supervision {
    /// Whether the loss uses the view-synthesis objective (and so the pose network).
    pub fn self_supervised(self) -> bool {
        self != Supervision::Depth
    }

    /// Whether the loss reads ground-truth depth.
    pub fn supervised(self) -> bool {
        self != Supervision::None
    }
}

/// Which loss compares predicted and ground-truth depth (`--supervision-loss`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthLoss {
    /// Eigen et al.'s scale-invariant log error, lambda [`SILOG_LAMBDA`] (BTS's square-root form).
    #[default]
    Silog,
    /// The reverse Huber of Laina et al. on metres.
    Berhu,
}

/// The weight of the scale term in SILog (BTS, AdaBins: `variance_focus` 0.85).
pub const SILOG_LAMBDA: f32 = 0.85;

/// BerHu's threshold as a fraction of the batch's largest absolute error (Laina et al.).
pub const BERHU_FRACTION: f32 = 0.2;

/// The default weight of the depth loss (`--supervision-weight`).
pub const SUPERVISION_WEIGHT: f32 = 1.0;

/// The depth loss of one scale: `depth` and `gt` `[B, 1, H, W]` in metres, `valid` `[B, 1, H, W]`
/// 1 where `gt` counts, else 0. Images without a valid pixel count for nothing; a batch with
/// none gives 0.
pub fn depth_loss(depth: Tensor<4>, gt: Tensor<4>, valid: Tensor<4>, loss: DepthLoss) -> Tensor<1> {
    match loss {
        DepthLoss::Silog => silog(depth, gt, valid, SILOG_LAMBDA),
        DepthLoss::Berhu => berhu(depth, gt, valid),
    }
}

/// Per image `sqrt(mean(g^2) - lambda mean(g)^2)` over its valid pixels (`g = log depth - log
/// gt`), averaged over the images that have one.
pub fn silog(depth: Tensor<4>, gt: Tensor<4>, valid: Tensor<4>, lambda: f32) -> Tensor<1> {
    let [b, c, h, w] = depth.dims();
    let per = |t: Tensor<4>| t.reshape([b, c * h * w]).sum_dim(1).reshape([b]);
    // Invalid pixels compare the prediction with itself (g = 0) and are left out of the counts.
    let gt = gt.clone() * valid.clone() + depth.clone().detach() * (valid.clone().neg().add_scalar(1.0));
    let g = (depth.log() - gt.log()) * valid.clone();
    let count = per(valid);
    let has = count.clone().greater_elem(0.0).float();
    let n = count.clamp_min(1.0);
    let mean = per(g.clone()) / n.clone();
    let mean_sq = per(g.powi_scalar(2)) / n;
    // mean_sq - lambda mean^2 >= (1 - lambda) mean^2 >= 0; the floor keeps sqrt's gradient finite.
    let per_image = (mean_sq - mean.powi_scalar(2).mul_scalar(lambda)).clamp_min(1e-12).sqrt();
    let images = has.clone().sum().clamp_min(1.0);
    (per_image * has).sum() / images
}

/// BerHu on the depth error over the batch's valid pixels: `|x|` up to `c`, `(x^2 + c^2) / 2c`
/// beyond, `c` = [`BERHU_FRACTION`] of the largest `|x|` (not differentiated).
pub fn berhu(depth: Tensor<4>, gt: Tensor<4>, valid: Tensor<4>) -> Tensor<1> {
    let x = ((depth - gt) * valid.clone()).abs();
    let c = x.clone().detach().max().mul_scalar(BERHU_FRACTION).clamp_min(1e-6);
    let [b, ch, h, w] = x.dims();
    let c4 = c.clone().reshape([1, 1, 1, 1]).expand([b, ch, h, w]);
    let over = x.clone().greater(c4.clone()).float();
    let quadratic = (x.clone().powi_scalar(2) + c4.clone().powi_scalar(2)) / c4.mul_scalar(2.0);
    let per_pixel = x.clone() * (over.clone().neg().add_scalar(1.0)) + quadratic * over;
    (per_pixel * valid.clone()).sum() / valid.sum().clamp_min(1.0)
}

/// The depth loss over the decoder's scales: each sigmoid disparity `disps[s]` `[B, 1, H/2^s,
/// W/2^s]` upsampled to the ground truth's `[B, 1, H, W]` (0 = none), decoded with the depth
/// range, compared where `min_depth < gt < max_depth`: the scales summed as the objective's,
/// and the per-scale terms.
pub fn supervised_loss(
    disps: &[Tensor<4>],
    gt: &Tensor<4>,
    (min_depth, max_depth): (f32, f32),
    loss: DepthLoss,
    weighting: ScaleWeighting,
) -> (Tensor<1>, Vec<Tensor<1>>) {
    let [_, _, h, w] = gt.dims();
    let valid = gt.clone().greater_elem(min_depth).float() * gt.clone().lower_elem(max_depth).float();
    let per_scale: Vec<Tensor<1>> = disps
        .iter()
        .map(|disp| {
            let (_, depth) = disp_to_depth(resize(disp.clone(), h, w), min_depth, max_depth);
            depth_loss(depth, gt.clone(), valid.clone(), loss)
        })
        .collect();
    (combine_scales(&per_scale, weighting), per_scale)
}
