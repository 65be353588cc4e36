//! View-synthesis geometry, with Monodepth2's `layers.py` semantics (used unchanged by the
//! official SwinDepth code): disparity to depth, axis-angle poses, back-projection of depth
//! to camera points, projection into another camera as a sampling grid in [-1, 1].
//!
//! Tensor functions are differentiable; the `f64` helpers at the end are for data
//! (calibration, poses, the synthetic world's camera) and never enter a graph.

use burn::tensor::{Device, Tensor, TensorData};

/// Monodepth2's default depth range `(--min_depth, --max_depth)` in metres: the training
/// objective's, and the one its evaluation decodes disparities with.
pub const DEPTH_RANGE: (f32, f32) = (0.1, 100.0);

/// Monodepth2's `disp_to_depth`: the network's sigmoid output mapped to a depth in
/// `[min_depth, max_depth]` through `scaled_disp = 1/max + (1/min - 1/max) * disp`.
/// Returns `(scaled_disp, depth)`.
pub fn disp_to_depth<const D: usize>(disp: Tensor<D>, min_depth: f32, max_depth: f32) -> (Tensor<D>, Tensor<D>) {
    let min_disp = 1.0 / max_depth;
    let max_disp = 1.0 / min_depth;
    let scaled = disp.mul_scalar(max_disp - min_disp).add_scalar(min_disp);
    let depth = scaled.clone().recip();
    (scaled, depth)
}

/// The inverse of [`disp_to_depth`] for one value: the sigmoid disparity that decodes to
/// `depth` (which must lie in `(min_depth, max_depth)`).
/// The camera point of pixel `(u, v)` (column, row; pixel `(0, 0)` at the origin of the
/// grid, as `BackprojectDepth`'s meshgrid) at depth `z`, for intrinsics `(fx, fy, cx, cy)`:
/// `z K^-1 [u, v, 1]`.
pub fn backproject_pixel(k: [f64; 4], u: f64, v: f64, z: f64) -> [f64; 3] {
    let [fx, fy, cx, cy] = k;
    [(u - cx) / fx * z, (v - cy) / fy * z, z]
}

pub fn depth_to_disp(depth: f32, min_depth: f32, max_depth: f32) -> f32 {
    (1.0 / depth - 1.0 / max_depth) / (1.0 / min_depth - 1.0 / max_depth)
}

/// Smallest squared rotation angle that enters the square root: below it the angle's
/// gradient is zero instead of `0/0` (PyTorch's `torch.norm` at 0 is a NaN trap in ports).
const MIN_ANGLE_SQ: f32 = 1e-20;

/// Rodrigues' formula, Monodepth2's `rot_from_axisangle`: `vec` `[B, 3]` -> `[B, 4, 4]`
/// with the rotation in the top-left block and 1 at `[3, 3]`. Uses
/// `axis = vec / (|vec| + 1e-7)` exactly as Monodepth2; the norm is guarded so the
/// gradient stays finite at a zero rotation.
pub fn rot_from_axisangle(vec: Tensor<2>) -> Tensor<3> {
    let [b, three] = vec.dims();
    assert_eq!(three, 3, "rot_from_axisangle: expected [B, 3]");
    let angle = vec.clone().powi_scalar(2).sum_dim(1).clamp_min(MIN_ANGLE_SQ).sqrt(); // [B, 1]
    let axis = vec / angle.clone().add_scalar(1e-7);
    let ca = angle.clone().cos();
    let sa = angle.sin();
    let cc = ca.clone().neg().add_scalar(1.0);
    let col = |i: usize| axis.clone().slice([0..b, i..i + 1]);
    let (x, y, z) = (col(0), col(1), col(2));
    let (xs, ys, zs) = (x.clone() * sa.clone(), y.clone() * sa.clone(), z.clone() * sa);
    let (x_c, y_c, z_c) = (x.clone() * cc.clone(), y.clone() * cc.clone(), z.clone() * cc);
    let (xy_c, yz_c, zx_c) = (x.clone() * y_c.clone(), y.clone() * z_c.clone(), z.clone() * x_c.clone());
    let zero = ca.zeros_like();
    let one = ca.ones_like();
    let entries = vec![
        x * x_c + ca.clone(),
        xy_c.clone() - zs.clone(),
        zx_c.clone() + ys.clone(),
        zero.clone(),
        xy_c + zs,
        y * y_c + ca.clone(),
        yz_c.clone() - xs.clone(),
        zero.clone(),
        zx_c - ys,
        yz_c + xs,
        z * z_c + ca,
        zero.clone(),
        zero.clone(),
        zero.clone(),
        zero,
        one,
    ];
    Tensor::cat(entries, 1).reshape([b, 4, 4])
}

