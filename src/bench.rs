//! Timings of the networks and of the training step on a device (`swindepth bench`, the
//! criterion benches): the depth network's forward, the full training step (depth + pose
//! networks, frames [0, -1, 1], 4 scales, backward, Adam) and, on a GPU, the memory its
//! allocator holds after the step.

use std::time::Instant;

use anyhow::Result;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor};
use rand::SeedableRng;

use crate::loss::objective::{Frames, ObjectiveOptions};
use crate::model::network::NetConfig;
use crate::train::{BatchTensors, batch_loss};

/// A batch of random images `[b, 3, h, w]` (KITTI's normalised intrinsics) for timings.
pub fn random_batch(b: usize, h: usize, w: usize, device: &Device) -> BatchTensors {
    let img = || Tensor::<4>::random([b, 3, h, w], Distribution::Uniform(0.0, 1.0), device);
    let n = crate::data::kitti::KITTI_DEFAULT_K;
    let (w64, h64) = (w as f64, h as f64);
    let (k, inv) = crate::geometry::intrinsics(n[0] * w64, n[1] * h64, n[2] * w64, n[3] * h64);
    let target = img();
    let target_scaled = (0..4)
        .map(|s| {
            if s == 0 { target.clone() } else { Tensor::random([b, 3, h >> s, w >> s], Distribution::Default, device) }
        })
        .collect();
    BatchTensors {
        color_aug: vec![target.clone(), img(), img()],
        frames: Frames {
            target,
            target_scaled,
            sources: vec![img(), img()],
            sources_scaled: Vec::new(),
            k: crate::geometry::mat4_tensor(&vec![k; b], device),
            inv_k: crate::geometry::mat4_tensor(&vec![inv; b], device),
            learned_k: false,
            features: None,
        },
        motions: None,
        travelled: None,
        depth_gt: None,
        cameras: vec![0; b],
        flipped: vec![false; b],
        stereo: None,
    }
}

/// What one timing measured: per-iteration seconds after the warm-up (each iteration waits
/// for the device), and the allocator's bytes after the last iteration (GPU only).
#[derive(Clone, Debug, serde::Serialize)]
pub struct Timing {
    pub what: String,
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    /// Seconds per iteration, in order.
    pub seconds: Vec<f64>,
    pub median_ms: f64,
    pub images_per_s: f64,
    pub memory_bytes: Option<u64>,
}

impl Timing {
    fn new(what: &str, batch: usize, net: &NetConfig, seconds: Vec<f64>, memory_bytes: Option<u64>) -> Self {
        let mut sorted = seconds.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        Self {
            what: what.to_string(),
            batch,
            height: net.height,
            width: net.width,
            seconds,
            median_ms: median * 1e3,
            images_per_s: batch as f64 / median,
            memory_bytes,
        }
    }
}

/// Runs `iteration` `warmup` times untimed (kernel compilation, autotuning), then `iterations`
/// times timed, each followed by a device sync.
fn time(device: &Device, warmup: usize, iterations: usize, mut iteration: impl FnMut()) -> Result<Vec<f64>> {
    for _ in 0..warmup {
        iteration();
        crate::device::sync(device)?;
    }
    (0..iterations.max(1))
        .map(|_| {
            let t0 = Instant::now();
            iteration();
            crate::device::sync(device)?;
            Ok(t0.elapsed().as_secs_f64())
        })
        .collect()
}

/// The depth network's forward (all four disparities) on a batch of `batch` random images.
pub fn depth_forward(
    net: &NetConfig,
    batch: usize,
    device: &Device,
    warmup: usize,
    iterations: usize,
) -> Result<Timing> {
    let nets = net.init(device)?;
    let x = Tensor::<4>::random([batch, 3, net.height, net.width], Distribution::Uniform(0.0, 1.0), device);
    let seconds = time(device, warmup, iterations, || {
        let disps = nets.depth.forward(x.clone());
        // Read one value so that a lazy backend has computed everything.
        let _ = disps[0].clone().slice([0..1, 0..1, 0..1, 0..1]).into_data();
    })?;
    Ok(Timing::new("depth forward", batch, net, seconds, crate::device::memory_reserved(device)))
}

/// The full training step on a batch of `batch` random frame triplets: both networks'
/// forward, the four-scale objective, backward, Adam (`device` with autodiff).
pub fn train_step(net: &NetConfig, batch: usize, device: &Device, warmup: usize, iterations: usize) -> Result<Timing> {
    let mut nets = net.init(device)?;
    let mut optim = crate::ops::adam::adam();
    let data = random_batch(batch, net.height, net.width, device);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let opts = ObjectiveOptions::default();
    let seconds = time(device, warmup, iterations, || {
        let loss = batch_loss(&nets, &data, &[0, -1, 1], &opts, &mut rng).total;
        let grads = GradientsParams::from_grads(loss.backward(), &nets);
        nets = optim.step(1e-4, nets.clone(), grads);
    })?;
    Ok(Timing::new("training step", batch, net, seconds, crate::device::memory_reserved(device)))
}
