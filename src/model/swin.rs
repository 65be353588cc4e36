//! The hierarchical Swin-style Transformer encoder of SwinDepth (the official code's
//! `H_Transformer`): 2x2 patch embedding, four stages of alternating window / shifted-window
//! multi-head self-attention blocks with relative position bias, patch merging between
//! stages, and a LayerNorm on every stage output. Features at 1/2, 1/4, 1/8, 1/16.
//!
//! Window attention runs for all windows and heads at once on the token map in image layout
//! ([`crate::ops::window_attention`]; its `reference` is the official partition/roll
//! composition).

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};

use crate::ops::gelu::gelu;
use crate::ops::layer_norm::layer_norm;
use crate::ops::linear::{linear, patch_embedding};
use crate::ops::window_attention::window_attention;

/// Epsilon of every LayerNorm of the encoder (the official value).
pub const LN_EPS: f64 = 1e-5;

/// Encoder configuration (the official defaults for SwinDepth in [`SwinConfig::swindepth`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SwinConfig {
    /// Channels after the patch embedding (`embed_dim`, C).
    pub embed_dim: usize,
    pub depths: Vec<usize>,
    pub num_heads: Vec<usize>,
    pub window_size: usize,
    pub mlp_ratio: f64,
    /// Stochastic depth rate of the last block (linear from 0 over all blocks).
    pub drop_path_rate: f64,
}

impl SwinConfig {
    /// The paper's encoder: C = 64, depths (2, 2, 18, 2), heads (4, 8, 16, 32), window 4.
    pub fn swindepth() -> Self {
        Self {
            embed_dim: 64,
            depths: vec![2, 2, 18, 2],
            num_heads: vec![4, 8, 16, 32],
            window_size: 4,
            mlp_ratio: 4.0,
            drop_path_rate: 0.2,
        }
    }

    /// Channels of each stage's output.
    pub fn num_features(&self) -> Vec<usize> {
        (0..self.depths.len()).map(|i| self.embed_dim << i).collect()
    }

    pub fn init(&self, device: &Device) -> SwinEncoder {
        assert_eq!(self.depths.len(), self.num_heads.len(), "depths and heads differ in length");
        let total: usize = self.depths.iter().sum();
        let rate = |i: usize| if total > 1 { self.drop_path_rate * i as f64 / (total - 1) as f64 } else { 0.0 };
        let mut block_index = 0;
        let stages = (0..self.depths.len())
            .map(|s| {
                let dim = self.embed_dim << s;
                assert_eq!(dim % self.num_heads[s], 0, "stage {s}: {dim} channels do not split into heads");
                let blocks = (0..self.depths[s])
                    .map(|j| {
                        let b = Block::new(
                            dim,
                            self.num_heads[s],
                            self.window_size,
                            j % 2 == 1,
                            self.mlp_ratio,
                            rate(block_index),
                            device,
                        );
                        block_index += 1;
                        b
                    })
                    .collect();
                let downsample = (s + 1 < self.depths.len()).then(|| PatchMerging::new(dim, device));
                Stage { blocks, downsample }
            })
            .collect();
        SwinEncoder {
            patch_embed: Conv2dConfig::new([3, self.embed_dim], [2, 2]).with_stride([2, 2]).init(device),
            patch_norm: LayerNormConfig::new(self.embed_dim).with_epsilon(LN_EPS).init(device),
            stages,
            out_norms: self
                .num_features()
                .into_iter()
                .map(|c| LayerNormConfig::new(c).with_epsilon(LN_EPS).init(device))
                .collect(),
            window_size: self.window_size,
        }
    }
}

/// `H_Transformer`.
#[derive(Module, Debug)]
pub struct SwinEncoder {
    /// `patch_embed.proj`: Conv2d(3, C, 2, stride 2).
    pub patch_embed: Conv2d,
    /// `patch_embed.norm`.
    pub patch_norm: LayerNorm,
    /// `layers`.
    pub stages: Vec<Stage>,
    /// `norm0` .. `norm3`.
    pub out_norms: Vec<LayerNorm>,
    pub window_size: usize,
}

/// `BasicLayer`: the blocks of one stage and the patch merging after it.
#[derive(Module, Debug)]
pub struct Stage {
    pub blocks: Vec<Block>,
    pub downsample: Option<PatchMerging>,
}

/// `SwinTransformerBlock`: pre-LN window attention and MLP, both residual.
#[derive(Module, Debug)]
pub struct Block {
    pub norm1: LayerNorm,
    pub attn: WindowAttention,
    pub norm2: LayerNorm,
    pub fc1: Linear,
    pub fc2: Linear,
    pub window_size: usize,
    pub shifted: bool,
    pub drop_path: f64,
}

