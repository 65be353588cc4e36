//! Monodepth2's U-Net decoder (its `DepthDecoder`): from the coarsest feature, five stages of
//! (3x3 conv + ELU, nearest 2x upsampling, skip concatenation, 3x3 conv + ELU), all 3x3 convolutions
//! reflection-padded, and sigmoid disparity heads at scales 0..3.
//!
//! Stage `i` produces the map at 1/2^i of the image: it upsamples (nearest) only where its
//! input is coarser than that, so the same decoder serves a dilated ResNet (layers 2-4 all at
//! 1/8: the skips of stages 4 and 3 are not upsampled) and a plain ViT (one 1/16 map and no
//! skips, the paper's "N/A" for skip connections: stage 4 keeps 1/16).

use crate::ops::conv::conv2d;
use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::{elu, sigmoid};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions, PadMode};
use burn::tensor::{Device, Tensor};

/// Monodepth2's `num_ch_dec`.
pub const NUM_CH_DEC: [usize; 5] = [16, 32, 64, 128, 256];

/// Monodepth2's `Conv3x3`: reflection pad 1 + 3x3 convolution with bias.
#[derive(Module, Debug)]
pub struct Conv3x3 {
    pub conv: Conv2d,
}

impl Conv3x3 {
    pub fn new(cin: usize, cout: usize, device: &Device) -> Self {
        Self { conv: Conv2dConfig::new([cin, cout], [3, 3]).with_padding(PaddingConfig2d::Valid).init(device) }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        conv2d(&self.conv, x.pad([(1, 1), (1, 1)], PadMode::Reflect))
    }
}

/// `upconv_i_0` and `upconv_i_1` of one decoder stage (each Conv3x3 + ELU).
#[derive(Module, Debug)]
pub struct UpStage {
    pub upconv0: Conv3x3,
    pub upconv1: Conv3x3,
}

#[derive(Module, Debug)]
pub struct UnetDecoder {
    /// Stages for i = 4, 3, 2, 1, 0 (coarse to fine).
    pub stages: Vec<UpStage>,
    /// `dispconv_0` .. `dispconv_3`.
    pub dispconvs: Vec<Conv3x3>,
}

impl UnetDecoder {
    /// `num_ch_enc`: encoder channels, finest (1/2) first. Monodepth2's ResNets give five levels
    /// (1/2 .. 1/32); the Swin encoder gives four (1/2 .. 1/16), for which the decoder has four
    /// stages (i = 3 .. 0, channels `NUM_CH_DEC[i]`) and the same four heads.
    pub fn new(num_ch_enc: &[usize], device: &Device) -> Self {
        let levels = num_ch_enc.len();
        assert!((4..=5).contains(&levels), "UnetDecoder expects four or five encoder features");
        Self::build(levels, num_ch_enc[levels - 1], |i| if i > 0 { num_ch_enc[i - 1] } else { 0 }, device)
    }

    /// The decoder on one coarse feature map of `channels` (ViT's 1/16 tokens): Monodepth2's
    /// five stages without skip connections.
    pub fn single(channels: usize, device: &Device) -> Self {
        Self::build(5, channels, |_| 0, device)
    }

    fn build(levels: usize, top: usize, skip: impl Fn(usize) -> usize, device: &Device) -> Self {
        let stages = (0..levels)
            .rev()
            .map(|i| {
                let cin = if i == levels - 1 { top } else { NUM_CH_DEC[i + 1] };
                let skip = skip(i);
                UpStage {
                    upconv0: Conv3x3::new(cin, NUM_CH_DEC[i], device),
                    upconv1: Conv3x3::new(NUM_CH_DEC[i] + skip, NUM_CH_DEC[i], device),
                }
            })
            .collect();
        Self { stages, dispconvs: (0..4).map(|s| Conv3x3::new(NUM_CH_DEC[s], 1, device)).collect() }
    }

    /// The decoder with `outputs` channels per head instead of one (Monodepth2's
    /// `num_output_channels`: the predictive mask's one per source).
    pub fn with_outputs(self, outputs: usize, device: &Device) -> Self {
        Self { dispconvs: (0..4).map(|s| Conv3x3::new(NUM_CH_DEC[s], outputs, device)).collect(), ..self }
    }

    /// Encoder features (finest first; one map for [`Self::single`]) of an image of `size`
    /// (height, width) -> sigmoid disparities at scales 0..3, finest first, `[B, 1, H/2^s, W/2^s]`.
    pub fn forward(&self, feats: &[Tensor<4>], size: [usize; 2]) -> Vec<Tensor<4>> {
        let levels = self.stages.len();
        let skips = feats.len() > 1;
        assert!(feats.len() == levels || !skips, "UnetDecoder: expected {levels} feature maps or one");
        let mut x = feats[feats.len() - 1].clone();
        let mut disps = vec![None, None, None, None];
        for (stage, i) in self.stages.iter().zip((0..levels).rev()) {
            x = elu(stage.upconv0.forward(x), 1.0);
            let [_, _, h, w] = x.dims();
            let target = [size[0] >> i, size[1] >> i];
            if h < target[0] || w < target[1] {
                x = interpolate(x, InterpolateOptions::new(InterpolateMode::Nearest).with_output_size(target));
            }
            if skips && i > 0 {
                x = Tensor::cat(vec![x, feats[i - 1].clone()], 1);
            }
            x = elu(stage.upconv1.forward(x), 1.0);
            if i < 4 {
                disps[i] = Some(sigmoid(self.dispconvs[i].forward(x.clone())));
            }
        }
        disps.into_iter().map(|d| d.expect("every scale")).collect()
    }
}
