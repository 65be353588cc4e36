//! `swindepth import`: official or Monodepth2 PyTorch checkpoints to one of ours, or
//! ImageNet-pretrained encoders (official, torchvision, timm) to a parts checkpoint that
//! starts a training (`train --weights-init`).

use std::path::PathBuf;

use crate::model::architecture::Architecture;
use crate::weights::{self, ImportFormat, ImportOptions, ImportPaths, PretrainedFormat, PretrainedPaths};
use anyhow::{Context, Result, ensure};
use clap::Args;

/// Checkpoint layouts ([`ImportFormat`], [`PretrainedFormat`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FormatArg {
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

/// What to import (the command's flags; the Python package's `import_checkpoint` fills them
/// in by name).
#[derive(Args, Clone, Debug)]
pub struct ImportArgs {
    /// Checkpoint layout.
    #[arg(long, value_enum, default_value = "official")]
    pub format: FormatArg,
    /// The depth encoder checkpoint (`encoder.pth` with `height` and `width`; or the pretrained
    /// classification checkpoint of the encoder).
    #[arg(long)]
    pub encoder: Option<PathBuf>,
    /// The depth decoder checkpoint (`depth.pth`; official and monodepth2 formats).
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// The pose encoder checkpoint (`pose_encoder.pth`, with --pose; for the pretrained
    /// formats torchvision's ResNet-18, its first filter repeated over both frames and halved).
    #[arg(long)]
    pub pose_encoder: Option<PathBuf>,
    /// The pose decoder checkpoint (`pose.pth`); needs --pose-encoder.
    #[arg(long)]
    pub pose: Option<PathBuf>,
    /// The DCMNet was trained without the top-down addition (an ablation; weights cannot tell).
    #[arg(long)]
    pub no_top_down: bool,
    /// The architecture pretrained weights are for (pretrained formats; `swindepth info`).
    #[arg(long, value_parser = super::architecture_parser())]
    pub model: Option<Architecture>,
    /// The training input size pretrained weights are prepared for (a ViT's position
    /// embedding is resampled to its patch grid).
    #[arg(long, default_value_t = 192)]
    pub height: usize,
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Output safetensors file.
    #[arg(long)]
    pub out: PathBuf,
}

impl FormatArg {
    /// The format called `name` on the command line (`official`, `monodepth2`,
    /// `official-imagenet`, `torchvision`, `timm`).
    pub fn from_name(name: &str) -> Result<Self> {
        <Self as clap::ValueEnum>::from_str(name, false).map_err(|_| {
            let names: Vec<String> = <Self as clap::ValueEnum>::value_variants()
                .iter()
                .filter_map(|v| clap::ValueEnum::to_possible_value(v).map(|p| p.get_name().to_string()))
                .collect();
            anyhow::anyhow!("unknown checkpoint format {name:?}; one of {}", names.join(", "))
        })
    }
}

/// What an import wrote: the configuration, the trainable parameter counts, the pretrained
/// parts (pretrained formats only).
#[derive(Clone, Debug, serde::Serialize)]
pub struct ImportSummary {
    /// The checkpoint written.
    pub out: PathBuf,
    /// Its network configuration.
    pub config: crate::model::network::NetConfig,
    /// Trainable parameters of the depth network (trained formats) or its encoder (pretrained).
    pub depth_params: Option<usize>,
    /// Trainable parameters of the pose network (or its encoder, pretrained formats).
    pub pose_params: Option<usize>,
    /// The prefixes a parts checkpoint holds (`depth.encoder.`, `pose.encoder.`); `None` for a
    /// whole model.
    pub parts: Option<Vec<String>>,
}

/// Imports as `swindepth import` does, writing `args.out`.
pub fn import(args: &ImportArgs) -> Result<ImportSummary> {
    {
        use crate::io::Input;
        let inputs: Vec<Input> = [
            Input::given("--encoder", &args.encoder),
            Input::given("--depth", &args.depth),
            Input::given("--pose-encoder", &args.pose_encoder),
            Input::given("--pose", &args.pose),
        ]
        .into_iter()
        .flatten()
        .collect();
        crate::io::check_outputs_apart(&[Input { option: "--out", path: &args.out }], &inputs)?;
    }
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
        let depth_params = args.encoder.is_some().then(|| crate::model::trainable_params(&p.nets.depth.encoder));
        let pose_params = match (&args.pose_encoder, &p.nets.pose) {
            (Some(_), Some(pose)) => Some(crate::model::trainable_params(&pose.encoder)),
            _ => None,
        };
        let parts = Some(p.parts.iter().map(|s| s.to_string()).collect());
        return Ok(ImportSummary { out: args.out.clone(), config: p.config, depth_params, pose_params, parts });
    }
    ensure!(args.model.is_none(), "--model is for pretrained formats; a trained model's files say its architecture");
    let encoder = args.encoder.as_deref().context("--encoder is required")?;
    let depth = args.depth.as_deref().context("--depth is required for a trained model")?;
    let paths = ImportPaths { encoder, depth, pose_encoder: args.pose_encoder.as_deref(), pose: args.pose.as_deref() };
    let format = if args.format == FormatArg::Official { ImportFormat::Official } else { ImportFormat::Monodepth2 };
    let opts = ImportOptions { no_top_down: args.no_top_down };
    let (config, nets) = weights::import(format, &paths, &opts, &device)?;
    weights::save(&args.out, &nets, &config)?;
    let depth_params = Some(crate::model::trainable_params(&nets.depth));
    let pose_params = nets.pose.as_ref().map(crate::model::trainable_params);
    Ok(ImportSummary { out: args.out.clone(), config, depth_params, pose_params, parts: None })
}

pub fn run(args: ImportArgs) -> Result<()> {
    let s = import(&args)?;
    println!("configuration  {}", serde_json::to_string(&s.config)?);
    match &s.parts {
        Some(parts) => {
            if let Some(n) = s.depth_params {
                println!("depth encoder  {n} parameters");
            }
            if let Some(n) = s.pose_params {
                println!("pose encoder   {n} parameters");
            }
            println!(
                "wrote {} (pretrained {}: start a training with --weights-init)",
                s.out.display(),
                parts.join(", ")
            );
        }
        None => {
            println!("depth network  {} parameters", s.depth_params.unwrap_or(0));
            if let Some(n) = s.pose_params {
                println!("pose network   {n} parameters");
            }
            println!("wrote {}", s.out.display());
        }
    }
    Ok(())
}
