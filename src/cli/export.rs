//! `swindepth export`: a checkpoint's depth network (and with `--pose` its pose network) as
//! ONNX files ([`crate::onnx`]).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::{Args, ValueEnum};

use crate::model::architecture::Architecture;
use crate::onnx::{ExportOptions, Exported, Scales, Source};

#[derive(Clone, Copy, ValueEnum)]
pub enum FormatArg {
    /// ONNX, opset 17.
    Onnx,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ScalesArg {
    /// disp_0 .. disp_3.
    All,
    /// disp_0 alone.
    #[value(name = "0")]
    Finest,
}

#[derive(Args)]
pub struct ExportArgs {
    /// The checkpoint (ours, or imported with `swindepth import`).
    #[arg(long, required_unless_present = "model", conflicts_with = "model")]
    pub weights: Option<PathBuf>,
    /// Instead of --weights: a freshly initialised network of this architecture (to try a
    /// runtime or time it before training).
    #[arg(long, value_parser = super::architecture_parser())]
    pub model: Option<Architecture>,
    /// The input height of a --model network (a multiple of 32).
    #[arg(long, default_value_t = 192, requires = "model")]
    pub height: usize,
    /// The input width of a --model network (a multiple of 32).
    #[arg(long, default_value_t = 640, requires = "model")]
    pub width: usize,
    #[arg(long, value_enum, default_value = "onnx")]
    pub format: FormatArg,
    /// The depth model's file (.onnx); the pose model goes beside it (model.onnx: model_pose.onnx).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the pose network (two frames in; axisangle, translation and transform out).
    #[arg(long)]
    pub pose: bool,
    /// The disparity scales the depth model outputs: all four, or 0 alone.
    #[arg(long, value_enum, default_value = "all")]
    pub scales: ScalesArg,
    /// Replace existing output files.
    #[arg(long)]
    pub overwrite: bool,
}

/// The export `args` ask for (the command line's and `swindepth.export_onnx`'s).
pub fn export(args: &ExportArgs) -> Result<Exported> {
    let FormatArg::Onnx = args.format;
    let opts = ExportOptions {
        pose: args.pose,
        scales: match args.scales {
            ScalesArg::All => Scales::All,
            ScalesArg::Finest => Scales::Finest,
        },
        overwrite: args.overwrite,
    };
    match (&args.weights, args.model) {
        (Some(w), _) => crate::onnx::export(Source::Weights(w), &args.out, &opts),
        (None, Some(m)) => {
            let config = crate::onnx::fresh_config(m, args.height, args.width, args.pose)?;
            crate::onnx::export(Source::Fresh(config), &args.out, &opts)
        }
        (None, None) => anyhow::bail!("give the checkpoint to export (--weights) or an architecture (--model)"),
    }
}

pub fn run(args: ExportArgs) -> Result<()> {
    let start = Instant::now();
    let exported = export(&args)?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} ({}, {}x{}, opset {}, {} nodes, {}) in {secs:.1} s",
        exported.depth.display(),
        exported.architecture,
        exported.height,
        exported.width,
        exported.opset,
        exported.nodes,
        crate::io::human_bytes(exported.depth_bytes as u128)
    );
    if let (Some(p), Some(b)) = (&exported.pose, exported.pose_bytes) {
        println!("wrote {} (the pose network, {})", p.display(), crate::io::human_bytes(b as u128));
    }
    Ok(())
}
