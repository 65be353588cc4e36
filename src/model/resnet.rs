//! ResNet-18/50/101 encoders in torchvision's layout, as Monodepth2's `ResnetEncoder` uses them
//! (the paper's baselines and the pose encoder): input normalised (x - 0.45) / 0.225 inside,
//! features after conv1 (1/2) and after each of the four layers (1/4 .. 1/32). The unused
//! 1000-way classifier is left out. `in_images = 2` stacks two frames (6 input channels),
//! as the pose encoder does. The dilated variant (ablation (a)'s "ResNet-101 dilated") is
//! torchvision's `replace_stride_with_dilation=[False, True, True]`, DeepLabv3's output
//! stride 8: layers 3 and 4 keep 1/8 and dilate their 3x3 convolutions by 2 and 4.

use crate::ops::conv::conv2d;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::{Device, Tensor};

use super::init::Init;
use super::norm::{batch_norm, batch_norm_add_relu, batch_norm_relu};

/// The number of layers of a ResNet (18, 50 or 101; serialised as `"18"`, `"50"`, `"101"`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ResnetLayers {
    #[serde(rename = "18")]
    R18,
    #[serde(rename = "34")]
    R34,
    #[serde(rename = "50")]
    R50,
    #[serde(rename = "101")]
    R101,
    #[serde(rename = "152")]
    R152,
}

impl ResnetLayers {
    /// Blocks per layer (torchvision's `layers`).
    pub fn blocks(self) -> [usize; 4] {
        match self {
            ResnetLayers::R18 => [2, 2, 2, 2],
            ResnetLayers::R34 | ResnetLayers::R50 => [3, 4, 6, 3],
            ResnetLayers::R101 => [3, 4, 23, 3],
            ResnetLayers::R152 => [3, 8, 36, 3],
        }
    }

    /// Whether the blocks are `Bottleneck`s (1x1, 3x3, 1x1 expanding 4x) rather than `BasicBlock`s.
    pub fn bottleneck(self) -> bool {
        !matches!(self, ResnetLayers::R18 | ResnetLayers::R34)
    }

    /// Monodepth2's `num_ch_enc`.
    pub fn num_ch_enc(self) -> [usize; 5] {
        match self {
            ResnetLayers::R18 | ResnetLayers::R34 => [64, 64, 128, 256, 512],
            ResnetLayers::R50 | ResnetLayers::R101 | ResnetLayers::R152 => [64, 256, 512, 1024, 2048],
        }
    }

    /// The encoder on `in_images` stacked frames, initialised as torchvision ([`Init::Official`]).
    pub fn init(self, in_images: usize, device: &Device) -> ResnetEncoder {
        self.init_with(in_images, Init::Official, device)
    }

    /// The encoder with its convolutions initialised by `scheme`.
    pub fn init_with(self, in_images: usize, scheme: Init, device: &Device) -> ResnetEncoder {
        self.init_dilated(in_images, false, scheme, device)
    }

