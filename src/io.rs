//! File helpers shared by every command: atomic writes (temporary file + rename, so no
//! partial output is ever left behind), PNG images (8-bit RGB, 16-bit depth) and NumPy
//! `.npy`/`.npz` arrays.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::map::Map;

/// Writes `path` through a temporary sibling that is written, fsynced and renamed into place
/// once `write` succeeded (then the folder is fsynced too); on failure the temporary file is
/// removed. Errors name the file.
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> Result<()>) -> Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    fs::create_dir_all(dir).with_context(|| format!("cannot create directory {}", dir.display()))?;
    let tmp = tmp_path(path);
    let result = (|| {
        let file = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        w.flush().with_context(|| format!("cannot write {}", path.display()))?;
        let file =
            w.into_inner().map_err(|e| e.into_error()).with_context(|| format!("cannot write {}", path.display()))?;
        file.sync_all().with_context(|| format!("cannot write {}", path.display()))?;
        fs::rename(&tmp, path).with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))?;
        sync_dir(dir)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// A path as JSON: a string where it is UTF-8 (as serde writes paths), else its bytes as
/// `{"unix_bytes": [...]}` (serde's own form refuses such a path, and a run's options must
/// store any path the file system has).
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub(crate) enum PathRepr {
    Text(String),
    Bytes { unix_bytes: Vec<u8> },
}

impl From<&Path> for PathRepr {
    fn from(p: &Path) -> Self {
        use std::os::unix::ffi::OsStrExt;
        match p.to_str() {
            Some(s) => PathRepr::Text(s.to_string()),
            None => PathRepr::Bytes { unix_bytes: p.as_os_str().as_bytes().to_vec() },
        }
    }
}

impl From<PathRepr> for PathBuf {
    fn from(r: PathRepr) -> Self {
        use std::os::unix::ffi::OsStringExt;
        match r {
            PathRepr::Text(s) => PathBuf::from(s),
            PathRepr::Bytes { unix_bytes } => PathBuf::from(std::ffi::OsString::from_vec(unix_bytes)),
        }
    }
}

/// `#[serde(with = "crate::io::json_path")]` for a `PathBuf` ([`PathRepr`]); `option` and
/// `vec` for `Option<PathBuf>` and `Vec<PathBuf>`.
pub(crate) mod json_path {
    use super::PathRepr;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use std::path::{Path, PathBuf};

    pub fn serialize<S: Serializer>(p: &Path, s: S) -> Result<S::Ok, S::Error> {
        PathRepr::from(p).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<PathBuf, D::Error> {
        PathRepr::deserialize(d).map(PathBuf::from)
    }

    pub mod option {
        use super::*;

        pub fn serialize<S: Serializer>(p: &Option<PathBuf>, s: S) -> Result<S::Ok, S::Error> {
            p.as_deref().map(PathRepr::from).serialize(s)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<PathBuf>, D::Error> {
            Ok(Option::<PathRepr>::deserialize(d)?.map(PathBuf::from))
        }
    }

    pub mod vec {
        use super::*;

        pub fn serialize<S: Serializer>(v: &[PathBuf], s: S) -> Result<S::Ok, S::Error> {
            v.iter().map(|p| PathRepr::from(p.as_path())).collect::<Vec<_>>().serialize(s)
        }
    }
}

/// A path a command reads or writes, with the option that names it (for its errors).
pub struct Input<'a> {
    pub option: &'a str,
    pub path: &'a Path,
}

impl<'a> Input<'a> {
    /// The input of an optional path option, where it was given.
    pub fn given(option: &'a str, path: &'a Option<PathBuf>) -> Option<Self> {
        path.as_deref().map(|path| Input { option, path })
    }
}

/// `path` made absolute and resolved as far as it exists (symbolic links, `..`), the rest
/// appended: a path that does not exist yet compares as it will once made.
pub fn resolved(path: &Path) -> Result<PathBuf> {
    let abs = std::path::absolute(path).with_context(|| format!("{}: not a usable path", path.display()))?;
    let mut head = abs.as_path();
    let mut tail = Vec::new();
    loop {
        if let Ok(c) = head.canonicalize() {
            return Ok(tail.iter().rev().fold(c, |p: PathBuf, t| p.join(t)));
        }
        match (head.parent(), head.file_name()) {
            (Some(parent), Some(name)) => {
                tail.push(name.to_os_string());
                head = parent;
            }
            _ => return Ok(abs),
        }
    }
}

/// How the resolved path `out` stands to the resolved path `input`: it `is` it, `holds` it
/// (a folder above it), `lies inside` it, or neither (`None`).
pub fn relation(out: &Path, input: &Path) -> Option<&'static str> {
    if input == out {
        Some("is")
    } else if input.starts_with(out) {
        Some("holds")
    } else if out.starts_with(input) {
        Some("lies inside")
    } else {
        None
    }
}

