//! DCMNet, SwinDepth's depth decoder: 1x1 laterals to C' channels, a pyramid pooling module
//! (PPM, pool 1/2/3/6) with a 3x3 bottleneck on the last stage, a top-down cascade of
//! bilinear upsampling and addition, 3x3 feature mapping, and per output scale a dense
//! concatenation of the coarser levels, a 3x3 ConvModule, a 1x1 conv and a sigmoid.
//! Disparities at 1/1, 1/2, 1/4, 1/8 of the input.

use crate::ops::conv::conv2d;
use crate::ops::resize::resize;
use crate::ops::resize_conv::conv3x3_of_resized;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};

use super::init::Init;
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::sigmoid;
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::{Device, Tensor};

use super::norm::batch_norm_relu;

/// Decoder configuration, with the paper's ablation switches.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DcmConfig {
    /// Encoder channels per stage (SwinDepth: 64, 128, 256, 512).
    pub in_channels: Vec<usize>,
    /// Decoder channels C' (SwinDepth: 128).
    pub channels: usize,
    pub pool_scales: Vec<usize>,
    /// Pyramid pooling on the last stage (else a plain 1x1 lateral).
    pub ppm: bool,
    /// Top-down cascade addition.
    pub top_down: bool,
    /// Dense concatenation of all coarser levels per output scale (else only its own).
    pub dense: bool,
}

impl DcmConfig {
    pub fn swindepth() -> Self {
        Self {
            in_channels: vec![64, 128, 256, 512],
            channels: 128,
            pool_scales: vec![1, 2, 3, 6],
            ppm: true,
            top_down: true,
            dense: true,
        }
    }

    /// The decoder initialised as the official code ([`Init::Official`]).
    pub fn init(&self, device: &Device) -> DcmNet {
        self.init_with(Init::Official, device)
    }

    /// The decoder with its ConvModules initialised by `scheme`.
    pub fn init_with(&self, scheme: Init, device: &Device) -> DcmNet {
        let c = self.channels;
        let levels = self.in_channels.len();
        let last = self.in_channels[levels - 1];
        let top = if self.ppm {
            Top::Ppm(Ppm {
                pools: self.pool_scales.iter().map(|_| ConvModule::new(last, c, 1, scheme, device)).collect(),
                bottleneck: ConvModule::new(last + self.pool_scales.len() * c, c, 3, scheme, device),
                scales: self.pool_scales.clone(),
            })
        } else {
            Top::Lateral(ConvModule::new(last, c, 1, scheme, device))
        };
        DcmNet {
            laterals: self.in_channels[..levels - 1]
                .iter()
                .map(|&i| ConvModule::new(i, c, 1, scheme, device))
                .collect(),
            fpn_convs: (0..levels - 1).map(|_| ConvModule::new(c, c, 3, scheme, device)).collect(),
            top,
            fpn_bottleneck: (0..levels)
                .map(|s| ConvModule::new(if self.dense { (levels - s) * c } else { c }, c, 3, scheme, device))
                .collect(),
            last_layer: (0..levels).map(|_| Conv2dConfig::new([c, 1], [1, 1]).init(device)).collect(),
            top_down: self.top_down,
            dense: self.dense,
        }
    }
}

/// mmcv's `ConvModule`: conv without bias + BatchNorm (eps 1e-5, momentum 0.1) + ReLU;
/// 3x3 convolutions are zero-padded by 1; initialised as mmcv's `ConvModule` (kaiming
/// normal, fan-out, no bias; BN 1/0).
#[derive(Module, Debug)]
pub struct ConvModule {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

impl ConvModule {
    fn new(cin: usize, cout: usize, k: usize, scheme: Init, device: &Device) -> Self {
        Self {
            conv: Conv2dConfig::new([cin, cout], [k, k])
                .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
                .with_bias(false)
                .with_initializer(scheme.conv())
                .init(device),
            bn: BatchNormConfig::new(cout).init(device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        batch_norm_relu(&self.bn, conv2d(&self.conv, x))
    }

    /// `forward(cat(resize(parts[i], h, w)))` for a 3x3 module, with the convolution computed
    /// at each part's own resolution (see [`conv3x3_of_resized`]).
    pub fn forward_resized(&self, parts: &[Tensor<4>], h: usize, w: usize) -> Tensor<4> {
        batch_norm_relu(&self.bn, conv3x3_of_resized(parts, self.conv.weight.val(), h, w))
    }
}

/// The last stage's lateral: PPM + bottleneck, or a plain 1x1 ConvModule (ablation).
#[derive(Module, Debug)]
pub enum Top {
    Ppm(Ppm),
    Lateral(ConvModule),
}

/// `psp_modules` (adaptive average pooling to each scale + 1x1 ConvModule, resized back) and
/// the 3x3 `bottleneck` over them concatenated with the input.
#[derive(Module, Debug)]
pub struct Ppm {
    pub pools: Vec<ConvModule>,
    pub bottleneck: ConvModule,
    #[module(skip)]
    pub scales: Vec<usize>,
}

#[derive(Module, Debug)]
pub struct DcmNet {
    /// `lateral_convs`.
    pub laterals: Vec<ConvModule>,
    /// `fpn_convs`.
    pub fpn_convs: Vec<ConvModule>,
    /// `psp_modules` + `bottleneck`.
    pub top: Top,
    /// `fpn_bottleneck["s"]`.
    pub fpn_bottleneck: Vec<ConvModule>,
    /// `last_layer["s"]`.
    pub last_layer: Vec<Conv2d>,
    pub top_down: bool,
    pub dense: bool,
}

impl Top {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            Top::Lateral(conv) => conv.forward(x),
            Top::Ppm(Ppm { pools, bottleneck, scales }) => {
                let [_, _, h, w] = x.dims();
                let mut parts = vec![x.clone()];
                for (conv, &s) in pools.iter().zip(scales) {
                    parts.push(resize(conv.forward(adaptive_avg_pool2d(x.clone(), [s, s])), h, w));
                }
                bottleneck.forward(Tensor::cat(parts, 1))
            }
        }
    }
}

impl DcmNet {
    /// Encoder features (finest first) -> sigmoid disparities, finest first: scale `s` has
    /// twice the size of level `s`.
    pub fn forward(&self, feats: &[Tensor<4>]) -> Vec<Tensor<4>> {
        let levels = self.fpn_bottleneck.len();
        assert_eq!(feats.len(), levels, "DCMNet: expected {levels} feature maps");
        let mut lat: Vec<Tensor<4>> = self.laterals.iter().zip(feats).map(|(l, f)| l.forward(f.clone())).collect();
        lat.push(self.top.forward(feats[levels - 1].clone()));
        if self.top_down {
            for i in (1..levels).rev() {
                let [_, _, h, w] = lat[i - 1].dims();
                lat[i - 1] = lat[i - 1].clone() + resize(lat[i].clone(), h, w);
            }
        }
        let mut fpn: Vec<Tensor<4>> = self.fpn_convs.iter().zip(&lat).map(|(c, l)| c.forward(l.clone())).collect();
        fpn.push(lat[levels - 1].clone());
        let mut disps = vec![None; levels];
        for s in (0..levels).rev() {
            let [_, _, h, w] = fpn[s].dims();
            let (h, w) = (2 * h, 2 * w);
            let used = if self.dense { &fpn[s..] } else { &fpn[s..s + 1] };
            let x = self.fpn_bottleneck[s].forward_resized(used, h, w);
            disps[s] = Some(sigmoid(conv2d(&self.last_layer[s], x)));
        }
        disps.into_iter().map(|d| d.expect("every scale")).collect()
    }
}
