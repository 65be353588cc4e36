//! The LayerNorm kernel against burn's module (forward and the gradients of the input, γ and
//! β) and against finite differences.

mod common;

use burn::module::Param;
use burn::nn::LayerNormConfig;
use common::*;
use swindepth::ops::layer_norm::{self, layer_norm};

#[test]
fn matches_burn_layer_norm_forward_and_backward() {
    let dev = ad();
    let mut r = rng(61);
    for (rows, c, offset) in [(7, 5, 0.0), (300, 64, 3.0), (3, 1, 0.0), (130, 24, -20.0)] {
        let mut ln = LayerNormConfig::new(c).init(&dev);
        ln.gamma = Param::from_tensor(tensor(uniform(&mut r, c, 0.5, 1.5), [c], &dev));
        ln.beta = Some(Param::from_tensor(tensor(uniform(&mut r, c, -0.5, 0.5), [c], &dev)));
        let xv: Vec<f32> = uniform(&mut r, rows * c, -2.0, 2.0).iter().map(|v| v + offset).collect();
        let gv = uniform(&mut r, rows * c, -1.0, 1.0);
        let run = |ours: bool| {
            let x = tensor(xv.clone(), [rows, c], &dev).require_grad();
            let y = if ours { layer_norm(&ln, x.clone(), 1e-5) } else { ln.forward(x.clone()) };
            let grads = (y.clone() * tensor(gv.clone(), [rows, c], &dev)).sum().backward();
            let beta = ln.beta.as_ref().unwrap();
            (
                values(y),
                values(x.grad(&grads).unwrap()),
                values(ln.gamma.val().grad(&grads).unwrap()),
                values(beta.val().grad(&grads).unwrap()),
            )
        };
        let (y0, gx0, gg0, gb0) = run(false);
        let (y1, gx1, gg1, gb1) = run(true);
        let what = format!("{rows}x{c} offset {offset}");
        assert_close(&y1, &y0, 1e-5, 1e-5, &format!("{what}: output"));
        assert_close(&gx1, &gx0, 1e-4, 1e-4, &format!("{what}: input gradient"));
        assert_close(&gg1, &gg0, 1e-4, 1e-4, &format!("{what}: gamma gradient"));
        assert_close(&gb1, &gb0, 1e-4, 1e-4, &format!("{what}: beta gradient"));
    }
}

#[test]
fn gradients_match_finite_differences() {
    let mut r = rng(62);
    let (rows, c) = (3, 6);
    let x = uniform(&mut r, rows * c, -1.0, 1.0);
    let gamma = uniform(&mut r, c, 0.5, 1.5);
    let beta = uniform(&mut r, c, -0.5, 0.5);
    let g = uniform(&mut r, rows * c, -1.0, 1.0);
    let dot = |y: Vec<f32>| -> f64 { y.iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum() };
    let (dx, dg, db) = layer_norm::backward(&x, &gamma, &g, 1e-5);
    for k in 0..x.len() {
        let fd = central_diff(|v| dot(layer_norm::forward(v, &gamma, &beta, 1e-5)), &x, k, 1e-2);
        assert!((fd - dx[k]).abs() < 2e-3, "dx[{k}] {} vs {fd}", dx[k]);
    }
    for k in 0..c {
        let fd = central_diff(|v| dot(layer_norm::forward(&x, v, &beta, 1e-5)), &gamma, k, 1e-2);
        assert!((fd - dg[k]).abs() < 2e-3, "dgamma[{k}] {} vs {fd}", dg[k]);
        let fd = central_diff(|v| dot(layer_norm::forward(&x, &gamma, v, 1e-5)), &beta, k, 1e-2);
        assert!((fd - db[k]).abs() < 2e-3, "dbeta[{k}] {} vs {fd}", db[k]);
    }
}
