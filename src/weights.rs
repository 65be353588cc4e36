//! Weight files: our own checkpoints (safetensors in burn's layout, the [`NetConfig`] in the
//! metadata under [`META_KEY`]) and the import of the official PyTorch checkpoints of
//! SwinDepth (`encoder.pth`, `depth.pth`, `pose_encoder.pth`, `pose.pth`) and Monodepth2.
//!
//! An import reads every tensor of the PyTorch files, renames it to our module path (Linear
//! weights transposed to burn's `[in, out]`, LayerNorm/BatchNorm `weight`/`bias` to
//! `gamma`/`beta`), infers the configuration from names and shapes, and applies the result to
//! a network built from that configuration. A tensor the network lacks, one the files lack,
//! or one of the wrong shape is an error naming it.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use burn::store::pytorch_reader::{self, PickleValue, PytorchReader};
use burn::store::{ApplyResult, ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Device, TensorData};

use crate::model::dcmnet::DcmConfig;
use crate::model::network::{DecoderConfig, EncoderConfig, NetConfig, Networks};
use crate::model::resnet::ResnetDepth;
use crate::model::swin::{SwinConfig, relative_position_index};

/// Safetensors metadata key holding the [`NetConfig`] as JSON.
pub const META_KEY: &str = "swindepth";

/// Writes `nets` and `config` to `path` (temporary file + rename).
pub fn save(path: &Path, nets: &Networks, config: &NetConfig) -> Result<()> {
    let mut store = SafetensorsStore::from_bytes(None).metadata(META_KEY, serde_json::to_string(config)?);
    nets.save_into(&mut store).map_err(|e| anyhow::anyhow!("{}: serialising the weights: {e}", path.display()))?;
    let bytes = store.get_bytes().map_err(|e| anyhow::anyhow!("{}: serialising the weights: {e}", path.display()))?;
    crate::io::write_bytes_atomic(path, &bytes)
}

/// The metadata of a safetensors file (its JSON header's `__metadata__`).
pub fn read_metadata(path: &Path) -> Result<BTreeMap<String, String>> {
    let mut f = File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).with_context(|| format!("{}: not a safetensors file (too short)", path.display()))?;
    let len = u64::from_le_bytes(len);
    let size = f.metadata()?.len();
    ensure!(len > 1 && len + 8 <= size, "{}: not a safetensors file (header length {len})", path.display());
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header)?;
    let header: serde_json::Value = serde_json::from_slice(&header)
        .with_context(|| format!("{}: not a safetensors file (header is not JSON)", path.display()))?;
    let meta = header.get("__metadata__").cloned().unwrap_or_default();
    Ok(serde_json::from_value(meta).unwrap_or_default())
}

/// The configuration stored in one of our checkpoints.
pub fn read_config(path: &Path) -> Result<NetConfig> {
    let meta = read_metadata(path)?;
    let json = meta.get(META_KEY).with_context(|| {
        format!(
            "{}: not a swindepth checkpoint (no '{META_KEY}' metadata); official .pth files go through \
             `swindepth import` first",
            path.display()
        )
    })?;
    let config: NetConfig = serde_json::from_str(json)
        .with_context(|| format!("{}: the '{META_KEY}' metadata is not a valid configuration", path.display()))?;
    config.validate().with_context(|| format!("{}: invalid configuration", path.display()))?;
    Ok(config)
}

/// Builds the networks a checkpoint describes and loads every tensor into them.
pub fn load(path: &Path, device: &Device) -> Result<(NetConfig, Networks)> {
    let config = read_config(path)?;
    let mut nets = config.init(device)?;
    let mut store = SafetensorsStore::from_file(path).allow_partial(true).validate(true);
    let result = nets.load_from(&mut store).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    check_applied(path, &result, &|p| p.to_string())?;
    Ok((config, nets))
}

/// Which part of a checkpoint `--weights-init` takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitPart {
    /// Depth encoder only.
    Encoder,
    /// Every network in the file.
    All,
}

/// Loads part of a checkpoint into existing networks (`--weights-init`); the architecture of
/// that part must match.
pub fn load_into(path: &Path, nets: &mut Networks, part: InitPart) -> Result<()> {
    read_config(path)?;
    let mut store = SafetensorsStore::from_file(path).allow_partial(true).validate(true);
    if part == InitPart::Encoder {
        store = store.with_regex(r"^depth\.encoder\.");
    }
    let result = nets.load_from(&mut store).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    ensure!(result.errors.is_empty(), "{}: {}", path.display(), join(result.errors.iter().map(|e| e.to_string())));
    let wanted = |p: &str| part == InitPart::All || p.starts_with("depth.encoder.");
    let missing: Vec<_> = result.missing.iter().map(|(p, _)| p.clone()).filter(|p| wanted(p)).collect();
    ensure!(missing.is_empty(), "{}: the checkpoint lacks {}", path.display(), join(missing.into_iter()));
    ensure!(!result.applied.is_empty(), "{}: no tensor applies to these networks", path.display());
    Ok(())
}

