//! The fused BatchNorm kernel (training and inference, with no tail, ReLU, or a residual and
//! ReLU) against burn's `batch_norm_train` / `batch_norm` and `relu` (forward, the batch
//! statistics, and the gradients of the input, γ, β and the residual), and against finite
//! differences.

mod common;

use burn::tensor::Tensor;
use common::*;
use swindepth::ops::batch_norm::{self, Layout, Tail};

/// (shape, offset added to x): channels of one value per image, a large mean against the
/// spread, one image, planes that are not multiples of the sums' blocks.
const CASES: [([usize; 4], f32); 5] =
    [([2, 3, 4, 5], 0.0), ([4, 16, 9, 23], 5.0), ([1, 8, 1, 1], 0.0), ([3, 5, 31, 37], -20.0), ([6, 32, 8, 28], 0.5)];

#[test]
fn training_matches_burn_forward_statistics_and_gradients() {
    let dev = ad();
    let mut r = rng(71);
    for (shape, offset) in CASES {
        let [_, c, _, _] = shape;
        let len: usize = shape.iter().product();
        let xv: Vec<f32> = uniform(&mut r, len, -2.0, 2.0).iter().map(|v| v + offset).collect();
        let rv = uniform(&mut r, len, -1.0, 1.0);
        let gv = uniform(&mut r, len, -1.0, 1.0);
        let (gamma, beta) = (uniform(&mut r, c, 0.5, 1.5), uniform(&mut r, c, -0.5, 0.5));
        for (tail, with_residual) in [(Tail::Identity, false), (Tail::Relu, false), (Tail::Relu, true)] {
            let run = |ours: bool| {
                let x = tensor(xv.clone(), shape, &dev).require_grad();
                let g = tensor(gamma.clone(), [c], &dev).require_grad();
                let b = tensor(beta.clone(), [c], &dev).require_grad();
                let res = tensor(rv.clone(), shape, &dev).require_grad();
                let out = match (ours, with_residual) {
                    (true, false) => batch_norm::train(x.clone(), g.clone(), b.clone(), 1e-5, tail),
                    (true, true) => batch_norm::train_add_relu(x.clone(), g.clone(), b.clone(), res.clone(), 1e-5),
                    (false, w) => {
                        batch_norm::reference_train(x.clone(), g.clone(), b.clone(), w.then(|| res.clone()), 1e-5, tail)
                    }
                };
                let grads = (out.output.clone() * tensor(gv.clone(), shape, &dev)).sum().backward();
                let dr = if with_residual { values(res.grad(&grads).unwrap()) } else { Vec::new() };
                (
                    [values(out.output), values(out.mean), values(out.variance)],
                    [
                        values(x.grad(&grads).unwrap()),
                        values(g.grad(&grads).unwrap()),
                        values(b.grad(&grads).unwrap()),
                        dr,
                    ],
                )
            };
            let (v0, g0) = run(false);
            let (v1, g1) = run(true);
            let what = format!("{shape:?} offset {offset} {tail:?} residual {with_residual}");
            for (name, a, b) in [("output", &v1[0], &v0[0]), ("mean", &v1[1], &v0[1]), ("variance", &v1[2], &v0[2])] {
                assert_close(a, b, 2e-5, 2e-5, &format!("{what}: {name}"));
            }
            for (name, a, b) in
                [("dx", &g1[0], &g0[0]), ("dgamma", &g1[1], &g0[1]), ("dbeta", &g1[2], &g0[2]), ("dr", &g1[3], &g0[3])]
            {
                assert_close(a, b, 2e-4, 2e-4, &format!("{what}: {name}"));
            }
        }
    }
}

