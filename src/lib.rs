//! swindepth: SwinDepth (Shim & Kim, ICRA 2023), self-supervised monocular depth
//! estimation, on burn. The code map (docs/architecture.md) lists every module and what may import
//! what.
//!
//! The `swindepth` command line is a thin layer over this crate: what it trains, evaluates
//! and predicts, a program can call directly. The entry points a user calls:
//!
//! - [`predict::Predictor`]: a checkpoint loaded for inference (disparity, depth, the pose of
//!   a frame pair); [`predict::files::predict_files`]: an image, a folder or a video predicted
//!   into the files `swindepth predict` writes.
//! - [`weights`]: our checkpoints (safetensors with the network configuration in their
//!   metadata: [`weights::load`], [`weights::save`]) and the import of the official,
//!   Monodepth2, torchvision and timm PyTorch files ([`weights::import()`],
//!   [`weights::import_pretrained`]).
//! - [`train`]: a training run ([`train::Trainer`]) from [`train::options::TrainOptions`],
//!   whose presets ([`train::options::Preset`]) are the paper's and the demo's.
//! - [`eval`]: the KITTI Eigen and Make3D evaluations and their seven metrics
//!   ([`eval::metrics`]).
//! - [`data`]: the data sets (KITTI's raw layout, a user's frame folders and videos) that
//!   training and evaluation read.
//! - [`cli`]: the whole command line as a function ([`cli::run_from`]: an argument list in, the
//!   exit code out), as the Python package's `swindepth.main(argv)` runs it.
//! - [`device`]: where the tensors live ([`device::DeviceKind`]: Flex on the CPU, or a GPU
//!   through burn's wgpu backend with the `gpu` feature).
//!
//! Errors are [`anyhow::Error`]s whose messages name the file and what is wrong in it.
//!
//! # Example
//!
//! Depth from an image with a checkpoint on disk. Here the checkpoint is the demo's network,
//! freshly initialised and saved, so that the example runs anywhere; a trained or imported
//! one (`swindepth train`, `swindepth import`) loads the same way.
//!
//! ```
//! use swindepth::device::{Adapter, DeviceKind};
//! use swindepth::predict::Predictor;
//!
//! # fn main() -> anyhow::Result<()> {
//! let device = DeviceKind::Flex.open(Adapter::default())?;
//! let dir = std::env::temp_dir().join(format!("swindepth-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir)?;
//! let weights = dir.join("weights.safetensors");
//! let config = swindepth::train::options::demo_net();
//! swindepth::weights::save(&weights, &config.init(&device)?, &config)?;
//!
//! let model = Predictor::load(&weights, &device)?;
//! let image = image::RgbImage::from_fn(320, 96, |x, y| image::Rgb([(x % 256) as u8, (y * 2) as u8, 128]));
//! let disparity = model.disparity(image); // at the image's size, in (0, 1)
//! let depth = model.depth(&disparity); // `disp_to_depth`: 0.1 to 100
//! let mut values = depth.data.clone();
//! values.sort_by(f32::total_cmp);
//! let median = values[values.len() / 2];
//! println!("median depth {median:.2} over {}x{} pixels", depth.width, depth.height);
//! assert_eq!((depth.width, depth.height), (320, 96));
//! assert!((0.1..=100.0).contains(&median));
//! # std::fs::remove_dir_all(&dir)?;
//! # Ok(())
//! # }
//! ```

// The modules a library user calls document every public item (CI's clippy denies warnings);
// `train::options` too (marked in `train/mod.rs`).
pub mod bench;
pub mod cli;
#[warn(missing_docs)]
pub mod data;
pub mod demo;
pub mod device;
#[warn(missing_docs)]
pub mod eval;
pub mod geometry;
pub mod io;
pub mod loss;
pub mod map;
pub mod model;
#[warn(missing_docs)]
pub mod onnx;
pub mod ops;
#[warn(missing_docs)]
pub mod predict;
pub mod pretrain;
pub mod resample;
pub mod stop;
pub mod synth;
pub mod tensorboard;
pub mod train;
pub mod viz;
#[warn(missing_docs)]
pub mod weights;
