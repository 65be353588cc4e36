//! A fully connected layer, `y = x W + b` over the last dimension (burn's `Linear`, weight
//! `[d_in, d_out]`), as one matrix product whose output starts as the bias rows. burn-flex's
//! matmul allocates its output as zeroed bytes and then copies them once more to align them
//! (`FlexTensor::empty`), and the bias is a third pass: together 6% of the 640x192 forward,
//! whose Swin blocks run 96 of these products. Backward: `dx = dy Wᵀ`, `dW = xᵀ dy`,
//! `db = Σ_rows dy` (the row sums over fixed runs of rows, in order, so results do not depend
//! on scheduling).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::nn::conv::Conv2d;
use burn::nn::{Linear, PaddingConfig2d};
use burn::tensor::Tensor;
use rayon::prelude::*;

use super::conv::matmul;
use super::{dims, flex_from_vec, flex_to_vec, kernel_runs, written};

/// Rows per partial sum of the bias gradient.
const RUN: usize = 256;

/// Forward: `x` `[rows, d_in]`, `w` `[d_in, d_out]`, `b` `[d_out]` -> `[rows, d_out]`.
pub fn forward(x: &[f32], w: &[f32], b: Option<&[f32]>, d_in: usize, d_out: usize) -> Vec<f32> {
    assert!(d_in > 0 && d_out > 0, "linear: empty weight {d_in}x{d_out}");
    assert!(x.len().is_multiple_of(d_in), "linear: {} inputs are not rows of {d_in}", x.len());
    assert_eq!(w.len(), d_in * d_out, "linear: weight size");
    let rows = x.len() / d_in;
    if let Some(b) = b {
        assert_eq!(b.len(), d_out, "linear: bias size");
    }
    // SAFETY: the product writes every element of the rows x d_out output: onto the bias rows
    // written first, or (without a bias) without reading it; x is rows x d_in, w d_in x d_out,
    // all row-major.
    unsafe {
        written(rows * d_out, |y| {
            if let Some(b) = b {
                y.par_chunks_mut(d_out).for_each(|r| r.iter_mut().zip(b).for_each(|(o, &v)| _ = o.write(v)));
            }
            if rows > 0 {
                let dst = y.as_mut_ptr().cast::<f32>();
                matmul(rows, d_out, d_in, dst, d_out, b.is_some(), x.as_ptr(), d_in, false, w.as_ptr(), d_out, false)
            }
        })
    }
}

/// Backward: (`dx` where `want_x`, `dW` where `want_w`, `db`) given `dy` `[rows, d_out]`.
pub fn backward(
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    d_in: usize,
    d_out: usize,
    want_x: bool,
    want_w: bool,
) -> (Option<Vec<f32>>, Option<Vec<f32>>, Vec<f32>) {
    let rows = x.len() / d_in;
    assert_eq!(dy.len(), rows * d_out, "linear: output gradient size");
    if rows == 0 {
        return (want_x.then(Vec::new), want_w.then(|| vec![0f32; d_in * d_out]), vec![0f32; d_out]);
    }
    // dx (rows x d_in) = dy (rows x d_out) · Wᵀ (d_out x d_in).
    let dx = want_x.then(|| {
        // SAFETY: the product writes every element; extents as stated; Wᵀ is W's rows read
        // as columns.
        unsafe {
            written(rows * d_in, |dst| {
                let dst = dst.as_mut_ptr().cast::<f32>();
                matmul(rows, d_in, d_out, dst, d_in, false, dy.as_ptr(), d_out, false, w.as_ptr(), d_out, true)
            })
        }
    });
    // dW (d_in x d_out) = xᵀ (d_in x rows) · dy (rows x d_out).
    let dw = want_w.then(|| {
        // SAFETY: the product writes every element; extents as stated; xᵀ is x's rows read
        // as columns.
        unsafe {
            written(d_in * d_out, |dst| {
                let dst = dst.as_mut_ptr().cast::<f32>();
                matmul(d_in, d_out, rows, dst, d_out, false, x.as_ptr(), d_in, true, dy.as_ptr(), d_out, false)
            })
        }
    });
    let partials: Vec<Vec<f32>> = dy
        .par_chunks(RUN * d_out)
        .map(|run| {
            let mut s = vec![0f32; d_out];
            for r in run.chunks(d_out) {
                s.iter_mut().zip(r).for_each(|(a, v)| *a += v);
            }
            s
        })
        .collect();
    let mut db = vec![0f32; d_out];
    for p in &partials {
        db.iter_mut().zip(p).for_each(|(a, v)| *a += v);
    }
    (dx, dw, db)
}

