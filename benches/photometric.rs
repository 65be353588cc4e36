//! Sampler and full photometric-loss benchmarks (forward + backward), 192x640.
//! Threads: `RAYON_NUM_THREADS` (default 2, the CI machine's size).

use burn::tensor::{Device, Tensor, TensorData};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use swindepth::geometry::{intrinsics, mat4_tensor, transformation_from_parameters};
use swindepth::objective::{Frames, ObjectiveOptions, objective};
use swindepth::ops::grid_sample::{self, grid_sample_border};

const H: usize = 192;
const W: usize = 640;

fn random<const D: usize>(rng: &mut ChaCha8Rng, shape: [usize; D], lo: f32, hi: f32, dev: &Device) -> Tensor<D> {
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(lo..hi)).collect();
    Tensor::from_data(TensorData::new(v, shape), dev)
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
    for batch in [2usize, 4] {
        let img = random(&mut rng, [batch, 3, H, W], 0.0, 1.0, &dev);
        let grid = random(&mut rng, [batch, H, W, 2], -1.05, 1.05, &dev);
        group.bench_function(format!("fwd_bwd_grid_only_b{batch}"), |b| {
            b.iter(|| {
                let g = grid.clone().require_grad();
                let grads = grid_sample_border(img.clone(), g.clone()).sum().backward();
                g.grad(&grads).unwrap()
            })
        });
        group.bench_function(format!("fwd_bwd_image_and_grid_b{batch}"), |b| {
            b.iter(|| {
                let (i, g) = (img.clone().require_grad(), grid.clone().require_grad());
                let grads = grid_sample_border(i.clone(), g.clone()).sum().backward();
                (i.grad(&grads).unwrap(), g.grad(&grads).unwrap())
            })
        });
    }
    let img = random(&mut rng, [4, 3, H, W], 0.0, 1.0, &dev);
    let grid = random(&mut rng, [4, H, W, 2], -1.05, 1.05, &dev);
    group.sample_size(10);
    group.bench_function("burn_composed_fwd_bwd_image_and_grid_b4", |b| {
        b.iter(|| {
            let (i, g) = (img.clone().require_grad(), grid.clone().require_grad());
            let grads = grid_sample::reference(i.clone(), g.clone()).sum().backward();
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
        k: mat4_tensor(&[k, k], &dev),
        inv_k: mat4_tensor(&[inv, inv], &dev),
    };
    let disps: Vec<Tensor<4>> = (0..4).map(|s| random(&mut rng, [batch, 1, H >> s, W >> s], 0.05, 0.5, &dev)).collect();
    let axis = random(&mut rng, [batch, 3], -0.01, 0.01, &dev);
    let trans = random(&mut rng, [batch, 3], -0.5, 0.5, &dev);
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
