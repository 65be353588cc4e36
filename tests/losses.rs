//! SSIM, the fused photometric error, smoothness and minimum reprojection: analytic values,
//! the composed-burn reference, and central finite differences.

mod common;

use burn::tensor::Device;
use common::*;
use swindepth::loss::{
    self, C1, ReprojectionOptions, min_reprojection, normalised_smooth_loss, photometric_error, smooth_loss, ssim,
};
use swindepth::ops::photometric::{self as fused, PlaneShape};

#[test]
fn ssim_of_constant_images_is_analytic() {
    let dev = Device::flex();
    let (a, b) = (0.3f32, 0.7f32);
    let x = tensor::<4>(vec![a; 2 * 5 * 6], [1, 2, 5, 6], &dev);
    let y = tensor::<4>(vec![b; 2 * 5 * 6], [1, 2, 5, 6], &dev);
    // No variance: SSIM = (2ab + C1) / (a^2 + b^2 + C1).
    let expect = (1.0 - (2.0 * a * b + C1) / (a * a + b * b + C1)) / 2.0;
    for v in values(ssim(x.clone(), y.clone())) {
        assert!((v - expect).abs() < 2e-5, "{v} vs {expect}");
    }
    let same = values(ssim(x.clone(), x.clone()));
    assert!(same.iter().all(|v| v.abs() < 1e-6));
    // Photometric error: 0.85 * SSIM + 0.15 * |a - b|.
    let pe = values(photometric_error(x, y));
    let expect_pe = 0.85 * expect + 0.15 * (a - b).abs();
    assert_eq!(pe.len(), 30);
    for v in pe {
        assert!((v - expect_pe).abs() < 2e-5, "{v} vs {expect_pe}");
    }
}

#[test]
fn fused_forward_matches_composed_reference() {
    let mut r = rng(10);
    let dev = Device::flex();
    let shape = [2, 3, 7, 9];
    let n: usize = shape.iter().product();
    let x = uniform(&mut r, n, 0.0, 1.0);
    let y = uniform(&mut r, n, 0.0, 1.0);
    let fast = values(photometric_error(tensor(x.clone(), shape, &dev), tensor(y.clone(), shape, &dev)));
    let slow = values(fused::reference(tensor(x, shape, &dev), tensor(y, shape, &dev)));
    assert_close(&fast, &slow, 1e-5, 1e-4, "photometric forward");
}

#[test]
fn fused_backward_matches_composed_reference() {
    let mut r = rng(11);
    let shape = [2, 3, 6, 8];
    let n: usize = shape.iter().product();
    let x = uniform(&mut r, n, 0.0, 1.0);
    let y = uniform(&mut r, n, 0.0, 1.0);
    let w = uniform(&mut r, 2 * 6 * 8, 0.0, 1.0);
    let grad = |fast: bool| {
        let dev = ad();
        let p = tensor(x.clone(), shape, &dev).require_grad();
        let t = tensor(y.clone(), shape, &dev);
        let out = if fast { photometric_error(p.clone(), t) } else { fused::reference(p.clone(), t) };
        let grads = (out * tensor(w.clone(), [2, 1, 6, 8], &dev)).sum().backward();
        values(p.grad(&grads).unwrap())
    };
    assert_close(&grad(true), &grad(false), 1e-5, 1e-3, "photometric gradient");
}

#[test]
fn fused_backward_matches_finite_differences() {
    let mut r = rng(12);
    let s = PlaneShape { n: 1, c: 2, h: 5, w: 6 };
    let n = 2 * 5 * 6;
    let x = uniform(&mut r, n, 0.0, 1.0);
    let y = uniform(&mut r, n, 0.0, 1.0);
    let w = uniform(&mut r, 30, 0.0, 1.0);
    let f = |x: &[f32]| -> f64 { fused::forward(x, &y, s).iter().zip(&w).map(|(a, b)| *a as f64 * *b as f64).sum() };
    let g = fused::backward(&x, &y, &w, s);
    for k in 0..n {
        let fd = central_diff(f, &x, k, 1e-3);
        assert!((fd - g[k]).abs() < 2e-3 + 2e-2 * fd.abs(), "pred[{k}]: fd {fd} vs {}", g[k]);
    }
}