/// `WindowAttention`: qkv projection, scaled dot products plus the relative position bias
/// (and the shift mask), softmax, output projection.
#[derive(Module, Debug)]
pub struct WindowAttention {
    pub qkv: Linear,
    pub proj: Linear,
    /// `relative_position_bias_table`: `[(2w - 1)^2, heads]`.
    pub bias_table: Param<Tensor<2>>,
    pub num_heads: usize,
    pub window_size: usize,
}

/// `PatchMerging`: 2x2 neighbourhoods concatenated (`x[0::2,0::2]`, `x[1::2,0::2]`, `x[0::2,1::2]`,
/// `x[1::2,1::2]`) -> LayerNorm(4C) -> Linear(4C, 2C, no bias).
#[derive(Module, Debug)]
pub struct PatchMerging {
    pub norm: LayerNorm,
    pub reduction: Linear,
}

impl PatchMerging {
    fn new(dim: usize, device: &Device) -> Self {
        Self {
            norm: LayerNormConfig::new(4 * dim).with_epsilon(LN_EPS).init(device),
            reduction: LinearConfig::new(4 * dim, 2 * dim).with_bias(false).init(device),
        }
    }

    /// `[B, H, W, C]` -> `[B, ceil(H/2), ceil(W/2), 2C]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        linear(&self.reduction, layer_norm(&self.norm, merge_patches(x), LN_EPS))
    }
}

/// The 2x2 concatenation of patch merging: `[B, H, W, C]` -> `[B, ceil(H/2), ceil(W/2), 4C]`
/// in the official order x[0::2, 0::2], x[1::2, 0::2], x[0::2, 1::2], x[1::2, 1::2]; odd sizes
/// are zero-padded at the bottom/right first.
pub fn merge_patches(x: Tensor<4>) -> Tensor<4> {
    let [b, h, w, c] = x.dims();
    let x = x.pad([(0, h % 2), (0, w % 2), (0, 0)], burn::tensor::ops::PadMode::Constant(0.0));
    let (h2, w2) = (h.div_ceil(2), w.div_ceil(2));
    // [B, H2, 2 (row parity), W2, 2 (column parity), C]
    let x = x.reshape([b, h2, 2, w2, 2, c]);
    let part = |dy: usize, dx: usize| {
        x.clone().slice([0..b, 0..h2, dy..dy + 1, 0..w2, dx..dx + 1, 0..c]).reshape([b, h2, w2, c])
    };
    Tensor::cat(vec![part(0, 0), part(1, 0), part(0, 1), part(1, 1)], 3)
}

/// Index into the bias table of every (query, key) token pair of a `w x w` window, row-major
/// tokens: `(dy + w - 1) * (2w - 1) + (dx + w - 1)` (the official `relative_position_index`).
pub fn relative_position_index(w: usize) -> Vec<i64> {
    let n = w * w;
    let mut idx = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let (dy, dx) = ((i / w) as i64 - (j / w) as i64, (i % w) as i64 - (j % w) as i64);
            idx.push((dy + w as i64 - 1) * (2 * w as i64 - 1) + dx + w as i64 - 1);
        }
    }
    idx
}

/// The shifted-window attention mask `[nW, N, N]` for a padded `hp x wp` map: 0 between tokens
/// that came from the same region before the cyclic shift, -100 otherwise.
pub fn shift_mask(hp: usize, wp: usize, w: usize, shift: usize) -> Vec<f32> {
    let region = |i: usize, size: usize| {
        if i < size - w {
            0
        } else if i < size - shift {
            1
        } else {
            2
        }
    };
    let (nh, nw) = (hp / w, wp / w);
    let n = w * w;
    let mut mask = vec![0.0f32; nh * nw * n * n];
    for wy in 0..nh {
        for wx in 0..nw {
            let label: Vec<usize> =
                (0..n).map(|t| 3 * region(wy * w + t / w, hp) + region(wx * w + t % w, wp)).collect();
            let base = (wy * nw + wx) * n * n;
            for i in 0..n {
                for j in 0..n {
                    if label[i] != label[j] {
                        mask[base + i * n + j] = -100.0;
                    }
                }
            }
        }
    }
    mask
}

