//! PyTorch checkpoints being converted to our layout: [`Pth`] reads a torch zip archive (burn's
//! PyTorch reader) or a safetensors file (timm's hub format; float32/float64/float16/bfloat16)
//! and tracks which tensors a mapping used;
//! [`Converted`] collects the renamed tensors (Linear weights transposed to burn's
//! `[in, out]`, LayerNorm/BatchNorm `weight`/`bias` to `gamma`/`beta`) and applies them.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use burn::store::ModuleSnapshot;
use burn::store::pytorch_reader::{self, PickleValue, PytorchReader};
use burn::tensor::TensorData;

use super::checkpoint::{check_applied, join};
use crate::model::network::Networks;

/// One PyTorch checkpoint being converted: its tensors, its plain-int entries, and which
/// tensors the conversion has used (the rest are reported as extra).
pub struct Pth {
    path: PathBuf,
    tensors: HashMap<String, Stored>,
    /// Plain-int entries (the official `encoder.pth` stores `height` and `width`).
    pub ints: HashMap<String, i64>,
    /// The Python type of every other non-tensor entry at the top level (for errors that say
    /// what an entry is instead of the int it should be).
    pub others: HashMap<String, String>,
    used: BTreeSet<String>,
}

/// A tensor of the file: lazily read from a torch archive, or already read (safetensors).
enum Stored {
    Torch(pytorch_reader::Tensor),
    Raw { shape: Vec<usize>, dtype: pytorch_reader::DType, bytes: Vec<u8> },
}

impl Stored {
    fn shape(&self) -> &[usize] {
        match self {
            Stored::Torch(t) => t.shape(),
            Stored::Raw { shape, .. } => shape,
        }
    }

    fn dtype(&self) -> pytorch_reader::DType {
        match self {
            Stored::Torch(t) => t.dtype(),
            Stored::Raw { dtype, .. } => *dtype,
        }
    }

    fn read(&self) -> Result<Vec<u8>> {
        match self {
            Stored::Torch(t) => Ok(t.read()?.to_vec()),
            Stored::Raw { bytes, .. } => Ok(bytes.clone()),
        }
    }
}

impl Pth {
    /// The state dict of a torch archive (`.pth`, at its root) or a `.safetensors` file.
    pub fn open(path: &Path) -> Result<Self> {
        Self::open_at(path, None)
    }

