//! Bilinear grid sampling with border padding and `align_corners = false`
//! (PyTorch `F.grid_sample(x, grid, padding_mode="border")`, which Monodepth2's and
//! SwinDepth's view synthesis rely on), with a hand-written backward to both the image
//! and the grid.
//!
//! The kernels work on raw row-major buffers and are registered with burn's autodiff for
//! the Flex backend; on any other backend [`grid_sample_border`] falls back to burn's
//! composed `grid_sample_2d`, which is also the reference the tests compare against.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use burn::tensor::ops::{GridSampleOptions, GridSamplePaddingMode, InterpolateMode};
use rayon::prelude::*;

use super::{SendPtr, dims, flex_from_vec, flex_to_vec, kernel_runs};

/// Shapes of one sampling problem: image `[n, c, h_in, w_in]`, grid `[n, h_out, w_out, 2]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleShape {
    pub n: usize,
    pub c: usize,
    pub h_in: usize,
    pub w_in: usize,
    pub h_out: usize,
    pub w_out: usize,
}

/// One output location's source coordinates: the flat index of the top-left corner, the
/// offsets to its right and lower neighbours, the bilinear fractions, and d(pixel
/// coordinate)/d(grid coordinate), zero where the border clamp is active.
#[derive(Clone, Copy)]
struct Tap {
    i00: usize,
    right: usize,
    down: usize,
    fx: f32,
    fy: f32,
    dx: f32,
    dy: f32,
}

/// Unnormalises one grid coordinate (`align_corners = false`) and clamps it to the border,
/// as ATen's `grid_sampler_compute_source_index_set_grad`: the border itself counts as
/// clamped, so its gradient is zero there. NaN reads as the first pixel.
#[inline(always)]
fn source_index(g: f32, size: usize) -> (f32, f32) {
    let x = ((g + 1.0) * size as f32 - 1.0) * 0.5;
    let max = (size - 1) as f32;
    if x > 0.0 && x < max {
        (x, size as f32 * 0.5)
    } else if x >= max {
        (max, 0.0)
    } else {
        (0.0, 0.0)
    }
}

/// The bilinear tap of grid point `(gx, gy)` in a `[h, w]` plane. Coordinates are clamped to
/// `[0, size - 1]`, so truncation is the floor; a neighbour past the last row or column is
/// replaced by the corner itself, which is exact because its weight is then zero.
#[inline(always)]
fn tap(gx: f32, gy: f32, w: usize, h: usize) -> Tap {
    let (x, dx) = source_index(gx, w);
    let (y, dy) = source_index(gy, h);
    let (x0, y0) = (x as usize, y as usize);
    Tap {
        i00: y0 * w + x0,
        right: usize::from(x0 + 1 < w),
        down: if y0 + 1 < h { w } else { 0 },
        fx: x - x0 as f32,
        fy: y - y0 as f32,
        dx,
        dy,
    }
}

/// The four corner values `[v00, v01, v10, v11]` of `plane` around `t`.
#[inline(always)]
fn corners(plane: &[f32], t: &Tap) -> [f32; 4] {
    let i = t.i00;
    [plane[i], plane[i + t.right], plane[i + t.down], plane[i + t.down + t.right]]
}

/// One output row of one image: `out` points at its first element in channel 0.
///
/// # Safety
/// `out` must be valid for writes at `ch * h_out * w_out + x` for every channel and column.
#[inline(always)]
unsafe fn forward_row(img: &[f32], g: &[f32], s: SampleShape, out: *mut f32) {
    let (plane_in, plane_out) = (s.h_in * s.w_in, s.h_out * s.w_out);
    for x in 0..s.w_out {
        let t = tap(g[2 * x], g[2 * x + 1], s.w_in, s.h_in);
        let (w00, w01, w10, w11) = ((1.0 - t.fx) * (1.0 - t.fy), t.fx * (1.0 - t.fy), (1.0 - t.fx) * t.fy, t.fx * t.fy);
        for ch in 0..s.c {
            let v = corners(&img[ch * plane_in..(ch + 1) * plane_in], &t);
            // SAFETY: in bounds by the caller's contract.
            unsafe { *out.add(ch * plane_out + x) = w00 * v[0] + w01 * v[1] + w10 * v[2] + w11 * v[3] };
        }
    }
}