#[test]
fn inference_matches_burn_batch_norm() {
    let dev = burn::tensor::Device::flex();
    let mut r = rng(72);
    for (shape, offset) in CASES {
        let [_, c, _, _] = shape;
        let len: usize = shape.iter().product();
        let x: Vec<f32> = uniform(&mut r, len, -2.0, 2.0).iter().map(|v| v + offset).collect();
        let res = uniform(&mut r, len, -1.0, 1.0);
        let p: Vec<Vec<f32>> = [(0.5, 1.5), (-0.5, 0.5), (offset - 1.0, offset + 1.0), (0.2, 3.0)]
            .iter()
            .map(|&(lo, hi)| uniform(&mut r, c, lo, hi))
            .collect();
        let t1 = |i: usize| -> Tensor<1> { tensor(p[i].clone(), [c], &dev) };
        for (tail, with_residual) in [(Tail::Identity, false), (Tail::Relu, false), (Tail::Relu, true)] {
            let residual = with_residual.then(|| tensor(res.clone(), shape, &dev));
            let x = tensor(x.clone(), shape, &dev);
            let ours = batch_norm::eval(x.clone(), t1(0), t1(1), t1(2), t1(3), residual.clone(), 1e-5, tail);
            let theirs = batch_norm::reference_eval(x, t1(0), t1(1), t1(2), t1(3), residual, 1e-5, tail);
            let what = format!("{shape:?} offset {offset} {tail:?} residual {with_residual}");
            assert_close(&values(ours), &values(theirs), 2e-5, 2e-5, &what);
        }
    }
}

#[test]
fn gradients_match_finite_differences() {
    let mut r = rng(73);
    let shape = [2, 3, 2, 3];
    let l = Layout { b: shape[0], c: shape[1], plane: shape[2] * shape[3] };
    let len: usize = shape.iter().product();
    let x = uniform(&mut r, len, -1.0, 1.0);
    let res = uniform(&mut r, len, -0.5, 0.5);
    let (gamma, beta) = (uniform(&mut r, 3, 0.5, 1.5), uniform(&mut r, 3, -0.5, 0.5));
    let g = uniform(&mut r, len, -1.0, 1.0);
    let dot = |y: Vec<f32>| -> f64 { y.iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum() };
    let eps = 1e-2;
    for (tail, residual) in [(Tail::Identity, None), (Tail::Relu, None), (Tail::Relu, Some(res.as_slice()))] {
        let what = format!("{tail:?} residual {}", residual.is_some());
        let y =
            |x: &[f32], gm: &[f32], bt: &[f32], rs: Option<&[f32]>| batch_norm::forward(x, l, gm, bt, rs, 1e-5, tail).0;
        // The ReLU's kink: a coordinate is checked only where neither step moves any value
        // across zero (the derivative is one-sided there).
        let signs = |v: Vec<f32>| v.iter().map(|&z| z > 0.0).collect::<Vec<_>>();
        let smooth = |args: [&[f32]; 4], which: usize, k: usize| {
            if tail == Tail::Identity {
                return true;
            }
            let base = signs(y(args[0], args[1], args[2], residual.map(|_| args[3])));
            [eps, -eps].iter().all(|d| {
                let mut a: Vec<Vec<f32>> = args.iter().map(|s| s.to_vec()).collect();
                a[which][k] += d;
                let moved = signs(y(&a[0], &a[1], &a[2], residual.map(|_| a[3].as_slice())));
                moved == base
            })
        };
        let (mean, var) = batch_norm::statistics(&x, l);
        let (dx, dg, db, dr) = batch_norm::backward(&x, l, &gamma, &beta, residual, &mean, &var, 1e-5, tail, &g);
        let rs = residual.unwrap_or(&res);
        let args: [&[f32]; 4] = [&x, &gamma, &beta, rs];
        let mut checked = 0;
        for (which, grad) in [(0, &dx), (1, &dg), (2, &db)] {
            for k in 0..args[which].len() {
                if !smooth(args, which, k) {
                    continue;
                }
                let f = |v: &[f32]| {
                    let mut a: Vec<&[f32]> = args.to_vec();
                    a[which] = v;
                    dot(y(a[0], a[1], a[2], residual.map(|_| a[3])))
                };
                let fd = central_diff(f, args[which], k, eps);
                assert!((fd - grad[k]).abs() < 3e-3, "{what}: gradient {which}[{k}] {} vs {fd}", grad[k]);
                checked += 1;
            }
        }
        if let Some(dr) = dr {
            for k in 0..len {
                if !smooth(args, 3, k) {
                    continue;
                }
                let fd = central_diff(|v| dot(y(&x, &gamma, &beta, Some(v))), rs, k, eps);
                assert!((fd - dr[k]).abs() < 3e-3, "{what}: residual gradient [{k}] {} vs {fd}", dr[k]);
                checked += 1;
            }
        }
        assert!(checked > len, "{what}: only {checked} coordinates away from the ReLU's kink");
    }
}