    /// The state dict under the top-level `key` of a torch archive (e.g. `encoder` of the
    /// official ImageNet checkpoint, `model` of DeiT's), or at its root; a `.safetensors` file
    /// is read whole (it has no nesting).
    pub fn open_at(path: &Path, key: Option<&str>) -> Result<Self> {
        let strip = |k: &str| k.strip_prefix("module.").unwrap_or(k).to_string();
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("safetensors")) {
            let tensors = read_safetensors(path)?.into_iter().map(|(k, v)| (strip(&k), v)).collect();
            let (ints, others) = (HashMap::new(), HashMap::new());
            return Ok(Self { path: path.to_path_buf(), tensors, ints, others, used: BTreeSet::new() });
        }
        let reader = match key {
            None => PytorchReader::new(path),
            Some(k) => PytorchReader::with_top_level_key(path, k),
        }
        .map_err(|e| anyhow::anyhow!("{}: not a readable PyTorch checkpoint: {e}", path.display()))?;
        let tensors = reader.into_tensors().into_iter().map(|(k, v)| (strip(&k), Stored::Torch(v))).collect();
        let (mut ints, mut others) = (HashMap::new(), HashMap::new());
        if let Ok(PickleValue::Dict(d)) = PytorchReader::read_pickle_data(path, None) {
            for (k, v) in d {
                let kind = match v {
                    PickleValue::Int(i) => {
                        ints.insert(strip(&k), i);
                        continue;
                    }
                    PickleValue::None => "None".to_string(),
                    PickleValue::Bool(b) => format!("the bool {}", if b { "True" } else { "False" }),
                    PickleValue::Float(f) => format!("the float {f}"),
                    PickleValue::String(t) => format!("the string {t:?}"),
                    PickleValue::List(_) => "a list".to_string(),
                    PickleValue::Dict(_) => "a dict".to_string(),
                    PickleValue::Bytes(_) => "bytes".to_string(),
                    PickleValue::Unsupported(t) => format!("a {t}"),
                };
                others.insert(strip(&k), kind);
            }
        }
        Ok(Self { path: path.to_path_buf(), tensors, ints, others, used: BTreeSet::new() })
    }

    /// Every tensor name of the file.
    pub fn keys(&self) -> Vec<String> {
        let mut k: Vec<String> = self.tensors.keys().cloned().collect();
        k.sort();
        k
    }

    /// The file's path, for messages.
    pub fn name(&self) -> String {
        self.path.display().to_string()
    }

    /// Whether the file holds tensor `key`.
    pub fn has(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    /// The shape of tensor `key`; absent, an error naming the file and the key.
    pub fn shape(&self, key: &str) -> Result<Vec<usize>> {
        Ok(self.tensors.get(key).with_context(|| format!("{}: missing tensor '{key}'", self.name()))?.shape().to_vec())
    }

    /// Counts `prefix{i}suffix` keys for i = 0, 1, ... until one is absent.
    pub fn count(&self, prefix: &str, suffix: &str) -> usize {
        (0..).take_while(|i| self.has(&format!("{prefix}{i}{suffix}"))).count()
    }

    /// A floating tensor as f32, marked used.
    pub fn take(&mut self, key: &str) -> Result<(Vec<usize>, Vec<f32>)> {
        let t = self.tensors.get(key).with_context(|| format!("{}: missing tensor '{key}'", self.name()))?;
        let bytes = t.read().with_context(|| format!("{}: reading '{key}'", self.name()))?;
        let expected: usize = t.shape().iter().product::<usize>() * t.dtype().size();
        ensure!(
            bytes.len() == expected,
            "{}: tensor '{key}' holds {} bytes, its shape needs {expected}",
            self.name(),
            bytes.len()
        );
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
            pytorch_reader::DType::BF16 => bytes
                .chunks_exact(2)
                .map(|c| f32::from_bits((u16::from_ne_bytes(c.try_into().expect("2 bytes")) as u32) << 16))
                .collect(),
            other => bail!("{}: tensor '{key}' has dtype {other:?}, expected a float type", self.name()),
        };
        let bad = values.iter().filter(|v| !v.is_finite()).count();
        ensure!(bad == 0, "{}: tensor '{key}' holds {bad} non-finite values (NaN or infinity)", self.name());
        self.used.insert(key.to_string());
        Ok((t.shape().to_vec(), values))
    }

    /// An int64 tensor, marked used.
    pub fn take_i64(&mut self, key: &str) -> Result<(Vec<usize>, Vec<i64>)> {
        let t = self.tensors.get(key).with_context(|| format!("{}: missing tensor '{key}'", self.name()))?;
        ensure!(t.dtype() == pytorch_reader::DType::I64, "{}: tensor '{key}' is not int64", self.name());
        let bytes = t.read().with_context(|| format!("{}: reading '{key}'", self.name()))?;
        self.used.insert(key.to_string());
        Ok((t.shape().to_vec(), bytes.chunks_exact(8).map(|c| i64::from_ne_bytes(c.try_into().expect("8"))).collect()))
    }

    /// Marks the `num_batches_tracked` counters (PyTorch BatchNorm bookkeeping) and keys with
    /// `prefix` (e.g. the unused classifier `fc.`) as used.
    pub fn ignore(&mut self, pred: impl Fn(&str) -> bool) {
        let keys: Vec<String> = self.tensors.keys().filter(|k| pred(k)).cloned().collect();
        self.used.extend(keys);
    }

    /// Error naming the tensors no mapping used.
    pub fn finish(mut self) -> Result<()> {
        self.ignore(|k| k.ends_with("num_batches_tracked"));
        let extra: Vec<String> = self.tensors.keys().filter(|k| !self.used.contains(*k)).cloned().collect();
        let mut extra = extra;
        extra.sort();
        ensure!(extra.is_empty(), "{}: unexpected tensors {}", self.name(), join(extra.into_iter()));
        Ok(())
    }
}

