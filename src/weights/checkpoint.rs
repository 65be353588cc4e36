//! Our own checkpoints: safetensors in burn's layout with the [`NetConfig`] in the metadata
//! under [`META_KEY`], written atomically; loading checks that every tensor fits.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::Path;

use anyhow::{Context, Result, ensure};
use burn::store::{ApplyResult, ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;

use crate::model::network::{NetConfig, Networks};

/// Safetensors metadata key holding the [`NetConfig`] as JSON.
pub const META_KEY: &str = "swindepth";

/// Metadata key of a checkpoint that holds only some networks (pretrained encoders from
/// `import` or `pretrain`): a JSON list of the path prefixes it holds, e.g.
/// `["depth.encoder.", "pose.encoder."]`. Such a file initialises training
/// (`--weights-init`); it is not a model to predict with.
pub const PARTS_KEY: &str = "swindepth_parts";

/// Metadata key of the depth range `[min, max]` in metres (JSON) that the sigmoid disparity
/// decodes to (`disp_to_depth`): the range the model was trained with (`--min-depth`,
/// `--max-depth`). A checkpoint without it (older ones, imports) decodes with Monodepth2's
/// 0.1 to 100.
pub const RANGE_KEY: &str = "swindepth_depth_range";

/// Writes `nets` and `config` to `path` (temporary file + rename) with Monodepth2's depth
/// range ([`save_trained`] with [`DEPTH_RANGE`](crate::geometry::DEPTH_RANGE)).
pub fn save(path: &Path, nets: &Networks, config: &NetConfig) -> Result<()> {
    save_trained(path, nets, config, crate::geometry::DEPTH_RANGE)
}

/// Writes `nets`, `config` and the depth range `(min, max)` its disparities decode to
/// ([`RANGE_KEY`]) to `path` (temporary file + rename): the model, without the training-time
/// parts: the learned intrinsics (the run's `intrinsics.json` holds them) and the feature
/// network of the feature-metric loss.
pub fn save_trained(path: &Path, nets: &Networks, config: &NetConfig, depth_range: (f32, f32)) -> Result<()> {
    let store = SafetensorsStore::from_bytes(None)
        .metadata(META_KEY, serde_json::to_string(config)?)
        .metadata(RANGE_KEY, serde_json::to_string(&[depth_range.0, depth_range.1])?);
    let model = Networks { intrinsics: None, features: None, mask: None, ..nets.clone() };
    write_store(path, &model, store)
}

/// The depth range `(min, max)` in metres a checkpoint's disparities decode to: its
/// [`RANGE_KEY`], else Monodepth2's 0.1 to 100. A stored range that is not two finite numbers
/// with `0 < min < max` is an error naming the file.
pub fn read_depth_range(path: &Path) -> Result<(f32, f32)> {
    let meta = read_metadata(path)?;
    let Some(json) = meta.get(RANGE_KEY) else { return Ok(crate::geometry::DEPTH_RANGE) };
    let v: Vec<f32> = serde_json::from_str(json)
        .with_context(|| format!("{}: the '{RANGE_KEY}' metadata is not a list of two numbers", path.display()))?;
    ensure!(
        v.len() == 2 && v.iter().all(|x| x.is_finite()) && v[0] > 0.0 && v[0] < v[1],
        "{}: the '{RANGE_KEY}' metadata {json} is not a depth range [min, max] with 0 < min < max",
        path.display()
    );
    Ok((v[0], v[1]))
}

/// Serialises `nets` through `store` (its metadata and filter) and writes the file atomically.
fn write_store(path: &Path, nets: &Networks, mut store: SafetensorsStore) -> Result<()> {
    nets.save_into(&mut store).map_err(|e| anyhow::anyhow!("{}: serialising the weights: {e}", path.display()))?;
    let bytes = store.get_bytes().map_err(|e| anyhow::anyhow!("{}: serialising the weights: {e}", path.display()))?;
    crate::io::write_bytes_atomic(path, &bytes)
}

/// Writes only the tensors of `nets` under `prefixes` (e.g. `"depth.encoder."`), with
/// `config` and the prefixes in the metadata ([`PARTS_KEY`]); temporary file + rename.
pub fn save_parts(path: &Path, nets: &Networks, config: &NetConfig, prefixes: &[&str]) -> Result<()> {
    ensure!(!prefixes.is_empty(), "{}: no part to save", path.display());
    let patterns: Vec<String> = prefixes.iter().map(|p| format!("^{}", regex_escape(p))).collect();
    let store = SafetensorsStore::from_bytes(None)
        .metadata(META_KEY, serde_json::to_string(config)?)
        .metadata(PARTS_KEY, serde_json::to_string(prefixes)?)
        .with_regexes(patterns);
    write_store(path, nets, store)
}

fn regex_escape(s: &str) -> String {
    s.chars().flat_map(|c| if c.is_ascii_alphanumeric() || c == '_' { vec![c] } else { vec!['\\', c] }).collect()
}

/// The run's ViT takes the distillation token of a pretrained parts file made for the same
/// ViT: an import of a distilled DeiT (`deit_base_distilled_patch16_224`) holds it beside the
/// class token, and `--model deit-b-unet` then trains with both (the patch features depend on
/// them through attention). Returns whether `config` changed. Whole checkpoints, other
/// encoders and any other difference are left to [`load_into`]'s checks.
pub fn adopt_prefix_tokens(path: &Path, config: &mut NetConfig) -> Result<bool> {
    use crate::model::network::EncoderConfig;
    if read_parts(path)?.is_none() {
        return Ok(false);
    }
    let file = read_config(path)?;
    match (&mut config.encoder, file.encoder) {
        (EncoderConfig::Vit(run), EncoderConfig::Vit(held))
            if run.prefix_tokens == 1
                && held.prefix_tokens == 2
                && crate::model::vit::VitConfig { prefix_tokens: run.prefix_tokens, ..held.clone() } == *run =>
        {
            run.prefix_tokens = held.prefix_tokens;
            Ok(true)
        }
        _ => Ok(false),
    }
}

/// The parts a checkpoint holds: `None` for a whole model, else the path prefixes
/// ([`PARTS_KEY`]).
pub fn read_parts(path: &Path) -> Result<Option<Vec<String>>> {
    let meta = read_metadata(path)?;
    meta.get(PARTS_KEY)
        .map(|json| {
            serde_json::from_str(json)
                .with_context(|| format!("{}: the '{PARTS_KEY}' metadata is not a list of prefixes", path.display()))
        })
        .transpose()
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
    config.check().with_context(|| format!("{}: invalid configuration", path.display()))?;
    Ok(config)
}

/// Builds the networks a checkpoint describes and loads every tensor into them.
pub fn load(path: &Path, device: &Device) -> Result<(NetConfig, Networks)> {
    let config = read_config(path)?;
    config.check_memory(1, None, &path.display().to_string())?;
    if let Some(parts) = read_parts(path)? {
        anyhow::bail!(
            "{}: holds only pretrained weights ({}), not a whole model: start a training from it with \
             `train --weights-init`",
            path.display(),
            parts.join(", ")
        );
    }
    let mut nets = config.init(device)?;
    let mut store = SafetensorsStore::from_file(path).allow_partial(true).validate(true);
    let result = nets.load_from(&mut store).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    check_applied(&path.display().to_string(), &result, &|_| None)?;
    check_finite(path, &nets)?;
    Ok((config, nets))
}

/// Refuses weights holding a NaN or an infinity (they would give NaN depth maps), naming
/// the file and the tensor.
pub fn check_finite(path: &Path, nets: &Networks) -> Result<()> {
    if let Some((tensor, n)) = crate::model::first_non_finite(nets) {
        anyhow::bail!("{}: tensor '{tensor}' holds {n} non-finite values (NaN or infinity)", path.display());
    }
    Ok(())
}

/// Which part of a checkpoint `--weights-init` takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitPart {
    /// Depth encoder only.
    Encoder,
    /// Every network in the file.
    All,
}

