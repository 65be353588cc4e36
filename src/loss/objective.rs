//! The multi-scale self-supervised view-synthesis objective of Monodepth2 / SwinDepth:
//! for each decoder scale, the disparity is upsampled to the input resolution, turned into
//! depth, back-projected, projected into every source frame, the sources are warped into
//! the target view, and the per-pixel minimum reprojection error (with auto-masking) plus
//! edge-aware smoothness is the loss at that scale.

use burn::tensor::Tensor;
use rand::Rng;

use super::feature_metric::feature_error;
use super::{ReprojectionOptions, l1_error, min_reprojection, normalised_smooth_loss, photometric_error};
use crate::geometry::{DEPTH_RANGE, disp_to_depth};
use crate::ops::grid_sample::grid_sample_border;
use crate::ops::projection::project_depth;
use crate::ops::resize::resize;

pub use super::scales::{ScaleWeighting, Scales, combine_scales, combine_scales_at};

/// Options of the objective (Monodepth2's defaults).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObjectiveOptions {
    pub min_depth: f32,
    pub max_depth: f32,
    /// Weight of the smoothness term at scale 0; scale `s` uses `smoothness / 2^s`.
    pub smoothness: f32,
    pub reprojection: ReprojectionOptions,
    pub scale_weighting: ScaleWeighting,
    /// Known camera motion (beyond the paper; off by default).
    #[serde(default)]
    pub motion: super::velocity::Motion,
    /// Weight of the velocity loss with `Motion::Velocity`.
    #[serde(default = "velocity_weight")]
    pub velocity_weight: f32,
    /// Ground-truth depth in the loss (beyond the paper; off by default).
    #[serde(default)]
    pub supervision: super::supervision::Supervision,
    /// Which depth loss with `supervision`.
    #[serde(default)]
    pub supervision_loss: super::supervision::DepthLoss,
    /// Weight of the depth loss (with `Supervision::Both`, against the objective's).
    #[serde(default = "supervision_weight")]
    pub supervision_weight: f32,
    /// Weight of FeatDepth's feature-metric error beside the photometric one (0: off).
    #[serde(default)]
    pub feature_metric: f32,
    /// A source's transform is known in metres (the calibrated stereo pair's): the depth is
    /// metric.
    #[serde(default)]
    pub known_baseline: bool,
    /// The L1 error alone instead of 0.85 SSIM + 0.15 L1 (Monodepth2's `--no_ssim`).
    #[serde(default)]
    pub no_ssim: bool,
    /// Which decoder scales the view-synthesis loss uses (Monodepth2's `--scales`).
    #[serde(default)]
    pub scales: Scales,
    /// Each scale's loss at that scale's own resolution, its disparity not upsampled
    /// (Monodepth2's `--v1_multiscale`, Monodepth1's way).
    #[serde(default)]
    pub v1_multiscale: bool,
    /// Monodepth2's predictive-mask baseline (`--predictive_mask`, [`super::predictive_mask`]):
    /// a decoder's mask per source multiplies its error; needs auto-masking disabled.
    #[serde(default)]
    pub predictive_mask: bool,
}

fn supervision_weight() -> f32 {
    super::supervision::SUPERVISION_WEIGHT
}

impl ObjectiveOptions {
    /// Whether the depth is metric (known motion or ground truth in the loss) rather than up
    /// to scale: metric depth is scored without median scaling.
    pub fn is_metric(&self) -> bool {
        self.motion.is_metric() || self.supervision.supervised() || self.known_baseline
    }
}

fn velocity_weight() -> f32 {
    super::velocity::VELOCITY_WEIGHT
}

impl Default for ObjectiveOptions {
    fn default() -> Self {
        Self {
            min_depth: DEPTH_RANGE.0,
            max_depth: DEPTH_RANGE.1,
            smoothness: 1e-3,
            reprojection: ReprojectionOptions::default(),
            scale_weighting: ScaleWeighting::Official,
            motion: super::velocity::Motion::None,
            velocity_weight: super::velocity::VELOCITY_WEIGHT,
            supervision: super::supervision::Supervision::None,
            supervision_loss: super::supervision::DepthLoss::Silog,
            supervision_weight: super::supervision::SUPERVISION_WEIGHT,
            feature_metric: 0.0,
            known_baseline: false,
            no_ssim: false,
            scales: Scales::ALL,
            v1_multiscale: false,
            predictive_mask: false,
        }
    }
}

