//! FeatDepth's feature-metric loss (`train --feature-metric W`): its terms against their
//! formulas, a gradient where the photometric error has none (a textureless region), the
//! feature network, and a run with it that resumes exactly and saves weights without it.

mod common;

use burn::tensor::{Device, Tensor};
use common::training::*;
use common::{TempDir, ad, rng, tensor, values};
use swindepth::geometry::{intrinsics, mat4_identity, mat4_tensor};
use swindepth::loss::feature_metric::{convergent, discriminative, feature_error, feature_net_loss};
use swindepth::loss::objective::{FrameFeatures, Frames, ObjectiveOptions, objective};
use swindepth::model::feature::{FEATURE_CHANNELS, FeatureNet};
use swindepth::train::{TrainOptions, read_log};

fn scalar(t: Tensor<1>) -> f64 {
    values(t)[0] as f64
}

#[test]
fn the_feature_terms_equal_their_formulas() {
    let dev = Device::flex();
    let (h, w) = (3, 5);
    // Features: a ramp 0.1 x in channel 0 and 0.2 x^2 in channel 1; a uniform image.
    let mut f = vec![0.0; 2 * h * w];
    for y in 0..h {
        for x in 0..w {
            f[y * w + x] = 0.1 * x as f32;
            f[h * w + y * w + x] = 0.2 * (x * x) as f32;
        }
    }
    let features = tensor(f.clone(), [1, 2, h, w], &dev);
    let image = tensor(vec![0.5; 3 * h * w], [1, 3, h, w], &dev);
    // |d/dx| per pixel pair: 0.1 and 0.2 |2x + 1| (x = 0..3), averaged over the 2 channels;
    // the image's weight exp(0) = 1; no change along y.
    let dx: f64 = (0..4).map(|x| (0.1 + 0.2 * (2 * x + 1) as f64) / 2.0).sum::<f64>() / 4.0;
    let d = scalar(discriminative(features.clone(), image.clone()));
    assert!((d + dx).abs() < 1e-5, "discriminative {d} vs {}", -dx);
    // Second differences: 0 for the ramp, 0.4 for the square (over all elements of both).
    let c = scalar(convergent(features.clone()));
    assert!((c - 0.2).abs() < 1e-5, "convergent {c}");
    // An image edge lowers the discriminative weight there: exp(-|dI|).
    let mut edge = vec![0.5; 3 * h * w];
    for ch in 0..3 {
        for y in 0..h {
            for x in 3..w {
                edge[ch * h * w + y * w + x] = 1.0;
            }
        }
    }
    let weighted = scalar(discriminative(features.clone(), tensor(edge, [1, 3, h, w], &dev)));
    let want = ((0..4).map(|x| (0.1 + 0.2 * (2 * x + 1) as f64) / 2.0 * if x == 2 { (-0.5f64).exp() } else { 1.0 }))
        .sum::<f64>()
        / 4.0;
    assert!((weighted + want).abs() < 1e-5, "{weighted} vs {}", -want);
    // The per-pixel error: the mean over channels of |a - b|.
    let e = values(feature_error(features.clone(), features.clone().add_scalar(0.25)));
    assert!(e.iter().all(|v| (v - 0.25).abs() < 1e-6) && e.len() == h * w);
    // The network's loss: reconstruction + 1e-3 (discriminative + convergent).
    let recon = image.clone().add_scalar(0.1);
    let l = scalar(feature_net_loss(features, recon, image));
    assert!((l - (0.1 + 1e-3 * (-dx + 0.2))).abs() < 1e-5, "{l}");
}

