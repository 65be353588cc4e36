//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod training;
pub mod video;

use std::path::PathBuf;

use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn uniform(rng: &mut ChaCha8Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

pub fn tensor<const D: usize>(data: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().expect("float tensor")
}

pub fn ad() -> Device {
    Device::flex().autodiff()
}

/// Asserts `|a - b| <= atol + rtol * |b|` element-wise, naming the first failure.
pub fn assert_close(a: &[f32], b: &[f32], atol: f32, rtol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    let mut worst = (0usize, 0.0f32);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(x.is_finite() && y.is_finite(), "{what}[{i}]: non-finite {x} vs {y}");
        let err = (x - y).abs() - (atol + rtol * y.abs());
        if err > worst.1 {
            worst = (i, err);
        }
    }
    assert!(worst.1 <= 0.0, "{what}[{}]: {} vs {}", worst.0, a[worst.0], b[worst.0]);
}

/// The shared real-data folder: `$SWINDEPTH_DATA`, else `../shared/data`; `None` (with the
/// reason printed) when it is absent.
pub fn shared_data(sub: &str) -> Option<PathBuf> {
    let root = std::env::var_os("SWINDEPTH_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let p = root.join(sub);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: {} not found (set SWINDEPTH_DATA to the shared data folder)", p.display());
        None
    }
}

/// A fresh temporary directory removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("swindepth-test-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("temp dir");
        Self(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Central finite difference of `f` at `x` along coordinate `k` with step `eps`.
pub fn central_diff(f: impl Fn(&[f32]) -> f64, x: &[f32], k: usize, eps: f32) -> f32 {
    let (mut p, mut m) = (x.to_vec(), x.to_vec());
    p[k] += eps;
    m[k] -= eps;
    ((f(&p) - f(&m)) / (2.0 * eps as f64)) as f32
}

/// Every tensor of a safetensors file by name, as raw bytes.
pub fn safetensors_bytes(path: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = &bytes[8 + n..];
    header
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(k, v)| {
            let (a, b) = (v["data_offsets"][0].as_u64().unwrap() as usize, v["data_offsets"][1].as_u64().unwrap());
            (k.clone(), data[a..b as usize].to_vec())
        })
        .collect()
}
