//! Weight files: our own checkpoints (`checkpoint`: safetensors with the network
//! configuration in the metadata) and the import of PyTorch checkpoints (`import`): the
//! `.pth` reader and tensor renaming (`pth`), the official SwinDepth mapping (`official`),
//! Monodepth2's (`monodepth2`) and ImageNet-pretrained encoders (`pretrained`).

pub mod checkpoint;
pub mod import;
pub mod monodepth2;
pub mod official;
pub mod pretrained;
pub mod pth;

pub use checkpoint::{
    InitPart, META_KEY, PARTS_KEY, adopt_prefix_tokens, load, load_into, read_config, read_metadata, read_parts, save,
    save_parts,
};
pub use checkpoint::{RANGE_KEY, read_depth_range, save_trained};
pub use import::{ImportFormat, ImportOptions, ImportPaths, import};
pub use pretrained::{Pretrained, PretrainedFormat, PretrainedPaths, import_pretrained};
