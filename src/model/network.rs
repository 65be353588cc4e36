//! The assembled networks: a depth network (encoder + decoder) and the pose network, built
//! from one serialisable [`NetConfig`] that checkpoints carry in their metadata.

use anyhow::{Result, bail, ensure};
use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::dcmnet::{DcmConfig, DcmNet};
use super::init::Init;
use super::pose::{PoseCnn, PoseDecoder};
use super::resnet::{ResnetEncoder, ResnetLayers};
use super::swin::{SwinConfig, SwinEncoder};
use super::unet::UnetDecoder;
use super::vit::{VitConfig, VitEncoder};
use crate::geometry::transformation_from_parameters;

/// The largest input side a network takes (no camera's frames are larger; every size
/// computation stays far from overflow).
pub const MAX_SIDE: usize = 16384;

/// The smallest side of the pose network's pooled input (ResNet-18 reduces it 32-fold).
pub const MIN_POSE_SIDE: usize = 16;

/// The depth encoder.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderConfig {
    /// SwinDepth's hierarchical Transformer.
    Swin(SwinConfig),
    /// Monodepth2's ResNet encoder (torchvision layout).
    Resnet(ResnetLayers),
    /// A ResNet (50 or 101) with layers 3 and 4 dilated instead of strided (DeepLabv3's
    /// output stride 8; ablation (a)'s "ResNet-101 dilated").
    DilatedResnet(ResnetLayers),
    /// A plain ViT (ViT-B/16, DeiT-B): one 1/16 feature map.
    Vit(VitConfig),
}

/// The depth decoder.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecoderConfig {
    /// SwinDepth's DCMNet (with the ablation switches).
    Dcmnet(DcmConfig),
    /// Monodepth2's U-Net decoder (its `DepthDecoder`).
    Unet,
}

/// Everything needed to rebuild the networks: architecture and the input size they were
/// trained at (the official `encoder.pth` stores `height` and `width` for the same reason).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NetConfig {
    pub encoder: EncoderConfig,
    pub decoder: DecoderConfig,
    /// Network input height and width.
    pub height: usize,
    pub width: usize,
    /// Whether the pose network (ResNet-18 on two frames + PoseDecoder) is included.
    pub pose: bool,
    /// The pose network sees its two frames average-pooled by this factor (1 = full size, as
    /// the paper; the demo uses 2 to spend its few CPU minutes on the depth network).
    #[serde(default = "one")]
    pub pose_input_scale: usize,
    /// How the ConvModule and ResNet convolutions start (the official code's by default).
    #[serde(default)]
    pub init: Init,
    /// The pose decoder's translation is Monodepth2's (its outputs x0.01) times this (1, as
    /// the paper). Beyond the paper: with known motion in metres, 100 lets a fresh network
    /// reach a metre per frame without growing its last layer a hundredfold.
    #[serde(default = "unit_gain")]
    pub translation_gain: f32,
    /// Which pose network (Monodepth2's `--pose_model_type`; its ablation).
    #[serde(default)]
    pub pose_model: PoseModel,
    /// Frames the pose network sees at once (Monodepth2's `num_pose_frames`): 2, a pair
    /// (`--pose_model_input pairs`), or every frame of the sample (`all`), predicting the
    /// transform to each source at once.
    #[serde(default = "two")]
    pub pose_frames: usize,
}

fn two() -> usize {
    2
}

/// Monodepth2's pose networks (`--pose_model_type`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseModel {
    /// ResNet-18 on the stacked frames + `PoseDecoder` (the paper's and Monodepth2's default).
    #[default]
    SeparateResnet,
    /// `PoseDecoder` on the depth encoder's features of each frame (Monodepth1's sharing).
    Shared,
    /// Wang et al.'s small `PoseCNN` on the stacked frames, its translation scaled by the
    /// mean inverse depth.
    Posecnn,
}

fn unit_gain() -> f32 {
    1.0
}

fn one() -> usize {
    1
}

impl NetConfig {
    /// The paper's network at 192x640 with its pose network.
    pub fn swindepth() -> Self {
        Self {
            encoder: EncoderConfig::Swin(SwinConfig::swindepth()),
            decoder: DecoderConfig::Dcmnet(DcmConfig::swindepth()),
            height: 192,
            width: 640,
            pose: true,
            pose_input_scale: 1,
            init: Init::Official,
            translation_gain: 1.0,
            pose_model: PoseModel::SeparateResnet,
            pose_frames: 2,
        }
    }

