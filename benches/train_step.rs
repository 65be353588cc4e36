//! One full training step (depth + pose networks, 3 frames, 4 scales, backward, Adam) on
//! random images: the demo's configuration (batch 6 at 64x224) and the paper's network at
//! 640x192, batch 2 (`SWINDEPTH_BENCH_FULL=1`; about 14 s per step on 2 cores), and with it the
//! depth network alone at 640x192, batch 2 (forward + backward + Adam).
//! `RAYON_NUM_THREADS` sets the threads (default 2).

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Distribution, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use swindepth::loss::objective::ObjectiveOptions;
use swindepth::model::network::NetConfig;
use swindepth::train::batch_loss;

fn step(c: &mut Criterion, name: &str, config: NetConfig, b: usize) {
    let dev = burn::tensor::Device::flex().autodiff();
    let mut nets = config.init(&dev).unwrap();
    let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
    let data = swindepth::bench::random_batch(b, config.height, config.width, &dev);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let opts = ObjectiveOptions::default();
    let mut group = c.benchmark_group("train_step");
    group.sample_size(10);
    group.bench_function(name, |bench| {
        bench.iter(|| {
            let loss = batch_loss(&nets, &data, &[0, -1, 1], &opts, &mut rng).total;
            let grads = GradientsParams::from_grads(loss.backward(), &nets);
            nets = optim.step(1e-4, nets.clone(), grads);
        })
    });
    group.finish();
}

/// The depth network alone (forward, backward of the mean of its four disparities, Adam): the
/// issue's PyTorch reference is measured this way.
fn depth_step(c: &mut Criterion) {
    let dev = burn::tensor::Device::flex().autodiff();
    let mut depth = NetConfig::swindepth().init(&dev).unwrap().depth;
    let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
    let x = Tensor::<4>::random([2, 3, 192, 640], Distribution::Uniform(0.0, 1.0), &dev);
    let mut group = c.benchmark_group("train_step");
    group.sample_size(10);
    group.bench_function("swindepth_depth_only_640x192_b2", |bench| {
        bench.iter(|| {
            let loss = depth.forward(x.clone()).into_iter().map(|d| d.mean()).reduce(|a, b| a + b).unwrap();
            let grads = GradientsParams::from_grads(loss.backward(), &depth);
            depth = optim.step(1e-4, depth.clone(), grads);
        })
    });
    group.finish();
}

fn train_step(c: &mut Criterion) {
    let n = std::env::var("RAYON_NUM_THREADS").ok().and_then(|v| v.parse().ok()).unwrap_or(2);
    let _ = rayon::ThreadPoolBuilder::new().num_threads(n).build_global();
    step(c, "demo_64x224_b6", swindepth::train::demo_net(), 6);
    if std::env::var("SWINDEPTH_BENCH_FULL").is_ok() {
        step(c, "swindepth_640x192_b2", NetConfig::swindepth(), 2);
        depth_step(c);
    }
}

criterion_group!(benches, train_step);
criterion_main!(benches);
