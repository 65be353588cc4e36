//! The named depth architectures: every row of the paper's ablation tables (a) (encoders,
//! each with the U-Net decoder) and (b) (DCMNet's parts), with the parameter count the paper
//! gives, for `info`, `train --model` and `import --model`.

use super::dcmnet::DcmConfig;
use super::network::{DecoderConfig, EncoderConfig, NetConfig};
use super::resnet::ResnetLayers;
use super::swin::SwinConfig;
use super::vit::VitConfig;

/// A named depth architecture (each with Monodepth2's ResNet-18 pose network).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Architecture {
    /// Monodepth2: ResNet-18 + U-Net (table (a), first row).
    Monodepth2R18,
    /// Monodepth2 with ResNet-34 (its `--num_layers 34`; not in the paper's table).
    Monodepth2R34,
    /// Monodepth2 with ResNet-50 (not in the paper's table).
    Monodepth2R50,
    /// Monodepth2 with ResNet-152 (its `--num_layers 152`; not in the paper's table).
    Monodepth2R152,
    /// ResNet-101 with dilated layers 3 and 4 (DeepLabv3's output stride 8) + U-Net.
    Resnet101DilatedUnet,
    /// ViT-B/16 + U-Net without skip connections.
    VitB16Unet,
    /// DeiT-B + U-Net without skip connections.
    DeitBUnet,
    /// SwinDepth's encoder + U-Net.
    SwinUnet,
    /// SwinDepth: the Swin-style encoder + DCMNet.
    Swindepth,
    /// DCMNet without the pyramid pooling module (a 1x1 lateral instead).
    SwindepthNoPpm,
    /// DCMNet without the top-down cascade addition.
    SwindepthNoTa,
    /// DCMNet without the dense concatenation.
    SwindepthNoDc,
}

impl Architecture {
    pub const ALL: [Architecture; 12] = [
        Architecture::Monodepth2R18,
        Architecture::Monodepth2R34,
        Architecture::Monodepth2R50,
        Architecture::Monodepth2R152,
        Architecture::Resnet101DilatedUnet,
        Architecture::VitB16Unet,
        Architecture::DeitBUnet,
        Architecture::SwinUnet,
        Architecture::Swindepth,
        Architecture::SwindepthNoPpm,
        Architecture::SwindepthNoTa,
        Architecture::SwindepthNoDc,
    ];

    /// The name on the command line (`swindepth-no-ppm`).
    pub fn name(self) -> &'static str {
        match self {
            Architecture::Monodepth2R18 => "monodepth2-r18",
            Architecture::Monodepth2R34 => "monodepth2-r34",
            Architecture::Monodepth2R50 => "monodepth2-r50",
            Architecture::Monodepth2R152 => "monodepth2-r152",
            Architecture::Resnet101DilatedUnet => "resnet101-dilated-unet",
            Architecture::VitB16Unet => "vit-b16-unet",
            Architecture::DeitBUnet => "deit-b-unet",
            Architecture::SwinUnet => "swin-unet",
            Architecture::Swindepth => "swindepth",
            Architecture::SwindepthNoPpm => "swindepth-no-ppm",
            Architecture::SwindepthNoTa => "swindepth-no-ta",
            Architecture::SwindepthNoDc => "swindepth-no-dc",
        }
    }

    /// The architecture called `name` ([`Self::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }

    /// [`Self::from_name`], or an error listing the names.
    pub fn parse(name: &str) -> anyhow::Result<Self> {
        Self::from_name(name).ok_or_else(|| {
            let names: Vec<&str> = Self::ALL.iter().map(|a| a.name()).collect();
            anyhow::anyhow!("unknown architecture {name:?}; one of {}", names.join(", "))
        })
    }

    /// The paper's row: the table, its label there and its parameter count in millions.
    pub fn paper_row(self) -> Option<(&'static str, &'static str, f64)> {
        Some(match self {
            Architecture::Monodepth2R18 => ("a", "ResNet-18 + U-Net", 14.8),
            Architecture::Monodepth2R34 | Architecture::Monodepth2R50 | Architecture::Monodepth2R152 => return None,
            Architecture::Resnet101DilatedUnet => ("a", "ResNet-101 dilated + U-Net", 51.6),
            Architecture::VitB16Unet => ("a", "ViT-B/16 + U-Net", 88.9),
            Architecture::DeitBUnet => ("a", "DeiT-B + U-Net", 88.9),
            Architecture::SwinUnet => ("a", "Swin + U-Net", 23.0),
            Architecture::Swindepth => ("b", "DCMNet (full)", 25.2),
            Architecture::SwindepthNoPpm => ("b", "DCMNet w/o PPM", 23.9),
            Architecture::SwindepthNoTa => ("b", "DCMNet w/o TA", 25.2),
            Architecture::SwindepthNoDc => ("b", "DCMNet w/o DC", 24.3),
        })
    }

    /// Where our count differs from the paper's by more than its rounding, why.
    pub fn difference(self) -> Option<&'static str> {
        match self {
            Architecture::Monodepth2R18 => Some(
                "the paper counts ResNet-18's unused 1000-way classifier (513,000 parameters); \
                 Monodepth2's encoder, and ours, drop it",
            ),
            Architecture::Resnet101DilatedUnet => Some(
                "the paper's decoder for ResNet-101 is not published; ours is Monodepth2's U-Net on \
                 num_ch_enc 64..2048 (classifier dropped): 0.09 M fewer",
            ),
            Architecture::VitB16Unet | Architecture::DeitBUnet => Some(
                "ours holds the position embedding of the 40x12 patch grid of 640x192 (481 tokens; \
                 the 224x224 one, 197 tokens, gives 88.75 M); the paper's 88.9 truncates",
            ),
            Architecture::SwindepthNoPpm => Some(
                "the paper does not say what replaces the PPM; ours is a 1x1 lateral as on the other \
                 levels (mmseg's UPerHead without its PSP): 0.13 M fewer",
            ),
            _ => None,
        }
    }

    /// The network at 192x640 (the paper's KITTI size) with its pose network.
    pub fn config(self) -> NetConfig {
        let unet = |encoder| NetConfig { encoder, decoder: DecoderConfig::Unet, ..NetConfig::swindepth() };
        let dcm = |f: fn(&mut DcmConfig)| {
            let mut d = DcmConfig::swindepth();
            f(&mut d);
            NetConfig { decoder: DecoderConfig::Dcmnet(d), ..NetConfig::swindepth() }
        };
        match self {
            Architecture::Monodepth2R18 => NetConfig::monodepth2(ResnetLayers::R18),
            Architecture::Monodepth2R34 => NetConfig::monodepth2(ResnetLayers::R34),
            Architecture::Monodepth2R50 => NetConfig::monodepth2(ResnetLayers::R50),
            Architecture::Monodepth2R152 => NetConfig::monodepth2(ResnetLayers::R152),
            Architecture::Resnet101DilatedUnet => unet(EncoderConfig::DilatedResnet(ResnetLayers::R101)),
            Architecture::VitB16Unet => unet(EncoderConfig::Vit(VitConfig::vit_b16())),
            Architecture::DeitBUnet => unet(EncoderConfig::Vit(VitConfig::deit_b())),
            Architecture::SwinUnet => unet(EncoderConfig::Swin(SwinConfig::swindepth())),
            Architecture::Swindepth => NetConfig::swindepth(),
            Architecture::SwindepthNoPpm => dcm(|d| d.ppm = false),
            Architecture::SwindepthNoTa => dcm(|d| d.top_down = false),
            Architecture::SwindepthNoDc => dcm(|d| d.dense = false),
        }
    }
}