/// The output-onto-input rule of every command that writes a file: an output may not be,
/// hold or lie inside any input (paths compared resolved), and two outputs may not be one
/// file. Called before anything is read or written; the error names both options.
pub fn check_outputs_apart(outputs: &[Input], inputs: &[Input]) -> Result<()> {
    for (i, o) in outputs.iter().enumerate() {
        let out = resolved(o.path)?;
        for input in inputs {
            let Some(relation) = relation(&out, &resolved(input.path)?) else { continue };
            bail!(
                "{} {} {relation} the input {} {}: an output may not be, hold or lie inside what the command reads; \
                 nothing was written",
                o.option,
                o.path.display(),
                input.option,
                input.path.display()
            );
        }
        for other in &outputs[..i] {
            if resolved(other.path)? == out {
                bail!("{} and {} are one file {}: give each its own", other.option, o.option, o.path.display());
            }
        }
    }
    Ok(())
}

/// Writes `bytes` to a new file and fsyncs it (a part of a folder that is renamed into place
/// as a whole); errors name the file.
pub fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    file.write_all(bytes).with_context(|| format!("cannot write {}", path.display()))?;
    file.sync_all().with_context(|| format!("cannot write {}", path.display()))
}

/// Fsyncs a folder, so that the names created or renamed in it are durable.
pub fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir).and_then(|d| d.sync_all()).with_context(|| format!("cannot sync folder {}", dir.display()))
}

/// Writes a coloured point cloud as a binary little-endian PLY (`x y z` float32, `red green
/// blue` uchar per vertex; what Open3D and MeshLab read), atomically.
pub fn write_ply(path: &Path, points: &[[f32; 3]], colours: &[[u8; 3]]) -> Result<()> {
    anyhow::ensure!(
        points.len() == colours.len(),
        "{}: {} points, {} colours",
        path.display(),
        points.len(),
        colours.len()
    );
    write_atomic(path, |w| {
        let header = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\n\
             property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
            points.len()
        );
        let err = || format!("cannot write {}", path.display());
        w.write_all(header.as_bytes()).with_context(err)?;
        for (p, c) in points.iter().zip(colours) {
            for v in p {
                w.write_all(&v.to_le_bytes()).with_context(err)?;
            }
            w.write_all(c).with_context(err)?;
        }
        Ok(())
    })
}

