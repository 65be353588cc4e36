//! `swindepth._swindepth`: the native module of the `swindepth` Python package (the typed,
//! documented surface is `python/swindepth/__init__.py` and its `.pyi` stubs).
//!
//! Every call converts its arguments, releases the GIL for the computation and converts the
//! result; a library error becomes the Python exception its cause says (`FileNotFoundError`
//! for a missing file, `PermissionError`, `OSError`, else `ValueError`) with the message the
//! command line prints, never a process abort.

use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::Context;
use numpy::ndarray::{Array2, Array4};
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray3, PyReadonlyArray4, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyPermissionError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyList, PyTuple};

use swindepth::device::{Adapter, DeviceKind};
use swindepth::eval::kitti::{self, EvalOptions, Protocol};
use swindepth::map::Map;
use swindepth::model::architecture::Architecture;
use swindepth::predict::Predictor;

/// A library error as the Python exception its first I/O cause calls for, with the CLI's
/// message (`{:#}`: every context, outermost first).
fn py_err(e: anyhow::Error) -> PyErr {
    let msg = format!("{e:#}");
    let io = e.chain().find_map(|c| c.downcast_ref::<std::io::Error>());
    match io.map(std::io::Error::kind) {
        Some(std::io::ErrorKind::NotFound) => PyFileNotFoundError::new_err(msg),
        Some(std::io::ErrorKind::PermissionDenied) => PyPermissionError::new_err(msg),
        Some(_) => PyOSError::new_err(msg),
        None => PyValueError::new_err(msg),
    }
}

/// Runs `f`, turning a Rust panic into a `RuntimeError` with the panic's message: no panic
/// leaves the module as pyo3's `PanicException` (a `BaseException`, which `except Exception`
/// does not catch).
fn guard<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|payload| {
        Err(pyo3::exceptions::PyRuntimeError::new_err(format!("internal error (a bug): {}", panic_message(&payload))))
    })
}

/// The message a panic carried.
fn panic_message(payload: &Box<dyn std::any::Any + Send>) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// Images a call converts at once: a longer list runs through the network in batches of
/// this many (a list is not one batch of any length).
const BATCH: usize = 16;

/// `FileNotFoundError` naming `path` unless it exists (the library's own message names what
/// it tried to read, but not every read of a missing path is an `io::Error` in its chain).
fn must_exist(path: &std::path::Path, what: &str) -> PyResult<()> {
    if path.exists() {
        Ok(())
    } else {
        Err(PyFileNotFoundError::new_err(format!("{}: no such {what}", path.display())))
    }
}

/// A JSON value as the Python object `json.loads` makes of it.
fn to_python(py: Python<'_>, value: &impl serde::Serialize) -> PyResult<Py<PyAny>> {
    let text = serde_json::to_string(value).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(py.import("json")?.call_method1("loads", (text,))?.unbind())
}

/// The device called `name` (`flex`, `wgpu`, `vulkan`) on `adapter`, opened.
fn open_device(name: &str, adapter: Option<&str>) -> PyResult<burn::tensor::Device> {
    let kind = DeviceKind::from_name(name).map_err(py_err)?;
    let adapter = adapter
        .map(|a| a.parse::<Adapter>().map_err(|e| PyValueError::new_err(format!("adapter {a:?}: {e}"))))
        .transpose()?;
    kind.open_named(adapter).map_err(py_err)
}

