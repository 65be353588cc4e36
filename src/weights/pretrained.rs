//! ImageNet-pretrained classification weights as the start of a training (the paper's and
//! Monodepth2's protocol): the official Swin-style encoder's checkpoint (`104checkpoint.pth`,
//! its `encoder` entry), torchvision's ResNet-18/50/101 (`resnet18-f37072fd.pth`) for the depth
//! encoder and for the two-frame pose encoder, and timm's ViT-B/16 and DeiT-B. Classifier
//! heads are dropped; the result holds only the encoders (a parts checkpoint,
//! [`super::save_parts`]) for `train --weights-init`.
//!
//! Input normalisation: the official classifier (`H_Transformer(is_classifier=True)`) skips
//! the depth variant's `(x - 0.45) / 0.225` because its ImageNet loader already normalised
//! with ImageNet's mean and std; the official trainer loads its weights into the depth
//! variant unchanged, and so do we (the two normalisations differ by under 1%). ResNets keep
//! Monodepth2's `(x - 0.45) / 0.225`. ViTs normalise inside as their weights expect
//! ([`crate::model::vit`]).

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use burn::tensor::Device;

use super::monodepth2::{convert_resnet, infer_resnet};
use super::official::{convert_swin, infer_swin};
use super::pth::{Converted, Pth};
use crate::model::architecture::Architecture;
use crate::model::network::{EncoderConfig, NetConfig, Networks};
use crate::model::resnet::ResnetLayers;
use crate::model::vit::VitConfig;

/// Layouts of pretrained classification checkpoints.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PretrainedFormat {
    /// The official SwinDepth ImageNet encoder: a torch archive whose `encoder` entry is the
    /// `H_Transformer` state dict (a bare state dict is read too).
    OfficialImagenet,
    /// torchvision's `resnet18/50/101` ImageNet state dicts.
    Torchvision,
    /// timm's `VisionTransformer` (`vit_base_patch16_224.augreg_in21k`, `deit_base_patch16_224`):
    /// `.safetensors` or `.pth` (a bare state dict or DeiT's `model` entry).
    Timm,
}

/// What a pretrained import reads: the depth encoder's checkpoint and/or a torchvision
/// ResNet-18 for the pose encoder.
pub struct PretrainedPaths<'a> {
    /// The depth encoder's ImageNet checkpoint (official, torchvision or timm).
    pub encoder: Option<&'a Path>,
    /// A torchvision ResNet-18 for the pose encoder (its first filter doubled for two
    /// frames, as Monodepth2).
    pub pose_encoder: Option<&'a Path>,
}

/// A pretrained import: the networks (only the parts named in `parts` hold imported
/// weights), their configuration, and those parts' path prefixes.
pub struct Pretrained {
    /// The networks' configuration.
    pub config: NetConfig,
    /// The networks: imported parts, the rest freshly initialised.
    pub nets: Networks,
    /// The imported parts' path prefixes (`depth.encoder.`, `pose.encoder.`).
    pub parts: Vec<&'static str>,
}

/// Reads pretrained encoders for `arch` at `height` x `width` (a ViT's position embedding is
/// resampled to that patch grid, as timm does).
pub fn import_pretrained(
    format: PretrainedFormat,
    arch: Architecture,
    paths: &PretrainedPaths,
    height: usize,
    width: usize,
    device: &Device,
) -> Result<Pretrained> {
    ensure!(
        paths.encoder.is_some() || paths.pose_encoder.is_some(),
        "nothing to import: give --encoder and/or --pose-encoder"
    );
    let mut config = NetConfig { height, width, ..arch.config() };
    config.check().context("--height/--width")?;
    config.check_memory(1, None, "--height/--width")?;
    let mut out = Converted::default();
    let mut files = Vec::new();
    let mut parts = Vec::new();
    if let Some(path) = paths.encoder {
        files.push(convert_depth_encoder(format, arch, &mut config.encoder, path, [height, width], &mut out)?);
        parts.push("depth.encoder.");
    }
    if let Some(path) = paths.pose_encoder {
        ensure!(config.pose, "{} has no pose network", arch.name());
        files.push(convert_pose_encoder(path, &mut out)?);
        parts.push("pose.encoder.");
    }
    config.check().with_context(|| format!("the configuration of {}", arch.name()))?;
    let mut nets = config.init(device)?;
    for f in files {
        f.finish()?;
    }
    out.apply_parts(&mut nets, paths.encoder.or(paths.pose_encoder).expect("one path"), &parts)?;
    Ok(Pretrained { config, nets, parts })
}

