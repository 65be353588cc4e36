//! Data sets: the KITTI raw layout (`kitti`: read for real data, written by the synthetic
//! world), Monodepth2's monocular training data set (`dataset`), the official augmentation
//! (`augment`), ImageNet folders and their classification transforms (`imagefolder`, for
//! `pretrain`) and the background loader (`loader`).

pub mod augment;
pub mod dataset;
pub mod imagefolder;
pub mod kitti;
pub mod loader;