    /// Monodepth2's network (ResNet-18/50 + U-Net) at 192x640 with its pose network.
    pub fn monodepth2(depth: ResnetLayers) -> Self {
        Self {
            encoder: EncoderConfig::Resnet(depth),
            decoder: DecoderConfig::Unet,
            height: 192,
            width: 640,
            pose: true,
            pose_input_scale: 1,
            init: Init::Official,
            translation_gain: 1.0,
            pose_model: PoseModel::SeparateResnet,
            pose_frames: 2,
        }
    }

    /// Whether the pose network is the default one, ResNet-18 on a pair (what `eval-pose`,
    /// `predict`'s poses, the ONNX pose model and the imports read).
    pub fn pose_is_pairwise_resnet(&self) -> bool {
        self.pose && self.pose_model == PoseModel::SeparateResnet && self.pose_frames == 2
    }

    /// Refuses a pose network other than ResNet-18 on a pair for `what` (as Monodepth2's
    /// `evaluate_pose.py` reads only that one).
    pub fn check_pairwise_pose(&self, what: &str) -> Result<()> {
        ensure!(self.pose, "{what}: the checkpoint has no pose network");
        ensure!(
            self.pose_is_pairwise_resnet(),
            "{what}: the pose network is Monodepth2's pose ablation ({:?} on {} frames at once); this reads the \
             default one, ResNet-18 on a pair, as Monodepth2's evaluate_pose.py does",
            self.pose_model,
            self.pose_frames
        );
        Ok(())
    }

    /// Channels of the encoder's features, finest first.
    pub fn encoder_channels(&self) -> Vec<usize> {
        match &self.encoder {
            EncoderConfig::Swin(c) => c.num_features(),
            EncoderConfig::Resnet(d) | EncoderConfig::DilatedResnet(d) => d.num_ch_enc().to_vec(),
            EncoderConfig::Vit(v) => vec![v.embed_dim],
        }
    }

    /// Checks that the parts fit together; every `init` goes through it.
    pub fn check(&self) -> Result<()> {
        ensure!(
            self.height >= 32 && self.width >= 32 && self.height.is_multiple_of(32) && self.width.is_multiple_of(32),
            "input size {}x{} (height x width) must be multiples of 32",
            self.height,
            self.width
        );
        ensure!(
            self.height <= MAX_SIDE && self.width <= MAX_SIDE,
            "input size {}x{} (height x width): at most {MAX_SIDE} a side",
            self.height,
            self.width
        );
        ensure!(
            self.translation_gain.is_finite() && self.translation_gain > 0.0,
            "the translation gain must be positive (--translation-gain)"
        );
        if self.pose {
            ensure!(
                self.pose_frames >= 2,
                "the pose network sees at least two frames (pose_frames {})",
                self.pose_frames
            );
            ensure!(
                !(self.pose_model == PoseModel::Posecnn && self.pose_frames > 2),
                "--pose-model-type posecnn with --pose-model-input all is not reproduced: Monodepth2's \
                 generate_images_pred uses PoseCNN's first transform for every source there; use pairs"
            );
            let k = self.pose_input_scale;
            ensure!(
                k >= 1 && self.height / k.max(1) >= MIN_POSE_SIDE && self.width / k.max(1) >= MIN_POSE_SIDE,
                "pose input scale {k}: the pose network must see at least {MIN_POSE_SIDE}x{MIN_POSE_SIDE} pixels of the \
                 {}x{} input (a scale from 1 to {})",
                self.height,
                self.width,
                self.height.min(self.width) / MIN_POSE_SIDE
            );
        }
        self.check_encoder()?;
        self.check_decoder()
    }

