//! File helpers shared by every command: atomic writes (temporary file + rename, so no
//! partial output is ever left behind), PNG images (8-bit RGB, 16-bit depth) and NumPy
//! `.npy`/`.npz` arrays.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::map::Map;

/// Writes `path` through a temporary sibling that is renamed into place once `write`
/// succeeded; on failure the temporary file is removed.
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> Result<()>) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).with_context(|| format!("cannot create directory {}", dir.display()))?;
    }
    let tmp = tmp_path(path);
    let result = (|| {
        let file = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        w.flush().with_context(|| format!("cannot write {}", tmp.display()))?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all().ok();
        fs::rename(&tmp, path).with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

fn tmp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Writes bytes atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).with_context(|| format!("cannot write {}", path.display())))
}

fn encode_png(path: &Path, w: u32, h: u32, bytes: &[u8], color: image::ExtendedColorType) -> Result<()> {
    use image::ImageEncoder;
    write_atomic(path, |out| {
        image::codecs::png::PngEncoder::new(out)
            .write_image(bytes, w, h, color)
            .with_context(|| format!("cannot encode PNG {}", path.display()))
    })
}

/// Saves interleaved 8-bit RGB (`h * w * 3` bytes) as PNG.
pub fn save_rgb_png(path: &Path, w: usize, h: usize, rgb: &[u8]) -> Result<()> {
    assert_eq!(rgb.len(), w * h * 3);
    encode_png(path, w as u32, h as u32, rgb, image::ExtendedColorType::Rgb8)
}

/// Saves a 16-bit grayscale PNG (KITTI depth benchmark format: metres * 256, 0 = none).
pub fn save_u16_png(path: &Path, w: usize, h: usize, values: &[u16]) -> Result<()> {
    assert_eq!(values.len(), w * h);
    // The encoder takes native-endian samples and stores them big-endian.
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_ne_bytes()).collect();
    encode_png(path, w as u32, h as u32, &bytes, image::ExtendedColorType::L16)
}

/// An RGB image as `f32` in [0, 1], planar `[3, height, width]` (the networks' layout; 8-bit
/// interleaved images are `image::RgbImage`).
pub struct PlanarRgb {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl PlanarRgb {
    /// The image as a batch of one, `[1, 3, H, W]`, on `device`.
    pub fn tensor(self, device: &burn::tensor::Device) -> burn::tensor::Tensor<4> {
        let shape = [1, 3, self.height, self.width];
        burn::tensor::Tensor::from_data(burn::tensor::TensorData::new(self.data, shape), device)
    }
}

/// Loads a PNG or JPEG as planar RGB in [0, 1].
pub fn load_rgb(path: &Path) -> Result<PlanarRgb> {
    Ok(rgb_planar(&open_rgb8(path)?))
}

/// Loads a PNG or JPEG as 8-bit RGB.
pub fn open_rgb8(path: &Path) -> Result<image::RgbImage> {
    Ok(image::open(path).with_context(|| format!("cannot read image {}", path.display()))?.to_rgb8())
}

/// Resizes to `w x h` with a Lanczos-3 filter (PIL's `LANCZOS`/`ANTIALIAS`, which the official
/// code uses), returning the image unchanged when it already has that size.
pub fn resize_lanczos(img: image::RgbImage, w: usize, h: usize) -> image::RgbImage {
    if (img.width() as usize, img.height() as usize) == (w, h) {
        return img;
    }
    image::imageops::resize(&img, w as u32, h as u32, image::imageops::FilterType::Lanczos3)
}

/// 8-bit RGB -> planar `[3, h, w]` in [0, 1].
pub fn rgb_planar(img: &image::RgbImage) -> PlanarRgb {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut data = vec![0.0f32; 3 * w * h];
    for (i, p) in img.pixels().enumerate() {
        for c in 0..3 {
            data[c * w * h + i] = p.0[c] as f32 / 255.0;
        }
    }
    PlanarRgb { height: h, width: w, data }
}

/// Loads a KITTI depth PNG (uint16, metres * 256, 0 = no depth) as metres.
pub fn load_depth_png(path: &Path) -> Result<Map> {
    let img = image::open(path).with_context(|| format!("cannot read depth PNG {}", path.display()))?;
    let image::DynamicImage::ImageLuma16(img) = img else {
        bail!("{}: expected a 16-bit grayscale PNG (KITTI depth format)", path.display());
    };
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok(Map::new(h, w, img.into_raw().into_iter().map(|v| v as f32 / 256.0).collect()))
}

/// A float32 array read from NumPy files.
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Reads array `key` (without `.npy`) from an `.npz` archive as float32.
pub fn read_npz_f32(path: &Path, key: &str) -> Result<NpyArray> {
    let mut npz = npyz::npz::NpzArchive::open(path).with_context(|| format!("cannot open npz {}", path.display()))?;
    let arr = npz
        .by_name(key)
        .with_context(|| format!("cannot read {} from {}", key, path.display()))?
        .with_context(|| format!("{}: no array named {key}", path.display()))?;
    let shape: Vec<usize> = arr.shape().iter().map(|&d| d as usize).collect();
    let data: Vec<f32> = arr.into_vec().with_context(|| format!("{}: {key} is not float32", path.display()))?;
    Ok(NpyArray { shape, data })
}

/// Reads a float32 `.npy` file.
pub fn read_npy_f32(path: &Path) -> Result<NpyArray> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let npy = npyz::NpyFile::new(std::io::BufReader::new(file))
        .with_context(|| format!("{}: not a NumPy .npy file", path.display()))?;
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let data: Vec<f32> = npy.into_vec().with_context(|| format!("{}: not a float32 array", path.display()))?;
    Ok(NpyArray { shape, data })
}

/// A float32 array in `.npy` format (C order).
pub fn npy_f32_bytes(shape: &[usize], data: &[f32]) -> Result<Vec<u8>> {
    use npyz::WriterBuilder;
    anyhow::ensure!(
        shape.iter().product::<usize>() == data.len(),
        "npy: shape {shape:?} does not hold {} values",
        data.len()
    );
    let mut bytes = Vec::new();
    let dims: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let mut w = npyz::WriteOptions::<f32>::new().default_dtype().shape(&dims).writer(&mut bytes).begin_nd()?;
    w.extend(data.iter().copied())?;
    w.finish()?;
    Ok(bytes)
}

/// Writes a float32 `.npy` file (temporary file + rename).
pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    write_bytes_atomic(path, &npy_f32_bytes(shape, data)?)
}
