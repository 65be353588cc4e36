//! The multi-scale objective end to end on the synthetic world: the exact depth and pose
//! score far better than a constant depth, gradients reach every disparity scale and the
//! pose, and the scale weightings combine as documented.

mod common;

use burn::tensor::{Device, Tensor};
use common::*;
use swindepth::data::kitti::{CameraCalib, Side, gt_depth_path, image_path};
use swindepth::geometry::{intrinsics, mat4_mul, mat4_rigid_inverse, mat4_tensor};
use swindepth::io::{load_depth_png, load_rgb};
use swindepth::loss::objective::{Frames, ObjectiveOptions, ScaleWeighting, combine_scales, objective};
use swindepth::ops::resize::resize;
use swindepth::synth::{self, SynthOptions, drive_folder};

#[test]
fn exact_geometry_scores_far_better_than_constant_depth() {
    let dir = TempDir::new("objective");
    let opts = SynthOptions { drives: 2, frames: 3, lidar: false, ..SynthOptions::default() };
    synth::generate(&dir.0, &opts, &|| {}).unwrap();
    let dev = ad();
    let folder = drive_folder(0);
    let (w, h) = (opts.width, opts.height);
    let img = |f: u32| {
        let i = load_rgb(&image_path(&dir.0, &folder, Side::Left, f, "png")).unwrap();
        tensor::<4>(i.data, [1, 3, h, w], &dev)
    };
    let calib = CameraCalib::read(&dir.0.join(synth::DATE), 2).unwrap();
    let (fx, fy, cx, cy) = calib.intrinsics();
    let (k, inv_k) = intrinsics(fx, fy, cx, cy);
    let poses = swindepth::data::kitti::read_poses(&dir.0.join(&folder).join("poses.txt")).unwrap();
    let rel = |s: usize| mat4_tensor(&[mat4_mul(&mat4_rigid_inverse(&poses[s]), &poses[1])], &dev);
    let target = img(1);
    let frames = Frames {
        target_scaled: (0..4).map(|s| resize(target.clone(), h >> s, w >> s)).collect(),
        target,
        sources: vec![img(0), img(2)],
        sources_scaled: Vec::new(),
        k: mat4_tensor(&[k], &dev),
        inv_k: mat4_tensor(&[inv_k], &dev),
        learned_k: false,
        features: None,
    };
    // Sigmoid disparity whose depth is the exact depth (sky: the far end of the range).
    let oo = ObjectiveOptions::default();
    let depth = load_depth_png(&gt_depth_path(&dir.0, &folder, Side::Left, 1)).unwrap().data;
    let to_sigmoid = |d: f32| {
        let d = if d > 0.0 { d.clamp(oo.min_depth, oo.max_depth) } else { oo.max_depth };
        ((1.0 / d - 1.0 / oo.max_depth) / (1.0 / oo.min_depth - 1.0 / oo.max_depth)).clamp(0.0, 1.0)
    };
    let exact = tensor::<4>(depth.iter().map(|&d| to_sigmoid(d)).collect(), [1, 1, h, w], &dev);
    let constant = tensor::<4>(vec![to_sigmoid(10.0); h * w], [1, 1, h, w], &dev);
    let pyramid = |d: Tensor<4>| -> Vec<Tensor<4>> {
        (0..4).map(|s| if s == 0 { d.clone() } else { resize(d.clone(), h >> s, w >> s) }).collect()
    };
    let mut r = rng(5);
    let poses_t = vec![rel(0), rel(2)];
    let good = values(objective(&pyramid(exact), &poses_t, &frames, &oo, &mut r).total)[0];
    let bad = values(objective(&pyramid(constant), &poses_t, &frames, &oo, &mut r).total)[0];
    eprintln!("objective: exact {good:.4}, constant depth {bad:.4}");
    assert!(good < 0.7 * bad, "exact geometry ({good}) is not clearly better than constant depth ({bad})");

    // Gradients reach every scale's disparity and the pose.
    let leaves: Vec<Tensor<4>> = (0..4)
        .map(|s| tensor::<4>(vec![0.2; (h >> s) * (w >> s)], [1, 1, h >> s, w >> s], &dev).require_grad())
        .collect();
    let pose = rel(0).require_grad();
    let out = objective(&leaves, &[pose.clone(), rel(2)], &frames, &oo, &mut r);
    assert_eq!(out.per_scale.len(), 4);
    let grads = out.total.backward();
    for (s, l) in leaves.iter().enumerate() {
        let g = values(l.grad(&grads).unwrap());
        assert!(g.iter().all(|v| v.is_finite()) && g.iter().any(|v| v.abs() > 0.0), "scale {s} gets no gradient");
    }
    let gp = values(pose.grad(&grads).unwrap());
    assert!(gp.iter().all(|v| v.is_finite()) && gp.iter().any(|v| v.abs() > 0.0), "pose gets no gradient");
}

#[test]
fn scale_weightings() {
    let dev = Device::flex();
    let l: Vec<Tensor<1>> = [1.0f32, 2.0, 3.0, 4.0].iter().map(|&v| tensor::<1>(vec![v], [1], &dev)).collect();
    let mean = values(combine_scales(&l, ScaleWeighting::Monodepth2))[0];
    assert!((mean - 2.5).abs() < 1e-6);
    let official = values(combine_scales(&l, ScaleWeighting::Official))[0];
    let expect = (1.0 + 0.2 + 0.03 + 0.004) / 1.111;
    assert!((official - expect).abs() < 1e-6, "{official} vs {expect}");
}
