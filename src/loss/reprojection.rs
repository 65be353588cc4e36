//! Monodepth2's per-pixel minimum reprojection with auto-masking: the errors of the warped
//! sources compete with those of the un-warped sources (plus tie-breaking noise).

use burn::tensor::{Tensor, TensorData};
use rand::Rng;
use rand_distr::StandardNormal;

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
