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
    /// Train depth and pose networks self-supervised from monocular video (KITTI raw layout).
    Train(Box<TrainArgs>),
    /// The embedded default job, no downloads: render the synthetic world (cached), train a
    /// small SwinDepth on it self-supervised, evaluate on its test drives against the exact
    /// depth beside a constant-depth baseline, write depth PNGs and the loss plot.
    Demo(DemoArgs),
    /// Export ground-truth depth for a KITTI test split as Monodepth2's export_gt_depth.py.
    ExportGt(ExportGtArgs),
    /// Evaluate disparities (precomputed, or predicted by a model) on a KITTI test split, or a
    /// model on Make3D.
    Eval(EvalArgs),
    /// Evaluate the pose network on a KITTI odometry sequence (ATE over 5-frame snippets).
    EvalPose(EvalPoseArgs),
}

#[derive(Args)]
struct EvalPoseArgs {
    /// KITTI odometry folder (sequences/NN/image_2, poses/NN.txt).
    #[arg(long)]
    data_path: PathBuf,
    #[arg(long)]
    sequence: u32,
    /// A checkpoint with the pose network.
    #[arg(long)]
    weights: PathBuf,
    /// Images are .png (default .jpg).
    #[arg(long)]
    png: bool,
    #[arg(long)]
    json: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "flex")]
    device: swindepth::device::DeviceKind,
}

fn eval_pose(args: EvalPoseArgs) -> Result<()> {
    use anyhow::Context;
    let predictor = swindepth::predict::Predictor::load(&args.weights, &args.device.device())?;
    anyhow::ensure!(predictor.nets.pose.is_some(), "{}: the checkpoint has no pose network", args.weights.display());
    let seq = args.data_path.join("sequences").join(format!("{:02}", args.sequence));
    let gt_path = args.data_path.join("poses").join(format!("{:02}.txt", args.sequence));
    let gt = swindepth::data::kitti::read_poses(&gt_path)?;
    let ext = if args.png { "png" } else { "jpg" };
    let frame = |i: usize| seq.join("image_2").join(format!("{i:06}.{ext}"));
    anyhow::ensure!(gt.len() >= 2, "{}: fewer than two poses", gt_path.display());
    let pb = bar((gt.len() - 1) as u64, "poses");
    let mut pred = Vec::with_capacity(gt.len() - 1);
    let mut prev = swindepth::io::open_rgb8(&frame(0)).with_context(|| format!("sequence {:02}", args.sequence))?;
    for i in 1..gt.len() {
        let next = swindepth::io::open_rgb8(&frame(i))?;
        pred.push(predictor.relative_pose(prev, next.clone()));
        prev = next;
        pb.inc(1);
    }
    pb.finish_and_clear();
    let (mean, std) = swindepth::eval::snippet_ate(&gt, &pred);
    println!("   Trajectory error: {mean:0.3}, std: {std:0.3}");
    if let Some(path) = &args.json {
        let v = serde_json::json!({"ate_mean": mean, "ate_std": std, "frames": gt.len()});
        swindepth::io::write_bytes_atomic(path, serde_json::to_string_pretty(&v)?.as_bytes())?;
    }
    Ok(())
}

#[derive(Args)]
struct ExportGtArgs {
    /// KITTI raw folder.
    #[arg(long)]
    data_path: PathBuf,
    /// Ground truth: projected raw LiDAR (eigen) or the improved ground truth (eigen_benchmark).
    #[arg(long, value_enum)]
    split: swindepth::eval::Protocol,
    /// The split's frame list.
    #[arg(long, conflicts_with = "splits_dir", required_unless_present = "splits_dir")]
    split_file: Option<PathBuf>,
    /// A Monodepth2-style `splits/` folder: the list is DIR/<split>/test_files.txt.
    #[arg(long)]
    splits_dir: Option<PathBuf>,
    /// Output .npz (one float32 (H, W) array per line, keys 000000, 000001, ...).
    #[arg(long)]
    out: PathBuf,
}