avx2_variant!(forward_row_avx2 => forward_row(img: &[f32], g: &[f32], s: SampleShape, out: *mut f32));

/// Forward: `out[n, c, y, x] = bilinear(image[n, c], grid[n, y, x])`.
pub fn forward(image: &[f32], grid: &[f32], s: SampleShape) -> Vec<f32> {
    let SampleShape { n, c, h_in, w_in, h_out, w_out } = s;
    assert_eq!(image.len(), n * c * h_in * w_in, "grid_sample: image size");
    assert_eq!(grid.len(), n * h_out * w_out * 2, "grid_sample: grid size");
    let mut out = vec![0.0f32; n * c * h_out * w_out];
    let plane_in = h_in * w_in;
    let plane_out = h_out * w_out;
    let ptr = SendPtr(out.as_mut_ptr());
    let simd = super::has_avx2_fma();
    // One task per (batch, output row): each writes a disjoint set of output elements.
    (0..n * h_out).into_par_iter().for_each(|task| {
        let (b, y) = (task / h_out, task % h_out);
        let img = &image[b * c * plane_in..(b + 1) * c * plane_in];
        let g = &grid[(b * plane_out + y * w_out) * 2..(b * plane_out + (y + 1) * w_out) * 2];
        let row = b * c * plane_out + y * w_out;
        // SAFETY: this task writes only row `y` of each channel of image `b`; AVX2/FMA are
        // used only when the CPU has them.
        unsafe {
            #[cfg(target_arch = "x86_64")]
            if simd {
                forward_row_avx2(img, g, s, ptr.get().add(row));
                return;
            }
            let _ = simd;
            forward_row(img, g, s, ptr.get().add(row));
        }
    });
    out
}

/// Backward over output rows `rows` of one image: grid gradients are written through `gg`
/// (the image's first grid element); image gradients are accumulated into `acc` unless it
/// is empty.
///
/// # Safety
/// `gg` must be valid for writes at `2 * (y * w_out + x) + {0, 1}` for `y` in `rows`.
#[inline(always)]
unsafe fn backward_rows(
    img: &[f32],
    go: &[f32],
    grid: &[f32],
    s: SampleShape,
    rows: std::ops::Range<usize>,
    acc: &mut [f32],
    gg: *mut f32,
) {
    let (plane_in, plane_out) = (s.h_in * s.w_in, s.h_out * s.w_out);
    let want_image = !acc.is_empty();
    for y in rows {
        for x in 0..s.w_out {
            let gi = (y * s.w_out + x) * 2;
            let t = tap(grid[gi], grid[gi + 1], s.w_in, s.h_in);
            let (mut dgx, mut dgy) = (0.0f32, 0.0f32);
            for ch in 0..s.c {
                let g = go[ch * plane_out + y * s.w_out + x];
                let v = corners(&img[ch * plane_in..(ch + 1) * plane_in], &t);
                dgx += g * ((v[1] - v[0]) * (1.0 - t.fy) + (v[3] - v[2]) * t.fy);
                dgy += g * ((v[2] - v[0]) * (1.0 - t.fx) + (v[3] - v[1]) * t.fx);
                if want_image {
                    let a = &mut acc[ch * plane_in..(ch + 1) * plane_in];
                    let i = t.i00;
                    // Neighbours replaced by the corner itself get a zero weight.
                    a[i] += g * (1.0 - t.fx) * (1.0 - t.fy);
                    a[i + t.right] += g * t.fx * (1.0 - t.fy);
                    a[i + t.down] += g * (1.0 - t.fx) * t.fy;
                    a[i + t.down + t.right] += g * t.fx * t.fy;
                }
            }
            // SAFETY: in bounds by the caller's contract.
            unsafe {
                *gg.add(gi) = dgx * t.dx;
                *gg.add(gi + 1) = dgy * t.dy;
            }
        }
    }
}