/// One `H x W x 3 uint8` array as an image; anything else is a `ValueError` saying what it is.
fn image(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<image::RgbImage> {
    let Ok(arr) = obj.extract::<PyReadonlyArray3<u8>>() else {
        let shape = obj.getattr("shape").map(|s| s.to_string()).unwrap_or_else(|_| "no shape".into());
        let dtype = obj.getattr("dtype").map(|s| s.to_string()).unwrap_or_else(|_| obj.get_type().to_string());
        return Err(PyValueError::new_err(format!(
            "{what} must be an H x W x 3 uint8 array (RGB, as PIL or imageio give it); got shape {shape}, dtype {dtype}"
        )));
    };
    let [h, w, c] = [arr.shape()[0], arr.shape()[1], arr.shape()[2]];
    if c != 3 || h == 0 || w == 0 {
        return Err(PyValueError::new_err(format!(
            "{what} must be an H x W x 3 uint8 array (RGB) with H, W > 0; got shape ({h}, {w}, {c})"
        )));
    }
    check_side(h, w, what)?;
    let view = arr.as_array();
    let data: Vec<u8> = match view.as_slice() {
        Some(s) => s.to_vec(),
        None => view.iter().copied().collect(),
    };
    Ok(image::RgbImage::from_raw(w as u32, h as u32, data).expect("h * w * 3 bytes"))
}

/// The command line's bound on an image: at most `MAX_SIDE` pixels a side, checked on the
/// array's shape before anything is copied.
fn check_side(h: usize, w: usize, what: &str) -> PyResult<()> {
    use swindepth::model::network::MAX_SIDE;
    if h > MAX_SIDE || w > MAX_SIDE {
        return Err(PyValueError::new_err(format!(
            "{what}: shape ({h}, {w}, 3) is larger than {MAX_SIDE} pixels a side (the command line's bound)"
        )));
    }
    Ok(())
}

/// An image or a list/tuple of images, and whether it was a list. A list whose copies and
/// disparity maps (7 bytes a pixel) cannot fit this machine's memory is a `ValueError`
/// before anything is copied.
fn images(obj: &Bound<'_, PyAny>) -> PyResult<(Vec<image::RgbImage>, bool)> {
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let list: Vec<Bound<'_, PyAny>> = obj.extract()?;
        if list.is_empty() {
            return Err(PyValueError::new_err("an empty list of images"));
        }
        let mut need: u128 = 0;
        for (i, o) in list.iter().enumerate() {
            if let Ok(arr) = o.extract::<PyReadonlyArray3<u8>>() {
                let (h, w) = (arr.shape()[0], arr.shape()[1]);
                check_side(h, w, &format!("image {i}"))?;
                need += (h * w) as u128 * 7;
            }
        }
        if let Some(have) = swindepth::device::host_memory().filter(|&m| need > m as u128) {
            return Err(PyValueError::new_err(format!(
                "a list of {} images needs at least {} for the images and their maps, this machine has {}: pass \
                 fewer at a time",
                list.len(),
                swindepth::io::human_bytes(need),
                swindepth::io::human_bytes(have as u128)
            )));
        }
        let imgs = list.iter().enumerate().map(|(i, o)| image(o, &format!("image {i}"))).collect::<PyResult<_>>()?;
        Ok((imgs, true))
    } else {
        Ok((vec![image(obj, "the image")?], false))
    }
}

fn map_array<'py>(py: Python<'py>, m: Map) -> Bound<'py, PyArray2<f32>> {
    Array2::from_shape_vec((m.height, m.width), m.data).expect("h * w values").into_pyarray(py)
}

/// One map as an array, or a list of them as a list.
fn maps_out(py: Python<'_>, maps: Vec<Map>, list: bool) -> PyResult<Py<PyAny>> {
    let mut arrays: Vec<Bound<'_, PyArray2<f32>>> = maps.into_iter().map(|m| map_array(py, m)).collect();
    if list { Ok(PyList::new(py, arrays)?.into_any().unbind()) } else { Ok(arrays.remove(0).into_any().unbind()) }
}

/// A checkpoint loaded for inference (`swindepth.load`).
#[pyclass(module = "swindepth._swindepth", frozen)]
struct Model {
    predictor: Mutex<Predictor>,
    config: swindepth::model::network::NetConfig,
    path: PathBuf,
    device: String,
}

/// The disparities of `imgs`, [`BATCH`] at a time through the network.
fn batched(p: &Predictor, imgs: Vec<image::RgbImage>) -> Vec<Map> {
    let mut maps = Vec::with_capacity(imgs.len());
    let mut rest = imgs.into_iter().peekable();
    while rest.peek().is_some() {
        maps.extend(p.disparities(rest.by_ref().take(BATCH).collect()));
    }
    maps
}

impl Model {
    fn with<T>(&self, f: impl FnOnce(&Predictor) -> T) -> T {
        let p = self.predictor.lock().unwrap_or_else(|e| e.into_inner());
        f(&p)
    }
}

#[pymethods]
impl Model {
    /// The networks' configuration (architecture and input size) as a dict.
    #[getter]
    fn config(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        to_python(py, &self.config)
    }

    /// The network's input size `(height, width)`.
    #[getter]
    fn input_size(&self) -> (usize, usize) {
        (self.config.height, self.config.width)
    }

