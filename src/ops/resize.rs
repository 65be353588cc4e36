//! Bilinear resize with half-pixel centres (PyTorch's `align_corners=False`), forward and
//! backward. DCMNet resizes every pyramid level to each output scale and the objective
//! upsamples each disparity to the input size; burn-flex's generic interpolation recomputes
//! the source coordinates per pixel and channel and took ~18% of the SwinDepth forward.
//! Here the coordinates and weights are tabulated once per row and column and shared by all
//! planes; planes run in parallel.
//!
//! Coordinates: `src = (dst + 0.5) * in / out - 0.5`, `i0 = floor(max(src, 0))`,
//! `i1 = min(i0 + 1, in - 1)`, weight `max(src - i0, 0)` (burn's and PyTorch's convention).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Int, Tensor, TensorData};
use rayon::prelude::*;

use super::{dims, flex_from_vec, flex_to_vec, kernel_runs};

/// Per output coordinate: the two source indices and the weight of the second (also the
/// ONNX export's tabulated resizes, `onnx::graph::resize_matrix`).
pub fn taps(input: usize, output: usize) -> Vec<(usize, usize, f32)> {
    let ratio = input as f64 / output as f64;
    (0..output)
        .map(|o| {
            let src = (o as f64 + 0.5) * ratio - 0.5;
            let i0 = src.floor().max(0.0) as usize;
            let i0 = i0.min(input - 1);
            (i0, (i0 + 1).min(input - 1), (src - i0 as f64).max(0.0) as f32)
        })
        .collect()
}

/// `x` holds `planes` planes of `ih x iw`; returns `planes` planes of `oh x ow`.
pub fn forward(x: &[f32], planes: usize, ih: usize, iw: usize, oh: usize, ow: usize) -> Vec<f32> {
    assert!(ih > 0 && iw > 0 && oh > 0 && ow > 0, "resize: empty plane");
    let (ty, tx) = (taps(ih, oh), taps(iw, ow));
    let mut out = vec![0f32; planes * oh * ow];
    out.par_chunks_mut(oh * ow).zip(x.par_chunks(ih * iw)).take(planes).for_each(|(o, p)| {
        for (row, &(y0, y1, wy)) in o.chunks_mut(ow).zip(&ty) {
            let (r0, r1) = (&p[y0 * iw..(y0 + 1) * iw], &p[y1 * iw..(y1 + 1) * iw]);
            for (v, &(x0, x1, wx)) in row.iter_mut().zip(&tx) {
                *v = r0[x0] * (1.0 - wx) * (1.0 - wy)
                    + r0[x1] * wx * (1.0 - wy)
                    + r1[x0] * (1.0 - wx) * wy
                    + r1[x1] * wx * wy;
            }
        }
    });
    out
}

/// The gradient of [`forward`] with respect to its input, given the output gradient `g`.
pub fn backward(g: &[f32], planes: usize, ih: usize, iw: usize, oh: usize, ow: usize) -> Vec<f32> {
    let (ty, tx) = (taps(ih, oh), taps(iw, ow));
    let mut dx = vec![0f32; planes * ih * iw];
    dx.par_chunks_mut(ih * iw).zip(g.par_chunks(oh * ow)).take(planes).for_each(|(d, gp)| {
        for (row, &(y0, y1, wy)) in gp.chunks(ow).zip(&ty) {
            for (&v, &(x0, x1, wx)) in row.iter().zip(&tx) {
                d[y0 * iw + x0] += v * (1.0 - wx) * (1.0 - wy);
                d[y0 * iw + x1] += v * wx * (1.0 - wy);
                d[y1 * iw + x0] += v * (1.0 - wx) * wy;
                d[y1 * iw + x1] += v * wx * wy;
            }
        }
    });
    dx
}

/// The resize as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait ResizeBackend: burn::backend::Backend {
    /// `x` `[N, C, H, W]` -> `[N, C, height, width]`.
    fn resize_bilinear(x: FloatTensor<Self>, height: usize, width: usize) -> FloatTensor<Self>;
}

fn flex_forward(x: &FlexTensor, oh: usize, ow: usize) -> FlexTensor {
    let d = dims(x);
    let out = forward(&flex_to_vec(x), d[0] * d[1], d[2], d[3], oh, ow);
    flex_from_vec(out, vec![d[0], d[1], oh, ow])
}

impl ResizeBackend for Flex {
    fn resize_bilinear(x: FloatTensor<Self>, height: usize, width: usize) -> FloatTensor<Self> {
        flex_forward(&x, height, width)
    }
}

#[derive(Debug)]
struct ResizeBackward;

impl Backward<Flex, 1> for ResizeBackward {
    /// The input's `[N, C, H, W]`.
    type State = [usize; 4];

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let Some(node) = node else { return };
        let [n, c, ih, iw] = ops.state;
        let gd = dims(&grad);
        let dx = backward(&flex_to_vec(&grad), n * c, ih, iw, gd[2], gd[3]);
        grads.register::<Flex>(node.id, flex_from_vec(dx, vec![n, c, ih, iw]));
    }
}

impl<C: CheckpointStrategy> ResizeBackend for Autodiff<Flex, C> {
    fn resize_bilinear(x: FloatTensor<Self>, height: usize, width: usize) -> FloatTensor<Self> {
        match ResizeBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let d = dims(x.primitive());
                let out = flex_forward(x.primitive(), height, width);
                prep.finish([d[0], d[1], d[2], d[3]], out)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_forward(x.primitive(), height, width)),
        }
    }
}

/// Bilinear resize of `x` `[N, C, H, W]` to `[N, C, h, w]` with half-pixel centres
/// (`align_corners = False`); the identity at the same size. The project kernel on Flex,
/// [`separable`] elsewhere.
pub fn resize(x: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    let [_, _, ih, iw] = x.dims();
    if (ih, iw) == (h, w) {
        return x;
    }
    if kernel_runs(&x.device()) {
        return Tensor::from_dispatch(<Dispatch as ResizeBackend>::resize_bilinear(x.into_dispatch(), h, w));
    }
    separable(x, h, w)
}

/// The same resize composed of gathers: along the width, then the height, each output is
/// `a + (b - a) * t` of its two source taps (`select`, whose backward is a scatter-add). This is
/// the GPU path: burn-cubecl's bilinear interpolation has no backward.
pub fn separable(x: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    let x = along(x, 3, w);
    along(x, 2, h)
}

/// Bilinear resampling of axis `dim` (2 or 3) of `x` to `out` entries.
fn along(x: Tensor<4>, dim: usize, out: usize) -> Tensor<4> {
    if x.dims()[dim] == out {
        return x;
    }
    let device = x.device();
    let taps = taps(x.dims()[dim], out);
    let index = |pick: fn(&(usize, usize, f32)) -> usize| {
        let ids: Vec<i64> = taps.iter().map(|t| pick(t) as i64).collect();
        Tensor::<1, Int>::from_data(TensorData::new(ids, [out]), &device)
    };
    let t: Vec<f32> = taps.iter().map(|t| t.2).collect();
    let shape = if dim == 3 { [1, 1, 1, out] } else { [1, 1, out, 1] };
    let t = Tensor::<1>::from_data(TensorData::new(t, [out]), &device).reshape(shape);
    let a = x.clone().select(dim, index(|t| t.0));
    let b = x.select(dim, index(|t| t.1));
    a.clone() + (b - a) * t
}

/// burn's composed interpolation (the reference the kernel is tested against).
pub fn reference(x: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear).with_align_corners(false).with_output_size([h, w]),
    )
}
