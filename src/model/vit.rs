//! The plain Vision Transformer encoders of the paper's ablation (a): ViT-B/16 and DeiT-B in
//! timm's layout (`VisionTransformer`): a 16x16 patch embedding, a class token (and DeiT's
//! distillation token when a checkpoint has one), a learned absolute position embedding for
//! the input's patch grid, pre-norm blocks of global multi-head self-attention and a GELU MLP,
//! a final LayerNorm. The tokens of the patches, without the prefix tokens, are the one
//! feature map, `[B, C, H/16, W/16]`: no pyramid, so its U-Net has no skip connections.
//!
//! The input is normalised inside as the pretrained weights expect (timm's `pretrained_cfg`):
//! ViT-B/16 (`augreg_in21k`) with mean = std = 0.5, DeiT-B with ImageNet's mean and std.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Distribution, Tensor, TensorData};

use crate::ops::gelu::gelu;
use crate::ops::layer_norm::layer_norm;
use crate::ops::linear::linear;

/// Epsilon of every LayerNorm of timm's ViT (`partial(nn.LayerNorm, eps=1e-6)`).
pub const VIT_LN_EPS: f64 = 1e-6;

/// ImageNet's mean and standard deviation (timm's `IMAGENET_DEFAULT_MEAN/STD`).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// A ViT encoder's configuration.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VitConfig {
    pub patch_size: usize,
    pub embed_dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: f64,
    /// Tokens before the patches: 1 (the class token) or 2 (class and distillation tokens,
    /// DeiT's distilled models).
    pub prefix_tokens: usize,
    /// The normalisation the weights expect: `(x - mean) / std` per channel, inside.
    pub mean: [f32; 3],
    pub std: [f32; 3],
}

impl VitConfig {
    /// timm's `vit_base_patch16_224` (ViT-B/16, pretrained on ImageNet-21k: `augreg_in21k`).
    pub fn vit_b16() -> Self {
        Self {
            patch_size: 16,
            embed_dim: 768,
            depth: 12,
            num_heads: 12,
            mlp_ratio: 4.0,
            prefix_tokens: 1,
            mean: [0.5; 3],
            std: [0.5; 3],
        }
    }

    /// timm's `deit_base_patch16_224` (DeiT-B: ViT-B/16's architecture, ImageNet-1k weights
    /// trained with DeiT's recipe and ImageNet's normalisation).
    pub fn deit_b() -> Self {
        Self { mean: IMAGENET_MEAN, std: IMAGENET_STD, ..Self::vit_b16() }
    }

    /// The encoder for inputs of `height` x `width` (multiples of the patch size): its
    /// position embedding covers that patch grid. Initialised as timm (truncated normal 0.02
    /// for Linear weights and the position embedding, written here as a normal 0.02; zero
    /// biases; class token normal 1e-6).
    pub fn init(&self, height: usize, width: usize, device: &Device) -> VitEncoder {
        let c = self.embed_dim;
        let tokens = self.prefix_tokens + (height / self.patch_size) * (width / self.patch_size);
        let normal = |shape: [usize; 3], std: f64| {
            Param::from_tensor(Tensor::random(shape, Distribution::Normal(0.0, std), device))
        };
        let linear = |i: usize, o: usize| {
            LinearConfig::new(i, o)
                .with_initializer(Initializer::Normal { mean: 0.0, std: 0.02 })
                .init(device)
                .no_grad_bias_zero()
        };
        let hidden = (c as f64 * self.mlp_ratio) as usize;
        let blocks = (0..self.depth)
            .map(|_| VitBlock {
                norm1: LayerNormConfig::new(c).with_epsilon(VIT_LN_EPS).init(device),
                qkv: linear(c, 3 * c),
                proj: linear(c, c),
                norm2: LayerNormConfig::new(c).with_epsilon(VIT_LN_EPS).init(device),
                fc1: linear(c, hidden),
                fc2: linear(hidden, c),
                num_heads: self.num_heads,
            })
            .collect();
        let p = self.patch_size;
        VitEncoder {
            patch_embed: Conv2dConfig::new([3, c], [p, p]).with_stride([p, p]).init(device),
            cls_token: normal([1, 1, c], 1e-6),
            dist_token: (self.prefix_tokens > 1).then(|| normal([1, 1, c], 0.02)),
            pos_embed: normal([1, tokens, c], 0.02),
            blocks,
            norm: LayerNormConfig::new(c).with_epsilon(VIT_LN_EPS).init(device),
            patch_size: p,
            mean: self.mean,
            std: self.std,
        }
    }
}

trait ZeroBias {
    fn no_grad_bias_zero(self) -> Self;
}