avx2_variant!(backward_rows_avx2 => backward_rows(
    img: &[f32],
    go: &[f32],
    grid: &[f32],
    s: SampleShape,
    rows: std::ops::Range<usize>,
    acc: &mut [f32],
    gg: *mut f32,
));

/// Backward: gradients with respect to the grid (`[n, h_out, w_out, 2]`) and, when
/// `want_image` is set, the image (`[n, c, h_in, w_in]`).
pub fn backward(
    image: &[f32],
    grid: &[f32],
    grad_out: &[f32],
    s: SampleShape,
    want_image: bool,
) -> (Vec<f32>, Option<Vec<f32>>) {
    let SampleShape { n, c, h_in, w_in, h_out, w_out } = s;
    assert_eq!(grad_out.len(), n * c * h_out * w_out, "grid_sample: grad size");
    let plane_in = h_in * w_in;
    let plane_out = h_out * w_out;
    let mut grad_grid = vec![0.0f32; grid.len()];
    // Image gradients scatter. With at least as many images as threads, each task owns one
    // image's gradient; otherwise each image's rows are split into bands with their own
    // accumulators, added up afterwards.
    let threads = rayon::current_num_threads().max(1);
    let bands = if want_image { threads.div_ceil(n) } else { 4 * threads }.clamp(1, h_out);
    let rows_per_band = h_out.div_ceil(bands);
    let gg = SendPtr(grad_grid.as_mut_ptr());
    let simd = super::has_avx2_fma();
    let run = |b: usize, rows: std::ops::Range<usize>, acc: &mut [f32]| {
        let img = &image[b * c * plane_in..(b + 1) * c * plane_in];
        let go = &grad_out[b * c * plane_out..(b + 1) * c * plane_out];
        let grid_b = &grid[b * plane_out * 2..(b + 1) * plane_out * 2];
        // SAFETY: a task writes the grid gradient of its own rows only; AVX2/FMA are used
        // only when the CPU has them.
        unsafe {
            let gg_b = gg.get().add(b * plane_out * 2);
            #[cfg(target_arch = "x86_64")]
            if simd {
                return backward_rows_avx2(img, go, grid_b, s, rows, acc, gg_b);
            }
            let _ = simd;
            backward_rows(img, go, grid_b, s, rows, acc, gg_b);
        }
    };
    let grad_image = if !want_image {
        (0..n * bands).into_par_iter().for_each(|task| {
            let (b, band) = (task / bands, task % bands);
            run(b, band * rows_per_band..((band + 1) * rows_per_band).min(h_out), &mut []);
        });
        None
    } else if bands == 1 {
        let mut gi = vec![0.0f32; n * c * plane_in];
        gi.par_chunks_mut(c * plane_in).enumerate().for_each(|(b, acc)| run(b, 0..h_out, acc));
        Some(gi)
    } else {
        let mut acc = vec![0.0f32; n * bands * c * plane_in];
        acc.par_chunks_mut(c * plane_in).enumerate().for_each(|(task, a)| {
            let (b, band) = (task / bands, task % bands);
            run(b, band * rows_per_band..((band + 1) * rows_per_band).min(h_out), a);
        });
        let mut gi = vec![0.0f32; n * c * plane_in];
        gi.par_chunks_mut(c * plane_in).enumerate().for_each(|(b, dst)| {
            for band in 0..bands {
                let src = &acc[(b * bands + band) * c * plane_in..(b * bands + band + 1) * c * plane_in];
                for (d, v) in dst.iter_mut().zip(src) {
                    *d += *v;
                }
            }
        });
        Some(gi)
    };
    (grad_grid, grad_image)
}

