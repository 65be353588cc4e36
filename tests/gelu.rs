//! The vectorised exact GELU against burn's (libm erf) forward and backward, its erf against
//! libm's, and its gradient against finite differences.

mod common;

use common::*;
use swindepth::ops::{gelu, math};

#[test]
fn erf_matches_libm() {
    let mut worst = 0f64;
    for i in -60000..=60000 {
        let x = i as f32 * 1e-4;
        worst = worst.max((math::erf(x) as f64 - libm::erf(x as f64)).abs());
    }
    assert!(worst < 4e-7, "erf max error {worst}");
}

#[test]
fn matches_burn_gelu_forward_and_backward() {
    let dev = ad();
    let mut r = rng(41);
    let mut xv = uniform(&mut r, 5000, -6.0, 6.0);
    xv.extend([0.0, -0.0, 1e-8, -1e-8, 20.0, -20.0, 90.0, -90.0, 1e4, -1e4]);
    let gv = uniform(&mut r, xv.len(), -1.0, 1.0);
    let n = xv.len();
    let run = |ours: bool| {
        let x = tensor(xv.clone(), [n], &dev).require_grad();
        let y = if ours { gelu::gelu(x.clone()) } else { burn::tensor::activation::gelu(x.clone()) };
        let grads = (y.clone() * tensor(gv.clone(), [n], &dev)).sum().backward();
        (values(y), values(x.grad(&grads).unwrap()))
    };
    let (y0, g0) = run(false);
    let (y1, g1) = run(true);
    assert_close(&y1, &y0, 1e-6, 1e-6, "output");
    assert_close(&g1, &g0, 1e-6, 1e-5, "input gradient");
}

#[test]
fn gradient_matches_finite_differences() {
    let mut r = rng(42);
    let x = uniform(&mut r, 64, -4.0, 4.0);
    let g = uniform(&mut r, 64, -1.0, 1.0);
    let dx = gelu::backward(&x, g.clone());
    let loss = |x: &[f32]| -> f64 { gelu::forward(x).iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum() };
    for k in 0..x.len() {
        let fd = central_diff(loss, &x, k, 1e-2);
        assert!((fd - dx[k]).abs() < 1e-3, "dx[{k}] {} vs {fd}", dx[k]);
    }
}