/// A byte count for messages: `1.5 GB`, `320 MB`, `12 kB` (powers of 1000).
pub fn human_bytes(n: u128) -> String {
    let units = ["bytes", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut v = n as f64;
    let mut u = 0;
    while v >= 1000.0 && u + 1 < units.len() {
        v /= 1000.0;
        u += 1;
    }
    if u == 0 { format!("{n} bytes") } else { format!("{v:.1} {}", units[u]) }
}

/// The free space (bytes) of the file system holding `path`, or of its nearest existing
/// ancestor (`None` where the system does not say).
pub fn free_space(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let abs = std::path::absolute(path).ok()?;
    let existing = abs.ancestors().find(|p| p.exists())?;
    let c = std::ffi::CString::new(existing.as_os_str().as_bytes()).ok()?;
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid NUL-terminated path and `st` a valid out-pointer.
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (rc == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

/// Whether `name` is a temporary file of [`write_atomic`] (left behind by a killed process).
pub fn is_atomic_tmp(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp")
}

/// The temporary sibling `.NAME.PID.tmp` a file or folder `path` is written as before it is
/// renamed into place ([`is_atomic_tmp`] recognises it).
pub fn tmp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Puts the file `from` also at `to`, atomically (a whole file or the old one): a hard link
/// where the file system allows (no bytes written again; a later atomic replacement of `from`
/// leaves `to` as it was), else a copy, fsynced, renamed into place.
pub fn link_or_copy_atomic(from: &Path, to: &Path) -> Result<()> {
    let tmp = tmp_path(to);
    let _ = fs::remove_file(&tmp);
    let placed = fs::hard_link(from, &tmp).or_else(|_| {
        fs::copy(from, &tmp)?;
        File::open(&tmp)?.sync_all()
    });
    let result =
        placed.with_context(|| format!("cannot write {} from {}", to.display(), from.display())).and_then(|()| {
            fs::rename(&tmp, to).with_context(|| format!("cannot rename {} to {}", tmp.display(), to.display()))
        });
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result?;
    sync_dir(to.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new(".")))
}

/// Writes bytes atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).with_context(|| format!("cannot write {}", path.display())))
}

/// PNG-encodes `bytes` (`w x h` pixels of `color`) into `out`.
fn png_into(out: impl Write, w: u32, h: u32, bytes: &[u8], color: image::ExtendedColorType) -> image::ImageResult<()> {
    use image::ImageEncoder;
    image::codecs::png::PngEncoder::new(out).write_image(bytes, w, h, color)
}

fn encode_png(path: &Path, w: u32, h: u32, bytes: &[u8], color: image::ExtendedColorType) -> Result<()> {
    write_atomic(path, |out| {
        png_into(out, w, h, bytes, color).with_context(|| format!("cannot encode PNG {}", path.display()))
    })
}

/// Interleaved 8-bit RGB (`h * w * 3` bytes) as the bytes of a PNG file.
pub fn rgb_png_bytes(w: usize, h: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    assert_eq!(rgb.len(), w * h * 3);
    let mut png = Vec::new();
    png_into(&mut png, w as u32, h as u32, rgb, image::ExtendedColorType::Rgb8).context("cannot encode a PNG")?;
    Ok(png)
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

/// Loads a PNG or JPEG as 8-bit RGB; a truncated file is an error (see [`check_complete`]).
pub fn open_rgb8(path: &Path) -> Result<image::RgbImage> {
    let bytes = fs::read(path).with_context(|| format!("cannot read image {}", path.display()))?;
    check_end_marker(path, &bytes[..bytes.len().min(4)], &bytes[bytes.len().saturating_sub(TAIL)..])?;
    Ok(image::load_from_memory(&bytes).with_context(|| format!("cannot read image {}", path.display()))?.to_rgb8())
}

/// How far from its end an image's end marker may lie (trailing bytes are tolerated).
const TAIL: usize = 1024;

/// Checks that a PNG or JPEG file is whole, reading only its head and its last KiB (see
/// `check_end_marker`).
pub fn check_complete(path: &Path) -> Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let len = f.metadata().with_context(|| format!("cannot read {}", path.display()))?.len();
    let mut head = [0u8; 4];
    let n = f.read(&mut head).with_context(|| format!("cannot read {}", path.display()))?;
    let tail_len = len.min(TAIL as u64);
    f.seek(SeekFrom::Start(len - tail_len)).with_context(|| format!("cannot read {}", path.display()))?;
    let mut tail = vec![0u8; tail_len as usize];
    f.read_exact(&mut tail).with_context(|| format!("cannot read {}", path.display()))?;
    check_end_marker(path, &head[..n], &tail)
}

/// A PNG (`IEND` chunk) or JPEG (end-of-image `FF D9`) whose end marker is not in `tail` is
/// truncated: the decoders accept it and fill the rest with grey, PIL (and so the reference
/// code) rejects it. Other formats pass.
fn check_end_marker(path: &Path, head: &[u8], tail: &[u8]) -> Result<()> {
    let marker: &[u8] = match head {
        [0x89, b'P', b'N', b'G', ..] => b"IEND",
        [0xFF, 0xD8, 0xFF, ..] => &[0xFF, 0xD9],
        _ => return Ok(()),
    };
    if !tail.windows(marker.len()).any(|w| w == marker) {
        bail!("{}: the image is truncated (no end-of-image marker)", path.display());
    }
    Ok(())
}

/// Resizes to `w x h` with a Lanczos-3 filter (PIL's `LANCZOS`/`ANTIALIAS`, which the official
/// code uses), returning the image unchanged when it already has that size.
pub fn resize_lanczos(img: image::RgbImage, w: usize, h: usize) -> image::RgbImage {
    if (img.width() as usize, img.height() as usize) == (w, h) {
        return img;
    }
    crate::resample::resize(&img, w, h, crate::resample::Filter::Lanczos3)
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

/// An array of a `.npy` file or `.npz` entry as float32 in C order: float32 and float64
/// arrays are read (Fortran-order arrays are reordered); anything else is an error naming
/// `what`. Object arrays (pickled, as Monodepth2's own `gt_depths.npz`) are not readable.
pub fn read_array<R: std::io::Read>(npy: npyz::NpyFile<R>, what: &str) -> Result<NpyArray> {
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let fortran = npy.order() == npyz::Order::Fortran;
    let dtype = npy.dtype();
    let data: Vec<f32> = match &dtype {
        npyz::DType::Plain(t) if t.to_string().ends_with("f4") => {
            npy.into_vec::<f32>().with_context(|| format!("{what}: cannot read the float32 data"))?
        }
        npyz::DType::Plain(t) if t.to_string().ends_with("f8") => npy
            .into_vec::<f64>()
            .with_context(|| format!("{what}: cannot read the float64 data"))?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        other => bail!("{what}: dtype {other:?} is not supported (float32 or float64 arrays)"),
    };
    anyhow::ensure!(data.len() == shape.iter().product::<usize>(), "{what}: the data does not fill shape {shape:?}");
    Ok(NpyArray { data: if fortran { fortran_to_c(&data, &shape) } else { data }, shape })
}

/// A Fortran-order (first index fastest) buffer of `shape` in C order (last index fastest).
fn fortran_to_c(data: &[f32], shape: &[usize]) -> Vec<f32> {
    let mut strides = vec![1usize; shape.len()];
    for k in 1..shape.len() {
        strides[k] = strides[k - 1] * shape[k - 1];
    }
    (0..data.len())
        .map(|mut c| {
            let mut offset = 0;
            for k in (0..shape.len()).rev() {
                offset += (c % shape[k]) * strides[k];
                c /= shape[k];
            }
            data[offset]
        })
        .collect()
}

/// What an unreadable `.npy` header means, for the error message.
fn npy_header_error(path: &Path, e: std::io::Error) -> anyhow::Error {
    let hint = if e.to_string().contains("type string") {
        " (an object array? Monodepth2's gt_depths.npz pickles one per image; write the ground truth \
         with `swindepth export-gt`, or re-save it with np.savez(path, *gt_depths))"
    } else {
        ""
    };
    anyhow::anyhow!("{}: not a readable NumPy array: {e}{hint}", path.display())
}

/// Reads array `key` (without `.npy`) from an `.npz` archive as float32.
pub fn read_npz_f32(path: &Path, key: &str) -> Result<NpyArray> {
    let mut npz = npyz::npz::NpzArchive::open(path).with_context(|| format!("cannot open npz {}", path.display()))?;
    let arr = npz
        .by_name(key)
        .map_err(|e| npy_header_error(path, e))?
        .with_context(|| format!("{}: no array named {key}", path.display()))?;
    read_array(arr, &format!("{}: '{key}'", path.display()))
}

/// The arrays of an `.npz` archive in key order (numbers inside keys compared as numbers,
/// so `arr_2` comes before `arr_10`).
pub fn read_npz_all(path: &Path) -> Result<Vec<(String, NpyArray)>> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut npz = npyz::npz::NpzArchive::new(std::io::BufReader::new(file))
        .with_context(|| format!("{}: not an npz archive", path.display()))?;
    let mut names: Vec<String> = npz.array_names().map(String::from).collect();
    names.sort_by_key(|n| natural_key(n));
    let mut out = Vec::with_capacity(names.len());
    for n in names {
        let arr = npz
            .by_name(&n)
            .map_err(|e| npy_header_error(path, e))?
            .with_context(|| format!("{}: no '{n}'", path.display()))?;
        let a = read_array(arr, &format!("{}: '{n}'", path.display()))?;
        out.push((n, a));
    }
    Ok(out)
}

/// A key that orders names with numbers by their numeric value: runs of digits become
/// numbers, the rest stays text.
fn natural_key(name: &str) -> Vec<(String, u128)> {
    let mut key = Vec::new();
    let mut chars = name.chars().peekable();
    while chars.peek().is_some() {
        let text: String = std::iter::from_fn(|| chars.next_if(|c| !c.is_ascii_digit())).collect();
        let digits: String = std::iter::from_fn(|| chars.next_if(|c| c.is_ascii_digit())).collect();
        key.push((text, digits.parse().unwrap_or(0)));
    }
    key
}

/// Reads a float32 (or float64) `.npy` file.
pub fn read_npy_f32(path: &Path) -> Result<NpyArray> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let npy = npyz::NpyFile::new(std::io::BufReader::new(file)).map_err(|e| npy_header_error(path, e))?;
    read_array(npy, &path.display().to_string())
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
