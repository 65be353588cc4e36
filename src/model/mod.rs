//! The networks: `swin` (SwinDepth's hierarchical Transformer encoder), `dcmnet` (its
//! decoder), and Monodepth2's `resnet` encoders, U-Net `unet` decoder and `pose` decoder.

pub mod dcmnet;
pub mod network;
pub mod norm;
pub mod pose;
pub mod resnet;
pub mod swin;
pub mod unet;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// The number of trainable parameters of `module` (PyTorch's `parameters()`): burn's
/// `num_params` also counts BatchNorm running statistics, which are buffers.
pub fn trainable_params<M: Module>(module: &M) -> usize {
    struct Count {
        path: Vec<String>,
        total: usize,
    }
    impl ModuleVisitor for Count {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if !matches!(self.path.last().map(String::as_str), Some("running_mean" | "running_var")) {
                self.total += param.lazy_shape().num_elements();
            }
        }
    }
    let mut count = Count { path: Vec::new(), total: 0 };
    module.visit(&mut count);
    count.total
}

/// The depth architectures `swindepth info` (and later training) knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Architecture {
    /// Swin-style Transformer encoder + DCMNet (the paper's network).
    Swindepth,
    /// Monodepth2: ResNet-18 encoder + U-Net decoder.
    Monodepth2R18,
    /// Monodepth2 with a ResNet-50 encoder.
    Monodepth2R50,
}

/// Parameter counts (trainable, as PyTorch's `parameters()`) and the configuration of an
/// architecture with its ResNet-18 pose network.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ModelInfo {
    pub model: Architecture,
    pub encoder: usize,
    pub depth_decoder: usize,
    pub depth_total: usize,
    pub pose: usize,
    pub config: serde_json::Value,
}

impl Architecture {
    pub fn info(self, device: &burn::tensor::Device) -> ModelInfo {
        use serde_json::json;
        let (encoder, depth_decoder, config) = match self {
            Architecture::Swindepth => {
                let (e, d) = (swin::SwinConfig::swindepth(), dcmnet::DcmConfig::swindepth());
                (
                    trainable_params(&e.init(device)),
                    trainable_params(&d.init(device)),
                    json!({"encoder": e, "decoder": d}),
                )
            }
            Architecture::Monodepth2R18 | Architecture::Monodepth2R50 => {
                let depth = if self == Architecture::Monodepth2R18 {
                    resnet::ResnetDepth::R18
                } else {
                    resnet::ResnetDepth::R50
                };
                let dec = unet::DepthDecoder::new(&depth.num_ch_enc(), device);
                (
                    trainable_params(&depth.init(1, device)),
                    trainable_params(&dec),
                    json!({"encoder": {"resnet": depth, "num_ch_enc": depth.num_ch_enc()}, "decoder": {"unet": {"num_ch_dec": unet::NUM_CH_DEC}}}),
                )
            }
        };
        let pose = trainable_params(&resnet::ResnetDepth::R18.init(2, device))
            + trainable_params(&pose::PoseDecoder::new(512, device));
        let mut config = config;
        config["pose"] =
            json!({"encoder": {"resnet": resnet::ResnetDepth::R18, "input_images": 2}, "frames": pose::POSE_FRAMES});
        ModelInfo { model: self, encoder, depth_decoder, depth_total: encoder + depth_decoder, pose, config }
    }
}
