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
        Self::with_inputs(channels, 1, POSE_FRAMES, device)
    }

    /// The encoder's last feature `[B, C, h, w]` -> `(axisangle, translation)`, each
    /// `[B, frames, 3]`.
    pub fn forward(&self, last: Tensor<4>) -> (Tensor<3>, Tensor<3>) {
        self.forward_features(&[last])
    }
}

/// A pose head's output map `[B, 6 n, h, w]` -> its spatial mean x0.01 as `(axisangle,
/// translation)`, each `[B, n, 3]` (Monodepth2's `0.01 * out.mean(3).mean(2).view(-1, n, 1, 6)`).
fn pose_outputs(x: Tensor<4>) -> (Tensor<3>, Tensor<3>) {
    let [b, c, _, _] = x.dims();
    let n = c / 6;
    let out = x.mean_dim(3).mean_dim(2).mul_scalar(0.01).reshape([b, n, 6]);
    (out.clone().slice([0..b, 0..n, 0..3]), out.slice([0..b, 0..n, 3..6]))
}

/// `last` (a pose network's last 1x1 convolution, `6 x slots` outputs, the translation at
/// `6 slot + 3 ..`) with its bias set so that, before its input's contribution, slot `i`
/// predicts `translations[i]` metres after the x0.01 and the `gain`.
pub fn translation_bias(last: Conv2d, translations: &[[f32; 3]], gain: f32) -> Conv2d {
    let per_unit = 0.01 * gain;
    let bias = last.bias.map(|b| {
        b.map(|t| {
            let mut values = vec![0.0f32; t.dims()[0]];
            for (slot, tr) in translations.iter().enumerate().take(values.len() / 6) {
                for k in 0..3 {
                    values[slot * 6 + 3 + k] = tr[k] / per_unit;
                }
            }
            Tensor::from_floats(values.as_slice(), &t.device()).set_require_grad(t.is_require_grad())
        })
    });
    Conv2d { bias, ..last }
}

impl PoseDecoder {
    /// Monodepth2's `PoseDecoder(num_ch_enc, num_input_features = inputs,
    /// num_frames_to_predict_for = frames)`: each of `inputs` feature maps squeezed (the one
    /// 1x1 convolution, shared) and concatenated, then the same three convolutions to
    /// `6 x frames` (`pose_model_type shared`: the depth encoder's features of each frame).
    pub fn with_inputs(channels: usize, inputs: usize, frames: usize, device: &Device) -> Self {
        let c3 = |cin, cout| {
            Conv2dConfig::new([cin, cout], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device)
        };
        Self {
            squeeze: Conv2dConfig::new([channels, 256], [1, 1]).init(device),
            convs: vec![c3(inputs * 256, 256), c3(256, 256), Conv2dConfig::new([256, 6 * frames], [1, 1]).init(device)],
        }
    }

    /// The transforms this decoder predicts per input (its last layer's `6 x frames`).
    pub fn frames(&self) -> usize {
        self.convs.last().expect("three convolutions").weight.dims()[0] / 6
    }

    /// Several frames' last features `[B, C, h, w]` -> `(axisangle, translation)`, each
    /// `[B, frames, 3]` (each squeezed + ReLU, concatenated on channels, as Monodepth2).
    pub fn forward_features(&self, lasts: &[Tensor<4>]) -> (Tensor<3>, Tensor<3>) {
        let squeezed: Vec<Tensor<4>> = lasts.iter().map(|f| relu(conv2d(&self.squeeze, f.clone()))).collect();
        let mut x = Tensor::cat(squeezed, 1);
        for (i, c) in self.convs.iter().enumerate() {
            x = conv2d(c, x);
            if i + 1 < self.convs.len() {
                x = relu(x);
            }
        }
        pose_outputs(x)
    }
}

/// Monodepth2's `PoseCNN` (`pose_model_type posecnn`, after Wang et al. 2018): seven strided
/// convolutions with ReLU on the stacked frames (3 x frames channels to 16, 32, 64, 128,
/// 256, 256, 256; kernels 7, 5, then 3), a 1x1 convolution to `6 x (frames - 1)`, the spatial
/// mean, x0.01. Its translation is in units of the depth's mean inverse: the objective
/// multiplies it by the mean inverse depth of each scale (Monodepth2's
/// `generate_images_pred`).
#[derive(Module, Debug)]
pub struct PoseCnn {
    pub convs: Vec<Conv2d>,
    pub pose_conv: Conv2d,
    /// Average-pooling factor of the input (`NetConfig::pose_input_scale`).
    #[module(skip)]
    pub input_scale: usize,
    /// Multiplies the translation (`NetConfig::translation_gain`).
    #[module(skip)]
    pub translation_gain: f32,
}

impl PoseCnn {
    /// The network on `frames` stacked frames, predicting `frames - 1` transforms, its input
    /// pooled by `input_scale`, its translation times `translation_gain`.
    pub fn new(frames: usize, input_scale: usize, translation_gain: f32, device: &Device) -> Self {
        let layers =
            [(3 * frames, 16, 7), (16, 32, 5), (32, 64, 3), (64, 128, 3), (128, 256, 3), (256, 256, 3), (256, 256, 3)];
        let conv = |(cin, cout, k): (usize, usize, usize)| {
            Conv2dConfig::new([cin, cout], [k, k])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
                .init(device)
        };
        Self {
            convs: layers.into_iter().map(conv).collect(),
            pose_conv: Conv2dConfig::new([256, 6 * (frames - 1)], [1, 1]).init(device),
            input_scale,
            translation_gain,
        }
    }

    /// Stacked frames `[B, 3 x frames, H, W]` -> `(axisangle, translation)`, each
    /// `[B, frames - 1, 3]`.
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<3>, Tensor<3>) {
        let mut x = if self.input_scale > 1 {
            let k = [self.input_scale, self.input_scale];
            burn::tensor::module::avg_pool2d(x, burn::tensor::ops::AvgPoolOptions::new(k))
        } else {
            x
        };
        for c in &self.convs {
            x = relu(conv2d(c, x));
        }
        let (aa, t) = pose_outputs(conv2d(&self.pose_conv, x));
        (aa, if self.translation_gain == 1.0 { t } else { t.mul_scalar(self.translation_gain) })
    }
}