    /// The encoder's own configuration against the input size.
    fn check_encoder(&self) -> Result<()> {
        if let EncoderConfig::Swin(c) = &self.encoder {
            ensure!(c.embed_dim > 0 && c.window_size > 0, "Swin encoder: embed_dim and window must be positive");
            ensure!(
                c.depths.len() == c.num_heads.len() && !c.depths.is_empty(),
                "Swin encoder: depths {:?} and heads {:?} differ in length",
                c.depths,
                c.num_heads
            );
            for (s, (&h, dim)) in c.num_heads.iter().zip(c.num_features()).enumerate() {
                ensure!(h > 0 && dim % h == 0, "Swin encoder stage {s}: {dim} channels do not split into {h} heads");
            }
        }
        if let EncoderConfig::DilatedResnet(d) = &self.encoder {
            ensure!(
                d.bottleneck(),
                "a dilated ResNet must be a ResNet-50 or -101 (torchvision's BasicBlock does not dilate)"
            );
        }
        if let EncoderConfig::Vit(v) = &self.encoder {
            ensure!(
                v.patch_size > 0 && self.height.is_multiple_of(v.patch_size) && self.width.is_multiple_of(v.patch_size),
                "ViT: input size {}x{} is not a multiple of the patch size {}",
                self.height,
                self.width,
                v.patch_size
            );
            ensure!(
                v.num_heads > 0 && v.embed_dim.is_multiple_of(v.num_heads),
                "ViT: {} channels do not split into {} heads",
                v.embed_dim,
                v.num_heads
            );
            ensure!((1..=2).contains(&v.prefix_tokens), "ViT: 1 or 2 prefix tokens (class, distillation)");
        }
        Ok(())
    }

    /// The decoder against the encoder it sits on.
    fn check_decoder(&self) -> Result<()> {
        match (&self.encoder, &self.decoder) {
            (EncoderConfig::Resnet(_) | EncoderConfig::DilatedResnet(_), DecoderConfig::Dcmnet(_)) => {
                bail!(
                    "DCMNet on a ResNet encoder is not supported (its five levels do not give the four scales): \
                     use the U-Net decoder (--decoder unet)"
                )
            }
            (EncoderConfig::Vit(_), DecoderConfig::Dcmnet(_)) => {
                bail!(
                    "DCMNet on a ViT encoder is not supported (one feature map, no pyramid): use the U-Net decoder (--decoder unet)"
                )
            }
            (EncoderConfig::Swin(_), DecoderConfig::Dcmnet(d)) => {
                ensure!(
                    d.in_channels == self.encoder_channels(),
                    "DCMNet in_channels {:?} do not match the encoder's features {:?}",
                    d.in_channels,
                    self.encoder_channels()
                );
                ensure!(d.in_channels.len() == 4, "DCMNet needs four encoder levels");
                ensure!(!d.ppm || !d.pool_scales.is_empty(), "DCMNet PPM needs pool scales");
            }
            (EncoderConfig::Swin(c), DecoderConfig::Unet) => {
                ensure!(c.depths.len() == 4, "the U-Net decoder on the Swin encoder needs four stages")
            }
            (
                EncoderConfig::Resnet(_) | EncoderConfig::DilatedResnet(_) | EncoderConfig::Vit(_),
                DecoderConfig::Unet,
            ) => {}
        }
        Ok(())
    }

