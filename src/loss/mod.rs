//! The self-supervised losses of Monodepth2, used unchanged by SwinDepth: the photometric
//! error `0.85 SSIM + 0.15 L1` (the fused kernel and its composed reference live in
//! [`crate::ops::photometric`]), per-pixel minimum reprojection with auto-masking
//! (`reprojection`), edge-aware smoothness (`smoothness`), the multi-scale view-synthesis
//! objective that combines them (`objective`), known motion as supervision (`velocity`) and
//! ground-truth depth as supervision (`supervision`), FeatDepth's feature-metric loss
//! (`feature_metric`), Monodepth2's predictive-mask baseline (`predictive_mask`).
//! For ImageNet pretraining of the encoder: label-smoothed cross-entropy and top-k hits
//! (`classification`).

pub mod classification;
pub mod feature_metric;
pub mod objective;
pub mod predictive_mask;
pub mod reprojection;
pub mod scales;
pub mod smoothness;
pub mod supervision;
pub mod velocity;

pub use crate::ops::photometric::{C1, C2, SSIM_WEIGHT, l1_error, photometric_error, ssim};
pub use reprojection::{IDENTITY_NOISE, ReprojectionOptions, min_reprojection};
pub use smoothness::{normalised_smooth_loss, smooth_loss};
