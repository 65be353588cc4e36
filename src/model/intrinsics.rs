//! Learned camera intrinsics (`train --intrinsics learn`), as Gordon et al. (ICCV 2019, "Depth
//! from Videos in the Wild"; their `intrinsics_utils`): per camera, the focal lengths are a
//! softplus times the training width and the principal point an offset from the centre.
//!
//! Beyond their parametrisation: both focal lengths are scaled by the width (theirs: `fy` by
//! the height), so that a fresh camera has square pixels whatever the aspect ratio. A
//! horizontally flipped sample sees the mirrored principal point (`cx -> W - cx`).

use burn::module::{Module, Param};
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Int, Tensor, TensorData};

/// The camera parameters `[N, 4]` of `N` cameras, unconstrained: `fx = softplus(a) W`,
/// `fy = softplus(b) W`, `cx = (1/2 + c) W`, `cy = (1/2 + d) H` at the training size `W x H`.
#[derive(Module, Debug)]
pub struct LearnedIntrinsics {
    pub raw: Param<Tensor<2>>,
}

/// `softplus^-1(y) = ln(e^y - 1)`, for `y > 0`.
fn inverse_softplus(y: f64) -> f64 {
    if y > 30.0 { y } else { y.exp_m1().ln() }
}

impl LearnedIntrinsics {
    /// Cameras starting at `initial` (`fx, fy, cx, cy` in pixels of the training size
    /// `width x height`), one per entry.
    pub fn new(initial: &[[f64; 4]], width: usize, height: usize, device: &Device) -> Self {
        let (w, h) = (width as f64, height as f64);
        let values: Vec<f32> = initial
            .iter()
            .flat_map(|&[fx, fy, cx, cy]| {
                [inverse_softplus(fx / w), inverse_softplus(fy / w), cx / w - 0.5, cy / h - 0.5].map(|v| v as f32)
            })
            .collect();
        let raw = Tensor::from_data(TensorData::new(values, [initial.len(), 4]), device);
        Self { raw: Param::from_tensor(raw) }
    }

    /// The number of cameras.
    pub fn cameras(&self) -> usize {
        self.raw.lazy_shape().dims::<2>()[0]
    }

    /// The current `(fx, fy, cx, cy)` of every camera in pixels of the training size.
    pub fn values(&self, width: usize, height: usize) -> Vec<[f64; 4]> {
        let raw = self.raw.val().into_data().convert::<f32>().try_to_vec::<f32>().expect("float32 intrinsics");
        let (w, h) = (width as f64, height as f64);
        let sp = |x: f32| (x as f64).exp().ln_1p();
        raw.chunks(4).map(|r| [sp(r[0]) * w, sp(r[1]) * w, (0.5 + r[2] as f64) * w, (0.5 + r[3] as f64) * h]).collect()
    }

    /// The intrinsics of a batch and their inverse, `[B, 4, 4]` each, differentiable with
    /// respect to the parameters: sample `i` has camera `camera[i]`, mirrored when
    /// `flipped[i]`.
    pub fn matrices(&self, camera: &[usize], flipped: &[bool], width: usize, height: usize) -> (Tensor<3>, Tensor<3>) {
        let b = camera.len();
        let raw = self.raw.val();
        let device = raw.device();
        let index = Tensor::<1, Int>::from_data(
            TensorData::new(camera.iter().map(|&c| c as i64).collect::<Vec<_>>(), [b]),
            &device,
        );
        let rows = raw.select(0, index);
        let (w, h) = (width as f32, height as f32);
        let col = |j: usize| rows.clone().slice([0..b, j..j + 1]);
        let fx = softplus(col(0), 1.0).mul_scalar(w);
        let fy = softplus(col(1), 1.0).mul_scalar(w);
        let sign: Vec<f32> = flipped.iter().map(|&f| if f { -1.0 } else { 1.0 }).collect();
        let sign = Tensor::<2>::from_data(TensorData::new(sign, [b, 1]), &device);
        let cx = (col(2) * sign).add_scalar(0.5).mul_scalar(w);
        let cy = col(3).add_scalar(0.5).mul_scalar(h);
        let zero = Tensor::<2>::zeros([b, 1], &device);
        let one = Tensor::<2>::ones([b, 1], &device);
        let (z, o) = (|| zero.clone(), || one.clone());
        let k = Tensor::cat(
            vec![
                fx.clone(),
                z(),
                cx.clone(),
                z(),
                z(),
                fy.clone(),
                cy.clone(),
                z(),
                z(),
                z(),
                o(),
                z(),
                z(),
                z(),
                z(),
                o(),
            ],
            1,
        );
        let (ifx, ify) = (fx.clone().recip(), fy.clone().recip());
        let inv = Tensor::cat(
            vec![ifx.clone(), z(), -(cx / fx), z(), z(), ify, -(cy / fy), z(), z(), z(), o(), z(), z(), z(), z(), o()],
            1,
        );
        (k.reshape([b, 4, 4]), inv.reshape([b, 4, 4]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_where_asked_and_inverts() {
        let device = Device::flex();
        let init = [[200.0, 210.0, 100.0, 40.0], [150.0, 150.0, 120.0, 30.0]];
        let cams = LearnedIntrinsics::new(&init, 224, 64, &device);
        for (got, want) in cams.values(224, 64).iter().zip(&init) {
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-3, "{got:?} vs {want:?}");
            }
        }
        let (k, inv) = cams.matrices(&[1, 0, 1], &[false, false, true], 224, 64);
        let k = k.into_data().try_to_vec::<f32>().unwrap();
        let prod = Tensor::<3>::from_data(TensorData::new(k.clone(), [3, 4, 4]), &device).matmul(inv);
        let eye = prod.into_data().try_to_vec::<f32>().unwrap();
        for (i, v) in eye.iter().enumerate() {
            let want = if i % 16 % 5 == 0 { 1.0 } else { 0.0 };
            assert!((v - want).abs() < 1e-5, "K K^-1 [{i}] = {v}");
        }
        // Sample 0: camera 1; sample 2: camera 1 mirrored (cx -> W - cx).
        assert!((k[0] - 150.0).abs() < 1e-3 && (k[2] - 120.0).abs() < 1e-3);
        assert!((k[16] - 200.0).abs() < 1e-3 && (k[16 + 5] - 210.0).abs() < 1e-3);
        assert!((k[32 + 2] - (224.0 - 120.0)).abs() < 1e-3, "mirrored cx {}", k[34]);
    }
}