    /// Whether the checkpoint holds a pose network.
    #[getter]
    fn has_pose(&self) -> bool {
        self.config.pose
    }

    fn __repr__(&self) -> String {
        format!(
            "swindepth.Model({:?}, device={:?}, input_size=({}, {}))",
            self.path.display().to_string(),
            self.device,
            self.config.height,
            self.config.width
        )
    }

    /// The scale-0 disparity at the image's own size (what `predict --save-npy` writes).
    fn disparity(&self, py: Python<'_>, image: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
        guard(|| {
            let (imgs, list) = images(image)?;
            let maps = py.detach(|| self.with(|p| batched(p, imgs)));
            maps_out(py, maps, list)
        })
    }

    /// Depth from the disparity (`disp_to_depth` with the depth range the model was trained
    /// with; 0.1 to 100 for checkpoints that do not store one).
    fn depth(&self, py: Python<'_>, image: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
        guard(|| {
            let (imgs, list) = images(image)?;
            let maps = py.detach(|| self.with(|p| batched(p, imgs).iter().map(|d| p.depth(d)).collect::<Vec<_>>()));
            maps_out(py, maps, list)
        })
    }

    /// `swindepth predict` with this model on an image, a folder or a video: the files the
    /// command line writes; returns what was written.
    #[pyo3(signature = (input, out = None, save_npy = false, ply = false, intrinsics = None, batch = 1))]
    #[allow(clippy::too_many_arguments)]
    fn predict_files(
        &self,
        py: Python<'_>,
        input: PathBuf,
        out: Option<PathBuf>,
        save_npy: bool,
        ply: bool,
        intrinsics: Option<[f64; 4]>,
        batch: usize,
    ) -> PyResult<Py<PyAny>> {
        guard(|| self.with(|p| predict_with(py, p, &self.path, input, out, save_npy, ply, intrinsics, batch)))
    }

    /// The pose network on the frame pair: the 4x4 transform (float64).
    fn pose<'py>(
        &self,
        py: Python<'py>,
        first: &Bound<'py, PyAny>,
        second: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        guard(|| {
            let (a, b) = (image(first, "the first frame")?, image(second, "the second frame")?);
            let m = py.detach(|| self.with(|p| p.relative_pose(a, b))).map_err(py_err)?;
            Ok(Array2::from_shape_fn((4, 4), |(r, c)| m[r][c]).into_pyarray(py))
        })
    }

    /// The depth network's raw outputs for `[B, 3, h, w]` float32 input in [0, 1] at the
    /// network's input size: the sigmoid disparities at 1/1, 1/2, 1/4, 1/8, each `[B, 1, ., .]`.
    fn forward(&self, py: Python<'_>, x: PyReadonlyArray4<'_, f32>) -> PyResult<Py<PyAny>> {
        guard(|| self.forward_unguarded(py, x))
    }
}

impl Model {
    /// [`Model::forward`] without the panic guard.
    fn forward_unguarded(&self, py: Python<'_>, x: PyReadonlyArray4<'_, f32>) -> PyResult<Py<PyAny>> {
        let shape: Vec<usize> = x.shape().to_vec();
        let (h, w) = (self.config.height, self.config.width);
        if shape[1] != 3 || shape[2] != h || shape[3] != w || shape[0] == 0 {
            return Err(PyValueError::new_err(format!(
                "forward takes [B, 3, {h}, {w}] float32 (the network's input size), got {shape:?}"
            )));
        }
        let data: Vec<f32> = x.as_array().iter().copied().collect();
        let outs = py.detach(|| {
            self.with(|p| {
                let t = burn::tensor::Tensor::<4>::from_data(
                    burn::tensor::TensorData::new(data, [shape[0], 3, h, w]),
                    &p.device,
                );
                p.nets
                    .depth
                    .forward(t)
                    .into_iter()
                    .map(|d| {
                        let dims = d.dims();
                        (dims, d.into_data().try_to_vec::<f32>().expect("float32 disparities"))
                    })
                    .collect::<Vec<_>>()
            })
        });
        let arrays = outs
            .into_iter()
            .map(|(d, v)| Array4::from_shape_vec((d[0], d[1], d[2], d[3]), v).expect("dims").into_pyarray(py));
        Ok(PyList::new(py, arrays)?.into_any().unbind())
    }
}