fn shape_of(image: &[usize], grid: &[usize]) -> SampleShape {
    assert!(image.len() == 4 && grid.len() == 4 && grid[3] == 2, "grid_sample: image [N,C,H,W], grid [N,H,W,2]");
    assert_eq!(image[0], grid[0], "grid_sample: batch sizes differ");
    assert!(image[2] >= 1 && image[3] >= 1, "grid_sample: empty image");
    SampleShape { n: image[0], c: image[1], h_in: image[2], w_in: image[3], h_out: grid[1], w_out: grid[2] }
}

/// The sampler as a backend operation, so that it can carry its own backward pass.
#[backend_extension(Flex, Autodiff)]
pub trait GridSampleBackend: burn::backend::Backend {
    /// `image` `[N, C, H, W]`, `grid` `[N, Ho, Wo, 2]` in [-1, 1] -> `[N, C, Ho, Wo]`.
    fn grid_sample_border(image: FloatTensor<Self>, grid: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn flex_forward(image: &FlexTensor, grid: &FlexTensor) -> FlexTensor {
    let s = shape_of(&dims(image), &dims(grid));
    let out = forward(&flex_to_vec(image), &flex_to_vec(grid), s);
    flex_from_vec(out, vec![s.n, s.c, s.h_out, s.w_out])
}

impl GridSampleBackend for Flex {
    fn grid_sample_border(image: FloatTensor<Self>, grid: FloatTensor<Self>) -> FloatTensor<Self> {
        flex_forward(&image, &grid)
    }
}

#[derive(Debug)]
struct GridSampleBackward;

impl Backward<Flex, 2> for GridSampleBackward {
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_image, node_grid] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (image, grid) = ops.state;
        let s = shape_of(&dims(&image), &dims(&grid));
        let (gg, gi) =
            backward(&flex_to_vec(&image), &flex_to_vec(&grid), &flex_to_vec(&grad), s, node_image.is_some());
        if let (Some(node), Some(gi)) = (node_image, gi) {
            grads.register::<Flex>(node.id, flex_from_vec(gi, vec![s.n, s.c, s.h_in, s.w_in]));
        }
        if let Some(node) = node_grid {
            grads.register::<Flex>(node.id, flex_from_vec(gg, vec![s.n, s.h_out, s.w_out, 2]));
        }
    }
}

impl<C: CheckpointStrategy> GridSampleBackend for Autodiff<Flex, C> {
    fn grid_sample_border(image: FloatTensor<Self>, grid: FloatTensor<Self>) -> FloatTensor<Self> {
        match GridSampleBackward.prepare::<C>([image.node(), grid.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = flex_forward(image.primitive(), grid.primitive());
                prep.finish((image.into_primitive(), grid.into_primitive()), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_forward(image.primitive(), grid.primitive())),
        }
    }
}

/// The options of the reference path: bilinear, border padding, `align_corners = false`.
pub fn border_options() -> GridSampleOptions {
    GridSampleOptions::new(InterpolateMode::Bilinear)
        .with_padding_mode(GridSamplePaddingMode::Border)
        .with_align_corners(false)
}

/// Samples `image` `[N, C, H, W]` at `grid` `[N, Ho, Wo, 2]` (x, y in [-1, 1]) ->
/// `[N, C, Ho, Wo]`; differentiable with respect to both. Project kernel on Flex, burn's
/// composed `grid_sample_2d` elsewhere.
pub fn grid_sample_border(image: Tensor<4>, grid: Tensor<4>) -> Tensor<4> {
    if kernel_runs(&image.device()) {
        Tensor::from_dispatch(<Dispatch as GridSampleBackend>::grid_sample_border(
            image.into_dispatch(),
            grid.into_dispatch(),
        ))
    } else {
        reference(image, grid)
    }
}

/// burn's own composed sampler with the same semantics (slow, but backend-independent).
pub fn reference(image: Tensor<4>, grid: Tensor<4>) -> Tensor<4> {
    image.grid_sample_2d(grid, border_options())
}
