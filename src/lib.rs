//! swindepth: SwinDepth (Shim & Kim, ICRA 2023), self-supervised monocular depth
//! estimation, on burn. The README's code map lists every module and what may import what.

pub mod bench;
pub mod data;
pub mod demo;
pub mod device;
pub mod eval;
pub mod geometry;
pub mod io;
pub mod loss;
pub mod map;
pub mod model;
pub mod ops;
pub mod predict;
pub mod pretrain;
pub mod synth;
pub mod train;
pub mod viz;
pub mod weights;
