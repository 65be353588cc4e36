//! Monodepth2's `PoseDecoder` (with `num_input_features = 1`, two frames predicted): squeeze
//! 1x1 to 256 + ReLU, 3x3 + ReLU, 3x3 + ReLU, 1x1 to 12, spatial mean, x0.01 -> axis-angle and
//! translation of the transform for each of the two frame slots.

use crate::ops::conv::conv2d;
use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

/// Frames predicted per pair (Monodepth2's `num_frames_to_predict_for`).
pub const POSE_FRAMES: usize = 2;

#[derive(Module, Debug)]
pub struct PoseDecoder {
    pub squeeze: Conv2d,
    /// `pose_0`, `pose_1`, `pose_2`.
    pub convs: Vec<Conv2d>,
}

impl PoseDecoder {
    /// `channels`: the encoder's last feature channels.
    pub fn new(channels: usize, device: &Device) -> Self {
        let c3 = |cin, cout| {
            Conv2dConfig::new([cin, cout], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device)
        };
        Self {
            squeeze: Conv2dConfig::new([channels, 256], [1, 1]).init(device),
            convs: vec![c3(256, 256), c3(256, 256), Conv2dConfig::new([256, 6 * POSE_FRAMES], [1, 1]).init(device)],
        }
    }

    /// The encoder's last feature `[B, C, h, w]` -> `(axisangle, translation)`, each
    /// `[B, POSE_FRAMES, 3]`.
    pub fn forward(&self, last: Tensor<4>) -> (Tensor<3>, Tensor<3>) {
        let mut x = relu(conv2d(&self.squeeze, last));
        for (i, c) in self.convs.iter().enumerate() {
            x = conv2d(c, x);
            if i + 1 < self.convs.len() {
                x = relu(x);
            }
        }
        let b = x.dims()[0];
        let out = x.mean_dim(3).mean_dim(2).mul_scalar(0.01).reshape([b, POSE_FRAMES, 6]);
        (out.clone().slice([0..b, 0..POSE_FRAMES, 0..3]), out.slice([0..b, 0..POSE_FRAMES, 3..6]))
    }
}