/// The images and cameras of one batch.
#[derive(Clone)]
pub struct Frames {
    /// Target frame `[B, 3, H, W]` (un-augmented).
    pub target: Tensor<4>,
    /// Target frame resized to each decoder scale, `[B, 3, H/2^s, W/2^s]` (for smoothness).
    pub target_scaled: Vec<Tensor<4>>,
    /// Source frames `[B, 3, H, W]`.
    pub sources: Vec<Tensor<4>>,
    /// With `v1_multiscale`, the sources at scales 1.. (`sources_scaled[s - 1][i]`,
    /// `[B, 3, H/2^s, W/2^s]`); empty otherwise.
    pub sources_scaled: Vec<Vec<Tensor<4>>>,
    /// Intrinsics at the full resolution and their inverse, `[B, 4, 4]`.
    pub k: Tensor<3>,
    pub inv_k: Tensor<3>,
    /// `k` and `inv_k` are learned ([`crate::model::intrinsics`]): the warp differentiates
    /// through both.
    pub learned_k: bool,
    /// With the feature-metric loss, the feature network's maps of the target and of each
    /// source, `[B, C, H, W]` (not differentiated).
    pub features: Option<FrameFeatures>,
}

/// The feature maps of a batch's frames ([`crate::model::feature::FeatureNet`]).
#[derive(Clone)]
pub struct FrameFeatures {
    pub target: Tensor<4>,
    pub sources: Vec<Tensor<4>>,
}

/// The loss and the per-scale terms.
pub struct ObjectiveOutput {
    pub total: Tensor<1>,
    pub per_scale: Vec<Tensor<1>>,
}

/// Evaluates the objective. `disps[s]` is the sigmoid disparity at scale `s`,
/// `[B, 1, H/2^s, W/2^s]`; `poses[i]` maps target-camera points into source `i`'s camera
/// (`[B, 4, 4]`, Monodepth2's `cam_T_cam`).
pub fn objective(
    disps: &[Tensor<4>],
    poses: &[Tensor<3>],
    frames: &Frames,
    opts: &ObjectiveOptions,
    rng: &mut impl Rng,
) -> ObjectiveOutput {
    objective_with(disps, poses, frames, opts, rng, Extras::default())
}

/// What a training step may bring beyond the networks' disparities and poses (Monodepth2's
/// ablations).
#[derive(Clone, Copy, Default)]
pub struct Extras<'a> {
    /// The predictive masks (`masks[s]`: the mask decoder's scale `s`, `[B, sources,
    /// H/2^s, W/2^s]`): each source's error times its mask, plus `0.2 BCE(mask, 1)` in each
    /// scale's term ([`super::predictive_mask`]).
    pub masks: Option<&'a [Tensor<4>]>,
    /// The first this many poses have their translation in units of the depth's mean
    /// inverse (PoseCNN's): at each scale it is multiplied by the mean inverse depth of
    /// that scale's depth ([`translations_by_mean_inverse_depth`]).
    pub depth_scaled_poses: usize,
}

