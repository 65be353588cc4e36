//! The stride-1 convolution kernel against burn's convolution (forward and all gradients),
//! with and without bias, padded and not, edge shapes, and against finite differences.

mod common;

use burn::module::Param;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::tensor::Device;
use common::*;
use swindepth::ops::conv::{self, ConvShape};

#[allow(clippy::too_many_arguments)]
fn check(n: usize, cin: usize, cout: usize, h: usize, w: usize, k: usize, pad: usize, bias: bool, seed: u64) {
    let dev = ad();
    let mut r = rng(seed);
    let mut c = Conv2dConfig::new([cin, cout], [k, k])
        .with_padding(if pad == 0 { PaddingConfig2d::Valid } else { PaddingConfig2d::Explicit(pad, pad, pad, pad) })
        .with_bias(bias)
        .init(&dev);
    c.weight = Param::from_tensor(tensor(uniform(&mut r, cout * cin * k * k, -0.5, 0.5), [cout, cin, k, k], &dev));
    if bias {
        c.bias = Some(Param::from_tensor(tensor(uniform(&mut r, cout, -0.5, 0.5), [cout], &dev)));
    }
    let xv = uniform(&mut r, n * cin * h * w, -1.0, 1.0);
    let (ho, wo) = (h + 2 * pad + 1 - k, w + 2 * pad + 1 - k);
    let gv = uniform(&mut r, n * cout * ho * wo, -1.0, 1.0);
    let what = format!("n{n} {cin}->{cout} {h}x{w} k{k} p{pad} bias {bias}");
    let run = |ours: bool| {
        let x = tensor(xv.clone(), [n, cin, h, w], &dev).require_grad();
        let y = if ours { conv::conv2d(&c, x.clone()) } else { c.forward(x.clone()) };
        let g = tensor(gv.clone(), [n, cout, ho, wo], &dev);
        let grads = (y.clone() * g).sum().backward();
        let gx = values(x.grad(&grads).unwrap());
        let gw = values(c.weight.val().grad(&grads).unwrap());
        let gb = c.bias.as_ref().map(|b| values(b.val().grad(&grads).unwrap()));
        (values(y), gx, gw, gb)
    };
    let (y0, gx0, gw0, gb0) = run(false);
    let (y1, gx1, gw1, gb1) = run(true);
    assert_close(&y1, &y0, 1e-4, 1e-4, &format!("{what}: output"));
    assert_close(&gx1, &gx0, 1e-3, 1e-4, &format!("{what}: input gradient"));
    assert_close(&gw1, &gw0, 1e-3, 1e-4, &format!("{what}: weight gradient"));
    if let (Some(a), Some(b)) = (gb1, gb0) {
        assert_close(&a, &b, 1e-3, 1e-4, &format!("{what}: bias gradient"));
    }
}

#[test]
fn matches_burn_convolution_forward_and_backward() {
    check(2, 5, 7, 9, 11, 3, 1, true, 1);
    check(2, 5, 7, 9, 11, 3, 1, false, 2);
    check(1, 4, 3, 6, 13, 1, 0, true, 3);
    check(2, 3, 6, 7, 8, 3, 0, true, 4);
    check(1, 6, 2, 5, 5, 1, 1, false, 5);
    check(3, 2, 4, 4, 17, 5, 2, true, 6);
}

#[test]
fn edge_shapes_of_the_shifted_products() {
    // One-pixel-wide and one-row images, padding wider than the kernel needs, a kernel as
    // large as the padded image, several images (the padded buffer is reused).
    check(2, 3, 2, 4, 1, 3, 1, true, 9);
    check(1, 2, 3, 1, 6, 3, 1, false, 10);
    check(2, 2, 2, 5, 4, 3, 2, true, 11);
    check(1, 3, 2, 3, 3, 5, 1, true, 12);
    check(3, 4, 5, 6, 7, 1, 1, true, 13);
}

#[test]
fn planes_smaller_than_the_channels_go_through_the_unfolded_input() {
    // Output pixels per image <= output channels (the pose ResNet's deep layers): im2col.
    check(3, 6, 40, 2, 3, 3, 1, true, 14);
    check(2, 4, 20, 4, 1, 3, 1, false, 15);
    check(2, 3, 16, 5, 4, 3, 0, true, 16);
    check(1, 2, 30, 3, 4, 5, 2, false, 17);
    check(4, 8, 8, 1, 4, 3, 1, true, 18);
}

#[test]
fn gradients_match_finite_differences() {
    let mut r = rng(8);
    let s = ConvShape { n: 1, cin: 2, h: 5, w: 6, cout: 3, k: 3, pad: 1 };
    let x = uniform(&mut r, s.n * s.cin * s.h * s.w, -1.0, 1.0);
    let wt = uniform(&mut r, s.cout * s.cin * 9, -1.0, 1.0);
    let g = uniform(&mut r, s.n * s.cout * s.ho() * s.wo(), -1.0, 1.0);
    let loss = |x: &[f32], w: &[f32]| -> f64 {
        conv::forward(x, w, None, s).iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
    };
    let (dx, dw, _) = conv::backward(&x, &wt, &g, s, true, false);
    let dx = dx.unwrap();
    for k in [0, 7, 29, 59] {
        let fd = central_diff(|v| loss(v, &wt), &x, k, 1e-2);
        assert!((fd - dx[k]).abs() < 1e-2, "dx[{k}] {} vs {fd}", dx[k]);
    }
    for k in [0, 13, 53] {
        let fd = central_diff(|v| loss(&x, v), &wt, k, 1e-2);
        assert!((fd - dw[k]).abs() < 1e-2, "dw[{k}] {} vs {fd}", dw[k]);
    }
    let _ = Device::flex();
}
