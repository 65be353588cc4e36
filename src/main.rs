//! The `swindepth` command line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use swindepth::synth::{self, SynthOptions};

#[derive(Parser)]
#[command(
    name = "swindepth",
    version,
    about = "SwinDepth: self-supervised monocular depth estimation (Shim & Kim, ICRA 2023)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render the synthetic driving world in KITTI raw layout (images, calibration, exact
    /// depth, simulated LiDAR, poses, split files).
    Synth(SynthArgs),
    /// Print an architecture's parameter counts (trainable parameters, as PyTorch counts
    /// them) and configuration.
    Info(InfoArgs),
}

#[derive(Args)]
struct InfoArgs {
    /// The depth architecture (each comes with Monodepth2's ResNet-18 pose network).
    #[arg(long, value_enum, default_value = "swindepth")]
    model: swindepth::model::Architecture,
    /// Print one JSON object (keys encoder, depth_decoder, depth_total, pose, config).
    #[arg(long)]
    json: bool,
    /// Compute device.
    #[arg(long, value_enum, default_value = "flex")]
    device: swindepth::device::DeviceKind,
}

fn info(args: InfoArgs) -> Result<()> {
    let info = args.model.info(&args.device.device());
    if args.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        let name = serde_json::to_value(info.model)?;
        println!("model          {}", name.as_str().unwrap_or_default());
        println!("encoder        {:>12}", info.encoder);
        println!("depth decoder  {:>12}", info.depth_decoder);
        println!("depth total    {:>12}", info.depth_total);
        println!("pose network   {:>12}", info.pose);
        println!("config         {}", serde_json::to_string(&info.config)?);
    }
    Ok(())
}

#[derive(Args)]
struct SynthArgs {
    /// Output folder (created if missing; existing files of the same names are replaced).
    #[arg(long)]
    out: PathBuf,
    /// Random seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of drives (at least 2: the last drives are the test drives).
    #[arg(long, default_value_t = 8)]
    drives: usize,
    /// Frames per drive (at least 3).
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 320)]
    width: usize,
    /// Image height in pixels.
    #[arg(long, default_value_t = 96)]
    height: usize,
    /// Colour supersampling per axis (anti-aliasing); depth always uses the pixel centre.
    #[arg(long, default_value_t = 2)]
    supersample: usize,
    /// Do not simulate the LiDAR scans (velodyne_points/).
    #[arg(long)]
    no_lidar: bool,
    /// Also write a PNG montage of a few frames and their depth to this file.
    #[arg(long)]
    preview: Option<PathBuf>,
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} ({per_sec}, ETA {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

fn synth(args: SynthArgs) -> Result<()> {
    let opts = SynthOptions {
        seed: args.seed,
        drives: args.drives,
        frames: args.frames,
        width: args.width,
        height: args.height,
        supersample: args.supersample,
        lidar: !args.no_lidar,
    };
    opts.validate()?;
    let start = Instant::now();
    let pb = bar((opts.drives * opts.frames) as u64, "rendering");
    synth::generate(&args.out, &opts, &|| pb.inc(1))?;
    pb.finish_and_clear();
    if let Some(path) = &args.preview {
        synth::preview(&args.out, &opts, path)?;
    }
    println!(
        "wrote {} drives x {} frames at {}x{} to {} in {:.1} s",
        opts.drives,
        opts.frames,
        opts.width,
        opts.height,
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Synth(args) => synth(args),
        Command::Info(args) => info(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