fn join(items: impl Iterator<Item = String>) -> String {
    let items: Vec<String> = items.collect();
    let n = items.len();
    let mut s = items.into_iter().take(8).collect::<Vec<_>>().join(", ");
    if n > 8 {
        s.push_str(&format!(" and {} more", n - 8));
    }
    s
}

/// Turns an [`ApplyResult`] into an error naming what is missing, extra or mis-shaped;
/// `source` names the file tensor behind one of our paths.
fn check_applied(path: &Path, result: &ApplyResult, source: &dyn Fn(&str) -> String) -> Result<()> {
    ensure!(
        result.errors.is_empty(),
        "{}: {}",
        path.display(),
        join(result.errors.iter().map(|e| match e {
            burn::store::ApplyError::ShapeMismatch { path, expected, found } => format!(
                "tensor '{}' has shape {:?} where the network needs {:?}",
                source(path),
                found.as_slice(),
                expected.as_slice()
            ),
            other => other.to_string(),
        }))
    );
    ensure!(
        result.missing.is_empty(),
        "{}: missing tensors {}",
        path.display(),
        join(result.missing.iter().map(|(p, _)| p.clone()))
    );
    ensure!(
        result.unused.is_empty(),
        "{}: tensors the network does not have: {}",
        path.display(),
        join(result.unused.iter().map(|p| source(p)))
    );
    Ok(())
}

/// One PyTorch checkpoint being converted: its tensors, its plain-int entries, and which
/// tensors the conversion has used (the rest are reported as extra).
struct Pth {
    path: PathBuf,
    tensors: HashMap<String, pytorch_reader::Tensor>,
    ints: HashMap<String, i64>,
    used: BTreeSet<String>,
}

impl Pth {
    fn open(path: &Path) -> Result<Self> {
        let reader = PytorchReader::new(path)
            .map_err(|e| anyhow::anyhow!("{}: not a readable PyTorch checkpoint: {e}", path.display()))?;
        let strip = |k: &str| k.strip_prefix("module.").unwrap_or(k).to_string();
        let tensors = reader.into_tensors().into_iter().map(|(k, v)| (strip(&k), v)).collect();
        let mut ints = HashMap::new();
        if let Ok(PickleValue::Dict(d)) = PytorchReader::read_pickle_data(path, None) {
            for (k, v) in d {
                if let PickleValue::Int(i) = v {
                    ints.insert(strip(&k), i);
                }
            }
        }
        Ok(Self { path: path.to_path_buf(), tensors, ints, used: BTreeSet::new() })
    }

    fn name(&self) -> String {
        self.path.display().to_string()
    }