/// The depth encoder's ImageNet checkpoint `path` in `format`, converted into `out` for
/// `arch`'s `encoder` (whose configuration must be the file's) at `size` `[H, W]`.
fn convert_depth_encoder(
    format: PretrainedFormat,
    arch: Architecture,
    encoder: &mut EncoderConfig,
    path: &Path,
    size: [usize; 2],
    out: &mut Converted,
) -> Result<Pth> {
    Ok(match (format, encoder) {
        (PretrainedFormat::OfficialImagenet, EncoderConfig::Swin(swin)) => {
            let mut f = open_state_dict(path, &["encoder", "state_dict"], "patch_embed.proj.weight")?;
            let found = infer_swin(&f)?;
            fn same(a: &crate::model::swin::SwinConfig) -> (usize, &[usize], &[usize], usize, f64) {
                (a.embed_dim, &a.depths, &a.num_heads, a.window_size, a.mlp_ratio)
            }
            ensure!(
                same(&found) == same(swin),
                "{}: an encoder with C = {}, depths {:?}, heads {:?}, window {}, where {} has C = {}, depths {:?}, \
                 heads {:?}, window {}",
                path.display(),
                found.embed_dim,
                found.depths,
                found.num_heads,
                found.window_size,
                arch.name(),
                swin.embed_dim,
                swin.depths,
                swin.num_heads,
                swin.window_size
            );
            convert_swin(&mut f, swin, out)?;
            // A classifier's own head and final norm, if the archive kept them.
            f.ignore(|k| k.starts_with("head.") || k.starts_with("norm.") || k.starts_with("fc."));
            f
        }
        (PretrainedFormat::Torchvision, EncoderConfig::Resnet(depth) | EncoderConfig::DilatedResnet(depth)) => {
            let mut f = Pth::open(path)?;
            let found = infer_resnet(&f, "", 3)?;
            ensure!(
                found == *depth,
                "{}: a ResNet-{} where {} needs a ResNet-{}",
                path.display(),
                layers(found),
                arch.name(),
                layers(*depth)
            );
            // Dilation changes no tensor: the same ImageNet weights, as DeepLabv3 uses them.
            convert_resnet(&mut f, *depth, "", "depth.encoder.Resnet", out)?;
            f.ignore(|k| k.starts_with("fc."));
            f
        }
        (PretrainedFormat::Timm, EncoderConfig::Vit(vit)) => {
            let mut f = open_state_dict(path, &["model", "state_dict"], "patch_embed.proj.weight")?;
            convert_vit(&mut f, vit, size, out)?;
            f
        }
        (format, _) => bail!(
            "{}: {format:?} weights do not fit {} (official-imagenet: swindepth*, swin-unet; torchvision: \
             monodepth2-r18/-r34/-r50/-r152, resnet101-dilated-unet; timm: vit-b16-unet, deit-b-unet)",
            path.display(),
            arch.name()
        ),
    })
}

/// A torchvision ResNet-18 at `path` as the two-frame pose encoder, converted into `out`.
fn convert_pose_encoder(path: &Path, out: &mut Converted) -> Result<Pth> {
    let mut f = Pth::open(path)?;
    let found = infer_resnet(&f, "", 3)?;
    ensure!(
        found == ResnetLayers::R18,
        "{}: the pose encoder is a ResNet-18; this is a ResNet-{}",
        path.display(),
        layers(found)
    );
    convert_pose_resnet(&mut f, out)?;
    Ok(f)
}

