//! Monodepth2's layout (also the pose network of the official SwinDepth code): torchvision
//! ResNet encoders, the U-Net `DepthDecoder` and the `PoseDecoder`, renamed to ours.

use anyhow::{Result, bail, ensure};

use super::pth::{Converted, Pth};
use crate::model::resnet::ResnetLayers;

/// torchvision ResNet-18, -50 or -101 under `prefix` (Monodepth2's `ResnetEncoder.encoder`), with
/// `channels` input channels (3, or 6 for the pose encoder).
pub fn infer_resnet(f: &Pth, prefix: &str, channels: usize) -> Result<ResnetLayers> {
    let c1 = f.shape(&format!("{prefix}conv1.weight"))?;
    ensure!(
        c1.len() == 4 && c1[1] == channels,
        "{}: '{prefix}conv1.weight' has shape {c1:?}, expected {channels} input channels",
        f.name()
    );
    let bottleneck = f.has(&format!("{prefix}layer1.0.conv3.weight"));
    let blocks: Vec<usize> = (1..=4).map(|l| f.count(&format!("{prefix}layer{l}."), ".conv1.weight")).collect();
    match (bottleneck, blocks.as_slice()) {
        (false, [2, 2, 2, 2]) => Ok(ResnetLayers::R18),
        (false, [3, 4, 6, 3]) => Ok(ResnetLayers::R34),
        (true, [3, 4, 6, 3]) => Ok(ResnetLayers::R50),
        (true, [3, 4, 23, 3]) => Ok(ResnetLayers::R101),
        (true, [3, 8, 36, 3]) => Ok(ResnetLayers::R152),
        _ => bail!(
            "{}: a ResNet with blocks {blocks:?}{}: only ResNet-18, -34, -50, -101 and -152 are supported",
            f.name(),
            if bottleneck { " (bottleneck)" } else { "" }
        ),
    }
}

/// Renames a torchvision ResNet under `from` to our encoder under `to`.
pub fn convert_resnet(f: &mut Pth, depth: ResnetLayers, from: &str, to: &str, out: &mut Converted) -> Result<()> {
    out.conv(f, &format!("{from}conv1"), &format!("{to}.conv1"))?;
    convert_resnet_body(f, depth, from, to, out)
}

/// Everything of [`convert_resnet`] after `conv1` (whose weight a caller may have converted
/// its own way: the pose encoder's two-frame filter).
pub fn convert_resnet_body(f: &mut Pth, depth: ResnetLayers, from: &str, to: &str, out: &mut Converted) -> Result<()> {
    out.batch_norm(f, &format!("{from}bn1"), &format!("{to}.bn1"))?;
    let convs = if depth.bottleneck() { 3 } else { 2 };
    for l in 0..4 {
        let n = f.count(&format!("{from}layer{}.", l + 1), ".conv1.weight");
        for b in 0..n {
            let (p, q) = (format!("{from}layer{}.{b}", l + 1), format!("{to}.layers.{l}.{b}"));
            for k in 0..convs {
                out.conv(f, &format!("{p}.conv{}", k + 1), &format!("{q}.convs.{k}"))?;
                out.batch_norm(f, &format!("{p}.bn{}", k + 1), &format!("{q}.bns.{k}"))?;
            }
            if f.has(&format!("{p}.downsample.0.weight")) {
                out.conv(f, &format!("{p}.downsample.0"), &format!("{q}.downsample.0"))?;
                out.batch_norm(f, &format!("{p}.downsample.1"), &format!("{q}.downsample.1"))?;
            }
        }
    }
    Ok(())
}

/// Monodepth2's `DepthDecoder`: `decoder.k` is the k-th of upconv (4,0), (4,1), (3,0), ...,
/// (0,1), then dispconv 0..3 (the order its `convs` OrderedDict is built in).
pub fn convert_unet(f: &mut Pth, levels: usize, out: &mut Converted) -> Result<()> {
    let to = "depth.decoder.Unet";
    let mut k = 0;
    for stage in 0..levels {
        for j in 0..2 {
            out.conv(f, &format!("decoder.{k}.conv.conv"), &format!("{to}.stages.{stage}.upconv{j}.conv"))?;
            k += 1;
        }
    }
    for s in 0..4 {
        out.conv(f, &format!("decoder.{k}.conv"), &format!("{to}.dispconvs.{s}.conv"))?;
        k += 1;
    }
    Ok(())
}

/// `PoseDecoder`: SwinDepth's copy registers its convolutions twice (`convs.squeeze`,
/// `convs.pose0..2` and the same modules as `net.0..3`); Monodepth2's only as `net.0..3`.
pub fn convert_pose_decoder(f: &mut Pth, out: &mut Converted) -> Result<()> {
    let to = "pose.decoder";
    let names: [(&str, &str, String); 4] = [
        ("convs.squeeze", "net.0", format!("{to}.squeeze")),
        ("convs.pose0", "net.1", format!("{to}.convs.0")),
        ("convs.pose1", "net.2", format!("{to}.convs.1")),
        ("convs.pose2", "net.3", format!("{to}.convs.2")),
    ];
    for (named, listed, ours) in names {
        if f.has(&format!("{named}.weight")) {
            out.conv(f, named, &ours)?;
            f.ignore(|k| k.starts_with(&format!("{listed}.")));
        } else {
            out.conv(f, listed, &ours)?;
        }
    }
    Ok(())
}
