//! The fused projection against Monodepth2's composed BackprojectDepth + Project3D and
//! against finite differences.

mod common;

use burn::tensor::{Device, Tensor};
use common::*;
use swindepth::geometry::{intrinsics, mat4_tensor, transformation_from_parameters};
use swindepth::ops::projection::{self, ProjShape, project_depth};

const B: usize = 2;
const H: usize = 5;
const W: usize = 7;

fn inputs(dev: &Device) -> (Vec<f32>, Tensor<3>, Tensor<3>, Vec<f32>) {
    let mut r = rng(21);
    let depth = uniform(&mut r, B * H * W, 2.0, 20.0);
    let (k, inv) = intrinsics(4.0, 3.5, 3.1, 2.2);
    let t = transformation_from_parameters(
        tensor(vec![0.02, -0.01, 0.03, -0.01, 0.02, 0.0], [B, 3], dev),
        tensor(vec![0.1, -0.05, 0.9, -0.2, 0.0, 1.1], [B, 3], dev),
        false,
    );
    let p = mat4_tensor(&[k, k], dev).matmul(t).slice([0..B, 0..3, 0..4]);
    let weights = uniform(&mut r, B * H * W * 2, -1.0, 1.0);
    (depth, mat4_tensor(&[inv, inv], dev), p, weights)
}

#[test]
fn forward_matches_composed() {
    let dev = Device::flex();
    let (depth, inv_k, p, _) = inputs(&dev);
    let d = || tensor::<4>(depth.clone(), [B, 1, H, W], &dev);
    let fast = values(project_depth(d(), inv_k.clone(), p.clone()));
    let slow = values(projection::reference(d(), inv_k, p));
    assert_close(&fast, &slow, 1e-5, 1e-4, "grid");
}

#[test]
fn backward_matches_composed() {
    let dev = ad();
    let (depth, inv_k, p, weights) = inputs(&dev);
    let run = |fast: bool| {
        let d = tensor::<4>(depth.clone(), [B, 1, H, W], &dev).require_grad();
        let pp = p.clone().detach().require_grad();
        let grid = if fast {
            project_depth(d.clone(), inv_k.clone(), pp.clone())
        } else {
            projection::reference(d.clone(), inv_k.clone(), pp.clone())
        };
        let grads = (grid * tensor::<4>(weights.clone(), [B, H, W, 2], &dev)).sum().backward();
        (values(d.grad(&grads).unwrap()), values(pp.grad(&grads).unwrap()))
    };
    let (gd, gp) = run(true);
    let (rd, rp) = run(false);
    assert_close(&gd, &rd, 1e-6, 1e-3, "depth gradient");
    assert_close(&gp, &rp, 1e-5, 1e-3, "P gradient");
}

#[test]
fn backward_matches_finite_differences() {
    let dev = Device::flex();
    let (depth, inv_k, p, weights) = inputs(&dev);
    let (inv_k, p) = (values(inv_k), values(p));
    let s = ProjShape { b: B, h: H, w: W };
    let f = |d: &[f32], p: &[f32]| -> f64 {
        projection::forward(d, &inv_k, p, s).iter().zip(&weights).map(|(a, b)| *a as f64 * *b as f64).sum()
    };
    let (gd, gp) = projection::backward(&depth, &inv_k, &p, &weights, s);
    for k in 0..depth.len() {
        let fd = central_diff(|d| f(d, &p), &depth, k, 1e-2);
        assert!((fd - gd[k]).abs() < 1e-4 + 1e-2 * fd.abs(), "depth[{k}]: fd {fd} vs {}", gd[k]);
    }
    for k in 0..p.len() {
        let fd = central_diff(|q| f(&depth, q), &p, k, 1e-3 * (1.0 + p[k].abs()));
        assert!((fd - gp[k]).abs() < 1e-3 + 1e-2 * fd.abs(), "p[{k}]: fd {fd} vs {}", gp[k]);
    }
}
