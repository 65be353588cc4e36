//! The window-attention kernel (image layout, shift by index arithmetic) against the official
//! composition of burn ops (pad, roll, partition, attention, reverse, roll back, crop) in whole
//! Swin blocks, W-MSA and SW-MSA, with and without padding (forward and the gradients of the
//! input and every attention parameter), and against finite differences.

mod common;

use burn::module::Param;
use burn::tensor::{Tensor, TensorData};
use common::*;
use swindepth::model::swin::{Block, SwinConfig, shift_mask};
use swindepth::ops::window_attention::{self, AttnShape};
use swindepth::ops::{gelu, layer_norm};

/// The official block composed of burn ops: pre-LN, pad, qkv, [`window_attention::reference`]
/// (roll, partition, attention, reverse, roll back), crop, proj, residual; then the MLP.
fn composed_block(block: &Block, x: Tensor<4>, mask: Tensor<3>) -> Tensor<4> {
    let [b, h, w, c] = x.dims();
    let win = block.window_size;
    let (hp, wp) = (h.div_ceil(win) * win, w.div_ceil(win) * win);
    let y = layer_norm::reference(&block.norm1, x.clone());
    let y = y.pad([(0, hp - h), (0, wp - w), (0, 0)], burn::tensor::ops::PadMode::Constant(0.0));
    let shifted = block.shifted.then_some((mask, win / 2));
    let y = window_attention::reference(block.attn.qkv.forward(y), block.attn.bias(), shifted, block.attn.num_heads);
    let x = x + block.attn.proj.forward(y.slice([0..b, 0..h, 0..w, 0..c]));
    let mlp = block.fc2.forward(gelu::reference(block.fc1.forward(layer_norm::reference(&block.norm2, x.clone()))));
    x + mlp
}

/// Block `j` of stage 0 on a `[1, h, w, C]` map, fused vs composed.
fn check_block(h: usize, w: usize, j: usize, seed: u64) {
    let dev = ad();
    let mut r = rng(seed);
    let cfg = SwinConfig {
        embed_dim: 8,
        depths: vec![2],
        num_heads: vec![2],
        drop_path_rate: 0.0,
        ..SwinConfig::swindepth()
    };
    let mut enc = cfg.init(&dev);
    let mut block = enc.stages.remove(0).blocks.remove(j);
    // Bias table far from zero so that it matters.
    let t = block.attn.bias_table.dims();
    block.attn.bias_table = Param::from_tensor(tensor(uniform(&mut r, t[0] * t[1], -1.0, 1.0), [t[0], t[1]], &dev));
    let c = 8;
    let win = block.window_size;
    let (hp, wp) = (h.div_ceil(win) * win, w.div_ceil(win) * win);
    let mask = Tensor::<3>::from_data(
        TensorData::new(shift_mask(hp, wp, win, win / 2), [(hp / win) * (wp / win), win * win, win * win]),
        &dev,
    );
    let xv = uniform(&mut r, h * w * c, -1.0, 1.0);
    let gv = uniform(&mut r, h * w * c, -1.0, 1.0);
    let what = format!("{h}x{w} block {j} (shifted {})", block.shifted);
    let run = |fused: bool| {
        let x = tensor(xv.clone(), [1, h, w, c], &dev).require_grad();
        let y = if fused {
            block.forward(x.clone(), Some(mask.clone()))
        } else {
            composed_block(&block, x.clone(), mask.clone())
        };
        let grads = (y.clone() * tensor(gv.clone(), [1, h, w, c], &dev)).sum().backward();
        let g = |p: &Param<Tensor<2>>| values(p.val().grad(&grads).unwrap());
        (
            values(y),
            values(x.grad(&grads).unwrap()),
            g(&block.attn.qkv.weight),
            g(&block.attn.bias_table),
            g(&block.attn.proj.weight),
        )
    };
    let (y0, gx0, gq0, gb0, gp0) = run(false);
    let (y1, gx1, gq1, gb1, gp1) = run(true);
    assert_close(&y1, &y0, 1e-5, 1e-5, &format!("{what}: output"));
    assert_close(&gx1, &gx0, 1e-4, 1e-4, &format!("{what}: input gradient"));
    assert_close(&gq1, &gq0, 1e-4, 1e-4, &format!("{what}: qkv weight gradient"));
    assert_close(&gb1, &gb0, 1e-4, 1e-4, &format!("{what}: bias table gradient"));
    assert_close(&gp1, &gp0, 1e-4, 1e-4, &format!("{what}: proj weight gradient"));
}

#[test]
fn blocks_match_the_composed_official_path() {
    check_block(8, 12, 0, 51); // W-MSA, whole windows
    check_block(8, 12, 1, 52); // SW-MSA, whole windows
    check_block(6, 10, 1, 53); // SW-MSA on a padded map (8x12)
    check_block(5, 3, 0, 54); // W-MSA, padded, one window
}

#[test]
fn gradients_match_finite_differences() {
    let mut r = rng(55);
    let s = AttnShape { b: 2, h: 4, w: 8, heads: 2, head_dim: 3, window: 4, shift: 2 };
    let (n, c) = (16, 6);
    let qkv = uniform(&mut r, s.b * s.h * s.w * 3 * c, -1.0, 1.0);
    let bias = uniform(&mut r, s.heads * n * n, -1.0, 1.0);
    let mask = shift_mask(s.h, s.w, s.window, s.shift);
    let g = uniform(&mut r, s.b * s.h * s.w * c, -1.0, 1.0);
    let loss = |qkv: &[f32], bias: &[f32]| -> f64 {
        let (out, _) = window_attention::forward(qkv, bias, Some(&mask), &s, false);
        out.iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
    };
    let (out, probs) = window_attention::forward(&qkv, &bias, Some(&mask), &s, true);
    // Keeping the probabilities for the backward does not change the output.
    assert_eq!(out, window_attention::forward(&qkv, &bias, Some(&mask), &s, false).0);
    let probs = probs.expect("kept when asked for");
    let (dqkv, dbias) = window_attention::backward(&qkv, &probs, &g, &s);
    for k in (0..qkv.len()).step_by(7) {
        let fd = central_diff(|v| loss(v, &bias), &qkv, k, 1e-2);
        assert!((fd - dqkv[k]).abs() < 2e-3, "dqkv[{k}] {} vs {fd}", dqkv[k]);
    }
    for k in (0..bias.len()).step_by(5) {
        let fd = central_diff(|v| loss(&qkv, v), &bias, k, 1e-2);
        assert!((fd - dbias[k]).abs() < 2e-3, "dbias[{k}] {} vs {fd}", dbias[k]);
    }
}