/// Loads one of our checkpoints (trained or imported) on a device; `post_process`: every
/// disparity blended with its mirror image's (Monodepth2's `--post_process`).
#[pyfunction]
#[pyo3(signature = (path, device = "flex", adapter = None, post_process = false))]
fn load(py: Python<'_>, path: PathBuf, device: &str, adapter: Option<&str>, post_process: bool) -> PyResult<Model> {
    guard(|| {
        must_exist(&path, "checkpoint")?;
        let dev = open_device(device, adapter)?;
        let mut predictor = py.detach(|| Predictor::load(&path, &dev)).map_err(py_err)?;
        predictor.post_process = post_process;
        let config = predictor.config.clone();
        Ok(Model { predictor: Mutex::new(predictor), config, path: path.clone(), device: device.to_string() })
    })
}

/// What `swindepth info --model NAME --json` prints, as a dict.
#[pyfunction]
#[pyo3(signature = (name = "swindepth"))]
fn info(py: Python<'_>, name: &str) -> PyResult<Py<PyAny>> {
    guard(|| {
        let arch = Architecture::parse(name).map_err(py_err)?;
        let value =
            py.detach(|| swindepth::cli::info::info_json(arch, &burn::tensor::Device::flex())).map_err(py_err)?;
        to_python(py, &value)
    })
}

/// `swindepth import` with its flags as keywords; returns what it wrote.
#[pyfunction]
#[pyo3(signature = (out, format = "official", encoder = None, depth = None, pose_encoder = None, pose = None,
    no_top_down = false, model = None, height = 192, width = 640))]
#[allow(clippy::too_many_arguments)]
fn import_checkpoint(
    py: Python<'_>,
    out: PathBuf,
    format: &str,
    encoder: Option<PathBuf>,
    depth: Option<PathBuf>,
    pose_encoder: Option<PathBuf>,
    pose: Option<PathBuf>,
    no_top_down: bool,
    model: Option<&str>,
    height: usize,
    width: usize,
) -> PyResult<Py<PyAny>> {
    use swindepth::cli::import::{FormatArg, ImportArgs};
    for p in [&encoder, &depth, &pose_encoder, &pose].into_iter().flatten() {
        must_exist(p, "checkpoint")?;
    }
    let model = model.map(Architecture::parse).transpose().map_err(py_err)?;
    let args = ImportArgs {
        format: FormatArg::from_name(format).map_err(py_err)?,
        encoder,
        depth,
        pose_encoder,
        pose,
        no_top_down,
        model,
        height,
        width,
        out,
    };
    guard(|| {
        let summary = py.detach(|| swindepth::cli::import::import(&args)).map_err(py_err)?;
        to_python(py, &summary)
    })
}

/// `swindepth export --format onnx` with its flags as keywords; returns what it wrote.
#[pyfunction]
#[pyo3(signature = (out, weights = None, model = None, height = 192, width = 640, pose = false, scales = "all",
    overwrite = false))]
#[allow(clippy::too_many_arguments)]
fn export_onnx(
    py: Python<'_>,
    out: PathBuf,
    weights: Option<PathBuf>,
    model: Option<&str>,
    height: usize,
    width: usize,
    pose: bool,
    scales: &str,
    overwrite: bool,
) -> PyResult<Py<PyAny>> {
    use swindepth::cli::export::{ExportArgs, FormatArg, ScalesArg};
    if let Some(w) = &weights {
        must_exist(w, "checkpoint")?;
    }
    if weights.is_some() == model.is_some() {
        return Err(PyValueError::new_err("give weights (a checkpoint) or model (an architecture name), not both"));
    }
    let model = model.map(Architecture::parse).transpose().map_err(py_err)?;
    let scales = match scales {
        "all" => ScalesArg::All,
        "0" => ScalesArg::Finest,
        other => return Err(PyValueError::new_err(format!("scales must be \"all\" or \"0\", not {other:?}"))),
    };
    let args = ExportArgs { weights, model, height, width, format: FormatArg::Onnx, out, pose, scales, overwrite };
    guard(|| {
        let exported = py.detach(|| swindepth::cli::export::export(&args)).map_err(py_err)?;
        to_python(py, &exported)
    })
}