    /// The encoder, with layers 3 and 4 dilated instead of strided when `dilated`
    /// (torchvision's `replace_stride_with_dilation=[False, True, True]`).
    pub fn init_dilated(self, in_images: usize, dilated: bool, scheme: Init, device: &Device) -> ResnetEncoder {
        let expansion = if self.bottleneck() { 4 } else { 1 };
        let mut inplanes = 64;
        let mut dilation = 1;
        let layers = self
            .blocks()
            .iter()
            .enumerate()
            .map(|(l, &n)| {
                let planes = 64 << l;
                // torchvision's `_make_layer`: a dilated layer's first block keeps the
                // previous dilation, the others take the new one.
                let previous = dilation;
                let mut stride = if l > 0 { 2 } else { 1 };
                if dilated && l >= 2 {
                    dilation *= stride;
                    stride = 1;
                }
                (0..n)
                    .map(|i| {
                        let (s, d) = if i == 0 { (stride, previous) } else { (1, dilation) };
                        let block = ResBlock::new(self, inplanes, planes, s, d, scheme, device);
                        inplanes = planes * expansion;
                        block
                    })
                    .collect()
            })
            .collect();
        ResnetEncoder {
            conv1: conv(3 * in_images, 64, 7, 2, scheme, device),
            bn1: BatchNormConfig::new(64).init(device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            layers,
        }
    }
}

/// A convolution without bias, padded by `k / 2` (torchvision's conv1, conv3x3, conv1x1),
/// initialised as torchvision's ResNet does.
fn conv(cin: usize, cout: usize, k: usize, stride: usize, scheme: Init, device: &Device) -> Conv2d {
    dilated_conv(cin, cout, k, stride, 1, scheme, device)
}

/// [`conv`] with `dilation` (padding `dilation * (k / 2)`, as torchvision's `conv3x3`).
fn dilated_conv(
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    dilation: usize,
    scheme: Init,
    device: &Device,
) -> Conv2d {
    let p = dilation * (k / 2);
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_dilation([dilation, dilation])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .with_bias(false)
        .with_initializer(scheme.conv())
        .init(device)
}

/// torchvision's `BasicBlock` (ResNet-18: two 3x3) or `Bottleneck` (ResNet-50/101: 1x1, 3x3
/// with the stride and dilation, 1x1 expanding 4x), with the projection shortcut when the
/// shape changes.
#[derive(Module, Debug)]
pub struct ResBlock {
    pub convs: Vec<Conv2d>,
    pub bns: Vec<BatchNorm>,
    pub downsample: Option<(Conv2d, BatchNorm)>,
}

impl ResBlock {
    fn new(
        depth: ResnetLayers,
        inplanes: usize,
        planes: usize,
        stride: usize,
        dilation: usize,
        scheme: Init,
        device: &Device,
    ) -> Self {
        let (convs, out) = if depth.bottleneck() {
            (
                vec![
                    conv(inplanes, planes, 1, 1, scheme, device),
                    dilated_conv(planes, planes, 3, stride, dilation, scheme, device),
                    conv(planes, planes * 4, 1, 1, scheme, device),
                ],
                planes * 4,
            )
        } else {
            assert_eq!(dilation, 1, "torchvision's BasicBlock does not dilate");
            (
                vec![conv(inplanes, planes, 3, stride, scheme, device), conv(planes, planes, 3, 1, scheme, device)],
                planes,
            )
        };
        let bns = convs.iter().map(|c| BatchNormConfig::new(c.weight.dims()[0]).init(device)).collect();
        let downsample = (stride != 1 || inplanes != out)
            .then(|| (conv(inplanes, out, 1, stride, scheme, device), BatchNormConfig::new(out).init(device)));
        Self { convs, bns, downsample }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let shortcut = match &self.downsample {
            Some((c, bn)) => batch_norm(bn, conv2d(c, x.clone())),
            None => x.clone(),
        };
        let last = self.convs.len() - 1;
        let mut y = x;
        for (c, bn) in self.convs[..last].iter().zip(&self.bns) {
            y = batch_norm_relu(bn, conv2d(c, y));
        }
        batch_norm_add_relu(&self.bns[last], conv2d(&self.convs[last], y), shortcut)
    }
}

/// Monodepth2's `ResnetEncoder`.
#[derive(Module, Debug)]
pub struct ResnetEncoder {
    pub conv1: Conv2d,
    pub bn1: BatchNorm,
    pub maxpool: MaxPool2d,
    /// `layer1` .. `layer4`.
    pub layers: Vec<Vec<ResBlock>>,
}

impl ResnetEncoder {
    /// The input channels (3 per stacked image).
    pub fn in_channels(&self) -> usize {
        self.conv1.weight.dims()[1]
    }

    /// `img` `[B, 3 * in_images, H, W]` in [0, 1] -> five feature maps, 1/2 .. 1/32.
    pub fn forward(&self, img: Tensor<4>) -> Vec<Tensor<4>> {
        let x = img.sub_scalar(0.45).div_scalar(0.225);
        let mut feats = vec![batch_norm_relu(&self.bn1, self.conv1.forward(x))];
        let mut x = self.maxpool.forward(feats[0].clone());
        for layer in &self.layers {
            for block in layer {
                x = block.forward(x);
            }
            feats.push(x.clone());
        }
        feats
    }
}
