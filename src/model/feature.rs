//! The feature network of FeatDepth (Shu et al., ECCV 2020, its `FeatureNet`), small: an
//! encoder-decoder without skip connections that reconstructs its input image; its last
//! hidden map at the input's resolution is the feature map the feature-metric loss compares
//! (`train --feature-metric W`). Trained by its own loss (reconstruction with FeatDepth's
//! discriminative and convergent terms, `loss::feature_metric`), so that its features
//! vary smoothly across textureless regions, where the photometric error is flat: the warped
//! feature error has wide basins. A training-time part, as the learned intrinsics: in the
//! checkpoints, not in the weights a model predicts with.
//!
//! Ours is sized for the CPU: 3 -> 16 -> 32 -> 64 -> 64 channels at 1, 1/2, 1/4, 1/8 (3x3
//! convolutions, ReLU, 2x2 average pooling), back up by bilinear upsampling and 3x3
//! convolutions to 16 channels, features `tanh` (bounded, so the discriminative term cannot
//! grow them without end), the image `sigmoid` of a 3x3 convolution of the features (so the
//! features must hold the image). FeatDepth's is a ResNet-50 encoder.

use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor};

use crate::ops::conv::conv2d;
use crate::ops::resize::resize;

/// Channels of the feature map.
pub const FEATURE_CHANNELS: usize = 16;

/// Channels of the encoder's levels (1, 1/2, 1/4, 1/8 of its input).
const LEVELS: [usize; 4] = [16, 32, 64, 64];

/// Channels of the decoder's levels (1/4, 1/2, 1).
const DECODER: [usize; 3] = [32, 16, FEATURE_CHANNELS];

/// The feature network.
#[derive(Module, Debug)]
pub struct FeatureNet {
    /// The encoder's 3x3 convolutions, one per level.
    pub encoder: Vec<Conv2d>,
    /// The decoder's 3x3 convolutions, from 1/8 back to 1/1 (each after a 2x upsampling).
    pub decoder: Vec<Conv2d>,
    /// The features (`tanh`) and the reconstruction head (`sigmoid`).
    pub features: Conv2d,
    pub head: Conv2d,
}

fn conv3x3(cin: usize, cout: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device)
}

impl FeatureNet {
    pub fn new(device: &Device) -> Self {
        // A chain of 3x3 convolutions from `cin` through `channels`.
        let chain = |cin: usize, channels: &[usize]| -> Vec<Conv2d> {
            let inputs = std::iter::once(cin).chain(channels.iter().copied());
            inputs.zip(channels).map(|(i, &o)| conv3x3(i, o, device)).collect()
        };
        let encoder = chain(3, &LEVELS);
        let decoder = chain(LEVELS[3], &DECODER);
        Self {
            encoder,
            decoder,
            features: conv3x3(FEATURE_CHANNELS, FEATURE_CHANNELS, device),
            head: conv3x3(FEATURE_CHANNELS, 3, device),
        }
    }

    /// The features `[B, 16, H, W]` in (-1, 1) and the reconstruction `[B, 3, H, W]` of images
    /// `x` `[B, 3, H, W]` in [0, 1] (H and W multiples of 8; normalised inside as the depth
    /// encoder's input).
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let [_, _, h, w] = x.dims();
        let mut t = x.sub_scalar(0.45).div_scalar(0.225);
        for (i, conv) in self.encoder.iter().enumerate() {
            if i > 0 {
                let [_, _, hh, ww] = t.dims();
                t = resize(t, hh / 2, ww / 2);
            }
            t = relu(conv2d(conv, t));
        }
        for conv in &self.decoder {
            let [_, _, hh, ww] = t.dims();
            t = relu(conv2d(conv, resize(t, hh * 2, ww * 2)));
        }
        debug_assert_eq!(t.dims()[2..], [h, w]);
        let features = conv2d(&self.features, t).tanh();
        let image = sigmoid(conv2d(&self.head, features.clone()));
        (features, image)
    }
}
