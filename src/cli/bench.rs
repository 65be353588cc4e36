//! `swindepth bench`: the depth network's forward and the full training step timed on a
//! device (the numbers of docs/performance.md and docs/gpu.md).

use std::path::PathBuf;

use crate::bench::{Timing, depth_forward, train_step};
use crate::model::network::NetConfig;
use anyhow::Result;
use clap::Args;

/// The networks `bench` times.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum BenchModel {
    /// The paper's SwinDepth (25.2 M parameters) with its ResNet-18 pose network.
    Swindepth,
    /// The demo's small SwinDepth.
    Demo,
}

#[derive(Args)]
pub struct BenchArgs {
    #[arg(long, value_enum, default_value = "swindepth")]
    model: BenchModel,
    /// Input height (the paper: 192).
    #[arg(long, default_value_t = 192)]
    height: usize,
    /// Input width (the paper: 640).
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Batch of the depth network's forward.
    #[arg(long, default_value_t = 1)]
    forward_batch: usize,
    /// Batch of the training step (the paper: 12); 0 skips the training step.
    #[arg(long, default_value_t = 12)]
    batch: usize,
    /// Untimed iterations first (shader compilation, autotuning).
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// Timed iterations (the median is reported).
    #[arg(long, default_value_t = 5)]
    iterations: usize,
    /// Also write the timings as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    #[command(flatten)]
    device: super::DeviceArgs,
}

impl BenchArgs {
    /// Whether it times a training step (not only the forward).
    pub(super) fn trains(&self) -> bool {
        self.batch > 0
    }
}

fn print(t: &Timing) {
    let memory =
        t.memory_bytes.map_or(String::new(), |b| format!(", device memory held {:.2} GiB", b as f64 / 1073741824.0));
    println!(
        "{} {}x{} batch {}: median {:.1} ms ({:.1} images/s) over {} iterations{memory}",
        t.what,
        t.width,
        t.height,
        t.batch,
        t.median_ms,
        t.images_per_s,
        t.seconds.len()
    );
}

pub fn run(args: BenchArgs) -> Result<()> {
    anyhow::ensure!(args.forward_batch >= 1, "--forward-batch must be at least 1 (images per timed forward)");
    anyhow::ensure!(args.iterations >= 1, "--iterations must be at least 1 (timed runs of each)");
    let device = args.device.open()?;
    let mut net = match args.model {
        BenchModel::Swindepth => NetConfig::swindepth(),
        BenchModel::Demo => crate::train::demo_net(),
    };
    (net.height, net.width) = (args.height, args.width);
    net.check()?;
    // Sizes that cannot fit this machine's memory, before anything is allocated.
    net.check_memory(args.forward_batch, None, "--forward-batch")?;
    if args.batch > 0 {
        net.check_memory(args.batch, Some(3), "--batch")?;
    }
    println!("device: {} ({})", crate::device::describe(&device), args.device.kind());
    let mut timings = vec![depth_forward(&net, args.forward_batch, &device, args.warmup, args.iterations)?];
    print(&timings[0]);
    if args.batch > 0 {
        timings.push(train_step(&net, args.batch, &device.clone().autodiff(), args.warmup, args.iterations)?);
        print(&timings[1]);
    }
    // The process's peak (both timings when both run: `--batch 0` for the forward's alone).
    let peak = crate::device::peak_resident_bytes();
    if let Some(b) = peak {
        println!("process peak resident memory {:.0} MB", b as f64 / 1048576.0);
    }
    if let Some(path) = &args.json {
        let report = serde_json::json!({"device": crate::device::describe(&device),
            "backend": args.device.kind().name(), "timings": timings, "peak_resident_bytes": peak});
        super::write_json(path, &report)?;
    }
    Ok(())
}
