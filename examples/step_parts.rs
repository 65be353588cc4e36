//! Where the demo's training step spends its time: the forward pass (depth and pose networks,
//! the multi-scale objective), the backward pass and Adam, at batch 1, 3 and 6 on random
//! images (2 threads, as the demo machine). What does not grow with the batch is the step's
//! fixed cost.
//!
//! ```text
//! cargo run --release --example step_parts
//! ```

use std::time::Instant;

use burn::optim::GradientsParams;
use rand::SeedableRng;
use swindepth::loss::objective::ObjectiveOptions;

fn main() {
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let dev = burn::tensor::Device::flex().autodiff();
    let config = swindepth::train::demo_net();
    let mut nets = config.init(&dev).expect("the demo's networks");
    let mut optim = swindepth::ops::adam::adam();
    let opts = ObjectiveOptions::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let reps = 6;
    for b in [1usize, 3, 6] {
        let data = swindepth::bench::random_batch(b, config.height, config.width, &dev);
        let mut t = [0.0f64; 3];
        // One step unmeasured first (allocations, lazily drawn weights).
        for i in 0..=reps {
            let t0 = Instant::now();
            let loss = swindepth::train::batch_loss(&nets, &data, &[0, -1, 1], &opts, &mut rng).total;
            let _: f32 = loss.clone().into_scalar();
            let t1 = Instant::now();
            let grads = GradientsParams::from_grads(loss.backward(), &nets);
            let t2 = Instant::now();
            nets = optim.step(1e-4, nets.clone(), grads);
            let t3 = Instant::now();
            if i > 0 {
                for (s, d) in t.iter_mut().zip([t1 - t0, t2 - t1, t3 - t2]) {
                    *s += d.as_secs_f64() / reps as f64;
                }
            }
        }
        println!(
            "batch {b}: forward {:.3} s, backward {:.3} s, adam {:.3} s, step {:.3} s",
            t[0],
            t[1],
            t[2],
            t.iter().sum::<f64>()
        );
    }
}
