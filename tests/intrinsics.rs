//! Learned intrinsics (`train --intrinsics learn`, issue 24): through the warp, with the
//! synthetic world's exact depth and motion, the photometric error is least at the true focal
//! lengths and its gradient on the learned parameters points there; that gradient (the
//! inverse intrinsics folded into the fused projection's matrix) equals finite differences.

mod common;

use burn::tensor::{Device, Tensor};
use common::*;
use swindepth::data::kitti::{CameraCalib, Side, gt_depth_path, image_path};
use swindepth::geometry::{mat4_mul, mat4_rigid_inverse, mat4_tensor};
use swindepth::io::{load_depth_png, load_rgb};
use swindepth::loss::objective::{Frames, warp_error};
use swindepth::model::intrinsics::LearnedIntrinsics;
use swindepth::synth::{self, SynthOptions, drive_folder};

/// One target with both neighbours of the synthetic world, its exact depth and motions.
struct Scene {
    target: Tensor<4>,
    sources: Vec<Tensor<4>>,
    motions: Vec<Tensor<3>>,
    depth: Tensor<4>,
    k: [f64; 4],
    size: (usize, usize),
}

fn scene(dir: &std::path::Path, dev: &Device) -> Scene {
    let opts = SynthOptions { drives: 2, frames: 3, lidar: false, ..SynthOptions::default() };
    synth::generate(dir, &opts, &|| {}).unwrap();
    let folder = drive_folder(0);
    let (w, h) = (opts.width, opts.height);
    let img = |f: u32| {
        let i = load_rgb(&image_path(dir, &folder, Side::Left, f, "png")).unwrap();
        tensor::<4>(i.data, [1, 3, h, w], dev)
    };
    let (fx, fy, cx, cy) = CameraCalib::read(&dir.join(synth::DATE), 2).unwrap().intrinsics();
    let poses = swindepth::data::kitti::read_poses(&dir.join(&folder).join("poses.txt")).unwrap();
    let rel = |s: usize| mat4_tensor(&[mat4_mul(&mat4_rigid_inverse(&poses[s]), &poses[1])], dev);
    // The exact depth; the sky at 100 m.
    let depth = load_depth_png(&gt_depth_path(dir, &folder, Side::Left, 1)).unwrap().data;
    let depth = tensor::<4>(depth.iter().map(|&d| if d > 0.0 { d } else { 100.0 }).collect(), [1, 1, h, w], dev);
    Scene {
        target: img(1),
        sources: vec![img(0), img(2)],
        motions: vec![rel(0), rel(2)],
        depth,
        k: [fx, fy, cx, cy],
        size: (w, h),
    }
}

/// The photometric error of both sources warped with a learned camera starting at `k`, and
/// its gradient on the camera's four parameters.
fn error_and_gradient(s: &Scene, k: [f64; 4]) -> (f32, Vec<f32>) {
    let (w, h) = s.size;
    let cams = LearnedIntrinsics::new(&[k], w, h, &s.target.device());
    let (km, inv_k) = cams.matrices(&[0], &[false], w, h);
    let frames = Frames {
        target: s.target.clone(),
        target_scaled: vec![],
        sources: s.sources.clone(),
        sources_scaled: Vec::new(),
        k: km,
        inv_k,
        learned_k: true,
        features: None,
    };
    let loss = s
        .sources
        .iter()
        .zip(&s.motions)
        .map(|(src, m)| warp_error(&s.depth, src, m, &frames).mean())
        .reduce(|a, b| a + b)
        .unwrap();
    let grads = loss.backward();
    let g = values(cams.raw.val().grad(&grads).expect("a gradient on the learned intrinsics"));
    (values(loss)[0], g)
}

#[test]
fn the_warp_pulls_learned_focal_lengths_to_the_truth() {
    let dir = TempDir::new("learned-k");
    let dev = ad();
    let s = scene(&dir.0, &dev);
    let [fx, fy, cx, cy] = s.k;
    let at = |a: f64, b: f64| error_and_gradient(&s, [fx * a, fy * b, cx, cy]);
    let (exact, _) = at(1.0, 1.0);
    for scale in [0.8, 0.9, 1.1, 1.25] {
        let (e, g) = at(scale, scale);
        eprintln!("focal x{scale}: error {e:.5} (exact {exact:.5}), gradient fx {:.4} fy {:.4}", g[0], g[1]);
        assert!(e > exact, "focal x{scale}: error {e} not above the exact camera's {exact}");
        // Descent moves both focal lengths towards the truth.
        let towards = if scale > 1.0 { 1.0 } else { -1.0 };
        assert!(g[0] * towards > 0.0 && g[1] * towards > 0.0, "focal x{scale}: gradient {g:?} points away");
    }
    // Each focal length alone too.
    let (_, g) = at(1.1, 1.0);
    assert!(g[0] > 0.0, "fx x1.1: {g:?}");
    let (_, g) = at(1.0, 0.9);
    assert!(g[1] < 0.0, "fy x0.9: {g:?}");
}

#[test]
fn the_learned_intrinsics_gradient_equals_finite_differences() {
    let dir = TempDir::new("learned-k-fd");
    let dev = ad();
    let s = scene(&dir.0, &dev);
    let [fx, fy, cx, cy] = s.k;
    let start = [fx * 1.1, fy * 0.95, cx + 3.0, cy - 2.0];
    let (_, g) = error_and_gradient(&s, start);
    let (w, h) = s.size;
    // Central differences on each raw parameter (fx = softplus(a) W, ..., cx = (1/2 + c) W).
    let raw_of = |k: [f64; 4]| {
        let cams = LearnedIntrinsics::new(&[k], w, h, &Device::flex());
        values(cams.raw.val())
    };
    let k_of = |r: &[f32]| {
        let sp = |x: f64| x.exp().ln_1p();
        let (w, h) = (w as f64, h as f64);
        [sp(r[0] as f64) * w, sp(r[1] as f64) * w, (0.5 + r[2] as f64) * w, (0.5 + r[3] as f64) * h]
    };
    let raw = raw_of(start);
    for j in 0..4 {
        let eps = 2e-3f32;
        let mut plus = raw.clone();
        plus[j] += eps;
        let mut minus = raw.clone();
        minus[j] -= eps;
        let fd = (error_and_gradient(&s, k_of(&plus)).0 - error_and_gradient(&s, k_of(&minus)).0) / (2.0 * eps);
        eprintln!("parameter {j}: autodiff {:.5}, finite differences {fd:.5}", g[j]);
        assert!((g[j] - fd).abs() <= 0.05 * fd.abs().max(g[j].abs()) + 1e-3, "parameter {j}: {} vs {fd}", g[j]);
    }
}