fn layers(d: ResnetLayers) -> &'static str {
    match d {
        ResnetLayers::R18 => "18",
        ResnetLayers::R34 => "34",
        ResnetLayers::R50 => "50",
        ResnetLayers::R101 => "101",
        ResnetLayers::R152 => "152",
    }
}

/// The state dict of a torch archive under the first of `keys` it has, or at its root; the
/// one that holds `probe` is taken.
fn open_state_dict(path: &Path, keys: &[&str], probe: &str) -> Result<Pth> {
    for key in keys {
        if let Ok(f) = Pth::open_at(path, Some(key))
            && f.has(probe)
        {
            return Ok(f);
        }
    }
    let f = Pth::open(path)?;
    ensure!(
        f.has(probe),
        "{}: no '{probe}' at the root or under {keys:?}: not this kind of checkpoint (holds {})",
        path.display(),
        super::checkpoint::join(f.keys().into_iter())
    );
    Ok(f)
}

/// torchvision's ResNet-18 as the pose encoder on two stacked frames: Monodepth2's
/// `resnet_multiimage_input` repeats `conv1`'s ImageNet filter over both frames and halves it.
fn convert_pose_resnet(f: &mut Pth, out: &mut Converted) -> Result<()> {
    let key = "conv1.weight";
    let (shape, w) = f.take(key)?;
    let [o, i, kh, kw] = shape[..] else { bail!("{}: '{key}' has shape {shape:?}", f.name()) };
    let plane = i * kh * kw;
    let mut doubled = Vec::with_capacity(2 * w.len());
    for filter in w.chunks_exact(plane) {
        for _ in 0..2 {
            doubled.extend(filter.iter().map(|v| v / 2.0));
        }
    }
    out.push("pose.encoder.conv1.weight".into(), f, key, vec![o, 2 * i, kh, kw], doubled);
    // The rest as any ResNet-18 (conv1 is already taken: convert_resnet must not take it again).
    convert_resnet_after_conv1(f, out)?;
    f.ignore(|k| k.starts_with("fc."));
    Ok(())
}

fn convert_resnet_after_conv1(f: &mut Pth, out: &mut Converted) -> Result<()> {
    super::monodepth2::convert_resnet_body(f, ResnetLayers::R18, "", "pose.encoder", out)
}

/// timm's ViT state dict under our names, the position embedding resampled to the grid of
/// `size`; `vit.prefix_tokens` becomes 2 when the file has DeiT's distillation token.
fn convert_vit(f: &mut Pth, vit: &mut VitConfig, size: [usize; 2], out: &mut Converted) -> Result<()> {
    let to = "depth.encoder.Vit";
    let pe = f.shape("patch_embed.proj.weight")?;
    ensure!(
        pe == [vit.embed_dim, 3, vit.patch_size, vit.patch_size],
        "{}: 'patch_embed.proj.weight' has shape {pe:?}, expected [{}, 3, {p}, {p}]",
        f.name(),
        vit.embed_dim,
        p = vit.patch_size
    );
    let depth = f.count("blocks.", ".norm1.weight");
    ensure!(depth == vit.depth, "{}: {depth} blocks, expected {}", f.name(), vit.depth);
    vit.prefix_tokens = if f.has("dist_token") { 2 } else { 1 };
    out.conv(f, "patch_embed.proj", &format!("{to}.patch_embed"))?;
    out.plain(f, "cls_token", &format!("{to}.cls_token"))?;
    if vit.prefix_tokens == 2 {
        out.plain(f, "dist_token", &format!("{to}.dist_token"))?;
    }
    let (shape, pos) = f.take("pos_embed")?;
    let c = vit.embed_dim;
    ensure!(shape.len() == 3 && shape[2] == c, "{}: 'pos_embed' has shape {shape:?}", f.name());
    let old_tokens = shape[1] - vit.prefix_tokens;
    let side = (old_tokens as f64).sqrt().round() as usize;
    ensure!(side * side == old_tokens, "{}: 'pos_embed' has {old_tokens} patch positions, not a square grid", f.name());
    let new = [size[0] / vit.patch_size, size[1] / vit.patch_size];
    let resampled = resample_pos_embed(&pos, c, vit.prefix_tokens, [side, side], new);
    out.push(format!("{to}.pos_embed"), f, "pos_embed", vec![1, vit.prefix_tokens + new[0] * new[1], c], resampled);
    for i in 0..depth {
        let (p, q) = (format!("blocks.{i}"), format!("{to}.blocks.{i}"));
        out.layer_norm(f, &format!("{p}.norm1"), &format!("{q}.norm1"))?;
        out.linear(f, &format!("{p}.attn.qkv"), &format!("{q}.qkv"))?;
        out.linear(f, &format!("{p}.attn.proj"), &format!("{q}.proj"))?;
        out.layer_norm(f, &format!("{p}.norm2"), &format!("{q}.norm2"))?;
        out.linear(f, &format!("{p}.mlp.fc1"), &format!("{q}.fc1"))?;
        out.linear(f, &format!("{p}.mlp.fc2"), &format!("{q}.fc2"))?;
    }
    out.layer_norm(f, "norm", &format!("{to}.norm"))?;
    f.ignore(|k| k.starts_with("head.") || k.starts_with("head_dist."));
    Ok(())
}

