//! `swindepth import`: the official SwinDepth checkpoints (`encoder.pth`, `depth.pth`,
//! `pose_encoder.pth`, `pose.pth`) or Monodepth2's, read into networks built from the
//! configuration their tensor names and shapes imply. A tensor the network lacks, one the
//! files lack, or one of the wrong shape is an error naming it.

use std::path::Path;

use anyhow::{Context, Result, ensure};
use burn::tensor::Device;

use super::monodepth2::{convert_pose_decoder, convert_resnet, convert_unet, infer_resnet};
pub use super::official::ImportOptions;
use super::official::{convert_dcmnet, convert_swin, infer_dcmnet, infer_swin};
use super::pth::{Converted, Pth};
use crate::model::network::{DecoderConfig, EncoderConfig, NetConfig, Networks};
use crate::model::resnet::ResnetLayers;

/// Which checkpoints an import reads.
pub struct ImportPaths<'a> {
    /// The depth encoder's checkpoint (the official `encoder.pth`, Monodepth2's `encoder.pth`).
    pub encoder: &'a Path,
    /// The depth decoder's checkpoint (`depth.pth`).
    pub depth: &'a Path,
    /// The pose encoder's checkpoint (`pose_encoder.pth`), if the pose network is imported.
    pub pose_encoder: Option<&'a Path>,
    /// The pose decoder's checkpoint (`pose.pth`), with `pose_encoder`.
    pub pose: Option<&'a Path>,
}

/// Checkpoint layouts `swindepth import` reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImportFormat {
    /// dsshim0125/SwinDepth: `H_Transformer` encoder + DCMNet.
    Official,
    /// Monodepth2: ResNet encoder + U-Net `DepthDecoder`.
    Monodepth2,
}

/// Reads PyTorch checkpoints into networks, inferring the configuration.
pub fn import(
    format: ImportFormat,
    paths: &ImportPaths,
    opts: &ImportOptions,
    device: &Device,
) -> Result<(NetConfig, Networks)> {
    ensure!(
        paths.pose_encoder.is_some() == paths.pose.is_some(),
        "the pose network needs both --pose-encoder and --pose"
    );
    let mut enc = Pth::open(paths.encoder)?;
    let mut dec = Pth::open(paths.depth)?;
    let size = |f: &Pth, k: &str| -> Result<usize> {
        if let Some(kind) = f.others.get(k) {
            anyhow::bail!("{}: '{k}' is {kind}, not an integer (the input size)", f.name());
        }
        let v = *f.ints.get(k).with_context(|| format!("{}: no '{k}' entry (the input size)", f.name()))?;
        ensure!(
            v > 0 && v as u64 <= crate::model::network::MAX_SIDE as u64,
            "{}: '{k}' is {v}, not an input size (1 to {})",
            f.name(),
            crate::model::network::MAX_SIDE
        );
        Ok(v as usize)
    };
    let (height, width) = (size(&enc, "height")?, size(&enc, "width")?);
    let (encoder, decoder) = match format {
        ImportFormat::Official => {
            let swin = infer_swin(&enc)?;
            let dcm = infer_dcmnet(&dec, &swin, opts)?;
            (EncoderConfig::Swin(swin), DecoderConfig::Dcmnet(dcm))
        }
        ImportFormat::Monodepth2 => (EncoderConfig::Resnet(infer_resnet(&enc, "encoder.", 3)?), DecoderConfig::Unet),
    };
    let pose = paths.pose.is_some();
    let init = Default::default(); // replaced by the imported tensors
    let config = NetConfig {
        encoder,
        decoder,
        height,
        width,
        pose,
        pose_input_scale: 1,
        init,
        translation_gain: 1.0,
        pose_model: Default::default(),
        pose_frames: 2,
    };
    config.check().with_context(|| format!("{}: inferred configuration", paths.encoder.display()))?;
    let mut nets = config.init(device)?;
    let mut out = Converted::default();
    match (&config.encoder, &config.decoder) {
        (EncoderConfig::Swin(swin), DecoderConfig::Dcmnet(dcm)) => {
            convert_swin(&mut enc, swin, &mut out)?;
            convert_dcmnet(&mut dec, dcm, &mut out)?;
        }
        (EncoderConfig::Resnet(depth), DecoderConfig::Unet) => {
            convert_resnet(&mut enc, *depth, "encoder.", "depth.encoder.Resnet", &mut out)?;
            enc.ignore(|k| k.starts_with("encoder.fc."));
            convert_unet(&mut dec, config.encoder_channels().len(), &mut out)?;
        }
        _ => unreachable!("import builds only official or Monodepth2 layouts"),
    }
    let mut files = vec![enc, dec];
    if let (Some(pe), Some(p)) = (paths.pose_encoder, paths.pose) {
        let mut pe = Pth::open(pe)?;
        let mut p = Pth::open(p)?;
        let depth = infer_resnet(&pe, "encoder.", 6)?;
        ensure!(depth == ResnetLayers::R18, "{}: the pose encoder must be a ResNet-18", pe.name());
        convert_resnet(&mut pe, depth, "encoder.", "pose.encoder", &mut out)?;
        pe.ignore(|k| k.starts_with("encoder.fc."));
        convert_pose_decoder(&mut p, &mut out)?;
        files.push(pe);
        files.push(p);
    }
    for f in files {
        f.finish()?;
    }
    let mut read = vec![paths.encoder.display().to_string(), paths.depth.display().to_string()];
    read.extend(paths.pose_encoder.iter().chain(&paths.pose).map(|p| p.display().to_string()));
    out.apply(&mut nets, &read.join(", "))?;
    Ok((config, nets))
}