    /// A lower bound of the memory (bytes) that `batch` images take through the depth
    /// network, or, with `frames`, a training step on `batch` samples of that many frames:
    /// the tensors that must be alive at once (the encoder's stage outputs, or with autodiff
    /// one map per block kept for the backward pass; the frames, the warped sources and their
    /// errors at each of the four scales; a ViT's position embedding). Real use is higher:
    /// this only refuses sizes that cannot fit.
    pub fn memory_lower_bound(&self, batch: usize, frames: Option<usize>) -> u128 {
        let pixels = (self.height as u128) * (self.width as u128);
        // Float maps per input pixel, in 1/256 (the coarse stages hold fractions of one).
        let per_block = |channels: usize, downsample: usize, blocks: usize| -> u128 {
            let blocks = if frames.is_some() { blocks } else { 1 };
            (channels * blocks) as u128 * 256 / (downsample * downsample) as u128
        };
        let mut maps: u128 = match &self.encoder {
            EncoderConfig::Swin(c) => {
                c.num_features().iter().zip(&c.depths).enumerate().map(|(i, (&ch, &d))| per_block(ch, 2 << i, d)).sum()
            }
            EncoderConfig::Resnet(d) | EncoderConfig::DilatedResnet(d) => {
                d.num_ch_enc().iter().enumerate().map(|(i, &ch)| per_block(ch, 2 << i, 2)).sum()
            }
            EncoderConfig::Vit(v) => per_block(v.embed_dim, v.patch_size, v.depth),
        };
        // The input, and the disparities at 1/1..1/8.
        maps += 3 * 256 + 341;
        if frames.is_none() {
            // Inference keeps few maps, so its transients count: a Swin block's MLP hidden
            // layer (4C) beside its input in the first stage, and DCMNet's laterals (C' per
            // level), alive together for the top-down cascade.
            if let EncoderConfig::Swin(c) = &self.encoder {
                maps += per_block(4 * c.embed_dim, 2, 1);
            }
            if let DecoderConfig::Dcmnet(d) = &self.decoder {
                maps += (0..d.in_channels.len()).map(|i| per_block(d.channels, 2 << i, 1)).sum::<u128>();
            }
        }
        if let Some(f) = frames {
            let (f, sources) = (f as u128, f.saturating_sub(1) as u128);
            // Every frame plain and jittered; per scale and source the warped image and its
            // error; per source the identity error.
            maps += f * 6 * 256 + 4 * sources * 4 * 256 + sources * 256;
        }
        let mut bytes = maps * pixels * 4 * batch as u128 / 256;
        if let EncoderConfig::Vit(v) = &self.encoder {
            bytes += pixels / (v.patch_size * v.patch_size) as u128 * v.embed_dim as u128 * 4;
        }
        bytes
    }

    /// Refuses a size whose tensors cannot fit this machine's memory
    /// ([`Self::memory_lower_bound`] against [`crate::device::host_memory`]); `what` names the
    /// options or the file the size comes from.
    pub fn check_memory(&self, batch: usize, frames: Option<usize>, what: &str) -> Result<()> {
        self.check_memory_holding(batch, frames, (0, ""), what)
    }

