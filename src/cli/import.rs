//! `swindepth import`: official or Monodepth2 PyTorch checkpoints to one of ours.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use swindepth::weights::{self, ImportFormat, ImportOptions, ImportPaths};

/// Checkpoint layouts ([`ImportFormat`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum FormatArg {
    /// dsshim0125/SwinDepth: `H_Transformer` encoder + DCMNet.
    Official,
    /// Monodepth2: ResNet encoder + U-Net `DepthDecoder`.
    Monodepth2,
}

#[derive(Args)]
pub struct ImportArgs {
    /// Checkpoint layout.
    #[arg(long, value_enum, default_value = "official")]
    format: FormatArg,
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

pub fn run(args: ImportArgs) -> Result<()> {
    let device = burn::tensor::Device::flex();
    let paths = ImportPaths {
        encoder: &args.encoder,
        depth: &args.depth,
        pose_encoder: args.pose_encoder.as_deref(),
        pose: args.pose.as_deref(),
    };
    let format = match args.format {
        FormatArg::Official => ImportFormat::Official,
        FormatArg::Monodepth2 => ImportFormat::Monodepth2,
    };
    let opts = ImportOptions { no_top_down: args.no_top_down };
    let (config, nets) = weights::import(format, &paths, &opts, &device)?;
    weights::save(&args.out, &nets, &config)?;
    let depth = swindepth::model::trainable_params(&nets.depth);
    println!("configuration  {}", serde_json::to_string(&config)?);
    println!("depth network  {depth} parameters");
    if let Some(pose) = &nets.pose {
        println!("pose network   {} parameters", swindepth::model::trainable_params(pose));
    }
    println!("wrote {}", args.out.display());
    Ok(())
}
