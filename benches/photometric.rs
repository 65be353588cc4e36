//! Sampler and full photometric-loss benchmarks (forward + backward), 192x640.
//! Threads: `RAYON_NUM_THREADS` (default 2, the CI machine's size).

use burn::tensor::{Device, Tensor, TensorData};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use swindepth::geometry::{intrinsics, mat4_tensor, transformation_from_parameters};
use swindepth::loss::objective::{Frames, ObjectiveOptions, objective};
use swindepth::ops::grid_sample::{self, grid_sample_border};

const H: usize = 192;
const W: usize = 640;

fn random<const D: usize>(rng: &mut ChaCha8Rng, shape: [usize; D], lo: f32, hi: f32, dev: &Device) -> Tensor<D> {
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(lo..hi)).collect();
    Tensor::from_data(TensorData::new(v, shape), dev)
}

/// A realistic warp: the identity grid scaled by 3% about a point off-centre and shifted by
/// a few pixels plus a smooth ripple, as view synthesis produces (locally coherent reads).
fn warp_grid(batch: usize, dev: &Device) -> Tensor<4> {
    let mut v = Vec::with_capacity(batch * H * W * 2);
    for b in 0..batch {
        for y in 0..H {
            for x in 0..W {
                let (fx, fy) = (x as f32, y as f32);
                let px = 320.0 + (fx - 320.0) * 1.03 + 2.5 * (fy * 0.05).sin() + b as f32;
                let py = 110.0 + (fy - 110.0) * 1.03 + 1.5 * (fx * 0.03).cos();
                v.push((2.0 * px + 1.0) / W as f32 - 1.0);
                v.push((2.0 * py + 1.0) / H as f32 - 1.0);
            }
        }
    }
    Tensor::from_data(TensorData::new(v, [batch, H, W, 2]), dev)
}

fn init_threads() {
    let n = std::env::var("RAYON_NUM_THREADS").ok().and_then(|v| v.parse().ok()).unwrap_or(2);
    let _ = rayon::ThreadPoolBuilder::new().num_threads(n).build_global();
}

fn sampler(c: &mut Criterion) {
    init_threads();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let dev = Device::flex().autodiff();
    let mut group = c.benchmark_group("grid_sample_192x640");
    group.sample_size(20);
    // The loss is a weighted sum, so that the upstream gradient is a dense tensor as in
    // training (a plain `sum()` hands back a broadcast view that burn first materialises).
    for batch in [2usize, 4] {
        let img = random(&mut rng, [batch, 3, H, W], 0.0, 1.0, &dev);
        let weights = random(&mut rng, [batch, 3, H, W], 0.0, 1.0, &dev);
        let random_grid = random(&mut rng, [batch, H, W, 2], -1.05, 1.05, &dev);
        group.bench_function(format!("random_grid_fwd_bwd_image_and_grid_b{batch}"), |b| {
            b.iter(|| {
                let (i, g) = (img.clone().require_grad(), random_grid.clone().require_grad());
                let grads = (grid_sample_border(i.clone(), g.clone()) * weights.clone()).sum().backward();
                (i.grad(&grads).unwrap(), g.grad(&grads).unwrap())
            })
        });
        let grid = warp_grid(batch, &dev);
        group.bench_function(format!("fwd_bwd_grid_only_b{batch}"), |b| {
            b.iter(|| {
                let g = grid.clone().require_grad();
                let grads = (grid_sample_border(img.clone(), g.clone()) * weights.clone()).sum().backward();
                g.grad(&grads).unwrap()
            })
        });
        group.bench_function(format!("fwd_bwd_image_and_grid_b{batch}"), |b| {
            b.iter(|| {
                let (i, g) = (img.clone().require_grad(), grid.clone().require_grad());
                let grads = (grid_sample_border(i.clone(), g.clone()) * weights.clone()).sum().backward();
                (i.grad(&grads).unwrap(), g.grad(&grads).unwrap())
            })
        });
    }
    let img = random(&mut rng, [4, 3, H, W], 0.0, 1.0, &dev);
    let weights = random(&mut rng, [4, 3, H, W], 0.0, 1.0, &dev);
    let grid = warp_grid(4, &dev);
    group.sample_size(10);
    group.bench_function("burn_composed_fwd_bwd_image_and_grid_b4", |b| {
        b.iter(|| {
            let (i, g) = (img.clone().require_grad(), grid.clone().require_grad());
            let grads = (grid_sample::reference(i.clone(), g.clone()) * weights.clone()).sum().backward();
            (i.grad(&grads).unwrap(), g.grad(&grads).unwrap())
        })
    });
    group.finish();
}

fn full_loss(c: &mut Criterion) {
    init_threads();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let dev = Device::flex().autodiff();
    let batch = 2;
    let (k, inv) = intrinsics(0.58 * W as f64, 1.92 * H as f64, 0.5 * W as f64, 0.5 * H as f64);
    let frames = Frames {
        target: random(&mut rng, [batch, 3, H, W], 0.0, 1.0, &dev),
        target_scaled: (0..4).map(|s| random(&mut rng, [batch, 3, H >> s, W >> s], 0.0, 1.0, &dev)).collect(),
        sources: (0..2).map(|_| random(&mut rng, [batch, 3, H, W], 0.0, 1.0, &dev)).collect(),
        sources_scaled: Vec::new(),
        k: mat4_tensor(&[k, k], &dev),
        inv_k: mat4_tensor(&[inv, inv], &dev),
        learned_k: false,
        features: None,
    };
    // Realistic inputs: a smooth disparity (near at the bottom, far at the horizon, plus a
    // ripple) and a forward motion of about a metre with a small rotation.
    let disps: Vec<Tensor<4>> = (0..4)
        .map(|s| {
            let (h, w) = (H >> s, W >> s);
            let v: Vec<f32> = (0..batch * h * w)
                .map(|i| {
                    let (y, x) = (((i / w) % h) as f32 / h as f32, (i % w) as f32 / w as f32);
                    0.02 + 0.3 * y * y + 0.02 * (12.0 * x).sin()
                })
                .collect();
            Tensor::from_data(TensorData::new(v, [batch, 1, h, w]), &dev)
        })
        .collect();
    let axis = random(&mut rng, [batch, 3], -0.01, 0.01, &dev);
    let trans = Tensor::<2>::from_data(TensorData::new(vec![0.02f32, -0.01, 0.9, -0.03, 0.0, 1.1], [batch, 3]), &dev);
    let opts = ObjectiveOptions::default();
    let mut group = c.benchmark_group("photometric_loss_192x640");
    group.sample_size(10);
    group.bench_function("fwd_bwd_b2_2src_4scales", |b| {
        b.iter(|| {
            let d: Vec<Tensor<4>> = disps.iter().map(|d| d.clone().require_grad()).collect();
            let (a, t) = (axis.clone().require_grad(), trans.clone().require_grad());
            let poses = vec![
                transformation_from_parameters(a.clone(), t.clone(), true),
                transformation_from_parameters(a.clone(), t.clone(), false),
            ];
            let out = objective(&d, &poses, &frames, &opts, &mut rng);
            let grads = out.total.backward();
            (d[0].grad(&grads).unwrap(), a.grad(&grads).unwrap())
        })
    });
    group.finish();
}

criterion_group!(benches, sampler, full_loss);
criterion_main!(benches);