    /// [`Self::check_memory`] beside `held.0` bytes the data already holds (its frames and
    /// their bookkeeping), which `held.1` says how to shrink.
    pub fn check_memory_holding(
        &self,
        batch: usize,
        frames: Option<usize>,
        held: (u128, &str),
        what: &str,
    ) -> Result<()> {
        let need = self.memory_lower_bound(batch, frames) + held.0;
        if let Some(have) = crate::device::host_memory() {
            ensure!(
                need <= have as u128,
                "{what}: {} at {}x{} needs at least {} of memory{}, this machine has {}",
                match frames {
                    Some(_) => format!("a training step on batches of {batch}"),
                    None => format!("the depth network on {batch} image{}", if batch == 1 { "" } else { "s" }),
                },
                self.height,
                self.width,
                crate::io::human_bytes(need),
                if held.0 > 0 {
                    format!(" ({} of it the data's frames: {})", crate::io::human_bytes(held.0), held.1)
                } else {
                    String::new()
                },
                crate::io::human_bytes(have as u128)
            );
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> Result<Networks> {
        self.check()?;
        let encoder = match &self.encoder {
            EncoderConfig::Swin(c) => Encoder::Swin(c.init(device)),
            EncoderConfig::Resnet(d) => Encoder::Resnet(d.init_with(1, self.init, device)),
            EncoderConfig::DilatedResnet(d) => Encoder::Resnet(d.init_dilated(1, true, self.init, device)),
            EncoderConfig::Vit(v) => Encoder::Vit(v.init(self.height, self.width, device)),
        };
        let decoder = match (&self.decoder, &self.encoder) {
            (DecoderConfig::Dcmnet(c), _) => Decoder::Dcmnet(c.init_with(self.init, device)),
            (DecoderConfig::Unet, EncoderConfig::Vit(v)) => Decoder::Unet(UnetDecoder::single(v.embed_dim, device)),
            (DecoderConfig::Unet, _) => Decoder::Unet(UnetDecoder::new(&self.encoder_channels(), device)),
        };
        ensure!(self.pose_input_scale >= 1, "pose_input_scale must be at least 1");
        let n = self.pose_frames;
        let pose = (self.pose && self.pose_model == PoseModel::SeparateResnet).then(|| PoseNet {
            encoder: ResnetLayers::R18.init_with(n, self.init, device),
            // Monodepth2 predicts two transforms here whatever the frames (one per source
            // with three frames at once).
            decoder: PoseDecoder::with_inputs(ResnetLayers::R18.num_ch_enc()[4], 1, (n - 1).max(2), device),
            input_scale: self.pose_input_scale,
            translation_gain: self.translation_gain,
        });
        let pose_ablation = match (self.pose, self.pose_model) {
            (true, PoseModel::Shared) => {
                let last = *self.encoder_channels().last().expect("encoder features");
                let decoder = PoseDecoder::with_inputs(last, n, n - 1, device);
                Some(PoseAblation::Shared(SharedPose { decoder, translation_gain: self.translation_gain }))
            }
            (true, PoseModel::Posecnn) => {
                Some(PoseAblation::Cnn(PoseCnn::new(n, self.pose_input_scale, self.translation_gain, device)))
            }
            _ => None,
        };
        Ok(Networks {
            depth: DepthNet { encoder, decoder },
            pose,
            pose_ablation,
            intrinsics: None,
            features: None,
            mask: None,
        })
    }

    /// Monodepth2's predictive mask (`--predictive_mask`, Zhou et al.'s explainability mask):
    /// a second decoder of the depth decoder's architecture on the depth encoder's features,
    /// with `sources` sigmoid outputs per scale (one mask per source frame, the stereo one
    /// included), `[B, sources, H/2^s, W/2^s]`.
    pub fn init_mask(&self, sources: usize, device: &Device) -> Result<Decoder> {
        self.check()?;
        ensure!(sources >= 1, "the predictive mask needs a source frame");
        Ok(match (&self.decoder, &self.encoder) {
            (DecoderConfig::Dcmnet(c), _) => {
                let mut d = c.init_with(self.init, device);
                d.last_layer = (0..d.last_layer.len())
                    .map(|_| burn::nn::conv::Conv2dConfig::new([c.channels, sources], [1, 1]).init(device))
                    .collect();
                Decoder::Dcmnet(d)
            }
            (DecoderConfig::Unet, EncoderConfig::Vit(v)) => {
                Decoder::Unet(UnetDecoder::single(v.embed_dim, device).with_outputs(sources, device))
            }
            (DecoderConfig::Unet, _) => {
                Decoder::Unet(UnetDecoder::new(&self.encoder_channels(), device).with_outputs(sources, device))
            }
        })
    }
}

#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Encoder {
    Swin(SwinEncoder),
    /// Plain and dilated ResNets.
    Resnet(ResnetEncoder),
    Vit(VitEncoder),
}

// One instance per network: the size difference between variants does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Decoder {
    Dcmnet(DcmNet),
    Unet(UnetDecoder),
}

impl Decoder {
    /// The encoder's features (finest first) of an image of `size` (height, width) -> the
    /// sigmoid outputs at scales 0..3, finest first, `[B, C, H/2^s, W/2^s]` (C = 1 for
    /// disparity).
    pub fn forward(&self, feats: &[Tensor<4>], size: [usize; 2]) -> Vec<Tensor<4>> {
        match self {
            Decoder::Dcmnet(d) => d.forward(feats),
            Decoder::Unet(d) => d.forward(feats, size),
        }
    }
}

/// The depth network (the official code's `encoder` + `depth` models).
#[derive(Module, Debug)]
pub struct DepthNet {
    pub encoder: Encoder,
    pub decoder: Decoder,
}

impl DepthNet {
    /// `img` `[B, 3, H, W]` in [0, 1] -> sigmoid disparities at scales 0..3, `[B, 1, H/2^s, W/2^s]`.
    pub fn forward(&self, img: Tensor<4>) -> Vec<Tensor<4>> {
        let [_, _, h, w] = img.dims();
        self.decoder.forward(&self.encode(img), [h, w])
    }

    /// The encoder's features of `img` `[B, 3, H, W]`, finest first.
    pub fn encode(&self, img: Tensor<4>) -> Vec<Tensor<4>> {
        match &self.encoder {
            Encoder::Swin(e) => e.forward(img),
            Encoder::Resnet(e) => e.forward(img),
            Encoder::Vit(e) => e.forward(img),
        }
    }

    /// The scale-0 sigmoid disparity `[B, 1, H, W]` of `img` `[B, 3, H, W]`.
    pub fn disparity(&self, img: Tensor<4>) -> Tensor<4> {
        self.forward(img).swap_remove(0)
    }

