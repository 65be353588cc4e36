//! Fused view-synthesis projection: Monodepth2's `BackprojectDepth` followed by `Project3D`
//! in one pass, `depth [B, 1, H, W]` -> sampling grid `[B, H, W, 2]`, with a hand-written
//! backward to the depth and to the projection matrix `P = (K T)[:3, :]`.
//!
//! Composed from burn ops this is about twenty full-resolution tensors per source frame
//! and scale; fused, it is one read of the depth and one write of the grid. `inv_k` is a
//! constant (calibration). On other backends [`project_depth`] composes
//! [`crate::geometry::backproject`] and [`crate::geometry::project`], the reference the
//! tests compare against.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

use super::{dims, flex_from_vec, flex_to_vec, kernel_runs};

/// Monodepth2's epsilon on the projected depth.
const EPS: f32 = 1e-7;

/// `[b, h, w]` of a depth map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProjShape {
    pub b: usize,
    pub h: usize,
    pub w: usize,
}

/// Per-image constants: the top-left 3x3 of `inv_k` and the 3x4 `p`, row-major.
fn mats(inv_k: &[f32], p: &[f32], b: usize) -> ([f32; 9], [f32; 12]) {
    let k = &inv_k[b * 16..b * 16 + 16];
    let ik = [k[0], k[1], k[2], k[4], k[5], k[6], k[8], k[9], k[10]];
    let mut pm = [0.0f32; 12];
    pm.copy_from_slice(&p[b * 12..b * 12 + 12]);
    (ik, pm)
}

/// The ray `r = inv_k (x, y, 1)`, the camera point `X = depth * r` and its projection
/// `c = P [X; 1]`.
#[inline(always)]
fn point(ik: &[f32; 9], p: &[f32; 12], x: f32, y: f32, d: f32) -> ([f32; 3], [f32; 3], [f32; 3]) {
    let r = [ik[0] * x + ik[1] * y + ik[2], ik[3] * x + ik[4] * y + ik[5], ik[6] * x + ik[7] * y + ik[8]];
    let xp = [d * r[0], d * r[1], d * r[2]];
    let c = std::array::from_fn(|i| p[4 * i] * xp[0] + p[4 * i + 1] * xp[1] + p[4 * i + 2] * xp[2] + p[4 * i + 3]);
    (r, xp, c)
}

/// Forward: grid `[b, h, w, 2]` from depth `[b, h*w]`, `inv_k` `[b, 4, 4]`, `p` `[b, 3, 4]`.
pub fn forward(depth: &[f32], inv_k: &[f32], p: &[f32], s: ProjShape) -> Vec<f32> {
    let ProjShape { b, h, w } = s;
    assert_eq!(depth.len(), b * h * w, "project_depth: depth size");
    assert!(inv_k.len() == b * 16 && p.len() == b * 12, "project_depth: matrix sizes");
    let (sx, sy) = (2.0 / (w as f32 - 1.0), 2.0 / (h as f32 - 1.0));
    let mut grid = vec![0.0f32; b * h * w * 2];
    grid.par_chunks_mut(w * 2).enumerate().for_each(|(row, g)| {
        let (bi, y) = (row / h, row % h);
        let (ik, pm) = mats(inv_k, p, bi);
        let d = &depth[row * w..(row + 1) * w];
        for x in 0..w {
            let (_, _, c) = point(&ik, &pm, x as f32, y as f32, d[x]);
            let z = c[2] + EPS;
            g[2 * x] = c[0] / z * sx - 1.0;
            g[2 * x + 1] = c[1] / z * sy - 1.0;
        }
    });
    grid
}

/// Backward: gradients with respect to the depth (`[b, h*w]`) and `p` (`[b, 3, 4]`).
pub fn backward(depth: &[f32], inv_k: &[f32], p: &[f32], grad: &[f32], s: ProjShape) -> (Vec<f32>, Vec<f32>) {
    let ProjShape { b, h, w } = s;
    let (sx, sy) = (2.0 / (w as f32 - 1.0), 2.0 / (h as f32 - 1.0));
    let mut gd = vec![0.0f32; b * h * w];
    // Per-row partial sums of dL/dP (f64: millions of terms), added up per image.
    let partial: Vec<[f64; 12]> = gd
        .par_chunks_mut(w)
        .enumerate()
        .map(|(row, gdr)| {
            let (bi, y) = (row / h, row % h);
            let (ik, pm) = mats(inv_k, p, bi);
            let d = &depth[row * w..(row + 1) * w];
            let g = &grad[row * w * 2..(row + 1) * w * 2];
            let mut acc = [0.0f64; 12];
            for x in 0..w {
                let (r, xp, c) = point(&ik, &pm, x as f32, y as f32, d[x]);
                let z = c[2] + EPS;
                let (gu, gv) = (g[2 * x] * sx, g[2 * x + 1] * sy);
                let dc = [gu / z, gv / z, -(gu * c[0] + gv * c[1]) / (z * z)];
                // dc/d depth = P3 r (the ray), without dividing X by the depth.
                let mut dd = 0.0f32;
                for i in 0..3 {
                    dd += dc[i] * (pm[4 * i] * r[0] + pm[4 * i + 1] * r[1] + pm[4 * i + 2] * r[2]);
                    let xh = [xp[0], xp[1], xp[2], 1.0];
                    for j in 0..4 {
                        acc[4 * i + j] += (dc[i] * xh[j]) as f64;
                    }
                }
                gdr[x] = dd;
            }
            acc
        })
        .collect();
    let mut gp = vec![0.0f32; b * 12];
    for bi in 0..b {
        for (k, v) in gp[bi * 12..bi * 12 + 12].iter_mut().enumerate() {
            *v = partial[bi * h..(bi + 1) * h].iter().map(|a| a[k]).sum::<f64>() as f32;
        }
    }
    (gd, gp)
}

