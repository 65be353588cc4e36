//! Initialisation as the official code trains from scratch. It never calls the encoder's
//! `init_weights` (which would draw the Linear layers from a truncated normal of std 0.02:
//! that path only runs before loading ImageNet weights), so every layer that no constructor
//! initialises keeps PyTorch's default, which burn's defaults equal:
//!
//! | layer | official (PyTorch) | here |
//! | --- | --- | --- |
//! | `nn.Linear`, plain `nn.Conv2d` (Swin, patch embedding, DCMNet's `last_layer`, U-Net, pose decoder) | `kaiming_uniform_(a=√5)`: U(±1/√fan_in), bias U(±1/√fan_in) | burn's default (the same) |
//! | `relative_position_bias_table` | `trunc_normal_(std=0.02)` (truncated at ±2, i.e. ±100 std) | N(0, 0.02) |
//! | LayerNorm, BatchNorm | weight 1, bias 0 (running mean 0, variance 1) | the same |
//! | mmcv `ConvModule` (DCMNet), torchvision / Monodepth2 ResNet convolutions | `kaiming_normal_(mode='fan_out', nonlinearity='relu')`: N(0, √(2/fan_out)), no bias | [`kaiming_fan_out`] |

//!
//! [`Init::Uniform`] instead keeps burn's (= PyTorch's) default for those convolutions too, an
//! option a preset may choose from measurements.

use burn::nn::Initializer;

/// How the convolutions of ConvModules and ResNets start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Init {
    /// As the official code: [`kaiming_fan_out`].
    #[default]
    Official,
    /// PyTorch's (and burn's) default U(±1/√fan_in) everywhere.
    Uniform,
}

impl Init {
    /// The initializer of a ConvModule or ResNet convolution under this scheme.
    pub fn conv(self) -> Initializer {
        match self {
            Init::Official => kaiming_fan_out(),
            Init::Uniform => burn::nn::conv::Conv2dConfig::new([1, 1], [1, 1]).initializer,
        }
    }
}

/// `kaiming_normal_(mode='fan_out', nonlinearity='relu')`: N(0, √2/√fan_out), fan_out =
/// output channels x kernel area (mmcv's `ConvModule`, torchvision's ResNet).
pub fn kaiming_fan_out() -> Initializer {
    Initializer::KaimingNormal { gain: std::f64::consts::SQRT_2, fan_out_only: true }
}