impl WindowAttention {
    /// The relative position bias of every (query, key) pair, `[heads, N, N]`.
    pub fn bias(&self) -> Tensor<3> {
        let n = self.window_size * self.window_size;
        let index = Tensor::<1, Int>::from_data(
            TensorData::new(relative_position_index(self.window_size), [n * n]),
            &self.bias_table.device(),
        );
        self.bias_table.val().select(0, index).reshape([n, n, self.num_heads]).permute([2, 0, 1])
    }
}

impl Block {
    fn new(
        dim: usize,
        heads: usize,
        window: usize,
        shifted: bool,
        mlp_ratio: f64,
        drop_path: f64,
        device: &Device,
    ) -> Self {
        let hidden = (dim as f64 * mlp_ratio) as usize;
        let table = (2 * window - 1) * (2 * window - 1);
        Self {
            norm1: LayerNormConfig::new(dim).with_epsilon(LN_EPS).init(device),
            attn: WindowAttention {
                qkv: LinearConfig::new(dim, 3 * dim).init(device),
                proj: LinearConfig::new(dim, dim).init(device),
                // trunc_normal(std = 0.02) in the official code; a plain normal of that std here.
                bias_table: Param::from_tensor(Tensor::random([table, heads], Distribution::Normal(0.0, 0.02), device)),
                num_heads: heads,
                window_size: window,
            },
            norm2: LayerNormConfig::new(dim).with_epsilon(LN_EPS).init(device),
            fc1: LinearConfig::new(dim, hidden).init(device),
            fc2: LinearConfig::new(hidden, dim).init(device),
            window_size: window,
            shifted,
            drop_path,
        }
    }

    /// Stochastic depth on a residual branch `[B, ...]`: in training (autodiff devices), each
    /// sample's branch is dropped with probability `drop_path` and the rest rescaled.
    fn drop_path<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        if self.drop_path <= 0.0 || !x.device().is_autodiff() {
            return x;
        }
        let keep = 1.0 - self.drop_path;
        let mut shape = [1usize; D];
        shape[0] = x.dims()[0];
        // Drawn by Flex's generator on every device (`device::seed` seeds it), then
        // uploaded: a seeded training draws the same masks on a GPU as on the CPU.
        let mask = Tensor::<1>::random([shape[0]], Distribution::Bernoulli(keep), &Device::flex()).into_data();
        let mask = Tensor::<D>::from_data(TensorData::new(mask.iter::<f32>().collect(), shape), &x.device());
        x * mask.div_scalar(keep)
    }

    /// `x` `[B, H, W, C]`; `mask` is the stage's shift mask (used by shifted blocks). The
    /// attention core is [`window_attention`] on the token map in image layout: the map is
    /// zero-padded to whole windows (padded tokens are not masked, as the official code),
    /// and the qkv and output projections run per token around it.
    pub fn forward(&self, x: Tensor<4>, mask: Option<Tensor<3>>) -> Tensor<4> {
        let [b, h, w, c] = x.dims();
        let win = self.window_size;
        let shortcut = x.clone();
        let y = layer_norm(&self.norm1, x, LN_EPS);
        let (hp, wp) = (h.div_ceil(win) * win, w.div_ceil(win) * win);
        let padded = (hp, wp) != (h, w);
        let y = if padded {
            y.pad([(0, hp - h), (0, wp - w), (0, 0)], burn::tensor::ops::PadMode::Constant(0.0))
        } else {
            y
        };
        let shifted = self.shifted.then(|| (mask.expect("shifted blocks need the stage's mask"), win / 2));
        let y = window_attention(linear(&self.attn.qkv, y), self.attn.bias(), shifted, self.attn.num_heads);
        let y = if padded { y.slice([0..b, 0..h, 0..w, 0..c]) } else { y };
        let x = shortcut + self.drop_path(linear(&self.attn.proj, y));
        let mlp = linear(&self.fc2, gelu(linear(&self.fc1, layer_norm(&self.norm2, x.clone(), LN_EPS))));
        x + self.drop_path(mlp)
    }
}

impl SwinEncoder {
    /// `img` `[B, 3, H, W]` in [0, 1] (normalised inside: (x - 0.45) / 0.225) -> features
    /// `[B, C * 2^i, H / 2^(i+1), W / 2^(i+1)]` for i = 0..3 (sizes rounded up).
    pub fn forward(&self, img: Tensor<4>) -> Vec<Tensor<4>> {
        self.forward_normalized(img.sub_scalar(0.45).div_scalar(0.225))
    }

