//! The official SwinDepth layout: `H_Transformer` (`encoder.pth`) and DCMNet (`depth.pth`),
//! their configuration inferred from names and shapes and their tensors renamed to ours.

use anyhow::{Result, bail, ensure};

use super::pth::{Converted, Pth};
use crate::model::dcmnet::DcmConfig;
use crate::model::swin::{SwinConfig, relative_position_index};

/// The encoder configuration of an `H_Transformer` state dict.
pub fn infer_swin(f: &Pth) -> Result<SwinConfig> {
    let pe = f.shape("patch_embed.proj.weight")?;
    ensure!(
        pe.len() == 4 && pe[1] == 3 && pe[2] == 2 && pe[3] == 2,
        "{}: 'patch_embed.proj.weight' has shape {pe:?}, expected [C, 3, 2, 2] (2x2 patches)",
        f.name()
    );
    let embed_dim = pe[0];
    let stages = f.count("layers.", ".blocks.0.norm1.weight");
    ensure!(stages > 0, "{}: no 'layers.0.blocks.0' tensors: not an H_Transformer encoder", f.name());
    let mut depths = Vec::new();
    let mut num_heads = Vec::new();
    let mut window = None;
    for i in 0..stages {
        depths.push(f.count(&format!("layers.{i}.blocks."), ".norm1.weight"));
        let table = f.shape(&format!("layers.{i}.blocks.0.attn.relative_position_bias_table"))?;
        ensure!(table.len() == 2, "{}: layers.{i} bias table has shape {table:?}", f.name());
        let side = (table[0] as f64).sqrt().round() as usize;
        ensure!(side * side == table[0] && side % 2 == 1, "{}: layers.{i} bias table rows {}", f.name(), table[0]);
        let w = side.div_ceil(2);
        ensure!(window.is_none_or(|x| x == w), "{}: stages use different window sizes", f.name());
        window = Some(w);
        num_heads.push(table[1]);
    }
    let fc1 = f.shape("layers.0.blocks.0.mlp.fc1.weight")?;
    Ok(SwinConfig {
        embed_dim,
        depths,
        num_heads,
        window_size: window.expect("at least one stage"),
        mlp_ratio: fc1[0] as f64 / embed_dim as f64,
        drop_path_rate: SwinConfig::swindepth().drop_path_rate,
    })
}

/// Options an import cannot infer from the weights.
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    /// DCMNet without the top-down addition (the ablation; it has no weights of its own).
    pub no_top_down: bool,
}

/// The DCMNet configuration of a `depth.pth` on that encoder.
pub fn infer_dcmnet(f: &Pth, swin: &SwinConfig, opts: &ImportOptions) -> Result<DcmConfig> {
    let channels = f.shape("lateral_convs.0.conv.weight")?[0];
    let pools = f.count("psp_modules.", ".1.conv.weight");
    let pool_scales = match pools {
        0 => vec![],
        4 => vec![1, 2, 3, 6],
        n => bail!("{}: {n} PPM branches; only the official four (pool 1, 2, 3, 6) can be inferred", f.name()),
    };
    let b0 = f.shape("fpn_bottleneck.0.conv.weight")?;
    let levels = swin.depths.len();
    let dense = match b0[1] {
        c if c == levels * channels => true,
        c if c == channels => false,
        c => bail!(
            "{}: 'fpn_bottleneck.0.conv.weight' takes {c} channels, neither {channels} nor {}",
            f.name(),
            levels * channels
        ),
    };
    Ok(DcmConfig {
        in_channels: swin.num_features(),
        channels,
        pool_scales,
        ppm: pools > 0,
        top_down: !opts.no_top_down,
        dense,
    })
}

/// Renames the encoder's tensors (checking the stored relative position index).
pub fn convert_swin(f: &mut Pth, cfg: &SwinConfig, out: &mut Converted) -> Result<()> {
    let to = "depth.encoder.Swin";
    out.conv(f, "patch_embed.proj", &format!("{to}.patch_embed"))?;
    out.layer_norm(f, "patch_embed.norm", &format!("{to}.patch_norm"))?;
    let index = relative_position_index(cfg.window_size);
    for (i, &depth) in cfg.depths.iter().enumerate() {
        for j in 0..depth {
            let (p, q) = (format!("layers.{i}.blocks.{j}"), format!("{to}.stages.{i}.blocks.{j}"));
            out.layer_norm(f, &format!("{p}.norm1"), &format!("{q}.norm1"))?;
            out.linear(f, &format!("{p}.attn.qkv"), &format!("{q}.attn.qkv"))?;
            out.linear(f, &format!("{p}.attn.proj"), &format!("{q}.attn.proj"))?;
            out.plain(f, &format!("{p}.attn.relative_position_bias_table"), &format!("{q}.attn.bias_table"))?;
            let key = format!("{p}.attn.relative_position_index");
            if f.has(&key) {
                let (_, stored) = f.take_i64(&key)?;
                ensure!(stored == index, "{}: '{key}' differs from the standard relative position index", f.name());
            }
            out.layer_norm(f, &format!("{p}.norm2"), &format!("{q}.norm2"))?;
            out.linear(f, &format!("{p}.mlp.fc1"), &format!("{q}.fc1"))?;
            out.linear(f, &format!("{p}.mlp.fc2"), &format!("{q}.fc2"))?;
        }
        if i + 1 < cfg.depths.len() {
            let (p, q) = (format!("layers.{i}.downsample"), format!("{to}.stages.{i}.downsample"));
            out.layer_norm(f, &format!("{p}.norm"), &format!("{q}.norm"))?;
            out.linear(f, &format!("{p}.reduction"), &format!("{q}.reduction"))?;
        }
        out.layer_norm(f, &format!("norm{i}"), &format!("{to}.out_norms.{i}"))?;
    }
    Ok(())
}

/// Renames DCMNet's tensors.
pub fn convert_dcmnet(f: &mut Pth, cfg: &DcmConfig, out: &mut Converted) -> Result<()> {
    let to = "depth.decoder.Dcmnet";
    let levels = cfg.in_channels.len();
    for i in 0..levels - 1 {
        out.conv_module(f, &format!("lateral_convs.{i}"), &format!("{to}.laterals.{i}"))?;
        out.conv_module(f, &format!("fpn_convs.{i}"), &format!("{to}.fpn_convs.{i}"))?;
    }
    if cfg.ppm {
        for k in 0..cfg.pool_scales.len() {
            out.conv_module(f, &format!("psp_modules.{k}.1"), &format!("{to}.top.Ppm.pools.{k}"))?;
        }
        out.conv_module(f, "bottleneck", &format!("{to}.top.Ppm.bottleneck"))?;
    } else {
        out.conv_module(f, &format!("lateral_convs.{}", levels - 1), &format!("{to}.top.Lateral"))?;
    }
    for s in 0..levels {
        out.conv_module(f, &format!("fpn_bottleneck.{s}"), &format!("{to}.fpn_bottleneck.{s}"))?;
        out.conv(f, &format!("last_layer.{s}"), &format!("{to}.last_layer.{s}"))?;
    }
    Ok(())
}
