//! Monodepth2's baselines: ResNet encoders, U-Net depth decoder, pose network — parameter
//! counts at full size and shapes at a small input; the ablation backbones train.

mod common;

use burn::tensor::Device;
use common::*;
use swindepth::model::pose::PoseDecoder;
use swindepth::model::resnet::ResnetLayers;
use swindepth::model::trainable_params;
use swindepth::model::unet::UnetDecoder;

#[test]
fn parameter_counts_match_monodepth2_without_the_classifier() {
    let dev = Device::flex();
    let r18 = ResnetLayers::R18.init(1, &dev);
    let dec = UnetDecoder::new(&ResnetLayers::R18.num_ch_enc(), &dev);
    assert_eq!(trainable_params(&r18), 11_689_512 - 513_000);
    assert_eq!(trainable_params(&r18) + trainable_params(&dec), 14_329_236);
    let pose_enc = ResnetLayers::R18.init(2, &dev);
    let pose_dec = PoseDecoder::new(512, &dev);
    assert_eq!(trainable_params(&pose_enc) + trainable_params(&pose_dec), 12_500_492);
    // torchvision's resnet50 has 25,557,032 parameters, 2,049,000 of them in its classifier.
    assert_eq!(trainable_params(&ResnetLayers::R50.init(1, &dev)), 25_557_032 - 2_049_000);
    // Monodepth2's other --num_layers: torchvision's resnet34 (21,797,672, 513,000 in the
    // classifier) and resnet152 (60,192,808, 2,049,000).
    assert_eq!(trainable_params(&ResnetLayers::R34.init(1, &dev)), 21_797_672 - 513_000);
    assert_eq!(trainable_params(&ResnetLayers::R152.init(1, &dev)), 60_192_808 - 2_049_000);
}

#[test]
fn shapes_of_depth_and_pose_networks() {
    let dev = Device::flex();
    let mut r = rng(50);
    let (h, w) = (64, 96);
    for depth in [ResnetLayers::R18, ResnetLayers::R34, ResnetLayers::R50] {
        let enc = depth.init(1, &dev);
        let feats = enc.forward(tensor(uniform(&mut r, 3 * h * w, 0.0, 1.0), [1, 3, h, w], &dev));
        for (i, (f, c)) in feats.iter().zip(depth.num_ch_enc()).enumerate() {
            assert_eq!(f.dims(), [1, c, h >> (i + 1), w >> (i + 1)], "{depth:?} feature {i}");
        }
        let disps = UnetDecoder::new(&depth.num_ch_enc(), &dev).forward(&feats, [h, w]);
        for (s, d) in disps.iter().enumerate() {
            assert_eq!(d.dims(), [1, 1, h >> s, w >> s]);
            assert!(values(d.clone()).iter().all(|v| *v > 0.0 && *v < 1.0));
        }
    }
    let pose_enc = ResnetLayers::R18.init(2, &dev);
    let feats = pose_enc.forward(tensor(uniform(&mut r, 2 * 6 * h * w, 0.0, 1.0), [2, 6, h, w], &dev));
    let (axisangle, translation) = PoseDecoder::new(512, &dev).forward(feats[4].clone());
    assert_eq!(axisangle.dims(), [2, 2, 3]);
    assert_eq!(translation.dims(), [2, 2, 3]);
    // The 0.01 scaling keeps initial motions small.
    assert!(values(translation).iter().all(|v| v.abs() < 0.1));
}

