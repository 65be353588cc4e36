//! The command line: one file per subcommand (its arguments, its handler, its printing), and
//! the pieces they share: the `--device` argument, the one progress-bar style, JSON output.
//! The `swindepth` binary runs it, and so does the Python package's `swindepth.main(argv)`;
//! no other library module uses it.

// The flags' doc comments are their `--help` text (clap), not rustdoc: `discrete[:N]` is not
// a link.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::private_intra_doc_links)]

mod bench;
mod demo;
mod eval;
mod eval_pose;
pub mod export;
mod export_gt;
pub mod import;
pub mod info;
mod predict;
mod pretrain;
mod synth;
mod train;

use std::ffi::OsString;
use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use indicatif::ProgressBar;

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
    Synth(synth::SynthArgs),
    /// Print an architecture's parameter counts (trainable parameters, as PyTorch counts
    /// them) and configuration.
    Info(info::InfoArgs),
    /// Convert official SwinDepth (or Monodepth2) PyTorch checkpoints into one safetensors
    /// file with the configuration, inferred from tensor names and shapes, in its metadata.
    Import(import::ImportArgs),
    /// Predict disparity for an image or a folder of images: `<stem>_disp.png` (magma) and
    /// optionally `<stem>_disp.npy` (float32, the image's size).
    Predict(predict::PredictArgs),
    /// Train depth and pose networks self-supervised from monocular video (KITTI raw layout).
    Train(Box<train::TrainArgs>),
    /// Pretrain the Swin encoder on ImageNet-1k classification (ImageFolder layout, Swin's
    /// recipe) and write encoder.safetensors for `train --weights-init`.
    Pretrain(Box<pretrain::PretrainArgs>),
    /// The embedded default job, no downloads: render the synthetic world (cached), train a
    /// small SwinDepth on it self-supervised, evaluate on its test drives against the exact
    /// depth beside a constant-depth baseline, write depth PNGs and the loss plot.
    Demo(demo::DemoArgs),
    /// Export a model for other runtimes: the depth network (and with --pose the pose
    /// network) as ONNX files for ONNX Runtime, TensorRT, onnxruntime-web.
    Export(export::ExportArgs),
    /// Export ground-truth depth for a KITTI test split as Monodepth2's export_gt_depth.py.
    ExportGt(export_gt::ExportGtArgs),
    /// Evaluate disparities (precomputed, or predicted by a model) on a KITTI test split, or a
    /// model on Make3D.
    Eval(eval::EvalArgs),
    /// Evaluate the pose network on a KITTI odometry sequence (ATE over 5-frame snippets).
    EvalPose(eval_pose::EvalPoseArgs),
    /// Time the depth network's forward and the full training step on a device (random
    /// inputs; with the GPU's memory held after the step).
    Bench(bench::BenchArgs),
}

/// Parses the process's command line, runs the command, reports an error (exit code 1; usage
/// errors exit with clap's 2).
pub fn run() -> ExitCode {
    ExitCode::from(run_from(std::env::args_os()))
}

/// Runs the command line `args` (the program name first, as `std::env::args_os` gives it) and
/// returns its exit code: 0, 1 after an error (printed to stderr as `error: ...`), clap's 2 for
/// a usage error. `--help` and `--version` print and return 0. Never exits the process.
pub fn run_from<I, T>(args: I) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            // Help and version go to stdout with code 0, usage errors to stderr with 2.
            let _ = e.print();
            return e.exit_code().clamp(0, 255) as u8;
        }
    };
    // The allocator's policy, then the worker threads (where the command runs); a second
    // call (the Python module set them at import) changes nothing.
    crate::device::keep_freed_memory(!cli.command.trains());
    crate::device::start_threads();
    crate::device::on_a_worker(|| dispatch(cli))
}

impl Command {
    /// Whether the command runs training steps (the allocator's policy differs).
    fn trains(&self) -> bool {
        match self {
            Command::Train(_) | Command::Pretrain(_) | Command::Demo(_) => true,
            Command::Bench(args) => args.trains(),
            _ => false,
        }
    }
}

/// Runs the parsed command, reporting its error. The long ones stop on SIGTERM, SIGINT and
/// SIGHUP ([`stop_on_signals`]) in every phase.
fn dispatch(cli: Cli) -> u8 {
    crate::stop::clear();
    let long = !matches!(cli.command, Command::Info(_));
    if long && let Err(e) = stop_on_signals() {
        eprintln!("error: {e:#}");
        return 1;
    }
    let result = match cli.command {
        Command::Synth(args) => synth::run(args),
        Command::Info(args) => info::run(args),
        Command::Import(args) => import::run(args),
        Command::Predict(args) => predict::run(args),
        Command::Train(args) => train::run(*args),
        Command::Pretrain(args) => pretrain::run(*args),
        Command::Demo(args) => demo::run(args),
        Command::Export(args) => export::run(args),
        Command::ExportGt(args) => export_gt::run(args),
        Command::Eval(args) => eval::run(args),
        Command::EvalPose(args) => eval_pose::run(args),
        Command::Bench(args) => bench::run(args),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e:#}");
            1
        }
    }
}

