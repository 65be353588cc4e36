//! ImageNet-1k classification training of SwinDepth's encoder (`swindepth pretrain`), for
//! those who have ImageNet but not the official pretrained file: `options` (what a run is
//! configured with, Swin's recipe as the defaults, the per-step learning rate) and `trainer`
//! (the loop, on the run folder machinery of [`crate::train`]: lock, checkpoints, exact
//! resume, budgets, stop requests). A run also writes `encoder.safetensors`, which starts a
//! depth training through `train --weights-init`.

pub mod options;
pub mod trainer;

pub use options::PretrainOptions;
pub use trainer::{ClassValidation, PretrainSummary, Pretrainer};