/// Loads part of a checkpoint into existing networks (`--weights-init`); the architecture of
/// that part must match. A file of pretrained parts ([`save_parts`]) gives those parts (all of them for
/// [`InitPart::All`]), each of which must be complete.
pub fn load_into(path: &Path, nets: &mut Networks, part: InitPart) -> Result<()> {
    read_config(path)?;
    let held = read_parts(path)?;
    let mut store = SafetensorsStore::from_file(path).allow_partial(true).validate(true);
    if part == InitPart::Encoder {
        store = store.with_regex(r"^depth\.encoder\.");
    }
    let result = nets.load_from(&mut store).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    ensure!(result.errors.is_empty(), "{}: {}", path.display(), join(result.errors.iter().map(|e| e.to_string())));
    let wanted = |p: &str| match (part, &held) {
        (InitPart::Encoder, _) => p.starts_with("depth.encoder."),
        (InitPart::All, None) => true,
        (InitPart::All, Some(parts)) => parts.iter().any(|q| p.starts_with(q.as_str())),
    };
    let missing: Vec<_> = result.missing.iter().map(|(p, _)| p.clone()).filter(|p| wanted(p)).collect();
    ensure!(missing.is_empty(), "{}: the checkpoint lacks {}", path.display(), join(missing.into_iter()));
    if held.is_some() {
        // Pretrained parts are imported for one architecture: a tensor the network lacks
        // (a distillation token, a pose encoder for a run without one) means another.
        let unused: Vec<_> = result.unused.iter().filter(|p| wanted(p)).cloned().collect();
        ensure!(
            unused.is_empty(),
            "{}: tensors these networks do not have (imported for another architecture?): {}",
            path.display(),
            join(unused.into_iter())
        );
    }
    ensure!(!result.applied.is_empty(), "{}: no tensor applies to these networks", path.display());
    check_finite(path, nets)
}

