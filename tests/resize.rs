//! The bilinear resize kernel and its composed GPU path (`separable`) against burn's
//! interpolation (forward and input gradient) for up- and downsampling at odd sizes, and
//! against finite differences.

mod common;

use common::*;
use swindepth::ops::resize::{self, resize};

#[test]
fn matches_burn_interpolation_forward_and_backward() {
    let dev = ad();
    let mut r = rng(21);
    for (n, c, ih, iw, oh, ow) in
        [(2, 3, 5, 7, 10, 14), (1, 2, 6, 20, 192, 640), (2, 1, 9, 13, 4, 5), (1, 2, 1, 1, 3, 4), (1, 1, 3, 8, 7, 3)]
    {
        let xv = uniform(&mut r, n * c * ih * iw, -1.0, 1.0);
        let gv = uniform(&mut r, n * c * oh * ow, -1.0, 1.0);
        let run = |path: usize| {
            let x = tensor(xv.clone(), [n, c, ih, iw], &dev).require_grad();
            let y = match path {
                0 => resize::reference(x.clone(), oh, ow),
                1 => resize(x.clone(), oh, ow),
                _ => resize::separable(x.clone(), oh, ow),
            };
            let grads = (y.clone() * tensor(gv.clone(), [n, c, oh, ow], &dev)).sum().backward();
            (values(y), values(x.grad(&grads).unwrap()))
        };
        let (y0, g0) = run(0);
        for (path, name) in [(1, "kernel"), (2, "separable")] {
            let (y1, g1) = run(path);
            let what = format!("{name} {n}x{c} {ih}x{iw} -> {oh}x{ow}");
            assert_close(&y1, &y0, 1e-5, 1e-5, &format!("{what}: output"));
            assert_close(&g1, &g0, 1e-4, 1e-4, &format!("{what}: input gradient"));
        }
    }
}

#[test]
fn gradient_matches_finite_differences() {
    let mut r = rng(22);
    let (ih, iw, oh, ow) = (4, 5, 9, 7);
    let x = uniform(&mut r, ih * iw, -1.0, 1.0);
    let g = uniform(&mut r, oh * ow, -1.0, 1.0);
    let loss = |x: &[f32]| -> f64 {
        resize::forward(x, 1, ih, iw, oh, ow).iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
    };
    let dx = resize::backward(&g, 1, ih, iw, oh, ow);
    for k in 0..ih * iw {
        let fd = central_diff(loss, &x, k, 1e-2);
        assert!((fd - dx[k]).abs() < 1e-3, "dx[{k}] {} vs {fd}", dx[k]);
    }
}