    /// [`Self::forward`] on input normalised by the caller, `[B, 3, H, W]`: the classifier
    /// variant (`H_Transformer(is_classifier=True)`), which gets ImageNet-normalised images
    /// from its data pipeline instead of normalising inside.
    pub fn forward_normalized(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let [_, _, h, w] = x.dims();
        let x = x.pad([(0, h % 2), (0, w % 2)], burn::tensor::ops::PadMode::Constant(0.0));
        let x = patch_embedding(&self.patch_embed, x); // [B, H/2, W/2, C]
        let mut x = layer_norm(&self.patch_norm, x, LN_EPS);
        let win = self.window_size;
        let mut outs = Vec::with_capacity(self.stages.len());
        for (stage, norm) in self.stages.iter().zip(&self.out_norms) {
            let [_, sh, sw, _] = x.dims();
            let (hp, wp) = (sh.div_ceil(win) * win, sw.div_ceil(win) * win);
            let mask = Tensor::<3>::from_data(
                TensorData::new(shift_mask(hp, wp, win, win / 2), [(hp / win) * (wp / win), win * win, win * win]),
                &x.device(),
            );
            for block in &stage.blocks {
                x = block.forward(x, Some(mask.clone()));
            }
            outs.push(layer_norm(norm, x.clone(), LN_EPS).permute([0, 3, 1, 2]));
            if let Some(down) = &stage.downsample {
                x = down.forward(x);
            }
        }
        outs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_index_matches_the_official_construction() {
        let idx = relative_position_index(2);
        // Tokens (0,0),(0,1),(1,0),(1,1); table side 3: token 0 vs 3 is (dy, dx) = (-1, -1) -> 0.
        assert_eq!(idx.len(), 16);
        assert_eq!(idx[3], 0);
        assert_eq!(idx[0], 4); // same token: centre of the 3x3 table
        assert_eq!(idx[12], 8); // token 3 vs 0: (1, 1)
        assert_eq!(*relative_position_index(4).iter().max().unwrap(), 48);
    }

    #[test]
    fn shift_mask_separates_regions() {
        // 8x8 map, window 4, shift 2: window (0,0) is one region; window (1,1) mixes four.
        let m = shift_mask(8, 8, 4, 2);
        let n = 16;
        assert!(m[..n * n].iter().all(|&v| v == 0.0));
        let w3 = &m[3 * n * n..4 * n * n];
        // Token 0 (row 4, col 4) and token 3 (row 4, col 7) lie in different column regions.
        assert_eq!(w3[3], -100.0);
        assert_eq!(w3[1], 0.0);
    }

    #[test]
    fn window_partition_round_trips() {
        use crate::ops::window_attention::{window_partition, window_reverse};
        let dev = Device::flex();
        let x = Tensor::<4>::from_data(
            TensorData::new((0..2 * 8 * 12 * 3).map(|v| v as f32).collect::<Vec<_>>(), [2, 8, 12, 3]),
            &dev,
        );
        let w = window_partition(x.clone(), 4);
        assert_eq!(w.dims(), [2 * 2 * 3, 16, 3]);
        // Window 1 of image 0 starts at column 4 of row 0.
        let first: Vec<f32> = w.clone().slice([1..2, 0..1, 0..3]).into_data().try_to_vec().unwrap();
        assert_eq!(first, vec![12.0, 13.0, 14.0]);
        let back = window_reverse(w, 4, 2, 8, 12);
        assert_eq!(back.into_data().try_to_vec::<f32>().unwrap(), x.into_data().try_to_vec::<f32>().unwrap());
    }

    #[test]
    fn patch_merging_order_and_padding() {
        let dev = Device::flex();
        // One channel, 2x2 map a b / c d: the concatenation is a, c, b, d.
        let x = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [1, 2, 2, 1]), &dev);
        assert_eq!(merge_patches(x).into_data().try_to_vec::<f32>().unwrap(), vec![1.0, 3.0, 2.0, 4.0]);
        // A 3x3 map pads to 4x4: the bottom-right group is (9, 0, 0, 0).
        let x =
            Tensor::<4>::from_data(TensorData::new((1..=9).map(|v| v as f32).collect::<Vec<_>>(), [1, 3, 3, 1]), &dev);
        let m = merge_patches(x);
        assert_eq!(m.dims(), [1, 2, 2, 4]);
        let last: Vec<f32> = m.slice([0..1, 1..2, 1..2, 0..4]).into_data().try_to_vec().unwrap();
        assert_eq!(last, vec![9.0, 0.0, 0.0, 0.0]);
        assert_eq!(PatchMerging::new(3, &dev).reduction.weight.dims(), [12, 6]);
    }
}