/// The tensors of a safetensors file (its JSON header: name -> dtype, shape, byte offsets).
fn read_safetensors(path: &Path) -> Result<HashMap<String, Stored>> {
    use pytorch_reader::DType;
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let bad = |what: &str| anyhow::anyhow!("{}: not a safetensors file ({what})", path.display());
    let len = u64::from_le_bytes(bytes.get(..8).ok_or_else(|| bad("too short"))?.try_into().expect("8")) as usize;
    let header = bytes.get(8..8usize.saturating_add(len)).ok_or_else(|| bad("header past the end"))?;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(header).map_err(|_| bad("header is not a JSON object"))?;
    let data = &bytes[8 + len..];
    let mut out = HashMap::new();
    for (name, v) in header {
        if name == "__metadata__" {
            continue;
        }
        let dtype = match v["dtype"].as_str() {
            Some("F32") => DType::F32,
            Some("F64") => DType::F64,
            Some("F16") => DType::F16,
            Some("BF16") => DType::BF16,
            Some("I64") => DType::I64,
            other => bail!("{}: tensor '{name}' has dtype {other:?}, not a float or int64", path.display()),
        };
        let shape: Vec<usize> = serde_json::from_value(v["shape"].clone()).map_err(|_| bad("a shape is not a list"))?;
        let [a, b]: [usize; 2] =
            serde_json::from_value(v["data_offsets"].clone()).map_err(|_| bad("offsets are not a pair"))?;
        let raw = data.get(a..b).filter(|_| a <= b).ok_or_else(|| bad("offsets past the end"))?;
        out.insert(name, Stored::Raw { shape, dtype, bytes: raw.to_vec() });
    }
    Ok(out)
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
pub struct Converted {
    tensors: Vec<burn::store::burn_pack::Tensor>,
    /// Our path -> (file, its tensor name).
    origin: HashMap<String, (String, String)>,
}

impl Converted {
    /// Adds a tensor at our path `ours`, from `file`'s tensor `key`.
    pub fn push(&mut self, ours: String, file: &Pth, key: &str, shape: Vec<usize>, values: Vec<f32>) {
        self.origin.insert(ours.clone(), (file.name(), key.to_string()));
        self.tensors.push(burn::store::bridge::from_data(TensorData::new(values, shape), ours, None));
    }

    /// Takes `key` from `f` unchanged to our path `ours`.
    pub fn plain(&mut self, f: &mut Pth, key: &str, ours: &str) -> Result<()> {
        let (shape, v) = f.take(key)?;
        self.push(ours.to_string(), f, key, shape, v);
        Ok(())
    }

    /// Conv2d: `weight` and, when the file has it, `bias`.
    pub fn conv(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        self.plain(f, &format!("{from}.weight"), &format!("{to}.weight"))?;
        if f.has(&format!("{from}.bias")) {
            self.plain(f, &format!("{from}.bias"), &format!("{to}.bias"))?;
        }
        Ok(())
    }

    /// Linear: PyTorch's `[out, in]` weight transposed to burn's `[in, out]`.
    pub fn linear(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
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

    /// LayerNorm: `weight`/`bias` to burn's `gamma`/`beta`.
    pub fn layer_norm(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        self.plain(f, &format!("{from}.weight"), &format!("{to}.gamma"))?;
        self.plain(f, &format!("{from}.bias"), &format!("{to}.beta"))
    }

    /// BatchNorm2d: affine parameters and running statistics.
    pub fn batch_norm(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        self.plain(f, &format!("{from}.weight"), &format!("{to}.gamma"))?;
        self.plain(f, &format!("{from}.bias"), &format!("{to}.beta"))?;
        self.plain(f, &format!("{from}.running_mean"), &format!("{to}.running_mean"))?;
        self.plain(f, &format!("{from}.running_var"), &format!("{to}.running_var"))
    }

    /// The official ConvModule (`conv` and `bn`): convolution then BatchNorm.
    pub fn conv_module(&mut self, f: &mut Pth, from: &str, to: &str) -> Result<()> {
        self.conv(f, &format!("{from}.conv"), &format!("{to}.conv"))?;
        self.batch_norm(f, &format!("{from}.bn"), &format!("{to}.bn"))
    }

    /// Applies everything to `nets`, where only the tensors under `prefixes` must all be
    /// given (the rest keep their initialisation), naming file tensors in errors.
    pub fn apply_parts(self, nets: &mut Networks, what: &Path, prefixes: &[&str]) -> Result<()> {
        let origin = self.origin;
        let mut result = nets.apply(self.tensors, None, None, false);
        result.missing.retain(|(p, _)| prefixes.iter().any(|q| p.starts_with(q)));
        check_applied(&what.display().to_string(), &result, &|p| origin.get(p).cloned())
    }

    /// Applies everything to `nets`, naming file tensors in errors (`what`: the files read,
    /// for errors about our tensors).
    pub fn apply(self, nets: &mut Networks, what: &str) -> Result<()> {
        let origin = self.origin;
        let result = nets.apply(self.tensors, None, None, false);
        check_applied(what, &result, &|p| origin.get(p).cloned())
    }
}