/// The fully connected layer as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait LinearBackend: burn::backend::Backend {
    /// `x` `[.., d_in]`, `weight` `[d_in, d_out]`, `bias` `[d_out]` -> `[.., d_out]`.
    fn linear_bias(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self>;
    /// The same without a bias.
    fn linear_no_bias(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// `[.., d_in]` -> `[.., d_out]` on Flex tensors.
fn flex_forward(x: &FlexTensor, w: &FlexTensor, b: Option<&FlexTensor>) -> FlexTensor {
    let (xs, ws) = (dims(x), dims(w));
    let (d_in, d_out) = (ws[0], ws[1]);
    assert_eq!(xs.last(), Some(&d_in), "linear: input {xs:?} against weight {ws:?}");
    let bias = b.map(flex_to_vec);
    let y = forward(&flex_to_vec(x), &flex_to_vec(w), bias.as_deref(), d_in, d_out);
    let mut shape = xs;
    *shape.last_mut().expect("checked above") = d_out;
    flex_from_vec(y, shape)
}

impl LinearBackend for Flex {
    fn linear_bias(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
        flex_forward(&x, &weight, Some(&bias))
    }
    fn linear_no_bias(x: FlexTensor, weight: FlexTensor) -> FlexTensor {
        flex_forward(&x, &weight, None)
    }
}

/// Backward over the parents `x`, `W` (and `b`: `P` is 2 or 3).
#[derive(Debug)]
struct LinearBackward<const P: usize>;

impl<const P: usize> Backward<Flex, P> for LinearBackward<P> {
    /// `x` and `W`.
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, P>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, w) = ops.state;
        let (xs, ws) = (dims(&x), dims(&w));
        let (d_in, d_out) = (ws[0], ws[1]);
        let parents = ops.parents;
        let (want_x, want_w) = (parents[0].is_some(), parents[1].is_some());
        let (dx, dw, db) =
            backward(&flex_to_vec(&x), &flex_to_vec(&w), &flex_to_vec(&grad), d_in, d_out, want_x, want_w);
        let shapes = [xs, ws, vec![d_out]];
        for ((node, g), shape) in parents.into_iter().zip([dx, dw, Some(db)]).zip(shapes) {
            if let (Some(node), Some(g)) = (node, g) {
                grads.register::<Flex>(node.id, flex_from_vec(g, shape));
            }
        }
    }
}

type Ad<C> = Autodiff<Flex, C>;

/// [`LinearBackward`] over `x`, `W` and the bias where there is one (`P` is 3 exactly then).
fn tracked<C: CheckpointStrategy, const P: usize>(
    x: FloatTensor<Ad<C>>,
    w: FloatTensor<Ad<C>>,
    b: Option<FloatTensor<Ad<C>>>,
) -> FloatTensor<Ad<C>> {
    let mut parents = vec![x.node(), w.node()];
    parents.extend(b.as_ref().map(|b| b.node()));
    let Ok(parents) = <[_; P]>::try_from(parents) else { unreachable!("a bias exactly when P is 3") };
    let y = flex_forward(x.primitive(), w.primitive(), b.as_ref().map(|b| b.primitive()));
    match LinearBackward::<P>.prepare::<C>(parents).compute_bound().stateful() {
        OpsKind::Tracked(prep) => prep.finish((x.into_primitive(), w.into_primitive()), y),
        OpsKind::UnTracked(prep) => prep.finish(y),
    }
}

impl<C: CheckpointStrategy> LinearBackend for Ad<C> {
    fn linear_bias(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<C, 3>(x, weight, Some(bias))
    }
    fn linear_no_bias(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<C, 2>(x, weight, None)
    }
}

/// `layer.forward(x)`: the project kernel on Flex, burn's module elsewhere.
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    if !kernel_runs(&x.device()) {
        return reference(layer, x);
    }
    affine(x, layer.weight.val(), layer.bias.as_ref().map(|b| b.val()))
}

/// `x W + b` for `x` `[.., d_in]`, `weight` `[d_in, d_out]` on Flex (the kernel).
fn affine<const D: usize>(x: Tensor<D>, weight: Tensor<2>, bias: Option<Tensor<1>>) -> Tensor<D> {
    let (x, w) = (x.into_dispatch(), weight.into_dispatch());
    Tensor::from_dispatch(match bias {
        Some(b) => <Dispatch as LinearBackend>::linear_bias(x, w, b.into_dispatch()),
        None => <Dispatch as LinearBackend>::linear_no_bias(x, w),
    })
}

/// A patch embedding, `conv` a convolution whose kernel is its stride `p` (Swin's
/// `Conv2d(3, C, 2, stride 2)`), on `x` `[B, C_in, H, W]` -> `[B, H/p, W/p, C]`, channels last
/// (the layout the transformer blocks take). On Flex, with `H`, `W` multiples of `p`, it is
/// this layer over the `C_in p²` values of each patch (burn-flex's direct convolution of 3
/// channels was 2% of the 640x192 forward); elsewhere `conv.forward(x)` permuted.
pub fn patch_embedding(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let [cout, cin, kh, kw] = conv.weight.dims();
    let p = kh;
    let plain = conv.stride == [p, p]
        && conv.kernel_size == [p, p]
        && kw == p
        && conv.dilation == [1, 1]
        && conv.groups == 1
        && cin == c
        && matches!(conv.padding, PaddingConfig2d::Valid);
    if !kernel_runs(&x.device()) || !plain || !h.is_multiple_of(p) || !w.is_multiple_of(p) {
        return conv.forward(x).permute([0, 2, 3, 1]);
    }
    let (gh, gw) = (h / p, w / p);
    // [B, C, gh, p, gw, p] -> [B, gh, gw, (C, p, p)]: the weight's own (C_in, ky, kx) order.
    let patches = x.reshape([b, c, gh, p, gw, p]).permute([0, 2, 4, 1, 3, 5]).reshape([b, gh, gw, c * p * p]);
    let weight = conv.weight.val().reshape([cout, cin * p * p]).transpose();
    affine(patches, weight, conv.bias.as_ref().map(|b| b.val()))
}

/// burn's `Linear` module (the kernel's reference).
pub fn reference<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    layer.forward(x)
}