/// Monodepth2's `get_translation_matrix`: `t` `[B, 3]` -> `[B, 4, 4]`.
pub fn translation_matrix(t: Tensor<2>) -> Tensor<3> {
    let [b, _] = t.dims();
    let device = t.device();
    let eye = Tensor::<2>::eye(4, &device).unsqueeze_dim::<3>(0).repeat_dim(0, b);
    // Put t into column 3 of rows 0..3.
    let col = Tensor::cat(vec![t, Tensor::zeros([b, 1], &device)], 1).reshape([b, 4, 1]);
    let mask = Tensor::<2>::from_data(
        TensorData::new((0..16).map(|i| if i % 4 == 3 && i < 12 { 1.0f32 } else { 0.0 }).collect::<Vec<_>>(), [4, 4]),
        &device,
    )
    .unsqueeze_dim::<3>(0);
    eye + col.repeat_dim(2, 4) * mask
}

/// Monodepth2's `transformation_from_parameters`: the 4x4 camera transform from an
/// axis-angle `[B, 3]` and a translation `[B, 3]`. `T = [R | t]`; with `invert`,
/// `T = [R^T | -R^T t]` (the inverse transform).
pub fn transformation_from_parameters(axisangle: Tensor<2>, translation: Tensor<2>, invert: bool) -> Tensor<3> {
    let r = rot_from_axisangle(axisangle);
    if invert {
        let r = r.swap_dims(1, 2);
        let t = translation_matrix(translation.neg());
        r.matmul(t)
    } else {
        translation_matrix(translation).matmul(r)
    }
}

/// Homogeneous pixel coordinates `[3, H*W]`: rows x (column index), y (row index), 1 —
/// Monodepth2's `BackprojectDepth.pix_coords`.
pub fn pixel_grid(height: usize, width: usize, device: &Device) -> Tensor<2> {
    let n = height * width;
    let mut data = vec![0.0f32; 3 * n];
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            data[i] = x as f32;
            data[n + i] = y as f32;
            data[2 * n + i] = 1.0;
        }
    }
    Tensor::from_data(TensorData::new(data, [3, n]), device)
}

/// Monodepth2's `BackprojectDepth`: depth `[B, 1, H, W]` and `inv_k` `[B, 4, 4]` ->
/// homogeneous camera points `[B, 4, H*W]`.
pub fn backproject(depth: Tensor<4>, inv_k: Tensor<3>) -> Tensor<3> {
    let [b, _, h, w] = depth.dims();
    let device = depth.device();
    let pix = pixel_grid(h, w, &device).unsqueeze_dim::<3>(0).repeat_dim(0, b);
    let rays = inv_k.slice([0..b, 0..3, 0..3]).matmul(pix); // [B, 3, HW]
    let points = depth.reshape([b, 1, h * w]) * rays;
    Tensor::cat(vec![points, Tensor::ones([b, 1, h * w], &device)], 1)
}

/// Monodepth2's `Project3D`: camera points `[B, 4, H*W]` seen from a camera at `t`
/// (`[B, 4, 4]`, points into that camera's frame) with intrinsics `k` `[B, 4, 4]` ->
/// sampling grid `[B, H, W, 2]` normalised to [-1, 1] with `(W - 1)` and `(H - 1)`.
pub fn project(points: Tensor<3>, k: Tensor<3>, t: Tensor<3>, height: usize, width: usize) -> Tensor<4> {
    let [b, _, n] = points.dims();
    assert_eq!(n, height * width, "project: points do not match the image size");
    let p = k.matmul(t).slice([0..b, 0..3, 0..4]);
    let cam = p.matmul(points); // [B, 3, HW]
    let z = cam.clone().slice([0..b, 2..3, 0..n]).add_scalar(1e-7);
    let xy = cam.slice([0..b, 0..2, 0..n]) / z;
    let device = xy.device();
    let scale = Tensor::<3>::from_data(
        TensorData::new(vec![1.0 / (width as f32 - 1.0), 1.0 / (height as f32 - 1.0)], [1, 2, 1]),
        &device,
    );
    let normalised = (xy * scale).sub_scalar(0.5).mul_scalar(2.0);
    normalised.swap_dims(1, 2).reshape([b, height, width, 2])
}

