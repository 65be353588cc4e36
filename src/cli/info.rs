//! `swindepth info`: parameter counts and configuration of an architecture.

use anyhow::Result;
use clap::Args;
use serde_json::json;
use swindepth::model::dcmnet::DcmConfig;
use swindepth::model::pose::{POSE_FRAMES, PoseDecoder};
use swindepth::model::resnet::ResnetLayers;
use swindepth::model::swin::SwinConfig;
use swindepth::model::trainable_params;
use swindepth::model::unet::{NUM_CH_DEC, UnetDecoder};

/// The depth architectures `info` reports on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
enum Architecture {
    /// Swin-style Transformer encoder + DCMNet (the paper's network).
    Swindepth,
    /// Monodepth2: ResNet-18 encoder + U-Net decoder.
    Monodepth2R18,
    /// Monodepth2 with a ResNet-50 encoder.
    Monodepth2R50,
}

#[derive(Args)]
pub struct InfoArgs {
    /// The depth architecture (each comes with Monodepth2's ResNet-18 pose network).
    #[arg(long, value_enum, default_value = "swindepth")]
    model: Architecture,
    /// Print one JSON object (keys encoder, depth_decoder, depth_total, pose, config).
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    device: super::DeviceArgs,
}

/// Trainable parameter counts (as PyTorch's `parameters()`) and the configuration of an
/// architecture with its ResNet-18 pose network.
#[derive(serde::Serialize)]
struct ModelInfo {
    model: Architecture,
    encoder: usize,
    depth_decoder: usize,
    depth_total: usize,
    pose: usize,
    config: serde_json::Value,
}

fn model_info(model: Architecture, device: &burn::tensor::Device) -> ModelInfo {
    let (encoder, depth_decoder, mut config) = match model {
        Architecture::Swindepth => {
            let (e, d) = (SwinConfig::swindepth(), DcmConfig::swindepth());
            (trainable_params(&e.init(device)), trainable_params(&d.init(device)), json!({"encoder": e, "decoder": d}))
        }
        Architecture::Monodepth2R18 | Architecture::Monodepth2R50 => {
            let layers = if model == Architecture::Monodepth2R18 { ResnetLayers::R18 } else { ResnetLayers::R50 };
            let dec = UnetDecoder::new(&layers.num_ch_enc(), device);
            (
                trainable_params(&layers.init(1, device)),
                trainable_params(&dec),
                json!({"encoder": {"resnet": layers, "num_ch_enc": layers.num_ch_enc()},
                    "decoder": {"unet": {"num_ch_dec": NUM_CH_DEC}}}),
            )
        }
    };
    let pose = trainable_params(&ResnetLayers::R18.init(2, device)) + trainable_params(&PoseDecoder::new(512, device));
    config["pose"] = json!({"encoder": {"resnet": ResnetLayers::R18, "input_images": 2}, "frames": POSE_FRAMES});
    ModelInfo { model, encoder, depth_decoder, depth_total: encoder + depth_decoder, pose, config }
}

pub fn run(args: InfoArgs) -> Result<()> {
    let info = model_info(args.model, &args.device.open()?);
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
