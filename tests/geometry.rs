//! Geometry against analytic values and finite differences.

mod common;

use burn::tensor::Device;
use common::*;
use swindepth::geometry::*;

#[test]
fn disp_to_depth_maps_the_range() {
    let dev = Device::flex();
    let (scaled, depth) = disp_to_depth(tensor::<1>(vec![0.0, 1.0, 0.5], [3], &dev), 0.1, 100.0);
    let d = values(depth);
    assert!((d[0] - 100.0).abs() < 1e-3 && (d[1] - 0.1).abs() < 1e-6);
    let s = values(scaled);
    assert!((s[2] - (0.01 + 9.99 * 0.5)).abs() < 1e-6);
    assert!((d[2] - 1.0 / (0.01 + 9.99 * 0.5)).abs() < 1e-6);
}

/// Rodrigues in f64 for reference.
fn rodrigues(v: [f64; 3]) -> [[f64; 3]; 3] {
    let th = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let k = [v[0] / th, v[1] / th, v[2] / th];
    let (s, c) = th.sin_cos();
    let mut r = [[0.0; 3]; 3];
    let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    for i in 0..3 {
        for j in 0..3 {
            let kk: f64 = (0..3).map(|m| kx[i][m] * kx[m][j]).sum();
            r[i][j] = if i == j { 1.0 } else { 0.0 } + s * kx[i][j] + (1.0 - c) * kk;
        }
    }
    r
}

#[test]
fn rotation_matches_rodrigues() {
    let dev = Device::flex();
    let vs = [[0.0, 0.0, std::f64::consts::FRAC_PI_2], [0.3, -0.2, 0.1], [-1.0, 0.5, 2.0]];
    let flat: Vec<f32> = vs.iter().flatten().map(|&v| v as f32).collect();
    let r = values(rot_from_axisangle(tensor(flat, [3, 3], &dev)));
    for (b, v) in vs.iter().enumerate() {
        let e = rodrigues(*v);
        for i in 0..4 {
            for j in 0..4 {
                let want = if i < 3 && j < 3 {
                    e[i][j]
                } else if i == j {
                    1.0
                } else {
                    0.0
                };
                let got = r[b * 16 + i * 4 + j] as f64;
                assert!((got - want).abs() < 2e-6, "batch {b} [{i}][{j}]: {got} vs {want}");
            }
        }
    }
    // 90 degrees about z maps x to y.
    assert!((r[4] - 1.0).abs() < 1e-6 && r[0].abs() < 1e-6);
}

#[test]
fn rotation_gradient_is_finite_at_zero_and_matches_fd_elsewhere() {
    let weights: Vec<f32> = (0..16).map(|i| ((i * 7) % 5) as f32 - 2.0).collect();
    let f = |v: &[f32]| -> f64 {
        let r = values(rot_from_axisangle(tensor(v.to_vec(), [1, 3], &Device::flex())));
        r.iter().zip(&weights).map(|(a, b)| *a as f64 * *b as f64).sum()
    };
    let grad = |v: &[f32]| {
        let dev = ad();
        let x = tensor::<2>(v.to_vec(), [1, 3], &dev).require_grad();
        let loss = (rot_from_axisangle(x.clone()).reshape([16]) * tensor::<1>(weights.clone(), [16], &dev)).sum();
        values(x.grad(&loss.backward()).unwrap())
    };
    let g0 = grad(&[0.0, 0.0, 0.0]);
    assert!(g0.iter().all(|v| v.is_finite()), "gradient at zero rotation: {g0:?}");
    for v in [[0.3f32, -0.2, 0.5], [0.02, 0.01, -0.03]] {
        let g = grad(&v);
        for k in 0..3 {
            let eps = 1e-3;
            let (mut p, mut m) = (v, v);
            p[k] += eps;
            m[k] -= eps;
            let fd = ((f(&p) - f(&m)) / (2.0 * eps as f64)) as f32;
            assert!((fd - g[k]).abs() < 5e-3 * (1.0 + fd.abs()), "{v:?}[{k}]: fd {fd} vs {}", g[k]);
        }
    }
}

