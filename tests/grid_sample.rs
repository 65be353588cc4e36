//! The project-owned bilinear sampler against burn's composed `grid_sample_2d` and against
//! central finite differences.

mod common;

use burn::tensor::{Device, Tensor};
use common::*;
use swindepth::ops::grid_sample::{self, SampleShape, grid_sample_border};

/// Grid points whose pixel coordinates sit inside cells (away from the kinks of bilinear
/// interpolation), plus a few outside the image to exercise the border clamp.
fn grid_points(rng: &mut rand_chacha::ChaCha8Rng, n: usize, h: usize, w: usize, outside: bool) -> Vec<f32> {
    use rand::Rng;
    let mut g = Vec::with_capacity(n * 2);
    for i in 0..n {
        if outside && i % 7 == 0 {
            g.push(rng.random_range(-1.8..1.8f32));
            g.push(rng.random_range(-1.8..1.8f32));
            continue;
        }
        let px = rng.random_range(0..w - 1) as f32 + rng.random_range(0.2..0.8f32);
        let py = rng.random_range(0..h - 1) as f32 + rng.random_range(0.2..0.8f32);
        // Inverse of the align_corners = false unnormalisation.
        g.push((2.0 * px + 1.0) / w as f32 - 1.0);
        g.push((2.0 * py + 1.0) / h as f32 - 1.0);
    }
    g
}

#[test]
fn forward_matches_burn_reference() {
    let mut r = rng(1);
    let (n, c, h, w, ho, wo) = (2, 3, 9, 13, 5, 7);
    let dev = Device::flex();
    let img = uniform(&mut r, n * c * h * w, 0.0, 1.0);
    let grid = uniform(&mut r, n * ho * wo * 2, -1.3, 1.3);
    let a = grid_sample_border(tensor(img.clone(), [n, c, h, w], &dev), tensor(grid.clone(), [n, ho, wo, 2], &dev));
    let b = grid_sample::reference(tensor(img, [n, c, h, w], &dev), tensor(grid, [n, ho, wo, 2], &dev));
    assert_eq!(a.dims(), [n, c, ho, wo]);
    assert_close(&values(a), &values(b), 1e-6, 1e-5, "forward");
}

#[test]
fn exact_at_pixel_centres_and_border() {
    // A 2x3 image sampled at its pixel centres reproduces it; far outside, the border value.
    let dev = Device::flex();
    let img = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    let mut grid = Vec::new();
    for y in 0..2 {
        for x in 0..3 {
            grid.push((2.0 * x as f32 + 1.0) / 3.0 - 1.0);
            grid.push((2.0 * y as f32 + 1.0) / 2.0 - 1.0);
        }
    }
    let out = values(grid_sample_border(tensor(img.clone(), [1, 1, 2, 3], &dev), tensor(grid, [1, 2, 3, 2], &dev)));
    assert_close(&out, &img, 1e-6, 0.0, "centres");
    let far = values(grid_sample_border(
        tensor(img, [1, 1, 2, 3], &dev),
        tensor(vec![5.0, -5.0, -5.0, 5.0], [1, 1, 2, 2], &dev),
    ));
    assert_close(&far, &[3.0, 4.0], 1e-6, 0.0, "border");
}

#[test]
fn backward_matches_burn_reference() {
    let mut r = rng(2);
    let (n, c, h, w, ho, wo) = (2, 3, 8, 11, 6, 9);
    let img = uniform(&mut r, n * c * h * w, 0.0, 1.0);
    let grid = grid_points(&mut r, n * ho * wo, h, w, true);
    let weights = uniform(&mut r, n * c * ho * wo, -1.0, 1.0);
    let run = |fast: bool| {
        let dev = ad();
        let i = tensor(img.clone(), [n, c, h, w], &dev).require_grad();
        let g = tensor(grid.clone(), [n, ho, wo, 2], &dev).require_grad();
        let out =
            if fast { grid_sample_border(i.clone(), g.clone()) } else { grid_sample::reference(i.clone(), g.clone()) };
        let loss = (out * tensor(weights.clone(), [n, c, ho, wo], &dev)).sum();
        let grads = loss.backward();
        (values(i.grad(&grads).unwrap()), values(g.grad(&grads).unwrap()))
    };
    let (gi_fast, gg_fast) = run(true);
    let (gi_ref, gg_ref) = run(false);
    assert_close(&gi_fast, &gi_ref, 1e-5, 1e-4, "image gradient");
    assert_close(&gg_fast, &gg_ref, 1e-4, 1e-4, "grid gradient");
}

#[test]
fn backward_matches_finite_differences() {
    let mut r = rng(3);
    let (n, c, h, w, ho, wo) = (1, 2, 6, 7, 4, 5);
    let img = uniform(&mut r, n * c * h * w, 0.0, 1.0);
    let grid = grid_points(&mut r, n * ho * wo, h, w, false);
    let weights = uniform(&mut r, n * c * ho * wo, -1.0, 1.0);
    let s = SampleShape { n, c, h_in: h, w_in: w, h_out: ho, w_out: wo };
    let f = |img: &[f32], grid: &[f32]| -> f64 {
        grid_sample::forward(img, grid, s).iter().zip(&weights).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
    };
    let (gg, gi) = grid_sample::backward(&img, &grid, &weights, s, true);
    let gi = gi.unwrap();
    for k in 0..grid.len() {
        let fd = central_diff(|g| f(&img, g), &grid, k, 1e-3);
        assert!((fd - gg[k]).abs() < 2e-2 * (1.0 + fd.abs()), "grid[{k}]: fd {fd} vs {}", gg[k]);
    }
    for k in 0..img.len() {
        let fd = central_diff(|i| f(i, &grid), &img, k, 1e-3);
        assert!((fd - gi[k]).abs() < 1e-2, "image[{k}]: fd {fd} vs {}", gi[k]);
    }
}

#[test]
fn untracked_image_gets_no_gradient_but_grid_does() {
    let mut r = rng(4);
    let dev = ad();
    let img = tensor::<4>(uniform(&mut r, 3 * 5 * 6, 0.0, 1.0), [1, 3, 5, 6], &dev);
    let grid = tensor::<4>(grid_points(&mut r, 12, 5, 6, false), [1, 3, 4, 2], &dev).require_grad();
    let grads = grid_sample_border(img.clone(), grid.clone()).sum().backward();
    assert!(img.grad(&grads).is_none());
    let g: Vec<f32> = values(grid.grad(&grads).unwrap());
    assert!(g.iter().any(|v| v.abs() > 1e-4), "grid gradient is all zero");
    let _: Tensor<4> = grid;
}