/// Disparities given to `evaluate`: a path (an `(N, h, w)` `.npy`, or a folder of `.npy` maps
/// in name order) or arrays (`(N, h, w)`, or a list of `(h, w)`).
fn disparities_arg(obj: &Bound<'_, PyAny>) -> PyResult<Vec<Map>> {
    if let Ok(path) = obj.extract::<PathBuf>() {
        must_exist(&path, "disparity file or folder")?;
        if !path.is_dir() {
            return kitti::read_disps_npy(&path).map_err(py_err);
        }
        let mut files: Vec<PathBuf> = std::fs::read_dir(&path)
            .with_context(|| format!("cannot list {}", path.display()))
            .map_err(py_err)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "npy"))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(PyValueError::new_err(format!("{}: no .npy disparity maps", path.display())));
        }
        return files
            .iter()
            .map(|f| {
                let a = swindepth::io::read_npy_f32(f)?;
                let (h, w) = match a.shape[..] {
                    [h, w] | [1, h, w] | [1, 1, h, w] => (h, w),
                    _ => anyhow::bail!("{}: a disparity map is (h, w), got shape {:?}", f.display(), a.shape),
                };
                Ok(Map::new(h, w, a.data))
            })
            .collect::<anyhow::Result<_>>()
            .map_err(py_err);
    }
    let arrays: Vec<Bound<'_, PyAny>> = if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        obj.extract()?
    } else {
        let n: usize = obj.getattr("shape").and_then(|s| s.get_item(0)?.extract()).map_err(|_| {
            PyValueError::new_err("disparities must be a path, an (N, h, w) float32 array or a list of (h, w) arrays")
        })?;
        (0..n).map(|i| obj.get_item(i)).collect::<PyResult<_>>()?
    };
    arrays
        .iter()
        .enumerate()
        .map(|(i, a)| {
            // float32, or float64 as the command line's `eval` reads it (rounded to float32).
            if let Ok(a) = a.extract::<numpy::PyReadonlyArray2<f64>>() {
                let [h, w] = [a.shape()[0], a.shape()[1]];
                return Ok(Map::new(h, w, a.as_array().iter().map(|&v| v as f32).collect()));
            }
            let a: numpy::PyReadonlyArray2<f32> = a.extract().map_err(|_| {
                PyValueError::new_err(format!("disparity {i} must be an (h, w) float32 or float64 array"))
            })?;
            let [h, w] = [a.shape()[0], a.shape()[1]];
            Ok(Map::new(h, w, a.as_array().iter().copied().collect()))
        })
        .collect()
}

/// The KITTI evaluation of disparities against ground truth, as `swindepth eval --disps`.
#[pyfunction]
#[pyo3(signature = (gt, disparities, split = "eigen", median_scaling = true, pred_depth_scale = 1.0, kind = "scaled"))]
fn evaluate(
    py: Python<'_>,
    gt: PathBuf,
    disparities: &Bound<'_, PyAny>,
    split: &str,
    median_scaling: bool,
    pred_depth_scale: f32,
    kind: &str,
) -> PyResult<Py<PyAny>> {
    let protocol = match split {
        "eigen" => Protocol::Eigen,
        "eigen-benchmark" | "eigen_benchmark" => Protocol::EigenBenchmark,
        other => return Err(PyValueError::new_err(format!("unknown split {other:?}; one of eigen, eigen-benchmark"))),
    };
    let sigmoid = match kind {
        "scaled" => false,
        "sigmoid" => true,
        other => return Err(PyValueError::new_err(format!("unknown kind {other:?}; one of scaled, sigmoid"))),
    };
    guard(|| evaluate_unguarded(py, &gt, disparities, protocol, median_scaling, pred_depth_scale, sigmoid))
}

/// [`evaluate`] once its names are parsed, without the panic guard.
fn evaluate_unguarded(
    py: Python<'_>,
    gt: &std::path::Path,
    disparities: &Bound<'_, PyAny>,
    protocol: Protocol,
    median_scaling: bool,
    pred_depth_scale: f32,
    sigmoid: bool,
) -> PyResult<Py<PyAny>> {
    must_exist(gt, "ground-truth file")?;
    let mut disps = disparities_arg(disparities)?;
    let report = py
        .detach(|| {
            if sigmoid {
                // predict's sigmoid maps to the scaled disparity evaluate_depth.py stores.
                let (lo, hi) = swindepth::geometry::DEPTH_RANGE;
                for d in &mut disps {
                    let t = burn::tensor::Tensor::<2>::from_data(
                        burn::tensor::TensorData::new(std::mem::take(&mut d.data), [d.height, d.width]),
                        &burn::tensor::Device::flex(),
                    );
                    d.data =
                        swindepth::geometry::disp_to_depth(t, lo, hi).0.into_data().try_to_vec::<f32>().expect("f32");
                }
            }
            let gts = swindepth::eval::kitti_gt::read_gt_npz(gt)?;
            kitti::evaluate(&gts, &disps, EvalOptions { protocol, median_scaling, pred_depth_scale })
        })
        .map_err(py_err)?;
    to_python(py, &report)
}

