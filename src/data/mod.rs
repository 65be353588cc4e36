//! Data sets: the KITTI raw layout (read for real data, written by the synthetic world).

pub mod dataset;
pub mod kitti;