    fn has(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    fn shape(&self, key: &str) -> Result<Vec<usize>> {
        Ok(self.tensors.get(key).with_context(|| format!("{}: missing tensor '{key}'", self.name()))?.shape().to_vec())
    }

    /// Counts `prefix{i}suffix` keys for i = 0, 1, ... until one is absent.
    fn count(&self, prefix: &str, suffix: &str) -> usize {
        (0..).take_while(|i| self.has(&format!("{prefix}{i}{suffix}"))).count()
    }

    /// A floating tensor as f32, marked used.
    fn take(&mut self, key: &str) -> Result<(Vec<usize>, Vec<f32>)> {
        let t = self.tensors.get(key).with_context(|| format!("{}: missing tensor '{key}'", self.name()))?;
        let bytes = t.read().with_context(|| format!("{}: reading '{key}'", self.name()))?;
        let values: Vec<f32> = match t.dtype() {
            pytorch_reader::DType::F32 => {
                bytes.chunks_exact(4).map(|c| f32::from_ne_bytes(c.try_into().expect("4 bytes"))).collect()
            }
            pytorch_reader::DType::F64 => {
                bytes.chunks_exact(8).map(|c| f64::from_ne_bytes(c.try_into().expect("8 bytes")) as f32).collect()
            }
            pytorch_reader::DType::F16 => {
                bytes.chunks_exact(2).map(|c| half_to_f32(u16::from_ne_bytes(c.try_into().expect("2 bytes")))).collect()
            }
            other => bail!("{}: tensor '{key}' has dtype {other:?}, expected a float type", self.name()),
        };
        self.used.insert(key.to_string());
        Ok((t.shape().to_vec(), values))
    }

    /// An int64 tensor, marked used.
    fn take_i64(&mut self, key: &str) -> Result<(Vec<usize>, Vec<i64>)> {
        let t = self.tensors.get(key).with_context(|| format!("{}: missing tensor '{key}'", self.name()))?;
        ensure!(t.dtype() == pytorch_reader::DType::I64, "{}: tensor '{key}' is not int64", self.name());
        let bytes = t.read().with_context(|| format!("{}: reading '{key}'", self.name()))?;
        self.used.insert(key.to_string());
        Ok((t.shape().to_vec(), bytes.chunks_exact(8).map(|c| i64::from_ne_bytes(c.try_into().expect("8"))).collect()))
    }

    /// Marks the `num_batches_tracked` counters (PyTorch BatchNorm bookkeeping) and keys with
    /// `prefix` (e.g. the unused classifier `fc.`) as used.
    fn ignore(&mut self, pred: impl Fn(&str) -> bool) {
        let keys: Vec<String> = self.tensors.keys().filter(|k| pred(k)).cloned().collect();
        self.used.extend(keys);
    }

    /// Error naming the tensors no mapping used.
    fn finish(mut self) -> Result<()> {
        self.ignore(|k| k.ends_with("num_batches_tracked"));
        let extra: Vec<String> = self.tensors.keys().filter(|k| !self.used.contains(*k)).cloned().collect();
        let mut extra = extra;
        extra.sort();
        ensure!(extra.is_empty(), "{}: unexpected tensors {}", self.name(), join(extra.into_iter()));
        Ok(())
    }
}

fn half_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as u32;
    let bits = match exp {
        0 if frac == 0 => sign,
        0 => {
            // subnormal: renormalise
            let mut e = -1;
            let mut f = frac;
            while f & 0x400 == 0 {
                f <<= 1;
                e -= 1;
            }
            sign | (((127 - 15 + 1 + e) as u32) << 23) | ((f & 0x3ff) << 13)
        }
        31 => sign | 0x7f80_0000 | (frac << 13),
        _ => sign | (((exp - 15 + 127) as u32) << 23) | (frac << 13),
    };
    f32::from_bits(bits)
}

/// Converted tensors in our layout, each remembering the file tensor it came from.
#[derive(Default)]
struct Converted {
    tensors: Vec<burn::store::burn_pack::Tensor>,
    origin: HashMap<String, String>,
}

impl Converted {
    fn push(&mut self, ours: String, file: &Pth, key: &str, shape: Vec<usize>, values: Vec<f32>) {
        self.origin.insert(ours.clone(), format!("{}: '{key}'", file.name()));
        self.tensors.push(burn::store::bridge::from_data(TensorData::new(values, shape), ours, None));
    }

    fn plain(&mut self, f: &mut Pth, key: &str, ours: &str) -> Result<()> {
        let (shape, v) = f.take(key)?;
        self.push(ours.to_string(), f, key, shape, v);
        Ok(())
    }

    /// Conv2d: `weight` and, when the file has it, `bias`.
    fn conv(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        self.plain(f, &format!("{from}.weight"), &format!("{to}.weight"))?;
        if f.has(&format!("{from}.bias")) {
            self.plain(f, &format!("{from}.bias"), &format!("{to}.bias"))?;
        }
        Ok(())
    }

    /// Linear: PyTorch's `[out, in]` weight transposed to burn's `[in, out]`.
    fn linear(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        let key = format!("{from}.weight");
        let (shape, v) = f.take(&key)?;
        ensure!(shape.len() == 2, "{}: '{key}' is not a matrix (shape {shape:?})", f.name());
        let (o, i) = (shape[0], shape[1]);
        let mut t = vec![0f32; v.len()];
        for r in 0..o {
            for c in 0..i {
                t[c * o + r] = v[r * i + c];
            }
        }
        self.push(format!("{to}.weight"), f, &key, vec![i, o], t);
        if f.has(&format!("{from}.bias")) {
            self.plain(f, &format!("{from}.bias"), &format!("{to}.bias"))?;
        }
        Ok(())
    }

    fn layer_norm(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        self.plain(f, &format!("{from}.weight"), &format!("{to}.gamma"))?;
        self.plain(f, &format!("{from}.bias"), &format!("{to}.beta"))
    }

    fn batch_norm(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        self.plain(f, &format!("{from}.weight"), &format!("{to}.gamma"))?;
        self.plain(f, &format!("{from}.bias"), &format!("{to}.beta"))?;
        self.plain(f, &format!("{from}.running_mean"), &format!("{to}.running_mean"))?;
        self.plain(f, &format!("{from}.running_var"), &format!("{to}.running_var"))
    }