#[test]
fn smoothness_hand_computed() {
    let dev = Device::flex();
    // disp ramps by 0.1 along x and 0.2 along y; the image is flat, so edge weights are 1.
    let (h, w) = (3, 4);
    let disp: Vec<f32> = (0..h * w).map(|i| 0.1 * (i % w) as f32 + 0.2 * (i / w) as f32).collect();
    let img = vec![0.5; 3 * h * w];
    let v = values(smooth_loss(tensor(disp.clone(), [1, 1, h, w], &dev), tensor(img.clone(), [1, 3, h, w], &dev)));
    assert!((v[0] - 0.3).abs() < 1e-6, "{}", v[0]);
    // An image edge between columns 1 and 2 of height 1 in every channel weights that
    // column difference by exp(-1).
    let mut edged = img;
    for c in 0..3 {
        for y in 0..h {
            for x in 2..w {
                edged[c * h * w + y * w + x] = 1.5;
            }
        }
    }
    let v = values(smooth_loss(tensor(disp.clone(), [1, 1, h, w], &dev), tensor(edged, [1, 3, h, w], &dev)));
    let expect = 0.1 * (2.0 + (-1.0f32).exp()) / 3.0 + 0.2;
    assert!((v[0] - expect).abs() < 1e-6, "{} vs {expect}", v[0]);
    // Normalised smoothness divides disp by its mean: scaling disp changes nothing.
    let a = values(normalised_smooth_loss(
        tensor(disp.clone(), [1, 1, h, w], &dev),
        tensor(vec![0.5; 36], [1, 3, h, w], &dev),
    ));
    let scaled: Vec<f32> = disp.iter().map(|d| d * 3.0).collect();
    let b =
        values(normalised_smooth_loss(tensor(scaled, [1, 1, h, w], &dev), tensor(vec![0.5; 36], [1, 3, h, w], &dev)));
    assert!((a[0] - b[0]).abs() < 1e-5);
}

#[test]
fn smoothness_gradient_matches_finite_differences() {
    let mut r = rng(13);
    let (h, w) = (4, 5);
    let disp = uniform(&mut r, h * w, 0.1, 1.0);
    let img = uniform(&mut r, 3 * h * w, 0.0, 1.0);
    let dev = ad();
    let d = tensor(disp.clone(), [1, 1, h, w], &dev).require_grad();
    let grads = normalised_smooth_loss(d.clone(), tensor(img.clone(), [1, 3, h, w], &dev)).backward();
    let g = values(d.grad(&grads).unwrap());
    let f = |disp: &[f32]| -> f64 {
        let dev = burn::tensor::Device::flex();
        values(normalised_smooth_loss(
            tensor(disp.to_vec(), [1, 1, h, w], &dev),
            tensor(img.clone(), [1, 3, h, w], &dev),
        ))[0] as f64
    };
    for k in 0..disp.len() {
        let fd = central_diff(f, &disp, k, 1e-3);
        assert!((fd - g[k]).abs() < 5e-3 + 2e-2 * fd.abs(), "disp[{k}]: fd {fd} vs {}", g[k]);
    }
}

#[test]
fn min_reprojection_and_automasking() {
    let dev = Device::flex();
    let px = |v: [f32; 2]| tensor::<4>(v.to_vec(), [1, 1, 1, 2], &dev);
    let mut r = rng(14);
    let reproj = || vec![px([1.0, 2.0]), px([3.0, 0.5])];
    let ident = || vec![px([0.2, 9.0]), px([9.0, 9.0])];
    // Min over both sources: [1.0, 0.5].
    let opts = ReprojectionOptions { avg_reprojection: false, disable_automasking: true };
    let (l, map) = min_reprojection(reproj(), Some(ident()), opts, &mut r);
    assert_close(&values(map), &[1.0, 0.5], 1e-6, 0.0, "min");
    assert!((values(l)[0] - 0.75).abs() < 1e-6);
    // Auto-masking: pixel 0 is better explained by the identity (static) source.
    let (l, map) = min_reprojection(reproj(), Some(ident()), ReprojectionOptions::default(), &mut r);
    assert_close(&values(map), &[0.2, 0.5], 1e-4, 0.0, "automask");
    assert!((values(l)[0] - 0.35).abs() < 1e-4);
    // Averaging: mean over sources, then the min against the mean identity error.
    let opts = ReprojectionOptions { avg_reprojection: true, disable_automasking: false };
    let (_, map) = min_reprojection(reproj(), Some(ident()), opts, &mut r);
    assert_close(&values(map), &[2.0, 1.25], 1e-4, 0.0, "avg");
    let _ = loss::IDENTITY_NOISE;
}

#[test]
fn velocity_loss_compares_translation_lengths_with_a_finite_gradient_at_zero() {
    use swindepth::loss::velocity::velocity_loss;
    let dev = ad();
    let pose = |t: [f32; 3]| {
        let mut m = vec![0f32; 16];
        (m[0], m[5], m[10], m[15]) = (1.0, 1.0, 1.0, 1.0);
        (m[3], m[7], m[11]) = (t[0], t[1], t[2]);
        m
    };
    // Batch of two: |1| vs |2| and |5| vs |5|: mean 0.5; a second source with |0| vs |1|: 1.
    let pred = tensor([pose([1.0, 0.0, 0.0]), pose([3.0, 4.0, 0.0])].concat(), [2, 4, 4], &dev);
    let truth = tensor([pose([0.0, 2.0, 0.0]), pose([0.0, 0.0, 5.0])].concat(), [2, 4, 4], &dev);
    let zero = tensor([pose([0.0; 3]), pose([0.0; 3])].concat(), [2, 4, 4], &dev).require_grad();
    let one = tensor([pose([0.0, 0.0, 1.0]), pose([1.0, 0.0, 0.0])].concat(), [2, 4, 4], &dev);
    let loss = velocity_loss(&[pred, zero.clone()], &[truth, one]);
    assert!((values(loss.clone())[0] - 0.75).abs() < 1e-6);
    let g = values(zero.grad(&loss.backward()).unwrap());
    assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
}
