//! The fully connected kernel against burn's `Linear` (forward and the gradients of the input,
//! weight and bias; with and without a bias, 2-D to 4-D inputs, a transposed input) and
//! against finite differences.

mod common;

use burn::module::Param;
use burn::nn::LinearConfig;
use common::*;
use swindepth::ops::linear::{self, linear};

#[test]
fn matches_burn_linear_forward_and_backward() {
    let dev = ad();
    let mut r = rng(71);
    // (input shape, d_out, bias, read through a transpose of the first two dimensions)
    let cases: [(&[usize], usize, bool, bool); 6] = [
        (&[7, 5], 3, true, false),
        (&[300, 64], 192, true, false),
        (&[2, 9, 13, 24], 48, false, false),
        (&[1, 1], 1, true, false),
        (&[6, 40, 32], 17, true, true),
        (&[600, 128], 256, false, false),
    ];
    for (shape, d_out, bias, transposed) in cases {
        let d_in = *shape.last().unwrap();
        let n: usize = shape.iter().product();
        let mut layer = LinearConfig::new(d_in, d_out).with_bias(bias).init(&dev);
        layer.weight = Param::from_tensor(tensor(uniform(&mut r, d_in * d_out, -0.5, 0.5), [d_in, d_out], &dev));
        if bias {
            layer.bias = Some(Param::from_tensor(tensor(uniform(&mut r, d_out, -1.0, 1.0), [d_out], &dev)));
        }
        let xv = uniform(&mut r, n, -2.0, 2.0);
        let mut out_shape = shape.to_vec();
        *out_shape.last_mut().unwrap() = d_out;
        let gv = uniform(&mut r, out_shape.iter().product(), -1.0, 1.0);
        let run = |ours: bool| -> Vec<Vec<f32>> {
            macro_rules! go {
                ($d:literal) => {{
                    let mut dims: [usize; $d] = shape.try_into().unwrap();
                    if transposed {
                        dims.swap(0, 1);
                    }
                    let x = tensor(xv.clone(), dims, &dev).require_grad();
                    // A transposed view: the kernel reads it through a contiguous copy.
                    let xin = if transposed { x.clone().swap_dims(0, 1) } else { x.clone() };
                    let y = if ours { linear(&layer, xin) } else { layer.forward(xin) };
                    let g: [usize; $d] = out_shape.clone().try_into().unwrap();
                    let grads = (y.clone() * tensor(gv.clone(), g, &dev)).sum().backward();
                    let mut out = vec![
                        values(y),
                        values(x.grad(&grads).unwrap()),
                        values(layer.weight.val().grad(&grads).unwrap()),
                    ];
                    if let Some(b) = &layer.bias {
                        out.push(values(b.val().grad(&grads).unwrap()));
                    }
                    out
                }};
            }
            match shape.len() {
                2 => go!(2),
                3 => go!(3),
                _ => go!(4),
            }
        };
        let (theirs, ours) = (run(false), run(true));
        assert_eq!(theirs.len(), ours.len());
        for (i, what) in
            ["output", "input gradient", "weight gradient", "bias gradient"].iter().enumerate().take(ours.len())
        {
            let tol = 2e-5 * (d_in.max(n / d_in) as f32).sqrt();
            assert_close(&ours[i], &theirs[i], tol, 1e-4, &format!("{shape:?} -> {d_out}: {what}"));
        }
    }
}

#[test]
fn gradients_match_finite_differences() {
    let mut r = rng(72);
    let (rows, d_in, d_out) = (4, 5, 3);
    let x = uniform(&mut r, rows * d_in, -1.0, 1.0);
    let w = uniform(&mut r, d_in * d_out, -1.0, 1.0);
    let b = uniform(&mut r, d_out, -1.0, 1.0);
    let g = uniform(&mut r, rows * d_out, -1.0, 1.0);
    let dot = |y: Vec<f32>| -> f64 { y.iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum() };
    let (dx, dw, db) = linear::backward(&x, &w, &g, d_in, d_out, true, true);
    let (dx, dw) = (dx.unwrap(), dw.unwrap());
    for k in 0..x.len() {
        let fd = central_diff(|v| dot(linear::forward(v, &w, Some(&b), d_in, d_out)), &x, k, 1e-2);
        assert!((fd - dx[k]).abs() < 1e-3, "dx[{k}] {} vs {fd}", dx[k]);
    }
    for k in 0..w.len() {
        let fd = central_diff(|v| dot(linear::forward(&x, v, Some(&b), d_in, d_out)), &w, k, 1e-2);
        assert!((fd - dw[k]).abs() < 1e-3, "dW[{k}] {} vs {fd}", dw[k]);
    }
    for k in 0..d_out {
        let fd = central_diff(|v| dot(linear::forward(&x, &w, Some(v), d_in, d_out)), &b, k, 1e-2);
        assert!((fd - db[k]).abs() < 1e-3, "db[{k}] {} vs {fd}", db[k]);
    }
    // Without a bias the product alone: the same as with a zero bias.
    let zero = vec![0f32; d_out];
    assert_eq!(linear::forward(&x, &w, None, d_in, d_out), linear::forward(&x, &w, Some(&zero), d_in, d_out));
    let (none_x, none_w, _) = linear::backward(&x, &w, &g, d_in, d_out, false, false);
    assert!(none_x.is_none() && none_w.is_none(), "gradients computed that nobody asked for");
}

#[test]
fn patch_embedding_matches_the_strided_convolution() {
    use burn::nn::conv::Conv2dConfig;
    use swindepth::ops::linear::patch_embedding;
    let dev = ad();
    let mut r = rng(74);
    // (batch, channels in, height, width, patch, channels out): Swin's 2x2 and ViT's 16x16.
    for (b, cin, h, w, p, cout) in [(2, 3, 6, 10, 2, 8), (1, 3, 32, 48, 16, 5), (1, 4, 5, 7, 2, 3)] {
        let mut conv = Conv2dConfig::new([cin, cout], [p, p]).with_stride([p, p]).init(&dev);
        conv.weight =
            Param::from_tensor(tensor(uniform(&mut r, cout * cin * p * p, -0.5, 0.5), [cout, cin, p, p], &dev));
        conv.bias = Some(Param::from_tensor(tensor(uniform(&mut r, cout, -1.0, 1.0), [cout], &dev)));
        let xv = uniform(&mut r, b * cin * h * w, 0.0, 1.0);
        let (gh, gw) = (h / p, w / p);
        let gv = uniform(&mut r, b * gh * gw * cout, -1.0, 1.0);
        let run = |ours: bool| -> Vec<Vec<f32>> {
            let x = tensor(xv.clone(), [b, cin, h, w], &dev).require_grad();
            let y =
                if ours { patch_embedding(&conv, x.clone()) } else { conv.forward(x.clone()).permute([0, 2, 3, 1]) };
            assert_eq!(y.dims(), [b, gh, gw, cout]);
            let grads = (y.clone() * tensor(gv.clone(), [b, gh, gw, cout], &dev)).sum().backward();
            vec![
                values(y),
                values(x.grad(&grads).unwrap()),
                values(conv.weight.val().grad(&grads).unwrap()),
                values(conv.bias.as_ref().unwrap().val().grad(&grads).unwrap()),
            ]
        };
        let (theirs, ours) = (run(false), run(true));
        for (i, what) in ["output", "input gradient", "weight gradient", "bias gradient"].iter().enumerate() {
            assert_close(&ours[i], &theirs[i], 1e-4, 1e-4, &format!("{b}x{cin}x{h}x{w} patch {p}: {what}"));
        }
    }
}