/// A 4x4 matrix of `f64`, row-major.
pub type Mat4 = [[f64; 4]; 4];

pub fn mat4_identity() -> Mat4 {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    m
}

pub fn mat4_mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut m = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            m[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// Inverse of a rigid transform `[R | t]`: `[R^T | -R^T t]`.
pub fn mat4_rigid_inverse(a: &Mat4) -> Mat4 {
    let mut m = mat4_identity();
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = a[j][i];
        }
        m[i][3] = -(0..3).map(|k| a[k][i] * a[k][3]).sum::<f64>();
    }
    m
}

/// Rotation about the x, y and z axes (radians), composed as `Rz * Ry * Rx`.
pub fn rotation_xyz(rx: f64, ry: f64, rz: f64) -> [[f64; 3]; 3] {
    let (sx, cx) = rx.sin_cos();
    let (sy, cy) = ry.sin_cos();
    let (sz, cz) = rz.sin_cos();
    let rxm = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
    let rym = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
    let rzm = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    mat3_mul(&rzm, &mat3_mul(&rym, &rxm))
}

pub fn mat3_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// The translation by `t` as a 4x4 matrix, `[I | t]`.
pub fn mat4_translation(t: [f64; 3]) -> Mat4 {
    let mut m = mat4_identity();
    for (row, v) in m.iter_mut().zip(t) {
        row[3] = v;
    }
    m
}

/// `[R | t]` as a 4x4 matrix.
pub fn mat4_from_rt(r: &[[f64; 3]; 3], t: [f64; 3]) -> Mat4 {
    let mut m = mat4_identity();
    for i in 0..3 {
        m[i][..3].copy_from_slice(&r[i]);
        m[i][3] = t[i];
    }
    m
}

/// The same rigid motion seen in images mirrored left to right: `F T F` with
/// `F = diag(-1, 1, 1, 1)` (the flip augmentation applied to a known camera motion).
pub fn mirror_x(m: &Mat4) -> Mat4 {
    let s = [-1.0, 1.0, 1.0, 1.0];
    std::array::from_fn(|i| std::array::from_fn(|j| s[i] * s[j] * m[i][j]))
}

/// The length of a rigid transform's translation (the distance it moves the origin).
pub fn translation_length(m: &Mat4) -> f64 {
    (m[0][3] * m[0][3] + m[1][3] * m[1][3] + m[2][3] * m[2][3]).sqrt()
}

/// `[B, 4, 4]` tensor from `f64` matrices.
pub fn mat4_tensor(ms: &[Mat4], device: &Device) -> Tensor<3> {
    let data: Vec<f32> = ms.iter().flat_map(|m| m.iter().flatten().map(|&v| v as f32)).collect();
    Tensor::from_data(TensorData::new(data, [ms.len(), 4, 4]), device)
}

/// The 4x4 intrinsics matrix of a pinhole camera and its inverse.
pub fn intrinsics(fx: f64, fy: f64, cx: f64, cy: f64) -> (Mat4, Mat4) {
    let mut k = mat4_identity();
    k[0][0] = fx;
    k[1][1] = fy;
    k[0][2] = cx;
    k[1][2] = cy;
    (k, inverse_intrinsics(&k))
}

/// The inverse of a pinhole intrinsics matrix (`fx, fy, cx, cy` at `[0][0], [1][1], [0][2],
/// [1][2]`, identity elsewhere): Monodepth2's `inv_K`.
pub fn inverse_intrinsics(k: &Mat4) -> Mat4 {
    let (fx, fy, cx, cy) = (k[0][0], k[1][1], k[0][2], k[1][2]);
    let mut inv = mat4_identity();
    inv[0][0] = 1.0 / fx;
    inv[1][1] = 1.0 / fy;
    inv[0][2] = -cx / fx;
    inv[1][2] = -cy / fy;
    inv
}