impl ZeroBias for Linear {
    /// timm zeroes every Linear bias.
    fn no_grad_bias_zero(self) -> Self {
        let bias = self.bias.map(|b| b.map(|t| t.zeros_like().set_require_grad(t.is_require_grad())));
        Linear { bias, ..self }
    }
}

/// One pre-norm Transformer block (timm's `Block`: `x + attn(norm1(x))`, `x + mlp(norm2(x))`).
#[derive(Module, Debug)]
pub struct VitBlock {
    pub norm1: LayerNorm,
    /// `attn.qkv`: Linear(C, 3C) with bias.
    pub qkv: Linear,
    /// `attn.proj`.
    pub proj: Linear,
    pub norm2: LayerNorm,
    /// `mlp.fc1`, `mlp.fc2`.
    pub fc1: Linear,
    pub fc2: Linear,
    #[module(skip)]
    pub num_heads: usize,
}

impl VitBlock {
    /// `x` `[B, N, C]` -> `[B, N, C]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, n, c] = x.dims();
        let heads = self.num_heads;
        let d = c / heads;
        // timm's Attention: qkv reshaped to [3, B, heads, N, d], softmax(q k^T * d^-1/2) v.
        let qkv = linear(&self.qkv, layer_norm(&self.norm1, x.clone(), VIT_LN_EPS));
        let qkv = qkv.reshape([b, n, 3, heads, d]).permute([2, 0, 3, 1, 4]);
        let part = |i: usize| qkv.clone().narrow(0, i, 1).reshape([b, heads, n, d]);
        let (q, k, v) = (part(0), part(1), part(2));
        let attn = softmax(q.mul_scalar((d as f64).powf(-0.5)).matmul(k.swap_dims(2, 3)), 3);
        let y = attn.matmul(v).swap_dims(1, 2).reshape([b, n, c]);
        let x = x + linear(&self.proj, y);
        let mlp = linear(&self.fc2, gelu(linear(&self.fc1, layer_norm(&self.norm2, x.clone(), VIT_LN_EPS))));
        x + mlp
    }
}

/// timm's `VisionTransformer` without its classifier head.
#[derive(Module, Debug)]
pub struct VitEncoder {
    /// `patch_embed.proj`: Conv2d(3, C, 16, stride 16).
    pub patch_embed: Conv2d,
    /// `cls_token` `[1, 1, C]`.
    pub cls_token: Param<Tensor<3>>,
    /// `dist_token` `[1, 1, C]` (DeiT's distilled models only).
    pub dist_token: Option<Param<Tensor<3>>>,
    /// `pos_embed` `[1, prefix + (H/16)(W/16), C]`, for the network's input grid.
    pub pos_embed: Param<Tensor<3>>,
    pub blocks: Vec<VitBlock>,
    pub norm: LayerNorm,
    #[module(skip)]
    pub patch_size: usize,
    #[module(skip)]
    pub mean: [f32; 3],
    #[module(skip)]
    pub std: [f32; 3],
}

impl VitEncoder {
    /// `img` `[B, 3, H, W]` in [0, 1] -> the one feature map `[B, C, H/16, W/16]`. The grid
    /// must be the position embedding's (the network's input size).
    pub fn forward(&self, img: Tensor<4>) -> Vec<Tensor<4>> {
        let device = img.device();
        let [b, _, h, w] = img.dims();
        let mean = Tensor::<1>::from_data(TensorData::new(self.mean.to_vec(), [3]), &device).reshape([1, 3, 1, 1]);
        let std = Tensor::<1>::from_data(TensorData::new(self.std.to_vec(), [3]), &device).reshape([1, 3, 1, 1]);
        let x = (img - mean) / std;
        let x = self.patch_embed.forward(x); // [B, C, gh, gw]
        let [_, c, gh, gw] = x.dims();
        let x = x.flatten::<3>(2, 3).swap_dims(1, 2); // [B, gh*gw, C]
        let mut prefix = vec![self.cls_token.val()];
        if let Some(t) = &self.dist_token {
            prefix.push(t.val());
        }
        let p = prefix.len();
        let prefix = Tensor::cat(prefix, 1).expand([b, p, c]);
        let tokens = self.pos_embed.dims()[1];
        assert_eq!(
            tokens,
            p + gh * gw,
            "ViT: a {h}x{w} input gives {gh}x{gw} patches; the position embedding has {} (the network's input size)",
            tokens - p
        );
        let mut x = Tensor::cat(vec![prefix, x], 1) + self.pos_embed.val();
        for block in &self.blocks {
            x = block.forward(x);
        }
        let x = layer_norm(&self.norm, x, VIT_LN_EPS);
        let patches = x.narrow(1, p, gh * gw); // [B, gh*gw, C]
        vec![patches.swap_dims(1, 2).reshape([b, c, gh, gw])]
    }
}
