//! The source-resolution kernel for a 3x3 convolution of resized, concatenated maps against
//! burn's interpolation + concatenation + convolution (forward, input and weight gradients)
//! at integer and odd factors, downsampling and the identity, and against finite differences.

mod common;

use common::*;
use swindepth::ops::resize_conv::{self, ResizeConvShape, conv3x3_of_resized};

/// `parts` as (channels, height, width); output `cout x oh x ow`, batch `n`.
fn check(n: usize, parts: &[(usize, usize, usize)], cout: usize, oh: usize, ow: usize, seed: u64) {
    let dev = ad();
    let mut r = rng(seed);
    let cin: usize = parts.iter().map(|p| p.0).sum();
    let xs: Vec<Vec<f32>> = parts.iter().map(|&(c, h, w)| uniform(&mut r, n * c * h * w, -1.0, 1.0)).collect();
    let wv = uniform(&mut r, cout * cin * 9, -0.5, 0.5);
    let gv = uniform(&mut r, n * cout * oh * ow, -1.0, 1.0);
    let what = format!("n{n} {parts:?} -> {cout}x{oh}x{ow}");
    let run = |ours: bool| {
        let x: Vec<_> =
            xs.iter().zip(parts).map(|(v, &(c, h, w))| tensor(v.clone(), [n, c, h, w], &dev).require_grad()).collect();
        let weight = tensor(wv.clone(), [cout, cin, 3, 3], &dev).require_grad();
        let y = if ours {
            conv3x3_of_resized(&x, weight.clone(), oh, ow)
        } else {
            resize_conv::reference(&x, weight.clone(), oh, ow)
        };
        let grads = (y.clone() * tensor(gv.clone(), [n, cout, oh, ow], &dev)).sum().backward();
        let gx: Vec<Vec<f32>> = x.iter().map(|t| values(t.grad(&grads).unwrap())).collect();
        (values(y), gx, values(weight.grad(&grads).unwrap()))
    };
    let (y0, gx0, gw0) = run(false);
    let (y1, gx1, gw1) = run(true);
    assert_close(&y1, &y0, 1e-4, 1e-4, &format!("{what}: output"));
    for (i, (a, b)) in gx1.iter().zip(&gx0).enumerate() {
        assert_close(a, b, 1e-3, 1e-4, &format!("{what}: gradient of part {i}"));
    }
    assert_close(&gw1, &gw0, 1e-3, 1e-4, &format!("{what}: weight gradient"));
}

#[test]
fn matches_resize_concat_convolution_forward_and_backward() {
    // DCMNet's dense bottleneck in miniature: levels at 1/1, 1/2, 1/4 of twice the finest.
    check(2, &[(4, 6, 10), (3, 3, 5), (2, 2, 3)], 5, 12, 20, 31);
    // One part, odd factor, and a part already at the output size.
    check(1, &[(3, 5, 7)], 4, 11, 16, 32);
    check(1, &[(2, 7, 9), (3, 4, 4)], 3, 7, 9, 33);
    // Downsampling, and single-pixel inputs and outputs.
    check(1, &[(2, 9, 12)], 3, 4, 5, 34);
    check(2, &[(2, 1, 1), (1, 1, 3)], 2, 3, 4, 35);
    check(1, &[(2, 4, 4)], 2, 1, 1, 36);
}

#[test]
fn gradients_match_finite_differences() {
    let mut r = rng(37);
    // Two parts: one upsampled by an odd factor, one downsampled.
    let s = ResizeConvShape { n: 2, parts: vec![(2, 3, 4), (1, 9, 11)], cout: 2, oh: 7, ow: 9 };
    let xs: Vec<Vec<f32>> = s.parts.iter().map(|&(c, h, w)| uniform(&mut r, s.n * c * h * w, -1.0, 1.0)).collect();
    let wt = uniform(&mut r, s.cout * 3 * 9, -0.5, 0.5);
    let g = uniform(&mut r, s.n * s.cout * s.oh * s.ow, -1.0, 1.0);
    let dot = |y: Vec<f32>| -> f64 { y.iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum() };
    let run = |xs: &[Vec<f32>], wt: &[f32]| {
        let refs: Vec<&[f32]> = xs.iter().map(|x| x.as_slice()).collect();
        dot(resize_conv::forward(&refs, wt, &s))
    };
    let refs: Vec<&[f32]> = xs.iter().map(|x| x.as_slice()).collect();
    let (dx, dw) = resize_conv::backward(&refs, &wt, &g, &s, &[true, true]);
    for (i, dxi) in dx.iter().enumerate() {
        let dxi = dxi.as_ref().expect("wanted");
        for k in 0..xs[i].len() {
            let fd = central_diff(
                |v| {
                    let mut ys = xs.clone();
                    ys[i] = v.to_vec();
                    run(&ys, &wt)
                },
                &xs[i],
                k,
                1e-2,
            );
            assert!((fd - dxi[k]).abs() < 2e-3, "part {i} dx[{k}] {} vs {fd}", dxi[k]);
        }
    }
    for k in 0..wt.len() {
        let fd = central_diff(|v| run(&xs, v), &wt, k, 1e-2);
        assert!((fd - dw[k]).abs() < 2e-3, "dw[{k}] {} vs {fd}", dw[k]);
    }
    let (dx, _) = resize_conv::backward(&refs, &wt, &g, &s, &[false, true]);
    assert!(dx[0].is_none() && dx[1].is_some(), "only the wanted part gradients are computed");
}