/// `swindepth predict` on an image, a folder of images or a video with a loaded model: the
/// files the command line writes, byte for byte; returns what was written.
#[allow(clippy::too_many_arguments)]
fn predict_with(
    py: Python<'_>,
    predictor: &Predictor,
    weights: &std::path::Path,
    input: PathBuf,
    out: Option<PathBuf>,
    save_npy: bool,
    ply: bool,
    intrinsics: Option<[f64; 4]>,
    batch: usize,
) -> PyResult<Py<PyAny>> {
    use swindepth::predict::files::{Hooks, Outputs, predict_files};
    must_exist(&input, "image, folder or video")?;
    let outputs = Outputs {
        npy: save_npy,
        ply,
        intrinsics,
        learned: Some(weights.with_file_name("intrinsics.json")).filter(|p| p.is_file()),
        ext: None,
    };
    let message = |m: &str| eprintln!("{m}");
    let progress = |_: u64, _: u64| {};
    let hooks = Hooks { message: &message, progress: &progress };
    let report =
        py.detach(|| predict_files(predictor, &input, out.as_deref(), &outputs, batch, &hooks)).map_err(py_err)?;
    to_python(py, &report)
}

/// `swindepth predict --weights W --input INPUT` as a function (its flags as keywords).
#[pyfunction]
#[pyo3(signature = (weights, input, out = None, save_npy = false, ply = false, intrinsics = None, batch = 1,
    post_process = false, device = "flex", adapter = None))]
#[allow(clippy::too_many_arguments)]
fn predict(
    py: Python<'_>,
    weights: PathBuf,
    input: PathBuf,
    out: Option<PathBuf>,
    save_npy: bool,
    ply: bool,
    intrinsics: Option<[f64; 4]>,
    batch: usize,
    post_process: bool,
    device: &str,
    adapter: Option<&str>,
) -> PyResult<Py<PyAny>> {
    guard(|| {
        must_exist(&weights, "checkpoint")?;
        let dev = open_device(device, adapter)?;
        let mut predictor = py.detach(|| Predictor::load(&weights, &dev)).map_err(py_err)?;
        predictor.post_process = post_process;
        predict_with(py, &predictor, &weights, input, out, save_npy, ply, intrinsics, batch)
    })
}

/// Panics with `message` inside the module's boundary: the tests' way to check that a panic
/// leaves it as a `RuntimeError` (`_swindepth._panic_for_tests`; not part of the package).
#[pyfunction]
fn _panic_for_tests(message: &str) -> PyResult<()> {
    guard(|| panic!("{message}"))
}

/// The whole command line (`swindepth ARGS...`): returns its exit code.
#[pyfunction]
fn main(py: Python<'_>, argv: Vec<String>) -> u8 {
    let args: Vec<String> = std::iter::once("swindepth".to_string()).chain(argv).collect();
    // A panic is a bug: reported as the command line reports an error, with Rust's exit
    // code for a panic (101), never an exception out of `main`.
    py.detach(|| {
        std::panic::catch_unwind(|| swindepth::cli::run_from(args)).unwrap_or_else(|payload| {
            eprintln!("error: internal error (a bug): {}", panic_message(&payload));
            101
        })
    })
}

#[pymodule]
fn _swindepth(m: &Bound<'_, PyModule>) -> PyResult<()> {
    swindepth::device::keep_freed_memory(true);
    swindepth::device::start_threads();
    m.add_class::<Model>()?;
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(info, m)?)?;
    m.add_function(wrap_pyfunction!(import_checkpoint, m)?)?;
    m.add_function(wrap_pyfunction!(export_onnx, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(main, m)?)?;
    m.add_function(wrap_pyfunction!(predict, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_tests, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