pub(super) fn join(items: impl Iterator<Item = String>) -> String {
    let items: Vec<String> = items.collect();
    let n = items.len();
    let mut s = items.into_iter().take(8).collect::<Vec<_>>().join(", ");
    if n > 8 {
        s.push_str(&format!(" and {} more", n - 8));
    }
    s
}

/// Turns an [`ApplyResult`] into an error naming what is missing, extra or mis-shaped;
/// `what` names the files applied, `source` the file and the tensor behind one of our paths
/// (where it knows them), so that each error names the file it comes from.
pub(super) fn check_applied(
    what: &str,
    result: &ApplyResult,
    source: &dyn Fn(&str) -> Option<(String, String)>,
) -> Result<()> {
    let named = |p: &str| source(p).unwrap_or_else(|| (what.to_string(), p.to_string()));
    if let Some(burn::store::ApplyError::ShapeMismatch { path, expected, found }) = result.errors.first() {
        let (file, tensor) = named(path);
        anyhow::bail!(
            "{file}: tensor '{tensor}' has shape {:?} where the network needs {:?}{}",
            found.as_slice(),
            expected.as_slice(),
            if result.errors.len() > 1 { format!(" ({} more errors)", result.errors.len() - 1) } else { String::new() }
        );
    }
    ensure!(result.errors.is_empty(), "{what}: {}", join(result.errors.iter().map(|e| e.to_string())));
    ensure!(
        result.missing.is_empty(),
        "{what}: missing tensors {}",
        join(result.missing.iter().map(|(p, _)| p.clone()))
    );
    if let Some(first) = result.unused.first() {
        let (file, _) = named(first);
        let from_file: Vec<String> =
            result.unused.iter().filter_map(|p| source(p).filter(|(f, _)| *f == file).map(|(_, t)| t)).collect();
        let list = if from_file.is_empty() { join(result.unused.iter().cloned()) } else { join(from_file.into_iter()) };
        anyhow::bail!("{file}: tensors the network does not have: {list}");
    }
    Ok(())
}
