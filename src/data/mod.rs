//! Data sets: the KITTI raw layout (`kitti`: read for real data, written by the synthetic
//! world), Monodepth2's monocular training data set (`dataset`), the official augmentation
//! (`augment`), ImageNet folders and their classification transforms (`imagefolder`, for
//! `pretrain`), any camera's frame sequences and videos (`sequences`, `video`), decoded video
//! frames on disk (`frame_cache`) and the background loader (`loader`).

pub mod augment;
pub mod dataset;
pub mod frame_cache;
pub mod imagefolder;
pub mod kitti;
pub mod loader;
pub mod sequences;
pub mod video;
