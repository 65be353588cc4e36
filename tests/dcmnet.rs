//! DCMNet: parameter counts (the paper's decoder and whole depth network), disparity shapes at
//! a small configuration with every ablation switch, adaptive-pooling bins and upsampling.

mod common;

use burn::tensor::Device;
use burn::tensor::module::adaptive_avg_pool2d;
use common::*;
use swindepth::model::dcmnet::DcmConfig;
use swindepth::model::swin::SwinConfig;
use swindepth::model::trainable_params;
use swindepth::ops::resize::resize;

#[test]
fn parameter_counts_match_the_official_network() {
    let dev = Device::flex();
    let dec = DcmConfig::swindepth().init(&dev);
    assert_eq!(trainable_params(&dec), 3_420_420);
    let enc = SwinConfig::swindepth().init(&dev);
    assert_eq!(trainable_params(&enc) + trainable_params(&dec), 25_150_396);
}

#[test]
fn ablations_change_the_parameter_count_as_expected() {
    let dev = Device::flex();
    let full = DcmConfig::swindepth();
    let n = |c: DcmConfig| trainable_params(&c.init(&dev));
    // No PPM: 4 pooling ConvModules and the 3x3 bottleneck become one 1x1 lateral 512 -> 128.
    let no_ppm = n(DcmConfig { ppm: false, ..full.clone() });
    assert_eq!(3_420_420 - no_ppm, 4 * (512 * 128 + 256) + (1024 * 128 * 9 + 256) - (512 * 128 + 256));
    // No top-down addition: same parameters, different wiring.
    assert_eq!(n(DcmConfig { top_down: false, ..full.clone() }), 3_420_420);
    // No dense concatenation: every fpn_bottleneck takes 128 channels.
    let no_dense = n(DcmConfig { dense: false, ..full });
    assert_eq!(3_420_420 - no_dense, (3 + 2 + 1) * 128 * 128 * 9);
}

#[test]
fn disparities_at_four_scales_for_every_variant() {
    let dev = Device::flex();
    let enc =
        SwinConfig { embed_dim: 16, depths: vec![1, 1, 1, 1], num_heads: vec![1, 2, 4, 8], ..SwinConfig::swindepth() }
            .init(&dev);
    let mut r = rng(40);
    let (h, w) = (64, 96);
    let feats = enc.forward(tensor(uniform(&mut r, 2 * 3 * h * w, 0.0, 1.0), [2, 3, h, w], &dev));
    let base = DcmConfig { in_channels: vec![16, 32, 64, 128], channels: 32, ..DcmConfig::swindepth() };
    for cfg in [
        base.clone(),
        DcmConfig { ppm: false, ..base.clone() },
        DcmConfig { top_down: false, ..base.clone() },
        DcmConfig { dense: false, ..base.clone() },
    ] {
        let disps = cfg.init(&dev).forward(&feats);
        assert_eq!(disps.len(), 4);
        for (s, d) in disps.iter().enumerate() {
            assert_eq!(d.dims(), [2, 1, h >> s, w >> s], "{cfg:?} scale {s}");
            // A sigmoid's range in f32 is [0, 1]: a logit above 16.6 rounds to 1 (the randomly
            // drawn decoder reaches one now and then).
            let v = values(d.clone());
            assert!(v.iter().all(|v| (0.0..=1.0).contains(v)), "sigmoid range");
            let mean = v.iter().sum::<f32>() / v.len() as f32;
            assert!(mean > 0.0 && mean < 1.0, "{cfg:?} scale {s}: all saturated ({mean})");
        }
    }
}

#[test]
fn adaptive_pooling_uses_overlapping_bins() {
    // PyTorch's bins: [floor(i*n/k), ceil((i+1)*n/k)); 5 -> 3 gives {0,1}, {1,2,3}, {3,4}.
    let dev = Device::flex();
    let x = tensor::<4>(vec![1.0, 2.0, 4.0, 8.0, 16.0], [1, 1, 1, 5], &dev);
    let p = values(adaptive_avg_pool2d(x, [1, 3]));
    assert_close(&p, &[1.5, 14.0 / 3.0, 12.0], 1e-6, 1e-6, "bins");
}

#[test]
fn bilinear_resize_uses_half_pixel_centres() {
    let dev = Device::flex();
    let x = tensor::<4>(vec![0.0, 1.0], [1, 1, 1, 2], &dev);
    let y = values(resize(x, 1, 4));
    assert_close(&y, &[0.0, 0.25, 0.75, 1.0], 1e-6, 0.0, "upsampled");
}