    fn conv_module(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        self.conv(f, &format!("{from}.conv"), &format!("{to}.conv"))?;
        self.batch_norm(f, &format!("{from}.bn"), &format!("{to}.bn"))
    }

    /// Applies everything to `nets`, naming file tensors in errors.
    fn apply(self, nets: &mut Networks, what: &Path) -> Result<()> {
        let origin = self.origin;
        let result = nets.apply(self.tensors, None, None, false);
        check_applied(what, &result, &|p| origin.get(p).cloned().unwrap_or_else(|| p.to_string()))
    }
}

/// Which checkpoints an import reads.
pub struct ImportPaths<'a> {
    pub encoder: &'a Path,
    pub depth: &'a Path,
    pub pose_encoder: Option<&'a Path>,
    pub pose: Option<&'a Path>,
}

/// Checkpoint layouts `swindepth import` reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ImportFormat {
    /// dsshim0125/SwinDepth: `H_Transformer` encoder + DCMNet.
    Official,
    /// Monodepth2: ResNet encoder + U-Net `DepthDecoder`.
    Monodepth2,
}

/// Options an import cannot infer from the weights.
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    /// DCMNet without the top-down addition (the ablation; it has no weights of its own).
    pub no_top_down: bool,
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
        let v = *f.ints.get(k).with_context(|| format!("{}: no '{k}' entry (the input size)", f.name()))?;
        ensure!(v > 0, "{}: '{k}' is {v}", f.name());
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
    let config = NetConfig { encoder, decoder, height, width, pose: paths.pose.is_some(), pose_input_scale: 1 };
    config.validate().with_context(|| format!("{}: inferred configuration", paths.encoder.display()))?;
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
        ensure!(depth == ResnetDepth::R18, "{}: the pose encoder must be a ResNet-18", pe.name());
        convert_resnet(&mut pe, depth, "encoder.", "pose.encoder", &mut out)?;
        pe.ignore(|k| k.starts_with("encoder.fc."));
        convert_pose_decoder(&mut p, &mut out)?;
        files.push(pe);
        files.push(p);
    }
    for f in files {
        f.finish()?;
    }
    out.apply(&mut nets, paths.encoder)?;
    Ok((config, nets))
}

fn infer_swin(f: &Pth) -> Result<SwinConfig> {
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

fn infer_dcmnet(f: &Pth, swin: &SwinConfig, opts: &ImportOptions) -> Result<DcmConfig> {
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

fn convert_swin(f: &mut Pth, cfg: &SwinConfig, out: &mut Converted) -> Result<()> {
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

fn convert_dcmnet(f: &mut Pth, cfg: &DcmConfig, out: &mut Converted) -> Result<()> {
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

/// torchvision ResNet-18 or -50 under `prefix` (Monodepth2's `ResnetEncoder.encoder`), with
/// `channels` input channels (3, or 6 for the pose encoder).
fn infer_resnet(f: &Pth, prefix: &str, channels: usize) -> Result<ResnetDepth> {
    let c1 = f.shape(&format!("{prefix}conv1.weight"))?;
    ensure!(
        c1.len() == 4 && c1[1] == channels,
        "{}: '{prefix}conv1.weight' has shape {c1:?}, expected {channels} input channels",
        f.name()
    );
    let bottleneck = f.has(&format!("{prefix}layer1.0.conv3.weight"));
    let blocks: Vec<usize> = (1..=4).map(|l| f.count(&format!("{prefix}layer{l}."), ".conv1.weight")).collect();
    match (bottleneck, blocks.as_slice()) {
        (false, [2, 2, 2, 2]) => Ok(ResnetDepth::R18),
        (true, [3, 4, 6, 3]) => Ok(ResnetDepth::R50),
        _ => bail!(
            "{}: a ResNet with blocks {blocks:?}{}: only ResNet-18 and ResNet-50 are supported",
            f.name(),
            if bottleneck { " (bottleneck)" } else { "" }
        ),
    }
}

fn convert_resnet(f: &mut Pth, depth: ResnetDepth, from: &str, to: &str, out: &mut Converted) -> Result<()> {
    out.conv(f, &format!("{from}conv1"), &format!("{to}.conv1"))?;
    out.batch_norm(f, &format!("{from}bn1"), &format!("{to}.bn1"))?;
    let convs = if depth == ResnetDepth::R18 { 2 } else { 3 };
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
fn convert_unet(f: &mut Pth, levels: usize, out: &mut Converted) -> Result<()> {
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
fn convert_pose_decoder(f: &mut Pth, out: &mut Converted) -> Result<()> {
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