/// `--device`: the compute backend ([`crate::device::DeviceKind`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DeviceArg {
    /// burn-flex on the CPU, with swindepth's own kernels.
    Flex,
    /// A GPU through burn's wgpu backend (a build with `--features gpu`).
    Wgpu,
    /// A GPU through Vulkan and SPIR-V (a build with `--features vulkan`).
    Vulkan,
}

/// `--device` and `--adapter`, on every command that computes.
#[derive(clap::Args, Clone, Debug)]
pub struct DeviceArgs {
    /// Compute backend.
    #[arg(long, value_enum, default_value = "flex")]
    pub device: DeviceArg,
    /// The GPU adapter for `wgpu`/`vulkan`: default (a discrete GPU first), discrete[:N],
    /// integrated[:N], virtual[:N] or cpu (a software Vulkan device). Default: $SWINDEPTH_ADAPTER.
    #[arg(long)]
    pub adapter: Option<crate::device::Adapter>,
}

impl DeviceArgs {
    pub fn kind(&self) -> crate::device::DeviceKind {
        use crate::device::DeviceKind;
        match self.device {
            DeviceArg::Flex => DeviceKind::Flex,
            DeviceArg::Wgpu => DeviceKind::Wgpu,
            DeviceArg::Vulkan => DeviceKind::Vulkan,
        }
    }

    /// The inference device, opened (an error when the build or the machine lacks it).
    pub fn open(&self) -> Result<burn::tensor::Device> {
        let kind = self.kind();
        let device = kind.open_named(self.adapter)?;
        if kind != crate::device::DeviceKind::Flex {
            eprintln!("device: {}", crate::device::describe(&device));
        }
        Ok(device)
    }
}

/// `--motion`: known camera motion ([`crate::loss::velocity::Motion`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MotionArg {
    /// Self-supervised only (the paper).
    None,
    /// PackNet-SfM's velocity loss on the predicted translations.
    Velocity,
    /// The data set's relative poses replace the pose network.
    Poses,
}

impl MotionArg {
    pub fn motion(self) -> crate::loss::velocity::Motion {
        use crate::loss::velocity::Motion;
        match self {
            MotionArg::None => Motion::None,
            MotionArg::Velocity => Motion::Velocity,
            MotionArg::Poses => Motion::Poses,
        }
    }
}

/// `--supervision` ([`crate::loss::supervision::Supervision`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SupervisionArg {
    /// Self-supervised only (the paper).
    None,
    /// The depth loss on ground truth alone (no pose network; the target frame only).
    Depth,
    /// The self-supervised objective plus the depth loss (semi-supervised).
    Both,
}

impl SupervisionArg {
    pub fn supervision(self) -> crate::loss::supervision::Supervision {
        use crate::loss::supervision::Supervision;
        match self {
            SupervisionArg::None => Supervision::None,
            SupervisionArg::Depth => Supervision::Depth,
            SupervisionArg::Both => Supervision::Both,
        }
    }
}

/// The one progress-bar style: `{what} [=====>    ] pos/len (rate, ETA)`.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} ({per_sec}, ETA {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// The process's stop flag ([`crate::stop`]), which SIGTERM, SIGINT and SIGHUP set to their
/// number instead of killing the process: long work stops within a second (training at the
/// next step, with a checkpoint), as an error naming the signal (exit code 1). A second
/// signal of the same kind ends the process at once (exit code 128 + the signal). The
/// handlers are installed once per process; each command starts with the flag cleared.
pub fn stop_on_signals() -> Result<std::sync::Arc<std::sync::atomic::AtomicUsize>> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    static INSTALLED: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    let installed = INSTALLED.get_or_init(|| {
        let stop = crate::stop::flag();
        for sig in [SIGTERM, SIGINT, SIGHUP] {
            let again = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            // The order matters: the shutdown check sees the flag set by the first signal.
            signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, again.clone())
                .map_err(|e| e.to_string())?;
            signal_hook::flag::register(sig, again).map_err(|e| e.to_string())?;
            signal_hook::flag::register_usize(sig, stop.clone(), sig as usize).map_err(|e| e.to_string())?;
        }
        Ok(())
    });
    installed.clone().map_err(|e| anyhow::anyhow!("cannot handle stop signals: {e}"))?;
    Ok(crate::stop::flag())
}

/// Writes `value` as pretty JSON to `path` (atomically).
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    crate::io::write_bytes_atomic(path, serde_json::to_string_pretty(value)?.as_bytes())
}

/// `--model NAME`: one of the named architectures ([`Architecture::name`]), listed in `--help`.
pub fn architecture_parser() -> impl clap::builder::TypedValueParser<Value = crate::model::architecture::Architecture> {
    use crate::model::architecture::Architecture;
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(Architecture::ALL.map(Architecture::name))
        .map(|name: String| Architecture::from_name(&name).expect("a listed name"))
}
