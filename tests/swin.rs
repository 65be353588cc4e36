//! The SwinDepth encoder: parameter count at the paper's configuration, shapes and gradients
//! at a small one.

mod common;

use burn::tensor::Device;
use common::*;
use swindepth::model::swin::SwinConfig;
use swindepth::model::trainable_params;

#[test]
fn full_configuration_has_the_official_parameter_count() {
    let enc = SwinConfig::swindepth().init(&Device::flex());
    assert_eq!(trainable_params(&enc), 21_729_976);
}

fn small() -> SwinConfig {
    SwinConfig { embed_dim: 16, depths: vec![2, 2, 2, 2], num_heads: vec![1, 2, 4, 8], ..SwinConfig::swindepth() }
}

#[test]
fn stochastic_depth_only_in_training() {
    // On a plain device the forward is deterministic; on an autodiff device with a high drop
    // rate, two forwards differ.
    let mut r = rng(32);
    let data = uniform(&mut r, 3 * 16 * 16, 0.0, 1.0);
    let cfg = SwinConfig { drop_path_rate: 0.9, ..small() };
    let dev = Device::flex();
    let enc = cfg.init(&dev);
    let a = values(enc.forward(tensor(data.clone(), [1, 3, 16, 16], &dev)).remove(3));
    let b = values(enc.forward(tensor(data.clone(), [1, 3, 16, 16], &dev)).remove(3));
    assert_eq!(a, b);
    let dev = ad();
    let enc = cfg.init(&dev);
    let outs: Vec<Vec<f32>> =
        (0..4).map(|_| values(enc.forward(tensor(data.clone(), [1, 3, 16, 16], &dev)).remove(3))).collect();
    assert!(outs.windows(2).any(|p| p[0] != p[1]), "drop path never changed the output");
}

#[test]
fn features_at_four_scales_including_padded_sizes() {
    let dev = Device::flex();
    let enc = small().init(&dev);
    let mut r = rng(30);
    for (h, w) in [(64, 96), (40, 56)] {
        let x = tensor::<4>(uniform(&mut r, 2 * 3 * h * w, 0.0, 1.0), [2, 3, h, w], &dev);
        let feats = enc.forward(x);
        assert_eq!(feats.len(), 4);
        let (mut fh, mut fw) = (h / 2, w / 2);
        for (i, f) in feats.iter().enumerate() {
            assert_eq!(f.dims(), [2, 16 << i, fh, fw], "stage {i} at {h}x{w}");
            assert!(values(f.clone()).iter().all(|v| v.is_finite()));
            (fh, fw) = (fh.div_ceil(2), fw.div_ceil(2));
        }
    }
}

#[test]
fn gradients_reach_the_input_and_the_bias_tables() {
    let dev = ad();
    // No stochastic depth: a dropped block would (rightly) get no gradient.
    let enc = SwinConfig { drop_path_rate: 0.0, ..small() }.init(&dev);
    let mut r = rng(31);
    let x = tensor::<4>(uniform(&mut r, 3 * 32 * 48, 0.0, 1.0), [1, 3, 32, 48], &dev).require_grad();
    let loss = enc.forward(x.clone()).into_iter().map(|f| f.powi_scalar(2).mean()).reduce(|a, b| a + b).unwrap();
    let grads = loss.backward();
    let gx = values(x.grad(&grads).unwrap());
    assert!(gx.iter().all(|v| v.is_finite()) && gx.iter().any(|v| v.abs() > 0.0));
    let gb = values(enc.stages[3].blocks[1].attn.bias_table.val().grad(&grads).unwrap());
    assert!(gb.iter().any(|v| v.abs() > 0.0), "the shifted block's bias table gets no gradient");
}
