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
    /// Convert official SwinDepth (or Monodepth2) PyTorch checkpoints into one safetensors
    /// file with the configuration, inferred from tensor names and shapes, in its metadata.
    Import(ImportArgs),
    /// Predict disparity for an image or a folder of images: `<stem>_disp.png` (magma) and
    /// optionally `<stem>_disp.npy` (float32, the image's size).
    Predict(PredictArgs),
}

#[derive(Args)]
struct ImportArgs {
    /// Checkpoint layout.
    #[arg(long, value_enum, default_value = "official")]
    format: swindepth::weights::ImportFormat,
    /// The depth encoder checkpoint (`encoder.pth`, with `height` and `width`).
    #[arg(long)]
    encoder: PathBuf,
    /// The depth decoder checkpoint (`depth.pth`).
    #[arg(long)]
    depth: PathBuf,
    /// The pose encoder checkpoint (`pose_encoder.pth`); needs --pose.
    #[arg(long)]
    pose_encoder: Option<PathBuf>,
    /// The pose decoder checkpoint (`pose.pth`); needs --pose-encoder.
    #[arg(long)]
    pose: Option<PathBuf>,
    /// The DCMNet was trained without the top-down addition (an ablation; weights cannot tell).
    #[arg(long)]
    no_top_down: bool,
    /// Output safetensors file.
    #[arg(long)]
    out: PathBuf,
}

fn import(args: ImportArgs) -> Result<()> {
    let device = swindepth::device::DeviceKind::Flex.device();
    let paths = swindepth::weights::ImportPaths {
        encoder: &args.encoder,
        depth: &args.depth,
        pose_encoder: args.pose_encoder.as_deref(),
        pose: args.pose.as_deref(),
    };
    let opts = swindepth::weights::ImportOptions { no_top_down: args.no_top_down };
    let (config, nets) = swindepth::weights::import(args.format, &paths, &opts, &device)?;
    swindepth::weights::save(&args.out, &nets, &config)?;
    let depth = swindepth::model::trainable_params(&nets.depth);
    let pose = nets.pose.as_ref().map(swindepth::model::trainable_params).unwrap_or(0);
    println!("configuration  {}", serde_json::to_string(&config)?);
    println!("depth network  {depth} parameters");
    if nets.pose.is_some() {
        println!("pose network   {pose} parameters");
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

#[derive(Args)]
struct PredictArgs {
    /// A checkpoint: ours (`swindepth train`) or imported (`swindepth import`).
    #[arg(long)]
    weights: PathBuf,
    /// An image (jpg/png) or a folder of them.
    #[arg(long)]
    input: PathBuf,
    /// Output folder (created if missing); default: the image's folder, as test_simple.py.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write `<stem>_disp.npy`.
    #[arg(long)]
    save_npy: bool,
    /// Compute device.
    #[arg(long, value_enum, default_value = "flex")]
    device: swindepth::device::DeviceKind,
}

fn is_image(p: &std::path::Path) -> bool {
    let ext = p.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
    matches!(ext.as_deref(), Some("jpg" | "jpeg" | "png")) && !stem.ends_with("_disp")
}

fn predict(args: PredictArgs) -> Result<()> {
    use anyhow::Context;
    let predictor = swindepth::predict::Predictor::load(&args.weights, &args.device.device())?;
    let (images, default_out) = if args.input.is_dir() {
        let mut v: Vec<PathBuf> = std::fs::read_dir(&args.input)
            .with_context(|| format!("cannot list {}", args.input.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image(p))
            .collect();
        v.sort();
        anyhow::ensure!(!v.is_empty(), "{}: no jpg or png images", args.input.display());
        (v, args.input.clone())
    } else {
        anyhow::ensure!(args.input.is_file(), "{}: no such image or folder", args.input.display());
        let parent = args.input.parent().map(PathBuf::from).unwrap_or_default();
        (vec![args.input.clone()], parent)
    };
    let out = args.out.unwrap_or(default_out);
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let pb = bar(images.len() as u64, "predicting");
    if images.len() == 1 {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut failed = 0;
    for path in &images {
        let result = (|| -> Result<()> {
            let img = swindepth::io::open_rgb8(path)?;
            let disp = predictor.disparity(img);
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("image");
            let rgb = swindepth::predict::colorize(&disp);
            swindepth::io::save_rgb_png(&out.join(format!("{stem}_disp.png")), disp.width, disp.height, &rgb)?;
            if args.save_npy {
                let npy = out.join(format!("{stem}_disp.npy"));
                swindepth::io::write_npy_f32(&npy, &[disp.height, disp.width], &disp.data)?;
            }
            Ok(())
        })();
        if let Err(e) = result {
            pb.suspend(|| eprintln!("error: {e:#}"));
            failed += 1;
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    println!("wrote {} disparity maps to {}", images.len() - failed, out.display());
    anyhow::ensure!(failed == 0, "{failed} of {} images failed", images.len());
    Ok(())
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
        Command::Import(args) => import(args),
        Command::Predict(args) => predict(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