/// timm's `resample_abs_pos_embed`: the prefix tokens kept, the `old` grid of `c`-channel
/// position vectors resized to `new` with PyTorch's `interpolate(mode='bicubic',
/// antialias=True, align_corners=False)`. `pos` `[prefix + old_h * old_w, c]` row-major.
pub fn resample_pos_embed(pos: &[f32], c: usize, prefix: usize, old: [usize; 2], new: [usize; 2]) -> Vec<f32> {
    let (head, grid) = pos.split_at(prefix * c);
    let rows = aa_bicubic_weights(old[0], new[0]);
    let cols = aa_bicubic_weights(old[1], new[1]);
    // Width first, then height (as PyTorch's separable antialiased kernel).
    let mut across = vec![0f32; old[0] * new[1] * c];
    for y in 0..old[0] {
        for (x, (start, w)) in cols.iter().enumerate() {
            let dst = &mut across[(y * new[1] + x) * c..][..c];
            for (k, wk) in w.iter().enumerate() {
                let src = &grid[(y * old[1] + start + k) * c..][..c];
                dst.iter_mut().zip(src).for_each(|(d, s)| *d += wk * s);
            }
        }
    }
    let mut out = head.to_vec();
    out.resize(head.len() + new[0] * new[1] * c, 0.0);
    let body = &mut out[head.len()..];
    for (y, (start, w)) in rows.iter().enumerate() {
        for x in 0..new[1] {
            let dst = &mut body[(y * new[1] + x) * c..][..c];
            for (k, wk) in w.iter().enumerate() {
                let src = &across[((start + k) * new[1] + x) * c..][..c];
                dst.iter_mut().zip(src).for_each(|(d, s)| *d += wk * s);
            }
        }
    }
    out
}

/// Per output index: the first input index and the normalised weights of PyTorch's
/// antialiased bicubic (PIL's filter, a = -0.5, its support widened by the downscale factor).
fn aa_bicubic_weights(input: usize, output: usize) -> Vec<(usize, Vec<f32>)> {
    let cubic = |x: f64| {
        let a = -0.5;
        let x = x.abs();
        if x < 1.0 {
            ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
        } else if x < 2.0 {
            (((x - 5.0) * x + 8.0) * x - 4.0) * a
        } else {
            0.0
        }
    };
    let scale = input as f64 / output as f64;
    let support = 2.0 * scale.max(1.0);
    let invscale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    (0..output)
        .map(|i| {
            let center = scale * (i as f64 + 0.5);
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(input as i64) as usize;
            let w: Vec<f64> = (xmin..xmax).map(|j| cubic((j as f64 - center + 0.5) * invscale)).collect();
            let total: f64 = w.iter().sum();
            (xmin, w.iter().map(|v| (v / total) as f32).collect())
        })
        .collect()
}