/// The frame list: `--split-file`, or `DIR/<split>/test_files.txt` of `--splits-dir`.
fn split_list(
    split_file: &Option<PathBuf>,
    splits_dir: &Option<PathBuf>,
    protocol: swindepth::eval::Protocol,
) -> Result<PathBuf> {
    let name = match protocol {
        swindepth::eval::Protocol::Eigen => "eigen",
        swindepth::eval::Protocol::EigenBenchmark => "eigen_benchmark",
    };
    match (split_file, splits_dir) {
        (Some(f), _) => Ok(f.clone()),
        (None, Some(d)) => Ok(d.join(name).join("test_files.txt")),
        (None, None) => anyhow::bail!("give --split-file or --splits-dir"),
    }
}

fn export_gt(args: ExportGtArgs) -> Result<()> {
    use rayon::prelude::*;
    let list = split_list(&args.split_file, &args.splits_dir, args.split)?;
    let lines = swindepth::data::kitti::read_split(&list)?;
    let pb = bar(lines.len() as u64, "exporting");
    let maps: Vec<swindepth::eval::Map> = lines
        .par_iter()
        .map(|l| {
            let m = swindepth::eval::ground_truth(&args.data_path, l, args.split);
            pb.inc(1);
            m.map_err(|e| e.context(format!("{}: '{l}'", list.display())))
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    swindepth::eval::write_gt_npz(&args.out, &maps)?;
    println!("wrote {} ground-truth maps to {}", maps.len(), args.out.display());
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum EvalSplit {
    Eigen,
    EigenBenchmark,
    Make3d,
}

#[derive(Args)]
struct EvalArgs {
    /// eigen / eigen-benchmark (KITTI) or make3d (Test134 with --data-path and --weights).
    #[arg(long, value_enum)]
    split: EvalSplit,
    /// Ground truth from `swindepth export-gt` (or Monodepth2's gt_depths.npz).
    #[arg(long, required_unless_present = "weights")]
    gt: Option<PathBuf>,
    /// Precomputed disparities: float32 (N, h, w) .npy in split order.
    #[arg(long, conflicts_with = "weights")]
    disps: Option<PathBuf>,
    /// Predict with this checkpoint instead (needs --data-path and a split list).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// KITTI raw folder (with --weights).
    #[arg(long)]
    data_path: Option<PathBuf>,
    /// The split's frame list (with --weights; default DIR/<split>/test_files.txt of --splits-dir).
    #[arg(long)]
    split_file: Option<PathBuf>,
    #[arg(long)]
    splits_dir: Option<PathBuf>,
    /// Images are .png (default .jpg).
    #[arg(long)]
    png: bool,
    /// Save the predicted disparities (float32 (N, h, w) .npy).
    #[arg(long)]
    save_disps: Option<PathBuf>,
    /// Evaluate without per-image median scaling.
    #[arg(long)]
    no_median_scaling: bool,
    /// Multiply predicted depths by this first.
    #[arg(long, default_value_t = 1.0)]
    pred_depth_scale: f32,
    /// Also write the metrics as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Make3D: skip (and count) unreadable ground-truth files instead of stopping.
    #[arg(long)]
    skip_bad: bool,
    #[arg(long, value_enum, default_value = "flex")]
    device: swindepth::device::DeviceKind,
}

fn eval_make3d(args: &EvalArgs) -> Result<()> {
    use anyhow::Context;
    let root = args.data_path.clone().context("--split make3d needs --data-path (the Make3D folder)")?;
    let weights = args.weights.clone().context("--split make3d needs --weights")?;
    let list = args.split_file.clone().context("--split make3d needs --split-file (Test134 names)")?;
    let names: Vec<String> = std::fs::read_to_string(&list)
        .with_context(|| format!("cannot read {}", list.display()))?
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect();
    let predictor = swindepth::predict::Predictor::load(&weights, &args.device.device())?;
    let pb = bar(names.len() as u64, "make3d");
    let (mut all, mut skipped) = (Vec::new(), 0);
    for name in &names {
        pb.inc(1);
        let mat = root.join("Gridlaserdata").join(format!("depth_sph_corr-{name}.mat"));
        let gt = match swindepth::eval::read_make3d_depth(&mat) {
            Ok(g) => g,
            Err(e) if args.skip_bad => {
                pb.suspend(|| eprintln!("skipping: {e:#}"));
                skipped += 1;
                continue;
            }
            Err(e) => return Err(e.context("use --skip-bad to skip unreadable files")),
        };
        let img_path = root.join("Test134").join(format!("img-{name}.jpg"));
        let img = swindepth::eval::make3d_crop(swindepth::io::open_rgb8(&img_path)?)
            .with_context(|| img_path.display().to_string())?;
        let disp = predictor.scaled_disparity(img);
        let depth = swindepth::eval::Map { data: disp.data.iter().map(|d| 1.0 / d).collect(), ..disp };
        if let Some(m) = swindepth::eval::make3d_image(&gt, &depth) {
            all.push(m);
        }
    }
    pb.finish_and_clear();
    anyhow::ensure!(!all.is_empty(), "no Make3D image could be evaluated");
    let m = swindepth::eval::make3d_mean(&all);
    println!("Make3D: {} images evaluated, {skipped} skipped", all.len());
    println!("  abs_rel |   sq_rel |     rmse | rmse_log10");
    println!("& {:8.3} & {:8.3} & {:8.3} & {:8.3}  \\\\", m.abs_rel, m.sq_rel, m.rmse, m.rmse_log10);
    if let Some(path) = &args.json {
        let v = serde_json::json!({"abs_rel": m.abs_rel, "sq_rel": m.sq_rel, "rmse": m.rmse,
            "rmse_log10": m.rmse_log10, "images": all.len(), "skipped": skipped});
        swindepth::io::write_bytes_atomic(path, serde_json::to_string_pretty(&v)?.as_bytes())?;
    }
    Ok(())
}

fn eval(args: EvalArgs) -> Result<()> {
    use anyhow::Context;
    if args.split == EvalSplit::Make3d {
        return eval_make3d(&args);
    }
    let protocol = match args.split {
        EvalSplit::Eigen => swindepth::eval::Protocol::Eigen,
        _ => swindepth::eval::Protocol::EigenBenchmark,
    };
    let (disps, gts) = if let Some(weights) = &args.weights {
        let data = args.data_path.clone().context("--weights needs --data-path")?;
        let list = split_list(&args.split_file, &args.splits_dir, protocol)?;
        let lines = swindepth::data::kitti::read_split(&list)?;
        let predictor = swindepth::predict::Predictor::load(weights, &args.device.device())?;
        let pb = bar(lines.len() as u64, "predicting");
        let mut disps = Vec::with_capacity(lines.len());
        for l in &lines {
            let ext = if args.png { "png" } else { "jpg" };
            let path = swindepth::data::kitti::image_path(&data, &l.folder, l.side, l.frame, ext);
            disps.push(predictor.scaled_disparity(swindepth::io::open_rgb8(&path)?));
            pb.inc(1);
        }
        pb.finish_and_clear();
        if let Some(out) = &args.save_disps {
            let (h, w) = (disps[0].height, disps[0].width);
            let flat: Vec<f32> = disps.iter().flat_map(|d| d.data.iter().copied()).collect();
            swindepth::io::write_npy_f32(out, &[disps.len(), h, w], &flat)?;
        }
        let gts = match &args.gt {
            Some(gt) => swindepth::eval::read_gt_npz(gt)?,
            None => {
                let pb = bar(lines.len() as u64, "ground truth");
                let g = lines
                    .iter()
                    .map(|l| {
                        pb.inc(1);
                        swindepth::eval::ground_truth(&data, l, protocol)
                    })
                    .collect::<Result<Vec<_>>>()?;
                pb.finish_and_clear();
                g
            }
        };
        (disps, gts)
    } else {
        let disps = swindepth::eval::read_disps_npy(&args.disps.clone().context("give --disps or --weights")?)?;
        (disps, swindepth::eval::read_gt_npz(args.gt.as_ref().expect("required"))?)
    };
    let report = swindepth::eval::evaluate(
        &gts,
        &disps,
        swindepth::eval::EvalOptions {
            protocol,
            median_scaling: !args.no_median_scaling,
            pred_depth_scale: args.pred_depth_scale,
        },
    )?;
    if !args.no_median_scaling {
        println!(" Scaling ratios | med: {:0.3} | std: {:0.3}", report.ratio_median, report.ratio_std);
    }
    println!("{}", report.metrics.table());
    if let Some(path) = &args.json {
        swindepth::io::write_bytes_atomic(path, serde_json::to_string_pretty(&report.metrics)?.as_bytes())?;
    }
    Ok(())
}

#[derive(Args)]
struct DemoArgs {
    /// Where the synthetic world is rendered (reused when it is already there).
    #[arg(long, default_value = "data/synth")]
    data: PathBuf,
    /// The run folder (replaced if it holds an earlier demo run).
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Time budget in minutes (rendering the world the first time, training, evaluation).
    #[arg(long, default_value_t = 14.0)]
    minutes: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write {"model": {...}, "baseline": {...}, "minutes": M} to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "flex")]
    device: swindepth::device::DeviceKind,
}

fn demo(args: DemoArgs) -> Result<()> {
    let report = swindepth::demo::demo(&swindepth::demo::DemoOptions {
        data: args.data,
        out: args.out.clone(),
        minutes: args.minutes,
        device: args.device,
        seed: args.seed,
    })?;
    let row = |name: &str, m: &swindepth::metrics::DepthMetrics| {
        let v: Vec<String> = m.values().iter().map(|v| format!("{v:8.3}")).collect();
        format!("{name:<16}{}", v.join(" "))
    };
    let head: Vec<String> = swindepth::metrics::DepthMetrics::NAMES.iter().map(|n| format!("{n:>8}")).collect();
    println!("synthetic test drives, median-scaled, depth < 80 m");
    println!("{:<16}{}", "", head.join(" "));
    println!("{}", row("swindepth-small", &report.model));
    println!("{}", row("constant depth", &report.baseline));
    println!(
        "{:.1} minutes; depth PNGs in {}, loss plot {}",
        report.minutes,
        args.out.join("depth").display(),
        args.out.join("loss.png").display()
    );
    if let Some(path) = &args.json {
        swindepth::io::write_bytes_atomic(path, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum EncoderKind {
    Swindepth,
    Resnet18,
    Resnet50,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum DecoderKind {
    Dcmnet,
    Unet,
}

#[derive(Args)]
struct TrainArgs {
    /// The data folder (KITTI raw layout; a `swindepth synth` world is one).
    #[arg(long, required_unless_present = "resume")]
    data_path: Option<PathBuf>,
    /// Training split file (Monodepth2 format: `folder frame side`).
    #[arg(long, required_unless_present = "resume")]
    split_file: Option<PathBuf>,
    /// Validation split file (validated on at the end of every epoch).
    #[arg(long)]
    val_split_file: Option<PathBuf>,
    /// Run folder (options.json, log.jsonl, weights.safetensors, checkpoints/, loss.png).
    #[arg(long, required_unless_present = "resume", conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its newest checkpoint, with its options (only
    /// --epochs, --steps, --max-minutes, --num-workers and --device may change).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Defaults for everything not given: `paper` (SwinDepth at 192x640, batch 12, 40 epochs)
    /// or `demo` (a small SwinDepth at 64x224 that trains in minutes on a CPU).
    #[arg(long, value_enum, default_value = "paper")]
    preset: swindepth::demo::Preset,
    #[arg(long, value_enum)]
    encoder: Option<EncoderKind>,
    #[arg(long, value_enum)]
    decoder: Option<DecoderKind>,
    /// DCMNet ablation: a plain 1x1 lateral instead of the pyramid pooling module.
    #[arg(long)]
    no_ppm: bool,
    /// DCMNet ablation: no top-down cascade addition.
    #[arg(long)]
    no_top_down: bool,
    /// DCMNet ablation: each scale uses only its own level (no dense concatenation).
    #[arg(long)]
    no_dense: bool,
    #[arg(long)]
    height: Option<usize>,
    #[arg(long)]
    width: Option<usize>,
    /// Frame offsets, the target first (comma separated).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    frame_ids: Option<Vec<i32>>,
    /// Images are .png (default .jpg, as Monodepth2's KITTI conversion).
    #[arg(long)]
    png: bool,
    /// Monodepth2's normalised KITTI intrinsics instead of the calibration files.
    #[arg(long)]
    kitti_default_k: bool,
    #[arg(long)]
    batch_size: Option<usize>,
    #[arg(long)]
    epochs: Option<usize>,
    #[arg(long)]
    learning_rate: Option<f64>,
    /// Multiply the learning rate by 0.1 every this many epochs.
    #[arg(long)]
    scheduler_step: Option<usize>,
    /// Per-scale loss weighting.
    #[arg(long, value_enum)]
    scale_weighting: Option<swindepth::objective::ScaleWeighting>,
    #[arg(long)]
    disparity_smoothness: Option<f32>,
    #[arg(long)]
    min_depth: Option<f32>,
    #[arg(long)]
    max_depth: Option<f32>,
    /// Average the reprojection errors over sources instead of the per-pixel minimum.
    #[arg(long)]
    avg_reprojection: bool,
    #[arg(long)]
    disable_automasking: bool,
    #[arg(long)]
    seed: Option<u64>,
    /// Threads decoding and augmenting images in the background.
    #[arg(long)]
    num_workers: Option<usize>,
    #[arg(long)]
    log_every: Option<usize>,
    /// Stop after this many steps in all (a checkpoint is written).
    #[arg(long)]
    steps: Option<usize>,
    /// Stop after this many minutes of training (a checkpoint is written).
    #[arg(long)]
    max_minutes: Option<f64>,
    /// Initial weights: one of our checkpoints (`swindepth import` for official ones).
    #[arg(long)]
    weights_init: Option<PathBuf>,
    /// Which part of --weights-init to take.
    #[arg(long, value_enum, default_value = "all")]
    weights_init_part: swindepth::weights::InitPart,
    /// Validate on at most this many samples.
    #[arg(long)]
    val_samples: Option<usize>,
    #[arg(long, value_enum, default_value = "flex")]
    device: swindepth::device::DeviceKind,
}

impl TrainArgs {
    /// The options of a new run: the preset's, overridden by what was given.
    fn options(&self) -> Result<swindepth::train::TrainOptions> {
        use swindepth::model::network::{DecoderConfig, EncoderConfig};
        use swindepth::model::resnet::ResnetDepth;
        let mut o =
            self.preset.options(self.data_path.clone().expect("required"), self.split_file.clone().expect("required"));
        o.val_split_file = self.val_split_file.clone();
        if let Some(e) = self.encoder {
            o.net.encoder = match e {
                EncoderKind::Swindepth => EncoderConfig::Swin(swindepth::model::swin::SwinConfig::swindepth()),
                EncoderKind::Resnet18 => EncoderConfig::Resnet(ResnetDepth::R18),
                EncoderKind::Resnet50 => EncoderConfig::Resnet(ResnetDepth::R50),
            };
        }
        let decoder = self.decoder.unwrap_or(match o.net.decoder {
            DecoderConfig::Unet => DecoderKind::Unet,
            DecoderConfig::Dcmnet(_) => DecoderKind::Dcmnet,
        });
        o.net.decoder = match decoder {
            DecoderKind::Unet => DecoderConfig::Unet,
            DecoderKind::Dcmnet => {
                let mut d = match &o.net.decoder {
                    DecoderConfig::Dcmnet(d) => d.clone(),
                    DecoderConfig::Unet => swindepth::model::dcmnet::DcmConfig::swindepth(),
                };
                d.in_channels = o.net.encoder_channels();
                d.ppm &= !self.no_ppm;
                d.top_down &= !self.no_top_down;
                d.dense &= !self.no_dense;
                DecoderConfig::Dcmnet(d)
            }
        };
        anyhow::ensure!(
            decoder == DecoderKind::Dcmnet || !(self.no_ppm || self.no_top_down || self.no_dense),
            "--no-ppm, --no-top-down and --no-dense are DCMNet ablations"
        );
        o.net.height = self.height.unwrap_or(o.net.height);
        o.net.width = self.width.unwrap_or(o.net.width);
        o.net.validate()?;
        o.frame_ids = self.frame_ids.clone().unwrap_or(o.frame_ids);
        o.png |= self.png;
        o.kitti_default_k |= self.kitti_default_k;
        o.batch_size = self.batch_size.unwrap_or(o.batch_size);
        o.epochs = self.epochs.unwrap_or(o.epochs);
        o.learning_rate = self.learning_rate.unwrap_or(o.learning_rate);
        o.scheduler_step = self.scheduler_step.unwrap_or(o.scheduler_step);
        o.objective.scale_weighting = self.scale_weighting.unwrap_or(o.objective.scale_weighting);
        o.objective.smoothness = self.disparity_smoothness.unwrap_or(o.objective.smoothness);
        o.objective.min_depth = self.min_depth.unwrap_or(o.objective.min_depth);
        o.objective.max_depth = self.max_depth.unwrap_or(o.objective.max_depth);
        o.objective.reprojection.avg_reprojection |= self.avg_reprojection;
        o.objective.reprojection.disable_automasking |= self.disable_automasking;
        o.seed = self.seed.unwrap_or(o.seed);
        self.apply_run_limits(&mut o);
        o.log_every = self.log_every.unwrap_or(o.log_every);
        o.weights_init = self.weights_init.clone();
        o.weights_init_part = self.weights_init_part;
        o.val_samples = self.val_samples.or(o.val_samples);
        Ok(o)
    }

    /// What may change on --resume.
    fn apply_run_limits(&self, o: &mut swindepth::train::TrainOptions) {
        o.epochs = self.epochs.unwrap_or(o.epochs);
        o.steps = self.steps.or(o.steps);
        o.max_minutes = self.max_minutes.or(o.max_minutes);
        o.num_workers = self.num_workers.unwrap_or(o.num_workers);
    }
}

fn train(args: TrainArgs) -> Result<()> {
    use anyhow::Context;
    let (opts, out, resume) = match &args.resume {
        Some(run) => {
            let path = run.join("options.json");
            let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
            let mut o: swindepth::train::TrainOptions =
                serde_json::from_str(&text).with_context(|| format!("{}: not a run's options", path.display()))?;
            // A resumed run stops where it is told to now, not where it was told before.
            o.steps = None;
            o.max_minutes = None;
            args.apply_run_limits(&mut o);
            (o, run.clone(), true)
        }
        None => (args.options()?, args.out.clone().expect("required"), false),
    };
    let summary = swindepth::demo::run_training(opts, &out, resume, args.device, true)?;
    println!(
        "trained to epoch {} step {}{}; weights {}",
        summary.position.epoch,
        summary.position.step,
        if summary.stopped_early { " (stopped early, resumable)" } else { "" },
        out.join("weights.safetensors").display()
    );
    Ok(())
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
        Command::Train(args) => train(*args),
        Command::Demo(args) => demo(args),
        Command::ExportGt(args) => export_gt(args),
        Command::Eval(args) => eval(args),
        Command::EvalPose(args) => eval_pose(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