    /// Sets the bias of every disparity head (DCMNet's `last_layer`, the U-Net's
    /// `dispconv_s`) to `logit(sigmoid)`, so that a fresh network predicts about that sigmoid
    /// disparity everywhere instead of 0.5 (beyond the official code, which starts every
    /// head at PyTorch's default bias; see `TrainOptions::initial_depth`).
    pub fn set_initial_disparity(self, sigmoid: f32) -> Self {
        let logit = (sigmoid / (1.0 - sigmoid)).ln();
        let set = |conv: burn::nn::conv::Conv2d| burn::nn::conv::Conv2d {
            // A new tensor: it must track gradients as the one it replaces did.
            bias: conv.bias.map(|b| b.map(|t| t.zeros_like().add_scalar(logit).set_require_grad(t.is_require_grad()))),
            ..conv
        };
        let decoder = match self.decoder {
            Decoder::Dcmnet(mut d) => {
                d.last_layer = d.last_layer.into_iter().map(set).collect();
                Decoder::Dcmnet(d)
            }
            Decoder::Unet(mut d) => {
                d.dispconvs = d.dispconvs.into_iter().map(|c| super::unet::Conv3x3 { conv: set(c.conv) }).collect();
                Decoder::Unet(d)
            }
        };
        Self { decoder, ..self }
    }
}

/// The pose network (`pose_encoder` + `pose`): ResNet-18 on two frames stacked.
#[derive(Module, Debug)]
pub struct PoseNet {
    pub encoder: ResnetEncoder,
    pub decoder: PoseDecoder,
    /// Average-pooling factor of the input ([`NetConfig::pose_input_scale`]).
    #[module(skip)]
    pub input_scale: usize,
    /// Multiplies the decoder's translation ([`NetConfig::translation_gain`]).
    #[module(skip)]
    pub translation_gain: f32,
}

impl PoseNet {
    /// Two frames in temporal order stacked `[B, 6, H, W]` -> `(axisangle, translation)`,
    /// each `[B, 2, 3]` (only slot 0 is used by the objective, as in Monodepth2).
    pub fn forward(&self, pair: Tensor<4>) -> (Tensor<3>, Tensor<3>) {
        let pair = if self.input_scale > 1 {
            let k = [self.input_scale, self.input_scale];
            burn::tensor::module::avg_pool2d(pair, burn::tensor::ops::AvgPoolOptions::new(k))
        } else {
            pair
        };
        let mut feats = self.encoder.forward(pair);
        let (axisangle, translation) = self.decoder.forward(feats.pop().expect("five features"));
        let translation =
            if self.translation_gain == 1.0 { translation } else { translation.mul_scalar(self.translation_gain) };
        (axisangle, translation)
    }

    /// Sets the pose decoder's last bias so that a fresh network predicts, for every pair in
    /// temporal order, the translation `translation` (metres, target -> source camera) with
    /// no rotation, before its input's contribution: a prior on the motion (beyond the
    /// official code, whose biases start at PyTorch's default). A camera driving forward by
    /// `d` per frame is `[0, 0, -d]`.
    pub fn set_initial_translation(self, translation: [f32; 3]) -> Self {
        let slots = self.decoder.frames();
        self.set_initial_translations(&vec![translation; slots])
    }

    /// [`Self::set_initial_translation`] with a translation per predicted slot.
    pub fn set_initial_translations(mut self, translations: &[[f32; 3]]) -> Self {
        let last = self.decoder.convs.pop().expect("the pose decoder's last layer");
        self.decoder.convs.push(super::pose::translation_bias(last, translations, self.translation_gain));
        self
    }

    /// The camera transform `[B, 4, 4]` between two frames `[B, 3, H, W]` given in temporal
    /// order: slot 0 of the decoder, `transformation_from_parameters(axisangle[:, 0],
    /// translation[:, 0], invert)` (Monodepth2's `predict_poses`; `invert` for a source frame
    /// that precedes the target).
    pub fn transform(&self, first: Tensor<4>, second: Tensor<4>, invert: bool) -> Tensor<3> {
        let b = first.dims()[0];
        let (axisangle, translation) = self.forward(Tensor::cat(vec![first, second], 1));
        let aa = axisangle.slice([0..b, 0..1, 0..3]).reshape([b, 3]);
        let t = translation.slice([0..b, 0..1, 0..3]).reshape([b, 3]);
        transformation_from_parameters(aa, t, invert)
    }
}

