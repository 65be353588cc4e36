//! `swindepth import`: official or Monodepth2 PyTorch checkpoints to one of ours, or
//! ImageNet-pretrained encoders (official, torchvision, timm) to a parts checkpoint that
//! starts a training (`train --weights-init`).

use std::path::PathBuf;

use anyhow::{Context, Result, ensure};
use clap::Args;
use swindepth::model::architecture::Architecture;
use swindepth::weights::{self, ImportFormat, ImportOptions, ImportPaths, PretrainedFormat, PretrainedPaths};

/// Checkpoint layouts ([`ImportFormat`], [`PretrainedFormat`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum FormatArg {
    /// dsshim0125/SwinDepth's trained model: `H_Transformer` encoder + DCMNet (+ pose).
    Official,
    /// Monodepth2's trained model: ResNet encoder + U-Net `DepthDecoder` (+ pose).
    Monodepth2,
    /// The official ImageNet encoder (`104checkpoint.pth`, its `encoder` entry).
    OfficialImagenet,
    /// torchvision's ImageNet ResNet-18/50/101 (`resnet18-f37072fd.pth`).
    Torchvision,
    /// timm's ViT-B/16 or DeiT-B (`.safetensors` or `.pth`).
    Timm,
}

#[derive(Args)]
pub struct ImportArgs {
    /// Checkpoint layout.
    #[arg(long, value_enum, default_value = "official")]
    format: FormatArg,
    /// The depth encoder checkpoint (`encoder.pth` with `height` and `width`; or the pretrained
    /// classification checkpoint of the encoder).
    #[arg(long)]
    encoder: Option<PathBuf>,
    /// The depth decoder checkpoint (`depth.pth`; official and monodepth2 formats).
    #[arg(long)]
    depth: Option<PathBuf>,
    /// The pose encoder checkpoint (`pose_encoder.pth`, with --pose; for the pretrained
    /// formats torchvision's ResNet-18, its first filter repeated over both frames and halved).
    #[arg(long)]
    pose_encoder: Option<PathBuf>,
    /// The pose decoder checkpoint (`pose.pth`); needs --pose-encoder.
    #[arg(long)]
    pose: Option<PathBuf>,
    /// The DCMNet was trained without the top-down addition (an ablation; weights cannot tell).
    #[arg(long)]
    no_top_down: bool,
    /// The architecture pretrained weights are for (pretrained formats; `swindepth info`).
    #[arg(long, value_parser = super::architecture_parser())]
    model: Option<Architecture>,
    /// The training input size pretrained weights are prepared for (a ViT's position
    /// embedding is resampled to its patch grid).
    #[arg(long, default_value_t = 192)]
    height: usize,
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Output safetensors file.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: ImportArgs) -> Result<()> {
    let device = burn::tensor::Device::flex();
    let pretrained = match args.format {
        FormatArg::Official | FormatArg::Monodepth2 => None,
        FormatArg::OfficialImagenet => Some(PretrainedFormat::OfficialImagenet),
        FormatArg::Torchvision => Some(PretrainedFormat::Torchvision),
        FormatArg::Timm => Some(PretrainedFormat::Timm),
    };
    if let Some(format) = pretrained {
        ensure!(
            args.depth.is_none() && args.pose.is_none() && !args.no_top_down,
            "--depth, --pose and --no-top-down belong to trained models (--format official or monodepth2); \
             pretrained formats read encoders only"
        );
        let model = args.model.context("pretrained formats need --model (the architecture to train)")?;
        let paths = PretrainedPaths { encoder: args.encoder.as_deref(), pose_encoder: args.pose_encoder.as_deref() };
        let p = weights::import_pretrained(format, model, &paths, args.height, args.width, &device)?;
        weights::save_parts(&args.out, &p.nets, &p.config, &p.parts)?;
        println!("configuration  {}", serde_json::to_string(&p.config)?);
        if args.encoder.is_some() {
            println!("depth encoder  {} parameters", swindepth::model::trainable_params(&p.nets.depth.encoder));
        }
        if let (Some(_), Some(pose)) = (&args.pose_encoder, &p.nets.pose) {
            println!("pose encoder   {} parameters", swindepth::model::trainable_params(&pose.encoder));
        }
        println!(
            "wrote {} (pretrained {}: start a training with --weights-init)",
            args.out.display(),
            p.parts.join(", ")
        );
        return Ok(());
    }
    ensure!(args.model.is_none(), "--model is for pretrained formats; a trained model's files say its architecture");
    let encoder = args.encoder.as_deref().context("--encoder is required")?;
    let depth = args.depth.as_deref().context("--depth is required for a trained model")?;
    let paths = ImportPaths { encoder, depth, pose_encoder: args.pose_encoder.as_deref(), pose: args.pose.as_deref() };
    let format = if args.format == FormatArg::Official { ImportFormat::Official } else { ImportFormat::Monodepth2 };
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
