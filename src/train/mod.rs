//! Training: `options` (what a run is configured with, the paper's and the demo's presets),
//! `trainer` (the step loop: start or resume, epochs, steps, epoch ends), `batch` (batch
//! order, collation, the per-batch objective), `validation`, `run_dir` (the run folder
//! and every file name in it) and `run_loop` (the epoch loop `train` and `pretrain` share).

pub mod batch;
#[warn(missing_docs)]
pub mod options;
pub mod run_dir;
pub mod run_loop;
pub mod trainer;
pub mod validation;

pub use batch::{BatchTensors, batch_loss};
pub use options::{Preset, TrainOptions, demo_net};
pub use run_dir::{Position, RunDir, read_log};
pub use trainer::{StepHook, StepInfo, TrainSummary, Trainer};