/// Monodepth2's other pose networks (its pose ablations, [`PoseModel`]).
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum PoseAblation {
    /// `PoseDecoder` on the depth encoder's features of the frames (`shared`).
    Shared(SharedPose),
    /// `PoseCNN` on the stacked frames (`posecnn`).
    Cnn(PoseCnn),
}

/// Monodepth2's `PoseDecoder` on the depth encoder's last features of `inputs` frames
/// (`pose_model_type shared`).
#[derive(Module, Debug)]
pub struct SharedPose {
    pub decoder: PoseDecoder,
    /// Multiplies the translation ([`NetConfig::translation_gain`]).
    #[module(skip)]
    pub translation_gain: f32,
}

impl Networks {
    /// The pose network's start on a camera driving forward `d` metres per frame (the prior
    /// of [`PoseNet::set_initial_translation`]): on pairs `[0, 0, -d]` for each (frames in
    /// temporal order); on every frame at once `[0, 0, -d f]` for the source at offset `f`
    /// (the transform from the target to it). PoseCNN's translation is in units of the mean
    /// inverse depth and takes no prior in metres (the options refuse it).
    pub fn set_initial_motion(mut self, d: f32, frame_ids: &[i32]) -> Self {
        let per_source: Vec<[f32; 3]> = frame_ids[1..].iter().map(|&f| [0.0, 0.0, -d * f as f32]).collect();
        self.pose = self.pose.take().map(|pose| match pose.encoder.in_channels() > 6 {
            true => pose.set_initial_translations(&per_source),
            false => pose.set_initial_translation([0.0, 0.0, -d]),
        });
        self.pose_ablation = self.pose_ablation.take().map(|p| match p {
            PoseAblation::Shared(mut s) => {
                let last = s.decoder.convs.pop().expect("the pose decoder's last layer");
                let slots = if s.frames() == 1 { vec![[0.0, 0.0, -d]] } else { per_source.clone() };
                s.decoder.convs.push(super::pose::translation_bias(last, &slots, s.translation_gain));
                PoseAblation::Shared(s)
            }
            cnn => cnn,
        });
        self
    }
}

impl SharedPose {
    /// The transforms predicted at once: one (a pair) or one per source (every frame).
    pub fn frames(&self) -> usize {
        self.decoder.frames()
    }

    /// The frames' last depth-encoder features -> `(axisangle, translation)`, `[B, frames, 3]`.
    pub fn forward_features(&self, lasts: &[Tensor<4>]) -> (Tensor<3>, Tensor<3>) {
        let (aa, t) = self.decoder.forward_features(lasts);
        (aa, if self.translation_gain == 1.0 { t } else { t.mul_scalar(self.translation_gain) })
    }
}

/// Depth and (optionally) pose networks in one module, so one optimizer and one checkpoint
/// cover both.
#[derive(Module, Debug)]
pub struct Networks {
    pub depth: DepthNet,
    /// The pose network: ResNet-18 on the stacked frames ([`PoseModel::SeparateResnet`]).
    pub pose: Option<PoseNet>,
    /// Or one of Monodepth2's pose ablations.
    pub pose_ablation: Option<PoseAblation>,
    /// The cameras' learned intrinsics (`train --intrinsics learn`); a training-time part,
    /// not written to the weights a model predicts with.
    pub intrinsics: Option<super::intrinsics::LearnedIntrinsics>,
    /// FeatDepth's feature network (`train --feature-metric`); a training-time part too.
    pub features: Option<super::feature::FeatureNet>,
    /// Monodepth2's predictive mask decoder (`train --predictive-mask`,
    /// [`NetConfig::init_mask`]); a training-time part too.
    pub mask: Option<Decoder>,
}

impl Networks {
    /// Folds the pending BatchNorm running-statistics updates into the values that saving
    /// reads. burn keeps the last training forward's update pending until the next forward
    /// (or `valid()`), so a module saved without this lags one update behind.
    pub fn sync_buffers(&self) {
        let _ = self.valid();
    }
}