/// [`objective`] with Monodepth2's ablations' extras.
pub fn objective_with(
    disps: &[Tensor<4>],
    poses: &[Tensor<3>],
    frames: &Frames,
    opts: &ObjectiveOptions,
    rng: &mut impl Rng,
    extras: Extras<'_>,
) -> ObjectiveOutput {
    assert_eq!(poses.len(), frames.sources.len(), "objective: one pose per source frame");
    let masks = extras.masks;
    assert!(masks.is_none_or(|m| m.len() == disps.len()), "objective: one mask per scale");
    assert_eq!(disps.len(), frames.target_scaled.len(), "objective: one target per scale");
    let error = |pred: Tensor<4>, target: Tensor<4>| {
        if opts.no_ssim { l1_error(pred, target) } else { photometric_error(pred, target) }
    };
    // The un-warped sources compete in the minimum (auto-masking); they do not depend on the
    // networks, so they are computed once for all scales (once per scale with
    // `v1_multiscale`, at each scale's resolution).
    let identity_at = |scale: usize| -> Option<Vec<Tensor<4>>> {
        if opts.reprojection.disable_automasking {
            return None;
        }
        let level = frames.at_scale(scale, opts.v1_multiscale);
        let id = level.sources.iter().map(|s| error(s.clone(), level.target.clone()));
        // With the feature-metric loss, the un-warped sources' errors carry its term too.
        Some(match &frames.features {
            Some(f) => id
                .zip(&f.sources)
                .map(|(e, s)| e + feature_error(s.clone(), f.target.clone()).mul_scalar(opts.feature_metric))
                .collect(),
            None => id.collect(),
        })
    };
    let shared_identity = (!opts.v1_multiscale).then(|| identity_at(0)).flatten();
    let mut per_scale = Vec::with_capacity(disps.len());
    let mut used = Vec::with_capacity(disps.len());
    for (scale, disp) in disps.iter().enumerate() {
        if !opts.scales.contains(scale) {
            continue;
        }
        let level = frames.at_scale(scale, opts.v1_multiscale);
        let [_, _, h, w] = level.target.dims();
        let full = if opts.v1_multiscale { disp.clone() } else { resize(disp.clone(), h, w) };
        let (_, depth) = disp_to_depth(full, opts.min_depth, opts.max_depth);
        let scaled;
        let poses = match extras.depth_scaled_poses {
            0 => poses,
            n => {
                scaled = [translations_by_mean_inverse_depth(&poses[..n], &depth), poses[n..].to_vec()].concat();
                &scaled[..]
            }
        };
        let reprojection: Vec<Tensor<4>> = (0..poses.len())
            .map(|i| {
                let grid = warp_grid(&depth, &poses[i], &level);
                let e = error(grid_sample_border(level.sources[i].clone(), grid.clone()), level.target.clone());
                match &frames.features {
                    Some(f) => {
                        let warped = grid_sample_border(f.sources[i].clone(), grid);
                        e + feature_error(warped, f.target.clone()).mul_scalar(opts.feature_metric)
                    }
                    None => e,
                }
            })
            .collect();
        let identity = if opts.v1_multiscale { identity_at(scale) } else { shared_identity.clone() };
        let (reprojection, mask_loss) = match masks {
            Some(masks) => {
                let mask = super::predictive_mask::at_size(&masks[scale], h, w);
                let loss = super::predictive_mask::regularisation(&mask);
                (super::predictive_mask::apply(reprojection, &mask), Some(loss))
            }
            None => (reprojection, None),
        };
        let (reproj_loss, _) = min_reprojection(reprojection, identity, opts.reprojection, rng);
        let smooth = normalised_smooth_loss(disp.clone(), frames.target_scaled[scale].clone());
        let term = reproj_loss + smooth.mul_scalar(opts.smoothness / (1u32 << scale) as f32);
        per_scale.push(match mask_loss {
            Some(m) => term + m,
            None => term,
        });
        used.push(scale);
    }
    let total = combine_scales_at(&per_scale, &used, opts.scale_weighting);
    ObjectiveOutput { total, per_scale }
}

/// PoseCNN's poses made metric-free at one scale (Monodepth2's `generate_images_pred` with
/// `posecnn`: `translation * mean_inv_depth` before `transformation_from_parameters`): each
/// transform's translation column times the mean over pixels of `1 / depth` (`depth` `[B, 1,
/// H, W]`, per batch element). Scaling the translation before the (inverted or not)
/// transform scales its translation column, so the matrices are scaled here.
pub fn translations_by_mean_inverse_depth(poses: &[Tensor<3>], depth: &Tensor<4>) -> Vec<Tensor<3>> {
    let b = depth.dims()[0];
    let m = depth.clone().recip().mean_dim(3).mean_dim(2).reshape([b, 1, 1]);
    let mut column = [[0.0f32; 4]; 4];
    for row in column.iter_mut().take(3) {
        row[3] = 1.0;
    }
    let column = Tensor::<3>::from_data(burn::tensor::TensorData::new(column.concat(), [1, 4, 4]), &depth.device());
    // T + T * E * (m - 1): the translation column times m, the rest kept.
    let factor = column * m.sub_scalar(1.0);
    poses.iter().map(|t| t.clone() + t.clone() * factor.clone()).collect()
}