/// One uniform (textureless) target and source, a camera moving sideways: the photometric
/// error does not depend on the depth; features that vary across the region make it.
#[test]
fn the_feature_metric_error_gives_a_textureless_region_a_gradient() {
    let dev = ad();
    let (h, w) = (16, 32);
    let (k, inv_k) = intrinsics(20.0, 20.0, 16.0, 8.0);
    let uniform = || tensor(vec![0.4; 3 * h * w], [1, 3, h, w], &dev);
    let mut pose = mat4_identity();
    pose[0][3] = 0.2;
    let ramp: Vec<f32> = (0..h * w).map(|p| (p % w) as f32 / w as f32).collect();
    let ramp = tensor(ramp, [1, 1, h, w], &dev);
    let frames = |features: bool| Frames {
        target: uniform(),
        target_scaled: vec![uniform()],
        sources: vec![uniform()],
        sources_scaled: Vec::new(),
        k: mat4_tensor(&[k], &dev),
        inv_k: mat4_tensor(&[inv_k], &dev),
        learned_k: false,
        features: features.then(|| FrameFeatures { target: ramp.clone(), sources: vec![ramp.clone()] }),
    };
    let mut opts = ObjectiveOptions { smoothness: 0.0, feature_metric: 1.0, ..Default::default() };
    opts.reprojection.disable_automasking = true;
    let gradient = |features: bool| {
        let disp = tensor(vec![0.3; h * w], [1, 1, h, w], &dev).require_grad();
        let poses = [mat4_tensor(&[pose], &dev)];
        let out = objective(std::slice::from_ref(&disp), &poses, &frames(features), &opts, &mut rng(1));
        values(disp.grad(&out.total.backward()).unwrap())
    };
    let photometric = gradient(false);
    let with_features = gradient(true);
    let norm = |g: &[f32]| g.iter().map(|v| v.abs()).sum::<f32>();
    assert!(norm(&photometric) < 1e-6, "the photometric error is flat here: {}", norm(&photometric));
    assert!(norm(&with_features) > 1e-3, "the feature-metric error is not: {}", norm(&with_features));
}

#[test]
fn the_feature_network_reconstructs_with_bounded_features() {
    let dev = Device::flex();
    let net = FeatureNet::new(&dev);
    let x = Tensor::<4>::random([2, 3, 32, 64], burn::tensor::Distribution::Default, &dev);
    let (features, recon) = net.forward(x);
    assert_eq!(features.dims(), [2, FEATURE_CHANNELS, 32, 64]);
    assert_eq!(recon.dims(), [2, 3, 32, 64]);
    assert!(values(features).iter().all(|v| v.abs() < 1.0));
    assert!(values(recon).iter().all(|v| (0.0..=1.0).contains(v)));
}

#[test]
fn a_run_with_the_feature_metric_resumes_exactly_and_its_weights_hold_no_feature_network() {
    let dir = TempDir::new("feature-metric");
    let world = dir.0.join("world");
    tiny_world(&world);
    let mut opts = tiny_options(&world);
    opts.objective.feature_metric = 1.0;
    let full = dir.0.join("full");
    train(&opts, &full, false).unwrap();
    let reference = read_log(&full.join("log.jsonl")).unwrap().0;
    let part = dir.0.join("part");
    train(&TrainOptions { steps: Some(4), ..opts.clone() }, &part, false).unwrap();
    train(&opts, &part, true).unwrap();
    let resumed = read_log(&part.join("log.jsonl")).unwrap().0;
    assert_eq!(reference.len(), 6);
    for ((sa, a), (sb, b)) in reference.iter().zip(&resumed) {
        assert!(sa == sb && (a - b).abs() <= 1e-5 * a.abs(), "step {sa}: {a} vs {b}");
    }
    // The same run without it has another loss (the term is in the objective).
    let plain = dir.0.join("plain");
    train(&tiny_options(&world), &plain, false).unwrap();
    let without = read_log(&plain.join("log.jsonl")).unwrap().0;
    assert!((without[0].1 - reference[0].1).abs() > 1e-3, "{without:?} vs {reference:?}");
    // The weights a model predicts with hold no feature network; they load as any others.
    let tensors = common::safetensors_bytes(&part.join("weights.safetensors"));
    assert!(tensors.keys().all(|k| !k.starts_with("features.")), "{:?}", tensors.keys().collect::<Vec<_>>());
    assert!(tensors.keys().any(|k| k.starts_with("depth.")));
    let (_, nets) = load_weights(&part.join("weights.safetensors"));
    assert!(nets.features.is_none());
    // The demo preset trains with it (weight 1), the paper's does not.
    let preset = |p: swindepth::train::Preset| p.options(world.clone(), world.clone()).objective.feature_metric;
    assert_eq!((preset(swindepth::train::Preset::Demo), preset(swindepth::train::Preset::Paper)), (1.0, 0.0));
    // Not with the depth loss alone, and not negative.
    let mut bad = opts.clone();
    bad.objective.feature_metric = -1.0;
    assert!(format!("{:#}", bad.check().unwrap_err()).contains("--feature-metric"));
    bad.objective.feature_metric = 1.0;
    bad.set_supervision(swindepth::loss::supervision::Supervision::Depth);
    // The preset's term goes with the view-synthesis loss; set again, it is refused.
    assert_eq!(bad.objective.feature_metric, 0.0);
    bad.check().unwrap();
    bad.objective.feature_metric = 1.0;
    assert!(format!("{:#}", bad.check().unwrap_err()).contains("--feature-metric goes with"));
}