#[test]
fn swin_with_unet_decoder_gives_four_scales() {
    use swindepth::model::network::{DecoderConfig, EncoderConfig, NetConfig};
    use swindepth::model::swin::SwinConfig;
    let dev = Device::flex();
    let swin =
        SwinConfig { embed_dim: 16, depths: vec![2, 2, 2, 2], num_heads: vec![1, 2, 2, 4], ..SwinConfig::swindepth() };
    let config = NetConfig {
        encoder: EncoderConfig::Swin(swin),
        decoder: DecoderConfig::Unet,
        height: 64,
        width: 96,
        pose: false,
        pose_input_scale: 1,
        init: Default::default(),
        translation_gain: 1.0,
        pose_model: Default::default(),
        pose_frames: 2,
    };
    let nets = config.init(&dev).unwrap();
    let mut r = rng(51);
    let disps = nets.depth.forward(tensor(uniform(&mut r, 3 * 64 * 96, 0.0, 1.0), [1, 3, 64, 96], &dev));
    assert_eq!(disps.len(), 4);
    for (s, d) in disps.iter().enumerate() {
        assert_eq!(d.dims(), [1, 1, 64 >> s, 96 >> s]);
    }
    // ResNet + DCMNet is refused with a reason rather than built wrong.
    let bad = NetConfig {
        decoder: DecoderConfig::Dcmnet(swindepth::model::dcmnet::DcmConfig::swindepth()),
        ..NetConfig::monodepth2(ResnetLayers::R18)
    };
    assert!(format!("{:#}", bad.init(&dev).err().unwrap()).contains("not supported"));
}

#[test]
fn batch_norm_running_variance_is_unbiased_as_in_pytorch() {
    use swindepth::model::norm::batch_norm;
    let dev = ad();
    let bn = burn::nn::BatchNormConfig::new(2).init(&dev);
    let mut r = rng(52);
    let (b, h, w) = (2, 3, 4);
    let x = uniform(&mut r, b * 2 * h * w, -1.0, 3.0);
    let _ = batch_norm(&bn, tensor(x.clone(), [b, 2, h, w], &dev));
    let n = (b * h * w) as f64;
    let var = values(bn.running_var.value_sync());
    let mean = values(bn.running_mean.value_sync());
    for c in 0..2 {
        let vals: Vec<f64> = (0..b)
            .flat_map(|i| (0..h * w).map(move |k| (i, k)))
            .map(|(i, k)| x[(i * 2 + c) * h * w + k] as f64)
            .collect();
        let m = vals.iter().sum::<f64>() / n;
        let unbiased = vals.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
        assert!((mean[c] as f64 - 0.1 * m).abs() < 1e-5, "running mean {c}");
        assert!(
            (var[c] as f64 - (0.9 + 0.1 * unbiased)).abs() < 1e-5,
            "running var {c}: {} vs {}",
            var[c],
            0.9 + 0.1 * unbiased
        );
    }
}

/// One training step of each new ablation backbone on the tiny world: the dilated ResNet-101
/// at full size, a small ViT (the ViT-B/16 code path with fewer channels and blocks).
#[test]
fn the_ablation_backbones_train() {
    use swindepth::model::architecture::Architecture;
    use swindepth::model::network::{EncoderConfig, NetConfig};
    use swindepth::model::vit::VitConfig;
    let dir = TempDir::new("backbones");
    let world = dir.0.join("world");
    common::training::tiny_world(&world);
    let small_vit = VitConfig { embed_dim: 64, depth: 2, num_heads: 2, ..VitConfig::vit_b16() };
    let nets = [
        NetConfig { height: 64, width: 96, ..Architecture::Resnet101DilatedUnet.config() },
        NetConfig {
            height: 64,
            width: 96,
            encoder: EncoderConfig::Vit(small_vit),
            ..Architecture::VitB16Unet.config()
        },
    ];
    for (k, net) in nets.into_iter().enumerate() {
        let mut opts = common::training::tiny_options(&world);
        opts.net = net;
        opts.steps = Some(2);
        opts.val_samples = Some(2);
        let run = dir.0.join(format!("run{k}"));
        let summary = common::training::train(&opts, &run, false).expect("train");
        assert_eq!(summary.position.step, 2);
        assert!(summary.last_loss.is_some_and(f64::is_finite), "{:?}", summary.last_loss);
        let (config, _) = common::training::load_weights(&run.join("weights.safetensors"));
        assert_eq!(config.encoder, opts.net.encoder);
    }
}