impl Frames {
    /// The frames the loss at decoder scale `scale` compares: the full-resolution ones, or
    /// with `v1_multiscale` the target, sources and intrinsics at that scale (Monodepth2's
    /// `source_scale = scale`: `K` with its first two rows divided by `2^s`); borrowed where
    /// they are the frames themselves.
    pub fn at_scale(&self, scale: usize, v1_multiscale: bool) -> std::borrow::Cow<'_, Frames> {
        if !v1_multiscale || scale == 0 {
            return std::borrow::Cow::Borrowed(self);
        }
        let b = self.k.dims()[0];
        let f = 1.0 / (1u32 << scale) as f64;
        let s = [[f, 0.0, 0.0, 0.0], [0.0, f, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let inv = [[1.0 / f, 0.0, 0.0, 0.0], [0.0, 1.0 / f, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let device = self.k.device();
        let s = crate::geometry::mat4_tensor(&vec![s; b], &device);
        let inv = crate::geometry::mat4_tensor(&vec![inv; b], &device);
        std::borrow::Cow::Owned(Frames {
            target: self.target_scaled[scale].clone(),
            target_scaled: self.target_scaled.clone(),
            sources: self.sources_scaled[scale - 1].clone(),
            sources_scaled: Vec::new(),
            k: s.matmul(self.k.clone()),
            inv_k: self.inv_k.clone().matmul(inv),
            learned_k: self.learned_k,
            features: self.features.clone(),
        })
    }
}

/// Monodepth2's `identity_selection` (its `automask` images): 1 where the best warped source
/// beats every un-warped one, the pixels the per-pixel minimum's auto-masking keeps, `[B, 1,
/// H, W]`, for the target's `depth` `[B, 1, H, W]` (without the tie-breaking noise).
pub fn automask(depth: &Tensor<4>, poses: &[Tensor<3>], frames: &Frames) -> Tensor<4> {
    let min = |errors: Vec<Tensor<4>>| Tensor::cat(errors, 1).min_dim(1);
    let warped = frames.sources.iter().zip(poses).map(|(source, pose)| warp_error(depth, source, pose, frames));
    let identity = frames.sources.iter().map(|s| photometric_error(s.clone(), frames.target.clone()));
    min(warped.collect()).lower(min(identity.collect())).float()
}

/// The photometric error `[B, 1, H, W]` of `source` warped into the target view by the target's
/// `depth` `[B, 1, H, W]` and `pose` (target camera into the source's, `[B, 4, 4]`).
pub fn warp_error(depth: &Tensor<4>, source: &Tensor<4>, pose: &Tensor<3>, frames: &Frames) -> Tensor<4> {
    photometric_error(grid_sample_border(source.clone(), warp_grid(depth, pose, frames)), frames.target.clone())
}

/// Where each target pixel lands in a source view, `[B, H, W, 2]` in grid_sample's [-1, 1]
/// coordinates, for the target's `depth` `[B, 1, H, W]` and `pose` (target camera into the
/// source's, `[B, 4, 4]`).
pub fn warp_grid(depth: &Tensor<4>, pose: &Tensor<3>, frames: &Frames) -> Tensor<4> {
    let b = depth.dims()[0];
    // Monodepth2's Project3D matrix P = (K T)[:3, :], then the fused projection. The fused
    // projection treats its inverse intrinsics as calibration (no gradient): learned ones
    // are folded into P instead, P = (K T K^-1)[:3, :] on the pixel grid scaled by depth,
    // the same points.
    let (inv_k, p) = if frames.learned_k {
        let eye = crate::geometry::mat4_tensor(&vec![crate::geometry::mat4_identity(); b], &depth.device());
        (eye, frames.k.clone().matmul(pose.clone()).matmul(frames.inv_k.clone()))
    } else {
        (frames.inv_k.clone(), frames.k.clone().matmul(pose.clone()))
    };
    project_depth(depth.clone(), inv_k, p.slice([0..b, 0..3, 0..4]))
}
