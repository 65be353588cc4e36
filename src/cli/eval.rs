//! `swindepth eval`: KITTI depth evaluation of precomputed disparities or of a model
//! (Monodepth2's `evaluate_depth.py`), or of a model on Make3D.

use std::path::{Path, PathBuf};

use crate::eval::kitti::{self, EvalOptions, Protocol};
use crate::eval::{kitti_gt, make3d};
use crate::map::Map;
use crate::predict::Predictor;
use anyhow::{Context, Result};
use clap::Args;

/// A KITTI ground-truth protocol ([`Protocol`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ProtocolArg {
    /// Eigen split: projected raw LiDAR, `1e-3 < gt < 80` and the Garg crop.
    Eigen,
    /// Improved ground truth (`proj_depth/groundtruth`): `gt > 0`, no crop.
    EigenBenchmark,
}

impl ProtocolArg {
    pub fn protocol(self) -> Protocol {
        match self {
            ProtocolArg::Eigen => Protocol::Eigen,
            ProtocolArg::EigenBenchmark => Protocol::EigenBenchmark,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum EvalSplit {
    Eigen,
    EigenBenchmark,
    Make3d,
    /// The KITTI depth prediction benchmark's test images: no ground truth, the submission
    /// PNGs written to --out (Monodepth2's `--eval_split benchmark`).
    Benchmark,
}

#[derive(Args)]
pub struct EvalArgs {
    /// eigen / eigen-benchmark (KITTI), make3d (Test134 with --data-path and --weights), or
    /// benchmark (the KITTI benchmark's test images: submission PNGs to --out).
    #[arg(long, value_enum)]
    split: EvalSplit,
    /// Ground truth from `swindepth export-gt` (or Monodepth2's gt_depths.npz).
    #[arg(long, required_unless_present_any = ["weights", "out"])]
    gt: Option<PathBuf>,
    /// Precomputed disparities: float32 (N, h, w) .npy in split order.
    #[arg(long, conflicts_with = "weights")]
    disps: Option<PathBuf>,
    /// Predict with this checkpoint instead (needs --data-path and a split list); a run
    /// folder scores every epoch's weights (weights_<epoch>.safetensors) and prints a table.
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
    /// Only predict and save the disparities (--save-disps), no ground truth or scores
    /// (Monodepth2's --no_eval, e.g. for the benchmark split).
    #[arg(long, requires_all = ["save_disps", "weights"])]
    no_eval: bool,
    /// Evaluate without per-image median scaling.
    #[arg(long)]
    no_median_scaling: bool,
    /// Multiply predicted depths by this first.
    #[arg(long, default_value_t = 1.0)]
    pred_depth_scale: f32,
    /// Also write the metrics as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Score Eigen-split disparities (--disps, 697 of them) on the improved ground truth
    /// (--split eigen-benchmark): each benchmark line takes its Eigen line's disparity
    /// (Monodepth2's --eval_eigen_to_benchmark); the Eigen list is this file, else
    /// DIR/eigen/test_files.txt of --splits-dir.
    #[arg(long, requires = "disps")]
    eigen_to_benchmark: bool,
    /// The Eigen split's frame list for --eigen-to-benchmark.
    #[arg(long, requires = "eigen_to_benchmark")]
    eigen_split_file: Option<PathBuf>,
    /// Monodepth2's post-processing (`--post_process`): each disparity blended with that of
    /// the mirrored image (with --weights).
    #[arg(long, requires = "weights")]
    post_process: bool,
    /// --split benchmark: the new folder the submission PNGs go to (0000000000.png, ... in
    /// split order; depth = --pred-depth-scale / disparity, x256, 16-bit; Monodepth2's
    /// models need --pred-depth-scale 5.4, its STEREO_SCALE_FACTOR).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Make3D: skip (and count) unreadable ground-truth files instead of stopping.
    #[arg(long)]
    skip_bad: bool,
    #[command(flatten)]
    device: super::DeviceArgs,
}

/// The output-onto-input rule ([`crate::io::check_outputs_apart`]): `--json` and
/// `--save-disps` against every file and folder given to read.
fn check_outputs(args: &EvalArgs, protocol: Option<Protocol>) -> Result<()> {
    use crate::io::Input;
    let list = match protocol {
        Some(p) if args.split_file.is_some() || args.splits_dir.is_some() => {
            Some(p.split_list(args.split_file.as_deref(), args.splits_dir.as_deref())?)
        }
        _ => args.split_file.clone(),
    };
    let inputs: Vec<Input> = [
        Input::given("--gt", &args.gt),
        Input::given("--disps", &args.disps),
        Input::given("--weights", &args.weights),
        Input::given("--data-path", &args.data_path),
        Input::given(if args.split_file.is_some() { "--split-file" } else { "--splits-dir" }, &list),
        Input::given("--eigen-split-file", &args.eigen_split_file),
    ]
    .into_iter()
    .flatten()
    .collect();
    let outputs: Vec<Input> = [Input::given("--save-disps", &args.save_disps), Input::given("--json", &args.json)]
        .into_iter()
        .flatten()
        .collect();
    crate::io::check_outputs_apart(&outputs, &inputs)
}

fn run_make3d(args: &EvalArgs) -> Result<()> {
    check_outputs(args, None)?;
    let root = args.data_path.as_ref().context("--split make3d needs --data-path (the Make3D folder)")?;
    let weights = args.weights.as_ref().context("--split make3d needs --weights")?;
    let list = args.split_file.as_ref().context("--split make3d needs --split-file (Test134 names)")?;
    let names = make3d::read_names(list)?;
    let mut predictor = Predictor::load(weights, &args.device.open()?)?;
    predictor.post_process = args.post_process;
    let pb = super::bar(names.len() as u64, "make3d");
    let on_skip = |e: &anyhow::Error| pb.suspend(|| eprintln!("skipping: {e:#}"));
    let report = make3d::evaluate_make3d(&predictor, root, &names, args.skip_bad, &on_skip, &|| pb.inc(1))?;
    pb.finish_and_clear();
    let m = &report.metrics;
    println!("Make3D: {} images evaluated, {} skipped", report.images, report.skipped);
    println!("  abs_rel |   sq_rel |     rmse | rmse_log10");
    println!("& {:8.3} & {:8.3} & {:8.3} & {:8.3}  \\\\", m.abs_rel, m.sq_rel, m.rmse, m.rmse_log10);
    if let Some(path) = &args.json {
        super::write_json(path, &report)?;
    }
    Ok(())
}

/// Disparities predicted by `weights` on the split's `lines`.
fn predict_lines(args: &EvalArgs, weights: &Path, lines: &[crate::data::kitti::SplitLine]) -> Result<Vec<Map>> {
    let data = args.data_path.as_ref().context("--weights needs --data-path")?;
    let mut predictor = Predictor::load(weights, &args.device.open()?)?;
    predictor.post_process = args.post_process;
    let pb = super::bar(lines.len() as u64, "predicting");
    let disps = kitti::predict_split(&predictor, data, lines, if args.png { "png" } else { "jpg" }, &|| pb.inc(1))?;
    pb.finish_and_clear();
    Ok(disps)
}

/// The split's frame list (`--split-file`, or the protocol's in `--splits-dir`).
fn split_lines(args: &EvalArgs, protocol: Protocol) -> Result<Vec<crate::data::kitti::SplitLine>> {
    crate::data::kitti::read_split(&protocol.split_list(args.split_file.as_deref(), args.splits_dir.as_deref())?)
}

/// The split's lines and its ground truth (`--gt`, or computed from `--data-path`).
fn split_and_gt(args: &EvalArgs, protocol: Protocol) -> Result<(Vec<crate::data::kitti::SplitLine>, Vec<Map>)> {
    let data = args.data_path.as_ref().context("--weights needs --data-path")?;
    let lines = split_lines(args, protocol)?;
    let gts = match &args.gt {
        Some(gt) => kitti_gt::read_gt_npz(gt)?,
        None => {
            let pb = super::bar(lines.len() as u64, "ground truth");
            let g = kitti_gt::ground_truths(data, &lines, protocol, &|| pb.inc(1))?;
            pb.finish_and_clear();
            g
        }
    };
    Ok((lines, gts))
}

/// `--eigen-to-benchmark`: the Eigen split's disparities picked for the benchmark split's
/// lines.
fn eigen_to_benchmark(args: &EvalArgs, protocol: Protocol, disps: Vec<Map>) -> Result<Vec<Map>> {
    anyhow::ensure!(
        protocol == Protocol::EigenBenchmark,
        "--eigen-to-benchmark scores Eigen-split disparities on the improved ground truth: give --split eigen-benchmark"
    );
    let eigen_list = match (&args.eigen_split_file, &args.splits_dir) {
        (Some(f), _) => f.clone(),
        (None, Some(d)) => d.join("eigen").join("test_files.txt"),
        (None, None) => anyhow::bail!("--eigen-to-benchmark needs the Eigen list: --eigen-split-file or --splits-dir"),
    };
    let eigen = crate::data::kitti::read_split(&eigen_list)?;
    anyhow::ensure!(
        disps.len() == eigen.len(),
        "{}: {} disparities, but the Eigen split {} has {} lines",
        args.disps.as_ref().map_or(String::new(), |d| d.display().to_string()),
        disps.len(),
        eigen_list.display(),
        eigen.len()
    );
    let ids = kitti::eigen_to_benchmark_ids(&eigen, &split_lines(args, protocol)?)
        .with_context(|| format!("the benchmark split against {}", eigen_list.display()))?;
    Ok(ids.into_iter().map(|i| disps[i].clone()).collect())
}

/// One epoch's scores (`eval --weights RUN`).
#[derive(serde::Serialize)]
struct EpochScore {
    epoch: usize,
    weights: PathBuf,
    metrics: crate::eval::metrics::DepthMetrics,
}

/// Every epoch's weights of the run folder `run` scored on the split: a table, best
/// abs_rel marked, and with `--json` the list.
fn run_epochs(args: &EvalArgs, run: &Path, opts: EvalOptions) -> Result<()> {
    anyhow::ensure!(
        args.save_disps.is_none(),
        "--save-disps takes one checkpoint, not the run folder {}",
        run.display()
    );
    let epochs = crate::train::RunDir(run.to_path_buf()).epoch_weights_list()?;
    anyhow::ensure!(
        !epochs.is_empty(),
        "{}: a folder, but no weights_<epoch>.safetensors in it (give a checkpoint file, or a run folder of a run that \
         finished an epoch)",
        run.display()
    );
    let (lines, gts) = split_and_gt(args, opts.protocol)?;
    let mut scores = Vec::with_capacity(epochs.len());
    for (epoch, weights) in epochs {
        let disps = predict_lines(args, &weights, &lines)?;
        let report = kitti::evaluate(&gts, &disps, opts).with_context(|| format!("{}", weights.display()))?;
        scores.push(EpochScore { epoch, weights, metrics: report.metrics });
    }
    let best = scores.iter().min_by(|a, b| a.metrics.abs_rel.total_cmp(&b.metrics.abs_rel)).map(|s| s.epoch);
    let names: Vec<String> =
        scores.iter().map(|s| format!("epoch {}{}", s.epoch, if Some(s.epoch) == best { " *" } else { "" })).collect();
    let rows: Vec<(&str, &crate::eval::metrics::DepthMetrics)> =
        names.iter().map(String::as_str).zip(scores.iter().map(|s| &s.metrics)).collect();
    println!("{}", crate::eval::metrics::DepthMetrics::labelled_table(&rows));
    println!("* the lowest abs_rel");
    if let Some(path) = &args.json {
        super::write_json(path, &scores)?;
    }
    Ok(())
}

/// `--split benchmark`: the submission PNGs of predicted (`--weights`) or given (`--disps`)
/// disparities.
fn run_benchmark(args: &EvalArgs) -> Result<()> {
    use crate::io::Input;
    let out = args.out.as_ref().context("--split benchmark writes the submission PNGs: give --out FOLDER")?;
    anyhow::ensure!(
        args.gt.is_none(),
        "--split benchmark has no ground truth (the benchmark's server scores it): drop --gt"
    );
    let list = match (&args.split_file, &args.splits_dir) {
        (Some(f), _) => Some(f.clone()),
        (None, Some(d)) => Some(d.join("benchmark").join("test_files.txt")),
        (None, None) => None,
    };
    let inputs: Vec<Input> = [
        Input::given("--disps", &args.disps),
        Input::given("--weights", &args.weights),
        Input::given("--data-path", &args.data_path),
        Input::given(if args.split_file.is_some() { "--split-file" } else { "--splits-dir" }, &list),
    ]
    .into_iter()
    .flatten()
    .collect();
    let outputs: Vec<Input> =
        [Some(Input { option: "--out", path: out }), Input::given("--save-disps", &args.save_disps)]
            .into_iter()
            .flatten()
            .collect();
    crate::io::check_outputs_apart(&outputs, &inputs)?;
    // Before the predictions, which take minutes.
    kitti::check_submission_folder(out)?;
    let disps = match (&args.weights, &args.disps) {
        (Some(weights), _) => {
            let data = args.data_path.as_ref().context("--weights needs --data-path (the benchmark's test images)")?;
            let list = list.context("give --split-file or --splits-dir (DIR/benchmark/test_files.txt)")?;
            let lines = crate::data::kitti::read_benchmark_split(&list)?;
            let mut predictor = Predictor::load(weights, &args.device.open()?)?;
            predictor.post_process = args.post_process;
            let pb = super::bar(lines.len() as u64, "predicting");
            let disps = kitti::predict_benchmark(&predictor, data, &lines, &|| pb.inc(1))?;
            pb.finish_and_clear();
            if let Some(path) = &args.save_disps {
                kitti::write_disps_npy(path, &disps)?;
            }
            disps
        }
        (None, Some(d)) => kitti::read_disps_npy(d)?,
        (None, None) => anyhow::bail!("give --weights (with --data-path) or --disps"),
    };
    let pb = super::bar(disps.len() as u64, "writing");
    kitti::write_benchmark_pngs(out, &disps, args.pred_depth_scale, &|| pb.inc(1))?;
    pb.finish_and_clear();
    println!(
        "wrote {} submission PNGs ({}x{}, depth = {} / disparity, x256) to {} (no ground truth: not evaluated)",
        disps.len(),
        kitti::BENCHMARK_SIZE.1,
        kitti::BENCHMARK_SIZE.0,
        args.pred_depth_scale,
        out.display()
    );
    Ok(())
}

pub fn run(args: EvalArgs) -> Result<()> {
    if args.out.is_some() && args.split != EvalSplit::Benchmark {
        anyhow::bail!("--out is the submission folder of --split benchmark; the other splits print their scores");
    }
    let protocol = match args.split {
        EvalSplit::Make3d => return run_make3d(&args),
        EvalSplit::Benchmark => return run_benchmark(&args),
        EvalSplit::Eigen => Protocol::Eigen,
        EvalSplit::EigenBenchmark => Protocol::EigenBenchmark,
    };
    check_outputs(&args, Some(protocol))?;
    let opts =
        EvalOptions { protocol, median_scaling: !args.no_median_scaling, pred_depth_scale: args.pred_depth_scale };
    if let Some(run) = args.weights.as_ref().filter(|w| w.is_dir()) {
        return run_epochs(&args, run, opts);
    }
    if args.no_eval {
        let lines = split_lines(&args, protocol)?;
        let (weights, out) = (args.weights.as_ref().expect("clap: --weights"), args.save_disps.as_ref().expect("clap"));
        let disps = predict_lines(&args, weights, &lines)?;
        kitti::write_disps_npy(out, &disps)?;
        println!("wrote {} disparities to {} (not evaluated: --no-eval)", disps.len(), out.display());
        return Ok(());
    }
    let (disps, gts) = match &args.weights {
        Some(weights) => {
            let (lines, gts) = split_and_gt(&args, protocol)?;
            let disps = predict_lines(&args, weights, &lines)?;
            if let Some(out) = &args.save_disps {
                kitti::write_disps_npy(out, &disps)?;
            }
            (disps, gts)
        }
        None => {
            let disps = kitti::read_disps_npy(args.disps.as_ref().context("give --disps or --weights")?)?;
            let disps = if args.eigen_to_benchmark { eigen_to_benchmark(&args, protocol, disps)? } else { disps };
            (disps, kitti_gt::read_gt_npz(args.gt.as_ref().context("give --gt")?)?)
        }
    };
    let report = kitti::evaluate(&gts, &disps, opts)?;
    if !args.no_median_scaling {
        println!(" Scaling ratios | med: {:0.3} | std: {:0.3}", report.ratio_median, report.ratio_std);
    }
    println!("{}", report.metrics.table());
    if let Some(path) = &args.json {
        super::write_json(path, &report.metrics)?;
    }
    Ok(())
}
