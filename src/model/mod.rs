//! The networks. `swin`: SwinDepth's hierarchical Transformer encoder.

pub mod swin;