fn shape_of(depth: &[usize], inv_k: &[usize], p: &[usize]) -> ProjShape {
    assert!(depth.len() == 4 && depth[1] == 1, "project_depth: depth must be [B, 1, H, W]");
    assert_eq!(inv_k, &[depth[0], 4, 4], "project_depth: inv_k must be [B, 4, 4]");
    assert_eq!(p, &[depth[0], 3, 4], "project_depth: p must be [B, 3, 4]");
    assert!(depth[2] >= 2 && depth[3] >= 2, "project_depth: image smaller than 2x2");
    ProjShape { b: depth[0], h: depth[2], w: depth[3] }
}

/// The fused projection as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait ProjectionBackend: burn::backend::Backend {
    /// `depth` `[B, 1, H, W]`, `inv_k` `[B, 4, 4]`, `p` `[B, 3, 4]` -> grid `[B, H, W, 2]`.
    fn project_depth(depth: FloatTensor<Self>, inv_k: FloatTensor<Self>, p: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn flex_forward(depth: &FlexTensor, inv_k: &FlexTensor, p: &FlexTensor) -> FlexTensor {
    let s = shape_of(&dims(depth), &dims(inv_k), &dims(p));
    let grid = forward(&flex_to_vec(depth), &flex_to_vec(inv_k), &flex_to_vec(p), s);
    flex_from_vec(grid, vec![s.b, s.h, s.w, 2])
}

impl ProjectionBackend for Flex {
    fn project_depth(depth: FloatTensor<Self>, inv_k: FloatTensor<Self>, p: FloatTensor<Self>) -> FloatTensor<Self> {
        flex_forward(&depth, &inv_k, &p)
    }
}

#[derive(Debug)]
struct ProjectionBackward;

impl Backward<Flex, 2> for ProjectionBackward {
    type State = (FlexTensor, FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_depth, node_p] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (depth, inv_k, p) = ops.state;
        let s = shape_of(&dims(&depth), &dims(&inv_k), &dims(&p));
        let (gd, gp) = backward(&flex_to_vec(&depth), &flex_to_vec(&inv_k), &flex_to_vec(&p), &flex_to_vec(&grad), s);
        if let Some(node) = node_depth {
            grads.register::<Flex>(node.id, flex_from_vec(gd, vec![s.b, 1, s.h, s.w]));
        }
        if let Some(node) = node_p {
            grads.register::<Flex>(node.id, flex_from_vec(gp, vec![s.b, 3, 4]));
        }
    }
}

impl<C: CheckpointStrategy> ProjectionBackend for Autodiff<Flex, C> {
    fn project_depth(depth: FloatTensor<Self>, inv_k: FloatTensor<Self>, p: FloatTensor<Self>) -> FloatTensor<Self> {
        // `inv_k` is calibration: a constant, not a parent in the graph.
        let inv_k = inv_k.into_primitive();
        match ProjectionBackward.prepare::<C>([depth.node(), p.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = flex_forward(depth.primitive(), &inv_k, p.primitive());
                prep.finish((depth.into_primitive(), inv_k, p.into_primitive()), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_forward(depth.primitive(), &inv_k, p.primitive())),
        }
    }
}

/// Sampling grid `[B, H, W, 2]` (in [-1, 1], Monodepth2's normalisation) of the pixels of a
/// depth map `[B, 1, H, W]` seen by a camera with projection `p = (K T)[:, :3, :]`
/// (`[B, 3, 4]`); `inv_k` `[B, 4, 4]` is the inverse intrinsics of the depth map's camera,
/// treated as a constant. Differentiable with respect to `depth` and `p`.
pub fn project_depth(depth: Tensor<4>, inv_k: Tensor<3>, p: Tensor<3>) -> Tensor<4> {
    if kernel_runs(&depth.device()) {
        Tensor::from_dispatch(<Dispatch as ProjectionBackend>::project_depth(
            depth.into_dispatch(),
            inv_k.detach().into_dispatch(),
            p.into_dispatch(),
        ))
    } else {
        reference(depth, inv_k.detach(), p)
    }
}

/// The composed-op equivalent (Monodepth2's two modules in burn ops).
pub fn reference(depth: Tensor<4>, inv_k: Tensor<3>, p: Tensor<3>) -> Tensor<4> {
    let [b, _, h, w] = depth.dims();
    let points = crate::geometry::backproject(depth, inv_k);
    // `project` multiplies K and T; with K = identity, T's top 3 rows are `p`.
    let device = points.device();
    let last_row = Tensor::<3>::from_data(TensorData::new([0.0f32, 0.0, 0.0, 1.0].repeat(b), [b, 1, 4]), &device);
    let t = Tensor::cat(vec![p, last_row], 1);
    let eye = crate::geometry::mat4_tensor(&vec![crate::geometry::mat4_identity(); b], &device);
    crate::geometry::project(points, eye, t, h, w)
}