#[test]
fn inverted_transform_is_the_inverse() {
    let dev = Device::flex();
    let aa = tensor::<2>(vec![0.1, -0.3, 0.2, 0.0, 0.05, 0.0], [2, 3], &dev);
    let t = tensor::<2>(vec![1.0, 2.0, -0.5, 0.0, 0.0, 0.7], [2, 3], &dev);
    let m = transformation_from_parameters(aa.clone(), t.clone(), false);
    let inv = transformation_from_parameters(aa, t, true);
    let prod = values(inv.matmul(m));
    for b in 0..2 {
        for i in 0..4 {
            for j in 0..4 {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((prod[b * 16 + i * 4 + j] - want).abs() < 1e-5);
            }
        }
    }
    // Without invert: translation is applied after rotation, T = [R | t].
    let m = values(transformation_from_parameters(
        tensor(vec![0.0, 0.0, 0.0], [1, 3], &dev),
        tensor(vec![1.0, 2.0, 3.0], [1, 3], &dev),
        false,
    ));
    assert_close(&[m[3], m[7], m[11], m[15]], &[1.0, 2.0, 3.0, 1.0], 1e-6, 0.0, "translation");
}

#[test]
fn backproject_then_project_with_identity_returns_the_pixel_grid() {
    let dev = Device::flex();
    let (h, w) = (4, 6);
    let (k, inv) = intrinsics(5.0, 4.0, 2.5, 1.5);
    let k = mat4_tensor(&[k], &dev);
    let inv = mat4_tensor(&[inv], &dev);
    let depth = tensor::<4>((0..h * w).map(|i| 1.0 + i as f32 * 0.1).collect(), [1, 1, h, w], &dev);
    let pts = backproject(depth, inv);
    let p = values(pts.clone());
    // Pixel (x=2, y=1) at depth 1 + 8 * 0.1: X = (2 - 2.5) / 5 * d, Y = (1 - 1.5) / 4 * d, Z = d.
    let i = w + 2;
    let d = 1.8f32;
    let n = h * w;
    assert_close(&[p[i], p[n + i], p[2 * n + i], p[3 * n + i]], &[-0.1 * d, -0.125 * d, d, 1.0], 1e-6, 1e-6, "point");
    let grid = values(project(pts, k, mat4_tensor(&[mat4_identity()], &dev), h, w));
    for y in 0..h {
        for x in 0..w {
            let o = (y * w + x) * 2;
            let gx = (x as f32 / (w as f32 - 1.0) - 0.5) * 2.0;
            let gy = (y as f32 / (h as f32 - 1.0) - 0.5) * 2.0;
            assert!((grid[o] - gx).abs() < 1e-5 && (grid[o + 1] - gy).abs() < 1e-5, "({x},{y})");
        }
    }
}

#[test]
fn f64_helpers() {
    let r = rotation_xyz(0.1, -0.2, 0.3);
    let m = mat4_from_rt(&r, [1.0, 2.0, 3.0]);
    let p = mat4_mul(&mat4_rigid_inverse(&m), &m);
    for i in 0..4 {
        for j in 0..4 {
            assert!((p[i][j] - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
        }
    }
}

#[test]
fn mirroring_a_motion_negates_its_lateral_translation_and_its_yaw() {
    let r = rotation_xyz(0.0, 0.3, 0.0);
    let m = mat4_from_rt(&r, [1.0, 2.0, 3.0]);
    let f = mirror_x(&m);
    assert_eq!([f[0][3], f[1][3], f[2][3]], [-1.0, 2.0, 3.0]);
    let back = rotation_xyz(0.0, -0.3, 0.0);
    for i in 0..3 {
        for j in 0..3 {
            assert!((f[i][j] - back[i][j]).abs() < 1e-12, "{f:?}");
        }
    }
    assert_eq!(mirror_x(&f), m);
}
